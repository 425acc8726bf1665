"""QPController as a single System: ports, one discrete update, convergence when the state
follows the command, initialisation, failures."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, Multiplexer

from bimanual.core import kinematics as K
from bimanual.core.collision import WorkcellCollisionModel
from bimanual.core.qp import QPParams
from bimanual.hold import DefaultHoldGrasps
from bimanual.scenario import load_scenario
from bimanual.systems.qp_controller import QPController, pose_from_vector

ARMS = ("left", "right")
SCENARIO = load_scenario()
MODEL = WorkcellCollisionModel.from_scenario(SCENARIO)
X_WB0 = SCENARIO.board.initial_pose()


def hold_configuration():
    grasps = DefaultHoldGrasps(SCENARIO)
    q = []
    for arm, name in zip(ARMS, SCENARIO.arms, strict=True):
        X = np.linalg.inv(MODEL.X_WBase[arm]) @ X_WB0.GetAsMatrix4() @ grasps[name].X_BG
        qa, ok = K.best_ik(X)
        assert ok
        q.append(qa)
    return q


def tcp_pose(arm, q):
    return MODEL.X_WBase[arm] @ K.forward_kinematics(q)


def pose_vector(X):
    X = RigidTransform(X)
    return np.r_[X.translation(), X.rotation().ToQuaternion().wxyz()]


def board_vector(X_WB=X_WB0):
    return np.r_[X_WB.rotation().ToQuaternion().wxyz(), X_WB.translation(), np.zeros(6)]


def fix_inputs(system, context, q, poses, grasp=(1.0, 1.0), tube=(0.05, 0.02)):
    for i, arm in enumerate(ARMS):
        system.GetInputPort(f"{arm}.state").FixValue(context, np.r_[q[i], np.zeros(7)])
        system.GetInputPort(f"{arm}.pose_desired").FixValue(context, pose_vector(poses[arm]))
        system.GetInputPort(f"{arm}.twist_desired").FixValue(context, np.zeros(6))
        system.GetInputPort(f"{arm}.tube").FixValue(context, np.array(tube))
    system.GetInputPort("grasp_state").FixValue(context, np.array(grasp, dtype=float))
    system.GetInputPort("board_state").FixValue(context, board_vector())


def test_ports():
    system = QPController(MODEL)
    sizes = {
        "left.state": 14, "right.state": 14, "left.pose_desired": 7, "right.pose_desired": 7,
        "left.twist_desired": 6, "right.twist_desired": 6, "left.tube": 2, "right.tube": 2,
        "left.posture_desired": 7, "right.posture_desired": 7,
        "left.posture_velocity_desired": 7, "right.posture_velocity_desired": 7,
        "grasp_state": 2, "board_state": 13, "finger_openings": 2, "grasp_relative_pose": 7,
    }  # fmt: skip
    assert {system.get_input_port(i).get_name(): system.get_input_port(i).size()
            for i in range(system.num_input_ports())} == sizes  # fmt: skip
    outputs = {
        system.get_output_port(i).get_name(): system.get_output_port(i).size()
        for i in range(system.num_output_ports())
    }
    assert outputs == {
        "left.position_commanded": 7, "left.velocity_commanded": 7,
        "right.position_commanded": 7, "right.velocity_commanded": 7, "qp_status": 3,
    }  # fmt: skip
    # Outputs depend on the state only: no direct feedthrough, no algebraic loops.
    assert not any(
        system.HasDirectFeedthrough(i, o)
        for i in range(system.num_input_ports())
        for o in range(system.num_output_ports())
    )
    assert system.qp().params.dt == system.period_s() == 0.01
    assert QPController(MODEL, QPParams(dt=0.5), period_s=0.02).qp().params.dt == 0.02


def test_pose_from_vector():
    R = RotationMatrix(RollPitchYaw(0.3, -0.2, 1.1))
    x = np.r_[[0.1, 0.2, 0.3], 2.0 * R.ToQuaternion().wxyz()]  # not normalised
    X = pose_from_vector(x)
    np.testing.assert_allclose(X[:3, :3], R.matrix(), atol=1e-12)
    np.testing.assert_allclose(X[:3, 3], [0.1, 0.2, 0.3])
    assert pose_from_vector(np.r_[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]) is None
    assert pose_from_vector(np.r_[np.nan, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]) is None


def test_one_discrete_update():
    """One tick with fixed inputs: finite outputs, q_cmd advanced by qdot dt, status."""
    system = QPController(MODEL)
    context = system.CreateDefaultContext()
    q = hold_configuration()
    poses = {a: tcp_pose(a, q[i]) for i, a in enumerate(ARMS)}
    for a in ARMS:
        poses[a][:3, 3] += [0.0, 0.0, 0.01]  # lift the board 1 cm
    fix_inputs(system, context, q, poses)
    system.SetInitialPositions(context, q[0], q[1])
    update = system.EvalUniquePeriodicDiscreteUpdate(context)
    q_new = update.get_vector(0).CopyToVector()
    qdot = update.get_vector(1).CopyToVector()
    status = update.get_vector(2).CopyToVector()
    assert np.all(np.isfinite(q_new)) and np.all(np.isfinite(qdot))
    np.testing.assert_allclose(q_new, np.r_[q[0], q[1]] + qdot * 0.01, atol=1e-15)
    assert np.abs(qdot).max() > 0  # it moves
    assert status[0] == 1.0 and status[1] == 0.0 and np.isfinite(status[2])
    # The TCPs start upward.
    for i, arm in enumerate(ARMS):
        assert tcp_pose(arm, q_new[7 * i : 7 * i + 7])[2, 3] > poses[arm][2, 3] - 0.01
    context.SetDiscreteState(update)
    # Between ticks the command moves along the line into q_new at qdot (discrete state,
    # updated every 2 ms): at the tick (t = 0) it is still q, 6 ms on 60 % of the way.
    np.testing.assert_allclose(
        system.GetOutputPort("left.position_commanded").Eval(context), q[0], atol=1e-15
    )
    np.testing.assert_allclose(
        system.Position(context, 0.006)[:7], q[0] + 0.6 * (q_new[:7] - q[0]), atol=1e-12
    )
    context.SetTime(0.006)
    interpolated = system.EvalUniquePeriodicDiscreteUpdate(context)
    np.testing.assert_allclose(
        interpolated.get_vector(7).CopyToVector()[:7],
        q[0] + 0.6 * (q_new[:7] - q[0]),
        atol=1e-12,
    )
    assert np.array_equal(interpolated.get_vector(0).CopyToVector(), q_new)  # no tick
    assert np.array_equal(system.GetOutputPort("right.velocity_commanded").Eval(context), qdot[7:])
    assert np.array_equal(system.GetOutputPort("qp_status").Eval(context), status)
    # The acceleration lead: a / kp on top (a = qdot / dt, from rest).
    lead = QPController(MODEL, acceleration_lead_s2=1.0 / 900.0)
    lead_context = lead.CreateDefaultContext()
    lead_context.SetDiscreteState(update)
    accel = update.get_vector(6).CopyToVector()
    np.testing.assert_allclose(accel, qdot / 0.01, atol=1e-9)
    np.testing.assert_allclose(
        lead.Position(lead_context, 0.006)[:7],
        q[0] + 0.6 * (q_new[:7] - q[0]) + accel[:7] / 900.0,
        atol=1e-12,
    )
    # Without interpolation: q_new all along.
    plain = QPController(MODEL, interpolate=False)
    plain_context = plain.CreateDefaultContext()
    plain_context.SetDiscreteState(update)
    assert np.array_equal(plain.Position(plain_context, 0.006)[:7], q_new[:7])


def _closed_loop(grasp=(1.0, 1.0)):
    """The controller with each arm's state taken from its own command (perfect
    tracking): position_commanded and velocity_commanded muxed into {arm}.state."""
    builder = DiagramBuilder()
    system = builder.AddSystem(QPController(MODEL))
    q = hold_configuration()
    goal = {a: tcp_pose(a, q[i]) for i, a in enumerate(ARMS)}
    lift = RigidTransform(RollPitchYaw(0.0, 0.0, 0.15), [0.03, 0.02, 0.05])
    for a in ARMS:  # the whole board moves: both goals by the same rigid motion
        goal[a] = (
            RigidTransform(X_WB0.translation()) @ lift @ RigidTransform(-X_WB0.translation())
        ).GetAsMatrix4() @ goal[a]
    for arm in ARMS:
        mux = builder.AddSystem(Multiplexer([7, 7]))
        builder.Connect(system.GetOutputPort(f"{arm}.position_commanded"), mux.get_input_port(0))
        builder.Connect(system.GetOutputPort(f"{arm}.velocity_commanded"), mux.get_input_port(1))
        builder.Connect(mux.get_output_port(), system.GetInputPort(f"{arm}.state"))
        for name, value in (
            ("pose_desired", pose_vector(goal[arm])),
            ("twist_desired", np.zeros(6)),
            ("tube", np.array([0.05, 0.02])),
        ):
            src = builder.AddSystem(ConstantVectorSource(value))
            builder.Connect(src.get_output_port(), system.GetInputPort(f"{arm}.{name}"))
    for name, value in (("grasp_state", np.array(grasp)), ("board_state", board_vector())):
        src = builder.AddSystem(ConstantVectorSource(value))
        builder.Connect(src.get_output_port(), system.GetInputPort(name))
    diagram = builder.Build()
    return diagram, system, q, goal


def test_tracking_converges_when_the_state_follows_the_command():
    diagram, system, q, goal = _closed_loop()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    system.SetInitialPositions(system.GetMyMutableContextFromRoot(context), q[0], q[1])
    simulator.AdvanceTo(2.5)
    sc = system.GetMyContextFromRoot(context)
    status = system.GetOutputPort("qp_status").Eval(sc)
    assert status[0] == 1.0 and status[1] == 0.0, system.failures()
    rel0 = np.linalg.inv(tcp_pose("left", q[0])) @ tcp_pose("right", q[1])
    q_end = [system.GetOutputPort(f"{a}.position_commanded").Eval(sc) for a in ARMS]
    for i, arm in enumerate(ARMS):
        X = tcp_pose(arm, q_end[i])
        assert np.linalg.norm(X[:3, 3] - goal[arm][:3, 3]) < 2e-3, arm
        R_err = RotationMatrix(X[:3, :3].T @ goal[arm][:3, :3])
        assert R_err.ToAngleAxis().angle() < 5e-3
    rel = np.linalg.inv(tcp_pose("left", q_end[0])) @ tcp_pose("right", q_end[1])
    assert np.linalg.norm(rel[:3, 3] - rel0[:3, 3]) < 5e-4  # held rigidly all along


def test_initialisation_takes_the_measured_state_unless_set():
    diagram, system, q, _ = _closed_loop()
    # Not set: q_cmd starts at the measured state, which here is q_cmd itself (zeros).
    simulator = Simulator(diagram)
    sc = system.GetMyContextFromRoot(simulator.get_context())
    simulator.Initialize()
    assert np.array_equal(system.GetOutputPort("left.position_commanded").Eval(sc), np.zeros(7))
    # With fixed state inputs the measured positions are taken.
    system = QPController(MODEL)
    context = system.CreateDefaultContext()
    poses = {a: tcp_pose(a, q[i]) for i, a in enumerate(ARMS)}
    fix_inputs(system, context, q, poses)
    simulator = Simulator(system, context)
    simulator.Initialize()
    np.testing.assert_array_equal(
        system.GetOutputPort("right.position_commanded").Eval(context), q[1]
    )
    # Set explicitly: kept.
    context = system.CreateDefaultContext()
    fix_inputs(system, context, q, poses)
    system.SetInitialPositions(context, q[0] + 0.01, q[1])
    simulator = Simulator(system, context)
    simulator.Initialize()
    np.testing.assert_array_equal(
        system.GetOutputPort("left.position_commanded").Eval(context), q[0] + 0.01
    )
    with pytest.raises(ValueError, match="7 finite"):
        system.SetInitialPositions(context, q[0][:6], q[1])


def test_a_failed_tick_holds_and_is_logged():
    system = QPController(MODEL)
    context = system.CreateDefaultContext()
    q = hold_configuration()
    poses = {a: tcp_pose(a, q[i]) for i, a in enumerate(ARMS)}
    fix_inputs(system, context, q, poses)
    system.GetInputPort("left.pose_desired").FixValue(context, np.zeros(7))  # no quaternion
    simulator = Simulator(system, context)
    system.SetInitialPositions(context, q[0], q[1])
    simulator.AdvanceTo(0.025)  # ticks at 0, 0.01, 0.02
    status = system.GetOutputPort("qp_status").Eval(context)
    assert status[0] == 0.0 and status[1] == 3.0 and np.isfinite(status).all()
    assert [t for t, _ in system.failures()] == pytest.approx([0.0, 0.01, 0.02])
    assert all("left.pose_desired" in reason for _, reason in system.failures())
    np.testing.assert_array_equal(
        system.GetOutputPort("left.position_commanded").Eval(context), q[0]
    )
    np.testing.assert_array_equal(system.GetOutputPort("left.velocity_commanded").Eval(context), 0)
    # A NaN in the twist fails in the QP itself, with its reason.
    system.GetInputPort("left.pose_desired").FixValue(context, pose_vector(poses["left"]))
    system.GetInputPort("right.twist_desired").FixValue(context, np.full(6, np.nan))
    simulator.AdvanceTo(0.035)
    assert system.failures()[-1][1] == "non-finite input"
    assert np.isfinite(system.GetOutputPort("right.velocity_commanded").Eval(context)).all()
    # Recovers when the inputs are good again.
    system.GetInputPort("right.twist_desired").FixValue(context, np.zeros(6))
    simulator.AdvanceTo(0.045)
    assert system.GetOutputPort("qp_status").Eval(context)[0] == 1.0


def test_a_failed_tick_brakes_within_the_acceleration_limits():
    """After motion, a failed tick does not stop dead (which would ask the PID for torques
    far beyond the limits): qdot shrinks by one factor, each joint by at most a_max dt."""
    system = QPController(MODEL)
    a_dt = np.tile(system.qp().params.a_max, 2) * 0.01
    qdot_prev = np.linspace(-0.6, 0.5, 14)
    qdot = system.BrakingVelocities(qdot_prev)
    assert np.all(np.abs(qdot - qdot_prev) <= a_dt + 1e-12)
    assert np.any(np.isclose(np.abs(qdot - qdot_prev), a_dt))  # as fast as allowed
    alpha = qdot / qdot_prev
    assert np.allclose(alpha, alpha[0]) and 0.0 < alpha[0] < 1.0  # direction kept
    slow = np.full(14, 1e-3)  # within one tick's braking: stops
    assert np.array_equal(system.BrakingVelocities(slow), np.zeros(14))
    assert np.array_equal(system.BrakingVelocities(np.full(14, np.nan)), np.zeros(14))
    # In a tick: moving, then an input that fails; the command keeps moving, slower.
    context = system.CreateDefaultContext()
    q = hold_configuration()
    poses = {a: tcp_pose(a, q[i]) for i, a in enumerate(ARMS)}
    fix_inputs(system, context, q, poses)
    system.SetInitialPositions(context, q[0], q[1])
    context.get_mutable_discrete_state(1).SetFromVector(qdot_prev)
    context.get_mutable_discrete_state(5).SetFromVector([1.0, 1.0])  # held before the tick
    system.GetInputPort("left.pose_desired").FixValue(context, np.zeros(7))
    update = system.EvalUniquePeriodicDiscreteUpdate(context)
    np.testing.assert_allclose(update.get_vector(1).CopyToVector(), qdot)
    np.testing.assert_allclose(
        update.get_vector(0).CopyToVector(), np.r_[q[0], q[1]] + 0.01 * qdot, atol=1e-15
    )


def test_a_weld_switching_on_reseats_the_command_and_the_grasps_fix_the_relative_pose():
    """When the right arm's weld switches on, its q_cmd becomes its measured joint
    positions (the weld holds the hand there), and with ``grasp_relative_pose`` connected
    the cooperative constraint keeps that pose, not the one latched from the command."""
    system = QPController(MODEL)
    context = system.CreateDefaultContext()
    q = hold_configuration()
    poses = {a: tcp_pose(a, q[i]) for i, a in enumerate(ARMS)}
    fix_inputs(system, context, q, poses, grasp=(1.0, 0.0))
    stale = q[1] + 0.003  # where the approach left the command
    system.SetInitialPositions(context, q[0], stale)
    simulator = Simulator(system, context)
    simulator.AdvanceTo(0.015)  # initialised with the right arm free; one tick
    q_cmd = system.GetOutputPort("right.position_commanded").Eval(context)
    assert np.abs(q_cmd - q[1]).max() > 1e-3
    system.GetInputPort("grasp_state").FixValue(context, np.array([1.0, 1.0]))
    X_LR = np.linalg.inv(poses["left"]) @ poses["right"]
    X_LR[:3, 3] += [0.0, 0.0, 0.002]  # the grasps' relative pose: 2 mm off the measured
    system.GetInputPort("grasp_relative_pose").FixValue(context, pose_vector(X_LR))
    simulator.AdvanceTo(0.025)  # the tick at 0.02 sees the weld on
    q_cmd = system.GetOutputPort("right.position_commanded").Eval(context)
    assert np.abs(q_cmd - q[1]).max() < 2e-3  # reseated at the measured q (then moved)
    simulator.AdvanceTo(1.0)
    q_end = [
        system.GetMyContextFromRoot(context).get_discrete_state(0).value()[7 * i : 7 * i + 7]
        for i in range(2)
    ]
    rel = np.linalg.inv(tcp_pose("left", q_end[0])) @ tcp_pose("right", q_end[1])
    np.testing.assert_allclose(rel[:3, 3], X_LR[:3, 3], atol=2e-4)
