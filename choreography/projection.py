"""Coordinate projection (paper section 4.4): paths planned in a frame of their own.

- :func:`polar_rate_limits`: for motion along a polar curve (a circle, a
  spiral), the limits on the angle theta(t) that keep the vehicle's speed,
  acceleration and jerk limits. For p(theta) with |dp/dtheta| <= L1,
  |d2p/dtheta2| <= L2, |d3p/dtheta3| <= L3 the chain rule gives

      v = w L1,   |a| <= alpha L1 + w^2 L2,   |j| <= zeta L1 + 3 w alpha L2 + w^3 L3

  (w, alpha, zeta the angle's rate, acceleration and jerk); the limits below
  split each budget between its terms, so every bound holds by the triangle
  inequality.
- :func:`follow_polyline`: the paper's line-segment following: in a frame
  W_i whose x axis points from waypoint i to i+1, steer x to the segment
  length and y, z to 0, each segment a time-synchronised jerk-limited TPBVP
  from the current state, passing intermediate waypoints at a set speed.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.interpolate import PPoly

from .source import VehicleLimits
from .trajectories import plan_point_to_point


def polar_rate_limits(r_max: float, dr_dtheta: float, dz_dtheta: float, limits: VehicleLimits,
                      axis: tuple[float, float, float] | np.ndarray = (0.0, 0.0, 1.0)) -> tuple[float, float, float]:
    """Angular rate, acceleration and jerk limits for motion on a polar curve.

    The curve is r(theta) = r0 + b theta around `axis` with a rise of c per
    radian along it (a circle: b = c = 0), for every drone with r <= r_max.
    Its tangent dp/dtheta = b e_r + r e_t + c axis: the in-plane part
    b e_r + r e_t has length sqrt(r^2 + b^2) and lies in the plane normal to
    the axis, whose vectors tilt at most s = sqrt(1 - axis_z^2) out of the
    horizontal. So, with w the angular rate,

        |v_z| <= w (sqrt(r^2 + b^2) s + c |axis_z|),
        |v_xy| <= w (sqrt(r^2 + b^2) + c s),

    bounds attained by some drone of a turning circle: a Ferris wheel (axis
    horizontal, s = 1) climbs and descends at its full rim speed, so its rate
    is set by min(climb, descent) / r, not by the horizontal limit. Both
    climb and descent bound the rate, since a turning formation does both.

    Args:
        r_max: largest distance from the axis during the motion, m.
        dr_dtheta: b, radial growth per radian, m/rad.
        dz_dtheta: c, rise along the axis per radian, m/rad.
        limits: vehicle limits.
        axis: unit axis of the rotation in the show frame (default vertical).

    Returns:
        (omega rad/s, alpha rad/s^2, zeta rad/s^3).
    """
    b, c = abs(dr_dtheta), abs(dz_dtheta)
    ax = np.asarray(axis, dtype=float)
    ax = ax / np.linalg.norm(ax)
    az = min(abs(float(ax[2])), 1.0)
    tilt = math.sqrt(max(1.0 - az * az, 0.0))
    plane = math.hypot(r_max, b)
    l1_xy = plane + c * tilt
    l1_z = plane * tilt + c * az
    l1 = math.sqrt(r_max ** 2 + b * b + c * c)
    l2 = r_max + 2 * b          # |d2p/dtheta2| of an Archimedean spiral: |(r'' - r) e_r + 2 r' e_t|
    l3 = r_max + 3 * b
    climb = min(limits.max_speed_up, limits.max_speed_down)
    omega = min(limits.max_speed_xy / max(l1_xy, 1e-9), climb / l1_z if l1_z > 1e-12 else math.inf,
                math.sqrt(limits.max_accel / (2 * max(l2, 1e-9))),
                (limits.max_jerk / (3 * max(l3, 1e-9))) ** (1 / 3))
    alpha = min(limits.max_accel / (2 * max(l1, 1e-9)),
                limits.max_jerk / (3 * 3 * max(omega * l2, 1e-9)))
    zeta = limits.max_jerk / (3 * max(l1, 1e-9))
    return omega, alpha, zeta


def follow_polyline(waypoints: np.ndarray, limits: VehicleLimits, pass_speed: float = 0.0) -> PPoly:
    """Fly a polyline segment by segment in each segment's own frame (paper Fig. 12).

    Args:
        waypoints: (W, 3) float64, m, W >= 2.
        limits: vehicle limits.
        pass_speed: speed through intermediate waypoints along the outgoing
            segment, m/s (0 stops at each); at most 90% of the frame-safe speed
            limit (the smallest speed limit / sqrt 2), so there is room to steer.

    Returns:
        Position PPoly from rest at the first waypoint to rest at the last.
    """
    wp = np.asarray(waypoints, dtype=float)
    local = _isotropic(limits)
    pass_speed = min(pass_speed, 0.9 * local.max_speed_xy)
    p, v, a = wp[0].copy(), np.zeros(3), np.zeros(3)
    breaks = [0.0]
    coeffs = []
    t = 0.0
    for i in range(len(wp) - 1):
        x_axis = wp[i + 1] - wp[i]
        length = float(np.linalg.norm(x_axis))
        if length == 0:
            continue
        x_axis /= length
        frame = _frame(x_axis)                   # rows: x, y, z of W_i in the show frame
        last = i == len(wp) - 2
        nxt = wp[i + 2] - wp[i + 1] if not last else np.zeros(3)
        n_len = float(np.linalg.norm(nxt))
        v_target = np.zeros(3) if last or n_len == 0 else pass_speed * nxt / n_len
        # In W_i: start at (p - WP_i) R^T, target x = length, y = z = 0 (steer onto the segment).
        lp, lv, la = frame @ (p - wp[i]), frame @ v, frame @ a
        lt = frame @ v_target
        b, c = plan_point_to_point(lp, lv, la, np.array([length, 0.0, 0.0]), lt, local)
        # Back to the show frame: the polynomial is linear in its coefficients.
        world = np.einsum("okj,jm->okm", c, frame)
        world[-1] += wp[i]
        coeffs.append(world)
        breaks.extend(t + b[1:])
        t += b[-1]
        pp = PPoly(world, b)
        p, v, a = pp(b[-1]), pp.derivative(1)(b[-1]), pp.derivative(2)(b[-1])
    return PPoly(np.concatenate(coeffs, axis=1), np.array(breaks))


def _isotropic(limits: VehicleLimits) -> VehicleLimits:
    """Limits that hold in any rotated frame.

    The TPBVP bounds the local horizontal norm and the local vertical speed
    separately, so their 3-D norm can reach sqrt(2) times each: both get the
    smallest speed limit divided by sqrt(2), which then bounds every world
    component (horizontal, climb, descent) too.
    """
    v = min(limits.max_speed_xy, limits.max_speed_up, limits.max_speed_down) / math.sqrt(2.0)
    return VehicleLimits(v, v, v, limits.max_accel, limits.max_jerk, limits.endurance_s)


def _frame(x_axis: np.ndarray) -> np.ndarray:
    helper = np.array([0.0, 0.0, 1.0]) if abs(x_axis[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    y_axis = np.cross(helper, x_axis)
    y_axis /= np.linalg.norm(y_axis)
    z_axis = np.cross(x_axis, y_axis)
    return np.vstack([x_axis, y_axis, z_axis])
