"""Compiled kernels of the control tick (numba): body frames, collision rows, the QP's rows
and its solver.

Each kernel is the loop form of a numpy computation elsewhere in :mod:`bimanual.core`,
which stays the reference (the tests compare the two):

- :func:`tracker_frames`: the body frames and points of both arms
  (``collision._body_frames``, ``WorkcellCollisionModel._tick_frames_points``) and the
  displacement bound of ``DistanceConstraintTracker._still_valid``;
- :func:`collision_rows`: ``WorkcellCollisionModel._tick_rows`` and ``_rows_jacobian``
  (the tracker's rows from its candidates);
- :func:`qp_rows`: the cost, rows and bounds of ``BimanualQP.solve`` (TCP poses and
  Jacobians, sigma_min and its gradient, the reference twist with the repulsive field,
  tube, collision, cooperation, joint bounds);
- :func:`qp_solve`: the QP ``min 0.5 x^T G x + g^T x`` s.t. ``L <= M x <= U`` by the dual
  active-set method of Goldfarb and Idnani (1983), then the check of the solution.
- :func:`posture_terms`: the posture term's Q, b and constant (``BimanualQP._posture``'s
  numpy: the damped null-space projector of each arm with a reference);
- :func:`hold_torques`: ``J(q)^T [R m; R f]`` of the hold feed-forward
  (:meth:`bimanual.systems.hold_feedforward.HoldFeedforward.CalcTorques`, with
  ``kinematics.pose_and_jacobian``).

For one configuration the cost of the numpy versions is the number of numpy calls
(about a microsecond each); these loops do the same arithmetic without them. Their
results equal the numpy versions' to rounding (summation orders differ). Without numba
(:data:`AVAILABLE` False) the callers use the numpy versions.
"""

from __future__ import annotations

import math

import numpy as np

try:
    import numba
except ImportError:  # pragma: no cover - numba is a dependency; the numpy path remains
    numba = None

#: Whether the kernels are compiled (numba is installed).
AVAILABLE = numba is not None


def _njit(fn):
    if numba is None:  # pragma: no cover
        return fn
    return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)


# Scalars of qp_rows, by index into its parameter vector.
P_DT = 0
P_K_TRACK = 1
P_W_ROT = 2
P_K_MANIP = 3
P_DAMPING = 4
P_K_ATT = 5
P_V_ATT_ROT = 6
P_V_ATT_POS = 7
P_ETA_REP = 8
P_RHO0 = 9
P_V_REP_MAX = 10
P_TCP_RADIUS = 11
P_JOINT_GAIN = 12
P_D_SAFE = 13
P_COLL_GAIN = 14
P_V_RECOVERY = 15
P_INFLUENCE = 16
P_COOP_GAIN = 17
P_REPULSION = 18  # 1: the repulsive field is on (boxes and eta > 0)
P_RADII = 19  # 1 / sqrt(3): half-width of the cube inscribed in a ball of radius 1
P_COLL_BRAKING = 20  # 1: the collision rows account for the acceleration limits
P_COLL_BRAKE = 21  # gamma: the fraction of a row's deceleration they count on
NUM_P = 22
#: Smallest deceleration a_d [m/s^2] that the collision rows' braking counts on (a row
#: whose rate barely depends on the joints would otherwise ask for a closing speed of
#: about the square root of its rounding errors).
COLL_DECEL_FLOOR = 1e-3


@_njit
def posture_terms(J, q, R, V, active, gain, speed_max, mu, k_posture, Q, b):
    """Adds the posture term of the arms with ``active[a]`` to Q (n, n) and b (n,) in
    place and returns its constant (``BimanualQP._posture``): per arm, with v the
    reference velocity ``V_a + clip(gain (R_a - q_a), +-speed_max)`` and the projector
    ``N = I - J^T (J J^T + mu^2 I)^-1 J`` (symmetric, so P = N N = N^T N),
    ``Q_aa += 2 k P``, ``b_a -= 2 k P v``, constant ``k v^T P v``. J (2, 6, 7) the TCP
    Jacobians, q, R and V (2, 7). (J J^T + mu^2 I) is solved by Cholesky (it is positive
    definite), where the numpy version uses LU: the same to rounding."""
    total = 0.0
    k2 = 2.0 * k_posture
    A = np.empty((6, 6))
    X = np.empty((6, 7))
    N = np.empty((7, 7))
    v = np.empty(7)
    for a in range(2):
        if not active[a]:
            continue
        Ja = J[a]
        for i in range(6):
            for j in range(i + 1):
                s = 0.0
                for k in range(7):
                    s += Ja[i, k] * Ja[j, k]
                A[i, j] = s
            A[i, i] += mu * mu
        # Cholesky A = L L^T in the lower triangle of A.
        for j in range(6):
            s = A[j, j]
            for k in range(j):
                s -= A[j, k] * A[j, k]
            A[j, j] = math.sqrt(s)
            for i in range(j + 1, 6):
                s = A[i, j]
                for k in range(j):
                    s -= A[i, k] * A[j, k]
                A[i, j] = s / A[j, j]
        # X = A^-1 J, column by column.
        for c in range(7):
            for i in range(6):
                s = Ja[i, c]
                for k in range(i):
                    s -= A[i, k] * X[k, c]
                X[i, c] = s / A[i, i]
            for i in range(5, -1, -1):
                s = X[i, c]
                for k in range(i + 1, 6):
                    s -= A[k, i] * X[k, c]
                X[i, c] = s / A[i, i]
        for i in range(7):
            for j in range(7):
                s = 0.0
                for k in range(6):
                    s += Ja[k, i] * X[k, j]
                N[i, j] = (1.0 if i == j else 0.0) - s
            e = gain * (R[a, i] - q[a, i])
            v[i] = V[a, i] + min(max(e, -speed_max), speed_max)
        o = 7 * a
        for i in range(7):
            pv = 0.0
            for j in range(7):
                s = 0.0
                for k in range(7):
                    s += N[i, k] * N[k, j]
                Q[o + i, o + j] += k2 * s
                pv += s * v[j]
            b[o + i] -= k2 * pv
            total += v[i] * pv
    return k_posture * total


# Outcomes of qp_solve.
SOLVED = 0
INFEASIBLE = 1
DEPENDENT = 2  # linearly dependent equalities, or a degenerate step
MAX_ITER = 3
NOT_CONVEX = 4
NON_FINITE = 5
CHECK_FAILED = 6

_EPS = 2.220446049250313e-16


# ---------------------------------------------------------------------------------------
# Small helpers
# ---------------------------------------------------------------------------------------


@_njit
def _matmul44(A, B, C):
    for i in range(4):
        for j in range(4):
            C[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j] + A[i, 3] * B[3, j]


@_njit
def _rotvec(R, out):
    """log(R) as a rotation vector (qp._rotvec, qp.rotation_vectors) into out (3,)."""
    wx = R[2, 1] - R[1, 2]
    wy = R[0, 2] - R[2, 0]
    wz = R[1, 0] - R[0, 1]
    c = min(1.0, max(-1.0, 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)))
    s = 0.5 * math.sqrt(wx * wx + wy * wy + wz * wz)
    if c < -0.99:  # near a half turn: the axis from the symmetric part
        theta = math.atan2(s, c)
        k = 0
        best = -np.inf
        for i in range(3):
            bii = R[i, i] - c
            if bii > best:
                best = bii
                k = i
        root = math.sqrt(max(best, 1e-300))
        a0 = (0.5 * (R[0, k] + R[k, 0]) - (c if k == 0 else 0.0)) / root
        a1 = (0.5 * (R[1, k] + R[k, 1]) - (c if k == 1 else 0.0)) / root
        a2 = (0.5 * (R[2, k] + R[k, 2]) - (c if k == 2 else 0.0)) / root
        if a0 * wx + a1 * wy + a2 * wz < 0.0:
            a0, a1, a2 = -a0, -a1, -a2
        f = theta / math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        out[0], out[1], out[2] = f * a0, f * a1, f * a2
        return
    f = 0.5 if s < 1e-9 else math.atan2(s, c) / (2.0 * s)
    out[0], out[1], out[2] = f * wx, f * wy, f * wz


# ---------------------------------------------------------------------------------------
# Body frames and the tracker's displacement bound
# ---------------------------------------------------------------------------------------


@_njit
def tracker_frames(
    q, w, X_WBase2, T_table, X_L7G, hand_y, pt_body, pt_local, n_sph, X, P,
    check, P0, has_board, X_WB, X_WB0, board_radius, self_collision,
):  # fmt: skip
    """Body frames X (2, 12, 4, 4) and points P (3, 2 * 78) of both arms, and the
    tracker's displacement bound.

    q (2, 7) [rad], w (2,) finger openings [m]; T_table (3, 7, 16), X_L7G (4, 4, 4),
    hand_y (3,): collision._T_TABLE, _X_L7_GRIPPER, _HAND_Y_L7; pt_body (78,), pt_local
    (78, 3): body and body-frame position of each point (the n_sph = 66 spheres, then
    the 12 bounding centres). With ``check``: the bound (see DistanceConstraintTracker) against the
    sphere centres P0 (3, 156) and board pose X_WB0 of the last refresh [m]; else inf.
    """
    T = np.empty((4, 4))
    G = np.empty((4, 4))
    for a in range(2):
        X[a, 0] = X_WBase2[a]
        for i in range(7):
            c = math.cos(q[a, i])
            s = math.sin(q[a, i])
            for k in range(16):
                T[k // 4, k % 4] = T_table[0, i, k] + c * T_table[1, i, k] + s * T_table[2, i, k]
            _matmul44(X[a, i], T, X[a, i + 1])
        half = 0.5 * w[a]
        for g in range(4):
            G[:, :] = X_L7G[g]
            if g == 2:
                for i in range(3):
                    G[i, 3] += half * hand_y[i]
            elif g == 3:
                for i in range(3):
                    G[i, 3] -= half * hand_y[i]
            _matmul44(X[a, 7], G, X[a, 8 + g])
        n_pt = pt_body.shape[0]
        for p in range(n_pt):
            b = pt_body[p]
            for i in range(3):
                P[i, a * n_pt + p] = (
                    X[a, b, i, 0] * pt_local[p, 0]
                    + X[a, b, i, 1] * pt_local[p, 1]
                    + X[a, b, i, 2] * pt_local[p, 2]
                    + X[a, b, i, 3]
                )
    if not check:
        return np.inf
    n_pt = pt_body.shape[0]
    D = np.zeros(2)
    for a in range(2):
        for p in range(n_sph):
            col = a * n_pt + p
            v0 = P[0, col] - P0[0, col]
            v1 = P[1, col] - P0[1, col]
            v2 = P[2, col] - P0[2, col]
            D[a] = max(D[a], math.sqrt(v0 * v0 + v1 * v1 + v2 * v2))
    D_arm = max(D[0], D[1])
    worst = 2.0 * D_arm if self_collision else D[0] + D[1]
    if has_board:
        dR = 0.0
        dt = 0.0
        for i in range(3):
            for j in range(3):
                e = X_WB[i, j] - X_WB0[i, j]
                dR += e * e
            e = X_WB[i, 3] - X_WB0[i, 3]
            dt += e * e
        worst = max(worst, D_arm + math.sqrt(dt) + math.sqrt(0.5 * dR) * board_radius)
    return worst


@_njit
def hold_torques(q, w, dh, out):
    """tau = J(q)^T [R m; R f] (n, 7) [N m] into ``out`` for joints q (n, 7) [rad] and
    wrenches w (n, 6) = [m; f] in the TCP frame [N m, N]; J and R those of the TCP in the
    arm's base (``kinematics.pose_and_jacobian``, rows [angular; linear]). ``dh`` (7, 4):
    per joint (cos alpha, sin alpha, a, d); then the flange and the hand: row 7 =
    (cos yaw, sin yaw, D_FLANGE, D_HAND_TCP) (``kinematics._chain``)."""
    z = np.empty((7, 3))
    o = np.empty((7, 3))
    c0 = np.empty(3)
    c1 = np.empty(3)
    c2 = np.empty(3)
    b1 = np.empty(3)
    b2 = np.empty(3)
    p = np.empty(3)
    for n in range(q.shape[0]):
        for k in range(3):
            c0[k] = 1.0 if k == 0 else 0.0
            c1[k] = 1.0 if k == 1 else 0.0
            c2[k] = 1.0 if k == 2 else 0.0
            p[k] = 0.0
        for i in range(7):
            ca, sa, a, d = dh[i, 0], dh[i, 1], dh[i, 2], dh[i, 3]
            c = math.cos(q[n, i])
            s = math.sin(q[n, i])
            for k in range(3):
                b1[k] = ca * c1[k] + sa * c2[k]
                b2[k] = ca * c2[k] - sa * c1[k]
                p[k] += a * c0[k]
            for k in range(3):
                x0 = c * c0[k] + s * b1[k]
                c1[k] = c * b1[k] - s * c0[k]
                c0[k] = x0
                c2[k] = b2[k]
                p[k] += d * c2[k]
                z[i, k] = c2[k]
                o[i, k] = p[k]
        cy, sy, d_fl, d_tcp = dh[7, 0], dh[7, 1], dh[7, 2], dh[7, 3]
        # The TCP: its rotation's columns and origin (the flange's z is L7's).
        r0 = np.empty(3)
        r1 = np.empty(3)
        for k in range(3):
            r0[k] = cy * c0[k] + sy * c1[k]
            r1[k] = cy * c1[k] - sy * c0[k]
            p[k] += (d_fl + d_tcp) * c2[k]
        m_b = np.empty(3)
        f_b = np.empty(3)
        for k in range(3):
            m_b[k] = r0[k] * w[n, 0] + r1[k] * w[n, 1] + c2[k] * w[n, 2]
            f_b[k] = r0[k] * w[n, 3] + r1[k] * w[n, 4] + c2[k] * w[n, 5]
        for i in range(7):
            d0 = p[0] - o[i, 0]
            d1 = p[1] - o[i, 1]
            d2 = p[2] - o[i, 2]
            v0 = z[i, 1] * d2 - z[i, 2] * d1
            v1 = z[i, 2] * d0 - z[i, 0] * d2
            v2 = z[i, 0] * d1 - z[i, 1] * d0
            out[n, i] = (z[i, 0] * m_b[0] + z[i, 1] * m_b[1] + z[i, 2] * m_b[2]
                         + v0 * f_b[0] + v1 * f_b[1] + v2 * f_b[2])  # fmt: skip


# ---------------------------------------------------------------------------------------
# Collision rows from the tracker's candidates
# ---------------------------------------------------------------------------------------


@_njit
def collision_rows(
    P, has_board, X_WB, samples_T, corners_T, box_t, R_all,
    ca, cb, crk, ch, cr, starts, catt, mask, X, influence, d_out, J_out, groups_out,
):  # fmt: skip
    """The tracker's rows (WorkcellCollisionModel._tick_rows, _rows_jacobian): per group
    of candidates its closest pair if below influence, the smallest len(d_out) of them
    in the order of their groups, padded with ``influence`` and zero rows.

    P (3, 156) arm points; X_WB (4, 4) the board (has_board); samples_T (3, s) board
    samples in the board frame, corners_T (3, 8 nb) static box corners, box_t (nb, 3);
    R_all (nb + 2, 3, 3): identity, the static boxes' axes, a slot for the board's.
    Candidates (see collision._TickCandidates): ca, cb, crk (c,) int, ch (c, 3), cr (c,),
    starts (groups,), catt (groups, 2). mask (52, 2, 7): the attachment weights of the
    holders (WorkcellCollisionModel._att_mask). X (2, 12, 4, 4) body frames.

    Returns the number of rows below influence; d_out (K,), J_out (K, 14) and
    groups_out (K,) (the group of each row) are written.
    """
    K = d_out.shape[0]
    nb = box_t.shape[0]
    # Columns of _tick_rows' points (arm points, board samples, static box corners), then
    # of its centres (static boxes, the board): one table (helper calls in the loops
    # below would cost more than the arithmetic).
    n_arm = P.shape[1]
    ns = samples_T.shape[1] if has_board else 0
    nc = corners_T.shape[1] if has_board else 0
    n_pts = n_arm + ns + nc
    T = np.empty((n_pts + nb + 1, 3))
    for col in range(n_arm):
        for i in range(3):
            T[col, i] = P[i, col]
    for col in range(ns):
        for i in range(3):
            T[n_arm + col, i] = (
                X_WB[i, 0] * samples_T[0, col]
                + X_WB[i, 1] * samples_T[1, col]
                + X_WB[i, 2] * samples_T[2, col]
                + X_WB[i, 3]
            )
    for col in range(nc):
        for i in range(3):
            T[n_arm + ns + col, i] = corners_T[i, col]
    for k in range(nb):
        for i in range(3):
            T[n_pts + k, i] = box_t[k, i]
    for i in range(3):
        T[n_pts + nb, i] = X_WB[i, 3]
        for j in range(3):
            R_all[nb + 1, i, j] = X_WB[i, j]
    n_cand = ca.shape[0]
    n_groups = starts.shape[0]
    sel_d = np.empty(K)
    sel_c = np.empty(K, np.int64)
    count = 0
    for g in range(n_groups):
        hi = starts[g + 1] if g + 1 < n_groups else n_cand
        best = np.inf
        first = -1
        for c in range(starts[g], hi):
            ia, ib, kr = ca[c], cb[c], crk[c]
            v0 = T[ia, 0] - T[ib, 0]
            v1 = T[ia, 1] - T[ib, 1]
            v2 = T[ia, 2] - T[ib, 2]
            o2 = 0.0
            e_max = -np.inf
            for i in range(3):
                e = (
                    abs(R_all[kr, 0, i] * v0 + R_all[kr, 1, i] * v1 + R_all[kr, 2, i] * v2)
                    - ch[c, i]
                )
                e_max = max(e_max, e)
                if e > 0.0:
                    o2 += e * e
            dist = math.sqrt(o2) + min(e_max, 0.0) - cr[c]
            if dist < best:
                best = dist
                first = c
        if not best < influence or K == 0:
            continue
        if count == K:
            if not best < sel_d[K - 1]:
                continue
            pos = K - 1
        else:
            pos = count
            count += 1
        while pos > 0 and sel_d[pos - 1] > best:  # stable: ties keep the group order
            sel_d[pos] = sel_d[pos - 1]
            sel_c[pos] = sel_c[pos - 1]
            groups_out[pos] = groups_out[pos - 1]
            pos -= 1
        sel_d[pos] = best
        sel_c[pos] = first
        groups_out[pos] = g
    # The rows in a defined order: by group, not by distance (near-tied distances come
    # out in either order on different machines, as last bits of floating point differ).
    for i in range(1, count):
        gi, di, ci = groups_out[i], sel_d[i], sel_c[i]
        j = i
        while j > 0 and groups_out[j - 1] > gi:
            groups_out[j] = groups_out[j - 1]
            sel_d[j] = sel_d[j - 1]
            sel_c[j] = sel_c[j - 1]
            j -= 1
        groups_out[j], sel_d[j], sel_c[j] = gi, di, ci
    J_out[:, :] = 0.0
    loc = np.empty(3)
    grad = np.empty(3)
    wit = np.empty(3)
    pts = np.empty((2, 3))
    nrm = np.empty(3)
    for k in range(K):
        if k >= count:
            d_out[k] = influence
            groups_out[k] = -1
            continue
        d_out[k] = sel_d[k]
        c = sel_c[k]
        ia, ib = ca[c], cb[c]
        R = R_all[crk[c]]
        v0 = T[ia, 0] - T[ib, 0]
        v1 = T[ia, 1] - T[ib, 1]
        v2 = T[ia, 2] - T[ib, 2]
        for i in range(3):
            loc[i] = R[0, i] * v0 + R[1, i] * v1 + R[2, i] * v2
        # Gradient and witness on the box (collision._box_witness).
        n2 = 0.0
        for i in range(3):
            cl = min(max(loc[i], -ch[c, i]), ch[c, i])
            wit[i] = cl
            grad[i] = loc[i] - cl
            n2 += grad[i] * grad[i]
        nn = math.sqrt(n2)
        if nn > 0.0:
            for i in range(3):
                grad[i] /= nn
        else:  # inside or on the surface: the nearest face's normal
            kf = 0
            e_max = -np.inf
            for i in range(3):
                e = abs(loc[i]) - ch[c, i]
                if e > e_max:
                    e_max = e
                    kf = i
            sgn = 1.0 if loc[kf] >= 0.0 else -1.0
            for i in range(3):
                grad[i] = 0.0
            grad[kf] = sgn
            if e_max < 0.0:
                wit[kf] = sgn * ch[c, kf]
        for i in range(3):
            pts[0, i] = T[ia, i]
            pts[1, i] = T[ib, i] + R[i, 0] * wit[0] + R[i, 1] * wit[1] + R[i, 2] * wit[2]
            nrm[i] = R[i, 0] * grad[0] + R[i, 1] * grad[1] + R[i, 2] * grad[2]
        # Jacobian row: sum over sides of mask * (z_j . (p x n) - n . (z_j x o_j)).
        for side in range(2):
            code = catt[groups_out[k], side] + side * (mask.shape[0] // 2)
            p0, p1, p2 = pts[side, 0], pts[side, 1], pts[side, 2]
            x0 = p1 * nrm[2] - p2 * nrm[1]
            x1 = p2 * nrm[0] - p0 * nrm[2]
            x2 = p0 * nrm[1] - p1 * nrm[0]
            for a in range(2):
                for j in range(7):
                    m = mask[code, a, j]
                    if m == 0.0:
                        continue
                    z0, z1, z2 = X[a, j + 1, 0, 2], X[a, j + 1, 1, 2], X[a, j + 1, 2, 2]
                    o0, o1, o2 = X[a, j + 1, 0, 3], X[a, j + 1, 1, 3], X[a, j + 1, 2, 3]
                    zo0 = z1 * o2 - z2 * o1
                    zo1 = z2 * o0 - z0 * o2
                    zo2 = z0 * o1 - z1 * o0
                    gval = (z0 * x0 + z1 * x1 + z2 * x2) - (
                        nrm[0] * zo0 + nrm[1] * zo1 + nrm[2] * zo2
                    )
                    J_out[k, 7 * a + j] += m * gval
    return count


# ---------------------------------------------------------------------------------------
# The QP's cost, rows and bounds
# ---------------------------------------------------------------------------------------


@_njit
def sigma_min_and_gradient(J, sigma, grad):
    """qp.sigma_min_and_gradient for J (n, 6, 7) into sigma (n,), grad (n, 7)."""
    G = np.empty((6, 6))
    vv = np.empty(7)
    a = np.empty((7, 3))
    b = np.empty((7, 3))
    for n in range(J.shape[0]):
        for i in range(6):
            for j in range(i, 6):
                s = 0.0
                for k in range(7):
                    s += J[n, i, k] * J[n, j, k]
                G[i, j] = s
                G[j, i] = s
        w, V = np.linalg.eigh(G)
        sig = math.sqrt(max(w[0], 0.0))
        sigma[n] = sig
        u = V[:, 0]
        inv = 1.0 / sig if sig > 1e-12 else 0.0
        for k in range(7):
            s = 0.0
            for i in range(6):
                s += J[n, i, k] * u[i]
            vv[k] = s * inv
        uw0, uw1, uw2, uv0, uv1, uv2 = u[0], u[1], u[2], u[3], u[4], u[5]
        for k in range(7):
            z0, z1, z2 = J[n, 0, k], J[n, 1, k], J[n, 2, k]
            j0, j1, j2 = J[n, 3, k], J[n, 4, k], J[n, 5, k]
            # a = v_k (z x u_w + jv x u_v), b = -v_k (z x u_v)
            a[k, 0] = vv[k] * ((z1 * uw2 - z2 * uw1) + (j1 * uv2 - j2 * uv1))
            a[k, 1] = vv[k] * ((z2 * uw0 - z0 * uw2) + (j2 * uv0 - j0 * uv2))
            a[k, 2] = vv[k] * ((z0 * uw1 - z1 * uw0) + (j0 * uv1 - j1 * uv0))
            b[k, 0] = -vv[k] * (z1 * uv2 - z2 * uv1)
            b[k, 1] = -vv[k] * (z2 * uv0 - z0 * uv2)
            b[k, 2] = -vv[k] * (z0 * uv1 - z1 * uv0)
        after0 = after1 = after2 = 0.0  # sum of a over joints after k
        up0 = up1 = up2 = 0.0  # sum of b over joints up to k
        for k in range(7):
            up0 += b[k, 0]
            up1 += b[k, 1]
            up2 += b[k, 2]
            grad[n, k] = J[n, 3, k] * up0 + J[n, 4, k] * up1 + J[n, 5, k] * up2
        for k in range(6, -1, -1):
            grad[n, k] += J[n, 0, k] * after0 + J[n, 1, k] * after1 + J[n, 2, k] * after2
            after0 += a[k, 0]
            after1 += a[k, 1]
            after2 += a[k, 2]


@_njit
def _repulsion(p_tcp, box_R, box_t, box_h, par, out):
    """BimanualQP._repulsion: APF velocity of each TCP (2, 3) from the boxes into out."""
    eta, rho0, tcp_r = par[P_ETA_REP], par[P_RHO0], par[P_TCP_RADIUS]
    loc = np.empty(3)
    e = np.empty(3)
    g = np.empty(3)
    for a in range(2):
        v0 = v1 = v2 = 0.0
        for k in range(box_t.shape[0]):
            d0 = p_tcp[a, 0] - box_t[k, 0]
            d1 = p_tcp[a, 1] - box_t[k, 1]
            d2 = p_tcp[a, 2] - box_t[k, 2]
            o2 = 0.0
            e_max = -np.inf
            for i in range(3):
                loc[i] = box_R[k, 0, i] * d0 + box_R[k, 1, i] * d1 + box_R[k, 2, i] * d2
                e[i] = abs(loc[i]) - box_h[k, i]
                e_max = max(e_max, e[i])
                if e[i] > 0.0:
                    o2 += e[i] * e[i]
            d_out = math.sqrt(o2)
            rho = d_out + min(e_max, 0.0) - tcp_r
            if not rho < rho0:
                continue
            for i in range(3):
                sgn = 1.0 if loc[i] >= 0.0 else -1.0
                if d_out > 0.0:
                    g[i] = sgn * max(e[i], 0.0) / d_out
                else:
                    g[i] = sgn if e[i] == e_max else 0.0
            n0 = box_R[k, 0, 0] * g[0] + box_R[k, 0, 1] * g[1] + box_R[k, 0, 2] * g[2]
            n1 = box_R[k, 1, 0] * g[0] + box_R[k, 1, 1] * g[1] + box_R[k, 1, 2] * g[2]
            n2 = box_R[k, 2, 0] * g[0] + box_R[k, 2, 1] * g[1] + box_R[k, 2, 2] * g[2]
            nn = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
            r = max(rho, 1e-3)
            mag = eta * (1.0 / r - 1.0 / rho0) / (r * r) / nn
            v0 += mag * n0
            v1 += mag * n1
            v2 += mag * n2
        norm = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
        f = min(1.0, par[P_V_REP_MAX] / max(norm, 1e-300))
        out[a, 0], out[a, 1], out[a, 2] = v0 * f, v1 * f, v2 * f


@_njit
def qp_rows(
    X, X_L7Tcp, q, qdot_prev, Xd, Vd, tube, n_held, X_LR, latched, d, Jd,
    par, box_R, box_t, box_h, lim, Q, b, M, L, U, J, sigma, X_WTcp, out,
):  # fmt: skip
    """The cost (Q, b, c), rows and bounds (M, L, U) of BimanualQP.solve.

    X (2, 12, 4, 4) body frames; q (14,), qdot_prev (14,); Xd (2, 4, 4), Vd (2, 6) desired
    TCP poses and twists; tube (2, 2) radii or (2, 6) half-widths; n_held: number of arms
    holding the board; X_LR (4, 4) the latched relative TCP pose if ``latched[0]`` (set
    here on the first tick with both holding); d (K,), Jd (K, 14) the collision rows.
    par (NUM_P,): scalars (P_*); box_R, box_t, box_h the static boxes; lim (5, 14):
    buffered joint limits lo, hi, velocity limits, acceleration limits times dt, twice the
    acceleration limits. Writes Q, b, the variable entries of M, L, U (rows: 24 tube, K
    collision (with ``par[P_COLL_BRAKING]``: braking within the acceleration limits), 6
    cooperation; then the bounds), J (2, 6, 7) the TCP Jacobians, sigma (2,) and X_WTcp
    (2, 4, 4); out[0] = c (the cost's constant), out[1] = the smallest collision distance
    (inf: none below the influence distance).
    """
    dt = par[P_DT]
    k1 = par[P_K_TRACK]
    W = np.empty(6)
    W[:3] = par[P_W_ROT]
    W[3:] = 1.0
    # TCP poses and Jacobians (world frame).
    p_tcp = np.empty((2, 3))
    for a in range(2):
        _matmul44(X[a, 7], X_L7Tcp, X_WTcp[a])
        for i in range(3):
            p_tcp[a, i] = X_WTcp[a, i, 3]
        for j in range(7):
            z0, z1, z2 = X[a, j + 1, 0, 2], X[a, j + 1, 1, 2], X[a, j + 1, 2, 2]
            r0 = p_tcp[a, 0] - X[a, j + 1, 0, 3]
            r1 = p_tcp[a, 1] - X[a, j + 1, 1, 3]
            r2 = p_tcp[a, 2] - X[a, j + 1, 2, 3]
            J[a, 0, j], J[a, 1, j], J[a, 2, j] = z0, z1, z2
            J[a, 3, j] = z1 * r2 - z2 * r1
            J[a, 4, j] = z2 * r0 - z0 * r2
            J[a, 5, j] = z0 * r1 - z1 * r0
    grad = np.empty((2, 7))
    sigma_min_and_gradient(J, sigma, grad)
    # Pose error and reference twist.
    e = np.empty((2, 6))
    v_ref = np.empty((2, 6))
    Rerr = np.empty((3, 3))
    rv = np.empty(3)
    for a in range(2):
        for i in range(3):
            for j in range(3):
                Rerr[i, j] = (
                    Xd[a, i, 0] * X_WTcp[a, j, 0]
                    + Xd[a, i, 1] * X_WTcp[a, j, 1]
                    + Xd[a, i, 2] * X_WTcp[a, j, 2]
                )
        _rotvec(Rerr, rv)
        for i in range(3):
            e[a, i] = rv[i]
            e[a, 3 + i] = Xd[a, i, 3] - p_tcp[a, i]
        for blk in range(2):
            cap = par[P_V_ATT_ROT] if blk == 0 else par[P_V_ATT_POS]
            n2 = 0.0
            for i in range(3):
                att = par[P_K_ATT] * e[a, 3 * blk + i]
                n2 += att * att
            f = min(1.0, cap / max(math.sqrt(n2), 1e-300))
            for i in range(3):
                v_ref[a, 3 * blk + i] = Vd[a, 3 * blk + i] + par[P_K_ATT] * e[a, 3 * blk + i] * f
    if par[P_REPULSION] > 0.0:
        rep = np.empty((2, 3))
        _repulsion(p_tcp, box_R, box_t, box_h, par, rep)
        for a in range(2):
            for i in range(3):
                v_ref[a, 3 + i] += rep[a, i]
    # Cost: 0.5 u^T Q u + b^T u + c.
    c = 0.0
    for a in range(2):
        o = 7 * a
        for i in range(7):
            for j in range(i, 7):
                s = 0.0
                for r in range(6):
                    s += J[a, r, i] * W[r] * J[a, r, j]
                Q[o + i, o + j] = 2.0 * k1 * s
                Q[o + j, o + i] = 2.0 * k1 * s
            Q[o + i, o + i] += 2.0 * par[P_DAMPING]
            s = 0.0
            for r in range(6):
                s += J[a, r, i] * W[r] * v_ref[a, r]
            b[o + i] = -2.0 * k1 * s - par[P_K_MANIP] * grad[a, i]
        for r in range(6):
            c += v_ref[a, r] * W[r] * v_ref[a, r]
    out[0] = k1 * c
    # Tube rows (velocity units): upper rows 0-11, lower rows 12-23.
    inv_dt = 1.0 / dt
    for a in range(2):
        for i in range(6):
            r = 6 * a + i
            for j in range(7):
                M[r, 7 * a + j] = J[a, i, j]
                M[12 + r, 7 * a + j] = J[a, i, j]
            if tube.shape[1] == 2:
                half = tube[a, i // 3] * par[P_RADII]
            else:
                half = tube[a, i]
            centre = e[a, i] * inv_dt + Vd[a, i]
            width = half * inv_dt
            U[r] = centre + width
            L[12 + r] = centre - width
    # Collision rows: J_d qdot >= min(xi (d_safe - d) / dt, v_rec), and with braking
    # >= -sqrt(2 gamma a_d (d - d_safe)), a_d = sum_j |J_dj| a_max_j (floored).
    K = d.shape[0]
    braking = par[P_COLL_BRAKING] > 0.0
    for k in range(K):
        for j in range(14):
            M[24 + k, j] = Jd[k, j]
        lb = min((par[P_COLL_GAIN] / dt) * (par[P_D_SAFE] - d[k]), par[P_V_RECOVERY])
        x = d[k] - par[P_D_SAFE]
        if braking and x > 0.0:
            a_d = 0.0
            for j in range(14):
                a_d += abs(Jd[k, j]) * lim[3, j]
            a_d = max(a_d * inv_dt, COLL_DECEL_FLOOR)
            lb = max(lb, -math.sqrt(2.0 * par[P_COLL_BRAKE] * a_d * x))
        L[24 + k] = lb
    d_lo = np.inf
    for k in range(K):
        d_lo = min(d_lo, d[k])
    out[1] = d_lo if d_lo < par[P_INFLUENCE] else np.inf
    # Cooperation rows.
    rc = 24 + K
    for r in range(6):
        for j in range(14):
            M[rc + r, j] = 0.0
    if n_held == 2:
        if not latched[0]:  # X_LR = X_WTcp[0]^-1 X_WTcp[1]
            for i in range(3):
                for j in range(3):
                    X_LR[i, j] = (
                        X_WTcp[0, 0, i] * X_WTcp[1, 0, j]
                        + X_WTcp[0, 1, i] * X_WTcp[1, 1, j]
                        + X_WTcp[0, 2, i] * X_WTcp[1, 2, j]
                    )
                dp = 0.0
                for k in range(3):
                    dp += X_WTcp[0, k, i] * (X_WTcp[1, k, 3] - X_WTcp[0, k, 3])
                X_LR[i, 3] = dp
                X_LR[3, i] = 0.0
            X_LR[3, 3] = 1.0
            latched[0] = True
        Xdes = np.empty((4, 4))
        _matmul44(X_WTcp[0], X_LR, Xdes)
        for i in range(3):
            for j in range(3):
                Rerr[i, j] = (
                    Xdes[i, 0] * X_WTcp[1, j, 0]
                    + Xdes[i, 1] * X_WTcp[1, j, 1]
                    + Xdes[i, 2] * X_WTcp[1, j, 2]
                )
        _rotvec(Rerr, rv)
        r0 = X_WTcp[1, 0, 3] - X_WTcp[0, 0, 3]
        r1 = X_WTcp[1, 1, 3] - X_WTcp[0, 1, 3]
        r2 = X_WTcp[1, 2, 3] - X_WTcp[0, 2, 3]
        kc = par[P_COOP_GAIN]
        for i in range(3):
            L[rc + i] = U[rc + i] = kc * rv[i]
            L[rc + 3 + i] = U[rc + 3 + i] = kc * (Xdes[i, 3] - X_WTcp[1, i, 3])
        for j in range(7):
            for i in range(6):
                M[rc + i, j] = -J[0, i, j]
                M[rc + i, 7 + j] = J[1, i, j]
            w0, w1, w2 = J[0, 0, j], J[0, 1, j], J[0, 2, j]  # + [r]x omega_L
            M[rc + 3, j] += -r2 * w1 + r1 * w2
            M[rc + 4, j] += r2 * w0 - r0 * w2
            M[rc + 5, j] += -r1 * w0 + r0 * w1
    else:
        latched[0] = False
        for r in range(6):
            L[rc + r] = -np.inf
            U[rc + r] = np.inf
    # Bounds: velocity, acceleration, joint position damper (BimanualQP._joint_bounds).
    m = M.shape[0] - M.shape[1]
    xi_dt = par[P_JOINT_GAIN] / dt
    for j in range(14):
        v_max, a_dt = lim[2, j], lim[3, j]
        lo_va = max(-v_max, qdot_prev[j] - a_dt)
        hi_va = min(v_max, qdot_prev[j] + a_dt)
        if lo_va > hi_va:  # beyond the velocity limit: brake toward it
            edge = qdot_prev[j] - a_dt if qdot_prev[j] > 0 else qdot_prev[j] + a_dt
            lo_va = hi_va = edge
        x_lo = q[j] - lim[0, j]
        x_hi = lim[1, j] - q[j]
        # braking at a_max tick by tick stops within x: v^2 / (2 a) + v dt <= x
        room_lo = xi_dt * x_lo
        if x_lo >= 0.0:
            room_lo = min(room_lo, math.sqrt(a_dt * a_dt + lim[4, j] * x_lo) - a_dt)
        room_hi = xi_dt * x_hi
        if x_hi >= 0.0:
            room_hi = min(room_hi, math.sqrt(a_dt * a_dt + lim[4, j] * x_hi) - a_dt)
        lo = min(max(lo_va, -room_lo), hi_va)
        L[m + j] = lo
        U[m + j] = max(min(hi_va, room_hi), lo)
    # A collision row that no qdot within the bounds meets asks for the fraction gamma of
    # the largest change of its rate that they allow (BimanualQP._rows_numpy).
    if braking:
        for k in range(K):
            best = 0.0
            for j in range(14):
                g = Jd[k, j]
                best += max(g * L[m + j], g * U[m + j])
            if L[24 + k] > best:
                rate = 0.0
                for j in range(14):
                    rate += Jd[k, j] * min(max(qdot_prev[j], L[m + j]), U[m + j])
                L[24 + k] = rate + par[P_COLL_BRAKE] * (best - rate)


# ---------------------------------------------------------------------------------------
# The solver: Goldfarb-Idnani dual active set
# ---------------------------------------------------------------------------------------


@_njit
def _add_constraint(R, J, d, iq, R_norm):
    """Adds the constraint whose d = J^T n_p is given to the factorisation (Givens
    rotations zero d below iq; J's columns rotate with it). Returns (ok, iq, R_norm); not
    ok when the constraint depends on the active ones."""
    n = d.shape[0]
    for j in range(n - 1, iq, -1):
        cc = d[j - 1]
        ss = d[j]
        h = math.hypot(cc, ss)
        if h == 0.0:
            continue
        d[j] = 0.0
        ss /= h
        cc /= h
        if cc < 0.0:
            cc = -cc
            ss = -ss
            d[j - 1] = -h
        else:
            d[j - 1] = h
        xny = ss / (1.0 + cc)
        for k in range(n):
            t1 = J[k, j - 1]
            t2 = J[k, j]
            J[k, j - 1] = t1 * cc + t2 * ss
            J[k, j] = xny * (t1 + J[k, j - 1]) - t2
    iq += 1
    for i in range(iq):
        R[i, iq - 1] = d[i]
    if abs(d[iq - 1]) <= _EPS * R_norm:
        return False, iq, R_norm
    return True, iq, max(R_norm, abs(d[iq - 1]))


@_njit
def _delete_constraint(R, J, A, u, n_eq, iq, qq):
    """Removes the active constraint at position qq (>= n_eq) and restores R's triangle
    with Givens rotations (applied to J's columns). The candidate at position iq moves
    down with the rest. Returns the new iq."""
    n = J.shape[0]
    for i in range(qq, iq - 1):
        A[i] = A[i + 1]
        u[i] = u[i + 1]
        for j in range(n):
            R[j, i] = R[j, i + 1]
    A[iq - 1] = A[iq]
    u[iq - 1] = u[iq]
    A[iq] = 0
    u[iq] = 0.0
    for j in range(iq):
        R[j, iq - 1] = 0.0
    iq -= 1
    if iq == 0:
        return iq
    for j in range(qq, iq):
        cc = R[j, j]
        ss = R[j + 1, j]
        h = math.hypot(cc, ss)
        if h == 0.0:
            continue
        cc /= h
        ss /= h
        R[j + 1, j] = 0.0
        if cc < 0.0:
            R[j, j] = -h
            cc = -cc
            ss = -ss
        else:
            R[j, j] = h
        xny = ss / (1.0 + cc)
        for k in range(j + 1, iq):
            t1 = R[j, k]
            t2 = R[j + 1, k]
            R[j, k] = t1 * cc + t2 * ss
            R[j + 1, k] = xny * (t1 + R[j, k]) - t2
        for k in range(n):
            t1 = J[k, j]
            t2 = J[k, j + 1]
            J[k, j] = t1 * cc + t2 * ss
            J[k, j + 1] = xny * (J[k, j] + t1) - t2
    return iq


@_njit
def _step_direction(J, R, npv, iq, d, z, r):
    """d = J^T n, z = J[:, iq:] d[iq:] (primal step), r = R[:iq, :iq]^-1 d[:iq] (minus
    the dual step)."""
    n = J.shape[0]
    for i in range(n):
        s = 0.0
        for k in range(n):
            s += J[k, i] * npv[k]
        d[i] = s
    for k in range(n):
        s = 0.0
        for i in range(iq, n):
            s += J[k, i] * d[i]
        z[k] = s
    for i in range(iq - 1, -1, -1):
        s = d[i]
        for j in range(i + 1, iq):
            s -= R[i, j] * r[j]
        r[i] = s / R[i, i]


@_njit
def _gi(G, g0, M, L, U, x, tol, max_iter):
    """min 0.5 x^T G x + g0^T x s.t. L <= M x <= U (G positive definite) into x, by the
    dual active-set method of Goldfarb and Idnani (1983) in the form of Di Gaspero's
    eiquadprog: start from the unconstrained minimum, add the equalities, then the most
    violated inequality at a time, dropping active ones whose multiplier would change
    sign. Rows with L == U are equalities; infinite sides are skipped. A constraint is
    violated below -tol (1 + |bound|). Returns an outcome code."""
    n = G.shape[0]
    mt = M.shape[0]
    eq = np.empty(mt, np.int64)
    n_eq = 0
    irow = np.empty(2 * mt, np.int64)
    isgn = np.empty(2 * mt)
    ibnd = np.empty(2 * mt)
    n_in = 0
    for i in range(mt):
        lo, hi = L[i], U[i]
        if lo == hi:
            eq[n_eq] = i
            n_eq += 1
            continue
        if lo > -np.inf:
            irow[n_in], isgn[n_in], ibnd[n_in] = i, 1.0, lo
            n_in += 1
        if hi < np.inf:
            irow[n_in], isgn[n_in], ibnd[n_in] = i, -1.0, -hi
            n_in += 1
    # G = Lc Lc^T; J = Lc^-T (upper triangular).
    Lc = np.zeros((n, n))
    for j in range(n):
        s = G[j, j]
        for k in range(j):
            s -= Lc[j, k] * Lc[j, k]
        if not s > 0.0:
            return NOT_CONVEX
        ljj = math.sqrt(s)
        Lc[j, j] = ljj
        for i in range(j + 1, n):
            s = G[i, j]
            for k in range(j):
                s -= Lc[i, k] * Lc[j, k]
            Lc[i, j] = s / ljj
    J = np.zeros((n, n))
    for j in range(n):  # J[j, i] = (Lc^-1)[i, j]
        J[j, j] = 1.0 / Lc[j, j]
        for i in range(j + 1, n):
            s = 0.0
            for k in range(j, i):
                s -= Lc[i, k] * J[j, k]
            J[j, i] = s / Lc[i, i]
    tmp = np.empty(n)
    for i in range(n):
        s = 0.0
        for k in range(n):
            s += J[k, i] * g0[k]
        tmp[i] = s
    for k in range(n):
        s = 0.0
        for i in range(n):
            s += J[k, i] * tmp[i]
        x[k] = -s
    R = np.zeros((n, n))
    A = np.zeros(n + 1, np.int64)
    u = np.zeros(n + 1)
    d = np.empty(n)
    z = np.empty(n)
    r = np.zeros(n + 1)
    npv = np.empty(n)
    iq = 0
    R_norm = 1.0
    for e in range(n_eq):
        row = eq[e]
        for k in range(n):
            npv[k] = M[row, k]
        _step_direction(J, R, npv, iq, d, z, r)
        zz = 0.0
        zn = 0.0
        nx = 0.0
        for k in range(n):
            zz += z[k] * z[k]
            zn += z[k] * npv[k]
            nx += npv[k] * x[k]
        t2 = 0.0
        if zz > _EPS:
            t2 = (L[row] - nx) / zn
        for k in range(n):
            x[k] += t2 * z[k]
        u[iq] = t2
        for k in range(iq):
            u[k] -= t2 * r[k]
        A[iq] = -1 - e
        ok, iq, R_norm = _add_constraint(R, J, d, iq, R_norm)
        if not ok:
            return DEPENDENT
    active = np.zeros(max(n_in, 1), np.bool_)
    s = np.empty(max(n_in, 1))
    nrow = mt - n  # general rows; the last n rows of M are the identity (bounds)
    Mx = np.empty(mt)
    for _ in range(max_iter):
        # Slack of every inequality (s >= 0: satisfied); the most violated one.
        for i in range(nrow):
            acc = 0.0
            for k in range(n):
                acc += M[i, k] * x[k]
            Mx[i] = acc
        for i in range(n):
            Mx[nrow + i] = x[i]
        ip = -1
        ss = 0.0
        for p in range(n_in):
            s[p] = isgn[p] * Mx[irow[p]] - ibnd[p]
            if not active[p] and s[p] < ss and s[p] < -tol * (1.0 + abs(ibnd[p])):
                ss = s[p]
                ip = p
        if ip < 0:
            return SOLVED
        row = irow[ip]
        for k in range(n):
            npv[k] = isgn[ip] * M[row, k]
        u[iq] = 0.0
        A[iq] = ip
        while True:
            _step_direction(J, R, npv, iq, d, z, r)
            # Partial step: the largest dual step keeping the active multipliers >= 0.
            t1 = np.inf
            qq = -1
            for k in range(n_eq, iq):
                if r[k] > 0.0 and u[k] / r[k] < t1:
                    t1 = u[k] / r[k]
                    qq = k
            zz = 0.0
            zn = 0.0
            for k in range(n):
                zz += z[k] * z[k]
                zn += z[k] * npv[k]
            t2 = np.inf  # full step: the constraint becomes active
            if zz > _EPS:
                t2 = -s[ip] / zn
                if t2 < 0.0:
                    t2 = np.inf
            t = min(t1, t2)
            if t >= np.inf:
                return INFEASIBLE
            if t2 >= np.inf:  # step in the dual space only: drop the blocking constraint
                for k in range(iq):
                    u[k] -= t * r[k]
                u[iq] += t
                active[A[qq]] = False
                iq = _delete_constraint(R, J, A, u, n_eq, iq, qq)
                continue
            for k in range(n):
                x[k] += t * z[k]
            for k in range(iq):
                u[k] -= t * r[k]
            u[iq] += t
            if abs(t - t2) < _EPS:  # full step: add the constraint
                ok, iq, R_norm = _add_constraint(R, J, d, iq, R_norm)
                if not ok:
                    return DEPENDENT
                active[ip] = True
                break
            # Partial step: drop the blocking constraint, update this one's slack.
            active[A[qq]] = False
            iq = _delete_constraint(R, J, A, u, n_eq, iq, qq)
            acc = 0.0
            for k in range(n):
                acc += npv[k] * x[k]
            s[ip] = acc - ibnd[ip]
    return MAX_ITER


@_njit
def qp_solve(G, g0, c, M, L, U, x, check_tolerance, tol, max_iter, out):
    """Solves the QP (see _gi) into x and checks it against the rows and bounds: returns
    SOLVED, a failure code of the solver, NON_FINITE or CHECK_FAILED; out[0] the largest
    violation [rad/s or m/s], out[1] its row (bounds after the rows). When solved, x is
    then clipped to the bounds (the last n rows of M are the identity) and out[2] is the
    cost ``0.5 x^T G x + g0^T x + c`` there."""
    status = _gi(G, g0, M, L, U, x, tol, max_iter)
    if status != SOLVED:
        return status
    status = check(M, L, U, x, check_tolerance, out)
    if status != SOLVED:
        return status
    n = x.shape[0]
    m = M.shape[0] - n
    for i in range(n):
        x[i] = min(max(x[i], L[m + i]), U[m + i])
    f = c
    for i in range(n):
        acc = 0.5 * G[i, i] * x[i]
        for j in range(i):
            acc += G[i, j] * x[j]
        f += x[i] * (acc + g0[i])
    out[2] = f
    return SOLVED


@_njit
def bad_inputs(q, qdot_prev, Xd, Vd, tube, X_WB, has_board):
    """0 if every input of the tick is finite and the tube non-negative, 1 if an input is
    not finite, 2 if the tube is negative somewhere."""
    for a in range(2):
        for i in range(q.shape[1]):
            if not math.isfinite(q[a, i]):
                return 1
        for i in range(4):
            for j in range(4):
                if not math.isfinite(Xd[a, i, j]):
                    return 1
        for i in range(6):
            if not math.isfinite(Vd[a, i]):
                return 1
        for i in range(tube.shape[1]):
            if not math.isfinite(tube[a, i]):
                return 1
    for i in range(qdot_prev.shape[0]):
        if not math.isfinite(qdot_prev[i]):
            return 1
    if has_board:
        for i in range(4):
            for j in range(4):
                if not math.isfinite(X_WB[i, j]):
                    return 1
    for a in range(2):
        for i in range(tube.shape[1]):
            if tube[a, i] < 0.0:
                return 2
    return 0


@_njit
def check(M, L, U, x, check_tolerance, out):
    """Largest violation of L <= M x <= U (BimanualQP._check): SOLVED if within the
    tolerance, NON_FINITE or CHECK_FAILED; out[0] the violation, out[1] its row."""
    worst = -np.inf
    k_worst = 0
    n = M.shape[1]
    for i in range(M.shape[0]):
        acc = 0.0
        for k in range(n):
            acc += M[i, k] * x[k]
        if not math.isfinite(acc):
            out[0] = np.nan
            out[1] = i
            return NON_FINITE
        v = max(L[i] - acc, acc - U[i])
        if v > worst:
            worst = v
            k_worst = i
    out[0] = worst
    out[1] = k_worst
    return SOLVED if worst <= check_tolerance else CHECK_FAILED
