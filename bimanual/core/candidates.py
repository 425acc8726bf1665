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

Stability screening (``CandidateParams.screen_stability``). The combined task has about
15,000 two-arm (operation, candidate) checks, and most are far from the limit, so two
bounds of the LP's optimum u* decide most of them without the LP:

- an upper bound, the u of a feasible point: the wrenches of least norm in the
  box-scaled variables ``W^-1 w`` that balance the board, ``sum_i A_i w_i = b``, i.e.
  ``w = W^2 A^T (A W^2 A^T)^-1 b`` (A = [A_1, A_2] the grippers' wrench maps to the world
  about the COM, W the box half-widths, b the load), rated by the stability module's own
  certificate (box and joint torques); u* <= 1 - margin when it is;
- a lower bound from the LP without its torque rows, by duality: for any direction c,
  ``c^T b = sum_i (A_i^T c)^T w_i <= u sum_i |W A_i^T c|_1``, so
  ``u* >= |c^T b| / sum_i |W A_i^T c|_1``; c is improved by iteratively reweighted least
  squares on ``min sum_i |W A_i^T c|_1 s.t. c^T b = 1`` (each iterate gives a valid
  bound; ``screen_iterations`` of them); u* > 1 - margin when it is.

Measured on the combined task (seed 0): about 95% of the checks are decided by the
bounds (5,263 of the 5,951 stable ones, 9,482 of the 9,510 unstable ones), the LP runs
on 702, and the stability checks take about 0.2 s instead of 1.6 s. The tool's cylinder
is checked after the bounds, only where the configuration may be stable.

Only the undecided go to the LP, so the stable mask is the LP's (``tests/test_planner.py``
compares it with the LP everywhere). Where a bound decided, ``u`` holds the bound (the
feasible point's, with its certificate, or the lower bound, with NaN wrenches) and
``exact`` is False; :func:`refine_stability` computes the LP where a caller needs the
optimum (the planner: its path's configurations). An operation that no candidate resists
gets every check, so that its best utilisation is exact.

Configuration 0 is the task's initial configuration (given by the caller), which is a
candidate like the others.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from bimanual.core import kinematics
from bimanual.core.collision import WorkcellCollisionModel, arm_spheres
from bimanual.core.graph import NO_GRASP, NodeSet
from bimanual.core.grasps import Grasp, GripperModel, edge_grasp_candidates
from bimanual.core.panda import Q_READY, TAU_MAX
from bimanual.core.plan import ArmGrasp, Certificate, Configuration
from bimanual.core.stability import check_stability_batch
from bimanual.core.statics import GRAVITY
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
        limit_floor_rad: IK solutions nearer a joint limit than this do not count [rad]:
            the joint paths' floor (``RedundancyParams.floor_rad``), below which a
            configuration's joints are no node of any joint path.
        collision_margin_m: least signed distance of every checked pair [m].
        min_grasp_separation_m: least distance between the two TCPs [m].
        tool_clearance_m: least distance from an operation's point to a holding TCP [m].
        tool_radius_m, tool_height_m: the tool's keep-out cylinder above the point [m].
        unimanual: also generate one-arm candidates.
        stability_margin: a candidate is stable for an operation when u <= 1 - margin.
        screen_stability: decide the stability of two-arm candidates by bounds where
            they suffice, the LP elsewhere (module docstring); False: the LP everywhere.
        screen_iterations: reweighting iterations of the lower bound.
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
    limit_floor_rad: float = 0.08
    collision_margin_m: float = 0.01
    min_grasp_separation_m: float = 0.2
    tool_clearance_m: float = 0.15
    tool_radius_m: float = 0.03
    tool_height_m: float = 0.3
    unimanual: bool = True
    stability_margin: float = 0.0
    screen_stability: bool = True
    screen_iterations: int = 6

    def __post_init__(self):
        if self.ranking not in ("map", "random"):
            raise ValueError(f"ranking must be 'map' or 'random', got {self.ranking!r}")
        if self.grasps_per_arm < 1 or self.num_q7 < 1:
            raise ValueError("grasps_per_arm and num_q7 must be positive")
        if not (np.isfinite(self.limit_floor_rad) and self.limit_floor_rad >= 0.0):
            raise ValueError(
                f"CandidateParams.limit_floor_rad must be >= 0, got {self.limit_floor_rad}"
            )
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
        u: (M, N) utilisation per operation (inf where the tool check fails; a bound
            where ``exact`` is False).
        w_G: (M, N, 2, 6) certifying wrenches (NaN for a free arm); tau: (M, N, 2, 7).
        tool_ok: (M, N) whether the tool reaches the operation's point (False, not
            checked, where a bound proved the configuration unstable).
        stable: (M, N) ``u <= 1 - stability_margin``.
        exact: (M, N) whether u is the LP's optimum (else a bound decided stability:
            module docstring, "Stability screening").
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
    exact: np.ndarray = field(default_factory=lambda: np.empty((0, 0), dtype=bool))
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
        q, ok = kinematics.best_ik(X_BaseG[idx[:, 0], idx[:, 1]], q7, Q_READY,
                                   min_limit_distance=params.limit_floor_rad)  # fmt: skip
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
    """Fills ``cs.tool_ok``, ``cs.u``, ``cs.w_G``, ``cs.tau``, ``cs.exact`` and
    ``cs.stable``.

    Cheapest first: the tool's clearance from the holding TCPs, the stability bounds
    (two-arm) and closed forms (one-arm), the tool's keep-out cylinder where the
    configuration may be stable, the LP where the bounds did not decide and the tool
    reaches. The result is that of every check everywhere: ``stable`` is the same, and
    ``u`` is inf wherever the tool check fails; ``tool_ok`` is False where a bound proved
    the configuration unstable (the cylinder is not checked there)."""
    N, M = len(cs), len(operations)
    limit = 1.0 - params.stability_margin
    wrench = np.array([op.wrench_B() for op in operations]).reshape(M, 6)
    p_B = np.array([op.point_B for op in operations]).reshape(M, 3)
    p_W = np.einsum("nij,mj->mni", cs.X_WB[:, :3, :3], p_B) + cs.X_WB[None, :, :3, 3]
    clear = np.ones((M, N), dtype=bool)
    for g, arm in ((cs.g_left, "left"), (cs.g_right, "right")):
        d = np.linalg.norm(p_W - cs.tcp_positions(arm)[None], axis=-1)
        clear &= np.where(g[None] >= 0, np.nan_to_num(d, nan=np.inf) >= params.tool_clearance_m,
                          True)  # fmt: skip
    cs.u = np.full((M, N), np.inf)
    cs.w_G = np.full((M, N, 2, 6), np.nan)
    cs.tau = np.full((M, N, 2, 7), np.nan)
    cs.exact = np.ones((M, N), dtype=bool)
    cs.tool_ok = np.zeros((M, N), dtype=bool)
    both = (cs.g_left >= 0) & (cs.g_right >= 0)

    # Two-arm pairs: the bounds decide most; the rest (lp) waits for the tool check.
    m2, n2 = np.nonzero(clear & both[None])
    lp = np.ones(len(n2), dtype=bool)
    if len(n2) and params.screen_stability:
        ub, lb = _two_arm_bounds(cs, workcell, wrench, m2, n2, limit, params.screen_iterations)
        stable = ub.u <= limit
        unstable = ~stable & (lb > limit)
        sm, sn = m2[stable], n2[stable]
        cs.u[sm, sn], cs.w_G[sm, sn], cs.tau[sm, sn] = ub.u[stable], ub.w_G[stable], ub.tau[stable]
        cs.u[m2[unstable], n2[unstable]] = lb[unstable]
        cs.exact[m2[~unstable], n2[~unstable]] = False
        cs.exact[m2[unstable], n2[unstable]] = False
        lp = ~stable & ~unstable
    else:
        cs.exact[m2, n2] = False
    # One-arm holds: a closed form.
    for a, g, q in ((0, cs.g_left, cs.q_left), (1, cs.g_right, cs.q_right)):
        m1, n1 = np.nonzero(clear & ((g >= 0) & ~both)[None])
        if not len(n1):
            continue
        res = check_stability_batch(
            cs.X_WB[n1],
            np.array([cs.grasps[i].X_BG for i in g[n1]]).reshape(-1, 1, 4, 4),
            q[n1][:, None],
            workcell.X_WBase2()[a : a + 1],
            operation_wrench_B=wrench[m1],
            **_stability_common(workcell),
        )
        cs.u[m1, n1] = res.u
        cs.w_G[m1, n1, a] = res.w_G[:, 0]
        cs.tau[m1, n1, a] = res.tau[:, 0]
    # The tool's cylinder where the configuration may be stable.
    check = clear & ((cs.u <= limit) | ~cs.exact)
    check[m2[~lp], n2[~lp]] &= cs.u[m2[~lp], n2[~lp]] <= limit
    mc, nc = np.nonzero(check)
    cs.tool_ok[mc, nc] = _tool_clear(cs, workcell, p_W[mc, nc], nc, params)
    blocked = check & ~cs.tool_ok
    cs.u[blocked], cs.w_G[blocked], cs.tau[blocked] = np.inf, np.nan, np.nan
    cs.exact[blocked] = True
    keep = cs.tool_ok[m2[lp], n2[lp]]
    cs.counts["stability_lp"] = int(keep.sum())
    cs.counts["stability_bounds"] = int((~lp).sum())
    _solve_two_arm(cs, workcell, wrench, m2[lp][keep], n2[lp][keep])
    cs.exact[m2[lp][~keep], n2[lp][~keep]] = True  # u = inf: the tool does not reach
    cs.stable = cs.u <= limit
    # An operation nothing resists: every check, for its exact best utilisation.
    for m in np.flatnonzero(~cs.stable.any(axis=1)):
        n = np.flatnonzero(clear[m] & ~cs.exact[m])
        tool = _tool_clear(cs, workcell, p_W[m, n], n, params)
        cs.tool_ok[m, n] = tool
        cs.u[m, n[~tool]] = np.inf
        cs.exact[m, n[~tool]] = True
        refine_stability(cs, workcell, operations, np.full(n.size, m), n)
    cs.counts["stable_per_operation"] = cs.stable.sum(axis=1).tolist()


def _tool_clear(cs: CandidateSet, workcell: Workcell, p_W: np.ndarray, n: np.ndarray,
                params: CandidateParams) -> np.ndarray:  # fmt: skip
    """Whether the vertical segment of ``tool_height_m`` above each point p_W (K, 3) keeps
    ``tool_radius_m`` from every sphere of both arms of candidate n (K,): (K,) bool."""
    ok = np.ones(len(n), dtype=bool)
    if not len(n):
        return ok
    nodes, j = np.unique(n, return_inverse=True)
    for arm, q in (("left", cs.q_left), ("right", cs.q_right)):
        S, r, _ = arm_spheres(q[nodes], workcell.X_WBase[arm])  # (U, S, 3)
        lim2 = (r + params.tool_radius_m) ** 2
        for k in range(0, len(n), 4096):
            sl = slice(k, k + 4096)
            d = S[j[sl]] - p_W[sl, None]
            dz = d[..., 2] - np.clip(d[..., 2], 0.0, params.tool_height_m)
            d2 = d[..., 0] ** 2 + d[..., 1] ** 2 + dz**2
            ok[sl] &= np.all(d2 >= lim2, axis=-1)
    return ok


def refine_stability(
    cs: CandidateSet,
    workcell: Workcell,
    operations: list[Operation],
    m_idx: np.ndarray,
    n_idx: np.ndarray,
) -> None:
    """The LP's optimum (u, wrenches, torques) for the (operation, candidate) pairs
    ``(m_idx[i], n_idx[i])`` that a bound decided (``cs.exact`` False); ``cs.stable`` is
    unchanged (the bounds are rigorous). A stable pair keeps its feasible point's
    certificate if the LP's is not better (the IPM's u is within its tolerance of the
    optimum, the bound's may equal it); an unstable pair's u, a lower bound, is replaced
    by the LP's."""
    m_idx, n_idx = np.asarray(m_idx, dtype=int), np.asarray(n_idx, dtype=int)
    todo = ~cs.exact[m_idx, n_idx]
    wrench = np.array([op.wrench_B() for op in operations]).reshape(-1, 6)
    _solve_two_arm(cs, workcell, wrench, m_idx[todo], n_idx[todo], keep_better=True)


def _stability_common(workcell: Workcell) -> dict:
    return dict(
        board_mass=workcell.board.mass_kg,
        gripper=workcell.gripper,
        tau_max=workcell.tau_max,
        finger_opening=float(workcell.board.size_m[2]),
    )


def _solve_two_arm(cs, workcell, wrench, m_idx, n_idx, keep_better=False) -> None:
    """The stability LP of two-arm pairs (m_idx, n_idx) into cs (exact)."""
    if not len(n_idx):
        return
    X_BGs = np.array([g.X_BG for g in cs.grasps])
    res = check_stability_batch(
        cs.X_WB[n_idx],
        np.stack([X_BGs[cs.g_left[n_idx]], X_BGs[cs.g_right[n_idx]]], axis=1),
        np.stack([cs.q_left[n_idx], cs.q_right[n_idx]], axis=1),
        workcell.X_WBase2(),
        operation_wrench_B=wrench[m_idx],
        **_stability_common(workcell),
    )
    take = np.ones(len(n_idx), dtype=bool)
    if keep_better:  # only a stable pair's u is a feasible point's (an upper bound)
        take = ~(res.u > cs.u[m_idx, n_idx]) | ~cs.stable[m_idx, n_idx]
    m, n = m_idx[take], n_idx[take]
    cs.u[m, n], cs.w_G[m, n], cs.tau[m, n] = res.u[take], res.w_G[take], res.tau[take]
    cs.exact[m_idx, n_idx] = True


def _two_arm_bounds(cs, workcell, wrench, m_idx, n_idx, limit, iterations):
    """Upper and lower bounds of the two-arm LP's optimum for the pairs (m_idx, n_idx)
    (module docstring, "Stability screening"): the feasible point's StabilityBatchResult
    and the lower bounds (K,)."""
    from bimanual.core.stability import _build_problem, _certificate

    common = _stability_common(workcell)
    nodes, j = np.unique(n_idx, return_inverse=True)
    X_BGs = np.array([g.X_BG for g in cs.grasps])
    P = _build_problem(
        cs.X_WB[nodes],
        np.stack([X_BGs[cs.g_left[nodes]], X_BGs[cs.g_right[nodes]]], axis=1),
        np.stack([cs.q_left[nodes], cs.q_right[nodes]], axis=1),
        workcell.X_WBase2(),
        common["board_mass"],
        None,
        common["gripper"],
        common["tau_max"],
        GRAVITY,
        common["finger_opening"],
    )
    # The load b of each pair: minus the operation's wrench in the world, about the COM,
    # plus the weight (as the stability module's equilibrium, sum_i A_i w_i = b).
    w_B = wrench[m_idx]
    R_WB = cs.X_WB[n_idx, :3, :3]
    b = -np.concatenate(
        (np.einsum("kij,kj->ki", R_WB, w_B[:, :3]), np.einsum("kij,kj->ki", R_WB, w_B[:, 3:])),
        axis=1,
    )
    b[:, 5] += common["board_mass"] * GRAVITY
    Pk = replace(P, A=P.A[j], A_inv=P.A_inv[j], b=b, T=P.T[j], g=P.g[j], R_WG=P.R_WG[j],
                 ok=P.ok[j])  # fmt: skip
    half = np.maximum(np.abs(P.w_min), np.abs(P.w_max))
    # Rows W A_i^T of both grippers: (K, 12, 6).
    Mt = np.concatenate([np.swapaxes(P.A[j, i], 1, 2) * half[None, :, None] for i in (0, 1)], 1)
    H = np.einsum("kri,krj->kij", Mt, Mt)
    c = np.linalg.solve(H, b[..., None])[..., 0]
    # Upper bound: the least-norm scaled wrenches x = W^-1 w = Mt H^-1 b.
    x = np.einsum("kri,ki->kr", Mt, c)
    upper = _certificate(Pk, x[:, :6] * half, "bound")
    # Lower bound: |c^T b| / |Mt c|_1 for the reweighted least-squares iterates c.
    lower = np.zeros(len(b))
    idx = np.flatnonzero(upper.u > limit)
    D = np.ones((len(b), 12))
    for it in range(iterations):
        if not idx.size:
            break
        if it:
            Hi = np.einsum("kri,kr,krj->kij", Mt[idx], D[idx], Mt[idx])
            Hi += 1e-12 * np.trace(Hi, axis1=1, axis2=2)[:, None, None] * np.eye(6)
            c_i = np.linalg.solve(Hi, b[idx][..., None])[..., 0]
        else:
            c_i = c[idx]
        d = np.abs(np.einsum("kri,ki->kr", Mt[idx], c_i))
        with np.errstate(invalid="ignore", divide="ignore"):
            val = np.abs(np.einsum("ki,ki->k", c_i, b[idx])) / d.sum(axis=1)
        lower[idx] = np.maximum(lower[idx], np.nan_to_num(val, nan=0.0, posinf=0.0))
        D[idx] = 1.0 / np.maximum(d, 1e-9 * d.max(axis=1, keepdims=True) + 1e-300)
        idx = idx[lower[idx] <= limit]
    return upper, lower


# Plan configurations of candidates ------------------------------------------------------


def grasp_of(g: ArmGrasp | None) -> Grasp | None:
    """The edge :class:`~bimanual.core.grasps.Grasp` of a plan's grasp (its id names the
    edge, the position along it and the flip), or None."""
    if g is None:
        return None
    edge, s, flip = g.id.split("/")
    return Grasp(g.id, g.X_BG, edge, float(s), flip)


def candidate_configuration(cs: CandidateSet, n: int) -> Configuration:
    """Candidate n as a plan :class:`~bimanual.core.plan.Configuration` (no certificate)."""
    grasp = {}
    for a, g in (("left", cs.g_left[n]), ("right", cs.g_right[n])):
        grasp[a] = None if g < 0 else ArmGrasp(cs.grasps[g].id, cs.grasps[g].X_BG)
    return Configuration(
        X_WB=cs.X_WB[n].copy(),
        grasp=grasp,
        q={"left": cs.q_left[n].copy(), "right": cs.q_right[n].copy()},
    )


def candidate_certificate(cs: CandidateSet, m: int, n: int, op_id: str) -> Certificate:
    """The certificate of candidate n under operation m (id ``op_id``)."""
    w_G, tau = {}, {}
    for k, (a, g) in enumerate((("left", cs.g_left[n]), ("right", cs.g_right[n]))):
        w_G[a] = None if g < 0 else cs.w_G[m, n, k].copy()
        tau[a] = None if g < 0 else cs.tau[m, n, k].copy()
    return Certificate(op_id, float(cs.u[m, n]), w_G, tau)
