"""The DBRM update is gradient descent on L_D(f; f); DQN's is the semi-gradient."""

import copy

import numpy as np
import pytest
import torch as th

from sb3_dbrm import DBRM, PNormDBRM

SEED = 3


def _filled_model(model_class: type[DBRM] = DBRM, n_steps: int = 400, **kwargs):
    # Learning never starts: the buffer is filled with exploratory data, the network stays at its init.
    model = model_class("MlpPolicy", "CartPole-v1", learning_starts=10**6, seed=SEED, max_grad_norm=1e9, **kwargs)
    model.learn(n_steps)
    return model


def _captured_update_grads(model, batch_size: int = 32) -> list[th.Tensor]:
    """Run one train() step and capture the gradients handed to the optimizer (the step itself is skipped)."""
    grads: list[th.Tensor] = []

    def capture(*args, **kwargs):
        grads.extend(p.grad.detach().clone() for p in model.q_net.parameters())

    model.policy.optimizer.step = capture
    np.random.seed(SEED)
    model.train(gradient_steps=1, batch_size=batch_size)
    return grads


def _reference_grads(model, semi_gradient: bool, batch_size: int = 32) -> list[th.Tensor]:
    """An independent autograd reference: two separate forward passes, the loss written out in full."""
    q_net = copy.deepcopy(model.q_net)
    np.random.seed(SEED)
    batch = model.replay_buffer.sample(batch_size)
    q_sa = q_net(batch.observations).gather(1, batch.actions.long()).squeeze(1)
    next_v = q_net(batch.next_observations).max(dim=1).values
    if semi_gradient:
        next_v = next_v.detach()
    target = batch.rewards.squeeze(1) + model.gamma * (1.0 - batch.dones.squeeze(1)) * next_v
    loss = ((q_sa - target) ** 2).mean()
    return list(th.autograd.grad(loss, list(q_net.parameters())))


def _all_close(a: list[th.Tensor], b: list[th.Tensor]) -> bool:
    # float32 noise of the joint forward pass and the dueling head's mean (up to 5e-7 here), far below the next-state
    # term's share of the gradient
    return all(th.allclose(x, y, rtol=1e-5, atol=1e-6) for x, y in zip(a, b, strict=True))


def test_dbrm_gradient_is_the_full_residual_gradient():
    model = _filled_model()
    full = _reference_grads(model, semi_gradient=False)
    semi = _reference_grads(model, semi_gradient=True)
    update = _captured_update_grads(model)
    assert _all_close(update, full)
    # The next-state term contributes: the full gradient is not DQN's semi-gradient.
    assert not _all_close(update, semi)


def test_residual_weight_zero_is_the_semi_gradient():
    model = _filled_model(residual_weight=0.0)
    assert _all_close(_captured_update_grads(model), _reference_grads(model, semi_gradient=True))


def test_residual_weight_interpolates():
    model = _filled_model(residual_weight=0.25)
    full = _reference_grads(model, semi_gradient=False)
    semi = _reference_grads(model, semi_gradient=True)
    expected = [0.25 * f + 0.75 * s for f, s in zip(full, semi, strict=True)]
    assert _all_close(_captured_update_grads(model), expected)


def test_no_target_network_is_built_or_used():
    model = _filled_model()
    assert not hasattr(model.policy, "q_net_target")
    assert all(key.startswith("q_net.") for key in model.policy.state_dict())
    reference = _captured_update_grads(model)

    # A stray target network, however wrong, cannot change the update.
    other = _filled_model()
    garbage = copy.deepcopy(other.q_net)
    for param in garbage.parameters():
        param.data.normal_(0.0, 100.0)
    other.policy.q_net_target = garbage
    other.q_net_target = garbage
    assert _all_close(_captured_update_grads(other), reference)


def test_no_target_network_parameters_are_saved(tmp_path):
    model = DBRM("MlpPolicy", "CartPole-v1", seed=0)
    model.save(tmp_path / "model")
    params = model.get_parameters()
    assert set(params) == {"policy", "policy.optimizer"}
    assert not any("target" in key for key in params["policy"])


@pytest.mark.parametrize("model_class", [DBRM, PNormDBRM])
def test_same_seed_same_parameters(model_class):
    def run():
        model = model_class("MlpPolicy", "CartPole-v1", learning_starts=100, seed=7, device="cpu")
        model.learn(400)
        return th.nn.utils.parameters_to_vector(model.policy.parameters()).detach()

    first, second = run(), run()
    assert th.equal(first, second)
    # ...and the parameters did move: the check is not vacuous.
    untrained = model_class("MlpPolicy", "CartPole-v1", seed=7, device="cpu")
    assert not th.equal(first, th.nn.utils.parameters_to_vector(untrained.policy.parameters()).detach())
