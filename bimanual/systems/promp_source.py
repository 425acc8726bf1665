"""Desired TCP poses, twists and tubes of both arms over a plan: the global stage.

Paths (computed once, on construction, for every segment and arm)
-----------------------------------------------------------------
- ``carry``: the board's origin follows the imitation path
  (:func:`bimanual.core.promp.imitation_path`, the ProMP re-targeted by dual quaternions,
  paper Sec. III-E) of the translation from the previous configuration's board pose to
  this segment's, and the board turns about its origin, about one fixed axis, the shorter
  way, at the imitation path's progress (:func:`board_samples`; a screw motion would swing
  a turning board's edges much wider), over the timeline's motion time, then rests. Each
  holding arm's TCP follows ``X_WG(t) = X_WB(t) X_BG``, its twist
  ``V_WG = [w_WB; v_WB + w_WB x (p_WG - p_WB)]``: the grasps' relative pose is fixed, so
  a two-arm carry is consistent (cooperative motion). The tube is the board's. Given
  the workcell's static boxes, the board's path is lifted by a bell-shaped vertical
  offset, the smallest multiple of ``lift_step_m`` with which it keeps
  ``board_clearance_m`` from the table and the obstacles (:func:`carry_lift`): the
  imitation path alone can sweep a tilting board through the obstacle.
- ``reach``: the free arm's TCP goes from its pose at the segment's start (forward
  kinematics of the previous configuration) back along its grasp's approach axis by
  ``approach_distance_m`` if it has just released the board, then along the middle part
  to the pre-grasp pose ``X_WG_grasp Trans(0, 0, -approach_distance_m)`` (offset back
  along z_G, the approach axis), then straight in to the grasp of the next (``grasp``)
  segment; the retreat and the approach take ``approach_s`` each (at most a quarter of
  the motion, longer where the joints need it), timed by the minimum-jerk profile. The
  middle part (``PathOptions.reach_path``) is the imitation path of the TCP's origin,
  the hand turning the way the arm's joints go between the plan's configurations
  (:func:`joint_turn`: a hand that turns by about pi, to a grasp of the other flip, has
  two ways, and the shorter one of a dual-quaternion path is a toss-up that can drive
  joint 7 into its limit), or, when the arm following that path from the plan's joint
  positions would run into a joint limit (:func:`follow_path`), the forward kinematics
  of its joints moving straight between the plan's configurations
  (:func:`joint_samples`). Given the workcell, the middle part detours by a bell-shaped
  offset along the board's normal (up or down, the smallest that works) until the open
  hand's collision spheres clear the board and the static boxes, and the arm the board,
  by ``board_clearance_m`` (:func:`reach_detour`): a hand going to another edge passes
  over or under the board instead of through it.
- a ``carry`` or ``reach`` with a joint ``path`` (:mod:`bimanual.core.plan`, made by
  the baselines that plan in joint space): each arm the path moves (:func:`path_arms`:
  a carry's holders, a reach's free arm) follows the forward kinematics of its joints,
  ``X_WG(t) = X_WBase FK(q(t))``, ``V_WG = J(q) qdot`` in the world frame
  (:func:`joint_path_samples`), with the floor tube, over the path's own duration (the
  timeline gives the motion exactly that, :class:`~bimanual.systems.grasp_planner.
  PlanTimeline`); no lift, detour, retreat, approach or imitation, and none of the
  warnings below (they are about the task-space paths). The QP controller tracks TCP
  twists, and its posture term (``posture_desired``, the path's own joints here) holds
  the arm's one-dimensional self-motion near the path's, so the joints follow the path
  up to the weak pull of that term against tracking (the QP's own collision rows still
  apply). In a two-arm carry both
  holders' paths are the plan's (a constrained planner keeps their TCPs at the grasps),
  and the cooperative constraint keeps the grasps' relative pose as in any carry.
- posture (``{arm}.posture_desired``): the joint reference of the QP's posture term
  (:class:`bimanual.core.qp.QPParams` ``k_posture``): along a carry or reach the joints
  moving straight from the previous configuration's to the segment's, with the
  minimum-jerk timing of the motion (:func:`posture_reference`), so that an arm tracking
  its TCP path arrives on the IK branch the plan has at the end; along a joint path the
  path's joints; otherwise the segment's joints.
- everything else is constant: a holding arm at ``X_WB X_BG`` of the segment's
  configuration, a free arm at the forward kinematics of its joint positions.

Timing (:func:`MakeProMPTrajectorySource`): each carry and reach without a joint path
gets at least the time that keeps its TCPs within the timeline's speed limits and its
joints, following the paths from the plan's joint positions by differential IK
(:func:`follow_path`), within ``max_joint_speed_scale`` of the Panda's velocity limits
(one with a joint path keeps the plan's timing). Along a carry the hold wrenches
balance the board's weight at its pose on the path (:func:`carry_hold_wrenches`, for the
GraspPlanner). What the paths cannot do as the plan wants is reported
(:meth:`ProMPTrajectorySource.warnings`): a carry whose board passes into an obstacle
even lifted, a retreat or pre-grasp pose out of reach, an arm that runs into a joint
limit following its path (the plan's next configuration on another IK branch), a motion
that would need more than ``max_motion_s``.

The demonstrations' TCP points down (``bimanual.core.demonstrations``), and the ProMP's
shape is expressed in the goal's frame. So the path of a frame F (the board B for a carry,
the TCP for a reach) is made for the frame A with F's origin and
``R_FA = R_WF_goal^T RotX(pi)`` fixed on F (z_A down at the goal, as the demonstrated
TCP's), and ``X_WF(t) = X_WA(t) R_FA^T``: the demonstrated lift then lifts in the world
whatever F's orientation, and the path still starts and ends exactly at F's poses.

Tubes come from the ProMP covariance (:class:`bimanual.core.promp.GlobalPath`, per world
axis); the ports carry the radius of the ball inside that box: the smallest rotational
and the smallest translational half-width. Straight and constant parts get the floors
``tube_floor_rad`` and ``tube_floor_m`` of the path options.

Each path is stored as samples (evaluating a ProMP costs milliseconds); the System
interpolates them linearly (positions, twists, tubes) and by normalised linear
interpolation of sign-continuous quaternions.

.. pydrake_system::

    name: ProMPTrajectorySource
    input_ports:
    - segment
    output_ports:
    - left.pose_desired
    - left.twist_desired
    - left.tube
    - right.pose_desired
    - right.twist_desired
    - right.tube
    - left.posture_desired
    - right.posture_desired

Ports:
    segment: (1,) the active segment's index (GraspPlanner's ``segment``).
    {arm}.pose_desired: (7,) [p_WG (3) [m], quaternion wxyz of R_WG (4)].
    {arm}.twist_desired: (6,) [w_WG (3) [rad/s], v_WG (3) [m/s]], world frame.
    {arm}.tube: (2,) [rotation radius [rad], position radius [m]].
    {arm}.posture_desired: (7,) the joint reference of the QP's posture term [rad]
        (:meth:`ProMPTrajectorySource.Posture`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import Context, LeafSystem

from ..core import kinematics, panda
from ..core.collision import Box, WorkcellCollisionModel
from ..core.plan import ARMS, Configuration, Plan
from ..core.promp import ProMP
from ..motion.paths import (  # noqa: F401 (re-exported: the paths are documented here)
    HAND_SPHERES,
    R_DEMO,
    PathFollowing,
    PathOptions,
    ReachJoints,
    SampledPath,
    _bell,
    _floor_tube,
    _offset_back,
    _quat_wxyz,
    _reach_ends,
    _reach_middle,
    _rotvec,
    _straight_s,
    board_clearance,
    board_samples,
    carry_lift,
    carry_samples,
    default_promp,
    effective_path_options,
    follow_path,
    hand_clearance,
    ik_near,
    imitation_samples,
    joint_path_samples,
    joint_path_velocity,
    joint_samples,
    joint_speed_ratio,
    joint_turn,
    posture_reference,
    reach_detour,
    reach_samples,
    rotation_angle,
    speed_ratio,
    straight_samples,
    with_offset,
)
from .grasp_planner import OPEN_OPENING_M, PlanTimeline, SegmentTiming, TimelineOptions


def _path_joints(seg, arm: str, t: float) -> np.ndarray:
    """An arm's joints (7,) [rad] on a segment's joint path at time t [s] from its start
    (the samples linearly interpolated, clamped to the ends)."""
    ts = np.asarray(seg.path["t"], dtype=float)
    q = np.asarray(seg.path[f"q_{arm}"], dtype=float).reshape(len(ts), 7)
    return np.array([np.interp(t + ts[0], ts, q[:, j]) for j in range(7)])


POSTURE_VELOCITY_HALF_WINDOW_S = 0.02
"""Half the window of the difference that gives the velocity of a posture reference
without a joint path (:meth:`ProMPTrajectorySource.PostureVelocity`) [s]."""


def path_arms(seg) -> tuple[str, ...]:
    """The arms a segment's joint path moves: a carry's holders, a reach's free arms."""
    if seg.kind == "carry":
        return seg.holding()
    return tuple(a for a in ARMS if seg.grasp[a] is None)


class ArmBoardClearance:
    """The reaching arm's smallest distance to the board along TCP poses (n, 4, 4) [m]: the
    arm's joint positions along them from :func:`follow_path` (from ``joints.q_start``),
    the collision model's ``{arm}_board`` distance with the other arm holding (the free
    arm's fingers open). A reach whose elbow sweeps the board would have the QP push the
    board, and with it the arm that holds it alone, out of the way."""

    def __init__(self, model: WorkcellCollisionModel, plan: Plan, timing, joints, seg):
        self._model = model
        self._arm = timing.arm
        self._other = "right" if timing.arm == "left" else "left"
        self._joints = joints
        self._q_other = np.asarray(seg.q[self._other], dtype=float)
        self._X_WB = np.asarray(seg.X_WB, dtype=float)
        self._held = seg.holding()
        self._fingers = tuple(
            OPEN_OPENING_M if a == self._arm else float(plan.task.board.size_m[2]) for a in ARMS
        )

    def __call__(self, X_WG: np.ndarray) -> np.ndarray:
        X_WG = np.asarray(X_WG, dtype=float).reshape(-1, 4, 4)
        path = SampledPath(np.arange(len(X_WG), dtype=float), X_WG, np.zeros((len(X_WG), 6)),
                           np.zeros((len(X_WG), 2)))  # fmt: skip
        q = follow_path(self._joints.X_WBase, self._joints.q_start, path, max_steps=40).q
        idx = np.round(np.linspace(0, len(X_WG) - 1, len(q))).astype(int)
        q_other = np.broadcast_to(self._q_other, q.shape)
        qs = (q, q_other) if self._arm == "left" else (q_other, q)
        d = self._model.min_distances(*qs, self._X_WB, self._held, self._fingers)
        d = d[f"{self._arm}_board"]
        out = np.full(len(X_WG), np.inf)
        out[idx] = d
        return out


# The System ----------------------------------------------------------------------------


def tcp_pose_W(plan: Plan, config: Configuration, arm: str) -> np.ndarray:
    """The arm's TCP pose in the world at ``config``: X_WB X_BG when it holds the board,
    else the forward kinematics of its joint positions."""
    g = config.grasp[arm]
    if g is not None:
        return config.X_WB @ g.X_BG
    return plan.X_WBase[arm] @ kinematics.forward_kinematics(config.q[arm])


def segment_paths(
    plan: Plan,
    timeline: PlanTimeline,
    timing: SegmentTiming,
    promp: ProMP,
    options: PathOptions,
    offset: np.ndarray | None = None,
) -> dict[str, SampledPath]:
    """Both arms' paths over one segment (module docstring), its motion lasting
    ``timing.motion_s``; ``offset`` (3,) [m] is a carry's lift (its z) or a reach's detour
    (:func:`with_offset`). A carry or reach with a joint path: the arms it moves
    (:func:`path_arms`) follow :func:`joint_path_samples` of it (its own timing; no
    offset), the others stand still."""
    k = timing.index
    seg = plan.segments[k]
    prev = timeline.configuration_before(k)
    here: dict[str, SampledPath] = {}
    if timing.kind in ("carry", "reach") and seg.path is not None:
        for arm in path_arms(seg):
            here[arm] = joint_path_samples(
                plan.X_WBase[arm], seg.path["t"], seg.path[f"q_{arm}"], options
            )
    elif timing.kind == "carry":
        X_BG = {a: seg.grasp[a].X_BG for a in seg.holding()}
        lift = 0.0 if offset is None else float(offset[2])
        here.update(carry_samples(promp, prev.X_WB, seg.X_WB, X_BG, timing.motion_s, options, lift))
    elif timing.kind == "reach":
        arm = timing.arm
        start, goal, retreat, approach = _reach_setup(plan, timeline, timing)
        here[arm] = reach_samples(
            promp,
            start,
            goal,
            timing.motion_s,
            options,
            retreat=retreat,
            approach=approach,
            detour_m=offset,
            joints=_reach_joints(plan, timeline, timing),
        )
    for arm in ARMS:
        if arm not in here:
            here[arm] = SampledPath.constant(tcp_pose_W(plan, seg, arm), _floor_tube(options))
    return here


def _reach_setup(plan: Plan, timeline: PlanTimeline, timing: SegmentTiming):
    """(start pose, goal pose, retreat, approach) of a reach segment's free arm."""
    k, arm = timing.index, timing.arm
    seg, prev = plan.segments[k], timeline.configuration_before(k)
    nxt = plan.segments[k + 1] if k + 1 < len(plan.segments) else None
    approach = nxt is not None and nxt.kind == "grasp" and nxt.grasp[arm] is not None
    goal = tcp_pose_W(plan, nxt if approach else seg, arm)
    released = k > 0 and timeline.segments[k - 1].kind == "release"
    retreat = released and timeline.segments[k - 1].arm == arm
    start = _released_grasp_pose(timeline, k - 1) if retreat else tcp_pose_W(plan, prev, arm)
    return start, goal, retreat, approach


def _reach_joints(plan: Plan, timeline: PlanTimeline, timing: SegmentTiming) -> ReachJoints:
    """The plan's joint positions of a reach's arm at its start and at its goal (the next
    grasp's when it approaches one, else the segment's)."""
    k, arm = timing.index, timing.arm
    nxt = plan.segments[k + 1] if k + 1 < len(plan.segments) else None
    approach = nxt is not None and nxt.kind == "grasp" and nxt.grasp[arm] is not None
    return ReachJoints(
        np.asarray(plan.X_WBase[arm], dtype=float),
        np.asarray(timeline.configuration_before(k).q[arm], dtype=float),
        np.asarray(plan.segments[k + 1 if approach else k].q[arm], dtype=float),
    )


class ProMPTrajectorySource(LeafSystem):
    """Both arms' desired TCP poses, twists and tubes over a plan (module docstring).

    Args:
        plan: the plan.
        timeline: its timeline (the GraspPlanner's).
        promp: the ProMP (default :func:`default_promp`).
        options: path options.
    """

    def __init__(
        self,
        plan: Plan,
        timeline: PlanTimeline,
        promp: ProMP | None = None,
        options: PathOptions | None = None,
        offsets: Mapping[int, np.ndarray] | None = None,
        warnings: list[str] | None = None,
        reach_paths: Mapping[int, tuple[str, float]] | None = None,
    ):
        super().__init__()
        if timeline.plan is not plan:
            raise ValueError("the timeline belongs to another plan")
        self._plan = plan
        self._timeline = timeline
        self._options = options = options or PathOptions()
        self._warnings = list(warnings or [])
        self._carry_wrenches: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._reach_paths = dict(reach_paths or {})
        self._offsets = {
            int(k): np.asarray(v, dtype=float).reshape(3) for k, v in (offsets or {}).items()
        }
        promp = promp or default_promp()
        self._paths = self._make_paths(promp)
        self._segment_port = self.DeclareVectorInputPort("segment", 1)
        deps = {self.time_ticket(), self._segment_port.ticket()}
        self._memo: tuple | None = None
        for arm in ARMS:
            for name, size, slot in (
                ("pose_desired", 7, 0),
                ("twist_desired", 6, 1),
                ("tube", 2, 2),
            ):
                self.DeclareVectorOutputPort(
                    f"{arm}.{name}",
                    size,
                    lambda context, output, arm=arm, slot=slot: output.SetFromVector(
                        self._evaluate(context, arm)[slot]
                    ),
                    prerequisites_of_calc=deps,
                )
            self.DeclareVectorOutputPort(
                f"{arm}.posture_desired",
                panda.NUM_JOINTS,
                lambda context, output, arm=arm: output.SetFromVector(
                    self.Posture(context.get_time(), self._segment(context), arm)
                ),
                prerequisites_of_calc=deps,
            )
            self.DeclareVectorOutputPort(
                f"{arm}.posture_velocity_desired",
                panda.NUM_JOINTS,
                lambda context, output, arm=arm: output.SetFromVector(
                    self.PostureVelocity(context.get_time(), self._segment(context), arm)
                ),
                prerequisites_of_calc=deps,
            )

    def _make_paths(self, promp: ProMP) -> list[dict[str, SampledPath]]:
        tl = self._timeline
        out = []
        for timing in tl.segments:
            options = self._options
            if timing.index in self._reach_paths:
                mode, straight_s = self._reach_paths[timing.index]
                options = dataclasses.replace(options, reach_path=mode, approach_s=straight_s)
            out.append(
                segment_paths(
                    self._plan, tl, timing, promp, options, self._offsets.get(timing.index)
                )
            )
        return out

    # Accessors --------------------------------------------------------------------------

    def path(self, segment: int, arm: str) -> SampledPath:
        """The stored path of ``arm`` over segment ``segment`` (time from its start)."""
        return self._paths[segment][arm]

    def get_segment_input_port(self):
        return self._segment_port

    def timeline(self) -> PlanTimeline:
        return self._timeline

    def offsets(self) -> dict[int, np.ndarray]:
        """Per segment, the offset (3,) [m] of its path's bell-shaped detour: a carry's
        lift (along z) or a reach's detour (segments not listed have none)."""
        return {k: v.copy() for k, v in self._offsets.items()}

    def CarryWrenches(self) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """Per carry segment, the hold wrenches along its path (:func:`carry_hold_wrenches`:
        times from the segment's start (n,) [s], w_G (n, 2, 6)), for the GraspPlanner;
        empty unless made by :func:`MakeProMPTrajectorySource`."""
        return dict(self._carry_wrenches)

    def warnings(self) -> list[str]:
        """What the paths cannot do as the plan wants (:func:`MakeProMPTrajectorySource`):
        one sentence each, naming the segment."""
        return list(self._warnings)

    def SpeedRatios(self) -> dict[int, float]:
        """Per carry or reach segment, :func:`speed_ratio` of its paths (above 1: the
        motion is too fast for the timeline's limits)."""
        o = self._timeline.options
        return {
            t.index: speed_ratio(self._paths[t.index], o)
            for t in self._timeline.segments
            if t.kind in ("carry", "reach")
        }

    def Evaluate(self, t: float, segment: int, arm: str):
        """(pose (7,), twist (6,), tube (2,)) of ``arm`` at time t [s] in ``segment``."""
        timing = self._timeline.segments[segment]
        return self._paths[segment][arm].evaluate(t - timing.start_s)

    def Posture(self, t: float, segment: int, arm: str) -> np.ndarray:
        """The joint reference (7,) [rad] of ``arm`` for the QP's posture term at time t
        [s] in ``segment``: along a carry or reach without a joint path, the joints moving
        straight from the previous configuration's to the segment's over the motion time
        (:func:`posture_reference`); along a joint path, the path's joints; otherwise
        the segment's joint positions."""
        timing = self._timeline.segments[segment]
        seg = self._plan.segments[segment]
        if seg.path is not None and arm in path_arms(seg):
            return _path_joints(seg, arm, t - timing.start_s)
        if timing.kind in ("carry", "reach") and timing.motion_s > 0.0:
            prev = self._timeline.configuration_before(segment)
            tau = (t - timing.start_s) / timing.motion_s
            return posture_reference(prev.q, seg.q, tau)[arm]
        return np.asarray(seg.q[arm], dtype=float)

    def PostureVelocity(self, t: float, segment: int, arm: str) -> np.ndarray:
        """The velocity (7,) [rad/s] of :meth:`Posture` at time t [s] in ``segment``, the
        posture term's feed-forward (:class:`bimanual.core.qp.BimanualQP`'s
        ``qdot_posture``) of a free arm: along a joint path :func:`joint_path_velocity`
        (the twist's too), else a central difference over
        +-:data:`POSTURE_VELOCITY_HALF_WINDOW_S`, cut to the segment; zero where the
        reference stands still and for an arm that holds the board.

        A free arm's self-motion is the posture term's alone, and without the reference's
        velocity it lags a moving reference by (its speed) / k_pg: on cutting 2's first
        reach 0.3 rad, then 2 rad past a near-singular wrist, the TCP 38 mm off its path
        and the hand 10 mm off its grasp; with it, within 2 mm and 0.05 rad. The holders
        of a carry are tied by the cooperative constraint, and there the feed-forward
        made them fight (drilling 3: a gripper at 1.17 of its box; combined 3: 1.23;
        without it in carries 0.975), so they keep the pull toward the reference."""
        timing = self._timeline.segments[segment]
        seg = self._plan.segments[segment]
        moves = (seg.path is not None and arm in path_arms(seg)) or (
            timing.kind in ("carry", "reach") and timing.motion_s > 0.0
        )
        if not moves or seg.grasp[arm] is not None:
            return np.zeros(panda.NUM_JOINTS)
        if seg.path is not None and arm in path_arms(seg):
            ts = np.asarray(seg.path["t"], dtype=float)
            tau = t - timing.start_s + ts[0]
            if not ts[0] <= tau <= ts[-1]:
                return np.zeros(panda.NUM_JOINTS)
            return joint_path_velocity(ts, seg.path[f"q_{arm}"], np.array([tau]))[0]
        h = POSTURE_VELOCITY_HALF_WINDOW_S
        a, b = max(t - h, timing.start_s), min(t + h, timing.end_s)
        if b <= a:
            return np.zeros(panda.NUM_JOINTS)
        return (self.Posture(b, segment, arm) - self.Posture(a, segment, arm)) / (b - a)

    def _segment(self, context: Context) -> int:
        k = int(round(self._segment_port.Eval(context)[0]))
        return min(max(k, 0), len(self._paths) - 1)

    def _evaluate(self, context: Context, arm: str):
        t = context.get_time()
        k = self._segment(context)
        key = (t, k)
        if self._memo is None or self._memo[0] != key:
            self._memo = (key, {a: self.Evaluate(t, k, a) for a in ARMS})
        return self._memo[1][arm]


def MakeProMPTrajectorySource(
    plan: Plan,
    timeline_options: TimelineOptions | None = None,
    options: PathOptions | None = None,
    promp: ProMP | None = None,
    collision_model: WorkcellCollisionModel | None = None,
    tolerance: float = 0.02,
) -> tuple[PlanTimeline, ProMPTrajectorySource]:
    """The plan's timeline and trajectory source, every carry clear of the static boxes
    and every carry and reach slow enough.

    With a ``collision_model``, each carry's board path is lifted (:func:`carry_lift`)
    until the board clears the model's static boxes by ``options.board_clearance_m``, and
    each reach's imitation part detours along the board's normal (:func:`reach_detour`)
    until the open hand clears the board and the static boxes by as much.

    A motion whose paths exceed the timeline's TCP speed or angular speed limits
    (:func:`speed_ratio` above 1) gets the shortest motion time, to ``tolerance``
    (relative), at which they do not: the peak speeds fall monotonically with the motion
    time (the imitation path and a carry's lift are timed by phase, so a carry's speeds
    scale exactly with 1 / time and its time is found in one step; in a reach the
    straight retreat and approach take a quarter of the motion, at most ``approach_s``,
    which is raised if needed so that they keep to the speed limit by themselves), so a
    growing bracket and bisection find it, building only that segment's paths.

    A carry or reach with a joint path is left as the plan has it: no lift or detour, its
    motion the path's duration (:class:`PlanTimeline`), no warnings.
    """
    timeline_options = timeline_options or TimelineOptions()
    options = effective_path_options(options or PathOptions(), timeline_options)
    promp = promp or default_promp()
    timeline = PlanTimeline(plan, timeline_options)
    offsets: dict[int, np.ndarray] = {}
    warnings: list[str] = []
    reach_paths: dict[int, str] = {}
    straight_s: dict[int, float] = {}

    for timing in timeline.segments:
        if timing.kind not in ("carry", "reach"):
            continue
        k = timing.index
        if plan.segments[k].path is not None:
            continue  # the plan's joint path: no lift, detour or imitation, no warnings
        motion = segment_motion(plan, timeline, timing, promp, options, collision_model)
        if motion.offset is not None:
            offsets[k] = motion.offset
        if motion.reach_path is not None:
            reach_paths[k] = motion.reach_path
            straight_s[k] = _straight_motion_s(plan, timeline, timing, options, timeline_options)
        warnings += motion.warnings

    def options_of(k: int) -> PathOptions:
        if k in reach_paths:
            return dataclasses.replace(options, reach_path=reach_paths[k], approach_s=straight_s[k])
        return options

    motion_s: dict[int, float] = {}
    for timing in timeline.segments:
        if timing.kind not in ("carry", "reach") or plan.segments[timing.index].path is not None:
            continue  # a joint path keeps the plan's timing (PlanTimeline)
        k = timing.index
        T, warning = motion_time(plan, timeline, timing, promp, options_of(k), offsets.get(k),
                                 timeline_options, tolerance)  # fmt: skip
        if warning:
            warnings.append(warning)
        if T > timing.motion_s:
            motion_s[k] = T
    if motion_s:
        timeline = PlanTimeline(plan, timeline_options, motion_s)
    source = ProMPTrajectorySource(
        plan,
        timeline,
        promp,
        options,
        offsets,
        reach_paths={k: (reach_paths[k], straight_s[k]) for k in reach_paths},
    )
    for timing in timeline.segments:
        if timing.kind in ("carry", "reach") and plan.segments[timing.index].path is None:
            paths = {a: source.path(timing.index, a) for a in ARMS}
            warnings += limit_warnings(plan, timeline, timing, paths)
    source._warnings = warnings
    source._carry_wrenches = {
        t.index: carry_hold_wrenches(plan, timeline, t, source._paths[t.index])
        for t in timeline.segments
        if t.kind == "carry"
    }
    return timeline, source


@dataclass(frozen=True)
class SegmentMotion:
    """How a carry or reach segment's paths are made (:func:`segment_motion`).

    Attributes:
        offset: the bell-shaped offset (3,) [m] of its path (a carry's lift along z, a
            reach's detour), or None.
        reach_path: a reach's middle part, ``"imitation"`` or ``"joint"``; None for a carry.
        warnings: what its paths cannot do as the plan wants, one sentence each.
    """

    offset: np.ndarray | None
    reach_path: str | None
    warnings: list[str]


def segment_motion(
    plan: Plan,
    timeline: PlanTimeline,
    timing: SegmentTiming,
    promp: ProMP,
    options: PathOptions,
    collision_model: WorkcellCollisionModel | None,
) -> SegmentMotion:
    """The lift or detour and the reach mode of one carry or reach segment, and the
    warnings about its path that do not depend on its timing (the module docstring; the
    same decisions as :func:`MakeProMPTrajectorySource`, which calls this per segment).

    A carry is lifted (:func:`carry_lift`) until its board clears the static boxes by
    ``options.board_clearance_m`` (warnings: :func:`carry_warnings`). A reach in ``"auto"``
    mode takes the imitation path unless its arm, following it from the plan's joint
    positions (:func:`follow_path`), runs into a joint limit, else the joint path; its
    middle part detours along the board's normal (:func:`reach_detour`) until the open
    hand and the arm clear the board and the static boxes (warnings: :func:`reach_warnings`).
    Without a collision model there are no lifts, detours or warnings."""
    k = timing.index
    seg, prev = plan.segments[k], timeline.configuration_before(k)
    boxes = [] if collision_model is None else list(collision_model.boxes)
    if timing.kind == "carry":
        if collision_model is None:
            return SegmentMotion(None, None, [])
        size = collision_model.board_size
        lift = carry_lift(promp, prev.X_WB, seg.X_WB, size, boxes, options)
        warnings = carry_warnings(k, promp, prev.X_WB, seg.X_WB, lift, size, boxes, options)
        return SegmentMotion(np.array([0.0, 0.0, lift]) if lift > 0.0 else None, None, warnings)
    if timing.kind != "reach":
        raise ValueError(f"segment {k} is a {timing.kind}, not a carry or a reach")

    def detour_for(opts: PathOptions) -> np.ndarray | None:
        if collision_model is None:
            return None
        board = Box("board", collision_model.board_size, seg.X_WB)
        start, goal, retreat, approach = _reach_setup(plan, timeline, timing)
        joints = _reach_joints(plan, timeline, timing)
        return reach_detour(
            promp,
            start,
            goal,
            [board, *boxes],
            seg.X_WB[:3, 2],
            opts,
            retreat=retreat,
            approach=approach,
            joints=joints,
            arm_clearance=ArmBoardClearance(collision_model, plan, timing, joints, seg),
        )

    mode = options.reach_path
    opts = dataclasses.replace(options, reach_path="imitation" if mode == "auto" else mode)
    detour = detour_for(opts)
    if mode == "auto":  # the imitation path, unless the arm cannot follow it
        arm = timing.arm
        path = segment_paths(plan, timeline, timing, promp, opts, detour)[arm]
        if follow_path(plan.X_WBase[arm], prev.q[arm], path).limit_hit is not None:
            opts = dataclasses.replace(options, reach_path="joint")
            detour = detour_for(opts)
    warnings = [] if collision_model is None else reach_warnings(plan, timeline, timing, opts)
    offset = detour if detour is not None and np.any(detour) else None
    return SegmentMotion(offset, opts.reach_path, warnings)


def moving_arms(plan: Plan, timing: SegmentTiming) -> tuple[str, ...]:
    """The arms whose TCPs move in a segment: a carry's holders, a reach's arm."""
    if timing.kind == "carry":
        return plan.segments[timing.index].holding()
    if timing.kind == "reach":
        return (timing.arm,)
    return ()


def limit_warnings(
    plan: Plan,
    timeline: PlanTimeline,
    timing: SegmentTiming,
    paths: Mapping[str, SampledPath],
) -> list[str]:
    """A sentence for each moving arm of a carry or reach that, following its path from
    the plan's joint positions (:func:`follow_path`), runs into a joint limit."""
    start = timeline.configuration_before(timing.index)
    out = []
    for arm in moving_arms(plan, timing):
        path = paths[arm]
        hit = follow_path(plan.X_WBase[arm], start.q[arm], path, clamp=True).limit_hit
        if hit is not None:
            out.append(
                f"segment {timing.index} ({timing.kind}): following its path from the "
                f"plan's joint positions, the {arm} arm runs into the limit of joint "
                f"{hit[1] + 1} at {100 * hit[0] / path.duration_s:.0f}% of the motion (no "
                "continuous motion of its joints goes along the path from there: the "
                "plan's next configuration is on another IK branch, or out of reach)"
            )
    return out


def motion_time(
    plan: Plan,
    timeline: PlanTimeline,
    timing: SegmentTiming,
    promp: ProMP,
    options: PathOptions,
    offset: np.ndarray | None,
    timeline_options: TimelineOptions,
    tolerance: float = 0.02,
) -> tuple[float, str | None]:
    """The motion time [s] of a carry or reach (:func:`MakeProMPTrajectorySource`: the
    shortest, to ``tolerance``, that keeps its paths within the TCP speed limits and its
    joints within the joint speed limits; at most ``max_motion_s``), and a warning when
    even that is too fast (else None). ``options``: the segment's path options (its reach
    mode and straight time)."""
    longest = timeline_options.max_motion_s
    k = timing.index

    def paths_at(T: float) -> dict[str, SampledPath]:
        at = dataclasses.replace(timing, motion_s=T)
        return segment_paths(plan, timeline, at, promp, options, offset)

    def ratio(T: float) -> float:
        return speed_ratio(paths_at(T), timeline_options)

    # The TCP speed limits.
    T = lo = timing.motion_s
    r = ratio(lo)
    if r > 1.0 and timing.kind == "carry":  # timed by phase: speeds exactly ~ 1 / time
        T = lo * r * (1.0 + 1e-6)
    elif r > 1.0:
        hi = lo * r * (1.0 + tolerance)
        while ratio(hi) > 1.0 and hi < longest:
            lo, hi = hi, 1.5 * hi
        while hi > lo * (1.0 + tolerance) and hi < longest:
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if ratio(mid) > 1.0 else (lo, mid)
        T = hi
    # The joint speeds (about ~ 1 / time: a few rescalings).
    start = timeline.configuration_before(k)
    moving = moving_arms(plan, timing)
    for _ in range(2 if timing.kind == "reach" else 1):
        if T >= longest:
            break
        paths = {a: p for a, p in paths_at(T).items() if a in moving}
        rj = joint_speed_ratio(paths, start.q, plan.X_WBase, timeline_options)
        if rj <= 1.0:
            break
        T *= rj * (1.0 + tolerance)
    if T >= longest:
        return longest, (
            f"segment {k} ({timing.kind}): its motion would need more than "
            f"{longest:.0f} s to keep within the TCP and joint speed limits; it gets "
            f"{longest:.0f} s"
        )
    return T, None


def _straight_motion_s(
    plan: Plan,
    timeline: PlanTimeline,
    timing: SegmentTiming,
    options: PathOptions,
    timeline_options: TimelineOptions,
) -> float:
    """The time of a reach's straight retreat and approach [s]: ``options.approach_s``, or
    more where the joints following them (:func:`follow_path`, the retreat from the plan's
    joint positions at the start, the approach backwards from those at the goal) would
    exceed the joint speed limit."""
    start, goal, retreat, approach = _reach_setup(plan, timeline, timing)
    X_a, X_b = _reach_ends(start, goal, options, retreat, approach)
    joints = _reach_joints(plan, timeline, timing)
    T = options.approach_s
    parts = {}
    if retreat:
        parts["retreat"] = (straight_samples(start, X_a, T, options), joints.q_start)
    if approach:
        parts["approach"] = (straight_samples(goal, X_b, T, options), joints.q_goal)
    paths = {name: path for name, (path, _) in parts.items()}
    q = {name: q for name, (_, q) in parts.items()}
    X_WBase = dict.fromkeys(parts, joints.X_WBase)
    r = joint_speed_ratio(paths, q, X_WBase, timeline_options)
    return min(T * max(1.0, r * (1.0 + 1e-3)), max(T, 0.25 * timeline_options.max_motion_s))


def carry_hold_wrenches(
    plan: Plan, timeline: PlanTimeline, timing: SegmentTiming, paths: Mapping[str, SampledPath]
) -> tuple[np.ndarray, np.ndarray]:
    """The hold wrenches that balance the board's weight along a carry: at each sample of
    its path, :func:`bimanual.systems.grasp_planner.box_weighted_hold_wrenches` (scaled
    by the plan's wrench box) for the board's pose then.

    Returns:
        t: (n,) sample times from the segment's start [s]; w: (n, 2, 6) w_G per plan arm
        [N m, N] (zero for an arm that does not hold).
    """
    from .grasp_planner import box_weighted_hold_wrenches

    seg = plan.segments[timing.index]
    arms = seg.holding()
    X_BG = np.stack([np.asarray(seg.grasp[a].X_BG, dtype=float) for a in arms])
    path = paths[arms[0]]
    X_WB = path.X @ np.linalg.inv(X_BG[0])
    scale = 0.5 * (np.asarray(plan.w_max, dtype=float) - np.asarray(plan.w_min, dtype=float))
    w_k = box_weighted_hold_wrenches(X_WB, X_BG, float(plan.task.board.mass_kg), scale)
    w = np.zeros((len(path.t), len(ARMS), 6))
    for i, a in enumerate(arms):
        w[:, ARMS.index(a)] = w_k[:, i]
    return path.t.copy(), w


def carry_warnings(
    k: int,
    promp: ProMP,
    X_WB_start: np.ndarray,
    X_WB_goal: np.ndarray,
    lift_m: float,
    board_size: np.ndarray,
    boxes,
    options: PathOptions,
) -> list[str]:
    """A sentence for each static box that carry segment k's board path (lifted by
    ``lift_m``) passes into."""
    path = board_samples(promp, X_WB_start, X_WB_goal, 1.0, options, lift_m)
    out = []
    for box in boxes:
        d = board_clearance(path.X, board_size, [box])
        i = int(np.argmin(d))
        if d[i] < 0.0:
            out.append(
                f"segment {k} (carry): the board's path passes {-1e3 * d[i]:.1f} mm into the "
                f"{box.name} at {100 * path.t[i]:.0f}% of the motion (lifted by {lift_m:.2f} m; "
                f"the plan's end poses are {1e3 * d[0]:.1f} and {1e3 * d[-1]:.1f} mm from it)"
            )
    return out


def reach_warnings(
    plan: Plan, timeline: PlanTimeline, timing: SegmentTiming, options: PathOptions
) -> list[str]:
    """A sentence for a reach's retreat or pre-grasp pose that its arm cannot reach (no
    IK solution within the joint limits)."""
    start, goal, retreat, approach = _reach_setup(plan, timeline, timing)
    X_a, X_b = _reach_ends(start, goal, options, retreat, approach)
    joints = _reach_joints(plan, timeline, timing)
    T_inv = np.linalg.inv(joints.X_WBase)
    out = []
    d = 1e3 * options.approach_distance_m
    for use, X, q_ref, what in (
        (retreat, X_a, joints.q_start, f"retreat {d:.0f} mm back from its released grasp"),
        (approach, X_b, joints.q_goal, f"pre-grasp pose {d:.0f} mm before its next grasp"),
    ):
        if use and not bool(kinematics.best_ik(T_inv @ X, q_ref=q_ref)[1]):
            out.append(
                f"segment {timing.index} (reach): the {timing.arm} arm cannot reach its "
                f"{what} (no IK solution; at the plan's joint positions its smallest "
                f"singular value is {float(kinematics.min_singular_value(q_ref)):.3f})"
            )
    return out


def _released_grasp_pose(timeline: PlanTimeline, release_k: int) -> np.ndarray:
    """X_WB X_BG of the grasp that release segment ``release_k`` lets go of."""
    before = timeline.configuration_before(release_k)
    arm = timeline.segments[release_k].arm
    return before.X_WB @ before.grasp[arm].X_BG
