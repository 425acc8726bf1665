"""The simulation's speed-ups (issue 16) leave its outputs as they were: each faster path
against the straightforward computation it replaces, on a short regrasping plan (a
two-arm hold, a release, a reach, a new grasp, operations, a carry)."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector
from test_grasp_planner import regrasp_plan

from bimanual.simulate import MakeSimulationDiagram, SetInitialConditions
from bimanual.station import ConfigureStationSimulator
from bimanual.systems.metrics_logger import FIELD_SLICES, ROW_SIZE, MetricsLogger

ARMS = ("left", "right")


@pytest.fixture(scope="module")
def sim():
    """The regrasping plan's Diagram, initialised (welds as at t = 0)."""
    sim = MakeSimulationDiagram(regrasp_plan())
    simulator = Simulator(sim.diagram)
    ConfigureStationSimulator(simulator, sim.station)
    SetInitialConditions(sim, simulator.get_mutable_context())
    simulator.Initialize()
    return sim, simulator


def sample_times(sim):
    """A time inside every segment of the timeline."""
    return [s.start_s + 0.4 * (s.end_s - s.start_s) for s in sim.timeline.segments]


def reference_row(logger: MetricsLogger, context) -> np.ndarray:
    """The row as the logger computed it before it cached which inputs have values."""

    def value(name, default=0.0):
        port = logger._ports[name]
        return port.Eval(context) if port.HasValue(context) else np.full(port.size(), default)

    row = np.zeros(ROW_SIZE)
    S = FIELD_SLICES
    for arm in ARMS:
        x = logger._ports[f"{arm}.state"].Eval(context)
        row[S[f"q_{arm}"]] = x[:7]
        row[S[f"v_{arm}"]] = x[7:]
        row[S[f"tau_{arm}"]] = logger._ports[f"{arm}.torque_commanded"].Eval(context)
        row[S[f"tau_ff_{arm}"]] = value(f"{arm}.feedforward_torque")
        row[S[f"opening_{arm}"]] = value(f"{arm}.gripper_state")[0]
        row[S[f"pose_desired_{arm}"]] = value(f"{arm}.pose_desired")
    row[S["board_state"]] = logger._ports["board_state"].Eval(context)
    row[S["active_operation"]] = value("active_operation", -1.0)
    row[S["segment"]] = value("segment", -1.0)
    row[S["grasp_state"]] = value("grasp_state")
    row[S["qp_status"]] = value("qp_status")
    poses = logger._body_poses.Eval(context)
    forces = logger._reaction_forces.Eval(context)
    for arm in ARMS:
        X = poses[logger._tcp_body[arm]]
        row[S[f"X_WTcp_{arm}"]] = np.r_[X.translation(), X.rotation().ToQuaternion().wxyz()]
        F = forces[logger._joint7[arm]]
        row[S[f"F_joint7_{arm}"]] = np.r_[F.rotational(), F.translational()]
    row[S["contacts"]] = logger._contacts(context)
    return row


@pytest.mark.slow
def test_logger_rows_equal_the_reference_rows_along_the_plan(sim):
    sim, simulator = sim
    logger = sim.logger
    out = BasicVector(ROW_SIZE)
    for t in sample_times(sim):
        simulator.AdvanceTo(t)
        context = logger.GetMyContextFromRoot(simulator.get_context())
        logger.CalcRow(context, out)
        np.testing.assert_allclose(out.value(), reference_row(logger, context), rtol=0, atol=1e-12)


def test_logger_without_its_optional_inputs_logs_their_defaults():
    from pydrake.math import RigidTransform
    from pydrake.multibody.math import SpatialForce

    from bimanual.scenario import load_scenario
    from bimanual.station import MakeBimanualStation

    scenario = load_scenario()
    station = MakeBimanualStation(scenario)
    plant = station.plant()
    logger = MetricsLogger(plant, dict(zip(ARMS, scenario.arms, strict=True)))
    context = logger.CreateDefaultContext()
    rng = np.random.default_rng(0)
    required = {f"{a}.{n}": s for a in ARMS for n, s in (("state", 14), ("torque_commanded", 7))}
    required["board_state"] = 13
    for name, size in required.items():
        logger.GetInputPort(name).FixValue(context, rng.normal(size=size))
    logger.GetInputPort("body_poses").FixValue(
        context, [RigidTransform(rng.normal(size=3)) for _ in range(plant.num_bodies())]
    )
    logger.GetInputPort("reaction_forces").FixValue(
        context,
        [
            SpatialForce(rng.normal(size=3), rng.normal(size=3)) for _ in range(plant.num_joints())
        ],  # fmt: skip
    )
    out = BasicVector(ROW_SIZE)
    logger.CalcRow(context, out)
    np.testing.assert_array_equal(out.value(), reference_row(logger, context))
    fields = MetricsLogger.Split(out.value()[:, None])
    assert fields["segment"][0] == -1.0 and fields["active_operation"][0] == -1.0
    assert not fields["pose_desired_left"].any() and not fields["qp_status"].any()
