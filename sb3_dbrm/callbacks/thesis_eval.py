import os
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from sb3_dbrm.common.evaluation import EnvFactory, MonteCarloEvaluation, VectorizedEvaluator, save_evaluations


class ThesisEvalCallback(BaseCallback):
    """
    The thesis's evaluation protocol (Section 4.1.5) during training.

    Evaluates the current policy ``n_evals`` times at evenly spaced points of the training run: the first
    before any training, the last at its end (fractions k / (n_evals - 1) of the run's timesteps, so k / 10
    with the default 11). Each evaluation plays ``n_episodes`` episodes at once in copies of a separate
    evaluation environment (see :class:`sb3_dbrm.common.evaluation.VectorizedEvaluator`): ε-greedy with
    ε = 0.02, undiscounted return, episodes capped at ``max_episode_steps``, fresh random initial states.

    Records ``eval/mc_return`` (mean return), ``eval/mc_return_ci_low`` and ``eval/mc_return_ci_high`` (95%
    bootstrap CI of the mean over the episodes) and ``eval/mc_ep_length``, dumped to the logger (TensorBoard)
    at the evaluation's timestep, and saves every evaluation so far to ``log_path``.

    Seeded: evaluation k plays the episodes of ``SeedSequence(seed, spawn_key=(k,))``, so runs with the same
    seed are evaluated on the same initial states. The run's length comes from ``learn()`` (or from
    :func:`sb3_dbrm.offline.train_offline`, where timesteps count gradient steps) unless ``total_timesteps``
    is given.

    :param eval_env: env id or factory of the evaluation environment (built ``n_episodes`` times)
    :param n_evals: number of evaluations over the run, including the first and the last (>= 2)
    :param n_episodes: episodes per evaluation
    :param epsilon: random-action probability of the evaluated policy
    :param max_episode_steps: cap on the length of an episode
    :param replace_time_limit: with an env id, make ``max_episode_steps`` its only time limit (default: the
        episode ends at the environment's own limit or at the cap, whichever comes first)
    :param total_timesteps: length of the run; ``None`` takes it from the training loop
    :param seed: seed of the evaluation episodes; ``None`` uses the model's seed
    :param log_path: ``.npz`` file where the evaluations are saved (keys as SB3's ``EvalCallback``:
        ``timesteps``, ``results``, ``ep_lengths``, plus ``mean``, ``ci_low``, ``ci_high``); ``None`` to not save
    :param env_kwargs: keyword arguments for ``gymnasium.make`` (with an env id)
    :param verbose: 1 to print each evaluation
    """

    def __init__(
        self,
        eval_env: str | EnvFactory,
        n_evals: int = 11,
        n_episodes: int = 100,
        epsilon: float = 0.02,
        max_episode_steps: int | None = 1_000,
        replace_time_limit: bool = False,
        total_timesteps: int | None = None,
        seed: int | None = None,
        log_path: str | os.PathLike | None = None,
        env_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        if n_evals < 2:
            raise ValueError(f"`n_evals` must be >= 2: one before training and one at the end (got {n_evals})")
        self.eval_env = eval_env
        self.n_evals = n_evals
        self.n_episodes = n_episodes
        self.epsilon = epsilon
        self.max_episode_steps = max_episode_steps
        self.replace_time_limit = replace_time_limit
        self.total_timesteps = total_timesteps
        self.seed = seed
        self.log_path = None if log_path is None else os.fspath(log_path)
        self.env_kwargs = env_kwargs
        self.evaluator: VectorizedEvaluator | None = None
        self.eval_timesteps: list[int] = []
        self.evaluations: list[tuple[int, MonteCarloEvaluation]] = []

    def _init_callback(self) -> None:
        if self.evaluator is None:
            self.evaluator = VectorizedEvaluator(
                self.eval_env,
                n_episodes=self.n_episodes,
                epsilon=self.epsilon,
                max_episode_steps=self.max_episode_steps,
                replace_time_limit=self.replace_time_limit,
                env_kwargs=self.env_kwargs,
            )
        if self.seed is None:
            self.seed = self.model.seed

    def _on_training_start(self) -> None:
        start = self.model.num_timesteps
        total = self.total_timesteps if self.total_timesteps is not None else self.model._total_timesteps - start
        if total < 1:
            raise ValueError(f"ThesisEvalCallback needs a run of at least one timestep (got {total})")
        # Evaluation k at fraction k / (n_evals - 1) of the run
        self.eval_timesteps = [start + round(k * total / (self.n_evals - 1)) for k in range(self.n_evals)]
        self.evaluations = []
        self._evaluate()  # before any training

    def _on_step(self) -> bool:
        # The last evaluation waits for the end of training (after its final gradient steps)
        if len(self.evaluations) < self.n_evals - 1 and self.num_timesteps >= self.eval_timesteps[len(self.evaluations)]:
            self._evaluate()
        return True

    def _on_training_end(self) -> None:
        if len(self.evaluations) < self.n_evals:
            self._evaluate()

    def _evaluate(self) -> None:
        assert self.evaluator is not None
        timestep = self.model.num_timesteps
        spawn_key = (len(self.evaluations),)
        seed_seq = np.random.SeedSequence(self.seed, spawn_key=spawn_key) if self.seed is not None else None
        result = self.evaluator.evaluate(self.model, seed=seed_seq)
        self.evaluations.append((timestep, result))

        self.logger.record("eval/mc_return", result.mean)
        self.logger.record("eval/mc_return_ci_low", result.ci_low)
        self.logger.record("eval/mc_return_ci_high", result.ci_high)
        self.logger.record("eval/mc_ep_length", float(result.lengths.mean()))
        # DBRM keeps its training statistics on the device until a dump: flush them into this one
        record_train_stats = getattr(self.model, "record_train_stats", None)
        if record_train_stats is not None:
            record_train_stats()
        self.logger.dump(timestep)
        if self.verbose >= 1:
            print(
                f"Eval {len(self.evaluations)}/{self.n_evals} at {timestep} steps: "
                f"MC return {result.mean:.2f} [{result.ci_low:.2f}, {result.ci_high:.2f}]"
            )
        if self.log_path is not None:
            self._save()

    def _save(self) -> None:
        """Write every evaluation so far to ``log_path``, atomically (a reader never sees a partial file)."""
        assert self.log_path is not None
        save_evaluations(self.log_path, self.evaluations)
