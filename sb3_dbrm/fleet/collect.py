"""
K datasets collected at once, one per fleet member, with :func:`~sb3_dbrm.offline.collect_dataset`'s semantics.

Two ways to collect, as ``collect_dataset``'s:

- ``learn=True``: the fleet learns ``n_steps`` steps and each dataset is every transition its member stored (the
  thesis's off-policy datasets, Section 4.3): what ``collect_dataset(model, n_steps, learn=True)`` records of one
  SB3 model, for K members in lockstep.
- ``learn=False``: each member's greedy policy acts in a fresh fleet of its envs (member k reset with its seed),
  replaced by a uniformly random action with probability ``random_action_prob`` drawn from its own
  ``np.random.default_rng(seed)``; nothing is learned (the "exploration buffer" of Appendix B.1). These are the
  draws ``collect_dataset(fleet.member(k), n_steps, random_action_prob=..., seed=seed)`` makes, one for one.

With a ``checkpoint_dir`` the records are ``.npy`` files there (``records/``, one (K, n_steps, ...) array per field,
memory-mapped), flushed before every checkpoint. A collection killed and started again with the same arguments and
folder resumes from the last checkpoint (the fleet's while learning, ``acting_checkpoint.pt`` while acting),
rewrites the rows after it, and gives the datasets of an uninterrupted run (``tests/test_fleet_collect.py`` kills
one with SIGKILL).
"""

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces

from sb3_dbrm.fleet.checkpoint_files import load_state, save_state
from sb3_dbrm.fleet.envs import make_fleet_env
from sb3_dbrm.fleet.fleet import Fleet
from sb3_dbrm.fleet.progress import atomic_write, write_progress
from sb3_dbrm.offline.dataset import TransitionDataset

RECORDS_FOLDER = "records"
RECORDS_MANIFEST = "records.json"
ACTING_CHECKPOINT = "acting_checkpoint.pt"


class _Records:
    """
    Each member's transitions as (K, n_steps, ...) arrays: in memory, or ``.npy`` memmaps in ``folder``.

    The memmaps of an earlier attempt are reused when its manifest describes the same collection (a resumed one
    rewrites the rows after its checkpoint); otherwise they are made anew and ``fresh`` is true.
    """

    def __init__(self, n_members: int, n_steps: int, observation_space: spaces.Box, folder: Path | None, describe: dict):
        fields = {
            "observations": ((n_members, n_steps, *observation_space.shape), observation_space.dtype),
            "next_observations": ((n_members, n_steps, *observation_space.shape), observation_space.dtype),
            "actions": ((n_members, n_steps), np.dtype(np.int64)),
            "rewards": ((n_members, n_steps), np.dtype(np.float32)),
            "terminated": ((n_members, n_steps), np.dtype(np.bool_)),
            "truncated": ((n_members, n_steps), np.dtype(np.bool_)),
        }
        self.fresh = True
        # steps written by this process (a fresh record has nothing before them)
        self.written = 0
        if folder is None:
            self.arrays = {name: np.zeros(shape, dtype) for name, (shape, dtype) in fields.items()}
            return
        folder.mkdir(parents=True, exist_ok=True)
        manifest = folder / RECORDS_MANIFEST
        self.arrays = self._reopen(folder, fields) if manifest.exists() and _read(manifest) == describe else {}
        if self.arrays:
            self.fresh = False
            return
        manifest.unlink(missing_ok=True)
        self.arrays = {
            name: np.lib.format.open_memmap(folder / f"{name}.npy", mode="w+", dtype=dtype, shape=shape)
            for name, (shape, dtype) in fields.items()
        }
        self.flush()
        atomic_write(manifest, json.dumps(describe, sort_keys=True).encode())

    @staticmethod
    def _reopen(folder: Path, fields: dict) -> dict[str, np.ndarray]:
        arrays: dict[str, np.ndarray] = {}
        for name, (shape, dtype) in fields.items():
            path = folder / f"{name}.npy"
            if not path.exists():
                return {}
            array = np.lib.format.open_memmap(path, mode="r+")
            if array.shape != shape or array.dtype != dtype:
                return {}
            arrays[name] = array
        return arrays

    def add(
        self,
        step: int,
        observations: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_observations: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray,
    ) -> None:
        """Row ``step`` of every member."""
        if self.fresh and step > self.written:
            raise RuntimeError(
                f"the collection resumed at step {step} but its records of the steps before are gone: "
                "delete the checkpoint folder and collect again"
            )
        self.written = step + 1
        arrays = self.arrays
        arrays["observations"][:, step] = observations
        arrays["next_observations"][:, step] = next_observations
        arrays["actions"][:, step] = actions
        arrays["rewards"][:, step] = rewards
        arrays["terminated"][:, step] = terminated
        # as SB3's TimeLimit.truncated: an episode that terminates at its time limit terminated
        arrays["truncated"][:, step] = truncated & ~terminated

    def flush(self) -> None:
        """Write the memmaps' rows to disk (before a checkpoint that counts them)."""
        for array in self.arrays.values():
            if isinstance(array, np.memmap):
                array.flush()

    def member(self, k: int) -> dict[str, np.ndarray]:
        """Member k's arrays, in memory."""
        return {name: np.array(array[k]) for name, array in self.arrays.items()}


def collect_datasets(
    fleet: Fleet,
    n_steps: int,
    learn: bool = False,
    random_action_prob: float = 0.0,
    paths: Sequence[str | os.PathLike] | None = None,
    metadata: dict[str, Any] | Sequence[dict[str, Any]] | None = None,
    checkpoint_dir: str | os.PathLike | None = None,
    checkpoint_interval: int | None = None,
    tensorboard_log: str | os.PathLike | Sequence[str | os.PathLike] | None = None,
    log_interval: int = 1_000,
    progress_bar: bool = False,
) -> list[TransitionDataset]:
    """
    Run every member for ``n_steps`` steps and keep each member's transitions: one dataset per member.

    :param fleet: the fleet (a trained one, for ``learn=False``)
    :param n_steps: transitions to collect per member
    :param learn: the fleet learns while collecting (``Fleet.learn(n_steps)``), with its own exploration; else its
        greedy policies act, nothing learned
    :param random_action_prob: with ``learn=False``, probability of a uniformly random action at each step
    :param paths: if given, one ``.npz`` path per member to save its dataset to (atomically)
    :param metadata: extra entries for the datasets' metadata: one dict for all, or one per member
    :param checkpoint_dir: folder of the checkpoints and of the records while collecting: a collection started again
        with the same folder resumes (with ``learn=False``, call ``fleet.learn(...)`` with its checkpoint_dir first,
        as the first attempt did, so that the policies are the same)
    :param checkpoint_interval: steps between checkpoints (default: 10 a collection)
    :param tensorboard_log: with ``learn=True``, the members' TensorBoard folders (as ``Fleet.learn``'s)
    :param log_interval: with ``learn=True``, steps between log dumps
    :param progress_bar: show a progress bar
    :return: the datasets, member k's at index k; their metadata records how they were made (``collect_dataset``'s
        keys and ``"engine": "fleet"``)
    """
    k = fleet.n_members
    if isinstance(n_steps, bool) or not isinstance(n_steps, (int, np.integer)) or n_steps < 1:
        raise ValueError(f"`n_steps` must be an integer >= 1 (got {n_steps!r})")
    if not 0.0 <= random_action_prob <= 1.0:
        raise ValueError(f"`random_action_prob` must be in [0, 1] (got {random_action_prob})")
    if learn and random_action_prob != 0.0:
        raise ValueError("With learn=True the fleet explores with its own schedule: leave `random_action_prob` at 0")
    if paths is not None and len(paths) != k:
        raise ValueError(f"`paths` must hold one path per member ({k}), got {len(paths)}")
    extras = [dict(metadata or {})] * k if metadata is None or isinstance(metadata, dict) else list(metadata)
    if len(extras) != k:
        raise ValueError(f"`metadata` must be one dict or one per member ({k}), got {len(extras)}")
    integer = isinstance(checkpoint_interval, (int, np.integer)) and not isinstance(checkpoint_interval, bool)
    if checkpoint_interval is not None and (not integer or checkpoint_interval < 1):
        raise ValueError(f"`checkpoint_interval` must be an integer >= 1 or None (got {checkpoint_interval!r})")
    interval = int(checkpoint_interval or max(1, n_steps // 10))
    folder = None if checkpoint_dir is None else Path(checkpoint_dir)
    describe: dict[str, Any] = {"fingerprint": fleet.fingerprint(), "learn": learn, "n_steps": int(n_steps)}
    if not learn:
        # the policies that act: a checkpoint of other ones is not resumed
        describe.update(random_action_prob=float(random_action_prob), trained_steps=fleet.num_timesteps)
        describe["n_updates"] = fleet.n_updates
    observation_space = fleet.observation_space
    assert isinstance(observation_space, spaces.Box)
    records = _Records(k, n_steps, observation_space, None if folder is None else folder / RECORDS_FOLDER, describe)

    if learn:

        def record(step: int, *transitions: np.ndarray) -> None:
            records.add(step, *transitions)
            if folder is not None and ((step + 1) % interval == 0 or step + 1 == n_steps):
                records.flush()  # the fleet's checkpoint of this step follows

        fleet.learn(
            n_steps,
            tensorboard_log=tensorboard_log,
            log_interval=log_interval,
            checkpoint_dir=checkpoint_dir,
            checkpoint_interval=interval,
            progress_bar=progress_bar,
            recorder=record,
        )
    else:
        _act(fleet, records, n_steps, random_action_prob, folder, interval, describe, progress_bar)

    from sb3_dbrm import __version__

    datasets = []
    for member, extra in enumerate(extras):
        arrays = records.member(member)
        settings: dict[str, Any] = {
            "env_id": fleet.env_id,
            "collector": fleet.algo_class.__name__,
            "learn": learn,
            "n_steps": int(n_steps),
            "seed": fleet.seeds[member],
        }
        if learn:
            template = fleet.templates[fleet.members[member][0]]
            settings["exploration"] = {
                "initial_eps": template.exploration_initial_eps,
                "final_eps": template.exploration_final_eps,
                "fraction": template.exploration_fraction,
            }
        else:
            settings["random_action_prob"] = random_action_prob
        n_episodes = int((arrays["terminated"] | arrays["truncated"]).sum())
        dataset = TransitionDataset(
            **arrays,
            observation_space=observation_space,
            action_space=fleet.action_space,
            metadata={**settings, "n_episodes": n_episodes, "sb3_dbrm_version": __version__, "engine": "fleet", **extra},
        )
        if paths is not None:
            dataset.save(paths[member])
        datasets.append(dataset)
    return datasets


def _act(
    fleet: Fleet,
    records: _Records,
    n_steps: int,
    random_action_prob: float,
    folder: Path | None,
    interval: int,
    describe: dict[str, Any],
    progress_bar: bool,
) -> None:
    """Fill ``records`` with each member's greedy policy acting, a uniformly random action with probability p."""
    action_space = fleet.action_space
    assert isinstance(action_space, spaces.Discrete)
    start, n = int(action_space.start), int(action_space.n)
    env = make_fleet_env(fleet.env_id, fleet.seeds, fleet.noise_levels, fleet.max_episode_steps)
    # collect_dataset's stream: one coin a step, then the random action if the coin says so
    rngs = [np.random.default_rng(seed) for seed in fleet.seeds]
    checkpoint = None if folder is None else folder / ACTING_CHECKPOINT
    step, observations = 0, np.zeros(0)
    if checkpoint is not None and checkpoint.exists() and not records.fresh:
        state = load_state(checkpoint)
        if state["describe"] == describe:
            step, observations = int(state["step"]), state["observations"]
            env.set_state(state["env"])
            for rng, rng_state in zip(rngs, state["rngs"], strict=True):
                rng.bit_generator.state = rng_state
            fleet.seconds_before = float(state.get("seconds", 0.0))  # the learning's seconds included
    if step == 0:
        observations = env.reset()
    bar = None
    if progress_bar:
        from tqdm.auto import tqdm

        bar = tqdm(total=n_steps, initial=step, unit="step", smoothing=0.05)
    try:
        while step < n_steps:
            obs = th.as_tensor(observations, device=fleet.device).unsqueeze(1)
            actions = fleet.q_values(obs).argmax(dim=2).squeeze(1).cpu().numpy() + start
            for member, rng in enumerate(rngs):
                if rng.random() < random_action_prob:
                    actions[member] = rng.integers(start, start + n)
            next_observations, rewards, terminated, truncated = env.step(actions)
            records.add(step, observations, actions, rewards, next_observations, terminated, truncated)
            step += 1
            ended = terminated | truncated
            observations = env.reset(ended) if ended.any() else next_observations
            if checkpoint is not None and (step % interval == 0 or step == n_steps):
                records.flush()
                state = {
                    "describe": describe,
                    "step": step,
                    "observations": observations,
                    "env": env.get_state(),
                    "rngs": [rng.bit_generator.state for rng in rngs],
                    "seconds": fleet.elapsed_seconds,
                }
                _atomic_save(state, checkpoint)
                write_progress(checkpoint.parent, "acting", step, n_steps, state["seconds"])
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
        env.close()


def _read(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _atomic_save(state: dict[str, Any], path: Path) -> None:
    save_state(state, path)
