"""Plan files as input: a malformed plan is a PlanError naming the field (exit 2 from the
command line, never a traceback), the plan checker compares the wrench box and the
torque limits with the workcell's, and the simulation measures grasp loads against the
gripper's own box."""

import json
import subprocess
import sys

import numpy as np
import pytest

from bimanual.core.grasps import GripperModel
from bimanual.core.plan import Plan, PlanError
from bimanual.core.tasks import BoardSpec, Operation, Task
from bimanual.core.validate import validate_plan
from bimanual.scenario import load_scenario
from bimanual.simulate import PlanLogArrays, hold_plan
from bimanual.systems.grasp_planner import PlanTimeline

DRILL = Operation("drill0", "drill", [0.1, 0.05, 0.01], [0.0, 0.0, -18.0], [0.0, 0.0, -1.0], 2.0)


@pytest.fixture(scope="module")
def scenario():
    return load_scenario()


@pytest.fixture(scope="module")
def plan(scenario):
    return hold_plan(scenario, Task(BoardSpec(), None, (DRILL,)))


def _cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "bimanual.cli", *args], capture_output=True, text=True, timeout=300
    )


def _set(d: dict, path: tuple, value) -> dict:
    node = d
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return d


WRONG_STRUCTURE = {
    "stats a string": (("stats",), "fast", "stats"),
    "X_WBase a list": (("X_WBase",), [1, 2], "X_WBase"),
    "w_G a string": (("segments", 0, "stability", 0, "w_G"), "abc", "w_G"),
    "tau a list": (("initial", "stability", 0, "tau"), [1.0], "tau"),
    "stability a number": (("initial", "stability"), 3, "stability"),
    "u a list": (("initial", "stability", 0, "u"), [0.5], "u"),
    "u too large a number": (("initial", "stability", 0, "u"), 10**400, "u"),
    "operation a list": (("segments", 0, "stability", 0, "operation"), ["drill0"], "operation"),
    "planner a list": (("planner",), [["name", "ours"]], "planner"),
    "planner name a number": (("planner", "name"), 5, "planner.name"),
    "scenario name a list": (("scenario", "name"), ["Default"], "scenario.name"),
    "q a string": (("initial", "q_left"), "0000000", "q_left"),
    "q of booleans": (("initial", "q_right"), [True] * 7, "q_right"),
    "duration a list": (("segments", 0, "duration_s"), [1.0], "duration_s"),
    "intermediate a string": (("segments", 0, "intermediate"), "yes", "intermediate"),
    "path of strings": (
        ("segments", 0, "path"),
        {"t": ["0", "1"], "q_left": [[0] * 7] * 2, "q_right": [[0] * 7] * 2},
        "path",
    ),
    "task a list": (("task",), [], "task"),
    "task metadata not finite": (("task", "note"), float("nan"), "finite"),
    "planning time a string": (("stats", "planning_time_s"), "1 s", "planning_time_s"),
}


@pytest.mark.parametrize("case", list(WRONG_STRUCTURE))
def test_a_plan_of_the_wrong_structure_is_a_plan_error(plan, case):
    path, value, field = WRONG_STRUCTURE[case]
    d = _set(plan.to_json(), path, value)
    with pytest.raises(PlanError) as info:
        Plan.loads(json.dumps(d), "p.json")
    message = str(info.value)
    assert message.startswith("p.json: ") and field in message, message
    assert "\n" not in message and len(message) < 300


@pytest.mark.slow
def test_the_check_of_a_malformed_plan_exits_2_with_one_line(plan, tmp_path):
    """Exit 1 means "problems found"; a plan that cannot be read is bad input, exit 2."""
    for k, case in enumerate(("stats a string", "X_WBase a list", "w_G a string")):
        path, value, _ = WRONG_STRUCTURE[case]
        bad = tmp_path / f"bad{k}.json"
        bad.write_text(json.dumps(_set(plan.to_json(), path, value)))
        proc = _cli("plan", "--check", str(bad))
        assert proc.returncode == 2, (case, proc.stdout, proc.stderr)
        assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr, proc.stderr
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    proc = _cli("plan", "--check", str(deep))
    assert proc.returncode == 2 and "not valid JSON" in proc.stderr, proc.stderr


def test_a_large_plan_file_is_refused_unread(tmp_path):
    from bimanual.limits import MAX_PLAN_FILE_BYTES

    big = tmp_path / "big.json"
    with open(big, "wb") as f:
        f.truncate(MAX_PLAN_FILE_BYTES + 1)
    with pytest.raises(PlanError, match="more than the limit of"):
        Plan.load(big)


def test_a_plan_carries_extra_scalar_fields_of_its_operations(scenario, tmp_path):
    """Saving the plan of such a task failed after planning (a YAML parser error)."""
    op = Operation("d0", "drill", [0.1, 0.05, 0.01], [0, 0, -18.0], [0, 0, -1.0], 2.0,
                   {"colour": "red"})  # fmt: skip
    task = Task(BoardSpec(), None, (op, DRILL), {"made": "by hand"})
    plan = hold_plan(scenario, task)
    again = Plan.load(plan.save(tmp_path / "plan.json"))
    assert again.task == task


@pytest.mark.slow
def test_an_inflated_wrench_box_is_a_problem(plan, scenario, tmp_path):
    """A tenfold box certifies loads the gripper cannot hold: the checker compares the
    plan's box with the scenario's gripper (tau_max with the Panda's already)."""
    assert validate_plan(plan, scenario).ok
    d = plan.to_json()
    d["gripper"] = {k: [10 * x for x in v] for k, v in d["gripper"].items()}
    inflated = Plan.from_json(d)
    problems = validate_plan(inflated, scenario).problems
    assert len(problems) == 1 and "exceeds the scenario's gripper (up to 10 times)" in problems[0]
    smaller = Plan.from_json(_set(plan.to_json(), ("gripper", "w_max", 0), 1.0))
    assert not any("gripper box" in p for p in validate_plan(smaller, scenario).problems)
    bad = tmp_path / "inflated.json"
    bad.write_text(json.dumps(d))
    proc = _cli("plan", "--check", str(bad))
    assert proc.returncode == 1 and "gripper box exceeds" in proc.stdout
    d = plan.to_json()
    d["tau_max"] = [2 * x for x in d["tau_max"]]
    assert any("exceeds the Panda's" in p for p in validate_plan(Plan.from_json(d)).problems)


def test_the_simulation_measures_grasp_loads_against_the_gripper_box(plan):
    d = plan.to_json()
    d["gripper"] = {k: [10 * x for x in v] for k, v in d["gripper"].items()}
    inflated = Plan.from_json(d)
    log = PlanLogArrays(inflated, PlanTimeline(inflated))
    lo, hi = GripperModel().wrench_box()
    np.testing.assert_array_equal(log["w_min"], lo)
    np.testing.assert_array_equal(log["w_max"], hi)


def test_validate_plan_wants_a_plan():
    with pytest.raises(PlanError, match="expected a Plan, got NoneType"):
        validate_plan(None)
