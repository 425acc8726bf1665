"""Compiled kernels of :mod:`bimanual.motion.redundancy` (numba): the dynamic programs
over the layers of joint solutions, and the smallest singular value of many TCP
Jacobians at once.

Layers are padded arrays: ``Q`` (L, K, 7) joint solutions [rad], ``valid`` (L, K); a
layer's predecessors are ``pred_idx[pred_ptr[l]:pred_ptr[l + 1]]`` (layers before it:
the layers form a DAG, laid out in a topological order). A transition from node m of
layer p to node n of layer l is allowed when no joint moves by more than ``max_step``,
or always along a *jump* (``pred_jump[e]``: a free-space move between the two layers,
whose joint path is made afterwards), whose squared step counts ``w_jump`` times.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ..core.panda import D_FLANGE, D_HAND_TCP, DH_A, DH_ALPHA, DH_D, HAND_YAW

_njit = numba.njit(cache=True, nogil=True)

_CA = np.cos(DH_ALPHA)
_SA = np.sin(DH_ALPHA)
_A = DH_A.copy()
_D = DH_D.copy()
_CY = math.cos(HAND_YAW)
_SY = math.sin(HAND_YAW)
_D_TCP = D_FLANGE + D_HAND_TCP


@_njit
def _step_ok(Q, l, n, p, m, max_step) -> bool:
    # Joint 7 first: grid nodes of distant q7 values fail at once.
    if abs(Q[l, n, 6] - Q[p, m, 6]) > max_step:
        return False
    for j in range(6):
        if abs(Q[l, n, j] - Q[p, m, j]) > max_step:
            return False
    return True


@_njit
def bottleneck(Q, valid, value, pred_ptr, pred_idx, pred_jump, max_step, best, arg):
    """Widest paths: ``best[l, n]`` the largest, over the paths from layer 0 to node n of
    layer l, of the smallest ``value`` on the path (-inf: unreachable); ``arg[l, n]`` its
    predecessor ``p * K + m`` (-1: none)."""
    L, K = valid.shape
    for n in range(K):
        best[0, n] = value[0, n] if valid[0, n] else -np.inf
        arg[0, n] = -1
    for l in range(1, L):
        for n in range(K):
            best[l, n] = -np.inf
            arg[l, n] = -1
            if not valid[l, n]:
                continue
            b = -np.inf
            a = -1
            for e in range(pred_ptr[l], pred_ptr[l + 1]):
                p = pred_idx[e]
                jump = pred_jump[e]
                for m in range(K):
                    bm = best[p, m]
                    if bm <= b:
                        continue  # cannot widen the path found so far
                    if jump or _step_ok(Q, l, n, p, m, max_step):
                        b = bm
                        a = p * K + m
            if a >= 0:
                best[l, n] = min(b, value[l, n])
                arg[l, n] = a


@_njit
def additive(Q, valid, value, pred_ptr, pred_idx, pred_jump, max_step, w_step, w_jump, best,
             arg):  # fmt: skip
    """Cheapest paths: ``best[l, n]`` the least, over the paths from layer 0 to node n of
    layer l, of the sum of ``value`` over its nodes plus ``w_step`` times the squared
    joint steps (inf: unreachable); ``arg`` as in :func:`bottleneck`."""
    L, K = valid.shape
    for n in range(K):
        best[0, n] = value[0, n] if valid[0, n] else np.inf
        arg[0, n] = -1
    for l in range(1, L):
        for n in range(K):
            best[l, n] = np.inf
            arg[l, n] = -1
            if not valid[l, n]:
                continue
            b = np.inf
            a = -1
            for e in range(pred_ptr[l], pred_ptr[l + 1]):
                p = pred_idx[e]
                jump = pred_jump[e]
                w = w_jump if jump else w_step
                for m in range(K):
                    bm = best[p, m]
                    if bm >= b:
                        continue  # steps cost >= 0: cannot be cheaper
                    if not jump and not _step_ok(Q, l, n, p, m, max_step):
                        continue
                    s = 0.0
                    for j in range(7):
                        d = Q[l, n, j] - Q[p, m, j]
                        s += d * d
                    c = bm + w * s
                    if c < b:
                        b = c
                        a = p * K + m
            if a >= 0:
                best[l, n] = b + value[l, n]
                arg[l, n] = a


@_njit
def reachable_backward(Q, valid, pred_ptr, pred_idx, pred_jump, max_step, last, out):
    """``out[l, n]``: node n of layer l is valid and has a path to a valid node of layer
    ``last`` (through valid nodes); ``out`` starts as ``valid`` restricted by the caller
    (the forward reachability), and is pruned here from the last layer down."""
    L, K = valid.shape
    keep = np.zeros((L, K), dtype=np.bool_)
    for n in range(K):
        keep[last, n] = out[last, n]
    for l in range(L - 1, 0, -1):
        for n in range(K):
            if not keep[l, n]:
                continue
            for e in range(pred_ptr[l], pred_ptr[l + 1]):
                p = pred_idx[e]
                jump = pred_jump[e]
                for m in range(K):
                    if out[p, m] and not keep[p, m]:
                        if jump or _step_ok(Q, l, n, p, m, max_step):
                            keep[p, m] = True
    for l in range(L):
        for n in range(K):
            out[l, n] = keep[l, n]


@_njit
def sigma_min(q, iterations, out):
    """The smallest singular value of each TCP Jacobian (6 x 7) of joint positions q
    (n, 7), into out (n,): the largest t with J J^T - t I positive semi-definite, by
    bisection (``iterations`` halvings of [0, trace / 6]) on the signs of the pivots of
    its LDL^T factorisation (Sylvester's law of inertia); accurate to about
    ``2^-iterations`` of the mean eigenvalue."""
    n = q.shape[0]
    T = np.empty((3, 4))
    z = np.empty((7, 3))
    o = np.empty((7, 3))
    J = np.empty((6, 7))
    G = np.empty((6, 6))
    A = np.empty((6, 6))
    for k in range(n):
        # Forward kinematics: the joint axes z_i and origins o_i, then the TCP point.
        for r in range(3):
            for c in range(4):
                T[r, c] = 1.0 if r == c else 0.0
        for i in range(7):
            ca, sa = _CA[i], _SA[i]
            # T = T RotX(alpha) TransX(a) RotZ(q) TransZ(d)
            for r in range(3):
                c1 = T[r, 1]
                c2 = T[r, 2]
                T[r, 1] = ca * c1 + sa * c2
                T[r, 2] = ca * c2 - sa * c1
                T[r, 3] += _A[i] * T[r, 0]
            cq, sq = math.cos(q[k, i]), math.sin(q[k, i])
            for r in range(3):
                c0 = T[r, 0]
                c1 = T[r, 1]
                T[r, 0] = cq * c0 + sq * c1
                T[r, 1] = cq * c1 - sq * c0
                T[r, 3] += _D[i] * T[r, 2]
                z[i, r] = T[r, 2]
                o[i, r] = T[r, 3]
        p0 = T[0, 3] + _D_TCP * T[0, 2]
        p1 = T[1, 3] + _D_TCP * T[1, 2]
        p2 = T[2, 3] + _D_TCP * T[2, 2]
        for i in range(7):
            d0, d1, d2 = p0 - o[i, 0], p1 - o[i, 1], p2 - o[i, 2]
            J[0, i], J[1, i], J[2, i] = z[i, 0], z[i, 1], z[i, 2]
            J[3, i] = z[i, 1] * d2 - z[i, 2] * d1
            J[4, i] = z[i, 2] * d0 - z[i, 0] * d2
            J[5, i] = z[i, 0] * d1 - z[i, 1] * d0
        trace = 0.0
        for r in range(6):
            for c in range(r, 6):
                s = 0.0
                for i in range(7):
                    s += J[r, i] * J[c, i]
                G[r, c] = s
                G[c, r] = s
            trace += G[r, r]
        lo, hi = 0.0, trace / 6.0
        for _ in range(iterations):
            t = 0.5 * (lo + hi)
            for r in range(6):
                for c in range(6):
                    A[r, c] = G[r, c]
                A[r, r] -= t
            # LDL^T without pivoting: a negative (or zero) pivot means an eigenvalue <= t.
            positive = True
            for j in range(6):
                dj = A[j, j]
                if dj <= 0.0:
                    positive = False
                    break
                for r in range(j + 1, 6):
                    f = A[r, j] / dj
                    for c in range(j + 1, r + 1):
                        A[r, c] -= f * A[c, j]
            if positive:
                lo = t
            else:
                hi = t
        out[k] = math.sqrt(lo)
