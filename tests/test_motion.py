"""The motion check (bimanual.planners.motion), the search's move exclusion and the
intermediate search's exclusions."""

from __future__ import annotations

import numpy as np
import pytest

from bimanual.core import kinematics
from bimanual.core.collision import WorkcellCollisionModel
from bimanual.core.tasks import BoardSpec, Operation, Task
from bimanual.planners.motion import (
    MotionCheckParams,
    MotionController,
    MotionInfeasible,
    branch_solutions,
    carry_arrival,
    keep_branches,
    rollout,
)
from bimanual.planners.ours import certify, make_workcell
from bimanual.scenario import load_scenario
from bimanual.simulate import hold_plan
from bimanual.systems.promp_source import SampledPath, follow_path

DRILL = Operation("d", "drill", [0.1, 0.05, 0.01], [0, 0, -18.0], [0, 0, -1.0], 0.4)


@pytest.fixture(scope="module")
def setting():
    scenario = load_scenario()
    task = Task(BoardSpec(), None, (DRILL,))
    workcell, _ = make_workcell(task, scenario)
    return scenario, task, workcell, MotionController(workcell.collision, MotionCheckParams())


def _carry_plan(scenario, task, dp):
    X1 = scenario.board.initial_pose().GetAsMatrix4().copy()
    X1[:3, 3] += dp
    return hold_plan(scenario, task, carry_to=X1, carry_s=2.0)


def test_a_short_carry_is_followed_and_its_joints_end_on_the_goal_pose(setting):
    """A 4 cm carry: the rollout keeps the grasps' poses exactly (FK of the new joint
    positions is the plan's TCP pose), the joints end near where they started (the arms
    stay on their branch, whatever IK solution the plan lists at the goal), and the later
    segments take them over."""
    scenario, task, workcell, controller = setting
    plan = _carry_plan(scenario, task, [0.0, 0.02, 0.035])
    changed = rollout(plan, 0, workcell.collision, lambda c: certify(c, workcell),
                      controller=controller)  # fmt: skip
    assert changed  # the plan's goal IK is another solution than the one the arms reach
    for seg in plan.segments:
        for arm in seg.holding():
            X = plan.X_WBase[arm] @ kinematics.forward_kinematics(seg.q[arm])
            assert X == pytest.approx(seg.X_WB @ seg.grasp[arm].X_BG, abs=1e-8)
            assert np.abs(seg.q[arm] - plan.initial.q[arm]).max() < 0.3
    for arm in ("left", "right"):
        assert plan.segments[-1].q[arm] == pytest.approx(plan.segments[0].q[arm], abs=1e-12)


def test_branch_solutions_are_ik_solutions_nearest_first():
    q_ref = np.array([0.3, -0.4, 0.2, -2.0, 0.1, 1.8, 0.7])
    X = kinematics.forward_kinematics(q_ref + 0.05)
    sols = branch_solutions(X, q_ref)
    assert len(sols) >= 13
    dist = [np.abs(s - q_ref).max() for s in sols]
    assert dist == sorted(dist)
    assert dist[0] < 0.3  # q7 on a 0.1 rad grid
    for s in sols:
        assert kinematics.forward_kinematics(s) == pytest.approx(X, abs=1e-9)


def test_carry_arrival_follows_the_pose_continuously():
    """A 5 cm move with a 0.3 rad turn: the predicted joints put the TCP at the goal and
    stay near the start (no branch change)."""
    q0 = np.array([0.3, -0.4, 0.2, -2.0, 0.1, 1.8, 0.7])
    X0 = kinematics.forward_kinematics(q0)
    X1 = X0.copy()
    X1[:3, 3] += [0.03, -0.02, 0.035]
    c, s = np.cos(0.3), np.sin(0.3)
    X1[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]) @ X0[:3, :3]
    q1 = carry_arrival(X0, X1, q0)
    assert kinematics.forward_kinematics(q1) == pytest.approx(X1, abs=1e-6)
    assert np.abs(q1 - q0).max() < 0.5


def test_keep_branches_puts_a_carry_goal_on_the_start_branch(setting):
    """The short carry's plan lists goal joints on another IK branch than the arms start
    on: the pass replaces them by solutions near the start, certified again, and carries
    them into the following segments; a second pass changes nothing."""
    scenario, task, workcell, _ = setting
    plan = _carry_plan(scenario, task, [0.0, 0.02, 0.035])
    before = {a: np.array(plan.segments[0].q[a]) for a in ("left", "right")}
    assert max(np.abs(before[a] - plan.initial.q[a]).max() for a in before) > 0.8

    def cert(config, op):
        return certify(config, workcell)

    result = keep_branches(plan, workcell.collision, cert)
    assert {arm for _, arm in result.repaired} == {"left", "right"} and not result.kept
    for seg in plan.segments:
        for arm in seg.holding():
            X = plan.X_WBase[arm] @ kinematics.forward_kinematics(seg.q[arm])
            assert X == pytest.approx(seg.X_WB @ seg.grasp[arm].X_BG, abs=1e-8)
            assert np.abs(seg.q[arm] - plan.initial.q[arm]).max() < 0.3
        assert seg.stability and all(c.u <= 1.0 for c in seg.stability)
        fresh = certify(seg, workcell)
        assert seg.stability[0].u == pytest.approx(fresh.u, abs=1e-9)
    for arm in ("left", "right"):
        assert plan.segments[-1].q[arm] == pytest.approx(plan.segments[0].q[arm], abs=1e-12)
    again = keep_branches(plan, workcell.collision, cert)
    assert not again.repaired and not again.kept


def test_a_carry_into_the_obstacle_is_infeasible(setting):
    """The board's end pose 5 mm into the obstacle's top: the simulation's path cannot
    clear it, and the rollout says so for segment 0."""
    scenario, task, workcell, controller = setting
    X1 = scenario.board.initial_pose().GetAsMatrix4().copy()
    X1[:3, 3] = [0.6, 0.0, 0.125]
    plan = hold_plan(scenario, task, carry_to=X1, carry_s=2.0)
    with pytest.raises(MotionInfeasible) as e:
        rollout(plan, 0, workcell.collision, lambda c: certify(c, workcell),
                controller=controller)  # fmt: skip
    assert e.value.segment == 0 and "obstacle" in e.value.reason


def test_follow_path_clamp_keeps_following_where_clipping_stops():
    """A TCP path that drives joint 7 past its limit when followed without a posture: the
    clipped follower reports the hit; the clamping one stops the joint and, the TCP
    turning about its own axis being reachable only through joint 7, reports the hit
    later or at the same step, never sooner, and never leaves the limits."""
    q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 2.6])
    X0 = kinematics.forward_kinematics(q0)
    n = 41
    for sign in (1.0, -1.0):  # the way that turns joint 7 into its limit
        X = np.repeat(X0[None], n, axis=0)
        for i, a in enumerate(np.linspace(0.0, 0.8 * sign, n)):
            c, s_ = np.cos(a), np.sin(a)
            X[i, :3, :3] = X0[:3, :3] @ np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
        path = SampledPath(np.linspace(0, 1, n), X, np.zeros((n, 6)), np.zeros((n, 2)))
        f_clip = follow_path(np.eye(4), q0, path)
        if f_clip.limit_hit is not None:
            break
    f_clamp = follow_path(np.eye(4), q0, path, clamp=True)
    assert f_clip.limit_hit is not None
    assert f_clamp.limit_hit is None or f_clamp.limit_hit[0] >= f_clip.limit_hit[0]
    from bimanual.core import panda

    assert (f_clamp.q >= panda.Q_MIN - 1e-12).all() and (f_clamp.q <= panda.Q_MAX + 1e-12).all()


def test_ban_excludes_one_move_and_the_search_takes_the_next():
    """_Layers.ban: the banned move's cost is inf; the path avoids it and is otherwise
    the cheapest."""
    from bimanual.planners.ours import _Layers

    class Oracle:
        changes: list = []
        status = np.zeros((2, 1, 1, 1), dtype=np.int8)

    layers = _Layers.__new__(_Layers)
    layers.cols = [np.arange(3)]
    layers._cost = [np.array([[3.0, 1.0, 2.0]])]
    layers._ctg, layers._arg = [None], [None]
    layers._banned, layers._pending = {}, {0}  # column 0 to solve
    layers._st = [np.zeros(1)]
    layers.solves = 0
    layers._seen = 0
    layers.B = 2
    layers.roles = [[]]
    layers.G = [np.zeros((4, 0), dtype=np.int64)]
    assert layers.solve(Oracle()) == [1]
    layers.ban(0, 0, 1)
    assert layers.solve(Oracle()) == [2]
    assert np.isinf(layers._cost[0][0, 1])


def test_find_intermediate_keeps_away_from_excluded_poses():
    """An intermediate found, then searched again excluding it: the second is at least
    the exclusion radius away (position or rotation)."""
    from bimanual.core.grasps import edge_grasp
    from bimanual.core.intersections import HoldContext, IntersectionParams, find_intermediate

    scenario = load_scenario()
    board = BoardSpec()
    ctx = HoldContext.from_scenario(scenario, board)
    X0 = scenario.board.initial_pose().GetAsMatrix4()
    gl = edge_grasp(board.size_m, "+x", 0.0, "a")
    gr = edge_grasp(board.size_m, "+y", -0.12, "a")
    q = {}
    for arm, g in (("left", gl), ("right", gr)):
        X = np.linalg.inv(ctx.X_WBase[arm]) @ X0 @ g.X_BG
        q[arm] = kinematics.best_ik(X)[0]
    params = IntersectionParams(num_seeds=96, max_iterations=8)
    first = find_intermediate(ctx, X0, "left", gl, gr, None, q, params, 0)
    assert first is not None
    second = find_intermediate(ctx, X0, "left", gl, gr, None, q, params, 0, exclude=[first.X_WB])
    assert second is not None
    dp = np.linalg.norm(second.X_WB[:3, 3] - first.X_WB[:3, 3])
    R = first.X_WB[:3, :3].T @ second.X_WB[:3, :3]
    angle = np.arccos(np.clip(0.5 * (np.trace(R) - 1.0), -1.0, 1.0))
    assert dp >= 0.08 or angle >= 0.35


def test_intermediates_keep_the_board_clearance():
    """Every one-arm intermediate keeps the board 5 cm from the static boxes."""
    from bimanual.core.collision import box_box_signed_distance
    from bimanual.core.grasps import edge_grasp
    from bimanual.core.intersections import HoldContext, IntersectionParams, find_intermediate

    scenario = load_scenario()
    board = BoardSpec()
    ctx = HoldContext.from_scenario(scenario, board)
    X0 = scenario.board.initial_pose().GetAsMatrix4()
    gl = edge_grasp(board.size_m, "+x", 0.0, "a")
    q = {"left": kinematics.best_ik(np.linalg.inv(ctx.X_WBase["left"]) @ X0 @ gl.X_BG)[0],
         "right": np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])}  # fmt: skip
    params = IntersectionParams(num_seeds=96, max_iterations=8)
    inter = find_intermediate(ctx, X0, "left", gl, None, None, q, params, 1)
    assert inter is not None
    model: WorkcellCollisionModel = ctx.collision
    d = min(float(box_box_signed_distance(inter.X_WB, model.board_size, b.X_WBox, b.size))
            for b in model.boxes)  # fmt: skip
    assert d >= params.board_clearance - 1e-9
