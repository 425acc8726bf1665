"""``bimanual plan``: plan a task, or check a plan file.

bimanual plan TASK.yaml [--planner ours] [--online] [--seed N] -o plan.json [--verify]
bimanual plan --check plan.json [--verify]

``--verify`` simulates the plan once it is written (or has passed its check): the same
Drake simulation and verdict as ``bimanual simulate --plan`` (no files beyond the plan),
one line per figure that decides the verdict. It is the rollout motion check taken out
of the planning loop: the planner's joint paths make the plan executable by
construction, and this is the test of that claim for one plan.

Exit codes: 0 planned (or, with ``--check``, the plan passes its check; with
``--verify``, and its simulation succeeds); 1 ``--check``: the plan was read and has
problems, listed on stdout; ``--verify``: the plan (written) fails in simulation, the
reason printed; 2 bad input (an unreadable or
malformed task or plan file, an input over a limit, an output that cannot be written, no
plan for the task), with nothing written.
"""

from pathlib import Path

from ..errors import EXIT_OK, EXIT_PROBLEMS
from . import (
    HelpFormatter,
    add_planner_args,
    add_progress_arg,
    add_scenario_args,
    load_scenario_from_args,
    planner_resources,
)

EXIT_CODES = """exit codes:
  0  planned; with --check: the plan passes every check; with --verify: and its
     simulation succeeds
  1  --check: the plan was read and has problems (listed on stdout); --verify: the plan
     (written) fails in simulation (the reason printed)
  2  bad input: an unreadable, malformed or too large task or plan file, an output that
     cannot be written, or no plan exists for the task; nothing is written
"""


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "plan",
        help="plan a task (stable configurations, regrasps, intermediates) or check a plan",
        description="Plans TASK.yaml and writes the plan as JSON (atomically), printing a "
        "summary; or, with --check, re-checks a plan file independently of the planner "
        "(operations covered in order, FK, joint limits, collisions, stability; the "
        "plan's wrench box and torque limits against the scenario's gripper and the "
        "Panda's).",
        epilog=EXIT_CODES,
        formatter_class=HelpFormatter,
    )
    p.add_argument("task", nargs="?", type=Path, help="task YAML (bimanual task generate)")
    p.add_argument("-o", "--output", type=Path, help="plan JSON to write")
    add_planner_args(p)
    p.add_argument("--online", action="store_true", help="operations revealed one at a time")
    p.add_argument("--check", type=Path, metavar="PLAN", help="check a plan file and exit")
    p.add_argument(
        "--verify",
        action="store_true",
        help="then simulate the plan (as bimanual simulate --plan) and report its verdict",
    )
    add_progress_arg(p)
    add_scenario_args(p)
    p.set_defaults(func=run, stages=True)


def motion_check_choice(args) -> bool | str:
    """The motion check the command line asks for (:func:`bimanual.planners.
    planner_call_kwargs`): ``--motion-check`` if given, else off with
    ``--no-motion-check``, else the default."""
    choice = getattr(args, "motion_check", None)
    if choice is not None:
        if getattr(args, "no_motion_check", False) and choice != "none":
            from ..planners import PlannerError

            raise PlannerError("--no-motion-check and --motion-check disagree")
        return choice
    return not getattr(args, "no_motion_check", False)


def planning_line(name: str, task, seed: int, kwargs: dict) -> str:
    """What is about to be planned, printed before the planner runs (it can take
    minutes and prints nothing itself)."""
    from ..planners import MOTION_CHECKED

    check = ""
    if name in MOTION_CHECKED:
        params = kwargs.get("params")
        mode = "paths" if params is None else getattr(params, "motion_check", "paths")
        check = ", motion check " + ("off" if mode == "none" else mode)
    return (f"planning {len(task)} operations with {name} (seed {seed}{check}); this can "
            "take minutes")  # fmt: skip


def summary(plan) -> str:
    s = plan.stats
    kinds: dict[str, int] = {}
    for seg in plan.segments:
        kinds[seg.kind] = kinds.get(seg.kind, 0) + 1
    lines = [
        f"planner {plan.planner.get('name')}"
        f"{' (online)' if plan.planner.get('online') else ''}, seed {plan.planner.get('seed')}: "
        f"{len(plan.task)} operations, {len(plan.segments)} segments "
        f"({', '.join(f'{v} {k}' for k, v in kinds.items())})",
        f"regrasps {plan.regrasps()}, intermediate configurations {plan.intermediates()}, "
        f"worst utilisation {plan.worst_utilisation():.3f}, "
        f"planning time {s.get('planning_time_s', float('nan')):.2f} s",
    ]
    return "\n".join(lines)


def run(args) -> int:
    from ..core.plan import Plan
    from ..core.tasks import load_task
    from ..errors import BimanualError
    from ..io import check_outputs

    if args.check is not None:
        if args.task is not None or args.output is not None:
            raise BimanualError("plan: --check takes only the plan file")
        plan = Plan.load(args.check)
        from ..core.validate import validate_plan

        report = validate_plan(plan, load_scenario_from_args(args))
        if report.ok:
            print(f"{args.check}: ok ({len(plan.segments)} segments checked)")
            return verify(plan, args) if args.verify else EXIT_OK
        print(f"{args.check}: {len(report.problems)} problem(s)")
        for problem in report.problems:
            print(f"  - {problem}")
        return EXIT_PROBLEMS
    if args.task is None or args.output is None:
        raise BimanualError("plan: give TASK.yaml and -o plan.json (or --check PLAN)")
    check_outputs({"-o": args.output}, inputs=[args.task, args.scenario_file])
    task = load_task(args.task)
    from ..planners import get_planner, planner_call_kwargs

    planner = get_planner(args.planner)
    kwargs = planner_call_kwargs(args.planner, motion_check_choice(args))
    scenario = load_scenario_from_args(args)
    print(planning_line(args.planner, task, args.seed, kwargs), flush=True)
    kwargs.update(planner_resources(args, args.planner, kwargs))
    plan = planner(task, scenario, seed=args.seed, online=args.online, **kwargs)
    plan.scenario = {
        "file": None if args.scenario_file is None else str(args.scenario_file),
        "name": args.scenario,
    }
    plan.save(args.output)
    print(summary(plan))
    print(f"wrote {args.output}")
    return verify(plan, args, scenario) if args.verify else EXIT_OK


VERDICT_FIGURES = (
    ("max_board_deviation_m", "board deviation", 1e3, "mm"),
    ("max_grasp_load_utilisation", "grasp load", 1.0, "of the wrench box"),
    ("max_torque_utilisation", "joint torque", 1.0, "of the limits"),
    ("max_carry_tracking_error_m", "carry tracking", 1e3, "mm"),
    ("max_reach_off_path_s", "reach off its path", 1.0, "s"),
    ("min_joint_limit_distance_rad", "joint-limit gap", 1.0, "rad"),
    ("qp_failed_ticks", "failed QP ticks", 1, ""),
)


def verify(plan, args, scenario=None) -> int:
    """``--verify``: simulates ``plan`` (:func:`bimanual.simulate.SimulatePlan`) and prints
    its verdict; EXIT_OK if it succeeds, else EXIT_PROBLEMS."""
    from ..simulate import SimulatePlan

    scenario = load_scenario_from_args(args) if scenario is None else scenario
    result = SimulatePlan(plan, scenario, progress=not args.no_progress,
                          warn=lambda w: print(f"warning: {w}", flush=True))  # fmt: skip
    m = result.metrics
    print(f"verify: {result.sim_time_s:.2f} s simulated in {result.wall_time_s:.1f} s "
          f"({result.realtime_rate:.2f}x real time)")  # fmt: skip
    for key, label, scale, unit in VERDICT_FIGURES:
        v = m.get(key)
        if v is not None:
            print(f"  {label:<20} {scale * v:.4g} {unit}".rstrip())
    contacts = sum(int(v) for k, v in m.items() if k.startswith("contacts."))
    print(f"  {'contacts':<20} {contacts}")
    if m["success"]:
        print("verify: the plan succeeds in simulation")
        return EXIT_OK
    print(f"verify: FAILED: {m['reason']}")
    return EXIT_PROBLEMS
