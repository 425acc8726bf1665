"""``bimanual demo``: the main job of ``make demo``."""

from pathlib import Path

from . import add_scenario_args, load_scenario_from_args, positive_float


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "demo",
        help="simulate the workcell holding the board",
        description="Simulates the station alone: both arms hold the board at its initial "
        "pose under gravity, and prints how still the board stays and the torques. "
        "(`make demo` is the full demo: it plans and simulates the combined task.)",
    )
    add_scenario_args(p)
    p.add_argument("--duration", type=positive_float, default=3.0, help="simulated time [s]")
    p.add_argument("--html", type=Path, default=None, help="write the HTML replay here")
    p.set_defaults(func=run)


def run(args) -> int:
    from pydrake.geometry import StartMeshcat

    from ..hold import SimulateHold
    from ..io import check_outputs

    check_outputs({"--html": args.html}, inputs=[args.scenario_file])
    scenario = load_scenario_from_args(args)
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
