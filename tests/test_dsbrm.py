"""DSBRM: unbiased where DBRM is biased, DBRM itself where the dynamics are deterministic, and SB3's options."""

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import BitFlippingEnv, FakeImageEnv, SimpleMultiObsEnv
from stable_baselines3.common.vec_env import VecNormalize

from sb3_dbrm import DBRM, DSBRM
from sb3_dbrm.common.buffers import DoubleSampleReplayBuffer, DoubleSampleReplayBufferSamples
from sb3_dbrm.common.thesis import THESIS_HYPERPARAMS
from sb3_dbrm.wrappers import DoubleSampleWrapper, RandomActionWrapper

SHORT = dict(learning_starts=50, buffer_size=1_000, batch_size=16)
GAMMA = 0.9
TERMINAL = 4
R = {1: 2.0, 2: 0.0, 3: 0.9}  # reward of action 0 in the end states; action 1 gets one less
# P(s' | s, a) of the non-terminal transitions: from 0, action 0 is a coin flip between 1 and 2, action 1 goes to 3
P = {(0, 0): {1: 0.5, 2: 0.5}, (0, 1): {3: 1.0}}
PAIRS = [(s, a) for s in range(4) for a in range(2)]


class RiskyChoiceEnv(gym.Env):
    """
    State 0: action 0 is a coin flip to state 1 (worth 2) or 2 (worth 0), action 1 goes surely to 3 (worth 0.9).

    States 1-3 end the episode with reward R[s] for action 0 and R[s] - 1 for action 1. With γ = 0.9,
    Q*(0, ·) = (0.9, 0.81) and Q*(s, ·) = (R[s], R[s] - 1) elsewhere.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self) -> None:
        self.observation_space = spaces.Discrete(5)
        self.action_space = spaces.Discrete(2)
        self.state = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[int, dict]:
        super().reset(seed=seed)
        self.state = int(self.np_random.integers(4))  # every (s, a) is in the data
        return self.state, {}

    def step(self, action: int) -> tuple[int, float, bool, bool, dict]:
        if self.state == 0:
            self.state = (1 if self.np_random.random() < 0.5 else 2) if action == 0 else 3
            return self.state, 0.0, False, False, {}
        reward = R[self.state] - action
        self.state = TERMINAL
        return self.state, reward, True, False, {}


Q_STAR = np.array([[0.9, 0.81], [2.0, 1.0], [0.0, -1.0], [0.9, -0.1]])


def dbrm_fixed_point() -> np.ndarray:
    """
    The minimizer of DBRM's expected objective E[δ²] with (s, a) uniform, in closed form.

    Only Q(1, 0) = m1 and Q(2, 0) = m2 (the maxima after the coin flip) feel the variance term: with x = Q(0, 0),
    E[δ²] = ... + (m1 - 2)² + m2² + ½ (x - γ m1)² + ½ (x - γ m2)², minimized at x = γ (m1 + m2) / 2, where the
    last two terms are γ² (m1 - m2)² / 4; then m1 + m2 = 2 and m1 - m2 = 4 / (2 + γ²): the two values are pulled
    together (1.712 and 0.288 instead of 2 and 0), Q(0, 0) = 0.9 stays Q*'s by symmetry.
    """
    gap = 2 * (R[1] - R[2]) / (2 + GAMMA**2)
    q = Q_STAR.copy()
    q[1, 0], q[2, 0] = (R[1] + R[2] + gap) / 2, (R[1] + R[2] - gap) / 2
    q[0, 0] = GAMMA * (q[1, 0] + q[2, 0]) / 2
    return q


def _outcomes(s: int, a: int) -> dict[int, float]:
    return P.get((s, a), {TERMINAL: 1.0})


def _reward(s: int, a: int) -> float:
    return 0.0 if s == 0 else R[s] - a


def _batch(rows: list[tuple[int, int, int, int]]) -> DoubleSampleReplayBufferSamples:
    """Rows (s, a, s', s'') as a batch; reward and termination follow from (s, a)."""
    s, a, s1, s2 = (th.tensor([[float(row[i])] for row in rows]) for i in range(4))
    reward = th.tensor([[_reward(row[0], row[1])] for row in rows])
    done = th.tensor([[float(row[0] != 0)] for row in rows])
    return DoubleSampleReplayBufferSamples(s, a, s1, done, reward, None, s2, done, reward)


def exact_batch(double: bool) -> DoubleSampleReplayBufferSamples:
    """
    Every (s, a) with equal weight and every (s', s'') with its probability: the empirical loss is the expected one.

    ``double``: s' and s'' independent (DSBRM's data); otherwise s'' = s' (so the loss is DBRM's, see the next test).
    """
    rows = []
    for s, a in PAIRS:
        outcomes = list(_outcomes(s, a).items())
        # four rows per (s, a): the outcome pairs, each repeated by its probability (a coin flip: ¼ each)
        pairs = [(x, y) for x, _ in outcomes for y, _ in outcomes] if double else [(x, x) for x, _ in outcomes]
        rows += [(s, a, x, y) for x, y in pairs for _ in range(4 // len(pairs))]
    return _batch(rows)


def _tabular_model() -> DSBRM:
    # no hidden layer on one-hot observations: Q(s, a) = W[a, s] + b[a], any table
    return DSBRM("MlpPolicy", RiskyChoiceEnv(), gamma=GAMMA, policy_kwargs=dict(net_arch=[]), seed=0)


def _minimize(model: DSBRM, batch: DoubleSampleReplayBufferSamples) -> np.ndarray:
    optimizer = th.optim.Adam(model.q_net.parameters(), lr=0.05)
    for _ in range(1_500):
        optimizer.zero_grad()
        model._batch_loss(batch)[0].backward()
        optimizer.step()
    with th.no_grad():
        return model.q_net(th.arange(4.0).reshape(-1, 1)).numpy()


def test_the_fixed_points_dsbrm_finds_q_star_and_dbrm_the_biased_one():
    # stated tolerance: 1e-3 on every Q(s, a); the two answers are 0.29 apart at Q(1, 0) and Q(2, 0)
    assert np.abs(_minimize(_tabular_model(), exact_batch(double=True)) - Q_STAR).max() < 1e-3
    biased = dbrm_fixed_point()
    assert np.abs(biased - Q_STAR).max() > 0.28
    assert np.abs(_minimize(_tabular_model(), exact_batch(double=False)) - biased).max() < 1e-3


def _exact_squared_bellman_error(q_net: th.nn.Module) -> th.Tensor:
    """E_(s,a)[(f(s,a) - (Tf)(s,a))²] with (Tf)(s,a) = r + γ Σ_s' P(s'|s,a) max_a' f(s',a') from the known P."""
    q = q_net(th.arange(5.0).reshape(-1, 1))
    v = q.max(dim=1).values
    errors = []
    for s, a in PAIRS:
        expected_next = sum(p * (0.0 if x == TERMINAL else v[x]) for x, p in _outcomes(s, a).items())
        errors.append(q[s, a] - _reward(s, a) - GAMMA * expected_next)
    return th.stack(errors).square().mean()


def _sampled_batch(rng: np.random.Generator, n: int, double: bool) -> DoubleSampleReplayBufferSamples:
    rows = []
    for s, a in (PAIRS[i] for i in rng.integers(len(PAIRS), size=n)):
        states, probabilities = zip(*_outcomes(s, a).items(), strict=True)
        x, y = rng.choice(states, size=2, p=probabilities)
        rows.append((s, a, x, y if double else x))
    return _batch(rows)


def _flat_grad(loss: th.Tensor, model: DSBRM) -> np.ndarray:
    model.q_net.zero_grad()
    loss.backward()
    return th.cat([p.grad.reshape(-1) for p in model.q_net.parameters()]).numpy().copy()


def test_the_mean_gradient_is_the_gradient_of_the_exact_squared_bellman_error():
    model = DSBRM("MlpPolicy", RiskyChoiceEnv(), gamma=GAMMA, policy_kwargs=dict(net_arch=[16]), seed=0)
    # move the network to values that differ across the coin flip's outcomes (Q* plus noise), where the bias shows
    target = th.tensor(Q_STAR + np.random.default_rng(0).normal(0, 0.3, Q_STAR.shape), dtype=th.float32)
    optimizer = th.optim.Adam(model.q_net.parameters(), lr=0.02)
    for _ in range(300):
        optimizer.zero_grad()
        (model.q_net(th.arange(4.0).reshape(-1, 1)) - target).square().mean().backward()
        optimizer.step()
    exact = _flat_grad(_exact_squared_bellman_error(model.q_net), model)

    def draws(double: bool) -> np.ndarray:
        rng = np.random.default_rng(1)
        return np.array([_flat_grad(model._batch_loss(_sampled_batch(rng, 64, double))[0], model) for _ in range(400)])

    for double in (True, False):
        grads = draws(double)
        z = (grads.mean(axis=0) - exact) / (grads.std(axis=0, ddof=1) / np.sqrt(len(grads)) + 1e-9)
        if double:  # DSBRM: every component within 5 standard errors of the exact gradient
            assert np.abs(z).max() < 5.0, np.abs(z).max()
        else:  # DBRM's gradient (s'' = s') is biased: some component is far off
            assert np.abs(z).max() > 10.0, np.abs(z).max()


def test_with_deterministic_dynamics_dsbrm_is_dbrm():
    # CartPole is deterministic: s'' = s', so DSBRM's data, loss, gradients and updates are DBRM's, to float
    # rounding (DSBRM's forward pass has 3B rows where DBRM's has 2B, and the gradient reaches s' by two paths).
    # Each model is built and trained in turn: the seed at construction also seeds NumPy's global generator.
    dsbrm, dbrm = (
        # the thesis's settings: at the defaults' dueling head the float rounding apart (see above) changes a greedy
        # action within 1 000 steps, and the two trajectories part
        model_class("MlpPolicy", "CartPole-v1", seed=0, **{**THESIS_HYPERPARAMS, "learning_starts": 100}).learn(1_000)
        for model_class in (DSBRM, DBRM)
    )
    buffer = dsbrm.replay_buffer
    assert np.array_equal(buffer.second_next_observations[:1_000], buffer.next_observations[:1_000])
    assert np.array_equal(buffer.observations[:1_000], dbrm.replay_buffer.observations[:1_000])  # the same actions
    assert dsbrm._n_updates == dbrm._n_updates == 900
    for mine, theirs in zip(dsbrm.q_net.parameters(), dbrm.q_net.parameters(), strict=True):
        assert th.allclose(mine, theirs, rtol=1e-5, atol=1e-6)
    batch = buffer.sample(32)
    loss, delta, _ = dsbrm._batch_loss(batch)
    assert th.allclose(loss, delta.square().mean(), rtol=1e-6)  # δ'·δ'' = δ'²


def test_with_noise_the_two_samples_differ_and_the_loss_is_the_product():
    model = DSBRM("MlpPolicy", RandomActionWrapper(gym.make("MountainCar-v0"), 0.5), **SHORT, seed=0)
    model.learn(300)
    buffer = model.replay_buffer
    differ = (buffer.second_next_observations[:300] != buffer.next_observations[:300]).any(axis=-1).mean()
    assert 0.4 < differ < 0.6  # 1 - (2/3)² - 2 (1/6)² = 0.5
    batch = buffer.sample(16)
    loss, delta, _ = model._batch_loss(batch)
    second = DBRM._batch_loss(model, batch.second_sample())[1]  # δ'' from DBRM's own residual on (r'', s'')
    assert th.allclose(loss, (delta * second).mean())
    assert not th.allclose(loss, delta.square().mean())


def test_logging_names_are_dbrms(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    DSBRM("MlpPolicy", "CartPole-v1", **SHORT, tensorboard_log=str(tmp_path)).learn(300, log_interval=1)
    events = EventAccumulator(str(tmp_path / "DSBRM_1"))
    events.Reload()
    assert {"train/loss", "train/bellman_residual", "train/q_mean", "train/n_updates"} <= set(events.Tags()["scalars"])


def test_options_that_work():
    # optimize_memory_usage: the first next state shares the observations array, the second keeps its own
    model = DSBRM(
        "MlpPolicy",
        "CartPole-v1",
        optimize_memory_usage=True,
        replay_buffer_kwargs=dict(handle_timeout_termination=False),
        **SHORT,
    )
    model.learn(200)
    assert not hasattr(model.replay_buffer, "next_observations") and model._n_updates > 0
    # several envs, each wrapped before vectorizing; VecNormalize (both next states stored raw)
    env = make_vec_env("MountainCar-v0", n_envs=2, seed=0, wrapper_class=DoubleSampleWrapper)
    DSBRM("MlpPolicy", VecNormalize(env), **SHORT).learn(200)
    # image observations (an env the wrapper deep-copies)
    image = FakeImageEnv(screen_height=36, screen_width=36, n_channels=1, discrete=True)
    cnn = dict(features_extractor_kwargs=dict(features_dim=32))
    DSBRM("CnnPolicy", image, **SHORT, policy_kwargs=cnn).learn(100)


def test_second_terminations_and_timeouts_are_stored_like_the_first():
    model = DSBRM("MlpPolicy", gym.make("CartPole-v1", max_episode_steps=10), learning_starts=10**6, seed=0)
    model.learn(300)
    buffer = model.replay_buffer
    n = buffer.pos
    assert buffer.timeouts[:n].sum() > 0  # the 10-step limit was reached
    for first, second in ((buffer.dones, buffer.second_dones), (buffer.timeouts, buffer.second_timeouts)):
        assert np.array_equal(first[:n], second[:n])


def test_what_is_refused():
    with pytest.raises(ValueError, match="n-step"):
        DSBRM("MlpPolicy", "CartPole-v1", n_steps=3)
    with pytest.raises(ValueError, match="DoubleSampleReplayBuffer"):
        DSBRM("MlpPolicy", "CartPole-v1", replay_buffer_class=ReplayBuffer)
    with pytest.raises(ValueError, match="DoubleSampleReplayBuffer"):
        DSBRM("MultiInputPolicy", BitFlippingEnv(n_bits=4), replay_buffer_class=HerReplayBuffer)
    with pytest.raises(ValueError, match="Dict observation"):
        DSBRM("MultiInputPolicy", SimpleMultiObsEnv())
    with pytest.raises(TypeError):
        DSBRM("MlpPolicy", "CartPole-v1", loss="huber")  # the product of two residuals has no Huber form
    with pytest.raises(ValueError, match="target network"):
        DSBRM("MlpPolicy", "CartPole-v1", target_update_interval=500)
    # a VecEnv whose envs draw no second sample: refused at the first step, saying what to do
    model = DSBRM("MlpPolicy", make_vec_env("CartPole-v1", n_envs=1), **SHORT)
    with pytest.raises(ValueError, match="DoubleSampleWrapper"):
        model.learn(10)
    with pytest.raises(ValueError, match="Dict"):
        DoubleSampleReplayBuffer(10, SimpleMultiObsEnv().observation_space, spaces.Discrete(2))


def test_save_load_and_continue(tmp_path):
    model = DSBRM("MlpPolicy", "CartPole-v1", residual_weight=0.5, **SHORT, seed=0)
    model.learn(200)
    model.save(tmp_path / "dsbrm")
    loaded = DSBRM.load(tmp_path / "dsbrm", env=gym.make("CartPole-v1"))
    assert loaded.residual_weight == 0.5 and isinstance(loaded.replay_buffer, DoubleSampleReplayBuffer)
    assert loaded.env.envs[0].get_wrapper_attr("snapshot") == "state", loaded.env.envs[0].get_wrapper_attr("undeclared")
    obs = np.zeros((1, 4), dtype=np.float32)
    assert np.array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    loaded.learn(100)
