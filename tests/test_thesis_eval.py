import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from scipy import stats
from stable_baselines3 import DQN
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from sb3_dbrm import DBRM
from sb3_dbrm.callbacks import BellmanResidualCallback, ThesisEvalCallback
from sb3_dbrm.common.evaluation import VectorizedEvaluator, bootstrap_ci, evaluate_protocol


class CountingEnv(gym.Env):
    """Never terminates; reward 1 per step; counts its resets and records the actions it gets."""

    observation_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
    action_space = spaces.Discrete(3)

    def __init__(self) -> None:
        self.resets = 0
        self.actions: list[int] = []

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.resets += 1
        return self.np_random.uniform(-1, 1, size=2).astype(np.float32), {}

    def step(self, action):
        self.actions.append(int(action))
        return self.np_random.uniform(-1, 1, size=2).astype(np.float32), 1.0, False, False, {}


class ConstantPolicy:
    """Always action 0; records the observations it is asked about."""

    def __init__(self) -> None:
        self.batches: list[np.ndarray] = []

    def predict(self, observation, state=None, episode_start=None, deterministic=False):
        self.batches.append(np.array(observation))
        return np.zeros(len(observation), dtype=np.int64), None


def _factory(envs: list, time_limit: int | None = None):
    def make():
        env = CountingEnv()
        envs.append(env)
        return gym.wrappers.TimeLimit(env, time_limit) if time_limit else env

    return make


def test_one_capped_episode_per_env_in_one_batch():
    envs: list[CountingEnv] = []
    evaluator = VectorizedEvaluator(_factory(envs), n_episodes=5, epsilon=0.0, max_episode_steps=7)
    policy = ConstantPolicy()
    result = evaluator.evaluate(policy, seed=0)
    assert result.returns.tolist() == [7.0] * 5  # undiscounted, capped at 7 steps
    assert result.lengths.tolist() == [7] * 5
    assert [env.resets for env in envs] == [1] * 5  # exactly one episode each, no auto-reset
    assert len(policy.batches) == 7 and all(batch.shape == (5, 2) for batch in policy.batches)  # one forward pass a step
    assert result.mean == 7.0 and result.ci_low == result.ci_high == 7.0


def test_time_limit_is_the_lower_of_the_env_own_and_the_cap():
    envs: list[CountingEnv] = []
    result = evaluate_protocol(ConstantPolicy(), _factory(envs, time_limit=4), n_episodes=3, max_episode_steps=7, seed=0)
    assert result.lengths.tolist() == [4, 4, 4]
    # With an env id, replace_time_limit makes the cap its only limit (CartPole-v1's own is 500)
    evaluator = VectorizedEvaluator("CartPole-v1", n_episodes=2, max_episode_steps=1_000, replace_time_limit=True)
    assert evaluator.envs[0].spec.max_episode_steps == 1_000
    assert VectorizedEvaluator("CartPole-v1", n_episodes=2).envs[0].spec.max_episode_steps == 500
    with pytest.raises(ValueError, match="needs an env id"):
        VectorizedEvaluator(_factory([]), n_episodes=2, replace_time_limit=True)


def test_finished_episodes_drop_out_of_the_batch():
    model = DBRM("MlpPolicy", "CartPole-v1", seed=0)
    evaluator = VectorizedEvaluator("CartPole-v1", n_episodes=8)
    policy = ConstantPolicy()
    result = evaluator.evaluate(policy, seed=0)
    sizes = [len(batch) for batch in policy.batches]
    assert sizes[0] == 8 and sizes == sorted(sizes, reverse=True)
    assert len(sizes) == result.lengths.max()
    assert evaluator.evaluate(model, seed=0).returns.shape == (8,)


@pytest.mark.parametrize("epsilon", [0.0, 0.5, 1.0])
def test_epsilon_greedy(epsilon):
    envs: list[CountingEnv] = []
    VectorizedEvaluator(_factory(envs), n_episodes=20, epsilon=epsilon, max_episode_steps=50).evaluate(ConstantPolicy(), 0)
    actions = np.concatenate([env.actions for env in envs])
    # the greedy action is 0; a random one is 0, 1 or 2
    assert np.mean(actions != 0) == pytest.approx(epsilon * 2 / 3, abs=0.05)


def test_same_seed_same_episodes():
    def first_observations(seed):
        policy = ConstantPolicy()
        envs: list[CountingEnv] = []
        result = VectorizedEvaluator(_factory(envs), n_episodes=4, epsilon=0.5, max_episode_steps=10).evaluate(policy, seed)
        return policy.batches[0], np.concatenate([env.actions for env in envs]), result

    obs_a, actions_a, result_a = first_observations(3)
    obs_b, actions_b, result_b = first_observations(3)
    obs_c, _, _ = first_observations(4)
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(actions_a, actions_b)
    assert (result_a.ci_low, result_a.ci_high) == (result_b.ci_low, result_b.ci_high)
    assert len(np.unique(obs_a, axis=0)) == 4  # fresh initial state per episode
    assert not np.array_equal(obs_a, obs_c)


def test_bootstrap_ci_is_scipy_percentile_bootstrap():
    values = np.random.default_rng(0).normal(size=100)
    low, high = bootstrap_ci(values, seed=1)
    expected = stats.bootstrap(
        (values,), np.mean, n_resamples=1_000, method="percentile", rng=np.random.default_rng(1)
    ).confidence_interval
    assert (low, high) == pytest.approx((expected.low, expected.high))
    assert low < values.mean() < high
    assert bootstrap_ci(np.full(10, -200.0)) == (-200.0, -200.0)


def test_callback_protocol_during_learn(tmp_path):
    model = DBRM("MlpPolicy", "CartPole-v1", seed=0, learning_starts=50, tensorboard_log=str(tmp_path))
    updates_at_eval = []

    class Recording(ThesisEvalCallback):
        def _evaluate(self):
            updates_at_eval.append(self.model._n_updates)
            super()._evaluate()

    callback = Recording("CartPole-v1", n_episodes=3, log_path=tmp_path / "evaluations.npz")
    model.learn(200, callback=callback)
    timesteps = [timestep for timestep, _ in callback.evaluations]
    assert timesteps == list(range(0, 201, 20))  # 11 evaluations at k/10 of the run, the first before training
    assert updates_at_eval[0] == 0 and updates_at_eval[-1] == model._n_updates  # the last after the last update
    assert all(len(result.returns) == 3 for _, result in callback.evaluations)

    saved = np.load(tmp_path / "evaluations.npz")
    assert saved["timesteps"].tolist() == timesteps
    assert saved["results"].shape == (11, 3) and saved["mean"].shape == (11,)
    np.testing.assert_allclose(saved["mean"], saved["results"].mean(axis=1))

    (run_dir,) = [path for path in tmp_path.iterdir() if path.is_dir()]
    events = EventAccumulator(str(run_dir))
    events.Reload()
    assert {"eval/mc_return", "eval/mc_return_ci_low", "eval/mc_return_ci_high"} <= set(events.Tags()["scalars"])
    assert [event.step for event in events.Scalars("eval/mc_return")] == timesteps


def test_callback_seed_defaults_to_the_model_seed_and_fixes_the_episodes():
    def evaluate(seed):
        model = DQN("MlpPolicy", "CartPole-v1", seed=seed, learning_starts=1_000)
        callback = ThesisEvalCallback("CartPole-v1", n_evals=2, n_episodes=5)
        model.learn(10, callback=callback)
        return [result.returns.tolist() for _, result in callback.evaluations]

    assert evaluate(0) == evaluate(0)
    with pytest.raises(ValueError, match="n_evals"):
        ThesisEvalCallback("CartPole-v1", n_evals=1)


def test_residual_callback_uses_the_online_network_on_both_sides():
    model = DQN("MlpPolicy", "CartPole-v1", seed=0, learning_starts=0, buffer_size=500, train_freq=1_000)
    model.learn(100)  # fills the buffer, no training
    for parameter in model.q_net_target.parameters():  # a target network that would change the value
        parameter.data.normal_()
    callback = BellmanResidualCallback(log_freq=1)
    callback.init_callback(model)
    np.random.seed(0)
    callback.on_step()
    np.random.seed(0)
    batch = model.replay_buffer.sample(model.batch_size)
    with th.no_grad():
        q = model.q_net(batch.observations).gather(1, batch.actions.long())
        next_v = model.q_net(batch.next_observations).max(dim=1, keepdim=True).values
        delta = q - batch.rewards - model.gamma * (1 - batch.dones) * next_v
    assert model.logger.name_to_value["train/bellman_residual"] == pytest.approx(delta.square().mean().item(), rel=1e-5)
