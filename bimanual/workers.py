"""Worker processes (the comparison's pool, the map build's) that leave Ctrl-C to their
parent and end with it.

Ctrl-C reaches the whole process group; the parent handles it and ends the workers, so
they must print no traceback of their own. Workers are started inside :func:`spawning`,
which ignores SIGINT while they start (an ignored signal stays ignored across ``exec``,
so a worker is never interruptible while it imports), and :func:`init_worker`, the
pools' initializer, keeps it ignored and starts a daemon thread that ends the worker
within about a second once its parent has died, however it died (SIGKILL included),
instead of leaving it to finish a run nobody will collect. :func:`terminate_workers`
ends a ``ProcessPoolExecutor``'s workers at once (its ``shutdown`` would wait for the
runs in progress).
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time

PARENT_POLL_S = 0.5
"""How often a worker looks for its parent [s]."""


@contextlib.contextmanager
def spawning():
    """Ignores SIGINT in this process while worker processes are started in the block
    (a Ctrl-C in that moment is lost; the main thread only, else nothing changes)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def init_worker(*_args) -> None:
    """Initializer of a pool's workers (module docstring)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent = os.getppid()
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()


def _watch_parent(parent: int) -> None:
    while True:
        if os.getppid() != parent:  # the parent died: the worker was handed to another
            os._exit(1)
        time.sleep(PARENT_POLL_S)


def terminate_workers(pool) -> None:
    """Terminates the worker processes of a ``concurrent.futures.ProcessPoolExecutor``
    (they are killed, not asked; their runs are lost)."""
    for process in list((getattr(pool, "_processes", None) or {}).values()):
        try:
            process.terminate()
        except (OSError, AttributeError, ValueError):
            pass
