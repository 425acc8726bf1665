"""Plans whose carries and reaches carry joint paths (the baselines'): the trajectory source
follows their forward kinematics with the plan's timing, the simulation tracks them, and a
plan that leaves the manipulability term out gets a QP without it."""

import copy
import dataclasses
import math

import numpy as np
import pytest
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation
from test_grasp_planner import certificate

from bimanual.core import kinematics, panda
from bimanual.core.collision import WorkcellCollisionModel
from bimanual.core.demonstrations import minimum_jerk
from bimanual.core.grasps import GripperModel, edge_grasp
from bimanual.core.plan import ARMS, ArmGrasp, Configuration, Plan, Segment
from bimanual.core.qp import QPError, QPParams
from bimanual.core.rrt import newton_ik
from bimanual.core.tasks import BoardSpec, Operation, Task
from bimanual.scenario import load_scenario
from bimanual.simulate import (
    JOINT_PATH_POSTURE_DAMPING,
    MakeSimulationDiagram,
    PlanFollowsJointPaths,
    PlanManipulability,
    PlanQPParams,
    SimulatePlan,
    SimulationOptions,
    _controller_k_manip,
    hold_plan,
)
from bimanual.systems.grasp_planner import PlanTimeline, TimelineOptions
from bimanual.systems.promp_source import (
    MakeProMPTrajectorySource,
    PathOptions,
    joint_path_samples,
)
from bimanual.systems.qp_controller import pose_from_vector

DRILL = Operation("drill0", "drill", [0.1, 0.05, 0.01], [0.0, 0.0, -5.0], [0.0, 0.0, -0.2], 0.4)


@pytest.fixture(scope="module")
def scenario():
    return load_scenario()


def timed_joint_path(waypoints: np.ndarray, fraction: float = 0.3, dt: float = 0.02):
    """A smooth rest-to-rest joint path through ``waypoints`` (m, n): a clamped cubic
    spline in the chord-length parameter s, timed by the minimum-jerk profile s(t) over the
    shortest time that keeps the joints within ``fraction`` of the Panda's velocity and
    acceleration limits (n = 7 per arm, tiled). Returns (t (K,), q (K, n)), K samples
    ``dt`` apart and at the end."""
    W = np.asarray(waypoints, dtype=float)
    chord = np.r_[0.0, np.cumsum(np.abs(np.diff(W, axis=0)).max(axis=1))]
    spline = CubicSpline(chord / chord[-1], W, bc_type="clamped")
    tau = np.linspace(0.0, 1.0, 2001)
    s = minimum_jerk(tau)
    ds = 30.0 * tau**2 * (1.0 - tau) ** 2  # d s / d tau
    dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau)
    v_max = np.tile(panda.V_MAX, W.shape[1] // 7) * fraction
    a_max = np.tile(panda.A_MAX, W.shape[1] // 7) * fraction
    dq = spline(s, 1) * ds[:, None]
    ddq = spline(s, 2) * ds[:, None] ** 2 + spline(s, 1) * dds[:, None]
    T = max(float((np.abs(dq) / v_max).max()), math.sqrt(float((np.abs(ddq) / a_max).max())))
    n = int(np.ceil(T / dt))
    t = np.r_[dt * np.arange(n), T]
    q = spline(minimum_jerk(t / T))
    q[0], q[-1] = W[0], W[-1]
    return t, q


def follow_ik(X_BaseG: np.ndarray, q_start: np.ndarray) -> np.ndarray:
    """The joints (n, 7) [rad] of an arm whose TCP goes through the poses X_BaseG (n, 4, 4)
    (in its base), a few mm apart, by differential IK from q_start (the nearest branch)."""
    q, out = np.asarray(q_start, dtype=float), []
    for X in X_BaseG:
        q, ok = newton_ik(X[None], q[None])
        assert ok[0]
        q = q[0]
        out.append(q)
    return np.array(out)


def _line(X_a: np.ndarray, X_b: np.ndarray, n: int = 20) -> np.ndarray:
    """n poses from X_a (excluded) to X_b: positions on the straight line, X_b's rotation."""
    X = np.repeat(X_b[None], n, axis=0)
    X[:, :3, 3] = X_a[:3, 3] + np.linspace(0.0, 1.0, n + 1)[1:, None] * (X_b - X_a)[:3, 3]
    return X


def _back(X: np.ndarray, d: float) -> np.ndarray:
    X = X.copy()
    X[:3, 3] -= d * X[:3, 2]  # back along the approach axis z_G
    return X


def reach_plan(scenario, *, approach_m: float = 0.05) -> Plan:
    """The left arm holds the board alone, the right hand waits open at the grasp
    (-x, 0, b); it reaches along a joint path (back ``approach_m``, over to the grasp
    (-x, 0.1, b) and in) and takes that grasp; a light drilling."""
    task = Task(BoardSpec(), None, (DRILL,))
    size = task.board.size_m
    g_left = edge_grasp(size, "+x", 0.0, "a")
    g_right0 = edge_grasp(size, "-x", 0.0, "b")
    g_right1 = edge_grasp(size, "-x", 0.1, "b")
    X_WBase = {a: WorkcellCollisionModel.from_scenario(scenario).X_WBase[a].copy() for a in ARMS}
    X_WB = scenario.board.initial_pose().GetAsMatrix4()

    def base(arm, X_WG):
        return np.linalg.inv(X_WBase[arm]) @ X_WG

    q_left, ok = kinematics.best_ik(base("left", X_WB @ g_left.X_BG))
    assert ok
    q_r0, ok = kinematics.best_ik(base("right", X_WB @ g_right0.X_BG))
    assert ok
    # The waypoints' joints by differential IK from the old grasp's (the same rotation
    # throughout): back, over, in.
    X_r0, X_r1 = X_WB @ g_right0.X_BG, X_WB @ g_right1.X_BG
    q_a = follow_ik(base("right", _line(X_r0, _back(X_r0, approach_m))), q_r0)[-1]
    q_b = follow_ik(base("right", _line(_back(X_r0, approach_m), _back(X_r1, approach_m))), q_a)[-1]
    q_r1 = follow_ik(base("right", _line(_back(X_r1, approach_m), X_r1)), q_b)[-1]
    t, q_right = timed_joint_path(np.array([q_r0, q_a, q_b, q_r1]))
    path = {"t": t, "q_left": np.repeat(q_left[None], len(t), axis=0), "q_right": q_right}

    def cert(grasps, q, op=None):
        return certificate(X_WB, grasps, q, X_WBase, task.board.mass_kg, op)

    alone = {"left": g_left, "right": None}
    both = {"left": g_left, "right": g_right1}
    held = {k: {a: None if g is None else ArmGrasp(g.id, g.X_BG) for a, g in v.items()}
            for k, v in (("alone", alone), ("both", both))}  # fmt: skip
    q0 = {"left": q_left, "right": q_r0}
    q1 = {"left": q_left, "right": q_r1}
    segments = [
        Segment(X_WB, held["alone"], q1, [cert(alone, q1)], kind="reach",
                duration_s=float(t[-1]), path=path),
        Segment(X_WB, held["both"], q1, [cert(both, q1)], kind="grasp", duration_s=0.5),
        Segment(X_WB, held["both"], q1, [cert(both, q1, DRILL)], kind="operate",
                operations=[DRILL.id], duration_s=DRILL.duration_s),
    ]  # fmt: skip
    w_min, w_max = GripperModel().wrench_box()
    return Plan(
        task=task,
        X_WBase=X_WBase,
        w_min=w_min,
        w_max=w_max,
        tau_max=panda.TAU_MAX.copy(),
        initial=Configuration(X_WB, held["alone"], q0, [cert(alone, q0)]),
        segments=segments,
        planner={"name": "by hand", "online": False, "seed": 0, "params": {}},
        stats={"planning_time_s": 0.0},
    )


def carry_plan(scenario, duration_s: float = 0.8) -> Plan:
    """The default two-arm hold carried 3 cm up and 2 cm sideways along a joint path of
    both arms (each arm's IK followed along the board's straight line), minimum-jerk
    timed over ``duration_s`` (shorter than the timeline's 1 s minimum motion)."""
    X_WB1 = scenario.board.initial_pose().GetAsMatrix4().copy()
    X_WB1[:3, 3] += [0.0, 0.02, 0.03]
    plan = hold_plan(scenario, Task(BoardSpec(), None, (DRILL,)), carry_to=X_WB1, carry_s=2.0)
    start, seg = plan.initial, plan.segments[0]
    t = np.linspace(0.0, duration_s, 41)
    X_WB = np.repeat(X_WB1[None], len(t), axis=0)
    X_WB[:, :3, 3] = start.X_WB[:3, 3] + minimum_jerk(t / duration_s)[:, None] * (
        X_WB1[:3, 3] - start.X_WB[:3, 3]
    )
    q = {}
    for a in ARMS:
        X_BaseG = np.linalg.inv(plan.X_WBase[a]) @ X_WB @ seg.grasp[a].X_BG
        q[a] = np.vstack([start.q[a], follow_ik(X_BaseG[1:], start.q[a])])
    for later in plan.segments:
        later.q = {a: q[a][-1].copy() for a in ARMS}
    seg.path = {"t": t, **{f"q_{a}": q[a] for a in ARMS}}
    seg.duration_s = duration_s
    return plan


def _fk(plan, arm, q):
    return plan.X_WBase[arm] @ kinematics.forward_kinematics(np.asarray(q, float))


def _q_at(path, arm, t):
    q = np.asarray(path[f"q_{arm}"], float)
    return np.array([np.interp(t, path["t"], q[:, j]) for j in range(7)])


# The trajectory source -----------------------------------------------------------------


def test_source_follows_the_forward_kinematics_of_a_reach_path(scenario):
    """At the path's sample times the desired pose is X_WBase FK(q(t)) exactly, the twist
    is the time derivative of FK(q(t)) (central differences), the tube is the floor; the
    motion lasts the path's duration and has no detour or warning."""
    plan = reach_plan(scenario)
    model = WorkcellCollisionModel.from_scenario(scenario)
    timeline, source = MakeProMPTrajectorySource(plan, collision_model=model)
    seg, timing = plan.segments[0], timeline.segments[0]
    path = seg.path
    assert timing.motion_s == path["t"][-1]
    assert timing.duration_s == pytest.approx(path["t"][-1] + timeline.options.settle_s)
    assert source.warnings() == [] and source.offsets() == {}
    floor = PathOptions().global_path
    h = 1e-5
    for t in path["t"][1:-1:7]:
        pose, V, tube = source.Evaluate(timing.start_s + t, 0, "right")
        X = _fk(plan, "right", _q_at(path, "right", t))
        np.testing.assert_allclose(pose[:3], X[:3, 3], atol=1e-12)
        np.testing.assert_allclose(pose_from_vector(pose)[:3, :3], X[:3, :3], atol=1e-9)
        X_p = _fk(plan, "right", _q_at(path, "right", t + h))
        X_m = _fk(plan, "right", _q_at(path, "right", t - h))
        w = Rotation.from_matrix(X_p[:3, :3] @ X_m[:3, :3].T).as_rotvec() / (2 * h)
        v = (X_p[:3, 3] - X_m[:3, 3]) / (2 * h)
        scale = max(1e-3, float(np.linalg.norm(v)), float(np.linalg.norm(w)))
        assert np.abs(V - np.r_[w, v]).max() < 1e-6 + 1e-3 * scale, t
        assert tube == pytest.approx([floor.tube_floor_rad, floor.tube_floor_m])
    # Between samples: the stored samples are at most 1 / samples_per_s apart and their
    # linear interpolation stays within micrometres of the path's forward kinematics.
    stored = source.path(0, "right")
    assert np.diff(stored.t).max() <= 1.0 / PathOptions().samples_per_s + 1e-12
    for t in np.linspace(0.0, path["t"][-1], 97):
        pose, _, _ = source.Evaluate(timing.start_s + t, 0, "right")
        assert np.linalg.norm(pose[:3] - _fk(plan, "right", _q_at(path, "right", t))[:3, 3]) < 2e-5
    # The holding arm stands still; after the motion the reaching arm rests at the end.
    left, V_left, _ = source.Evaluate(timing.start_s + 0.5, 0, "left")
    np.testing.assert_allclose(left[:3], (seg.X_WB @ seg.grasp["left"].X_BG)[:3, 3], atol=1e-12)
    assert not V_left.any()
    end, V_end, _ = source.Evaluate(timing.start_s + path["t"][-1] + 0.1, 0, "right")
    np.testing.assert_allclose(end[:3], _fk(plan, "right", seg.q["right"])[:3, 3], atol=1e-12)
    assert not V_end.any()


def test_joint_path_samples_twist_matches_a_finite_difference():
    """joint_path_samples alone, on a sparse three-sample path: the stored poses are FK
    of the interpolated joints, the twists J(q) qdot of joint_path_velocity (the
    intervals' slopes at their midpoints, interpolated)."""
    X_WBase = np.eye(4)
    X_WBase[:3, 3] = [0.1, -0.2, 0.3]
    X_WBase[:3, :3] = Rotation.from_euler("z", 0.7).as_matrix()
    q0 = panda.Q_READY
    t = np.array([0.0, 0.3, 0.5])
    q = np.stack([q0, q0 + 0.1, q0 + np.array([0.2, 0.15, 0.1, 0.05, 0.0, -0.1, 0.3])])
    path = joint_path_samples(X_WBase, t, q, PathOptions())
    assert set(np.round(t, 12)) <= set(np.round(path.t, 12))
    assert len(path.t) == 1 + 15 + 10  # every 20 ms
    Q = np.column_stack([np.interp(path.t, t, q[:, j]) for j in range(7)])
    np.testing.assert_allclose(path.X, X_WBase @ kinematics.forward_kinematics(Q), atol=1e-12)
    # qdot: each interval's slope at its midpoint (0.15, 0.4), linearly interpolated in
    # between, held outside.
    slopes = np.diff(q, axis=0) / np.diff(t)[:, None]
    h = 1e-6
    at_knot = slopes[0] + (0.3 - 0.15) / (0.4 - 0.15) * (slopes[1] - slopes[0])
    for when, qdot in ((0.1, slopes[0]), (0.3, at_knot), (0.42, slopes[1])):
        k = int(np.flatnonzero(np.isclose(path.t, when))[0])
        X_p = X_WBase @ kinematics.forward_kinematics(Q[k] + h * qdot)
        X_m = X_WBase @ kinematics.forward_kinematics(Q[k] - h * qdot)
        w = Rotation.from_matrix(X_p[:3, :3] @ X_m[:3, :3].T).as_rotvec() / (2 * h)
        v = (X_p[:3, 3] - X_m[:3, 3]) / (2 * h)
        np.testing.assert_allclose(path.V[k], np.r_[w, v], rtol=1e-4, atol=1e-6)


def test_a_carry_with_joint_paths_keeps_the_plans_timing(scenario):
    """A two-arm carry with both arms' joint paths: each TCP follows FK of its own path,
    the two keep the grasps' relative pose (the paths are consistent), the motion lasts the
    path's 0.8 s (below the 1 s minimum of a simulated motion), the hold wrenches along it
    balance the board."""
    plan = carry_plan(scenario)
    model = WorkcellCollisionModel.from_scenario(scenario)
    timeline, source = MakeProMPTrajectorySource(plan, collision_model=model)
    timing = timeline.segments[0]
    assert timeline.options.min_motion_s > 0.8
    assert timing.motion_s == pytest.approx(0.8, abs=1e-12)
    assert source.warnings() == [] and 0 not in source.offsets()
    path = plan.segments[0].path
    X_BG = {a: plan.segments[0].grasp[a].X_BG for a in ARMS}
    for t in path["t"][::8]:
        X = {}
        for a in ARMS:
            pose, _, _ = source.Evaluate(t, 0, a)
            X[a] = pose_from_vector(pose)
            np.testing.assert_allclose(X[a], _fk(plan, a, _q_at(path, a, t)), atol=1e-9)
        X_rel = np.linalg.inv(X["left"]) @ X["right"]
        np.testing.assert_allclose(X_rel, np.linalg.inv(X_BG["left"]) @ X_BG["right"], atol=1e-6)
    ts, w = source.CarryWrenches()[0]
    assert ts[-1] == pytest.approx(0.8) and np.isfinite(w).all()
    # Without the path the same carry gets the simulation's own (longer) motion.
    own = copy.deepcopy(plan)
    own.segments[0].path = None
    assert PlanTimeline(own, TimelineOptions()).segments[0].motion_s >= 1.0


# The simulation ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def reach_run(scenario):
    plan = reach_plan(scenario)
    sim = MakeSimulationDiagram(plan, scenario)
    return plan, sim, SimulatePlan(plan, scenario, progress=False)


@pytest.mark.slow
def test_simulated_reach_follows_its_joint_path(reach_run):
    """The right TCP follows FK of the reach's joint path within a few millimetres and
    takes its grasp; the run's metrics are finite; the log records the QP's k_manip."""
    plan, sim, result = reach_run
    m, log = result.metrics, result.log
    assert result.warnings == []
    timing = sim.timeline.segments[0]
    path = plan.segments[0].path
    during = (log["t"] >= timing.start_s) & (log["t"] <= timing.end_s)
    t = log["t"][during] - timing.start_s
    Q = np.column_stack([np.interp(t, path["t"], path["q_right"][:, j]) for j in range(7)])
    X = _fk(plan, "right", Q)
    error = np.linalg.norm(log["X_WTcp_right"][during, :3] - X[:, :3, 3], axis=1)
    assert error.max() < 0.004  # [m]
    assert np.linalg.norm(log["X_WTcp_right"][during, :3][-1] - X[-1, :3, 3]) < 0.002
    assert log["weld_on"].shape == (1, 4) and log["weld_on"][0, 2] < 0.002
    assert m["qp_failed_ticks"] == 0
    for key, value in m.items():
        if isinstance(value, float) and key != "planning_time_s":
            assert math.isfinite(value), key
    assert m["execution_time_s"] == pytest.approx(sim.timeline.execution_end_s)
    assert float(log["qp_k_manip"]) == QPParams().k_manip


@pytest.mark.slow
def test_simulated_two_arm_carry_follows_its_joint_paths(scenario):
    """Both holders follow FK of their own joint paths within a millimetre, with the
    cooperative constraint on; the carry keeps the plan's 0.8 s and the run succeeds."""
    plan = carry_plan(scenario)
    result = SimulatePlan(plan, scenario, progress=False)
    m, log = result.metrics, result.log
    assert m["success"], m["reason"]
    assert result.warnings == [] and m["qp_failed_ticks"] == 0
    path = plan.segments[0].path
    during = log["t"] <= 0.8
    for arm in ARMS:
        Q = np.column_stack([np.interp(log["t"][during], path["t"], path[f"q_{arm}"][:, j])
                             for j in range(7)])  # fmt: skip
        X = _fk(plan, arm, Q)
        error = np.linalg.norm(log[f"X_WTcp_{arm}"][during, :3] - X[:, :3, 3], axis=1)
        assert error.max() < 0.002, arm  # [m]
    assert m["execution_time_s"] == pytest.approx(0.8 + 0.3 + DRILL.duration_s)


# The manipulability flag ---------------------------------------------------------------


def test_a_plan_without_the_manipulability_term_gets_k_manip_zero(scenario):
    plan = hold_plan(scenario, Task(BoardSpec(), None, (DRILL,)))
    assert PlanManipulability(plan)
    assert MakeSimulationDiagram(plan, scenario).controller.qp().params.k_manip > 0.0
    off = copy.deepcopy(plan)
    off.planner["params"]["motion"] = {"manipulability": False}  # as the ablation records it
    assert not PlanManipulability(off)
    sim = MakeSimulationDiagram(off, scenario)
    params = sim.controller.qp().params
    assert params.k_manip == 0.0
    assert params.d_safe == SimulationOptions().qp_params.d_safe  # the rest unchanged
    assert sim.options.qp_params.k_manip == 0.0
    assert _controller_k_manip(sim) == 0.0  # what the log records
    # Whatever the options set; and a custom controller is given these options too.
    options = SimulationOptions(qp_params=QPParams(k_manip=0.5, d_safe=0.004))
    seen = []

    def make(model, o):
        seen.append(o)
        return _controller(model, o)

    MakeSimulationDiagram(off, scenario, options=options, make_controller=make)
    assert seen[0].qp_params.k_manip == 0.0 and seen[0].qp_params.d_safe == 0.004
    assert PlanQPParams(off, None) == dataclasses.replace(QPParams(), k_manip=0.0)
    assert PlanQPParams(plan, None) is None
    # The flag survives the plan file.
    assert not PlanManipulability(Plan.from_json(off.to_json()))


def test_a_plan_of_joint_paths_gets_the_more_damped_posture_projector(scenario):
    """Where every carry and reach is a joint path, the posture reference is that path and
    the projector is damped with mu = 0.1 (core/qp.py); otherwise, and where the options
    set mu, nothing changes."""
    paths = carry_plan(scenario)
    assert PlanFollowsJointPaths(paths)
    assert PlanQPParams(paths, None).posture_damping == JOINT_PATH_POSTURE_DAMPING
    sim = MakeSimulationDiagram(paths, scenario)
    assert sim.controller.qp().params.posture_damping == JOINT_PATH_POSTURE_DAMPING
    assert sim.controller.qp().params.d_safe == SimulationOptions().qp_params.d_safe
    own = QPParams(posture_damping=0.03)
    assert PlanQPParams(paths, own) is own
    # A carry without its path (the rollout-checked planner's): the default projector.
    unchecked = copy.deepcopy(paths)
    next(seg for seg in unchecked.segments if seg.kind == "carry").path = None
    assert not PlanFollowsJointPaths(unchecked)
    assert PlanQPParams(unchecked, None) is None
    assert MakeSimulationDiagram(unchecked, scenario).controller.qp().params.posture_damping is None
    hold = hold_plan(scenario, Task(BoardSpec(), None, (DRILL,)))
    assert not PlanFollowsJointPaths(hold)  # no motion at all
    with pytest.raises(QPError, match="posture_damping"):
        QPParams(posture_damping=0.0)


def _controller(model, options):
    from bimanual.systems.qp_controller import QPController

    return QPController(model, options.qp_params, period_s=options.control_period_s)


def test_joint_path_velocity_is_continuous_and_never_overshoots_the_slopes():
    """joint_path_velocity on an uneven grid (a long first interval, then short ones):
    a straight path gets its one slope everywhere; otherwise, at every sample the value
    lies between the two neighbouring intervals' slopes, and it changes continuously."""
    from bimanual.motion.paths import joint_path_velocity

    rng = np.random.default_rng(3)
    t = np.r_[0.0, 1.2, np.cumsum(rng.uniform(0.05, 0.3, size=12)) + 1.2]
    line = np.outer(t, np.linspace(-0.3, 0.5, 7))
    np.testing.assert_allclose(
        joint_path_velocity(t, line, t), np.tile(line[1] / t[1], (len(t), 1))
    )
    q = np.cumsum(rng.normal(scale=0.1, size=(len(t), 7)), axis=0)
    slopes = np.diff(q, axis=0) / np.diff(t)[:, None]
    v = joint_path_velocity(t, q, t[1:-1])
    lo, hi = np.minimum(slopes[:-1], slopes[1:]), np.maximum(slopes[:-1], slopes[1:])
    assert np.all(v >= lo - 1e-12) and np.all(v <= hi + 1e-12)
    fine = np.linspace(t[0], t[-1], 20001)
    jumps = np.abs(np.diff(joint_path_velocity(t, q, fine), axis=0)).max()
    assert jumps < 0.01 * np.abs(slopes).max()
