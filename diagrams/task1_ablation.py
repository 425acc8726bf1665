"""Task 1 of the paper (ablation study 1): random cutting, our planner against its
ablation without the motion performance components.

    .venv/bin/python diagrams/task1_ablation.py [--instances N] [--seed S] [--workers W]
                                                [--scheduler ADDRESS] [-o DIR]

Plans and simulates N random-cutting tasks (a triangle cut at 30-60 N, seeds S ..
S + N - 1) with ``ours`` and ``ablation`` (bimanual.experiments.run_comparison), and
writes the runs, results.csv, table.md (the paper's minimum joint-limit gaps, 0.557 vs
0.187, as ratios beside) and the plots, among them sigma_min over time with the grasp
phases shaded (the paper's Fig. 5), into DIR. Resumable: run it again to finish.
"""

import sys

from bimanual.experiments import experiment_main


def main(argv=None) -> int:
    return experiment_main(
        argv,
        kind="cutting",
        planners=("ours", "ablation"),
        instances=10,
        description=__doc__.split("\n\n")[0],
        out_dir="out/task1_ablation",
    )


if __name__ == "__main__":
    sys.exit(main())
