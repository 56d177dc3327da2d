#!/usr/bin/env python3
"""The calibration table of the README: the bundled show in 4 m/s wind, one batch run per seed.

    python dev/calibration.py 11 12 13 14 15 16 17 18

Per seed: the per-drone maximum position and velocity errors over the path (min-max across the 16
drones), the closest approach flown, and every precaution taken (a drone out of the band usually has one).
The same runs as `nightshow emulate SHOW.nshow --batch --wind 4 --seed N`.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from choreography.compile import compile_show  # noqa: E402
from choreography.source import parse_show  # noqa: E402
from onboard.batch import run_batch  # noqa: E402
from onboard.vehicle import FleetConfig  # noqa: E402

PRECAUTIONS = ("return_home", "safety_landing", "safety_descending", "terminated")


def main() -> int:
    seeds = [int(a) for a in sys.argv[1:]] or list(range(11, 19))
    show = compile_show(parse_show(ROOT / "shows" / "singapore16.toml"))
    print("| seed | max position error, m | max velocity error, m/s | closest, m | precautions |")
    print("|---|---|---|---|---|")
    for seed in seeds:
        cpu = time.process_time()
        rep = run_batch(show, list(range(1, show.n_drones + 1)), FleetConfig(wind_mps=4.0, seed=seed))
        d = rep["drones"]
        pe = [v["max_error_m"] for v in d.values()]
        ve = [v["max_velocity_error_mps"] for v in d.values()]
        took = "; ".join(f"drone {k}: {e['cause']}" for k, v in d.items() for e in v["events"]
                         if e["mode"] in PRECAUTIONS and not e["cause"].startswith("show"))
        fails = "; ".join(rep["failures"])
        print(f"| {seed} | {min(pe):.3f}-{max(pe):.3f} | {min(ve):.3f}-{max(ve):.3f} | "
              f"{rep['min_separation_flown_m']:.2f} | {took}{' FAILS: ' + fails if fails else ''} |"
              f"  <!-- {time.process_time() - cpu:.0f} s CPU -->", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
