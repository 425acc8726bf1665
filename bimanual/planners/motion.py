"""The motions between a plan's configurations, checked as the simulation will make them.

A plan lists configurations; the simulation moves between them along paths of its own
(:mod:`bimanual.systems.promp_source`: a carry's board follows the imitation path, lifted
clear of the static boxes; a reach retreats, goes round the board and approaches), and the
arms follow those paths in task space from wherever their joints are. A configuration
that is feasible by itself can still be unreachable that way: the board's path may sweep
through the obstacle, a wrist may run into its joint limit half-way (the configuration's
IK solution lies on another branch than the one the arm is on), or a retreat may be out
of reach.

:func:`rollout` plays a plan's new segments forward with the simulation's own path
functions (:func:`bimanual.systems.promp_source.segment_motion`, ``motion_time``,
``segment_paths``) and the simulation's own QP controller run kinematically along them
(:class:`MotionController`), and:

- raises :class:`MotionInfeasible`, naming the segment and why, when a path cannot be
  made as the plan wants (the trajectory source's warnings: a board path into a box, a
  retreat or pre-grasp pose out of reach, a motion slower than ``max_motion_s``
  allows), when a moving arm's TCP does not arrive at its path's end within the
  simulation's grasp tolerance (a joint limit or a collision row stopped it), when more
  than ``max_failed_ticks`` QP ticks fail, or when a collision row goes below
  ``-collision_tolerance_m``;
- otherwise replaces each moving arm's joint positions in the segment (and in the
  following segments in which it does not move) by the IK solution of its goal pose
  nearest to where its joints end, so the plan's joint positions are the ones the arms
  will have, on the branch they are on; and re-certifies the stability of every
  configuration whose joints changed (a configuration that the new joint positions make
  unstable is infeasible too).

The planner (:mod:`bimanual.planners.ours`) calls it after each transition it builds when
``PlannerParams.motion_check`` is set (off by default: it multiplies the planning time,
33 s instead of 1.7 s on combined seed 0, and does not find a plan for every task; see
the README), tries other intermediates
away from a rejected one, and otherwise searches again without the rejected move.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from bimanual.core import kinematics
from bimanual.core.collision import WorkcellCollisionModel
from bimanual.core.metrics import rotation_from_quat
from bimanual.core.plan import ARMS, Certificate, Configuration, Plan
from bimanual.systems.grasp_planner import OPEN_OPENING_M


class MotionInfeasible(Exception):
    """A segment's motion cannot be carried out as the simulation will make it.

    Attributes:
        segment: the segment's index in the plan.
        reason: one sentence.
    """

    def __init__(self, segment: int, reason: str):
        super().__init__(reason)
        self.segment = int(segment)
        self.reason = reason


@dataclass(frozen=True)
class MotionCheckParams:
    """Parameters of :func:`rollout`.

    Attributes:
        paths: the simulation's path options (None: its defaults,
            ``SimulationOptions().paths``).
        timeline: its timeline options (None: ``SimulationOptions().timeline``).
        max_branch_jump_rad: largest joint distance (max norm) between where an arm's
            joints end and the nearest IK solution of its goal pose [rad].
        max_failed_ticks: QP ticks of one motion that may fail (the controller holds).
        collision_tolerance_m: how far a collision row may go below zero [m].
        stability_limit: largest utilisation u of a re-certified configuration.
    """

    paths: object | None = None
    timeline: object | None = None
    max_branch_jump_rad: float = 0.15
    max_failed_ticks: int = 5
    collision_tolerance_m: float = 0.005
    stability_limit: float = 1.0

    def __post_init__(self):
        for name in ("max_branch_jump_rad", "collision_tolerance_m", "stability_limit"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0.0):
                raise ValueError(f"MotionCheckParams.{name} must be >= 0, got {v}")
        if self.max_failed_ticks < 0:
            raise ValueError("MotionCheckParams.max_failed_ticks must be >= 0")


def _options(params: MotionCheckParams):
    from bimanual.simulate import SimulationOptions
    from bimanual.systems.promp_source import effective_path_options

    sim = SimulationOptions()
    timeline = params.timeline or sim.timeline
    return effective_path_options(params.paths or sim.paths, timeline), timeline


def rollout(
    plan: Plan,
    first: int,
    collision_model: WorkcellCollisionModel,
    certify: Callable[[Configuration], Certificate],
    params: MotionCheckParams | None = None,
    promp=None,
    controller=None,
) -> list[int]:
    """Plays segments ``first`` .. end of ``plan`` forward (module docstring), updating
    their joint positions and the certificates of the configurations whose joints change,
    in place.

    Args:
        plan: the plan (its segments before ``first`` have been rolled out already).
        first: the first segment to play.
        collision_model: the workcell's (the static boxes, the board's size).
        certify: ``certify(configuration) -> Certificate`` under gravity (for the segments
            that perform no operation; an operate segment's certificates are the caller's).
        params: :class:`MotionCheckParams`.
        promp: the ProMP (default: the simulation's).
        controller: a :class:`MotionController` to reuse (default: a new one).

    Returns:
        The indices of the segments whose joint positions changed.

    Raises:
        MotionInfeasible: a segment's motion cannot be carried out (module docstring).
    """
    from bimanual.systems.grasp_planner import PlanTimeline
    from bimanual.systems.promp_source import (
        _straight_motion_s,
        default_promp,
        ik_near,
        motion_time,
        moving_arms,
        segment_motion,
        segment_paths,
    )

    params = params or MotionCheckParams()
    options, timeline_options = _options(params)
    promp = promp or default_promp()
    controller = controller or MotionController(collision_model, params)
    timeline = PlanTimeline(plan, timeline_options)
    changed: list[int] = []
    for k in range(first, len(plan.segments)):
        seg = plan.segments[k]
        timing = timeline.segments[k]
        prev = timeline.configuration_before(k)
        moving = moving_arms(plan, timing)
        q_new = {a: np.asarray(prev.q[a], dtype=float).copy() for a in ARMS}
        if moving and seg.path is None:
            motion = segment_motion(plan, timeline, timing, promp, options, collision_model)
            if motion.warnings:
                raise MotionInfeasible(k, motion.warnings[0])
            opts = options
            if motion.reach_path is not None:
                straight = _straight_motion_s(plan, timeline, timing, options, timeline_options)
                opts = dataclasses.replace(options, reach_path=motion.reach_path,
                                           approach_s=straight)  # fmt: skip
            T, warning = motion_time(plan, timeline, timing, promp, opts, motion.offset,
                                     timeline_options)  # fmt: skip
            if warning:
                raise MotionInfeasible(k, warning)
            at = dataclasses.replace(timing, motion_s=T)
            paths = segment_paths(plan, timeline, at, promp, opts, motion.offset)
            q_run = controller.run(plan, seg, prev, paths, T + timeline_options.settle_s, k)
            for arm in moving:
                X_WBase = np.asarray(plan.X_WBase[arm], dtype=float)
                X_BaseG = np.linalg.inv(X_WBase) @ paths[arm].X[-1]
                q_end = ik_near(X_BaseG, q_run[arm])
                jump = float(np.max(np.abs(q_end - q_run[arm])))
                err = np.linalg.norm(kinematics.forward_kinematics(q_end)[:3, 3] - X_BaseG[:3, 3])
                if jump > params.max_branch_jump_rad or err > 1e-6:
                    raise MotionInfeasible(
                        k,
                        f"segment {k} ({seg.kind}): the {arm} arm ends {jump:.2f} rad from "
                        "the nearest IK solution of its goal pose",
                    )
                q_new[arm] = q_end
        elif moving:  # a joint path: the plan's joints
            for arm in moving:
                q_new[arm] = np.asarray(seg.q[arm], dtype=float).copy()
        if any(not np.allclose(seg.q[a], q_new[a], atol=1e-12) for a in ARMS):
            seg.q = q_new
            changed.append(k)
            if seg.kind != "operate" and seg.holding():
                cert = certify(seg)
                if not cert.u <= params.stability_limit:
                    raise MotionInfeasible(
                        k,
                        f"segment {k} ({seg.kind}): at the joint positions its arms arrive "
                        f"with, the hold is not stable (u = {cert.u:.3f})",
                    )
                seg.stability = [cert]
    return changed


class MotionController:
    """The simulation's QP controller (:class:`bimanual.core.qp.BimanualQP`, the
    simulation's parameters and collision model) run kinematically along a segment's
    paths: every ``control_period_s`` it solves the tick and the joints move by
    ``qdot dt`` (the station's arm controllers track the commands closely), the board
    with the holding arm's TCP. :meth:`run` returns the joint positions at the end, or
    raises :class:`MotionInfeasible` when a moving arm's TCP ends farther from its path's
    end than the simulation's grasp tolerance, too many ticks fail, or a collision row
    goes below ``-collision_tolerance_m``."""

    def __init__(self, collision_model: WorkcellCollisionModel, params: MotionCheckParams):
        from bimanual.core.qp import BimanualQP
        from bimanual.simulate import ControllerCollisionModel, SimulationOptions

        sim = SimulationOptions()
        self.params = params
        self.period_s = sim.control_period_s
        self.tolerance = (sim.grasp_tolerance_m, sim.grasp_tolerance_rad)
        model = ControllerCollisionModel(collision_model, sim)
        self.X_WBase = {a: np.asarray(model.X_WBase[a], dtype=float) for a in ARMS}
        self.qp = BimanualQP(sim.qp_params, model)
        self.thickness = float(model.board_size[2])

    def run(self, plan: Plan, seg, prev, paths, duration_s: float, k: int) -> dict:
        qp = self.qp
        qp.reset()
        held = seg.holding() if seg.kind == "carry" else prev.holding()
        held_by = tuple(a for a in ARMS if a in held)
        openings = tuple(self.thickness if a in held else OPEN_OPENING_M for a in ARMS)
        q = {a: np.asarray(prev.q[a], dtype=float).copy() for a in ARMS}
        qdot = np.zeros(14)
        X_WB = np.asarray(prev.X_WB, dtype=float).copy()
        holder = held_by[0] if held_by else None
        X_GB = None
        if holder is not None:
            X_WG = self.X_WBase[holder] @ kinematics.forward_kinematics(q[holder])
            X_GB = np.linalg.inv(X_WG) @ X_WB
        n = int(np.ceil(duration_s / self.period_s))
        failed, worst = 0, np.inf
        for i in range(n):
            t = i * self.period_s
            Xd, Vd, tube = {}, {}, {}
            for a in ARMS:
                pose, V, tb = paths[a].evaluate(t)
                X = np.eye(4)
                X[:3, :3] = rotation_from_quat(pose[None, 3:])[0]
                X[:3, 3] = pose[:3]
                Xd[a], Vd[a], tube[a] = X, V, tb
            res = qp.solve(q["left"], q["right"], qdot, Xd, Vd, tube, held_by, X_WB, openings)
            if not res.ok:
                failed += 1
            worst = min(worst, res.min_distance)
            qdot = res.qdot
            q["left"] = q["left"] + qdot[:7] * self.period_s
            q["right"] = q["right"] + qdot[7:] * self.period_s
            if holder is not None:
                X_WG = self.X_WBase[holder] @ kinematics.forward_kinematics(q[holder])
                X_WB = X_WG @ X_GB
        moving = seg.holding() if seg.kind == "carry" else [a for a in ARMS if a not in held]
        for a in moving:
            X_end = paths[a].X[-1]
            X = self.X_WBase[a] @ kinematics.forward_kinematics(q[a])
            dp = float(np.linalg.norm(X[:3, 3] - X_end[:3, 3]))
            dr = float(np.arccos(np.clip(0.5 * (np.trace(X[:3, :3].T @ X_end[:3, :3]) - 1),
                                         -1.0, 1.0)))  # fmt: skip
            if dp > self.tolerance[0] or dr > self.tolerance[1]:
                raise MotionInfeasible(
                    k,
                    f"segment {k} ({seg.kind}): the {a} arm does not arrive: its TCP ends "
                    f"{1e3 * dp:.1f} mm and {dr:.3f} rad from its path's end",
                )
        if failed > self.params.max_failed_ticks:
            raise MotionInfeasible(k, f"segment {k} ({seg.kind}): {failed} QP ticks fail")
        if worst < -self.params.collision_tolerance_m:
            raise MotionInfeasible(
                k, f"segment {k} ({seg.kind}): a collision row reaches {1e3 * worst:.1f} mm"
            )
        return q
