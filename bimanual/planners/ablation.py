"""The ablation of our planner (paper Sec. IV-B): ours without the motion performance map,
without the dexterity objective of the joint paths and without the QP controller's
manipulability term.

The plan is our planner's (:mod:`bimanual.planners.ours`) with the candidates' grasps
drawn at random instead of ranked by the performance map
(``CandidateParams(ranking="random")``, seeded by the run's seed), and its joint paths are
the first feasible ones instead of those of the best margin
(``RedundancyParams(objective="feasible")``: the least joint motion inside the hard
limits, no floor and no sigma_min objective); everything else, the
stability check, the fewest-regrasp search, the stable intersections and the Multi-Grasp
Transition Check, is unchanged. The plan records ``planner["params"]["motion"] =
{"manipulability": False}``, which tells the simulation to leave the manipulability
term out of its QP controller (the plan's joint paths stay its posture reference, as for
ours); with ``--motion-check rollout`` that check plays the motions with that controller
(``MotionCheckParams(manipulability=False)``).
"""

from __future__ import annotations

from dataclasses import replace

from bimanual.core.plan import Plan
from bimanual.core.tasks import Task

NAME = "ablation"


def plan_task(
    task: Task,
    scenario=None,
    *,
    seed: int = 0,
    online: bool = False,
    params=None,
) -> Plan:
    """Plans ``task`` with the ablation (module docstring).

    Args:
        task: the operations.
        scenario: the workcell (default: the shipped scenario ``Default``).
        seed: seed of every random choice (the random grasps among them).
        online: operations revealed one at a time, as for our planner.
        params: :class:`bimanual.planners.ours.PlannerParams`; its candidates' ranking
            is replaced by ``"random"``.

    Raises:
        NoPlanError: as our planner.
    """
    from bimanual.planners.ours import PlannerParams
    from bimanual.planners.ours import plan_task as plan_ours

    params = PlannerParams() if params is None else params
    params = replace(
        params,
        candidates=replace(params.candidates, ranking="random"),
        motion=replace(params.motion, manipulability=False),
        joint_paths=replace(
            params.joint_paths,
            redundancy=replace(params.joint_paths.redundancy, objective="feasible"),
        ),
    )
    plan = plan_ours(task, scenario, seed=seed, online=online, params=params)
    plan.planner["name"] = NAME
    plan.planner.setdefault("params", {})["motion"] = {"manipulability": False}
    return plan
