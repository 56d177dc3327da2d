"""Monte Carlo robustness (the NMPC paper's section 5): batch runs under random wind and thrust efficiency.

Each case draws a constant wind [w_x, w_y, w_z] (horizontal speed uniform up
to `max_wind`, vertical within +-`max_wind` / 4) and a thrust efficiency
alpha (uniform in `alpha_range`), flies the whole show in batch and reports
the flown minimum distance, the tracking RMSE, the CPU per control step and
the failsafes. Cases run on a local process pool, or on a Dask distributed
cluster when a scheduler address is given (`pip install nightshow[cluster]`).
"""

from __future__ import annotations

import math
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace

import numpy as np

from .errors import OnboardError


@dataclass(frozen=True)
class Case:
    """One Monte Carlo case."""

    index: int
    wind: tuple[float, float, float]
    """Constant wind, m/s, show frame."""
    alpha: float
    """Thrust efficiency."""
    seed: int


def make_cases(n: int, seed: int, max_wind: float = 4.0, alpha_range: tuple[float, float] = (0.85, 1.0)) -> list[Case]:
    """Draw `n` cases reproducibly from `seed`.

    Args:
        n: number of cases.
        seed: random seed.
        max_wind: largest horizontal wind, m/s.
        alpha_range: (low, high) thrust efficiency.

    Returns:
        The cases.
    """
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        speed = rng.uniform(0.0, max_wind)
        heading = rng.uniform(0.0, 2 * math.pi)
        wz = rng.uniform(-max_wind / 4, max_wind / 4)
        out.append(Case(k + 1, (speed * math.cos(heading), speed * math.sin(heading), wz),
                        float(rng.uniform(*alpha_range)), int(rng.integers(0, 2**31))))
    return out


def run_case(show_path: str, case: Case, drones: list[int] | None = None) -> dict:
    """Fly one case (a top-level function, so a process pool or a Dask worker can run it).

    Args:
        show_path: the compiled show file (read in the worker).
        case: the case.
        drones: drone numbers (default all).

    Returns:
        {"case", "wind", "alpha", "min_distance_m", "rmse_m", "max_error_m", "cpu_per_step_us", "failsafes"}.
    """
    from choreography.showfile import read_show

    from .batch import run_batch
    from .params import VehicleParams
    from .vehicle import FleetConfig

    show = read_show(show_path)
    drones = drones or list(range(1, show.n_drones + 1))
    cfg = FleetConfig(wind_vector=case.wind, seed=case.seed, vehicle=replace(VehicleParams(), thrust_efficiency=case.alpha))
    rep = run_batch(show, drones, cfg)
    d = rep["drones"].values()
    rms = [v["rms_error_m"] for v in d if v["rms_error_m"] is not None]
    failsafes = sorted({f"{n}:{v['final_state']}" for n, v in rep["drones"].items() if v["final_state"] != "landed"})
    return {"case": case.index, "wind": [round(w, 2) for w in case.wind], "alpha": round(case.alpha, 3),
            "min_distance_m": rep["min_separation_flown_m"],
            "rmse_m": float(math.sqrt(np.mean(np.square(rms)))) if rms else None,
            "max_error_m": max((v["max_error_m"] for v in d if v["max_error_m"] is not None), default=None),
            "cpu_per_step_us": rep["timing"]["cpu_per_control_step_us"], "failsafes": failsafes}


def run_montecarlo(show_path: str, cases: list[Case], *, workers: int = 2, scheduler: str | None = None,
                   drones: list[int] | None = None) -> list[dict]:
    """Run every case, on a local pool or a Dask scheduler; results in case order.

    Args:
        show_path: compiled show file.
        cases: the cases.
        workers: local processes (ignored with a scheduler).
        scheduler: Dask scheduler address such as tcp://127.0.0.1:8786, or None.
        drones: drone numbers (default all).

    Raises:
        OnboardError: Dask is asked for but not installed, or its scheduler cannot be reached.
    """
    n = len(cases)
    return map_cases(run_case, list(zip([show_path] * n, cases, [drones] * n)), workers=workers, scheduler=scheduler,
                     star=True)


def map_cases(fn, items: list, *, workers: int = 2, scheduler: str | None = None, progress=None,
              star: bool = False) -> list:
    """`fn` over items on a local process pool or a Dask cluster; results in item order.

    Args:
        fn: a top-level function (picklable).
        items: its arguments, one per call (argument tuples with `star`).
        workers: local processes; 1 runs in this process (ignored with a scheduler).
        scheduler: Dask scheduler address such as tcp://127.0.0.1:8786, or None.
        progress: optional callback(done, total) as results come in.
        star: each item is a tuple of arguments.

    Raises:
        OnboardError: Dask is asked for but not installed, or its scheduler cannot be reached.
    """
    args = [tuple(it) if star else (it,) for it in items]
    total = len(args)
    tick = progress or (lambda done, total: None)
    if scheduler is not None:
        try:
            from distributed import Client, as_completed
        except ImportError:
            raise OnboardError("--scheduler needs Dask distributed: pip install 'nightshow[cluster]'") from None
        try:
            client = Client(scheduler, timeout=10)
        except OSError as exc:
            raise OnboardError(f"--scheduler {scheduler}: cannot reach the Dask scheduler ({exc})") from None
        try:
            futures = client.map(fn, *zip(*args), pure=False) if args else []
            for done, _ in enumerate(as_completed(futures), 1):
                tick(done, total)
            return client.gather(futures)
        finally:
            client.close()
    if workers <= 1:
        out = []
        for a in args:
            out.append(fn(*a))
            tick(len(out), total)
        return out
    from concurrent.futures import as_completed as completed

    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(fn, *a) for a in args]
        for done, _ in enumerate(completed(futures), 1):
            tick(done, total)
        return [f.result() for f in futures]


def worst(results: list[dict]) -> dict:
    """The worst case: a failsafe first, then the smallest flown distance, then the largest RMSE."""
    return min(results, key=lambda r: (not r["failsafes"], r["min_distance_m"] or math.inf, -(r["rmse_m"] or 0)))
