import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from sb3_dbrm.envs import chain
from sb3_dbrm.envs.counterexamples import (
    BAIRD_GAMMA,
    BAIRD_INITIAL_WEIGHTS,
    BEHAVIOUR_POLICY,
    SOLID,
    baird_features,
    baird_transitions,
    least_squares_value_iteration,
    mean_squared_bellman_error,
    residual_gradient,
    semi_gradient_td,
    two_state_transitions,
)

THEORY_ENVS = ["sb3_dbrm/ChainMDP-v0", "sb3_dbrm/TwoStateCounterexample-v0", "sb3_dbrm/BairdStar-v0"]


@pytest.mark.parametrize("env_id", THEORY_ENVS)
def test_theory_envs_pass_the_checkers(env_id):
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*different from the unwrapped version")
        gym_check_env(gym.make(env_id).unwrapped, skip_render_check=True)
        sb3_check_env(gym.make(env_id))


# --- chain MDP (thesis Fig. 4.4) ---


def test_chain_is_a_deterministic_one_hot_chain_where_left_costs_10():
    env = gym.make("sb3_dbrm/ChainMDP-v0")
    for action, rewards in [(chain.RIGHT, [0, 0, 0, 0, 1]), (chain.LEFT, [-10] * 5)]:
        obs, _ = env.reset(seed=0)
        np.testing.assert_array_equal(obs, np.eye(5)[0])
        for i, reward in enumerate(rewards):
            obs, r, terminated, truncated, _ = env.step(action)
            assert r == reward
            assert terminated == (i == 4) and not truncated
            np.testing.assert_array_equal(obs, np.eye(5)[i + 1] if i < 4 else np.zeros(5))


def test_chain_dataset_is_the_episode_taking_right():
    env = gym.make("sb3_dbrm/ChainMDP-v0")
    obs, _ = env.reset(seed=0)
    dataset = chain.non_exploratory_dataset()
    for s, a, r, s_next, terminated in zip(*dataset, strict=True):
        assert obs.argmax() == s and a == chain.RIGHT
        obs, reward, done, _, _ = env.step(a)
        assert reward == r and done == terminated
        assert done or obs.argmax() == s_next


def test_chain_true_q_satisfies_the_bellman_optimality_equation():
    q = chain.true_q_table()
    for s in range(5):
        v_next = q[s + 1].max() if s < 4 else 0.0
        assert q[s, chain.RIGHT] == pytest.approx((1.0 if s == 4 else 0.0) + chain.GAMMA * v_next)
        assert q[s, chain.LEFT] == pytest.approx(-10.0 + chain.GAMMA * v_next)
    assert (q.argmax(axis=1) == chain.RIGHT).all()
    # Q0's L values are pessimistic: below every Q*(s, R)
    assert chain.initial_q_table()[:, chain.LEFT].max() < q[:, chain.RIGHT].min()


def test_q_learning_converges_to_q_of_right_and_greedy_right():
    tables = chain.tabular_updates(chain.initial_q_table(), chain.non_exploratory_dataset(), n_iters=300, method="q_learning")
    q_star = chain.true_q_table()
    np.testing.assert_allclose(tables[-1][:, chain.RIGHT], q_star[:, chain.RIGHT], atol=1e-8)
    assert (tables[-1].argmax(axis=1) == chain.RIGHT).all()
    # the L values never get a gradient
    np.testing.assert_array_equal(tables[:, :, chain.LEFT], 0.0)
    # the greedy policy recovers from the initial L at s2 after three steps
    assert [tables[k, 2].argmax() for k in range(4)] == [chain.LEFT] * 3 + [chain.RIGHT]


def test_dbrm_drifts_early_and_never_recovers():
    tables = chain.tabular_updates(chain.initial_q_table(), chain.non_exploratory_dataset(), n_iters=300, method="dbrm")
    q_star = chain.true_q_table()
    # the early drift: the first step raises Q(s2, L), the maximizer at s2, by lr γ δ(s1) = 0.25 * 0.9 * 2
    assert tables[1, 2, chain.LEFT] == pytest.approx(0.45)
    assert tables[5, 2, chain.LEFT] > q_star[2, chain.RIGHT]
    # converged (zero residual) with the greedy policy on L at s2 at every iteration
    final = tables[-1]
    np.testing.assert_allclose(final, tables[-2], atol=1e-8)
    assert all(table[2].argmax() == chain.LEFT for table in tables)
    assert final[2, chain.LEFT] == pytest.approx(1.39, abs=0.01)
    # the values upstream of s2 are far from Q*(·, R): 1.12 and 1.25 against 0.66 and 0.73
    assert (final[:2, chain.RIGHT] - q_star[:2, chain.RIGHT] > 0.45).all()
    np.testing.assert_allclose(final[2:, chain.RIGHT], q_star[2:, chain.RIGHT], atol=1e-6)


def test_tabular_dbrm_is_the_autograd_gradient_of_a_bias_free_linear_network_on_one_hot_observations():
    dataset = chain.non_exploratory_dataset()
    q_net = th.nn.Linear(5, 2, bias=False, dtype=th.float64)
    with th.no_grad():
        q_net.weight.copy_(th.as_tensor(chain.initial_q_table().T))
    optimizer = th.optim.SGD(q_net.parameters(), lr=chain.LEARNING_RATE)
    # the env's observations; the terminal one is all zeros, so V = 0 there without any done mask
    one_hot = th.as_tensor(np.vstack([np.eye(5), np.zeros((1, 5))]))
    obs, next_obs = one_hot[dataset.states], one_hot[dataset.states + 1]
    actions, rewards = th.as_tensor(dataset.actions[:, None]), th.as_tensor(dataset.rewards[:, None])
    tables = chain.tabular_updates(chain.initial_q_table(), dataset, n_iters=20)
    for table in tables[1:]:
        # L_D(f; f): the gradient flows through max_a' f(s', a') too
        delta = q_net(obs).gather(1, actions) - rewards - chain.GAMMA * q_net(next_obs).max(dim=1, keepdim=True).values
        optimizer.zero_grad()
        (0.5 * (delta**2).sum()).backward()
        optimizer.step()
        np.testing.assert_allclose(q_net.weight.detach().numpy().T, table, atol=1e-12)


def test_tabular_updates_rejects_unknown_methods():
    with pytest.raises(ValueError, match="'td'"):
        chain.tabular_updates(chain.initial_q_table(), chain.non_exploratory_dataset(), method="td")


# --- two-state example of Tsitsiklis and Van Roy (thesis Example A.1) ---


def test_two_state_env_matches_its_expected_transitions():
    env = gym.make("sb3_dbrm/TwoStateCounterexample-v0")
    starts = []
    for seed in range(20):
        obs, _ = env.reset(seed=seed)
        starts.append(float(obs[0]))
        next_obs, reward, terminated, truncated, _ = env.step(0)
        assert next_obs[0] == 2.0 and reward == 0.0 and not terminated and truncated
    assert set(starts) == {1.0, 2.0}
    features, rewards, next_features, weights = two_state_transitions()
    np.testing.assert_array_equal(features[:, 0], [1.0, 2.0])
    np.testing.assert_array_equal(next_features[:, 0], [2.0, 2.0])
    np.testing.assert_array_equal(rewards, 0.0)
    np.testing.assert_array_equal(weights, 0.5)


@pytest.mark.parametrize("gamma", [0.8, 5 / 6, 0.9])
def test_least_squares_value_iteration_multiplies_theta_by_6_gamma_over_5(gamma):
    thetas = least_squares_value_iteration(np.ones(1), two_state_transitions(), gamma, n_iters=100)
    np.testing.assert_allclose(thetas[:, 0], (6 * gamma / 5) ** np.arange(101), rtol=1e-9)


def test_two_state_threshold_5_6_for_lsvi_and_semi_gradient_td():
    data = two_state_transitions()
    # γ = 0.8 < 5/6: both go to θ = 0; γ = 0.9 > 5/6: both diverge
    assert abs(least_squares_value_iteration(np.ones(1), data, 0.8, 200)[-1, 0]) < 1e-3
    assert abs(least_squares_value_iteration(np.ones(1), data, 0.9, 200)[-1, 0]) > 1e6
    assert abs(semi_gradient_td(np.ones(1), data, 0.8, lr=0.5, n_iters=200)[-1, 0]) < 1e-3
    assert abs(semi_gradient_td(np.ones(1), data, 0.9, lr=0.5, n_iters=200)[-1, 0]) > 1e6


@pytest.mark.parametrize("gamma", [0.8, 0.9, 0.99])
def test_two_state_residual_gradient_converges_to_zero(gamma):
    thetas = residual_gradient(np.ones(1), two_state_transitions(), gamma, lr=0.5, n_iters=200)
    assert abs(thetas[-1, 0]) < 1e-4
    # monotone: every step multiplies θ by the same factor in (0, 1)
    assert (np.diff(np.abs(thetas[:, 0])) < 0).all()


# --- Baird's star (Sutton and Barto, Example 11.1) ---


def test_baird_features_and_env():
    features = baird_features()
    assert features.shape == (7, 8)
    np.testing.assert_array_equal(features[0], [2, 0, 0, 0, 0, 0, 0, 1])
    np.testing.assert_array_equal(features[6], [0, 0, 0, 0, 0, 0, 1, 2])
    env = gym.make("sb3_dbrm/BairdStar-v0")
    obs, info = env.reset(seed=0)
    np.testing.assert_array_equal(obs, features[info["state"]])
    obs, reward, _, _, info = env.step(SOLID)
    assert info["state"] == 6 and reward == 0.0
    np.testing.assert_array_equal(obs, features[6])
    upper = {env.step(0)[4]["state"] for _ in range(200)}
    assert upper == set(range(6))


def test_baird_expected_semi_gradient_td_diverges_and_residual_gradient_does_not():
    data = baird_transitions()
    semi = semi_gradient_td(BAIRD_INITIAL_WEIGHTS, data, BAIRD_GAMMA, lr=0.01, n_iters=1000)
    residual = residual_gradient(BAIRD_INITIAL_WEIGHTS, data, BAIRD_GAMMA, lr=0.01, n_iters=1000)
    msbe = np.array([mean_squared_bellman_error(w, data, BAIRD_GAMMA) for w in residual])
    # semi-gradient: ||w|| 10.3 -> 437, w_8 -> 335, MSBE 67.6 -> 9677
    assert np.linalg.norm(semi[-1]) > 40 * np.linalg.norm(semi[0])
    assert (np.diff(np.linalg.norm(semi[100:], axis=1)) > 0).all()
    assert mean_squared_bellman_error(semi[-1], data, BAIRD_GAMMA) > 100 * msbe[0]
    # residual gradient: MSBE 67.6 -> 1e-4, decreasing at every step, weights stay bounded
    assert (np.diff(msbe) < 0).all()
    assert msbe[-1] < 1e-3
    assert np.linalg.norm(residual, axis=1).max() <= np.linalg.norm(BAIRD_INITIAL_WEIGHTS)


def test_baird_sampled_off_policy_td_diverges_on_the_env_data():
    # Sutton and Barto's Fig. 11.2 (left): per-sample updates with importance ratio ρ = π(a|s) / b(a|s)
    env = gym.make("sb3_dbrm/BairdStar-v0", max_episode_steps=-1)
    rng = np.random.default_rng(0)
    data = baird_transitions()
    w_semi, w_residual = BAIRD_INITIAL_WEIGHTS.copy(), BAIRD_INITIAL_WEIGHTS.copy()
    x, _ = env.reset(seed=0)
    for _ in range(1000):
        action = int(rng.choice(2, p=BEHAVIOUR_POLICY))
        x_next, reward, _, _, _ = env.step(action)
        rho = (action == SOLID) / BEHAVIOUR_POLICY[action]
        delta_semi = x @ w_semi - reward - BAIRD_GAMMA * x_next @ w_semi
        w_semi -= 0.01 * rho * delta_semi * x
        delta_residual = x @ w_residual - reward - BAIRD_GAMMA * x_next @ w_residual
        w_residual -= 0.01 * rho * delta_residual * (x - BAIRD_GAMMA * x_next)
        x = x_next
    assert np.linalg.norm(w_semi) > 20 * np.linalg.norm(BAIRD_INITIAL_WEIGHTS)
    assert mean_squared_bellman_error(w_residual, data, BAIRD_GAMMA) < 1e-2 * mean_squared_bellman_error(
        BAIRD_INITIAL_WEIGHTS, data, BAIRD_GAMMA
    )
