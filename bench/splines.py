#!/usr/bin/env python3
"""Smoothing-spline benchmark: 1000 drones x 100 waypoints.

    python bench/splines.py [--drones 1000] [--waypoints 100] [--degree 5]

Fits every drone's three axes through its own waypoints on one shared knot
vector and time vector: once with the shared banded Cholesky factorisation
(one factorisation, 3 x N right-hand sides), once with a dense solve per
drone (the naive way), in this process, and prints both times and the ratio.
The two answers are compared too.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from choreography.splines import fit, fit_dense, make_basis, to_ppoly  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drones", type=int, default=1000)
    parser.add_argument("--waypoints", type=int, default=100)
    parser.add_argument("--degree", type=int, default=5, choices=(3, 5))
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    n, w = args.drones, args.waypoints
    times = np.cumsum(np.r_[0.0, rng.uniform(1.0, 3.0, w - 1)])
    data = np.cumsum(rng.normal(0.0, 1.0, (w, 3 * n)), axis=0)   # random walks, 3 axes per drone

    t0 = time.perf_counter()
    basis = make_basis(times, degree=args.degree, w_g=1e-4)
    t_factor = time.perf_counter() - t0
    t0 = time.perf_counter()
    shared = fit(basis, data)
    t_solve = time.perf_counter() - t0
    t0 = time.perf_counter()
    pp = to_ppoly(basis, shared)
    t_ppoly = time.perf_counter() - t0

    t0 = time.perf_counter()
    dense = np.column_stack([fit_dense(basis, data[:, 3 * i:3 * i + 3]) for i in range(n)])
    t_dense = time.perf_counter() - t0

    shared_total = t_factor + t_solve
    print(f"{n} drones x {w} waypoints, degree {args.degree}, {basis.n_ctrl} control points per axis")
    print(f"  shared banded factorisation: assemble+factor {t_factor * 1e3:.1f} ms, solve {3 * n} right-hand "
          f"sides {t_solve * 1e3:.1f} ms, total {shared_total * 1e3:.1f} ms")
    print(f"  dense solve per drone:       {t_dense * 1e3:.1f} ms")
    print(f"  ratio {t_dense / shared_total:.0f}x; max difference {np.abs(shared - dense).max():.2e} m")
    print(f"  exact PPoly conversion of all curves: {t_ppoly * 1e3:.1f} ms ({pp.c.shape[1]} pieces x {3 * n})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
