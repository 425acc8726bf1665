"""Regrasping plans simulated end to end (slow): a small task that needs a regrasp (two
drillings, the second one near the board's corner: test_baselines.TWO_DRILLS), planned
twice with one seed by the Minimal Regrasp baseline (the joint-path tests' small budgets)
and by our planner (its defaults, as ``bimanual simulate`` plans), and simulated.

Measured here: the baseline's plan (one regrasp) succeeds. Ours (two regrasps) does not:
along its first carry (segment 1, to the intermediate pose) the right arm, following the
carry's path from the plan's joint positions, runs into the limit of its joint 7 at 70 %
of the motion (the plan's next configuration is on another IK branch: the trajectory
source warns of it), so the two TCPs leave their path by 33.7 mm (limit 10 mm) and a
gripper carries 1.105 of its wrench box. The planner's motion check played that carry
and rejected nothing (``stats["motion_rejections"]`` is empty). The success test of our
plan is therefore a strict xfail: it fails until the planner's carries are executable
(then it passes, and the xfail must go).
"""

import numpy as np
import pytest
from test_baselines import PATHS, TWO_DRILLS, stats_free

from bimanual.core import metrics as M
from bimanual.core.validate import validate_plan
from bimanual.planners import get_planner
from bimanual.scenario import load_scenario
from bimanual.simulate import SimulatePlan

pytestmark = pytest.mark.slow

OURS_FAILS = (
    "our plan's first carry drives the right arm into its joint-7 limit at 70% of the "
    "motion (the next configuration is on another IK branch; the motion check accepted "
    "it): the TCPs leave their path by 33.7 mm > 10 mm and a grasp carries 1.105 of its box"
)


@pytest.fixture(scope="module")
def scenario():
    return load_scenario()


def _plan_twice_and_simulate(name, scenario, **kwargs):
    a = get_planner(name)(TWO_DRILLS, scenario, seed=0, **kwargs)
    b = get_planner(name)(TWO_DRILLS, scenario, seed=0, **kwargs)
    result = SimulatePlan(a, scenario, progress=False)
    return {
        "plans": (a, b),
        "result": result,
        "warnings": result.warnings,
        "grasps": sum(s.kind == "grasp" for s in a.segments),
    }


@pytest.fixture(scope="module")
def minimal_regrasp(scenario):
    return _plan_twice_and_simulate("minimal-regrasp", scenario, params=PATHS)


@pytest.fixture(scope="module")
def ours(scenario):
    return _plan_twice_and_simulate("ours", scenario)


@pytest.mark.parametrize("planner", ["minimal-regrasp", "ours"])
def test_the_same_seed_gives_the_same_regrasping_plan(planner, request):
    run = request.getfixturevalue(planner.replace("-", "_"))
    a, b = run["plans"]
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
    if planner == "ours":
        request.applymarker(pytest.mark.xfail(strict=True, reason=OURS_FAILS))
    run = request.getfixturevalue(planner.replace("-", "_"))
    m = run["result"].metrics
    welds = run["result"].log["weld_on"]  # (time, arm, distance [m], angle [rad])
    assert np.all(welds[:, 2] < 0.005) and np.all(welds[:, 3] < 0.05)
    assert m["success"], m["reason"]


def test_our_plan_fails_for_the_reason_measured(ours):
    """The xfail above, pinned down: the warning and the two checks that fail."""
    m = ours["result"].metrics
    assert not m["success"]
    assert any("segment 1 (carry)" in w and "joint 7" in w for w in ours["warnings"])
    assert "a two-arm carry's TCP left its path" in m["reason"] and "(segment 1," in m["reason"]
    assert m["max_carry_tracking_error_m"] > 0.01 and m["max_grasp_load_utilisation"] > 1.0
    assert ours["plans"][0].stats["motion_checked"]
    assert ours["plans"][0].stats["motion_rejections"] == []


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
