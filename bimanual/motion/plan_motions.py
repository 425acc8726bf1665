"""The motions of a plan, made executable: every carry and reach as a timed joint path.

A planner chooses configurations (board poses, grasps); :func:`plan_motions` turns the
moves between them into what the arms will do:

1. **Task-space paths**, which do not depend on the joints (:mod:`bimanual.motion.paths`):
   a carry's board follows the imitation path, turning about its origin, lifted by the
   smallest bell that keeps it clear of the static boxes (:func:`board_path`; between
   two poses one path, the reverse of the other order's); a reach backs the open hand off
   its released grasp along the approach axis, goes to the pre-grasp pose and moves in
   (:func:`reach_path`; the longest straight retreat and approaches the arm can follow,
   and never none: a hand that came from free space straight onto its grasp would sweep
   its fingers through the board's edge between two samples).
   Paths are sampled about ``sample_m`` and ``sample_rad`` apart.
2. **Joint paths** (:func:`bimanual.motion.redundancy.resolve_chain`): per arm, one chain
   through all its motions in the plan, so that the joints one motion ends at are those
   the next one starts from; the initial joints are chosen too. A carry's TCP path and a
   reach's retreat and approach are followed exactly; the middle of a reach is free
   space, a *jump* in the chain (any joints at its two ends connect; the squared joint
   distance is a cost), made afterwards between the joints the chain chose: the
   imitation path of the TCP (either way round when the hand turns by more than
   ``turn_alternatives_rad``, with a detour along the board's normal that keeps the open
   hand clear of the board and the boxes) when a joint path along it connects them,
   else the joints moving straight (its TCP path their forward kinematics), else a
   joint-space RRT-Connect around the obstacles (OMPL, :func:`bimanual.core.rrt.
   plan_path`, seeded by the segment). The IK grid of every chain also holds the q7 of
   the planner's own configurations (``q7_extra`` of :func:`bimanual.motion.redundancy.
   resolve_chain`), so a tight configuration found between the grid's values stays a
   node. Node checks,
   lazily: collisions in the workcell's sphere model (the arm itself, the static boxes,
   the board except for a gripper at it, and the other arm once its chain is known) and
   the stability of every hold the arm's joints are in until its next motion (the
   stability LP with their torques, :func:`bimanual.core.stability.
   check_stability_batch`). Before the chains, every followed part is checked alone
   with free ends (no collisions; cached), and every *stretch* of each arm (what it does
   between two free-space moves: the approach into a grasp, the carries while it holds,
   the retreat from the release) as one path with the node checks except the other arm
   (:func:`motions_alone`, the planner's edge check), so that a plan's impossible
   motions are named at once; the carries' pivots the stretches pass with are where
   the chains start.
3. **Timing**: each motion lasts the shortest time (at least ``min_motion_s``) that keeps
   every TCP within ``max_tcp_speed_m_s`` and ``max_tcp_rate_rad_s`` and every joint within
   ``joint_speed_scale`` of the Panda's velocity limits; the samples keep the paths' own
   timing law (rest to rest per part).

The segments then carry their joint paths (``Segment.path``: both arms, at the samples'
times), their end joints, and certificates at those joints. The simulation tracks these
paths: their forward kinematics is the task-space path at every sample (to rounding).

:class:`MotionFailure` lists the segments and arms without a joint path, and why
(:class:`bimanual.motion.redundancy.NoJointPath`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from ..core import kinematics, panda
from ..core.collision import Box, WorkcellCollisionModel
from ..core.demonstrations import minimum_jerk
from ..core.plan import ARMS, ArmGrasp, Certificate, Configuration, Segment
from ..core.stability import check_stability_batch
from .paths import (
    PathOptions,
    SampledPath,
    board_clearance,
    board_samples,
    default_promp,
    hand_clearance,
    imitation_samples,
    rotation_angle,
    straight_samples,
    with_offset,
)
from .redundancy import (
    RZ_PI,
    NoJointPath,
    Piece,
    RedundancyParams,
    flipped,
    margins,
    resolve_chain,
)

OPEN_OPENING_M = 2.0 * panda.FINGER_TRAVEL


@dataclass(frozen=True)
class MotionParams:
    """Parameters of :func:`plan_motions` (module docstring).

    Attributes:
        redundancy: the redundancy resolution's (:class:`RedundancyParams`).
        paths: the task-space paths' (lift, detour, approach distance, clearance).
        sample_m, sample_rad: largest TCP (and board) translation [m] and rotation [rad]
            between two samples of a joint path.
        min_samples: fewest samples of a followed path.
        turn_alternatives_rad: a reaching hand that turns by more than this gets both
            ways round.
        collision_margin_m: least signed distance of the checked pairs [m].
        stability_limit: largest utilisation u of a hold at the chosen joints: 0.95,
            the one-arm intermediates' margin (``IntersectionParams.margin``) for every
            hold, since the simulated holds carry a few per cent more than the static
            certificate (measured: a two-arm hold certified at 0.987 carried 1.029 of its
            wrench box after the carry into it; one-arm holds at 0.93-0.95 carried
            0.95-0.96).
        max_tcp_speed_m_s, max_tcp_rate_rad_s: TCP speed limits of the timing.
        joint_speed_scale: joint speed limit, as a fraction of the Panda's.
        joint_acceleration_scale: joint acceleration limit of a path's timing (its
            finite differences, as the plan checker measures them), as a fraction of the
            Panda's: the demo's plan had a reach at 1.33 of the limit, which the checker
            refused (``simulate --plan``); the QP may use half (``QPParams.
            acceleration_scale``).
        min_motion_s, max_motion_s: shortest and longest motion [s].
        pivot_rounds: rounds of turning failing carries about their next pivot
            (:func:`carry_pivots`).
        reach_rounds: rounds of choosing a reach's end joints anew when no free-space
            path joins the ones chosen.
        middle_sigma_floor: a reach's free-space middle whose smallest singular value of
            the TCP Jacobian drops below this (or below its ends', if lower) is not
            taken: the simulation tracks the TCP path, and through a near-singular wrist
            it falls behind (measured: drilling seed 4's first reach turned the wrist
            through sigma_min 0.014, and the QP held the hand up to 62 mm off its path
            for 1.1 s; with the floor the chain chose other ends). The last of the
            ``reach_rounds`` takes such a middle all the same: with the floor as a hard
            rule, combined seed 0 (the demo) had no plan.
    """

    redundancy: RedundancyParams = field(default_factory=RedundancyParams)
    paths: PathOptions = field(default_factory=PathOptions)
    sample_m: float = 0.012
    sample_rad: float = 0.04
    min_samples: int = 8
    turn_alternatives_rad: float = 2.0
    collision_margin_m: float = 0.01
    stability_limit: float = 0.95
    max_tcp_speed_m_s: float = 0.3
    max_tcp_rate_rad_s: float = 1.0
    joint_speed_scale: float = 0.35
    joint_acceleration_scale: float = 0.5
    min_motion_s: float = 1.0
    max_motion_s: float = 30.0
    reach_rounds: int = 4
    pivot_rounds: int = 6
    middle_sigma_floor: float = 0.05

    def __post_init__(self) -> None:
        for name in ("sample_m", "sample_rad", "max_tcp_speed_m_s", "max_tcp_rate_rad_s",
                     "joint_speed_scale", "joint_acceleration_scale", "min_motion_s",
                     "max_motion_s"):  # fmt: skip
            if not getattr(self, name) > 0.0:
                raise ValueError(f"MotionParams.{name} must be positive")
        if self.min_samples < 2 or self.reach_rounds < 0:
            raise ValueError("MotionParams.min_samples must be >= 2, reach_rounds >= 0")
        if not (np.isfinite(self.middle_sigma_floor) and self.middle_sigma_floor >= 0.0):
            raise ValueError(
                f"MotionParams.middle_sigma_floor must be >= 0, got {self.middle_sigma_floor}"
            )


class MotionFailure(Exception):
    """Motions of a plan without an executable joint path.

    Attributes:
        failures: (segment, arm, reason) of each (segment -1: the initial configuration).
        segment, arm, reason: the first of them.
    """

    def __init__(self, failures: Sequence[tuple[int, str, str]]):
        self.failures = [(int(k), a, r) for k, a, r in failures]
        self.segment, self.arm, self.reason = self.failures[0]
        more = f" (and {len(self.failures) - 1} more)" if len(self.failures) > 1 else ""
        super().__init__(self.reason + more)


# Task-space paths ---------------------------------------------------------------------


@dataclass
class CarryShape:
    """A carry's task-space path at unit duration.

    Attributes:
        arms: the holding arms.
        X_WB: board poses at the samples (n, 4, 4).
        tau: the samples' times (n,), 0 to 1.
        X_WG: per holding arm, its TCP poses (n, 4, 4) (world).
        speed: (largest TCP speed [m/s], largest angular speed [rad/s]) at unit duration.
    """

    arms: tuple[str, ...]
    X_WB: np.ndarray
    tau: np.ndarray
    X_WG: dict[str, np.ndarray]
    speed: tuple[float, float]

    kind = "carry"


@dataclass
class ReachShape:
    """A reach's task-space parts (module docstring).

    Attributes:
        arm: the reaching arm.
        X_WB: the board's pose (4, 4) (it stands still).
        retreat: TCP poses (n, 4, 4) backing off the released grasp (first: the grasp),
            or None.
        approaches: alternative straight approaches into the next grasp, (n_i, 4, 4) each
            ending at the grasp (the longest first; the grasp pose alone only without an
            approach distance), or None when the reach parks the arm.
        t_straight: nominal duration of the retreat and of the approach [s].
        park: the joints the reach ends at when it parks the arm (7,), else None.
        middle_inputs: what the middles are made from (:meth:`middles`).
    """

    arm: str
    X_WB: np.ndarray
    retreat: np.ndarray | None
    approaches: list[np.ndarray] | None
    t_straight: float
    park: np.ndarray | None = None
    middle_inputs: tuple = ()
    _middles: dict = field(default_factory=dict, repr=False)

    kind = "reach"

    @property
    def arms(self) -> tuple[str, ...]:
        return (self.arm,)

    def middle_ends(self, alternative: int) -> tuple[np.ndarray, np.ndarray]:
        """The TCP poses (4, 4) where the middle starts (the retreat's end) and ends (the
        start of approach ``alternative``, or the parking pose)."""
        X_a = self.middle_inputs[1]
        if self.approaches is None:
            return X_a, self.middle_inputs[2]
        return X_a, self.approaches[alternative][0]

    def middles(self, alternative: int, flips: tuple[bool, bool] = (False, False)
                ) -> list[SampledPath]:  # fmt: skip
        """The imitation paths (dense, at nominal duration) of the middle before approach
        ``alternative``, one per way round the hand turns, each with the detour that keeps
        the open hand clear of the board and the boxes (computed once); ``flips``: the
        hand turned half a turn about its approach axis at the start, the end."""
        key = (alternative, *flips)
        if key not in self._middles:
            promp, _, _, boxes, options, params = self.middle_inputs
            X_a, X_b = self.middle_ends(alternative)
            X_a = X_a @ RZ_PI if flips[0] else X_a
            X_b = X_b @ RZ_PI if flips[1] else X_b
            theta = rotation_angle(X_a[:3, :3].T @ X_b[:3, :3])
            turns = [theta] if theta <= params.turn_alternatives_rad else [theta, theta - 2 * np.pi]
            length = float(np.linalg.norm(X_b[:3, 3] - X_a[:3, 3]))
            t_mid = max(1.0, length / 0.15, abs(theta) / 0.5)
            out = []
            for turn in turns:
                middle = imitation_samples(promp, X_a, X_b, t_mid, options, turn)
                detour = _reach_detour(middle, boxes, self.X_WB[:3, 2], options)
                out.append(with_offset(middle, detour) if np.any(detour) else middle)
            self._middles[key] = out
        return self._middles[key]


def _pick_samples(X_list: Sequence[np.ndarray], params: MotionParams) -> np.ndarray:
    """Indices into dense paths (each (N, 4, 4), one per frame that must be sampled) such
    that between consecutive picks no frame moves by more than about ``sample_m`` or
    turns by more than ``sample_rad`` (first and last included)."""
    N = len(X_list[0])
    steps = np.zeros(N - 1)
    for X in X_list:
        dp = np.linalg.norm(np.diff(X[:, :3, 3], axis=0), axis=1) / params.sample_m
        R = np.einsum("nji,njk->nik", X[:-1, :3, :3], X[1:, :3, :3])
        c = np.clip(0.5 * (np.trace(R, axis1=1, axis2=2) - 1.0), -1.0, 1.0)
        steps = np.maximum(steps, np.maximum(dp, np.arccos(c) / params.sample_rad))
    s = np.r_[0.0, np.cumsum(steps)]
    n = max(params.min_samples, int(np.ceil(s[-1])) + 1)
    targets = np.linspace(0.0, s[-1], n)
    return np.unique(np.r_[0, np.searchsorted(s, targets[1:-1]), N - 1])


def _bell(tau: np.ndarray) -> np.ndarray:
    return 64.0 * tau**3 * (1.0 - tau) ** 3


def _lift_for(X_WB_dense, board_size, boxes, options: PathOptions, X_start, X_goal) -> float:
    """The smallest lift (a multiple of ``lift_step_m``, at most ``max_lift_m``) of a dense
    board path, by the bell of its progress, with which it keeps ``board_clearance_m``
    from the boxes (or as much as its ends have); if none does, the lift of the largest
    clearance. Lifts are tried in small batches, smallest first."""
    n = len(X_WB_dense)
    bell = _bell(np.linspace(0.0, 1.0, n))
    ends = board_clearance(np.stack([X_start, X_goal]), board_size, list(boxes))
    need = min(options.board_clearance_m, float(ends.min())) - 1e-6
    lifts = np.arange(0.0, options.max_lift_m + 1e-9, options.lift_step_m)
    worst = np.full(len(lifts), -np.inf)
    for i in range(0, len(lifts), 4):
        h = lifts[i : i + 4]
        X = np.repeat(X_WB_dense[None], len(h), axis=0)
        X[:, :, 2, 3] += h[:, None] * bell[None, :]
        d = board_clearance(X.reshape(-1, 4, 4), board_size, list(boxes)).reshape(len(h), n)
        worst[i : i + len(h)] = d.min(axis=1)
        ok = np.flatnonzero(worst[i : i + len(h)] >= need)
        if len(ok):
            return float(h[ok[0]])
    return float(lifts[int(np.argmax(worst))])


def board_path(
    promp,
    X_WB_start: np.ndarray,
    X_WB_goal: np.ndarray,
    boxes: Sequence[Box],
    board_size: np.ndarray,
    params: MotionParams,
    cache: dict | None = None,
    pivot_B: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, tuple[float, float]]:
    """A carry's board path: (poses (n, 4, 4), times (n,) from 0 to 1, (largest speed of a
    board corner [m/s], largest angular speed [rad/s]) at unit duration). Its origin follows
    the imitation path of its translation, the board turning about it the shorter way
    (:func:`bimanual.motion.paths.board_samples`), lifted by the smallest bell that keeps
    it clear of ``boxes``; sampled so that no corner moves by more than about
    ``sample_m`` nor the board turns by more than ``sample_rad`` between samples.

    The path between two poses is made for one order of them (the one whose bytes come
    first) and the other order is its reverse, so the carry out of an intermediate back
    to the pose it was carried in from retraces the carry in: an arm that held on through
    both can follow its joints back (the imitation paths of the two orders differ by up
    to 0.2 m, and in most such pairs tried no joint path followed both)."""
    cache = {} if cache is None else cache
    a, b = _key(X_WB_start), _key(X_WB_goal)
    flip = a > b
    p_B = np.zeros(3) if pivot_B is None else np.asarray(pivot_B, dtype=float)
    key = ("board_path", params, a if not flip else b, b if not flip else a, _key(p_B))
    if key not in cache:
        X0, X1 = (X_WB_goal, X_WB_start) if flip else (X_WB_start, X_WB_goal)
        options = params.paths
        # The pivot's frame (the board's, moved to p_B) on the imitation path.
        T_BP = np.eye(4)
        T_BP[:3, 3] = p_B
        base = board_samples(promp, X0 @ T_BP, X1 @ T_BP, 1.0, options, 0.0)
        X = base.X @ np.linalg.inv(T_BP)
        V = base.V.copy()  # [w; v] of the pivot: the board origin's v = v_P + w x (o - p)
        V[:, 3:] += np.cross(V[:, :3], X[:, :3, 3] - base.X[:, :3, 3])
        lift = _lift_for(X, board_size, boxes, options, X0, X1)
        tau = base.t / base.t[-1]
        X[:, 2, 3] += lift * _bell(tau)
        V[:, 5] += lift * 192.0 * tau**2 * (1.0 - tau) ** 2 * (1.0 - 2.0 * tau)
        h = 0.5 * np.asarray(board_size, float)
        corners = np.array([[sx * h[0], sy * h[1], sz * h[2]] for sx in (-1, 1)
                            for sy in (-1, 1) for sz in (-1, 1)])  # fmt: skip
        w = V[:, :3]
        speed = 0.0
        frames = [X]
        for c in corners:
            r = np.einsum("nij,j->ni", X[:, :3, :3], c)
            speed = max(speed, float(np.linalg.norm(V[:, 3:] + np.cross(w, r), axis=1).max()))
            T = np.eye(4)
            T[:3, 3] = c
            frames.append(X @ T)
        idx = _pick_samples(frames, params)
        cache[key] = (X[idx], tau[idx], (speed, float(np.linalg.norm(w, axis=1).max())))
    X, tau, speeds = cache[key]
    if flip:
        return X[::-1].copy(), (1.0 - tau[::-1]).copy(), speeds
    return X, tau, speeds


def carry_path(
    promp,
    X_WB_start: np.ndarray,
    X_WB_goal: np.ndarray,
    X_BG: dict[str, np.ndarray],
    boxes: Sequence[Box],
    board_size: np.ndarray,
    params: MotionParams,
    cache: dict | None = None,
    pivot_B: np.ndarray | None = None,
) -> CarryShape:
    """A carry's task-space path (module docstring): the board on :func:`board_path`
    (turning about ``pivot_B``, default its origin), each holder's TCP at ``X_WB X_BG``."""
    arms = tuple(a for a in ARMS if a in X_BG)
    X_WB, tau, speed = board_path(promp, X_WB_start, X_WB_goal, boxes, board_size, params,
                                  cache, pivot_B)  # fmt: skip
    return CarryShape(arms, X_WB, tau, {a: X_WB @ X_BG[a] for a in arms}, speed)


def _offset_back(X_WG: np.ndarray, d: float) -> np.ndarray:
    X = X_WG.copy()
    X[:3, 3] = X_WG[:3, 3] - d * X_WG[:3, 2]
    return X


def _reach_detour(middle: SampledPath, boxes, normal, options: PathOptions) -> np.ndarray:
    """The detour (3,) [m] of a reach's middle part along +-normal (the side facing up
    first at each size): the smallest multiple of ``lift_step_m`` (at most
    ``max_detour_m``) with which the open hand keeps ``board_clearance_m`` from the boxes
    (or as much as the part's ends have); if none does, the one of the largest
    clearance. Detours are tried in small batches, smallest first."""
    tau = middle.t / middle.t[-1]
    bell = _bell(tau)
    ends = hand_clearance(np.stack([middle.X[0], middle.X[-1]]), boxes)
    need = min(options.board_clearance_m, float(ends.min())) - 1e-6
    n = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    if n[2] < 0.0:
        n = -n
    h = np.arange(0.0, options.max_detour_m + 1e-9, options.lift_step_m)
    offsets = np.concatenate([[0.0], np.ravel(np.column_stack([h[1:], -h[1:]]))])[:, None] * n
    worst = np.full(len(offsets), -np.inf)
    for i in range(0, len(offsets), 6):
        o = offsets[i : i + 6]
        X = np.repeat(middle.X[None], len(o), axis=0)
        X[:, :, :3, 3] += bell[None, :, None] * o[:, None, :]
        d = hand_clearance(X.reshape(-1, 4, 4), boxes).reshape(len(o), len(tau))
        worst[i : i + len(o)] = d.min(axis=1)
        ok = np.flatnonzero(worst[i : i + len(o)] >= need)
        if len(ok):
            return offsets[i + ok[0]]
    return offsets[int(np.argmax(worst))]


def reach_path(
    promp,
    X_WB: np.ndarray,
    X_WG_start: np.ndarray,
    X_WG_goal: np.ndarray,
    *,
    retreat: bool,
    approach: bool,
    boxes: Sequence[Box],
    board_size: np.ndarray,
    arm: str,
    params: MotionParams,
    park: np.ndarray | None = None,
    X_WBase: np.ndarray | None = None,
) -> ReachShape:
    """A reach's task-space parts (module docstring): the straight retreat and approach
    (``approach_distance_m`` along the grasps' approach axes, or 5/8 or 3/8 of it where
    the arm (base at ``X_WBase``) cannot follow the full distance) and the imitation
    paths of the middle, with the detour that keeps the open hand clear of the board and
    ``boxes``."""
    options = params.paths
    d_full = options.approach_distance_m
    t_straight = max(0.3, d_full / 0.1)
    inv = None if X_WBase is None else np.linalg.inv(X_WBase)
    fractions = (1.0, 0.625, 0.375)
    dense = replace(params, sample_m=params.sample_m / 3, sample_rad=params.sample_rad / 3)

    def straight_part(X0, X1):
        path = straight_samples(X0, X1, t_straight, options, n=41)
        return path.X[_pick_samples([path.X], dense)]

    # The retreat: the longest distance the arm can follow (a grasp near the workspace's
    # edge may not allow backing off the whole way); none followable: the full one (the
    # chain then fails on it, naming it).
    retreat_X, X_a = None, X_WG_start
    if retreat and d_full > 0:
        for f in (*fractions, None):
            X_off = _offset_back(X_WG_start, (f or 1.0) * d_full)
            X = straight_part(X_WG_start, X_off)
            if f is None or inv is None or _followable(inv @ X, params):
                retreat_X, X_a = X, X_off
                break
    # The approaches: every distance the arm can follow (the chain takes the first one
    # its collisions allow), at least the full one. A hand never comes from free space
    # straight onto its grasp: its fingers would sweep through the board's edge between
    # two samples, and in the simulation the controller's collision rows hold it off
    # (measured: 16 mm short at the weld).
    approaches = None
    if approach:
        approaches = []
        if d_full > 0:
            for f in fractions:
                X = straight_part(_offset_back(X_WG_goal, f * d_full), X_WG_goal)
                if inv is None or _followable(inv @ X, params):
                    approaches.append(X)
            if not approaches:
                approaches.append(straight_part(_offset_back(X_WG_goal, d_full), X_WG_goal))
        else:
            approaches.append(np.asarray(X_WG_goal, float)[None])
    board = Box("board", board_size, X_WB)
    X_park = None if park is None else X_WG_goal
    return ReachShape(arm, np.asarray(X_WB, float), retreat_X, approaches, t_straight, park,
                      (promp, X_a, X_park, [board, *boxes], options, params))  # fmt: skip


def _followable(X_base: np.ndarray, params: MotionParams) -> bool:
    """Whether some joint path follows TCP poses (n, 4, 4) in the arm's base frame (free
    ends, no collisions)."""
    try:
        resolve_chain(X_base[0], [Piece("part", [X_base])], params.redundancy)
        return True
    except NoJointPath:
        return False


def _key(X) -> bytes:
    return np.round(np.asarray(X, dtype=float), 9).tobytes()


def _reach_arm(prev: Configuration, seg: Segment) -> str:
    free = [a for a in ARMS if seg.grasp[a] is None]
    moved = [a for a in free if not np.allclose(prev.q[a], seg.q[a], atol=1e-9)]
    if moved:
        return moved[0]
    if not free:
        raise ValueError("a reach with no free arm")
    return free[0]


def carry_pivots(X_BG: dict[str, np.ndarray]) -> list[np.ndarray]:
    """The points (board frame) a carry's board may turn about, in the order they are
    tried: the board's origin, the midpoint of the holders' TCPs (two holders), each
    holder's TCP. Turning about the origin swings a holder's hand by up to 0.4 m on a
    90 deg turn, which can take it out of reach part-way; turning about the hands keeps
    their travel small."""
    points = [np.zeros(3)]
    tcps = [np.asarray(X_BG[a], float)[:3, 3] for a in ARMS if a in X_BG]
    if len(tcps) == 2:
        points.append(0.5 * (tcps[0] + tcps[1]))
    points.extend(tcps)
    return points


def motion_shapes(
    initial: Configuration,
    segments: Sequence[Segment],
    collision: WorkcellCollisionModel,
    params: MotionParams,
    promp=None,
    cache: dict | None = None,
    pivots: dict[int, int] | None = None,
) -> dict[int, CarryShape | ReachShape]:
    """The task-space path of every carry and reach segment (index -> shape); ``cache``
    keeps them across calls, keyed by what they depend on. A free arm that does not
    come from a release starts from its joints (it is parked: they are known).
    ``pivots``: per carry segment, which of :func:`carry_pivots` its board turns about
    (default the first, the origin)."""
    pivots = pivots or {}
    promp = promp or default_promp()
    cache = {} if cache is None else cache
    boxes = list(collision.boxes)
    size = np.asarray(collision.board_size, float)
    out: dict = {}
    configs = [initial, *segments]
    for k, seg in enumerate(segments):
        prev = configs[k]
        if seg.kind == "carry":
            X_BG = {a: np.asarray(seg.grasp[a].X_BG, float) for a in seg.holding()}
            p_B = carry_pivots(X_BG)[pivots.get(k, 0)]
            key = ("carry", params, _key(prev.X_WB), _key(seg.X_WB),
                   tuple((a, _key(X_BG[a])) for a in sorted(X_BG)), _key(p_B))  # fmt: skip
            if key not in cache:
                cache[key] = carry_path(promp, prev.X_WB, seg.X_WB, X_BG, boxes, size, params,
                                        cache, p_B)  # fmt: skip
            out[k] = cache[key]
        elif seg.kind == "reach":
            arm = _reach_arm(prev, seg)
            nxt = segments[k + 1] if k + 1 < len(segments) else None
            approach = nxt is not None and nxt.kind == "grasp" and nxt.grasp[arm] is not None
            before = configs[k - 1] if k >= 1 else None
            retreat = (k >= 1 and segments[k - 1].kind == "release" and before is not None
                       and before.grasp[arm] is not None)  # fmt: skip
            X_WBase = collision.X_WBase[arm]
            if retreat:
                X_start = before.X_WB @ before.grasp[arm].X_BG
            else:
                X_start = X_WBase @ kinematics.forward_kinematics(np.asarray(prev.q[arm], float))
            park = None
            if approach:
                X_goal = nxt.X_WB @ nxt.grasp[arm].X_BG
            else:
                park = np.asarray(seg.q[arm], dtype=float)
                X_goal = X_WBase @ kinematics.forward_kinematics(park)
            key = ("reach", params, arm, _key(seg.X_WB), _key(X_start), _key(X_goal), retreat,
                   approach)  # fmt: skip
            if key not in cache:
                cache[key] = reach_path(promp, seg.X_WB, X_start, X_goal, retreat=retreat,
                                        approach=approach, boxes=boxes, board_size=size,
                                        arm=arm, params=params, park=park,
                                        X_WBase=X_WBase)  # fmt: skip
            out[k] = cache[key]
    return out


def carry_feasible(
    promp,
    X_WB_start: np.ndarray,
    X_WB_goal: np.ndarray,
    X_BG: dict[str, np.ndarray],
    collision: WorkcellCollisionModel,
    params: MotionParams,
    cache: dict | None = None,
) -> str:
    """Whether every holder can follow a carry's path (:func:`carry_path`) with some joint
    path (free ends; no collision check): "" if so, else why not (cached by the inputs)."""
    cache = {} if cache is None else cache
    key = ("carry_ok", params, _key(X_WB_start), _key(X_WB_goal),
           tuple((a, _key(X_BG[a])) for a in sorted(X_BG)))  # fmt: skip
    if key not in cache:
        shape_key = ("carry", params, _key(X_WB_start), _key(X_WB_goal),
                     tuple((a, _key(X_BG[a])) for a in sorted(X_BG)))  # fmt: skip
        if shape_key not in cache:
            size = np.asarray(collision.board_size, float)
            cache[shape_key] = carry_path(promp or default_promp(), X_WB_start, X_WB_goal,
                                          X_BG, list(collision.boxes), size, params,
                                          cache)  # fmt: skip
        shape = cache[shape_key]
        why = ""
        for a in shape.arms:
            X = np.linalg.inv(collision.X_WBase[a]) @ shape.X_WG[a]
            try:
                resolve_chain(X[0], [Piece("the carry", [X])], params.redundancy)
            except NoJointPath as e:
                why = f"the {a} arm: the carry: {e.reason}"
                break
        cache[key] = why
    return cache[key]


def carries_feasible(
    promp,
    carries: Sequence[tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]],
    arm: str,
    collision: WorkcellCollisionModel,
    params: MotionParams,
    cache: dict | None = None,
    *,
    alone_after: Sequence[bool] | None = None,
    board_mass_kg: float | None = None,
    gripper=None,
) -> str:
    """Whether ``arm`` can follow carries in a row ((X_WB_start, X_WB_goal, X_BG of the
    holders) each; the arm among the holders) with one joint path through all of them
    (free ends): "" if so, else why not (cached). The path's nodes keep the arm clear of
    itself, the static boxes and the board (the other arm is not checked); where
    ``alone_after[i]``, the arm's joints at the end of carry i hold the board alone,
    stably under gravity (``board_mass_kg``, ``gripper``)."""
    cache = {} if cache is None else cache
    alone = tuple(bool(x) for x in (alone_after or [False] * len(carries)))
    key = ("carries_ok", params, arm, alone,
           tuple((_key(a), _key(b), tuple((x, _key(g[x])) for x in sorted(g)))
                 for a, b, g in carries))  # fmt: skip
    if key in cache:
        return cache[key]
    inv = np.linalg.inv(collision.X_WBase[arm])
    pieces, shapes = [], []
    for i, (X0, X1, X_BG) in enumerate(carries):
        shape_key = ("carry", params, _key(X0), _key(X1),
                     tuple((a, _key(X_BG[a])) for a in sorted(X_BG)))  # fmt: skip
        if shape_key not in cache:
            size = np.asarray(collision.board_size, float)
            cache[shape_key] = carry_path(promp or default_promp(), X0, X1, X_BG,
                                          list(collision.boxes), size, params, cache)  # fmt: skip
        shapes.append(cache[shape_key])
        pieces.append(Piece(f"carry {i + 1}", [inv @ cache[shape_key].X_WG[arm]]))
    thickness = float(collision.board_size[2])

    def check(pcs, alts, samples, q):
        q = np.asarray(q, dtype=float).reshape(-1, 7)
        bad = np.zeros(len(q), dtype=bool)
        why = ""
        for p in np.unique(pcs):
            sel = np.flatnonzero(pcs == p)
            shape = shapes[max(int(p), 0)]
            s = np.asarray(samples)[sel] if p >= 0 else np.zeros(len(sel), int)
            X_WB = shape.X_WB[np.minimum(s, len(shape.X_WB) - 1)]
            held = tuple(a for a in ARMS if a in shape.arms)
            w = tuple(thickness if a in held else OPEN_OPENING_M for a in ARMS)
            park = np.repeat(panda.Q_READY[None], len(sel), 0)
            qL, qR = (q[sel], park) if arm == "left" else (park, q[sel])
            D = collision.min_distances(qL, qR, X_WB, held, w, cutoff=params.collision_margin_m)
            worst = np.full(len(sel), np.inf)
            for cls, d in D.items():
                if cls.startswith(arm + "_"):
                    worst = np.minimum(worst, d)
            hit = worst < params.collision_margin_m
            bad[sel] |= hit
            if hit.any() and not why:
                why = "a collision"
            if p >= 0 and alone[int(p)] and board_mass_kg is not None:
                end = s >= len(shape.X_WB) - 1
                if end.any():
                    res = check_stability_batch(
                        X_WB[end], np.repeat(shape_X_BG(shape, arm)[None, None], int(end.sum()),
                                             0), q[sel][end][:, None], collision.X_WBase[arm][None],
                        board_mass_kg, None, gripper=gripper, finger_opening=thickness,
                    )  # fmt: skip
                    unstable = ~(np.asarray(res.u) <= params.stability_limit)
                    bad[sel[np.flatnonzero(end)]] |= unstable
                    if unstable.any() and not why:
                        why = f"the {arm} arm alone does not hold the board stably there"
        return bad, why

    try:
        resolve_chain(pieces[0].alternatives[0][0], pieces, params.redundancy, collides=check)
        cache[key] = ""
    except NoJointPath as e:
        cache[key] = f"the {arm} arm: {e}"
    return cache[key]


def motions_alone(
    initial: Configuration,
    segments: Sequence[Segment],
    collision: WorkcellCollisionModel,
    params: MotionParams | None = None,
    *,
    first: int = 0,
    board_mass_kg: float = 0.0,
    certify_wrenches: dict | None = None,
    gripper=None,
    tau_max: np.ndarray | None = None,
    promp=None,
    cache: dict | None = None,
) -> list[tuple[int, str, str]]:
    """The planner's edge check: each arm's *stretches* that the motions of
    ``segments[first:]`` belong to, each resolved alone with free ends.

    A stretch is what an arm does between two free-space moves: the approach into a grasp
    (or the initial hold), every carry while it holds, the retreat from the release; its
    joints are continuous, so its motions must connect. Each is resolved with the node
    checks of :func:`plan_motions` except the other arm (the arm itself, the static boxes,
    the board; with ``board_mass_kg`` > 0 the stability of the holds the stretch ends in,
    the other arm at its configured joints). A carry whose board turning about its origin
    fails is tried about its other pivots (:func:`carry_pivots`), as :func:`plan_motions`
    does. Returns (segment, arm, reason) of the failures (necessary for
    :func:`plan_motions` to succeed, not sufficient: the free-space middles and the arms
    against each other are left to it), [] if none. Cached in ``cache`` (share it with
    :func:`plan_motions`): a stretch checked once costs a lookup."""
    return _stretches(initial, segments, collision, params or MotionParams(), first,
                      board_mass_kg, certify_wrenches, gripper, tau_max, promp,
                      {} if cache is None else cache)[0]  # fmt: skip


def _stretches(initial, segments, collision, params, first, board_mass_kg, wrenches, gripper,
               tau_max, promp, cache) -> tuple[list, dict[int, int]]:  # fmt: skip
    """:func:`motions_alone`'s failures and the pivots (carry segment -> index into
    :func:`carry_pivots`) with which the stretches pass."""
    segments = list(segments)
    pivots: dict[int, int] = {}
    while True:
        shapes = motion_shapes(initial, segments, collision, params, promp, cache, pivots)
        checks = _Checks(initial, segments, shapes, collision, board_mass_kg, params,
                         wrenches or {}, gripper, tau_max)  # fmt: skip
        failures = []
        for arm in ARMS:
            failures += checks.stretches_failing(arm, first, cache)
        failures.sort()
        # A failing stretch turns the boards of all its carries about their next pivots
        # (where the failure shows is not always the carry that causes it).
        nxt, final = set(), []
        for k, a, why, carries in failures:
            more = [c for c in carries if pivots.get(c, 0) + 1 < len(
                carry_pivots({x: np.eye(4) for x in segments[c].holding()}))]  # fmt: skip
            if more:
                nxt.update(more)
            else:
                final.append((k, a, why))
        if final or not failures:
            return final, pivots  # (a stretch that fails whatever the pivots fails)
        for k in nxt:
            pivots[k] = pivots.get(k, 0) + 1


def shape_X_BG(shape: CarryShape, arm: str) -> np.ndarray:
    """The arm's grasp X_BG (4, 4) in a carry shape (its TCP over its board pose)."""
    return np.linalg.inv(shape.X_WB[0]) @ shape.X_WG[arm][0]


# One arm's chain -----------------------------------------------------------------------


@dataclass
class _PieceInfo:
    """What a chain piece is: segment, part ("carry", "retreat", "approach", "park")."""

    segment: int
    part: str


class _ArmChain:
    """One arm's chain over a plan: its pieces, and where its joints are per segment."""

    def __init__(self, arm, initial, segments, shapes, X_WBase):
        self.arm = arm
        inv = np.linalg.inv(X_WBase)
        self.pieces: list[Piece] = []
        self.info: list[_PieceInfo] = []
        if initial.grasp[arm] is not None:
            self.start = inv @ initial.X_WB @ initial.grasp[arm].X_BG
        else:
            self.start = np.asarray(initial.q[arm], float)

        def add(piece, k, part):
            self.pieces.append(piece)
            self.info.append(_PieceInfo(k, part))

        for k, seg in enumerate(segments):
            shape = shapes.get(k)
            if shape is None or arm not in shape.arms:
                continue
            name = f"segment {k} ({seg.kind})"
            if shape.kind == "carry":
                add(Piece(name, [inv @ shape.X_WG[arm]]), k, "carry")
                continue
            if shape.retreat is not None:
                add(Piece(f"{name}, its retreat", [inv @ shape.retreat]), k, "retreat")
            if shape.approaches is not None:
                alts = [inv @ X for X in shape.approaches]
                add(Piece(f"{name}, its approach", alts, jump=True), k, "approach")
            else:
                X_park = kinematics.forward_kinematics(shape.park)
                add(Piece(f"{name}, to its parking joints", [X_park[None]],
                          end_fixed=shape.park[None], jump=True), k, "park")  # fmt: skip
        # Per segment: the last piece that ends at or before its end (-1: the start).
        self.last_piece = []
        p = -1
        for k in range(len(segments)):
            while p + 1 < len(self.info) and self.info[p + 1].segment <= k:
                p += 1
            self.last_piece.append(p)

    def pieces_of(self, k: int) -> list[int]:
        return [p for p, inf in enumerate(self.info) if inf.segment == k]

    def joints_at_segment(self, chain, k: int) -> np.ndarray:
        """The arm's joints at the end of segment k (-1: the initial)."""
        p = -1 if k < 0 else self.last_piece[k]
        return chain.q_start if p < 0 else chain.q[p][-1]

    def joints_before_segment(self, chain, k: int) -> np.ndarray:
        return self.joints_at_segment(chain, k - 1)


def flip_grasp(g: ArmGrasp) -> ArmGrasp:
    """The same grasp with the hand turned half a turn about its approach axis (grasp
    ids ``<edge>/<s>/<flip>``: flip ``a`` and ``b`` swap)."""
    gid = g.id
    if len(gid) > 2 and gid[-2] == "/" and gid[-1] in "ab":
        gid = gid[:-1] + ("b" if gid[-1] == "a" else "a")
    else:
        gid = gid + "~"
    return ArmGrasp(gid, np.asarray(g.X_BG, float) @ RZ_PI)


# The plan's motions -------------------------------------------------------------------


@dataclass
class PlanMotions:
    """What :func:`plan_motions` made.

    Attributes:
        initial: the initial configuration at its chosen joints (certified).
        segments: the segments, carries and reaches with their joint paths.
        stats: times [s], sizes, the smallest joint-limit distance and sigma_min along the
            paths.
    """

    initial: Configuration
    segments: list[Segment]
    stats: dict


def plan_motions(
    initial: Configuration,
    segments: Sequence[Segment],
    collision: WorkcellCollisionModel,
    board_mass_kg: float,
    certify: Callable[[Configuration, str | None], Certificate],
    params: MotionParams | None = None,
    *,
    operation_wrenches: dict | None = None,
    gripper=None,
    tau_max: np.ndarray | None = None,
    promp=None,
    cache: dict | None = None,
) -> PlanMotions:
    """Joint paths and timing for a plan's motions (module docstring).

    Args:
        initial: the initial configuration (its joints are chosen anew).
        segments: the segments (configurations from a planner; their joints are chosen
            anew, those of a parked arm kept).
        collision: the workcell's collision model (its board is the task's).
        board_mass_kg: the board's mass.
        certify: ``certify(configuration, operation id or None) -> Certificate``.
        params: :class:`MotionParams`.
        operation_wrenches: per operation id, its wrench as
            :func:`bimanual.core.stability.check_stability_batch` takes it.
        gripper, tau_max: the gripper model and torque limits of the stability checks.
        promp: the ProMP of the imitation paths (default: the simulation's).
        cache: kept across calls: task-space paths and the parts checked alone.

    Raises:
        MotionFailure: motions without a joint path (segments, arms and why).
    """
    t0 = time.perf_counter()
    params = params or MotionParams()
    cache = {} if cache is None else cache
    segments = list(segments)
    carries = [k for k, s in enumerate(segments) if s.kind == "carry"]
    n_pivots = {k: len(carry_pivots({a: np.eye(4) for a in segments[k].holding()}))
                for k in carries}  # fmt: skip
    # Each arm's stretches alone first (:func:`motions_alone`): their failures are final,
    # and the pivots they pass with are where the chains start.
    alone, pivots = _stretches(initial, segments, collision, params, 0, board_mass_kg,
                               operation_wrenches, gripper, tau_max, promp, cache)  # fmt: skip
    if alone:
        raise MotionFailure(alone)
    rounds = 0
    while True:
        shapes = motion_shapes(initial, segments, collision, params, promp, cache, pivots)
        checks = _Checks(initial, segments, shapes, collision, board_mass_kg, params,
                         operation_wrenches or {}, gripper, tau_max)  # fmt: skip
        error = checks.parts_failing(cache)
        if error is None:
            error = checks.chains_failing()
        if error is None:
            break
        # A carry without a joint path turns its board about its next pivot; the rest
        # stay as they were (the first pivot that works is kept).
        nxt = {k for k, _, _ in error.failures
               if k in n_pivots and pivots.get(k, 0) + 1 < n_pivots[k]}  # fmt: skip
        rounds += 1
        if not nxt or rounds > params.pivot_rounds:
            raise error
        for k in nxt:
            pivots[k] = pivots.get(k, 0) + 1
    t_chains = time.perf_counter() - t0
    resolved, chains = checks.resolved, checks.chains

    def q_at(k):
        return {a: chains[a].joints_at_segment(resolved[a], k).copy() for a in ARMS}

    X_WBase = checks.X_WBase

    def with_joints(config, q):
        """The configuration at joints q, each grasp the flip those joints hold it with."""
        grasp = dict(config.grasp)
        for a in ARMS:
            g = grasp[a]
            if g is None:
                continue
            X = np.linalg.inv(X_WBase[a]) @ config.X_WB @ g.X_BG
            if flipped(q[a], X):
                grasp[a] = flip_grasp(g)
        return replace(config, q=q, grasp=grasp)

    new_initial = with_joints(initial, q_at(-1))
    new_initial.stability = [certify(new_initial, None)]
    out = []
    for k, seg in enumerate(segments):
        new = with_joints(seg, q_at(k))
        shape = shapes.get(k)
        if shape is not None:
            new.path, new.duration_s = checks.timed_path(k)
        if new.holding():
            ops = list(new.operations) if new.kind == "operate" else []
            new.stability = [certify(new, op) for op in ops] if ops else [certify(new, None)]
        out.append(new)
    clash = checks.verify_paths(out)
    if clash:
        raise MotionFailure(clash)
    us = [new_initial.worst_u(), *[s.worst_u() if s.holding() else 0.0 for s in out]]
    worst = float(np.nanmax(us))
    if not worst <= params.stability_limit + 1e-9:
        k = int(np.nanargmax(us)) - 1
        config = new_initial if k < 0 else out[k]
        raise MotionFailure([(k, config.holding()[0],
                              f"segment {k}: the hold is not stable at the chosen joints "
                              f"(u = {worst:.3f})")])  # fmt: skip
    qs = [np.asarray(s.path[f"q_{a}"]) for s in out if s.path is not None for a in ARMS]
    Q = np.concatenate(qs) if qs else np.empty((0, 7))
    stats = {
        "time_s": time.perf_counter() - t0,
        "pivot_rounds": rounds,
        "pivots": {int(k): int(v) for k, v in pivots.items()},
        "chains_s": t_chains,
        "worst_utilisation": worst,
        # (None without motions: a plan's stats are JSON, and NaN is none of its values.)
        "min_margin_rad": float(margins(Q).min()) if len(Q) else None,
        "min_sigma": float(kinematics.min_singular_value(Q).min()) if len(Q) else None,
        "layers": sum(r.stats["layers"] for r in resolved.values()),
        "repairs": sum(r.repairs for r in resolved.values()),
        "reach_middles": dict(checks.middle_kinds),
    }
    return PlanMotions(new_initial, out, stats)


class _Checks:
    """The arms' chains over a plan, their node checks (collisions along the paths, the
    stability of the holds at the paths' ends), the chains resolved so far, and the
    reaches' middles."""

    def __init__(self, initial, segments, shapes, collision, mass, params, op_wrench,
                 gripper, tau_max):  # fmt: skip
        self.initial, self.segments, self.shapes = initial, segments, shapes
        self.collision, self.mass, self.params = collision, float(mass), params
        self.op_wrench, self.gripper = op_wrench, gripper
        self.tau_max = panda.TAU_MAX if tau_max is None else np.asarray(tau_max, float)
        self.X_WBase = collision.X_WBase
        self.thickness = float(collision.board_size[2])
        self.configs = [initial, *segments]
        self.chains = {a: _ArmChain(a, initial, segments, shapes, self.X_WBase[a]) for a in ARMS}
        # The q7 of the planner's configurations where the arm holds: nodes besides the grid.
        self.q7_extra = {a: self.q7_of(a, range(-1, len(segments))) for a in ARMS}
        self.resolved: dict = {}
        self.forbidden: dict[str, list] = {a: [] for a in ARMS}
        self.middles: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.middle_kinds: dict[str, int] = {}
        # Per arm and segment whose motion of the arm ends a stretch (-1: the start), the
        # configurations (indices into configs) the arm holds in with those joints.
        self.holds_after: dict[str, dict[int, list[int]]] = {}
        for a, ch in self.chains.items():
            ends = [-1] + sorted({inf.segment for inf in ch.info})
            table = {}
            for i, k in enumerate(ends):
                stop = ends[i + 1] if i + 1 < len(ends) else len(segments)
                table[k] = [c for c in range(k + 1, stop + 1) if self.configs[c].grasp[a]]
            self.holds_after[a] = table

    def q7_of(self, arm: str, ks) -> tuple[float, ...]:
        """The q7 of the arm in the configurations after segments ks and the segments
        that follow them (-1: the initial): the planner's joints there (a reach's are
        those of the grasp it reaches)."""
        out = set()
        for k in ks:
            for c in self.configs[k + 1 : k + 3]:
                out.add(round(float(np.asarray(c.q[arm], float)[6]), 6))
        return tuple(sorted(out))

    # Checked alone ---------------------------------------------------------------------

    def parts_alone(self, cache: dict, first: int = 0) -> list[tuple[int, str, str]]:
        """Every followed part of every arm (of segments ``first`` on) checked alone, free
        ends, no collisions: (segment, arm, reason) of those without a joint path (cached
        by their poses)."""
        out = []
        for arm, ch in self.chains.items():
            for piece, inf in zip(ch.pieces, ch.info, strict=True):
                if inf.part == "park" or inf.segment < first:
                    continue
                X = piece.alternatives[0]
                extra = self.q7_of(arm, [inf.segment])
                key = ("alone", self.params.redundancy, _key(X), extra)
                if key not in cache:
                    try:
                        resolve_chain(X[0], [Piece(piece.name, [X])], self.params.redundancy,
                                      q7_extra=extra)  # fmt: skip
                        cache[key] = None
                    except NoJointPath as e:
                        cache[key] = e.reason
                if cache[key] is not None:
                    out.append((inf.segment, arm, f"the {arm} arm: {piece.name}: {cache[key]}"))
        return sorted(out)

    def stretches_failing(self, arm: str, first: int, cache: dict) -> list[tuple]:
        """The arm's stretches (:func:`motions_alone`) with a motion of segment ``first``
        or later, each resolved alone: (segment, arm, reason, the stretch's carry
        segments) of those without a joint path (cached by what they depend on)."""
        ch = self.chains[arm]
        cuts = [p for p, pc in enumerate(ch.pieces) if pc.jump]
        bounds = sorted({0, *cuts, len(ch.pieces)})
        out = []
        for a, b in zip(bounds[:-1], bounds[1:], strict=False):
            idx = list(range(a, b))
            if not idx or ch.info[idx[-1]].segment < first:
                continue
            if all(ch.info[p].part == "park" for p in idx):
                continue
            key = self._stretch_key(arm, idx)
            if key not in cache:
                cache[key] = self._resolve_stretch(arm, idx)
            if cache[key] is not None:
                carries = sorted({ch.info[p].segment for p in idx if ch.info[p].part == "carry"})
                out.append((*cache[key], tuple(carries)))
        return out

    def _stretch_key(self, arm: str, idx: list[int]) -> tuple:
        import hashlib

        ch = self.chains[arm]
        h = hashlib.blake2b(digest_size=16)
        start_jump = ch.pieces[idx[0]].jump
        h.update(b"j" if start_jump else _key(ch.start))
        ks = set()
        for p in idx:
            pc, inf = ch.pieces[p], ch.info[p]
            h.update(inf.part.encode())
            for X in pc.alternatives:
                h.update(_key(X))
            if pc.end_fixed is not None:
                h.update(_key(pc.end_fixed))
            ks.add(inf.segment)
        if not start_jump:
            ks.add(-1)
        for k in sorted(ks):
            shape = self.shapes.get(k)
            if shape is not None:
                h.update(_key(shape.X_WB))
            for c in self.holds_after[arm].get(k, []) if self.mass > 0 else []:
                cfg = self.configs[c]
                h.update(_key(cfg.X_WB))
                for x in ARMS:
                    g = cfg.grasp[x]
                    h.update(b"-" if g is None else _key(g.X_BG))
                    h.update(_key(cfg.q[x]))
                ops = list(cfg.operations) if getattr(cfg, "kind", None) == "operate" else []
                h.update(repr(ops).encode())
        return ("stretch", self.params, arm, self.mass, self._stretch_q7(arm, idx), h.digest())

    def _stretch_q7(self, arm: str, idx: list[int]) -> tuple[float, ...]:
        ch = self.chains[arm]
        ks = {ch.info[p].segment for p in idx}
        if not ch.pieces[idx[0]].jump:
            ks.add(-1)
        return self.q7_of(arm, sorted(ks))

    def _resolve_stretch(self, arm: str, idx: list[int]) -> tuple[int, str, str] | None:
        ch = self.chains[arm]
        pieces = [ch.pieces[p] for p in idx]
        offset = idx[0]
        if pieces[0].jump:
            start = panda.Q_READY  # any joints: a free-space move leads into the stretch
        else:
            start = ch.start

        def check(pcs, alts, samples, q):
            pcs = np.asarray(pcs)
            bad = np.zeros(len(pcs), dtype=bool)
            if pieces[0].jump:
                on = pcs >= 0  # a free-space move reaches the stretch's start from anywhere
            else:
                on = np.ones(len(pcs), dtype=bool)
            if not on.any():
                return bad, ""
            glob = np.where(pcs >= 0, pcs + offset, -1)
            b, why = self._check(arm, glob[on], np.asarray(alts)[on], np.asarray(samples)[on],
                                 np.asarray(q, float).reshape(-1, 7)[on])  # fmt: skip
            bad[np.flatnonzero(on)] = b
            return bad, why

        try:
            resolve_chain(start, pieces, self.params.redundancy, collides=check,
                          q7_extra=self._stretch_q7(arm, idx))  # fmt: skip
            return None
        except NoJointPath as e:
            k = ch.info[offset + e.piece].segment if e.piece >= 0 else ch.info[offset].segment
            return (k, arm, f"the {arm} arm: {e}")

    def parts_failing(self, cache: dict) -> MotionFailure | None:
        alone = self.parts_alone(cache)
        return MotionFailure(alone) if alone else None

    def chains_failing(self) -> MotionFailure | None:
        """Both arms' chains and the reaches' middles, each arm resolved first once (the
        first does not see the other); the failure of the last try, or None."""
        order = list(ARMS)
        error = None
        for _ in range(2):
            self.resolved.clear()
            self.forbidden = {a: [] for a in ARMS}
            self.middles.clear()
            try:
                for arm in order:
                    self.resolve(arm)
                self.resolve(order[0])  # again, seeing the second (arm-arm, two-arm holds)
                for arm in ARMS:
                    self.reaches(arm)
                return None
            except MotionFailure as e:
                error = e
                order = order[::-1]
        return error

    # The chains ------------------------------------------------------------------------

    def resolve(self, arm: str) -> None:
        ch = self.chains[arm]
        try:
            self.resolved[arm] = resolve_chain(
                ch.start, ch.pieces, self.params.redundancy, collides=self._checker(arm),
                forbidden=self.forbidden[arm], q7_extra=self.q7_extra[arm],
            )  # fmt: skip
        except NoJointPath as e:
            k = -1 if e.piece < 0 else ch.info[e.piece].segment
            raise MotionFailure([(k, arm, f"the {arm} arm: {e}")]) from None

    def _checker(self, arm: str):
        return lambda pieces, alts, samples, q: self._check(arm, pieces, alts, samples, q)

    def _context(self, arm: str, p: int, s: np.ndarray, alt: int = 0):
        """For piece p of the arm's chain (-1: the start), alternative ``alt`` (-1: the
        merged end), at samples s: board poses (n, 4, 4), the arms holding, whether the
        arm's gripper is at the board (n,), whether the samples end the piece (n,), the
        segment."""
        n = len(s)
        if p < 0:
            held = self.initial.holding()
            at = np.full(n, self.initial.grasp[arm] is not None)
            return np.repeat(self.initial.X_WB[None], n, 0), held, at, np.ones(n, bool), -1
        inf = self.chains[arm].info[p]
        k = inf.segment
        shape = self.shapes[k]
        if inf.part == "carry":
            X_WB = shape.X_WB[np.minimum(s, len(shape.X_WB) - 1)]
            return X_WB, self.segments[k].holding(), np.ones(n, bool), s >= len(shape.X_WB) - 1, k
        held = tuple(x for x in ARMS if x != arm and self.configs[k].grasp[x] is not None)
        X_WB = np.repeat(shape.X_WB[None], n, 0)
        alts = self.chains[arm].pieces[p].alternatives
        n_part = len(alts[max(alt, 0)])
        # The holds after the reach: checked at the end of its last piece (not its retreat).
        end = ((s >= n_part - 1) | (alt < 0)) & (inf.part != "retreat")
        # The hand is at the board (its fingers around it, filtered against it) along a
        # retreat and an approach, except where the free-space middle starts (the
        # retreat's last sample) and ends (an approach's first, unless the approach is
        # the grasp pose alone): there it is free and checked as free.
        at = np.full(n, inf.part in ("retreat", "approach"))
        if n_part > 1 and alt >= 0:
            if inf.part == "retreat":
                at &= s < n_part - 1
            elif inf.part == "approach":
                at &= s > 0
        return X_WB, held, at, end, k

    def _other_joints(self, arm: str, k: int, part: str, s: np.ndarray) -> np.ndarray | None:
        """The other arm's joints (n, 7) at samples s of the arm's motion in segment k
        (-1: the start), or None while its chain is not known."""
        other = "right" if arm == "left" else "left"
        chain = self.resolved.get(other)
        if chain is None:
            return None
        och = self.chains[other]
        if part == "carry" and other in self.shapes[k].arms:
            q = chain.q[och.pieces_of(k)[0]]
            return q[np.minimum(s, len(q) - 1)]
        q = och.joints_before_segment(chain, k) if k >= 0 else chain.q_start
        return np.repeat(q[None], len(s), 0)

    def _distances(self, arm, qa, q_other, known, X_WB, held, at_board):
        """Per configuration, the smallest checked signed distance and its class."""
        worst = np.full(len(qa), np.inf)
        which = np.full(len(qa), "", dtype=object)
        for flag in (True, False):
            m = at_board == flag
            if not m.any():
                continue
            h = tuple(x for x in ARMS if (x in held and x != arm) or (x == arm and flag))
            w = tuple(self.thickness if x in h else OPEN_OPENING_M for x in ARMS)
            qL, qR = (qa[m], q_other[m]) if arm == "left" else (q_other[m], qa[m])
            D = self.collision.min_distances(qL, qR, X_WB[m], h, w,
                                             cutoff=self.params.collision_margin_m)  # fmt: skip
            wm = np.full(int(m.sum()), np.inf)
            cm = np.full(int(m.sum()), "", dtype=object)
            for cls, d in D.items():
                if cls.startswith(arm + "_") or (known and cls == "left_right"):
                    closer = d < wm
                    wm = np.where(closer, d, wm)
                    cm = np.where(closer, cls, cm)
            worst[m], which[m] = wm, cm
        return worst, which

    def _check(self, arm, pieces, alts, samples, q):
        """The node check of :func:`bimanual.motion.redundancy.resolve_chain`."""
        q = np.asarray(q, dtype=float).reshape(-1, 7)
        pieces, alts, samples = np.asarray(pieces), np.asarray(alts), np.asarray(samples)
        bad = np.zeros(len(q), dtype=bool)
        first = ""
        ch = self.chains[arm]
        for p, a in sorted({(int(x), int(y)) for x, y in zip(pieces, alts, strict=True)}):
            sel = np.flatnonzero((pieces == p) & (alts == a))
            s = samples[sel]
            X_WB, held, at, end, k = self._context(arm, p, s, a)
            part = "start" if p < 0 else ch.info[p].part
            q_other = self._other_joints(arm, k, part, s)
            known = q_other is not None
            if not known:
                q_other = np.repeat(panda.Q_READY[None], len(sel), 0)
            worst, which = self._distances(arm, q[sel], q_other, known, X_WB, held, at)
            hit = worst < self.params.collision_margin_m
            bad[sel] |= hit
            if hit.any() and not first:
                i = int(np.argmax(hit))
                first = f"{which[i]} at {1e3 * worst[i]:.1f} mm"
            if end.any():
                unstable = self._unstable(arm, k, q[sel][end], q_other[end] if known else None)
                bad[sel[np.flatnonzero(end)]] |= unstable
                if unstable.any() and not first:
                    first = "a hold unstable at these joints"
        return bad, first

    def _unstable(self, arm, k, q_arm, q_other):
        """Per node (q_arm (n, 7)), whether a hold it is in until the arm's next motion is
        unstable (u above the limit); the other arm at q_other (n, 7) (None: at the
        configuration's own joints)."""
        n = len(q_arm)
        out = np.zeros(n, dtype=bool)
        if self.mass <= 0.0:  # no board mass given (the edge check without stability)
            return out
        other = "right" if arm == "left" else "left"
        for c in self.holds_after[arm].get(k, []):
            cfg = self.configs[c]
            held = cfg.holding()
            ops = list(cfg.operations) if getattr(cfg, "kind", None) == "operate" else [None]
            for op in ops:
                q_h, X_BG, bases = [], [], []
                for h in held:
                    if h == arm:
                        q_h.append(q_arm)
                    elif q_other is not None:
                        q_h.append(q_other)
                    else:
                        q_h.append(np.repeat(np.asarray(cfg.q[other], float)[None], n, 0))
                    X_BG.append(np.asarray(cfg.grasp[h].X_BG, float))
                    bases.append(self.X_WBase[h])
                res = check_stability_batch(
                    np.repeat(np.asarray(cfg.X_WB, float)[None], n, 0),
                    np.repeat(np.stack(X_BG)[None], n, 0),
                    np.stack(q_h, axis=1),
                    np.stack(bases),
                    self.mass,
                    None if op is None else self.op_wrench.get(op),
                    gripper=self.gripper,
                    tau_max=self.tau_max,
                    finger_opening=self.thickness,
                )
                out |= ~(np.asarray(res.u) <= self.params.stability_limit)
        return out

    # The reaches' middles --------------------------------------------------------------

    def reaches(self, arm: str) -> None:
        """Every reach's middle for the arm (module docstring); where none joins the
        chain's joints, those at the far end are excluded and the chain solved again (at
        most ``reach_rounds`` times)."""
        ch = self.chains[arm]
        ks = sorted({inf.segment for inf in ch.info if inf.part in ("approach", "park")})
        for round_ in range(self.params.reach_rounds + 1):
            failed = None
            for k in ks:
                if k in self.middles:
                    continue
                # The last round takes a near-singular middle too (MotionParams).
                m = self._middle(arm, k, strict=round_ < self.params.reach_rounds)
                if m is None:
                    failed = k
                    break
                self.middles[k] = m
            if failed is None:
                return
            p = next(p for p in ch.pieces_of(failed) if ch.info[p].part in ("approach", "park"))
            if ch.info[p].part == "park":
                break  # the parking joints are fixed: nothing to choose
            chain = self.resolved[arm]
            self.forbidden[arm].append((p, 0, chain.q[p][1]))
            for k in list(self.middles):
                if k in ks:
                    del self.middles[k]
            self.resolve(arm)
        k = failed
        raise MotionFailure([(k, arm, f"the {arm} arm: segment {k} (reach): no free-space "
                                      "path joins its retreat and its approach")])  # fmt: skip

    def _middle(self, arm: str, k: int, strict: bool = True):
        """(TCP poses (m, 4, 4) world, joints (m, 7), times (m,) from 0 [s, nominal]) of
        reach k's middle between the chain's joints, or None."""
        from .redundancy import resolve_path

        ch, chain = self.chains[arm], self.resolved[arm]
        shape = self.shapes[k]
        ps = ch.pieces_of(k)
        land = next(p for p in ps if ch.info[p].part in ("approach", "park"))
        q_b = chain.q[land][1]
        q_a = chain.q[land][0]  # the joints before the jump
        alt = chain.alternative[land] if ch.info[land].part == "approach" else 0
        inv = np.linalg.inv(self.X_WBase[arm])
        X_WB = shape.X_WB

        # Where the approach is the grasp pose alone (no straight approach is free), the
        # middle ends with the hand at its grasp: that sample is checked as at the board.
        lands_at_grasp = (ch.info[land].part == "approach"
                          and len(ch.pieces[land].alternatives[alt]) == 1)  # fmt: skip

        def collides(pieces, alts, samples, q):
            n = len(q)
            held = tuple(x for x in ARMS if x != arm and self.configs[k].grasp[x] is not None)
            q_o = self._other_joints(arm, k, "reach", np.zeros(n, int))
            known = q_o is not None
            q_o = q_o if known else np.repeat(panda.Q_READY[None], n, 0)
            at = np.zeros(n, bool)
            if lands_at_grasp:
                at = np.all(np.abs(np.asarray(q, float) - q_b) < 1e-9, axis=1)
            worst, which = self._distances(arm, np.asarray(q, float), q_o, known,
                                           np.repeat(X_WB[None], n, 0), held, at)  # fmt: skip
            hit = worst < self.params.collision_margin_m
            return hit, (f"{which[int(np.argmax(hit))]}" if hit.any() else "")

        floor = min(
            self.params.middle_sigma_floor,
            float(kinematics.min_singular_value(np.stack([q_a, q_b])).min()),
        )
        floor = floor if strict else 0.0

        def singular(q) -> bool:  # (the simulation tracks the TCP: module docstring)
            return bool(kinematics.min_singular_value(np.asarray(q, float)).min() < floor)

        ends = shape.middle_ends(alt)
        flips = tuple(bool(flipped(q_e, inv @ X_e)) for q_e, X_e in zip((q_a, q_b), ends,
                                                                         strict=True))  # fmt: skip
        for middle in shape.middles(alt, flips):
            idx = _pick_samples([middle.X], self.params)
            X = inv @ middle.X[idx]
            try:
                q = resolve_path(X, self.params.redundancy, q_start=q_a, q_goal=q_b,
                                 collides=collides)  # fmt: skip
            except NoJointPath:
                continue
            if singular(q):
                continue
            self.middle_kinds["imitation"] = self.middle_kinds.get("imitation", 0) + 1
            return middle.X[idx], q, middle.t[idx]
        # The joints straight, else a joint-space RRT-Connect around the obstacles (the
        # other arm and the board standing still), timed by minimum jerk along the path.
        step = 0.5 * self.params.redundancy.max_step_rad
        n = max(self.params.min_samples, int(np.ceil(np.abs(q_b - q_a).max() / step)) + 1)
        s = np.linspace(0.0, 1.0, n)
        q = q_a + s[:, None] * (q_b - q_a)
        hit, _ = collides(None, None, None, q)
        kind = "joint"
        if hit.any() or singular(q):
            q = self._rrt_middle(arm, k, q_a, q_b, step)
            if q is None:
                return None
            hit, why = collides(None, None, None, q)
            if hit.any() or singular(q):
                return None
            kind = "rrt"
        self.middle_kinds[kind] = self.middle_kinds.get(kind, 0) + 1
        X = self.X_WBase[arm] @ kinematics.forward_kinematics(q)
        d = np.r_[0.0, np.cumsum(np.abs(np.diff(q, axis=0)).max(axis=1))]
        T = max(1.0, float(d[-1]) / 0.5)
        s = d / d[-1] if d[-1] > 0 else np.linspace(0.0, 1.0, len(q))
        # Sample times so that s(t) is the minimum-jerk profile (t from its inverse).
        tt = np.linspace(0.0, 1.0, 2001)
        t = np.interp(s, minimum_jerk(tt), tt) * T
        t = np.maximum.accumulate(t + 1e-9 * np.arange(len(t)))
        return X, q, t

    def _rrt_middle(self, arm: str, k: int, q_a, q_b, step: float) -> np.ndarray | None:
        """A collision-free joint path (m, 7) from q_a to q_b for reach k's free arm by
        OMPL's RRT-Connect (:func:`bimanual.core.rrt.plan_path`, seeded by the segment),
        resampled so that no joint moves by more than ``step`` between samples; None if
        none is found within its check budget."""
        from ..core.rrt import MotionPlanningError, MotionScene, RRTParams, plan_path

        held = tuple(x for x in ARMS if x != arm and self.configs[k].grasp[x] is not None)
        q_o = self._other_joints(arm, k, "reach", np.zeros(1, int))
        q_o = panda.Q_READY if q_o is None else q_o[0]
        X_BG = {h: np.asarray(self.configs[k].grasp[h].X_BG, float) for h in held}
        scene = MotionScene.reach(self.collision, self.thickness, arm, q_o,
                                  self.shapes[k].X_WB, held, X_BG,
                                  self.params.collision_margin_m)  # fmt: skip
        params = RRTParams(collision_margin_m=self.params.collision_margin_m, max_checks=4000)
        try:
            result = plan_path(scene, q_a, q_b, seed=k, params=params, what=f"segment {k}")
        except MotionPlanningError:
            return None
        W = result.waypoints
        rows = [W[:1]]
        for a, b in zip(W[:-1], W[1:], strict=True):
            m = max(1, int(np.ceil(np.abs(b - a).max() / step)))
            s = np.linspace(0.0, 1.0, m + 1)[1:, None]
            rows.append(a + s * (b - a))
        return np.concatenate(rows)

    def verify_paths(self, segments: Sequence[Segment]) -> list[tuple[int, str, str]]:
        """Both arms together along every joint path: (segment, arm, reason) of the first
        sample of each segment where a pair (either arm's, or between them) is closer than
        the collision margin."""
        out = []
        for k, seg in enumerate(segments):
            if seg.path is None:
                continue
            shape = self.shapes[k]
            qL, qR = np.asarray(seg.path["q_left"]), np.asarray(seg.path["q_right"])
            n = len(qL)
            if shape.kind == "carry":
                X_WB = shape.X_WB
                held = seg.holding()
                w = tuple(self.thickness if a in held else OPEN_OPENING_M for a in ARMS)
                D = self.collision.min_distances(qL, qR, X_WB, held, w)
            else:
                arm = shape.arm
                held = tuple(x for x in ARMS if x != arm and self.configs[k].grasp[x] is not None)
                # The reaching gripper is at the board along its retreat and approach: those
                # samples are checked with it holding (as the chains do).
                q_arm = qL if arm == "left" else qR
                X_g = self.X_WBase[arm] @ kinematics.forward_kinematics(q_arm)
                near = np.zeros(n, bool)
                for X_part in (shape.retreat, *(shape.approaches or [])):
                    if X_part is not None and len(X_part) > 1:
                        for X in X_part:
                            near |= np.linalg.norm(X_g[:, :3, 3] - X[:3, 3], axis=1) < 1e-6
                D = {}
                for flag in (True, False):
                    m = near == flag
                    if not m.any():
                        continue
                    h = held + ((arm,) if flag else ())
                    w = tuple(self.thickness if a in h else OPEN_OPENING_M for a in ARMS)
                    Dm = self.collision.min_distances(qL[m], qR[m], shape.X_WB, h, w)
                    for c, d in Dm.items():
                        D.setdefault(c, np.full(n, np.inf))[m] = d
            worst = np.full(n, np.inf)
            which = np.full(n, "", dtype=object)
            for c, d in D.items():
                closer = d < worst
                worst, which = np.where(closer, d, worst), np.where(closer, c, which)
            hit = worst < self.params.collision_margin_m - 1e-9
            if hit.any():
                i = int(np.argmax(hit))
                arm = which[i].split("_")[0] if which[i].split("_")[0] in ARMS else seg.kind
                out.append((k, arm if arm in ARMS else "left",
                            f"segment {k} ({seg.kind}): {which[i]} at {1e3 * worst[i]:.1f} mm "
                            f"at sample {i} of its joint path"))  # fmt: skip
        return out

    # Timing ----------------------------------------------------------------------------

    def timed_path(self, k: int):
        """Segment k's joint path {"t", "q_left", "q_right"} and its duration [s]."""
        shape = self.shapes[k]
        p = self.params
        q, t_nom = {}, None
        speed, rate = 0.0, 0.0
        if shape.kind == "carry":
            for a in shape.arms:
                ch = self.chains[a]
                q[a] = self.resolved[a].q[ch.pieces_of(k)[0]]
            t_nom = shape.tau.copy()
            speed, rate = shape.speed
        else:
            a = shape.arm
            ch, chain = self.chains[a], self.resolved[a]
            parts_q, parts_t = [], []
            t0 = 0.0
            ps = ch.pieces_of(k)
            v_straight = 1.875 * p.paths.approach_distance_m / shape.t_straight
            for i in ps:
                inf = ch.info[i]
                rows = chain.q[i]
                if inf.part == "retreat":
                    parts_q.append(rows)
                    parts_t.append(t0 + _straight_times(shape.retreat) * shape.t_straight)
                    t0 = parts_t[-1][-1]
                    speed = max(speed, v_straight)
                else:  # the jump: the middle, then the approach
                    X_mid, q_mid, t_mid = self.middles[k]
                    parts_q.append(q_mid)
                    parts_t.append(t0 + t_mid)
                    t0 = parts_t[-1][-1]
                    v, w = _path_speeds(X_mid, t_mid)
                    speed, rate = max(speed, v), max(rate, w)
                    X_app = None
                    if inf.part == "approach":
                        X_app = shape.approaches[chain.alternative[i]]
                    if X_app is not None and len(X_app) > 1:
                        parts_q.append(rows[1:])
                        parts_t.append(t0 + _straight_times(X_app) * shape.t_straight)
                        t0 = parts_t[-1][-1]
                        speed = max(speed, v_straight)
            Qs = [parts_q[0]] + [x[1:] for x in parts_q[1:]]
            Ts = [parts_t[0]] + [x[1:] for x in parts_t[1:]]
            q[a] = np.concatenate(Qs)
            t_nom = np.concatenate(Ts)
        n = len(t_nom)
        for a in ARMS:
            if a not in q:
                q_here = self.chains[a].joints_before_segment(self.resolved[a], k)
                q[a] = np.repeat(q_here[None], n, 0)
            if len(q[a]) != n:
                raise AssertionError(f"segment {k}: {len(q[a])} joint samples, {n} times")
        T_nom = float(t_nom[-1])
        f = max(p.min_motion_s / T_nom, speed / p.max_tcp_speed_m_s, rate / p.max_tcp_rate_rad_s)
        limit = p.joint_speed_scale * panda.V_MAX
        dt = np.maximum(np.diff(t_nom), 1e-9)
        a_limit = p.joint_acceleration_scale * panda.A_MAX
        for a in shape.arms:
            V = np.diff(q[a], axis=0) / dt[:, None]
            f = max(f, 1.2 * float((np.abs(V) / limit).max()))
            if n >= 3:  # the plan checker's finite differences; they scale with 1 / f^2
                A = 2.0 * np.diff(V, axis=0) / (dt[:-1] + dt[1:])[:, None]
                f = max(f, float(np.sqrt((np.abs(A) / a_limit).max())))
        f = min(f, p.max_motion_s / T_nom)
        t = t_nom * f
        return {"t": t, "q_left": q["left"], "q_right": q["right"]}, float(t[-1])


def _straight_times(X: np.ndarray) -> np.ndarray:
    """Times (n,) in [0, 1] of samples along a straight path timed by minimum jerk: the
    profile's inverse at each sample's fraction of the distance."""
    d = np.linalg.norm(X[:, :3, 3] - X[0, :3, 3], axis=1)
    frac = d / d[-1] if d[-1] > 0 else np.linspace(0.0, 1.0, len(X))
    tt = np.linspace(0.0, 1.0, 2001)
    t = np.interp(frac, minimum_jerk(tt), tt)
    t[0], t[-1] = 0.0, 1.0
    return np.maximum.accumulate(t + 1e-9 * np.arange(len(t)))


def _path_speeds(X: np.ndarray, t: np.ndarray) -> tuple[float, float]:
    """The largest TCP speed [m/s] and angular speed [rad/s] between samples (n, 4, 4) at
    times t (n,)."""
    dt = np.maximum(np.diff(t), 1e-9)
    v = np.linalg.norm(np.diff(X[:, :3, 3], axis=0), axis=1) / dt
    R = np.einsum("nji,njk->nik", X[:-1, :3, :3], X[1:, :3, :3])
    c = np.clip(0.5 * (np.trace(R, axis1=1, axis2=2) - 1.0), -1.0, 1.0)
    return float(v.max(initial=0.0)) * 1.2, float((np.arccos(c) / dt).max(initial=0.0)) * 1.2
