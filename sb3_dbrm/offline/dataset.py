"""A fixed dataset of transitions, its ``.npz`` format, and its loading into an SB3 replay buffer."""

import json
import os
import tempfile
import zipfile
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

FORMAT_VERSION = 1
ARRAYS = ("observations", "actions", "rewards", "next_observations", "terminated", "truncated")
KEYS = (*ARRAYS, "observation_space", "action_space", "metadata", "format_version")


class DatasetError(ValueError):
    """A dataset that cannot be trained on: the message names the file or field and how many entries are wrong."""


def space_to_json(space: spaces.Space) -> str:
    """
    Describe a Box or Discrete space in JSON (``inf`` bounds are written as ``Infinity``).

    :param space: the space
    :return: its JSON description
    """
    if isinstance(space, spaces.Box):
        description: dict[str, Any] = {
            "type": "Box",
            "low": space.low.tolist(),
            "high": space.high.tolist(),
            "shape": list(space.shape),
            "dtype": str(space.dtype),
        }
    elif isinstance(space, spaces.Discrete):
        description = {"type": "Discrete", "n": int(space.n), "start": int(space.start)}
    else:
        raise NotImplementedError(f"Datasets support Box and Discrete spaces, not {space}")
    return json.dumps(description)


def space_from_json(text: str) -> spaces.Space:
    """
    The space described by :func:`space_to_json`.

    :param text: JSON description
    :return: the space
    """
    try:
        description = json.loads(text)
        if description["type"] == "Box":
            dtype = np.dtype(description["dtype"])
            low = np.array(description["low"], dtype=dtype).reshape(description["shape"])
            high = np.array(description["high"], dtype=dtype).reshape(description["shape"])
            return spaces.Box(low=low, high=high, dtype=dtype)  # type: ignore[arg-type]
        if description["type"] == "Discrete":
            return spaces.Discrete(description["n"], start=description["start"])
    except (ValueError, TypeError, KeyError, AttributeError) as error:
        raise DatasetError(
            f"not a space description written by space_to_json ({type(error).__name__}: {error}): {text!r}"
        ) from None
    raise DatasetError(f"unknown space type {description['type']!r}; allowed: 'Box', 'Discrete'")


@dataclass
class TransitionDataset:
    """
    Transitions (s, a, r, s') collected once and reused by off-policy training (thesis Section 4.3).

    Saved as one ``.npz`` file holding the arrays below (first axis: transitions, in collection order)
    plus ``observation_space`` and ``action_space`` (JSON, see :func:`space_to_json`), ``metadata`` (JSON:
    the settings that made the dataset) and ``format_version``. It is read without pickle.

    :param observations: s, shape ``(n, *observation_shape)``
    :param actions: a, shape (n,) for a Discrete action space
    :param rewards: r, shape (n,)
    :param next_observations: s' (the true last observation at the end of an episode), same shape as ``observations``
    :param terminated: whether s' is terminal (no bootstrapping from it), shape (n,)
    :param truncated: whether the episode was cut at s' by a time limit (s' is not terminal), shape (n,)
    :param observation_space: the environment's observation space
    :param action_space: the environment's action space
    :param metadata: JSON-serializable description of how the dataset was collected
    """

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_observations: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    observation_space: spaces.Space
    action_space: spaces.Space
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """
        Refuse what no training should see: arrays of mismatched lengths or shapes, NaN or infinite observations or
        rewards, actions outside the action space, flags that are not booleans.

        Called on construction (so on :meth:`load` too).

        :raises DatasetError: naming the field and how many of its entries are wrong
        """
        arrays = {name: np.asarray(getattr(self, name)) for name in ARRAYS}
        n = len(arrays["observations"]) if arrays["observations"].ndim else 0
        for name, array in arrays.items():
            if array.ndim == 0 or len(array) != n:
                raise DatasetError(f"`{name}` has {len(array) if array.ndim else 'no'} transitions, `observations` has {n}")
            if not (np.issubdtype(array.dtype, np.number) or array.dtype == np.bool_):
                raise DatasetError(f"`{name}`: expected numbers, got an array of dtype {array.dtype}")
        if isinstance(self.observation_space, spaces.Box):
            for name in ("observations", "next_observations"):
                if arrays[name].shape[1:] != self.observation_space.shape:
                    raise DatasetError(
                        f"`{name}` has shape {arrays[name].shape}, expected (n, *{self.observation_space.shape}) "
                        f"for the observation space {self.observation_space}"
                    )
        for name in ("rewards", "terminated", "truncated"):
            if arrays[name].ndim != 1:
                raise DatasetError(f"`{name}` has shape {arrays[name].shape}, expected ({n},)")
        for name in ("terminated", "truncated"):
            if arrays[name].dtype != np.bool_:
                raise DatasetError(f"`{name}`: expected booleans, got an array of dtype {arrays[name].dtype}")
        for name in ("observations", "next_observations", "rewards"):
            bad = ~np.isfinite(arrays[name].reshape(n, -1).astype(np.float64)).all(axis=1)
            if bad.any():
                raise DatasetError(
                    f"`{name}`: {int(bad.sum())} of {n} transitions hold NaN or infinite values (the first at index "
                    f"{int(np.argmax(bad))}); no training on them"
                )
        if isinstance(self.action_space, spaces.Discrete):
            actions = arrays["actions"].reshape(n, -1).astype(np.float64)
            if actions.shape[1] != 1:
                raise DatasetError(f"`actions` has shape {arrays['actions'].shape}, expected ({n},) for {self.action_space}")
            low, high = int(self.action_space.start), int(self.action_space.start + self.action_space.n - 1)
            with np.errstate(invalid="ignore"):
                bad = ((actions != np.round(actions)) | ~(actions >= low) | ~(actions <= high)).any(axis=1)
            if bad.any():
                raise DatasetError(
                    f"`actions`: {int(bad.sum())} of {n} are not actions of {self.action_space} (integers from {low} to "
                    f"{high}; the first bad one is {arrays['actions'].reshape(n)[np.argmax(bad)].item()!r} at index "
                    f"{int(np.argmax(bad))})"
                )

    def __len__(self) -> int:
        return len(self.observations)

    def save(self, path: str | os.PathLike) -> None:
        """
        Write the dataset to ``path`` (an ``.npz`` file), atomically: a reader never sees a partial file.

        :param path: destination file
        """
        path = os.fspath(path)
        directory = os.path.dirname(os.path.abspath(path))
        os.makedirs(directory, exist_ok=True)
        fd, tmp_path = tempfile.mkstemp(dir=directory, suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as file:
                np.savez(
                    file,
                    **{name: getattr(self, name) for name in ARRAYS},
                    observation_space=np.array(space_to_json(self.observation_space)),
                    action_space=np.array(space_to_json(self.action_space)),
                    metadata=np.array(json.dumps(self.metadata)),
                    format_version=np.array(FORMAT_VERSION),
                )
            os.replace(tmp_path, path)
        except BaseException:
            if os.path.exists(tmp_path):
                os.remove(tmp_path)
            raise

    @classmethod
    def load(cls, path: str | os.PathLike) -> "TransitionDataset":
        """
        Read a dataset written by :meth:`save`.

        :param path: the ``.npz`` file
        :return: the dataset
        """
        if not os.path.isfile(path):
            raise FileNotFoundError(f"{path}: no such dataset file")
        if not zipfile.is_zipfile(path):
            raise DatasetError(
                f"{path}: not a dataset (an .npz file, a zip archive of arrays, written by TransitionDataset.save)"
            )
        try:
            with np.load(path, allow_pickle=False) as data:
                missing = [key for key in KEYS if key not in data.files]
                if missing:
                    raise DatasetError(
                        f"{path}: not a dataset written by TransitionDataset.save: it lacks {', '.join(missing)} "
                        f"(it holds: {', '.join(data.files) or 'nothing'})"
                    )
                entries = {key: data[key] for key in KEYS}
                not_arrays = [key for key, value in entries.items() if not isinstance(value, np.ndarray)]
                if not_arrays:
                    raise DatasetError(f"{path}: {', '.join(not_arrays)} in the archive are not NumPy arrays (.npy)")
                version = entries["format_version"]
                if version.shape != () or not np.issubdtype(version.dtype, np.integer) or int(version) != FORMAT_VERSION:
                    raise DatasetError(
                        f"{path}: dataset format version {version.tolist()!r}, this code reads version {FORMAT_VERSION}"
                    )
                arrays = {name: entries[name] for name in ARRAYS}
                descriptions = {name: str(entries[name]) for name in ("observation_space", "action_space", "metadata")}
        except (zipfile.BadZipFile, EOFError, OSError, ValueError) as error:
            if isinstance(error, DatasetError):
                raise
            raise DatasetError(f"{path}: cannot read the dataset ({type(error).__name__}: {error})") from None
        try:
            metadata = json.loads(descriptions["metadata"])
        except json.JSONDecodeError as error:
            raise DatasetError(f"{path}: `metadata` is not JSON ({error})") from None
        try:
            return cls(
                **arrays,
                observation_space=space_from_json(descriptions["observation_space"]),
                action_space=space_from_json(descriptions["action_space"]),
                metadata=metadata if isinstance(metadata, dict) else {"metadata": metadata},
            )
        except DatasetError as error:
            raise DatasetError(f"{path}: {error}") from None

    def check_spaces(self, observation_space: spaces.Space, action_space: spaces.Space) -> None:
        """
        Raise a ``ValueError`` unless the dataset was collected in the given spaces.

        :param observation_space: the model's observation space
        :param action_space: the model's action space
        """
        for name, mine, theirs in (
            ("observation", self.observation_space, observation_space),
            ("action", self.action_space, action_space),
        ):
            if mine != theirs:
                env_id = self.metadata.get("env_id", "an unknown environment")
                raise ValueError(
                    f"The dataset's {name} space {mine} (collected in {env_id}) does not match the model's {theirs}: "
                    "train on a dataset collected in the model's environment."
                )


def to_replay_buffer(model: OffPolicyAlgorithm, dataset: TransitionDataset) -> ReplayBuffer:
    """
    A replay buffer of the model's class and settings holding exactly the dataset (sized to it, full).

    Time-limit truncations are kept as such (``handle_timeout_termination``, SB3's default, bootstraps
    through them); with ``replay_buffer_kwargs=dict(handle_timeout_termination=False)`` they count as
    terminal, as they would online.

    :param model: the model whose spaces, device and replay-buffer settings to use
    :param dataset: the transitions
    :return: the filled buffer
    """
    dataset.check_spaces(model.observation_space, model.action_space)
    if len(dataset) < 1:
        raise ValueError("The dataset is empty")
    buffer_class = model.replay_buffer_class or ReplayBuffer
    if isinstance(model.observation_space, spaces.Dict):
        raise NotImplementedError("Offline training does not support Dict observation spaces")
    buffer = buffer_class(
        len(dataset),
        model.observation_space,
        model.action_space,
        device=model.device,
        n_envs=1,
        optimize_memory_usage=False,
        **model.replay_buffer_kwargs,
    )
    n = len(dataset)
    # SB3's layout: (buffer_size, n_envs, ...)
    buffer.observations[:, 0] = dataset.observations.reshape(buffer.observations[:, 0].shape)
    buffer.next_observations[:, 0] = dataset.next_observations.reshape(buffer.next_observations[:, 0].shape)
    buffer.actions[:, 0] = dataset.actions.reshape(n, -1)
    buffer.rewards[:, 0] = dataset.rewards
    buffer.dones[:, 0] = dataset.terminated | dataset.truncated
    if buffer.handle_timeout_termination:
        buffer.timeouts[:, 0] = dataset.truncated
    buffer.pos, buffer.full = 0, True
    return buffer
