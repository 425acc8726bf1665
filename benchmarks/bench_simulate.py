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
   controllers' integral state instead of explicit Euler at the plant step.

Run: ``python benchmarks/bench_simulate.py [--plan plan.json] [--repeats N]``.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path

import numpy as np

if importlib.util.find_spec("bimanual") is None:  # run from a source checkout
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import machine_info  # noqa: E402
from pydrake.systems.framework import LeafSystem  # noqa: E402

from bimanual.core.plan import Plan  # noqa: E402
from bimanual.core.tasks import BoardSpec, Operation, Task  # noqa: E402
from bimanual.hold import SimulateHold  # noqa: E402
from bimanual.scenario import load_scenario  # noqa: E402
from bimanual.simulate import SimulatePlan, SimulationOptions, hold_plan  # noqa: E402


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


def main(plan_path: str | None = None, repeats: int = 3) -> dict:
    scenario = load_scenario()
    plan = Plan.load(plan_path) if plan_path else default_plan(scenario)
    print(machine_info())
    full, metrics = _rate(plan, scenario, repeats)
    sim_s = metrics["sim_time_s"]
    print(
        f"plan: {plan_path or 'hand-built hold, carry + drilling'}, {len(plan.segments)} "
        f"segments, {sim_s:.1f} s simulated (success {metrics['success']})"
    )
    still, _ = _rate(plan, scenario, repeats, make_controller=lambda model, options: _HoldStill())
    station = max(SimulateHold(scenario, duration_s=sim_s).realtime_rate for _ in range(repeats))
    slow_options = SimulationOptions(plant_time_step_s=None)
    slow, slow_metrics = _rate(plan, scenario, repeats, options=slow_options)
    rk3, rk3_metrics = _rate(plan, scenario, repeats,
                             options=SimulationOptions(integrator="default"))  # fmt: skip
    same = all(rk3_metrics[k] == metrics[k] for k in metrics
               if k not in ("wall_time_s", "realtime_rate"))  # fmt: skip
    rows = [
        ("full simulation (2 ms step, QP 100 Hz)", full),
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
    return {"full": full, "without_qp": still, "station": station, "full_1ms": slow,
            "full_rk3": rk3}  # fmt: skip


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plan", default=None, help="plan JSON (default: the hand-built plan)")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    main(args.plan, args.repeats)
