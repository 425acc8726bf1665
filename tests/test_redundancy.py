"""Joint paths along TCP paths by redundancy resolution (bimanual.motion.redundancy):
continuity, limits with the floor, forward kinematics on the path, refusals that name the
sample and the joint, lazy collision repair, hand flips, chains, and determinism."""

import numpy as np
import pytest

from bimanual.core import kinematics
from bimanual.core.panda import JOINT_NAMES, Q_MAX, Q_MIN, Q_READY
from bimanual.motion.redundancy import (
    RZ_PI,
    NoJointPath,
    Piece,
    RedundancyParams,
    flipped,
    margins,
    resolve_chain,
    resolve_path,
)

X_READY = kinematics.forward_kinematics(Q_READY)


def rz(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


def tcp_path(n: int, shift, turn: float, X0: np.ndarray = X_READY) -> np.ndarray:
    """n TCP poses from X0: a straight shift [m] (base frame) and a turn [rad] about the
    TCP's own z axis (the approach axis), both linear in the sample index."""
    out = []
    for s in np.linspace(0.0, 1.0, n):
        X = X0.copy()
        X[:3, 3] += s * np.asarray(shift, float)
        out.append(X @ rz(s * turn))
    return np.array(out)


CARRY = tcp_path(40, [0.10, 0.15, -0.05], 1.0)


def fk_error(q: np.ndarray, X: np.ndarray) -> float:
    return float(np.abs(kinematics.forward_kinematics(q) - X).max())


def test_a_joint_path_is_continuous_inside_the_floor_and_on_the_tcp_path():
    params = RedundancyParams()
    q = resolve_path(CARRY, params, q_start=Q_READY)
    assert q.shape == (len(CARRY), 7)
    np.testing.assert_allclose(q[0], Q_READY, atol=1e-12)
    assert np.abs(np.diff(q, axis=0)).max() <= params.max_step_rad + 1e-12
    assert margins(q[1:]).min() >= params.floor_rad
    assert np.all(q >= Q_MIN) and np.all(q <= Q_MAX)
    assert not flipped(q, CARRY).any()  # from the unflipped start, no switch along a path
    assert fk_error(q, CARRY) < 1e-6


def test_the_best_start_maximises_the_worst_margin_over_the_least_motion():
    margin = RedundancyParams()
    feasible = RedundancyParams(objective="feasible")
    c_m = resolve_chain(CARRY[0], [Piece("p", [CARRY])], margin)
    c_f = resolve_chain(CARRY[0], [Piece("p", [CARRY])], feasible)
    # The dexterity objective keeps at least the margin of the least-motion path (capped).
    assert c_m.min_margin_rad >= min(c_f.min_margin_rad, margin.margin_cap_rad) - 1e-9
    assert c_m.min_margin_rad > 0.3
    for c, X in ((c_m, CARRY), (c_f, CARRY)):
        q = c.q[0]
        flip = flipped(q[0], X[0])
        assert fk_error(q, X @ RZ_PI if flip else X) < 1e-6


def test_the_same_input_gives_the_same_path():
    a = resolve_path(CARRY)
    b = resolve_path(CARRY)
    np.testing.assert_array_equal(a, b)


def test_a_fixed_goal_is_where_the_path_ends():
    q_free = resolve_path(CARRY, q_start=Q_READY)
    goal = q_free[-1] + np.array([0, 0, 0, 0, 0, 0, 0.0])
    q = resolve_path(CARRY, q_start=Q_READY, q_goal=goal)
    np.testing.assert_allclose(q[-1], goal, atol=1e-12)


@pytest.mark.parametrize("turn", [3.5, 5.0])
def test_a_wrist_turn_beyond_joint_7_range_is_refused_with_the_sample_and_joint(turn):
    # From Q_READY (q7 = pi/4), a turn of the hand about its axis by more than the 2.1 rad
    # joint 7 has left that way (plus what the other joints can add).
    X = tcp_path(60, [0.0, 0.0, 0.0], turn)
    with pytest.raises(NoJointPath) as info:
        resolve_path(X, q_start=Q_READY)
    e = info.value
    assert e.joint == 6
    assert 0 < e.sample < len(X)
    assert JOINT_NAMES[6] in str(e) and f"sample {e.sample}" in str(e)


def test_the_same_turn_the_other_way_round_is_followed():
    X = tcp_path(60, [0.0, 0.0, 0.0], -3.5)
    q = resolve_path(X, q_start=Q_READY)
    assert fk_error(q, X) < 1e-6
    assert np.abs(np.diff(q, axis=0)).max() <= RedundancyParams().max_step_rad + 1e-12


def test_a_pose_out_of_reach_is_refused_naming_its_sample():
    X = tcp_path(31, [1.5, 0.0, 0.0], 0.0)[[0, 1, 2, 30]]  # the last 1.5 m away
    with pytest.raises(NoJointPath, match="out of reach") as info:
        resolve_path(X, RedundancyParams(max_step_rad=3.0), q_start=Q_READY)
    assert info.value.sample == 3


def test_nodes_nearer_a_limit_than_the_floor_are_not_used():
    # A path that pushes joint 4 (the elbow) towards its upper limit: straight out.
    X = tcp_path(30, [0.45, 0.0, 0.05], 0.0)
    params = RedundancyParams(floor_rad=0.08)
    try:
        q = resolve_path(X, params)
    except NoJointPath as e:
        assert "out of reach" in str(e) or "within 0.08 rad" in str(e)
    else:
        assert margins(q).min() >= 0.08


def test_lazy_collision_repair_goes_around_a_blocked_path():
    params = RedundancyParams()
    chain0 = resolve_chain(Q_READY, [Piece("p", [CARRY])], params)
    q0 = chain0.q[0]
    # A "collision" with every node near the first path's shoulder angle (q1, which the
    # self-motion changes) at the middle samples.
    blocked = q0[10:30, 0].mean()
    assert np.any(np.abs(q0[10:30, 0] - blocked) < 0.1)  # the first path is blocked
    calls = []

    def collides(pieces, alts, samples, q):
        calls.append(len(q))
        bad = (samples >= 10) & (samples < 30) & (np.abs(q[:, 0] - blocked) < 0.1)
        return bad, ("left_link4-obstacle" if bad.any() else "")

    chain = resolve_chain(Q_READY, [Piece("p", [CARRY])], params, collides=collides)
    q = chain.q[0]
    assert chain.repairs >= 1
    assert not np.any(np.abs(q[10:30, 0] - blocked) < 0.1)
    assert fk_error(q, CARRY) < 1e-6
    assert np.abs(np.diff(q, axis=0)).max() <= params.max_step_rad + 1e-12


def test_a_collision_that_blocks_every_node_is_reported_with_its_pair():
    def collides(pieces, alts, samples, q):
        bad = samples == 20
        return bad, ("right_hand-board" if bad.any() else "")

    with pytest.raises(NoJointPath) as info:
        resolve_chain(Q_READY, [Piece("p", [CARRY])], RedundancyParams(max_repairs=50),
                      collides=collides)  # fmt: skip
    assert info.value.sample == 20
    assert "right_hand-board" in str(info.value)


def test_a_flipped_start_is_followed_with_the_hand_flipped_throughout():
    q_flip = Q_READY.copy()
    q_flip[6] -= np.pi  # the same hand pose turned half a turn about its approach axis
    assert flipped(q_flip, X_READY) and not flipped(Q_READY, X_READY)
    q = resolve_path(CARRY, q_start=q_flip)
    assert flipped(q, CARRY).all()
    assert fk_error(q, CARRY @ RZ_PI) < 1e-6
    with pytest.raises(NoJointPath):
        resolve_path(CARRY, RedundancyParams(hand_flip=False), q_start=q_flip)


def test_a_chain_picks_the_flip_at_a_jump_that_lets_the_next_hold_turn():
    # A regrasp (a jump) then a hold that turns the hand by +3.5 rad: from an unflipped
    # hand at q7 near its upper limit that cannot be done; the chain takes the flip that
    # leaves joint 7 room.
    X = tcp_path(60, [0.0, 0.0, 0.0], 3.5)
    pieces = [Piece("approach", [X[:1]], jump=True), Piece("hold", [X])]
    chain = resolve_chain(Q_READY, pieces, RedundancyParams())
    q = chain.q[1]
    assert np.abs(np.diff(q, axis=0)).max() <= RedundancyParams().max_step_rad + 1e-12
    flip = flipped(q[0], X[0])
    assert flipped(q, X).tolist() == [flip] * len(X)
    assert fk_error(q, X @ RZ_PI if flip else X) < 1e-6


def test_alternatives_merge_at_their_common_end_and_the_chain_says_which():
    # Two ways to one pose: a straight shift, and one through a raised detour.
    end = X_READY.copy()
    end[:3, 3] += [0.1, 0.1, 0.0]
    a = tcp_path(20, end[:3, 3] - X_READY[:3, 3], 0.0)
    mid = X_READY.copy()
    mid[:3, 3] += [0.05, 0.05, 0.3]
    b = np.concatenate([tcp_path(10, mid[:3, 3] - X_READY[:3, 3], 0.0),
                        tcp_path(11, end[:3, 3] - mid[:3, 3], 0.0, mid)[1:]])  # fmt: skip
    chain = resolve_chain(Q_READY, [Piece("two ways", [a, b])], RedundancyParams())
    alt = chain.alternative[0]
    X = (a, b)[alt]
    assert len(chain.q[0]) == len(X)
    assert fk_error(chain.q[0], X) < 1e-6


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match="objective"):
        RedundancyParams(objective="best")
    with pytest.raises(ValueError, match="max_step_rad"):
        RedundancyParams(max_step_rad=0.0)
    with pytest.raises(ValueError, match="floor_rad"):
        RedundancyParams(floor_rad=-0.1)


def test_extra_q7_values_make_a_configuration_between_the_grid_values_a_node():
    """A planner's joints whose q7 falls between the grid's values are a node exactly
    when their q7 is passed (``q7_extra``), and not otherwise."""
    from bimanual.motion.redundancy import _Layers

    q = np.array([0.3, 0.4, -0.2, -1.9, 0.2, 2.0, 0.87])
    X = kinematics.forward_kinematics(q)
    grid = kinematics.sample_q7(RedundancyParams().num_q7)
    assert np.abs(grid - q[6]).min() > 0.05
    pieces = [Piece("p", [np.stack([X, X])])]
    for extra, found in (((), False), ((q[6],), True)):
        layers = _Layers(X, pieces, RedundancyParams().num_q7, False, extra)
        d = np.nanmin(np.abs(layers.Q[1] - q).max(axis=1))
        assert (d < 1e-6) == found, d
