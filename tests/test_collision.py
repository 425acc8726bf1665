"""The numpy collision model against Drake's plant and scene graph, finite differences, and
brute force."""

from pathlib import Path

import numba  # noqa: F401  (a required dependency: the compiled paths are tested, not skipped)
import numpy as np
import pytest
from pydrake.geometry import Box as DrakeBox
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder
from scipy.optimize import lsq_linear

from bimanual import station as station_module
from bimanual.core import collision as C
from bimanual.core import kinematics as K
from bimanual.core.grasps import edge_grasp
from bimanual.core.panda import Q_MAX, Q_MIN, Q_READY
from bimanual.models import PANDA_URDF_URL, ConfigureParser, model_path
from bimanual.scenario import load_scenario
from bimanual.station import MakeBimanualStation

ARM_OF = {"panda_left": "left", "panda_right": "right"}
ARMS = ("left", "right")
N_DRAKE = 300


@pytest.fixture(scope="module")
def model():
    return C.WorkcellCollisionModel.from_scenario()


@pytest.fixture(scope="module")
def station():
    return MakeBimanualStation(load_scenario())


def random_board_poses(rng, n):
    """Board poses around the workspace in front of the robots: some touch the table,
    the obstacle or the arms."""
    X = np.zeros((n, 4, 4))
    for i in range(n):
        rpy = RollPitchYaw(rng.uniform(-0.6, 0.6, 3))
        p = rng.uniform([0.3, -0.3, 0.0], [0.8, 0.3, 0.4])
        X[i] = RigidTransform(rpy, p).GetAsMatrix4()
    return X


# ---------------------------------------------------------------------------------------
# Arm geometry
# ---------------------------------------------------------------------------------------


def test_body_frames_match_kinematics():
    rng = np.random.default_rng(0)
    q = rng.uniform(Q_MIN, Q_MAX, (200, 7))
    X = C.arm_body_frames(q)
    L = K.link_transforms(q)
    np.testing.assert_allclose(X[:, 1:8], L[:, :7], atol=1e-14)  # link1..7 = L1..L7
    np.testing.assert_allclose(X[:, 8], L[:, 7], atol=1e-14)  # link8 = flange
    X_HandTcp = np.eye(4)
    X_HandTcp[2, 3] = 0.1034
    np.testing.assert_allclose(X[:, 9] @ X_HandTcp, L[:, 8], atol=1e-14)  # hand -> TCP
    np.testing.assert_allclose(X[:, 0], np.broadcast_to(np.eye(4), (200, 4, 4)))


def _single_panda(X_WBase):
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    (arm,) = ConfigureParser(Parser(plant)).AddModels(url=PANDA_URDF_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("panda_link0"), X_WBase)
    plant.Finalize()
    diagram = builder.Build()
    return diagram, plant, scene_graph


def test_arm_spheres_match_drake_geometry():
    """Centres and radii of every collision sphere, fingers open to random widths, base
    turned and moved, against the poses Drake's scene graph reports for the URDF."""
    X_WBase = RigidTransform(RollPitchYaw(0.3, -0.2, 1.1), [0.2, -0.4, 0.1])
    diagram, plant, scene_graph = _single_panda(X_WBase)
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    sg_context = scene_graph.GetMyContextFromRoot(context)
    inspector = scene_graph.model_inspector()
    geometries = [g for name in C.BODY_NAMES for g in _body_geometries(plant, name)]
    assert len(geometries) == C.NUM_SPHERES
    radii = [inspector.GetShape(g).radius() for g in geometries]
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.uniform(Q_MIN, Q_MAX)
        opening = rng.uniform(0.0, 0.08)
        plant.SetPositions(plant_context, np.r_[q, 0.5 * opening, 0.5 * opening])
        query = scene_graph.get_query_output_port().Eval(sg_context)
        drake = np.array([query.GetPoseInWorld(g).translation() for g in geometries])
        centres, r, link = C.arm_spheres(q, X_WBase.GetAsMatrix4(), opening)
        np.testing.assert_allclose(centres, drake, atol=1e-12)
        np.testing.assert_allclose(r, radii, atol=0)
    assert [C.BODY_NAMES[i] for i in link] == list(C.SPHERE_LINK_NAMES)


def _body_geometries(plant, name):
    return plant.GetCollisionGeometriesForBody(plant.GetBodyByName(name))


def test_arm_spheres_broadcast_and_base_frame():
    rng = np.random.default_rng(2)
    q = rng.uniform(Q_MIN, Q_MAX, (4, 3, 7))
    X_WBase = np.eye(4)
    X_WBase[:3, 3] = [0.0, 0.35, 0.0]
    centres, _, _ = C.arm_spheres(q, X_WBase, finger_opening=np.full((4, 3), 0.03))
    base, _, _ = C.arm_spheres(q, None, 0.03)
    assert centres.shape == (4, 3, C.NUM_SPHERES, 3)
    np.testing.assert_allclose(centres - base, np.broadcast_to([0.0, 0.35, 0.0], base.shape))


def test_sphere_point_jacobians_match_finite_differences():
    rng = np.random.default_rng(3)
    X_WBase = RigidTransform(RollPitchYaw(0.1, 0.2, -0.3), [0.1, 0.2, 0.0]).GetAsMatrix4()
    q = rng.uniform(Q_MIN, Q_MAX, (5, 7))
    J = C.sphere_point_jacobians(q, X_WBase, 0.04)
    assert J.shape == (5, C.NUM_SPHERES, 3, 7)
    h = 1e-6
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = h
        plus = C.arm_spheres(q + dq, X_WBase, 0.04)[0]
        minus = C.arm_spheres(q - dq, X_WBase, 0.04)[0]
        np.testing.assert_allclose(J[..., j], (plus - minus) / (2 * h), atol=1e-8)
    # A sphere on link k does not move with joints after k.
    depth = C.BODY_DEPTH[C.SPHERE_BODY]
    for k in range(7):
        assert np.all(J[:, depth == k, :, k:] == 0.0)


# ---------------------------------------------------------------------------------------
# Primitives
# ---------------------------------------------------------------------------------------


def test_sphere_sphere_and_halfspace():
    d, g = C.sphere_sphere_signed_distance([0.0, 0.0, 1.0], 0.2, [0.0, 0.0, 0.0], 0.3)
    assert d == pytest.approx(0.5)
    np.testing.assert_allclose(g, [0.0, 0.0, 1.0])
    d, g = C.sphere_sphere_signed_distance([0.1, 0.0, 0.0], 0.2, [0.0, 0.0, 0.0], 0.3)
    assert d == pytest.approx(-0.4)
    d, g = C.sphere_halfspace_signed_distance([[0.0, 0.0, 0.5], [1.0, 2.0, -0.1]], 0.1)
    np.testing.assert_allclose(d, [0.4, -0.2])
    np.testing.assert_allclose(g, [[0, 0, 1], [0, 0, 1]])


def test_sphere_box_known_values_and_gradient():
    X = RigidTransform(RollPitchYaw(0.4, -0.3, 0.9), [0.5, -0.2, 0.3]).GetAsMatrix4()
    size = np.array([0.4, 0.2, 0.1])
    R, t = X[:3, :3], X[:3, 3]
    # Known: above the top face, inside near the top face, beyond a corner.
    local = np.array([[0.0, 0.0, 0.25], [0.05, 0.02, 0.04], [0.3, 0.2, 0.15]])
    d, g = C.sphere_box_signed_distance(local @ R.T + t, 0.01, X, size)
    corner = np.linalg.norm([0.1, 0.1, 0.1])
    np.testing.assert_allclose(d, [0.2 - 0.01, -0.01 - 0.01, corner - 0.01], atol=1e-15)
    np.testing.assert_allclose(g[:2], [R[:, 2], R[:, 2]], atol=1e-15)
    # The gradient is the finite-difference gradient, inside and outside.
    rng = np.random.default_rng(4)
    c = t + rng.uniform(-0.4, 0.4, (200, 3))
    d, g = C.sphere_box_signed_distance(c, 0.02, X, size)
    assert np.any(d < -0.02) and np.any(d > 0)
    np.testing.assert_allclose(np.linalg.norm(g, axis=1), 1.0)
    h = 1e-7
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        fd = (
            C.sphere_box_signed_distance(c + e, 0.02, X, size)[0]
            - C.sphere_box_signed_distance(c - e, 0.02, X, size)[0]
        ) / (2 * h)
        np.testing.assert_allclose(g[:, k], fd, atol=1e-6)


def _box_box_reference(XA, sA, XB, sB):
    """Distance of two disjoint boxes as the bounded least-squares problem
    min |R_A x_A + t_A - R_B x_B - t_B| over |x_A| <= h_A, |x_B| <= h_B (exact, BVLS)."""
    M = np.hstack((XA[:3, :3], -XB[:3, :3]))
    lb = np.r_[-0.5 * sA, -0.5 * sB]
    res = lsq_linear(M, XB[:3, 3] - XA[:3, 3], bounds=(lb, -lb), method="bvls", tol=1e-14)
    return np.linalg.norm(M @ res.x - (XB[:3, 3] - XA[:3, 3]))


def test_box_box_distance_matches_bounded_least_squares():
    rng = np.random.default_rng(5)
    n = 300
    sA = rng.uniform(0.02, 0.6, (n, 3))
    sB = rng.uniform(0.02, 0.6, (n, 3))
    XA = np.array(
        [
            RigidTransform(
                RollPitchYaw(rng.uniform(-3, 3, 3)), rng.uniform(-0.35, 0.35, 3)
            ).GetAsMatrix4()
            for _ in range(n)
        ]
    )
    XB = np.array(
        [
            RigidTransform(
                RollPitchYaw(rng.uniform(-3, 3, 3)), rng.uniform(-0.35, 0.35, 3)
            ).GetAsMatrix4()
            for _ in range(n)
        ]
    )
    d = C.box_box_signed_distance(XA, sA, XB, sB)
    np.testing.assert_allclose(d, C.box_box_signed_distance(XB, sB, XA, sA), atol=1e-12)
    apart = d > 0
    assert 50 < apart.sum() < n - 50
    ref = np.array(
        [
            _box_box_reference(*a)
            for a in zip(XA[apart], sA[apart], XB[apart], sB[apart], strict=True)
        ]
    )
    np.testing.assert_allclose(d[apart], ref, atol=1e-9)


def test_box_box_penetration_depth_is_the_shortest_separating_translation():
    """Overlapping boxes: moving A by the depth along the returned axis separates them,
    a shorter move along that axis or any sampled direction does not."""
    rng = np.random.default_rng(10)
    n = 100
    RA = np.array(
        [RollPitchYaw(rng.uniform(-3, 3, 3)).ToRotationMatrix().matrix() for _ in range(n)]
    )
    RB = np.array(
        [RollPitchYaw(rng.uniform(-3, 3, 3)).ToRotationMatrix().matrix() for _ in range(n)]
    )
    tA = rng.uniform(-0.1, 0.1, (n, 3))
    tB = rng.uniform(-0.1, 0.1, (n, 3))
    hA = rng.uniform(0.02, 0.3, (n, 3))
    hB = rng.uniform(0.02, 0.3, (n, 3))
    f = C._box_box(RA, tA, hA, RB, tB, hB)
    keep = f["sat"][0] > 0
    assert keep.sum() >= 80
    RA, tA, hA, RB, tB, hB = (a[keep] for a in (RA, tA, hA, RB, tB, hB))
    f = C._box_box(RA, tA, hA, RB, tB, hB)
    depth, axis = f["sat"]
    np.testing.assert_allclose(f["d"], -depth)
    moved = C._box_box(RA, tA + (depth + 1e-9)[:, None] * axis, hA, RB, tB, hB)["d"]
    assert np.all(moved >= 0)
    short = C._box_box(RA, tA + (depth - 1e-6)[:, None] * axis, hA, RB, tB, hB)["d"]
    assert np.all(short < 0)
    for _ in range(50):
        u = rng.normal(size=tA.shape)
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        d = C._box_box(RA, tA + (depth - 1e-6)[:, None] * u, hA, RB, tB, hB)["d"]
        assert np.all(d < 0)


def test_box_box_penetration_depth_of_aligned_boxes():
    XA = np.eye(4)
    XB = np.eye(4)
    XB[:3, 3] = [0.25, 0.1, 0.0]
    d = C.box_box_signed_distance(XA, [0.4, 0.4, 0.4], XB, [0.2, 0.2, 0.2])
    assert d == pytest.approx(-0.05)  # pushed out along +x by 0.05
    XB[:3, 3] = [0.5, 0.5, 0.0]
    d = C.box_box_signed_distance(XA, [0.4, 0.4, 0.4], XB, [0.2, 0.2, 0.2])
    assert d == pytest.approx(np.hypot(0.2, 0.2))  # edge to edge


# ---------------------------------------------------------------------------------------
# The workcell against the station
# ---------------------------------------------------------------------------------------


def _who(plant, inspector, g):
    body = plant.GetBodyFromFrameId(inspector.GetFrameId(g))
    return plant.GetModelInstanceName(body.model_instance()), body.name()


def _pair_class(a, b):
    """Class of a Drake candidate pair in our naming; None for pairs the model skips."""
    (ia, ba), (ib, bb) = a, b
    ka, kb = ARM_OF.get(ia, ia), ARM_OF.get(ib, ib)
    if ka == kb:
        return f"{ka}_self"
    kinds = {ka, kb}
    if kinds == {"left", "right"}:
        return "left_right"
    for arm in ("left", "right"):
        if arm in kinds:
            other = (kinds - {arm}).pop()
            link = ba if ka == arm else bb
            if other == "table" and link == "panda_link1":
                return None  # never closer than 0.083 m: skipped by the model
            return f"{arm}_{other}"
    return f"board_{(kinds - {'board'}).pop()}"


def test_checked_pairs_are_drakes(model, station):
    """Our body pairs per class are Drake's collision candidates on the station (which
    filters both grippers against the board), except link1 vs the table."""
    plant, inspector = station.plant(), station.scene_graph().model_inspector()
    drake = {}
    for ga, gb in inspector.GetCollisionCandidates():
        a, b = _who(plant, inspector, ga), _who(plant, inspector, gb)
        cls = _pair_class(a, b)
        if cls is not None:
            drake.setdefault(cls, set()).add(frozenset((a, b)))
    ours = {}
    names = {"left": "panda_left", "right": "panda_right"}
    for (aa, bb), p in zip(model._bp_att, range(len(model._bp_att)), strict=True):
        cls = model.pair_classes[model._ss_cols[model._bp_local[p]]]
        a = (names[C.ARMS[aa // 12]], C.BODY_NAMES[aa % 12])
        b = (names[C.ARMS[bb // 12]], C.BODY_NAMES[bb % 12])
        ours.setdefault(cls, set()).add(frozenset((a, b)))
    allowed = model._box_allowed.reshape(len(model.boxes), 2, C.NUM_SPHERES)
    board = model._board_allowed[(0, 1)].reshape(2, C.NUM_SPHERES)
    drake_body = {"table": ("table", "table_top"), "obstacle": ("obstacle", "obstacle")}
    for a, arm in enumerate(C.ARMS):
        for k, box in enumerate(model.boxes):
            bodies = {C.SPHERE_LINK_NAMES[s] for s in np.flatnonzero(allowed[k, a])}
            pairs = {frozenset(((names[arm], b), drake_body[box.name])) for b in bodies}
            ours[f"{arm}_{box.name}"] = pairs
        bodies = {C.SPHERE_LINK_NAMES[s] for s in np.flatnonzero(board[a])}
        ours[f"{arm}_board"] = {frozenset(((names[arm], b), ("board", "board"))) for b in bodies}
    for box in ("table", "obstacle"):
        ours[f"board_{box}"] = drake[f"board_{box}"]  # one box pair each
    assert set(ours) == set(model.pair_classes) == set(drake)
    for cls in model.pair_classes:
        assert ours[cls] == drake[cls], cls
    assert len(C.SELF_COLLISION_BODY_PAIRS) == 47
    assert station_module.GRIPPER_BODIES == C.GRIPPER_BODIES


def test_from_scenario_reads_the_station_geometry(model, station):
    plant, inspector = station.plant(), station.scene_graph().model_inspector()
    context = plant.CreateDefaultContext()
    for arm, name in zip(C.ARMS, ("panda_left", "panda_right"), strict=True):
        np.testing.assert_allclose(model.X_WBase[arm], station.X_WBase(name).GetAsMatrix4())
    for box in model.boxes:
        body = plant.GetBodyByName("table_top" if box.name == "table" else box.name)
        (g,) = plant.GetCollisionGeometriesForBody(body)
        shape = inspector.GetShape(g)
        assert isinstance(shape, DrakeBox)
        np.testing.assert_allclose(box.size, [shape.width(), shape.depth(), shape.height()])
        X_WG = plant.EvalBodyPoseInWorld(context, body) @ inspector.GetPoseInFrame(g)
        np.testing.assert_allclose(box.X_WBox, X_WG.GetAsMatrix4(), atol=1e-15)
    table = model.boxes[0]
    np.testing.assert_allclose(table.X_WBox[:3, 3], [0.45, 0.0, -0.025])
    np.testing.assert_allclose(table.size, [1.6, 1.4, 0.05])
    np.testing.assert_allclose(model.board_size, load_scenario().board.size_m)


@pytest.fixture(scope="module")
def drake_samples(model, station):
    """N_DRAKE random workcell configurations and Drake's per-class minimum signed
    distances (ComputeSignedDistancePairwiseClosestPoints) and HasCollisions."""
    rng = np.random.default_rng(6)
    qL = rng.uniform(Q_MIN, Q_MAX, (N_DRAKE, 7))
    qR = rng.uniform(Q_MIN, Q_MAX, (N_DRAKE, 7))
    w = rng.uniform(0.0, 0.08, (N_DRAKE, 2))
    X_WB = random_board_poses(rng, N_DRAKE)
    plant, scene_graph = station.plant(), station.scene_graph()
    inspector = scene_graph.model_inspector()
    context = station.CreateDefaultContext()
    sg_context = scene_graph.GetMyContextFromRoot(context)
    classes, column, ids = None, None, None
    mins = np.full((N_DRAKE, len(model.pair_classes)), np.inf)
    collides = np.zeros(N_DRAKE, dtype=bool)
    for i in range(N_DRAKE):
        station.SetArmPositions(context, "panda_left", qL[i], w[i, 0])
        station.SetArmPositions(context, "panda_right", qR[i], w[i, 1])
        station.SetBoardPose(context, RigidTransform(X_WB[i]))
        query = scene_graph.get_query_output_port().Eval(sg_context)
        result = query.ComputeSignedDistancePairwiseClosestPoints()
        collides[i] = query.HasCollisions()
        if classes is None:  # the pair order is the same every query (checked below)
            ids = [(r.id_A, r.id_B) for r in result]
            classes = [
                _pair_class(_who(plant, inspector, a), _who(plant, inspector, b)) for a, b in ids
            ]
            column = np.array([model.pair_classes.index(c) if c else -1 for c in classes])
        elif i % 50 == 0:
            assert [(r.id_A, r.id_B) for r in result] == ids
        d = np.array([r.distance for r in result])
        keep = column >= 0
        np.minimum.at(mins[i], column[keep], d[keep])
    return qL, qR, w, X_WB, mins, collides


@pytest.mark.slow
def test_min_distances_match_drake(model, drake_samples):
    qL, qR, w, X_WB, drake, _ = drake_samples
    # The station filters both grippers against the board: held by both arms.
    ours = model.min_distances(qL, qR, X_WB, ("left", "right"), (w[:, 0], w[:, 1]))
    for k, name in enumerate(model.pair_classes):
        np.testing.assert_allclose(ours[name], drake[:, k], atol=1e-6, err_msg=name)
    # The sample covers contact and clearance in the classes.
    for name in ("left_self", "left_table", "left_board", "left_right", "right_self"):
        assert np.sum(ours[name] < 0) >= 5 and np.sum(ours[name] > 0) >= 5, name
    for name in ("board_table", "board_obstacle"):
        assert np.sum(ours[name] < 0) >= 30 and np.sum(ours[name] > 0) >= 30, name


@pytest.mark.slow
def test_in_collision_matches_drake(model, drake_samples):
    qL, qR, w, X_WB, _, collides = drake_samples
    ours = model.in_collision(qL, qR, X_WB, ("left", "right"), (w[:, 0], w[:, 1]))
    assert 30 <= collides.sum() <= N_DRAKE - 30
    np.testing.assert_array_equal(ours, collides)


# ---------------------------------------------------------------------------------------
# Pruning, exclusions, inputs
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed, openings", [(7, (0.01, 0.05)), (11, (0.05, 0.02))])
def test_pruned_distances_equal_brute_force(model, seed, openings):
    """Seed 11 holds a configuration whose closest self pair (link1-link8) is also the
    pair of the upper bound: the bounds' rounding once pruned it (7.9 mm off)."""
    rng = np.random.default_rng(seed)
    n = 400
    qL = rng.uniform(Q_MIN, Q_MAX, (n, 7))
    qR = rng.uniform(Q_MIN, Q_MAX, (n, 7))
    X_WB = random_board_poses(rng, n)
    D = model.min_distances(qL, qR, X_WB, "left", openings)
    cL, r, body = C.arm_spheres(qL, model.X_WBase["left"], openings[0])
    cR, _, _ = C.arm_spheres(qR, model.X_WBase["right"], openings[1])
    rr = r[:, None] + r[None, :]
    lr = np.linalg.norm(cL[:, :, None] - cR[:, None], axis=-1) - rr
    base = (body[:, None] == 0) & (body[None, :] == 0)
    expected = np.where(base, np.inf, lr).min(axis=(1, 2))
    np.testing.assert_allclose(D["left_right"], expected, rtol=0, atol=1e-14)
    for arm, c in (("left", cL), ("right", cR)):
        self_d = np.linalg.norm(c[:, :, None] - c[:, None], axis=-1) - rr
        mask = np.zeros((C.NUM_SPHERES, C.NUM_SPHERES), dtype=bool)
        for i, j in C.SELF_COLLISION_BODY_PAIRS:
            mask |= (body[:, None] == i) & (body[None, :] == j)
        expected = np.where(mask, self_d, np.inf).min(axis=(1, 2))
        np.testing.assert_allclose(D[f"{arm}_self"], expected, rtol=0, atol=1e-14)
    for margin in (-0.02, 0.0, 0.03, 0.1):
        expected = np.min(np.stack(list(D.values())), axis=0) < margin
        got = model.in_collision(qL, qR, X_WB, "left", openings, margin=margin)
        np.testing.assert_array_equal(got, expected)


def test_distances_with_a_cutoff_are_exact_below_it(model):
    """min_distances(cutoff=c): every class closer than c exactly as without the cutoff,
    every other at or above c (what the joint paths' node check relies on)."""
    rng = np.random.default_rng(11)
    n = 300
    qL = rng.uniform(Q_MIN, Q_MAX, (n, 7))
    qR = rng.uniform(Q_MIN, Q_MAX, (n, 7))
    X_WB = random_board_poses(rng, n)
    exact = model.min_distances(qL, qR, X_WB, "right", (0.05, 0.02))
    for cutoff in (0.0, 0.01, 0.05):
        cut = model.min_distances(qL, qR, X_WB, "right", (0.05, 0.02), cutoff=cutoff)
        assert list(cut) == list(exact)
        for name, d in exact.items():
            below = d < cutoff
            np.testing.assert_allclose(cut[name][below], d[below], rtol=0, atol=1e-12, err_msg=name)
            assert np.all(cut[name][~below] >= cutoff - 1e-12), name
        assert any((d < 0.01).any() for d in exact.values())  # the sample has close pairs


def test_holding_arm_gripper_does_not_collide_with_its_board(model):
    """A board in the left hand's grasp overlaps the fingers: excluded when held."""
    X_WTcp = model.X_WBase["left"] @ K.forward_kinematics(Q_READY)
    grasp = edge_grasp(model.board_size, "+x", 0.0, "a")
    X_WB = X_WTcp @ np.linalg.inv(grasp.X_BG)
    q_far = np.array([1.5, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0])
    free = model.min_distances(Q_READY, q_far, X_WB)
    held = model.min_distances(Q_READY, q_far, X_WB, held_by="left")
    assert free["left_board"] < -0.005
    assert held["left_board"] > free["left_board"]
    assert held["right_board"] == free["right_board"]


def test_link0_and_link1_skip_the_table(model):
    allowed = model._box_allowed.reshape(len(model.boxes), 2, C.NUM_SPHERES)
    names = np.array(C.SPHERE_LINK_NAMES)
    table = [b.name for b in model.boxes].index("table")
    obstacle = [b.name for b in model.boxes].index("obstacle")
    for a in range(2):
        assert not np.any(allowed[table, a, np.isin(names, ["panda_link0", "panda_link1"])])
        assert np.all(allowed[table, a, ~np.isin(names, ["panda_link0", "panda_link1"])])
        assert np.all(allowed[obstacle, a] == (names != "panda_link0"))


def test_no_board_and_broadcasting(model):
    rng = np.random.default_rng(8)
    qL = rng.uniform(Q_MIN, Q_MAX, (3, 2, 7))
    D = model.min_distances(qL, Q_READY)
    assert D["left_table"].shape == (3, 2)
    for name in ("left_board", "right_board", "board_table", "board_obstacle"):
        assert np.all(np.isinf(D[name]))
    flat = model.min_distances(qL.reshape(6, 7), np.tile(Q_READY, (6, 1)))
    for name in model.pair_classes:
        np.testing.assert_array_equal(D[name].reshape(6), flat[name])


def test_bad_inputs_raise(model):
    with pytest.raises(ValueError, match="q_left"):
        model.min_distances(np.zeros(6), Q_READY)
    with pytest.raises(ValueError, match="held_by"):
        model.min_distances(Q_READY, Q_READY, np.eye(4), held_by="middle")
    with pytest.raises(ValueError, match="X_WB"):
        model.in_collision(Q_READY, Q_READY, np.eye(3))
    with pytest.raises(ValueError, match="finger_openings"):
        model.min_distances(Q_READY, Q_READY, finger_openings=(0.01, 0.02, 0.03))
    with pytest.raises(ValueError, match="one configuration"):
        model.distance_constraints(np.zeros((2, 7)), Q_READY)
    with pytest.raises(ValueError, match="positive"):
        C.Box("b", [0.1, 0.0, 0.1], np.eye(4))


def test_sdf_boxes_and_non_box_geometry(tmp_path: Path):
    boxes = C.sdf_collision_boxes(model_path("obstacle.sdf"))
    assert len(boxes) == 1
    link, _, X, size = boxes[0]
    assert link == "obstacle"
    np.testing.assert_allclose(size, [0.12, 0.12, 0.12])
    np.testing.assert_allclose(X[:3, 3], [0.0, 0.0, 0.06])
    sdf = tmp_path / "ball.sdf"
    sdf.write_text(
        "<sdf version='1.9'><model name='m'><link name='l'><collision name='c'>"
        "<geometry><sphere><radius>0.1</radius></sphere></geometry>"
        "</collision></link></model></sdf>"
    )
    with pytest.raises(ValueError, match="only box"):
        C.sdf_collision_boxes(sdf)


# ---------------------------------------------------------------------------------------
# Constraints for the QP
# ---------------------------------------------------------------------------------------


def _held_board(model, qL, X_GB):
    return model.X_WBase["left"] @ K.forward_kinematics(qL) @ X_GB


def _rows(model, qL, qR, X_WB, held, influence=0.25):
    d, J, labels = model.distance_constraints(
        qL, qR, X_WB, held, influence_distance=influence, return_labels=True
    )
    return d, J, labels


def _constraint_case():
    """Both arms near each other and the board, held by the left arm, near the obstacle;
    the board stands upright through the table top (rows of samples inside a box)."""
    qL = np.array([-0.35, 0.45, 0.0, -1.9, 0.0, 2.3, 0.8])
    qR = np.array([0.45, 0.35, 0.1, -2.0, 0.1, 2.3, 0.7])
    X_GB = np.eye(4)
    X_GB[:3, :3] = RollPitchYaw(0.0, np.pi / 2, 0.3).ToRotationMatrix().matrix()
    X_GB[:3, 3] = [0.0, 0.0, 0.2]
    return qL, qR, X_GB


def test_distance_constraints_gradients_match_finite_differences(model):
    """Each row's J is d(d)/dq: the left arm carries the board (the board moves rigidly
    with its TCP), the right arm's spheres and the table and obstacle stay put."""
    qL, qR, X_GB = _constraint_case()
    X_WB = _held_board(model, qL, X_GB)
    d, J, labels = _rows(model, qL, qR, X_WB, "left")
    kinds = {lab.split("|")[1].split("#")[0].split(":")[0] for lab in labels}
    assert {"table", "obstacle", "board", "left", "right"} <= kinds
    assert any(lab.startswith("board|") for lab in labels)
    h = 1e-6
    checked = 0
    for j in range(14):
        dq = np.zeros(14)
        dq[j] = h
        values = []
        for sign in (1.0, -1.0):
            qLs, qRs = qL + sign * dq[:7], qR + sign * dq[7:]
            ds, _, ls = _rows(model, qLs, qRs, _held_board(model, qLs, X_GB), "left", 0.4)
            values.append(dict(zip(ls, ds, strict=True)))
        for k, lab in enumerate(labels):
            if lab in values[0] and lab in values[1]:
                fd = (values[0][lab] - values[1][lab]) / (2 * h)
                assert J[k, j] == pytest.approx(fd, abs=1e-6), (lab, j)
                checked += 1
    assert checked >= 14 * len(labels) - 5


def test_hold_fixed_for_free_arm_rows_are_the_gradient_with_the_hold_frozen(model):
    """hold_fixed_for_free_arm, in a one-arm hold: a row between a body of the free arm
    and the board or a body of the holding arm has zero entries on the holder's joints
    and is d(d)/dq with the hold frozen in its pose (finite differences); the distances
    and every other row (the holder's own rows, the board against the table and the
    obstacle) are those without the flag; with both holders or none the flag changes
    nothing."""
    qL, qR, X_GB = _constraint_case()
    h = 1e-6
    for holder, free_arm in (("left", "right"), ("right", "left")):
        q_holder = qL if holder == "left" else qR
        X_WB = model.X_WBase[holder] @ K.forward_kinematics(q_holder) @ X_GB
        d0, J0, labels0 = _rows(model, qL, qR, X_WB, holder)
        d, J, labels = model.distance_constraints(
            qL, qR, X_WB, holder, influence_distance=0.25, return_labels=True,
            hold_fixed_for_free_arm=True,
        )  # fmt: skip
        assert labels == labels0
        np.testing.assert_array_equal(d, d0)
        free = [k for k, lab in enumerate(labels) if lab.startswith(f"{free_arm}:")]
        free = [k for k in free if labels[k].endswith("|board")]
        assert len(free) >= 4
        between = [
            k for k, lab in enumerate(labels) if lab.startswith("left:") and "|right:" in lab
        ]
        assert len(between) >= 2  # rows between the arms: the holder's side is fixed too
        free += between
        cols = slice(0, 7) if holder == "left" else slice(7, 14)
        for k, lab in enumerate(labels):
            if k in free:
                assert np.all(J[k, cols] == 0), lab
                assert np.abs(J0[k, cols]).max() > 0.1, lab  # the true gradient moves the holder
            else:
                np.testing.assert_allclose(J[k], J0[k], rtol=0, atol=1e-15, err_msg=lab)
        assert any(lab.startswith("board|") for lab in labels)
        assert any(lab.startswith(f"{holder}:") and lab.endswith("|board") for lab in labels)
        for j in range(14):  # the board frozen at X_WB
            dq = np.zeros(14)
            dq[j] = h
            values = []
            for sign in (1.0, -1.0):
                ds, _, ls = _rows(model, qL + sign * dq[:7], qR + sign * dq[7:], X_WB, holder, 0.4)
                values.append(dict(zip(ls, ds, strict=True)))
            for k in free:
                if k in between and j in range(14)[cols]:
                    continue  # the holder's joints do move its bodies; the row ignores it
                fd = (values[0][labels[k]] - values[1][labels[k]]) / (2 * h)
                assert J[k, j] == pytest.approx(fd, abs=1e-6), (labels[k], j)
    X_WB = _held_board(model, qL, X_GB)
    for held in ((), ("left", "right")):
        rows0 = _rows(model, qL, qR, X_WB, held)
        rows = model.distance_constraints(
            qL, qR, X_WB, held, influence_distance=0.25, return_labels=True,
            hold_fixed_for_free_arm=True,
        )  # fmt: skip
        assert rows[2] == rows0[2]
        np.testing.assert_array_equal(rows[0], rows0[0])
        np.testing.assert_array_equal(rows[1], rows0[1])


def test_distance_constraints_with_both_holders_average_the_board_motion(model):
    qL, qR, X_GB = _constraint_case()
    X_WB = _held_board(model, qL, X_GB)
    rows = {held: _rows(model, qL, qR, X_WB, held) for held in ("left", "right", ("left", "right"))}
    dL, JL, lL = rows["left"]
    dR, JR, lR = rows["right"]
    dB, JB, lB = rows[("left", "right")]
    for k, lab in enumerate(lB):
        if lab.startswith("board|") and lab in lL and lab in lR:
            np.testing.assert_allclose(JB[k], 0.5 * (JL[lL.index(lab)] + JR[lR.index(lab)]))


def test_distance_constraints_agree_with_min_distances(model):
    """Sphere rows are the exact per-class minima; board rows are within the edge-sample
    spacing below the exact box-box distance (conservative)."""
    rng = np.random.default_rng(9)
    influence = 0.3
    checked_board = 0
    for _ in range(30):
        qL, qR = rng.uniform(Q_MIN, Q_MAX), rng.uniform(Q_MIN, Q_MAX)
        X_WB = random_board_poses(rng, 1)[0]
        D = model.min_distances(qL, qR, X_WB, "right")
        d, _, labels = _rows(model, qL, qR, X_WB, "right", influence)
        assert np.all(np.diff(d) >= 0) and np.all(d < influence)
        for name in model.pair_classes:
            sel = [d[k] for k, lab in enumerate(labels) if _row_class(lab) == name]
            row_min = min(sel, default=np.inf)
            if name.startswith("board_"):
                if 0.0 < D[name] < influence - 0.02:
                    assert D[name] - 0.5 * C.DEFAULT_BOARD_EDGE_SPACING - 1e-12 <= row_min
                    assert row_min <= D[name] + 1e-12
                    checked_board += 1
            elif D[name] < influence:
                assert row_min == pytest.approx(D[name], abs=1e-12), name
            else:
                assert row_min == np.inf
    assert checked_board >= 10


def _row_class(label):
    a, b = label.split("#")[0].split("|")
    a, b = a.split(":")[0], b.split(":")[0]
    if a == b:
        return f"{a}_self"
    if {a, b} == {"left", "right"}:
        return "left_right"
    return f"{a}_{b}"


def test_distance_constraints_fixed_size(model):
    qL, qR, X_GB = _constraint_case()
    X_WB = _held_board(model, qL, X_GB)
    d, J = model.distance_constraints(qL, qR, X_WB, "left", num_constraints=200)
    assert d.shape == (200,) and J.shape == (200, 14)
    real = d < C.DEFAULT_INFLUENCE_DISTANCE
    assert 0 < real.sum() < 200
    assert np.all(d[~real] == C.DEFAULT_INFLUENCE_DISTANCE) and np.all(J[~real] == 0)
    d5, J5 = model.distance_constraints(qL, qR, X_WB, "left", num_constraints=5)
    np.testing.assert_array_equal(d5, d[:5])
    np.testing.assert_array_equal(J5, J[:5])
    # No row depends on the joints of an arm it does not involve (the board moves with
    # its holder, the left arm).
    _, J, labels = _rows(model, qL, qR, X_WB, "left", 0.1)
    for k, lab in enumerate(labels):
        if "right" not in lab:
            assert np.all(J[k, 7:] == 0), lab
        if "left" not in lab and "board" not in lab:
            assert np.all(J[k, :7] == 0), lab
    assert any("left" not in lab and "board" in lab for lab in labels)


def test_rpy_matches_drake():
    rng = np.random.default_rng(11)
    for _ in range(20):
        rpy = rng.uniform(-3, 3, 3)
        np.testing.assert_allclose(
            C._rpy_matrix(*rpy), RollPitchYaw(rpy).ToRotationMatrix().matrix(), atol=1e-15
        )


def test_held_by_instance_names_and_no_self_collision(model):
    rng = np.random.default_rng(12)
    qL, qR = rng.uniform(Q_MIN, Q_MAX, (2, 50, 7))
    X_WB = random_board_poses(rng, 50)
    a = model.min_distances(qL, qR, X_WB, held_by=("panda_left",))
    b = model.min_distances(qL, qR, X_WB, held_by="left")
    for name in model.pair_classes:
        np.testing.assert_array_equal(a[name], b[name])
    lean = C.WorkcellCollisionModel.from_scenario(self_collision=False)
    assert "left_self" not in lean.pair_classes and "right_self" not in lean.pair_classes
    c = lean.min_distances(qL, qR, X_WB, held_by="left")
    for name in lean.pair_classes:
        np.testing.assert_array_equal(c[name], b[name])
    labels = lean.distance_constraints(
        qL[0], qR[0], X_WB[0], "left", influence_distance=0.3, return_labels=True
    )[2]
    assert not any(_row_class(lab).endswith("_self") for lab in labels)


def _assert_same_rows(rows, rows0):
    """The same rows from the tracker and distance_constraints (two implementations):
    sorted distances equal to rounding, and each pair's distance and gradient, matched by
    label (the tracker orders its rows by body pair, distance_constraints by distance);
    rows at the cut of the smallest K whose distances tie to rounding may differ (which
    one is kept depends on the last bits, which differ between machines)."""
    _assert_same_rows_up_to_ties(rows, rows0)


def _assert_same_rows_up_to_ties(rows, rows0, tol=1e-12):
    """As _assert_same_rows, where rows of equal distance (to rounding) at the cut of the
    smallest K may differ: a row in one set only is as far as the last row of the other."""
    (d, J, labels), (d0, J0, labels0) = rows, rows0
    np.testing.assert_allclose(np.sort(d), np.sort(d0), rtol=0, atol=tol)
    for (dA, JA, labA), (dB, JB, labB) in (((d, J, labels), (d0, J0, labels0)),
                                           ((d0, J0, labels0), (d, J, labels))):  # fmt: skip
        index = {lab: i for i, lab in enumerate(labB) if lab}
        last = max((dB[i] for i in index.values()), default=np.inf)
        for k, lab in enumerate(labA):
            if not lab:
                continue
            if lab in index:
                assert dA[k] == pytest.approx(dB[index[lab]], abs=tol)
                np.testing.assert_allclose(JA[k], JB[index[lab]], rtol=0, atol=1e-9)
            else:
                assert dA[k] == pytest.approx(last, abs=tol)


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("fixed", [False, True])
def test_tracker_rows_equal_distance_constraints_along_a_motion(model, compiled, fixed):
    """The tracker's cached candidates give the rows of distance_constraints at every
    tick of a motion that carries the board past the obstacle and folds the arms together,
    while refreshing only now and then; a change of holders refreshes. Compiled, its body
    frames equal arm_body_frames to rounding (numpy: exactly, the same code). The same
    with the board fixed for the free arm (fixed)."""
    rng = np.random.default_rng(21)
    qL0, qR0, X_GB = _constraint_case()
    qL1 = qL0 + rng.uniform(-0.6, 0.6, 7)
    qR1 = qR0 + rng.uniform(-0.6, 0.6, 7)
    tracker = model.distance_constraint_tracker(
        12, influence_distance=0.1, cache_margin=0.03, compiled=compiled,
        hold_fixed_for_free_arm=fixed,
    )  # fmt: skip
    assert tracker.compiled == compiled
    held = "left"
    n = 120
    for k, s in enumerate(np.linspace(0.0, 1.0, n)):
        qL, qR = (1 - s) * qL0 + s * qL1, (1 - s) * qR0 + s * qR1
        X_WB = _held_board(model, qL, X_GB)
        if k == n // 2:
            held = ("left", "right")
            refreshes = tracker.refreshes
        d, J, labels = tracker(qL, qR, X_WB, held, return_labels=True)
        if k == n // 2:
            assert tracker.refreshes == refreshes + 1
        d0, J0, labels0 = model.distance_constraints(
            qL, qR, X_WB, held, num_constraints=12, return_labels=True,
            hold_fixed_for_free_arm=fixed,
        )  # fmt: skip
        _assert_same_rows((d, J, labels), (d0, J0, labels0))
        for a, qa in enumerate((qL, qR)):
            expected = C.arm_body_frames(qa, model.X_WBase[ARMS[a]])
            np.testing.assert_allclose(
                tracker.frames[a], expected, rtol=0, atol=0 if not tracker.compiled else 1e-14
            )
    assert tracker.calls == n
    assert 2 <= tracker.refreshes < n // 2


@pytest.mark.slow
def test_tracker_displacement_bound_is_conservative(model):
    """After a refresh, a step that moves a sphere by more than the margin refreshes, and
    between refreshes no pair outside the candidates gets below the influence distance."""
    rng = np.random.default_rng(22)
    tracker = model.distance_constraint_tracker(40, influence_distance=0.15, cache_margin=0.02)
    for _ in range(20):
        qL, qR = rng.uniform(Q_MIN, Q_MAX), rng.uniform(Q_MIN, Q_MAX)
        X_WB = random_board_poses(rng, 1)[0]
        tracker.reset()
        tracker(qL, qR, X_WB, "right")
        step = rng.normal(size=(2, 7))
        step *= 0.01 / np.abs(step).sum()
        before = tracker.refreshes
        for k in range(1, 30):
            dq = k * step
            rows = tracker(qL + dq[0], qR + dq[1], X_WB, "right", return_labels=True)
            rows0 = model.distance_constraints(
                qL + dq[0], qR + dq[1], X_WB, "right", influence_distance=0.15,
                num_constraints=40, return_labels=True,
            )  # fmt: skip
            _assert_same_rows(rows, rows0)
        assert tracker.refreshes > before  # the steps add up past the margin


@pytest.mark.parametrize("fixed", [False, True])
@pytest.mark.slow
def test_compiled_tracker_equals_numpy_tracker(model, fixed):
    """The compiled calls give the numpy calls' rows (distances and Jacobians to
    rounding; rows of equal distance, e.g. mirrored pairs, may swap) and refresh at the
    same ticks, with and without the board, for each holder set and finger openings, and
    with the board fixed for the free arm or not. (The board rides on the left TCP, so it
    is present only while the left arm holds it: in the other hand's fingers its witness,
    at the board's mid-plane, would be ambiguous.)"""
    rng = np.random.default_rng(24)
    qL0, qR0, X_GB = _constraint_case()
    step = rng.normal(scale=0.004, size=(2, 7))
    free_board_rows = 0
    for held, board, w in (("left", True, None), (("left", "right"), True, (0.03, 0.01)),
                           ((), False, 0.02), ("right", False, 0.015)):  # fmt: skip
        fast = model.distance_constraint_tracker(16, compiled=True, hold_fixed_for_free_arm=fixed)
        slow = model.distance_constraint_tracker(16, compiled=False, hold_fixed_for_free_arm=fixed)
        assert fast.compiled and not slow.compiled
        for k in range(60):
            qL, qR = qL0 + k * step[0], qR0 + k * step[1]
            X_WB = _held_board(model, qL, X_GB) if board else None
            d, J, labels = fast(qL, qR, X_WB, held, w, return_labels=True)
            d0, J0, labels0 = slow(qL, qR, X_WB, held, w, return_labels=True)
            _assert_same_rows_up_to_ties((d, J, labels), (d0, J0, labels0))
            np.testing.assert_allclose(fast.frames, slow.frames, rtol=0, atol=1e-14)
            assert fast.refreshes == slow.refreshes
            if held == "left" and board:  # rows of the free right arm against the board
                for k, lab in enumerate(labels):
                    if lab.startswith("right:") and lab.endswith("|board"):
                        free_board_rows += 1
                        assert np.all(J[k, :7] == 0) == fixed, lab
        assert 1 <= fast.refreshes < 30
        assert sum(bool(lab) for lab in labels0) > 0  # rows were active
    assert free_board_rows >= 30


def test_tracker_without_board_and_without_self_collision():
    rng = np.random.default_rng(23)
    lean = C.WorkcellCollisionModel.from_scenario(self_collision=False)
    for m in (lean, C.WorkcellCollisionModel.from_scenario()):
        tracker = m.distance_constraint_tracker(20, influence_distance=0.2)
        qL, qR = rng.uniform(Q_MIN, Q_MAX), rng.uniform(Q_MIN, Q_MAX)
        step = rng.normal(scale=0.003, size=(2, 7))
        for k in range(40):
            q = (qL + k * step[0], qR + k * step[1])
            rows = tracker(*q, None, return_labels=True)
            rows0 = m.distance_constraints(
                *q, None, influence_distance=0.2, num_constraints=20, return_labels=True
            )
            _assert_same_rows(rows, rows0)
        assert tracker.refreshes < 40
    with pytest.raises(ValueError, match="num_constraints"):
        lean.distance_constraint_tracker(-1)
