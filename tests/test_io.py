"""Files in and out (bimanual.io): outputs checked before the work and written whole or
not at all, whatever stops the write (an error, a full disk, SIGKILL); inputs read
within their limits."""

import errno
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from bimanual.errors import BimanualError, OutputError
from bimanual.io import (
    atomic_write,
    atomic_write_text,
    check_output,
    check_output_folder,
    check_outputs,
    read_text,
    text_writer,
    write_files,
)


def test_outputs_are_checked_before_the_work(tmp_path, unwritable):
    task = tmp_path / "task.yaml"
    task.write_text("x")
    with pytest.raises(OutputError, match="is a folder"):
        check_output(tmp_path)
    with pytest.raises(OutputError, match="is also an input"):
        check_output(tmp_path / "." / "task.yaml", inputs=[task])
    with pytest.raises(OutputError, match="not a regular file"):
        check_output("/dev/null")
    with pytest.raises(OutputError, match="is not a folder"):
        check_output(task / "plan.json")
    with pytest.raises(OutputError, match="cannot write"):
        check_output(unwritable / "plan.json")
    with pytest.raises(OutputError, match="given both as -o and as --log"):
        check_outputs({"-o": tmp_path / "a", "--log": tmp_path / "sub" / ".." / "a"})
    with pytest.raises(OutputError, match="exists and is not a folder"):
        check_output_folder(task)
    assert check_output(tmp_path / "new" / "deeper" / "plan.json")  # folders made later
    check_outputs({"-o": tmp_path / "a", "--log": None, "--html": tmp_path / "b"}, [task, None])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["task.yaml"]  # nothing left


def test_a_failed_write_leaves_the_target_as_it_was(tmp_path):
    target = tmp_path / "plan.json"
    target.write_text("old")

    def full_disk(tmp: Path) -> None:
        tmp.write_text("half")
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(OutputError, match="plan.json: cannot write: No space left on device"):
        atomic_write(target, full_disk)
    with pytest.raises(ZeroDivisionError):
        atomic_write(target, lambda tmp: 1 / 0)
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["plan.json"]
    atomic_write_text(target, "new")
    assert target.read_text() == "new" and [p.name for p in tmp_path.iterdir()] == ["plan.json"]


def test_files_written_together_are_all_or_none(tmp_path, monkeypatch):
    a, b = tmp_path / "m.json", tmp_path / "sub" / "run.npz"

    def fails(tmp: Path) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(OutputError):
        write_files([(a, text_writer("a")), (b, fails)])
    assert not a.exists() and not b.exists()
    # A rename that fails after the first one: the first is taken back.
    import bimanual.io as io

    real = os.replace

    def replace(src, dst):
        if Path(dst).name == "run.npz":
            raise OSError(errno.EIO, "Input/output error")
        return real(src, dst)

    monkeypatch.setattr(io.os, "replace", replace)
    with pytest.raises(OutputError, match="run.npz: cannot write"):
        write_files([(a, text_writer("a")), (b, text_writer("b"))])
    monkeypatch.undo()
    assert not a.exists() and not b.exists()
    assert [p.name for p in tmp_path.rglob("*") if p.is_file()] == []
    assert write_files([(a, text_writer("a")), (b, text_writer("b"))]) == [a, b]
    assert a.read_text() == "a" and b.read_text() == "b"
    assert oct(a.stat().st_mode & 0o777) == oct(0o666 & ~_umask())


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_KILLED_WRITER = """
import sys, time
from bimanual.io import atomic_write

def write(tmp):
    with open(tmp, "wb") as f:
        f.write(b"x" * 100000)
        f.flush()
        print("writing", flush=True)
        time.sleep(60)

atomic_write(sys.argv[1], write)
"""


def test_a_write_killed_by_sigkill_leaves_nothing(tmp_path):
    """SIGKILL cannot be caught: the temporary file has no name (O_TMPFILE) so nothing is
    left; where the system has no anonymous files, the next write of the target removes
    the temporary file the killed process left."""
    target = tmp_path / "map.npz"
    proc = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(_KILLED_WRITER), str(target)],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout.readline().strip() == "writing"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        proc.kill()
        proc.stdout.close()
    left = list(tmp_path.iterdir())
    atomic_write_text(target, "done")
    assert [p.name for p in tmp_path.iterdir()] == ["map.npz"]
    from bimanual.io import _anonymous_file

    fd = _anonymous_file(target)
    if fd is not None:  # this system writes into anonymous files: nothing was left at all
        os.close(fd)
        assert left == []


@pytest.mark.slow
def test_a_full_disk_is_one_line_and_exit_2(tmp_path):
    """A write that fails for want of room (here a file size limit, EFBIG, in place of a
    full disk: the same OSError path) exits 2 with one line and leaves nothing."""
    import resource

    out = tmp_path / "diagram.svg"
    proc = subprocess.run(
        [sys.executable, "-m", "bimanual.cli", "diagram", "--svg", str(out)],
        capture_output=True, text=True, timeout=300,
        preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (1000, 1000)),
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and "cannot write" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr
    assert list(tmp_path.iterdir()) == []


def test_read_text_limits(tmp_path):
    small = tmp_path / "a.txt"
    small.write_text("hello")
    assert read_text(small, 5) == "hello"
    with pytest.raises(BimanualError, match="more than the limit of 4 bytes"):
        read_text(small, 4)
    with pytest.raises(BimanualError, match="not a regular file"):
        read_text("/dev/zero", 10)
    with pytest.raises(BimanualError, match="no such file"):
        read_text(tmp_path / "nope", 10)
    with pytest.raises(BimanualError, match="is a folder"):
        read_text(tmp_path, 10)
    (tmp_path / "b.txt").write_bytes(b"\xff\xfe")
    with pytest.raises(BimanualError, match="not UTF-8"):
        read_text(tmp_path / "b.txt", 10)
