import dataclasses

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback
from stable_baselines3.common.env_util import make_vec_env
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from sb3_dbrm import DBRM, PNormDBRM
from sb3_dbrm.callbacks import ThesisEvalCallback
from sb3_dbrm.offline import DatasetError, TransitionDataset, collect_dataset, to_replay_buffer, train_offline

ALGORITHMS = {DQN: dict(target_update_interval=10), DBRM: {}, PNormDBRM: dict(p=6)}
SAME_SCALARS = {"train/loss", "train/bellman_residual", "train/q_mean", "train/n_updates", "eval/mc_return"}


class NoInteraction(gym.Wrapper):
    """An environment that must never be used: only its spaces are."""

    def step(self, action):
        raise AssertionError("train_offline stepped the environment")

    def reset(self, **kwargs):
        raise AssertionError("train_offline reset the environment")


def _untouchable_env():
    return make_vec_env(lambda: NoInteraction(gym.make("CartPole-v1")), n_envs=1)


@pytest.fixture(scope="module")
def dataset():
    collector = DQN("MlpPolicy", "CartPole-v1", seed=0, learning_starts=100, buffer_size=1_000)
    return collect_dataset(collector, 400, learn=True, seed=0)


def test_collect_while_learning(dataset, tmp_path):
    assert len(dataset) == 400
    assert dataset.observations.shape == dataset.next_observations.shape == (400, 4)
    assert dataset.metadata["learn"] and dataset.metadata["collector"] == "DQN"
    assert dataset.metadata["env_id"] == "CartPole-v1" and dataset.metadata["exploration"]["initial_eps"] == 1.0
    # consecutive transitions chain, except across episode ends
    ends = dataset.terminated | dataset.truncated
    assert dataset.metadata["n_episodes"] == ends.sum() > 0
    np.testing.assert_array_equal(dataset.next_observations[:-1][~ends[:-1]], dataset.observations[1:][~ends[:-1]])

    dataset.save(tmp_path / "data.npz")
    loaded = TransitionDataset.load(tmp_path / "data.npz")
    for name in ("observations", "actions", "rewards", "next_observations", "terminated", "truncated"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(dataset, name))
    assert loaded.observation_space == dataset.observation_space and loaded.action_space == dataset.action_space
    assert loaded.metadata == dataset.metadata


def test_collect_with_a_fixed_policy_and_random_actions():
    model = DBRM("MlpPolicy", "CartPole-v1", seed=0)
    greedy = collect_dataset(model, 300, random_action_prob=0.0, seed=1)
    predicted, _ = model.predict(greedy.observations, deterministic=True)
    np.testing.assert_array_equal(greedy.actions, predicted)

    noisy = collect_dataset(model, 300, random_action_prob=0.6, seed=1, metadata={"name": "exploration buffer"})
    predicted, _ = model.predict(noisy.observations, deterministic=True)
    # a random action differs from the greedy one half the time (2 actions): 0.6 * 0.5
    assert np.mean(noisy.actions != predicted) == pytest.approx(0.3, abs=0.08)
    assert noisy.metadata["random_action_prob"] == 0.6 and noisy.metadata["name"] == "exploration buffer"
    again = collect_dataset(model, 300, random_action_prob=0.6, seed=1)
    np.testing.assert_array_equal(again.observations, noisy.observations)
    with pytest.raises(ValueError, match="own schedule"):
        collect_dataset(model, 10, learn=True, random_action_prob=0.6)


@pytest.mark.parametrize("model_class", list(ALGORITHMS))
def test_train_offline_touches_no_env_and_logs_the_same_scalars(model_class, dataset, tmp_path):
    model = model_class("MlpPolicy", _untouchable_env(), seed=0, tensorboard_log=str(tmp_path), **ALGORITHMS[model_class])
    evaluation = ThesisEvalCallback("CartPole-v1", n_evals=3, n_episodes=3)
    checkpoints = CheckpointCallback(save_freq=40, save_path=str(tmp_path / "checkpoints"))
    train_offline(model, dataset, 80, callback=[evaluation, checkpoints], log_interval=20)

    assert model.num_timesteps == model._n_updates == 80
    assert [timestep for timestep, _ in evaluation.evaluations] == [0, 40, 80]
    assert model.replay_buffer.size() == len(dataset)
    assert sorted(path.name for path in (tmp_path / "checkpoints").iterdir()) == [
        "rl_model_40_steps.zip",
        "rl_model_80_steps.zip",
    ]
    (run_dir,) = [path for path in tmp_path.iterdir() if path.is_dir() and path.name.endswith("_offline_1")]
    events = EventAccumulator(str(run_dir))
    events.Reload()
    assert set(events.Tags()["scalars"]) >= SAME_SCALARS
    assert [event.step for event in events.Scalars("train/loss")] == [20, 40, 60, 80]


def test_dqn_target_network_updates_every_interval_of_gradient_steps(dataset):
    model = DQN("MlpPolicy", _untouchable_env(), seed=0, target_update_interval=10)

    class TargetIsOnline(BaseCallback):
        def __init__(self):
            super().__init__()
            self.steps: list[int] = []

        def _on_step(self):
            same = all(th.equal(a, b) for a, b in zip(model.q_net.parameters(), model.q_net_target.parameters(), strict=True))
            if same:
                self.steps.append(self.num_timesteps)
            return True

    recorder = TargetIsOnline()
    train_offline(model, dataset, 35, callback=recorder)
    assert recorder.steps == [10, 20, 30]


def test_train_offline_from_a_path(dataset, tmp_path):
    dataset.save(tmp_path / "data.npz")
    model = DBRM("MlpPolicy", _untouchable_env(), seed=0)
    train_offline(model, tmp_path / "data.npz", 5)
    assert model._n_updates == 5


def test_spaces_must_match(dataset):
    with pytest.raises(ValueError, match="observation space"):
        train_offline(DBRM("MlpPolicy", "Acrobot-v1"), dataset, 5)
    wrong_actions = dataclasses.replace(dataset, action_space=spaces.Discrete(3))
    with pytest.raises(ValueError, match="action space"):
        train_offline(DBRM("MlpPolicy", "CartPole-v1"), wrong_actions, 5)


@pytest.mark.parametrize("handle_timeout_termination", [True, False])
def test_replay_buffer_holds_the_dataset(dataset, handle_timeout_termination):
    truncated = dataclasses.replace(dataset, truncated=np.arange(len(dataset)) % 50 == 49)
    model = DBRM("MlpPolicy", "CartPole-v1", replay_buffer_kwargs=dict(handle_timeout_termination=handle_timeout_termination))
    buffer = to_replay_buffer(model, truncated)
    assert buffer.full and buffer.size() == len(dataset)
    np.testing.assert_array_equal(buffer.observations[:, 0], dataset.observations)
    samples = buffer._get_samples(np.arange(len(dataset)))
    # a time-limit truncation bootstraps unless the model treats it as terminal
    expected = dataset.terminated | (truncated.truncated & (not handle_timeout_termination))
    np.testing.assert_array_equal(samples.dones.numpy().ravel(), expected)


def _with(dataset, name, index, value):
    array = getattr(dataset, name).copy()
    array[index] = value
    return array


@pytest.mark.parametrize(
    "name,index,value,message",
    [
        (
            "rewards",
            [3, 7, 9],
            np.nan,
            r"`rewards`: 3 of 400 transitions hold NaN or infinite values \(the first at index 3\)",
        ),
        ("observations", (2, 1), np.inf, r"`observations`: 1 of 400 transitions hold NaN or infinite values"),
        ("next_observations", (5, 0), -np.inf, r"`next_observations`: 1 of 400 transitions hold NaN"),
        (
            "actions",
            [5, 6],
            7,
            r"`actions`: 2 of 400 are not actions of Discrete\(2\) \(integers from 0 to 1; the first bad one is 7 at index 5",
        ),
        ("actions", 0, -1, r"`actions`: 1 of 400 are not actions of Discrete\(2\)"),
    ],
)
def test_garbage_is_refused_in_memory_and_on_load(dataset, name, index, value, message, tmp_path):
    with pytest.raises(DatasetError, match=message):
        dataclasses.replace(dataset, **{name: _with(dataset, name, index, value)})
    # written around the checks, as another program might: refused on load, naming the file
    dataset.save(tmp_path / "data.npz")
    arrays = dict(np.load(tmp_path / "data.npz"))
    arrays[name] = _with(dataset, name, index, value)
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(DatasetError, match=r"bad\.npz: " + message):
        train_offline(DBRM("MlpPolicy", "CartPole-v1"), tmp_path / "bad.npz", 5)


def test_files_that_are_not_datasets_are_named(dataset, tmp_path):
    (tmp_path / "garbage.npz").write_bytes(np.random.default_rng(0).bytes(300))
    with pytest.raises(DatasetError, match=r"garbage.npz: not a dataset \(an .npz file, a zip archive of arrays"):
        TransitionDataset.load(tmp_path / "garbage.npz")
    np.savez(tmp_path / "partial.npz", observations=dataset.observations, actions=dataset.actions)
    with pytest.raises(
        DatasetError,
        match=r"partial.npz: .* it lacks rewards, next_observations, .*format_version \(it holds: observations, actions\)",
    ):
        TransitionDataset.load(tmp_path / "partial.npz")
    with pytest.raises(FileNotFoundError, match=r"none\.npz: no such dataset file"):
        TransitionDataset.load(tmp_path / "none.npz")
    dataset.save(tmp_path / "data.npz")
    arrays = dict(np.load(tmp_path / "data.npz"))
    np.savez(tmp_path / "v2.npz", **{**arrays, "format_version": np.array(2)})
    with pytest.raises(DatasetError, match="dataset format version 2, this code reads version 1"):
        TransitionDataset.load(tmp_path / "v2.npz")
    np.savez(tmp_path / "space.npz", **{**arrays, "action_space": np.array('{"type": "Tuple"}')})
    with pytest.raises(DatasetError, match=r"space\.npz: unknown space type 'Tuple'"):
        TransitionDataset.load(tmp_path / "space.npz")
    np.savez(tmp_path / "flags.npz", **{**arrays, "terminated": arrays["terminated"].astype(np.float32)})
    with pytest.raises(DatasetError, match="`terminated`: expected booleans, got an array of dtype float32"):
        TransitionDataset.load(tmp_path / "flags.npz")
    with pytest.raises(DatasetError, match="`rewards` has 399 transitions, `observations` has 400"):
        dataclasses.replace(dataset, rewards=dataset.rewards[:-1])
