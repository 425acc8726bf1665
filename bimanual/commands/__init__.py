"""Subcommands of the ``bimanual`` command, one module each.

Each module defines ``add_parser(subparsers)``, which adds its subcommand(s) and sets
``func`` (``func(args) -> int``, the exit code) with ``set_defaults``. :mod:`bimanual.cli`
registers every module of this package, in alphabetical order.
"""

import argparse
from pathlib import Path


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0 (argparse reports the error and exits 2)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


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
