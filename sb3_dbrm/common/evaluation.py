"""
Monte-Carlo evaluation of a Q-policy with the thesis's protocol (Section 4.1.5), run as one vectorized batch.

Each evaluation plays ``n_episodes`` episodes at once, one per copy of the environment: every step is a
single batched forward pass over the unfinished episodes, ε-greedy with ε = 0.02, no discounting, each
episode ending at the environment's own time limit or after ``max_episode_steps`` steps (1 000 in the thesis),
whichever comes first. A copy that finishes is not reset: it plays exactly one episode.
"""

import inspect
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
from gymnasium import spaces

EnvFactory = Callable[[], gym.Env]


class Predictor(Protocol):
    """Anything with SB3's ``predict`` (an algorithm or a policy)."""

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = False
    ) -> tuple[np.ndarray, Any]:
        """Return the actions for a batch of observations (and a recurrent state, unused here)."""


@dataclass(frozen=True)
class MonteCarloEvaluation:
    """
    The result of one evaluation: per-episode undiscounted returns and lengths, their mean and its CI.

    :param returns: undiscounted return of each episode, shape (n_episodes,)
    :param lengths: length of each episode, shape (n_episodes,)
    :param mean: mean return (``eval/mc_return``)
    :param ci_low: lower end of the bootstrap confidence interval of the mean
    :param ci_high: upper end of the bootstrap confidence interval of the mean
    """

    returns: np.ndarray
    lengths: np.ndarray
    mean: float
    ci_low: float
    ci_high: float


def bootstrap_ci(
    values: np.ndarray,
    n_resamples: int = 1_000,
    confidence_level: float = 0.95,
    seed: int | np.random.SeedSequence | None = None,
) -> tuple[float, float]:
    """
    Percentile bootstrap confidence interval of the mean (``scipy.stats.bootstrap``), as in the thesis's figures.

    :param values: the sample
    :param n_resamples: bootstrap resamples (the thesis: 1 000)
    :param confidence_level: confidence level of the interval
    :param seed: seed of the resampling
    :return: ``(low, high)``; both the mean when the sample has no spread (bootstrapping it is degenerate)
    """
    try:
        from scipy import stats
    except ImportError as error:  # pragma: no cover - scipy comes with the ``experiments`` extra
        raise ImportError("The bootstrap CI needs scipy: pip install 'sb3-dbrm[experiments]'") from error
    values = np.asarray(values, dtype=np.float64)
    mean = float(values.mean())
    if values.size < 2 or np.ptp(values) == 0:
        return mean, mean
    rng = np.random.default_rng(seed)
    # scipy >= 1.15 calls the generator `rng`, older versions `random_state`
    rng_kwarg = "rng" if "rng" in inspect.signature(stats.bootstrap).parameters else "random_state"
    result = stats.bootstrap(
        (values,),
        np.mean,
        n_resamples=n_resamples,
        confidence_level=confidence_level,
        method="percentile",
        vectorized=True,
        **{rng_kwarg: rng},
    )
    return float(result.confidence_interval.low), float(result.confidence_interval.high)


def save_evaluations(path: str | os.PathLike, evaluations: list[tuple[int, MonteCarloEvaluation]]) -> None:
    """
    Write evaluations to an ``.npz`` atomically (a reader never sees a partial file).

    Keys as SB3's ``EvalCallback``: ``timesteps``, ``results`` and ``ep_lengths`` (one row per evaluation),
    plus ``mean``, ``ci_low`` and ``ci_high``.

    :param path: destination
    :param evaluations: ``(timestep, evaluation)`` pairs
    """
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    results = [result for _, result in evaluations]
    fd, tmp_path = tempfile.mkstemp(dir=directory, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as file:
            np.savez(
                file,
                timesteps=np.array([timestep for timestep, _ in evaluations], dtype=np.int64),
                results=np.stack([result.returns for result in results]),
                ep_lengths=np.stack([result.lengths for result in results]),
                mean=np.array([result.mean for result in results]),
                ci_low=np.array([result.ci_low for result in results]),
                ci_high=np.array([result.ci_high for result in results]),
            )
        os.replace(tmp_path, path)
    except BaseException:
        if os.path.exists(tmp_path):
            os.remove(tmp_path)
        raise


def check_protocol(n_episodes: int, epsilon: float, max_episode_steps: int | None, replace_time_limit: bool) -> None:
    """
    Refuse settings of the evaluation protocol that cannot be played, naming the parameter.

    :param n_episodes: episodes per evaluation (>= 1)
    :param epsilon: random-action probability (in [0, 1])
    :param max_episode_steps: cap on an episode (>= 1 or ``None``)
    :param replace_time_limit: make the cap the only time limit (needs a cap)
    :raises ValueError: naming the parameter, its value and what is allowed
    """
    if n_episodes < 1:
        raise ValueError(f"`n_episodes` must be >= 1 (got {n_episodes})")
    if not 0.0 <= epsilon <= 1.0:
        raise ValueError(f"`epsilon` must be in [0, 1] (got {epsilon})")
    if max_episode_steps is not None and max_episode_steps < 1:
        raise ValueError(f"`max_episode_steps` must be >= 1 or None (got {max_episode_steps})")
    if replace_time_limit and max_episode_steps is None:
        raise ValueError("`replace_time_limit` needs `max_episode_steps`")


class VectorizedEvaluator:
    """
    The thesis's Monte-Carlo evaluation (Section 4.1.5), ``n_episodes`` episodes played as one batch.

    Holds ``n_episodes`` copies of the evaluation environment, separate from any training environment, and
    reuses them across evaluations. Evaluations with the same ``seed`` play the same episodes: the same
    initial states and the same exploratory actions (for the same policy).

    Time limit: by default (``replace_time_limit=False``) an episode ends at the environment's own time limit
    or after ``max_episode_steps`` steps, whichever comes first. The thesis capped episodes at 1 000 steps
    with 2019 gym, whose limits (CartPole-v1 500, MountainCar-v0 200, Acrobot-v1 500) are those of today's
    gymnasium and are all lower, so this default reproduces its episodes. ``replace_time_limit=True``
    (only for an env id) drops the environment's own limit so that ``max_episode_steps`` alone binds.

    :param env: a registered env id, or a factory returning a new environment on each call
    :param n_episodes: episodes per evaluation (the thesis: 100), one per environment copy
    :param epsilon: probability of a uniformly random action at each step (the thesis: 0.02)
    :param max_episode_steps: cap on the length of an episode (the thesis: 1 000); ``None`` for no cap
    :param replace_time_limit: with an env id, build it with ``max_episode_steps`` as its only time limit
    :param env_kwargs: keyword arguments for ``gymnasium.make`` (with an env id)
    :param n_resamples: bootstrap resamples of the confidence interval (the thesis: 1 000)
    :param confidence_level: confidence level of the interval
    """

    def __init__(
        self,
        env: str | EnvFactory,
        n_episodes: int = 100,
        epsilon: float = 0.02,
        max_episode_steps: int | None = 1_000,
        replace_time_limit: bool = False,
        env_kwargs: dict[str, Any] | None = None,
        n_resamples: int = 1_000,
        confidence_level: float = 0.95,
    ) -> None:
        check_protocol(n_episodes, epsilon, max_episode_steps, replace_time_limit)
        if replace_time_limit and not isinstance(env, str):
            raise ValueError("`replace_time_limit` needs an env id: a factory sets its own time limit")
        self.n_episodes = n_episodes
        self.epsilon = epsilon
        self.max_episode_steps = max_episode_steps
        self.n_resamples = n_resamples
        self.confidence_level = confidence_level
        if isinstance(env, str):
            make_kwargs = dict(env_kwargs or {})
            if replace_time_limit:
                make_kwargs["max_episode_steps"] = max_episode_steps
            env_id = env
            self.envs = [gym.make(env_id, **make_kwargs) for _ in range(n_episodes)]
        else:
            self.envs = [env() for _ in range(n_episodes)]
        action_space = self.envs[0].action_space
        if not isinstance(action_space, spaces.Discrete):
            raise TypeError(f"ε-greedy evaluation needs a Discrete action space, got {action_space}")
        self.action_space = action_space

    def evaluate(self, policy: Predictor, seed: int | np.random.SeedSequence | None = None) -> MonteCarloEvaluation:
        """
        Play one episode in every environment copy with the ε-greedy policy and summarize the returns.

        :param policy: the model (or policy); its greedy action is ``policy.predict(obs, deterministic=True)``
        :param seed: seeds the initial states, the random actions and the bootstrap; ``None`` for fresh entropy
        :return: the returns, lengths, mean and confidence interval
        """
        seed_seq = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        env_seq, action_seq, bootstrap_seq = seed_seq.spawn(3)
        env_seeds = env_seq.generate_state(self.n_episodes).tolist()
        rng = np.random.default_rng(action_seq)
        n, n_actions, start = self.n_episodes, int(self.action_space.n), int(self.action_space.start)

        # Fresh random initial states, one seed per copy; the action spaces too, for wrappers that sample them
        first = []
        for env, env_seed in zip(self.envs, env_seeds, strict=True):
            env.action_space.seed(env_seed)
            first.append(env.reset(seed=env_seed)[0])
        observations = np.stack(first)
        # Python scalars in the loop: per-step numpy indexing would cost more than the environments' steps
        returns, lengths = [0.0] * n, [0] * n
        cap = self.max_episode_steps or 0  # 0: no cap (lengths start at 1)
        active = list(range(n))
        while active:
            # One batched forward pass over the unfinished episodes
            greedy, _ = policy.predict(observations[active], deterministic=True)
            # ε-greedy, drawn for every copy so that an episode's actions do not depend on which others are done
            explore = rng.random(n) < self.epsilon
            random_actions = rng.integers(start, start + n_actions, size=n)
            actions = np.where(explore[active], random_actions[active], np.asarray(greedy).reshape(-1)).tolist()
            still_active = []
            for i, action in zip(active, actions, strict=True):
                observation, reward, terminated, truncated, _ = self.envs[i].step(action)
                observations[i] = observation
                returns[i] += float(reward)  # undiscounted
                lengths[i] += 1
                if not (terminated or truncated or lengths[i] == cap):
                    still_active.append(i)
            active = still_active

        returns_array, lengths_array = np.array(returns), np.array(lengths, dtype=np.int64)
        ci_low, ci_high = bootstrap_ci(returns_array, self.n_resamples, self.confidence_level, bootstrap_seq)
        return MonteCarloEvaluation(returns_array, lengths_array, float(returns_array.mean()), ci_low, ci_high)

    def close(self) -> None:
        """Close the environment copies."""
        for env in self.envs:
            env.close()


def evaluate_protocol(
    model: Predictor,
    env: str | EnvFactory,
    n_episodes: int = 100,
    epsilon: float = 0.02,
    max_episode_steps: int | None = 1_000,
    replace_time_limit: bool = False,
    seed: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> MonteCarloEvaluation:
    """
    One evaluation with the thesis's protocol, for a model outside any training loop (e.g. after offline training).

    Arguments as :class:`VectorizedEvaluator` and :meth:`VectorizedEvaluator.evaluate`.

    :param model: the model (or policy) to evaluate
    :param env: env id or factory of the evaluation environment
    :param n_episodes: episodes, played as one batch
    :param epsilon: random-action probability
    :param max_episode_steps: cap on episode length
    :param replace_time_limit: with an env id, make ``max_episode_steps`` its only time limit
    :param seed: seed of the episodes and the CI
    :param env_kwargs: keyword arguments for ``gymnasium.make``
    :return: the evaluation
    """
    evaluator = VectorizedEvaluator(env, n_episodes, epsilon, max_episode_steps, replace_time_limit, env_kwargs)
    try:
        return evaluator.evaluate(model, seed)
    finally:
        evaluator.close()
