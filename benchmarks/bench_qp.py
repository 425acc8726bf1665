"""Speed of the QP controller's tick (bimanual.core.qp) and the solver choice.

Two motions, 300 ticks each at 100 Hz, both arms holding the board with the default
grasps and the state following the command exactly (the board rigid with the left TCP):

- ``carry``: the board carried 10 cm forward, 8 cm up and turned 0.2 rad about z in 3 s
  (minimum-jerk), with its feed-forward twist; 2 cm tubes; no pair within the influence
  distance except at the grasps;
- ``lower``: the board lowered from 0.30 m to 0.17 m over the obstacle (its bottom 4 cm
  above the obstacle's top), so the board-obstacle collision rows are active.

Per tick: ``rows`` (inputs, kinematics, the collision rows, the cost and constraints,
updating the MathematicalProgram), ``solve`` (the solver), ``total`` (with the check and
the refinement). Each motion runs ``repeats`` times; the run with the smallest median
tick is reported (the VM's timings vary between runs). Then the parts alone (best of
``repeats``), and the solvers on the ``lower`` ticks: each solver's tick and its largest
deviation from the exact solution (the KKT solution on the active set, see
``BimanualQP._refine``), with and without that refinement.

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


def best_run(make_qp, motion, repeats: int):
    best = None
    for _ in range(repeats):
        qp = make_qp()
        results, inputs = run_motion(qp, motion)
        stats = tick_stats(results)
        if best is None or stats["median_us"]["total"] < best[0]["median_us"]["total"]:
            best = (stats, results, inputs, qp)
    return best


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
    info = machine_info()
    out = {"machine": info, "repeats": repeats, "motions": {}, "parts_us": {}, "solvers": {}}
    runs = {}
    for name, motion in motions.items():
        stats, results, inputs, qp = best_run(
            lambda: BimanualQP(QPParams(), model), motion, repeats
        )
        stats["min_distance_m"] = float(min(r.min_distance for r in results))
        stats["tracker_refreshes"] = qp._tracker.refreshes
        out["motions"][name] = stats
        runs[name] = (results, inputs, qp)

    # The parts of one tick, alone (the 'lower' motion, mid-way).
    results, inputs, qp = runs["lower"]
    args = inputs[N_TICKS // 2]
    qL, qR, _, _, _, _, held, X_WB = args
    tracker = model.distance_constraint_tracker(qp.params.num_collision_rows)
    tracker(qL, qR, X_WB, held)
    J = K.geometric_jacobian(np.stack((qL, qR)))
    parts = {
        "collision rows, DistanceConstraintTracker (cached candidates)": lambda: tracker(
            qL, qR, X_WB, held
        ),
        "collision rows, distance_constraints (no cache)": lambda: model.distance_constraints(
            qL, qR, X_WB, held, num_constraints=qp.params.num_collision_rows
        ),
        "sigma_min and its gradient, both arms": lambda: QP.sigma_min_and_gradient(J),
        "OSQP solve alone, eps 1e-3 (the first pass)": lambda: qp._solver.Solve(
            qp.prog, None, qp._passes[0]
        ),
        "OSQP solve alone, eps 1e-6": lambda: qp._solver.Solve(qp.prog, None, qp._passes[-1]),
        "whole tick": lambda: qp.solve(*args),
    }
    qp.solve(*args)
    for label, fn in parts.items():
        out["parts_us"][label] = best_time(fn, repeats, 300) * 1e6

    # Solvers on the 'lower' ticks: time and deviation from the exact solution.
    reference = [r.qdot for r in results]
    exact = [r.refined for r in results]
    variants = {
        "OSQP 1e-3, refined, 1e-6 fallback (default)": QPParams(),
        "OSQP 1e-6, refined": QPParams(osqp_eps_first=1e-6),
        "OSQP 1e-6, not refined": QPParams(refine=False),
        "OSQP 1e-3 (its default), not refined": QPParams(refine=False, osqp_eps=1e-3),
        "Clarabel, refined": QPParams(solver="clarabel"),
        "Clarabel, not refined": QPParams(solver="clarabel", refine=False),
    }
    for label, params in variants.items():
        best = None
        for _ in range(repeats):
            v = BimanualQP(params, model)
            rs = [v.solve(*a) for a in inputs]
            med = np.median([r.timings["total"] for r in rs])
            if best is None or med < best[0]:
                best = (med, rs)
        med, rs = best
        dev = [
            np.abs(r.qdot - ref).max()
            for r, ref, e in zip(rs, reference, exact, strict=True)
            if e and r.ok
        ]
        out["solvers"][label] = {
            "tick_median_us": med * 1e6,
            "tick_p90_us": np.quantile([r.timings["total"] for r in rs], 0.9) * 1e6,
            "solve_median_us": np.median([r.timings["solve"] for r in rs]) * 1e6,
            "max_deviation": float(max(dev)) if dev else float("nan"),
            "failed": int(sum(not r.ok for r in rs)),
        }  # fmt: skip

    print(info)
    print(f"{N_TICKS} ticks per motion, best of {repeats} runs; both arms hold the board")
    print(f"{'motion':<8} {'':<6} {'rows':>9} {'solve':>9} {'total':>9}   notes")
    for name, s in out["motions"].items():
        for stat in ("median_us", "p90_us"):
            v = s[stat]
            note = ""
            if stat == "median_us":
                note = (
                    f"failed {s['failed']}, refined {s['refined']}/{N_TICKS}, "
                    f"min distance {s['min_distance_m']:.3f} m, "
                    f"{s['tracker_refreshes']} candidate refreshes"
                )
            print(
                f"{name:<8} {stat[:-3]:<6} {v['rows']:>6.0f} us {v['solve']:>6.0f} us "
                f"{v['total']:>6.0f} us   {note}"
            )
    print(f"\n{'part of one tick (lower, mid-way)':<66} {'best':>9}")
    for label, us in out["parts_us"].items():
        print(f"{label:<66} {us:>6.0f} us")
    print(f"\n{'solver (lower ticks)':<44} {'tick med':>9} {'tick p90':>9} {'solve med':>10} "
          f"{'max |dqdot|':>12}")  # fmt: skip
    for label, s in out["solvers"].items():
        print(
            f"{label:<44} {s['tick_median_us']:>6.0f} us {s['tick_p90_us']:>6.0f} us "
            f"{s['solve_median_us']:>7.0f} us {s['max_deviation']:>12.1e}"
            + (f"  ({s['failed']} failed)" if s["failed"] else "")
        )
    total = out["motions"]["lower"]["median_us"]["total"]
    print(
        f"\nmedian tick {total:.0f} us against a target of {TARGET_US:.0f} us "
        f"({'met' if total <= TARGET_US else 'not met'})"
    )
    return out


if __name__ == "__main__":
    main()
