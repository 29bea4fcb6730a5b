"""
Files of a sweep on disk: atomic writes, per-task locks and completion markers.

A task (a run, or the collection of a dataset) owns one folder. It holds the folder's lock (an ``fcntl``
record lock on ``lock``, released by the kernel when its process dies, so a killed runner leaves no stale
lock) for as long as it works in the folder, and writes ``done.json`` last, atomically. A folder with
``done.json`` is finished and never redone; one without it is wiped and redone by the next runner
that gets its lock. Record locks work across processes and, with NFSv4, across machines sharing the folder.
"""

import errno
import fcntl
import io
import json
import os
import shutil
import socket
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

LOCK_FILE = "lock"
DONE_FILE = "done.json"
CONFIG_FILE = "config.json"


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """
    Write ``data`` to ``path`` so that readers see the old file or the new one, never a partial one.

    :param path: destination
    :param data: content
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_path = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as file:
            file.write(data)
            file.flush()
            os.fsync(file.fileno())
        os.replace(tmp_path, path)
    except BaseException:
        if os.path.exists(tmp_path):
            os.remove(tmp_path)
        raise


def atomic_write_json(path: str | os.PathLike, value: Any) -> None:
    """
    Write ``value`` as indented JSON, atomically.

    :param path: destination
    :param value: JSON-serializable value
    """
    atomic_write_bytes(path, (json.dumps(value, indent=2, sort_keys=True, default=str) + "\n").encode())


def atomic_save_model(model: Any, path: str | os.PathLike) -> None:
    """
    ``model.save(path)``, atomically.

    :param model: an SB3 model
    :param path: destination ``.zip``
    """
    buffer = io.BytesIO()
    model.save(buffer)
    atomic_write_bytes(path, buffer.getvalue())


def read_json(path: str | os.PathLike) -> Any:
    """
    Read a JSON file.

    :param path: the file
    :return: its value
    """
    with open(path) as file:
        return json.load(file)


def is_done(folder: str | os.PathLike) -> bool:
    """
    Whether the task of ``folder`` has finished.

    :param folder: the task's folder
    :return: whether its ``done.json`` exists
    """
    return (Path(folder) / DONE_FILE).exists()


@contextmanager
def task_lock(folder: str | os.PathLike, blocking: bool = False) -> Iterator[bool]:
    """
    Hold the lock of a task's folder (created if needed).

    :param folder: the task's folder
    :param blocking: wait for the lock instead of giving up at once
    :return: a context yielding whether the lock is held (always ``True`` when blocking)
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    fd = os.open(folder / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.lockf(fd, fcntl.LOCK_EX if blocking else fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as error:
            if error.errno not in (errno.EACCES, errno.EAGAIN):
                raise
            yield False
            return
        # Who holds it, for people looking at the folder (the lock itself is the kernel's)
        os.ftruncate(fd, 0)
        os.write(fd, f"{socket.gethostname()} {os.getpid()}\n".encode())
        try:
            yield True
        finally:
            fcntl.lockf(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


def wipe(folder: str | os.PathLike) -> None:
    """
    Remove what an unfinished attempt left in a task's folder (keeping the lock file).

    :param folder: the task's folder, whose lock the caller holds
    """
    for entry in Path(folder).iterdir():
        if entry.name == LOCK_FILE:
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()
