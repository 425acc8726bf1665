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
    pattern = re.escape(root.encode()) + rb"[A-Za-z0-9_/-]*"
    return {m.decode() for m in re.findall(pattern, data)}


def meshcat_animation_tracks(html: str | Path) -> dict[str, dict[str, list[tuple[int, object]]]]:
    """The recording's tracks in ``html``: {path: {track name (``.visible``, ``.position``,
    ...): [(frame, value), ...]}} (the ``set_animation`` command, msgpack-decoded)."""
    import pytest

    msgpack = pytest.importorskip("msgpack")
    text = Path(html).read_text()
    tracks: dict[str, dict[str, list[tuple[int, object]]]] = {}
    for chunk in re.findall(r"base64,([A-Za-z0-9+/=]+)", text):
        data = base64.b64decode(chunk)
        if b"set_animation" not in data:
            continue
        message = msgpack.unpackb(data, raw=False, strict_map_key=False)
        for animation in message["animations"]:
            for track in animation["clip"]["tracks"]:
                keys = [(key["time"], key["value"]) for key in track["keys"]]
                tracks.setdefault(animation["path"], {})[track["name"]] = keys
    return tracks
