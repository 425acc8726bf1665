"""Invariants of bimanual.core.kinematics: FK/Jacobian against Drake, derivatives against
finite differences, IK round trips and agreement with frankik, dexterity measures."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable

from bimanual.core import kinematics as K
from bimanual.core.panda import (
    D_FLANGE,
    D_HAND_TCP,
    HAND_YAW,
    JOINT_NAMES,
    Q_ELBOW_FLIP,
    Q_MAX,
    Q_MIN,
    Q_READY,
)
from bimanual.models import PANDA_URDF_URL, ConfigureParser

MARGIN = 1e-3  # [rad] kept from the joint limits when sampling


def random_q(rng: np.random.Generator, n: int, margin: float = MARGIN) -> np.ndarray:
    """Uniform configurations strictly inside the limits."""
    return rng.uniform(Q_MIN + margin, Q_MAX - margin, (n, 7))


def random_q_ik(rng: np.random.Generator, n: int, margin: float = MARGIN) -> np.ndarray:
    """Uniform configurations on the elbow branch the IK produces (q4 < Q_ELBOW_FLIP)."""
    hi = Q_MAX.copy()
    hi[3] = Q_ELBOW_FLIP
    return rng.uniform(Q_MIN + margin, hi - margin, (n, 7))


def X_FlangeTcp() -> np.ndarray:
    c, s = np.cos(HAND_YAW), np.sin(HAND_YAW)
    X = np.eye(4)
    X[:2, :2] = [[c, -s], [s, c]]
    X[2, 3] = D_HAND_TCP
    return X


def pose_error(X_a: np.ndarray, X_b: np.ndarray) -> np.ndarray:
    """Max-abs difference of two (..., 4, 4) poses (rotation entries and metres)."""
    return np.max(np.abs(X_a - X_b), axis=(-1, -2))


# ---------------------------------------------------------------------------------------
# Forward kinematics and Jacobian
# ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def drake_panda():
    plant = MultibodyPlant(time_step=0.0)
    parser = ConfigureParser(Parser(plant))
    parser.AddModelsFromUrl(PANDA_URDF_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("panda_link0"))
    plant.Finalize()
    context = plant.CreateDefaultContext()
    q_index = [plant.GetJointByName(name).position_start() for name in JOINT_NAMES]
    v_index = [plant.GetJointByName(name).velocity_start() for name in JOINT_NAMES]
    return plant, context, q_index, v_index


def test_fk_known_value_at_ready():
    X = K.forward_kinematics(Q_READY)
    np.testing.assert_allclose(X[:3, 3], [0.30689, 0.0, 0.48688], atol=1e-5)
    np.testing.assert_allclose(X[:3, 2], [0.0, 0.0, -1.0], atol=1e-12)
    np.testing.assert_allclose(X[3], [0.0, 0.0, 0.0, 1.0])


def test_link_transforms_shapes_and_frames():
    rng = np.random.default_rng(0)
    q = random_q(rng, 24).reshape(2, 3, 4, 7)
    X = K.link_transforms(q)
    assert X.shape == (2, 3, 4, 9, 4, 4)
    R = X[..., :3, :3]
    np.testing.assert_allclose(
        R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-14
    )
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-14)
    np.testing.assert_array_equal(X[..., 3, :], np.broadcast_to([0.0, 0.0, 0.0, 1.0], X.shape[:-1]))
    # Flange = L7 moved along z; TCP = flange * X_FlangeTcp.
    X_L7Flange = np.eye(4)
    X_L7Flange[2, 3] = D_FLANGE
    np.testing.assert_allclose(X[..., 7, :, :], X[..., 6, :, :] @ X_L7Flange, atol=1e-15)
    np.testing.assert_allclose(X[..., 8, :, :], X[..., 7, :, :] @ X_FlangeTcp(), atol=1e-15)
    np.testing.assert_allclose(K.forward_kinematics(q), X[..., 8, :, :])
    np.testing.assert_allclose(K.forward_kinematics(q, frame="flange"), X[..., 7, :, :])
    # One configuration alone gives the same as in a batch.
    np.testing.assert_allclose(K.link_transforms(q[1, 2, 3]), X[1, 2, 3])


def test_fk_and_jacobian_match_drake(drake_panda):
    plant, context, q_index, v_index = drake_panda
    base = plant.GetFrameByName("panda_link0")
    frames = [plant.GetFrameByName(f"panda_link{i}") for i in range(1, 9)]
    frames.append(plant.GetFrameByName("panda_hand_tcp"))
    flange = plant.GetFrameByName("panda_link8")
    rng = np.random.default_rng(1)
    qs = rng.uniform(Q_MIN, Q_MAX, (200, 7))
    X_ours = K.link_transforms(qs)
    J_ours = K.geometric_jacobian(qs)
    J_flange = K.geometric_jacobian(qs, frame="flange")
    x = plant.GetPositions(context)
    for q, X_i, J_i, J_f in zip(qs, X_ours, J_ours, J_flange, strict=True):
        x[q_index] = q
        plant.SetPositions(context, x)
        for k, frame in enumerate(frames):
            X_drake = plant.CalcRelativeTransform(context, base, frame).GetAsMatrix4()
            np.testing.assert_allclose(X_i[k], X_drake, atol=1e-9)
        tcp = frames[-1]
        for F, J_expected in ((tcp, J_i), (flange, J_f)):
            J_drake = plant.CalcJacobianSpatialVelocity(
                context, JacobianWrtVariable.kV, F, [0.0, 0.0, 0.0], base, base
            )[:, v_index]
            np.testing.assert_allclose(J_expected, J_drake, atol=1e-9)


def test_fk_matches_frankik():
    frankik = pytest.importorskip("frankik")
    rng = np.random.default_rng(2)
    qs = rng.uniform(Q_MIN, Q_MAX, (500, 7))
    X = K.forward_kinematics(qs)
    X_frankik = np.array([frankik.fk(q) for q in qs])  # frankik.fk returns the hand TCP
    assert np.max(pose_error(X, X_frankik)) < 1e-12


def _vee(S: np.ndarray) -> np.ndarray:
    """w such that [w]x is the skew-symmetric part of S (..., 3, 3)."""
    return 0.5 * np.stack(
        (S[..., 2, 1] - S[..., 1, 2], S[..., 0, 2] - S[..., 2, 0], S[..., 1, 0] - S[..., 0, 1]),
        axis=-1,
    )


def test_jacobian_matches_finite_differences():
    rng = np.random.default_rng(3)
    qs = random_q(rng, 100)
    J = K.geometric_jacobian(qs)
    h = 1e-6
    for k in range(7):
        e = np.zeros(7)
        e[k] = h
        Xp, Xm = K.forward_kinematics(qs + e), K.forward_kinematics(qs - e)
        X0 = K.forward_kinematics(qs)
        v = (Xp[:, :3, 3] - Xm[:, :3, 3]) / (2 * h)
        # dR/dq R^T = [w]x.
        dR = (Xp[:, :3, :3] - Xm[:, :3, :3]) / (2 * h)
        w = _vee(dR @ np.swapaxes(X0[:, :3, :3], -1, -2))
        np.testing.assert_allclose(J[:, :3, k], w, atol=1e-8)
        np.testing.assert_allclose(J[:, 3:, k], v, atol=1e-8)


def test_jacobian_derivative_matches_finite_differences():
    rng = np.random.default_rng(4)
    qs = random_q(rng, 50)
    dJ = K.jacobian_derivative(qs)
    assert dJ.shape == (50, 7, 6, 7)
    h = 1e-6
    for k in range(7):
        e = np.zeros(7)
        e[k] = h
        fd = (K.geometric_jacobian(qs + e) - K.geometric_jacobian(qs - e)) / (2 * h)
        np.testing.assert_allclose(dJ[:, k], fd, atol=1e-8)


def test_min_singular_value_gradient_matches_finite_differences():
    rng = np.random.default_rng(5)
    qs = random_q(rng, 300)
    sv = np.linalg.svd(K.geometric_jacobian(qs), compute_uv=False)
    qs = qs[sv[:, -2] - sv[:, -1] > 1e-2]  # away from crossings of the two smallest
    assert len(qs) > 100
    sigma, grad = K.min_singular_value_and_gradient(qs)
    np.testing.assert_allclose(sigma, K.min_singular_value(qs), atol=1e-14)
    np.testing.assert_allclose(K.min_singular_value_gradient(qs), grad)
    h = 1e-6
    fd = np.stack(
        [
            (K.min_singular_value(qs + h * e) - K.min_singular_value(qs - h * e)) / (2 * h)
            for e in np.eye(7)
        ],
        axis=-1,
    )
    np.testing.assert_allclose(grad, fd, atol=1e-7)


def test_manipulability_is_product_of_singular_values():
    rng = np.random.default_rng(6)
    qs = random_q(rng, 200)
    sv = np.linalg.svd(K.geometric_jacobian(qs), compute_uv=False)
    np.testing.assert_allclose(K.manipulability(qs), np.prod(sv, axis=-1), rtol=1e-9)
    np.testing.assert_allclose(K.min_singular_value(qs), sv[:, -1])
    assert np.all(K.min_singular_value(qs) >= 0.0)
    # At q = 0 the arm is stretched upright: a singular configuration.
    assert K.min_singular_value(np.zeros(7)) < 1e-12


def test_invalid_inputs_raise():
    with pytest.raises(ValueError):
        K.forward_kinematics(np.zeros(6))
    with pytest.raises(ValueError):
        K.forward_kinematics(np.zeros(7), frame="hand")
    with pytest.raises(ValueError):
        K.inverse_kinematics(np.eye(3), 0.0)
    with pytest.raises(ValueError):
        K.sample_q7(0)


# ---------------------------------------------------------------------------------------
# Joint limits
# ---------------------------------------------------------------------------------------


def test_joint_limit_factor():
    mid = (Q_MIN + Q_MAX) / 2
    assert K.joint_limit_factor(mid) == pytest.approx(1.0 - np.exp(-4.0), rel=1e-12)
    assert K.joint_limit_factor(mid) == pytest.approx(0.98168, abs=1e-5)
    rng = np.random.default_rng(7)
    qs = rng.uniform(Q_MIN - 0.3, Q_MAX + 0.3, (5000, 7))
    l = K.joint_limit_factor(qs)
    assert np.all((l >= 0.0) & (l <= 1.0))
    outside = np.any((qs < Q_MIN) | (qs > Q_MAX), axis=-1)
    assert np.all(l[outside] == 0.0)
    assert np.all(l[~outside] > 0.0)
    for j in range(7):
        for limit in (Q_MIN, Q_MAX):
            q = mid.copy()
            q[j] = limit[j]
            assert K.joint_limit_factor(q) == 0.0
    # Two violated joints would make the raw product positive: still 0.
    q = mid.copy()
    q[0], q[1] = Q_MAX[0] + 0.1, Q_MAX[1] + 0.1
    assert K.joint_limit_factor(q) == 0.0
    # A larger k saturates sooner.
    assert K.joint_limit_factor(Q_READY, k=4.0**10) > K.joint_limit_factor(Q_READY)
    assert K.joint_limit_factor(qs).shape == (5000,)


@pytest.mark.parametrize("k", [-1.0, 0.0, float("nan"), float("inf")])
def test_joint_limit_factor_wants_a_positive_k(k):
    """A negative k gave factors below 0, outside [0, 1]."""
    from bimanual.errors import ParameterError

    with pytest.raises(ParameterError, match="k must be a positive number"):
        K.joint_limit_factor(Q_READY, k=k)


def test_joint_limit_distance():
    mid = (Q_MIN + Q_MAX) / 2
    assert K.joint_limit_distance(mid) == pytest.approx(np.min(Q_MAX - Q_MIN) / 2)
    assert K.joint_limit_distance(Q_MIN) == 0.0
    # Q_READY: q4 = -3 pi / 4 is nearest to its lower limit -3.0718.
    assert K.joint_limit_distance(Q_READY) == pytest.approx(3.0718 - 3 * np.pi / 4)
    q = Q_READY.copy()
    q[0] = 3.0
    assert K.joint_limit_distance(q) == pytest.approx(2.8973 - 3.0)
    assert K.joint_limit_distance(np.stack([Q_READY, q])).shape == (2,)


# ---------------------------------------------------------------------------------------
# Inverse kinematics
# ---------------------------------------------------------------------------------------


def test_ik_round_trip_10000():
    rng = np.random.default_rng(8)
    qs = random_q_ik(rng, 10_000)
    X = K.forward_kinematics(qs)
    sol = K.inverse_kinematics(X, qs[:, 6])
    assert sol.shape == (10_000, 4, 7)
    found = ~np.isnan(sol[..., 0])
    # NaN rows are NaN throughout.
    assert np.array_equal(np.isnan(sol), np.broadcast_to(~found[..., None], sol.shape))
    err = pose_error(K.forward_kinematics(sol), X[:, None])
    # At least one branch reproduces every pose; every returned solution does.
    assert np.all(np.nanmin(err, axis=1) < 1e-9)
    assert np.all(err[found] < 1e-9)
    # Every returned solution is inside the limits and keeps q7.
    good = sol[found]
    assert np.all((good > Q_MIN) & (good < Q_MAX))
    np.testing.assert_array_equal(
        sol[..., 6][found], np.broadcast_to(qs[:, 6, None], found.shape)[found]
    )
    # The original configuration is among the branches.
    dist = np.nanmin(np.max(np.abs(sol - qs[:, None, :]), axis=-1), axis=1)
    assert np.all(dist < 1e-8)
    # Branch order B1C1, B1C2, B2C1, B2C2: C1/C2 share q4, q5, q6 and differ by
    # (q1 +- pi, -q2, q3 +- pi); B1/B2 differ in q6.
    for b in (0, 2):
        both = found[:, b] & found[:, b + 1]
        assert both.sum() > 1000
        c1, c2 = sol[both, b], sol[both, b + 1]
        np.testing.assert_array_equal(c1[:, 3:], c2[:, 3:])
        np.testing.assert_allclose(np.abs(c1[:, 0] - c2[:, 0]), np.pi, atol=1e-12)
        np.testing.assert_array_equal(c1[:, 1], -c2[:, 1])
        np.testing.assert_allclose(np.abs(c1[:, 2] - c2[:, 2]), np.pi, atol=1e-12)
    both = found[:, 0] & found[:, 2]
    assert np.all(sol[both, 0, 5] != sol[both, 2, 5])


def test_ik_flange_frame_matches_tcp_frame():
    rng = np.random.default_rng(9)
    qs = random_q_ik(rng, 2000)
    q7 = rng.uniform(Q_MIN[6], Q_MAX[6], 2000)
    sol_tcp = K.inverse_kinematics(K.forward_kinematics(qs), q7)
    sol_flange = K.inverse_kinematics(K.forward_kinematics(qs, frame="flange"), q7, frame="flange")
    np.testing.assert_array_equal(np.isnan(sol_tcp), np.isnan(sol_flange))
    np.testing.assert_allclose(sol_tcp, sol_flange, atol=1e-9)
    X_flange = K.forward_kinematics(sol_flange, frame="flange")
    ok = ~np.isnan(sol_flange[..., 0])
    assert np.all(
        pose_error(X_flange, K.forward_kinematics(qs, frame="flange")[:, None])[ok] < 1e-9
    )


def test_ik_broadcasting():
    rng = np.random.default_rng(10)
    X = K.forward_kinematics(random_q_ik(rng, 6)).reshape(2, 3, 4, 4)
    q7 = K.sample_q7(5)
    sol = K.inverse_kinematics(X[:, :, None], q7)
    assert sol.shape == (2, 3, 5, 4, 7)
    for a in range(2):
        for b in range(3):
            for c in range(5):
                np.testing.assert_array_equal(sol[a, b, c], K.inverse_kinematics(X[a, b], q7[c]))
    assert K.inverse_kinematics(X[0, 0], 0.1).shape == (4, 7)


def test_ik_rejects_q7_at_or_outside_limits_and_unreachable_poses():
    X = K.forward_kinematics(Q_READY)
    for q7 in (Q_MIN[6], Q_MAX[6], Q_MAX[6] + 0.1, Q_MIN[6] - 1.0):
        assert np.all(np.isnan(K.inverse_kinematics(X, q7)))
    far = X.copy()
    far[:3, 3] = [2.0, 0.0, 0.5]
    assert np.all(np.isnan(K.inverse_kinematics(far, Q_READY[6])))
    assert not np.all(np.isnan(K.inverse_kinematics(X, Q_READY[6])))


def test_ik_shoulder_singularity_uses_q1_ref():
    q = np.array([0.4, 0.0, -0.3, -2.0, 0.5, 1.8, 0.6])  # q2 = 0: V2P vertical
    X = K.forward_kinematics(q)
    sol = K.inverse_kinematics(X, q[6], q1_ref=q[0])
    found = ~np.isnan(sol[..., 0])
    assert found.any()
    assert np.all(sol[found, 0] == q[0]) and np.all(sol[found, 1] == 0.0)
    assert np.all(pose_error(K.forward_kinematics(sol[found]), X) < 1e-9)
    assert np.min(np.max(np.abs(sol[found] - q), axis=-1)) < 1e-9
    # Another q1_ref gives another (q1, q3) pair with the same pose.
    sol2 = K.inverse_kinematics(X, q[6], q1_ref=0.1)
    found2 = ~np.isnan(sol2[..., 0])
    assert np.all(sol2[found2, 0] == 0.1)
    assert np.all(pose_error(K.forward_kinematics(sol2[found2]), X) < 1e-9)


def test_ik_matches_frankik_solution_sets():
    frankik = pytest.importorskip("frankik")
    rng = np.random.default_rng(11)
    n = 2000
    qs = rng.uniform(Q_MIN, Q_MAX, (n, 7))
    q7 = rng.uniform(Q_MIN[6] + 1e-3, Q_MAX[6] - 1e-3, n)
    X_tcp = K.forward_kinematics(qs)
    ours = K.inverse_kinematics(X_tcp, q7)
    # frankik.ik_full takes the flange (panda_link8) pose, while frankik.fk gives the TCP.
    X_flange = X_tcp @ np.linalg.inv(X_FlangeTcp())
    np.testing.assert_allclose(X_flange, K.forward_kinematics(qs, frame="flange"), atol=1e-14)
    compared = with_solutions = 0
    for i in range(n):
        theirs = frankik.ik_full(X_flange[i], None, float(q7[i]))
        a = ours[i][~np.isnan(ours[i, :, 0])]
        b = theirs[~np.isnan(theirs[:, 0])]
        # frankik treats a cone |cos| > 0.999 around the vertical as the shoulder
        # singularity (q1 from q_actual, q2 = 0); we use hypot(V2P_x, V2P_y) < 1e-10.
        if np.any(np.abs(a[:, 1]) < np.arccos(0.999) + 1e-6) or np.any(b[:, 1] == 0.0):
            continue
        compared += 1
        assert len(a) == len(b), (i, a, b)
        if len(a):
            with_solutions += 1
            d = np.max(np.abs(a[:, None, :] - b[None, :, :]), axis=-1)
            assert np.max(np.min(d, axis=0)) < 1e-8 and np.max(np.min(d, axis=1)) < 1e-8
    assert compared > 0.95 * n
    assert with_solutions > n // 4


@settings(max_examples=80, deadline=None, derandomize=True, database=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=7, max_size=7))
def test_ik_round_trip_property(u):
    hi = Q_MAX.copy()
    hi[3] = Q_ELBOW_FLIP
    q = Q_MIN + MARGIN + np.asarray(u) * (hi - Q_MIN - 2 * MARGIN)
    X = K.forward_kinematics(q)
    # q1_ref = the current q1, as a controller would pass it; it matters only at the
    # shoulder singularity (q2 = 0), where only q1 + q3 is determined.
    sol = K.inverse_kinematics(X, q[6], q1_ref=q[0])
    found = ~np.isnan(sol[..., 0])
    assert found.any()
    assert np.all(pose_error(K.forward_kinematics(sol[found]), X) < 1e-9)
    assert np.all((sol[found] > Q_MIN) & (sol[found] < Q_MAX))
    assert np.min(np.max(np.abs(sol[found] - q), axis=-1)) < 1e-7


def test_sample_q7():
    q7 = K.sample_q7(32)
    assert q7.shape == (32,)
    assert np.all((q7 > Q_MIN[6]) & (q7 < Q_MAX[6]))
    np.testing.assert_allclose(np.diff(q7), (Q_MAX[6] - Q_MIN[6]) / 32)
    np.testing.assert_allclose(q7[0] - Q_MIN[6], Q_MAX[6] - q7[-1])
    assert K.sample_q7(1)[0] == pytest.approx(0.0, abs=1e-15)


def test_best_ik():
    rng = np.random.default_rng(12)
    qs = random_q_ik(rng, 300)
    X = K.forward_kinematics(qs)
    q7s = K.sample_q7(16)
    q, ok = K.best_ik(X, q7s)
    assert q.shape == (300, 7) and ok.shape == (300,)
    assert ok.mean() > 0.9
    assert np.all(pose_error(K.forward_kinematics(q[ok]), X[ok]) < 1e-9)
    assert np.all((q[ok] > Q_MIN) & (q[ok] < Q_MAX))
    assert np.all(np.isnan(q[~ok]))
    # It is the highest-scoring candidate.
    cand = K.inverse_kinematics(X[:, None], q7s).reshape(300, -1, 7)
    score = np.where(np.isnan(cand[..., 0]), -np.inf, K.ik_score(cand))
    np.testing.assert_allclose(K.ik_score(q[ok]), np.max(score, axis=-1)[ok], rtol=1e-12)
    # With q_ref and a wide tolerance it returns the candidate nearest to q_ref.
    q_near, ok_near = K.best_ik(X, q7s, q_ref=qs, tie_rtol=1.0)
    np.testing.assert_array_equal(ok_near, ok)
    dist = np.linalg.norm(cand - qs[:, None], axis=-1)
    np.testing.assert_allclose(
        np.linalg.norm(q_near[ok] - qs[ok], axis=-1), np.nanmin(dist[ok], axis=-1)
    )
    # A q_ref of shape (7,) broadcasts; unreachable poses give ok = False.
    far = X[:2].copy()
    far[:, :3, 3] = [2.0, 0.0, 0.5]
    q_far, ok_far = K.best_ik(far, q_ref=Q_READY)
    assert not ok_far.any() and np.all(np.isnan(q_far))
    q_one, ok_one = K.best_ik(K.forward_kinematics(Q_READY))
    assert ok_one and q_one.shape == (7,)


# ---------------------------------------------------------------------------------------
# Swivel angle
# ---------------------------------------------------------------------------------------


def test_swivel_angle_branches():
    rng = np.random.default_rng(13)
    qs = random_q_ik(rng, 3000)
    sol = K.inverse_kinematics(K.forward_kinematics(qs), qs[:, 6])
    psi = K.swivel_angle(sol)
    assert psi.shape == (3000, 4)
    found = ~np.isnan(sol[..., 0])
    assert np.all(np.isnan(psi) <= ~found)  # defined wherever a solution exists here
    assert np.all(np.abs(psi[found]) <= np.pi)
    # C1 and C2 share one swivel value.
    for b in (0, 2):
        both = found[:, b] & found[:, b + 1]
        np.testing.assert_allclose(psi[both, b], psi[both, b + 1], atol=1e-9)
    # B1 and B2 (distinct wrist solutions) give different swivel values.
    both = found[:, 0] & found[:, 2] & (np.abs(sol[:, 0, 5] - sol[:, 2, 5]) > 0.1)
    assert both.sum() > 100
    d = np.abs(np.angle(np.exp(1j * (psi[both, 0] - psi[both, 2]))))
    assert np.all(d > 1e-3)


def test_swivel_angle_undefined_when_wrist_above_shoulder():
    from scipy.optimize import brentq

    def config(q2):
        return np.array([0.0, q2, 0.0, -1.5, 0.0, 1.0, 0.0])

    def o7_x(q2):  # the arm moves in the base x-z plane: O7 has y = 0
        return K.link_transforms(config(q2))[6, 0, 3]

    q = config(brentq(o7_x, -1.7, 0.0, xtol=1e-15))
    assert np.hypot(*K.link_transforms(q)[6, :2, 3]) < 1e-12
    assert np.isnan(K.swivel_angle(q))
    q[0] = 0.3  # turning joint 1 keeps O7 on the vertical through S
    assert np.isnan(K.swivel_angle(q))
    assert np.isfinite(K.swivel_angle(Q_READY))
