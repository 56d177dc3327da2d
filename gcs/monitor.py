"""The fleet health monitor (paper 7.2.5): every update, every drone's state and the fleet's alarms.

One `FleetMonitor.update` turns the registry's last statuses into arrays, adds what only the
ground station can know (each drone against its plan at its own show time, landed on its pad or
not, pairs closer than the show's minimum separation, clocks, radios, drones gone silent),
classifies every drone (`gcs.fleet.classify`, cached per distinct state) and feeds the alarm list.
Everything is vectorised over the fleet so that 1000 drones fit in a few milliseconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from choreography.showfile import Show
from link import _dialect as d

from .alarms import (BRUTE_FORCE_MAX, AlarmBook, Condition, RadioMonitor, RadioState, nearest_and_close_pairs,
                     radio_conditions, separated_since)
from .fleet import (FLAG_NAMES, LANDING_UNPLANNED, MODE_NAMES, OFF_PAD, OFF_PLAN, RED, SEPARATION, YELLOW, FleetRegistry,
                    Health, mode_table)
from .plan import FleetPlan

_M = {name: code for code, name in MODE_NAMES.items()}
_PLAN = mode_table(_M[n] for n in ("takeoff", "rendezvous", "hold", "path"))
_LANDING = mode_table((_M["land"], _M["landed"]))
_GROUND = mode_table((_M["standby"], _M["landed"]))
_FLAG_KINDS = set(FLAG_NAMES.values())
_VALUED = {"off_plan", "silent", "clock", "off_pad"}
"""Conditions whose cause carries the drone's own measured value."""
CLOSEST_EVERY_S = 0.5
"""The fleet's closest pair (the plot's, drawn once a second) is looked for this often beyond
`alarms.BRUTE_FORCE_MAX` airborne drones (the k-d tree's nearest-neighbour query costs twice its
search for the pairs too close, which runs at every update)."""


@dataclass(frozen=True, eq=False)
class Snapshot:
    """The fleet at one update, in drone order (M drones heard)."""

    utc_s: float
    drone: np.ndarray
    """(M,) int drone numbers."""
    p: np.ndarray
    """(M, 3) float64 reported positions, m, show frame."""
    mode: np.ndarray
    """(M,) int mode codes."""
    colour: np.ndarray
    """(M,) int GREEN..GREY."""
    health: list[Health]
    battery: np.ndarray
    """(M,) float64 battery bar, 0..1."""
    battery_v: np.ndarray
    error_m: np.ndarray
    """(M,) float64 the drone's reported distance from its own reference, m."""
    deviation_m: np.ndarray
    """(M,) float64 distance from the compiled plan at its show time, m (NaN when not flying the plan)."""
    age_s: np.ndarray
    """(M,) float64 seconds since heard."""
    show_time_s: np.ndarray | None
    """(M,) float64 each drone's show time by its own clock (None before a take-off was accepted)."""
    radios: list[RadioState]
    closest: tuple[float, int, int] | None
    """(distance m, drone, drone) of the closest airborne pair, or None (fewer than two; or, beyond
    `alarms.BRUTE_FORCE_MAX` airborne drones, not looked for at this update: see CLOSEST_EVERY_S)."""
    raised: list
    """Alarms newly raised at this update."""
    states: list[Health]
    """The distinct states of this update (a fleet of 1000 has a handful)."""
    state_index: np.ndarray
    """(M,) int each drone's state in `states` (`health[k] is states[state_index[k]]`)."""


class FleetMonitor:
    """Health of every drone and the fleet's alarms, one update at a time.

    Args:
        registry: the fleet as heard.
        show: the compiled show.
        n_radios: radio links.
    """

    def __init__(self, registry: FleetRegistry, show: Show, n_radios: int):
        cfg = registry.config
        self.registry = registry
        self.show = show
        self.plan = FleetPlan(show)
        self.alarms = AlarmBook(registry.clock)
        self.radios = RadioMonitor(n_radios, cfg.radio_down_after_s, cfg.radio_window_s, cfg.radio_degraded_loss)
        self._off_since = np.full(show.n_drones, np.nan)
        """Per drone (index drone - 1): clock time it went off-plan, NaN while on it."""
        self._sep_active: set[tuple[int, int]] = set()
        self._closest_at = -1e18
        self._sep_ref: tuple | None = None
        """(the update's drones, airborne indices into them, their positions, closest pair distance m) when
        the closest pair was last found."""
        self._modes_key: tuple | None = None
        """(`registry.mode_changes`, the update's drones) `_modes` was worked out for."""
        self._modes: tuple = ()
        """(flying the plan, not on the ground, landed or None, landing or None) per drone, by mode."""
        self._sep_worst: dict[tuple[int, int], float] = {}
        self.last: Snapshot | None = None
        self._fixed: dict[int, tuple] = {}
        """id(state) -> (state, its drones' numbers as bytes, their conditions) from the last classification."""
        self._last_drone: np.ndarray | None = None
        self._last_keys: np.ndarray | None = None
        self._last_states: tuple = ()
        """The last classification: (colour, states, index, health, fixed conditions, valued conditions)."""

    def _conditions(self, drone: np.ndarray, states: list[Health], index: np.ndarray) -> tuple[dict, list]:
        """The alarm conditions of one classification: one per drone and condition for every warning or
        worse (the pair alarm covers separation), worked out once per distinct state (a fleet of 1000
        has a handful).

        Returns:
            (key -> Condition of the conditions whose words are fixed, [(reason, (K,) indices into the
            update's drones)] of those that carry each drone's measured value, worded at each update).
        """
        fresh: dict[int, tuple] = {}
        found: dict[tuple, Condition] = {}
        valued = []
        for u, h in enumerate(states):
            if h.colour < YELLOW:
                continue
            # A precaution names its cause; the status bits behind it are details, not alarms of their own.
            named = any(r.kind == "precaution" for r in h.reasons)
            kept = [r for r in h.reasons
                    if not (r.severity < YELLOW or r.kind == "separation" or named and r.kind in _FLAG_KINDS)]
            if not kept:
                continue
            ks = np.nonzero(index == u)[0]
            fixed = [r for r in kept if r.kind not in _VALUED]
            if fixed:
                # The same drones in the same state as last time: the same conditions (the common case
                # when a whole fleet shares a warning while others change).
                who = drone[ks].tobytes()
                got = self._fixed.get(id(h))
                if got is None or got[0] is not h or got[1] != who:
                    got = (h, who, {("drone", n, r.kind): Condition(r.severity, n, r.text, r.text)
                                    for r in fixed for n in drone[ks].tolist()})
                found.update(got[2])
                fresh[id(h)] = got
            valued += [(r, ks) for r in kept if r.kind in _VALUED]
        self._fixed = fresh
        return found, valued

    def update(self, link_stats) -> Snapshot:
        """One update: states, alarms, radios.

        Args:
            link_stats: per radio, the receiver's stats (`packets`, `duplicates`, `lost`, `last_heard`).
        """
        reg, cfg, show = self.registry, self.registry.config, self.show
        now, utc = reg.clock.now(), reg.clock.utc()
        radios = self.radios.update(now, link_stats)
        found: dict[tuple, Condition] = radio_conditions(radios)
        if not reg.drones:
            self._sep_active.clear()
            raised = self.alarms.update(found)
            self.last = Snapshot(utc, np.zeros(0, int), np.zeros((0, 3)), np.zeros(0, int), np.zeros(0, int), [],
                                 np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0), None, radios, None,
                                 raised, [], np.zeros(0, int))
            return self.last
        a = reg.arrays()
        drone, mode, p = a["drone"], a["mode"], a["p"]
        # What the modes say, worked out again only when a drone changed mode (or a new one was heard).
        key = self._modes_key
        if key is None or key[0] != reg.mode_changes or key[1] is not drone:
            m8 = mode & 0xFF
            landed, landing = mode == _M["landed"], _LANDING[m8]
            self._modes = (_PLAN[m8], ~_GROUND[m8], landed if landed.any() else None,
                           landing if landing.any() else None)
            self._modes_key = (reg.mode_changes, drone)
        plan_mode, flying_mode, landed, landing = self._modes
        bits = np.zeros(len(drone), dtype=np.int64)
        deviation = np.full(len(drone), np.nan)
        st = None
        if reg.schedule is not None:
            t1, t2 = reg.schedule
            st = np.asarray(show.segments.show_time(a["utc_s"], t1, t2), dtype=float)
            on_plan = plan_mode & (a["age_s"] <= cfg.lost_after_s)
            if on_plan.all():                                       # the usual case in flight: no masks
                deviation = np.linalg.norm(p - self.plan.positions(st, drone), axis=1)
            elif on_plan.any():
                deviation[on_plan] = np.linalg.norm(p[on_plan] - self.plan.positions(st[on_plan], drone[on_plan]), axis=1)
            off = on_plan & (deviation > cfg.off_plan_m)
            idx = drone - 1
            if off.any():
                since = self._off_since[idx]
                self._off_since[idx] = np.where(off, np.where(np.isnan(since), now, since), np.nan)
                bits |= np.where(off & (now - self._off_since[idx] >= cfg.off_plan_for_s - 1e-9), OFF_PLAN, 0)
            else:
                self._off_since[idx] = np.nan                      # the usual case: every drone on its plan
        # Landed away from the pad; landing with no precaution, before the plan's landing, not ordered here.
        if landed is not None:
            home = show.home[drone - 1]
            bits |= np.where(landed & (np.linalg.norm(p[:, :2] - home[:, :2], axis=1) > cfg.pad_tolerance_m), OFF_PAD, 0)
        if landing is not None:
            early = st < show.segments.landing_start_s - 1.0 if st is not None else True
            unplanned = landing & ~(a["flags"] & d.NS_LL_FAILSAFE).astype(bool) & early
            bits |= np.where(unplanned, LANDING_UNPLANNED, 0)
        # Separation, from the telemetry: airborne drones heard now.
        closest = None
        air = (a["age_s"] <= cfg.fresh_s) & flying_mode & (p[:, 2] > 0.5)
        sep_now: set[tuple[int, int]] = set()
        ia = np.nonzero(air)[0]
        if len(ia) >= 2:
            need = show.min_separation_m
            q = p[ia]
            # The closest pair (for the plot) twice a second; between, no pair can have come closer than
            # the minimum while the closest pair then, less the two largest moves since, is beyond it
            # (`separated_since`: a fleet holding its formation); else every pair too close is looked for.
            want = now - self._closest_at >= CLOSEST_EVERY_S
            ref = self._sep_ref
            if (not want and not self._sep_active and len(ia) > BRUTE_FORCE_MAX and ref is not None
                    and ref[0] is drone and np.array_equal(ref[1], ia) and separated_since(ref[2], ref[3], q, need)):
                pairs, nearest = [], None
            else:
                pairs, nearest = nearest_and_close_pairs(q, need, nearest=want)
            if want:
                self._closest_at = now
                self._sep_ref = (drone, ia, q, nearest[2]) if nearest is not None else None
            for i, j, dist in pairs:
                pair = (int(drone[ia[i]]), int(drone[ia[j]]))
                if dist < need - cfg.separation_allowance_m or pair in self._sep_active:
                    sep_now.add(pair)
                    worst = self._sep_worst[pair] = min(self._sep_worst.get(pair, dist), dist)
                    found[("separation",) + pair] = Condition(
                        RED, pair[0], f"drones {pair[0]} and {pair[1]} {dist:.2f} m apart, {need:.2f} m required "
                                      f"(closest {worst:.2f} m)")
                    bits[ia[i]] |= SEPARATION
                    bits[ia[j]] |= SEPARATION
            if nearest is not None:
                i, j, dist = nearest
                closest = (dist, int(drone[ia[i]]), int(drone[ia[j]]))
        for pair in self._sep_active - sep_now:
            self._sep_worst.pop(pair, None)
        self._sep_active = sep_now
        keys = reg.health_keys(a, bits)
        if drone is self._last_drone and np.array_equal(keys, self._last_keys):
            # Every drone in the state it was in at the last update (the usual case): the same
            # classification, and the same conditions but for those that carry a measured value.
            colour, states, index, health, fixed_found, valued = self._last_states
        else:
            colour, states, index = reg.health_states(keys)
            fixed_found, valued = self._conditions(drone, states, index)
            health = [states[i] for i in index.tolist()]
            self._last_drone, self._last_keys = drone, keys
            self._last_states = (colour, states, index, health, fixed_found, valued)
        found.update(fixed_found)
        for r, ks in valued:
            for k in ks.tolist():
                n = int(drone[k])
                if r.kind == "off_plan":
                    cause = f"{deviation[k]:.1f} m off its planned position"
                elif r.kind == "silent":
                    cause = f"silent for {a['age_s'][k]:.0f} s ({r.text.split('(', 1)[1]}"
                elif r.kind == "clock":
                    off = reg.drones[n].clock_offset()
                    cause = (f"clock {off[0] * 1000:+.1f} ms off (measured to +/-{off[1] * 500:.1f} ms)"
                             if off else r.text)
                else:                                                   # off_pad
                    cause = f"landed {np.linalg.norm(p[k, :2] - show.home[n - 1, :2]):.1f} m off its pad"
                found[("drone", n, r.kind)] = Condition(r.severity, n, cause, r.text)
        raised = self.alarms.update(found)
        span = cfg.battery_full_v - cfg.battery_empty_v
        battery = np.minimum(np.maximum((a["battery_v"] - cfg.battery_empty_v) / span, 0.0), 1.0)
        self.last = Snapshot(utc, drone, p, mode, colour, health, battery, a["battery_v"], a["error_m"], deviation,
                             a["age_s"], st, radios, closest, raised, states, index)
        return self.last
