"""ProMP fit (Eqs. 16-18), dual-quaternion re-targeting and C1 ScLERP blend (Eqs. 19-20)."""

import numpy as np
import pytest
import pytransform3d.transformations as pt
from scipy.spatial.transform import Rotation

from bimanual.core.demonstrations import (
    HumanReachingModel,
    minimum_jerk,
    synthetic_demonstrations,
)
from bimanual.core.promp import (
    GlobalPath,
    GlobalPathOptions,
    ProMP,
    ProMPError,
    dq_from_transforms,
    imitation_path,
    phase_aligned,
    ramp_time_scaling,
    rbf_basis,
    sclerp,
    sclerp_dq,
    transforms_from_dq,
    transforms_from_xi,
    xi_from_transforms,
)


@pytest.fixture(scope="module")
def demos():
    return synthetic_demonstrations()


@pytest.fixture(scope="module")
def promp(demos):
    return ProMP.fit(demos)


def _pose(p, rpy):
    X = np.eye(4)
    X[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix()
    X[:3, 3] = p
    return X


def _pose_error(X, Y):
    """Largest of the position error [m] and rotation angle error [rad]."""
    R = X[:3, :3].T @ Y[:3, :3]
    angle = np.linalg.norm(Rotation.from_matrix(R).as_rotvec())
    return max(np.linalg.norm(X[:3, 3] - Y[:3, 3]), angle)


START = _pose([0.30, 0.30, 0.30], [np.pi, 0.0, 0.3])
GOAL = _pose([0.50, -0.10, 0.20], [np.pi, 0.2, -0.5])


# --- basis and fit -------------------------------------------------------------------


def test_basis_is_normalised():
    z = np.linspace(0.0, 1.0, 57)
    Phi = rbf_basis(z, 12)
    assert Phi.shape == (57, 12)
    assert np.allclose(Phi.sum(axis=1), 1.0)
    assert np.all(Phi > 0.0)
    # Basis j peaks at its centre j / (N - 1).
    assert np.array_equal(np.argmax(rbf_basis(np.linspace(0, 1, 12), 12), axis=1), np.arange(12))


def test_coordinates_round_trip():
    rng = np.random.default_rng(3)
    X = np.stack([pt.random_transform(rng) for _ in range(20)])
    assert np.allclose(transforms_from_xi(xi_from_transforms(X)), X, atol=1e-12)


def test_phase_aligned_relative_to_goal(demos):
    z, Xi = phase_aligned(demos, n_phase=50, frame="goal")
    assert z.shape == (50,) and Xi.shape == (len(demos), 50, 6)
    assert np.allclose(Xi[:, -1], 0.0, atol=1e-12)  # the goal relative to itself
    X0 = demos[0].X_WG()
    expected = np.linalg.inv(X0[-1]) @ X0[0]
    assert np.allclose(transforms_from_xi(Xi[0, 0])[0], expected, atol=1e-12)
    _, Xi_s = phase_aligned(demos, n_phase=50, frame="start")
    assert np.allclose(Xi_s[:, 0], 0.0, atol=1e-12)


def test_mean_reproduces_pointwise_mean_of_demos(demos, promp):
    z, Xi = phase_aligned(demos)
    err = np.abs(promp.mean(z) - Xi.mean(axis=0)).max(axis=0)
    assert err[:3].max() < 1e-3  # [rad]
    assert err[3:].max() < 5e-4  # [m]
    # Each demonstration is reproduced by its own weights.
    for m in range(len(demos)):
        fit = promp.trajectory(z, promp.weights[m])
        assert np.abs(fit - Xi[m]).max() < 3e-3
    assert promp.mean_duration_s == pytest.approx(np.mean([d.duration_s for d in demos]))


def test_fit_agrees_with_movement_primitives(demos, promp):
    mp = pytest.importorskip("movement_primitives.promp")
    z, Xi = phase_aligned(demos)
    other = mp.ProMP(n_dims=6, n_weights_per_dim=promp.n_basis)
    W = np.array([other.weights(z.copy(), Xi[m], lmbda=1e-6) for m in range(len(Xi))])
    assert np.abs(W - promp.weights).max() < 1e-10
    other.from_weight_distribution(promp.mu_w, promp.Sigma_w)
    assert np.abs(other.mean_trajectory(z.copy()) - promp.mean(z)).max() < 1e-12
    var = np.diagonal(promp.covariance(z, noise=False), axis1=1, axis2=2)
    assert np.abs(other.var_trajectory(z.copy()) - var).max() < 1e-12


def test_covariance_is_symmetric_psd_and_matches_demo_spread(demos, promp):
    z, Xi = phase_aligned(demos)
    C = promp.covariance(z)
    assert C.shape == (len(z), 6, 6)
    assert np.abs(C - np.swapaxes(C, 1, 2)).max() == 0.0
    assert np.linalg.eigvalsh(C).min() > 0.0
    assert np.linalg.eigvalsh(promp.Sigma_w).min() > 0.0
    # The ProMP's std is the spread of the (projected) demonstrations.
    assert np.abs(promp.std(z) - Xi.std(axis=0, ddof=1)).max() < 1e-3


def test_covariance_is_larger_where_demos_vary_more():
    # Fixed end points; only the lift height varies, so the vertical spread is
    # zero at both ends and largest mid-motion.
    model = HumanReachingModel(
        lift_height_m=(0.02, 0.15),
        lateral_curvature_m=0.0,
        via_offset_m=0.0,
        endpoint_jitter_m=0.0,
        rotation_jitter_rad=0.0,
    )
    demos = synthetic_demonstrations(seed=7, model=model)
    P = ProMP.fit(demos)
    z = np.linspace(0.0, 1.0, 101)
    # The goal frame's z axis is world-down (gripper pointing down): coordinate 5.
    std_z = P.std(z)[:, 5]
    assert z[np.argmax(std_z)] == pytest.approx(0.5, abs=0.03)
    assert std_z[50] > 0.02
    assert std_z[[0, 100]].max() < 1e-3
    assert std_z[50] > 10 * std_z[10] and std_z[50] > 10 * std_z[90]
    # The horizontal spread stays tiny everywhere.
    assert P.std(z)[:, 3:5].max() < 1e-3


def test_sample_statistics_and_determinism(promp):
    z = np.linspace(0.0, 1.0, 21)
    a = promp.sample(np.random.default_rng(5), z, n_samples=4000)
    b = promp.sample(np.random.default_rng(5), z, n_samples=4000)
    assert a.shape == (4000, 21, 6)
    assert np.array_equal(a, b)
    std = promp.std(z, noise=False)
    assert np.abs(a.mean(axis=0) - promp.mean(z)).max() < 4 * std.max() / np.sqrt(4000)
    assert np.abs(a.std(axis=0) - std).max() < 0.06 * std.max()


def test_condition_passes_through_observation(promp):
    y = promp.mean(0.4)[0] + np.array([0.01, -0.02, 0.0, 0.03, 0.0, -0.01])
    Pc = promp.condition(0.4, y[None], Sigma_obs=1e-12 * np.eye(6))
    assert np.abs(Pc.mean(0.4)[0] - y).max() < 1e-6
    assert np.all(Pc.std(0.4, noise=False) < 1e-4)
    assert np.all(Pc.std(0.4, noise=False) < promp.std(0.4, noise=False))
    assert np.linalg.eigvalsh(Pc.covariance(np.linspace(0, 1, 11))).min() > 0.0


def test_fit_rejects_bad_input(demos):
    with pytest.raises(ProMPError, match="frame"):
        ProMP.fit(demos, frame="world")
    with pytest.raises(ProMPError, match="no demonstrations"):
        ProMP.fit([])
    with pytest.raises(ProMPError, match="n_basis"):
        ProMP.fit(demos, n_basis=1)
    with pytest.raises(ProMPError, match="phase samples"):
        ProMP.fit(demos, n_basis=30, n_phase=20)


# --- ScLERP --------------------------------------------------------------------------


def test_sclerp_endpoints_and_constant_screw_axis():
    rng = np.random.default_rng(11)
    for _ in range(5):
        X_A = pt.random_transform(rng)
        X_B = pt.random_transform(rng)
        s = np.linspace(0.0, 1.0, 11)
        X = sclerp(X_A, X_B, s)
        assert np.abs(X[0] - X_A).max() < 1e-12
        assert np.abs(X[-1] - X_B).max() < 1e-12
        rel = dq_from_transforms(np.linalg.inv(X_A) @ X)
        _, axis1, h1, theta1 = pt.screw_parameters_from_dual_quaternion(rel[-1])
        assert 0.0 < theta1 <= np.pi + 1e-12  # the shorter way round
        for k in range(1, len(s)):
            q, axis, h, theta = pt.screw_parameters_from_dual_quaternion(rel[k])
            assert np.allclose(axis, axis1, atol=1e-9)
            assert h == pytest.approx(h1, abs=1e-9)
            assert theta == pytest.approx(s[k] * theta1, abs=1e-9)


def test_sclerp_takes_the_short_way_for_either_cover():
    X_A = _pose([0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    X_B = _pose([0.2, 0.0, 0.0], [0.0, 0.0, 0.5])
    dq_a = dq_from_transforms(X_A)
    dq_b = dq_from_transforms(X_B)
    s = np.linspace(0.0, 1.0, 7)
    one = transforms_from_dq(sclerp_dq(np.repeat(dq_a, 7, 0), np.repeat(dq_b, 7, 0), s))
    other = transforms_from_dq(sclerp_dq(np.repeat(dq_a, 7, 0), np.repeat(-dq_b, 7, 0), s))
    assert np.abs(one - other).max() < 1e-12
    yaw = Rotation.from_matrix(one[:, :3, :3]).as_euler("xyz")[:, 2]
    assert np.allclose(yaw, 0.5 * s)


# --- time scaling ----------------------------------------------------------------------


@pytest.mark.parametrize("eps", [0.0, 0.1, 0.3, 0.5])
def test_ramp_time_scaling(eps):
    tau = np.linspace(0.0, 1.0, 20001)
    z, dz = ramp_time_scaling(tau, eps)
    assert z[0] == 0.0 and z[-1] == pytest.approx(1.0, abs=1e-15)
    assert np.all(np.diff(z) >= 0.0)
    assert np.abs(np.gradient(z, tau) - dz).max() < 1e-3  # dz is the derivative of z
    assert np.abs(np.diff(dz)).max() < 1e-3  # and it is continuous
    if eps > 0.0:
        assert dz[0] == 0.0 and dz[-1] == 0.0
        assert dz.max() == pytest.approx(1.0 / (1.0 - eps))
    else:
        assert np.array_equal(z, tau)


# --- the global path -----------------------------------------------------------------


def test_path_starts_and_ends_exactly(promp):
    rng = np.random.default_rng(2)
    for _ in range(5):
        X_s = pt.random_transform(rng)
        X_g = pt.random_transform(rng)
        path = imitation_path(promp, X_s, X_g, duration_s=2.5, n_steps=51)
        assert _pose_error(path.X_WG[0], X_s) < 1e-9
        assert _pose_error(path.X_WG[-1], X_g) < 1e-9
        assert _pose_error(path.pose(0.0)[0], X_s) < 1e-9
        assert _pose_error(path.pose(2.5)[0], X_g) < 1e-9
        assert path.t[0] == 0.0 and path.t[-1] == 2.5
        # Unit dual quaternions throughout.
        assert np.allclose(np.linalg.norm(path.dq_WG[:, :4], axis=1), 1.0)
        # The blend itself reaches the ends (not only the end samples).
        near = transforms_from_dq(path.dq_at_phase(np.array([1e-12, 1.0 - 1e-12])))
        assert _pose_error(near[0], X_s) < 1e-9
        assert _pose_error(near[1], X_g) < 1e-9
        # The batched evaluation at the sample times gives the stored samples.
        X, V, tube = path.evaluate(path.t)
        assert np.array_equal(X, path.X_WG)
        assert np.array_equal(V, path.V_WG)
        assert np.array_equal(tube, path.tube)


def test_path_for_the_demonstrated_goal_is_the_goal_anchored_mean(promp):
    # When the start is where the mean demonstration starts relative to the goal, both
    # anchors coincide and the path is x_f x_bar_eta^-1 x_bar(z) (Eqs. 19-20) throughout.
    X_ends = promp.mean_transforms(np.array([0.0, 1.0]))
    X_s = GOAL @ np.linalg.inv(X_ends[1]) @ X_ends[0]
    path = GlobalPath(promp, X_s, GOAL, 2.0, GlobalPathOptions(n_steps=41))
    expected = GOAL @ np.linalg.inv(X_ends[1]) @ promp.mean_transforms(path.z)
    for X, E in zip(path.X_WG, expected, strict=True):
        assert _pose_error(X, E) < 1e-9
    # Seen from its goal, the path is the demonstrations' pointwise mean seen from theirs.
    z, Xi = phase_aligned(synthetic_demonstrations())
    mean = np.column_stack([np.interp(path.z, z, Xi.mean(axis=0)[:, k]) for k in range(6)])
    rel = xi_from_transforms(np.linalg.inv(GOAL) @ path.X_WG)
    assert np.abs(rel - mean).max() < 2e-3


def test_blend_is_flat_at_both_ends(promp):
    # b(z) = 10 z^3 - 15 z^4 + 6 z^5: near z = 0 the path follows the start-anchored
    # x_s x_bar_1^-1 x_bar(z), near z = 1 the goal-anchored x_f x_bar_eta^-1 x_bar(z), both
    # to third order in the distance to the end.
    path = imitation_path(promp, START, GOAL, duration_s=2.0, n_steps=11)
    X_bar = promp.mean_transforms(np.array([0.0, 1e-3, 1.0 - 1e-3, 1.0]))
    near_start = START @ np.linalg.inv(X_bar[0]) @ X_bar[1]
    near_goal = GOAL @ np.linalg.inv(X_bar[3]) @ X_bar[2]
    X = transforms_from_dq(path.dq_at_phase(np.array([1e-3, 1.0 - 1e-3])))
    assert _pose_error(X[0], near_start) < 1e-7
    assert _pose_error(X[1], near_goal) < 1e-7
    # The two anchored paths are far apart there, so this is not trivially true.
    assert _pose_error(START @ np.linalg.inv(X_bar[0]) @ X_bar[2], near_goal) > 0.05


def test_path_keeps_the_demonstrated_lift(promp):
    path = imitation_path(promp, START, GOAL, duration_s=3.0)
    p = path.X_WG[:, :3, 3]
    straight = START[2, 3] + minimum_jerk(path.z) * (GOAL[2, 3] - START[2, 3])
    lift = p[:, 2] - straight
    assert lift.max() > 0.05  # the demonstrations lift by 6-12 cm
    assert 0.3 < path.z[np.argmax(lift)] < 0.7


def test_velocity_zero_at_ends_continuous_and_consistent(promp):
    path = imitation_path(promp, START, GOAL, duration_s=3.0, n_steps=3001)
    V = path.V_WG
    assert V.shape == (3001, 6)
    assert np.abs(V[[0, -1]]).max() == 0.0
    peak = np.abs(V).max(axis=0)
    assert peak[3:].max() > 0.1  # it moves
    dt = path.t[1] - path.t[0]
    # C1: velocity steps between 1 ms samples are small against the peak (no jumps).
    assert np.abs(np.diff(V, axis=0)).max() < 5e-3 * np.abs(V).max()
    # Accelerations are bounded and themselves continuous.
    acc = np.diff(V, axis=0) / dt
    assert np.abs(np.diff(acc, axis=0)).max() < 0.1 * np.abs(acc).max()
    # Cross-check against central differences of the sampled poses.
    X = path.X_WG
    v_fd = (X[2:, :3, 3] - X[:-2, :3, 3]) / (2 * dt)
    R = X[2:, :3, :3] @ np.swapaxes(X[:-2, :3, :3], 1, 2)
    w_fd = Rotation.from_matrix(R).as_rotvec() / (2 * dt)
    assert np.abs(v_fd - V[1:-1, 3:]).max() < 1e-4
    assert np.abs(w_fd - V[1:-1, :3]).max() < 1e-4
    # Near the ends the speed ramps up from zero.
    speed = np.linalg.norm(V[:, 3:], axis=1)
    assert speed[5] < 0.01 * speed.max() and speed[-6] < 0.01 * speed.max()


def test_tube(promp):
    opts = GlobalPathOptions(n_steps=101, tube_scale=2.0, tube_floor_m=0.002, tube_floor_rad=0.005)
    path = GlobalPath(promp, START, GOAL, 3.0, opts)
    tube = path.tube
    assert tube.shape == (101, 6)
    assert np.all(tube[:, :3] >= 0.005) and np.all(tube[:, 3:] >= 0.002)
    # Conditioned on the fixed start and goal: floor at the ends, wider mid-motion.
    assert np.allclose(tube[[0, -1], 3:], 0.002)
    assert tube[50, 3:].max() > 0.01
    assert np.allclose(path.tube_at(path.t[50])[0], tube[50])
    # Unconditioned, the spread of the demonstrations' starts widens the tube at the start.
    raw = GlobalPath(promp, START, GOAL, 3.0, GlobalPathOptions(n_steps=101, condition_tube=False))
    assert raw.tube[0, 3:].max() > 0.02
    assert np.all(raw.tube >= tube - 1e-12)


def test_shape_scaling_shrinks_short_motions(promp):
    X_g = START.copy()
    X_g[:3, 3] += [0.05, 0.0, 0.0]
    plain = imitation_path(promp, START, X_g, duration_s=1.0)
    opts = GlobalPathOptions(shape_scaling="distance")
    scaled = imitation_path(promp, START, X_g, duration_s=1.0, options=opts)
    assert 0.0 < scaled.shape_scale < 0.2
    dev_plain = np.abs(plain.X_WG[:, 2, 3] - START[2, 3]).max()
    dev_scaled = np.abs(scaled.X_WG[:, 2, 3] - START[2, 3]).max()
    assert dev_scaled < 0.3 * dev_plain
    assert _pose_error(scaled.X_WG[-1], X_g) < 1e-9


def test_start_frame_promp_also_hits_the_ends(demos):
    P = ProMP.fit(demos, frame="start")
    path = imitation_path(P, START, GOAL, duration_s=2.0, n_steps=31)
    assert _pose_error(path.X_WG[0], START) < 1e-9
    assert _pose_error(path.X_WG[-1], GOAL) < 1e-9


def test_same_seed_same_path():
    a = imitation_path(ProMP.fit(synthetic_demonstrations()), START, GOAL, 2.0, n_steps=21)
    b = imitation_path(ProMP.fit(synthetic_demonstrations()), START, GOAL, 2.0, n_steps=21)
    assert np.array_equal(a.X_WG, b.X_WG)
    assert np.array_equal(a.V_WG, b.V_WG)
    assert np.array_equal(a.tube, b.tube)


def test_path_rejects_bad_input(promp):
    bad = START.copy()
    bad[:3, :3] *= 2.0
    with pytest.raises(ProMPError, match="X_WG_start"):
        imitation_path(promp, bad, GOAL, 1.0)
    with pytest.raises(ProMPError, match="X_WG_goal"):
        imitation_path(promp, START, np.eye(3), 1.0)
    with pytest.raises(ProMPError, match="duration_s"):
        imitation_path(promp, START, GOAL, 0.0)
    with pytest.raises(ProMPError, match="shape_scaling"):
        GlobalPathOptions(shape_scaling="stretch")
    with pytest.raises(ProMPError, match="ramp_fraction"):
        GlobalPathOptions(ramp_fraction=0.6)
