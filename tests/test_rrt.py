"""Joint-space motions of the baselines (bimanual.core.rrt): OMPL's RRT-Connect, the
followed two-arm carry on its closed-chain manifold, TOPP-RA timing within the limits."""

import numpy as np
import pytest

from bimanual.core import kinematics
from bimanual.core.panda import A_MAX, Q_READY, V_MAX
from bimanual.core.rrt import (
    MANIFOLD_TOL,
    MotionPlanningError,
    MotionScene,
    PoseTreeParams,
    TimingParams,
    follow_paths,
    follow_tree,
    newton_ik,
    plan_path,
    time_parameterize,
)
from bimanual.core.tasks import BoardSpec, Operation, Task
from bimanual.planners.ours import initial_configuration, make_workcell

ARMS = ("left", "right")


@pytest.fixture(scope="module")
def cell():
    op = Operation("d", "drill", [0, 0, 0.01], [0, 0, -5], [0, 0, 0], 1.0)
    task = Task(board=BoardSpec(), seed=None, operations=(op,))
    workcell, scenario = make_workcell(task)
    return workcell, initial_configuration(task, scenario, workcell)


def reach_scene(workcell, init, margin=0.005):
    """The right arm lets go of its grasp and reaches the ready pose; the left holds."""
    return MotionScene.reach(
        workcell.collision, 0.02, "right", init.q["left"], init.X_WB, ("left",),
        {"left": init.grasp["left"].X_BG}, margin,
    )  # fmt: skip


def dense(scene, pieces, step=0.005):
    """Every piece resampled at ``step`` (straight pieces linearly; curved ones are
    already dense): the joint parts."""
    out = []
    for P, curved in pieces:
        J = scene.joints(P)
        if curved:
            out.append(J)
            continue
        n = max(1, int(np.ceil(np.max(np.abs(J[-1] - J[0])) / step)))
        out.append(J[0] + np.linspace(0, 1, n + 1)[:, None] * (J[-1] - J[0]))
    return np.concatenate(out)


def finite_differences(t, q):
    dt = np.diff(t)
    v = np.diff(q, axis=0) / dt[:, None]
    a = 2.0 * np.diff(v, axis=0) / (dt[:-1] + dt[1:])[:, None]
    return v, a


def test_reach_needs_the_rrt_and_is_collision_free_at_a_fine_resampling(cell):
    workcell, init = cell
    scene = reach_scene(workcell, init)
    start, goal = init.q["right"], Q_READY
    # The straight joint path hits something, so the trees are grown.
    assert not scene.segment_free(start, goal, 0.03)
    res = plan_path(scene, start, goal, seed=1)
    assert not res.direct and res.rrt_states > 2
    W = res.waypoints
    np.testing.assert_array_equal(W[0], start)
    np.testing.assert_array_equal(W[-1], goal)
    J = dense(scene, list(zip(res.pieces, res.curved, strict=True)))
    assert np.all(scene.valid_joints(J, margin=0.0))
    # The free arm's fingers are open, the holder's closed, as the plan checker has it.
    assert scene.openings == (0.02, 0.08)


@pytest.mark.slow
def test_same_seed_same_path_and_the_seed_matters(cell):
    workcell, init = cell
    paths = [
        plan_path(reach_scene(workcell, init), init.q["right"], Q_READY, seed=s).waypoints
        for s in (1, 1, 2)
    ]
    np.testing.assert_array_equal(paths[0], paths[1])
    assert paths[0].shape != paths[2].shape or not np.allclose(paths[0], paths[2])


def test_timing_respects_the_limits_and_keeps_the_ends(cell):
    workcell, init = cell
    scene = reach_scene(workcell, init)
    res = plan_path(scene, init.q["right"], Q_READY, seed=1)
    timing = TimingParams(velocity_fraction=0.5, acceleration_fraction=0.4, sample_dt_s=0.02)
    timed = time_parameterize(scene, res, timing)
    t, q = timed.t, timed.q
    assert t[0] == 0.0 and np.all(np.diff(t) > 0) and np.all(np.diff(t) <= 0.02 + 1e-9)
    np.testing.assert_array_equal(q[0], init.q["right"])
    np.testing.assert_array_equal(q[-1], Q_READY)
    v, a = finite_differences(t, q)
    assert np.max(np.abs(v) / V_MAX) <= 0.5 * 1.02
    assert np.max(np.abs(a) / A_MAX) <= 0.4 * 1.05
    # It starts and ends at rest: the first and last intervals' mean velocities are what
    # the acceleration limit allows from (to) standing still.
    dt = np.diff(t)
    assert np.all(np.abs(v[0]) <= 0.4 * A_MAX * dt[0] * 1.05)
    assert np.all(np.abs(v[-1]) <= 0.4 * A_MAX * dt[-1] * 1.05)
    # The timed samples are collision-free too.
    assert np.all(scene.valid_joints(q, margin=0.0))


def test_invalid_start_is_reported(cell):
    workcell, init = cell
    scene = reach_scene(workcell, init)
    bad = init.q["right"].copy()
    bad[3] = 0.5  # beyond joint 4's upper limit (-0.0698 rad)
    with pytest.raises(MotionPlanningError, match="start configuration is not valid"):
        plan_path(scene, bad, Q_READY, seed=0)


def carry_goal(workcell, init, dz=0.08, yaw=0.25):
    X = init.X_WB.copy()
    X[2, 3] += dz
    c, s = np.cos(yaw), np.sin(yaw)
    X[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ X[:3, :3]
    return X


def two_arm_scene(workcell, init, X_goal):
    X_BG = {a: init.grasp[a].X_BG for a in ARMS}
    return MotionScene.carry(workcell.collision, 0.02, ARMS, X_BG, {}, 0.005,
                             X_WB_ends=(init.X_WB, X_goal))  # fmt: skip


def test_followed_two_arm_carry_keeps_both_grasps(cell):
    workcell, init = cell
    X_goal = carry_goal(workcell, init)
    scene = two_arm_scene(workcell, init, X_goal)
    (res,) = follow_paths(scene, scene.state(init.q), X_goal[None])
    assert res is not None
    end = scene.board(res.end[None])[0]
    np.testing.assert_allclose(end, X_goal, atol=1e-9)
    timed = time_parameterize(scene, res, TimingParams(0.25, 0.25))
    q = scene.split(timed.q)
    # The board follows the left hand and the right TCP stays at its grasp on it.
    X_WB = scene.board_of_joints(timed.q)
    X_R = workcell.X_WBase["right"] @ kinematics.forward_kinematics(q["right"])
    err = np.abs(X_R - X_WB @ init.grasp["right"].X_BG).max()
    assert err < 1e-6
    np.testing.assert_allclose(X_WB[-1], X_goal, atol=1e-6)
    v, a = finite_differences(timed.t, timed.q)
    assert np.max(np.abs(v) / np.tile(V_MAX, 2)) <= 0.25 * 1.02
    assert np.max(np.abs(a) / np.tile(A_MAX, 2)) <= 0.25 * 1.10
    assert np.all(scene.valid_joints(timed.q, margin=0.0))


def tree_goal(init, dp=(0.11, 0.0, 0.09), rotvec=(0.82, 0.46, 0.53)):
    """A board pose the followed carry from the initial configuration cannot reach (a
    joint leaves its range on the straight line) but a detour can."""
    from scipy.spatial.transform import Rotation

    X = init.X_WB.copy()
    X[:3, 3] += dp
    X[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix() @ X[:3, :3]
    return X


@pytest.mark.slow
def test_followed_carry_tree_reaches_a_goal_the_straight_carry_cannot(cell):
    workcell, init = cell
    X_goal = tree_goal(init)
    scene = two_arm_scene(workcell, init, X_goal)
    start = scene.state(init.q)
    assert follow_paths(scene, start, X_goal[None]) == [None]
    res = follow_tree(scene, start, X_goal, seed=0)
    assert not res.direct and len(res.pieces) >= 2
    np.testing.assert_array_equal(res.pieces[0][0], start)
    np.testing.assert_allclose(scene.board(res.end[None])[0], X_goal, atol=1e-9)
    # Each piece starts where the last ended, and every sample is on the manifold,
    # within the joint limits and collision-free.
    for a, b in zip(res.pieces[:-1], res.pieces[1:], strict=True):
        np.testing.assert_allclose(a[-1], b[0], rtol=0, atol=1e-9)
    P = np.concatenate(res.pieces)
    assert np.max(np.abs(scene.manifold.error(P))) <= MANIFOLD_TOL
    assert np.all(scene.valid_joints(scene.joints(P), scene.margin))
    assert np.max(np.abs(np.diff(scene.joints(P), axis=0))) <= scene.branch_jump
    # Timed like any other carry: the right TCP stays at its grasp on the board.
    timed = time_parameterize(scene, res, TimingParams(0.25, 0.25))
    X_WB = scene.board_of_joints(timed.q)
    X_R = workcell.X_WBase["right"] @ kinematics.forward_kinematics(scene.split(timed.q)["right"])
    assert np.abs(X_R - X_WB @ init.grasp["right"].X_BG).max() < 1e-6
    np.testing.assert_allclose(X_WB[-1], X_goal, atol=1e-6)


@pytest.mark.slow
def test_followed_carry_tree_is_deterministic_and_fails_clearly(cell):
    workcell, init = cell
    X_goal = tree_goal(init)
    scene = two_arm_scene(workcell, init, X_goal)
    start = scene.state(init.q)
    a = follow_tree(scene, start, X_goal, seed=3)
    b = follow_tree(scene, start, X_goal, seed=3)
    assert len(a.pieces) == len(b.pieces)
    for p, q in zip(a.pieces, b.pieces, strict=True):
        np.testing.assert_array_equal(p, q)
    with pytest.raises(MotionPlanningError, match="no followed-carry tree reached"):
        follow_tree(scene, start, X_goal, seed=0,
                    params=PoseTreeParams(iterations=1, goal_bias=0.0))  # fmt: skip
    for bad in ({"iterations": 0}, {"step_m": 0.0}, {"goal_bias": 1.5},
                {"rotation_noise_rad": -1.0}):  # fmt: skip
        with pytest.raises(ValueError, match="PoseTreeParams"):
            PoseTreeParams(**bad)


def test_projected_segment_between_manifold_states_stays_on_it(cell):
    # The segment the RRT's edges and shortcuts use with two holders: the board on the
    # straight line of g, the joints following; every sample on the manifold.
    workcell, init = cell
    X_goal = carry_goal(workcell, init, dz=0.05, yaw=0.15)
    scene = two_arm_scene(workcell, init, X_goal)
    (followed,) = follow_paths(scene, scene.state(init.q), X_goal[None])
    a, b = scene.state(init.q), followed.end
    P = scene.segment(a, b, 0.03)
    assert P is not None
    np.testing.assert_array_equal(P[0], a)
    np.testing.assert_array_equal(P[-1], b)
    assert np.max(np.abs(scene.manifold.error(P[:-1]))) <= MANIFOLD_TOL
    assert np.max(np.abs(np.diff(scene.joints(P), axis=0))) <= scene.branch_jump
    assert scene.segment_free(a, b, 0.03)


def test_newton_ik_reaches_targets_from_nearby_joints():
    rng = np.random.default_rng(0)
    q = np.tile(Q_READY, (20, 1)) + rng.normal(0, 0.3, (20, 7))
    X = kinematics.forward_kinematics(q)
    q_found, ok = newton_ik(X, q + rng.normal(0, 0.02, q.shape))
    assert ok.all()
    np.testing.assert_allclose(kinematics.forward_kinematics(q_found), X, atol=1e-9)
