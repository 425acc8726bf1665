"""Real-time rate of the station: both arms holding the board (inverse dynamics control,
1 ms SAP step, weld grasps, feed-forward of the board's weight).

Run: ``python benchmarks/bench_station.py``. Reports the best of 3 runs of 5 s simulated.
"""

import platform

from bimanual.hold import SimulateHold
from bimanual.scenario import load_scenario


def main(duration_s: float = 5.0, repeats: int = 3) -> dict:
    scenario = load_scenario()
    rates = [SimulateHold(scenario, duration_s=duration_s).realtime_rate for _ in range(repeats)]
    best = max(rates)
    print(f"python {platform.python_version()}, {platform.machine()}")
    print(f"two-arm hold, {duration_s:.0f} s simulated: {best:.2f}x real time (best of {repeats})")
    return {"realtime_rate": best}


if __name__ == "__main__":
    main()
