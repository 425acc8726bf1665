"""The plan timeline and the GraspPlanner alone: windows, weld events, fingers, and hold
wrenches that always balance the board; the HoldFeedforward's J^T w."""

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator

from bimanual.core import kinematics
from bimanual.core.collision import WorkcellCollisionModel
from bimanual.core.grasps import GripperModel, edge_grasp
from bimanual.core.plan import ArmGrasp, Certificate, Configuration, Plan, PlanError, Segment
from bimanual.core.stability import check_stability
from bimanual.core.statics import gravity_wrench, shift_matrix
from bimanual.core.tasks import BoardSpec, Operation, Task
from bimanual.hold import HoldFeedforwardTorques
from bimanual.scenario import load_scenario
from bimanual.station import MakeBimanualStation
from bimanual.systems.grasp_planner import (
    OPEN_OPENING_M,
    GraspPlanner,
    PlanTimeline,
    TimelineOptions,
    box_weighted_hold_wrenches,
    least_norm_hold_wrenches,
)
from bimanual.systems.hold_feedforward import HoldFeedforward
from bimanual.systems.qp_controller import pose_from_vector

ARMS = ("left", "right")
THICKNESS = 0.02


def _task() -> Task:
    ops = (
        Operation("drill0", "drill", [0.1, 0.05, 0.01], [0.0, 0.0, -18.0], [0.0, 0.0, -1.0], 1.0),
        Operation("cut0-00", "cut", [-0.1, 0.0, 0.01], [0.0, 30.0, -10.0], [0.0, 0.0, 0.0], 0.8),
    )
    return Task(BoardSpec(), None, ops)


def certificate(X_WB, grasps, q, X_WBase, mass_kg, op=None) -> Certificate:
    """The stability certificate of the arms that hold (``grasps[arm]`` not None) at board
    pose X_WB and joints q, under gravity and the operation ``op`` (None: gravity alone)."""
    arms = [a for a in ARMS if grasps[a] is not None]
    r = check_stability(
        X_WB,
        [grasps[a] for a in arms],
        [q[a] for a in arms],
        [X_WBase[a] for a in arms],
        mass_kg,
        None if op is None else op.wrench_B(),
    )
    return Certificate(
        None if op is None else op.id,
        r.u,
        {a: (r.w_G[arms.index(a)] if a in arms else None) for a in ARMS},
        {a: (r.tau[arms.index(a)] if a in arms else None) for a in ARMS},
    )


def regrasp_plan(with_op_certificates: bool = True) -> Plan:
    """Two-arm hold; the right arm lets go, reaches and takes another grasp; both operations;
    a two-arm carry to a raised pose. Certificates from the stability LP."""
    scenario = load_scenario()
    task = _task()
    size = task.board.size_m
    g_left = edge_grasp(size, "+x", 0.0, "a")
    g_right = edge_grasp(size, "-x", 0.0, "b")
    g_right2 = edge_grasp(size, "-x", 0.1, "b")
    X_WBase = {a: WorkcellCollisionModel.from_scenario(scenario).X_WBase[a] for a in ARMS}
    X_WB0 = scenario.board.initial_pose().GetAsMatrix4()
    X_WB1 = X_WB0.copy()
    X_WB1[:3, 3] += [0.0, 0.03, 0.05]

    def ik(arm, X_WB, grasp):
        q, ok = kinematics.best_ik(np.linalg.inv(X_WBase[arm]) @ X_WB @ grasp.X_BG)
        assert ok
        return q

    def cert(X_WB, grasps, q, op=None):
        return certificate(X_WB, grasps, q, X_WBase, task.board.mass_kg, op)

    def config(X_WB, grasps, q, kind=None, ops=(), duration=0.0, op_certs=False):
        held = {a: (None if g is None else ArmGrasp(g.id, g.X_BG)) for a, g in grasps.items()}
        if op_certs:
            certs = [cert(X_WB, grasps, q, op) for op in task.operations if op.id in ops]
        else:
            certs = [cert(X_WB, grasps, q)] if any(g is not None for g in grasps.values()) else []
        if kind is None:
            return Configuration(X_WB, held, dict(q), certs)
        return Segment(
            X_WB, held, dict(q), certs, kind=kind, operations=list(ops), duration_s=duration
        )

    q0 = {"left": ik("left", X_WB0, g_left), "right": ik("right", X_WB0, g_right)}
    q2 = {"left": q0["left"], "right": ik("right", X_WB0, g_right2)}
    two = {"left": g_left, "right": g_right}
    one = {"left": g_left, "right": None}
    two2 = {"left": g_left, "right": g_right2}
    q3 = {"left": ik("left", X_WB1, g_left), "right": ik("right", X_WB1, g_right2)}
    segments = [
        config(X_WB0, one, q0, "release", duration=0.5),
        config(X_WB0, one, q2, "reach", duration=2.0),
        config(X_WB0, two2, q2, "grasp", duration=0.5),
        config(
            X_WB0,
            two2,
            q2,
            "operate",
            ops=[op.id for op in task.operations],
            duration=1.8,
            op_certs=with_op_certificates,
        ),
        config(X_WB1, two2, q3, "carry", duration=2.0),
    ]
    w_min, w_max = GripperModel().wrench_box()
    return Plan(
        task=task,
        X_WBase=X_WBase,
        w_min=w_min,
        w_max=w_max,
        tau_max=np.array([87.0] * 4 + [12.0] * 3),
        initial=config(X_WB0, two, q0),
        segments=segments,
        stats={"planning_time_s": 1.5},
    )


@pytest.fixture(scope="module")
def plan():
    return regrasp_plan()


@pytest.fixture(scope="module")
def planner(plan):
    return GraspPlanner(plan)


# Timeline --------------------------------------------------------------------------------


def test_timeline_windows_and_weld_events(plan):
    o = TimelineOptions()
    tl = PlanTimeline(plan, o)
    release, reach, grasp, operate, carry = tl.segments
    assert (release.start_s, release.weld_off_s) == (0.0, pytest.approx(o.load_transfer_s))
    assert release.end_s == pytest.approx(o.load_transfer_s + 0.5)
    assert reach.duration_s == pytest.approx(2.0 + o.settle_s)
    assert reach.motion_s == pytest.approx(2.0) and reach.arm == "right"
    assert grasp.duration_s == pytest.approx(o.grasp_s) and grasp.arm == "right"
    assert operate.duration_s == pytest.approx(1.0 + 0.8)
    assert carry.start_s == pytest.approx(operate.end_s)
    assert tl.end_s == pytest.approx(carry.end_s)
    # Back to back.
    for a, b in zip(tl.segments[:-1], tl.segments[1:], strict=True):
        assert b.start_s == a.end_s
    # The operations run back to back inside the operate segment; execution ends with them.
    assert tl.operations == (0, 1)
    assert tl.operation_windows == pytest.approx(
        np.array([[operate.start_s, operate.start_s + 1.0], [operate.start_s + 1.0, operate.end_s]])
    )
    assert tl.execution_end_s == pytest.approx(operate.end_s)
    assert tl.weld_events == (
        (pytest.approx(release.weld_off_s), "right", "-x/+0.000/b", False),
        (pytest.approx(grasp.end_s), "right", "-x/+0.100/b", True),
    )
    assert tl.welds_at(0.0) == {"left": "+x/+0.000/a", "right": "-x/+0.000/b"}
    assert tl.welds_at(release.weld_off_s)["right"] is None
    assert tl.welds_at(grasp.end_s - 1e-6)["right"] is None
    assert tl.welds_at(grasp.end_s)["right"] == "-x/+0.100/b"
    assert [tl.segment_at(t) for t in (0.0, reach.start_s + 0.1, 1e3)] == [0, 1, 4]


def test_timeline_rejects_inconsistent_plans(plan):
    bad = regrasp_plan()
    bad.segments[0].kind = "carry"  # drops the right grasp without a release
    with pytest.raises(PlanError, match="only release and grasp"):
        PlanTimeline(bad)
    bad = regrasp_plan()
    bad.segments[3].operations = ["cut0-00", "drill0"]  # out of the task's order
    with pytest.raises(PlanError, match="out of the task's order"):
        PlanTimeline(bad)
    bad = regrasp_plan()
    bad.segments[3].operations = ["drill9"]
    with pytest.raises(PlanError, match="not in the task"):
        PlanTimeline(bad)


def test_performed_task_keeps_the_plan_operations(plan):
    partial = regrasp_plan()
    partial.segments[3].operations = ["cut0-00"]
    tl = PlanTimeline(partial)
    assert [op.id for op in tl.performed_task().operations] == ["cut0-00"]
    assert tl.operations == (1,)


# The System ------------------------------------------------------------------------------


def _outputs(planner, t):
    simulator = Simulator(planner)
    simulator.AdvanceTo(t)  # runs the discrete updates of the finger commands
    context = simulator.get_context()
    return {
        name: planner.GetOutputPort(name).Eval(context)
        for name in (
            "grasp_state",
            "segment",
            "left.gripper_opening",
            "right.gripper_opening",
            "left.hold_wrench",
            "right.hold_wrench",
            "finger_openings",
            "grasp_relative_pose",
        )
    }


def test_ports(planner):
    assert planner.num_input_ports() == 0
    names = [planner.get_output_port(i).get_name() for i in range(planner.num_output_ports())]
    assert names == [
        "grasp_state",
        "segment",
        "left.gripper_opening",
        "right.gripper_opening",
        "left.hold_wrench",
        "right.hold_wrench",
        "finger_openings",
        "grasp_relative_pose",
    ]


def test_grasp_state_segment_and_fingers_over_the_plan(planner):
    tl = planner.timeline()
    release, reach, grasp, operate, carry = tl.segments
    cases = [
        (0.1, [1, 1], 0, THICKNESS),  # load transfer: still welded, fingers closed
        (release.weld_off_s + 0.05, [1, 0], 0, OPEN_OPENING_M),  # let go: open
        (reach.start_s + 1.0, [1, 0], 1, OPEN_OPENING_M),
        (grasp.start_s + 0.05, [1, 0], 2, THICKNESS),  # closing, not yet welded
        (operate.start_s + 0.5, [1, 1], 3, THICKNESS),
        (carry.start_s + 1.0, [1, 1], 4, THICKNESS),
    ]
    for t, grasp_state, segment, right_opening in cases:
        out = _outputs(planner, t)
        assert out["grasp_state"] == pytest.approx(grasp_state), t
        assert out["segment"][0] == segment, t
        assert out["left.gripper_opening"][0] == pytest.approx(THICKNESS), t
        assert out["right.gripper_opening"][0] == pytest.approx(right_opening), t
        # The controller's collision model takes a hand that does not hold as open.
        expected = [THICKNESS if g else OPEN_OPENING_M for g in grasp_state]
        assert out["finger_openings"] == pytest.approx(expected), t
        # The relative pose the welds hold the TCPs in, while both hold.
        X = pose_from_vector(out["grasp_relative_pose"])
        if all(grasp_state):
            on = tl.welds_at(t)
            X_BG = {
                a: c.grasp[a].X_BG
                for c in (planner.plan().initial, *planner.plan().segments)
                for a in ARMS
                if c.grasp[a] is not None and c.grasp[a].id == on[a]
            }
            X_LR = np.linalg.inv(X_BG["left"]) @ X_BG["right"]
            assert X == pytest.approx(X_LR, abs=1e-12), t
        else:
            assert X is None, t


def _board_balance(plan, config, w_G, op_wrench_W):
    """Sum of the gripper wrenches (to the world, about the COM) + gravity + operation."""
    p_com = config.X_WB[:3, 3]
    total = gravity_wrench(plan.task.board.mass_kg) + op_wrench_W
    for arm in ARMS:
        g = config.grasp[arm]
        if g is None:
            assert np.allclose(w_G[arm], 0.0)
            continue
        X_WG = config.X_WB @ g.X_BG
        R = X_WG[:3, :3]
        w_W = np.r_[R @ w_G[arm][:3], R @ w_G[arm][3:]]
        total = total + shift_matrix(X_WG[:3, 3], p_com) @ w_W
    return total


@pytest.mark.parametrize("with_op_certificates", [True, False])
def test_hold_wrenches_balance_the_board_at_every_instant(with_op_certificates):
    """Outside carries, the hold wrenches balance gravity plus the force applied at that
    instant (certificates, or the least-norm split without them), ramps included."""
    plan = regrasp_plan(with_op_certificates)
    planner = GraspPlanner(plan)
    tl = planner.timeline()
    schedule = planner.hold_wrench_schedule()
    ramp = tl.options.force_ramp_s
    for timing in tl.segments:
        if timing.kind == "carry":
            continue
        start = timing.start_s if timing.kind != "release" else timing.weld_off_s
        # During a release's load transfer the weld still holds with two arms.
        for t in np.linspace(start, timing.end_s - 1e-9, 37):
            k = tl.segment_at(t)
            config = plan.segments[k] if timing.kind != "grasp" else tl.configuration_before(k)
            op_wrench = np.zeros(6)
            windows = timing.operation_windows
            for h, (a, b) in zip(timing.operations, windows, strict=True):
                if a <= t < b:
                    s = min(1.0, (t - a) / ramp, (b - t) / ramp)
                    op_wrench = s * plan.task.operations[h].wrench_W(config.X_WB)
            if timing.kind not in ("release", "operate", "grasp") and t < start + 0.3:
                continue  # blending at a segment's start
            w = schedule.wrenches(t)
            assert _board_balance(plan, config, w, op_wrench) == pytest.approx(
                np.zeros(6), abs=1e-6
            ), (timing.kind, t)


def test_hold_wrenches_follow_the_certificates(plan, planner):
    tl = planner.timeline()
    schedule = planner.hold_wrench_schedule()
    release, reach, grasp, operate, carry = tl.segments
    init = plan.initial.stability[0].w_G
    one_arm = plan.segments[0].stability[0].w_G["left"]
    # Before the transfer: the initial two-arm certificate; after it, the left arm alone.
    w = schedule.wrenches(0.0)
    assert w["left"] == pytest.approx(init["left"]) and w["right"] == pytest.approx(init["right"])
    for t in (release.weld_off_s, reach.start_s + 1.0, grasp.end_s - 1e-6):
        w = schedule.wrenches(t)
        assert w["left"] == pytest.approx(one_arm) and w["right"] == pytest.approx(np.zeros(6))
    # Mid operation, ramp done: the operation's certificate.
    for h, (a, b) in enumerate(tl.operation_windows):
        w = schedule.wrenches(0.5 * (a + b))
        cert = plan.segments[3].stability[h].w_G
        assert w["left"] == pytest.approx(cert["left"]) and w["right"] == pytest.approx(
            cert["right"]
        )
    # The carry ends on its configuration's gravity certificate.
    w = schedule.wrenches(carry.end_s - 1e-6)
    end = plan.segments[4].stability[0].w_G
    assert w["left"] == pytest.approx(end["left"]) and w["right"] == pytest.approx(end["right"])
    # The port gives the same numbers.
    out = _outputs(planner, carry.end_s - 0.05)
    w = schedule.wrenches(carry.end_s - 0.05)
    assert out["left.hold_wrench"] == pytest.approx(w["left"])


def test_hold_wrenches_are_continuous(planner):
    """No steps: the largest change between samples 1 ms apart stays small."""
    schedule = planner.hold_wrench_schedule()
    t = np.arange(0.0, planner.timeline().end_s, 0.001)
    W = np.array([np.r_[schedule.wrenches(ti)["left"], schedule.wrenches(ti)["right"]] for ti in t])
    # 0.1 s force ramps of up to 50 N, 0.3 s transfers of ~25 N: below 1 N per ms.
    assert np.abs(np.diff(W, axis=0)).max() < 1.0


@pytest.mark.parametrize("compiled", [True, False])
def test_hold_feedforward_gives_the_torques_of_the_hold(plan, compiled):
    """J^T w of the least-norm wrenches equals bimanual.hold.HoldFeedforwardTorques (the
    plant's own Jacobians), compiled or with numpy, and the outputs are discrete state,
    refreshed at initialisation and every period."""
    scenario = load_scenario()
    config = plan.initial
    names = dict(zip(ARMS, scenario.arms, strict=True))
    grasps = {names[a]: edge_grasp(BoardSpec().size_m, *spec) for a, spec in
              (("left", ("+x", 0.0, "a")), ("right", ("-x", 0.0, "b")))}  # fmt: skip
    station = MakeBimanualStation(scenario, grasps={a: [g] for a, g in grasps.items()})

    expected = HoldFeedforwardTorques(
        station, RigidTransform(config.X_WB), grasps, {names[a]: config.q[a] for a in ARMS}
    )
    w = least_norm_hold_wrenches(config, plan.task.board.mass_kg)
    ff = HoldFeedforward(period_s=0.01, compiled=compiled)
    context = ff.CreateDefaultContext()
    for arm in ARMS:
        ff.GetInputPort(f"{arm}.state").FixValue(context, np.r_[config.q[arm], np.zeros(7)])
        ff.GetInputPort(f"{arm}.hold_wrench").FixValue(context, w[arm])
    assert ff.GetOutputPort("left.feedforward_torque").Eval(context) == pytest.approx(np.zeros(7))
    simulator = Simulator(ff, context)
    simulator.Initialize()  # the initialisation update
    for arm in ARMS:
        tau = ff.GetOutputPort(f"{arm}.feedforward_torque").Eval(context)
        assert tau == pytest.approx(expected[names[arm]], abs=1e-9)


def test_the_compiled_hold_torques_equal_the_numpy_jacobian_transpose():
    """_kernels.hold_torques against kinematics.pose_and_jacobian over random joints and
    wrenches, across the joint ranges."""
    from bimanual.core import _kernels, kinematics
    from bimanual.core.panda import Q_MAX, Q_MIN
    from bimanual.systems.hold_feedforward import DH_TABLE

    rng = np.random.default_rng(3)
    q = rng.uniform(Q_MIN, Q_MAX, (200, 7))
    w = rng.normal(scale=10.0, size=(200, 6))
    out = np.empty((200, 7))
    _kernels.hold_torques(q, w, DH_TABLE, out)
    X, J = kinematics.pose_and_jacobian(q)
    R = X[:, :3, :3]
    w_base = np.hstack([np.einsum("nij,nj->ni", R, w[:, :3]), np.einsum("nij,nj->ni", R, w[:, 3:])])
    expected = np.einsum("nji,nj->ni", J, w_base)
    assert np.abs(out - expected).max() < 1e-11 * max(1.0, np.abs(expected).max())


def test_box_weighted_hold_wrenches_balance_the_board_smoothly():
    """The carry's wrench split: in equilibrium with the weight at every pose, unique (the
    least squares in box units) and so continuous along a turning board, and for one
    gripper the only equilibrium."""
    plan = regrasp_plan()
    config = plan.initial
    X_BG = np.stack([config.grasp[a].X_BG for a in ARMS])
    scale = 0.5 * (plan.w_max - plan.w_min)
    angles = np.linspace(0.0, 1.2, 25)
    X_WB = np.repeat(config.X_WB[None], len(angles), axis=0)
    for i, a in enumerate(angles):  # tilt about the board's x axis
        c, s = np.cos(a), np.sin(a)
        X_WB[i, :3, :3] = config.X_WB[:3, :3] @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    w = box_weighted_hold_wrenches(X_WB, X_BG, plan.task.board.mass_kg, scale)
    for i in range(len(angles)):
        c_i = Configuration(X_WB[i], config.grasp, config.q)
        residual = _board_balance(plan, c_i, dict(zip(ARMS, w[i], strict=True)), np.zeros(6))
        assert np.abs(residual).max() < 1e-9
    weight = plan.task.board.mass_kg * 9.81
    step = angles[1] - angles[0]
    assert np.abs(np.diff(w, axis=0)).max() < weight * step  # Lipschitz: no jumps
    one = box_weighted_hold_wrenches(X_WB[:1], X_BG[:1], plan.task.board.mass_kg, scale)
    c_1 = Configuration(X_WB[0], {"left": config.grasp["left"], "right": None}, config.q)
    expected = least_norm_hold_wrenches(c_1, plan.task.board.mass_kg)["left"]
    assert one[0, 0] == pytest.approx(expected, abs=1e-9)
