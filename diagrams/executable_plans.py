"""How many tasks our planner plans with every motion a joint path, and whether those
plans succeed in simulation.

    .venv/bin/python diagrams/executable_plans.py [--kinds cutting,drilling,combined]
                                                  [--seeds 0-4] [-o FILE.csv]

Plans each generated task (``generate_task(kind, seed)``, planner seed = task seed) with
``PlannerParams(motion_check="paths")`` (README, "Executable plans"), simulates every
plan it returns with the default simulation options, and prints one line per task: no
plan and why, or the planning time, regrasps, rejected moves, the edge check's calls and
time, and the simulation's verdict with its main figures. FILE.csv gets the same rows.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time


def _seeds(text: str) -> list[int]:
    try:
        if "-" in text:
            a, b = text.split("-")
            seeds = list(range(int(a), int(b) + 1))
        else:
            seeds = [int(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"seeds look like 0-4 or 0,3,7, not {text!r}") from None
    if not seeds or min(seeds) < 0:
        raise argparse.ArgumentTypeError(f"no non-negative seeds in {text!r}")
    return seeds


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--kinds", default="cutting,drilling,combined")
    p.add_argument("--seeds", type=_seeds, default=_seeds("0-4"), help="e.g. 0-4 or 0,3,7")
    p.add_argument("-o", "--output", default=None, help="CSV file of the results")
    args = p.parse_args(argv)
    kinds = args.kinds.split(",")
    for kind in kinds:
        if kind not in ("cutting", "drilling", "combined"):
            p.error(f"unknown task kind {kind!r}")

    from bimanual.core.tasks import generate_task
    from bimanual.planners import NoPlanError
    from bimanual.planners.ours import PlannerParams, plan_task
    from bimanual.simulate import SimulatePlan

    rows = []
    for kind in kinds:
        for seed in args.seeds:
            task = generate_task(kind, seed)
            t0 = time.perf_counter()
            row = dict(kind=kind, seed=seed)
            try:
                plan = plan_task(task, seed=seed, params=PlannerParams(motion_check="paths"))
            except NoPlanError as e:
                row.update(plan_s=f"{time.perf_counter() - t0:.1f}", planned=0, why=str(e))
                rows.append(row)
                print(kind, seed, "no plan", row["plan_s"], "s:", e, flush=True)
                continue
            st = plan.stats
            edge = st["edge_checks"]
            result = SimulatePlan(plan, progress=False)
            m = result.metrics
            row.update(
                plan_s=f"{st['planning_time_s']:.1f}", planned=1, regrasps=st["regrasps"],
                rejections=len(st["motion_rejections"]), edge_checks=edge["checks"],
                edge_motions=edge["motions"], edge_s=f"{edge['time_s']:.2f}",
                paths_s=f"{st['joint_paths_time_s']:.2f}", success=int(bool(m["success"])),
                reason=m["reason"] or "",
                grasp_load=f"{m['max_grasp_load_utilisation']:.3f}",
                carry_mm=f"{1e3 * m['max_carry_tracking_error_m']:.1f}",
                joint_limit_rad=f"{m['min_joint_limit_distance_rad']:.3f}",
                sigma_min=f"{min(m['min_singular_value.left'], m['min_singular_value.right']):.3f}",
                execution_s=f"{m['execution_time_s']:.1f}",
            )  # fmt: skip
            rows.append(row)
            print(kind, seed, f"plan {row['plan_s']} s", f"regrasps {row['regrasps']}",
                  f"rejections {row['rejections']}",
                  f"edge {edge['checks']} checks, {edge['motions']} motions, {row['edge_s']} s",
                  "success" if m["success"] else f"FAILED: {m['reason']}",
                  f"grasp {row['grasp_load']}", f"carry {row['carry_mm']} mm",
                  f"limit {row['joint_limit_rad']} rad", flush=True)  # fmt: skip
    planned = [r for r in rows if r["planned"]]
    ok = sum(r.get("success", 0) for r in planned)
    print(f"{len(planned)} of {len(rows)} tasks planned; {ok} of {len(planned)} plans succeed")
    if args.output:
        keys = sorted({k for r in rows for k in r})
        with open(args.output, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=keys)
            w.writeheader()
            w.writerows(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
