"""Regrasping plans simulated end to end (slow): a small task that needs a regrasp (two
drillings, the second one near the board's corner: test_baselines.TWO_DRILLS), planned
with one seed by the Minimal Regrasp baseline (the joint-path tests' small budgets) and
by our planner with every motion a joint path (``PlannerParams(motion_check="paths")``),
and simulated.

Measured here: both plans succeed. Ours (two regrasps, planned in about 21 s with 6
rejected moves) passes every check of the verdict, its grasps loaded to 0.95 of the box
at most outside the welds' switch-on transients. The same task planned with the rollout
check (the default) fails: along its first carry the right arm, following the carry's
path from the plan's joint positions, runs into the limit of its joint 7 at 70 % of the
motion, the TCPs leave their path by 33.7 mm and a gripper carries 1.105 of its box
(README, "Executable plans").
"""

import numpy as np
import pytest
from test_baselines import PATHS, TWO_DRILLS, stats_free

from bimanual.core import metrics as M
from bimanual.core.validate import validate_plan
from bimanual.planners import get_planner
from bimanual.planners.ours import PlannerParams
from bimanual.scenario import load_scenario
from bimanual.simulate import SimulatePlan

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def scenario():
    return load_scenario()


def _plan_and_simulate(name, scenario, twice=True, **kwargs):
    a = get_planner(name)(TWO_DRILLS, scenario, seed=0, **kwargs)
    b = get_planner(name)(TWO_DRILLS, scenario, seed=0, **kwargs) if twice else None
    result = SimulatePlan(a, scenario, progress=False)
    return {
        "plans": (a, b),
        "result": result,
        "warnings": result.warnings,
        "grasps": sum(s.kind == "grasp" for s in a.segments),
    }


@pytest.fixture(scope="module")
def minimal_regrasp(scenario):
    return _plan_and_simulate("minimal-regrasp", scenario, params=PATHS)


@pytest.fixture(scope="module")
def ours(scenario):
    # Planned once (about 21 s here): the joint paths' determinism is tested in the small
    # (test_plan_motions, test_redundancy), the search's in test_planner.
    params = PlannerParams(motion_check="paths")
    return _plan_and_simulate("ours", scenario, twice=False, params=params)


@pytest.mark.parametrize("planner", ["minimal-regrasp", "ours"])
def test_the_same_seed_gives_the_same_regrasping_plan(planner, request):
    run = request.getfixturevalue(planner.replace("-", "_"))
    a, b = run["plans"]
    if b is not None:
        assert stats_free(a) == stats_free(b)
    assert a.regrasps() >= 1 and run["grasps"] == a.regrasps()
    report = validate_plan(a)
    assert report.ok, report.problems


@pytest.mark.parametrize("planner", ["minimal-regrasp", "ours"])
def test_the_simulation_reports_its_verdict(planner, request):
    """Whatever the outcome: the task was carried out to its end, each weld switched on
    (one per grasp segment), every metric is there, and the verdict's reason is given
    exactly when it fails."""
    run = request.getfixturevalue(planner.replace("-", "_"))
    result = run["result"]
    m = result.metrics
    assert np.isfinite(m["execution_time_s"])
    assert len(result.log["weld_on"]) == run["grasps"]
    checks = ("max_board_deviation_m", "max_grasp_load_utilisation", "max_torque_utilisation",
              "max_carry_tracking_error_m", "qp_failed_ticks")  # fmt: skip
    for key in checks:
        assert np.isfinite(m[key]), key
    assert (m["reason"] is None) == bool(m["success"])


@pytest.mark.parametrize("planner", ["minimal-regrasp", "ours"])
def test_the_regrasping_plan_succeeds_with_its_welds_on_their_grasps(planner, request):
    run = request.getfixturevalue(planner.replace("-", "_"))
    m = run["result"].metrics
    welds = run["result"].log["weld_on"]  # (time, arm, distance [m], angle [rad])
    assert np.all(welds[:, 2] < 0.005) and np.all(welds[:, 3] < 0.05)
    assert m["success"], m["reason"]


def test_our_plan_carries_a_joint_path_for_every_motion(ours):
    """Every carry and reach of our plan has a joint path for both arms, continuous and
    inside the limits with the redundancy resolution's floor, and the simulation met no
    contact and no failed QP tick along them."""
    from bimanual.core.panda import Q_MAX, Q_MIN
    from bimanual.motion.redundancy import RedundancyParams

    plan = ours["plans"][0]
    params = RedundancyParams()
    moves = [s for s in plan.segments if s.kind in ("carry", "reach")]
    assert moves and all(s.path is not None for s in moves)
    prev = plan.initial
    for s in plan.segments:
        if s.path is not None:
            for a in ("left", "right"):
                Q = np.asarray(s.path[f"q_{a}"])
                assert np.abs(Q[0] - prev.q[a]).max() < 1e-9  # starts where the arm is
                assert np.abs(Q[-1] - s.q[a]).max() < 1e-9  # ends at the configuration
                assert np.abs(np.diff(Q, axis=0)).max() <= params.max_step_rad + 1e-9
                assert np.all(Q >= Q_MIN + params.floor_rad - 1e-9)
                assert np.all(Q <= Q_MAX - params.floor_rad + 1e-9)
        prev = s
    assert plan.stats["motion_check"] == "paths" and plan.stats["motion_checked"]
    m = ours["result"].metrics
    assert m["qp_failed_ticks"] == 0
    assert all(m[k] == 0 for k in m if k.startswith("contacts."))
    assert ours["warnings"] == []


def test_the_minimal_regrasp_plan_passes_every_check_of_the_verdict(minimal_regrasp):
    """The baseline's plan (every carry and reach an RRT path timed by TOPP-RA) simulated
    along its joint paths: each of the verdict's checks, within its limit (measured: the
    grasp load 0.91 of the box at the one-arm hold, the welds within 0.3 mm, no contact,
    no failed QP tick)."""
    result = minimal_regrasp["result"]
    m = result.metrics
    assert m["success"] and m["reason"] is None
    assert m["regrasps"] == 1 and m["intermediate_configurations"] == 1
    assert m["execution_time_s"] <= result.sim_time_s
    assert m["max_board_deviation_m"] < M.BOARD_DEVIATION_LIMIT_M
    assert m["max_torque_utilisation"] < 1.0 and m["max_grasp_load_utilisation"] < 1.0
    assert m["qp_failed_ticks"] == 0
    assert m["max_carry_tracking_error_m"] < 0.01 and m["max_reach_off_path_s"] == 0.0
    assert all(m[k] == 0 for k in m if k.startswith("contacts."))
    assert minimal_regrasp["warnings"] == []
