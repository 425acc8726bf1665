"""Force stability check of a held board (paper Eqs. 6-9) as a min-max utilisation LP.

Physics
-------
Board B, mass m, centre of mass at the origin of B, at pose X_WB. Gripper i holds it at
the TCP frame G_i, pose X_BGi, and applies to it the wrench ``w_i = [m_i; f_i]`` (moment
about the TCP, force; both expressed in G_i; Drake's SpatialForce order
``[m_x, m_y, m_z, f_x, f_y, f_z]``). An operation applies ``w_h`` (``torque_B``,
``force_B`` at ``point_B``; in B); gravity ``w_g = [0; m g_W]`` with ``g_W = (0, 0, -g)``.
Static equilibrium about the COM c = p_WB, in the world frame:

    sum_i A_i w_i + Ad*_{W,c <- B} w_h + w_g = 0,
    A_i = Ad*_{W,c <- Gi} = [[R_WGi, [p_WGi - c]x R_WGi], [0, R_WGi]].

Gripper i can apply only wrenches in its box ``w_min <= w_i <= w_max``
(:meth:`bimanual.core.grasps.GripperModel.wrench_box`). The arm holding grasp i, base
at X_WBase_i and configuration q_i, needs the joint torques

    tau_i = g_i(q_i) + J_i(q_i)^T [R_BaseGi m_i; R_BaseGi f_i],

g_i from :func:`bimanual.core.dynamics.gravity_torques` (gravity ``R_BaseW g_W``: a
tilted base works), J_i the TCP Jacobian in the base (rows [angular; linear]), which must
satisfy ``|tau_i| <= tau_max``. The rotation used is the grasp's,
``R_BaseGi = R_BaseW R_WB R_BGi``; q_i is taken to realise the grasp (from the IK).

With two grippers the wrenches are statically indeterminate; the check is the LP

    minimise u  over (w_1, [w_2], u)
    s.t.  equilibrium (6 equalities),
          u w_min <= w_i <= u w_max          (component-wise; w_min < 0 < w_max),
          -u tau_max <= tau_i(w_i) <= u tau_max,
          u >= 0.

u is the smallest common utilisation of every limit; ``u <= 1`` is stable and
``margin = 1 - u`` ranks configurations. The LP is always feasible (for any w_1 a large
enough u satisfies every limit, since every limit is strictly positive) and bounded
(u >= 0), so u is finite whenever the inputs are; a candidate whose q is not finite
(an IK failure) gets ``u = inf``.

Solvers (``solver=``)
---------------------
- ``"ipm"`` (default, production): the equalities are eliminated,
  ``w_2 = A_2^{-1} (b - A_1 w_1)``, leaving 7 variables (w_1, u) and 52 inequalities per
  two-arm candidate; every row is divided by its limit, so each reads
  ``(a_k . w_1 + b_k) / limit_k <= u``, i.e. ``u = max_k`` of affine functions of w_1.
  A Mehrotra predictor-corrector interior-point method solves all candidates at once in
  numpy (batched 7 x 7 normal equations), started strictly feasible and stopped when
  a rigorous bound on u - u* is below ``IPM_GAP_TOL (1 + u)``; about 10-15 iterations.
  With one gripper the equalities fix w_1 and u is a closed form. Candidates the IPM
  does not finish in ``IPM_MAX_ITER`` iterations (about 1 in 1,000 of arbitrary random
  geometries, where the normal equations lose accuracy before the bound is met) fall
  back to ``"highs"`` and are flagged in ``fallback``.
- ``"highs"``: scipy.optimize.linprog(method="highs") on each candidate's full LP
  (variables w_1, w_2, u; the equalities kept), tolerances 1e-10. The independent
  reference of the tests.
- ``"highs-block"``: sparse block-diagonal LPs, each holding ``HIGHS_BLOCK_SIZE``
  candidates (``block_size=0``: one LP holding all N), minimising the sum of their u's
  (the blocks share no variable or constraint, so the sum is minimal exactly when each
  block's u is; ``tests/test_stability.py`` checks it against per-candidate LPs).
- ``"clarabel"``: Drake's MathematicalProgram with the Clarabel solver, per candidate.

Every route reports the certificate polished the same way: w_1 is the solver's, the
other gripper's wrench is recomputed from the equilibrium (with one gripper w_1 is the
equilibrium's unique solution), and u is recomputed as the certificate's largest
utilisation. So the equilibrium holds to round-off (~1e-12), the certificate satisfies
its limits at the reported u exactly, and the reported u is never below the LP's
optimum (it is the u of a feasible point); a solver's inaccuracy can only raise it.

Choice by measurement (``benchmarks/bench_stability.py``, two-arm candidates in the
default workcell, about half of them stable; 2-core machine, best of 3; the ranges are
two runs, this VM's timings vary by up to 2x between runs):

    route [checks/s]            N = 100        N = 1000       N = 5000
    ipm                         8,400-13,800   8,000-14,600   7,800-13,100
    highs-block, blocks of 50   1,200-1,870    1,130-1,450    1,580-1,600
    highs-block, one LP         1,820-1,840      470-490      (one run: ~65 s)
    highs, per candidate          390-530        390-440      -
    clarabel, per candidate     3,600-3,630    2,600-3,800    -

``"ipm"`` is the default: 2-5x faster than Clarabel and 4-35x faster than the HiGHS
routes, and within 1e-9 of ``"highs"`` in u (Clarabel's default tolerances: about
4e-8). One block-diagonal LP slows down faster than linearly with N, hence the blocks.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from bimanual.core import kinematics
from bimanual.core.dynamics import DEFAULT_FINGER_OPENING, gravity_torques
from bimanual.core.grasps import Grasp, GripperModel
from bimanual.core.panda import NUM_JOINTS, TAU_MAX
from bimanual.core.statics import GRAVITY, skew, wrench_about_origin
from bimanual.errors import BimanualError

SOLVERS = ("ipm", "highs", "highs-block", "clarabel")

IPM_MAX_ITER = 30
IPM_GAP_TOL = 1e-9  # bound on u - u*, relative to 1 + u [-]
IPM_STEP = 0.99  # fraction of the step to the boundary [-]
IPM_REGULARISATION = 1e-15  # added to the unit diagonal of the scaled normal matrix [-]
# Candidates per IPM batch (the fastest size measured: larger batches fall out of cache).
IPM_CHUNK_SIZE = 512
HIGHS_TOL = 1e-10  # primal and dual feasibility tolerances given to HiGHS [-]
# Candidates per block-diagonal LP of the "highs-block" route. HiGHS's time grows faster
# than linearly with the number of blocks (one LP of 1,000 two-arm candidates is about 5x
# slower per candidate than LPs of 50; benchmarks/bench_stability.py), so the route
# solves blocks of this many.
HIGHS_BLOCK_SIZE = 50


class StabilityInputError(BimanualError, ValueError):
    """An input of the stability check has the wrong shape or value."""


# ---------------------------------------------------------------------------------------
# Results
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StabilityResult:
    """The stability check of one configuration.

    Attributes:
        u: utilisation, the smallest common fraction of every limit that the best wrench
            distribution needs [-]; inf if the check has no solution.
        margin: ``1 - u`` [-].
        stable: ``u <= 1``.
        w_G: (k, 6) certifying wrench of each gripper on the board, in its TCP frame G_i
            about the TCP, ``[m; f]`` [N m, N].
        w_W: (k, 6) the same wrenches expressed in the world frame, still about each TCP.
        tau: (k, 7) joint torques of each arm holding its grasp, ``g_i + J_i^T w_i^Base``
            [N m].
        u_box: largest utilisation of a gripper's wrench box component,
            ``max_j max(w_j / w_max_j, w_j / w_min_j)`` [-].
        u_torque: largest joint torque utilisation ``max_j |tau_j| / tau_max_j`` [-].
        solver: the route that computed it (one of ``SOLVERS``).
    """

    u: float
    margin: float
    stable: bool
    w_G: np.ndarray
    w_W: np.ndarray
    tau: np.ndarray
    u_box: float
    u_torque: float
    solver: str


@dataclass(frozen=True)
class StabilityBatchResult:
    """The stability checks of N candidates with k grippers each (the fields of
    :class:`StabilityResult` with a leading candidate axis).

    Attributes:
        u: (N,) utilisation [-]; inf where the check has no solution (then the
            wrenches and torques are NaN).
        margin: (N,) ``1 - u``.
        stable: (N,) ``u <= 1``.
        w_G: (N, k, 6) certifying gripper wrenches in G_i about the TCP [N m, N].
        w_W: (N, k, 6) the same in the world frame, about each TCP.
        tau: (N, k, 7) joint torques [N m].
        u_box: (N,) largest wrench box utilisation [-].
        u_torque: (N,) largest joint torque utilisation [-].
        solver: the route that computed them.
        fallback: (N,) bool, candidates the IPM left to ``"highs"``.
    """

    u: np.ndarray
    margin: np.ndarray
    stable: np.ndarray
    w_G: np.ndarray
    w_W: np.ndarray
    tau: np.ndarray
    u_box: np.ndarray
    u_torque: np.ndarray
    solver: str
    fallback: np.ndarray

    def __len__(self) -> int:
        return self.u.shape[0]

    def result(self, n: int) -> StabilityResult:
        """Candidate n as a :class:`StabilityResult`."""
        return StabilityResult(
            u=float(self.u[n]),
            margin=float(self.margin[n]),
            stable=bool(self.stable[n]),
            w_G=self.w_G[n],
            w_W=self.w_W[n],
            tau=self.tau[n],
            u_box=float(self.u_box[n]),
            u_torque=float(self.u_torque[n]),
            solver=self.solver,
        )


# ---------------------------------------------------------------------------------------
# Operation wrenches
# ---------------------------------------------------------------------------------------


def operation_wrench_about_com(
    point_B: np.ndarray, force_B: np.ndarray, torque_B: np.ndarray | None = None
) -> np.ndarray:
    """An operation's wrench on the board, about the COM in B: ``[tau + p x f; f]``.

    Args:
        point_B: (..., 3) where the force acts, in B [m].
        force_B: (..., 3) force on the board, in B [N].
        torque_B: (..., 3) pure moment on the board, in B [N m] (default none).

    Returns:
        (..., 6) ``[m_c; f]`` [N m, N].
    """
    p = np.asarray(point_B, dtype=float)
    f = np.asarray(force_B, dtype=float)
    tau = np.zeros(3) if torque_B is None else np.asarray(torque_B, dtype=float)
    for name, a in (("point_B", p), ("force_B", f), ("torque_B", tau)):
        if a.ndim == 0 or a.shape[-1] != 3 or not np.all(np.isfinite(a)):
            raise StabilityInputError(f"{name} must be finite with 3 entries, got {a}")
    return wrench_about_origin(p, f, tau)


def _operation_wrench(operation_wrench_B, n: int) -> np.ndarray:
    """(n, 6) operation wrenches about the COM in B from None, a 6-vector (or (n, 6)),
    or a tuple (point_B, force_B[, torque_B])."""
    if operation_wrench_B is None:
        return np.zeros((n, 6))
    if isinstance(operation_wrench_B, tuple) and len(operation_wrench_B) in (2, 3):
        w = operation_wrench_about_com(*operation_wrench_B)
    else:
        w = np.asarray(operation_wrench_B, dtype=float)
    if w.shape not in ((6,), (n, 6)) or not np.all(np.isfinite(w)):
        raise StabilityInputError(
            "operation_wrench_B must be None, (point_B, force_B[, torque_B]), a finite "
            f"6-vector [m_c; f] about the COM in B, or one per candidate ({n}, 6); got "
            f"shape {np.shape(w)}"
        )
    return np.broadcast_to(w, (n, 6)).copy()


# ---------------------------------------------------------------------------------------
# The problem data
# ---------------------------------------------------------------------------------------


def _check_poses(name: str, X: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    X = np.asarray(X, dtype=float)
    if X.shape != (*shape, 4, 4):
        raise StabilityInputError(f"{name} must have shape {(*shape, 4, 4)}, got {X.shape}")
    if not np.all(np.isfinite(X)):
        raise StabilityInputError(f"{name} must be finite")
    R = X[..., :3, :3]
    err = np.abs(R @ np.swapaxes(R, -1, -2) - np.eye(3)).max(initial=0.0)
    if err > 1e-6 or np.any(np.linalg.det(R) < 0):
        raise StabilityInputError(f"{name} must hold rigid transforms (rotation error {err})")
    return X


def _adjoint_dual(R: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(..., 6, 6) map of a wrench in a frame F (rotation R = R_WF) about F's origin to
    the world frame about a point at -r from F's origin: ``[[R, [r]x R], [0, R]]``."""
    A = np.zeros((*R.shape[:-2], 6, 6))
    A[..., :3, :3] = R
    A[..., 3:, 3:] = R
    A[..., :3, 3:] = skew(r) @ R
    return A


def _adjoint_dual_inv(R: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Inverse of :func:`_adjoint_dual`: ``[[R^T, -R^T [r]x], [0, R^T]]``."""
    Rt = np.swapaxes(R, -1, -2)
    A = np.zeros((*R.shape[:-2], 6, 6))
    A[..., :3, :3] = Rt
    A[..., 3:, 3:] = Rt
    A[..., :3, 3:] = -Rt @ skew(r)
    return A


@dataclass
class _Problem:
    """All candidates' LP data. N candidates, k grippers.

    A: (N, k, 6, 6) gripper wrench (G_i, about the TCP) -> world wrench about the COM.
    A_inv: (N, k, 6, 6) its inverse.
    b: (N, 6) right-hand side of the equilibrium ``sum_i A_i w_i = b``.
    T: (N, k, 7, 6) ``tau_i = g_i + T_i w_i``.
    g: (N, k, 7) gravity torques of the arms.
    R_WG: (N, k, 3, 3).
    w_min, w_max: (6,) gripper box; tau_max: (7,).
    ok: (N,) candidates with finite data (q finite).
    """

    A: np.ndarray
    A_inv: np.ndarray
    b: np.ndarray
    T: np.ndarray
    g: np.ndarray
    R_WG: np.ndarray
    w_min: np.ndarray
    w_max: np.ndarray
    tau_max: np.ndarray
    ok: np.ndarray

    @property
    def n(self) -> int:
        return self.b.shape[0]

    @property
    def k(self) -> int:
        return self.A.shape[1]


def _build_problem(
    X_WB, X_BG, q, X_WBase, board_mass, operation_wrench_B, gripper, tau_max, g, finger_opening
) -> _Problem:
    X_WB = np.asarray(X_WB, dtype=float)
    if X_WB.ndim != 3:
        raise StabilityInputError(f"X_WB must have shape (N, 4, 4), got {X_WB.shape}")
    n = X_WB.shape[0]
    X_WB = _check_poses("X_WB", X_WB, (n,))
    X_BG = np.asarray(X_BG, dtype=float)
    if X_BG.ndim != 4 or X_BG.shape[1] not in (1, 2):
        raise StabilityInputError(
            f"X_BG must have shape (N, k, 4, 4) with k = 1 or 2 grippers, got {X_BG.shape}"
        )
    k = X_BG.shape[1]
    X_BG = _check_poses("X_BG", X_BG, (n, k))
    q = np.asarray(q, dtype=float)
    if q.shape != (n, k, NUM_JOINTS):
        raise StabilityInputError(f"q must have shape {(n, k, NUM_JOINTS)}, got {q.shape}")
    X_WBase = np.asarray(X_WBase, dtype=float)
    if X_WBase.shape == (k, 4, 4):
        X_WBase = np.broadcast_to(X_WBase, (n, k, 4, 4))
    X_WBase = _check_poses("X_WBase", X_WBase, (n, k))
    if not (np.isfinite(board_mass) and board_mass > 0):
        raise StabilityInputError(f"board_mass must be positive, got {board_mass}")
    if not (np.isfinite(g) and g >= 0):
        raise StabilityInputError(f"g must be non-negative, got {g}")
    if not isinstance(gripper, GripperModel):
        raise StabilityInputError(f"gripper must be a GripperModel, got {type(gripper)}")
    w_min, w_max = gripper.wrench_box()
    tau_max = np.asarray(tau_max, dtype=float)
    if tau_max.shape != (NUM_JOINTS,) or not np.all(np.isfinite(tau_max) & (tau_max > 0)):
        raise StabilityInputError(f"tau_max must be 7 positive torques, got {tau_max}")
    w_h_B = _operation_wrench(operation_wrench_B, n)

    R_WB, p_WB = X_WB[:, :3, :3], X_WB[:, :3, 3]
    X_WG = X_WB[:, None] @ X_BG
    R_WG, p_WG = X_WG[..., :3, :3], X_WG[..., :3, 3]
    A = _adjoint_dual(R_WG, p_WG - p_WB[:, None])
    A_inv = _adjoint_dual_inv(R_WG, p_WG - p_WB[:, None])
    w_h_W = np.concatenate(
        (np.einsum("nij,nj->ni", R_WB, w_h_B[:, :3]), np.einsum("nij,nj->ni", R_WB, w_h_B[:, 3:])),
        axis=1,
    )
    b = -w_h_W
    b[:, 5] += board_mass * g

    ok = np.all(np.isfinite(q), axis=(1, 2))
    q_safe = np.where(ok[:, None, None], q, 0.0)
    R_BaseW = np.swapaxes(X_WBase[..., :3, :3], -1, -2)
    R_BaseG = R_BaseW @ R_WG
    g_Base = R_BaseW @ np.array([0.0, 0.0, -g])
    tau_g = gravity_torques(q_safe, g_Base=g_Base, finger_opening=finger_opening)
    J = kinematics.geometric_jacobian(q_safe)  # (N, k, 6, 7)
    Jt = np.swapaxes(J, -1, -2)
    T = np.concatenate((Jt[..., :3] @ R_BaseG, Jt[..., 3:] @ R_BaseG), axis=-1)
    return _Problem(A, A_inv, b, T, tau_g, R_WG, w_min, w_max, tau_max, ok)


def _utilisation(v: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``max(v / hi, v / lo)`` component-wise, lo < 0 < hi."""
    return np.maximum(v / hi, v / lo)


def _certificate(problem: _Problem, w1: np.ndarray, solver: str, fallback=None):
    """Polished certificate from the first gripper's wrenches w1 (N, 6): the other
    gripper's from the equilibrium, then torques and utilisations."""
    P = problem
    if P.k == 1:
        w_G = np.einsum("nij,nj->ni", P.A_inv[:, 0], P.b)[:, None]
    else:
        rest = P.b - np.einsum("nij,nj->ni", P.A[:, 0], w1)
        w2 = np.einsum("nij,nj->ni", P.A_inv[:, 1], rest)
        w_G = np.stack((w1, w2), axis=1)
    tau = P.g + np.einsum("nkij,nkj->nki", P.T, w_G)
    w_W = np.concatenate(
        (
            np.einsum("nkij,nkj->nki", P.R_WG, w_G[..., :3]),
            np.einsum("nkij,nkj->nki", P.R_WG, w_G[..., 3:]),
        ),
        axis=-1,
    )
    u_box = _utilisation(w_G, P.w_min, P.w_max).max(axis=(1, 2))
    u_torque = (np.abs(tau) / P.tau_max).max(axis=(1, 2))
    bad = ~P.ok | ~np.all(np.isfinite(w_G), axis=(1, 2))
    u_box = np.where(bad, np.inf, u_box)
    u_torque = np.where(bad, np.inf, u_torque)
    w_G, w_W, tau = (np.where(bad[:, None, None], np.nan, a) for a in (w_G, w_W, tau))
    u = np.maximum(u_box, u_torque)
    return StabilityBatchResult(
        u=u,
        margin=1.0 - u,
        stable=u <= 1.0,
        w_G=w_G,
        w_W=w_W,
        tau=tau,
        u_box=u_box,
        u_torque=u_torque,
        solver=solver,
        fallback=np.zeros(P.n, dtype=bool) if fallback is None else fallback,
    )


# ---------------------------------------------------------------------------------------
# Route "ipm": eliminated equalities, batched interior point
# ---------------------------------------------------------------------------------------


def _reduced_rows(P: _Problem, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For the two-gripper candidates idx: rows ``G omega - u <= h`` of the reduced LP in
    the scaled variable omega = w_1 / w_max (so ``w_1 = w_max * omega``).

    Every limited quantity is affine in w_1, ``v = a w_1 + c`` (the first gripper's
    wrench, the second's ``w_2 = P w_1 + p0``, both arms' torques); its limits lo < 0 < hi
    give the rows ``(a w_1 + c) / hi <= u`` and ``(a w_1 + c) / lo <= u``.

    Returns:
        G (n, 52, 6), h (n, 52).
    """
    A1, A2inv = P.A[idx, 0], P.A_inv[idx, 1]
    Pm = -A2inv @ A1  # (n, 6, 6)
    p0 = np.einsum("nij,nj->ni", A2inv, P.b[idx])
    T1, T2 = P.T[idx, 0], P.T[idx, 1]
    n = idx.shape[0]
    a = np.concatenate((np.broadcast_to(np.eye(6), (n, 6, 6)), Pm, T1, T2 @ Pm), axis=1)
    c = np.concatenate(
        (np.zeros((n, 6)), p0, P.g[idx, 0], P.g[idx, 1] + np.einsum("nij,nj->ni", T2, p0)),
        axis=1,
    )
    hi = np.concatenate((P.w_max, P.w_max, P.tau_max, P.tau_max))
    lo = np.concatenate((P.w_min, P.w_min, -P.tau_max, -P.tau_max))
    scale = np.concatenate((1.0 / hi, 1.0 / lo))
    a = a * P.w_max  # columns in the scaled variable omega
    G = np.concatenate((a, a), axis=1) * scale[:, None]
    h = -np.concatenate((c, c), axis=1) * scale
    return G, h


def _ipm_minmax(G: np.ndarray, h: np.ndarray, x0: np.ndarray, kappa: float = 1.0):
    """Solves ``min u s.t. G x - u <= h`` for a batch, by Mehrotra's predictor-corrector.

    In the inequality form ``min c^T y s.t. Gt y + s = h, s >= 0`` with y = (x, u),
    ``Gt = [G, -1]``, c = e_u, and the dual ``Gt^T z + c = r_d, z >= 0``, each iteration
    solves the normal equations ``(Gt^T D Gt) dy = r`` with ``D = diag(z / s)`` for the
    affine (sigma = 0) and the centred-corrected direction (sigma = (mu_aff / mu)^3),
    then steps a fraction ``IPM_STEP`` towards the boundary, separately in the primal
    (y, s) and the dual z. The start is strictly feasible (u = max row + 1), so every
    iterate is primal feasible and its u an upper bound of the optimum u*.

    Stopping rule, rigorous for any iterate: for the optimum y*,
    ``u* = c^T y* = r_d^T y* - z^T Gt y* >= r_d^T y* - h^T z``, and if every feasible
    point has ``|x_j| <= kappa u`` (true for the caller's scaled box rows),
    ``|r_d^T y*| <= kappa u ||r_d||_1``. So ``lb = -h^T z - kappa u ||r_d||_1 <= u*``,
    and a candidate stops when ``u - lb <= IPM_GAP_TOL (1 + u)``.

    Args:
        G: (n, m, d) rows; h: (n, m); x0: (n, d) start.
        kappa: bound on ``|x_j| / u`` over the feasible set (>= 1).

    Returns:
        x (n, d), u (n,), converged (n,) bool.
    """
    n, m, d = G.shape
    Gt = np.concatenate((G, -np.ones((n, m, 1))), axis=2)
    GtT = np.swapaxes(Gt, 1, 2).copy()
    y = np.concatenate((x0, np.zeros((n, 1))), axis=1)[:, :, None]  # column vectors
    h = h[:, :, None]
    y[:, d, 0] = (G @ x0[:, :, None] - h).max(axis=(1, 2)) + 1.0
    s = h - Gt @ y
    z = np.full((n, m, 1), 1.0 / m)
    c = np.zeros((d + 1, 1))
    c[d] = 1.0

    x_out = np.empty((n, d))
    u_out = np.empty(n)
    converged = np.zeros(n, dtype=bool)
    active = np.arange(n)
    for _ in range(IPM_MAX_ITER):
        r_d = GtT @ z + c
        r_p = Gt @ y + s - h
        sz = s * z
        u = y[:, d, 0]
        lower = -(h * z).sum(axis=(1, 2)) - kappa * np.abs(u) * np.abs(r_d).sum(axis=(1, 2))
        gap = u - lower
        done = gap <= IPM_GAP_TOL * (1.0 + np.abs(u))
        broken = ~np.isfinite(gap)  # left unconverged (the caller falls back)
        if np.any(done | broken):
            x_out[active[done]] = y[done, :d, 0]
            u_out[active[done]] = y[done, d, 0]
            converged[active[done]] = True
            x_out[active[broken]] = np.nan
            u_out[active[broken]] = np.nan
            keep = ~(done | broken)
            active = active[keep]
            if active.size == 0:
                break
            Gt, GtT, h, y, s, z, r_d, r_p, sz = (
                a[keep] for a in (Gt, GtT, h, y, s, z, r_d, r_p, sz)
            )
        mu = sz.sum(axis=(1, 2)) / m
        D = z / s
        # Normal matrix, Jacobi-scaled to unit diagonal. Near the optimum of a degenerate
        # LP (fewer than d + 1 active rows) it becomes singular; a small regularisation
        # of the scaled matrix keeps the solve finite. The directions then are slightly
        # inexact, which the next iteration's residuals correct (the primal residual is
        # not affected: ds = -r_p - Gt dy).
        M = GtT @ (D * Gt)
        scale = 1.0 / np.sqrt(np.einsum("nii->ni", M))
        M *= scale[:, :, None] * scale[:, None, :]
        np.einsum("nii->ni", M)[...] += IPM_REGULARISATION
        try:
            M_inv = np.linalg.inv(M)
        except np.linalg.LinAlgError:  # singular despite the regularisation
            M_inv = np.linalg.pinv(M, hermitian=True)
        M_inv *= scale[:, :, None] * scale[:, None, :]
        base = -r_d - GtT @ (D * r_p)

        def direction(r_c, D=D, M_inv=M_inv, base=base, GtT=GtT, Gt=Gt, r_p=r_p, s=s):
            r_cs = r_c / s
            dy = M_inv @ (base + GtT @ r_cs)
            Gdy = Gt @ dy
            return dy, -r_p - Gdy, D * (Gdy + r_p) - r_cs

        def max_step(v, dv):
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = np.where(dv < 0, -v / dv, np.inf)
            return np.minimum(1.0, ratio.min(axis=(1, 2)))[:, None, None]

        dy_a, ds_a, dz_a = direction(sz)
        ap, ad = max_step(s, ds_a), max_step(z, dz_a)
        mu_aff = ((s + ap * ds_a) * (z + ad * dz_a)).sum(axis=(1, 2)) / m
        sigma_mu = ((mu_aff / mu) ** 3 * mu)[:, None, None]
        dy, ds, dz = direction(sz + ds_a * dz_a - sigma_mu)
        ap = IPM_STEP * max_step(s, ds)
        ad = IPM_STEP * max_step(z, dz)
        y = y + ap * dy
        s = s + ap * ds
        z = z + ad * dz
    if active.size:
        x_out[active] = y[:, :d, 0]
        u_out[active] = y[:, d, 0]
    return x_out, u_out, converged


def _solve_ipm(P: _Problem) -> StabilityBatchResult:
    w1 = np.zeros((P.n, 6))
    fallback = np.zeros(P.n, dtype=bool)
    if P.k == 2:
        # Feasible points have w_min u <= w_1 <= w_max u, so |w_1 / w_max| <= kappa u.
        kappa = float(np.max(np.maximum(1.0, -P.w_min / P.w_max)))
        valid = np.flatnonzero(P.ok)
        for chunk in range(0, valid.size, IPM_CHUNK_SIZE):
            idx = valid[chunk : chunk + IPM_CHUNK_SIZE]
            G, h = _reduced_rows(P, idx)
            # Start: each gripper carries half of the load about the COM.
            w_half = np.einsum("nij,nj->ni", P.A_inv[idx, 0], 0.5 * P.b[idx])
            x, _, converged = _ipm_minmax(G, h, w_half / P.w_max, kappa)
            w1[idx] = x * P.w_max
            if not np.all(converged):
                rest = idx[~converged]
                w1[rest] = _solve_highs_w1(P, rest)
                fallback[rest] = True
    return _certificate(P, w1, "ipm", fallback)


# ---------------------------------------------------------------------------------------
# Routes with the full LP (equalities kept): HiGHS per candidate, block-diagonal, Clarabel
# ---------------------------------------------------------------------------------------


def _full_lp(P: _Problem, idx: np.ndarray):
    """Dense per-candidate data of the full LP over x = (w_1, ..., w_k, u):
    ``A_eq x = b_eq`` (n, 6, 6k + 1), ``A_ub x <= b_ub`` (n, 26k, 6k + 1), u >= 0."""
    n, k = idx.shape[0], P.k
    nv = 6 * k + 1
    A_eq = np.zeros((n, 6, nv))
    for i in range(k):
        A_eq[:, :, 6 * i : 6 * i + 6] = P.A[idx, i]
    b_eq = P.b[idx]
    blocks, rhs = [], []
    eye = np.broadcast_to(np.eye(6), (n, 6, 6))
    for i in range(k):
        cols = slice(6 * i, 6 * i + 6)
        # w_i - u w_max <= 0 and -w_i + u w_min <= 0.
        for sign, lim in ((1.0, P.w_max), (-1.0, P.w_min)):
            Ab = np.zeros((n, 6, nv))
            Ab[:, :, cols] = sign * eye
            Ab[:, :, -1] = -sign * lim
            blocks.append(Ab)
            rhs.append(np.zeros((n, 6)))
        # +-(g_i + T_i w_i) - u tau_max <= 0.
        for sign in (1.0, -1.0):
            At = np.zeros((n, NUM_JOINTS, nv))
            At[:, :, cols] = sign * P.T[idx, i]
            At[:, :, -1] = -P.tau_max
            blocks.append(At)
            rhs.append(-sign * P.g[idx, i])
    A_ub = np.concatenate(blocks, axis=1)
    b_ub = np.concatenate(rhs, axis=1)
    return A_eq, b_eq, A_ub, b_ub


def _highs_options() -> dict:
    return {"primal_feasibility_tolerance": HIGHS_TOL, "dual_feasibility_tolerance": HIGHS_TOL}


def _solve_highs_w1(P: _Problem, idx: np.ndarray) -> np.ndarray:
    """First gripper's wrench from per-candidate HiGHS LPs (NaN where the LP fails)."""
    from scipy.optimize import linprog

    A_eq, b_eq, A_ub, b_ub = _full_lp(P, idx)
    nv = A_eq.shape[2]
    c = np.zeros(nv)
    c[-1] = 1.0
    bounds = [(None, None)] * (nv - 1) + [(0.0, None)]
    w1 = np.full((idx.shape[0], 6), np.nan)
    for j in range(idx.shape[0]):
        res = linprog(
            c,
            A_ub=A_ub[j],
            b_ub=b_ub[j],
            A_eq=A_eq[j],
            b_eq=b_eq[j],
            bounds=bounds,
            method="highs",
            options=_highs_options(),
        )
        if res.status == 0:
            w1[j] = res.x[:6]
    return w1


def _solve_highs(P: _Problem) -> StabilityBatchResult:
    w1 = np.full((P.n, 6), np.nan)
    idx = np.flatnonzero(P.ok)
    if idx.size:
        w1[idx] = _solve_highs_w1(P, idx)
    return _certificate(P, _mark_failed(P, w1), "highs")


def _mark_failed(P: _Problem, w1: np.ndarray) -> np.ndarray:
    """Marks failed LPs (NaN w1) as not ok, so that their u is inf."""
    failed = ~np.all(np.isfinite(w1), axis=1)
    P.ok = P.ok & ~failed
    return np.where(failed[:, None], 0.0, w1)


def _highs_block_w1(P: _Problem, idx: np.ndarray) -> np.ndarray:
    """First gripper's wrench of candidates idx from ONE block-diagonal HiGHS LP."""
    from scipy.optimize import linprog
    from scipy.sparse import coo_array

    A_eq, b_eq, A_ub, b_ub = _full_lp(P, idx)
    n, _, nv = A_eq.shape

    def block_diag(blocks: np.ndarray):
        rows, cols = np.nonzero(np.ones(blocks.shape[1:], dtype=bool))
        offsets = np.arange(n)[:, None]
        r = (offsets * blocks.shape[1] + rows).ravel()
        cl = (offsets * nv + cols).ravel()
        data = blocks.reshape(-1)
        keep = data != 0.0
        shape = (n * blocks.shape[1], n * nv)
        return coo_array((data[keep], (r[keep], cl[keep])), shape=shape).tocsc()

    c = np.zeros((n, nv))
    c[:, -1] = 1.0
    lower = np.tile(np.r_[np.full(nv - 1, -np.inf), 0.0], n)
    res = linprog(
        c.ravel(),
        A_ub=block_diag(A_ub),
        b_ub=b_ub.ravel(),
        A_eq=block_diag(A_eq),
        b_eq=b_eq.ravel(),
        bounds=np.column_stack((lower, np.full(n * nv, np.inf))),
        method="highs",
        options=_highs_options(),
    )
    if res.status == 0:
        return res.x.reshape(n, nv)[:, :6]
    return _solve_highs_w1(P, idx)  # one failing block spoils the joint LP


def _solve_highs_block(P: _Problem, block_size: int | None = None) -> StabilityBatchResult:
    size = HIGHS_BLOCK_SIZE if block_size is None else int(block_size)
    w1 = np.full((P.n, 6), np.nan)
    valid = np.flatnonzero(P.ok)
    size = valid.size if size <= 0 else size
    for chunk in range(0, valid.size, max(size, 1)):
        idx = valid[chunk : chunk + size]
        w1[idx] = _highs_block_w1(P, idx)
    return _certificate(P, _mark_failed(P, w1), "highs-block")


def _solve_clarabel(P: _Problem) -> StabilityBatchResult:
    from pydrake.solvers import ClarabelSolver, MathematicalProgram

    solver = ClarabelSolver()
    w1 = np.full((P.n, 6), np.nan)
    idx = np.flatnonzero(P.ok)
    if idx.size:
        A_eq, b_eq, A_ub, b_ub = _full_lp(P, idx)
        nv = A_eq.shape[2]
        for j in range(idx.shape[0]):
            prog = MathematicalProgram()
            x = prog.NewContinuousVariables(nv, "x")
            prog.AddLinearEqualityConstraint(A_eq[j], b_eq[j], x)
            prog.AddLinearConstraint(A_ub[j], np.full(A_ub.shape[1], -np.inf), b_ub[j], x)
            prog.AddBoundingBoxConstraint(0.0, np.inf, x[-1])
            prog.AddLinearCost(x[-1])
            result = solver.Solve(prog)
            if result.is_success():
                w1[idx[j]] = result.GetSolution(x)[:6]
    return _certificate(P, _mark_failed(P, w1), "clarabel")


_ROUTES = {
    "ipm": _solve_ipm,
    "highs": _solve_highs,
    "highs-block": _solve_highs_block,
    "clarabel": _solve_clarabel,
}


# ---------------------------------------------------------------------------------------
# Public API
# ---------------------------------------------------------------------------------------


def check_stability_batch(
    X_WB: np.ndarray,
    X_BG: np.ndarray,
    q: np.ndarray,
    X_WBase: np.ndarray,
    board_mass: float,
    operation_wrench_B=None,
    *,
    gripper: GripperModel | None = None,
    tau_max: np.ndarray = TAU_MAX,
    g: float = GRAVITY,
    finger_opening: float = DEFAULT_FINGER_OPENING,
    solver: str = "ipm",
    block_size: int | None = None,
) -> StabilityBatchResult:
    """Stability checks of N candidate configurations with k = 1 or 2 grippers each.

    Solves the min-max utilisation LP of the module docstring for every candidate.

    Args:
        X_WB: (N, 4, 4) board poses [m].
        X_BG: (N, k, 4, 4) grasps (TCP frames in B) [m].
        q: (N, k, 7) configurations of the arms holding them [rad]; a candidate with a
            non-finite entry (failed IK) gets u = inf.
        X_WBase: (k, 4, 4) or (N, k, 4, 4) poses of the arms' bases (``panda_link0``) [m].
        board_mass: [kg].
        operation_wrench_B: the operation's wrench on the board: None, a tuple
            ``(point_B, force_B[, torque_B])`` [m, N, N m] (shared or with a leading N
            axis), or ``[m_c; f]`` about the COM in B, (6,) shared or (N, 6) [N m, N].
        gripper: the gripper's friction model (default ``GripperModel()``).
        tau_max: (7,) joint torque limits [N m].
        g: gravity [m/s^2], along -z of the world.
        finger_opening: finger opening for the hands' gravity torques [m].
        solver: one of ``SOLVERS`` (module docstring); ``"ipm"`` is the fast one.
        block_size: candidates per LP of the ``"highs-block"`` route (None:
            ``HIGHS_BLOCK_SIZE``; 0: one LP holding all N).

    Returns:
        :class:`StabilityBatchResult`.
    """
    if solver not in _ROUTES:
        raise StabilityInputError(f"unknown solver {solver!r}; expected one of {SOLVERS}")
    gripper = GripperModel() if gripper is None else gripper
    P = _build_problem(
        X_WB, X_BG, q, X_WBase, board_mass, operation_wrench_B, gripper, tau_max, g, finger_opening
    )
    if solver == "highs-block":
        return _solve_highs_block(P, block_size)
    return _ROUTES[solver](P)


def check_stability(
    X_WB: np.ndarray,
    grasps: Sequence[np.ndarray | Grasp],
    q: Sequence[np.ndarray],
    X_WBase: Sequence[np.ndarray],
    board_mass: float,
    operation_wrench_B=None,
    *,
    gripper: GripperModel | None = None,
    tau_max: np.ndarray = TAU_MAX,
    g: float = GRAVITY,
    finger_opening: float = DEFAULT_FINGER_OPENING,
    solver: str = "ipm",
) -> StabilityResult:
    """Stability check of one configuration (one or two grippers).

    Args:
        X_WB: (4, 4) board pose [m].
        grasps: one or two grasps, each a :class:`~bimanual.core.grasps.Grasp` or its
            X_BG (4, 4).
        q: the holding arms' configurations, one (7,) per grasp [rad].
        X_WBase: the holding arms' base poses, one (4, 4) per grasp [m].
        board_mass: [kg].
        operation_wrench_B: None, ``(point_B, force_B[, torque_B])`` in B [m, N, N m],
            or a 6-vector ``[m_c; f]`` about the COM in B [N m, N].
        gripper, tau_max, g, finger_opening, solver: as in :func:`check_stability_batch`.

    Returns:
        :class:`StabilityResult`.
    """
    grasps = list(grasps)
    if len(grasps) not in (1, 2):
        raise StabilityInputError(f"need one or two grasps, got {len(grasps)}")
    X_BG = np.array([gr.X_BG if isinstance(gr, Grasp) else np.asarray(gr, float) for gr in grasps])
    q = np.asarray(q, dtype=float)
    X_WBase = np.asarray(X_WBase, dtype=float)
    k = len(grasps)
    if q.shape != (k, NUM_JOINTS):
        raise StabilityInputError(f"q must hold one (7,) configuration per grasp, got {q.shape}")
    if X_WBase.shape != (k, 4, 4):
        raise StabilityInputError(
            f"X_WBase must hold one (4, 4) pose per grasp, got {X_WBase.shape}"
        )
    wrench = operation_wrench_B
    if wrench is not None and not isinstance(wrench, tuple):
        wrench = np.asarray(wrench, dtype=float)
        if wrench.shape != (6,):
            raise StabilityInputError(f"operation_wrench_B must be a 6-vector, got {wrench.shape}")
    batch = check_stability_batch(
        np.asarray(X_WB, dtype=float)[None],
        X_BG[None],
        q[None],
        X_WBase[None],
        board_mass,
        wrench,
        gripper=gripper,
        tau_max=tau_max,
        g=g,
        finger_opening=finger_opening,
        solver=solver,
    )
    return batch.result(0)
