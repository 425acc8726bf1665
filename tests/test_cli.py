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


@pytest.mark.parametrize(
    "command", ["compare", "demo", "diagram", "map", "plan", "simulate", "task", "view"]
)
def test_every_command_describes_itself(command, capsys):
    from bimanual.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    parser = sub.choices[command]
    assert parser.description and len(parser.description) > 40


@pytest.mark.slow
def test_plan_says_what_it_plans_before_it_plans(tmp_path, capsys):
    task = tmp_path / "t.yaml"
    assert main(["task", "generate", "--kind", "drilling", "--seed", "4", "-o", str(task)]) == 0
    capsys.readouterr()
    out = tmp_path / "p.json"
    assert main(["plan", str(task), "--no-motion-check", "-o", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("planning 5 operations with ours (seed 0, motion check off)")
    assert lines[1].startswith("planner ours, seed 0:")
