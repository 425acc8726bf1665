"""Planning time of our planner on the combined task (paper Task 3: 3 cuts + 2 drills).

For each seed, generates the combined task, plans it with the default parameters and the
default performance map loaded from its cache (built first if missing; not timed), and
reports the planning time (``plan.stats["planning_time_s"]``: candidates, graph search,
intersections, certificates), its candidate-generation share, the regrasps and the
intermediate configurations. Target: at most 5 s per task.

Run: ``python benchmarks/bench_planner.py [--seeds 5] [--online]``.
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
from bimanual.planners.ours import plan_task  # noqa: E402

TARGET_S = 5.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--online", action="store_true")
    args = ap.parse_args()
    print(machine_info("networkx", "scipy"))
    t = time.perf_counter()
    pmap = load_or_build_map()
    print(f"performance map ready in {time.perf_counter() - t:.1f} s (not timed below)")
    print(f"{'seed':>4} {'ops':>4} {'plan [s]':>9} {'cand [s]':>9} {'regrasps':>8} "
          f"{'interm.':>7} {'segments':>8} {'worst u':>8} {'valid':>5}")  # fmt: skip
    times = []
    for seed in range(args.seeds):
        task = generate_task("combined", seed)
        t0 = time.perf_counter()
        plan = plan_task(task, seed=seed, online=args.online, performance_map=pmap)
        wall = time.perf_counter() - t0
        s = plan.stats
        times.append(wall)
        ok = validate_plan(plan).ok
        print(f"{seed:>4} {len(task):>4} {wall:>9.2f} {s['candidate_time_s']:>9.2f} "
              f"{s['regrasps']:>8} {s['intermediates']:>7} {len(plan.segments):>8} "
              f"{s['worst_utilisation']:>8.3f} {str(ok):>5}")  # fmt: skip
    times = np.array(times)
    verdict = "met" if times.max() <= TARGET_S else "NOT met"
    print(f"planning time: median {np.median(times):.2f} s, max {times.max():.2f} s "
          f"(target {TARGET_S:.0f} s): {verdict}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
