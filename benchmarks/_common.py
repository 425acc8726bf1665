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


def load_baseline(ref: str, cache_dir: str | os.PathLike | None = None):
    """The ``bimanual`` package of git ``ref`` as a separate package in this process.

    ``git archive`` of the ref's ``bimanual/`` is unpacked once into ``cache_dir`` (default
    ``out/.baseline`` of this checkout) under the name ``bimanual_<sha>`` (its ``models/``
    as the package's ``_models``, its absolute imports of ``bimanual`` renamed), so that old and
    new code run side by side in one process (the simulation's modules import each other
    relatively; numba caches the old kernels next to them). Returns (package module,
    full commit hash).
    """
    import importlib
    import io
    import re
    import subprocess
    import sys
    import tarfile
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    sha = subprocess.run(
        ["git", "rev-parse", ref], cwd=root, check=True, capture_output=True, text=True
    ).stdout.strip()
    name = f"bimanual_{sha[:10]}"
    base = Path(cache_dir) if cache_dir is not None else root / "out" / ".baseline"
    target = base / name
    if not (target / "__init__.py").exists():
        data = subprocess.run(
            ["git", "archive", "--format=tar", sha, "bimanual", "models"], cwd=root, check=True,
            capture_output=True,
        ).stdout  # fmt: skip
        tmp = base / f".{name}.tmp"
        with tarfile.open(fileobj=io.BytesIO(data)) as tar:
            tar.extractall(tmp, filter="data")
        (tmp / "models").rename(tmp / "bimanual" / "_models")
        for py in (tmp / "bimanual").rglob("*.py"):
            text = py.read_text()
            new = re.sub(r"(?m)^(\s*)(from|import)\s+bimanual\b", rf"\1\2 {name}", text)
            if new != text:
                py.write_text(new)
        (tmp / "bimanual").rename(target)
        tmp.rmdir()
    if str(base) not in sys.path:
        sys.path.insert(0, str(base))
    return importlib.import_module(name), sha
