"""The Panda URDF and the workcell models, as parsed by Drake, agree with bimanual.core.panda.

Checks: names, limits (position, velocity, acceleration, effort), inertials, actuators
(order, rotor inertia, gear ratio), collision spheres and filters, forward kinematics
against the modified-DH chain, and the two-arm workcell directives.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from pydrake.geometry import (
    Box,
    Cylinder,
    QueryObject,
    Role,
    SceneGraph,
    SceneGraphInspector,
    Sphere,
)
from pydrake.multibody.parsing import LoadModelDirectives, Parser, ProcessModelDirectives
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.multibody.tree import (
    ModelInstanceIndex,
    PrismaticJoint,
    RevoluteJoint,
    RotationalInertia,
)
from pydrake.systems.framework import Context, Diagram, DiagramBuilder

from bimanual.core import panda

MODELS = Path(__file__).resolve().parents[1] / "models"
PANDA_URL = "package://bimanual/panda/panda_arm_hand.urdf"

GRIPPER_LINKS = [
    "panda_link7",
    "panda_link8",
    "panda_hand",
    "panda_leftfinger",
    "panda_rightfinger",
]
WHITE = np.array([0.95, 0.95, 0.95, 1.0])
DARK_GREY = np.array([0.25, 0.25, 0.25, 1.0])


@dataclass
class Scene:
    diagram: Diagram
    plant: MultibodyPlant
    scene_graph: SceneGraph
    context: Context

    @property
    def plant_context(self) -> Context:
        return self.plant.GetMyContextFromRoot(self.context)

    def query_object(self) -> QueryObject:
        sg_context = self.scene_graph.GetMyContextFromRoot(self.context)
        return self.scene_graph.get_query_output_port().Eval(sg_context)

    @property
    def inspector(self) -> SceneGraphInspector:
        return self.scene_graph.model_inspector()


def make_parser(plant: MultibodyPlant) -> Parser:
    parser = Parser(plant)
    parser.package_map().AddPackageXml(str(MODELS / "package.xml"))
    return parser


def build(add_models) -> Scene:
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.001)
    add_models(plant, make_parser(plant))
    plant.Finalize()
    diagram = builder.Build()
    return Scene(diagram, plant, scene_graph, diagram.CreateDefaultContext())


@pytest.fixture(scope="module")
def arm() -> Scene:
    """One Panda, base welded to the world."""

    def add(plant: MultibodyPlant, parser: Parser) -> None:
        (model,) = parser.AddModels(url=PANDA_URL)
        assert plant.GetModelInstanceName(model) == "panda"
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("panda_link0"))

    return build(add)


@pytest.fixture(scope="module")
def workcell() -> Scene:
    def add(plant: MultibodyPlant, parser: Parser) -> None:
        directives = LoadModelDirectives(str(MODELS / "workcell.dmd.yaml"))
        ProcessModelDirectives(directives, plant, parser)

    return build(add)


def collision_geometries(scene: Scene, body_name: str, model=None) -> list:
    plant = scene.plant
    body = (
        plant.GetBodyByName(body_name) if model is None else plant.GetBodyByName(body_name, model)
    )
    return list(plant.GetCollisionGeometriesForBody(body))


def all_pairs_filtered(scene: Scene, link_a: str, link_b: str) -> bool:
    ga = collision_geometries(scene, link_a)
    gb = collision_geometries(scene, link_b)
    assert ga and gb
    return all(scene.inspector.CollisionFiltered(a, b) for a in ga for b in gb)


# --- The arm URDF -------------------------------------------------------------------------


def test_urdf_joints_and_frames(arm: Scene) -> None:
    plant = arm.plant
    assert plant.num_positions() == 9
    assert plant.num_velocities() == 9
    for name in panda.JOINT_NAMES:
        assert isinstance(plant.GetJointByName(name), RevoluteJoint)
    for name in panda.FINGER_JOINT_NAMES:
        assert isinstance(plant.GetJointByName(name), PrismaticJoint)
    for name in ["panda_joint8", "panda_hand_joint", "panda_hand_tcp_joint"]:
        assert plant.GetJointByName(name).type_name() == "weld"
    for name in panda.LINK_NAMES:
        assert plant.HasFrameNamed(name)
        assert plant.HasBodyNamed(name)
    # The position vector is joint1..joint7, finger1, finger2.
    names = panda.JOINT_NAMES + panda.FINGER_JOINT_NAMES
    starts = [plant.GetJointByName(n).position_start() for n in names]
    assert starts == list(range(9))


def test_arm_joint_limits(arm: Scene) -> None:
    for i, name in enumerate(panda.JOINT_NAMES):
        joint = arm.plant.GetJointByName(name)
        np.testing.assert_array_equal(joint.position_lower_limits(), [panda.Q_MIN[i]])
        np.testing.assert_array_equal(joint.position_upper_limits(), [panda.Q_MAX[i]])
        np.testing.assert_array_equal(joint.velocity_lower_limits(), [-panda.V_MAX[i]])
        np.testing.assert_array_equal(joint.velocity_upper_limits(), [panda.V_MAX[i]])
        np.testing.assert_array_equal(joint.acceleration_lower_limits(), [-panda.A_MAX[i]])
        np.testing.assert_array_equal(joint.acceleration_upper_limits(), [panda.A_MAX[i]])
        np.testing.assert_array_equal(joint.revolute_axis(), [0.0, 0.0, 1.0])


def test_finger_joints(arm: Scene) -> None:
    axes = {"panda_finger_joint1": [0.0, 1.0, 0.0], "panda_finger_joint2": [0.0, -1.0, 0.0]}
    children = {
        "panda_finger_joint1": "panda_leftfinger",
        "panda_finger_joint2": "panda_rightfinger",
    }
    for name in panda.FINGER_JOINT_NAMES:
        joint = arm.plant.GetJointByName(name)
        assert joint.parent_body().name() == "panda_hand"
        assert joint.child_body().name() == children[name]
        np.testing.assert_array_equal(joint.translation_axis(), axes[name])
        np.testing.assert_array_equal(joint.position_lower_limits(), [0.0])
        np.testing.assert_array_equal(joint.position_upper_limits(), [panda.FINGER_TRAVEL])
        np.testing.assert_array_equal(joint.velocity_upper_limits(), [panda.FINGER_V_MAX])
        X_HF = joint.frame_on_parent().GetFixedPoseInBodyFrame()
        np.testing.assert_array_equal(X_HF.translation(), [0.0, 0.0, panda.FINGER_Z])
        np.testing.assert_array_equal(X_HF.rotation().matrix(), np.eye(3))


def test_actuators(arm: Scene) -> None:
    plant = arm.plant
    assert plant.num_actuators() == 9
    actuators = [plant.get_joint_actuator(i) for i in plant.GetJointActuatorIndices()]
    names = panda.JOINT_NAMES + panda.FINGER_JOINT_NAMES
    assert [a.joint().name() for a in actuators] == names
    # Actuation vector order follows the joint order.
    assert [a.input_start() for a in actuators] == list(range(9))
    for i, actuator in enumerate(actuators[:7]):
        assert actuator.effort_limit() == panda.TAU_MAX[i]
        assert actuator.default_rotor_inertia() == panda.ROTOR_INERTIA[i]
        assert actuator.default_gear_ratio() == panda.GEAR_RATIO
    for actuator in actuators[7:]:
        assert actuator.effort_limit() == panda.FINGER_EFFORT
        assert actuator.default_rotor_inertia() == 0.0
        assert actuator.default_gear_ratio() == 1.0


def test_inertials(arm: Scene) -> None:
    for name, (mass, com, (ixx, iyy, izz, ixy, ixz, iyz)) in panda.INERTIALS.items():
        body = arm.plant.GetBodyByName(name)
        assert body.default_mass() == mass
        np.testing.assert_array_equal(body.default_com(), com)
        # Drake stores the inertia about the body origin; shift it back to the COM.
        I_BBcm = body.default_spatial_inertia().Shift(np.asarray(com)).CalcRotationalInertia()
        expected = RotationalInertia(ixx, iyy, izz, ixy, ixz, iyz)
        np.testing.assert_allclose(
            I_BBcm.CopyToFullMatrix3(), expected.CopyToFullMatrix3(), rtol=0, atol=1e-15
        )
        assert body.default_spatial_inertia().IsPhysicallyValid()
    for name in ["panda_link8", "panda_hand_tcp"]:
        assert arm.plant.GetBodyByName(name).default_mass() == 0.0


def test_collision_spheres(arm: Scene) -> None:
    inspector = arm.inspector
    for name in panda.LINK_NAMES:
        geometries = collision_geometries(arm, name)
        spheres = panda.COLLISION_SPHERES.get(name, [])
        assert len(geometries) == len(spheres), name
        for g, (radius, centre) in zip(geometries, spheres, strict=True):
            shape = inspector.GetShape(g)
            assert isinstance(shape, Sphere), name
            assert shape.radius() == radius, name
            np.testing.assert_array_equal(inspector.GetPoseInFrame(g).translation(), centre)


def test_visuals_are_primitives_in_two_colours(arm: Scene) -> None:
    inspector = arm.inspector
    count = 0
    for body_index in arm.plant.GetBodyIndices(arm.plant.GetModelInstanceByName("panda")):
        frame = arm.plant.GetBodyFrameIdOrThrow(body_index)
        for g in inspector.GetGeometries(frame, Role.kIllustration):
            assert isinstance(inspector.GetShape(g), Box | Cylinder | Sphere)
            rgba = inspector.GetIllustrationProperties(g).GetProperty("phong", "diffuse")
            colour = np.array([rgba.r(), rgba.g(), rgba.b(), rgba.a()])
            assert np.allclose(colour, WHITE) or np.allclose(colour, DARK_GREY)
            count += 1
    assert count > 0


def test_collision_filters(arm: Scene) -> None:
    for link_a, link_b in panda.EXCLUDED_COLLISION_PAIRS:
        assert all_pairs_filtered(arm, link_a, link_b)
    for link_a, link_b in itertools.combinations(GRIPPER_LINKS, 2):
        assert all_pairs_filtered(arm, link_a, link_b), (link_a, link_b)
    # Joined by a joint: filtered by Drake itself.
    assert all_pairs_filtered(arm, "panda_link3", "panda_link4")
    # Genuine self-collisions stay checked.
    for link_a, link_b in [
        ("panda_link0", "panda_link6"),
        ("panda_link1", "panda_hand"),
        ("panda_link5", "panda_hand"),
        ("panda_link2", "panda_leftfinger"),
    ]:
        ga = collision_geometries(arm, link_a)
        gb = collision_geometries(arm, link_b)
        assert not any(arm.inspector.CollisionFiltered(a, b) for a in ga for b in gb)


# --- Forward kinematics against the modified-DH chain -------------------------------------


def dh_transform(a: float, d: float, alpha: float, theta: float) -> np.ndarray:
    """Modified DH (Craig): RotX(alpha) TransX(a) RotZ(theta) TransZ(d)."""
    ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
    return np.array(
        [
            [ct, -st, 0.0, a],
            [st * ca, ct * ca, -sa, -d * sa],
            [st * sa, ct * sa, ca, d * ca],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def dh_tcp(q: np.ndarray) -> np.ndarray:
    """X_0T: base to hand TCP, T1..T7 TransZ(d_flange) RotZ(-pi/4) TransZ(d_tcp)."""
    X = np.eye(4)
    for i in range(7):
        X = X @ dh_transform(panda.DH_A[i], panda.DH_D[i], panda.DH_ALPHA[i], q[i])
    X = X @ dh_transform(0.0, panda.D_FLANGE, 0.0, 0.0)
    X = X @ dh_transform(0.0, 0.0, 0.0, panda.HAND_YAW)
    return X @ dh_transform(0.0, panda.D_HAND_TCP, 0.0, 0.0)


def drake_tcp(arm: Scene, q: np.ndarray) -> np.ndarray:
    context = arm.plant_context
    arm.plant.SetPositions(context, np.r_[q, 0.02, 0.02])
    frame = arm.plant.GetFrameByName("panda_hand_tcp")
    return frame.CalcPoseInWorld(context).GetAsMatrix4()


def test_tcp_at_ready(arm: Scene) -> None:
    X_WT = drake_tcp(arm, panda.Q_READY)
    np.testing.assert_allclose(X_WT[:3, 3], [0.30689, 0.0, 0.48688], atol=1e-5)
    np.testing.assert_allclose(X_WT[:3, 2], [0.0, 0.0, -1.0], atol=1e-12)


def test_fk_matches_dh_chain(arm: Scene) -> None:
    rng = np.random.default_rng(20190101)
    for q in rng.uniform(panda.Q_MIN, panda.Q_MAX, size=(200, 7)):
        np.testing.assert_allclose(drake_tcp(arm, q), dh_tcp(q), rtol=0, atol=1e-12)


# --- Workcell -----------------------------------------------------------------------------


def test_workcell_instances_and_welds(workcell: Scene) -> None:
    plant = workcell.plant
    names = {
        plant.GetModelInstanceName(ModelInstanceIndex(i))
        for i in range(plant.num_model_instances())
    }
    assert {"table", "obstacle", "panda_left", "panda_right"} <= names
    context = workcell.plant_context
    expected = {
        ("table", "table_top"): [0.0, 0.0, 0.0],
        ("obstacle", "obstacle"): [0.6, 0.0, 0.0],
        ("panda_left", "panda_link0"): [0.0, 0.35, 0.0],
        ("panda_right", "panda_link0"): [0.0, -0.35, 0.0],
    }
    for (model, frame), p_WF in expected.items():
        X_WF = plant.GetFrameByName(frame, plant.GetModelInstanceByName(model)).CalcPoseInWorld(
            context
        )
        np.testing.assert_array_equal(X_WF.translation(), p_WF)
        np.testing.assert_array_equal(X_WF.rotation().matrix(), np.eye(3))
    # The table top surface is z = 0 and spans x = -0.35 .. 1.25.
    (top,) = collision_geometries(workcell, "table_top", plant.GetModelInstanceByName("table"))
    box = workcell.inspector.GetShape(top)
    np.testing.assert_array_equal([box.width(), box.depth(), box.height()], [1.6, 1.4, 0.05])
    np.testing.assert_allclose(
        workcell.inspector.GetPoseInFrame(top).translation(), [0.45, 0.0, -0.025]
    )
    # The arms start at Q_READY with open fingers.
    for model in ["panda_left", "panda_right"]:
        q = plant.GetDefaultPositions(plant.GetModelInstanceByName(model))
        np.testing.assert_allclose(q, np.r_[panda.Q_READY, 0.04, 0.04], rtol=0, atol=1e-15)


def test_workcell_collision_free_at_ready(workcell: Scene) -> None:
    plant = workcell.plant
    context = workcell.plant_context
    for model in ["panda_left", "panda_right"]:
        instance = plant.GetModelInstanceByName(model)
        plant.SetPositions(context, instance, np.r_[panda.Q_READY, 0.04, 0.04])
    query = workcell.query_object()
    assert not query.HasCollisions()
    # Margins between the arms, and from the moving links to the table and obstacle. The
    # bases rest on the table: they are welded to the world like it, so Drake filters them.
    inspector = workcell.inspector
    arms = {plant.GetModelInstanceByName(m) for m in ["panda_left", "panda_right"]}
    (top,) = collision_geometries(workcell, "table_top", plant.GetModelInstanceByName("table"))
    for arm in arms:
        for g in collision_geometries(workcell, "panda_link0", arm):
            assert inspector.CollisionFiltered(g, top)
    for pair in query.ComputeSignedDistancePairwiseClosestPoints(max_distance=0.05):
        body_a = plant.GetBodyFromFrameId(inspector.GetFrameId(pair.id_A))
        body_b = plant.GetBodyFromFrameId(inspector.GetFrameId(pair.id_B))
        if body_a.model_instance() in arms and body_a.model_instance() == body_b.model_instance():
            continue  # self-distances of one arm
        raise AssertionError(f"{body_a.scoped_name()} within 5 cm of {body_b.scoped_name()}")
