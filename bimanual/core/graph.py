"""The stable configuration graph and its search (paper Sec. III-C, Eqs. 10-11).

Operations h = 1..m form the graph's columns; the nodes of column h are the
configurations that are stable under operation h. Moving from node u of column h to
node v of column h+1 costs the number of regrasps

    r(u, v) = sum over the arms of [grasp_u(arm) != grasp_v(arm)]   in {0, 1, 2},

where "no grasp" is a grasp value of its own (letting go or taking hold counts as one);
the same grasps at another board pose cost 0 (both arms carry the board). Ties are broken
by a motion cost: the board's displacement plus the displacement of each TCP,

    m(u, v) = |p_B,u - p_B,v| + rho * angle(R_B,u, R_B,v)
              + sum over the arms of |p_Tcp,u - p_Tcp,v|     [m],

with rho [m/rad] converting rotation into length (an arm's TCP without a grasp does not
count). The search minimises ``REGRASP_WEIGHT * r + m`` summed along the path, with
``REGRASP_WEIGHT`` large enough that no motion saving outweighs a regrasp: the path has
the fewest regrasps (Eq. 11, including the cost from the initial configuration) and,
among those, the least motion.

Search without enumerating node pairs. Columns may hold thousands of nodes, so the graph
is built with hub nodes between consecutive columns (networkx ``DiGraph``, searched with
``networkx.shortest_path``, Dijkstra):

- r = 0: explicit edges between nodes with the same pair of grasps (at most the number of
  board poses on each side), weighted by the exact motion cost;
- r = 1: a hub per (arm that keeps its grasp, that grasp): u -> hub -> v;
- r = 2: one hub per column pair: u -> hub -> v.

A hub charges its r to every pair it joins, also to pairs that need fewer regrasps; those
pairs always have the cheaper route too, so the shortest path's regrasp count is exact.
The motion cost through a hub is split through the hub's reference (the mean board pose
and TCP positions of the hub's members in the next column):
``m(u, hub) + m(hub, v) >= m(u, v)`` by the triangle inequality, so the tie-break for
regrasping transitions is approximate (an upper bound) while the regrasp count is exact.
The number of edges grows linearly with the number of nodes (plus the same-grasp edges).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass

import networkx as nx
import numpy as np

REGRASP_WEIGHT = 1.0e4  # [m]: one regrasp outweighs any motion saving
ROTATION_WEIGHT = 0.3  # rho [m/rad]
NO_GRASP = ""  # grasp value of an arm that holds nothing


@dataclass(frozen=True)
class NodeSet:
    """Configurations as arrays (one row per configuration), shared by all columns.

    Attributes:
        grasp_left, grasp_right: grasp ids, ``NO_GRASP`` ("") where the arm holds nothing.
        p_WB: board positions (N, 3) [m]; R_WB: board rotations (N, 3, 3).
        p_WTcp_left, p_WTcp_right: TCP positions (N, 3) [m] (ignored where no grasp).
    """

    grasp_left: np.ndarray
    grasp_right: np.ndarray
    p_WB: np.ndarray
    R_WB: np.ndarray
    p_WTcp_left: np.ndarray
    p_WTcp_right: np.ndarray

    def __len__(self) -> int:
        return len(self.grasp_left)

    def grasps(self, i: int) -> tuple[str, str]:
        return str(self.grasp_left[i]), str(self.grasp_right[i])


def regrasps(nodes: NodeSet, u: np.ndarray | int, v: np.ndarray | int) -> np.ndarray:
    """r(u, v) for node indices (broadcast)."""
    left = np.asarray(nodes.grasp_left[u] != nodes.grasp_left[v], dtype=int)
    return left + np.asarray(nodes.grasp_right[u] != nodes.grasp_right[v], dtype=int)


def _rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    cos = 0.5 * (np.einsum("...ij,...ij->...", Ra, Rb) - 1.0)
    return np.arccos(np.clip(cos, -1.0, 1.0))


def _motion(p_a, R_a, tl_a, tr_a, hl_a, hr_a, p_b, R_b, tl_b, tr_b, hl_b, hr_b, rho):
    """m between configurations given by their arrays (broadcast over leading axes).

    hl/hr: whether the left/right arm holds a grasp (TCP displacement counts only then).
    """
    m = np.linalg.norm(p_a - p_b, axis=-1) + rho * _rotation_angle(R_a, R_b)
    m = m + np.where(hl_a & hl_b, np.linalg.norm(tl_a - tl_b, axis=-1), 0.0)
    m = m + np.where(hr_a & hr_b, np.linalg.norm(tr_a - tr_b, axis=-1), 0.0)
    return m


def motion_cost(nodes: NodeSet, u, v, rho: float = ROTATION_WEIGHT) -> np.ndarray:
    """m(u, v) [m] for node indices (broadcast)."""
    hl = nodes.grasp_left != NO_GRASP
    hr = nodes.grasp_right != NO_GRASP
    return _motion(
        nodes.p_WB[u], nodes.R_WB[u], nodes.p_WTcp_left[u], nodes.p_WTcp_right[u], hl[u], hr[u],
        nodes.p_WB[v], nodes.R_WB[v], nodes.p_WTcp_left[v], nodes.p_WTcp_right[v], hl[v], hr[v],
        rho,
    )  # fmt: skip


@dataclass
class GraphPath:
    """The result of a search.

    Attributes:
        nodes: one node index (into the NodeSet) per column.
        regrasps: total regrasps, including from the initial configuration.
        motion_m: the path's motion cost [m] (exact, recomputed along the path).
        graph_nodes, graph_edges: size of the searched graph.
    """

    nodes: list[int]
    regrasps: int
    motion_m: float
    graph_nodes: int = 0
    graph_edges: int = 0


class NoPathError(ValueError):
    """A column is empty: some operation has no stable configuration."""


def _mean_rotation(R: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(R.sum(axis=0))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def _node_arrays(nodes: NodeSet, idx: np.ndarray):
    return (
        nodes.p_WB[idx], nodes.R_WB[idx], nodes.p_WTcp_left[idx], nodes.p_WTcp_right[idx],
        nodes.grasp_left[idx] != NO_GRASP, nodes.grasp_right[idx] != NO_GRASP,
    )  # fmt: skip


def _add_hub(G, nodes, hub, prev_keys, prev_idx, cur_keys, cur_idx, r, rho) -> None:
    """Joins every previous node to every current node through ``hub``, charging r
    regrasps; the motion cost is split through the current nodes' mean configuration."""
    if len(prev_idx) == 0 or len(cur_idx) == 0:
        return
    ref = (
        nodes.p_WB[cur_idx].mean(axis=0),
        _mean_rotation(nodes.R_WB[cur_idx]),
        nodes.p_WTcp_left[cur_idx].mean(axis=0),
        nodes.p_WTcp_right[cur_idx].mean(axis=0),
        np.array(True),
        np.array(True),
    )
    m_in = _motion(*_node_arrays(nodes, prev_idx), *ref, rho)
    m_out = _motion(*ref, *_node_arrays(nodes, cur_idx), rho)
    G.add_edges_from(
        (k, hub, {"cost": float(m), "r": 0}) for k, m in zip(prev_keys, m_in, strict=True)
    )
    G.add_edges_from(
        (hub, k, {"cost": REGRASP_WEIGHT * r + float(m), "r": r})
        for k, m in zip(cur_keys, m_out, strict=True)
    )


def build_graph(
    nodes: NodeSet,
    columns: Sequence[np.ndarray],
    initial: int,
    rho: float = ROTATION_WEIGHT,
) -> nx.DiGraph:
    """The layered graph with hubs (see the module docstring).

    Graph nodes: ``("start",)``, ``(h, k)`` for node k of column h (k indexes ``nodes``),
    hubs ``("hub", h, key)`` between column h-1 (or the start, h = 0) and h, and
    ``("goal",)``. Edge attributes: ``cost`` = ``REGRASP_WEIGHT * r + m`` and ``r``.

    Args:
        nodes: all configurations.
        columns: per operation, the indices (into ``nodes``) of its stable configurations.
        initial: index of the initial configuration (may be outside every column).
    """
    for h, col in enumerate(columns):
        if len(col) == 0:
            raise NoPathError(f"operation {h} has no stable configuration")
    G = nx.DiGraph()
    pair = np.char.add(
        np.char.add(nodes.grasp_left.astype(str), "|"), nodes.grasp_right.astype(str)
    )
    prev_keys: list = [("start",)]
    prev_idx = np.array([initial])
    for h, col in enumerate(columns):
        col = np.asarray(col, dtype=int)
        cur_keys = [(h, int(k)) for k in col]
        # r = 0: same grasp pair, explicit edges with the exact motion cost.
        prev_by_pair = _group(prev_idx, pair)
        for p, cur_js in _group(col, pair).items():
            prev_js = prev_by_pair.get(p)
            if not prev_js:
                continue
            m = motion_cost(nodes, prev_idx[prev_js][:, None], col[cur_js][None, :], rho)
            G.add_edges_from(
                (prev_keys[a], cur_keys[b], {"cost": float(m[ia, ib]), "r": 0})
                for ia, a in enumerate(prev_js)
                for ib, b in enumerate(cur_js)
            )
        # r = 1: one hub per (arm, kept grasp); r = 2: one hub. A hub may also join pairs
        # that need fewer regrasps than it charges; that is harmless, since the cheaper
        # route exists too (and the path's regrasps are recounted exactly at the end).
        for arm, attr in (("left", nodes.grasp_left), ("right", nodes.grasp_right)):
            prev_by_g = _group(prev_idx, attr)
            for g, cur_js in _group(col, attr).items():
                prev_js = prev_by_g.get(g, [])
                _add_hub(
                    G, nodes, ("hub", h, arm, g),
                    [prev_keys[j] for j in prev_js], prev_idx[prev_js],
                    [cur_keys[j] for j in cur_js], col[cur_js], 1, rho,
                )  # fmt: skip
        _add_hub(G, nodes, ("hub", h, "both"), prev_keys, prev_idx, cur_keys, col, 2, rho)
        prev_keys, prev_idx = cur_keys, col
    G.add_edges_from((k, ("goal",), {"cost": 0.0, "r": 0}) for k in prev_keys)
    return G


def _group(idx: np.ndarray, attr: np.ndarray) -> dict[str, list[int]]:
    """Positions j in ``idx`` grouped by ``attr[idx[j]]``."""
    out = defaultdict(list)
    for j, value in enumerate(attr[idx]):
        out[value].append(j)
    return out


def shortest_path(
    nodes: NodeSet,
    columns: Sequence[np.ndarray],
    initial: int,
    rho: float = ROTATION_WEIGHT,
) -> GraphPath:
    """The fewest-regrasp path through the columns (ties: least motion); see the module
    docstring. Raises NoPathError if a column is empty."""
    G = build_graph(nodes, columns, initial, rho)
    path = nx.shortest_path(G, ("start",), ("goal",), weight="cost", method="dijkstra")
    chosen = [key[1] for key in path if len(key) == 2 and isinstance(key[0], int)]
    return _finish(nodes, chosen, initial, rho, G.number_of_nodes(), G.number_of_edges())


def _finish(nodes, chosen, initial, rho, n_nodes=0, n_edges=0) -> GraphPath:
    seq = np.array([initial, *chosen])
    r = int(regrasps(nodes, seq[:-1], seq[1:]).sum())
    m = float(motion_cost(nodes, seq[:-1], seq[1:], rho).sum())
    return GraphPath(nodes=list(map(int, chosen)), regrasps=r, motion_m=m,
                     graph_nodes=n_nodes, graph_edges=n_edges)  # fmt: skip


def greedy_path(
    nodes: NodeSet,
    columns: Sequence[np.ndarray],
    initial: int,
    rho: float = ROTATION_WEIGHT,
    margin: np.ndarray | None = None,
) -> GraphPath:
    """Online mode (paper, end of Sec. III-C): operations revealed one at a time.

    At each operation, keep the current configuration if it is stable for it; otherwise
    move to the stable configuration with the fewest regrasps from the current one, ties
    broken by motion and then by the larger stability margin (``margin`` per node, if
    given). Needs no look-ahead; the result has the same form as :func:`shortest_path`.
    """
    current = initial
    chosen = []
    for h, col in enumerate(columns):
        col = np.asarray(col)
        if len(col) == 0:
            raise NoPathError(f"operation {h} has no stable configuration")
        if current in set(col.tolist()):
            chosen.append(int(current))
            continue
        cost = REGRASP_WEIGHT * regrasps(nodes, current, col) + motion_cost(
            nodes, current, col, rho
        )
        if margin is not None:
            cost = cost - 1e-6 * np.asarray(margin)[col]
        current = int(col[int(np.argmin(cost))])
        chosen.append(current)
    return _finish(nodes, chosen, initial, rho)


def brute_force_min_regrasps(nodes: NodeSet, columns: Sequence[np.ndarray], initial: int) -> int:
    """The minimal regrasp count by exhaustive dynamic programming over all node pairs
    (for tests on small graphs)."""
    best = {initial: 0}
    for col in columns:
        best = {int(v): min(c + int(regrasps(nodes, u, v)) for u, c in best.items()) for v in col}
    return min(best.values())
