"""DoubleSampleWrapper: the second sample has the distribution of P(s, a), is independent of the first, and leaves it alone."""

import copy
import threading

import gymnasium as gym
import numpy as np
import pytest
from scipy import stats

import sb3_dbrm  # noqa: F401  (registers the envs)
from sb3_dbrm.determinism import expected_fraction_stochastic
from sb3_dbrm.envs.counterexamples import DASHED, baird_features
from sb3_dbrm.wrappers import SECOND_SAMPLE_KEY, DoubleSampleWrapper, RandomActionWrapper


class Opaque(gym.Wrapper):
    """A wrapper whose step state nobody declared: the double-sample wrapper must deep-copy."""


class Uncopyable(gym.Wrapper):
    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.lock = threading.Lock()


def four_sigma(p: float, n: int) -> float:
    return 4 * np.sqrt(p * (1 - p) / n)


def test_known_envs_are_snapshotted_others_copied_and_uncopyable_ones_refused():
    for env_id in ("CartPole-v1", "Acrobot-v1", "MountainCar-v0", "sb3_dbrm/NoisyCartPole-v1", "sb3_dbrm/BairdStar-v0"):
        wrapped = DoubleSampleWrapper(RandomActionWrapper(gym.make(env_id), 0.2))
        assert wrapped.snapshot == "state" and not wrapped.undeclared, wrapped.undeclared
    opaque = DoubleSampleWrapper(Opaque(gym.make("CartPole-v1")))
    assert opaque.snapshot == "copy" and opaque.undeclared == [f"{__name__}.Opaque"]
    with pytest.raises(TypeError, match=r"cannot be deep-copied.*register_step_state"):
        DoubleSampleWrapper(Uncopyable(gym.make("CartPole-v1")))


def _rollout(env: gym.Env, n_steps: int, seed: int) -> tuple[list, list]:
    """Steps with seeded commanded actions, resetting (unseeded) at episode ends: the trajectory and the infos."""
    rng = np.random.default_rng(seed + 1)
    obs, _ = env.reset(seed=seed)
    trajectory, infos = [obs], []
    for _ in range(n_steps):
        obs, reward, terminated, truncated, info = env.step(int(rng.integers(env.action_space.n)))
        trajectory.append((obs, reward, terminated, truncated, info.get("executed_action")))
        infos.append(info)
        if terminated or truncated:
            obs, _ = env.reset()
            trajectory.append(obs)
    return trajectory, infos


def _same(a: list, b: list) -> bool:
    return len(a) == len(b) and all(
        np.array_equal(x, y) if isinstance(x, np.ndarray) else all(np.array_equal(u, v) for u, v in zip(x, y, strict=True))
        for x, y in zip(a, b, strict=True)
    )


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Acrobot-v1", "MountainCar-v0", "sb3_dbrm/BairdStar-v0"])
@pytest.mark.parametrize("opaque", [False, True], ids=["state", "copy"])
def test_the_first_trajectory_is_the_one_without_the_wrapper(env_id, opaque):
    # BairdStar draws its dashed transitions from the env's own np_random: the second sample must not consume it
    def make():
        env = gym.make(env_id)
        return RandomActionWrapper(Opaque(env) if opaque else env, 0.3)

    wrapped = DoubleSampleWrapper(make())
    assert wrapped.snapshot == ("copy" if opaque else "state"), wrapped.undeclared
    with_second, infos = _rollout(wrapped, 600, seed=3)
    without, _ = _rollout(make(), 600, seed=3)
    assert _same(with_second, without)
    # and replaying the executed actions on the bare env reproduces it
    bare = gym.make(env_id)
    obs, _ = bare.reset(seed=3)
    replayed = [obs]
    for step in with_second[1:]:
        if isinstance(step, np.ndarray):  # a reset
            obs, _ = bare.reset()
            replayed.append(obs)
        else:
            obs, reward, terminated, truncated, _ = bare.step(step[4])
            replayed.append((obs, reward, terminated, truncated, step[4]))
    assert _same(replayed, with_second)
    # the second samples differ from the first where the noise differed, so they did come from elsewhere
    seconds = np.array([info[SECOND_SAMPLE_KEY]["next_observation"] for info in infos])
    firsts = np.array([step[0] for step in with_second[1:] if not isinstance(step, np.ndarray)])
    assert (seconds != firsts).any(axis=1).mean() > 0.1


def test_deterministic_dynamics_give_the_second_sample_equal_to_the_first():
    env = DoubleSampleWrapper(gym.make("CartPole-v1"))
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    ended = False
    for _ in range(300):
        obs, reward, terminated, truncated, info = env.step(int(rng.integers(2)))
        second = info[SECOND_SAMPLE_KEY]
        assert np.array_equal(second["next_observation"], obs)
        assert (second["reward"], second["terminated"], second["truncated"]) == (reward, terminated, truncated)
        if terminated or truncated:
            ended = True
            env.reset()
    assert ended


@pytest.mark.parametrize("opaque", [False, True], ids=["state", "copy"])
def test_under_action_noise_the_second_sample_has_the_noise_statistics_and_is_independent(opaque):
    # MountainCar is deterministic, so s' and s'' each reveal the executed action: 1 - p + p/n the commanded one,
    # p/n each other, and the pair (s', s'') independent: P(s' != s'') = 1 - Σ P(action)², the check's formula for 2 clones
    p, n_actions, n_steps = 0.5, 3, 3_000
    base = gym.make("MountainCar-v0")
    env = DoubleSampleWrapper(RandomActionWrapper(Opaque(base) if opaque else base, p))
    env.reset(seed=0)
    rng = np.random.default_rng(1)
    pairs = []  # (executed offset of s', executed offset of s'') relative to the commanded action
    for _ in range(n_steps):
        commanded = int(rng.integers(n_actions))
        candidates = []
        for action in range(n_actions):  # the next state each action would give, from a copy of the bare env
            clone = copy.deepcopy(base.unwrapped)
            candidates.append(clone.step(action)[0])
        obs, _, terminated, truncated, info = env.step(commanded)
        if len({tuple(c) for c in candidates}) == n_actions:  # skip states where actions coincide (at the wall)
            which = [
                next(a for a in range(n_actions) if np.array_equal(candidates[a], x))
                for x in (obs, info[SECOND_SAMPLE_KEY]["next_observation"])
            ]
            pairs.append([(a - commanded) % n_actions for a in which])
        if terminated or truncated:
            env.reset()
    pairs = np.array(pairs)
    n = len(pairs)
    assert n > 0.9 * n_steps
    commanded_probability = 1 - p + p / n_actions
    for column in (0, 1):
        assert abs((pairs[:, column] == 0).mean() - commanded_probability) < four_sigma(commanded_probability, n)
    differ = expected_fraction_stochastic(p, n_actions, 2)
    assert abs((pairs[:, 0] != pairs[:, 1]).mean() - differ) < four_sigma(differ, n)
    table = np.histogram2d(pairs[:, 0], pairs[:, 1], bins=[np.arange(n_actions + 1)] * 2)[0]
    assert stats.chi2_contingency(table).pvalue > 1e-3


@pytest.mark.parametrize("opaque", [False, True], ids=["state", "copy"])
def test_an_env_own_randomness_is_redrawn_for_the_second_sample(opaque):
    # Baird's star: the dashed action moves to one of six states drawn from the env's np_random
    base = gym.make("sb3_dbrm/BairdStar-v0")
    env = DoubleSampleWrapper(Opaque(base) if opaque else base)
    features = baird_features()
    env.reset(seed=0)
    pairs = []
    for _ in range(1_800):
        _, _, _, truncated, info = env.step(DASHED)
        second = info[SECOND_SAMPLE_KEY]["next_observation"]
        pairs.append((info["state"], int(np.flatnonzero((features == second).all(axis=1))[0])))
        if truncated:
            env.reset()
    pairs = np.array(pairs)
    table = np.histogram2d(pairs[:, 0], pairs[:, 1], bins=[np.arange(7)] * 2)[0][:6, :6]
    assert stats.chisquare(table.sum(axis=0)).pvalue > 1e-3  # s'' uniform over the six upper states
    assert stats.chi2_contingency(table).pvalue > 1e-3  # and independent of s'


def test_seeded_second_samples_are_reproducible_and_the_seed_changes_them():
    def seconds(seed: int) -> np.ndarray:
        env = DoubleSampleWrapper(RandomActionWrapper(gym.make("MountainCar-v0"), 0.5))
        env.reset(seed=seed)
        return np.array([env.step(1)[4][SECOND_SAMPLE_KEY]["next_observation"] for _ in range(50)])

    assert np.array_equal(seconds(0), seconds(0))
    assert not np.array_equal(seconds(0), seconds(1))


def test_rl_zoo3s_patched_time_limit_is_snapshotted_like_gymnasiums():
    # importing rl-zoo3 (the zoo bridge, or any test module that does) swaps gymnasium's TimeLimit for its subclass
    pytest.importorskip("rl_zoo3.gym_patches")
    env = gym.make("CartPole-v1", max_episode_steps=8)
    assert type(env).__name__ == "PatchedTimeLimit"
    wrapped = DoubleSampleWrapper(env)
    assert wrapped.snapshot == "state", wrapped.undeclared
    wrapped.reset(seed=0)
    for step in range(1, 9):  # alternating pushes keep the pole up past the limit
        _, _, terminated, truncated, info = wrapped.step(step % 2)
        assert not terminated and env.get_wrapper_attr("_elapsed_steps") == step
        assert info[SECOND_SAMPLE_KEY]["truncated"] == truncated == (step == 8)
