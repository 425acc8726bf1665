"""Plans: a sequence of configurations with what happens between them (JSON in and out).

A plan is what the planner hands to the simulation: the task, the workcell numbers that
a checker needs (base poses, the gripper's wrench box, the torque limits), the initial
configuration and a list of segments. Each segment names a configuration, the one the
workcell is in at the *end* of the segment, and what happens during it (``kind``):

- ``operate``: nothing moves; the listed operations are done, in order, at this
  configuration (it equals the previous segment's);
- ``carry``: the arm(s) holding the board move it to this segment's board pose, keeping
  their grasps (both arms: cooperative motion, the grasps' relative pose fixed);
- ``release``: one arm opens its fingers and lets go (its grasp becomes null);
- ``reach``: a free arm moves to the configuration of the grasp it will take (given in
  the next segment, ``grasp``); the board does not move;
- ``grasp``: that arm closes its fingers on the board (its grasp becomes set).

Every segment records, per arm, the grasp (id and X_BG) or null, and both arms' joint
positions; and ``stability``: one certificate per operation of an ``operate`` segment, or
one for gravity alone (operation null) otherwise, each holding the utilisation u of the
stability LP (:mod:`bimanual.core.stability`), the certifying gripper wrenches w_G (in
each grasp frame, about the TCP, [m; f]) and the holding arms' joint torques.

JSON schema (all lengths in m, angles in rad, forces in N, moments in N m, times in s):

    {"format": "bimanual-plan", "version": 1,
     "task": {...the task file's fields, see bimanual.core.tasks...},
     "scenario": {"file": str | null, "name": str},
     "X_WBase": {"left": POSE, "right": POSE},
     "gripper": {"w_min": [6], "w_max": [6]},
     "tau_max": [7],
     "planner": {"name": str, "online": bool, "seed": int, "params": {...}},
     "stats": {"regrasps": int, "intermediates": int, "planning_time_s": float,
               "worst_utilisation": float, ...},
     "initial": CONFIG,
     "segments": [SEGMENT, ...]}
    POSE    = {"p": [x, y, z], "quat_wxyz": [w, x, y, z]}
    CONFIG  = {"X_WB": POSE,
               "left": {"grasp": id, "X_BG": POSE} | null, "right": ... | null,
               "q_left": [7], "q_right": [7],
               "stability": [{"operation": id | null, "u": float,
                              "w_G": {"left": [6] | null, "right": [6] | null},
                              "tau": {"left": [7] | null, "right": [7] | null}}, ...]}
    SEGMENT = CONFIG + {"kind": str, "operations": [id, ...], "duration_s": float,
                        "intermediate": bool, "path": null | PATH}
    PATH    = {"t": [K], "q_left": [[7], ... K], "q_right": [[7], ... K]}

``intermediate`` marks a configuration the planner added between two operations' ones
(a one-arm hold for a regrasp). ``duration_s`` of an operate segment is the sum of its
operations' durations; of a motion, the planner's estimate (the simulation may take the
time it needs). Files are written atomically (:func:`bimanual.io.atomic_write_text`).

``path`` (optional, ``carry`` and ``reach`` segments only): a timed joint path of the
motion, K >= 2 samples ``t`` [s] from 0 (strictly increasing; its last value is the
segment's ``duration_s``) with both arms' joints at each sample, ``q_left`` and
``q_right`` (K, 7) [rad]: the first sample is the previous configuration's joints, the
last this segment's. In a carry the board moves rigidly with the holding arms (its pose
follows their grasps); in a reach it stands still. The baselines that plan in joint
space (:mod:`bimanual.planners.minimal_regrasp`) fill it; null (or absent, in files
written before it existed) means the motion is left to the simulation's own path.
:func:`bimanual.core.validate.validate_plan` checks a path when there is one.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bimanual.core.tasks import Task, TaskError, task_from_data, task_to_data
from bimanual.errors import BimanualError
from bimanual.limits import MAX_PLAN_FILE_BYTES

FORMAT = "bimanual-plan"
VERSION = 1
ARMS = ("left", "right")
SEGMENT_KINDS = ("operate", "carry", "release", "reach", "grasp")
PATH_KEYS = ("t", "q_left", "q_right")


class PlanError(BimanualError):
    """A plan file is malformed, or no plan exists for a task."""


# Poses ---------------------------------------------------------------------------------


def pose_to_json(X: np.ndarray) -> dict:
    """(4, 4) -> {"p": [3], "quat_wxyz": [4]} (quaternion with w >= 0)."""
    from pytransform3d.rotations import quaternion_from_matrix

    X = np.asarray(X, dtype=float)
    q = quaternion_from_matrix(X[:3, :3])
    if q[0] < 0:
        q = -q
    return {"p": [float(v) for v in X[:3, 3]], "quat_wxyz": [float(v) for v in q]}


def pose_from_json(d, where: str) -> np.ndarray:
    """{"p", "quat_wxyz"} -> (4, 4); the quaternion is normalised (it must not be 0)."""
    from pytransform3d.rotations import matrix_from_quaternion

    if not isinstance(d, dict) or set(d) != {"p", "quat_wxyz"}:
        raise PlanError(f"{where}: a pose must be {{'p': [3], 'quat_wxyz': [4]}}, got {_short(d)}")
    p = _vector(d["p"], 3, f"{where}.p")
    q = _vector(d["quat_wxyz"], 4, f"{where}.quat_wxyz")
    n = np.linalg.norm(q)
    if not n > 1e-6:
        raise PlanError(f"{where}.quat_wxyz: the quaternion must not be zero")
    X = np.eye(4)
    X[:3, :3] = matrix_from_quaternion(q / n)
    X[:3, 3] = p
    return X


def _vector(value, n: int, where: str) -> np.ndarray:
    if not isinstance(value, list | tuple | np.ndarray) or not all(
        isinstance(x, int | float | np.integer | np.floating) and not isinstance(x, bool)
        for x in (value.tolist() if isinstance(value, np.ndarray) else value)
    ):
        raise PlanError(f"{where}: expected {n} numbers, got {_short(value)}")
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise PlanError(f"{where}: expected {n} numbers, got {_short(value)}") from None
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise PlanError(f"{where}: expected {n} finite numbers, got {_short(value)}")
    return v


def _short(value, n: int = 60) -> str:
    """``repr(value)`` cut to ``n`` characters (a message stays one short line)."""
    text = repr(value)
    return text if len(text) <= n else text[: n - 3] + "..."


def _object(value, where: str, what: str = "an object") -> dict:
    if not isinstance(value, dict):
        raise PlanError(f"{where}: must be {what}, got {_short(value)}")
    return value


def _number(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise PlanError(f"{where}: not a number: {_short(value)}")
    try:
        return float(value)
    except OverflowError:
        raise PlanError(f"{where}: number out of range: {_short(value)}") from None


def _list(v) -> list[float] | None:
    return None if v is None else [float(x) for x in np.asarray(v).reshape(-1)]


# The data ------------------------------------------------------------------------------


@dataclass
class ArmGrasp:
    """The grasp an arm holds: its id and X_BG (4, 4)."""

    id: str
    X_BG: np.ndarray


@dataclass
class Certificate:
    """The stability of a held configuration under one operation (None: gravity alone).

    Attributes:
        operation: the operation's id, or None.
        u: utilisation [-] (stable when u <= 1).
        w_G: per arm, the certifying wrench [m; f] (6,) in its grasp frame about the TCP,
            or None for an arm that does not hold the board.
        tau: per arm, the joint torques (7,) [N m], or None.
    """

    operation: str | None
    u: float
    w_G: dict[str, np.ndarray | None]
    tau: dict[str, np.ndarray | None]


@dataclass
class Configuration:
    """A board pose, each arm's grasp (or None) and joint positions, and certificates."""

    X_WB: np.ndarray
    grasp: dict[str, ArmGrasp | None]
    q: dict[str, np.ndarray]
    stability: list[Certificate] = field(default_factory=list)

    def holding(self) -> tuple[str, ...]:
        """The arms that hold the board."""
        return tuple(a for a in ARMS if self.grasp[a] is not None)

    def grasp_ids(self) -> tuple[str | None, str | None]:
        return tuple(None if self.grasp[a] is None else self.grasp[a].id for a in ARMS)

    def worst_u(self) -> float:
        return max((c.u for c in self.stability), default=float("nan"))


@dataclass
class Segment(Configuration):
    """A configuration reached at the end of the segment and what happens during it.

    ``path`` is None or a timed joint path of a carry or reach, {"t": (K,) [s],
    "q_left": (K, 7), "q_right": (K, 7) [rad]} (module docstring).
    """

    kind: str = "operate"
    operations: list[str] = field(default_factory=list)
    duration_s: float = 0.0
    intermediate: bool = False
    path: dict[str, np.ndarray] | None = None


@dataclass
class Plan:
    """A task's plan (see the module docstring)."""

    task: Task
    X_WBase: dict[str, np.ndarray]
    w_min: np.ndarray
    w_max: np.ndarray
    tau_max: np.ndarray
    initial: Configuration
    segments: list[Segment]
    planner: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)
    scenario: dict = field(default_factory=lambda: {"file": None, "name": "Default"})

    # Summaries ------------------------------------------------------------------------

    def regrasps(self) -> int:
        """Grasp changes as the graph counts them (:func:`bimanual.core.graph.regrasps`):
        between the initial configuration and each operate segment's, consecutively, the
        number of arms whose grasp differs (no grasp counts as a grasp value)."""
        held = [self.initial] + [s for s in self.segments if s.kind == "operate"]
        return sum(
            int(a.grasp_ids()[k] != b.grasp_ids()[k])
            for a, b in zip(held[:-1], held[1:], strict=True)
            for k in range(2)
        )

    def intermediates(self) -> int:
        """The number of distinct intermediate board poses."""
        n, last = 0, None
        for s in self.segments:
            if s.intermediate and (last is None or not np.allclose(s.X_WB, last, atol=1e-9)):
                n += 1
                last = s.X_WB
            elif not s.intermediate:
                last = None
        return n

    def worst_utilisation(self) -> float:
        us = [c.u for s in [self.initial, *self.segments] for c in s.stability]
        return max(us, default=float("nan"))

    def operation_segments(self) -> list[tuple[int, Segment]]:
        return [(i, s) for i, s in enumerate(self.segments) if s.kind == "operate"]

    # JSON ------------------------------------------------------------------------------

    def to_json(self) -> dict:
        return {
            "format": FORMAT,
            "version": VERSION,
            "task": task_to_data(self.task),
            "scenario": dict(self.scenario),
            "X_WBase": {a: pose_to_json(self.X_WBase[a]) for a in ARMS},
            "gripper": {"w_min": _list(self.w_min), "w_max": _list(self.w_max)},
            "tau_max": _list(self.tau_max),
            "planner": _plain(self.planner),
            "stats": _plain(self.stats),
            "initial": _config_to_json(self.initial),
            "segments": [_segment_to_json(s) for s in self.segments],
        }

    def dumps(self) -> str:
        return json.dumps(self.to_json(), indent=1) + "\n"

    def save(self, path: str | Path) -> Path:
        from bimanual.io import atomic_write_text

        return atomic_write_text(path, self.dumps())

    @classmethod
    def from_json(cls, d, source: str = "<plan>") -> Plan:
        """The plan of the JSON object ``d`` (module docstring).

        Raises:
            PlanError: a field is missing or has the wrong type or value; the message
                names ``source`` and the field.
        """
        if not isinstance(d, dict):
            raise PlanError(f"{source}: a plan must be a JSON object")
        if d.get("format") != FORMAT:
            raise PlanError(f"{source}: not a plan file (field 'format' is not {FORMAT!r})")
        if d.get("version") != VERSION:
            raise PlanError(f"{source}: unsupported plan version {_short(d.get('version'))}")
        required = ("task", "X_WBase", "gripper", "tau_max", "initial", "segments")
        for key in required:
            if key not in d:
                raise PlanError(f"{source}: missing field {key!r}")
        try:
            task = task_from_data(d["task"], "task")
        except TaskError as e:
            raise PlanError(f"{source}: {e}") from None
        bases = _object(d["X_WBase"], f"{source}: X_WBase", "{'left': POSE, 'right': POSE}")
        X_WBase = {a: pose_from_json(bases.get(a), f"{source}: X_WBase.{a}") for a in ARMS}
        gripper = _object(d["gripper"], f"{source}: gripper", "{'w_min': [6], 'w_max': [6]}")
        w_min = _vector(gripper.get("w_min"), 6, f"{source}: gripper.w_min")
        w_max = _vector(gripper.get("w_max"), 6, f"{source}: gripper.w_max")
        tau_max = _vector(d["tau_max"], 7, f"{source}: tau_max")
        if not isinstance(d["segments"], list):
            raise PlanError(f"{source}: segments must be a list")
        return cls(
            task=task,
            X_WBase=X_WBase,
            w_min=w_min,
            w_max=w_max,
            tau_max=tau_max,
            initial=_config_from_json(d["initial"], f"{source}: initial"),
            segments=[
                _segment_from_json(s, f"{source}: segment {i}") for i, s in enumerate(d["segments"])
            ],
            planner=_planner_from_json(d.get("planner"), f"{source}: planner"),
            stats=_stats_from_json(d.get("stats"), f"{source}: stats"),
            scenario=_scenario_from_json(d.get("scenario"), f"{source}: scenario"),
        )

    @classmethod
    def loads(cls, text: str, source: str = "<plan>") -> Plan:
        """The plan of the JSON ``text`` (at most
        :data:`~bimanual.limits.MAX_PLAN_FILE_BYTES` characters).

        Raises:
            PlanError: not JSON, over the limit, or a field is wrong (:meth:`from_json`).
        """
        if len(text) > MAX_PLAN_FILE_BYTES:
            raise PlanError(
                f"{source}: {len(text):,} characters, more than the limit of "
                f"{MAX_PLAN_FILE_BYTES:,} (bimanual.limits.MAX_PLAN_FILE_BYTES)"
            )
        try:
            d = json.loads(text)
        except RecursionError:
            raise PlanError(f"{source}: not valid JSON: nested too deeply") from None
        except ValueError as e:  # JSONDecodeError, or an integer of too many digits
            raise PlanError(f"{source}: not valid JSON: {e}") from None
        return cls.from_json(d, source)

    @classmethod
    def load(cls, path: str | Path) -> Plan:
        """Reads the plan file ``path`` (at most :data:`~bimanual.limits.MAX_PLAN_FILE_BYTES`).

        Raises:
            PlanError: the file is missing, unreadable, too large or not a plan.
        """
        from bimanual.io import read_text

        path = Path(path)
        return cls.loads(read_text(path, MAX_PLAN_FILE_BYTES, PlanError, "plan file"), str(path))


def _planner_from_json(value, where: str) -> dict:
    planner = dict(_object(value if value is not None else {}, where))
    for key, types, what in (
        ("name", str, "a string"),
        ("online", bool, "true or false"),
        ("seed", int, "an integer"),
        ("params", dict, "an object"),
    ):
        v = planner.get(key)
        if v is not None and (not isinstance(v, types) or (types is int and isinstance(v, bool))):
            raise PlanError(f"{where}.{key}: must be {what}, got {_short(v)}")
    return planner


def _stats_from_json(value, where: str) -> dict:
    stats = dict(_object(value if value is not None else {}, where))
    for key in ("planning_time_s", "worst_utilisation"):
        if stats.get(key) is not None:
            _number(stats[key], f"{where}.{key}")
    return stats


def _scenario_from_json(value, where: str) -> dict:
    if value is None:
        return {"file": None, "name": "Default"}
    scenario = dict(_object(value, where, "{'file': str | null, 'name': str}"))
    if scenario.get("file") is not None and not isinstance(scenario["file"], str):
        file = _short(scenario["file"])
        raise PlanError(f"{where}.file: must be a file name or null, got {file}")
    if not isinstance(scenario.get("name", "Default"), str):
        raise PlanError(f"{where}.name: must be a scenario name, got {_short(scenario['name'])}")
    return scenario


def _plain(value):
    """JSON-ready copy (numpy scalars and arrays to Python)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def _config_to_json(c: Configuration) -> dict:
    out = {"X_WB": pose_to_json(c.X_WB)}
    for a in ARMS:
        g = c.grasp[a]
        out[a] = None if g is None else {"grasp": g.id, "X_BG": pose_to_json(g.X_BG)}
    out["q_left"] = _list(c.q["left"])
    out["q_right"] = _list(c.q["right"])
    out["stability"] = [
        {
            "operation": cert.operation,
            "u": float(cert.u),
            "w_G": {a: _list(cert.w_G.get(a)) for a in ARMS},
            "tau": {a: _list(cert.tau.get(a)) for a in ARMS},
        }
        for cert in c.stability
    ]
    return out


def _segment_to_json(s: Segment) -> dict:
    out = {"kind": s.kind, "operations": list(s.operations)}
    out.update(_config_to_json(s))
    out["duration_s"] = float(s.duration_s)
    out["intermediate"] = bool(s.intermediate)
    out["path"] = None if s.path is None else {k: _plain(np.asarray(s.path[k], float))
                                               for k in PATH_KEYS}  # fmt: skip
    return out


def _path_from_json(d, where: str) -> dict[str, np.ndarray] | None:
    if d is None:
        return None
    if not isinstance(d, dict) or set(d) != set(PATH_KEYS):
        raise PlanError(f"{where}: field 'path' must be null or {{'t', 'q_left', 'q_right'}}")

    def numbers(v) -> bool:
        return isinstance(v, list) and all(
            isinstance(x, int | float) and not isinstance(x, bool) for x in v
        )

    if not (
        numbers(d["t"])
        and all(isinstance(d[k], list) and all(map(numbers, d[k])) for k in PATH_KEYS[1:])
    ):
        raise PlanError(f"{where}.path: expected lists of numbers")
    try:
        t = np.asarray(d["t"], dtype=float)
        q = {k: np.asarray(d[k], dtype=float) for k in ("q_left", "q_right")}
    except (TypeError, ValueError, OverflowError):
        raise PlanError(f"{where}.path: expected numbers") from None
    if t.ndim != 1 or t.shape[0] < 2:
        raise PlanError(f"{where}.path.t: expected a list of at least 2 times")
    for k, v in q.items():
        if v.shape != (t.shape[0], 7):
            raise PlanError(f"{where}.path.{k}: expected {t.shape[0]} rows of 7 joint positions")
    if not (np.all(np.isfinite(t)) and all(np.all(np.isfinite(v)) for v in q.values())):
        raise PlanError(f"{where}.path: the values must be finite")
    return {"t": t, **q}


def _config_fields(d, where: str) -> dict:
    if not isinstance(d, dict):
        raise PlanError(f"{where}: must be an object")
    for key in ("X_WB", "left", "right", "q_left", "q_right"):
        if key not in d:
            raise PlanError(f"{where}: missing field {key!r}")
    grasp = {}
    for a in ARMS:
        g = d[a]
        if g is None:
            grasp[a] = None
            continue
        if not isinstance(g, dict) or not isinstance(g.get("grasp"), str) or "X_BG" not in g:
            raise PlanError(f"{where}.{a}: must be null or {{'grasp': id, 'X_BG': pose}}")
        grasp[a] = ArmGrasp(g["grasp"], pose_from_json(g["X_BG"], f"{where}.{a}.X_BG"))
    certificates = d.get("stability")
    if certificates is None:
        certificates = []
    if not isinstance(certificates, list):
        raise PlanError(f"{where}.stability: must be a list of certificates")
    stability = []
    for k, cert in enumerate(certificates):
        w = f"{where}.stability[{k}]"
        if not isinstance(cert, dict) or "u" not in cert:
            raise PlanError(f"{w}: must be an object with 'operation', 'u', 'w_G', 'tau'")
        u = _number(cert["u"], f"{w}.u")
        operation = cert.get("operation")
        if operation is not None and not isinstance(operation, str):
            raise PlanError(f"{w}.operation: must be an operation id or null")
        arrays = {}
        for name, n in (("w_G", 6), ("tau", 7)):
            per_arm = cert.get(name)
            if per_arm is None:
                per_arm = {}
            _object(per_arm, f"{w}.{name}", "{'left': [...] | null, 'right': [...] | null}")
            arrays[name] = {
                a: None if per_arm.get(a) is None else _vector(per_arm[a], n, f"{w}.{name}.{a}")
                for a in ARMS
            }
        stability.append(Certificate(operation, u, arrays["w_G"], arrays["tau"]))
    return dict(
        X_WB=pose_from_json(d["X_WB"], f"{where}.X_WB"),
        grasp=grasp,
        q={
            "left": _vector(d["q_left"], 7, f"{where}.q_left"),
            "right": _vector(d["q_right"], 7, f"{where}.q_right"),
        },
        stability=stability,
    )


def _config_from_json(d, where: str) -> Configuration:
    return Configuration(**_config_fields(d, where))


def _segment_from_json(d, where: str) -> Segment:
    fields = _config_fields(d, where)
    kind = d.get("kind")
    if kind not in SEGMENT_KINDS:
        raise PlanError(f"{where}: field 'kind' must be one of {SEGMENT_KINDS}, got {_short(kind)}")
    ops = d.get("operations", [])
    if not isinstance(ops, list) or not all(isinstance(o, str) for o in ops):
        raise PlanError(f"{where}: field 'operations' must be a list of operation ids")
    duration = _number(d.get("duration_s", 0.0), f"{where}: field 'duration_s'")
    if not (np.isfinite(duration) and duration >= 0):
        raise PlanError(f"{where}: field 'duration_s' must be non-negative, got {duration}")
    intermediate = d.get("intermediate", False)
    if not isinstance(intermediate, bool):
        raise PlanError(f"{where}: field 'intermediate' must be true or false")
    return Segment(
        **fields,
        kind=kind,
        operations=list(ops),
        duration_s=duration,
        intermediate=intermediate,
        path=_path_from_json(d.get("path"), where),
    )
