"""The board: show clock, every drone at a glance (tiles, or a table past 32), the alarm list.

The server builds one compact payload per update (`board_payload`, pure functions the tests read)
in three parts, each in a hidden element of the panel sent only when it changed: the clock (every
update), the fleet (when a drone's state does), the alarm list (when an alarm moves);
`dashboard.js`, sent once to every page, draws each part when it changed. Per-drone fields travel
as base64 arrays (a 1000-drone fleet is about 20 kB, built from the distinct states with numpy),
so the page, not the server, builds the 1000 rows, and only those in view exist (the table is
virtualised). The script also turns the page red when updates stop
arriving: a frozen clock over green tiles is what a dead station looked like before.
"""

from __future__ import annotations

import base64
import json
import time
from importlib import resources

import numpy as np

from .._viser import put
from ..alarms import AlarmBook
from ..monitor import Snapshot
from ..plan import show_phase

TILES_MAX = 32
"""Up to this many drones the board shows tiles (one network's worth at 1280x800); beyond, the table."""
ALARMS_SHOWN = 60
NUMBERS_EVERY_S = 0.5
"""With every drone in the state it was in (the monitor hands over the same classification), the fleet
part is looked at again this often (2 Hz), for the battery bars and tracking errors: numbers an
operator does not read faster. A change of state is sent at the update that finds it."""


def script() -> str:
    """The page script with its stylesheet inlined."""
    here = resources.files(__package__)
    css = (here / "dashboard.css").read_text()
    return (here / "dashboard.js").read_text().replace("__CSS__", json.dumps(css))


def clock_payload(show, utc: float, schedule: tuple[float, float] | None) -> dict:
    """The show clock: UTC, show time, phase (and what comes next), seconds to t1 and t2.

    Args:
        show: the compiled show.
        utc: the station's UTC now, s.
        schedule: (t1, t2) UTC the fleet accepted, or None.
    """
    if schedule is None:
        return {"utc": utc, "show": None, "phase": "no take-off scheduled", "next": "", "t1": None, "t2": None}
    t1, t2 = schedule
    st = float(show.segments.show_time(utc, t1, t2))
    in_hold = t1 + show.segments.takeoff_end_s <= utc < t2
    phase = show_phase(show, st, in_hold)
    nxt = ""
    if phase.ends_s is not None:
        left = (t2 - utc) if in_hold else (t1 - utc if st < 0 else phase.ends_s - st)
        following = show_phase(show, phase.ends_s + 1e-6, False) if not in_hold else show_phase(show, st + 1e-6)
        nxt = f"{following.name} in {_span(left)}"
    return {"utc": utc, "show": st, "phase": phase.name, "next": nxt, "t1": t1 - utc, "t2": t2 - utc}


def _span(s: float) -> str:
    m, sec = divmod(max(s, 0.0), 60.0)
    return f"{int(m)}:{sec:04.1f}" if m else f"{sec:.1f} s"


def fleet_columns(show, snap: Snapshot) -> tuple[dict[str, np.ndarray], list[str], list[str]]:
    """The fleet part's per-drone columns (in their wire types) and its string tables.

    Built from the snapshot's distinct states, so its cost grows with the fleet only through numpy.

    Args:
        show: the compiled show (each drone's network).
        snap: the monitor's snapshot.

    Returns:
        ({name: (M,) array}, words, causes): `num`, `col`, `word`, `bat`, `cause`, `err`, `net`.
    """
    words: dict[str, int] = {}
    causes: dict[str, int] = {}
    w_of = np.empty(len(snap.states), dtype=np.uint8)
    c_of = np.empty(len(snap.states), dtype=np.uint16)
    for u, h in enumerate(snap.states):
        w_of[u] = words.setdefault(h.word, len(words))
        c_of[u] = causes.setdefault("; ".join(r.text for r in h.reasons) or "nominal", len(causes))
    index = snap.state_index
    cols = {"num": snap.drone.astype("<u2"), "col": snap.colour.astype("u1"), "word": w_of[index],
            "bat": np.round(snap.battery * 100).astype("u1"), "cause": c_of[index].astype("<u2"),
            # Decimetres: the table reads to 0.1 m, and a value that changes every update would send
            # every drone's arrays every update.
            "err": np.clip(np.round(snap.error_m * 10), 0, 65535).astype("<u2"),
            "net": _networks_of(show, snap.drone).astype("u1")}
    return cols, list(words), list(causes)


def fleet_payload(show, snap: Snapshot, columns=None) -> dict:
    """The fleet part of the board: string tables and base64 per-drone arrays (see docs/ground-station.md).

    Args:
        show: the compiled show.
        snap: the monitor's snapshot.
        columns: `fleet_columns(show, snap)` when the caller has them.
    """
    cols, words, causes = columns or fleet_columns(show, snap)
    out = {"expected": show.n_drones, "table": show.n_drones > TILES_MAX}
    out.update({k: base64.b64encode(np.ascontiguousarray(v).tobytes()).decode() for k, v in cols.items()})
    out.update(words=words, causes=causes)
    return out


def _networks_of(show, drones: np.ndarray) -> np.ndarray:
    """Each drone's network number (`showfile.networks`: the show's own mapping)."""
    return show.networks.network_of[np.asarray(drones, dtype=np.int64)]


def alarms_payload(alarms: AlarmBook) -> dict:
    """The alarm list's part of the board: counts and the first ALARMS_SHOWN alarms."""
    listing = alarms.listing()
    active = [a for a in listing if a.active]
    return {"active": len(active), "unacked": sum(not a.acknowledged for a in active),
            "list": [{"s": a.severity, "t": a.raised_utc if a.active else a.cleared_utc, "x": a.text,
                      "d": a.drone, "on": a.active} for a in listing[:ALARMS_SHOWN]]}


def fleet_counts(show, snap: Snapshot) -> str:
    """`1000 of 1000 heard: 990 green 10 red`.

    Args:
        show: the compiled show.
        snap: the monitor's snapshot.
    """
    counts = np.bincount(snap.colour, minlength=5) if len(snap.colour) else np.zeros(5, int)
    summary = " ".join(f"{c} {name}" for c, name in zip(counts, ("green", "blue", "yellow", "red", "grey")) if c)
    return f"{len(snap.drone)} of {show.n_drones} heard" + (f": {summary}" if summary else "")


def board_payload(show, snap: Snapshot, alarms: AlarmBook, schedule, selected: int | None) -> dict:
    """Everything the board draws, for one update.

    Args:
        show: the compiled show.
        snap: the monitor's snapshot.
        alarms: the alarm list.
        schedule: (t1, t2) UTC the fleet accepted, or None.
        selected: the selected drone.
    """
    clock = clock_payload(show, snap.utc_s, schedule)
    clock["fleet"] = fleet_counts(show, snap)
    return {"clock": clock, "fleet": fleet_payload(show, snap), "alarms": alarms_payload(alarms), "sel": selected}


def _json(obj) -> str:
    return json.dumps(obj, separators=(",", ":")).replace("</", "<\\/")


class BoardPanel:
    """The board's viser elements: the clock, the fleet and the alarm containers, and the data elements.

    Args:
        gui: the viser GUI API to add to (the main panel's).
        server: the viser server (the script goes to every page, present and future).
    """

    def __init__(self, gui, server):
        from viser import _messages

        # viser has no public call for page script; RunJavascriptMessage is how viser itself loads
        # plotly.js, and it is replayed to every client that connects later.
        server.gui._websock_interface.queue_message(_messages.RunJavascriptMessage(source=script()))
        gui.add_html("<div class='ns-board'><div id='ns-clock' class='ns-clock'></div><div id='ns-fleet'></div>"
                     "<div id='ns-alarms'></div></div>")
        # Three data elements, each sent only when it changed: the clock every update, the fleet's
        # arrays when a drone's state does, the alarm list when an alarm moves. Each carries the whole
        # of its part (never a difference): viser keeps only an element's latest content for a page
        # that lags or connects later, so a difference could be lost.
        self.h_fleet = gui.add_html("")
        self.h_alarms = gui.add_html("")
        self.h_data = gui.add_html("")
        self._last = ""
        self._last_fleet: tuple = ()
        self._counts = ""
        self._drawn_from: tuple | None = None
        """(states, state index, drones) of the snapshot the fleet part was last built from."""
        self._numbers_at = -1e18
        self._fleet_version = 0
        self._alarm_version: int | None = None

    def update(self, show, snap: Snapshot, alarms: AlarmBook, schedule, selected: int | None) -> None:
        """Send one update (`board_payload`'s parts): each part only when it changed.

        The fleet's columns are compared as raw bytes with the last ones sent: its text (base64, JSON)
        is built only when a drone's state, battery percent or tracking decimetre moved. While the
        monitor hands over the same classification as last time (every drone in the state it was in),
        the columns are looked at only every NUMBERS_EVERY_S.
        """
        same = (self._drawn_from is not None and snap.states is self._drawn_from[0]
                and snap.state_index is self._drawn_from[1] and snap.drone is self._drawn_from[2])
        if not same or snap.utc_s - self._numbers_at >= NUMBERS_EVERY_S:
            self._draw_fleet(show, snap)
            self._drawn_from, self._numbers_at = (snap.states, snap.state_index, snap.drone), snap.utc_s
        if alarms.version != self._alarm_version:
            self._alarm_version = alarms.version
            put(self.h_alarms, "content", "<script type='application/json' id='ns-alarm-data'>"
                                          f"{_json(alarms_payload(alarms))}</script>")
        clock = clock_payload(show, snap.utc_s, schedule)
        clock["fleet"] = self._counts
        text = _json({"clock": clock, "sel": selected, "fv": self._fleet_version, "av": self._alarm_version})
        if text != self._last:
            self._last = text
            put(self.h_data, "content", f"<script type='application/json' id='ns-data'>{text}</script>")

    def _draw_fleet(self, show, snap: Snapshot) -> None:
        columns = fleet_columns(show, snap)
        key = (b"".join(a.tobytes() for a in columns[0].values()), columns[1], columns[2])
        if key != self._last_fleet:
            self._last_fleet = key
            self._fleet_version += 1
            fleet = _json(fleet_payload(show, snap, columns))
            put(self.h_fleet, "content", f"<script type='application/json' id='ns-fleet-data'>{fleet}</script>")
            self._counts = fleet_counts(show, snap)             # the drones heard and their colours moved


def utc_text(utc: float) -> str:
    """`19:20:00.125`."""
    return f"{time.strftime('%H:%M:%S', time.gmtime(utc))}.{int(utc * 1000) % 1000:03d}"
