"""Reading a Meshcat static HTML replay: the scene paths it sets."""

import base64
import re
from pathlib import Path


def meshcat_paths(html: str | Path) -> set[str]:
    """The ``/drake/...`` scene-tree paths named by the commands embedded in ``html``."""
    text = Path(html).read_text()
    chunks = re.findall(r"base64,([A-Za-z0-9+/=]+)", text)
    data = b"".join(base64.b64decode(c) for c in chunks)
    return {m.decode() for m in re.findall(rb"/drake/[A-Za-z0-9_/]+", data)}
