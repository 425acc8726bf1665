"""Paths shared by the planner and the simulation: the board's carry path, a reaching TCP's
path, the imitation paths they are made of, and what an arm's joints do along them.

Every function here is plain numpy on poses (4x4, the world frame unless a name says
otherwise) and depends on nothing of the simulation: the planner resolves its joint paths
along exactly these paths (:mod:`bimanual.motion.redundancy`), and the simulation's
trajectory source (:mod:`bimanual.systems.promp_source`, which documents the paths in
full) follows them.
"""

from __future__ import annotations

import bisect
import dataclasses
import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

from ..core import kinematics, panda
from ..core.collision import box_box_signed_distance, sphere_box_signed_distance
from ..core.demonstrations import minimum_jerk, synthetic_demonstrations
from ..core.promp import GlobalPathOptions, ProMP, imitation_path

if TYPE_CHECKING:  # the timeline's speed limits (duck-typed: only their fields are read)
    from ..systems.grasp_planner import TimelineOptions

ARMS = ("left", "right")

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
        object.__setattr__(self, "_packed", None)

    def _pack(self) -> tuple[list[float], np.ndarray]:
        """The sample times as floats and the samples as rows [p (3), quat (4), V (6),
        tube (2)], for :meth:`evaluate` (made on its first call: one interpolation of
        one row, where the fields one by one cost a dozen numpy calls)."""
        rows = np.hstack([self.X[:, :3, 3], self.quat, self.V, self.tube])
        packed = ([float(v) for v in self.t], rows)
        object.__setattr__(self, "_packed", packed)
        return packed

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
        ts, rows = self._packed or self._pack()
        n = len(ts)
        i = min(max(bisect.bisect_right(ts, t) - 1, 0), n - 2)
        dt = ts[i + 1] - ts[i]
        a = min(max((t - ts[i]) / dt, 0.0), 1.0) if dt > 0 else 0.0
        x = (1.0 - a) * rows[i] + a * rows[i + 1]
        q = x[3:7]
        x[3:7] = q / math.sqrt(float(q @ q))
        V = x[7:13] if t <= ts[-1] else np.zeros(6)  # at rest after the end
        return x[:7], V, x[13:15]

    def evaluate_reference(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`evaluate` field by field in numpy (the reference the tests compare it
        with)."""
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


def joint_path_velocity(t: np.ndarray, q: np.ndarray, at: np.ndarray) -> np.ndarray:
    """The velocity (n, 7) [rad/s] of a timed joint path (times (K,) [s], joints (K, 7))
    at times ``at`` (n,) on the path's clock: each interval's slope at its midpoint,
    linearly interpolated between midpoints (held beyond the first and last).

    Its mean over an interval is close to the interval's slope (the linearly
    interpolated q's own rate), and it is continuous with at each sample a value between
    the two slopes, so a velocity step at a sample becomes a ramp over the neighbouring
    half-intervals. Other choices measured on the simulation of the plans: a
    second-order difference on the path's uneven grid (a long first interval of a slow
    start, then short ones) gave twists up to 2.3 times the pose's own rate (cutting 2's
    first reach); the slopes as they are, or smoothed over only +-20 ms, stepped faster
    than the arms' acceleration limits allow, and in a two-arm carry each step jolted
    both holders (combined 3: a gripper at 1.015 of its box)."""
    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float).reshape(len(t), -1)
    slope = np.diff(q, axis=0) / np.diff(t)[:, None]
    mid = 0.5 * (t[:-1] + t[1:])
    at = np.asarray(at, dtype=float)
    return np.column_stack([np.interp(at, mid, slope[:, j]) for j in range(q.shape[1])])


def joint_path_samples(
    X_WBase: np.ndarray, t: np.ndarray, q: np.ndarray, options: PathOptions
) -> SampledPath:
    """The TCP path (world frame) of an arm along a plan's timed joint path: X = X_WBase
    FK(q(t)), V = J(q) qdot (rotated into the world), the tube the floor (a joint path has
    no covariance).

    q(t) is the path's samples linearly interpolated; the stored samples are the path's
    own (so the pose at each of its times is exactly FK of its joints there) with each
    interval split evenly so that they are at most ``1 / options.samples_per_s`` apart.
    qdot is :func:`joint_path_velocity`.

    Args:
        X_WBase: the arm's base pose (4, 4).
        t: the path's times (K,) [s], strictly increasing (shifted to start at 0).
        q: the arm's joints (K, 7) [rad].
        options: ``samples_per_s`` and the floor tube.
    """
    t = np.asarray(t, dtype=float)
    t = t - t[0]
    q = np.asarray(q, dtype=float).reshape(len(t), 7)
    pieces = np.maximum(1, np.ceil(np.diff(t) * options.samples_per_s - 1e-9)).astype(int)
    ts = np.concatenate(
        [t[i] + (t[i + 1] - t[i]) * np.arange(n) / n for i, n in enumerate(pieces)] + [t[-1:]]
    )
    Q = np.column_stack([np.interp(ts, t, q[:, j]) for j in range(q.shape[1])])
    Qdot = joint_path_velocity(t, q, ts)
    X_B, J = kinematics.pose_and_jacobian(Q)
    X = np.asarray(X_WBase, dtype=float) @ X_B
    V_B = np.einsum("nij,nj->ni", J, Qdot)
    R = np.asarray(X_WBase, dtype=float)[:3, :3]
    V = np.hstack([V_B[:, :3] @ R.T, V_B[:, 3:] @ R.T])
    return SampledPath(ts, X, V, np.repeat(_floor_tube(options)[None], len(ts), axis=0))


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


def effective_path_options(options: PathOptions, timeline_options: TimelineOptions) -> PathOptions:
    """``options`` with ``approach_s`` raised, if needed, so that the straight retreat and
    approach (minimum-jerk, peak speed 1.875 d / T) keep to the timeline's TCP speed limit
    by themselves once the motion is long."""
    approach_s = 1.02 * 1.875 * options.approach_distance_m / timeline_options.max_tcp_speed_m_s
    if approach_s > options.approach_s:
        return dataclasses.replace(options, approach_s=approach_s)
    return options
