"""Collision model of the two-arm workcell in numpy: sphere arms, box table, obstacle, board.

The model answers three questions, fast and batched:

- :meth:`WorkcellCollisionModel.min_distances`: per configuration, the minimum signed
  distance of every *pair class* (left arm vs table, vs obstacle, vs board, left arm vs
  itself, right arm likewise, left vs right arm, board vs table, board vs obstacle);
- :meth:`WorkcellCollisionModel.in_collision`: whether any of them is below a margin;
- :meth:`WorkcellCollisionModel.distance_constraints`: for the QP controller, the smallest
  signed distances ``d`` and their gradients ``J = dd/dq`` with respect to the 14 joint
  positions ``[q_left, q_right]``, so that ``d + J qdot dt >= d_safe`` is the linearised
  collision constraint of one control tick; :class:`DistanceConstraintTracker` gives the
  same rows tick after tick at a fraction of the cost.

Geometry (monogram notation, ``X_AB`` is the pose of frame B in frame A, 4x4, [m]):

- Each Panda is the union of the collision spheres of
  :data:`bimanual.core.panda.COLLISION_SPHERES` (66 spheres on 12 bodies, the same
  spheres as the URDF and hence as Drake's plant). Body frames: ``panda_link0`` is the
  base; ``panda_link1`` ... ``panda_link7`` are the modified-DH frames L1 ... L7 of
  :mod:`bimanual.core.kinematics`; ``panda_link8`` (flange) is L7 moved 0.107 m along z;
  ``panda_hand`` is the flange turned by ``HAND_YAW`` about z; the fingers are the hand
  frame moved ``FINGER_Z`` = 0.0584 m along z and +-opening/2 along y (left finger +y,
  right finger -y: the URDF's finger joints 1 and 2 have axes +y and -y and open for
  positive values).
- The table, the obstacle and the board are oriented boxes (:class:`Box`): size [m] and
  pose ``X_WBox`` of the box centre. The board's pose is an input of every query.

Signed distances are Drake's: the distance between the two sets when they are apart, minus
the penetration depth (the shortest translation that separates them) when they overlap.
In :meth:`~WorkcellCollisionModel.min_distances` and
:meth:`~WorkcellCollisionModel.in_collision`, sphere-sphere, sphere-box and box-box
distances are exact (box-box: closest corner-box and edge-edge features when apart, the
separating-axis test when overlapping, see :func:`box_box_signed_distance`);
``tests/test_collision.py`` checks them against Drake's
``QueryObject.ComputeSignedDistancePairwiseClosestPoints`` and ``HasCollisions`` on the
station. :meth:`~WorkcellCollisionModel.distance_constraints` represents the board
against the table and the obstacle by samples instead (documented there).

Which pairs are checked:

- arm vs static box (table, obstacle): every body except ``panda_link0`` (welded to the
  world like the boxes; Drake filters it too); ``panda_link1`` is also skipped against a
  box the arm stands on (its base origin lies on the box's surface): it spins about the
  base's z axis at a constant clearance (0.083 m above the table).
- arm vs board: every body, except the gripper bodies (:data:`GRIPPER_BODIES`,
  ``panda_link7`` ... fingers) of an arm that holds the board (the grasp touches the board
  by design).
- left vs right arm: every pair of bodies except the two bases (both welded to the world).
- self-collision of one arm (on by default, ``self_collision=False`` drops it): every
  pair of bodies that the URDF and Drake do not filter: not joined by a joint, not welded
  together, not both in the gripper group, and not (link5, link7) or (link6, link8)
  (:data:`SELF_COLLISION_BODY_PAIRS`: 47 body pairs, 1,494 sphere pairs per arm).
- board vs static box: always (a held board must not hit the table or the obstacle).

Speed. Sphere pairs are pruned by one bounding sphere per body (centre fixed in the body
frame, radius enclosing its spheres, :data:`BOUNDING_RADII`). In the batched queries a
body pair is kept when ``|C_A - C_B| - R_A - R_B`` is at most the class threshold, and
within it a sphere of A is kept when ``|c_i - C_B| - r_i - R_B`` is (likewise for B);
only pairs of kept spheres are evaluated. The threshold is the margin
(:meth:`~WorkcellCollisionModel.in_collision`) or, for the exact minima of
:meth:`~WorkcellCollisionModel.min_distances`, an upper bound of the class minimum (the
distance of one sphere pair per body pair, then the exact minimum of the body pair with
the smallest lower bound). :meth:`~WorkcellCollisionModel.distance_constraints` (one
configuration, where the number of numpy calls rather than of pairs sets the cost) keeps
the body pairs whose bound is below the influence distance and evaluates all their
sphere pairs. A control loop uses a :class:`DistanceConstraintTracker` instead: at a
*refresh* it collects every sphere pair and point-box pair below the influence distance
plus a margin (the candidates), and it evaluates only those, all at once as points
against boxes (a sphere pair is a point against a box of size 0), until the arms or the
board have moved enough that a pair outside them could come within the influence
distance (an exact displacement bound, no assumption on the motion). Its rows are those
of ``distance_constraints``, computed by this second, independent route (the tests
compare them); between refreshes its calls run as compiled loops
(:mod:`bimanual.core._kernels`, when numba is installed: ~10 us instead of ~150 us in
numpy). The forward kinematics is a
compact product of the seven DH transforms (:func:`arm_body_frames`, equal to
:func:`bimanual.core.kinematics.link_transforms` to rounding, and several times faster
for a single configuration). Batches are processed in
blocks of :data:`CHUNK_SIZE` configurations; ``benchmarks/bench_collision.py`` measures
the costs.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bimanual.core import _kernels
from bimanual.core.panda import (
    COLLISION_SPHERES,
    D_FLANGE,
    DH_A,
    DH_ALPHA,
    DH_D,
    EXCLUDED_COLLISION_PAIRS,
    FINGER_Z,
    HAND_YAW,
    NUM_JOINTS,
)

# ---------------------------------------------------------------------------------------
# The sphere model of one arm
# ---------------------------------------------------------------------------------------

ARMS = ("left", "right")

#: Bodies with collision spheres, in the order of their frames in :func:`arm_body_frames`.
BODY_NAMES: tuple[str, ...] = tuple(COLLISION_SPHERES)
NUM_BODIES = len(BODY_NAMES)  # 12

#: Number of arm joints each body's pose depends on (joints 1 .. depth).
BODY_DEPTH = np.array([0, 1, 2, 3, 4, 5, 6, 7, 7, 7, 7, 7])

#: The Franka Hand and the wrist link that carries it (the URDF's ``gripper`` group).
GRIPPER_BODIES = (
    "panda_link7",
    "panda_link8",
    "panda_hand",
    "panda_leftfinger",
    "panda_rightfinger",
)

DEFAULT_FINGER_OPENING = 0.02  # opening between the fingers [m] (the default board thickness)
DEFAULT_INFLUENCE_DISTANCE = 0.10  # rows of distance_constraints below this distance [m]
DEFAULT_BOARD_EDGE_SPACING = 0.02  # board edge samples of distance_constraints [m]
DEFAULT_CACHE_MARGIN = 0.03  # candidate margin of DistanceConstraintTracker [m]

SPHERE_RADII = np.array([r for spheres in COLLISION_SPHERES.values() for r, _ in spheres])
SPHERE_CENTRES_BODY = np.array([c for spheres in COLLISION_SPHERES.values() for _, c in spheres])
#: Index into BODY_NAMES of each sphere's body.
SPHERE_BODY = np.array([b for b, spheres in enumerate(COLLISION_SPHERES.values()) for _ in spheres])
#: Body name of each sphere.
SPHERE_LINK_NAMES: tuple[str, ...] = tuple(BODY_NAMES[b] for b in SPHERE_BODY)
NUM_SPHERES = len(SPHERE_RADII)  # 66
_PRUNE_SLACK = 1e-9  # [m] added to the exact minima's pruning thresholds (rounding)


def _bounding_spheres() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per body: a bounding sphere (centre in the body frame, radius) of all its spheres,
    and the sphere nearest to that centre (used for upper bounds)."""
    centres = np.zeros((NUM_BODIES, 3))
    radii = np.zeros(NUM_BODIES)
    nearest = np.zeros(NUM_BODIES, dtype=int)
    for b in range(NUM_BODIES):
        idx = np.flatnonzero(SPHERE_BODY == b)
        c = SPHERE_CENTRES_BODY[idx]
        centres[b] = 0.5 * (c.min(axis=0) + c.max(axis=0))
        dist = np.linalg.norm(c - centres[b], axis=1)
        radii[b] = np.max(dist + SPHERE_RADII[idx])
        nearest[b] = idx[np.argmin(dist)]
    return centres, radii, nearest


#: Per body: bounding-sphere centre in the body frame [m] and radius [m].
BOUNDING_CENTRES_BODY, BOUNDING_RADII, _NEAREST_SPHERE = _bounding_spheres()


def _self_collision_body_pairs() -> tuple[tuple[int, int], ...]:
    """Body pairs (i < j) of one arm that Drake checks for self-collision with the URDF."""
    index = {name: i for i, name in enumerate(BODY_NAMES)}
    excluded = set()
    chain = [f"panda_link{i}" for i in range(9)] + ["panda_hand"]
    for a, b in zip(chain[:-1], chain[1:], strict=True):  # joints and welds along the chain
        excluded.add(frozenset((a, b)))
    for finger in ("panda_leftfinger", "panda_rightfinger"):
        excluded.add(frozenset(("panda_hand", finger)))
    for i, a in enumerate(GRIPPER_BODIES):  # gripper group (includes the welded link7-hand)
        for b in GRIPPER_BODIES[i + 1 :]:
            excluded.add(frozenset((a, b)))
    for a, b in EXCLUDED_COLLISION_PAIRS:
        excluded.add(frozenset((a, b)))
    pairs = []
    for i in range(NUM_BODIES):
        for j in range(i + 1, NUM_BODIES):
            if frozenset((BODY_NAMES[i], BODY_NAMES[j])) not in excluded:
                pairs.append((i, j))
    assert all(index[BODY_NAMES[i]] == i for i, _ in pairs)
    return tuple(pairs)


#: Body pairs (indices into BODY_NAMES) checked for self-collision within one arm.
SELF_COLLISION_BODY_PAIRS = _self_collision_body_pairs()

# The joint transforms X_L(i-1)Li = RotX(alpha) TransX(a) RotZ(q) TransZ(d) =
#   [[cq, -sq, 0, a], [ca sq, ca cq, -sa, -sa d], [sa sq, sa cq, ca, ca d], [0, 0, 0, 1]]
# as flattened 4x4 matrices _T_TABLE[0] + cos(q) _T_TABLE[1] + sin(q) _T_TABLE[2], (3, 7, 16).
_CA = np.round(np.cos(DH_ALPHA), 15)
_SA = np.round(np.sin(DH_ALPHA), 15)
_T_TABLE = np.zeros((3, NUM_JOINTS, 4, 4))
_T_TABLE[0, :, 0, 3] = DH_A
_T_TABLE[0, :, 1, 2] = -_SA
_T_TABLE[0, :, 1, 3] = -_SA * DH_D
_T_TABLE[0, :, 2, 2] = _CA
_T_TABLE[0, :, 2, 3] = _CA * DH_D
_T_TABLE[0, :, 3, 3] = 1.0
_T_TABLE[1, :, 0, 0] = 1.0
_T_TABLE[1, :, 1, 1] = _CA
_T_TABLE[1, :, 2, 1] = _SA
_T_TABLE[2, :, 0, 1] = -1.0
_T_TABLE[2, :, 1, 0] = _CA
_T_TABLE[2, :, 2, 0] = _SA
_T_TABLE = _T_TABLE.reshape(3, NUM_JOINTS, 16)
# L7 -> flange, hand, left finger, right finger (fingers without their opening).
_X_L7_GRIPPER = np.tile(np.eye(4), (4, 1, 1))
_X_L7_GRIPPER[:, 2, 3] = D_FLANGE
_X_L7_GRIPPER[1:, :2, :2] = [
    [np.cos(HAND_YAW), -np.sin(HAND_YAW)],
    [np.sin(HAND_YAW), np.cos(HAND_YAW)],
]
_X_L7_GRIPPER[2:, 2, 3] += FINGER_Z
_HAND_Y_L7 = _X_L7_GRIPPER[1, :3, 1]  # the hand's y axis in L7: fingers open along it

# Block matrix that maps the stacked body frames (3 x 4 per body) to the sphere centres and
# then the bounding-sphere centres: column s holds [c_s; 1] in the rows of its body.
_POINTS_HOM = np.zeros((NUM_BODIES * 4, NUM_SPHERES + NUM_BODIES))
for _s in range(NUM_SPHERES):
    _b = SPHERE_BODY[_s]
    _POINTS_HOM[4 * _b : 4 * _b + 3, _s] = SPHERE_CENTRES_BODY[_s]
    _POINTS_HOM[4 * _b + 3, _s] = 1.0
for _b in range(NUM_BODIES):
    _POINTS_HOM[4 * _b : 4 * _b + 3, NUM_SPHERES + _b] = BOUNDING_CENTRES_BODY[_b]
    _POINTS_HOM[4 * _b + 3, NUM_SPHERES + _b] = 1.0
del _s, _b
# The same points for the compiled kernels: body and body-frame position of each.
_POINT_BODY = np.r_[SPHERE_BODY, np.arange(NUM_BODIES)].astype(np.int64)
_POINT_LOCAL = np.ascontiguousarray(np.r_[SPHERE_CENTRES_BODY, BOUNDING_CENTRES_BODY])

#: Blocks of this many configurations are processed at once by the batched queries.
CHUNK_SIZE = 512


def _as_pose(X, name: str) -> np.ndarray:
    X = np.asarray(X, dtype=float)
    if X.ndim < 2 or X.shape[-2:] != (4, 4):
        raise ValueError(f"{name} must be a 4x4 pose (..., 4, 4), got shape {X.shape}")
    return X


def arm_body_frames(
    q: np.ndarray, X_WBase: np.ndarray | None = None, finger_opening=DEFAULT_FINGER_OPENING
) -> np.ndarray:
    """Poses of the 12 collision bodies of one arm (:data:`BODY_NAMES`) in the world.

    ``X_WL0 = X_WBase``, ``X_WLi = X_WL(i-1) RotX(alpha_i) TransX(a_i) RotZ(q_i)
    TransZ(d_i)`` (i = 1 ... 7), ``X_WFlange = X_WL7 TransZ(0.107)``,
    ``X_WHand = X_WFlange RotZ(HAND_YAW)``, ``X_WLeftFinger = X_WHand Trans(0, w/2, FINGER_Z)``,
    ``X_WRightFinger = X_WHand Trans(0, -w/2, FINGER_Z)`` with w the finger opening.

    Args:
        q: joint positions (..., 7) [rad].
        X_WBase: pose of ``panda_link0`` in the world (4, 4) or (..., 4, 4); identity
            (base frame) if None.
        finger_opening: opening between the fingers [m], scalar or broadcastable
            against ``q.shape[:-1]``; each finger moves half of it.

    Returns:
        X_WBody: (..., 12, 4, 4).
    """
    q = np.asarray(q, dtype=float)
    if q.ndim == 0 or q.shape[-1] != NUM_JOINTS:
        raise ValueError(f"q must have 7 entries on its last axis, got shape {q.shape}")
    lead = q.shape[:-1]
    X_WBase = np.eye(4) if X_WBase is None else _as_pose(X_WBase, "X_WBase")
    lead = np.broadcast_shapes(lead, X_WBase.shape[:-2], np.shape(finger_opening))
    n = int(np.prod(lead))
    qf = np.broadcast_to(q, (*lead, NUM_JOINTS)).reshape(n, NUM_JOINTS)
    Xb = np.broadcast_to(X_WBase, (*lead, 4, 4)).reshape(n, 4, 4)
    w = np.broadcast_to(np.asarray(finger_opening, dtype=float), lead).reshape(n)
    return _body_frames(qf, Xb, w).reshape(*lead, NUM_BODIES, 4, 4)


def _body_frames(q: np.ndarray, X_WBase: np.ndarray, opening: np.ndarray) -> np.ndarray:
    """arm_body_frames on flat inputs: q (n, 7), X_WBase (n, 4, 4), opening (n,)."""
    n = q.shape[0]
    T = (
        _T_TABLE[0] + np.cos(q)[..., None] * _T_TABLE[1] + np.sin(q)[..., None] * _T_TABLE[2]
    ).reshape(n, NUM_JOINTS, 4, 4)
    X = np.empty((n, NUM_BODIES, 4, 4))
    X[:, 0] = X_WBase
    for i in range(NUM_JOINTS):
        np.matmul(X[:, i], T[:, i], out=X[:, i + 1])
    G = np.repeat(_X_L7_GRIPPER[None], n, axis=0)
    half = (0.5 * opening)[:, None] * _HAND_Y_L7
    G[:, 2, :3, 3] += half
    G[:, 3, :3, 3] -= half
    np.matmul(X[:, 7:8], G, out=X[:, 8:])
    return X


def _body_points(X: np.ndarray) -> np.ndarray:
    """Sphere centres then bounding-sphere centres in the world, (n, 66 + 12, 3), from the
    body frames X (n, 12, 4, 4)."""
    n = X.shape[0]
    F = X[:, :, :3, :].transpose(0, 2, 1, 3).reshape(n, 3, NUM_BODIES * 4)
    return (F @ _POINTS_HOM).transpose(0, 2, 1)


def arm_spheres(
    q: np.ndarray, X_WBase: np.ndarray | None = None, finger_opening=DEFAULT_FINGER_OPENING
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All collision spheres of one arm.

    The order is fixed: the spheres of :data:`bimanual.core.panda.COLLISION_SPHERES` body
    by body (``panda_link0`` ... ``panda_link8``, ``panda_hand``, left finger, right
    finger), in the order listed there; :data:`SPHERE_LINK_NAMES` names each sphere's body.

    Args:
        q: joint positions (..., 7) [rad].
        X_WBase: pose of the arm's base in the world (4, 4) or (..., 4, 4); None: the
            centres are in the base frame.
        finger_opening: opening between the fingers [m] (scalar or (...,)).

    Returns:
        centres p_WS: (..., 66, 3) [m]; radii: (66,) [m]; link_index: (66,) index into
        :data:`BODY_NAMES` of each sphere's body.
    """
    X = arm_body_frames(q, X_WBase, finger_opening)
    lead = X.shape[:-3]
    P = _body_points(X.reshape(-1, NUM_BODIES, 4, 4))[:, :NUM_SPHERES]
    return P.reshape(*lead, NUM_SPHERES, 3), SPHERE_RADII.copy(), SPHERE_BODY.copy()


def _point_jacobians(X: np.ndarray, p: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """Translational Jacobians of points rigidly attached to arm bodies.

    Args:
        X: body frames (n, 12, 4, 4) of the arm carrying each point.
        p: points (n, 3) in the world.
        depth: (n,) number of joints the point moves with.

    Returns:
        J: (n, 3, 7), column j = z_j x (p - o_j) for j < depth, else 0.
    """
    z = X[:, 1:8, :3, 2]  # (n, 7, 3): joint axes
    o = X[:, 1:8, :3, 3]  # joint frame origins
    r = p[:, None, :] - o
    J = np.stack(
        (
            z[..., 1] * r[..., 2] - z[..., 2] * r[..., 1],
            z[..., 2] * r[..., 0] - z[..., 0] * r[..., 2],
            z[..., 0] * r[..., 1] - z[..., 1] * r[..., 0],
        ),
        axis=1,
    )
    return J * (np.arange(NUM_JOINTS) < depth[:, None])[:, None, :]


def sphere_point_jacobians(
    q: np.ndarray, X_WBase: np.ndarray | None = None, finger_opening=DEFAULT_FINGER_OPENING
) -> np.ndarray:
    """Translational Jacobians of all sphere centres of one arm, in the world frame.

    A sphere centre p on body k moves with joints 1 ... k (``panda_link8``, the hand and
    the fingers with all seven; the finger opening is not a variable): column j of its
    Jacobian is ``z_j x (p - o_j)`` for j <= k and zero otherwise, with z_j the axis and
    o_j the origin of joint frame Lj in the world, so that ``v_WS = J qdot``.

    Args:
        q: joint positions (..., 7) [rad].
        X_WBase: pose of the base in the world (4, 4) or (..., 4, 4); None: base frame.
        finger_opening: opening between the fingers [m].

    Returns:
        J: (..., 66, 3, 7) [m/rad].
    """
    X = arm_body_frames(q, X_WBase, finger_opening)
    lead = X.shape[:-3]
    X = X.reshape(-1, NUM_BODIES, 4, 4)
    n = X.shape[0]
    p = _body_points(X)[:, :NUM_SPHERES].reshape(n * NUM_SPHERES, 3)
    Xs = np.repeat(X, NUM_SPHERES, axis=0)
    depth = np.tile(BODY_DEPTH[SPHERE_BODY], n)
    return _point_jacobians(Xs, p, depth).reshape(*lead, NUM_SPHERES, 3, NUM_JOINTS)


# ---------------------------------------------------------------------------------------
# Primitive signed distances
# ---------------------------------------------------------------------------------------


def _norm(v: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("...i,...i->...", v, v))


def _unit(v: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """v / |v|, or ``fallback`` where |v| = 0."""
    n = _norm(v)[..., None]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0.0, v / n, fallback)


_EZ = np.array([0.0, 0.0, 1.0])


def _unit_rows(v: np.ndarray) -> np.ndarray:
    """Rows of v (r, 3) normalised; +z for zero rows."""
    n = np.sqrt(np.einsum("ij,ij->i", v, v))
    if n.all():
        return v / n[:, None]
    out = v / np.where(n > 0.0, n, 1.0)[:, None]
    out[n == 0.0] = _EZ
    return out


def _cross_last(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product along the last axis (broadcast), cheaper than np.cross on small arrays."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0), axis=-1)


# Levi-Civita symbol: cross(a, b)_i = eps_ijk a_j b_k.
_EPS = np.zeros((3, 3, 3))
for _i, _j, _k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
    _EPS[_i, _j, _k], _EPS[_i, _k, _j] = 1.0, -1.0
del _i, _j, _k


def _cross_small(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product along the last axis (broadcast) as one einsum: cheaper than
    _cross_last for the few vectors of one configuration."""
    return np.einsum("ijk,...j,...k->...i", _EPS, a, b)


def _take2(a: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """``a[i, j]`` for index arrays of one shape (a flat take: faster than fancy indexing)."""
    return a.reshape(a.shape[0] * a.shape[1], *a.shape[2:]).take(i * a.shape[1] + j, axis=0)


def sphere_sphere_signed_distance(
    c_A: np.ndarray, r_A, c_B: np.ndarray, r_B
) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance between spheres A and B, ``d = |c_A - c_B| - r_A - r_B``.

    Args:
        c_A, c_B: centres (..., 3) [m] (broadcast); r_A, r_B: radii [m] (broadcast).

    Returns:
        d: (...,) [m]; grad: (..., 3) ``dd/dc_A = (c_A - c_B) / |c_A - c_B|`` (+z for
        concentric spheres); ``dd/dc_B = -grad``.
    """
    v = np.asarray(c_A, dtype=float) - np.asarray(c_B, dtype=float)
    d = _norm(v) - r_A - r_B
    return d, _unit(v, _EZ)


def _point_box_local(p: np.ndarray, h: np.ndarray):
    """Signed distance of points p (..., 3) to the box [-h, h] (p, h in the box frame),
    with its gradient and the nearest point of the box's surface, all in the box frame.

    Outside: ``|p - clamp(p)|``, gradient ``(p - clamp(p)) / |.|``, witness ``clamp(p)``.
    Inside: ``max_k (|p_k| - h_k)`` (minus the distance to the nearest face), gradient the
    outward normal of that face, witness the projection onto it.
    """
    a = np.abs(p)
    e = a - h
    out = np.maximum(e, 0.0)
    dist_out = _norm(out)
    k = np.argmax(e, axis=-1)
    e_max = np.take_along_axis(e, k[..., None], axis=-1)[..., 0]
    inside = e_max < 0.0
    d = np.where(inside, e_max, dist_out)
    sign = np.where(p >= 0.0, 1.0, -1.0)
    clamp = np.clip(p, -h, h)
    with np.errstate(invalid="ignore", divide="ignore"):
        g_out = sign * out / dist_out[..., None]
    face = np.arange(3) == k[..., None]
    g_in = np.where(face, sign, 0.0)
    g = np.where(inside[..., None], g_in, g_out)
    g = np.where(np.isfinite(g), g, g_in)  # on the surface: the face normal
    w = np.where(inside[..., None] & face, sign * h, clamp)
    return d, g, w


def _box_witness(p: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gradient of the signed distance and nearest surface point (rows (r, 3), box frame)
    for points p (r, 3) and boxes [-h, h] (r, 3); see _point_box_local."""
    clamp = np.minimum(np.maximum(p, -h), h)
    v = p - clamp
    n = np.sqrt(np.einsum("ij,ij->i", v, v))
    if n.all():  # every point outside its box
        return v / n[:, None], clamp
    _, g, w = _point_box_local(p, h)
    return g, w


def _to_box_frame(S, R: np.ndarray, t: np.ndarray):
    """Components (3 arrays) of points S (3, ...) in the frame of a box with axes R (3, 3)
    and centre t (3,): ``p_i = sum_j R_ji (S_j - t_j)`` (no rotation when R = I)."""
    D = [S[j] - t[j] for j in range(3)]
    if np.array_equal(R, np.eye(3)):
        return D
    return [R[0, i] * D[0] + R[1, i] * D[1] + R[2, i] * D[2] for i in range(3)]


def _box_distance_components(p, h) -> np.ndarray:
    """Signed distance to the box [-h, h] of points given as three component arrays p[0],
    p[1], p[2] in the box frame: ``|max(|p| - h, 0)| + min(max_k (|p_k| - h_k), 0)``."""
    e = [np.abs(p[i]) - h[i] for i in range(3)]
    o = [np.maximum(x, 0.0) for x in e]
    inside = np.minimum(np.maximum(np.maximum(e[0], e[1]), e[2]), 0.0)
    return np.sqrt(o[0] * o[0] + o[1] * o[1] + o[2] * o[2]) + inside


def _ragged(start: np.ndarray, count: np.ndarray, flat: np.ndarray, sel: np.ndarray):
    """Concatenation of the ragged rows ``flat[start[s] : start[s] + count[s]]`` for s in
    sel, with the index into sel of each element."""
    c = count[sel]
    e = np.repeat(np.arange(len(sel)), c)
    offset = np.repeat(start[sel] - (np.cumsum(c) - c), c)
    return e, flat[offset + np.arange(len(e))]


def _dist(Pf: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """|P_i - P_j| for points Pf (3, m) and index arrays i, j."""
    d = Pf[0].take(i) - Pf[0].take(j)
    s = d * d
    d = Pf[1].take(i) - Pf[1].take(j)
    s += d * d
    d = Pf[2].take(i) - Pf[2].take(j)
    s += d * d
    return np.sqrt(s)


def sphere_box_signed_distance(
    c: np.ndarray, r, X_WBox: np.ndarray, size: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance from a sphere to a solid oriented box (negative inside).

    With ``p = R_WBox^T (c - p_WBox)`` the centre in the box frame and h = size / 2:
    outside the box ``d = |p - clamp(p, -h, h)| - r``; inside
    ``d = max_k (|p_k| - h_k) - r`` (exact: the distance from the centre to the box's
    surface, negated, minus the radius).

    Args:
        c: sphere centres (..., 3) [m]; r: radii [m] (broadcast).
        X_WBox: box pose (4, 4) or (..., 4, 4) (centre and axes); size: edge lengths (3,).

    Returns:
        d: (...,) [m]; grad: (..., 3) unit ``dd/dc`` in the world (the direction from
        the nearest box point to the centre; the face normal inside).
    """
    X = _as_pose(X_WBox, "X_WBox")
    h = 0.5 * np.asarray(size, dtype=float)
    R = X[..., :3, :3]
    p = np.einsum("...ji,...j->...i", R, np.asarray(c, dtype=float) - X[..., :3, 3])
    d, g, _ = _point_box_local(p, h)
    return d - r, np.einsum("...ij,...j->...i", R, g)


def sphere_halfspace_signed_distance(
    c: np.ndarray, r, normal: np.ndarray = _EZ, offset: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance from a sphere to the half-space ``{x : normal . x <= offset}``.

    ``d = normal . c - offset - r`` (normal a unit vector); the table top is
    ``normal = +z, offset = 0`` (the model itself treats the table as a box).

    Returns:
        d: (...,) [m]; grad: (..., 3) = normal.
    """
    normal = np.asarray(normal, dtype=float)
    normal = normal / np.linalg.norm(normal)
    c = np.asarray(c, dtype=float)
    d = c @ normal - offset - r
    return d, np.broadcast_to(normal, c.shape).copy()


_CORNERS = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)


def _segment_closest(P1, D1, P2, D2):
    """Parameters s, t in [0, 1] of the closest points of the segments P1 + s D1 and
    P2 + t D2 (Ericson, Real-Time Collision Detection, sec. 5.1.9), rows (m, 3); segments
    of positive length."""
    r = P1 - P2
    a = np.einsum("mi,mi->m", D1, D1)
    e = np.einsum("mi,mi->m", D2, D2)
    b = np.einsum("mi,mi->m", D1, D2)
    c = np.einsum("mi,mi->m", D1, r)
    f = np.einsum("mi,mi->m", D2, r)
    denom = a * e - b * b
    general = denom > 1e-12 * a * e  # not parallel
    s = np.where(general, np.clip((b * f - c * e) / np.where(general, denom, 1.0), 0.0, 1.0), 0.0)
    t = (b * s + f) / e
    s = np.where(
        t < 0.0, np.clip(-c / a, 0.0, 1.0), np.where(t > 1.0, np.clip((b - c) / a, 0, 1), s)
    )
    return s, np.clip(t, 0.0, 1.0)


def _box_separations(RA, tA, hA, RB, tB, hB):
    """Separations of m box pairs along their 15 candidate axes (see _box_box): sep
    (m, 15) (-inf for parallel edge pairs), the unit axes (m, 15, 3), ``u . (tB - tA)``
    (m, 15), the 9 cross axes (m, 9, 3), and tB - tA."""
    m = len(tA)
    RtA, RtB = RA.transpose(0, 2, 1), RB.transpose(0, 2, 1)
    cross = _cross_last(RtA[:, :, None, :], RtB[:, None, :, :]).reshape(m, 9, 3)
    length = np.sqrt(np.einsum("mki,mki->mk", cross, cross))
    valid = length > 1e-9
    cross /= np.where(valid, length, 1.0)[..., None]
    axes = np.concatenate((RtA, RtB, cross), axis=1)  # (m, 15, 3)
    tAB = tB - tA
    along = np.einsum("mki,mi->mk", axes, tAB)
    sep = (
        np.abs(along)
        - np.einsum("mkj,mj->mk", np.abs(axes @ RA), hA)
        - np.einsum("mkj,mj->mk", np.abs(axes @ RB), hB)
    )
    sep[:, 6:][~valid] = -np.inf
    return sep, axes, along, cross, tAB


def _box_box(RA, tA, hA, RB, tB, hB) -> dict:
    """Signed distance of m box pairs A, B and the features that realise it.

    Boxes: axes R (m, 3, 3) (columns), centres t (m, 3), half extents h (m, 3).

    Separating-axis test on the 15 candidate axes u (3 + 3 face normals, 9 unit cross
    products a_i x b_j of edge directions; parallel pairs skipped): the separation along u
    is ``|u.(tB - tA)| - sum_k hA_k |u.a_k| - sum_k hB_k |u.b_k|``. The boxes overlap iff
    every separation is <= 0, and the penetration depth is then minus the largest
    separation (the shortest separating translation of two convex polytopes is along a
    face normal of their Minkowski difference, i.e. along one of these axes).

    Apart, the closest points realise one of: a corner of A against the solid box B, a
    corner of B against A (covering vertex-face, vertex-edge, vertex-vertex and parallel
    edges), or two non-parallel edges with interior closest points. In the last case the
    distance is the separation along their cross axis, which is then the largest
    separation of all cross axes, and the two edges are the support edges of A (along a_i,
    farthest towards B) and of B (along b_j, farthest towards A) on that axis. So the 16
    corner distances and one segment distance, each at least the true distance, contain
    it: their minimum is exact.

    Returns:
        dict with ``"d"`` (m,) the signed distance [m]; ``"corner_d"`` (m, 16) the
        distances of A's corners to B (0-7) and of B's corners to A (8-15), with
        ``"corners"`` (m, 16, 3) in the world and ``"corner_local"`` (m, 16, 3) in the
        other box's frame; ``"edge"``: (d (m,), p_A (m, 3), p_B, interior (m,): both
        closest points strictly inside their edges, u (m, 3) unit cross axis from A to B);
        ``"sat"``: (depth (m,), <= 0 when apart, axis (m, 3) unit, from B towards A).
    """
    m = len(tA)
    ar = np.arange(m)
    RtA, RtB = RA.transpose(0, 2, 1), RB.transpose(0, 2, 1)
    cA = tA[:, None] + (_CORNERS * hA[:, None]) @ RtA
    cB = tB[:, None] + (_CORNERS * hB[:, None]) @ RtB
    lA = (cA - tB[:, None]) @ RB  # A's corners in B's frame
    lB = (cB - tA[:, None]) @ RA
    local = np.concatenate((lA, lB), axis=1)
    hh = np.concatenate((np.repeat(hB[:, None], 8, 1), np.repeat(hA[:, None], 8, 1)), axis=1)
    e = np.abs(local) - hh
    o = np.maximum(e, 0.0)
    corner_d = np.sqrt(np.einsum("mci,mci->mc", o, o)) + np.minimum(e.max(axis=2), 0.0)
    out = {"corner_d": corner_d, "corners": np.concatenate((cA, cB), 1), "corner_local": local}

    sep, axes, along, cross, tAB = _box_separations(RA, tA, hA, RB, tB, hB)
    k = np.argmax(sep, axis=1)
    best = sep[ar, k]
    axis = axes[ar, k]
    out["sat"] = (-best, np.where((along[ar, k] >= 0.0)[:, None], -axis, axis))

    # Support edges on the cross axis of largest separation, u oriented from A to B.
    kc = np.argmax(sep[:, 6:], axis=1)
    u = cross[ar, kc]
    u *= np.where(np.einsum("mi,mi->m", u, tAB) >= 0.0, 1.0, -1.0)[:, None]
    i, j = kc // 3, kc % 3
    sA = np.where(np.einsum("mki,mk->mi", RA, u) >= 0.0, 1.0, -1.0)
    sB = np.where(np.einsum("mki,mk->mi", RB, u) >= 0.0, -1.0, 1.0)
    sA[ar, i] = -1.0  # the edge's start: -h_i along its own axis
    sB[ar, j] = -1.0
    P1 = tA + np.einsum("mij,mj->mi", RA, sA * hA)
    P2 = tB + np.einsum("mij,mj->mi", RB, sB * hB)
    D1 = (2.0 * hA[ar, i])[:, None] * RtA[ar, i]
    D2 = (2.0 * hB[ar, j])[:, None] * RtB[ar, j]
    s, t = _segment_closest(P1, D1, P2, D2)
    pA = P1 + s[:, None] * D1
    pB = P2 + t[:, None] * D2
    v = pA - pB
    d_edge = np.sqrt(np.einsum("mi,mi->m", v, v))
    eps = 1e-9
    interior = (s > eps) & (s < 1.0 - eps) & (t > eps) & (t < 1.0 - eps)
    out["edge"] = (d_edge, pA, pB, interior, u)
    out["d"] = np.where(best > 0.0, np.minimum(corner_d.min(axis=1), d_edge), best)
    return out


def box_box_signed_distance(
    X_WA: np.ndarray, size_A: np.ndarray, X_WB: np.ndarray, size_B: np.ndarray
) -> np.ndarray:
    """Exact signed distance between two solid oriented boxes.

    Apart: the smallest of the distances from each box's 8 corners to the other solid box
    and of one edge-edge segment distance (the support edges on the separating cross axis
    of largest separation); overlapping: minus the penetration depth, from the
    separating-axis test on the 15 candidate axes. See the derivation in ``_box_box``.

    Args:
        X_WA, X_WB: box poses (..., 4, 4) (centres and axes), broadcast.
        size_A, size_B: edge lengths (..., 3) [m].

    Returns:
        d: (...,) [m].
    """
    XA = _as_pose(X_WA, "X_WA")
    XB = _as_pose(X_WB, "X_WB")
    hA = 0.5 * np.asarray(size_A, dtype=float)
    hB = 0.5 * np.asarray(size_B, dtype=float)
    lead = np.broadcast_shapes(XA.shape[:-2], XB.shape[:-2], hA.shape[:-1], hB.shape[:-1])
    XA = np.broadcast_to(XA, (*lead, 4, 4)).reshape(-1, 4, 4)
    XB = np.broadcast_to(XB, (*lead, 4, 4)).reshape(-1, 4, 4)
    hA = np.broadcast_to(hA, (*lead, 3)).reshape(-1, 3)
    hB = np.broadcast_to(hB, (*lead, 3)).reshape(-1, 3)
    d = _box_box(XA[:, :3, :3], XA[:, :3, 3], hA, XB[:, :3, :3], XB[:, :3, 3], hB)["d"]
    return d.reshape(lead)


# ---------------------------------------------------------------------------------------
# The workcell
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Box:
    """A static box of the workcell.

    Attributes:
        name: name of the box (``"table"``, ``"obstacle"``): the pair classes are named
            after it.
        size: edge lengths along the box's x, y, z axes (3,) [m].
        X_WBox: pose of the box's centre and axes in the world (4, 4).
    """

    name: str
    size: np.ndarray = field(repr=False)
    X_WBox: np.ndarray = field(repr=False)

    def __post_init__(self):
        size = np.asarray(self.size, dtype=float).reshape(-1)
        if size.shape != (3,) or not np.all(size > 0):
            raise ValueError(f"box {self.name!r}: size must be three positive lengths")
        X = _as_pose(self.X_WBox, f"box {self.name!r}: X_WBox")
        if X.shape != (4, 4):
            raise ValueError(f"box {self.name!r}: X_WBox must be one 4x4 pose")
        size.setflags(write=False)
        X = X.copy()
        X.setflags(write=False)
        object.__setattr__(self, "size", size)
        object.__setattr__(self, "X_WBox", X)

    def signed_distance(self, p_W: np.ndarray) -> np.ndarray:
        """Signed distance of points (..., 3) [m] to the box (negative inside)."""
        R, t = self.X_WBox[:3, :3], self.X_WBox[:3, 3]
        return _point_box_local((np.asarray(p_W, float) - t) @ R, 0.5 * self.size)[0]


# Attachment codes of a witness point, for the constraint Jacobians: arm a, body b is
# a * 12 + b; a static box; the board.
_STATIC = 2 * NUM_BODIES
_BOARD = 2 * NUM_BODIES + 1
_PTS = NUM_SPHERES + NUM_BODIES  # points per arm in _body_points: spheres, bounding centres


def _rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (SDFormat's and Drake's roll-pitch-yaw)."""
    cr, sr, cp, sp, cy, sy = (f(a) for a in (roll, pitch, yaw) for f in (np.cos, np.sin))
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def sdf_collision_boxes(path: str | Path) -> list[tuple[str, str, np.ndarray, np.ndarray]]:
    """The box collision geometries of an SDFormat file.

    Reads ``<model><link><collision>`` elements: their ``<pose>`` (``x y z roll pitch yaw``
    in the link frame) and ``<geometry><box><size>``.

    Returns:
        One ``(link name, collision name, X_LinkBox (4, 4), size (3,))`` per collision.

    Raises:
        ValueError: a collision geometry is not a box, or a pose is relative to another
            frame than its link.
    """
    root = ET.parse(path).getroot()
    boxes = []
    for link in root.iter("link"):
        for collision in link.findall("collision"):
            where = f"{path}: link {link.get('name')!r}, collision {collision.get('name')!r}"
            box = collision.find("geometry/box/size")
            if box is None:
                raise ValueError(f"{where}: only box collision geometry is supported")
            X = np.eye(4)
            pose = collision.find("pose")
            if pose is not None:
                if pose.get("relative_to") not in (None, "", link.get("name")):
                    raise ValueError(f"{where}: poses relative to other frames are not supported")
                x, y, z, roll, pitch, yaw = (float(v) for v in pose.text.split())
                X[:3, :3] = _rpy_matrix(roll, pitch, yaw)
                X[:3, 3] = (x, y, z)
            size = np.array([float(v) for v in box.text.split()])
            boxes.append((link.get("name"), collision.get("name"), X, size))
    return boxes


def _class_names(box_names: Sequence[str], self_collision: bool) -> tuple[str, ...]:
    names = []
    for arm in ARMS:
        if self_collision:
            names.append(f"{arm}_self")
        names += [f"{arm}_{b}" for b in box_names]
        names.append(f"{arm}_board")
    names.append("left_right")
    names += [f"board_{b}" for b in box_names]
    return tuple(names)


class WorkcellCollisionModel:
    """Signed distances between the two sphere arms, the static boxes and the board.

    Every query takes the two arms' joint positions ``q_left``, ``q_right`` (..., 7) [rad]
    (broadcast against each other), the board pose ``X_WB`` ((4, 4) or (..., 4, 4), None:
    no board), the arms holding the board ``held_by`` (``()``, ``"left"``, ``"right"`` or
    ``("left", "right")``, or the names of ``arm_names``) and the finger openings [m]
    (None: the board's thickness for both arms; a scalar or a numpy array (...,): the same
    for both arms; a tuple or list ``(w_left, w_right)`` of scalars or (...,) arrays).

    Args:
        board_size: edge lengths of the board (3,) [m] (B at its centre).
        boxes: the static boxes (table, obstacles).
        X_WBase_left, X_WBase_right: poses of the arms' bases in the world (4, 4).
        self_collision: also check each arm against itself (the pairs of
            :data:`SELF_COLLISION_BODY_PAIRS`).
        board_edge_spacing: largest spacing of the board's edge samples in
            :meth:`distance_constraints` [m].
        arm_names: other names of (left, right) accepted in ``held_by`` (the scenario's
            model instance names with :meth:`from_scenario`).

    Attributes:
        pair_classes: names of the pair classes, the keys of :meth:`min_distances`.
        boxes: the static boxes; board_size: (3,) [m]; X_WBase: {"left", "right"}: (4, 4).
    """

    def __init__(
        self,
        board_size: Sequence[float],
        boxes: Sequence[Box],
        X_WBase_left: np.ndarray,
        X_WBase_right: np.ndarray,
        *,
        self_collision: bool = True,
        board_edge_spacing: float = DEFAULT_BOARD_EDGE_SPACING,
        arm_names: Sequence[str] = ARMS,
    ):
        board_size = np.asarray(board_size, dtype=float).reshape(-1)
        if board_size.shape != (3,) or not np.all(board_size > 0):
            raise ValueError(f"board_size must be three positive lengths, got {board_size}")
        names = [b.name for b in boxes]
        if len(set(names)) != len(names) or "board" in names or "self" in names:
            raise ValueError(f"box names must be unique and not 'board' or 'self': {names}")
        self.board_size = board_size
        self.boxes = tuple(boxes)
        self.X_WBase = {
            "left": _as_pose(X_WBase_left, "X_WBase_left").reshape(4, 4).copy(),
            "right": _as_pose(X_WBase_right, "X_WBase_right").reshape(4, 4).copy(),
        }
        self.self_collision = bool(self_collision)
        self.arm_names = tuple(arm_names)
        if len(self.arm_names) != 2 or len(set(self.arm_names)) != 2:
            raise ValueError(f"arm_names must be two distinct names, got {arm_names}")
        self.pair_classes = _class_names(names, self.self_collision)
        self._col = {name: i for i, name in enumerate(self.pair_classes)}
        nb = len(self.boxes)
        self._box_R = np.array([b.X_WBox[:3, :3] for b in self.boxes]).reshape(nb, 3, 3)
        self._box_t = np.array([b.X_WBox[:3, 3] for b in self.boxes]).reshape(nb, 3)
        self._box_h = np.array([0.5 * b.size for b in self.boxes]).reshape(nb, 3)
        self._board_h = 0.5 * board_size
        self._X_WBase2 = np.stack((self.X_WBase["left"], self.X_WBase["right"]))
        self._radius = np.tile(np.r_[SPHERE_RADII, np.zeros(NUM_BODIES)], 2)  # per point id
        self._build_box_masks()
        self._build_sphere_pairs()
        self._build_tick_tables()
        self._build_board_samples(float(board_edge_spacing))

    # Construction -----------------------------------------------------------------------

    @classmethod
    def from_scenario(cls, scenario=None, *, self_collision: bool = True):
        """The model of a scenario's workcell (default: :func:`bimanual.scenario.load_scenario`).

        Reads the same numbers as the station: the scenario's model directives (flattened
        with Drake's ``FlattenModelDirectives``) give the arms' base welds
        (``world`` -> ``<arm>::panda_link0``) and the welded SDFormat models, whose box
        collision geometries (:func:`sdf_collision_boxes`) become the static boxes, named
        after their model (``table``, ``obstacle``; ``model/collision`` when a model has
        several); the board's size is ``scenario.board.size_m``. ``scenario.arms`` is
        (left, right).

        Raises:
            ValueError: an arm's base or a model is not welded to the world, or a static
                model is not an SDFormat file of boxes.
        """
        from pydrake.multibody.parsing import FlattenModelDirectives, ModelDirectives, PackageMap

        from bimanual.models import models_dir
        from bimanual.scenario import load_scenario

        if scenario is None:
            scenario = load_scenario()
        package_map = PackageMap()
        package_map.AddPackageXml(str(models_dir() / "package.xml"))
        flat = FlattenModelDirectives(ModelDirectives(directives=scenario.directives), package_map)
        models, welds = [], {}
        for d in flat.directives:
            if d.add_model is not None:
                models.append((d.add_model.name, d.add_model.file))
            if d.add_weld is not None:
                X = np.eye(4)
                if d.add_weld.X_PC is not None:
                    X = d.add_weld.X_PC.GetDeterministicValue().GetAsMatrix4()
                welds[d.add_weld.child] = (d.add_weld.parent, X)

        def world_weld(child: str) -> np.ndarray:
            parent, X = welds.get(child, (None, None))
            if parent != "world":
                raise ValueError(f"scenario: {child} must be welded to the world")
            return X

        arms = list(scenario.arms)
        X_WBase = [world_weld(f"{arm}::panda_link0") for arm in arms]
        boxes = []
        for name, url in models:
            if name in arms:
                continue
            path = package_map.ResolveUrl(url)
            if not path.endswith(".sdf"):
                raise ValueError(f"scenario: model {name} ({url}) is not an SDFormat file")
            found = sdf_collision_boxes(path)
            for link, collision, X_LinkBox, size in found:
                X_WBox = world_weld(f"{name}::{link}") @ X_LinkBox
                box_name = name if len(found) == 1 else f"{name}/{collision}"
                boxes.append(Box(box_name, size, X_WBox))
        return cls(
            scenario.board.size_m,
            boxes,
            X_WBase[0],
            X_WBase[1],
            self_collision=self_collision,
            arm_names=arms,
        )

    def _build_box_masks(self) -> None:
        """Allowed (box, arm sphere) pairs: link0 never, link1 not against a box its arm
        stands on."""
        nb = len(self.boxes)
        allowed = np.ones((nb, 2, NUM_SPHERES), dtype=bool)
        allowed[:, :, SPHERE_BODY == 0] = False
        for k, box in enumerate(self.boxes):
            for a, arm in enumerate(ARMS):
                if abs(box.signed_distance(self.X_WBase[arm][:3, 3])) < 1e-6:
                    allowed[k, a, SPHERE_BODY == 1] = False
        self._box_allowed = allowed.reshape(nb, 2 * NUM_SPHERES)
        gripper = np.isin(np.array(SPHERE_LINK_NAMES), GRIPPER_BODIES)
        self._board_allowed = {}
        for held in ((), (0,), (1,), (0, 1)):
            mask = np.ones((2, NUM_SPHERES), dtype=bool)
            for a in held:
                mask[a, gripper] = False
            self._board_allowed[held] = mask.reshape(-1)

    def _build_sphere_pairs(self) -> None:
        """Body pairs of the sphere-sphere classes (sorted by class) and their spheres.

        Point ids: arm a's sphere s is ``a * 78 + s``, its body b's bounding centre
        ``a * 78 + 66 + b`` (the layout of :meth:`_frames_and_points`).
        """
        body_pairs = []  # (arm_a, body_a, arm_b, body_b, class column)
        for a, arm in enumerate(ARMS):
            if self.self_collision:
                col = self._col[f"{arm}_self"]
                body_pairs += [(a, i, a, j, col) for i, j in SELF_COLLISION_BODY_PAIRS]
        col = self._col["left_right"]
        body_pairs += [
            (0, i, 1, j, col)
            for i in range(NUM_BODIES)
            for j in range(NUM_BODIES)
            if not (i == 0 and j == 0)
        ]
        body_pairs.sort(key=lambda p: p[4])
        arm_a, body_a, arm_b, body_b, cols = np.array(body_pairs, dtype=int).T
        self._bp_att = np.stack((arm_a * NUM_BODIES + body_a, arm_b * NUM_BODIES + body_b), 1)
        self._bp_bound = np.stack(
            (arm_a * _PTS + NUM_SPHERES + body_a, arm_b * _PTS + NUM_SPHERES + body_b), 1
        )
        self._bp_RA = BOUNDING_RADII[body_a]
        self._bp_RB = BOUNDING_RADII[body_b]
        self._bp_R = self._bp_RA + self._bp_RB
        nearest_a, nearest_b = _NEAREST_SPHERE[body_a], _NEAREST_SPHERE[body_b]
        self._bp_rep = np.stack((arm_a * _PTS + nearest_a, arm_b * _PTS + nearest_b), 1)
        self._bp_rep_r = SPHERE_RADII[nearest_a] + SPHERE_RADII[nearest_b]
        self._ss_cols, self._ss_starts, self._bp_local = np.unique(
            cols, return_index=True, return_inverse=True
        )
        # Spheres of each side of each body pair (ragged: start, count, flat ids).
        sides = []
        for arm, body in ((arm_a, body_a), (arm_b, body_b)):
            ids = [
                np.flatnonzero(SPHERE_BODY == b) + a * _PTS for a, b in zip(arm, body, strict=True)
            ]
            count = np.array([len(i) for i in ids])
            sides.append((np.cumsum(count) - count, count, np.concatenate(ids)))
        self._bp_side = sides
        # All sphere pairs of each body pair (for one configuration).
        ia, ib = sides[0][2], sides[1][2]
        sp_a, sp_b = [], []
        for p in range(len(body_pairs)):
            a = ia[sides[0][0][p] : sides[0][0][p] + sides[0][1][p]]
            b = ib[sides[1][0][p] : sides[1][0][p] + sides[1][1][p]]
            sp_a.append(np.repeat(a, len(b)))
            sp_b.append(np.tile(b, len(a)))
        self._sp = np.stack((np.concatenate(sp_a), np.concatenate(sp_b)))
        self._sp_r = self._radius[self._sp[0]] + self._radius[self._sp[1]]
        self._bp_count = sides[0][1] * sides[1][1]
        self._bp_start = np.cumsum(self._bp_count) - self._bp_count
        self._sp_bp = np.repeat(np.arange(len(body_pairs)), self._bp_count)

    def _build_tick_tables(self) -> None:
        """Index tables of the one-configuration path (distance_constraints)."""
        self._sph_ids = np.r_[np.arange(NUM_SPHERES), _PTS + np.arange(NUM_SPHERES)]
        self._sph_r = self._radius[self._sph_ids]
        att = np.r_[SPHERE_BODY, NUM_BODIES + SPHERE_BODY]  # attachment code per sphere
        self._body_seg = np.flatnonzero(np.r_[True, att[1:] != att[:-1]])  # 24 segments
        self._bp_bound_flat = self._bp_bound.T.reshape(-1)
        self._sp_ranges = [
            np.arange(s, s + c) for s, c in zip(self._bp_start, self._bp_count, strict=True)
        ]
        # Per holder set, side (A: +1, B: -1) and attachment code (arm bodies, static,
        # board): the weight of each arm's joint j in the velocity of a point attached to
        # it, (2 * 26, 2 arms, 7); see _rows_jacobian.
        self._att_mask = {}
        joints = np.arange(NUM_JOINTS)
        for held in self._board_allowed:
            M = np.zeros((_BOARD + 1, 2, NUM_JOINTS))
            for code in range(2 * NUM_BODIES):
                M[code, code // NUM_BODIES] = joints < BODY_DEPTH[code % NUM_BODIES]
            for a in held:
                M[_BOARD, a] = 1.0 / len(held)
            self._att_mask[held] = np.concatenate((M, -M))

    def _build_board_samples(self, spacing: float) -> None:
        """Board samples for distance_constraints, in the board frame: its 8 corners
        (radius 0) and points along each of its 12 edges at most ``spacing`` apart (ends
        included) with radius ``spacing_edge / 2`` (every point of an edge is within that
        of a sample), grouped by feature (corners, then edges); and the static boxes'
        corners in the world."""
        if not spacing > 0:
            raise ValueError(f"board_edge_spacing must be positive, got {spacing}")
        h = self._board_h
        points, radii, names = [_CORNERS * h], [np.zeros(8)], [f"vA{i}" for i in range(8)]
        counts = [1] * 8
        for axis in range(3):
            others = [ax for ax in range(3) if ax != axis]
            n = max(1, int(np.ceil(2.0 * h[axis] / spacing)))
            u = np.linspace(-h[axis], h[axis], n + 1)
            for s1 in (-1.0, 1.0):
                for s2 in (-1.0, 1.0):
                    p = np.zeros((n + 1, 3))
                    p[:, axis] = u
                    p[:, others[0]], p[:, others[1]] = s1 * h[others[0]], s2 * h[others[1]]
                    points.append(p)
                    radii.append(np.full(n + 1, h[axis] / n))
                    names.append(f"e{len(names) - 8}")
                    counts.append(n + 1)
        self._board_samples_T = np.concatenate(points).T.copy()
        self._board_sample_r = np.concatenate(radii)
        self._board_feature_names = names
        counts = np.array(counts)
        self._board_feature_start = np.cumsum(counts) - counts
        self._box_corners = self._box_t[:, None] + (_CORNERS * self._box_h[:, None]) @ np.swapaxes(
            self._box_R, -1, -2
        )
        self._build_point_box_tables()

    def _build_point_box_tables(self) -> None:
        """Tables of the point-vs-box rows of distance_constraints.

        Points: the 132 arm spheres, the board samples, the static boxes' corners (8 per
        box), grouped into segments (arm bodies, board corners and edges, single box
        corners) whose closest point gives one row per box. Boxes: the static ones, then
        the board. Checked: arm spheres vs boxes (the usual exclusions), board samples vs
        static boxes, static corners vs the board.
        """
        nb = len(self.boxes)
        n_arm, n_board = 2 * NUM_SPHERES, len(self._board_sample_r)
        self._pb_r = np.r_[self._sph_r, self._board_sample_r, np.zeros(8 * nb)]
        self._pb_att = np.r_[
            np.r_[SPHERE_BODY, NUM_BODIES + SPHERE_BODY],
            np.full(n_board, _BOARD),
            np.full(8 * nb, _STATIC),
        ]
        starts = np.r_[
            self._body_seg, n_arm + self._board_feature_start, n_arm + n_board + np.arange(8 * nb)
        ]
        self._pb_seg = starts
        counts = np.diff(np.r_[starts, len(self._pb_r)])
        self._pb_pad = np.full((len(starts), counts.max()), len(self._pb_r))
        for i, (s, c) in enumerate(zip(starts, counts, strict=True)):
            self._pb_pad[i, :c] = np.arange(s, s + c)
        self._pb_pad_arm = np.where(
            self._pb_pad[: 2 * NUM_BODIES] < n_arm, self._pb_pad[: 2 * NUM_BODIES], n_arm
        )
        self._pb_seg_of = np.repeat(np.arange(len(starts)), counts)  # segment of each point
        self._pb_h = np.concatenate((self._box_h, self._board_h[None]))  # boxes, then board
        # Largest displacement of any board point for a change of the board pose:
        # |dp| <= |dt| + ||dR||_2 |b| with |b| <= the half diagonal (see the tracker).
        self._board_radius = float(np.linalg.norm(self._board_h))
        self._pb_box_att = np.r_[np.full(nb, _STATIC), _BOARD]
        # For _TickCandidates: the points column of each point-box point in _tick_rows
        # (arm spheres in P, then the board samples and box corners), the group key base,
        # and the attachment codes of (box, point) pairs.
        self._pb_col = np.r_[self._sph_ids, 2 * _PTS + np.arange(n_board + 8 * nb)]
        self._n_tick_points = {False: 2 * _PTS, True: 2 * _PTS + n_board + 8 * nb}
        self._pb_nseg = len(starts)
        self._pb_group_base = len(self._bp_R)
        self._pb_att_pair = np.stack(
            np.broadcast_arrays(self._pb_box_att[:, None], self._pb_att[None, :])[::-1], axis=-1
        )  # (boxes, points, 2): [point's code, box's code]
        self._pb_not_allowed = {}
        for held in self._board_allowed:
            allowed = np.zeros((nb + 1, len(self._pb_r)), dtype=bool)
            allowed[:nb, :n_arm] = self._box_allowed
            allowed[:nb, n_arm : n_arm + n_board] = True
            allowed[nb, :n_arm] = self._board_allowed[held]
            allowed[nb, n_arm + n_board :] = True
            self._pb_not_allowed[held] = ~allowed
        self._pb_not_allowed_arm = ~self._box_allowed
        arm_names = [f"{ARMS[a]}:{BODY_NAMES[b]}" for a in range(2) for b in range(NUM_BODIES)]
        self._pb_seg_names = (
            arm_names + self._board_feature_names + [f"corner{c}" for c in range(8)] * nb
        )
        self._box_corners_T = self._box_corners.reshape(-1, 3).T.copy()
        # Axes of the "boxes" of _tick_rows: identity (a sphere), the static boxes.
        self._R_all_static = np.concatenate((np.eye(3)[None], self._box_R))
        self._box_t_c = np.ascontiguousarray(self._box_t)  # for the kernels

    # Inputs -----------------------------------------------------------------------------

    def _held(self, held_by) -> tuple[int, ...]:
        if held_by is None:
            return ()
        if isinstance(held_by, str):
            held_by = (held_by,)
        out = set()
        for arm in held_by:
            if arm in ARMS:
                out.add(ARMS.index(arm))
            elif arm in self.arm_names:
                out.add(self.arm_names.index(arm))
            else:
                raise ValueError(
                    f"held_by: unknown arm {arm!r}; arms are {ARMS} or {self.arm_names}"
                )
        return tuple(sorted(out))

    def _inputs(self, q_left, q_right, X_WB, finger_openings):
        """Flattened inputs: q (n, 2, 7), X_WB (n, 4, 4) or None, w (n, 2); lead shape."""
        qL = np.asarray(q_left, dtype=float)
        qR = np.asarray(q_right, dtype=float)
        for name, q in (("q_left", qL), ("q_right", qR)):
            if q.ndim == 0 or q.shape[-1] != NUM_JOINTS:
                raise ValueError(f"{name} must have 7 entries on its last axis, got {q.shape}")
        if finger_openings is None:
            finger_openings = self.board_size[2]
        if np.ndim(finger_openings) == 0 or (
            isinstance(finger_openings, np.ndarray) and finger_openings.ndim > 0
        ):
            wL = wR = np.asarray(finger_openings, dtype=float)
        else:
            if len(finger_openings) != 2:
                raise ValueError("finger_openings must be a scalar or a pair (left, right)")
            wL, wR = (np.asarray(w, dtype=float) for w in finger_openings)
        shapes = [qL.shape[:-1], qR.shape[:-1], wL.shape, wR.shape]
        if X_WB is not None:
            X_WB = _as_pose(X_WB, "X_WB")
            shapes.append(X_WB.shape[:-2])
        lead = np.broadcast_shapes(*shapes)
        n = int(np.prod(lead))
        q = np.stack(
            (
                np.broadcast_to(qL, (*lead, 7)).reshape(n, 7),
                np.broadcast_to(qR, (*lead, 7)).reshape(n, 7),
            ),
            axis=1,
        )
        w = np.stack(
            (np.broadcast_to(wL, lead).reshape(n), np.broadcast_to(wR, lead).reshape(n)), 1
        )
        if X_WB is not None:
            X_WB = np.broadcast_to(X_WB, (*lead, 4, 4)).reshape(n, 4, 4)
        return q, X_WB, w, lead

    def _frames_and_points(self, q: np.ndarray, w: np.ndarray):
        """Body frames X (n, 2, 12, 4, 4) of both arms and their points, component-major:
        P (3, n, 156) (ids as in _build_sphere_pairs)."""
        n = q.shape[0]
        Xb = np.broadcast_to(self._X_WBase2, (n, 2, 4, 4)).reshape(2 * n, 4, 4)
        X = _body_frames(q.reshape(2 * n, NUM_JOINTS), Xb, w.reshape(2 * n))
        F = X[:, :, :3, :].transpose(0, 2, 1, 3).reshape(2 * n, 3, NUM_BODIES * 4)
        P = (F @ _POINTS_HOM).reshape(n, 2, 3, _PTS).transpose(2, 0, 1, 3).reshape(3, n, -1)
        return X.reshape(n, 2, NUM_BODIES, 4, 4), P

    # Batched distances ------------------------------------------------------------------

    def _sphere_pair_pass(self, Pf: np.ndarray, n_k, p_k, thr_k):
        """Sphere pairs of the entries (configuration n_k, body pair p_k) that may lie
        below thr_k, and their distances.

        Two-level pruning: a sphere i of body A can be within thr of a sphere of body B
        only if ``|c_i - C_B| - r_i - R_B <= thr`` (C_B, R_B: B's bounding sphere), and
        likewise for B's spheres; only pairs of surviving spheres are evaluated.

        Args:
            Pf: points (3, n * 156), configuration-major ids.

        Returns:
            e: entry index of each evaluated sphere pair (non-decreasing); d: distance.
        """
        base = n_k * (2 * _PTS)
        surv = []
        for side, other, R_other in ((0, 1, self._bp_RB), (1, 0, self._bp_RA)):
            start, count, flat = self._bp_side[side]
            e, ids = _ragged(start, count, flat, p_k)
            g = base[e] + ids
            gc = base[e] + self._bp_bound[p_k[e], other]
            lower = _dist(Pf, g, gc) - self._radius[ids] - R_other[p_k[e]]
            keep = lower <= thr_k[e]
            surv.append((e[keep], g[keep], ids[keep]))
        E = len(p_k)
        (ea, ga, ia), (eb, gb, ib) = surv
        ca = np.bincount(ea, minlength=E)
        cb = np.bincount(eb, minlength=E)
        pairs = ca * cb
        e = np.repeat(np.arange(E), pairs)
        k = np.arange(len(e)) - np.repeat(np.cumsum(pairs) - pairs, pairs)
        cbe = cb[e]
        sa = np.repeat(np.cumsum(ca) - ca, pairs) + k // cbe
        sb = np.repeat(np.cumsum(cb) - cb, pairs) + k % cbe
        d = _dist(Pf, ga[sa], gb[sb]) - self._radius[ia[sa]] - self._radius[ib[sb]]
        return e, d

    def _class_min(self, n: int, n_k, p_k, e, d) -> np.ndarray:
        """Minimum of d per (configuration, sphere-sphere class), (n, classes)."""
        nc = len(self._ss_cols)
        result = np.full((n, nc), np.inf)
        if d.size:
            key = n_k[e] * nc + self._bp_local[p_k[e]]
            starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
            result.reshape(-1)[key[starts]] = np.minimum.reduceat(d, starts)
        return result

    def _sphere_pair_min(self, P: np.ndarray, cutoff: float, out: np.ndarray) -> None:
        """Fills the sphere-sphere class columns of out (n, C): exact minima below cutoff
        (a class whose minimum is at least cutoff may get a larger value or inf).

        Body pairs are kept when their bounding-sphere lower bound
        ``|C_A - C_B| - R_A - R_B`` is at most the class threshold: the cutoff, or (exact
        minima) an upper bound of the class minimum, the exact minimum of the body pair
        with the smallest lower bound (first pass) or of one sphere pair per body pair.
        """
        n = P.shape[1]
        Pf = P.reshape(3, -1)
        B = P.take(self._bp_bound[:, 0], axis=2) - P.take(self._bp_bound[:, 1], axis=2)
        lower = np.sqrt(np.einsum("knp,knp->np", B, B)) - self._bp_R
        threshold = np.full((n, len(self._ss_cols)), float(cutoff))
        if not np.isfinite(cutoff):
            rep = P.take(self._bp_rep[:, 0], axis=2) - P.take(self._bp_rep[:, 1], axis=2)
            rep = np.sqrt(np.einsum("knp,knp->np", rep, rep)) - self._bp_rep_r
            threshold = np.minimum.reduceat(rep, self._ss_starts, axis=1)
            ends = np.r_[self._ss_starts[1:], len(self._bp_R)]
            best = np.stack(
                [
                    s + np.argmin(lower[:, s:t], axis=1)
                    for s, t in zip(self._ss_starts, ends, strict=True)
                ],
                1,
            )
            n_k = np.repeat(np.arange(n), len(self._ss_cols))
            p_k = best.reshape(-1)
            e, d = self._sphere_pair_pass(Pf, n_k, p_k, threshold.reshape(-1))
            threshold = np.minimum(threshold, self._class_min(n, n_k, p_k, e, d))
            # The threshold is the distance of a sphere pair, whose bounds may round a
            # few ulps above it: without the slack that pair itself could be pruned
            # (seen: a link1-link8 pair 7.9 mm closer than the minimum reported).
            threshold = threshold + _PRUNE_SLACK
        n_k, p_k = np.nonzero(lower <= threshold[:, self._bp_local])
        e, d = self._sphere_pair_pass(Pf, n_k, p_k, threshold[n_k, self._bp_local[p_k]])
        out[:, self._ss_cols] = self._class_min(n, n_k, p_k, e, d)

    def _sphere_box_min(self, P, X_WB, held, out) -> None:
        """Fills the arm-vs-box and arm-vs-board columns of out (n, C)."""
        n = P.shape[1]
        S = P.reshape(3, n, 2, _PTS)[..., :NUM_SPHERES].reshape(3, n, 2 * NUM_SPHERES)
        r = self._radius.reshape(2, _PTS)[:, :NUM_SPHERES].reshape(-1)
        for k, box in enumerate(self.boxes):
            R, t, h = self._box_R[k], self._box_t[k], self._box_h[k]
            d = _box_distance_components(_to_box_frame(S, R, t), h) - r
            d = np.where(self._box_allowed[k], d, np.inf).reshape(n, 2, NUM_SPHERES).min(-1)
            for a, arm in enumerate(ARMS):
                out[:, self._col[f"{arm}_{box.name}"]] = d[:, a]
        if X_WB is not None:
            R, t = X_WB[:, :3, :3], X_WB[:, :3, 3]
            local = [
                sum(R[:, j, i, None] * (S[j] - t[:, j, None]) for j in range(3)) for i in range(3)
            ]
            d = _box_distance_components(local, self._board_h) - r
            d = np.where(self._board_allowed[held], d, np.inf).reshape(n, 2, NUM_SPHERES).min(-1)
            for a, arm in enumerate(ARMS):
                out[:, self._col[f"{arm}_board"]] = d[:, a]

    def _board_box_min(self, X_WB, cutoff: float, out) -> None:
        """Fills the board-vs-box columns of out (n, C); with cutoff <= 0 only the
        separating-axis test (the largest separation: the signed distance when the boxes
        overlap, a positive lower bound otherwise)."""
        nb = len(self.boxes)
        if X_WB is None or nb == 0:
            return
        n = X_WB.shape[0]
        RA = np.repeat(X_WB[:, :3, :3], nb, axis=0)
        tA = np.repeat(X_WB[:, :3, 3], nb, axis=0)
        hA = np.broadcast_to(self._board_h, (n * nb, 3))
        RB = np.tile(self._box_R, (n, 1, 1))
        tB = np.tile(self._box_t, (n, 1))
        hB = np.tile(self._box_h, (n, 1))
        if cutoff <= 0.0:
            d = _box_separations(RA, tA, hA, RB, tB, hB)[0].max(axis=1).reshape(n, nb)
        else:
            d = _box_box(RA, tA, hA, RB, tB, hB)["d"].reshape(n, nb)
        for k, box in enumerate(self.boxes):
            out[:, self._col[f"board_{box.name}"]] = d[:, k]

    def _distances(self, q_left, q_right, X_WB, held_by, finger_openings, cutoff: float):
        """Per-class minimum signed distances (..., C); exact below cutoff."""
        q, X_WB, w, lead = self._inputs(q_left, q_right, X_WB, finger_openings)
        held = self._held(held_by)
        n = q.shape[0]
        out = np.full((n, len(self.pair_classes)), np.inf)
        for s in (slice(i, min(i + CHUNK_SIZE, n)) for i in range(0, n, CHUNK_SIZE)):
            Xs = None if X_WB is None else X_WB[s]
            _, P = self._frames_and_points(q[s], w[s])
            self._sphere_pair_min(P, cutoff, out[s])
            self._sphere_box_min(P, Xs, held, out[s])
            self._board_box_min(Xs, cutoff, out[s])
        return out.reshape(*lead, len(self.pair_classes))

    def min_distances(
        self, q_left, q_right, X_WB=None, held_by=(), finger_openings=None, *, cutoff=np.inf
    ) -> dict[str, np.ndarray]:
        """Minimum signed distance of each pair class, per configuration.

        Classes (:attr:`pair_classes`): ``left_self``, ``left_<box>`` for each static box,
        ``left_board``, the same for ``right``, ``left_right``, and ``board_<box>``; the
        pairs each contains are listed in the module docstring. Classes involving the
        board are +inf when ``X_WB`` is None.

        Args:
            q_left, q_right: joint positions (..., 7) [rad].
            X_WB: board pose (4, 4) or (..., 4, 4), or None.
            held_by: the arm(s) holding the board (their gripper bodies are not checked
                against it).
            finger_openings: see the class docstring [m].
            cutoff: distances below it are exact; a class at least this far apart may
                report any value at or above it (its sphere pairs are pruned against
                it, as in :meth:`in_collision`: about 1.9x faster for batches of a
                few hundred configurations at 1 cm) [m].

        Returns:
            {class name: (...,) signed distance [m]}, in the order of pair_classes.
        """
        D = self._distances(q_left, q_right, X_WB, held_by, finger_openings, float(cutoff))
        return {name: D[..., i] for i, name in enumerate(self.pair_classes)}

    def in_collision(
        self, q_left, q_right, X_WB=None, held_by=(), finger_openings=None, margin: float = 0.0
    ) -> np.ndarray:
        """Whether any checked pair is closer than ``margin`` [m] (signed distance < margin).

        The same pairs as :meth:`min_distances`; sphere pairs are pruned against the
        margin, so this is faster than testing min_distances. With ``margin = 0``, touching
        (distance exactly 0) is not a collision.

        Returns:
            (...,) bool.
        """
        D = self._distances(q_left, q_right, X_WB, held_by, finger_openings, float(margin))
        return np.any(D < margin, axis=-1)

    # Constraints for the QP -------------------------------------------------------------

    def distance_constraints(
        self,
        q_left,
        q_right,
        X_WB=None,
        held_by=(),
        finger_openings=None,
        *,
        influence_distance: float = DEFAULT_INFLUENCE_DISTANCE,
        num_constraints: int | None = None,
        return_labels: bool = False,
        hold_fixed_for_free_arm: bool = False,
    ):
        """Signed distances below the influence distance and their joint gradients, for one
        configuration: ``d + J qdot dt >= d_safe`` is the linearised collision constraint.

        Rows (sorted by d, smallest first), each the closest pair of one *body pair*:

        - sphere-sphere: per pair of arm bodies (left-right, and self-collision pairs),
          the closest of their sphere pairs;
        - sphere-box: per (arm body, box), the closest sphere, against each static box
          and the board;
        - board-box: per static box, the board represented by samples in the board frame:
          its 8 corners (exact point-box distances), points along each of its 12 edges at
          most ``board_edge_spacing`` (2 cm) apart, taken as spheres of half the spacing,
          so that every point of an edge is inside one (the closest sample of each edge
          gives one row; the row is at most half the spacing below the edge's exact
          distance, never above it), and each corner of the box against the board box
          (exact; it catches a box corner under the middle of the board). Apart, the
          smallest board row is thus within half the spacing below the exact box-box
          distance of :meth:`min_distances`. Overlapping, the rows are the samples'
          (negative) penetrations, not the box-box penetration depth.

        Gradient. A row's distance d is between a point p_A on body A and p_B on body B
        with unit normal n (d grows when A moves along n relative to B), so
        ``dd/dt = n . (v_A(p_A) - v_B(p_B))`` and the row of J is
        ``n^T (J_A(p_A) - J_B(p_B))``, where J_X(p) (3 x 14) is the translational
        Jacobian of the point p rigidly attached to X: for arm link k, columns
        ``z_j x (p - o_j)`` of that arm's joints j <= k (sphere rotations do not change
        distances, so centres suffice); zero for the static boxes. The board, when held,
        moves rigidly with the holding arm's hand, so a point on it has the Jacobian of a
        point on that arm's ``panda_link7`` (all seven joints); held by both arms, the
        average of the two (equal when the cooperative constraint keeps the grasps
        fixed relative to each other); not held, the board is fixed. With
        ``hold_fixed_for_free_arm``, while one arm holds the board and the other does not
        (a one-arm hold), the hold (the board and the holding arm) counts as fixed in
        the rows between it and a body of the free arm: the board's or the holder body's
        part of the row is zero, so the row is the gradient of the distance with the
        hold frozen in its pose, ``n^T J_A(p_A)`` on the free arm's joints alone, and a
        controller keeps the clearance by moving the free arm only, not by pushing the
        lone holder (and the board with it) away. The board's rows against the static
        boxes and the holder's own rows (self-collision, against the boxes) keep the
        true gradient; with two holders or none nothing changes. The linearisation is
        first order: normals and witness points are frozen over one tick.

        Args:
            q_left, q_right: joint positions (7,) [rad].
            X_WB: board pose (4, 4) or None (no board).
            held_by: arm(s) holding the board.
            finger_openings: see the class docstring [m].
            influence_distance: rows with d below it are returned [m].
            num_constraints: if given, exactly this many rows: the smallest ones, padded
                with ``d = influence_distance``, ``J = 0`` (always satisfied for
                ``d_safe <= influence_distance``), for a QP of fixed size.
            return_labels: also return a label per row, e.g.
                ``"left:panda_hand|right:panda_link4"``, ``"left:panda_link5|obstacle"``,
                ``"right:panda_link6|board"``, ``"board|table#vA3"`` (board corner 3),
                ``"board|table#e5"`` (board edge 5), ``"board|obstacle#corner2"`` (box
                corner 2); ``""`` for padding.
            hold_fixed_for_free_arm: in a one-arm hold, the board and the holding arm
                are fixed in their rows against the free arm's bodies (see Gradient);
                False: the exact gradient ``dd/dq`` of every row.

        Returns:
            d: (K,) [m]; J: (K, 14) [m/rad], columns [q_left, q_right]; labels (K,) list
            of str if return_labels.
        """
        q = self._tick_q(q_left, q_right)
        X_WB = self._tick_board(X_WB)
        w = self._tick_openings(finger_openings)
        influence = float(influence_distance)
        if num_constraints is not None and num_constraints < 0:
            raise ValueError(f"num_constraints must be >= 0, got {num_constraints}")
        held = self._held(held_by)
        X, P = self._tick_frames_points(q, w)
        parts = [
            self._sphere_pair_rows(P, influence),
            self._point_box_rows(P, X_WB, held, influence),
        ]
        d = np.concatenate([p[0] for p in parts])
        order = np.argsort(d, kind="stable")
        if num_constraints is not None:
            order = order[:num_constraints]
        d = d[order]
        pts = np.concatenate([p[1] for p in parts], axis=1)[:, order]  # (3 [pA, pB, n], K, 3)
        att = np.concatenate([p[2] for p in parts])[order]
        if hold_fixed_for_free_arm:
            att = _hold_fixed_for_free_arm(att, held)
        J = self._rows_jacobian(X, pts, att, held)
        labels = None
        if return_labels:
            tags = [t for p in parts for t in p[3]()]
            labels = [tags[i] for i in order]
        if num_constraints is not None and len(d) < num_constraints:
            pad = num_constraints - len(d)
            d = np.r_[d, np.full(pad, influence)]
            J = np.vstack((J, np.zeros((pad, 2 * NUM_JOINTS))))
            if labels is not None:
                labels += [""] * pad
        if return_labels:
            return d, J, labels
        return d, J

    def distance_constraint_tracker(
        self,
        num_constraints: int,
        *,
        influence_distance: float = DEFAULT_INFLUENCE_DISTANCE,
        cache_margin: float = DEFAULT_CACHE_MARGIN,
        compiled: bool = True,
        hold_fixed_for_free_arm: bool = False,
    ) -> DistanceConstraintTracker:
        """A :class:`DistanceConstraintTracker`: :meth:`distance_constraints` for a control
        loop, the same rows at a fraction of the cost (see there)."""
        return DistanceConstraintTracker(
            self,
            num_constraints,
            influence_distance=influence_distance,
            cache_margin=cache_margin,
            compiled=compiled,
            hold_fixed_for_free_arm=hold_fixed_for_free_arm,
        )

    # One configuration: the steps of distance_constraints -------------------------------

    def _tick_q(self, q_left, q_right) -> np.ndarray:
        q = np.empty((2, NUM_JOINTS))
        for a, (name, qa) in enumerate((("q_left", q_left), ("q_right", q_right))):
            qa = np.asarray(qa, dtype=float)
            if qa.shape != (NUM_JOINTS,):
                raise ValueError(f"{name} must be one configuration (7,), got shape {qa.shape}")
            q[a] = qa
        return q

    @staticmethod
    def _tick_board(X_WB):
        if X_WB is None:
            return None
        X_WB = np.asarray(X_WB, dtype=float)
        if X_WB.shape != (4, 4):
            raise ValueError(f"X_WB must be one 4x4 pose or None, got shape {X_WB.shape}")
        return X_WB

    def _tick_frames_points(self, q: np.ndarray, w: np.ndarray):
        """Body frames X (2, 12, 4, 4) of both arms and their points P (3, 156): arm a's
        sphere s is column ``a * 78 + s``, its body b's bounding centre ``a * 78 + 66 + b``."""
        X = _body_frames(q, self._X_WBase2, w)
        F = X[:, :, :3, :].transpose(0, 2, 1, 3).reshape(2, 3, NUM_BODIES * 4)
        P = (F @ _POINTS_HOM).transpose(1, 0, 2).reshape(3, 2 * _PTS)
        return X, P

    def _tick_boxes(self, P: np.ndarray, X_WB):
        """Points and boxes of the point-box rows: points (3, n) (arm spheres, then with a
        board its samples and the static boxes' corners), box axes R (k, 3, 3), centres t
        (k, 3), half extents h (k, 3) (the static boxes, then the board)."""
        C = P.take(self._sph_ids, axis=1)
        if X_WB is None:
            return C, self._box_R, self._box_t, self._box_h
        R_WB, p_WB = X_WB[:3, :3], X_WB[:3, 3]
        pts = np.concatenate(
            (C, R_WB @ self._board_samples_T + p_WB[:, None], self._box_corners_T), axis=1
        )
        R = np.concatenate((self._box_R, R_WB[None]))
        t = np.concatenate((self._box_t, p_WB[None]))
        h = np.concatenate((self._box_h, self._board_h[None]))
        return pts, R, t, h

    def _tick_candidates(self, P: np.ndarray, X_WB, held, threshold: float) -> _TickCandidates:
        """The sphere pairs and (box, point) pairs whose signed distance is below threshold.

        Sphere pairs: the body pairs whose bounding-sphere lower bound is below threshold,
        then all their sphere pairs. Point-box pairs: every allowed (box, point) pair (see
        _build_point_box_tables). Both come grouped: sphere pairs by body pair, point-box
        pairs by (box, segment); each group gives at most one row.
        """
        nbp = len(self._bp_R)
        B = P.take(self._bp_bound_flat, axis=1)
        B = B[:, :nbp] - B[:, nbp:]
        lower = np.sqrt(np.einsum("kp,kp->p", B, B)) - self._bp_R
        p_k = np.flatnonzero(lower < threshold)
        s = _ranges(self._bp_start.take(p_k), self._bp_count.take(p_k))
        i, j = self._sp[0].take(s), self._sp[1].take(s)
        D = P.take(i, axis=1) - P.take(j, axis=1)
        d = np.sqrt(np.einsum("kp,kp->p", D, D)) - self._sp_r.take(s)
        sp = s.compress(d < threshold)

        pts, R, t, h = self._tick_boxes(P, X_WB)
        n = pts.shape[1]
        if len(R) == 0:
            k = s = np.zeros(0, dtype=int)
        else:
            local = np.swapaxes(R, -1, -2) @ (pts[None] - t[:, :, None])  # (boxes, 3, points)
            e = np.abs(local) - h[:, :, None]
            o = np.maximum(e, 0.0)
            o *= o
            dist = np.sqrt(o.sum(axis=1)) + np.minimum(e.max(axis=1), 0.0) - self._pb_r[:n]
            if X_WB is None:
                dist[self._pb_not_allowed_arm] = np.inf
            else:
                dist[self._pb_not_allowed[held]] = np.inf
            k, s = np.nonzero(dist < threshold)
        return _TickCandidates(self, sp, k, s, X_WB is not None)

    def _tick_rows(
        self, P: np.ndarray, X_WB, cand: _TickCandidates, influence: float, num_constraints
    ):
        """Rows from the candidates: per group (a body pair, or a box and a segment of
        points) its closest pair if below influence; the smallest ``num_constraints`` of
        them (all if None), in the order of their groups (not by d: near-tied distances
        would come out in either order on machines whose floating point differs in the
        last bits).

        Every candidate is a point p_A (a sphere centre, a board sample or a box corner)
        against a box B with axes R, centre t and half extents h, minus the radii r: a
        sphere pair is the centre of sphere A against the "box" of half extents 0 at the
        centre of sphere B. So ``d = |max(|x| - h, 0)| + min(max_k (|x_k| - h_k), 0) - r``
        with ``x = R^T (p_A - t)``, for all candidates at once.

        Returns d (K,), points (3, K, 3): p_A, p_B (witness on B's surface), n (unit
        normal, d grows along it when A moves); attachment codes (K, 2); group of each
        row (K,).
        """
        if X_WB is None:
            pts, T = P, np.concatenate((P, self._box_t.T), axis=1)
            R = self._R_all_static
        else:
            R_WB, p_WB = X_WB[:3, :3], X_WB[:3, 3]
            pts = np.concatenate(
                (P, R_WB @ self._board_samples_T + p_WB[:, None], self._box_corners_T), axis=1
            )
            T = np.concatenate((pts, self._box_t.T, p_WB[:, None]), axis=1)
            R = np.concatenate((self._R_all_static, R_WB[None]))
        v = pts.take(cand.a, axis=1) - T.take(cand.b, axis=1)  # (3, c)
        Rc = R.take(cand.rk, axis=0)  # (c, 3, 3)
        local = np.einsum("cji,jc->ci", Rc, v)
        e = np.abs(local) - cand.h
        o = np.maximum(e, 0.0)
        dist = np.sqrt(np.einsum("ci,ci->c", o, o)) + np.minimum(e.max(axis=1), 0.0)
        dist -= cand.r
        dmin = np.minimum.reduceat(dist, cand.starts)
        groups = np.flatnonzero(dmin < influence)
        groups = groups.take(np.argsort(dmin.take(groups), kind="stable"))
        if num_constraints is not None:
            groups = groups[:num_constraints]
        # A defined order, by group (near-tied distances can swap between machines).
        groups = np.sort(groups)
        if len(groups) == 0:
            return np.zeros(0), np.zeros((3, 0, 3)), np.zeros((0, 2), dtype=int), groups
        # The first candidate of smallest distance in each chosen group.
        order = np.lexsort((dist, cand.group))
        first = order.take(cand.starts.take(groups))
        grad, wit = _box_witness(local.take(first, axis=0), cand.h.take(first, axis=0))
        Rf = Rc.take(first, axis=0)
        pA = pts.take(cand.a.take(first), axis=1).T
        pB = T.take(cand.b.take(first), axis=1).T + np.einsum("kij,kj->ki", Rf, wit)
        nrm = np.einsum("kij,kj->ki", Rf, grad)
        return dmin.take(groups), np.stack((pA, pB, nrm)), cand.att.take(groups, axis=0), groups

    def _group_labels(self, cand: _TickCandidates) -> list[str]:
        """Label of each group of the candidates (see distance_constraints)."""
        names = [box.name for box in self.boxes] + ["board"]
        bp, box, segs = cand.group_info
        out = []
        for a, b in self._bp_att.take(bp, axis=0):  # sphere pairs: their body pairs
            out.append(f"{self._label(a)}|{self._label(b)}")
        for k, seg in zip(box.tolist(), segs.tolist(), strict=True):  # box k, segment seg
            out.append(self._box_row_label(k, seg, names))
        return out

    def _box_row_label(self, k: int, seg: int, names: list[str]) -> str:
        """The label of a row against box k (index into ``names``: the static boxes, then
        the board) of segment seg (an arm body, a board sample, or a box corner)."""
        what = self._pb_seg_names[seg]
        if seg < 2 * NUM_BODIES:
            return f"{what}|{names[k]}"
        if k < len(self.boxes):  # a board sample vs a static box
            return f"board|{names[k]}#{what}"
        owner = (seg - 2 * NUM_BODIES - len(self._board_feature_names)) // 8  # a box corner
        return f"board|{names[owner]}#{what}"

    def _tick_assemble(self, X, P, X_WB, held, cand, influence, num_constraints, return_labels):
        """Rows from the candidates with their Jacobians (and labels), padded to
        num_constraints."""
        d, pts, att, groups = self._tick_rows(P, X_WB, cand, influence, num_constraints)
        J = self._rows_jacobian(X, pts, att, held)
        labels = None
        if return_labels:
            if cand.labels is None:
                cand.labels = self._group_labels(cand)
            labels = [cand.labels[g] for g in groups]
        if num_constraints is not None and len(d) < num_constraints:
            pad = num_constraints - len(d)
            d = np.concatenate((d, np.full(pad, influence)))
            J = np.concatenate((J, np.zeros((pad, 2 * NUM_JOINTS))))
            if labels is not None:
                labels += [""] * pad
        if return_labels:
            return d, J, labels
        return d, J

    def _tick_openings(self, finger_openings) -> np.ndarray:
        if finger_openings is None:
            return np.full(2, self.board_size[2])
        w = np.asarray(finger_openings, dtype=float)
        if w.shape == ():
            return np.full(2, float(w))
        if w.shape != (2,):
            raise ValueError("finger_openings must be a scalar or a pair (left, right) [m]")
        return w

    def _label(self, att: int) -> str:
        if att == _STATIC:
            raise AssertionError("static boxes are labelled by name")
        if att == _BOARD:
            return "board"
        return f"{ARMS[att // NUM_BODIES]}:{BODY_NAMES[att % NUM_BODIES]}"

    def _sphere_pair_rows(self, P: np.ndarray, influence: float):
        """Closest sphere pair of every body pair with a sphere pair below influence.

        P: points (3, 156) of one configuration. Returns (d (r,), points (3, r, 3): p_A,
        p_B, n, attachment codes (r, 2), labels callable)."""
        nbp = len(self._bp_R)
        B = P.take(self._bp_bound_flat, axis=1)
        B = B[:, :nbp] - B[:, nbp:]
        lower = np.sqrt(np.einsum("kp,kp->p", B, B)) - self._bp_R
        p_k = np.flatnonzero(lower < influence)
        if len(p_k) == 0:
            return _empty_rows()
        s = np.concatenate([self._sp_ranges[p] for p in p_k])
        i, j = self._sp[0].take(s), self._sp[1].take(s)
        pi, pj = P.take(i, axis=1), P.take(j, axis=1)
        D = pi - pj
        d = np.sqrt(np.einsum("kp,kp->p", D, D)) - self._sp_r.take(s)
        close = np.flatnonzero(d < influence)
        if len(close) == 0:
            return _empty_rows()
        # The closest pair per body pair: sort by (body pair, distance) with one key
        # (sphere pairs overlap by at most 0.12 m, so -0.12 < d < influence) and take the
        # first of each run.
        bp = self._sp_bp.take(s.take(close))
        order = np.argsort(bp * (influence + 1.0) + d.take(close), kind="stable")
        bo = bp.take(order)
        first = close.take(order.compress(np.concatenate(([True], bo[1:] != bo[:-1]))))
        pA, pB = pi.take(first, axis=1).T, pj.take(first, axis=1).T
        att = self._bp_att.take(self._sp_bp.take(s.take(first)), axis=0)

        def labels():
            return [f"{self._label(a)}|{self._label(b)}" for a, b in att]

        return d.take(first), np.stack((pA, pB, _unit_rows(pA - pB))), att, labels

    def _point_box_rows(self, P: np.ndarray, X_WB, held, influence: float):
        """Point-vs-box rows below influence (see _build_point_box_tables): per box, the
        closest point of each segment (arm body, board corner or edge, box corner).
        P: arm points (3, 156) of one configuration."""
        nb = len(self.boxes)
        C = P.take(self._sph_ids, axis=1)
        if X_WB is None:
            if nb == 0:
                return _empty_rows()
            pts, R, t, h = C, self._box_R, self._box_t, self._box_h
            not_allowed, seg, pad = self._pb_not_allowed_arm, self._body_seg, self._pb_pad_arm
        else:
            R_WB, p_WB = X_WB[:3, :3], X_WB[:3, 3]
            pts = np.concatenate(
                (C, R_WB @ self._board_samples_T + p_WB[:, None], self._box_corners_T), axis=1
            )
            R = np.concatenate((self._box_R, R_WB[None]))
            t = np.concatenate((self._box_t, p_WB[None]))
            h = np.concatenate((self._box_h, self._board_h[None]))
            not_allowed, seg, pad = self._pb_not_allowed[held], self._pb_seg, self._pb_pad
        n = pts.shape[1]
        local = np.swapaxes(R, -1, -2) @ (pts[None] - t[:, :, None])  # (boxes, 3, points)
        e = np.abs(local) - h[:, :, None]
        o = np.maximum(e, 0.0)
        o *= o
        dist = np.empty((len(R), n + 1))
        dist[:, :n] = np.sqrt(o.sum(axis=1)) + np.minimum(e.max(axis=1), 0.0) - self._pb_r[:n]
        dist[:, :n][not_allowed] = np.inf
        dist[:, n] = np.inf
        mins = np.minimum.reduceat(dist[:, :n], seg, axis=1)  # (boxes, segments)
        k, g = np.nonzero(mins < influence)
        if len(k) == 0:
            return _empty_rows()
        pad_g = pad.take(g, axis=0)
        s = _take2(pad_g, np.arange(len(g)), np.argmin(_take2(dist, k[:, None], pad_g), axis=1))
        grad, wit = _box_witness(_take2(local.transpose(0, 2, 1), k, s), h.take(k, axis=0))
        Rk = R.take(k, axis=0)
        pB = t.take(k, axis=0) + np.einsum("kij,kj->ki", Rk, wit)
        nrm = np.einsum("kij,kj->ki", Rk, grad)
        att = np.stack((self._pb_att.take(s), self._pb_box_att.take(k)), axis=1)

        def labels():
            names = [box.name for box in self.boxes] + ["board"]
            return [self._box_row_label(kk, gg, names) for kk, gg in zip(k, g, strict=True)]

        return _take2(mins, k, g), np.stack((pts.take(s, axis=1).T, pB, nrm)), att, labels

    def _rows_jacobian(self, X: np.ndarray, pts: np.ndarray, att: np.ndarray, held) -> np.ndarray:
        """J (K, 14) of the rows: ``n^T (J_A(p_A) - J_B(p_B))``, see distance_constraints.

        Column j of an arm for a point p is ``n . (z_j x (p - o_j)) = z_j . (p x n) -
        n . (z_j x o_j)``, weighted by the attachment table (1 for j <= the body's depth,
        1 or 1/2 for the board's holders, 0 otherwise; negated for side B).

        Args:
            X: body frames of both arms (2, 12, 4, 4).
            pts: (3, K, 3): p_A, p_B, n per row.
            att: (K, 2) attachment codes of A and B.
        """
        K = pts.shape[1]
        if K == 0:
            return np.zeros((0, 2 * NUM_JOINTS))
        z = X[:, 1:8, :3, 2]  # (2 arms, 7, 3)
        o = X[:, 1:8, :3, 3]
        # Columns [z_j; -(z_j x o_j)] of both arms (6, 14) against rows [p x n, n] per side.
        cols = np.concatenate((z, -_cross_small(z, o)), axis=2).reshape(2 * NUM_JOINTS, 6).T
        n = pts[2]
        rows = np.concatenate((_cross_small(pts[:2], n[None]), np.broadcast_to(n, (2, K, 3))), 2)
        g = rows @ cols  # (side, K, 14)
        M = self._att_mask[held].take(att + np.array([0, _BOARD + 1]), axis=0)  # (K, 2, 2, 7)
        return np.einsum("skj,ksj->kj", g, M.reshape(K, 2, 2 * NUM_JOINTS))


_NO_ROWS = (np.zeros(0), np.zeros((3, 0, 3)), np.zeros((0, 2), dtype=int), list)


def _hold_fixed_for_free_arm(att: np.ndarray, held: tuple[int, ...]) -> np.ndarray:
    """Attachment codes (k, 2) of rows, in a one-arm hold: in the rows between a body of
    the arm that does not hold the board and the board or a body of the holding arm, the
    board's and the holder's codes are replaced by the static code (the hold counts as
    fixed there; see distance_constraints, ``hold_fixed_for_free_arm``). att itself when
    nothing changes, else a copy."""
    if len(held) != 1 or len(att) == 0:
        return att
    arm_body = att < _STATIC
    free = arm_body & (att // NUM_BODIES != held[0])  # a body of the free arm
    hold = (att == _BOARD) | (arm_body & (att // NUM_BODIES == held[0]))
    fix = hold & free[:, ::-1]
    if not fix.any():
        return att
    out = att.copy()
    out[fix] = _STATIC
    return out


def _empty_rows():
    return _NO_ROWS


def _ranges(start: np.ndarray, count: np.ndarray) -> np.ndarray:
    """Concatenation of ``arange(start[i], start[i] + count[i])`` over i."""
    total = int(count.sum())
    if total == 0:
        return np.zeros(0, dtype=int)
    offset = np.repeat(start - (np.cumsum(count) - count), count)
    return offset + np.arange(total)


class _TickCandidates:
    """Candidate pairs of one configuration (see WorkcellCollisionModel._tick_candidates)
    as points against boxes (see _tick_rows), grouped: sphere pairs by body pair, then
    point-box pairs by (box, segment of points).

    Attributes:
        a: point of each candidate (column of the points array of _tick_rows).
        b: column of the centres array: the other sphere's centre, or a box centre.
        rk: box axes (0: identity for a sphere, 1 + k: box k, the board last).
        h: half extents (c, 3) [m] (0 for a sphere); r: radii to subtract [m].
        group: group of each candidate (non-decreasing); starts: first candidate of each
            group; att: attachment codes (groups, 2) of the group's sides A and B;
            group_info: the body pair of each sphere group, the box and the segment of
            each point-box group; labels: the groups' labels, computed on demand.
    """

    __slots__ = ("a", "b", "rk", "h", "r", "group", "starts", "att", "group_info", "labels")

    def __init__(self, model: WorkcellCollisionModel, sp, k, s, with_board: bool):
        n_pts = model._n_tick_points[with_board]
        n_sp = len(sp)
        self.a = np.concatenate((model._sp[0].take(sp), model._pb_col.take(s)))
        self.b = np.concatenate((model._sp[1].take(sp), n_pts + k))
        self.rk = np.concatenate((np.zeros(n_sp, dtype=int), 1 + k))
        self.h = np.concatenate((np.zeros((n_sp, 3)), model._pb_h.take(k, axis=0)))
        self.r = np.concatenate((model._sp_r.take(sp), model._pb_r.take(s)))
        bp = model._sp_bp.take(sp)
        seg = model._pb_seg_of.take(s)
        key = np.concatenate((bp, model._pb_group_base + k * model._pb_nseg + seg))
        change = key[1:] != key[:-1]
        self.group = np.concatenate(([0], np.cumsum(change)))
        self.starts = np.concatenate(([0], 1 + np.flatnonzero(change)))
        if len(key) == 0:
            self.group = self.starts = np.zeros(0, dtype=int)
        groups_sp = int(np.searchsorted(self.starts, n_sp))  # sphere groups come first
        bp_g = bp.take(self.starts[:groups_sp])
        i_pb = self.starts[groups_sp:] - n_sp
        k_g, s_g = k.take(i_pb), s.take(i_pb)
        self.att = np.concatenate(
            (model._bp_att.take(bp_g, axis=0), model._pb_att_pair[k_g, s_g].reshape(-1, 2))
        )
        self.group_info = (bp_g, k_g, seg.take(i_pb))
        self.labels = None


class DistanceConstraintTracker:
    """:meth:`WorkcellCollisionModel.distance_constraints` for a control loop: the same
    rows, tick after tick, from a cache of candidate pairs, in a defined order (by body
    pair, not by distance, so that the order does not depend on the last bits of the
    distances).

    Most of the cost of one call of ``distance_constraints`` is finding the pairs below
    the influence distance among the ~5,000 sphere pairs and ~1,000 point-box pairs of
    the workcell. The tracker finds, at a *refresh*, every pair whose signed distance is
    below ``influence_distance + cache_margin`` (the candidates) and, at each call,
    evaluates only those. It refreshes when the candidates may no longer contain every
    pair below the influence distance, which it decides exactly, without assumptions on
    the motion:

    - each sphere-sphere or point-box signed distance is 1-Lipschitz in each point and,
      for the board, in the board's pose in the Hausdorff sense: if the two sides moved
      by at most D_A and D_B since the refresh, the distance changed by at most
      D_A + D_B;
    - D of an arm is the largest displacement of its sphere centres since the refresh
      (computed: the centres are needed anyway); D of the board is
      ``|t - t0| + ||R - R0||_2 r_B``, with ``||R - R0||_2 = ||R - R0||_F / sqrt(2)`` for
      rotations and r_B the board's half diagonal (every board point is within r_B of
      its centre); static boxes do not move;
    - the candidates stay sufficient while ``D_left + D_right``, ``2 D_arm`` (self
      collision) and ``D_arm + D_board`` are at most ``cache_margin``: a pair that was not
      a candidate was at least ``influence + margin`` apart and is still at least
      ``influence`` apart, so it cannot give a row.

    A change of the holders, the finger openings, or the presence of the board also
    refreshes. The rows are therefore those of ``distance_constraints`` (same distances;
    among exactly equal distances the same witness), at any speed of the arms; the
    refresh rate adapts to it (about every ``cache_margin / (2 v dt)`` ticks for points
    moving at v).

    Between refreshes a call is the body frames, the candidates' distances, the closest
    pair of each group and the rows' Jacobians: with ``compiled`` (and numba installed,
    :data:`bimanual.core._kernels.AVAILABLE`) as compiled loops
    (:func:`bimanual.core._kernels.tracker_frames`, ``collision_rows``), else in numpy
    (``WorkcellCollisionModel._tick_rows``); the two give the same rows to rounding. The
    refresh is numpy in both.

    Args:
        model: the workcell.
        num_constraints: rows per call (the smallest, padded as in distance_constraints).
        influence_distance: rows below this signed distance [m].
        cache_margin: how much further than the influence distance the candidates reach
            [m]; larger: fewer refreshes, more candidates per call.
        compiled: use the compiled kernels when numba is installed.
        hold_fixed_for_free_arm: as in distance_constraints (applied to the candidates'
            attachment codes at each refresh, so both paths give the same rows).

    Attributes:
        frames: body frames (2, 12, 4, 4) of both arms at the last call (world frame;
            compiled: a buffer that the next call overwrites).
        calls, refreshes: counts of calls and of refreshes.
        compiled: whether the calls use the compiled kernels.
        hold_fixed_for_free_arm: the argument.
    """

    def __init__(
        self,
        model: WorkcellCollisionModel,
        num_constraints: int,
        *,
        influence_distance: float = DEFAULT_INFLUENCE_DISTANCE,
        cache_margin: float = DEFAULT_CACHE_MARGIN,
        compiled: bool = True,
        hold_fixed_for_free_arm: bool = False,
    ):
        if int(num_constraints) != num_constraints or num_constraints < 0:
            raise ValueError(f"num_constraints must be an integer >= 0, got {num_constraints}")
        if not influence_distance > 0:
            raise ValueError(f"influence_distance must be positive, got {influence_distance}")
        if not cache_margin >= 0:
            raise ValueError(f"cache_margin must be >= 0, got {cache_margin}")
        self.model = model
        self.num_constraints = int(num_constraints)
        self.influence_distance = float(influence_distance)
        self.cache_margin = float(cache_margin)
        self.compiled = bool(compiled) and _kernels.AVAILABLE
        self.hold_fixed_for_free_arm = bool(hold_fixed_for_free_arm)
        self.frames: np.ndarray | None = None
        self.calls = 0
        self.refreshes = 0
        # Buffers of the compiled path.
        K = self.num_constraints
        self._X = np.empty((2, NUM_BODIES, 4, 4))
        self._P = np.empty((3, 2 * _PTS))
        self._d = np.empty(K)
        self._J = np.empty((K, 2 * NUM_JOINTS))
        self._groups = np.empty(K, dtype=np.int64)
        self._R_all = np.concatenate((model._R_all_static, np.eye(3)[None]))
        self._X_WB0_buf = np.eye(4)
        self.reset()

    def reset(self) -> None:
        """Forgets the candidates: the next call refreshes."""
        self._cand = None
        self._kcand = None
        self._key = None
        self._P0 = None
        self._X_WB0 = None

    def __call__(
        self, q_left, q_right, X_WB=None, held_by=(), finger_openings=None, *, return_labels=False
    ):
        """Rows for one configuration; arguments and results as
        :meth:`WorkcellCollisionModel.distance_constraints` with this tracker's
        ``num_constraints`` and ``influence_distance``."""
        m = self.model
        q = m._tick_q(q_left, q_right)
        X_WB = m._tick_board(X_WB)
        w = m._tick_openings(finger_openings)
        held = m._held(held_by)
        if self.compiled:
            count = self._compiled_rows(q, w, X_WB, held)
            d, J = self._d.copy(), self._J.copy()
            if not return_labels:
                return d, J
            if self._cand.labels is None:
                self._cand.labels = m._group_labels(self._cand)
            labels = [self._cand.labels[g] for g in self._groups[:count].tolist()]
            return d, J, labels + [""] * (self.num_constraints - count)
        X, P = m._tick_frames_points(q, w)
        self.frames = X
        self.calls += 1
        S = P.take(m._sph_ids, axis=1)
        key = (held, X_WB is None, float(w[0]), float(w[1]))
        if self._cand is None or key != self._key or not self._still_valid(S, X_WB):
            self._refresh(P, X_WB, held, key)
            self._P0 = S
        return m._tick_assemble(
            X, P, X_WB, held, self._cand, self.influence_distance, self.num_constraints,
            return_labels,
        )  # fmt: skip

    def _refresh(self, P: np.ndarray, X_WB, held, key) -> None:
        self._cand = self.model._tick_candidates(
            P, X_WB, held, self.influence_distance + self.cache_margin
        )
        if self.hold_fixed_for_free_arm:  # valid until the next refresh (held is in key)
            self._cand.att = _hold_fixed_for_free_arm(self._cand.att, held)
        self._key = key
        self._X_WB0 = None if X_WB is None else X_WB.copy()
        self.refreshes += 1

    def _compiled_rows(self, q: np.ndarray, w: np.ndarray, X_WB, held: tuple[int, ...]) -> int:
        """The compiled call on checked inputs (q (2, 7), w (2,), X_WB (4, 4) or None,
        held as WorkcellCollisionModel._held): frames into self.frames, rows into self._d,
        self._J, their groups into self._groups. Returns the number of rows below the
        influence distance."""
        m = self.model
        has_board = X_WB is not None
        Xb = np.ascontiguousarray(X_WB) if has_board else self._X_WB0_buf
        w = np.ascontiguousarray(w)
        key = (held, not has_board, float(w[0]), float(w[1]))
        check = self._cand is not None and key == self._key
        P0 = self._P0 if check else self._P
        X_WB0 = self._X_WB0 if check and has_board else Xb
        worst = _kernels.tracker_frames(
            q, w, m._X_WBase2, _T_TABLE, _X_L7_GRIPPER, _HAND_Y_L7, _POINT_BODY, _POINT_LOCAL,
            NUM_SPHERES, self._X, self._P, check, P0, has_board, Xb, X_WB0,
            m._board_radius, m.self_collision,
        )  # fmt: skip
        self.frames = self._X
        self.calls += 1
        if not (check and worst <= self.cache_margin):
            self._refresh(self._P, X_WB, held, key)
            self._P0 = self._P.copy()
            c = self._cand
            self._kcand = tuple(
                np.ascontiguousarray(a) for a in (c.a, c.b, c.rk, c.h, c.r, c.starts, c.att)
            )
        a, b, rk, h, r, starts, att = self._kcand
        return _kernels.collision_rows(
            self._P, has_board, Xb, m._board_samples_T, m._box_corners_T, m._box_t_c,
            self._R_all, a, b, rk, h, r, starts, att, m._att_mask[held], self._X,
            self.influence_distance, self._d, self._J, self._groups,
        )  # fmt: skip

    def _still_valid(self, S: np.ndarray, X_WB) -> bool:
        """Whether the candidates still contain every pair below the influence distance:
        the displacement bounds of the class docstring against the margin."""
        V = S - self._P0
        D = np.sqrt(np.einsum("kp,kp->p", V, V).reshape(2, NUM_SPHERES).max(axis=1))
        D_left, D_right = float(D[0]), float(D[1])
        D_arm = max(D_left, D_right)
        worst = 2.0 * D_arm if self.model.self_collision else D_left + D_right
        if X_WB is not None:
            dX = X_WB[:3] - self._X_WB0[:3]
            dR, dt = dX[:, :3].reshape(-1), dX[:, 3]
            D_board = math.sqrt(dt @ dt) + math.sqrt(0.5 * (dR @ dR)) * self.model._board_radius
            worst = max(worst, D_arm + D_board)
        return worst <= self.cache_margin
