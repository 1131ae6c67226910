"""Wall time of whole offline simulations (25 s missions).

Goal (issue 2): <= 2 s wall for one 25 s mission.
Run: .venv/bin/python bench/bench_simulate.py
"""

from __future__ import annotations

from groundstation.missions import load_mission
from sim_bridge.simulate import simulate


def main() -> None:
    for mission_name in ("indoor", "outdoor"):
        mission = load_mission(mission_name)
        for controller in ("adaptive", "pid"):
            r = simulate(mission, controller, 25.0)
            print(
                f"{mission_name:8s} {controller:9s} 25 s simulated in {r.wall_time_s:5.2f} s wall "
                f"({25.0 / r.wall_time_s:5.1f}x real time)"
            )


if __name__ == "__main__":
    main()
