"""Panda kinematics in numpy: forward kinematics, Jacobian, dexterity measures, analytical IK.

Every function is vectorised over arbitrary leading axes ``...``: ``q`` is ``(..., 7)``
[rad], a pose ``X`` is ``(..., 4, 4)`` (homogeneous, [m] for the translation). Python
loops run only over the seven joints and over blocks of a few thousand samples (so that
temporaries stay in cache), never over single samples.

Frames (monogram notation, ``X_AB`` is the pose of frame B in frame A):

- ``Base``: ``panda_link0``, the arm's base.
- ``L1`` ... ``L7``: the modified-DH joint frames (identical to the URDF's
  ``panda_link1`` ... ``panda_link7``); joint i rotates about z of ``Li``.
- ``Flange``: ``panda_link8``, 0.107 m along z of ``L7``.
- ``Tcp``: ``panda_hand_tcp``, the flange turned by ``HAND_YAW`` = -pi/4 about z, then
  0.1034 m along z.

Modified DH (Craig): ``X_L(i-1)Li = RotX(alpha_i) TransX(a_i) RotZ(q_i) TransZ(d_i)`` with
the table in :mod:`bimanual.core.panda`.

The inverse kinematics is He & Liu's (2021) closed form with q7 as the redundancy
parameter; it returns up to four solutions per (pose, q7): two wrist branches B1/B2
(the two roots for q6) times two shoulder branches C1/C2 (``(q1, q2)`` and
``(q1 +- pi, -q2)``). The elbow branch with ``q4 > Q_ELBOW_FLIP`` is never produced.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from bimanual.core.panda import (
    D_FLANGE,
    D_HAND_TCP,
    DH_A,
    DH_ALPHA,
    DH_D,
    HAND_YAW,
    NUM_JOINTS,
    Q_MAX,
    Q_MIN,
)
from bimanual.errors import ParameterError

Frame = Literal["tcp", "flange"]

# Index of each frame on axis -3 of link_transforms(q).
FRAME_INDEX = {"L1": 0, "L2": 1, "L3": 2, "L4": 3, "L5": 4, "L6": 5, "L7": 6, "flange": 7, "tcp": 8}
NUM_FRAMES = 9

# The branches of inverse_kinematics, in output order.
IK_BRANCHES = ("B1C1", "B1C2", "B2C1", "B2C2")

# Default exponent of joint_limit_factor: k = 4^(n+1), see its docstring.
JOINT_LIMIT_K = 4.0 ** (NUM_JOINTS + 1)

# Below this hypot(V2P_x, V2P_y) [m] the shoulder is singular (V2P vertical) in the IK.
IK_SHOULDER_SINGULAR_TOL = 1e-10

# Samples per block in the batched FK/Jacobian and in the IK (the fastest sizes measured;
# smaller blocks pay Python overhead per block, larger ones fall out of cache).
CHUNK_SIZE = 2048
IK_CHUNK_SIZE = 4096

_COS_ALPHA = np.cos(DH_ALPHA)
_SIN_ALPHA = np.sin(DH_ALPHA)
_COS_YAW = np.cos(HAND_YAW)
_SIN_YAW = np.sin(HAND_YAW)


def _check_frame(frame: str) -> None:
    if frame not in ("tcp", "flange"):
        raise ValueError(f"frame must be 'tcp' or 'flange', got {frame!r}")


# ---------------------------------------------------------------------------------------
# Forward kinematics and Jacobians
# ---------------------------------------------------------------------------------------


def _chunks(n: int, size: int | None = None):
    """Slices of at most ``size`` rows covering range(n): the batched functions work on
    blocks of a few thousand samples so that their temporaries stay in cache."""
    size = CHUNK_SIZE if size is None else size
    return (slice(i, min(i + size, n)) for i in range(0, n, size))


def _flat_q(q: np.ndarray) -> tuple[np.ndarray, tuple[int, ...]]:
    q = np.asarray(q, dtype=float)
    if q.ndim == 0 or q.shape[-1] != NUM_JOINTS:
        raise ValueError(f"q must have 7 entries on its last axis, got shape {q.shape}")
    return q.reshape(-1, NUM_JOINTS), q.shape[:-1]


def _chain(q: np.ndarray):
    """Walks the kinematic chain for q (n, 7), yielding the frames L1 ... L7, flange, TCP.

    Each frame is ``(c0, c1, c2, p)``: the three columns of its rotation and its origin in
    the base, each (3, n) (component-major, so that every operation runs on contiguous
    memory).
    """
    n = q.shape[0]
    cq = np.cos(q.T)
    sq = np.sin(q.T)
    eye = np.eye(3)
    c0 = np.repeat(eye[:, 0:1], n, axis=1)
    c1 = np.repeat(eye[:, 1:2], n, axis=1)
    c2 = np.repeat(eye[:, 2:3], n, axis=1)
    p = np.zeros((3, n))
    for i in range(NUM_JOINTS):
        # Right-multiply by RotX(alpha_i) TransX(a_i): the columns mix as below.
        ca, sa = _COS_ALPHA[i], _SIN_ALPHA[i]
        b1 = ca * c1 + sa * c2
        b2 = ca * c2 - sa * c1
        if DH_A[i] != 0.0:
            p = p + DH_A[i] * c0
        # Right-multiply by RotZ(q_i) TransZ(d_i).
        c, s = cq[i], sq[i]
        c0, c1, c2 = c * c0 + s * b1, c * b1 - s * c0, b2
        if DH_D[i] != 0.0:
            p = p + DH_D[i] * c2
        yield c0, c1, c2, p
    # Flange: TransZ(D_FLANGE) from L7.
    p = p + D_FLANGE * c2
    yield c0, c1, c2, p
    # TCP: RotZ(HAND_YAW) TransZ(D_HAND_TCP) from the flange.
    yield (
        _COS_YAW * c0 + _SIN_YAW * c1,
        _COS_YAW * c1 - _SIN_YAW * c0,
        c2,
        p + D_HAND_TCP * c2,
    )


def link_transforms(q: np.ndarray) -> np.ndarray:
    """Poses of the joint frames, the flange and the TCP in the base.

    The chain is ``X_BaseLi = X_BaseL(i-1) RotX(alpha_i) TransX(a_i) RotZ(q_i) TransZ(d_i)``
    (modified DH, ``X_BaseL0 = I``), then ``X_BaseFlange = X_BaseL7 TransZ(0.107)`` and
    ``X_BaseTcp = X_BaseFlange RotZ(-pi/4) TransZ(0.1034)``.

    Args:
        q: joint positions (..., 7) [rad].

    Returns:
        X_BaseF: (..., 9, 4, 4), frames in the order L1 ... L7, flange, TCP (see
        ``FRAME_INDEX``); translations [m].
    """
    qf, lead = _flat_q(q)
    X = np.zeros((qf.shape[0], NUM_FRAMES, 4, 4))
    X[:, :, 3, 3] = 1.0
    for s in _chunks(qf.shape[0]):
        for i, (c0, c1, c2, p) in enumerate(_chain(qf[s])):
            X[s, i, :3, 0], X[s, i, :3, 1], X[s, i, :3, 2], X[s, i, :3, 3] = c0.T, c1.T, c2.T, p.T
    return X.reshape(*lead, NUM_FRAMES, 4, 4)


def forward_kinematics(q: np.ndarray, *, frame: Frame = "tcp") -> np.ndarray:
    """Pose of the TCP (``panda_hand_tcp``) or the flange (``panda_link8``) in the base.

    Args:
        q: joint positions (..., 7) [rad].
        frame: ``"tcp"`` for X_BaseTcp, ``"flange"`` for X_BaseFlange.

    Returns:
        X_BaseTcp or X_BaseFlange, (..., 4, 4) [m].
    """
    _check_frame(frame)
    qf, lead = _flat_q(q)
    X = np.zeros((qf.shape[0], 4, 4))
    X[:, 3, 3] = 1.0
    index = FRAME_INDEX[frame]
    for s in _chunks(qf.shape[0]):
        for i, (c0, c1, c2, p) in enumerate(_chain(qf[s])):
            if i == index:
                X[s, :3, 0], X[s, :3, 1], X[s, :3, 2], X[s, :3, 3] = c0.T, c1.T, c2.T, p.T
                break
    return X.reshape(*lead, 4, 4)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product along the last axis (faster than np.cross for small batches)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0), axis=-1)


def geometric_jacobian(q: np.ndarray, *, frame: Frame = "tcp") -> np.ndarray:
    """Geometric Jacobian J_BaseTcp of the TCP origin, expressed in the base frame.

    Maps joint velocities to the spatial velocity ``V_BaseTcp = [w; v] = J qdot`` (angular
    velocity [rad/s] on rows 0-2, translational velocity of the TCP origin [m/s] on rows
    3-5), the same as Drake's ``CalcJacobianSpatialVelocity`` with
    ``JacobianWrtVariable.kV``, ``p_TcpoTcp = 0`` and the base as measured-in and
    expressed-in frame. Column i, for the revolute joint about the unit axis z_i through
    the joint frame origin p_i, is ``[z_i; z_i x (p_Tcp - p_i)]``.

    Args:
        q: joint positions (..., 7) [rad].
        frame: ``"tcp"`` (default) or ``"flange"``, the point and frame of the Jacobian.

    Returns:
        J: (..., 6, 7); angular rows [rad/s per rad/s], linear rows [m/s per rad/s].
    """
    return pose_and_jacobian(q, frame=frame)[1]


def pose_and_jacobian(q: np.ndarray, *, frame: Frame = "tcp") -> tuple[np.ndarray, np.ndarray]:
    """:func:`forward_kinematics` and :func:`geometric_jacobian` in one pass.

    Args:
        q: joint positions (..., 7) [rad].
        frame: ``"tcp"`` (default) or ``"flange"``.

    Returns:
        X_BaseTcp (..., 4, 4) [m] and J_BaseTcp (..., 6, 7).
    """
    _check_frame(frame)
    qf, lead = _flat_q(q)
    n = qf.shape[0]
    X = np.zeros((n, 4, 4))
    X[:, 3, 3] = 1.0
    J = np.empty((n, 6, NUM_JOINTS))
    index = FRAME_INDEX[frame]
    for s in _chunks(n):
        m = s.stop - s.start
        z = np.empty((3, NUM_JOINTS, m))  # joint axes z_i, component-major
        o = np.empty((3, NUM_JOINTS, m))  # joint frame origins p_i
        for i, F in enumerate(_chain(qf[s])):
            if i < NUM_JOINTS:
                z[:, i] = F[2]
                o[:, i] = F[3]
            if i == index:
                break
        c0, c1, c2, p = F
        X[s, :3, 0], X[s, :3, 1], X[s, :3, 2], X[s, :3, 3] = c0.T, c1.T, c2.T, p.T
        d = p[:, None, :] - o  # p_Tcp - p_i, (3, 7, m)
        Js = J[s]
        Js[:, :3, :] = z.transpose(2, 0, 1)
        Js[:, 3, :] = (z[1] * d[2] - z[2] * d[1]).T
        Js[:, 4, :] = (z[2] * d[0] - z[0] * d[2]).T
        Js[:, 5, :] = (z[0] * d[1] - z[1] * d[0]).T
    return X.reshape(*lead, 4, 4), J.reshape(*lead, 6, NUM_JOINTS)


def manipulability(q: np.ndarray) -> np.ndarray:
    """Yoshikawa's manipulability ``w = sqrt(det(J J^T))`` of the TCP Jacobian.

    Equals the product of the six singular values of J (unweighted: the angular and
    linear rows are mixed as they are, so w has units [m^3]).

    Args:
        q: joint positions (..., 7) [rad].

    Returns:
        w: (...,).
    """
    J = geometric_jacobian(q)
    det = np.linalg.det(J @ np.swapaxes(J, -1, -2))
    return np.sqrt(np.maximum(det, 0.0))


def min_singular_value(q: np.ndarray) -> np.ndarray:
    """Smallest singular value sigma_min of the TCP Jacobian J (6, 7).

    sigma_min is the speed of the TCP in its least mobile direction for a unit joint
    speed: zero at a kinematic singularity. The angular [rad/s] and linear [m/s] rows are
    not weighted; over uniformly random configurations its median is about 0.09 and its
    95th percentile about 0.2.

    Args:
        q: joint positions (..., 7) [rad].

    Returns:
        sigma_min: (...,).
    """
    return np.linalg.svd(geometric_jacobian(q), compute_uv=False)[..., -1]


def jacobian_derivative(q: np.ndarray) -> np.ndarray:
    """Derivative of the TCP Jacobian with respect to each joint position.

    With joint axes z_i, linear columns ``Jv_i = z_i x (p - p_i)`` (p the TCP origin) and
    the angular part of column i equal to z_i:

    - k < i (joint k moves frame i): ``dz_i/dq_k = z_k x z_i`` and
      ``d Jv_i / dq_k = z_k x Jv_i`` (from ``d(p - p_i)/dq_k = z_k x (p - p_i)`` and
      the Jacobi identity);
    - k >= i (joint k moves the TCP only): ``dz_i/dq_k = 0`` and
      ``d Jv_i / dq_k = z_i x Jv_k`` (``dp/dq_k = Jv_k``).

    Args:
        q: joint positions (..., 7) [rad].

    Returns:
        dJ: (..., 7, 6, 7), ``dJ[..., k, :, i] = dJ[:, i] / dq_k``.
    """
    J = geometric_jacobian(q)
    z = np.swapaxes(J[..., :3, :], -1, -2)  # (..., 7, 3)
    v = np.swapaxes(J[..., 3:, :], -1, -2)
    zk, zi = z[..., :, None, :], z[..., None, :, :]
    vk, vi = v[..., :, None, :], v[..., None, :, :]
    below = np.tri(NUM_JOINTS, k=-1, dtype=bool).T[..., None]  # [k, i] true where k < i
    d_ang = np.where(below, _cross(zk, zi), 0.0)  # (..., k, i, 3)
    d_lin = np.where(below, _cross(zk, vi), _cross(zi, vk))
    dJ = np.concatenate((d_ang, d_lin), axis=-1)  # (..., k, i, 6)
    return np.swapaxes(dJ, -1, -2)


def min_singular_value_and_gradient(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """sigma_min of the TCP Jacobian and its analytic gradient with respect to q.

    For a simple smallest singular value with unit singular vectors u (6) and v (7),
    ``J v = sigma u``, the derivative is ``d sigma / dq_k = u^T (dJ/dq_k) v``. With the
    Jacobian derivative of :func:`jacobian_derivative` this reduces to

        d sigma / dq_k = z_k . sum_{i>k} v_i (z_i x u_w + Jv_i x u_v)
                       + Jv_k . sum_{i<=k} v_i (u_v x z_i),

    where ``u = [u_w; u_v]``; evaluated with cumulative sums, O(7) per configuration. The
    gradient is undefined where the two smallest singular values cross (sigma_min is not
    differentiable there) and the formula then returns one of the one-sided derivatives.

    Args:
        q: joint positions (..., 7) [rad].

    Returns:
        sigma_min: (...,); grad: (..., 7) [1/rad].
    """
    J = geometric_jacobian(q)
    U, S, Vh = np.linalg.svd(J, full_matrices=False)
    u = U[..., :, -1]  # (..., 6)
    vv = Vh[..., -1, :]  # (..., 7)
    z = np.swapaxes(J[..., :3, :], -1, -2)  # (..., 7, 3)
    jv = np.swapaxes(J[..., 3:, :], -1, -2)
    uw = u[..., None, :3]
    ul = u[..., None, 3:]
    a = vv[..., None] * (_cross(z, uw) + _cross(jv, ul))  # (..., 7, 3)
    b = vv[..., None] * _cross(ul, z)
    # sum_{i>k} a_i = total - cumulative through k; sum_{i<=k} b_i = cumulative through k.
    ca = np.cumsum(a, axis=-2)
    after = ca[..., -1:, :] - ca
    upto = np.cumsum(b, axis=-2)
    grad = np.sum(z * after, axis=-1) + np.sum(jv * upto, axis=-1)
    return S[..., -1], grad


def min_singular_value_gradient(q: np.ndarray) -> np.ndarray:
    """Analytic gradient d sigma_min / dq (..., 7) [1/rad]; see
    :func:`min_singular_value_and_gradient`."""
    return min_singular_value_and_gradient(q)[1]


# ---------------------------------------------------------------------------------------
# Joint limits
# ---------------------------------------------------------------------------------------


def joint_limit_factor(q: np.ndarray, k: float | None = None) -> np.ndarray:
    """Joint-limit proximity factor in [0, 1] (the paper's Eq. 4, after Vahrenkamp 2012).

        l(q) = 1 - exp(-k prod_j (q_j - qmin_j)(qmax_j - q_j) / (qmax_j - qmin_j)^2)

    Each factor of the product is 1/4 at mid-range and 0 at a limit, so the product is at
    most 4^-n (n = 7). The default ``k = 4^(n+1)`` scales it so that k * prod = 4 with
    every joint at mid-range, i.e. ``l = 1 - e^-4 ~ 0.982`` there; l falls to 0 as any
    joint reaches its limit. Outside the limits l is 0 (the raw product could be positive
    again with an even number of violated joints).

    Args:
        q: joint positions (..., 7) [rad].
        k: exponent scale [-]; defaults to ``JOINT_LIMIT_K`` = 4^8.

    Returns:
        l: (...,) in [0, 1].

    Raises:
        ParameterError: k is not a positive number.
    """
    q = np.asarray(q, dtype=float)
    k = JOINT_LIMIT_K if k is None else float(k)
    if not (np.isfinite(k) and k > 0):
        raise ParameterError(f"joint_limit_factor: k must be a positive number, got {k}")
    rel = (q - Q_MIN) * (Q_MAX - q) / (Q_MAX - Q_MIN) ** 2
    inside = np.all((q >= Q_MIN) & (q <= Q_MAX), axis=-1)
    l = -np.expm1(-k * np.prod(rel, axis=-1))
    return np.where(inside, l, 0.0)


def joint_limit_distance(q: np.ndarray) -> np.ndarray:
    """Distance to the nearest joint limit, ``min_j min(q_j - qmin_j, qmax_j - q_j)``.

    Args:
        q: joint positions (..., 7) [rad].

    Returns:
        d: (...,) [rad]; negative when a joint is outside its limits.
    """
    q = np.asarray(q, dtype=float)
    return np.min(np.minimum(q - Q_MIN, Q_MAX - q), axis=-1)


# ---------------------------------------------------------------------------------------
# Analytical inverse kinematics (He & Liu 2021)
# ---------------------------------------------------------------------------------------

_D1, _D3, _D5 = DH_D[0], DH_D[2], DH_D[4]
_A4, _A7 = DH_A[3], DH_A[6]
_L24 = float(np.hypot(_A4, _D3))
_L46 = float(np.hypot(_A4, _D5))
_THETA_H46 = float(np.arctan(_D5 / _A4))
_THETA_342 = float(np.arctan(_D3 / _A4))
_THETA_46H = float(np.arctan(_A4 / _D5))


def _dot3(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross3(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _normalize3(a):
    n = np.sqrt(_dot3(a, a))
    return (a[0] / n, a[1] / n, a[2] / n)


def _strictly_inside(x: np.ndarray, j: int) -> np.ndarray:
    """Q_MIN[j] < x < Q_MAX[j], False for NaN."""
    return (x > Q_MIN[j]) & (x < Q_MAX[j])


def inverse_kinematics(
    X: np.ndarray,
    q7: np.ndarray | float,
    q1_ref: np.ndarray | float = 0.0,
    *,
    frame: Frame = "tcp",
) -> np.ndarray:
    """All analytical IK solutions for a TCP (or flange) pose at a given q7.

    He & Liu's closed form (2021) with q7 as the redundancy parameter. With
    ``X = X_BaseTcp = [R, p]``, ``z_EE = R e_z`` and ``dE = 0.107 + 0.1034`` (TCP) or
    ``0.107`` (flange):

    1. Wrist: ``p7 = p - dE z_EE``; the x axis of L6 is ``x6 = R [cos(q7 + yaw),
       -sin(q7 + yaw), 0]`` with ``yaw = -pi/4`` for the TCP (the hand yaw: x of L6 sits at
       angle -q7 in L7, and the TCP frame is L7 turned by -pi/4) and 0 for the flange;
       ``p6 = p7 - a7 x6``.
    2. Shoulder-wrist distance: ``p2 = (0, 0, d1)``, ``V26 = p6 - p2``, ``L26 = |V26|``;
       infeasible unless ``|L24 - L46| <= L26 <= L24 + L46`` with ``L24 = hypot(a4, d3)``,
       ``L46 = hypot(a4, d5)``.
    3. Elbow (law of cosines): ``theta246 = acos((L24^2 + L46^2 - L26^2) / (2 L24 L46))``,
       ``q4 = theta246 + atan(d5/a4) + atan(d3/a4) - 2 pi``.
    4. q6: ``theta462 = acos((L26^2 + L46^2 - L24^2) / (2 L26 L46))``,
       ``theta26H = atan(a4/d5) + theta462``, ``D26 = -L26 cos(theta26H)``;
       ``R6 = [x6, y6, z6]`` with ``z6 = normalize(z_EE x x6)``, ``y6 = z6 x x6``;
       ``v = R6^T (-V26)``, ``phi = atan2(v_y, v_x)``, ``psi = asin(D26 / hypot(v_x, v_y))``;
       ``q6 = pi - psi - phi`` (B1) or ``psi - phi`` (B2), wrapped by +-2 pi into the limits.
    5. Shoulder point: ``thetaP26 = 3pi/2 - theta462 - theta246 - atan(d3/a4)``,
       ``thetaP = pi - thetaP26 - theta26H``, ``LP6 = L26 sin(thetaP26) / sin(thetaP)``,
       ``z5 = R6 [sin q6, cos q6, 0]``, ``V2P = p6 - LP6 z5 - p2``.
    6. q1, q2: C1 ``q1 = atan2(V2P_y, V2P_x)``, ``q2 = acos(V2P_z / |V2P|)``; C2
       ``q1 +- pi`` (into [-pi, pi)) and ``-q2``. Where ``hypot(V2P_x, V2P_y) < 1e-10`` [m]
       (V2P vertical, the shoulder singularity) only q1 + q3 is determined: both C1 and
       C2 take ``q1 = q1_ref`` and ``q2 = 0``, and step 7 gives the matching q3 (NaN if
       that q3 falls outside its limits; pass the current q1 to stay continuous).
    7. q3: ``z3 = V2P / |V2P|``, ``y3 = normalize(-V26 x V2P)``, ``x3 = y3 x z3``,
       ``R2 = Rz(q1) [[c2, -s2, 0], [0, 0, 1], [-s2, -c2, 0]]``, ``u = R2^T x3``,
       ``q3 = atan2(u_z, u_x)``.
    8. q5: ``VH4 = p2 + d3 z3 + a4 x3 - p6 + d5 z5``,
       ``R5 = R6 [[c6, -s6, 0], [0, 0, -1], [s6, c6, 0]]^T``, ``w = R5^T VH4``,
       ``q5 = -atan2(w_y, w_x)``.
    9. A solution is kept only if every joint (q7 included) lies strictly inside
       ``(Q_MIN, Q_MAX)``; the others are NaN rows.

    q4, q5 and q6 are shared by C1 and C2, and C2 has q3 +- pi; the elbow branch with
    ``q4 > Q_ELBOW_FLIP`` is never produced (the closed form picks one root of the elbow
    triangle). Numerically, q2 is evaluated as ``atan2(hypot(V2P_x, V2P_y), V2P_z)``
    (the same angle as the acos, accurate near q2 = 0), and the sines and cosines of q1,
    q2 and q6 are taken from the geometry (e.g. ``cos q1 = V2P_x / hypot(V2P_x, V2P_y)``)
    instead of trig calls.

    Args:
        X: target pose X_BaseTcp (or X_BaseFlange), (..., 4, 4) [m].
        q7: joint 7 position [rad], broadcastable against ``X.shape[:-2]``.
        q1_ref: q1 used at the shoulder singularity [rad] (e.g. the current q1),
            broadcastable likewise.
        frame: ``"tcp"`` if X is the pose of ``panda_hand_tcp``, ``"flange"`` if of
            ``panda_link8``.

    Returns:
        q: (..., 4, 7) [rad] with ``... = broadcast(X.shape[:-2], q7.shape, q1_ref.shape)``;
        branches in the order of ``IK_BRANCHES`` (B1C1, B1C2, B2C1, B2C2), NaN rows where
        a branch is infeasible.
    """
    _check_frame(frame)
    X = np.asarray(X, dtype=float)
    if X.ndim < 2 or X.shape[-2:] != (4, 4):
        raise ValueError(f"X must be (..., 4, 4), got shape {X.shape}")
    q7 = np.asarray(q7, dtype=float)
    q1_ref = np.asarray(q1_ref, dtype=float)
    lead = np.broadcast_shapes(X.shape[:-2], q7.shape, q1_ref.shape)
    Xf = np.broadcast_to(X[..., :3, :], (*lead, 3, 4)).reshape(-1, 3, 4)
    q7f = np.broadcast_to(q7, lead).reshape(-1)
    q1f = np.broadcast_to(q1_ref, lead).reshape(-1)
    dE = D_FLANGE + D_HAND_TCP if frame == "tcp" else D_FLANGE
    yaw = HAND_YAW if frame == "tcp" else 0.0
    n = q7f.shape[0]
    q = np.empty((n, 2, 2, NUM_JOINTS))
    for s in _chunks(n, IK_CHUNK_SIZE):
        _ik_flat(Xf[s], q7f[s], q1f[s], dE, yaw, q[s])
    return q.reshape(*lead, 4, NUM_JOINTS)


def _ik_flat(
    X: np.ndarray, q7: np.ndarray, q1_ref: np.ndarray, dE: float, yaw: float, q: np.ndarray
) -> None:
    """Fills q (n, 2, 2, 7) [B, C] with the IK of X (n, 3, 4) at q7 (n,); see
    inverse_kinematics. Vectors are tuples of three arrays (x, y, z components)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        rx = (X[:, 0, 0], X[:, 1, 0], X[:, 2, 0])
        ry = (X[:, 0, 1], X[:, 1, 1], X[:, 2, 1])
        zE = (X[:, 0, 2], X[:, 1, 2], X[:, 2, 2])
        p = (X[:, 0, 3], X[:, 1, 3], X[:, 2, 3])

        # 1. wrist centre p6.
        c7, s7 = np.cos(q7 + yaw), np.sin(q7 + yaw)
        x6 = _normalize3(tuple(c7 * rx[j] - s7 * ry[j] for j in range(3)))
        p6 = tuple(p[j] - dE * zE[j] - _A7 * x6[j] for j in range(3))

        # 2. shoulder (p2) to wrist (p6).
        V26 = (p6[0], p6[1], p6[2] - _D1)
        LL26 = _dot3(V26, V26)
        L26 = np.sqrt(LL26)
        reachable = (L26 <= _L24 + _L46) & (L26 >= abs(_L24 - _L46))

        # 3. elbow q4.
        cos246 = (_L24**2 + _L46**2 - LL26) * (0.5 / (_L24 * _L46))
        theta246 = np.arccos(np.clip(cos246, -1.0, 1.0))
        q4 = theta246 + (_THETA_H46 + _THETA_342 - 2.0 * np.pi)

        # 4. q6, two roots on a trailing branch axis (B1, B2).
        cos462 = (LL26 + (_L46**2 - _L24**2)) / ((2.0 * _L46) * L26)
        theta462 = np.arccos(np.clip(cos462, -1.0, 1.0))
        theta26H = _THETA_46H + theta462
        D26 = -L26 * np.cos(theta26H)
        z6 = _normalize3(_cross3(zE, x6))
        y6 = _cross3(z6, x6)
        vx = -_dot3(x6, V26)
        vy = -_dot3(y6, V26)
        # Sines and cosines come from the geometry rather than from trig functions of
        # the angles: phi = atan2(vy, vx), psi = asin(D26 / h).
        h = np.sqrt(vx * vx + vy * vy)
        cphi, sphi = vx / h, vy / h
        spsi = D26 / h
        cpsi = np.sqrt(1.0 - spsi * spsi)  # NaN if |D26| > h: no wrist solution
        phi = np.arctan2(vy, vx)
        psi = np.arcsin(spsi)
        # From here on the wrist branch is the leading axis: arrays are (2, n) (B1, B2).
        q6 = np.stack((np.pi - psi - phi, psi - phi))
        q6 += np.where(q6 <= Q_MIN[5], 2.0 * np.pi, np.where(q6 >= Q_MAX[5], -2.0 * np.pi, 0.0))
        cc, ss, cs, sc = cpsi * cphi, spsi * sphi, cpsi * sphi, spsi * cphi
        c6 = np.stack((ss - cc, cc + ss))  # cos(pi - psi - phi), cos(psi - phi)
        s6 = np.stack((sc + cs, sc - cs))  # sin(pi - psi - phi), sin(psi - phi)

        # 5. the point P on the shoulder axis z3.
        thetaP26 = (1.5 * np.pi - _THETA_342) - theta462 - theta246
        thetaP = (np.pi - thetaP26) - theta26H
        LP6 = L26 * np.sin(thetaP26) / np.sin(thetaP)
        z5 = tuple(s6 * x6[j] + c6 * y6[j] for j in range(3))
        V2P = tuple(V26[j] - LP6 * z5[j] for j in range(3))

        # 6. q1, q2 for C1; C2 is (q1 +- pi, -q2).
        # q2 = acos(V2P_z / |V2P|) is evaluated as atan2(hypot(V2P_x, V2P_y), V2P_z): the
        # same angle in [0, pi], without acos's loss of accuracy near q2 = 0.
        rxy = np.sqrt(V2P[0] * V2P[0] + V2P[1] * V2P[1])
        L2P = np.sqrt(rxy * rxy + V2P[2] * V2P[2])
        singular = rxy < IK_SHOULDER_SINGULAR_TOL
        q1a = np.where(singular, q1_ref, np.arctan2(V2P[1], V2P[0]))
        q2a = np.where(singular, 0.0, np.arctan2(rxy, V2P[2]))
        q1b = np.where(singular, q1a, q1a + np.where(q1a < 0.0, np.pi, -np.pi))
        c1 = np.where(singular, np.cos(q1_ref), V2P[0] / rxy)
        s1 = np.where(singular, np.sin(q1_ref), V2P[1] / rxy)
        c2 = np.where(singular, 1.0, V2P[2] / L2P)
        s2 = np.where(singular, 0.0, rxy / L2P)

        # 7. q3. For C2 (c1, s1, s2 negated) u_x and u_z change sign: q3 +- pi.
        z3 = tuple(a / L2P for a in V2P)
        y3 = _normalize3(_cross3(V2P, V26))  # = normalize(-V26 x V2P)
        x3 = _cross3(y3, z3)
        u_x = c2 * (c1 * x3[0] + s1 * x3[1]) - s2 * x3[2]
        u_z = c1 * x3[1] - s1 * x3[0]
        q3a = np.arctan2(u_z, u_x)
        q3b = np.where(singular, q3a, q3a - np.copysign(np.pi, q3a))

        # 8. q5, shared by C1 and C2.
        VH4 = tuple(_D3 * z3[j] + _A4 * x3[j] + _D5 * z5[j] - V26[j] for j in range(3))
        a_x, a_y, a_z = _dot3(x6, VH4), _dot3(y6, VH4), _dot3(z6, VH4)
        q5 = -np.arctan2(-a_z, c6 * a_x - s6 * a_y)

        # 9. keep what is strictly inside the limits (comparisons with NaN are False),
        # checked joint by joint on the compact arrays: (2, n) per C branch.
        inside = _strictly_inside
        ok_b = reachable & inside(q4, 3) & inside(q7, 6) & inside(q5, 4) & inside(q6, 5)
        ok_c1 = ok_b & inside(q1a, 0) & inside(q2a, 1) & inside(q3a, 2)
        ok_c2 = ok_b & inside(q1b, 0) & inside(-q2a, 1) & inside(q3b, 2)

    # Written as (B, C, joint, n), contiguous, then transposed once into q (n, B, C, 7).
    nan = np.nan
    out = np.empty((2, 2, NUM_JOINTS, q7.shape[0]))
    for c, ok, q1, q2, q3 in ((0, ok_c1, q1a, q2a, q3a), (1, ok_c2, q1b, -q2a, q3b)):
        out[:, c, 0] = np.where(ok, q1, nan)
        out[:, c, 1] = np.where(ok, q2, nan)
        out[:, c, 2] = np.where(ok, q3, nan)
        out[:, c, 3] = np.where(ok, q4, nan)
        out[:, c, 4] = np.where(ok, q5, nan)
        out[:, c, 5] = np.where(ok, q6, nan)
        out[:, c, 6] = np.where(ok, q7, nan)
    q[...] = out.transpose(3, 0, 1, 2)


def sample_q7(n: int) -> np.ndarray:
    """n values of q7 evenly spaced strictly inside its limits.

    The centres of n equal cells of ``(Q_MIN[6], Q_MAX[6])``:
    ``q7_i = qmin + (i + 1/2) (qmax - qmin) / n``, i = 0 ... n-1, so the samples stay
    (qmax - qmin) / (2n) away from the limits (the IK rejects q7 at a limit).

    Args:
        n: number of samples (>= 1).

    Returns:
        q7: (n,) [rad], increasing.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    lo, hi = Q_MIN[6], Q_MAX[6]
    return lo + (np.arange(n) + 0.5) * (hi - lo) / n


DEFAULT_NUM_Q7 = 32
BEST_IK_TIE_RTOL = 0.05


def ik_score(q: np.ndarray) -> np.ndarray:
    """Dexterity score of a configuration: ``sigma_min(J(q)) * joint_limit_factor(q)``.

    High far from singularities and far from the joint limits; NaN rows give NaN.

    Args:
        q: joint positions (..., 7) [rad].

    Returns:
        score: (...,) (units of sigma_min).
    """
    qf, lead = _flat_q(q)
    score = np.full(qf.shape[0], np.nan)
    valid = np.all(np.isfinite(qf), axis=-1)
    if np.any(valid):
        qv = qf[valid]
        J = geometric_jacobian(qv)
        # sigma_min^2 is the smallest eigenvalue of J J^T (6 x 6): about twice as fast as
        # an SVD, and accurate to ~1e-8 absolute, plenty for ranking.
        lam = np.linalg.eigvalsh(J @ np.swapaxes(J, -1, -2))[:, 0]
        score[valid] = np.sqrt(np.maximum(lam, 0.0)) * joint_limit_factor(qv)
    return score.reshape(lead)


def best_ik(
    X: np.ndarray,
    q7_samples: np.ndarray | None = None,
    q_ref: np.ndarray | None = None,
    *,
    frame: Frame = "tcp",
    tie_rtol: float = BEST_IK_TIE_RTOL,
    min_limit_distance: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """The most dexterous IK solution over all branches and sampled q7 values.

    Solves :func:`inverse_kinematics` at every q7 sample (4 branches each) and picks the
    feasible solution with the highest :func:`ik_score`, ``sigma_min * l`` (smallest
    singular value of the TCP Jacobian times the joint-limit factor).

    If ``q_ref`` is given, proximity to it is the secondary criterion: among the solutions
    whose score is at least ``(1 - tie_rtol)`` times the best score, the one nearest to
    q_ref (Euclidean joint distance [rad]) is returned. With ``tie_rtol = 0`` this is a
    pure tie-breaker; the default 0.05 trades up to 5% of dexterity for continuity with
    the current configuration. q_ref[0] is also used as q1 at the shoulder singularity.

    Args:
        X: target poses X_BaseTcp (or X_BaseFlange with ``frame="flange"``), (..., 4, 4).
        q7_samples: (S,) q7 values [rad]; defaults to ``sample_q7(32)``.
        q_ref: reference configuration (7,) or (..., 7) [rad], or None.
        frame: ``"tcp"`` or ``"flange"``, the frame that X places.
        tie_rtol: relative score tolerance within which q_ref proximity decides [-].
        min_limit_distance: only solutions at least this far from every joint limit
            count (:func:`joint_limit_distance`) [rad]; 0: all within the limits.

    Returns:
        q: (..., 7) [rad], NaN where no solution exists; ok: (...,) bool.
    """
    if not 0.0 <= tie_rtol <= 1.0:
        raise ValueError(f"tie_rtol must lie in [0, 1], got {tie_rtol}")
    X = np.asarray(X, dtype=float)
    q7s = sample_q7(DEFAULT_NUM_Q7) if q7_samples is None else np.asarray(q7_samples, float)
    q7s = q7s.reshape(-1)
    q1_ref = 0.0
    if q_ref is not None:
        q_ref = np.asarray(q_ref, dtype=float)
        q1_ref = q_ref[..., None, 0]  # broadcasts against (..., S)
    q_all = inverse_kinematics(X[..., None, :, :], q7s, q1_ref, frame=frame)  # (..., S, 4, 7)
    full_lead = q_all.shape[:-3]  # lead broadcast with q_ref's
    q_all = q_all.reshape(*full_lead, -1, NUM_JOINTS)  # (..., 4S, 7)

    score = ik_score(q_all)
    score[np.isnan(score)] = -np.inf
    if min_limit_distance > 0.0:
        with np.errstate(invalid="ignore"):
            margin = np.minimum(q_all - Q_MIN, Q_MAX - q_all).min(axis=-1)
        score[~(margin >= min_limit_distance)] = -np.inf
    best = np.max(score, axis=-1, keepdims=True)
    ok = np.isfinite(best[..., 0])

    if q_ref is None:
        idx = np.argmax(score, axis=-1)
    else:
        threshold = (1.0 - tie_rtol) * np.where(ok[..., None], best, 0.0)
        near = np.isfinite(score) & (score >= threshold)
        dist = np.linalg.norm(q_all - q_ref[..., None, :], axis=-1)
        idx = np.argmin(np.where(near, dist, np.inf), axis=-1)
    q = np.take_along_axis(q_all, idx[..., None, None], axis=-2)[..., 0, :]
    q = np.where(ok[..., None], q, np.nan)
    return q, ok


# ---------------------------------------------------------------------------------------
# Swivel angle
# ---------------------------------------------------------------------------------------

SWIVEL_SINGULAR_TOL = 1e-9  # [m], below which the swivel angle is undefined


def swivel_angle(q: np.ndarray) -> np.ndarray:
    """Swivel (arm) angle of the elbow about the shoulder-wrist line (GeoFIK style).

    With the shoulder S = (0, 0, d1), ``r4 = O4 - S`` and ``r7 = O7 - S`` (O_i the origin
    of joint frame Li):

        n1 = normalize(r7 x z0),   n2 = r7 x r4 (negated if n2 . z4 < 0),
        swivel = atan2((n1 x n2) . r7 / |r7|, n1 . n2),

    i.e. the angle about r7 from the reference plane spanned by r7 and the base z axis z0
    to the arm plane (S, O4, O7). The two shoulder branches C1/C2 of the IK give the same
    swivel angle; the wrist branches B1/B2 give different ones.

    Args:
        q: joint positions (..., 7) [rad].

    Returns:
        swivel: (...,) [rad] in (-pi, pi]; NaN where O7 is (within 1e-9 m) straight above
        or below S, or where S, O4 and O7 are collinear.
    """
    X = link_transforms(q)
    S = np.array([0.0, 0.0, _D1])
    r4 = X[..., 3, :3, 3] - S
    r7 = X[..., 6, :3, 3] - S
    z4 = X[..., 3, :3, 2]
    n1 = np.stack((r7[..., 1], -r7[..., 0], np.zeros_like(r7[..., 0])), axis=-1)  # r7 x z0
    n1_norm = np.linalg.norm(n1, axis=-1)
    n2 = _cross(r7, r4)
    n2_norm = np.linalg.norm(n2, axis=-1)
    n2 = np.where((np.sum(n2 * z4, axis=-1) < 0.0)[..., None], -n2, n2)
    with np.errstate(invalid="ignore", divide="ignore"):
        n1 = n1 / n1_norm[..., None]
        e7 = r7 / np.linalg.norm(r7, axis=-1)[..., None]
        swivel = np.arctan2(np.sum(_cross(n1, n2) * e7, axis=-1), np.sum(n1 * n2, axis=-1))
    undefined = (n1_norm < SWIVEL_SINGULAR_TOL) | (n2_norm < SWIVEL_SINGULAR_TOL**2)
    return np.where(undefined, np.nan, swivel)
