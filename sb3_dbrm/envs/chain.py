"""The chain MDP of the thesis's Fig. 4.4: DBRM versus Q-learning on non-exploratory data."""

from typing import Any, Literal, NamedTuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces

N_STATES = 5
LEFT, RIGHT = 0, 1
GOAL_REWARD = 1.0
LEFT_REWARD = -10.0
GAMMA = 0.9
LEARNING_RATE = 0.25


class ChainMDPEnv(gym.Env[np.ndarray, np.int64]):
    """
    A deterministic chain s0 → s1 → s2 → s3 → s4 → terminal where L and R move alike (thesis Fig. 4.4).

    - States: s0..s4, every episode starts in s0 and terminates after five steps.
    - Actions: ``LEFT = 0`` (L) and ``RIGHT = 1`` (R), both moving from s_i to s_{i+1}.
    - Rewards: R pays 0, except +1 (``GOAL_REWARD``) when it leaves s4 for the terminal state;
      L pays -10 (``LEFT_REWARD``) everywhere. With γ = 0.9 (``GAMMA``): Q*(s_i, R) = 0.9^(4 - i)
      and Q*(s_i, L) = -10 + γ Q*(s_{i+1}, R), -10 at s4 (:func:`true_q_table`): R is optimal everywhere.
    - Observations: one-hot of the state, and all zeros once terminated, so a linear Q-network
      without bias is exactly a table (its weight matrix) and values 0 at the terminal state.

    The experiment (:func:`tabular_updates` on :func:`non_exploratory_dataset`, started from
    :func:`initial_q_table` with learning rate 0.25): the data hold only R, and the initial table
    values R at +2 (optimistic) everywhere but s2, where it guesses -2, and L at 0 (pessimistic:
    below every Q*(s, R), so the max of Q-learning's target ignores L once R is learned).

    - Q-learning treats max_a' Q(s', a') as a constant; the never-updated L values are blocked by
      the max once Q(s2, R) has risen past 0 (iteration 3) and Q converges to Q*(·, R), greedy R.
    - DBRM's gradient flows into the maximizer at s2, which is L. The optimistic Q(s1, R) = 2 makes
      the residual δ(s1) = Q(s1, R) - γ Q(s2, L) positive, so the first step already raises
      Q(s2, L) (0 → 0.45): the early drift. Q(s2, L) passes Q*(s2, R) = 0.81 by iteration 5 and
      settles at 1.39, where δ(s1) = 0 through L. No data on L ever corrects it: the greedy policy
      takes L at s2 at every iteration, and the values upstream of s2 stay inflated
      (Q(s0, R) = 1.12, Q(s1, R) = 1.25 against 0.66 and 0.73).
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self) -> None:
        self.observation_space = spaces.Box(0.0, 1.0, shape=(N_STATES,), dtype=np.float32)
        self.action_space = spaces.Discrete(2)
        self.state = 0

    def _obs(self) -> np.ndarray:
        obs = np.zeros(N_STATES, dtype=np.float32)
        if self.state < N_STATES:
            obs[self.state] = 1.0
        return obs

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.state = 0
        return self._obs(), {"state": self.state}

    def step(self, action: int | np.int64) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        reward = LEFT_REWARD if action == LEFT else (GOAL_REWARD if self.state == N_STATES - 1 else 0.0)
        self.state += 1
        return self._obs(), reward, self.state == N_STATES, False, {"state": self.state}


class TabularTransitions(NamedTuple):
    """A dataset of transitions (s, a, r, s', terminated) of a tabular MDP, one row each."""

    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_states: np.ndarray
    terminated: np.ndarray


def non_exploratory_dataset() -> TabularTransitions:
    """The five transitions of one episode taking R in every state: L is never tried."""
    states = np.arange(N_STATES)
    rewards = np.zeros(N_STATES)
    rewards[-1] = GOAL_REWARD
    # the terminal state's index N_STATES is masked by ``terminated``; any valid index works
    next_states = np.minimum(states + 1, N_STATES - 1)
    return TabularTransitions(states, np.full(N_STATES, RIGHT), rewards, next_states, states == N_STATES - 1)


def initial_q_table() -> np.ndarray:
    """Q0 of the experiment: R optimistic (+2) except at s2 (-2), L pessimistic (0); shape (5, 2)."""
    q0 = np.zeros((N_STATES, 2))
    q0[:, RIGHT] = 2.0
    q0[2, RIGHT] = -2.0
    return q0


def true_q_table(gamma: float = GAMMA) -> np.ndarray:
    """Q* of the chain, shape (5, 2): Q*(s_i, R) = γ^(4 - i) and Q*(s_i, L) = -10 + γ V*(s_{i+1})."""
    q_right = GOAL_REWARD * gamma ** np.arange(N_STATES - 1, -1, -1)
    v_next = np.append(q_right[1:], 0.0)
    return np.stack([LEFT_REWARD + gamma * v_next, q_right], axis=1)


def tabular_updates(
    q0: np.ndarray,
    dataset: TabularTransitions,
    lr: float = LEARNING_RATE,
    gamma: float = GAMMA,
    n_iters: int = 100,
    method: Literal["dbrm", "q_learning"] = "dbrm",
    residual_weight: float = 1.0,
) -> np.ndarray:
    """
    Full-batch gradient steps on L_D(f; f) (DBRM) or its semi-gradient (Q-learning) over a table.

    Each step descends ½ Σ δ² summed over the dataset, δ = Q(s, a) - r - γ (1 - terminated) max_a' Q(s', a'),
    so one transition moves Q(s, a) by -lr δ like a tabular Q-learning update. DBRM also moves the
    maximizer Q(s', a*) by +lr γ δ (thesis Eq. 3.1); Q-learning holds it fixed (Eq. 2.6).
    Ties in the max go to the lowest action index, as ``numpy.argmax`` does.

    :param q0: initial table of shape (n_states, n_actions)
    :param dataset: the transitions
    :param lr: learning rate η
    :param gamma: discount factor γ
    :param n_iters: number of gradient steps
    :param method: ``"dbrm"`` (residual gradient) or ``"q_learning"`` (semi-gradient)
    :param residual_weight: DBRM's weight β on the maximizer's move (1: the residual gradient; 0: the
        semi-gradient, which is Q-learning's update on a table)
    :return: the tables Q_0, ..., Q_n, shape (n_iters + 1, n_states, n_actions)
    """
    if method not in ("dbrm", "q_learning"):
        raise ValueError(f"method must be 'dbrm' or 'q_learning', got {method!r}")
    s, a, r, s_next, terminated = dataset
    not_done = 1.0 - terminated.astype(float)
    tables = [np.array(q0, dtype=float)]
    for _ in range(n_iters):
        q = tables[-1]
        a_next = q[s_next].argmax(axis=1)
        # δ of thesis Eq. 2.4, one per transition
        delta = q[s, a] - r - gamma * not_done * q[s_next, a_next]
        grad = np.zeros_like(q)
        np.add.at(grad, (s, a), delta)
        if method == "dbrm":
            np.add.at(grad, (s_next, a_next), -residual_weight * gamma * not_done * delta)
        tables.append(q - lr * grad)
    return np.stack(tables)
