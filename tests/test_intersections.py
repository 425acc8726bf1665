"""Stable intersections: one-arm intermediate holds and the Multi-Grasp Transition Check."""

import numpy as np
import pytest

from bimanual.core import intersections as I
from bimanual.core import kinematics as K
from bimanual.core.grasps import edge_grasp, edge_grasp_candidates
from bimanual.core.panda import Q_MAX, Q_MIN, Q_READY
from bimanual.core.stability import check_stability
from bimanual.core.tasks import BoardSpec
from bimanual.scenario import load_scenario

ARMS = ("left", "right")


@pytest.fixture(scope="module")
def scenario():
    return load_scenario()


@pytest.fixture(scope="module")
def ctx(scenario):
    return I.HoldContext.from_scenario(scenario)


@pytest.fixture(scope="module")
def X0(scenario):
    return scenario.board.initial_pose().GetAsMatrix4()


def grasp(e, s, f):
    return edge_grasp((0.60, 0.40, 0.02), e, s, f)


def start_q(ctx, X_WB, grasps):
    out = {}
    for arm, g in zip(ARMS, grasps, strict=True):
        q, ok = K.best_ik(np.linalg.inv(ctx.X_WBase[arm]) @ X_WB @ g.X_BG, ctx.q7_samples)
        assert ok
        out[arm] = q
    return out


# The left arm keeps +x/0/a; the right one moves along the near (+y) edge.
G_L, G_R, G_R2 = grasp("+x", 0.0, "a"), grasp("+y", -0.12, "a"), grasp("+y", -0.08, "b")


def recheck(ctx, res, params):
    """Every configuration of an Intersection checked again without the search's code:
    FK of each holding arm, joint limits, exact collision distances, stability by HiGHS."""
    X = res.X_WB
    for c in res.configurations:
        np.testing.assert_array_equal(c.X_WB, X)
        holders = c.holding()
        assert holders
        for a in ARMS:
            assert np.all(c.q[a] >= Q_MIN) and np.all(c.q[a] <= Q_MAX)
            if c.grasp[a] is not None:
                X_WTcp = ctx.X_WBase[a] @ K.forward_kinematics(c.q[a])
                np.testing.assert_allclose(X_WTcp, X @ c.grasp[a].X_BG, atol=1e-6)
                # The joint paths' floors: off the joint limits, away from singularities.
                assert K.joint_limit_distance(c.q[a]) >= params.limit_floor_rad - 1e-9
                assert K.min_singular_value(c.q[a]) >= params.sigma_floor
        w = [ctx.thickness if c.grasp[a] is not None else I.OPEN_FINGER_OPENING for a in ARMS]
        D = ctx.collision.min_distances(
            c.q["left"],
            c.q["right"],
            X,
            held_by=tuple(sorted(set(holders) | set(c.parked))),
            finger_openings=tuple(w),
        )
        assert min(float(d) for d in D.values()) >= params.collision_margin
        ref = check_stability(
            X,
            [c.grasp[a] for a in holders],
            [c.q[a] for a in holders],
            [ctx.X_WBase[a] for a in holders],
            ctx.board.mass_kg,
            gripper=ctx.gripper,
            finger_opening=ctx.thickness,
            solver="highs",
        )
        assert ref.u <= 1.0 - params.margin + 1e-9
        assert abs(ref.u - c.stability.u) < 1e-6


def test_level_one_arm_hold_is_unstable(ctx, X0):
    """The physics the search works against: the level board held by one short edge."""
    q = start_q(ctx, X0, (G_L, G_R))
    steps = I.transition_steps("left", G_L, G_R, None)
    assert not I.evaluate_sequence(ctx, X0[None], steps, q)[0]
    u = check_stability(X0, [G_L], [q["left"]], [ctx.X_WBase["left"]], 2.4).u
    assert u == pytest.approx(4.79, abs=0.01)


def test_find_intermediate_rechecked(ctx, X0):
    q = start_q(ctx, X0, (G_L, G_R))
    params = I.IntersectionParams()
    res = I.find_intermediate(ctx, X0, "left", G_L, G_R, G_R2, q, params, rng=0)
    assert res is not None
    assert [c.label for c in res.configurations] == [
        "left+right",
        "left alone",
        "left+right after",
    ]
    alone = res.configurations[1]
    assert alone.holding() == ("left",) and alone.parked == ("right",)
    assert alone.grasp["left"].id == G_L.id
    assert res.configurations[2].grasp["right"].id == G_R2.id
    # The released arm is parked where it let go; the board's COM hangs under the TCP.
    np.testing.assert_array_equal(alone.q["right"], res.configurations[0].q["right"])
    d = -res.X_WB[:3, :3] @ G_L.X_BG[:3, 3]
    assert np.degrees(np.arccos(-d[2] / np.linalg.norm(d))) <= np.degrees(params.cone) + 1e-6
    recheck(ctx, res, params)
    # D is the displacement of the returned pose.
    g = I.pose_vector(res.X_WB, X0, params.rho)
    np.testing.assert_allclose(g, res.g, atol=1e-12)
    assert res.D == pytest.approx(0.5 * np.sum((g - np.r_[X0[:3, 3], 0, 0, 0]) ** 2))
    assert res.evaluations <= params.max_evaluations


def test_find_intermediate_deterministic(ctx, X0):
    q = start_q(ctx, X0, (G_L, G_R))
    a = I.find_intermediate(ctx, X0, "left", G_L, G_R, None, q, rng=3)
    b = I.find_intermediate(ctx, X0, "left", G_L, G_R, None, q, rng=np.random.default_rng(3))
    c = I.find_intermediate(ctx, X0, "left", G_L, G_R, None, q, rng=4)
    np.testing.assert_array_equal(a.X_WB, b.X_WB)
    assert (a.D, a.evaluations, a.iterations) == (b.D, b.evaluations, b.iterations)
    for ca, cb in zip(a.configurations, b.configurations, strict=True):
        for arm in ARMS:
            np.testing.assert_array_equal(ca.q[arm], cb.q[arm])
    assert not np.array_equal(a.X_WB, c.X_WB)


@pytest.mark.slow
def test_gradient_resampling_reduces_displacement(ctx, X0):
    """For every seed the resampling lowers D clearly below the best force-balance seed's
    (most of what remains is the hang's rotation of about 80 deg, rho * 1.4 rad)."""
    q = start_q(ctx, X0, (G_L, G_R))
    gains = []
    for seed in range(4):
        res = I.find_intermediate(ctx, X0, "left", G_L, G_R, G_R2, q, rng=seed)
        assert res.D <= res.seed_D
        gains.append(res.seed_D - res.D)
        assert res.iterations >= 1
    assert min(gains) > 0.005  # measured: 0.018-0.043 m^2 from seeds of 0.11-0.14


def test_start_pose_returned_when_feasible(ctx, X0):
    """A board light enough to hang level from one grasp needs no motion: D = 0."""
    light = ctx.with_board(BoardSpec((0.60, 0.40, 0.02), 0.3))
    q = start_q(light, X0, (G_L, G_R))
    # (The right elbow at G_R is 0.09 rad from its limit: backing off needs another branch.)
    params = I.IntersectionParams(pregrasp_m=0.0, retreat_m=0.0)
    res = I.find_intermediate(light, X0, "left", G_L, G_R, G_R2, q, params, rng=0)
    assert res.D == 0.0
    np.testing.assert_array_equal(res.X_WB, X0)


@pytest.mark.parametrize("case", ["heavy", "unreachable"])
def test_impossible_returns_none(ctx, X0, case):
    """No one-arm hold resists a 60 kg board, no seed reaches a board 3 m away: None (its
    time: benchmarks/bench_checks.py)."""
    q = start_q(ctx, X0, (G_L, G_R))
    X = X0
    if case == "heavy":
        ctx = ctx.with_board(BoardSpec((0.60, 0.40, 0.02), 60.0))
    else:  # the board 3 m away: no seed is in reach
        X = X0.copy()
        X[0, 3] += 3.0
    assert I.find_intermediate(ctx, X, "left", G_L, G_R, G_R2, q, rng=0) is None


@pytest.mark.slow
def test_mtc_shares_one_pose(ctx, X0):
    """A 1 kg board hung from its (+x, +y) corner: the left's +x/+0.14 and the right's
    +y/+0.24 both hold it alone at one pose, so MTC does both regrasps with one board
    motion, where two single intermediates move the board twice."""
    light = ctx.with_board(BoardSpec((0.60, 0.40, 0.02), 1.0))
    before = (grasp("+x", 0.14, "a"), grasp("+y", -0.10, "a"))
    after = (grasp("+x", 0.0, "a"), grasp("+y", 0.24, "a"))
    q = start_q(light, X0, before)
    params = I.IntersectionParams()
    res = I.find_shared_intermediate(light, X0, before, after, q, params, rng=0)
    assert res is not None
    assert res.holders == ("left", "right")
    labels = [c.label for c in res.configurations]
    assert labels == [
        "left+right",
        "left alone",
        "left+right regrasped",
        "right alone",
        "left+right after",
    ]
    ids = [
        tuple(None if c.grasp[a] is None else c.grasp[a].id for a in ARMS)
        for c in res.configurations
    ]
    assert ids == [
        (before[0].id, before[1].id),
        (before[0].id, None),
        (before[0].id, after[1].id),
        (None, after[1].id),
        (after[0].id, after[1].id),
    ]
    recheck(light, res, params)
    assert params.lam * 2.0 * res.D < 1.0
    # Without MTC: left holds alone at a first pose, then right alone at a second one
    # (found with the hand's retreats and approaches unchecked: with them, none is).
    bare = I.IntersectionParams(pregrasp_m=0.0, retreat_m=0.0)
    first = I.find_intermediate(light, X0, "left", before[0], before[1], after[1], q, bare,
                                rng=0)  # fmt: skip
    second = I.find_intermediate(light, first.X_WB, "right", after[1], before[0], after[0],
                                 first.configurations[-1].q, bare, rng=0)  # fmt: skip
    assert second.D > 0.0  # a second board motion
    # Same seed, same shared pose.
    again = I.find_shared_intermediate(light, X0, before, after, q, params, rng=0)
    np.testing.assert_array_equal(again.X_WB, res.X_WB)


def test_mtc_none_when_holds_do_not_overlap(ctx, X0):
    """At 2.4 kg the corner holds' stable cones (about 4 deg of in-plane twist each) do
    not overlap: no shared pose, the caller falls back to two single intermediates."""
    before = (grasp("+x", 0.14, "a"), grasp("+y", -0.10, "a"))
    after = (grasp("+x", 0.0, "a"), grasp("+y", 0.24, "a"))
    q = start_q(ctx, X0, before)
    assert I.find_shared_intermediate(ctx, X0, before, after, q, rng=0) is None
    first = I.find_intermediate(ctx, X0, "left", before[0], before[1], after[1], q, rng=0)
    assert first is not None


def test_project_to_cone_keeps_tcp():
    rng = np.random.default_rng(0)
    from scipy.spatial.transform import Rotation

    X = np.tile(np.eye(4), (50, 1, 1))
    X[:, :3, :3] = Rotation.random(50, random_state=1).as_matrix()
    X[:, :3, 3] = rng.uniform(-1, 1, (50, 3))
    cone = 0.2
    Y = I.project_to_cone(X, G_L.X_BG, cone)
    np.testing.assert_allclose((Y @ G_L.X_BG)[:, :3, 3], (X @ G_L.X_BG)[:, :3, 3], atol=1e-12)
    d = -np.einsum("nij,j->ni", Y[:, :3, :3], G_L.X_BG[:3, 3])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    angle = np.arccos(np.abs(d[:, 2]))
    assert np.all(angle <= cone + 1e-9)
    d0 = -np.einsum("nij,j->ni", X[:, :3, :3], G_L.X_BG[:3, 3])
    inside = np.arccos(np.abs(d0[:, 2]) / np.linalg.norm(d0, axis=1)) <= cone
    np.testing.assert_array_equal(Y[inside], X[inside])


def test_balanced_seeds_hang_and_clear(ctx, X0):
    params = I.IntersectionParams()
    X = I.balanced_seeds(ctx, X0, G_L, 200, params, np.random.default_rng(0))
    d = -np.einsum("nij,j->ni", X[:, :3, :3], G_L.X_BG[:3, 3])
    angle = np.arccos(-d[:, 2] / np.linalg.norm(d, axis=1))
    assert np.all(angle <= params.seed_tilt + 1e-9)
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * 0.5
    corners = corners * ctx.board.size_m
    z_low = (np.einsum("nij,kj->nki", X[:, :3, :3], corners) + X[:, None, :3, 3])[..., 2].min(1)
    assert np.all(z_low >= params.clearance - 1e-9)  # above the table top (z = 0)
    stand = I.balanced_seeds(ctx, X0, G_L, 20, params, np.random.default_rng(0), np.ones(20, bool))
    d = -np.einsum("nij,j->ni", stand[:, :3, :3], G_L.X_BG[:3, 3])
    assert np.all(d[:, 2] > 0)


def test_pose_vector_round_trip(X0):
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(2)
    g = np.c_[rng.uniform(-1, 1, (20, 3)), 0.3 * Rotation.random(20, random_state=3).as_rotvec()]
    X = I.pose_from_vector(g, X0, 0.3)
    np.testing.assert_allclose(I.pose_vector(X, X0, 0.3), g, atol=1e-10)
    np.testing.assert_allclose(I.pose_vector(X0, X0, 0.3), np.r_[X0[:3, 3], 0, 0, 0], atol=1e-12)


def test_bad_inputs(ctx, X0):
    q = start_q(ctx, X0, (G_L, G_R))
    with pytest.raises(I.IntersectionInputError, match="eta"):
        I.IntersectionParams(eta=1.5)
    with pytest.raises(I.IntersectionInputError, match="num_seeds"):
        I.IntersectionParams(num_seeds=0)
    with pytest.raises(I.IntersectionInputError, match="unknown arm"):
        I.find_intermediate(ctx, X0, "middle", G_L, G_R, None, q)
    with pytest.raises(I.IntersectionInputError, match="q_start"):
        I.find_intermediate(ctx, X0, "left", G_L, G_R, None, {"left": q["left"]})
    with pytest.raises(I.IntersectionInputError, match="rng"):
        I.find_intermediate(ctx, X0, "left", G_L, G_R, None, q, rng=None)


# The transition oracle ------------------------------------------------------------------

Q_PARK = {"left": Q_READY, "right": Q_READY}


@pytest.fixture(scope="module")
def table(ctx):
    params = I.IntersectionParams()
    refs = I.reference_poses([0.5, 0.0, 0.3], np.radians(np.arange(8) * 45.0))
    X = I.hang_seeds(ctx, G_L, refs, 192, params, np.random.default_rng(0))
    return I.HangTable(ctx, "left", G_L, X, Q_PARK, params)


def test_hang_seeds_start_with_the_references(ctx, table):
    refs = I.reference_poses([0.5, 0.0, 0.3], np.radians(np.arange(8) * 45.0))
    assert table.X_WB.shape == (8 + 192, 4, 4)
    np.testing.assert_array_equal(table.X_WB[:8], refs)
    d = -np.einsum("nij,j->ni", table.X_WB[8:, :3, :3], G_L.X_BG[:3, 3])
    angle = np.arccos(-d[:, 2] / np.linalg.norm(d, axis=1))
    assert np.all(angle <= I.IntersectionParams().seed_tilt + 1e-9)
    # Level, the 2.4 kg board does not hang from one grasp; some hanging seeds do.
    assert not table.holds[:8].any() and table.holds.any()


@pytest.mark.slow
def test_hang_table_agrees_with_find_intermediate(ctx, X0, table):
    """The oracle says a regrasp is feasible exactly when the intersection search finds
    a hold from the same poses (and the same IK reference), and the search then finds
    the same hold from the oracle's feasible poses alone."""
    params = table.params
    q = start_q(ctx, X0, (G_L, G_R))
    q_free = {"left": q["left"], "right": Q_READY}  # the right arm free, parked
    grasps = edge_grasp_candidates((0.60, 0.40, 0.02))
    rng = np.random.default_rng(1)
    cases = [(G_R, grasps[i]) for i in rng.choice(len(grasps), 6, replace=False)]
    cases += [(G_R, None), (grasp("-x", 0.0, "a"), G_R), (None, G_R2)]
    answers, compared = [], False
    for before, after in cases:
        ok = table.feasible(before, after)
        start = q if before is not None else q_free
        res = I.find_intermediate(ctx, X0, "left", G_L, before, after, start, params, rng=0,
                                  seeds=table.X_WB, q_ref=Q_PARK)  # fmt: skip
        assert ok == (res is not None), (before, after)
        answers.append(ok)
        if ok and not compared:
            recheck(ctx, res, params)
            again = I.find_intermediate(ctx, X0, "left", G_L, before, after, start, params,
                                        rng=0, seeds=table.seeds(before, after),
                                        q_ref=Q_PARK)  # fmt: skip
            np.testing.assert_array_equal(again.X_WB, res.X_WB)
            compared = True
    assert compared and not all(answers)


def _one_arm_box_use(ctx, grasp, d):
    """Largest box utilisation of a lone gripper at ``grasp`` with gravity along the
    unit directions d (n, 3) in the board frame: its wrench is minus the weight's about
    the TCP, in G."""
    w_min, w_max = ctx.gripper.wrench_box()
    c = -grasp.X_BG[:3, 3]
    R_GB = grasp.X_BG[:3, :3].T
    weight = ctx.board.mass_kg * ctx.g * d
    w = -np.concatenate([np.cross(c, weight) @ R_GB.T, weight @ R_GB.T], axis=1)
    return np.max(np.maximum(w / w_max, w / w_min), axis=1)


def test_shared_hold_condition_is_necessary(ctx, X0):
    """Wherever both grasps' lone wrenches fit their boxes for one gravity direction,
    the condition holds; it rejects the 2.4 kg corner holds that MTC cannot share."""
    # The closed form is the stability check's box utilisation.
    X = I.balanced_seeds(ctx, X0, G_L, 20, I.IntersectionParams(), np.random.default_rng(0))
    q = K.best_ik(np.linalg.inv(ctx.X_WBase["left"]) @ X @ G_L.X_BG, ctx.q7_samples)[0]
    k = int(np.flatnonzero(np.all(np.isfinite(q), axis=1))[0])
    res = check_stability(X[k], [G_L], [q[k]], [ctx.X_WBase["left"]], ctx.board.mass_kg,
                          gripper=ctx.gripper, finger_opening=ctx.thickness)  # fmt: skip
    d = X[k][:3, :3].T @ np.array([0.0, 0.0, -1.0])
    assert _one_arm_box_use(ctx, G_L, d[None])[0] == pytest.approx(res.u_box, rel=1e-9)

    rng = np.random.default_rng(2)
    d = rng.normal(size=(20000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    grasps = edge_grasp_candidates((0.60, 0.40, 0.02), spacing=0.04)
    light = ctx.with_board(BoardSpec((0.60, 0.40, 0.02), 1.0))
    shared = 0
    for c in (ctx, light):
        for i, j in rng.integers(0, len(grasps), (40, 2)):
            both = (_one_arm_box_use(c, grasps[i], d) <= 0.95) & (
                _one_arm_box_use(c, grasps[j], d) <= 0.95
            )
            if both.any():
                shared += 1
                assert I.shared_hold_possible(c, grasps[i], grasps[j], 0.05)
    assert shared >= 5
    corner = (grasp("+x", 0.14, "a"), grasp("+y", 0.24, "a"))
    assert I.shared_hold_possible(light, *corner, 0.05)
    assert not I.shared_hold_possible(ctx, *corner, 0.05)


def test_a_hand_that_cannot_back_off_its_grasp_is_refused(ctx, table):
    """The pre-grasp check (Feasibility, 4) only removes poses, never adds one; where it
    passes, the open hand backed off the grasp (the IK solution nearest the grasp's) is
    clear of everything, checked here without the evaluator; and it does refuse some
    takes that the grasp alone allows (a hand under a low board, its wrist over the
    table)."""
    import dataclasses

    params = table.params
    assert params.pregrasp_m > 0.0
    bare = I.HangTable(ctx, "left", G_L, table.X_WB, Q_PARK,
                       dataclasses.replace(params, pregrasp_m=0.0))  # fmt: skip
    grasps = edge_grasp_candidates((0.60, 0.40, 0.02))
    refused = 0
    for g in grasps[::3]:
        with_pre = table.take(g, table.holds)
        without = bare.take(g, bare.holds)
        assert not np.any(with_pre & ~without)
        refused += int(np.sum(without & ~with_pre))
        for i in np.flatnonzero(with_pre)[:3]:
            X_WB = table.X_WB[i]
            inv = np.linalg.inv(ctx.X_WBase["right"])
            q_g, ok = K.best_ik(inv @ X_WB @ g.X_BG, ctx.q7_samples, Q_PARK["right"])
            assert ok
            X_pre = X_WB @ g.X_BG
            X_pre[:3, 3] -= params.pregrasp_m * X_pre[:3, 2]
            q_pre, ok = K.best_ik(inv @ X_pre, ctx.q7_samples, q_g, tie_rtol=1.0)
            assert ok
            q_l, ok = K.best_ik(np.linalg.inv(ctx.X_WBase["left"]) @ X_WB @ G_L.X_BG,
                                ctx.q7_samples, Q_PARK["left"])  # fmt: skip
            D = ctx.collision.min_distances(q_l, q_pre, X_WB, held_by=("left",),
                                            finger_openings=(ctx.thickness,
                                                             I.OPEN_FINGER_OPENING))  # fmt: skip
            assert min(float(d) for d in D.values()) >= params.collision_margin
    assert refused > 0
