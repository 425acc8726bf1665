"""The command line: HTML replays name the workcell; bad input exits 2 and writes nothing."""

import subprocess
import sys

import pytest
from meshcat_html import meshcat_paths

from bimanual.cli import main


def _run(*args, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "bimanual.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_view_html_names_the_workcell(tmp_path):
    out = tmp_path / "view.html"
    assert main(["view", "--html", str(out)]) == 0
    paths = meshcat_paths(out)
    for name in ("board", "table", "obstacle", "panda_left/panda_link7", "panda_right/panda_hand"):
        assert any(f"/drake/visual/{name}" in p for p in paths), name
    # Collision geometry is there too, hidden by default.
    assert any(p.startswith("/drake/collision/panda_left") for p in paths)
    # The camera is set on the workcell (a page without SetCameraPose has no camera path).
    assert "/Cameras/default" in meshcat_paths(out, root="/Cameras/")


@pytest.mark.slow
def test_demo_prints_measurements_and_writes_replay(tmp_path):
    out = tmp_path / "replay.html"
    proc = _run("demo", "--duration", "1.0", "--html", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "max board deviation [mm]" in proc.stdout
    paths = meshcat_paths(out)
    assert any("/drake/visual/board" in p for p in paths)
    # A recording leaves the collision layer out (a third of a replay's size).
    assert not any(p.startswith("/drake/collision") for p in paths)
    assert out.stat().st_size > 100_000  # a recorded animation, not an empty page


def test_unknown_scenario_exits_2(tmp_path):
    out = tmp_path / "replay.html"
    proc = _run("demo", "--scenario", "Nope", "--html", str(out))
    assert proc.returncode == 2
    assert "no scenario named 'Nope'" in proc.stderr
    assert not out.exists()


def test_demo_rejects_a_non_positive_duration(tmp_path):
    out = tmp_path / "replay.html"
    proc = _run("demo", "--duration", "-1", "--html", str(out))
    assert proc.returncode == 2
    assert "must be a positive number" in proc.stderr
    assert not out.exists()


# Bad outputs and interrupts ------------------------------------------------------------------


def _task(tmp_path):
    from bimanual.core.tasks import generate_task, save_task

    return save_task(generate_task("drilling", 0, n_holes=1), tmp_path / "task.yaml")


def test_plan_outputs_are_checked_before_planning(tmp_path, unwritable, capsys):
    """An output that is a folder, the task itself or in a folder that cannot be written
    is refused at once (before: after planning, with a traceback; ``-o`` the task
    replaced the task by the plan)."""
    task = _task(tmp_path)
    text = task.read_text()
    for out, message in (
        (tmp_path, "is a folder"),
        (task, "is also an input"),
        (unwritable / "plan.json", "cannot write"),
    ):
        argv = ["plan", str(task), "--no-motion-check", "-o", str(out)]
        assert main(argv) == 2, out
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, err
    assert task.read_text() == text
    assert sorted(p.name for p in tmp_path.iterdir()) == ["task.yaml"]


def test_help_documents_the_exit_codes(capsys):
    for argv in (["--help"], ["plan", "--help"]):
        with pytest.raises(SystemExit):
            main(argv)
        out = capsys.readouterr().out
        assert "exit codes:" in out and "problems" in out and "bad input" in out


@pytest.mark.slow
def test_ctrl_c_ends_without_a_traceback_and_leaves_nothing(tmp_path):
    """SIGINT to the whole process group, as a terminal sends it, during a map build with
    two worker processes."""
    import os
    import re
    import signal

    from terminal import like_a_terminal

    out = tmp_path / "map.npz"
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache")}
    proc = subprocess.Popen(
        [sys.executable, "-m", "bimanual.cli", "map", "build", "--workers", "2", "-o", str(out)],
        stderr=subprocess.PIPE, env=env, start_new_session=True, preexec_fn=like_a_terminal,
    )  # fmt: skip
    try:
        err = b""
        # The progress bar (no line ends): its first two counts come before the pool
        # starts, a third once the workers compute.
        while len(set(re.findall(rb"(\d+)/\d+ \[", err))) < 3:
            chunk = os.read(proc.stderr.fileno(), 4096)
            assert chunk, "the build ended before it was interrupted"
            err += chunk
        os.killpg(proc.pid, signal.SIGINT)
        err = (err + proc.stderr.read()).decode()
        code = proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.stderr.close()
    assert code == 130, err
    assert "bimanual: interrupted" in err and "Traceback" not in err, err
    assert not any(p.is_file() for p in tmp_path.rglob("*"))


def test_version_is_the_package_version(capsys):
    import bimanual

    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out.strip() == f"bimanual {bimanual.__version__}"


def _subcommands(parser, prefix=()):
    """(argv prefix, parser) of every subcommand and sub-subcommand, depth first."""
    import argparse

    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield (*prefix, name), sub
                yield from _subcommands(sub, (*prefix, name))


def test_every_subcommand_describes_itself_in_its_help(capsys):
    from bimanual.cli import build_parser

    found = {" ".join(argv): sub for argv, sub in _subcommands(build_parser())}
    for name in ("compare", "demo", "diagram", "map", "plan", "simulate", "task", "view",
                 "map build", "map info", "map show", "task generate", "task show"):  # fmt: skip
        assert name in found, name
    for name, sub in found.items():
        assert sub.description and len(sub.description) > 40, name
        with pytest.raises(SystemExit) as info:
            main([*name.split(), "--help"])
        assert info.value.code == 0
        help_text = " ".join(capsys.readouterr().out.split())
        assert " ".join(sub.description.split()[:6]) in help_text, name


def test_shared_flags_mean_the_same_on_every_command():
    """--no-progress, --seed and --workers have one help text each wherever the work is
    the same (the planner's seed; the performance map's build)."""
    from bimanual.cli import build_parser

    helps: dict[str, dict[str, str]] = {}
    for argv, sub in _subcommands(build_parser()):
        for action in sub._actions:
            for flag in ("--no-progress", "--seed", "--workers"):
                if flag in action.option_strings:
                    helps.setdefault(flag, {})[" ".join(argv)] = action.help
    long_work = ("plan", "simulate", "diagram", "compare", "map build")
    assert set(long_work) <= set(helps["--no-progress"])
    assert len(set(helps["--no-progress"].values())) == 1
    planning = ("plan", "simulate", "diagram")
    assert len({helps["--seed"][c] for c in planning}) == 1
    assert len({helps["--workers"][c] for c in planning}) == 1
    for text in helps["--workers"].values():
        assert "0: none, all in this process" in text


def test_stage_reports_go_to_stderr_only_when_enabled():
    import io
    import logging

    from bimanual.commands import stage_reports

    log = logging.getLogger("bimanual.planners.ours")
    for enabled in (True, False):
        stream = io.StringIO()
        with stage_reports(enabled, stream):
            log.info("candidates: %d configurations", 12)
        text = stream.getvalue()
        assert (text.rstrip().endswith("s] candidates: 12 configurations")) == enabled, text
    # Outside the block the records are not shown (the handler is gone).
    assert not any(
        isinstance(h, logging.StreamHandler) for h in logging.getLogger("bimanual").handlers
    )


# Exit codes: 0 success, 1 a failed run, 2 bad input ----------------------------------------


@pytest.fixture()
def hold_files(tmp_path):
    """A task of one 0.4 s drilling and its hand-built plan (the two-arm hold)."""
    from bimanual.core.tasks import BoardSpec, Operation, Task, save_task
    from bimanual.scenario import load_scenario
    from bimanual.simulate import hold_plan

    drill = Operation("drill0", "drill", [0.1, 0.05, 0.01], [0.0, 0.0, -18.0], [0, 0, -1.0], 0.4)
    task = Task(BoardSpec(), None, (drill,))
    task_path = save_task(task, tmp_path / "task.yaml")
    plan_path = hold_plan(load_scenario(), task).save(tmp_path / "plan.json")
    return task_path, plan_path, tmp_path


@pytest.mark.slow
def test_simulate_exit_codes(hold_files, monkeypatch, capsys):
    """0 for a run that succeeds (its progress counts simulated seconds to 0.1 s with
    the real-time rate), 1 for one that fails (its metrics still written), 2 for bad
    input (nothing written)."""
    import json
    import re

    from bimanual.core import metrics

    task_path, plan_path, tmp = hold_files
    base = ["simulate", str(task_path), "--plan", str(plan_path)]
    good = tmp / "good.json"
    assert main([*base, "-o", str(good)]) == 0
    captured = capsys.readouterr()
    assert json.loads(good.read_text())["success"] is True
    counts = re.findall(r"(\d+(?:\.\d+)?)/(\d+(?:\.\d+)?) s simulated", captured.err)
    assert counts and all(re.fullmatch(r"\d+\.\d", n) for pair in counts for n in pair), counts
    assert re.search(r"\d+\.\d\dx real time", captured.err), captured.err

    # A failed verdict (the cheapest way to one: the metrics say so).
    compute = metrics.compute_metrics

    def failing(log):
        return {**compute(log), "success": False, "reason": "a check failed (test)"}

    monkeypatch.setattr(metrics, "compute_metrics", failing)
    failed, log = tmp / "failed.json", tmp / "failed.npz"
    assert main([*base, "-o", str(failed), "--log", str(log), "--no-progress"]) == 1
    out = capsys.readouterr()
    assert "FAILED: a check failed (test)" in out.out and out.err == ""
    data = json.loads(failed.read_text())
    assert data["success"] is False and data["reason"] == "a check failed (test)"
    assert log.exists()

    bad = tmp / "bad.json"
    assert main(["simulate", str(tmp / "nope.yaml"), "--plan", str(plan_path), "-o", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("bimanual: error:") and err.count("\n") == 1
    assert not bad.exists()


@pytest.mark.slow
def test_plan_verify_simulates_the_plan_and_exits_by_its_verdict(hold_files, monkeypatch, capsys):
    """``plan --check PLAN --verify``: 0 and the verdict's figures for a plan that succeeds
    in simulation, 1 and the reason for one that fails; nothing is written."""
    from bimanual.core import metrics

    _, plan_path, tmp = hold_files
    before = sorted(tmp.iterdir())
    assert main(["plan", "--check", str(plan_path), "--verify", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "verify: the plan succeeds in simulation" in out
    assert "grasp load" in out and "board deviation" in out
    compute = metrics.compute_metrics

    def failing(log):
        return {**compute(log), "success": False, "reason": "test"}

    monkeypatch.setattr(metrics, "compute_metrics", failing)
    assert main(["plan", "--check", str(plan_path), "--verify", "--no-progress"]) == 1
    assert "verify: FAILED: test" in capsys.readouterr().out
    assert sorted(tmp.iterdir()) == before


def test_help_documents_the_exit_codes_of_simulate(capsys):
    with pytest.raises(SystemExit):
        main(["simulate", "--help"])
    text = capsys.readouterr().out
    assert "exit codes:" in text and "the run failed" in text and "bad input" in text
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "simulate: the run failed" in " ".join(capsys.readouterr().out.split())


@pytest.mark.slow
def test_plan_says_what_it_plans_before_it_plans(tmp_path, capsys):
    task = tmp_path / "t.yaml"
    assert main(["task", "generate", "--kind", "drilling", "--seed", "4", "-o", str(task)]) == 0
    capsys.readouterr()
    out = tmp_path / "p.json"
    assert main(["plan", str(task), "--no-motion-check", "-o", str(out)]) == 0
    captured = capsys.readouterr()
    lines = captured.out.splitlines()
    assert lines[0].startswith("planning 5 operations with ours (seed 0, motion check off)")
    assert lines[1].startswith("planner ours, seed 0:")
    # The stages on stderr, in order, each after the seconds since the command began.
    stages = [line.split("] ", 1)[1] for line in captured.err.splitlines() if "s] " in line]
    import re

    order = (r"candidates: \d+ configurations", r"search \d+: a path", r"intermediates: building",
             r"intermediates: \d+ segments")  # fmt: skip
    firsts = [next(i for i, s in enumerate(stages) if re.match(p, s)) for p in order]
    assert firsts == sorted(firsts), stages
    # --no-progress: no stage reports.
    assert main(["plan", str(task), "--no-motion-check", "--no-progress", "-o", str(out)]) == 0
    assert capsys.readouterr().err == ""
