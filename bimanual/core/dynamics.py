"""Panda statics in numpy: the joint torques that hold the arm still against gravity.

The arm is the chain of :mod:`bimanual.core.kinematics` carrying the rigid bodies of
``bimanual.core.panda.INERTIALS``: ``panda_link1`` ... ``panda_link7`` in their joint frames
L1 ... L7, ``panda_link8`` (no inertial in the project's model, used if INERTIALS lists
one) in the flange frame, ``panda_hand`` in the hand frame H (the flange turned by
``HAND_YAW`` about z) and the two fingers. The fingers' frames have H's orientation and
their origins at ``(0, +-opening / 2, FINGER_Z)`` in H (``panda_finger_joint1`` moves the
left finger along +y_H, ``panda_finger_joint2`` the right one along -y_H, each by half the
opening). ``panda_link0`` is the base and carries no joint torque.

With gravity acceleration g (a vector in the base frame), the generalised force of
gravity on revolute joint j (unit axis z_j through the frame origin o_j) is

    Q_j = z_j . sum_{b outboard of j} (c_b - o_j) x (m_b g) = z_j . (S_j x g),
    S_j = sum_{b outboard of j} m_b c_b - M_j o_j,   M_j = sum_{b outboard of j} m_b,

(c_b the body's centre of mass in the base), and the motors hold the arm with
``tau_j = -Q_j = z_j . (g x S_j)``. That is Drake's ``-CalcGravityGeneralizedForces``
restricted to the seven arm joints (``tests/test_dynamics.py`` checks it to 1e-9).
"""

from __future__ import annotations

import numpy as np

from bimanual.core import kinematics
from bimanual.core.panda import (
    D_FLANGE,
    FINGER_TRAVEL,
    FINGER_Z,
    HAND_YAW,
    INERTIALS,
    NUM_JOINTS,
)
from bimanual.core.statics import GRAVITY

# Finger opening (distance between the two finger frames) when the hand pinches the
# default 20 mm board [m].
DEFAULT_FINGER_OPENING = 0.02

_COS_YAW = np.cos(HAND_YAW)
_SIN_YAW = np.sin(HAND_YAW)
_R_FLANGE_HAND = np.array([[_COS_YAW, -_SIN_YAW, 0.0], [_SIN_YAW, _COS_YAW, 0.0], [0.0, 0.0, 1.0]])


def _mass_com(name: str) -> tuple[float, np.ndarray]:
    mass, com, _ = INERTIALS[name]
    return float(mass), np.asarray(com, dtype=float)


def _check_opening(finger_opening: float) -> float:
    opening = float(finger_opening)
    if not (np.isfinite(opening) and 0.0 <= opening <= 2.0 * FINGER_TRAVEL):
        raise ValueError(
            f"finger_opening must lie in [0, {2.0 * FINGER_TRAVEL}] m, got {finger_opening}"
        )
    return opening


def _gravity_vector(g: float, g_Base: np.ndarray | None) -> np.ndarray:
    if g_Base is None:
        if not np.isfinite(g):
            raise ValueError(f"g must be finite, got {g}")
        return np.array([0.0, 0.0, -float(g)])
    g_Base = np.asarray(g_Base, dtype=float)
    if g_Base.ndim == 0 or g_Base.shape[-1] != 3 or not np.all(np.isfinite(g_Base)):
        raise ValueError(f"g_Base must be finite with 3 entries on its last axis, got {g_Base}")
    return g_Base


def wrist_bodies(finger_opening: float = DEFAULT_FINGER_OPENING) -> tuple[float, np.ndarray]:
    """Total mass and centre of mass of the bodies beyond joint 7, in the L7 frame.

    The bodies are ``panda_link8`` (if INERTIALS lists it), the hand and both fingers at
    ``finger_opening``; all are rigidly attached to link 7 at a given opening.

    Args:
        finger_opening: distance between the fingers [m], in [0, 0.08].

    Returns:
        mass [kg] and p_L7Com (3,) [m].
    """
    opening = _check_opening(finger_opening)
    p_L7Flange = np.array([0.0, 0.0, D_FLANGE])
    bodies = []
    if "panda_link8" in INERTIALS:
        m, c = _mass_com("panda_link8")
        bodies.append((m, p_L7Flange + c))
    m, c = _mass_com("panda_hand")
    bodies.append((m, p_L7Flange + _R_FLANGE_HAND @ c))
    for name, side in (("panda_leftfinger", 1.0), ("panda_rightfinger", -1.0)):
        m, c = _mass_com(name)
        p_HandFinger = np.array([0.0, side * 0.5 * opening, FINGER_Z])
        bodies.append((m, p_L7Flange + _R_FLANGE_HAND @ (p_HandFinger + c)))
    mass = sum(m for m, _ in bodies)
    com = sum(m * c for m, c in bodies) / mass
    return mass, com


def gravity_torques(
    q: np.ndarray,
    g: float = GRAVITY,
    *,
    g_Base: np.ndarray | None = None,
    finger_opening: float = DEFAULT_FINGER_OPENING,
) -> np.ndarray:
    """Joint torques tau_g that hold the arm static against gravity.

    ``tau_g[j] = z_j . (g x S_j)`` with S_j the first mass moment of everything outboard
    of joint j about the joint's origin (module docstring); the links' masses and centres
    of mass are those of ``panda.INERTIALS``. This is the torque the motors must produce:
    ``tau_g = -CalcGravityGeneralizedForces`` of Drake's MultibodyPlant for the arm joints.

    Args:
        q: joint positions (..., 7) [rad].
        g: magnitude of gravity [m/s^2], acting along -z of the base (base upright).
        g_Base: gravity acceleration vector in the base frame [m/s^2], (3,) or
            broadcastable against ``q.shape[:-1] + (3,)``; if given it replaces ``g`` (a
            tilted base: ``g_Base = R_BaseW @ [0, 0, -9.81]``).
        finger_opening: distance between the two fingers [m] (default the 20 mm board).

    Returns:
        tau_g: (..., 7) [N m].
    """
    g_vec = _gravity_vector(g, g_Base)
    q = np.asarray(q, dtype=float)
    lead = q.shape[:-1]
    X = kinematics.link_transforms(q)  # (..., 9, 4, 4), validates q
    R = X[..., :NUM_JOINTS, :3, :3]
    o = X[..., :NUM_JOINTS, :3, 3]  # joint frame origins (..., 7, 3)
    z = R[..., :, 2]  # joint axes (..., 7, 3)

    # First mass moments m_b c_b of link i (and of the wrist bodies, attached to L7).
    masses = np.empty(NUM_JOINTS)
    coms_local = np.empty((NUM_JOINTS, 3))
    for i in range(NUM_JOINTS):
        masses[i], coms_local[i] = _mass_com(f"panda_link{i + 1}")
    m_wrist, c_wrist = wrist_bodies(finger_opening)
    c_L7 = (masses[-1] * coms_local[-1] + m_wrist * c_wrist) / (masses[-1] + m_wrist)
    coms_local[-1] = c_L7
    masses[-1] += m_wrist
    c = o + np.einsum("...kij,kj->...ki", R, coms_local)  # COMs in the base (..., 7, 3)
    mc = masses[:, None] * c

    # Outboard sums: suffix sums over the bodies i >= j.
    M_out = np.cumsum(masses[::-1])[::-1]  # (7,)
    S = np.flip(np.cumsum(np.flip(mc, axis=-2), axis=-2), axis=-2) - M_out[:, None] * o
    g_b = np.broadcast_to(g_vec, (*lead, 3))[..., None, :]
    return np.sum(z * np.cross(g_b, S), axis=-1)
