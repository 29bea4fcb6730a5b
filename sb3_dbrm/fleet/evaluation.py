"""
The thesis's evaluation protocol (Section 4.1.5) for every member of a fleet at once.

Member k's evaluation i plays the same episodes as :class:`~sb3_dbrm.callbacks.ThesisEvalCallback` would for
the SB3 model with that member's weights and seed: ``SeedSequence(seed_k, spawn_key=(i,))`` spawns the
initial-state seeds, the ε-greedy stream and the bootstrap's, exactly as
:meth:`~sb3_dbrm.common.evaluation.VectorizedEvaluator.evaluate` does; the K × ``n_episodes`` episodes step as
one batched environment, with one batched forward pass a step.
"""

import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from sb3_dbrm.common.evaluation import MonteCarloEvaluation, bootstrap_ci, check_protocol, save_evaluations
from sb3_dbrm.fleet.envs import make_fleet_env

QFunction = Callable[[th.Tensor], th.Tensor]


class FleetEvaluation:
    """
    Evaluate every member ``n_evals`` times over a run: before training, at fractions k / (n_evals - 1), at the end.

    Arguments as :class:`~sb3_dbrm.callbacks.ThesisEvalCallback`; the evaluation environment is an env id.
    Results are kept in :attr:`evaluations` (one list of ``(timestep, MonteCarloEvaluation)`` per member) and,
    with ``log_paths``, saved after every evaluation to each member's ``.npz`` (the callback's keys).

    :param eval_env: env id of the evaluation environment (with each member's noise level)
    :param n_evals: evaluations over the run, including the first and the last (>= 2)
    :param n_episodes: episodes per evaluation and member
    :param epsilon: random-action probability of the evaluated policy
    :param max_episode_steps: cap on the length of an episode
    :param replace_time_limit: make ``max_episode_steps`` the environment's only time limit
    :param env_kwargs: keyword arguments of the environment
    :param log_paths: one ``.npz`` path per member, or ``None``
    :param verbose: 1 to print a line per evaluation
    """

    def __init__(
        self,
        eval_env: str,
        n_evals: int = 11,
        n_episodes: int = 100,
        epsilon: float = 0.02,
        max_episode_steps: int | None = 1_000,
        replace_time_limit: bool = False,
        env_kwargs: dict[str, Any] | None = None,
        log_paths: Sequence[str | os.PathLike] | None = None,
        verbose: int = 0,
    ) -> None:
        if not isinstance(eval_env, str):
            raise TypeError(f"`eval_env` must be an env id (got {eval_env!r})")
        if n_evals < 2:
            raise ValueError(f"`n_evals` must be >= 2: one before training and one at the end (got {n_evals})")
        check_protocol(n_episodes, epsilon, max_episode_steps, replace_time_limit)
        self.eval_env = eval_env
        self.n_evals = n_evals
        self.n_episodes = n_episodes
        self.epsilon = epsilon
        self.max_episode_steps = max_episode_steps
        self.replace_time_limit = replace_time_limit
        self.env_kwargs = env_kwargs
        self.log_paths = None if log_paths is None else [Path(path) for path in log_paths]
        self.verbose = verbose
        self.eval_timesteps: list[int] = []
        self.evaluations: list[list[tuple[int, MonteCarloEvaluation]]] = []

    def schedule(self, start: int, total: int, n_members: int) -> None:
        """
        Fix the timesteps of the evaluations of a run of ``total`` steps from ``start``, and forget earlier results.

        :param start: the first timestep
        :param total: the run's length
        :param n_members: K
        """
        if total < 1:
            raise ValueError(f"the evaluation needs a run of at least one timestep (got {total})")
        if self.log_paths is not None and len(self.log_paths) != n_members:
            raise ValueError(f"`log_paths` has {len(self.log_paths)} entries for {n_members} members")
        self.eval_timesteps = [start + round(k * total / (self.n_evals - 1)) for k in range(self.n_evals)]
        self.evaluations = [[] for _ in range(n_members)]

    @property
    def n_done(self) -> int:
        """Evaluations made so far (the same for every member)."""
        return len(self.evaluations[0]) if self.evaluations else 0

    def due(self, timestep: int) -> bool:
        """Whether an evaluation before the last one is due at ``timestep`` (the last waits for the end)."""
        return self.n_done < self.n_evals - 1 and timestep >= self.eval_timesteps[self.n_done]

    def evaluate(
        self, q_function: QFunction, timestep: int, seeds: Sequence[int], noise_levels: Sequence[float], device: th.device
    ) -> list[MonteCarloEvaluation]:
        """
        One evaluation of every member, appended to :attr:`evaluations` (and saved).

        :param q_function: maps observations (K, n, obs_dim) to Q-values (K, n, n_actions)
        :param timestep: the run's timestep, recorded with the results
        :param seeds: the members' seeds
        :param noise_levels: the members' noise levels
        :param device: where ``q_function`` computes
        :return: one evaluation per member
        """
        k_members, n = len(seeds), self.n_episodes
        spawn_key = (self.n_done,)
        env_seeds, rngs, bootstrap_seqs = [], [], []
        for seed in seeds:
            env_seq, action_seq, bootstrap_seq = np.random.SeedSequence(seed, spawn_key=spawn_key).spawn(3)
            env_seeds += env_seq.generate_state(n).tolist()
            rngs.append(np.random.default_rng(action_seq))
            bootstrap_seqs.append(bootstrap_seq)
        env = make_fleet_env(
            self.eval_env,
            env_seeds,
            np.repeat(np.asarray(noise_levels, dtype=np.float64), n),
            max_episode_steps=self.max_episode_steps if self.replace_time_limit else None,
            env_kwargs=self.env_kwargs,
        )
        try:
            returns, lengths = self._play(env, q_function, rngs, device)
        finally:
            env.close()
        results = []
        for member, bootstrap_seq in enumerate(bootstrap_seqs):
            member_returns, member_lengths = returns[member], lengths[member]
            low, high = bootstrap_ci(member_returns, seed=bootstrap_seq)
            result = MonteCarloEvaluation(member_returns, member_lengths, float(member_returns.mean()), low, high)
            self.evaluations[member].append((timestep, result))
            results.append(result)
        if self.log_paths is not None:
            for path, evaluations in zip(self.log_paths, self.evaluations, strict=True):
                save_evaluations(path, evaluations)
        if self.verbose >= 1:
            means = np.array([result.mean for result in results])
            print(
                f"Eval {self.n_done}/{self.n_evals} at {timestep} steps: MC return over {k_members} members "
                f"mean {means.mean():.2f}, min {means.min():.2f}, max {means.max():.2f}"
            )
        return results

    def _play(
        self, env: Any, q_function: QFunction, rngs: list[np.random.Generator], device: th.device
    ) -> tuple[np.ndarray, np.ndarray]:
        """Play one episode in each of the K × n copies; the ε-greedy draws of member k come from ``rngs[k]``."""
        k_members, n = len(rngs), self.n_episodes
        start, n_actions = int(env.action_space.start), int(env.action_space.n)
        observations = env.reset()
        returns = np.zeros(k_members * n)
        lengths = np.zeros(k_members * n, dtype=np.int64)
        active = np.ones(k_members * n, dtype=bool)
        cap = self.max_episode_steps or 0  # 0: no cap (lengths start at 1)
        while active.any():
            with th.no_grad():
                obs = th.as_tensor(observations, device=device).view(k_members, n, -1)
                greedy = q_function(obs).argmax(dim=2).cpu().numpy().reshape(-1) + start
            # drawn for every copy, as the SB3 evaluator does, so that an episode's actions do not depend on the others
            explore = np.concatenate([rng.random(n) < self.epsilon for rng in rngs])
            random_actions = np.concatenate([rng.integers(start, start + n_actions, size=n) for rng in rngs])
            actions = np.where(explore, random_actions, greedy)
            observations, rewards, terminated, truncated = env.step(actions)
            returns[active] += rewards[active]  # undiscounted
            lengths[active] += 1
            ended = active & (terminated | truncated | (lengths == cap))
            active &= ~ended
            # finished copies play on from a reset, unrecorded, so that the batch keeps stepping together
            finished = terminated | truncated
            if finished.any():
                observations = env.reset(finished)
        return returns.reshape(k_members, n), lengths.reshape(k_members, n)
