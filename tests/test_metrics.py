"""Metrics from a synthetic log with known answers, and the grasp wrench from the joint-7
reaction against an independent construction."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix

from bimanual.core import kinematics, metrics, panda
from bimanual.core.dynamics import wrist_bodies
from bimanual.core.grasps import GripperModel
from bimanual.systems.metrics_logger import LOG_FIELDS, ROW_SIZE, MetricsLogger

DT = 0.01
T = np.arange(0.0, 3.0 + DT / 2, DT)  # 301 samples
OP_WINDOW = (0.5, 1.5)
X_WBASE = {"left": np.eye(4), "right": np.eye(4)}
X_WBASE["left"][:3, 3] = [0.0, 0.35, 0.0]
X_WBASE["right"][:3, 3] = [0.0, -0.35, 0.0]
Q_RIGHT = panda.Q_READY.copy()
Q_RIGHT[0] = 2.8  # 0.0973 rad from its upper limit
W_MIN, W_MAX = GripperModel().wrench_box()


def joint7_reaction(q: np.ndarray, w_G: np.ndarray, X_WBase: np.ndarray) -> np.ndarray:
    """The joint-7 reaction F_CJc_Jc (in L7, about its origin) that makes the gripper apply
    w_G to the board, built with Drake's RigidTransform algebra: the wrist's equilibrium
    F_joint7 + weight - w = 0 about any point."""
    X = kinematics.link_transforms(q)
    X_BaseL7 = RigidTransform(X[6])
    X_BaseT = RigidTransform(X[8])
    R_WBase = RotationMatrix(X_WBase[:3, :3])
    g_Base = R_WBase.inverse() @ np.array([0.0, 0.0, -9.81])
    # w about the TCP, in the base.
    m = X_BaseT.rotation() @ w_G[:3]
    f = X_BaseT.rotation() @ w_G[3:]
    p_T, p_7 = X_BaseT.translation(), X_BaseL7.translation()
    # Weight of link 7 and the wrist, about the TCP.
    m_w, c_w = wrist_bodies()
    m_7, c_7, _ = panda.INERTIALS["panda_link7"]
    weight_f = np.zeros(3)
    weight_m = np.zeros(3)
    for mass, c in ((m_w, c_w), (m_7, np.array(c_7))):
        p_c = X_BaseL7 @ np.asarray(c)
        weight_f += mass * g_Base
        weight_m += np.cross(p_c - p_T, mass * g_Base)
    F_f = f - weight_f
    F_m_T = m - weight_m  # about the TCP
    F_m_7 = F_m_T + np.cross(p_T - p_7, F_f)  # about L7's origin
    R_L7Base = X_BaseL7.rotation().inverse()
    return np.r_[R_L7Base @ F_m_7, R_L7Base @ F_f]


def synthetic_log(**changes) -> dict:
    n = len(T)
    log = {name: np.zeros((n, size)) if size > 1 else np.zeros(n) for name, size in LOG_FIELDS}
    log["t"] = T.copy()
    log["q_left"][:] = panda.Q_READY
    log["q_right"][:] = Q_RIGHT
    # Left TCP: 0.1 m along x during [0, 1] s; right TCP: a half circle of radius 0.05 m
    # during [0, 1] s, then 1 m along y after the operation (outside the execution).
    s = np.clip(T, 0.0, 1.0)
    log["X_WTcp_left"][:, :3] = np.c_[0.4 + 0.1 * s, 0.3 + 0 * s, 0.3 + 0 * s]
    phi = np.pi * s
    log["X_WTcp_right"][:, :3] = np.c_[0.4 + 0.05 * np.cos(phi), -0.3 + 0.05 * np.sin(phi), 0 * s]
    log["X_WTcp_right"][:, 1] += np.clip(T - 2.0, 0.0, 1.0)
    log["X_WTcp_left"][:, 3] = log["X_WTcp_right"][:, 3] = 1.0
    log["pose_desired_left"][:] = log["X_WTcp_left"]
    log["pose_desired_right"][:] = log["X_WTcp_right"]
    log["pose_desired_left"][100, 0] += 0.004
    # The board: 3 mm off its planned pose during the operation, 10 mm outside it.
    log["board_state"][:, 0] = 1.0
    log["board_state"][:, 4:7] = [0.5, 0.0, 0.3 + 0.01]
    active = (T >= OP_WINDOW[0]) & (T < OP_WINDOW[1])
    log["active_operation"][:] = np.where(active, 0, -1)
    log["board_state"][active, 6] = 0.3 + 0.003
    log["segment"][:] = np.where(T < OP_WINDOW[0], 0, 1)
    # Torques: 43.5 N m on joint 1 of the left arm (0.5), 10 N m on joint 7 of the right
    # arm (0.833).
    log["tau_left"][50, 0] = 43.5
    log["tau_right"][60, 6] = -10.0
    # The left arm holds with half its box in f_z; the right arm does not hold (its large
    # wrench must not count); the first sample (before the plant's first step) is zero.
    log["grasp_state"][:, 0] = 1.0
    w = np.zeros(6)
    w[5] = 0.5 * W_MAX[5]
    w[0] = -0.25 * W_MAX[0]
    F = joint7_reaction(panda.Q_READY, w, X_WBASE["left"])
    log["F_joint7_left"][1:] = F
    log["F_joint7_right"][1:] = joint7_reaction(Q_RIGHT, 5 * W_MAX, X_WBASE["right"])
    log["qp_status"][:, 1] = np.arange(n) // 100
    plan = {
        "segment_start_s": np.array([0.0, 0.5]),
        "segment_end_s": np.array([0.5, 3.0]),
        "segment_kind": np.array(["carry", "operate"]),
        "segment_X_WB": np.stack([np.eye(4), np.eye(4)]),
        "operation_ids": np.array(["drill0"]),
        "operation_windows": np.array([OP_WINDOW]),
        "task_operations": np.array(1),
        "X_WBase_left": X_WBASE["left"],
        "X_WBase_right": X_WBASE["right"],
        "w_min": W_MIN,
        "w_max": W_MAX,
        "tau_max": panda.TAU_MAX.copy(),
        "regrasps": np.array(2),
        "intermediate_configurations": np.array(1),
        "planning_time_s": np.array(1.25),
        "execution_end_s": np.array(OP_WINDOW[1]),
        "sim_end_s": np.array(3.0),
        "wall_time_s": np.array(1.5),
    }
    for X in plan["segment_X_WB"]:
        X[:3, 3] = [0.5, 0.0, 0.3]
    log.update(plan)
    log.update(changes)
    return log


def test_known_answers():
    m = metrics.compute_metrics(synthetic_log())
    assert m["execution_time_s"] == pytest.approx(1.5)
    assert m["ee_path_length_m.left"] == pytest.approx(0.1, rel=1e-9)
    # A polyline of 101 chords on a half circle of radius 0.05 m.
    assert m["ee_path_length_m.right"] == pytest.approx(100 * 2 * 0.05 * np.sin(np.pi / 200))
    assert m["min_singular_value.left"] == pytest.approx(
        float(kinematics.min_singular_value(panda.Q_READY))
    )
    assert m["min_singular_value.right"] == pytest.approx(
        float(kinematics.min_singular_value(Q_RIGHT))
    )
    assert m["min_joint_limit_distance_rad"] == pytest.approx(2.8973 - 2.8)
    assert (m["regrasps"], m["intermediate_configurations"]) == (2, 1)
    assert m["planning_time_s"] == pytest.approx(1.25)
    assert m["max_board_deviation_m"] == pytest.approx(0.003)
    assert m["max_board_rotation_rad"] == pytest.approx(0.0, abs=1e-7)
    assert m["max_torque_utilisation"] == pytest.approx(10.0 / 12.0)
    assert m["max_grasp_load_utilisation"] == pytest.approx(0.5)
    assert m["max_tracking_error_m.left"] == pytest.approx(0.004)
    assert m["max_tracking_error_m.right"] == pytest.approx(0.0)
    assert m["qp_failed_ticks"] == 3
    assert m["sim_time_s"] == 3.0 and m["wall_time_s"] == 1.5
    assert m["realtime_rate"] == pytest.approx(2.0)
    # Failed QP ticks count in the verdict; without them the run succeeds.
    assert m["success"] is False and m["reason"].startswith("3 QP ticks failed")
    log = synthetic_log()
    log["qp_status"][:, 1] = 0
    m = metrics.compute_metrics(log)
    assert m["success"] is True and m["reason"] is None
    assert m["max_carry_tracking_error_m"] == 0.0 and m["max_reach_off_path_s"] == 0.0
    assert all(m[f"contacts.{c}"] == 0 for c in metrics.CONTACT_CLASSES)


def test_grasp_wrenches_invert_the_joint7_reaction():
    rng = np.random.default_rng(3)
    q = panda.Q_MIN + rng.random((20, 7)) * (panda.Q_MAX - panda.Q_MIN)
    w = rng.normal(size=(20, 6)) * [1, 1, 1, 20, 20, 20]
    X_WBase = RigidTransform(RotationMatrix.MakeZRotation(0.3), [0.1, 0.2, 0.0]).GetAsMatrix4()
    F = np.array([joint7_reaction(qi, wi, X_WBase) for qi, wi in zip(q, w, strict=True)])
    assert metrics.grasp_wrenches(q, F, X_WBase) == pytest.approx(w, abs=1e-9)


def test_box_utilisation():
    w = np.array([W_MAX * 0.3, W_MIN * 0.7, np.zeros(6)])
    w[2, 4] = 2 * W_MAX[4]
    assert metrics.box_utilisation(w, W_MIN, W_MAX) == pytest.approx([0.3, 0.7, 2.0])


@pytest.mark.parametrize(
    "changes, reason",
    [
        ({"sim_end_s": np.array(1.2)}, "stopped at 1.200 s"),
        ({"task_operations": np.array(2)}, "performs 1 of the task's 2 operations"),
        ({"tau_max": panda.TAU_MAX * 0.5}, "joint torque utilisation 1.667 > 1"),
        ({"w_max": W_MAX * 0.4}, "grasp load utilisation 1.250 > 1"),
    ],
)
def test_failures_name_the_reason(changes, reason):
    m = metrics.compute_metrics(synthetic_log(**changes))
    assert m["success"] is False
    assert reason in m["reason"]


def test_board_deviation_beyond_the_limit_fails():
    log = synthetic_log()
    log["board_state"][80:90, 4] += 0.006  # 6 mm along x during the operation
    m = metrics.compute_metrics(log)
    assert m["max_board_deviation_m"] == pytest.approx(np.hypot(0.006, 0.003))
    assert m["success"] is False and "board deviation" in m["reason"]
    log = synthetic_log()
    log["board_state"][100, 0] = np.nan
    assert "non-finite" in metrics.compute_metrics(log)["reason"]


def test_board_rotation_is_measured():
    log = synthetic_log()
    angle = 0.02
    log["board_state"][70, :4] = [np.cos(angle / 2), 0.0, np.sin(angle / 2), 0.0]
    assert metrics.compute_metrics(log)["max_board_rotation_rad"] == pytest.approx(angle)


def test_logger_rows_split_back_into_fields():
    data = np.arange(ROW_SIZE * 3, dtype=float).reshape(ROW_SIZE, 3)
    fields = MetricsLogger.Split(data)
    assert list(fields) == [name for name, _ in LOG_FIELDS]
    assert fields["q_left"].shape == (3, 7) and fields["segment"].shape == (3,)
    assert fields["q_left"][0] == pytest.approx(data[:7, 0])
    assert np.concatenate([np.atleast_2d(v.T).reshape(-1, 3) for v in fields.values()]) == (
        pytest.approx(data)
    )


def test_the_weld_switch_on_impulse_is_left_out_but_a_lasting_overload_is_not():
    """The right arm's weld switches on at 2.0 s: the reactions sampled then and in the next
    30 ms (the weld pulling hand and board together, 500 times the box) are not a hold, on
    either arm, nor is the actuation's response; an overload still there 40 ms on is."""
    log = synthetic_log()
    on = T >= 2.0 - 1e-9
    log["grasp_state"][on, 1] = 1.0
    w = np.zeros(6)
    w[5] = 0.2 * W_MAX[5]
    log["F_joint7_right"][on] = joint7_reaction(Q_RIGHT, w, X_WBASE["right"])
    j = int(np.flatnonzero(on)[0])
    for k in range(j, j + 4):
        log["F_joint7_right"][k] = joint7_reaction(Q_RIGHT, 500 * W_MAX, X_WBASE["right"])
        log["F_joint7_left"][k] = joint7_reaction(panda.Q_READY, 300 * W_MAX, X_WBASE["left"])
        log["tau_right"][k, 6] = 50.0
    m = metrics.compute_metrics(log)
    assert m["max_grasp_load_utilisation"] == pytest.approx(0.5)  # the left arm's hold
    assert m["max_torque_utilisation"] == pytest.approx(10.0 / 12.0)
    assert metrics.weld_settling(T, on, metrics.WELD_SETTLE_S).sum() == 4
    log["F_joint7_right"][j + 4] = joint7_reaction(Q_RIGHT, 1.5 * W_MAX, X_WBASE["right"])
    m = metrics.compute_metrics(log)
    assert m["max_grasp_load_utilisation"] == pytest.approx(1.5) and not m["success"]
    # The initial welds, at t = 0, are settling as well (the plant has not stepped).
    log = synthetic_log()
    log["F_joint7_left"][0] = joint7_reaction(panda.Q_READY, 3 * W_MAX, X_WBASE["left"])
    assert metrics.compute_metrics(log)["max_grasp_load_utilisation"] == pytest.approx(0.5)


def _quiet_log(**changes) -> dict:
    """The synthetic log with no failed QP tick (so that it succeeds)."""
    log = synthetic_log(**changes)
    log["qp_status"][:, 1] = 0
    return log


def test_a_contact_fails_the_run_and_names_the_pair_and_the_time():
    names = np.array(["world::world", "panda_left::panda_hand", "board::board"])
    log = _quiet_log(body_names=names)
    k = metrics.CONTACT_CLASSES.index("arm_board")
    contacts = log["contacts"].reshape(len(T), len(metrics.CONTACT_CLASSES), 4)
    contacts[:, :, 2:] = -1
    contacts[120:125, k] = [1, 12.5, 1, 2]
    contacts[122, k] = [2, 30.0, 1, 2]
    log["contacts"] = contacts.reshape(len(T), -1)
    m = metrics.compute_metrics(log)
    assert m["contacts.arm_board"] == 5 and m["contacts.arm_table"] == 0
    assert m["max_contact_force_N.arm_board"] == pytest.approx(30.0)
    assert m["success"] is False
    assert (
        "unplanned contact (arm_board) between panda_left::panda_hand and board::board"
        in (m["reason"])
    )
    assert "t = 1.20 s" in m["reason"]


def test_a_two_arm_carry_off_its_path_fails():
    log = _quiet_log()
    log["grasp_state"][:, 1] = 1.0  # both hold during the carry (segment 0, t < 0.5 s)
    log["F_joint7_right"][1:] = joint7_reaction(Q_RIGHT, 0.2 * W_MAX, X_WBASE["right"])
    assert metrics.compute_metrics(log)["success"] is True
    log["X_WTcp_right"][20, 2] += 0.012
    m = metrics.compute_metrics(log)
    assert m["max_carry_tracking_error_m"] == pytest.approx(0.012)
    assert m["max_tracking_error_m.carry"] == pytest.approx(0.012)
    assert m["success"] is False and "two-arm carry's TCP left its path by 12.0 mm" in m["reason"]


def test_a_reach_held_off_its_path_fails_with_the_time():
    log = _quiet_log(segment_kind=np.array(["reach", "operate"]))
    log["grasp_state"][:, 1] = 0.0  # the right arm reaches during segment 0 (t < 0.5 s)
    log["X_WTcp_right"][5:30, 0] += 0.03  # held 3 cm off for 0.25 s
    m = metrics.compute_metrics(log)
    assert m["max_reach_off_path_s"] == pytest.approx(0.25)
    assert m["success"] is True
    log = _quiet_log(segment_kind=np.array(["reach", "operate"]))
    log["segment"][:] = np.where(T < 2.5, 0, 1)
    log["segment_end_s"] = np.array([2.5, 3.0])
    log["X_WTcp_right"][10:150, 0] += 0.03  # 1.4 s
    m = metrics.compute_metrics(log)
    assert m["max_reach_off_path_s"] == pytest.approx(1.4)
    assert m["success"] is False
    assert "right arm's reach (segment 0) was held off its path" in m["reason"]
    assert "from t = 0.10 s" in m["reason"]
