"""The ForceSequencer alone (fixed board state, set times) and in a Diagram with a free
board, where the motion it causes must match Newton and Euler."""

import numpy as np
import pytest
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.multibody.tree import BodyIndex
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from bimanual.core.tasks import BoardSpec, Operation, ScheduleError, Task, sequential_schedule
from bimanual.scenario import BoardParams
from bimanual.station import BOARD_BODY, AddBoard
from bimanual.systems.force_sequencer import ForceSequencer

BOARD_INDEX = BodyIndex(7)
RAMP = 0.1
SCHEDULE = [(0.5, 1.5), (2.0, 3.0), (3.0, 3.5)]


def _task() -> Task:
    ops = (
        Operation("cut0-00", "cut", [0.10, 0.05, 0.01], [0.0, 35.0, -12.0], [0.0, 0.0, 0.0], 1.0),
        Operation("drill0", "drill", [-0.2, -0.1, 0.01], [0.0, 0.0, -18.0], [0.0, 0.0, -1.0], 1.0),
        Operation("cut1-00", "cut", [0.0, 0.0, 0.01], [20.0, -5.0, -3.0], [0.5, 0.2, -0.1], 0.5),
    )
    return Task(BoardSpec(), 1, ops)


def _board_state(X_WB: RigidTransform, quaternion_scale: float = 1.0) -> np.ndarray:
    q = X_WB.rotation().ToQuaternion().wxyz() * quaternion_scale
    return np.r_[q, X_WB.translation(), np.zeros(6)]


@pytest.fixture
def sequencer():
    return ForceSequencer(_task(), BOARD_INDEX, SCHEDULE, ramp_s=RAMP)


def _eval(system, X_WB, t, quaternion_scale=1.0):
    context = system.CreateDefaultContext()
    system.get_input_port().FixValue(context, _board_state(X_WB, quaternion_scale))
    context.SetTime(t)
    forces = system.GetOutputPort("applied_spatial_force").Eval(context)
    active = system.GetOutputPort("active_operation").Eval(context)
    return forces, int(active[0])


def test_ports_and_dependencies(sequencer):
    assert sequencer.num_input_ports() == 1
    assert sequencer.get_input_port(0).get_name() == "board_state"
    assert sequencer.get_input_port(0).size() == 13
    names = [sequencer.get_output_port(i).get_name() for i in range(sequencer.num_output_ports())]
    assert names == ["applied_spatial_force", "active_operation"]
    assert sequencer.get_active_operation_output_port().size() == 1
    # The force turns with the board; the index depends on time only.
    assert sequencer.HasDirectFeedthrough(0, 0)
    assert not sequencer.HasDirectFeedthrough(0, 1)
    assert sequencer.num_continuous_states() == 0
    assert sequencer.num_discrete_state_groups() == 0
    assert ".. pydrake_system::" in ForceSequencer.__doc__


@pytest.mark.parametrize("t", [0.0, 0.49, 1.5, 1.7, 3.5, 10.0])
def test_no_force_outside_the_windows(sequencer, t):
    forces, active = _eval(sequencer, RigidTransform(), t)
    assert forces == []
    assert active == -1


@pytest.mark.parametrize(
    "t, h, scale",
    [
        (1.0, 0, 1.0),  # plateau
        (0.55, 0, 0.5),  # ramp in
        (0.525, 0, 0.25),
        (1.45, 0, 0.5),  # ramp out
        (2.5, 1, 1.0),
        (2.98, 1, 0.2),
        (3.0, 2, 0.0),  # a window starts where the last one ends: the next is active
        (3.02, 2, 0.2),
        (3.25, 2, 1.0),
    ],
)
def test_one_force_inside_a_window_scaled_by_the_ramp(sequencer, t, h, scale):
    forces, active = _eval(sequencer, RigidTransform(), t)
    op = _task().operations[h]
    assert active == h
    assert len(forces) == 1
    (F,) = forces
    assert F.body_index == BOARD_INDEX
    np.testing.assert_array_equal(F.p_BoBq_B, op.point_B)
    np.testing.assert_allclose(F.F_Bq_W.translational(), scale * op.force_B, atol=1e-12)
    np.testing.assert_allclose(F.F_Bq_W.rotational(), scale * op.torque_B, atol=1e-12)


@pytest.mark.parametrize("quaternion_scale", [1.0, 1.7])
@pytest.mark.parametrize("t, h", [(1.0, 0), (2.5, 1), (3.25, 2), (0.55, 0)])
def test_force_turns_with_the_board(t, h, quaternion_scale, sequencer):
    X_WB = RigidTransform(RollPitchYaw(0.3, -0.5, 1.2), [0.4, -0.3, 0.9])
    R_WB = X_WB.rotation().matrix()
    (F,), active = _eval(sequencer, X_WB, t, quaternion_scale)
    op = _task().operations[h]
    _, scale = sequencer.ActiveOperation(t)
    assert active == h
    np.testing.assert_array_equal(F.p_BoBq_B, op.point_B)  # the point stays in B
    np.testing.assert_allclose(F.F_Bq_W.translational(), scale * R_WB @ op.force_B, atol=1e-12)
    np.testing.assert_allclose(F.F_Bq_W.rotational(), scale * R_WB @ op.torque_B, atol=1e-12)
    # Second method: shifted to the COM, it is the operation's world wrench.
    p_BqCom_W = R_WB @ op.point_B
    moment = F.F_Bq_W.rotational() + np.cross(p_BqCom_W, F.F_Bq_W.translational())
    np.testing.assert_allclose(moment, scale * op.wrench_W(X_WB)[:3], atol=1e-12)


def test_bad_schedules_are_refused():
    task = _task()
    with pytest.raises(ScheduleError, match="2 windows for 3"):
        ForceSequencer(task, BOARD_INDEX, SCHEDULE[:2])
    with pytest.raises(ScheduleError, match="not overlap"):
        ForceSequencer(task, BOARD_INDEX, [(0, 1), (0.9, 2), (2, 3)])
    with pytest.raises(ScheduleError, match="two ramps"):
        ForceSequencer(task, BOARD_INDEX, [(0, 1), (1, 2), (2, 2.15)], ramp_s=0.1)
    with pytest.raises(ScheduleError, match=">= 0"):
        ForceSequencer(task, BOARD_INDEX, [(-0.5, 1), (1, 2), (2, 3)])
    with pytest.raises(ValueError, match="end must be after start"):
        ForceSequencer(task, BOARD_INDEX, [(0, 1), (1, 1), (2, 3)])


# Diagram: a free board in zero gravity under the sequencer's force -------------------------

DT = 1e-3
PARAMS = BoardParams()


def _simulate(task: Task, schedule, ramp_s: float, t_end: float):
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlantSceneGraph(builder, time_step=DT)
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, 0.0])
    instance = AddBoard(plant, PARAMS)
    plant.Finalize()
    body = plant.GetBodyByName(BOARD_BODY, instance)
    sequencer = builder.AddSystem(ForceSequencer(task, body.index(), schedule, ramp_s=ramp_s))
    builder.Connect(
        sequencer.get_applied_spatial_force_output_port(),
        plant.get_applied_spatial_force_input_port(),
    )
    builder.Connect(plant.get_state_output_port(instance), sequencer.get_board_state_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(t_end)
    plant_context = plant.GetMyContextFromRoot(simulator.get_context())
    X_WB = plant.EvalBodyPoseInWorld(plant_context, body)
    V_WB = plant.EvalBodySpatialVelocityInWorld(plant_context, body)
    return X_WB, V_WB


def _one_operation(point_B, force_B, torque_B, duration_s) -> Task:
    board = BoardSpec(PARAMS.size_m, PARAMS.mass_kg)
    return Task(board, None, (Operation("op", "cut", point_B, force_B, torque_B, duration_s),))


@pytest.mark.parametrize("ramp_s", [0.0, 0.05])
def test_force_at_the_com_moves_the_board_by_newton(ramp_s):
    F, T, m = 10.0, 0.5, PARAMS.mass_kg
    task = _one_operation([0, 0, 0], [F, 0, 0], [0, 0, 0], T)
    X_WB, V_WB = _simulate(task, sequential_schedule(task), ramp_s, T)
    # Continuous: the trapezoid force profile has impulse F (T - r); being symmetric
    # about T/2, it moves the board by F T (T - r) / 2m.
    v_expected = F * (T - ramp_s) / m
    x_expected = F * T * (T - ramp_s) / (2 * m)
    v, x = V_WB.translational(), X_WB.translation()
    assert v[0] == pytest.approx(v_expected, rel=1e-3)
    # The discrete plant integrates x with v_{n+1} (semi-implicit Euler), which adds
    # a v dt / 2 = F T dt / 2m: relative dt / T = 2e-3.
    assert x[0] == pytest.approx(x_expected, rel=1e-3 + DT / T)
    # The exact discrete solution: v_{n+1} = v_n + dt s(t_n) F / m, x_{n+1} = x_n + dt v_{n+1}.
    seq = ForceSequencer(task, BodyIndex(0), sequential_schedule(task), ramp_s)
    s = np.array([seq.ActiveOperation(n * DT)[1] for n in range(round(T / DT))])
    v_n = np.cumsum(s) * DT * F / m
    assert v[0] == pytest.approx(v_n[-1], rel=1e-9)
    assert x[0] == pytest.approx(np.sum(v_n) * DT, rel=1e-9)
    np.testing.assert_allclose(x[1:], 0.0, atol=1e-12)
    np.testing.assert_allclose(V_WB.rotational(), 0.0, atol=1e-12)


@pytest.mark.parametrize(
    "point_B, force_B, torque_B, axis",
    [
        # A drill's push off the COM: tau = r x F = (0.1, 0, 0.01) x (0, 0, -10) = (0, 1, 0).
        ([0.1, 0.0, 0.01], [0.0, 0.0, -10.0], [0.0, 0.0, 0.0], 1),
        # A cut's push along x at the +y side: (0, 0.15, 0) x (20, 0, 0) = (0, 0, -3).
        ([0.0, 0.15, 0.0], [20.0, 0.0, 0.0], [0.0, 0.0, 0.0], 2),
        # A pure drilling torque about -z.
        ([0.0, 0.0, 0.01], [0.0, 0.0, 0.0], [0.0, 0.0, -1.0], 2),
    ],
)
def test_off_com_force_turns_the_board_by_euler(point_B, force_B, torque_B, axis):
    T = 0.05
    task = _one_operation(point_B, force_B, torque_B, T)
    L, W, H = PARAMS.size_m
    m = PARAMS.mass_kg
    I = np.diag([m / 12 * (W**2 + H**2), m / 12 * (L**2 + H**2), m / 12 * (L**2 + W**2)])
    tau_B = np.asarray(torque_B) + np.cross(point_B, force_B)
    assert np.count_nonzero(tau_B) == 1  # about one principal axis: no gyroscopic coupling
    X_WB, V_WB = _simulate(task, sequential_schedule(task), 0.0, T)
    alpha = np.linalg.solve(I, tau_B)  # Euler from rest: I alpha = tau
    w = V_WB.rotational()
    assert w[axis] == pytest.approx(alpha[axis] * T, rel=1e-3)
    np.testing.assert_allclose(w, alpha * T, atol=1e-12)
    # The angle grows as alpha t^2 / 2, and the force, fixed in B, turns with the board:
    # v_W(T) = (1/m) int_0^T R(e_axis, alpha t^2 / 2) F_B dt (midpoint rule, fine grid).
    t = (np.arange(2000) + 0.5) * T / 2000
    v_expected = sum(
        RotationMatrix(AngleAxis(0.5 * alpha[axis] * ti**2, np.eye(3)[axis])).matrix()
        @ np.asarray(force_B)
        for ti in t
    ) * (T / 2000 / m)
    scale = np.linalg.norm(force_B) * T / m
    np.testing.assert_allclose(V_WB.translational(), v_expected, atol=1e-3 * scale + 1e-12)
    assert X_WB.rotation().ToAngleAxis().angle() == pytest.approx(
        0.5 * abs(alpha[axis]) * T**2, rel=DT / T + 1e-3
    )
