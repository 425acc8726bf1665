"""A plan simulated end to end in the Drake Diagram (QP controller, welds, forces), its
metrics recomputed from the saved log, the replay; the simulate and diagram commands."""

import json
import math

import numpy as np
import pytest
from meshcat_html import meshcat_paths
from pydrake.geometry import StartMeshcat
from pydrake.systems.framework import LeafSystem
from scipy.spatial.transform import Rotation
from test_grasp_planner import regrasp_plan

from bimanual.cli import main
from bimanual.core import metrics as M
from bimanual.core.plan import Plan
from bimanual.core.statics import gravity_wrench, shift_matrix
from bimanual.core.tasks import BoardSpec, Operation, Task, load_task, save_task
from bimanual.core.validate import validate_plan
from bimanual.planners import get_planner
from bimanual.planners.ours import PlannerParams
from bimanual.scenario import load_scenario
from bimanual.simulate import LoadLog, MakeSimulationDiagram, SimulatePlan, hold_plan

ARMS = ("left", "right")
DRILL = Operation("drill0", "drill", [0.1, 0.05, 0.01], [0.0, 0.0, -18.0], [0.0, 0.0, -1.0], 2.0)


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


@pytest.fixture(scope="module")
def scenario():
    return load_scenario()


@pytest.fixture(scope="module")
def carry_and_drill(scenario, tmp_path_factory):
    """A 1 s two-arm carry (2 cm sideways, 3 cm up) and a 2 s drilling, recorded."""
    X_WB1 = scenario.board.initial_pose().GetAsMatrix4().copy()
    X_WB1[:3, 3] += [0.0, 0.02, 0.03]
    plan = hold_plan(scenario, Task(BoardSpec(), None, (DRILL,)), carry_to=X_WB1, carry_s=1.0)
    out = tmp_path_factory.mktemp("sim")
    meshcat = StartMeshcat()
    result = SimulatePlan(
        plan,
        scenario,
        meshcat=meshcat,
        html=out / "replay.html",
        log_path=out / "run.npz",
        progress=False,
    )
    return plan, result, out


@pytest.mark.slow
def test_carry_and_drill_succeeds_with_the_board_held(carry_and_drill):
    plan, result, _ = carry_and_drill
    m = result.metrics
    assert m["success"], m["reason"]
    assert m["max_board_deviation_m"] < M.BOARD_DEVIATION_LIMIT_M
    assert m["max_torque_utilisation"] < 1.0
    assert m["max_grasp_load_utilisation"] < 1.0
    for key, value in m.items():
        if isinstance(value, float) and key != "planning_time_s":
            assert math.isfinite(value), key
    assert m["execution_time_s"] == pytest.approx(1.0 + 0.3 + 2.0)
    # Both TCPs carried the board the same way (cooperative), along a path a little longer
    # than the straight 36 mm.
    for arm in ARMS:
        assert 0.036 <= m[f"ee_path_length_m.{arm}"] < 0.06
    assert m["qp_failed_ticks"] == 0
    assert np.all(result.log["grasp_state"] == 1.0)


@pytest.mark.slow
def test_metrics_are_recomputed_from_the_saved_log(carry_and_drill):
    _, result, out = carry_and_drill
    log = LoadLog(out / "run.npz")
    assert set(log) == set(result.log)
    again = M.compute_metrics(log)
    assert again.keys() == result.metrics.keys()
    for key in again:
        assert _same(again[key], result.metrics[key]), key


@pytest.mark.slow
def test_measured_grasp_loads_balance_the_board_under_the_drill(carry_and_drill):
    """While the drill acts at full force, the grippers' wrenches (from the joint-7
    reactions) balance the board's weight and the drill, and match the certificate that
    the feed-forward commands."""
    plan, result, _ = carry_and_drill
    log = result.log
    (a, b) = log["operation_windows"][0]
    steady = (log["t"] > a + 0.3) & (log["t"] < b - 0.3)
    assert steady.sum() > 100
    board = log["board_state"][steady]
    cert = plan.segments[-1].stability[0].w_G
    residual = []
    for j in np.flatnonzero(steady)[::10]:
        R_WB = Rotation.from_quat(log["board_state"][j, :4], scalar_first=True).as_matrix()
        X_WB = np.eye(4)
        X_WB[:3, :3], X_WB[:3, 3] = R_WB, log["board_state"][j, 4:7]
        total = gravity_wrench(plan.task.board.mass_kg) + DRILL.wrench_W(X_WB)
        for arm in ARMS:
            w_G = M.grasp_wrenches(
                log[f"q_{arm}"][j : j + 1], log[f"F_joint7_{arm}"][j : j + 1], log[f"X_WBase_{arm}"]
            )[0]
            X_WG = X_WB @ plan.segments[-1].grasp[arm].X_BG
            R = X_WG[:3, :3]
            total = total + shift_matrix(X_WG[:3, 3], X_WB[:3, 3]) @ np.r_[R @ w_G[:3], R @ w_G[3:]]
            # Moments within 0.05 N m (they are 0.2-0.6 N m: a sign flip is 0.4 off) and
            # forces within 0.25 N; measured: 0.03 N m and 0.09 N.
            np.testing.assert_allclose(w_G[:3], cert[arm][:3], rtol=0, atol=0.05)
            np.testing.assert_allclose(w_G[3:], cert[arm][3:], rtol=0, atol=0.25)
        residual.append(total)
    assert np.abs(residual).max() < 0.1  # [N, N m]
    assert np.abs(board[:, 4:7] - plan.segments[-1].X_WB[:3, 3]).max() < 1e-3


@pytest.mark.slow
def test_replay_is_written(carry_and_drill):
    plan, result, out = carry_and_drill
    html = out / "replay.html"
    paths = meshcat_paths(html)
    assert any("/drake/visual/board" in p for p in paths)
    assert html.stat().st_size > 100_000
    # The drilling is drawn on the board, and its force arrow shows during its window
    # only (the 1 s carry and the 0.3 s settle come first).
    from meshcat_html import meshcat_animation_tracks

    from bimanual.replay import TASK_PATH
    from bimanual.station import REPLAY_FPS

    assert f"{TASK_PATH}/drill/drill0" in paths and f"{TASK_PATH}/force/drill0/head" in paths
    keys = dict(meshcat_animation_tracks(html)[f"{TASK_PATH}/force/drill0"][".visible"])
    start, end = MakeSimulationDiagram(plan).timeline.operation_windows[0]
    fps = REPLAY_FPS  # the recording's frames per second
    assert keys == {0: False, int(start * fps): True, int(np.floor(end * fps)): False}
    assert not any(p.startswith("/drake/collision") for p in paths)  # left out by default


@pytest.mark.slow
def test_regrasp_with_a_level_one_arm_hold_overloads_the_gripper(scenario):
    """The right arm lets go, reaches and takes another grasp; the board stays put (the
    weld) but one gripper alone cannot hold a level board by its edge: the grasp-load
    check fails, as the stability LP predicts (u > 1)."""
    plan = regrasp_plan()
    assert plan.segments[0].stability[0].u > 1.0
    result = SimulatePlan(plan, scenario, progress=False)
    m, log = result.metrics, result.log
    assert not m["success"] and "grasp load utilisation" in m["reason"]
    assert m["max_board_deviation_m"] < M.BOARD_DEVIATION_LIMIT_M
    sim = MakeSimulationDiagram(plan, scenario)
    tl = sim.timeline
    expected = np.array([[float(tl.welds_at(t)[a] is not None) for a in ARMS] for t in log["t"]])
    assert np.array_equal(log["grasp_state"], expected)
    # At the weld-on time the right TCP is on its new grasp.
    t_on = tl.weld_events[-1][0]
    j = np.searchsorted(log["t"], t_on - 1e-9)
    X_new = plan.segments[2].X_WB @ plan.segments[2].grasp["right"].X_BG
    assert np.linalg.norm(log["X_WTcp_right"][j, :3] - X_new[:3, 3]) < 0.005
    assert m["ee_path_length_m.right"] > 0.2  # retreat, transfer, approach


class _HoldStill(LeafSystem):
    """The controller's ports, holding the initial joint positions (no QP)."""

    def __init__(self):
        super().__init__()
        for arm in ARMS:
            for name, size in (
                ("state", 14),
                ("pose_desired", 7),
                ("twist_desired", 6),
                ("tube", 2),
            ):
                self.DeclareVectorInputPort(f"{arm}.{name}", size)
        self.DeclareVectorInputPort("grasp_state", 2)
        self.DeclareVectorInputPort("board_state", 13)
        self._q = self.DeclareDiscreteState(14)
        for i, arm in enumerate(ARMS):
            self.DeclareVectorOutputPort(
                f"{arm}.position_commanded",
                7,
                lambda c, o, i=i: o.SetFromVector(
                    c.get_discrete_state(self._q).value()[7 * i : 7 * i + 7]
                ),
            )
            self.DeclareVectorOutputPort(
                f"{arm}.velocity_commanded", 7, lambda c, o: o.SetFromVector(np.zeros(7))
            )

    def SetInitialPositions(self, context, q_left, q_right):
        context.get_mutable_discrete_state(self._q).SetFromVector(np.r_[q_left, q_right])


@pytest.mark.slow
def test_a_hand_that_misses_its_grasp_stops_the_simulation(scenario):
    """With arms that never move, the right hand is 0.1 m from its new grasp when the weld
    would switch on: the simulation stops there and says why."""
    plan = regrasp_plan()
    result = SimulatePlan(
        plan, scenario, progress=False, make_controller=lambda model, options: _HoldStill()
    )
    m = result.metrics
    t_on = MakeSimulationDiagram(plan, scenario).timeline.weld_events[-1][0]
    assert result.sim_time_s == pytest.approx(t_on)
    assert not m["success"]
    assert "the right hand missed its grasp -x/+0.100/b" in m["reason"]
    assert "by 100.0 mm" in m["reason"] and "stopped at" in m["reason"]
    assert math.isnan(m["execution_time_s"])


# The commands ------------------------------------------------------------------------------


@pytest.fixture()
def short_files(scenario, tmp_path):
    drill = Operation("drill0", "drill", [0.1, 0.05, 0.01], [0.0, 0.0, -18.0], [0, 0, -1.0], 0.4)
    task = Task(BoardSpec(), None, (drill,))
    plan = hold_plan(scenario, task)
    task_path = save_task(task, tmp_path / "task.yaml")
    plan_path = plan.save(tmp_path / "plan.json")
    return task_path, plan_path, tmp_path


def test_simulate_command_writes_metrics_and_log(short_files, capsys):
    task_path, plan_path, tmp = short_files
    out, log = tmp / "m.json", tmp / "run.npz"
    argv = ["simulate", str(task_path), "--plan", str(plan_path), "-o", str(out)]
    assert main([*argv, "--log", str(log), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "max_board_deviation_m" in printed and "real time" in printed
    data = json.loads(out.read_text())
    assert data["success"] is True and data["planner"] == "hold"
    recomputed = M.compute_metrics(LoadLog(log))
    assert data["execution_time_s"] == pytest.approx(recomputed["execution_time_s"])
    assert data["max_board_deviation_m"] == recomputed["max_board_deviation_m"]


@pytest.mark.slow
def test_simulate_command_plans_when_no_plan_is_given(short_files):
    task_path, _, tmp = short_files
    out, plan_out = tmp / "planned.json", tmp / "made.json"
    argv = ["simulate", str(task_path), "-o", str(out), "--plan-out", str(plan_out)]
    assert main([*argv, "--no-progress"]) == 0
    data = json.loads(out.read_text())
    assert data["planner"] == "ours" and data["plan"] is None
    assert data["execution_time_s"] is not None and data["planning_time_s"] > 0
    assert data["success"] is True, data["reason"]
    # The plan it simulated is our planner's with its defaults (the joint paths) and
    # seed 0, as the library gives it, and it passes the plan checker.
    made = Plan.load(plan_out)
    assert made.planner["name"] == "ours" and made.planner["seed"] == 0
    assert made.planner["params"]["motion_check"] == PlannerParams().motion_check == "paths"
    expected = get_planner("ours")(load_task(task_path), seed=0)
    assert _plan_data(made) == _plan_data(expected)
    assert validate_plan(made).ok
    assert data["regrasps"] == made.regrasps() == 0
    # --no-motion-check reaches the planner: its recorded parameters say so.
    argv += ["--no-motion-check", "--no-progress"]
    argv[argv.index(str(out))] = str(tmp / "unchecked.json")
    argv[argv.index(str(plan_out))] = str(tmp / "unchecked_plan.json")
    assert main(argv) == 0
    unchecked = Plan.load(tmp / "unchecked_plan.json")
    assert unchecked.planner["params"]["motion_check"] == "none"
    assert unchecked.stats["motion_checked"] is False


def _plan_data(plan: Plan) -> dict:
    """A plan's JSON without its timings and the scenario it names (the command records
    the scenario file it was given)."""

    def timeless(x):
        if isinstance(x, dict):
            return {k: timeless(v) for k, v in x.items() if not k.endswith("_s")}
        return x

    d = plan.to_json()
    d["stats"] = timeless(d["stats"])  # (the joint paths' and edge checks' times too)
    d.pop("scenario", None)
    return d


def test_simulate_command_rejects_bad_input(short_files, scenario):
    task_path, plan_path, tmp = short_files
    out = tmp / "m.json"
    other = save_task(Task(BoardSpec(), None, (DRILL,)), tmp / "other.yaml")  # not the plan's task
    assert main(["simulate", str(other), "--plan", str(plan_path), "-o", str(out)]) == 2
    assert main(["simulate", str(task_path), "--plan", str(tmp / "nope.json"), "-o", str(out)]) == 2
    (tmp / "bad.json").write_text("{not json")
    assert main(["simulate", str(task_path), "--plan", str(tmp / "bad.json"), "-o", str(out)]) == 2
    assert not out.exists()


def test_simulate_outputs_are_checked_before_the_work(short_files, unwritable, capsys):
    """Before: ``-o`` in a read-only folder failed with a traceback after the simulation,
    the ``--log`` file already written."""
    task_path, plan_path, tmp = short_files
    log = tmp / "run.npz"
    base = ["simulate", str(task_path), "--plan", str(plan_path), "--no-progress"]
    for extra, message in (
        (["-o", str(unwritable / "m.json"), "--log", str(log)], "cannot write"),
        (["-o", str(tmp / "m.json"), "--log", str(tmp / "m.json")], "given both as -o and"),
        (["-o", str(task_path)], "is also an input"),
        (["-o", str(tmp)], "is a folder"),
    ):
        assert main([*base, *extra]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, err
    assert sorted(p.name for p in tmp.iterdir()) == ["plan.json", "task.yaml"]


def test_simulate_checks_a_given_plan_first(short_files, capsys):
    """A plan that fails its check (a joint at 5 rad) is bad input: exit 2, nothing
    simulated or written (before: simulated, exit 0)."""
    task_path, plan_path, tmp = short_files
    d = json.loads(plan_path.read_text())
    d["initial"]["q_left"][0] = 5.0
    bad = tmp / "bad.json"
    bad.write_text(json.dumps(d))
    out = tmp / "m.json"
    assert main(["simulate", str(task_path), "--plan", str(bad), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "the plan fails its check" in err and "joint 1 at 5.0000 rad" in err, err
    assert err.count("\n") == 1 and not out.exists()


def test_diagram_command_draws_the_systems(short_files, capsys):
    _, plan_path, tmp = short_files
    svg = tmp / "diagram.svg"
    assert main(["diagram", "--svg", str(svg), "--plan", str(plan_path)]) == 0
    written = svg if svg.exists() else svg.with_suffix(".dot")
    text = written.read_text()
    for name in ("grasp_planner", "promp_source", "qp_controller", "hold_feedforward", "station"):
        assert name in text, name
    if written.suffix == ".dot":
        assert "dot -Tsvg" in capsys.readouterr().out


def test_the_default_qp_leaves_a_hand_at_its_grasp_alone():
    """With the simulation's QP parameters (d_safe 5 mm) and board rows (1 cm samples), a
    free hand at its grasp, fingers open (8.4 mm from the board it straddles), stays
    where it is; with d_safe = 1 cm the QP pushes it back out of its grasp (the bug: the
    hand then missed its grasp)."""
    from bimanual.core import kinematics
    from bimanual.core.collision import WorkcellCollisionModel
    from bimanual.core.qp import BimanualQP, QPParams
    from bimanual.simulate import SimulationOptions, default_qp_params

    plan = regrasp_plan()
    config = plan.segments[1]  # the right hand at its new grasp, fingers open
    base = WorkcellCollisionModel.from_scenario(load_scenario())
    model = WorkcellCollisionModel(
        base.board_size,
        base.boxes,
        base.X_WBase["left"],
        base.X_WBase["right"],
        board_edge_spacing=SimulationOptions().board_edge_spacing_m,
        arm_names=base.arm_names,
    )
    X = {a: plan.X_WBase[a] @ kinematics.forward_kinematics(config.q[a]) for a in ARMS}
    d = model.min_distances(config.q["left"], config.q["right"], config.X_WB, ("left",),
                            (0.02, 0.08))["right_board"]  # fmt: skip
    assert 0.005 < float(d) < 0.01

    def tcp_speed(params):
        qp = BimanualQP(params, model)
        r = qp.solve(
            config.q["left"], config.q["right"], np.zeros(14), X, {a: np.zeros(6) for a in ARMS},
            {a: np.array([0.005, 0.002]) for a in ARMS}, ("left",), config.X_WB, (0.02, 0.08),
        )  # fmt: skip
        assert r.ok, r.reason
        J = kinematics.geometric_jacobian(config.q["right"])
        return float(np.linalg.norm((J @ r.qdot[7:])[3:]))

    assert tcp_speed(default_qp_params()) < 5e-4  # [m/s]: stays (0.15 mm/s)
    assert tcp_speed(QPParams(d_safe=0.01)) > 3e-3  # pushed out (5 mm/s)


def test_simulation_warnings_name_what_the_paths_cannot_do(scenario):
    """A plan whose carry puts the board into the obstacle: the result says so."""
    task = Task(BoardSpec(), None, (DRILL,))
    X1 = scenario.board.initial_pose().GetAsMatrix4().copy()
    X1[:3, 3] = [0.6, 0.0, 0.125]
    plan = hold_plan(scenario, task, carry_to=X1, carry_s=1.0)
    sim = MakeSimulationDiagram(plan, scenario)
    assert any("into the obstacle" in w for w in sim.promp_source.warnings())


# Unplanned contacts -----------------------------------------------------------------------


def _no_avoidance_options():
    """Simulation options whose QP has no collision rows and no repulsion, and carries no
    lift: nothing keeps the arms or the board clear, so what the plan asks for happens."""
    from bimanual.core.qp import QPParams
    from bimanual.simulate import SimulationOptions
    from bimanual.systems.promp_source import PathOptions

    return SimulationOptions(
        qp_params=QPParams(num_collision_rows=0, eta_rep=0.0, d_safe=0.0),
        paths=PathOptions(max_lift_m=0.0),
    )


def _reach_through_the_board(plan: Plan) -> Plan:
    """The regrasp plan with its reach (segment 1) replaced by a joint path that pushes the
    open right hand 6 cm into the board, along its approach axis, before it goes to the new
    grasp."""
    import dataclasses

    from bimanual.core import kinematics

    X_WBase = plan.X_WBase["right"]
    seg, before = plan.segments[1], plan.segments[0]
    X_WG0 = plan.initial.X_WB @ plan.initial.grasp["right"].X_BG
    X_WG1 = seg.X_WB @ plan.segments[2].grasp["right"].X_BG
    poses, q = [], []
    for s in np.linspace(0.0, 1.0, 21):  # in along z_G and back out
        X = X_WG0.copy()
        X[:3, 3] += 0.06 * np.sin(np.pi * s) * X_WG0[:3, 2]
        poses.append(X)
    for s in np.linspace(0.0, 1.0, 21)[1:]:
        X = X_WG0.copy()
        X[:3, 3] = (1 - s) * X_WG0[:3, 3] + s * X_WG1[:3, 3]
        poses.append(X)
    q_prev = np.asarray(before.q["right"], dtype=float)
    for X in poses:
        q_prev, ok = kinematics.best_ik(np.linalg.inv(X_WBase) @ X, q_ref=q_prev, tie_rtol=1.0)
        assert ok
        q.append(q_prev)
    q = np.array(q)
    t = np.linspace(0.0, 4.0, len(q))
    path = {"t": t, "q_left": np.repeat(before.q["left"][None], len(q), 0), "q_right": q}
    segs = list(plan.segments)
    segs[1] = dataclasses.replace(seg, q={"left": seg.q["left"], "right": q[-1]}, path=path)
    segs[2] = dataclasses.replace(segs[2], q={"left": segs[2].q["left"], "right": q[-1]})
    return dataclasses.replace(plan, segments=segs)


@pytest.mark.slow
def test_a_reach_that_drives_the_hand_through_the_board_fails_naming_the_pair(scenario):
    """A free hand collides with the board (its filter is on only while it grasps, holds or
    releases): driven into the board by a controller that does not avoid it, the contact
    is recorded and fails the run, naming the hand and the board."""
    plan = _reach_through_the_board(regrasp_plan())
    result = SimulatePlan(plan, scenario, progress=False, options=_no_avoidance_options())
    m = result.metrics
    assert not m["success"]
    assert m["contacts.arm_board"] > 0
    assert "unplanned contact (arm_board) between panda_right::" in m["reason"]
    assert "and board::board" in m["reason"]


@pytest.mark.slow
def test_a_carry_that_sweeps_the_board_into_the_obstacle_fails_naming_the_pair(scenario):
    """A two-arm carry whose board ends 3 cm inside the obstacle (no lift, no avoidance)
    records a board-obstacle contact and fails; the default controller, which keeps the
    board clear, is held off its path instead, and fails as well."""
    drill = Operation("drill0", "drill", [0.1, 0.05, 0.01], [0.0, 0.0, -18.0], [0, 0, -1.0], 0.4)
    X_WB1 = scenario.board.initial_pose().GetAsMatrix4().copy()
    X_WB1[2, 3] -= 0.2  # the board's underside 3 cm below the obstacle's top
    plan = hold_plan(scenario, Task(BoardSpec(), None, (drill,)), carry_to=X_WB1, carry_s=2.0)
    m = SimulatePlan(plan, scenario, progress=False, options=_no_avoidance_options()).metrics
    assert not m["success"] and m["contacts.board_obstacle"] > 0
    assert (
        "unplanned contact (board_obstacle) between board::board and obstacle::" in m["reason"]
        or "unplanned contact (board_obstacle) between obstacle::" in m["reason"]
    )
    m = SimulatePlan(plan, scenario, progress=False).metrics
    assert not m["success"]
    assert m["min_clearance_m.board_obstacle"] > -0.01
