"""Feed-forward joint torques that make each arm apply its hold wrench to the board.

.. pydrake_system::

    name: HoldFeedforward
    input_ports:
    - left.state
    - right.state
    - left.hold_wrench
    - right.hold_wrench
    output_ports:
    - left.feedforward_torque
    - right.feedforward_torque

An arm whose gripper applies the wrench w_G = [m; f] to the board (in its grasp frame G
about the TCP; :class:`~bimanual.systems.grasp_planner.GraspPlanner`'s ``hold_wrench``,
the plan's certificates) needs the joint torques

    tau = J(q)^T [R_BaseG m; R_BaseG f],

J the TCP Jacobian in the arm's base (rows [angular; linear],
:func:`bimanual.core.kinematics.pose_and_jacobian`) and R_BaseG the TCP's rotation at the
measured q (the grasp frame is the TCP while the arm holds). The arm's own gravity is the
station controller's job. The sign is that of :func:`bimanual.hold.HoldFeedforwardTorques`:
the board pushes back with -w, and tau = J^T w balances it.

The torques are discrete state, recomputed every ``period_s`` (and at initialisation)
from the inputs: the station reads a cached value between updates.

Ports:
    left.state, right.state: (14,) [q (7) [rad], v (7) [rad/s]] (station
        ``{arm}.state_estimated``).
    left.hold_wrench, right.hold_wrench: (6,) w_G [N m, N].
    left.feedforward_torque, right.feedforward_torque: (7,) [N m] (station
        ``{arm}.feedforward_torque``).
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import Context, DiscreteValues, EventStatus, LeafSystem

from ..core import _kernels, kinematics, panda
from ..core.plan import ARMS

NQ = 7

# The chain's constants for the compiled kernel (_kernels.hold_torques).
DH_TABLE = np.vstack(
    [
        np.column_stack([np.cos(panda.DH_ALPHA), np.sin(panda.DH_ALPHA), panda.DH_A, panda.DH_D]),
        [np.cos(panda.HAND_YAW), np.sin(panda.HAND_YAW), panda.D_FLANGE, panda.D_HAND_TCP],
    ]
)


class HoldFeedforward(LeafSystem):
    """J^T w feed-forward for both arms (module docstring).

    Args:
        period_s: update period [s].
        compiled: the compiled kernel (:func:`bimanual.core._kernels.hold_torques`,
            about 100x faster than the numpy forward kinematics and Jacobian for two
            arms) or numpy; None: compiled where numba is installed.
    """

    def __init__(self, period_s: float = 0.01, compiled: bool | None = None):
        super().__init__()
        self._compiled = _kernels.AVAILABLE if compiled is None else bool(compiled)
        if not period_s > 0.0:
            raise ValueError(f"period_s must be positive, got {period_s}")
        self._period_s = float(period_s)
        self._state_ports = {
            arm: self.DeclareVectorInputPort(f"{arm}.state", 2 * NQ) for arm in ARMS
        }
        self._wrench_ports = {
            arm: self.DeclareVectorInputPort(f"{arm}.hold_wrench", 6) for arm in ARMS
        }
        self._tau = self.DeclareDiscreteState(2 * NQ)
        for i, arm in enumerate(ARMS):
            self.DeclareVectorOutputPort(
                f"{arm}.feedforward_torque",
                NQ,
                lambda context, output, i=i: output.SetFromVector(
                    context.get_discrete_state(self._tau).value()[i * NQ : (i + 1) * NQ]
                ),
                prerequisites_of_calc={self.discrete_state_ticket(self._tau)},
            )
        self.DeclarePeriodicDiscreteUpdateEvent(self._period_s, 0.0, self._Update)
        self.DeclareInitializationDiscreteUpdateEvent(self._Update)

    def period_s(self) -> float:
        return self._period_s

    def CalcTorques(self, context: Context) -> np.ndarray:
        """[tau_left, tau_right] (14,) [N m] from the inputs."""
        w = np.array([self._wrench_ports[arm].Eval(context) for arm in ARMS])
        out = np.zeros((len(ARMS), NQ))
        active = np.flatnonzero(np.any(w != 0.0, axis=1))
        if len(active):
            q = np.array([self._state_ports[ARMS[i]].Eval(context)[:NQ] for i in active])
            if self._compiled:  # the same arithmetic without numpy's per-call cost
                tau = np.empty((len(active), NQ))
                _kernels.hold_torques(q, np.ascontiguousarray(w[active]), DH_TABLE, tau)
                out[active] = tau
                return out.reshape(-1)
            X, J = kinematics.pose_and_jacobian(q)  # one batched call for the holding arms
            R = X[:, :3, :3]
            w_Base = np.hstack(
                [
                    np.einsum("aij,aj->ai", R, w[active, :3]),
                    np.einsum("aij,aj->ai", R, w[active, 3:]),
                ]
            )
            out[active] = np.einsum("aji,aj->ai", J, w_Base)
        return out.reshape(-1)

    def _Update(self, context: Context, discrete_state: DiscreteValues) -> EventStatus:
        discrete_state.get_mutable_vector(self._tau).SetFromVector(self.CalcTorques(context))
        return EventStatus.Succeeded()
