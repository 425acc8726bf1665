"""Scenarios: everything that defines one workcell, loaded from YAML.

A scenario file holds named scenarios at its top level (``Default: {...}``, others may
reuse it with YAML anchors and ``<<: *Default``). Each is loaded into :class:`Scenario`
with Drake's ``yaml_load_typed``, so Drake's own config types (``MultibodyPlantConfig``,
``ModelDirective``, ``schema.Transform``) read exactly as in Drake's examples.

Every field of the project's own dataclasses (:class:`Scenario`, :class:`BoardParams`,
:class:`ControllerGains`) must be spelt out in the file: a missing or unknown field is a
:class:`~bimanual.errors.ScenarioError` naming the field and the file. Fields of Drake's
config types that a file leaves out keep Drake's defaults. Every model and directive
file the directives name (nested directive files too) must exist. A scenario file may
hold at most :data:`~bimanual.limits.MAX_SCENARIO_FILE_BYTES` and, with its aliases
expanded, :data:`~bimanual.limits.MAX_YAML_NODES` values (:func:`bimanual.io.load_yaml`).
"""

import dataclasses
import typing
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from pydrake.common import schema
from pydrake.common.yaml import yaml_load_typed
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import ModelDirective
from pydrake.multibody.plant import MultibodyPlantConfig

from .errors import ScenarioError
from .io import SafeLoader, load_yaml, read_text
from .limits import MAX_NESTING, MAX_SCENARIO_FILE_BYTES, MAX_YAML_NODES
from .models import ConfigureParser, model_path

DEFAULT_SCENARIO_FILE = "workcell.scenarios.yaml"


@dataclass
class BoardParams:
    """The wooden board the arms hold.

    Attributes:
        size_m: (length, width, thickness) [m]; the board frame B is at the centre, x along
            the length, z along the thickness.
        mass_kg: mass [kg] (uniform density; pine is about 500 kg/m^3).
        friction: Coulomb friction coefficient of the board's surface [-].
        X_WB: the board's initial pose in the world.
    """

    size_m: list[float] = field(default_factory=lambda: [0.60, 0.40, 0.02])
    mass_kg: float = 2.4
    friction: float = 0.5
    X_WB: schema.Transform = field(default_factory=schema.Transform)

    def initial_pose(self) -> RigidTransform:
        return self.X_WB.GetDeterministicValue()


@dataclass
class ControllerGains:
    """Joint-space inverse dynamics control: vd* = vd_d + kp e + ki int(e) + kd de.

    Attributes:
        kp: position gains of the seven arm joints [1/s^2].
        ki: integral gains [1/s^3].
        kd: velocity gains [1/s].
        gripper_kp: position gain of each finger joint [1/s^2].
        gripper_kd: velocity gain of each finger joint [1/s].
    """

    kp: list[float] = field(default_factory=lambda: [900.0] * 7)
    ki: list[float] = field(default_factory=lambda: [0.0] * 7)
    kd: list[float] = field(default_factory=lambda: [60.0] * 7)
    gripper_kp: float = 400.0
    gripper_kd: float = 40.0


@dataclass
class Scenario:
    """One workcell.

    Attributes:
        plant_config: the MultibodyPlant's configuration (discrete SAP, 1 ms).
        directives: model directives adding the table, the obstacle and the arms.
        arms: model instance names of the two arms, (left, right).
        controller: the arm controllers' gains (the same for both arms).
        board: the board's parameters.
    """

    plant_config: MultibodyPlantConfig = field(default_factory=MultibodyPlantConfig)
    directives: list[ModelDirective] = field(default_factory=list)
    arms: list[str] = field(default_factory=lambda: ["panda_left", "panda_right"])
    controller: ControllerGains = field(default_factory=ControllerGains)
    board: BoardParams = field(default_factory=BoardParams)

    def validate(self, where: str = "scenario") -> None:
        """Checks values that the types alone do not."""

        def fail(msg: str):
            raise ScenarioError(f"{where}: {msg}")

        if len(self.arms) != 2 or len(set(self.arms)) != 2:
            fail(f"field 'arms' must name two distinct arms, got {self.arms}")
        size = np.asarray(self.board.size_m, dtype=float)
        if size.shape != (3,) or not np.all(np.isfinite(size)) or np.any(size <= 0):
            fail(f"field 'board.size_m' must be three positive lengths, got {self.board.size_m}")
        if not (np.isfinite(self.board.mass_kg) and self.board.mass_kg > 0):
            fail(f"field 'board.mass_kg' must be positive, got {self.board.mass_kg}")
        if not (np.isfinite(self.board.friction) and self.board.friction >= 0):
            fail(f"field 'board.friction' must be non-negative, got {self.board.friction}")
        for name in ("kp", "ki", "kd"):
            gains = np.asarray(getattr(self.controller, name), dtype=float)
            if gains.shape != (7,) or not np.all(np.isfinite(gains)) or np.any(gains < 0):
                fail(f"field 'controller.{name}' must be seven non-negative numbers")
        if self.plant_config.time_step <= 0:
            fail("field 'plant_config.time_step' must be positive (a discrete plant)")


class _AnyTagLoader(SafeLoader):
    """A SafeLoader that reads Drake's YAML tags (``!Rpy``, ``!UniformVector``, ...) as
    plain mappings, for the field-presence check only."""


def _construct_tagged(loader, tag_suffix, node):
    if isinstance(node, yaml.MappingNode):
        return loader.construct_mapping(node, deep=True)
    if isinstance(node, yaml.SequenceNode):
        return loader.construct_sequence(node, deep=True)
    return loader.construct_scalar(node)


_AnyTagLoader.add_multi_constructor("!", _construct_tagged)

# The project's own dataclasses, whose fields must all be present in a file.
_STRICT = (Scenario, BoardParams, ControllerGains)


def _check_fields(raw, schema_type, path: str, filename: str) -> None:
    if not isinstance(raw, dict):
        raise ScenarioError(f"{filename}: '{path}' must be a mapping, got {type(raw).__name__}")
    hints = typing.get_type_hints(schema_type)
    names = [f.name for f in dataclasses.fields(schema_type)]
    for key in raw:
        if key not in names:
            raise ScenarioError(
                f"{filename}: unknown field '{_join(path, key)}' (expected one of {names})"
            )
    for name in names:
        if name not in raw:
            raise ScenarioError(f"{filename}: missing field '{_join(path, name)}'")
        if hints[name] in _STRICT:
            _check_fields(raw[name], hints[name], _join(path, name), filename)


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def scenario_names(filename: str | Path) -> list[str]:
    """The scenario names in ``filename``."""
    raw = _read_raw(Path(filename))
    return list(raw)


def _read_raw(filename: Path) -> dict:
    if not filename.is_file():
        raise ScenarioError(f"{filename}: no such scenario file")
    text = read_text(filename, MAX_SCENARIO_FILE_BYTES, ScenarioError, "scenario file")
    raw = load_yaml(
        text,
        _AnyTagLoader,
        source=str(filename),
        error=ScenarioError,
        max_nodes=MAX_YAML_NODES,
        max_depth=MAX_NESTING,
        max_chars=MAX_SCENARIO_FILE_BYTES,
    )
    if not isinstance(raw, dict) or not raw:
        raise ScenarioError(f"{filename}: expected a mapping of scenario names to scenarios")
    return raw


def load_scenario(filename: str | Path | None = None, scenario_name: str = "Default") -> Scenario:
    """Loads scenario ``scenario_name`` from ``filename`` (default: the shipped workcell).

    Raises:
        ScenarioError: the file is missing or malformed, the scenario is not in it, or a
            field is missing, unknown, or of the wrong type or value; the message names the
            field and the file.
    """
    path = Path(filename) if filename is not None else model_path(DEFAULT_SCENARIO_FILE)
    raw = _read_raw(path)
    if scenario_name not in raw:
        raise ScenarioError(f"{path}: no scenario named '{scenario_name}' (have {list(raw)})")
    # PyYAML has already resolved anchors and ``<<`` merge keys.
    _check_fields(raw[scenario_name], Scenario, "", f"{path} [{scenario_name}]")
    try:
        scenario = yaml_load_typed(
            schema=Scenario,
            filename=str(path),
            child_name=scenario_name,
            defaults=Scenario(),
            allow_yaml_with_no_schema=False,
        )
    except (RuntimeError, TypeError, ValueError, KeyError) as e:
        raise ScenarioError(f"{path} [{scenario_name}]: {e}") from None
    scenario.validate(f"{path} [{scenario_name}]")
    _check_directive_files(scenario.directives, f"{path} [{scenario_name}]")
    return scenario


def _check_directive_files(directives, where: str, _seen: frozenset = frozenset()) -> None:
    """Every file of ``add_model`` and ``add_directives`` exists, resolved as the station
    resolves it (``package://bimanual/...``), nested directive files included."""
    from pydrake.multibody.parsing import LoadModelDirectives, Parser
    from pydrake.multibody.plant import MultibodyPlant

    package_map = ConfigureParser(Parser(MultibodyPlant(0.0))).package_map()
    for i, directive in enumerate(directives):
        for kind in ("add_model", "add_directives"):
            item = getattr(directive, kind)
            if item is None:
                continue
            try:
                file = package_map.ResolveUrl(item.file)
            except RuntimeError as e:
                message = " ".join(str(e).split()).removeprefix("error: ")
                raise ScenarioError(f"{where}: directive #{i} ({kind}): {message}") from None
            if kind == "add_directives" and file not in _seen:
                try:
                    nested = LoadModelDirectives(file).directives
                except RuntimeError as e:
                    message = " ".join(str(e).split())
                    raise ScenarioError(f"{where}: {item.file}: {message}") from None
                _check_directive_files(nested, f"{where}: {item.file}", _seen | {file})
