"""A plan's timeline, and the GraspPlanner that plays its grasps, fingers and hold wrenches.

Timeline
--------
:class:`PlanTimeline` turns a :class:`~bimanual.core.plan.Plan` into times. The segments
run back to back from t = 0 in plan order; segment k lasts

- ``operate``: the sum of its operations' durations (``Operation.duration_s`` of the
  task). Its operations run back to back from the segment's start: these windows are the
  :class:`~bimanual.systems.force_sequencer.ForceSequencer`'s schedule, each ramped in
  and out over ``force_ramp_s``;
- ``carry`` and ``reach``: the motion, the longest of the plan's estimate ``duration_s``,
  ``min_motion_s`` and the time the path needs to keep its TCPs within
  ``max_tcp_speed_m_s`` and ``max_tcp_rate_rad_s`` and its joints within
  ``max_joint_speed_scale`` of their velocity limits (found from the paths themselves:
  :func:`bimanual.systems.promp_source.MakeProMPTrajectorySource`; at most
  ``max_motion_s``), then ``settle_s`` at rest at the segment's configuration. A segment
  with a joint ``path`` (:mod:`bimanual.core.plan`) moves for exactly the path's duration
  (:func:`path_duration_s`: its timing is the plan's, not shortened to the estimate nor
  stretched to ``min_motion_s`` or the limits), then rests ``settle_s``;
- ``release``: ``load_transfer_s`` during which the weld still holds and the hold
  wrenches move the board's weight onto the arm that keeps it, then the weld switches
  off and the fingers open for ``max(duration_s, gripper_s)``;
- ``grasp``: the fingers close for ``max(duration_s, grasp_s)``, the hand resting at its
  grasp meanwhile; the weld switches on at the segment's end.

So the welds change only at segment boundaries and at the end of a release's load
transfer: :attr:`PlanTimeline.weld_events`, which the simulation loop applies between
``AdvanceTo`` calls (``BimanualStation.SetGraspActive``; Drake cannot switch a weld from
a port). The simulation ends with the last segment; the execution time is the end of
the last operation's window.

Hold wrenches
-------------
Per arm, the wrench w_G = [m; f] (in its grasp frame G about the TCP) that the gripper
should apply to the board: the plan's certificates (``Certificate.w_G``, the wrench the
gripper applies to the board; :mod:`bimanual.core.stability`). A configuration's
*gravity wrenches* are its gravity-alone certificate, else those of the previous
segment when it holds the board with the same grasps at the same pose (an ``operate``
segment carries only its operations' certificates), else the least-norm equilibrium
split (:func:`bimanual.core.statics.min_norm_hold_wrenches`, as
:func:`bimanual.hold.HoldFeedforwardTorques`). Over segment k the nominal wrench is

- ``carry``: with the wrenches along its path (``carry_wrenches``, from
  :func:`bimanual.systems.promp_source.carry_hold_wrenches`: at each sample of the board's
  path the split that balances its weight there, :func:`box_weighted_hold_wrenches`),
  plus the self-equilibrated differences to the previous configuration's gravity
  wrenches and to this one's, blended out and in with the minimum-jerk profile of the
  motion's time: in equilibrium at every pose and equal to the certificates at both
  ends (the blend of the two ends' wrenches alone does not balance a board that turns
  between them: its weight loads the grasps in other directions). Without them, the
  minimum-jerk blend of the two ends' gravity wrenches;
- ``grasp``: unchanged from the previous segment (the arm holds only from the end);
- ``release``: this configuration's (the released arm's is zero);
- ``operate``: ``(1 - s) w_gravity + s w_h`` while operation h acts with ramp factor s
  (the ForceSequencer's), w_h its certificate (or the least-norm split of gravity plus
  the operation's wrench when the plan has none), so the wrenches always balance the
  board's weight plus the force applied at that instant;
- ``reach``: this configuration's.

When a segment's nominal wrench at its start differs from the previous segment's at its
end, the difference is blended out with a minimum-jerk profile over the first
``load_transfer_s`` (at most half the segment), so the feed-forward never steps.
:class:`~bimanual.systems.hold_feedforward.HoldFeedforward` turns the wrenches into joint
torques J^T w.

.. pydrake_system::

    name: GraspPlanner
    output_ports:
    - grasp_state
    - segment
    - left.gripper_opening
    - right.gripper_opening
    - left.hold_wrench
    - right.hold_wrench
    - finger_openings
    - grasp_relative_pose

Ports:
    grasp_state: (2,) [left holds, right holds], 1 while the arm's weld is on, else 0.
    segment: (1,) index of the active segment (the last one after the plan ends).
    left.gripper_opening, right.gripper_opening: (1,) commanded finger opening [m]: the
        board's thickness while the arm holds and from the start of its grasp segment,
        open (0.08 m) while it is free, from the weld switching off in its release. Held
        in discrete state, sampled every ``period_s`` (the other outputs are exact at any
        time).
    left.hold_wrench, right.hold_wrench: (6,) w_G [N m, N] (zero when the arm is free).
    finger_openings: (2,) [left, right] the finger openings the controller's collision
        model should assume [m]: the board's thickness while the arm's weld is on, open
        (0.08 m) otherwise. A hand that is letting go or taking a grasp straddles the
        board's edge by design; with its fingers taken as open it clears the board
        (instead of penetrating it, which no joint velocity can undo in one tick).
    grasp_relative_pose: (7,) [p (3) [m], quaternion wxyz (4)] of the right grasp in the
        left one, ``X_BG_left^-1 X_BG_right``, while both arms' welds are on (the pose the
        welds hold the two TCPs in); zeros otherwise.
"""

from __future__ import annotations

import bisect
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.framework import (
    BasicVector,
    Context,
    DiscreteValues,
    EventStatus,
    LeafSystem,
)
from scipy.spatial.transform import Rotation

from ..core import panda, statics
from ..core.demonstrations import minimum_jerk
from ..core.plan import ARMS, Configuration, Plan, PlanError, Segment
from ..core.tasks import Task, schedule_lookup

OPEN_OPENING_M = 2.0 * panda.FINGER_TRAVEL
"""Finger opening of a free hand [m]."""


@dataclass(frozen=True)
class TimelineOptions:
    """Durations the timeline adds to the plan's (module docstring).

    Attributes:
        min_motion_s: shortest carry or reach motion [s].
        max_tcp_speed_m_s: largest TCP speed along a carry or reach path [m/s].
        max_tcp_rate_rad_s: largest TCP angular speed along a carry or reach path [rad/s].
        max_joint_speed_scale: largest joint speed along a carry or reach, as a fraction
            of the Panda's joint velocity limits (estimated by differential IK along the
            paths from the plan's joint positions,
            :func:`bimanual.systems.promp_source.joint_speed_ratio`); the QP may use half
            of the limits (``QPParams.velocity_scale``), the rest is its margin to
            correct errors.
        max_motion_s: longest carry or reach motion [s]: a path whose speeds would need
            more gets this (and a warning, :meth:`bimanual.systems.promp_source.
            ProMPTrajectorySource.warnings`).
        settle_s: rest at the end of a carry or reach [s].
        gripper_s: shortest finger opening of a release [s].
        grasp_s: shortest grasp: the fingers close and the hand settles onto its grasp
            pose before the weld switches on [s]. The QP draws the hand in with its
            attraction (``QPParams.k_att``, 2/s), so 0.5 s after the approach the hand
            was still 0.3-0.4 mm short, and the weld's snap loaded the gripper that
            held the board alone up to 0.19 of its wrench box more for about 0.1 s
            (combined 3: 1.096; drilling 3: 1.073). With 1.5 s the welds switch on
            0.11-0.22 mm from the grasp and both runs succeed (0.939, 0.954; 1.0 s:
            drilling 3 at 0.986); README, "Executable plans".
        load_transfer_s: load transfer before a release, and longest blend of the hold
            wrenches at a segment's start [s].
        force_ramp_s: ramp-in and ramp-out of each operation's force [s].
    """

    min_motion_s: float = 1.0
    max_tcp_speed_m_s: float = 0.3
    max_tcp_rate_rad_s: float = 1.0
    max_joint_speed_scale: float = 0.35
    max_motion_s: float = 30.0
    settle_s: float = 0.3
    gripper_s: float = 0.5
    grasp_s: float = 1.5
    load_transfer_s: float = 0.3
    force_ramp_s: float = 0.1

    def __post_init__(self) -> None:
        for name in ("min_motion_s", "settle_s", "gripper_s", "grasp_s", "load_transfer_s",
                     "force_ramp_s"):  # fmt: skip
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f"TimelineOptions.{name} must be >= 0, got {value}")
        positive = ("min_motion_s", "gripper_s", "grasp_s", "max_tcp_speed_m_s",
                    "max_tcp_rate_rad_s")  # fmt: skip
        for name in (*positive, "max_joint_speed_scale", "max_motion_s"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"TimelineOptions.{name} must be positive")


@dataclass(frozen=True)
class SegmentTiming:
    """When segment ``index`` of the plan runs.

    Attributes:
        index: the segment's index in ``plan.segments``.
        kind: its kind.
        start_s, end_s: its window [s].
        motion_s: length of the motion (carry, reach) from the start [s]; 0 otherwise.
        weld_off_s: a release's weld-off time [s] (start + load transfer), else None.
        arm: the arm that releases, reaches or grasps ("left"/"right"), else None.
        operations: the task's indices of the operations it performs.
        operation_windows: (n, 2) their windows [s].
    """

    index: int
    kind: str
    start_s: float
    end_s: float
    motion_s: float = 0.0
    weld_off_s: float | None = None
    arm: str | None = None
    operations: tuple[int, ...] = ()
    operation_windows: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s


def path_duration_s(seg: Segment) -> float | None:
    """The duration [s] of a segment's joint path, its last time minus its first (None:
    the segment has none)."""
    if seg.path is None:
        return None
    t = np.asarray(seg.path["t"], dtype=float)
    return float(t[-1] - t[0])


def _changed_arm(prev: Configuration, seg: Segment, k: int) -> str | None:
    """The arm whose grasp a release or grasp segment changes (checked), else None."""
    changed = [a for a in ARMS if prev.grasp_ids()[ARMS.index(a)] != seg.grasp_ids()[ARMS.index(a)]]
    if seg.kind in ("release", "grasp"):
        want_before = seg.kind == "release"
        ok = [a for a in changed if (prev.grasp[a] is not None) == want_before]
        ok = [a for a in ok if (seg.grasp[a] is None) == want_before]
        if len(changed) != 1 or len(ok) != 1:
            raise PlanError(
                f"segment {k} ({seg.kind}): exactly one arm must "
                f"{'let go of' if want_before else 'take'} the board, got grasps "
                f"{prev.grasp_ids()} -> {seg.grasp_ids()}"
            )
        return ok[0]
    if changed:
        raise PlanError(
            f"segment {k} ({seg.kind}): grasps change {prev.grasp_ids()} -> "
            f"{seg.grasp_ids()}; only release and grasp segments may change them"
        )
    if seg.kind == "reach":
        free = [a for a in ARMS if seg.grasp[a] is None]
        moved = [a for a in free if not np.allclose(prev.q[a], seg.q[a], atol=1e-9)]
        if not free:
            raise PlanError(f"segment {k} (reach): no arm is free to reach")
        return (moved or free)[0]
    return None


class PlanTimeline:
    """Segment and operation windows and weld events of a plan (module docstring).

    Args:
        plan: the plan.
        options: the durations added.
        motion_s: per carry or reach segment index, a lower bound of its motion time [s]
            (the time its path needs at the speed limits).

    Attributes:
        plan: the plan.
        options: the durations added.
        segments: one :class:`SegmentTiming` per plan segment.
        operations: task indices of the operations the plan performs, in order.
        operation_windows: (n, 2) their windows [s] (the ForceSequencer's schedule).
        weld_events: (t [s], arm, grasp id, on) in time order, from t > 0.
        gripper_events: (t [s], arm, at the board) in time order: a gripper is at the
            board (its collisions with the board filtered, the weld being the grasp) from
            the start of its ``grasp`` segment to the end of its ``release`` segment;
            ``gripper_at_board`` gives the state at t = 0.
        gripper_at_board: per plan arm, whether its gripper is at the board at t = 0.
        end_s: the end of the last segment [s].
        execution_end_s: the end of the last operation's window [s] (nan: none).
    """

    def __init__(
        self,
        plan: Plan,
        options: TimelineOptions | None = None,
        motion_s: Mapping[int, float] | None = None,
    ):
        motion_s = dict(motion_s or {})
        self.plan = plan
        self.options = options = options or TimelineOptions()
        task = plan.task
        if not plan.segments:
            raise PlanError("the plan has no segments")
        t = 0.0
        segments: list[SegmentTiming] = []
        operations: list[int] = []
        windows: list[tuple[float, float]] = []
        events: list[tuple[float, str, str, bool]] = []
        gripper_events: list[tuple[float, str, bool]] = []
        prev: Configuration = plan.initial
        for k, seg in enumerate(plan.segments):
            arm = _changed_arm(prev, seg, k)
            start = t
            motion = 0.0
            weld_off = None
            ops: list[int] = []
            op_windows: list[tuple[float, float]] = []
            if seg.kind == "operate":
                if not seg.operations:
                    raise PlanError(f"segment {k} (operate) lists no operations")
                if not seg.holding():
                    raise PlanError(f"segment {k} (operate): no arm holds the board")
                for op_id in seg.operations:
                    try:
                        h = task.index(op_id)
                    except KeyError:
                        raise PlanError(
                            f"segment {k}: operation {op_id!r} is not in the task"
                        ) from None
                    if operations and h <= operations[-1]:
                        raise PlanError(
                            f"segment {k}: operation {op_id!r} is out of the task's order"
                        )
                    d = task.operations[h].duration_s
                    if d < 2.0 * options.force_ramp_s:
                        raise PlanError(
                            f"operation {op_id!r}: {d} s is too short for the force ramps "
                            f"of {options.force_ramp_s} s"
                        )
                    op_windows.append((t, t + d))
                    ops.append(h)
                    operations.append(h)
                    t += d
                windows.extend(op_windows)
            elif seg.kind in ("carry", "reach") and seg.path is not None:
                motion = path_duration_s(seg)  # the plan's own timing, as it is
                t += motion + options.settle_s
            elif seg.kind in ("carry", "reach"):
                motion = max(float(seg.duration_s), options.min_motion_s, motion_s.get(k, 0.0))
                t += motion + options.settle_s
            elif seg.kind == "release":
                weld_off = t + options.load_transfer_s
                t = weld_off + max(float(seg.duration_s), options.gripper_s)
                events.append((weld_off, arm, prev.grasp[arm].id, False))
                gripper_events.append((t, arm, False))
            elif seg.kind == "grasp":
                gripper_events.append((t, arm, True))
                t += max(float(seg.duration_s), options.grasp_s)
                events.append((t, arm, seg.grasp[arm].id, True))
            if seg.kind != "operate" and seg.operations:
                raise PlanError(f"segment {k} ({seg.kind}) lists operations")
            segments.append(
                SegmentTiming(
                    index=k,
                    kind=seg.kind,
                    start_s=start,
                    end_s=t,
                    motion_s=motion,
                    weld_off_s=weld_off,
                    arm=arm,
                    operations=tuple(ops),
                    operation_windows=np.array(op_windows, dtype=float).reshape(-1, 2),
                )
            )
            prev = seg
        self.segments = tuple(segments)
        self._starts = [s.start_s for s in segments]
        self.operations = tuple(operations)
        self.operation_windows = np.array(windows, dtype=float).reshape(-1, 2)
        self.weld_events = tuple(events)
        self.gripper_events = tuple(gripper_events)
        self.gripper_at_board = {a: plan.initial.grasp[a] is not None for a in ARMS}
        # The welds after each event, for welds_at.
        on = {a: (None if g is None else g.id) for a, g in plan.initial.grasp.items()}
        self._weld_times = [e[0] for e in events]
        self._weld_states = [dict(on)]
        for _, arm, grasp_id, active in events:
            on[arm] = grasp_id if active else None
            self._weld_states.append(dict(on))
        self.end_s = t
        self.execution_end_s = (
            float(self.operation_windows[-1, 1]) if len(self.operation_windows) else float("nan")
        )

    def segment_at(self, t: float) -> int:
        """Index of the segment active at time t [s] (the last one after the end)."""
        return max(0, min(bisect.bisect_right(self._starts, float(t)) - 1, len(self._starts) - 1))

    def performed_task(self) -> Task | None:
        """The task restricted to the operations the plan performs (None: none)."""
        if not self.operations:
            return None
        task = self.plan.task
        ops = tuple(task.operations[h] for h in self.operations)
        return Task(task.board, task.seed, ops, dict(task.metadata))

    def welds_at(self, t: float) -> dict[str, str | None]:
        """Per plan arm, the grasp whose weld is on at time t [s] (None: none)."""
        return dict(self._weld_states[bisect.bisect_right(self._weld_times, float(t))])

    def configuration_before(self, k: int) -> Configuration:
        """The configuration at the start of segment k."""
        return self.plan.initial if k == 0 else self.plan.segments[k - 1]


# Hold wrenches -------------------------------------------------------------------------


def least_norm_hold_wrenches(
    config: Configuration, board_mass_kg: float, operation_wrench_W: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """Per holding arm, the least-norm equilibrium wrench w_G [N m, N] in its grasp frame
    (:func:`bimanual.core.statics.min_norm_hold_wrenches`) against gravity plus an
    operation's wrench about the COM in the world (None: gravity alone)."""
    arms = config.holding()
    if not arms:
        return {}
    p_com = config.X_WB[:3, 3]
    X_WG = {a: config.X_WB @ config.grasp[a].X_BG for a in arms}
    w_ext = statics.gravity_wrench(board_mass_kg)
    if operation_wrench_W is not None:
        w_ext = w_ext + np.asarray(operation_wrench_W, dtype=float)
    w_W = statics.min_norm_hold_wrenches(p_com, np.array([X_WG[a][:3, 3] for a in arms]), w_ext)
    out = {}
    for a, w in zip(arms, w_W, strict=True):
        R_GW = X_WG[a][:3, :3].T
        out[a] = np.r_[R_GW @ w[:3], R_GW @ w[3:]]
    return out


def box_weighted_hold_wrenches(
    X_WB: np.ndarray, X_BG: np.ndarray, board_mass_kg: float, scale: np.ndarray
) -> np.ndarray:
    """The grippers' wrenches w_G [N m, N] (each in its grasp frame, about its TCP) that
    hold the board against gravity at poses X_WB (n, 4, 4), with the smallest sum of
    squares of ``w / scale`` (``scale`` (6,), e.g. the wrench box's half-widths): unique
    and smooth in the pose (unlike the stability LP's min-max wrenches, which jump between
    equally good corners).

    Args:
        X_WB: (n, 4, 4) board poses.
        X_BG: (k, 4, 4) the grasps, k = 1 or 2.
        board_mass_kg: [kg].
        scale: (6,) [N m, N].

    Returns:
        (n, k, 6).
    """
    X_WB = np.asarray(X_WB, dtype=float).reshape(-1, 4, 4)
    X_BG = np.asarray(X_BG, dtype=float).reshape(-1, 4, 4)
    n, k = len(X_WB), len(X_BG)
    X_WG = np.einsum("nij,kjl->nkil", X_WB, X_BG)
    R = X_WG[..., :3, :3]  # (n, k, 3, 3)
    r = X_WG[..., :3, 3] - X_WB[:, None, :3, 3]  # grasp minus COM
    rx = np.zeros((n, k, 3, 3))
    rx[..., 0, 1], rx[..., 0, 2], rx[..., 1, 2] = -r[..., 2], r[..., 1], -r[..., 0]
    rx[..., 1, 0], rx[..., 2, 0], rx[..., 2, 1] = r[..., 2], -r[..., 1], r[..., 0]
    A = np.zeros((n, k, 6, 6))
    A[..., :3, :3] = R
    A[..., :3, 3:] = rx @ R
    A[..., 3:, 3:] = R
    M = (A * np.asarray(scale, dtype=float)).transpose(0, 2, 1, 3).reshape(n, 6, 6 * k)
    b = np.broadcast_to(-statics.gravity_wrench(board_mass_kg), (n, 6))
    y = np.linalg.solve(M @ M.transpose(0, 2, 1), b[..., None])
    z = (M.transpose(0, 2, 1) @ y)[..., 0]
    return z.reshape(n, k, 6) * np.asarray(scale, dtype=float)


def _certificate_wrenches(config: Configuration, operation: str | None) -> dict | None:
    """The holding arms' w_G of the certificate for ``operation`` (None: gravity)."""
    for cert in config.stability:
        if cert.operation == operation:
            if any(cert.w_G.get(a) is None for a in config.holding()):
                return None
            return {a: np.asarray(cert.w_G[a], dtype=float) for a in config.holding()}
    return None


def _full(w: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {a: np.asarray(w.get(a, np.zeros(6)), dtype=float) for a in ARMS}


def _same_hold(a: Configuration, b: Configuration) -> bool:
    return a.grasp_ids() == b.grasp_ids() and np.allclose(a.X_WB, b.X_WB, atol=1e-9)


class HoldWrenchSchedule:
    """The hold wrench of each arm over time (module docstring), evaluable at any t.

    Args:
        timeline: the plan's timeline.
        carry_wrenches: per carry segment, wrenches along its motion, (t (n,) [s] from the
            segment's start, w_G (n, 2, 6) per plan arm), interpolated linearly in time
            instead of the blend of the two ends' gravity wrenches (which do not balance
            the board's weight at the poses between them: a board that turns in a carry
            loads its grasps in other directions; :func:`bimanual.systems.promp_source.
            carry_hold_wrenches`).
    """

    def __init__(
        self,
        timeline: PlanTimeline,
        carry_wrenches: Mapping[int, tuple[np.ndarray, np.ndarray]] | None = None,
    ):
        self.timeline = timeline
        self._carry = {
            int(k): (np.asarray(t, dtype=float), np.asarray(w, dtype=float))
            for k, (t, w) in (carry_wrenches or {}).items()
        }
        plan = timeline.plan
        mass = plan.task.board.mass_kg
        load = timeline.options.load_transfer_s

        def gravity(config: Configuration, previous=None) -> dict[str, np.ndarray]:
            w = _certificate_wrenches(config, None)
            if w is None and previous is not None:
                prev_config, prev_w = previous
                if _same_hold(prev_config, config):
                    return dict(prev_w)
            if w is None:
                w = least_norm_hold_wrenches(config, mass)
            return _full(w)

        g_prev = gravity(plan.initial)
        end_prev = g_prev
        prev_config: Configuration = plan.initial
        self._start: list[dict] = []
        self._end: list[dict] = []
        self._offset: list[dict] = []  # previous end minus this start
        self._transfer: list[float] = []
        self._ops: list[list[dict]] = []
        for timing, seg in zip(timeline.segments, plan.segments, strict=True):
            g_here = gravity(seg, (prev_config, g_prev))
            if seg.kind == "carry" and timing.index in self._carry:
                # The path's wrenches plus the internal (self-equilibrated) differences to
                # the certified ends, blended: in equilibrium at every pose, and equal to
                # the previous configuration's wrenches at the start, this one's at the end.
                t_path, w_path = self._carry[timing.index]
                start, end = g_prev, g_here
                m = minimum_jerk(t_path / timing.motion_s)[:, None]
                corrected = w_path.copy()
                for i, a in enumerate(ARMS):
                    corrected[:, i] += (1.0 - m) * (start[a] - w_path[0, i])
                    corrected[:, i] += m * (end[a] - w_path[-1, i])
                self._carry[timing.index] = (t_path, corrected)
            elif seg.kind == "carry":
                start, end = g_prev, g_here
            elif seg.kind == "grasp":
                start = end = end_prev
            else:
                start = end = g_here
            ops = []
            for h in timing.operations:
                op = plan.task.operations[h]
                w = _certificate_wrenches(seg, op.id)
                if w is None:
                    w = least_norm_hold_wrenches(seg, mass, op.wrench_W(seg.X_WB))
                ops.append(_full(w))
            offset = {a: end_prev[a] - start[a] for a in ARMS}
            if seg.kind == "release":
                transfer = load
            else:
                transfer = min(load, 0.5 * timing.duration_s)
            if all(np.allclose(v, 0.0, atol=1e-12) for v in offset.values()):
                transfer = 0.0
            self._start.append(start)
            self._end.append(end)
            self._offset.append(offset)
            self._transfer.append(transfer)
            self._ops.append(ops)
            # The gravity wrenches of this configuration seen by the next segment: for a
            # grasp segment, the new (two-arm) configuration's.
            g_prev = g_here
            end_prev = end
            prev_config = seg

    def wrenches(self, t: float) -> dict[str, np.ndarray]:
        """Per plan arm, w_G (6,) [N m, N] at time t [s]."""
        tl = self.timeline
        k = tl.segment_at(t)
        timing = tl.segments[k]
        tau = t - timing.start_s
        if timing.kind == "carry" and k in self._carry:
            ts, ws = self._carry[k]
            j = int(np.clip(np.searchsorted(ts, tau, side="right") - 1, 0, len(ts) - 2))
            a = float(np.clip((tau - ts[j]) / (ts[j + 1] - ts[j]), 0.0, 1.0))
            w = {arm: (1.0 - a) * ws[j, i] + a * ws[j + 1, i] for i, arm in enumerate(ARMS)}
        elif timing.kind == "carry":
            m = float(minimum_jerk(tau / timing.motion_s))
            w = {a: (1.0 - m) * self._start[k][a] + m * self._end[k][a] for a in ARMS}
        else:
            w = dict(self._end[k])
        T = self._transfer[k]
        if T > 0.0 and tau < T:
            r = 1.0 - float(minimum_jerk(max(tau, 0.0) / T))
            w = {a: w[a] + r * self._offset[k][a] for a in ARMS}
        if timing.operations:
            h, s = schedule_lookup(timing.operation_windows, t, tl.options.force_ramp_s)
            if h >= 0:
                w_op = self._ops[k][h]
                w = {a: (1.0 - s) * w[a] + s * w_op[a] for a in ARMS}
        return w


# The System ----------------------------------------------------------------------------


class GraspPlanner(LeafSystem):
    """Plays a plan's grasp states, finger commands and hold wrenches (module docstring).

    Args:
        plan: the plan.
        timeline: its timeline (default: ``PlanTimeline(plan)``).
        period_s: update period of the finger commands [s].
        carry_wrenches: the hold wrenches along carries (:class:`HoldWrenchSchedule`).
    """

    def __init__(
        self,
        plan: Plan,
        timeline: PlanTimeline | None = None,
        period_s: float = 0.01,
        carry_wrenches: Mapping[int, tuple[np.ndarray, np.ndarray]] | None = None,
    ):
        super().__init__()
        self._plan = plan
        self._timeline = timeline or PlanTimeline(plan)
        if self._timeline.plan is not plan:
            raise ValueError("the timeline belongs to another plan")
        self._wrenches = HoldWrenchSchedule(self._timeline, carry_wrenches)
        self._thickness = float(plan.task.board.size_m[2])
        time_only = {self.time_ticket()}
        self._grasp_state_port = self.DeclareVectorOutputPort(
            "grasp_state", 2, self.CalcGraspState, prerequisites_of_calc=time_only
        )
        self._segment_port = self.DeclareVectorOutputPort(
            "segment", 1, self.CalcSegment, prerequisites_of_calc=time_only
        )
        # The finger commands change only at segment boundaries and weld events: held
        # in discrete state, updated every period_s, so the station's command inputs stay
        # cached between the plant's steps.
        self._period_s = float(period_s)
        if not self._period_s > 0.0:
            raise ValueError(f"period_s must be positive, got {period_s}")
        self._openings = self.DeclareDiscreteState(2)
        self.DeclarePeriodicDiscreteUpdateEvent(self._period_s, 0.0, self._UpdateOpenings)
        self.DeclareInitializationDiscreteUpdateEvent(self._UpdateOpenings)
        for i, arm in enumerate(ARMS):
            self.DeclareVectorOutputPort(
                f"{arm}.gripper_opening",
                1,
                lambda context, output, i=i: output.SetAtIndex(
                    0, context.get_discrete_state(self._openings).GetAtIndex(i)
                ),
                prerequisites_of_calc={self.discrete_state_ticket(self._openings)},
            )
        for arm in ARMS:
            self.DeclareVectorOutputPort(
                f"{arm}.hold_wrench",
                6,
                lambda context, output, arm=arm: self.CalcHoldWrench(context, output, arm),
                prerequisites_of_calc=time_only,
            )

        self.DeclareVectorOutputPort(
            "finger_openings", 2, self.CalcFingerOpenings, prerequisites_of_calc=time_only
        )
        self._X_BG = {a: {} for a in ARMS}
        for config in (plan.initial, *plan.segments):
            for arm in ARMS:
                g = config.grasp[arm]
                if g is not None:
                    self._X_BG[arm][g.id] = np.asarray(g.X_BG, dtype=float)
        self._relative_memo: dict[tuple, np.ndarray] = {}
        self._wrench_memo: tuple | None = None
        self.DeclareVectorOutputPort(
            "grasp_relative_pose", 7, self.CalcGraspRelativePose, prerequisites_of_calc=time_only
        )

    # Accessors --------------------------------------------------------------------------

    def plan(self) -> Plan:
        return self._plan

    def timeline(self) -> PlanTimeline:
        return self._timeline

    def hold_wrench_schedule(self) -> HoldWrenchSchedule:
        return self._wrenches

    def get_grasp_state_output_port(self):
        return self._grasp_state_port

    def get_segment_output_port(self):
        return self._segment_port

    # Pure functions of time -------------------------------------------------------------

    def GraspState(self, t: float) -> np.ndarray:
        """[left holds, right holds] at time t [s] (the welds' state)."""
        on = self._timeline.welds_at(t)
        return np.array([float(on[a] is not None) for a in ARMS])

    def GripperOpening(self, t: float, arm: str) -> float:
        """The commanded finger opening of ``arm`` at time t [s] [m]."""
        tl = self._timeline
        k = tl.segment_at(t)
        timing = tl.segments[k]
        if timing.arm == arm and timing.kind == "grasp":
            return self._thickness
        if timing.arm == arm and timing.kind == "release":
            return self._thickness if t < timing.weld_off_s else OPEN_OPENING_M
        return self._thickness if tl.welds_at(t)[arm] is not None else OPEN_OPENING_M

    # Output callbacks -------------------------------------------------------------------

    def CalcGraspState(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self.GraspState(context.get_time()))

    def CalcFingerOpenings(self, context: Context, output: BasicVector) -> None:
        held = self.GraspState(context.get_time())
        output.SetFromVector(np.where(held > 0.5, self._thickness, OPEN_OPENING_M))

    def GraspRelativePose(self, t: float) -> np.ndarray | None:
        """X_BG_left^-1 X_BG_right (4, 4) of the welds on at time t [s], None unless both
        arms' welds are on."""
        on = self._timeline.welds_at(t)
        if on["left"] is None or on["right"] is None:
            return None
        return np.linalg.inv(self._X_BG["left"][on["left"]]) @ self._X_BG["right"][on["right"]]

    def CalcGraspRelativePose(self, context: Context, output: BasicVector) -> None:
        # Constant while the same welds are on: computed once per pair of grasps.
        on = self._timeline.welds_at(context.get_time())
        key = (on["left"], on["right"])
        x = self._relative_memo.get(key)
        if x is None:
            x = np.zeros(7)
            if None not in key:
                X = np.linalg.inv(self._X_BG["left"][key[0]]) @ self._X_BG["right"][key[1]]
                quat = Rotation.from_matrix(X[:3, :3]).as_quat(scalar_first=True)
                x = np.r_[X[:3, 3], quat]
            self._relative_memo[key] = x
        output.SetFromVector(x)

    def CalcSegment(self, context: Context, output: BasicVector) -> None:
        output.SetAtIndex(0, float(self._timeline.segment_at(context.get_time())))

    def _UpdateOpenings(self, context: Context, discrete_state: DiscreteValues) -> EventStatus:
        t = context.get_time()
        discrete_state.get_mutable_vector(self._openings).SetFromVector(
            [self.GripperOpening(t, arm) for arm in ARMS]
        )
        return EventStatus.Succeeded()

    def CalcHoldWrench(self, context: Context, output: BasicVector, arm: str) -> None:
        t = context.get_time()
        if self._wrench_memo is None or self._wrench_memo[0] != t:  # both arms at once
            self._wrench_memo = (t, self._wrenches.wrenches(t))
        output.SetFromVector(self._wrench_memo[1][arm])
