"""The plan checker: hand-built valid plans pass, each corruption is reported."""

import copy

import numpy as np
import pytest

from bimanual.core import intersections as I
from bimanual.core import kinematics as K
from bimanual.core import validate as V
from bimanual.core.collision import WorkcellCollisionModel
from bimanual.core.grasps import GripperModel, edge_grasp
from bimanual.core.panda import Q_MAX, TAU_MAX
from bimanual.core.plan import ARMS, ArmGrasp, Certificate, Configuration, Plan, Segment
from bimanual.core.stability import check_stability
from bimanual.core.tasks import BoardSpec, Operation, Task
from bimanual.hold import DefaultHoldGrasps
from bimanual.scenario import load_scenario


def drill(i, point, force=10.0, torque=0.5):
    return Operation(f"drill{i}", "drill", point, [0.0, 0.0, -force], [0.0, 0.0, -torque], 4.0)


OPS = (
    drill(0, [0.10, 0.05, 0.01]),
    drill(1, [0.05, 0.08, 0.01], force=12.0),
    drill(2, [0.00, 0.10, 0.01]),
)


class Builder:
    """Plans by hand: IK for each configuration, certificates from the stability LP."""

    def __init__(self, scenario, ops=OPS):
        self.scenario = scenario
        self.model = WorkcellCollisionModel.from_scenario(scenario)
        self.size = np.asarray(scenario.board.size_m, float)
        self.board = BoardSpec(self.size, scenario.board.mass_kg)
        self.task = Task(board=self.board, seed=None, operations=tuple(ops))
        self.ops = {op.id: op for op in ops}
        self.X0 = scenario.board.initial_pose().GetAsMatrix4()

    def ik(self, X_WB, grasps, q_ref=None):
        out = {}
        for a in ARMS:
            X = np.linalg.inv(self.model.X_WBase[a]) @ X_WB @ grasps[a].X_BG
            q, ok = K.best_ik(X, K.sample_q7(16), None if q_ref is None else q_ref[a])
            assert ok, (a, grasps[a].id)
            out[a] = q
        return out

    def certificate(self, X_WB, grasps, q, op):
        holders = [a for a in ARMS if grasps[a] is not None]
        o = self.ops.get(op)
        wrench = None if o is None else (o.point_B, o.force_B, o.torque_B)
        r = check_stability(
            X_WB,
            [grasps[a] for a in holders],
            [q[a] for a in holders],
            [self.model.X_WBase[a] for a in holders],
            self.board.mass_kg,
            wrench,
            finger_opening=float(self.size[2]),
        )
        w = {a: r.w_G[holders.index(a)] if a in holders else None for a in ARMS}
        tau = {a: r.tau[holders.index(a)] if a in holders else None for a in ARMS}
        return Certificate(op, r.u, w, tau)

    def config(self, X_WB, grasps, q, kind=None, ops=(), duration=1.0, intermediate=False):
        ag = {
            a: None if grasps[a] is None else ArmGrasp(grasps[a].id, np.array(grasps[a].X_BG))
            for a in ARMS
        }
        certs = [self.certificate(X_WB, grasps, q, o) for o in (ops or [None])]
        qq = {a: np.array(q[a]) for a in ARMS}
        if kind is None:
            return Configuration(np.array(X_WB), ag, qq, certs)
        if kind == "operate":
            duration = sum(self.ops[o].duration_s for o in ops)
        return Segment(np.array(X_WB), ag, qq, certs, kind, list(ops), duration, intermediate)

    def plan(self, initial, segments):
        w_min, w_max = GripperModel().wrench_box()
        return Plan(
            task=self.task,
            X_WBase={a: self.model.X_WBase[a].copy() for a in ARMS},
            w_min=w_min,
            w_max=w_max,
            tau_max=TAU_MAX.copy(),
            initial=initial,
            segments=segments,
            planner={"name": "by hand"},
        )


def shifted(X, dp):
    X = np.array(X)
    X[:3, 3] += dp
    return X


G_L, G_R, G_R2 = (
    edge_grasp((0.6, 0.4, 0.02), "+x", 0.0, "a"),
    edge_grasp((0.6, 0.4, 0.02), "+y", -0.12, "a"),
    edge_grasp((0.6, 0.4, 0.02), "+y", -0.08, "b"),
)


@pytest.fixture(scope="module")
def scenario():
    return load_scenario()


@pytest.fixture(scope="module")
def builder(scenario):
    return Builder(scenario)


@pytest.fixture(scope="module")
def hold_plan(builder, scenario):
    """The default two-arm hold, a drilling, a carry 5 cm forward and 3 cm up, two more."""
    b = builder
    default = DefaultHoldGrasps(scenario)
    G = {"left": default[scenario.arms[0]], "right": default[scenario.arms[1]]}
    q0 = b.ik(b.X0, G)
    X1 = shifted(b.X0, [0.05, 0.0, 0.03])
    q1 = b.ik(X1, G, q0)
    segments = [
        b.config(b.X0, G, q0, "operate", ["drill0"]),
        b.config(X1, G, q1, "carry"),
        b.config(X1, G, q1, "operate", ["drill1", "drill2"]),
    ]
    return b.plan(b.config(b.X0, G, q0), segments)


@pytest.fixture(scope="module")
def regrasp_plan(builder, scenario):
    """A hold at (+x, +y) edges; drill, carry, drill; carry to a hanging one-arm hold found
    by the intersection search, release, reach, grasp; carry back; drill."""
    b = builder
    G = {"left": G_L, "right": G_R}
    q0 = b.ik(b.X0, G)
    X1 = shifted(b.X0, [0.05, 0.0, 0.03])
    q1 = b.ik(X1, G, q0)
    ctx = I.HoldContext.from_scenario(scenario, collision=b.model)
    res = I.find_intermediate(ctx, X1, "left", G_L, G_R, G_R2, q1, rng=0)
    both, alone, after = res.configurations
    Xi = res.X_WB
    q_reach = {"left": alone.q["left"], "right": after.q["right"]}
    G2 = {"left": G_L, "right": G_R2}
    q2 = b.ik(b.X0, G2, after.q)
    segments = [
        b.config(b.X0, G, q0, "operate", ["drill0"]),
        b.config(X1, G, q1, "carry"),
        b.config(X1, G, q1, "operate", ["drill1"]),
        b.config(Xi, both.grasp, both.q, "carry", intermediate=True),
        b.config(Xi, alone.grasp, alone.q, "release", intermediate=True),
        b.config(Xi, alone.grasp, q_reach, "reach", intermediate=True),
        b.config(Xi, after.grasp, after.q, "grasp", intermediate=True),
        b.config(b.X0, G2, q2, "carry"),
        b.config(b.X0, G2, q2, "operate", ["drill2"]),
    ]
    return b.plan(b.config(b.X0, G, q0), segments)


def check(plan, scenario):
    return V.validate_plan(plan, scenario)


def problems_with(report, *words):
    return [p for p in report.problems if all(w in p for w in words)]


# ---------------------------------------------------------------------------------------
# Valid plans
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["hold_plan", "regrasp_plan"])
def test_valid_plans_pass(request, scenario, name):
    plan = request.getfixturevalue(name)
    report = check(plan, scenario)
    assert report.ok, report.problems
    report.raise_if_failed()
    n = len(plan.segments)
    assert report.checked["segments"] == n
    assert report.checked["configurations"] == n + 1
    assert report.checked["operations"] == 3
    assert report.checked["collision"] == n + 1
    assert report.checked["certificates"] == sum(
        len(c.stability) for c in [plan.initial, *plan.segments]
    )
    assert "plan ok" in str(report)


def test_regrasp_plan_shape(regrasp_plan):
    kinds = [s.kind for s in regrasp_plan.segments]
    assert kinds[3:7] == ["carry", "release", "reach", "grasp"]
    assert regrasp_plan.segments[4].holding() == ("left",)
    assert regrasp_plan.regrasps() == 1
    assert regrasp_plan.intermediates() == 1


def test_scenario_from_the_plan(hold_plan):
    """Without a scenario the checker loads the one the plan names."""
    assert V.validate_plan(hold_plan).ok


@pytest.mark.parametrize("corrupt", [False, True])
def test_json_round_trip_keeps_the_report(regrasp_plan, scenario, corrupt):
    plan = copy.deepcopy(regrasp_plan)
    if corrupt:
        plan.segments[2].operations = []
        plan.segments[5].q["right"][0] += 0.2
        plan.segments[1].stability[0].u *= 0.5
    report = check(plan, scenario)
    again = check(Plan.loads(plan.dumps()), scenario)
    assert again.problems == report.problems
    assert again.checked == report.checked
    assert report.ok is not corrupt


# ---------------------------------------------------------------------------------------
# Operations
# ---------------------------------------------------------------------------------------


def test_operation_missing(hold_plan, scenario):
    plan = copy.deepcopy(hold_plan)
    plan.segments[2].operations = ["drill1"]
    plan.segments[2].stability = plan.segments[2].stability[:1]
    plan.segments[2].duration_s = 4.0
    report = check(plan, scenario)
    assert report.problems == ["plan: operation 'drill2' is never done"]


def test_operations_out_of_order(hold_plan, scenario):
    plan = copy.deepcopy(hold_plan)
    s = plan.segments[2]
    s.operations.reverse()
    s.stability.reverse()
    report = check(plan, scenario)
    assert report.problems == [
        "segment 2 (operate): operations out of order: 'drill2' is done where the task's "
        "order (#1 of those done) has 'drill1'"
    ]


def test_operation_twice_and_unknown(hold_plan, scenario):
    plan = copy.deepcopy(hold_plan)
    plan.segments[2].operations = ["drill0", "drill1", "drill2"]
    plan.segments[0].operations = ["drill9"]
    report = check(plan, scenario)
    assert problems_with(report, "segment 0 (operate)", "unknown operation 'drill9'")
    assert problems_with(report, "segment 2 (operate)", "'drill0'", "more than once") == []
    assert problems_with(report, "segment 2 (operate)", "certificates are for operations")
    plan.segments[0].operations = ["drill0"]
    report = check(plan, scenario)
    assert problems_with(report, "segment 2 (operate)", "'drill0' is done more than once")


def test_non_operate_segment_with_operations(hold_plan, scenario):
    plan = copy.deepcopy(hold_plan)
    plan.segments[1].operations = ["drill1"]
    report = check(plan, scenario)
    assert problems_with(report, "segment 1 (carry)", "does operations")


# ---------------------------------------------------------------------------------------
# Geometry
# ---------------------------------------------------------------------------------------


def test_fk_mismatch(hold_plan, scenario):
    """The board 5 mm off where the arms hold it: both TCPs are 5 mm from their grasps (a
    pure translation leaves the equilibrium and the torques as they were)."""
    plan = copy.deepcopy(hold_plan)
    for s in plan.segments[1:]:
        s.X_WB[2, 3] += 0.005
    report = check(plan, scenario)
    fk = problems_with(report, "segment 1 (carry)", "TCP is 5.00 mm")
    assert len(fk) == 2
    assert all("segment" in p and "TCP" in p for p in report.problems)


def test_joint_limit(regrasp_plan, scenario):
    plan = copy.deepcopy(regrasp_plan)
    plan.segments[5].q["right"][0] = Q_MAX[0] + 0.05  # the reaching arm
    report = check(plan, scenario)
    assert problems_with(report, "segment 5 (reach)", "right joint 1", "beyond its limit 2.8973")


def test_collision(builder, hold_plan, scenario):
    """A carry down onto the obstacle (IK and certificates consistent): only the collision."""
    b = builder
    plan = copy.deepcopy(hold_plan)
    c = plan.segments[1]
    G = {a: edge_grasp(b.size, *_parse(c.grasp[a].id)) for a in ARMS}
    X = shifted(b.X0, [0.1, 0.0, -0.22])  # bottom face at z = 0.07, the obstacle's top 0.12
    q = b.ik(X, G, c.q)
    low = b.config(X, G, q, "carry")
    plan.segments[1] = low
    op = b.config(X, G, q, "operate", ["drill1", "drill2"])
    plan.segments[2] = op
    report = check(plan, scenario)
    assert report.problems
    assert all("collision" in p for p in report.problems), report.problems
    assert problems_with(report, "segment 1 (carry)", "collision", "board_obstacle")


def test_grasp_pose_not_its_id(hold_plan, scenario):
    plan = copy.deepcopy(hold_plan)
    plan.initial.grasp["left"].X_BG[0, 3] -= 0.01
    report = check(plan, scenario)
    assert problems_with(report, "initial", "X_BG is not the grasp its id names")


def test_base_pose_mismatch(hold_plan, scenario):
    plan = copy.deepcopy(hold_plan)
    plan.X_WBase["right"] = shifted(plan.X_WBase["right"], [0.01, 0, 0])
    report = check(plan, scenario)
    assert problems_with(report, "plan", "X_WBase.right differs")


# ---------------------------------------------------------------------------------------
# Segment kinds
# ---------------------------------------------------------------------------------------


def test_carry_labelled_operate(hold_plan, scenario):
    plan = copy.deepcopy(hold_plan)
    plan.segments[1].kind = "operate"
    plan.segments[1].operations = []
    report = check(plan, scenario)
    assert problems_with(report, "segment 1 (operate)", "board pose, left q, right q changed")
    assert problems_with(report, "segment 1 (operate)", "without operations")


def test_both_arms_release(builder, regrasp_plan, scenario):
    plan = copy.deepcopy(regrasp_plan)
    s = plan.segments[4]
    s.grasp["left"] = None
    s.stability = []
    report = check(plan, scenario)
    assert problems_with(report, "segment 4 (release)", "exactly one arm must let go")
    assert problems_with(report, "segment 4 (release)", "not held by any arm")


def test_reach_without_grasp(regrasp_plan, scenario):
    """Without the grasp after it the reach parks the arm (allowed), but the carry that
    follows changes the free arm's grasp: that is reported."""
    plan = copy.deepcopy(regrasp_plan)
    del plan.segments[6]  # the grasp after the reach
    report = check(plan, scenario)
    assert not problems_with(report, "segment 5 (reach)")
    assert problems_with(report, "segment 6 (carry)", "right grasp changed from None to")


def _parked(builder, plan, k: int, arm: str, dp) -> np.ndarray:
    """The joints of ``arm`` with its TCP moved by dp (3,) [m] in the world from where it
    is at segment k (IK nearest to its joints there)."""
    q = plan.segments[k].q[arm]
    X = builder.model.X_WBase[arm] @ K.forward_kinematics(q)
    X[:3, 3] += dp
    X_BaseG = np.linalg.inv(builder.model.X_WBase[arm]) @ X
    q_new, ok = K.best_ik(X_BaseG, K.sample_q7(16), q)
    assert ok
    return q_new


def _parking_reach(builder, after, arm, q_arm):
    q = {a: np.array(after.q[a]) for a in ARMS}
    q[arm] = q_arm
    G = {a: None if after.grasp[a] is None else _edge(builder, after.grasp[a].id) for a in ARMS}
    return builder.config(after.X_WB, G, q, "reach", intermediate=True)


def _edge(builder, grasp_id):
    return edge_grasp(builder.size, *_parse(grasp_id))


def test_parking_reach_in_the_middle_of_a_plan(builder, regrasp_plan, scenario):
    """After its release the right arm moves up and away (a reach not followed by a
    grasp), then reaches for its new grasp: a valid plan."""
    plan = copy.deepcopy(regrasp_plan)
    q_up = _parked(builder, plan, 4, "right", [0.0, 0.0, 0.12])
    plan.segments.insert(5, _parking_reach(builder, plan.segments[4], "right", q_up))
    assert [s.kind for s in plan.segments[4:8]] == ["release", "reach", "reach", "grasp"]
    report = check(plan, scenario)
    assert report.ok, report.problems


def test_parking_reach_ends_a_plan(builder, regrasp_plan, scenario):
    """A plan whose last operation is done before a one-arm hold, and whose last segments
    release and park the free arm (as a baseline's may end): valid."""
    plan = copy.deepcopy(regrasp_plan)
    plan.task = Task(board=builder.board, seed=None, operations=OPS[:2])
    plan.segments = plan.segments[:5]
    q_up = _parked(builder, plan, 4, "right", [0.0, 0.0, 0.12])
    plan.segments.append(_parking_reach(builder, plan.segments[4], "right", q_up))
    report = check(plan, scenario)
    assert report.ok, report.problems
    # Parked into the board instead: its open hand is checked against the board (it is
    # at no grasp), and the collision is reported.
    into = copy.deepcopy(plan)
    X_WG = into.segments[4].X_WB @ into.segments[3].grasp["right"].X_BG
    q_in = _parked(builder, into, 4, "right", 0.04 * X_WG[:3, 2])  # 4 cm in along z_G
    into.segments[5] = _parking_reach(builder, into.segments[4], "right", q_in)
    report = check(into, scenario)
    assert problems_with(report, "segment 5 (reach)", "collision", "right_board")
    assert len(report.problems) == 1, report.problems


def test_reach_moving_the_holder(regrasp_plan, scenario):
    plan = copy.deepcopy(regrasp_plan)
    plan.segments[5].q["left"] = plan.segments[5].q["left"] + 0.01
    report = check(plan, scenario)
    assert problems_with(report, "segment 5 (reach)", "left holds the board but its q changed")


# ---------------------------------------------------------------------------------------
# Stability
# ---------------------------------------------------------------------------------------


def test_unstable_operation(scenario):
    """A 150 N push, honestly certified: u > 1."""
    ops = (drill(0, [0.10, 0.05, 0.01], force=150.0, torque=0.5),)
    b = Builder(scenario, ops)
    default = DefaultHoldGrasps(scenario)
    G = {"left": default[scenario.arms[0]], "right": default[scenario.arms[1]]}
    q = b.ik(b.X0, G)
    plan = b.plan(b.config(b.X0, G, q), [b.config(b.X0, G, q, "operate", ["drill0"])])
    report = check(plan, scenario)
    assert len(report.problems) == 1
    assert problems_with(report, "segment 0 (operate)", "certificate drill0: unstable, u = ")


def test_tampered_wrench(hold_plan, scenario):
    plan = copy.deepcopy(hold_plan)
    cert = plan.segments[2].stability[1]
    cert.w_G["left"] = cert.w_G["left"] * 1.1
    report = check(plan, scenario)
    assert problems_with(report, "segment 2 (operate)", "certificate drill2", "do not balance")
    assert problems_with(
        report, "segment 2 (operate)", "certificate drill2", "joint torques differ"
    )


def test_tampered_utilisation(hold_plan, scenario):
    plan = copy.deepcopy(hold_plan)
    plan.segments[1].stability[0].u -= 0.1
    report = check(plan, scenario)
    assert problems_with(
        report, "segment 1 (carry)", "certificate gravity", "below the recomputed optimum"
    )
    assert problems_with(
        report, "segment 1 (carry)", "certificate gravity", "more than the recorded u"
    )


def test_tampered_torque(hold_plan, scenario):
    plan = copy.deepcopy(hold_plan)
    plan.initial.stability[0].tau["right"][3] += 0.01
    report = check(plan, scenario)
    assert report.problems == [
        "initial: certificate gravity: recorded joint torques differ from g(q) + J^T w by 0.01 N m"
    ]


def test_missing_certificate_and_wrong_arms(hold_plan, scenario):
    plan = copy.deepcopy(hold_plan)
    plan.segments[1].stability = []
    plan.segments[2].stability[0].w_G["right"] = None
    report = check(plan, scenario)
    assert problems_with(report, "segment 1 (carry)", "certificates are for operations []")
    assert problems_with(report, "segment 2 (operate)", "exactly for the holding arms")


def test_raise_if_failed(hold_plan, scenario):
    plan = copy.deepcopy(hold_plan)
    plan.segments[0].operations = []
    report = check(plan, scenario)
    with pytest.raises(V.PlanCheckError) as e:
        report.raise_if_failed()
    for p in report.problems:
        assert p in str(e.value)


def test_gripper_box_inversion_and_lp_fallback(builder, hold_plan, scenario):
    """A box no GripperModel has goes through the checker's own LP, which agrees with the
    batched stability check where both apply."""
    w_min, w_max = GripperModel(grip_force=50.0, mu=0.6).wrench_box()
    model = V.gripper_from_box(w_min, w_max)
    np.testing.assert_allclose(model.wrench_box()[1], w_max, rtol=1e-12)
    assert V.gripper_from_box(w_min * 0.5, w_max) is None
    c = hold_plan.segments[2]
    X_BG = np.array([c.grasp[a].X_BG for a in ARMS])
    q = np.array([c.q[a] for a in ARMS])
    X_WBase = np.array([hold_plan.X_WBase[a] for a in ARMS])
    w_h = builder.ops["drill1"].wrench_B()
    u_lp = V._lp_optimum(c.X_WB, X_BG, q, X_WBase, 2.4, w_h, w_min, w_max, TAU_MAX, 0.02)
    u = check_stability(c.X_WB, X_BG, q, X_WBase, 2.4, w_h, gripper=model).u
    assert u_lp == pytest.approx(u, abs=1e-7)
    # An asymmetric box: every certificate is still checked (here: the box is tighter).
    plan = copy.deepcopy(hold_plan)
    plan.w_min = plan.w_min * 0.9
    report = check(plan, scenario)
    assert not report.ok
    assert all("box" in p or "below the recomputed optimum" in p for p in report.problems)


def test_forty_segments(builder, hold_plan, scenario):
    """A plan of 40 segments (20 carries and 20 drillings) is checked, every configuration
    and certificate of it (its time: benchmarks/bench_checks.py)."""
    ops = tuple(drill(i, [0.1 * np.cos(i), 0.08 * np.sin(i), 0.01]) for i in range(20))
    b = Builder(scenario, ops)
    G = {a: edge_grasp(b.size, *_parse(hold_plan.initial.grasp[a].id)) for a in ARMS}
    q = b.ik(b.X0, G)
    segments, X = [], b.X0
    for i in range(20):
        X = shifted(b.X0, [0.03 * np.sin(i), 0.03 * np.cos(i), 0.02 * (i % 3)])
        q = b.ik(X, G, q)
        segments.append(b.config(X, G, q, "carry"))
        segments.append(b.config(X, G, q, "operate", [f"drill{i}"]))
    plan = b.plan(b.config(b.X0, G, b.ik(b.X0, G)), segments)
    report = V.validate_plan(plan, scenario, collision_model=b.model)
    assert report.ok, report.problems
    assert report.checked["segments"] == 40
    assert report.checked["configurations"] == report.checked["collision"] == 41
    assert report.checked["fk"] == 2 * 41 and report.checked["certificates"] == 41


def _parse(grasp_id):
    edge, s, flip = grasp_id.split("/")
    return edge, float(s), flip
