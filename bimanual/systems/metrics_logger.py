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
    - contact_results (optional: no contacts logged)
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
contacts                32   per contact class of :data:`CONTACT_CLASSES` (8): [number
                             of contacts, largest contact force [N], body A and body B
                             (plant body indices) of that contact], from the plant's
                             ``contact_results`` at the sample time
=====================  ====  ==========================================================

Contacts. A contact between two bodies is classed by what they belong to: an arm (its
model instance), the board, or a static model (``table``, ``obstacle``):
``arm_arm`` (the two arms), ``arm_self`` (two bodies of one arm), ``arm_board``,
``arm_table``, ``arm_obstacle``, ``board_table``, ``board_obstacle``, ``other``. A
holding gripper's contacts with the board are filtered out by the station (the weld is
the grasp), so every logged contact is one the plan did not ask for.
:meth:`MetricsLogger.BodyNames` names the body indices.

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
from pydrake.multibody.plant import ContactResults, MultibodyPlant
from pydrake.multibody.tree import BodyIndex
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
    ("contacts", 32),
)
"""The fields of a row, in order: (name, size)."""

ROW_SIZE = sum(n for _, n in LOG_FIELDS)

CONTACT_CLASSES: tuple[str, ...] = (
    "arm_arm",
    "arm_self",
    "arm_board",
    "arm_table",
    "arm_obstacle",
    "board_table",
    "board_obstacle",
    "other",
)
"""The classes of logged contacts (module docstring), in the order of the row."""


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
        plant: the station's plant (for the TCP bodies' and joint 7's indices, and the
            bodies of the contacts).
        arm_instances: per plan arm ("left", "right"), its model instance name.
        board_instance: the board's model instance (its contacts are the board's).
        scene_graph: the plant's scene graph (needed only for hydroelastic contacts, to
            find the bodies of their geometries).
    """

    def __init__(
        self,
        plant: MultibodyPlant,
        arm_instances: Mapping[str, str],
        board_instance=None,
        scene_graph=None,
    ):
        super().__init__()
        self._plant = plant
        self._inspector = None if scene_graph is None else scene_graph.model_inspector()
        self._tcp_body = {}
        self._joint7 = {}
        for arm in ARMS:
            instance = plant.GetModelInstanceByName(arm_instances[arm])
            self._tcp_body[arm] = int(plant.GetBodyByName("panda_hand_tcp", instance).index())
            self._joint7[arm] = int(plant.GetJointByName("panda_joint7", instance).index())
        # What each body belongs to: ("arm", name), ("board",) or ("static", model name).
        arm_of = {plant.GetModelInstanceByName(arm_instances[a]): a for a in ARMS}
        self._owner: list[tuple[str, str]] = []
        self._body_names: list[str] = []
        for i in range(plant.num_bodies()):
            body = plant.get_body(BodyIndex(i))
            inst = body.model_instance()
            model = plant.GetModelInstanceName(inst)
            self._body_names.append(f"{model}::{body.name()}")
            if inst in arm_of:
                self._owner.append(("arm", arm_of[inst]))
            elif board_instance is not None and inst == board_instance:
                self._owner.append(("board", "board"))
            else:
                self._owner.append(("static", model))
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
        self._contact_results = self.DeclareAbstractInputPort(
            "contact_results", AbstractValue.Make(ContactResults())
        )
        self.DeclareVectorOutputPort("row", ROW_SIZE, self.CalcRow)
        # The row's vector inputs: (port, row slice, only its first entry, optional).
        S = FIELD_SLICES
        fields = [(f"{arm}.state", slice(S[f"q_{arm}"].start, S[f"v_{arm}"].stop), False)
                  for arm in ARMS]  # fmt: skip
        fields += [(n, S[n], False) for n in ("board_state", "active_operation", "segment",
                                              "grasp_state", "qp_status")]  # fmt: skip
        for name, field in (("torque_commanded", "tau"), ("feedforward_torque", "tau_ff"),
                            ("pose_desired", "pose_desired")):  # fmt: skip
            fields += [(f"{arm}.{name}", S[f"{field}_{arm}"], False) for arm in ARMS]
        fields += [(f"{arm}.gripper_state", S[f"opening_{arm}"], True) for arm in ARMS]
        optional = {
            "active_operation", "segment", "grasp_state", "qp_status",
            *(f"{arm}.{n}" for arm in ARMS
              for n in ("feedforward_torque", "gripper_state", "pose_desired")),
        }  # fmt: skip
        self._vector_fields = [
            (self._ports[name], sl, first, name in optional) for name, sl, first in fields
        ]
        # What an unconnected optional input logs (module docstring), and no contacts.
        default = np.zeros(ROW_SIZE)
        default[S["active_operation"]] = -1.0
        default[S["segment"]] = -1.0
        contacts = np.zeros((len(CONTACT_CLASSES), 4))
        contacts[:, 2:] = -1.0
        default[S["contacts"]] = contacts.reshape(-1)
        self._default_row = default
        self._no_contacts = contacts.reshape(-1)
        self._frames = [
            (self._tcp_body[arm], self._joint7[arm], S[f"X_WTcp_{arm}"], S[f"F_joint7_{arm}"])
            for arm in ARMS
        ]

    def BodyNames(self) -> list[str]:
        """``"<model instance>::<body>"`` of every plant body, by body index."""
        return list(self._body_names)

    def ContactClass(self, body_a: int, body_b: int) -> str:
        """The class (:data:`CONTACT_CLASSES`) of a contact between two plant bodies."""
        (ka, na), (kb, nb) = self._owner[body_a], self._owner[body_b]
        kinds = {ka, kb}
        if kinds == {"arm"}:
            return "arm_self" if na == nb else "arm_arm"
        if kinds == {"arm", "board"}:
            return "arm_board"
        static = na if ka == "static" else nb
        if ka == "static" and kb == "static":
            return "other"
        other = "arm" if "arm" in kinds else "board"
        name = f"{other}_{static}"
        return name if name in CONTACT_CLASSES else "other"

    def _contacts(self, context: Context) -> np.ndarray:
        """The contacts field of a row (module docstring)."""
        if not self._contact_results.HasValue(context):
            return self._no_contacts
        results = self._contact_results.Eval(context)
        if not (results.num_point_pair_contacts() or results.num_hydroelastic_contacts()):
            return self._no_contacts
        out = np.zeros((len(CONTACT_CLASSES), 4))
        out[:, 2:] = -1.0
        found = []
        for i in range(results.num_point_pair_contacts()):
            info = results.point_pair_contact_info(i)
            found.append((int(info.bodyA_index()), int(info.bodyB_index()), info.contact_force()))
        if results.num_hydroelastic_contacts():
            inspector = self._inspector
            if inspector is None:
                raise RuntimeError(
                    "hydroelastic contacts need the scene graph: make the MetricsLogger "
                    "with scene_graph="
                )
            for i in range(results.num_hydroelastic_contacts()):
                info = results.hydroelastic_contact_info(i)
                surface = info.contact_surface()
                a, b = (
                    int(self._plant.GetBodyFromFrameId(inspector.GetFrameId(g)).index())
                    for g in (surface.id_M(), surface.id_N())
                )
                found.append((a, b, info.F_Ac_W().translational()))
        for a, b, force in found:
            k = CONTACT_CLASSES.index(self.ContactClass(a, b))
            f = float(np.linalg.norm(force))
            out[k, 0] += 1.0
            if out[k, 0] == 1.0 or f > out[k, 1]:
                out[k, 1:] = (f, a, b)
        return out.reshape(-1)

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

    def CalcRow(self, context: Context, output: BasicVector) -> None:
        row = self._default_row.copy()
        # An optional input without a value keeps its default. HasValue costs about
        # 2.5 us a port here; a per-context cache of it would miss values fixed later.
        for port, sl, first, optional in self._vector_fields:
            if optional and not port.HasValue(context):
                continue
            x = port.Eval(context)
            row[sl] = x[0] if first else x
        poses = self._body_poses.Eval(context)
        forces = self._reaction_forces.Eval(context)
        for body, joint, s_pose, s_force in self._frames:
            X = poses[body]
            row[s_pose.start : s_pose.start + 3] = X.translation()
            row[s_pose.start + 3 : s_pose.stop] = X.rotation().ToQuaternion().wxyz()
            F = forces[joint]
            row[s_force] = F.get_coeffs()  # [rotational; translational]
        row[FIELD_SLICES["contacts"]] = self._contacts(context)
        output.SetFromVector(row)
