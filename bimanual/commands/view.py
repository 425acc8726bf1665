"""``bimanual view``: the workcell in Meshcat, or as a static HTML page."""

import time
from pathlib import Path

from . import add_scenario_args, load_scenario_from_args


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("view", help="show the workcell in Meshcat")
    add_scenario_args(p)
    p.add_argument("--html", type=Path, default=None, help="write a static HTML page and exit")
    p.set_defaults(func=run)


def run(args) -> int:
    from pydrake.geometry import StartMeshcat
    from pydrake.systems.analysis import Simulator

    from ..hold import ArmConfigurationsForGrasps, DefaultHoldGrasps
    from ..io import atomic_write_text
    from ..station import MakeBimanualStation

    scenario = load_scenario_from_args(args)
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
