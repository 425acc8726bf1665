"""Joint paths along TCP paths: redundancy resolution by dynamic programming.

The Panda has one redundant degree of freedom: for a TCP pose, the analytical IK
(:func:`bimanual.core.kinematics.inverse_kinematics`) gives up to four solutions (the
branches) for each value of q7, the self-motion parameter. Along a TCP path sampled at
poses X_0 ... X_n, a joint path is one solution per sample, such that consecutive
solutions are close (no joint moves by more than ``max_step_rad`` between samples): the
arm can then follow the TCP path continuously. Choosing each sample's solution alone
(e.g. the most dexterous one) does not give that: neighbouring samples' best solutions
can lie on branches no continuous motion connects.

This module finds the joint path by dynamic programming over a grid of q7 values times
the four branches at every sample (the redundancy-parametrised, globally optimal
inverse kinematics of Ferrentino and Chiacchio): a layer of nodes per sample, an edge
between nodes of consecutive samples whose joints are within ``max_step_rad``, and a
lexicographic objective over the whole path:

1. the largest worst joint-limit distance along the path (capped at
   ``margin_cap_rad``, so that beyond it all distances count as good; nodes closer to a
   limit than ``floor_rad`` are not admissible at all);
2. among the paths within ``margin_tol_rad`` of that, the largest worst smallest singular
   value of the TCP Jacobian (capped at ``sigma_cap``);
3. among those within ``sigma_tol``, the least sum of squared joint steps plus soft
   penalties of the margins below their caps (so that the path is smooth and keeps away
   from the limits everywhere, not only at its worst sample).

With ``objective="feasible"`` (the ablation: no dexterity objective) only the hard limits
count (no floor) and the path is the one of least joint motion.

A *chain* is the joint path of one arm over several motions in a row (its carries and
reaches through a whole plan): the layers of all its motions, so that the joints chosen
at the end of one motion are those the next starts from. A motion may offer alternative
TCP paths (a reach's hand can turn either way round); the program takes the better, and
its ends may be fixed joints (the initial joints, or an arm parked at known joints).
Nodes that collide (a callback the caller gives: the sphere model of the workcell, with
the board and the other arm at that sample) are found lazily: the extracted path is
checked, the colliding layers are checked whole, their colliding nodes removed, and the
program solved again, until the path is free or ``max_repairs`` rounds have passed.

When no joint path exists, :class:`NoJointPath` names the motion, the sample and why: no
IK solution there (out of reach, or every solution nearer a limit than the floor, with
the joint), or no continuous motion into it (the smallest step, and the joint that moves
most in it), or collisions that could not be repaired (the callback's pair).

Hand flips: the parallel gripper holds the same way when turned half a turn about its
approach axis, so each TCP pose X is also X Rz(pi). Joint 7 turns the hand about that
axis, so the flipped pose's solutions are the others' with q7 moved by pi where that stays
inside joint 7's range; with ``hand_flip`` (default) both make each layer's nodes. A
path cannot switch between them along a motion (a step of pi), only across a jump, i.e.
at a regrasp: the chain picks, per hold, the flip whose joint 7 range fits the hold's
turns. :func:`flipped` tells which a node has.

The dynamic programs and the smallest singular values are compiled (:mod:`bimanual.motion.
_dp`, numba); the IK is the numpy one, batched over all samples and q7 values at once.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..core import kinematics
from ..core.panda import JOINT_NAMES, Q_MAX, Q_MIN
from . import _dp

NUM_BRANCHES = 4

# The hand turned half a turn about the TCP's z axis (the approach axis).
RZ_PI = np.diag([-1.0, -1.0, 1.0, 1.0])


def flipped(q: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Whether joints q (..., 7) put the TCP at X Rz(pi) rather than X (..., 4, 4) (the
    arm's base frame): the hand's x axis points against X's."""
    X_q = kinematics.forward_kinematics(np.asarray(q, float))
    return np.einsum("...i,...i->...", X_q[..., :3, 0], np.asarray(X)[..., :3, 0]) < 0.0


@dataclass(frozen=True)
class RedundancyParams:
    """Parameters of the redundancy resolution (module docstring).

    Attributes:
        num_q7: q7 values of the grid (evenly spaced inside its limits).
        max_step_rad: largest joint step between consecutive samples [rad].
        floor_rad: nodes nearer a joint limit than this are not admissible [rad].
        margin_cap_rad: joint-limit distances above this count alike [rad].
        margin_tol_rad: paths within this of the best worst margin are equally good [rad].
        sigma_cap: smallest singular values above this count alike.
        sigma_tol: paths within this of the best worst sigma_min are equally good.
        w_margin: weight of the soft penalty ``((cap - margin) / cap)^2`` per node.
        w_sigma: weight of the soft penalty ``((cap - sigma) / cap)^2`` per node.
        w_step: weight of the squared joint steps [1/rad^2].
        w_jump: weight of the squared joint distance of a jump (a free-space move whose
            joint path is made afterwards, :class:`Piece`) [1/rad^2].
        objective: ``"margin"`` (the lexicographic objective above) or ``"feasible"``
            (least joint motion within the hard limits: the ablation).
        refine: on failure, solve once more on a grid this many times finer.
        max_repairs: rounds of the lazy collision repair.
        sigma_iterations: bisection steps of the compiled sigma_min (about 1e-4 of the
            mean eigenvalue of J J^T).
        hand_flip: every TCP pose may also be reached with the hand turned half a turn
            about its approach axis (the parallel gripper's grasp is the same either way:
            grasp flips ``a`` and ``b``); the nodes of both make the layers, and a
            continuous path cannot switch between them while it follows a path, only
            across a free-space jump (module docstring, "Hand flips").
    """

    num_q7: int = 20
    max_step_rad: float = 0.35
    floor_rad: float = 0.08
    margin_cap_rad: float = 0.5
    margin_tol_rad: float = 0.02
    sigma_cap: float = 0.15
    sigma_tol: float = 0.01
    w_margin: float = 0.05
    w_sigma: float = 0.05
    w_step: float = 1.0
    w_jump: float = 0.1
    objective: str = "margin"
    refine: int = 2
    max_repairs: int = 8
    sigma_iterations: int = 14
    hand_flip: bool = True

    def __post_init__(self) -> None:
        if self.objective not in ("margin", "feasible"):
            raise ValueError(f"objective must be 'margin' or 'feasible', got {self.objective!r}")
        if self.num_q7 < 2 or self.refine < 1 or self.max_repairs < 0:
            raise ValueError("num_q7 must be >= 2, refine >= 1 and max_repairs >= 0")
        for name in ("max_step_rad", "margin_cap_rad", "sigma_cap"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"RedundancyParams.{name} must be positive")
        for name in ("floor_rad", "margin_tol_rad", "sigma_tol", "w_margin", "w_sigma", "w_step",
                     "w_jump"):  # fmt: skip
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"RedundancyParams.{name} must be >= 0")


class NoJointPath(Exception):
    """No continuous joint path exists (within the limits, the floor and collisions).

    Attributes:
        piece: index of the motion in the chain (-1: the start).
        name: the motion's name (the caller's, e.g. "segment 4 (carry)").
        sample: index of the sample in that motion.
        reason: one sentence.
        joint: index (0-6) of the joint the reason names, or None.
        pair: the colliding pair, or None.
    """

    def __init__(self, piece: int, name: str, sample: int, reason: str,
                 joint: int | None = None, pair: str | None = None):  # fmt: skip
        self.piece, self.name, self.sample = int(piece), name, int(sample)
        self.reason, self.joint, self.pair = reason, joint, pair
        super().__init__(f"{name}, sample {sample}: {reason}")


@dataclass
class Piece:
    """One motion of a chain.

    Attributes:
        name: for messages (e.g. "segment 4 (carry)").
        alternatives: TCP paths (n_i, 4, 4) in the arm's base frame, each ending at one
            common pose. Each starts at the chain's pose before this motion, and its first
            sample (that start) is not solved again; or, with ``jump``, anywhere: the arm
            gets there from the chain's last joints by a free-space move whose joint path
            is made afterwards (any two nodes connect; the squared joint distance counts
            ``w_jump`` times).
        end_fixed: joints (k, 7) [rad] the motion must end at (e.g. a parking pose), or
            None (free).
        jump: see ``alternatives``.
    """

    name: str
    alternatives: list[np.ndarray]
    end_fixed: np.ndarray | None = None
    jump: bool = False


@dataclass
class Chain:
    """A chain's joint path.

    Attributes:
        q_start: joints at the start (7,) [rad].
        q: per piece, the joints (n_i, 7) along its chosen alternative, its first row the
            joints it starts from.
        alternative: per piece, the index of the chosen alternative.
        min_margin_rad: smallest joint-limit distance over the path's nodes [rad].
        min_sigma: smallest sigma_min over the path's nodes.
        repairs: rounds of collision repair used.
        stats: counts (layers, nodes, solves) and times [s].
    """

    q_start: np.ndarray
    q: list[np.ndarray]
    alternative: list[int]
    min_margin_rad: float
    min_sigma: float
    repairs: int = 0
    stats: dict = field(default_factory=dict)


# The callback that finds bad nodes (colliding, or making a hold unstable):
# collides(pieces, alternatives, samples, q) -> (bool mask, description), for joint
# configurations q (n, 7) at sample samples[i] of alternative alternatives[i] of piece
# pieces[i] (piece -1: the start; alternative -1: the merged end of a piece's
# alternatives, its last sample), and a description of the first bad one (or "").
Collides = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, str]]


def margins(q: np.ndarray) -> np.ndarray:
    """Joint-limit distance (..., ) [rad] of joint positions (..., 7): the smallest of
    ``q - q_min`` and ``q_max - q`` over the joints (nan rows give nan)."""
    return np.minimum(q - Q_MIN, Q_MAX - q).min(axis=-1)


class _Layers:
    """The DAG of layers of one chain (module docstring): per layer its nodes, the piece,
    alternative and sample it belongs to, and its predecessors."""

    def __init__(self, start, pieces: Sequence[Piece], num_q7: int, hand_flip: bool = False,
                 q7_extra: Sequence[float] = ()):  # fmt: skip
        self.q7 = kinematics.sample_q7(num_q7)
        if len(q7_extra):
            lo, hi = self.q7.min(), self.q7.max()
            extra = np.clip(np.round(np.asarray(q7_extra, dtype=float), 6), lo, hi)
            self.q7 = np.unique(np.concatenate([self.q7, extra]))
        J = len(self.q7)
        self.K = K = NUM_BRANCHES * J * (2 if hand_flip else 1)
        poses, fixed, meta, preds, jumps = [], [], [], [], []

        def add(pose, fixed_q, piece, alt, sample, pred, jump=False):
            poses.append(pose)
            fixed.append(fixed_q)
            meta.append((piece, alt, sample))
            preds.append(pred)
            jumps.append([jump] * len(pred))
            return len(poses) - 1

        start = np.asarray(start, dtype=float)
        if start.shape == (4, 4):
            end = add(start, None, -1, 0, 0, [])
        else:
            end = add(None, start.reshape(-1, 7), -1, 0, 0, [])
        self.piece_layers: list[list[list[int]]] = []  # piece -> alternative -> layer ids
        self.piece_end: list[int] = []
        for k, piece in enumerate(pieces):
            alts = []
            ends = []
            for a, X in enumerate(piece.alternatives):
                X = np.asarray(X, dtype=float).reshape(-1, 4, 4)
                ids = [end]
                prev = end
                for i in range(0 if piece.jump else 1, len(X)):
                    last = i == len(X) - 1
                    fq = piece.end_fixed if (last and piece.end_fixed is not None) else None
                    prev = add(None if fq is not None else X[i],
                               None if fq is None else np.asarray(fq, float).reshape(-1, 7),
                               k, a, i, [prev], jump=piece.jump and i == 0)  # fmt: skip
                    ids.append(prev)
                alts.append(ids)
                ends.append(prev)
            if len(set(ends)) > 1:  # alternatives merge at their common end pose
                last_alt = piece.alternatives[0]
                X_end = np.asarray(last_alt, dtype=float).reshape(-1, 4, 4)[-1]
                fq = piece.end_fixed
                merge = add(None if fq is not None else X_end,
                            None if fq is None else np.asarray(fq, float).reshape(-1, 7),
                            k, -1, len(X_end) - 1, ends)  # fmt: skip
                end = merge
            else:
                end = ends[0]
            self.piece_layers.append(alts)
            self.piece_end.append(end)
        self.last = end
        L = len(poses)
        self.meta = np.array(meta, dtype=int).reshape(L, 3)
        self.pred_ptr = np.zeros(L + 1, dtype=np.int64)
        self.pred_ptr[1:] = np.cumsum([len(p) for p in preds])
        self.pred_idx = np.array([i for p in preds for i in p], dtype=np.int64)
        self.pred_jump = np.array([j for js in jumps for j in js], dtype=np.bool_)
        # Nodes: the IK of every pose layer at every q7, in one batch; fixed layers' joints.
        Q = np.full((L, K, 7), np.nan)
        self.fixed = np.zeros((L, K), dtype=bool)
        pose_ids = [i for i in range(L) if poses[i] is not None]
        if pose_ids:
            X = np.stack([poses[i] for i in pose_ids])
            if hand_flip:
                X = np.concatenate([X, X @ RZ_PI])
            S = kinematics.inverse_kinematics(X[:, None], self.q7[None, :], 0.0)  # (P, J, 4, 7)
            S = S.reshape(-1, len(pose_ids), NUM_BRANCHES * J, 7)  # (flips, P, ., 7)
            Q[pose_ids] = np.concatenate(list(S), axis=1)
        for i in range(L):
            if fixed[i] is not None:
                f = fixed[i]
                if len(f) > K:
                    raise ValueError(f"at most {K} fixed joint configurations per layer")
                Q[i, : len(f)] = f
                self.fixed[i, : len(f)] = True
        self.Q = np.ascontiguousarray(Q)
        self.finite = np.isfinite(Q).all(axis=-1)
        with np.errstate(invalid="ignore"):
            self.margin = np.where(self.finite, margins(np.nan_to_num(Q)), -np.inf)
        self.sigma = np.full((L, K), np.nan)
        self.L = L
        self.removed: dict[int, str] = {}  # per layer, why its nodes were removed

    def compute_sigma(self, mask: np.ndarray, iterations: int) -> None:
        """sigma_min of the nodes in mask whose sigma is not known yet."""
        todo = mask & np.isnan(self.sigma) & self.finite
        if todo.any():
            q = np.ascontiguousarray(self.Q[todo])
            out = np.empty(len(q))
            _dp.sigma_min(q, iterations, out)
            self.sigma[todo] = out


def _extract(layers: _Layers, arg: np.ndarray, n_last: int) -> np.ndarray:
    """Node index per layer along the path ending at node n_last of the last layer (-1 on
    layers off the path: the alternatives not taken)."""
    K = layers.K
    node = np.full(layers.L, -1, dtype=np.int64)
    l, n = layers.last, n_last
    while True:
        node[l] = n
        a = arg[l, n]
        if a < 0:
            break
        l, n = divmod(int(a), K)
    return node


def _solve(layers: _Layers, valid: np.ndarray, params: RedundancyParams):
    """The lexicographic program on the valid nodes: (node per layer, None), or (None, the
    nodes the failing stage reached) when no path exists."""
    L, K = valid.shape
    Q, pp, pi, pj = layers.Q, layers.pred_ptr, layers.pred_idx, layers.pred_jump
    step = float(params.max_step_rad)
    best = np.empty((L, K))
    arg = np.empty((L, K), dtype=np.int64)
    fixed = layers.fixed
    if params.objective == "margin":
        v1 = np.where(fixed, np.inf, np.minimum(layers.margin, params.margin_cap_rad))
        _dp.bottleneck(Q, valid, v1, pp, pi, pj, step, best, arg)
        b1 = float(best[layers.last].max())
        if b1 == -np.inf:
            return None, best > -np.inf
        ok = valid & (fixed | (v1 >= b1 - params.margin_tol_rad))
        # Sigma only where it can matter: nodes on some path through the admissible ones.
        fwd = ok & np.isfinite(best) & (best >= b1 - params.margin_tol_rad)
        fwd |= ok & fixed
        _dp.reachable_backward(Q, ok, pp, pi, pj, step, layers.last, fwd)
        layers.compute_sigma(fwd, params.sigma_iterations)
        v2 = np.where(fixed, np.inf, np.minimum(np.nan_to_num(layers.sigma, nan=-1.0),
                                                params.sigma_cap))  # fmt: skip
        _dp.bottleneck(Q, fwd, v2, pp, pi, pj, step, best, arg)
        b2 = float(best[layers.last].max())
        ok3 = fwd & (fixed | (v2 >= b2 - params.sigma_tol))
        cm = params.margin_cap_rad
        cs = params.sigma_cap
        pen_m = np.clip((cm - layers.margin) / cm, 0.0, None) ** 2
        sig = np.nan_to_num(layers.sigma, nan=0.0)
        pen_s = np.clip((cs - sig) / cs, 0.0, None) ** 2
        v3 = np.where(fixed, 0.0, params.w_margin * pen_m + params.w_sigma * pen_s)
    else:
        ok3 = valid
        v3 = np.zeros((L, K))
    _dp.additive(Q, ok3, np.ascontiguousarray(v3), pp, pi, pj, step, params.w_step,
                 params.w_jump, best, arg)  # fmt: skip
    last = best[layers.last]
    if not np.isfinite(last).any():
        return None, best < np.inf
    node = _extract(layers, arg, int(np.argmin(last)))
    return node, None


def _diagnose(layers: _Layers, valid: np.ndarray, reached: np.ndarray, pieces, params):
    """NoJointPath for the first layer that no path reaches (``reached``: the nodes the
    failed program reached)."""
    reach = reached & valid
    L = layers.L
    for l in range(L):
        if reach[l].any():
            continue
        piece, _, sample = layers.meta[l]
        name = "the start" if piece < 0 else pieces[piece].name
        if not valid[l].any():
            if not layers.finite[l].any():
                return NoJointPath(piece, name, sample, "the TCP pose is out of reach (no IK "
                                   "solution within the joint limits)")  # fmt: skip
            floor = 0.0 if params.objective == "feasible" else params.floor_rad
            if (layers.finite[l] & (layers.margin[l] >= floor)).any():
                pair = layers.removed.get(l, "")
                why = f"every IK solution there collides or makes a hold unstable ({pair or '-'})"
                return NoJointPath(piece, name, sample, why, pair=pair or None)
            m = layers.margin[l]
            n = int(np.nanargmax(np.where(layers.finite[l], m, -np.inf)))
            q = layers.Q[l, n]
            j = int(np.argmin(np.minimum(q - Q_MIN, Q_MAX - q)))
            return NoJointPath(
                piece, name, sample,
                f"every IK solution is within {params.floor_rad:.2f} rad of a joint limit "
                f"(the best keeps {m[n]:.3f} rad, from the limit of {JOINT_NAMES[j]})",
                joint=j,
            )  # fmt: skip
        # Valid nodes, none reachable: the smallest step from the reachable predecessors.
        best_step, best_joint = np.inf, -1
        for e in range(layers.pred_ptr[l], layers.pred_ptr[l + 1]):
            p = layers.pred_idx[e]
            src = layers.Q[p][reach[p]]
            dst = layers.Q[l][valid[l]]
            if len(src) == 0 or len(dst) == 0:
                continue
            D = np.abs(dst[:, None, :] - src[None, :, :])  # (d, s, 7)
            worst = D.max(axis=-1)
            i, k = np.unravel_index(int(np.argmin(worst)), worst.shape)
            if worst[i, k] < best_step:
                best_step, best_joint = float(worst[i, k]), int(np.argmax(D[i, k]))
        if best_joint < 0:
            return NoJointPath(piece, name, sample, "no continuous joint motion reaches it")
        # The joint that binds: one within a step of its limit in every solution the
        # paths reach at the previous sample (the nearest such, over those solutions).
        limit = ""
        joint = best_joint
        p_ids = layers.pred_idx[layers.pred_ptr[l] : layers.pred_ptr[l + 1]]
        src = [layers.Q[p][reach[p]] for p in p_ids]
        src = np.concatenate(src) if src else np.empty((0, 7))
        if len(src):
            gap = np.minimum(src - Q_MIN, Q_MAX - src)  # (s, 7)
            worst = gap.max(axis=0)  # per joint, its largest gap over the solutions
            binding = np.flatnonzero(worst < params.max_step_rad)
            if len(binding):
                # The joint the smallest step moves most, if it binds; else the nearest.
                if best_joint in binding:
                    joint = best_joint
                else:
                    joint = int(binding[np.argmin(worst[binding])])
                names = ", ".join(f"{JOINT_NAMES[j]} ({worst[j]:.2f} rad)" for j in binding)
                limit = (
                    f"; every solution reached at the previous sample is within a step "
                    f"of the limits of {names}"
                )
        return NoJointPath(
            piece, name, sample,
            f"no continuous joint motion reaches it from the previous sample: the smallest "
            f"step is {best_step:.2f} rad (> {params.max_step_rad:.2f}), of "
            f"{JOINT_NAMES[best_joint]}{limit}",
            joint=joint,
        )  # fmt: skip
    return NoJointPath(-1, "the chain", 0, "no joint path found")


def resolve_chain(
    start: np.ndarray,
    pieces: Sequence[Piece],
    params: RedundancyParams | None = None,
    *,
    collides: Collides | None = None,
    forbidden: Sequence[tuple[int, int, np.ndarray]] = (),
    q7_extra: Sequence[float] = (),
) -> Chain:
    """One arm's joint path through ``pieces`` (module docstring).

    Args:
        start: the pose the chain starts at (4, 4) (the arm's base frame; its joints are
            chosen), or fixed joints (7,) or (k, 7) [rad].
        pieces: the motions, in order.
        params: :class:`RedundancyParams`.
        collides: the collision callback (module docstring, :data:`Collides`); None: no
            collision check.
        forbidden: (piece, sample, q (7,)) nodes excluded (e.g. joints at which the caller
            found a hold unstable); piece -1 is the start.
        q7_extra: values of q7 [rad] sampled besides the grid at every sample (e.g. those
            of configurations a planner found, so that a tight configuration whose q7
            falls between the grid's values is still a node).

    Raises:
        NoJointPath: no joint path exists (the motion, the sample and why).
    """
    import time

    params = params or RedundancyParams()
    t0 = time.perf_counter()
    try:
        return _resolve(start, pieces, params, params.num_q7, collides, forbidden, t0,
                        q7_extra)  # fmt: skip
    except NoJointPath:
        if params.refine <= 1:
            raise
        # The finer grid's diagnosis stands (the coarse grid misses connections).
        return _resolve(start, pieces, params, params.num_q7 * params.refine, collides,
                        forbidden, t0, q7_extra)  # fmt: skip


def _resolve(start, pieces, params, num_q7, collides, forbidden, t0, q7_extra=()) -> Chain:
    import time

    layers = _Layers(start, pieces, num_q7, params.hand_flip, q7_extra)
    floor = 0.0 if params.objective == "feasible" else params.floor_rad
    valid = layers.finite & (layers.fixed | (layers.margin >= floor))
    for piece, sample, q in forbidden:
        rows = np.flatnonzero((layers.meta[:, 0] == piece) & (layers.meta[:, 2] == sample))
        for l in rows:
            hit = np.all(np.abs(layers.Q[l] - np.asarray(q, float)) < 1e-6, axis=-1)
            valid[l] &= ~hit
    repairs = 0
    solves = 0
    while True:
        node, reached = _solve(layers, valid, params)
        solves += 1
        if node is None:
            raise _diagnose(layers, valid, reached, pieces, params)
        if collides is None:
            break
        on = np.flatnonzero(node >= 0)
        q_path = layers.Q[on, node[on]]
        bad, pair = collides(layers.meta[on, 0], layers.meta[on, 1], layers.meta[on, 2], q_path)
        if not np.any(bad):
            break
        if repairs >= params.max_repairs:
            l = on[int(np.argmax(bad))]
            piece, _, sample = layers.meta[l]
            name = "the start" if piece < 0 else pieces[piece].name
            raise NoJointPath(piece, name, sample,
                              f"collision ({pair}) not repaired in {repairs} rounds",
                              pair=pair)  # fmt: skip
        repairs += 1
        # Check the colliding layers whole and remove their colliding nodes.
        for l in on[np.asarray(bad, dtype=bool)]:
            cand = np.flatnonzero(valid[l] & ~layers.fixed[l])
            if len(cand) == 0:
                continue
            meta = layers.meta[l]
            hit, why = collides(np.full(len(cand), meta[0]), np.full(len(cand), meta[1]),
                                np.full(len(cand), meta[2]), layers.Q[l, cand])  # fmt: skip
            valid[l, cand[np.asarray(hit, dtype=bool)]] = False
            if why:
                layers.removed[int(l)] = why
            if layers.fixed[l, node[l]]:  # a fixed node collides: nothing to choose
                valid[l, node[l]] = False
    # The path, per piece, along the chosen alternative.
    q_start = layers.Q[0, node[0]].copy()
    out_q, out_alt = [], []
    for k, alts in enumerate(layers.piece_layers):
        chosen = 0
        for a, ids in enumerate(alts):
            if all(node[i] >= 0 for i in ids[1:]) and (len(ids) == 1 or node[ids[-1]] >= 0):
                chosen = a
                break
        ids = alts[chosen]
        end = layers.piece_end[k]
        rows = [layers.Q[i, node[i]] for i in ids]
        if end != ids[-1]:  # merged: the merge layer's node is the piece's end
            rows[-1] = layers.Q[end, node[end]]
        out_q.append(np.array(rows).reshape(-1, 7))
        out_alt.append(chosen)
    on = np.flatnonzero(node >= 0)
    path_q = layers.Q[on, node[on]]
    free = ~layers.fixed[on, node[on]]
    m = margins(path_q[free]) if free.any() else np.array([np.inf])
    s = kinematics.min_singular_value(path_q[free]) if free.any() else np.array([np.inf])
    return Chain(
        q_start=q_start,
        q=out_q,
        alternative=out_alt,
        min_margin_rad=float(np.min(m)),
        min_sigma=float(np.min(s)),
        repairs=repairs,
        stats={
            "layers": layers.L,
            "nodes": int(layers.finite.sum()),
            "solves": solves,
            "num_q7": num_q7,
            "time_s": time.perf_counter() - t0,
        },
    )


def resolve_path(
    X: np.ndarray,
    params: RedundancyParams | None = None,
    *,
    q_start: np.ndarray | None = None,
    q_goal: np.ndarray | None = None,
    collides: Collides | None = None,
) -> np.ndarray:
    """The joint path (n, 7) [rad] along one TCP path X (n, 4, 4) (the arm's base frame):
    from ``q_start`` (7,) or (k, 7) if given (FK of it must be X[0]), else from the best
    start; to ``q_goal`` (one of them) if given, else the best end.

    Raises:
        NoJointPath: as :func:`resolve_chain` (piece 0 is the path).
    """
    X = np.asarray(X, dtype=float).reshape(-1, 4, 4)
    start = X[0] if q_start is None else np.asarray(q_start, dtype=float)
    piece = Piece("the path", [X], None if q_goal is None else np.asarray(q_goal, float))
    chain = resolve_chain(start, [piece], params, collides=collides)
    return chain.q[0]
