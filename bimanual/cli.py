"""The ``bimanual`` command.

Every subcommand exits 0 on success, 2 on bad input (with a message naming the problem on
stderr) and writes its output files whole or not at all.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from .errors import BimanualError


def _add_scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--scenario-file",
        type=Path,
        default=None,
        help="scenario YAML (default: the shipped models/workcell.scenarios.yaml)",
    )
    p.add_argument("--scenario", default="Default", help="scenario name in the file")


def _load(args):
    from .scenario import load_scenario

    return load_scenario(args.scenario_file, args.scenario)


def _cmd_view(args) -> int:
    from pydrake.geometry import StartMeshcat
    from pydrake.systems.analysis import Simulator

    from .hold import ArmConfigurationsForGrasps, DefaultHoldGrasps
    from .io import atomic_write_text
    from .station import MakeBimanualStation

    scenario = _load(args)
    meshcat = StartMeshcat()
    station = MakeBimanualStation(scenario, meshcat=meshcat)
    context = station.CreateDefaultContext()
    X_WB = scenario.board.initial_pose()
    q0 = ArmConfigurationsForGrasps(station, X_WB, DefaultHoldGrasps(scenario))
    for arm, q in q0.items():
        station.SetArmPositions(context, arm, q, gripper_opening=scenario.board.size_m[2])
        station.GetInputPort(f"{arm}.position_commanded").FixValue(context, q)
    station.SetBoardPose(context, X_WB)
    simulator = Simulator(station, context)
    simulator.Initialize()
    station.ForcedPublish(context)
    if args.html is not None:
        atomic_write_text(args.html, meshcat.StaticHtml())
        print(f"wrote {args.html}")
        return 0
    print(f"Meshcat is at {meshcat.web_url()} (Ctrl-C to stop)")
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    return 0


def _cmd_demo(args) -> int:
    from pydrake.geometry import StartMeshcat

    from .hold import SimulateHold

    scenario = _load(args)
    meshcat = StartMeshcat() if args.html is not None else None
    result = SimulateHold(
        scenario,
        duration_s=args.duration,
        release_arm=scenario.arms[1],
        meshcat=meshcat,
        html=args.html,
    )
    print(
        "Hold of the board: both arms, then the left arm alone from "
        f"t = {result.one_arm_from_s:.2f} s"
    )
    rows = [
        ("simulated time [s]", f"{result.duration_s:.2f}"),
        ("max board deviation [mm]", f"{1e3 * result.max_board_deviation_m:.3f}"),
        ("max board rotation [deg]", f"{result.max_board_rotation_rad * 57.29578:.3f}"),
        ("max joint torque / limit", f"{result.max_torque_utilisation:.3f}"),
        ("real-time rate", f"{result.realtime_rate:.2f}x"),
    ]
    for name, value in rows:
        print(f"  {name:<28}{value:>12}")
    if args.html is not None:
        print(f"wrote {args.html}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="bimanual",
        description="Plan and simulate stable two-arm manipulation under changing forces.",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("view", help="show the workcell in Meshcat")
    _add_scenario_args(p)
    p.add_argument("--html", type=Path, default=None, help="write a static HTML page and exit")
    p.set_defaults(func=_cmd_view)

    p = sub.add_parser("demo", help="simulate the workcell holding the board")
    _add_scenario_args(p)
    p.add_argument("--duration", type=float, default=3.0, help="simulated time [s]")
    p.add_argument("--html", type=Path, default=None, help="write the HTML replay here")
    p.set_defaults(func=_cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except BimanualError as e:
        print(f"bimanual: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
