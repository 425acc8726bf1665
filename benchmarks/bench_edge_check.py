"""Speed of the planner's edge check (``motions_alone``) on the tasks it plans.

Plans each ``kind:seed`` with ``PlannerParams(motion_check="paths")`` (planner seed =
task seed, the map cached) and prints the planning time, the edge check's calls,
motions and time (``plan.stats["edge_checks"]``), its time per motion, and the final
``plan_motions`` (``stats["joint_paths_time_s"]``). A task given twice is planned twice:
take the second (warm) figures. To compare two versions of the code, run two of these
at once from outside the checkouts, ``PYTHONPATH`` naming each one's checkout:

    cd /tmp && PYTHONPATH=A A/.venv/bin/python A/benchmarks/bench_edge_check.py \\
        cutting:3 drilling:4 cutting:4 cutting:3 drilling:4 cutting:4

Run: ``python benchmarks/bench_edge_check.py [kind:seed ...]`` (default: cutting:3
drilling:4 cutting:4, each twice).
"""

from __future__ import annotations

import importlib.util
import sys
import time
from pathlib import Path

if importlib.util.find_spec("bimanual") is None:  # run from a source checkout
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import machine_info  # noqa: E402

DEFAULT = ["cutting:3", "drilling:4", "cutting:4"] * 2


def main(argv: list[str] | None = None) -> int:
    specs = argv or DEFAULT
    tasks = []
    for spec in specs:
        kind, _, seed = spec.partition(":")
        if kind not in ("cutting", "drilling", "combined") or not seed.isdigit():
            print(f"bench_edge_check: not kind:seed: {spec!r}", file=sys.stderr)
            return 2
        tasks.append((kind, int(seed)))

    import bimanual
    from bimanual.core.tasks import generate_task
    from bimanual.planners import NoPlanError
    from bimanual.planners.ours import PlannerParams, plan_task

    print(machine_info("numba"))
    print(f"code: {Path(bimanual.__file__).resolve().parents[1]}")
    for kind, seed in tasks:
        t0 = time.perf_counter()
        try:
            plan = plan_task(generate_task(kind, seed), seed=seed,
                             params=PlannerParams(motion_check="paths"))  # fmt: skip
        except NoPlanError as e:
            print(f"{kind} {seed}: no plan in {time.perf_counter() - t0:.1f} s ({e})")
            continue
        e = plan.stats["edge_checks"]
        per = 1e3 * e["time_s"] / max(e["motions"], 1)
        print(f"{kind} {seed}: plan {time.perf_counter() - t0:.1f} s, edge check "
              f"{e['checks']} calls, {e['motions']} motions, {e['time_s']:.2f} s "
              f"({per:.0f} ms per motion), final chains "
              f"{plan.stats['joint_paths_time_s']:.2f} s", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
