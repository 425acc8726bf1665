"""``bimanual simulate``: plan a task (or take a plan), simulate it, report its metrics.

    bimanual simulate TASK.yaml [--plan plan.json] [--planner ours] [--seed N] [--no-motion-check]
                      [--meshcat] [--html replay.html] -o metrics.json [--log run.npz]

Without ``--plan`` the task is planned first (``--planner``, ``--seed``). The metrics
(:mod:`bimanual.core.metrics`) are printed as a table and written as one JSON object
(atomically; NaN as null), with ``planner``, ``task``, ``plan`` and ``warnings`` (what
the simulated paths cannot do as the plan wants, also printed) added. ``--log``
writes the simulation's log (``.npz``, from which ``bimanual.core.metrics.compute_metrics``
recomputes every metric), ``--html`` a self-contained replay; ``--meshcat`` without
``--html`` serves the replay until Ctrl-C. A simulation whose checks fail still exits 0
(its metrics say ``success: false`` and why); bad input exits 2 before anything is
written.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from . import add_scenario_args, load_scenario_from_args


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="simulate a task's plan in Drake and measure it",
        description="Simulates TASK.yaml's plan (planned now, or --plan) in the Drake "
        "workcell (QP-controlled arms, weld grasps, the task's forces on the board) and "
        "writes its metrics as JSON.",
    )
    p.add_argument("task", type=Path, help="task YAML (bimanual task generate)")
    p.add_argument("--plan", type=Path, default=None, help="plan JSON (default: plan now)")
    p.add_argument("--planner", default="ours", help="planner when no --plan (default: ours)")
    p.add_argument("--seed", type=int, default=0, help="planner seed (default 0)")
    p.add_argument("--no-motion-check", action="store_true",
                   help="ours, ablation: plan without the motion check (faster; the motions "
                        "are not played first)")  # fmt: skip
    p.add_argument("--meshcat", action="store_true", help="record the run into Meshcat")
    p.add_argument("--html", type=Path, default=None, help="write the HTML replay here")
    p.add_argument("-o", "--output", type=Path, required=True, help="metrics JSON to write")
    p.add_argument("--log", type=Path, default=None, help="write the log (.npz) here")
    p.add_argument(
        "--plan-out", type=Path, default=None, help="write the plan made here (without --plan)"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_scenario_args(p)
    p.set_defaults(func=run)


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


def load_or_plan(args, task, scenario):
    """The plan of ``--plan`` (checked against the task) or a new one from the planner."""
    from ..core.plan import Plan, PlanError

    if args.plan is not None:
        plan = Plan.load(args.plan)
        if plan.task != task:
            raise PlanError(f"{args.plan}: the plan is for another task than {args.task}")
        return plan
    try:
        from ..planners import get_planner, planner_call_kwargs
    except ImportError as e:  # the planners package cannot be imported
        raise PlanError(f"no planner available ({e}); give a plan with --plan") from None
    planner = get_planner(args.planner)
    plan = planner(task, scenario, seed=args.seed,
                   **planner_call_kwargs(args.planner, not args.no_motion_check))  # fmt: skip
    plan.scenario = {
        "file": None if args.scenario_file is None else str(args.scenario_file),
        "name": args.scenario,
    }
    return plan


def run(args) -> int:
    from ..core.tasks import load_task
    from ..io import atomic_write_text
    from ..simulate import SimulatePlan

    scenario = load_scenario_from_args(args)
    task = load_task(args.task)
    plan = load_or_plan(args, task, scenario)
    if args.plan is None:
        from .plan import summary

        print(summary(plan))
        if args.plan_out is not None:
            plan.save(args.plan_out)
            print(f"wrote {args.plan_out}")
    meshcat = None
    if args.meshcat or args.html is not None:
        from pydrake.geometry import StartMeshcat

        meshcat = StartMeshcat()
    result = SimulatePlan(
        plan,
        scenario,
        meshcat=meshcat,
        html=args.html,
        log_path=args.log,
        progress=not args.no_progress,
    )
    m = result.metrics
    print(
        f"{args.task}: planner {plan.planner.get('name')}, {len(plan.segments)} segments, "
        f"{result.sim_time_s:.2f} s simulated in {result.wall_time_s:.1f} s "
        f"({result.realtime_rate:.2f}x real time)"
    )
    print(metrics_table(m))
    for warning in result.warnings:
        print(f"warning: {warning}")
    if not m["success"]:
        print(f"FAILED: {m['reason']}")
    out = {k: _plain(v) for k, v in m.items()}
    out["planner"] = plan.planner.get("name")
    out["task"] = str(args.task)
    out["plan"] = None if args.plan is None else str(args.plan)
    out["warnings"] = list(result.warnings)
    atomic_write_text(args.output, json.dumps(out, indent=1) + "\n")
    written = [args.output] + [p for p in (args.log, args.html) if p is not None]
    print("wrote " + ", ".join(str(p) for p in written))
    if args.meshcat and args.html is None:
        from . import publish_or_serve

        return publish_or_serve(meshcat, None)
    return 0
