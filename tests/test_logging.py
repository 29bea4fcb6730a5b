import pytest
import torch as th
from stable_baselines3 import DQN
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from sb3_dbrm import DBRM, PNormDBRM
from sb3_dbrm.callbacks import BellmanResidualCallback

TRAIN_SCALARS = {"train/loss", "train/bellman_residual", "train/q_mean", "train/n_updates"}
SHORT = dict(learning_starts=100, buffer_size=2_000)


def _scalars(log_dir) -> dict[str, dict[int, float]]:
    """Every TensorBoard scalar of the one run in ``log_dir``: tag -> {step: value}."""
    (run_dir,) = [path for path in log_dir.iterdir() if path.is_dir()]
    events = EventAccumulator(str(run_dir))
    events.Reload()
    return {tag: {event.step: event.value for event in events.Scalars(tag)} for tag in events.Tags()["scalars"]}


@pytest.mark.parametrize("model_class", [DBRM, PNormDBRM])
def test_dbrm_tensorboard_scalars(model_class, tmp_path):
    model = model_class("MlpPolicy", "CartPole-v1", tensorboard_log=str(tmp_path), seed=0, **SHORT)
    model.learn(1_000, log_interval=1)
    scalars = _scalars(tmp_path)
    assert set(scalars) >= TRAIN_SCALARS
    # one update per step once more than learning_starts (100) steps are collected, after the step's dump: at the
    # dump of step t (an episode's end), t - 101 updates
    assert scalars["train/n_updates"] == {step: max(step - 101, 0) for step in scalars["train/n_updates"]}
    assert len(scalars["train/n_updates"]) > 5
    # the loss statistics appear at every dump with an update since the last one
    with_updates = {step for step, n_updates in scalars["train/n_updates"].items() if n_updates > 0}
    assert set(scalars["train/loss"]) == set(scalars["train/bellman_residual"]) == with_updates


def _fixed_batch(model, monkeypatch):
    """Fill the buffer without training, then make every sample return one batch; its δ by the thesis's formula."""
    model.learn(100)  # learning_starts=150: no update yet
    assert model._n_updates == 0
    batch = model.replay_buffer.sample(32)
    monkeypatch.setattr(model.replay_buffer, "sample", lambda *args, **kwargs: batch)
    with th.no_grad():
        q, next_q = model.q_net(batch.observations), model.q_net(batch.next_observations)
        # δ = f(s, a) - r - γ (1 - done) max_a' f(s', a'), the online network on both sides
        target = batch.rewards + model.gamma * (1 - batch.dones) * next_q.max(dim=1, keepdim=True).values
        delta = q.gather(1, batch.actions.long()) - target
    return delta, q.gather(1, batch.actions.long())


@pytest.mark.parametrize("loss", ["squared", "huber"])
def test_dbrm_logs_its_objective_and_the_bellman_residual_of_the_batch(loss, monkeypatch):
    model = DBRM("MlpPolicy", "CartPole-v1", seed=0, learning_starts=150, buffer_size=2_000, loss=loss)
    delta, q_taken = _fixed_batch(model, monkeypatch)
    model.train(gradient_steps=1, batch_size=32)  # statistics of the batch before the update
    model.record_train_stats()
    logged = model.logger.name_to_value
    residual = float(delta.square().mean())
    objective = residual if loss == "squared" else float(th.nn.functional.smooth_l1_loss(delta, th.zeros_like(delta)))
    assert logged["train/bellman_residual"] == pytest.approx(residual, rel=1e-5)
    assert logged["train/loss"] == pytest.approx(objective, rel=1e-5)
    assert logged["train/q_mean"] == pytest.approx(float(q_taken.mean()), rel=1e-5)
    assert logged["train/n_updates"] == 1
    if loss == "huber":  # residuals above 1 make the two differ: the test tells them apart
        assert objective != pytest.approx(residual, rel=1e-3)


def test_dqn_with_the_callback_logs_the_same_names_with_the_same_definition(tmp_path, monkeypatch):
    model = DQN("MlpPolicy", "CartPole-v1", tensorboard_log=str(tmp_path), seed=0, train_freq=1, **SHORT)
    model.learn(1_000, log_interval=1, callback=BellmanResidualCallback(log_freq=5))
    assert set(_scalars(tmp_path)) >= TRAIN_SCALARS
    # the residual the callback records is DBRM's mean δ² (online network on both sides), not DQN's TD loss
    model = DQN("MlpPolicy", "CartPole-v1", seed=0, learning_starts=150, buffer_size=2_000)
    delta, q_taken = _fixed_batch(model, monkeypatch)
    model.learning_starts = 0  # the callback waits for it
    callback = BellmanResidualCallback(log_freq=1)
    callback.init_callback(model)
    callback.on_step()
    logged = model.logger.name_to_value
    assert logged["train/bellman_residual"] == pytest.approx(float(delta.square().mean()), rel=1e-5)
    assert logged["train/q_mean"] == pytest.approx(float(q_taken.mean()), rel=1e-5)


def test_callback_rejects_non_dqn_models():
    from stable_baselines3 import PPO

    with pytest.raises(TypeError, match="DQN-family"):
        PPO("MlpPolicy", "CartPole-v1", n_steps=64).learn(64, callback=BellmanResidualCallback())
    with pytest.raises(ValueError, match="`log_freq` must be >= 1"):
        BellmanResidualCallback(log_freq=0)
