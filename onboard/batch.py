"""Batch emulation: a fleet on a simulated clock, as fast as it computes, and its report."""

from __future__ import annotations

import math
import time

import numpy as np

from choreography.showfile import Show

from .vehicle import Fleet, FleetConfig

T1_UTC = 1_800_000_000.0
"""Simulated UTC of take-off in batch runs (the date does not matter, only differences)."""


def run_batch(show: Show, drones: list[int], config: FleetConfig, *, end_margin_s: float = 60.0,
              progress=None) -> dict:
    """Fly the show with `drones` and report.

    Args:
        show: the compiled show.
        drones: drone numbers, from 1.
        config: run configuration (wind, seed, faults, parameters).
        end_margin_s: simulated time after the show's end before stopping (for late landings).
        progress: optional callback(fraction).

    Returns:
        The report dict: {"min_separation_flown_m", "min_separation_pair", "min_separation_t" (the
        closest two airborne drones came, on true positions, with the pair and the show time),
        "min_separation_required_m", "min_separation_planned_m", "failures" (a flown separation below
        `separation_failure`'s limit), "drones": {"3": {"rms_error_m", "max_error_m",
        "max_velocity_error_mps", "events", "final_state", "landed_on_pad", "active_imu"}}, "config": ...,
        "timing": ...}.
    """
    t1 = T1_UTC
    t2 = t1 + show.segments.takeoff_end_s
    fleet = Fleet(show, drones, config, t1, t2)
    t_end = t2 + (show.segments.end_s - show.segments.takeoff_end_s) + end_margin_s
    wall0, cpu0 = time.perf_counter(), time.process_time()
    steps = 0
    total = int((t_end - fleet.t) / fleet.dt_ctrl)
    while fleet.t < t_end:
        fleet.step()
        steps += 1
        if progress is not None and steps % 500 == 0:
            progress(steps / total)
        if steps % 250 == 0 and fleet.t > t2 and fleet.landed_final.all():
            break
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    sim_s = steps * fleet.dt_ctrl
    finals = fleet.final_state()
    out = {}
    for k, num in enumerate(fleet.ids):
        n = fleet.err_n[k]
        pad_dist = float(np.hypot(*(fleet.x[k, 0:2] - fleet.pads[k, 0:2])))
        out[str(int(num))] = {
            "rms_error_m": float(math.sqrt(fleet.err_sq[k] / n)) if n else None,
            "max_error_m": float(fleet.err_max[k]) if n else None,
            "max_velocity_error_mps": float(fleet.verr_max[k]) if n else None,
            "events": fleet.events[k],
            "final_state": finals[k],
            "landed_on_pad": bool(finals[k] == "landed" and pad_dist < 0.5 and fleet.x[k, 2] < 0.05),
            "final_position_m": [round(float(v), 3) for v in fleet.x[k, 0:3]],
            "battery_v": round(float(fleet.voltage[k]), 2),
            "active_imu": int(fleet.active_imu[k]) + 1,
        }
    unsafe = fleet.flown.failure(show.min_separation_m)
    extra = {} if fleet.avoidance is None else {"avoidance": fleet.avoidance.report()}
    return {
        "show": show.name,
        **fleet.flown.report(),
        "min_separation_required_m": show.min_separation_m,
        "min_separation_planned_m": show.validation.closest[0].distance_m if show.validation.closest else None,
        "failures": [unsafe] if unsafe else [],
        "source_sha256": show.source_sha256,
        "drones": out,
        "config": {"wind_mps": config.wind_mps, "seed": config.seed,
                   "faults": [f"{f.drone}:{f.name}@{f.t_s:g}" for f in config.faults], "avoid": config.avoid},
        **extra,
        "timing": {"simulated_s": round(sim_s, 2), "wall_s": round(wall, 3), "cpu_s": round(cpu, 3),
                   "realtime_factor": round(sim_s / wall, 1) if wall > 0 else None,
                   "cpu_per_control_step_us": round(1e6 * cpu / max(steps, 1), 1)},
    }
