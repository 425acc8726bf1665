"""The ProMPTrajectorySource alone: constant holds, carry and reach paths that start and
end at the plan's poses, twists that match the poses, tubes from the covariance."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_grasp_planner import regrasp_plan

from bimanual.core import kinematics
from bimanual.core.collision import WorkcellCollisionModel
from bimanual.core.demonstrations import HumanReachingModel, synthetic_demonstrations
from bimanual.core.promp import ProMP
from bimanual.core.statics import gravity_wrench, shift_matrix
from bimanual.core.tasks import BoardSpec, Operation, Task
from bimanual.scenario import load_scenario
from bimanual.simulate import hold_plan
from bimanual.systems.grasp_planner import HoldWrenchSchedule, PlanTimeline, TimelineOptions
from bimanual.systems.promp_source import (
    MakeProMPTrajectorySource,
    PathOptions,
    ProMPTrajectorySource,
    ReachJoints,
    SampledPath,
    _reach_middle,
    board_clearance,
    board_samples,
    carry_lift,
    default_promp,
    follow_path,
    imitation_samples,
    joint_speed_ratio,
    joint_turn,
    rotation_angle,
    tcp_pose_W,
)
from bimanual.systems.qp_controller import pose_from_vector

ARMS = ("left", "right")


@pytest.fixture(scope="module")
def plan():
    return regrasp_plan()


@pytest.fixture(scope="module")
def source(plan):
    return ProMPTrajectorySource(plan, PlanTimeline(plan))


def _eval(source, t, segment):
    context = source.CreateDefaultContext()
    context.SetTime(t)
    source.get_segment_input_port().FixValue(context, [float(segment)])
    out = {}
    for arm in ARMS:
        for name in ("pose_desired", "twist_desired", "tube"):
            out[f"{arm}.{name}"] = source.GetOutputPort(f"{arm}.{name}").Eval(context).copy()
    return out


def _pose(X):
    q = Rotation.from_matrix(X[:3, :3]).as_quat(scalar_first=True)
    return X[:3, 3], q


def _same_pose(pose7, X, tol=1e-9):
    p, q = _pose(X)
    assert pose7[:3] == pytest.approx(p, abs=tol)
    assert abs(abs(pose7[3:] @ q) - 1.0) < tol  # the same rotation up to the quaternion sign


def test_ports(source):
    assert source.num_input_ports() == 1
    assert source.get_input_port(0).get_name() == "segment"
    sizes = {
        source.get_output_port(i).get_name(): source.get_output_port(i).size()
        for i in range(source.num_output_ports())
    }
    assert sizes == {
        f"{a}.{n}": s
        for a in ARMS
        for n, s in (("pose_desired", 7), ("twist_desired", 6), ("tube", 2),
                     ("posture_desired", 7), ("posture_velocity_desired", 7))
    }  # fmt: skip


def test_posture_velocity_is_the_rate_of_the_posture_reference(plan, source):
    """posture_velocity_desired: a free arm's reference's own rate (a central difference
    over +-20 ms) while it moves; zero where it stands still and for an arm that holds
    the board; the port gives PostureVelocity."""
    tl = source.timeline()
    free_moving = 0
    for timing in tl.segments:
        for arm in ARMS:
            free = plan.segments[timing.index].grasp[arm] is None
            if timing.kind in ("carry", "reach") and timing.motion_s > 0 and free:
                free_moving += 1
                t = timing.start_s + 0.4 * timing.motion_s
                h = 1e-6
                rate = (source.Posture(t + h, timing.index, arm)
                        - source.Posture(t - h, timing.index, arm)) / (2 * h)  # fmt: skip
                v = source.PostureVelocity(t, timing.index, arm)
                np.testing.assert_allclose(v, rate, atol=2e-3 * max(1.0, np.abs(rate).max()))
            else:
                for t in np.linspace(timing.start_s, timing.end_s, 5):
                    assert not np.any(source.PostureVelocity(t, timing.index, arm))
    assert free_moving >= 1
    context = source.CreateDefaultContext()
    timing = next(t for t in tl.segments if t.kind == "reach")
    context.SetTime(timing.start_s + 0.3 * timing.motion_s)
    source.get_input_port(0).FixValue(context, [timing.index])
    for arm in ARMS:
        np.testing.assert_allclose(
            source.GetOutputPort(f"{arm}.posture_velocity_desired").Eval(context),
            source.PostureVelocity(context.get_time(), timing.index, arm),
        )


def test_posture_goes_straight_between_the_plan_configurations(plan, source):
    """posture_desired: along a carry or reach, from the previous configuration's joints
    (at its start) to the segment's (from the end of the motion on), on the minimum-jerk
    profile in between; elsewhere the segment's joints; the port gives Posture."""
    tl = source.timeline()
    moving = 0
    for timing in tl.segments:
        seg = plan.segments[timing.index]
        prev = tl.configuration_before(timing.index)
        for arm in ARMS:
            end = source.Posture(timing.end_s, timing.index, arm)
            np.testing.assert_allclose(end, seg.q[arm], atol=1e-12)
            if timing.kind in ("carry", "reach") and timing.motion_s > 0:
                moving += 1
                start = source.Posture(timing.start_s, timing.index, arm)
                np.testing.assert_allclose(start, prev.q[arm], atol=1e-12)
                mid = source.Posture(timing.start_s + 0.5 * timing.motion_s, timing.index, arm)
                np.testing.assert_allclose(mid, 0.5 * (prev.q[arm] + seg.q[arm]), atol=1e-12)
            else:
                mid = source.Posture(0.5 * (timing.start_s + timing.end_s), timing.index, arm)
                np.testing.assert_allclose(mid, seg.q[arm], atol=1e-12)
    assert moving >= 2
    context = source.CreateDefaultContext()
    timing = next(t for t in tl.segments if t.kind == "reach")
    context.SetTime(timing.start_s + 0.3 * timing.motion_s)
    source.get_input_port(0).FixValue(context, [timing.index])
    for arm in ARMS:
        np.testing.assert_allclose(
            source.GetOutputPort(f"{arm}.posture_desired").Eval(context),
            source.Posture(context.get_time(), timing.index, arm),
        )


def test_constant_segments_hold_the_configuration(plan, source):
    tl = PlanTimeline(plan)
    release, reach, grasp, operate, carry = tl.segments
    floor = PathOptions().global_path
    for timing in (release, grasp, operate):
        seg = plan.segments[timing.index]
        for t in np.linspace(timing.start_s, timing.end_s, 5):
            out = _eval(source, t, timing.index)
            for arm in ARMS:
                _same_pose(out[f"{arm}.pose_desired"], tcp_pose_W(plan, seg, arm))
                assert out[f"{arm}.twist_desired"] == pytest.approx(np.zeros(6))
                assert out[f"{arm}.tube"] == pytest.approx(
                    [floor.tube_floor_rad, floor.tube_floor_m]
                )
    # A holding arm sits on its grasp: X_WB X_BG.
    seg = plan.segments[operate.index]
    _same_pose(
        _eval(source, operate.start_s, 3)["left.pose_desired"], seg.X_WB @ seg.grasp["left"].X_BG
    )


def test_carry_moves_both_grasps_with_the_board(plan, source):
    tl = PlanTimeline(plan)
    carry = tl.segments[4]
    before, after = plan.segments[3], plan.segments[4]
    start = _eval(source, carry.start_s, 4)
    end = _eval(source, carry.start_s + carry.motion_s, 4)
    rest = _eval(source, carry.end_s, 4)
    for arm in ARMS:
        _same_pose(start[f"{arm}.pose_desired"], before.X_WB @ before.grasp[arm].X_BG)
        _same_pose(end[f"{arm}.pose_desired"], after.X_WB @ after.grasp[arm].X_BG)
        _same_pose(rest[f"{arm}.pose_desired"], after.X_WB @ after.grasp[arm].X_BG)
        assert start[f"{arm}.twist_desired"] == pytest.approx(np.zeros(6), abs=1e-9)
        assert rest[f"{arm}.twist_desired"] == pytest.approx(np.zeros(6), abs=1e-9)
    # Along the way the two TCPs keep their relative pose (cooperative motion).
    left, right = source.path(4, "left"), source.path(4, "right")
    X_LR = np.linalg.inv(left.X) @ right.X
    assert np.abs(X_LR - X_LR[0]).max() < 1e-9
    # The demonstrated lift lifts the board: above the straight line mid-way.
    p = left.X[:, :3, 3]
    chord = p[-1] - p[0]
    lam = np.clip((p - p[0]) @ chord / (chord @ chord), 0.0, 1.0)
    height = p[:, 2] - (p[0, 2] + lam * chord[2])
    assert height.max() > 1e-3 and height.min() > -1e-4
    # The tube: the floors at the ends (start and goal are fixed), never below them.
    floor = PathOptions().global_path
    assert left.tube[[0, -1]] == pytest.approx(
        np.array([[floor.tube_floor_rad, floor.tube_floor_m]] * 2)
    )
    assert np.all(left.tube >= [floor.tube_floor_rad, floor.tube_floor_m])


@pytest.mark.parametrize("roll", [np.pi, np.pi / 2, 0.0])
def test_imitation_paths_lift_in_the_world_whatever_the_orientation(roll):
    """A demonstration-sized motion (0.45 m) lifts by several cm mid-way and its tube opens
    from the ProMP's variance, with the moving frame's z down, sideways or up."""
    X0 = np.eye(4)
    X0[:3, :3] = Rotation.from_euler("x", roll).as_matrix()
    X0[:3, 3] = [0.40, -0.25, 0.25]
    X1 = X0.copy()
    X1[:3, 3] = [0.55, 0.17, 0.25]
    path = imitation_samples(default_promp(), X0, X1, 2.0, PathOptions())
    p = path.X[:, :3, 3]
    assert p[[0, -1]] == pytest.approx(np.array([X0[:3, 3], X1[:3, 3]]))
    assert (p[:, 2] - 0.25).max() > 0.03 and (p[:, 2] - 0.25).min() > -1e-3
    floor = PathOptions().global_path.tube_floor_m
    assert path.tube[0, 1] == pytest.approx(floor)
    assert path.tube[:, 1].max() > 2.0 * floor


def test_twists_are_the_derivatives_of_the_poses(plan, source):
    for k, arm in ((4, "left"), (1, "right")):
        path = source.path(k, arm)
        t = np.linspace(0.1, path.duration_s - 0.1, 23)
        h = 1e-4
        for ti in t:
            p0, _, _ = path.evaluate(ti - h)
            p1, V, _ = path.evaluate(ti + h)
            v = (p1[:3] - p0[:3]) / (2 * h)
            R0 = Rotation.from_quat(p0[3:], scalar_first=True)
            R1 = Rotation.from_quat(p1[3:], scalar_first=True)
            w = (R1 * R0.inv()).as_rotvec() / (2 * h)
            scale = max(1.0, np.abs(V).max())
            # The stored samples are interpolated linearly: first-order agreement.
            assert v == pytest.approx(V[3:], abs=0.05 * scale), (k, ti)
            assert w == pytest.approx(V[:3], abs=0.05 * scale), (k, ti)


def test_reach_goes_from_the_released_grasp_through_the_pregrasp_to_the_new_grasp(plan, source):
    tl = PlanTimeline(plan)
    reach = tl.segments[1]
    o = PathOptions()
    X_old = plan.initial.X_WB @ plan.initial.grasp["right"].X_BG
    X_new = plan.segments[2].X_WB @ plan.segments[2].grasp["right"].X_BG
    _same_pose(_eval(source, reach.start_s, 1)["right.pose_desired"], X_old)
    _same_pose(_eval(source, reach.start_s + reach.motion_s, 1)["right.pose_desired"], X_new)
    _same_pose(_eval(source, reach.end_s, 1)["right.pose_desired"], X_new)
    # Retreat: back along the old grasp's z_G; the pre-grasp: back along the new one's.
    straight = min(o.approach_s, 0.25 * reach.motion_s)
    retreat = _eval(source, reach.start_s + straight, 1)["right.pose_desired"]
    assert retreat[:3] == pytest.approx(X_old[:3, 3] - o.approach_distance_m * X_old[:3, 2])
    pre = _eval(source, reach.start_s + reach.motion_s - straight, 1)["right.pose_desired"]
    assert pre[:3] == pytest.approx(X_new[:3, 3] - o.approach_distance_m * X_new[:3, 2])
    _same_pose(pre, np.r_[np.c_[X_new[:3, :3], pre[:3]], [[0, 0, 0, 1]]])
    # The holding arm does not move.
    for t in np.linspace(reach.start_s, reach.end_s, 7):
        _same_pose(
            _eval(source, t, 1)["left.pose_desired"], tcp_pose_W(plan, plan.segments[1], "left")
        )


def test_sampled_path_interpolates_and_rests_after_its_end():
    X0 = np.eye(4)
    X1 = np.eye(4)
    X1[:3, :3] = Rotation.from_rotvec([0.0, 0.0, 0.4]).as_matrix()
    X1[:3, 3] = [0.2, 0.0, 0.0]
    path = SampledPath(
        np.array([0.0, 1.0]),
        np.stack([X0, X1]),
        np.array([[0, 0, 0.4, 0.2, 0, 0]] * 2, dtype=float),
        np.array([[0.01, 0.002]] * 2),
    )
    pose, V, tube = path.evaluate(0.5)
    assert pose[:3] == pytest.approx([0.1, 0.0, 0.0])
    assert Rotation.from_quat(pose[3:], scalar_first=True).as_rotvec() == pytest.approx(
        [0, 0, 0.2], abs=1e-3
    )
    assert V == pytest.approx([0, 0, 0.4, 0.2, 0, 0])
    pose, V, _ = path.evaluate(2.0)
    assert pose[:3] == pytest.approx([0.2, 0, 0]) and V == pytest.approx(np.zeros(6))


def test_default_promp_is_cached():
    assert default_promp() is default_promp()


@pytest.mark.slow
def test_too_fast_motions_are_lengthened_to_the_speed_limits():
    plan = regrasp_plan()
    options = TimelineOptions(max_tcp_speed_m_s=0.1, max_tcp_rate_rad_s=0.5)
    base = PlanTimeline(plan, options)
    timeline, source = MakeProMPTrajectorySource(plan, options)
    ratios = source.SpeedRatios()
    assert set(ratios) == {1, 4}  # the reach and the carry
    for k, r in ratios.items():
        assert r <= 1.0
        if timeline.segments[k].motion_s > base.segments[k].motion_s:
            assert r > 1.0 / 1.05  # the shortest time that keeps to the limits, to 2 %
    assert timeline.segments[1].motion_s > base.segments[1].motion_s
    # Generous limits leave the plan's durations alone.
    relaxed = TimelineOptions(max_tcp_speed_m_s=10.0, max_tcp_rate_rad_s=10.0)
    timeline, _ = MakeProMPTrajectorySource(plan, relaxed)
    assert [t.motion_s for t in timeline.segments] == [
        t.motion_s for t in PlanTimeline(plan, relaxed).segments
    ]


def test_carries_are_lifted_clear_of_the_obstacle():
    """A level board carried low across the obstacle (0.12 m box at x = 0.6 m) along a
    straight path (a ProMP of straight demonstrations): the path is lifted by the smallest
    step that clears the box by board_clearance_m; a carry high above it is not lifted."""
    from bimanual.core.collision import WorkcellCollisionModel

    straight = HumanReachingModel(
        lift_height_m=(0.0, 0.0), lateral_curvature_m=0.0, via_offset_m=0.0
    )
    promp = ProMP.fit(synthetic_demonstrations(model=straight))
    model = WorkcellCollisionModel.from_scenario()
    options = PathOptions()
    X0 = np.eye(4)
    X0[:3, 3] = [0.6, -0.35, 0.135]  # beside the obstacle, 0.125 m above the table
    X1 = X0.copy()
    X1[1, 3] = 0.35
    flat = board_samples(promp, X0, X1, 2.0, options)
    assert board_clearance(flat.X, model.board_size, model.boxes).min() < 0.01
    lift = carry_lift(promp, X0, X1, model.board_size, model.boxes, options)
    assert 0.0 < lift <= options.max_lift_m
    lifted = board_samples(promp, X0, X1, 2.0, options, lift)
    assert board_clearance(lifted.X, model.board_size, model.boxes).min() >= 0.02 - 1e-6
    assert lifted.X[[0, -1], :3, 3] == pytest.approx(np.array([X0[:3, 3], X1[:3, 3]]))
    assert lifted.V[[0, -1]] == pytest.approx(np.zeros((2, 6)), abs=1e-9)
    # The smallest step that clears; the lift's velocity is the derivative of its height.
    lower = board_samples(promp, X0, X1, 2.0, options, lift - options.lift_step_m)
    assert board_clearance(lower.X, model.board_size, model.boxes).min() < 0.02
    dz = np.gradient(lifted.X[:, 2, 3] - flat.X[:, 2, 3], lifted.t)
    assert lifted.V[:, 5] - flat.V[:, 5] == pytest.approx(dz, abs=2e-3)
    high = X0.copy(), X1.copy()
    for X in high:
        X[2, 3] = 0.4
    assert carry_lift(promp, *high, model.board_size, model.boxes, options) == 0.0


def _flip_reach():
    """An arm whose TCP is to turn by exactly pi about its approach axis (a grasp of the
    other flip) with joint 7 near its lower limit: only +pi is within the joint limits."""
    X_WBase = WorkcellCollisionModel.from_scenario().X_WBase["right"]
    q0 = np.array([0.3, -0.4, 0.2, -2.2, 0.1, 1.9, -2.6])
    q1 = q0.copy()
    q1[6] += np.pi
    X0 = X_WBase @ kinematics.forward_kinematics(q0)
    X1 = X_WBase @ kinematics.forward_kinematics(q1)
    return X_WBase, q0, q1, X0, X1


def test_a_half_turn_of_the_hand_turns_the_way_the_joints_can():
    """A dual-quaternion path's way round a half turn is a toss-up; the reach's path turns
    the way the joints go (joint_turn), and an arm can follow it from its joints, not the
    other way round (joint 7 would pass its limit)."""
    X_WBase, q0, q1, X0, X1 = _flip_reach()
    assert rotation_angle(X0[:3, :3].T @ X1[:3, :3]) == pytest.approx(np.pi)
    turn = joint_turn(X_WBase, q0, q1, X0[:3, :3], X1[:3, :3])
    assert abs(turn) == pytest.approx(np.pi)
    path = imitation_samples(default_promp(), X0, X1, 3.0, PathOptions(), turn)
    assert path.X[-1] == pytest.approx(X1) and path.X[0] == pytest.approx(X0)
    # Half-way (progress 1/2 at t = T/2) the hand is where joint 7 half-way puts it.
    q_mid = q0.copy()
    q_mid[6] += np.pi / 2
    X_mid = X_WBase @ kinematics.forward_kinematics(q_mid)
    pose, _, _ = path.evaluate(1.5)
    R_mid = Rotation.from_quat(pose[3:], scalar_first=True).as_matrix()
    assert rotation_angle(R_mid.T @ X_mid[:3, :3]) < 1e-6
    assert pose[:3] == pytest.approx(X0[:3, 3], abs=1e-9)  # the TCP does not move
    assert follow_path(X_WBase, q0, path).limit_hit is None
    other = imitation_samples(
        default_promp(), X0, X1, 3.0, PathOptions(), turn - np.sign(turn) * 2 * np.pi
    )
    hit = follow_path(X_WBase, q0, other).limit_hit
    assert hit is not None and hit[1] == 6  # joint 7
    # The twist is the turn's: about the TCP's z, integrating to pi.
    w = path.V[:, :3]
    assert np.allclose(np.cross(w, X0[:3, 2]), 0.0, atol=1e-9)
    assert np.trapezoid(w @ X0[:3, 2], path.t) == pytest.approx(turn, rel=1e-3)


def test_joint_space_reach_parts_follow_the_joints():
    """reach_path="joint": the middle part is the forward kinematics of the joints moving
    straight between the plan's positions (within their limits by construction); its
    ends are the retreat and pre-grasp poses exactly and its twists the derivatives."""
    X_WBase, q0, q1, X0, X1 = _flip_reach()
    joints = ReachJoints(X_WBase, q0, q1)
    path = _reach_middle(default_promp(), X0, X1, 2.0, PathOptions(reach_path="joint"), joints)
    assert path.X[0] == pytest.approx(X0) and path.X[-1] == pytest.approx(X1)
    f = follow_path(X_WBase, q0, path)
    assert f.limit_hit is None
    mid = len(path.t) // 2
    h = path.t[mid + 1] - path.t[mid - 1]
    v = (path.X[mid + 1, :3, 3] - path.X[mid - 1, :3, 3]) / h
    assert v == pytest.approx(path.V[mid, 3:], abs=1e-3 + 1e-2 * np.abs(path.V[mid]).max())
    with pytest.raises(ValueError, match="reach_path"):
        PathOptions(reach_path="straight")


def test_a_carried_board_turns_about_its_centre():
    """The board's origin follows the imitation path of the translation and the board
    turns about one fixed axis, the shorter way, monotonically."""
    X0 = np.eye(4)
    X0[:3, 3] = [0.5, 0.0, 0.3]
    X1 = X0.copy()
    X1[:3, :3] = Rotation.from_rotvec([0.0, 0.9, 0.4]).as_matrix()
    X1[:3, 3] = [0.45, 0.1, 0.4]
    path = board_samples(default_promp(), X0, X1, 2.0, PathOptions())
    rel = Rotation.from_matrix(np.einsum("ji,njk->nik", X0[:3, :3], path.X[:, :3, :3]))
    rv = rel.as_rotvec()
    angle = np.linalg.norm(rv, axis=1)
    axis = rv[angle > 1e-6] / angle[angle > 1e-6, None]
    assert np.allclose(axis, [0.0, 0.9, 0.4] / np.linalg.norm([0.0, 0.9, 0.4]), atol=1e-9)
    assert np.all(np.diff(angle) >= -1e-12) and angle[-1] == pytest.approx(np.hypot(0.9, 0.4))
    translation = imitation_samples(
        default_promp(), X0 @ np.diag([1, 1, 1, 1.0]), X1, 2.0, PathOptions(), 0.0
    )
    assert path.X[:, :3, 3] == pytest.approx(translation.X[:, :3, 3], abs=1e-9)


@pytest.mark.slow
def test_motions_keep_the_joints_within_their_speed_limit(plan):
    """Every carry and reach gets at least the time the joints need along its path (from
    the plan's joint positions) at max_joint_speed_scale of the Panda's limits."""
    options = TimelineOptions(max_joint_speed_scale=0.2)
    timeline, source = MakeProMPTrajectorySource(plan, options)
    fast, _ = MakeProMPTrajectorySource(plan, TimelineOptions(max_joint_speed_scale=10.0))
    longer = 0
    for timing in timeline.segments:
        if timing.kind not in ("carry", "reach"):
            continue
        start = timeline.configuration_before(timing.index)
        arms = plan.segments[timing.index].holding() if timing.kind == "carry" else (timing.arm,)
        paths = {a: source.path(timing.index, a) for a in arms}
        r = joint_speed_ratio(paths, start.q, plan.X_WBase, options)
        assert r <= 1.0 + 0.05, timing
        longer += timing.motion_s > fast.segments[timing.index].motion_s + 1e-6
    assert longer >= 1  # the limit made some motion longer


def test_carry_hold_wrenches_balance_the_weight_along_the_path(plan):
    """Along a carry the schedule's wrenches balance the board's weight at the board's
    pose on its path at every instant (the ends' certificates would not, between them)
    and equal the certificates at both ends."""
    timeline, source = MakeProMPTrajectorySource(plan)
    schedule = HoldWrenchSchedule(timeline, source.CarryWrenches())
    k = next(t.index for t in timeline.segments if t.kind == "carry")
    timing = timeline.segments[k]
    seg = plan.segments[k]
    mass = plan.task.board.mass_kg
    for tau in np.linspace(0.0, timing.motion_s, 17):
        w = schedule.wrenches(timing.start_s + tau)
        pose, _, _ = source.Evaluate(timing.start_s + tau, k, "left")
        X_WG = {"left": pose_from_vector(pose)}
        X_WB = X_WG["left"] @ np.linalg.inv(seg.grasp["left"].X_BG)
        total = gravity_wrench(mass).copy()
        for arm in ARMS:
            X = X_WB @ seg.grasp[arm].X_BG
            R = X[:3, :3]
            total += shift_matrix(X[:3, 3], X_WB[:3, 3]) @ np.r_[R @ w[arm][:3], R @ w[arm][3:]]
        assert np.abs(total).max() < 0.05, tau  # [N, N m]; the path is interpolated
    end = schedule.wrenches(timing.start_s + timing.motion_s + 0.1)
    cert = seg.stability[0].w_G
    for arm in ARMS:
        assert end[arm] == pytest.approx(np.asarray(cert[arm]), abs=1e-9)


def test_a_carry_through_the_obstacle_is_reported():
    """A carry whose end pose puts the board into the obstacle cannot be lifted clear (a
    lift leaves the ends in place): the source says so, naming the segment and box."""
    scenario = load_scenario()
    task = Task(
        BoardSpec(),
        None,
        (Operation("d", "drill", [0.1, 0.05, 0.01], [0, 0, -18.0], [0, 0, -1.0], 0.4),),
    )
    X1 = scenario.board.initial_pose().GetAsMatrix4().copy()
    X1[:3, 3] = [0.6, 0.0, 0.125]  # the board's underside 5 mm into the obstacle's top
    bad = hold_plan(scenario, task, carry_to=X1, carry_s=2.0)
    model = WorkcellCollisionModel.from_scenario(scenario)
    _, source = MakeProMPTrajectorySource(bad, collision_model=model)
    text = " ".join(source.warnings())
    assert "segment 0 (carry)" in text and "into the obstacle" in text
    good = hold_plan(scenario, task)
    _, source = MakeProMPTrajectorySource(good, collision_model=model)
    assert source.warnings() == []
