"""Our planner (paper Alg. 1, lines 2-9): candidates ranked by the motion performance map,
the fewest-regrasp path through the stable configuration graph, stable intersections
(one-arm intermediate holds by directional gradient resampling) and the Multi-Grasp
Transition Check.

Pipeline (:func:`plan_task`):

1. The initial configuration: the board at the scenario's pose (``scenario.board.X_WB``),
   held by both arms with :data:`INITIAL_GRASPS` (the left arm at the middle of its short
   edge, the right arm on the near long edge), each arm's joints from the analytical IK.
   The first operation's regrasps are counted from it (paper Eqs. 10-11).
2. Candidates and their stability per operation (:mod:`bimanual.core.candidates`).
3. The graph search (:func:`bimanual.core.graph.shortest_path`; online mode:
   :func:`bimanual.core.graph.greedy_path`, operations revealed one at a time).
4. Transitions between consecutive configurations of the path: the same grasps ->
   ``carry``; one arm regrasps -> a one-arm intermediate hold of the other arm
   (:func:`bimanual.core.intersections.find_intermediate`): carry there, release, reach,
   grasp, carry on; both arms regrasp -> one shared intermediate where each arm in turn
   holds alone (MTC, :func:`bimanual.core.intersections.find_shared_intermediate`),
   falling back to two single intermediates. A transition for which no intermediate is
   found removes the target configuration from its column and the search is repeated
   (at most ``max_replans`` times).
5. Every configuration gets its stability certificate(s), and segments their durations:
   a motion takes ``max(min_motion_s, distance / speed)``; fingers ``gripper_s``.

Planning time (``stats.planning_time_s``) is measured from the task to the plan, with the
performance map loaded from its cache (its load time is included; building it, if not
cached, is reported separately as ``stats.map_build_s``).
"""

from __future__ import annotations

import time
import zlib
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from bimanual.core import kinematics
from bimanual.core.candidates import CandidateParams, CandidateSet, Workcell, generate_candidates
from bimanual.core.collision import WorkcellCollisionModel
from bimanual.core.graph import NoPathError, greedy_path, shortest_path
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
from bimanual.planners import NoPlanError, PlannerError

PARK = Q_READY  # where a free arm waits [rad]
# The initial hold, (edge, s [m], flip) per arm: the left arm at the middle of the short
# edge facing it, the right arm on the long edge nearest the robots, 0.12 m to its side.
# A hold by the two short edges would be a dead end: no one-arm intermediate exists from
# it (the lower hand would have to come up under the hanging board, and the arm reaching
# there hits the table), so no regrasp could start from it.
INITIAL_GRASPS = {"left": ("+x", 0.0, "a"), "right": ("+y", -0.12, "a")}


@dataclass(frozen=True)
class PlannerParams:
    """Parameters of :func:`plan_task`.

    Attributes:
        candidates: candidate generation (:class:`bimanual.core.candidates.CandidateParams`).
        intersections: stable intersection search
            (:class:`bimanual.core.intersections.IntersectionParams`; None: defaults).
        map_params: the performance map's build parameters (None: the default map).
        mtc: use the Multi-Grasp Transition Check when both arms regrasp.
        max_replans: graph searches repeated after a transition without intermediate.
        carry_speed_m_s, carry_rot_speed_rad_s: nominal board speeds of a carry.
        reach_speed_m_s: nominal TCP speed of a reach.
        min_motion_s: shortest motion [s].
        gripper_s: time to open or close the fingers [s].
    """

    candidates: CandidateParams = field(default_factory=CandidateParams)
    intersections: object | None = None
    map_params: object | None = None
    mtc: bool = True
    max_replans: int = 20
    carry_speed_m_s: float = 0.1
    carry_rot_speed_rad_s: float = 0.4
    reach_speed_m_s: float = 0.15
    min_motion_s: float = 1.5
    gripper_s: float = 0.5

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


def _candidate_configuration(cs: CandidateSet, n: int) -> Configuration:
    grasp = {}
    for a, g in (("left", cs.g_left[n]), ("right", cs.g_right[n])):
        grasp[a] = None if g < 0 else ArmGrasp(cs.grasps[g].id, cs.grasps[g].X_BG)
    return Configuration(
        X_WB=cs.X_WB[n].copy(),
        grasp=grasp,
        q={"left": cs.q_left[n].copy(), "right": cs.q_right[n].copy()},
    )


def _candidate_certificate(cs: CandidateSet, m: int, n: int, op_id: str) -> Certificate:
    w_G, tau = {}, {}
    for k, (a, g) in enumerate((("left", cs.g_left[n]), ("right", cs.g_right[n]))):
        w_G[a] = None if g < 0 else cs.w_G[m, n, k].copy()
        tau[a] = None if g < 0 else cs.tau[m, n, k].copy()
    return Certificate(op_id, float(cs.u[m, n]), w_G, tau)


# Transitions -----------------------------------------------------------------------------


class _Builder:
    """Appends segments, keeping the current configuration."""

    def __init__(self, start: Configuration, workcell: Workcell, params: PlannerParams):
        self.current = start
        self.workcell = workcell
        self.params = params
        self.segments: list[Segment] = []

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
                     intermediate=cur_intermediate(self))  # fmt: skip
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


def cur_intermediate(builder: _Builder) -> bool:
    return bool(getattr(builder.current, "intermediate", False))


def _arm_grasp(g: Grasp | None) -> ArmGrasp | None:
    return None if g is None else ArmGrasp(g.id, g.X_BG)


def _grasp_of(config: Configuration, arm: str, grasps: dict[str, Grasp]) -> Grasp | None:
    g = config.grasp[arm]
    return None if g is None else grasps[g.id]


def _other(arm: str) -> str:
    return "right" if arm == "left" else "left"


class TransitionFailed(Exception):
    pass


class _Intersections:
    """The intersection searches of one planning run, cached by their inputs. Each search
    draws from its own generator, seeded by the run's seed and the search's inputs, so a
    result does not depend on the order of the searches."""

    def __init__(self, ctx, params, seed: int):
        self.ctx, self.params, self.seed = ctx, params, int(seed)
        self.cache: dict[str, object] = {}

    def _rng(self, key: str) -> np.random.Generator:
        return np.random.default_rng([self.seed, zlib.crc32(key.encode())])

    @staticmethod
    def _key(kind, X_WB, *grasps) -> str:
        ids = ",".join("-" if g is None else g.id for g in grasps)
        return f"{kind}|{np.round(X_WB, 9).tobytes().hex()}|{ids}"

    def single(self, X_WB, holder, g_holder, before, after, q):
        from bimanual.core.intersections import find_intermediate

        key = self._key(f"single:{holder}", X_WB, g_holder, before, after)
        if key not in self.cache:
            self.cache[key] = find_intermediate(self.ctx, X_WB, holder, g_holder, before, after,
                                                q, self.params, self._rng(key))  # fmt: skip
        return self.cache[key]

    def takes(self, release, holder: str, g_holder: Grasp, after: list) -> np.ndarray:
        """Whether the other arm can take each grasp of ``after`` (None: stay free) at the
        intermediate ``release`` where ``holder`` holds alone (one pose, no search)."""
        from bimanual.core.intersections import evaluate_sequence, transition_steps

        alone = next(c for c in release.configurations if c.holding() == (holder,))
        out = np.ones(len(after), dtype=bool)
        memo: dict[str, bool] = {}
        for i, g in enumerate(after):
            if g is None:
                continue
            if g.id not in memo:
                step = transition_steps(holder, g_holder, None, g)[-1:]
                memo[g.id] = bool(evaluate_sequence(self.ctx, release.X_WB[None], step,
                                                    alone.q, self.params)[0])  # fmt: skip
            out[i] = memo[g.id]
        return out

    def shared(self, X_WB, before, after, q):
        from bimanual.core.intersections import find_shared_intermediate

        key = self._key("shared", X_WB, *before, *after)
        if key not in self.cache:
            self.cache[key] = find_shared_intermediate(self.ctx, X_WB, before, after, q,
                                                       self.params, self._rng(key))  # fmt: skip
        return self.cache[key]


def _single_step(builder, search: _Intersections, holder, g_holder, before, after) -> None:
    """One arm changes its grasp from ``before`` to ``after`` while ``holder`` holds alone
    at an intermediate (appends carry, release, reach, grasp)."""
    other = _other(holder)
    cur = builder.current
    inter = search.single(cur.X_WB, holder, g_holder, before, after, dict(cur.q))
    if inter is None:
        raise TransitionFailed(f"no one-arm hold of the {holder} arm with {g_holder.id}")
    configs = inter.configurations
    first = configs[0]
    builder.move_to(_from_hold(first), intermediate=True)
    if before is not None:
        builder.release(other, intermediate=True)
    last = configs[-1]
    q_other = last.q[other] if after is not None else PARK
    builder.reach_and_grasp(other, _arm_grasp(after), q_other, intermediate=True)


def _from_hold(hc) -> Configuration:
    grasp = {a: _arm_grasp(hc.grasp[a]) for a in ARMS}
    return Configuration(np.asarray(hc.X_WB, float), grasp, {a: hc.q[a] for a in ARMS})


def _transition(builder, search: _Intersections, target: Configuration, grasps, params) -> None:
    cur = builder.current
    changed = [
        a for a in ARMS if cur.grasp_ids()[ARMS.index(a)] != target.grasp_ids()[ARMS.index(a)]
    ]
    if not changed:
        builder.move_to(target)
        return
    if len(changed) == 1:
        arm = changed[0]
        holder = _other(arm)
        g_holder = _grasp_of(cur, holder, grasps)
        if g_holder is None:
            raise TransitionFailed("the arm that keeps its grasp does not hold the board")
        _single_step(builder, search, holder, g_holder, _grasp_of(cur, arm, grasps),
                     _grasp_of(target, arm, grasps))  # fmt: skip
        builder.move_to(target)
        return
    before = tuple(_grasp_of(cur, a, grasps) for a in ARMS)
    after = tuple(_grasp_of(target, a, grasps) for a in ARMS)
    if params.mtc and all(g is not None for g in before + after):
        shared = search.shared(cur.X_WB, before, after, dict(cur.q))
        if shared is not None:
            _apply_shared(builder, shared)
            builder.move_to(target)
            return
    errors = []
    for first in ("right", "left"):  # the arm that regrasps first
        holder = _other(first)
        saved = (builder.current, len(builder.segments))
        try:
            g1 = _grasp_of(cur, holder, grasps)
            if g1 is None:
                raise TransitionFailed(f"the {holder} arm holds nothing")
            _single_step(builder, search, holder, g1, _grasp_of(cur, first, grasps),
                         _grasp_of(target, first, grasps))  # fmt: skip
            g2 = _grasp_of(target, first, grasps)
            if g2 is None:
                raise TransitionFailed(f"the {first} arm holds nothing")
            _single_step(builder, search, first, g2, _grasp_of(cur, holder, grasps),
                         _grasp_of(target, holder, grasps))  # fmt: skip
            builder.move_to(target)
            return
        except TransitionFailed as e:
            errors.append(str(e))
            builder.current, n = saved
            del builder.segments[n:]
    raise TransitionFailed("; ".join(errors))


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
            utilisation), or transitions for which no intermediate is found.
    """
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
    t0 = time.perf_counter() - (0.0 if map_build_s else 0.0)
    workcell, scenario = make_workcell(task, scenario)
    initial = initial_configuration(task, scenario, workcell)
    ops = list(task.operations)
    cand_rng = np.random.default_rng([seed, 1])
    cs = generate_candidates(
        workcell,
        ops,
        (initial.X_WB, _grasp_obj(initial, "left"), _grasp_obj(initial, "right"),
         initial.q["left"], initial.q["right"]),
        params.candidates,
        performance_map,
        cand_rng,
    )  # fmt: skip
    for m, op in enumerate(ops):
        if not cs.stable[m].any():
            finite = cs.u[m][np.isfinite(cs.u[m])]
            best = float(finite.min()) if len(finite) else float("inf")
            raise NoPlanError(
                f"operation {op.id!r}: no configuration resists it "
                f"(best utilisation {best:.3f}, stable needs <= 1)",
                op.id,
                best,
            )
    t_cand = time.perf_counter() - t0
    search = _Intersections(HoldContext.from_scenario(scenario, task.board), iparams, seed)
    grasps = {g.id: g for g in cs.grasps}
    nodes = cs.node_set()
    stable = cs.stable.copy()
    replans = 0
    pruned: list[list[int]] = []  # (operation, candidate) dropped after a failed transition
    while True:
        columns = [np.flatnonzero(row) for row in stable]
        try:
            find_path = greedy_path if online else shortest_path
            path = find_path(nodes, columns, 0)
        except NoPathError as e:
            raise NoPlanError(f"no plan: {e}") from None
        builder = _Builder(initial, workcell, params)
        failed = None
        for m, n in enumerate(path.nodes):
            target = _candidate_configuration(cs, n)
            cur_n = path.nodes[m - 1] if m else 0
            if m == 0 or n != cur_n:
                try:
                    _transition(builder, search, target, grasps, params)
                except TransitionFailed as e:
                    failed = (m, n, str(e))
                    break
            cert = _candidate_certificate(cs, m, n, ops[m].id)
            last = builder.segments[-1] if builder.segments else None
            if last is not None and last.kind == "operate" and n == cur_n:
                last.operations.append(ops[m].id)
                last.stability.append(cert)
                last.duration_s += ops[m].duration_s
            else:
                builder.add("operate", target, operations=[ops[m].id],
                            duration=ops[m].duration_s, certificates=[cert])  # fmt: skip
        if failed is None:
            break
        # The transition depends on the target's grasps only (the intermediate search
        # starts from the current configuration), so every candidate of the column with
        # the same grasps fails the same way.
        m, n, reason = failed

        def prune(h: int, k: int) -> None:
            same = (cs.g_left == cs.g_left[k]) & (cs.g_right == cs.g_right[k])
            idx = np.flatnonzero(stable[h] & same)
            stable[h, idx] = False
            pruned.extend([int(h), int(i)] for i in idx)

        # The transition depends on the target's grasps only (the intermediate search
        # starts from the current configuration), so every candidate of the column with
        # the same grasps fails the same way. A source that fails twice is itself a dead
        # end (no one-arm hold from its grasps near its pose): it goes too.
        prune(m, n)
        source = path.nodes[m - 1] if m else 0
        # Which arms can hold the board alone near the source, with the other letting go?
        # An arm that cannot is no holder for any regrasp from here: every target that
        # needs it as the holder goes. If neither can, the source is a dead end.
        src = _candidate_configuration(cs, source) if m else initial
        dead = 0
        g_idx = {"left": cs.g_left, "right": cs.g_right}
        for arm in ARMS:
            other = _other(arm)
            g_h, g_o = _grasp_of(src, arm, grasps), _grasp_of(src, other, grasps)
            release = (
                None if g_h is None else search.single(src.X_WB, arm, g_h, g_o, None, dict(src.q))
            )
            if g_h is None:
                dead += 1
                continue
            keeps = g_idx[arm] == g_idx[arm][source]
            changes = g_idx[other] != g_idx[other][source]
            idx = np.flatnonzero(stable[m] & keeps & changes)
            if release is not None:
                # Of the targets that keep this arm's grasp, try only those whose new
                # grasp the other arm can take at the pose where it lets go.
                ok = search.takes(release, arm, g_h, [cs.grasps[g] if g >= 0 else None
                                                     for g in g_idx[other][idx]])  # fmt: skip
                idx = idx[~ok]
            else:
                dead += 1
            stable[m, idx] = False
            pruned.extend([int(m), int(i)] for i in idx)
        if m > 0 and dead == 2:
            prune(m - 1, source)
        replans += 1
        if replans > params.max_replans or not stable[m].any() or (m and not stable[m - 1].any()):
            raise NoPlanError(
                f"operation {ops[m].id!r}: no transition to a stable configuration found "
                f"({reason})",
                ops[m].id,
            )
    planning_time = time.perf_counter() - t0
    plan = Plan(
        task=task,
        X_WBase={a: workcell.X_WBase[a].copy() for a in ARMS},
        w_min=workcell.gripper.wrench_box()[0],
        w_max=workcell.gripper.wrench_box()[1],
        tau_max=workcell.tau_max.copy(),
        initial=initial,
        segments=builder.segments,
        planner={
            "name": name,
            "online": bool(online),
            "seed": int(seed),
            "params": params.to_json(),
        },  # fmt: skip
    )
    plan.stats = {
        "regrasps": plan.regrasps(),
        "intermediates": plan.intermediates(),
        "planning_time_s": planning_time,
        "candidate_time_s": t_cand,
        "map_build_s": map_build_s,
        "worst_utilisation": plan.worst_utilisation(),
        "graph_regrasps": path.regrasps,
        "graph_nodes": path.graph_nodes,
        "graph_edges": path.graph_edges,
        "candidates": cs.counts,
        "replans": replans,
        "pruned": pruned,
    }
    return plan


def _grasp_obj(config: Configuration, arm: str) -> Grasp | None:
    g = config.grasp[arm]
    if g is None:
        return None
    edge, s, flip = g.id.split("/")
    return Grasp(g.id, g.X_BG, edge, float(s), flip)
