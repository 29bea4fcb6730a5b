"""
The sweep's datasets on the fleet engine: the datasets that differ only in their seed are collected as one fleet.

Datasets share a fleet when everything but the seed is the same (collecting algorithm, env, noise level,
hyperparameters, policy, number of transitions, training steps, random-action probability). The fleet collects
them with :func:`~sb3_dbrm.fleet.collect.collect_datasets`, which has ``collect_dataset``'s semantics, and each
dataset keeps the folder :func:`~sb3_dbrm.experiments.runs.execute_dataset` writes (``config.json``, ``tb/``,
``dataset.npz``, the collector's ``model.zip``, ``done.json`` last, which says ``"engine": "fleet"``), so the runs
that train on it, and the SB3 engine, read it alike. The fleet holds the locks of all its datasets' folders while
it collects and checkpoints (the records included) under ``<root>/<sweep>/.fleets/<group>``: a killed sweep
started again resumes the collection, and gives the datasets of an uninterrupted one; the checkpoint is deleted
once every dataset is marked done. Datasets whose collector the fleet cannot run are collected by SB3.

A ``trained`` dataset's collector first learns ``train_timesteps`` steps, as the collector of a ``learning`` dataset
of that many steps does (same algorithm, hyperparameters, env, noise level and seed: :func:`learned_source`).
When every dataset of a fleet has such a source already collected by a fleet (the thesis's p-norm exploration
buffers and its off-policy datasets), the fleet starts from the sources' collectors (``model.zip``) instead of
learning again: the same policies, so the same datasets as an uninterrupted collection
(``tests/test_fleet_collect.py`` compares them array by array), for none of the learning's compute. The
dataset's ``done.json`` names the source (``"collector_from"``) and its folder gets the source's collector and
TensorBoard logs.
"""

import hashlib
import json
import os
import shutil
import socket
import time
import traceback
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import torch as th

from sb3_dbrm import DSBRM
from sb3_dbrm.experiments.configs import DatasetConfig
from sb3_dbrm.experiments.fleet_runs import FLEETS_FOLDER, with_held_folders
from sb3_dbrm.experiments.runs import Outcome, dataset_folder, model_kwargs
from sb3_dbrm.experiments.storage import (
    CONFIG_FILE,
    DONE_FILE,
    atomic_save_model,
    atomic_write_bytes,
    atomic_write_json,
    is_done,
    wipe,
)
from sb3_dbrm.fleet import Fleet, collect_datasets
from sb3_dbrm.fleet.envs import BATCHED_ENV_IDS
from sb3_dbrm.fleet.fleet import ALGORITHMS as FLEET_ALGORITHMS
from sb3_dbrm.fleet.fleet import CHECKPOINT_FILE, SUPPORTED_HYPERPARAMS

# the fields of DatasetConfig this module knows how to collect with: a dataset with another is left to SB3
KNOWN_FIELDS = {
    "algo",
    "policy",
    "n_steps",
    "train_timesteps",
    "random_action_prob",
    "hyperparams",
    "env_id",
    "noise_level",
    "seed",
    "max_episode_steps",
    "best_checkpoint_freq",
}
# checkpoints per collection phase: a killed collection loses at most a tenth of its work
CHECKPOINTS_PER_PHASE = 10


@dataclass(frozen=True)
class DatasetGroup:
    """
    Datasets collected as one fleet, member k collecting ``datasets[k]``.

    :param sweep: the sweep that collects them (its folder holds the checkpoint)
    :param datasets: the datasets, one seed each
    """

    sweep: str
    datasets: tuple[DatasetConfig, ...]

    @property
    def group_id(self) -> str:
        """A stable name for the group's checkpoint folder."""
        text = json.dumps(sorted(dataset.dataset_id for dataset in self.datasets))
        return f"datasets_{self.datasets[0].algo}_{hashlib.sha256(text.encode()).hexdigest()[:12]}"

    def checkpoint_dir(self, root: str | os.PathLike) -> Path:
        """The folder of the fleet's checkpoint (and records) under the output root."""
        return Path(root) / self.sweep / FLEETS_FOLDER / self.group_id


def fleet_collects(dataset: DatasetConfig) -> bool:
    """Whether the fleet engine can collect this dataset (otherwise the sweep collects it with one SB3 model)."""
    if {field.name for field in fields(dataset)} - KNOWN_FIELDS:
        return False
    if dataset.algo not in FLEET_ALGORITHMS or dataset.policy not in ("learning", "trained"):
        return False
    if issubclass(FLEET_ALGORITHMS[dataset.algo], DSBRM) and dataset.env_id not in BATCHED_ENV_IDS:
        return False  # its second samples come from a batched fleet env's sample_next
    policy, kwargs = model_kwargs(dataset.hyperparams)
    if policy != "MlpPolicy" or set(kwargs) - set(SUPPORTED_HYPERPARAMS):
        return False
    return not callable(kwargs.get("learning_rate"))


def learned_source(dataset: DatasetConfig) -> DatasetConfig | None:
    """
    The ``learning`` dataset whose collector ends where a ``trained`` dataset's collector starts to act.

    :param dataset: a dataset
    :return: for a ``trained`` dataset, the ``learning`` dataset of ``train_timesteps`` transitions with everything
        else the same (its collector learned exactly what this one's learns first); ``None`` for a ``learning`` one
    """
    if dataset.policy != "trained":
        return None
    return replace(dataset, policy="learning", n_steps=dataset.train_timesteps, train_timesteps=0, random_action_prob=0.0)


def fleet_source(dataset: DatasetConfig, root: str | os.PathLike) -> Path | None:
    """
    The folder of a ``trained`` dataset's :func:`learned_source` when a fleet has collected it, else ``None``.

    :param dataset: a dataset
    :param root: the output root
    :return: the source's folder, done and collected by the fleet engine (the engine whose learning this fleet's
        would repeat)
    """
    source = learned_source(dataset)
    if source is None or not fleet_collects(source):
        return None
    folder = dataset_folder(root, source)
    if not is_done(folder):
        return None
    try:
        marker = json.loads((folder / DONE_FILE).read_text())
    except (OSError, ValueError):
        return None
    return folder if marker.get("engine") == "fleet" and (folder / "model.zip").exists() else None


def group_datasets(datasets: list[DatasetConfig], sweep: str) -> list[DatasetGroup]:
    """
    Split datasets into fleets: those that differ only in their seed, in first-appearance order.

    :param datasets: datasets the fleet engine can collect
    :param sweep: the sweep collecting them
    :return: the groups
    """
    by_key: dict[str, list[DatasetConfig]] = {}
    for dataset in datasets:
        shared = {key: value for key, value in dataset.to_dict().items() if key != "seed"}
        by_key.setdefault(json.dumps(shared, sort_keys=True, default=repr), []).append(dataset)
    groups = []
    for members in by_key.values():
        unique = {dataset.seed: dataset for dataset in members}  # one dataset per seed
        groups.append(DatasetGroup(sweep, tuple(unique.values())))
    return groups


def execute_dataset_fleet(group: DatasetGroup, root: str) -> list[Outcome]:
    """
    Collect a group's datasets as one fleet, unless done or held elsewhere; each folder marked done last.

    :param group: the datasets
    :param root: the output root
    :return: one outcome per dataset
    """
    start = time.perf_counter()
    th.set_num_threads(1)

    def work(done: list[bool]) -> list[Outcome]:
        if any(done):  # another runner finished some meanwhile: collect the others
            rest = [dataset for dataset, finished in zip(group.datasets, done, strict=True) if not finished]
            return _collect_held(DatasetGroup(group.sweep, tuple(rest)), root, start)
        return _collect_held(group, root, start)

    ids = [dataset.dataset_id for dataset in group.datasets]
    return with_held_folders("dataset", ids, [dataset_folder(root, dataset) for dataset in group.datasets], work)


def _collect_held(group: DatasetGroup, root: str, start: float) -> list[Outcome]:
    folders = [dataset_folder(root, dataset) for dataset in group.datasets]
    checkpoint_dir = group.checkpoint_dir(root)
    if not (checkpoint_dir / CHECKPOINT_FILE).exists():
        for folder, dataset in zip(folders, group.datasets, strict=True):
            wipe(folder)  # what a killed attempt left
            atomic_write_json(folder / CONFIG_FILE, dataset.to_dict())
    found = [fleet_source(dataset, root) for dataset in group.datasets]
    sources = [source for source in found if source is not None]
    if len(sources) < len(found):
        sources = []  # the fleet learns: its members learn together or not at all
    try:
        summaries, earlier = _collect_fleet(group, folders, checkpoint_dir, sources or None)
    except Exception as error:
        for folder in folders:
            atomic_write_bytes(folder / "error.txt", traceback.format_exc().encode())
        message = f"{type(error).__name__}: {error}"
        seconds = time.perf_counter() - start
        return [Outcome("dataset", dataset.dataset_id, "failed", seconds, error=message) for dataset in group.datasets]
    fleet_seconds = time.perf_counter() - start + earlier  # the earlier attempts' up to the checkpoint resumed from
    seconds = fleet_seconds / len(group.datasets)  # each dataset's share, as for the runs of a fleet
    outcomes = []
    for k, (folder, dataset, summary) in enumerate(zip(folders, group.datasets, summaries, strict=True)):
        marker = {"summary": summary, "seconds": seconds, "host": socket.gethostname(), "pid": os.getpid()}
        marker.update(finished_at=time.strftime("%Y-%m-%dT%H:%M:%S%z"), engine="fleet", fleet=group.group_id)
        marker["fleet_seconds"] = fleet_seconds
        if sources:
            marker["collector_from"] = sources[k].name
        atomic_write_json(folder / DONE_FILE, marker)
        outcomes.append(Outcome("dataset", dataset.dataset_id, "done", seconds, summary))
    # every dataset is marked done: the records and the fleet's checkpoint have no more use
    shutil.rmtree(checkpoint_dir, ignore_errors=True)
    return outcomes


def _start_from_sources(fleet: Fleet, sources: list[Path], train_timesteps: int) -> None:
    """Each member's weights and counters from its source's collector: the fleet as after ``learn(train_timesteps)``."""
    models = [fleet.algo_class.load(folder / "model.zip", device=fleet.device) for folder in sources]
    for member, model in enumerate(models):
        if model.num_timesteps != train_timesteps or model._n_updates != models[0]._n_updates:
            raise ValueError(f"{sources[member]}: its collector learned {model.num_timesteps} steps, not {train_timesteps}")
        fleet.q_net.load_member(member, model.q_net)
        if fleet.q_target is not None:
            fleet.q_target.load_member(member, model.q_net_target)
    fleet.num_timesteps, fleet.n_updates = train_timesteps, int(models[0]._n_updates)


def _collect_fleet(
    group: DatasetGroup, folders: list[Path], checkpoint_dir: Path, sources: list[Path] | None = None
) -> tuple[list[dict[str, Any]], float]:
    first = group.datasets[0]
    _, kwargs = model_kwargs(first.hyperparams)
    fleet = Fleet(
        first.algo,
        first.env_id,
        seeds=[dataset.seed for dataset in group.datasets],
        noise_level=first.noise_level,
        names=[dataset.dataset_id for dataset in group.datasets],
        device="cpu",
        max_episode_steps=getattr(first, "max_episode_steps", None),
        best_checkpoint_freq=first.best_checkpoint_freq,
        **kwargs,
    )
    tensorboard_log = [folder / "tb" for folder in folders]
    metadata = [{"noise_level": dataset.noise_level, "dataset_config": dataset.to_dict()} for dataset in group.datasets]
    collect: dict[str, Any] = dict(
        metadata=metadata,
        checkpoint_dir=checkpoint_dir,
        checkpoint_interval=max(1, first.n_steps // CHECKPOINTS_PER_PHASE),
    )
    if first.policy == "learning":
        datasets = collect_datasets(fleet, first.n_steps, learn=True, tensorboard_log=tensorboard_log, **collect)
    elif sources is not None:
        _start_from_sources(fleet, sources, first.train_timesteps)
        datasets = collect_datasets(fleet, first.n_steps, random_action_prob=first.random_action_prob, **collect)
    else:
        interval = max(1, first.train_timesteps // CHECKPOINTS_PER_PHASE)
        fleet.learn(
            first.train_timesteps, tensorboard_log=tensorboard_log, checkpoint_dir=checkpoint_dir, checkpoint_interval=interval
        )
        datasets = collect_datasets(fleet, first.n_steps, random_action_prob=first.random_action_prob, **collect)
    summaries = []
    for member, (folder, dataset) in enumerate(zip(folders, datasets, strict=True)):
        dataset.save(folder / "dataset.npz")
        if sources is None:
            atomic_save_model(fleet.member(member), folder / "model.zip")
        else:  # the collector is the source's, its learning curves too
            atomic_write_bytes(folder / "model.zip", (sources[member] / "model.zip").read_bytes())
            if (sources[member] / "tb").is_dir():
                shutil.copytree(sources[member] / "tb", folder / "tb", dirs_exist_ok=True)
        summaries.append({"n_steps": len(dataset), "n_episodes": dataset.metadata["n_episodes"]})
    fleet.close()
    return summaries, fleet.seconds_before
