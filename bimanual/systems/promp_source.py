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
import functools
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.framework import Context, LeafSystem
from scipy.spatial.transform import Rotation

from ..core import kinematics, panda
from ..core.collision import (
    Box,
    WorkcellCollisionModel,
    box_box_signed_distance,
    sphere_box_signed_distance,
)
from ..core.demonstrations import minimum_jerk, synthetic_demonstrations
from ..core.plan import ARMS, Configuration, Plan
from ..core.promp import GlobalPathOptions, ProMP, imitation_path
from .grasp_planner import OPEN_OPENING_M, PlanTimeline, SegmentTiming, TimelineOptions

R_DEMO = np.diag([1.0, -1.0, -1.0])
"""RotX(pi): the demonstrated TCP orientation the paths are made for (z down)."""


@functools.lru_cache(maxsize=1)
def default_promp() -> ProMP:
    """The ProMP fitted to the project's ten synthetic demonstrations (default seed)."""
    return ProMP.fit(synthetic_demonstrations())


@dataclass(frozen=True)
class PathOptions:
    """Options of the paths (module docstring).

    Attributes:
        global_path: options of the imitation paths; the default scales the demonstrated
            shape with the distance moved (``shape_scaling="distance"``), so a short
            carry gets a proportionally small lift.
        approach_distance_m: pre-grasp offset back along z_G [m].
        approach_s: time of the retreat and of the approach [s].
        samples_per_s: stored samples per second of an imitation path (at least 101).
        board_clearance_m: clearance between a carried board and the static boxes (table,
            obstacles) that a carry's path keeps, lifting the board if needed [m].
        max_lift_m: largest such lift [m].
        max_detour_m: largest detour of a reach, along the board's normal, with which the
            open hand keeps ``board_clearance_m`` from the board and the static boxes [m].
        lift_step_m: the lifts and detours tried are multiples of this [m].
        reach_path: the middle part of a reach (between the retreat and the approach):
            ``"imitation"``, the TCP follows the imitation path (module docstring);
            ``"joint"``, the arm's joints move straight between the plan's joint positions
            (their IK solutions at the retreat and the pre-grasp pose nearest to them),
            which an arm can always follow within its joint limits; ``"auto"``, the
            imitation path unless the arm, following it from the plan's joint positions
            (:func:`follow_path`), runs into a joint limit.
    """

    global_path: GlobalPathOptions = field(
        default_factory=lambda: GlobalPathOptions(shape_scaling="distance")
    )
    approach_distance_m: float = 0.08
    approach_s: float = 0.6
    samples_per_s: float = 50.0
    board_clearance_m: float = 0.02
    max_lift_m: float = 0.2
    max_detour_m: float = 0.3
    lift_step_m: float = 0.01
    reach_path: str = "auto"

    def __post_init__(self) -> None:
        if self.reach_path not in ("auto", "imitation", "joint"):
            raise ValueError(
                f"reach_path must be 'auto', 'imitation' or 'joint', got {self.reach_path!r}"
            )
        if not (self.approach_distance_m >= 0.0 and self.approach_s > 0.0):
            raise ValueError("approach_distance_m must be >= 0 and approach_s > 0")
        if not (
            self.board_clearance_m >= 0.0 and self.max_lift_m >= 0.0 and self.max_detour_m >= 0
        ):
            raise ValueError("board_clearance_m, max_lift_m and max_detour_m must be >= 0")
        if not self.lift_step_m > 0.0:
            raise ValueError("lift_step_m must be positive")
        if not self.samples_per_s > 0.0:
            raise ValueError("samples_per_s must be positive")


# Sampled paths ---------------------------------------------------------------------------


def _quat_wxyz(R: np.ndarray) -> np.ndarray:
    """Sign-continuous unit quaternions (n, 4) wxyz of rotations (n, 3, 3), w >= 0 first."""
    q = Rotation.from_matrix(R).as_quat(scalar_first=True)
    if q[0, 0] < 0.0:
        q[0] = -q[0]
    for i in range(1, len(q)):
        if q[i] @ q[i - 1] < 0.0:
            q[i] = -q[i]
    return q


@dataclass(frozen=True)
class SampledPath:
    """A TCP (or board) path as samples, linearly interpolated in time.

    Attributes:
        t: sample times (n,) [s], increasing, from 0.
        X: poses (n, 4, 4).
        V: spatial velocities (n, 6) [w; v] [rad/s, m/s], world frame.
        tube: (n, 2) [rotation radius [rad], position radius [m]].
    """

    t: np.ndarray
    X: np.ndarray
    V: np.ndarray
    tube: np.ndarray
    quat: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "quat", _quat_wxyz(self.X[:, :3, :3]))

    @classmethod
    def constant(cls, X: np.ndarray, tube: np.ndarray) -> SampledPath:
        X = np.asarray(X, dtype=float)
        return cls(np.array([0.0, 1.0]), np.stack([X, X]), np.zeros((2, 6)), np.stack([tube] * 2))

    @property
    def duration_s(self) -> float:
        return float(self.t[-1])

    def then(self, other: SampledPath) -> SampledPath:
        """This path followed by ``other`` (shifted to start at this one's end)."""
        return SampledPath(
            np.r_[self.t, self.t[-1] + other.t[1:]],
            np.concatenate([self.X, other.X[1:]]),
            np.concatenate([self.V, other.V[1:]]),
            np.concatenate([self.tube, other.tube[1:]]),
        )

    def evaluate(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(pose (7,) [p; quat wxyz], twist (6,), tube (2,)) at time t [s] (clamped)."""
        n = len(self.t)
        i = int(np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, n - 2))
        dt = self.t[i + 1] - self.t[i]
        a = float(np.clip((t - self.t[i]) / dt, 0.0, 1.0)) if dt > 0 else 0.0
        p = (1.0 - a) * self.X[i, :3, 3] + a * self.X[i + 1, :3, 3]
        q = (1.0 - a) * self.quat[i] + a * self.quat[i + 1]
        q = q / np.linalg.norm(q)
        V = (1.0 - a) * self.V[i] + a * self.V[i + 1]
        tube = (1.0 - a) * self.tube[i] + a * self.tube[i + 1]
        if t > self.t[-1]:  # at rest after the end
            V = np.zeros(6)
        return np.r_[p, q], V, tube


def _floor_tube(options: PathOptions) -> np.ndarray:
    o = options.global_path
    return np.array([o.tube_floor_rad, o.tube_floor_m])


def imitation_samples(
    promp: ProMP,
    X_WF_start: np.ndarray,
    X_WF_goal: np.ndarray,
    duration_s: float,
    options: PathOptions,
    turn: float | None = None,
) -> SampledPath:
    """The imitation path of a frame F from X_WF_start to X_WF_goal (module docstring:
    made for the frame A, z down at the goal, fixed on F).

    With ``turn`` [rad] the rotation is made apart from the translation: F's origin follows
    the imitation path of the pure translation (F at its goal orientation at both ends),
    and F turns about the fixed axis u of ``R_start^T R_goal`` (angle theta in [0, pi]) by
    the signed angle ``turn`` (theta, or theta - 2 pi: the other way round), at the
    imitation path's own progress minimum_jerk(z(t)) (:func:`joint_turn` picks the way).
    A dual-quaternion path always takes the shorter way, which for a hand that turns by
    about pi (a grasp of the other flip) is a toss-up and may drive the wrist into its
    joint limit.
    """
    R_FA = X_WF_goal[:3, :3].T @ R_DEMO
    X_FA = np.eye(4)
    X_FA[:3, :3] = R_FA
    n = max(101, int(np.ceil(options.samples_per_s * duration_s)) + 1)
    X_start = X_WF_start
    if turn is not None:
        X_start = X_WF_goal.copy()
        X_start[:3, 3] = X_WF_start[:3, 3]
    path = imitation_path(
        promp, X_start @ X_FA, X_WF_goal @ X_FA, duration_s, n, options.global_path
    )
    X_WF = path.X_WG @ np.linalg.inv(X_FA)
    V = path.V_WG.copy()
    if turn is not None:
        R0 = X_WF_start[:3, :3]
        rel = Rotation.from_matrix(R0.T @ X_WF_goal[:3, :3]).as_rotvec()
        theta = float(np.linalg.norm(rel))
        if theta > 1e-9:
            u = rel / theta
            z, zdot = path.phase(path.t)
            m = minimum_jerk(z)
            mdot = 30.0 * z**2 * (1.0 - z) ** 2 * zdot
            X_WF[:, :3, :3] = R0 @ Rotation.from_rotvec(np.outer(float(turn) * m, u)).as_matrix()
            V[:, :3] = np.outer(float(turn) * mdot, R0 @ u)
        else:
            X_WF[:, :3, :3] = R0
            V[:, :3] = 0.0
    # The ends exactly (the dual-quaternion round trip is exact to ~1e-16).
    X_WF[0], X_WF[-1] = X_WF_start, X_WF_goal
    tube = np.column_stack([path.tube[:, :3].min(axis=1), path.tube[:, 3:].min(axis=1)])
    return SampledPath(path.t.copy(), X_WF, V, tube)


def rotation_angle(R: np.ndarray) -> float:
    """The angle [rad] in [0, pi] of a rotation (3, 3)."""
    return float(np.linalg.norm(Rotation.from_matrix(R).as_rotvec()))


def joint_turn(
    X_WBase: np.ndarray,
    q_start: np.ndarray,
    q_goal: np.ndarray,
    R_start: np.ndarray,
    R_goal: np.ndarray,
    n: int = 64,
) -> float:
    """The signed angle [rad] by which an arm's TCP turns from R_start to R_goal when its
    joints move straight from q_start to q_goal: of the two ways about the axis u of
    ``R_start^T R_goal`` (theta in [0, pi], or theta - 2 pi), the one nearer to the TCP's
    rotation about u summed along the joint path (the way the arm can turn within its
    joint limits; :func:`imitation_samples`).

    Args:
        X_WBase: the arm's base pose (4, 4).
        q_start, q_goal: joint positions (7,) [rad].
        R_start, R_goal: the TCP's rotations (3, 3) in the world at the ends of the path.
        n: samples of the joint path.
    """
    rel = Rotation.from_matrix(R_start.T @ R_goal).as_rotvec()
    theta = float(np.linalg.norm(rel))
    if theta < 1e-9:
        return 0.0
    u_W = R_start @ (rel / theta)
    s = np.linspace(0.0, 1.0, n)[:, None]
    q = (1.0 - s) * np.asarray(q_start, dtype=float) + s * np.asarray(q_goal, dtype=float)
    R = X_WBase[:3, :3] @ kinematics.forward_kinematics(q)[:, :3, :3]
    # The rotation increments in the world frame, projected onto u (in the world: the
    # fixed axis of the turn).
    steps = Rotation.from_matrix(np.einsum("nij,nkj->nik", R[1:], R[:-1])).as_rotvec()
    swept = float((steps @ u_W).sum())
    return (
        theta if abs(swept - theta) <= abs(swept - (theta - 2.0 * np.pi)) else theta - 2.0 * np.pi
    )


def straight_samples(
    X_start: np.ndarray, X_goal: np.ndarray, duration_s: float, options: PathOptions, n: int = 31
) -> SampledPath:
    """A straight translation from X_start to X_goal (same rotation: X_start's) timed by
    the minimum-jerk profile."""
    tau = np.linspace(0.0, 1.0, n)
    s = minimum_jerk(tau)
    ds = 30.0 * tau**2 * (1.0 - tau) ** 2 / duration_s  # d s / dt
    d = X_goal[:3, 3] - X_start[:3, 3]
    X = np.repeat(X_start[None], n, axis=0)
    X[:, :3, 3] = X_start[:3, 3] + s[:, None] * d
    X[-1] = X_goal
    V = np.zeros((n, 6))
    V[:, 3:] = ds[:, None] * d
    return SampledPath(duration_s * tau, X, V, np.repeat(_floor_tube(options)[None], n, axis=0))


def _offset_back(X_WG: np.ndarray, distance: float) -> np.ndarray:
    """X_WG Trans(0, 0, -distance): back along the approach axis z_G."""
    X = X_WG.copy()
    X[:3, 3] = X_WG[:3, 3] - distance * X_WG[:3, 2]
    return X


def board_samples(
    promp: ProMP,
    X_WB_start: np.ndarray,
    X_WB_goal: np.ndarray,
    duration_s: float,
    options: PathOptions,
    lift_m: float = 0.0,
) -> SampledPath:
    """The board's carry path: its origin on the imitation path, the board turning about
    it the shorter way (:func:`imitation_samples` with ``turn`` the angle of
    ``R_start^T R_goal``: a screw motion would swing a turning board's edges much wider),
    raised by ``lift_m`` b(t / duration_s) along the world's z, b(tau) = 64 tau^3
    (1 - tau)^3 (peak 1 mid-way; value, slope and curvature zero at both ends, so the path
    still starts and ends at rest on the plan's poses)."""
    turn = rotation_angle(X_WB_start[:3, :3].T @ X_WB_goal[:3, :3])
    board = imitation_samples(promp, X_WB_start, X_WB_goal, duration_s, options, turn)
    return with_offset(board, np.array([0.0, 0.0, float(lift_m)]))


def with_offset(path: SampledPath, offset: np.ndarray) -> SampledPath:
    """The path translated by ``offset`` b(t / duration) (offset (3,) [m] in the world,
    b(tau) = 64 tau^3 (1 - tau)^3): the same ends, at rest, a bell-shaped detour."""
    offset = np.asarray(offset, dtype=float)
    if not np.any(offset):
        return path
    T = path.duration_s
    tau = path.t / T
    X = path.X.copy()
    X[:, :3, 3] += np.outer(64.0 * tau**3 * (1.0 - tau) ** 3, offset)
    V = path.V.copy()
    V[:, 3:] += np.outer(192.0 * tau**2 * (1.0 - tau) ** 2 * (1.0 - 2.0 * tau) / T, offset)
    return SampledPath(path.t, X, V, path.tube)


def _bell(tau: np.ndarray) -> np.ndarray:
    return 64.0 * tau**3 * (1.0 - tau) ** 3


# The hand's and the open fingers' collision spheres in the TCP frame (the hand frame is
# the TCP frame moved back by D_HAND_TCP along z).
def _hand_spheres() -> tuple[np.ndarray, np.ndarray]:
    centres, radii = [], []
    for r, c in panda.COLLISION_SPHERES["panda_hand"]:
        centres.append(np.array(c) - [0.0, 0.0, panda.D_HAND_TCP])
        radii.append(r)
    for name, side in (("panda_leftfinger", 1.0), ("panda_rightfinger", -1.0)):
        origin = np.array([0.0, side * panda.FINGER_TRAVEL, panda.FINGER_Z - panda.D_HAND_TCP])
        for r, c in panda.COLLISION_SPHERES[name]:
            centres.append(origin + c)
            radii.append(r)
    return np.array(centres), np.array(radii)


HAND_SPHERES = _hand_spheres()
"""(centres (n, 3) in the TCP frame [m], radii (n,) [m]) of the open hand."""


def hand_clearance(X_WG: np.ndarray, boxes) -> np.ndarray:
    """Per TCP pose (n, 4, 4), the smallest signed distance of the open hand's collision
    spheres to the boxes (each with ``size`` and ``X_WBox``) [m]."""
    X_WG = np.asarray(X_WG, dtype=float).reshape(-1, 4, 4)
    c_G, r = HAND_SPHERES
    c_W = np.einsum("nij,kj->nki", X_WG[:, :3, :3], c_G) + X_WG[:, None, :3, 3]
    d = np.full(len(X_WG), np.inf)
    for box in boxes:
        dist = sphere_box_signed_distance(c_W, r, box.X_WBox, box.size)[0]
        d = np.minimum(d, dist.min(axis=1))
    return d


def board_clearance(X_WB: np.ndarray, board_size: np.ndarray, boxes) -> np.ndarray:
    """Per pose (n, 4, 4) of the board, its smallest signed distance to the static boxes
    (:class:`bimanual.core.collision.Box`; exact box-box distances) [m] (inf: none)."""
    X_WB = np.asarray(X_WB, dtype=float).reshape(-1, 4, 4)
    d = np.full(len(X_WB), np.inf)
    for box in boxes:
        d = np.minimum(d, box_box_signed_distance(X_WB, board_size, box.X_WBox, box.size))
    return d


def carry_lift(
    promp: ProMP,
    X_WB_start: np.ndarray,
    X_WB_goal: np.ndarray,
    board_size: np.ndarray,
    boxes,
    options: PathOptions,
) -> float:
    """The smallest lift (a multiple of ``lift_step_m``, at most ``max_lift_m``) with which
    the board's carry path keeps ``board_clearance_m`` from the static boxes, or less where
    the plan's own start or goal pose is closer (a lift cannot move the ends); if none
    does, the lift of the largest clearance [m]."""
    base = board_samples(promp, X_WB_start, X_WB_goal, 1.0, options)  # shape only
    tau = base.t / base.t[-1]
    bell = 64.0 * tau**3 * (1.0 - tau) ** 3
    ends = board_clearance(np.stack([X_WB_start, X_WB_goal]), board_size, boxes)
    need = min(options.board_clearance_m, float(ends.min())) - 1e-6
    best_h, best_d = 0.0, -np.inf
    X = base.X.copy()
    for h in np.arange(0.0, options.max_lift_m + 1e-9, options.lift_step_m):
        X[:, 2, 3] = base.X[:, 2, 3] + h * bell
        d = float(board_clearance(X, board_size, boxes).min())
        if d >= need:
            return float(h)
        if d > best_d + 1e-9:
            best_h, best_d = float(h), d
    return best_h


def carry_samples(
    promp: ProMP,
    X_WB_start: np.ndarray,
    X_WB_goal: np.ndarray,
    X_BG: dict[str, np.ndarray],
    duration_s: float,
    options: PathOptions,
    lift_m: float = 0.0,
) -> dict[str, SampledPath]:
    """Per holding arm, the TCP path that carries the board along its (lifted) path."""
    board = board_samples(promp, X_WB_start, X_WB_goal, duration_s, options, lift_m)
    out = {}
    for arm, X in X_BG.items():
        X_WG = board.X @ X
        w, v = board.V[:, :3], board.V[:, 3:]
        r = X_WG[:, :3, 3] - board.X[:, :3, 3]
        V = np.hstack([w, v + np.cross(w, r)])
        out[arm] = SampledPath(board.t, X_WG, V, board.tube)
    return out


@dataclass(frozen=True)
class ReachJoints:
    """The plan's joint positions around a reach of one arm.

    Attributes:
        X_WBase: the arm's base pose (4, 4).
        q_start: its joint positions at the reach's start (7,) [rad].
        q_goal: at the reach's goal (the next grasp's, or the segment's) (7,) [rad].
    """

    X_WBase: np.ndarray
    q_start: np.ndarray
    q_goal: np.ndarray


def ik_near(X_BaseG: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
    """The IK solution (7,) [rad] of the TCP pose X_BaseG (in the arm's base) nearest to
    q_ref: at q_ref's q7 if a branch is feasible there (:func:`bimanual.core.kinematics.
    inverse_kinematics`), else over sampled q7 (:func:`bimanual.core.kinematics.best_ik`
    with q_ref), else q_ref itself."""
    q_ref = np.asarray(q_ref, dtype=float)
    sols = np.asarray(kinematics.inverse_kinematics(X_BaseG, q_ref[6], q_ref[0])).reshape(-1, 7)
    ok = np.isfinite(sols).all(axis=1)
    ok &= (sols >= panda.Q_MIN).all(axis=1) & (sols <= panda.Q_MAX).all(axis=1)
    if ok.any():
        sols = sols[ok]
        return sols[np.argmin(np.abs(sols - q_ref).max(axis=1))]
    q, found = kinematics.best_ik(X_BaseG, q_ref=q_ref, tie_rtol=1.0)
    return np.asarray(q, dtype=float) if bool(found) else q_ref.copy()


def posture_reference(q_from: dict, q_to: dict, tau: float) -> dict:
    """The joint references of the QP's posture term (:class:`bimanual.core.qp.QPParams`
    ``k_posture``) at the fraction ``tau`` of a motion's time: each arm's joints move
    straight from the previous configuration's to the segment's, timed by the
    minimum-jerk profile (the paths' own timing law; 1 after the motion).

    Args:
        q_from, q_to: {arm: (7,)} joint positions [rad].
        tau: elapsed fraction of the motion time (clipped to [0, 1]).

    Returns:
        {arm: (7,)} [rad].
    """
    s = float(minimum_jerk(tau))
    out = {}
    for a in ARMS:
        q0 = np.asarray(q_from[a], dtype=float)
        out[a] = q0 + s * (np.asarray(q_to[a], dtype=float) - q0)
    return out


def joint_samples(
    X_WBase: np.ndarray,
    q_a: np.ndarray,
    q_b: np.ndarray,
    duration_s: float,
    options: PathOptions,
) -> SampledPath:
    """The TCP path (world frame) of the joints moving straight from q_a to q_b, timed by
    the minimum-jerk profile: X = X_WBase FK(q(t)), V = J(q) qdot (rotated into the
    world); the tube is the floor (a joint path has no covariance)."""
    n = max(101, int(np.ceil(options.samples_per_s * duration_s)) + 1)
    tau = np.linspace(0.0, 1.0, n)
    s = minimum_jerk(tau)
    ds = 30.0 * tau**2 * (1.0 - tau) ** 2 / duration_s
    dq = np.asarray(q_b, dtype=float) - np.asarray(q_a, dtype=float)
    q = np.asarray(q_a, dtype=float) + s[:, None] * dq
    X_B, J = kinematics.pose_and_jacobian(q)
    X = X_WBase @ X_B
    V_B = np.einsum("nij,j->ni", J, dq) * ds[:, None]
    R = X_WBase[:3, :3]
    V = np.hstack([V_B[:, :3] @ R.T, V_B[:, 3:] @ R.T])
    return SampledPath(duration_s * tau, X, V, np.repeat(_floor_tube(options)[None], n, axis=0))


def joint_path_samples(
    X_WBase: np.ndarray, t: np.ndarray, q: np.ndarray, options: PathOptions
) -> SampledPath:
    """The TCP path (world frame) of an arm along a plan's timed joint path: X = X_WBase
    FK(q(t)), V = J(q) qdot (rotated into the world), the tube the floor (a joint path has
    no covariance).

    q(t) is the path's samples linearly interpolated; the stored samples are the path's
    own (so the pose at each of its times is exactly FK of its joints there) with each
    interval split evenly so that they are at most ``1 / options.samples_per_s`` apart.
    qdot is the path's finite-difference velocity at its samples (second order, on the
    non-uniform grid; one-sided at the ends), linearly interpolated in between.

    Args:
        X_WBase: the arm's base pose (4, 4).
        t: the path's times (K,) [s], strictly increasing (shifted to start at 0).
        q: the arm's joints (K, 7) [rad].
        options: ``samples_per_s`` and the floor tube.
    """
    t = np.asarray(t, dtype=float)
    t = t - t[0]
    q = np.asarray(q, dtype=float).reshape(len(t), 7)
    qdot = np.gradient(q, t, axis=0, edge_order=1)
    pieces = np.maximum(1, np.ceil(np.diff(t) * options.samples_per_s - 1e-9)).astype(int)
    ts = np.concatenate(
        [t[i] + (t[i + 1] - t[i]) * np.arange(n) / n for i, n in enumerate(pieces)] + [t[-1:]]
    )
    Q = np.column_stack([np.interp(ts, t, q[:, j]) for j in range(q.shape[1])])
    Qdot = np.column_stack([np.interp(ts, t, qdot[:, j]) for j in range(q.shape[1])])
    X_B, J = kinematics.pose_and_jacobian(Q)
    X = np.asarray(X_WBase, dtype=float) @ X_B
    V_B = np.einsum("nij,nj->ni", J, Qdot)
    R = np.asarray(X_WBase, dtype=float)[:3, :3]
    V = np.hstack([V_B[:, :3] @ R.T, V_B[:, 3:] @ R.T])
    return SampledPath(ts, X, V, np.repeat(_floor_tube(options)[None], len(ts), axis=0))


def _path_joints(seg, arm: str, t: float) -> np.ndarray:
    """An arm's joints (7,) [rad] on a segment's joint path at time t [s] from its start
    (the samples linearly interpolated, clamped to the ends)."""
    ts = np.asarray(seg.path["t"], dtype=float)
    q = np.asarray(seg.path[f"q_{arm}"], dtype=float).reshape(len(ts), 7)
    return np.array([np.interp(t + ts[0], ts, q[:, j]) for j in range(7)])


def path_arms(seg) -> tuple[str, ...]:
    """The arms a segment's joint path moves: a carry's holders, a reach's free arms."""
    if seg.kind == "carry":
        return seg.holding()
    return tuple(a for a in ARMS if seg.grasp[a] is None)


def _reach_middle(
    promp: ProMP,
    X_a: np.ndarray,
    X_b: np.ndarray,
    duration_s: float,
    options: PathOptions,
    joints: ReachJoints | None,
) -> SampledPath:
    """A reach's middle part from X_a (after the retreat) to X_b (before the approach):
    ``options.reach_path`` "joint" (with ``joints``): :func:`joint_samples` between the IK
    solutions of X_a and X_b nearest to the plan's joint positions (:func:`ik_near`);
    "imitation": :func:`imitation_samples`, turning the way the joints go
    (:func:`joint_turn`) when ``joints`` are given."""
    if joints is None:
        return imitation_samples(promp, X_a, X_b, duration_s, options)
    T_inv = np.linalg.inv(joints.X_WBase)
    if options.reach_path == "joint":
        q_a = ik_near(T_inv @ X_a, joints.q_start)
        q_b = ik_near(T_inv @ X_b, joints.q_goal)
        path = joint_samples(joints.X_WBase, q_a, q_b, duration_s, options)
        path.X[0], path.X[-1] = X_a, X_b  # exact ends (the IK's error is ~1e-12)
        return path
    turn = joint_turn(joints.X_WBase, joints.q_start, joints.q_goal, X_a[:3, :3], X_b[:3, :3])
    return imitation_samples(promp, X_a, X_b, duration_s, options, turn)


def reach_detour(
    promp: ProMP,
    X_WG_start: np.ndarray,
    X_WG_goal: np.ndarray,
    boxes,
    normal: np.ndarray,
    options: PathOptions,
    *,
    retreat: bool,
    approach: bool,
    joints: ReachJoints | None = None,
    arm_clearance=None,
) -> np.ndarray:
    """The detour (3,) [m] of a reach's middle part (:func:`_reach_middle`): along
    +-``normal`` (the board's normal), the smallest multiple of ``lift_step_m`` (at most
    ``max_detour_m``) with which the open hand's collision spheres keep
    ``board_clearance_m`` from ``boxes`` (the board and the static boxes), and so does the
    arm (``arm_clearance(X_WG)``: per TCP pose (n, 4, 4) of the path, the arm's smallest
    distance to the board; None: not checked), or less where the part's own ends are
    closer; +normal wins a tie, and without a clearing detour the one of the largest
    clearance is taken."""
    X_a, X_b = _reach_ends(X_WG_start, X_WG_goal, options, retreat, approach)
    base = _reach_middle(promp, X_a, X_b, 1.0, options, joints)
    bell = _bell(base.t / base.t[-1])

    def clearance(X: np.ndarray) -> np.ndarray:
        d = hand_clearance(X, boxes)
        return d if arm_clearance is None else np.minimum(d, arm_clearance(X))

    ends = clearance(np.stack([X_a, X_b]))
    need = min(options.board_clearance_m, float(ends.min())) - 1e-6
    n = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    if n[2] < 0.0:
        n = -n  # +normal: the side facing up
    best, best_d = np.zeros(3), -np.inf
    X = base.X.copy()
    for h in np.arange(0.0, options.max_detour_m + 1e-9, options.lift_step_m):
        for sign in (1.0, -1.0) if h > 0 else (1.0,):
            offset = sign * h * n
            X[:, :3, 3] = base.X[:, :3, 3] + np.outer(bell, offset)
            d = float(clearance(X).min())
            if d >= need:
                return offset
            if d > best_d + 1e-9:
                best, best_d = offset, d
    return best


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


def _reach_ends(X_WG_start, X_WG_goal, options: PathOptions, retreat: bool, approach: bool):
    """The ends of a reach's middle part: after the retreat, before the approach."""
    d = options.approach_distance_m
    X_a = _offset_back(X_WG_start, d) if retreat and d > 0 else X_WG_start
    X_b = _offset_back(X_WG_goal, d) if approach and d > 0 else X_WG_goal
    return X_a, X_b


def _straight_s(duration_s: float, options: PathOptions) -> float:
    """Time of a reach's retreat and of its approach [s]."""
    return min(options.approach_s, 0.25 * duration_s)


def reach_samples(
    promp: ProMP,
    X_WG_start: np.ndarray,
    X_WG_goal: np.ndarray,
    duration_s: float,
    options: PathOptions,
    *,
    retreat: bool,
    approach: bool,
    detour_m: np.ndarray | None = None,
    joints: ReachJoints | None = None,
) -> SampledPath:
    """The free arm's reach (module docstring): [retreat,] middle part
    (:func:`_reach_middle`, shifted by the bell-shaped ``detour_m`` (3,) [m],
    :func:`with_offset`), [approach]."""
    d = options.approach_distance_m
    straight_s = _straight_s(duration_s, options)
    parts = []
    X_a = X_WG_start
    if retreat and d > 0:
        X_r = _offset_back(X_WG_start, d)
        parts.append(straight_samples(X_WG_start, X_r, straight_s, options))
        X_a = X_r
    X_b = _offset_back(X_WG_goal, d) if approach and d > 0 else X_WG_goal
    middle_s = duration_s - straight_s * (int(retreat and d > 0) + int(approach and d > 0))
    middle = _reach_middle(promp, X_a, X_b, middle_s, options, joints)
    parts.append(middle if detour_m is None else with_offset(middle, detour_m))
    if approach and d > 0:
        parts.append(straight_samples(X_b, X_WG_goal, straight_s, options))
    path = parts[0]
    for part in parts[1:]:
        path = path.then(part)
    return path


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


def _rotvec(R: np.ndarray) -> np.ndarray:
    """log(R) (3,) [rad] of one rotation (3, 3) (scipy's as_rotvec near a half turn)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
    c = 0.5 * (r00 + r11 + r22 - 1.0)
    if c < -0.99:
        return Rotation.from_matrix(R).as_rotvec()
    w = np.array([r21 - r12, r02 - r20, r10 - r01])
    s = 0.5 * float(np.sqrt(w @ w))
    return w * (0.5 if s < 1e-9 else float(np.arctan2(s, min(c, 1.0))) / (2.0 * s))


@dataclass(frozen=True)
class PathFollowing:
    """How an arm follows a TCP path by differential IK (:func:`follow_path`).

    Attributes:
        t: start times (m,) [s] of the steps.
        qdot: joint velocities (m, 7) [rad/s] over the steps.
        limit_hit: (time [s], joint index 0-6) of the first step that a joint position
            limit stopped, or None.
        q: joint positions (m + 1, 7) [rad] at the steps' ends (the first: q_start).
    """

    t: np.ndarray
    qdot: np.ndarray
    limit_hit: tuple[float, int] | None
    q: np.ndarray | None = None


def follow_path(
    X_WBase: np.ndarray,
    q_start: np.ndarray,
    path: SampledPath,
    max_steps: int = 80,
    *,
    clamp: bool = False,
    tolerance: tuple[float, float] = (0.01, 0.05),
) -> PathFollowing:
    """An arm's TCP following ``path`` from the joint positions q_start: one damped
    least-squares step of differential IK (the QP's damping) toward each next pose from
    the pose reached, over at most ``max_steps`` steps between evenly spaced samples (a
    local controller without a posture task moves about so).

    Without ``clamp`` the joint positions are clipped to the limits, and the first step
    where that happens is the limit hit: from q_start the path cannot be followed without
    a joint stopping at its limit. With ``clamp`` a joint that would pass its limit stops
    there and the step is solved again with the other joints (as the QP's velocity damper
    does; the arm is redundant, so it may still follow), and the limit hit is the first
    step after which the TCP is farther than ``tolerance`` (position [m], rotation [rad])
    from the path's pose, naming the joint stopped then (or the one nearest its limit)."""
    idx = np.unique(np.linspace(0, len(path.t) - 1, min(len(path.t), max_steps + 1)).round())
    idx = idx.astype(int)
    t = path.t[idx]
    X_B = np.linalg.inv(X_WBase) @ path.X[idx]
    q = np.asarray(q_start, dtype=float).copy()
    out = np.zeros((len(idx) - 1, 7))
    damping = 1e-3 * np.eye(6)  # as the QP's (QPParams.damping over k_track)
    hit = None
    qs = np.empty((len(idx), 7))
    qs[0] = q
    for i in range(len(idx) - 1):
        dt = t[i + 1] - t[i]
        X, J = kinematics.pose_and_jacobian(q)
        e = np.r_[_rotvec(X_B[i + 1, :3, :3] @ X[:3, :3].T), X_B[i + 1, :3, 3] - X[:3, 3]]
        q_free = q + J.T @ np.linalg.solve(J @ J.T + damping, e)
        q_next = np.clip(q_free, panda.Q_MIN, panda.Q_MAX)
        stopped = q_next != q_free
        if clamp and stopped.any():
            for _ in range(3):  # re-solve with the stopped joints at their limits
                free = ~stopped
                Jf = J[:, free]
                e_f = e - J[:, stopped] @ (q_next[stopped] - q[stopped])
                q_free = q_next.copy()
                q_free[free] = q[free] + Jf.T @ np.linalg.solve(Jf @ Jf.T + damping, e_f)
                q_next = np.clip(q_free, panda.Q_MIN, panda.Q_MAX)
                more = (q_next != q_free) & ~stopped
                if not more.any():
                    break
                stopped |= more
        if hit is None:
            if not clamp and stopped.any():
                hit = (float(t[i]), int(np.argmax(np.abs(q_next - q_free))))
            elif clamp:
                X_n = kinematics.forward_kinematics(q_next)
                err_p = np.linalg.norm(X_B[i + 1, :3, 3] - X_n[:3, 3])
                err_r = rotation_angle(X_B[i + 1, :3, :3] @ X_n[:3, :3].T)
                if err_p > tolerance[0] or err_r > tolerance[1]:
                    margin = np.minimum(q_next - panda.Q_MIN, panda.Q_MAX - q_next)
                    j = int(np.argmax(stopped)) if stopped.any() else int(np.argmin(margin))
                    hit = (float(t[i]), j)
        out[i] = (q_next - q) / dt
        q = q_next
        qs[i + 1] = q
    return PathFollowing(t[:-1], out, hit, qs)


def joint_speed_ratio(
    paths: Mapping[str, SampledPath],
    q_start: Mapping[str, np.ndarray],
    X_WBase: Mapping[str, np.ndarray],
    options: TimelineOptions,
) -> float:
    """The largest ratio of the joint speeds (:func:`follow_path`, from the plan's joint
    positions ``q_start``) of the arms following ``paths`` to
    ``options.max_joint_speed_scale`` times the Panda's joint velocity limits; arms whose
    path runs into a joint limit are left out (no motion time helps them)."""
    ratio = 0.0
    limit = options.max_joint_speed_scale * panda.V_MAX
    for arm, path in paths.items():
        f = follow_path(np.asarray(X_WBase[arm], dtype=float), q_start[arm], path)
        if f.limit_hit is None and len(f.qdot):
            ratio = max(ratio, float((np.abs(f.qdot) / limit).max()))
    return ratio


def speed_ratio(paths: dict[str, SampledPath], options: TimelineOptions) -> float:
    """The largest ratio of the paths' TCP speed and angular speed to the limits."""
    ratio = 0.0
    for path in paths.values():
        ratio = max(
            ratio,
            np.linalg.norm(path.V[:, 3:], axis=1).max() / options.max_tcp_speed_m_s,
            np.linalg.norm(path.V[:, :3], axis=1).max() / options.max_tcp_rate_rad_s,
        )
    return float(ratio)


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


def effective_path_options(options: PathOptions, timeline_options: TimelineOptions) -> PathOptions:
    """``options`` with ``approach_s`` raised, if needed, so that the straight retreat and
    approach (minimum-jerk, peak speed 1.875 d / T) keep to the timeline's TCP speed limit
    by themselves once the motion is long."""
    approach_s = 1.02 * 1.875 * options.approach_distance_m / timeline_options.max_tcp_speed_m_s
    if approach_s > options.approach_s:
        return dataclasses.replace(options, approach_s=approach_s)
    return options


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
