"""The local QP controller of both arms as a Drake System (paper Sec. III-E)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, EventStatus, LeafSystem

from ..core.collision import WorkcellCollisionModel
from ..core.panda import NUM_JOINTS
from ..core.qp import BimanualQP, QPParams

ARMS = ("left", "right")
RESEAT_TICKS = 3
"""Ticks, from a weld's switching on, at which the holding arm's command is reset to its
measured state (the weld settles over a few plant steps)."""
BOARD_STATE_SIZE = 13  # [quaternion wxyz, p_WB, w_WB, v_WB] of a free body


def pose_from_vector(x: np.ndarray) -> np.ndarray | None:
    """X (4, 4) from [p (3), quaternion wxyz (4)] (normalised), None if the quaternion is
    zero or an entry is not finite."""
    values = np.asarray(x, dtype=float).reshape(-1).tolist()
    if not all(map(math.isfinite, values)):
        return None
    px, py, pz, w, qx, qy, qz = values[:7]  # Python floats: a tick's two poses in a few us
    n = math.sqrt(w * w + qx * qx + qy * qy + qz * qz)
    if not n > 1e-12:
        return None
    w, qx, qy, qz = w / n, qx / n, qy / n, qz / n
    return np.array(
        [
            [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - w * qz), 2 * (qx * qz + w * qy), px],
            [2 * (qx * qy + w * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - w * qx), py],
            [2 * (qx * qz - w * qy), 2 * (qy * qz + w * qx), 1 - 2 * (qx * qx + qy * qy), pz],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


class QPController(LeafSystem):
    """Joint position and velocity commands of both arms from one QP per tick.

    .. pydrake_system::

        name: QPController
        input_ports:
        - left.state
        - left.pose_desired
        - left.twist_desired
        - left.tube
        - right.state
        - right.pose_desired
        - right.twist_desired
        - right.tube
        - left.posture_desired (optional)
        - right.posture_desired (optional)
        - left.posture_velocity_desired (optional)
        - right.posture_velocity_desired (optional)
        - grasp_state
        - board_state
        - finger_openings (optional)
        - grasp_relative_pose (optional)
        output_ports:
        - left.position_commanded
        - left.velocity_commanded
        - right.position_commanded
        - right.velocity_commanded
        - qp_status

    Every ``period_s`` the system solves :class:`bimanual.core.qp.BimanualQP` at the
    commanded configuration q_cmd (the integrated command, as a differential-IK
    controller does; the arms' controllers track it) and integrates
    ``q_cmd <- q_cmd + qdot period_s``. A tick that fails (the QP or its check) brakes:
    qdot is the last tick's, scaled down as fast as the acceleration limits allow
    (:meth:`BrakingVelocities`; zero from rest, so arms at rest hold), and
    ``(t, reason)`` is appended to :meth:`failures`.

    Ports (world frame W; TCP = ``panda_hand_tcp``):
        {arm}.state: (14,) [q (7) [rad], v (7) [rad/s]], the station's
            ``{arm}.state_estimated``. Used once: at initialisation q_cmd starts from q,
            unless :meth:`SetInitialPositions` set it.
        {arm}.pose_desired: (7,) [p_W (3) [m], quaternion wxyz (4)] desired TCP pose.
        {arm}.twist_desired: (6,) [omega_W [rad/s], v_W [m/s]] feed-forward TCP twist.
        {arm}.tube: (2,) [rotation radius [rad], position radius [m]].
        {arm}.posture_desired: (7,) joint reference [rad] of the QP's posture term
            (``QPParams.k_posture``), optional: unconnected (or not finite), the arm has
            no posture term.
        {arm}.posture_velocity_desired: (7,) that reference's velocity [rad/s], the
            posture term's feed-forward, optional (unconnected: zero; the arm then lags
            a moving reference, :meth:`bimanual.core.qp.BimanualQP.solve`).
        grasp_state: (2,) [left holds the board, right holds] (> 0.5: holds).
        board_state: (13,) the board's free-body state [quaternion wxyz, p_W [m],
            w_W, v_W], the station's ``board.state``.
        finger_openings: (2,) [left, right] finger openings [m] of the collision model,
            optional (unconnected: the board's thickness for both hands).
        grasp_relative_pose: (7,) [p [m], quaternion wxyz] of the right TCP in the left
            one that the welds hold while both arms hold (GraspPlanner's), optional: when
            connected (and a pose), the cooperative constraint keeps it instead of the
            relative pose latched on the first tick of the hold, which would include the
            arms' momentary deflections and so squeeze the board for as long as they
            hold it.
        {arm}.position_commanded: (7,) q_cmd [rad] (interpolated between ticks, see
            below).
        {arm}.velocity_commanded: (7,) the last tick's qdot [rad/s].
        qp_status: (3,) [last tick solved (1) or held (0), number of failed ticks, the
            objective of the last solved tick (0 before the first)].

    When an arm's weld switches on (its ``grasp_state`` entry rises), its q_cmd and last
    qdot are reset to its measured state at that tick and the next ones
    (:data:`RESEAT_TICKS` in all, while the weld settles) and the cooperative pose is
    latched anew: the
    weld holds the hand where it is, within millimetres of where the command left it, and
    a command that stayed there would press the two grippers against each other through
    the board with the arms' PID stiffness, far beyond a grasp's moment limits.

    Discrete state: q_cmd (14, the position at the next tick), the last qdot (14), the
    status (3), whether q_cmd was set (1), the latched relative TCP pose of the
    cooperative constraint (13: a flag and the 3 x 4 top of the pose), per arm whether it
    held at the last tick (0, else 1 plus the reseating ticks left) (2), the last tick's
    commanded acceleration (14) and the position command (14).

    Commands between ticks. With ``interpolate`` (default) ``position_commanded`` moves
    along the straight line from the last tick's q_cmd to the next one at the tick's qdot,
    updated every ``interpolation_period_s`` (2 ms; discrete state, so the station reads
    a cached value between updates): a staircase at the control period would lead the
    arms by up to a period and, two arms holding one board, squeeze it. With
    ``acceleration_lead_s2`` = 1 / kp of the station's inverse-dynamics arm controllers
    (tau = M(q) (kp e + kd de/dt) + C + g, which take no reference acceleration), it also
    leads by ``a / kp``, a the commanded acceleration of the tick (the change of qdot over
    the period), so that the controllers apply M(q) a instead of lagging by a / kp: in a
    two-arm carry the two arms' different lags would squeeze the board between them.

    Args:
        collision_model: the workcell (base poses, collision rows, obstacles).
        params: the QP's parameters; their ``dt`` is replaced by ``period_s``.
        period_s: control period [s].
        interpolate: interpolate ``position_commanded`` between ticks.
        interpolation_period_s: the update period of the interpolation [s].
        acceleration_lead_s2: (14,) or scalar, the lead per unit of commanded acceleration
            [s^2] (None: none).
    """

    def __init__(
        self,
        collision_model: WorkcellCollisionModel,
        params: QPParams | None = None,
        period_s: float = 0.01,
        interpolate: bool = True,
        acceleration_lead_s2=None,
        interpolation_period_s: float = 0.002,
    ):
        super().__init__()
        self._interpolate = bool(interpolate)
        if not 0.0 < interpolation_period_s <= period_s:
            raise ValueError("interpolation_period_s must be in (0, period_s]")
        self._interpolation_period_s = float(interpolation_period_s)
        self._lead = None
        if acceleration_lead_s2 is not None:
            lead = np.broadcast_to(np.asarray(acceleration_lead_s2, dtype=float), (2 * NUM_JOINTS,))
            if not (np.isfinite(lead).all() and (lead >= 0.0).all()):
                raise ValueError("acceleration_lead_s2 must be finite and >= 0")
            self._lead = lead.copy()
        if not period_s > 0:
            raise ValueError(f"period_s must be positive, got {period_s}")
        params = QPParams() if params is None else params
        if params.dt != period_s:
            params = replace(params, dt=float(period_s))
        self._qp = BimanualQP(params, collision_model)
        self._period_s = float(period_s)
        self._a_dt = np.tile(params.a_max, 2) * self._period_s
        self._failures: list[tuple[float, str]] = []

        self._state_ports, self._pose_ports, self._twist_ports, self._tube_ports = {}, {}, {}, {}
        for arm in ARMS:
            self._state_ports[arm] = self.DeclareVectorInputPort(f"{arm}.state", 2 * NUM_JOINTS)
            self._pose_ports[arm] = self.DeclareVectorInputPort(f"{arm}.pose_desired", 7)
            self._twist_ports[arm] = self.DeclareVectorInputPort(f"{arm}.twist_desired", 6)
            self._tube_ports[arm] = self.DeclareVectorInputPort(f"{arm}.tube", 2)
        self._posture_ports = {
            arm: self.DeclareVectorInputPort(f"{arm}.posture_desired", NUM_JOINTS) for arm in ARMS
        }
        self._posture_velocity_ports = {
            arm: self.DeclareVectorInputPort(f"{arm}.posture_velocity_desired", NUM_JOINTS)
            for arm in ARMS
        }
        self._grasp_port = self.DeclareVectorInputPort("grasp_state", 2)
        self._board_port = self.DeclareVectorInputPort("board_state", BOARD_STATE_SIZE)
        self._fingers_port = self.DeclareVectorInputPort("finger_openings", 2)
        self._relative_port = self.DeclareVectorInputPort("grasp_relative_pose", 7)

        self._q_index = self.DeclareDiscreteState(2 * NUM_JOINTS)
        self._qdot_index = self.DeclareDiscreteState(2 * NUM_JOINTS)
        self._status_index = self.DeclareDiscreteState(3)
        self._seeded_index = self.DeclareDiscreteState(1)
        self._latch_index = self.DeclareDiscreteState(13)
        self._held_index = self.DeclareDiscreteState(2)
        self._accel_index = self.DeclareDiscreteState(2 * NUM_JOINTS)
        self._position_index = self.DeclareDiscreteState(2 * NUM_JOINTS)
        # One periodic event: the tick every period_s, the interpolation in between.
        step = self._interpolation_period_s if self._interpolate else self._period_s
        self._substeps = max(1, round(self._period_s / step))
        if abs(self._substeps * step - self._period_s) > 1e-12 * self._period_s:
            raise ValueError("period_s must be a multiple of interpolation_period_s")
        self.DeclarePeriodicDiscreteUpdateEvent(step, 0.0, self._DoUpdate)
        self.DeclareInitializationDiscreteUpdateEvent(self._DoInitialize)

        for a, arm in enumerate(ARMS):
            cols = slice(NUM_JOINTS * a, NUM_JOINTS * (a + 1))
            self.DeclareVectorOutputPort(
                f"{arm}.position_commanded",
                NUM_JOINTS,
                lambda context, out, c=cols: out.SetFromVector(
                    context.get_discrete_state(self._position_index).value()[c]
                ),
                prerequisites_of_calc={self.discrete_state_ticket(self._position_index)},
            )
            self.DeclareVectorOutputPort(
                f"{arm}.velocity_commanded",
                NUM_JOINTS,
                lambda context, out, c=cols: out.SetFromVector(
                    context.get_discrete_state(self._qdot_index).value()[c]
                ),
                prerequisites_of_calc={self.discrete_state_ticket(self._qdot_index)},
            )
        self.DeclareVectorOutputPort(
            "qp_status",
            3,
            self._CalcStatus,
            prerequisites_of_calc={self.discrete_state_ticket(self._status_index)},
        )

    # Accessors --------------------------------------------------------------------------

    def Position(self, context: Context, t: float | None = None) -> np.ndarray:
        """The commanded positions (14,) at time t [s] (default: the context's) from the
        state of the last tick: q_cmd, or with ``interpolate`` the straight line into it
        from the last tick, plus the acceleration lead."""
        q = context.get_discrete_state(self._q_index).value()
        if not self._interpolate:
            out = q.copy()
        else:
            qdot = context.get_discrete_state(self._qdot_index).value()
            t = context.get_time() if t is None else t
            # The tick whose q_cmd this is: the first at or after t.
            t_next = (math.floor(t / self._period_s - 1e-9) + 1.0) * self._period_s
            out = q + qdot * (t - t_next)
        if self._lead is not None:
            out += self._lead * context.get_discrete_state(self._accel_index).value()
        return out

    def _DoUpdate(self, context: Context, state: DiscreteValues) -> EventStatus:
        phase = context.get_time() / self._period_s
        if abs(phase - round(phase)) < 1e-9:
            return self._DoTick(context, state)
        state.get_mutable_vector(self._position_index).SetFromVector(self.Position(context))
        return EventStatus.Succeeded()

    def qp(self) -> BimanualQP:
        return self._qp

    def period_s(self) -> float:
        return self._period_s

    def failures(self) -> list[tuple[float, str]]:
        """(t [s], reason) of every failed tick since the last initialisation."""
        return list(self._failures)

    def BrakingVelocities(self, qdot_prev: np.ndarray) -> np.ndarray:
        """The joint velocities (14,) [rad/s] of a failed tick: ``alpha qdot_prev`` with the
        smallest alpha in [0, 1] that changes no joint's velocity by more than its
        acceleration limit allows in one period (``QPParams.a_max``). One factor for all
        joints keeps the direction of motion, and so the two TCPs' relative motion while
        both arms hold the board; stopping dead in one tick would ask the arms' PID for
        torques (and the board for loads) far beyond the limits."""
        qdot_prev = np.asarray(qdot_prev, dtype=float)
        speed = np.abs(qdot_prev)
        if not np.isfinite(speed).all():
            return np.zeros(2 * NUM_JOINTS)
        moving = speed > 0.0
        if not moving.any():
            return np.zeros(2 * NUM_JOINTS)
        alpha = max(0.0, 1.0 - float(np.min(self._a_dt[moving] / speed[moving])))
        return alpha * qdot_prev

    def SetInitialPositions(self, context: Context, q_left, q_right) -> None:
        """Sets q_cmd in this system's context (the initialisation then keeps it) and the
        last qdot to zero."""
        q = np.concatenate((np.asarray(q_left, float), np.asarray(q_right, float)))
        if q.shape != (2 * NUM_JOINTS,) or not np.isfinite(q).all():
            raise ValueError("q_left and q_right must be 7 finite joint positions each")
        context.get_mutable_discrete_state(self._q_index).SetFromVector(q)
        context.get_mutable_discrete_state(self._qdot_index).SetZero()
        context.get_mutable_discrete_state(self._accel_index).SetZero()
        context.get_mutable_discrete_state(self._position_index).SetFromVector(q)
        context.get_mutable_discrete_state(self._seeded_index).SetAtIndex(0, 1.0)

    # Events -----------------------------------------------------------------------------

    def _DoInitialize(self, context: Context, state: DiscreteValues) -> EventStatus:
        self._failures.clear()
        self._qp.reset()
        state.get_mutable_vector(self._latch_index).SetZero()
        state.get_mutable_vector(self._status_index).SetZero()
        held = self._grasp_port.Eval(context) if self._grasp_port.HasValue(context) else 0.0
        state.get_mutable_vector(self._held_index).SetFromVector(
            (np.asarray(held) > 0.5) * np.ones(2)
        )
        if context.get_discrete_state(self._seeded_index).GetAtIndex(0) < 0.5:
            q = np.concatenate([self._state_ports[a].Eval(context)[:NUM_JOINTS] for a in ARMS])
            state.get_mutable_vector(self._q_index).SetFromVector(q)
            state.get_mutable_vector(self._qdot_index).SetZero()
            state.get_mutable_vector(self._accel_index).SetZero()
            state.get_mutable_vector(self._seeded_index).SetAtIndex(0, 1.0)
        state.get_mutable_vector(self._position_index).SetFromVector(
            state.get_vector(self._q_index).value()
        )
        return EventStatus.Succeeded()

    def _DoTick(self, context: Context, state: DiscreteValues) -> EventStatus:
        t = context.get_time()
        q = context.get_discrete_state(self._q_index).CopyToVector()
        qdot_prev = context.get_discrete_state(self._qdot_index).CopyToVector()
        status = context.get_discrete_state(self._status_index).CopyToVector()
        latch = context.get_discrete_state(self._latch_index).CopyToVector()
        X_des, V_des, tube = {}, {}, {}
        reason = ""
        for arm in ARMS:
            X_des[arm] = pose_from_vector(self._pose_ports[arm].Eval(context))
            if X_des[arm] is None:
                reason = f"{arm}.pose_desired is not a pose"
            V_des[arm] = self._twist_ports[arm].Eval(context)
            tube[arm] = self._tube_ports[arm].Eval(context)
        grasp = self._grasp_port.Eval(context)
        held = tuple(arm for arm, g in zip(ARMS, grasp, strict=True) if g > 0.5)
        # held: per arm, 0 free, else 1 + the ticks left to reseat the command.
        held_state = context.get_discrete_state(self._held_index).CopyToVector()
        for a, arm in enumerate(ARMS):
            if grasp[a] <= 0.5:
                held_state[a] = 0.0
                continue
            if held_state[a] < 0.5:  # the weld has just switched on
                held_state[a] = 1.0 + RESEAT_TICKS
            if held_state[a] > 1.5:
                cols = slice(NUM_JOINTS * a, NUM_JOINTS * (a + 1))
                x = self._state_ports[arm].Eval(context)
                q[cols] = x[:NUM_JOINTS]
                qdot_prev[cols] = x[NUM_JOINTS:]
                latch[:] = 0.0
                held_state[a] -= 1.0
        board = self._board_port.Eval(context)
        X_WB = pose_from_vector(np.concatenate((board[4:7], board[:4])))
        if X_WB is None:
            reason = reason or "board_state holds no pose"
        if reason:
            result = None
        else:
            X_LR = None
            if latch[0] > 0.5:
                X_LR = np.eye(4)
                X_LR[:3] = latch[1:].reshape(3, 4)
            if len(held) == 2 and self._relative_port.HasValue(context):
                X_grasps = pose_from_vector(self._relative_port.Eval(context))
                if X_grasps is not None:
                    X_LR = X_grasps
            self._qp.X_TcpLTcpR = X_LR
            fingers = None
            if self._fingers_port.HasValue(context):
                w = self._fingers_port.Eval(context)
                fingers = (float(w[0]), float(w[1]))
            posture = {
                arm: port.Eval(context) if port.HasValue(context) else None
                for arm, port in self._posture_ports.items()
            }
            posture_velocity = {
                arm: port.Eval(context) if port.HasValue(context) else None
                for arm, port in self._posture_velocity_ports.items()
            }
            result = self._qp.solve(
                q[:NUM_JOINTS],
                q[NUM_JOINTS:],
                qdot_prev,
                X_des,
                V_des,
                tube,
                held,
                X_WB,
                finger_openings=fingers,
                q_posture=posture,
                qdot_posture=posture_velocity,
            )
            reason = result.reason
        if result is not None and result.ok:
            qdot = result.qdot
            q = q + qdot * self._period_s
            status[:] = (1.0, status[1], result.objective)
            X_LR = self._qp.X_TcpLTcpR
            latch[:] = 0.0
            if X_LR is not None:
                latch[0] = 1.0
                latch[1:] = X_LR[:3].reshape(-1)
        else:
            qdot = self.BrakingVelocities(qdot_prev)
            q = q + qdot * self._period_s
            status[0] = 0.0
            status[1] += 1.0
            self._failures.append((t, reason))
        state.get_mutable_vector(self._q_index).SetFromVector(q)
        state.get_mutable_vector(self._qdot_index).SetFromVector(qdot)
        state.get_mutable_vector(self._status_index).SetFromVector(status)
        state.get_mutable_vector(self._latch_index).SetFromVector(latch)
        state.get_mutable_vector(self._held_index).SetFromVector(held_state)
        state.get_mutable_vector(self._accel_index).SetFromVector(
            (qdot - qdot_prev) / self._period_s
        )
        # The command at this instant, from the new state (the interpolation event, if
        # any, ran on the old one; both give q at the tick).
        position = q.copy() if not self._interpolate else q - qdot * self._period_s
        if self._lead is not None:
            position += self._lead * (qdot - qdot_prev) / self._period_s
        state.get_mutable_vector(self._position_index).SetFromVector(position)
        return EventStatus.Succeeded()

    # Outputs ----------------------------------------------------------------------------

    def _CalcStatus(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(context.get_discrete_state(self._status_index).value())
