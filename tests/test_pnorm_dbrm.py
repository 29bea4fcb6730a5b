import numpy as np
import pytest
import torch as th

from sb3_dbrm import DBRM, PNormDBRM
from sb3_dbrm.common.thesis import THESIS_HYPERPARAMS


def test_p2_is_exactly_dbrm():
    def params(model_class, **kwargs):
        # the same settings for both (PNormDBRM's defaults are the thesis's, DBRM's are not)
        settings = {**THESIS_HYPERPARAMS, "learning_starts": 100}
        model = model_class("MlpPolicy", "CartPole-v1", seed=11, device="cpu", **settings, **kwargs)
        model.learn(400)
        return th.nn.utils.parameters_to_vector(model.policy.parameters()).detach()

    assert th.equal(params(PNormDBRM, p=2), params(DBRM))
    assert not th.equal(params(PNormDBRM, p=4), params(DBRM))


@pytest.mark.parametrize("p", [1.0, 3.0, 6.0, 10.0])
def test_loss_has_the_minimizers_and_gradient_direction_of_mean_abs_delta_to_the_p(p):
    model = PNormDBRM("MlpPolicy", "CartPole-v1", p=p)
    rng = np.random.default_rng(0)
    values = rng.normal(size=(64, 1))
    delta = th.tensor(values, dtype=th.float32, requires_grad=True)
    loss = model._residual_loss(delta)
    (grad,) = th.autograd.grad(loss, delta)
    # The value: (mean |δ|^p)^(2/p)
    assert loss.item() == pytest.approx(np.mean(np.abs(values) ** p) ** (2 / p), rel=1e-5)
    # The direction: that of ∇ mean |δ|^p = p |δ|^(p-1) sign(δ) / n
    true_grad = p * np.abs(values) ** (p - 1) * np.sign(values) / len(values)
    cosine = (grad.numpy() * true_grad).sum() / (np.linalg.norm(grad.numpy()) * np.linalg.norm(true_grad))
    assert cosine == pytest.approx(1.0, abs=1e-5)


def test_p10_is_stable_with_residuals_of_1e4():
    model = PNormDBRM("MlpPolicy", "CartPole-v1", p=10)
    values = np.array([[1e4], [-2e4], [3e3], [-5.0], [0.0]])
    delta = th.tensor(values, dtype=th.float32, requires_grad=True)
    # The raw objective overflows in float32: the reason for the scaled form.
    assert not th.isfinite(delta.detach().abs().pow(10).mean())
    loss = model._residual_loss(delta)
    (grad,) = th.autograd.grad(loss, delta)
    assert th.isfinite(loss) and th.isfinite(grad).all()
    true_grad = np.abs(values) ** 9 * np.sign(values)  # float64 holds it
    cosine = (grad.numpy() * true_grad).sum() / (np.linalg.norm(grad.numpy()) * np.linalg.norm(true_grad))
    assert cosine == pytest.approx(1.0, abs=1e-6)


def test_p10_training_step_stays_finite_with_huge_rewards():
    model = PNormDBRM("MlpPolicy", "CartPole-v1", p=10, learning_starts=10**6, seed=0)
    model.learn(200)
    model.replay_buffer.rewards[:] = 1e4
    model.train(gradient_steps=5, batch_size=32)
    assert all(th.isfinite(param).all() for param in model.policy.parameters())
    assert np.isfinite(model._train_stats.numpy()).all()


def test_all_zero_residuals_give_a_zero_gradient():
    model = PNormDBRM("MlpPolicy", "CartPole-v1", p=10)
    delta = th.zeros(8, 1, requires_grad=True)
    (grad,) = th.autograd.grad(model._residual_loss(delta), delta)
    assert th.equal(grad, th.zeros_like(grad))
