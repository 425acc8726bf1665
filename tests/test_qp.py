"""The local QP controller: known solutions, limits, tube, manipulability, collisions,
cooperation, failures."""

import numba  # noqa: F401  (a required dependency: the compiled paths are tested, not skipped)
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydrake.math import RollPitchYaw
from scipy.spatial.transform import Rotation

from bimanual.core import _kernels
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
        ({"collision_brake_fraction": 1.5}, "collision_brake_fraction"),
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


def stopping_room(p, d, J, qdot):
    """Per collision row (signed distances d, joint gradients J): the gap to d_safe left
    after the pair's closing speed c = -J qdot is braked to rest at the largest deceleration
    the joints' acceleration limits give the row, a_d = sum_j |J_j| a_max_j:
    d - d_safe - c^2 / (2 a_d) (c > 0; else d - d_safe). Negative: it cannot stop before
    d_safe."""
    c = np.maximum(-(J @ qdot), 0.0)
    a_d = np.abs(J) @ np.tile(p.a_max, 2)
    stop = np.divide(c * c, 2.0 * a_d, out=np.zeros_like(c), where=c > 0)
    return d - p.d_safe - stop


def too_fast(p, d, J, qdot_prev):
    """Rows outside d_safe whose pair closes faster at qdot_prev than it can stop before
    d_safe (stopping_room < 0): the arm arrived too fast."""
    return (d >= p.d_safe) & (stopping_room(p, d, J, qdot_prev) < 0.0)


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


@settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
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
        num_constraints=p.num_collision_rows, hold_fixed_for_free_arm=p.hold_fixed_for_free_arm,
    )  # fmt: skip
    # Each pair outside d_safe stays outside it after the tick and can still be braked to
    # rest before it (at the acceleration limits); each pair inside it separates. Or else
    # (the arm came in too fast, or cannot separate within its bounds) it closes no
    # faster than before the tick: it brakes.
    d_next = d + J @ qdot * p.dt
    closing, closing_prev = -(J @ qdot), -(J @ qdot_prev)
    brakes = closing <= closing_prev + tol
    outside = d >= p.d_safe
    safe = (d_next >= p.d_safe - tol * p.dt) & (stopping_room(p, d, J, qdot) >= -tol * p.dt)
    assert np.all(safe[outside] | brakes[outside])
    assert np.all((closing < 0.0)[~outside] | brakes[~outside])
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


def test_posture_term_moves_the_arm_along_its_self_motion_to_the_reference():
    """The desired pose held still, a posture reference of the same pose on the other end
    of a stretch of the arm's self-motion: the term moves the joints to it while the TCP
    stays (the null-space projector keeps it off the tracking task); without a reference,
    or with a non-finite one, the ticks are those without the term."""
    qL, qR = hold_configuration()
    X = {a: tcp_pose(a, q) for a, q in zip(ARMS, (qL, qR), strict=True)}
    # The same TCP pose at q7 -+ 0.4: a point of the arm's self-motion.
    X_BaseG = np.linalg.inv(MODEL.X_WBase["left"]) @ X["left"]
    sols = np.concatenate(
        [np.asarray(K.inverse_kinematics(X_BaseG, qL[6] + d, qL[0])).reshape(-1, 7)
         for d in (-0.4, 0.4)]
    )  # fmt: skip
    sols = sols[np.isfinite(sols).all(axis=1) & (sols > Q_MIN + 0.1).all(axis=1)]
    sols = sols[(sols < Q_MAX - 0.1).all(axis=1)]
    ref = sols[np.argmin(np.abs(sols - qL).max(axis=1))]
    assert 0.3 < np.abs(ref - qL).max() < 1.5
    qp = free_qp(k_manip=0.0)
    q = np.array([qL, qR])
    qdot = np.zeros(14)
    tube = {a: (0.02, 0.005) for a in ARMS}
    V = {a: np.zeros(6) for a in ARMS}
    for _ in range(700):
        r = qp.solve(q[0], q[1], qdot, X, V, tube, (), None, q_posture={"left": ref})
        assert r.ok, r.reason
        qdot = r.qdot
        q = q + qdot.reshape(2, 7) * qp.params.dt
        assert np.linalg.norm(tcp_pose("left", q[0])[:3, 3] - X["left"][:3, 3]) < 2e-3
    assert np.abs(q[0] - ref).max() < 0.02
    np.testing.assert_allclose(q[1], qR, atol=1e-6)  # no reference for the right arm
    # No reference, None per arm, or NaN: the same tick as without the argument.
    args = (qL + 0.01, qR, np.zeros(14), X, V, tube, (), None)
    base = free_qp(k_manip=0.0).solve(*args)
    for posture in (None, {"left": None, "right": None}, (np.full(7, np.nan), None)):
        r = free_qp(k_manip=0.0).solve(*args, q_posture=posture)
        np.testing.assert_allclose(r.qdot, base.qdot, rtol=0, atol=1e-12)
    with pytest.raises(QPError, match="q_posture"):
        free_qp().solve(*args, q_posture={"left": np.zeros(3)})


def test_posture_velocity_lets_the_arm_keep_up_with_a_moving_reference():
    """The TCP held still and a posture reference that moves along the arm's self-motion
    (q7 down at 0.012 rad/s, the branch nearest the last: there joints 1 and 3 turn about
    25 times as fast): with the reference's velocity (``qdot_posture``) the joints stay
    on it; without, they lag by about its speed over the posture gain."""
    qL, qR = hold_configuration()
    X = {a: tcp_pose(a, q) for a, q in zip(ARMS, (qL, qR), strict=True)}
    X_BaseG = np.linalg.inv(MODEL.X_WBase["left"]) @ X["left"]
    dt, speed, n = QPParams().dt, 0.012, 150
    refs, prev = [], qL
    for i in range(n + 1):
        sols = np.asarray(K.inverse_kinematics(X_BaseG, qL[6] - speed * dt * i, qL[0]))
        sols = sols.reshape(-1, 7)[np.isfinite(sols.reshape(-1, 7)).all(axis=1)]
        prev = sols[np.argmin(np.abs(sols - prev).max(axis=1))]
        refs.append(prev)
    refs = np.array(refs)
    assert np.abs(refs[0] - qL).max() < 1e-6
    assert np.abs(np.diff(refs, axis=0)).max() < 0.01  # one continuous branch
    assert np.abs(refs[-1] - refs[0]).max() > 0.3
    rates = np.gradient(refs, dt, axis=0)
    tube = {a: (0.02, 0.005) for a in ARMS}
    V = {a: np.zeros(6) for a in ARMS}
    lag = {}
    for feed_forward in (False, True):
        qp = free_qp(k_manip=0.0)
        q, qdot = np.array([qL, qR]), np.zeros(14)
        for i in range(n):
            v = {"left": rates[i]} if feed_forward else None
            r = qp.solve(q[0], q[1], qdot, X, V, tube, (), None, q_posture={"left": refs[i]},
                         qdot_posture=v)  # fmt: skip
            assert r.ok, r.reason
            qdot = r.qdot
            q = q + qdot.reshape(2, 7) * dt
        lag[feed_forward] = np.abs(q[0] - refs[n]).max()
    assert lag[True] < 0.05  # measured 0.023 (0.236 without)
    assert lag[False] > 0.1  # toward (its speed) / posture_gain at equilibrium
    with pytest.raises(QPError, match="qdot_posture"):
        free_qp().solve(qL, qR, np.zeros(14), X, V, tube, (), None, q_posture={"left": qL},
                        qdot_posture={"left": np.zeros(3)})  # fmt: skip


def test_posture_term_leaves_the_tcp_twist_alone():
    """On random ticks, the posture term changes qdot only along each arm's self-motion:
    the TCP twists with and without it agree to the projector's damping."""
    rng = np.random.default_rng(4)
    checked = 0
    for k in range(30):
        args = _tick_inputs(rng, k)
        ref = (args[0] + rng.normal(scale=0.3, size=7), args[1] + rng.normal(scale=0.3, size=7))
        a = free_qp(k_manip=0.0, slack_max=np.inf).solve(*args)
        b = free_qp(k_manip=0.0, slack_max=np.inf).solve(*args, q_posture=ref)
        if not (a.ok and b.ok):
            continue
        for i, arm in enumerate(ARMS):
            J = world_jacobian(arm, args[i])
            sl = slice(7 * i, 7 * i + 7)
            assert np.linalg.norm(J @ (b.qdot[sl] - a.qdot[sl])) < 5e-3 * max(
                1.0, np.linalg.norm(b.qdot[sl] - a.qdot[sl])
            )
        checked += 1
    assert checked >= 15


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


def test_collision_braking_slows_a_fast_approach_in_time():
    """The left hand is driven at 0.5 m/s (feed-forward and desired pose) into the
    obstacle from 8.5 cm above it. With collision_braking (the default) the rows slow it
    down from where the acceleration limits can still brake it, and it stops at d_safe
    with every tick solved; with the damper alone the arm arrives too fast and a tick is
    infeasible."""
    qL, qR, X_top = _above_obstacle()
    X0 = X_top.copy()
    for _ in range(40):  # bisect the height where the hand is 9 cm from the box
        q0, ok = K.best_ik(np.linalg.inv(MODEL.X_WBase["left"]) @ X0)
        assert ok
        X0[2, 3] -= MODEL.min_distances(q0, qR)["left_obstacle"] - 0.09
    V = {"left": np.array([0, 0, 0, 0, 0, -0.5]), "right": np.zeros(6)}
    qdot0 = np.r_[np.linalg.pinv(world_jacobian("left", q0)) @ V["left"], np.zeros(7)]
    for braking in (True, False):
        qp = BimanualQP(QPParams(eta_rep=0.0, collision_braking=braking), MODEL)
        p = qp.params
        q, qdot, gaps, failed = np.array([q0, qR]), qdot0, [], 0
        for k in range(60):
            X = {"left": X0.copy(), "right": tcp_pose("right", qR)}
            X["left"][2, 3] -= 0.5 * p.dt * (k + 1)
            r = qp.solve(q[0], q[1], qdot, X, V, [(0.5, 0.5)] * 2)
            failed += not r.ok
            qdot = r.qdot
            q = q + qdot.reshape(2, 7) * p.dt
            gaps.append(MODEL.min_distances(q[0], q[1])["left_obstacle"])
        if braking:
            assert failed == 0
            assert min(gaps) >= p.d_safe - 1e-4 and gaps[-1] < p.d_safe + 1e-3
        else:
            assert failed > 0


@pytest.mark.parametrize("joint", range(7))
def test_a_joint_driven_at_full_speed_into_its_limit_stops_before_it(joint):
    """The left TCP's desired pose runs away (3 rad/s) along a motion of one joint that
    ends 0.6 rad beyond its buffered limit (each side in turn), the state following the
    command. At every tick the commanded velocity is one the arm can brake to rest before
    the buffered limit at its acceleration limit (v^2 / (2 a_max) <= distance), the joint
    never passes it, and it gets there at speed and stops on it. Before: the damper's
    braking bound was the continuous sqrt(2 a_max x), which overshoots by the step taken
    before the braking (up to 6.5 mrad here)."""
    qL, qR = hold_configuration()
    p = QPParams()
    a_max = p.a_max[joint]
    for side in (1.0, -1.0):
        limit = Q_MAX[joint] - p.joint_margin if side > 0 else Q_MIN[joint] + p.joint_margin
        q0 = qL.copy()
        q0[joint] = limit - side * 0.6

        def goal(k, q0=q0, side=side):
            q = q0.copy()
            q[joint] += side * min(0.03 * k, 1.2)
            return {"left": tcp_pose("left", q), "right": tcp_pose("right", qR)}

        distance = []

        def record(q, limit=limit, side=side, distance=distance):
            distance.append(side * (limit - q[0, joint]))

        _, results = rollout(free_qp(), (q0, qR), goal, 150, check=record)
        speed = np.array([side * r.qdot[joint] for r in results])  # toward the limit
        x = np.r_[0.6, distance[:-1]]  # the distance when each command was given
        assert np.all(np.asarray(distance) >= -1e-12)
        assert np.all(np.maximum(speed, 0.0) ** 2 / (2.0 * a_max) <= x + 1e-12)
        assert speed.max() > 0.8 and distance[-1] < 1e-3  # not vacuous: it came in fast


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


def test_free_arm_reaching_for_a_board_held_by_one_arm_leaves_the_holder_still():
    """The left arm holds the board still; the right hand, 6 cm back from its grasp,
    is pulled to it, into the board's clearance. With the board fixed in the free arm's
    rows (the default) the collision rows stop the right hand alone at d_safe and the
    holder does not move; with the board's true gradient the QP also moves the lone
    holder, and the board with it, away from the approaching hand."""
    qL0, qR_grasp = hold_configuration()
    X_grasp = tcp_pose("right", qR_grasp)
    X_back = X_grasp.copy()
    X_back[:3, 3] -= 0.06 * X_grasp[:3, 2]  # back along the approach axis
    qR0, ok = K.best_ik(np.linalg.inv(MODEL.X_WBase["right"]) @ X_back)
    assert ok
    X_TcpB = np.linalg.inv(tcp_pose("left", qL0)) @ X_WB0  # the board in the left grasp
    goal = {"left": tcp_pose("left", qL0), "right": X_grasp}
    moved = {}
    for fixed in (True, False):
        # No manipulability term or repulsion: the holder's own reference keeps it at rest.
        p = QPParams(k_manip=0.0, eta_rep=0.0, hold_fixed_for_free_arm=fixed)
        qp = BimanualQP(p, MODEL)
        q, qdot = np.array([qL0, qR0]), np.zeros(14)
        qdot_holder, d_min = 0.0, np.inf
        for _ in range(100):
            X_WB = tcp_pose("left", q[0]) @ X_TcpB
            r = qp.solve(q[0], q[1], qdot, goal, np.zeros((2, 6)), [(0.5, 0.5)] * 2, "left", X_WB)
            assert r.ok, r.reason
            qdot = r.qdot
            q = q + qdot.reshape(2, 7) * p.dt
            qdot_holder = max(qdot_holder, np.abs(qdot[:7]).max())
            d_min = min(d_min, r.min_distance)
        d, _, labels = MODEL.distance_constraints(
            q[0], q[1], tcp_pose("left", q[0]) @ X_TcpB, "left", num_constraints=2,
            return_labels=True,
        )  # fmt: skip
        assert all(lab.startswith("right:") and lab.endswith("finger|board") for lab in labels)
        assert d_min == pytest.approx(p.d_safe, abs=5e-4)  # the rows were binding
        moved[fixed] = np.linalg.norm(tcp_pose("left", q[0])[:3, 3] - goal["left"][:3, 3])
        if fixed:
            assert qdot_holder < 1e-12 and moved[fixed] < 1e-12
            assert d.min() >= p.d_safe - 1e-4  # the free arm alone kept the clearance
        else:
            assert qdot_holder > 1e-2
    assert moved[False] > 0.005


# ---------------------------------------------------------------------------------------
# Failures and bad inputs
# ---------------------------------------------------------------------------------------


def _diving_tick():
    """The left hand diving at 0.5 m/s toward the obstacle, 2.5 cm from it: (q_left,
    q_right, qdot_prev, desired poses)."""
    qL, qR, X_top = _above_obstacle()
    X_near = X_top.copy()
    for _ in range(40):  # bisect the height where the hand is 2.5 cm from the box
        q_near, ok = K.best_ik(np.linalg.inv(MODEL.X_WBase["left"]) @ X_near)
        assert ok
        gap = MODEL.min_distances(q_near, qR)["left_obstacle"] - 0.025
        X_near[2, 3] -= gap
    V_down = np.array([0, 0, 0, 0, 0, -0.5])
    qdot_prev = np.r_[np.linalg.pinv(world_jacobian("left", q_near)) @ V_down, np.zeros(7)]
    return q_near, qR, qdot_prev, {"left": X_near, "right": tcp_pose("right", qR)}


@pytest.mark.parametrize("solver", ["active_set", "osqp", "clarabel"])
def test_failure_holds_with_a_reason(solver):
    qL, qR = hold_configuration()
    qp = BimanualQP(QPParams(solver=solver, collision_braking=False), MODEL)
    X = {a: tcp_pose(a, q) for a, q in zip(ARMS, (qL, qR), strict=True)}
    tube = [(0.02, 0.01)] * 2
    bad = qL.copy()
    bad[3] = np.nan
    r = qp.solve(bad, qR, np.zeros(14), X, np.zeros((2, 6)), tube, BOTH, X_WB0)
    assert not r.ok and r.reason == "non-finite input"
    assert np.all(r.qdot == 0) and not np.isnan(r.qdot).any() and r.objective == np.inf
    # Diving at 0.5 m/s toward the obstacle 1.5 cm above d_safe: no acceleration within
    # the limits brakes to the damper's rate, the QP is infeasible (the collision rows
    # as the damper gives them).
    q_near, qR, qdot_prev, X = _diving_tick()
    r = qp.solve(q_near, qR, qdot_prev, X, np.zeros((2, 6)), tube)
    assert not r.ok and r.reason
    if solver == "active_set":  # the solver's finding, then its fallback's
        assert r.reason.startswith("active set: infeasible; osqp: ")
    assert np.all(r.qdot == 0) and np.all(r.slack == 0)
    # and the next tick, from rest, works again
    r = qp.solve(q_near, qR, np.zeros(14), X, np.zeros((2, 6)), tube)
    assert r.ok, r.reason


def test_collision_rows_out_of_reach_brake_instead_of_failing():
    """The diving tick of the failure test with the default collision_braking: the pairs
    closing faster than they can stop before d_safe cannot meet their rows within the
    joint bounds, and the tick is solved exactly all the same. With the desired pose still
    diving at 0.5 m/s (the tracking pulls the hand on down), the rows alone brake it: each
    tick the closing speed of every such pair falls by at least gamma = 0.5 of what the
    acceleration limits can take off it in a tick (sum_j |J_j| a_max_j dt). Held at the
    pose of the first tick instead, the hand stops short of the obstacle and backs out
    past d_safe."""
    q_near, qR, qdot_prev, X_near = _diving_tick()
    tube = [(0.02, 0.01)] * 2
    qp = BimanualQP(QPParams(), MODEL)
    p = qp.params

    def rows(q):
        return MODEL.distance_constraints(
            *q, influence_distance=p.influence_distance, num_constraints=p.num_collision_rows
        )

    d, J = rows((q_near, qR))
    assert too_fast(p, d, J, qdot_prev).sum() >= 2  # several: each at its best would conflict
    V_dive = np.array([[0, 0, 0, 0, 0, -0.5], np.zeros(6)])
    q, qdot, braked = np.array([q_near, qR]), qdot_prev, 0
    for k in range(4):
        X = {a: X_near[a].copy() for a in ARMS}
        X["left"][2, 3] -= 0.5 * p.dt * k
        r = qp.solve(q[0], q[1], qdot, X, V_dive, tube)
        assert r.ok and r.refined, r.reason
        d, J = rows(q)
        fast = too_fast(p, d, J, qdot)
        most = np.abs(J) @ np.tile(p.a_max, 2) * p.dt  # [m/s] per tick
        assert np.all((J @ (r.qdot - qdot))[fast] >= 0.5 * most[fast] - 1e-9)
        braked += int(fast.sum())
        qdot = r.qdot
        q = q + qdot.reshape(2, 7) * p.dt
    assert braked >= 8
    qp.reset()
    q, qdot, gaps = np.array([q_near, qR]), qdot_prev, []
    V = np.zeros((2, 6))
    for _ in range(50):
        r = qp.solve(q[0], q[1], qdot, X_near, V, tube)
        assert r.ok, r.reason
        qdot = r.qdot
        q = q + qdot.reshape(2, 7) * p.dt
        gaps.append(MODEL.min_distances(q[0], q[1])["left_obstacle"])
    assert min(gaps) > 0.0 and gaps[-1] > p.d_safe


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


# ---------------------------------------------------------------------------------------
# The compiled tick against the numpy one, and the active-set solver
# ---------------------------------------------------------------------------------------


def test_numba_is_installed_and_the_kernels_are_compiled():
    """numba is a required dependency: the compiled tick is the default one."""
    assert _kernels.AVAILABLE
    qp = BimanualQP(QPParams(), MODEL)
    assert qp._compiled and qp._active_set and qp._tracker.compiled


# Collision rows enough for every pair below the influence distance: the comparisons of
# two implementations then see the same set of rows (in the trackers' defined order, by
# body pair). With fewer rows, which of two rows whose distances tie to rounding at the
# cut is kept depends on the last bits of floating point, which differ between machines.
ALL_ROWS = 64


def _assert_no_cut(qp):
    """The compiled tick's rows below the influence distance fill fewer than all rows."""
    if qp._tracker is not None and qp._tracker.compiled:
        below = int((qp._tracker._d < qp.params.influence_distance).sum())
        assert below < qp.params.num_collision_rows


def _tick_inputs(rng, k):
    """Random tick inputs (random_tick), with per-axis tubes on some ticks and desired
    rotations near a half turn on others (the rotation vector's other branch)."""
    held = HELD_CHOICES[k % 4]
    board = k % 3 != 0
    q, qdot_prev = random_tick(rng, k % 5 == 0, held, board)
    X = {a: tcp_pose(a, q[i]) for i, a in enumerate(ARMS)}
    for a in ARMS:
        X[a][:3, 3] += rng.normal(scale=0.05, size=3)
        angle = np.pi - 1e-3 if k % 7 == 0 else rng.normal(scale=0.3)
        axis = rng.normal(size=3)
        R = Rotation.from_rotvec(angle * axis / np.linalg.norm(axis)).as_matrix()
        X[a][:3, :3] = R @ X[a][:3, :3]
    tube = rng.uniform(0.0, 0.05, (2, 6) if k % 2 else (2, 2))
    V = rng.normal(scale=0.2, size=(2, 6))
    return (q[0], q[1], qdot_prev, X, V, tube, held, X_WB0 if board else None)


@pytest.mark.parametrize("with_model, fixed", [(True, True), (True, False), (False, True)])
def test_compiled_rows_equal_numpy_rows(with_model, fixed):
    """The compiled kernels build the numpy path's program (cost, rows, bounds), sigma_min
    and TCP Jacobians to rounding, tick after tick (the cooperative latch included), and
    both solve it to the same qdot; with the board fixed in the free arm's rows or not
    (one-arm holds with the free hand at its grasp, near the board, give such rows)."""
    rng = np.random.default_rng(30)

    def make(**kw):
        if not with_model:
            return free_qp(**kw)
        return BimanualQP(
            QPParams(hold_fixed_for_free_arm=fixed, num_collision_rows=ALL_ROWS, **kw), MODEL
        )

    fast, slow = make(compiled=True), make(compiled=False)
    assert fast._compiled and not slow._compiled
    solved = free_board_rows = 0
    for k in range(48):
        if k % 6 == 0:  # a new latch now and then; in between the latched pose is kept
            fast.reset()
            slow.reset()
        args = _tick_inputs(rng, k)
        a, b = fast.solve(*args), slow.solve(*args)
        held = fast._held(args[6])
        if with_model and len(held) == 1 and args[7] is not None:
            free = "right" if held == ("left",) else "left"
            cols = slice(0, 7) if held == ("left",) else slice(7, 14)
            _, J, labels = MODEL.distance_constraints(
                *args[:2], args[7], held, num_constraints=fast.params.num_collision_rows,
                return_labels=True, hold_fixed_for_free_arm=fixed,
            )  # fmt: skip
            for k_row, lab in enumerate(labels):
                if lab.startswith(f"{free}:") and lab.endswith("|board"):
                    free_board_rows += 1
                    assert np.all(J[k_row, cols] == 0) == fixed
                    rows = fast._M[fast._row_coll, :14]  # the row is the QP's (in any order)
                    assert np.abs(rows - J[k_row]).max(axis=1).min() < 1e-9, lab
        _assert_no_cut(fast)
        for name in ("_Q", "_b", "_L", "_U"):
            x, y = getattr(fast, name), getattr(slow, name)
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12, err_msg=name)
        np.testing.assert_allclose(fast._M, slow._M, rtol=0, atol=1e-12)
        np.testing.assert_allclose(fast._J, slow._J, rtol=0, atol=1e-14)
        if fast.X_TcpLTcpR is None:
            assert slow.X_TcpLTcpR is None
        else:
            np.testing.assert_allclose(fast.X_TcpLTcpR, slow.X_TcpLTcpR, atol=1e-14)
        assert a.ok == b.ok, (a.reason, b.reason)
        if a.ok:
            solved += 1
            np.testing.assert_allclose(a.sigma_min, b.sigma_min, rtol=0, atol=1e-13)
            assert a.min_distance == pytest.approx(b.min_distance, abs=1e-14)
            np.testing.assert_allclose(a.qdot, b.qdot, rtol=0, atol=1e-9)
            assert a.objective == pytest.approx(b.objective, rel=1e-10, abs=1e-12)
    assert solved >= 36
    assert free_board_rows >= 10 or not with_model


def test_active_set_solver_matches_refined_osqp():
    """On random ticks the active-set solution is OSQP's refined one (to the latter's
    regularisation, which lets it violate rows by up to ~1e-8), and it satisfies the KKT
    conditions to 1e-9 (every row and bound to rounding)."""
    rng = np.random.default_rng(31)
    exact = BimanualQP(QPParams(), MODEL)
    osqp = BimanualQP(QPParams(solver="osqp"), MODEL)
    compared = 0
    for k in range(60):
        exact.reset()
        osqp.reset()
        args = _tick_inputs(rng, k)
        a, b = exact.solve(*args), osqp.solve(*args)
        if not (a.ok and b.ok and b.refined):
            continue
        compared += 1
        assert a.refined
        np.testing.assert_allclose(a.qdot, b.qdot, rtol=0, atol=1e-7)
        np.testing.assert_allclose(a.slack, b.slack, rtol=0, atol=1e-9)
        assert a.objective == pytest.approx(b.objective, rel=1e-9, abs=1e-12)
        u = np.r_[a.qdot, a.slack / exact.params.dt]
        r = exact._M @ u
        assert np.all(r >= exact._L - 1e-12) and np.all(r <= exact._U + 1e-12)
        assert _kkt_optimal(exact._Q, exact._b, exact._M, exact._L, exact._U, u, tol=1e-9)
    assert compared >= 40


def _kkt_optimal(G, g, M, L, U, x, tol=1e-8):
    """Whether x is the minimiser of 0.5 x'Gx + g'x on L <= Mx <= U: feasible, and the
    gradient is a combination of the active rows' normals with multipliers of the right
    signs (least squares; an independent check of the KKT conditions)."""
    r = M @ x
    if np.any(r < L - tol) or np.any(r > U + tol):
        return False
    lo = np.flatnonzero(np.abs(r - L) <= tol)
    hi = np.flatnonzero(np.abs(r - U) <= tol)
    C = np.concatenate((M[lo], M[hi]))
    grad = G @ x + g
    if len(C) == 0:
        return np.abs(grad).max() < tol
    y, *_ = np.linalg.lstsq(C.T, grad, rcond=None)
    eq = np.r_[L[lo] == U[lo], L[hi] == U[hi]]
    sign_ok = np.all(y[: len(lo)][~eq[: len(lo)]] >= -tol) and np.all(
        y[len(lo) :][~eq[len(lo) :]] <= tol
    )
    return sign_ok and np.abs(C.T @ y - grad).max() < 1e-7


def test_active_set_solver_on_random_qps():
    """Random strictly convex QPs with equalities, two-sided rows and bounds: the
    solution satisfies the KKT conditions; infeasible, dependent and non-convex programs
    are reported."""
    rng = np.random.default_rng(32)
    out = np.empty(3)
    for trial in range(200):
        n, m = int(rng.integers(2, 12)), int(rng.integers(0, 15))
        B = rng.normal(size=(n, n))
        G = B @ B.T + 1e-2 * np.eye(n)
        g = rng.normal(size=n)
        A = rng.normal(size=(m, n))
        x0 = rng.normal(size=n)  # a feasible point
        r0 = A @ x0
        lo = r0 - rng.uniform(0, 1, m)
        hi = r0 + rng.uniform(0, 1, m)
        kind = rng.integers(0, 4, m)  # two-sided, lower only, upper only, equality
        lo[kind == 2] = -np.inf
        hi[kind == 1] = np.inf
        kind[np.flatnonzero(kind == 3)[n - 1 :]] = 0  # fewer equalities than variables
        lo[kind == 3] = hi[kind == 3] = r0[kind == 3]
        blo, bhi = x0 - rng.uniform(0, 2, n), x0 + rng.uniform(0, 2, n)
        if trial % 5 == 0:
            bhi[0] = np.inf
        M = np.ascontiguousarray(np.concatenate((A, np.eye(n))))
        L, U = np.r_[lo, blo], np.r_[hi, bhi]
        x = np.empty(n)
        status = _kernels.qp_solve(G, g, 0.0, M, L, U, x, 1e-9, 1e-12, 500, out)
        assert status == _kernels.SOLVED, (trial, status)
        assert _kkt_optimal(G, g, M, L, U, x), trial
        assert out[2] == pytest.approx(0.5 * x @ G @ x + g @ x, rel=1e-12, abs=1e-12)
    G, g, x = np.eye(2), np.zeros(2), np.empty(2)
    M = np.array([[1.0, 1.0], [1.0, 0.0], [0.0, 1.0]])
    infeasible = _kernels.qp_solve(  # x + y >= 3 with x, y <= 1
        G, g, 0.0, M, np.array([3.0, -1, -1]), np.array([np.inf, 1, 1]), x, 1e-9, 1e-12, 500, out
    )
    assert infeasible == _kernels.INFEASIBLE
    M2 = np.array([[1.0, 1.0], [2.0, 2.0], [1.0, 0.0], [0.0, 1.0]])  # the same equality twice
    L2, U2 = np.array([1.0, 2.0, -5, -5]), np.array([1.0, 2.0, 5, 5])
    assert _kernels.qp_solve(G, g, 0.0, M2, L2, U2, x, 1e-9, 1e-12, 500, out) == _kernels.DEPENDENT
    not_convex = np.diag([1.0, -1.0])
    status = _kernels.qp_solve(not_convex, g, 0.0, M, np.full(3, -1.0), np.full(3, 1.0), x,
                               1e-9, 1e-12, 500, out)  # fmt: skip
    assert status == _kernels.NOT_CONVEX


def test_active_set_failure_falls_back_to_osqp(monkeypatch):
    """When the active-set solver gives up, OSQP with the refinement solves the tick (the
    same solution)."""
    rng = np.random.default_rng(33)
    args = _tick_inputs(rng, 3)
    qp = BimanualQP(QPParams(), MODEL)
    r = qp.solve(*args)
    assert r.ok and r.refined
    monkeypatch.setattr(QP, "_AS_MAX_ITER", 0)
    qp.reset()
    fallback = qp.solve(*args)
    assert fallback.ok and fallback.refined
    np.testing.assert_allclose(fallback.qdot, r.qdot, atol=1e-7)
    monkeypatch.setattr(QP, "_AS_MAX_ITER", 500)
    assert qp.solve(*args).qdot == pytest.approx(r.qdot, abs=1e-14)


def test_compiled_repulsion_and_rotation_vectors():
    """The kernels' APF repulsion and rotation vectors against the numpy ones (outside and
    inside a box; rotations at every angle, near a half turn included)."""
    qp = BimanualQP(QPParams(), MODEL)
    box_R, box_t, box_h = qp._kbox
    out = np.empty((2, 3))
    rng = np.random.default_rng(34)
    for _ in range(50):
        P = rng.uniform([0.3, -0.3, 0.0], [0.9, 0.3, 0.5], (2, 3))
        _kernels._repulsion(P, box_R, box_t, box_h, qp._par, out)
        np.testing.assert_allclose(out, qp._repulsion(P), rtol=1e-12, atol=1e-15)
    R = Rotation.random(200, random_state=35).as_matrix()
    axes = rng.normal(size=(20, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    near = Rotation.from_rotvec((np.pi - rng.uniform(0, 0.1, (20, 1))) * axes).as_matrix()
    v = np.empty(3)
    for M in np.concatenate((R, near, np.eye(3)[None])):
        _kernels._rotvec(M, v)
        np.testing.assert_allclose(v, QP._rotvec(M), rtol=0, atol=1e-13)


def test_without_numba_the_numpy_path_gives_the_same_ticks(monkeypatch):
    """Without numba the default parameters build the rows in numpy and solve with OSQP
    and the refinement; the ticks equal the compiled ones (to the refinement's
    regularisation)."""
    compiled = BimanualQP(QPParams(num_collision_rows=ALL_ROWS), MODEL)
    monkeypatch.setattr(_kernels, "AVAILABLE", False)
    fallback = BimanualQP(QPParams(num_collision_rows=ALL_ROWS), MODEL)
    assert compiled._compiled and compiled._active_set and compiled._tracker.compiled
    assert not (fallback._compiled or fallback._active_set or fallback._tracker.compiled)
    rng = np.random.default_rng(36)
    for k in range(12):
        args = _tick_inputs(rng, k)
        a, b = compiled.solve(*args), fallback.solve(*args)
        _assert_no_cut(compiled)
        assert a.ok == b.ok, (a.reason, b.reason)
        if a.ok and b.refined:
            np.testing.assert_allclose(a.qdot, b.qdot, rtol=0, atol=1e-7)


def test_compiled_rows_equal_numpy_rows_when_collision_rows_are_out_of_reach():
    """Along the braking of the diving tick (pairs closing faster than they can stop
    before d_safe: their rows are out of reach within the bounds and ask for a fraction
    of what the bounds allow), the compiled and numpy programs and solutions agree."""
    q_near, qR, qdot_prev, X = _diving_tick()
    tube, V = [(0.02, 0.01)] * 2, np.zeros((2, 6))
    fast, slow = (
        BimanualQP(QPParams(compiled=c, num_collision_rows=ALL_ROWS), MODEL) for c in (True, False)
    )
    q, qdot, arrived_too_fast = np.array([q_near, qR]), qdot_prev, 0
    for _ in range(10):
        a, b = fast.solve(q[0], q[1], qdot, X, V, tube), slow.solve(q[0], q[1], qdot, X, V, tube)
        assert a.ok and b.ok, (a.reason, b.reason)
        _assert_no_cut(fast)
        for name in ("_L", "_U", "_M"):
            x, y = getattr(fast, name), getattr(slow, name)
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12, err_msg=name)
        np.testing.assert_allclose(a.qdot, b.qdot, rtol=0, atol=1e-9)
        d, J = MODEL.distance_constraints(*q, num_constraints=fast.params.num_collision_rows)
        arrived_too_fast += int(too_fast(fast.params, d, J, qdot).sum())
        qdot = a.qdot
        q = q + qdot.reshape(2, 7) * fast.params.dt
    assert arrived_too_fast >= 5  # the rows of pairs closing too fast to stop were compared
