"""Speed of the force stability check, per solver route (bimanual.core.stability).

Candidates: two-arm holds in the default workcell (arm bases at y = +-0.35 m), the board
(0.60 x 0.40 x 0.02 m, 2.4 kg) at jittered poses in front of the robots (x 0.4-0.6 m,
y -0.1-0.1 m, z 0.25-0.4 m, yaw 90 +- 23 deg), one grasp on each arm's half of the
perimeter, configurations from ``best_ik`` (8 q7 samples), and a cutting or drilling
load (up to 40 N in the board's plane plus up to 40 N pushing down) at a random point.
About 60% of them are stable, so both outcomes are timed.

Each route checks the first N candidates with one ``check_stability_batch`` call; the
figure is the best of ``repeats`` runs. The slow routes are timed only up to
``slow_max`` candidates; one block-diagonal LP holding every candidate
(``block_size=0``) only up to ``one_lp_max`` (its time grows faster than linearly).
The last column is the largest relative deviation of u from the ``"highs"`` route on
the first 100 candidates.

Run: ``python benchmarks/bench_stability.py``.
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import sys
from pathlib import Path

import numpy as np

if importlib.util.find_spec("bimanual") is None:  # run from a source checkout
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import best_time, machine_info  # noqa: E402

from bimanual.core import kinematics as K  # noqa: E402
from bimanual.core import stability as S  # noqa: E402
from bimanual.core.grasps import edge_grasp_candidates  # noqa: E402

SIZE = (0.60, 0.40, 0.02)
MASS = 2.4
TARGET_PER_S = 2_000  # two-arm checks per second the planner needs


def _pose(p, yaw: float) -> np.ndarray:
    X = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    X[:2, :2] = [[c, -s], [s, c]]
    X[:3, 3] = p
    return X


def make_candidates(n: int, seed: int = 0):
    """n two-arm candidates in the default workcell (module docstring).

    Returns:
        X_WB (n, 4, 4), X_BG (n, 2, 4, 4), q (n, 2, 7), X_WBase (2, 4, 4), w_h (n, 6).
    """
    rng = np.random.default_rng(seed)
    X_WBase = np.array([_pose((0.0, 0.35, 0.0), 0.0), _pose((0.0, -0.35, 0.0), 0.0)])
    grasps = edge_grasp_candidates(SIZE)
    halves = (
        np.array([g.X_BG for g in grasps if g.X_BG[0, 3] > 0.1]),  # +x half: left arm
        np.array([g.X_BG for g in grasps if g.X_BG[0, 3] < -0.1]),
    )
    out_X, out_G, out_q = [], [], []
    have = 0
    while have < n:
        m = 2 * (n - have) + 16
        p = np.column_stack(
            (rng.uniform(0.4, 0.6, m), rng.uniform(-0.1, 0.1, m), rng.uniform(0.25, 0.4, m))
        )
        X_WB = np.array([_pose(pi, np.pi / 2 + rng.uniform(-0.4, 0.4)) for pi in p])
        X_BG = np.stack([h[rng.integers(len(h), size=m)] for h in halves], axis=1)
        X_BaseTcp = np.linalg.inv(X_WBase)[None] @ X_WB[:, None] @ X_BG
        q, ok = K.best_ik(X_BaseTcp, K.sample_q7(8))
        keep = np.all(ok, axis=1)
        out_X.append(X_WB[keep])
        out_G.append(X_BG[keep])
        out_q.append(q[keep])
        have += int(keep.sum())
    X_WB, X_BG, q = (np.concatenate(a)[:n] for a in (out_X, out_G, out_q))
    point = np.column_stack(
        (rng.uniform(-0.2, 0.2, n), rng.uniform(-0.12, 0.12, n), np.full(n, 0.01))
    )
    force = np.column_stack(
        (rng.uniform(-40, 40, n), rng.uniform(-40, 40, n), -rng.uniform(0, 40, n))
    )
    return X_WB, X_BG, q, X_WBase, S.operation_wrench_about_com(point, force)


def main(
    sizes: tuple[int, ...] = (100, 1_000, 5_000),
    slow_max: int = 1_000,
    one_lp_max: int = 1_000,
    repeats: int = 3,
    seed: int = 0,
) -> dict:
    """Runs the benchmark, prints a table and returns the figures.

    Returns:
        {"rows": [{"route", "n", "time_s", "checks_per_s", "stable_fraction",
        "fallbacks"}, ...], "agreement": {route: max relative deviation of u from
        "highs"},
        "target_per_s": ..., "ipm_meets_target": bool}.
    """
    n_max = max(sizes)
    X_WB, X_BG, q, X_WBase, w_h = make_candidates(n_max, seed)

    def run(route: str, n: int):
        kwargs = {"solver": route}
        if route == "highs-block (one LP)":
            kwargs = {"solver": "highs-block", "block_size": 0}
        return S.check_stability_batch(X_WB[:n], X_BG[:n], q[:n], X_WBase, MASS, w_h[:n], **kwargs)

    routes = {
        "ipm": n_max,
        f"highs-block (blocks of {S.HIGHS_BLOCK_SIZE})": n_max,
        "highs-block (one LP)": one_lp_max,
        "highs": slow_max,
        "clarabel": slow_max,
    }
    reference = run("highs", min(100, n_max)).u
    rows, agreement = [], {}
    for route, limit in routes.items():
        name = "highs-block" if route.startswith("highs-block (blocks") else route
        agreement[route] = float(np.max(np.abs(run(name, reference.size).u / reference - 1.0)))
        for n in sizes:
            if n > limit:
                continue
            result = run(name, n)
            t = best_time(lambda name=name, n=n: run(name, n), repeats)
            rows.append(
                {
                    "route": route,
                    "n": n,
                    "time_s": t,
                    "checks_per_s": n / t,
                    "stable_fraction": float(np.mean(result.stable)),
                    "fallbacks": int(np.count_nonzero(result.fallback)),
                }
            )

    print(machine_info("scipy"))
    print(f"two-arm stability checks, best of {repeats}; target {TARGET_PER_S} checks/s")
    header = f"| {'route':<28} | {'N':>5} | {'time (s)':>9} | {'checks/s':>9} | {'stable':>6} |"
    header += f" {'IPM fallbacks':>13} | {'max rel. dev. from highs':>24} |"
    print(header)
    print("|" + "|".join("-" * (len(c)) for c in header.split("|")[1:-1]) + "|")
    for r in rows:
        print(
            f"| {r['route']:<28} | {r['n']:>5} | {r['time_s']:>9.4f} | "
            f"{r['checks_per_s']:>9.0f} | {r['stable_fraction']:>6.2f} | {r['fallbacks']:>13} | "
            f"{agreement[r['route']]:>24.1e} |"
        )
    ipm_rates = [r["checks_per_s"] for r in rows if r["route"] == "ipm"]
    meets = bool(ipm_rates) and min(ipm_rates) >= TARGET_PER_S
    print(f"ipm: {min(ipm_rates):.0f} to {max(ipm_rates):.0f} checks/s (target {TARGET_PER_S})")
    return {
        "rows": rows,
        "agreement": agreement,
        "target_per_s": TARGET_PER_S,
        "ipm_meets_target": meets,
    }


if __name__ == "__main__":
    main()
