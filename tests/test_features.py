"""Everything DQN works with, DBRM and PNormDBRM work with: a few hundred steps each."""

import numpy as np
import pytest
import torch as th
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import BitFlippingEnv, FakeImageEnv, SimpleMultiObsEnv
from stable_baselines3.common.utils import LinearSchedule
from stable_baselines3.common.vec_env import VecNormalize

from sb3_dbrm import DBRM, PNormDBRM

ALGOS = [DBRM, PNormDBRM]
SHORT = dict(learning_starts=50, buffer_size=1_000, batch_size=16)


def _params(model) -> th.Tensor:
    return th.nn.utils.parameters_to_vector(model.policy.parameters()).detach().clone()


def _learns(model, steps: int = 200) -> None:
    before = _params(model)
    model.learn(steps)
    assert model._n_updates > 0
    assert not th.equal(before, _params(model))


@pytest.mark.parametrize("model_class", ALGOS)
def test_cnn_policy(model_class):
    env = FakeImageEnv(screen_height=36, screen_width=36, n_channels=1, discrete=True)
    _learns(model_class("CnnPolicy", env, **SHORT, policy_kwargs=dict(features_extractor_kwargs=dict(features_dim=32))), 100)


@pytest.mark.parametrize("model_class", ALGOS)
def test_multi_input_policy(model_class):
    _learns(model_class("MultiInputPolicy", SimpleMultiObsEnv(random_start=True), **SHORT))


def test_dict_observations_use_one_forward_pass():
    model = DBRM("MultiInputPolicy", SimpleMultiObsEnv(random_start=True), **SHORT)
    model.learn(100)
    calls = []
    model.q_net.register_forward_hook(lambda module, args, output: calls.append(output.shape[0]))
    model.train(gradient_steps=1, batch_size=16)
    assert calls == [32]


@pytest.mark.parametrize("model_class", ALGOS)
def test_several_envs(model_class):
    _learns(model_class("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=0), **SHORT))


@pytest.mark.parametrize("model_class", ALGOS)
def test_n_step_returns(model_class):
    model = model_class("MlpPolicy", "CartPole-v1", n_steps=3, **SHORT)
    _learns(model)
    assert type(model.replay_buffer).__name__ == "NStepReplayBuffer"


@pytest.mark.parametrize("model_class", ALGOS)
def test_optimize_memory_usage(model_class):
    model = model_class(
        "MlpPolicy",
        "CartPole-v1",
        optimize_memory_usage=True,
        replay_buffer_kwargs=dict(handle_timeout_termination=False),
        **SHORT,
    )
    _learns(model)
    assert model.replay_buffer.optimize_memory_usage and not hasattr(model.replay_buffer, "next_observations")


def test_timeouts_bootstrap_by_default_and_can_be_terminal():
    def timeouts(**kwargs):
        # CartPole with a 10-step limit: random play reaches it often
        env = make_vec_env("CartPole-v1", n_envs=1, seed=0, env_kwargs=dict(max_episode_steps=10))
        model = DBRM("MlpPolicy", env, learning_starts=10**6, **kwargs)
        model.learn(300)
        buffer = model.replay_buffer
        return buffer.timeouts[: buffer.pos].sum(), buffer.dones[: buffer.pos].sum()

    default_timeouts, dones = timeouts()
    assert 0 < default_timeouts <= dones
    # "timeout is terminal": the buffer stops distinguishing truncations from terminations
    assert timeouts(replay_buffer_kwargs=dict(handle_timeout_termination=False))[0] == 0


@pytest.mark.parametrize("model_class", ALGOS)
def test_vec_normalize(model_class):
    env = VecNormalize(make_vec_env("CartPole-v1", n_envs=1, seed=0))
    _learns(model_class("MlpPolicy", env, **SHORT))


@pytest.mark.parametrize("model_class", ALGOS)
def test_her_replay_buffer(model_class):
    env = BitFlippingEnv(n_bits=4, continuous=False, max_steps=4)
    model = model_class(
        "MultiInputPolicy",
        env,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs=dict(n_sampled_goal=2, goal_selection_strategy="future"),
        **SHORT,
    )
    _learns(model)


@pytest.mark.parametrize("model_class", ALGOS)
def test_train_freq_in_episodes_and_all_gradient_steps(model_class):
    model = model_class("MlpPolicy", "CartPole-v1", train_freq=(1, "episode"), gradient_steps=-1, **SHORT)
    model.learn(300)
    # After each episode, one gradient step per step of that episode, once more than learning_starts (50) steps are in
    lengths = [int(info["l"]) for info in model.ep_info_buffer]
    ends = np.cumsum(lengths)
    assert ends[-1] == model.num_timesteps >= 300
    assert model._n_updates == sum(length for length, end in zip(lengths, ends, strict=True) if end > 50) > 0


@pytest.mark.parametrize("model_class", ALGOS)
def test_learning_rate_schedule(model_class):
    model = model_class("MlpPolicy", "CartPole-v1", learning_rate=LinearSchedule(1e-3, 1e-5, 1.0), **SHORT)
    model.learn(300)
    assert model.policy.optimizer.param_groups[0]["lr"] < 1e-3


@pytest.mark.parametrize("model_class", ALGOS)
def test_save_load_and_continue(model_class, tmp_path):
    kwargs = dict(residual_weight=0.5, **SHORT)
    if model_class is PNormDBRM:
        kwargs["p"] = 6.0
    else:
        kwargs["loss"] = "huber"
    model = model_class("MlpPolicy", "CartPole-v1", seed=0, **kwargs)
    model.learn(200)
    model.save(tmp_path / "model")
    loaded = model_class.load(tmp_path / "model", env=make_vec_env("CartPole-v1", n_envs=1))
    assert loaded.residual_weight == 0.5 and loaded.loss == model.loss
    if model_class is PNormDBRM:
        assert loaded.p == 6.0
    assert loaded.tau is None and loaded.target_update_interval is None
    obs = np.stack([loaded.observation_space.sample() for _ in range(5)])
    assert np.array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    assert th.equal(_params(model), _params(loaded))
    # Continued training
    updates = loaded._n_updates
    loaded.learn(100, reset_num_timesteps=False)
    assert loaded._n_updates > updates and loaded.num_timesteps == 300


@pytest.mark.parametrize("model_class", ALGOS)
def test_get_and_set_parameters(model_class):
    source = model_class("MlpPolicy", "CartPole-v1", seed=1, **SHORT)
    source.learn(150)
    target = model_class("MlpPolicy", "CartPole-v1", seed=2, **SHORT)
    assert not th.equal(_params(source), _params(target))
    target.set_parameters(source.get_parameters())
    assert th.equal(_params(source), _params(target))


@pytest.mark.parametrize("model_class", ALGOS)
def test_callbacks_and_progress_bar(model_class, tmp_path):
    eval_env = make_vec_env("CartPole-v1", n_envs=1, seed=5)
    callbacks = [
        CheckpointCallback(save_freq=100, save_path=str(tmp_path)),
        EvalCallback(eval_env, eval_freq=100, n_eval_episodes=2, log_path=str(tmp_path)),
    ]
    model_class("MlpPolicy", "CartPole-v1", **SHORT).learn(200, callback=callbacks, progress_bar=True)
    assert len(list(tmp_path.glob("rl_model_*_steps.zip"))) == 2
    assert (tmp_path / "evaluations.npz").exists()


@pytest.mark.parametrize("model_class", ALGOS)
def test_cpu(model_class):
    model = model_class("MlpPolicy", "CartPole-v1", device="cpu", **SHORT)
    _learns(model)
    assert model._train_stats.device.type == "cpu"


@pytest.mark.skipif(not th.cuda.is_available(), reason="needs a CUDA device")
@pytest.mark.parametrize("model_class", ALGOS)
def test_cuda(model_class):
    model = model_class("MlpPolicy", "CartPole-v1", device="cuda", **SHORT)
    _learns(model)
    assert model._train_stats.device.type == "cuda"
