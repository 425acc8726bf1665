"""Wall-clock costs of two checks the tests run only for their results: the plan checker
on a long plan, and the intermediate search on problems that have no solution.

- ``validate_plan`` of a 40-segment plan (20 two-arm carries and 20 drillings, the default
  hold; built with :func:`bimanual.simulate.hold_plan`), the collision model prebuilt and
  with the scenario loaded from the plan. Target: well under 1 s.
- ``find_intermediate`` where it must give up (a 60 kg board no one-arm hold resists; a
  board 3 m away, no seed in reach). Target: under 2 s each.

Run: ``python benchmarks/bench_checks.py``. Best of 3 after one warm-up call.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import sys
from pathlib import Path

import numpy as np

if importlib.util.find_spec("bimanual") is None:  # run from a source checkout
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import best_time, machine_info  # noqa: E402

from bimanual.core import intersections as I  # noqa: E402
from bimanual.core import kinematics as K  # noqa: E402
from bimanual.core.collision import WorkcellCollisionModel  # noqa: E402
from bimanual.core.grasps import edge_grasp  # noqa: E402
from bimanual.core.tasks import BoardSpec, Operation, Task  # noqa: E402
from bimanual.core.validate import validate_plan  # noqa: E402
from bimanual.scenario import load_scenario  # noqa: E402
from bimanual.simulate import hold_plan  # noqa: E402

ARMS = ("left", "right")


def forty_segment_plan(scenario):
    """20 carries of the default two-arm hold, each followed by one drilling."""
    ops = tuple(
        Operation(f"drill{i}", "drill", [0.1 * np.cos(i), 0.08 * np.sin(i), 0.01],
                  [0.0, 0.0, -10.0], [0.0, 0.0, -0.5], 4.0)
        for i in range(20)
    )  # fmt: skip
    X0 = scenario.board.initial_pose().GetAsMatrix4()
    segments, first = [], None
    for i, op in enumerate(ops):
        X = X0.copy()
        X[:3, 3] += [0.03 * np.sin(i), 0.03 * np.cos(i), 0.02 * (i % 3)]
        part = hold_plan(scenario, Task(BoardSpec(), None, (op,)), carry_to=X, carry_s=1.0)
        first = first or part
        segments += part.segments
    return dataclasses.replace(first, task=Task(BoardSpec(), None, ops), segments=segments)


def main(repeats: int = 3) -> dict:
    scenario = load_scenario()
    print(machine_info("numba"))
    plan = forty_segment_plan(scenario)
    model = WorkcellCollisionModel.from_scenario(scenario)
    report = validate_plan(plan, scenario, collision_model=model)  # warm-up
    assert report.ok and report.checked["segments"] == 40, report.problems
    t_model = best_time(lambda: validate_plan(plan, scenario, collision_model=model), repeats)
    t_load = best_time(lambda: validate_plan(plan), repeats)
    print(f"validate_plan, 40 segments: {t_model:.3f} s ({t_load:.3f} s loading the scenario)")

    ctx = I.HoldContext.from_scenario(scenario)
    size = (0.60, 0.40, 0.02)
    G_L, G_R, G_R2 = (edge_grasp(size, "+x", 0.0, "a"), edge_grasp(size, "+y", -0.12, "a"),
                      edge_grasp(size, "+y", -0.08, "b"))  # fmt: skip
    X0 = scenario.board.initial_pose().GetAsMatrix4()
    q = {}
    for arm, g in zip(ARMS, (G_L, G_R), strict=True):
        q[arm], ok = K.best_ik(np.linalg.inv(ctx.X_WBase[arm]) @ X0 @ g.X_BG, ctx.q7_samples)
        assert ok
    far = X0.copy()
    far[0, 3] += 3.0
    cases = {
        "heavy (60 kg)": (ctx.with_board(BoardSpec(size, 60.0)), X0),
        "unreachable (3 m away)": (ctx, far),
    }
    out = {"validate_40_segments_s": t_model, "validate_40_segments_loading_s": t_load}
    for name, (c, X) in cases.items():
        assert I.find_intermediate(c, X, "left", G_L, G_R, G_R2, q, rng=0) is None  # warm-up
        t = best_time(lambda c=c, X=X: I.find_intermediate(c, X, "left", G_L, G_R, G_R2, q,
                                                           rng=0), repeats)  # fmt: skip
        print(f"find_intermediate, {name}: None in {t:.3f} s")
        out[f"find_intermediate_{name.split()[0]}_s"] = t
    return out


if __name__ == "__main__":
    main()
