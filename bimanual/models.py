"""Where the project's models live, and the one parser set-up that resolves them.

Models are resolved as ``package://bimanual/...``: from ``models/`` in a source checkout
(editable install), or from ``bimanual/_models`` inside an installed wheel. Nothing is
fetched at run time.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

from pydrake.multibody.parsing import Parser


@cache
def models_dir() -> Path:
    """The folder holding ``package.xml`` of the ``bimanual`` model package."""
    here = Path(__file__).resolve().parent
    for candidate in (here / "_models", here.parent / "models"):
        if (candidate / "package.xml").is_file():
            return candidate
    raise FileNotFoundError(f"bimanual models not found next to {here}")


def model_path(relative: str) -> Path:
    """Absolute path of a file under the models folder, e.g. ``"panda/panda_arm_hand.urdf"``."""
    return models_dir() / relative


PANDA_URDF_URL = "package://bimanual/panda/panda_arm_hand.urdf"


def ConfigureParser(parser: Parser) -> Parser:
    """Registers the ``bimanual`` package with ``parser`` and returns it."""
    package_map = parser.package_map()
    if not package_map.Contains("bimanual"):
        package_map.AddPackageXml(str(models_dir() / "package.xml"))
    return parser
