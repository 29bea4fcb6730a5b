"""
The configurations a spec expands to: one run (:class:`RunConfig`), one dataset (:class:`DatasetConfig`) and the
sweep (:class:`SweepSpec`), each naming its folder.
"""

import hashlib
import json
import re
from dataclasses import asdict, dataclass, field
from typing import Any


def _short(value: Any) -> str:
    return json.dumps(value, sort_keys=True, default=str)


def config_hash(config: dict[str, Any]) -> str:
    """
    A short, stable hash of a JSON-serializable configuration.

    :param config: the configuration
    :return: 8 hex digits
    """
    return hashlib.sha256(_short(config).encode()).hexdigest()[:8]


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=-]", "-", text)


@dataclass(frozen=True)
class DatasetConfig:
    """
    How to collect one off-policy dataset, in one (env, noise level, seed); shared by the runs that train on it.

    :param algo: the collecting algorithm
    :param policy: ``learning`` (record the agent's transitions while it learns, thesis Section 4.3) or
        ``trained`` (learn ``train_timesteps`` first, then record its greedy policy acting with
        ``random_action_prob``, thesis Appendix B.1)
    :param n_steps: transitions to collect
    :param train_timesteps: with ``trained``, the learning steps before collecting
    :param random_action_prob: with ``trained``, probability of a uniformly random action
    :param hyperparams: the collecting algorithm's keyword arguments
    :param env_id: environment id
    :param noise_level: probability that the environment ignores the action (0: deterministic)
    :param seed: seed of the collection
    :param best_checkpoint_freq: the collector restores its best checkpoint when its learning ends, checked every
        this many steps (:class:`~sb3_dbrm.callbacks.RestoreBestCheckpoint`); ``None``: no restore
    """

    algo: str
    policy: str
    n_steps: int
    train_timesteps: int
    random_action_prob: float
    hyperparams: dict[str, Any]
    env_id: str
    noise_level: float
    seed: int
    best_checkpoint_freq: int | None = None

    @property
    def dataset_id(self) -> str:
        """Folder name: readable (env, noise, seed) and a hash of the whole configuration."""
        return _safe(f"{self.env_id}_noise{self.noise_level!r}_seed{self.seed}_{config_hash(self.to_dict())}")

    def to_dict(self) -> dict[str, Any]:
        """The configuration as a JSON-serializable dict (``best_checkpoint_freq`` only when set)."""
        config = asdict(self)
        # datasets made before the key existed keep their ids and config.json
        if config["best_checkpoint_freq"] is None:
            del config["best_checkpoint_freq"]
        return config


@dataclass(frozen=True)
class RunConfig:
    """
    One run of the grid: an algorithm trained in one environment with one seed, evaluated by the thesis's protocol.

    :param sweep: the sweep's name
    :param mode: ``online`` (``learn()``) or ``offline`` (gradient steps on ``dataset``)
    :param algo: algorithm name, a key of :data:`~sb3_dbrm.experiments.spec_checks.ALGORITHMS`
    :param env_id: environment id
    :param noise_level: probability that the environment ignores the action (0: deterministic)
    :param seed: seed of the run (training and evaluation)
    :param n_timesteps: environment steps (online) or gradient steps (offline)
    :param hyperparams: the algorithm's keyword arguments (the spec's, with the grid's extra keys)
    :param extra: the grid's extra keys for this run (hyperparameters swept over, e.g. ``p``)
    :param max_episode_steps: the training episodes' time limit, replacing the env's registered one (``None``:
        keep it); evaluation episodes have their own cap, ``eval_max_episode_steps``
    :param n_evals: evaluations over the run
    :param eval_episodes: episodes per evaluation
    :param eval_epsilon: random-action probability during evaluation
    :param eval_max_episode_steps: cap on evaluation episodes
    :param eval_replace_time_limit: make the cap the evaluation env's only time limit
    :param dataset: the dataset of an offline run
    :param best_checkpoint_freq: an online run restores its best checkpoint at the end of training, checked every
        this many steps (:class:`~sb3_dbrm.callbacks.RestoreBestCheckpoint`, before the last evaluation); ``None``:
        no restore
    """

    sweep: str
    mode: str
    algo: str
    env_id: str
    noise_level: float
    seed: int
    n_timesteps: int
    hyperparams: dict[str, Any]
    extra: dict[str, Any] = field(default_factory=dict)
    max_episode_steps: int | None = None
    n_evals: int = 11
    eval_episodes: int = 100
    eval_epsilon: float = 0.02
    eval_max_episode_steps: int | None = 1_000
    eval_replace_time_limit: bool = False
    dataset: DatasetConfig | None = None
    best_checkpoint_freq: int | None = None

    @property
    def run_id(self) -> str:
        """
        Folder name in the sweep's folder, readable: algorithm, env, noise level, seed and the extra grid keys.

        Unique within a sweep, not across sweeps (the on-policy and the offline sweeps both have a
        ``dbrm_Acrobot-v1_noise0.0_seed0``): a run is ``(sweep, run_id)``, the path of its folder.
        """
        parts = [self.algo, self.env_id, f"noise{self.noise_level!r}", f"seed{self.seed}"]
        parts += [f"{key}{value}" for key, value in self.extra.items()]
        return _safe("_".join(parts))

    def to_dict(self) -> dict[str, Any]:
        """The configuration as a JSON-serializable dict (``max_episode_steps`` and ``best_checkpoint_freq`` only when set)."""
        config = asdict(self)
        # the config.json of runs made before the keys existed, which the runner compares, has no such entries
        for key in ("max_episode_steps", "best_checkpoint_freq"):
            if config[key] is None:
                del config[key]
        if self.dataset is not None:
            config["dataset"] = self.dataset.to_dict()
        return config


@dataclass(frozen=True)
class SweepSpec:
    """
    A parsed and checked spec.

    :param name: the sweep's name (its folder)
    :param mode: ``online`` or ``offline``
    :param runs: the grid, one entry per run
    :param datasets: the datasets the offline runs need, each once
    :param raw: the spec as read
    """

    name: str
    mode: str
    runs: list[RunConfig]
    datasets: list[DatasetConfig]
    raw: dict[str, Any]
