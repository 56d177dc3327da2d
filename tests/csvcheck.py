"""An independent check of exported per-drone CSV files.

Reads only `drone_NN.csv` files and the limits given to it (nothing from the
compiler or the show model), as a separate program would: minimum separation
over the samples, speed, acceleration and jerk against the limits (jerk by
finite differences of the acceleration column), altitude between the first
and last time a drone is above the minimum, and containment in the zone.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

HEADER = "t,x,y,z,vx,vy,vz,ax,ay,az,r,g,b"


@dataclass(frozen=True)
class Limits:
    min_separation: float
    max_speed_xy: float
    max_speed_up: float
    max_speed_down: float
    max_accel: float
    max_jerk: float
    min_altitude: float
    zone: tuple[float, float, float]


def load(directory: Path) -> tuple[np.ndarray, np.ndarray]:
    """(t (T,), data (N, T, 13)) from every drone_*.csv, checking the header and the time base."""
    files = sorted(Path(directory).glob("drone_*.csv"))
    assert files, "no drone_*.csv files"
    data = []
    for f in files:
        with open(f) as fh:
            assert fh.readline().strip() == HEADER, f"{f.name}: wrong header"
        data.append(np.loadtxt(f, delimiter=",", skiprows=1))
    arr = np.stack(data)
    assert np.allclose(arr[:, :, 0], arr[0:1, :, 0]), "drones sampled at different times"
    return arr[0, :, 0], arr


def violations(directory: Path, lim: Limits, tol: float = 1e-3) -> list[str]:
    """Every failed check, one line each (empty when the show passes)."""
    t, d = load(directory)
    out = []
    pos, vel, acc = d[:, :, 1:4], d[:, :, 4:7], d[:, :, 7:10]
    n = len(d)
    i, j = np.triu_indices(n, 1)
    for k0 in range(0, len(t), 500):
        sl = slice(k0, k0 + 500)
        dist = np.linalg.norm(pos[i, sl] - pos[j, sl], axis=-1)
        if dist.size and dist.min() < lim.min_separation - tol:
            a, k = np.unravel_index(np.argmin(dist), dist.shape)
            out.append(f"separation {dist.min():.3f} m between drones {i[a] + 1} and {j[a] + 1} at t={t[k0 + k]:.2f}")
            break
    sxy = np.hypot(vel[..., 0], vel[..., 1])
    checks = [("speed_xy", sxy.max(), lim.max_speed_xy), ("climb", vel[..., 2].max(), lim.max_speed_up),
              ("descent", (-vel[..., 2]).max(), lim.max_speed_down),
              ("accel", np.linalg.norm(acc, axis=-1).max(), lim.max_accel)]
    dt = np.diff(t)
    jerk = np.linalg.norm(np.diff(acc, axis=1), axis=-1) / dt[None, :]
    checks.append(("jerk", jerk.max(), lim.max_jerk))
    fd_speed = np.linalg.norm(np.diff(pos, axis=1), axis=-1) / dt[None, :]
    checks.append(("finite-difference speed", fd_speed.max(), np.hypot(lim.max_speed_xy, lim.max_speed_up)))
    for name, value, limit in checks:
        if value > limit * (1 + 1e-4) + tol:
            out.append(f"{name} {value:.4f} exceeds {limit}")
    for k in range(n):
        z = pos[k, :, 2]
        above = np.nonzero(z >= lim.min_altitude - tol)[0]
        if len(above) and z[above[0]:above[-1] + 1].min() < lim.min_altitude - tol:
            out.append(f"drone {k + 1}: dips below {lim.min_altitude} m mid-show")
    half = np.array(lim.zone) / 2
    if (np.abs(pos[..., 0]).max() > half[0] + tol or np.abs(pos[..., 1]).max() > half[1] + tol
            or pos[..., 2].max() > lim.zone[2] + tol or pos[..., 2].min() < -tol):
        out.append("a drone leaves the performance zone")
    return out
