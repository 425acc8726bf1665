"""Every notebook in notebooks/ runs top to bottom without an error.

Each is executed with nbclient in a fresh kernel, in a temporary working folder, with
``BIMANUAL_NOTEBOOK_SMALL=1`` (notebooks read it to shrink their problem sizes) and
``XDG_CACHE_HOME`` pointing into the temporary folder (so no user cache is read or
written). Outputs are not saved back. The notebooks run two at a time (each kernel is
its own process; most of a notebook's time is its kernel's start and imports), and
each test reports its own notebook's errors.
"""

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

pytestmark = pytest.mark.slow  # each starts a kernel and imports the package (7-17 s)

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))
CELL_TIMEOUT = 300  # [s]


def _run(path: Path, folder: Path) -> list:
    """The error outputs of the notebook at ``path`` executed in ``folder``."""
    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(
        nb,
        timeout=CELL_TIMEOUT,
        kernel_name="python3",
        resources={"metadata": {"path": str(folder)}},
    )
    client.execute()
    return [
        out
        for cell in nb.cells
        if cell.cell_type == "code"
        for out in cell.get("outputs", [])
        if out.get("output_type") == "error"
    ]


@pytest.fixture(scope="module")
def executed(tmp_path_factory):
    """Each notebook's error outputs (or the exception its execution raised)."""
    root = tmp_path_factory.mktemp("notebooks")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("BIMANUAL_NOTEBOOK_SMALL", "1")
        mp.setenv("XDG_CACHE_HOME", str(root / "cache"))  # the kernels inherit it
        folders = {p.name: root / p.stem for p in NOTEBOOKS}
        for folder in folders.values():
            folder.mkdir()
        with ThreadPoolExecutor(max_workers=2) as pool:
            futures = {p.name: pool.submit(_run, p, folders[p.name]) for p in NOTEBOOKS}
            return {name: f.exception() or f.result() for name, f in futures.items()}


@pytest.mark.parametrize("name", [p.name for p in NOTEBOOKS])
def test_notebook_runs(name, executed):
    errors = executed[name]
    if isinstance(errors, BaseException):
        raise errors
    assert not errors, errors
