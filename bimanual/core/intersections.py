"""Stable intersections: board poses where one arm alone holds the board (paper Sec. III-D).

A regrasp changes one arm's grasp while the other holds the board alone against gravity.
Both arms first carry the board to an *intermediate* pose X_WB where the holder's grasp
is stable on its own; the other arm releases, moves and takes its new grasp there. This
module finds such poses.

Feasibility
-----------
A candidate board pose X_WB is feasible for a transition when every configuration of the
sequence at X_WB is (:class:`HoldContext`, :func:`evaluate_sequence`):

- reachable: each grasp an arm must realise has an IK solution
  (:func:`bimanual.core.kinematics.best_ik` of ``X_WBase^-1 X_WB X_BG`` over the context's
  q7 samples, the start configuration as the tie-breaking reference);
- collision-free (:meth:`bimanual.core.collision.WorkcellCollisionModel.in_collision`
  with ``margin = IntersectionParams.collision_margin``): holding arms close their fingers
  on the board's thickness; an arm that has just released its grasp, or is about to take
  one, is *parked* at the grasp pose with open fingers (0.08 m) and its gripper is not
  checked against the board (it sits at the grasp by design); a free arm elsewhere keeps
  open fingers and is checked against everything;
- stable under gravity (:func:`bimanual.core.stability.check_stability_batch`, no
  operation): ``u <= 1 - margin`` for the one-arm hold and for each two-arm hold. A
  two-arm hold passes without its LP when one arm's one-arm u and the other arm's own
  gravity torques are within the limit (that split is a feasible point of the LP, so
  it bounds u from above).

The checks run cheapest first over the whole batch and drop a candidate at its first
failure: IK, one-arm stability, two-arm stability, then collisions.

:func:`find_intermediate` checks, for a holder keeping grasp g_h while the other arm
goes from grasp ``other_before`` to ``other_after`` (either may be None):

1. (holder g_h, other ``other_before``), both holding (the board was carried there);
2. the holder alone, the other arm parked at ``other_before`` (or at its start
   configuration, not parked, if there is no ``other_before``);
3. (holder g_h, other ``other_after``), both holding;
4. the straight retreat and approach: with ``pregrasp_m`` > 0, the other arm's open hand
   backed off ``other_before`` and ``other_after`` by ``pregrasp_m`` along their approach
   axes (z_G), and off ``other_before`` by ``retreat_m`` too, the holder alone,
   collision-free (the board included), with the IK solution nearest the grasp's
   (:func:`pregrasp`; a hand that can take a grasp but not come to it, e.g. from below a
   low board with its wrist over the table, is refused here rather than by the motions).
   The motions (:func:`bimanual.motion.plan_motions.reach_path`) approach from the first
   of 8, 5 and 3 cm that is clear, but retreat the longest distance the arm can follow,
   usually all 8 cm (``retreat_m``, off by default: see its measurement).

Physics of the seeds
--------------------
A gripper pinching the board's edge resists little moment (1.4 N m about the edge and
0.54 N m of twist with the default :class:`~bimanual.core.grasps.GripperModel`), while a
2.4 kg board held level by a short edge needs 6.7 N m: a level one-arm hold is unstable
(u ~ 4.8). It is stable when the board hangs from the grasp, its centre of mass (COM)
under the TCP, so that the weight passes through the grip and only loads the pads in
shear (u ~ 0.48 for the 2.4 kg board). Seeds are sampled by this force balance: the
board is turned about the holder's TCP by the smallest rotation that points the
TCP-to-COM direction d to a direction within ``seed_tilt`` of straight down, turned about
that line by a yaw within ``+-seed_yaw``, its TCP moved by up to ``seed_xy``
horizontally and lifted so that the board's lowest corner clears the static boxes below
it by ``clearance`` (plus up to ``seed_lift``). The start pose itself is a seed too (it is
feasible with a light enough board). ``stand_fraction`` of the seeds point d straight up
instead (the board standing on the grasp).

Directional gradient resampling (paper Eqs. 12-14)
--------------------------------------------------
A pose is the vector ``g = [p_WB; rho v]`` (6,), v the rotation vector of
``R_WB R_WB_start^T`` (so the start is ``g_b = [p_WB_start; 0]``) and ``rho`` [m/rad]
weighs rotation against translation. The displacement ``D(g) = 1/2 ||g - g_b||^2``
[m^2] has gradient ``g - g_b``. From the best feasible pose g, each iteration draws
``batch`` candidates

    g_new = g - eta grad D(g) + r,   r ~ N(0, sigma^2 I)

(the first with r = 0), projects each onto the set of force-balanced poses (if the
TCP-to-COM direction is more than ``cone`` from the vertical, the board is turned about
the TCP until it is on the cone's rim), keeps the feasible ones (the projection onto the
grasp manifold, Eq. 14: IK, collisions and stability are checked, infeasible samples are
dropped) and moves to the one of least D if it improves D by ``min_improvement``. After
an iteration without improvement sigma shrinks by ``sigma_decay``; the search stops
after ``patience`` such iterations in a row, ``max_iterations`` iterations or
``max_evaluations`` evaluated poses. Every random draw comes from one seeded
``numpy.random.Generator``, so a seed fixes the result.

Multi-Grasp Transition Check (MTC, paper Eq. 15)
------------------------------------------------
When both arms change grasps, (gL, gR) -> (gL2, gR2), :func:`find_shared_intermediate`
looks for one pose supporting both unimanual holds in sequence; with the right arm
first: carry (gL, gR) there; right releases, left holds alone with gL; right takes gR2;
left releases, right holds alone with gR2; left takes gL2 (and the mirror order). It
maximises ``J(g) = sum_i delta_i(g) - lambda ||g - g_b||^2``, delta_i = 1 when the i-th
unimanual hold (IK, collisions, stability) is feasible at g, by the same resampling
(candidates ranked by the number of feasible holds, then D). A pose counts only when
both holds and the three two-arm holds are feasible and ``lambda ||g - g_b||^2 < 1``
(a pose farther away scores below one with a hold fewer at the start: the paper discards
such excessive displacements). Otherwise the result is None and the caller uses two
single intermediates. Since a one-arm hold needs the board nearly vertical below (or
above) its grasp, a pose shared by two grasps needs both TCP-to-COM directions within
the stable cone at once: grasps nearly in line with the COM (opposite edges, one arm
hanging the board, the other standing it), or, for a light board, two grasps near one
corner (``tests/test_intersections.py``: a 1 kg board hung from its corner).

Before searching an order, :func:`shared_hold_possible` checks a necessary condition that
needs no IK: alone, each gripper must apply the weight's wrench about its TCP, which is
linear in the direction of gravity in the board frame, so the directions both boxes
allow form a polytope, and a shared pose needs a unit vector in it. At 2.4 kg it rejects
about 87% of grasp pairs (the corner pair above included), each in about 1 ms instead
of the 0.4-0.5 s of a search that finds nothing.

Transition oracle
-----------------
A planner asks, for many regrasps, whether an intermediate exists, and most regrasps
share the holder's grasp. :class:`HangTable` answers them in bulk for one (holder arm,
holder grasp): a fixed set of candidate poses (:func:`hang_seeds`: the force-balance
seeds of that grasp drawn around several level reference poses, e.g. the board at the
centre of the planner's pose grid at eight yaws, so that the hanging board faces every
direction) on which the checks of :func:`find_intermediate` are evaluated once, split
by what they depend on: the holder alone (its IK and one-arm stability; no collision
yet), each grasp the other arm lets go of (the two-arm hold, the holder alone with that
arm parked at it), each grasp it takes (the two-arm hold). Results are cached per pose
and grasp and computed lazily, cheapest checks first, and a take stops at the first
block of poses where it succeeds. A regrasp g_b -> g_a is feasible at a pose where all
three pass, which is exactly the feasibility of that pose in :func:`find_intermediate`
with the same IK reference (``q_ref``; the table's IK runs with that reference for both
arms): ``find_intermediate(..., seeds=table.X_WB, q_ref=...)`` returns None if and only
if ``table.feasible(g_b, g_a)`` is False (``tests/test_intersections.py``), and seeded
with ``table.seeds(g_b, g_a)`` it returns the same hold. Measured on the default
workcell (392 poses): a table's holder checks take about 20 ms, a release about 10 ms,
a take 2-7 ms, against 0.1-0.5 s per find_intermediate call.

What the default workcell allows (measured): a 2.4 kg board held by its two short edges
(the plans' initial hold) has no one-arm intermediate at all, hanging or standing, even
with zero margins: the lower grasp needs its hand under the board, and the arm reaching
there hits the table. A hold by a short and a long edge has many (the released arm's
grasp is beside the hanging board).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from itertools import combinations

import numpy as np
from scipy.spatial.transform import Rotation

from bimanual.core import kinematics
from bimanual.core.collision import WorkcellCollisionModel, box_box_signed_distance
from bimanual.core.dynamics import gravity_torques
from bimanual.core.grasps import Grasp, GripperModel
from bimanual.core.panda import FINGER_TRAVEL, NUM_JOINTS, TAU_MAX
from bimanual.core.stability import StabilityResult, check_stability, check_stability_batch
from bimanual.core.statics import GRAVITY
from bimanual.core.tasks import BoardSpec
from bimanual.errors import BimanualError

ARMS = ("left", "right")
OPEN_FINGER_OPENING = 2.0 * FINGER_TRAVEL  # fully open fingers [m]
DEFAULT_NUM_Q7 = 16  # q7 samples of the IK [-]

_DOWN = np.array([0.0, 0.0, -1.0])


class IntersectionInputError(BimanualError, ValueError):
    """An input of the intersection search is malformed (an unknown arm, a missing start
    configuration, a parameter out of range)."""


# ---------------------------------------------------------------------------------------
# Parameters, context, results
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class IntersectionParams:
    """Parameters of the intersection search (module docstring).

    Attributes:
        rho: weight of rotation in g = [p; rho v] [m/rad].
        margin: stability margin, every hold needs u <= 1 - margin [-].
        collision_margin: smallest signed distance accepted [m].
        board_clearance: smallest distance of the board to the static boxes (table,
            obstacles) accepted [m]: more than ``collision_margin``, so that the carries
            into and out of an intermediate (which turn the board about its origin, and
            which the simulation lifts by at most 0.2 m) can clear them.
        cone: largest angle of the TCP-to-COM direction from the vertical of a one-arm
            hold; samples beyond it are turned back onto it [rad].
        seed_tilt: seeds' TCP-to-COM direction within this angle of the vertical [rad].
        seed_yaw: seeds' yaw about the hang line, uniform in +-seed_yaw [rad].
        seed_xy: seeds' horizontal TCP offset, uniform in +-seed_xy per axis [m].
        seed_lift: seeds' extra lift above the clearance, uniform in [0, seed_lift] [m].
        clearance: seeds' lowest board corner above the static boxes under it [m].
        stand_fraction: fraction of the seeds that stand the board on the grasp (COM
            above the TCP) instead of hanging it [-].
        num_seeds: seeds per round [-].
        seed_rounds: rounds of seeds drawn while none is feasible [-].
        eta: step size of the gradient step, ``g - eta (g - g_b)`` [-].
        sigma: standard deviation of the perturbation r, per component of g [m].
        sigma_decay: factor applied to sigma after an iteration without improvement [-].
        batch: candidates per iteration [-].
        max_iterations: iterations of the resampling [-].
        patience: iterations without improvement before the search stops [-].
        min_improvement: decrease of D that counts as an improvement [m^2].
        max_evaluations: board poses evaluated at most, seeds included [-].
        lam: lambda of the MTC objective (Eq. 15) [1/m^2].
        limit_floor_rad: IK solutions nearer a joint limit than this do not count [rad]:
            the joint paths' floor (``RedundancyParams.floor_rad``); measured on cutting
            seed 0, an intermediate whose holder was nearer its limits left no joint path
            out of it (the carry's next sample out of reach).
        sigma_floor: IK solutions whose smallest singular value of the TCP Jacobian is
            below this do not count [m or rad per rad]: measured on cutting seed 0, a
            holder at sigma_min 0.028 (its wrist at the edge of its reach) had no IK 3 mm
            along the carry out of the intermediate.
        pregrasp_m: how far the open hand backs off a grasp it releases or takes, whose
            pose must be collision-free (Feasibility, 4); 0: not checked [m]. The
            default is the shortest straight retreat and approach the motions use (3/8
            of ``PathOptions.approach_distance_m``): measured on the generated tasks,
            about a third of the regrasps the joint paths rejected had every approach
            start in the table (a hand grasping a low board from below).
        retreat_m: how far the open hand backs off a grasp it releases, whose pose must
            be clear too [m]; 0: not checked (the default). The motions retreat the
            longest distance the arm can follow, usually 8 cm, so 0.08 matches them
            better, but measured (drilling seeds 0 and 1, with ``near_rad`` 0.5) it left
            drilling 1 without a plan (no regrasp into its fourth operation passes)
            where without it the joint paths plan it.
        near_rad: the largest joint change [rad] from a grasp's IK solution to that of
            its backed-off pose (Feasibility, 4) that counts as joined by the straight
            motion (another branch is not); 0: not checked (the default: with 0.5 the
            search took other intermediates and drilling 1 ran out of rejections).
    """

    rho: float = 0.3
    margin: float = 0.05
    collision_margin: float = 0.01
    board_clearance: float = 0.05
    cone: float = 0.2
    seed_tilt: float = 0.12
    seed_yaw: float = 0.5
    seed_xy: float = 0.15
    seed_lift: float = 0.15
    clearance: float = 0.03
    stand_fraction: float = 0.0
    num_seeds: int = 192
    seed_rounds: int = 2
    eta: float = 0.1
    sigma: float = 0.04
    sigma_decay: float = 0.85
    batch: int = 32
    max_iterations: int = 25
    patience: int = 6
    min_improvement: float = 1e-5
    max_evaluations: int = 2000
    lam: float = 1.0
    pregrasp_m: float = 0.03
    retreat_m: float = 0.0
    near_rad: float = 0.0
    limit_floor_rad: float = 0.08
    sigma_floor: float = 0.05

    def __post_init__(self):
        positive = ("rho", "sigma", "lam")
        non_negative = (
            "pregrasp_m",
            "retreat_m",
            "near_rad",
            "limit_floor_rad",
            "sigma_floor",
            "collision_margin",
            "board_clearance",
            "cone",
            "seed_tilt",
            "seed_yaw",
            "seed_xy",
            "seed_lift",
            "clearance",
            "min_improvement",
        )
        for name in positive:
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise IntersectionInputError(f"IntersectionParams.{name} must be > 0, got {v}")
        for name in non_negative:
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise IntersectionInputError(f"IntersectionParams.{name} must be >= 0, got {v}")
        for name, lo, hi in (
            ("margin", 0.0, 1.0),
            ("eta", 0.0, 1.0),
            ("sigma_decay", 0.0, 1.0),
            ("stand_fraction", 0.0, 1.0),
        ):
            v = getattr(self, name)
            if not (lo <= v <= hi):
                raise IntersectionInputError(
                    f"IntersectionParams.{name} must lie in [{lo}, {hi}], got {v}"
                )
        for name in (
            "num_seeds",
            "seed_rounds",
            "batch",
            "max_iterations",
            "patience",
            "max_evaluations",
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < (0 if name == "max_iterations" else 1):
                raise IntersectionInputError(
                    f"IntersectionParams.{name} must be a positive integer, got {v}"
                )


@dataclass(frozen=True)
class HoldContext:
    """What the feasibility of a hold depends on.

    Attributes:
        X_WBase: {"left", "right"}: pose of each arm's base in the world (4, 4) [m].
        collision: the workcell's collision model (its board size is the board's).
        board: the board (size, mass).
        gripper: the gripper's friction model (its wrench box).
        tau_max: (7,) joint torque limits [N m].
        q7_samples: (S,) q7 values of the IK [rad].
        g: gravity [m/s^2].
    """

    X_WBase: Mapping[str, np.ndarray]
    collision: WorkcellCollisionModel
    board: BoardSpec
    gripper: GripperModel = field(default_factory=GripperModel)
    tau_max: np.ndarray = field(default_factory=lambda: TAU_MAX.copy())
    q7_samples: np.ndarray = field(default_factory=lambda: kinematics.sample_q7(DEFAULT_NUM_Q7))
    g: float = GRAVITY

    @classmethod
    def from_scenario(
        cls,
        scenario=None,
        board: BoardSpec | None = None,
        *,
        gripper: GripperModel | None = None,
        tau_max: np.ndarray | None = None,
        num_q7: int = DEFAULT_NUM_Q7,
        collision: WorkcellCollisionModel | None = None,
    ) -> HoldContext:
        """The context of a scenario's workcell (default: the ``Default`` scenario).

        Args:
            scenario: a :class:`bimanual.scenario.Scenario` or None.
            board: the task's board; default the scenario's (size and mass). The collision
                model uses this board's size.
            gripper: default ``GripperModel()``.
            tau_max: default the Panda's.
            num_q7: q7 samples of the IK.
            collision: a prebuilt model of the scenario (its board size must be the
                board's).
        """
        if scenario is None:
            from bimanual.scenario import load_scenario

            scenario = load_scenario()
        if board is None:
            board = BoardSpec(np.asarray(scenario.board.size_m, float), scenario.board.mass_kg)
        if collision is None:
            collision = WorkcellCollisionModel.from_scenario(scenario)
        if not np.allclose(collision.board_size, board.size_m, atol=1e-12):
            collision = _resized(collision, board.size_m)
        return cls(
            X_WBase={a: collision.X_WBase[a].copy() for a in ARMS},
            collision=collision,
            board=board,
            gripper=GripperModel() if gripper is None else gripper,
            tau_max=TAU_MAX.copy() if tau_max is None else np.asarray(tau_max, float),
            q7_samples=kinematics.sample_q7(num_q7),
        )

    @property
    def thickness(self) -> float:
        """The board's thickness, the holding fingers' opening [m]."""
        return float(self.board.size_m[2])

    def with_board(self, board: BoardSpec) -> HoldContext:
        """The same workcell with another board (mass or size)."""
        collision = self.collision
        if not np.allclose(collision.board_size, board.size_m, atol=1e-12):
            collision = _resized(collision, board.size_m)
        return replace(self, collision=collision, board=board)


def _resized(collision: WorkcellCollisionModel, size_m) -> WorkcellCollisionModel:
    """The same collision model with another board size."""
    return WorkcellCollisionModel(
        size_m,
        collision.boxes,
        collision.X_WBase["left"],
        collision.X_WBase["right"],
        self_collision=collision.self_collision,
        arm_names=collision.arm_names,
    )


@dataclass
class HoldConfiguration:
    """One configuration of a transition at the intermediate pose.

    Attributes:
        label: what happens there, e.g. ``"left+right"`` (both hold), ``"left alone"``.
        X_WB: (4, 4) the board pose [m] (the intermediate's).
        grasp: per arm, the grasp it holds, or None.
        q: per arm, joint positions (7,) [rad].
        parked: arms at a grasp pose with open fingers that do not hold the board.
        stability: the stability under gravity of the holding arms.
    """

    label: str
    X_WB: np.ndarray
    grasp: dict[str, Grasp | None]
    q: dict[str, np.ndarray]
    parked: tuple[str, ...]
    stability: StabilityResult

    def holding(self) -> tuple[str, ...]:
        return tuple(a for a in ARMS if self.grasp[a] is not None)


@dataclass
class Intersection:
    """An intermediate board pose and the transition's configurations there.

    Attributes:
        X_WB: (4, 4) the board pose [m].
        g: (6,) its vector ``[p_WB; rho v]`` [m].
        D: displacement from the start, ``1/2 ||g - g_b||^2`` [m^2].
        holders: the arms that hold the board alone, in order (one for
            :func:`find_intermediate`, two for :func:`find_shared_intermediate`).
        configurations: the sequence's configurations in order (module docstring).
        seed_D: D of the best feasible seed, before the resampling [m^2].
        iterations: resampling iterations run.
        evaluations: board poses evaluated.
    """

    X_WB: np.ndarray
    g: np.ndarray
    D: float
    holders: tuple[str, ...]
    configurations: list[HoldConfiguration]
    seed_D: float
    iterations: int
    evaluations: int

    @property
    def one_arm(self) -> list[HoldConfiguration]:
        """The configurations where one arm holds alone."""
        return [c for c in self.configurations if len(c.holding()) == 1]


# ---------------------------------------------------------------------------------------
# Pose vectors g and rotations
# ---------------------------------------------------------------------------------------


def pose_vector(X_WB: np.ndarray, X_WB_start: np.ndarray, rho: float) -> np.ndarray:
    """``g = [p_WB; rho v]`` (..., 6), v the rotation vector of ``R_WB R_WB_start^T``."""
    X = np.asarray(X_WB, dtype=float)
    lead = X.shape[:-2]
    R = X[..., :3, :3].reshape(-1, 3, 3) @ np.asarray(X_WB_start)[:3, :3].T
    v = Rotation.from_matrix(R).as_rotvec().reshape(*lead, 3)
    return np.concatenate((X[..., :3, 3], rho * v), axis=-1)


def pose_from_vector(g: np.ndarray, X_WB_start: np.ndarray, rho: float) -> np.ndarray:
    """Inverse of :func:`pose_vector`: (..., 6) -> (..., 4, 4)."""
    g = np.asarray(g, dtype=float)
    lead = g.shape[:-1]
    R = Rotation.from_rotvec(g.reshape(-1, 6)[:, 3:] / rho).as_matrix()
    X = np.zeros((R.shape[0], 4, 4))
    X[:, :3, :3] = R @ np.asarray(X_WB_start)[:3, :3]
    X[:, :3, 3] = g.reshape(-1, 6)[:, :3]
    X[:, 3, 3] = 1.0
    return X.reshape(*lead, 4, 4)


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n, 3, 3) smallest rotations taking unit vectors a (n, 3) to b (n, 3)."""
    axis = np.cross(a, b)
    s = np.linalg.norm(axis, axis=-1)
    c = np.einsum("ni,ni->n", a, b)
    angle = np.arctan2(s, c)
    # Antiparallel: any axis perpendicular to a.
    fallback = np.cross(a, np.array([1.0, 0.0, 0.0]))
    small = np.linalg.norm(fallback, axis=-1) < 1e-6
    fallback[small] = np.cross(a[small], np.array([0.0, 1.0, 0.0]))
    axis = np.where((s > 1e-12)[:, None], axis, fallback)
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    return Rotation.from_rotvec(axis * angle[:, None]).as_matrix()


def _com_direction(X_WB: np.ndarray, X_BG: np.ndarray) -> np.ndarray:
    """(n, 3) unit TCP-to-COM directions in the world for grasp X_BG."""
    d = -np.einsum("nij,j->ni", X_WB[:, :3, :3], X_BG[:3, 3])
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def _turn_about_tcp(X_WB: np.ndarray, X_BG: np.ndarray, R: np.ndarray) -> np.ndarray:
    """X_WB (n, 4, 4) turned by world rotations R (n, 3, 3) about the grasp's TCP."""
    p_G = X_WB[:, :3, 3] + np.einsum("nij,j->ni", X_WB[:, :3, :3], X_BG[:3, 3])
    out = X_WB.copy()
    out[:, :3, :3] = R @ X_WB[:, :3, :3]
    out[:, :3, 3] = p_G - np.einsum("nij,j->ni", out[:, :3, :3], X_BG[:3, 3])
    return out


def project_to_cone(X_WB: np.ndarray, X_BG: np.ndarray, cone: float) -> np.ndarray:
    """Force-balance projection of board poses for a one-arm hold at grasp X_BG.

    Where the TCP-to-COM direction d is more than ``cone`` [rad] from the vertical (down
    if d points down, up otherwise), the board is turned about the TCP, by the smallest
    rotation, until d lies on the cone's rim; other poses are returned unchanged.
    """
    X_WB = np.asarray(X_WB, dtype=float)
    d = _com_direction(X_WB, X_BG)
    target = np.where((d[:, 2] <= 0)[:, None], _DOWN, -_DOWN)
    angle = np.arccos(np.clip(np.einsum("ni,ni->n", d, target), -1.0, 1.0))
    far = angle > cone
    if not np.any(far):
        return X_WB
    axis = np.cross(d[far], target[far])
    axis /= np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), 1e-12)
    R = Rotation.from_rotvec(axis * (angle[far] - cone)[:, None]).as_matrix()
    out = X_WB.copy()
    out[far] = _turn_about_tcp(X_WB[far], X_BG, R)
    return out


# ---------------------------------------------------------------------------------------
# Batched feasibility of a sequence of holds
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class HoldStep:
    """One configuration of a transition, to be checked at candidate board poses.

    Attributes:
        label: a name for reports.
        grasp: per arm, the grasp it holds (None: it does not hold the board).
        place: per arm, the grasp whose IK places the arm (None: the arm stays at its
            fixed configuration).
        parked: arms placed at a grasp with open fingers that do not hold the board
            (their grippers are not checked against the board).
        near: per arm, a grasp whose IK solution (at the same pose) is the reference of
            this step's IK for the arm, which then takes the nearest solution (a
            pre-grasp reached by a straight motion from its grasp, :func:`pregrasp`).
    """

    label: str
    grasp: Mapping[str, Grasp | None]
    place: Mapping[str, Grasp | None]
    parked: tuple[str, ...] = ()
    near: Mapping[str, Grasp] = field(default_factory=dict)

    def holding(self) -> tuple[str, ...]:
        return tuple(a for a in ARMS if self.grasp.get(a) is not None)


def pregrasp(grasp: Grasp, distance_m: float) -> Grasp:
    """The open hand's pose ``distance_m`` back from ``grasp`` along its approach axis
    z_G (before it takes the grasp, after it lets go), as a grasp of its own id."""
    X = np.array(grasp.X_BG)
    X[:3, 3] -= distance_m * X[:3, 2]
    return Grasp(f"{grasp.id}@-{distance_m:g}", X, grasp.edge, grasp.s, grasp.flip)


def pregrasp_steps(holder: str, holder_grasp: Grasp, grasps, distance_m: float) -> list:
    """The holder alone while the other arm's open hand is backed off each of
    ``grasps`` (None entries skipped) by ``distance_m`` (Feasibility, 4); [] if 0."""
    other = _other(holder)
    if not distance_m > 0.0:
        return []
    return [
        HoldStep(f"{holder} alone, {other} off {g.id}", {holder: holder_grasp, other: None},
                 {holder: holder_grasp, other: pregrasp(g, distance_m)}, near={other: g})
        for g in grasps
        if g is not None
    ]  # fmt: skip


class _Evaluator:
    """Feasibility of hold steps at N candidate board poses, with shared IK results."""

    def __init__(self, ctx: HoldContext, X_WB: np.ndarray, q_fixed, q_ref, params):
        self.ctx = ctx
        self.X = X_WB
        self.n = X_WB.shape[0]
        self.q_fixed = q_fixed
        self.q_ref = q_ref
        self.params = params
        self._ik: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] = {}
        self._u1: dict[tuple[str, str], np.ndarray] = {}  # one-arm u per (arm, grasp id)
        self._near: np.ndarray | None = None  # board too near a static box (-1: unknown)
        self.opening = min(ctx.thickness, OPEN_FINGER_OPENING)
        g_W = np.array([0.0, 0.0, -ctx.g])
        self.g_base = {a: ctx.X_WBase[a][:3, :3].T @ g_W for a in ARMS}

    def ik(self, arm: str, grasp: Grasp, idx: np.ndarray, near: Grasp | None = None):
        """IK of (arm, grasp) at candidates idx (computed where not yet); ok (len(idx),).
        With ``near``, the solution nearest the IK of (arm, near) at the same pose (none
        where that has none)."""
        key = (arm, grasp.id)
        if key not in self._ik:
            self._ik[key] = (np.full((self.n, NUM_JOINTS), np.nan), np.zeros(self.n, bool))
        q, done = self._ik[key]
        todo = idx[~done[idx]]
        if todo.size:
            floor = self.params.limit_floor_rad
            inv = np.linalg.inv(self.ctx.X_WBase[arm])
            if near is None:
                q[todo], _ = kinematics.best_ik(inv @ self.X[todo] @ grasp.X_BG,
                                                self.ctx.q7_samples, self.q_ref[arm],
                                                min_limit_distance=floor)  # fmt: skip
            else:
                has = todo[self.ik(arm, near, todo)]
                if has.size:
                    q_near = self._ik[(arm, near.id)][0][has]
                    q[has], _ = kinematics.best_ik(inv @ self.X[has] @ grasp.X_BG,
                                                   self.ctx.q7_samples, q_near, tie_rtol=1.0,
                                                   min_limit_distance=floor)  # fmt: skip
                    if self.params.near_rad > 0.0:  # a straight motion joins it
                        far = np.max(np.abs(q[has] - q_near), axis=-1) > self.params.near_rad
                        q[has[far]] = np.nan
            if self.params.sigma_floor > 0.0:
                bad = todo[np.all(np.isfinite(q[todo]), axis=-1)]
                if bad.size:
                    low = kinematics.min_singular_value(q[bad]) < self.params.sigma_floor
                    q[bad[low]] = np.nan
            done[todo] = True
        return np.all(np.isfinite(q[idx]), axis=-1)

    def q(self, step: HoldStep, arm: str, idx: np.ndarray) -> np.ndarray:
        grasp = step.place.get(arm)
        if grasp is None:
            return np.broadcast_to(self.q_fixed[arm], (idx.size, NUM_JOINTS))
        return self._ik[(arm, grasp.id)][0][idx]

    def stability(self, step: HoldStep, idx: np.ndarray) -> np.ndarray:
        """u of the step's holders under gravity at candidates idx (IK done)."""
        holders = step.holding()
        X_BG = np.array([step.grasp[a].X_BG for a in holders])
        q = np.stack([self.q(step, a, idx) for a in holders], axis=1)
        res = check_stability_batch(
            self.X[idx],
            np.broadcast_to(X_BG, (idx.size, *X_BG.shape)),
            q,
            np.array([self.ctx.X_WBase[a] for a in holders]),
            self.ctx.board.mass_kg,
            None,
            gripper=self.ctx.gripper,
            tau_max=self.ctx.tau_max,
            g=self.ctx.g,
            finger_opening=self.opening,
        )
        if len(holders) == 1:
            a = holders[0]
            self._u1.setdefault((a, step.grasp[a].id), np.full(self.n, np.inf))[idx] = res.u
        return res.u

    def two_arm_bound(self, step: HoldStep, idx: np.ndarray) -> np.ndarray:
        """An upper bound of a two-arm step's u at idx: one arm carries the board as in
        its one-arm hold (u already known) and the other only its own weight (its
        gravity torques), a feasible point of the LP. inf where no one-arm u is known."""
        bound = np.full(idx.size, np.inf)
        for a in ARMS:
            u1 = self._u1.get((a, step.grasp[a].id))
            if u1 is None:
                continue
            b = _other(a)
            tau_g = gravity_torques(
                self.q(step, b, idx), g_Base=self.g_base[b], finger_opening=self.opening
            )
            u_b = np.max(np.abs(tau_g) / self.ctx.tau_max, axis=-1)
            bound = np.minimum(bound, np.maximum(u1[idx], u_b))
        return bound

    def collides(self, step: HoldStep, idx: np.ndarray) -> np.ndarray:
        """Whether the step collides at candidates idx, or its board comes closer than
        ``params.board_clearance`` to a static box."""
        near = self.board_near(idx)
        holders = step.holding()
        w = [self.ctx.thickness if a in holders else OPEN_FINGER_OPENING for a in ARMS]
        return (
            self.ctx.collision.in_collision(
                self.q(step, "left", idx),
                self.q(step, "right", idx),
                self.X[idx],
                held_by=tuple(sorted(set(holders) | set(step.parked))),
                finger_openings=(w[0], w[1]),
                margin=self.params.collision_margin,
            )
            | near
        )

    def board_near(self, idx: np.ndarray) -> np.ndarray:
        """Whether the board at candidates idx is closer than ``params.board_clearance``
        to a static box (exact box-box distances; computed once per candidate)."""
        if self._near is None:
            self._near = np.full(self.n, -1, dtype=np.int8)
        todo = idx[self._near[idx] < 0]
        if todo.size:
            d = np.full(todo.size, np.inf)
            size = self.ctx.collision.board_size
            for box in self.ctx.collision.boxes:
                d = np.minimum(d, box_box_signed_distance(self.X[todo], size, box.X_WBox,
                                                          box.size))  # fmt: skip
            self._near[todo] = d < self.params.board_clearance
        return self._near[idx].astype(bool)

    def feasible(self, steps: Sequence[HoldStep], alive: np.ndarray) -> np.ndarray:
        """Candidates (bool mask) where every step is feasible, among ``alive``.

        Cheap checks first, pruning as they go: each step's IK and stability in order,
        then each step's collisions."""
        alive = alive.copy()
        limit = 1.0 - self.params.margin
        holds = set()  # the holds checked (stability depends on the holders alone)
        for step in sorted(steps, key=lambda st: len(st.holding())):
            for arm in ARMS:
                grasp = step.place.get(arm)
                idx = np.flatnonzero(alive)
                if grasp is not None and idx.size:
                    alive[idx] = self.ik(arm, grasp, idx, step.near.get(arm))
            idx = np.flatnonzero(alive)
            hold = tuple((a, step.grasp[a].id, step.place[a].id) for a in step.holding())
            if hold in holds:
                continue
            holds.add(hold)
            if len(step.holding()) == 2 and idx.size:
                # Candidates whose bound proves the hold stable need no LP.
                idx = idx[self.two_arm_bound(step, idx) > limit]
            if step.holding() and idx.size:
                alive[idx] = self.stability(step, idx) <= limit
        for step in steps:
            idx = np.flatnonzero(alive)
            if idx.size:
                alive[idx] = ~self.collides(step, idx)
        return alive


def evaluate_sequence(
    ctx: HoldContext,
    X_WB: np.ndarray,
    steps: Sequence[HoldStep],
    q_fixed: Mapping[str, np.ndarray],
    params: IntersectionParams | None = None,
) -> np.ndarray:
    """Whether each of N candidate board poses (N, 4, 4) supports every step (N,) bool.

    Each step is checked as in the module docstring: IK of each placed arm (reference
    ``q_fixed``), stability of its holders under gravity (``u <= 1 - margin``), and
    collisions; an arm without a grasp to place stays at ``q_fixed[arm]``.
    """
    params = IntersectionParams() if params is None else params
    X_WB = np.asarray(X_WB, dtype=float).reshape(-1, 4, 4)
    q_fixed = {a: np.asarray(q_fixed[a], dtype=float) for a in ARMS}
    ev = _Evaluator(ctx, X_WB, q_fixed, q_fixed, params)
    return ev.feasible(steps, np.ones(X_WB.shape[0], dtype=bool))


# ---------------------------------------------------------------------------------------
# Seeds by force balance
# ---------------------------------------------------------------------------------------


def _box_tops(collision: WorkcellCollisionModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per static box: axis-aligned footprint (lo (b, 2), hi (b, 2)) and top z (b,)."""
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    lo, hi, top = [], [], []
    for box in collision.boxes:
        P = (corners * 0.5 * box.size) @ box.X_WBox[:3, :3].T + box.X_WBox[:3, 3]
        lo.append(P[:, :2].min(axis=0))
        hi.append(P[:, :2].max(axis=0))
        top.append(P[:, 2].max())
    return np.array(lo).reshape(-1, 2), np.array(hi).reshape(-1, 2), np.array(top)


def _lift_clear(ctx: HoldContext, X_WB: np.ndarray, clearance: float) -> np.ndarray:
    """Lift (n,) [m] that puts each board's lowest corner ``clearance`` above the static
    boxes whose footprint overlaps the board's (0 where it already is)."""
    h = 0.5 * ctx.board.size_m
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
    P = np.einsum("nij,kj->nki", X_WB[:, :3, :3], corners) + X_WB[:, None, :3, 3]
    lo_b, hi_b = P[..., :2].min(axis=1), P[..., :2].max(axis=1)
    z_low = P[..., 2].min(axis=1)
    lo, hi, top = _box_tops(ctx.collision)
    if top.size == 0:
        return np.zeros(X_WB.shape[0])
    overlap = np.all((lo_b[:, None] <= hi[None]) & (hi_b[:, None] >= lo[None]), axis=-1)
    floor = np.max(np.where(overlap, top[None], -np.inf), axis=1)
    return np.maximum(0.0, floor + clearance - z_low)


def balanced_seeds(
    ctx: HoldContext,
    X_WB_start: np.ndarray,
    grasp: Grasp,
    n: int,
    params: IntersectionParams,
    rng: np.random.Generator,
    stand: np.ndarray | None = None,
) -> np.ndarray:
    """n board poses (n, 4, 4) where grasp ``grasp`` balances the board (module docstring).

    Args:
        stand: (n,) bool, seeds that stand the board on the grasp (default: a
            ``params.stand_fraction`` of them at random).
    """
    X0 = np.asarray(X_WB_start, dtype=float)
    if stand is None:
        stand = rng.random(n) < params.stand_fraction
    # Target directions of TCP -> COM: within seed_tilt of the vertical (uniform in the cap).
    cos_t = 1.0 - rng.random(n) * (1.0 - np.cos(params.seed_tilt))
    az = rng.uniform(0.0, 2.0 * np.pi, n)
    sin_t = np.sqrt(np.maximum(0.0, 1.0 - cos_t**2))
    target = np.column_stack((sin_t * np.cos(az), sin_t * np.sin(az), -cos_t))
    target[stand, 2] *= -1.0
    yaw = rng.uniform(-params.seed_yaw, params.seed_yaw, n)
    dxy = rng.uniform(-params.seed_xy, params.seed_xy, (n, 2))
    extra = rng.uniform(0.0, params.seed_lift, n)

    X = np.broadcast_to(X0, (n, 4, 4)).copy()
    d = _com_direction(X, grasp.X_BG)
    R = _rotation_between(d, target)
    R = Rotation.from_rotvec(target * yaw[:, None]).as_matrix() @ R
    X = _turn_about_tcp(X, grasp.X_BG, R)
    X[:, :2, 3] += dxy
    X[:, 2, 3] += _lift_clear(ctx, X, params.clearance) + extra
    return X


# ---------------------------------------------------------------------------------------
# The search
# ---------------------------------------------------------------------------------------


def _rng(rng) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or isinstance(rng, bool) or not isinstance(rng, int | np.integer):
        raise IntersectionInputError(f"rng must be a numpy Generator or an int seed, got {rng!r}")
    return np.random.default_rng(int(rng))


def _other(arm: str) -> str:
    if arm not in ARMS:
        raise IntersectionInputError(f"unknown arm {arm!r}; arms are {ARMS}")
    return "right" if arm == "left" else "left"


def _start_q(q_start: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    out = {}
    for a in ARMS:
        if a not in q_start:
            raise IntersectionInputError(f"q_start needs a configuration for arm {a!r}")
        q = np.asarray(q_start[a], dtype=float)
        if q.shape != (NUM_JOINTS,) or not np.all(np.isfinite(q)):
            raise IntersectionInputError(f"q_start[{a!r}] must be 7 finite joint positions")
        out[a] = q
    return out


def _check_pose(X, name: str) -> np.ndarray:
    X = np.asarray(X, dtype=float)
    if X.shape != (4, 4) or not np.all(np.isfinite(X)):
        raise IntersectionInputError(f"{name} must be a finite (4, 4) pose")
    R = X[:3, :3]
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
        raise IntersectionInputError(f"{name} must be a rigid transform")
    return X


@dataclass
class _Search:
    """State of one resampling search: the best candidate and the counts."""

    g: np.ndarray | None = None
    X: np.ndarray | None = None
    key: tuple = ()
    seed_D: float = np.inf
    evaluations: int = 0
    iterations: int = 0
    extra: dict = field(default_factory=dict)


def _resample(
    X_WB_start: np.ndarray,
    params: IntersectionParams,
    rng: np.random.Generator,
    seeds,
    score,
    project,
    target: int = 0,
) -> _Search:
    """Directional gradient resampling (module docstring), generic in what is scored.

    Args:
        seeds: callable(round) -> (n, 4, 4) candidate poses and (n,) family labels.
        score: callable(X (n, 4, 4), best rank so far) -> rank (n,) int; candidates are
            compared by (rank, -D); rank < 0 is infeasible. A candidate ranked below the
            best so far cannot win, so score may rank it -1 without evaluating it fully.
        project: callable(X, family) -> X, the force-balance projection.
        target: seed rounds continue until a candidate reaches this rank.
    """
    g_b = np.r_[X_WB_start[:3, 3], np.zeros(3)]
    S = _Search()
    best_rank, best_D, best_family = -1, np.inf, 0

    def consider(X, family):
        nonlocal best_rank, best_D, best_family
        rank = score(X, best_rank)
        S.evaluations += X.shape[0]
        G = pose_vector(X, X_WB_start, params.rho)
        D = 0.5 * np.sum((G - g_b) ** 2, axis=-1)
        ok = rank >= 0
        if not np.any(ok):
            return False
        # Best by (rank desc, D asc).
        order = np.lexsort((D, -rank))
        i = order[0]
        better = rank[i] > best_rank or (
            rank[i] == best_rank and D[i] < best_D - params.min_improvement
        )
        if better:
            best_rank, best_D, best_family = int(rank[i]), float(D[i]), int(family[i])
            S.g, S.X = G[i], X[i]
        return better

    for r in range(params.seed_rounds):
        budget = params.max_evaluations - S.evaluations
        if budget <= 0:
            break
        X, family = seeds(r)
        X, family = X[:budget], family[:budget]
        consider(X, family)
        if best_rank >= target:
            break
    if best_rank < 0:
        S.key = (best_rank, best_D)
        return S
    S.seed_D = best_D

    sigma = params.sigma
    stall = 0
    while S.iterations < params.max_iterations and stall < params.patience:
        budget = params.max_evaluations - S.evaluations
        if budget <= 0:
            break
        m = min(params.batch, budget)
        S.iterations += 1
        step = S.g - params.eta * (S.g - g_b)
        noise = rng.normal(0.0, sigma, (m, 6))
        noise[0] = 0.0
        G = step + noise
        X = project(pose_from_vector(G, X_WB_start, params.rho), best_family)
        if consider(X, np.full(m, best_family)):
            stall = 0
        else:
            stall += 1
            sigma *= params.sigma_decay
    S.key = (best_rank, best_D)
    return S


def _configurations(
    ctx: HoldContext, X_WB: np.ndarray, steps: Sequence[HoldStep], q0, params, q_ref=None
) -> list[HoldConfiguration]:
    """The steps' configurations at one pose (the evaluator's IK), each with the
    StabilityResult of its holders under gravity."""
    ev = _Evaluator(ctx, X_WB[None], q0, q0 if q_ref is None else q_ref, params)
    ev.feasible(steps, np.ones(1, dtype=bool))
    one = np.zeros(1, dtype=int)
    out = []
    for step in steps:
        q = {a: np.array(ev.q(step, a, one)[0]) for a in ARMS}
        holders = step.holding()
        stability = check_stability(
            X_WB,
            [step.grasp[a] for a in holders],
            [q[a] for a in holders],
            [ctx.X_WBase[a] for a in holders],
            ctx.board.mass_kg,
            gripper=ctx.gripper,
            tau_max=ctx.tau_max,
            g=ctx.g,
            finger_opening=ev.opening,
        )
        out.append(
            HoldConfiguration(
                label=step.label,
                X_WB=np.array(X_WB),
                grasp={a: step.grasp.get(a) for a in ARMS},
                q=q,
                parked=tuple(step.parked),
                stability=stability,
            )
        )
    return out


def transition_steps(
    holder: str,
    holder_grasp: Grasp,
    other_before: Grasp | None,
    other_after: Grasp | None,
) -> list[HoldStep]:
    """The configurations of one arm's regrasp at the intermediate pose (module
    docstring): [(holder, other_before)], holder alone, [(holder, other_after)]."""
    other = _other(holder)
    steps = []
    if other_before is not None:
        steps.append(
            HoldStep(
                f"{holder}+{other}",
                {holder: holder_grasp, other: other_before},
                {holder: holder_grasp, other: other_before},
            )
        )
    steps.append(
        HoldStep(
            f"{holder} alone",
            {holder: holder_grasp, other: None},
            {holder: holder_grasp, other: other_before},
            parked=(other,) if other_before is not None else (),
        )
    )
    if other_after is not None:
        steps.append(
            HoldStep(
                f"{holder}+{other} after",
                {holder: holder_grasp, other: other_after},
                {holder: holder_grasp, other: other_after},
            )
        )
    return steps


def find_intermediate(
    ctx: HoldContext,
    X_WB_start: np.ndarray,
    holder: str,
    holder_grasp: Grasp,
    other_before: Grasp | None,
    other_after: Grasp | None,
    q_start: Mapping[str, np.ndarray],
    params: IntersectionParams | None = None,
    rng: np.random.Generator | int = 0,
    *,
    seeds: np.ndarray | None = None,
    q_ref: Mapping[str, np.ndarray] | None = None,
    exclude=(),
    exclude_radius: tuple[float, float] = (0.08, 0.35),
) -> Intersection | None:
    """A board pose where ``holder`` alone holds the board with ``holder_grasp``, near
    the start (module docstring).

    Args:
        ctx: the workcell, board and gripper.
        X_WB_start: (4, 4) the board's pose before the transition [m].
        holder: ``"left"`` or ``"right"``, the arm that keeps its grasp.
        holder_grasp: its grasp.
        other_before: the other arm's grasp before (it releases it at the intermediate),
            or None (it does not hold the board).
        other_after: the other arm's grasp after (it takes it at the intermediate), or
            None.
        q_start: {"left", "right"}: the arms' configurations at the start [rad] (IK
            reference; the other arm's configuration when it has no grasp before).
        params: the search's parameters.
        rng: a numpy Generator or an int seed.
        seeds: (n, 4, 4) board poses to start from instead of the force-balance seeds
            drawn around the start (one round, the start pose not added): e.g. the poses
            a :class:`HangTable` found feasible. None: ``params.seed_rounds`` rounds of
            :func:`balanced_seeds` around the start.
        q_ref: {"left", "right"}: the IK's reference configurations (its tie-breaker,
            :func:`bimanual.core.kinematics.best_ik`); default ``q_start``.
        exclude: board poses (n, 4, 4) to keep away from (e.g. intermediates whose
            motions were rejected): a pose within ``exclude_radius`` (position [m],
            rotation angle [rad]) of one of them is infeasible.

    Returns:
        The :class:`Intersection` of least displacement D found, or None when no seed
        round gives a feasible pose within the limits.
    """
    params = IntersectionParams() if params is None else params
    X0 = _check_pose(X_WB_start, "X_WB_start")
    _other(holder)
    q0 = _start_q(q_start)
    qr = q0 if q_ref is None else _start_q(q_ref)
    gen = _rng(rng)
    steps = transition_steps(holder, holder_grasp, other_before, other_after)
    checks = steps + pregrasp_steps(holder, holder_grasp, (other_before, other_after),
                                    params.pregrasp_m)  # fmt: skip
    checks += pregrasp_steps(holder, holder_grasp, (other_before,), params.retreat_m)
    if seeds is not None:
        seeds = np.asarray(seeds, dtype=float).reshape(-1, 4, 4)
        params = replace(params, seed_rounds=1)

    def seed_poses(round_):
        if seeds is not None:
            return seeds, np.zeros(seeds.shape[0], dtype=int)
        n = params.num_seeds
        X = balanced_seeds(ctx, X0, holder_grasp, n, params, gen)
        if round_ == 0:
            X = np.concatenate((X0[None], X))
        return X, np.zeros(X.shape[0], dtype=int)

    ex = np.asarray(exclude, dtype=float).reshape(-1, 4, 4)

    def away(X):
        if not len(ex):
            return np.ones(X.shape[0], dtype=bool)
        dp = np.linalg.norm(X[:, None, :3, 3] - ex[None, :, :3, 3], axis=-1)
        c = 0.5 * (np.einsum("nij,mij->nm", X[:, :3, :3], ex[:, :3, :3]) - 1.0)
        angle = np.arccos(np.clip(c, -1.0, 1.0))
        near = (dp < exclude_radius[0]) & (angle < exclude_radius[1])
        return ~near.any(axis=1)

    def score(X, best_rank):
        ev = _Evaluator(ctx, X, q0, qr, params)
        ok = ev.feasible(checks, away(X))
        return np.where(ok, 0, -1)

    def project(X, family):
        return project_to_cone(X, holder_grasp.X_BG, params.cone)

    if seeds is not None and len(ex):
        seeds = seeds[away(seeds)]
    if seeds is not None and seeds.shape[0] == 0:
        return None
    S = _resample(X0, params, gen, seed_poses, score, project)
    if S.g is None:
        return None
    return Intersection(
        X_WB=S.X,
        g=S.g,
        D=S.key[1],
        holders=(holder,),
        configurations=_configurations(ctx, S.X, steps, q0, params, qr),
        seed_D=S.seed_D,
        iterations=S.iterations,
        evaluations=S.evaluations,
    )


# ---------------------------------------------------------------------------------------
# The transition oracle: one holder grasp over a fixed set of hanging poses
# ---------------------------------------------------------------------------------------


def reference_poses(centre_m, yaws_rad) -> np.ndarray:
    """Level board poses (k, 4, 4) centred at ``centre_m`` (3,) [m], one per yaw about the
    world z axis [rad]."""
    yaws = np.asarray(yaws_rad, dtype=float).reshape(-1)
    X = np.tile(np.eye(4), (yaws.size, 1, 1))
    c, s = np.cos(yaws), np.sin(yaws)
    X[:, 0, 0], X[:, 0, 1], X[:, 1, 0], X[:, 1, 1] = c, -s, s, c
    X[:, :3, 3] = np.asarray(centre_m, dtype=float)
    return X


def hang_seeds(
    ctx: HoldContext,
    grasp: Grasp,
    X_WB_refs: np.ndarray,
    n: int,
    params: IntersectionParams,
    rng: np.random.Generator,
) -> np.ndarray:
    """The reference poses followed by n force-balance seeds of ``grasp``, split evenly
    among them (:func:`balanced_seeds` around each reference): (k + n, 4, 4)."""
    refs = np.asarray(X_WB_refs, dtype=float).reshape(-1, 4, 4)
    counts = np.full(refs.shape[0], n // refs.shape[0])
    counts[: n % refs.shape[0]] += 1
    parts = [refs] + [
        balanced_seeds(ctx, X, grasp, int(c), params, rng)
        for X, c in zip(refs, counts, strict=True)
        if c > 0
    ]
    return np.concatenate(parts)


class HangTable:
    """The transition oracle of one holder grasp: which regrasps of the other arm are
    feasible at a fixed set of candidate board poses (module docstring, "Transition
    oracle").

    For holder ``holder`` keeping ``holder_grasp`` and n poses ``X_WB`` (typically
    :func:`hang_seeds`), the checks of :func:`find_intermediate` are split by what they
    depend on and evaluated once per pose and grasp, lazily, with shared IK:

    - ``holds`` (n,): the holder alone is stable (its IK, one-arm stability);
    - release(g_b): the two-arm hold (g_h, g_b) (IK, stability, collisions) and the
      holder alone with the other arm parked at g_b (collisions); release(None): the
      holder alone with the other arm at ``q_free`` (collisions);
    - take(g_a): the two-arm hold (g_h, g_a);
    - both: the other arm's open hand backed off the grasp (``params.pregrasp_m``;
      release also ``params.retreat_m``; Feasibility, 4).

    A regrasp g_b -> g_a is feasible at a pose where ``holds``, release(g_b) and
    take(g_a) all hold, which is exactly the feasibility of that pose for
    :func:`find_intermediate` with the same IK reference ``q_ref`` (and the free arm at
    ``q_free``). So ``find_intermediate(..., seeds=X_WB, q_ref=q_ref)`` returns None if
    and only if :meth:`feasible` is False, and :meth:`seeds` gives the poses that
    search can start from.

    Attributes:
        holder, other: the arm that holds alone and the one that regrasps.
        grasp: the holder's grasp.
        X_WB: (n, 4, 4) the candidate poses [m].
        holds: (n,) bool, the holder alone is stable there.
    """

    def __init__(
        self,
        ctx: HoldContext,
        holder: str,
        holder_grasp: Grasp,
        X_WB: np.ndarray,
        q_ref: Mapping[str, np.ndarray],
        params: IntersectionParams | None = None,
    ):
        self.params = IntersectionParams() if params is None else params
        self.ctx = ctx
        self.holder, self.other = holder, _other(holder)
        self.grasp = holder_grasp
        self.X_WB = np.asarray(X_WB, dtype=float).reshape(-1, 4, 4)
        self.q_ref = _start_q(q_ref)
        self.n = self.X_WB.shape[0]
        self._limit = 1.0 - self.params.margin
        self._ev = _Evaluator(ctx, self.X_WB, dict(self.q_ref), self.q_ref, self.params)
        self._both: dict[object, tuple[np.ndarray, np.ndarray]] = {}
        self._release: dict[object, np.ndarray] = {}
        self.holds = np.zeros(self.n, dtype=bool)
        idx = np.arange(self.n)
        if self.n:
            idx = idx[self._ev.ik(holder, holder_grasp, idx)]
        if idx.size:
            alone = HoldStep("alone", {holder: holder_grasp, self.other: None},
                             {holder: holder_grasp, self.other: None})  # fmt: skip
            self.holds[idx] = self._ev.stability(alone, idx) <= self._limit

    def _pair(self, grasp: Grasp) -> HoldStep:
        g = {self.holder: self.grasp, self.other: grasp}
        return HoldStep("both", g, dict(g))

    def _both_ok(self, grasp: Grasp, idx: np.ndarray) -> np.ndarray:
        """Whether the two-arm hold (holder grasp, ``grasp``) is feasible at poses idx
        (IK, stability, collisions; idx among ``holds``), cached per pose."""
        val, known = self._both.setdefault(
            grasp.id, (np.zeros(self.n, dtype=bool), np.zeros(self.n, dtype=bool))
        )
        todo = idx[~known[idx]]
        if todo.size:
            ev, step = self._ev, self._pair(grasp)
            alive = todo[ev.ik(self.other, grasp, todo)]
            if alive.size:
                lp = ev.two_arm_bound(step, alive) > self._limit
                if lp.any():
                    stable = np.ones(alive.size, dtype=bool)
                    stable[lp] = ev.stability(step, alive[lp]) <= self._limit
                    alive = alive[stable]
            if alive.size:
                alive = alive[~ev.collides(step, alive)]
            if alive.size:
                alive = alive[self._off_ok(grasp, alive, self.params.pregrasp_m)]
            val[alive] = True
            known[todo] = True
        return val[idx]

    def _off_ok(self, grasp: Grasp, idx: np.ndarray, distance_m: float) -> np.ndarray:
        """Whether the other arm's open hand backed off ``grasp`` by ``distance_m`` is
        clear while the holder holds alone, at poses idx (where the grasp's IK exists;
        Feasibility, 4), cached per pose."""
        val, known = self._both.setdefault(
            (grasp.id, distance_m), (np.ones(self.n, dtype=bool), np.zeros(self.n, dtype=bool))
        )
        todo = idx[~known[idx]]
        for pre in pregrasp_steps(self.holder, self.grasp, (grasp,), distance_m):
            alive = todo[self._ev.ik(self.other, pre.place[self.other], todo, grasp)]
            alive = alive[~self._ev.collides(pre, alive)] if alive.size else alive
            val[todo] = False
            val[alive] = True
        known[todo] = True
        return val[idx]

    def release(self, other_before: Grasp | None, q_free=None) -> np.ndarray:
        """(n,) bool: poses where the holder holds alone after the other arm lets go of
        ``other_before`` (None: the other arm holds nothing and stays at ``q_free``
        (7,) [rad], default its IK reference ``q_ref[other]``)."""
        if other_before is None:
            q = self.q_ref[self.other] if q_free is None else np.asarray(q_free, float)
            key = ("free", q.tobytes())
        else:
            key = other_before.id
        if key in self._release:
            return self._release[key]
        out = np.zeros(self.n, dtype=bool)
        idx = np.flatnonzero(self.holds)
        h, o = self.holder, self.other
        if other_before is None:
            ev = copy.copy(self._ev)  # shares the IK; the free arm elsewhere
            ev.q_fixed = {h: self.q_ref[h], o: q}
            step = HoldStep("alone", {h: self.grasp, o: None}, {h: self.grasp, o: None})
        else:
            ev = self._ev
            idx = idx[self._both_ok(other_before, idx)]
            idx = idx[self._off_ok(other_before, idx, self.params.retreat_m)]
            step = HoldStep("alone", {h: self.grasp, o: None},
                            {h: self.grasp, o: other_before}, parked=(o,))  # fmt: skip
        if idx.size:
            out[idx[~ev.collides(step, idx)]] = True
        self._release[key] = out
        return out

    def take(self, other_after: Grasp | None, among: np.ndarray, first: bool = False):
        """(n,) bool: the poses of ``among`` (bool (n,)) where the other arm can take
        ``other_after`` (None: it takes nothing, every pose of ``among``). With
        ``first``, poses are checked in blocks of ``params.batch`` until one is found
        (the others stay False)."""
        among = np.asarray(among, dtype=bool)
        if other_after is None:
            return among.copy()
        out = np.zeros(self.n, dtype=bool)
        idx = np.flatnonzero(among)
        block = self.params.batch if first else max(idx.size, 1)
        for k in range(0, idx.size, block):
            sub = idx[k : k + block]
            out[sub] = self._both_ok(other_after, sub)
            if first and out[sub].any():
                break
        return out

    def feasible(self, other_before: Grasp | None, other_after: Grasp | None, q_free=None):
        """Whether some pose supports the regrasp ``other_before`` -> ``other_after``."""
        return bool(self.take(other_after, self.release(other_before, q_free), True).any())

    def seeds(self, other_before: Grasp | None, other_after: Grasp | None, q_free=None):
        """(k, 4, 4) every pose that supports the regrasp (empty if none)."""
        return self.X_WB[self.take(other_after, self.release(other_before, q_free))]


def shared_hold_possible(ctx: HoldContext, grasp_1: Grasp, grasp_2: Grasp, margin: float) -> bool:
    """A necessary condition for a board pose where each of two grasps alone holds the
    board against gravity (module docstring, MTC).

    Alone, gripper i must apply the weight's wrench about its TCP: with d the unit
    direction of gravity in the board frame and c_i the TCP-to-COM vector,
    ``m_i = m g R_GiB (c_i x d)`` and ``f_i = -m g R_GiB d`` in G_i, each component
    within ``(1 - margin)`` of its box limit. These are 12 pairs of linear inequalities
    on d, a bounded convex polytope symmetric about 0; a unit d satisfying them exists
    only if its farthest vertex from 0 lies at distance >= 1. (The joint torque limits
    only shrink the set further.)
    """
    w_min, w_max = ctx.gripper.wrench_box()
    lim = (1.0 - margin) * np.minimum(np.abs(w_min), np.abs(w_max)) / (ctx.board.mass_kg * ctx.g)
    rows, rhs = [], []
    for grasp in (grasp_1, grasp_2):
        R_GB = grasp.X_BG[:3, :3].T
        c = -grasp.X_BG[:3, 3]
        cx = np.array([[0.0, -c[2], c[1]], [c[2], 0.0, -c[0]], [-c[1], c[0], 0.0]])
        rows += [R_GB @ cx, R_GB]
        rhs += [lim[:3], lim[3:]]
    A = np.concatenate(rows)  # |A d| <= b, component-wise
    b = np.concatenate(rhs)
    A2, b2 = np.concatenate((A, -A)), np.concatenate((b, b))
    idx = np.array(list(combinations(range(A2.shape[0]), 3)))
    M = A2[idx]
    ok = np.abs(np.linalg.det(M)) > 1e-12
    d = np.linalg.solve(M[ok], b2[idx[ok]][..., None])[..., 0]
    inside = np.all(d @ A2.T <= b2 + 1e-9, axis=1)
    return bool(inside.any() and np.linalg.norm(d[inside], axis=1).max() >= 1.0 - 1e-9)


def shared_transition_steps(
    first: str,
    before: tuple[Grasp, Grasp],
    after: tuple[Grasp, Grasp],
) -> list[HoldStep]:
    """The five configurations of a double regrasp at one pose, ``first`` releasing first:
    both hold ``before``; the other arm alone (first parked); first takes its new grasp;
    first alone (the other parked); the other takes its new grasp."""
    other = _other(first)
    b = dict(zip(ARMS, before, strict=True))
    a = dict(zip(ARMS, after, strict=True))
    mid = {other: b[other], first: a[first]}
    return [
        HoldStep(f"{other}+{first}", dict(b), dict(b)),
        HoldStep(f"{other} alone", {other: b[other], first: None}, dict(b), parked=(first,)),
        HoldStep(f"{other}+{first} regrasped", dict(mid), dict(mid)),
        HoldStep(f"{first} alone", {first: a[first], other: None}, dict(mid), parked=(other,)),
        HoldStep(f"{other}+{first} after", dict(a), dict(a)),
    ]


def find_shared_intermediate(
    ctx: HoldContext,
    X_WB_start: np.ndarray,
    before: tuple[Grasp, Grasp],
    after: tuple[Grasp, Grasp],
    q_start: Mapping[str, np.ndarray],
    params: IntersectionParams | None = None,
    rng: np.random.Generator | int = 0,
) -> Intersection | None:
    """Multi-Grasp Transition Check: one pose for a double regrasp (module docstring).

    Tries both orders (right releases first, then left first), each maximising
    ``sum_i delta_i(g) - lambda ||g - g_b||^2`` over the two unimanual holds, and returns
    the feasible pose of least D, or None.

    Args:
        before: (left grasp, right grasp) before the transition.
        after: (left grasp, right grasp) after it.
        Others as in :func:`find_intermediate`.

    Returns:
        An :class:`Intersection` whose ``holders`` are the two arms that hold alone, in
        order, and whose configurations are the five of
        :func:`shared_transition_steps`; or None.
    """
    params = IntersectionParams() if params is None else params
    X0 = _check_pose(X_WB_start, "X_WB_start")
    q0 = _start_q(q_start)
    gen = _rng(rng)
    if len(before) != 2 or len(after) != 2:
        raise IntersectionInputError("before and after must be (left grasp, right grasp)")
    best: tuple[_Search, list[HoldStep], str] | None = None
    for first in ("right", "left"):
        steps = shared_transition_steps(first, before, after)
        other = _other(first)
        uni = (steps[1], steps[3])  # the unimanual holds: other with its old grasp, first
        grasps = (dict(zip(ARMS, before, strict=True))[other],
                  dict(zip(ARMS, after, strict=True))[first])  # fmt: skip
        if not shared_hold_possible(ctx, grasps[0], grasps[1], params.margin):
            continue
        b, a = dict(zip(ARMS, before, strict=True)), dict(zip(ARMS, after, strict=True))
        pre = pregrasp_steps(other, b[other], (b[first], a[first]), params.pregrasp_m)
        pre += pregrasp_steps(first, a[first], (b[other], a[other]), params.pregrasp_m)
        pre += pregrasp_steps(other, b[other], (b[first],), params.retreat_m)
        pre += pregrasp_steps(first, a[first], (b[other],), params.retreat_m)

        def seeds(round_, grasps=grasps):
            n = params.num_seeds
            k = n // 4
            parts, fam = [], []
            if round_ == 0:  # the start pose itself
                parts, fam = [X0[None]], [0]
            for i, grasp in enumerate(grasps):
                for stand in (False, True):
                    m = k if (i, stand) != (1, True) else n - 3 * k
                    parts.append(balanced_seeds(ctx, X0, grasp, m, params, gen, np.full(m, stand)))
                    fam += [i] * m
            return np.concatenate(parts), np.array(fam)

        def score(X, best_rank, steps=steps, uni=uni, pre=pre):
            ev = _Evaluator(ctx, X, q0, q0, params)
            alive = np.ones(X.shape[0], dtype=bool)
            if best_rank >= 3:  # only fully feasible candidates can win now
                return np.where(ev.feasible(steps + pre, alive), 3, -1)
            d1 = ev.feasible([uni[0]], alive)
            d2 = ev.feasible([uni[1]], alive)
            full = ev.feasible([steps[0], steps[2], steps[4], *pre], d1 & d2)
            rank = d1.astype(int) + d2.astype(int) + full.astype(int)
            return np.where(rank > 0, rank, -1)

        def project(X, family, grasps=grasps):
            return project_to_cone(X, grasps[family].X_BG, params.cone)

        S = _resample(X0, params, gen, seeds, score, project, target=3)
        if S.g is None or S.key[0] < 3 or params.lam * 2.0 * S.key[1] >= 1.0:
            continue
        if best is None or S.key[1] < best[0].key[1]:
            best = (S, steps, first)
    if best is None:
        return None
    S, steps, first = best
    return Intersection(
        X_WB=S.X,
        g=S.g,
        D=S.key[1],
        holders=(_other(first), first),
        configurations=_configurations(ctx, S.X, steps, q0, params),
        seed_D=S.seed_D,
        iterations=S.iterations,
        evaluations=S.evaluations,
    )
