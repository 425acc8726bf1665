"""Task 2 of the paper (ablation study 2): random drilling, our planner against the
minimal-regrasp planner (random intermediates, RRT motions); planning time,
intermediates, execution time and end-effector travel.

    .venv/bin/python diagrams/task2_efficiency.py [--instances N] [--seed S] [--workers W]
                                                  [--scheduler ADDRESS] [-o DIR]

Plans and simulates N random-drilling tasks (five holes at 15-20 N, seeds S ..
S + N - 1; the paper used ten) with ``ours`` and ``minimal-regrasp``
(bimanual.experiments.run_comparison), and writes the runs, results.csv, table.md (the
paper's 529.3 +- 129.0 s vs 729.0 +- 122.3 s and its path lengths as ratios beside),
planning.png (planning time, regrasps, intermediates) and the other plots into DIR.
Resumable: run it again to finish.
"""

import sys

from bimanual.experiments import experiment_main


def main(argv=None) -> int:
    return experiment_main(
        argv,
        kind="drilling",
        planners=("ours", "minimal-regrasp"),
        instances=10,
        description=__doc__.split("\n\n")[0],
        out_dir="out/task2_efficiency",
    )


if __name__ == "__main__":
    sys.exit(main())
