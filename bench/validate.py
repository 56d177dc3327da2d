#!/usr/bin/env python3
"""Validation benchmark: `nightshow validate`'s checks on 100- and 1000-drone shows.

    python bench/validate.py [--sizes 100,1000] [--minutes 10] [--formations 20]

Compiles a generated show per size (not timed here; see bench/compile.py),
then times the full analysis of the compiled file, with the separation proof
and the contingency plan's proof apart, and compares the separation proof
with the naive check (every pair at every frame of the same grid) run in the
same process on a slice of the show. Figures are CPU seconds of this process
(on a shared machine wall time mostly measures the others); the load average
is printed. Target (issue 17): `validate` of 1000 drones under 10 s.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from choreography.compile import compile_show  # noqa: E402
from choreography.report import _contingency, _separation, analyse_show, sample_fleet  # noqa: E402
from choreography.source import parse_show  # noqa: E402
from make_show import make_show  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="100,1000")
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--formations", type=int, default=20)
    args = parser.parse_args()
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}, {os.cpu_count()} CPUs")
    with tempfile.TemporaryDirectory() as tmp:
        for n in (int(x) for x in args.sizes.split(",")):
            path = Path(tmp) / f"gen{n}.toml"
            path.write_text(make_show(n, args.minutes, args.formations))
            show = compile_show(parse_show(path))
            t0 = time.process_time()
            report = analyse_show(show)
            total = time.process_time() - t0
            t0 = time.process_time()
            _contingency(show)
            t_plan = time.process_time() - t0
            dt = 0.1
            times = np.arange(0.0, show.duration_s + dt / 2, dt)
            t0 = time.process_time()
            pos = sample_fleet(show, times)
            vel = sample_fleet(show, times, 1)
            t_sample = time.process_time() - t0
            t0 = time.process_time()
            _separation(show, times, pos, vel, dt)
            t_sep = time.process_time() - t0
            # Naive: all pairs at every frame, timed on a slice and scaled to the whole grid.
            sl = min(len(times), 200 if n > 200 else 2000)
            i, j = np.triu_indices(n, 1)
            t0 = time.process_time()
            for k in range(sl):
                np.linalg.norm(pos[k, i] - pos[k, j], axis=1).min()
            t_naive = (time.process_time() - t0) * len(times) / sl
            print(f"{n} drones, {args.formations} formations, {show.duration_s:.0f} s: full validation {total:.2f} s "
                  f"CPU, target 10 s: {'meets' if total <= 10 else 'ABOVE'} (sampling {t_sample:.2f} s, "
                  f"separation proof {t_sep:.2f} s over {len(times)} frames, contingency plan proof "
                  f"{t_plan:.2f} s); "
                  f"naive all pairs on the same frames {t_naive:.1f} s"
                  f"{' (timed on ' + str(sl) + ' frames, scaled)' if sl < len(times) else ''}, "
                  f"ratio {t_naive / t_sep:.0f}x; {'PASSED' if report.passed else 'FAILED'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
