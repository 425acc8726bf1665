"""Global path generator: a ProMP of end-effector poses, re-targeted with dual quaternions.

Paper Sec. III-E, global stage, Eqs. 16-20.

What the ProMP encodes
----------------------
Each demonstration X_WG(t) (``bimanual.core.demonstrations``) is time-normalised to the
phase z = (t - t_0) / T in [0, 1] and resampled at ``n_phase`` evenly spaced phases
(positions linearly, orientations by slerp). Every sample is expressed relative to a
reference pose of the same demonstration, X_ref^-1 X_WG(z), with X_ref its final pose
(``frame="goal"``, the default) or its first pose (``frame="start"``), and written as the
6-vector of coordinates

    xi = [r; p],  r = log(R_ref^T R_WG) (rotation vector [rad]),  p = R_ref^T (p_WG - p_ref) [m]

(rotation first, as in Drake's spatial vectors). Relative coordinates make the primitive
independent of where each demonstration happened; r is continuous as long as no sample
is rotated by pi or more from the reference.

Fit (Eqs. 16-18)
----------------
N normalised Gaussian basis functions per coordinate,

    phi_j(z) = b_j(z) / sum_k b_k(z),  b_j(z) = exp(-(z - c_j)^2 / (2 h)),
    c_j = j / (N - 1),  h = -1 / (8 N^2 ln(overlap)),  overlap = 0.7,

(the basis of ``movement_primitives.promp.ProMP``, so both agree to rounding; defaults
N = 20, n_phase = 100, lambda = 1e-6, ``weight_cov_reg`` = ``noise_floor`` = 1e-10). With Phi
the (n_phase, N) basis matrix, demonstration m gets, per coordinate d, the ridge
least-squares weights w_md = (Phi^T Phi + lambda I)^-1 Phi^T xi_md (Eq. 16, lambda =
``ridge``). Stacked coordinate-major into w_m (6N,), their sample mean and covariance give
p(w) = N(mu_w, Sigma_w) (Eq. 17), Sigma_w = cov(w_m) (unbiased, 1/(M - 1)) +
``weight_cov_reg`` I. The observation noise Sigma_y is diagonal: per coordinate, the mean
squared residual of the fits (plus ``noise_floor``). Then (Eq. 18), with Psi(z) the
(6N, 6) block-diagonal basis at phase z,

    xi_bar(z) = Psi(z)^T mu_w,   Sigma(z) = Psi(z)^T Sigma_w Psi(z) + Sigma_y.

Re-targeting (Eqs. 19-20), read consistently
--------------------------------------------
The mean is projected to unit dual quaternions x_bar_i (pytransform3d's convention
(pw, px, py, pz, qw, qx, qy, qz)) at phases z_i, i = 1..eta. Eq. 19 as printed,
delta_i = (x_bar_{i-1})^-1 x_bar_eta, followed by Eq. 20, x^I_i = x^N_f delta_i, does not
reproduce the demonstration for its own goal (x^N_f = x_bar_eta gives x_bar_eta
x_bar_{i-1}^-1 x_bar_eta). This module uses the reading that does: the increment is the
pose of step i seen from the final pose,

    delta_i = (x_bar_eta)^-1 x_bar_i,   x^G_i = x^N_f delta_i,                 (19, 20)

so the imitation path x^G ends exactly at the new goal x^N_f (delta_eta = 1) and has the
mean demonstration's shape relative to its goal. The same construction anchored at the
start, x^S_i = x_s (x_bar_1)^-1 x_bar_i, starts exactly at the start pose x_s. The
global path blends the two by screw linear interpolation with a C1 (indeed C2) weight,

    x_i = ScLERP(x^S_i, x^G_i, b(z_i)) = x^S_i ((x^S_i)^-1 x^G_i)^b(z_i),
    b(z) = 10 z^3 - 15 z^4 + 6 z^5,

so x(0) = x_s and x(1) = x^N_f exactly, and b' = 0 at both ends. (x^S)^-1 x^G is a
conjugate of the constant transform x_bar_1 x_s^-1 x^N_f x_bar_eta^-1, so its rotation
angle is the same at every step and the blend never passes the ScLERP's singular
half-turn unless that constant does. Near each end the path follows that end's anchored
copy of the demonstrated shape; when the new motion turns the end-effector differently
from the demonstrations, the two copies part mid-way and the blend runs between them.

With ``shape_scaling="distance"`` the translation part of the mean is multiplied by
c = min(1, |p_goal - p_start| / |p_bar_eta - p_bar_1|) before the construction, so a short
motion gets a proportionally smaller lift; the default ``"none"`` keeps the demonstrated
shape, as the paper does.

Timing and velocities
---------------------
``duration_s`` maps time to phase through tau = t / duration_s and z = sigma(tau), a
smooth ramp: z' = c g(tau / eps) on [0, eps], c on [eps, 1 - eps], c g((1 - tau) / eps)
on [1 - eps, 1], g(u) = 3 u^2 - 2 u^3, c = 1 / (1 - eps), eps = ``ramp_fraction``. Between
the ramps the path keeps the demonstrations' own (phase-uniform) velocity profile; the
ramps make the velocity exactly zero at both ends, with continuous acceleration. The
spatial velocity V_WG = [w_WG; v_WG] (world frame; w with [w]x = dR/dt R^T [rad/s],
v = dp_WG/dt of the TCP point [m/s]) is dx/dz dz/dt, with dx/dz by central differences
in phase (step ``fd_step``, one-sided at the ends) of the dual-quaternion path evaluated
analytically at the perturbed phases, and dz/dt exact.

Tube
----
The QP may leave the path by the tube half-width, per world axis,
k sqrt(diag(R_A Sigma R_A^T)) for the rotation and translation blocks of Sigma (rotation
first), with R_A the rotation of the blended anchor frame ScLERP(x_s x_bar_1^-1,
x^N_f x_bar_eta^-1, b(z)) that maps the ProMP's coordinates to the world (first order in
the rotation vector), k = ``tube_scale``, floored at ``tube_floor_rad`` / ``tube_floor_m``.
Sigma is the ProMP covariance conditioned (Paraschos et al. 2013) on observing the pose
at z = 0 and z = 1 with noise Sigma_y (``condition_tube=True``): the start and goal are
fixed, so only the demonstrations' variation of shape is left, largest mid-motion.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import pytransform3d.trajectories as ptr
from scipy.spatial.transform import Rotation, Slerp

from ..errors import BimanualError
from .demonstrations import Demonstration, minimum_jerk

NUM_COORDS = 6
"""Coordinates per pose: rotation vector [rad] (3), then translation [m] (3)."""

DEFAULT_N_BASIS = 20
DEFAULT_N_PHASE = 100
DEFAULT_RIDGE = 1e-6
DEFAULT_WEIGHT_COV_REG = 1e-10
DEFAULT_NOISE_FLOOR = 1e-10
DEFAULT_OVERLAP = 0.7
FRAMES = ("goal", "start")


class ProMPError(BimanualError):
    """Invalid input to the ProMP fit, a query, or the global path generator."""


# --- basis functions -------------------------------------------------------------------


def basis_width(n_basis: int, overlap: float = DEFAULT_OVERLAP) -> float:
    """h = -1 / (8 N^2 ln(overlap)): the variance [phase^2] of each Gaussian basis."""
    return -1.0 / (8.0 * n_basis**2 * np.log(overlap))


def rbf_basis(z: np.ndarray, n_basis: int, overlap: float = DEFAULT_OVERLAP) -> np.ndarray:
    """Normalised Gaussian basis phi_j(z) (module docstring), shape (len(z), n_basis).

    Each row sums to 1. Phases outside [0, 1] are clipped.
    """
    z = np.clip(np.atleast_1d(np.asarray(z, dtype=float)), 0.0, 1.0)
    c = np.linspace(0.0, 1.0, n_basis)
    b = np.exp(-((z[:, None] - c[None, :]) ** 2) / (2.0 * basis_width(n_basis, overlap)))
    return b / b.sum(axis=1, keepdims=True)


# --- pose coordinates ------------------------------------------------------------------


def xi_from_transforms(X: np.ndarray) -> np.ndarray:
    """Transforms (n, 4, 4) -> coordinates (n, 6) = [rotation vector [rad]; position [m]]."""
    X = np.asarray(X, dtype=float).reshape(-1, 4, 4)
    return np.hstack([Rotation.from_matrix(X[:, :3, :3]).as_rotvec(), X[:, :3, 3]])


def transforms_from_xi(xi: np.ndarray) -> np.ndarray:
    """Coordinates (n, 6) = [rotation vector; position] -> transforms (n, 4, 4)."""
    xi = np.asarray(xi, dtype=float).reshape(-1, NUM_COORDS)
    X = np.zeros((len(xi), 4, 4))
    X[:, :3, :3] = Rotation.from_rotvec(xi[:, :3]).as_matrix()
    X[:, :3, 3] = xi[:, 3:]
    X[:, 3, 3] = 1.0
    return X


def phase_aligned(
    demos: Sequence[Demonstration],
    n_phase: int = DEFAULT_N_PHASE,
    frame: str = "goal",
) -> tuple[np.ndarray, np.ndarray]:
    """Time-normalises and resamples demonstrations on a common phase grid.

    Returns:
        z: phases (n_phase,), evenly spaced on [0, 1].
        Xi: coordinates (M, n_phase, 6) of each demonstration's pose relative to its own
            reference pose (``frame``: "goal" = final pose, "start" = first pose).
    """
    if frame not in FRAMES:
        raise ProMPError(f"frame must be one of {FRAMES}, got {frame!r}")
    if n_phase < 2:
        raise ProMPError(f"n_phase must be >= 2, got {n_phase}")
    if len(demos) == 0:
        raise ProMPError("no demonstrations to fit")
    z = np.linspace(0.0, 1.0, n_phase)
    Xi = np.empty((len(demos), n_phase, NUM_COORDS))
    for m, demo in enumerate(demos):
        s = (demo.t - demo.t[0]) / demo.duration_s
        p = np.column_stack([np.interp(z, s, demo.p_WG[:, k]) for k in range(3)])
        R = Slerp(s, Rotation.from_quat(demo.quat_WG, scalar_first=True))(z).as_matrix()
        ref = -1 if frame == "goal" else 0
        R_ref, p_ref = R[ref], p[ref]
        X = np.zeros((n_phase, 4, 4))
        X[:, :3, :3] = R_ref.T @ R
        X[:, :3, 3] = (p - p_ref) @ R_ref
        X[:, 3, 3] = 1.0
        Xi[m] = xi_from_transforms(X)
    return z, Xi


# --- the ProMP -------------------------------------------------------------------------


@dataclass(frozen=True)
class ProMP:
    """A probabilistic movement primitive over the 6 pose coordinates (module docstring).

    Attributes:
        n_basis: basis functions per coordinate N.
        mu_w: weight mean (6N,), coordinate-major (the N weights of r_x first).
        Sigma_w: weight covariance (6N, 6N).
        Sigma_y: observation noise covariance (6, 6) [rad^2 | m^2].
        frame: reference of the coordinates ("goal" or "start").
        overlap: basis overlap parameter (width h = basis_width(N, overlap)).
        mean_duration_s: mean duration of the demonstrations [s] (nan if unknown).
        weights: the demonstrations' weights (M, 6N), or None.
    """

    n_basis: int
    mu_w: np.ndarray
    Sigma_w: np.ndarray
    Sigma_y: np.ndarray
    frame: str = "goal"
    overlap: float = DEFAULT_OVERLAP
    mean_duration_s: float = float("nan")
    weights: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        n = NUM_COORDS * self.n_basis
        if self.mu_w.shape != (n,) or self.Sigma_w.shape != (n, n):
            raise ProMPError(f"mu_w and Sigma_w must have shapes ({n},) and ({n}, {n})")
        if self.Sigma_y.shape != (NUM_COORDS, NUM_COORDS):
            raise ProMPError("Sigma_y must have shape (6, 6)")

    @classmethod
    def fit(
        cls,
        demos: Sequence[Demonstration],
        n_basis: int = DEFAULT_N_BASIS,
        n_phase: int = DEFAULT_N_PHASE,
        frame: str = "goal",
        ridge: float = DEFAULT_RIDGE,
        weight_cov_reg: float = DEFAULT_WEIGHT_COV_REG,
        noise_floor: float = DEFAULT_NOISE_FLOOR,
        overlap: float = DEFAULT_OVERLAP,
    ) -> ProMP:
        """Fits the ProMP to demonstrations (Eqs. 16-18; module docstring).

        Args:
            demos: the demonstrations (M >= 1; the covariance needs M >= 2).
            n_basis: basis functions per coordinate N (>= 2).
            n_phase: phase samples per demonstration (>= n_basis).
            frame: "goal" or "start": the reference pose of each demonstration.
            ridge: ridge regulariser lambda of the per-demonstration fits [-].
            weight_cov_reg: added to the diagonal of Sigma_w.
            noise_floor: added to the diagonal of Sigma_y.
            overlap: basis overlap in (0, 1).
        """
        z, Xi = phase_aligned(demos, n_phase=n_phase, frame=frame)
        promp = cls.fit_coordinates(
            z,
            Xi,
            n_basis=n_basis,
            frame=frame,
            ridge=ridge,
            weight_cov_reg=weight_cov_reg,
            noise_floor=noise_floor,
            overlap=overlap,
        )
        duration = float(np.mean([d.duration_s for d in demos]))
        return replace(promp, mean_duration_s=duration)

    @classmethod
    def fit_coordinates(
        cls,
        z: np.ndarray,
        Xi: np.ndarray,
        n_basis: int = DEFAULT_N_BASIS,
        frame: str = "goal",
        ridge: float = DEFAULT_RIDGE,
        weight_cov_reg: float = DEFAULT_WEIGHT_COV_REG,
        noise_floor: float = DEFAULT_NOISE_FLOOR,
        overlap: float = DEFAULT_OVERLAP,
    ) -> ProMP:
        """Fits to coordinate trajectories Xi (M, n, 6) sampled at phases z (n,) in [0, 1]."""
        z = np.asarray(z, dtype=float)
        Xi = np.asarray(Xi, dtype=float)
        if n_basis < 2:
            raise ProMPError(f"n_basis must be >= 2, got {n_basis}")
        if not 0.0 < overlap < 1.0:
            raise ProMPError(f"overlap must lie in (0, 1), got {overlap}")
        if ridge < 0.0 or weight_cov_reg < 0.0 or noise_floor < 0.0:
            raise ProMPError("ridge, weight_cov_reg and noise_floor must be >= 0")
        if Xi.ndim != 3 or Xi.shape[2] != NUM_COORDS or Xi.shape[1] != len(z):
            raise ProMPError(f"Xi must have shape (M, {len(z)}, 6), got {Xi.shape}")
        if len(z) < n_basis:
            raise ProMPError(f"need at least n_basis = {n_basis} phase samples, got {len(z)}")
        if not np.isfinite(Xi).all():
            raise ProMPError("demonstration coordinates are not finite")
        Phi = rbf_basis(z, n_basis, overlap)
        A = np.linalg.solve(Phi.T @ Phi + ridge * np.eye(n_basis), Phi.T)  # (N, n)
        W = np.einsum("jn,mnd->mdj", A, Xi)  # (M, 6, N)
        residual = Xi - np.einsum("nj,mdj->mnd", Phi, W)
        weights = W.reshape(len(Xi), -1)
        mu_w = weights.mean(axis=0)
        if len(Xi) > 1:
            Sigma_w = np.cov(weights, rowvar=False)
        else:
            Sigma_w = np.zeros((len(mu_w), len(mu_w)))
        Sigma_w = 0.5 * (Sigma_w + Sigma_w.T) + weight_cov_reg * np.eye(len(mu_w))
        Sigma_y = np.diag(np.mean(residual**2, axis=(0, 1)) + noise_floor)
        return cls(
            n_basis=n_basis,
            mu_w=mu_w,
            Sigma_w=Sigma_w,
            Sigma_y=Sigma_y,
            frame=frame,
            overlap=overlap,
            weights=weights,
        )

    def basis(self, z: np.ndarray | float) -> np.ndarray:
        """phi(z): (len(z), N)."""
        return rbf_basis(z, self.n_basis, self.overlap)

    def mean(self, z: np.ndarray | float) -> np.ndarray:
        """xi_bar(z) = Psi(z)^T mu_w: (len(z), 6) [rad | m]."""
        return self.basis(z) @ self.mu_w.reshape(NUM_COORDS, self.n_basis).T

    def covariance(self, z: np.ndarray | float, noise: bool = True) -> np.ndarray:
        """Sigma(z) = Psi(z)^T Sigma_w Psi(z) (+ Sigma_y if ``noise``): (len(z), 6, 6)."""
        Phi = self.basis(z)
        S = self.Sigma_w.reshape(NUM_COORDS, self.n_basis, NUM_COORDS, self.n_basis)
        C = np.einsum("zi,diej,zj->zde", Phi, S, Phi)
        if noise:
            C = C + self.Sigma_y
        return 0.5 * (C + np.swapaxes(C, 1, 2))

    def std(self, z: np.ndarray | float, noise: bool = True) -> np.ndarray:
        """sqrt(diag Sigma(z)): (len(z), 6) [rad | m]."""
        return np.sqrt(np.maximum(np.diagonal(self.covariance(z, noise), axis1=1, axis2=2), 0))

    def trajectory(self, z: np.ndarray | float, w: np.ndarray) -> np.ndarray:
        """Psi(z)^T w for weights w (6N,) or (K, 6N): (len(z), 6) or (K, len(z), 6)."""
        w = np.asarray(w, dtype=float)
        Wr = w.reshape(*w.shape[:-1], NUM_COORDS, self.n_basis)
        return np.einsum("zj,...dj->...zd", self.basis(z), Wr)

    def sample(
        self,
        rng: np.random.Generator,
        z: np.ndarray | None = None,
        n_samples: int = 1,
    ) -> np.ndarray:
        """Trajectories Psi(z)^T w with w ~ N(mu_w, Sigma_w): (n_samples, len(z), 6).

        ``z`` defaults to 100 evenly spaced phases. The observation noise is not added, so
        samples are smooth.
        """
        z = np.linspace(0.0, 1.0, DEFAULT_N_PHASE) if z is None else z
        evals, evecs = np.linalg.eigh(self.Sigma_w)
        L = evecs * np.sqrt(np.maximum(evals, 0.0))
        w = self.mu_w + rng.standard_normal((n_samples, len(self.mu_w))) @ L.T
        return self.trajectory(z, w)

    def condition(
        self,
        z_obs: np.ndarray | float,
        xi_obs: np.ndarray,
        Sigma_obs: np.ndarray | None = None,
    ) -> ProMP:
        """The ProMP conditioned on observing xi(z_k) = xi_obs[k] (Paraschos et al. 2013).

        With Psi_o the (6N, 6K) basis at the K observed phases and y the stacked
        observations (6K,), K = Sigma_w Psi_o (Sigma_o + Psi_o^T Sigma_w Psi_o)^-1,
        mu_w' = mu_w + K (y - Psi_o^T mu_w), Sigma_w' = Sigma_w - K Psi_o^T Sigma_w.

        Args:
            z_obs: observed phases (K,).
            xi_obs: observed coordinates (K, 6).
            Sigma_obs: observation covariance (6K, 6K); block-diagonal Sigma_y if None.
        """
        z_obs = np.atleast_1d(np.asarray(z_obs, dtype=float))
        y = np.asarray(xi_obs, dtype=float).reshape(len(z_obs), NUM_COORDS)
        Psi = self._block_basis(z_obs)  # (6N, 6K)
        if Sigma_obs is None:
            Sigma_obs = np.kron(np.eye(len(z_obs)), self.Sigma_y)
        S = Sigma_obs + Psi.T @ self.Sigma_w @ Psi
        K = np.linalg.solve(S, Psi.T @ self.Sigma_w).T
        mu_w = self.mu_w + K @ (y.reshape(-1) - Psi.T @ self.mu_w)
        Sigma_w = self.Sigma_w - K @ Psi.T @ self.Sigma_w
        return replace(self, mu_w=mu_w, Sigma_w=0.5 * (Sigma_w + Sigma_w.T))

    def _block_basis(self, z: np.ndarray) -> np.ndarray:
        """Psi for phases z (K,): (6N, 6K), column 6k + d is coordinate d at phase z_k."""
        Phi = self.basis(z)  # (K, N)
        K = len(Phi)
        Psi = np.zeros((NUM_COORDS, self.n_basis, K, NUM_COORDS))
        for d in range(NUM_COORDS):
            Psi[d, :, :, d] = Phi.T
        return Psi.reshape(NUM_COORDS * self.n_basis, K * NUM_COORDS)

    def mean_transforms(self, z: np.ndarray | float) -> np.ndarray:
        """The mean as relative transforms X_ref^-1 X(z): (len(z), 4, 4)."""
        return transforms_from_xi(self.mean(z))


# --- dual quaternions and ScLERP ---------------------------------------------------------


def dq_from_transforms(X: np.ndarray) -> np.ndarray:
    """Transforms (n, 4, 4) -> unit dual quaternions (n, 8) (pytransform3d convention)."""
    return ptr.dual_quaternions_from_transforms(np.asarray(X, dtype=float).reshape(-1, 4, 4))


def transforms_from_dq(dq: np.ndarray) -> np.ndarray:
    """Unit dual quaternions (n, 8) -> transforms (n, 4, 4)."""
    return ptr.transforms_from_dual_quaternions(np.asarray(dq, dtype=float).reshape(-1, 8))


def dq_product(dq_a: np.ndarray, dq_b: np.ndarray) -> np.ndarray:
    """dq_a dq_b (the transform X_a X_b), broadcast over leading axes."""
    dq_a, dq_b = np.broadcast_arrays(np.asarray(dq_a, float), np.asarray(dq_b, float))
    return ptr.batch_concatenate_dual_quaternions(dq_a, dq_b)


def dq_inverse(dq: np.ndarray) -> np.ndarray:
    """The inverse transform of unit dual quaternions (their quaternion conjugate)."""
    return ptr.batch_dq_q_conj(np.asarray(dq, dtype=float))


def sclerp_dq(dq_a: np.ndarray, dq_b: np.ndarray, s: np.ndarray | float) -> np.ndarray:
    """ScLERP dq_a (dq_a^-1 dq_b)^s on the shorter screw motion: (n, 8).

    dq_b is replaced by -dq_b (the same pose) where the real part of dq_a^-1 dq_b has a
    negative scalar, so the interpolation never takes the long way round whatever cover
    the inputs are on (pytransform3d's screw parameters also pick the angle in [0, pi]).
    ``s`` in [0, 1] is broadcast against the leading axis. Uses
    ``pytransform3d.trajectories.dual_quaternions_sclerp``.
    """
    dq_a = np.atleast_2d(np.asarray(dq_a, dtype=float))
    dq_b = np.atleast_2d(np.asarray(dq_b, dtype=float))
    dq_a, dq_b = np.broadcast_arrays(dq_a, dq_b)
    s = np.broadcast_to(np.asarray(s, dtype=float), dq_a.shape[:1])
    diff = dq_product(dq_inverse(dq_a), dq_b)
    sign = np.where(diff[:, 0] < 0.0, -1.0, 1.0)
    return ptr.dual_quaternions_sclerp(
        np.ascontiguousarray(dq_a), dq_b * sign[:, None], np.ascontiguousarray(s)
    )


def sclerp(X_A: np.ndarray, X_B: np.ndarray, s: np.ndarray | float) -> np.ndarray:
    """Screw linear interpolation between poses X_A and X_B (4x4) at s: (len(s), 4, 4).

    X(s) = X_A exp(s log(X_A^-1 X_B)): the relative motion X_A^-1 X(s) is a rotation by
    s theta about, and a translation by s d along, one fixed screw axis.
    """
    s = np.atleast_1d(np.asarray(s, dtype=float))
    dq_a = np.repeat(dq_from_transforms(X_A), len(s), axis=0)
    dq_b = np.repeat(dq_from_transforms(X_B), len(s), axis=0)
    return transforms_from_dq(sclerp_dq(dq_a, dq_b, s))


# --- time scaling ------------------------------------------------------------------------


def ramp_time_scaling(
    tau: np.ndarray | float, ramp_fraction: float
) -> tuple[np.ndarray, np.ndarray]:
    """Phase z = sigma(tau) and dz/dtau for normalised time tau in [0, 1] (module docstring).

    sigma(0) = 0, sigma(1) = 1, sigma' = 0 at both ends, sigma' continuous;
    ramp_fraction = 0 gives z = tau.
    """
    eps = float(ramp_fraction)
    if not 0.0 <= eps <= 0.5:
        raise ProMPError(f"ramp_fraction must lie in [0, 0.5], got {ramp_fraction}")
    tau = np.clip(np.atleast_1d(np.asarray(tau, dtype=float)), 0.0, 1.0)
    if eps == 0.0:
        return tau.copy(), np.ones_like(tau)
    c = 1.0 / (1.0 - eps)
    u = np.minimum(tau, 1.0 - tau)  # distance to the nearer end
    in_ramp = u < eps
    r = np.where(in_ramp, u / eps, 1.0)
    dz = c * np.where(in_ramp, r * r * (3.0 - 2.0 * r), 1.0)
    near = np.where(in_ramp, c * eps * (r**3 - 0.5 * r**4), c * (u - 0.5 * eps))
    z = np.where(tau <= 0.5, near, 1.0 - near)
    return z, dz


# --- the global path ---------------------------------------------------------------------


@dataclass(frozen=True)
class GlobalPathOptions:
    """Options of :class:`GlobalPath` (module docstring).

    Attributes:
        n_steps: samples of the stored path (>= 2), evenly spaced in time.
        ramp_fraction: eps of the time scaling, in [0, 0.5] [-].
        tube_scale: k, standard deviations per tube half-width [-].
        tube_floor_m: smallest translational half-width [m].
        tube_floor_rad: smallest rotational half-width [rad].
        condition_tube: condition the covariance on the fixed start and goal.
        shape_scaling: "none" (demonstrated shape) or "distance" (shrink short motions).
        fd_step: phase step of the central differences for velocities [-].
    """

    n_steps: int = 201
    ramp_fraction: float = 0.1
    tube_scale: float = 2.0
    tube_floor_m: float = 0.002
    tube_floor_rad: float = 0.005
    condition_tube: bool = True
    shape_scaling: str = "none"
    fd_step: float = 1e-5

    def __post_init__(self) -> None:
        if self.n_steps < 2:
            raise ProMPError(f"n_steps must be >= 2, got {self.n_steps}")
        if not 0.0 <= self.ramp_fraction <= 0.5:
            raise ProMPError(f"ramp_fraction must lie in [0, 0.5], got {self.ramp_fraction}")
        if self.tube_scale < 0.0 or self.tube_floor_m < 0.0 or self.tube_floor_rad < 0.0:
            raise ProMPError("tube_scale, tube_floor_m and tube_floor_rad must be >= 0")
        if self.shape_scaling not in ("none", "distance"):
            raise ProMPError(
                f"shape_scaling must be 'none' or 'distance', got {self.shape_scaling!r}"
            )
        if not 0.0 < self.fd_step < 0.1:
            raise ProMPError(f"fd_step must lie in (0, 0.1), got {self.fd_step}")


class GlobalPath:
    """The imitation path from X_WG_start to X_WG_goal over ``duration_s`` (Eqs. 19-20).

    Evaluable at any time (``pose``, ``spatial_velocity``, ``tube``), and sampled at
    ``options.n_steps`` times on construction:

    Attributes:
        t: sample times (n,) [s], from 0 to duration_s.
        z: phases (n,) [-].
        dq_WG: poses as unit dual quaternions (n, 8).
        X_WG: poses (n, 4, 4).
        V_WG: spatial velocities (n, 6) = [w_WG [rad/s]; v_WG [m/s]], world frame.
        tube: half-widths (n, 6) = [rotation [rad]; translation [m]] per world axis.
        duration_s: duration [s].
        shape_scale: the factor c applied to the mean's translation (1 unless
            ``shape_scaling="distance"``).
    """

    def __init__(
        self,
        promp: ProMP,
        X_WG_start: np.ndarray,
        X_WG_goal: np.ndarray,
        duration_s: float,
        options: GlobalPathOptions | None = None,
    ) -> None:
        self.options = options or GlobalPathOptions()
        X_s = _checked_transform(X_WG_start, "X_WG_start")
        X_g = _checked_transform(X_WG_goal, "X_WG_goal")
        if not (np.isfinite(duration_s) and duration_s > 0.0):
            raise ProMPError(f"duration_s must be positive, got {duration_s}")
        self.promp = promp
        self.duration_s = float(duration_s)
        self.X_WG_start = X_s
        self.X_WG_goal = X_g
        xi_ends = promp.mean(np.array([0.0, 1.0]))
        self.shape_scale = 1.0
        if self.options.shape_scaling == "distance":
            d_demo = np.linalg.norm(xi_ends[1, 3:] - xi_ends[0, 3:])  # |p_bar_eta - p_bar_1|
            d_new = np.linalg.norm(X_g[:3, 3] - X_s[:3, 3])
            self.shape_scale = 1.0 if d_demo < 1e-12 else min(1.0, d_new / d_demo)
        dq_ends = dq_from_transforms(transforms_from_xi(self._scaled(xi_ends)))
        # Anchors: start-anchored x^S = (x_s x_bar_1^-1) x_bar, goal-anchored
        # x^G = (x_f x_bar_eta^-1) x_bar (Eqs. 19-20).
        self._dq_anchor_S = dq_product(dq_from_transforms(X_s), dq_inverse(dq_ends[0]))[0]
        self._dq_anchor_G = dq_product(dq_from_transforms(X_g), dq_inverse(dq_ends[1]))[0]
        self._dq_start = dq_from_transforms(X_s)[0]
        self._dq_goal = dq_from_transforms(X_g)[0]
        self._tube_promp = promp
        if self.options.condition_tube:
            self._tube_promp = _conditioned_on_ends(promp, xi_ends)
        self.t = np.linspace(0.0, self.duration_s, self.options.n_steps)
        self.z = self.phase(self.t)[0]
        self.dq_WG = self.dq_at_phase(self.z)
        self.X_WG = transforms_from_dq(self.dq_WG)
        self.V_WG = self.spatial_velocity(self.t)
        self.tube = self.tube_at_phase(self.z)

    # Phase and poses.

    def phase(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """z(t) [-] and dz/dt [1/s] for times t [s] (clipped to [0, duration_s])."""
        z, dz = ramp_time_scaling(
            np.asarray(t, dtype=float) / self.duration_s, self.options.ramp_fraction
        )
        return z, dz / self.duration_s

    def dq_at_phase(self, z: np.ndarray | float) -> np.ndarray:
        """Path poses at phases z as unit dual quaternions (len(z), 8).

        x(z) = ScLERP(x^S(z), x^G(z), b(z)); exactly the start at z = 0 and the goal at z = 1.
        """
        z = np.clip(np.atleast_1d(np.asarray(z, dtype=float)), 0.0, 1.0)
        dq_bar = dq_from_transforms(transforms_from_xi(self._scaled(self.promp.mean(z))))
        dq_S = dq_product(self._dq_anchor_S, dq_bar)
        dq_G = dq_product(self._dq_anchor_G, dq_bar)
        dq = sclerp_dq(dq_S, dq_G, minimum_jerk(z))
        # The ends exactly, on the same cover (sign) as the interpolated neighbours.
        for at, dq_end in ((z == 0.0, self._dq_start), (z == 1.0, self._dq_goal)):
            sign = np.where(dq[at] @ dq_end < 0.0, -1.0, 1.0)
            dq[at] = sign[:, None] * dq_end
        return dq

    def pose(self, t: np.ndarray | float) -> np.ndarray:
        """X_WG(t): (len(t), 4, 4)."""
        return transforms_from_dq(self.dq_at_phase(self.phase(t)[0]))

    def spatial_velocity(self, t: np.ndarray | float) -> np.ndarray:
        """V_WG(t) = [w_WG; v_WG] (len(t), 6) [rad/s, m/s], world frame.

        dx/dz by central differences in phase (one-sided where z +- fd_step leaves [0, 1]),
        times the exact dz/dt; zero at both ends, where dz/dt = 0.
        """
        return self.evaluate(t, poses=False, tube=False)[1]

    def evaluate(
        self, t: np.ndarray | float, poses: bool = True, tube: bool = True
    ) -> tuple[np.ndarray | None, np.ndarray, np.ndarray | None]:
        """X_WG(t) (n, 4, 4), V_WG(t) (n, 6) and the tube (n, 6) in one batched evaluation.

        The pose and tube are None when not asked for.
        """
        z, zdot = self.phase(t)
        n = len(z)
        h = self.options.fd_step
        z_hi = np.minimum(z + h, 1.0)
        z_lo = np.maximum(z - h, 0.0)
        X = transforms_from_dq(self.dq_at_phase(np.concatenate([z_hi, z_lo, z if poses else []])))
        X_hi, X_lo = X[:n], X[n : 2 * n]
        dz = (z_hi - z_lo)[:, None]
        R_rel = X_hi[:, :3, :3] @ np.swapaxes(X_lo[:, :3, :3], 1, 2)
        w = Rotation.from_matrix(R_rel).as_rotvec() / dz
        v = (X_hi[:, :3, 3] - X_lo[:, :3, 3]) / dz
        V = np.hstack([w, v]) * zdot[:, None]
        return (X[2 * n :] if poses else None), V, (self.tube_at_phase(z) if tube else None)

    def tube_at_phase(self, z: np.ndarray | float) -> np.ndarray:
        """Tube half-widths (len(z), 6) = [rotation [rad]; translation [m]] per world axis."""
        z = np.clip(np.atleast_1d(np.asarray(z, dtype=float)), 0.0, 1.0)
        C = self._tube_promp.covariance(z)
        scale = np.array([1.0, 1.0, 1.0] + [self.shape_scale] * 3)
        C = C * scale[None, :, None] * scale[None, None, :]
        dq_A = sclerp_dq(
            np.broadcast_to(self._dq_anchor_S, (len(z), 8)),
            np.broadcast_to(self._dq_anchor_G, (len(z), 8)),
            minimum_jerk(z),
        )
        R = transforms_from_dq(dq_A)[:, :3, :3]
        var_r = np.einsum("zij,zjk,zik->zi", R, C[:, :3, :3], R)
        var_p = np.einsum("zij,zjk,zik->zi", R, C[:, 3:, 3:], R)
        o = self.options
        half_r = np.maximum(o.tube_scale * np.sqrt(np.maximum(var_r, 0.0)), o.tube_floor_rad)
        half_p = np.maximum(o.tube_scale * np.sqrt(np.maximum(var_p, 0.0)), o.tube_floor_m)
        return np.hstack([half_r, half_p])

    def tube_at(self, t: np.ndarray | float) -> np.ndarray:
        """Tube half-widths at times t: (len(t), 6)."""
        return self.tube_at_phase(self.phase(t)[0])

    def _scaled(self, xi: np.ndarray) -> np.ndarray:
        if self.shape_scale == 1.0:
            return xi
        out = np.array(xi, dtype=float, copy=True)
        out[..., 3:] *= self.shape_scale
        return out


_ENDS_CONDITIONED: dict[int, tuple[ProMP, ProMP]] = {}


def _conditioned_on_ends(promp: ProMP, xi_ends: np.ndarray) -> ProMP:
    """``promp.condition([0, 1], xi_ends)`` (xi_ends its own mean at both ends), computed
    once per ProMP: it depends on the ProMP alone, and every path of it needs it."""
    hit = _ENDS_CONDITIONED.get(id(promp))
    if hit is None or hit[0] is not promp:
        hit = (promp, promp.condition(np.array([0.0, 1.0]), xi_ends))
        _ENDS_CONDITIONED[id(promp)] = hit
    return hit[1]


def imitation_path(
    promp: ProMP,
    X_WG_start: np.ndarray,
    X_WG_goal: np.ndarray,
    duration_s: float,
    n_steps: int = 201,
    options: GlobalPathOptions | None = None,
) -> GlobalPath:
    """ImitationPath of Alg. 1: the global path from X_WG_start to X_WG_goal (4x4 each).

    Args:
        promp: the fitted primitive.
        X_WG_start, X_WG_goal: start and goal poses of the end-effector in the world.
        duration_s: duration of the motion [s].
        n_steps: samples of the stored path (overrides ``options.n_steps``).
        options: the remaining options; defaults if None.
    """
    options = replace(options or GlobalPathOptions(), n_steps=n_steps)
    return GlobalPath(promp, X_WG_start, X_WG_goal, duration_s, options)


def _checked_transform(X: np.ndarray, name: str) -> np.ndarray:
    X = np.asarray(X, dtype=float)
    if X.shape != (4, 4) or not np.isfinite(X).all():
        raise ProMPError(f"{name}: must be a finite 4x4 homogeneous transform")
    R = X[:3, :3]
    if (
        np.abs(R.T @ R - np.eye(3)).max() > 1e-6
        or np.linalg.det(R) < 0.0
        or np.abs(X[3] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-12
    ):
        raise ProMPError(f"{name}: rotation block is not a rotation or last row is not 0 0 0 1")
    return X
