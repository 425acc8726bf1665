"""The baselines (Minimal Regrasp, Random Sampling, Greedy, the ablation) behind the
planner interface: plans the independent checker accepts, joint paths, seeds, regrasps."""

import copy
from dataclasses import replace

import numpy as np
import pytest

from bimanual.core.candidates import CandidateParams
from bimanual.core.graph import brute_force_min_regrasps
from bimanual.core.plan import Plan
from bimanual.core.rrt import PoseTreeParams, RRTParams
from bimanual.core.tasks import BoardSpec, Operation, Task, generate_task
from bimanual.core.validate import validate_plan
from bimanual.planners import PlannerError, get_planner, planner_names
from bimanual.planners.minimal_regrasp import BaselineParams, prepare
from bimanual.planners.ours import PlannerParams

# Few candidates, one yaw (the initial one), fewer random poses, one intermediate per
# search and small budgets for the followed-carry trees and the constrained RRT of
# two-arm carries keep the joint-path tests fast.
PATHS = BaselineParams(
    candidates=CandidateParams(grasps_per_arm=12, num_q7=8, ranking="random",
                               board_yaw_deg=(90.0,)),
    intermediate_samples=256,
    intermediate_tries=1,
    follow_attempts=12,
    tree_attempts=1,
    tree=PoseTreeParams(iterations=100),
    carry_rrt=RRTParams(max_checks=200, max_time_s=1.0),
)  # fmt: skip
# Configurations only (no motions planned): the discrete part on a longer task, with a
# quarter of the random intermediate poses per round (512; the three planners took 51 s
# with the default 2,048, 16 s with 512).
DISCRETE = BaselineParams(
    candidates=CandidateParams(grasps_per_arm=6, num_q7=8, ranking="random"),
    joint_paths=False,
    intermediate_samples=512,
)


def drill(op_id: str, x: float, y: float, force: float = 18.0, torque: float = 1.0) -> Operation:
    return Operation(op_id, "drill", [x, y, 0.01], [0, 0, -force], [0, 0, torque], 2.0)


# A light drill the initial hold resists, then one that needs a regrasp.
TWO_DRILLS = Task(
    board=BoardSpec(), seed=None,
    operations=(drill("light", 0.0, 0.0, force=5.0, torque=0.2), drill("edge", 0.2, 0.1)),
)  # fmt: skip


def stats_free(plan: Plan) -> dict:
    d = plan.to_json()
    d["stats"] = {k: v for k, v in d["stats"].items() if not k.endswith("_s")}
    return d


@pytest.fixture(scope="module")
def minimal_plan():
    return get_planner("minimal-regrasp")(TWO_DRILLS, params=PATHS)


def test_registry_names_the_baselines():
    names = planner_names()
    for name in ("ours", "minimal-regrasp", "random", "greedy", "ablation"):
        assert name in names
        assert callable(get_planner(name))


def test_minimal_regrasp_plan_with_joint_paths_is_accepted(minimal_plan):
    plan = minimal_plan
    report = validate_plan(plan)
    assert report.ok, report.problems
    assert plan.planner["name"] == "minimal-regrasp"
    assert plan.regrasps() == 1 and plan.intermediates() == 1
    kinds = [s.kind for s in plan.segments]
    assert kinds == ["operate", "carry", "release", "reach", "grasp", "carry", "operate"]
    motions = [s for s in plan.segments if s.kind in ("carry", "reach")]
    assert all(s.path is not None for s in motions)
    assert all(s.path is None for s in plan.segments if s.kind not in ("carry", "reach"))
    assert report.checked["paths"] == len(motions)
    for s in motions:
        assert s.duration_s == pytest.approx(float(s.path["t"][-1]))
    # The reach was planned by the RRT (the straight joint path hits the board).
    assert plan.stats["motion_rrt"] >= 1


def test_joint_paths_survive_json_and_tampering_is_caught(minimal_plan, tmp_path):
    plan = Plan.load(minimal_plan.save(tmp_path / "plan.json"))
    assert validate_plan(plan).ok
    i = next(k for k, s in enumerate(plan.segments) if s.kind == "reach")
    original = plan.segments[i].path
    np.testing.assert_allclose(original["q_right"], minimal_plan.segments[i].path["q_right"])
    fast = copy.deepcopy(plan)
    fast.segments[i].path["t"] = original["t"] / 8.0  # eight times faster (twice the limits)
    fast.segments[i].duration_s = float(fast.segments[i].path["t"][-1])
    problems = validate_plan(fast).problems
    assert any("velocity" in p and f"segment {i}" in p for p in problems)
    moved = copy.deepcopy(plan)
    holder = "left" if plan.segments[i].grasp["left"] is not None else "right"
    moved.segments[i].path[f"q_{holder}"][5] += 0.05
    problems = validate_plan(moved).problems
    assert any(f"the {holder} arm holds the board but moves" in p for p in problems)
    # Files written before paths existed still load.
    d = plan.to_json()
    for s in d["segments"]:
        del s["path"]
    assert all(s.path is None for s in Plan.from_json(d).segments)


@pytest.mark.slow
def test_same_seed_same_plan():
    a = get_planner("minimal-regrasp")(TWO_DRILLS, seed=1, params=PATHS)
    b = get_planner("minimal-regrasp")(TWO_DRILLS, seed=1, params=PATHS)
    assert stats_free(a) == stats_free(b)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["random", "greedy"])
def test_random_and_greedy_plans_with_joint_paths_are_accepted(name):
    # Without the followed-carry trees (a carry whose straight following fails goes to
    # the RRT at once): random sampling took 24 s with them, 15 s without.
    plan = get_planner(name)(TWO_DRILLS, params=replace(PATHS, tree_attempts=0))
    report = validate_plan(plan)
    assert report.ok, report.problems
    assert plan.planner["name"] == name
    assert all(s.path is not None for s in plan.segments if s.kind in ("carry", "reach"))


@pytest.mark.slow
def test_combined_task_regrasps_of_the_baselines():
    task = generate_task("combined", 0)
    plans = {n: get_planner(n)(task, params=DISCRETE) for n in ("minimal-regrasp", "greedy",
                                                                  "random")}  # fmt: skip
    pb = prepare(task, None, DISCRETE, 0)
    least = brute_force_min_regrasps(pb.cs.node_set(), pb.cs.columns(), 0)
    for name, plan in plans.items():
        report = validate_plan(plan)
        assert report.ok, (name, report.problems)
        covered = [o for s in plan.segments if s.kind == "operate" for o in s.operations]
        assert covered == [op.id for op in task.operations]
        # Every plan is a path through the same candidates: none beats their minimum.
        assert plan.regrasps() == plan.stats["graph_regrasps"] >= least
    # Measured on this task and seed (deterministic): the global search needs no more
    # regrasps than the local and random ones.
    assert plans["minimal-regrasp"].regrasps() <= plans["greedy"].regrasps()
    assert plans["minimal-regrasp"].regrasps() <= plans["random"].regrasps()


@pytest.mark.slow
def test_ablation_is_ours_with_random_grasps_first_feasible_paths_and_no_manipulability():
    task = generate_task("combined", 0)
    params = PlannerParams(
        candidates=CandidateParams(grasps_per_arm=6, num_q7=8), motion_check=False
    )
    plan = get_planner("ablation")(task, params=params)
    assert validate_plan(plan).ok
    assert plan.planner["name"] == "ablation"
    assert plan.planner["params"]["candidates"]["ranking"] == "random"
    assert plan.planner["params"]["motion"] == {"manipulability": False}
    assert plan.planner["params"]["joint_paths"]["redundancy"]["objective"] == "feasible"


def test_baselines_draw_grasps_at_random():
    bad = BaselineParams(candidates=CandidateParams(ranking="map"))
    with pytest.raises(PlannerError, match="ranking must be 'random'"):
        get_planner("greedy")(TWO_DRILLS, params=bad)


@pytest.mark.slow
def test_minimal_regrasp_plans_the_combined_task_with_joint_paths():
    # With its defaults: the random intermediates, and carries whose straight followed
    # carry fails grown as followed-carry trees. Every carry and reach has its path.
    task = generate_task("combined", 0)
    plan = get_planner("minimal-regrasp")(task, seed=0)
    report = validate_plan(plan)
    assert report.ok, report.problems
    covered = [o for s in plan.segments if s.kind == "operate" for o in s.operations]
    assert covered == [op.id for op in task.operations]
    assert plan.stats["motion_trees"] >= 1
    for s in plan.segments:
        if s.kind in ("carry", "reach"):
            assert s.path is not None, s.kind
