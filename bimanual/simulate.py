"""Simulating a plan: one Drake Diagram whose layers are LeafSystems, metrics, replays.

:func:`MakeSimulationDiagram` wires, around the station
(:func:`bimanual.station.MakeBimanualStation`, with welds declared for exactly the grasps
the plan uses):

- :class:`~bimanual.systems.grasp_planner.GraspPlanner`: the plan's timeline (segment,
  grasp state, finger commands, hold wrenches);
- :class:`~bimanual.systems.promp_source.ProMPTrajectorySource`: the global stage,
  desired TCP poses, twists and tubes of both arms;
- :class:`~bimanual.systems.qp_controller.QPController`: the local stage, joint position
  and velocity commands of both arms at 100 Hz;
- :class:`~bimanual.systems.hold_feedforward.HoldFeedforward`: J^T w of the hold wrenches
  into the arms' feed-forward torques;
- :class:`~bimanual.systems.force_sequencer.ForceSequencer`: the task's operations on the
  board, in the timeline's windows;
- :class:`~bimanual.systems.metrics_logger.MetricsLogger` and a ``VectorLogSink``
  (``log_period_s``, 100 Hz by default): the log the metrics come from.

:func:`SimulatePlan` runs it: the welds switch between ``AdvanceTo`` calls at the
timeline's weld events (:attr:`~bimanual.systems.grasp_planner.PlanTimeline.weld_events`;
a grasp whose hand is not at its grasp pose within ``grasp_tolerance_m`` and
``grasp_tolerance_rad`` stops the simulation, with the reason in the metrics),
the log becomes arrays, :func:`bimanual.core.metrics.compute_metrics` the metrics, and
optionally a Meshcat recording, its HTML replay and the log file (``.npz``) are written
(atomically).

The simulated board is the task's (size and mass from ``plan.task.board``), placed at
the plan's initial board pose. Carries and reaches with a joint ``path`` (the baselines
that plan in joint space) follow it with the plan's timing, tracked in joint space
through its forward kinematics (:mod:`bimanual.systems.promp_source`); the others follow
the trajectory source's own paths.

A plan that records ``planner["params"]["motion"]["manipulability"] = false`` (the
ablation, :mod:`bimanual.planners.ablation`) is controlled without the QP's
manipulability term: ``QPParams.k_manip`` = 0 in the options' QP parameters, whatever
they set (:func:`PlanQPParams`; a ``make_controller`` gets these options too). A plan
whose carries and reaches are all joint paths is controlled with the posture projector
damped more (``QPParams.posture_damping`` = 0.1 instead of 0.01, where the options leave
it None; :mod:`bimanual.core.qp`). The log
records the weight the controller used, ``qp_k_manip`` (nan: unknown, for a custom
controller without a QP whose options give no QP parameters).

The plant steps at ``SimulationOptions.plant_time_step_s`` (2 ms; the scenario's 1 ms
with None).

The controller's side of the wiring: its collision model samples the board's edges every
``board_edge_spacing_m`` (1 cm) and keeps pairs ``d_safe`` = 5 mm apart
(:func:`default_qp_params`), so that it keeps the board as far from the table and the
obstacle as the planner does and leaves a hand at its grasp (8.4 mm from the board, fingers
open) where it is; it gets the GraspPlanner's ``finger_openings`` and
``grasp_relative_pose`` (the relative pose the welds hold the two TCPs in, which the
cooperative constraint keeps), and leads its position commands by ``a / kp``, kp the
station's arm controller gains (they are inverse dynamics without a reference
acceleration, so they then apply M(q) a).

:class:`SimulationResult` also carries the trajectory source's warnings (what the paths
cannot do as the plan wants, e.g. a carry that sweeps the board into the obstacle), and
the log each weld switch-on's grasp error (``weld_on``).
"""

from __future__ import annotations

import copy
import dataclasses
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Meshcat
from pydrake.math import RigidTransform
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import VectorLogSink, ZeroOrderHold

from .core import kinematics, metrics, panda
from .core.collision import WorkcellCollisionModel
from .core.grasps import Grasp, GripperModel, edge_grasp
from .core.plan import ARMS, ArmGrasp, Certificate, Configuration, Plan, PlanError, Segment
from .core.qp import QPParams
from .core.stability import check_stability
from .core.tasks import Task
from .io import atomic_write, atomic_write_text
from .scenario import Scenario, load_scenario
from .station import (
    REPLAY_FPS,
    BimanualStation,
    ConfigureStationSimulator,
    MakeBimanualStation,
)
from .systems.force_sequencer import ForceSequencer
from .systems.grasp_planner import OPEN_OPENING_M, GraspPlanner, PlanTimeline, TimelineOptions
from .systems.hold_feedforward import HoldFeedforward
from .systems.metrics_logger import ROW_SIZE, MetricsLogger
from .systems.promp_source import MakeProMPTrajectorySource, PathOptions, ProMPTrajectorySource

LOG_FORMAT = "bimanual-simulation-log"
LOG_VERSION = 1


@dataclass(frozen=True)
class SimulationOptions:
    """How a plan is simulated.

    Attributes:
        timeline: durations the timeline adds (:class:`TimelineOptions`).
        paths: the global paths (:class:`PathOptions`).
        control_period_s: period of the QP controller and of the hold feed-forward (which
            runs at the force sample period when that is shorter) [s].
        log_period_s: period of the log [s].
        feedforward: add the hold wrenches' joint torques (else the PID alone holds).
        qp_params: the QP controller's parameters (None: :class:`bimanual.core.qp.QPParams`'
            defaults). The default, :func:`default_qp_params`, keeps pairs 5 mm apart
            (``d_safe``) instead of 1 cm: a hand at its grasp, fingers open, is 8.4 mm from
            the board it straddles, and with 1 cm the QP would push an approaching hand
            back out of its grasp. A plan that leaves the manipulability term out gets
            them with ``k_manip`` = 0 (:func:`PlanQPParams`).
        board_edge_spacing_m: spacing of the board's edge samples in the controller's
            collision rows [m] (``WorkcellCollisionModel(board_edge_spacing=...)``): a row
            is at most half of it below the exact distance, so with ``d_safe`` the QP
            keeps the board's edges ``d_safe + spacing / 2`` (1 cm) from the table and
            the obstacles, as much as the planner's collision margin (with the model's
            2 cm default it would push a board planned 1.3 cm from the table away by
            up to 7 mm, off the poses the next grasps are planned for).
        progress_step_s: simulated time between progress bar updates [s].
        force_sample_period_s: sample the operation forces with a zero-order hold of
            this period [s] (None: evaluate them at every plant step); the default, the
            control period, changes them at the instants the hold feed-forward changes.
        grasp_tolerance_m, grasp_tolerance_rad: a weld switches on only if the hand's TCP
            is this close to its grasp on the board [m, rad]; otherwise the simulation
            stops there (a weld would snap the hand and the board together).
        plant_time_step_s: the plant's time step [s] (None: the scenario's, 1 ms). 2 ms
            by default: the plant's share of the cost halves (the simulation runs about
            1.6 times as fast), the hold is as accurate (the measured grasp wrenches match
            the certificates to 0.01 N), and a weld's switch-on impulse lasts about 30 ms
            instead of 10 (the metrics leave 40 ms out, :data:`bimanual.core.metrics.
            WELD_SETTLE_S`).
        integrator: ``"euler"``: explicit Euler at the plant's step
            (:func:`bimanual.station.ConfigureStationSimulator`: exact for the station's
            only continuous state, a third of the derivative evaluations, the same
            metrics);
            ``"default"``: the Simulator's own (error-controlled RK3).
    """

    timeline: TimelineOptions = field(default_factory=TimelineOptions)
    paths: PathOptions = field(default_factory=PathOptions)
    control_period_s: float = 0.01
    log_period_s: float = 0.01
    feedforward: bool = True
    qp_params: object | None = field(default_factory=lambda: default_qp_params())
    board_edge_spacing_m: float = 0.01
    progress_step_s: float = 0.1
    force_sample_period_s: float | None = 0.01
    grasp_tolerance_m: float = 0.005
    grasp_tolerance_rad: float = 0.05
    plant_time_step_s: float | None = 0.002
    integrator: str = "euler"

    def __post_init__(self) -> None:
        if self.integrator not in ("euler", "default"):
            raise ValueError(
                "SimulationOptions.integrator must be 'euler' or 'default', "
                f"got {self.integrator!r}"
            )
        for name in ("control_period_s", "log_period_s", "progress_step_s", "board_edge_spacing_m"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"SimulationOptions.{name} must be positive")
        if self.plant_time_step_s is not None and not self.plant_time_step_s > 0.0:
            raise ValueError("SimulationOptions.plant_time_step_s must be positive or None")


def default_qp_params() -> QPParams:
    """The QP parameters of a simulation (:class:`SimulationOptions`): the controller's
    defaults with ``d_safe`` = 5 mm."""
    return QPParams(d_safe=0.005)


def PlanManipulability(plan: Plan) -> bool:
    """Whether the plan wants the QP's manipulability term: False when it records
    ``planner["params"]["motion"]["manipulability"]`` false (the ablation), else True."""
    params = (plan.planner or {}).get("params") or {}
    motion = params.get("motion") if isinstance(params, Mapping) else None
    if not isinstance(motion, Mapping):
        return True
    return bool(motion.get("manipulability", True))


JOINT_PATH_POSTURE_DAMPING = 0.1
"""``QPParams.posture_damping`` where the simulation follows a plan's joint paths
(:func:`PlanQPParams`, :mod:`bimanual.core.qp`'s docstring)."""


def PlanFollowsJointPaths(plan: Plan) -> bool:
    """Whether every carry and reach of the plan has a joint ``path`` (a plan made with
    ``motion_check="paths"``, or a baseline's), and it has at least one."""
    moves = [seg for seg in plan.segments if seg.kind in ("carry", "reach")]
    return bool(moves) and all(seg.path is not None for seg in moves)


def PlanQPParams(plan: Plan, qp_params: QPParams | None) -> QPParams | None:
    """The QP parameters a plan is simulated with: ``qp_params`` (None: the controller's
    defaults, :class:`QPParams`), with ``k_manip`` = 0 when the plan leaves the
    manipulability term out (:func:`PlanManipulability`), and ``posture_damping`` =
    :data:`JOINT_PATH_POSTURE_DAMPING` where it is None and the plan's motions are joint
    paths (:func:`PlanFollowsJointPaths`: the posture reference is then the path, and a
    projector that passes the nearly singular direction lets it choose the wrist's way);
    None stays None when nothing changes."""
    changes = {}
    if not PlanManipulability(plan):
        changes["k_manip"] = 0.0
    if PlanFollowsJointPaths(plan) and (qp_params is None or qp_params.posture_damping is None):
        changes["posture_damping"] = JOINT_PATH_POSTURE_DAMPING
    if not changes:
        return qp_params
    return dataclasses.replace(QPParams() if qp_params is None else qp_params, **changes)


@dataclass
class SimulationDiagram:
    """A built simulation and its parts (:func:`MakeSimulationDiagram`).

    Attributes:
        diagram: the root Diagram.
        station, grasp_planner, promp_source, controller, feedforward, force_sequencer,
            logger, log_sink: its systems (force_sequencer None when the plan performs no
            operation).
        plan, scenario, timeline: what it simulates (scenario with the task's board).
        options: the options it was built with (``qp_params`` as :func:`PlanQPParams`
            makes them for the plan).
        arm_instances: per plan arm ("left", "right"), the station's model instance name.
        station_grasps: per model instance name, the grasps whose welds are declared.
    """

    diagram: Diagram
    station: BimanualStation
    grasp_planner: GraspPlanner
    promp_source: ProMPTrajectorySource
    controller: LeafSystem
    feedforward: HoldFeedforward
    force_sequencer: ForceSequencer | None
    logger: MetricsLogger
    log_sink: VectorLogSink
    plan: Plan
    scenario: Scenario
    timeline: PlanTimeline
    arm_instances: dict[str, str]
    station_grasps: dict[str, list[Grasp]]
    options: SimulationOptions = field(default_factory=SimulationOptions)
    collision_model: WorkcellCollisionModel | None = None


@dataclass
class SimulationResult:
    """What :func:`SimulatePlan` measured.

    Attributes:
        metrics: :func:`bimanual.core.metrics.compute_metrics` of the log.
        log: the log arrays (the ``.npz``'s contents).
        wall_time_s: wall-clock time of the simulation loop [s].
        realtime_rate: simulated seconds per wall-clock second.
        sim_time_s: simulated time [s].
        qp_failures: the controller's failed ticks, (t [s], reason).
        warnings: what the paths cannot do as the plan wants
            (:meth:`~bimanual.systems.promp_source.ProMPTrajectorySource.warnings`: a
            carry that sweeps the board into an obstacle, a retreat out of reach).
    """

    metrics: dict
    log: dict[str, np.ndarray]
    wall_time_s: float
    realtime_rate: float
    sim_time_s: float
    qp_failures: list = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


# Building -----------------------------------------------------------------------------


def ScenarioForPlan(
    plan: Plan, scenario: Scenario | None = None, time_step_s: float | None = None
) -> Scenario:
    """The scenario a plan runs in, with the task's board (size, mass) at its initial pose.

    Args:
        plan: the plan.
        scenario: the workcell (None: the plan's, ``plan.scenario`` file and name).
        time_step_s: the plant's time step [s] (None: the scenario's).
    """
    if scenario is None:
        scenario = load_scenario(plan.scenario.get("file"), plan.scenario.get("name", "Default"))
    board = dataclasses.replace(
        scenario.board,
        size_m=[float(v) for v in plan.task.board.size_m],
        mass_kg=float(plan.task.board.mass_kg),
    )
    scenario = dataclasses.replace(scenario, board=board)
    if time_step_s is not None:
        plant_config = copy.copy(scenario.plant_config)
        plant_config.time_step = float(time_step_s)
        scenario = dataclasses.replace(scenario, plant_config=plant_config)
    return scenario


def PlanGrasps(plan: Plan) -> dict[str, list[Grasp]]:
    """Per plan arm, the distinct grasps the plan uses, in order of first use.

    Raises:
        PlanError: one grasp id appears with two different X_BG.
    """
    out: dict[str, dict[str, Grasp]] = {a: {} for a in ARMS}
    for k, config in enumerate([plan.initial, *plan.segments]):
        for arm in ARMS:
            g = config.grasp[arm]
            if g is None:
                continue
            known = out[arm].get(g.id)
            if known is None:
                out[arm][g.id] = Grasp(id=g.id, X_BG=np.asarray(g.X_BG, dtype=float))
            elif not np.allclose(known.X_BG, g.X_BG, atol=1e-9):
                raise PlanError(f"configuration {k}: grasp {g.id!r} of {arm} has another X_BG")
    return {a: list(v.values()) for a, v in out.items()}


def _check_workcell(plan: Plan, station: BimanualStation, arm_instances: Mapping[str, str]):
    for arm in ARMS:
        X = station.X_WBase(arm_instances[arm]).GetAsMatrix4()
        if not np.allclose(X, plan.X_WBase[arm], atol=1e-6):
            raise PlanError(
                f"the plan's base pose of the {arm} arm differs from the scenario's "
                f"({plan.X_WBase[arm][:3, 3].tolist()} vs {X[:3, 3].tolist()} m): "
                "the plan was made for another workcell"
            )


def _default_controller(collision_model, options: SimulationOptions, lead_s2=None):
    try:
        from .systems.qp_controller import QPController
    except ImportError as e:
        raise PlanError(f"the QP controller is not available: {e}") from None
    return QPController(
        collision_model,
        options.qp_params,
        period_s=options.control_period_s,
        acceleration_lead_s2=lead_s2,
    )


def ControllerCollisionModel(
    collision_model: WorkcellCollisionModel, options: SimulationOptions
) -> WorkcellCollisionModel:
    """The QP controller's collision model: the workcell's, its board's edges sampled every
    ``options.board_edge_spacing_m``."""
    return WorkcellCollisionModel(
        collision_model.board_size,
        collision_model.boxes,
        collision_model.X_WBase["left"],
        collision_model.X_WBase["right"],
        self_collision=collision_model.self_collision,
        board_edge_spacing=options.board_edge_spacing_m,
        arm_names=collision_model.arm_names,
    )


def MakeSimulationDiagram(
    plan: Plan,
    scenario: Scenario | None = None,
    meshcat: Meshcat | None = None,
    options: SimulationOptions | None = None,
    make_controller: Callable | None = None,
    collision_layer: bool = False,
) -> SimulationDiagram:
    """Builds the Diagram that simulates ``plan`` (module docstring).

    Args:
        plan: the plan.
        scenario: the workcell (None: the plan's); the board is the task's.
        meshcat: visualise in this Meshcat.
        options: simulation options.
        make_controller: ``make_controller(collision_model, options) -> System`` with the
            QPController's ports (default: the QPController); its ``{arm}.posture_desired``
            inputs are optional (connected when it has them).
        collision_layer: draw the collision geometry in ``meshcat`` too.

    Raises:
        PlanError: the plan does not fit the workcell or its timeline is inconsistent.
    """
    options = options or SimulationOptions()
    qp_params = PlanQPParams(plan, options.qp_params)
    if qp_params is not options.qp_params:
        options = dataclasses.replace(options, qp_params=qp_params)
    scenario = ScenarioForPlan(plan, scenario, options.plant_time_step_s)
    arm_instances = dict(zip(ARMS, scenario.arms, strict=True))
    collision_model = WorkcellCollisionModel.from_scenario(scenario)
    timeline, source = MakeProMPTrajectorySource(
        plan, options.timeline, options.paths, collision_model=collision_model
    )
    grasps = PlanGrasps(plan)
    station_grasps = {arm_instances[a]: g for a, g in grasps.items() if g}

    builder = DiagramBuilder()
    station = builder.AddNamedSystem(
        "station",
        MakeBimanualStation(
            scenario, meshcat=meshcat, grasps=station_grasps, collision_layer=collision_layer
        ),
    )
    _check_workcell(plan, station, arm_instances)
    planner = builder.AddNamedSystem(
        "grasp_planner", GraspPlanner(plan, timeline, carry_wrenches=source.CarryWrenches())
    )
    source = builder.AddNamedSystem("promp_source", source)
    controller_model = ControllerCollisionModel(collision_model, options)
    if make_controller is None:
        # The station's arm controllers are inverse dynamics, tau = M(q) (kp e + kd de/dt)
        # + C + g, with no reference acceleration: a position lead of a / kp makes them
        # apply M(q) a for the commanded acceleration a.
        kp = np.tile(np.asarray(scenario.controller.kp, dtype=float), 2)
        controller = _default_controller(controller_model, options, 1.0 / kp)
    else:
        controller = make_controller(controller_model, options)
    controller = builder.AddNamedSystem("qp_controller", controller)
    # The feed-forward follows the operation forces as often as they are sampled (with a
    # 10 ms feed-forward against 5 ms force steps, every ramp would be off by a step).
    ff_period = options.control_period_s
    if options.force_sample_period_s is not None:
        ff_period = min(ff_period, options.force_sample_period_s)
    feedforward = builder.AddNamedSystem("hold_feedforward", HoldFeedforward(period_s=ff_period))
    logger = builder.AddNamedSystem(
        "metrics_logger",
        MetricsLogger(
            station.plant(), arm_instances, station.board_instance(), station.scene_graph()
        ),
    )
    sink = builder.AddNamedSystem(
        "log", VectorLogSink(ROW_SIZE, publish_period=options.log_period_s)
    )

    connect = builder.Connect
    connect(planner.GetOutputPort("segment"), source.GetInputPort("segment"))
    connect(planner.GetOutputPort("grasp_state"), controller.GetInputPort("grasp_state"))
    connect(station.GetOutputPort("board.state"), controller.GetInputPort("board_state"))
    for arm in ARMS:
        inst = arm_instances[arm]
        state = station.GetOutputPort(f"{inst}.state_estimated")
        connect(state, controller.GetInputPort(f"{arm}.state"))
        connect(state, feedforward.GetInputPort(f"{arm}.state"))
        connect(state, logger.GetInputPort(f"{arm}.state"))
        for name in ("pose_desired", "twist_desired", "tube"):
            connect(source.GetOutputPort(f"{arm}.{name}"), controller.GetInputPort(f"{arm}.{name}"))
        for name in ("posture_desired", "posture_velocity_desired"):
            if controller.HasInputPort(f"{arm}.{name}"):  # optional for a custom one
                connect(
                    source.GetOutputPort(f"{arm}.{name}"), controller.GetInputPort(f"{arm}.{name}")
                )
        connect(
            source.GetOutputPort(f"{arm}.pose_desired"), logger.GetInputPort(f"{arm}.pose_desired")
        )
        for name in ("position_commanded", "velocity_commanded"):
            connect(
                controller.GetOutputPort(f"{arm}.{name}"), station.GetInputPort(f"{inst}.{name}")
            )
        connect(
            planner.GetOutputPort(f"{arm}.gripper_opening"),
            station.GetInputPort(f"{inst}.gripper_position_commanded"),
        )
        connect(
            planner.GetOutputPort(f"{arm}.hold_wrench"),
            feedforward.GetInputPort(f"{arm}.hold_wrench"),
        )
        ff = feedforward.GetOutputPort(f"{arm}.feedforward_torque")
        if options.feedforward:
            connect(ff, station.GetInputPort(f"{inst}.feedforward_torque"))
            connect(ff, logger.GetInputPort(f"{arm}.feedforward_torque"))
        connect(
            station.GetOutputPort(f"{inst}.torque_commanded"),
            logger.GetInputPort(f"{arm}.torque_commanded"),
        )
        connect(
            station.GetOutputPort(f"{inst}.gripper_state_measured"),
            logger.GetInputPort(f"{arm}.gripper_state"),
        )
    connect(station.GetOutputPort("board.state"), logger.GetInputPort("board_state"))
    connect(planner.GetOutputPort("segment"), logger.GetInputPort("segment"))
    connect(planner.GetOutputPort("grasp_state"), logger.GetInputPort("grasp_state"))
    connect(station.GetOutputPort("body_poses"), logger.GetInputPort("body_poses"))
    connect(station.GetOutputPort("reaction_forces"), logger.GetInputPort("reaction_forces"))
    connect(station.GetOutputPort("contact_results"), logger.GetInputPort("contact_results"))
    if controller.HasInputPort("finger_openings"):
        connect(
            planner.GetOutputPort("finger_openings"), controller.GetInputPort("finger_openings")
        )
    if controller.HasInputPort("grasp_relative_pose"):
        connect(
            planner.GetOutputPort("grasp_relative_pose"),
            controller.GetInputPort("grasp_relative_pose"),
        )
    if controller.HasOutputPort("qp_status"):
        connect(controller.GetOutputPort("qp_status"), logger.GetInputPort("qp_status"))

    sequencer = None
    performed = timeline.performed_task()
    if performed is not None:
        sequencer = builder.AddNamedSystem(
            "force_sequencer",
            ForceSequencer(
                performed,
                station.board_body().index(),
                timeline.operation_windows,
                ramp_s=options.timeline.force_ramp_s,
            ),
        )
        connect(station.GetOutputPort("board.state"), sequencer.get_board_state_input_port())
        force = sequencer.get_applied_spatial_force_output_port()
        if options.force_sample_period_s is not None:
            # Sampled: the sequencer's Python output then runs at this rate, not at every
            # plant step (the ramps become staircases of 5 ms steps).
            model = AbstractValue.Make([ExternallyAppliedSpatialForce()])
            model.set_value([])
            hold = builder.AddNamedSystem(
                "force_sample", ZeroOrderHold(options.force_sample_period_s, model)
            )
            connect(force, hold.get_input_port())
            force = hold.get_output_port()
        connect(force, station.GetInputPort("board.applied_spatial_force"))
        connect(
            sequencer.get_active_operation_output_port(), logger.GetInputPort("active_operation")
        )
    connect(logger.GetOutputPort("row"), sink.get_input_port())

    diagram = builder.Build()
    diagram.set_name("bimanual_simulation")
    return SimulationDiagram(
        diagram=diagram,
        station=station,
        grasp_planner=planner,
        promp_source=source,
        controller=controller,
        feedforward=feedforward,
        force_sequencer=sequencer,
        logger=logger,
        log_sink=sink,
        plan=plan,
        scenario=scenario,
        timeline=timeline,
        arm_instances=arm_instances,
        station_grasps=station_grasps,
        options=options,
        collision_model=collision_model,
    )


def _controller_k_manip(sim: SimulationDiagram) -> float:
    """The manipulability weight of the diagram's controller (its QP's, else the options'
    QP parameters'; nan: unknown)."""
    if hasattr(sim.controller, "qp"):
        return float(sim.controller.qp().params.k_manip)
    if isinstance(sim.options.qp_params, QPParams):
        return float(sim.options.qp_params.k_manip)
    return float("nan")


def GraspError(
    sim: SimulationDiagram, root_context, arm: str, grasp_id: str
) -> tuple[float, float]:
    """How far ``arm``'s TCP is from its grasp ``grasp_id`` on the board, as simulated:
    (distance [m], rotation angle [rad])."""
    station, plant = sim.station, sim.station.plant()
    plant_context = plant.GetMyContextFromRoot(root_context)
    inst = plant.GetModelInstanceByName(sim.arm_instances[arm])
    X_WTcp = plant.GetFrameByName("panda_hand_tcp", inst).CalcPoseInWorld(plant_context)
    grasp = next(g for g in sim.station_grasps[sim.arm_instances[arm]] if g.id == grasp_id)
    X_WG = station.GetBoardPose(root_context) @ RigidTransform(grasp.X_BG)
    X_err = X_WTcp.InvertAndCompose(X_WG)
    return float(np.linalg.norm(X_err.translation())), float(X_err.rotation().ToAngleAxis().angle())


def SetInitialConditions(sim: SimulationDiagram, root_context) -> None:
    """Arms at the plan's initial joint positions (fingers on the board when holding,
    else open), the board at its initial pose at rest, the initial grasps' welds on (all
    others off), the controller's integrator at the initial positions."""
    plan, station = sim.plan, sim.station
    thickness = float(plan.task.board.size_m[2])
    for arm in ARMS:
        inst = sim.arm_instances[arm]
        holding = plan.initial.grasp[arm] is not None
        station.SetArmPositions(
            root_context, inst, plan.initial.q[arm], thickness if holding else OPEN_OPENING_M
        )
    station.SetBoardPose(root_context, RigidTransform(plan.initial.X_WB))
    for arm, at_board in sim.timeline.gripper_at_board.items():
        station.SetGripperBoardCollision(root_context, sim.arm_instances[arm], not at_board)
    welds = sim.timeline.welds_at(0.0)
    station.SetActiveGrasps(
        root_context,
        {
            sim.arm_instances[a]: welds[a]
            for a in ARMS
            if sim.station_grasps.get(sim.arm_instances[a])
        },
    )
    if hasattr(sim.controller, "SetInitialPositions"):
        sim.controller.SetInitialPositions(
            sim.controller.GetMyMutableContextFromRoot(root_context),
            plan.initial.q["left"],
            plan.initial.q["right"],
        )


# The log --------------------------------------------------------------------------------


def PlanLogArrays(plan: Plan, timeline: PlanTimeline) -> dict[str, np.ndarray]:
    """The plan's numbers that :func:`bimanual.core.metrics.compute_metrics` needs."""
    segs = timeline.segments
    return {
        "format": np.array(LOG_FORMAT),
        "version": np.array(LOG_VERSION),
        "segment_start_s": np.array([s.start_s for s in segs]),
        "segment_end_s": np.array([s.end_s for s in segs]),
        "segment_kind": np.array([s.kind for s in segs]),
        "segment_X_WB": np.array([s.X_WB for s in plan.segments]),
        "operation_ids": np.array(
            [plan.task.operations[h].id for h in timeline.operations], dtype=str
        ),
        "operation_windows": timeline.operation_windows.copy(),
        "task_operations": np.array(len(plan.task.operations)),
        "X_WBase_left": np.asarray(plan.X_WBase["left"], dtype=float),
        "X_WBase_right": np.asarray(plan.X_WBase["right"], dtype=float),
        # The grasp-load check against the gripper's own box, not the plan's claim.
        "w_min": GripperModel().wrench_box()[0],
        "w_max": GripperModel().wrench_box()[1],
        "tau_max": np.asarray(plan.tau_max, dtype=float),
        "regrasps": np.array(plan.regrasps()),
        "intermediate_configurations": np.array(plan.intermediates()),
        "planning_time_s": np.array(float(plan.stats.get("planning_time_s", float("nan")))),
        "execution_end_s": np.array(timeline.execution_end_s),
        "weld_settle_s": np.array(metrics.WELD_SETTLE_S),
        "end_s": np.array(timeline.end_s),
        "gripper_at_board_initial": np.array([timeline.gripper_at_board[a] for a in ARMS]),
        "gripper_events": np.array(
            [(t, ARMS.index(a), float(at)) for t, a, at in timeline.gripper_events], dtype=float
        ).reshape(-1, 3),
    }


def WorkcellLogArrays(collision_model: WorkcellCollisionModel) -> dict[str, np.ndarray]:
    """The workcell's static boxes and the board's size, for the clearances of
    :func:`bimanual.core.metrics.compute_metrics`."""
    boxes = collision_model.boxes
    return {
        "box_names": np.array([b.name for b in boxes], dtype=str),
        "box_sizes": np.array([b.size for b in boxes], dtype=float).reshape(-1, 3),
        "box_poses": np.array([b.X_WBox for b in boxes], dtype=float).reshape(-1, 4, 4),
        "board_size": np.asarray(collision_model.board_size, dtype=float),
    }


def SaveLog(path: str | Path, log: Mapping[str, np.ndarray]) -> Path:
    """Writes a log as a compressed ``.npz`` (atomically)."""

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **{k: np.asarray(v) for k, v in log.items()})

    return atomic_write(path, write)


def LoadLog(path: str | Path) -> dict[str, np.ndarray]:
    """Reads a log written by :func:`SaveLog`."""
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


# Running --------------------------------------------------------------------------------


def SimulatePlan(
    plan: Plan,
    scenario: Scenario | None = None,
    *,
    meshcat: Meshcat | None = None,
    html: str | Path | None = None,
    log_path: str | Path | None = None,
    progress: bool = True,
    options: SimulationOptions | None = None,
    make_controller: Callable | None = None,
    warn: Callable[[str], None] | None = None,
    collision_layer: bool = False,
) -> SimulationResult:
    """Simulates ``plan`` to the end of its last segment and measures it.

    Args:
        plan: the plan.
        scenario: the workcell (None: the plan's).
        meshcat: record into this Meshcat; ``html`` then receives the replay. The task is
            drawn on the board and the active operation's force shows as an arrow
            (:mod:`bimanual.replay`).
        html: path of a self-contained HTML replay (needs ``meshcat``).
        log_path: write the log (``.npz``) here.
        progress: show a progress bar over simulated time (tqdm): simulated seconds to
            0.1 s and the real-time rate so far.
        options: simulation options.
        make_controller: see :func:`MakeSimulationDiagram`.
        collision_layer: record the collision geometry too (hidden by default; about a
            third of a replay's size).
        warn: called with each of the trajectory source's warnings (what the paths cannot
            do as the plan wants) before the run starts; they are also in the result.
    """
    if html is not None and meshcat is None:
        raise ValueError("an HTML replay needs a Meshcat")
    options = options or SimulationOptions()
    sim = MakeSimulationDiagram(plan, scenario, meshcat, options, make_controller,
                                collision_layer)  # fmt: skip
    if warn is not None:
        for w in sim.promp_source.warnings():
            warn(w)
    simulator = Simulator(sim.diagram)
    if options.integrator == "euler":
        ConfigureStationSimulator(simulator, sim.station)
    context = simulator.get_mutable_context()
    SetInitialConditions(sim, context)
    station = sim.station

    end = sim.timeline.end_s
    stops = set(np.arange(options.progress_step_s, end, options.progress_step_s).tolist())
    events: dict[float, list] = {}
    for t_event, arm, grasp_id, on in sim.timeline.weld_events:
        events.setdefault(t_event, []).append((arm, grasp_id, on))
    gripper_events: dict[float, list] = {}
    for t_event, arm, at_board in sim.timeline.gripper_events:
        gripper_events.setdefault(t_event, []).append((arm, at_board))
    stops |= set(events) | set(gripper_events) | {end}
    from tqdm import tqdm

    abort = None
    weld_errors: list[tuple[float, int, float, float]] = []  # (t, arm index, m, rad)
    if meshcat is not None:
        meshcat.StartRecording(REPLAY_FPS, set_visualizations_while_recording=False)
    start = time.perf_counter()
    simulator.Initialize()
    arrows, tcp_lines = {}, {}
    if meshcat is not None:  # after Initialize: the visualiser deletes its prefix there
        from .replay import DrawTask, DrawTcpPaths

        arrows = DrawTask(meshcat, plan.task)
        tcp_lines = DrawTcpPaths(meshcat, sim.timeline, sim.promp_source)
    # Simulated seconds to 0.1 s, and the real-time rate so far (the postfix).
    bar_format = (
        "{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s simulated "
        "[{elapsed}<{remaining}{postfix}]"
    )
    with tqdm(total=round(end, 3), unit="s", desc="simulate", disable=not progress,
              bar_format=bar_format) as bar:  # fmt: skip
        for stop in sorted(stops):
            simulator.AdvanceTo(stop)
            for arm, at_board in gripper_events.get(stop, []):
                # A gripper at the board (grasping, holding, releasing) does not collide
                # with it; a free one does.
                station.SetGripperBoardCollision(context, sim.arm_instances[arm], not at_board)
            for arm, grasp_id, on in events.get(stop, []):
                inst = sim.arm_instances[arm]
                if on:
                    error = GraspError(sim, context, arm, grasp_id)
                    weld_errors.append((stop, ARMS.index(arm), *error))
                    if (
                        error[0] > options.grasp_tolerance_m
                        or error[1] > options.grasp_tolerance_rad
                    ):
                        abort = (
                            f"the {arm} hand missed its grasp {grasp_id} at t = {stop:.2f} s by "
                            f"{1e3 * error[0]:.1f} mm and {error[1]:.3f} rad"
                        )
                        break
                    station.SetActiveGrasps(context, {inst: grasp_id})
                else:
                    station.SetGraspActive(context, inst, grasp_id, False)
            wall_so_far = time.perf_counter() - start
            if progress and wall_so_far > 0:
                bar.set_postfix_str(f"{stop / wall_so_far:.2f}x real time", refresh=False)
            bar.update(round(stop - bar.n, 6))
            if abort is not None:
                break
    wall = time.perf_counter() - start
    if meshcat is not None:
        from .replay import RecordOperationForces, RecordTcpPaths

        op_ids = [plan.task.operations[h].id for h in sim.timeline.operations]
        RecordOperationForces(meshcat, arrows, op_ids, sim.timeline.operation_windows,
                              context.get_time())  # fmt: skip
        RecordTcpPaths(meshcat, tcp_lines, sim.timeline, context.get_time())
        meshcat.StopRecording()
        meshcat.PublishRecording()
        if html is not None:
            atomic_write_text(html, meshcat.StaticHtml())

    sim_end = context.get_time()
    log_data = sim.log_sink.FindLog(context)
    log = {"t": log_data.sample_times().copy()}
    log.update(MetricsLogger.Split(log_data.data()))
    log.update(PlanLogArrays(plan, sim.timeline))
    if sim.collision_model is not None:
        log.update(WorkcellLogArrays(sim.collision_model))
    log["body_names"] = np.array(sim.logger.BodyNames(), dtype=str)
    log["sim_end_s"] = np.array(sim_end)
    log["wall_time_s"] = np.array(wall)
    log["abort_reason"] = np.array("" if abort is None else abort)
    log["weld_on"] = np.array(weld_errors, dtype=float).reshape(-1, 4)
    log["qp_k_manip"] = np.array(_controller_k_manip(sim))
    result_metrics = metrics.compute_metrics(log)
    if log_path is not None:
        SaveLog(log_path, log)
    failures = list(sim.controller.failures()) if hasattr(sim.controller, "failures") else []
    return SimulationResult(
        metrics=result_metrics,
        log=log,
        wall_time_s=wall,
        realtime_rate=sim_end / wall if wall > 0 else float("nan"),
        sim_time_s=sim_end,
        qp_failures=failures,
        warnings=sim.promp_source.warnings(),
    )


# A hand-built plan ----------------------------------------------------------------------


def hold_plan(
    scenario: Scenario,
    task: Task,
    *,
    carry_to: np.ndarray | None = None,
    carry_s: float = 2.0,
) -> Plan:
    """A plan without a planner: the default two-arm hold (:func:`bimanual.hold.
    DefaultHoldGrasps`, joint positions from :func:`bimanual.core.kinematics.best_ik`) at
    the scenario's board pose, optionally a two-arm carry to ``carry_to`` (4, 4) over
    ``carry_s`` [s], then every operation of ``task`` at that pose; certificates from
    :func:`bimanual.core.stability.check_stability`.

    Raises:
        PlanError: a grasp is out of reach.
    """
    size = task.board.size_m
    grasps = {"left": edge_grasp(size, "+x", 0.0, "a"), "right": edge_grasp(size, "-x", 0.0, "b")}
    model = WorkcellCollisionModel.from_scenario(scenario)
    X_WBase = {a: model.X_WBase[a].copy() for a in ARMS}
    gripper = GripperModel()
    w_min, w_max = gripper.wrench_box()
    mass = task.board.mass_kg

    def config(X_WB: np.ndarray, q_near: dict | None = None) -> dict:
        q = {}
        for arm in ARMS:
            X_BaseG = np.linalg.inv(X_WBase[arm]) @ X_WB @ grasps[arm].X_BG
            q_arm, ok = kinematics.best_ik(X_BaseG)
            if not ok:
                raise PlanError(f"{arm}: grasp {grasps[arm].id} is out of reach")
            q[arm] = q_arm
        return q

    def certificate(X_WB, q, op=None) -> Certificate:
        result = check_stability(
            X_WB,
            [grasps[a] for a in ARMS],
            [q[a] for a in ARMS],
            [X_WBase[a] for a in ARMS],
            mass,
            None if op is None else op.wrench_B(),
            gripper=gripper,
        )
        return Certificate(
            None if op is None else op.id,
            result.u,
            {a: result.w_G[i] for i, a in enumerate(ARMS)},
            {a: result.tau[i] for i, a in enumerate(ARMS)},
        )

    held = {a: ArmGrasp(grasps[a].id, grasps[a].X_BG) for a in ARMS}
    X_WB0 = scenario.board.initial_pose().GetAsMatrix4()
    q0 = config(X_WB0)
    initial = Configuration(X_WB0, dict(held), q0, [certificate(X_WB0, q0)])
    segments = []
    X_WB, q = X_WB0, q0
    if carry_to is not None:
        X_WB = np.asarray(carry_to, dtype=float)
        q = config(X_WB)
        segments.append(
            Segment(X_WB, dict(held), q, [certificate(X_WB, q)], kind="carry", duration_s=carry_s)
        )
    segments.append(
        Segment(
            X_WB,
            dict(held),
            q,
            [certificate(X_WB, q, op) for op in task.operations],
            kind="operate",
            operations=[op.id for op in task.operations],
            duration_s=task.total_duration_s,
        )
    )
    return Plan(
        task=task,
        X_WBase=X_WBase,
        w_min=w_min,
        w_max=w_max,
        tau_max=panda.TAU_MAX.copy(),
        initial=initial,
        segments=segments,
        planner={"name": "hold", "online": False, "seed": 0, "params": {}},
        stats={"regrasps": 0, "intermediates": 0, "planning_time_s": 0.0},
    )
