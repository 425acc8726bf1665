"""Comparison experiments: planners on seeded task instances, planned, simulated, measured.

:func:`run_comparison` runs every (planner, instance) pair of one task kind: instance i is
the task ``generate_task(kind, seed + i, **task_kwargs)``
(:func:`bimanual.core.tasks.generate_task`), planned by each planner
(:func:`bimanual.planners.get_planner`) with the seed ``seed + i`` (so every planner gets
the same task and seed), simulated (:func:`bimanual.simulate.SimulatePlan`, no replay)
and measured (:func:`bimanual.core.metrics.compute_metrics`). Runs go to a local process
pool (``workers`` processes, the ``spawn`` start method; ``workers=0`` runs them in this
process) or to a Dask cluster (``scheduler``: its address, or a ``dask.distributed``
``Client``; the workers need the package installed and, for planners that use it, the
performance map in their cache). Every random choice of a run comes from its seeds, so
the local pool, this process and Dask give identical results except for the measured
times (:data:`TIMING_KEYS`, :func:`deterministic_view`).

Folder layout (``out_dir``)::

    runs/<planner>/<iii>.json       one run (RUN_FORMAT), iii the instance, 3 digits
    runs/<planner>/<iii>.npz        its time series, simulated runs (TRACE_KEYS)
    runs/<planner>/<iii>.plan.json  its plan (bimanual simulate --plan replays it)
    experiment.json                 the set-up, the package versions
    results.csv                     one row per run: ids, status, every metric
    table.md                        mean +- std per planner after the paper's Table I
    sigma_min.png, path_lengths.png, execution_time.png, planning.png

The result files are written by this process as runs finish, each run's together
(:func:`bimanual.io.write_files`: all or none), its JSON last: an interrupted
comparison keeps what it finished, and running it again (same folder, same set-up) skips
every run whose JSON exists (failed ones too, unless ``retry_failed``). A folder that
holds runs of another set-up (kind, seeds, task parameters, planner options, simulated or
not) is refused, naming the file.

A run record (JSON; NaN and infinities as null)::

    {"format": "bimanual-run", "version": 1,
     "planner", "kind", "instance", "task_seed", "planner_seed", "simulate",
     "task_kwargs", "planner_kwargs", "scenario": {"file", "name"},
     "status": "ok" | "failed" | "error",   # failed: a BimanualError (no plan, a bad plan)
     "stage": "task" | "plan" | "check" | "simulate" | null,   # where it stopped
     "success": bool,       # planned, the plan checker accepts it and, when simulated,
                            # every simulation check passed
     "reason": str | null,  # why not
     "error": {"type", "message", "traceback"} | null,
     "task": {"operations", "duration_s"},
     "plan": {"valid", "problem_count", "problems" (the checker's, the first 10),
              "regrasps", "intermediate_configurations", "planning_time_s",
              "planning_wall_s", "segments", "planned_duration_s", "worst_utilisation",
              "min_singular_value.left", ".right", "min_joint_limit_distance_rad",
              "stats": {the planner's scalar stats}} | null,
     "metrics": {compute_metrics' keys} | null,   # null when not simulated
     "qp_failures": int | null, "wall_time_s": float}

Every plan is checked by :func:`bimanual.core.validate.validate_plan` (about 0.1 s).
``plan``'s sigma_min and joint-limit distance are taken over the plan's configurations
(and its joint paths, where a planner gives them), so a comparison without simulation
still compares the configurations the planners choose; ``planning_time_s`` is the
planner's own (``plan.stats``), else the wall time of the call.

The table (:func:`format_table`) averages the simulation metrics over the successful
runs, the plan's numbers over the planned runs, and counts the success rate over all
runs; beside it the ratios of each planner's means to the reference planner's (the
minimal-regrasp planner; the ablation for cutting) next to the same ratios of the
paper's numbers (:data:`PAPER`), since absolute numbers of another simulator and robot
set-up are not comparable. The plots use matplotlib's Agg canvas (no pyplot), so they
work headless and leave the caller's backend alone.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import importlib
import io
import json
import math
import multiprocessing
import platform
import time
import traceback
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import BimanualError
from .io import (
    atomic_write_text,
    check_output_folder,
    npz_writer,
    text_writer,
    write_files,
)
from .workers import init_worker, spawning, terminate_workers

RUN_FORMAT = "bimanual-run"
RUN_VERSION = 1

TABLE_I_PLANNERS = ("ours", "minimal-regrasp", "random", "greedy")
"""The planners of the paper's Table I, in its order."""

METRIC_COLUMNS = (
    "execution_time_s",
    "ee_path_length_m.left",
    "ee_path_length_m.right",
    "min_singular_value.left",
    "min_singular_value.right",
    "min_joint_limit_distance_rad",
    "regrasps",
    "intermediate_configurations",
    "planning_time_s",
    "max_board_deviation_m",
    "max_board_rotation_rad",
    "max_torque_utilisation",
    "max_grasp_load_utilisation",
    "max_tracking_error_m.left",
    "max_tracking_error_m.right",
    "qp_failed_ticks",
    "sim_time_s",
    "wall_time_s",
    "realtime_rate",
    "success",
    "reason",
)
"""The metrics of :func:`bimanual.core.metrics.compute_metrics`, in the order of the CSV
(keys it adds later follow these)."""

MAX_PROBLEMS = 10
"""Plan checker problems kept in a run record (all are counted)."""

PLAN_COLUMNS = (
    "valid",
    "problem_count",
    "regrasps",
    "intermediate_configurations",
    "planning_time_s",
    "planning_wall_s",
    "segments",
    "planned_duration_s",
    "worst_utilisation",
    "min_singular_value.left",
    "min_singular_value.right",
    "min_joint_limit_distance_rad",
)
"""The ``plan`` fields of a run record (CSV columns ``plan.<name>``)."""

TIMING_KEYS = frozenset(
    {"planning_time_s", "planning_wall_s", "wall_time_s", "realtime_rate", "map_build_s"}
)
"""Measured times, the only fields of a run record that depend on the machine and its
load (and every planner stat ending in ``_time_s``)."""

TRACE_KEYS = (
    "t",
    "sigma_min_left",
    "sigma_min_right",
    "grasp_state",
    "active_operation",
    "segment",
    "segment_start_s",
    "segment_end_s",
    "segment_kind",
    "execution_end_s",
)
"""The arrays of a run's ``.npz``: log times ``t`` (T,) [s], each arm's smallest singular
value of its 6x7 TCP Jacobian (T,), ``grasp_state`` (T, 2) [left holds, right holds],
``active_operation`` (T,) (-1: none), ``segment`` (T,), the timeline's segments (start,
end [s], kind) and the end of the last operation [s] (nan: none)."""


@dataclass(frozen=True)
class PaperReference:
    """The paper's numbers for one task kind.

    Attributes:
        source: where in the paper.
        reference: the planner the ratios are taken against.
        values: per planner, per metric (the keys of :data:`METRIC_COLUMNS`), the mean.
        std: the standard deviations the paper gives (same layout; may be empty).
        note: what the numbers are.
    """

    source: str
    reference: str
    values: Mapping[str, Mapping[str, float]]
    std: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    note: str = ""


def _table_i_row(t, ll, lr, sl, sr, d) -> dict[str, float]:
    return {
        "execution_time_s": t,
        "ee_path_length_m.left": ll,
        "ee_path_length_m.right": lr,
        "min_singular_value.left": sl,
        "min_singular_value.right": sr,
        "min_joint_limit_distance_rad": d,
    }


PAPER: dict[str, PaperReference] = {
    "combined": PaperReference(
        source="Table I (Task 3, combined cutting and drilling)",
        reference="minimal-regrasp",
        values={
            "ours": _table_i_row(723.675, 3.004, 1.636, 0.138, 0.123, 0.168),
            "minimal-regrasp": _table_i_row(815.772, 3.673, 2.161, 0.025, 0.076, 0.031),
            "random": _table_i_row(1500.287, 4.744, 5.448, 0.027, 0.076, 0.023),
            "greedy": _table_i_row(948.049, 3.408, 2.543, 0.079, 0.075, 0.048),
        },
        note="one value per planner, no spread given",
    ),
    "drilling": PaperReference(
        source="Sec. IV, ablation study 2 (Task 2, random drilling, 10 instances)",
        reference="minimal-regrasp",
        values={
            "ours": {
                "execution_time_s": 529.296,
                "ee_path_length_m.left": 1.888,
                "ee_path_length_m.right": 2.483,
                "intermediate_configurations": 3,
            },
            "minimal-regrasp": {
                "execution_time_s": 728.994,
                "ee_path_length_m.left": 2.789,
                "ee_path_length_m.right": 2.941,
                "intermediate_configurations": 5,
            },
        },
        std={
            "ours": {
                "execution_time_s": 128.974,
                "ee_path_length_m.left": 0.245,
                "ee_path_length_m.right": 0.233,
            },
            "minimal-regrasp": {
                "execution_time_s": 122.257,
                "ee_path_length_m.left": 0.845,
                "ee_path_length_m.right": 0.286,
            },
        },
        note="intermediates: the one instance of the paper's Fig. 6",
    ),
    "cutting": PaperReference(
        source="Sec. IV, ablation study 1 (Task 1, random cutting)",
        reference="ablation",
        values={
            "ours": {"min_joint_limit_distance_rad": 0.557},
            "ablation": {"min_joint_limit_distance_rad": 0.187},
        },
        note="the minimum gap to the joint limits over the execution, units as printed",
    ),
}
"""The paper's numbers per task kind (Table I and the text of Sec. IV)."""

TABLE_COLUMNS = (
    ("execution_time_s", "exec time [s]", "metrics"),
    ("ee_path_length_m.left", "EE path L [m]", "metrics"),
    ("ee_path_length_m.right", "EE path R [m]", "metrics"),
    ("min_singular_value.left", "min sigma L", "metrics"),
    ("min_singular_value.right", "min sigma R", "metrics"),
    ("min_joint_limit_distance_rad", "min dist to joint limit [rad]", "metrics"),
    ("regrasps", "regrasps", "plan"),
    ("intermediate_configurations", "intermediates", "plan"),
    ("planning_time_s", "planning time [s]", "plan"),
)
"""(key, heading, record section) of the table's columns, Table I's first."""

PLAN_TABLE_COLUMNS = (
    ("segments", "segments"),
    ("planned_duration_s", "planned duration [s]"),
    ("min_singular_value.left", "min sigma L"),
    ("min_singular_value.right", "min sigma R"),
    ("min_joint_limit_distance_rad", "min dist to joint limit [rad]"),
    ("worst_utilisation", "worst utilisation"),
)


class ExperimentError(BimanualError):
    """A comparison that cannot run as asked (unknown planner or kind, bad counts, an
    output folder of another set-up, an unreachable Dask scheduler)."""


# Runs -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunSpec:
    """One (planner, instance) run; everything a worker needs (picklable).

    Attributes:
        planner: the planner's name; target: its ``"module:function"``, resolved by the
            caller (so the worker runs what the caller's registry named).
        kind, instance, task_seed, task_kwargs: the task, ``generate_task(kind, task_seed,
            **dict(task_kwargs))``.
        planner_seed: the planner's seed.
        planner_kwargs: further keyword arguments of the planner, ``(name, value)`` pairs.
        simulate: simulate the plan.
        scenario_file, scenario_name: the workcell (None: the shipped file).
    """

    planner: str
    target: str
    kind: str
    instance: int
    task_seed: int
    planner_seed: int
    task_kwargs: tuple[tuple[str, Any], ...] = ()
    planner_kwargs: tuple[tuple[str, Any], ...] = ()
    simulate: bool = True
    scenario_file: str | None = None
    scenario_name: str = "Default"

    def header(self) -> dict:
        """The record fields that identify the run (what a resumed run must match)."""
        return {
            "format": RUN_FORMAT,
            "version": RUN_VERSION,
            "planner": self.planner,
            "kind": self.kind,
            "instance": self.instance,
            "task_seed": self.task_seed,
            "planner_seed": self.planner_seed,
            "simulate": self.simulate,
            "task_kwargs": jsonable(dict(self.task_kwargs)),
            "planner_kwargs": jsonable(dict(self.planner_kwargs)),
            "scenario": {"file": self.scenario_file, "name": self.scenario_name},
        }


@dataclass
class RunOutput:
    """What a worker returns: the record, the time series (or None), the plan JSON."""

    record: dict
    trace: dict[str, np.ndarray] | None = None
    plan_json: str | None = None


def jsonable(value):
    """``value`` as plain JSON types: NaN and infinities become None, numpy values Python
    ones, tuples lists, dataclasses their ``to_json()`` or fields; anything else its repr."""
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if hasattr(value, "to_json"):
        return jsonable(value.to_json())
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return jsonable(dataclasses.asdict(value))
    return repr(value)


def _import_target(target: str):
    module, func = target.split(":")
    return getattr(importlib.import_module(module), func)


def _plan_summary(plan, planning_wall_s: float) -> dict:
    """The plan's numbers (module docstring, ``plan``)."""
    from .core import kinematics

    configs = [plan.initial, *plan.segments]
    q = {a: [np.asarray(c.q[a], dtype=float).reshape(1, 7) for c in configs] for a in plan.X_WBase}
    for s in plan.segments:
        if s.path is not None:
            for a in q:
                q[a].append(np.asarray(s.path[f"q_{a}"], dtype=float).reshape(-1, 7))
    q = {a: np.concatenate(v) for a, v in q.items()}
    stats = plan.stats or {}
    planning = stats.get("planning_time_s")
    scalar_stats = {
        k: v
        for k, v in stats.items()
        if isinstance(v, bool | int | float | np.integer | np.floating)
    }
    out = {
        "regrasps": int(plan.regrasps()),
        "intermediate_configurations": int(plan.intermediates()),
        "planning_time_s": float(planning) if planning is not None else planning_wall_s,
        "planning_wall_s": planning_wall_s,
        "segments": len(plan.segments),
        "planned_duration_s": float(sum(s.duration_s for s in plan.segments)),
        "worst_utilisation": float(plan.worst_utilisation()),
    }
    for a in ("left", "right"):
        out[f"min_singular_value.{a}"] = float(np.min(kinematics.min_singular_value(q[a])))
    out["min_joint_limit_distance_rad"] = float(
        np.min(kinematics.joint_limit_distance(np.concatenate([q["left"], q["right"]])))
    )
    out["stats"] = scalar_stats
    return out


def trace_from_log(log: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The time series of :data:`TRACE_KEYS` from a simulation log (``SimulationResult.log``
    or :func:`bimanual.simulate.LoadLog`)."""
    from .core import kinematics

    return {
        "t": np.asarray(log["t"], dtype=float),
        "sigma_min_left": kinematics.min_singular_value(np.asarray(log["q_left"], dtype=float)),
        "sigma_min_right": kinematics.min_singular_value(np.asarray(log["q_right"], dtype=float)),
        "grasp_state": np.asarray(log["grasp_state"], dtype=float).reshape(-1, 2),
        "active_operation": np.round(np.asarray(log["active_operation"])).astype(int),
        "segment": np.round(np.asarray(log["segment"])).astype(int),
        "segment_start_s": np.asarray(log["segment_start_s"], dtype=float),
        "segment_end_s": np.asarray(log["segment_end_s"], dtype=float),
        "segment_kind": np.asarray(log["segment_kind"]).astype(str),
        "execution_end_s": np.asarray(log["execution_end_s"], dtype=float),
    }


def run_one(spec: RunSpec) -> RunOutput:
    """Generates, plans, simulates and measures one run (module docstring). Never raises
    for the run's own failures: a planner or simulation that raises is recorded with its
    error (``status`` "failed" for a :class:`~bimanual.errors.BimanualError`, else
    "error" with the traceback)."""
    start = time.perf_counter()
    record = spec.header()
    record.update(
        status="ok", stage=None, success=False, reason=None, error=None, task=None,
        plan=None, metrics=None, qp_failures=None,
    )  # fmt: skip
    trace = plan_json = None
    stage = "task"
    try:
        from .core.tasks import generate_task
        from .scenario import load_scenario

        scenario = load_scenario(spec.scenario_file, spec.scenario_name)
        task = generate_task(spec.kind, spec.task_seed, **dict(spec.task_kwargs))
        record["task"] = {"operations": len(task), "duration_s": float(task.total_duration_s)}
        stage = "plan"
        planner = _import_target(spec.target)
        t0 = time.perf_counter()
        plan = planner(task, scenario, seed=spec.planner_seed, **dict(spec.planner_kwargs))
        planning_wall = time.perf_counter() - t0
        plan.scenario = {"file": spec.scenario_file, "name": spec.scenario_name}
        record["plan"] = _plan_summary(plan, planning_wall)
        plan_json = plan.dumps()
        stage = "check"
        from .core.validate import validate_plan

        report = validate_plan(plan, scenario)
        record["plan"]["valid"] = bool(report.ok)
        record["plan"]["problems"] = [str(p) for p in report.problems[:MAX_PROBLEMS]]
        record["plan"]["problem_count"] = len(report.problems)
        problems = (
            None
            if report.ok
            else f"the plan checker found {len(report.problems)} problem(s), the first: "
            f"{report.problems[0]}"
        )
        if spec.simulate:
            stage = "simulate"
            from .simulate import SimulatePlan

            result = SimulatePlan(plan, scenario, progress=False)
            record["metrics"] = dict(result.metrics)
            record["qp_failures"] = len(result.qp_failures)
            trace = trace_from_log(result.log)
            reasons = [r for r in (problems, result.metrics["reason"]) if r]
        else:
            reasons = [problems] if problems else []
        record["success"] = not reasons
        record["reason"] = "; ".join(reasons) if reasons else None
    except Exception as e:  # recorded, not raised: the comparison goes on
        record["status"] = "failed" if isinstance(e, BimanualError) else "error"
        record["stage"] = stage
        record["success"] = False
        record["reason"] = f"{stage}: {type(e).__name__}: {e}"
        record["error"] = {
            "type": type(e).__name__,
            "message": str(e),
            "traceback": traceback.format_exc(),
        }
    record["wall_time_s"] = time.perf_counter() - start
    return RunOutput(jsonable(record), trace, plan_json)


def deterministic_view(record: Mapping) -> dict:
    """``record`` without its measured times (:data:`TIMING_KEYS`, stats ending in
    ``_time_s``) and tracebacks: what must be identical wherever the run ran."""

    def strip(d):
        if isinstance(d, Mapping):
            return {
                k: strip(v)
                for k, v in d.items()
                if k not in TIMING_KEYS
                and not (k.endswith("_time_s") and k not in ("execution_time_s", "sim_time_s"))
                and k != "traceback"
            }
        if isinstance(d, list):
            return [strip(v) for v in d]
        return d

    return strip(dict(record))


# Files --------------------------------------------------------------------------------------


def run_path(out_dir: str | Path, planner: str, instance: int, suffix: str = ".json") -> Path:
    """``out_dir/runs/<planner>/<iii><suffix>``."""
    return Path(out_dir) / "runs" / planner / f"{instance:03d}{suffix}"


def load_record(path: str | Path) -> dict | None:
    """A run record, or None when the file is missing or not a run record."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("format") != RUN_FORMAT:
        return None
    return data


def load_trace(out_dir: str | Path, planner: str, instance: int) -> dict[str, np.ndarray] | None:
    """A run's time series (:data:`TRACE_KEYS`), or None when it has none or its file is
    damaged (truncated, not an archive, arrays missing; a warning says so)."""
    path = run_path(out_dir, planner, instance, ".npz")
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            trace = {k: data[k] for k in data.files}
    except Exception as e:  # a damaged archive raises from zipfile, zlib or numpy
        message = f"{path}: damaged time series left out ({type(e).__name__}: {e})"
        warnings.warn(message, stacklevel=2)
        return None
    missing = [k for k in TRACE_KEYS if k not in trace]
    if missing:
        warnings.warn(f"{path}: time series without {missing} left out", stacklevel=2)
        return None
    return trace


def _save_output(out_dir: Path, spec: RunSpec, out: RunOutput) -> None:
    """A run's files, all or none (:func:`bimanual.io.write_files`), its JSON last."""
    files = []
    if out.trace is not None:
        path = run_path(out_dir, spec.planner, spec.instance, ".npz")
        files.append((path, npz_writer(out.trace)))
    if out.plan_json is not None:
        path = run_path(out_dir, spec.planner, spec.instance, ".plan.json")
        files.append((path, text_writer(out.plan_json)))
    record = json.dumps(jsonable(out.record), indent=1) + "\n"
    files.append((run_path(out_dir, spec.planner, spec.instance), text_writer(record)))
    write_files(files)


# The comparison -----------------------------------------------------------------------------


@dataclass
class ComparisonResult:
    """What :func:`run_comparison` did.

    Attributes:
        out_dir: the folder.
        records: the run records, planner by planner (in the order asked), instance by
            instance; finished runs only.
        ran: runs done now; skipped: runs found finished in the folder.
        missing: (planner, instance) of runs that did not finish (a worker died);
            running the comparison again does them.
        files: the aggregate files written (results.csv, table.md, plots).
        table: the table's Markdown.
    """

    out_dir: Path
    records: list[dict]
    ran: int
    skipped: int
    missing: list[tuple[str, int]]
    files: list[Path]
    table: str

    @property
    def complete(self) -> bool:
        return not self.missing


def _check_counts(instances, seed, workers) -> None:
    for name, value, low in (
        ("instances", instances, 1),
        ("seed", seed, 0),
        ("workers", workers, 0),
    ):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
            raise ExperimentError(f"{name} must be an integer >= {low}, got {value!r}")


def _resolve_planners(planners: Sequence[str]) -> dict[str, str]:
    from .planners import PLANNERS, get_planner

    names = list(planners)
    if not names:
        raise ExperimentError("no planner given")
    seen = set()
    for name in names:
        if name in seen:
            raise ExperimentError(f"planner {name!r} is given twice")
        seen.add(name)
        if name not in PLANNERS:
            raise ExperimentError(
                f"unknown planner {name!r}; registered planners: {', '.join(PLANNERS)}"
            )
        try:
            get_planner(name)
        except (ImportError, AttributeError) as e:
            raise ExperimentError(f"planner {name!r} cannot be loaded: {e}") from None
    return {name: PLANNERS[name] for name in names}


def make_specs(
    kind: str,
    instances: int,
    seed: int,
    planners: Mapping[str, str],
    *,
    simulate: bool = True,
    task_kwargs: Mapping | None = None,
    planner_kwargs: Mapping[str, Mapping] | None = None,
    scenario_file: str | Path | None = None,
    scenario_name: str = "Default",
) -> list[RunSpec]:
    """The runs of a comparison, planner by planner, instance by instance (``planners``:
    name -> ``"module:function"``)."""
    task_kw = tuple(sorted((task_kwargs or {}).items()))
    planner_kwargs = planner_kwargs or {}
    return [
        RunSpec(
            planner=name,
            target=target,
            kind=kind,
            instance=i,
            task_seed=seed + i,
            planner_seed=seed + i,
            task_kwargs=task_kw,
            planner_kwargs=tuple(sorted(planner_kwargs.get(name, {}).items())),
            simulate=bool(simulate),
            scenario_file=None if scenario_file is None else str(scenario_file),
            scenario_name=scenario_name,
        )
        for name, target in planners.items()
        for i in range(instances)
    ]


def _existing(out_dir: Path, spec: RunSpec, retry_failed: bool) -> dict | None:
    """The finished record of ``spec`` in ``out_dir`` (None: to run).

    Raises:
        ExperimentError: the file holds a run of another set-up.
    """
    path = run_path(out_dir, spec.planner, spec.instance)
    record = load_record(path)
    if record is None:
        return None
    header = spec.header()
    diff = [k for k in header if k not in ("format",) and record.get(k) != header[k]]
    if diff:
        k = diff[0]
        raise ExperimentError(
            f"{path} is a run of another set-up ({k} = {record.get(k)!r}, asked "
            f"{header[k]!r}); give another output folder"
        )
    if retry_failed and record.get("status") != "ok":
        return None
    return record


def _execute(specs, workers, scheduler, out_dir, bar, timeout_s) -> tuple[dict, list]:
    """Runs ``specs``, saving each output as it arrives; (spec -> record, missing)."""
    done: dict[RunSpec, dict] = {}

    def finish(spec: RunSpec, out: RunOutput) -> None:
        _save_output(out_dir, spec, out)
        done[spec] = out.record
        bar.set_postfix_str(f"{spec.planner} #{spec.instance}: {out.record['status']}")
        bar.update(1)

    if not specs:
        return done, []
    if scheduler is not None:
        return done, _execute_dask(specs, scheduler, finish, timeout_s)
    if workers == 0:
        for spec in specs:
            finish(spec, run_one(spec))
        return done, []
    missing = []
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(
        max_workers=workers, mp_context=context, initializer=init_worker
    ) as pool:
        with spawning():  # the workers start with the first submissions
            futures = {pool.submit(run_one, spec): spec for spec in specs}
        try:
            for future in as_completed(futures):
                spec = futures[future]
                try:
                    out = future.result()
                except BrokenProcessPool:
                    missing.append(spec)
                    continue
                finish(spec, out)
        except BaseException:  # Ctrl-C, or a result that cannot be saved
            terminate_workers(pool)  # first: shutdown forgets the processes
            pool.shutdown(wait=False, cancel_futures=True)
            raise
    return done, missing


def _execute_dask(specs, scheduler, finish, timeout_s: float) -> list:
    try:
        from dask.distributed import Client
        from dask.distributed import as_completed as dask_completed
    except ImportError:
        raise ExperimentError(
            "a Dask scheduler needs dask.distributed: pip install 'dask[distributed]>=2024.8'"
        ) from None
    own = not isinstance(scheduler, Client)
    if own:
        try:
            client = Client(scheduler, timeout=timeout_s)
        except (OSError, TimeoutError, ValueError) as e:
            raise ExperimentError(
                f"cannot connect to the Dask scheduler {scheduler!r}: {e}"
            ) from None
    else:
        client = scheduler
    missing = []
    try:
        futures = {}
        for spec in specs:
            futures[client.submit(run_one, spec, pure=False)] = spec
        for future in dask_completed(list(futures)):
            spec = futures[future]
            try:
                out = future.result()
            except Exception:  # a worker died (KilledWorker) or the cluster went away
                missing.append(spec)
                continue
            finish(spec, out)
    finally:
        if own:
            client.close()
    return missing


def run_comparison(
    kind: str,
    instances: int,
    seed: int = 0,
    planners: Sequence[str] = TABLE_I_PLANNERS,
    workers: int = 1,
    out_dir: str | Path = "out/compare",
    scheduler=None,
    simulate: bool = True,
    progress: bool = True,
    *,
    task_kwargs: Mapping | None = None,
    planner_kwargs: Mapping[str, Mapping] | None = None,
    retry_failed: bool = False,
    scenario_file: str | Path | None = None,
    scenario_name: str = "Default",
    plots: bool = True,
    connect_timeout_s: float = 10.0,
) -> ComparisonResult:
    """Runs (or resumes) a comparison and writes its results (module docstring).

    Args:
        kind: the task kind (``cutting``, ``drilling``, ``combined``).
        instances: task instances, i = 0 .. instances - 1 (task and planner seed seed + i).
        seed: the first instance's seed (>= 0).
        planners: planner names (:data:`bimanual.planners.PLANNERS`).
        workers: processes of the local pool (0: run in this process).
        out_dir: the experiment folder.
        scheduler: a Dask scheduler address (or a ``dask.distributed.Client``) to run on
            instead of the local pool.
        simulate: simulate each plan (else plan only).
        progress: show a progress bar over the runs (tqdm).
        task_kwargs: parameters of the task generator (e.g. ``{"n_holes": 2}``).
        planner_kwargs: per planner name, further keyword arguments of its call (e.g.
            ``{"ours": {"params": PlannerParams(...)}}``; picklable).
        retry_failed: run again the runs recorded as failed.
        scenario_file, scenario_name: the workcell.
        plots: write the plots.
        connect_timeout_s: how long to try to reach the Dask scheduler [s].

    Raises:
        ExperimentError, TaskError, ScenarioError: bad input (before anything is written):
            an unknown kind or planner, a bad count, bad task parameters, a folder of
            another set-up, an unreachable scheduler.
    """
    from tqdm import tqdm

    from .core.tasks import TASK_KINDS, generate_task
    from .scenario import load_scenario

    if kind not in TASK_KINDS:
        raise ExperimentError(
            f"unknown task kind {kind!r}; expected one of {', '.join(TASK_KINDS)}"
        )
    _check_counts(instances, seed, workers)
    out_dir = check_output_folder(out_dir, "experiment folder")
    resolved = _resolve_planners(planners)
    unknown = set(planner_kwargs or {}) - set(resolved)
    if unknown:
        raise ExperimentError(f"planner_kwargs for planners not compared: {sorted(unknown)}")
    generate_task(kind, seed, **dict(task_kwargs or {}))  # bad parameters fail here
    load_scenario(scenario_file, scenario_name)
    specs = make_specs(
        kind, instances, seed, resolved, simulate=simulate, task_kwargs=task_kwargs,
        planner_kwargs=planner_kwargs, scenario_file=scenario_file, scenario_name=scenario_name,
    )  # fmt: skip
    existing = {spec: _existing(out_dir, spec, retry_failed) for spec in specs}
    todo = [s for s in specs if existing[s] is None]
    # Instances interleaved across planners: an interrupted comparison has every
    # planner's first instances.
    todo.sort(key=lambda s: (s.instance, list(resolved).index(s.planner)))
    setup = {
        "kind": kind,
        "instances": instances,
        "seed": seed,
        "planners": list(resolved),
        "simulate": bool(simulate),
        "task_kwargs": jsonable(dict(task_kwargs or {})),
        "planner_kwargs": jsonable({k: dict(v) for k, v in (planner_kwargs or {}).items()}),
        "scenario": {"file": None if scenario_file is None else str(scenario_file),
                     "name": scenario_name},
    }  # fmt: skip
    skipped = len(specs) - len(todo)
    with tqdm(
        total=len(specs), initial=skipped, unit="run", desc=f"compare {kind}",
        disable=not progress,
    ) as bar:  # fmt: skip
        done, missing = _execute(todo, workers, scheduler, out_dir, bar, connect_timeout_s)
    records = [existing[s] if existing[s] is not None else done.get(s) for s in specs]
    records = [r for r in records if r is not None]
    files = write_aggregates(out_dir, records, setup, plots=plots)
    return ComparisonResult(
        out_dir=out_dir,
        records=records,
        ran=len(done),
        skipped=skipped,
        missing=[(s.planner, s.instance) for s in missing],
        files=files,
        table=Path(out_dir / "table.md").read_text(encoding="utf-8"),
    )


# Aggregates ---------------------------------------------------------------------------------


def _number(value) -> float:
    if value is None or isinstance(value, str):
        return float("nan")
    return float(value)


def write_aggregates(
    out_dir: str | Path, records: Sequence[Mapping], setup: Mapping, plots: bool = True
) -> list[Path]:
    """Writes ``experiment.json``, ``results.csv``, ``table.md`` and (``plots``) the plots
    of ``records`` into ``out_dir``, all or none (:func:`bimanual.io.write_files`);
    returns the paths (experiment.json not listed)."""
    out_dir = Path(out_dir)
    planners = list(setup["planners"])
    meta = dict(setup)
    meta["runs"] = len(records)
    meta["versions"] = _versions()
    table = format_table(records, setup["kind"], planners, setup)
    items = [
        (out_dir / "experiment.json", text_writer(json.dumps(jsonable(meta), indent=1) + "\n")),
        (out_dir / "results.csv", text_writer(results_csv_text(records))),
        (out_dir / "table.md", text_writer(table)),
    ]
    if plots:
        items += plot_files(out_dir, records, planners)
    return write_files(items)[1:]


def _versions() -> dict:
    from . import __version__

    out = {"bimanual": __version__, "python": platform.python_version()}
    try:
        from importlib.metadata import version

        out["drake"] = version("drake")
    except Exception:  # not installed from a wheel
        out["drake"] = None
    return out


def csv_columns(records: Iterable[Mapping]) -> list[str]:
    """The columns of ``results.csv`` for ``records``."""
    records = list(records)
    metric_keys = list(METRIC_COLUMNS)
    for r in records:
        for k in r.get("metrics") or {}:
            if k not in metric_keys:
                metric_keys.append(k)
    return [
        "planner", "kind", "instance", "task_seed", "planner_seed", "simulate", "status",
        "stage", "success", "reason", "task_operations", "task_duration_s",
        *metric_keys,
        *(f"plan.{k}" for k in PLAN_COLUMNS),
        "qp_failures", "run_wall_time_s", "error",
    ]  # fmt: skip


def csv_row(record: Mapping) -> dict:
    """One run as a CSV row (:func:`csv_columns`; missing values empty)."""
    row = {k: record.get(k) for k in ("planner", "kind", "instance", "task_seed")}
    row.update(
        planner_seed=record.get("planner_seed"),
        simulate=record.get("simulate"),
        status=record.get("status"),
        stage=record.get("stage"),
        success=record.get("success"),
        reason=record.get("reason"),
        task_operations=(record.get("task") or {}).get("operations"),
        task_duration_s=(record.get("task") or {}).get("duration_s"),
        qp_failures=record.get("qp_failures"),
        run_wall_time_s=record.get("wall_time_s"),
        error=None if record.get("error") is None else record["error"].get("message"),
    )
    for k, v in (record.get("metrics") or {}).items():
        row[k] = v
    for k in PLAN_COLUMNS:
        row[f"plan.{k}"] = (record.get("plan") or {}).get(k)
    return row


def write_results_csv(records: Sequence[Mapping], path: str | Path) -> Path:
    """Writes ``results.csv`` (:func:`results_csv_text`) atomically."""
    return atomic_write_text(path, results_csv_text(records))


def results_csv_text(records: Sequence[Mapping]) -> str:
    """``results.csv``: one row per run, every metric a column (empty: none)."""
    columns = csv_columns(records)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    for r in records:
        row = csv_row(r)
        writer.writerow({k: "" if row.get(k) is None else row.get(k) for k in columns})
    return buf.getvalue()


def _values(records, planner: str, key: str, section: str) -> np.ndarray:
    """``key`` of ``section`` over the planner's runs that count for it: successful runs
    for the simulation metrics, planned runs for the plan's."""
    out = []
    for r in records:
        if r.get("planner") != planner:
            continue
        if section == "metrics":
            if not r.get("success") or not r.get("metrics"):
                continue
            out.append(_number(r["metrics"].get(key)))
        else:
            if not r.get("plan"):
                continue
            out.append(_number(r["plan"].get(key)))
    v = np.array(out, dtype=float)
    return v[np.isfinite(v)]


def _decimals(x: float) -> int:
    """Three decimals (as the paper's table), or three significant digits below 0.01."""
    if not math.isfinite(x) or abs(x) >= 0.01 or x == 0:
        return 3
    return min(6, 2 - int(math.floor(math.log10(abs(x)))))


def _fmt(x: float, decimals: int | None = None) -> str:
    if x is None or not math.isfinite(x):
        return "-"
    if isinstance(x, int):
        return str(x)
    return f"{x:.{_decimals(x) if decimals is None else decimals}f}"


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" + ("" if n == 1 else "s")


def mean_std(values: np.ndarray) -> tuple[float, float]:
    """Mean and sample standard deviation (ddof 1; 0 for one value; nan for none)."""
    if len(values) == 0:
        return float("nan"), float("nan")
    return float(np.mean(values)), float(np.std(values, ddof=1)) if len(values) > 1 else 0.0


def _cell(values: np.ndarray) -> str:
    if len(values) == 0:
        return "-"
    m, s = mean_std(values)
    d = _decimals(m)
    return f"{_fmt(m, d)} +- {_fmt(s, d)}"


def summary_statistics(records: Sequence[Mapping], planners: Sequence[str]) -> dict:
    """Per planner: runs, planned, successes and, per table column, (mean, std, n)."""
    out = {}
    for p in planners:
        mine = [r for r in records if r.get("planner") == p]
        stats = {
            "runs": len(mine),
            "planned": sum(1 for r in mine if r.get("plan")),
            "successes": sum(1 for r in mine if r.get("success")),
        }
        for key, _, section in TABLE_COLUMNS:
            v = _values(records, p, key, section)
            stats[key] = (*mean_std(v), len(v))
        for key, _ in PLAN_TABLE_COLUMNS:
            v = _values(records, p, key, "plan")
            stats[f"plan.{key}"] = (*mean_std(v), len(v))
        out[p] = stats
    return out


def _md_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def format_table(
    records: Sequence[Mapping], kind: str, planners: Sequence[str], setup: Mapping | None = None
) -> str:
    """The Markdown of ``table.md`` (module docstring)."""
    setup = setup or {}
    stats = summary_statistics(records, planners)
    simulated = bool(setup.get("simulate", any(r.get("simulate") for r in records)))
    seeds = sorted({r.get("task_seed") for r in records if r.get("task_seed") is not None})
    lines = [
        f"# Comparison: {kind}",
        "",
        f"{_count(len(records), 'run')}: planners {', '.join(planners)}; "
        f"{_count(setup.get('instances', len(seeds)), 'instance')} (task seeds "
        f"{seeds[0] if seeds else '-'}..{seeds[-1] if seeds else '-'}); "
        + ("simulated." if simulated else "planned only (not simulated)."),
        "",
        "Mean +- standard deviation. Simulation metrics over the successful runs "
        "(n in brackets), the plan's numbers (regrasps, intermediates, planning time) over "
        "the planned runs; success over all runs"
        + ("" if simulated else " (planned: a plan was found)")
        + ".",
        "",
    ]
    header = ["planner", "success"] + [h for _, h, _ in TABLE_COLUMNS]
    rows = []
    for p in planners:
        s = stats[p]
        ok = s["successes"]
        rate = f"{ok}/{s['runs']}" + (f" ({100 * ok / s['runs']:.0f}%)" if s["runs"] else "")
        row = [p, rate]
        for key, _, section in TABLE_COLUMNS:
            v = _values(records, p, key, section)
            cell = _cell(v)
            if section == "metrics" and len(v):
                cell += f" ({len(v)})"
            row.append(cell)
        rows.append(row)
    lines += _md_table(header, rows)

    paper = PAPER.get(kind)
    lines += ["", "## Ratios to the reference planner, here and in the paper", ""]
    if paper is None:
        lines.append("The paper gives no numbers for this task kind.")
    else:
        ref = paper.reference
        keys = [k for k, _, _ in TABLE_COLUMNS if any(k in v for v in paper.values.values())]
        lines.append(
            f"Each planner's mean divided by {ref}'s; the paper's ratio from "
            f"{paper.source} in square brackets"
            + (f" ({paper.note})" if paper.note else "")
            + ". Absolute numbers of another simulator and set-up are not comparable, "
            "ratios are."
        )
        lines.append("")
        heading = {k: h for k, h, _ in TABLE_COLUMNS}
        section = {k: s for k, _, s in TABLE_COLUMNS}
        if ref not in planners:
            lines.append(f"No ratios: the reference planner {ref} is not in this comparison.")
        rows = []
        for p in planners if ref in planners else []:
            row = [p]
            for k in keys:
                ours = _values(records, p, k, section[k])
                base = _values(records, ref, k, section[k])
                here = (
                    _fmt(float(np.mean(ours)) / float(np.mean(base)))
                    if len(ours) and len(base) and np.mean(base) != 0
                    else "-"
                )
                pv, pr = paper.values.get(p, {}).get(k), paper.values.get(ref, {}).get(k)
                there = _fmt(pv / pr) if pv is not None and pr else "-"
                row.append(f"{here} [{there}]")
            rows.append(row)
        if rows:
            lines += _md_table(["planner"] + [heading[k] for k in keys], rows)
        lines += ["", f"The paper's numbers ({paper.source}):", ""]
        rows = []
        for p, values in paper.values.items():
            row = [p]
            for k in keys:
                v = values.get(k)
                sd = paper.std.get(p, {}).get(k)
                d = None if v is None else _decimals(v)
                row.append("-" if v is None else _fmt(v, d) + (f" +- {_fmt(sd, d)}" if sd else ""))
            rows.append(row)
        lines += _md_table(["planner"] + [heading[k] for k in keys], rows)

    lines += [
        "",
        "## The plans",
        "",
        "Over the planned runs: sigma_min and the joint-limit distance at the plan's "
        "configurations (and joint paths), the planner's duration estimate.",
        "",
    ]
    rows = []
    for p in planners:
        s = stats[p]
        row = [p, f"{s['planned']}/{s['runs']}"]
        row += [_cell(_values(records, p, k, "plan")) for k, _ in PLAN_TABLE_COLUMNS]
        rows.append(row)
    lines += _md_table(["planner", "planned"] + [h for _, h in PLAN_TABLE_COLUMNS], rows)
    failures = [r for r in records if not r.get("success")]
    if failures:
        lines += ["", "## Runs that did not succeed", ""]
        for r in failures:
            reason = (r.get("reason") or "").replace("\n", " ")
            status = r.get("status")
            what = "a check failed" if status == "ok" else f"{status}, {r.get('stage')}"
            lines.append(f"- {r.get('planner')} #{r.get('instance')} ({what}): {reason}")
    return "\n".join(lines) + "\n"


# Plots --------------------------------------------------------------------------------------


def _figure(*args, **kwargs):
    from matplotlib.figure import Figure

    return Figure(*args, **kwargs)


def _figure_writer(fig):
    return lambda tmp: fig.savefig(tmp, format="png", dpi=110)


def _spans(t: np.ndarray, mask: np.ndarray) -> list[tuple[float, float]]:
    """Time intervals where ``mask`` holds (sample-and-hold to the next sample)."""
    out = []
    if len(t) == 0:
        return out
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    t_end = np.append(t[1:], t[-1])
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        out.append((float(t[a]), float(t_end[b - 1])))
    return out


def plot_sigma_min(traces: Mapping[str, Mapping[str, np.ndarray]], title: str = ""):
    """Paper Fig. 5: each arm's sigma_min over time, one panel per planner; shaded where
    one arm alone holds the board (and neither), operation windows marked below.

    Args:
        traces: per planner, a run's time series (:data:`TRACE_KEYS`).
    """
    n = max(1, len(traces))
    fig = _figure(figsize=(10, 2.4 * n + 0.6))
    axes = fig.subplots(n, 1, squeeze=False, sharey=True)[:, 0]
    for ax, (name, tr) in zip(axes, traces.items(), strict=False):
        t = np.asarray(tr["t"], dtype=float)
        g = np.asarray(tr["grasp_state"]) > 0.5
        for mask, color, label in (
            (g[:, 0] & ~g[:, 1], "tab:blue", "left holds alone"),
            (g[:, 1] & ~g[:, 0], "tab:orange", "right holds alone"),
            (~g[:, 0] & ~g[:, 1], "tab:red", "nobody holds"),
        ):
            for i, (a, b) in enumerate(_spans(t, mask)):
                ax.axvspan(a, b, color=color, alpha=0.15, lw=0, label=label if i == 0 else None)
        ax.plot(t, tr["sigma_min_left"], color="tab:blue", lw=1.2, label="sigma_min left")
        ax.plot(t, tr["sigma_min_right"], color="tab:orange", lw=1.2, label="sigma_min right")
        active = np.asarray(tr["active_operation"]) >= 0
        for i, (a, b) in enumerate(_spans(t, active)):
            ax.axvspan(a, b, ymin=0.0, ymax=0.04, color="k", alpha=0.6, lw=0,
                       label="operation" if i == 0 else None)  # fmt: skip
        ax.set_ylabel("sigma_min")
        ax.set_title(name, fontsize=10, loc="left")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    axes[0].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def _box(ax, data: Mapping[str, np.ndarray], ylabel: str, title: str) -> None:
    names = list(data)
    values = [np.asarray(data[n], dtype=float) for n in names]
    positions = np.arange(1, len(names) + 1)
    nonempty = [i for i, v in enumerate(values) if len(v)]
    if nonempty:
        ax.boxplot([values[i] for i in nonempty], positions=positions[nonempty], widths=0.5)
    for i, v in enumerate(values):
        ax.plot(np.full(len(v), positions[i]), v, "o", ms=3, alpha=0.6, color="tab:gray")
        if not len(v):
            ax.text(positions[i], 0.5, "no data", transform=ax.get_xaxis_transform(),
                    ha="center", fontsize=8, color="tab:gray")  # fmt: skip
    ax.set_xticks(positions)
    ax.set_xticklabels(names, rotation=20)
    ax.set_xlim(0.5, len(names) + 0.5)
    ax.set(ylabel=ylabel, title=title)
    ax.grid(alpha=0.3, axis="y")


def plot_path_lengths(records: Sequence[Mapping], planners: Sequence[str]):
    """End-effector path lengths per planner (successful runs), one panel per arm."""
    fig = _figure(figsize=(4 + 1.2 * len(planners), 3.6))
    axes = fig.subplots(1, 2, sharey=True)
    for ax, arm in zip(axes, ("left", "right"), strict=True):
        key = f"ee_path_length_m.{arm}"
        _box(ax, {p: _values(records, p, key, "metrics") for p in planners},
             "EE path length [m]", f"{arm} arm")  # fmt: skip
    fig.tight_layout()
    return fig


def plot_execution_times(records: Sequence[Mapping], planners: Sequence[str]):
    """Execution time per planner (successful runs)."""
    fig = _figure(figsize=(2.5 + 1.0 * len(planners), 3.6))
    ax = fig.subplots()
    _box(ax, {p: _values(records, p, "execution_time_s", "metrics") for p in planners},
         "execution time [s]", "execution time")  # fmt: skip
    fig.tight_layout()
    return fig


def plot_planning(records: Sequence[Mapping], planners: Sequence[str]):
    """Planning time, regrasps and intermediates per planner (planned runs)."""
    fig = _figure(figsize=(4 + 1.8 * len(planners), 3.6))
    axes = fig.subplots(1, 3)
    _box(axes[0], {p: _values(records, p, "planning_time_s", "plan") for p in planners},
         "planning time [s]", "planning time")  # fmt: skip
    for ax, key, label in (
        (axes[1], "regrasps", "regrasps"),
        (axes[2], "intermediate_configurations", "intermediates"),
    ):
        _box(ax, {p: _values(records, p, key, "plan") for p in planners}, label, label)
    fig.tight_layout()
    return fig


def write_plots(
    out_dir: str | Path,
    records: Sequence[Mapping],
    planners: Sequence[str],
    trace_instance: int | None = None,
) -> list[Path]:
    """Writes the plots of ``records`` into ``out_dir`` (:func:`plot_files`), all or none.
    Returns the paths written."""
    return write_files(plot_files(out_dir, records, planners, trace_instance))


def plot_files(
    out_dir: str | Path,
    records: Sequence[Mapping],
    planners: Sequence[str],
    trace_instance: int | None = None,
) -> list[tuple[Path, Callable[[Path], None]]]:
    """The plots of ``records`` as ``(path, write)`` pairs for
    :func:`bimanual.io.write_files`: ``planning.png`` always; ``sigma_min.png`` (one
    instance: ``trace_instance``, else the first that every planner with a time series
    has), ``path_lengths.png`` and ``execution_time.png`` when runs were simulated."""
    out_dir = Path(out_dir)
    files = [(out_dir / "planning.png", _figure_writer(plot_planning(records, planners)))]
    simulated = [r for r in records if r.get("metrics")]
    if not simulated:
        return files
    files.append(
        (out_dir / "path_lengths.png", _figure_writer(plot_path_lengths(records, planners)))
    )
    files.append(
        (out_dir / "execution_time.png", _figure_writer(plot_execution_times(records, planners)))
    )
    have = {p: {r["instance"] for r in simulated if r["planner"] == p} for p in planners}
    with_traces = [p for p in planners if have[p]]
    if not with_traces:
        return files
    if trace_instance is None:
        common = set.intersection(*(have[p] for p in with_traces))
        pool = common or set.union(*(have[p] for p in with_traces))
        trace_instance = min(pool)
    traces = {}
    for p in with_traces:
        tr = load_trace(out_dir, p, trace_instance)
        if tr is not None:
            traces[p] = tr
    if traces:
        kind = simulated[0].get("kind", "")
        fig = plot_sigma_min(traces, f"{kind}, instance {trace_instance}: sigma_min over time")
        files.append((out_dir / "sigma_min.png", _figure_writer(fig)))
    return files


def load_results(out_dir: str | Path, planners: Sequence[str] | None = None) -> list[dict]:
    """The run records of a folder (every planner's, or ``planners``'), planner by
    planner, instance by instance."""
    root = Path(out_dir) / "runs"
    names = planners or sorted(p.name for p in root.glob("*") if p.is_dir())
    out = []
    for p in names:
        for path in sorted((root / p).glob("[0-9]*.json")):
            if path.name.endswith(".plan.json"):
                continue
            r = load_record(path)
            if r is not None:
                out.append(r)
    return out


def describe(result: ComparisonResult) -> str:
    """A short report of a comparison: runs done and skipped, failures, files."""
    n = len(result.records)
    ok = sum(1 for r in result.records if r.get("success"))
    lines = [
        f"{_count(n, 'run')} in {result.out_dir}: {result.ran} run now, "
        f"{result.skipped} found finished; "
        f"{ok} succeeded"
    ]
    if result.missing:
        lines.append(
            f"{len(result.missing)} runs did not finish (a worker died): "
            + ", ".join(f"{p} #{i}" for p, i in result.missing)
            + "; run the same command again to do them"
        )
    lines.append("wrote " + ", ".join(str(f) for f in result.files))
    return "\n".join(lines)


# Scripts ------------------------------------------------------------------------------------


def experiment_main(
    argv: Sequence[str] | None,
    *,
    kind: str,
    planners: Sequence[str],
    instances: int,
    description: str,
    out_dir: str,
    seed: int = 0,
) -> int:
    """The command line of an experiment script (``diagrams/task*.py``): runs
    :func:`run_comparison` with the paper's set-up as defaults, prints the table and
    where it wrote. Returns the exit code (2: bad input; 1: runs left unfinished; 130:
    interrupted)."""
    import sys

    p = argparse.ArgumentParser(description=description)
    p.add_argument("--instances", type=int, default=instances,
                   help=f"task instances (default {instances})")  # fmt: skip
    p.add_argument("--seed", type=int, default=seed, help=f"first seed (default {seed})")
    p.add_argument("--workers", type=int, default=1,
                   help="local worker processes (default 1; 0: this process)")  # fmt: skip
    p.add_argument("--planners", default=",".join(planners),
                   help=f"comma-separated planners (default {','.join(planners)})")  # fmt: skip
    p.add_argument("--scheduler", default=None, help="Dask scheduler address")
    p.add_argument("--no-simulate", action="store_true", help="plan only")
    p.add_argument("--retry-failed", action="store_true", help="run failed runs again")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("-o", "--output", default=out_dir, help=f"folder (default {out_dir})")
    args = p.parse_args(argv)
    try:
        result = run_comparison(
            kind,
            args.instances,
            args.seed,
            [s.strip() for s in args.planners.split(",") if s.strip()],
            args.workers,
            args.output,
            scheduler=args.scheduler,
            simulate=not args.no_simulate,
            progress=not args.no_progress,
            retry_failed=args.retry_failed,
        )
    except BimanualError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    print(result.table)
    print(describe(result))
    return 0 if result.complete else 1
