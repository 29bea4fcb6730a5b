"""
A fleet's checkpoint files: written atomically with the previous one kept beside, read back with a clear error.

``save_state`` writes a temporary file, fsyncs it and renames it over the checkpoint, so a kill leaves the old
checkpoint or the new one, never a partial file; before the rename the old checkpoint becomes ``<name>.prev``
(a hard link, so there is always a complete checkpoint under the name). ``load_state`` turns what the storage
reader raises on a truncated or corrupted file into a :class:`CheckpointError` that names the file, says whether an
older checkpoint exists and how to start afresh: a resume never silently starts over.
"""

import os
import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch as th

PREVIOUS_SUFFIX = ".prev"


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be read: the message names it and says what to do."""


def previous_path(path: Path) -> Path:
    """Where the checkpoint before ``path`` is kept."""
    return path.with_name(path.name + PREVIOUS_SUFFIX)


def save_state(state: dict[str, Any], path: str | os.PathLike) -> Path:
    """
    Write ``state`` to ``path`` atomically, the checkpoint it replaces kept as ``<path>.prev``.

    :param state: what ``torch.save`` writes
    :param path: the checkpoint
    :return: the path
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as file:
            th.save(state, file)
            file.flush()
            os.fsync(file.fileno())
        if path.exists():
            _keep_previous(path)
        os.replace(tmp, path)
        _fsync_folder(path.parent)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def _keep_previous(path: Path) -> None:
    """``<path>.prev`` becomes the current checkpoint, while ``path`` stays a complete one."""
    link = path.with_name(f".{path.name}{PREVIOUS_SUFFIX}.{os.getpid()}.tmp")
    if link.exists():
        link.unlink()
    try:
        os.link(path, link)
    except OSError:  # a file system without hard links: a copy
        with open(path, "rb") as source, open(link, "wb") as copy:
            while chunk := source.read(1 << 24):
                copy.write(chunk)
            copy.flush()
            os.fsync(copy.fileno())
    os.replace(link, previous_path(path))


def _fsync_folder(folder: Path) -> None:
    try:
        descriptor = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(descriptor)
    except OSError:
        pass
    finally:
        os.close(descriptor)


def load_state(path: str | os.PathLike, map_location: th.device | str | None = None) -> dict[str, Any]:
    """
    Read a checkpoint written by :func:`save_state`.

    :param path: the checkpoint
    :param map_location: where its tensors go
    :return: the state
    :raises CheckpointError: the file is truncated, corrupted or not a checkpoint
    """
    path = Path(path)
    try:
        state = th.load(path, map_location=map_location, weights_only=False)
    except (RuntimeError, EOFError, OSError, ValueError, pickle.UnpicklingError, zipfile.BadZipFile, AttributeError) as error:
        raise CheckpointError(unreadable(path, error)) from None
    if not isinstance(state, dict):
        raise CheckpointError(unreadable(path, TypeError(f"it holds a {type(state).__name__}, not a checkpoint")))
    return state


def unreadable(path: Path, error: BaseException) -> str:
    """The one-line message for a checkpoint that cannot be read."""
    reason = " ".join(str(error).split())[:160] or type(error).__name__
    previous = previous_path(path)
    if previous.exists():
        older = f"the checkpoint before it is {previous}: rename it to {path.name} to resume from there"
    else:
        older = "no older checkpoint exists"
    return (
        f"the fleet checkpoint {path} cannot be read, it is truncated or corrupted ({reason}); {older}; "
        f"to start afresh, delete {path} (or give another checkpoint_dir)"
    )
