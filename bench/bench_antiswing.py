"""The ablation of issue 15: controllers x references, and the robustness cases.

Prints, for both built-in missions, {adaptive, pid, antiswing} x {step, smooth, shaped}
(max |theta_s|, time above 5 deg, arrival time, final error, minimum cable tension, peak
commanded tilt), then the robustness cases with every controller: outdoor in 1 m/s and
3 m/s of steady wind, a 20 deg initial swing while hovering, a 1.0 kg cargo in the plant
while the mission says 0.43 kg, plant cables shorter than believed (a swing 17 % faster
than the model's: a mistuned shaper), and cables of 1.2 m and 2.0 m (with the vehicles
2.2 m apart, a formation both cables can hold taut).

Offline (the default): ``sim_bridge.simulate``, seeded, against the physics world with the
missions' sensor noise and gusts; the swing from truth.

``--emulated``: the same flights on the emulated stack (``groundstation sim``'s: broker,
routers, ``sim-bridge`` with its VIO latency and noise, the swing sensor over MQTT; one
fresh stack per flight, transport only, no landing), figures from each flight log: the
swing the sensor measured (truth in brackets), arrival from the measured signals. Also
``--only latency``: antiswing's ``delay_s`` against the emulated link (VIO 20 ms, router,
MAVSDK). About 25 s per flight.

Emulated flights that the machine stalled (a stale input, a vehicle's failsafe, the
emulator slipping behind real time) are flown once more and marked; the windy robustness
cases write the swing sensor's zero from the emulated IMU's mounting (a cargo in 1-3 m/s of
wind never hangs still for the calibration).

Run: .venv/bin/python bench/bench_antiswing.py [--emulated] [--duration 20] [--seed 1]
     [--only ablation|robustness|latency] [--cases SUBSTRING]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import tempfile
import time
from collections.abc import Iterable
from dataclasses import dataclass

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


# -- emulated flights -------------------------------------------------------------------------
@dataclass
class Emulated:
    """One emulated flight's figures (from its log)."""

    outcome: str
    theta_max: float  #: measured, deg
    theta_max_truth: float
    above_5_s: float
    arrival_s: float | None
    final_m: float
    min_tension_n: float
    tilt_deg: float
    below_5_from: float | None  #: measured swing stays below 5 deg from (s)
    theta_at_start: float  #: measured |theta_s| at the transport's start, deg
    slip_ms: float = float("nan")  #: :func:`realtime_slip_ms`
    #: from when control starts (offboard): |theta_s| then (deg), below 5 deg from (s)
    control_start: tuple[float, float | None] | None = None


#: Outcomes that say the machine stalled the emulated stack, not how the controller flew (a
#: vehicle leaves OFFBOARD on its own when its setpoints stall: the router's watchdog).
STALLS = ("policy: stale telemetry", "policy: stale swing sensor", "left OFFBOARD")
#: An emulator that slipped this far behind real time (ms) in a transport did not emulate it:
#: its physics ran slow, so every vehicle seemed to react late (the machine was overloaded).
MAX_SLIP_MS = 50.0


def realtime_slip_ms(log, t0: int) -> float:
    """How far the emulator's clock slipped against real time during the transport (ms).

    The spread of (log time - the truth's simulation time): a few ms of message latency
    when the physics keeps real time.
    """
    import numpy as np

    truth = log.topic("/truth")  # a column read (flight_tables) keeps t_sim_s
    after = truth.log_time_ns >= t0
    d = (truth.log_time_ns[after] - t0) * 1e-9 - truth.field("t_sim_s")[after]
    d = d[np.isfinite(d)]
    return 1000.0 * float(d.max() - d.min()) if len(d) else float("nan")


def fly_emulated(
    mission: Mission,
    controller: str,
    kind: str,
    duration: float,
    logs: str,
    *,
    known_zero: bool = False,
) -> Emulated:
    """Fly ``mission`` on a fresh emulated stack; its figures from the log.

    A flight the machine stalled (a stale input under load, a stack that did not start: the
    swing sensor's calibration refused in gusts) is flown once more, and the row says so.
    """
    from groundstation.flightlog.replay import flight_tables
    from sim_bridge.stack import SimError
    from sim_bridge.stack import fly_emulated as fly
    from twinlift.procs import ChildProcessError

    flight = dict(mission.table("flight"), hover_s=0.0, land=False)
    m = mission.with_tables(
        mission={**mission.table("mission"), "duration_s": duration}, flight=flight
    )
    retried = ""
    for attempt in (1, 2):
        try:
            result = asyncio.run(
                fly(
                    m,
                    controller,
                    reference=kind,
                    log_dir=logs,
                    view=False,
                    known_zero=known_zero,
                )
            )
        except (SimError, ChildProcessError) as e:
            if "operator stop" in str(e):
                raise KeyboardInterrupt(str(e)) from None
            why = str(e).strip().splitlines()[-2:]
            if attempt == 2:
                nan = float("nan")
                return Emulated(
                    f"stack failed: {' '.join(why)}", nan, nan, nan, None, nan, nan, nan, None, nan
                )
            retried = f" (flown again: stack failed: {' '.join(why)})"
            continue
        if "operator stop" in result.reason:  # Ctrl-C ends the flight safely, then the bench
            raise KeyboardInterrupt(result.reason)
        if attempt == 1 and any(w in result.reason for w in STALLS):
            retried = f" (flown again: {result.reason} at load {os.getloadavg()[0]:.1f})"
            continue
        if attempt == 1 and result.log_path is not None and "transport" in result.phases:
            r = flight_tables(result.log_path)
            slip = realtime_slip_ms(r.log, r.t0_ns)
            if slip > MAX_SLIP_MS:
                retried = (
                    f" (flown again: the emulator slipped {slip:.0f} ms behind real time at "
                    f"load {os.getloadavg()[0]:.1f})"
                )
                continue
        break
    if result.log_path is None or "transport" not in result.phases:
        nan = float("nan")
        return Emulated(
            f"{result.outcome}: {result.reason}{retried}",
            nan,
            nan,
            nan,
            None,
            nan,
            nan,
            nan,
            None,
            nan,
        )
    r = flight_tables(result.log_path)
    meas, truth = r.series["measured"], r.series.get("truth")
    mm = r.metrics["measured"]
    mt = r.metrics.get("truth", mm)
    deg = np.degrees(np.abs(meas.swing_angle))
    above = np.nonzero(deg >= 5.0)[0]
    below = (
        0.0
        if above.size == 0
        else (None if above[-1] + 1 >= deg.size else float(meas.swing_t[above[-1] + 1]))
    )
    # (the final error from truth: one measured sample carries the VIO's 5 mm noise per axis)
    table = r.tables.get("truth", r.tables["measured"])
    return Emulated(
        outcome=("ok" if result.ok else f"{result.outcome}: {result.reason}") + retried,
        theta_max=float(deg.max()),
        theta_max_truth=float(np.degrees(np.abs(truth.swing_angle)).max())
        if truth
        else float("nan"),
        above_5_s=mm.time_above_5_deg_s,
        arrival_s=mm.arrival_s,
        final_m=max(table.final_error_m),
        min_tension_n=mt.min_tension_n,
        tilt_deg=mm.peak_tilt_deg,
        below_5_from=below,
        theta_at_start=float(deg[0]),
        control_start=_from_offboard(r.log, r.t_end_ns) if mission.start.theta_s_deg else None,
        slip_ms=realtime_slip_ms(r.log, r.t0_ns),
    )


def _below(t: np.ndarray, deg: np.ndarray, limit: float = 5.0) -> float | None:
    above = np.nonzero(deg >= limit)[0]
    if above.size == 0:
        return 0.0
    return None if above[-1] + 1 >= deg.size else float(t[above[-1] + 1] - t[0])


def _from_offboard(log, t_end: int) -> tuple[float, float | None] | None:
    """A swinging start: the controller takes over at offboard, before the transport."""
    from groundstation.flightlog.reader import iter_messages

    t0 = next(
        (
            t
            for t, m in iter_messages(log, "/mission/event")
            if m.get("event") == "phase" and m.get("phase") == "offboard"
        ),
        None,
    )
    if t0 is None:
        return None
    swing = log.topic("/swing/sample")
    sel = (swing.log_time_ns >= t0) & (swing.log_time_ns < t_end)
    t = swing.times(t0)[sel]
    deg = np.degrees(np.abs(swing.field("swing_angle")[sel]))
    # the amplitude then: the peak within half a swing period (0.4 Hz) of the take-over
    return (float(deg[t < 1.3].max()), _below(t, deg)) if deg.size else None


def erow(label: str, e: Emulated) -> str:
    arrival = "never" if e.arrival_s is None else f"{e.arrival_s:5.2f}"
    below = "never" if e.below_5_from is None else f"{e.below_5_from:.2f} s"
    text = (
        f"{label:{WIDTH}s} {e.theta_max:6.2f} ({e.theta_max_truth:5.2f}) {e.above_5_s:6.2f} "
        f"{arrival:>7s} {e.final_m:7.3f} {e.min_tension_n:7.2f} {e.tilt_deg:6.1f}  {e.outcome}"
        f"   {below} (|θs| {e.theta_at_start:.1f}° at t = 0)"
    )
    if e.slip_ms > MAX_SLIP_MS:
        text += f"; INVALID: the emulator slipped {e.slip_ms:.0f} ms behind real time"
    elif e.slip_ms == e.slip_ms:
        text += f"; slip {e.slip_ms:.0f} ms"
    if e.control_start is not None:
        th, b = e.control_start
        since = "never" if b is None else f"{b:.2f} s"
        text += f"; from offboard (amplitude {th:.1f}°): {since}"
    return text


EHEADER = (
    f"{'':{WIDTH}s} {'max|θs|':>6s} {'(truth)':>7s} {'>5° s':>6s} {'arrive':>7s} {'final m':>7s} "
    f"{'min T N':>7s} {'tilt°':>6s}  outcome   below 5° from"
)


def ablation(
    duration: float, seed: int, emulated: str | None = None, cases: str | None = None
) -> None:
    for name in ("indoor", "outdoor"):
        mission = load_mission(name)
        where = "emulated stack" if emulated else f"seed {seed}"
        print(f"\n== {name}: controllers x references ({duration:g} s, {where}) ==")
        for kind in REFERENCES:
            print(f"  {kind}: {mission_reference(mission, kind).description}")
        print(EHEADER if emulated else HEADER, flush=True)
        for kind in REFERENCES:
            for ctrl in CONTROLLERS:
                label = f"{name} {ctrl} + {kind}"
                if cases is not None and cases not in label:
                    continue
                if emulated:
                    print(
                        erow(label, fly_emulated(mission, ctrl, kind, duration, emulated)),
                        flush=True,
                    )
                else:
                    r = simulate(mission, ctrl, duration, seed, reference=kind)
                    print(row(label, r))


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


def robustness(
    duration: float, seed: int, emulated: str | None = None, cases: str | None = None
) -> None:
    where = "emulated stack" if emulated else f"seed {seed}"
    print(f"\n== robustness ({duration:g} s, {where}) ==")
    print(EHEADER if emulated else HEADER + "   below 5° from", flush=True)
    for label, mission, kind in robustness_cases():
        for ctrl in CONTROLLERS:
            if cases is not None and cases not in f"{label}: {ctrl}":
                continue
            if emulated:
                # Steady wind keeps the cargo from hanging still for the swing sensor's
                # calibration: the emulated IMU's known zero instead.
                windy = "wind" in label
                e = fly_emulated(mission, ctrl, kind, duration, emulated, known_zero=windy)
                print(erow(f"{label}: {ctrl}", e), flush=True)
                continue
            r = simulate(mission, ctrl, duration, seed, reference=kind)
            b5 = below(r, 5.0)
            since = "never" if b5 is None else f"{b5:.2f} s"
            print(row(f"{label}: {ctrl}", r) + f"   {since}")


def latency(duration: float, logs: str) -> None:
    """antiswing, emulated, with the design's dead time varied: a move and a swinging start."""
    print(f"\n== antiswing delay_s against the emulated link ({duration:g} s) ==")
    print(EHEADER, flush=True)
    indoor = load_mission("indoor")
    start = dict(indoor.table("start"))
    hover = indoor.with_tables(
        start={**start, "theta_s_deg": 20.0}, target={"xi1": start["xi1"], "xi2": start["xi2"]}
    )
    for label, base, kind in (("indoor smooth", indoor, "smooth"), ("hover 20°", hover, "step")):
        control = base.table("control")
        for delay in (0.03, 0.04, 0.05, 0.06, 0.07):
            anti = dict(control.get("antiswing", {}), delay_s=[delay, 0.0])
            m = base.with_tables(control={**control, "antiswing": anti})
            e = fly_emulated(m, "antiswing", kind, duration, logs)
            print(erow(f"{label}, delay_s = {delay:.2f} s", e), flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--only", choices=("ablation", "robustness", "latency"), default=None)
    parser.add_argument("--emulated", action="store_true", help="on the emulated stack")
    parser.add_argument("--log-dir", default=None, help="keep the emulated flights' logs here")
    parser.add_argument(
        "--cases", default=None, help="only the rows whose label contains this (e.g. 'wind 3')"
    )
    args = parser.parse_args()
    load0 = os.getloadavg()
    wall0 = time.perf_counter()
    if args.emulated:
        print(
            "bench_antiswing: emulated stack (broker, routers, sim-bridge, swing sensor), "
            "a fresh one per flight"
        )
    else:
        print("bench_antiswing: offline, physics world at 1 kHz, controllers at the mission rate")
    print(f"load average at start: {' '.join(f'{x:.2f}' for x in load0)}", flush=True)
    with tempfile.TemporaryDirectory(prefix="bench-antiswing-") as tmp:
        logs = (args.log_dir or tmp) if args.emulated else None
        if args.only in (None, "ablation"):
            ablation(args.duration, args.seed, logs, args.cases)
        if args.only in (None, "robustness"):
            robustness(args.duration, args.seed, logs, args.cases)
        if args.only == "latency" and logs is not None:
            latency(args.duration, logs)
    load1 = os.getloadavg()
    wall = time.perf_counter() - wall0
    print(f"\n{wall:.0f} s wall; load average at the end: {' '.join(f'{x:.2f}' for x in load1)}")


if __name__ == "__main__":
    main()
