"""The Random Sampling baseline (paper Sec. IV-C): random configurations until one is
stable, kept while it stays stable.

For each operation in turn: if the current configuration (initially the task's initial
hold) is stable for it, it is kept; otherwise configurations are drawn at random, without
replacement, until one is stable for it. The draws come from the candidates of Minimal
Regrasp (:mod:`bimanual.planners.minimal_regrasp`): random board poses from the pose set,
random grasps per pose, analytical IK and collision checks, the same seed giving the
same candidates, so the three baselines choose among the same configurations. Each
operation's draws follow a fixed random order of all candidates, seeded by the run's
seed and the operation's index, so a target removed after a failed transition is
replaced by the next draw. Transitions, motions and pruning are Minimal Regrasp's.

Departure from the paper's description: the first operation also keeps the initial
configuration when that is stable for it (the paper draws for the first operation
without saying what the robots start from; here they start holding the board).
"""

from __future__ import annotations

import numpy as np

from bimanual.core.graph import NoPathError
from bimanual.core.plan import Plan
from bimanual.core.tasks import Task
from bimanual.planners.minimal_regrasp import BaselineParams, Problem, prepare, run


def _random(pb: Problem, stable: np.ndarray) -> list[int]:
    n_ops, n = stable.shape
    current = 0  # the initial configuration
    path = []
    for m in range(n_ops):
        if not stable[m, current]:
            order = np.random.default_rng([pb.seed, 11, m]).permutation(n)
            hits = order[stable[m, order]]
            if len(hits) == 0:
                raise NoPathError(f"operation {m} has no stable configuration")
            current = int(hits[0])
        path.append(current)
    return path


def plan_task(
    task: Task,
    scenario=None,
    *,
    seed: int = 0,
    online: bool = False,
    params: BaselineParams | None = None,
) -> Plan:
    """Plans ``task`` with the Random Sampling baseline (module docstring).

    Args:
        task: the operations.
        scenario: the workcell (default: the shipped scenario ``Default``).
        seed: seed of every random choice.
        online: recorded in the plan (the baseline needs no look-ahead anyway).
        params: :class:`bimanual.planners.minimal_regrasp.BaselineParams`.

    Raises:
        NoPlanError: an operation that no candidate resists, or one that no transition
            reaches.
    """
    params = BaselineParams() if params is None else params
    return run(prepare(task, scenario, params, seed), _random, "random", online)
