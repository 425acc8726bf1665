"""Holding the board: arm configurations for grasps, and a simulated hold.

:func:`SimulateHold` is the workcell's smoke test and the foundation's demo: both arms
take the board at two grasps (welds), track their initial configuration, and the board
must stay where it started; optionally one arm lets go half-way and the other holds alone.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.geometry import Meshcat
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, TrajectorySource, VectorLogSink
from pydrake.trajectories import PiecewisePolynomial

from .core import kinematics, panda, statics
from .core.grasps import Grasp, edge_grasp
from .io import atomic_write_text
from .scenario import Scenario
from .station import (
    REPLAY_FPS,
    BimanualStation,
    ConfigureStationSimulator,
    MakeBimanualStation,
)


def DefaultHoldGrasps(scenario: Scenario) -> dict[str, Grasp]:
    """Mid-edge grasps on the two short edges: ``+x/+0.000/a`` for the left arm,
    ``-x/+0.000/b`` for the right one (with the default board yaw of 90 deg, +x_B points to
    the left arm). The flips are the ones whose best IK scores higher at the default
    board pose: both hands then have their x axis pointing forward."""
    left, right = scenario.arms
    size = scenario.board.size_m
    return {left: edge_grasp(size, "+x", 0.0, "a"), right: edge_grasp(size, "-x", 0.0, "b")}


def HoldFeedforwardTorques(
    station: BimanualStation,
    X_WB: RigidTransform,
    grasps: Mapping[str, Grasp],
    q: Mapping[str, np.ndarray],
) -> dict[str, np.ndarray]:
    """Joint torques [N m] with which the arms in ``grasps`` carry the board's weight.

    The gripper wrenches are the least-norm equilibrium split of
    :func:`bimanual.core.statics.min_norm_hold_wrenches`; each arm's torque is
    ``J(q)^T w`` with J the TCP Jacobian in the arm's base frame (the arm's own gravity is
    compensated by its controller).
    """
    arms = list(grasps)
    if not arms:
        return {}
    scenario = station.scenario()
    p_com = X_WB.translation()
    p_grasps = np.array([(X_WB @ RigidTransform(grasps[a].X_BG)).translation() for a in arms])
    w_ext = statics.gravity_wrench(scenario.board.mass_kg)
    w_W = statics.min_norm_hold_wrenches(p_com, p_grasps, w_ext)
    out = {}
    for arm, w in zip(arms, w_W, strict=True):
        R_BaseW = station.X_WBase(arm).rotation().inverse().matrix()
        w_Base = np.r_[R_BaseW @ w[:3], R_BaseW @ w[3:]]
        out[arm] = kinematics.geometric_jacobian(q[arm]).T @ w_Base
    return out


def ArmConfigurationsForGrasps(
    station: BimanualStation, X_WB: RigidTransform, grasps: Mapping[str, Grasp]
) -> dict[str, np.ndarray]:
    """For each arm, the joint configuration [rad] that puts its TCP at ``X_WB X_BG``.

    Uses :func:`bimanual.core.kinematics.best_ik` (analytical IK over q7 samples).

    Raises:
        ValueError: a grasp is out of the arm's reach.
    """
    out = {}
    for arm, grasp in grasps.items():
        X_BaseTcp = station.X_WBase(arm).inverse() @ X_WB @ RigidTransform(grasp.X_BG)
        q, ok = kinematics.best_ik(X_BaseTcp.GetAsMatrix4())
        if not ok:
            raise ValueError(f"{arm}: grasp {grasp.id} at the board pose is out of reach")
        out[arm] = q
    return out


@dataclass
class HoldResult:
    """What a simulated hold measured.

    Attributes:
        duration_s: simulated time [s].
        max_board_deviation_m: largest distance of the board's origin from its start [m].
        max_board_rotation_rad: largest rotation of the board from its start [rad].
        max_torque_utilisation: max over time, arms and joints of |tau| / tau_max.
        realtime_rate: simulated seconds per wall-clock second.
        one_arm_from_s: time the second arm let go (None: two arms throughout).
    """

    duration_s: float
    max_board_deviation_m: float
    max_board_rotation_rad: float
    max_torque_utilisation: float
    realtime_rate: float
    one_arm_from_s: float | None = None
    torque_utilisation_per_arm: dict[str, float] = field(default_factory=dict)


def SimulateHold(
    scenario: Scenario,
    duration_s: float = 2.0,
    release_arm: str | None = None,
    release_at_s: float | None = None,
    load_transfer_s: float = 0.5,
    feedforward: bool = True,
    meshcat: Meshcat | None = None,
    html: str | Path | None = None,
) -> HoldResult:
    """Simulates both arms holding the board at :func:`DefaultHoldGrasps`.

    Args:
        scenario: the workcell.
        duration_s: simulated time [s].
        release_arm: if given, this arm's weld switches off at ``release_at_s`` [s] and its
            fingers open; the other arm holds alone from then on.
        release_at_s: release time [s] (default: half of ``duration_s``).
        load_transfer_s: before the release, the feed-forward moves the board's weight to
            the holding arm over this time [s] (at most half of ``release_at_s``).
        feedforward: add the joint torques that carry the board's weight
            (:func:`HoldFeedforwardTorques`); without them the arms' PID alone holds it.
        meshcat: record into this Meshcat; ``html`` then receives the replay.
        html: path of a self-contained HTML replay (needs ``meshcat``).
    """
    if html is not None and meshcat is None:
        raise ValueError("an HTML replay needs a Meshcat")
    if release_arm is not None and release_arm not in scenario.arms:
        raise ValueError(f"unknown arm {release_arm!r}; arms are {scenario.arms}")
    grasps = DefaultHoldGrasps(scenario)
    builder = DiagramBuilder()
    station = builder.AddSystem(
        MakeBimanualStation(scenario, meshcat=meshcat, grasps={a: [g] for a, g in grasps.items()})
    )
    X_WB0 = scenario.board.initial_pose()
    q0 = ArmConfigurationsForGrasps(station, X_WB0, grasps)
    # Feed-forward of the board's weight; before a release the load moves to the holder
    # over ``load_transfer_s`` so the weld lets go of an unloaded grasp.
    tau_two = HoldFeedforwardTorques(station, X_WB0, grasps, q0)
    if not feedforward:
        tau_two = {a: np.zeros(panda.NUM_JOINTS) for a in station.arms}
    if release_arm is None:
        t_release = None
        schedule = {a: ([0.0, duration_s], [tau_two[a], tau_two[a]]) for a in station.arms}
    else:
        t_release = duration_s / 2 if release_at_s is None else float(release_at_s)
        holder = next(a for a in station.arms if a != release_arm)
        tau_one = HoldFeedforwardTorques(station, X_WB0, {holder: grasps[holder]}, q0)
        if not feedforward:
            tau_one = {holder: np.zeros(panda.NUM_JOINTS)}
        if not 0.0 < t_release < duration_s:
            raise ValueError(f"release_at_s must lie in (0, {duration_s}), got {t_release}")
        t_shift = max(t_release - load_transfer_s, 0.5 * t_release)
        end = {holder: tau_one[holder], release_arm: np.zeros(panda.NUM_JOINTS)}
        schedule = {
            a: (
                [0.0, t_shift, t_release, max(duration_s, t_release + 1e-3)],
                [tau_two[a], tau_two[a], end[a], end[a]],
            )
            for a in station.arms
        }
    loggers = {}
    for arm in station.arms:
        breaks, values = schedule[arm]
        ff = builder.AddSystem(
            TrajectorySource(PiecewisePolynomial.FirstOrderHold(breaks, np.array(values).T))
        )
        builder.Connect(ff.get_output_port(), station.GetInputPort(f"{arm}.feedforward_torque"))
        source = builder.AddSystem(ConstantVectorSource(q0[arm]))
        builder.Connect(source.get_output_port(), station.GetInputPort(f"{arm}.position_commanded"))
        loggers[arm] = builder.AddSystem(VectorLogSink(panda.NUM_JOINTS, publish_period=0.01))
        builder.Connect(
            station.GetOutputPort(f"{arm}.torque_commanded"), loggers[arm].get_input_port()
        )
    board_log = builder.AddSystem(VectorLogSink(13, publish_period=0.01))
    builder.Connect(station.GetOutputPort("board.state"), board_log.get_input_port())
    diagram = builder.Build()

    simulator = Simulator(diagram)
    ConfigureStationSimulator(simulator, station)
    context = simulator.get_mutable_context()
    thickness = float(scenario.board.size_m[2])
    for arm in station.arms:
        station.SetArmPositions(context, arm, q0[arm], gripper_opening=thickness)
    station.SetBoardPose(context, X_WB0)
    station.SetActiveGrasps(context, {a: g.id for a, g in grasps.items()})

    if meshcat is not None:
        meshcat.StartRecording(REPLAY_FPS, set_visualizations_while_recording=False)
    start = time.perf_counter()
    simulator.Initialize()
    if release_arm is not None:
        simulator.AdvanceTo(t_release)
        station.SetActiveGrasps(context, {release_arm: None})
        station.GetInputPort(f"{release_arm}.gripper_position_commanded").FixValue(
            station.GetMyMutableContextFromRoot(context), [0.08]
        )
    simulator.AdvanceTo(duration_s)
    wall = time.perf_counter() - start
    if meshcat is not None:
        meshcat.StopRecording()
        meshcat.PublishRecording()
        if html is not None:
            atomic_write_text(html, meshcat.StaticHtml())

    board = board_log.FindLog(context).data()
    p0 = X_WB0.translation()
    deviation = np.linalg.norm(board[4:7].T - p0, axis=1)
    R0 = X_WB0.rotation()
    rotations = [
        R0.InvertAndCompose(RotationMatrix(Quaternion(quat / np.linalg.norm(quat))))
        .ToAngleAxis()
        .angle()
        for quat in board[:4].T
    ]
    per_arm = {
        arm: float(np.max(np.abs(log.FindLog(context).data().T) / panda.TAU_MAX))
        for arm, log in loggers.items()
    }
    return HoldResult(
        duration_s=duration_s,
        max_board_deviation_m=float(deviation.max()),
        max_board_rotation_rad=float(max(rotations)),
        max_torque_utilisation=max(per_arm.values()),
        realtime_rate=duration_s / wall,
        one_arm_from_s=(None if release_arm is None else t_release),
        torque_utilisation_per_arm=per_arm,
    )
