"""The Minimal Regrasp baseline (Chen et al. 2019, 2020; paper Sec. IV-C), and the plan
building that the other baselines share.

Minimal Regrasp minimises the number of regrasps over the whole task, as our planner
does, but without what our planner adds: the candidates are drawn at random (no motion
performance map), intermediates are sampled at random (no directional gradient
resampling, no Multi-Grasp Transition Check), and motions are planned joint paths
(OMPL's bidirectional RRT-Connect, and IK-followed carries) timed by TOPP-RA instead of
imitation-learned global paths tracked by the QP. Pipeline (:func:`plan_task`):

1. The initial configuration and the candidates as for our planner
   (:func:`bimanual.planners.ours.initial_configuration`,
   :func:`bimanual.core.candidates.generate_candidates` with
   ``CandidateParams(ranking="random")``, seeded by the run's seed): random grasps per
   board pose of the pose set, analytical IK, collisions, the stability LP per operation.
2. The graph search: :func:`bimanual.core.graph.shortest_path`, the fewest regrasps over
   all operations (ties: least motion); online mode: :func:`bimanual.core.graph.greedy_path`.
3. Transitions (:class:`_Transitions`): the same grasps -> a carry; one arm regrasps ->
   a random one-arm intermediate of the other arm; both regrasp -> two such
   intermediates in turn (right arm first, else left first). An intermediate is drawn at
   random: board poses from the force-balance distribution around the current pose
   (:func:`bimanual.core.intersections.balanced_seeds`: the board hanging from the
   holder's grasp, random tilt up to :data:`SEED_TILT_RAD`, yaw, shift and lift;
   ``intermediate_samples`` a round), filtered by
   :func:`bimanual.core.intersections.evaluate_sequence`, tried in the order drawn (ours
   takes the pose of least displacement). The holders' joints at a pose are where the
   carry there arrives when the board moves straight to it with the joints following
   (:func:`bimanual.core.rrt.follow_paths`; ``follow_attempts`` poses); if none is
   valid, where a followed-carry tree arrives (:func:`bimanual.core.rrt.follow_tree`,
   an RRT in the board's pose space whose edges are followed carries;
   ``tree_attempts`` poses); only if that fails too, the IK solutions nearest to the
   current joints, with the carry left to the RRT. The regrasping arm's new joints are
   where the followed carry from the
   transition's target back to the pose brings them (else the most dexterous IK
   solution). The holds at the pose (both arms with the old grasp, the holder alone,
   both with the new grasp) are re-checked with these joints (stability under gravity
   with the intersection margin, collisions); the first ``intermediate_tries`` poses
   that pass are tried in turn until their motions succeed.
4. Motions (``joint_paths``): every carry and reach has a timed joint path in its
   segment's ``path`` (:mod:`bimanual.core.rrt`, timed by TOPP-RA within
   ``reach_timing`` / ``carry_timing`` fractions of the Panda's limits). Reaches (the
   free arm's 7 joints) are planned by OMPL's RRT-Connect after a straight-line attempt;
   carries are followed carries when those are valid, else followed-carry trees, else
   RRT-Connect on the carry's manifold (one holder: its 7 joints; two: board pose and
   both arms' joints, ``carry_rrt``'s budget). The carry to an operation's configuration
   ends at the candidate's board pose and grasps with the joints the followed carry (or
   tree) arrives at, or
   those nearest to the current ones, when they are collision-free and stable for the
   operations done there (their certificates are then recomputed), else at the
   candidate's own joints. A segment's duration is its path's.
5. A transition that fails (no intermediate, or no motion) removes the target and every
   candidate of its column with the same grasps, and the search is repeated (at most
   ``max_replans`` times); when the holder could not hold the board alone at any drawn
   pose, every target that keeps the holder's grasp and changes the other arm's goes
   too. Motions and intermediates are cached by their inputs and draw from generators
   seeded by the run's seed and those inputs, so a replan redoes nothing and the result
   does not depend on the order of the searches.

Where this departs from the paper's baseline:

- Chen et al. sample intermediate configurations uniformly; a uniformly random board pose
  essentially never gives a stable one-arm hold (the pinch grasp resists little moment,
  so the board must hang nearly straight below the grasp), so the random poses come from
  the force-balance distribution that our planner seeds from, without its resampling.
- Carries are mostly followed carries (the board on a straight line, the joints by IK
  continuation) or trees of them, not OMPL paths: OMPL's projection-based constrained
  RRT-Connect rarely connects on the two-arm manifold (:mod:`bimanual.core.rrt`, "Known
  weakness"), so OMPL's RRT plans reaches and is only the last fallback of carries. The
  followed-carry tree is a task-space RRT (the board's pose sampled, the joints carried
  along each edge), unidirectional since the goal's joints are free. Reaches try the
  straight joint path first, and RRT paths are shortcut.
- The motions stop at every waypoint of the path (rest-to-rest timing of each edge).
- The candidates, the stability LP and the graph search are those of our planner.
- Known limits: with the default pose set (four yaws) many carries between candidates
  cannot be followed, and tasks that need several regrasps can end in NoPlanError.
"""

from __future__ import annotations

import time
import zlib
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from bimanual.core import kinematics
from bimanual.core.candidates import (
    CandidateParams,
    CandidateSet,
    Workcell,
    candidate_certificate,
    candidate_configuration,
    grasp_of,
)
from bimanual.core.graph import NoPathError, greedy_path, shortest_path
from bimanual.core.panda import Q_READY
from bimanual.core.plan import ARMS, ArmGrasp, Certificate, Configuration, Plan, Segment
from bimanual.core.rrt import (
    MotionPlanningError,
    MotionScene,
    PoseTreeParams,
    RRTParams,
    TimingParams,
    follow_paths,
    follow_tree,
    plan_path,
    time_parameterize,
)
from bimanual.core.tasks import Task
from bimanual.planners import NoPlanError, PlannerError, raise_if_unresisted

PARK = Q_READY  # where a free arm waits [rad]
# The random intermediates' tilt of the board's hang from the vertical: wider than the
# seeds of our planner's resampling (which moves them on), so that random draws also
# cover the edge of the one-arm hold's stable region [rad].
SEED_TILT_RAD = 0.3
OPEN_FINGER_OPENING = 0.08  # fully open fingers [m]


@dataclass(frozen=True)
class BaselineParams:
    """Parameters of the baselines (module docstring).

    Attributes:
        candidates: candidate generation; the baselines rank grasps at random.
        intersections: margins and the pose distribution of the random intermediates
            (:class:`bimanual.core.intersections.IntersectionParams`; None: its defaults
            with ``board_clearance=0``, ``seed_tilt=SEED_TILT_RAD`` and no pre-grasp or IK
            floor checks, which our planner's joint paths need and the baselines'
            motions, planned afterwards by RRT, do not).
        intermediate_samples: random poses drawn per round [-].
        intermediate_rounds: rounds drawn while no pose is feasible [-].
        intermediate_tries: feasible poses tried when the motions to one fail [-].
        follow_attempts: feasible poses whose followed carry is tried before falling back
            to the followed-carry tree [-].
        tree_attempts: feasible poses whose carry is then sought by a followed-carry tree
            (:func:`bimanual.core.rrt.follow_tree`) before falling back to the RRT [-].
        tree: the followed-carry tree's parameters
            (:class:`bimanual.core.rrt.PoseTreeParams`).
        joint_paths: plan RRT joint paths (False: configurations only, durations
            estimated from nominal speeds as our planner does).
        rrt: the RRT's parameters of reaches (:class:`bimanual.core.rrt.RRTParams`).
        carry_rrt: the RRT's parameters of carries (a smaller budget: the carries that
            matter are mostly followed, and a constrained search that fails costs its
            whole budget).
        reach_timing, carry_timing: velocity and acceleration fractions and sampling of
            reaches and carries (:class:`bimanual.core.rrt.TimingParams`). Chosen in the
            simulation: with reaches at half the limits a hand arrives at its grasp still
            turning (a weld with 1.1 mrad of rotation error, the other grasp then
            overloaded), and a carry that starts at a quarter of the acceleration limits
            right after a weld overloads a grasp (1.5 of its wrench box); at these values
            the Minimal Regrasp plan of ``generate_task("combined", 0)`` succeeds.
        q7_window_rad: half-width of the q7 values around the current one that
            :func:`nearest_ik` tries (besides the IK's q7 samples) [rad].
        hold_collision_margin_m: least signed distance of an operation's configuration
            whose joints were re-solved [m].
        max_replans: searches repeated after failed transitions [-].
        carry_speed_m_s, carry_rot_speed_rad_s, reach_speed_m_s, min_motion_s: nominal
            durations without joint paths.
        gripper_s: time to open or close the fingers [s].
    """

    candidates: CandidateParams = field(
        default_factory=lambda: CandidateParams(ranking="random", limit_floor_rad=0.0)
    )
    intersections: object | None = None
    intermediate_samples: int = 2048
    intermediate_rounds: int = 4
    intermediate_tries: int = 3
    follow_attempts: int = 32
    tree_attempts: int = 3
    tree: PoseTreeParams = field(default_factory=PoseTreeParams)
    joint_paths: bool = True
    rrt: RRTParams = field(default_factory=RRTParams)
    carry_rrt: RRTParams = field(default_factory=lambda: RRTParams(max_checks=1500, max_time_s=5.0))
    reach_timing: TimingParams = field(
        default_factory=lambda: TimingParams(velocity_fraction=0.25, acceleration_fraction=0.25)
    )
    carry_timing: TimingParams = field(
        default_factory=lambda: TimingParams(velocity_fraction=0.25, acceleration_fraction=0.05)
    )
    q7_window_rad: float = 0.8
    hold_collision_margin_m: float = 0.01
    max_replans: int = 30
    carry_speed_m_s: float = 0.1
    carry_rot_speed_rad_s: float = 0.4
    reach_speed_m_s: float = 0.15
    min_motion_s: float = 1.5
    gripper_s: float = 0.5

    def __post_init__(self):
        for name in ("intermediate_samples", "intermediate_rounds", "intermediate_tries",
                     "follow_attempts"):  # fmt: skip
            if getattr(self, name) < 1:
                raise PlannerError(f"BaselineParams.{name} must be >= 1")
        if self.max_replans < 0:
            raise PlannerError("BaselineParams.max_replans must be >= 0")
        if self.tree_attempts < 0:
            raise PlannerError("BaselineParams.tree_attempts must be >= 0")

    def to_json(self) -> dict:
        d = asdict(self)
        d["intersections"] = None if self.intersections is None else asdict(self.intersections)
        return d


# ---------------------------------------------------------------------------------------
# Joints that follow the current ones
# ---------------------------------------------------------------------------------------


def nearest_ik(X_BaseTcp: np.ndarray, q_ref: np.ndarray, q7_samples: np.ndarray,
               window: float = 0.8) -> np.ndarray | None:  # fmt: skip
    """The IK solution of the TCP pose nearest to ``q_ref`` (largest joint change).

    Tries every branch at q7 values in ``q_ref[6] +- window`` (17 values) and at the
    ``q7_samples``. Returns None when none exists.
    """
    q_ref = np.asarray(q_ref, float)
    q7 = np.unique(np.r_[q_ref[6] + np.linspace(-window, window, 17), q7_samples])
    sols = kinematics.inverse_kinematics(np.asarray(X_BaseTcp, float), q7, q_ref[0])
    d = np.max(np.abs(sols - q_ref), axis=-1)
    d = np.where(np.isnan(d), np.inf, d)
    i, k = np.unravel_index(int(np.argmin(d)), d.shape)
    return None if not np.isfinite(d[i, k]) else sols[i, k].copy()


# ---------------------------------------------------------------------------------------
# The problem: workcell, initial configuration, candidates
# ---------------------------------------------------------------------------------------


@dataclass
class Problem:
    """What every baseline starts from (:func:`prepare`)."""

    task: Task
    scenario: object
    workcell: Workcell
    ctx: object  # bimanual.core.intersections.HoldContext
    initial: Configuration
    cs: CandidateSet
    params: BaselineParams
    seed: int
    t0: float
    candidate_time_s: float

    @property
    def ops(self):
        return list(self.task.operations)


def prepare(task: Task, scenario, params: BaselineParams, seed: int) -> Problem:
    """Workcell, initial configuration and candidates; raises NoPlanError naming an
    operation that no candidate resists."""
    from bimanual.core.candidates import generate_candidates
    from bimanual.core.intersections import HoldContext
    from bimanual.planners.ours import initial_configuration, make_workcell

    if len(task) == 0:
        raise PlannerError("the task has no operations")
    if params.candidates.ranking != "random":
        raise PlannerError("the baselines draw grasps at random: candidates.ranking must be "
                           f"'random', got {params.candidates.ranking!r}")  # fmt: skip
    t0 = time.perf_counter()
    workcell, scenario = make_workcell(task, scenario)
    initial = initial_configuration(task, scenario, workcell)
    ops = list(task.operations)
    cs = generate_candidates(
        workcell,
        ops,
        (initial.X_WB, grasp_of(initial.grasp["left"]), grasp_of(initial.grasp["right"]),
         initial.q["left"], initial.q["right"]),
        params.candidates,
        None,
        np.random.default_rng([int(seed), 1]),
    )  # fmt: skip
    raise_if_unresisted(cs, ops)
    ctx = HoldContext.from_scenario(scenario, task.board, collision=workcell.collision)
    return Problem(task, scenario, workcell, ctx, initial, cs, params, int(seed), t0,
                   time.perf_counter() - t0)  # fmt: skip


def _other(arm: str) -> str:
    return "right" if arm == "left" else "left"


class TransitionFailed(Exception):
    """A transition for which no intermediate or no motion was found.

    ``no_hold``: (holder, grasp id) when the holder cannot hold the board alone with that
    grasp at any pose drawn around the transition's start (whatever the other arm does).
    """

    def __init__(self, message: str, no_hold: tuple[str, str] | None = None):
        super().__init__(message)
        self.no_hold = no_hold


def _key(*parts) -> str:
    out = []
    for p in parts:
        if isinstance(p, np.ndarray):
            out.append(np.round(p, 9).tobytes().hex())
        else:
            out.append(str(p))
    return "|".join(out)


# ---------------------------------------------------------------------------------------
# Segments with joint paths
# ---------------------------------------------------------------------------------------


class _Motions:
    """The run's motions, cached by their inputs; each RRT is seeded by the run's seed
    and the motion's inputs."""

    def __init__(self, pb: Problem):
        self.pb = pb
        self.cache: dict[str, object] = {}
        self.stats = {"motions": 0, "followed": 0, "direct": 0, "rrt": 0, "rrt_checks": 0,
                      "failed": 0, "trees": 0, "trees_failed": 0,
                      "motion_time_s": 0.0}  # fmt: skip

    def _seed(self, key: str) -> int:
        return int(np.random.SeedSequence([self.pb.seed, zlib.crc32(key.encode())])
                   .generate_state(1)[0])  # fmt: skip

    def _scene(self, kind: str, cur: Configuration, X_WB_goal, arm=None) -> MotionScene:
        pb, params = self.pb, self.pb.params
        holders = cur.holding()
        thickness = float(pb.task.board.size_m[2])
        X_BG = {h: cur.grasp[h].X_BG for h in holders}
        if kind == "reach":
            return MotionScene.reach(
                pb.workcell.collision, thickness, arm, cur.q[_other(arm)], cur.X_WB, holders,
                X_BG, params.rrt.collision_margin_m,
            )  # fmt: skip
        free = {a: cur.q[a] for a in ARMS if a not in holders}
        return MotionScene.carry(
            pb.workcell.collision, thickness, holders, X_BG, free,
            params.rrt.collision_margin_m, params.rrt.branch_jump_rad,
            X_WB_ends=(cur.X_WB, X_WB_goal),
        )  # fmt: skip

    def _timed(self, scene: MotionScene, res, timing, what: str) -> dict:
        timed = time_parameterize(scene, res, timing)
        if not np.all(scene.valid_joints(timed.q[1:-1])):
            raise MotionPlanningError(f"{what}: the timed path collides between its checks")
        q = scene.split(timed.q)
        return {"t": timed.t, "q_left": np.array(q["left"]), "q_right": np.array(q["right"])}

    def _timed_carry(self, scene: MotionScene, res, what: str) -> tuple[dict, dict]:
        """A carry's timed path (:meth:`_timed`, ``carry_timing``) and both arms' joints
        at its end."""
        path = self._timed(scene, res, self.pb.params.carry_timing, what)
        q = scene.split(scene.joints(res.end))
        return path, {a: np.array(q[a][0]) for a in ARMS}

    @staticmethod
    def _config_key(kind, arm, cur: Configuration, *more) -> str:
        ids = ",".join("-" if g is None else g.id for g in (cur.grasp["left"], cur.grasp["right"]))
        return _key(kind, arm, ids, cur.X_WB, cur.q["left"], cur.q["right"], *more)

    def plan(self, kind: str, cur: Configuration, goal: Configuration, arm: str | None = None):
        """A timed path {"t", "q_left", "q_right"} of a reach (of ``arm``) or a carry from
        ``cur`` to ``goal`` (RRT, :func:`bimanual.core.rrt.plan_path`); raises
        MotionPlanningError."""
        key = self._config_key(kind, arm, cur, goal.X_WB, goal.q["left"], goal.q["right"])
        if key in self.cache:
            hit = self.cache[key]
            if isinstance(hit, MotionPlanningError):
                raise hit
            return hit
        t = time.perf_counter()
        params = self.pb.params
        scene = self._scene(kind, cur, goal.X_WB, arm)
        timing = params.reach_timing if kind == "reach" else params.carry_timing
        what = f"{kind} of {'/'.join(scene.moving)}"
        self.stats["motions"] += 1
        try:
            rrt_params = params.rrt if kind == "reach" else params.carry_rrt
            res = plan_path(scene, scene.state(cur.q), scene.state(goal.q),
                            seed=self._seed(key), params=rrt_params, what=what)  # fmt: skip
            path = self._timed(scene, res, timing, what)
        except MotionPlanningError as e:
            self.stats["failed"] += 1
            self.cache[key] = e
            self.stats["motion_time_s"] += time.perf_counter() - t
            raise
        self.stats["direct" if res.direct else "rrt"] += 1
        self.stats["rrt_checks"] += res.checks
        self.cache[key] = path
        self.stats["motion_time_s"] += time.perf_counter() - t
        return path

    def tree(self, cur: Configuration, X_WB_goal):
        """The carry to ``X_WB_goal`` along a followed-carry tree
        (:func:`bimanual.core.rrt.follow_tree`): (timed path, joints at its end) or None."""
        X_WB_goal = np.asarray(X_WB_goal, float)
        key = self._config_key("tree", None, cur, X_WB_goal)
        if key in self.cache:
            return self.cache[key]
        t = time.perf_counter()
        scene = self._scene("carry", cur, X_WB_goal)
        what = f"carry of {'/'.join(scene.moving)}"
        hit = None
        try:
            res = follow_tree(scene, scene.state(cur.q), X_WB_goal, seed=self._seed(key),
                              params=self.pb.params.tree, what=what)  # fmt: skip
            hit = self._timed_carry(scene, res, what)
            self.stats["trees"] += 1
        except MotionPlanningError:
            self.stats["trees_failed"] += 1
        self.cache[key] = hit
        self.stats["motion_time_s"] += time.perf_counter() - t
        return hit

    def follow(self, cur: Configuration, X_WB_goals) -> list:
        """The carries whose board moves straight to each of ``X_WB_goals`` with the joints
        following (:func:`bimanual.core.rrt.follow_paths`, batched): per goal, (timed
        path, joints at its end) or None."""
        X_WB_goals = np.asarray(X_WB_goals, float).reshape(-1, 4, 4)
        keys = [self._config_key("follow", None, cur, X) for X in X_WB_goals]
        todo = [i for i, k in enumerate(keys) if k not in self.cache]
        if todo:
            t = time.perf_counter()
            scene = self._scene("carry", cur, cur.X_WB)
            try:
                results = follow_paths(scene, scene.state(cur.q), X_WB_goals[todo])
            except MotionPlanningError:
                results = [None] * len(todo)
            for i, res in zip(todo, results, strict=True):
                self.cache[keys[i]] = None if res is None else ("untimed", scene, res)
            self.stats["motion_time_s"] += time.perf_counter() - t
        out = []
        for k in keys:
            hit = self.cache[k]
            if hit is not None and hit[0] == "untimed":
                _, scene, res = hit
                t = time.perf_counter()
                try:
                    hit = self._timed_carry(scene, res, "carry")
                    self.stats["followed"] += 1
                except MotionPlanningError:
                    hit = None
                self.cache[k] = hit
                self.stats["motion_time_s"] += time.perf_counter() - t
            out.append(hit)
        return out


class _Builder:
    """Appends segments, keeping the current configuration; motions get joint paths."""

    def __init__(self, pb: Problem, motions: _Motions):
        self.pb = pb
        self.params = pb.params
        self.motions = motions
        self.current: Configuration = pb.initial
        self.segments: list[Segment] = []

    def mark(self):
        return self.current, len(self.segments)

    def rollback(self, mark) -> None:
        self.current, n = mark
        del self.segments[n:]

    def _tcp(self, arm: str, q) -> np.ndarray:
        return (self.pb.workcell.X_WBase[arm] @ kinematics.forward_kinematics(q))[:3, 3]

    def _nominal(self, kind: str, prev: Configuration, config: Configuration) -> float:
        p = self.params
        if kind == "carry":
            dp = np.linalg.norm(config.X_WB[:3, 3] - prev.X_WB[:3, 3])
            R = prev.X_WB[:3, :3].T @ config.X_WB[:3, :3]
            angle = np.arccos(np.clip(0.5 * (np.trace(R) - 1.0), -1.0, 1.0))
            return max(p.min_motion_s, dp / p.carry_speed_m_s, angle / p.carry_rot_speed_rad_s)
        d = max(np.linalg.norm(self._tcp(a, config.q[a]) - self._tcp(a, prev.q[a])) for a in ARMS)
        return max(p.min_motion_s, d / p.reach_speed_m_s)

    def add(self, kind: str, config: Configuration, *, operations=(), duration=None,
            intermediate=False, certificates=None, path=None) -> Segment:  # fmt: skip
        from bimanual.planners.ours import certify

        prev = self.current
        if duration is None:
            if path is not None:
                duration = float(path["t"][-1])
            elif kind in ("carry", "reach"):
                duration = self._nominal(kind, prev, config)
            else:
                duration = self.params.gripper_s
        stability = (
            certificates if certificates is not None else [certify(config, self.pb.workcell)]
        )
        seg = Segment(
            X_WB=np.asarray(config.X_WB, float).copy(),
            grasp=dict(config.grasp),
            q={a: np.asarray(config.q[a], float).copy() for a in ARMS},
            stability=stability,
            kind=kind,
            operations=list(operations),
            duration_s=float(duration),
            intermediate=intermediate,
            path=path,
        )
        self.segments.append(seg)
        self.current = seg
        return seg

    def _path(self, kind: str, goal: Configuration, arm: str | None = None):
        if not self.params.joint_paths:
            return None
        try:
            return self.motions.plan(kind, self.current, goal, arm)
        except MotionPlanningError as e:
            raise TransitionFailed(str(e)) from None

    def reach(self, arm: str, q_arm, intermediate: bool) -> None:
        cur = self.current
        q = {a: np.asarray(cur.q[a], float) for a in ARMS}
        q[arm] = np.asarray(q_arm, float)
        if np.allclose(cur.q[arm], q[arm], atol=1e-12, rtol=0):
            return
        goal = Configuration(cur.X_WB, dict(cur.grasp), q)
        self.add("reach", goal, intermediate=intermediate, path=self._path("reach", goal, arm))

    def carry(self, config: Configuration, intermediate: bool, certificates=None,
              path=None) -> None:  # fmt: skip
        """Carry to ``config`` (same grasps; free arms already at their joints) along
        ``path`` (default: planned)."""
        cur = self.current
        same = np.allclose(cur.X_WB, config.X_WB, atol=1e-12, rtol=0) and all(
            np.allclose(cur.q[a], config.q[a], atol=1e-12, rtol=0) for a in ARMS
        )
        if same:
            return
        if path is None:
            path = self._path("carry", config)
        self.add("carry", config, intermediate=intermediate, certificates=certificates, path=path)

    def release(self, arm: str, intermediate: bool, certificate=None) -> None:
        cur = self.current
        grasp = dict(cur.grasp)
        grasp[arm] = None
        self.add("release", Configuration(cur.X_WB, grasp, dict(cur.q)), intermediate=intermediate,
                 certificates=None if certificate is None else [certificate])  # fmt: skip

    def grasp(self, arm: str, grasp: ArmGrasp, intermediate: bool, certificate=None) -> None:
        cur = self.current
        g = dict(cur.grasp)
        g[arm] = grasp
        self.add("grasp", Configuration(cur.X_WB, g, dict(cur.q)), intermediate=intermediate,
                 certificates=None if certificate is None else [certificate])  # fmt: skip


# ---------------------------------------------------------------------------------------
# Transitions
# ---------------------------------------------------------------------------------------


class _Transitions:
    """Transitions between configurations through random one-arm intermediates."""

    def __init__(self, pb: Problem, motions: _Motions):
        from bimanual.core.intersections import IntersectionParams

        self.pb = pb
        self.motions = motions
        self.params = pb.params
        # The random holds keep the baseline's own clearance rule: the board as far from
        # the static boxes as every other body (our planner's board_clearance is its own),
        # and none of the checks our planner's joint paths need (pre-grasp, IK floors).
        self.iparams = pb.params.intersections or IntersectionParams(
            board_clearance=0.0, seed_tilt=SEED_TILT_RAD, pregrasp_m=0.0,
            limit_floor_rad=0.0, sigma_floor=0.0,
        )  # fmt: skip
        self.cache: dict[str, list] = {}
        self.no_hold: set[str] = set()  # searches where the holder alone never held
        self.stats = {"intermediate_searches": 0, "intermediate_poses_drawn": 0}

    # Checks -----------------------------------------------------------------------------

    def ik_near(self, arm: str, X_WB, X_BG, q_ref) -> np.ndarray | None:
        X = np.linalg.inv(self.pb.workcell.X_WBase[arm]) @ X_WB @ X_BG
        return nearest_ik(X, q_ref, self.pb.ctx.q7_samples, self.params.q7_window_rad)

    def hold(self, X_WB, grasp: dict, q: dict, parked=(), margin=None, min_margin=None):
        """The gravity certificate of a hold if it is collision-free and stable with
        ``u <= 1 - min_margin`` (default the intersection margin); else None."""
        from bimanual.planners.ours import certify

        wc = self.pb.workcell
        margin = self.iparams.collision_margin if margin is None else margin
        limit = 1.0 - (self.iparams.margin if min_margin is None else min_margin)
        config = Configuration(np.asarray(X_WB, float), dict(grasp), dict(q))
        holders = config.holding()
        if not holders:
            return None
        w = tuple(float(self.pb.task.board.size_m[2]) if grasp[a] is not None
                  else OPEN_FINGER_OPENING for a in ARMS)  # fmt: skip
        held = tuple(a for a in ARMS if a in holders or a in parked)
        if wc.collision.in_collision(q["left"], q["right"], config.X_WB, held_by=held,
                                     finger_openings=w, margin=margin):  # fmt: skip
            return None
        cert = certify(config, wc)
        return cert if cert.u <= limit else None

    # Random intermediates ---------------------------------------------------------------

    def intermediates(self, cur: Configuration, holder: str, g_h: ArmGrasp,
                      before: ArmGrasp | None, after: ArmGrasp | None,
                      toward: Configuration | None = None) -> list[dict]:  # fmt: skip
        """Up to ``intermediate_tries`` feasible random intermediates (module docstring),
        in the order drawn; each a dict of the joints and certificates of its holds.
        ``toward``: the configuration the transition ends in, if it holds (g_h, after)."""
        from bimanual.core.intersections import (
            balanced_seeds,
            evaluate_sequence,
            transition_steps,
        )

        other = _other(holder)
        ids = ",".join("-" if g is None else g.id for g in (g_h, before, after))
        end = () if toward is None else (toward.X_WB, toward.q["left"], toward.q["right"])
        key = _key(holder, ids, cur.X_WB, cur.q["left"], cur.q["right"], *end)
        if key in self.cache:
            return self.cache[key]
        self.stats["intermediate_searches"] += 1
        rng = np.random.default_rng([self.pb.seed, 3, zlib.crc32(key.encode())])
        ctx, ip = self.pb.ctx, self.iparams
        gh, gb, ga = grasp_of(g_h), grasp_of(before), grasp_of(after)
        steps = transition_steps(holder, gh, gb, ga)
        poses = []
        alone_somewhere = False
        for _ in range(self.params.intermediate_rounds):
            X = balanced_seeds(ctx, cur.X_WB, gh, self.params.intermediate_samples, ip, rng)
            self.stats["intermediate_poses_drawn"] += len(X)
            poses = X[evaluate_sequence(ctx, X, steps, cur.q, ip)]
            if len(poses):
                break
            alone_somewhere |= bool(evaluate_sequence(ctx, X, steps[:-1] if ga else steps,
                                                      cur.q, ip).any())  # fmt: skip
        if not len(poses) and not alone_somewhere:
            self.no_hold.add(key)
        found: list[dict] = []
        tries = self.params.intermediate_tries
        if self.params.joint_paths and len(poses):  # poses whose carry can be followed first
            some = poses[: self.params.follow_attempts]
            for X, followed in zip(some, self.motions.follow(cur, some), strict=True):
                if followed is None:
                    continue
                sol = self._joints_at(X, cur, holder, other, g_h, before, after, followed,
                                      toward)  # fmt: skip
                if sol is not None:
                    found.append(sol)
                    if len(found) >= tries:
                        break
        if self.params.joint_paths and not found:  # carries by followed-carry trees
            for X in poses[: self.params.tree_attempts]:
                grown = self.motions.tree(cur, X)
                if grown is None:
                    continue
                sol = self._joints_at(X, cur, holder, other, g_h, before, after, grown, toward)
                if sol is not None:
                    found.append(sol)
        if not found:  # the nearest joints at the pose, the carry by the RRT
            for X in poses:
                sol = self._joints_at(X, cur, holder, other, g_h, before, after, None, toward)
                if sol is not None:
                    found.append(sol)
                    if len(found) >= tries:
                        break
        self.cache[key] = found
        return found

    def _joints_at(self, X, cur, holder, other, g_h, before, after, followed,
                   toward=None) -> dict | None:  # fmt: skip
        """Joints that follow the current ones at pose X and the certificates of the
        transition's holds there, or None if a hold fails. With ``followed`` (the carry
        with the board moving straight to X, and its end joints) the joints are where it
        arrives; else the IK solutions nearest to the current joints. The regrasping
        arm's new joints: where the followed carry from ``toward`` back to X brings it (so
        that the carry on to ``toward`` can retrace it), else the most dexterous IK
        solution near its old joints."""
        carry_path = None
        if followed is not None:
            carry_path, q_end = followed
            q_h, q_b = q_end[holder], q_end[other]
        else:
            q_h = self.ik_near(holder, X, g_h.X_BG, cur.q[holder])
            if q_h is None:
                return None
            if before is not None:
                q_b = self.ik_near(other, X, before.X_BG, cur.q[other])
                if q_b is None:
                    return None
            else:
                q_b = np.asarray(cur.q[other], float)
        if after is not None:
            q_a = None
            if self.params.joint_paths and toward is not None:
                back = self.motions.follow(toward, X[None])[0]
                if back is not None:
                    q_a = back[1][other]
            if q_a is None:
                X_B = np.linalg.inv(self.pb.workcell.X_WBase[other]) @ X @ after.X_BG
                q_a, ok = kinematics.best_ik(X_B, self.pb.ctx.q7_samples, q_b)
                if not ok:
                    return None
        else:
            q_a = PARK.copy()
        qs = lambda qo: {holder: q_h, other: qo}  # noqa: E731
        certs = {}
        if before is not None:
            certs["both_before"] = self.hold(X, {holder: g_h, other: before}, qs(q_b))
            if certs["both_before"] is None:
                return None
        alone = {holder: g_h, other: None}
        certs["alone"] = self.hold(X, alone, qs(q_b), parked=(other,) if before else ())
        if certs["alone"] is None:
            return None
        if after is not None:
            certs["both_after"] = self.hold(X, {holder: g_h, other: after}, qs(q_a))
            if certs["both_after"] is None:
                return None
        else:
            certs["parked"] = self.hold(X, alone, qs(q_a))
            if certs["parked"] is None:
                return None
        return {"X_WB": np.asarray(X, float), "q_h": q_h, "q_before": q_b, "q_after": q_a,
                "certs": certs, "path": carry_path}  # fmt: skip

    # Steps ------------------------------------------------------------------------------

    def single(self, b: _Builder, holder: str, g_h: ArmGrasp, before, after,
               toward: Configuration | None = None) -> None:  # fmt: skip
        """The other arm goes from grasp ``before`` to ``after`` while ``holder`` holds
        alone at a random intermediate (carry, release, reach, grasp)."""
        other = _other(holder)
        cur = b.current
        options = self.intermediates(cur, holder, g_h, before, after, toward)
        if not options:
            ids = ",".join("-" if g is None else g.id for g in (g_h, before, after))
            end = () if toward is None else (toward.X_WB, toward.q["left"], toward.q["right"])
            key = _key(holder, ids, cur.X_WB, cur.q["left"], cur.q["right"], *end)
            raise TransitionFailed(
                f"no random one-arm hold of the {holder} arm with {g_h.id}",
                (holder, g_h.id) if key in self.no_hold else None,
            )
        errors = []
        for opt in options:
            mark = b.mark()
            try:
                self._apply(b, holder, other, g_h, before, after, opt)
                return
            except TransitionFailed as e:
                errors.append(str(e))
                b.rollback(mark)
        raise TransitionFailed("; ".join(errors))

    def _apply(self, b: _Builder, holder, other, g_h, before, after, opt) -> None:
        X, certs = opt["X_WB"], opt["certs"]
        cur = b.current
        grasp = {holder: g_h, other: before}
        if before is not None:
            target = Configuration(X, grasp, {holder: opt["q_h"], other: opt["q_before"]})
            b.carry(target, True, [certs["both_before"]], path=opt["path"])
            b.release(other, True, certs["alone"])
        else:
            target = Configuration(X, dict(cur.grasp), {holder: opt["q_h"], other: cur.q[other]})
            b.carry(target, True, [certs["alone"]], path=opt["path"])
        if after is not None:
            b.reach(other, opt["q_after"], True)
            b.grasp(other, after, True, certs["both_after"])
        else:
            b.reach(other, opt["q_after"], True)

    def to(self, b: _Builder, target: Configuration, run_ops: list) -> list[Certificate]:
        """Appends the transition from the current configuration to ``target`` and
        returns the certificates of the operations ``run_ops`` (index, op) there."""
        cur = b.current
        changed = [
            a for a in ARMS if cur.grasp_ids()[ARMS.index(a)] != target.grasp_ids()[ARMS.index(a)]
        ]
        if len(changed) == 1:
            arm = changed[0]
            holder = _other(arm)
            if cur.grasp[holder] is None:
                raise TransitionFailed("the arm that keeps its grasp does not hold the board")
            self.single(b, holder, cur.grasp[holder], cur.grasp[arm], target.grasp[arm], target)
        elif len(changed) == 2:
            self._double(b, cur, target)
        return self.arrive(b, target, run_ops)

    def _double(self, b: _Builder, cur: Configuration, target: Configuration) -> None:
        errors = []
        for first in ("right", "left"):
            holder = _other(first)
            mark = b.mark()
            try:
                if cur.grasp[holder] is None:
                    raise TransitionFailed(f"the {holder} arm holds nothing")
                self.single(b, holder, cur.grasp[holder], cur.grasp[first], target.grasp[first])
                if target.grasp[first] is None:
                    raise TransitionFailed(f"the {first} arm holds nothing")
                self.single(b, first, target.grasp[first], cur.grasp[holder],
                            target.grasp[holder], target)  # fmt: skip
                return
            except TransitionFailed as e:
                errors.append(str(e))
                b.rollback(mark)
        raise TransitionFailed("; ".join(errors))

    def arrive(self, b: _Builder, target: Configuration, run_ops: list) -> list[Certificate]:
        """Free arms to their place, then the carry to the target's pose (module
        docstring); returns the operations' certificates (None: the candidate's)."""
        from bimanual.planners.ours import certify

        pb = self.pb
        for a in ARMS:
            if target.grasp[a] is None:
                b.reach(a, target.q[a], False)
        cur = b.current
        holders = target.holding()
        w = tuple(float(pb.task.board.size_m[2]) if a in holders else OPEN_FINGER_OPENING
                  for a in ARMS)  # fmt: skip
        options = []  # (configuration, certificates or None for the candidate's, path)

        def certified(q: dict):
            alt = Configuration(target.X_WB, dict(target.grasp), q)
            if pb.workcell.collision.in_collision(
                q["left"], q["right"], alt.X_WB, held_by=holders, finger_openings=w,
                margin=self.params.hold_collision_margin_m,
            ):  # fmt: skip
                return None
            certs = [certify(alt, pb.workcell, op) for _, op in run_ops]
            if all(c.u <= 1.0 - pb.params.candidates.stability_margin for c in certs):
                return alt, certs
            return None

        if self.params.joint_paths:
            followed = self.motions.follow(cur, target.X_WB[None])[0]
            if followed is None:
                followed = self.motions.tree(cur, target.X_WB)
            if followed is not None:
                path, q_end = followed
                got = certified({a: q_end[a] if a in holders else target.q[a] for a in ARMS})
                if got is not None:
                    options.append((*got, path))
            near = {a: self.ik_near(a, target.X_WB, target.grasp[a].X_BG, cur.q[a])
                    for a in holders}  # fmt: skip
            if all(v is not None for v in near.values()) and any(
                np.max(np.abs(near[a] - target.q[a])) > 1e-9 for a in holders
            ):
                got = certified({a: near.get(a, target.q[a]) for a in ARMS})
                if got is not None:
                    options.append((*got, None))
        options.append((target, None, None))
        errors = []
        for config, certs, path in options:
            mark = b.mark()
            try:
                b.carry(config, False, path=path)
                return certs
            except TransitionFailed as e:
                errors.append(str(e))
                b.rollback(mark)
        raise TransitionFailed("; ".join(errors))


# ---------------------------------------------------------------------------------------
# Running a baseline
# ---------------------------------------------------------------------------------------

# A chooser: (problem, stable (M, N) bool) -> one candidate index per operation.
Chooser = Callable[[Problem, np.ndarray], list[int]]


def run(pb: Problem, choose: Chooser, name: str, online: bool) -> Plan:
    """Builds the plan of the path ``choose`` picks, pruning failed targets and choosing
    again (module docstring, step 5)."""
    params, cs, ops = pb.params, pb.cs, pb.ops
    stable = cs.stable.copy()
    motions = _Motions(pb)
    transitions = _Transitions(pb, motions)
    pruned: list[list[int]] = []
    replans = 0
    while True:
        try:
            path = choose(pb, stable)
        except NoPathError as e:
            raise NoPlanError(f"no plan: {e}") from None
        b = _Builder(pb, motions)
        failed = None
        m = 0
        while m < len(ops):
            n = path[m]
            end = m + 1  # the run of operations done at this configuration
            while end < len(ops) and path[end] == n:
                end += 1
            run_ops = [(h, ops[h]) for h in range(m, end)]
            certs = None
            if not (m == 0 and n == 0):  # else the initial configuration: nothing moves
                try:
                    certs = transitions.to(b, candidate_configuration(cs, n), run_ops)
                except TransitionFailed as e:
                    failed = (m, n, str(e), e.no_hold, b.current)
                    break
            if certs is None:  # the candidate's own joints
                certs = [candidate_certificate(cs, h, n, op.id) for h, op in run_ops]
            b.add("operate", b.current, operations=[op.id for _, op in run_ops],
                  duration=sum(op.duration_s for _, op in run_ops), certificates=certs)  # fmt: skip
            m = end
        if failed is None:
            break
        m, n, reason, no_hold, source = failed
        same = (cs.g_left == cs.g_left[n]) & (cs.g_right == cs.g_right[n])
        if no_hold is not None and source.grasp[no_hold[0]] is not None:
            # The holder cannot hold alone from this source: no target that keeps its
            # grasp and changes the other arm's can be reached (the search would draw
            # the same kind of poses for each).
            holder, gid = no_hold
            other = _other(holder)
            g_of = {"left": cs.g_left, "right": cs.g_right}
            ids = np.array([g.id for g in cs.grasps] + [""])
            keeps = ids[g_of[holder]] == gid
            src_other = "" if source.grasp[other] is None else source.grasp[other].id
            same |= keeps & (ids[g_of[other]] != src_other)
        idx = np.flatnonzero(stable[m] & same)
        stable[m, idx] = False
        pruned.extend([int(m), int(i)] for i in idx)
        replans += 1
        if replans > params.max_replans or not stable[m].any():
            raise NoPlanError(
                f"operation {ops[m].id!r}: no transition to a stable configuration found "
                f"({reason})",
                ops[m].id,
            )
    planning_time = time.perf_counter() - pb.t0
    wc = pb.workcell
    plan = Plan(
        task=pb.task,
        X_WBase={a: wc.X_WBase[a].copy() for a in ARMS},
        w_min=wc.gripper.wrench_box()[0],
        w_max=wc.gripper.wrench_box()[1],
        tau_max=wc.tau_max.copy(),
        initial=pb.initial,
        segments=b.segments,
        planner={
            "name": name,
            "online": bool(online),
            "seed": int(pb.seed),
            "params": params.to_json(),
        },  # fmt: skip
    )
    nodes = cs.node_set()
    from bimanual.core.graph import regrasps as count_regrasps

    seq = np.array([0, *path])
    plan.stats = {
        "regrasps": plan.regrasps(),
        "intermediates": plan.intermediates(),
        "planning_time_s": planning_time,
        "candidate_time_s": pb.candidate_time_s,
        "worst_utilisation": plan.worst_utilisation(),
        "graph_regrasps": int(count_regrasps(nodes, seq[:-1], seq[1:]).sum()),
        "candidates": cs.counts,
        "replans": replans,
        "pruned": pruned,
        "path_nodes": [int(n) for n in path],
        **{f"motion_{k}" if not k.startswith("motion") else k: v
           for k, v in motions.stats.items()},
        **transitions.stats,
    }  # fmt: skip
    return plan


def _minimal(pb: Problem, stable: np.ndarray) -> list[int]:
    return shortest_path(pb.cs.node_set(), [np.flatnonzero(r) for r in stable], 0).nodes


def _greedy(pb: Problem, stable: np.ndarray) -> list[int]:
    return greedy_path(pb.cs.node_set(), [np.flatnonzero(r) for r in stable], 0).nodes


def plan_task(
    task: Task,
    scenario=None,
    *,
    seed: int = 0,
    online: bool = False,
    params: BaselineParams | None = None,
) -> Plan:
    """Plans ``task`` with the Minimal Regrasp baseline (module docstring).

    Args:
        task: the operations.
        scenario: the workcell (default: the shipped scenario ``Default``).
        seed: seed of every random choice (candidates, intermediates, RRTs).
        online: operations revealed one at a time (the greedy search instead of the
            global one; the plan is then the Greedy baseline's).
        params: :class:`BaselineParams`.

    Raises:
        NoPlanError: an operation that no candidate resists, or one that no transition
            reaches.
    """
    params = BaselineParams() if params is None else params
    pb = prepare(task, scenario, params, seed)
    return run(pb, _greedy if online else _minimal, "minimal-regrasp", online)
