"""Planning time of our planner on the generated tasks (default: paper Task 3, combined:
3 cuts + 2 drills).

For each seed, generates the task, plans it with the default parameters but without the
motion check (``PlannerParams(motion_check=False)``: the search alone) and the default
performance map loaded from its cache (built first if missing; not timed), checks the
plan with :func:`bimanual.core.validate.validate_plan`, and reports the planning time
(``plan.stats["planning_time_s"]``) and its parts: candidates (with the stability
screening), search (cost matrices and dynamic programs), oracle (the transition oracle's
tables and decisions), intermediates (the path's certificates, intersection searches
seeded by the oracle, MTC, segments); the regrasps, the intermediate poses and the
repeated searches. Target: at most 5 s per task.

With ``--motion-check`` the planner plays each transition with the simulation's paths
and QP (``PlannerParams(motion_check="rollout")``, :mod:`bimanual.planners.motion`);
with ``--motion-check paths`` every motion gets a joint path (README, "Executable
plans"); the motion rejections are reported too.

Run: ``python benchmarks/bench_planner.py [--task combined] [--seeds 10] [--first 0]
[--online] [--motion-check [rollout|paths]] [--max-replans N]``.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path

import numpy as np

if importlib.util.find_spec("bimanual") is None:  # run from a source checkout
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import machine_info  # noqa: E402

from bimanual.core.performance_map import load_or_build_map  # noqa: E402
from bimanual.core.tasks import generate_task  # noqa: E402
from bimanual.core.validate import validate_plan  # noqa: E402
from bimanual.planners import NoPlanError  # noqa: E402
from bimanual.planners.ours import PlannerParams, plan_task  # noqa: E402

TARGET_S = 5.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="combined", help="generator: combined, cutting, drilling")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--first", type=int, default=0, help="first seed")
    ap.add_argument("--online", action="store_true")
    ap.add_argument("--motion-check", nargs="?", const="rollout", default="none",
                    choices=("rollout", "paths", "none"),
                    help="PlannerParams.motion_check (the flag alone: rollout)")  # fmt: skip
    ap.add_argument("--max-replans", type=int, default=None, help="PlannerParams.max_replans")
    args = ap.parse_args()
    params = PlannerParams(motion_check=args.motion_check)
    if args.max_replans is not None:
        params = PlannerParams(motion_check=args.motion_check, max_replans=args.max_replans)
    print(machine_info("networkx", "scipy"))
    t = time.perf_counter()
    pmap = load_or_build_map()
    print(f"performance map ready in {time.perf_counter() - t:.1f} s (not timed below)")
    print(f"task {args.task}{' (online)' if args.online else ''}"
          f" (motion check {args.motion_check})")  # fmt: skip
    head = ("seed", 4), ("ops", 4), ("plan [s]", 9), ("cand", 6), ("search", 6), ("oracle", 6)
    head += ("interm", 6), ("regr", 4), ("poses", 5), ("replan", 6), ("worst u", 7), ("valid", 5)
    print(" ".join(f"{name:>{w}}" for name, w in head))
    times, failed = [], 0
    for seed in range(args.first, args.first + args.seeds):
        task = generate_task(args.task, seed)
        t0 = time.perf_counter()
        try:
            plan = plan_task(task, seed=seed, online=args.online, performance_map=pmap,
                             params=params)  # fmt: skip
        except NoPlanError as e:
            failed += 1
            print(f"{seed:>4} {len(task):>4} {time.perf_counter() - t0:>9.2f}  no plan: {e}")
            continue
        wall = time.perf_counter() - t0
        s = plan.stats
        times.append(wall)
        ok = validate_plan(plan).ok
        print(f"{seed:>4} {len(task):>4} {wall:>9.2f} {s['candidate_time_s']:>6.2f} "
              f"{s['search_time_s']:>6.2f} {s['oracle_time_s']:>6.2f} "
              f"{s['intermediate_time_s']:>6.2f} {s['regrasps']:>4} {s['intermediates']:>5} "
              f"{s['replans']:>6} {s['worst_utilisation']:>7.3f} {str(ok):>5}")  # fmt: skip
        if args.motion_check != "none":
            print(f"     motion rejections: {len(s['motion_rejections'])}")
    if times:
        times = np.array(times)
        verdict = "met" if times.max() <= TARGET_S and not failed else "NOT met"
        print(f"planning time: median {np.median(times):.2f} s, max {times.max():.2f} s, "
              f"{failed} without plan (target {TARGET_S:.0f} s): {verdict}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
