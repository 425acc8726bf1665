import os
import sys
import tempfile
from pathlib import Path

import pytest
from hypothesis import settings

# Every property test is derandomised for the whole suite: its examples come from a fixed
# seed (derived from the test), so a run is repeatable and no example database is used.
# A test's own @settings override only the fields they name.
settings.register_profile("bimanual", derandomize=True, database=None, deadline=None)
settings.load_profile("bimanual")

# Test helpers (meshcat_html) live beside the tests.
sys.path.insert(0, str(Path(__file__).parent))


@pytest.fixture()
def unwritable(tmp_path):
    """A folder where no file can be created: read-only rights, or (as root, who ignores
    them) /sys, which refuses new files to everyone."""
    if os.geteuid() != 0:
        folder = tmp_path / "ro"
        folder.mkdir()
        folder.chmod(0o555)
        yield folder
        folder.chmod(0o755)
        return
    try:
        fd, name = tempfile.mkstemp(dir="/sys")
    except OSError:
        yield Path("/sys")
        return
    os.close(fd)
    os.unlink(name)
    pytest.skip("no folder here refuses new files to root")
