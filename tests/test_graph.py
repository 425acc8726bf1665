"""The regrasp graph: the hub search finds the brute-force minimum of regrasps."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bimanual.core import graph
from bimanual.core.graph import NO_GRASP, NodeSet


def random_nodes(rng, n, n_grasps=4, n_poses=3, unimanual=0.2):
    grasp_ids = np.array([f"g{i}" for i in range(n_grasps)])
    gl = rng.choice(grasp_ids, n).astype(object)
    gr = rng.choice(grasp_ids, n).astype(object)
    one = rng.random(n) < unimanual
    side = rng.random(n) < 0.5
    gl[one & side] = NO_GRASP
    gr[one & ~side] = NO_GRASP
    poses = rng.normal(size=(n_poses, 3)) * 0.1
    which = rng.integers(0, n_poses, n)
    angles = rng.uniform(-0.5, 0.5, n_poses)
    R = np.array(
        [[[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]] for a in angles]
    )
    return NodeSet(
        grasp_left=gl.astype(str),
        grasp_right=gr.astype(str),
        p_WB=poses[which],
        R_WB=R[which],
        p_WTcp_left=poses[which] + rng.normal(size=(n, 3)) * 0.05,
        p_WTcp_right=poses[which] + rng.normal(size=(n, 3)) * 0.05,
    )


def random_columns(rng, n_nodes, n_cols, size):
    return [np.sort(rng.choice(n_nodes, size=size, replace=False)) for _ in range(n_cols)]


@settings(max_examples=60, deadline=None, derandomize=True)
@given(seed=st.integers(0, 10_000), n_cols=st.integers(1, 6), size=st.integers(1, 8))
def test_hub_search_finds_the_minimal_regrasp_count(seed, n_cols, size):
    rng = np.random.default_rng(seed)
    nodes = random_nodes(rng, 30)
    columns = random_columns(rng, 30, n_cols, size)
    initial = int(rng.integers(0, 30))
    path = graph.shortest_path(nodes, columns, initial)
    assert path.regrasps == graph.brute_force_min_regrasps(nodes, columns, initial)
    assert len(path.nodes) == n_cols
    for h, k in enumerate(path.nodes):
        assert k in columns[h]
    greedy = graph.greedy_path(nodes, columns, initial)
    assert greedy.regrasps >= path.regrasps


def test_tie_break_prefers_less_motion():
    """Two zero-regrasp routes: the one that moves the board less wins."""
    nodes = NodeSet(
        grasp_left=np.array(["a", "a", "a"]),
        grasp_right=np.array(["b", "b", "b"]),
        p_WB=np.array([[0, 0, 0], [0.5, 0, 0], [0.05, 0, 0]], float),
        R_WB=np.repeat(np.eye(3)[None], 3, axis=0),
        p_WTcp_left=np.zeros((3, 3)),
        p_WTcp_right=np.zeros((3, 3)),
    )
    path = graph.shortest_path(nodes, [np.array([1, 2])], initial=0)
    assert path.nodes == [2] and path.regrasps == 0
    assert path.motion_m == pytest.approx(0.05)


def test_regrasp_counts():
    nodes = NodeSet(
        grasp_left=np.array(["a", "a", "c", NO_GRASP]),
        grasp_right=np.array(["b", "d", "d", "b"]),
        p_WB=np.zeros((4, 3)),
        R_WB=np.repeat(np.eye(3)[None], 4, axis=0),
        p_WTcp_left=np.zeros((4, 3)),
        p_WTcp_right=np.zeros((4, 3)),
    )
    assert graph.regrasps(nodes, 0, np.arange(4)).tolist() == [0, 1, 2, 1]


def test_empty_column_is_an_error():
    rng = np.random.default_rng(0)
    nodes = random_nodes(rng, 5)
    with pytest.raises(graph.NoPathError, match="operation 1"):
        graph.shortest_path(nodes, [np.array([0]), np.array([], int)], 0)


@pytest.mark.slow
def test_large_graph_stays_linear():
    """Thousands of nodes per column: edges grow with the same-grasp groups, not n^2."""
    rng = np.random.default_rng(1)
    n = 3000
    nodes = random_nodes(rng, n, n_grasps=40, n_poses=30)
    columns = random_columns(rng, n, 5, 2000)
    G = graph.build_graph(nodes, columns, 0)
    assert G.number_of_edges() < 0.2 * 5 * 2000**2
    path = graph.shortest_path(nodes, columns, 0)
    # Vectorised exhaustive dynamic programme over all node pairs.
    prev, best = np.array([0]), np.array([0])
    for col in columns:
        r = graph.regrasps(nodes, prev[:, None], col[None, :])
        best, prev = (best[:, None] + r).min(axis=0), col
    assert path.regrasps == best.min()
