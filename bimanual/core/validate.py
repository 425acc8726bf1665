"""A plan checker, independent of the planner: does a plan file describe a feasible task?

:func:`validate_plan` re-derives everything it can from the plan file and the scenario
and reports each problem it finds (a list of messages, each naming the configuration:
``initial`` or ``segment <i> (<kind>)``, and what is wrong). Nothing the planner computed
is trusted except as the claim being checked.

Checks
------
Plan-level:
    ``tau_max`` within the Panda's torque limits (:data:`bimanual.core.panda.TAU_MAX`);
    the gripper box strictly around 0 and inside the box of the scenario's gripper (the
    Franka Hand's :class:`~bimanual.core.grasps.GripperModel`, or the ``gripper`` given):
    a plan may claim less than the gripper resists, never more; ``X_WBase`` equal
    (1e-6 m / rad) to the scenario's base welds. The board's size and
    mass are the task's (``plan.task.board``); the collision model takes that size.
Operations:
    every task operation is done exactly once, in the task's order, by ``operate``
    segments; no unknown ids; other kinds do no operation; an operate segment lasts the
    sum of its operations' durations.
Segment kinds (:mod:`bimanual.core.plan`), against the previous configuration (the
    initial one for segment 0), "unchanged" to ``pose_tol``:
    ``operate``: the same configuration; ``carry``: the same grasps, someone holds;
    ``release``: one arm's grasp becomes null, board pose and both q unchanged;
    ``reach``: board pose, grasps and the holding arms' q unchanged, a free arm moves;
    either the next segment is that arm's ``grasp``, or the reach parks the arm: it
    moves away and stays free (a parking reach, e.g. the last segments of a baseline
    plan; whatever follows is checked as usual, e.g. a carry that would change its
    grasp); ``grasp``: one null grasp becomes set, board pose and both q unchanged.
Every configuration (initial and each segment's end):
    the board is held by at least one arm; each grasp's id names an edge grasp
    (``<edge>/<s>/<flip>``, on the board), its X_BG is the one its id names
    (:func:`bimanual.core.grasps.edge_grasp` on the task's board, 1e-6) and the same
    wherever the id appears; each holding arm's TCP,
    ``X_WBase forward_kinematics(q)``, is at ``X_WB X_BG`` within ``fk_position_m`` and
    ``fk_rotation_rad``; both arms within their joint limits (``joint_limit_tol``); no
    collision (:class:`bimanual.core.collision.WorkcellCollisionModel` of the scenario,
    signed distance >= ``collision_margin``): holding arms close their fingers on the
    board's thickness, the others open them fully (0.08 m); an arm that has just
    released (``release``) or reached (a ``reach`` followed by its ``grasp``) a grasp is
    parked at it and its gripper is not checked against the board until it or the board
    moves (an arm a parking reach moves is checked like any free arm).
Joint paths (a segment's optional ``path``, :mod:`bimanual.core.plan`):
    only on ``carry`` and ``reach`` segments; times from 0, strictly increasing, ending at
    the segment's ``duration_s``; the first sample at the previous configuration's
    joints and the last at this segment's (``path_endpoint_tol``); in a reach only free
    arms move, in a carry only holding arms (``path_endpoint_tol``); every sample within
    the joint limits; joint velocities and accelerations by finite differences (first
    differences, and second differences on the non-uniform grid) within
    :data:`bimanual.core.panda.V_MAX` and :data:`~bimanual.core.panda.A_MAX` times
    ``1 + path_limit_tol``; in a carry the board follows the first holding arm's grasp
    (``X_WB = X_WBase FK(q) X_BG^-1``) and a second holder's TCP stays at its grasp
    (``fk_position_m``, ``fk_rotation_rad``); every inner sample collision-free as a
    configuration is (the end samples are the configurations checked above).
Stability certificates (one per operation of an operate segment, in order; one for
    gravity alone, ``operation`` null, otherwise):
    wrenches and torques given exactly for the holding arms; ``u <= 1``; equilibrium of
    the board under the recorded gripper wrenches, the operation and gravity, in the
    world about the COM, within ``equilibrium`` [N, N m]; each wrench inside the
    gripper box scaled by the recorded u and each recorded torque equal to
    ``g(q) + J(q)^T w`` (recomputed, ``torque_tol``) and within u times ``tau_max``
    (both with relative slack ``limit_tol``); the recorded u not below the LP's optimum,
    recomputed by :func:`bimanual.core.stability.check_stability_batch` with the
    plan's own box and torque limits, by more than ``u_optimum``. ``check_stability_batch``
    takes a :class:`~bimanual.core.grasps.GripperModel`, so the box is inverted into one
    (:func:`gripper_from_box`); a box no model has (asymmetric, unequal shear limits)
    goes through the checker's own HiGHS LP of the same problem. Gravity torques use the
    fingers closed on the board's thickness.

Speed: every check is batched over the plan's configurations (FK, collisions, one
stability batch per number of grippers); a 40-segment plan takes about 0.06 s.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from bimanual.core import kinematics
from bimanual.core.collision import WorkcellCollisionModel
from bimanual.core.dynamics import gravity_torques
from bimanual.core.grasps import EDGES, FLIPS, WRENCH_COMPONENTS, GripperModel, edge_grasp
from bimanual.core.panda import A_MAX, FINGER_TRAVEL, NUM_JOINTS, Q_MAX, Q_MIN, TAU_MAX, V_MAX
from bimanual.core.plan import ARMS, Configuration, Plan, PlanError, Segment
from bimanual.core.stability import check_stability_batch
from bimanual.core.statics import GRAVITY, skew
from bimanual.errors import BimanualError

OPEN_FINGER_OPENING = 2.0 * FINGER_TRAVEL  # [m]


class PlanCheckError(BimanualError):
    """A plan failed its check; the message lists every problem found."""


@dataclass(frozen=True)
class ValidationTolerances:
    """Tolerances of :func:`validate_plan`.

    Attributes:
        fk_position_m: TCP position error of a holding arm [m].
        fk_rotation_rad: TCP rotation error of a holding arm [rad].
        pose_tol: "unchanged" board poses and joint positions [m, rad].
        joint_limit_tol: slack on the joint limits [rad].
        equilibrium: residual of the board's equilibrium [N, N m].
        limit_tol: relative slack of a certificate's box and torque limits [-].
        torque_tol: recorded against recomputed joint torques [N m].
        u_optimum: recorded u below the recomputed optimum [-].
        u_max: largest accepted u [-].
        collision_margin: smallest accepted signed distance [m].
        grasp_tol: X_BG against the grasp its id names [m, rad].
        base_tol: plan X_WBase against the scenario's [m, rad].
        path_endpoint_tol: a path's end samples against the configurations, and the
            joints of arms that must stand still along it [rad].
        path_time_tol: a path's last time against the segment's duration [s].
        path_limit_tol: relative slack of a path's finite-difference velocities and
            accelerations over the Panda's limits [-].
    """

    fk_position_m: float = 1e-3
    fk_rotation_rad: float = 1e-3
    pose_tol: float = 1e-9
    joint_limit_tol: float = 1e-9
    equilibrium: float = 1e-6
    limit_tol: float = 1e-9
    torque_tol: float = 1e-6
    u_optimum: float = 1e-6
    u_max: float = 1.0
    collision_margin: float = 0.0
    grasp_tol: float = 1e-6
    base_tol: float = 1e-6
    path_endpoint_tol: float = 1e-6
    path_time_tol: float = 1e-6
    path_limit_tol: float = 0.01


@dataclass
class ValidationReport:
    """What :func:`validate_plan` found.

    Attributes:
        problems: one message per problem, naming the configuration and what is wrong.
        checked: counts of what was checked (``configurations``, ``segments``,
            ``operations``, ``certificates``, ``fk``, ``collision``, ``joint_limits``).
    """

    problems: list[str] = field(default_factory=list)
    checked: dict[str, int] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.problems

    def __str__(self) -> str:
        counts = ", ".join(f"{k} {v}" for k, v in self.checked.items())
        if self.ok:
            return f"plan ok ({counts})"
        lines = [f"plan has {len(self.problems)} problem(s) ({counts}):"]
        return "\n".join(lines + [f"  - {p}" for p in self.problems])

    def raise_if_failed(self) -> None:
        """Raises :class:`PlanCheckError` listing the problems, if there are any."""
        if self.problems:
            raise PlanCheckError(str(self))


# ---------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------


def _rotation_angle(R: np.ndarray) -> np.ndarray:
    """Angle [rad] of rotations (..., 3, 3), robust near 0 and pi."""
    c = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
    axial = 0.5 * np.stack(
        (R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]),
        axis=-1,
    )
    return np.arctan2(np.linalg.norm(axial, axis=-1), c)


def _pose_error(X_A: np.ndarray, X_B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position [m] and rotation [rad] differences of poses (..., 4, 4)."""
    dp = np.linalg.norm(X_A[..., :3, 3] - X_B[..., :3, 3], axis=-1)
    dR = _rotation_angle(np.swapaxes(X_A[..., :3, :3], -1, -2) @ X_B[..., :3, :3])
    return dp, dR


def _same_pose(X_A, X_B, tol: float) -> bool:
    dp, dR = _pose_error(np.asarray(X_A), np.asarray(X_B))
    return bool(dp <= tol and dR <= tol)


def _same_q(q_A, q_B, tol: float) -> bool:
    return bool(np.max(np.abs(np.asarray(q_A) - np.asarray(q_B))) <= tol)


def _grasp_id(c: Configuration, arm: str) -> str | None:
    g = c.grasp[arm]
    return None if g is None else g.id


def _same_grasp(a: Configuration, b: Configuration, arm: str, tol: float) -> bool:
    ga, gb = a.grasp[arm], b.grasp[arm]
    if ga is None or gb is None:
        return ga is gb
    return ga.id == gb.id and _same_pose(ga.X_BG, gb.X_BG, tol)


def _parse_grasp_id(grasp_id: str) -> tuple[str, float, str] | None:
    """(edge, s, flip) of an id ``"<edge>/<s>/<flip>"``, or None if it is not one."""
    parts = grasp_id.split("/")
    if len(parts) != 3 or parts[0] not in EDGES or parts[2] not in FLIPS:
        return None
    try:
        return parts[0], float(parts[1]), parts[2]
    except ValueError:
        return None


def gripper_from_box(w_min: np.ndarray, w_max: np.ndarray) -> GripperModel | None:
    """The :class:`GripperModel` whose wrench box is (w_min, w_max), or None if no
    model has that box (asymmetric, unequal shear limits, or not positive)."""
    w_min, w_max = np.asarray(w_min, float), np.asarray(w_max, float)
    if not (np.all(w_max > 0) and np.allclose(w_min, -w_max, rtol=1e-12, atol=0.0)):
        return None
    if not np.isclose(w_max[3], w_max[5], rtol=1e-12, atol=0.0):
        return None
    N = float(w_max[4])
    mu = float(w_max[3] / (np.sqrt(2.0) * N))
    try:
        model = GripperModel(
            grip_force=N,
            mu=mu,
            pad_width=float(w_max[2] / N),
            pad_length=float(w_max[0] / N),
            torsion_radius=float(w_max[1] / (2.0 * mu * N)),
        )
    except ValueError:
        return None
    lo, hi = model.wrench_box()
    if not (np.allclose(lo, w_min, rtol=1e-10, atol=0) and np.allclose(hi, w_max, rtol=1e-10)):
        return None
    return model


def _lp_optimum(X_WB, X_BG, q, X_WBase, mass, w_h_B, w_min, w_max, tau_max, opening) -> float:
    """The min-max utilisation LP of one configuration with an arbitrary box, by HiGHS
    (used when no GripperModel has the plan's box)."""
    from scipy.optimize import linprog

    k = len(X_BG)
    R_WB, c = X_WB[:3, :3], X_WB[:3, 3]
    w_h_W = np.r_[R_WB @ w_h_B[:3], R_WB @ w_h_B[3:]]
    b = -w_h_W - np.r_[0.0, 0.0, 0.0, 0.0, 0.0, -mass * GRAVITY]
    nv = 6 * k + 1
    A_eq = np.zeros((6, nv))
    A_ub, b_ub = [], []
    for i in range(k):
        X_WG = X_WB @ X_BG[i]
        R, p = X_WG[:3, :3], X_WG[:3, 3]
        A = np.zeros((6, 6))
        A[:3, :3], A[3:, 3:], A[:3, 3:] = R, R, skew(p - c) @ R
        A_eq[:, 6 * i : 6 * i + 6] = A
        sel = np.zeros((6, nv))
        sel[:, 6 * i : 6 * i + 6] = np.eye(6)
        A_ub += [
            sel - np.c_[np.zeros((6, nv - 1)), w_max],
            -sel + np.c_[np.zeros((6, nv - 1)), w_min],
        ]
        b_ub += [np.zeros(6), np.zeros(6)]
        R_BaseW = X_WBase[i][:3, :3].T
        R_BaseG = R_BaseW @ R
        g_i = gravity_torques(q[i], g_Base=R_BaseW @ [0.0, 0.0, -GRAVITY], finger_opening=opening)
        J = kinematics.geometric_jacobian(q[i])
        T = np.c_[J[:3].T @ R_BaseG, J[3:].T @ R_BaseG]
        row = np.zeros((NUM_JOINTS, nv))
        row[:, 6 * i : 6 * i + 6] = T
        A_ub += [
            row - np.c_[np.zeros((7, nv - 1)), tau_max],
            -row - np.c_[np.zeros((7, nv - 1)), tau_max],
        ]
        b_ub += [-g_i, g_i]
    cost = np.zeros(nv)
    cost[-1] = 1.0
    bounds = [(None, None)] * (nv - 1) + [(0.0, None)]
    res = linprog(cost, A_ub=np.vstack(A_ub), b_ub=np.concatenate(b_ub), A_eq=A_eq, b_eq=b,
                  bounds=bounds, method="highs")  # fmt: skip
    return float(res.x[-1]) if res.status == 0 else float("inf")


# ---------------------------------------------------------------------------------------
# The checker
# ---------------------------------------------------------------------------------------


class _Checker:
    def __init__(
        self,
        plan: Plan,
        model: WorkcellCollisionModel,
        tol: ValidationTolerances,
        gripper: GripperModel,
    ):
        self.plan = plan
        self.model = model
        self.tol = tol
        self.gripper = gripper
        self.problems: list[str] = []
        self.checked = {
            "configurations": 0,
            "segments": len(plan.segments),
            "operations": 0,
            "certificates": 0,
            "fk": 0,
            "collision": 0,
            "joint_limits": 0,
            "paths": 0,
            "path_samples": 0,
        }
        self.configs: list[tuple[str, Configuration]] = [("initial", plan.initial)] + [
            (f"segment {i} ({s.kind})", s) for i, s in enumerate(plan.segments)
        ]
        self.checked["configurations"] = len(self.configs)
        self.size = np.asarray(plan.task.board.size_m, float)
        self.mass = float(plan.task.board.mass_kg)
        self.thickness = float(self.size[2])
        self.opening = float(np.clip(self.thickness, 0.0, OPEN_FINGER_OPENING))
        self.ops = {op.id: op for op in plan.task.operations}
        # Per configuration: arms parked at a grasp pose (exempt from the board check).
        self.parked: list[tuple[str, ...]] = [() for _ in self.configs]

    def problem(self, where: str, what: str) -> None:
        self.problems.append(f"{where}: {what}")

    def sorted_problems(self) -> list[str]:
        """The problems in plan order (plan-level, initial, segments by index), each
        configuration's in the order of the checks."""

        def key(message: str) -> int:
            if message.startswith("plan:"):
                return -2
            if message.startswith("initial:"):
                return -1
            return int(message.split()[1])

        return sorted(self.problems, key=key)

    # Plan-level -------------------------------------------------------------------------

    def check_plan(self) -> None:
        p, tol = self.plan, self.tol
        tau_max = np.asarray(p.tau_max, float)
        if np.any(tau_max > TAU_MAX * (1 + 1e-12)) or np.any(tau_max <= 0):
            self.problem(
                "plan", f"tau_max {tau_max.tolist()} exceeds the Panda's {TAU_MAX.tolist()}"
            )
        w_min, w_max = np.asarray(p.w_min, float), np.asarray(p.w_max, float)
        if not (np.all(w_min < 0) and np.all(w_max > 0)):
            self.problem("plan", "the gripper box must satisfy w_min < 0 < w_max")
        lo, hi = self.gripper.wrench_box()
        over = (w_max > hi * (1 + tol.limit_tol)) | (w_min < lo * (1 + tol.limit_tol))
        if over.any():
            parts = [
                f"{WRENCH_COMPONENTS[j]} [{w_min[j]:.4g}, {w_max[j]:.4g}] against "
                f"[{lo[j]:.4g}, {hi[j]:.4g}] {'N m' if j < 3 else 'N'}"
                for j in np.flatnonzero(over)
            ]
            factor = float(np.max(np.maximum(w_max / hi, w_min / lo)))
            self.problem(
                "plan",
                f"the gripper box exceeds the scenario's gripper (up to {factor:.3g} times): "
                + "; ".join(parts),
            )
        for arm in ARMS:
            dp, dR = _pose_error(np.asarray(p.X_WBase[arm]), self.model.X_WBase[arm])
            if dp > tol.base_tol or dR > tol.base_tol:
                self.problem(
                    "plan",
                    f"X_WBase.{arm} differs from the scenario's base pose by {dp:.3g} m, "
                    f"{dR:.3g} rad",
                )

    # Operations -------------------------------------------------------------------------

    def check_operations(self) -> None:
        done: list[tuple[str, int]] = []
        for i, s in enumerate(self.plan.segments):
            where = f"segment {i} ({s.kind})"
            if s.kind != "operate":
                if s.operations:
                    self.problem(where, f"a {s.kind} segment does operations {s.operations}")
                continue
            if not s.operations:
                self.problem(where, "an operate segment without operations")
            for op in s.operations:
                if op not in self.ops:
                    self.problem(where, f"unknown operation {op!r} (not in the task)")
                else:
                    done.append((op, i))
            known = [self.ops[o] for o in s.operations if o in self.ops]
            total = sum(o.duration_s for o in known)
            if len(known) == len(s.operations) and abs(s.duration_s - total) > 1e-6:
                self.problem(where, f"duration_s {s.duration_s} is not its operations' {total} s")
        self.checked["operations"] = len(done)
        first: dict[str, int] = {}
        for op, i in done:
            if op in first:
                self.problem(
                    f"segment {i} (operate)",
                    f"operation {op!r} is done more than once (also in segment {first[op]})",
                )
            else:
                first[op] = i
        task_order = [op.id for op in self.plan.task.operations]
        for op in task_order:
            if op not in first:
                self.problem("plan", f"operation {op!r} is never done")
        plan_order = [op for op, _ in done if first.get(op) is not None]
        seen, order = set(), []
        for op in plan_order:
            if op not in seen:
                seen.add(op)
                order.append(op)
        expected = [op for op in task_order if op in seen]
        for k, (got, want) in enumerate(zip(order, expected, strict=True)):
            if got != want:
                self.problem(
                    f"segment {first[got]} (operate)",
                    f"operations out of order: {got!r} is done where the task's order "
                    f"(#{k} of those done) has {want!r}",
                )
                break

    # Kinds ------------------------------------------------------------------------------

    def check_kinds(self) -> None:
        tol = self.tol.pose_tol
        segs = self.plan.segments
        prev: Configuration = self.plan.initial
        parked: dict[str, tuple[np.ndarray, np.ndarray] | None] = {a: None for a in ARMS}
        for i, s in enumerate(segs):
            where = f"segment {i} ({s.kind})"
            same_X = _same_pose(s.X_WB, prev.X_WB, tol)
            same_q = {a: _same_q(s.q[a], prev.q[a], tol) for a in ARMS}
            same_g = {a: _same_grasp(s, prev, a, tol) for a in ARMS}
            held_prev = prev.holding()
            if s.kind == "operate":
                what = [n for n, ok in (("board pose", same_X), ("left q", same_q["left"]),
                        ("right q", same_q["right"]), ("left grasp", same_g["left"]),
                        ("right grasp", same_g["right"])) if not ok]  # fmt: skip
                if what:
                    self.problem(
                        where, f"{', '.join(what)} changed (operate keeps the configuration)"
                    )
            elif s.kind == "carry":
                for a in ARMS:
                    if not same_g[a]:
                        self.problem(
                            where,
                            f"{a} grasp changed from {_grasp_id(prev, a)} to {_grasp_id(s, a)} "
                            "(carry keeps the grasps)",
                        )
                if not held_prev:
                    self.problem(where, "carry with no arm holding the board")
            elif s.kind in ("release", "grasp"):
                changed = [a for a in ARMS if not same_g[a]]
                if s.kind == "release":
                    good = [a for a in changed if prev.grasp[a] is not None and s.grasp[a] is None]
                else:
                    good = [a for a in changed if prev.grasp[a] is None and s.grasp[a] is not None]
                if len(changed) != 1 or len(good) != 1:
                    verb = "let go (grasp -> null)" if s.kind == "release" else "take a grasp"
                    self.problem(
                        where,
                        f"exactly one arm must {verb}; grasps went from "
                        f"{prev.grasp_ids()} to {s.grasp_ids()}",
                    )
                if not same_X:
                    self.problem(where, f"board pose changed during a {s.kind}")
                for a in ARMS:
                    if not same_q[a]:
                        self.problem(where, f"{a} q changed during a {s.kind}")
            elif s.kind == "reach":
                if not same_X:
                    self.problem(where, "board pose changed during a reach")
                for a in ARMS:
                    if not same_g[a]:
                        self.problem(where, f"{a} grasp changed during a reach")
                    if s.grasp[a] is not None and not same_q[a]:
                        self.problem(where, f"{a} holds the board but its q changed during a reach")
                free = [a for a in ARMS if s.grasp[a] is None]
                if not free:
                    self.problem(where, "reach with both arms holding the board")
                # A free arm that moves reaches for its next grasp, or else parks (moves
                # away and stays free): both are allowed, only the first is parked at a
                # grasp (below).
            # Parked arms (exempt from the board check): set at release/reach, kept while
            # neither the arm nor the board moves.
            for a in ARMS:
                if parked[a] is not None and not (
                    _same_pose(s.X_WB, parked[a][0], tol) and _same_q(s.q[a], parked[a][1], tol)
                ):
                    parked[a] = None
                if s.grasp[a] is not None:
                    parked[a] = None
            if s.kind == "release":
                for a in ARMS:
                    if prev.grasp[a] is not None and s.grasp[a] is None:
                        parked[a] = (s.X_WB, s.q[a])
            if s.kind == "reach":
                nxt = segs[i + 1] if i + 1 < len(segs) else None
                for a in ARMS:
                    grasps = nxt is not None and nxt.kind == "grasp" and nxt.grasp[a] is not None
                    if s.grasp[a] is None and not same_q[a] and grasps:
                        parked[a] = (s.X_WB, s.q[a])
            self.parked[i + 1] = tuple(a for a in ARMS if parked[a] is not None)
            prev = s

    # Per configuration ------------------------------------------------------------------

    def check_grasps_and_limits(self) -> None:
        seen: dict[str, np.ndarray] = {}
        for where, c in self.configs:
            if not c.holding():
                self.problem(where, "the board is not held by any arm")
            for a in ARMS:
                g = c.grasp[a]
                if g is not None:
                    self._check_grasp(where, a, g, seen)
                q = np.asarray(c.q[a], float)
                lo = q < Q_MIN - self.tol.joint_limit_tol
                hi = q > Q_MAX + self.tol.joint_limit_tol
                self.checked["joint_limits"] += 1
                for j in np.flatnonzero(lo | hi):
                    limit = Q_MIN[j] if lo[j] else Q_MAX[j]
                    self.problem(
                        where,
                        f"{a} joint {j + 1} at {q[j]:.4f} rad is beyond its limit {limit:.4f} rad",
                    )

    def _check_grasp(self, where, arm, g, seen) -> None:
        tol = self.tol.grasp_tol
        if g.id in seen:
            if not _same_pose(g.X_BG, seen[g.id], tol):
                self.problem(where, f"{arm} grasp {g.id}: X_BG differs from elsewhere in the plan")
            return
        seen[g.id] = g.X_BG
        parsed = _parse_grasp_id(g.id)
        if parsed is None:  # before: accepted, its X_BG unchecked (anywhere on the board)
            self.problem(
                where,
                f"{arm} grasp {g.id!r} names no edge grasp (<edge>/<s>/<flip>), so its "
                "X_BG cannot be checked",
            )
            return
        edge, s, flip = parsed
        try:
            expected = edge_grasp(self.size, edge, s, flip).X_BG
        except ValueError as e:
            self.problem(where, f"{arm} grasp {g.id} names no grasp on the board: {e}")
            return
        if not _same_pose(g.X_BG, expected, tol):
            dp, dR = _pose_error(np.asarray(g.X_BG), expected)
            self.problem(
                where,
                f"{arm} grasp {g.id}: X_BG is not the grasp its id names "
                f"({dp:.3g} m, {dR:.3g} rad off)",
            )

    def check_fk(self) -> None:
        rows = [(where, a, c) for where, c in self.configs for a in c.holding()]
        self.checked["fk"] = len(rows)
        if not rows:
            return
        q = np.array([c.q[a] for _, a, c in rows])
        X_WTcp = np.array(
            [self.plan.X_WBase[a] for _, a, _ in rows]
        ) @ kinematics.forward_kinematics(q)
        X_target = np.array([c.X_WB @ c.grasp[a].X_BG for _, a, c in rows])
        dp, dR = _pose_error(X_WTcp, X_target)
        for k in np.flatnonzero((dp > self.tol.fk_position_m) | (dR > self.tol.fk_rotation_rad)):
            where, a, c = rows[k]
            self.problem(
                where,
                f"{a} TCP is {dp[k] * 1e3:.2f} mm, {dR[k]:.2e} rad from its grasp "
                f"{c.grasp[a].id} (forward kinematics of q against X_WB X_BG)",
            )

    def check_collisions(self) -> None:
        groups: dict[tuple, list[int]] = {}
        for k, (_, c) in enumerate(self.configs):
            held = tuple(sorted(set(c.holding()) | set(self.parked[k])))
            open_ = tuple(c.grasp[a] is None for a in ARMS)
            groups.setdefault((held, open_), []).append(k)
        margin = self.tol.collision_margin
        for (held, open_), idx in groups.items():
            w = tuple(OPEN_FINGER_OPENING if o else self.thickness for o in open_)
            qL = np.array([self.configs[k][1].q["left"] for k in idx])
            qR = np.array([self.configs[k][1].q["right"] for k in idx])
            X = np.array([self.configs[k][1].X_WB for k in idx])
            self.checked["collision"] += len(idx)
            hit = self.model.in_collision(qL, qR, X, held_by=held, finger_openings=w, margin=margin)
            if not np.any(hit):
                continue
            bad = np.flatnonzero(hit)
            D = self.model.min_distances(qL[bad], qR[bad], X[bad], held_by=held, finger_openings=w)
            for j, k in enumerate(bad):
                pairs = [f"{n} {d[j] * 1e3:.1f} mm" for n, d in D.items() if d[j] < margin]
                self.problem(self.configs[idx[k]][0], f"collision: {', '.join(pairs)}")

    # Joint paths ------------------------------------------------------------------------

    def check_paths(self) -> None:
        prev: Configuration = self.plan.initial
        for i, s in enumerate(self.plan.segments):
            if s.path is not None:
                self._check_path(f"segment {i} ({s.kind})", prev, s)
            prev = s

    def _check_path(self, where: str, prev: Configuration, s: Segment) -> None:
        tol = self.tol
        self.checked["paths"] += 1
        if s.kind not in ("carry", "reach"):
            self.problem(where, f"the {s.kind} segment has a joint path (only carry and reach may)")
            return
        t = np.asarray(s.path["t"], float)
        Q = {a: np.asarray(s.path[f"q_{a}"], float) for a in ARMS}
        K = t.shape[0]
        self.checked["path_samples"] += K
        if abs(t[0]) > tol.path_time_tol:
            self.problem(where, f"the path starts at t = {t[0]:.6g} s, not 0")
        dt = np.diff(t)
        if np.any(dt <= 0):
            self.problem(where, "the path's times are not strictly increasing")
            return
        if abs(t[-1] - s.duration_s) > tol.path_time_tol:
            self.problem(
                where, f"the path ends at t = {t[-1]:.6g} s but the segment lasts {s.duration_s} s"
            )
        e = tol.path_endpoint_tol
        for a in ARMS:
            if not _same_q(Q[a][0], prev.q[a], e):
                self.problem(
                    where, f"the path's first {a} joints are not the previous configuration's"
                )
            if not _same_q(Q[a][-1], s.q[a], e):
                self.problem(where, f"the path's last {a} joints are not this segment's")
        holders = s.holding()
        still = holders if s.kind == "reach" else tuple(a for a in ARMS if a not in holders)
        for a in still:
            moved = float(np.max(np.abs(Q[a] - Q[a][0])))
            if moved > e:
                role = "holds the board" if a in holders else "is free"
                self.problem(
                    where, f"the {a} arm {role} but moves {moved:.4g} rad along the {s.kind}'s path"
                )
        for a in ARMS:
            bad = np.any(
                (Q[a] < Q_MIN - tol.joint_limit_tol) | (Q[a] > Q_MAX + tol.joint_limit_tol), axis=1
            )
            if bad.any():
                k = int(np.flatnonzero(bad)[0])
                self.problem(
                    where,
                    f"{a} joints beyond their limits at {int(bad.sum())} path sample(s), first at "
                    f"t = {t[k]:.3f} s",
                )
        self._check_path_limits(where, t, Q)
        X_WB = self._path_board(where, s, Q)
        if X_WB is None or K <= 2:
            return
        inner = slice(1, K - 1)
        w = tuple(self.thickness if a in holders else OPEN_FINGER_OPENING for a in ARMS)
        qL, qR, X = Q["left"][inner], Q["right"][inner], X_WB[inner]
        hit = self.model.in_collision(
            qL, qR, X, held_by=holders, finger_openings=w, margin=tol.collision_margin
        )
        if np.any(hit):
            bad = np.flatnonzero(hit)
            j = int(bad[0])
            D = self.model.min_distances(qL[j], qR[j], X[j], held_by=holders, finger_openings=w)
            pairs = [
                f"{n} {float(d) * 1e3:.1f} mm" for n, d in D.items() if d < tol.collision_margin
            ]
            self.problem(
                where,
                f"collision at {len(bad)} path sample(s), first at t = {t[1 + j]:.3f} s: "
                + ", ".join(pairs),
            )

    def _check_path_limits(self, where: str, t: np.ndarray, Q: dict) -> None:
        slack = 1.0 + self.tol.path_limit_tol
        dt = np.diff(t)
        for a in ARMS:
            V = np.diff(Q[a], axis=0) / dt[:, None]
            ratio = np.max(np.abs(V) / V_MAX, axis=1)
            if ratio.max() > slack:
                k = int(np.argmax(ratio))
                self.problem(
                    where,
                    f"{a} joint velocity at {ratio[k]:.3f} of its limit near t = {t[k]:.3f} s "
                    "(finite differences of the path)",
                )
            if len(t) < 3:
                continue
            A = 2.0 * np.diff(V, axis=0) / (dt[:-1] + dt[1:])[:, None]
            ratio = np.max(np.abs(A) / A_MAX, axis=1)
            if ratio.max() > slack:
                k = int(np.argmax(ratio))
                self.problem(
                    where,
                    f"{a} joint acceleration at {ratio[k]:.3f} of its limit near t = "
                    f"{t[k + 1]:.3f} s (finite differences of the path)",
                )

    def _path_board(self, where: str, s: Segment, Q: dict) -> np.ndarray | None:
        """The board's pose at each sample: still in a reach, following the first holder
        in a carry (whose other holder must keep its grasp); None if it cannot."""
        K = Q["left"].shape[0]
        holders = s.holding()
        if s.kind == "reach" or not holders:
            return np.broadcast_to(np.asarray(s.X_WB, float), (K, 4, 4))
        lead = holders[0]
        X_WG = np.asarray(self.plan.X_WBase[lead]) @ kinematics.forward_kinematics(Q[lead])
        X_WB = X_WG @ np.linalg.inv(np.asarray(s.grasp[lead].X_BG, float))
        for a in holders[1:]:
            X_WTcp = np.asarray(self.plan.X_WBase[a]) @ kinematics.forward_kinematics(Q[a])
            dp, dR = _pose_error(X_WTcp, X_WB @ np.asarray(s.grasp[a].X_BG, float))
            bad = (dp > self.tol.fk_position_m) | (dR > self.tol.fk_rotation_rad)
            if bad.any():
                k = int(np.argmax(dp))
                self.problem(
                    where,
                    f"the {a} TCP leaves its grasp along the carry's path ({dp[k] * 1e3:.2f} mm, "
                    f"{dR[k]:.2e} rad at sample {k}): the board cannot follow both hands",
                )
                return None
        return X_WB

    # Stability --------------------------------------------------------------------------

    def check_stability(self) -> None:
        p = self.plan
        w_min, w_max = np.asarray(p.w_min, float), np.asarray(p.w_max, float)
        tau_max = np.asarray(p.tau_max, float)
        rows = []  # (where, config, cert, holders, wrench about the COM in B)
        for where, c in self.configs:
            expected: list[str | None]
            if isinstance(c, Segment) and c.kind == "operate":
                expected = list(c.operations)
            else:
                expected = [None]
            got = [cert.operation for cert in c.stability]
            if got != expected:
                self.problem(
                    where,
                    f"certificates are for operations {got}, expected {expected}"
                    + (" (null: gravity alone)" if None in expected else ""),
                )
            holders = c.holding()
            for cert in c.stability:
                self.checked["certificates"] += 1
                w_h = np.zeros(6)
                if cert.operation is not None:
                    op = self.ops.get(cert.operation)
                    if op is None:
                        self.problem(where, f"certificate for unknown operation {cert.operation!r}")
                        continue
                    w_h = op.wrench_B()
                label = f"certificate {cert.operation or 'gravity'}"
                if not np.isfinite(cert.u) or cert.u > self.tol.u_max:
                    self.problem(where, f"{label}: unstable, u = {cert.u:.4f} > {self.tol.u_max}")
                bad = [a for a in ARMS if (cert.w_G.get(a) is None) != (a not in holders)]
                bad += [a for a in ARMS if (cert.tau.get(a) is None) != (a not in holders)]
                if bad:
                    self.problem(
                        where,
                        f"{label}: wrenches and torques must be given exactly for the holding "
                        f"arms {list(holders)}",
                    )
                    continue
                if holders:
                    rows.append((where, c, cert, holders, w_h, label))
        self._check_certificates(rows, w_min, w_max, tau_max)

    def _check_certificates(self, rows, w_min, w_max, tau_max) -> None:
        tol = self.tol
        g_W = np.array([0.0, 0.0, -GRAVITY])
        for where, c, cert, holders, w_h, label in rows:
            X_WB = np.asarray(c.X_WB)
            R_WB, com = X_WB[:3, :3], X_WB[:3, 3]
            total = np.r_[R_WB @ w_h[:3], R_WB @ w_h[3:]] + np.r_[0.0, 0.0, 0.0, self.mass * g_W]
            worst_box, worst_tau, tau_err = 0.0, 0.0, 0.0
            for a in holders:
                w = np.asarray(cert.w_G[a], float)
                X_WG = X_WB @ c.grasp[a].X_BG
                R, p = X_WG[:3, :3], X_WG[:3, 3]
                total += np.r_[R @ w[:3] + np.cross(p - com, R @ w[3:]), R @ w[3:]]
                worst_box = max(worst_box, float(np.max(np.maximum(w / w_max, w / w_min))))
                R_BaseW = np.asarray(self.plan.X_WBase[a])[:3, :3].T
                R_BaseG = R_BaseW @ R
                q = np.asarray(c.q[a], float)
                J = kinematics.geometric_jacobian(q)
                tau = gravity_torques(q, g_Base=R_BaseW @ g_W, finger_opening=self.opening)
                tau = tau + J.T @ np.r_[R_BaseG @ w[:3], R_BaseG @ w[3:]]
                rec = np.asarray(cert.tau[a], float)
                tau_err = max(tau_err, float(np.max(np.abs(rec - tau))))
                worst_tau = max(worst_tau, float(np.max(np.abs(rec) / tau_max)))
            residual = float(np.max(np.abs(total)))
            if residual > tol.equilibrium:
                self.problem(
                    where,
                    f"{label}: the wrenches do not balance the board (residual {residual:.3g} N "
                    "or N m)",
                )
            slack = cert.u * (1.0 + tol.limit_tol) + tol.limit_tol
            if worst_box > slack:
                self.problem(
                    where,
                    f"{label}: a gripper wrench uses {worst_box:.6f} of its box, more than the "
                    f"recorded u = {cert.u:.6f}",
                )
            if tau_err > tol.torque_tol:
                self.problem(
                    where,
                    f"{label}: recorded joint torques differ from g(q) + J^T w by "
                    f"{tau_err:.3g} N m",
                )
            if worst_tau > slack:
                self.problem(
                    where,
                    f"{label}: a joint torque uses {worst_tau:.6f} of its limit, more than the "
                    f"recorded u = {cert.u:.6f}",
                )
        self._check_optimum(rows, w_min, w_max, tau_max)

    def _check_optimum(self, rows, w_min, w_max, tau_max) -> None:
        if not rows:
            return
        gripper = gripper_from_box(w_min, w_max)
        u_opt = np.full(len(rows), np.inf)
        for k in (1, 2):
            idx = [i for i, r in enumerate(rows) if len(r[3]) == k]
            if not idx:
                continue
            sel = [rows[i] for i in idx]
            X_WB = np.array([r[1].X_WB for r in sel])
            X_BG = np.array([[r[1].grasp[a].X_BG for a in r[3]] for r in sel])
            q = np.array([[r[1].q[a] for a in r[3]] for r in sel])
            X_WBase = np.array([[self.plan.X_WBase[a] for a in r[3]] for r in sel])
            w_h = np.array([r[4] for r in sel])
            if gripper is not None:
                res = check_stability_batch(
                    X_WB, X_BG, q, X_WBase, self.mass, w_h, gripper=gripper,
                    tau_max=tau_max, finger_opening=self.opening,
                )  # fmt: skip
                u_opt[idx] = res.u
            else:
                for j, i in enumerate(idx):
                    u_opt[i] = _lp_optimum(
                        X_WB[j], X_BG[j], q[j], X_WBase[j], self.mass, w_h[j], w_min, w_max,
                        tau_max, self.opening,
                    )  # fmt: skip
        for (where, _, cert, _, _, label), u in zip(rows, u_opt, strict=True):
            if cert.u < u - self.tol.u_optimum:
                self.problem(
                    where,
                    f"{label}: recorded u = {cert.u:.6f} is below the recomputed optimum {u:.6f}",
                )


def _collision_model(plan: Plan, scenario) -> WorkcellCollisionModel:
    if scenario is None:
        from bimanual.scenario import load_scenario

        info = plan.scenario or {}
        scenario = load_scenario(info.get("file"), info.get("name") or "Default")
    model = WorkcellCollisionModel.from_scenario(scenario)
    size = np.asarray(plan.task.board.size_m, float)
    if not np.allclose(model.board_size, size, atol=1e-12):
        model = WorkcellCollisionModel(
            size,
            model.boxes,
            model.X_WBase["left"],
            model.X_WBase["right"],
            self_collision=model.self_collision,
            arm_names=model.arm_names,
        )
    return model


def validate_plan(
    plan: Plan,
    scenario=None,
    *,
    tolerances: ValidationTolerances | None = None,
    collision_model: WorkcellCollisionModel | None = None,
    gripper: GripperModel | None = None,
) -> ValidationReport:
    """Checks a plan against its task, the workcell and the physics (module docstring).

    Args:
        plan: the plan.
        scenario: the workcell (a :class:`bimanual.scenario.Scenario`); default the one
            the plan names (``plan.scenario``: file and name).
        tolerances: default :class:`ValidationTolerances`.
        collision_model: a prebuilt model of the scenario's workcell (its board size must
            be the task's); saves loading the scenario.
        gripper: the workcell's gripper, whose wrench box the plan's may not exceed
            (default: the Franka Hand's ``GripperModel()``, the gripper of every
            scenario: scenarios do not configure it; the planners use the same).

    Returns:
        The :class:`ValidationReport` (problems in plan order); ``report.raise_if_failed()`` raises
        :class:`PlanCheckError` if it lists problems.

    Raises:
        bimanual.errors.ScenarioError: the scenario cannot be loaded.
        PlanError: ``plan`` is not a :class:`~bimanual.core.plan.Plan`.
    """
    if not isinstance(plan, Plan):
        raise PlanError(f"validate_plan: expected a Plan, got {type(plan).__name__}")
    tol = ValidationTolerances() if tolerances is None else tolerances
    model = _collision_model(plan, scenario) if collision_model is None else collision_model
    ch = _Checker(plan, model, tol, GripperModel() if gripper is None else gripper)
    ch.check_plan()
    ch.check_operations()
    ch.check_kinds()
    ch.check_grasps_and_limits()
    ch.check_fk()
    ch.check_collisions()
    ch.check_stability()
    ch.check_paths()
    return ValidationReport(problems=ch.sorted_problems(), checked=dict(ch.checked))
