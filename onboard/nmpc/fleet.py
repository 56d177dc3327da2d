"""The NMPC put to work in the show: drones give way to a drone that has left its plan (`--avoid nmpc`).

The compiled show is proven separated, so two drones on their plans need no
avoidance. When a drone leaves its plan (a precaution, a stuck drone, the
operator's hold, a gust that pushed it far off), it broadcasts its predicted trajectory; every drone
that ranks below it (`exchange.passing_rank`: a precaution, a stuck or a held
drone first, then the show's drone order) and whose path comes near that
prediction within the horizon engages its NMPC with the constraint strategy
(soft, so an answer exists even inside the distance) at `min_separation +
margin`. A drone that is itself off its plan also keeps clear of the others'
compiled paths (which every drone knows from the show file, so on-plan
drones send nothing). An engaged drone broadcasts its plan too.

The hook into the autopilot is the 50 Hz cascade's reference: an engaged
drone's position, velocity and acceleration references are its NMPC plan
(a cubic Hermite between the plan's 0.1 s nodes) instead of the compiled
trajectory. Each plan starts where the previous one was at this instant
(so the plan is a smooth trajectory the cascade tracks, wind included,
with its integral action), or from the estimate when the drone is more than
`replan_m` off it. With nobody near any more and the plan back on the
compiled reference, the drone disengages. Plans are solved at 10 Hz on a UTC
grid, every drone at the same instants, each with the others' broadcasts of
the previous tick (the paper's one-step-late exchange).

`FleetAvoidance` serves a `Fleet` (batch: every drone local) or one live
drone, whose neighbours' broadcasts arrive over the link (`receive`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..params import AvoidanceParams, VehicleParams
from .controller import Nmpc
from .exchange import passing_rank
from .model import NmpcParams


@dataclass(frozen=True)
class Broadcast:
    """One drone's predicted trajectory as the others receive it."""

    drone: int
    """Its number, from 1."""
    t0_utc: float
    """When it was made, s (UTC, the tick's instant)."""
    positions: np.ndarray
    """(N, 3) predicted positions at t0 + dt .. t0 + N dt, m, show frame."""
    right_of_way: bool
    """In a precaution or stuck: ranks above every drone on its plan."""
    off_plan: bool = True
    """Its prediction leaves its compiled path by more than `AvoidanceParams.off_plan_m` (an engaged
    drone near its path broadcasts too, but drones on their plans need not avoid it)."""


def advance(positions: np.ndarray, steps: int) -> np.ndarray:
    """A prediction moved `steps` sampling intervals on, its tail extended at its last velocity.

    A negative `steps` is a prediction from a clock ahead of ours (a live neighbour whose emulation
    runs ahead): its first point is held for the instants before it starts.

    Args:
        positions: (N, 3) positions at t0 + dt .. t0 + N dt.
        steps: how many intervals later it is used (-N < steps < N).

    Returns:
        (N, 3) positions at t0 + (steps + 1) dt .. t0 + (steps + N) dt.
    """
    n = len(positions)
    if steps == 0:
        return positions
    if steps < 0:
        return np.concatenate([np.repeat(positions[:1], -steps, axis=0), positions])[:n]
    last_v = positions[-1] - positions[-2] if n > 1 else np.zeros(3)
    tail = positions[-1] + np.arange(1, steps + 1)[:, None] * last_v
    return np.concatenate([positions[steps:], tail])[:n]


def hermite(p0, v0, p1, v1, s: float, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cubic Hermite between two plan nodes: position, velocity and acceleration at fraction s.

    Args:
        p0, v0: (..., 3) position and velocity at the first node.
        p1, v1: (..., 3) at the second.
        s: fraction of the interval, 0..1.
        h: the interval, s.

    Returns:
        (p, v, a), each (..., 3).
    """
    s2, s3 = s * s, s * s * s
    p = (2 * s3 - 3 * s2 + 1) * p0 + (s3 - 2 * s2 + s) * h * v0 + (-2 * s3 + 3 * s2) * p1 + (s3 - s2) * h * v1
    v = ((6 * s2 - 6 * s) * p0 + (3 * s2 - 4 * s + 1) * h * v0 + (-6 * s2 + 6 * s) * p1 + (3 * s2 - 2 * s) * h * v1) / h
    a = ((12 * s - 6) * p0 + (6 * s - 4) * h * v0 + (-12 * s + 6) * p1 + (6 * s - 2) * h * v1) / (h * h)
    return p, v, a


def show_paths(show, numbers: list[int]) -> Callable[[np.ndarray], dict[int, np.ndarray]]:
    """The compiled paths of some drones, for a live drone's `FleetAvoidance.remote`.

    Args:
        show: the compiled show (a `choreography.showfile.Show`).
        numbers: drone numbers, from 1.

    Returns:
        A function of show times (H,) giving {number: (H, 3) positions, m, show frame}.
    """
    from ..reference import FleetReference

    ref = FleetReference(show, np.asarray(numbers, dtype=int) - 1)

    def at(times: np.ndarray) -> dict[int, np.ndarray]:
        out = np.stack([ref.evaluate(np.full(len(numbers), t))[0] for t in np.asarray(times, dtype=float)], axis=1)
        return {num: out[k] for k, num in enumerate(numbers)}

    return at


class FleetAvoidance:
    """Avoidance for the drones of one `Fleet`: who engages, their NMPCs, their plans, the broadcasts.

    Args:
        numbers: (n,) the local drones' numbers.
        min_separation_m: the show's `safety.min_separation`.
        params: margins, thresholds and solver.
        vehicle: the prediction model's parameters.
        remote: a reference for the drones that are not local (a live drone's neighbours): their
            compiled paths, evaluated at the local show time; None in batch (every drone is local).
    """

    def __init__(self, numbers: np.ndarray, min_separation_m: float, params: AvoidanceParams, vehicle: VehicleParams,
                 remote=None):
        self.numbers = np.asarray(numbers, dtype=int)
        self.params = params
        self.vehicle = vehicle
        self.remote = remote
        self.nmpc = NmpcParams(horizon=params.horizon, dt_s=params.dt_s,
                               safety_distance_m=min_separation_m + params.margin_m,
                               constraint_margin_m=params.sampling_margin_m, disturbance_gain=0.0,
                               floor_m=params.floor_m, max_iter=params.max_iter, mu_strategy="adaptive")
        self.distance_m = self.nmpc.safety_distance_m + self.nmpc.constraint_margin_m
        """The constraint's distance: min_separation + margin + the sampling margin."""
        n, h = len(self.numbers), params.horizon
        self.engaged = np.zeros(n, dtype=bool)
        self.plan_x = np.zeros((n, h + 1, 8))
        self.plan_u = np.zeros((n, h, 3))
        self.plan_t0 = np.full(n, -math.inf)
        self.quiet = np.zeros(n, dtype=int)
        self.neighbours: list[list[int]] = [[] for _ in range(n)]
        """Per drone, the numbers it gave way to at the last tick."""
        self.seen: dict[int, Broadcast] = {}
        """The broadcasts of the previous tick (local) and the latest received (remote), by drone."""
        self.outbox: list[Broadcast] = []
        """This tick's broadcasts, sent at the end of the tick."""
        self._ctrls: dict[int, Nmpc] = {}
        # Statistics for the report.
        self.engaged_ticks = np.zeros(n, dtype=int)
        self.solves = 0
        self.failures = 0
        self.cpu_s = 0.0
        self.cpu_max_s = 0.0
        self.max_violation = 0.0
        self.events: list[tuple[float, int, str]] = []
        """(utc, drone, text): engagements and releases."""

    # ------------------------------------------------------------------ the exchange

    def receive(self, b: Broadcast) -> None:
        """A neighbour's broadcast from the link (live drones); a newer one replaces the older."""
        old = self.seen.get(b.drone)
        if old is None or b.t0_utc >= old.t0_utc:
            self.seen[b.drone] = b

    def _visible(self, t: float) -> dict[int, np.ndarray]:
        """Broadcasts usable at tick t, moved to t + dt .. t + N dt; stale ones (a horizon old) dropped."""
        dt, out = self.params.dt_s, {}
        for num, b in list(self.seen.items()):
            steps = int(round((t - b.t0_utc) / dt))
            if -self.params.horizon < steps < self.params.horizon:
                out[num] = advance(b.positions, steps)
            elif steps >= self.params.horizon:
                del self.seen[num]
        return out

    # ------------------------------------------------------------------ one tick

    def tick(self, t: float, p_est: np.ndarray, v_est: np.ndarray, att: np.ndarray, ahead: Callable[[], np.ndarray],
             ref_now: tuple[np.ndarray, np.ndarray, np.ndarray], eligible: np.ndarray, right_of_way: np.ndarray,
             airborne: np.ndarray, watch: np.ndarray | None = None, show_time_s: float | None = None) -> None:
        """Decide who gives way, solve their NMPCs, and prepare the broadcasts.

        Args:
            t: the tick's UTC, s (on the 0.1 s grid).
            p_est, v_est: (n, 3) estimated positions and velocities, show frame.
            att: (n, 2) roll and pitch the drones fly now (their last commands), rad.
            ahead: gives (n, N, 6), each drone's own reference [p, v] at t + dt .. t + N dt (its plan
                as compiled, its precaution's route, the hold point of a stuck drone); called only when
                some drone is off its plan or engaged.
            ref_now: (p, v, a) the references now, each (n, 3).
            eligible: (n,) bool, may give way (flying its compiled path, not in a precaution, not stuck).
            right_of_way: (n,) bool, in a precaution or stuck.
            airborne: (n,) bool, in the air (only airborne drones are avoided).
            watch: (n,) bool, its tracking error can make it off its plan (formation flight; default all).
            show_time_s: the local show time (for the remote drones' compiled paths).
        """
        pr, dt, n = self.params, self.params.dt_s, len(self.numbers)
        h = pr.horizon
        tau = dt * np.arange(1, h + 1)
        err = p_est - ref_now[0]
        watch = np.ones(n, dtype=bool) if watch is None else watch
        strayed = watch & (np.linalg.norm(err, axis=1) > pr.off_plan_m)
        visible = self._visible(t)
        loose = [o for o, b in visible.items() if self.seen[o].off_plan]
        if not (pr.always or loose or self.engaged.any() or (airborne & (right_of_way | strayed)).any()):
            self.outbox = []                     # everyone on the plan the show proved: nothing to do
            return
        ahead = ahead()
        # An on-plan drone's prediction: its reference ahead, its tracking error fading as the cascade's does;
        # an engaged drone's: its plan one step on. Off its plan: either further than off_plan_m from it.
        pred = ahead[:, :, 0:3] + err[:, None, :] * np.exp(-tau / pr.tracking_time_s)[None, :, None]
        for k in np.nonzero(self.engaged)[0]:
            pred[k] = advance(self.plan_x[k, 1:, 0:3], 1)
        dev = np.linalg.norm(pred - ahead[:, :, 0:3], axis=2).max(axis=1)
        off = airborne & (right_of_way | strayed | (self.engaged & (dev > pr.off_plan_m)))
        compiled: dict[int, np.ndarray] | None = None
        reach = self.distance_m + pr.activation_m
        for k in range(n):
            num = int(self.numbers[k])
            if not (eligible[k] and airborne[k]):
                if self.engaged[k]:
                    self._release(k, t, "left the show path")
                continue
            wide = bool(off[k])
            cands = {o: visible[o] for o in (visible if wide else loose) if o != num}
            if wide:
                # Off its plan: clear of the others' compiled paths too (they broadcast nothing).
                if compiled is None:
                    compiled = self._compiled(ahead, airborne, off, show_time_s)
                cands.update({o: q for o, q in compiled.items() if o != num and o not in cands})
            others = list(cands)
            way = np.array([o in visible and self.seen[o].right_of_way for o in others], dtype=bool)
            rank = passing_rank(np.concatenate([[False], way]), np.array([num] + others, dtype=int))
            near = []
            for j, o in enumerate(others):
                if rank[j + 1] > rank[0]:                                  # o has the right of way over us
                    d = float(np.linalg.norm(cands[o] - pred[k], axis=1).min())
                    if d < reach:
                        near.append((d, o, cands[o]))
            near.sort(key=lambda e: e[0])
            near = near[:pr.slots]
            if near or self.engaged[k] or pr.always:
                self._solve(k, t, p_est[k], v_est[k], att[k], ahead[k], ref_now, near)
        # Broadcasts: engaged drones their plans, drones off their plans their predictions.
        self.outbox = []
        for k in range(n):
            if airborne[k] and (self.engaged[k] or off[k]):
                q = self.plan_x[k, 1:, 0:3] if self.engaged[k] else pred[k]
                moved = float(np.linalg.norm(q - ahead[k, :, 0:3], axis=1).max()) > pr.off_plan_m
                self.outbox.append(Broadcast(int(self.numbers[k]), t, q.copy(), bool(right_of_way[k]),
                                             bool(right_of_way[k] or off[k] or moved)))
        self.engaged_ticks += self.engaged

    def _compiled(self, ahead: np.ndarray, airborne: np.ndarray, off: np.ndarray, show_time_s: float | None
                  ) -> dict[int, np.ndarray]:
        """The compiled paths ahead of the drones on their plans: local ones, and remote ones when known."""
        out = {int(self.numbers[k]): ahead[k, :, 0:3] for k in range(len(self.numbers)) if airborne[k] and not off[k]}
        if self.remote is not None and show_time_s is not None:
            tau = self.params.dt_s * np.arange(1, self.params.horizon + 1)
            for num, q in self.remote(show_time_s + tau).items():
                out.setdefault(num, q)
        return out

    def end_tick(self) -> None:
        """This tick's local broadcasts become what every drone sees at the next tick."""
        local = {int(n) for n in self.numbers}
        self.seen = {k: v for k, v in self.seen.items() if k not in local}
        for b in self.outbox:
            self.seen[b.drone] = b

    def prepare(self) -> None:
        """Build every local drone's NMPC now (a live drone: not in the tick it first has to give way)."""
        for k in range(len(self.numbers)):
            self._ctrl(k)

    def _ctrl(self, k: int) -> Nmpc:
        if k not in self._ctrls:
            self._ctrls[k] = Nmpc("constraint", self.vehicle, self.nmpc, self.params.slots, soft=True,
                                  solver=self.params.solver, penalty=self.params.penalty)
        return self._ctrls[k]

    def _solve(self, k: int, t: float, p_est, v_est, att, ahead_k, ref_now, near) -> None:
        pr, dt = self.params, self.params.dt_s
        ctrl = self._ctrl(k)
        p_ref, v_ref, a_ref = (r[k] for r in ref_now)
        start_from_plan = self.engaged[k] and abs(t - self.plan_t0[k] - dt) < 1e-3 * dt
        if start_from_plan and np.linalg.norm(self.plan_x[k, 1, 0:3] - p_est) <= pr.replan_m:
            x0, u_prev = self.plan_x[k, 1].copy(), self.plan_u[k, 0].copy()
        else:
            # Engaging (or re-anchoring): from the reference when the drone is on it, else from the estimate.
            from ..rpt import invert

            on_ref = np.linalg.norm(p_est - p_ref) <= pr.replan_m
            pos, vel = (p_ref, v_ref) if on_ref else (p_est, v_est)
            u_prev = invert((a_ref if on_ref else np.zeros(3))[None], self.vehicle)[0]
            attitude = (u_prev[1:3] * np.asarray(self.vehicle.attitude_gain)) if on_ref else att
            x0 = np.concatenate([pos, vel, attitude])
            ctrl.reset()
            if not self.engaged[k]:
                others = ", ".join(str(o) for _, o, _ in near)
                self.events.append((t, int(self.numbers[k]),
                                    f"gives way to drone(s) {others}" if near else "flies its NMPC plan"))
            self.engaged[k] = True
            self.quiet[k] = 0
        nb = np.stack([q for _, _, q in near]) if near else None
        plan = ctrl.solve(x0, u_prev, ahead_k, nb)
        self.solves += 1
        self.failures += not plan.success
        self.cpu_s += plan.cpu_s
        self.cpu_max_s = max(self.cpu_max_s, plan.cpu_s)
        self.max_violation = max(self.max_violation, plan.violation)
        self.plan_x[k], self.plan_u[k], self.plan_t0[k] = plan.x, plan.inputs, t
        self.neighbours[k] = [o for _, o, _ in near]
        if near:
            self.quiet[k] = 0
            return
        self.quiet[k] += 1
        back = (np.linalg.norm(plan.x[0, 0:3] - p_ref) < pr.rejoin_m
                and np.linalg.norm(plan.x[0, 3:6] - v_ref) < pr.rejoin_m)
        if self.quiet[k] * dt >= pr.release_s and back and not pr.always:
            self._release(k, t, "back on its path")

    def _release(self, k: int, t: float, why: str) -> None:
        self.engaged[k] = False
        self.quiet[k] = 0
        self.neighbours[k] = []
        self.events.append((t, int(self.numbers[k]), why))

    # ------------------------------------------------------------------ the cascade's reference

    def reference(self, t: float, p_ref: np.ndarray, v_ref: np.ndarray, a_ref: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The references the cascade tracks at time t: engaged drones follow their plans.

        Args:
            t: UTC, s.
            p_ref, v_ref, a_ref: (n, 3) the references otherwise.

        Returns:
            (p, v, a), each (n, 3).
        """
        if not self.engaged.any():
            return p_ref, v_ref, a_ref
        dt = self.params.dt_s
        p, v, a = p_ref.copy(), v_ref.copy(), a_ref.copy()
        for k in np.nonzero(self.engaged)[0]:
            tau = min(max(t - self.plan_t0[k], 0.0), dt * self.params.horizon - 1e-9)
            i = int(tau // dt)
            s = (tau - i * dt) / dt
            x0, x1 = self.plan_x[k, i], self.plan_x[k, i + 1]
            p[k], v[k], a[k] = hermite(x0[0:3], x0[3:6], x1[0:3], x1[3:6], s, dt)
        return p, v, a

    def report(self) -> dict:
        """Statistics for the run report: time engaged per drone, solves, CPU, failures, events."""
        return {"engaged_s": {str(int(n)): round(float(c) * self.params.dt_s, 2)
                              for n, c in zip(self.numbers, self.engaged_ticks) if c},
                "solves": self.solves, "solver_failures": self.failures,
                "cpu_per_solve_ms": round(1e3 * self.cpu_s / self.solves, 3) if self.solves else None,
                "cpu_max_ms": round(1e3 * self.cpu_max_s, 2) if self.solves else None,
                "max_violation_m2": round(self.max_violation, 6),
                "constraint_distance_m": round(self.distance_m, 3),
                "events": [{"utc": round(t, 2), "drone": d, "what": w} for t, d, w in self.events]}
