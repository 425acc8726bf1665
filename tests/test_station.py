"""The station Diagram: ports, grasp welds, and short simulations of the board held."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator

from bimanual.core import kinematics, panda
from bimanual.core.grasps import edge_grasp
from bimanual.hold import (
    ArmConfigurationsForGrasps,
    DefaultHoldGrasps,
    HoldFeedforwardTorques,
    SimulateHold,
)
from bimanual.scenario import load_scenario
from bimanual.station import MakeBimanualStation


@pytest.fixture(scope="module")
def scenario():
    return load_scenario()


@pytest.fixture(scope="module")
def station(scenario):
    grasps = DefaultHoldGrasps(scenario)
    extra = edge_grasp(scenario.board.size_m, "+x", 0.1, "a")
    left, right = scenario.arms
    return MakeBimanualStation(
        scenario, grasps={left: [grasps[left], extra], right: [grasps[right]]}
    )


def test_ports_are_named_per_arm(station):
    inputs = {station.get_input_port(i).get_name() for i in range(station.num_input_ports())}
    outputs = {station.get_output_port(i).get_name() for i in range(station.num_output_ports())}
    for arm in ("panda_left", "panda_right"):
        for name in (
            "position_commanded",
            "velocity_commanded",
            "feedforward_torque",
            "gripper_position_commanded",
        ):
            assert f"{arm}.{name}" in inputs
        for name in (
            "position_measured",
            "velocity_estimated",
            "state_estimated",
            "torque_commanded",
            "gripper_state_measured",
        ):
            assert f"{arm}.{name}" in outputs
    assert "board.applied_spatial_force" in inputs
    assert {"board.state", "reaction_forces", "contact_results", "query_object"} <= outputs


def test_plant_is_discrete_sap_with_two_arms_and_a_free_board(station):
    plant = station.plant()
    assert plant.time_step() == pytest.approx(0.001)
    assert plant.get_discrete_contact_solver().name == "kSap"
    assert plant.num_positions() == 2 * 9 + 7
    assert station.board_body().is_floating_base_body()
    assert station.board_body().default_mass() == pytest.approx(2.4)
    assert station.X_WBase("panda_left").translation() == pytest.approx([0, 0.35, 0])
    assert station.X_WBase("panda_right").translation() == pytest.approx([0, -0.35, 0])


def test_grasp_welds_switch_per_arm(station):
    context = station.CreateDefaultContext()
    active = station.GetActiveGrasps(context)
    assert len(active["panda_left"]) == 2 and len(active["panda_right"]) == 1  # all start on
    station.SetActiveGrasps(context, {"panda_left": "+x/+0.100/a", "panda_right": None})
    assert station.GetActiveGrasps(context) == {"panda_left": ["+x/+0.100/a"], "panda_right": []}
    station.SetGraspActive(context, "panda_right", "-x/+0.000/b", True)
    assert station.GetActiveGrasps(context)["panda_right"] == ["-x/+0.000/b"]
    with pytest.raises(ValueError, match="no grasp"):
        station.SetGraspActive(context, "panda_right", "+y/+0.000/a", True)
    with pytest.raises(ValueError, match="unknown arm"):
        station.SetActiveGrasps(context, {"panda_middle": None})


def test_grasp_weld_frames_match_tcp(station, scenario):
    """With the arms at the IK of the grasps, the TCP frames coincide with X_WB X_BG."""
    X_WB = scenario.board.initial_pose()
    grasps = DefaultHoldGrasps(scenario)
    q = ArmConfigurationsForGrasps(station, X_WB, grasps)
    context = station.CreateDefaultContext()
    plant = station.plant()
    for arm in station.arms:
        station.SetArmPositions(context, arm, q[arm])
    plant_context = plant.GetMyContextFromRoot(context)
    for arm, grasp in grasps.items():
        tcp = plant.GetFrameByName("panda_hand_tcp", plant.GetModelInstanceByName(arm))
        X_WTcp = plant.CalcRelativeTransform(plant_context, plant.world_frame(), tcp)
        X_expected = X_WB @ RigidTransform(grasp.X_BG)
        assert X_WTcp.GetAsMatrix4() == pytest.approx(X_expected.GetAsMatrix4(), abs=1e-9)


def test_hold_feedforward_carries_half_the_weight(station, scenario):
    X_WB = scenario.board.initial_pose()
    grasps = DefaultHoldGrasps(scenario)
    q = ArmConfigurationsForGrasps(station, X_WB, grasps)
    tau = HoldFeedforwardTorques(station, X_WB, grasps, q)
    weight = scenario.board.mass_kg * 9.81
    for arm in station.arms:
        # Recover the TCP force from the torques: J^T w = tau with w = [0; f].
        J = kinematics.geometric_jacobian(q[arm])
        w = np.linalg.lstsq(J.T, tau[arm], rcond=None)[0]
        assert w[3:] == pytest.approx([0, 0, weight / 2], abs=1e-6)
        assert w[:3] == pytest.approx([0, 0, 0], abs=1e-6)


def test_command_inputs_are_optional(station, scenario):
    """Unconnected velocity, feed-forward and gripper inputs read as 0, 0, thickness."""
    context = station.CreateDefaultContext()
    q = panda.Q_READY
    for arm in station.arms:
        station.GetInputPort(f"{arm}.position_commanded").FixValue(context, q)
    station.SetActiveGrasps(context, {"panda_left": None, "panda_right": None})
    # The board rests on the table, clear of the obstacle.
    station.SetBoardPose(
        context, RigidTransform(RotationMatrix.MakeZRotation(np.pi / 2), [0.9, 0, 0.0101])
    )
    simulator = Simulator(station, context)
    simulator.AdvanceTo(0.5)
    assert station.GetArmPositions(context, "panda_left") == pytest.approx(q, abs=2e-3)
    state = station.GetOutputPort("panda_left.gripper_state_measured").Eval(context)
    assert np.all(np.isfinite(state))
    assert state[0] == pytest.approx(scenario.board.size_m[2], abs=0.01)


@pytest.mark.parametrize("feedforward, tolerance_m", [(True, 1e-4), (False, 2e-3)])
@pytest.mark.slow
def test_two_arm_hold_keeps_the_board_still(scenario, feedforward, tolerance_m):
    result = SimulateHold(scenario, duration_s=2.0, feedforward=feedforward)
    assert result.max_board_deviation_m < tolerance_m
    assert result.max_board_rotation_rad < 0.01
    assert result.max_torque_utilisation <= 1.0


@pytest.mark.slow
def test_one_arm_hold_after_release(scenario):
    result = SimulateHold(scenario, duration_s=3.0, release_arm="panda_right", release_at_s=1.5)
    assert result.one_arm_from_s == pytest.approx(1.5)
    assert result.max_board_deviation_m < 2e-3
    assert result.max_torque_utilisation <= 1.0
    # The holding arm now carries the whole board: more torque than in the two-arm hold.
    assert result.torque_utilisation_per_arm["panda_left"] > 0.5


def test_a_free_gripper_collides_with_the_board_only_once_its_filter_is_lifted(station, scenario):
    """The right hand, free (no weld), placed 5 cm into the board's edge: after a step no
    hand-board contact while its gripper is filtered against the board (as in a new
    context: the weld is the grasp), a contact of its hand once SetGripperBoardCollision
    lifts the filter. (A discrete plant reports the contacts of its last step.)"""
    left, right = scenario.arms
    grasps = DefaultHoldGrasps(scenario)
    X_WB = scenario.board.initial_pose()
    X_WG = X_WB @ RigidTransform(grasps[right].X_BG) @ RigidTransform([0.0, 0.0, 0.05])
    q, ok = kinematics.best_ik((station.X_WBase(right).inverse() @ X_WG).GetAsMatrix4())
    assert ok
    plant, board = station.plant(), station.board_body().index()
    found = {}
    for lifted in (False, True):
        simulator = Simulator(station)
        context = simulator.get_mutable_context()
        station.SetBoardPose(context, X_WB)
        station.SetArmPositions(context, right, q, 0.08)
        for arm in (left, right):
            station.GetInputPort(f"{arm}.position_commanded").FixValue(
                context, station.GetArmPositions(context, arm)
            )
        station.SetActiveGrasps(context, {left: None, right: None})
        station.SetGripperBoardCollision(context, right, lifted)
        simulator.AdvanceTo(0.002)
        results = station.GetOutputPort("contact_results").Eval(context)
        found[lifted] = set()
        for k in range(results.num_point_pair_contacts()):
            info = results.point_pair_contact_info(k)
            a, b = info.bodyA_index(), info.bodyB_index()
            if board in (a, b):
                found[lifted].add(plant.get_body(b if a == board else a).name())
    assert found[False] == set()
    assert "panda_hand" in found[True]


def test_euler_at_the_plant_step_integrates_the_controllers_as_the_default_integrator(
    station, scenario
):
    """The controllers' integral state has an integrand constant between plant steps: one
    Euler step per plant step gives the default RK3's states (ConfigureStationSimulator)."""
    from bimanual.station import ConfigureStationSimulator

    q_cmd = panda.Q_READY + 0.05  # an offset the PID's integral acts on
    finals = []
    for configure in (False, True):
        context = station.CreateDefaultContext()
        for arm in station.arms:
            station.SetArmPositions(context, arm, panda.Q_READY)
            station.GetInputPort(f"{arm}.position_commanded").FixValue(context, q_cmd)
        station.SetActiveGrasps(context, {"panda_left": None, "panda_right": None})
        station.SetBoardPose(
            context, RigidTransform(RotationMatrix.MakeZRotation(np.pi / 2), [0.9, 0, 0.0101])
        )
        simulator = Simulator(station, context)
        if configure:
            ConfigureStationSimulator(simulator, station)
            integrator = simulator.get_integrator()
            assert integrator.get_fixed_step_mode()  # explicit Euler: no error control
            assert integrator.get_maximum_step_size() == station.plant().time_step()
        simulator.AdvanceTo(0.3)
        integrator = simulator.get_integrator()
        evaluations = integrator.get_num_derivative_evaluations()
        steps = integrator.get_num_steps_taken()
        if configure:  # one derivative per step, one step per plant step
            assert evaluations <= steps + 1
            assert steps <= round(0.3 / station.plant().time_step()) + 1
        finals.append(context.get_continuous_state_vector().CopyToVector())
        finals[-1] = np.r_[finals[-1], station.GetArmPositions(context, "panda_left")]
    assert np.abs(finals[0][:-7]).max() > 1e-4  # the integral state did act
    np.testing.assert_allclose(finals[1], finals[0], rtol=1e-6, atol=1e-9)
