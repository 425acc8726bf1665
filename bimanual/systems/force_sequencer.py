"""The task's force operations as spatial forces on the simulated board."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.common.value import AbstractValue
from pydrake.math import RotationMatrix
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.multibody.tree import BodyIndex
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from ..core.tasks import Task, schedule_lookup, validate_schedule

BOARD_STATE_SIZE = 13  # [quaternion wxyz, p_WB, w_WB, v_WB] of a free body


class ForceSequencer(LeafSystem):
    """Applies the task's operations to the board, one at a time, in their time windows.

    .. pydrake_system::

        name: ForceSequencer
        input_ports:
        - board_state
        output_ports:
        - applied_spatial_force
        - active_operation

    Operation h (``task.operations[h]``) acts during its window [start_h, end_h) of
    ``schedule``. Its force and torque are fixed in the board frame B, so they turn with
    the board: at time t, with R_WB from ``board_state``,

        F_Bq_W(t) = s_h(t) [R_WB torque_B; R_WB force_B]   at p_BoBq_B = point_B,

    where s_h(t) = min(1, (t - start_h) / ramp_s, (end_h - t) / ramp_s) ramps the force
    linearly in over the first ``ramp_s`` of the window and out over the last ``ramp_s``
    (s = 1 throughout when ramp_s = 0), so the plant sees no impulse. The board body's
    frame must be the task's board frame B (origin at the COM: the board of
    :func:`bimanual.station.AddBoard` is).

    Ports:
        board_state: (13,) vector, the board's free-body state as from
            ``plant.get_state_output_port(board_instance)`` or the station's
            ``board.state``: [quaternion (w, x, y, z) of R_WB, p_WB [m], w_WB [rad/s],
            v_WB [m/s]]. Only the quaternion is used (normalised first).
        applied_spatial_force: abstract ``list[ExternallyAppliedSpatialForce]`` for
            ``plant.get_applied_spatial_force_input_port()``: one entry on the board body
            during an operation's window, empty between and after windows.
        active_operation: (1,) vector, the index h of the active operation, -1 when none.

    The system has no state: both outputs are functions of time (and applied_spatial_force
    of ``board_state`` too), so they are exact at whatever times the plant samples them.
    """

    def __init__(
        self,
        task: Task,
        board_body_index: BodyIndex,
        schedule: Sequence[Sequence[float]],
        ramp_s: float = 0.1,
    ):
        """
        Args:
            task: the operations.
            board_body_index: the board body's index in the MultibodyPlant.
            schedule: one (start_s, end_s) window per operation [s]: sorted, non
                overlapping, 0 <= start < end (see
                :func:`bimanual.core.tasks.validate_schedule`;
                :func:`bimanual.core.tasks.sequential_schedule` gives back-to-back
                windows of the operations' durations).
            ramp_s: ramp-in and ramp-out time of each window [s]; both ramps must fit in
                every window (2 ramp_s <= end - start).

        Raises:
            ScheduleError: the schedule breaks one of the rules above.
        """
        super().__init__()
        if not isinstance(task, Task):
            raise TypeError(f"task must be a bimanual.core.tasks.Task, got {type(task).__name__}")
        self._task = task
        self._schedule = validate_schedule(schedule, len(task.operations), ramp_s)
        self._ramp_s = float(ramp_s)
        self._board_body_index = BodyIndex(int(board_body_index))
        if not self._board_body_index.is_valid():
            raise ValueError("board_body_index is not a valid BodyIndex")

        self._board_state_port = self.DeclareVectorInputPort(
            name="board_state", size=BOARD_STATE_SIZE
        )
        self._applied_spatial_force_port = self.DeclareAbstractOutputPort(
            name="applied_spatial_force",
            alloc=lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]),
            calc=self.CalcAppliedSpatialForce,
            prerequisites_of_calc={self.time_ticket(), self._board_state_port.ticket()},
        )
        self._active_operation_port = self.DeclareVectorOutputPort(
            name="active_operation",
            size=1,
            calc=self.CalcActiveOperation,
            prerequisites_of_calc={self.time_ticket()},
        )

    # Accessors --------------------------------------------------------------------------

    def task(self) -> Task:
        return self._task

    def schedule(self) -> np.ndarray:
        """(n, 2) read-only array of the windows [start_s, end_s] [s]."""
        return self._schedule

    def ramp_s(self) -> float:
        return self._ramp_s

    def get_board_state_input_port(self):
        return self._board_state_port

    def get_applied_spatial_force_output_port(self):
        return self._applied_spatial_force_port

    def get_active_operation_output_port(self):
        return self._active_operation_port

    def ActiveOperation(self, t: float) -> tuple[int, float]:
        """(h, s): the operation active at time t [s] (-1: none) and its ramp factor."""
        return schedule_lookup(self._schedule, float(t), self._ramp_s)

    # Outputs ----------------------------------------------------------------------------

    def CalcAppliedSpatialForce(self, context: Context, output: AbstractValue) -> None:
        h, scale = self.ActiveOperation(context.get_time())
        if h < 0:
            output.set_value([])
            return
        op = self._task.operations[h]
        q = np.asarray(self._board_state_port.Eval(context)[:4], dtype=float)
        norm = np.linalg.norm(q)
        if not np.isfinite(norm) or norm < 1e-12:
            raise RuntimeError(f"ForceSequencer: board_state holds no rotation (quaternion {q})")
        R_WB = RotationMatrix(Quaternion(q / norm)).matrix()
        force = ExternallyAppliedSpatialForce()
        force.body_index = self._board_body_index
        force.p_BoBq_B = np.array(op.point_B)
        force.F_Bq_W = SpatialForce(tau=scale * (R_WB @ op.torque_B), f=scale * (R_WB @ op.force_B))
        output.set_value([force])

    def CalcActiveOperation(self, context: Context, output: BasicVector) -> None:
        h, _ = self.ActiveOperation(context.get_time())
        output.SetAtIndex(0, float(h))
