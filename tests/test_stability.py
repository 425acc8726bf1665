"""bimanual.core.stability: known holds, certificates that satisfy the physics, and the
solver routes cross-checked against each other."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bimanual.core import kinematics as K
from bimanual.core import stability as S
from bimanual.core.dynamics import gravity_torques
from bimanual.core.grasps import GripperModel, edge_grasp, edge_grasp_candidates
from bimanual.core.panda import Q_MAX, Q_MIN, TAU_MAX
from bimanual.core.statics import GRAVITY
from bimanual.errors import BimanualError

SIZE = (0.60, 0.40, 0.02)
MASS = 2.4
W_MIN, W_MAX = GripperModel().wrench_box()
LIMIT_TOL = 1e-9  # certificates are polished, so limits hold to round-off


def pose(p, R=None, yaw=None) -> np.ndarray:
    X = np.eye(4)
    if yaw is not None:
        c, s = np.cos(yaw), np.sin(yaw)
        X[:2, :2] = [[c, -s], [s, c]]
    if R is not None:
        X[:3, :3] = R
    X[:3, 3] = p
    return X


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    Q, R = np.linalg.qr(rng.normal(size=(3, 3)))
    Q = Q * np.sign(np.diag(R))
    return Q if np.linalg.det(Q) > 0 else -Q


X_WB_DEFAULT = pose((0.5, 0.0, 0.3), yaw=np.pi / 2)
BASES = np.array([pose((0.0, 0.35, 0.0)), pose((0.0, -0.35, 0.0))])
GRASP_LEFT = edge_grasp(SIZE, "+x", 0.0, "a")
GRASP_RIGHT = edge_grasp(SIZE, "-x", 0.0, "b")


def ik(X_WBase: np.ndarray, X_WB: np.ndarray, X_BG: np.ndarray) -> np.ndarray:
    q, ok = K.best_ik(np.linalg.inv(X_WBase) @ X_WB @ X_BG)
    assert ok, "grasp out of reach"
    return q


@pytest.fixture(scope="module")
def default_hold():
    q = np.array(
        [ik(BASES[0], X_WB_DEFAULT, GRASP_LEFT.X_BG), ik(BASES[1], X_WB_DEFAULT, GRASP_RIGHT.X_BG)]
    )
    return X_WB_DEFAULT, [GRASP_LEFT, GRASP_RIGHT], q, BASES


def assert_certificate(r, X_WB, X_BG, q, X_WBase, mass, w_h_B=None, g=GRAVITY, tol=1e-9):
    """The result's wrenches balance the board and respect every limit at r.u.

    Recomputed here from the inputs: equilibrium about the COM in the world frame,
    ``w_W`` = R_WG w_G, the torques g(q) + J^T w^Base, the box and torque limits scaled by
    u, and u = the certificate's largest utilisation."""
    X_BG = np.asarray(X_BG)
    w_h_B = np.zeros(6) if w_h_B is None else np.asarray(w_h_B)
    R_WB, c = X_WB[:3, :3], X_WB[:3, 3]
    total = np.r_[R_WB @ w_h_B[:3], R_WB @ w_h_B[3:]] + np.r_[0, 0, 0, 0, 0, -mass * g]
    for i in range(len(X_BG)):
        X_WG = X_WB @ X_BG[i]
        R = X_WG[:3, :3]
        m_W, f_W = R @ r.w_G[i, :3], R @ r.w_G[i, 3:]
        np.testing.assert_allclose(r.w_W[i], np.r_[m_W, f_W], rtol=0, atol=1e-12)
        total += np.r_[m_W + np.cross(X_WG[:3, 3] - c, f_W), f_W]
        R_BaseW = X_WBase[i][:3, :3].T
        R_BaseG = R_BaseW @ R
        tau = (
            gravity_torques(q[i], g_Base=R_BaseW @ [0, 0, -g])
            + K.geometric_jacobian(q[i]).T @ np.r_[R_BaseG @ r.w_G[i, :3], R_BaseG @ r.w_G[i, 3:]]
        )
        np.testing.assert_allclose(r.tau[i], tau, rtol=0, atol=1e-9)
        assert np.all(r.w_G[i] <= r.u * W_MAX + tol)
        assert np.all(r.w_G[i] >= r.u * W_MIN - tol)
        assert np.all(np.abs(tau) <= r.u * TAU_MAX + tol)
    assert np.max(np.abs(total)) <= 1e-9, f"equilibrium residual {total}"
    u_box = np.max(np.maximum(r.w_G / W_MAX, r.w_G / W_MIN))
    u_tau = np.max(np.abs(r.tau) / TAU_MAX)
    assert r.u_box == pytest.approx(u_box, abs=1e-12)
    assert r.u_torque == pytest.approx(u_tau, abs=1e-12)
    assert r.u == pytest.approx(max(u_box, u_tau), abs=1e-12)
    assert r.margin == pytest.approx(1.0 - r.u)
    assert r.stable == (r.u <= 1.0)


# ---------------------------------------------------------------------------------------
# Known holds
# ---------------------------------------------------------------------------------------


def _mirror_map() -> np.ndarray:
    """The reflection x_B -> -x_B swaps the two grasps; in gripper components it maps a
    wrench of gripper 1 to one of gripper 2 by diag(-Q, Q) (a moment is an axial vector),
    Q = R_BG2^T Ref R_BG1. Asserted to be a signed permutation, so the box is invariant."""
    Ref = np.diag([-1.0, 1.0, 1.0])
    Q = GRASP_RIGHT.X_BG[:3, :3].T @ Ref @ GRASP_LEFT.X_BG[:3, :3]
    np.testing.assert_allclose(np.abs(Q), np.eye(3), atol=1e-15)
    M = np.zeros((6, 6))
    M[:3, :3] = -Q
    M[3:, 3:] = Q
    return M


def test_symmetric_two_arm_hold_carries_half_the_weight_in_each_gripper(default_hold):
    """Default workcell, gravity only.

    What is asserted and why. The grasps are mirror images through the board's yz plane,
    and so is the load (the weight acts at the COM). The arms are not: the Panda's link
    COMs and the hand's 45 deg yaw are not mirror-symmetric, so with the joint torque
    limits the min-max LP may shift load to the arm with more torque reserve, and the
    certificate need not be symmetric. Hence:

    1. With both limits: the grippers' world forces sum to exactly m g upwards, with no
       net horizontal force or moment (equilibrium), and the utilisation is well inside 1.
    2. With the wrench box alone (torque limits lifted): the problem is mirror-symmetric,
       so the mirror-averaged certificate (w_1 + M w_2) / 2, M w_1' is feasible, has the
       same u (u is convex and mirror-invariant, so the average is no worse, and u is
       the minimum), and carries m g / 2 in each gripper. We compute it from the LP's
       certificate and assert all three properties.
    """
    X_WB, grasps, q, bases = default_hold
    X_BG = [gr.X_BG for gr in grasps]
    r = S.check_stability(X_WB, grasps, q, bases, MASS)
    assert_certificate(r, X_WB, X_BG, q, bases, MASS)
    assert r.stable and 0.1 < r.u < 0.9
    np.testing.assert_allclose(r.w_W[:, 3:].sum(axis=0), [0.0, 0.0, MASS * GRAVITY], atol=1e-9)
    assert np.all(r.w_W[:, 5] > 0.0)  # both grippers carry some of the weight

    box_only = S.check_stability(X_WB, grasps, q, bases, MASS, tau_max=np.full(7, 1e9))
    assert box_only.u <= r.u + 1e-12  # fewer limits, no larger utilisation
    M = _mirror_map()
    w1 = 0.5 * (box_only.w_G[0] + M @ box_only.w_G[1])
    w_sym = np.array([w1, M @ w1])
    # Equilibrium of the symmetric certificate, in the world about the COM.
    total = np.r_[0, 0, 0, 0, 0, -MASS * GRAVITY]
    f_z = []
    for X_BGi, w in zip(X_BG, w_sym, strict=True):
        X_WG = X_WB @ X_BGi
        R = X_WG[:3, :3]
        f_W = R @ w[3:]
        f_z.append(f_W[2])
        total = total + np.r_[R @ w[:3] + np.cross(X_WG[:3, 3] - X_WB[:3, 3], f_W), f_W]
    assert np.max(np.abs(total)) <= 1e-9
    np.testing.assert_allclose(f_z, [0.5 * MASS * GRAVITY] * 2, rtol=0, atol=1e-9)
    u_sym = np.max(np.maximum(w_sym / W_MAX, w_sym / W_MIN))
    assert u_sym == pytest.approx(box_only.u, abs=1e-8)


def test_level_one_arm_hold_by_a_short_edge_is_unstable(default_hold):
    """One gripper carries the full weight and the moment r x (m g) about its TCP,
    r = c - p_TCP; 23.5 N x 0.285 m = 6.7 N m about the edge against the pinch's
    1.4 N m (architecture.md): u about 4.8."""
    X_WB, grasps, q, bases = default_hold
    r = S.check_stability(X_WB, grasps[:1], q[:1], bases[:1], MASS)
    assert_certificate(r, X_WB, [grasps[0].X_BG], q[:1], bases[:1], MASS)
    weight_up = np.array([0.0, 0.0, MASS * GRAVITY])
    p_WG = (X_WB @ grasps[0].X_BG)[:3, 3]
    np.testing.assert_allclose(r.w_W[0, 3:], weight_up, atol=1e-12)
    np.testing.assert_allclose(r.w_W[0, :3], np.cross(X_WB[:3, 3] - p_WG, weight_up), atol=1e-12)
    lever = 0.5 * SIZE[0] - 0.015
    assert r.u_box == pytest.approx(MASS * GRAVITY * lever / W_MAX[0], rel=1e-12)
    assert not r.stable and r.u > 4.0
    # The same with every route (one gripper: the equalities fix the wrench).
    for solver in ("highs", "highs-block", "clarabel"):
        other = S.check_stability(X_WB, grasps[:1], q[:1], bases[:1], MASS, solver=solver)
        assert other.u == pytest.approx(r.u, rel=1e-9)


def test_one_arm_torques_equal_drake_gravity_of_arm_with_welded_board():
    """With one gripper the joint torques are unique: they must equal the torques that
    hold the Panda with the board welded to its TCP as a payload, which Drake computes
    as -CalcGravityGeneralizedForces (an independent check of the signs and frames of
    g(q) + J^T w). The base is tilted, so gravity is not along the base's -z."""
    from pydrake.math import RigidTransform
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.multibody.tree import SpatialInertia

    from bimanual.core.panda import FINGER_JOINT_NAMES, JOINT_NAMES
    from bimanual.models import PANDA_URDF_URL, ConfigureParser

    rng = np.random.default_rng(11)
    X_WBase = pose((0.1, 0.2, 0.0), R=random_rotation(rng))
    g_Base = X_WBase[:3, :3].T @ [0.0, 0.0, -GRAVITY]
    plant = MultibodyPlant(time_step=0.0)
    ConfigureParser(Parser(plant)).AddModelsFromUrl(PANDA_URDF_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("panda_link0"))
    board = plant.AddRigidBody(
        "board", plant.AddModelInstance("board"), SpatialInertia.SolidBoxWithMass(MASS, *SIZE)
    )
    grasp = edge_grasp(SIZE, "+y", 0.1, "b")
    plant.WeldFrames(
        plant.GetFrameByName("panda_hand_tcp"),
        board.body_frame(),
        RigidTransform(np.linalg.inv(grasp.X_BG)),
    )
    plant.mutable_gravity_field().set_gravity_vector(g_Base)
    plant.Finalize()
    context = plant.CreateDefaultContext()
    q_index = [plant.GetJointByName(n).position_start() for n in JOINT_NAMES]
    f_index = [plant.GetJointByName(n).position_start() for n in FINGER_JOINT_NAMES]
    for q in rng.uniform(Q_MIN, Q_MAX, (5, 7)):
        x = plant.GetPositions(context)
        x[q_index], x[f_index] = q, 0.01
        plant.SetPositions(context, x)
        tau_drake = -plant.CalcGravityGeneralizedForces(context)[q_index]
        X_WB = X_WBase @ K.forward_kinematics(q) @ np.linalg.inv(grasp.X_BG)
        r = S.check_stability(X_WB, [grasp], [q], [X_WBase], MASS)
        np.testing.assert_allclose(r.tau[0], tau_drake, rtol=0, atol=1e-9)


def test_hanging_one_arm_hold_is_stable():
    """The board hangs from its +x edge (x_B up): the COM is straight below the TCP, the
    gripper carries a pure vertical force and u is well below 1."""
    R_WB = np.column_stack([(0.0, 0.0, 1.0), (0.0, 1.0, 0.0), (-1.0, 0.0, 0.0)])
    X_WB = pose((0.45, 0.35, 0.55 - (0.5 * SIZE[0] - 0.015)), R=R_WB)
    base = BASES[0]
    q = ik(base, X_WB, GRASP_LEFT.X_BG)
    r = S.check_stability(X_WB, [GRASP_LEFT], [q], [base], MASS)
    assert_certificate(r, X_WB, [GRASP_LEFT.X_BG], [q], [base], MASS)
    np.testing.assert_allclose(r.w_W[0], [0, 0, 0, 0, 0, MASS * GRAVITY], atol=1e-12)
    assert r.stable and r.u < 0.6


def test_force_beyond_the_grippers_is_unstable(default_hold):
    """A 500 N push down at the board's centre needs 250 N per gripper along its finger
    axis, against 70 N of grip; a 20 N drilling force is fine."""
    X_WB, grasps, q, bases = default_hold
    X_BG = [gr.X_BG for gr in grasps]
    for force, stable in ((500.0, False), (20.0, True)):
        op = (np.array([0.0, 0.0, 0.01]), np.array([0.0, 0.0, -force]))
        w_h = S.operation_wrench_about_com(*op)
        for solver in ("ipm", "highs"):
            r = S.check_stability(X_WB, grasps, q, bases, MASS, op, solver=solver)
            assert_certificate(r, X_WB, X_BG, q, bases, MASS, w_h)
            assert r.stable == stable
        if not stable:
            assert r.u > 3.0


def test_operation_wrench_forms_agree(default_hold):
    X_WB, grasps, q, bases = default_hold
    point, force, torque = np.array([0.1, -0.05, 0.01]), np.array([5.0, -3.0, -40.0]), np.ones(3)
    w = S.operation_wrench_about_com(point, force, torque)
    np.testing.assert_allclose(w, np.r_[torque + np.cross(point, force), force])
    a = S.check_stability(X_WB, grasps, q, bases, MASS, (point, force, torque))
    b = S.check_stability(X_WB, grasps, q, bases, MASS, w)
    assert a.u == b.u
    np.testing.assert_array_equal(a.w_G, b.w_G)


# ---------------------------------------------------------------------------------------
# Routes against each other, batches against single checks
# ---------------------------------------------------------------------------------------


def workcell_candidates(n: int, seed: int):
    """Two-arm candidates in the default workcell: jittered board poses, a grasp on the
    arm's near half of the perimeter, best IK; a cutting or drilling load per candidate."""
    rng = np.random.default_rng(seed)
    cands = edge_grasp_candidates(SIZE, spacing=0.05)
    left = [g for g in cands if g.X_BG[0, 3] > 0.1]  # the +x half points to the left arm
    right = [g for g in cands if g.X_BG[0, 3] < -0.1]
    X_WB, X_BG, q, w_h = [], [], [], []
    while len(X_WB) < n:
        p = (0.5 + rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), 0.3 + rng.uniform(-0.05, 0.1))
        X = pose(p, yaw=np.pi / 2 + rng.uniform(-0.4, 0.4))
        gl, gr = left[rng.integers(len(left))], right[rng.integers(len(right))]
        ql, okl = K.best_ik(np.linalg.inv(BASES[0]) @ X @ gl.X_BG, K.sample_q7(8))
        qr, okr = K.best_ik(np.linalg.inv(BASES[1]) @ X @ gr.X_BG, K.sample_q7(8))
        if not (okl and okr):
            continue
        point = np.r_[rng.uniform(-0.2, 0.2), rng.uniform(-0.12, 0.12), 0.01]
        force = rng.uniform(-1, 1, 3) * np.r_[40.0, 40.0, 0.0] - np.r_[0.0, 0.0, rng.uniform(0, 40)]
        X_WB.append(X)
        X_BG.append([gl.X_BG, gr.X_BG])
        q.append([ql, qr])
        w_h.append(S.operation_wrench_about_com(point, force))
    return np.array(X_WB), np.array(X_BG), np.array(q), np.array(w_h)


@pytest.fixture(scope="module")
def candidates():
    return workcell_candidates(40, seed=7)


def test_routes_agree_and_certificates_hold(candidates):
    X_WB, X_BG, q, w_h = candidates
    results = {
        solver: S.check_stability_batch(X_WB, X_BG, q, BASES, MASS, w_h, solver=solver)
        for solver in S.SOLVERS
    }
    ref = results["highs"]
    assert 0 < np.count_nonzero(ref.stable) < len(ref)  # both outcomes occur
    for solver, r in results.items():
        assert r.solver == solver
        assert not np.any(r.fallback)
        # The IPM stops at u - u* <= 1e-9 (1 + u); Clarabel's default tolerances ~1e-8.
        rtol = {"ipm": 1e-8, "clarabel": 1e-7}.get(solver, 1e-9)
        np.testing.assert_allclose(r.u, ref.u, rtol=rtol, err_msg=solver)
        for n in range(len(r)):
            assert_certificate(r.result(n), X_WB[n], X_BG[n], q[n], BASES, MASS, w_h[n])


def test_one_block_diagonal_lp_gives_each_candidates_minimum(candidates):
    """Minimising the sum of the u's over one block-diagonal LP gives every block's own
    minimum (the blocks share nothing): the same u as the per-candidate LPs."""
    X_WB, X_BG, q, w_h = candidates
    one_lp = S.check_stability_batch(
        X_WB, X_BG, q, BASES, MASS, w_h, solver="highs-block", block_size=0
    )
    chunks = S.check_stability_batch(
        X_WB, X_BG, q, BASES, MASS, w_h, solver="highs-block", block_size=7
    )
    each = S.check_stability_batch(X_WB, X_BG, q, BASES, MASS, w_h, solver="highs")
    np.testing.assert_allclose(one_lp.u, each.u, rtol=1e-9)
    np.testing.assert_allclose(chunks.u, each.u, rtol=1e-9)


@pytest.mark.parametrize("solver", ["ipm", "highs"])
def test_batched_equals_unbatched(candidates, solver):
    X_WB, X_BG, q, w_h = candidates
    X_WB, X_BG, q, w_h = X_WB[:12], X_BG[:12], q[:12], w_h[:12]
    batch = S.check_stability_batch(X_WB, X_BG, q, BASES, MASS, w_h, solver=solver)
    for n in range(len(X_WB)):
        single = S.check_stability(X_WB[n], X_BG[n], q[n], BASES, MASS, w_h[n], solver=solver)
        assert single.u == pytest.approx(batch.u[n], rel=1e-12)
        np.testing.assert_allclose(single.w_G, batch.w_G[n], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(single.tau, batch.tau[n], rtol=1e-9, atol=1e-9)
    # One-gripper batches too, with the base poses given per candidate.
    bases = np.broadcast_to(BASES[:1], (len(X_WB), 1, 4, 4))
    one = S.check_stability_batch(X_WB, X_BG[:, :1], q[:, :1], bases, MASS, w_h, solver=solver)
    for n in range(len(X_WB)):
        single = S.check_stability(X_WB[n], X_BG[n, :1], q[n, :1], BASES[:1], MASS, w_h[n])
        assert single.u == pytest.approx(one.u[n], rel=1e-12)


def _random_case(data_seed: int, k: int, mass: float, force: float):
    """Arbitrary geometry: random board pose, grasps, arm configurations, and base poses
    (tilted) placed so that each arm's TCP is at its grasp."""
    rng = np.random.default_rng(data_seed)
    cands = edge_grasp_candidates(SIZE, spacing=0.04)
    X_WB = pose(rng.uniform(-0.5, 0.5, 3), R=random_rotation(rng))
    X_BG, q, X_WBase = [], [], []
    for _ in range(k):
        gr = cands[rng.integers(len(cands))]
        qi = rng.uniform(Q_MIN + 0.05, Q_MAX - 0.05)
        X_BG.append(gr.X_BG)
        q.append(qi)
        X_WBase.append(X_WB @ gr.X_BG @ np.linalg.inv(K.forward_kinematics(qi)))
    point = np.r_[rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2), 0.01]
    direction = rng.normal(size=3)
    w_h = S.operation_wrench_about_com(point, force * direction / np.linalg.norm(direction))
    return X_WB, np.array(X_BG), np.array(q), np.array(X_WBase), mass, w_h


@settings(
    max_examples=40,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(
    seed=st.integers(0, 2**31 - 1),
    k=st.sampled_from([1, 2]),
    mass=st.floats(0.2, 6.0),
    force=st.floats(0.0, 120.0),
)
def test_random_cases_ipm_matches_highs(seed, k, mass, force):
    X_WB, X_BG, q, X_WBase, mass, w_h = _random_case(seed, k, mass, force)
    fast = S.check_stability(X_WB, X_BG, q, X_WBase, mass, w_h, solver="ipm")
    ref = S.check_stability(X_WB, X_BG, q, X_WBase, mass, w_h, solver="highs")
    assert fast.u == pytest.approx(ref.u, rel=1e-6)
    for r in (fast, ref):
        assert_certificate(r, X_WB, X_BG, q, X_WBase, mass, w_h)


def test_ipm_fallback_to_highs(candidates, monkeypatch):
    """Candidates the IPM does not finish go to HiGHS, and are flagged."""
    X_WB, X_BG, q, w_h = candidates
    monkeypatch.setattr(S, "IPM_MAX_ITER", 3)
    r = S.check_stability_batch(X_WB[:6], X_BG[:6], q[:6], BASES, MASS, w_h[:6])
    assert np.all(r.fallback)
    ref = S.check_stability_batch(X_WB[:6], X_BG[:6], q[:6], BASES, MASS, w_h[:6], solver="highs")
    np.testing.assert_allclose(r.u, ref.u, rtol=1e-12)


def test_failed_ik_gives_infinite_utilisation(candidates):
    X_WB, X_BG, q, w_h = candidates
    q = q[:4].copy()
    q[1, 0, 3] = np.nan
    for solver in S.SOLVERS:
        r = S.check_stability_batch(X_WB[:4], X_BG[:4], q, BASES, MASS, w_h[:4], solver=solver)
        assert np.isinf(r.u[1]) and not r.stable[1]
        assert np.all(np.isnan(r.w_G[1])) and np.all(np.isnan(r.tau[1]))
        assert np.all(np.isfinite(r.u[[0, 2, 3]]))


def test_bad_input_raises():
    X = np.eye(4)
    q = np.zeros((1, 7))
    with pytest.raises(S.StabilityInputError, match="one or two grasps"):
        S.check_stability(X, [X, X, X], np.zeros((3, 7)), [X, X, X], MASS)
    with pytest.raises(BimanualError, match="board_mass"):
        S.check_stability(X, [X], q, [X], -1.0)
    with pytest.raises(S.StabilityInputError, match="unknown solver"):
        S.check_stability(X, [X], q, [X], MASS, solver="simplex")
    with pytest.raises(S.StabilityInputError, match="rigid"):
        S.check_stability(2 * X, [X], q, [X], MASS)
    with pytest.raises(S.StabilityInputError, match="operation_wrench_B"):
        S.check_stability(X, [X], q, [X], MASS, np.ones(5))
    with pytest.raises(S.StabilityInputError, match="tau_max"):
        S.check_stability(X, [X], q, [X], MASS, tau_max=np.zeros(7))
    with pytest.raises(S.StabilityInputError, match="q must"):
        S.check_stability_batch(X[None], X[None, None], np.zeros((1, 2, 7)), X[None], MASS)


@pytest.mark.parametrize(
    "size, kwargs",
    [
        ([0.0, 0.4, 0.02], {}),
        ([0.6, -0.4, 0.02], {}),
        ([0.6, 0.4, float("nan")], {}),
        ([0.6, 0.4], {}),
        (SIZE, {"spacing": 0.0}),
        (SIZE, {"spacing": float("inf")}),
        (SIZE, {"corner_margin": -0.01}),
    ],
)
def test_edge_grasp_candidates_want_a_real_board(size, kwargs):
    """A board of zero length (or a bad spacing) gave candidates."""
    from bimanual.errors import ParameterError

    with pytest.raises(ParameterError):
        edge_grasp_candidates(size, **kwargs)
