"""Speed of the redundancy resolution (bimanual.motion.redundancy) on carry-like paths.

200 random TCP paths of 40 samples (a straight shift of 5-30 cm and a turn of the hand
of up to 1.5 rad about a random axis, from random reachable poses near the Panda's ready
pose), for one arm each:

1. ``resolve_path`` with the defaults (20 q7 values x 4 branches x 2 hand flips per
   sample): the time per path (median, 90th percentile, worst), how many have a joint
   path;
2. the same without hand flips (half the nodes);
3. for comparison, the joints chosen per sample alone (``best_ik``, the most dexterous
   solution at each pose, as the planner's configurations did): how often consecutive
   samples are then within the same joint step (0.35 rad), i.e. how often the
   per-sample choice is a continuous path.

No library does this: Drake's and OMPL's planners take the goal's joints, or plan in
joint space without a TCP path to follow; the dynamic program over the self-motion
parameter is the method of Ferrentino and Chiacchio. Run:
``python benchmarks/bench_redundancy.py``.
"""

from __future__ import annotations

import importlib.util
import sys
import time
from pathlib import Path

import numpy as np

if importlib.util.find_spec("bimanual") is None:  # run from a source checkout
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import machine_info  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from bimanual.core import kinematics  # noqa: E402
from bimanual.core.panda import Q_READY  # noqa: E402
from bimanual.motion.redundancy import NoJointPath, RedundancyParams, resolve_path  # noqa: E402


def random_paths(n: int, samples: int, rng: np.random.Generator) -> list[np.ndarray]:
    out = []
    while len(out) < n:
        q0 = Q_READY + rng.uniform(-0.4, 0.4, 7)
        X0 = kinematics.forward_kinematics(q0)
        shift = rng.normal(size=3)
        shift *= rng.uniform(0.05, 0.30) / np.linalg.norm(shift)
        rotvec = rng.normal(size=3)
        rotvec *= rng.uniform(0.0, 1.5) / np.linalg.norm(rotvec)
        X = np.repeat(X0[None], samples, 0)
        for i, s in enumerate(np.linspace(0.0, 1.0, samples)):
            X[i, :3, 3] += s * shift
            X[i, :3, :3] = X0[:3, :3] @ Rotation.from_rotvec(s * rotvec).as_matrix()
        q, ok = kinematics.best_ik(X, kinematics.sample_q7(32), Q_READY)
        if ok.all():  # every pose reachable: the paths the planner would check
            out.append(X)
    return out


def run(paths, params) -> tuple[np.ndarray, int]:
    times, found = [], 0
    for X in paths:
        t0 = time.perf_counter()
        try:
            resolve_path(X, params)
            found += 1
        except NoJointPath:
            pass
        times.append(time.perf_counter() - t0)
    return np.array(times), found


def main() -> None:
    rng = np.random.default_rng(0)
    paths = random_paths(200, 40, rng)
    resolve_path(paths[0])  # compile the kernels (numba cache) before timing
    print(machine_info("numba"))
    print(f"{len(paths)} paths of 40 samples, one arm each")
    for label, params in (("defaults (hand flips)", RedundancyParams()),
                          ("without hand flips", RedundancyParams(hand_flip=False))):  # fmt: skip
        t, found = run(paths, params)
        print(f"resolve_path, {label}: median {1e3 * np.median(t):.1f} ms, "
              f"p90 {1e3 * np.percentile(t, 90):.1f} ms, worst {1e3 * t.max():.1f} ms; "
              f"joint path found for {found}/{len(paths)}")  # fmt: skip
    step = RedundancyParams().max_step_rad
    cont = 0
    t0 = time.perf_counter()
    for X in paths:
        q, _ = kinematics.best_ik(X, kinematics.sample_q7(32), Q_READY)
        cont += bool(np.abs(np.diff(q, axis=0)).max() <= step)
    t_best = (time.perf_counter() - t0) / len(paths)
    print(f"best_ik per sample: {1e3 * t_best:.1f} ms per path; continuous (steps <= "
          f"{step} rad) for {cont}/{len(paths)}")  # fmt: skip


if __name__ == "__main__":
    main()
