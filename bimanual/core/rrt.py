"""Joint-space motions for the baselines: OMPL's RRT-Connect, timed by Drake's TOPP-RA.

The baseline planners (:mod:`bimanual.planners.minimal_regrasp` and those built on it)
connect consecutive configurations of a plan by joint paths, as Chen et al. do with a
bidirectional RRT (paper Sec. IV-C). This module plans such a path between two
configurations and gives it a time parameterisation within the Panda's velocity and
acceleration limits. It is numpy plus OMPL and Drake's TOPP-RA; it has no Drake System.

Motions (:class:`MotionScene`)
------------------------------
- ``reach``: one free arm moves in its 7-D joint space; the board and the other arm stand
  still.
- ``carry`` with one holder: the holder's 7 joints; the board follows its hand,
  ``X_WB = X_WBase FK(q) X_BG^-1``; the free arm stands still.
- ``carry`` with both arms: the board's pose and both arms' joints. The state is
  ``x = [g, q_left, q_right]`` (20-D), ``g = sigma [p_WB; rho v]`` with v the rotation
  vector of ``R_WB R_WB0^T`` (R_WB0 the start's rotation, ``rho`` =
  :data:`ROTATION_SCALE` m/rad; ``sigma`` = :data:`BOARD_SCALE` 1/m makes the board's
  motion dominate a state's distance, so that the trees grow towards board poses),
  constrained to the manifold where both TCPs are at their grasps on the board at g
  (co-dimension 12, manifold dimension 8: the board's pose and the two q7; the carry is
  planned as a board-pose path, and the joints in the state make each pose's IK a
  function of the state). The projection (:class:`BoardManifold`) keeps g and moves each
  arm's joints onto its grasp by differential IK from the state's joints
  (:func:`newton_ik`, the nearest solution for states near the manifold), or, where
  that does not converge (states far from the manifold, e.g. random samples), takes the
  analytical IK solution (:func:`bimanual.core.kinematics.inverse_kinematics`) nearest
  to them at q7 values around the state's. OMPL plans this as a constrained problem, a
  ``ProjectedStateSpace`` whose constraint projects that way; OMPL's own geodesic check
  (a projected step no longer than ``lambda`` times the step) rejects jumps, and
  :meth:`MotionScene.segment` rejects a joint change of more than ``branch_jump_rad``
  between samples. Position bounds of g: the box around the start and goal board
  positions grown by :data:`BOARD_BOX_MARGIN_M`.

Followed carries (:func:`follow_paths`): the board moves on a straight line (position,
and rotation about a fixed axis) to a goal pose while the holders' joints follow by IK
continuation (:meth:`MotionScene._track`: differential IK from sample to sample, samples
at most :data:`BOARD_STEP` apart, plus a small null-space step towards the middle of the
joint ranges); the joints at the goal are where the continuation arrives. This is how
the baselines move the board in practice; the constrained RRT is what they fall back on,
and it rarely connects (see below).

Followed trees (:func:`follow_tree`): where the straight followed carry fails (a joint
leaves its range on the way, typically an elbow folded near its limit), an RRT in the
board's pose space from the start: a sample is the goal (``goal_bias``) or a pose drawn
in the box around start and goal (grown by ``box_margin_m``) with a rotation a random
fraction of the way to the goal's plus Gaussian noise; the nearest node (the followed
carries' distance ``max(|dp|_inf, rho |v|)``) grows a followed carry of at most
``step_m`` towards it, kept if valid, its joints where the carry arrives; a node within
``connect_m`` of the goal tries the followed carry there. The first that arrives ends
the search, and the chain is shortened greedily (from each state, the farthest node
of the chain a followed carry reaches, batched). Unidirectional, since the goal's joints
are free; the budget is a count of samples (deterministic for a seed).

A state is valid when it is within the joint limits (the state space's bounds), on the
manifold (two holders: both TCPs within 1e-6 m / rad of their grasps) and collision-free
(:meth:`bimanual.core.collision.WorkcellCollisionModel.in_collision` with margin
``collision_margin_m``): holders close their fingers on the board and their grippers are
not checked against it (the grasp touches it by design), free arms open theirs fully and
are checked against everything. If an end configuration is closer than the margin (e.g.
an open gripper at the grasp it releases or takes), the margin of that motion is 0.

Search (:func:`plan_path`)
--------------------------
1. Direct connection: the straight segment from start to goal (two holders: its
   projection onto the manifold, i.e. the board moving on a straight line in position and
   rotation vector, the joints following), checked every ``check_step_rad`` of the
   largest change of a coordinate ([rad], and [m] for g). If it is free, no tree is
   grown. (A departure from plain RRT-Connect, which would grow its trees even then; with
   a free straight line it would return a longer, jagged path that shortcutting
   straightens again.)
2. Otherwise OMPL's ``RRTConnect`` with extension length ``range_rad``; motions between
   states are checked at OMPL's resolution, ``check_step_rad`` (the constrained space's
   step ``delta``). OMPL's generator is seeded (``ompl.util.RNG.setSeed``) before each
   run, and a run stops after ``max_checks`` validity checks (deterministic) or
   ``max_time_s`` of wall-clock time (a safeguard; reaching it makes the result depend on
   the machine's speed, and the motion fails); a projection counts as a check.
3. Shortcutting, seeded (numpy): ``shortcut_rounds`` random pairs of waypoints are joined
   by a straight (projected) segment where that is free, then a greedy pass joins each
   waypoint to the farthest later one it sees.
4. Every edge of the result is re-checked at ``check_step_rad`` (the same test as the
   direct connection); a path that fails it is not returned.

Known weakness: with two holders, OMPL's ``ConstrainedStateSpace.interpolate`` returns
the start unless the geodesic reaches the sampled state, and on this manifold (narrow,
with joint limits) it rarely does, so RRT-Connect's trees barely grow: a two-arm carry
that neither the straight segment nor a followed carry solves usually fails within its
budget. Reaches and one-holder carries (plain joint spaces) are solved as RRT-Connect
is meant to work.

Timing (:func:`time_parameterize`)
----------------------------------
Each edge of the path is timed rest to rest by TOPP-RA
(``pydrake.multibody.optimization.Toppra``), so the arm follows exactly the checked
segments and stops at each waypoint: a straight edge is a first-order-hold path, a
projected edge a cubic spline through its projected points (chord-length parameter).
Limits: ``TimingParams.velocity_fraction`` of :data:`bimanual.core.panda.V_MAX` and
``acceleration_fraction`` of :data:`bimanual.core.panda.A_MAX`. Toppra needs a plant
whose positions are the path's, so the path is lifted into a plant of one or two Pandas
(the shipped URDF; the fingers' positions held constant and unconstrained). The result is
sampled every ``sample_dt_s`` and at its end; for two holders the spline runs through
the joints of the projected points, and each sample's right arm is projected back onto
the manifold, the board following the left hand (:class:`FollowerProjection`: the spline
between projected points leaves it by micrometres).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from functools import cache

import numpy as np

from bimanual.core import kinematics
from bimanual.core.collision import WorkcellCollisionModel
from bimanual.core.panda import A_MAX, FINGER_TRAVEL, NUM_JOINTS, Q_MAX, Q_MIN, V_MAX
from bimanual.errors import BimanualError

ARMS = ("left", "right")
OPEN_FINGER_OPENING = 2.0 * FINGER_TRAVEL  # fully open fingers [m]
MANIFOLD_TOL = 1e-6  # TCP error accepted on the two-arm manifold [m, rad]
ROTATION_SCALE = 0.3  # rho of the board-pose coordinates g = sigma [p; rho v] [m/rad]
BOARD_SCALE = 10.0  # sigma: the weight of the board's motion in a state's distance [1/m]
BOARD_BOX_MARGIN_M = 0.3  # the box of board positions around start and goal, grown by [m]
RRT_LAMBDA = 6.0  # OMPL constrained-space lambda: a projected step may be this many steps long
Q7_WINDOW_RAD = 0.3  # a projection tries q7 within this of the state's [rad]
Q7_COUNT = 7  # q7 values a projection tries [-]
BOARD_STEP = 0.008  # largest change of a board coordinate between followed samples [m]
TRACK_CENTRING = 0.02  # null-space step to the joint-range middles per followed sample [-]
TRACK_PULL = 0.5  # null-space step to the straight joint path per segment sample [-]
_Q_MID = 0.5 * (Q_MIN + Q_MAX)


class MotionPlanningError(BimanualError):
    """No valid joint path was found (the message names the motion and why)."""


@dataclass(frozen=True)
class RRTParams:
    """Parameters of :func:`plan_path` (module docstring).

    Attributes:
        collision_margin_m: least signed distance of every checked pair [m].
        check_step_rad: largest joint change between two checked states [rad].
        range_rad: RRT-Connect's extension length (Euclidean in joint space) [rad].
        max_checks: validity checks of one RRT-Connect run [-].
        max_time_s: wall-clock limit of one RRT-Connect run [s].
        shortcut_rounds: random shortcut attempts [-].
        try_direct: try the straight segment before growing trees.
        branch_jump_rad: largest change of the right arm's joints between neighbouring
            projected states (two holders) [rad].
    """

    collision_margin_m: float = 0.005
    check_step_rad: float = 0.03
    range_rad: float = 0.6
    max_checks: int = 6000
    max_time_s: float = 20.0
    shortcut_rounds: int = 30
    try_direct: bool = True
    branch_jump_rad: float = 0.15

    def __post_init__(self):
        for name in ("check_step_rad", "range_rad", "max_time_s", "branch_jump_rad"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"RRTParams.{name} must be > 0, got {v}")
        if not self.collision_margin_m >= 0:
            raise ValueError(
                f"RRTParams.collision_margin_m must be >= 0, got {self.collision_margin_m}"
            )
        for name in ("max_checks", "shortcut_rounds"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 0:
                raise ValueError(f"RRTParams.{name} must be an integer >= 0, got {v}")


@dataclass(frozen=True)
class PoseTreeParams:
    """Parameters of :func:`follow_tree` (module docstring, "Followed trees").

    Attributes:
        iterations: samples drawn (each grows at most one edge) [-].
        step_m: longest edge, in the followed carries' board distance
            ``max(|dp|_inf, rho |v|)`` [m].
        goal_bias: fraction of the samples that are the goal pose [-].
        connect_m: a new node this near the goal tries the followed carry to it [m].
        box_margin_m: positions are drawn in the box around start and goal grown by [m].
        rotation_noise_rad: standard deviation of the rotation drawn about the
            interpolated one (per axis of a rotation vector) [rad].
    """

    iterations: int = 400
    step_m: float = 0.08
    goal_bias: float = 0.2
    connect_m: float = 0.3
    box_margin_m: float = 0.3
    rotation_noise_rad: float = 0.8

    def __post_init__(self):
        if self.iterations < 1:
            raise ValueError(f"PoseTreeParams.iterations must be >= 1, got {self.iterations}")
        for name in ("step_m", "connect_m", "box_margin_m"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"PoseTreeParams.{name} must be > 0, got {v}")
        if not 0.0 <= self.goal_bias <= 1.0:
            raise ValueError(f"PoseTreeParams.goal_bias must be in [0, 1], got {self.goal_bias}")
        if not (np.isfinite(self.rotation_noise_rad) and self.rotation_noise_rad >= 0):
            raise ValueError("PoseTreeParams.rotation_noise_rad must be >= 0")


@dataclass(frozen=True)
class TimingParams:
    """Limits and sampling of :func:`time_parameterize`.

    Attributes:
        velocity_fraction: fraction of the Panda's joint velocity limits used [-].
        acceleration_fraction: fraction of its joint acceleration limits used [-].
        sample_dt_s: sampling period of the timed path [s].
    """

    velocity_fraction: float = 0.5
    acceleration_fraction: float = 0.5
    sample_dt_s: float = 0.02

    def __post_init__(self):
        for name in ("velocity_fraction", "acceleration_fraction"):
            v = getattr(self, name)
            if not (0.0 < v <= 1.0):
                raise ValueError(f"TimingParams.{name} must lie in (0, 1], got {v}")
        if not (np.isfinite(self.sample_dt_s) and self.sample_dt_s > 0):
            raise ValueError(f"TimingParams.sample_dt_s must be > 0, got {self.sample_dt_s}")


# ---------------------------------------------------------------------------------------
# What a motion is checked against
# ---------------------------------------------------------------------------------------


def _inv(X: np.ndarray) -> np.ndarray:
    Xi = np.zeros_like(X)
    R = X[..., :3, :3]
    Xi[..., :3, :3] = np.swapaxes(R, -1, -2)
    Xi[..., :3, 3] = -np.einsum("...ji,...j->...i", R, X[..., :3, 3])
    Xi[..., 3, 3] = 1.0
    return Xi


def _rotation_vectors(R: np.ndarray) -> np.ndarray:
    """Rotation vectors (..., 3) of rotations (..., 3, 3) (robust away from pi)."""
    axial = 0.5 * np.stack(
        (R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]),
        axis=-1,
    )
    s = np.linalg.norm(axial, axis=-1, keepdims=True)
    c = 0.5 * (np.trace(R, axis1=-2, axis2=-1)[..., None] - 1.0)
    angle = np.arctan2(s, c)
    scale = np.where(s > 1e-12, angle / np.maximum(s, 1e-300), 1.0)
    return axial * scale


class FollowerProjection:
    """The two-holder manifold: the right arm's joints as a function of the left's.

    The board follows the left TCP, ``X_WB = X_WBase_L FK(q_L) X_BG_L^-1``; the right TCP
    must be at ``X_WB X_BG_R``. :meth:`project` keeps ``q_L`` and moves the right joints
    onto their grasp by :func:`newton_ik` (used on timed samples, micrometres off).

    Args:
        X_WBase: {"left", "right"}: base poses (4, 4).
        X_BG: {"left", "right"}: the grasps (4, 4).
        branch_jump_rad: a projection that moves the right joints farther than this (the
            largest joint change) fails [rad].
    """

    def __init__(self, X_WBase, X_BG, branch_jump_rad: float):
        self.X_WBase_L = np.asarray(X_WBase["left"], float)
        self.X_RightBase_W = _inv(np.asarray(X_WBase["right"], float))
        self.X_GL_B = _inv(np.asarray(X_BG["left"], float))
        self.X_BG_R = np.asarray(X_BG["right"], float)
        self.jump = float(branch_jump_rad)

    def board(self, q_left: np.ndarray) -> np.ndarray:
        """X_WB (..., 4, 4) for left joints (..., 7)."""
        return self.X_WBase_L @ kinematics.forward_kinematics(q_left) @ self.X_GL_B

    def right_target(self, q_left: np.ndarray) -> np.ndarray:
        """The right TCP's required pose in its base, (..., 4, 4)."""
        return self.X_RightBase_W @ self.board(q_left) @ self.X_BG_R

    def error(self, Q: np.ndarray) -> np.ndarray:
        """(m, 6) the right TCP's error [position; rotation vector] for states (m, 14)."""
        X_T = self.right_target(Q[:, :NUM_JOINTS])
        X_R = kinematics.forward_kinematics(Q[:, NUM_JOINTS:])
        dp = X_R[:, :3, 3] - X_T[:, :3, 3]
        dR = _rotation_vectors(np.swapaxes(X_T[:, :3, :3], -1, -2) @ X_R[:, :3, :3])
        return np.concatenate((dp, dR), axis=-1)

    def project(self, Q: np.ndarray):
        """Projected states (m, 14) and whether each projection succeeded (m,): the right
        joints by :func:`newton_ik` from the given ones (the nearest solution for states
        near the manifold), rejected if they move by more than ``branch_jump_rad``."""
        Q = np.array(Q, dtype=float, copy=True).reshape(-1, 2 * NUM_JOINTS)
        q, ok = newton_ik(self.right_target(Q[:, :NUM_JOINTS]), Q[:, NUM_JOINTS:])
        ok &= np.max(np.abs(q - Q[:, NUM_JOINTS:]), axis=-1) <= self.jump
        Q[ok, NUM_JOINTS:] = q[ok]
        return Q, ok


class BoardManifold:
    """The two-holder carry's manifold over states ``x = [g, q_left, q_right]`` (20,).

    ``g = [p_WB; rho v]`` (module docstring); both TCPs must be at ``X_WB(g) X_BG``.
    :meth:`project` keeps g and each arm's q7 and solves the other joints analytically,
    on the branch nearest to the state's.

    Args:
        X_WBase: {"left", "right"}: base poses (4, 4).
        X_BG: {"left", "right"}: the grasps (4, 4).
        R_WB0: (3, 3) the rotation that g's rotation vector is relative to.
    """

    def __init__(self, X_WBase, X_BG, R_WB0):
        self.X_BaseW = {a: _inv(np.asarray(X_WBase[a], float)) for a in ARMS}
        self.X_BG = {a: np.asarray(X_BG[a], float) for a in ARMS}
        self.R0 = np.asarray(R_WB0, float)

    def pose(self, g: np.ndarray) -> np.ndarray:
        """X_WB (m, 4, 4) of coordinates g (m, 6)."""
        from scipy.spatial.transform import Rotation

        g = np.asarray(g, float).reshape(-1, 6) / BOARD_SCALE
        X = np.zeros((g.shape[0], 4, 4))
        X[:, :3, :3] = Rotation.from_rotvec(g[:, 3:] / ROTATION_SCALE).as_matrix() @ self.R0
        X[:, :3, 3] = g[:, :3]
        X[:, 3, 3] = 1.0
        return X

    def coordinates(self, X_WB: np.ndarray) -> np.ndarray:
        """g (m, 6) of board poses (m, 4, 4)."""
        from scipy.spatial.transform import Rotation

        X = np.asarray(X_WB, float).reshape(-1, 4, 4)
        v = Rotation.from_matrix(X[:, :3, :3] @ self.R0.T).as_rotvec()
        return BOARD_SCALE * np.concatenate((X[:, :3, 3], ROTATION_SCALE * v), axis=-1)

    def targets(self, g: np.ndarray) -> dict[str, np.ndarray]:
        """Each arm's required TCP pose in its base, {arm: (m, 4, 4)}."""
        X_WB = self.pose(g)
        return {a: self.X_BaseW[a] @ X_WB @ self.X_BG[a] for a in ARMS}

    def error(self, Q: np.ndarray) -> np.ndarray:
        """(m, 12) both TCPs' errors [position; rotation vector] for states (m, 20)."""
        Q = np.asarray(Q, float).reshape(-1, 20)
        T = self.targets(Q[:, :6])
        out = []
        for k, a in enumerate(ARMS):
            X = kinematics.forward_kinematics(Q[:, 6 + 7 * k : 13 + 7 * k])
            dp = X[:, :3, 3] - T[a][:, :3, 3]
            dR = _rotation_vectors(np.swapaxes(T[a][:, :3, :3], -1, -2) @ X[:, :3, :3])
            out += [dp, dR]
        return np.concatenate(out, axis=-1)

    def project(self, Q: np.ndarray, window: float = Q7_WINDOW_RAD, count: int = Q7_COUNT):
        """Projected states (m, 20) and whether each projection succeeded (m,): each arm's
        joints by :func:`newton_ik` from the state's (continuity for states near the
        manifold), else its IK solution nearest to them among q7 +- ``window``
        (:func:`nearest_solutions`; for states far from it, e.g. random samples)."""
        Q = np.array(Q, dtype=float, copy=True).reshape(-1, 20)
        T = self.targets(Q[:, :6])
        ok = np.ones(Q.shape[0], dtype=bool)
        for k, a in enumerate(ARMS):
            sl = slice(6 + 7 * k, 13 + 7 * k)
            q, good = newton_ik(T[a], Q[:, sl], iterations=8)
            bad = np.flatnonzero(~good)
            if bad.size:
                q2, good2 = nearest_solutions(T[a][bad], Q[bad, sl], window, count)
                q[bad], good[bad] = q2, good2
            Q[good, sl] = q[good]
            ok &= good
        return Q, ok


def nearest_solutions(X_BaseTcp: np.ndarray, q_ref: np.ndarray, window: float = Q7_WINDOW_RAD,
                      count: int = Q7_COUNT):  # fmt: skip
    """Per pose, the IK solution nearest to a reference (largest joint change).

    Args:
        X_BaseTcp: (m, 4, 4) TCP poses in the base.
        q_ref: (m, 7) references [rad]; q7 is tried at ``count`` values in
            ``q_ref[:, 6] +- window`` (one value, the reference's, if ``count`` is 1).
        window: [rad].

    Returns:
        q (m, 7) [rad] (the reference where none exists) and ok (m,).
    """
    X = np.asarray(X_BaseTcp, float).reshape(-1, 4, 4)
    q_ref = np.asarray(q_ref, float).reshape(-1, NUM_JOINTS)
    offsets = np.linspace(-window, window, count) if count > 1 else np.zeros(1)
    q7 = q_ref[:, 6:7] + offsets  # (m, c)
    sols = kinematics.inverse_kinematics(X[:, None], q7, q_ref[:, None, 0])  # (m, c, 4, 7)
    sols = sols.reshape(X.shape[0], -1, NUM_JOINTS)
    d = np.max(np.abs(sols - q_ref[:, None, :]), axis=-1)
    d = np.where(np.isnan(d), np.inf, d)
    j = np.argmin(d, axis=-1)
    ok = np.isfinite(d[np.arange(len(j)), j])
    q = np.where(ok[:, None], sols[np.arange(len(j)), j], q_ref)
    return q, ok


def newton_ik(X_BaseTcp: np.ndarray, q0: np.ndarray, iterations: int = 12, tol: float = 1e-10,
              centring: float = 0.0, toward: np.ndarray | None = None):  # fmt: skip
    """Differential (Newton) IK of the 7 joints from ``q0``: the solution reached by
    least-squares steps ``dq = J^+ e`` (e the TCP's pose error [rotation vector;
    position] in the base, J the geometric Jacobian, ``J^+ = J^T (J J^T)^-1``), the
    minimum-norm motion to the target for small errors. With ``centring`` > 0 the first
    step also moves in the Jacobian's null space towards ``toward`` (default the middle
    of the joint ranges), ``(I - J^+ J) centring (toward - q)`` (the self-motion that keeps
    a continuation away from its joint limits, or on a reference path).

    Args:
        X_BaseTcp: (m, 4, 4) targets; q0: (m, 7) starts [rad].
        centring: fraction of the way to ``toward`` of the null-space step [-].
        toward: (m, 7) joints the null-space step heads for (default the range middles).

    Returns:
        q (m, 7) and ok (m,): converged (error below ``tol`` [m, rad]) within the joint
        limits.
    """
    X_T = np.asarray(X_BaseTcp, float).reshape(-1, 4, 4)
    q = np.array(q0, dtype=float, copy=True).reshape(-1, NUM_JOINTS)
    err = np.full(q.shape[0], np.inf)
    active = np.ones(q.shape[0], dtype=bool)
    first = True
    for _ in range(iterations):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        X, J = kinematics.pose_and_jacobian(q[idx])
        e = np.concatenate(
            (_rotation_vectors(X_T[idx, :3, :3] @ np.swapaxes(X[:, :3, :3], -1, -2)),
             X_T[idx, :3, 3] - X[:, :3, 3]),
            axis=-1,
        )  # fmt: skip
        err[idx] = np.max(np.abs(e), axis=-1)
        done = err[idx] <= tol
        active[idx[done]] = False
        idx, J, e = idx[~done], J[~done], e[~done]
        if idx.size == 0:
            break
        JJt = J @ np.swapaxes(J, -1, -2) + 1e-12 * np.eye(6)
        dq = np.einsum("nji,nj->ni", J, np.linalg.solve(JJt, e[..., None])[..., 0])
        if centring > 0.0 and first:
            goal = _Q_MID if toward is None else np.asarray(toward, float).reshape(-1, 7)[idx]
            z = centring * (goal - q[idx])
            Jz = np.einsum("nij,nj->ni", J, z)
            dq += z - np.einsum("nji,nj->ni", J, np.linalg.solve(JJt, Jz[..., None])[..., 0])
        first = False
        q[idx] += dq
    ok = (err <= tol) & np.all((q > Q_MIN) & (q < Q_MAX), axis=-1)
    return q, ok


class MotionScene:
    """One motion's planning problem: which joints move, what stands still, the board.

    Use :meth:`reach` or :meth:`carry` to make one. A state is the moving arms' joints,
    concatenated in the order of ``moving`` (left first); for two holders it is
    ``[g, q_left, q_right]`` on a :class:`BoardManifold`.

    Attributes:
        kind: ``"reach"`` or ``"carry"``.
        moving: the arms whose joints move.
        holders: the arms that hold the board.
        q_fixed: per arm, the joints of an arm that does not move.
        X_WB: the board's pose when it stands still (reach), else None.
        X_BG: per holder, its grasp.
        manifold: the two-holder manifold (:class:`BoardManifold`) or None.
        follower: the two-holder leader-follower projection (:class:`FollowerProjection`)
            that fixes timed samples, or None.
        dim: the state's dimension; lower, upper: its bounds.
        margin: the collision margin in force [m].
        checks: states checked and projections made so far.
    """

    def __init__(self, kind, collision, thickness, moving, holders, q_fixed, X_WB, X_BG,
                 margin):  # fmt: skip
        self.kind = kind
        self.collision: WorkcellCollisionModel = collision
        self.thickness = float(thickness)
        self.moving = tuple(moving)
        self.holders = tuple(holders)
        self.q_fixed = {a: np.asarray(q, float) for a, q in q_fixed.items()}
        self.X_WB = None if X_WB is None else np.asarray(X_WB, float)
        self.X_BG = {a: np.asarray(X, float) for a, X in X_BG.items()}
        self.margin = float(margin)
        self.openings = tuple(
            self.thickness if a in self.holders else OPEN_FINGER_OPENING for a in ARMS
        )
        self.manifold: BoardManifold | None = None
        self.follower: FollowerProjection | None = None
        self.offset = 0  # index of the first joint in a state
        self.njoints = NUM_JOINTS * len(self.moving)
        self.dim = self.njoints
        self.lower = np.tile(Q_MIN, len(self.moving))
        self.upper = np.tile(Q_MAX, len(self.moving))
        self.branch_jump = RRTParams.branch_jump_rad
        self.checks = 0

    @classmethod
    def reach(cls, collision, thickness, arm, q_other, X_WB, holders, X_BG, margin):
        """The free ``arm`` moves; the other arm stands at ``q_other``, the board at X_WB,
        held by ``holders`` with grasps ``X_BG``."""
        other = "right" if arm == "left" else "left"
        if arm in holders:
            raise ValueError(f"the {arm} arm holds the board; it cannot reach")
        return cls("reach", collision, thickness, (arm,), holders, {other: q_other}, X_WB,
                   X_BG, margin)  # fmt: skip

    @classmethod
    def carry(cls, collision, thickness, holders, X_BG, q_free, margin, branch_jump_rad=0.15,
              X_WB_ends=None):  # fmt: skip
        """The holders move the board with their grasps ``X_BG``; free arms stand at
        ``q_free`` ({arm: q}). With two holders, ``X_WB_ends`` (start and goal board
        poses) bound the board's positions and fix g's reference rotation."""
        holders = tuple(a for a in ARMS if a in holders)
        if not holders:
            raise ValueError("a carry needs an arm that holds the board")
        scene = cls("carry", collision, thickness, holders, holders, q_free, None, X_BG, margin)
        if len(holders) == 2:
            if X_WB_ends is None:
                raise ValueError("a two-arm carry needs its start and goal board poses")
            X0, X1 = (np.asarray(X, float) for X in X_WB_ends)
            scene.manifold = BoardManifold(collision.X_WBase, X_BG, X0[:3, :3])
            scene.follower = FollowerProjection(collision.X_WBase, X_BG, branch_jump_rad)
            g = scene.manifold.coordinates(np.stack((X0, X1)))
            lo = np.minimum(g[0, :3], g[1, :3]) - BOARD_SCALE * BOARD_BOX_MARGIN_M
            hi = np.maximum(g[0, :3], g[1, :3]) + BOARD_SCALE * BOARD_BOX_MARGIN_M
            rot = np.full(3, BOARD_SCALE * ROTATION_SCALE * np.pi)
            scene.offset = 6
            scene.dim = 6 + scene.njoints
            scene.lower = np.r_[lo, -rot, scene.lower]
            scene.upper = np.r_[hi, rot, scene.upper]
        scene.branch_jump = float(branch_jump_rad)
        return scene

    # States ---------------------------------------------------------------------------

    def joints(self, Q: np.ndarray) -> np.ndarray:
        """The joint part (m, njoints) of states (m, dim)."""
        return np.asarray(Q, float).reshape(-1, self.dim)[:, self.offset :]

    def split(self, J: np.ndarray) -> dict[str, np.ndarray]:
        """Both arms' joints {arm: (m, 7)} for joint parts (m, njoints)."""
        J = np.asarray(J, float).reshape(-1, self.njoints)
        out = {}
        for a in ARMS:
            if a in self.moving:
                k = self.moving.index(a)
                out[a] = J[:, k * NUM_JOINTS : (k + 1) * NUM_JOINTS]
            else:
                out[a] = np.broadcast_to(self.q_fixed[a], (J.shape[0], NUM_JOINTS))
        return out

    def state(self, q: dict[str, np.ndarray]) -> np.ndarray:
        """The state (dim,) of a configuration {arm: (7,)}."""
        J = np.concatenate([np.asarray(q[a], float) for a in self.moving])
        if self.manifold is None:
            return J
        X_WB = self.board_of_joints(J[None])[0]
        return np.r_[self.manifold.coordinates(X_WB)[0], J]

    def board_of_joints(self, J: np.ndarray) -> np.ndarray:
        """Board poses (m, 4, 4) for joint parts (m, njoints): still in a reach, following
        the first holder's hand in a carry."""
        J = np.asarray(J, float).reshape(-1, self.njoints)
        if self.kind == "reach":
            return np.broadcast_to(self.X_WB, (J.shape[0], 4, 4))
        lead = self.holders[0]
        q = self.split(J)[lead]
        X_WBase = self.collision.X_WBase[lead]
        return X_WBase @ kinematics.forward_kinematics(q) @ _inv(self.X_BG[lead])

    def board(self, Q: np.ndarray) -> np.ndarray:
        """Board poses (m, 4, 4) along states (m, dim)."""
        Q = np.asarray(Q, float).reshape(-1, self.dim)
        if self.manifold is not None:
            return self.manifold.pose(Q[:, :6])
        return self.board_of_joints(Q)

    def project(self, Q: np.ndarray):
        """States projected onto the manifold (identity without one) and success (m,)."""
        Q = np.asarray(Q, float).reshape(-1, self.dim)
        if self.manifold is None:
            return Q.copy(), np.ones(Q.shape[0], dtype=bool)
        self.checks += Q.shape[0]
        return self.manifold.project(Q)

    def valid(self, Q: np.ndarray) -> np.ndarray:
        """(m,) whether states (m, dim) are within the bounds, on the manifold and
        collision-free (module docstring)."""
        Q = np.asarray(Q, float).reshape(-1, self.dim)
        self.checks += Q.shape[0]
        ok = np.all((Q > self.lower) & (Q < self.upper), axis=-1)
        if self.manifold is not None and Q.shape[0]:
            err = np.max(np.abs(self.manifold.error(Q)), axis=-1)
            ok &= err <= MANIFOLD_TOL
        idx = np.flatnonzero(ok)
        if idx.size:
            q = self.split(self.joints(Q[idx]))
            hit = self.collision.in_collision(
                q["left"], q["right"], self.board(Q[idx]), held_by=self.holders,
                finger_openings=self.openings, margin=self.margin,
            )  # fmt: skip
            ok[idx[hit]] = False
        return ok

    def valid_joints(self, J: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(m,) whether joint parts (m, njoints) are within the limits and collision-free
        at ``margin``, the board still (reach) or following the first holder (carry)."""
        J = np.asarray(J, float).reshape(-1, self.njoints)
        lo, hi = self.lower[self.offset :], self.upper[self.offset :]
        ok = np.all((J >= lo) & (J <= hi), axis=-1)
        q = self.split(J)
        hit = self.collision.in_collision(
            q["left"], q["right"], self.board_of_joints(J), held_by=self.holders,
            finger_openings=self.openings, margin=margin,
        )  # fmt: skip
        return ok & ~hit

    def segment(self, a: np.ndarray, b: np.ndarray, step: float):
        """The straight segment from state a to b, sampled so that no coordinate changes by
        more than ``step`` between samples: (k, dim) states with a and b at the ends, or
        None. With two holders the board moves on the straight line of g (samples at most
        :data:`BOARD_STEP` apart) and the joints follow by IK continuation
        (:meth:`_track`); None if that fails or arrives farther than 2 steps from b's
        joints.
        """
        a, b = np.asarray(a, float), np.asarray(b, float)
        n = max(1, int(math.ceil(np.max(np.abs(b - a)) / step)))
        if self.manifold is None:
            s = np.linspace(0.0, 1.0, n + 1)[:, None]
            return a + s * (b - a)
        n = max(n, int(math.ceil(np.max(np.abs(b[:6] - a[:6])) / (BOARD_SCALE * BOARD_STEP))))
        G = a[:6] + np.linspace(0.0, 1.0, n + 1)[:, None] * (b[:6] - a[:6])
        T = self.manifold.targets(G)
        J0, J1 = self.split(self.joints(a)), self.split(self.joints(b))
        J = self._track(T, {h: J0[h][0] for h in ARMS}, step, {h: J1[h][0] for h in ARMS})
        if J is None:
            return None
        if any(np.max(np.abs(J[h][-1] - J1[h][0])) > 2.0 * step for h in ARMS):
            return None
        P = np.concatenate((G, J["left"], J["right"]), axis=-1)
        P[0], P[-1] = a, b
        return P

    def _track(self, T: dict, q0: dict, step: float, q1: dict | None = None):
        """IK continuation of the holders along TCP targets {arm: (n+1, 4, 4)} from joints
        q0 ({arm: (7,)}): each sample's joints by :func:`newton_ik` from the previous
        sample's (the minimum-norm motion of all seven joints, plus a null-space step
        towards the joint-range middles, :data:`TRACK_CENTRING`, or, given the end joints
        ``q1``, towards the straight joint path from q0 to q1, :data:`TRACK_PULL`);
        {arm: (n+1, 7)}, or None where it does not converge, leaves the joint limits, or
        a joint changes by more than ``branch_jump_rad`` between samples."""
        lim = self.branch_jump
        n = next(iter(T.values())).shape[0] - 1
        J = {h: np.empty((n + 1, NUM_JOINTS)) for h in T}
        for h in T:
            J[h][0] = q0[h]
        self.checks += n
        arms = list(T)
        X = np.stack([T[h] for h in arms], axis=1)  # (n+1, arms, 4, 4)
        q = np.stack([np.asarray(q0[h], float) for h in arms])
        for k in range(1, n + 1):
            if q1 is None:
                q_new, ok = newton_ik(X[k], q, centring=TRACK_CENTRING)
            else:
                ref = np.stack([q0[h] + (k / n) * (q1[h] - q0[h]) for h in arms])
                q_new, ok = newton_ik(X[k], q, centring=TRACK_PULL, toward=ref)
            if not ok.all() or np.max(np.abs(q_new - q)) > lim:
                return None
            q = q_new
            for i, h in enumerate(arms):
                J[h][k] = q[i]
        return J

    def follow(self, a: np.ndarray, X_WB_goals: np.ndarray) -> list[np.ndarray | None]:
        """Carries whose board moves on a straight line (position, and rotation about a
        fixed axis) from state a's pose to each of ``X_WB_goals`` (P, 4, 4), the holders'
        joints following by IK continuation from a's (:meth:`_track`, batched over the
        goals; each goal's joints are where its continuation arrives). Per goal: the
        states (k, dim), samples at most :data:`BOARD_STEP` apart, or None where the
        continuation fails. Validity is the caller's (:meth:`valid_joints`)."""
        from scipy.spatial.transform import Rotation

        if self.kind != "carry":
            raise ValueError("follow is for carries")
        a = np.asarray(a, float)
        X0 = self.board(a[None])[0]
        X1 = np.asarray(X_WB_goals, float).reshape(-1, 4, 4)
        P = X1.shape[0]
        v = Rotation.from_matrix(X1[:, :3, :3] @ X0[:3, :3].T).as_rotvec()  # (P, 3)
        dp = X1[:, :3, 3] - X0[:3, 3]
        dist = np.maximum(np.max(np.abs(dp), axis=-1), ROTATION_SCALE * np.linalg.norm(v, axis=-1))
        n = max(1, int(math.ceil(np.max(dist) / BOARD_STEP)))
        s = np.linspace(0.0, 1.0, n + 1)
        X = np.tile(np.eye(4), (P, n + 1, 1, 1))
        R = Rotation.from_rotvec((s[None, :, None] * v[:, None, :]).reshape(-1, 3)).as_matrix()
        X[:, :, :3, :3] = (R @ X0[:3, :3]).reshape(P, n + 1, 3, 3)
        X[:, :, :3, 3] = X0[:3, 3] + s[None, :, None] * dp[:, None, :]
        J0 = self.split(self.joints(a))
        T = {h: _inv(self.collision.X_WBase[h]) @ X @ self.X_BG[h] for h in self.holders}
        J, alive = self._track_many(T, {h: J0[h][0] for h in self.holders})
        out: list[np.ndarray | None] = []
        for p in range(P):
            if not alive[p]:
                out.append(None)
                continue
            joints = np.concatenate([J[h][p] for h in self.moving], axis=-1)
            if self.manifold is not None:
                joints = np.concatenate((self.manifold.coordinates(X[p]), joints), axis=-1)
            out.append(joints)
        return out

    def _track_many(self, T: dict, q0: dict):
        """:meth:`_track` for P target sequences at once, {arm: (P, n+1, 4, 4)}: joints
        {arm: (P, n+1, 7)} and which continuations succeeded (P,)."""
        arms = list(T)
        P, n1 = T[arms[0]].shape[:2]
        H = len(arms)
        X = np.stack([T[h] for h in arms], axis=2)  # (P, n+1, H, 4, 4)
        q = np.tile(np.stack([np.asarray(q0[h], float) for h in arms]), (P, 1, 1))  # (P, H, 7)
        J = np.empty((P, n1, H, NUM_JOINTS))
        J[:, 0] = q
        alive = np.ones(P, dtype=bool)
        self.checks += (n1 - 1) * P
        for k in range(1, n1):
            idx = np.flatnonzero(alive)
            if idx.size == 0:
                break
            q_new, ok = newton_ik(X[idx, k].reshape(-1, 4, 4), q[idx].reshape(-1, NUM_JOINTS),
                                  centring=TRACK_CENTRING)  # fmt: skip
            q_new = q_new.reshape(idx.size, H, NUM_JOINTS)
            ok = ok.reshape(idx.size, H).all(axis=-1)
            ok &= np.max(np.abs(q_new - q[idx]), axis=(-1, -2)) <= self.branch_jump
            alive[idx[~ok]] = False
            q[idx[ok]] = q_new[ok]
            J[idx[ok], k] = q_new[ok]
        return {h: J[:, :, i] for i, h in enumerate(arms)}, alive

    def segment_free(self, a, b, step: float) -> bool:
        """Whether :meth:`segment` exists and its inner samples are valid (the ends are
        the caller's)."""
        Q = self.segment(a, b, step)
        if Q is None:
            return False
        return len(Q) <= 2 or bool(np.all(self.valid(Q[1:-1])))


# ---------------------------------------------------------------------------------------
# The search
# ---------------------------------------------------------------------------------------


@dataclass
class PathResult:
    """A joint path (before timing).

    Attributes:
        pieces: the path's edges, each (k, dim) states as checked (a straight joint edge
            is its two ends; a projected or followed edge its dense samples).
        curved: per piece, whether it is a curve through its samples (else a line).
        direct: whether no tree was grown (the straight or followed path was free).
        rrt_states: states in OMPL's solution path before shortcutting (0 if direct).
        checks: validity checks and projections made by the search.
    """

    pieces: list[np.ndarray]
    curved: list[bool]
    direct: bool
    rrt_states: int = 0
    checks: int = 0

    @property
    def waypoints(self) -> np.ndarray:
        """(w, dim) the ends of the pieces."""
        return np.concatenate([self.pieces[0][:1]] + [p[-1:] for p in self.pieces])

    @property
    def end(self) -> np.ndarray:
        return self.pieces[-1][-1]


def _ompl_seed(seed: int) -> int:
    """OMPL's seed (1 .. 2^31 - 1) for ``seed``."""
    return 1 + int(np.random.SeedSequence(int(seed)).generate_state(1)[0]) % (2**31 - 2)


def _ompl_rrt_connect(scene: MotionScene, start, goal, params: RRTParams, seed: int):
    """OMPL RRT-Connect from start to goal; (w, dim) vertex states or None."""
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    n = scene.dim
    level = ou.getLogLevel()
    ou.setLogLevel(ou.LOG_NONE)
    try:
        ou.RNG.setSeed(_ompl_seed(seed))
        space = ob.RealVectorStateSpace(n)
        bounds = ob.RealVectorBounds(n)
        for i in range(n):
            bounds.setLow(i, float(scene.lower[i]))
            bounds.setHigh(i, float(scene.upper[i]))
        space.setBounds(bounds)
        checks0 = scene.checks
        if scene.manifold is not None:
            constraint = _ompl_constraint(ob, scene)
            css = ob.ProjectedStateSpace(space, constraint)
            si = ob.ConstrainedSpaceInformation(css)
            css.setDelta(params.check_step_rad)
            css.setLambda(RRT_LAMBDA)

            def read(s):
                return np.array([css.getValueAddressAtIndex(s, i) for i in range(n)])

            def alloc(x):
                st = css.allocState()
                st.copy([float(v) for v in x])
                return st

        else:
            constraint = None
            si = ob.SpaceInformation(space)
            # Resolution as a fraction of the space's extent; a Euclidean step of
            # check_step bounds every joint's change by check_step.
            si.setStateValidityCheckingResolution(params.check_step_rad / space.getMaximumExtent())

            def read(s):
                return np.array([s[i] for i in range(n)])

            def alloc(x):
                st = space.allocState()
                for i, v in enumerate(x):
                    st[i] = float(v)
                return st

        ss = og.SimpleSetup(si)
        ss.setStateValidityChecker(lambda s: bool(scene.valid(read(s)[None])[0]))
        ss.setStartAndGoalStates(alloc(start), alloc(goal))
        planner = og.RRTConnect(si)
        planner.setRange(params.range_rad)
        ss.setPlanner(planner)
        ss.setup()
        t_end = time.perf_counter() + params.max_time_s

        def stop() -> bool:
            return scene.checks - checks0 > params.max_checks or time.perf_counter() > t_end

        status = ss.solve(ob.PlannerTerminationCondition(stop))
        if str(status) != "Exact solution":
            return None
        path = ss.getSolutionPath()
        W = np.array([read(path.getState(i)) for i in range(path.getStateCount())])
        if scene.manifold is not None and not _edges_free(scene, W, params):
            path.interpolate()  # OMPL's own geodesic states between the vertices
            W = np.array([read(path.getState(i)) for i in range(path.getStateCount())])
        del constraint
        return W
    finally:
        ou.setLogLevel(level)


def _ompl_constraint(ob, scene: MotionScene):
    """An OMPL Constraint whose projection is the scene's BoardManifold's."""
    manifold = scene.manifold

    class _Grasps(ob.Constraint):
        def __init__(self):
            super().__init__(scene.dim, 12, MANIFOLD_TOL)

        def function(self, x, out):
            out[:] = manifold.error(np.asarray(x, float)[None])[0]

        def project(self, x):
            P, ok = scene.project(np.asarray(x, float)[None])
            if not ok[0]:
                return False
            x[:] = P[0]
            return True

    return _Grasps()


def _edges_free(scene: MotionScene, W: np.ndarray, params: RRTParams) -> bool:
    return all(
        scene.segment_free(a, b, params.check_step_rad) for a, b in zip(W[:-1], W[1:], strict=True)
    )


def _shortcut(scene: MotionScene, W: np.ndarray, params: RRTParams, rng) -> np.ndarray:
    """Seeded random shortcuts, then a greedy pass (module docstring)."""
    W = list(W)
    step = params.check_step_rad
    for _ in range(params.shortcut_rounds):
        if len(W) <= 2:
            break
        i, j = sorted(rng.choice(len(W), size=2, replace=False))
        if j - i < 2:
            continue
        if scene.segment_free(W[i], W[j], step):
            W = W[: i + 1] + W[j:]
    out = [W[0]]
    i = 0
    while i < len(W) - 1:
        j = len(W) - 1
        while j > i + 1 and not scene.segment_free(W[i], W[j], step):
            j -= 1
        out.append(W[j])
        i = j
    return np.array(out)


def _check_ends(scene: MotionScene, states: np.ndarray, what: str) -> None:
    ok = scene.valid(states)
    if not ok.all() and scene.margin > 0:
        scene.margin = 0.0  # an end configuration closer than the margin (module doc)
        ok = scene.valid(states)
    if not ok.all():
        which = "start" if not ok[0] else "goal"
        raise MotionPlanningError(f"{what}: the {which} configuration is not valid "
                                  "(joint limits, manifold or collision)")  # fmt: skip


def _pieces(scene: MotionScene, W: np.ndarray, step: float):
    curved = scene.manifold is not None
    pieces = []
    for a, b in zip(W[:-1], W[1:], strict=True):
        P = np.stack((a, b)) if not curved else scene.segment(a, b, step)
        pieces.append(P)
    return pieces, [curved] * len(pieces)


def plan_path(scene: MotionScene, start, goal, *, seed: int = 0, params: RRTParams | None = None,
              what: str = "motion") -> PathResult:  # fmt: skip
    """A collision-free joint path from ``start`` to ``goal`` (states of ``scene``).

    Args:
        scene: the motion (:class:`MotionScene`).
        start, goal: (dim,) states.
        seed: seed of OMPL's generator and of the shortcutting.
        params: :class:`RRTParams`.
        what: the motion's name for error messages.

    Raises:
        MotionPlanningError: the start or goal is invalid, or no path was found within
            the limits.
    """
    params = RRTParams() if params is None else params
    step = params.check_step_rad
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    checks0 = scene.checks
    ends = np.stack((start, goal))
    _check_ends(scene, ends, what)
    if np.max(np.abs(goal - start)) == 0.0:
        return PathResult([ends], [False], True, 0, scene.checks - checks0)
    if params.try_direct and scene.segment_free(start, goal, step):
        pieces, curved = _pieces(scene, ends, step)
        return PathResult(pieces, curved, True, 0, scene.checks - checks0)
    W = _ompl_rrt_connect(scene, start, goal, params, seed)
    if W is None:
        raise MotionPlanningError(
            f"{what}: RRT-Connect found no path within {params.max_checks} checks"
        )
    n_rrt = len(W)
    W[0], W[-1] = start, goal
    rng = np.random.default_rng([int(seed), 7])
    W = _shortcut(scene, W, params, rng)
    if not _edges_free(scene, W, params):
        raise MotionPlanningError(f"{what}: the path found fails its dense check")
    pieces, curved = _pieces(scene, W, step)
    return PathResult(pieces, curved, False, n_rrt, scene.checks - checks0)


def follow_paths(scene: MotionScene, start, X_WB_goals, *, what: str = "carry"):
    """The carries on which the board moves on a straight line to each of ``X_WB_goals``
    and the holders' joints follow (:meth:`MotionScene.follow`), each a
    :class:`PathResult` if it is within the joint limits and collision-free (the scene's
    margin) at every sample, else None. Its end state (``PathResult.end``) is where the
    joints arrive.

    Raises:
        MotionPlanningError: the start is invalid.
    """
    start = np.asarray(start, float)
    _check_ends(scene, start[None], what)
    return [
        None if P is None else PathResult([P], [True], True, 0, len(P))
        for P in _valid_follows(scene, start, X_WB_goals)
    ]


def _valid_follows(scene: MotionScene, start: np.ndarray, X_WB_goals) -> list:
    """:meth:`MotionScene.follow` from ``start`` to each goal pose, each kept (its states)
    where it is within the joint limits and collision-free at the scene's margin at every
    sample after the start, else None."""
    return [
        None
        if P is None or not np.all(scene.valid_joints(scene.joints(P[1:]), scene.margin))
        else P
        for P in scene.follow(start, X_WB_goals)
    ]


def _pose_distance(X0: np.ndarray, X: np.ndarray) -> np.ndarray:
    """The followed carries' board distance ``max(|dp|_inf, rho |v|)`` from X0 (4, 4) to
    each of X (m, 4, 4) [m]."""
    from scipy.spatial.transform import Rotation

    X = np.asarray(X, float).reshape(-1, 4, 4)
    v = Rotation.from_matrix(X[:, :3, :3] @ X0[:3, :3].T).as_rotvec()
    dp = np.max(np.abs(X[:, :3, 3] - X0[:3, 3]), axis=-1)
    return np.maximum(dp, ROTATION_SCALE * np.linalg.norm(v, axis=-1))


def _toward(X0: np.ndarray, X1: np.ndarray, fraction: float) -> np.ndarray:
    """The pose ``fraction`` of the way from X0 to X1 on the followed carries' line."""
    from scipy.spatial.transform import Rotation

    v = Rotation.from_matrix(X1[:3, :3] @ X0[:3, :3].T).as_rotvec()
    X = np.eye(4)
    X[:3, :3] = Rotation.from_rotvec(fraction * v).as_matrix() @ X0[:3, :3]
    X[:3, 3] = X0[:3, 3] + fraction * (X1[:3, 3] - X0[:3, 3])
    return X


def follow_tree(
    scene: MotionScene,
    start,
    X_WB_goal,
    *,
    seed: int = 0,
    params: PoseTreeParams | None = None,
    what: str = "carry",
) -> PathResult:
    """A carry to board pose ``X_WB_goal`` made of followed carries (module docstring,
    "Followed trees"): an RRT in the board's pose space from the start whose edges are
    followed carries (the joints carried along), grown until a node reaches the goal by
    one; then shortened greedily. The joints at the goal are where the last edge
    arrives. Deterministic for a seed.

    Raises:
        MotionPlanningError: the start is invalid, or no node reached the goal within
            ``params.iterations`` samples.
    """
    from scipy.spatial.transform import Rotation

    params = PoseTreeParams() if params is None else params
    start = np.asarray(start, float)
    X_goal = np.asarray(X_WB_goal, float).reshape(4, 4)
    _check_ends(scene, start[None], what)
    checks0 = scene.checks
    rng = np.random.default_rng(seed)

    def edge(a: np.ndarray, X: np.ndarray) -> np.ndarray | None:
        return _valid_follows(scene, a, X[None])[0]

    X_start = scene.board(start[None])[0]
    nodes = [start]
    poses = [X_start]
    parent = [-1]
    edges: list[np.ndarray | None] = [None]
    lo = np.minimum(X_start[:3, 3], X_goal[:3, 3]) - params.box_margin_m
    hi = np.maximum(X_start[:3, 3], X_goal[:3, 3]) + params.box_margin_m
    v_goal = Rotation.from_matrix(X_goal[:3, :3] @ X_start[:3, :3].T).as_rotvec()
    reached = None
    for _ in range(params.iterations):
        if rng.random() < params.goal_bias:
            X_s = X_goal
        else:
            X_s = np.eye(4)
            rv = rng.random() * v_goal + rng.normal(0.0, params.rotation_noise_rad, 3)
            X_s[:3, :3] = Rotation.from_rotvec(rv).as_matrix() @ X_start[:3, :3]
            X_s[:3, 3] = rng.uniform(lo, hi)
        d = _pose_distance(X_s, np.array(poses))
        i = int(np.argmin(d))
        X_new = X_s if d[i] <= params.step_m else _toward(poses[i], X_s, params.step_m / d[i])
        P = edge(nodes[i], X_new)
        if P is None:
            continue
        nodes.append(P[-1])
        poses.append(scene.board(P[-1:])[0])
        parent.append(i)
        edges.append(P)
        k = len(nodes) - 1
        gap = float(_pose_distance(X_goal, poses[k][None])[0])
        if gap <= 1e-9:
            reached = k
            break
        if gap <= params.connect_m:
            P = edge(nodes[k], X_goal)
            if P is not None:
                nodes.append(P[-1])
                poses.append(X_goal)
                parent.append(k)
                edges.append(P)
                reached = len(nodes) - 1
                break
    if reached is None:
        raise MotionPlanningError(
            f"{what}: no followed-carry tree reached the goal within {params.iterations} samples"
        )
    chain = []
    k = reached
    while k > 0:
        chain.append(k)
        k = parent[k]
    chain.reverse()
    # Greedy shortening: from the current state, the farthest node of the chain (the
    # goal last) whose pose a followed carry reaches.
    pieces = []
    a, at = start, -1
    targets = [poses[k] for k in chain]
    while at < len(chain) - 1:
        out = _valid_follows(scene, a, np.array(targets[at + 1 :]))
        j = next((m for m in range(len(out) - 1, -1, -1) if out[m] is not None), None)
        if j is None:  # the shortened prefix left the tree's states: keep the tree's edges
            pieces = [edges[k] for k in chain]
            break
        pieces.append(out[j])
        a, at = out[j][-1], at + 1 + j
    return PathResult(pieces, [True] * len(pieces), False, len(nodes) - 1,
                      scene.checks - checks0)  # fmt: skip


# ---------------------------------------------------------------------------------------
# Timing
# ---------------------------------------------------------------------------------------


@cache
def _toppra_plant(num_arms: int):
    """A plant of ``num_arms`` Pandas (the shipped URDF) and the indices of the arm
    joints' positions in its q, (num_arms * 7,)."""
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import MultibodyPlant

    from bimanual.models import PANDA_URDF_URL, ConfigureParser

    plant = MultibodyPlant(0.0)
    instances = []
    for name in ARMS[:num_arms]:
        parser = ConfigureParser(Parser(plant, name))
        (instance,) = parser.AddModels(url=PANDA_URDF_URL)
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("panda_link0", instance))
        instances.append(instance)
    plant.Finalize()
    index = [
        plant.GetJointByName(f"panda_joint{j}", inst).position_start()
        for inst in instances
        for j in range(1, NUM_JOINTS + 1)
    ]
    return plant, np.array(index)


@dataclass
class TimedPath:
    """A timed joint path.

    Attributes:
        t: (K,) sample times from 0 [s].
        q: (K, dim) states at the samples.
    """

    t: np.ndarray
    q: np.ndarray = field(repr=False)

    @property
    def duration_s(self) -> float:
        return float(self.t[-1])


def _toppra_piece(P: np.ndarray, v: np.ndarray, a: np.ndarray, curved: bool):
    """Rest-to-rest TOPP-RA along the points P (k, dim): (path q(s), s(t))."""
    from pydrake.multibody.optimization import CalcGridPointsOptions, Toppra
    from pydrake.trajectories import PiecewisePolynomial

    dim = P.shape[1]
    plant, index = _toppra_plant(dim // NUM_JOINTS)
    n = plant.num_positions()
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=-1))]
    keep = np.r_[True, np.diff(s) > 1e-12]
    s, P = s[keep], P[keep]
    Y = np.zeros((n, len(s)))
    Y[index] = P.T
    if curved and len(s) > 2:
        path = PiecewisePolynomial.CubicWithContinuousSecondDerivatives(s, Y, False)
    else:
        path = PiecewisePolynomial.FirstOrderHold([s[0], s[-1]], Y[:, [0, -1]])
    options = CalcGridPointsOptions()
    options.max_seg_length = max(min(0.02, s[-1] / 10.0), 1e-6)
    options.min_points = 20
    grid = Toppra.CalcGridPoints(path, options)
    toppra = Toppra(path, plant, grid)
    big = np.full(n, 1e6)
    vl, al = big.copy(), big.copy()
    vl[index], al[index] = v, a
    toppra.AddJointVelocityLimit(-vl, vl)
    toppra.AddJointAccelerationLimit(-al, al)
    s_t = toppra.SolvePathParameterization()
    if s_t is None:
        raise MotionPlanningError("TOPP-RA found no time parameterisation of a path")
    return path, s_t, index


def time_parameterize(
    scene: MotionScene, path: PathResult, timing: TimingParams | None = None
) -> TimedPath:
    """Rest-to-rest TOPP-RA timing of each piece of ``path`` (module docstring).

    Args:
        scene: the motion.
        path: the pieces (:func:`plan_path`, :func:`follow_path`).
        timing: limits and sampling.

    Returns:
        The timed path of the joint parts (``TimedPath.q`` is (K, njoints)).
    """
    timing = TimingParams() if timing is None else timing
    reps = len(scene.moving)
    v = np.tile(V_MAX, reps) * timing.velocity_fraction
    a = np.tile(A_MAX, reps) * timing.acceleration_fraction
    ts, qs = [np.zeros(1)], [scene.joints(path.pieces[0][:1])]
    t0 = 0.0
    for P, curved in zip(path.pieces, path.curved, strict=True):
        JP = scene.joints(P)
        JB = JP[-1].copy()
        if np.max(np.abs(JB - JP[0])) == 0.0:
            continue
        toppra_path, s_t, index = _toppra_piece(JP, v, a, curved=curved)
        T = s_t.end_time() - s_t.start_time()
        n = max(1, int(math.ceil(T / timing.sample_dt_s - 1e-9)))
        t = np.linspace(0.0, T, n + 1)[1:]
        s = np.clip(s_t.vector_values(t + s_t.start_time())[0], toppra_path.start_time(),
                    toppra_path.end_time())  # fmt: skip
        J = toppra_path.vector_values(s)[index].T
        if scene.follower is not None:
            J, ok = scene.follower.project(J)
            if not ok.all():
                raise MotionPlanningError("a timed sample cannot be projected")
        J[-1] = JB
        ts.append(t0 + t)
        qs.append(J)
        t0 += T
    return TimedPath(np.concatenate(ts), np.concatenate(qs))
