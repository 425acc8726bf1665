"""Shared by the benchmark scripts: timing and the machine line they print."""

import importlib.metadata
import os
import platform
import time
from collections.abc import Callable

import numpy as np


def best_time(fn: Callable[[], object], repeats: int, number: int = 1) -> float:
    """Smallest wall time of one call of fn [s], over ``repeats`` runs of ``number`` calls."""
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - t0) / number)
    return best


def version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "n/a"


def machine_info(*dists: str) -> str:
    """Python, numpy, drake and the given distributions' versions, the CPU."""
    names = ("drake", *dists)
    versions = ", ".join(f"{d} {version(d)}" for d in names)
    return (
        f"python {platform.python_version()}, numpy {np.__version__}, {versions}, "
        f"{platform.machine()}, {os.cpu_count()} CPUs"
    )
