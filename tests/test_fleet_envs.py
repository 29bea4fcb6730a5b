import pickle
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import sb3_dbrm  # noqa: F401 (registers the sb3_dbrm/ ids)
from sb3_dbrm.envs.noisy import DEFAULT_NOISE_LEVEL, NOISY_ENVS
from sb3_dbrm.fleet.envs import (
    BATCHED_ENV_IDS,
    ActionNoise,
    BatchedFleetEnv,
    FleetEnv,
    SyncFleetEnv,
    make_fleet_env,
)
from sb3_dbrm.wrappers import RandomActionWrapper

# gymnasium's Acrobot squares numpy scalars with libm's pow, which rounds about 0.1% of squares one
# ulp away from x * x; over an episode that stays near 1e-10 in the state, one float32 ulp of an observation at
# most, hence Acrobot's tolerance; the other envs are bit-identical (the docs say so, the test holds them to it)
ACROBOT_TOLERANCE = {"rtol": 2.4e-7, "atol": 1e-9}  # 2 float32 ulps of the value, or 1e-9 near 0


def tolerance(env_id: str) -> dict[str, float]:
    """The tolerance of an env's observations: none but Acrobot's ulps."""
    return ACROBOT_TOLERANCE if "Acrobot" in env_id else {"rtol": 0.0, "atol": 0.0}


N_MEMBERS = 16
N_STEPS = 600
SEEDS = [1000 + 7 * k for k in range(N_MEMBERS)]
# noise of the members: low on the scripted ones (0-3), which must still reach their goal
MIXED_NOISE = [0.0, 0.05, 0.0, 0.05, *([0.1, 0.25, 0.5, 1.0, 0.0, 0.3] * 2)]


def balance(obs: np.ndarray) -> np.ndarray:
    """CartPole: push towards where the pole falls (balances for 500 steps, so episodes truncate)."""
    return (obs[:, 2] + 0.5 * obs[:, 3] > 0).astype(np.int64)


def pump_acrobot(obs: np.ndarray) -> np.ndarray:
    """Acrobot: torque along the second joint's velocity (reaches the height in about 100 steps)."""
    return np.where(obs[:, 5] > 0, 2, 0)


def pump_mountain_car(obs: np.ndarray) -> np.ndarray:
    """MountainCar: push along the velocity (reaches the flag in about 120 steps)."""
    return np.where(obs[:, 1] >= 0, 2, 0)


SCRIPTED: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "CartPole-v1": balance,
    "Acrobot-v1": pump_acrobot,
    "MountainCar-v0": pump_mountain_car,
}


def make_single(env_id: str, noise_level: float, max_episode_steps: int | None = None, **kwargs: Any) -> gym.Env:
    """The reference member: the single gymnasium env, noisy as the fleet's member is."""
    if max_episode_steps is not None:
        kwargs["max_episode_steps"] = max_episode_steps
    if env_id in NOISY_ENVS:
        return gym.make(env_id, noise_level=noise_level, **kwargs)
    env = gym.make(env_id, **kwargs)
    return RandomActionWrapper(env, noise_level) if noise_level > 0 else env


def compare_with_single_envs(
    env_id: str,
    noise_levels: list[float],
    n_steps: int = N_STEPS,
    max_episode_steps: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
    seeds: list[int] = SEEDS,
) -> tuple[FleetEnv, int, int]:
    """Step a fleet and its members' single envs side by side; return the fleet and the terminations and truncations."""
    fleet = make_fleet_env(env_id, seeds, noise_levels, max_episode_steps, env_kwargs)
    singles = [make_single(env_id, level, max_episode_steps, **(env_kwargs or {})) for level in fleet.noise_levels]
    scripted = SCRIPTED.get(NOISY_ENVS.get(env_id, env_id))
    rng = np.random.default_rng(0)
    obs = fleet.reset()
    expected_obs = np.stack([env.reset(seed=seed)[0] for env, seed in zip(singles, seeds, strict=True)])
    # a reset draws the same numbers as the single env's, so it is exact
    np.testing.assert_array_equal(obs, expected_obs)
    n_terminated = n_truncated = 0
    for _ in range(n_steps):
        actions = rng.integers(fleet.action_space.n, size=fleet.num_envs)
        if scripted is not None:
            actions[:4] = scripted(obs[:4])
        obs, rewards, terminated, truncated = fleet.step(actions)
        expected = [env.step(action) for env, action in zip(singles, actions, strict=True)]
        expected_obs = np.stack([step[0] for step in expected])
        np.testing.assert_allclose(obs, expected_obs, **tolerance(env_id))
        np.testing.assert_array_equal(rewards, [step[1] for step in expected])
        np.testing.assert_array_equal(terminated, [step[2] for step in expected])
        np.testing.assert_array_equal(truncated, [step[3] for step in expected])
        executed = [step[4].get("executed_action", action) for step, action in zip(expected, actions, strict=True)]
        np.testing.assert_array_equal(fleet.executed_actions, executed)
        assert obs.dtype == np.float32 and rewards.dtype == np.float64
        assert terminated.dtype == truncated.dtype == np.bool_
        done = terminated | truncated
        obs = fleet.reset(done)
        for k in np.flatnonzero(done):
            expected_obs[k] = singles[k].reset()[0]
        np.testing.assert_array_equal(obs[done], expected_obs[done])
        np.testing.assert_allclose(obs, expected_obs, **tolerance(env_id))
        n_terminated += int(terminated.sum())
        n_truncated += int(truncated.sum())
    return fleet, n_terminated, n_truncated


@pytest.mark.parametrize(
    "env_id, noise_levels",
    [
        ("CartPole-v1", [0.0] * N_MEMBERS),
        ("Acrobot-v1", [0.0] * N_MEMBERS),
        ("MountainCar-v0", [0.0] * N_MEMBERS),
        ("CartPole-v1", MIXED_NOISE),
        ("Acrobot-v1", MIXED_NOISE),
        ("MountainCar-v0", MIXED_NOISE),
        ("sb3_dbrm/NoisyCartPole-v1", MIXED_NOISE),
        ("sb3_dbrm/NoisyAcrobot-v1", MIXED_NOISE),
        ("sb3_dbrm/NoisyMountainCar-v0", MIXED_NOISE),
    ],
)
def test_batched_fleet_equals_single_envs_step_for_step(env_id: str, noise_levels: list[float]):
    fleet, n_terminated, n_truncated = compare_with_single_envs(env_id, noise_levels)
    assert isinstance(fleet, BatchedFleetEnv)
    # both ways an episode ends were compared
    assert n_terminated > 0 and n_truncated > 0


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Acrobot-v1", "MountainCar-v0"])
def test_resets_continue_each_members_generator_exactly(env_id: str):
    # many resets: Acrobot's float32 reset observation differs from a float64 one in ~0.05% of values
    fleet = make_fleet_env(env_id, SEEDS)
    singles = [gym.make(env_id) for _ in SEEDS]
    expected = np.stack([env.reset(seed=seed)[0] for env, seed in zip(singles, SEEDS, strict=True)])
    np.testing.assert_array_equal(fleet.reset(), expected)
    rng = np.random.default_rng(0)
    for _ in range(300):
        mask = rng.random(N_MEMBERS) < 0.5
        for k in np.flatnonzero(mask):
            expected[k] = singles[k].reset()[0]
        np.testing.assert_array_equal(fleet.reset(mask), expected)


def test_max_episode_steps_replaces_the_registered_limit():
    fleet, n_terminated, n_truncated = compare_with_single_envs("CartPole-v1", MIXED_NOISE, 100, max_episode_steps=30)
    assert fleet.max_episode_steps == 30 and n_terminated > 0 and n_truncated > 0


@pytest.mark.parametrize(
    "env_id, env_kwargs", [("CartPole-v1", {"sutton_barto_reward": True}), ("MountainCar-v0", {"goal_velocity": 0.02})]
)
def test_env_kwargs_the_batched_envs_honour(env_id: str, env_kwargs: dict[str, Any]):
    fleet, n_terminated, _ = compare_with_single_envs(env_id, MIXED_NOISE, 250, env_kwargs=env_kwargs)
    assert isinstance(fleet, BatchedFleetEnv) and n_terminated > 0


@pytest.mark.parametrize("env_id", BATCHED_ENV_IDS)
def test_batched_ids_have_the_single_envs_spaces_and_limit(env_id: str):
    fleet = make_fleet_env(env_id, [0, 1, 2])
    env = gym.make(env_id)
    assert isinstance(fleet, BatchedFleetEnv)
    assert fleet.num_envs == 3 and fleet.env_id == env_id
    assert fleet.observation_space == env.observation_space
    assert fleet.action_space == env.action_space
    assert fleet.max_episode_steps == env.spec.max_episode_steps
    assert fleet.noise_levels.shape == (3,) and fleet.noise_levels.dtype == np.float64
    assert fleet.reset().shape == (3, *env.observation_space.shape)
    assert fleet.state.shape == (3, fleet.state_dim) and fleet.state.dtype == np.float64


def test_noisy_ids_take_the_noise_from_env_kwargs_else_noise_levels_else_the_default():
    noisy = "sb3_dbrm/NoisyCartPole-v1"
    np.testing.assert_array_equal(make_fleet_env(noisy, [0, 1]).noise_levels, [DEFAULT_NOISE_LEVEL] * 2)
    np.testing.assert_array_equal(make_fleet_env(noisy, [0, 1], [0.2, 0.0]).noise_levels, [0.2, 0.0])
    np.testing.assert_array_equal(make_fleet_env(noisy, [0, 1], env_kwargs={"noise_level": 0.0}).noise_levels, [0.0] * 2)
    np.testing.assert_array_equal(make_fleet_env(noisy, [0, 1], 0.3, env_kwargs={"noise_level": 0.3}).noise_levels, [0.3] * 2)
    with pytest.raises(ValueError, match="noise_level"):
        make_fleet_env(noisy, [0, 1], 0.2, env_kwargs={"noise_level": 0.3})
    with pytest.raises(ValueError, match="noise_level"):
        make_fleet_env(noisy, [0, 1], env_kwargs={"noise_level": 1.5})
    # the plain id is noiseless unless told otherwise
    np.testing.assert_array_equal(make_fleet_env("CartPole-v1", [0, 1]).noise_levels, [0.0] * 2)


def test_the_default_noise_of_a_noisy_id_equals_gym_make_of_that_id():
    seeds = SEEDS[:4]
    fleet = make_fleet_env("sb3_dbrm/NoisyAcrobot-v1", seeds)
    singles = [gym.make("sb3_dbrm/NoisyAcrobot-v1") for _ in seeds]
    fleet.reset()
    for env, seed in zip(singles, seeds, strict=True):
        env.reset(seed=seed)
    rng = np.random.default_rng(1)
    for _ in range(100):
        actions = rng.integers(3, size=len(seeds))
        obs = fleet.step(actions)[0]
        expected = [env.step(action) for env, action in zip(singles, actions, strict=True)]
        np.testing.assert_allclose(obs, [step[0] for step in expected], **ACROBOT_TOLERANCE)
        np.testing.assert_array_equal(fleet.executed_actions, [step[4]["executed_action"] for step in expected])


def test_a_member_must_be_reset_before_stepping_and_after_its_episode_ended():
    fleet = make_fleet_env("CartPole-v1", [0, 1])
    with pytest.raises(RuntimeError, match="reset"):
        fleet.step(np.zeros(2, dtype=np.int64))
    first = fleet.reset(np.array([True, False]))
    np.testing.assert_array_equal(first[1], 0.0)  # not reset yet
    with pytest.raises(RuntimeError, match=r"\[1\]"):
        fleet.step(np.zeros(2, dtype=np.int64))
    obs = fleet.reset(np.array([False, True]))
    np.testing.assert_array_equal(obs[0], first[0])  # kept its observation
    terminated = np.zeros(2, dtype=bool)
    while not terminated[0]:
        obs, _, terminated, _ = fleet.step(np.zeros(2, dtype=np.int64))  # always left: the pole falls
        if terminated[1] and not terminated[0]:
            fleet.reset(np.array([False, True]))
    with pytest.raises(RuntimeError, match="ended"):
        fleet.step(np.zeros(2, dtype=np.int64))
    with pytest.raises(RuntimeError, match="ended"):
        fleet.sample_next(np.zeros(2, dtype=np.int64), np.random.default_rng())
    np.testing.assert_array_equal(fleet.reset(np.zeros(2, dtype=bool)), obs)
    fleet.reset(terminated)
    fleet.step(np.zeros(2, dtype=np.int64))


def test_state_is_a_read_only_float64_view():
    fleet = make_fleet_env("MountainCar-v0", [0, 1, 2])
    obs = fleet.reset()
    state = fleet.state
    assert state.shape == (3, 2) and state.dtype == np.float64
    np.testing.assert_array_equal(state.astype(np.float32), obs)
    with pytest.raises(ValueError):
        state[0, 0] = 0.0


def run(fleet: FleetEnv, n_steps: int, seed: int) -> list[np.ndarray]:
    """Step with random actions, resetting ended members; return everything the fleet returned."""
    rng = np.random.default_rng(seed)
    history = []
    for _ in range(n_steps):
        obs, rewards, terminated, truncated = fleet.step(rng.integers(fleet.action_space.n, size=fleet.num_envs))
        history += [obs, rewards, terminated, truncated, fleet.executed_actions.copy(), fleet.reset(terminated | truncated)]
    return history


def assert_same_history(first: list[np.ndarray], second: list[np.ndarray]) -> None:
    assert len(first) == len(second)
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a, b)


FLEETS: dict[str, Callable[[], FleetEnv]] = {
    "CartPole": lambda: make_fleet_env("CartPole-v1", SEEDS[:8], MIXED_NOISE[4:12]),
    "Acrobot": lambda: make_fleet_env("sb3_dbrm/NoisyAcrobot-v1", SEEDS[:8], max_episode_steps=60),
    "MountainCar": lambda: make_fleet_env("MountainCar-v0", SEEDS[:8], 1.0, max_episode_steps=50),
    "sync": lambda: make_fleet_env("sb3_dbrm/ChainMDP-v0", SEEDS[:8], MIXED_NOISE[4:12], max_episode_steps=4),
}


@pytest.mark.parametrize("name", FLEETS)
def test_set_state_restores_the_fleet_bit_for_bit_and_the_state_pickles(name: str):
    fleet = FLEETS[name]()
    fleet.reset()
    run(fleet, 40, seed=0)
    state = fleet.get_state()
    snapshot = pickle.dumps(state)
    # 300 steps use more than a block of each member's raw noise outputs
    after = run(fleet, 300, seed=1)
    # the state was copied: stepping did not change it
    assert pickle.dumps(state) == snapshot
    fleet.set_state(state)
    assert_same_history(run(fleet, 300, seed=1), after)
    other = FLEETS[name]()
    other.set_state(pickle.loads(snapshot))
    assert_same_history(run(other, 300, seed=1), after)


def test_set_state_refuses_the_state_of_another_fleet():
    state = make_fleet_env("CartPole-v1", [0, 1]).get_state()
    with pytest.raises(ValueError, match="members"):
        make_fleet_env("CartPole-v1", [0, 1, 2]).set_state(state)
    with pytest.raises(ValueError, match="CartPoleFleetEnv"):
        make_fleet_env("Acrobot-v1", [0, 1]).set_state(state)


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Acrobot-v1", "MountainCar-v0"])
def test_sample_next_without_noise_is_the_next_step(env_id: str):
    fleet = make_fleet_env(env_id, SEEDS[:8], max_episode_steps=40)
    fleet.reset()
    rng = np.random.default_rng(0)
    for _ in range(120):
        actions = rng.integers(fleet.action_space.n, size=fleet.num_envs)
        sampled = fleet.sample_next(actions, np.random.default_rng(1))
        obs, rewards, terminated, truncated = fleet.step(actions)
        for a, b in zip(sampled, (obs, rewards, terminated), strict=True):
            np.testing.assert_array_equal(a, b)
        fleet.reset(terminated | truncated)


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Acrobot-v1", "MountainCar-v0"])
def test_sample_next_changes_neither_the_state_nor_the_generators(env_id: str):
    sampled, plain = (make_fleet_env(env_id, SEEDS[:8], 0.3, max_episode_steps=40) for _ in range(2))
    sampled.reset()
    plain.reset()
    rng, noise_rng = np.random.default_rng(0), np.random.default_rng(1)
    for _ in range(300):
        actions = rng.integers(sampled.action_space.n, size=sampled.num_envs)
        for _ in range(2):
            sampled.sample_next(actions, noise_rng)
        first, second = sampled.step(actions), plain.step(actions)
        assert_same_history(list(first), list(second))
        np.testing.assert_array_equal(sampled.executed_actions, plain.executed_actions)
        done = first[2] | first[3]
        np.testing.assert_array_equal(sampled.reset(done), plain.reset(done))
    assert pickle.dumps(sampled.get_state()) == pickle.dumps(plain.get_state())


def test_sample_next_replaces_actions_at_the_noise_level_and_moves_by_the_executed_action():
    levels = np.array([0.0, 0.3] * 32)
    fleet = make_fleet_env("Acrobot-v1", list(range(64)), levels)
    noiseless = make_fleet_env("Acrobot-v1", list(range(64)))
    fleet.reset()
    noiseless.reset()
    rng = np.random.default_rng(2)
    commanded = np.ones(64, dtype=np.int64)
    executed = []
    for _ in range(100):
        obs, rewards, terminated, actions = fleet.sample_next(commanded, rng, return_executed=True)
        # the draw is the noiseless transition of the executed actions
        for a, b in zip((obs, rewards, terminated), noiseless.sample_next(actions, rng), strict=True):
            np.testing.assert_array_equal(a, b)
        executed.append(actions)
    executed = np.array(executed)
    assert np.all(executed[:, levels == 0] == 1)
    # a replaced action is uniform over {0, 1, 2}: P(0) = P(2) = p / 3
    noisy = executed[:, levels > 0].ravel()
    p, n = 0.3, noisy.size
    for action in (0, 2):
        frequency = np.mean(noisy == action)
        assert abs(frequency - p / 3) < 4 * np.sqrt(p / 3 * (1 - p / 3) / n)
    changed = np.mean(noisy != 1)
    assert abs(changed - 2 * p / 3) < 4 * np.sqrt(2 * p / 3 * (1 - 2 * p / 3) / n)


def test_action_noise_skips_a_rejected_lemire_draw_as_numpy_does():
    noise = ActionNoise([0], np.array([1.0]), spaces.Discrete(3))
    # raw outputs: u = 0 (replace), then a 32-bit draw of 0, which Lemire's method rejects for n = 3
    # (leftover 0 < 2**32 % 3), so the next 32-bit draw, the kept high half 0xC0000000, gives 3 * 0xC0000000 >> 32 = 2
    noise.buffer[0, :2] = [0, 0xC0000000 << 32]
    noise.position[0] = 0
    np.testing.assert_array_equal(noise.apply(np.array([1])), [2])
    assert noise.position[0] == 2 and not noise.has_upper[0]


def test_members_without_noise_own_no_noise_generator():
    fleet = make_fleet_env("CartPole-v1", [0, 1, 2, 3], [0.0, 0.2, 0.0, 1.0])
    assert len(fleet.get_state()["noise"]["generators"]) == 2


@pytest.mark.parametrize("max_episode_steps", [None, 3])
@pytest.mark.parametrize("noise_levels", [0.0, [0.0, 0.4, 1.0, 0.2]])
def test_other_ids_fall_back_to_single_envs_with_the_same_interface(
    noise_levels: float | list[float], max_episode_steps: int | None
):
    # the chain terminates after five steps; a limit of three truncates every episode instead
    fleet, n_terminated, n_truncated = compare_with_single_envs(
        "sb3_dbrm/ChainMDP-v0", noise_levels, 100, max_episode_steps=max_episode_steps, seeds=SEEDS[:4]
    )
    assert isinstance(fleet, SyncFleetEnv) and fleet.max_episode_steps == max_episode_steps
    assert (n_terminated > 0, n_truncated > 0) == (max_episode_steps is None, max_episode_steps is not None)
    fleet.close()


def test_env_kwargs_the_batched_env_cannot_honour_fall_back_to_single_envs():
    seeds = SEEDS[:4]
    fleet = make_fleet_env("sb3_dbrm/NoisyCartPole-v1", seeds, env_kwargs={"render_mode": "rgb_array"})
    batched = make_fleet_env("sb3_dbrm/NoisyCartPole-v1", seeds)
    assert isinstance(fleet, SyncFleetEnv) and isinstance(batched, BatchedFleetEnv)
    np.testing.assert_array_equal(fleet.noise_levels, batched.noise_levels)
    fleet.reset()
    batched.reset()
    assert_same_history(run(fleet, 100, seed=3), run(batched, 100, seed=3))
    fleet.close()


def test_a_non_discrete_action_space_is_a_type_error():
    with pytest.raises(TypeError, match="Box"):
        make_fleet_env("Pendulum-v1", [0, 1])


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"seeds": []}, "seeds"),
        ({"seeds": 3}, "seeds"),
        ({"seeds": [0, -1]}, "seeds"),
        ({"seeds": [0, 1.5]}, "seeds"),
        ({"seeds": [0, True]}, "seeds"),
        ({"noise_levels": [0.1]}, "noise_levels"),
        ({"noise_levels": [0.1, 0.2, 0.3]}, "noise_levels"),
        ({"noise_levels": 1.5}, "noise_levels"),
        ({"noise_levels": [0.1, -0.1]}, "noise_levels"),
        ({"noise_levels": float("nan")}, "noise_levels"),
        ({"noise_levels": [0.1, float("nan")]}, "noise_levels"),
        ({"noise_levels": True}, "noise_levels"),
        ({"noise_levels": [0.1, True]}, "noise_levels"),
        ({"noise_levels": "0.1"}, "noise_levels"),
        ({"noise_levels": [0.1, "0.1"]}, "noise_levels"),
        ({"max_episode_steps": 0}, "max_episode_steps"),
        ({"max_episode_steps": -5}, "max_episode_steps"),
        ({"max_episode_steps": 2.5}, "max_episode_steps"),
        ({"max_episode_steps": True}, "max_episode_steps"),
    ],
)
def test_bad_arguments_are_value_errors_naming_the_parameter(kwargs: dict[str, Any], name: str):
    arguments = {"env_id": "CartPole-v1", "seeds": [0, 1], **kwargs}
    with pytest.raises(ValueError, match=name):
        make_fleet_env(**arguments)


@pytest.mark.parametrize("env_id", ["CartPole-v1", "sb3_dbrm/ChainMDP-v0"])
def test_bad_actions_and_masks_are_value_errors(env_id: str):
    fleet = make_fleet_env(env_id, [0, 1])
    fleet.reset()
    for actions in (np.zeros(3, dtype=np.int64), np.zeros(2), np.array([0, 2])):
        with pytest.raises(ValueError, match="actions"):
            fleet.step(actions)
    for mask in (np.ones(3, dtype=bool), np.ones(2, dtype=np.int64)):
        with pytest.raises(ValueError, match="mask"):
            fleet.reset(mask)
