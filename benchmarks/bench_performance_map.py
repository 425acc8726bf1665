"""Build speed and memory of the motion performance map, against the naive route.

1. ``build_map`` of the default map (0.1 m grid, 26 directions x 8 rotations, 32 q7
   samples; 5,776 positions, 1.2 M voxels) with both cores (``workers=2``) and, for the
   parallel speed-up, with one; the best of ``repeats`` builds each (this VM's timings
   vary with other load, so the 1-minute load average before the run is printed). Peak
   memory is the largest sum of the resident set sizes of this process and its worker
   processes, sampled every 20 ms (psutil); the ``getrusage`` peaks of this process and
   of its largest child are printed too. Target: at most 60 s and 2 GiB with both cores.
2. The naive route: Drake's ``InverseKinematics`` per (voxel, q7 sample), q7 fixed by a
   bounding-box constraint (the fingers too), the TCP pose by a position constraint
   (+-0.1 mm) and an orientation constraint (1 mrad), solved from ``Q_READY`` (with the
   sampled q7), on a seeded sample of (voxel, q7) pairs of the ones the build solves.
   Its mean ``Solve`` time (without building the program, so a lower bound of the naive
   cost) times the number of pairs the build solves is the extrapolated single-core cost
   of the naive map; it finds at most one solution per solve, from one initial guess,
   where the analytical IK gives all four branches.

Run: ``python benchmarks/bench_performance_map.py``.
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import os
import resource
import sys
import threading
import time
from pathlib import Path

import numpy as np

if importlib.util.find_spec("bimanual") is None:  # run from a source checkout
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import machine_info  # noqa: E402

from bimanual.core import kinematics as K  # noqa: E402
from bimanual.core import panda  # noqa: E402
from bimanual.core import performance_map as PM  # noqa: E402

TIME_TARGET_S = 60.0
MEMORY_TARGET_BYTES = 2 * 1024**3


class PeakRss:
    """Samples the summed RSS of this process and its descendants in a thread [bytes]."""

    def __init__(self, period: float = 0.02):
        import psutil

        self._proc = psutil.Process()
        self._period = period
        self._stop = threading.Event()
        self.peak = 0
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _sample(self) -> int:
        import psutil

        total = self._proc.memory_info().rss
        for child in self._proc.children(recursive=True):
            try:
                total += child.memory_info().rss
            except psutil.Error:
                pass
        return total

    def _run(self) -> None:
        while not self._stop.is_set():
            self.peak = max(self.peak, self._sample())
            time.sleep(self._period)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, self._sample())


def bench_build(params: PM.MapParams, workers: int, repeats: int) -> dict:
    """Best time of ``repeats`` builds; the peak memory over all of them."""
    best, peak = np.inf, 0
    for _ in range(repeats):
        with PeakRss() as rss:
            t0 = time.perf_counter()
            pmap = PM.build_map(params, workers=workers)
            best = min(best, time.perf_counter() - t0)
        peak = max(peak, rss.peak)
    s = pmap.summary()
    return {
        "workers": workers,
        "repeats": repeats,
        "time_s": best,
        "peak_rss_bytes": peak,
        "voxels": s["voxels"],
        "reachable_voxels": s["reachable_voxels"],
        "map": pmap,
    }


def solved_pairs(params: PM.MapParams) -> tuple[np.ndarray, int]:
    """The (position, direction) pairs the build solves (those passing the reach tests)
    and the number of (voxel, q7) IK problems they make."""
    setup = PM._setup(params)
    index = np.flatnonzero(PM.candidate_positions(setup.positions))
    p7 = setup.positions[index, None, :] - panda.D_FLANGE_TCP * setup.directions[None]
    r7 = np.linalg.norm(p7 - PM.SHOULDER, axis=-1)
    keep = (r7 >= PM.REACH_MIN - PM._A7) & (r7 <= PM.REACH_MAX + PM._A7)
    pi, di = np.nonzero(keep)
    pairs = np.stack((index[pi], di), axis=1)
    return pairs, len(pairs) * params.num_rotations * params.num_q7


def bench_drake_ik(pmap: PM.PerformanceMap, n: int, seed: int) -> dict:
    from pydrake.math import RigidTransform, RotationMatrix
    from pydrake.multibody.inverse_kinematics import InverseKinematics
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.solvers import Solve

    from bimanual.models import PANDA_URDF_URL, ConfigureParser

    plant = MultibodyPlant(time_step=0.0)
    ConfigureParser(Parser(plant)).AddModelsFromUrl(PANDA_URDF_URL)
    base = plant.GetFrameByName("panda_link0")
    tcp = plant.GetFrameByName("panda_hand_tcp")
    plant.WeldFrames(plant.world_frame(), base)
    plant.Finalize()
    arm = [plant.GetJointByName(name).position_start() for name in panda.JOINT_NAMES]
    fingers = [plant.GetJointByName(name).position_start() for name in panda.FINGER_JOINT_NAMES]

    rng = np.random.default_rng(seed)
    pairs, _ = solved_pairs(pmap.params)
    pick = pairs[rng.choice(len(pairs), n, replace=False)]
    rot = rng.integers(0, pmap.params.num_rotations, n)
    q7 = pmap.q7_samples[rng.integers(0, len(pmap.q7_samples), n)]

    setup_times, times, success, analytic, agree_pose = [], [], 0, 0, 0
    for (p, d), r, q7_i in zip(pick, rot, q7, strict=True):
        X = pmap.pose(p, d, r)
        t0 = time.perf_counter()
        ik = InverseKinematics(plant)
        q = ik.q()
        ik.AddPositionConstraint(tcp, np.zeros(3), base, X[:3, 3] - 1e-4, X[:3, 3] + 1e-4)
        ik.AddOrientationConstraint(base, RotationMatrix(X[:3, :3]), tcp, RotationMatrix(), 1e-3)
        prog = ik.prog()
        prog.AddBoundingBoxConstraint(q7_i, q7_i, q[arm[6]])
        for i in fingers:
            prog.AddBoundingBoxConstraint(0.0, 0.0, q[i])
        q0 = np.zeros(plant.num_positions())
        q0[arm] = panda.Q_READY
        q0[arm[6]] = q7_i
        t1 = time.perf_counter()
        result = Solve(prog, q0)
        times.append(time.perf_counter() - t1)
        setup_times.append(t1 - t0)
        ok = result.is_success()
        success += ok
        feasible = bool(np.any(~np.isnan(K.inverse_kinematics(X, q7_i)[:, 0])))
        analytic += feasible
        if ok:
            q_sol = result.GetSolution(q)[arm]
            err = RigidTransform(K.forward_kinematics(q_sol)).inverse() @ RigidTransform(X)
            agree_pose += np.linalg.norm(err.translation()) < 1e-3
    times = np.array(times)
    return {
        "samples": n,
        "median_s": float(np.median(times)),
        "mean_s": float(times.mean()),
        "setup_mean_s": float(np.mean(setup_times)),
        "drake_success": int(success),
        "analytic_feasible": int(analytic),
        "drake_solutions_on_target": int(agree_pose),
    }


def main(n_drake: int = 40, serial: bool = True, repeats: int = 2, seed: int = 0) -> dict:
    """Runs the benchmarks, prints a table and returns the figures."""
    info = machine_info()
    load = os.getloadavg()[0]
    params = PM.MapParams()
    parallel = bench_build(params, workers=2, repeats=repeats)
    pmap = parallel.pop("map")
    one = bench_build(params, workers=1, repeats=repeats) if serial else None
    if one is not None:
        one.pop("map")
    drake = bench_drake_ik(pmap, n_drake, seed)
    pairs, problems = solved_pairs(params)
    naive_s = drake["mean_s"] * problems

    ru_self = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    ru_child = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024
    gib = 1024**3
    rows = [
        (
            "build_map, default map, workers=2",
            f"{parallel['time_s']:.1f} s",
            f"{parallel['peak_rss_bytes'] / gib:.2f} GiB",
        )
    ]
    if one is not None:
        rows.append(
            (
                "build_map, default map, workers=1",
                f"{one['time_s']:.1f} s",
                f"{one['peak_rss_bytes'] / gib:.2f} GiB",
            )
        )
    rows += [
        (
            f"Drake InverseKinematics, {drake['samples']} (voxel, q7) solves",
            f"{drake['mean_s'] * 1e3:.2f} ms/solve (median {drake['median_s'] * 1e3:.2f})",
            "",
        ),
        (
            "  + building each InverseKinematics program (not extrapolated)",
            f"{drake['setup_mean_s'] * 1e3:.2f} ms/problem",
            "",
        ),
        (f"naive map, extrapolated to {problems:,} solves, 1 core", f"{naive_s:.0f} s", ""),
    ]
    print(info)
    print(f"best of {repeats} builds; 1-minute load average before the run: {load:.2f}")
    print(
        f"default map: {parallel['voxels']:,} voxels, {parallel['reachable_voxels']:,} "
        f"reachable; the build solves {problems:,} (voxel, q7) IK problems "
        f"({len(pairs):,} position-direction pairs pass the reach tests)"
    )
    print(f"{'case':<58} {'time':>34} {'peak RSS':>10}")
    for name, t, m in rows:
        print(f"{name:<58} {t:>34} {m:>10}")
    print(
        f"getrusage peaks: this process {ru_self / gib:.2f} GiB, largest child "
        f"{ru_child / gib:.2f} GiB"
    )
    ok_time = parallel["time_s"] <= TIME_TARGET_S
    ok_mem = parallel["peak_rss_bytes"] <= MEMORY_TARGET_BYTES
    print(
        f"targets (2 workers): time <= {TIME_TARGET_S:.0f} s {'met' if ok_time else 'MISSED'}, "
        f"memory <= 2 GiB {'met' if ok_mem else 'MISSED'}"
    )
    if one is not None:
        print(f"parallel speed-up, 2 workers over 1: {one['time_s'] / parallel['time_s']:.2f}x")
    print(
        f"naive route / ours: {naive_s / parallel['time_s']:.0f}x (against 2 workers)"
        + (f", {naive_s / one['time_s']:.0f}x core for core" if one is not None else "")
    )
    print(
        f"Drake IK: {drake['drake_success']} of {drake['samples']} solved "
        f"({drake['drake_solutions_on_target']} verified by FK), the analytical IK finds "
        f"{drake['analytic_feasible']} of them feasible"
    )
    return {
        "machine": info,
        "load_average": load,
        "build_parallel": parallel,
        "build_serial": one,
        "drake_ik": drake,
        "solves_in_map": problems,
        "naive_extrapolated_s": naive_s,
        "ratio_naive_over_parallel": naive_s / parallel["time_s"],
        "getrusage_self_bytes": ru_self,
        "getrusage_children_bytes": ru_child,
        "targets_met": ok_time and ok_mem,
    }


if __name__ == "__main__":
    main()
