"""The planner: candidates, the fewest-regrasp search, transitions, plan files, errors.

Plans are checked with the independent checker (bimanual.core.validate) every time. A
coarse performance map keeps the tests fast (the default map's build takes ~15 s).
"""

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from bimanual.core.candidates import CandidateParams, generate_candidates, refine_stability
from bimanual.core.intersections import IntersectionParams
from bimanual.core.performance_map import MapParams, build_map
from bimanual.core.plan import Plan
from bimanual.core.tasks import BoardSpec, Operation, Task, generate_task, save_task
from bimanual.core.validate import validate_plan
from bimanual.planners import NoPlanError, PlannerError, get_planner
from bimanual.planners.ours import (
    PlannerParams,
    initial_configuration,
    make_workcell,
    plan_task,
)

SMALL_MAP = MapParams(resolution=0.15, num_directions=14, num_rotations=4, num_q7=8)
FAST = PlannerParams(candidates=CandidateParams(grasps_per_arm=6, num_q7=8), motion_check=False)
# The search's tests on hand-made drills near the board's edges: with the hand's way in
# and out checked and the joint paths' IK floors, none of their regrasps has a one-arm
# intermediate, so these tests of the search leave those checks out.
LOOSE = replace(
    FAST,
    candidates=replace(FAST.candidates, limit_floor_rad=0.0),
    intersections=IntersectionParams(pregrasp_m=0.0, limit_floor_rad=0.0, sigma_floor=0.0),
)


@pytest.fixture(scope="module")
def pmap():
    return build_map(SMALL_MAP, workers=1)


def drill(op_id: str, x: float, y: float, force: float = 18.0, torque: float = 1.0) -> Operation:
    return Operation(op_id, "drill", [x, y, 0.01], [0, 0, -force], [0, 0, torque], 2.0)


def task_of(*ops: Operation) -> Task:
    return Task(board=BoardSpec(), seed=None, operations=tuple(ops))


def stats_free(plan: Plan) -> dict:
    d = plan.to_json()
    d["stats"] = {k: v for k, v in d["stats"].items() if not k.endswith("_s")}
    return d


def test_a_light_drill_the_initial_hold_resists_needs_no_regrasp(pmap):
    # 5 N and 0.2 N m at the centre: the initial hold's u is about 0.9.
    light = drill("d0", 0.0, 0.0, force=5.0, torque=0.2)
    plan = plan_task(task_of(light), params=FAST, performance_map=pmap)
    assert plan.regrasps() == 0
    assert [s.kind for s in plan.segments] == ["operate"]
    assert validate_plan(plan).ok, validate_plan(plan).problems


def _candidates(task, params, pmap):
    from bimanual.core.candidates import grasp_of

    workcell, scenario = make_workcell(task)
    init = initial_configuration(task, scenario, workcell)
    cs = generate_candidates(
        workcell, list(task.operations),
        (init.X_WB, grasp_of(init.grasp["left"]), grasp_of(init.grasp["right"]),
         init.q["left"], init.q["right"]),
        params, pmap, np.random.default_rng([0, 1]),
    )  # fmt: skip
    return cs, workcell


def _brute_force(cs, columns, feasible) -> int:
    """Fewest regrasps over all paths by exhaustive DP over node pairs, a transition
    allowed when ``feasible(left before, right before, left after, right after)``."""
    ids = [g.id for g in cs.grasps]
    gid = lambda i: "" if i < 0 else ids[i]  # noqa: E731
    best = {0: 0}
    for col in columns:
        nxt = {}
        for v in col:
            after = (gid(cs.g_left[v]), gid(cs.g_right[v]))
            costs = []
            for u, c in best.items():
                before = (gid(cs.g_left[u]), gid(cs.g_right[u]))
                r = sum(a != b for a, b in zip(before, after, strict=True))
                if r == 0 or feasible(*before, *after):
                    costs.append(c + r)
            if costs:
                nxt[int(v)] = min(costs)
        best = nxt
    return min(best.values())


@pytest.mark.slow
def test_search_finds_the_brute_force_minimum(pmap):
    # Drills near each short edge force the default short-edge grasps to move.
    task = task_of(drill("a", 0.2, 0.1), drill("b", -0.22, -0.1), drill("c", 0.0, 0.12))
    plan = plan_task(task, params=LOOSE, performance_map=pmap)
    cs, _ = _candidates(task, LOOSE.candidates, pmap)
    # The regrasps the oracle ruled out (by holder, by released grasp, one by one).
    pruned = plan.stats["pruned"]
    holders = {tuple(x) for x in pruned["holders"]}
    releases = {tuple(x) for x in pruned["releases"]}
    takes = {tuple(x) for x in pruned["regrasps"]}

    def single(arm, g_h, g_b, g_a):
        return (
            bool(g_h)
            and (arm, g_h) not in holders
            and (arm, g_h, g_b) not in releases
            and ((arm, g_h, g_b, g_a) not in takes)
        )

    def feasible(gl, gr, gl2, gr2):
        if gl == gl2:
            return single("left", gl, gr, gr2)
        if gr == gr2:
            return single("right", gr, gl, gl2)
        return (single("left", gl, gr, gr2) and single("right", gr2, gl, gl2)) or (
            single("right", gr, gl, gl2) and single("left", gl2, gr, gr2)
        )

    # The search's minimum over the transitions not ruled out equals the exhaustive one,
    # and ruling out transitions cannot lower it.
    best = _brute_force(cs, cs.columns(), feasible)
    assert best >= 1
    assert _brute_force(cs, cs.columns(), lambda *g: True) <= best
    assert plan.stats["graph_regrasps"] == best
    assert plan.regrasps() == best
    report = validate_plan(plan)
    assert report.ok, report.problems
    assert plan.intermediates() >= 1


@pytest.mark.slow
def test_stability_screening_matches_the_lp(pmap):
    """The bounds decide most checks; the stable mask is the LP's, the LP's u where it
    ran, a feasible point's u (>= the optimum) for the stable ones the upper bound
    decided, a lower bound (> 1) for the unstable ones."""
    task = generate_task("combined", 1)
    screened, workcell = _candidates(task, FAST.candidates, pmap)
    full, _ = _candidates(task, replace(FAST.candidates, screen_stability=False), pmap)
    np.testing.assert_array_equal(screened.stable, full.stable)
    assert screened.counts["stability_bounds"] > 5 * screened.counts["stability_lp"]
    ex = screened.exact & np.isfinite(screened.u)
    np.testing.assert_allclose(screened.u[ex], full.u[ex], rtol=0, atol=1e-12)
    s = screened.stable & ~screened.exact
    assert s.any() and np.all(screened.u[s] >= full.u[s] - 1e-9)
    assert np.all(screened.u[s] <= 1.0)
    un = ~screened.stable & ~screened.exact
    assert un.any() and np.all(screened.u[un] > 1.0)
    assert np.all(screened.u[un] <= full.u[un] + 1e-9)
    # The LP's optimum where a caller asks for it (the planner: its path).
    m, n = np.nonzero(s)
    refine_stability(screened, workcell, list(task.operations), m[:50], n[:50])
    np.testing.assert_allclose(screened.u[m[:50], n[:50]], full.u[m[:50], n[:50]], atol=1e-8)


@pytest.mark.slow
def test_same_seed_same_plan(pmap):
    task = task_of(drill("a", 0.2, 0.1))
    a = plan_task(task, seed=3, params=FAST, performance_map=pmap)
    b = plan_task(task, seed=3, params=FAST, performance_map=pmap)
    assert stats_free(a) == stats_free(b)


@pytest.mark.slow
def test_plan_json_round_trip(pmap, tmp_path):
    task = task_of(drill("a", 0.2, 0.1))
    plan = plan_task(task, params=FAST, performance_map=pmap)
    path = plan.save(tmp_path / "plan.json")
    again = Plan.load(path)
    a, b = plan.to_json(), again.to_json()
    assert json.dumps(a, sort_keys=True).count(":") == json.dumps(b, sort_keys=True).count(":")
    np.testing.assert_allclose(_numbers(a), _numbers(b), rtol=0, atol=1e-12)
    assert validate_plan(again).ok


def _numbers(d) -> list[float]:
    if isinstance(d, dict):
        return [x for k in sorted(d) for x in _numbers(d[k])]
    if isinstance(d, list):
        return [x for v in d for x in _numbers(v)]
    if isinstance(d, bool) or d is None or isinstance(d, str):
        return []
    return [float(d)]


@pytest.mark.slow
def test_combined_task_plan_is_accepted_by_the_checker(pmap):
    task = generate_task("combined", 0)
    plan = plan_task(task, params=FAST, performance_map=pmap)
    report = validate_plan(plan)
    assert report.ok, report.problems
    covered = [o for s in plan.segments if s.kind == "operate" for o in s.operations]
    assert covered == [op.id for op in task.operations]
    assert plan.worst_utilisation() <= 1.0


@pytest.mark.slow
def test_online_plan_is_valid_and_not_better_than_offline(pmap):
    task = task_of(drill("a", 0.2, 0.1), drill("b", -0.22, -0.1), drill("c", 0.21, -0.1))
    offline = plan_task(task, params=LOOSE, performance_map=pmap)
    online = plan_task(task, online=True, params=LOOSE, performance_map=pmap)
    assert online.planner["online"] is True
    assert validate_plan(online).ok
    assert online.regrasps() >= offline.regrasps()


def test_impossible_force_names_the_operation(pmap):
    task = task_of(drill("fine", 0.0, 0.0), drill("huge", 0.0, 0.0, force=800.0))
    with pytest.raises(NoPlanError, match="operation 'huge'") as info:
        plan_task(task, params=FAST, performance_map=pmap)
    assert info.value.operation == "huge"
    assert info.value.best_u > 1.0


def test_no_plan_reports_the_best_utilisation_not_a_bound(pmap):
    """The stability screening's lower bound decides that a configuration is unstable;
    the best utilisation the error reports is the LP's optimum, as without screening."""
    task = task_of(drill("heavy", 0.0, 0.0, force=151.0))
    best = {}
    for screen in (True, False):
        params = replace(FAST, candidates=replace(FAST.candidates, screen_stability=screen))
        with pytest.raises(NoPlanError, match="operation 'heavy'") as info:
            plan_task(task, params=params, performance_map=pmap)
        best[screen] = info.value.best_u
    assert 1.0 < best[False] < 10.0
    assert best[True] == pytest.approx(best[False], rel=1e-4)
    assert f"best utilisation {best[False]:.3f}" in str(info.value)


def test_unknown_planner():
    with pytest.raises(PlannerError, match="unknown planner 'nope'"):
        get_planner("nope")
    assert get_planner("ours") is plan_task


def _cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "bimanual.cli", *args], capture_output=True, text=True, timeout=600
    )


@pytest.mark.slow
def test_cli_bad_inputs_exit_2_and_write_nothing(tmp_path):
    out = tmp_path / "plan.json"
    task = tmp_path / "task.yaml"
    save_task(task_of(drill("d0", 0.0, 0.0)), task)
    proc = _cli("plan", str(task), "--planner", "nope", "-o", str(out))
    assert proc.returncode == 2 and "unknown planner 'nope'" in proc.stderr
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "board: {size_m: [0.6, 0.4, 0.02], mass_kg: 2.4}\noperations:\n  - id: x\n    kind: saw\n"
    )
    proc = _cli("plan", str(bad), "-o", str(out))
    assert proc.returncode == 2 and "operation 'x'" in proc.stderr
    proc = _cli("plan", "--check", str(bad))
    assert proc.returncode == 2 and "not valid JSON" in proc.stderr
    proc = _cli("plan", str(task), "--planner", "greedy", "--no-motion-check", "-o", str(out))
    assert proc.returncode == 2 and "--no-motion-check applies to ours" in proc.stderr
    assert not out.exists()


@pytest.mark.slow
def test_cli_check_reports_a_tampered_plan(pmap, tmp_path):
    light = drill("d0", 0.0, 0.0, force=5.0, torque=0.2)
    plan = plan_task(task_of(light), params=FAST, performance_map=pmap)
    good = plan.save(tmp_path / "good.json")
    proc = _cli("plan", "--check", str(good))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    d = json.loads(good.read_text())
    d["segments"][0]["q_left"][1] += 0.3  # the left hand no longer at its grasp
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(d))
    proc = _cli("plan", "--check", str(bad))
    assert proc.returncode == 1
    assert "segment 0" in proc.stdout


@pytest.mark.slow
def test_motion_check_is_given_up_after_its_budget_and_the_plan_says_so():
    """With a budget of no rejected move, the first rejection ends the motion check: the
    search goes on without it, the plan is valid, and its stats say it is not checked
    (and that keep_branches ran instead)."""
    task = generate_task("drilling", 1)
    small = replace(FAST, motion_check="rollout")
    plan = plan_task(task, seed=1, params=replace(small, motion_check_budget=0))
    assert validate_plan(plan).ok, validate_plan(plan).problems
    assert plan.stats["motion_checked"] is False
    assert "not motion-checked" in plan.stats["motion_check_fallback"]
    assert len(plan.stats["motion_rejections"]) == 1
    assert "branch_repairs" in plan.stats


def test_the_motion_check_is_named_and_true_and_false_keep_their_meaning():
    assert PlannerParams().motion_check == "paths"
    assert PlannerParams(motion_check=True).motion_check == "paths"
    assert PlannerParams(motion_check="rollout").motion_check == "rollout"
    assert PlannerParams(motion_check=False).motion_check == "none"
    assert PlannerParams(motion_check="paths").motion_check == "paths"
    with pytest.raises(PlannerError, match="motion_check must be one of"):
        PlannerParams(motion_check="joint")


def test_a_banned_move_is_banned_wherever_its_two_candidates_meet():
    """A motion that cannot be made between two configurations cannot be made at another
    operation either: ban_move excludes it in every column pair holding both nodes (and
    from the initial configuration, node 0, into the first column)."""
    from bimanual.planners.ours import _Layers

    layers = _Layers.__new__(_Layers)  # the columns only: ban_move needs nothing else
    layers.cols, layers.initial = [np.array([0, 3, 5]), np.array([3, 5]), np.array([3, 5, 7])], 0
    layers._banned, layers._pending = {}, set()
    layers.ban_move(3, 5)
    assert layers._banned == {1: {(1, 1)}, 2: {(0, 1)}} and layers._pending == {1, 2}
    layers.ban_move(0, 3)
    assert layers._banned[0] == {(0, 1)} and (0, 0) in layers._banned[1]


def test_candidate_joints_keep_the_joint_paths_floor(pmap):
    """Every candidate's holding arms are at least ``limit_floor_rad`` off their joint
    limits (row 0, the initial configuration, is given, not generated)."""
    from bimanual.core import kinematics

    task = generate_task("drilling", 1)
    cs, _ = _candidates(task, FAST.candidates, pmap)
    floor = FAST.candidates.limit_floor_rad
    assert floor > 0.0
    for g, q in ((cs.g_left, cs.q_left), (cs.g_right, cs.q_right)):
        held = np.flatnonzero(g[1:] >= 0) + 1
        assert held.size
        assert np.all(kinematics.joint_limit_distance(q[held]) >= floor - 1e-9)
