"""Stable configuration candidates for each operation (paper Sec. III-B.2, Alg. 1 lines 2-5).

A configuration is a board pose X_WB, a grasp (or none) per arm and both arms' joint
positions. The candidates are built once per task and shared by all operations:

1. Board poses: a finite set where a person can work (:class:`CandidateParams`): a grid of
   positions in front of the robots times a set of yaws, the board horizontal (its top
   face up, as drilling needs and as the person cuts from above).
2. Grasps ranked per (pose, arm) by the motion performance map
   (:class:`bimanual.core.performance_map.PerformanceMap`, score of the TCP pose
   X_WB X_BG in the arm's base frame); the best ``grasps_per_arm`` are kept, greedily,
   so that two kept grasps of the same flip lie at least ``grasp_separation_m`` apart
   (otherwise the best grasps crowd around one point of one edge). With
   ``ranking="random"`` (baselines, ablation) they are drawn at random instead.
3. Analytical IK (:func:`bimanual.core.kinematics.best_ik`): among ``num_q7`` samples of
   q7 and the four branches, the solution with the highest ``sigma_min * l`` (minimum
   singular value times the joint-limit factor, which is also what the map scores).
4. Collisions (:class:`bimanual.core.collision.WorkcellCollisionModel`, the collision
   spheres and exact box distances): each arm with its grasp against itself, the table,
   the obstacle and the board first; then the two-arm pairs (grippers at least
   ``min_grasp_separation_m`` apart) against each other. One-arm candidates have the
   free arm parked at :data:`bimanual.core.panda.Q_READY`.
5. Per operation: the tool must reach the operation's point from above and keep clear of
   the grippers: the point at least ``tool_clearance_m`` from each holding TCP, and the
   vertical segment of ``tool_height_m`` above it at least ``tool_radius_m`` from every
   arm sphere; then the stability LP (:mod:`bimanual.core.stability`) under the
   operation's wrench and gravity, batched over all candidates. The stable ones form the
   operation's column of the graph (:mod:`bimanual.core.graph`).

Configuration 0 is the task's initial configuration (given by the caller), which is a
candidate like the others.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from bimanual.core import kinematics
from bimanual.core.collision import WorkcellCollisionModel, arm_spheres
from bimanual.core.graph import NO_GRASP, NodeSet
from bimanual.core.grasps import Grasp, GripperModel, edge_grasp_candidates
from bimanual.core.panda import Q_READY, TAU_MAX
from bimanual.core.stability import check_stability_batch
from bimanual.core.tasks import BoardSpec, Operation

ARMS = ("left", "right")


@dataclass(frozen=True)
class CandidateParams:
    """How candidates are generated (units in the names; defaults documented inline).

    Attributes:
        board_x_m, board_y_m, board_z_m: grid of board centre positions in the world [m]
            (in front of the robots, whose bases stand at x = 0, y = +-0.35 m).
        board_yaw_deg: board yaws about the world z axis [deg]; the board stays level.
        grasps_per_arm: grasps kept per (pose, arm) after ranking.
        grasp_spacing_m: spacing of the edge grasp candidates [m].
        grasp_separation_m: least distance between two kept grasps of one flip [m].
        ranking: ``"map"`` (performance map score) or ``"random"``.
        num_q7: q7 samples of the IK.
        collision_margin_m: least signed distance of every checked pair [m].
        min_grasp_separation_m: least distance between the two TCPs [m].
        tool_clearance_m: least distance from an operation's point to a holding TCP [m].
        tool_radius_m, tool_height_m: the tool's keep-out cylinder above the point [m].
        unimanual: also generate one-arm candidates.
        stability_margin: a candidate is stable for an operation when u <= 1 - margin.
    """

    board_x_m: tuple[float, ...] = (0.45, 0.55)
    board_y_m: tuple[float, ...] = (-0.05, 0.0, 0.05)
    board_z_m: tuple[float, ...] = (0.30,)
    board_yaw_deg: tuple[float, ...] = (0.0, 90.0, 180.0, 270.0)
    grasps_per_arm: int = 8
    grasp_spacing_m: float = 0.02
    grasp_separation_m: float = 0.08
    ranking: str = "map"
    num_q7: int = 16
    collision_margin_m: float = 0.01
    min_grasp_separation_m: float = 0.2
    tool_clearance_m: float = 0.15
    tool_radius_m: float = 0.03
    tool_height_m: float = 0.3
    unimanual: bool = True
    stability_margin: float = 0.0

    def __post_init__(self):
        if self.ranking not in ("map", "random"):
            raise ValueError(f"ranking must be 'map' or 'random', got {self.ranking!r}")
        if self.grasps_per_arm < 1 or self.num_q7 < 1:
            raise ValueError("grasps_per_arm and num_q7 must be positive")
        for name in ("board_x_m", "board_y_m", "board_z_m", "board_yaw_deg"):
            if len(getattr(self, name)) == 0:
                raise ValueError(f"{name} must not be empty")

    def board_poses(self) -> np.ndarray:
        """The board pose set (P, 4, 4), yaw slowest, then x, y, z."""
        out = []
        for yaw in self.board_yaw_deg:
            c, s = np.cos(np.radians(yaw)), np.sin(np.radians(yaw))
            for x in self.board_x_m:
                for y in self.board_y_m:
                    for z in self.board_z_m:
                        X = np.eye(4)
                        X[:2, :2] = [[c, -s], [s, c]]
                        X[:3, 3] = (x, y, z)
                        out.append(X)
        return np.array(out)


@dataclass
class Workcell:
    """What the candidates are checked against: bases, collision model, board, gripper."""

    collision: WorkcellCollisionModel
    board: BoardSpec
    gripper: GripperModel = field(default_factory=GripperModel)
    tau_max: np.ndarray = field(default_factory=lambda: TAU_MAX.copy())

    @property
    def X_WBase(self) -> dict[str, np.ndarray]:
        return self.collision.X_WBase

    def X_WBase2(self) -> np.ndarray:
        return np.stack([self.X_WBase["left"], self.X_WBase["right"]])


@dataclass
class CandidateSet:
    """Candidate configurations (one row each; row 0 is the initial configuration).

    Attributes:
        grasps: the grasp list that ``g_left``/``g_right`` index (-1: no grasp).
        X_WB: (N, 4, 4) board poses; pose: (N,) index into the pose set (-1: initial).
        g_left, g_right: (N,) grasp indices; q_left, q_right: (N, 7) [rad].
        u: (M, N) utilisation per operation (inf where the tool check fails).
        w_G: (M, N, 2, 6) certifying wrenches (NaN for a free arm); tau: (M, N, 2, 7).
        tool_ok: (M, N) whether the tool reaches the operation's point.
        stable: (M, N) ``u <= 1 - stability_margin``.
        counts: how many candidates survived each stage.
    """

    grasps: list[Grasp]
    X_WB: np.ndarray
    pose: np.ndarray
    g_left: np.ndarray
    g_right: np.ndarray
    q_left: np.ndarray
    q_right: np.ndarray
    u: np.ndarray
    w_G: np.ndarray
    tau: np.ndarray
    tool_ok: np.ndarray
    stable: np.ndarray
    counts: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.g_left)

    def grasp_id(self, index: int) -> str:
        return NO_GRASP if index < 0 else self.grasps[index].id

    def tcp_positions(self, arm: str) -> np.ndarray:
        """(N, 3) TCP positions in the world (from the grasps; NaN for a free arm)."""
        g = self.g_left if arm == "left" else self.g_right
        p_BG = np.array([gr.X_BG[:3, 3] for gr in self.grasps] + [[np.nan] * 3])[g]
        return np.einsum("nij,nj->ni", self.X_WB[:, :3, :3], p_BG) + self.X_WB[:, :3, 3]

    def node_set(self) -> NodeSet:
        ids = np.array([gr.id for gr in self.grasps] + [NO_GRASP], dtype=object)
        return NodeSet(
            grasp_left=ids[self.g_left].astype(str),
            grasp_right=ids[self.g_right].astype(str),
            p_WB=self.X_WB[:, :3, 3],
            R_WB=self.X_WB[:, :3, :3],
            p_WTcp_left=np.nan_to_num(self.tcp_positions("left")),
            p_WTcp_right=np.nan_to_num(self.tcp_positions("right")),
        )

    def columns(self) -> list[np.ndarray]:
        return [np.flatnonzero(row) for row in self.stable]


def _inv(X: np.ndarray) -> np.ndarray:
    Xi = np.zeros_like(X)
    R = X[..., :3, :3]
    Xi[..., :3, :3] = np.swapaxes(R, -1, -2)
    Xi[..., :3, 3] = -np.einsum("...ji,...j->...i", R, X[..., :3, 3])
    Xi[..., 3, 3] = 1.0
    return Xi


def _select_diverse(order: np.ndarray, p: np.ndarray, flip: np.ndarray, k: int, sep: float):
    """The first k of ``order`` such that two selected grasps of one flip are >= sep apart."""
    chosen: list[int] = []
    for i in order:
        if all(flip[i] != flip[j] or np.linalg.norm(p[i] - p[j]) >= sep for j in chosen):
            chosen.append(int(i))
            if len(chosen) == k:
                break
    return chosen


def _vertical_segment_distance(S: np.ndarray, p: np.ndarray, height: float) -> np.ndarray:
    """Distance of points S (N, K, 3) to the vertical segments from p (M, N, 3) up by
    ``height`` [m]: (M, N, K)."""
    dx = S[None, :, :, 0] - p[:, :, None, 0]
    dy = S[None, :, :, 1] - p[:, :, None, 1]
    dz = S[None, :, :, 2] - p[:, :, None, 2]
    dz = dz - np.clip(dz, 0.0, height)
    return np.sqrt(dx * dx + dy * dy + dz * dz)


def generate_candidates(
    workcell: Workcell,
    operations: list[Operation],
    initial: tuple[np.ndarray, Grasp | None, Grasp | None, np.ndarray, np.ndarray],
    params: CandidateParams | None = None,
    performance_map=None,
    rng: np.random.Generator | None = None,
) -> CandidateSet:
    """The candidates of a task and their stability under each operation (module docstring).

    Args:
        workcell: the workcell (bases, collision model, board, gripper, torque limits).
        operations: the task's operations, in order.
        initial: the initial configuration (X_WB, left grasp, right grasp, q_left,
            q_right); it becomes candidate 0.
        params: generation parameters (defaults: :class:`CandidateParams`).
        performance_map: the map that ranks grasps (needed with ``ranking="map"``).
        rng: random generator of the ``"random"`` ranking.
    """
    params = CandidateParams() if params is None else params
    if params.ranking == "map" and performance_map is None:
        raise ValueError("ranking='map' needs a performance map")
    rng = np.random.default_rng(0) if rng is None else rng
    board = workcell.board
    grasps = edge_grasp_candidates(board.size_m, spacing=params.grasp_spacing_m)
    X_BG = np.array([g.X_BG for g in grasps])
    p_BG = X_BG[:, :3, 3]
    flip = np.array([g.flip for g in grasps])
    poses = params.board_poses()
    P, G = len(poses), len(grasps)
    X_WBase = workcell.X_WBase
    q7 = kinematics.sample_q7(params.num_q7)
    counts: dict[str, int] = {"board_poses": P, "grasps": G}

    # 2-3. Rank grasps per (pose, arm), keep the best, solve their IK.
    X_WG = np.einsum("pij,gjk->pgik", poses, X_BG)  # (P, G, 4, 4)
    kept: dict[str, list[tuple[int, int, np.ndarray]]] = {}
    for arm in ARMS:
        X_BaseG = np.einsum("ij,pgjk->pgik", _inv(X_WBase[arm]), X_WG)
        if params.ranking == "map":
            score = performance_map.score(X_BaseG)
        else:
            score = rng.random((P, G))
        picks = []
        for p in range(P):
            order = np.argsort(-score[p], kind="stable")
            order = order[score[p, order] > 0] if params.ranking == "map" else order
            for g in _select_diverse(order, p_BG, flip, params.grasps_per_arm,
                                     params.grasp_separation_m):  # fmt: skip
                picks.append((p, g))
        idx = np.array(picks, dtype=int).reshape(-1, 2)
        q, ok = kinematics.best_ik(X_BaseG[idx[:, 0], idx[:, 1]], q7, Q_READY)
        kept[arm] = [(int(p), int(g), q[i]) for i, (p, g) in enumerate(idx) if ok[i]]
        counts[f"ik_{arm}"] = len(kept[arm])

    # 4a. Each arm alone with its grasp, the other parked: collision-free?
    margin = params.collision_margin_m
    thickness = float(board.size_m[2])
    alone: dict[str, list[tuple[int, int, np.ndarray]]] = {}
    for arm in ARMS:
        items = kept[arm]
        if not items:
            alone[arm] = []
            continue
        q = np.array([it[2] for it in items])
        Xb = poses[[it[0] for it in items]]
        park = np.broadcast_to(Q_READY, q.shape)
        ql, qr = (q, park) if arm == "left" else (park, q)
        D = workcell.collision.min_distances(ql, qr, Xb, held_by=(arm,),
                                             finger_openings=thickness)  # fmt: skip
        free = np.ones(len(items), dtype=bool)
        for name, d in D.items():
            if name.startswith(arm + "_"):
                free &= d >= margin
        alone[arm] = [it for it, f in zip(items, free, strict=True) if f]
        counts[f"collision_free_{arm}"] = len(alone[arm])

    # 4b. Configurations: two-arm pairs per pose, and one-arm holds.
    X0, gl0, gr0, ql0, qr0 = initial
    gid = {g.id: i for i, g in enumerate(grasps)}
    rows_pose, rows_gl, rows_gr, rows_ql, rows_qr = (
        [-1],
        [],
        [],
        [np.asarray(ql0, float)],
        [np.asarray(qr0, float)],
    )
    for gr0_, rows in ((gl0, rows_gl), (gr0, rows_gr)):
        if gr0_ is not None and gr0_.id not in gid:
            gid[gr0_.id] = len(grasps)
            grasps.append(gr0_)
        rows.append(-1 if gr0_ is None else gid[gr0_.id])
    by_pose = {arm: {} for arm in ARMS}
    for arm in ARMS:
        for p, g, q in alone[arm]:
            by_pose[arm].setdefault(p, []).append((g, q))
    pair_rows = []
    for p in range(P):
        for gl, ql in by_pose["left"].get(p, []):
            for gr, qr in by_pose["right"].get(p, []):
                if np.linalg.norm(p_BG[gl] - p_BG[gr]) >= params.min_grasp_separation_m:
                    pair_rows.append((p, gl, gr, ql, qr))
    if pair_rows:
        ql = np.array([r[3] for r in pair_rows])
        qr = np.array([r[4] for r in pair_rows])
        hit = workcell.collision.in_collision(
            ql, qr, poses[[r[0] for r in pair_rows]], held_by=ARMS,
            finger_openings=thickness, margin=margin,
        )  # fmt: skip
        pair_rows = [r for r, h in zip(pair_rows, hit, strict=True) if not h]
    counts["two_arm"] = len(pair_rows)
    for p, gl, gr, ql, qr in pair_rows:
        rows_pose.append(p)
        rows_gl.append(gl)
        rows_gr.append(gr)
        rows_ql.append(ql)
        rows_qr.append(qr)
    if params.unimanual:
        one = []
        for arm in ARMS:
            for p, g, q in alone[arm]:
                one.append((arm, p, g, q))
        if one:
            hit = _one_arm_collisions(workcell, one, poses, thickness, margin)
            one = [o for o, h in zip(one, hit, strict=True) if not h]
        counts["one_arm"] = len(one)
        for arm, p, g, q in one:
            rows_pose.append(p)
            rows_gl.append(g if arm == "left" else -1)
            rows_gr.append(g if arm == "right" else -1)
            rows_ql.append(q if arm == "left" else Q_READY.copy())
            rows_qr.append(q if arm == "right" else Q_READY.copy())
    pose_idx = np.array(rows_pose, dtype=int)
    X_all = np.concatenate([np.asarray(X0, float)[None], poses[pose_idx[1:]]])
    cs = CandidateSet(
        grasps=grasps,
        X_WB=X_all,
        pose=pose_idx,
        g_left=np.array(rows_gl, dtype=int),
        g_right=np.array(rows_gr, dtype=int),
        q_left=np.array(rows_ql),
        q_right=np.array(rows_qr),
        u=np.empty((0, 0)),
        w_G=np.empty((0,)),
        tau=np.empty((0,)),
        tool_ok=np.empty((0, 0), dtype=bool),
        stable=np.empty((0, 0), dtype=bool),
        counts=counts,
    )
    counts["configurations"] = len(cs)
    evaluate_operations(cs, workcell, operations, params)
    return cs


def _one_arm_collisions(workcell, one, poses, thickness, margin) -> np.ndarray:
    hit = np.zeros(len(one), dtype=bool)
    for arm in ARMS:
        sel = np.array([o[0] == arm for o in one])
        if not sel.any():
            continue
        q = np.array([o[3] for o, s in zip(one, sel, strict=True) if s])
        park = np.broadcast_to(Q_READY, q.shape)
        ql, qr = (q, park) if arm == "left" else (park, q)
        Xb = poses[[o[1] for o, s in zip(one, sel, strict=True) if s]]
        hit[sel] = workcell.collision.in_collision(
            ql, qr, Xb, held_by=(arm,), finger_openings=thickness, margin=margin
        )
    return hit


def evaluate_operations(
    cs: CandidateSet, workcell: Workcell, operations: list[Operation], params: CandidateParams
) -> None:
    """Fills ``cs.tool_ok``, ``cs.u``, ``cs.w_G``, ``cs.tau`` and ``cs.stable``."""
    N, M = len(cs), len(operations)
    X_WBase = workcell.X_WBase
    p_B = np.array([op.point_B for op in operations]).reshape(M, 3)
    p_W = np.einsum("nij,mj->mni", cs.X_WB[:, :3, :3], p_B) + cs.X_WB[None, :, :3, 3]
    ok = np.ones((M, N), dtype=bool)
    for arm, g in (("left", cs.g_left), ("right", cs.g_right)):
        d = np.linalg.norm(p_W - cs.tcp_positions(arm)[None], axis=-1)
        ok &= np.where(g[None] >= 0, np.nan_to_num(d, nan=np.inf) >= params.tool_clearance_m, True)
    for arm, q in (("left", cs.q_left), ("right", cs.q_right)):
        S, r, _ = arm_spheres(q, X_WBase[arm])  # (N, S, 3)
        d = _vertical_segment_distance(S, p_W, params.tool_height_m)  # (M, N, S)
        ok &= np.all(d >= r + params.tool_radius_m, axis=-1)
    cs.tool_ok = ok

    u = np.full((M, N), np.inf)
    w_G = np.full((M, N, 2, 6), np.nan)
    tau = np.full((M, N, 2, 7), np.nan)
    wrench = np.array([op.wrench_B() for op in operations]).reshape(M, 6)
    X_BGs = np.array([g.X_BG for g in cs.grasps])
    X_WBase2 = workcell.X_WBase2()
    both = (cs.g_left >= 0) & (cs.g_right >= 0)
    common = dict(
        board_mass=workcell.board.mass_kg,
        gripper=workcell.gripper,
        tau_max=workcell.tau_max,
        finger_opening=float(workcell.board.size_m[2]),
    )
    m_idx, n_idx = np.nonzero(ok & both[None])
    if len(n_idx):
        res = check_stability_batch(
            cs.X_WB[n_idx],
            np.stack([X_BGs[cs.g_left[n_idx]], X_BGs[cs.g_right[n_idx]]], axis=1),
            np.stack([cs.q_left[n_idx], cs.q_right[n_idx]], axis=1),
            X_WBase2,
            operation_wrench_B=wrench[m_idx],
            **common,
        )
        u[m_idx, n_idx] = res.u
        w_G[m_idx, n_idx] = res.w_G
        tau[m_idx, n_idx] = res.tau
    for a, (g, q) in enumerate(((cs.g_left, cs.q_left),
                               (cs.g_right, cs.q_right))):  # fmt: skip
        only = (g >= 0) & ~both
        m_idx, n_idx = np.nonzero(ok & only[None])
        if not len(n_idx):
            continue
        res = check_stability_batch(
            cs.X_WB[n_idx],
            X_BGs[g[n_idx]][:, None],
            q[n_idx][:, None],
            X_WBase2[a : a + 1],
            operation_wrench_B=wrench[m_idx],
            **common,
        )
        u[m_idx, n_idx] = res.u
        w_G[m_idx, n_idx, a] = res.w_G[:, 0]
        tau[m_idx, n_idx, a] = res.tau[:, 0]
    cs.u, cs.w_G, cs.tau = u, w_G, tau
    cs.stable = u <= 1.0 - params.stability_margin
    cs.counts["stable_per_operation"] = cs.stable.sum(axis=1).tolist()
