"""``bimanual compare``: planners on seeded task instances, planned, simulated, tabulated.

    bimanual compare --kind cutting|drilling|combined --instances N --seed S
                     --planners ours,minimal-regrasp,random,greedy --workers W
                     [--scheduler ADDRESS] [--no-simulate] [--retry-failed] -o DIR

Runs :func:`bimanual.experiments.run_comparison`: instance i is the task of seed S + i,
planned by every planner with seed S + i and simulated; one JSON per run under
``DIR/runs/<planner>/``, then ``DIR/results.csv``, ``DIR/table.md`` and the plots. A
second call with the same set-up skips the finished runs. ``--workers`` processes run in
parallel (0: in this process); ``--scheduler`` sends the runs to a Dask cluster instead.
Runs that fail are recorded with their reason (exit 0); an unknown planner or kind, bad
counts, or a folder holding another set-up exit 2 with nothing written; runs left
unfinished by a dying worker exit 1 (run the command again to finish them).
"""

from __future__ import annotations

from pathlib import Path

from ..core.tasks import TASK_KINDS
from . import add_progress_arg, add_scenario_args, add_workers_arg


def add_parser(subparsers) -> None:
    from ..experiments import TABLE_I_PLANNERS

    p = subparsers.add_parser(
        "compare",
        help="compare planners on seeded task instances (plan, simulate, tabulate)",
        description="Plans and simulates N seeded instances of a task kind with each "
        "planner, writes one JSON per run, results.csv, table.md (after the paper's "
        "Table I, with its numbers as ratios beside) and plots into DIR. Resumable.",
    )
    p.add_argument("--kind", required=True, choices=TASK_KINDS, help="task kind")
    p.add_argument(
        "--instances", type=int, default=10, metavar="N", help="task instances (default 10)"
    )
    p.add_argument(
        "--seed", type=int, default=0, metavar="S", help="seed of instance 0 (default 0)"
    )
    p.add_argument(
        "--planners",
        default=",".join(TABLE_I_PLANNERS),
        metavar="A,B,...",
        help=f"comma-separated planner names (default {','.join(TABLE_I_PLANNERS)})",
    )
    add_workers_arg(p, "running the runs", 1)
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="Dask scheduler address (instead of local workers)",
    )
    p.add_argument("--no-simulate", action="store_true", help="plan only, do not simulate")
    p.add_argument("--retry-failed", action="store_true", help="run recorded failures again")
    p.add_argument("--no-plots", action="store_true", help="do not write the plots")
    add_progress_arg(p)
    p.add_argument(
        "-o", "--output", type=Path, required=True, metavar="DIR", help="experiment folder"
    )
    add_scenario_args(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from ..experiments import describe, run_comparison

    planners = [s.strip() for s in args.planners.split(",") if s.strip()]
    result = run_comparison(
        args.kind,
        args.instances,
        args.seed,
        planners,
        args.workers,
        args.output,
        scheduler=args.scheduler,
        simulate=not args.no_simulate,
        progress=not args.no_progress,
        retry_failed=args.retry_failed,
        scenario_file=args.scenario_file,
        scenario_name=args.scenario,
        plots=not args.no_plots,
    )
    print(result.table)
    print(describe(result))
    return 0 if result.complete else 1
