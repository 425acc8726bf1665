"""Force operations: wrenches, the task file format and its checks, the generators, the
table, schedules, and the ``bimanual task`` command."""

import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.math import RigidTransform, RollPitchYaw

from bimanual.cli import main
from bimanual.core.statics import shift_matrix
from bimanual.core.tasks import (
    TASK_KINDS,
    BoardSpec,
    Operation,
    ScheduleError,
    Task,
    TaskError,
    dump_task,
    generate_combined,
    generate_cutting,
    generate_drilling,
    generate_task,
    load_task,
    loads_task,
    save_task,
    schedule_lookup,
    sequential_schedule,
    task_table,
    validate_schedule,
)
from bimanual.errors import BimanualError, OutputError

DATA = Path(__file__).parent / "data"
EXAMPLE = DATA / "task_example.yaml"


def _op(**kw) -> Operation:
    values = dict(
        id="op",
        kind="cut",
        point_B=[0.1, 0.05, 0.01],
        force_B=[0.0, 35.0, -12.0],
        torque_B=[0.0, 0.0, 0.0],
        duration_s=1.5,
    )
    values.update(kw)
    return Operation(**values)


# Operations and wrenches ------------------------------------------------------------------


def test_wrench_B_about_the_com_known_value():
    op = _op(kind="drill", point_B=[0.1, 0.0, 0.01], force_B=[0, 0, -10], torque_B=[0, 0, -1])
    # (0.1, 0, 0.01) x (0, 0, -10) = (0, 1, 0); plus the drill torque (0, 0, -1).
    np.testing.assert_allclose(op.wrench_B(), [0, 1, -1, 0, 0, -10], atol=1e-15)


def test_wrench_W_is_the_world_wrench_about_the_com():
    rng = np.random.default_rng(3)
    op = _op(point_B=[0.2, -0.15, 0.01], force_B=rng.normal(size=3), torque_B=rng.normal(size=3))
    X_WB = RigidTransform(RollPitchYaw(0.4, -1.1, 2.3), [0.5, -0.2, 0.8])
    R, c = X_WB.rotation().matrix(), X_WB.translation()
    p_W, f_W, tau_W = X_WB @ op.point_B, R @ op.force_B, R @ op.torque_B
    # Second method: the wrench [tau; f] at p, shifted to the COM c by the statics module.
    expected = shift_matrix(p_W, c) @ np.r_[tau_W, f_W]
    np.testing.assert_allclose(op.wrench_W(X_WB), expected, atol=1e-12)
    np.testing.assert_allclose(op.wrench_W(X_WB.GetAsMatrix4()), expected, atol=1e-12)
    np.testing.assert_allclose(op.point_W(X_WB), p_W, atol=1e-15)
    # The moment includes (p - c) x f.
    np.testing.assert_allclose(op.wrench_W(X_WB)[:3], tau_W + np.cross(p_W - c, f_W), atol=1e-12)


def test_operations_are_frozen_and_read_only():
    op = _op()
    with pytest.raises(dataclasses.FrozenInstanceError):
        op.id = "other"
    with pytest.raises(ValueError):
        op.point_B[0] = 0.0
    source = np.array([0.1, 0.05, 0.01])
    op = _op(point_B=source)
    source[0] = 0.2  # the operation keeps its own copy
    assert op.point_B[0] == 0.1


def test_board_spec_defaults_and_inertia():
    board = BoardSpec()
    np.testing.assert_array_equal(board.size_m, [0.60, 0.40, 0.02])
    assert board.mass_kg == 2.4
    assert board.top_z_m == 0.01
    I = board.inertia_B()
    assert I[2, 2] == pytest.approx(2.4 / 12 * (0.36 + 0.16))
    assert I[2, 2] == pytest.approx(I[0, 0] + I[1, 1] - 2 * 2.4 / 12 * 0.02**2)


# The file format --------------------------------------------------------------------------


def test_example_file_loads_with_its_extra_fields():
    task = load_task(EXAMPLE)
    assert task.seed == 7
    assert task.board == BoardSpec([0.6, 0.4, 0.02], 2.4)
    assert [op.id for op in task.operations] == ["cut0-00", "drill0"]
    cut, drill = task.operations
    np.testing.assert_array_equal(cut.point_B, [0.10, 0.05, 0.01])
    np.testing.assert_array_equal(cut.force_B, [0.0, 35.0, -12.0])
    assert cut.duration_s == 1.5 and drill.duration_s == 4.0
    assert drill.force_B.dtype == float
    assert task.metadata == {"note": "written by hand for the tests"}
    assert drill.metadata == {"bit_diameter_m": 0.006}
    assert task.kind is None
    assert task.total_duration_s == 5.5
    # Extra fields survive a round trip.
    assert loads_task(dump_task(task)) == task


@pytest.mark.parametrize("kind", TASK_KINDS)
@pytest.mark.parametrize("seed", [0, 1, 7])
def test_generated_tasks_round_trip_exactly(kind, seed, tmp_path):
    task = generate_task(kind, seed)
    text = dump_task(task)
    again = loads_task(text)
    assert again == task
    assert dump_task(again) == text
    for a, b in zip(again.operations, task.operations, strict=True):
        assert a.force_B.tobytes() == b.force_B.tobytes()  # bit for bit
    path = save_task(task, tmp_path / "sub" / "task.yaml")
    assert load_task(path) == task
    assert list(tmp_path.joinpath("sub").iterdir()) == [path]  # no temporary left


_finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
_unit = st.floats(-1.0, 1.0, allow_nan=False)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    point=st.tuples(_unit, _unit, _unit),
    force=st.tuples(_finite, _finite, _finite),
    torque=st.tuples(_finite, _finite, _finite),
    duration=st.floats(1e-9, 1e6, allow_nan=False),
    seed=st.one_of(st.none(), st.integers(0, 2**63)),
)
def test_any_floats_round_trip_exactly(point, force, torque, duration, seed):
    board = BoardSpec([0.6, 0.4, 0.02], 2.4)
    p = np.array(point) * board.half_extents_m
    op = Operation("a", "cut", p, force, torque, duration)
    task = Task(board, seed, (op,))
    assert loads_task(dump_task(task)) == task


def _example_raw() -> dict:
    return yaml.safe_load(EXAMPLE.read_text())


def _set(path, value):
    def mutate(raw):
        node = raw
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value

    return mutate


def _delete(path):
    def mutate(raw):
        node = raw
        for key in path[:-1]:
            node = node[key]
        del node[path[-1]]

    return mutate


def _duplicate_id(raw):
    raw["operations"][1]["id"] = "cut0-00"


def _no_operations(raw):
    raw["operations"] = []


BAD_FILES = {
    "unknown kind": (_set(["operations", 0, "kind"], "saw"), ["'cut0-00'", "'kind'", "saw"]),
    "nan": (
        _set(["operations", 1, "force_B"], [0.0, float("nan"), 0.0]),
        ["'drill0'", "'force_B'", "finite"],
    ),
    "inf": (
        _set(["operations", 0, "duration_s"], float("inf")),
        ["'cut0-00'", "'duration_s'", "finite"],
    ),
    "short vector": (
        _set(["operations", 0, "point_B"], [0.1, 0.05]),
        ["'cut0-00'", "'point_B'", "3 components"],
    ),
    "long vector": (
        _set(["operations", 1, "torque_B"], [0, 0, 0, 1]),
        ["'drill0'", "'torque_B'", "3 components"],
    ),
    "not a vector": (
        _set(["operations", 1, "torque_B"], 3.0),
        ["'drill0'", "'torque_B'", "list of 3"],
    ),
    "text in vector": (
        _set(["operations", 0, "force_B"], [0, "x", 0]),
        ["'cut0-00'", "'force_B'", "number"],
    ),
    "bool in vector": (
        _set(["operations", 0, "force_B"], [0, True, 0]),
        ["'cut0-00'", "'force_B'", "number"],
    ),
    "point beyond x": (
        _set(["operations", 0, "point_B"], [0.31, 0.0, 0.01]),
        ["'cut0-00'", "'point_B'", "outside"],
    ),
    "point beyond y": (
        _set(["operations", 1, "point_B"], [0.0, -0.2001, 0.0]),
        ["'drill0'", "'point_B'", "outside"],
    ),
    "point above top": (
        _set(["operations", 0, "point_B"], [0.0, 0.0, 0.0101]),
        ["'cut0-00'", "'point_B'", "outside"],
    ),
    "negative duration": (
        _set(["operations", 0, "duration_s"], -1.0),
        ["'cut0-00'", "'duration_s'", "positive"],
    ),
    "zero duration": (
        _set(["operations", 1, "duration_s"], 0),
        ["'drill0'", "'duration_s'", "positive"],
    ),
    "missing field": (
        _delete(["operations", 1, "torque_B"]),
        ["'drill0'", "missing field 'torque_B'"],
    ),
    "missing id": (_delete(["operations", 1, "id"]), ["operation #1", "missing field 'id'"]),
    "non-string id": (_set(["operations", 0, "id"], 5), ["operation #0", "'id'"]),
    "duplicate id": (_duplicate_id, ["'cut0-00'", "#1", "'id'", "duplicate"]),
    "zero width": (_set(["board", "size_m"], [0.6, 0.0, 0.02]), ["board", "'size_m'", "positive"]),
    "negative mass": (_set(["board", "mass_kg"], -2.4), ["board", "'mass_kg'", "positive"]),
    "unknown board field": (_set(["board", "mass"], 2.4), ["'board.mass'"]),
    "missing board field": (_delete(["board", "mass_kg"]), ["missing field 'board.mass_kg'"]),
    "missing board": (_delete(["board"]), ["missing field 'board'"]),
    "missing operations": (_delete(["operations"]), ["missing field 'operations'"]),
    "no operations": (_no_operations, ["'operations'", "at least one operation"]),
    "seed not an integer": (_set(["seed"], 1.5), ["'seed'"]),
}


@pytest.mark.parametrize("case", list(BAD_FILES))
def test_bad_files_name_the_file_operation_and_field(case, tmp_path):
    mutate, expected = BAD_FILES[case]
    raw = _example_raw()
    mutate(raw)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    with pytest.raises(TaskError) as info:
        load_task(path)
    message = str(info.value)
    assert message.startswith(f"{path}: "), message
    for part in expected:
        assert part in message, (part, message)
    assert isinstance(info.value, BimanualError)


def test_points_on_the_surface_count_within_the_tolerance():
    board = BoardSpec()
    corner = board.half_extents_m + 0.5e-9
    Task(board, None, (_op(point_B=corner),))
    with pytest.raises(TaskError, match="outside"):
        Task(board, None, (_op(point_B=board.half_extents_m + 2e-9),))


def test_unreadable_inputs_are_task_errors(tmp_path):
    with pytest.raises(TaskError, match="no such task file"):
        load_task(tmp_path / "missing.yaml")
    with pytest.raises(TaskError, match="not valid YAML"):
        loads_task("board: [unclosed", source="x.yaml")
    with pytest.raises(TaskError, match="expected a mapping"):
        loads_task("- 1\n- 2\n")
    with pytest.raises(TaskError, match="operation #0: expected a mapping"):
        loads_task("board: {size_m: [1, 1, 1], mass_kg: 1}\noperations: [3]\n")


def test_save_task_into_a_folder_is_an_output_error(tmp_path):
    with pytest.raises(OutputError, match="folder"):
        save_task(load_task(EXAMPLE), tmp_path)


def test_metadata_may_not_shadow_the_fields():
    with pytest.raises(TaskError, match="'seed'"):
        Task(BoardSpec(), None, (_op(),), {"seed": 3})
    with pytest.raises(TaskError, match="'kind'"):
        _op(metadata={"kind": "drill"})


# Generators -------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", TASK_KINDS)
def test_same_seed_same_task_other_seed_other_task(kind):
    a, b, c = generate_task(kind, 11), generate_task(kind, 11), generate_task(kind, 12)
    assert a == b
    assert a != c
    assert a.seed == 11 and a.kind == kind
    assert a.metadata["generator"]["name"] == f"generate_{kind}"


def _in_margins(task: Task, margin: float) -> bool:
    h = task.board.half_extents_m[:2] - margin
    return all(np.all(np.abs(op.point_B[:2]) <= h + 1e-12) for op in task.operations)


@pytest.mark.parametrize("seed", range(8))
def test_cutting_goes_round_a_triangle(seed):
    task = generate_cutting(seed)
    gen = task.metadata["generator"]
    spacing, feed = gen["spacing_m"], gen["feed_speed_m_s"]
    beta = math.radians(gen["pressing_angle_deg"])
    (job,) = task.metadata["jobs"]
    V = np.array(job["vertices_B"])[:, :2]
    sides = np.linalg.norm(V - np.roll(V, -1, axis=0), axis=1)
    e1, e2 = V[1] - V[0], V[2] - V[0]
    assert sides.min() >= gen["min_side_m"]
    assert 0.5 * abs(e1[0] * e2[1] - e1[1] * e2[0]) >= gen["min_area_m2"]
    assert _in_margins(task, gen["margin_m"])

    ops = task.operations
    assert [op.id for op in ops] == [f"cut0-{k:02d}" for k in range(len(ops))]
    P = np.array([op.point_B for op in ops])
    np.testing.assert_allclose(P[:, 2], task.board.top_z_m)  # on the top face
    np.testing.assert_allclose(P[0, :2], V[0])  # the cut starts at the first vertex
    # The path closes: the steps (each from its point to the next, the last back to the
    # start) are at most one spacing and add up to the perimeter; the feed time is
    # the duration.
    steps = np.linalg.norm(np.roll(P, -1, axis=0) - P, axis=1)
    assert steps.max() <= spacing + 1e-12
    np.testing.assert_allclose(steps.sum(), sides.sum(), rtol=1e-12)
    np.testing.assert_allclose([op.duration_s for op in ops], steps / feed, rtol=1e-12)
    for k, op in enumerate(ops):
        M = op.force_N
        assert 30.0 <= M <= 60.0
        assert op.kind == "cut" and not op.torque_B.any()
        # Pushes along the travel direction (to the next point) and into the board.
        t = (P[(k + 1) % len(P)] - P[k])[:2] / steps[k]
        np.testing.assert_allclose(op.force_B[:2], M * math.cos(beta) * t, atol=1e-9)
        assert op.force_B[2] == pytest.approx(-M * math.sin(beta))


def test_cutting_forces_fluctuate_over_the_whole_range():
    M = [op.force_N for seed in range(10) for op in generate_cutting(seed).operations]
    assert min(M) < 32 and max(M) > 58
    assert len(set(np.round(M, 9))) == len(M)  # drawn per force vector


def test_cutting_with_several_triangles_and_options():
    task = generate_cutting(5, n_triangles=2, spacing_m=0.02, pressing_angle_deg=0.0)
    prefixes = {op.id.split("-")[0] for op in task.operations}
    assert prefixes == {"cut0", "cut1"}
    assert all(op.force_B[2] == 0.0 for op in task.operations)
    assert len(task.metadata["jobs"]) == 2
    assert len(task.operations) > 2 * len(generate_cutting(5).operations)


@pytest.mark.parametrize("seed", range(8))
def test_drilling_holes(seed):
    task = generate_drilling(seed)
    gen = task.metadata["generator"]
    assert [op.id for op in task.operations] == [f"drill{j}" for j in range(5)]
    assert _in_margins(task, gen["margin_m"])
    P = np.array([op.point_B for op in task.operations])
    np.testing.assert_allclose(P[:, 2], task.board.top_z_m)
    d = np.linalg.norm(P[:, None] - P[None], axis=-1) + np.eye(5)
    assert d.min() >= gen["min_distance_m"]
    for op in task.operations:
        assert op.kind == "drill"
        assert op.force_B[:2].tolist() == [0.0, 0.0] and 15.0 <= -op.force_B[2] <= 20.0
        np.testing.assert_array_equal(op.torque_B, [0.0, 0.0, -1.0])
        assert op.duration_s == gen["duration_s"]


@pytest.mark.parametrize("seed", range(20))
def test_combined_three_cuts_two_drills(seed):
    task = generate_combined(seed)
    ids = [op.id for op in task.operations]
    assert len(set(ids)) == len(ids)
    assert 14 <= len(ids) <= 40
    # Interleaved jobs: cut0, drill0, cut1, drill1, cut2, each cut contiguous.
    jobs = []
    for op_id in ids:
        job = op_id.split("-")[0]
        if not jobs or jobs[-1] != job:
            jobs.append(job)
    assert jobs == ["cut0", "drill0", "cut1", "drill1", "cut2"]
    assert [j["name"] for j in task.metadata["jobs"]] == jobs
    assert _in_margins(task, task.metadata["generator"]["margin_m"])
    for op in task.operations:
        lo, hi = (30.0, 60.0) if op.kind == "cut" else (15.0, 20.0)
        assert lo <= op.force_N <= hi
    for job in task.metadata["jobs"]:
        if job["kind"] == "cut":
            a, b = np.array(job["vertices_B"])
            assert 0.16 <= np.linalg.norm(b - a) <= 0.30
            n = sum(op.id.startswith(job["name"] + "-") for op in task.operations)
            assert n == math.ceil(np.linalg.norm(b - a) / 0.04)


def test_combined_random_order_is_a_permutation_of_the_jobs():
    orders = set()
    for seed in range(6):
        task = generate_combined(seed, order="random")
        names = tuple(j["name"] for j in task.metadata["jobs"])
        assert sorted(names) == ["cut0", "cut1", "cut2", "drill0", "drill1"]
        orders.add(names)
    assert len(orders) > 1


@pytest.mark.parametrize(
    "kind, kwargs, match",
    [
        ("milling", {}, "unknown task kind"),
        ("cutting", {"margin_m": 0.25}, "margin_m"),
        ("cutting", {"force_range_N": (60, 30)}, "force_range_N"),
        ("cutting", {"spacing_m": 0.0}, "spacing_m"),
        ("cutting", {"min_side_m": 0.5}, "no triangle"),
        ("drilling", {"n_holes": 50, "min_distance_m": 0.2}, "holes"),
        ("drilling", {"n_holes": 0}, "n_holes"),
        ("combined", {"order": "sorted"}, "order"),
        ("combined", {"cut_length_range_m": (0.6, 0.7)}, "no straight cut"),
    ],
)
def test_bad_generator_parameters_are_task_errors(kind, kwargs, match):
    with pytest.raises(TaskError, match=match):
        generate_task(kind, 0, **kwargs)


@pytest.mark.parametrize("seed", [-1, None, 1.5, True])
def test_seed_must_be_a_non_negative_integer(seed):
    with pytest.raises(TaskError, match="seed"):
        generate_drilling(seed)


# Table ------------------------------------------------------------------------------------


def test_table_lists_every_operation_with_cumulative_start_times():
    task = generate_combined(4)
    lines = task_table(task).splitlines()
    head, rows = lines[0], lines[3:]
    assert "board 600 x 400 x 20 mm" in head and "seed 4" in head
    assert f"{len(task)} operations" in head and "2 drill" in head
    assert f"total {task.total_duration_s:.2f} s" in head
    assert len(rows) == len(task)
    start = 0.0
    for h, (row, op) in enumerate(zip(rows, task.operations, strict=True)):
        cells = row.split()
        assert cells[:3] == [str(h), op.id, op.kind]
        assert float(cells[3]) == pytest.approx(1e3 * op.point_B[0], abs=0.05)
        assert float(cells[6]) == pytest.approx(op.force_N, abs=0.005)
        assert float(cells[10]) == pytest.approx(op.torque_N_m, abs=5e-4)
        assert float(cells[-1]) == pytest.approx(start, abs=0.005)
        start += op.duration_s


# Schedules --------------------------------------------------------------------------------


def test_sequential_schedule_and_lookup():
    task = load_task(EXAMPLE)
    S = validate_schedule(sequential_schedule(task, start_s=1.0, gap_s=0.5), len(task), 0.1)
    np.testing.assert_allclose(S, [[1.0, 2.5], [3.0, 7.0]])
    assert schedule_lookup(S, 0.99, 0.1) == (-1, 0.0)
    assert schedule_lookup(S, 1.05, 0.1) == (0, pytest.approx(0.5))
    assert schedule_lookup(S, 2.0, 0.1) == (0, 1.0)
    assert schedule_lookup(S, 2.5, 0.1) == (-1, 0.0)  # windows are half open
    assert schedule_lookup(S, 6.95, 0.1) == (1, pytest.approx(0.5))
    assert schedule_lookup(S, 3.05, 0.0) == (1, 1.0)
    assert schedule_lookup(S, 8.0, 0.1) == (-1, 0.0)


@pytest.mark.parametrize(
    "schedule, ramp, match",
    [
        ([(0, 1)], 0.0, "1 windows for 2"),
        ([(0, 1), (0.5, 2)], 0.0, "not overlap"),
        ([(2, 3), (0, 1)], 0.0, "sorted"),
        ([(-1, 1), (1, 2)], 0.0, ">= 0"),
        ([(0, 1), (2, 2)], 0.0, "after start"),
        ([(0, 1), (1, 1.1)], 0.1, "two ramps"),
        ([(0, 1), (1, float("nan"))], 0.0, "finite"),
        ([(0, 1), (1, 2)], -0.1, "ramp_s"),
        ([1, 2], 0.0, "pairs"),
    ],
)
def test_bad_schedules(schedule, ramp, match):
    with pytest.raises(ScheduleError, match=match) as info:
        validate_schedule(schedule, 2, ramp)
    assert isinstance(info.value, ValueError)


# The command line -------------------------------------------------------------------------


@pytest.mark.parametrize("kind", TASK_KINDS)
def test_cli_generate_then_show(kind, tmp_path, capsys):
    out = tmp_path / f"{kind}.yaml"
    assert main(["task", "generate", "--kind", kind, "--seed", "3", "-o", str(out)]) == 0
    summary = capsys.readouterr().out.strip().splitlines()
    task = load_task(out)
    assert task == generate_task(kind, 3)
    assert len(summary) == 1 and str(out) in summary[0] and f"{len(task)} operations" in summary[0]
    assert main(["task", "show", str(out)]) == 0
    assert capsys.readouterr().out.strip() == task_table(task)


def test_cli_bad_file_exits_2(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text(EXAMPLE.read_text().replace("kind: drill", "kind: weld"))
    assert main(["task", "show", str(bad)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "'drill0'" in err and "'kind'" in err
    assert main(["task", "show", str(tmp_path / "none.yaml")]) == 2
    assert "no such task file" in capsys.readouterr().err
    assert main(["task", "generate", "--kind", "cutting", "--seed", "1", "-o", str(tmp_path)]) == 2
    assert "folder" in capsys.readouterr().err


def test_cli_subprocess_bad_kind_and_seed_write_nothing(tmp_path):
    out = tmp_path / "t.yaml"
    for args in (["--kind", "milling", "--seed", "1"], ["--kind", "cutting", "--seed", "-4"]):
        proc = subprocess.run(
            [sys.executable, "-m", "bimanual.cli", "task", "generate", *args, "-o", str(out)],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert proc.returncode == 2, proc.stderr
        assert ("invalid choice" in proc.stderr) or ("seed" in proc.stderr)
        assert proc.stdout == ""
        assert not out.exists()
        assert list(tmp_path.iterdir()) == []


# Hostile and large files ------------------------------------------------------------------

_HEAD = ["board: {size_m: [0.6, 0.4, 0.02], mass_kg: 2.4}", "seed: null"]
_DRILL = [
    "  - id: d0",
    "    kind: drill",
    "    point_B: [0.0, 0.0, 0.01]",
    "    force_B: [0.0, 0.0, -10.0]",
    "    torque_B: [0.0, 0.0, 0.0]",
    "    duration_s: 1.0",
]


def _alias_bomb(indent: str, levels: int = 9, width: int = 10) -> list[str]:
    """Extra fields a0 .. a<levels-1>, each a list of ``width`` aliases of the one before:
    ``width ** levels`` strings once expanded (1.5 KB of text)."""
    lines = [f"{indent}a0: &a0 [" + ", ".join(["lol"] * width) + "]"]
    for i in range(1, levels):
        lines.append(f"{indent}a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * width) + "]")
    return lines


@pytest.mark.parametrize("where", ["task", "operation"])
def test_an_alias_bomb_is_refused_from_its_structure(where):
    """Nine levels of ten aliases each (10^9 strings expanded): refused from the parsed
    node graph before anything is built, so with next to no memory."""
    import tracemalloc

    if where == "task":
        text = "\n".join([*_HEAD, *_alias_bomb(""), "operations:", *_DRILL])
    else:
        text = "\n".join([*_HEAD, "operations:", *_DRILL, *_alias_bomb("    ")])
    assert len(text) < 2000
    tracemalloc.start()
    try:
        with pytest.raises(TaskError, match="alias") as info:
            loads_task(text, "bomb.yaml")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert str(info.value).startswith("bomb.yaml: ")
    assert peak < 20e6


def test_recursive_and_deeply_nested_yaml_is_refused():
    recursive = "\n".join([*_HEAD, "loop: &a [1, *a]", "operations:", *_DRILL])
    with pytest.raises(TaskError, match="alias refers to a value that contains it"):
        loads_task(recursive)
    deep = "\n".join([*_HEAD, "deep: " + "[" * 60 + "]" * 60, "operations:", *_DRILL])
    with pytest.raises(TaskError, match="nested more than"):
        loads_task(deep)


def test_values_that_a_plan_file_cannot_carry_are_refused_or_read_as_text():
    """A task holds only what JSON holds too (a plan file carries its task): dates are read
    as the strings they are written as, binary data and values of the wrong tag are
    refused."""
    text = "\n".join([*_HEAD, "made: 2024-05-01", "operations:", *_DRILL])
    assert loads_task(text).metadata == {"made": "2024-05-01"}
    for extra in ("blob: !!binary aGVsbG8=", "x: !!float abc", "t: !!timestamp nope"):
        with pytest.raises(TaskError):
            loads_task("\n".join([*_HEAD, extra, "operations:", *_DRILL]))


def test_scalar_extra_fields_of_an_operation_round_trip(tmp_path):
    """An operation's extra scalar field (``colour: red``) was written followed by YAML's
    end-of-document marker; the file could not be read back."""
    text = "\n".join([*_HEAD, "operations:", *_DRILL, "    colour: red", "    note: '...'"])
    task = loads_task(text)
    assert task.operations[0].metadata == {"colour": "red", "note": "..."}
    assert loads_task(dump_task(task)) == task
    assert load_task(save_task(task, tmp_path / "t.yaml")) == task


_keys = st.text(min_size=1, max_size=8).filter(lambda k: k not in ("board", "seed", "operations"))
_scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**70), 2**70),
    st.floats(allow_nan=False, allow_infinity=False),
    st.text(max_size=12),
)
_values = st.recursive(
    _scalars,
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(_keys, inner, max_size=3),
    max_leaves=8,
)


@settings(max_examples=80, deadline=None, derandomize=True)
@given(
    task_extra=st.dictionaries(_keys, _values, max_size=3),
    op_extra=_values,
    op_id=st.text(min_size=1, max_size=6),
)
def test_any_extra_fields_round_trip_through_task_and_plan_files(task_extra, op_extra, op_id):
    """Ids and extra fields of any JSON-able value (strings with line breaks, quotes, YAML
    markers, control characters, ``1e5``) survive the task file and the plan file's JSON."""
    import json

    from bimanual.core.tasks import task_from_data, task_to_data

    op = _op(id=op_id, metadata={"extra": op_extra})
    task = Task(BoardSpec(), None, (op,), task_extra)
    assert loads_task(dump_task(task)) == task
    assert task_from_data(json.loads(json.dumps(task_to_data(task)))) == task


def test_too_many_operations_are_refused():
    """1,000 operations (planning them took minutes and gigabytes) are refused at once."""
    line = "  - {id: o%d, kind: cut, point_B: [0, 0, 0], force_B: [0, 0, 0], torque_B: [0, 0, 0], duration_s: 1}"  # noqa: E501
    text = "\n".join([*_HEAD, "operations:", *(line % i for i in range(1000))])
    with pytest.raises(TaskError, match="1000 operations, more than the limit of"):
        loads_task(text, "many.yaml")
    ops = tuple(_op(id=f"o{i}") for i in range(1000))
    with pytest.raises(TaskError, match="more than the limit of"):
        Task(BoardSpec(), None, ops)
    from bimanual.limits import MAX_OPERATIONS

    assert len(Task(BoardSpec(), None, ops[:MAX_OPERATIONS])) == MAX_OPERATIONS
    with pytest.raises(TaskError, match="limit"):
        Task(BoardSpec(), None, ops[: MAX_OPERATIONS + 1])


def test_a_large_task_file_is_refused_unread(tmp_path):
    """A file over the size limit is refused from its size: nothing of it is read."""
    import tracemalloc

    big = tmp_path / "big.yaml"
    with open(big, "wb") as f:
        f.truncate(64 << 20)  # sparse: 64 MiB of zeros
    tracemalloc.start()
    try:
        with pytest.raises(TaskError, match="more than the limit of"):
            load_task(big)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 4 << 20


def test_task_files_are_read_with_libyaml_where_pyyaml_has_it():
    from bimanual.core import tasks

    if not yaml.__with_libyaml__:
        pytest.skip("PyYAML without libyaml")
    assert issubclass(tasks._Loader, yaml.CSafeLoader)
    assert load_task(EXAMPLE).operations[1].metadata == {"bit_diameter_m": 0.006}
