"""The motion performance map (paper Sec. III-B.1, Eqs. 1-5): a score for every TCP pose.

The TCP workspace of one Panda is voxelised in its base frame (``panda_link0``) as
``V = {(p_k, d_k, phi_k)}`` (Eq. 1):

- positions ``p`` on a regular grid of spacing ``resolution`` (0.1 m by default, as the
  paper) anchored at the base origin (the integer multiples of the resolution) inside the
  box ``lower <= p <= upper``; the default box |x|, |y| <= 0.9 m,
  -0.3 <= z <= 1.2 m holds every grid point the TCP can reach except those more than
  0.3 m below the mounting plane (the TCP reaches at most ``REACH_TCP`` = 0.947 m from
  the shoulder at (0, 0, 0.333) m, so the next grid points, |x| = 1.0 m or z = 1.3 m, are
  out of reach);
- principal TCP z-axis directions ``d`` from a near-uniform set on the unit sphere: by
  default the 26 directions from a cube's centre to its 6 faces, 12 edges and 8 corners
  (the axis-aligned approach directions of the board's edges are among them), or a
  Fibonacci sphere of any size (:func:`sphere_directions`);
- rotations ``phi`` about each direction, ``phi_r = 2 pi r / R``, r = 0 ... R-1 (R = 8 by
  default), measured from a reference x axis per direction (:func:`direction_frames`).

Each voxel is the pose ``X_BaseTcp = [Rot(d, phi), p]`` with z axis d and x axis
``cos(phi) x0(d) + sin(phi) (d x x0(d))``. For every voxel the analytical IK
(:func:`bimanual.core.kinematics.inverse_kinematics`, all four branches) is solved at
``num_q7`` values of q7 (:func:`bimanual.core.kinematics.sample_q7`, 32 by default); the
joint-limit-feasible solutions (the IK returns NaN rows for the others) are the voxel's
viable configurations ``Q_k``. Over them:

- manipulability (Eq. 2): ``m_k = median_{q in Q_k} sqrt(det(J(q) J(q)^T))``
  (:func:`bimanual.core.kinematics.manipulability`, TCP Jacobian in the base) [m^3];
- dexterity (Eq. 3): ``eta_k = |{bin(swivel(q)) : q in Q_k}|``, the number of distinct
  swivel-angle bins that viable configurations reach (:func:`kinematics.swivel_angle`,
  ``swivel_bins`` = 36 equal bins of 10 deg over [-pi, pi) by default, so the allowed set
  Theta_free of the paper is the whole circle). eta is a property of the voxel's whole
  self-motion, so no median is taken: a single configuration has one swivel angle. A
  configuration whose swivel angle is undefined (wrist point O7 straight above or below
  the shoulder) counts for m and l but occupies no bin, so the few voxels with the TCP on
  the base's z axis and a vertical direction have eta = 0 and score 0;
- joint-limit proximity (Eq. 4): ``l_k = median_{q in Q_k} l(q)``
  (:func:`kinematics.joint_limit_factor` with ``k = joint_limit_k``, default 4^8, under
  which l = 1 - e^-4 with every joint at mid-range).

Each is normalised over the voxel set by its maximum over reachable voxels,
``m_hat = m / max_V m`` (likewise eta and l), and the score is (Eq. 5)

    omega_k = m_hat_k * eta_hat_k * l_hat_k  in [0, 1],

0 for unreachable voxels (no viable configuration). Self-collision and collisions with
the environment are not checked here; the planner checks its chosen configurations.

One map serves both arms: queries are poses of the TCP in the arm's base frame;
:meth:`PerformanceMap.score_world` transforms world poses with the arm's ``X_WBase``.

Building the default map (5,776 positions, 208 orientations, 32 q7 samples: 13.9 M IK
calls on the 54 k position-direction pairs within reach) takes about 20 s on two cores
(``benchmarks/bench_performance_map.py``); :func:`load_or_build_map` caches it as a
compressed ``.npz`` under ``$XDG_CACHE_HOME/bimanual`` (else ``~/.cache/bimanual``),
keyed by a hash of the robot model and of the build parameters.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import multiprocessing
import os
import warnings
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, NamedTuple

import numpy as np

from bimanual.core import kinematics, panda
from bimanual.errors import BimanualError

_log = logging.getLogger(__name__)

FORMAT_VERSION = 1

# Reach of the arm, from the IK's geometry: the wrist centre p6 lies between REACH_MIN and
# REACH_MAX of the shoulder S = (0, 0, d1); the wrist point p7 = p - dE z lies within a7
# of p6; the TCP within hypot(a7, dE) of p6.
SHOULDER = np.array([0.0, 0.0, panda.DH_D[0]])
_L24 = float(np.hypot(panda.DH_A[3], panda.DH_D[2]))
_L46 = float(np.hypot(panda.DH_A[3], panda.DH_D[4]))
_A7 = float(panda.DH_A[6])
REACH_MIN = abs(_L24 - _L46)  # [m]
REACH_MAX = _L24 + _L46  # [m]
REACH_TCP = REACH_MAX + float(np.hypot(_A7, panda.D_FLANGE_TCP))  # about 0.947 [m]
_REACH_EPS = 1e-9

# Largest voxel count a map may have (P D R); the arrays take about 26 bytes per voxel.
MAX_VOXELS = 20_000_000

# Positions evaluated per task of the build: the IK output of one chunk is about
# 1.5 MB per position with the default orientation and q7 sets.
CHUNK_POSITIONS = 8

_CUBE_COUNTS = {6: (1,), 14: (1, 3), 18: (1, 2), 26: (1, 2, 3)}

ProgressCallback = Callable[[int, int], None]


class MapError(BimanualError):
    """Bad performance-map parameters, or a map file that is missing, corrupt or stale."""


class MapFileError(MapError):
    """A map file cannot be used: missing, unreadable, truncated, or with wrong arrays."""


class MapMismatchError(MapFileError):
    """A map file is intact but was built for another robot model or other parameters."""


# ---------------------------------------------------------------------------------------
# Parameters and orientation sets
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MapParams:
    """Build parameters of a :class:`PerformanceMap`.

    Attributes:
        resolution: grid spacing of the positions [m] (> 0).
        lower, upper: corners of the position box in the arm's base frame [m]; the grid
            points are the integer multiples of ``resolution`` inside it
            (:func:`grid_positions`).
        direction_set: ``"cube"`` (directions to a cube's faces, edges and corners;
            ``num_directions`` 6 faces, 14 faces + corners, 18 faces + edges, or 26 all)
            or ``"fibonacci"`` (a Fibonacci sphere of ``num_directions`` points).
        num_directions: number D of principal z-axis directions.
        num_rotations: number R of rotations about each direction, 2 pi / R apart.
        num_q7: number of q7 samples per voxel (:func:`kinematics.sample_q7`).
        swivel_bins: number of equal swivel-angle bins over [-pi, pi) for eta (1 ... 64).
        joint_limit_k: k of the joint-limit factor (Eq. 4) [-].
    """

    resolution: float = 0.1
    lower: tuple[float, float, float] = (-0.9, -0.9, -0.3)
    upper: tuple[float, float, float] = (0.9, 0.9, 1.2)
    direction_set: Literal["cube", "fibonacci"] = "cube"
    num_directions: int = 26
    num_rotations: int = 8
    num_q7: int = kinematics.DEFAULT_NUM_Q7
    swivel_bins: int = 36
    joint_limit_k: float = kinematics.JOINT_LIMIT_K

    def __post_init__(self) -> None:
        def fail(msg: str):
            raise MapError(f"performance map parameters: {msg}")

        try:
            res = float(self.resolution)
            lower = tuple(float(v) for v in self.lower)
            upper = tuple(float(v) for v in self.upper)
            k = float(self.joint_limit_k)
        except (TypeError, ValueError):
            fail("resolution, lower, upper and joint_limit_k must be numbers")
        object.__setattr__(self, "resolution", res)
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "upper", upper)
        object.__setattr__(self, "joint_limit_k", k)
        if not (np.isfinite(res) and res > 0.0):
            fail(f"resolution must be a positive number of metres, got {self.resolution}")
        if len(lower) != 3 or len(upper) != 3:
            fail(f"lower and upper must have 3 entries, got {self.lower}, {self.upper}")
        if not all(np.isfinite(lower + upper)) or not all(
            a <= b for a, b in zip(lower, upper, strict=True)
        ):
            fail(f"need finite lower <= upper, got lower {lower}, upper {upper}")
        if min(self.grid_shape) < 1:
            fail(f"the box {lower} ... {upper} holds no grid point at resolution {res} m")
        for name in ("num_directions", "num_rotations", "num_q7", "swivel_bins"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
                fail(f"{name} must be a positive integer, got {value!r}")
            object.__setattr__(self, name, int(value))
        if self.direction_set not in ("cube", "fibonacci"):
            fail(f"direction_set must be 'cube' or 'fibonacci', got {self.direction_set!r}")
        if self.direction_set == "cube" and self.num_directions not in _CUBE_COUNTS:
            fail(
                f"the cube direction set has 6, 14, 18 or 26 directions, not {self.num_directions}"
            )
        if self.swivel_bins > 64:
            fail(f"swivel_bins must be at most 64, got {self.swivel_bins}")
        if not (np.isfinite(k) and k > 0.0):
            fail(f"joint_limit_k must be positive, got {self.joint_limit_k}")
        voxels = int(np.prod(self.grid_shape)) * self.num_directions * self.num_rotations
        if voxels > MAX_VOXELS:
            fail(
                f"{voxels} voxels exceed the limit of {MAX_VOXELS} "
                f"(resolution {res} m is too fine for this box and orientation set)"
            )

    @property
    def grid_start(self) -> tuple[int, int, int]:
        """Integer coordinates of the first grid point: ``ceil(lower / resolution)``."""
        start = np.ceil(np.asarray(self.lower) / self.resolution - 1e-9)
        return tuple(int(i) for i in start)

    @property
    def grid_shape(self) -> tuple[int, int, int]:
        """Number of grid points along x, y, z: the integers i with
        ``lower <= i * resolution <= upper`` (1e-9 of slack in units of the resolution)."""
        stop = np.floor(np.asarray(self.upper) / self.resolution + 1e-9)
        return tuple(int(n) for n in stop - np.asarray(self.grid_start) + 1)

    def to_json(self) -> str:
        """The parameters as canonical JSON (sorted keys, floats by repr)."""
        return json.dumps(dataclasses.asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> MapParams:
        data = json.loads(text)
        data["lower"] = tuple(data["lower"])
        data["upper"] = tuple(data["upper"])
        return cls(**data)

    def hash(self) -> str:
        """SHA-256 (hex) of the format version and :meth:`to_json`."""
        text = f"performance_map v{FORMAT_VERSION} {self.to_json()}"
        return hashlib.sha256(text.encode()).hexdigest()


def sphere_directions(kind: Literal["cube", "fibonacci"], n: int) -> np.ndarray:
    """A near-uniform set of n unit vectors (D, 3).

    ``"cube"``: the normalised non-zero vectors of {-1, 0, 1}^3 with 1 (faces), 2 (edges)
    or 3 (corners) non-zero entries, in that order; n = 6 (faces), 14 (faces, corners),
    18 (faces, edges) or 26 (all). Neighbours are 35.3 to 45 deg apart.
    ``"fibonacci"``: ``z_i = 1 - (2i + 1) / n``, azimuth ``i * pi (3 - sqrt 5)``.
    """
    if kind == "cube":
        if n not in _CUBE_COUNTS:
            raise MapError(f"the cube direction set has 6, 14, 18 or 26 directions, not {n}")
        grid = np.array(
            [(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)], float
        )
        nonzero = np.count_nonzero(grid, axis=1)
        order = [
            i
            for count in (1, 2, 3)
            if count in _CUBE_COUNTS[n]
            for i in np.flatnonzero(nonzero == count)
        ]
        d = grid[order]
        return d / np.linalg.norm(d, axis=1, keepdims=True)
    if kind == "fibonacci":
        i = np.arange(n)
        z = 1.0 - (2.0 * i + 1.0) / n
        r = np.sqrt(1.0 - z * z)
        a = i * np.pi * (3.0 - np.sqrt(5.0))
        return np.stack((r * np.cos(a), r * np.sin(a), z), axis=1)
    raise MapError(f"direction set must be 'cube' or 'fibonacci', got {kind!r}")


def direction_frames(directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reference x axis x0(d) and ``y0 = d x x0`` for each direction (D, 3) each.

    ``x0(d)`` is the base z axis projected onto the plane normal to d and normalised (the
    TCP x axis points "up" as far as it can), or the base x axis projected likewise where
    ``|d_z| > 0.99`` (d nearly vertical).
    """
    d = np.asarray(directions, dtype=float)
    e = np.where((np.abs(d[:, 2]) > 0.99)[:, None], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0])
    x0 = e - np.sum(e * d, axis=1, keepdims=True) * d
    x0 /= np.linalg.norm(x0, axis=1, keepdims=True)
    return x0, np.cross(d, x0)


def orientation_matrices(directions: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Rotation matrices R_BaseTcp (D, R, 3, 3) with z axis d and x axis
    ``cos(phi) x0(d) + sin(phi) y0(d)`` (see :func:`direction_frames`)."""
    d = np.asarray(directions, dtype=float)
    x0, y0 = direction_frames(d)
    c = np.cos(angles)[None, :, None]
    s = np.sin(angles)[None, :, None]
    x = c * x0[:, None, :] + s * y0[:, None, :]
    z = np.broadcast_to(d[:, None, :], x.shape)
    y = np.cross(z, x)
    return np.stack((x, y, z), axis=-1)


def grid_positions(params: MapParams) -> np.ndarray:
    """The grid points (P, 3) [m]: the integer multiples of the resolution inside the box
    (so every grid holds the base origin's lines when the box does, and grids of
    resolutions that divide each other nest), x-major: point ``(ix, iy, iz)`` has index
    ``(ix * ny + iy) * nz + iz`` and position ``(start + (ix, iy, iz)) * resolution``."""
    nx, ny, nz = params.grid_shape
    ix, iy, iz = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    idx = np.stack((ix, iy, iz), axis=-1).reshape(-1, 3) + np.asarray(params.grid_start)
    return idx * params.resolution


def swivel_bin_edges(num_bins: int) -> np.ndarray:
    """Edges (B + 1,) of the swivel bins, ``-pi + 2 pi b / B`` [rad]."""
    return -np.pi + 2.0 * np.pi * np.arange(num_bins + 1) / num_bins


def model_hash() -> str:
    """SHA-256 (hex) of the robot model the map depends on: the DH table, flange and TCP
    offsets, hand yaw and position limits of :mod:`bimanual.core.panda`, and the bytes of
    the Panda URDF."""
    from bimanual.models import model_path

    h = hashlib.sha256()
    for name in ("DH_A", "DH_D", "DH_ALPHA", "Q_MIN", "Q_MAX"):
        h.update(name.encode())
        h.update(np.ascontiguousarray(getattr(panda, name), dtype="<f8").tobytes())
    for name in ("D_FLANGE", "D_HAND_TCP", "HAND_YAW"):
        h.update(f"{name}={float(getattr(panda, name))!r}".encode())
    h.update(model_path("panda/panda_arm_hand.urdf").read_bytes())
    return h.hexdigest()


# ---------------------------------------------------------------------------------------
# Building
# ---------------------------------------------------------------------------------------


class _Setup(NamedTuple):
    positions: np.ndarray  # (P, 3)
    directions: np.ndarray  # (D, 3)
    rotations: np.ndarray  # (D, R, 3, 3)
    q7: np.ndarray  # (S,)
    num_bins: int
    k: float


def _setup(params: MapParams) -> _Setup:
    directions = sphere_directions(params.direction_set, params.num_directions)
    return _Setup(
        grid_positions(params),
        directions,
        orientation_matrices(directions, _rotation_angles(params.num_rotations)),
        kinematics.sample_q7(params.num_q7),
        params.swivel_bins,
        params.joint_limit_k,
    )


def candidate_positions(positions: np.ndarray) -> np.ndarray:
    """Mask (P,) of positions within the TCP's reach ``REACH_TCP`` of the shoulder."""
    return np.linalg.norm(positions - SHOULDER, axis=-1) <= REACH_TCP + _REACH_EPS


def _sorted_median(a: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Median along axis 1 of a (N, M) sorted ascending with its n (N,) finite values
    first (NaN last); 0 where n = 0."""
    lo = np.maximum((n - 1) // 2, 0)
    hi = np.maximum(n // 2, 0)
    rows = np.arange(a.shape[0])
    med = 0.5 * (a[rows, lo] + a[rows, hi])
    return np.where(n > 0, med, 0.0)


def _evaluate_positions(setup: _Setup, index: np.ndarray) -> tuple[np.ndarray, ...]:
    """m, eta, l medians and reachability (n, D, R) for the grid positions ``index``.

    Only (position, direction) pairs whose wrist point ``p7 = p - dE d`` lies within
    ``[REACH_MIN - a7, REACH_MAX + a7]`` of the shoulder are solved (the wrist centre p6 is
    a7 from p7 and must lie in ``[REACH_MIN, REACH_MAX]``); the others are unreachable.
    """
    positions, directions, rotations, q7, num_bins, k = setup
    n, D, R = len(index), len(directions), rotations.shape[1]
    m_out = np.zeros((n, D, R))
    l_out = np.zeros((n, D, R))
    eta_out = np.zeros((n, D, R), dtype=np.uint8)
    ok_out = np.zeros((n, D, R), dtype=bool)
    p = positions[index]
    p7 = p[:, None, :] - panda.D_FLANGE_TCP * directions[None, :, :]
    r7 = np.linalg.norm(p7 - SHOULDER, axis=-1)
    keep = (r7 >= REACH_MIN - _A7 - _REACH_EPS) & (r7 <= REACH_MAX + _A7 + _REACH_EPS)
    pi, di = np.nonzero(keep)
    if len(pi) == 0:
        return m_out, eta_out, l_out, ok_out
    N = len(pi) * R
    X = np.zeros((len(pi), R, 4, 4))
    X[:, :, :3, :3] = rotations[di]
    X[:, :, :3, 3] = p[pi, None, :]
    X[:, :, 3, 3] = 1.0
    q = kinematics.inverse_kinematics(X.reshape(N, 1, 4, 4), q7)  # (N, S, 4, 7)
    q = q.reshape(N, -1, 2, 2, panda.NUM_JOINTS)  # (N, S, B, C, 7)
    valid = ~np.isnan(q[..., 0])  # (N, S, B, C)
    count = valid.sum(axis=(1, 2, 3))
    l = np.full(valid.shape, np.nan)
    l[valid] = kinematics.joint_limit_factor(q[valid], k)
    # The shoulder branches C1, C2 of a wrist branch place every link from link 3 on
    # identically (C2 = (q1 +- pi, -q2, q3 +- pi)): the same manipulability and swivel
    # angle (equal to 1e-13), so both are evaluated once per wrist branch, on C1 if it is
    # viable, else on C2.
    valid_b = valid.any(axis=-1)  # (N, S, B)
    q_b = np.where(valid[..., 0, None], q[..., 0, :], q[..., 1, :])[valid_b]
    m_b = kinematics.manipulability(q_b)
    swivel = kinematics.swivel_angle(q_b)
    m = np.full(valid.shape, np.nan)
    m[valid_b] = m_b[:, None]
    m[~valid] = np.nan
    # Swivel bins as bits of a 64-bit mask; eta is the number of bits set over the voxel.
    width = 2.0 * np.pi / num_bins
    defined = np.isfinite(swivel)
    b = np.floor((np.where(defined, swivel, 0.0) + np.pi) / width)
    b = np.clip(b, 0, num_bins - 1).astype(np.uint64)
    bits = np.zeros(valid_b.shape, dtype=np.uint64)
    bits[valid_b] = np.where(defined, np.left_shift(np.uint64(1), b), np.uint64(0))
    eta = np.bitwise_count(np.bitwise_or.reduce(bits.reshape(N, -1), axis=1))
    m = m.reshape(N, -1)
    l = l.reshape(N, -1)
    m_med = _sorted_median(np.sort(m, axis=1), count)
    l_med = _sorted_median(np.sort(l, axis=1), count)
    m_out[pi, di] = m_med.reshape(len(pi), R)
    l_out[pi, di] = l_med.reshape(len(pi), R)
    eta_out[pi, di] = eta.reshape(len(pi), R).astype(np.uint8)
    ok_out[pi, di] = (count > 0).reshape(len(pi), R)
    return m_out, eta_out, l_out, ok_out


_WORKER_SETUP: _Setup | None = None


def _init_worker(params_json: str) -> None:
    from bimanual.workers import init_worker

    global _WORKER_SETUP
    init_worker()  # Ctrl-C is the parent's; the worker ends with its parent
    _WORKER_SETUP = _setup(MapParams.from_json(params_json))


def _worker_task(task: tuple[int, np.ndarray]) -> tuple[int, tuple[np.ndarray, ...]]:
    chunk_id, index = task
    return chunk_id, _evaluate_positions(_WORKER_SETUP, index)


def build_map(
    params: MapParams | None = None,
    *,
    workers: int | None = None,
    progress: ProgressCallback | None = None,
    chunk_positions: int = CHUNK_POSITIONS,
) -> PerformanceMap:
    """Builds the motion performance map (see the module docstring for the math).

    The grid positions within reach are split into chunks of ``chunk_positions``; each
    chunk is solved in one vectorised pass (all its orientations and q7 samples) by a
    pool of ``workers`` processes (started with "spawn", so the caller's threads and
    libraries are not forked; a script that builds with ``workers > 1`` needs the usual
    ``if __name__ == "__main__":`` guard). The result does not depend on ``workers`` or
    the chunking.

    Args:
        params: build parameters (defaults: :class:`MapParams`).
        workers: processes (>= 1); defaults to ``os.cpu_count()``; 1 builds in this
            process.
        progress: called as ``progress(done, total)`` with the number of grid positions
            done (those out of reach count as done from the start) and their total, once
            at the start and after each chunk.
        chunk_positions: grid positions per chunk (>= 1).

    Returns:
        the map.
    """
    params = MapParams() if params is None else params
    workers = (os.cpu_count() or 1) if workers is None else workers
    if isinstance(workers, bool) or not isinstance(workers, int | np.integer) or workers < 1:
        raise MapError(f"workers must be a positive integer, got {workers!r}")
    if chunk_positions < 1:
        raise MapError(f"chunk_positions must be >= 1, got {chunk_positions}")
    setup = _setup(params)
    P, D, R = len(setup.positions), len(setup.directions), setup.rotations.shape[1]
    m = np.zeros((P, D, R))
    l = np.zeros((P, D, R))
    eta = np.zeros((P, D, R), dtype=np.uint8)
    reachable = np.zeros((P, D, R), dtype=bool)
    index = np.flatnonzero(candidate_positions(setup.positions))
    chunks = [index[i : i + chunk_positions] for i in range(0, len(index), chunk_positions)]
    total, done = P, P - len(index)
    if progress is not None:
        progress(done, total)

    def store(chunk_id: int, result: tuple[np.ndarray, ...]) -> None:
        nonlocal done
        idx = chunks[chunk_id]
        m[idx], eta[idx], l[idx], reachable[idx] = result
        done += len(idx)
        if progress is not None:
            progress(done, total)

    if workers == 1 or len(chunks) <= 1:
        for i, idx in enumerate(chunks):
            store(i, _evaluate_positions(setup, idx))
    else:
        from bimanual.workers import spawning

        ctx = multiprocessing.get_context("spawn")
        with spawning():  # the workers start here
            pool = ctx.Pool(
                min(workers, len(chunks)), initializer=_init_worker, initargs=(params.to_json(),)
            )
        with pool:
            for chunk_id, result in pool.imap_unordered(_worker_task, enumerate(chunks)):
                store(chunk_id, result)
    return PerformanceMap.from_medians(params, m, eta, l, reachable, model=model_hash())


# ---------------------------------------------------------------------------------------
# The map
# ---------------------------------------------------------------------------------------


class MapCacheWarning(UserWarning):
    """A cached map was stale or unreadable and has been rebuilt, or could not be saved."""


class RankedVoxels(NamedTuple):
    """Voxels sorted by score, best first."""

    X_BaseTcp: np.ndarray  # (k, 4, 4) voxel poses [m]
    score: np.ndarray  # (k,) omega
    index: np.ndarray  # (k, 3) int: position, direction and rotation indices


class BestOrientations(NamedTuple):
    """The best orientation at each grid position."""

    position: np.ndarray  # (P, 3) [m]
    score: np.ndarray  # (P,) best omega over the position's orientations (0: unreachable)
    direction_index: np.ndarray  # (P,) int
    rotation_index: np.ndarray  # (P,) int


# Arrays of the .npz file: the data (P, D, R), the orientation and sample sets, metadata.
_FILE_ARRAYS = (
    "score",
    "m",
    "eta",
    "l",
    "reachable",
    "positions",
    "directions",
    "rotation_angles",
    "q7_samples",
    "swivel_bin_edges",
    "normalizers",
    "resolution",
    "lower",
    "upper",
    "joint_limit_k",
    "params_json",
    "params_hash",
    "model_hash",
    "format_version",
)


@dataclass(eq=False)
class PerformanceMap:
    """A built motion performance map of one arm, in its base frame.

    Arrays (P grid positions, D directions, R rotations about each):

    - ``scores`` (P, D, R): omega in [0, 1] (Eq. 5), 0 where unreachable (stored as
      ``score`` in the file; :meth:`score` looks poses up in it);
    - ``m``, ``eta``, ``l`` (P, D, R): per voxel, the median manipulability [m^3], the
      number of occupied swivel bins (uint8) and the median joint-limit factor, before
      normalisation (0 where unreachable);
    - ``reachable`` (P, D, R) bool: the voxel has at least one viable configuration;
    - ``positions`` (P, 3) [m] (:func:`grid_positions`), ``directions`` (D, 3),
      ``rotation_angles`` (R,) [rad], ``q7_samples`` (S,) [rad], ``swivel_bin_edges``
      (B + 1,) [rad];
    - ``normalizers`` (3,): max m, max eta and max l over reachable voxels.
    """

    params: MapParams
    scores: np.ndarray
    m: np.ndarray
    eta: np.ndarray
    l: np.ndarray
    reachable: np.ndarray
    positions: np.ndarray
    directions: np.ndarray
    rotation_angles: np.ndarray
    q7_samples: np.ndarray
    swivel_bin_edges: np.ndarray
    normalizers: np.ndarray
    model_hash: str

    # -- construction -------------------------------------------------------------------

    @classmethod
    def from_medians(
        cls,
        params: MapParams,
        m: np.ndarray,
        eta: np.ndarray,
        l: np.ndarray,
        reachable: np.ndarray,
        *,
        model: str,
    ) -> PerformanceMap:
        """Normalises the per-voxel medians (P, D, R) by their maxima over the reachable
        voxels and scores them: ``omega = (m / max m) (eta / max eta) (l / max l)``
        (Eq. 5), 0 where unreachable. ``model`` is the :func:`model_hash`."""
        setup = _setup(params)
        reachable = np.asarray(reachable, dtype=bool)
        norms = np.ones(3)
        if np.any(reachable):
            norms = np.array([m[reachable].max(), eta[reachable].max(), l[reachable].max()])
        norms = np.where(norms > 0.0, norms, 1.0)
        scores = (m / norms[0]) * (eta / norms[1]) * (l / norms[2])
        scores = np.where(reachable, np.clip(scores, 0.0, 1.0), 0.0)
        return cls(
            params=params,
            scores=scores,
            m=m,
            eta=eta,
            l=l,
            reachable=reachable,
            positions=setup.positions,
            directions=setup.directions,
            rotation_angles=_rotation_angles(params.num_rotations),
            q7_samples=setup.q7,
            swivel_bin_edges=swivel_bin_edges(params.swivel_bins),
            normalizers=norms.astype(float),
            model_hash=model,
        )

    @property
    def params_hash(self) -> str:
        return self.params.hash()

    @property
    def grid_shape(self) -> tuple[int, int, int]:
        """Grid points along x, y, z."""
        return self.params.grid_shape

    @property
    def shape(self) -> tuple[int, int, int]:
        """(P, D, R)."""
        return self.scores.shape

    def equals(self, other: PerformanceMap) -> bool:
        """True if both maps hold the same parameters, model hash and arrays."""
        if self.params != other.params or self.model_hash != other.model_hash:
            return False
        names = ("scores", "m", "eta", "l", "reachable", "positions", "directions")
        names += ("rotation_angles", "q7_samples", "swivel_bin_edges", "normalizers")
        return all(np.array_equal(getattr(self, a), getattr(other, a)) for a in names)

    # -- queries -----------------------------------------------------------------------

    def voxel_index(self, X_BaseTcp: np.ndarray) -> tuple[np.ndarray, ...]:
        """The nearest voxel of each pose (..., 4, 4).

        - Position: the nearest grid point, ``i = round(p / resolution)`` per axis.
        - Direction: the member d of the set with the largest ``d . z`` (z: the pose's z
          axis), i.e. the smallest angle to z.
        - Rotation: the pose's x axis, projected onto the plane normal to d, has the angle
          ``phi = atan2(x . y0(d), x . x0(d))`` from the reference x0(d)
          (:func:`direction_frames`); the nearest of ``2 pi r / R`` (modulo 2 pi) is taken.

        Returns:
            (position, direction, rotation) int indices (...,) each, and ``inside``
            (...,) bool, False where the position is more than half a resolution outside
            the grid's box or the pose is not finite (the indices are then meaningless).
        """
        X = _as_matrix(X_BaseTcp)
        n = np.array(self.grid_shape)
        start = np.asarray(self.params.grid_start)
        rel = X[..., :3, 3] / self.params.resolution - start
        with np.errstate(invalid="ignore"):
            ijk = np.rint(rel)
            inside = np.all((ijk >= 0) & (ijk < n), axis=-1)
        inside &= np.all(np.isfinite(X[..., :3, :]), axis=(-2, -1))
        ijk = np.clip(np.nan_to_num(ijk, nan=0.0), 0, n - 1).astype(np.intp)
        position = (ijk[..., 0] * n[1] + ijk[..., 1]) * n[2] + ijk[..., 2]
        z = np.nan_to_num(X[..., :3, 2])
        direction = np.argmax(z @ self.directions.T, axis=-1)
        x0, y0 = direction_frames(self.directions)
        x = np.nan_to_num(X[..., :3, 0])
        phi = np.arctan2(np.sum(x * y0[direction], -1), np.sum(x * x0[direction], -1))
        R = len(self.rotation_angles)
        rotation = np.rint(phi * (R / (2.0 * np.pi))).astype(np.intp) % R
        return position, direction, rotation, inside

    def score(self, X_BaseTcp: np.ndarray) -> np.ndarray:
        """Score omega of each pose of the TCP in the arm's base frame (..., 4, 4).

        The score of the nearest voxel (:meth:`voxel_index`); 0 outside the grid.

        Returns:
            omega (...,) in [0, 1].
        """
        position, direction, rotation, inside = self.voxel_index(X_BaseTcp)
        return np.where(inside, self.scores[position, direction, rotation], 0.0)

    def score_world(self, X_WTcp: np.ndarray, X_WBase) -> np.ndarray:
        """Score of TCP poses given in the world, for the arm whose base is at X_WBase
        (a (4, 4) array or a pydrake RigidTransform): ``score(X_WBase^-1 X_WTcp)``."""
        X_WB = _as_matrix(X_WBase)
        if X_WB.shape != (4, 4):
            raise ValueError(f"X_WBase must be one (4, 4) pose, got shape {X_WB.shape}")
        X_BW = np.eye(4)
        X_BW[:3, :3] = X_WB[:3, :3].T
        X_BW[:3, 3] = -X_WB[:3, :3].T @ X_WB[:3, 3]
        return self.score(X_BW @ _as_matrix(X_WTcp))

    def pose(self, position, direction, rotation) -> np.ndarray:
        """Voxel poses X_BaseTcp (..., 4, 4) [m] from index arrays (broadcast together)."""
        position, direction, rotation = np.broadcast_arrays(position, direction, rotation)
        R = orientation_matrices(self.directions, self.rotation_angles)
        X = np.zeros((*position.shape, 4, 4))
        X[..., :3, :3] = R[direction, rotation]
        X[..., :3, 3] = self.positions[position]
        X[..., 3, 3] = 1.0
        return X

    def best_in_region(self, lo, hi, k: int = 10) -> RankedVoxels:
        """The k best-scoring reachable voxels whose positions lie in the box [lo, hi].

        Args:
            lo, hi: corners of the box in the base frame (3,) [m] (inclusive, with 1e-9 m
                of slack for grid rounding).
            k: number of voxels (>= 1); fewer are returned if fewer reachable voxels lie
                in the box.

        Returns:
            :class:`RankedVoxels`, best first (ties in the order of the voxel index).
        """
        lo = np.asarray(lo, dtype=float).reshape(-1)
        hi = np.asarray(hi, dtype=float).reshape(-1)
        if lo.shape != (3,) or hi.shape != (3,) or np.any(lo > hi):
            raise ValueError(f"need lo <= hi, each with 3 entries, got {lo} and {hi}")
        if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 1:
            raise ValueError(f"k must be a positive integer, got {k!r}")
        _, D, R = self.shape
        in_box = np.all((self.positions >= lo - 1e-9) & (self.positions <= hi + 1e-9), axis=1)
        sel = np.flatnonzero(in_box)
        s = self.scores[sel].reshape(-1)
        order = np.argsort(-s, kind="stable")[:k]
        order = order[s[order] > 0.0]
        index = np.stack((sel[order // (D * R)], (order // R) % D, order % R), axis=-1)
        return RankedVoxels(self.pose(*index.T), s[order], index)

    def best_orientation_per_position(self) -> BestOrientations:
        """For every grid position, the orientation voxel with the highest score."""
        P, D, R = self.shape
        flat = self.scores.reshape(P, D * R)
        j = np.argmax(flat, axis=1)
        return BestOrientations(self.positions, flat[np.arange(P), j], j // R, j % R)

    def summary(self, quantiles=(0.0, 0.1, 0.25, 0.5, 0.75, 0.9, 1.0), bins: int = 10) -> dict:
        """Voxel counts and the distribution of the scores of reachable voxels.

        Returns:
            dict with ``grid_shape``, ``positions``, ``directions``, ``rotations``,
            ``voxels``, ``reachable_voxels``, ``reachable_fraction``,
            ``reachable_positions`` (with at least one reachable orientation),
            ``quantiles`` {q: score}, ``histogram`` (counts of the reachable voxels in
            ``bins`` equal bins from 0 to the highest score), ``histogram_edges``
            (bins + 1,) and ``normalizers`` {"m", "eta", "l": maximum}.
        """
        s = self.scores[self.reachable]
        top = float(s.max()) if s.size and s.max() > 0.0 else 1.0
        counts, edges = np.histogram(s, bins=bins, range=(0.0, top))
        P, D, R = self.shape
        return {
            "grid_shape": self.grid_shape,
            "positions": P,
            "directions": D,
            "rotations": R,
            "voxels": P * D * R,
            "reachable_voxels": int(s.size),
            "reachable_fraction": s.size / (P * D * R),
            "reachable_positions": int(np.any(self.reachable, axis=(1, 2)).sum()),
            "quantiles": {float(q): float(np.quantile(s, q)) if s.size else 0.0 for q in quantiles},
            "histogram": counts,
            "histogram_edges": edges,
            "normalizers": dict(zip(("m", "eta", "l"), self.normalizers.tolist(), strict=True)),
        }

    # -- storage -----------------------------------------------------------------------

    def save(self, path: str | Path) -> Path:
        """Writes the map as a compressed ``.npz`` atomically (whole or not at all)."""
        from bimanual.io import atomic_write

        p = self.params
        arrays = {
            "score": self.scores,
            "m": self.m,
            "eta": self.eta,
            "l": self.l,
            "reachable": self.reachable,
            "positions": self.positions,
            "directions": self.directions,
            "rotation_angles": self.rotation_angles,
            "q7_samples": self.q7_samples,
            "swivel_bin_edges": self.swivel_bin_edges,
            "normalizers": self.normalizers,
            "resolution": np.float64(p.resolution),
            "lower": np.asarray(p.lower),
            "upper": np.asarray(p.upper),
            "joint_limit_k": np.float64(p.joint_limit_k),
            "params_json": np.str_(p.to_json()),
            "params_hash": np.str_(p.hash()),
            "model_hash": np.str_(self.model_hash),
            "format_version": np.int64(FORMAT_VERSION),
        }

        def write(tmp: Path) -> None:
            with open(tmp, "wb") as f:
                np.savez_compressed(f, **arrays)

        return atomic_write(path, write)

    @classmethod
    def load(
        cls,
        path: str | Path,
        *,
        expect_params: MapParams | None = None,
        check_model: bool = True,
    ) -> PerformanceMap:
        """Reads a map written by :meth:`save` and checks it.

        Raises:
            MapFileError: the file is missing, unreadable, truncated or corrupt, or its
                arrays are missing or do not have the shapes and values its parameters
                imply.
            MapMismatchError: the file is intact but was built with parameters other
                than ``expect_params`` or (``check_model``) for another robot model
                (:func:`model_hash`).
        """
        path = Path(path)
        if not path.is_file():
            raise MapFileError(f"{path}: no performance map file there")
        if not zipfile.is_zipfile(path):
            raise MapFileError(f"{path}: not an .npz archive (truncated or not a map)")
        try:
            with np.load(path, allow_pickle=False) as data:
                missing = [a for a in _FILE_ARRAYS if a not in data.files]
                if missing:
                    raise MapFileError(f"{path}: not a performance map (missing {missing})")
                raw = {a: data[a] for a in _FILE_ARRAYS}  # reads (and CRC-checks) every array
        except MapFileError:
            raise
        except Exception as e:  # a damaged archive raises from zipfile, zlib or numpy
            raise MapFileError(
                f"{path}: unreadable performance map ({type(e).__name__}: {e})"
            ) from None
        try:
            version = int(raw["format_version"])
            if version != FORMAT_VERSION:
                raise MapMismatchError(f"format version {version}, expected {FORMAT_VERSION}")
            params = MapParams.from_json(str(raw["params_json"]))
            if str(raw["params_hash"]) != params.hash():
                raise MapFileError("params_hash does not match params_json")
            pmap = cls(
                params=params,
                scores=raw["score"],
                m=raw["m"],
                eta=raw["eta"],
                l=raw["l"],
                reachable=raw["reachable"],
                positions=raw["positions"],
                directions=raw["directions"],
                rotation_angles=raw["rotation_angles"],
                q7_samples=raw["q7_samples"],
                swivel_bin_edges=raw["swivel_bin_edges"],
                normalizers=raw["normalizers"],
                model_hash=str(raw["model_hash"]),
            )
            pmap._check_consistent(raw)
        except MapFileError as e:
            raise type(e)(f"{path}: {e}") from None
        except (MapError, ValueError, TypeError, KeyError, json.JSONDecodeError) as e:
            raise MapFileError(f"{path}: inconsistent performance map ({e})") from None
        if expect_params is not None and params != expect_params:
            raise MapMismatchError(
                f"{path}: built with other parameters ({params.to_json()}, "
                f"expected {expect_params.to_json()})"
            )
        if check_model and pmap.model_hash != model_hash():
            raise MapMismatchError(f"{path}: built for another robot model (model hash differs)")
        return pmap

    def _check_consistent(self, raw: dict) -> None:
        """Raises MapFileError unless the arrays have the shapes, types and values that
        the parameters imply."""
        setup = _setup(self.params)
        P, D, R = len(setup.positions), len(setup.directions), setup.rotations.shape[1]
        expected = {
            "score": (P, D, R),
            "m": (P, D, R),
            "eta": (P, D, R),
            "l": (P, D, R),
            "reachable": (P, D, R),
            "positions": (P, 3),
            "directions": (D, 3),
            "rotation_angles": (R,),
            "q7_samples": (len(setup.q7),),
            "swivel_bin_edges": (self.params.swivel_bins + 1,),
            "normalizers": (3,),
        }
        for name, shape in expected.items():
            if raw[name].shape != shape:
                raise MapFileError(f"array {name!r} has shape {raw[name].shape}, expected {shape}")
        if self.reachable.dtype != bool or not np.issubdtype(self.eta.dtype, np.integer):
            raise MapFileError("arrays 'reachable' and 'eta' must be bool and integer")
        same = (
            np.allclose(self.positions, setup.positions)
            and np.allclose(self.directions, setup.directions)
            and np.allclose(self.rotation_angles, _rotation_angles(R))
            and np.allclose(self.q7_samples, setup.q7)
            and np.allclose(self.swivel_bin_edges, swivel_bin_edges(self.params.swivel_bins))
        )
        if not same:
            raise MapFileError("positions or orientation/sample sets differ from its parameters")
        s = self.scores
        if not (np.all(np.isfinite(s)) and np.all((s >= 0.0) & (s <= 1.0))):
            raise MapFileError("scores outside [0, 1]")
        if np.any(s[~self.reachable] != 0.0):
            raise MapFileError("unreachable voxels with non-zero scores")


def _rotation_angles(num_rotations: int) -> np.ndarray:
    return 2.0 * np.pi * np.arange(num_rotations) / num_rotations


def _as_matrix(X) -> np.ndarray:
    if hasattr(X, "GetAsMatrix4"):
        X = X.GetAsMatrix4()
    X = np.asarray(X, dtype=float)
    if X.ndim < 2 or X.shape[-2:] != (4, 4):
        raise ValueError(f"poses must be (..., 4, 4), got shape {X.shape}")
    return X


# ---------------------------------------------------------------------------------------
# Cache
# ---------------------------------------------------------------------------------------


def default_cache_dir() -> Path:
    """The user's cache folder for the project: ``$XDG_CACHE_HOME/bimanual`` if that
    variable is set (and not empty), else ``~/.cache/bimanual``."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "bimanual"


def map_cache_path(params: MapParams | None = None, directory: str | Path | None = None) -> Path:
    """Where :func:`load_or_build_map` keeps the map of ``params``:
    ``performance_map_<h>.npz`` in ``directory`` (default :func:`default_cache_dir`), h the
    first 16 hex digits of ``params.hash()``."""
    params = MapParams() if params is None else params
    folder = default_cache_dir() if directory is None else Path(directory)
    return folder / f"performance_map_{params.hash()[:16]}.npz"


def load_or_build_map(
    params: MapParams | None = None,
    cache_dir: str | Path | None = None,
    progress: ProgressCallback | None = None,
    *,
    workers: int | None = None,
) -> PerformanceMap:
    """The map of ``params`` from the cache, built (and cached) if need be.

    The cached file (:func:`map_cache_path`) is used if it is intact and its parameter
    and model hashes match. Otherwise it is rebuilt with a :class:`MapCacheWarning`
    (stale or corrupt file), or silently if there is none, and written atomically. A map
    that cannot be saved (a read-only cache folder, checked before the build) is returned
    anyway, with a warning.

    Args:
        params: build parameters (defaults: :class:`MapParams`).
        cache_dir: folder of the cache (defaults: :func:`default_cache_dir`).
        progress: build progress callback, see :func:`build_map`.
        workers: build processes, see :func:`build_map`.
    """
    params = MapParams() if params is None else params
    path = map_cache_path(params, cache_dir)
    if path.exists():
        try:
            return PerformanceMap.load(path, expect_params=params)
        except MapMismatchError as e:
            warnings.warn(f"stale performance map, rebuilding it: {e}", MapCacheWarning, 2)
        except MapFileError as e:
            warnings.warn(f"corrupt performance map, rebuilding it: {e}", MapCacheWarning, 2)
    else:
        _log.info("no cached performance map at %s; building it", path)
    from bimanual.io import check_output

    try:  # before the build: the warning comes at once, not after it
        check_output(path, what="map cache")
        save = True
    except BimanualError as e:
        warnings.warn(f"performance map not cached: {e}", MapCacheWarning, 2)
        save = False
    pmap = build_map(params, workers=workers, progress=progress)
    if save:
        try:
            pmap.save(path)
        except BimanualError as e:
            warnings.warn(f"performance map not cached: {e}", MapCacheWarning, 2)
    return pmap
