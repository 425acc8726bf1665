"""Metrics of a simulated plan, from its log alone (numpy; anyone can recompute them).

A log (the ``.npz`` that ``bimanual simulate --log`` writes, or
``SimulationResult.log``) is a mapping of arrays:

- the logged fields of :data:`bimanual.systems.metrics_logger.LOG_FIELDS`, each (T, size)
  ((T,) for size 1), sampled at the times ``t`` (T,) [s];
- the plan's numbers: ``segment_start_s``, ``segment_end_s`` (n,) [s], ``segment_kind``
  (n,) str, ``segment_X_WB`` (n, 4, 4) the planned board pose of each segment,
  ``operation_ids`` (m,) str and ``operation_windows`` (m, 2) [s] of the operations the
  plan performs, ``task_operations`` (the task's number of operations), ``X_WBase_left``
  and ``X_WBase_right`` (4, 4), ``w_min`` and ``w_max`` (6,) the gripper's wrench box,
  ``tau_max`` (7,) [N m], ``regrasps``, ``intermediate_configurations``,
  ``planning_time_s`` (nan: unknown), ``execution_end_s`` (end of the last operation's
  window, nan: none) and ``sim_end_s`` (the simulated time reached) [s],
  ``wall_time_s`` (nan: unknown), ``abort_reason`` (why the simulation stopped early,
  "" when it did not), ``weld_settle_s`` [s] (below) and ``weld_on`` (k, 4): each weld
  switched on during the run, [t [s], arm (0 left, 1 right), the TCP's distance [m] and
  angle [rad] from its grasp then].

Metrics (the keys of :func:`compute_metrics`):

- ``execution_time_s``: the end of the last operation's window when the simulation got
  there with every task operation planned (the task completed), else nan.
- ``ee_path_length_m.left``, ``.right``: the TCP's path length (sum of the distances
  between consecutive logged positions) up to the execution time [m].
- ``min_singular_value.left``, ``.right``: the minimum over the logged samples of the
  smallest singular value of the 6x7 TCP Jacobian
  (:func:`bimanual.core.kinematics.min_singular_value`).
- ``min_joint_limit_distance_rad``: the minimum over samples, arms and joints of the
  distance to the nearest position limit [rad].
- ``regrasps``, ``intermediate_configurations``, ``planning_time_s``: the plan's.
- The simulation's checks, each with its limit:
  ``max_board_deviation_m`` (limit :data:`BOARD_DEVIATION_LIMIT_M`): the largest distance
  of the board's origin from the planned pose of the active segment while an operation
  acts (``max_board_rotation_rad`` is the rotation's, reported without a limit);
  ``max_torque_utilisation`` (limit 1): max |tau_j| / tau_max_j of the actuation over
  samples, arms and joints; ``max_grasp_load_utilisation`` (limit 1): the wrench each
  holding gripper applies to the board (:func:`grasp_wrenches`, from the joint-7
  reaction) against the log's wrench box (the gripper's own, ``GripperModel().wrench_box()``,
  not the plan's claim), ``max_j max(w_j / w_max_j, w_j / w_min_j)``,
  over the samples where the arm's weld is on.
  Both checks leave out the samples within ``weld_settle_s`` (the log's, else
  :data:`WELD_SETTLE_S`, 40 ms: four samples at 100 Hz) after either
  arm's weld switches on, and at t = 0 (the initial welds, before the plant has
  stepped): a weld
  that switches on pulls the hand and the board together within a step or two (it is a
  rigid constraint; the simulation lets it switch on only within 5 mm and 0.05 rad of the
  grasp), and the reaction sampled then is that impulse, hundreds of times the box, not
  a hold (it lasts about 10 ms with a 1 ms plant step, 30 ms with 2 ms). A hold that is
  overloaded stays overloaded after 40 ms, so nothing else is hidden.
- ``success``: the task completed, every check within its limit and every logged value
  finite; ``reason``: None, or why not (every failed check, "; "-separated).
- Also: ``max_tracking_error_m.left``, ``.right`` (TCP position against the desired
  pose), ``qp_failed_ticks``, ``sim_time_s``, ``wall_time_s``, ``realtime_rate``.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from . import kinematics
from .dynamics import wrist_bodies
from .panda import INERTIALS
from .statics import GRAVITY

ARMS = ("left", "right")

BOARD_DEVIATION_LIMIT_M = 0.005
"""Largest board deviation from its planned pose during operations [m]."""
TORQUE_UTILISATION_LIMIT = 1.0
GRASP_LOAD_UTILISATION_LIMIT = 1.0
CARRY_TRACKING_LIMIT_M = 0.01
"""Largest TCP position error from its path during a two-arm carry [m]."""
REACH_OFF_PATH_M = 0.02
"""A reaching TCP farther than this from its path [m] is held off it ..."""
REACH_OFF_PATH_LIMIT_S = 1.0
"""... and a reach may be held off its path for at most this long at a stretch [s]."""
QP_FAILED_TICKS_LIMIT = 0
"""QP ticks that may fail (the controller then brakes instead of following its path)."""
CONTACT_CLASSES = (
    "arm_arm",
    "arm_self",
    "arm_board",
    "arm_table",
    "arm_obstacle",
    "board_table",
    "board_obstacle",
    "other",
)
"""The classes of contacts and clearances (as the simulation's MetricsLogger logs them)."""
WELD_SETTLE_S = 0.04
"""Samples this soon after a weld switches on (from t = 0 for the initial welds) are left
out of the torque and grasp load checks [s] (module docstring)."""


def grasp_wrenches(q: np.ndarray, F_joint7: np.ndarray, X_WBase: np.ndarray) -> np.ndarray:
    """The wrench each sample's gripper applies to the board, in its TCP frame G about the
    TCP, from the reaction at joint 7.

    F_joint7 = [m; f] is the spatial force on ``panda_link7`` at joint 7 (in the link-7
    frame about its origin; Drake's ``F_CJc_Jc``). Quasi-statically, everything beyond
    joint 7 (link 7, the hand, the fingers: mass M, first moment about the TCP from
    :data:`bimanual.core.panda.INERTIALS`) is in equilibrium under that force, its weight
    and the board's pull -w, so the gripper applies to the board

        w = F_joint7 (moved to the TCP) + the weight of the bodies beyond joint 7,

    expressed in G with the forward kinematics of q (:func:`bimanual.core.kinematics.
    link_transforms`). The fingers move symmetrically, so the wrist's centre of mass does
    not depend on their opening. Inertial forces of the wrist are left out.

    Args:
        q: joint positions (T, 7) [rad].
        F_joint7: (T, 6) [N m, N].
        X_WBase: the arm's base pose (4, 4) (for the direction of gravity).

    Returns:
        w_G: (T, 6) [m; f] [N m, N].
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))
    F = np.atleast_2d(np.asarray(F_joint7, dtype=float))
    X = kinematics.link_transforms(q)
    R7, p7 = X[:, 6, :3, :3], X[:, 6, :3, 3]
    RT, pT = X[:, 8, :3, :3], X[:, 8, :3, 3]
    g_Base = np.asarray(X_WBase, dtype=float)[:3, :3].T @ np.array([0.0, 0.0, -GRAVITY])
    m_B = np.einsum("tij,tj->ti", R7, F[:, :3])
    f_B = np.einsum("tij,tj->ti", R7, F[:, 3:])
    moment = m_B + np.cross(p7 - pT, f_B)
    force = f_B.copy()
    m_wrist, c_wrist = wrist_bodies()
    m_link7, c_link7, _ = INERTIALS["panda_link7"]
    for mass, c in ((m_wrist, c_wrist), (m_link7, np.asarray(c_link7, dtype=float))):
        p_c = p7 + np.einsum("tij,j->ti", R7, c)
        weight = mass * g_Base
        force = force + weight
        moment = moment + np.cross(p_c - pT, weight)
    return np.hstack([np.einsum("tji,tj->ti", RT, moment), np.einsum("tji,tj->ti", RT, force)])


def box_utilisation(w: np.ndarray, w_min: np.ndarray, w_max: np.ndarray) -> np.ndarray:
    """max_j max(w_j / w_max_j, w_j / w_min_j) (w_min < 0 < w_max) of wrenches (T, 6)."""
    w = np.atleast_2d(np.asarray(w, dtype=float))
    return np.max(np.maximum(w / np.asarray(w_max), w / np.asarray(w_min)), axis=1)


def rotation_from_quat(quat: np.ndarray) -> np.ndarray:
    """(T, 4) wxyz (normalised here) -> (T, 3, 3)."""
    q = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


def board_deviation(board_state: np.ndarray, X_WB_planned: np.ndarray) -> tuple:
    """Distance [m] and rotation angle [rad] of the board from its planned poses.

    Args:
        board_state: (T, 13) [quat wxyz, p_WB, ...].
        X_WB_planned: (T, 4, 4).
    """
    R = rotation_from_quat(board_state[:, :4])
    dp = np.linalg.norm(board_state[:, 4:7] - X_WB_planned[:, :3, 3], axis=1)
    cos = (np.einsum("tij,tij->t", X_WB_planned[:, :3, :3], R) - 1.0) / 2.0
    return dp, np.arccos(np.clip(cos, -1.0, 1.0))


def path_length(p: np.ndarray) -> float:
    """Sum of the distances between consecutive points (T, 3) [m]."""
    p = np.asarray(p, dtype=float)
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


def weld_settling(t: np.ndarray, on: np.ndarray, settle_s: float) -> np.ndarray:
    """Per sample, whether it lies within ``settle_s`` [s] after a weld switched on: from
    each sample where ``on`` (T,) becomes true (the first sample too, when the weld is on
    from the start)."""
    t = np.asarray(t, dtype=float)
    on = np.asarray(on, dtype=bool)
    starts = t[on & ~np.r_[False, on[:-1]]]
    out = np.zeros(len(t), dtype=bool)
    for t0 in starts:
        out |= (t >= t0 - 1e-9) & (t < t0 + settle_s - 1e-9)
    return out


def _scalar(log: Mapping, key: str, default=float("nan")) -> float:
    if key not in log:
        return default
    return float(np.asarray(log[key]).reshape(()))


def _max(x: np.ndarray) -> float:
    return float(np.max(x)) if np.size(x) else float("nan")


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last + 1) of each run of True in a boolean array."""
    mask = np.asarray(mask, dtype=bool)
    d = np.diff(np.r_[0, mask.astype(np.int8), 0])
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


def gripper_at_board(log: Mapping, t: np.ndarray) -> np.ndarray:
    """Per sample (T, 2) whether each arm's gripper is at the board (grasping, holding or
    releasing: its collisions with the board filtered), from the log's
    ``gripper_at_board_initial`` (2,) and ``gripper_events`` (k, 3) [t, arm, at board];
    without them, the welds' state (``grasp_state``)."""
    if "gripper_events" not in log or "gripper_at_board_initial" not in log:
        return np.asarray(log["grasp_state"]) > 0.5
    out = np.empty((len(t), 2), dtype=bool)
    out[:] = np.asarray(log["gripper_at_board_initial"], dtype=bool).reshape(1, 2)
    for t_e, arm, at in np.asarray(log["gripper_events"], dtype=float).reshape(-1, 3):
        out[t >= t_e - 1e-9, int(arm)] = bool(at)
    return out


def contact_metrics(log: Mapping, t: np.ndarray) -> tuple[dict, list[str]]:
    """Contacts by class (:data:`CONTACT_CLASSES`) from the log's ``contacts`` (T, 32):
    ``contacts.<class>`` the number of samples with a contact of that class,
    ``max_contact_force_N.<class>`` the largest contact force [N]; and the verdict's
    reasons: every class's first contact (the pair of bodies, the time, the force), none
    of which the plan asked for (a holding gripper's contacts with the board are
    filtered out by the simulation). Empty without a ``contacts`` field."""
    if "contacts" not in log:
        return {}, []
    c = np.asarray(log["contacts"], dtype=float).reshape(len(t), len(CONTACT_CLASSES), 4)
    names = [str(n) for n in np.asarray(log.get("body_names", np.array([], dtype=str)))]

    def body(i: float) -> str:
        i = int(i)
        return names[i] if 0 <= i < len(names) else f"body {i}"

    out, reasons = {}, []
    for k, name in enumerate(CONTACT_CLASSES):
        hit = c[:, k, 0] > 0
        out[f"contacts.{name}"] = int(hit.sum())
        out[f"max_contact_force_N.{name}"] = float(c[hit, k, 1].max()) if hit.any() else 0.0
        if hit.any():
            i = int(np.argmax(hit))
            reasons.append(
                f"unplanned contact ({name}) between {body(c[i, k, 2])} and "
                f"{body(c[i, k, 3])} at t = {t[i]:.2f} s ({c[i, k, 1]:.1f} N; "
                f"{int(hit.sum())} samples in all)"
            )
    return out, reasons


def clearance_metrics(log: Mapping, t: np.ndarray, stride: int = 2) -> dict:
    """The smallest clearance of each class [m] over the run (``min_clearance_m.<class>``,
    the classes of :data:`CONTACT_CLASSES` but ``other``), from the logged joints and
    board poses in the sphere model of :class:`bimanual.core.collision.
    WorkcellCollisionModel` (every ``stride``-th sample); a gripper at the board is not
    checked against it. Empty when the log lacks the workcell (``box_names``,
    ``box_sizes``, ``box_poses``, ``board_size``)."""
    need = ("box_names", "box_sizes", "box_poses", "board_size")
    if not all(k in log for k in need):
        return {}
    from .collision import Box, WorkcellCollisionModel

    boxes = [
        Box(str(n), np.asarray(sz, float), np.asarray(X, float))
        for n, sz, X in zip(log["box_names"], log["box_sizes"], log["box_poses"], strict=True)
    ]
    model = WorkcellCollisionModel(
        np.asarray(log["board_size"], float), boxes, log["X_WBase_left"], log["X_WBase_right"]
    )
    idx = np.arange(0, len(t), max(1, int(stride)))
    board = np.asarray(log["board_state"], dtype=float)[idx]
    X_WB = np.tile(np.eye(4), (len(idx), 1, 1))
    X_WB[:, :3, :3] = rotation_from_quat(board[:, :4])
    X_WB[:, :3, 3] = board[:, 4:7]
    at = gripper_at_board(log, t)[idx]
    qL, qR = (np.asarray(log[f"q_{a}"], float)[idx] for a in ARMS)
    wL, wR = (np.asarray(log[f"opening_{a}"], float)[idx] for a in ARMS)
    lo = {name: np.inf for name in CONTACT_CLASSES if name != "other"}
    for code in range(4):
        sel = (at[:, 0].astype(int) + 2 * at[:, 1].astype(int)) == code
        if not sel.any():
            continue
        held = tuple(a for i, a in enumerate(ARMS) if (code >> i) & 1)
        D = model.min_distances(qL[sel], qR[sel], X_WB[sel], held, (wL[sel], wR[sel]))
        for key, d in D.items():
            a, _, b = key.partition("_")
            if key == "left_right":
                cls = "arm_arm"
            elif b == "self":
                cls = "arm_self"
            elif a in ARMS:
                cls = f"arm_{b}"
            else:
                cls = f"board_{b}"
            if cls in lo and d.size:
                lo[cls] = min(lo[cls], float(np.min(d)))
    return {f"min_clearance_m.{k}": v for k, v in lo.items()}


def tracking_metrics(log: Mapping, t: np.ndarray, seg: np.ndarray) -> tuple[dict, list[str]]:
    """TCP tracking: ``max_tracking_error_m.<kind>`` per segment kind (both arms),
    ``max_carry_tracking_error_m`` (two-arm carries), ``max_reach_off_path_s`` (the
    longest stretch a reaching TCP spends more than :data:`REACH_OFF_PATH_M` from its
    path); and the verdict's reasons: a two-arm carry whose TCPs leave their paths by
    more than :data:`CARRY_TRACKING_LIMIT_M`, a reach held off its path for more than
    :data:`REACH_OFF_PATH_LIMIT_S`."""
    kinds = np.asarray(log["segment_kind"]).astype(str)
    kind = kinds[np.minimum(seg, len(kinds) - 1)]
    err = np.stack(
        [
            np.linalg.norm(
                np.asarray(log[f"X_WTcp_{a}"])[:, :3] - np.asarray(log[f"pose_desired_{a}"])[:, :3],
                axis=1,
            )
            for a in ARMS
        ],
        axis=1,
    )
    holds = np.asarray(log["grasp_state"]) > 0.5
    out, reasons = {}, []
    for k in ("carry", "reach", "operate", "release", "grasp"):
        sel = kind == k
        out[f"max_tracking_error_m.{k}"] = float(err[sel].max()) if sel.any() else 0.0
    carry = (kind == "carry") & holds.all(axis=1)
    worst = float(err[carry].max()) if carry.any() else 0.0
    out["max_carry_tracking_error_m"] = worst
    if worst > CARRY_TRACKING_LIMIT_M:
        i = int(np.flatnonzero(carry)[np.argmax(err[carry].max(axis=1))])
        reasons.append(
            f"a two-arm carry's TCP left its path by {1e3 * worst:.1f} mm > "
            f"{1e3 * CARRY_TRACKING_LIMIT_M:.0f} mm (segment {seg[i]}, t = {t[i]:.2f} s)"
        )
    longest, where = 0.0, None
    for i, a in enumerate(ARMS):
        off = (kind == "reach") & ~holds[:, i] & (err[:, i] > REACH_OFF_PATH_M)
        for i0, i1 in _runs(off):
            span = float(t[i1 - 1] - t[i0]) + (float(t[1] - t[0]) if len(t) > 1 else 0.0)
            if span > longest:
                longest, where = span, (a, i0, i1, float(err[i0:i1, i].max()))
    out["max_reach_off_path_s"] = longest
    if longest > REACH_OFF_PATH_LIMIT_S and where is not None:
        a, i0, i1, e = where
        reasons.append(
            f"the {a} arm's reach (segment {seg[i0]}) was held off its path (more than "
            f"{1e3 * REACH_OFF_PATH_M:.0f} mm, up to {1e3 * e:.1f} mm) for {longest:.2f} s "
            f"> {REACH_OFF_PATH_LIMIT_S} s, from t = {t[i0]:.2f} s"
        )
    return out, reasons


def compute_metrics(log: Mapping[str, np.ndarray]) -> dict:
    """The metrics of a simulated plan (module docstring) from its log."""
    t = np.asarray(log["t"], dtype=float)
    if t.ndim != 1 or len(t) == 0:
        raise ValueError("the log holds no samples")
    seg = np.clip(np.round(np.asarray(log["segment"])).astype(int), 0, None)
    n_ops = len(np.asarray(log["operation_ids"]))
    execution_end = _scalar(log, "execution_end_s")
    sim_end = _scalar(log, "sim_end_s", float(t[-1]) if len(t) else 0.0)
    task_ops = int(_scalar(log, "task_operations", n_ops))
    reasons = []
    abort = str(np.asarray(log["abort_reason"])) if "abort_reason" in log else ""
    if abort:
        reasons.append(abort)
    planned_all = n_ops == task_ops and n_ops > 0
    reached = np.isfinite(execution_end) and sim_end >= execution_end - 1e-9
    completed = planned_all and reached
    if not planned_all:
        reasons.append(f"the plan performs {n_ops} of the task's {task_ops} operations")
    elif not reached:
        reasons.append(
            f"the simulation stopped at {sim_end:.3f} s, before the last operation ended "
            f"({execution_end:.3f} s)"
        )
    window = t <= execution_end + 1e-9 if completed else np.ones(len(t), dtype=bool)

    m: dict = {"execution_time_s": execution_end if completed else float("nan")}
    for arm in ARMS:
        m[f"ee_path_length_m.{arm}"] = path_length(np.asarray(log[f"X_WTcp_{arm}"])[window, :3])
    for arm in ARMS:
        q = np.asarray(log[f"q_{arm}"])[window]
        m[f"min_singular_value.{arm}"] = float(np.min(kinematics.min_singular_value(q)))
    q_both = np.concatenate([np.asarray(log[f"q_{a}"])[window] for a in ARMS])
    m["min_joint_limit_distance_rad"] = float(np.min(kinematics.joint_limit_distance(q_both)))
    m["regrasps"] = int(_scalar(log, "regrasps", 0))
    m["intermediate_configurations"] = int(_scalar(log, "intermediate_configurations", 0))
    m["planning_time_s"] = _scalar(log, "planning_time_s")

    # Board deviation while an operation acts.
    active = np.asarray(log["active_operation"]) >= 0
    X_planned = np.asarray(log["segment_X_WB"])[np.minimum(seg, len(log["segment_X_WB"]) - 1)]
    board = np.asarray(log["board_state"])
    dp, dr = board_deviation(board[active], X_planned[active])
    m["max_board_deviation_m"] = _max(dp) if active.any() else 0.0
    m["max_board_rotation_rad"] = _max(dr) if active.any() else 0.0

    grasp_state = np.asarray(log["grasp_state"]) > 0.5
    settle = _scalar(log, "weld_settle_s", WELD_SETTLE_S)
    settling = {a: weld_settling(t, grasp_state[:, i], settle) for i, a in enumerate(ARMS)}
    calm = ~(settling["left"] | settling["right"])
    tau_max = np.asarray(log["tau_max"], dtype=float)
    u_tau = {
        a: np.max(np.abs(np.asarray(log[f"tau_{a}"])[calm]) / tau_max, axis=1, initial=0.0)
        for a in ARMS
    }
    m["max_torque_utilisation"] = max(_max(u_tau[a]) for a in ARMS)

    u_grasp = []
    for i, arm in enumerate(ARMS):
        held = grasp_state[:, i] & calm
        if held.any():
            w = grasp_wrenches(
                np.asarray(log[f"q_{arm}"])[held],
                np.asarray(log[f"F_joint7_{arm}"])[held],
                np.asarray(log[f"X_WBase_{arm}"]),
            )
            u_grasp.append(_max(box_utilisation(w, log["w_min"], log["w_max"])))
    m["max_grasp_load_utilisation"] = max(u_grasp) if u_grasp else 0.0

    for arm in ARMS:
        p = np.asarray(log[f"X_WTcp_{arm}"])[:, :3]
        p_desired = np.asarray(log[f"pose_desired_{arm}"])[:, :3]
        m[f"max_tracking_error_m.{arm}"] = _max(np.linalg.norm(p - p_desired, axis=1))
    tracking, tracking_reasons = tracking_metrics(log, t, seg)
    m.update(tracking)
    contacts, contact_reasons = contact_metrics(log, t)
    m.update(contacts)
    m.update(clearance_metrics(log, t))
    qp = np.asarray(log["qp_status"])
    m["qp_failed_ticks"] = int(qp[-1, 1]) if len(qp) else 0
    m["sim_time_s"] = sim_end
    wall = _scalar(log, "wall_time_s")
    m["wall_time_s"] = wall
    m["realtime_rate"] = sim_end / wall if wall > 0 else float("nan")

    finite = all(
        np.all(np.isfinite(np.asarray(log[k], dtype=float)))
        for k in ("board_state", "q_left", "q_right", "tau_left", "tau_right")
    )
    if not finite:
        reasons.append("the simulation produced non-finite values")
    checks = (
        ("max_board_deviation_m", BOARD_DEVIATION_LIMIT_M, "board deviation {:.4f} m > {} m"),
        (
            "max_torque_utilisation",
            TORQUE_UTILISATION_LIMIT,
            "joint torque utilisation {:.3f} > {}",
        ),
        (
            "max_grasp_load_utilisation",
            GRASP_LOAD_UTILISATION_LIMIT,
            "grasp load utilisation {:.3f} > {}",
        ),
    )
    for key, limit, text in checks:
        if not m[key] <= limit:
            reasons.append(text.format(m[key], limit))
    reasons += contact_reasons + tracking_reasons
    if m["qp_failed_ticks"] > QP_FAILED_TICKS_LIMIT:
        reasons.append(
            f"{m['qp_failed_ticks']} QP ticks failed > {QP_FAILED_TICKS_LIMIT} (the controller "
            "braked instead of following its path)"
        )
    m["success"] = not reasons
    m["reason"] = "; ".join(reasons) if reasons else None
    return m
