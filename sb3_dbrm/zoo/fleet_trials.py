"""
Optuna trials on the fleet engine (``train -optimize --engine fleet``): each trial is one fleet of seeds.

A trial samples its hyperparameters once (the search spaces of :mod:`sb3_dbrm.zoo.samplers`), trains
``--seeds-per-trial`` members with them in lockstep (:class:`~sb3_dbrm.fleet.Fleet`: each member is its SB3 class),
evaluates every member with the thesis's protocol (:class:`TrialEvaluation`), and is scored by the interquartile
mean of the members' final returns. The IQM at each of the ``--n-evaluations`` evaluations goes to the pruner.

Seeds: trial t trains seeds ``TRIAL_SEED_START + t * S + j`` for j < S (S seeds per trial), a function of the
trial's number only, so that a trial has the same seeds whichever worker runs it, and no two trials of a study
share one. :data:`HELD_OUT_SEEDS` are below :data:`TRIAL_SEED_START`: no trial uses them, they are kept for
evaluating the winners.
"""

import copy
import inspect
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import optuna
import torch as th
from gymnasium import spaces
from stable_baselines3.common.utils import ConstantSchedule

from sb3_dbrm.common.evaluation import MonteCarloEvaluation
from sb3_dbrm.fleet import Fleet, FleetEvaluation
from sb3_dbrm.fleet.envs import BATCHED_ENV_IDS
from sb3_dbrm.fleet.settings import ALGORITHMS, SUPPORTED_HYPERPARAMS
from sb3_dbrm.reports.stats import iqm
from sb3_dbrm.zoo.samplers import sample_dbrm_params, sample_dqn_params, sample_pnorm_dbrm_params
from sb3_dbrm.zoo.validation import ZooConfigError

# --algo -> the search space a fleet study samples (DSBRM searches DBRM's, Double DQN DQN's)
FLEET_SAMPLERS: dict[str, Callable[..., dict[str, Any]]] = {
    "dbrm": sample_dbrm_params,
    "pnorm_dbrm": sample_pnorm_dbrm_params,
    "dsbrm": sample_dbrm_params,
    "dqn": sample_dqn_params,
    "double_dqn": sample_dqn_params,
}
# Trial t's seeds start at TRIAL_SEED_START + t * seeds_per_trial
TRIAL_SEED_START = 10_000
# Seeds no trial trains: for the winners' evaluation (``python -m sb3_dbrm.zoo heldout``)
HELD_OUT_SEEDS = tuple(range(1000, 1020))
# The thesis's evaluation protocol (Section 4.1.5), each member's episodes from its own seed
EVAL_EPSILON = 0.02
EVAL_MAX_EPISODE_STEPS = 1_000
# Entry keys rl-zoo3 applies to its envs, which a fleet's batched envs do not take
UNSUPPORTED_ZOO_KEYS = ("env_wrapper", "vec_env_wrapper", "frame_stack", "normalize", "callback")


def trial_seeds(number: int, seeds_per_trial: int) -> list[int]:
    """
    The seeds of a trial: ``TRIAL_SEED_START + number * seeds_per_trial + j`` for ``j < seeds_per_trial``.

    :param number: the trial's number in its study (from 0)
    :param seeds_per_trial: S
    :return: S seeds, none of them in :data:`HELD_OUT_SEEDS`
    """
    start = TRIAL_SEED_START + number * seeds_per_trial
    return list(range(start, start + seeds_per_trial))


def check_engine_args(algo: str, env_id: str, seeds_per_trial: int) -> None:
    """
    Refuse what a fleet study cannot run, before anything is written.

    :param algo: ``--algo``
    :param env_id: ``--env`` (registered)
    :param seeds_per_trial: ``--seeds-per-trial``
    :raises ZooConfigError: naming the flag, its value and what is allowed
    """
    if isinstance(seeds_per_trial, bool) or not isinstance(seeds_per_trial, int) or seeds_per_trial < 1:
        raise ZooConfigError(f"--seeds-per-trial must be an integer >= 1 (got {seeds_per_trial!r})")
    if algo not in FLEET_SAMPLERS:
        raise ZooConfigError(
            f"--engine fleet: --algo {algo} does not run on the fleet; one of {', '.join(FLEET_SAMPLERS)} (or --engine sb3)"
        )
    env = gym.make(env_id)
    observation_space, action_space = env.observation_space, env.action_space
    env.close()
    if not isinstance(action_space, spaces.Discrete):
        raise ZooConfigError(f"--engine fleet: --env {env_id} has {action_space} actions; the fleet needs Discrete actions")
    if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 1:
        raise ZooConfigError(
            f"--engine fleet: --env {env_id} has {observation_space} observations; the fleet needs flat Box observations"
        )
    if algo == "dsbrm" and env_id not in BATCHED_ENV_IDS:
        raise ZooConfigError(
            f"--engine fleet: --algo dsbrm draws second samples, which only the batched envs give "
            f"({', '.join(sorted(BATCHED_ENV_IDS))}), not --env {env_id}"
        )


def class_defaults(algo: str) -> dict[str, Any]:
    """
    The SB3 class's defaults of the keys a fleet takes (``policy_kwargs``: the network the class builds when given
    none, its ``default_policy_kwargs``: DBRM's and DSBRM's dueling head, PNormDBRM's thesis network, DQN's ``{}``).

    A fleet fills a key it is not given with the thesis's setting; the zoo's entries mean what they mean to the SB3
    class, so a key an entry leaves out is given the class's default.

    :param algo: the fleet's algorithm
    :return: keyword arguments
    """
    defaults: dict[str, Any] = {}
    for name, param in inspect.signature(ALGORITHMS[algo].__init__).parameters.items():
        if name not in SUPPORTED_HYPERPARAMS or param.default is inspect.Parameter.empty:
            continue
        if name == "policy_kwargs":
            defaults[name] = copy.deepcopy(getattr(ALGORITHMS[algo], "default_policy_kwargs", {}))
        elif param.default is not None:
            defaults[name] = param.default
    return defaults


def fleet_hyperparams(algo: str, hyperparams: dict[str, Any], where: str) -> dict[str, Any]:
    """
    An entry's constructor keyword arguments (rl-zoo3's, after its preprocessing) as a fleet's, the SB3 class's
    defaults (:func:`class_defaults`) where the entry has none; a constant learning rate rl-zoo3 made a schedule is
    the number again (the fleet refuses schedules).

    :param algo: the fleet's algorithm
    :param hyperparams: the processed entry (``policy`` and the constructor's keyword arguments)
    :param where: the entry, for the messages
    :return: the keyword arguments of :class:`~sb3_dbrm.fleet.Fleet`
    :raises ZooConfigError: for a policy other than ``MlpPolicy`` or a key the fleet does not take
    """
    kwargs = dict(hyperparams)
    if isinstance(kwargs.get("learning_rate"), ConstantSchedule):  # rl-zoo3 wraps a number so
        kwargs["learning_rate"] = kwargs["learning_rate"].val
    policy = kwargs.pop("policy", "MlpPolicy")
    if policy != "MlpPolicy":
        raise ZooConfigError(f"{where}: --engine fleet trains MlpPolicy networks, not policy {policy!r}")
    unsupported = sorted(set(kwargs) - set(SUPPORTED_HYPERPARAMS))
    if unsupported:
        raise ZooConfigError(
            f"{where}: --engine fleet does not take {', '.join(unsupported)}; it takes {', '.join(SUPPORTED_HYPERPARAMS)}"
        )
    return {**class_defaults(algo), **kwargs}


class TrialEvaluation(FleetEvaluation):
    """
    The thesis's evaluation of every member (:class:`~sb3_dbrm.fleet.FleetEvaluation`: ε = 0.02, episodes capped at
    1 000 steps besides the env's own limit), once before training and at ``n_evaluations`` points after, reporting
    the IQM of the members' returns at each of those points to the trial's pruner.

    After each evaluation the trial's user attributes hold ``returns`` (each member's mean return, in the order of
    its ``seeds``), ``timestep`` and ``iqm_by_evaluation``. A pruner that stops the trial raises
    :class:`optuna.TrialPruned` out of the fleet's ``learn``; the last evaluation is reported but never pruned
    (the trial's work is done by then).

    :param trial: the Optuna trial
    :param eval_env: the env id
    :param n_evaluations: evaluations after the start (>= 1), the last at the end of the run
    :param n_episodes: episodes per evaluation and member
    :param log_paths: one ``.npz`` path per member, or ``None``
    :param verbose: 1 to print a line per evaluation
    """

    def __init__(
        self,
        trial: optuna.Trial,
        eval_env: str,
        n_evaluations: int,
        n_episodes: int,
        log_paths: Sequence[str | Path] | None = None,
        verbose: int = 0,
    ) -> None:
        super().__init__(
            eval_env,
            n_evals=n_evaluations + 1,
            n_episodes=n_episodes,
            epsilon=EVAL_EPSILON,
            max_episode_steps=EVAL_MAX_EPISODE_STEPS,
            log_paths=log_paths,
            verbose=verbose,
        )
        self.trial = trial
        self.scores: list[float] = []

    def evaluate(
        self,
        q_function: Callable[[th.Tensor], th.Tensor],
        timestep: int,
        seeds: Sequence[int],
        noise_levels: Sequence[float],
        device: th.device,
    ) -> list[MonteCarloEvaluation]:
        results = super().evaluate(q_function, timestep, seeds, noise_levels, device)
        step = self.n_done - 1  # 0: before training, not reported
        if step == 0:
            return results
        returns = [float(result.mean) for result in results]
        score = iqm(returns)
        self.scores.append(score)
        self.trial.set_user_attr("returns", returns)
        self.trial.set_user_attr("timestep", int(timestep))
        self.trial.set_user_attr("iqm_by_evaluation", list(self.scores))
        self.trial.report(score, step)
        if self.n_done < self.n_evals and self.trial.should_prune():
            raise optuna.TrialPruned(f"pruned at evaluation {step} of {self.n_evals - 1} ({timestep} steps): IQM {score:.4g}")
        return results

    @property
    def final_returns(self) -> list[float]:
        """Each member's mean return at the last evaluation."""
        return [float(evaluations[-1][1].mean) for evaluations in self.evaluations]


def run_trial(
    trial: optuna.Trial,
    algo: str,
    env_id: str,
    hyperparams: dict[str, Any],
    n_timesteps: int,
    n_evaluations: int,
    eval_episodes: int,
    seeds_per_trial: int,
    noise_level: float = 0.0,
    device: th.device | str = "auto",
    log_folder: str | Path | None = None,
    verbose: int = 0,
) -> float:
    """
    Train one fleet of ``seeds_per_trial`` members with the trial's hyperparameters and score it.

    :param trial: the Optuna trial (its number gives the seeds: :func:`trial_seeds`)
    :param algo: the fleet's algorithm
    :param env_id: the env id
    :param hyperparams: the fleet's keyword arguments (the entry with the trial's sample over it)
    :param n_timesteps: steps of each member
    :param n_evaluations: evaluations reported to the pruner, the last at the end
    :param eval_episodes: episodes per evaluation and member
    :param seeds_per_trial: members of the fleet
    :param noise_level: every member's action noise
    :param device: the fleet's device
    :param log_folder: ``--optimization-log-path``: each member's evaluations as ``trial_N/seed_S.npz``, or ``None``
    :param verbose: 1 to print a line per evaluation
    :return: the IQM of the members' final evaluation returns
    :raises optuna.TrialPruned: when the pruner stops the trial, or a member's loss becomes non-finite
    """
    seeds = trial_seeds(trial.number, seeds_per_trial)
    trial.set_user_attr("seeds", seeds)
    log_paths = None
    if log_folder is not None:
        folder = Path(log_folder) / f"trial_{trial.number}"
        folder.mkdir(parents=True, exist_ok=True)
        log_paths = [folder / f"seed_{seed}.npz" for seed in seeds]
    evaluation = TrialEvaluation(trial, env_id, n_evaluations, eval_episodes, log_paths=log_paths, verbose=verbose)
    fleet = Fleet(algo, env_id, seeds=seeds, noise_level=noise_level, device=device, **hyperparams)
    try:
        fleet.learn(n_timesteps, evaluation=evaluation)
    except FloatingPointError as error:
        # as rl-zoo3 prunes a trial whose model diverges
        trial.set_user_attr("pruned_because", str(error))
        raise optuna.TrialPruned(str(error)) from error
    finally:
        fleet.close()
    return iqm(evaluation.final_returns)


def measure_rates(
    algo: str,
    env_id: str,
    hyperparams: dict[str, Any],
    n_members: int,
    eval_episodes: int,
    noise_level: float = 0.0,
    device: th.device | str = "auto",
    steps: int = 200,
) -> tuple[float, float]:
    """
    Time a fleet of ``n_members`` at the entry's settings: its learning rate and its evaluation's step time.

    :param algo: the fleet's algorithm
    :param env_id: the env id
    :param hyperparams: the entry's fleet keyword arguments (the trials' own settings change the rate)
    :param n_members: K
    :param eval_episodes: episodes per evaluation and member
    :param noise_level: every member's action noise
    :param device: the fleet's device
    :param steps: steps timed, an update at each (after 20 of warm-up with learning)
    :return: agent-steps per second learning, and seconds per step of an evaluation's batch of K × episodes
    """
    import time

    settings = {**hyperparams, "learning_starts": 10}
    fleet = Fleet(algo, env_id, seeds=range(n_members), noise_level=noise_level, device=device, **settings)
    try:
        fleet.learn(20, log_interval=20)  # warm-up: buffers, first updates
        start = time.perf_counter()
        fleet.learn(steps, log_interval=steps)
        rate = n_members * steps / (time.perf_counter() - start)
        evaluation = FleetEvaluation(
            env_id, n_evals=2, n_episodes=eval_episodes, epsilon=EVAL_EPSILON, max_episode_steps=EVAL_MAX_EPISODE_STEPS
        )
        evaluation.schedule(0, 1, fleet.n_members)
        start = time.perf_counter()
        results = evaluation.evaluate(fleet.q_values, 0, fleet.seeds, fleet.noise_levels, fleet.device)
        batch_steps = max(int(np.max(result.lengths)) for result in results)
        eval_step_seconds = (time.perf_counter() - start) / batch_steps
    finally:
        fleet.close()
    return rate, eval_step_seconds


def episode_cap(env_id: str) -> int:
    """The longest an evaluation episode can be: the env's time limit or the protocol's cap, whichever is less."""
    spec = gym.spec(env_id)
    limit = spec.max_episode_steps or EVAL_MAX_EPISODE_STEPS
    return min(limit, EVAL_MAX_EPISODE_STEPS)
