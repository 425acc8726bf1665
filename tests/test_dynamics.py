"""bimanual.core.dynamics: gravity torques against Drake's MultibodyPlant and against the
gradient of the potential energy."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from bimanual.core import kinematics as K
from bimanual.core.dynamics import DEFAULT_FINGER_OPENING, gravity_torques, wrist_bodies
from bimanual.core.panda import (
    D_FLANGE,
    FINGER_JOINT_NAMES,
    FINGER_Z,
    HAND_YAW,
    INERTIALS,
    JOINT_NAMES,
    Q_MAX,
    Q_MIN,
)
from bimanual.models import PANDA_URDF_URL, ConfigureParser


def _drake_panda(gravity: np.ndarray | None = None):
    plant = MultibodyPlant(time_step=0.0)
    ConfigureParser(Parser(plant)).AddModelsFromUrl(PANDA_URDF_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("panda_link0"))
    if gravity is not None:
        plant.mutable_gravity_field().set_gravity_vector(gravity)
    plant.Finalize()
    context = plant.CreateDefaultContext()
    q_index = [plant.GetJointByName(name).position_start() for name in JOINT_NAMES]
    v_index = [plant.GetJointByName(name).velocity_start() for name in JOINT_NAMES]
    f_index = [plant.GetJointByName(name).position_start() for name in FINGER_JOINT_NAMES]
    return plant, context, q_index, v_index, f_index


def _drake_gravity_torques(drake, qs: np.ndarray, opening: float) -> np.ndarray:
    plant, context, q_index, v_index, f_index = drake
    x = plant.GetPositions(context)
    out = []
    for q in qs:
        x[q_index] = q
        x[f_index] = 0.5 * opening
        plant.SetPositions(context, x)
        out.append(-plant.CalcGravityGeneralizedForces(context)[v_index])
    return np.array(out)


@pytest.mark.parametrize("opening", [0.0, DEFAULT_FINGER_OPENING, 0.08])
def test_gravity_torques_match_drake(opening):
    drake = _drake_panda()
    qs = np.random.default_rng(0).uniform(Q_MIN, Q_MAX, (100, 7))
    tau = gravity_torques(qs, finger_opening=opening)
    np.testing.assert_allclose(tau, _drake_gravity_torques(drake, qs, opening), rtol=0, atol=1e-9)
    # Large enough to matter: joints 2 and 4 carry tens of N m somewhere in the sample.
    assert np.max(np.abs(tau[:, 1])) > 20.0


def test_gravity_torques_tilted_gravity_match_drake():
    g_Base = np.array([2.0, -3.0, -8.9])
    drake = _drake_panda(gravity=g_Base)
    qs = np.random.default_rng(1).uniform(Q_MIN, Q_MAX, (100, 7))
    tau = gravity_torques(qs, g_Base=g_Base, finger_opening=0.03)
    np.testing.assert_allclose(tau, _drake_gravity_torques(drake, qs, 0.03), rtol=0, atol=1e-9)


def _potential_energy(q: np.ndarray, g: float, opening: float) -> np.ndarray:
    """V = g sum_b m_b z_b, from the COMs placed with link_transforms (..., )."""
    X = K.link_transforms(q)
    V = np.zeros(q.shape[:-1])
    for i in range(7):
        m, c, _ = INERTIALS[f"panda_link{i + 1}"]
        V += g * m * (X[..., i, 2, 3] + X[..., i, 2, :3] @ np.asarray(c))
    X_flange = X[..., 7, :, :]
    c_yaw, s_yaw = np.cos(HAND_YAW), np.sin(HAND_YAW)
    R_FH = np.array([[c_yaw, -s_yaw, 0.0], [s_yaw, c_yaw, 0.0], [0.0, 0.0, 1.0]])
    R_BaseH = X_flange[..., :3, :3] @ R_FH
    for name, p_H in (
        ("panda_hand", np.zeros(3)),
        ("panda_leftfinger", np.array([0.0, 0.5 * opening, FINGER_Z])),
        ("panda_rightfinger", np.array([0.0, -0.5 * opening, FINGER_Z])),
    ):
        m, c, _ = INERTIALS[name]
        V += g * m * (X_flange[..., 2, 3] + R_BaseH[..., 2, :] @ (p_H + np.asarray(c)))
    return V


def test_gravity_torques_are_the_gradient_of_the_potential_energy():
    """tau_g = dV/dq (static holding torque), by central differences of V(q)."""
    q = np.random.default_rng(2).uniform(Q_MIN, Q_MAX, (20, 7))
    eps = 1e-6
    grad = np.empty_like(q)
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = eps
        grad[:, j] = (
            _potential_energy(q + dq, 9.81, 0.02) - _potential_energy(q - dq, 9.81, 0.02)
        ) / (2 * eps)
    np.testing.assert_allclose(gravity_torques(q), grad, rtol=0, atol=1e-6)


def test_gravity_torques_shapes_linearity_and_broadcasting():
    rng = np.random.default_rng(3)
    q = rng.uniform(Q_MIN, Q_MAX, (2, 3, 7))
    tau = gravity_torques(q)
    assert tau.shape == (2, 3, 7)
    np.testing.assert_allclose(gravity_torques(q[1, 2]), tau[1, 2], rtol=0, atol=1e-13)
    np.testing.assert_allclose(gravity_torques(q, g_Base=[0.0, 0.0, -9.81]), tau, atol=1e-13)
    np.testing.assert_allclose(gravity_torques(q, g=2 * 9.81), 2 * tau, atol=1e-12)
    np.testing.assert_array_equal(gravity_torques(q, g=0.0), 0.0)
    # Linear in the gravity vector, and one vector per sample broadcasts.
    g1, g2 = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(
        gravity_torques(q, g_Base=g1 + g2),
        gravity_torques(q, g_Base=g1) + gravity_torques(q, g_Base=g2),
        atol=1e-12,
    )
    g_each = rng.normal(size=(2, 3, 3))
    tau_each = gravity_torques(q, g_Base=g_each)
    np.testing.assert_allclose(tau_each[0, 1], gravity_torques(q[0, 1], g_Base=g_each[0, 1]))
    # Joint 1 is vertical: gravity along -z never loads it.
    np.testing.assert_allclose(tau[..., 0], 0.0, atol=1e-12)


def test_wrist_bodies_mass_and_com():
    mass, com = wrist_bodies(0.02)
    expected_mass = sum(
        INERTIALS[n][0] for n in ("panda_hand", "panda_leftfinger", "panda_rightfinger")
    )
    assert mass == pytest.approx(expected_mass)
    # Symmetric fingers: the COM is the hand's and the fingers' weighted mean on the axis.
    m_h, c_h, _ = INERTIALS["panda_hand"]
    m_f = INERTIALS["panda_leftfinger"][0]
    z = D_FLANGE + (m_h * c_h[2] + 2 * m_f * FINGER_Z) / expected_mass
    assert com[2] == pytest.approx(z, abs=1e-15)
    assert np.hypot(com[0], com[1]) == pytest.approx(m_h * 0.01 / expected_mass, abs=1e-15)


def test_gravity_torques_reject_bad_input():
    with pytest.raises(ValueError, match="finger_opening"):
        gravity_torques(np.zeros(7), finger_opening=0.1)
    with pytest.raises(ValueError, match="7 entries"):
        gravity_torques(np.zeros(6))
    with pytest.raises(ValueError, match="g_Base"):
        gravity_torques(np.zeros(7), g_Base=[0.0, 1.0])
