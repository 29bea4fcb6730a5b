"""
How far a checkpointed fleet has come: ``progress.json`` beside its checkpoint.

A fleet's checkpoint holds its buffers (a gigabyte for a thesis-size collection); the plan of a reproduction
only needs the steps done, so every checkpoint also writes them to this small file, in the same folder.
"""

import json
import os
from dataclasses import dataclass
from pathlib import Path

PROGRESS_FILE = "progress.json"
PHASES = ("online", "offline", "acting")


@dataclass(frozen=True)
class Progress:
    """
    The steps of the checkpointed phase: learning online, learning offline, or acting (collecting, nothing learned).

    :param phase: one of :data:`PHASES`
    :param done: steps done (env steps, gradient steps offline), each member's
    :param total: the phase's steps
    :param seconds: wall-clock seconds of the work up to the checkpoint, the attempts it resumed from included
        (0 where a checkpoint did not record them)
    """

    phase: str
    done: int
    total: int
    seconds: float = 0.0


def atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename: a kill leaves the old file or the new one."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as file:
            file.write(data)
            file.flush()
            os.fsync(file.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_progress(folder: str | os.PathLike, phase: str, done: int, total: int, seconds: float = 0.0) -> None:
    """
    Record the steps done of the phase checkpointed in ``folder``.

    :param folder: the checkpoint's folder
    :param phase: one of :data:`PHASES`
    :param done: steps done
    :param total: the phase's steps
    :param seconds: wall-clock seconds of the work up to this checkpoint, earlier attempts' included
    """
    if phase not in PHASES:
        raise ValueError(f"`phase` must be one of {PHASES} (got {phase!r})")
    text = json.dumps({"phase": phase, "done": int(done), "total": int(total), "seconds": round(float(seconds), 3)})
    atomic_write(Path(folder) / PROGRESS_FILE, text.encode())


def read_progress(folder: str | os.PathLike) -> Progress | None:
    """
    The progress recorded in ``folder``.

    :param folder: a checkpoint's folder
    :return: its progress, or ``None`` where there is none (no checkpoint, or one written before this file existed)
    """
    try:
        value = json.loads((Path(folder) / PROGRESS_FILE).read_text())
        seconds = float(value.get("seconds", 0.0))
        progress = Progress(str(value["phase"]), int(value["done"]), int(value["total"]), seconds)
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return progress if progress.phase in PHASES else None
