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
``PlannerParams.motion_check`` is set (the default; it multiplies the planning time,
about 50 s instead of 2 s on combined seed 0, and is given up after
``motion_check_budget`` rejections; see the README), tries other intermediates away from a
rejected one, and otherwise searches again without the rejected move.

The QP's posture term is aimed along each motion at :func:`posture_goal` (for a carry,
the goal pose's IK solution nearest to :func:`carry_arrival`, where the arm following
the carry from its joints ends). :func:`keep_branches` applies the same prediction to a
plan that was not motion-checked, once it is made.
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
from bimanual.systems.promp_source import posture_reference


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
        manipulability: the QP's manipulability term, as the simulation of the plan will
            have it (False for the ablation: ``k_manip`` = 0).
    """

    paths: object | None = None
    timeline: object | None = None
    max_branch_jump_rad: float = 0.15
    max_failed_ticks: int = 5
    collision_tolerance_m: float = 0.005
    stability_limit: float = 1.0
    manipulability: bool = True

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
            q_to = posture_goal(plan, seg, prev)
            q_run = controller.run(plan, seg, prev, paths, T + timeline_options.settle_s, k, T,
                                   q_to)  # fmt: skip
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
        qp_params = sim.qp_params
        if not params.manipulability:
            qp_params = dataclasses.replace(qp_params, k_manip=0.0)
        self.qp = BimanualQP(qp_params, model)
        self.thickness = float(model.board_size[2])

    def run(self, plan: Plan, seg, prev, paths, duration_s: float, k: int,
            motion_s: float | None = None, q_to: dict | None = None) -> dict:  # fmt: skip
        """Runs the segment's motion; ``q_to``: the posture term's goal joints (default the
        segment's), reached over ``motion_s`` (default the whole duration)."""
        motion_s = duration_s if motion_s is None else motion_s
        q_to = seg.q if q_to is None else q_to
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
            posture = posture_reference(prev.q, q_to, t / motion_s)
            res = qp.solve(q["left"], q["right"], qdot, Xd, Vd, tube, held_by, X_WB, openings,
                           q_posture=posture)  # fmt: skip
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


@dataclass(frozen=True)
class BranchRepairs:
    """What :func:`keep_branches` did.

    Attributes:
        repaired: (segment, arm) of the carries whose goal joint positions it replaced.
        kept: (segment, arm, why) of those it left as planned.
    """

    repaired: list[tuple[int, str]]
    kept: list[tuple[int, str, str]]


def keep_branches(
    plan: Plan,
    collision_model: WorkcellCollisionModel,
    certify: Callable[[Configuration, str | None], Certificate],
    *,
    max_jump_rad: float = 0.05,
    collision_margin_m: float = 0.0,
    stability_limit: float = 1.0,
    max_trials: int = 20,
) -> BranchRepairs:
    """Keeps each arm on the IK branch it is on through the plan's carries, in place.

    A planner picks each configuration's joint positions by themselves (the best IK
    solution of the pose), so the goal of a carry (the same grasps, a new board pose) can
    lie on another branch of the arm's IK than the one it starts on, a few radians away in
    joint space. An arm that tracks the carry's TCP path continuously cannot get there
    (its self-motion is one-dimensional): it arrives, if at all, near where
    differential IK along the carry takes it from where it starts (:func:`carry_arrival`).
    This pass replaces each holding arm's joint positions at a carry's end by the IK
    solution of the goal pose nearest to that arrival (:func:`branch_solutions`, the
    first ``max_trials`` tried in order) that passes the checks below, and carries them
    into the following segments in which the arm does not move. A solution replaces the
    plan's when

    - the solution differs from the planned one by more than ``max_jump_rad`` (max norm),
    - every configuration it enters is free of collisions (``collision_margin_m``), and
    - every hold it enters stays stable: the carry's and the following ones at the same
      board pose are re-certified (``certify(config, operation_id)``, None for gravity
      alone) and must have u <= ``stability_limit``;

    otherwise the plan's joint positions stay (the carry then asks the arm for a change
    of branch, which :func:`rollout` or the simulation will show).

    Segments with a joint ``path`` are left alone (their planner fixed the joints).

    Returns:
        :class:`BranchRepairs`.
    """

    repaired: list[tuple[int, str]] = []
    kept: list[tuple[int, str, str]] = []
    segs = plan.segments
    planned_prev_q = plan.initial.q
    prev_X_WB = plan.initial.X_WB
    actual_prev = {a: np.asarray(plan.initial.q[a], dtype=float) for a in ARMS}
    for k, seg in enumerate(segs):
        planned_q = {a: np.asarray(seg.q[a], dtype=float) for a in ARMS}
        # Arms that do not move in the plan stay where they actually are.
        q = {
            a: actual_prev[a].copy() if np.allclose(planned_q[a], planned_prev_q[a], atol=1e-9)
            else planned_q[a].copy()
            for a in ARMS
        }  # fmt: skip
        if seg.kind == "carry" and seg.path is None:
            for a in seg.holding():
                why = ""
                sols = _carry_goal_solutions(plan, seg, prev_X_WB, actual_prev[a], a)
                for q_c in sols[:max_trials]:
                    if float(np.max(np.abs(q_c - planned_q[a]))) <= max_jump_rad:
                        why = ""
                        break  # the plan's joints are on the branch already
                    trial = dict(q)
                    trial[a] = q_c
                    why = _branch_trial(segs, k, a, trial, collision_model, certify,
                                        collision_margin_m, stability_limit)  # fmt: skip
                    if not why:
                        q[a] = q_c
                        repaired.append((k, a))
                        break
                if why:
                    kept.append((k, a, why))
        changed = any(not np.allclose(q[a], planned_q[a], atol=1e-12) for a in ARMS)
        if changed:
            seg.q = q
            if seg.holding():
                seg.stability = _certificates(seg, certify)
        planned_prev_q = planned_q
        prev_X_WB = seg.X_WB
        actual_prev = {a: np.asarray(q[a], dtype=float) for a in ARMS}
    return BranchRepairs(repaired, kept)


def _carry_goal_solutions(plan: Plan, seg, X_WB_from, q_from, arm: str) -> list[np.ndarray]:
    """The IK solutions of ``arm``'s goal pose at the end of carry ``seg`` nearest first to
    where :func:`carry_arrival` predicts the arm ends, starting from joints ``q_from`` with
    the board at ``X_WB_from``."""
    inv = np.linalg.inv(np.asarray(plan.X_WBase[arm], dtype=float))
    X0 = inv @ np.asarray(X_WB_from, dtype=float) @ seg.grasp[arm].X_BG
    X1 = inv @ np.asarray(seg.X_WB, dtype=float) @ seg.grasp[arm].X_BG
    return branch_solutions(X1, carry_arrival(X0, X1, np.asarray(q_from, dtype=float)))


def posture_goal(plan: Plan, seg, prev) -> dict:
    """The joints {arm: (7,)} [rad] the QP's posture term aims a segment's motion at: for
    each holder of a carry, the IK solution of its goal pose nearest to where
    :func:`carry_arrival` predicts the arm ends (the plan's own solution may lie on
    another branch); otherwise the segment's joints."""
    q_to = {a: np.asarray(seg.q[a], dtype=float) for a in ARMS}
    if seg.kind != "carry":
        return q_to
    for a in seg.holding():
        sols = _carry_goal_solutions(plan, seg, prev.X_WB, prev.q[a], a)
        if sols:
            q_to[a] = sols[0]
    return q_to


def carry_arrival(
    X_BaseG_start: np.ndarray, X_BaseG_goal: np.ndarray, q_start: np.ndarray, steps: int = 40
) -> np.ndarray:
    """Where an arm's joints (7,) [rad] end when its TCP moves from X_BaseG_start (where
    q_start puts it) to X_BaseG_goal (arm base frame), predicted by damped least-squares
    differential IK (the QP's damping) along the straight path: the position linearly,
    the rotation about one fixed axis, the shorter way (as a carried board turns,
    :mod:`bimanual.systems.promp_source`), the joints clipped to their limits."""
    from scipy.spatial.transform import Rotation, Slerp

    from bimanual.core.panda import Q_MAX, Q_MIN

    R = Rotation.from_matrix(np.stack((X_BaseG_start[:3, :3], X_BaseG_goal[:3, :3])))
    slerp = Slerp([0.0, 1.0], R)
    s = np.linspace(0.0, 1.0, steps + 1)[1:]
    Rs = slerp(s).as_matrix()
    ps = (1.0 - s)[:, None] * X_BaseG_start[:3, 3] + s[:, None] * X_BaseG_goal[:3, 3]
    q = np.asarray(q_start, dtype=float).copy()
    damping = 1e-3 * np.eye(6)
    steps_at_goal = 10  # then at the goal until the error is below 1e-10
    for i in range(len(s) + steps_at_goal):
        j = min(i, len(s) - 1)
        X, J = kinematics.pose_and_jacobian(q)
        e = np.r_[Rotation.from_matrix(Rs[j] @ X[:3, :3].T).as_rotvec(), ps[j] - X[:3, 3]]
        if j == len(s) - 1 and np.abs(e).max() < 1e-10:
            break
        q = np.clip(q + J.T @ np.linalg.solve(J @ J.T + damping, e), Q_MIN, Q_MAX)
    return q


def branch_solutions(
    X_BaseG: np.ndarray, q_ref: np.ndarray, q7_span_rad: float = 0.6, num_q7: int = 13
) -> list[np.ndarray]:
    """IK solutions (7,) [rad] of the TCP pose X_BaseG (arm base frame) within the joint
    limits at q7 within ``q7_span_rad`` of q_ref's (``num_q7`` values, all four branches
    each), nearest to q_ref first (max norm)."""
    from bimanual.core.panda import Q_MAX, Q_MIN

    q_ref = np.asarray(q_ref, dtype=float)
    q7 = np.clip(q_ref[6] + np.linspace(-q7_span_rad, q7_span_rad, num_q7), Q_MIN[6], Q_MAX[6])
    sols = [
        np.asarray(kinematics.inverse_kinematics(X_BaseG, float(v), q_ref[0])).reshape(-1, 7)
        for v in np.unique(q7)
    ]
    S = np.concatenate(sols)
    ok = np.isfinite(S).all(axis=1) & (S >= Q_MIN).all(axis=1) & (S <= Q_MAX).all(axis=1)
    S = S[ok]
    order = np.argsort(np.abs(S - q_ref).max(axis=1), kind="stable")
    return [S[i] for i in order]


def _certificates(seg, certify) -> list[Certificate]:
    ops = list(seg.operations) if seg.kind == "operate" else []
    return [certify(seg, op) for op in ops] if ops else [certify(seg, None)]


def _branch_trial(segs, k, arm, q, collision_model, certify, margin, limit) -> str:
    """Why arm's joints q[arm] at segment k's end cannot replace the plan's (checked
    through the following segments in which it does not move), or ""."""
    planned_arm = np.asarray(segs[k].q[arm], dtype=float)
    j = k
    while j < len(segs):
        seg = segs[j]
        if j > k and not np.allclose(np.asarray(seg.q[arm], dtype=float), planned_arm, atol=1e-9):
            break
        if j > k and seg.kind == "carry":
            break  # the next carry re-plans the arm from here
        trial = dataclasses.replace(seg, q={**seg.q, arm: q[arm]})
        held = trial.holding()
        openings = tuple(float(collision_model.board_size[2]) if a in held else OPEN_OPENING_M
                         for a in ARMS)  # fmt: skip
        if collision_model.in_collision(trial.q["left"], trial.q["right"], trial.X_WB, held,
                                        openings, margin=margin):  # fmt: skip
            return f"segment {j}: the {arm} arm collides there"
        if held:
            for cert in _certificates(trial, certify):
                if not cert.u <= limit:
                    return f"segment {j}: the hold is not stable there (u = {cert.u:.3f})"
        j += 1
    return ""
