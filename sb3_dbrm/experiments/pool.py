"""
The process pool of sweeps and reproductions: spawned workers that stop when the process that started them is gone.

A ``ProcessPoolExecutor`` worker whose parent is killed (SIGKILL, an out-of-memory kill, a closed terminal) does
not notice: it holds its own end of the task queue open, so it finishes the task it has, fleets of hours
included, holding the locks of their run folders, and then waits forever. Workers started by
:func:`process_pool` watch their parent and exit once it is gone; what they were training resumes from its last
checkpoint when the command is run again.
"""

import multiprocessing
import os
import threading
import time
from concurrent.futures import ProcessPoolExecutor

PARENT_POLL_SECONDS = 0.5


def _exit_with_parent(parent: int, interval: float) -> None:
    while True:
        time.sleep(interval)
        if os.getppid() != parent:  # re-parented: the process that started this worker is gone
            os._exit(1)


def watch_parent(interval: float = PARENT_POLL_SECONDS) -> None:
    """
    A pool initializer: exit this process, from a daemon thread, within ``interval`` seconds of its parent's end.

    :param interval: seconds between two looks at the parent
    """
    thread = threading.Thread(target=_exit_with_parent, args=(os.getppid(), interval), daemon=True, name="watch-parent")
    thread.start()


def process_pool(workers: int) -> ProcessPoolExecutor:
    """
    A pool of ``workers`` spawned processes (a clean interpreter each, without the parent's torch threads) that exit
    when this process does.

    :param workers: processes
    :return: the pool (a context manager)
    """
    return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"), initializer=watch_parent)
