"""The Greedy baseline (paper Sec. IV-C): fewest regrasps at each force change, no
look-ahead.

At each operation the current configuration is kept if it is stable for it; otherwise
the stable configuration with the fewest regrasps from the current one is taken, ties
broken by motion (:func:`bimanual.core.graph.greedy_path`, the same search as the online
mode of our planner). Everything else is Minimal Regrasp's
(:mod:`bimanual.planners.minimal_regrasp`): the same random candidates (seeded alike, so
both baselines choose among the same configurations), random one-arm intermediates, RRT
joint paths timed by TOPP-RA, and the same pruning of targets whose transition fails.
Since the global search minimises the total over the same candidates, Greedy never needs
fewer regrasps than Minimal Regrasp when neither prunes a target (with pruning each
minimises over what is left of its own graph).
"""

from __future__ import annotations

from bimanual.core.plan import Plan
from bimanual.core.tasks import Task
from bimanual.planners.minimal_regrasp import BaselineParams, _greedy, prepare, run


def plan_task(
    task: Task,
    scenario=None,
    *,
    seed: int = 0,
    online: bool = False,
    params: BaselineParams | None = None,
) -> Plan:
    """Plans ``task`` with the Greedy baseline (module docstring).

    Args:
        task: the operations.
        scenario: the workcell (default: the shipped scenario ``Default``).
        seed: seed of every random choice.
        online: recorded in the plan (the greedy search needs no look-ahead anyway).
        params: :class:`bimanual.planners.minimal_regrasp.BaselineParams`.

    Raises:
        NoPlanError: an operation that no candidate resists, or one that no transition
            reaches.
    """
    params = BaselineParams() if params is None else params
    return run(prepare(task, scenario, params, seed), _greedy, "greedy", online)
