"""Wall and CPU time of whole offline simulations (25 s missions), one core.

Goal (issue 10): a 25 s mission in <= 0.4 s per core (>= 60x real time); issue 2's was 2 s.
Run: ``.venv/bin/python bench/bench_simulate.py [--repeat 3]``

Each flight is timed after a warm-up flight (imports, the compiled world's cache: a
process pays them once, printed separately), best of ``--repeat``. CPU time is the
figure on a shared machine: other processes stretch the wall time, not the CPU time
(the load average is printed).

Where one flight's time goes (py-spy, the 25 s flights only, not the imports)::

    .venv/bin/py-spy record -r 500 -f raw -o /tmp/adaptive.raw -- \
        .venv/bin/python bench/bench_simulate.py --mission indoor --controller adaptive --repeat 6
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from groundstation.missions import load_mission  # noqa: E402
from sim_bridge.physics import engine_name  # noqa: E402
from sim_bridge.simulate import simulate  # noqa: E402

GOAL_S = 0.4


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="flights per case (best is kept)")
    parser.add_argument(
        "--controller", action="append", help="only this controller (repeatable; for profiling)"
    )
    parser.add_argument("--mission", action="append", help="only this mission (repeatable)")
    args = parser.parse_args(argv)
    t0, c0 = time.perf_counter(), time.process_time()
    simulate(load_mission("indoor"), "pid", 0.1)
    print(
        f"first flight of the process (imports, the world's cache; engine {engine_name()}): "
        f"{time.perf_counter() - t0:.2f} s wall, {time.process_time() - c0:.2f} s CPU"
    )
    ok = True
    for mission_name in args.mission or ("indoor", "outdoor"):
        mission = load_mission(mission_name)
        for controller in args.controller or ("adaptive", "pid", "antiswing"):
            best = (1e9, 1e9)
            for _ in range(args.repeat):
                c0 = time.process_time()
                r = simulate(mission, controller, 25.0)
                best = min(best, (time.process_time() - c0, r.wall_time_s))
            cpu, wall = best
            if controller in ("adaptive", "pid"):
                ok &= cpu <= GOAL_S
            print(
                f"{mission_name:8s} {controller:9s} 25 s simulated in {wall:5.2f} s wall, "
                f"{cpu:5.2f} s CPU ({25.0 / cpu:5.1f}x real time per core)"
            )
    a, b, c = os.getloadavg()
    print(f"load average {a:.2f} {b:.2f} {c:.2f}")
    print(
        f"goal: the paper's controllers <= {GOAL_S:g} s CPU per 25 s mission -> "
        f"{'met' if ok else 'MISSED'}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
