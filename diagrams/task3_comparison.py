"""Task 3 of the paper (the comparison, Table I): combined cutting and drilling, our
planner against the minimal-regrasp, random-sampling and greedy planners.

    .venv/bin/python diagrams/task3_comparison.py [--instances N] [--seed S] [--workers W]
                                                  [--scheduler ADDRESS] [-o DIR]

Plans and simulates N combined tasks (three cuts and two drillings, seeds S ..
S + N - 1; the paper's Table I gives one value per planner) with the four planners
(bimanual.experiments.run_comparison), and writes the runs, results.csv, table.md laid
out as Table I (the paper's numbers as ratios to the minimal-regrasp planner beside)
and the plots into DIR. Resumable: run it again to finish.
"""

import sys

from bimanual.experiments import TABLE_I_PLANNERS, experiment_main


def main(argv=None) -> int:
    return experiment_main(
        argv,
        kind="combined",
        planners=TABLE_I_PLANNERS,
        instances=10,
        description=__doc__.split("\n\n")[0],
        out_dir="out/task3_comparison",
    )


if __name__ == "__main__":
    sys.exit(main())
