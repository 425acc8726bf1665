"""The two-Panda workcell as one Drake Diagram: plant, scene graph, arm controllers, grasps.

:func:`MakeBimanualStation` builds a :class:`BimanualStation`:

- a discrete MultibodyPlant (SAP, 1 ms by default) and SceneGraph with the table, the
  obstacle, two Pandas with hands (model instances named by ``scenario.arms``) and the
  board, a free body built from ``scenario.board``;
- per arm, an inverse dynamics controller on a control plant of one Panda (gravity,
  Coriolis and the arm's own inertia compensated; PID in joint space), tracking the
  commanded joint positions and velocities, with the fingers position-controlled to the
  commanded opening and an optional feed-forward joint torque added;
- grasps as weld constraints between ``panda_hand`` (at the TCP) and the board, one per
  declared (arm, grasp), switched on and off at run time with
  :meth:`BimanualStation.SetGraspActive`. A holding arm's gripper (link 7 to the fingers)
  does not collide with the board: the weld models the grasp; a free one does, once its
  filter is lifted in the context (:meth:`BimanualStation.SetGripperBoardCollision`; a
  new context filters both);
- Meshcat visualisation when a Meshcat is given (illustration, plus collision geometry
  hidden by default).

.. pydrake_system::

    name: BimanualStation
    input_ports:
    - panda_left.position_commanded
    - panda_left.velocity_commanded (optional, zero)
    - panda_left.feedforward_torque (optional, zero)
    - panda_left.gripper_position_commanded (optional, board thickness)
    - panda_right.position_commanded
    - panda_right.velocity_commanded (optional, zero)
    - panda_right.feedforward_torque (optional, zero)
    - panda_right.gripper_position_commanded (optional, board thickness)
    - board.applied_spatial_force (optional)
    output_ports:
    - panda_left.position_measured
    - panda_left.velocity_estimated
    - panda_left.state_estimated
    - panda_left.torque_commanded
    - panda_left.gripper_state_measured
    - panda_right.position_measured
    - panda_right.velocity_estimated
    - panda_right.state_estimated
    - panda_right.torque_commanded
    - panda_right.gripper_state_measured
    - board.state
    - body_poses
    - contact_results
    - reaction_forces
    - query_object
    - plant_state

Units: joint positions [rad], velocities [rad/s], torques [N m]; the gripper command is
the opening between the fingers [m] (each finger moves half of it), the gripper state
is (opening [m], opening rate [m/s]).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from pydrake.geometry import (
    CollisionFilterDeclaration,
    GeometrySet,
    Meshcat,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    Role,
)
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import ModelDirectives, Parser, ProcessModelDirectives
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex
from pydrake.systems.controllers import InverseDynamicsController
from pydrake.systems.framework import Context, Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Adder, MatrixGain

from .core import panda
from .core.collision import GRIPPER_BODIES
from .core.grasps import Grasp
from .models import PANDA_URDF_URL, ConfigureParser
from .scenario import BoardParams, Scenario

BOARD_MODEL = "board"
REPLAY_FPS = 32.0
"""Frames per second of the Meshcat visualisers and of recordings (StartRecording):
half Drake's default 64, which nearly halves a replay's size (the demo's: 20.5 MB at 64,
11.5 MB at 32) and halves the visualiser's work; the motions are slow enough for 32 to
look smooth."""
BOARD_BODY = "board"
_NQ = panda.NUM_JOINTS + 2  # arm joints + two fingers


def BoardSdf(board: BoardParams, name: str = BOARD_MODEL) -> str:
    """SDFormat text of the board: one uniform box body ``board`` with its frame at the COM."""
    lx, ly, lz = (float(v) for v in board.size_m)
    m = float(board.mass_kg)
    ixx, iyy, izz = (m / 12 * (ly**2 + lz**2), m / 12 * (lx**2 + lz**2), m / 12 * (lx**2 + ly**2))
    mu = float(board.friction)
    return f"""<?xml version="1.0"?>
<sdf version="1.9" xmlns:drake="http://drake.mit.edu">
  <model name="{name}">
    <link name="{BOARD_BODY}">
      <inertial>
        <mass>{m}</mass>
        <inertia>
          <ixx>{ixx}</ixx><iyy>{iyy}</iyy><izz>{izz}</izz>
          <ixy>0</ixy><ixz>0</ixz><iyz>0</iyz>
        </inertia>
      </inertial>
      <collision name="collision">
        <geometry><box><size>{lx} {ly} {lz}</size></box></geometry>
        <drake:proximity_properties>
          <drake:mu_dynamic>{mu}</drake:mu_dynamic>
          <drake:mu_static>{mu}</drake:mu_static>
        </drake:proximity_properties>
      </collision>
      <visual name="visual">
        <geometry><box><size>{lx} {ly} {lz}</size></box></geometry>
        <material><diffuse>0.87 0.72 0.50 1</diffuse></material>
      </visual>
    </link>
  </model>
</sdf>
"""


def AddBoard(plant: MultibodyPlant, board: BoardParams) -> ModelInstanceIndex:
    """Adds the board to ``plant`` as a free body; returns its model instance."""
    (instance,) = Parser(plant).AddModelsFromString(BoardSdf(board), "sdf")
    return instance


def MakePandaControlPlant() -> MultibodyPlant:
    """A continuous plant of one Panda with hand, base welded to the world, for control."""
    plant = MultibodyPlant(time_step=0.0)
    parser = ConfigureParser(Parser(plant))
    (arm,) = parser.AddModels(url=PANDA_URDF_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("panda_link0", arm))
    plant.Finalize()
    return plant


class _ArmCommand(LeafSystem):
    """Turns an arm's commands into the controller's desired state and feed-forward.

    Inputs: position (7) [rad]; velocity (7) [rad/s], feedforward_torque (7) [N m],
    gripper_position (1) [m] are optional: unconnected, they read as zero, zero, and
    ``default_opening``.
    Outputs: desired_state (18) = [q_arm, w/2, w/2, v_arm, 0, 0]; feedforward (9).
    """

    def __init__(self, default_opening: float):
        super().__init__()
        self._default_opening = float(default_opening)
        self._q = self.DeclareVectorInputPort("position", panda.NUM_JOINTS)
        self._v = self.DeclareVectorInputPort("velocity", panda.NUM_JOINTS)
        self._tau = self.DeclareVectorInputPort("feedforward_torque", panda.NUM_JOINTS)
        self._w = self.DeclareVectorInputPort("gripper_position", 1)
        # Each output depends on its own inputs only (not on time or state): cached
        # between steps while they do not change (the position command changes at every
        # step, the feed-forward at the control rate: separate prerequisites keep the
        # feed-forward's output cached meanwhile).
        commands = {self._q.ticket(), self._v.ticket(), self._w.ticket()}
        self.DeclareVectorOutputPort(
            "desired_state", 2 * _NQ, self.CalcDesiredState, prerequisites_of_calc=commands
        )
        self.DeclareVectorOutputPort(
            "feedforward", _NQ, self.CalcFeedforward, prerequisites_of_calc={self._tau.ticket()}
        )

    def CalcDesiredState(self, context: Context, output) -> None:
        x = np.zeros(2 * _NQ)
        x[:7] = self._q.Eval(context)
        if self._v.HasValue(context):
            x[_NQ : _NQ + 7] = self._v.Eval(context)
        width = self._w.Eval(context)[0] if self._w.HasValue(context) else self._default_opening
        x[7:9] = min(max(0.5 * float(width), 0.0), panda.FINGER_TRAVEL)
        output.SetFromVector(x)

    def CalcFeedforward(self, context: Context, output) -> None:
        tau = np.zeros(_NQ)
        if self._tau.HasValue(context):
            tau[:7] = self._tau.Eval(context)
        output.SetFromVector(tau)


def _selector(rows: Sequence[Sequence[int]], n: int) -> np.ndarray:
    """A matrix whose row i sums the entries ``rows[i]`` of an n-vector."""
    S = np.zeros((len(rows), n))
    for i, cols in enumerate(rows):
        S[i, list(cols)] = 1.0
    return S


class BimanualStation(Diagram):
    """The workcell Diagram; see the module docstring for its ports.

    Use :func:`MakeBimanualStation` to build one. Context helpers take the *root* context
    of the diagram that contains the station (the station's own context when the station
    is the root).
    """

    def __init__(
        self,
        scenario: Scenario,
        meshcat: Meshcat | None = None,
        grasps: Mapping[str, Sequence[Grasp]] | None = None,
        collision_layer: bool = False,
    ):
        super().__init__()
        scenario.validate()
        grasps = dict(grasps or {})
        for arm in grasps:
            if arm not in scenario.arms:
                raise ValueError(f"grasps given for unknown arm {arm!r}; arms are {scenario.arms}")
        self._scenario = scenario
        self.arms = tuple(scenario.arms)

        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlant(scenario.plant_config, builder)
        plant.set_name("plant")
        parser = ConfigureParser(Parser(plant))
        ProcessModelDirectives(ModelDirectives(directives=scenario.directives), plant, parser)
        for arm in self.arms:
            if not plant.HasModelInstanceNamed(arm):
                raise ValueError(f"the scenario's directives add no model instance named {arm!r}")
        board_instance = AddBoard(plant, scenario.board)
        board_body = plant.GetBodyByName(BOARD_BODY, board_instance)

        # Grasps: one weld per declared (arm, grasp), P = the TCP on the hand, Q = G on B.
        self._grasp_constraints: dict[tuple[str, str], object] = {}
        self._grasps: dict[tuple[str, str], Grasp] = {}
        for arm, arm_grasps in grasps.items():
            instance = plant.GetModelInstanceByName(arm)
            hand = plant.GetBodyByName("panda_hand", instance)
            # panda_hand_tcp is its own (massless) body welded to the hand, so its offset
            # cannot be read from the frame before Finalize; it is panda.D_HAND_TCP along z.
            X_HandTcp = RigidTransform([0.0, 0.0, panda.D_HAND_TCP])
            for grasp in arm_grasps:
                key = (arm, grasp.id)
                if key in self._grasp_constraints:
                    raise ValueError(f"grasp {grasp.id!r} declared twice for {arm}")
                self._grasp_constraints[key] = plant.AddWeldConstraint(
                    hand, X_HandTcp, board_body, RigidTransform(grasp.X_BG)
                )
                self._grasps[key] = grasp

        # The weld is the grasp: a holding gripper does not collide with the board. In the
        # model (and so in a new context) both grippers are filtered against the board;
        # SetGripperBoardCollision lifts the filter of a free gripper in one context.
        board_geometries = GeometrySet(plant.GetCollisionGeometriesForBody(board_body))
        self._board_geometries = board_geometries
        self._gripper_geometries: dict[str, GeometrySet] = {}
        for arm in self.arms:
            instance = plant.GetModelInstanceByName(arm)
            gripper = [plant.GetBodyByName(name, instance) for name in GRIPPER_BODIES]
            ids = [g for body in gripper for g in plant.GetCollisionGeometriesForBody(body)]
            self._gripper_geometries[arm] = GeometrySet(ids)
            scene_graph.collision_filter_manager().Apply(
                CollisionFilterDeclaration().ExcludeBetween(GeometrySet(ids), board_geometries)
            )

        plant.Finalize()
        # The bases are welded to the world: their poses are fixed once finalized.
        default_context = plant.CreateDefaultContext()
        self._X_WBase = {
            arm: plant.CalcRelativeTransform(
                default_context,
                plant.world_frame(),
                plant.GetFrameByName("panda_link0", plant.GetModelInstanceByName(arm)),
            )
            for arm in self.arms
        }
        self._plant = plant
        self._scene_graph = scene_graph
        self._board_instance = board_instance
        self._board_body = board_body

        # Controllers.
        gains = scenario.controller
        kp = np.r_[gains.kp, gains.gripper_kp, gains.gripper_kp]
        ki = np.r_[gains.ki, 0.0, 0.0]
        kd = np.r_[gains.kd, gains.gripper_kd, gains.gripper_kd]
        thickness = float(scenario.board.size_m[2])
        self._control_plants = {}
        for arm in self.arms:
            instance = plant.GetModelInstanceByName(arm)
            if plant.num_positions(instance) != _NQ or plant.num_actuators(instance) != _NQ:
                raise ValueError(f"{arm}: expected a Panda with hand ({_NQ} positions, actuators)")
            control_plant = MakePandaControlPlant()
            self._control_plants[arm] = control_plant
            controller = builder.AddNamedSystem(
                f"{arm}.controller",
                InverseDynamicsController(control_plant, kp, ki, kd, False),
            )
            command = builder.AddNamedSystem(f"{arm}.command", _ArmCommand(thickness))
            adder = builder.AddNamedSystem(f"{arm}.torque_sum", Adder(2, _NQ))
            state = plant.get_state_output_port(instance)
            builder.Connect(state, controller.get_input_port_estimated_state())
            builder.Connect(
                command.GetOutputPort("desired_state"), controller.get_input_port_desired_state()
            )
            builder.Connect(controller.get_output_port_control(), adder.get_input_port(0))
            builder.Connect(command.GetOutputPort("feedforward"), adder.get_input_port(1))
            builder.Connect(adder.get_output_port(), plant.get_actuation_input_port(instance))

            builder.ExportInput(command.GetInputPort("position"), f"{arm}.position_commanded")
            builder.ExportInput(command.GetInputPort("velocity"), f"{arm}.velocity_commanded")
            builder.ExportInput(
                command.GetInputPort("feedforward_torque"), f"{arm}.feedforward_torque"
            )
            builder.ExportInput(
                command.GetInputPort("gripper_position"), f"{arm}.gripper_position_commanded"
            )

            arm_q = [[i] for i in range(7)]
            arm_v = [[_NQ + i] for i in range(7)]
            selections = {
                "position_measured": (arm_q, 2 * _NQ, state),
                "velocity_estimated": (arm_v, 2 * _NQ, state),
                "state_estimated": (arm_q + arm_v, 2 * _NQ, state),
                "gripper_state_measured": ([[7, 8], [_NQ + 7, _NQ + 8]], 2 * _NQ, state),
                "torque_commanded": (arm_q, _NQ, adder.get_output_port()),
            }
            for name, (rows, n, source) in selections.items():
                gain = builder.AddNamedSystem(f"{arm}.{name}", MatrixGain(_selector(rows, n)))
                builder.Connect(source, gain.get_input_port())
                builder.ExportOutput(gain.get_output_port(), f"{arm}.{name}")

        builder.ExportInput(
            plant.get_applied_spatial_force_input_port(), "board.applied_spatial_force"
        )
        builder.ExportOutput(plant.get_state_output_port(board_instance), "board.state")
        builder.ExportOutput(plant.get_body_poses_output_port(), "body_poses")
        builder.ExportOutput(plant.get_contact_results_output_port(), "contact_results")
        builder.ExportOutput(plant.get_reaction_forces_output_port(), "reaction_forces")
        builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")
        builder.ExportOutput(plant.get_state_output_port(), "plant_state")

        if meshcat is not None:
            MeshcatVisualizer.AddToBuilder(
                builder,
                scene_graph,
                meshcat,
                MeshcatVisualizerParams(prefix="visual", publish_period=1.0 / REPLAY_FPS),
            )
            SetWorkcellCamera(meshcat)
        if meshcat is not None and collision_layer:
            MeshcatVisualizer.AddToBuilder(
                builder,
                scene_graph,
                meshcat,
                MeshcatVisualizerParams(
                    role=Role.kProximity,
                    prefix="collision",
                    visible_by_default=False,
                    publish_period=1.0 / REPLAY_FPS,
                ),
            )
        builder.BuildInto(self)
        self.set_name("bimanual_station")

    # Accessors --------------------------------------------------------------------------

    def plant(self) -> MultibodyPlant:
        return self._plant

    def scene_graph(self):
        return self._scene_graph

    def scenario(self) -> Scenario:
        return self._scenario

    def board_body(self):
        return self._board_body

    def board_instance(self) -> ModelInstanceIndex:
        return self._board_instance

    def control_plant(self, arm: str) -> MultibodyPlant:
        return self._control_plants[self._check_arm(arm)]

    def grasps(self, arm: str) -> list[Grasp]:
        """The grasps declared for ``arm``, in declaration order."""
        self._check_arm(arm)
        return [g for (a, _), g in self._grasps.items() if a == arm]

    def X_WBase(self, arm: str) -> RigidTransform:
        """Pose of ``arm``'s base (``panda_link0``) in the world (welded, so fixed)."""
        return self._X_WBase[self._check_arm(arm)]

    # Context helpers --------------------------------------------------------------------

    def _plant_context(self, root_context: Context) -> Context:
        return self._plant.GetMyMutableContextFromRoot(root_context)

    def _check_arm(self, arm: str) -> str:
        if arm not in self.arms:
            raise ValueError(f"unknown arm {arm!r}; arms are {self.arms}")
        return arm

    def SetGraspActive(self, root_context: Context, arm: str, grasp_id: str, active: bool) -> None:
        """Switches the weld of ``arm``'s grasp ``grasp_id`` on or off."""
        key = (self._check_arm(arm), grasp_id)
        if key not in self._grasp_constraints:
            declared = [g for (a, g) in self._grasp_constraints if a == arm]
            raise ValueError(f"no grasp {grasp_id!r} declared for {arm}; declared: {declared}")
        self._plant.SetConstraintActiveStatus(
            self._plant_context(root_context), self._grasp_constraints[key], bool(active)
        )

    def SetActiveGrasps(self, root_context: Context, active: Mapping[str, str | None]) -> None:
        """For each arm in ``active``, switches on its grasp ``active[arm]`` (None: none) and
        switches off every other grasp of that arm."""
        for arm, grasp_id in active.items():
            self._check_arm(arm)
            if grasp_id is not None and (arm, grasp_id) not in self._grasp_constraints:
                raise ValueError(f"no grasp {grasp_id!r} declared for {arm}")
            for a, g in self._grasp_constraints:
                if a == arm:
                    self.SetGraspActive(root_context, arm, g, g == grasp_id)

    def SetGripperBoardCollision(self, root_context: Context, arm: str, collides: bool) -> None:
        """Whether ``arm``'s gripper (:data:`bimanual.core.collision.GRIPPER_BODIES`: link 7,
        link 8, the hand and the fingers) collides with the board in this context. A new
        context has it filtered for both arms (a holding gripper: the weld is the grasp);
        a free gripper should collide, so that a hand that runs into the board pushes it
        and the contact shows in ``contact_results``."""
        self._check_arm(arm)
        sg_context = self._scene_graph.GetMyMutableContextFromRoot(root_context)
        manager = self._scene_graph.collision_filter_manager(sg_context)
        declaration = CollisionFilterDeclaration()
        if collides:
            declaration.AllowBetween(self._gripper_geometries[arm], self._board_geometries)
        else:
            declaration.ExcludeBetween(self._gripper_geometries[arm], self._board_geometries)
        manager.Apply(declaration)

    def GetActiveGrasps(self, root_context: Context) -> dict[str, list[str]]:
        """The ids of the active grasps of each arm."""
        plant_context = self._plant_context(root_context)
        out: dict[str, list[str]] = {arm: [] for arm in self.arms}
        for (arm, g), cid in self._grasp_constraints.items():
            if self._plant.GetConstraintActiveStatus(plant_context, cid):
                out[arm].append(g)
        return out

    def SetArmPositions(
        self, root_context: Context, arm: str, q: np.ndarray, gripper_opening: float | None = None
    ) -> None:
        """Sets ``arm``'s joint positions [rad] (and finger opening [m]); zero velocities."""
        plant = self._plant
        instance = plant.GetModelInstanceByName(self._check_arm(arm))
        plant_context = self._plant_context(root_context)
        q_all = plant.GetPositions(plant_context, instance)
        q_all[:7] = np.asarray(q, dtype=float).reshape(7)
        if gripper_opening is not None:
            q_all[7:9] = 0.5 * float(gripper_opening)
        plant.SetPositions(plant_context, instance, q_all)
        plant.SetVelocities(plant_context, instance, np.zeros(_NQ))

    def GetArmPositions(self, root_context: Context, arm: str) -> np.ndarray:
        plant = self._plant
        instance = plant.GetModelInstanceByName(self._check_arm(arm))
        return plant.GetPositions(self._plant_context(root_context), instance)[:7].copy()

    def SetBoardPose(self, root_context: Context, X_WB: RigidTransform) -> None:
        """Places the board at ``X_WB``, at rest."""
        plant_context = self._plant_context(root_context)
        self._plant.SetFreeBodyPose(plant_context, self._board_body, X_WB)
        self._plant.SetVelocities(plant_context, self._board_instance, np.zeros(6))

    def GetBoardPose(self, root_context: Context) -> RigidTransform:
        return self._plant.EvalBodyPoseInWorld(self._plant_context(root_context), self._board_body)


# The default view: from the front (+x), a little to the right arm's side and above, at
# the board: both arms side by side, neither hiding the other.
CAMERA_IN_WORLD = np.array([1.9, -0.7, 1.1])
CAMERA_TARGET_IN_WORLD = np.array([0.3, 0.0, 0.3])


def SetWorkcellCamera(meshcat: Meshcat) -> None:
    """Points ``meshcat``'s camera at the workcell (:data:`CAMERA_IN_WORLD`, looking at
    :data:`CAMERA_TARGET_IN_WORLD`); a recording's HTML replay keeps it."""
    meshcat.SetCameraPose(CAMERA_IN_WORLD, CAMERA_TARGET_IN_WORLD)


def ConfigureStationSimulator(simulator, station: BimanualStation) -> None:
    """Sets ``simulator``'s integrator for a Diagram around ``station``: explicit Euler
    with the plant's time step as its largest step.

    The station's only continuous state is the arm controllers' integral of the position
    error (``InverseDynamicsController``'s PID). Its integrand, the desired minus the
    measured state, is constant between the discrete plant's steps (and the commands
    change only at discrete updates), so one Euler step per plant step integrates it
    exactly (to rounding) with one derivative evaluation, where the Simulator's default,
    error-controlled RK3, evaluates it three times per step (9,510 evaluations against
    3,168 on bench_simulate's 6.3 s plan; the shipped scenario's ki is 0, so the integral
    does not even act). Every metric comes out the same; the runs were 1.05-1.4x faster
    on this project's host (BENCHMARKS.md)."""
    from pydrake.systems.analysis import ResetIntegratorFromFlags

    ResetIntegratorFromFlags(simulator, "explicit_euler", float(station.plant().time_step()))


def MakeBimanualStation(
    scenario: Scenario,
    meshcat: Meshcat | None = None,
    grasps: Mapping[str, Sequence[Grasp]] | None = None,
    collision_layer: bool = False,
) -> BimanualStation:
    """Builds the workcell Diagram.

    Args:
        scenario: the workcell (see :mod:`bimanual.scenario`).
        meshcat: visualise in this Meshcat when given (library code never starts one),
            its camera on the workcell (:func:`SetWorkcellCamera`).
        collision_layer: also draw the collision geometry (hidden until shown in
            Meshcat's controls). Off by default: in a recording it is about a third of the
            replay's size.
        grasps: per arm name, the grasps whose welds to declare. Every declared weld is
            *active* in a new context: call :meth:`BimanualStation.SetActiveGrasps` to
            choose which ones hold.
    """
    return BimanualStation(scenario, meshcat=meshcat, grasps=grasps,
                           collision_layer=collision_layer)  # fmt: skip
