"""Comparison experiments: run files, results.csv and table.md agree, resuming skips
finished runs, failures are recorded with their reason, bad input exits 2, Dask gives
the local pool's results.

The planners compared are those of ``bimanual.planners.PLANNERS`` (looked up at run
time) that plan a one-hole drilling task in a few seconds, ours and its ablation,
planned only; the slow test runs every registered planner. Simulated runs use the
hand-built two-arm hold (:func:`bimanual.simulate.hold_plan`) as a planner, registered
here, so a simulation lasts about a second. Our planner gets a coarse performance map
(in a temporary cache) to keep the tests fast.
"""

import csv
import json
import runpy
from pathlib import Path

import numpy as np
import pytest

from bimanual.cli import main
from bimanual.core import kinematics
from bimanual.core.candidates import CandidateParams
from bimanual.core.performance_map import MapParams, load_or_build_map
from bimanual.core.plan import Plan
from bimanual.core.tasks import generate_task
from bimanual.experiments import (
    METRIC_COLUMNS,
    PLAN_COLUMNS,
    TRACE_KEYS,
    ExperimentError,
    deterministic_view,
    format_table,
    load_results,
    load_trace,
    run_comparison,
    run_path,
)
from bimanual.planners import PLANNERS
from bimanual.planners.ours import PlannerParams
from bimanual.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SMALL_MAP = MapParams(resolution=0.2, num_directions=14, num_rotations=4, num_q7=8)
OURS = {
    "params": PlannerParams(
        map_params=SMALL_MAP, candidates=CandidateParams(num_q7=8), motion_check=False
    )
}
ONE_HOLE = {"n_holes": 1}
# Light and short: the default two-arm hold resists it, so its simulation succeeds.
LIGHT_HOLE = {"n_holes": 1, "duration_s": 0.4, "force_range_N": (5.0, 8.0), "torque_N_m": 0.2}


def hold_planner(task, scenario=None, *, seed=0, online=False, params=None):
    """A 'planner' that holds the board with both arms where it is and does every
    operation there."""
    from bimanual.simulate import hold_plan

    return hold_plan(scenario or load_scenario(), task)


def raising_planner(task, scenario=None, *, seed=0, online=False, params=None):
    raise RuntimeError(f"planner bug on seed {seed}")


def spinning_planner(task, scenario=None, *, seed=0, online=False, params=None):
    """A 'planner' that never ends: it says where it is (the file of
    $BIMANUAL_TEST_MARKER), then keeps a core busy."""
    import os

    Path(os.environ["BIMANUAL_TEST_MARKER"]).write_text(str(os.getpid()))
    while True:
        pass


HOLD = "test_compare:hold_planner"
RAISING = "test_compare:raising_planner"
SPINNING = "test_compare:spinning_planner"


@pytest.fixture(scope="module", autouse=True)
def small_cache(tmp_path_factory):
    """A temporary cache holding the coarse map (the workers inherit the variable)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("XDG_CACHE_HOME", str(tmp_path_factory.mktemp("cache")))
        load_or_build_map(SMALL_MAP)
        yield


@pytest.fixture()
def registered(monkeypatch):
    monkeypatch.setitem(PLANNERS, "hold", HOLD)
    monkeypatch.setitem(PLANNERS, "raising", RAISING)


def planner_kwargs(planners):
    """Ours and the ablation with the small map and without the motion check; the
    baselines with the joint-path tests' small budgets."""
    from test_baselines import PATHS

    kwargs = {name: OURS for name in ("ours", "ablation") if name in planners}
    kwargs.update({name: {"params": PATHS} for name in ("minimal-regrasp", "random", "greedy")
                   if name in planners})  # fmt: skip
    return kwargs


def fast_planners():
    """The registered planners that take seconds here (the baselines' RRTs take minutes)."""
    return [p for p in ("ours", "ablation") if p in PLANNERS]


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    """The fast planners on two one-hole drilling instances, planned only, in a pool of
    two processes."""
    planners = fast_planners()
    out = tmp_path_factory.mktemp("planned")
    result = run_comparison(
        "drilling", 2, 3, planners, 2, out, simulate=False, progress=False,
        task_kwargs=ONE_HOLE, planner_kwargs=planner_kwargs(planners),
    )  # fmt: skip
    return planners, out, result


@pytest.fixture(scope="module")
def held(tmp_path_factory):
    """The hold 'planner' on two light drilling instances, simulated, in a pool of two."""
    out = tmp_path_factory.mktemp("held")
    with pytest.MonkeyPatch.context() as mp:
        mp.setitem(PLANNERS, "hold", HOLD)
        result = run_comparison(
            "drilling", 2, 0, ["hold"], 2, out, progress=False, task_kwargs=LIGHT_HOLE
        )
    return out, result


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_files_agree_run_by_run(planned):
    planners, out, result = planned
    assert planners[0] == "ours"  # the planner under test is among them
    assert result.complete and result.ran == 2 * len(planners) and result.skipped == 0
    rows = read_csv(out / "results.csv")
    assert [(r["planner"], int(r["instance"])) for r in rows] == [
        (p, i) for p in planners for i in range(2)
    ]
    columns = rows[0].keys()
    assert set(METRIC_COLUMNS) <= set(columns)
    assert {f"plan.{k}" for k in PLAN_COLUMNS} <= set(columns)
    for row in rows:
        record = json.loads(run_path(out, row["planner"], int(row["instance"])).read_text())
        assert record["task_seed"] == 3 + int(row["instance"]) == int(row["task_seed"])
        assert row["status"] == record["status"]
        assert row["simulate"] == "False" and row["execution_time_s"] == ""
        # Every planner here plans both one-hole instances (measured: ours and the
        # ablation do, deterministically): a run that did not is a failure of the test.
        assert record["status"] == "ok", (row["planner"], record["reason"])
        assert record["plan"] is not None and record["plan"]["valid"], record["plan"]
        assert int(row["plan.regrasps"]) == record["plan"]["regrasps"]
        assert row["success"] == "True" and row["reason"] == ""
        # The saved plan is the instance's task, and its numbers are the record's.
        plan = Plan.load(run_path(out, row["planner"], int(row["instance"]), ".plan.json"))
        assert plan.task == generate_task("drilling", record["task_seed"], **ONE_HOLE)
        assert plan.regrasps() == record["plan"]["regrasps"]
        q = np.array([c.q["left"] for c in [plan.initial, *plan.segments]])
        assert record["plan"]["min_singular_value.left"] <= np.min(kinematics.min_singular_value(q))
    table = (out / "table.md").read_text()
    for p in planners:
        assert f"| {p} |" in table
    assert "planned only" in table
    assert (out / "planning.png").stat().st_size > 0
    assert not (out / "sigma_min.png").exists()  # nothing simulated
    setup = json.loads((out / "experiment.json").read_text())
    assert setup["planners"] == planners and setup["runs"] == len(rows)


@pytest.mark.slow
def test_a_resumed_comparison_skips_finished_runs(planned):
    planners, out, _ = planned
    files = sorted((out / "runs").rglob("*.json"))
    mtimes = {f: f.stat().st_mtime_ns for f in files}
    kwargs = dict(simulate=False, progress=False, task_kwargs=ONE_HOLE,
                  planner_kwargs=planner_kwargs(planners))  # fmt: skip
    again = run_comparison("drilling", 2, 3, planners, 0, out, **kwargs)
    assert (again.ran, again.skipped) == (0, 2 * len(planners))
    assert {f: f.stat().st_mtime_ns for f in files} == mtimes
    assert [deterministic_view(r) for r in again.records] == [
        deterministic_view(r) for r in load_results(out, planners)
    ]
    # One run removed: only it is done again, with the same result.
    gone = run_path(out, planners[0], 1)
    before = deterministic_view(json.loads(gone.read_text()))
    gone.unlink()
    again = run_comparison("drilling", 2, 3, planners, 0, out, **kwargs)
    assert (again.ran, again.skipped) == (1, 2 * len(planners) - 1)
    assert deterministic_view(json.loads(gone.read_text())) == before
    changed = [f for f in files if f.stat().st_mtime_ns != mtimes[f]]
    assert set(changed) <= {gone, run_path(out, planners[0], 1, ".plan.json")}
    # Another set-up in the same folder is refused, naming the file; nothing changes.
    with pytest.raises(ExperimentError, match=r"000\.json is a run of another set-up"):
        run_comparison("drilling", 2, 4, planners, 0, out, **kwargs)
    with pytest.raises(ExperimentError, match="simulate"):
        run_comparison("drilling", 2, 3, planners, 0, out, **{**kwargs, "simulate": True})


@pytest.mark.slow
def test_failing_runs_are_recorded_with_their_reason(registered, tmp_path):
    # 400-500 N on one hole: no configuration resists it, the hold's plan does not pass
    # the plan checker, and the last planner raises.
    heavy = {"n_holes": 1, "force_range_N": (400.0, 500.0)}
    planners = ["ours", "hold", "raising"]
    result = run_comparison(
        "drilling", 1, 0, planners, 0, tmp_path, simulate=False, progress=False,
        task_kwargs=heavy, planner_kwargs={"ours": OURS},
    )  # fmt: skip
    ours, hold, raising = result.records
    assert hold["status"] == "ok" and not hold["success"] and not hold["plan"]["valid"]
    assert hold["reason"].startswith("the plan checker found")
    assert hold["plan"]["problem_count"] >= 1 and hold["plan"]["problems"]
    assert ours["status"] == "failed" and ours["stage"] == "plan" and not ours["success"]
    assert "NoPlanError" in ours["reason"] and "drill0" in ours["reason"]
    assert ours["task"]["operations"] == 1 and ours["plan"] is None
    assert raising["status"] == "error" and "planner bug on seed 0" in raising["reason"]
    assert "raising_planner" in raising["error"]["traceback"]
    rows = read_csv(tmp_path / "results.csv")
    assert [r["success"] for r in rows] == ["False", "False", "False"]
    assert [r["plan.valid"] for r in rows] == ["", "False", ""]
    assert "planner bug on seed 0" in rows[2]["error"]
    table = (tmp_path / "table.md").read_text()
    assert "0/1 (0%)" in table and "raising #0 (error, plan)" in table
    assert "hold #0 (a check failed): the plan checker found" in table
    # Failures count as finished, unless asked to retry them.
    kwargs = dict(simulate=False, progress=False, task_kwargs=heavy,
                  planner_kwargs={"ours": OURS})  # fmt: skip
    assert run_comparison("drilling", 1, 0, planners, 0, tmp_path, **kwargs).ran == 0
    again = run_comparison("drilling", 1, 0, planners, 0, tmp_path, retry_failed=True, **kwargs)
    assert again.ran == 2  # the hold's run is "ok", only its plan is not


@pytest.mark.slow
def test_simulated_runs_have_metrics_traces_and_plots(held):
    out, result = held
    assert result.complete and result.ran == 2
    for record in result.records:
        assert record["status"] == "ok" and record["success"], record["reason"]
        m = record["metrics"]
        # Every named metric column is one compute_metrics gives; any new one is kept too.
        assert set(METRIC_COLUMNS) <= set(m) <= set(read_csv(out / "results.csv")[0])
        trace = load_trace(out, "hold", record["instance"])
        assert set(trace) == set(TRACE_KEYS)
        # The metric is the trace's minimum up to the end of the last operation.
        window = trace["t"] <= trace["execution_end_s"] + 1e-9
        for arm in ("left", "right"):
            sigma = trace[f"sigma_min_{arm}"][window]
            assert m[f"min_singular_value.{arm}"] == pytest.approx(sigma.min(), rel=1e-12)
        assert np.all(trace["grasp_state"] == 1.0)  # both arms hold throughout
        assert m["execution_time_s"] == pytest.approx(float(trace["execution_end_s"]))
    rows = read_csv(out / "results.csv")
    assert [float(r["execution_time_s"]) for r in rows] == [
        r["metrics"]["execution_time_s"] for r in result.records
    ]
    for name in ("sigma_min.png", "path_lengths.png", "execution_time.png", "planning.png"):
        assert (out / name).stat().st_size > 1000
    assert "2/2 (100%)" in (out / "table.md").read_text()


@pytest.mark.slow
def test_dask_gives_the_results_of_the_local_pool(planned, held, tmp_path, monkeypatch):
    distributed = pytest.importorskip("dask.distributed")
    monkeypatch.setitem(PLANNERS, "hold", HOLD)
    planners, planned_dir, _ = planned
    held_dir, held_result = held
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None
    ) as cluster:
        address = cluster.scheduler_address
        sim = run_comparison(
            "drilling", 2, 0, ["hold"], 1, tmp_path / "held", scheduler=address,
            progress=False, task_kwargs=LIGHT_HOLE,
        )  # fmt: skip
        plan_only = run_comparison(
            "drilling", 2, 3, planners, 1, tmp_path / "planned", scheduler=address,
            simulate=False, progress=False, task_kwargs=ONE_HOLE,
            planner_kwargs=planner_kwargs(planners),
        )  # fmt: skip
    assert sim.ran == 2 and plan_only.ran == 2 * len(planners)
    for local, remote in ((held_result.records, sim.records),
                          (load_results(planned_dir, planners), plan_only.records)):  # fmt: skip
        assert [deterministic_view(r) for r in remote] == [deterministic_view(r) for r in local]
    for i in range(2):
        a, b = load_trace(held_dir, "hold", i), load_trace(tmp_path / "held", "hold", i)
        for key in TRACE_KEYS:
            np.testing.assert_array_equal(a[key], b[key])


def test_an_unreachable_scheduler_is_an_error(tmp_path):
    pytest.importorskip("dask.distributed")
    with pytest.raises(ExperimentError, match="cannot connect to the Dask scheduler"):
        run_comparison(
            "drilling", 1, 0, ["ours"], 1, tmp_path / "x", scheduler="tcp://127.0.0.1:9",
            progress=False, connect_timeout_s=0.5,
        )  # fmt: skip
    assert not (tmp_path / "x" / "runs").exists()


@pytest.mark.slow
def test_compare_command(registered, tmp_path, capsys):
    out = tmp_path / "cmp"
    argv = ["compare", "--kind", "combined", "--instances", "2", "--planners", "hold",
            "--workers", "0", "--no-simulate", "--no-progress", "-o", str(out)]  # fmt: skip
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "| hold | 2/2 (100%)" in printed and "results.csv" in printed
    assert len(read_csv(out / "results.csv")) == 2
    assert main(argv) == 0
    assert "0 run now, 2 found finished" in capsys.readouterr().out


def test_compare_command_rejects_bad_input_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "cmp"
    base = ["compare", "--instances", "1", "--no-progress", "-o", str(out)]
    with pytest.raises(SystemExit) as e:
        main([*base, "--kind", "sawing"])
    assert e.value.code == 2
    assert "invalid choice: 'sawing'" in capsys.readouterr().err
    assert main([*base, "--kind", "drilling", "--planners", "ours,no-such-planner"]) == 2
    err = capsys.readouterr().err
    assert "unknown planner 'no-such-planner'" in err and "ours" in err
    assert main([*base, "--kind", "drilling", "--planners", "ours,ours"]) == 2
    assert "given twice" in capsys.readouterr().err
    assert main(["compare", "--kind", "drilling", "--instances", "0", "-o", str(out)]) == 2
    assert "instances must be an integer >= 1" in capsys.readouterr().err
    assert main([*base, "--kind", "drilling", "--planners", ""]) == 2
    assert "no planner" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_experiment_scripts(registered, tmp_path, capsys):
    scripts = {
        "task1_ablation.py": ("cutting", ["ours", "ablation"]),
        "task2_efficiency.py": ("drilling", ["ours", "minimal-regrasp"]),
        "task3_comparison.py": ("combined", ["ours", "minimal-regrasp", "random", "greedy"]),
    }
    for name, (kind, planners) in scripts.items():
        module = runpy.run_path(str(ROOT / "diagrams" / name))
        out = tmp_path / name
        argv = ["--instances", "1", "--workers", "0", "--no-simulate", "--no-progress"]
        # The paper's planners by default: a clear error while one is not registered.
        missing = [p for p in planners if p not in PLANNERS]
        if missing:
            assert module["main"]([*argv, "-o", str(out)]) == 2
            assert f"unknown planner {missing[0]!r}" in capsys.readouterr().err
            assert not out.exists()
        code = module["main"]([*argv, "--planners", "hold", "-o", str(out)])
        assert code == 0
        assert f"wrote {out}" in capsys.readouterr().out
        rows = read_csv(out / "results.csv")
        assert [(r["kind"], r["planner"]) for r in rows] == [(kind, "hold")]


def test_table_means_and_ratios_to_the_reference_planner():
    """Known records: mean +- std over the successful runs, ratios to minimal-regrasp next
    to the paper's (Task 2: 529.296 / 728.994 = 0.726)."""

    def record(planner, i, exec_s, success=True):
        metrics = {k: 1.0 for k in METRIC_COLUMNS if k not in ("success", "reason")}
        metrics["execution_time_s"] = exec_s
        plan = {k: 2.0 for k in PLAN_COLUMNS}
        return {"planner": planner, "instance": i, "task_seed": i, "simulate": True,
                "status": "ok", "success": success, "reason": None if success else "x",
                "metrics": metrics, "plan": plan}  # fmt: skip

    records = [record("ours", 0, 100.0), record("ours", 1, 300.0), record("ours", 2, 9e9, False)]
    records += [record("minimal-regrasp", 0, 400.0), record("minimal-regrasp", 1, 400.0)]
    table = format_table(records, "drilling", ["ours", "minimal-regrasp"], {"simulate": True})
    ours_row = next(line for line in table.splitlines() if line.startswith("| ours | 2/3"))
    assert "| 200.000 +- 141.421 (2) |" in ours_row  # the failed run is left out
    ratios = [line for line in table.splitlines() if line.startswith("| ours | 0.500 [0.726]")]
    assert len(ratios) == 1 and "| 1.000 [0.677] |" in ratios[0]  # EE path L: 1 / 1
    assert "- ours #2 (a check failed): x" in table


@pytest.mark.slow
def test_every_registered_planner_gives_a_record(tmp_path):
    """Each registered planner on one drilling instance: planned, or failed with a
    project error naming why; never an unexpected exception."""
    from dataclasses import replace

    from test_baselines import PATHS

    planners = [p for p in PLANNERS if PLANNERS[p] not in (HOLD, RAISING)]
    kwargs = planner_kwargs(planners)
    # The baselines with one search and one round of random intermediates: on this
    # instance they find no one-arm hold and fail in seconds (with the joint-path tests'
    # 30 replans: 65-95 s each); ours and the ablation plan it.
    quick = replace(PATHS, max_replans=1, intermediate_rounds=1)
    kwargs.update({p: {"params": quick} for p in ("minimal-regrasp", "random", "greedy")
                   if p in planners})  # fmt: skip
    result = run_comparison(
        "drilling", 1, 0, planners, 2, tmp_path, simulate=False, progress=False,
        task_kwargs=ONE_HOLE, planner_kwargs=kwargs,
    )  # fmt: skip
    assert [r["planner"] for r in result.records] == planners
    for r in result.records:
        assert r["status"] in ("ok", "failed"), r["error"]
        assert r["success"] or r["reason"]
        if r["status"] == "failed":
            assert r["stage"] == "plan" and "Error" in r["reason"], r["reason"]
    by_name = {r["planner"]: r for r in result.records}
    assert by_name["ours"]["status"] == "ok" and by_name["ours"]["plan"]["valid"]
    table = (tmp_path / "table.md").read_text()
    for p in planners:
        assert f"| {p} |" in table


def test_an_output_that_is_a_file_is_refused_before_planning(registered, tmp_path, capsys):
    """Before: the runs were planned (237 s), then writing them failed."""
    out = tmp_path / "results"
    out.write_text("a file")
    argv = ["compare", "--kind", "drilling", "--instances", "1", "--planners", "hold",
            "--workers", "0", "--no-progress", "-o", str(out)]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "exists and is not a folder" in err and err.count("\n") == 1
    assert out.read_text() == "a file" and list(tmp_path.iterdir()) == [out]


@pytest.mark.slow
def test_a_damaged_time_series_is_left_out_of_the_plots(held, tmp_path):
    import shutil

    out, _ = held
    copy = tmp_path / "held"
    shutil.copytree(out, copy)
    run_path(copy, "hold", 0, ".npz").write_bytes(b"PK\x03\x04 damaged")
    (copy / "sigma_min.png").unlink()
    with pytest.warns(UserWarning, match="damaged time series left out"):
        with pytest.MonkeyPatch.context() as mp:
            mp.setitem(PLANNERS, "hold", HOLD)
            again = run_comparison(
                "drilling", 2, 0, ["hold"], 0, copy, progress=False, task_kwargs=LIGHT_HOLE
            )
        assert load_trace(copy, "hold", 0) is None
    assert again.skipped == 2
    assert (copy / "table.md").exists() and not (copy / "sigma_min.png").exists()


@pytest.mark.slow
def test_the_aggregates_are_written_all_or_none(held, tmp_path, monkeypatch):
    import errno

    from bimanual import experiments
    from bimanual.errors import OutputError

    out, result = held
    setup = {"kind": "drilling", "planners": ["hold"], "instances": 2, "seed": 0}

    def full_disk(fig):
        def write(tmp):
            raise OSError(errno.ENOSPC, "No space left on device")

        return write

    monkeypatch.setattr(experiments, "_figure_writer", full_disk)
    with pytest.raises(OutputError, match="No space left on device"):
        experiments.write_aggregates(tmp_path, result.records, setup)
    assert list(tmp_path.iterdir()) == []
    monkeypatch.undo()
    files = experiments.write_aggregates(tmp_path, result.records, setup)
    assert {f.name for f in files} >= {"results.csv", "table.md", "planning.png"}
    assert (tmp_path / "experiment.json").exists()


_SPIN = """
import sys
sys.path.insert(0, sys.argv[2])
from bimanual.cli import main
from bimanual.planners import PLANNERS
PLANNERS["spin"] = "test_compare:spinning_planner"
sys.exit(main(["compare", "--kind", "drilling", "--instances", "1", "--planners", "spin",
               "--workers", "1", "--no-simulate", "--no-progress", "-o", sys.argv[1]]))
"""


def _start_spinning_comparison(tmp_path):
    """A comparison (in its own session) whose one worker spins; returns it and the
    worker's pid once the worker is in the planner."""
    import os
    import subprocess
    import sys
    import time

    from terminal import like_a_terminal

    marker = tmp_path / "worker.pid"
    env = {**os.environ, "BIMANUAL_TEST_MARKER": str(marker)}
    tests = str(Path(__file__).parent)
    proc = subprocess.Popen(
        [sys.executable, "-c", _SPIN, str(tmp_path / "out"), tests],
        env=env, stderr=subprocess.PIPE, start_new_session=True, preexec_fn=like_a_terminal,
    )  # fmt: skip
    for _ in range(1200):
        if marker.exists() and marker.read_text():
            return proc, int(marker.read_text())
        assert proc.poll() is None, proc.stderr.read().decode()
        time.sleep(0.1)
    raise AssertionError("the worker did not start")


def _gone(pid: int, within_s: float) -> bool:
    import time

    psutil = pytest.importorskip("psutil")
    deadline = time.monotonic() + within_s
    while True:
        try:
            if psutil.Process(pid).status() == psutil.STATUS_ZOMBIE:
                return True
        except psutil.NoSuchProcess:
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.1)


@pytest.mark.slow
def test_a_killed_comparison_leaves_no_worker_running(tmp_path):
    """SIGKILL of the comparison: its pool worker ends too (before: it kept a core busy)."""
    import os
    import signal

    proc, worker = _start_spinning_comparison(tmp_path)
    try:
        proc.kill()
        proc.wait(timeout=60)
        assert _gone(worker, within_s=30.0)  # generous: the worker looks twice a second
    finally:
        if not _gone(worker, within_s=0.0):
            os.kill(worker, signal.SIGKILL)
        proc.stderr.close()


@pytest.mark.slow
def test_ctrl_c_ends_a_comparison_and_its_workers(tmp_path):
    import os
    import signal

    proc, worker = _start_spinning_comparison(tmp_path)
    try:
        os.killpg(proc.pid, signal.SIGINT)  # as a terminal does: to every process
        assert proc.wait(timeout=60) == 130
        err = proc.stderr.read().decode()
        assert "bimanual: interrupted" in err and "Traceback" not in err, err
        assert _gone(worker, within_s=30.0)
        assert not any(p.is_file() for p in (tmp_path / "out").rglob("*"))
    finally:
        if not _gone(worker, within_s=0.0):
            os.kill(worker, signal.SIGKILL)
        if proc.poll() is None:
            proc.kill()
        proc.stderr.close()
