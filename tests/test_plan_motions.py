"""Joint paths for a plan's motions (bimanual.motion.plan_motions): a two-arm carry gets
one continuous joint path per arm that keeps the board rigid between the hands, the
configurations' joints and grasps follow the paths, the holds are certified at those
joints, and a plan without joint paths is refused naming its segment and arm."""

import numpy as np
import pytest

from bimanual.core import kinematics
from bimanual.core.plan import ARMS
from bimanual.core.tasks import generate_task
from bimanual.motion.plan_motions import MotionFailure, MotionParams, flip_grasp, plan_motions
from bimanual.motion.redundancy import RZ_PI, RedundancyParams
from bimanual.planners.ours import certify, make_workcell
from bimanual.scenario import load_scenario
from bimanual.simulate import hold_plan


def rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


@pytest.fixture(scope="module")
def setting():
    task = generate_task("drilling", 0)
    scenario = load_scenario()
    workcell, _ = make_workcell(task, scenario)
    X = hold_plan(scenario, task).initial.X_WB.copy()
    X[2, 3] += 0.05
    plan = hold_plan(scenario, task, carry_to=X @ rz(0.3))
    by_id = {op.id: op for op in task.operations}

    def cert(config, op):
        return certify(config, workcell, None if op is None else by_id[op])

    def run(params=None):
        return plan_motions(
            plan.initial, plan.segments, workcell.collision, task.board.mass_kg, cert, params,
            operation_wrenches={op.id: op.wrench_B() for op in task.operations},
            gripper=workcell.gripper, tau_max=workcell.tau_max,
        )  # fmt: skip

    return plan, workcell, run


@pytest.mark.slow
def test_a_carry_gets_continuous_joint_paths_that_keep_the_board_rigid(setting):
    plan, workcell, run = setting
    motions = run()
    assert [s.kind for s in motions.segments] == [s.kind for s in plan.segments]
    carry = motions.segments[0]
    assert carry.kind == "carry" and carry.path is not None
    t = np.asarray(carry.path["t"])
    assert t[0] == 0.0 and np.all(np.diff(t) > 0) and t[-1] == pytest.approx(carry.duration_s)
    step = RedundancyParams().max_step_rad
    X = {}
    for a in ARMS:
        q = np.asarray(carry.path[f"q_{a}"])
        assert len(q) == len(t)
        assert np.abs(np.diff(q, axis=0)).max() <= step + 1e-12
        X[a] = workcell.collision.X_WBase[a] @ kinematics.forward_kinematics(q)
        # The path starts at the initial joints and ends at the carry's configuration.
        np.testing.assert_allclose(q[0], motions.initial.q[a], atol=1e-12)
        np.testing.assert_allclose(q[-1], carry.q[a], atol=1e-12)
    # The board is rigid between the hands: their relative pose is constant (the hands
    # may hold either way round about their approach axes, the grasp records which).
    rel = np.linalg.inv(X["left"]) @ X["right"]
    np.testing.assert_allclose(rel, np.repeat(rel[:1], len(rel), 0), atol=1e-6)
    for config in (motions.initial, carry):
        for a in ARMS:
            X_fk = workcell.collision.X_WBase[a] @ kinematics.forward_kinematics(config.q[a])
            np.testing.assert_allclose(X_fk, config.X_WB @ config.grasp[a].X_BG, atol=1e-6)


@pytest.mark.slow
def test_the_holds_are_certified_at_the_chosen_joints(setting):
    _, workcell, run = setting
    motions = run()
    for config in (motions.initial, *motions.segments):
        for c in config.stability:
            assert c.u <= 1.0
            again = certify(config, workcell, None)
            if c.operation is None:
                assert again.u == pytest.approx(c.u, abs=1e-6)
    assert motions.stats["min_margin_rad"] >= RedundancyParams().floor_rad
    assert motions.stats["worst_utilisation"] <= 1.0


@pytest.mark.slow
def test_the_same_plan_gives_the_same_joint_paths(setting):
    _, _, run = setting
    a, b = run(), run()
    for s, t in zip(a.segments, b.segments, strict=True):
        if s.path is not None:
            for a_ in ARMS:
                np.testing.assert_array_equal(s.path[f"q_{a_}"], t.path[f"q_{a_}"])


@pytest.mark.slow
def test_a_plan_without_a_joint_path_is_refused_naming_the_segment_and_arm(setting):
    _, _, run = setting
    strict = MotionParams(redundancy=RedundancyParams(floor_rad=0.6, margin_cap_rad=0.7))
    with pytest.raises(MotionFailure) as info:
        run(strict)
    k, arm, reason = info.value.failures[0]
    assert arm in ARMS and k in (-1, 0)
    assert "within 0.60 rad of a joint limit" in reason and f"the {arm} arm" in reason


def test_a_flipped_grasp_is_the_same_grasp_turned_half_a_turn():
    task = generate_task("drilling", 0)
    g = hold_plan(load_scenario(), task).initial.grasp["left"]
    f = flip_grasp(g)
    assert f.id[:-1] == g.id[:-1] and f.id[-1] != g.id[-1]
    np.testing.assert_allclose(f.X_BG, g.X_BG @ RZ_PI, atol=1e-15)
    np.testing.assert_allclose(flip_grasp(f).X_BG, g.X_BG, atol=1e-15)


def test_a_board_turned_about_a_pivot_keeps_that_point_still_when_it_does_not_move():
    from bimanual.motion.paths import default_promp
    from bimanual.motion.plan_motions import board_path, carry_pivots

    X0 = np.eye(4)
    X0[:3, 3] = [0.5, 0.0, 0.4]
    p_B = np.array([0.3, 0.1, 0.0])  # a holder's TCP, say
    # The goal: the board turned by 0.8 rad about the vertical through p_B.
    T = np.eye(4)
    T[:3, 3] = p_B
    X1 = X0 @ T @ rz(0.8) @ np.linalg.inv(T)
    params = MotionParams()
    X, tau, _ = board_path(default_promp(), X0, X1, [], np.array([0.6, 0.4, 0.02]), params,
                           pivot_B=p_B)  # fmt: skip
    points = X[:, :3, :3] @ p_B + X[:, :3, 3]
    np.testing.assert_allclose(points, np.repeat(points[:1], len(points), 0), atol=1e-9)
    np.testing.assert_allclose(X[0], X0, atol=1e-9)
    np.testing.assert_allclose(X[-1], X1, atol=1e-9)
    assert tau[0] == 0.0 and tau[-1] == 1.0
    # About the origin instead, that point swings away.
    Xo, _, _ = board_path(default_promp(), X0, X1, [], np.array([0.6, 0.4, 0.02]), params)
    swing = np.linalg.norm(Xo[:, :3, :3] @ p_B + Xo[:, :3, 3] - points[0], axis=1).max()
    assert swing > 0.05
    pivots = carry_pivots({"left": T, "right": np.eye(4)})
    np.testing.assert_allclose(pivots[0], 0.0)
    np.testing.assert_allclose(pivots[1], 0.5 * p_B)
    assert len(pivots) == 4


def test_the_edge_check_accepts_a_followable_plan_and_names_what_is_not(setting):
    """motions_alone (the planner's edge check) passes the carry that plan_motions makes
    executable, and names the segment and arm of one whose holds are out of reach."""
    from bimanual.motion.plan_motions import motions_alone

    plan, workcell, _ = setting
    cache: dict = {}
    assert motions_alone(plan.initial, plan.segments, workcell.collision, cache=cache) == []
    n = len(cache)
    assert motions_alone(plan.initial, plan.segments, workcell.collision, cache=cache) == []
    assert len(cache) == n  # the second call is lookups only
    far = plan.segments[0]
    X = far.X_WB.copy()
    X[0, 3] += 1.5  # 1.5 m further: neither arm reaches the goal
    carry = type(far)(**{**far.__dict__, "X_WB": X})
    failures = motions_alone(plan.initial, [carry], workcell.collision)
    assert failures and {k for k, _, _ in failures} == {0}
    assert all(f"the {arm} arm" in why for _, arm, why in failures)


def test_a_reach_always_comes_in_along_a_straight_approach():
    """No alternative lands from free space on the grasp itself: where no straight
    approach is followable, the full one stays (and the chain fails on it, by name)."""
    from bimanual.motion.paths import default_promp
    from bimanual.motion.plan_motions import reach_path

    task = generate_task("drilling", 0)
    scenario = load_scenario()
    workcell, _ = make_workcell(task, scenario)
    plan = hold_plan(scenario, task)
    X_WB = plan.initial.X_WB
    X_WG = X_WB @ plan.initial.grasp["left"].X_BG
    params = MotionParams()
    for X_WBase in (workcell.X_WBase["left"], workcell.X_WBase["left"] @ _far()):
        shape = reach_path(default_promp(), X_WB, X_WG, X_WG, retreat=True, approach=True,
                           boxes=list(workcell.collision.boxes),
                           board_size=np.asarray(workcell.collision.board_size), arm="left",
                           params=params, X_WBase=X_WBase)  # fmt: skip
        assert shape.approaches and all(len(X) > 1 for X in shape.approaches)
        np.testing.assert_allclose(shape.approaches[0][-1], X_WG, atol=1e-12)
        assert shape.retreat is not None and len(shape.retreat) > 1


def _far() -> np.ndarray:
    """A base 3 m away: nothing is followable from it."""
    T = np.eye(4)
    T[0, 3] = -3.0
    return T


def test_a_reach_middle_keeps_its_smallest_singular_value_above_the_floor():
    """A reach's free-space middle does not pass through sigma_min below
    ``MotionParams.middle_sigma_floor`` where another middle keeps above it (the
    simulation tracks the TCP, and near a singularity it leaves the path). The right hand
    reaches from 10 cm behind the grasp (-x, 0, b) over to (+y, 0, a): without a floor its
    joint path dips to sigma_min 0.083 (measured), with 0.09 it stays above."""
    import dataclasses

    from test_joint_paths import reach_plan

    from bimanual.core.grasps import edge_grasp
    from bimanual.core.plan import ArmGrasp
    from bimanual.core.tasks import BoardSpec

    scenario = load_scenario()
    plan = reach_plan(scenario, approach_m=0.08)
    # A light board: one hand holds it at its edge (the test is about the free hand).
    task = type(plan.task)(BoardSpec(mass_kg=0.3), None, plan.task.operations)
    workcell, _ = make_workcell(task, scenario)
    by_id = {op.id: op for op in task.operations}
    base = {a: np.linalg.inv(plan.X_WBase[a]) for a in ARMS}
    X_WG = plan.X_WBase["right"] @ kinematics.forward_kinematics(plan.initial.q["right"])
    X_WG[:3, 3] -= 0.10 * X_WG[:3, 2]
    q_r, ok = kinematics.best_ik(base["right"] @ X_WG)
    assert ok
    initial = dataclasses.replace(plan.initial, q={**plan.initial.q, "right": q_r})
    g = edge_grasp(task.board.size_m, "+y", 0.0, "a")
    q_g, ok = kinematics.best_ik(base["right"] @ plan.initial.X_WB @ g.X_BG)
    assert ok
    segments = []
    for seg in plan.segments:
        grasp = dict(seg.grasp)
        if grasp["right"] is not None:
            grasp["right"] = ArmGrasp(g.id, g.X_BG)
        segments.append(dataclasses.replace(seg, path=None, grasp=grasp,
                                            q={**seg.q, "right": q_g}))  # fmt: skip

    def reach_sigma(floor: float) -> float:
        motions = plan_motions(
            initial, segments, workcell.collision, task.board.mass_kg,
            lambda c, op: certify(c, workcell, None if op is None else by_id[op]),
            MotionParams(middle_sigma_floor=floor),
            operation_wrenches={op.id: op.wrench_B() for op in task.operations},
            gripper=workcell.gripper, tau_max=workcell.tau_max,
        )  # fmt: skip
        reach = motions.segments[0]
        assert reach.kind == "reach" and reach.path is not None
        return float(kinematics.min_singular_value(np.asarray(reach.path["q_right"])).min())

    assert reach_sigma(0.0) < 0.09  # the case is one the floor changes
    assert reach_sigma(0.09) >= 0.09


def test_the_floors_refuse_negative_values():
    from bimanual.core.candidates import CandidateParams

    with pytest.raises(ValueError, match="MotionParams.middle_sigma_floor"):
        MotionParams(middle_sigma_floor=-0.01)
    with pytest.raises(ValueError, match="CandidateParams.limit_floor_rad"):
        CandidateParams(limit_floor_rad=float("nan"))


@pytest.mark.slow
def test_the_paths_timing_keeps_the_joint_accelerations_the_plan_checker_measures(setting):
    """Each timed joint path keeps its finite-difference accelerations (the plan checker's,
    bimanual.core.validate) within MotionParams.joint_acceleration_scale of the Panda's
    limits, and its velocities within joint_speed_scale."""
    from bimanual.core.panda import A_MAX, V_MAX

    _, _, run = setting
    # Fast limits elsewhere, so that the accelerations bound the timing.
    params = MotionParams(min_motion_s=0.05, max_tcp_speed_m_s=10.0, max_tcp_rate_rad_s=10.0,
                          joint_speed_scale=1.0, joint_acceleration_scale=0.5)  # fmt: skip
    motions = run(params)
    checked = 0
    for seg in motions.segments:
        if seg.path is None:
            continue
        t = np.asarray(seg.path["t"])
        dt = np.diff(t)
        for a in ARMS:
            V = np.diff(np.asarray(seg.path[f"q_{a}"]), axis=0) / dt[:, None]
            assert np.all(np.abs(V) <= params.joint_speed_scale * V_MAX + 1e-9)
            A = 2.0 * np.diff(V, axis=0) / (dt[:-1] + dt[1:])[:, None]
            # The bound is active (the timing stretches to it): equal to rounding.
            assert np.all(np.abs(A) <= params.joint_acceleration_scale * A_MAX * (1 + 1e-6))
            checked += 1
    assert checked >= 2
