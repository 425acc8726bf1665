"""Reading a Meshcat static HTML replay: the scene paths it sets."""

import base64
import re
from pathlib import Path


def meshcat_paths(html: str | Path, root: str = "/drake/") -> set[str]:
    """The ``root...`` scene-tree paths (``/drake/...`` by default; ``/Cameras/`` for the
    camera) named by the commands embedded in ``html``."""
    text = Path(html).read_text()
    chunks = re.findall(r"base64,([A-Za-z0-9+/=]+)", text)
    data = b"".join(base64.b64decode(c) for c in chunks)
    pattern = re.escape(root.encode()) + rb"[A-Za-z0-9_/]*"
    return {m.decode() for m in re.findall(pattern, data)}
