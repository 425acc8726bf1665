"""Franka Emika Panda (FER) constants: kinematics, limits, inertials, collision spheres.

Single source of truth for the numbers that ``models/panda/panda_arm_hand.urdf`` and
``bimanual.core.kinematics`` use; ``tests/test_models.py`` checks that the URDF, as parsed
by Drake, agrees with this module.

Sources: Franka's "Robot and interface specifications" (Panda/FER control parameters),
franka_ros ``panda_description`` (Apache-2.0) for the joint origins and collision spheres,
Gaz et al. 2019 (RA-L) for the inertials, He & Liu 2021 for the analytical IK constants.
"""

from __future__ import annotations

import numpy as np

NUM_JOINTS = 7

# Modified DH (Craig): T_i = RotX(alpha) TransX(a) RotZ(theta) TransZ(d), theta_i = q_i.
# Rows: (a [m], d [m], alpha [rad]) for joints 1..7.
DH_A = np.array([0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088])
DH_D = np.array([0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0])
DH_ALPHA = np.array([0.0, -np.pi / 2, np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2, np.pi / 2])

D_FLANGE = 0.107  # link7 -> link8 (flange) along z [m]
D_HAND_TCP = 0.1034  # panda_hand -> panda_hand_tcp along z [m]
HAND_YAW = -np.pi / 4  # link8 -> panda_hand rotation about z [rad]
D_FLANGE_TCP = D_FLANGE + D_HAND_TCP  # link7 -> TCP along z [m]
FINGER_Z = 0.0584  # finger joint origins above the hand frame [m]
FINGER_TRAVEL = 0.04  # each finger, 0..0.04 [m]

# Position limits [rad], velocity [rad/s], acceleration [rad/s^2], jerk [rad/s^3], torque [N m].
Q_MIN = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
Q_MAX = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
V_MAX = np.array([2.1750, 2.1750, 2.1750, 2.1750, 2.6100, 2.6100, 2.6100])
A_MAX = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])
J_MAX = np.array([7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0])
TAU_MAX = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
TAU_RATE_MAX = 1000.0  # [N m / s]
Q_ELBOW_FLIP = -0.467002423653011  # IK never returns the branch with q4 above this [rad]

# A comfortable configuration (TCP at (0.30689, 0, 0.48688) m, z axis down).
Q_READY = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])

# Finger limits (prismatic, each finger) and efforts (third-party figures; parameters).
FINGER_V_MAX = 0.2  # [m/s]
FINGER_EFFORT = 70.0  # continuous grip force of the hand [N]

# Drivetrain (as Drake's own Panda model): gear ratio and rotor inertia [kg m^2].
GEAR_RATIO = 100.0
ROTOR_INERTIA = np.array([6.057e-5, 6.057e-5, 6.057e-5, 6.057e-5, 4.625e-5, 4.625e-5, 2.055e-5])

# Inertials (Gaz et al. 2019), about the COM, in the link frame:
# name -> (mass [kg], com [m], (Ixx, Iyy, Izz, Ixy, Ixz, Iyz) [kg m^2]).
INERTIALS: dict[str, tuple[float, tuple[float, float, float], tuple[float, ...]]] = {
    "panda_link0": (
        0.629769,
        (-0.041018, -0.00014, 0.049974),
        (0.00315, 0.00388, 0.004285, 8.29e-7, 1.5e-4, 8.23e-6),
    ),
    "panda_link1": (
        4.970684,
        (0.003875, 0.002081, -0.04762),
        (0.70337, 0.70661, 0.009117, -1.39e-4, 0.006772, 0.019169),
    ),
    "panda_link2": (
        0.646926,
        (-0.003141, -0.02872, 0.003495),
        (0.007962, 0.02811, 0.025995, -0.003925, 0.010254, 7.04e-4),
    ),
    "panda_link3": (
        3.228604,
        (0.027518, 0.039252, -0.066502),
        (0.037242, 0.036155, 0.01083, -0.004761, -0.011396, -0.012805),
    ),
    "panda_link4": (
        3.587895,
        (-0.05317, 0.104419, 0.027454),
        (0.025853, 0.019552, 0.028323, 0.007796, -0.001332, 0.008641),
    ),
    "panda_link5": (
        1.225946,
        (-0.011953, 0.041065, -0.038437),
        (0.035549, 0.029474, 0.008627, -0.002117, -0.004037, 2.29e-4),
    ),
    "panda_link6": (
        1.666555,
        (0.060149, -0.014117, -0.010517),
        (0.001964, 0.004354, 0.005433, 1.09e-4, -0.001158, 3.41e-4),
    ),
    "panda_link7": (
        0.735522,
        (0.010517, -0.004252, 0.061597),
        (0.012516, 0.010027, 0.004815, -4.28e-4, -0.001196, -7.41e-4),
    ),
    "panda_hand": (0.73, (-0.01, 0.0, 0.03), (0.001, 0.0025, 0.0017, 0.0, 0.0, 0.0)),
    "panda_leftfinger": (0.015, (0.0, 0.0, 0.0), (2.375e-6, 2.375e-6, 7.5e-7, 0.0, 0.0, 0.0)),
    "panda_rightfinger": (0.015, (0.0, 0.0, 0.0), (2.375e-6, 2.375e-6, 7.5e-7, 0.0, 0.0, 0.0)),
}


def _spheres(r: float, *centres: tuple[float, float, float]) -> list[tuple[float, tuple]]:
    return [(r, c) for c in centres]


def _pm(x: float, y: float, z: float) -> list[tuple[float, float, float]]:
    """(x, +y, z) and (x, -y, z)."""
    return [(x, y, z), (x, -y, z)]


# Collision spheres: link name -> [(radius [m], centre in the link frame [m]), ...].
COLLISION_SPHERES: dict[str, list[tuple[float, tuple[float, float, float]]]] = {
    "panda_link0": _spheres(
        0.06,
        (0.02, 0.0, 0.04),
        *_pm(0.01, 0.05, 0.06),
        *_pm(-0.03, 0.05, 0.06),
        (-0.06, 0.0, 0.06),
        *_pm(-0.06, 0.05, 0.06),
        (-0.09, 0.0, 0.06),
        *_pm(-0.09, 0.05, 0.06),
        (-0.12, 0.0, 0.06),
        (0.0, 0.0, 0.083),
        (0.0, 0.0, 0.113),
    ),
    "panda_link1": _spheres(
        0.06,
        (0.0, 0.0, -0.13),
        (0.0, 0.0, -0.16),
        (0.0, 0.0, -0.19),
        (0.0, -0.04, -0.06),
        (0.0, -0.075, 0.0),
        (0.0, -0.035, 0.0),
    ),
    "panda_link2": _spheres(
        0.06,
        (0.0, 0.0, 0.0),
        (0.0, 0.0, 0.035),
        (0.0, 0.0, 0.075),
        (0.0, -0.171, 0.0),
        (0.0, -0.136, 0.0),
        (0.0, -0.07, 0.04),
    ),
    "panda_link3": _spheres(
        0.06,
        (0.0, 0.0, -0.11),
        (0.0, 0.0, -0.07),
        (0.0825, 0.03, 0.0),
        (0.0825, 0.06, 0.0),
        (0.04, 0.03, -0.03),
    ),
    "panda_link4": _spheres(0.06, (0.0, 0.0, 0.0), (0.0, 0.0, 0.03), (0.0, 0.0, 0.06))
    + _spheres(0.05, (-0.035, 0.03, 0.04))
    + _spheres(0.055, (-0.05, 0.04, 0.01))
    + _spheres(0.06, (-0.0825, 0.064, 0.0), (-0.0825, 0.104, 0.0)),
    "panda_link5": _spheres(0.06, (0.0, 0.0, -0.24), (0.0, 0.0, -0.21))
    + _spheres(
        0.035,
        (0.0, 0.09, -0.055),
        (0.0, 0.085, -0.08),
        (0.0, 0.085, -0.11),
        (0.0, 0.08, -0.13),
        (0.0, 0.08, -0.15),
    )
    + _spheres(0.04, (0.0, 0.07, -0.16))
    + _spheres(0.05, (0.0, 0.08, -0.02))
    + _spheres(0.055, (0.0, 0.08, 0.0))
    + _spheres(0.055, (0.0, 0.05, -0.20))
    + _spheres(0.06, (0.0, 0.07, 0.0)),
    "panda_link6": _spheres(
        0.06, (0.08, 0.03, 0.0), (0.04, 0.01, 0.0), (0.04, 0.0, 0.0), (0.0, 0.0, 0.01)
    )
    + _spheres(0.05, (0.0, 0.0, -0.03)),
    "panda_link7": _spheres(0.06, (0.0, 0.0, 0.06)) + _spheres(0.05, (0.0, 0.0, 0.01)),
    "panda_link8": _spheres(0.04, (0.042, 0.042, -0.02)),
    "panda_hand": _spheres(
        0.05, (0.0, -0.06, 0.015), (0.0, -0.06, 0.03), (0.0, 0.0, 0.03), (0.0, 0.06, 0.03)
    ),
    "panda_leftfinger": _spheres(0.012, (0.0, 0.007, 0.045), (0.0, 0.015, 0.03)),
    "panda_rightfinger": _spheres(0.012, (0.0, -0.007, 0.045), (0.0, -0.015, 0.03)),
}

# Link pairs whose collision geometry overlaps by construction (besides adjacent links).
EXCLUDED_COLLISION_PAIRS = [("panda_link5", "panda_link7"), ("panda_link6", "panda_link8")]

LINK_NAMES = [f"panda_link{i}" for i in range(9)] + [
    "panda_hand",
    "panda_hand_tcp",
    "panda_leftfinger",
    "panda_rightfinger",
]
JOINT_NAMES = [f"panda_joint{i}" for i in range(1, 8)]
FINGER_JOINT_NAMES = ["panda_finger_joint1", "panda_finger_joint2"]
