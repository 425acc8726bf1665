"""Speed of bimanual.core.kinematics against Drake and frankik.

1. Batched FK + Jacobian (``pose_and_jacobian``) over 10,000 configurations against a
   Python loop over Drake's ``SetPositions`` + ``CalcRelativeTransform`` +
   ``CalcJacobianSpatialVelocity`` (timed on 2,000 configurations; costs are compared per
   configuration).
2. Analytical IK for 10,000 poses x 32 q7 samples (``inverse_kinematics``) against a
   per-pose, per-q7 loop over ``frankik.ik_full`` (timed on a subset; compared per
   (pose, q7) call). Each call returns all four branches.
3. For reference, ``best_ik`` on the same 10,000 poses (IK plus scoring of every branch).

Every figure is the best of ``repeats`` runs. Run: ``python benchmarks/bench_kinematics.py``.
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
from pydrake.multibody.parsing import Parser  # noqa: E402
from pydrake.multibody.plant import MultibodyPlant  # noqa: E402
from pydrake.multibody.tree import JacobianWrtVariable  # noqa: E402

from bimanual.core import kinematics as K  # noqa: E402
from bimanual.core.panda import JOINT_NAMES, Q_MAX, Q_MIN  # noqa: E402
from bimanual.models import PANDA_URDF_URL, ConfigureParser  # noqa: E402


def _drake_panda():
    plant = MultibodyPlant(time_step=0.0)
    ConfigureParser(Parser(plant)).AddModelsFromUrl(PANDA_URDF_URL)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("panda_link0"))
    plant.Finalize()
    q_index = [plant.GetJointByName(name).position_start() for name in JOINT_NAMES]
    return plant, q_index


def bench_fk_jacobian(n: int, n_drake: int, repeats: int, rng: np.random.Generator) -> dict:
    qs = rng.uniform(Q_MIN, Q_MAX, (n, 7))
    ours = best_time(lambda: K.pose_and_jacobian(qs), repeats)

    plant, q_index = _drake_panda()
    context = plant.CreateDefaultContext()
    base = plant.GetFrameByName("panda_link0")
    tcp = plant.GetFrameByName("panda_hand_tcp")
    x = np.tile(plant.GetPositions(context), (n_drake, 1))
    x[:, q_index] = qs[:n_drake]
    origin = np.zeros(3)

    def drake_loop():
        for xi in x:
            plant.SetPositions(context, xi)
            plant.CalcRelativeTransform(context, base, tcp)
            plant.CalcJacobianSpatialVelocity(
                context, JacobianWrtVariable.kV, tcp, origin, base, base
            )

    drake = best_time(drake_loop, repeats)
    return {
        "n_ours": n,
        "n_drake": n_drake,
        "ours_s": ours,
        "drake_s": drake,
        "ours_us_per_config": ours / n * 1e6,
        "drake_us_per_config": drake / n_drake * 1e6,
        "speedup": (drake / n_drake) / (ours / n),
    }


def bench_ik(n: int, n_q7: int, n_frankik: int, repeats: int, rng: np.random.Generator) -> dict:
    qs = rng.uniform(Q_MIN, Q_MAX, (n, 7))
    X_tcp = K.forward_kinematics(qs)
    q7 = K.sample_q7(n_q7)
    sol = K.inverse_kinematics(X_tcp[:, None], q7)
    ours = best_time(lambda: K.inverse_kinematics(X_tcp[:, None], q7), repeats)
    best = best_time(lambda: K.best_ik(X_tcp, q7), repeats)

    result = {
        "n_poses": n,
        "n_q7": n_q7,
        "ours_s": ours,
        "ours_us_per_call": ours / (n * n_q7) * 1e6,
        "solved_fraction": float(np.mean(np.any(~np.isnan(sol[..., 0]), axis=-1))),
        "best_ik_s": best,
        "best_ik_us_per_pose": best / n * 1e6,
    }
    try:
        import frankik
    except ImportError:
        return result
    # frankik.ik_full takes the flange (panda_link8) pose.
    X_flange = K.forward_kinematics(qs[:n_frankik], frame="flange")
    q7_list = [float(v) for v in q7]
    ik_full = frankik.ik_full

    def frankik_loop():
        for Xi in X_flange:
            for v in q7_list:
                ik_full(Xi, None, v)

    theirs = best_time(frankik_loop, repeats)
    per_call = theirs / (n_frankik * n_q7) * 1e6
    result.update(
        {
            "n_poses_frankik": n_frankik,
            "frankik_s": theirs,
            "frankik_us_per_call": per_call,
            "speedup": per_call / result["ours_us_per_call"],
        }
    )
    return result


def main(
    n_fk: int = 10_000,
    n_drake: int = 2_000,
    n_ik: int = 10_000,
    n_q7: int = 32,
    n_frankik: int = 1_000,
    repeats: int = 3,
    seed: int = 0,
) -> dict:
    """Runs the benchmarks, prints a table and returns the figures."""
    rng = np.random.default_rng(seed)
    info = machine_info("frankik")
    fk = bench_fk_jacobian(n_fk, n_drake, repeats, rng)
    ik = bench_ik(n_ik, n_q7, n_frankik, repeats, rng)

    rows = [
        (
            f"FK + Jacobian, numpy batch of {fk['n_ours']}",
            fk["ours_s"],
            fk["ours_us_per_config"],
            "per config",
        ),
        (
            f"FK + Jacobian, Drake loop over {fk['n_drake']}",
            fk["drake_s"],
            fk["drake_us_per_config"],
            "per config",
        ),
        (
            f"IK, numpy batch of {ik['n_poses']} x {ik['n_q7']} q7",
            ik["ours_s"],
            ik["ours_us_per_call"],
            "per (pose, q7)",
        ),
    ]
    if "frankik_s" in ik:
        rows.append(
            (
                f"IK, frankik.ik_full loop over {ik['n_poses_frankik']} x {ik['n_q7']} q7",
                ik["frankik_s"],
                ik["frankik_us_per_call"],
                "per (pose, q7)",
            )
        )
    rows.append(
        (
            f"best_ik, numpy batch of {ik['n_poses']} x {ik['n_q7']} q7",
            ik["best_ik_s"],
            ik["best_ik_us_per_pose"],
            "per pose",
        )
    )
    print(info)
    print(f"best of {repeats} runs")
    print(f"{'case':<52} {'total [s]':>10} {'cost [us]':>10}  unit")
    for name, total, cost, unit in rows:
        print(f"{name:<52} {total:>10.4f} {cost:>10.3f}  {unit}")
    print(f"FK + Jacobian speed-up over the Drake loop: {fk['speedup']:.1f}x per config")
    if "speedup" in ik:
        print(f"IK speed-up over the frankik loop: {ik['speedup']:.2f}x per (pose, q7) call")
    return {"machine": info, "repeats": repeats, "fk_jacobian": fk, "ik": ik}


if __name__ == "__main__":
    main()
