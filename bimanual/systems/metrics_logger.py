"""Gathers what the metrics need into one vector, for a VectorLogSink to log.

.. pydrake_system::

    name: MetricsLogger
    input_ports:
    - left.state
    - right.state
    - board_state
    - active_operation (optional, -1)
    - segment (optional, -1)
    - grasp_state (optional, 0)
    - left.torque_commanded
    - right.torque_commanded
    - left.feedforward_torque (optional, 0)
    - right.feedforward_torque (optional, 0)
    - left.gripper_state (optional, 0)
    - right.gripper_state (optional, 0)
    - left.pose_desired (optional, 0)
    - right.pose_desired (optional, 0)
    - qp_status (optional, 0)
    - body_poses
    - reaction_forces
    output_ports:
    - row

``row`` concatenates the fields of :data:`LOG_FIELDS` in order (``MetricsLogger.Split``
cuts a log of rows back into named arrays):

=====================  ====  ==========================================================
field                  size  meaning
=====================  ====  ==========================================================
q_left, v_left           7   left arm joint positions [rad], velocities [rad/s]
q_right, v_right         7   the right arm's
board_state             13   board quaternion wxyz, p_WB [m], w_WB [rad/s], v_WB [m/s]
X_WTcp_left              7   left TCP (``panda_hand_tcp``) pose [p_W (m), quat wxyz]
X_WTcp_right             7   the right TCP's
active_operation         1   the ForceSequencer's active operation (-1: none)
segment                  1   the plan segment (GraspPlanner)
grasp_state              2   [left holds, right holds] (0/1)
tau_left, tau_right      7   actuation sent to the arm joints [N m] (PID, gravity
                             compensation and feed-forward)
tau_ff_left, _right      7   the hold feed-forward part [N m]
F_joint7_left            6   reaction on ``panda_link7`` at joint 7 (F_CJc_Jc), in the
                             link-7 frame about its origin, [m; f] [N m, N]
F_joint7_right           6   the right arm's
opening_left, _right     1   measured finger opening [m]
pose_desired_left        7   desired TCP pose [p_W, quat wxyz] (ProMPTrajectorySource)
pose_desired_right       7   the right arm's
qp_status                3   the QPController's [ok, failed ticks, objective]
=====================  ====  ==========================================================

The joint-7 reaction is the load of everything beyond joint 7: link 7, the hand, the
fingers and, while the arm's weld is on, the board's pull on the hand
(:func:`bimanual.core.metrics.grasp_wrenches` takes the wrist's weight out again).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from ..core.plan import ARMS

LOG_FIELDS: tuple[tuple[str, int], ...] = (
    ("q_left", 7),
    ("v_left", 7),
    ("q_right", 7),
    ("v_right", 7),
    ("board_state", 13),
    ("X_WTcp_left", 7),
    ("X_WTcp_right", 7),
    ("active_operation", 1),
    ("segment", 1),
    ("grasp_state", 2),
    ("tau_left", 7),
    ("tau_right", 7),
    ("tau_ff_left", 7),
    ("tau_ff_right", 7),
    ("F_joint7_left", 6),
    ("F_joint7_right", 6),
    ("opening_left", 1),
    ("opening_right", 1),
    ("pose_desired_left", 7),
    ("pose_desired_right", 7),
    ("qp_status", 3),
)
"""The fields of a row, in order: (name, size)."""

ROW_SIZE = sum(n for _, n in LOG_FIELDS)


def _slices() -> dict[str, slice]:
    out, i = {}, 0
    for name, n in LOG_FIELDS:
        out[name] = slice(i, i + n)
        i += n
    return out


FIELD_SLICES = _slices()


class MetricsLogger(LeafSystem):
    """One row of everything the metrics need (module docstring).

    Args:
        plant: the station's plant (for the TCP bodies' and joint 7's indices).
        arm_instances: per plan arm ("left", "right"), its model instance name.
    """

    def __init__(self, plant: MultibodyPlant, arm_instances: Mapping[str, str]):
        super().__init__()
        self._tcp_body = {}
        self._joint7 = {}
        for arm in ARMS:
            instance = plant.GetModelInstanceByName(arm_instances[arm])
            self._tcp_body[arm] = int(plant.GetBodyByName("panda_hand_tcp", instance).index())
            self._joint7[arm] = int(plant.GetJointByName("panda_joint7", instance).index())
        vec = self.DeclareVectorInputPort
        self._ports = {}
        for arm in ARMS:
            self._ports[f"{arm}.state"] = vec(f"{arm}.state", 14)
        self._ports["board_state"] = vec("board_state", 13)
        self._ports["active_operation"] = vec("active_operation", 1)
        self._ports["segment"] = vec("segment", 1)
        self._ports["grasp_state"] = vec("grasp_state", 2)
        for name in ("torque_commanded", "feedforward_torque"):
            for arm in ARMS:
                self._ports[f"{arm}.{name}"] = vec(f"{arm}.{name}", 7)
        for arm in ARMS:
            self._ports[f"{arm}.gripper_state"] = vec(f"{arm}.gripper_state", 2)
        for arm in ARMS:
            self._ports[f"{arm}.pose_desired"] = vec(f"{arm}.pose_desired", 7)
        self._ports["qp_status"] = vec("qp_status", 3)
        self._body_poses = self.DeclareAbstractInputPort(
            "body_poses", AbstractValue.Make([RigidTransform()])
        )
        self._reaction_forces = self.DeclareAbstractInputPort(
            "reaction_forces", AbstractValue.Make([SpatialForce()])
        )
        self.DeclareVectorOutputPort("row", ROW_SIZE, self.CalcRow)

    @staticmethod
    def Split(data: np.ndarray) -> dict[str, np.ndarray]:
        """A log's data (ROW_SIZE, T) as named arrays, each (T, size) ((T,) for size 1)."""
        data = np.asarray(data, dtype=float)
        if data.shape[0] != ROW_SIZE:
            raise ValueError(f"expected {ROW_SIZE} rows, got shape {data.shape}")
        out = {}
        for name, sl in FIELD_SLICES.items():
            block = data[sl].T
            out[name] = block[:, 0].copy() if block.shape[1] == 1 else block.copy()
        return out

    def _value(self, context: Context, name: str, default: float = 0.0) -> np.ndarray:
        port = self._ports[name]
        if port.HasValue(context):
            return port.Eval(context)
        return np.full(port.size(), default)

    def CalcRow(self, context: Context, output: BasicVector) -> None:
        row = np.zeros(ROW_SIZE)
        S = FIELD_SLICES
        for arm in ARMS:
            x = self._ports[f"{arm}.state"].Eval(context)
            row[S[f"q_{arm}"]] = x[:7]
            row[S[f"v_{arm}"]] = x[7:]
            row[S[f"tau_{arm}"]] = self._ports[f"{arm}.torque_commanded"].Eval(context)
            row[S[f"tau_ff_{arm}"]] = self._value(context, f"{arm}.feedforward_torque")
            row[S[f"opening_{arm}"]] = self._value(context, f"{arm}.gripper_state")[0]
            row[S[f"pose_desired_{arm}"]] = self._value(context, f"{arm}.pose_desired")
        row[S["board_state"]] = self._ports["board_state"].Eval(context)
        row[S["active_operation"]] = self._value(context, "active_operation", -1.0)
        row[S["segment"]] = self._value(context, "segment", -1.0)
        row[S["grasp_state"]] = self._value(context, "grasp_state")
        row[S["qp_status"]] = self._value(context, "qp_status")
        poses = self._body_poses.Eval(context)
        forces = self._reaction_forces.Eval(context)
        for arm in ARMS:
            X = poses[self._tcp_body[arm]]
            row[S[f"X_WTcp_{arm}"]] = np.r_[X.translation(), X.rotation().ToQuaternion().wxyz()]
            F = forces[self._joint7[arm]]
            row[S[f"F_joint7_{arm}"]] = np.r_[F.rotational(), F.translational()]
        output.SetFromVector(row)
