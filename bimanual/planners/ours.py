"""Our planner (paper Alg. 1, lines 2-9): candidates ranked by the motion performance map,
the fewest-regrasp path through the stable configuration graph whose regrasps can all be
carried out, stable intersections (one-arm intermediate holds by directional gradient
resampling) and the Multi-Grasp Transition Check.

Pipeline (:func:`plan_task`):

1. The initial configuration: the board at the scenario's pose (``scenario.board.X_WB``),
   held by both arms with :data:`INITIAL_GRASPS` (the left arm at the middle of its short
   edge, the right arm on the near long edge), each arm's joints from the analytical IK.
   The first operation's regrasps are counted from it (paper Eqs. 10-11).
2. Candidates and their stability per operation (:mod:`bimanual.core.candidates`).
3. The search (below): the path of fewest regrasps, ties broken by motion, among the
   paths whose every regrasp has a one-arm intermediate.
4. Transitions between consecutive configurations of the path: the same grasps ->
   ``carry``; one arm regrasps -> a one-arm intermediate hold of the other arm
   (:func:`bimanual.core.intersections.find_intermediate`, started from the poses the
   oracle found feasible): carry there, release, reach, grasp, carry on; both arms
   regrasp -> one shared intermediate where each arm in turn holds alone (MTC,
   :func:`bimanual.core.intersections.find_shared_intermediate`), otherwise two single
   intermediates in an order the oracle found feasible.
5. Every configuration gets its stability certificate(s), and segments their durations:
   a motion takes ``max(min_motion_s, distance / speed)``; fingers ``gripper_s``.
6. The motion check (``PlannerParams.motion_check``), one of:

   - ``"rollout"`` (:mod:`bimanual.planners.motion`): each transition is
     played with the simulation's own paths and QP controller as it is built; a motion
     that does not arrive excludes the move and the search goes on; the plan keeps the
     joints the arms arrive with. After ``motion_check_budget`` rejections, or when they
     leave no path, planning goes on without it (the plan's stats say so), and the
     finished plan's carries are put on the arms' IK branches instead
     (:func:`bimanual.planners.motion.keep_branches`).
   - ``"paths"`` (the default): plans executable by construction. Each transition's motions are
     checked as it is built by :func:`bimanual.motion.plan_motions.motions_alone`
     (every arm's *stretch*, approach, carries and retreat between two free-space moves,
     resolved as one continuous joint path with free ends and the node checks of
     collisions and stability; cached, so a rebuilt transition costs lookups); a
     regrasp none of whose ``intermediate_attempts`` intermediates passes is excluded
     in the oracle (every move that needs it), any other rejected move between two
     candidates in every column pair where they meet (``_Layers.ban_move``). The
     finished plan then gets its joint paths (:func:`bimanual.motion.plan_motions.
     plan_motions`: one chain per arm, the free-space middles, both arms together, the
     holds re-certified at the chosen joints); a failure there is a rejection too and
     the search runs again. The plan's carries and reaches carry their joint paths
     (``Segment.path``), which the simulation follows. After ``motion_check_budget``
     rejections planning fails (NoPlanError with the last reason): there is no
     fallback to unchecked plans. Of the 15 generated tasks (seeds 0-4 of each kind),
     8 get a plan and all 8 succeed in simulation, the demo's included (README,
     "Executable plans"), where none of the 10 rollout-checked runs of RESULTS.md did:
     hence the default.
   - ``"none"``: configurations only.

The search
----------
Columns are the operations' stable candidates; moving from node u to node v costs
``REGRASP_WEIGHT * r(u, v) + m(u, v)``, the regrasp count and motion cost of
:mod:`bimanual.core.graph`, so the path has the fewest regrasps and, among those, the
least motion. Whether a regrasp can be done is decided by the *transition oracle*
(:class:`bimanual.core.intersections.HangTable`): per (holder arm, holder grasp), one
fixed set of force-balanced hanging poses (``table_seeds`` seeds drawn around
``table_yaws`` level reference poses at the centre of the candidates' pose grid), on which
it is evaluated once, lazily and batched, which grasps the other arm can let go of and
take while the holder holds alone. A transition u -> v where one arm keeps grasp g_h and
the other goes from g_b to g_a is feasible when some pose of that set supports
(g_h; g_b -> g_a); with both arms changing, when one of the two orders of two such
single regrasps is. Feasibility depends on the grasps only (the intermediate is not tied
to the source pose: the board is carried there and back), so one answer decides every
pair of nodes with those grasps, and a holder grasp that cannot hold alone, or a grasp it
cannot let go of, decides every regrasp that needs it at once.

The search is a dynamic program over the columns with exact pairwise costs (columns hold
a few hundred nodes, so each column pair is one dense cost matrix) in which undecided
transitions count as feasible (lazy evaluation of the edges, as in LazySP). After each
solve, the transitions of the path that the oracle has not decided yet are decided; the
program is solved again until its path uses only transitions known to be feasible (at
most ``max_replans`` repeats). It runs backwards (cost-to-go per node) and only the
columns touched by the new decisions, and the ones before them whose cost-to-go
changes, are solved again. Only transitions the oracle proved infeasible are ever
excluded, so the result has the fewest regrasps of all paths whose regrasps the oracle
accepts. Then each regrasp's intermediate is found with
:func:`~bimanual.core.intersections.find_intermediate` from the source pose, seeded with
the oracle's feasible poses (so it always succeeds) and resampled towards the source
(least displacement D). The IK of the oracle and of these searches takes the parked arm
(:data:`PARK`) as its tie-breaking reference for both arms, as the candidates' IK does.
A double regrasp first tries MTC (gated by
:func:`~bimanual.core.intersections.shared_hold_possible`), else two single
intermediates in a feasible order.

Why not the hub graph of :func:`bimanual.core.graph.shortest_path`: its hubs join every
node of a column to every node of the next, so a transition cannot be removed without
removing its nodes, and building it took about 0.6 s per search on the combined task (the
cost matrices here: about 0.2 s once, then a few to tens of ms per search). Removing nodes
instead of transitions also cut off paths that reach them from elsewhere (the combined
task of seed 2 had no plan that way), and tying intermediates to the source pose's
neighbourhood missed regrasps that a hang at another yaw allows.

Measured (``benchmarks/bench_planner.py``, default map cached, 2 cores shared with other
jobs, so ranges): the combined task, seeds 0-9, plans in 0.7-1.9 s (median 1.2 s) on a
lightly loaded machine and 1.8-3.6 s (median 2.3 s) on a busy one, with 2-4 regrasps and
0-9 repeated searches; candidates take 0.3-0.5 s of it (the stability screening of
:mod:`bimanual.core.candidates` saves about 1.5 s), the intermediates' resampling 0.2-0.4
s each. Drilling seeds 0-4 and cutting seeds 1-4: 1-4 s. The hardest task seen, cutting
seed 0 (23 cuts, 5 regrasps: two double regrasps and a single one), needs about 530
searches and about 1,200 oracle decisions, 15-25 s.

Online mode (``online=True``): operations revealed one at a time; at each, keep the
current configuration if it is stable, else move to the cheapest stable one (fewest
regrasps, then motion) whose transition the oracle accepts.

Planning time (``stats.planning_time_s``) is measured from the task to the plan, with the
performance map loaded from its cache (its load time is included; building it, if not
cached, is reported separately as ``stats.map_build_s``). Its parts: ``candidate_time_s``,
``search_time_s`` (cost matrices and dynamic programs), ``oracle_time_s`` (tables and
decisions), ``intermediate_time_s`` (the path's certificates, the intersection searches,
MTC and the segments). Other statistics: ``replans`` (searches repeated),
``oracle_tables``, ``regrasps_decided`` (single regrasps decided, one by one or all those
of an impossible holder or release at once), ``pruned`` (what the oracle ruled out, by
grasp ids: ``holders`` [arm, grasp] that cannot hold alone, ``releases`` [arm, grasp,
released grasp], ``regrasps`` [arm, grasp, released grasp, taken grasp]).
"""

from __future__ import annotations

import logging
import time
import zlib
from dataclasses import asdict, dataclass, field, replace

import numpy as np
from scipy.spatial.distance import cdist

from bimanual.core import kinematics
from bimanual.core.candidates import (
    CandidateParams,
    CandidateSet,
    Workcell,
    candidate_certificate,
    candidate_configuration,
    generate_candidates,
    grasp_of,
    refine_stability,
)
from bimanual.core.collision import WorkcellCollisionModel
from bimanual.core.graph import REGRASP_WEIGHT, ROTATION_WEIGHT
from bimanual.core.grasps import Grasp, GripperModel, edge_grasp
from bimanual.core.panda import Q_READY
from bimanual.core.plan import (
    ARMS,
    ArmGrasp,
    Certificate,
    Configuration,
    Plan,
    Segment,
)
from bimanual.core.stability import check_stability
from bimanual.core.tasks import Task
from bimanual.motion.plan_motions import MotionParams
from bimanual.planners import NoPlanError, PlannerError, raise_if_unresisted
from bimanual.planners.motion import MotionCheckParams, MotionInfeasible

_log = logging.getLogger(__name__)
"""The planner's stages (candidates, each search, intermediates, the motion check, the
joint paths) as INFO records; ``bimanual plan`` and ``simulate`` show them on stderr."""

REPORT_EVERY_S = 2.0
"""The searches whose path has infeasible transitions (often dozens in a second) are
reported at most this often [s]; the one whose path is built always is."""

PARK = Q_READY  # where a free arm waits [rad]
Q_REF = {"left": PARK, "right": PARK}  # the IK's tie-breaking reference of intermediates
# The initial hold, (edge, s [m], flip) per arm: the left arm at the middle of the short
# edge facing it, the right arm on the long edge nearest the robots, 0.12 m to its side.
# A hold by the two short edges would be a dead end: no one-arm intermediate exists from
# it (the lower hand would have to come up under the hanging board, and the arm reaching
# there hits the table), so no regrasp could start from it.
INITIAL_GRASPS = {"left": ("+x", 0.0, "a"), "right": ("+y", -0.12, "a")}


MOTION_CHECKS = ("paths", "rollout", "none")


@dataclass(frozen=True)
class PlannerParams:
    """Parameters of :func:`plan_task`.

    Attributes:
        candidates: candidate generation (:class:`bimanual.core.candidates.CandidateParams`).
        intersections: stable intersection search
            (:class:`bimanual.core.intersections.IntersectionParams`; None: defaults).
        map_params: the performance map's build parameters (None: the default map).
        mtc: use the Multi-Grasp Transition Check when both arms regrasp.
        max_replans: searches repeated after the oracle rejected transitions of a path.
        table_seeds: force-balanced poses per holder grasp of the transition oracle.
        table_yaws: level reference poses (evenly spaced yaws) they are drawn around.
        carry_speed_m_s, carry_rot_speed_rad_s: nominal board speeds of a carry.
        reach_speed_m_s: nominal TCP speed of a reach.
        min_motion_s: shortest motion [s].
        gripper_s: time to open or close the fingers [s].
        motion_check: how the plan's motions are made executable:
            ``"paths"``: every carry and reach gets a redundancy-resolved
            joint path (:func:`bimanual.motion.plan_motions.plan_motions`); each
            transition's motions are checked alone as it is built
            (:func:`~bimanual.motion.plan_motions.motions_alone`, cached, milliseconds)
            and the finished plan's chains once; a move they reject is excluded and the
            search runs again. No plan without joint paths is returned. The default.
            ``"rollout"``:
            each transition's motions played forward as the simulation makes them
            (:func:`bimanual.planners.motion.rollout`); the plan's joint positions are
            the ones the arms arrive with (seconds per transition). ``"none"``:
            configurations only (the simulation makes the motions). ``True`` and
            ``False`` read as ``"paths"`` and ``"none"``.
        motion: the rollout check's parameters.
        joint_paths: the joint paths' parameters (:class:`MotionParams`).
        intermediate_attempts: intermediates tried per regrasp when the motion check
            rejects them (each next one searched away from those rejected).
        motion_check_budget: rejected moves after which the motion check is given up
            (a count, not a time, so that a seed gives the same plan on any machine).
            ``"rollout"``: the search goes on without it (the moves it rejected stay
            excluded), the plan is not motion-checked and says so
            (``stats["motion_checked"]``, ``stats["motion_check_fallback"]``).
            ``"paths"``: planning fails (NoPlanError naming the last rejection).
        keep_branches: keep each arm on its IK branch through the plan's carries
            (:func:`bimanual.planners.motion.keep_branches`: a carry's goal joint
            positions become the goal pose's IK solution nearest to where the arm starts,
            where that is collision-free and stable).
    """

    candidates: CandidateParams = field(default_factory=CandidateParams)
    intersections: object | None = None
    map_params: object | None = None
    mtc: bool = True
    max_replans: int = 1000
    table_seeds: int = 384
    table_yaws: int = 8
    carry_speed_m_s: float = 0.1
    carry_rot_speed_rad_s: float = 0.4
    reach_speed_m_s: float = 0.15
    min_motion_s: float = 1.5
    gripper_s: float = 0.5
    motion_check: str = "paths"
    motion: MotionCheckParams = field(default_factory=MotionCheckParams)
    joint_paths: MotionParams = field(default_factory=MotionParams)
    intermediate_attempts: int = 4
    motion_check_budget: int = 24
    keep_branches: bool = True

    def __post_init__(self):
        check = self.motion_check
        if check is True or check is False or check is None:
            object.__setattr__(self, "motion_check", "paths" if check else "none")
        elif check not in MOTION_CHECKS:
            raise PlannerError(
                f"PlannerParams: motion_check must be one of {', '.join(MOTION_CHECKS)}, "
                f"not {check!r}"
            )
        if self.max_replans < 0 or self.table_seeds < 1 or self.table_yaws < 1:
            raise PlannerError(
                "PlannerParams: max_replans must be >= 0, table_seeds and table_yaws >= 1"
            )
        if self.intermediate_attempts < 1:
            raise PlannerError("PlannerParams: intermediate_attempts must be >= 1")
        if self.motion_check_budget < 0:
            raise PlannerError("PlannerParams: motion_check_budget must be >= 0")

    def to_json(self) -> dict:
        d = asdict(self)
        d["intersections"] = None if self.intersections is None else asdict(self.intersections)
        d["map_params"] = None if self.map_params is None else asdict(self.map_params)
        return d


# Set-up ----------------------------------------------------------------------------------


def make_workcell(task: Task, scenario=None) -> tuple[Workcell, object]:
    """The workcell of ``scenario`` (default: the shipped one) with the task's board."""
    from bimanual.scenario import load_scenario

    scenario = load_scenario() if scenario is None else scenario
    board = scenario.board
    if not np.allclose(board.size_m, task.board.size_m) or board.mass_kg != task.board.mass_kg:
        scenario = replace(
            scenario,
            board=replace(board, size_m=list(map(float, task.board.size_m)),
                          mass_kg=float(task.board.mass_kg)),
        )  # fmt: skip
    collision = WorkcellCollisionModel.from_scenario(scenario)
    return Workcell(collision=collision, board=task.board, gripper=GripperModel()), scenario


def initial_configuration(task: Task, scenario, workcell: Workcell) -> Configuration:
    """The board at the scenario's pose held by the default mid-edge grasps (module doc)."""
    X_WB = scenario.board.X_WB.GetDeterministicValue().GetAsMatrix4()
    size = task.board.size_m
    grasps = {arm: edge_grasp(size, *INITIAL_GRASPS[arm]) for arm in ARMS}
    q = {}
    for arm in ARMS:
        X = np.linalg.inv(workcell.X_WBase[arm]) @ X_WB @ grasps[arm].X_BG
        qa, ok = kinematics.best_ik(X, kinematics.sample_q7(32), PARK)
        if not ok:
            raise PlannerError(f"the {arm} arm cannot reach its initial grasp {grasps[arm].id}")
        q[arm] = qa
    config = Configuration(
        X_WB=X_WB, grasp={a: ArmGrasp(grasps[a].id, grasps[a].X_BG) for a in ARMS}, q=q
    )
    config.stability = [certify(config, workcell)]
    return config


# Certificates ----------------------------------------------------------------------------


def certify(config: Configuration, workcell: Workcell, operation=None) -> Certificate:
    """The stability certificate of a held configuration (gravity alone, or with the
    operation's wrench)."""
    arms = config.holding()
    if not arms:
        raise PlannerError("a configuration must hold the board with at least one arm")
    res = check_stability(
        config.X_WB,
        [config.grasp[a].X_BG for a in arms],
        [config.q[a] for a in arms],
        [workcell.X_WBase[a] for a in arms],
        workcell.board.mass_kg,
        None if operation is None else operation.wrench_B(),
        gripper=workcell.gripper,
        tau_max=workcell.tau_max,
        finger_opening=float(workcell.board.size_m[2]),
    )
    w_G = {a: None for a in ARMS}
    tau = {a: None for a in ARMS}
    for k, a in enumerate(arms):
        w_G[a] = res.w_G[k]
        tau[a] = res.tau[k]
    return Certificate(None if operation is None else operation.id, float(res.u), w_G, tau)


# The transition oracle -------------------------------------------------------------------

_UNKNOWN, _FEASIBLE, _INFEASIBLE = 0, 1, 2  # statuses of a transition


class _Oracle:
    """The intersection searches of one planning run: the transition oracle's tables (one
    :class:`~bimanual.core.intersections.HangTable` per holder arm and grasp, built on
    first use), its memoised answers, and the intermediates, cached by their inputs.
    Each table and search draws from its own generator, seeded by the run's seed and its
    inputs, so a result does not depend on the order of the queries."""

    def __init__(self, ctx, params, seed: int, grasps: list[Grasp], refs: np.ndarray,
                 table_seeds: int):  # fmt: skip
        self.ctx, self.params, self.seed = ctx, params, int(seed)
        self.grasps = grasps
        self.refs = refs
        self.table_seeds = int(table_seeds)
        self.tables: dict[tuple[str, int], object] = {}
        self.cache: dict[str, object] = {}
        self.time_s = 0.0
        # status[arm, g_h + 1, g_b + 1, g_a + 1] of single regrasps (index 0: no grasp);
        # a holder without a grasp holds nothing.
        B = len(grasps) + 1
        self.status = np.full((2, B, B, B), _UNKNOWN, dtype=np.int8)
        self.status[:, 0] = _INFEASIBLE
        # Decisions so far, (arm index, holder grasp + 1, released grasp + 1 or None for
        # all): what the search must update.
        self.changes: list[tuple[int, int, int | None]] = []
        self.dead_holders: list[tuple[str, int]] = []
        self.dead_releases: list[tuple[str, int, int]] = []
        self.dead_takes: list[tuple[str, int, int, int]] = []

    def _rng(self, key: str) -> np.random.Generator:
        return np.random.default_rng([self.seed, zlib.crc32(key.encode())])

    def grasp(self, index: int) -> Grasp | None:
        return None if index < 0 else self.grasps[index]

    def table(self, holder: str, index: int):
        from bimanual.core.intersections import HangTable, hang_seeds

        key = (holder, int(index))
        if key not in self.tables:
            g = self.grasps[index]
            X = hang_seeds(self.ctx, g, self.refs, self.table_seeds, self.params,
                           self._rng(f"table:{holder}|{g.id}"))  # fmt: skip
            self.tables[key] = HangTable(self.ctx, holder, g, X, Q_REF, self.params)
        return self.tables[key]

    def single_ok(self, holder: str, g_h: int, g_b: int, g_a: int) -> bool:
        """Whether ``holder`` keeping grasp g_h can hold alone while the other arm goes
        from g_b to g_a (grasp indices, -1: none). A holder that cannot hold alone at
        any pose, or a grasp that cannot be let go of, settles every regrasp that needs
        it at once."""
        a = ARMS.index(holder)
        st = self.status[a, g_h + 1, g_b + 1, g_a + 1]
        if st != _UNKNOWN:
            return st == _FEASIBLE
        t = time.perf_counter()
        table = self.table(holder, g_h)
        if not table.holds.any():
            self.status[a, g_h + 1] = _INFEASIBLE
            self.dead_holders.append((holder, int(g_h)))
            self.changes.append((a, g_h + 1, None))
        elif not table.release(self.grasp(g_b), PARK).any():
            self.status[a, g_h + 1, g_b + 1] = _INFEASIBLE
            self.dead_releases.append((holder, int(g_h), int(g_b)))
            self.changes.append((a, g_h + 1, g_b + 1))
        elif g_b < 0 and g_a < 0:
            self.status[a, g_h + 1, 0, 0] = _INFEASIBLE  # no regrasp at all
        else:
            ok = table.feasible(self.grasp(g_b), self.grasp(g_a), PARK)
            self.status[a, g_h + 1, g_b + 1, g_a + 1] = _FEASIBLE if ok else _INFEASIBLE
            self.changes.append((a, g_h + 1, g_b + 1))
            if not ok:
                self.dead_takes.append((holder, int(g_h), int(g_b), int(g_a)))
        self.time_s += time.perf_counter() - t
        return self.status[a, g_h + 1, g_b + 1, g_a + 1] == _FEASIBLE

    def checked(self) -> int:
        """Single regrasps (holder arm and grasp, released grasp, taken grasp) decided so
        far, one by one or all at once by a holder or a release that is impossible."""
        return int(np.count_nonzero(self.status[:, 1:]))

    def double_order(self, gl: int, gr: int, gl2: int, gr2: int) -> str | None:
        """The arm that can regrasp first when (gl, gr) -> (gl2, gr2) by two single
        regrasps ("right" preferred), or None."""
        if self.single_ok("left", gl, gr, gr2) and self.single_ok("right", gr2, gl, gl2):
            return "right"
        if self.single_ok("right", gr, gl, gl2) and self.single_ok("left", gl2, gr, gr2):
            return "left"
        return None

    @staticmethod
    def _key(kind, X_WB, *grasps) -> str:
        ids = ",".join("-" if g is None else g.id for g in grasps)
        return f"{kind}|{np.round(X_WB, 9).tobytes().hex()}|{ids}"

    def single(self, X_WB, holder, g_holder: Grasp, before, after, q, exclude=()):
        """The intermediate of one regrasp from the board pose X_WB (None if none), away
        from the board poses ``exclude`` (intermediates rejected before)."""
        from bimanual.core.intersections import find_intermediate

        key = self._key(f"single:{holder}", X_WB, g_holder, before, after)
        if len(exclude):
            key += "|" + np.round(np.asarray(exclude), 9).tobytes().hex()
        if key not in self.cache:
            index = {g.id: i for i, g in enumerate(self.grasps)}
            table = self.table(holder, index[g_holder.id])
            seeds = table.seeds(before, after, PARK)
            self.cache[key] = find_intermediate(
                self.ctx, X_WB, holder, g_holder, before, after, q, self.params,
                self._rng(key), seeds=seeds, q_ref=Q_REF, exclude=exclude,
            )  # fmt: skip
        return self.cache[key]

    def shared(self, X_WB, before, after, q):
        from bimanual.core.intersections import find_shared_intermediate

        key = self._key("shared", X_WB, *before, *after)
        if key not in self.cache:
            self.cache[key] = find_shared_intermediate(self.ctx, X_WB, before, after, q,
                                                       self.params, self._rng(key))  # fmt: skip
        return self.cache[key]


# The search ------------------------------------------------------------------------------


class _Unreachable(Exception):
    def __init__(self, column: int):
        self.column = column


def _motion_matrix(arrays, u: np.ndarray, v: np.ndarray, rho: float) -> np.ndarray:
    """m(u, v) of :func:`bimanual.core.graph.motion_cost` for all pairs of node lists u
    and v: (len(u), len(v)) [m]; ``arrays`` from :func:`_motion_arrays`."""
    p, R, tcp, holds = arrays
    cos = 0.5 * (np.einsum("pk,qk->pq", R[u], R[v]) - 1.0)
    m = cdist(p[u], p[v]) + rho * np.arccos(np.clip(cos, -1.0, 1.0))
    for a in range(2):
        both = holds[a][u][:, None] & holds[a][v][None, :]
        m += np.where(both, cdist(tcp[a][u], tcp[a][v]), 0.0)
    return m


def _motion_arrays(cs: CandidateSet):
    """Board positions (N, 3), rotations (N, 9), TCP positions and whether each arm holds."""
    tcp = [np.nan_to_num(cs.tcp_positions(a)) for a in ARMS]
    return (
        cs.X_WB[:, :3, 3],
        cs.X_WB[:, :3, :3].reshape(-1, 9),
        tcp,
        (cs.g_left >= 0, cs.g_right >= 0),
    )


def _and3(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Three-valued AND of statuses (unknown, feasible, infeasible)."""
    out = np.where((x == _FEASIBLE) & (y == _FEASIBLE), _FEASIBLE, _UNKNOWN)
    return np.where((x == _INFEASIBLE) | (y == _INFEASIBLE), _INFEASIBLE, out).astype(np.int8)


class _Layers:
    """The columns, their pairwise transition costs and the transitions' feasibility.

    A transition's feasibility depends on the grasps only, so it is kept per pair of
    grasp pairs (the source's, the target's; an *entry*) and spread to the nodes by index
    arrays: per column, the grasps before (gl, gr) and after (gl2, gr2) of every entry
    and its regrasp count r. With one arm keeping its grasp, it is the oracle's single
    regrasp; with both changing, one of the two orders of two single regrasps (right
    first: left holds gl while right goes gr -> gr2, then right holds gr2 while left
    goes gl -> gl2; left first likewise).

    Costs: ``REGRASP_WEIGHT r + m``, inf for a transition the oracle ruled out; an
    undecided one counts as feasible.

    The dynamic program runs backwards (cost-to-go per node), so that when the oracle
    decides transitions of some columns, only those columns and the ones before them
    are solved again. A decision (holder arm, holder grasp, released grasp) touches the
    entries that use it, found by sorted keys per role."""

    # Roles of a single regrasp in an entry: (holder arm, holder grasp, released grasp),
    # as rows of G: left keeps gl (releases gr); right keeps gr (releases gl); right
    # holds its new gr2 (releases gl); left holds its new gl2 (releases gr).
    _ROLES = ((0, 0, 1), (1, 1, 0), (1, 3, 0), (0, 2, 1))

    def __init__(self, cs: CandidateSet, stable: np.ndarray, initial: int = 0,
                 rho: float = ROTATION_WEIGHT):  # fmt: skip
        self.cols = [np.flatnonzero(row) for row in stable]
        self.initial = int(initial)
        M = len(self.cols)
        B = self.B = len(cs.grasps) + 1
        pair = (cs.g_left + 1) * B + (cs.g_right + 1)
        upairs, pid = np.unique(pair, return_inverse=True)
        gl, gr = upairs // B, upairs % B  # grasp index + 1
        self.iu, self.iv, self.C, self.G, self.r, self.shape = [], [], [], [], [], []
        self.rows_of, self.roles = [], []
        arrays = _motion_arrays(cs)
        for h, col in enumerate(self.cols):
            prev = np.array([self.initial]) if h == 0 else self.cols[h - 1]
            pu, iu = np.unique(pid[prev], return_inverse=True)
            pv, iv = np.unique(pid[col], return_inverse=True)
            grid = np.broadcast_arrays(gl[pu][:, None], gr[pu][:, None], gl[pv][None], gr[pv][None])
            G = np.stack(grid).reshape(4, -1).astype(np.int64)  # gl, gr, gl2, gr2 (+1)
            r = (G[0] != G[2]).astype(np.int8) + (G[1] != G[3]).astype(np.int8)
            self.C.append(REGRASP_WEIGHT * r.reshape(len(pu), len(pv))[iu][:, iv]
                          + _motion_matrix(arrays, prev, col, rho))  # fmt: skip
            self.iu.append(iu)
            self.iv.append(iv)
            self.G.append(G)
            self.r.append(r)
            self.shape.append((len(pu), len(pv)))
            self.rows_of.append([np.flatnonzero(iu == k) for k in range(len(pu))])
            roles = []
            for arm, gh, gb in self._ROLES:
                use = r > 0 if gh < 2 else r == 2
                e = np.flatnonzero(use)
                key = G[gh][e] * B + G[gb][e]
                order = np.argsort(key, kind="stable")
                roles.append((arm, key[order], e[order]))
            self.roles.append(roles)
        self._st: list[np.ndarray | None] = [None] * M
        self._cost: list[np.ndarray | None] = [None] * M
        self._ctg: list[np.ndarray | None] = [None] * M  # cost-to-go of column h's rows
        self._arg: list[np.ndarray | None] = [None] * M
        self._seen = 0  # oracle decisions already applied
        self.solves = 0
        self._banned: dict[int, set[tuple[int, int]]] = {}
        self._pending: set[int] = set()  # columns with new bans

    def _status(self, h: int, S: np.ndarray, e) -> np.ndarray:
        """Statuses of column h's entries e (feasible for no regrasp)."""
        gl, gr, gl2, gr2 = (g[e] for g in self.G[h])
        r = self.r[h][e]
        left = S[0, gl, gr, gr2]  # the left arm keeps gl (when gl == gl2)
        right = S[1, gr, gl, gl2]
        first_r = _and3(left, S[1, gr2, gl, gl2])
        first_l = _and3(right, S[0, gl2, gr, gr2])
        double = np.where((first_r == _FEASIBLE) | (first_l == _FEASIBLE), _FEASIBLE, _UNKNOWN)
        double = np.where((first_r == _INFEASIBLE) & (first_l == _INFEASIBLE), _INFEASIBLE,
                          double)  # fmt: skip
        single = np.where(gl == gl2, left, right)
        return np.where(r == 0, _FEASIBLE, np.where(r == 2, double, single)).astype(np.int8)

    @staticmethod
    def _penalty(st: np.ndarray) -> np.ndarray:
        return np.where(st == _INFEASIBLE, np.inf, 0.0)

    def _update(self, oracle: _Oracle) -> set[int]:
        """Applies the oracle's new decisions to the columns' costs; returns the columns
        whose costs changed."""
        changes = oracle.changes[self._seen :]
        self._seen = len(oracle.changes)
        S, B, changed = oracle.status, self.B, set()
        for h in range(len(self.cols)):
            if self._st[h] is None:
                self._st[h] = self._status(h, S, np.arange(self.G[h].shape[1]))
                pen = self._penalty(self._st[h]).reshape(self.shape[h])
                self._cost[h] = self.C[h] + pen[self.iu[h]][:, self.iv[h]]
                changed.add(h)
                continue
            hit = []
            for arm, keys, e in self.roles[h]:
                for a, g, b in changes:
                    if a != arm:
                        continue
                    lo, hi = (g * B + b, g * B + b + 1) if b is not None else (g * B, g * B + B)
                    i0, i1 = np.searchsorted(keys, (lo, hi))
                    if i1 > i0:
                        hit.append(e[i0:i1])
            if not hit:
                continue
            e = np.unique(np.concatenate(hit))
            st = self._status(h, S, e)
            moved = st != self._st[h][e]
            if not (moved & (st == _INFEASIBLE)).any():
                self._st[h][e] = st
                continue
            self._st[h][e] = st
            # Recompute the node rows of the source pairs whose entries changed.
            pen = self._penalty(self._st[h]).reshape(self.shape[h])
            rows = np.concatenate(
                [self.rows_of[h][k] for k in np.unique(e[moved] // self.shape[h][1])]
            )
            self._cost[h][rows] = self.C[h][rows] + pen[self.iu[h][rows]][:, self.iv[h]]
            changed.add(h)
        changed |= self._pending
        self._pending = set()
        for h in changed:
            self._apply_bans(h)
        return changed

    def ban(self, h: int, i: int, j: int) -> None:
        """Excludes the move from row i of column h's predecessor to node j of column h
        (a move the motion check ruled out), whatever the oracle says of its grasps."""
        self._banned.setdefault(h, set()).add((int(i), int(j)))
        self._pending.add(h)

    def ban_move(self, u: int, v: int) -> None:
        """Excludes the move from candidate u to candidate v (node ids, the initial
        configuration's included) in every column pair where both appear: a motion that
        cannot be made between two configurations cannot be made at another operation."""
        for h, col in enumerate(self.cols):
            prev = np.array([self.initial]) if h == 0 else self.cols[h - 1]
            for i in np.flatnonzero(prev == u):
                for j in np.flatnonzero(col == v):
                    self.ban(h, int(i), int(j))

    def _apply_bans(self, h: int) -> None:
        for i, j in self._banned.get(h, ()):
            self._cost[h][i, j] = np.inf

    def cost(self, h: int, oracle: _Oracle) -> np.ndarray:
        """Column h's node-level costs (class docstring)."""
        self._update(oracle)
        return self._cost[h]

    def _resolve_entry(self, h: int, k: int, oracle: _Oracle) -> bool:
        gl, gr, gl2, gr2 = (int(g[k]) - 1 for g in self.G[h])
        if gl == gl2 and gr == gr2:
            return True
        if gl == gl2:
            return oracle.single_ok("left", gl, gr, gr2)
        if gr == gr2:
            return oracle.single_ok("right", gr, gl, gl2)
        return oracle.double_order(gl, gr, gl2, gr2) is not None

    def entry(self, h: int, i: int, j: int) -> int:
        """The entry of the move from row i of column h's predecessor to node j."""
        return int(self.iu[h][i] * self.shape[h][1] + self.iv[h][j])

    def resolve(self, h: int, i: int, j: int, oracle: _Oracle) -> bool:
        """Decides the move from row i of column h's predecessor to node j of column h
        with the oracle."""
        return self._resolve_entry(h, self.entry(h, i, j), oracle)

    def solve(self, oracle: _Oracle) -> list[int]:
        """The cheapest path (dynamic program): per column, the position of its node."""
        self.solves += 1
        M = len(self.cols)
        changed = self._update(oracle)
        later = False  # whether the cost-to-go of the next column changed
        for h in range(max(changed, default=-1), -1, -1):
            if h not in changed and not later:
                continue
            nxt = self._ctg[h + 1] if h + 1 < M else np.zeros(len(self.cols[h]))
            tot = self._cost[h] + nxt[None, :]
            arg = np.argmin(tot, axis=1)
            ctg = tot[np.arange(tot.shape[0]), arg]
            later = self._ctg[h] is None or not np.array_equal(ctg, self._ctg[h])
            self._arg[h], self._ctg[h] = arg, ctg
        if not np.isfinite(self._ctg[0][0]):
            raise _Unreachable(self._unreachable())
        i, pos = 0, []
        for h in range(M):
            i = int(self._arg[h][i])
            pos.append(i)
        return pos

    def _unreachable(self) -> int:
        """The first column that no path from the initial configuration reaches."""
        reach = np.ones(1, dtype=bool)
        for h in range(len(self.cols)):
            reach = np.isfinite(self._cost[h][reach]).any(axis=0)
            if not reach.any():
                return h
        return len(self.cols) - 1

    def greedy(self, oracle: _Oracle) -> list[int]:
        """Online mode: per column, stay if stable, else the cheapest move (fewest
        regrasps, then motion) the oracle accepts."""
        self.solves += 1
        i, pos = 0, []
        for h in range(len(self.cols)):
            self._update(oracle)
            cost = self.C[h][i] + np.where(np.isinf(self._cost[h][i]), np.inf, 0.0)
            chosen = None
            for j in np.argsort(cost, kind="stable"):
                if not np.isfinite(cost[j]):
                    break
                if self.resolve(h, i, int(j), oracle):
                    chosen = int(j)
                    break
            if chosen is None:
                raise _Unreachable(h)
            i = chosen
            pos.append(i)
        return pos

    def nodes(self, pos: list[int]) -> list[int]:
        return [int(col[p]) for col, p in zip(self.cols, pos, strict=True)]

    def regrasps(self, pos: list[int]) -> int:
        r, i = 0, 0
        for h, j in enumerate(pos):
            r += int(self.r[h][self.entry(h, i, j)])
            i = j
        return r


# Transitions -----------------------------------------------------------------------------


class _Builder:
    """Appends segments, keeping the current configuration."""

    def __init__(self, start: Configuration, workcell: Workcell, params: PlannerParams):
        self.current = start
        self.workcell = workcell
        self.params = params
        self.segments: list[Segment] = []
        self.column = 0  # the column whose transition is being built
        self.origin: list[int] = []  # per segment, that column

    def _tcp(self, arm: str, q: np.ndarray) -> np.ndarray:
        return (self.workcell.X_WBase[arm] @ kinematics.forward_kinematics(q))[:3, 3]

    def add(self, kind: str, config: Configuration, *, operations=(), duration=None,
            intermediate=False, certificates=None) -> None:  # fmt: skip
        p = self.params
        prev = self.current
        if duration is None:
            if kind == "carry":
                dp = np.linalg.norm(config.X_WB[:3, 3] - prev.X_WB[:3, 3])
                R = prev.X_WB[:3, :3].T @ config.X_WB[:3, :3]
                angle = np.arccos(np.clip(0.5 * (np.trace(R) - 1.0), -1.0, 1.0))
                duration = max(p.min_motion_s, dp / p.carry_speed_m_s,
                               angle / p.carry_rot_speed_rad_s)  # fmt: skip
            elif kind == "reach":
                d = max(np.linalg.norm(self._tcp(a, config.q[a]) - self._tcp(a, prev.q[a]))
                        for a in ARMS)  # fmt: skip
                duration = max(p.min_motion_s, d / p.reach_speed_m_s)
            else:
                duration = p.gripper_s
        stability = certificates if certificates is not None else [certify(config, self.workcell)]
        seg = Segment(
            X_WB=config.X_WB.copy(),
            grasp=dict(config.grasp),
            q={a: np.asarray(config.q[a], float).copy() for a in ARMS},
            stability=stability,
            kind=kind,
            operations=list(operations),
            duration_s=float(duration),
            intermediate=intermediate,
        )
        self.segments.append(seg)
        self.origin.append(self.column)
        self.current = seg

    def move_to(self, config: Configuration, intermediate: bool = False) -> None:
        """Carry the board to ``config`` (same grasps) if it differs from the current one;
        free arms park first."""
        cur = self.current
        same_pose = np.allclose(cur.X_WB, config.X_WB, atol=1e-9)
        same_q = all(np.allclose(cur.q[a], config.q[a], atol=1e-9) for a in ARMS)
        if same_pose and same_q:
            return
        # Free arms go to their place in the target first (the board does not move).
        free = [a for a in ARMS if config.grasp[a] is None]
        if any(not np.allclose(cur.q[a], config.q[a], atol=1e-9) for a in free):
            q = dict(cur.q)
            for a in free:
                q[a] = config.q[a]
            self.add("reach", Configuration(cur.X_WB, dict(cur.grasp), q),
                     intermediate=bool(getattr(cur, "intermediate", False)))  # fmt: skip
        self.add("carry", config, intermediate=intermediate)

    def release(self, arm: str, intermediate: bool) -> None:
        cur = self.current
        grasp = dict(cur.grasp)
        grasp[arm] = None
        self.add("release", Configuration(cur.X_WB, grasp, dict(cur.q)),
                 intermediate=intermediate)  # fmt: skip

    def reach_and_grasp(self, arm: str, grasp: ArmGrasp | None, q_arm, intermediate) -> None:
        cur = self.current
        q = dict(cur.q)
        q[arm] = np.asarray(q_arm, float)
        if not np.allclose(cur.q[arm], q[arm], atol=1e-9):
            self.add("reach", Configuration(cur.X_WB, dict(cur.grasp), q),
                     intermediate=intermediate)  # fmt: skip
        if grasp is not None:
            g = dict(cur.grasp)
            g[arm] = grasp
            self.add("grasp", Configuration(cur.X_WB, g, q), intermediate=intermediate)


def _arm_grasp(g: Grasp | None) -> ArmGrasp | None:
    return None if g is None else ArmGrasp(g.id, g.X_BG)


def _other(arm: str) -> str:
    return "right" if arm == "left" else "left"


class TransitionFailed(Exception):
    pass


def _single_step(builder, oracle: _Oracle, holder, g_holder, before, after, check=None,
                 attempts: int = 1, then: Configuration | None = None) -> None:  # fmt: skip
    """One arm changes its grasp from ``before`` to ``after`` while ``holder`` holds alone
    at an intermediate (appends carry, release, reach, grasp; then the carry on to
    ``then``, if given). With a motion ``check`` (``check(builder, first)``, raising
    MotionInfeasible), an intermediate whose motions it rejects is dropped and the search
    repeated away from it, up to ``attempts`` intermediates; the last rejection is
    raised. The carry on to ``then`` is checked with each intermediate, so that one from
    which that carry fails is replaced like any other (measured: a carry out of an
    intermediate that the left arm cannot follow was rejected with nine targets in
    turn); the rejection names the regrasp (``intermediate``) only if every attempt
    failed before that carry, else the move to ``then``."""
    other = _other(holder)
    cur = builder.current
    mark = len(builder.segments)
    rejected: list[np.ndarray] = []
    last: MotionInfeasible | None = None
    before_then = True  # every rejection was of the regrasp's own motions
    for _ in range(max(1, attempts)):
        inter = oracle.single(cur.X_WB, holder, g_holder, before, after, dict(cur.q),
                              exclude=rejected)  # fmt: skip
        if inter is None:
            if last is not None:
                raise last
            raise TransitionFailed(f"no one-arm hold of the {holder} arm with {g_holder.id}")
        configs = inter.configurations
        builder.move_to(_from_hold(configs[0]), intermediate=True)
        if before is not None:
            builder.release(other, intermediate=True)
        q_other = configs[-1].q[other] if after is not None else PARK
        builder.reach_and_grasp(other, _arm_grasp(after), q_other, intermediate=True)
        own = len(builder.segments)
        if then is not None:
            builder.move_to(then)
        if check is None:
            return
        try:
            check(builder, mark)
            return
        except MotionInfeasible as e:
            last = e
            before_then &= e.segment < own
            del builder.segments[mark:]
            del builder.origin[mark:]
            builder.current = cur
            rejected.append(np.asarray(inter.X_WB, dtype=float))
    # Every intermediate tried fails: the regrasp itself does, unless a carry on did.
    last.intermediate = before_then
    raise last


def _from_hold(hc) -> Configuration:
    grasp = {a: _arm_grasp(hc.grasp[a]) for a in ARMS}
    return Configuration(np.asarray(hc.X_WB, float), grasp, {a: hc.q[a] for a in ARMS})


def _transition(builder, oracle: _Oracle, target: Configuration, index: dict[str, int],
                params: PlannerParams, check=None) -> None:  # fmt: skip
    """Appends the segments from the current configuration to ``target`` (module doc);
    ``check``: the motion check of :func:`_single_step`."""
    attempts = params.intermediate_attempts
    # With the joint paths, the carry on to the target is checked with each intermediate
    # (:func:`_single_step`); the rollout plays it from the joints the arms arrive with.
    then = target if params.motion_check == "paths" else None
    cur = builder.current

    def gi(config, arm) -> int:
        g = config.grasp[arm]
        return -1 if g is None else index[g.id]

    before = {a: gi(cur, a) for a in ARMS}
    after = {a: gi(target, a) for a in ARMS}
    changed = [a for a in ARMS if before[a] != after[a]]
    if len(changed) == 1:
        arm = changed[0]
        holder = _other(arm)
        if before[holder] < 0:
            raise TransitionFailed("the arm that keeps its grasp does not hold the board")
        _single_step(builder, oracle, holder, oracle.grasp(before[holder]),
                     oracle.grasp(before[arm]), oracle.grasp(after[arm]), check,
                     attempts, then=then)  # fmt: skip
    elif len(changed) == 2:
        b = tuple(oracle.grasp(before[a]) for a in ARMS)
        t = tuple(oracle.grasp(after[a]) for a in ARMS)
        if params.mtc and all(g is not None for g in b + t):
            shared = oracle.shared(cur.X_WB, b, t, dict(cur.q))
            if shared is not None:
                _apply_shared(builder, shared)
                builder.move_to(target)
                return
        first = oracle.double_order(before["left"], before["right"], after["left"],
                                    after["right"])  # fmt: skip
        if first is None:
            raise TransitionFailed("no order of the two regrasps has one-arm holds")
        holder = _other(first)
        _single_step(builder, oracle, holder, oracle.grasp(before[holder]),
                     oracle.grasp(before[first]), oracle.grasp(after[first]), check,
                     attempts)  # fmt: skip
        _single_step(builder, oracle, first, oracle.grasp(after[first]),
                     oracle.grasp(before[holder]), oracle.grasp(after[holder]), check,
                     attempts, then=then)  # fmt: skip
    builder.move_to(target)  # (a no-op after a carry on to it)


def _apply_shared(builder, shared) -> None:
    """Segments through one shared intermediate pose (MTC): the configurations of
    ``shared.configurations`` in order (two-arm, one-arm, two-arm, one-arm, two-arm)."""
    configs = [_from_hold(c) for c in shared.configurations]
    builder.move_to(configs[0], intermediate=True)
    for prev, nxt in zip(configs[:-1], configs[1:], strict=True):
        for a in ARMS:
            if prev.grasp[a] is not None and nxt.grasp[a] is None:
                builder.release(a, intermediate=True)
            elif prev.grasp[a] is None and nxt.grasp[a] is not None:
                builder.reach_and_grasp(a, nxt.grasp[a], nxt.q[a], intermediate=True)
        # The holding arm's joints are the same in both (same pose, same grasp).


def _reference_poses(params: PlannerParams) -> np.ndarray:
    """The oracle's level reference poses: the centre of the candidates' pose grid, at
    ``table_yaws`` evenly spaced yaws."""
    from bimanual.core.intersections import reference_poses

    c = params.candidates
    centre = [float(np.mean(c.board_x_m)), float(np.mean(c.board_y_m)),
              float(np.mean(c.board_z_m))]  # fmt: skip
    return reference_poses(centre, 2.0 * np.pi * np.arange(params.table_yaws) / params.table_yaws)


# The planner ---------------------------------------------------------------------------


def plan_task(
    task: Task,
    scenario=None,
    *,
    seed: int = 0,
    online: bool = False,
    params: PlannerParams | None = None,
    performance_map=None,
    name: str = "ours",
) -> Plan:
    """Plans ``task`` (see the module docstring).

    With the motion check, a search that its rejections leave without any path (or
    without one within ``max_replans`` searches) is not the end: the task is planned again
    without the check, and the plan says so (``stats["motion_checked"]`` false, the
    reason in ``stats["motion_check_fallback"]``, the first attempt's rejections in
    ``stats["motion_rejections"]`` and its time in ``stats["planning_time_s"]``).

    Args:
        task: the operations.
        scenario: the workcell (default: the shipped scenario ``Default``).
        seed: seed of every random choice (intersection sampling).
        online: operations revealed one at a time (greedy expansion of the graph).
        params: :class:`PlannerParams`.
        performance_map: a map to use instead of loading ``params.map_params``'s.
        name: the planner's name recorded in the plan.

    Raises:
        NoPlanError: an operation that no candidate resists (names it and the best
            utilisation), or one that no transition the oracle accepts reaches.
    """
    params = PlannerParams() if params is None else params
    kwargs = dict(seed=seed, online=online, performance_map=performance_map, name=name)
    if params.motion_check != "rollout":
        return _plan_task(task, scenario, params=params, **kwargs)
    t0 = time.perf_counter()
    try:
        return _plan_task(task, scenario, params=params, **kwargs)
    except NoPlanError as e:
        if e.motion_rejections is None:  # not the motion check's doing
            raise
        failure = e
    first_s = time.perf_counter() - t0
    _log.info("no plan with the motion check's rejections excluded; planning again without it")
    plan = _plan_task(task, scenario, params=replace(params, motion_check="none"), **kwargs)
    plan.stats["planning_time_s"] += first_s
    plan.stats["motion_rejections"] = failure.motion_rejections
    plan.stats["motion_check_fallback"] = (
        f"with the motion check's {len(failure.motion_rejections)} rejected moves excluded, "
        f"no plan was found ({failure}); planned again without the check: the plan is not "
        "motion-checked"
    )
    plan.planner["params"] = params.to_json()
    return plan


def _plan_task(
    task: Task,
    scenario=None,
    *,
    seed: int = 0,
    online: bool = False,
    params: PlannerParams,
    performance_map=None,
    name: str = "ours",
) -> Plan:
    """:func:`plan_task` without the fallback; a NoPlanError that the motion check's
    rejections caused carries them in ``motion_rejections``."""
    from bimanual.core.intersections import HoldContext, IntersectionParams
    from bimanual.core.performance_map import load_or_build_map, map_cache_path

    params = PlannerParams() if params is None else params
    if len(task) == 0:
        raise PlannerError("the task has no operations")
    iparams = params.intersections or IntersectionParams()
    params = replace(params, intersections=iparams)
    map_build_s = 0.0
    if performance_map is None and params.candidates.ranking == "map":
        cached = map_cache_path(params.map_params).exists()
        t = time.perf_counter()
        performance_map = load_or_build_map(params.map_params)
        if not cached:
            map_build_s = time.perf_counter() - t
    t0 = time.perf_counter()
    _log.info("candidates: stable configurations for %d operations", len(task))
    workcell, scenario = make_workcell(task, scenario)
    initial = initial_configuration(task, scenario, workcell)
    ops = list(task.operations)
    cand_rng = np.random.default_rng([seed, 1])
    cs = generate_candidates(
        workcell,
        ops,
        (initial.X_WB, grasp_of(initial.grasp["left"]), grasp_of(initial.grasp["right"]),
         initial.q["left"], initial.q["right"]),
        params.candidates,
        performance_map,
        cand_rng,
    )  # fmt: skip
    raise_if_unresisted(cs, ops)
    t_cand = time.perf_counter() - t0
    stable = cs.stable.sum(axis=1)
    _log.info("candidates: %d configurations, %d to %d stable per operation (%.1f s)",
              len(cs), stable.min(), stable.max(), t_cand)  # fmt: skip
    ctx = HoldContext.from_scenario(scenario, task.board, collision=workcell.collision)
    oracle = _Oracle(ctx, iparams, seed, cs.grasps, _reference_poses(params), params.table_seeds)
    index = {g.id: i for i, g in enumerate(cs.grasps)}
    t = time.perf_counter()
    layers = _Layers(cs, cs.stable)
    t_search = time.perf_counter() - t
    t_inter = t_paths = 0.0
    paths_stats: dict = {}
    edge = {"checks": 0, "motions": 0, "time_s": 0.0}
    rollouts = [0]  # the rollout check's calls (for the stage reports)
    reported = [time.perf_counter()]  # when a search was last reported
    motion_rejections: list[str] = []
    fallback = ""
    check = None
    paths_cache: dict = {}
    by_id = {op.id: op for op in ops}
    wrenches = {op.id: op.wrench_B() for op in ops}

    def cert_op(c, op_id):
        return certify(c, workcell, None if op_id is None else by_id[op_id])

    if params.motion_check == "paths":
        from bimanual.motion.plan_motions import MotionFailure, motions_alone, plan_motions

        def check(builder: _Builder, first: int) -> None:
            t_check = time.perf_counter()
            try:
                _edge_check(builder, first)
            finally:
                edge["checks"] += 1
                edge["time_s"] += time.perf_counter() - t_check
                edge["motions"] += sum(s.kind in ("carry", "reach")
                                       for s in builder.segments[first:])  # fmt: skip

        def _edge_check(builder: _Builder, first: int) -> None:
            failures = motions_alone(
                initial, builder.segments, workcell.collision, params.joint_paths,
                first=first, board_mass_kg=task.board.mass_kg, certify_wrenches=wrenches,
                gripper=workcell.gripper, tau_max=workcell.tau_max, cache=paths_cache,
            )  # fmt: skip
            if failures:
                k, _, reason = failures[0]
                raise MotionInfeasible(k, f"segment {k} ({builder.segments[k].kind}): {reason}")

    elif params.motion_check == "rollout":
        from bimanual.planners.motion import MotionController, rollout

        controller = MotionController(workcell.collision, params.motion)

        def check(builder: _Builder, first: int) -> None:
            rollouts[0] += 1
            partial = Plan(task, workcell.X_WBase, *workcell.gripper.wrench_box(),
                           workcell.tau_max, initial, builder.segments)  # fmt: skip
            rollout(partial, first, workcell.collision, lambda c: certify(c, workcell),
                    params.motion, controller=controller)  # fmt: skip
            builder.current = builder.segments[-1]

    while True:
        t = time.perf_counter()
        try:
            pos = layers.greedy(oracle) if online else layers.solve(oracle)
        except _Unreachable as e:
            err = NoPlanError(
                f"operation {ops[e.column].id!r}: no transition to a stable configuration "
                "found (no one-arm intermediate for any regrasp into it)",
                ops[e.column].id,
            )
            err.motion_rejections = motion_rejections if motion_rejections else None
            raise err from None
        # Decide the path's undecided transitions; search again if one is infeasible.
        i, infeasible = 0, []
        for h, j in enumerate(pos):
            if not layers.resolve(h, i, j, oracle):
                infeasible.append(h)
            i = j
        t_search += time.perf_counter() - t
        nodes = layers.nodes(pos)
        if not infeasible or time.perf_counter() - reported[0] > REPORT_EVERY_S:
            reported[0] = time.perf_counter()
            _log.info("search %d: a path with %d regrasps%s", layers.solves,
                      layers.regrasps(pos),
                      f", {len(infeasible)} of its transitions infeasible: searching again"
                      if infeasible else "")  # fmt: skip
        failed = None
        if not infeasible:
            t = time.perf_counter()
            checks = edge["checks"] + rollouts[0]
            checking = "" if check is None else f" and motion check ({params.motion_check})"
            _log.info("intermediates%s: building the path's segments", checking)
            # The path's certificates: the LP's optimum where a bound decided stability.
            refine_stability(cs, workcell, ops, np.arange(len(ops)), np.array(nodes))
            builder = _Builder(initial, workcell, params)
            failed = _build(builder, oracle, cs, ops, nodes, index, params, check)
            t_inter += time.perf_counter() - t
            _log.info("intermediates: %d segments, %d edge checks (%.1f s)%s",
                      len(builder.segments), edge["checks"] + rollouts[0] - checks,
                      time.perf_counter() - t,
                      "" if failed is None else f"; rejected: {failed[1]}")  # fmt: skip
            if failed is None and params.motion_check == "paths":
                # The whole plan's joint paths: one chain per arm (module doc, step 6).
                t = time.perf_counter()
                _log.info("joint paths: %d segments, one chain per arm", len(builder.segments))
                try:
                    motions = plan_motions(
                        initial, builder.segments, workcell.collision, task.board.mass_kg,
                        cert_op, params.joint_paths,
                        operation_wrenches=wrenches,
                        gripper=workcell.gripper, tau_max=workcell.tau_max, cache=paths_cache,
                    )  # fmt: skip
                    paths_stats = motions.stats
                except MotionFailure as e:
                    k = max(e.segment, 0)
                    inter = k < len(builder.segments) and builder.segments[k].intermediate
                    h = builder.origin[k] if k < len(builder.origin) else 0
                    failed = (h, f"the joint paths: {e.reason}", "regrasp" if inter else True)
                    _log.info("joint paths: rejected: %s", e.reason)
                t_paths += time.perf_counter() - t
            if failed is None:
                break
            if failed[2]:
                # The motion check rejected the move into column h: exclude that move, or
                # (a regrasp none of whose intermediates has motions) the regrasp.
                h = failed[0]
                if failed[2] == "regrasp":
                    _exclude(oracle, layers, h, pos)
                elif params.motion_check == "paths":
                    layers.ban_move(nodes[h - 1] if h else layers.initial, nodes[h])
                else:
                    layers.ban(h, pos[h - 1] if h else 0, pos[h])
                motion_rejections.append(f"{ops[h].id}: {failed[1]}")
                if params.motion_check == "paths" and (
                    len(motion_rejections) > params.motion_check_budget
                ):
                    err = NoPlanError(
                        f"operation {ops[h].id!r}: the joint paths rejected "
                        f"{len(motion_rejections)} moves without a plan whose every motion "
                        f"has one (last: {failed[1]})",
                        ops[h].id,
                    )
                    err.motion_rejections = motion_rejections
                    raise err
                if check is not None and len(motion_rejections) >= params.motion_check_budget:
                    check = None  # plan on without it (the moves it rejected stay banned)
                    fallback = (
                        f"the motion check rejected {len(motion_rejections)} moves without "
                        "finding a plan; the plan is not motion-checked"
                    )
            else:
                # The oracle accepted a transition whose search then failed (not
                # expected: the search starts from the oracle's feasible poses).
                _exclude(oracle, layers, failed[0], pos)
        if layers.solves > params.max_replans:
            h = infeasible[0] if infeasible else failed[0]
            why = f" (last: {failed[1]})" if failed is not None else ""
            err = NoPlanError(
                f"operation {ops[h].id!r}: no transition to a stable configuration found "
                f"within {params.max_replans} searches{why}",
                ops[h].id,
            )
            err.motion_rejections = motion_rejections if motion_rejections else None
            raise err
    plan_initial, plan_segments = initial, builder.segments
    if params.motion_check == "paths":
        plan_initial, plan_segments = motions.initial, motions.segments
    planning_time = time.perf_counter() - t0
    plan = Plan(
        task=task,
        X_WBase={a: workcell.X_WBase[a].copy() for a in ARMS},
        w_min=workcell.gripper.wrench_box()[0],
        w_max=workcell.gripper.wrench_box()[1],
        tau_max=workcell.tau_max.copy(),
        initial=plan_initial,
        segments=plan_segments,
        planner={
            "name": name,
            "online": bool(online),
            "seed": int(seed),
            "params": params.to_json(),
        },  # fmt: skip
    )
    branch_repairs = 0
    if params.keep_branches and params.motion_check != "paths" and check is None:
        from bimanual.planners.motion import keep_branches

        t = time.perf_counter()
        by_id = {op.id: op for op in ops}
        repairs = keep_branches(
            plan, workcell.collision,
            lambda c, op: certify(c, workcell, None if op is None else by_id[op]),
            collision_margin_m=params.candidates.collision_margin_m,
        )  # fmt: skip
        branch_repairs = len(repairs.repaired)
        planning_time += time.perf_counter() - t
        _log.info("branches: %d repaired (%.1f s)", branch_repairs, time.perf_counter() - t)
    gid = ["" if g < 0 else cs.grasps[g].id for g in range(-1, len(cs.grasps))]
    pruned = {
        "holders": sorted([arm, gid[g + 1]] for arm, g in oracle.dead_holders),
        "releases": sorted([arm, gid[g + 1], gid[b + 1]] for arm, g, b in oracle.dead_releases),
        "regrasps": sorted(
            [arm, gid[g + 1], gid[b + 1], gid[a + 1]] for arm, g, b, a in oracle.dead_takes
        ),
    }
    plan.stats = {
        "regrasps": plan.regrasps(),
        "intermediates": plan.intermediates(),
        "planning_time_s": planning_time,
        "candidate_time_s": t_cand,
        "search_time_s": t_search - oracle.time_s,
        "oracle_time_s": oracle.time_s,
        "intermediate_time_s": t_inter,
        "map_build_s": map_build_s,
        "worst_utilisation": plan.worst_utilisation(),
        "graph_regrasps": layers.regrasps(pos),
        "graph_nodes": 1 + sum(len(c) for c in layers.cols),
        "graph_edges": sum(int(C.size) for C in layers.C),
        "candidates": cs.counts,
        "replans": layers.solves - 1,
        "motion_rejections": motion_rejections,
        "motion_checked": check is not None,
        "motion_check": params.motion_check if check is not None else "none",
        "motion_check_fallback": fallback,
        "joint_paths_time_s": t_paths,
        "joint_paths": paths_stats,
        "edge_checks": edge,
        "branch_repairs": branch_repairs,
        "oracle_tables": len(oracle.tables),
        "regrasps_decided": oracle.checked(),
        "pruned": pruned,
    }
    return plan


def _exclude(oracle: _Oracle, layers: _Layers, h: int, pos: list[int]) -> None:
    """Marks the path's transition into column h infeasible in the oracle."""
    k = layers.entry(h, pos[h - 1] if h else 0, pos[h])
    gl, gr, gl2, gr2 = (int(g[k]) for g in layers.G[h])
    if gl == gl2:
        oracle.status[0, gl, gr, gr2] = _INFEASIBLE
        oracle.changes.append((0, gl, gr))
    elif gr == gr2:
        oracle.status[1, gr, gl, gl2] = _INFEASIBLE
        oracle.changes.append((1, gr, gl))
    else:
        oracle.status[0, gl, gr, gr2] = oracle.status[1, gr, gl, gl2] = _INFEASIBLE
        oracle.changes += [(0, gl, gr), (1, gr, gl)]


def _build(builder: _Builder, oracle: _Oracle, cs: CandidateSet, ops, nodes, index, params,
           check=None):  # fmt: skip
    """Appends the path's segments to ``builder``; (column, reason, whether the motion
    check failed) of a transition that fails, or None. ``check(builder, first)`` plays
    the segments from ``first`` forward (:func:`bimanual.planners.motion.rollout`, whose
    arrival joints the configurations then take) or checks them alone (the joint paths:
    the configurations keep theirs, :func:`plan_motions` chooses them afterwards)."""
    arrival = check is not None and params.motion_check == "rollout"
    for m, n in enumerate(nodes):
        builder.column = m
        target = candidate_configuration(cs, n)
        cur_n = nodes[m - 1] if m else 0
        if m == 0 or n != cur_n:
            first = len(builder.segments)
            try:
                _transition(builder, oracle, target, index, params, check)
                if check is not None and len(builder.segments) > first:
                    check(builder, first)
            except TransitionFailed as e:
                return m, str(e), False
            except MotionInfeasible as e:
                return m, e.reason, "regrasp" if getattr(e, "intermediate", False) else True
        q = builder.current.q if arrival else target.q
        moved = any(not np.allclose(q[a], target.q[a], atol=1e-12) for a in ARMS)
        if moved:  # the joint positions the arms arrive with
            target = Configuration(target.X_WB, dict(target.grasp),
                                   {a: np.asarray(q[a], float).copy() for a in ARMS})  # fmt: skip
            cert = certify(target, builder.workcell, ops[m])
            if not cert.u <= 1.0:
                return (
                    m,
                    (
                        f"operation {ops[m].id!r}: at the joint positions the arms arrive with, "
                        f"the hold does not resist it (u = {cert.u:.3f})"
                    ),
                    True,
                )
        else:
            cert = candidate_certificate(cs, m, n, ops[m].id)
        last = builder.segments[-1] if builder.segments else None
        if last is not None and last.kind == "operate" and n == cur_n:
            last.operations.append(ops[m].id)
            last.stability.append(cert)
            last.duration_s += ops[m].duration_s
        else:
            builder.add("operate", target, operations=[ops[m].id],
                        duration=ops[m].duration_s, certificates=[cert])  # fmt: skip
    return None
