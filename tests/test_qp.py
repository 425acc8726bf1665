"""The local QP controller: known solutions, limits, tube, manipulability, collisions,
cooperation, failures."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydrake.math import RollPitchYaw
from scipy.spatial.transform import Rotation

from bimanual.core import kinematics as K
from bimanual.core import qp as QP
from bimanual.core.collision import WorkcellCollisionModel
from bimanual.core.panda import Q_MAX, Q_MIN
from bimanual.core.qp import BimanualQP, QPError, QPParams
from bimanual.hold import DefaultHoldGrasps
from bimanual.scenario import load_scenario

ARMS = ("left", "right")
BOTH = ("left", "right")
MODEL = WorkcellCollisionModel.from_scenario()
SCENARIO = load_scenario()
X_WB0 = SCENARIO.board.initial_pose().GetAsMatrix4()


def tcp_pose(arm, q):
    return MODEL.X_WBase[arm] @ K.forward_kinematics(q)


def world_jacobian(arm, q):
    R = MODEL.X_WBase[arm][:3, :3]
    J = K.geometric_jacobian(q)
    return np.vstack((R @ J[:3], R @ J[3:]))


def hold_configuration(X_WB=X_WB0):
    grasps = DefaultHoldGrasps(SCENARIO)
    q = []
    for arm, name in zip(ARMS, SCENARIO.arms, strict=True):
        qa, ok = K.best_ik(np.linalg.inv(MODEL.X_WBase[arm]) @ X_WB @ grasps[name].X_BG)
        assert ok
        q.append(qa)
    return q[0], q[1]


def free_qp(**kw):
    """A QP without collision rows (base poses of the workcell)."""
    return BimanualQP(QPParams(**kw), None, X_WBase=MODEL.X_WBase)


def rollout(qp, q, targets, n, *, V=None, tube=(0.5, 0.5), held=(), X_WB=None, check=None):
    """n ticks with the state following the command exactly; returns q (2, 7) and the
    results."""
    q = np.array(q, dtype=float)
    qdot = np.zeros(14)
    V = {a: np.zeros(6) for a in ARMS} if V is None else V
    results = []
    for k in range(n):
        X_des = targets(k) if callable(targets) else targets
        r = qp.solve(q[0], q[1], qdot, X_des, V, {a: tube for a in ARMS}, held, X_WB)
        assert r.ok, r.reason
        qdot = r.qdot
        q = q + qdot.reshape(2, 7) * qp.params.dt
        results.append(r)
        if check is not None:
            check(q)
    return q, results


# ---------------------------------------------------------------------------------------
# Pieces
# ---------------------------------------------------------------------------------------


def test_params_reject_bad_values():
    for kw, match in (
        ({"dt": 0.0}, "dt"),
        ({"solver": "gurobi"}, "solver"),
        ({"d_safe": 0.2, "influence_distance": 0.1}, "d_safe"),
        ({"joint_damper_gain": 0.0}, "joint_damper_gain"),
        ({"num_collision_rows": -1}, "num_collision_rows"),
        ({"k_manip": -1.0}, "k_manip"),
        ({"v_att_max": (0.1,)}, "v_att_max"),
    ):
        with pytest.raises(QPError, match=match):
            QPParams(**kw)
    with pytest.raises(QPError, match="collision model or the base poses"):
        BimanualQP(QPParams())
    with pytest.raises(QPError, match="not both"):
        BimanualQP(QPParams(), MODEL, X_WBase=MODEL.X_WBase)


def test_sigma_min_and_gradient_match_kinematics():
    rng = np.random.default_rng(1)
    q = rng.uniform(Q_MIN, Q_MAX, (20, 7))
    s0, g0 = K.min_singular_value_and_gradient(q)
    R = Rotation.random(20, random_state=2).as_matrix()
    J = K.geometric_jacobian(q)
    J = np.concatenate((R @ J[:, :3], R @ J[:, 3:]), axis=1)  # any frame
    s, g = QP.sigma_min_and_gradient(J)
    np.testing.assert_allclose(s, s0, atol=1e-12)
    np.testing.assert_allclose(g, g0, atol=1e-10)


def test_rotation_vectors_match_scipy():
    R = Rotation.random(50, random_state=3)
    half = Rotation.from_rotvec(np.array([[np.pi - 1e-7, 0, 0], [0, np.pi, 0], [0.0, 0.0, 0.0]]))
    half = Rotation.concatenate([half, Rotation.from_rotvec([[1.0, -2.0, 2.0]]) ** 1.04])
    for rot in (R, half):
        expected = rot.as_rotvec()
        got = QP.rotation_vectors(rot.as_matrix())
        for e, g, M in zip(expected, got, rot.as_matrix(), strict=True):
            same = np.allclose(g, e, atol=1e-7)
            flipped = np.linalg.norm(e) > np.pi - 1e-6 and np.allclose(g, -e, atol=1e-6)
            assert same or flipped, (e, g)
            assert np.allclose(QP._rotvec(M), g, atol=1e-7)


def test_world_jacobian_and_tcp_match_kinematics():
    qL, qR = hold_configuration()
    qp = BimanualQP(QPParams(), MODEL)
    X = {a: tcp_pose(a, q) for a, q in zip(ARMS, (qL, qR), strict=True)}
    r = qp.solve(qL, qR, np.zeros(14), X, np.zeros((2, 6)), [(0.1, 0.1)] * 2, BOTH, X_WB0)
    assert r.ok, r.reason
    for a, q in zip(ARMS, (qL, qR), strict=True):
        np.testing.assert_allclose(qp._J[ARMS.index(a)], world_jacobian(a, q), atol=1e-12)
    np.testing.assert_allclose(r.sigma_min, K.min_singular_value(np.stack((qL, qR))), atol=1e-12)


# ---------------------------------------------------------------------------------------
# Known solutions
# ---------------------------------------------------------------------------------------


def test_without_active_constraints_qdot_is_the_damped_least_squares_solution():
    """Desired pose = current pose, wide tube, no manipulability or repulsion: qdot_a
    solves (k1 J^T W J + lambda I) qdot = k1 J^T W V_desired; with lambda -> 0 it is the
    minimum-norm solution of J qdot = V_desired (checked with Clarabel: OSQP's polishing
    regularises the nearly flat null-space direction)."""
    rng = np.random.default_rng(4)
    for damping, solver in ((1e-3, "osqp"), (1e-3, "clarabel"), (1e-9, "clarabel")):
        qp = free_qp(k_manip=0.0, damping=damping, solver=solver)
        p = qp.params
        W = np.diag([p.w_rot] * 3 + [1.0] * 3)
        for _ in range(5):
            q = np.stack(hold_configuration()) + rng.normal(scale=0.2, size=(2, 7))
            V = rng.normal(size=(2, 6))
            V *= 0.05 / np.linalg.norm(V, axis=1, keepdims=True)
            expected = []
            for a in range(2):
                J = world_jacobian(ARMS[a], q[a])
                M = p.k_track * J.T @ W @ J + damping * np.eye(7)
                expected.append(np.linalg.solve(M, p.k_track * J.T @ W @ V[a]))
            expected = np.concatenate(expected)
            assert np.all(np.abs(expected) < p.v_max.max() / 2)
            X = [tcp_pose(a, q[i]) for i, a in enumerate(ARMS)]
            r = qp.solve(q[0], q[1], expected, X, V, [(1.0, 1.0)] * 2)  # accel box around it
            assert r.ok, r.reason
            np.testing.assert_allclose(r.qdot, expected, atol=1e-7 if solver == "osqp" else 2e-5)
            np.testing.assert_allclose(r.slack, 0.0, atol=1e-6)
            if damping < 1e-6:
                for a in range(2):
                    J = world_jacobian(ARMS[a], q[a])
                    qd = r.qdot[7 * a : 7 * a + 7]
                    np.testing.assert_allclose(J @ qd, V[a], atol=1e-6)
                    np.testing.assert_allclose(qd, np.linalg.pinv(J) @ V[a], atol=1e-5)


def test_solvers_agree():
    rng = np.random.default_rng(5)
    qL, qR = hold_configuration()
    osqp = BimanualQP(QPParams(solver="osqp"), MODEL)
    clarabel = BimanualQP(QPParams(solver="clarabel"), MODEL)
    for _ in range(10):
        X = {}
        for a, q in zip(ARMS, (qL, qR), strict=True):
            X[a] = tcp_pose(a, q)
            X[a][:3, 3] += rng.normal(scale=0.02, size=3)
        V = rng.normal(scale=0.05, size=(2, 6))
        qdot_prev = rng.normal(scale=0.02, size=14)
        tube = rng.uniform(0.002, 0.02, (2, 2))
        a = osqp.solve(qL, qR, qdot_prev, X, V, tube, BOTH, X_WB0)
        b = clarabel.solve(qL, qR, qdot_prev, X, V, tube, BOTH, X_WB0)
        assert a.ok and b.ok, (a.reason, b.reason)
        # OSQP's polished solution is exact; Clarabel's interior point stops near it.
        np.testing.assert_allclose(a.qdot, b.qdot, atol=1e-4)
        assert a.objective <= b.objective + 1e-9
        assert a.objective == pytest.approx(b.objective, rel=1e-6)


# ---------------------------------------------------------------------------------------
# Limits and constraints on random inputs
# ---------------------------------------------------------------------------------------

QP_RANDOM = BimanualQP(QPParams(), MODEL)
HELD_CHOICES = ((), ("left",), ("right",), BOTH)
Q_HOLD = np.stack(hold_configuration())


def random_tick(rng, near_limits, held, board):
    """Inputs of one tick: a collision-free configuration around the two-arm hold (near
    the joint limits on some joints, or not), a previous velocity the arms can act on (at
    rest near the limits, and while both hold: the grasps are rigid)."""
    p = QP_RANDOM.params
    lo, hi = Q_MIN + p.joint_margin, Q_MAX - p.joint_margin
    X_WB = X_WB0 if board else None
    for _ in range(100):  # a configuration clear of collisions by d_safe
        q = np.clip(Q_HOLD + rng.normal(scale=0.3, size=(2, 7)), lo, hi)
        if near_limits:  # within 0.05 rad of a buffered limit, on random joints
            pick = rng.random((2, 7)) < 0.5
            side = rng.random((2, 7)) < 0.5
            edge = np.where(
                side, lo + rng.uniform(0, 0.05, (2, 7)), hi - rng.uniform(0, 0.05, (2, 7))
            )
            q = np.where(pick, edge, q)
        if not MODEL.in_collision(q[0], q[1], X_WB, held, margin=p.d_safe):
            break
    qdot_prev = rng.uniform(-0.1, 0.1, 14) * np.tile(p.v_max, 2)
    if near_limits or held == BOTH:
        qdot_prev[:] = 0.0
    return q, qdot_prev


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31 - 1),
    near_limits=st.booleans(),
    held=st.sampled_from(HELD_CHOICES),
    board=st.booleans(),
)
def test_every_limit_holds_on_random_inputs(seed, near_limits, held, board):
    rng = np.random.default_rng(seed)
    qp, p = QP_RANDOM, QP_RANDOM.params
    qp.reset()
    lo, hi = Q_MIN + p.joint_margin, Q_MAX - p.joint_margin
    q, qdot_prev = random_tick(rng, near_limits, held, board)
    X_des, V = {}, rng.normal(scale=0.2, size=(2, 6))
    for i, a in enumerate(ARMS):
        X = tcp_pose(a, q[i])
        X[:3, :3] = Rotation.from_rotvec(rng.normal(scale=0.3, size=3)).as_matrix() @ X[:3, :3]
        X[:3, 3] += rng.normal(scale=0.1, size=3)
        X_des[a] = X
    tube = rng.uniform(0.0, 0.05, (2, 2))
    X_WB = X_WB0 if board else None
    r = qp.solve(q[0], q[1], qdot_prev, X_des, V, tube, held, X_WB)
    if not r.ok:
        assert r.reason and np.all(r.qdot == 0) and r.objective == np.inf
        return
    qdot = r.qdot
    tol = p.check_tolerance
    assert np.all(np.isfinite(qdot))
    assert np.all(np.abs(qdot) <= np.tile(p.v_max, 2) + 1e-12)
    assert np.all(np.abs(qdot - qdot_prev) <= np.tile(p.a_max, 2) * p.dt + 1e-12)
    if near_limits:  # from rest the damper keeps the next step inside the buffered limits
        q_next = q.reshape(-1) + qdot * p.dt
        assert np.all(q_next >= np.tile(lo, 2) - 1e-12)
        assert np.all(q_next <= np.tile(hi, 2) + 1e-12)
    # Tube, recomputed from the kinematics: |e + (V - J qdot) dt| <= half + slack per axis.
    for i, a in enumerate(ARMS):
        X = tcp_pose(a, q[i])
        e = np.r_[
            Rotation.from_matrix(X_des[a][:3, :3] @ X[:3, :3].T).as_rotvec(),
            X_des[a][:3, 3] - X[:3, 3],
        ]
        e_next = e + (V[i] - world_jacobian(a, q[i]) @ qdot[7 * i : 7 * i + 7]) * p.dt
        half = np.repeat(tube[i], 3) / np.sqrt(3)
        slack = np.repeat(r.slack[2 * i : 2 * i + 2], 3)
        assert np.all(np.abs(e_next) <= half + slack + tol * p.dt)
        assert np.all(r.slack >= 0)
    # Collision rows, recomputed.
    d, J = MODEL.distance_constraints(
        q[0], q[1], X_WB, held, influence_distance=p.influence_distance,
        num_constraints=p.num_collision_rows,
    )  # fmt: skip
    d_next = d + J @ qdot * p.dt
    step = np.minimum(p.collision_gain * (p.d_safe - d), p.collision_recovery_speed * p.dt)
    assert np.all(d_next >= d + step - tol * p.dt)
    assert np.all(d_next[d >= p.d_safe] >= p.d_safe - tol * p.dt)
    # Cooperation: the two TCP twists of one rigid body.
    if held == BOTH:
        JL, JR = world_jacobian("left", q[0]), world_jacobian("right", q[1])
        VL, VR = JL @ qdot[:7], JR @ qdot[7:]
        r_LR = tcp_pose("right", q[1])[:3, 3] - tcp_pose("left", q[0])[:3, 3]
        np.testing.assert_allclose(VR[:3], VL[:3], atol=tol)  # drift term 0 on the first tick
        np.testing.assert_allclose(VR[3:], VL[3:] + np.cross(VL[:3], r_LR), atol=tol)


def test_most_random_ticks_are_solved():
    """The random ticks above are mostly feasible (the limits test is not vacuous), and
    nearly every solution is refined to the exact one."""
    rng = np.random.default_rng(8)
    solved = refined = 0
    for k in range(60):
        held = HELD_CHOICES[k % 4]
        q, qdot_prev = random_tick(rng, k % 3 == 0, held, k % 2 == 0)
        X = {a: tcp_pose(a, q[i]) for i, a in enumerate(ARMS)}
        for a in ARMS:
            X[a][:3, 3] += rng.normal(scale=0.05, size=3)
        QP_RANDOM.reset()
        r = QP_RANDOM.solve(
            q[0], q[1], qdot_prev, X, rng.normal(scale=0.2, size=(2, 6)),
            rng.uniform(0, 0.05, (2, 2)), held, X_WB0 if k % 2 == 0 else None,
        )  # fmt: skip
        solved += r.ok
        refined += r.ok and r.refined
    assert solved >= 45 and refined >= 0.9 * solved


# ---------------------------------------------------------------------------------------
# Behaviour over a few ticks
# ---------------------------------------------------------------------------------------


def test_zero_slack_when_the_tube_is_feasible_and_slack_when_it_is_not():
    qL, qR = hold_configuration()
    qp = BimanualQP(QPParams(), MODEL)
    X = {a: tcp_pose(a, q) for a, q in zip(ARMS, (qL, qR), strict=True)}
    inside = {a: X[a].copy() for a in ARMS}
    for a in ARMS:
        inside[a][:3, 3] += [0.002, -0.001, 0.001]  # 2.4 mm, tube radius 1 cm
    tube = {a: (0.02, 0.01) for a in ARMS}
    r = qp.solve(qL, qR, np.zeros(14), inside, np.zeros((2, 6)), tube, BOTH, X_WB0)
    assert r.ok, r.reason
    np.testing.assert_allclose(r.slack, 0.0, atol=1e-9)
    # 5 cm away with a 1 mm tube: one tick cannot get there from rest.
    far = {a: X[a].copy() for a in ARMS}
    for a in ARMS:
        far[a][:3, 3] += [0.05, 0.0, 0.0]
    tube = {a: (0.02, 0.001) for a in ARMS}
    r = qp.solve(qL, qR, np.zeros(14), far, np.zeros((2, 6)), tube, BOTH, X_WB0)
    assert r.ok, r.reason
    assert r.slack[1] > 0.04 and r.slack[3] > 0.04  # position slacks, both arms
    np.testing.assert_allclose(r.slack[[0, 2]], 0.0, atol=1e-9)


def test_tracking_converges_to_a_reachable_pose():
    qL, qR = hold_configuration()
    qp = free_qp()
    goal = {a: tcp_pose(a, q) for a, q in zip(ARMS, (qL, qR), strict=True)}
    goal["left"][:3, 3] += [0.05, -0.03, 0.04]
    goal["right"][:3, :3] = (
        RollPitchYaw(0.2, 0.0, -0.1).ToRotationMatrix().matrix() @ goal["right"][:3, :3]
    )
    q, results = rollout(qp, (qL, qR), goal, 300)
    for i, a in enumerate(ARMS):
        X = tcp_pose(a, q[i])
        assert np.linalg.norm(X[:3, 3] - goal[a][:3, 3]) < 1e-3
        assert (
            np.linalg.norm(Rotation.from_matrix(X[:3, :3].T @ goal[a][:3, :3]).as_rotvec()) < 2e-3
        )
        # at rest at the goal; the joints may still drift in the null space (manipulability)
        twist = world_jacobian(a, q[i]) @ results[-1].qdot[7 * i : 7 * i + 7]
        assert np.linalg.norm(twist) < 2e-3


def test_manipulability_term_raises_the_minimum_singular_value():
    """A stretched elbow, the desired pose held still: without the term the arm stays put;
    with it, it moves in the null space of the pose and sigma_min grows."""
    q0 = np.array([0.0, 0.3, 0.0, -0.35, 0.0, 0.9, 0.8])
    qR = np.array([0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8])
    X = {"left": tcp_pose("left", q0), "right": tcp_pose("right", qR)}
    sigma0 = K.min_singular_value(q0)
    final = {}
    k_default = QPParams().k_manip
    assert k_default > 0
    for k_manip in (0.0, k_default):
        q, _ = rollout(free_qp(k_manip=k_manip), (q0, qR), X, 100, tube=(0.02, 0.005))
        final[k_manip] = K.min_singular_value(q[0])
        assert np.linalg.norm(tcp_pose("left", q[0])[:3, 3] - X["left"][:3, 3]) < 2e-3
    assert final[0.0] == pytest.approx(sigma0, abs=1e-9)
    assert final[k_default] > 1.15 * sigma0


def _above_obstacle():
    """Left arm with its TCP 0.2 m above the obstacle's top, pointing down."""
    X = np.eye(4)
    X[:3, :3] = RollPitchYaw(np.pi, 0.0, 0.0).ToRotationMatrix().matrix()
    X[:3, 3] = [0.6, 0.0, 0.32]
    qL, ok = K.best_ik(np.linalg.inv(MODEL.X_WBase["left"]) @ X)
    assert ok
    qR = np.array([0.0, -0.5, 0.0, -2.4, 0.0, 1.9, 0.8])
    return qL, qR, X


def test_collision_rows_keep_the_distance_when_driving_into_the_obstacle():
    """The left TCP is pulled into the obstacle: the collision rows stop the hand at
    d_safe; the APF repulsion (on by default) stops it earlier, softly; without collision
    rows the arm goes into the box."""
    qL, qR, X = _above_obstacle()
    goal = {"left": X.copy(), "right": tcp_pose("right", qR)}
    goal["left"][2, 3] = 0.03  # inside the obstacle
    worst = []

    def check(q):
        worst.append(MODEL.min_distances(q[0], q[1])["left_obstacle"])

    p = QPParams(eta_rep=0.0)
    rollout(BimanualQP(p, MODEL), (qL, qR), goal, 150, check=check)
    assert min(worst) >= p.d_safe - 1e-3
    assert min(worst) < p.d_safe + 0.005  # it did drive down to the obstacle
    hard = min(worst)
    worst.clear()
    rollout(BimanualQP(QPParams(), MODEL), (qL, qR), goal, 150, check=check)
    assert min(worst) > hard + 0.02
    worst.clear()
    rollout(free_qp(), (qL, qR), goal, 150, check=check)
    assert min(worst) < 0.0


def test_cooperative_constraint_keeps_the_grasps_rigid():
    """Both arms hold: desired poses that pull the TCPs apart move them as one rigid body
    (relative pose kept to 1e-4 m / rad); with one holder they drift apart."""
    qL, qR = hold_configuration()
    X0 = {a: tcp_pose(a, q) for a, q in zip(ARMS, (qL, qR), strict=True)}

    def apart(k):
        s = min(1.0, k / 50)
        X = {a: X0[a].copy() for a in ARMS}
        X["left"][:3, 3] += s * np.array([0.05, 0.03, 0.02])
        X["right"][:3, 3] += s * np.array([0.05, -0.03, 0.0])
        return X

    rel0 = np.linalg.inv(X0["left"]) @ X0["right"]
    for held, rigid in ((BOTH, True), (("left",), False)):
        q, _ = rollout(free_qp(), (qL, qR), apart, 100, held=held, tube=(0.05, 0.05))
        rel = np.linalg.inv(tcp_pose("left", q[0])) @ tcp_pose("right", q[1])
        dp = np.linalg.norm(rel[:3, 3] - rel0[:3, 3])
        dr = np.linalg.norm(Rotation.from_matrix(rel0[:3, :3].T @ rel[:3, :3]).as_rotvec())
        if rigid:
            assert dp < 1e-4 and dr < 1e-4
            # and the pair still moved toward the (average) pull
            assert tcp_pose("left", q[0])[0, 3] > X0["left"][0, 3] + 0.03
        else:
            assert dp > 0.03


# ---------------------------------------------------------------------------------------
# Failures and bad inputs
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("solver", ["osqp", "clarabel"])
def test_failure_holds_with_a_reason(solver):
    qL, qR = hold_configuration()
    qp = BimanualQP(QPParams(solver=solver), MODEL)
    X = {a: tcp_pose(a, q) for a, q in zip(ARMS, (qL, qR), strict=True)}
    tube = [(0.02, 0.01)] * 2
    bad = qL.copy()
    bad[3] = np.nan
    r = qp.solve(bad, qR, np.zeros(14), X, np.zeros((2, 6)), tube, BOTH, X_WB0)
    assert not r.ok and r.reason == "non-finite input"
    assert np.all(r.qdot == 0) and not np.isnan(r.qdot).any() and r.objective == np.inf
    # Diving at 0.5 m/s toward the obstacle 1.5 cm above d_safe: no acceleration within
    # the limits brakes in time, the QP is infeasible.
    qL, qR, X_top = _above_obstacle()
    X_near = X_top.copy()
    for _ in range(40):  # bisect the height where the hand is 2.5 cm from the box
        q_near, ok = K.best_ik(np.linalg.inv(MODEL.X_WBase["left"]) @ X_near)
        assert ok
        gap = MODEL.min_distances(q_near, qR)["left_obstacle"] - 0.025
        X_near[2, 3] -= gap
    V_down = np.array([0, 0, 0, 0, 0, -0.5])
    qdot_prev = np.r_[np.linalg.pinv(world_jacobian("left", q_near)) @ V_down, np.zeros(7)]
    X = {"left": X_near, "right": tcp_pose("right", qR)}
    r = qp.solve(q_near, qR, qdot_prev, X, np.zeros((2, 6)), tube)
    assert not r.ok and r.reason
    assert np.all(r.qdot == 0) and np.all(r.slack == 0)
    # and the next tick, from rest, works again
    r = qp.solve(q_near, qR, np.zeros(14), X, np.zeros((2, 6)), tube)
    assert r.ok, r.reason


def test_bad_inputs_raise():
    qL, qR = hold_configuration()
    qp = BimanualQP(QPParams(), MODEL)
    X = {a: tcp_pose(a, q) for a, q in zip(ARMS, (qL, qR), strict=True)}
    V, tube = np.zeros((2, 6)), [(0.02, 0.01)] * 2
    with pytest.raises(QPError, match="q_left"):
        qp.solve(qL[:6], qR, np.zeros(14), X, V, tube)
    with pytest.raises(QPError, match="qdot_prev"):
        qp.solve(qL, qR, np.zeros(7), X, V, tube)
    with pytest.raises(QPError, match="X_WTcp_desired"):
        qp.solve(qL, qR, np.zeros(14), {"left": X["left"]}, V, tube)
    with pytest.raises(QPError, match="tube"):
        qp.solve(qL, qR, np.zeros(14), X, V, [(0.1, 0.1, 0.1)] * 2)
    with pytest.raises(QPError, match="unknown arm"):
        qp.solve(qL, qR, np.zeros(14), X, V, tube, ("middle",))
    # six per-axis half-widths are accepted, as the ProMP gives them
    assert qp.solve(qL, qR, np.zeros(14), X, V, np.full((2, 6), 0.01), BOTH, X_WB0).ok


def test_repulsion_matches_khatib_field():
    """The APF term against an independent evaluation with the collision module's
    sphere-box distance (outside and inside the obstacle)."""
    from bimanual.core.collision import sphere_box_signed_distance

    qp = BimanualQP(QPParams(), MODEL)
    p = qp.params
    box = next(b for b in MODEL.boxes if b.name == "obstacle")
    for p_tcp in ([0.6, 0.0, 0.25], [0.72, 0.05, 0.2], [0.6, 0.02, 0.1], [0.3, 0.0, 0.6]):
        P = np.array([p_tcp, [0.3, -0.3, 0.7]])
        v = qp._repulsion(P)
        expected = np.zeros((2, 3))
        for i in range(2):
            for b in MODEL.boxes:
                rho, n = sphere_box_signed_distance(P[i], p.tcp_radius, b.X_WBox, b.size)
                if rho < p.rho0_rep:
                    r = max(float(rho), 1e-3)
                    expected[i] += p.eta_rep * (1 / r - 1 / p.rho0_rep) / r**2 * n
            norm = np.linalg.norm(expected[i])
            if norm > p.v_rep_max:
                expected[i] *= p.v_rep_max / norm
        np.testing.assert_allclose(v, expected, atol=1e-12)
    assert box.signed_distance(np.array([0.6, 0.02, 0.1])) < 0  # one point was inside
