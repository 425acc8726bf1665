"""Subcommands of the ``bimanual`` command, one module each.

Each module defines ``add_parser(subparsers)``, which adds its subcommand(s) and sets
``func`` (``func(args) -> int``, the exit code) with ``set_defaults``; a command that
sets ``stages=True`` too has its stage reports (:func:`stage_reports`) shown on stderr
unless ``--no-progress``. :mod:`bimanual.cli` registers every module of this package, in
alphabetical order.

The flags that several commands share are added here, so that they mean the same on each:
``--no-progress`` (:func:`add_progress_arg`), ``--workers`` (:func:`add_workers_arg`) and
the planner's ``--planner``, ``--seed`` and motion-check flags (:func:`add_planner_args`).
"""

import argparse
import contextlib
import logging
import sys
import time
from pathlib import Path


class HelpFormatter(argparse.HelpFormatter):
    """Wraps the description as usual; keeps an epilog that starts with ``exit codes:``
    as written (its table)."""

    def _fill_text(self, text, width, indent):
        if text.startswith("exit codes:"):
            return "".join(indent + line for line in text.splitlines(keepends=True))
        return super()._fill_text(text, width, indent)


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0 (argparse reports the error and exits 2)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def non_negative_int(text: str) -> int:
    """argparse type: an integer >= 0 (argparse reports the error and exits 2)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def add_progress_arg(p: argparse.ArgumentParser) -> None:
    """``--no-progress``: no progress bars and no stage reports on stderr (warnings, errors
    and the results on stdout still print)."""
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bars or stage reports on stderr (warnings and "
                        "results still print)")  # fmt: skip


def add_workers_arg(p: argparse.ArgumentParser, what: str, default: int | None) -> None:
    """``--workers W``: how many worker processes do ``what`` in parallel; 0 does it all in
    this process. ``default`` None: the CPU count."""
    shown = "the CPU count" if default is None else str(default)
    p.add_argument("--workers", type=non_negative_int, default=default, metavar="W",
                   help=f"worker processes {what} (0: none, all in this process; "
                        f"default {shown})")  # fmt: skip


def add_planner_args(p: argparse.ArgumentParser, when: str = "") -> None:
    """The planner's flags: ``--planner``, ``--seed``, ``--no-motion-check``,
    ``--motion-check``, and ``--workers`` (the performance map's build, when it is not
    cached). ``when`` says when the planner runs (e.g. " without --plan")."""
    p.add_argument("--planner", default="ours", help=f"planner{when} (default: ours)")
    p.add_argument("--seed", type=int, default=0, help="planner seed (default 0)")
    p.add_argument("--no-motion-check", action="store_true",
                   help="ours, ablation: plan without the motion check (faster; the motions "
                        "are not checked, the simulation makes them)")  # fmt: skip
    p.add_argument("--motion-check", choices=("paths", "rollout", "none"), default=None,
                   help="ours, ablation: how the motions are checked (default paths: every "
                        "motion a joint path, README; rollout: played first)")  # fmt: skip
    add_workers_arg(p, "building the performance map (ours) when it is not cached", None)


def planner_resources(args, name: str, kwargs: dict) -> dict:
    """Extra keyword arguments for planner ``name``: for ours, the performance map it
    ranks by (``kwargs["params"]``'s, default the default map), read from the cache or
    built now by ``args.workers`` processes with a progress bar (unless
    ``--no-progress``), so that the build is the command's, not hidden in the planner.
    The other planners draw their grasps at random and need none."""
    if name != "ours":
        return {}
    from ..core.performance_map import load_or_build_map
    from ..planners.ours import PlannerParams

    params = kwargs.get("params") or PlannerParams()
    if params.candidates.ranking != "map":
        return {}
    bar = None

    def progress(done: int, total: int) -> None:
        nonlocal bar
        if bar is None:
            from tqdm import tqdm

            bar = tqdm(total=total, unit="pos", desc="map", disable=args.no_progress)
        bar.update(done - bar.n)

    workers = getattr(args, "workers", None)
    try:
        pmap = load_or_build_map(params.map_params, progress=progress,
                                 workers=None if workers is None else max(workers, 1))  # fmt: skip
    finally:
        if bar is not None:
            bar.close()
    return {"performance_map": pmap}


class _StageFormatter(logging.Formatter):
    """``[  12.3 s] message``: the time since the command started."""

    def __init__(self, start: float):
        super().__init__()
        self._start = start

    def format(self, record: logging.LogRecord) -> str:
        return f"[{time.perf_counter() - self._start:7.1f} s] {record.getMessage()}"


@contextlib.contextmanager
def stage_reports(enabled: bool = True, stream=None):
    """Shows the INFO records of the ``bimanual`` loggers (the planner's stages, a map
    build) on ``stream`` (default: stderr) while the block runs, each as one line after
    the seconds since the block began; nothing changes when not ``enabled``."""
    if not enabled:
        yield
        return
    logger = logging.getLogger("bimanual")
    handler = logging.StreamHandler(sys.stderr if stream is None else stream)
    handler.setFormatter(_StageFormatter(time.perf_counter()))
    handler.setLevel(logging.INFO)
    level = logger.level
    logger.addHandler(handler)
    if logger.getEffectiveLevel() > logging.INFO:
        logger.setLevel(logging.INFO)
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)
        handler.flush()


def add_scenario_args(p: argparse.ArgumentParser) -> None:
    """The ``--scenario-file`` and ``--scenario`` options every simulating command takes."""
    p.add_argument(
        "--scenario-file",
        type=Path,
        default=None,
        help="scenario YAML (default: the shipped models/workcell.scenarios.yaml)",
    )
    p.add_argument("--scenario", default="Default", help="scenario name in the file")


def publish_or_serve(meshcat, html: Path | None) -> int:
    """Writes ``meshcat``'s static page to ``html`` (atomically) and returns, or, without
    ``html``, prints its URL and serves until Ctrl-C. Returns the exit code."""
    import time

    from ..io import atomic_write_text

    if html is not None:
        atomic_write_text(html, meshcat.StaticHtml())
        print(f"wrote {html}")
        return 0
    print(f"Meshcat is at {meshcat.web_url()} (Ctrl-C to stop)")
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    return 0


def load_scenario_from_args(args):
    from ..scenario import load_scenario

    return load_scenario(args.scenario_file, args.scenario)
