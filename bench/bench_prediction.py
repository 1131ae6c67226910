"""What input age and prediction cost in control quality, offline (``groundstation simulate``).

Flies a mission offline (the compiled world, no I/O) with every measurement ``latency_s``
old (``[sensors] latency_s``), without and with prediction to the tick's time (positions
from velocities, theta from its rate: what ``[control] predict`` does in the flight app),
and prints Table I per case: peak and mean |theta_s|, settling time, mean position errors.
The latencies to try default to the ages measured on the emulated stack
(``bench/bench_stack.py``): ~5 ms for a tick on its own grid, ~0.5 ms locked to the
telemetry, ~8 ms for the swing sensor, and 20 ms as a stress case.

Usage::

    .venv/bin/python bench/bench_prediction.py
    .venv/bin/python bench/bench_prediction.py --mission outdoor --controller pid
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import numpy as np

from groundstation.missions import load_mission
from sim_bridge.simulate import simulate
from twinlift.tables import dump_toml


def _with_latency(mission: Any, latency_s: float, tmp: Any) -> Any:
    raw = json.loads(json.dumps(mission.raw))
    raw.setdefault("sensors", {})["latency_s"] = latency_s
    path = tmp / f"{mission.name}-{latency_s * 1e3:g}ms.toml"
    path.write_text(dump_toml(raw))
    return load_mission(path)


def main(argv: list[str] | None = None) -> int:
    import tempfile
    from pathlib import Path

    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--mission", default="indoor")
    p.add_argument("--controller", default="adaptive")
    p.add_argument("--latencies-ms", default="0,0.5,5,8,20")
    args = p.parse_args(argv)
    base = load_mission(args.mission)
    print(f"{args.mission}, {args.controller}, {base.control.rate_hz:g} Hz, offline")
    print(
        f"{'latency ms':>10} {'predict':>8} {'theta max':>10} {'theta mean':>11} {'t_s':>6} "
        f"{'|e_xi1| mm':>11} {'|e_xi2| mm':>11}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        for lat in (float(x) for x in args.latencies_ms.split(",")):
            m = _with_latency(base, lat * 1e-3, Path(tmp))
            for predict in (False, True) if lat > 0 else (False,):
                r = simulate(m, args.controller, predict=predict)
                t = r.table
                ts = "-" if t.t_s is None else f"{t.t_s:.2f}"
                print(
                    f"{lat:>10g} {('on' if predict else 'off'):>8} {t.theta_max_deg:>10.3f} "
                    f"{t.theta_mean_deg:>11.3f} {ts:>6} "
                    f"{1e3 * float(np.linalg.norm(t.e_xi1)):>11.2f} "
                    f"{1e3 * float(np.linalg.norm(t.e_xi2)):>11.2f}"
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
