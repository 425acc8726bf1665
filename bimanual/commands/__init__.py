"""Subcommands of the ``bimanual`` command, one module each.

Each module defines ``add_parser(subparsers)``, which adds its subcommand(s) and sets
``func`` (``func(args) -> int``, the exit code) with ``set_defaults``. :mod:`bimanual.cli`
registers every module of this package, in alphabetical order.
"""

import argparse
from pathlib import Path


def add_scenario_args(p: argparse.ArgumentParser) -> None:
    """The ``--scenario-file`` and ``--scenario`` options every simulating command takes."""
    p.add_argument(
        "--scenario-file",
        type=Path,
        default=None,
        help="scenario YAML (default: the shipped models/workcell.scenarios.yaml)",
    )
    p.add_argument("--scenario", default="Default", help="scenario name in the file")


def load_scenario_from_args(args):
    from ..scenario import load_scenario

    return load_scenario(args.scenario_file, args.scenario)
