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
    # A value fixed on an optional input after the first row is logged from then on.
    logger.GetInputPort("segment").FixValue(context, [3.0])
    logger.CalcRow(context, out)
    assert MetricsLogger.Split(out.value()[:, None])["segment"][0] == 3.0


def _old_pose_from_vector(x):
    x = np.asarray(x, dtype=float)
    p, quat = x[:3], x[3:7]
    n = float(np.sqrt(quat @ quat))
    if not (np.isfinite(x).all() and n > 1e-12):
        return None
    w, qx, qy, qz = quat / n
    X = np.eye(4)
    X[:3, :3] = [
        [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - w * qz), 2 * (qx * qz + w * qy)],
        [2 * (qx * qy + w * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - w * qx)],
        [2 * (qx * qz - w * qy), 2 * (qy * qz + w * qx), 1 - 2 * (qx * qx + qy * qy)],
    ]
    X[:3, 3] = p
    return X


def test_pose_from_vector_equals_the_numpy_version():
    from bimanual.systems.qp_controller import pose_from_vector

    rng = np.random.default_rng(3)
    for _ in range(200):
        x = rng.normal(size=7)
        np.testing.assert_allclose(pose_from_vector(x), _old_pose_from_vector(x), atol=1e-15)
    for bad in ([0, 0, 0, 0, 0, 0, 0], [0, 0, np.nan, 1, 0, 0, 0], [0, 0, 0, np.inf, 0, 0, 0]):
        assert pose_from_vector(np.array(bad, dtype=float)) is None


@pytest.mark.parametrize("active", [(0,), (1,), (0, 1)])
def test_compiled_posture_term_equals_numpy(active):
    from bimanual.core import _kernels
    from bimanual.core.qp import BimanualQP, QPParams

    if not _kernels.AVAILABLE:
        pytest.skip("numba not installed")
    rng = np.random.default_rng(len(active) + 10 * active[0])
    X_WBase = {a: np.eye(4) for a in ARMS}
    for mu in (None, 0.1):
        qps = [BimanualQP(QPParams(compiled=c, posture_damping=mu), X_WBase=X_WBase)
               for c in (True, False)]  # fmt: skip
        for _ in range(20):
            q = rng.uniform(-1.5, 1.5, size=(2, 7))
            refs = [q[a] + rng.normal(scale=0.8, size=7) if a in active else None for a in (0, 1)]
            J = rng.normal(size=(2, 6, 7))
            n = qps[0]._Q.shape[0]
            Q0, b0 = rng.normal(size=(n, n)), rng.normal(size=n)
            out = []
            for qp in qps:
                qp._J[:] = J
                qp._Q[:], qp._b[:] = Q0, b0
                c = qp._posture(q, refs)
                out.append((qp._Q.copy(), qp._b.copy(), c))
            (Qc, bc, cc), (Qn, bn, cn) = out
            np.testing.assert_allclose(Qc, Qn, rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(bc, bn, rtol=1e-9, atol=1e-12)
            assert cc == pytest.approx(cn, rel=1e-9, abs=1e-15)


def test_grasp_planner_memos_give_the_direct_values():
    from scipy.spatial.transform import Rotation

    from bimanual.systems.grasp_planner import GraspPlanner

    plan = regrasp_plan()
    planner = GraspPlanner(plan)
    context = planner.CreateDefaultContext()
    relative = planner.GetOutputPort("grasp_relative_pose")
    wrench = {a: planner.GetOutputPort(f"{a}.hold_wrench") for a in ARMS}
    end = planner.timeline().end_s
    seen = set()
    for t in np.linspace(0.0, end, 97):
        context.SetTime(t)
        X = planner.GraspRelativePose(t)
        expected = np.zeros(7)
        if X is not None:
            quat = Rotation.from_matrix(X[:3, :3]).as_quat(scalar_first=True)
            expected = np.r_[X[:3, 3], quat]
        seen.add(X is None)
        np.testing.assert_array_equal(relative.Eval(context), expected)
        w = planner._wrenches.wrenches(t)
        for arm in ARMS:
            np.testing.assert_array_equal(wrench[arm].Eval(context), w[arm])
    assert seen == {True, False}  # both arms' welds on, and not


@pytest.mark.slow
def test_sampled_paths_evaluate_as_the_reference(sim):
    sim, _ = sim
    source = sim.promp_source
    checked = 0
    for k in range(len(sim.timeline.segments)):
        for arm in ARMS:
            path = source.path(k, arm)
            end = path.duration_s
            ts = np.r_[np.linspace(-0.1, end + 0.2, 53), path.t[: min(len(path.t), 5)]]
            for t in ts:
                for got, ref in zip(path.evaluate(t), path.evaluate_reference(t), strict=True):
                    np.testing.assert_array_equal(got, ref)
                checked += 1
    assert checked > 100
