"""Fuzzing the input files: any task file or plan file either loads or is refused with the
project's error (a BimanualError, exit 2 from the command line), never another
exception, and within bounded memory. Derandomised (the same examples every run), a
bounded number of examples, a few seconds in all.

The inputs are valid files mutated (tokens of YAML or JSON inserted, spans deleted or
repeated, a value anywhere in a plan replaced by another of any type), random
structures, and alias bombs of random shape. Time is bounded by structure, not
measured: a file is refused by its size and the size of its node graph before any
expansion (tests/test_tasks.py has the tenfold-nine-levels bomb).
"""

import functools
import json
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bimanual.core.collision import WorkcellCollisionModel
from bimanual.core.plan import Plan
from bimanual.core.tasks import (
    BoardSpec,
    Operation,
    Task,
    dump_task,
    generate_task,
    loads_task,
    task_from_data,
    task_to_data,
)
from bimanual.core.validate import validate_plan
from bimanual.errors import BimanualError

EXAMPLE = (Path(__file__).parent / "data" / "task_example.yaml").read_text()
COMBINED = dump_task(generate_task("combined", 0))
PEAK_BYTES = 100e6  # far above what any of these small files may cost
FUZZ = settings(
    derandomize=True,
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

YAML_TOKENS = [
    "&a ", "*a", "&b [*a, *a, *a, *a]", "<<: *a", "[", "]", "{", "}", ": ", "- ", ", ", "? ",
    "\n", "\n  ", "\t", "'", '"', "\\", "#", "---\n", "...\n", "%YAML 1.1\n", "!!float ",
    "!!int ", "!!binary ", "!!timestamp ", "!!set ", "!!omap ", "!!python/object:os.system ",
    "!Unknown ", "1e400", "-.inf", ".nan", "0x1F", "~", "null", "true", "2024-01-01",
    "12:30:00", "\x00", "\ufeff", "\x85", "\u2028", "é", "9" * 5000,
]  # fmt: skip
JSON_TOKENS = [
    "{", "}", "[", "]", ",", ":", '"', "\\", "null", "true", "NaN", "Infinity", "-1e999",
    "9" * 5000, "[" * 2000, "\x00", "\ud800", "é",
]  # fmt: skip


def _mutated(base: str, tokens: list[str]):
    """``base`` with a few edits: a token inserted, a span deleted, a span repeated."""

    @st.composite
    def build(draw):
        text = base
        for _ in range(draw(st.integers(1, 4))):
            i = draw(st.integers(0, len(text)))
            kind = draw(st.sampled_from(["insert", "delete", "repeat"]))
            if kind == "insert":
                text = text[:i] + draw(st.sampled_from(tokens)) + text[i:]
            else:
                j = min(len(text), i + draw(st.integers(1, 40)))
                text = text[:i] + text[j:] if kind == "delete" else text[:j] + text[i:j] + text[j:]
        return text

    return build()


@st.composite
def _alias_bombs(draw):
    """Nested anchors and aliases of random shape in an extra field or an operation."""
    levels, width = draw(st.integers(1, 12)), draw(st.integers(1, 12))
    indent = draw(st.sampled_from(["", "    "]))
    merge = draw(st.booleans())
    lines = [f"{indent}a0: &a0 " + ("{x: 1, y: [1, 2]}" if merge else "[lol, lol]")]
    for i in range(1, levels):
        if merge:
            refs = ", ".join([f"*a{i - 1}"] * width)
            lines.append(f"{indent}a{i}: &a{i} {{<<: [{refs}], k{i}: {i}}}")
        else:
            lines.append(f"{indent}a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * width) + "]")
    head = ["board: {size_m: [0.6, 0.4, 0.02], mass_kg: 2.4}", "seed: null"]
    op = ["  - id: d0", "    kind: drill", "    point_B: [0, 0, 0.01]", "    force_B: [0, 0, -9]",
          "    torque_B: [0, 0, 0]", "    duration_s: 1"]  # fmt: skip
    if indent:
        return "\n".join([*head, "operations:", *op, *lines])
    return "\n".join([*head, *lines, "operations:", *op])


_json_scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**80), 2**80),
    st.sampled_from([10**400, -(10**400)]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=10),
)
_json_values = st.recursive(
    _json_scalars,
    lambda inner: (
        st.lists(inner, max_size=8) | st.dictionaries(st.text(max_size=6), inner, max_size=4)
    ),
    max_leaves=20,
)

_yaml_structures = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(), st.floats(), st.text(max_size=10)),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(
        st.sampled_from(["board", "operations", "seed", "id", "kind", "point_B", "force_B",
                         "torque_B", "duration_s", "size_m", "mass_kg", "x"]), inner, max_size=6),
    max_leaves=30,
)  # fmt: skip


def _bounded(call):
    """``call()`` under tracemalloc: its result (or exception) and the peak it traced."""
    tracemalloc.start()
    try:
        try:
            result = call()
        except BimanualError as e:
            result = e
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < PEAK_BYTES, peak
    return result


def _check_task_text(text: str) -> None:
    result = _bounded(lambda: loads_task(text, "fuzz.yaml"))
    if isinstance(result, BimanualError):
        assert str(result).startswith("fuzz.yaml: "), result
        return
    assert isinstance(result, Task)
    # What loads is written back exactly, to a task file and into a plan's JSON.
    assert loads_task(dump_task(result)) == result
    assert task_from_data(json.loads(json.dumps(task_to_data(result)))) == result


@FUZZ
@given(text=st.one_of(_mutated(EXAMPLE, YAML_TOKENS), _mutated(COMBINED, YAML_TOKENS)))
@pytest.mark.slow
def test_mutated_task_files_load_or_are_refused(text):
    _check_task_text(text)


@FUZZ
@given(text=_alias_bombs())
@pytest.mark.slow
def test_alias_bombs_load_or_are_refused(text):
    _check_task_text(text)


@FUZZ
@given(data=_yaml_structures)
def test_random_structures_load_or_are_refused(data):
    _check_task_text(yaml.safe_dump(data))


@FUZZ
@given(raw=st.binary(max_size=200))
def test_random_bytes_load_or_are_refused(raw):
    _check_task_text(raw.decode("utf-8", errors="replace"))


@functools.cache
def _plan_and_checker():
    from bimanual.scenario import load_scenario
    from bimanual.simulate import hold_plan

    scenario = load_scenario()
    drill = Operation("d0", "drill", [0.1, 0.05, 0.01], [0, 0, -18.0], [0, 0, -1.0], 2.0)
    X_WB1 = scenario.board.initial_pose().GetAsMatrix4().copy()
    X_WB1[:3, 3] += [0.0, 0.02, 0.03]
    plan = hold_plan(scenario, Task(BoardSpec(), None, (drill,)), carry_to=X_WB1)
    model = WorkcellCollisionModel.from_scenario(scenario)
    return plan.to_json(), scenario, model


def _check_plan_text(text: str) -> None:
    _, scenario, model = _plan_and_checker()
    result = _bounded(lambda: Plan.loads(text, "fuzz.json"))
    if isinstance(result, BimanualError):
        assert str(result).startswith("fuzz.json: "), result
        return
    assert isinstance(result, Plan)
    with np.errstate(all="ignore"):
        report = _bounded(lambda: validate_plan(result, scenario, collision_model=model))
    assert isinstance(report, BimanualError) or isinstance(report.problems, list)


@st.composite
def _plans_with_a_value_replaced(draw):
    """The plan's JSON with one value anywhere replaced (or a key removed)."""
    d = json.loads(json.dumps(_plan_and_checker()[0]))
    node, path = d, []
    while isinstance(node, dict | list) and node and draw(st.integers(0, 5)) > 0:
        key = draw(st.sampled_from(sorted(node) if isinstance(node, dict) else range(len(node))))
        path.append(key)
        node = node[key]
    if not path:
        return json.dumps(draw(_json_values))
    parent = d
    for key in path[:-1]:
        parent = parent[key]
    if isinstance(parent, dict) and draw(st.booleans()) and draw(st.booleans()):
        del parent[path[-1]]
    else:
        parent[path[-1]] = draw(_json_values)
    return json.dumps(d)


@FUZZ
@given(text=_plans_with_a_value_replaced())
def test_plans_with_any_value_replaced_load_or_are_refused(text):
    _check_plan_text(text)


@FUZZ
@given(data=st.data())
def test_mutated_plan_text_loads_or_is_refused(data):
    base = json.dumps(_plan_and_checker()[0], indent=1)
    _check_plan_text(data.draw(_mutated(base, JSON_TOKENS)))
