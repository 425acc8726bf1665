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


# ---------------------------------------------------------------------------------------
# Every check, one corruption each
# ---------------------------------------------------------------------------------------
#
# Each check of the checker (each ``self.problem(...)`` call in bimanual/core/validate.py)
# has an entry below: a valid plan, corrupted in one way, must get that check's message at
# the configuration it names. test_every_check_has_a_corruption keeps the list complete.


def _continuous_ik(builder, arm, X_WG, q_start):
    """Joint positions (K, 7) of ``arm`` along TCP poses X_WG (K, 4, 4), from q_start:
    Newton steps on the pseudo-inverse of the Jacobian from each sample's joints to the
    next pose (small steps: a continuous joint path, each sample on its pose to 1e-9)."""
    from scipy.spatial.transform import Rotation

    X_BaseW = np.linalg.inv(builder.model.X_WBase[arm])
    out = [np.array(q_start, float)]
    for X in X_WG[1:]:
        X_target = X_BaseW @ X
        q = out[-1].copy()
        for _ in range(20):
            X_q = K.forward_kinematics(q)
            err = np.r_[
                Rotation.from_matrix(X_target[:3, :3] @ X_q[:3, :3].T).as_rotvec(),
                X_target[:3, 3] - X_q[:3, 3],
            ]
            if np.abs(err).max() < 1e-12:
                break
            q = q + np.linalg.pinv(K.geometric_jacobian(q)) @ err
        assert np.abs(err).max() < 1e-9
        out.append(q)
    return np.array(out)


PATH_S = np.linspace(0.0, 1.0, 51)  # 51 samples, 20 ms apart over the 1 s motions


@pytest.fixture(scope="module")
def carry_path_plan(builder, hold_plan):
    """hold_plan with a joint path on its carry (segment 1): both arms by IK along the
    board's straight motion; the carry and the drilling after it end at its last sample."""
    b = builder
    plan = copy.deepcopy(hold_plan)
    prev, X1 = plan.segments[0], plan.segments[1].X_WB
    G = {a: _edge(b, prev.grasp[a].id) for a in ARMS}
    X_WB = [shifted(prev.X_WB, s * (X1[:3, 3] - prev.X_WB[:3, 3])) for s in PATH_S]
    Q = {a: _continuous_ik(b, a, [X @ G[a].X_BG for X in X_WB], prev.q[a]) for a in ARMS}
    q_end = {a: Q[a][-1] for a in ARMS}
    carry = b.config(X1, G, q_end, "carry")
    carry.path = {"t": PATH_S * carry.duration_s, "q_left": Q["left"], "q_right": Q["right"]}
    plan.segments[1] = carry
    plan.segments[2] = b.config(X1, G, q_end, "operate", ["drill1", "drill2"])
    return plan


def _retreat_path(builder, release, offsets):
    """The right arm's joints from its released grasp (segment ``release``) along its
    approach axis z_G by offsets (K,) [m] (negative: backing off), the left arm still."""
    X_WG0 = release.X_WB @ _edge(builder, "+y/-0.120/a").X_BG
    poses = []
    for dz in offsets:
        X = X_WG0.copy()
        X[:3, 3] += dz * X_WG0[:3, 2]
        poses.append(X)
    q_right = _continuous_ik(builder, "right", poses, release.q["right"])
    q_left = np.repeat(np.asarray(release.q["left"], float)[None], len(offsets), axis=0)
    return {"t": PATH_S.copy(), "q_left": q_left, "q_right": q_right}


@pytest.fixture(scope="module")
def reach_path_plan(builder, regrasp_plan):
    """regrasp_plan with a parking reach after its release (segment 5): the free right
    hand backs off its released grasp 8 cm along its approach axis in 1 s, along a joint
    path; then the reach to the new grasp (segment 6) and the rest as before."""
    plan = copy.deepcopy(regrasp_plan)
    release = plan.segments[4]
    path = _retreat_path(builder, release, -0.08 * PATH_S)
    q = {"left": np.array(release.q["left"]), "right": path["q_right"][-1]}
    reach = _parking_reach(builder, release, "right", q["right"])
    reach.duration_s, reach.path = 1.0, path
    plan.segments.insert(5, reach)
    return plan


def test_plans_with_joint_paths_pass(scenario, carry_path_plan, reach_path_plan):
    for plan in (carry_path_plan, reach_path_plan):
        report = check(plan, scenario)
        assert report.ok, report.problems
        assert report.checked["paths"] == 1 and report.checked["path_samples"] == 51
    assert [s.kind for s in reach_path_plan.segments[4:8]] == ["release", "reach", "reach", "grasp"]


def _utilisations(plan, cert):
    """(box, torque) utilisation of a certificate's recorded wrenches and torques."""
    box = max(float(np.max(np.maximum(w / plan.w_max, w / plan.w_min)))
              for w in cert.w_G.values() if w is not None)  # fmt: skip
    tau = max(float(np.max(np.abs(t) / plan.tau_max)) for t in cert.tau.values() if t is not None)
    return box, tau


def _box_above_u(plans):
    """The plan's wrench box halved (a smaller box than the gripper's is allowed): the
    recorded wrenches use more of it than their u, the torques do not, so only the box
    check (and the optimum's) can see it. (The optimum uses box and torques alike: no u
    lies between the two utilisations.)"""
    p = plans["hold"]
    box, tau = _utilisations(p, p.segments[1].stability[0])
    assert box == pytest.approx(tau, rel=1e-6)
    p.w_min, p.w_max = 0.5 * p.w_min, 0.5 * p.w_max
    return p


def _torque_above_u(plans):
    """The plan's torque limits lowered so that the carry's recorded torques use more of
    them than its u, its wrenches unchanged: only the torque check (and the optimum's)
    can see it (a smaller tau_max than the Panda's is allowed)."""
    p = plans["hold"]
    p.tau_max = 0.5 * p.tau_max
    return p


def _set(obj, **fields):
    for k, v in fields.items():
        setattr(obj, k, v)


def _shift(p, k, dp=(0.0, 0.0, 0.001)):
    p.segments[k].X_WB = shifted(p.segments[k].X_WB, dp)
    return p


def _nudge(array, index, by):
    array = np.array(array, dtype=float)
    array[index] += by
    return array


def _into_board_reach(plans):
    """The parking reach's hand goes 4-5 cm into the board before it backs off."""
    p, b = plans["reach_path"], plans["builder"]
    offsets = -0.08 * PATH_S + 0.12 * np.sin(np.pi * PATH_S)
    p.segments[5].path = _retreat_path(b, p.segments[4], offsets)
    p.segments[5].q["right"] = p.segments[5].path["q_right"][-1]  # at the same pose
    return p


def _wrong_ops(p, k, ops):
    p.segments[k].operations = ops
    return p


def _replace_grasp(p, k, arm, grasp):
    p.segments[k].grasp[arm] = grasp
    return p


def _carry_onto_obstacle(plans):
    b, p = plans["builder"], plans["hold"]
    c = p.segments[1]
    G = {a: _edge(b, c.grasp[a].id) for a in ARMS}
    X = shifted(b.X0, [0.1, 0.0, -0.22])  # bottom face at z = 0.07, the obstacle's top 0.12
    q = b.ik(X, G, c.q)
    p.segments[1] = b.config(X, G, q, "carry")
    p.segments[2] = b.config(X, G, q, "operate", ["drill1", "drill2"])
    return p


def _release_both(p):
    p.segments[4].grasp["left"] = None
    p.segments[4].stability = []
    return p


def _carry_unheld(p):
    _release_both(p)
    p.segments[5].kind = "carry"
    return p


def _never_done(p):
    _set(p.segments[2], operations=["drill1"], stability=p.segments[2].stability[:1],
         duration_s=4.0)  # fmt: skip
    return p


def _out_of_order(p):
    p.segments[2].operations.reverse()
    p.segments[2].stability.reverse()
    return p


def _path(p, k, key, fn):
    p.segments[k].path[key] = fn(np.array(p.segments[k].path[key], float))
    return p


def _swap_times(t):
    t[[10, 11]] = t[[11, 10]]
    return t


def _faster(p, k, factor):
    p.segments[k].path["t"] = p.segments[k].path["t"] / factor
    p.segments[k].duration_s /= factor
    return p


# name: (the check's text in validate.py, the plan corrupted (plans -> plan), where, what
# its message says). Plans: "hold", "regrasp", "carry_path" (segment 1 has a path),
# "reach_path" (segment 5, a parking reach, has a path), fresh copies for each entry.
CHECKS = {
    "tau_max above the Panda's": (
        "exceeds the Panda's", lambda P: _set(P["hold"], tau_max=P["hold"].tau_max * 1.5)
        or P["hold"], "plan", "tau_max"),
    "box not around 0": (
        "the gripper box must satisfy w_min < 0 < w_max",
        lambda P: _set(P["hold"], w_min=_nudge(P["hold"].w_min, 0, 5.0)) or P["hold"], "plan",
        "w_min < 0 < w_max"),
    "box above the gripper's": (
        "the gripper box exceeds the scenario's gripper",
        lambda P: _set(P["hold"], w_max=P["hold"].w_max * 2.0) or P["hold"], "plan",
        "(up to 2 times)"),
    "base pose": (
        "differs from the scenario's base pose",
        lambda P: _set(P["hold"], X_WBase={**P["hold"].X_WBase, "right": shifted(
            P["hold"].X_WBase["right"], [0.01, 0, 0])}) or P["hold"], "plan", "X_WBase.right"),
    "a carry doing operations": (
        "segment does operations", lambda P: _wrong_ops(P["hold"], 1, ["drill1"]),
        "segment 1 (carry)", "a carry segment does operations ['drill1']"),
    "an operate without operations": (
        "an operate segment without operations", lambda P: _wrong_ops(P["hold"], 0, []),
        "segment 0 (operate)", "without operations"),
    "unknown operation": (
        "(not in the task)", lambda P: _wrong_ops(P["hold"], 0, ["drill9"]),
        "segment 0 (operate)", "unknown operation 'drill9'"),
    "operate duration": (
        "is not its operations'",
        lambda P: _set(P["hold"].segments[0], duration_s=5.0) or P["hold"],
        "segment 0 (operate)", "duration_s 5.0 is not its operations' 4.0 s"),
    "operation twice": (
        "is done more than once",
        lambda P: _wrong_ops(P["hold"], 2, ["drill0", "drill1", "drill2"]),
        "segment 2 (operate)", "'drill0' is done more than once (also in segment 0)"),
    "operation never done": (
        "is never done", lambda P: _never_done(P["hold"]), "plan", "'drill2' is never done"),
    "operations out of order": (
        "operations out of order", lambda P: _out_of_order(P["hold"]), "segment 2 (operate)",
        "'drill2' is done where"),
    "operate moving the board": (
        "(operate keeps the configuration)", lambda P: _shift(P["hold"], 0),
        "segment 0 (operate)", "board pose changed"),
    "carry changing a grasp": (
        "(carry keeps the grasps)", lambda P: _replace_grasp(P["hold"], 1, "left", ArmGrasp(
            "+x/+0.050/a", _edge(P["builder"], "+x/+0.050/a").X_BG)) or P["hold"],
        "segment 1 (carry)", "left grasp changed from +x/+0.000/a to +x/+0.050/a"),
    "carry of an unheld board": (
        "carry with no arm holding the board", lambda P: _carry_unheld(P["regrasp"]),
        "segment 5 (carry)", "carry with no arm holding"),
    "release of both grasps": (
        "exactly one arm must {verb}", lambda P: _release_both(P["regrasp"]),
        "segment 4 (release)", "exactly one arm must let go"),
    "grasp taking nothing": (
        "exactly one arm must {verb}",
        lambda P: _replace_grasp(P["regrasp"], 6, "right", None) or P["regrasp"],
        "segment 6 (grasp)", "exactly one arm must take a grasp"),
    "board moving in a release": (
        "board pose changed during a {s.kind}", lambda P: _shift(P["regrasp"], 4),
        "segment 4 (release)", "board pose changed during a release"),
    "board moving in a grasp": (
        "board pose changed during a {s.kind}", lambda P: _shift(P["regrasp"], 6),
        "segment 6 (grasp)", "board pose changed during a grasp"),
    "joints moving in a release": (
        "q changed during a {s.kind}",
        lambda P: _set(P["regrasp"].segments[4], q={**P["regrasp"].segments[4].q, "right":
            _nudge(P["regrasp"].segments[4].q["right"], 0, 0.01)}) or P["regrasp"],
        "segment 4 (release)", "right q changed during a release"),
    "joints moving in a grasp": (
        "q changed during a {s.kind}",
        lambda P: _set(P["regrasp"].segments[6], q={**P["regrasp"].segments[6].q, "left":
            _nudge(P["regrasp"].segments[6].q["left"], 0, 0.01)}) or P["regrasp"],
        "segment 6 (grasp)", "left q changed during a grasp"),
    "board moving in a reach": (
        "board pose changed during a reach", lambda P: _shift(P["regrasp"], 5),
        "segment 5 (reach)", "board pose changed during a reach"),
    "grasp changing in a reach": (
        "grasp changed during a reach", lambda P: _replace_grasp(
            P["regrasp"], 5, "right", P["regrasp"].segments[6].grasp["right"]) or P["regrasp"],
        "segment 5 (reach)", "right grasp changed during a reach"),
    "holder moving in a reach": (
        "holds the board but its q changed during a reach",
        lambda P: _set(P["regrasp"].segments[5], q={**P["regrasp"].segments[5].q, "left":
            P["regrasp"].segments[5].q["left"] + 0.01}) or P["regrasp"],
        "segment 5 (reach)", "left holds the board but its q changed"),
    "reach with both arms holding": (
        "reach with both arms holding the board", lambda P: _replace_grasp(
            P["regrasp"], 5, "right", P["regrasp"].segments[6].grasp["right"]) or P["regrasp"],
        "segment 5 (reach)", "reach with both arms holding"),
    "board not held": (
        "the board is not held by any arm", lambda P: _release_both(P["regrasp"]),
        "segment 4 (release)", "not held by any arm"),
    "joint limit": (
        "is beyond its limit", lambda P: _set(P["regrasp"].segments[5], q={
            **P["regrasp"].segments[5].q, "right": _nudge(P["regrasp"].segments[5].q["right"],
                                                          0, Q_MAX[0] + 0.05 -
                                                          P["regrasp"].segments[5].q["right"][0])})
        or P["regrasp"], "segment 5 (reach)", "right joint 1 at 2.9473 rad is beyond"),
    "X_BG not the same for one grasp": (
        "X_BG differs from elsewhere in the plan",
        lambda P: _set(P["hold"].segments[1].grasp["left"],
                       X_BG=shifted(P["hold"].segments[1].grasp["left"].X_BG, [0.0, 0.01, 0.0]))
        or P["hold"], "segment 1 (carry)", "left grasp +x/+0.000/a: X_BG differs"),
    "grasp id off the board": (
        "names no grasp on the board",
        lambda P: _set(P["hold"].initial.grasp["left"], id="+x/0.900/a") or P["hold"],
        "initial", "left grasp +x/0.900/a names no grasp on the board: s = 0.9 m is beyond"),
    "grasp id naming no edge grasp": (
        "names no edge grasp", lambda P: _set(P["hold"].initial.grasp["left"], id="my grasp")
        or P["hold"], "initial", "left grasp 'my grasp' names no edge grasp"),
    "X_BG not its id's": (
        "X_BG is not the grasp its id names",
        lambda P: _set(P["hold"].initial.grasp["left"],
                       X_BG=shifted(P["hold"].initial.grasp["left"].X_BG, [-0.01, 0.0, 0.0]))
        or P["hold"], "initial", "left grasp +x/+0.000/a: X_BG is not the grasp its id names"),
    "TCP off its grasp": (
        "(forward kinematics of q against X_WB X_BG)", lambda P: _shift(P["hold"], 1,
                                                                         (0.0, 0.0, 0.005)),
        "segment 1 (carry)", "TCP is 5.00 mm"),
    "collision": (
        "collision: {', '.join(pairs)}", _carry_onto_obstacle, "segment 1 (carry)",
        "board_obstacle"),
    "path on an operate": (
        "has a joint path (only carry and reach may)",
        lambda P: _set(P["carry_path"].segments[2], path=copy.deepcopy(
            P["carry_path"].segments[1].path)) or P["carry_path"], "segment 2 (operate)",
        "has a joint path (only carry and reach may)"),
    "path starting late": (
        "the path starts at t = ",
        lambda P: _path(P["carry_path"], 1, "t", lambda t: t + 0.1),
        "segment 1 (carry)", "the path starts at t = 0.1 s, not 0"),
    "path times not increasing": (
        "the path's times are not strictly increasing",
        lambda P: _path(P["carry_path"], 1, "t", _swap_times), "segment 1 (carry)",
        "not strictly increasing"),
    "path ending before the segment": (
        "but the segment lasts",
        lambda P: _set(P["carry_path"].segments[1], duration_s=1.5) or P["carry_path"],
        "segment 1 (carry)", "the path ends at t = 1 s but the segment lasts 1.5 s"),
    "path not starting at the previous joints": (
        "joints are not the previous configuration's",
        lambda P: _path(P["carry_path"], 1, "q_left", lambda q: _nudge(q, (0, 2), 0.01)),
        "segment 1 (carry)", "the path's first left joints"),
    "path not ending at the segment's joints": (
        "joints are not this segment's",
        lambda P: _path(P["carry_path"], 1, "q_right", lambda q: _nudge(q, (-1, 2), 0.01)),
        "segment 1 (carry)", "the path's last right joints"),
    "holder moving along a reach's path": (
        "but moves {moved:.4g} rad along",
        lambda P: _path(P["reach_path"], 5, "q_left", lambda q: _nudge(q, (25, 3), 0.01)),
        "segment 5 (reach)", "the left arm holds the board but moves 0.01 rad along"),
    "path beyond the joint limits": (
        "joints beyond their limits at",
        lambda P: _path(P["reach_path"], 5, "q_right", lambda q: _nudge(
            q, (slice(20, 31), 6), Q_MAX[6] + 0.01 - q[20:31, 6])), "segment 5 (reach)",
        "right joints beyond their limits at 11 path sample(s)"),
    "collision along a path": (
        "collision at {len(bad)} path sample(s)", _into_board_reach, "segment 5 (reach)",
        "right_board"),
    "path too fast": (
        "joint velocity at", lambda P: _faster(P["carry_path"], 1, 20.0), "segment 1 (carry)",
        "of its limit"),
    "path accelerating too hard": (
        "joint acceleration at",
        lambda P: _path(P["reach_path"], 5, "q_right", lambda q: _nudge(q, (25, 0), 0.02)),
        "segment 5 (reach)", "right joint acceleration at"),
    "second holder leaving its grasp along a carry": (
        "TCP leaves its grasp along the carry's path",
        lambda P: _path(P["carry_path"], 1, "q_right", lambda q: _nudge(q, (25, 0), 0.01)),
        "segment 1 (carry)", "the right TCP leaves its grasp"),
    "certificates for the wrong operations": (
        "certificates are for operations",
        lambda P: _set(P["hold"].segments[1], stability=[]) or P["hold"], "segment 1 (carry)",
        "certificates are for operations [], expected [None]"),
    "certificate for an unknown operation": (
        "certificate for unknown operation",
        lambda P: _set(P["hold"].segments[1].stability[0], operation="drill9") or P["hold"],
        "segment 1 (carry)", "certificate for unknown operation 'drill9'"),
    "unstable certificate": (
        "unstable, u = ", lambda P: _set(P["hold"].segments[1].stability[0], u=1.5)
        or P["hold"], "segment 1 (carry)", "certificate gravity: unstable, u = 1.5000 > 1.0"),
    "certificate for other arms": (
        "must be given exactly for the holding",
        lambda P: _set(P["hold"].segments[2].stability[0],
                       w_G={**P["hold"].segments[2].stability[0].w_G, "right": None})
        or P["hold"], "segment 2 (operate)", "exactly for the holding arms"),
    "wrenches not balancing": (
        "the wrenches do not balance the board",
        lambda P: _set(P["hold"].segments[2].stability[1], w_G={
            **P["hold"].segments[2].stability[1].w_G,
            "left": P["hold"].segments[2].stability[1].w_G["left"] * 1.1}) or P["hold"],
        "segment 2 (operate)", "certificate drill2: the wrenches do not balance"),
    "box above the recorded u": (
        "a gripper wrench uses", _box_above_u, "segment 1 (carry)",
        "a gripper wrench uses"),
    "torques not g + J^T w": (
        "recorded joint torques differ from g(q) + J^T w",
        lambda P: _set(P["hold"].initial.stability[0], tau={
            **P["hold"].initial.stability[0].tau,
            "right": _nudge(P["hold"].initial.stability[0].tau["right"], 3, 0.01)})
        or P["hold"], "initial", "differ from g(q) + J^T w by 0.01 N m"),
    "torques above the recorded u": (
        "a joint torque uses", _torque_above_u, "segment 1 (carry)", "a joint torque uses"),
    "u below the optimum": (
        "is below the recomputed optimum",
        lambda P: _set(P["hold"].segments[1].stability[0],
                       u=P["hold"].segments[1].stability[0].u - 0.1) or P["hold"],
        "segment 1 (carry)", "certificate gravity: recorded u = "),
}  # fmt: skip

# Checks whose corruption cannot avoid setting off others (what else is reported).
ALSO = {
    "box above the recorded u": "below the recomputed optimum",
    "torques above the recorded u": "below the recomputed optimum",
}


@pytest.fixture()
def plans(builder, hold_plan, regrasp_plan, carry_path_plan, reach_path_plan):
    """Fresh copies of the valid plans, for one corruption."""
    out = {"hold": hold_plan, "regrasp": regrasp_plan, "carry_path": carry_path_plan,
           "reach_path": reach_path_plan}  # fmt: skip
    out = {k: copy.deepcopy(v) for k, v in out.items()}
    out["builder"] = builder
    return out


@pytest.mark.parametrize("name", list(CHECKS))
def test_each_check_fires_on_its_corruption(name, plans, scenario):
    _, corrupt, where, what = CHECKS[name]
    report = check(corrupt(plans), scenario)
    hits = [p for p in report.problems if p.startswith(f"{where}: ") and what in p]
    assert hits, report.problems


def test_box_and_torque_checks_fire_alone(plans, scenario):
    """The box and the torque checks each see their own excess, not the other's."""
    for name, other in (("box above the recorded u", "a joint torque uses"),
                        ("torques above the recorded u", "a gripper wrench uses")):  # fmt: skip
        report = check(CHECKS[name][1](copy.deepcopy(plans)), scenario)
        assert not problems_with(report, other), (name, report.problems)
        assert problems_with(report, ALSO[name])


def _problem_calls():
    """The message argument of each self.problem(where, what) call in validate.py, as
    source text."""
    import ast
    import inspect

    tree = ast.parse(inspect.getsource(V))
    return [
        ast.unparse(node.args[1])
        for node in ast.walk(tree)
        if isinstance(node, ast.Call)
        and isinstance(node.func, ast.Attribute)
        and node.func.attr == "problem"
        and len(node.args) == 2
    ]


def test_every_check_has_a_corruption():
    """Each check names one call (its text is found in exactly one), and each call is
    some check's."""
    calls = _problem_calls()
    assert len(calls) >= 50
    covered = set()
    for name, (text, *_rest) in CHECKS.items():
        found = [i for i, c in enumerate(calls) if text in c]
        assert len(found) == 1, (name, text, [calls[i] for i in found])
        covered.add(found[0])
    missing = [calls[i] for i in range(len(calls)) if i not in covered]
    assert not missing, missing
