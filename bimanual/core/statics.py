"""Wrench algebra for the held board.

A wrench is a 6-vector ``w = [m; f]``: a moment m [N m] about a stated point and a force
f [N], both expressed in a stated frame (the order of Drake's SpatialForce). Moving the
reference point from p to c keeps f and changes the moment:
``m_c = m_p + (p - c) x f``.
"""

from __future__ import annotations

import numpy as np

GRAVITY = 9.81  # [m/s^2]


def skew(v: np.ndarray) -> np.ndarray:
    """[v]x, the matrix with ``skew(v) @ u == cross(v, u)``, batched over (..., 3)."""
    v = np.asarray(v, dtype=float)
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


def shift_matrix(p_from: np.ndarray, p_to: np.ndarray) -> np.ndarray:
    """(..., 6, 6) matrix moving a wrench's reference point from p_from to p_to:
    ``[m_to; f] = [[I, [p_from - p_to]x], [0, I]] [m_from; f]``."""
    r = np.asarray(p_from, dtype=float) - np.asarray(p_to, dtype=float)
    A = np.broadcast_to(np.eye(6), r.shape[:-1] + (6, 6)).copy()
    A[..., :3, 3:] = skew(r)
    return A


def wrench_about_origin(p: np.ndarray, f: np.ndarray, tau: np.ndarray | None = None) -> np.ndarray:
    """The wrench ``[tau + p x f; f]`` about the origin of a force f applied at p plus a
    pure moment tau, all in one frame, batched over (..., 3) [m, N, N m] -> (..., 6)."""
    p = np.asarray(p, dtype=float)
    f = np.asarray(f, dtype=float)
    m = np.cross(p, f) if tau is None else np.asarray(tau, dtype=float) + np.cross(p, f)
    return np.concatenate((m, np.broadcast_to(f, m.shape)), axis=-1)


def gravity_wrench(mass: float, g: float = GRAVITY) -> np.ndarray:
    """The weight of a body as a world-frame wrench about its centre of mass (where it
    has no moment), z up."""
    return np.array([0.0, 0.0, 0.0, 0.0, 0.0, -mass * g])


def min_norm_hold_wrenches(
    p_W_com: np.ndarray,
    p_W_grasps: np.ndarray,
    w_W_external: np.ndarray,
) -> np.ndarray:
    """Gripper wrenches that hold a body in equilibrium, of least Euclidean norm.

    Each gripper i applies ``w_i = [m_i; f_i]`` (world frame, moment about its own grasp
    point p_i). Equilibrium about the COM c:

        sum_i A(p_i -> c) w_i + w_ext = 0,

    with ``w_ext`` every other wrench on the body, about c (gravity, a tool's load). With
    one gripper the solution is unique; with two it is statically indeterminate and the
    least-norm solution (no internal squeeze) is returned. The gripper and torque limits
    are not considered here (see :mod:`bimanual.core.stability`).

    Args:
        p_W_com: (3,) COM position [m].
        p_W_grasps: (n, 3) grasp points [m].
        w_W_external: (6,) total external wrench on the body, about the COM.

    Returns:
        (n, 6) wrenches [N m, N], world frame, each about its own grasp point.
    """
    p = np.atleast_2d(np.asarray(p_W_grasps, dtype=float))
    G = np.concatenate(list(shift_matrix(p, p_W_com)), axis=1)  # (6, 6n)
    w = np.linalg.lstsq(G, -np.asarray(w_W_external, dtype=float), rcond=None)[0]
    return w.reshape(len(p), 6)
