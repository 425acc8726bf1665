"""Real-time rate of a plan's simulation (bimanual.simulate.SimulatePlan).

The plan: ``--plan plan.json``, or by default the hand-built two-arm hold
(:func:`bimanual.simulate.hold_plan`): a 2 s two-arm carry (0.05 m up, 0.03 m sideways)
and one 4 s drilling (7.3 s simulated). Reported, each the best of ``repeats`` runs
(simulated seconds per wall-clock second of the simulation loop, building excluded):

1. the full simulation as ``bimanual simulate`` runs it (QP controller at 100 Hz, hold
   feed-forward, force sequencer, logger at 100 Hz; the plant at
   ``SimulationOptions.plant_time_step_s``, 2 ms);
2. the same Diagram with the controller replaced by one that holds the initial joint
   positions (no QP): the cost of everything but the QP;
3. the station alone holding the board for as long (:func:`bimanual.hold.SimulateHold`,
   the scenario's 1 ms step), the physics' own rate;
4. (1) with the plant at the scenario's 1 ms step;
5. (1) with the Simulator's default integrator (error-controlled RK3) for the
   controllers' integral state instead of explicit Euler at the plant step;
6. the bare plant: the plan's station alone at the plan's plant step (2 ms), holding the
   plan's initial configuration (its welds on, constant position commands and hold
   feed-forward, no Python System in the loop) for as long as (1) simulates
   (:func:`bare_plant_rate`). (1) / (6) is the Diagram's overhead over the plant (the
   issue's target: at most 1.3x), whatever the host;
7. with ``--baseline REF``: (1) with the ``bimanual`` package of git ``REF``
   (``_common.load_baseline``), in the same process, interleaved with (1) round by
   round: the speed-up of the working tree over REF, and whether the metrics agree.

(1), (6) and (7) run in rounds, one of each per round, so that a busy machine slows them
alike, after a warm-up run of each version on the hand-built plan; the others follow.
``--quick`` runs only (1), (6) and (7).

Run: ``python benchmarks/bench_simulate.py [--plan plan.json] [--repeats N]
[--baseline REF] [--quick]``.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
import time
from pathlib import Path

import numpy as np

if importlib.util.find_spec("bimanual") is None:  # run from a source checkout
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import load_baseline, machine_info  # noqa: E402
from pydrake.math import RigidTransform  # noqa: E402
from pydrake.systems.analysis import Simulator  # noqa: E402
from pydrake.systems.framework import (
    DiagramBuilder,  # noqa: E402
    LeafSystem,  # noqa: E402
)
from pydrake.systems.primitives import ConstantVectorSource  # noqa: E402

from bimanual.core.plan import Plan  # noqa: E402
from bimanual.core.tasks import BoardSpec, Operation, Task  # noqa: E402
from bimanual.hold import HoldFeedforwardTorques, SimulateHold  # noqa: E402
from bimanual.scenario import load_scenario  # noqa: E402
from bimanual.simulate import (  # noqa: E402
    PlanGrasps,
    ScenarioForPlan,
    SimulatePlan,
    SimulationOptions,
    hold_plan,
)
from bimanual.station import ConfigureStationSimulator, MakeBimanualStation  # noqa: E402

# The figures compared between two versions (the success checks').
KEY_METRICS = (
    "max_board_deviation_m",
    "max_board_rotation_rad",
    "max_grasp_load_utilisation",
    "max_torque_utilisation",
    "max_carry_tracking_error_m",
    "max_reach_off_path_s",
    "qp_failed_ticks",
    "success",
)


def default_plan(scenario) -> Plan:
    drill = Operation("drill0", "drill", [0.1, 0.05, 0.01], [0.0, 0.0, -18.0], [0, 0, -1.0], 4.0)
    task = Task(BoardSpec(), None, (drill,))
    X_WB1 = scenario.board.initial_pose().GetAsMatrix4().copy()
    X_WB1[:3, 3] += [0.0, 0.03, 0.05]
    return hold_plan(scenario, task, carry_to=X_WB1, carry_s=2.0)


class _HoldStill(LeafSystem):
    """The controller's ports, commanding the initial joint positions (no QP)."""

    def __init__(self):
        super().__init__()
        for arm in ("left", "right"):
            for name, size in (
                ("state", 14),
                ("pose_desired", 7),
                ("twist_desired", 6),
                ("tube", 2),
            ):
                self.DeclareVectorInputPort(f"{arm}.{name}", size)
        self.DeclareVectorInputPort("grasp_state", 2)
        self.DeclareVectorInputPort("board_state", 13)
        self._q = self.DeclareDiscreteState(14)
        for i, arm in enumerate(("left", "right")):
            self.DeclareVectorOutputPort(
                f"{arm}.position_commanded",
                7,
                lambda c, o, i=i: o.SetFromVector(
                    c.get_discrete_state(self._q).value()[7 * i : 7 * i + 7]
                ),
                prerequisites_of_calc={self.xd_ticket()},
            )
            self.DeclareVectorOutputPort(
                f"{arm}.velocity_commanded",
                7,
                lambda c, o: o.SetFromVector(np.zeros(7)),
                prerequisites_of_calc={self.nothing_ticket()},
            )

    def SetInitialPositions(self, context, q_left, q_right):
        context.get_mutable_discrete_state(self._q).SetFromVector(np.r_[q_left, q_right])


def _rate(plan, scenario, repeats: int, **kw) -> tuple[float, dict]:
    best, metrics = 0.0, {}
    for _ in range(repeats):
        r = SimulatePlan(plan, scenario, progress=False, **kw)
        if r.realtime_rate > best:
            best, metrics = r.realtime_rate, r.metrics
    return best, metrics


def bare_plant_rate(plan, duration_s: float, options: SimulationOptions | None = None) -> float:
    """Real-time rate of the plan's station alone (module docstring, (6)): the plan's
    scenario and board at ``options.plant_time_step_s``, its initial joint positions
    commanded by constant sources, the initial grasps' welds on with the feed-forward
    that carries the board's weight (:func:`bimanual.hold.HoldFeedforwardTorques`),
    explicit Euler at the plant step as in the full simulation."""
    options = options or SimulationOptions()
    scenario = ScenarioForPlan(plan, None, options.plant_time_step_s)
    arms = dict(zip(("left", "right"), scenario.arms, strict=True))
    grasps = PlanGrasps(plan)
    station_grasps = {arms[a]: g for a, g in grasps.items() if g}
    builder = DiagramBuilder()
    station = builder.AddSystem(MakeBimanualStation(scenario, grasps=station_grasps))
    held = {a: plan.initial.grasp[a] for a in arms if plan.initial.grasp[a] is not None}
    X_WB = RigidTransform(plan.initial.X_WB)
    held_grasps = {arms[a]: next(g for g in grasps[a] if g.id == held[a].id) for a in held}
    q0 = {arms[a]: np.asarray(plan.initial.q[a], dtype=float) for a in arms}
    tau = HoldFeedforwardTorques(station, X_WB, held_grasps, q0) if options.feedforward else {}
    for inst in arms.values():
        for name, value in (("position_commanded", q0[inst]),
                            ("feedforward_torque", tau.get(inst, np.zeros(7)))):  # fmt: skip
            source = builder.AddSystem(ConstantVectorSource(value))
            builder.Connect(source.get_output_port(), station.GetInputPort(f"{inst}.{name}"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    ConfigureStationSimulator(simulator, station)
    context = simulator.get_mutable_context()
    thickness = float(plan.task.board.size_m[2])
    for arm, inst in arms.items():
        station.SetArmPositions(context, inst, q0[inst], thickness if arm in held else 0.08)
    station.SetBoardPose(context, X_WB)
    station.SetActiveGrasps(
        context, {arms[a]: (held[a].id if a in held else None) for a in arms if grasps[a]}
    )
    start = time.perf_counter()
    simulator.Initialize()
    simulator.AdvanceTo(duration_s)
    return duration_s / (time.perf_counter() - start)


def _metrics_differ(a: dict, b: dict, rtol: float = 1e-6) -> list[str]:
    """The metrics (not timings) whose values differ by more than rtol (relative)."""
    out = []
    for k in a:
        if k in ("wall_time_s", "realtime_rate") or k not in b:
            continue
        x, y = a[k], b[k]
        if isinstance(x, int | float) and isinstance(y, int | float):
            if not (x == y or abs(x - y) <= rtol * max(abs(x), abs(y), 1e-12)):
                out.append(k)
        elif x != y:
            out.append(k)
    return out


def main(
    plan_path: str | None = None,
    repeats: int = 3,
    baseline: str | None = None,
    quick: bool = False,
) -> dict:
    scenario = load_scenario()
    plan = Plan.load(plan_path) if plan_path else default_plan(scenario)
    print(machine_info())
    old = None
    if baseline is not None:
        pkg, sha = load_baseline(baseline)
        old = (
            importlib.import_module(f"{pkg.__name__}.simulate").SimulatePlan,
            importlib.import_module(f"{pkg.__name__}.core.plan").Plan,
            sha,
        )
        old_plan = old[1].loads(plan.dumps())
    # Warm-up (numba loads or compiles the kernels of each version): the hand-built plan.
    warm = default_plan(scenario)
    SimulatePlan(warm, scenario, progress=False)
    if old is not None:
        old[0](old[1].loads(warm.dumps()), progress=False)
    full, metrics, bare, old_rate, old_metrics = 0.0, {}, 0.0, 0.0, {}
    for _ in range(repeats):  # rounds: one of each, so that the load hits them alike
        r = SimulatePlan(plan, scenario, progress=False)
        if r.realtime_rate > full:
            full, metrics = r.realtime_rate, r.metrics
        if old is not None:
            r_old = old[0](old_plan, progress=False)
            if r_old.realtime_rate > old_rate:
                old_rate, old_metrics = r_old.realtime_rate, r_old.metrics
        bare = max(bare, bare_plant_rate(plan, r.sim_time_s))
    sim_s = metrics["sim_time_s"]
    print(
        f"plan: {plan_path or 'hand-built hold, carry + drilling'}, {len(plan.segments)} "
        f"segments, {sim_s:.1f} s simulated (success {metrics['success']})"
    )
    best = f"x real time (best of {repeats})"
    print(f"  {'full simulation (2 ms step, QP 100 Hz)':<40}{full:6.2f}{best}")
    print(f"  {'bare plant (the station alone, 2 ms)':<40}{bare:6.2f}{best}")
    print(f"  overhead of the full Diagram over the bare plant: {bare / full:.2f}x")
    out = {"full": full, "bare_plant": bare, "overhead": bare / full}
    if old is not None:
        name = f"baseline {baseline} ({old[2][:10]})"
        print(f"  {name:<40}{old_rate:6.2f}{best}, interleaved")
        print(f"  speed-up over the baseline: {full / old_rate:.2f}x; overhead of the "
              f"baseline over the bare plant: {bare / old_rate:.2f}x")  # fmt: skip
        for k in KEY_METRICS:
            print(f"    {k:<32}{old_metrics.get(k)!s:>24}  ->  {metrics.get(k)!s}")
        differ = _metrics_differ(old_metrics, metrics)
        print(f"  metrics that differ from the baseline's by more than 1e-6: {differ or 'none'}")
        out.update(baseline=old_rate, speedup=full / old_rate, differ=differ)
    if quick:
        return out
    still, _ = _rate(plan, scenario, repeats, make_controller=lambda model, options: _HoldStill())
    station = max(SimulateHold(scenario, duration_s=sim_s).realtime_rate for _ in range(repeats))
    slow_options = SimulationOptions(plant_time_step_s=None)
    slow, slow_metrics = _rate(plan, scenario, repeats, options=slow_options)
    rk3, rk3_metrics = _rate(plan, scenario, repeats,
                             options=SimulationOptions(integrator="default"))  # fmt: skip
    same = all(rk3_metrics[k] == metrics[k] for k in metrics
               if k not in ("wall_time_s", "realtime_rate"))  # fmt: skip
    rows = [
        ("without the QP (arms held still)", still),
        ("station alone, two-arm hold (1 ms)", station),
        ("full simulation, 1 ms plant step", slow),
        ("full simulation, default integrator (RK3)", rk3),
    ]
    for name, rate in rows:
        print(f"  {name:<40}{rate:6.2f}x real time (best of {repeats})")
    print(
        f"  board deviation 2 ms / 1 ms step: {1e3 * metrics['max_board_deviation_m']:.3f} / "
        f"{1e3 * slow_metrics['max_board_deviation_m']:.3f} mm; grasp load utilisation "
        f"{metrics['max_grasp_load_utilisation']:.3f} / "
        f"{slow_metrics['max_grasp_load_utilisation']:.3f}"
    )
    print(f"  metrics with the default integrator the same as with Euler: {same}")
    out.update(without_qp=still, station=station, full_1ms=slow, full_rk3=rk3)
    return out


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plan", default=None, help="plan JSON (default: the hand-built plan)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--baseline", default=None, help="git ref to compare with (e.g. main)")
    parser.add_argument("--quick", action="store_true", help="only the full run, the bare "
                        "plant and the baseline")  # fmt: skip
    args = parser.parse_args()
    main(args.plan, args.repeats, args.baseline, args.quick)
