"""A scripted fleet for dashboard tests and the page benchmark: statuses from the plan, faults on demand.

Every call of `step()` hands the ground station's registry one NS_FLEET_STATUS per drone (as the
link would), each drone at its planned position for the show time and in the mode the plan has
then, unless `override` says otherwise (a mode, status bits, an offset from the plan, silence).
Commands are not answered: tests that need drones' answers fly `onboard.live.LiveDrone`s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from link import _dialect as d


@dataclass
class Override:
    """What one drone does instead of the plan."""

    mode: int | None = None
    flags: int = 0
    """Extra status bits."""
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    near: int | None = None
    """Fly at this drone's planned position (plus `offset_m`) instead of its own."""
    silent: bool = False
    battery_mv: int | None = None


class ScriptedFleet:
    """Statuses for every drone of a show from its plan.

    Args:
        gs: the ground station (its registry and clock).
        drones: how many of the show's drones report (default all).
    """

    def __init__(self, gs, drones: int | None = None):
        self.gs = gs
        self.n = drones or gs.show.n_drones
        self.override: dict[int, Override] = {}
        self._hash = list(bytes.fromhex(gs.show.source_sha256)[:8])
        self._nums = np.arange(1, self.n + 1)

    def step(self) -> None:
        """One status per drone, now."""
        gs, show = self.gs, self.gs.show
        utc = gs.clock.utc()
        sched = gs.registry.schedule
        if sched is None:
            st = np.full(self.n, -1.0)
            p = show.home[: self.n].copy()
        else:
            st = np.full(self.n, float(show.segments.show_time(utc, *sched)))
            p = gs.monitor.plan.positions(st, self._nums)
        seg = show.segments
        for k in range(self.n):
            n = k + 1
            o = self.override.get(n, Override())
            if o.silent:
                continue
            if sched is None or st[k] < 0:
                mode = d.NS_MODE_STANDBY
            elif st[k] < seg.takeoff_end_s:
                mode = d.NS_MODE_TAKEOFF
            elif st[k] < seg.show_end_s:
                mode = d.NS_MODE_PATH
            elif st[k] < seg.landing_start_s:
                mode = d.NS_MODE_RETURN_HOME
            elif st[k] < seg.end_s:
                mode = d.NS_MODE_LAND
            else:
                mode = d.NS_MODE_LANDED
            mode = o.mode if o.mode is not None else mode
            airborne = mode not in (d.NS_MODE_STANDBY, d.NS_MODE_LANDED)
            flags = d.NS_LL_PREFLIGHT_OK | (d.NS_LL_ARMED if airborne else 0) | o.flags
            q = p[o.near - 1 if o.near is not None else k] + np.array(o.offset_m)
            gs.registry.on_status(n, d.MAVLink_ns_fleet_status_message(
                int(utc * 1000), int(q[0] * 1000), int(q[1] * 1000), int(q[2] * 1000), 0, 0xABCDEF01, flags, 0,
                o.battery_mv or 24200 - 3 * n, 30, mode, 18, d.GPS_FIX_TYPE_RTK_FIXED, 0, self._hash, 0, 0, 0))
