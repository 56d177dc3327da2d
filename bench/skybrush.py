#!/usr/bin/env python3
"""Skybrush export benchmark: the certified cubic fit and the .skyc / .skyb writers on a compiled show.

    python bench/skybrush.py [--show shows/grid100.toml]

Compiles the show, then times `export_skyc` and `export_skyb` (fit, encode,
decode again and certify the deviation bound). The certified bound (8
exact samples per interval and the Bernstein convex hull) is compared in
the same process with the naive check: sampling every drone's deviation
every millisecond, which proves nothing between samples; both the times,
their ratio and the two maxima are printed.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from choreography.compile import compile_show  # noqa: E402
from choreography.skybrush import bezier, convert  # noqa: E402
from choreography.source import parse_show  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--show", default=str(Path(__file__).resolve().parents[1] / "shows" / "grid100.toml"))
    args = parser.parse_args()
    show = compile_show(parse_show(args.show))
    print(f"{show.name}: {show.n_drones} drones, {show.duration_s:.0f} s, "
          f"{sum(tr.coeffs.shape[1] for tr in show.trajectories)} polynomial pieces")
    t0 = time.perf_counter()
    sky, rep_c = convert.export_skyc(show)
    t1 = time.perf_counter()
    files, rep_b = convert.export_skyb(show)
    t2 = time.perf_counter()
    print(f"export_skyc {t1 - t0:.2f} s: {rep_c.summary()}")
    print(f"export_skyb {t2 - t1:.2f} s: {rep_b.summary()}; {sum(len(f) for f in files)} bytes")
    # The certified bound against millisecond sampling, on the .skyb fit of every drone.
    fits = convert.fit_show(show, convert.FIT_TOLERANCE_M)
    t3 = time.perf_counter()
    certified = []
    for (times, pts), tr in zip(fits, show.trajectories):
        cand = lambda t, times=times, pts=pts: bezier._eval_cubics(times, pts[:, :, None, :], t)      # noqa: E731
        ref = lambda t, tr=tr: tr.evaluate(t)[:, None, :]                                               # noqa: E731
        certified.append(bezier.deviation_bound(ref, cand, float(times[0]), float(times[-1]),
                                                np.union1d(times, tr.breaks))[0])
    t4 = time.perf_counter()
    sampled = []
    for (times, pts), tr in zip(fits, show.trajectories):
        t = np.arange(times[0], times[-1], 0.001)
        dev = np.linalg.norm(bezier._eval_cubics(times, pts[:, :, None, :], t)[:, 0] - tr.evaluate(t), axis=1)
        sampled.append(dev.max())
    t5 = time.perf_counter()
    print(f"deviation, certified bound: {t4 - t3:.2f} s, max {max(certified) * 1000:.3f} mm")
    print(f"deviation, sampled every 1 ms (no proof between samples): {t5 - t4:.2f} s, max "
          f"{max(sampled) * 1000:.3f} mm")
    print(f"certified / sampled time: {(t4 - t3) / (t5 - t4):.2f}x; bound / sampled maximum: "
          f"{max(certified) / max(sampled):.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
