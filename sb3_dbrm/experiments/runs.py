"""
One task of a sweep, as a worker process runs it: train and evaluate one run, or collect one dataset.

Folder layout under the output root::

    <root>/<sweep name>/<run id>/       one run: config.json, tb/ (TensorBoard), evaluations.npz,
                                        model.zip, results.csv (tidy, one row per evaluation), done.json
    <root>/datasets/<dataset id>/       one dataset, shared by the runs (and sweeps) that train on it:
                                        config.json, dataset.npz, model.zip (the collector), done.json
"""

import functools
import os
import socket
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

from sb3_dbrm import DSBRM
from sb3_dbrm.callbacks import BellmanResidualCallback, RestoreBestCheckpoint, TerminationCounter, ThesisEvalCallback
from sb3_dbrm.common.diagnostics import replay_action_gap, value_calibration
from sb3_dbrm.common.heads import QHeadPolicy
from sb3_dbrm.experiments.configs import DatasetConfig, RunConfig
from sb3_dbrm.experiments.results import tidy_rows, write_csv
from sb3_dbrm.experiments.spec_checks import ALGORITHMS, HEAD_KWARGS, activation_from_name
from sb3_dbrm.experiments.storage import (
    CONFIG_FILE,
    DONE_FILE,
    atomic_save_model,
    atomic_write_bytes,
    atomic_write_json,
    is_done,
    read_json,
    task_lock,
    wipe,
)
from sb3_dbrm.experiments.thesis_kwargs import thesis_settings
from sb3_dbrm.offline import TransitionDataset, collect_dataset, train_offline

DATASETS_FOLDER = "datasets"


@dataclass(frozen=True)
class Outcome:
    """
    What became of one task.

    :param kind: ``run`` or ``dataset``
    :param task_id: the run or dataset id
    :param status: ``done`` (finished now), ``skipped`` (finished before), ``busy`` (another runner holds it)
        or ``failed``
    :param seconds: wall-clock time of this attempt
    :param summary: the task's summary (a run's final evaluation; a dataset's size)
    :param error: the error, when failed
    """

    kind: str
    task_id: str
    status: str
    seconds: float = 0.0
    summary: dict[str, Any] = field(default_factory=dict)
    error: str | None = None


def run_folder(root: str | os.PathLike, run: RunConfig) -> Path:
    """The folder of a run."""
    return Path(root) / run.sweep / run.run_id


def dataset_folder(root: str | os.PathLike, dataset: DatasetConfig) -> Path:
    """The folder of a dataset."""
    return Path(root) / DATASETS_FOLDER / dataset.dataset_id


def make_env(
    env_id: str, noise_level: float = 0.0, max_episode_steps: int | None = None, double_sample: bool = False
) -> gym.Env:
    """
    The environment of a run: ``env_id``, with transition noise when ``noise_level > 0`` (thesis Section 4.2).

    :param env_id: registered environment id
    :param noise_level: probability of executing a uniformly random action instead of the agent's
    :param max_episode_steps: replace the environment's time limit (``None``: keep it)
    :param double_sample: draw a second next state at every step (DSBRM's data), outside the noise
    :return: the environment
    """
    env = gym.make(env_id) if max_episode_steps is None else gym.make(env_id, max_episode_steps=max_episode_steps)
    if noise_level > 0:
        from sb3_dbrm.wrappers import RandomActionWrapper

        env = RandomActionWrapper(env, noise_level)
    if double_sample:
        from sb3_dbrm.wrappers import DoubleSampleWrapper

        env = DoubleSampleWrapper(env)
    return env


def model_kwargs(hyperparams: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    """
    A spec's hyperparameters as an SB3 constructor takes them: the policy, and the rest with names resolved.

    :param hyperparams: the spec's keyword arguments (``policy`` among them, activations by name, lists for tuples)
    :return: ``(policy, kwargs)``
    """
    kwargs = dict(hyperparams)
    policy = kwargs.pop("policy", "MlpPolicy")
    if "policy_kwargs" in kwargs:
        policy_kwargs = dict(kwargs["policy_kwargs"])
        for name in ("activation_fn", "head_activation_fn"):
            if name in policy_kwargs:
                policy_kwargs[name] = activation_from_name(str(policy_kwargs[name]))
        kwargs["policy_kwargs"] = policy_kwargs
    if isinstance(kwargs.get("train_freq"), list):
        kwargs["train_freq"] = tuple(kwargs["train_freq"])
    return policy, kwargs


def build_model(
    algo: str,
    hyperparams: dict[str, Any],
    env_id: str,
    noise_level: float,
    seed: int,
    tensorboard_log: Path,
    max_episode_steps: int | None = None,
) -> DQN:
    """
    The algorithm of a run, on a single seeded (Monitor-wrapped) environment.

    :param algo: a key of :data:`~sb3_dbrm.experiments.spec_checks.ALGORITHMS`
    :param hyperparams: the spec's keyword arguments (``policy`` among them; activation names resolved here), on
        top of the thesis's settings for DBRM and its subclasses (:func:`~sb3_dbrm.experiments.thesis_kwargs.thesis_settings`:
        a spec's ``dbrm: {}`` is the thesis's DBRM, whatever the class defaults)
    :param env_id: environment id
    :param noise_level: transition noise
    :param seed: seed of the model and its environment
    :param tensorboard_log: TensorBoard folder
    :param max_episode_steps: the training episodes' time limit, replacing the env's (``None``: keep it)
    :return: the model
    """
    policy_name, spec_kwargs = model_kwargs(hyperparams)
    kwargs = thesis_settings(ALGORITHMS[algo], spec_kwargs)
    policy: str | type = policy_name
    if algo == "dqn" and policy == "MlpPolicy" and set(kwargs.get("policy_kwargs") or {}) & set(HEAD_KWARGS):
        policy = QHeadPolicy  # SB3's DQN MlpPolicy has no Q-head options; QHeadPolicy is that policy with them
    double_sample = issubclass(ALGORITHMS[algo], DSBRM)  # inside Monitor, which make_vec_env adds
    factory = functools.partial(make_env, env_id, noise_level, max_episode_steps, double_sample=double_sample)
    env = make_vec_env(factory, n_envs=1, seed=seed)
    return ALGORITHMS[algo](policy, env, seed=seed, tensorboard_log=str(tensorboard_log), verbose=0, **kwargs)


def _attempt(kind: str, task_id: str, folder: Path, config: dict[str, Any], work: Any, blocking: bool = False) -> Outcome:
    """Run ``work(folder)`` under the folder's lock unless finished or held elsewhere; mark it done last."""
    start = time.perf_counter()
    th.set_num_threads(1)  # one core per task: the pool runs one task per core
    with task_lock(folder, blocking) as held:
        if not held:
            return Outcome(kind, task_id, "busy")
        if is_done(folder):
            return Outcome(kind, task_id, "skipped", summary=read_json(folder / DONE_FILE).get("summary", {}))
        wipe(folder)  # what a killed attempt left
        atomic_write_json(folder / CONFIG_FILE, config)
        try:
            summary = work(folder)
        except Exception as error:
            atomic_write_bytes(folder / "error.txt", traceback.format_exc().encode())
            return Outcome(kind, task_id, "failed", time.perf_counter() - start, error=f"{type(error).__name__}: {error}")
        seconds = time.perf_counter() - start
        done = {"summary": summary, "seconds": seconds, "host": socket.gethostname(), "pid": os.getpid()}
        done["finished_at"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        atomic_write_json(folder / DONE_FILE, done)
    return Outcome(kind, task_id, "done", seconds, summary)


def execute_run(run: RunConfig, root: str) -> Outcome:
    """
    Train and evaluate one run in its folder, unless it is finished or another runner holds it.

    :param run: the run
    :param root: the output root
    :return: the outcome
    """
    return _attempt("run", run.run_id, run_folder(root, run), run.to_dict(), functools.partial(_train, run, root))


def execute_dataset(dataset: DatasetConfig, root: str, wait: bool = False) -> Outcome:
    """
    Collect one dataset in its folder, unless it is there already or another runner is collecting it.

    :param dataset: the dataset
    :param root: the output root
    :param wait: if another runner is collecting it, wait for it (and collect it if that runner failed)
    :return: the outcome
    """
    folder = dataset_folder(root, dataset)
    work = functools.partial(_collect, dataset)
    return _attempt("dataset", dataset.dataset_id, folder, dataset.to_dict(), work, blocking=wait)


def load_dataset(dataset: DatasetConfig, root: str) -> TransitionDataset:
    """
    The dataset, collected here if no runner has (waiting for one that is collecting it).

    :param dataset: the dataset
    :param root: the output root
    :return: the transitions
    """
    folder = dataset_folder(root, dataset)
    if not is_done(folder):
        outcome = execute_dataset(dataset, root, wait=True)
        if outcome.status == "failed":
            raise RuntimeError(f"collecting dataset {dataset.dataset_id} failed: {outcome.error}")
    return TransitionDataset.load(folder / "dataset.npz")


def _train(run: RunConfig, root: str, folder: Path) -> dict[str, Any]:
    model = build_model(run.algo, run.hyperparams, run.env_id, run.noise_level, run.seed, folder / "tb", run.max_episode_steps)
    eval_env = functools.partial(
        make_env, run.env_id, run.noise_level, run.eval_max_episode_steps if run.eval_replace_time_limit else None
    )
    evaluation = ThesisEvalCallback(
        eval_env,
        n_evals=run.n_evals,
        n_episodes=run.eval_episodes,
        epsilon=run.eval_epsilon,
        max_episode_steps=run.eval_max_episode_steps,
        seed=run.seed,
        log_path=folder / "evaluations.npz",
    )
    callbacks: list[BaseCallback] = [evaluation]
    if run.best_checkpoint_freq is not None and run.mode == "online":
        # first: callbacks end in their order, so the last evaluation sees the restored policy
        callbacks.insert(0, RestoreBestCheckpoint(run.best_checkpoint_freq))
    if run.algo in ("dqn", "double_dqn"):
        callbacks.append(BellmanResidualCallback())  # train/bellman_residual, as DBRM logs it
    diagnostics: dict[str, float] = {}
    terminations: list[int] | None = None  # online runs only
    if run.mode == "online":
        # training statistics dumped at every episode's end: the finest curves for the reports to smooth
        counter = TerminationCounter()
        model.learn(run.n_timesteps, callback=[*callbacks, counter], log_interval=1)
        terminations = counter.steps
        diagnostics["action_gap"] = replay_action_gap(model)
    else:
        assert run.dataset is not None
        # at least one log dump between evaluations, so that each has its training statistics
        log_interval = max(1, min(1_000, run.n_timesteps // (run.n_evals - 1)))
        dataset = load_dataset(run.dataset, root)
        train_offline(model, dataset, run.n_timesteps, callback=callbacks, log_interval=log_interval)
    evaluation.evaluator.close()  # type: ignore[union-attr]
    model.logger.close()
    atomic_save_model(model, folder / "model.zip")
    # mc0 in the training episodes' env: the returns the values were learned from
    calibration_env = make_env(run.env_id, run.noise_level, run.max_episode_steps)
    calibration = value_calibration(model, calibration_env, n_episodes=10, seed=10_000 * run.seed)
    diagnostics.update(q0=calibration.q0, mc0=calibration.mc0)
    rows = tidy_rows(run, evaluation.evaluations, folder / "tb", terminations=terminations, diagnostics=diagnostics)
    write_csv(rows, folder / "results.csv")
    last = rows[-1]
    return {key: last[key] for key in ("timestep", "mc_return", "ci_low", "ci_high")}


def _collect(dataset: DatasetConfig, folder: Path) -> dict[str, Any]:
    model = build_model(dataset.algo, dataset.hyperparams, dataset.env_id, dataset.noise_level, dataset.seed, folder / "tb")
    metadata = {"noise_level": dataset.noise_level, "dataset_config": dataset.to_dict()}
    freq = dataset.best_checkpoint_freq
    restore = None if freq is None else RestoreBestCheckpoint(freq)
    if dataset.policy == "learning":
        transitions = collect_dataset(
            model, dataset.n_steps, learn=True, seed=dataset.seed, metadata=metadata, callback=restore
        )
    else:
        model.learn(dataset.train_timesteps, callback=restore)
        transitions = collect_dataset(
            model, dataset.n_steps, random_action_prob=dataset.random_action_prob, seed=dataset.seed, metadata=metadata
        )
    transitions.save(folder / "dataset.npz")
    atomic_save_model(model, folder / "model.zip")
    return {"n_steps": len(transitions), "n_episodes": transitions.metadata["n_episodes"]}
