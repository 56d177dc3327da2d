"""Alarms: what needs the operator, kept in a list, toasted once, cleared when the cause is gone.

An alarm is a condition with an identity (`key`: the drone and the kind of condition, a pair of
drones for a separation, a radio), a severity (the dashboard's colours: red is a precaution or a
breach of the show's safety, yellow a warning), the cause in words and when it was raised. The
`AlarmBook` takes the set of conditions found at each update: a new one is raised (and toasted), a
known one keeps its time (its measured value may grow worse), a gone one is cleared after
`CLEAR_AFTER_S` (so a value wavering on a threshold does not flap) and stays in the list, greyed,
until the list is full. Planned phases and the operator's own orders are never alarms: the health
rules (`gcs.fleet.classify`) give them blue reasons, which are not passed here.

The ground station's own checks live here too: radios (`RadioMonitor`: down, or degraded by loss
over a window) and separation (`close_pairs`: every pair of airborne drones closer than the
show's `safety.min_separation`, from their telemetry).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .fleet import RED, YELLOW

CLEAR_AFTER_S = 1.0
"""A condition absent this long clears its alarm."""
KEEP = 200
"""Alarms kept in the list (active ones always; the oldest cleared ones go first)."""
BRUTE_FORCE_MAX = 64
"""Up to this many airborne drones the separation check compares every pair directly (no k-d tree)."""
MAX_TOASTS = 3
"""Toasts one update may raise; more new alarms are summed up in the last."""


@dataclass
class Alarm:
    """One alarm of the list."""

    key: tuple
    """Identity: ("drone", n, kind), ("separation", a, b), ("radio", i), ..."""
    severity: int
    """YELLOW or RED."""
    drone: int | None
    """The drone it concerns (the first of a pair), or None for the fleet."""
    cause: str
    """The cause in words, without the drone: `GPS lost: safety descending`."""
    raised_utc: float
    cleared_utc: float | None = None
    acknowledged: bool = False
    absent_since: float | None = None
    """Clock time the condition was last found missing (None while it holds)."""
    group: str = ""
    """The cause without its value, for grouping toasts."""

    @property
    def active(self) -> bool:
        """Not cleared yet."""
        return self.cleared_utc is None

    @property
    def text(self) -> str:
        """`drone 7: GPS lost: safety descending`, or the fleet-level cause alone."""
        return f"drone {self.drone}: {self.cause}" if self.key[0] == "drone" else self.cause


@dataclass(frozen=True)
class Condition:
    """A condition found at one update."""

    severity: int
    drone: int | None
    cause: str
    group: str | None = None
    """What toasts group by (default the cause): the cause without its measured value."""


class AlarmBook:
    """The alarm list.

    Args:
        clock: `now()` for clearing delays and `utc()` for the times shown.
    """

    def __init__(self, clock):
        self.clock = clock
        self._alarms: dict[tuple, Alarm] = {}
        self._cleared: deque[Alarm] = deque()
        self.version = 0
        """Counts the changes to the list (raised, worse, reworded, cleared, acknowledged): the board
        redraws the list only when it moved."""

    def update(self, found: dict[tuple, Condition]) -> list[Alarm]:
        """Take the conditions found now; returns the alarms newly raised (or made more severe).

        Args:
            found: key -> condition, every condition that holds now.
        """
        now, utc = self.clock.now(), self.clock.utc()
        raised = []
        for key, c in found.items():
            a = self._alarms.get(key)
            if a is None:
                a = self._alarms[key] = Alarm(key, c.severity, c.drone, c.cause, utc, group=c.group or c.cause)
                raised.append(a)
                self.version += 1
                continue
            a.absent_since = None
            if a.cause != c.cause:
                a.cause = c.cause                         # a measured value may have grown worse
                self.version += 1
            if c.severity > a.severity:
                a.severity, a.acknowledged = c.severity, False
                raised.append(a)
                self.version += 1
        for key, a in list(self._alarms.items()):
            if key in found:
                continue
            if a.absent_since is None:
                a.absent_since = now
            elif now - a.absent_since >= CLEAR_AFTER_S:
                a.cleared_utc = utc
                del self._alarms[key]
                self._cleared.append(a)
                self.version += 1
        while len(self._alarms) + len(self._cleared) > KEEP and self._cleared:
            self._cleared.popleft()
        return raised

    def active(self) -> list[Alarm]:
        """Active alarms, most severe first, then newest first."""
        return sorted(self._alarms.values(), key=lambda a: (-a.severity, -a.raised_utc))

    def listing(self) -> list[Alarm]:
        """The whole list: active alarms (most severe, newest first), then the cleared ones, newest first."""
        return self.active() + sorted(self._cleared, key=lambda a: -(a.cleared_utc or 0.0))

    def acknowledge(self) -> int:
        """Mark every active alarm seen; returns how many were not yet."""
        n = 0
        for a in self._alarms.values():
            n += not a.acknowledged
            a.acknowledged = True
        self.version += n > 0
        return n


def toasts(raised: list[Alarm]) -> list[tuple[int, str, str]]:
    """Group newly raised alarms into at most MAX_TOASTS toasts (most severe first).

    Alarms of the same severity and cause become one toast naming the drones; past MAX_TOASTS groups
    the last toast counts the rest (the list has them all).

    Returns:
        (severity, title, body) per toast.
    """
    groups: dict[tuple[int, str], list[Alarm]] = {}
    for a in sorted(raised, key=lambda a: (-a.severity, a.drone or 0)):
        groups.setdefault((a.severity, a.group if a.key[0] == "drone" else a.text), []).append(a)
    out = []
    items = list(groups.items())
    for i, ((sev, cause), alarms) in enumerate(items):
        if i == MAX_TOASTS - 1 and len(items) > MAX_TOASTS:
            rest = sum(len(g) for _, g in items[i:])
            out.append((sev, f"{rest} more alarms", "; ".join(c for (_, c), _ in items[i:i + 3]) + " ... (see the list)"))
            break
        drones = sorted(a.drone for a in alarms if a.drone is not None and a.key[0] == "drone")
        if not drones:
            out.append((sev, cause, ""))
        elif len(drones) == 1:
            out.append((sev, f"drone {drones[0]}", cause))
        else:
            shown = ", ".join(map(str, drones[:10])) + (f" and {len(drones) - 10} more" if len(drones) > 10 else "")
            out.append((sev, f"{len(drones)} drones: {cause}", f"drones {shown}"))
    return out


def close_pairs(p: np.ndarray, r_m: float) -> list[tuple[int, int, float]]:
    """Every pair of points closer than r_m.

    Args:
        p: (M, 3) float64 positions, m.
        r_m: distance, m.

    Returns:
        (i, j, distance m) with i < j, indices into p, closest first.
    """
    return nearest_and_close_pairs(p, r_m)[0]


@lru_cache(maxsize=BRUTE_FORCE_MAX + 1)
def _upper(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(i, j) of every pair i < j of n points (memoised: the airborne count changes rarely; never mutated)."""
    return np.triu_indices(n, 1)


def nearest_and_close_pairs(p: np.ndarray, r_m: float,
                            nearest: bool = True) -> tuple[list[tuple[int, int, float]], tuple | None]:
    """Every pair of points closer than r_m, and the closest pair.

    Args:
        p: (M, 3) float64 positions, m.
        r_m: distance, m.
        nearest: find the closest pair whatever its distance. When False (beyond BRUTE_FORCE_MAX
            points, where the k-d tree's nearest-neighbour query costs twice its pair search), the
            closest pair is given only when some pair is closer than r_m (it is then the closest of
            those), else None.

    Returns:
        ((i, j, distance m) with i < j, indices into p, closest first; the closest pair (i, j, distance m),
        None for fewer than two points, or as `nearest` says).
    """
    if len(p) < 2:
        return [], None
    if len(p) <= BRUTE_FORCE_MAX:
        # A few dozen points: every distance at once costs less than building a tree.
        iu = _upper(len(p))
        diff = p[iu[0]] - p[iu[1]]
        flat = np.sqrt(np.einsum("ij,ij->i", diff, diff))
        k = int(np.argmin(flat))
        closest = (int(iu[0][k]), int(iu[1][k]), float(flat[k]))
        if closest[2] >= r_m:
            return [], closest
        close = np.nonzero(flat < r_m)[0]
        close = close[np.argsort(flat[close], kind="stable")]
        return [(int(iu[0][c]), int(iu[1][c]), float(flat[c])) for c in close], closest
    from scipy.spatial import cKDTree

    tree = cKDTree(p, balanced_tree=False, compact_nodes=False)       # quicker to build, as quick to query
    closest = None
    if nearest:
        dd, ii = tree.query(p, k=2)
        k = int(np.argmin(dd[:, 1]))
        other = int(ii[k, 1]) if int(ii[k, 1]) != k else int(ii[k, 0])       # two points in one place
        closest = (min(k, other), max(k, other), float(dd[k, 1]))
        if closest[2] >= r_m:
            return [], closest                                   # the usual case: no pair to list
    pairs = tree.query_pairs(r_m, output_type="ndarray")
    if len(pairs) == 0:
        return [], closest
    dist = np.linalg.norm(p[pairs[:, 0]] - p[pairs[:, 1]], axis=1)
    close = np.nonzero(dist < r_m)[0]                     # query_pairs keeps a pair exactly r_m apart too
    if len(close) == 0:
        return [], closest
    close = close[np.argsort(dist[close], kind="stable")]
    out = [(int(pairs[k, 0]), int(pairs[k, 1]), float(dist[k])) for k in close]
    return out, out[0] if closest is None else closest


def separated_since(p_ref: np.ndarray, d_ref: float, p_now: np.ndarray, r_m: float) -> bool:
    """Whether no two points can be closer than r_m now, from the points' closest pair distance at an
    earlier time and how far each moved since: |p_i - p_j| >= d_ref - |move_i| - |move_j| (the triangle
    inequality), and the two largest moves bound any pair's two.

    Args:
        p_ref: (M, 3) float64 the points then, m.
        d_ref: their closest pair's distance then, m.
        p_now: (M, 3) float64 the same points, in the same order, now, m.
        r_m: distance, m.

    Returns:
        True when proven (no pair is closer than r_m); False when it cannot be told this way.
    """
    if p_ref.shape != p_now.shape or len(p_now) < 2:
        return False
    d = p_now - p_ref
    move = np.sqrt(np.einsum("ij,ij->i", d, d))
    return bool(d_ref - np.partition(move, len(move) - 2)[-2:].sum() >= r_m)


@dataclass(frozen=True)
class RadioState:
    """One radio link as the ground station judges it."""

    radio: int
    """From 1."""
    state: str
    """`ok`, `degraded`, `down` or `idle` (nothing heard yet on any radio)."""
    loss: float
    """Fraction lost over the window (0 when nothing was expected)."""
    silent_s: float | None
    """Seconds since it last received anything, or None if never."""


class RadioMonitor:
    """Per-radio health from the receiver's counters, sampled at each update.

    Args:
        n_radios: links.
        down_after_s: silence that makes a radio down (while another hears, or drones were heard).
        window_s: loss window.
        degraded_loss: loss fraction that makes it degraded.
    """

    def __init__(self, n_radios: int, down_after_s: float, window_s: float, degraded_loss: float):
        self.n = n_radios
        self.down_after_s = down_after_s
        self.window_s = window_s
        self.degraded_loss = degraded_loss
        self._samples: deque[tuple[float, tuple[tuple[int, int], ...]]] = deque()
        self.ever_heard = False

    def update(self, now: float, stats) -> list[RadioState]:
        """Sample the counters and judge each radio.

        Args:
            now: clock time, s.
            stats: per radio, an object with `packets`, `duplicates`, `lost` and `last_heard` (clock s or None).
        """
        counts = tuple((s.packets + s.duplicates, s.lost) for s in stats)
        self._samples.append((now, counts))
        while len(self._samples) > 2 and now - self._samples[1][0] >= self.window_s:
            self._samples.popleft()
        t0, old = self._samples[0]
        heard = [s.last_heard for s in stats]
        self.ever_heard = self.ever_heard or any(h is not None for h in heard)
        out = []
        for i, s in enumerate(stats):
            got = counts[i][0] - old[i][0]
            lost = counts[i][1] - old[i][1]
            loss = lost / (got + lost) if got + lost > 0 else 0.0
            silent = None if heard[i] is None else now - heard[i]
            if not self.ever_heard:
                state = "idle"
            elif silent is None or silent > self.down_after_s:
                state = "down"
            elif got + lost >= 20 and loss > self.degraded_loss:
                state = "degraded"
            else:
                state = "ok"
            out.append(RadioState(i + 1, state, loss, silent))
        return out


def radio_conditions(states: list[RadioState]) -> dict[tuple, Condition]:
    """Alarms for radios: down is yellow while another radio is up (the fleet is still heard), red when
    none is; degraded is yellow."""
    up = [s for s in states if s.state in ("ok", "degraded")]
    found = {}
    for s in states:
        if s.state == "down":
            when = "never received anything" if s.silent_s is None else f"nothing received for {s.silent_s:.0f} s+"
            found[("radio", s.radio, "down")] = Condition(YELLOW if up else RED, None, f"radio {s.radio} down: {when}")
        elif s.state == "degraded":
            found[("radio", s.radio, "degraded")] = Condition(
                YELLOW, None, f"radio {s.radio} degraded: {s.loss:.0%} lost over the last seconds")
    return found
