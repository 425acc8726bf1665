"""Local QP controller of both arms (paper Sec. III-E, local stage, Eqs. 21-23).

One quadratic program per control tick of period dt over

    u = [qdot_L (7), qdot_R (7), s (4)],   s = [s_rot_L, s_pos_L, s_rot_R, s_pos_R],

the joint velocities of both arms [rad/s] and the slacks of the tube [rad, m]. Every
vector is in the world frame W; twists are ``V = [omega; v]`` (angular first, as Drake's
spatial velocities) of the TCP (``panda_hand_tcp``, :mod:`bimanual.core.kinematics`),
J_a (6 x 7) is arm a's geometric TCP Jacobian in W.

Cost (Eq. 21)
-------------

    sum_a  k1 || W^(1/2) (J_a qdot_a - v_ref_a) ||^2      tracking
         - k2 grad sigma_a . qdot_a                         manipulability
         + k3 || s ||^2                                     slack
         + lambda || qdot ||^2                              damping
         + k_p || N_a (qdot_a - v_post_a) ||^2              posture (optional)

- W = diag(w_rot, w_rot, w_rot, 1, 1, 1) weighs angular against linear velocity.
- The reference twist (Eq. 23, the APF of Khatib 1986 on the TCP) is
  ``v_ref = V_desired + v_att + v_rep``: the path's feed-forward twist, the attractive
  term ``v_att = k_att e`` toward the desired pose (e = [log(R_d R^T); p_d - p], its norm
  capped per block, i.e. a conic potential far from the path), and the repulsive term
  ``v_rep = sum_boxes eta (1/rho - 1/rho0) / rho^2 n`` from every static box of the
  collision model closer than rho0 to the TCP (rho the signed distance of a sphere of
  radius ``tcp_radius`` at the TCP, n its gradient; capped in norm).
- The paper writes the manipulability term as k2 ||J_sigma u||^2 with J_sigma =
  [-lambda grad sigma, 0]; a square of that scalar would penalise motion either way, so
  it is used here as the linear term it was meant to be: minimising
  ``-k2 grad sigma . qdot`` moves along the gradient of the smallest singular value of J
  (:func:`bimanual.core.kinematics.min_singular_value_and_gradient`), mostly in the
  null space of the tracking task, and raises sigma_min.
- The slack has a lower priority than tracking (paper): k3 is moderate, so the tube bends
  rather than forcing violent motion back into it.
- Posture: given a joint reference q_post of an arm (the ``q_posture`` argument of
  :meth:`BimanualQP.solve`; none: no term), the cost
  ``k_p || N_a (qdot_a - v_post_a) ||^2`` with ``v_post = qdot_post + k_pg (q_post - q)``
  (the correction capped per joint at ``posture_speed_max``; ``qdot_post`` the
  reference's own velocity, the ``qdot_posture`` argument, zero if not given) and
  ``N_a = I - J_a^T (J_a J_a^T + mu^2 I)^-1 J_a`` (mu = ``posture_damping``) the
  projector onto the arm's self-motion, so that the term does not compete with
  tracking: it moves the arm along its one-dimensional self-motion toward the joint
  trajectory the plan expects (the same IK branch, away from the joint limits and
  self-collisions the self-motion would otherwise drift into) and brings it to the
  planned joint positions where the TCP path ends at their pose. Near a singularity
  (sigma_min below about mu) the projector also passes the nearly singular direction,
  in which tracking has almost no say: there the reference decides which way the
  joints go. With mu = 0.01 an arm following a plan's joint path through sigma_min =
  0.046 (the two-drill task's first carry) took the other wrist solution, joints 5 and
  7 half a turn off, and its TCP left the path by 207 mm; with 0.1 it stays within
  0.1 rad of the path. Where the reference is not a path made for the TCP path (a
  goal's IK solution), the leak costs tracking instead: the demo's rollout-checked plan
  carried 35 mm off its path with 0.1 and 7.1 mm with 0.01. Hence mu = 0.01 by default
  and 0.1 where the simulation follows a plan's joint paths
  (:func:`bimanual.simulate.PlanQPParams`). The paper's QP has no such term.

Constraints (Eq. 22)
--------------------
- Tube (A_s, b_s of Eq. 22 in one-step form): the next TCP pose error per world axis,
  ``e + (V_desired - J qdot) dt`` (the desired pose advances with its feed-forward twist),
  stays within the tube half-width plus the slack of its block, ``s >= 0``. A tube given
  as two radii [rad, m] becomes the cube inscribed in the ball (half-width r / sqrt(3)),
  so the next pose is within the radius; six half-widths (the ProMP's per-axis tube,
  :mod:`bimanual.core.promp`) are used as they are.
- Joint positions, as a velocity damper: with x = q - (q_min + margin) the distance to the
  buffered lower limit, ``qdot >= -min(xi x / dt, sqrt((a_max dt)^2 + 2 a_max x) - a_max dt)``
  (the step shrinks the distance by at most the fraction xi, and never faster than the
  arm can brake, tick by tick: ``v^2 / (2 a_max) + v dt <= x``, the braking distance plus
  the step taken before the braking starts; the continuous ``sqrt(2 a_max x)`` let a
  joint driven at full speed pass the buffered limit by up to 6.5 mrad), and
  ``qdot >= -xi x / dt > 0`` (back out) when x < 0; likewise at the upper limit.
- Velocities ``|qdot| <= v_max`` and accelerations ``|qdot - qdot_prev| <= a_max dt``.
  Where the damper contradicts these, the velocity and acceleration limits win (the arm
  brakes as hard as it may); where the acceleration box lies outside the velocity box
  (a qdot_prev above the velocity limit) the box edge nearest to it is taken.
- Collisions, as a velocity damper on the signed distances d of the
  ``num_collision_rows`` closest pairs below the influence distance
  (:meth:`bimanual.core.collision.WorkcellCollisionModel.distance_constraints`, through a
  :class:`bimanual.core.collision.DistanceConstraintTracker`, which gives the same rows
  for a fraction of the cost): ``J_d qdot dt >= min(xi_d (d_safe - d), v_rec dt)``. A
  pair at d >= d_safe closes at most the fraction xi_d of its gap to d_safe per tick
  (xi_d = 1 would be the plain linearisation ``d + J_d qdot dt >= d_safe``, which lets
  the arm arrive at full speed and then cannot brake within the acceleration limits);
  a pair already closer than d_safe must separate, at up to v_rec
  (``collision_recovery_speed``). Padding rows have J_d = 0 and always hold.
  J_d is the rows' joint gradient, with one exception (``hold_fixed_for_free_arm``, on
  by default): while one arm holds the board and the other is free (releasing, reaching,
  grasping), the rows between the free arm's bodies and the hold (the board and the
  holding arm's bodies) take the hold as fixed (its part of J_d is zero), so the free
  arm alone keeps clear and the holder keeps tracking its reference (with the true
  gradient, the lone holder would move away from an approaching arm, carrying the board
  off its planned pose and overloading its one-arm grasp). The board's rows against the
  table and the obstacle, the holder's own rows, and every row while both arms hold use
  the true gradient.
  The damper alone would let an arm approach at any speed the velocity limits allow and
  then ask for a deceleration of xi_d / dt times its closing speed, beyond what its
  acceleration limits give. With ``collision_braking`` (on by default) the rows account
  for those limits, as the joint damper does. With ``a_d = sum_j |J_dj| a_max_j`` the
  largest deceleration of the row's rate (at least 1e-3 m/s^2) and gamma
  (``collision_brake_fraction`` = 0.5) the fraction of it counted on, a pair at
  d >= d_safe closes no faster than gamma a_d brakes from before d_safe:
  ``J_d qdot >= -min(xi_d (d - d_safe) / dt, sqrt(2 gamma a_d (d - d_safe)))``. A row
  that no qdot within the joint velocity bounds above meets (the arm arrived too fast
  all the same, the row's gradient changed, or it must separate faster than it can
  reverse) asks instead for the fraction gamma of the largest change of its rate that
  those bounds allow in the tick: ``J_d qdot >= r0 + gamma (r_max - r0)``, with r0 its
  rate at qdot_prev (clipped to the bounds) and r_max its largest value over the
  bounds. The arm then brakes along the row, as at the joint limits, instead of failing
  the tick, and tick after tick its closing speed falls by at least gamma of what one
  tick's acceleration can take off it; gamma < 1 leaves room for several such rows at
  once (r_max itself would not: two rows of one arm usually need different corners of
  the bounds). Rows can still contradict one another or the cooperation rows (a body
  squeezed between two others; a hold that begins with one arm still moving), and then
  the tick fails.
- Cooperation, while both arms hold the board: the two TCPs move as one rigid body,
  ``omega_R = omega_L + k_c e_rot`` and ``v_R = v_L + omega_L x (p_R - p_L) + k_c e_pos``,
  where e is the pose error of the right TCP against ``X_WTcpL X_LR`` and X_LR the
  relative TCP pose latched on the first tick of the hold (the drift correction keeps the
  grasps from creeping apart through the linearisation).

Program and solver
------------------
The program is ``min 0.5 u^T Q u + b^T u + c`` s.t. ``L <= M u <= U``, where M stacks
every row above (24 tube rows, the collision rows, 6 cooperation rows; rows that do not
apply get zero coefficients and infinite bounds) over the identity (joint velocity
bounds, slack >= 0). The tube rows are scaled to velocity units (the slack enters as
s / dt) so that every row is in m/s or rad/s. Q is positive definite (the damping and the
slack weight), so the minimiser is unique.

Each tick fills these arrays in place, with the compiled kernels of
:mod:`bimanual.core._kernels` (``QPParams.compiled``, the default, when numba is
installed: one pass of loops over the body frames, which the collision rows' tracker
and the TCP Jacobians share, the collision rows, sigma_min, the cost and every row) or in
numpy (the formulas above as array code; the same arrays to rounding, the reference of
the tests).

The default solver (``"active_set"``) is the dual active-set method of Goldfarb and
Idnani (1983), compiled: from the unconstrained minimum it adds the equalities, then the
most violated inequality at a time, dropping active ones whose multiplier would change
sign; it ends at the exact minimiser (the KKT conditions hold to rounding) or reports the
program infeasible. Should it fail (infeasible, dependent constraints, its iteration
limit), OSQP solves the tick as below, and without numba OSQP is the solver.

OSQP and Clarabel go through one :class:`pydrake.solvers.MathematicalProgram` built at
construction (one QuadraticCost, one LinearConstraint with the rows, one
BoundingBoxConstraint), its coefficients updated in place (``UpdateCoefficients``,
``set_bounds``) before each solve. Their answer is then *refined*: the rows and bounds it
meets are taken as equalities and the KKT system solved directly, with a few primal-dual
active-set corrections (what OSQP's own polishing does; that one prints to the console
when it finds no active constraint, so it is off). A refined solution satisfies the KKT
conditions to about 1e-8 (the system is regularised by 1e-10). OSQP first runs at a
loose tolerance (``osqp_eps_first`` = 1e-3, enough to find the active set), and again at
``osqp_eps`` = 1e-6 in the rare case that the refinement cannot certify the first
answer.

Whatever is used is checked (finite, bounds and rows within ``check_tolerance``); when the
solver fails or the check does, the result is ``qdot = 0`` (hold) with ``ok = False`` and
a reason; qdot is never NaN.

Speed, measured in ``benchmarks/bench_qp.py`` (both arms holding the board, 300 ticks):
the compiled rows and the active-set solver take about 55 us a tick (rows ~40 us, of which
Python's handling of the inputs is about half; solve ~10 us) against ~700 us for the numpy
rows with OSQP and the refinement (rows ~460 us, OSQP ~120 us, refinement ~90 us).
Without the refinement, OSQP's iterates are about 2e-2 rad/s off at its default tolerance
(1e-3) and 5e-4 rad/s off at 1e-6 (its error is the tolerance divided by the small
curvature of the null-space directions, which only the damping weighs); Clarabel's are
within about 3e-5, at about 4x OSQP's time.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from pydrake.solvers import ClarabelSolver, MathematicalProgram, OsqpSolver, SolverOptions
from scipy.linalg.lapack import dgesv, dsyev

from bimanual.core import _kernels
from bimanual.core.collision import (
    _HAND_Y_L7,
    _POINT_BODY,
    _POINT_LOCAL,
    _T_TABLE,
    _X_L7_GRIPPER,
    ARMS,
    DEFAULT_CACHE_MARGIN,
    DEFAULT_FINGER_OPENING,
    DEFAULT_INFLUENCE_DISTANCE,
    NUM_SPHERES,
    WorkcellCollisionModel,
    arm_body_frames,
)
from bimanual.core.panda import A_MAX, D_FLANGE_TCP, HAND_YAW, NUM_JOINTS, Q_MAX, Q_MIN, V_MAX
from bimanual.errors import BimanualError

NUM_SLACK = 4  # [rot, pos] per arm
NUM_VARS = 2 * NUM_JOINTS + NUM_SLACK
NUM_TUBE_ROWS = 24  # 6 axes x 2 arms x (upper, lower)
NUM_COOP_ROWS = 6
_EYE7 = np.eye(NUM_JOINTS)
_EYE6 = np.eye(6)
POSTURE_DAMPING = 0.01  # mu of the posture term's projector, by default (module docstring)
_HELD_INDEX = {(): (), ("left",): (0,), ("right",): (1,), ("left", "right"): (0, 1)}
SOLVERS = ("active_set", "osqp", "clarabel")
_ACTIVE_TOL = 1e-4  # a row or bound within this (relative) of u is taken as active
_REFINE_ROUNDS = 6  # active-set changes tried by the refinement
_KKT_REG = 1e-10  # regularisation of the refinement's KKT system
_AS_TOL = 1e-12  # the active-set solver's feasibility tolerance (relative to 1 + |bound|)
_AS_MAX_ITER = 500  # constraints the active-set solver may add before it gives up
_AS_FAILURES = {
    _kernels.INFEASIBLE: "infeasible",
    _kernels.DEPENDENT: "dependent constraints",
    _kernels.MAX_ITER: "iteration limit",
    _kernels.NOT_CONVEX: "cost not positive definite",
    _kernels.NON_FINITE: "non-finite solution",
    _kernels.CHECK_FAILED: "check failed",
}

# L7 -> TCP: TransZ(D_FLANGE) RotZ(HAND_YAW) TransZ(D_HAND_TCP) = RotZ(HAND_YAW) TransZ(sum).
_X_L7TCP = np.eye(4)
_X_L7TCP[:2, :2] = [
    [math.cos(HAND_YAW), -math.sin(HAND_YAW)],
    [math.sin(HAND_YAW), math.cos(HAND_YAW)],
]
_X_L7TCP[2, 3] = D_FLANGE_TCP


class QPError(BimanualError, ValueError):
    """Invalid parameters or inputs of the QP controller."""


@dataclass(frozen=True)
class QPParams:
    """Gains and limits of :class:`BimanualQP`. Units in brackets; the cost terms are
    dimensionless.

    Attributes:
        dt: control period [s]; the tube, collision and acceleration rows are one tick
            ahead.
        k_track: k1, weight of the twist tracking error [s^2/m^2].
        w_rot: weight of the angular rows of the tracking error relative to the linear
            ones [m^2/rad^2] (0.25: 1 rad/s counts as 0.5 m/s).
        k_manip: k2, weight of the manipulability term [s] (per unit of d sigma/dt).
        k_slack: k3, weight of the tube slack [1/m^2 or 1/rad^2].
        damping: lambda, weight of ||qdot||^2 [s^2/rad^2].
        k_posture: k_p, weight of the posture term [s^2/rad^2] (module docstring); it
            acts only on the arms given a ``q_posture`` reference.
        posture_gain: k_pg, the posture velocity's gain toward the reference [1/s].
        posture_speed_max: cap of the posture velocity per joint [rad/s].
        posture_damping: mu of the posture term's null-space projector [-] (module
            docstring); None: 0.01.
        k_att: attractive gain of the APF toward the desired pose [1/s].
        v_att_max: caps of the attractive twist, (angular [rad/s], linear [m/s]).
        eta_rep: eta, repulsive gain of the APF [m^3/s]; 0 turns it off.
        rho0_rep: rho0, influence distance of the repulsion [m].
        v_rep_max: cap of the repulsive velocity [m/s].
        tcp_radius: radius of the sphere at the TCP whose distance the repulsion uses [m].
        velocity_scale: fraction of the Panda's joint velocity limits used [-].
        acceleration_scale: fraction of the Panda's joint acceleration limits used [-].
        joint_margin: buffer inside each joint position limit [rad].
        joint_damper_gain: xi of the joint position damper, in (0, 1] [-].
        d_safe: smallest allowed signed distance of any checked pair [m].
        collision_gain: xi_d of the collision rows, in (0, 1] [-].
        collision_recovery_speed: largest speed [m/s] at which a pair closer than d_safe
            is asked to separate (it cannot be more than one tick's acceleration allows).
        influence_distance: pairs closer than this give collision rows [m].
        num_collision_rows: collision rows per tick (fixed program size) [-].
        cache_margin: candidate margin of the collision rows' tracker [m].
        hold_fixed_for_free_arm: in a one-arm hold, the rows between the free arm and
            the hold (the board and the holding arm) treat the hold as fixed (module
            docstring); False: the true gradient in every row.
        collision_braking: the collision rows account for the acceleration limits
            (module docstring): an approach no faster than the arms can brake from
            before d_safe, and a row that no qdot within the joint velocity bounds meets
            asks for what they allow; False: the damper alone, and a tick fails when the
            arms cannot brake to it.
        collision_brake_fraction: gamma, the fraction of a row's deceleration within the
            acceleration limits that the braking counts on, in (0, 1] [-].
        coop_gain: k_c, drift correction of the cooperative constraint [1/s].
        slack_max: largest slack [m or rad]; inf: the tube alone never makes the QP
            infeasible.
        solver: ``"active_set"`` (the compiled dual active-set method, exact; OSQP with
            the refinement when it fails, or without numba), ``"osqp"`` or
            ``"clarabel"``.
        osqp_eps: OSQP's eps_abs and eps_rel [-] of a solution used as it is.
        osqp_eps_first: with ``refine``, the tolerance of a first, cheaper solve whose
            active set the refinement uses; if that fails, OSQP solves again at
            ``osqp_eps`` [-].
        osqp_polishing: OSQP's own polishing (off: it prints to the console when it finds
            no active constraint; ``refine`` does the same job silently).
        refine: refine OSQP's or Clarabel's solution on its active set (module
            docstring); the active-set solver's is exact.
        osqp_max_iter: OSQP's iteration limit [-].
        check_tolerance: largest violation of a bound or row accepted in the solution
            [rad/s or m/s].
        compiled: build the rows with the compiled kernels (:mod:`bimanual.core._kernels`)
            when numba is installed; else, and with False, in numpy (the same rows to
            rounding).
    """

    dt: float = 0.01
    k_track: float = 1.0
    w_rot: float = 0.25
    k_manip: float = 1e-3
    k_slack: float = 1e3
    damping: float = 1e-3
    k_posture: float = 1e-2
    posture_gain: float = 1.0
    posture_speed_max: float = 0.5
    posture_damping: float | None = None
    k_att: float = 2.0
    v_att_max: tuple[float, float] = (0.5, 0.25)
    eta_rep: float = 1e-4
    rho0_rep: float = 0.15
    v_rep_max: float = 0.2
    tcp_radius: float = 0.05
    velocity_scale: float = 0.5
    acceleration_scale: float = 0.5
    joint_margin: float = 0.05
    joint_damper_gain: float = 0.5
    d_safe: float = 0.01
    collision_gain: float = 0.2
    collision_recovery_speed: float = 0.01
    influence_distance: float = DEFAULT_INFLUENCE_DISTANCE
    num_collision_rows: int = 12
    cache_margin: float = DEFAULT_CACHE_MARGIN
    hold_fixed_for_free_arm: bool = True
    collision_braking: bool = True
    collision_brake_fraction: float = 0.5
    coop_gain: float = 5.0
    slack_max: float = np.inf
    solver: str = "active_set"
    osqp_eps: float = 1e-6
    osqp_eps_first: float = 1e-3
    osqp_polishing: bool = False
    refine: bool = True
    osqp_max_iter: int = 4000
    check_tolerance: float = 1e-3
    compiled: bool = True

    def __post_init__(self):
        positive = ("dt", "k_track", "w_rot", "k_slack", "damping", "rho0_rep", "tcp_radius")
        positive += ("velocity_scale", "acceleration_scale", "influence_distance")
        positive += ("osqp_eps", "osqp_eps_first", "check_tolerance")
        for name in positive:
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise QPError(f"QPParams.{name} must be positive and finite, got {value}")
        nonneg = ("k_manip", "k_att", "eta_rep", "v_rep_max", "joint_margin", "d_safe")
        nonneg += ("coop_gain", "cache_margin", "collision_recovery_speed")
        nonneg += ("k_posture", "posture_gain", "posture_speed_max")
        if self.posture_damping is not None and not (
            np.isfinite(self.posture_damping) and self.posture_damping > 0
        ):
            raise QPError(
                f"QPParams.posture_damping must be positive and finite or None, got "
                f"{self.posture_damping}"
            )
        for name in nonneg:
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise QPError(f"QPParams.{name} must be >= 0 and finite, got {value}")
        for name in ("joint_damper_gain", "collision_gain", "collision_brake_fraction"):
            value = getattr(self, name)
            if not 0 < value <= 1:
                raise QPError(f"QPParams.{name} must be in (0, 1], got {value}")
        if len(self.v_att_max) != 2 or not all(v > 0 for v in self.v_att_max):
            raise QPError(f"QPParams.v_att_max must be two positive caps, got {self.v_att_max}")
        if not self.slack_max > 0:
            raise QPError(f"QPParams.slack_max must be positive, got {self.slack_max}")
        if self.d_safe > self.influence_distance:
            raise QPError(
                f"QPParams.d_safe ({self.d_safe}) must not exceed influence_distance "
                f"({self.influence_distance})"
            )
        if int(self.num_collision_rows) != self.num_collision_rows or self.num_collision_rows < 0:
            raise QPError(
                f"QPParams.num_collision_rows must be an integer >= 0, "
                f"got {self.num_collision_rows}"
            )
        if self.solver not in SOLVERS:
            raise QPError(f"QPParams.solver must be one of {SOLVERS}, got {self.solver!r}")
        if int(self.osqp_max_iter) != self.osqp_max_iter or self.osqp_max_iter < 1:
            raise QPError("QPParams.osqp_max_iter must be a positive integer")
        span = Q_MAX - Q_MIN
        if not 0 <= self.joint_margin < 0.5 * span.min():
            raise QPError("QPParams.joint_margin must be below half the smallest joint range")

    @property
    def v_max(self) -> np.ndarray:
        """Joint velocity limits used (7,) [rad/s]."""
        return self.velocity_scale * V_MAX

    @property
    def a_max(self) -> np.ndarray:
        """Joint acceleration limits used (7,) [rad/s^2]."""
        return self.acceleration_scale * A_MAX


@dataclass
class QPResult:
    """One tick of :meth:`BimanualQP.solve`.

    Attributes:
        qdot: joint velocities (14,) [q_left, q_right] [rad/s]; zero when not ok.
        slack: tube slacks (4,) [s_rot_L [rad], s_pos_L [m], s_rot_R, s_pos_R].
        ok: the QP was solved and its solution passed the checks.
        reason: why not, "" when ok.
        objective: the cost at qdot (the constant term included); inf when not ok.
        timings: {"rows": inputs, kinematics, collision rows, cost and constraints;
            "solve": the solver (the active-set solver with its check; OSQP or Clarabel,
            both passes, with the program's update); "total": all, with the refinement,
            the check and the objective} [s].
        sigma_min: smallest singular value of each arm's TCP Jacobian (2,); nan when the
            tick failed.
        min_distance: smallest collision distance of the tick [m] (inf: none below the
            influence distance, or the tick failed).
        refined: qdot is the exact minimiser (the active-set solver's, or the refinement
            of OSQP's or Clarabel's on their active set, ``QPParams.refine``), not a
            solver's iterate.
    """

    qdot: np.ndarray
    slack: np.ndarray
    ok: bool
    reason: str
    objective: float
    timings: dict[str, float]
    sigma_min: np.ndarray
    min_distance: float
    refined: bool = False


# ---------------------------------------------------------------------------------------
# Small vectorised helpers
# ---------------------------------------------------------------------------------------


# Levi-Civita symbol: cross(a, w) = a @ einsum("ijk,k->ji", _EPS, w).
_EPS = np.zeros((3, 3, 3))
for _i, _j, _k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
    _EPS[_i, _j, _k], _EPS[_i, _k, _j] = 1.0, -1.0
del _i, _j, _k


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product along the last axis (broadcast), one einsum with the Levi-Civita
    symbol (fewer numpy calls than component arithmetic for small arrays)."""
    return np.einsum("ijk,...j,...k->...i", _EPS, a, b)


def rotation_vectors(R: np.ndarray) -> np.ndarray:
    """log(R) as rotation vectors theta * axis, (n, 3, 3) -> (n, 3) [rad], theta in [0, pi].

    ``theta = atan2(|w| / 2, (tr R - 1) / 2)`` with w the vee of R - R^T; near theta = pi
    (where w vanishes) the axis comes from the symmetric part, ``(R + R^T) / 2 - cos
    theta I = (1 - cos theta) a a^T``, its sign from w.
    """
    w = np.stack((R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]), -1)
    c = np.clip(0.5 * (R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2] - 1.0), -1.0, 1.0)
    s = 0.5 * np.sqrt(np.einsum("ni,ni->n", w, w))
    theta = np.arctan2(s, c)
    small = s < 1e-9
    factor = np.where(small, 0.5, theta / np.where(small, 1.0, 2.0 * s))
    out = factor[:, None] * w
    for i in np.flatnonzero(c < -0.99):  # near a half turn: rare, one at a time
        B = 0.5 * (R[i] + R[i].T) - c[i] * np.eye(3)
        k = int(np.argmax(np.diag(B)))
        a = B[:, k] / math.sqrt(max(B[k, k], 1e-300))
        if a @ w[i] < 0.0:
            a = -a
        out[i] = theta[i] * a / np.linalg.norm(a)
    return out


def _rotvec(R: np.ndarray) -> list[float]:
    """:func:`rotation_vectors` of one rotation (3, 3), in scalar arithmetic (cheaper than
    numpy for a single matrix)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
    wx, wy, wz = r21 - r12, r02 - r20, r10 - r01
    c = min(1.0, max(-1.0, 0.5 * (r00 + r11 + r22 - 1.0)))
    if c < -0.99:
        return rotation_vectors(R[None])[0].tolist()
    s = 0.5 * math.sqrt(wx * wx + wy * wy + wz * wz)
    f = 0.5 if s < 1e-9 else math.atan2(s, c) / (2.0 * s)
    return [f * wx, f * wy, f * wz]


def sigma_min_and_gradient(J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Smallest singular value of TCP Jacobians J (n, 6, 7) and its gradient (n, 7) [1/rad].

    The formula of :func:`bimanual.core.kinematics.min_singular_value_and_gradient`,
    ``d sigma / dq_k = u^T (dJ/dq_k) v``, evaluated from a Jacobian already at hand (in
    any frame: it uses only dot and cross products of the columns). u is the eigenvector
    of the smallest eigenvalue sigma^2 of J J^T and ``v = J^T u / sigma``; the gradient is
    undefined at a singularity (sigma = 0), where it is returned as zero.
    """
    G = J @ np.swapaxes(J, -1, -2)
    u = np.empty((len(J), 6))
    sigma = np.empty(len(J))
    for i in range(len(J)):  # LAPACK's dsyev directly: less overhead than numpy's eigh
        w, V, info = dsyev(G[i])
        if info != 0:
            raise np.linalg.LinAlgError(f"dsyev failed (info {info})")
        sigma[i] = math.sqrt(max(w[0], 0.0))
        u[i] = V[:, 0]
    vv = np.einsum("nij,ni->nj", J, u) / np.where(sigma > 1e-12, sigma, np.inf)[:, None]
    z = np.swapaxes(J[..., :3, :], -1, -2)  # (n, 7, 3)
    jv = np.swapaxes(J[..., 3:, :], -1, -2)
    N = np.einsum("ijk,nsk->nsji", _EPS, u.reshape(-1, 2, 3))  # cross(., u_w), cross(., u_v)
    z_uv = z @ N[:, 1]
    a = vv[..., None] * (z @ N[:, 0] + jv @ N[:, 1])
    b = -vv[..., None] * z_uv  # v_i (u_v x z_i)
    ca = np.cumsum(a, axis=-2)
    after = ca[..., -1:, :] - ca
    upto = np.cumsum(b, axis=-2)
    grad = np.einsum("nki,nki->nk", z, after) + np.einsum("nki,nki->nk", jv, upto)
    return sigma, grad


def _cap_norm(v: np.ndarray, cap: float) -> np.ndarray:
    """Rows of v (n, 3) scaled down to norm <= cap."""
    n = np.sqrt(np.einsum("ni,ni->n", v, v))
    return v * np.minimum(1.0, cap / np.maximum(n, 1e-300))[:, None]


def _pair(value, name: str, shape: tuple[int, ...], allow: tuple[tuple[int, ...], ...] = ()):
    """(2, *shape) array from a {"left", "right"} mapping or a (left, right) sequence."""
    if isinstance(value, Mapping):
        try:
            value = (value["left"], value["right"])
        except KeyError as e:
            raise QPError(f"{name} must have the keys 'left' and 'right'") from e
    try:
        arr = np.ascontiguousarray(value, dtype=float)
    except (TypeError, ValueError) as e:
        raise QPError(f"{name} must be numeric: {e}") from e
    for s in (shape, *allow):
        if arr.shape == (2, *s):
            return arr
    raise QPError(f"{name} must be a pair (left, right) of shape {shape}, got {arr.shape}")


# ---------------------------------------------------------------------------------------
# The controller
# ---------------------------------------------------------------------------------------


class BimanualQP:
    """The per-tick QP of both arms (module docstring).

    Args:
        params: gains and limits (defaults: :class:`QPParams`).
        collision_model: the workcell; it gives the arms' base poses, the collision rows
            and the static boxes of the repulsive field. None: no collision rows and no
            repulsion (then X_WBase is needed).
        X_WBase: {"left", "right"}: base poses (4, 4) in the world, when there is no
            collision model (the model has its own).

    Raises:
        QPError: invalid parameters, or not exactly one of collision_model and X_WBase.
    """

    def __init__(
        self,
        params: QPParams | None = None,
        collision_model: WorkcellCollisionModel | None = None,
        X_WBase: Mapping[str, np.ndarray] | None = None,
    ):
        self.params = QPParams() if params is None else params
        if not isinstance(self.params, QPParams):
            raise QPError(f"params must be a QPParams, got {type(params).__name__}")
        self.collision_model = collision_model
        if (X_WBase is None) == (collision_model is None):
            raise QPError("BimanualQP needs a collision model or the base poses X_WBase, not both")
        if X_WBase is None:
            X_WBase = collision_model.X_WBase
        self.X_WBase = {a: np.asarray(X_WBase[a], dtype=float).reshape(4, 4) for a in ARMS}
        self._X_WBase2 = np.stack([self.X_WBase[a] for a in ARMS])
        p = self.params
        self._K = int(p.num_collision_rows) if collision_model is not None else 0
        self._tracker = None
        if collision_model is not None:
            self._tracker = collision_model.distance_constraint_tracker(
                self._K,
                influence_distance=p.influence_distance,
                cache_margin=p.cache_margin,
                compiled=p.compiled,
                hold_fixed_for_free_arm=p.hold_fixed_for_free_arm,
            )
            self._boxes = [(b.X_WBox, b.size) for b in collision_model.boxes]
        else:
            self._boxes = []
        if self._boxes:
            self._box_R = np.stack([X[:3, :3] for X, _ in self._boxes])
            self._box_t = np.stack([X[:3, 3] for X, _ in self._boxes])
            self._box_h = 0.5 * np.stack([s for _, s in self._boxes])
        self._build_program()
        self._build_kernel_inputs()
        self.reset()

    # Construction -----------------------------------------------------------------------

    def _build_program(self) -> None:
        p = self.params
        n, K = NUM_VARS, self._K
        self.num_rows = NUM_TUBE_ROWS + K + NUM_COOP_ROWS
        self._row_coll = slice(NUM_TUBE_ROWS, NUM_TUBE_ROWS + K)
        self._row_coop = slice(NUM_TUBE_ROWS + K, self.num_rows)
        prog = MathematicalProgram()
        self._x = prog.NewContinuousVariables(n, "u")
        self._Q = np.zeros((n, n))
        self._Q[14:, 14:] = 2.0 * p.k_slack * p.dt**2 * np.eye(NUM_SLACK)
        self._b = np.zeros(n)
        self._cost = prog.AddQuadraticCost(self._Q, self._b, 0.0, self._x, is_convex=True)
        # Rows: tube upper (0-11: J qdot - s/dt <= ...), tube lower (12-23: J qdot + s/dt
        # >= ...), collision, cooperation. Slack columns are constant.
        A = np.zeros((self.num_rows, n))
        for r in range(12):
            arm, axis = divmod(r, 6)
            col = 2 * NUM_JOINTS + 2 * arm + (axis >= 3)
            A[r, col] = -1.0
            A[12 + r, col] = 1.0
        # Rows and bounds stacked, M = [A; I], L = [lb; lo], U = [ub; hi], for the check
        # and the refinement; A, lb, ub, lo, hi are views into them.
        m = self.num_rows
        self._M = np.concatenate((A, np.eye(n)))
        self._L = np.full(m + n, -np.inf)
        self._U = np.full(m + n, np.inf)
        self._A, self._lb, self._ub = self._M[:m], self._L[:m], self._U[:m]
        self._lo, self._hi = self._L[m:], self._U[m:]
        self._lin = prog.AddLinearConstraint(self._A, self._lb, self._ub, self._x)
        # Flat indices of the J entries of the tube rows: A[6a + i, 7a + j] and 12 rows on.
        rows = np.arange(12)[:, None]
        cols = (rows // 6) * NUM_JOINTS + np.arange(NUM_JOINTS)[None, :]
        base = (rows * n + cols).reshape(-1)
        self._tube_idx = np.concatenate((base, base + 12 * n))
        self._lo[:] = 0.0
        self._hi[14:] = p.slack_max / p.dt
        self._bounds = prog.AddBoundingBoxConstraint(self._lo, self._hi, self._x)
        self.prog = prog
        if p.solver in ("osqp", "active_set"):  # OSQP: the active-set solver's fallback
            self._solver = OsqpSolver()
            sid = self._solver.id()
            passes = [p.osqp_eps_first, p.osqp_eps] if p.refine else [p.osqp_eps]
            self._passes = []
            for eps in passes:
                options = SolverOptions()
                options.SetOption(sid, "eps_abs", eps)
                options.SetOption(sid, "eps_rel", eps)
                options.SetOption(sid, "polishing", int(p.osqp_polishing))
                options.SetOption(sid, "max_iter", int(p.osqp_max_iter))
                self._passes.append(options)
        else:
            self._solver = ClarabelSolver()
            self._passes = [SolverOptions()]
        self._options = self._passes[-1]
        if not self._solver.available():
            raise QPError(f"solver {p.solver!r} is not available in this Drake build")
        # Per-axis half-widths from radii: the cube inscribed in the ball.
        self._inv_sqrt3 = 1.0 / math.sqrt(3.0)
        lim_lo, lim_hi = Q_MIN + p.joint_margin, Q_MAX - p.joint_margin
        self._lim_lo = np.tile(lim_lo, 2)
        self._lim_hi = np.tile(lim_hi, 2)
        self._v_max = np.tile(p.v_max, 2)
        self._a_dt = np.tile(p.a_max, 2) * p.dt
        self._two_a2 = 2.0 * np.tile(p.a_max, 4)
        self._a_dt2 = np.tile(p.a_max, 4) * p.dt
        self._W = np.array([p.w_rot] * 3 + [1.0] * 3)
        size = n + self.num_rows + n  # variables, then at most every row and bound
        self._kkt = np.zeros((size, size))
        self._kkt[n:, n:] = -_KKT_REG * np.eye(size - n)
        self._kkt_rhs = np.zeros(size)
        self._v_att_cap = np.array([p.v_att_max, p.v_att_max])  # (2 arms, [rot, pos])
        self._diag14 = (np.arange(14), np.arange(14))
        self._J = np.empty((2, 6, NUM_JOINTS))
        self._coop_active = False  # the cooperation rows are set in the program

    def _build_kernel_inputs(self) -> None:
        """Parameters and buffers of the compiled tick (bimanual.core._kernels)."""
        p = self.params
        K = _kernels
        self._compiled = bool(p.compiled) and K.AVAILABLE
        self._active_set = p.solver == "active_set" and K.AVAILABLE
        par = np.zeros(K.NUM_P)
        par[K.P_DT], par[K.P_K_TRACK], par[K.P_W_ROT] = p.dt, p.k_track, p.w_rot
        par[K.P_K_MANIP], par[K.P_DAMPING], par[K.P_K_ATT] = p.k_manip, p.damping, p.k_att
        par[K.P_V_ATT_ROT], par[K.P_V_ATT_POS] = p.v_att_max
        par[K.P_ETA_REP], par[K.P_RHO0], par[K.P_V_REP_MAX] = p.eta_rep, p.rho0_rep, p.v_rep_max
        par[K.P_TCP_RADIUS], par[K.P_JOINT_GAIN] = p.tcp_radius, p.joint_damper_gain
        par[K.P_D_SAFE], par[K.P_COLL_GAIN] = p.d_safe, p.collision_gain
        par[K.P_V_RECOVERY], par[K.P_INFLUENCE] = p.collision_recovery_speed, p.influence_distance
        par[K.P_COOP_GAIN] = p.coop_gain
        par[K.P_REPULSION] = float(bool(self._boxes) and p.eta_rep > 0)
        par[K.P_RADII] = self._inv_sqrt3
        par[K.P_COLL_BRAKING] = float(p.collision_braking)
        par[K.P_COLL_BRAKE] = p.collision_brake_fraction
        self._par = par
        self._lim = np.stack(
            (self._lim_lo, self._lim_hi, self._v_max, self._a_dt, self._two_a2[:14])
        )
        if self._boxes:
            self._kbox = tuple(
                np.ascontiguousarray(a) for a in (self._box_R, self._box_t, self._box_h)
            )
        else:
            self._kbox = (np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros((0, 3)))
        self._X = np.empty((2, 12, 4, 4))  # body frames without a collision model
        self._P = np.empty((3, 2 * len(_POINT_BODY)))
        self._w_default = np.full(2, DEFAULT_FINGER_OPENING)
        self._no_rows = (np.zeros(0), np.zeros((0, 2 * NUM_JOINTS)))
        self._X_LR_buf = np.eye(4)
        self._eye4 = np.eye(4)  # in place of an absent board pose (not written)
        self._latched = np.zeros(1, dtype=bool)
        self._sigma = np.empty(2)
        self._X_WTcp = np.empty((2, 4, 4))
        self._kout = np.empty(2)
        self._u = np.empty(NUM_VARS)
        self._kcheck = np.empty(3)
        self._held_memo = {}
        self._posture_active = np.zeros(2, dtype=np.bool_)
        if self.collision_model is not None:
            self._w_board = np.full(2, self.collision_model.board_size[2])

    @property
    def X_TcpLTcpR(self) -> np.ndarray | None:
        """The latched pose (4, 4) of the right TCP in the left TCP frame that the
        cooperative constraint keeps while both arms hold (None: not holding with both; it
        is latched on the first such tick). Settable, e.g. to restore a saved state."""
        return None if self._X_LR is None else self._X_LR.copy()

    @X_TcpLTcpR.setter
    def X_TcpLTcpR(self, X) -> None:
        if X is None:
            self._X_LR = None
            return
        X = np.asarray(X, dtype=float)
        if X.shape != (4, 4) or not np.isfinite(X).all():
            raise QPError(f"X_TcpLTcpR must be a finite 4x4 pose or None, got shape {X.shape}")
        self._X_LR = X.copy()

    def reset(self) -> None:
        """Forgets the latched cooperative grasp and the collision candidates."""
        self._X_LR = None
        if self._tracker is not None:
            self._tracker.reset()

    # The tick ---------------------------------------------------------------------------

    def solve(
        self,
        q_left,
        q_right,
        qdot_prev,
        X_WTcp_desired,
        V_WTcp_desired,
        tube,
        held_by=(),
        X_WB=None,
        finger_openings=None,
        q_posture=None,
        qdot_posture=None,
    ) -> QPResult:
        """One control tick.

        Args:
            q_left, q_right: joint positions (7,) [rad].
            qdot_prev: the previous tick's joint velocities (14,) [rad/s] (acceleration
                limits).
            X_WTcp_desired: {"left", "right"} (or a (left, right) pair): desired TCP
                poses (4, 4) in the world.
            V_WTcp_desired: feed-forward TCP twists (6,) [omega_W; v_W], same layout.
            tube: per arm, radii (2,) [rad, m] or per-axis half-widths (6,) [rad x 3,
                m x 3].
            held_by: the arm(s) holding the board: (), "left", "right" or both.
            X_WB: board pose (4, 4) in the world, None if there is no board.
            finger_openings: see :class:`bimanual.core.collision.WorkcellCollisionModel`.
            q_posture: joint references of the posture term, {"left", "right"} or a
                (left, right) pair of (7,) [rad] or None; None (the whole argument or an
                arm's entry) or a non-finite entry: no posture term for that arm.
            qdot_posture: the references' velocities, the same layout [rad/s], or None
                (an arm's entry None or not finite: zero). Without it the posture term
                pulls toward where the reference is, not where it goes, and an arm whose
                reference moves along its self-motion lags it by (its speed) / k_pg:
                on cutting 2's first reach 0.3 rad, then 2 rad past a near-singular
                wrist, the TCP 38 mm off its path.

        Returns:
            QPResult.

        Raises:
            QPError: inputs of the wrong shape or an unknown arm. Non-finite values are
                not raised: the tick fails and holds.
        """
        t0 = time.perf_counter()
        p = self.params
        q = np.empty((2, NUM_JOINTS))
        for a, (name, qa) in enumerate((("q_left", q_left), ("q_right", q_right))):
            qa = np.asarray(qa, dtype=float)
            if qa.shape != (NUM_JOINTS,):
                raise QPError(f"{name} must have shape (7,), got {qa.shape}")
            q[a] = qa
        qdot_prev = np.ascontiguousarray(qdot_prev, dtype=float)
        if qdot_prev.shape != (2 * NUM_JOINTS,):
            raise QPError(f"qdot_prev must have shape (14,), got {qdot_prev.shape}")
        Xd = _pair(X_WTcp_desired, "X_WTcp_desired", (4, 4))
        Vd = _pair(V_WTcp_desired, "V_WTcp_desired", (6,))
        tb = _pair(tube, "tube", (2,), ((6,),))
        try:
            held = self._held_memo[held_by]
        except (KeyError, TypeError):  # not seen yet, or not hashable (a list)
            held = self._held(held_by)
            if isinstance(held_by, str | tuple):
                self._held_memo[held_by] = held
        if X_WB is not None:
            X_WB = np.ascontiguousarray(X_WB, dtype=float)
            if X_WB.shape != (4, 4):
                raise QPError(f"X_WB must be a 4x4 pose or None, got {X_WB.shape}")
        if self._compiled:
            has_board = X_WB is not None
            bad = _kernels.bad_inputs(
                q, qdot_prev, Xd, Vd, tb, X_WB if has_board else self._eye4, has_board
            )
        else:  # one sum per input: NaN and inf propagate (a sum that overflows is no input)
            total = q.sum() + qdot_prev.sum() + Xd.sum() + Vd.sum() + tb.sum()
            if X_WB is not None:
                total += X_WB.sum()
            bad = 1 if not math.isfinite(total) else 2 if tb.min() < 0 else 0
        if bad:
            return self._fail("non-finite input" if bad == 1 else "negative tube radius", t0, t0)

        if self._compiled:
            c, sigma, d_min = self._rows_compiled(
                q, qdot_prev, Xd, Vd, tb, held, X_WB, finger_openings
            )
        else:
            c, sigma, d_min = self._rows_numpy(
                q, qdot_prev, Xd, Vd, tb, held, X_WB, finger_openings
            )
        if q_posture is not None and p.k_posture > 0.0:
            c += self._posture(q, q_posture, qdot_posture)
        t1 = time.perf_counter()
        u, refined, reason, t_solve, objective = self._solve_rows(c)
        t2 = t1 + t_solve
        if u is None:
            return self._fail(reason, t0, t1, t2)
        t3 = time.perf_counter()
        return QPResult(
            qdot=u[:14],
            slack=u[14:] * p.dt,
            ok=True,
            reason="",
            objective=objective,
            timings={"rows": t1 - t0, "solve": t2 - t1, "total": t3 - t0},
            sigma_min=sigma,
            min_distance=d_min,
            refined=refined,
        )

    # Rows of the tick --------------------------------------------------------------------

    def _rows_compiled(self, q, qdot_prev, Xd, Vd, tb, held, X_WB, finger_openings):
        """The cost, rows and bounds into the program's buffers with the compiled kernels
        (the same as _rows_numpy to rounding). Returns the cost's constant, sigma_min (2,)
        and the smallest collision distance."""
        if self._tracker is not None:
            if finger_openings is None:
                w = self._w_board
            else:
                try:
                    w = self.collision_model._tick_openings(finger_openings)
                except ValueError as e:
                    raise QPError(str(e)) from e
            tracker = self._tracker
            tracker._compiled_rows(q, w, X_WB, _HELD_INDEX[held])
            X, d, Jd = tracker._X, tracker._d, tracker._J
        else:
            X, (d, Jd) = self._X, self._no_rows
            dummy = self._eye4
            _kernels.tracker_frames(
                q, self._w_default, self._X_WBase2, _T_TABLE, _X_L7_GRIPPER, _HAND_Y_L7,
                _POINT_BODY, _POINT_LOCAL, NUM_SPHERES, X, self._P, False, self._P, False,
                dummy, dummy, 0.0, False,
            )  # fmt: skip
        latched = self._latched
        latched[0] = self._X_LR is not None
        if latched[0]:
            self._X_LR_buf[:] = self._X_LR
        box_R, box_t, box_h = self._kbox
        _kernels.qp_rows(
            X, _X_L7TCP, q.reshape(-1), qdot_prev, Xd, Vd, tb, len(held), self._X_LR_buf,
            latched, d, Jd, self._par, box_R, box_t, box_h, self._lim, self._Q, self._b,
            self._M, self._L, self._U, self._J, self._sigma, self._X_WTcp, self._kout,
        )  # fmt: skip
        self._coop_active = len(held) == 2
        if not self._coop_active:
            self._X_LR = None
        elif self._X_LR is None:
            self._X_LR = self._X_LR_buf.copy()
        return float(self._kout[0]), self._sigma.copy(), float(self._kout[1])

    def _rows_numpy(self, q, qdot_prev, Xd, Vd, tb, held, X_WB, finger_openings):
        """The cost, rows and bounds into the program's buffers in numpy (the module
        docstring's formulas). Returns the cost's constant, sigma_min (2,) and the
        smallest collision distance."""
        p = self.params
        # Kinematics (world frame) and collision rows.
        if self._tracker is not None:
            try:
                d, Jd = self._tracker(q[0], q[1], X_WB, held, finger_openings)
            except ValueError as e:
                raise QPError(str(e)) from e
            X = self._tracker.frames
        else:
            d = Jd = None
            X = arm_body_frames(q, self._X_WBase2)
        X_WTcp = X[:, 7] @ _X_L7TCP
        p_tcp = X_WTcp[:, :3, 3]
        J = self._J
        zt = np.swapaxes(X[:, 1:8, :3, 2], 1, 2)  # (2, 3, 7) joint axes
        J[:, :3] = zt
        J[:, 3:] = _cross(X[:, 1:8, :3, 2], p_tcp[:, None, :] - X[:, 1:8, :3, 3]).transpose(0, 2, 1)
        sigma, grad = sigma_min_and_gradient(J)

        # Reference twist: feed-forward + attraction + repulsion (world frame).
        e = np.empty((2, 6))
        R_err = Xd[:, :3, :3] @ np.swapaxes(X_WTcp[:, :3, :3], 1, 2)
        e[0, :3] = _rotvec(R_err[0])
        e[1, :3] = _rotvec(R_err[1])
        e[:, 3:] = Xd[:, :3, 3] - p_tcp
        att = p.k_att * e
        norms = np.sqrt(np.einsum("abi,abi->ab", att.reshape(2, 2, 3), att.reshape(2, 2, 3)))
        scale = np.minimum(1.0, self._v_att_cap / np.maximum(norms, 1e-300))  # (2, 2)
        v_ref = Vd + att * np.repeat(scale, 3, axis=1)
        if self._boxes and p.eta_rep > 0:
            v_ref[:, 3:] += self._repulsion(p_tcp)

        # Cost: 0.5 u^T Q u + b^T u + c.
        JW = J * self._W[None, :, None]
        H = np.swapaxes(JW, 1, 2) @ J  # (2, 7, 7)
        Q, b = self._Q, self._b
        Q[:7, :7] = H[0]
        Q[7:14, 7:14] = H[1]
        Q[:14, :14] *= 2.0 * p.k_track
        Q[self._diag14] += 2.0 * p.damping
        b[:14] = (-2.0 * p.k_track) * np.einsum("aij,ai->aj", JW, v_ref).reshape(-1)
        b[:14] -= p.k_manip * grad.reshape(-1)
        c = p.k_track * float(np.einsum("ai,ai->", v_ref * self._W, v_ref))

        # Tube rows (velocity units): J qdot + s/dt >= c - w/dt (lower, rows 12-23) and
        # J qdot - s/dt <= c + w/dt (upper, rows 0-11), c = e/dt + V_desired.
        A, lb, ub = self._A, self._lb, self._ub
        A.reshape(-1)[self._tube_idx] = np.tile(J.reshape(-1), 2)
        half = np.repeat(tb, 3, axis=1) * self._inv_sqrt3 if tb.shape[1] == 2 else tb
        center = (e * (1.0 / p.dt) + Vd).reshape(-1)
        width = half.reshape(-1) * (1.0 / p.dt)
        ub[:12] = center + width
        lb[12:24] = center - width

        # Collision rows: J_d qdot >= min(xi (d_safe - d) / dt, v_rec), and with braking
        # >= -sqrt(2 gamma a_d (d - d_safe)), a_d = sum_j |J_dj| a_max_j (floored).
        if self._K:
            A[self._row_coll, :14] = Jd
            need = np.minimum(
                (p.collision_gain / p.dt) * (p.d_safe - d), p.collision_recovery_speed
            )
            if p.collision_braking:
                a_d = np.maximum(np.abs(Jd) @ self._a_dt * (1.0 / p.dt), _kernels.COLL_DECEL_FLOOR)
                gap = np.maximum(d - p.d_safe, 0.0)
                need = np.maximum(need, -np.sqrt((2.0 * p.collision_brake_fraction) * a_d * gap))
            lb[self._row_coll] = need
            d_min = float(d.min()) if d.min() < p.influence_distance else np.inf
        else:
            d_min = np.inf

        # Cooperation rows, while both arms hold.
        if len(held) == 2:
            if self._X_LR is None:
                self._X_LR = np.linalg.inv(X_WTcp[0]) @ X_WTcp[1]
            self._coop_rows(X_WTcp, J)
        else:
            self._X_LR = None
            if self._coop_active:
                A[self._row_coop] = 0.0
                lb[self._row_coop] = -np.inf
                ub[self._row_coop] = np.inf
                self._coop_active = False

        # Bounds: velocity, acceleration, joint position damper; then a collision row that
        # no qdot within them meets asks for a fraction of what they allow.
        self._joint_bounds(q.reshape(-1), qdot_prev)
        if self._K and p.collision_braking:
            lo, hi = self._lo[:14], self._hi[:14]
            rows = lb[self._row_coll]
            best = np.maximum(Jd * lo, Jd * hi).sum(axis=1)
            out_of_reach = rows > best
            if out_of_reach.any():
                rate = Jd @ np.minimum(np.maximum(qdot_prev, lo), hi)
                rate += p.collision_brake_fraction * (best - rate)
                lb[self._row_coll] = np.where(out_of_reach, rate, rows)
        return c, sigma, d_min

    # The solve ---------------------------------------------------------------------------

    def _solve_rows(self, c: float):
        """Solves the program in the buffers: the active-set solver (with its check), or
        after its failure and for the other solvers, Drake's solver with the refinement.
        Returns (u or None, refined, reason, solver time [s], objective); u is clipped to
        the bounds, the objective is the cost there (c its constant)."""
        p = self.params
        failed, t_solve = "", 0.0
        if self._active_set:
            ts = time.perf_counter()
            out = self._kcheck
            status = _kernels.qp_solve(
                self._Q, self._b, c, self._M, self._L, self._U, self._u, p.check_tolerance,
                _AS_TOL, _AS_MAX_ITER, out,
            )  # fmt: skip
            t_solve = time.perf_counter() - ts
            if status == _kernels.SOLVED:
                return self._u.copy(), True, "", t_solve, float(out[2])
            failed = f"active set: {_AS_FAILURES[status]}; "
        self._cost.evaluator().UpdateCoefficients(self._Q, self._b, c, is_convex=True)
        self._lin.evaluator().UpdateCoefficients(self._A, self._lb, self._ub)
        self._bounds.evaluator().set_bounds(self._lo, self._hi)
        # With refinement, first at a loose tolerance (the active set is what matters),
        # again at the tight one if the refinement cannot certify the result.
        name = "osqp" if p.solver == "active_set" else p.solver
        u, refined, reason = None, False, ""
        for options in self._passes:
            ts = time.perf_counter()
            result = self._solver.Solve(self.prog, None, options)
            t_solve += time.perf_counter() - ts
            if not result.is_success():
                reason = f"{name}: {result.get_solution_result()}"
                continue
            candidate = result.GetSolution(self._x)
            r = self._M @ candidate
            if p.refine:
                exact = self._refine(candidate, r)
                if exact is not None:
                    u, refined, reason = exact, True, ""
                    break
            reason = self._check(candidate, r)
            if not reason:
                u = candidate
        if u is None:
            return None, False, failed + reason, t_solve, np.inf
        u = np.minimum(np.maximum(u, self._lo), self._hi)
        return u, refined, "", t_solve, float(0.5 * u @ self._Q @ u + self._b @ u + c)

    # Pieces of the tick -----------------------------------------------------------------

    def _posture(self, q: np.ndarray, q_posture, qdot_posture=None) -> float:
        """Adds the posture term of the arms with a finite reference to the cost's Q and
        b; returns its constant."""
        p = self.params

        def by_arm(x, name):
            if isinstance(x, Mapping):
                return (x.get("left"), x.get("right"))
            x = tuple(x)
            if len(x) != 2:
                raise QPError(f"{name} must be a (left, right) pair or a dict by arm")
            return x

        refs = by_arm(q_posture, "q_posture")
        V = np.zeros((2, NUM_JOINTS))
        if qdot_posture is not None:
            for a, v in enumerate(by_arm(qdot_posture, "qdot_posture")):
                if v is None:
                    continue
                v = np.asarray(v, dtype=float)
                if v.shape != (NUM_JOINTS,):
                    raise QPError(f"qdot_posture[{ARMS[a]}] must have shape (7,), got {v.shape}")
                if np.isfinite(v).all():
                    V[a] = v
        active = []
        R = np.empty((2, NUM_JOINTS))
        for a, ref in enumerate(refs):
            if ref is None:
                continue
            ref = np.asarray(ref, dtype=float)
            if ref.shape != (NUM_JOINTS,):
                raise QPError(f"q_posture[{ARMS[a]}] must have shape (7,), got {ref.shape}")
            if np.isfinite(ref).all():
                R[a] = ref
                active.append(a)
        if not active:
            return 0.0
        mu = POSTURE_DAMPING if p.posture_damping is None else p.posture_damping
        if self._compiled:
            mask = self._posture_active
            mask[0], mask[1] = 0 in active, 1 in active
            return _kernels.posture_terms(
                self._J, q, R, V, mask, p.posture_gain, p.posture_speed_max, mu, p.k_posture,
                self._Q, self._b,
            )  # fmt: skip
        idx = active[0] if len(active) == 1 else slice(None)
        J = self._J[idx]
        v = V[idx] + np.clip(p.posture_gain * (R[idx] - q[idx]), -p.posture_speed_max,
                             p.posture_speed_max)  # fmt: skip
        N = _EYE7 - np.swapaxes(J, -1, -2) @ np.linalg.solve(J @ np.swapaxes(J, -1, -2)
                                                              + mu**2 * _EYE6, J)  # fmt: skip
        P = N @ N  # N is symmetric
        Pv = (P @ v[..., None])[..., 0]
        k2 = 2.0 * p.k_posture
        for i, a in enumerate(active):
            Pa, Pva = (P, Pv) if len(active) == 1 else (P[i], Pv[i])
            cols = slice(NUM_JOINTS * a, NUM_JOINTS * (a + 1))
            self._Q[cols, cols] += k2 * Pa
            self._b[cols] -= k2 * Pva
        return p.k_posture * float(np.sum(v * Pv))

    def _held(self, held_by) -> tuple[str, ...]:
        if held_by is None:
            return ()
        if isinstance(held_by, str):
            held_by = (held_by,)
        names = self.collision_model.arm_names if self.collision_model is not None else ARMS
        out = set()
        for arm in held_by:
            if arm in ARMS:
                out.add(ARMS.index(arm))
            elif arm in names:
                out.add(names.index(arm))
            else:
                raise QPError(f"held_by: unknown arm {arm!r}; arms are {ARMS} or {names}")
        return tuple(ARMS[a] for a in sorted(out))

    def _joint_bounds(self, q: np.ndarray, qdot_prev: np.ndarray) -> None:
        """Bounds of qdot (14,): velocity and acceleration limits, joint position damper
        (module docstring), into self._lo / self._hi."""
        p = self.params
        lo_va = np.maximum(-self._v_max, qdot_prev - self._a_dt)
        hi_va = np.minimum(self._v_max, qdot_prev + self._a_dt)
        empty = lo_va > hi_va
        if empty.any():  # qdot_prev beyond the velocity limit: brake toward it
            edge = np.where(qdot_prev > 0, qdot_prev - self._a_dt, qdot_prev + self._a_dt)
            lo_va = np.where(empty, edge, lo_va)
            hi_va = np.where(empty, edge, hi_va)
        xi_dt = p.joint_damper_gain / p.dt
        x = np.concatenate((q - self._lim_lo, self._lim_hi - q))  # distances to the limits
        step = xi_dt * x
        # The fastest approach that braking at a_max, tick by tick, stops within x:
        # v^2 / (2 a) + v dt <= x (the continuous v^2 / (2 a) <= x overshoots by up to
        # v dt / 2: the step taken at v before the braking starts).
        a_dt = self._a_dt2
        brake = np.sqrt(a_dt * a_dt + self._two_a2 * np.maximum(x, 0.0)) - a_dt
        room = np.where(x >= 0.0, np.minimum(step, brake), step)  # allowed motion toward it
        lo = np.minimum(np.maximum(lo_va, -room[:14]), hi_va)
        self._lo[:14] = lo
        self._hi[:14] = np.maximum(np.minimum(hi_va, room[14:]), lo)

    def _repulsion(self, p_tcp: np.ndarray) -> np.ndarray:
        """APF repulsion of each TCP (2, 3) from the static boxes [m/s], (2, 3).

        rho: signed distance from a sphere of radius ``tcp_radius`` at the TCP to each box,
        n its gradient (from the nearest box point to the TCP; the nearest face's normal
        inside); ``v = sum eta (1/rho - 1/rho0) / rho^2 n`` over boxes with rho < rho0
        (rho floored at 1 mm), capped at ``v_rep_max``."""
        p = self.params
        local = np.einsum("kji,akj->aki", self._box_R, p_tcp[:, None, :] - self._box_t)
        e = np.abs(local) - self._box_h  # (2, boxes, 3)
        out = np.maximum(e, 0.0)
        d_out = np.sqrt(np.einsum("aki,aki->ak", out, out))
        e_max = e.max(axis=2)
        rho = d_out + np.minimum(e_max, 0.0) - p.tcp_radius
        near = rho < p.rho0_rep
        if not near.any():
            return np.zeros((2, 3))
        sign = np.where(local >= 0.0, 1.0, -1.0)
        face = e == e_max[..., None]  # inside: the nearest face's normal
        g = (
            np.where((d_out > 0.0)[..., None], out / np.maximum(d_out, 1e-300)[..., None], face)
            * sign
        )
        n = np.einsum("kij,akj->aki", self._box_R, g)
        n /= np.sqrt(np.einsum("aki,aki->ak", n, n))[..., None]
        r = np.maximum(rho, 1e-3)
        mag = np.where(near, p.eta_rep * (1.0 / r - 1.0 / p.rho0_rep) / (r * r), 0.0)
        return _cap_norm(np.einsum("ak,aki->ai", mag, n), p.v_rep_max)

    def _coop_rows(self, X_WTcp: np.ndarray, J: np.ndarray) -> None:
        """omega_R - omega_L = k_c e_rot, v_R - v_L + [r]x omega_L = k_c e_pos."""
        p = self.params
        X_des = X_WTcp[0] @ self._X_LR
        rhs = np.empty(6)
        rhs[:3] = _rotvec(X_des[:3, :3] @ X_WTcp[1, :3, :3].T)
        rhs[3:] = X_des[:3, 3] - X_WTcp[1, :3, 3]
        rhs *= p.coop_gain
        r = (X_WTcp[1, :3, 3] - X_WTcp[0, :3, 3]).tolist()
        rx = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
        rows = self._row_coop
        C = self._A[rows]
        C[:, :7] = -J[0]
        C[3:, :7] += rx @ J[0, :3]
        C[:, 7:14] = J[1]
        self._A[rows] = C
        self._lb[rows] = rhs
        self._ub[rows] = rhs
        self._coop_active = True

    def _check(self, u: np.ndarray, r: np.ndarray) -> str:
        """ "" if u is finite and within the bounds and rows (check_tolerance), else why;
        r = M u."""
        if not np.isfinite(r).all():
            return "non-finite solution"
        viol = np.maximum(self._L - r, r - self._U)
        k = int(np.argmax(viol))
        if viol[k] <= self.params.check_tolerance:
            return ""
        if k >= self.num_rows:
            kind = "velocity bound"
        elif k < NUM_TUBE_ROWS:
            kind = "tube row"
        elif k < self._row_coop.start:
            kind = "collision row"
        else:
            kind = "cooperation row"
        return f"solution violates a {kind} by {viol[k]:.3g}"

    def _refine(self, u: np.ndarray, r: np.ndarray) -> np.ndarray | None:
        """The exact solution on the active set of u, or None.

        The rows and bounds that u meets (within ``_ACTIVE_TOL``) are taken as equalities
        and the KKT system ``[[Q, C^T], [C, 0]] [x; y] = [-b; t]`` solved (regularised by
        1e-10 so that dependent rows do no harm). The row whose multiplier has the worst
        wrong sign leaves the set, else the row or bound that x violates most joins it, for
        a few rounds (a primal-dual active-set step, as OSQP's polishing); the result
        is returned only if it is feasible and its multipliers have the right signs: then
        it satisfies the KKT conditions and is the QP's unique minimiser (Q is positive
        definite).
        """
        n = NUM_VARS
        M, L, U = self._M, self._L, self._U
        if not np.isfinite(r).all():
            return None
        tol = _ACTIVE_TOL * (1.0 + np.abs(r))
        # side: -1 active at the lower bound, +1 at the upper, 2 both (an equality), 0 not.
        side = np.where(U - r <= tol, 1, 0) - np.where(r - L <= tol, 1, 0)
        side[L == U] = 2
        KKT = self._kkt  # [[Q + reg I, C^T], [C, -reg I]], the C blocks filled per round
        KKT[:n, :n] = self._Q
        KKT[:n, :n].flat[:: n + 1] += _KKT_REG
        rhs = self._kkt_rhs
        rhs[:n] = -self._b
        for _ in range(_REFINE_ROUNDS):
            idx = np.flatnonzero(side)
            m = len(idx)
            C = M.take(idx, axis=0)
            KKT[:n, n : n + m] = C.T
            KKT[n : n + m, :n] = C
            si = side.take(idx)
            rhs[n : n + m] = np.where(si > 0, U.take(idx), L.take(idx))
            *_, sol, info = dgesv(KKT[: n + m, : n + m], rhs[: n + m])
            if info != 0:
                return None
            x, y = sol[:n], sol[n:]
            # Qx + b + C^T y = 0: a lower-bound row needs y <= 0, an upper-bound row y >= 0.
            bad = np.where(si == 2, 0.0, -si * y)  # > 0: wrong sign
            k = int(np.argmax(bad)) if m else 0
            if m and bad[k] > 1e-9 * (1.0 + np.abs(y).max()):
                side[idx[k]] = 0  # drop the worst multiplier
                continue
            rx = M @ x
            viol = np.maximum(L - rx, rx - U)
            k = int(np.argmax(viol))
            if viol[k] <= 1e-9 * (1.0 + abs(rx[k])):
                return x
            side[k] = 1 if rx[k] > U[k] else -1  # add the most violated row
        return None

    def _fail(self, reason: str, t0: float, t1: float, t2: float | None = None) -> QPResult:
        t3 = time.perf_counter()
        t2 = t1 if t2 is None else t2
        return QPResult(
            qdot=np.zeros(2 * NUM_JOINTS),
            slack=np.zeros(NUM_SLACK),
            ok=False,
            reason=reason,
            objective=np.inf,
            timings={"rows": t1 - t0, "solve": t2 - t1, "total": t3 - t0},
            sigma_min=np.full(2, np.nan),
            min_distance=np.inf,
        )
