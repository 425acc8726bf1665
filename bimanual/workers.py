"""Worker processes (the comparison's pool, the map build's) that leave Ctrl-C to their
parent and end with it.

Ctrl-C reaches the whole process group; the parent handles it and ends the workers, so
they must print no traceback of their own. Workers are started inside :func:`spawning`,
which ignores SIGINT while they start (an ignored signal stays ignored across ``exec``,
so a worker cannot be interrupted while it imports) and blocks it in the parent's
thread meanwhile (a Ctrl-C in that moment is delivered when the block ends, unless
another thread takes it: then it is lost). :func:`init_worker`, the pools' initializer,
keeps SIGINT ignored and starts a daemon thread that ends the worker within about a
second once its parent has died, however it died (SIGKILL included), instead of leaving
it to finish a run nobody will collect. :func:`terminate_workers`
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
    """Ignores SIGINT while worker processes are started in the block (the workers
    inherit it) and blocks it meanwhile in this thread, so that a Ctrl-C then is
    delivered when the block ends (Linux keeps a signal that every thread blocks
    pending, even while it is ignored). A Ctrl-C that another thread takes in those few
    milliseconds (about 20 ms for two workers here) is lost. The main thread only;
    elsewhere nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    block = hasattr(signal, "pthread_sigmask")
    if block:
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if block:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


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
