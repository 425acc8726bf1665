"""Desired TCP poses, twists and tubes of both arms over a plan: the global stage.

Paths (computed once, on construction, for every segment and arm)
-----------------------------------------------------------------
- ``carry``: the board follows the imitation path (:func:`bimanual.core.promp.imitation_path`,
  the ProMP re-targeted by dual quaternions, paper Sec. III-E) from the previous
  configuration's board pose to this segment's, over the timeline's motion time, then
  rests. Each holding arm's TCP follows ``X_WG(t) = X_WB(t) X_BG``, its twist
  ``V_WG = [w_WB; v_WB + w_WB x (p_WG - p_WB)]``: the grasps' relative pose is fixed, so
  a two-arm carry is consistent (cooperative motion). The tube is the board's. Given
  the workcell's static boxes, the board's path is lifted by a bell-shaped vertical
  offset, the smallest multiple of ``lift_step_m`` with which it keeps
  ``board_clearance_m`` from the table and the obstacles (:func:`carry_lift`): the
  imitation path alone can sweep a tilting board through the obstacle.
- ``reach``: the free arm's TCP goes from its pose at the segment's start (forward
  kinematics of the previous configuration) back along its grasp's approach axis by
  ``approach_distance_m`` if it has just released the board, then along the imitation path
  to the pre-grasp pose ``X_WG_grasp Trans(0, 0, -approach_distance_m)`` (offset back
  along z_G, the approach axis), then straight in to the grasp of the next (``grasp``)
  segment; the retreat and the approach take ``approach_s`` each (at most a quarter of
  the motion), timed by the minimum-jerk profile. Given the workcell, the imitation part
  detours by a bell-shaped offset along the board's normal (up or down, the smallest
  that works) until the open hand's collision spheres clear the board and the static
  boxes by ``board_clearance_m`` (:func:`reach_detour`): a hand going to another edge
  passes over or under the board instead of through it.
- everything else is constant: a holding arm at ``X_WB X_BG`` of the segment's
  configuration, a free arm at the forward kinematics of its joint positions.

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

Ports:
    segment: (1,) the active segment's index (GraspPlanner's ``segment``).
    {arm}.pose_desired: (7,) [p_WG (3) [m], quaternion wxyz of R_WG (4)].
    {arm}.twist_desired: (6,) [w_WG (3) [rad/s], v_WG (3) [m/s]], world frame.
    {arm}.tube: (2,) [rotation radius [rad], position radius [m]].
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
from ..core.plan import ARMS, Configuration, Plan, PlanError
from ..core.promp import GlobalPathOptions, ProMP, imitation_path
from .grasp_planner import PlanTimeline, SegmentTiming, TimelineOptions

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

    def __post_init__(self) -> None:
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
) -> SampledPath:
    """The imitation path of a frame F from X_WF_start to X_WF_goal (module docstring:
    made for the frame A, z down at the goal, fixed on F)."""
    R_FA = X_WF_goal[:3, :3].T @ R_DEMO
    X_FA = np.eye(4)
    X_FA[:3, :3] = R_FA
    n = max(101, int(np.ceil(options.samples_per_s * duration_s)) + 1)
    path = imitation_path(
        promp, X_WF_start @ X_FA, X_WF_goal @ X_FA, duration_s, n, options.global_path
    )
    X_WF = path.X_WG @ np.linalg.inv(X_FA)
    # The ends exactly (the dual-quaternion round trip is exact to ~1e-16).
    X_WF[0], X_WF[-1] = X_WF_start, X_WF_goal
    tube = np.column_stack([path.tube[:, :3].min(axis=1), path.tube[:, 3:].min(axis=1)])
    return SampledPath(path.t.copy(), X_WF, path.V_WG.copy(), tube)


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
    """The board's carry path: its imitation path raised by ``lift_m`` b(t / duration_s)
    along the world's z, b(tau) = 64 tau^3 (1 - tau)^3 (peak 1 mid-way; value, slope and
    curvature zero at both ends, so the path still starts and ends at rest on the plan's
    poses)."""
    board = imitation_samples(promp, X_WB_start, X_WB_goal, duration_s, options)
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
) -> np.ndarray:
    """The detour (3,) [m] of a reach's imitation part: along +-``normal`` (the board's
    normal), the smallest multiple of ``lift_step_m`` (at most ``max_detour_m``) with which
    the open hand's collision spheres keep ``board_clearance_m`` from ``boxes`` (the board
    and the static boxes), or less where the part's own ends are closer; +normal wins a
    tie, and without a clearing detour the one of the largest clearance is taken."""
    X_a, X_b = _reach_ends(X_WG_start, X_WG_goal, options, retreat, approach)
    base = imitation_samples(promp, X_a, X_b, 1.0, options)
    bell = _bell(base.t / base.t[-1])
    ends = hand_clearance(np.stack([X_a, X_b]), boxes)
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
            d = float(hand_clearance(X, boxes).min())
            if d >= need:
                return offset
            if d > best_d + 1e-9:
                best, best_d = offset, d
    return best


def _reach_ends(X_WG_start, X_WG_goal, options: PathOptions, retreat: bool, approach: bool):
    """The ends of a reach's imitation part: after the retreat, before the approach."""
    d = options.approach_distance_m
    X_a = _offset_back(X_WG_start, d) if retreat and d > 0 else X_WG_start
    X_b = _offset_back(X_WG_goal, d) if approach and d > 0 else X_WG_goal
    return X_a, X_b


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
) -> SampledPath:
    """The free arm's reach (module docstring): [retreat,] imitation path (shifted by the
    bell-shaped ``detour_m`` (3,) [m], :func:`with_offset`), [approach]."""
    d = options.approach_distance_m
    straight_s = min(options.approach_s, 0.25 * duration_s)
    parts = []
    X_a = X_WG_start
    if retreat and d > 0:
        X_r = _offset_back(X_WG_start, d)
        parts.append(straight_samples(X_WG_start, X_r, straight_s, options))
        X_a = X_r
    X_b = _offset_back(X_WG_goal, d) if approach and d > 0 else X_WG_goal
    middle_s = duration_s - straight_s * (int(retreat and d > 0) + int(approach and d > 0))
    middle = imitation_samples(promp, X_a, X_b, middle_s, options)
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
    (:func:`with_offset`)."""
    k = timing.index
    seg = plan.segments[k]
    prev = timeline.configuration_before(k)
    here: dict[str, SampledPath] = {}
    if timing.kind == "carry":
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
    ):
        super().__init__()
        if timeline.plan is not plan:
            raise ValueError("the timeline belongs to another plan")
        self._plan = plan
        self._timeline = timeline
        self._options = options = options or PathOptions()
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

    def _make_paths(self, promp: ProMP) -> list[dict[str, SampledPath]]:
        tl = self._timeline
        return [
            segment_paths(
                self._plan, tl, timing, promp, self._options, self._offsets.get(timing.index)
            )
            for timing in tl.segments
        ]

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

    def _evaluate(self, context: Context, arm: str):
        t = context.get_time()
        k = int(round(self._segment_port.Eval(context)[0]))
        k = min(max(k, 0), len(self._paths) - 1)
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
    """
    timeline_options = timeline_options or TimelineOptions()
    options = options or PathOptions()
    # The straight retreat and approach (minimum-jerk, peak speed 1.875 d / T) must keep
    # to the speed limit by themselves once the motion is long.
    approach_s = 1.02 * 1.875 * options.approach_distance_m / timeline_options.max_tcp_speed_m_s
    if approach_s > options.approach_s:
        options = dataclasses.replace(options, approach_s=approach_s)
    promp = promp or default_promp()
    timeline = PlanTimeline(plan, timeline_options)
    offsets: dict[int, np.ndarray] = {}
    if collision_model is not None:
        boxes = list(collision_model.boxes)
        for timing in timeline.segments:
            k = timing.index
            seg, prev = plan.segments[k], timeline.configuration_before(k)
            if timing.kind == "carry":
                size = collision_model.board_size
                lift = carry_lift(promp, prev.X_WB, seg.X_WB, size, boxes, options)
                if lift > 0.0:
                    offsets[k] = np.array([0.0, 0.0, lift])
            elif timing.kind == "reach":
                board = Box("board", collision_model.board_size, seg.X_WB)
                at = dataclasses.replace(timing, motion_s=1.0)
                start, goal, retreat, approach = _reach_setup(plan, timeline, at)
                detour = reach_detour(
                    promp,
                    start,
                    goal,
                    [board, *boxes],
                    seg.X_WB[:3, 2],
                    options,
                    retreat=retreat,
                    approach=approach,
                )
                if np.any(detour):
                    offsets[k] = detour
    motion_s: dict[int, float] = {}
    for timing in timeline.segments:
        if timing.kind not in ("carry", "reach"):
            continue

        def ratio(T: float, timing=timing) -> float:
            at = dataclasses.replace(timing, motion_s=T)
            paths = segment_paths(plan, timeline, at, promp, options, offsets.get(timing.index))
            return speed_ratio(paths, timeline_options)

        lo = timing.motion_s
        r = ratio(lo)
        if r <= 1.0:
            continue
        if timing.kind == "carry":  # all of it timed by phase: speeds exactly ~ 1 / time
            motion_s[timing.index] = lo * r * (1.0 + 1e-6)
            continue
        hi = lo * r * (1.0 + tolerance)
        for _ in range(40):
            if ratio(hi) <= 1.0:
                break
            lo, hi = hi, 1.5 * hi
        else:
            raise PlanError(
                f"segment {timing.index} ({timing.kind}): no motion time keeps its path "
                "within the TCP speed limits"
            )
        while hi > lo * (1.0 + tolerance):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if ratio(mid) > 1.0 else (lo, mid)
        motion_s[timing.index] = hi
    if motion_s:
        timeline = PlanTimeline(plan, timeline_options, motion_s)
    return timeline, ProMPTrajectorySource(plan, timeline, promp, options, offsets)


def _released_grasp_pose(timeline: PlanTimeline, release_k: int) -> np.ndarray:
    """X_WB X_BG of the grasp that release segment ``release_k`` lets go of."""
    before = timeline.configuration_before(release_k)
    arm = timeline.segments[release_k].arm
    return before.X_WB @ before.grasp[arm].X_BG
