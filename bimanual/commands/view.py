"""``bimanual view``: the workcell in Meshcat, or as a static HTML page."""

from pathlib import Path

from . import add_scenario_args, load_scenario_from_args, publish_or_serve


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "view",
        help="show the workcell in Meshcat",
        description="Shows the workcell (both arms holding the board at the scenario's "
        "initial pose, the table and the obstacle) in Meshcat, or writes it as a static "
        "HTML page with --html.",
    )
    add_scenario_args(p)
    p.add_argument("--html", type=Path, default=None, help="write a static HTML page and exit")
    p.set_defaults(func=run)


def run(args) -> int:
    from pydrake.geometry import StartMeshcat
    from pydrake.systems.analysis import Simulator

    from ..hold import ArmConfigurationsForGrasps, DefaultHoldGrasps
    from ..io import check_outputs
    from ..station import MakeBimanualStation

    check_outputs({"--html": args.html}, inputs=[args.scenario_file])
    scenario = load_scenario_from_args(args)
    meshcat = StartMeshcat()
    station = MakeBimanualStation(scenario, meshcat=meshcat, collision_layer=True)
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
    return publish_or_serve(meshcat, args.html)
