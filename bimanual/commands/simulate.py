"""``bimanual simulate``: plan a task (or take a plan), simulate it, report its metrics.

    bimanual simulate TASK.yaml [--plan plan.json] [--planner ours] [--seed N] [--motion-check MODE]
                      [--meshcat] [--html replay.html] -o metrics.json [--log run.npz]

Without ``--plan`` the task is planned first (``--planner``, ``--seed``). The metrics
(:mod:`bimanual.core.metrics`) are printed as a table and written as one JSON object
(atomically; NaN as null), with ``planner``, ``task``, ``plan`` and ``warnings`` (what
the simulated paths cannot do as the plan wants, also printed) added. ``--log``
writes the simulation's log (``.npz``, from which ``bimanual.core.metrics.compute_metrics``
recomputes every metric), ``--html`` a self-contained replay; ``--meshcat`` without
``--html`` serves the replay until Ctrl-C. The paths' warnings are printed before the
run, the planner's stages (without ``--plan``) on stderr, and the progress bar counts
simulated seconds with the real-time rate. A simulation whose checks fail exits 1, its
outputs written all the same (its metrics say ``success: false`` and why), so that a
script can tell a failed run from a good one. Bad input exits 2 before the work, with
nothing written: an unreadable task or plan, a plan for another task or one that fails
its check (:func:`bimanual.core.validate.validate_plan`, as ``bimanual plan --check``),
an output that is a folder, an input, or in a folder that cannot be written. The output
files (metrics, ``--log``, ``--html``, ``--plan-out``) are written together at the end,
all or none (:func:`bimanual.io.write_files`).
"""

from __future__ import annotations

import json
import math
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
  0  the run succeeded (every check of its metrics passed)
  1  the run failed (metrics "success": false, the reason printed and in the JSON); its
     metrics, log, replay and plan are written all the same
  2  bad input: an unreadable or malformed task or plan, a plan for another task or one
     that fails its check, an output that cannot be written, no plan for the task;
     nothing is simulated or written
"""


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="simulate a task's plan in Drake and measure it",
        description="Simulates TASK.yaml's plan (planned now, or --plan) in the Drake "
        "workcell (QP-controlled arms, weld grasps, the task's forces on the board) and "
        "writes its metrics as JSON.",
        epilog=EXIT_CODES,
        formatter_class=HelpFormatter,
    )
    p.add_argument("task", type=Path, help="task YAML (bimanual task generate)")
    p.add_argument("--plan", type=Path, default=None, help="plan JSON (default: plan now)")
    add_planner_args(p, " without --plan")
    p.add_argument("--meshcat", action="store_true", help="record the run into Meshcat")
    p.add_argument("--html", type=Path, default=None, help="write the HTML replay here")
    p.add_argument("--collision-layer", action="store_true",
                   help="record the collision geometry too (hidden until shown; about a "
                        "third of the replay's size)")  # fmt: skip
    p.add_argument("-o", "--output", type=Path, required=True, help="metrics JSON to write")
    p.add_argument("--log", type=Path, default=None, help="write the log (.npz) here")
    p.add_argument(
        "--plan-out", type=Path, default=None, help="write the plan made here (without --plan)"
    )
    add_progress_arg(p)
    add_scenario_args(p)
    p.set_defaults(func=run, stages=True)


def _plain(value):
    """JSON-ready: NaN and infinities become None."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def metrics_table(metrics: dict) -> str:
    """The metrics as aligned ``name  value`` lines."""
    width = max(len(k) for k in metrics)
    lines = []
    for key, value in metrics.items():
        if isinstance(value, bool) or value is None or isinstance(value, str):
            text = str(value)
        elif isinstance(value, int):
            text = f"{value:d}"
        else:
            text = f"{value:.6g}"
        lines.append(f"  {key:<{width}}  {text}")
    return "\n".join(lines)


def load_plan_for(args, task):
    """The plan of ``--plan``, read and checked to be for ``task`` (no scenario needed)."""
    from ..core.plan import Plan, PlanError

    plan = Plan.load(args.plan)
    if plan.task != task:
        raise PlanError(f"{args.plan}: the plan is for another task than {args.task}")
    return plan


def load_or_plan(args, task, scenario, plan=None):
    """The plan of ``--plan`` (``plan`` if already read by :func:`load_plan_for`), for the
    task and passing the plan checker, or a new one from the planner."""
    from ..core.plan import PlanError

    if args.plan is not None:
        from ..core.validate import validate_plan

        plan = load_plan_for(args, task) if plan is None else plan
        report = validate_plan(plan, scenario)
        if not report.ok:
            raise PlanError(
                f"{args.plan}: the plan fails its check ({len(report.problems)} problem(s), "
                f"the first: {report.problems[0]}); see bimanual plan --check {args.plan}"
            )
        return plan
    try:
        from ..planners import get_planner, planner_call_kwargs
    except ImportError as e:  # the planners package cannot be imported
        raise PlanError(f"no planner available ({e}); give a plan with --plan") from None
    planner = get_planner(args.planner)
    from .plan import motion_check_choice, planning_line

    kwargs = planner_call_kwargs(args.planner, motion_check_choice(args))
    print(planning_line(args.planner, task, args.seed, kwargs), flush=True)
    kwargs.update(planner_resources(args, args.planner, kwargs))
    plan = planner(task, scenario, seed=args.seed, **kwargs)
    plan.scenario = {
        "file": None if args.scenario_file is None else str(args.scenario_file),
        "name": args.scenario,
    }
    return plan


def run(args) -> int:
    from ..core.tasks import load_task
    from ..errors import BimanualError
    from ..io import check_outputs, npz_writer, text_writer, write_files

    if args.plan is not None and args.plan_out is not None:
        raise BimanualError("simulate: --plan-out writes the plan made here; not with --plan")
    outputs = {"-o": args.output, "--log": args.log, "--html": args.html}
    outputs["--plan-out"] = args.plan_out
    check_outputs(outputs, inputs=[args.task, args.plan, args.scenario_file])
    task = load_task(args.task)  # the inputs first: they are quick to refuse
    given = load_plan_for(args, task) if args.plan is not None else None
    scenario = load_scenario_from_args(args)
    plan = load_or_plan(args, task, scenario, given)
    from ..simulate import SimulatePlan

    if args.plan is None:
        from .plan import summary

        print(summary(plan))
    meshcat = None
    if args.meshcat or args.html is not None:
        from pydrake.geometry import StartMeshcat

        meshcat = StartMeshcat()
    result = SimulatePlan(plan, scenario, meshcat=meshcat, progress=not args.no_progress,
                          warn=lambda w: print(f"warning: {w}", flush=True),
                          collision_layer=args.collision_layer)  # fmt: skip
    m = result.metrics
    print(
        f"{args.task}: planner {plan.planner.get('name')}, {len(plan.segments)} segments, "
        f"{result.sim_time_s:.2f} s simulated in {result.wall_time_s:.1f} s "
        f"({result.realtime_rate:.2f}x real time)"
    )
    print(metrics_table(m))
    if not m["success"]:
        print(f"FAILED: {m['reason']}")
    out = {k: _plain(v) for k, v in m.items()}
    out["planner"] = plan.planner.get("name")
    out["task"] = str(args.task)
    out["plan"] = None if args.plan is None else str(args.plan)
    out["warnings"] = list(result.warnings)
    files = [(args.output, text_writer(json.dumps(out, indent=1) + "\n"))]
    if args.log is not None:
        files.append((args.log, npz_writer(result.log)))
    if args.html is not None:
        files.append((args.html, text_writer(meshcat.StaticHtml())))
    if args.plan_out is not None:
        files.append((args.plan_out, text_writer(plan.dumps())))
    written = write_files(files)
    print("wrote " + ", ".join(str(p) for p in written))
    if args.meshcat and args.html is None:
        from . import publish_or_serve

        publish_or_serve(meshcat, None)
    return EXIT_OK if m["success"] else EXIT_PROBLEMS
