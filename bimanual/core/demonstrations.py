"""End-effector demonstrations: a seeded synthetic model of human reaching, and a loader.

The paper fits its global path generator (Sec. III-E) to ten demonstrations recorded on
the real robot. The project ships none: :func:`synthetic_demonstrations` generates ten
**synthetic** reach-and-transport motions from a documented, seeded model of human
reaching, and :func:`load_demonstration` reads recorded ones from CSV or NPZ files.

A demonstration is the pose X_WG(t) of an end-effector (gripper TCP frame G) in a world
frame W (z up), sampled at increasing times t:

    t         (T,)    [s]
    p_WG      (T, 3)  [m]     position of G in W
    quat_WG   (T, 4)  [-]     unit quaternion (w, x, y, z) of the rotation R_WG

Synthetic model of human reaching
---------------------------------
Each motion runs from a start pose X_0 to a goal pose X_1 over a duration T with the
normalised time tau = t / T in [0, 1]:

- Transport: minimum-jerk position profile (Flash & Hogan 1985),
  p(tau) = p_0 + (p_1 - p_0) s(tau), s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5, which starts
  and ends at rest with zero acceleration.
- Lift: a bell-shaped vertical offset h b(tau) e_z with b(tau) = 64 tau^3 (1 - tau)^3
  (peak 1 at tau = 0.5; value, slope and curvature zero at both ends), so the hand clears
  the table mid-motion; h ~ U(lift_height_m).
- Lateral curvature: c b(tau) e_lat with e_lat the horizontal unit vector perpendicular
  to the transport direction and c ~ N(0, lateral_curvature_m^2): the slight bow of
  real reaching paths.
- Via-point offset: a random offset v ~ N(0, via_offset_m^2 I) reached at a random time
  tau_v ~ U(via_time) through the bump beta(tau) = tau^a (1 - tau)^b / (tau_v^a (1 -
  tau_v)^b), a = 6 tau_v, b = 6 (1 - tau_v), which peaks (value 1) at tau_v and is flat to
  second order at both ends (a, b > 2).
- Natural variation of the end points and timing: start and goal positions jittered by
  N(0, endpoint_jitter_m^2 I), their orientations by rotation vectors drawn from
  N(0, rotation_jitter_rad^2 I), the duration T ~ U(duration_s).
- Orientation: R(tau) = slerp(R_0, R_1, s(tau)), the spherical linear interpolation
  timed by the same minimum-jerk profile.

Samples are taken at ``rate_hz``; T is rounded to a whole number of samples, so the last
sample is exactly the goal. Every value comes from ``numpy.random.default_rng(seed)``:
the same seed gives the same demonstrations, bit for bit.

Recorded demonstrations (files)
-------------------------------
- CSV: a header row naming the columns ``t, x, y, z, qw, qx, qy, qz`` (any order, extra
  columns ignored), then one row per sample: t [s], p_WG [m], quat_WG (w, x, y, z).
- NPZ: arrays ``t`` (T,), ``p`` (T, 3) and ``quat_wxyz`` (T, 4).

Both are validated: at least two samples, strictly increasing time, finite values, and
unit quaternions; a quaternion whose norm is within ``QUAT_NORM_TOL`` of 1 is normalised,
one further off is an error. Every error is a :class:`DemonstrationError` naming the file
and the row (CSV: line number counting the header as line 1; NPZ: sample index).
"""

from __future__ import annotations

import csv
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from ..errors import BimanualError
from ..io import atomic_write

DEFAULT_DEMO_SEED = 20250310
"""Seed of the ten demonstrations the project uses unless told otherwise."""

NUM_DEMOS = 10
"""Number of demonstrations, as in the paper."""

QUAT_NORM_TOL = 1e-2
"""Largest | |q| - 1 | of a recorded quaternion that is normalised rather than rejected."""

CSV_COLUMNS = ("t", "x", "y", "z", "qw", "qx", "qy", "qz")
"""Columns a demonstration CSV file must name in its header row."""


class DemonstrationError(BimanualError):
    """A demonstration (file or arrays) is missing, malformed, or physically invalid."""


@dataclass(frozen=True)
class Demonstration:
    """One demonstrated end-effector motion X_WG(t).

    Attributes:
        t: sample times (T,) [s], strictly increasing.
        p_WG: positions of the end-effector G in the world W (T, 3) [m].
        quat_WG: unit quaternions (w, x, y, z) of R_WG (T, 4).
        name: a label (file name, or ``synthetic-<i>``).
    """

    t: np.ndarray
    p_WG: np.ndarray
    quat_WG: np.ndarray
    name: str = ""

    def __post_init__(self) -> None:
        t, p, q = _validated(self.t, self.p_WG, self.quat_WG, self.name or "demonstration")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "p_WG", p)
        object.__setattr__(self, "quat_WG", q)

    @property
    def num_samples(self) -> int:
        return len(self.t)

    @property
    def duration_s(self) -> float:
        """t[-1] - t[0] [s]."""
        return float(self.t[-1] - self.t[0])

    def X_WG(self) -> np.ndarray:
        """The poses as homogeneous transforms (T, 4, 4)."""
        X = np.zeros((len(self.t), 4, 4))
        X[:, :3, :3] = Rotation.from_quat(self.quat_WG, scalar_first=True).as_matrix()
        X[:, :3, 3] = self.p_WG
        X[:, 3, 3] = 1.0
        return X


@dataclass(frozen=True)
class HumanReachingModel:
    """Parameters of the synthetic reaching model (see the module docstring).

    Attributes:
        p_W_start: nominal start position [m].
        p_W_goal: nominal goal position [m].
        rpy_W_start: nominal start orientation, roll-pitch-yaw (extrinsic x-y-z) [rad].
        rpy_W_goal: nominal goal orientation, roll-pitch-yaw (extrinsic x-y-z) [rad].
        duration_s: range (low, high) of the uniform motion duration [s].
        rate_hz: sample rate [Hz].
        lift_height_m: range (low, high) of the uniform lift height h [m].
        lateral_curvature_m: standard deviation of the lateral bow amplitude c [m].
        via_offset_m: standard deviation of each via-point offset component [m].
        via_time: range (low, high) of the uniform via-point time tau_v [-].
        endpoint_jitter_m: standard deviation of each start/goal position component [m].
        rotation_jitter_rad: standard deviation of each start/goal rotation-vector
            component [rad].
    """

    p_W_start: tuple[float, float, float] = (0.40, -0.25, 0.25)
    p_W_goal: tuple[float, float, float] = (0.55, 0.20, 0.20)
    rpy_W_start: tuple[float, float, float] = (np.pi, 0.0, 0.0)
    rpy_W_goal: tuple[float, float, float] = (np.pi, 0.0, np.pi / 4)
    duration_s: tuple[float, float] = (1.6, 2.4)
    rate_hz: float = 100.0
    lift_height_m: tuple[float, float] = (0.06, 0.12)
    lateral_curvature_m: float = 0.015
    via_offset_m: float = 0.01
    via_time: tuple[float, float] = (0.35, 0.65)
    endpoint_jitter_m: float = 0.02
    rotation_jitter_rad: float = np.deg2rad(3.0)

    def __post_init__(self) -> None:
        for name in ("duration_s", "lift_height_m", "via_time"):
            lo, hi = getattr(self, name)
            if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
                raise DemonstrationError(f"HumanReachingModel.{name}: need low <= high")
        if self.duration_s[0] <= 0.0:
            raise DemonstrationError("HumanReachingModel.duration_s: must be positive")
        if not self.rate_hz > 0.0:
            raise DemonstrationError("HumanReachingModel.rate_hz: must be positive")
        if not (0.0 < self.via_time[0] and self.via_time[1] < 1.0):
            raise DemonstrationError("HumanReachingModel.via_time: must lie inside (0, 1)")
        for name in (
            "lateral_curvature_m",
            "via_offset_m",
            "endpoint_jitter_m",
            "rotation_jitter_rad",
        ):
            if not getattr(self, name) >= 0.0:
                raise DemonstrationError(f"HumanReachingModel.{name}: must be >= 0")


def minimum_jerk(tau: np.ndarray) -> np.ndarray:
    """s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 on [0, 1] (clipped): the minimum-jerk profile.

    s(0) = 0, s(1) = 1, and s', s'' vanish at both ends.
    """
    tau = np.clip(np.asarray(tau, dtype=float), 0.0, 1.0)
    return tau**3 * (10.0 + tau * (-15.0 + 6.0 * tau))


def bell(tau: np.ndarray, tau_peak: float = 0.5) -> np.ndarray:
    """beta(tau) = tau^a (1 - tau)^b / (tau_p^a (1 - tau_p)^b), a = 6 tau_p, b = 6 (1 - tau_p).

    A bump of height 1 at ``tau_peak`` that is zero outside [0, 1]; for tau_p in (1/3, 2/3)
    its value, slope and curvature vanish at both ends. tau_p = 0.5 gives
    64 tau^3 (1 - tau)^3.
    """
    tau = np.clip(np.asarray(tau, dtype=float), 0.0, 1.0)
    a = 6.0 * tau_peak
    b = 6.0 * (1.0 - tau_peak)
    return tau**a * (1.0 - tau) ** b / (tau_peak**a * (1.0 - tau_peak) ** b)


def reaching_motion(
    X_W_start: np.ndarray,
    X_W_goal: np.ndarray,
    duration_s: float,
    rate_hz: float = 100.0,
    lift_m: float = 0.0,
    lateral_m: float = 0.0,
    via_offset_m: np.ndarray | None = None,
    via_time: float = 0.5,
    name: str = "",
) -> Demonstration:
    """One deterministic reaching motion from ``X_W_start`` to ``X_W_goal`` (4x4 each).

    p(tau) = p_0 + (p_1 - p_0) s(tau) + lift_m b(tau) e_z + lateral_m b(tau) e_lat
             + via_offset_m beta(tau; via_time),
    R(tau) = slerp(R_0, R_1, s(tau)),

    with s the minimum-jerk profile, b = bell(., 0.5), beta = bell(., via_time), e_z the
    world's vertical and e_lat = e_z x (p_1 - p_0) / |...| the horizontal normal to the
    transport (zero if the transport is vertical). Sampled at ``rate_hz`` [Hz] over
    ``duration_s`` [s] rounded to whole samples.
    """
    X0 = np.asarray(X_W_start, dtype=float)
    X1 = np.asarray(X_W_goal, dtype=float)
    if X0.shape != (4, 4) or X1.shape != (4, 4):
        raise DemonstrationError("reaching_motion: start and goal must be 4x4 transforms")
    if not (duration_s > 0.0 and rate_hz > 0.0):
        raise DemonstrationError("reaching_motion: duration_s and rate_hz must be positive")
    n = max(int(round(duration_s * rate_hz)), 2) + 1
    t = np.arange(n) / rate_hz
    tau = np.linspace(0.0, 1.0, n)
    s = minimum_jerk(tau)
    p0, p1 = X0[:3, 3], X1[:3, 3]
    d = p1 - p0
    e_z = np.array([0.0, 0.0, 1.0])
    lat = np.cross(e_z, d)
    lat_norm = np.linalg.norm(lat)
    e_lat = lat / lat_norm if lat_norm > 1e-9 else np.zeros(3)
    p = p0 + np.outer(s, d)
    p += np.outer(bell(tau), lift_m * e_z + lateral_m * e_lat)
    if via_offset_m is not None:
        p += np.outer(bell(tau, via_time), np.asarray(via_offset_m, dtype=float))
    rotations = Rotation.from_matrix(np.stack([X0[:3, :3], X1[:3, :3]]))
    R = Slerp([0.0, 1.0], rotations)(s)
    return Demonstration(t=t, p_WG=p, quat_WG=R.as_quat(scalar_first=True), name=name)


def synthetic_demonstrations(
    n: int = NUM_DEMOS,
    seed: int = DEFAULT_DEMO_SEED,
    model: HumanReachingModel | None = None,
) -> list[Demonstration]:
    """``n`` synthetic reach-and-transport demonstrations from the seeded reaching model.

    These are synthetic data made by :class:`HumanReachingModel` (module docstring), not
    recordings. Draws per demonstration, in this order, from
    ``numpy.random.default_rng(seed)``: start and goal position jitter (2 x 3 normals),
    start and goal rotation jitter (2 x 3 normals), duration, lift height, lateral bow,
    via-point offset (3 normals), via-point time.

    Args:
        n: number of demonstrations (>= 1).
        seed: random seed; the default ``DEFAULT_DEMO_SEED`` gives the project's set.
        model: parameters; ``HumanReachingModel()`` if None.
    """
    if n < 1:
        raise DemonstrationError(f"synthetic_demonstrations: n must be >= 1, got {n}")
    model = model or HumanReachingModel()
    rng = np.random.default_rng(seed)
    X_start = _transform(model.p_W_start, model.rpy_W_start)
    X_goal = _transform(model.p_W_goal, model.rpy_W_goal)
    demos = []
    for i in range(n):
        dp = rng.normal(0.0, model.endpoint_jitter_m, size=(2, 3))
        dr = rng.normal(0.0, model.rotation_jitter_rad, size=(2, 3))
        duration = rng.uniform(*model.duration_s)
        lift = rng.uniform(*model.lift_height_m)
        lateral = rng.normal(0.0, model.lateral_curvature_m)
        via = rng.normal(0.0, model.via_offset_m, size=3)
        via_time = rng.uniform(*model.via_time)
        X0 = _perturbed(X_start, dp[0], dr[0])
        X1 = _perturbed(X_goal, dp[1], dr[1])
        demos.append(
            reaching_motion(
                X0,
                X1,
                duration,
                rate_hz=model.rate_hz,
                lift_m=lift,
                lateral_m=lateral,
                via_offset_m=via,
                via_time=via_time,
                name=f"synthetic-{i}",
            )
        )
    return demos


def load_demonstration(path: str | Path) -> Demonstration:
    """Reads one recorded demonstration from a ``.csv`` or ``.npz`` file (module docstring).

    Raises:
        DemonstrationError: the file is missing or unreadable, a column or array is
            missing, or the data fail validation; the message names the file and row.
    """
    path = Path(path)
    if not path.is_file():
        raise DemonstrationError(f"{path}: no such demonstration file")
    suffix = path.suffix.lower()
    if suffix == ".csv":
        t, p, q, lines = _read_csv(path)

        def row_name(i: int) -> str:
            return f"line {int(lines[i])}"

    elif suffix == ".npz":
        t, p, q = _read_npz(path)
        row_name = None
    else:
        raise DemonstrationError(f"{path}: unknown demonstration format (use .csv or .npz)")
    t, p, q = _validated(t, p, q, str(path), row_name=row_name)
    return Demonstration(t=t, p_WG=p, quat_WG=q, name=path.name)


def load_demonstrations(paths: str | Path | Iterable[str | Path]) -> list[Demonstration]:
    """Reads demonstrations from a folder (every ``*.csv`` and ``*.npz``, sorted), one file,
    or a list of files."""
    if isinstance(paths, str | Path):
        folder = Path(paths)
        if folder.is_file():
            return [load_demonstration(folder)]
        if not folder.is_dir():
            raise DemonstrationError(f"{folder}: not a folder of demonstrations")
        files = sorted(
            f for f in folder.iterdir() if f.suffix.lower() in (".csv", ".npz") and f.is_file()
        )
        if not files:
            raise DemonstrationError(f"{folder}: holds no .csv or .npz demonstration")
    else:
        files = [Path(p) for p in paths]
    return [load_demonstration(f) for f in files]


def save_demonstration(demo: Demonstration, path: str | Path) -> Path:
    """Writes ``demo`` to ``path`` (``.csv`` or ``.npz``, the formats the loader reads)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".csv":

        def write(tmp: Path) -> None:
            data = np.column_stack([demo.t, demo.p_WG, demo.quat_WG])
            with tmp.open("w", encoding="utf-8", newline="") as f:
                f.write(",".join(CSV_COLUMNS) + "\n")
                for row in data:
                    f.write(",".join(repr(float(v)) for v in row) + "\n")

    elif suffix == ".npz":

        def write(tmp: Path) -> None:
            with tmp.open("wb") as f:
                np.savez(f, t=demo.t, p=demo.p_WG, quat_wxyz=demo.quat_WG)

    else:
        raise DemonstrationError(f"{path}: unknown demonstration format (use .csv or .npz)")
    return atomic_write(path, write)


# --- internals ------------------------------------------------------------------------


def _read_csv(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Returns t, p, q and, per sample, its line in the file (header = line 1)."""
    try:
        with path.open(encoding="utf-8", newline="") as f:
            reader = csv.reader(f)
            header = next(reader, None)
            if header is None:
                raise DemonstrationError(f"{path}: empty file (a header row is required)")
            names = [h.strip().lower() for h in header]
            missing = [c for c in CSV_COLUMNS if c not in names]
            if missing:
                raise DemonstrationError(
                    f"{path}: header row lacks column(s) {', '.join(missing)} "
                    f"(need {', '.join(CSV_COLUMNS)})"
                )
            index = [names.index(c) for c in CSV_COLUMNS]
            rows = []
            for line, row in enumerate(reader, start=2):
                if not row or all(not cell.strip() for cell in row):
                    continue
                if len(row) < len(names):
                    raise DemonstrationError(
                        f"{path}: line {line}: {len(row)} values, the header names {len(names)}"
                    )
                values = []
                for c, j in zip(CSV_COLUMNS, index, strict=True):
                    try:
                        values.append(float(row[j]))
                    except ValueError:
                        raise DemonstrationError(
                            f"{path}: line {line}: column {c}: not a number: {row[j]!r}"
                        ) from None
                rows.append((line, values))
    except (OSError, UnicodeDecodeError) as e:
        raise DemonstrationError(f"{path}: cannot read: {e}") from None
    if not rows:
        raise DemonstrationError(f"{path}: no data rows after the header")
    lines = np.array([r[0] for r in rows])
    data = np.array([r[1] for r in rows])
    return data[:, 0], data[:, 1:4], data[:, 4:8], lines


def _read_npz(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as f:
            missing = [k for k in ("t", "p", "quat_wxyz") if k not in f.files]
            if missing:
                raise DemonstrationError(
                    f"{path}: lacks array(s) {', '.join(missing)} (need t, p, quat_wxyz)"
                )
            t, p, q = (np.array(f[k], dtype=float) for k in ("t", "p", "quat_wxyz"))
    except DemonstrationError:
        raise
    except (OSError, ValueError) as e:
        raise DemonstrationError(f"{path}: cannot read as NPZ: {e}") from None
    return t, p, q


def _validated(
    t: Sequence[float] | np.ndarray,
    p: np.ndarray,
    q: np.ndarray,
    source: str,
    row_name: Callable[[int], str] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Checks shapes, finiteness, time order and quaternion norms; normalises quaternions.

    ``row_name(i)`` names sample i in messages (default ``"sample i"``).
    """
    row_name = row_name or (lambda i: f"sample {i}")
    t = np.asarray(t, dtype=float)
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    if t.ndim != 1 or len(t) < 2:
        raise DemonstrationError(f"{source}: t must be 1-D with >= 2 samples, got {t.shape}")
    T = len(t)
    if p.shape != (T, 3):
        raise DemonstrationError(f"{source}: positions must have shape ({T}, 3), got {p.shape}")
    if q.shape != (T, 4):
        raise DemonstrationError(f"{source}: quaternions must have shape ({T}, 4), got {q.shape}")
    for label, a in (("t", t[:, None]), ("position", p), ("quaternion", q)):
        bad = np.flatnonzero(~np.isfinite(a).all(axis=1))
        if bad.size:
            raise DemonstrationError(f"{source}: {row_name(int(bad[0]))}: {label} is not finite")
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0.0)
    if bad.size:
        i = int(bad[0]) + 1
        raise DemonstrationError(
            f"{source}: {row_name(i)}: time {float(t[i])!r} s does not increase "
            f"(previous {float(t[i - 1])!r} s)"
        )
    norms = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(np.abs(norms - 1.0) > QUAT_NORM_TOL)
    if bad.size:
        i = int(bad[0])
        raise DemonstrationError(
            f"{source}: {row_name(i)}: quaternion norm {norms[i]:.6g} is not 1 "
            f"(tolerance {QUAT_NORM_TOL})"
        )
    return t, p, q / norms[:, None]


def _transform(p: Sequence[float], rpy: Sequence[float]) -> np.ndarray:
    X = np.eye(4)
    X[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix()
    X[:3, 3] = p
    return X


def _perturbed(X: np.ndarray, dp: np.ndarray, dr: np.ndarray) -> np.ndarray:
    Y = X.copy()
    Y[:3, :3] = Rotation.from_rotvec(dr).as_matrix() @ X[:3, :3]
    Y[:3, 3] = X[:3, 3] + dp
    return Y
