"""Controller step time (median and p99, us) for every controller, plus the setpoint conversion.

Two cases: random states around the start with the target held (the controllers far
from their target, the antiswing's output saturated most ticks), and states near a
smooth reference (a transport in flight, what a flight mostly is).

Goals: adaptive step <= 30 us median (issue 2); antiswing in the tens of us (issue 15).
Run: .venv/bin/python bench/bench_controllers.py
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from groundstation.core.controllers import CONTROLLERS, SystemState, make_controller
from groundstation.core.setpoint import thrust_to_setpoint
from groundstation.missions import load_mission, mission_reference


def states(n: int, seed: int = 0) -> list[SystemState]:
    rng = np.random.default_rng(seed)
    m = load_mission("indoor")
    return [
        SystemState.from_arrays(
            m.start.xi1 + rng.normal(0, 0.1, 3),
            m.start.xi2 + rng.normal(0, 0.1, 3),
            rng.normal(0, 0.3, 3),
            rng.normal(0, 0.3, 3),
            rng.normal(0, 0.1),
            rng.normal(0, 0.3),
        )
        for _ in range(n)
    ]


def time_calls(fn, items) -> list[float]:
    out = []
    for k, item in enumerate(items):
        t0 = time.perf_counter_ns()
        fn(k, item)
        out.append((time.perf_counter_ns() - t0) / 1e3)
    return out


def main() -> None:
    mission = load_mission("indoor")
    xs = states(20000)
    for name in CONTROLLERS:
        c = make_controller(name, mission)
        time_calls(lambda k, s, c=c: c.step(0.01 * k, s), xs[:2000])  # warm up
        c.reset()
        us = sorted(time_calls(lambda k, s, c=c: c.step(0.01 * k, s), xs))
        p99 = us[int(0.99 * len(us))]
        print(f"{name:9s} step: median {statistics.median(us):6.1f} us   p99 {p99:6.1f} us")
    # in flight: states near a smooth reference, the controller following it
    ref = mission_reference(mission, "smooth")
    rng = np.random.default_rng(1)
    ts = [0.001 * k for k in range(int(ref.end_time / 0.001))]  # 1 kHz: more samples
    near = []
    for t in ts:
        r = ref.sample(t)
        near.append(
            SystemState.from_arrays(
                r.xi_d[:3] + rng.normal(0, 0.01, 3),
                r.xi_d[3:] + rng.normal(0, 0.01, 3),
                r.v_d[:3] + rng.normal(0, 0.02, 3),
                r.v_d[3:] + rng.normal(0, 0.02, 3),
                rng.normal(0, 0.03),
                rng.normal(0, 0.05),
            )
        )
    for name in CONTROLLERS:
        c = make_controller(name, mission)
        c.set_reference(ref)
        us = sorted(time_calls(lambda k, s, c=c: c.step(ts[k], s), near))
        p99 = us[int(0.99 * len(us))]
        print(
            f"{name:9s} step in flight: median {statistics.median(us):6.1f} us   p99 {p99:6.1f} us"
        )
    limits, model = mission.setpoint.limits, mission.setpoint.thrust_models[0]
    level = np.array([1.0, 0, 0, 0])
    us = sorted(
        time_calls(
            lambda k, s: thrust_to_setpoint(np.r_[s.v1[:2], 18.0], level, 0.0, model, limits), xs
        )
    )
    print(f"setpoint  conversion (one vehicle): median {statistics.median(us):6.1f} us")


if __name__ == "__main__":
    main()
