"""How many of our planner's plans have a continuous joint path for every motion.

    .venv/bin/python diagrams/joint_paths_of_plans.py [--kinds cutting,drilling,combined]
                                                      [--seeds 0-4] [-o FILE.csv]

Plans each generated task with our planner (its configuration search and intermediates
as they are; the rollout motion check off, so that planning takes seconds), then asks
:func:`bimanual.motion.plan_motions.plan_motions` for joint paths through every carry and
reach of the plan, both arms, with the planned configurations' joints free (the chains
choose them, hand flips included) and the holds re-certified at the chosen joints. Prints
one line per plan: whether every motion has a joint path, else each failing segment, its
arm and why; and writes them to FILE.csv if given.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time


def _seeds(text: str) -> list[int]:
    if "-" in text:
        a, b = text.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(x) for x in text.split(",")]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--kinds", default="cutting,drilling,combined")
    p.add_argument("--seeds", default="0-4", help="e.g. 0-4 or 0,3,7")
    p.add_argument("-o", "--output", default=None, help="CSV file of the results")
    args = p.parse_args(argv)

    from bimanual.core.tasks import generate_task
    from bimanual.motion.plan_motions import MotionFailure, plan_motions
    from bimanual.planners import NoPlanError
    from bimanual.planners.ours import PlannerParams, certify, make_workcell, plan_task

    rows = []
    for kind in args.kinds.split(","):
        for seed in _seeds(args.seeds):
            task = generate_task(kind, seed)
            t0 = time.perf_counter()
            try:
                plan = plan_task(task, seed=seed, params=PlannerParams(motion_check=False))
            except NoPlanError as e:
                rows.append(dict(kind=kind, seed=seed, regrasps="", plan_s="", paths_s="",
                                 ok="", failures=f"no plan: {e}"))  # fmt: skip
                print(kind, seed, "no plan:", e, flush=True)
                continue
            t_plan = time.perf_counter() - t0
            workcell, _ = make_workcell(task)
            by_id = {op.id: op for op in task.operations}

            def cert(config, op, workcell=workcell, by_id=by_id):
                return certify(config, workcell, None if op is None else by_id[op])

            t0 = time.perf_counter()
            try:
                plan_motions(
                    plan.initial, plan.segments, workcell.collision, task.board.mass_kg, cert,
                    operation_wrenches={op.id: op.wrench_B() for op in task.operations},
                    gripper=workcell.gripper, tau_max=workcell.tau_max,
                )  # fmt: skip
                failures = ""
            except MotionFailure as e:
                failures = " | ".join(reason for _, _, reason in e.failures)
            t_paths = time.perf_counter() - t0
            row = dict(kind=kind, seed=seed, regrasps=plan.stats["regrasps"],
                       plan_s=f"{t_plan:.1f}", paths_s=f"{t_paths:.2f}",
                       ok=int(not failures), failures=failures)  # fmt: skip
            rows.append(row)
            verdict = "ok" if not failures else failures
            print(kind, seed, f"regrasps {row['regrasps']}", f"plan {t_plan:.1f} s",
                  f"paths {t_paths:.2f} s", verdict, flush=True)  # fmt: skip
    ok = sum(1 for r in rows if r["ok"] == 1)
    planned = sum(1 for r in rows if r["ok"] != "")
    print(f"{ok} of {planned} plans have a joint path for every motion ({len(rows)} tasks)")
    if args.output:
        with open(args.output, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
