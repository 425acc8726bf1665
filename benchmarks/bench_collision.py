"""Speed of bimanual.core.collision against Drake's signed-distance queries on the station.

1. ``WorkcellCollisionModel.min_distances`` (exact minimum per pair class) and
   ``in_collision`` (margin 0) on batches of 1, 100 and 10,000 random two-arm
   configurations (uniform in the joint limits; the board at the scenario's pose, held by
   both arms).
2. ``distance_constraints`` for one configuration: both arms holding the board at the
   scenario's pose (IK of the default grasps), the same with the board lowered to 6 cm
   above the obstacle (board rows active), and the mean over random configurations; and
   in both holds the QP controller's per-tick call, a ``DistanceConstraintTracker``
   between refreshes (12 rows), compiled (numba) and in numpy.
3. Drake: per configuration, ``SetArmPositions`` (both arms) + ``SetBoardPose`` +
   ``QueryObject.ComputeSignedDistancePairwiseClosestPoints()`` on
   ``MakeBimanualStation(load_scenario())`` (7,468 geometry pairs), and the same with
   ``HasCollisions()``.

Every figure is the best of ``repeats`` runs (the VM's timings vary between runs). Run:
``python benchmarks/bench_collision.py``.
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
from pydrake.math import RigidTransform  # noqa: E402

from bimanual.core import kinematics as K  # noqa: E402
from bimanual.core.collision import WorkcellCollisionModel  # noqa: E402
from bimanual.core.panda import Q_MAX, Q_MIN  # noqa: E402
from bimanual.hold import DefaultHoldGrasps  # noqa: E402
from bimanual.scenario import load_scenario  # noqa: E402
from bimanual.station import MakeBimanualStation  # noqa: E402

HELD = ("left", "right")


def hold_configuration(model, scenario, X_WB: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Joint positions of both arms holding the board at X_WB with the default grasps."""
    grasps = DefaultHoldGrasps(scenario)
    q = []
    for arm, name in zip(("left", "right"), scenario.arms, strict=True):
        X_BaseTcp = np.linalg.inv(model.X_WBase[arm]) @ X_WB @ grasps[name].X_BG
        qa, ok = K.best_ik(X_BaseTcp)
        if not ok:
            raise RuntimeError(f"{arm}: the default grasp is out of reach")
        q.append(qa)
    return q[0], q[1]


def bench_batches(model, X_WB, sizes, repeats, rng) -> list[dict]:
    out = []
    for n in sizes:
        qL = rng.uniform(Q_MIN, Q_MAX, (n, 7))
        qR = rng.uniform(Q_MIN, Q_MAX, (n, 7))
        number = max(1, 200 // n)
        t_min = best_time(lambda a=qL, b=qR: model.min_distances(a, b, X_WB, HELD), repeats, number)
        t_col = best_time(lambda a=qL, b=qR: model.in_collision(a, b, X_WB, HELD), repeats, number)
        collide = float(np.mean(model.in_collision(qL, qR, X_WB, HELD)))
        out.append(
            {
                "n": n,
                "min_distances_s": t_min,
                "min_distances_us_per_config": t_min / n * 1e6,
                "in_collision_s": t_col,
                "in_collision_us_per_config": t_col / n * 1e6,
                "colliding_fraction": collide,
            }
        )
    return out


def bench_constraints(model, scenario, X_WB, repeats, rng, n_random: int = 100) -> dict:
    cases = {}
    qL, qR = hold_configuration(model, scenario, X_WB)
    X_low = X_WB.copy()
    X_low[2, 3] = 0.12 + 0.06 + 0.5 * model.board_size[2]  # 6 cm above the obstacle
    qL_low, qR_low = hold_configuration(model, scenario, X_low)
    for name, args in (
        ("hold, board at the scenario pose", (qL, qR, X_WB)),
        ("hold, board 6 cm above the obstacle", (qL_low, qR_low, X_low)),
    ):
        d, _ = model.distance_constraints(*args, HELD)
        t = best_time(lambda a=args: model.distance_constraints(*a, HELD), repeats, 200)
        cases[name] = {"us": t * 1e6, "rows": len(d)}
        for compiled in (True, False):
            tracker = model.distance_constraint_tracker(12, compiled=compiled)
            tracker(*args, HELD)  # the refresh
            t = best_time(lambda a=args, f=tracker: f(*a, HELD), repeats, 200)
            kind = "compiled" if tracker.compiled else "numpy"
            cases[f"{name}: tracker, {kind}"] = {"us": t * 1e6, "rows": 12}
    qs = rng.uniform(Q_MIN, Q_MAX, (n_random, 2, 7))
    rows = [len(model.distance_constraints(q[0], q[1], X_WB, HELD)[0]) for q in qs]

    def loop():
        for q in qs:
            model.distance_constraints(q[0], q[1], X_WB, HELD)

    t = best_time(loop, repeats) / n_random
    cases[f"mean over {n_random} random configurations"] = {"us": t * 1e6, "rows": np.mean(rows)}
    return cases


def bench_drake(scenario, X_WB, n, repeats, rng) -> dict:
    station = MakeBimanualStation(scenario)
    scene_graph = station.scene_graph()
    context = station.CreateDefaultContext()
    sg_context = scene_graph.GetMyContextFromRoot(context)
    qL = rng.uniform(Q_MIN, Q_MAX, (n, 7))
    qR = rng.uniform(Q_MIN, Q_MAX, (n, 7))
    X = RigidTransform(X_WB)
    left, right = scenario.arms

    def run(has_collisions: bool):
        for a, b in zip(qL, qR, strict=True):
            station.SetArmPositions(context, left, a)
            station.SetArmPositions(context, right, b)
            station.SetBoardPose(context, X)
            query = scene_graph.get_query_output_port().Eval(sg_context)
            if has_collisions:
                query.HasCollisions()
            else:
                query.ComputeSignedDistancePairwiseClosestPoints()

    pairs = len(scene_graph.model_inspector().GetCollisionCandidates())
    t_sd = best_time(lambda: run(False), repeats) / n
    t_hc = best_time(lambda: run(True), repeats) / n
    return {
        "n": n,
        "pairs": pairs,
        "signed_distance_us": t_sd * 1e6,
        "has_collisions_us": t_hc * 1e6,
    }


def main(repeats: int = 5, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    scenario = load_scenario()
    model = WorkcellCollisionModel.from_scenario(scenario)
    X_WB = scenario.board.initial_pose().GetAsMatrix4()
    info = machine_info("numba")
    batches = bench_batches(model, X_WB, (1, 100, 10_000), repeats, rng)
    constraints = bench_constraints(model, scenario, X_WB, repeats, rng)
    drake = bench_drake(scenario, X_WB, 100, max(1, repeats // 2), rng)

    print(info)
    print(f"best of {repeats} runs; board at the scenario pose, held by both arms")
    print(f"{'case':<58} {'total':>11} {'per config':>12}")
    for b in batches:
        n = b["n"]
        for key, label in (("min_distances", "min_distances"), ("in_collision", "in_collision")):
            total = b[f"{key}_s"]
            print(
                f"{label + f', batch of {n:,}':<58} {total * 1e3:>8.3f} ms "
                f"{b[f'{key}_us_per_config']:>9.2f} us"
            )
    for name, c in constraints.items():
        label = name if ": tracker" in name else "distance_constraints, " + name
        print(f"{label:<58} {'':>11} {c['us']:>9.1f} us  ({c['rows']:.0f} rows)")
    print(
        f"{'Drake ComputeSignedDistancePairwiseClosestPoints':<58} {'':>11} "
        f"{drake['signed_distance_us']:>9.1f} us  ({drake['pairs']} pairs, set positions + query)"
    )
    print(f"{'Drake HasCollisions':<58} {'':>11} {drake['has_collisions_us']:>9.1f} us")
    big = batches[-1]
    print(
        f"min_distances batch of {big['n']:,}: "
        f"{drake['signed_distance_us'] / big['min_distances_us_per_config']:.0f}x faster per "
        f"configuration than Drake's signed-distance query; in_collision "
        f"{drake['has_collisions_us'] / big['in_collision_us_per_config']:.1f}x faster than "
        "HasCollisions"
    )
    return {
        "machine": info,
        "repeats": repeats,
        "batches": batches,
        "distance_constraints": constraints,
        "drake": drake,
    }


if __name__ == "__main__":
    main()
