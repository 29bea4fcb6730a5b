import pytest
from stable_baselines3 import DQN
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from sb3_dbrm import DBRM, PNormDBRM
from sb3_dbrm.callbacks import BellmanResidualCallback

TRAIN_SCALARS = {"train/loss", "train/bellman_residual", "train/q_mean", "train/n_updates"}
SHORT = dict(learning_starts=100, buffer_size=2_000)


def _scalars(log_dir) -> dict[str, list[float]]:
    (run_dir,) = [path for path in log_dir.iterdir() if path.is_dir()]
    events = EventAccumulator(str(run_dir))
    events.Reload()
    return {tag: [event.value for event in events.Scalars(tag)] for tag in events.Tags()["scalars"]}


@pytest.mark.parametrize("model_class", [DBRM, PNormDBRM])
def test_dbrm_tensorboard_scalars(model_class, tmp_path):
    model = model_class("MlpPolicy", "CartPole-v1", tensorboard_log=str(tmp_path), seed=0, **SHORT)
    model.learn(1_000, log_interval=1)
    scalars = _scalars(tmp_path)
    assert set(scalars) >= TRAIN_SCALARS
    assert scalars["train/n_updates"][-1] > 0
    assert all(value >= 0 for value in scalars["train/bellman_residual"])


def test_dbrm_squared_loss_is_the_bellman_residual(tmp_path):
    model = DBRM("MlpPolicy", "CartPole-v1", tensorboard_log=str(tmp_path), seed=0, **SHORT)
    model.learn(1_000, log_interval=1)
    scalars = _scalars(tmp_path)
    assert scalars["train/loss"] == pytest.approx(scalars["train/bellman_residual"], rel=1e-5)


def test_dqn_with_the_callback_logs_the_same_names(tmp_path):
    model = DQN("MlpPolicy", "CartPole-v1", tensorboard_log=str(tmp_path), seed=0, train_freq=1, **SHORT)
    model.learn(1_000, log_interval=1, callback=BellmanResidualCallback(log_freq=5))
    scalars = _scalars(tmp_path)
    assert set(scalars) >= TRAIN_SCALARS
    assert all(value >= 0 for value in scalars["train/bellman_residual"])


def test_callback_rejects_non_dqn_models():
    from stable_baselines3 import PPO

    with pytest.raises(TypeError, match="DQN-family"):
        PPO("MlpPolicy", "CartPole-v1", n_steps=64).learn(64, callback=BellmanResidualCallback())
    with pytest.raises(ValueError, match="`log_freq` must be >= 1"):
        BellmanResidualCallback(log_freq=0)
