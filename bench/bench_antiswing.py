"""The offline ablation of issue 15: controllers x references, and the robustness cases.

Prints, for both built-in missions, {adaptive, pid, antiswing} x {step, smooth, shaped}
(max |theta_s|, time above 5 deg, arrival time, final error, minimum cable tension, peak
commanded tilt), then the robustness cases with every controller: outdoor in 1 m/s and
3 m/s of steady wind, a 20 deg initial swing while hovering, a 1.0 kg cargo in the plant
while the mission says 0.43 kg, plant cables shorter than believed (a swing 17 % faster
than the model's: a mistuned shaper), and cables of 1.2 m and 2.0 m (with the vehicles
2.2 m apart, a formation both cables can hold taut). All offline
(``sim_bridge.simulate``), seeded, against the physics world with the missions' sensor
noise and gusts.

Run: .venv/bin/python bench/bench_antiswing.py [--duration 20] [--seed 1] [--only PART]
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Iterable

import numpy as np

from groundstation.missions import Mission, load_mission, mission_reference
from sim_bridge.simulate import SimulationResult, simulate

CONTROLLERS = ("adaptive", "pid", "antiswing")
REFERENCES = ("step", "smooth", "shaped")


WIDTH = 52


def row(label: str, r: SimulationResult) -> str:
    m = r.metrics
    assert m is not None
    theta = np.degrees(np.abs(r.swing_angle))
    arrival = "never" if m.arrival_s is None else f"{m.arrival_s:5.2f}"
    outcome = "ok" if r.outcome.ok else f"FAILED at {r.outcome.t_s:.2f} s: {r.outcome.cause}"
    warn = f" ({'; '.join(r.outcome.warnings)})" if r.outcome.warnings else ""
    return (
        f"{label:{WIDTH}s} {theta.max():6.2f} {m.time_above_5_deg_s:6.2f} {arrival:>7s} "
        f"{max(r.table.final_error_m):7.3f} {m.min_tension_n:7.2f} {m.peak_tilt_deg:6.1f}  "
        f"{outcome}{warn}"
    )


HEADER = (
    f"{'':{WIDTH}s} {'max|θs|':>6s} {'>5° s':>6s} {'arrive':>7s} {'final m':>7s} "
    f"{'min T N':>7s} {'tilt°':>6s}  outcome"
)


def ablation(duration: float, seed: int) -> None:
    for name in ("indoor", "outdoor"):
        mission = load_mission(name)
        print(f"\n== {name}: controllers x references ({duration:g} s, seed {seed}) ==")
        for kind in REFERENCES:
            print(f"  {kind}: {mission_reference(mission, kind).description}")
        print(HEADER)
        for kind in REFERENCES:
            for ctrl in CONTROLLERS:
                r = simulate(mission, ctrl, duration, seed, reference=kind)
                print(row(f"{name} {ctrl} + {kind}", r))


def robustness_cases() -> Iterable[tuple[str, Mission, str]]:
    """(label, mission, reference) of each case of the issue."""
    outdoor = load_mission("outdoor")
    for speed in (1.0, 3.0):
        world = dict(outdoor.table("world"))
        mean = np.asarray(world["wind"]["mean"], dtype=float)
        world["wind"] = {**world["wind"], "mean": (mean / np.linalg.norm(mean) * speed).tolist()}
        m = outdoor.with_tables(world=world)
        for kind in ("smooth", "shaped"):
            yield f"outdoor wind {speed:g} m/s, {kind}", m, kind
    indoor = load_mission("indoor")
    start = dict(indoor.table("start"))
    hover = indoor.with_tables(
        start={**start, "theta_s_deg": 20.0}, target={"xi1": start["xi1"], "xi2": start["xi2"]}
    )
    yield "hover, 20° swing, step", hover, "step"
    world = dict(indoor.table("world"))
    heavy = indoor.with_tables(world={**world, "cargo": {"mass": 1.0}})
    for kind in ("smooth", "shaped"):
        yield f"cargo 1.0 kg (0.43 believed), {kind}", heavy, kind
    # a wrong model: the plant's cables are shorter than the mission says, so its swing is
    # 17 % faster than the one the shaper (and every controller) is designed for
    world = dict(indoor.table("world"))
    short = indoor.with_tables(world={**world, "cables": [{"length": 1.30}, {"length": 1.33}]})
    for kind in ("smooth", "shaped"):
        yield f"plant cables 1.30/1.33 m (swing +17 %), {kind}", short, kind
    system = dict(indoor.table("system"), l1=1.2, l2=2.0)
    spread = {}
    for name in ("start", "target"):
        t = dict(indoor.table(name))
        a, b = np.asarray(t["xi1"]), np.asarray(t["xi2"])
        t["xi2"] = (a + (b - a) * 2.2 / np.linalg.norm(b - a)).tolist()
        spread[name] = t
    cables = indoor.with_tables(system=system, **spread)
    for kind in ("smooth", "shaped"):
        yield f"cables 1.2/2.0 m 2.2 m apart, {kind}", cables, kind


def below(r: SimulationResult, deg: float) -> float | None:
    """From when |theta_s| stays below ``deg``."""
    above = np.nonzero(np.degrees(np.abs(r.swing_angle)) >= deg)[0]
    if above.size == 0:
        return 0.0
    return None if above[-1] + 1 >= r.t.size else float(r.t[above[-1] + 1])


def robustness(duration: float, seed: int) -> None:
    print(f"\n== robustness ({duration:g} s, seed {seed}) ==")
    print(HEADER + "   below 5° from")
    for label, mission, kind in robustness_cases():
        for ctrl in CONTROLLERS:
            r = simulate(mission, ctrl, duration, seed, reference=kind)
            b5 = below(r, 5.0)
            since = "never" if b5 is None else f"{b5:.2f} s"
            print(row(f"{label}: {ctrl}", r) + f"   {since}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--only", choices=("ablation", "robustness"), default=None)
    args = parser.parse_args()
    load0 = os.getloadavg()
    wall0 = time.perf_counter()
    print("bench_antiswing: offline, physics world at 1 kHz, controllers at the mission rate")
    print(f"load average at start: {' '.join(f'{x:.2f}' for x in load0)}")
    if args.only in (None, "ablation"):
        ablation(args.duration, args.seed)
    if args.only in (None, "robustness"):
        robustness(args.duration, args.seed)
    load1 = os.getloadavg()
    wall = time.perf_counter() - wall0
    print(f"\n{wall:.0f} s wall; load average at the end: {' '.join(f'{x:.2f}' for x in load1)}")


if __name__ == "__main__":
    main()
