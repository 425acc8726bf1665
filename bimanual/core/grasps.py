"""Grasps on the board's edges.

The board frame B sits at the board's centre of mass, x along its length, y along its
width, z along its thickness. A grasp is a pose X_BG of the gripper's TCP frame G
(``panda_hand_tcp``) in B: the gripper approaches perpendicular to an edge in the
board's plane (z_G points into the board, along the inward edge normal), and the fingers
close on the thickness (the finger axis y_G is along +-z_B). The TCP sits ``depth``
inside the edge so that the finger pads lie on the board.

Grasp ids read ``"<edge>/<s>/<flip>"``: the edge (``+x``, ``-x``, ``+y``, ``-y``: the
outward normal of the edge in B), the position s along the edge from its midpoint [m],
and the flip (``a``: y_G = +z_B, ``b``: y_G = -z_B, the hand turned half a turn about
its approach axis). Example: ``"+x/+0.000/a"``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from bimanual.errors import ParameterError

EDGES = ("+x", "-x", "+y", "-y")
FLIPS = ("a", "b")

DEFAULT_DEPTH = 0.015  # TCP inside the edge [m]
DEFAULT_SPACING = 0.02  # spacing of candidates along an edge [m]
DEFAULT_CORNER_MARGIN = 0.06  # no candidate closer than this to a corner [m]


@dataclass(frozen=True)
class Grasp:
    """A gripper pose on the board.

    Attributes:
        id: unique name, ``"<edge>/<s>/<flip>"``.
        X_BG: pose of the TCP frame G in the board frame B, (4, 4).
        edge: the edge's outward normal in B (``"+x"``, ...).
        s: position along the edge from its midpoint [m].
        flip: ``"a"`` (y_G = +z_B) or ``"b"`` (y_G = -z_B).
    """

    id: str
    X_BG: np.ndarray = field(repr=False)
    edge: str = ""
    s: float = 0.0
    flip: str = "a"

    def __post_init__(self):
        X = np.asarray(self.X_BG, dtype=float)
        if X.shape != (4, 4):
            raise ValueError(f"grasp {self.id!r}: X_BG must be 4x4, got shape {X.shape}")
        X.setflags(write=False)
        object.__setattr__(self, "X_BG", X)


def _edge_axes(edge: str) -> tuple[np.ndarray, np.ndarray]:
    """Outward normal n and along-edge direction t of ``edge``, in B."""
    if edge not in EDGES:
        raise ValueError(f"unknown edge {edge!r}; expected one of {EDGES}")
    sign = 1.0 if edge[0] == "+" else -1.0
    if edge[1] == "x":
        return np.array([sign, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    return np.array([0.0, sign, 0.0]), np.array([1.0, 0.0, 0.0])


def _board_size(size_m) -> np.ndarray:
    """``size_m`` as three positive finite lengths [m], or a ParameterError."""
    try:
        size = np.asarray(size_m, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(f"size_m must be three lengths [m], got {size_m!r}") from None
    if size.shape != (3,) or not np.all(np.isfinite(size)) or np.any(size <= 0):
        raise ParameterError(f"size_m must be three positive lengths [m], got {size_m!r}")
    return size


def _length(value, name: str, positive: bool) -> float:
    x = float(value)
    if not (np.isfinite(x) and (x > 0 if positive else x >= 0)):
        sign = "positive" if positive else "non-negative"
        raise ParameterError(f"{name} must be a {sign} length [m], got {value}")
    return x


def grasp_id(edge: str, s: float, flip: str) -> str:
    """The id of the grasp on ``edge`` at ``s`` [m] with ``flip``."""
    return f"{edge}/{s:+.3f}/{flip}"


def edge_grasp(
    size_m: Sequence[float],
    edge: str,
    s: float = 0.0,
    flip: str = "a",
    depth: float = DEFAULT_DEPTH,
) -> Grasp:
    """The grasp on ``edge`` of a board of ``size_m`` = (length, width, thickness) [m].

    z_G = -n (into the board), y_G = +z_B (flip ``a``) or -z_B (flip ``b``),
    x_G = y_G x z_G, p_BG = (half extent along n - depth) n + s t.
    """
    if flip not in FLIPS:
        raise ValueError(f"unknown flip {flip!r}; expected one of {FLIPS}")
    size = _board_size(size_m)
    n, t = _edge_axes(edge)
    half_extent = 0.5 * float(size[0] if edge[1] == "x" else size[1])
    half_length = 0.5 * float(size[1] if edge[1] == "x" else size[0])
    if abs(s) > half_length:
        raise ValueError(f"s = {s} m is beyond edge {edge} of half length {half_length} m")
    z_G = -n
    y_G = np.array([0.0, 0.0, 1.0 if flip == "a" else -1.0])
    x_G = np.cross(y_G, z_G)
    X_BG = np.eye(4)
    X_BG[:3, :3] = np.column_stack([x_G, y_G, z_G])
    X_BG[:3, 3] = (half_extent - depth) * n + s * t
    return Grasp(id=grasp_id(edge, s, flip), X_BG=X_BG, edge=edge, s=float(s), flip=flip)


def edge_grasp_candidates(
    size_m: Sequence[float],
    spacing: float = DEFAULT_SPACING,
    corner_margin: float = DEFAULT_CORNER_MARGIN,
    depth: float = DEFAULT_DEPTH,
    edges: Sequence[str] = EDGES,
    flips: Sequence[str] = FLIPS,
) -> list[Grasp]:
    """Candidate grasps on the board's edges.

    Along each edge, positions s = -s_max, -s_max + spacing, ... symmetric about the edge's
    midpoint (always including 0), with s_max = half the edge length - ``corner_margin``;
    both flips at each position.

    Args:
        size_m: board (length, width, thickness) [m].
        spacing: distance between neighbouring candidates along an edge [m].
        corner_margin: distance kept from each corner [m].
        depth: TCP inside the edge [m].

    Raises:
        ParameterError: a board size that is not three positive lengths, a spacing that
            is not positive, a negative margin or depth.
    """
    size = _board_size(size_m)
    spacing = _length(spacing, "spacing", positive=True)
    corner_margin = _length(corner_margin, "corner_margin", positive=False)
    depth = _length(depth, "depth", positive=False)
    grasps = []
    for edge in edges:
        half_length = 0.5 * float(size[1] if edge[1] == "x" else size[0])
        s_max = half_length - corner_margin
        if s_max < 0:
            continue
        k = int(np.floor(s_max / spacing + 1e-9))
        for s in spacing * np.arange(-k, k + 1):
            for flip in flips:
                grasps.append(edge_grasp(size, edge, float(s), flip, depth))
    return grasps


# ---------------------------------------------------------------------------------------
# The gripper's resistible wrench box
# ---------------------------------------------------------------------------------------

WRENCH_COMPONENTS = ("m_x", "m_y", "m_z", "f_x", "f_y", "f_z")


@dataclass(frozen=True)
class GripperModel:
    """Friction model of a parallel-jaw pinch on the board, and the wrench box it implies.

    Two flat pads of ``pad_width`` (along the edge, x_G) by ``pad_length`` (along the
    approach, z_G) squeeze the board's faces with ``grip_force`` N each, friction
    coefficient ``mu``. The wrench w = [m; f] that the gripper can apply to the board,
    in G about the TCP, is approximated by an axis-aligned box (the paper's resistible
    wrench space), each component bounded independently:

    - f_x, f_z (in the pad plane): friction of both pads, 2 mu N, reduced by 1/sqrt(2) so
      the box lies inside the friction circle: ``|f| <= sqrt(2) mu N``;
    - f_y (along the finger axis, normal to the faces): one pad pushes while the other
      unloads, ``|f_y| <= N``;
    - m_y (twist about the finger axis, in the board's plane): torsional friction of both
      pads, ``|m_y| <= 2 mu N r_t``, r_t = ``torsion_radius`` (for a rectangle a x b,
      about (a + b) / 5.2; 0.0077 m for 20 mm square pads);
    - m_x (about the edge direction), m_z (about the approach axis): the pads' pressure
      centres shift to the pad rims before a pad lifts, ``|m_x| <= N pad_length`` and
      ``|m_z| <= N pad_width``.

    With the defaults (Franka Hand: 70 N continuous grip, mu 0.5 wood on rubber pads,
    20 mm pads) the pinch resists 1.4 N m about the edge, far less than the 4.7 N m a
    2.4 kg board held level by one short edge needs: a one-arm level hold is unstable, a
    tilted or hanging one may be stable.

    Attributes:
        grip_force: squeeze force of each pad, N [N].
        mu: pad-board friction coefficient [-].
        pad_width: pad extent along the edge (x_G) [m].
        pad_length: pad extent along the approach (z_G) [m].
        torsion_radius: effective radius of torsional friction of one pad [m].
    """

    grip_force: float = 70.0
    mu: float = 0.5
    pad_width: float = 0.02
    pad_length: float = 0.02
    torsion_radius: float = 0.0077

    def __post_init__(self):
        for name in ("grip_force", "mu", "pad_width", "pad_length", "torsion_radius"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"GripperModel.{name} must be positive, got {value}")

    def wrench_box(self) -> tuple[np.ndarray, np.ndarray]:
        """(w_min, w_max): bounds on [m_x, m_y, m_z, f_x, f_y, f_z] in G [N m, N]."""
        N, mu = self.grip_force, self.mu
        w_max = np.array(
            [
                N * self.pad_length,
                2.0 * mu * N * self.torsion_radius,
                N * self.pad_width,
                np.sqrt(2.0) * mu * N,
                N,
                np.sqrt(2.0) * mu * N,
            ]
        )
        return -w_max, w_max
