"""Force operations on the board: the task the planner serves, its file format, generators.

Conventions
-----------
Board frame B: origin at the board's centre of mass (its geometric centre: the board is a
uniform box), x along its length L, y along its width W, z along its thickness T. The top
face is z = +T/2; the board occupies |x| <= L/2, |y| <= W/2, |z| <= T/2.

An :class:`Operation` is one force vector of the paper's sequence F = (F_h), h = 1..m
(Sec. III-A): the tool applies force ``force_B`` [N] and a pure moment ``torque_B`` [N m]
to the board at the point ``point_B`` [m], all expressed in B, for ``duration_s`` [s].
Because the vectors are fixed in B they move with the board. A wrench is a 6-vector
``[m; f]`` (moment first, as Drake's SpatialForce); about the COM c the operation's wrench
is

    w_B = [torque_B + point_B x force_B; force_B]             (in B)
    w_W = [R_WB (torque_B + point_B x force_B); R_WB force_B]  (in W, still about c)

since (p - c) x f in W is R_WB (point_B x force_B) when c is B's origin.

A :class:`Task` is the board, the seed that generated it (None for a hand-written task),
the operations in the order they are performed, and free metadata (what generated it).

File format (YAML)
------------------
::

    board: {size_m: [0.60, 0.40, 0.02], mass_kg: 2.4}
    seed: 7
    operations:
      - id: cut0-00
        kind: cut             # cut | drill
        point_B: [0.10, 0.05, 0.01]   # application point, board frame [m]
        force_B: [0.0, 35.0, -12.0]   # force the tool applies to the board [N]
        torque_B: [0.0, 0.0, 0.0]     # [N m]
        duration_s: 1.5

``board`` and ``operations`` are required; ``seed`` may be left out or ``null``. Every
operation needs all six fields shown. Other fields are kept, not checked: extra top-level
fields (the generators write ``kind``, ``generator`` and ``jobs``) become
:attr:`Task.metadata`, extra operation fields :attr:`Operation.metadata`, and both are
written back by :func:`dump_task`. The ``board`` mapping takes exactly ``size_m`` and
``mass_kg``. Numbers may be written ``1e-3`` (YAML 1.2 style) as well as ``1.0e-3``.
Floats are written with ``repr`` precision, so ``loads_task(dump_task(t)) == t``.

Generators (paper Sec. IV)
--------------------------
:func:`generate_cutting` (Task 1), :func:`generate_drilling` (Task 2) and
:func:`generate_combined` (Task 3) draw everything from ``numpy.random.default_rng(seed)``:
the same seed and parameters give the same task. Their models of the tool:

- Cutting: the tool travels along the cut path on the top face at the feed speed v_f
  (default 0.02 m/s), pushing along the path and pressing into the board: the force on
  the board is M (cos(beta) t + sin(beta) (-z_B)), t the unit travel direction in the
  board plane, beta the pressing angle (default 20 deg), M drawn uniformly per force
  vector (the force fluctuates along the cut). A path edge of length l is split into
  n = ceil(l / spacing) equal steps of l / n <= spacing; one operation per step, at the
  step's start point, lasting (l / n) / v_f (0.04 m at 0.02 m/s = 2 s).
- Drilling: the bit pushes into the top face along -z_B with magnitude M drawn per hole,
  and its cutting torque drags the board along with the bit's rotation. A right-hand bit
  turning clockwise seen from above spins about -z_B, so the torque on the board is
  ``torque_B = (0, 0, -tau)`` with tau = 1.0 N m by default (a 6-8 mm bit in pine). One
  operation per hole, lasting ``duration_s`` (default 4 s: 20 mm of pine at 5 mm/s).

Schedules
---------
A schedule gives each operation a time window [start_s, end_s) in the simulation (from a
plan; :func:`sequential_schedule` makes the back-to-back one). Within a window the force
ramps linearly from zero over ``ramp_s`` at the start and back to zero over ``ramp_s`` at
the end (:func:`schedule_lookup`), so the simulated board sees no impulse.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from ..errors import BimanualError, OutputError
from ..io import SafeLoader, atomic_write_text, load_yaml, read_text
from ..limits import MAX_NESTING, MAX_OPERATIONS, MAX_TASK_FILE_BYTES, MAX_YAML_NODES
from .statics import wrench_about_origin

KINDS = ("cut", "drill")
"""Operation kinds."""

TASK_KINDS = ("cutting", "drilling", "combined")
"""Generator kinds of :func:`generate_task` (paper Tasks 1, 2, 3)."""

OPERATION_FIELDS = ("id", "kind", "point_B", "force_B", "torque_B", "duration_s")
TASK_FIELDS = ("board", "seed", "operations")
BOARD_FIELDS = ("size_m", "mass_kg")

POINT_TOLERANCE_M = 1e-9
"""How far a point may lie outside the board and still count as on it [m]."""

DEFAULT_BOARD_SIZE_M = (0.60, 0.40, 0.02)
DEFAULT_BOARD_MASS_KG = 2.4


class TaskError(BimanualError):
    """A task (file, generator parameter or operation) is malformed; the message names the
    file, the operation and the field."""


class ScheduleError(TaskError, ValueError):
    """A schedule of operation time windows is inconsistent with its task or itself."""


# Validation of values ------------------------------------------------------------------


def _number(value, what: str) -> float:
    """``value`` as a finite float, or a TaskError naming ``what``."""
    if isinstance(value, bool | np.bool_) or not isinstance(
        value, int | float | np.integer | np.floating
    ):
        raise TaskError(f"{what} must be a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise TaskError(f"{what} must be finite, got {x}")
    return x


def _vec3(value, what: str) -> np.ndarray:
    """``value`` as a read-only (3,) float array of finite numbers."""
    items = value.tolist() if isinstance(value, np.ndarray) else value
    if not isinstance(items, list | tuple):
        raise TaskError(f"{what} must be a list of 3 numbers, got {value!r}")
    if len(items) != 3:
        raise TaskError(f"{what} must have 3 components, got {len(items)}: {value!r}")
    v = np.array([_number(x, what) for x in items], dtype=float)
    v.setflags(write=False)
    return v


def _text(value: str, what: str) -> str:
    """``value`` if it can be written as UTF-8 (no lone surrogates)."""
    try:
        value.encode("utf-8")
    except UnicodeEncodeError:
        raise TaskError(f"{what}: text that is not valid Unicode: {value!r}") from None
    return value


def _plain(value, what: str, depth: int = 0):
    """``value`` as plain data that both YAML and JSON hold exactly (mappings with string
    keys, lists, strings, integers, finite floats, booleans, None), copied, so that a task
    equals its own round trip through a task file or a plan file; nested at most
    :data:`~bimanual.limits.MAX_NESTING` deep."""
    if depth > MAX_NESTING:
        raise TaskError(f"{what}: metadata nested more than {MAX_NESTING} levels deep")
    if value is None or isinstance(value, bool):
        return value
    if isinstance(value, str):
        return _text(value, what)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        if not math.isfinite(value):
            raise TaskError(f"{what}: metadata numbers must be finite, got {value}")
        return float(value)
    if isinstance(value, np.ndarray):
        return _plain(value.tolist(), what, depth)
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise TaskError(f"{what}: keys must be strings, got {k!r}")
            out[_text(k, what)] = _plain(v, f"{what}.{k}", depth + 1)
        return out
    if isinstance(value, list | tuple):
        return [_plain(v, what, depth + 1) for v in value]
    raise TaskError(
        f"{what}: cannot store a {type(value).__name__} in a task file (write it as a string)"
    )


def _metadata(value, reserved: Sequence[str], what: str) -> dict:
    if not isinstance(value, Mapping):
        raise TaskError(f"{what}: metadata must be a mapping, got {type(value).__name__}")
    for key in value:
        if key in reserved:
            raise TaskError(f"{what}: metadata may not use the field name {key!r}")
    return _plain(value, what)


def _rotation(X_WB) -> np.ndarray:
    """R_WB of a pose given as a (4, 4) array, a (3, 3) rotation, or a RigidTransform."""
    if hasattr(X_WB, "GetAsMatrix4"):
        X_WB = X_WB.GetAsMatrix4()
    X = np.asarray(X_WB, dtype=float)
    if X.shape == (4, 4):
        return X[:3, :3]
    if X.shape == (3, 3):
        return X
    raise ValueError(f"X_WB must be a RigidTransform or a (4, 4) matrix, got shape {X.shape}")


# The data ------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class BoardSpec:
    """The board as the task sees it: a uniform box.

    Attributes:
        size_m: (length L, width W, thickness T) [m], positive; read-only (3,) array.
        mass_kg: mass [kg], positive.
    """

    size_m: np.ndarray = field(default_factory=lambda: np.array(DEFAULT_BOARD_SIZE_M))
    mass_kg: float = DEFAULT_BOARD_MASS_KG

    def __post_init__(self):
        size = _vec3(self.size_m, "board: field 'size_m'")
        if np.any(size <= 0):
            raise TaskError(
                f"board: field 'size_m' must be three positive lengths, got {size.tolist()}"
            )
        mass = _number(self.mass_kg, "board: field 'mass_kg'")
        if mass <= 0:
            raise TaskError(f"board: field 'mass_kg' must be positive, got {mass}")
        object.__setattr__(self, "size_m", size)
        object.__setattr__(self, "mass_kg", mass)

    @property
    def half_extents_m(self) -> np.ndarray:
        """(L/2, W/2, T/2) [m]."""
        return 0.5 * self.size_m

    @property
    def top_z_m(self) -> float:
        """z of the top face in B [m]: +T/2."""
        return 0.5 * float(self.size_m[2])

    def contains(self, p_B, tol: float = POINT_TOLERANCE_M) -> bool:
        """Whether the point p_B [m] lies in the board (on its surface counts), within tol."""
        return bool(np.all(np.abs(np.asarray(p_B, dtype=float)) <= self.half_extents_m + tol))

    def inertia_B(self) -> np.ndarray:
        """(3, 3) rotational inertia about the COM, in B [kg m^2]: m/12 (W^2 + T^2), ..."""
        L, W, T = self.size_m
        m = self.mass_kg
        return np.diag([m / 12 * (W**2 + T**2), m / 12 * (L**2 + T**2), m / 12 * (L**2 + W**2)])

    def __eq__(self, other):
        if not isinstance(other, BoardSpec):
            return NotImplemented
        return bool(np.array_equal(self.size_m, other.size_m)) and self.mass_kg == other.mass_kg

    def __hash__(self):
        return hash((tuple(self.size_m.tolist()), self.mass_kg))


@dataclass(frozen=True, eq=False)
class Operation:
    """One force vector of the task: what the tool does to the board for a while.

    Attributes:
        id: unique name in the task (generators: ``cut<i>-<k>``, ``drill<j>``).
        kind: ``"cut"`` or ``"drill"``.
        point_B: (3,) application point in B [m].
        force_B: (3,) force the tool applies to the board, in B [N].
        torque_B: (3,) pure moment the tool applies to the board, in B [N m] (the drill's
            cutting torque; zero for a cut).
        duration_s: how long the operation takes [s], positive.
        metadata: extra fields of the operation in its file, kept as they are.

    The arrays are read-only.
    """

    id: str
    kind: str
    point_B: np.ndarray
    force_B: np.ndarray
    torque_B: np.ndarray
    duration_s: float
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.id, str) or not self.id:
            raise TaskError(f"operation id must be a non-empty string, got {self.id!r}")
        _text(self.id, "operation id")
        where = f"operation {self.id!r}"
        if self.kind not in KINDS:
            raise TaskError(f"{where}: field 'kind' must be one of {KINDS}, got {self.kind!r}")
        for name in ("point_B", "force_B", "torque_B"):
            object.__setattr__(self, name, _vec3(getattr(self, name), f"{where}: field '{name}'"))
        duration = _number(self.duration_s, f"{where}: field 'duration_s'")
        if duration <= 0:
            raise TaskError(f"{where}: field 'duration_s' must be positive, got {duration}")
        object.__setattr__(self, "duration_s", duration)
        object.__setattr__(
            self, "metadata", _metadata(self.metadata, OPERATION_FIELDS, f"{where}: metadata")
        )

    @property
    def force_N(self) -> float:
        """|force_B| [N]."""
        return float(np.linalg.norm(self.force_B))

    @property
    def torque_N_m(self) -> float:
        """|torque_B| [N m]."""
        return float(np.linalg.norm(self.torque_B))

    def wrench_B(self) -> np.ndarray:
        """(6,) wrench [m; f] on the board about its COM, in B [N m, N]:
        ``[torque_B + point_B x force_B; force_B]``."""
        return wrench_about_origin(self.point_B, self.force_B, self.torque_B)

    def wrench_W(self, X_WB) -> np.ndarray:
        """(6,) wrench [m; f] on the board about its COM, in the world [N m, N], with the
        board at X_WB (a RigidTransform or a (4, 4) matrix): both halves of
        :meth:`wrench_B` rotated by R_WB. The moment is (p - c) x f + torque with p the
        application point and c the COM, both in W."""
        R_WB = _rotation(X_WB)
        w_B = self.wrench_B()
        return np.concatenate([R_WB @ w_B[:3], R_WB @ w_B[3:]])

    def point_W(self, X_WB) -> np.ndarray:
        """(3,) application point in the world [m], with the board at X_WB."""
        if hasattr(X_WB, "GetAsMatrix4"):
            X_WB = X_WB.GetAsMatrix4()
        X = np.asarray(X_WB, dtype=float)
        return X[:3, :3] @ self.point_B + X[:3, 3]

    def __eq__(self, other):
        if not isinstance(other, Operation):
            return NotImplemented
        return (
            self.id == other.id
            and self.kind == other.kind
            and all(
                np.array_equal(getattr(self, n), getattr(other, n))
                for n in ("point_B", "force_B", "torque_B")
            )
            and self.duration_s == other.duration_s
            and self.metadata == other.metadata
        )

    __hash__ = None  # metadata is a dict


@dataclass(frozen=True, eq=False)
class Task:
    """An ordered sequence of force operations on one board.

    Attributes:
        board: the board.
        seed: the generator's seed, or None (a hand-written task).
        operations: the operations, in the order they are performed; at least one, ids
            unique, every point on the board (within :data:`POINT_TOLERANCE_M`).
        metadata: extra top-level fields of the file (the generators write ``kind``: the
            generator kind, ``generator``: its name and parameters, ``jobs``: the shapes
            cut and holes drilled).
    """

    board: BoardSpec
    seed: int | None
    operations: tuple[Operation, ...]
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.board, BoardSpec):
            raise TaskError(f"board must be a BoardSpec, got {type(self.board).__name__}")
        if self.seed is not None and (
            isinstance(self.seed, bool | np.bool_) or not isinstance(self.seed, int | np.integer)
        ):
            raise TaskError(f"field 'seed' must be an integer or null, got {self.seed!r}")
        if self.seed is not None:
            object.__setattr__(self, "seed", int(self.seed))
        ops = tuple(self.operations)
        if not ops:
            raise TaskError("field 'operations': a task needs at least one operation")
        if len(ops) > MAX_OPERATIONS:
            raise TaskError(_too_many(len(ops)))
        first: dict[str, int] = {}
        hx, hy, hz = self.board.half_extents_m
        for i, op in enumerate(ops):
            if not isinstance(op, Operation):
                raise TaskError(f"operation #{i}: expected an Operation, got {type(op).__name__}")
            if op.id in first:
                raise TaskError(
                    f"operation {op.id!r} (#{i}): field 'id': duplicate id, "
                    f"also used by operation #{first[op.id]}"
                )
            first[op.id] = i
            if not self.board.contains(op.point_B):
                raise TaskError(
                    f"operation {op.id!r} (#{i}): field 'point_B' = {op.point_B.tolist()} lies "
                    f"outside the board (|x| <= {hx:g}, |y| <= {hy:g}, |z| <= {hz:g} m)"
                )
        object.__setattr__(self, "operations", ops)
        object.__setattr__(self, "metadata", _metadata(self.metadata, TASK_FIELDS, "task"))

    def __len__(self) -> int:
        return len(self.operations)

    @property
    def kind(self) -> str | None:
        """The generator kind (``metadata['kind']``), None for a hand-written task."""
        return self.metadata.get("kind")

    @property
    def total_duration_s(self) -> float:
        """Sum of the operations' durations [s]."""
        return float(sum(op.duration_s for op in self.operations))

    def index(self, operation_id: str) -> int:
        """Index of the operation ``operation_id``."""
        for i, op in enumerate(self.operations):
            if op.id == operation_id:
                return i
        raise KeyError(operation_id)

    def __eq__(self, other):
        if not isinstance(other, Task):
            return NotImplemented
        return (
            self.board == other.board
            and self.seed == other.seed
            and self.operations == other.operations
            and self.metadata == other.metadata
        )

    __hash__ = None


# Reading and writing -------------------------------------------------------------------


class _Loader(SafeLoader):
    """The safe YAML loader (libyaml's C parser where PyYAML has it) that also reads YAML
    1.2 floats without a dot (``1e-3``) as numbers and reads dates as strings (a task
    holds only what JSON holds too, so that a plan file can carry it)."""


class _Dumper(yaml.SafeDumper):
    """SafeDumper that quotes the strings :class:`_Loader` would read as floats (``1e5``)."""


_Loader.yaml_implicit_resolvers = {
    first: [(tag, regexp) for tag, regexp in resolvers if tag != "tag:yaml.org,2002:timestamp"]
    for first, resolvers in SafeLoader.yaml_implicit_resolvers.items()
}
for _cls in (_Loader, _Dumper):
    _cls.add_implicit_resolver(
        "tag:yaml.org,2002:float",
        re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
        list("-+0123456789"),
    )


def _too_many(n: int) -> str:
    return (
        f"field 'operations': {n} operations, more than the limit of {MAX_OPERATIONS} "
        "(bimanual.limits.MAX_OPERATIONS)"
    )


def _check_size(raw, source: str) -> None:
    """At most MAX_YAML_NODES values nested at most MAX_NESTING deep, aliases (shared
    objects) counted each time (iterative: data from JSON is not checked otherwise)."""
    n, stack = 0, [(raw, 0)]
    while stack:
        value, depth = stack.pop()
        n += 1
        if n > MAX_YAML_NODES:
            raise TaskError(f"{source}: more than {MAX_YAML_NODES:,} values in the task")
        if depth > MAX_NESTING:
            raise TaskError(f"{source}: the task is nested more than {MAX_NESTING} levels deep")
        if isinstance(value, dict):
            stack.extend((v, depth + 1) for v in value.values())
        elif isinstance(value, list):
            stack.extend((v, depth + 1) for v in value)


def loads_task(text: str, source: str = "<string>") -> Task:
    """Parses a task from YAML ``text``; ``source`` names it in error messages.

    The text may hold at most :data:`~bimanual.limits.MAX_TASK_FILE_BYTES` characters and,
    with every alias expanded, :data:`~bimanual.limits.MAX_YAML_NODES` values nested at
    most :data:`~bimanual.limits.MAX_NESTING` deep (checked before it is built, so an
    alias bomb is refused at once, :func:`bimanual.io.load_yaml`).

    Raises:
        TaskError: not YAML, over a limit, or a field is missing or wrong: an unknown
            kind, a non-finite number, a vector without 3 components, a point outside the
            board, a duration <= 0, duplicate ids, a board size or mass <= 0, no
            operations, more than :data:`~bimanual.limits.MAX_OPERATIONS`. The message
            names ``source``, the operation (its id, or its index ``#i`` when it has
            none) and the field.
    """
    if not isinstance(text, str):
        raise TaskError(f"{source}: expected YAML text, got {type(text).__name__}")
    if len(text) > MAX_TASK_FILE_BYTES:
        raise TaskError(
            f"{source}: {len(text):,} characters, more than the limit of "
            f"{MAX_TASK_FILE_BYTES:,} (bimanual.limits.MAX_TASK_FILE_BYTES)"
        )
    raw = load_yaml(
        text,
        _Loader,
        source=source,
        error=TaskError,
        max_nodes=MAX_YAML_NODES,
        max_depth=MAX_NESTING,
        max_chars=MAX_TASK_FILE_BYTES,
    )
    return task_from_data(raw, source)


def task_from_data(raw, source: str = "<data>") -> Task:
    """A task from plain data: the mapping a task file holds (the ``task`` field of a
    plan file); the checks of :func:`loads_task`.

    Raises:
        TaskError: as :func:`loads_task`.
    """
    if not isinstance(raw, dict):
        raise TaskError(
            f"{source}: expected a mapping with fields {list(TASK_FIELDS)}, "
            f"got {type(raw).__name__}"
        )
    _check_size(raw, source)
    for name in ("board", "operations"):
        if name not in raw:
            raise TaskError(f"{source}: missing field '{name}'")

    board_raw = raw["board"]
    if not isinstance(board_raw, dict):
        raise TaskError(f"{source}: field 'board' must be a mapping with {list(BOARD_FIELDS)}")
    for key in board_raw:
        if key not in BOARD_FIELDS:
            raise TaskError(
                f"{source}: unknown field 'board.{key}' (expected {list(BOARD_FIELDS)})"
            )
    for name in BOARD_FIELDS:
        if name not in board_raw:
            raise TaskError(f"{source}: missing field 'board.{name}'")

    ops_raw = raw["operations"]
    if not isinstance(ops_raw, list):
        raise TaskError(f"{source}: field 'operations' must be a list of operations")
    if not ops_raw:
        raise TaskError(f"{source}: field 'operations': a task needs at least one operation")
    if len(ops_raw) > MAX_OPERATIONS:
        raise TaskError(f"{source}: {_too_many(len(ops_raw))}")

    try:
        board = BoardSpec(size_m=board_raw["size_m"], mass_kg=board_raw["mass_kg"])
        operations = []
        for i, op_raw in enumerate(ops_raw):
            if not isinstance(op_raw, dict):
                raise TaskError(f"operation #{i}: expected a mapping, got {op_raw!r:.60}")
            if "id" not in op_raw:
                raise TaskError(f"operation #{i}: missing field 'id'")
            op_id = op_raw["id"]
            if not isinstance(op_id, str) or not op_id:
                raise TaskError(f"operation #{i}: field 'id' must be a non-empty string")
            for name in OPERATION_FIELDS:
                if name not in op_raw:
                    raise TaskError(f"operation {op_id!r} (#{i}): missing field '{name}'")
            try:
                operation = Operation(
                    **{name: op_raw[name] for name in OPERATION_FIELDS},
                    metadata={k: v for k, v in op_raw.items() if k not in OPERATION_FIELDS},
                )
            except TaskError as e:  # name the operation by id and index
                plain = f"operation {op_id!r}: "
                message = str(e)
                if message.startswith(plain):
                    message = f"operation {op_id!r} (#{i}): " + message[len(plain) :]
                raise TaskError(message) from None
            operations.append(operation)
        return Task(
            board=board,
            seed=raw.get("seed"),
            operations=tuple(operations),
            metadata={k: v for k, v in raw.items() if k not in TASK_FIELDS},
        )
    except TaskError as e:
        raise TaskError(f"{source}: {e}") from None


def load_task(path: str | Path) -> Task:
    """Reads the task file ``path`` (at most :data:`~bimanual.limits.MAX_TASK_FILE_BYTES`;
    see :func:`loads_task` for the checks)."""
    path = Path(path)
    text = read_text(path, MAX_TASK_FILE_BYTES, TaskError, what="task file")
    return loads_task(text, source=str(path))


def task_to_data(task: Task) -> dict:
    """The task as plain data (what its file holds, in the same order):
    ``task_from_data(task_to_data(task)) == task``."""
    return {
        "board": {"size_m": task.board.size_m.tolist(), "mass_kg": task.board.mass_kg},
        "seed": task.seed,
        **{k: _plain(v, "metadata") for k, v in task.metadata.items()},
        "operations": [
            {
                "id": op.id,
                "kind": op.kind,
                "point_B": op.point_B.tolist(),
                "force_B": op.force_B.tolist(),
                "torque_B": op.torque_B.tolist(),
                "duration_s": op.duration_s,
                **{k: _plain(v, "metadata") for k, v in op.metadata.items()},
            }
            for op in task.operations
        ],
    }


def _flow(value) -> str:
    """A list of numbers in YAML flow style on one line (floats with repr precision)."""
    text = yaml.dump(value, Dumper=_Dumper, default_flow_style=True, sort_keys=False, width=2**31)
    return text.strip()


def _block(key: str, value, indent: str, first: str | None = None) -> list[str]:
    """``key: value`` in YAML block style, as lines indented by ``indent`` (the first
    line by ``first``): any scalar (a multi-line or oddly quoted string too) or
    collection, as PyYAML writes it, which its reader reads back exactly."""
    text = yaml.dump(
        {key: value},
        Dumper=_Dumper,
        default_flow_style=None if isinstance(value, dict | list) and value else False,
        sort_keys=False,
        width=100,
    )  # non-ASCII escaped: PyYAML's emitter garbles some characters written raw (U+0085)
    lines = [indent + line if line else line for line in text.rstrip("\n").split("\n")]
    if first is not None:
        lines[0] = first + lines[0][len(indent) :]
    return lines


def dump_task(task: Task) -> str:
    """The YAML text of ``task`` (the format of the module docstring); exact round trip."""
    counts = {k: sum(op.kind == k for op in task.operations) for k in KINDS}
    lines = [
        f"# bimanual task: {len(task)} operations "
        f"({', '.join(f'{n} {k}' for k, n in counts.items())}), "
        f"{task.total_duration_s:g} s in all.",
        "# Board frame B at the board's centre of mass, x along the length, z up through the",
        "# top face; point_B [m], force_B [N], torque_B [N m]: what the tool applies to the",
        "# board, in B; duration_s [s].",
        "board: " + _flow({"size_m": task.board.size_m.tolist(), "mass_kg": task.board.mass_kg}),
        *_block("seed", task.seed, ""),
    ]
    for key, value in task.metadata.items():
        lines += _block(key, value, "")
    lines.append("operations:")
    for op in task.operations:
        lines += [
            *_block("id", op.id, "    ", first="  - "),
            *_block("kind", op.kind, "    "),
            f"    point_B: {_flow(op.point_B.tolist())}",
            f"    force_B: {_flow(op.force_B.tolist())}",
            f"    torque_B: {_flow(op.torque_B.tolist())}",
            *_block("duration_s", op.duration_s, "    "),
        ]
        for key, value in op.metadata.items():
            lines += _block(key, value, "    ")
    return "\n".join(lines) + "\n"


def save_task(task: Task, path: str | Path) -> Path:
    """Writes ``task`` to ``path`` atomically (whole or not at all).

    Raises:
        OutputError: ``path`` is a folder or cannot be written.
    """
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{path}: is a folder, not a task file")
    return atomic_write_text(path, dump_task(task))


# Generators ----------------------------------------------------------------------------

DEFAULT_SPACING_M = 0.04
DEFAULT_MARGIN_M = 0.08
DEFAULT_PRESSING_ANGLE_DEG = 20.0
DEFAULT_FEED_SPEED_M_S = 0.02
DEFAULT_MIN_SIDE_M = 0.08
DEFAULT_MIN_AREA_M2 = 0.003
DEFAULT_DRILL_TORQUE_N_M = 1.0
DEFAULT_DRILL_DURATION_S = 4.0
DEFAULT_MIN_HOLE_DISTANCE_M = 0.05
DEFAULT_CUT_LENGTH_RANGE_M = (0.16, 0.30)
_MAX_TRIES = 10_000


def _rng(seed) -> np.random.Generator:
    if isinstance(seed, bool | np.bool_) or not isinstance(seed, int | np.integer) or seed < 0:
        raise TaskError(f"seed must be a non-negative integer, got {seed!r}")
    return np.random.default_rng(int(seed))


def _positive(value, name: str) -> float:
    x = _number(value, f"parameter '{name}'")
    if x <= 0:
        raise TaskError(f"parameter '{name}' must be positive, got {x}")
    return x


def _non_negative(value, name: str) -> float:
    x = _number(value, f"parameter '{name}'")
    if x < 0:
        raise TaskError(f"parameter '{name}' must be non-negative, got {x}")
    return x


def _range(value, name: str, lower: float = 0.0) -> tuple[float, float]:
    try:
        lo, hi = value
    except (TypeError, ValueError):
        raise TaskError(f"parameter '{name}' must be a pair (low, high), got {value!r}") from None
    lo, hi = _number(lo, f"parameter '{name}'"), _number(hi, f"parameter '{name}'")
    if not lower < lo <= hi:
        raise TaskError(f"parameter '{name}' must satisfy {lower} < low <= high, got {value!r}")
    return lo, hi


def _region(board: BoardSpec, margin_m: float) -> np.ndarray:
    """Half extents (hx, hy) [m] of the part of the top face at least margin_m inside."""
    margin = _non_negative(margin_m, "margin_m")
    h = board.half_extents_m[:2] - margin
    if np.any(h <= 0):
        raise TaskError(
            f"parameter 'margin_m' = {margin} m leaves no room on a "
            f"{board.size_m[0]:g} x {board.size_m[1]:g} m board"
        )
    return h


def _uniform_xy(rng: np.random.Generator, h: np.ndarray) -> np.ndarray:
    return rng.uniform(-h, h)


def _sample_triangle(rng, h, min_side_m: float, min_area_m2: float) -> np.ndarray:
    """(3, 2) vertices drawn uniformly in the region |x| <= hx, |y| <= hy, redrawn until
    every side is >= min_side_m and the area >= min_area_m2."""
    for _ in range(_MAX_TRIES):
        V = np.array([_uniform_xy(rng, h) for _ in range(3)])
        sides = np.linalg.norm(V - np.roll(V, -1, axis=0), axis=1)
        e1, e2 = V[1] - V[0], V[2] - V[0]
        area = 0.5 * abs(e1[0] * e2[1] - e1[1] * e2[0])
        if sides.min() >= min_side_m and area >= min_area_m2:
            return V
    raise TaskError(
        f"no triangle with sides >= {min_side_m} m and area >= {min_area_m2} m^2 fits in "
        f"{2 * h[0]:g} x {2 * h[1]:g} m (board minus margins)"
    )


def _sample_segment(rng, h, length_range_m: tuple[float, float]) -> np.ndarray:
    """(2, 2) start and end of a straight cut: a uniform start point in the region, a
    uniform direction and a uniform length in the range, redrawn until the end is inside."""
    for _ in range(_MAX_TRIES):
        a = _uniform_xy(rng, h)
        angle = rng.uniform(-np.pi, np.pi)
        length = rng.uniform(*length_range_m)
        b = a + length * np.array([np.cos(angle), np.sin(angle)])
        if np.all(np.abs(b) <= h):
            return np.array([a, b])
    raise TaskError(
        f"no straight cut of length {length_range_m} m fits in {2 * h[0]:g} x {2 * h[1]:g} m"
    )


def _sample_holes(rng, h, n: int, min_distance_m: float) -> np.ndarray:
    """(n, 2) hole centres uniform in the region, each >= min_distance_m from the others
    (sequential rejection)."""
    holes: list[np.ndarray] = []
    while len(holes) < n:
        for _ in range(_MAX_TRIES):
            p = _uniform_xy(rng, h)
            if all(np.linalg.norm(p - q) >= min_distance_m for q in holes):
                holes.append(p)
                break
        else:
            raise TaskError(
                f"cannot place {n} holes {min_distance_m} m apart in "
                f"{2 * h[0]:g} x {2 * h[1]:g} m (board minus margins)"
            )
    return np.array(holes).reshape(n, 2)


def _cut_operations(
    name: str,
    path_xy: np.ndarray,
    closed: bool,
    rng: np.random.Generator,
    z: float,
    spacing_m: float,
    force_range_N: tuple[float, float],
    pressing_angle_rad: float,
    feed_speed_m_s: float,
) -> list[Operation]:
    """The force vectors of one cut along the polyline ``path_xy`` (closed: back to the
    first vertex), on the plane z; see the module docstring for the model."""
    starts = path_xy if closed else path_xy[:-1]
    ends = np.roll(path_xy, -1, axis=0) if closed else path_xy[1:]
    points, directions, steps = [], [], []
    for a, b in zip(starts, ends, strict=True):
        length = float(np.linalg.norm(b - a))
        n = max(1, math.ceil(length / spacing_m - 1e-9))
        t = (b - a) / length
        for k in range(n):
            points.append(a + (k / n) * (b - a))
            directions.append(t)
            steps.append(length / n)
    width = max(2, len(str(len(points) - 1)))
    c, s = math.cos(pressing_angle_rad), math.sin(pressing_angle_rad)
    magnitudes = rng.uniform(*force_range_N, size=len(points))
    ops = []
    for k, (p, t, step, M) in enumerate(zip(points, directions, steps, magnitudes, strict=True)):
        force = M * np.array([c * t[0], c * t[1], -s])
        ops.append(
            Operation(
                id=f"{name}-{k:0{width}d}",
                kind="cut",
                point_B=np.array([p[0], p[1], z]),
                force_B=force,
                torque_B=np.zeros(3),
                duration_s=step / feed_speed_m_s,
            )
        )
    return ops


def _drill_operation(
    name: str, p_xy, z: float, magnitude_N: float, torque_N_m: float, duration_s: float
) -> Operation:
    return Operation(
        id=name,
        kind="drill",
        point_B=np.array([p_xy[0], p_xy[1], z]),
        force_B=np.array([0.0, 0.0, -magnitude_N]),
        torque_B=np.array([0.0, 0.0, -torque_N_m]),
        duration_s=duration_s,
    )


def _xyz(points_xy, z: float) -> list:
    P = np.atleast_2d(np.asarray(points_xy, dtype=float))
    return np.column_stack([P, np.full(len(P), z)]).tolist()


def _board(board) -> BoardSpec:
    if not isinstance(board, BoardSpec):
        raise TaskError(f"parameter 'board' must be a BoardSpec, got {type(board).__name__}")
    return board


def _count(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
        raise TaskError(f"parameter '{name}' must be a non-negative integer, got {value!r}")
    return int(value)


def generate_cutting(
    seed: int,
    board: BoardSpec | None = None,
    n_triangles: int = 1,
    spacing_m: float = DEFAULT_SPACING_M,
    margin_m: float = DEFAULT_MARGIN_M,
    force_range_N: tuple[float, float] = (30.0, 60.0),
    pressing_angle_deg: float = DEFAULT_PRESSING_ANGLE_DEG,
    feed_speed_m_s: float = DEFAULT_FEED_SPEED_M_S,
    min_side_m: float = DEFAULT_MIN_SIDE_M,
    min_area_m2: float = DEFAULT_MIN_AREA_M2,
) -> Task:
    """Task 1, random cutting: randomly sized triangles cut along their three edges.

    Each triangle's vertices are drawn uniformly on the top face at least ``margin_m``
    inside the board's edges, redrawn until every side is at least ``min_side_m`` [m] and
    the area at least ``min_area_m2`` [m^2] (no slivers). The tool goes round the
    triangle from its first vertex; the path is discretised as in the module docstring
    (steps <= ``spacing_m`` [m], one force vector per step, magnitude uniform in
    ``force_range_N`` [N] per force vector, pressing angle ``pressing_angle_deg``, feed
    speed ``feed_speed_m_s`` [m/s]). Ids ``cut<i>-<k>``: triangle i, point k (two digits
    or more). Triangles are cut one after the other.

    With the default 0.60 x 0.40 m board one triangle gives about 10-30 operations.
    """
    rng = _rng(seed)
    board = _board(board if board is not None else BoardSpec())
    n_triangles = _count(n_triangles, "n_triangles")
    if n_triangles < 1:
        raise TaskError("parameter 'n_triangles' must be at least 1")
    spacing = _positive(spacing_m, "spacing_m")
    forces = _range(force_range_N, "force_range_N")
    angle = _number(pressing_angle_deg, "parameter 'pressing_angle_deg'")
    if not 0 <= angle < 90:
        raise TaskError(f"parameter 'pressing_angle_deg' must be in [0, 90), got {angle}")
    feed = _positive(feed_speed_m_s, "feed_speed_m_s")
    min_side = _positive(min_side_m, "min_side_m")
    min_area = _positive(min_area_m2, "min_area_m2")
    h = _region(board, margin_m)
    z = board.top_z_m

    operations, jobs = [], []
    for i in range(n_triangles):
        V = _sample_triangle(rng, h, min_side, min_area)
        operations += _cut_operations(
            f"cut{i}", V, True, rng, z, spacing, forces, math.radians(angle), feed
        )
        jobs.append(
            {"name": f"cut{i}", "kind": "cut", "shape": "triangle", "vertices_B": _xyz(V, z)}
        )
    generator = {
        "name": "generate_cutting",
        "n_triangles": n_triangles,
        "spacing_m": spacing,
        "margin_m": float(margin_m),
        "force_range_N": list(forces),
        "pressing_angle_deg": angle,
        "feed_speed_m_s": feed,
        "min_side_m": min_side,
        "min_area_m2": min_area,
    }
    return Task(
        board,
        int(seed),
        tuple(operations),
        {"kind": "cutting", "generator": generator, "jobs": jobs},
    )


def generate_drilling(
    seed: int,
    board: BoardSpec | None = None,
    n_holes: int = 5,
    margin_m: float = DEFAULT_MARGIN_M,
    force_range_N: tuple[float, float] = (15.0, 20.0),
    torque_N_m: float = DEFAULT_DRILL_TORQUE_N_M,
    duration_s: float = DEFAULT_DRILL_DURATION_S,
    min_distance_m: float = DEFAULT_MIN_HOLE_DISTANCE_M,
) -> Task:
    """Task 2, random drilling: ``n_holes`` holes at random points of the top face.

    Hole centres are uniform on the top face at least ``margin_m`` [m] inside the edges
    and at least ``min_distance_m`` [m] apart. Each hole is one operation (ids
    ``drill<j>``): force (0, 0, -M) with M uniform in ``force_range_N`` [N], torque
    (0, 0, -``torque_N_m``) [N m] (the module docstring gives the sign), lasting
    ``duration_s`` [s].
    """
    rng = _rng(seed)
    board = _board(board if board is not None else BoardSpec())
    n_holes = _count(n_holes, "n_holes")
    if n_holes < 1:
        raise TaskError("parameter 'n_holes' must be at least 1")
    forces = _range(force_range_N, "force_range_N")
    torque = _non_negative(torque_N_m, "torque_N_m")
    duration = _positive(duration_s, "duration_s")
    min_distance = _number(min_distance_m, "parameter 'min_distance_m'")
    h = _region(board, margin_m)
    z = board.top_z_m

    holes = _sample_holes(rng, h, n_holes, min_distance)
    magnitudes = rng.uniform(*forces, size=n_holes)
    operations = [
        _drill_operation(f"drill{j}", p, z, M, torque, duration)
        for j, (p, M) in enumerate(zip(holes, magnitudes, strict=True))
    ]
    jobs = [
        {"name": f"drill{j}", "kind": "drill", "shape": "hole", "point_B": _xyz(p, z)[0]}
        for j, p in enumerate(holes)
    ]
    generator = {
        "name": "generate_drilling",
        "n_holes": n_holes,
        "margin_m": float(margin_m),
        "force_range_N": list(forces),
        "torque_N_m": torque,
        "duration_s": duration,
        "min_distance_m": min_distance,
    }
    return Task(
        board,
        int(seed),
        tuple(operations),
        {"kind": "drilling", "generator": generator, "jobs": jobs},
    )


def _job_order(n_cuts: int, n_drills: int, order: str, rng) -> list[tuple[str, int]]:
    jobs = []
    if order == "interleaved":
        for k in range(max(n_cuts, n_drills)):
            if k < n_cuts:
                jobs.append(("cut", k))
            if k < n_drills:
                jobs.append(("drill", k))
    elif order == "random":
        jobs = [("cut", k) for k in range(n_cuts)] + [("drill", k) for k in range(n_drills)]
        jobs = [jobs[i] for i in rng.permutation(len(jobs))]
    else:
        raise TaskError(f"parameter 'order' must be 'interleaved' or 'random', got {order!r}")
    return jobs


def generate_combined(
    seed: int,
    board: BoardSpec | None = None,
    n_cuts: int = 3,
    n_drills: int = 2,
    order: str = "interleaved",
    spacing_m: float = DEFAULT_SPACING_M,
    margin_m: float = DEFAULT_MARGIN_M,
    cut_length_range_m: tuple[float, float] = DEFAULT_CUT_LENGTH_RANGE_M,
    cut_force_range_N: tuple[float, float] = (30.0, 60.0),
    drill_force_range_N: tuple[float, float] = (15.0, 20.0),
    pressing_angle_deg: float = DEFAULT_PRESSING_ANGLE_DEG,
    feed_speed_m_s: float = DEFAULT_FEED_SPEED_M_S,
    torque_N_m: float = DEFAULT_DRILL_TORQUE_N_M,
    drill_duration_s: float = DEFAULT_DRILL_DURATION_S,
    min_hole_distance_m: float = DEFAULT_MIN_HOLE_DISTANCE_M,
) -> Task:
    """Task 3, combined: ``n_cuts`` cutting jobs and ``n_drills`` drilling jobs.

    A cutting job here is one straight cut (a start point uniform on the top face within
    the margins, a uniform direction, a length uniform in ``cut_length_range_m`` [m], its
    end within the margins too), discretised like a triangle edge of
    :func:`generate_cutting` with magnitudes in ``cut_force_range_N``; a drilling job is
    one hole as in :func:`generate_drilling`, magnitude in ``drill_force_range_N``. Jobs
    run in ``order``: ``"interleaved"`` (default: cut0, drill0, cut1, drill1, cut2, so
    the force changes kind at every job) or ``"random"`` (a seeded permutation). Ids
    ``cut<i>-<k>`` and ``drill<j>``. With the defaults a task has about 14-26 operations.

    Draws: all cut segments, then all holes, then the job order, then the magnitudes
    job by job.
    """
    rng = _rng(seed)
    board = _board(board if board is not None else BoardSpec())
    n_cuts = _count(n_cuts, "n_cuts")
    n_drills = _count(n_drills, "n_drills")
    if n_cuts + n_drills < 1:
        raise TaskError("parameters 'n_cuts' + 'n_drills' must be at least 1")
    spacing = _positive(spacing_m, "spacing_m")
    lengths = _range(cut_length_range_m, "cut_length_range_m")
    cut_forces = _range(cut_force_range_N, "cut_force_range_N")
    drill_forces = _range(drill_force_range_N, "drill_force_range_N")
    angle = _number(pressing_angle_deg, "parameter 'pressing_angle_deg'")
    if not 0 <= angle < 90:
        raise TaskError(f"parameter 'pressing_angle_deg' must be in [0, 90), got {angle}")
    feed = _positive(feed_speed_m_s, "feed_speed_m_s")
    torque = _non_negative(torque_N_m, "torque_N_m")
    drill_duration = _positive(drill_duration_s, "drill_duration_s")
    min_distance = _number(min_hole_distance_m, "parameter 'min_hole_distance_m'")
    h = _region(board, margin_m)
    z = board.top_z_m

    segments = [_sample_segment(rng, h, lengths) for _ in range(n_cuts)]
    holes = _sample_holes(rng, h, n_drills, min_distance) if n_drills else np.zeros((0, 2))
    operations, jobs = [], []
    for kind, k in _job_order(n_cuts, n_drills, order, rng):
        if kind == "cut":
            operations += _cut_operations(
                f"cut{k}",
                segments[k],
                False,
                rng,
                z,
                spacing,
                cut_forces,
                math.radians(angle),
                feed,
            )
            jobs.append(
                {
                    "name": f"cut{k}",
                    "kind": "cut",
                    "shape": "line",
                    "vertices_B": _xyz(segments[k], z),
                }
            )
        else:
            M = rng.uniform(*drill_forces)
            operations.append(_drill_operation(f"drill{k}", holes[k], z, M, torque, drill_duration))
            jobs.append(
                {
                    "name": f"drill{k}",
                    "kind": "drill",
                    "shape": "hole",
                    "point_B": _xyz(holes[k], z)[0],
                }
            )
    generator = {
        "name": "generate_combined",
        "n_cuts": n_cuts,
        "n_drills": n_drills,
        "order": order,
        "spacing_m": spacing,
        "margin_m": float(margin_m),
        "cut_length_range_m": list(lengths),
        "cut_force_range_N": list(cut_forces),
        "drill_force_range_N": list(drill_forces),
        "pressing_angle_deg": angle,
        "feed_speed_m_s": feed,
        "torque_N_m": torque,
        "drill_duration_s": drill_duration,
        "min_hole_distance_m": min_distance,
    }
    return Task(
        board,
        int(seed),
        tuple(operations),
        {"kind": "combined", "generator": generator, "jobs": jobs},
    )


_GENERATORS = {
    "cutting": generate_cutting,
    "drilling": generate_drilling,
    "combined": generate_combined,
}


def generate_task(kind: str, seed: int, **kwargs) -> Task:
    """The generator of ``kind`` (one of :data:`TASK_KINDS`) called with ``seed`` and
    ``kwargs``."""
    if kind not in _GENERATORS:
        raise TaskError(f"unknown task kind {kind!r}; expected one of {TASK_KINDS}")
    return _GENERATORS[kind](seed, **kwargs)


# Schedules -----------------------------------------------------------------------------


def sequential_schedule(
    task: Task, start_s: float = 0.0, gap_s: float = 0.0
) -> list[tuple[float, float]]:
    """Back-to-back windows: operation h runs for its duration_s, ``gap_s`` [s] after
    operation h - 1 ends; the first starts at ``start_s`` [s]."""
    t = float(start_s)
    windows = []
    for op in task.operations:
        windows.append((t, t + op.duration_s))
        t += op.duration_s + float(gap_s)
    return windows


def validate_schedule(
    schedule: Sequence[Sequence[float]], n_operations: int, ramp_s: float = 0.0
) -> np.ndarray:
    """Checks a schedule and returns it as an (n, 2) array of [start_s, end_s] [s].

    Requires one window per operation, finite times, 0 <= start < end, windows sorted and
    not overlapping (end_h <= start_{h+1}), and room for both ramps: 2 ramp_s <= end - start.

    Raises:
        ScheduleError: naming the window that breaks a rule.
    """
    ramp = float(ramp_s)
    if not (math.isfinite(ramp) and ramp >= 0):
        raise ScheduleError(f"ramp_s must be non-negative, got {ramp_s}")
    try:
        S = np.asarray(schedule, dtype=float)
    except (TypeError, ValueError):
        raise ScheduleError("schedule must be a list of (start_s, end_s) pairs") from None
    if S.size == 0:
        S = S.reshape(0, 2)
    if S.ndim != 2 or S.shape[1] != 2:
        raise ScheduleError(f"schedule must be a list of (start_s, end_s) pairs, shape {S.shape}")
    if len(S) != n_operations:
        raise ScheduleError(f"schedule has {len(S)} windows for {n_operations} operations")
    for h, (start, end) in enumerate(S):
        if not (math.isfinite(start) and math.isfinite(end)):
            raise ScheduleError(f"window #{h} ({start}, {end}): times must be finite")
        if start < 0:
            raise ScheduleError(f"window #{h} ({start}, {end}): start must be >= 0")
        if end <= start:
            raise ScheduleError(f"window #{h} ({start}, {end}): end must be after start")
        if 2 * ramp > end - start + 1e-12:
            raise ScheduleError(
                f"window #{h} ({start}, {end}): too short for two ramps of {ramp} s"
            )
        if h > 0 and start < S[h - 1, 1]:
            raise ScheduleError(
                f"window #{h} ({start}, {end}) starts before window #{h - 1} ends "
                f"({S[h - 1, 1]}): windows must be sorted and not overlap"
            )
    S.setflags(write=False)
    return S


def schedule_lookup(schedule: np.ndarray, t: float, ramp_s: float = 0.0) -> tuple[int, float]:
    """The operation active at time t [s] and its force scale.

    Returns ``(h, s)``: h the index whose window [start, end) contains t, or -1; s in
    [0, 1] the ramp factor ``min(1, (t - start) / ramp_s, (end - t) / ramp_s)`` (1 when
    ramp_s = 0), 0 when no operation is active.
    """
    h = int(np.searchsorted(schedule[:, 0], t, side="right")) - 1
    if h < 0 or t >= schedule[h, 1]:
        return -1, 0.0
    if ramp_s <= 0:
        return h, 1.0
    start, end = schedule[h]
    return h, float(np.clip(min((t - start) / ramp_s, (end - t) / ramp_s), 0.0, 1.0))


# Display -------------------------------------------------------------------------------


def task_table(task: Task) -> str:
    """A fixed-width table of the operations, one per line, under a header line with the
    board, the seed and the totals.

    Columns: index, id, kind, point_B [mm], |F| [N], force_B components [N], |tau| [N m],
    duration [s], start [s] (back to back from 0).
    """
    L, W, T = 1e3 * task.board.size_m
    counts = {k: sum(op.kind == k for op in task.operations) for k in KINDS}
    head = (
        f"board {L:g} x {W:g} x {T:g} mm, {task.board.mass_kg:g} kg | "
        f"seed {task.seed if task.seed is not None else '-'} | "
        f"{task.kind or 'hand-written'} | {len(task)} operations "
        f"({', '.join(f'{n} {k}' for k, n in counts.items())}) | "
        f"total {task.total_duration_s:.2f} s"
    )
    idw = max(2, *(len(op.id) for op in task.operations))
    cols = (
        f"{'#':>3}  {'id':<{idw}}  {'kind':<5}"
        f"{'x [mm]':>9}{'y [mm]':>9}{'z [mm]':>9}"
        f"{'|F| [N]':>10}{'Fx [N]':>9}{'Fy [N]':>9}{'Fz [N]':>9}"
        f"{'|tau| [N m]':>13}{'dur [s]':>9}{'start [s]':>11}"
    )
    lines = [head, cols, "-" * len(cols)]
    t = 0.0
    for h, op in enumerate(task.operations):
        x, y, z = 1e3 * op.point_B
        fx, fy, fz = op.force_B
        lines.append(
            f"{h:>3}  {op.id:<{idw}}  {op.kind:<5}"
            f"{x:>9.1f}{y:>9.1f}{z:>9.1f}"
            f"{op.force_N:>10.2f}{fx:>9.2f}{fy:>9.2f}{fz:>9.2f}"
            f"{op.torque_N_m:>13.3f}{op.duration_s:>9.2f}{t:>11.2f}"
        )
        t += op.duration_s
    return "\n".join(lines)
