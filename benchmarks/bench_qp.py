"""Speed of the QP controller's tick (bimanual.core.qp): the compiled path against the
numpy one, and the solver choice.

Two motions, 300 ticks each at 100 Hz, both arms holding the board with the default
grasps and the state following the command exactly (the board rigid with the left TCP):

- ``carry``: the board carried 10 cm forward, 8 cm up and turned 0.2 rad about z in 3 s
  (minimum-jerk), with its feed-forward twist; 2 cm tubes; no pair within the influence
  distance except at the grasps;
- ``lower``: the board lowered from 0.30 m to 0.17 m over the obstacle (its bottom 4 cm
  above the obstacle's top), so the board-obstacle collision rows are active.

Per tick: ``rows`` (inputs, kinematics, the collision rows, the cost and constraints),
``solve`` (the solver, with the active-set solver's check), ``total`` (with the
refinement, the check and the result). Four variants run the same tick inputs, one after
the other in each of ``repeats`` rounds (the machine's load varies; each variant's round
with the smallest median tick is reported): the rows compiled (``QPParams.compiled``, the
default) or in numpy, solved by the compiled active-set solver (the default) or by OSQP
at eps 1e-3 with the KKT refinement (the numpy rows with OSQP are the path before the
kernels). Then the parts of one tick alone (best of ``repeats``), and the solvers on the
``lower`` ticks: each one's tick and its largest deviation from the active-set solution
(exact: it satisfies the KKT conditions to rounding).

Run: ``python benchmarks/bench_qp.py``.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np

if importlib.util.find_spec("bimanual") is None:  # run from a source checkout
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import best_time, machine_info  # noqa: E402
from pydrake.math import RigidTransform, RollPitchYaw  # noqa: E402

from bimanual.core import _kernels  # noqa: E402
from bimanual.core import collision as C  # noqa: E402
from bimanual.core import kinematics as K  # noqa: E402
from bimanual.core import qp as QP  # noqa: E402
from bimanual.core.collision import WorkcellCollisionModel  # noqa: E402
from bimanual.core.qp import BimanualQP, QPParams  # noqa: E402
from bimanual.hold import DefaultHoldGrasps  # noqa: E402
from bimanual.scenario import load_scenario  # noqa: E402

ARMS = ("left", "right")
BOTH = ("left", "right")
TARGET_US = 150.0
N_TICKS = 300
DT = 0.01


def _min_jerk(s: np.ndarray) -> np.ndarray:
    return 10 * s**3 - 15 * s**4 + 6 * s**5


class Motion:
    """Desired TCP poses and twists of both arms for a rigid motion of the board."""

    def __init__(self, model, scenario, X_WB0: np.ndarray, delta: RigidTransform, T: float):
        grasps = DefaultHoldGrasps(scenario)
        self.X_BG = {a: grasps[n].X_BG for a, n in zip(ARMS, scenario.arms, strict=True)}
        self.model, self.X_WB0, self.delta, self.T = model, X_WB0, delta, T
        self.q0 = []
        for a in ARMS:
            qa, ok = K.best_ik(np.linalg.inv(model.X_WBase[a]) @ X_WB0 @ self.X_BG[a])
            if not ok:
                raise RuntimeError(f"{a}: the default grasp is out of reach")
            self.q0.append(qa)

    def board(self, t: float) -> np.ndarray:
        s = _min_jerk(np.clip(t / self.T, 0.0, 1.0))
        rpy = self.delta.rotation().ToRollPitchYaw().vector() * s
        X = RigidTransform(RollPitchYaw(rpy), self.delta.translation() * s)
        c = RigidTransform(self.X_WB0[:3, 3])
        return (c @ X @ c.inverse()).GetAsMatrix4() @ self.X_WB0

    def desired(self, t: float, h: float = 1e-4):
        X = {a: self.board(t) @ self.X_BG[a] for a in ARMS}
        Xh = {a: self.board(t + h) @ self.X_BG[a] for a in ARMS}
        V = np.zeros((2, 6))
        for i, a in enumerate(ARMS):
            V[i, :3] = QP.rotation_vectors((Xh[a][:3, :3] @ X[a][:3, :3].T)[None])[0] / h
            V[i, 3:] = (Xh[a][:3, 3] - X[a][:3, 3]) / h
        return X, V


def run_motion(qp: BimanualQP, motion: Motion, n: int = N_TICKS):
    """Ticks along the motion with perfect tracking; the results and the tick inputs."""
    qp.reset()
    q = np.stack(motion.q0)
    qdot = np.zeros(14)
    tube = np.full((2, 2), 0.02)
    results, inputs = [], []
    X_GB = np.linalg.inv(motion.X_BG["left"])
    for k in range(n):
        X_des, V = motion.desired(k * DT)
        X_WB = motion.model.X_WBase["left"] @ K.forward_kinematics(q[0]) @ X_GB
        args = (q[0].copy(), q[1].copy(), qdot.copy(), X_des, V, tube, BOTH, X_WB)
        r = qp.solve(*args)
        results.append(r)
        inputs.append(args)
        if r.ok:
            qdot = r.qdot
            q = q + qdot.reshape(2, 7) * DT
        else:
            qdot = np.zeros(14)
    return results, inputs


def tick_stats(results) -> dict:
    T = np.array([[r.timings[k] for k in ("rows", "solve", "total")] for r in results]) * 1e6
    return {
        "median_us": dict(zip(("rows", "solve", "total"), np.median(T, axis=0), strict=True)),
        "p90_us": dict(zip(("rows", "solve", "total"), np.quantile(T, 0.9, axis=0), strict=True)),
        "failed": int(sum(not r.ok for r in results)),
        "refined": int(sum(r.refined for r in results)),
    }


VARIANTS = {
    "compiled rows, active set (default)": {},
    "compiled rows, OSQP + refinement": {"solver": "osqp"},
    "numpy rows, active set": {"compiled": False},
    "numpy rows, OSQP + refinement (before)": {"compiled": False, "solver": "osqp"},
    "compiled rows, active set, posture term": {"_posture": True},
}
"""Variants: QPParams keywords; ``_posture``: ticks with a posture reference for both arms
(the simulation's ticks have one: the trajectory source's ``posture_desired``)."""
DEFAULT, BEFORE = "compiled rows, active set (default)", "numpy rows, OSQP + refinement (before)"


def run_inputs(qp: BimanualQP, inputs, posture: bool = False) -> list:
    """The ticks of ``inputs``; with ``posture`` each with a posture reference 0.1 rad from
    its joints."""
    qp.reset()
    if posture:
        return [qp.solve(*a, q_posture=(a[0] + 0.1, a[1] - 0.1)) for a in inputs]
    return [qp.solve(*a) for a in inputs]


def compare_variants(model, inputs, repeats: int) -> dict:
    """Each variant's best round (smallest median tick) over the same inputs, the variants
    interleaved round by round."""
    qps = {
        label: BimanualQP(QPParams(**{k: v for k, v in kw.items() if k != "_posture"}), model)
        for label, kw in VARIANTS.items()
    }
    best = {}
    for _ in range(repeats):
        for label, qp in qps.items():
            before = qp._tracker.refreshes
            results = run_inputs(qp, inputs, VARIANTS[label].get("_posture", False))
            stats = tick_stats(results)
            stats["tracker_refreshes"] = qp._tracker.refreshes - before
            if (
                label not in best
                or stats["median_us"]["total"] < best[label][0]["median_us"]["total"]
            ):
                best[label] = (stats, results)
    out = {}
    reference = best[DEFAULT][1]
    for label, (stats, results) in best.items():
        stats["min_distance_m"] = float(min(r.min_distance for r in results))
        stats["max_deviation"] = float(
            max(np.abs(r.qdot - ref.qdot).max() for r, ref in zip(results, reference, strict=True))
        )
        out[label] = stats
    return out


def _parsed(args):
    """The checked inputs of BimanualQP._rows_compiled / _rows_numpy of one tick."""
    qL, qR, qdot, X_des, V, tube, held, X_WB = args
    q = np.stack((qL, qR))
    Xd = QP._pair(X_des, "X", (4, 4))
    Vd = QP._pair(V, "V", (6,))
    tb = QP._pair(tube, "tube", (2,), ((6,),))
    return q, np.ascontiguousarray(qdot), Xd, Vd, tb, tuple(held), X_WB, None


def bench_parts(model, args, repeats: int) -> dict:
    """The parts of one tick alone, compiled and numpy."""
    fast = BimanualQP(QPParams(), model)
    slow = BimanualQP(QPParams(compiled=False, solver="osqp"), model)
    for qp in (fast, slow):
        qp.solve(*args)
    parsed = _parsed(args)
    q, held = parsed[0], parsed[5]
    held_idx = tuple(ARMS.index(a) for a in held)
    X_WB = args[7]
    w = np.full(2, model.board_size[2])
    tf, ts = fast._tracker, slow._tracker
    J = fast._J.copy()
    sigma, grad = np.empty(2), np.empty((2, 7))
    c_fast = fast._rows_compiled(*parsed)[0]
    c_slow = slow._rows_numpy(*parsed)[0]
    n = fast.params.num_collision_rows
    frames_args = (
        q, w, model._X_WBase2, C._T_TABLE, C._X_L7_GRIPPER, C._HAND_Y_L7, C._POINT_BODY,
        C._POINT_LOCAL, C.NUM_SPHERES, tf._X, tf._P, False, tf._P, False, np.eye(4),
        np.eye(4), 0.0, False,
    )  # fmt: skip
    parts = {
        "body frames of both arms": (
            lambda: _kernels.tracker_frames(*frames_args),
            lambda: model._tick_frames_points(q, w),
        ),
        "collision rows, DistanceConstraintTracker (cached candidates)": (
            lambda: tf._compiled_rows(q, w, X_WB, held_idx),
            lambda: ts(q[0], q[1], X_WB, held),
        ),
        "collision rows, distance_constraints (no cache)": (
            None,
            lambda: model.distance_constraints(q[0], q[1], X_WB, held, num_constraints=n),
        ),
        "sigma_min and its gradient, both arms": (
            lambda: _kernels.sigma_min_and_gradient(J, sigma, grad),
            lambda: QP.sigma_min_and_gradient(J),
        ),
        "all rows (frames, collision rows, cost, constraints)": (
            lambda: fast._rows_compiled(*parsed),
            lambda: slow._rows_numpy(*parsed),
        ),
        "solve and check (active set | OSQP 1e-3 + refinement)": (
            lambda: fast._solve_rows(c_fast),
            lambda: slow._solve_rows(c_slow),
        ),
        "whole tick": (lambda: fast.solve(*args), lambda: slow.solve(*args)),
    }
    out = {}
    for label, (compiled, numpy_fn) in parts.items():
        out[label] = tuple(
            None if fn is None else best_time(fn, repeats, 300) * 1e6 for fn in (compiled, numpy_fn)
        )
    return out


SOLVERS = {
    "active set (default)": QPParams(),
    "OSQP 1e-3, refined, 1e-6 fallback": QPParams(solver="osqp"),
    "OSQP 1e-6, refined": QPParams(solver="osqp", osqp_eps_first=1e-6),
    "OSQP 1e-6, not refined": QPParams(solver="osqp", refine=False),
    "OSQP 1e-3 (its default), not refined": QPParams(solver="osqp", refine=False, osqp_eps=1e-3),
    "Clarabel, refined": QPParams(solver="clarabel"),
    "Clarabel, not refined": QPParams(solver="clarabel", refine=False),
}


def compare_solvers(model, inputs, reference, repeats: int) -> dict:
    out = {}
    for label, params in SOLVERS.items():
        best = None
        for _ in range(repeats):
            rs = run_inputs(BimanualQP(params, model), inputs)
            med = np.median([r.timings["total"] for r in rs])
            if best is None or med < best[0]:
                best = (med, rs)
        med, rs = best
        dev = [
            np.abs(r.qdot - ref.qdot).max() for r, ref in zip(rs, reference, strict=True) if r.ok
        ]
        out[label] = {
            "tick_median_us": med * 1e6,
            "tick_p90_us": np.quantile([r.timings["total"] for r in rs], 0.9) * 1e6,
            "solve_median_us": np.median([r.timings["solve"] for r in rs]) * 1e6,
            "max_deviation": float(max(dev)) if dev else float("nan"),
            "failed": int(sum(not r.ok for r in rs)),
        }
    return out


def main(repeats: int = 5) -> dict:
    scenario = load_scenario()
    model = WorkcellCollisionModel.from_scenario(scenario)
    X_WB0 = scenario.board.initial_pose().GetAsMatrix4()
    carry = RigidTransform(RollPitchYaw(0, 0, 0.2), [0.1, 0, 0.08])
    lower = RigidTransform([0.1, 0.0, -0.13])
    motions = {
        "carry": Motion(model, scenario, X_WB0, carry, 3.0),
        "lower": Motion(model, scenario, X_WB0, lower, 2.5),
    }
    info = machine_info("numba")
    out = {"machine": info, "repeats": repeats, "motions": {}, "parts_us": {}, "solvers": {}}
    inputs = {}
    for name, motion in motions.items():
        _, inputs[name] = run_motion(BimanualQP(QPParams(), model), motion)  # warm-up too
        out["motions"][name] = compare_variants(model, inputs[name], repeats)
    out["parts_us"] = bench_parts(model, inputs["lower"][N_TICKS // 2], repeats)
    reference = run_inputs(BimanualQP(QPParams(), model), inputs["lower"])
    out["solvers"] = compare_solvers(model, inputs["lower"], reference, repeats)

    print(info)
    print(f"{N_TICKS} ticks per motion, best of {repeats} rounds; both arms hold the board")
    print(
        f"{'motion':<7} {'variant':<40} {'rows':>7} {'solve':>7} {'total':>7} {'p90':>7}"
        f"   notes (medians and p90 of total in us)"
    )
    for name, variants in out["motions"].items():
        for label, s in variants.items():
            m, p90 = s["median_us"], s["p90_us"]
            note = (
                f"failed {s['failed']}, exact {s['refined']}/{N_TICKS}, "
                f"max |dqdot| {s['max_deviation']:.0e}"
            )
            if label == DEFAULT:
                note += (
                    f", min distance {s['min_distance_m']:.3f} m, "
                    f"{s['tracker_refreshes']} candidate refreshes"
                )
            print(
                f"{name:<7} {label:<40} {m['rows']:>7.0f} {m['solve']:>7.0f} "
                f"{m['total']:>7.0f} {p90['total']:>7.0f}   {note}"
            )
    print(f"\n{'part of one tick (lower, mid-way)':<58} {'compiled':>10} {'numpy':>10}")
    for label, (fast, slow) in out["parts_us"].items():
        fast_s = "" if fast is None else f"{fast:>7.1f} us"
        print(f"{label:<58} {fast_s:>10} {slow:>7.1f} us")
    print(
        f"\n{'solver (lower ticks, compiled rows)':<40} {'tick med':>9} {'tick p90':>9} "
        f"{'solve med':>10} {'max |dqdot|':>12}"
    )
    for label, s in out["solvers"].items():
        print(
            f"{label:<40} {s['tick_median_us']:>6.0f} us {s['tick_p90_us']:>6.0f} us "
            f"{s['solve_median_us']:>7.0f} us {s['max_deviation']:>12.1e}"
            + (f"  ({s['failed']} failed)" if s["failed"] else "")
        )
    for name in motions:
        total = out["motions"][name][DEFAULT]["median_us"]["total"]
        before = out["motions"][name][BEFORE]["median_us"]["total"]
        print(
            f"{name}: median tick {total:.0f} us (before {before:.0f} us, {before / total:.1f}x) "
            f"against a target of {TARGET_US:.0f} us ({'met' if total <= TARGET_US else 'not met'})"
        )
    return out


if __name__ == "__main__":
    main()
