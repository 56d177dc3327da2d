"""The air between the ground station and the drones, for rehearsals: a UDP relay that can fail.

Link-level faults, each in show time (s) over a window `@T0[-T1]` (default
the whole flight) and on one radio (`radio=N`, from 1) or on every radio:

- `radio_down`: the radio carries nothing, either way (a pulled or dead radio);
- `loss:percent=P`: each datagram is lost independently with probability P %;
- `burst:percent=P,mean_ms=M`: fades. Each radio alternates between a good
  state (nothing lost) and a fade (everything lost) with exponential
  durations (a continuous-time Gilbert-Elliott channel): fades last M ms on
  average and the long-run fraction of time in a fade is P %, so the good
  spells average M (100 - P) / P ms. Radios fade independently;
- `forge:rate_hz=R`: an attacker in radio range sends R datagrams per
  simulated second on the radio, alternately to the ground station and to a
  drone: random bytes, captured datagrams with a flipped bit, replays of
  captured datagrams (handshakes included), captured headers with a moved
  counter, an unknown sender id, a wrong key id, an oversized datagram, a
  handshake INIT with a made-up key and MAC. Every one must be rejected by
  the receiver's checks (a replay of a copy that one radio lost is an
  authentic duplicate on that radio, and changes nothing either).

Flag form: `KIND[:KEY=VALUE,...][@T0[-T1]]`, e.g. `radio_down:radio=2@60-120`,
`loss:percent=20`, `burst:percent=5,mean_ms=400@30`, `forge:rate_hz=10@40-80`.

`Air` relays every radio: drones are given its front addresses as the
ground station's; for each drone address it opens an upstream socket to the
ground station, whose replies go back the same way. Nothing is decrypted:
the relay sees only what a radio would.
"""

from __future__ import annotations

import asyncio
import math
import random
import re
import time
from dataclasses import asdict, dataclass, field
from typing import Callable


from .channel import MAX_DATAGRAM, PREFIX, PREFIX_BYTES, TYPE_INIT, VERSION
from .errors import LinkError
from .udp import _Protocol

LINK_FAULT_KINDS = ("radio_down", "loss", "burst", "forge")
_PARAMS = {"radio_down": {"radio"}, "loss": {"radio", "percent"}, "burst": {"radio", "percent", "mean_ms"},
           "forge": {"radio", "rate_hz"}}
_REQUIRED = {"radio_down": set(), "loss": {"percent"}, "burst": {"percent", "mean_ms"}, "forge": {"rate_hz"}}
FORGERIES = ("random", "bit_flip", "replay", "moved_counter", "unknown_sender", "wrong_key", "oversized",
             "forged_handshake")


class LinkFaultError(LinkError, ValueError):
    """A link fault specification is malformed (message says what and the expected form)."""


@dataclass(frozen=True)
class LinkFault:
    """One link-level fault."""

    kind: str
    radio: int | None = None
    """Radio number from 1, or None for every radio."""
    start_s: float = -math.inf
    """Show time it starts, s."""
    end_s: float = math.inf
    """Show time it ends, s."""
    percent: float = 0.0
    """loss, burst: datagrams (time) lost, %."""
    mean_ms: float = 0.0
    """burst: mean fade length, simulated ms."""
    rate_hz: float = 0.0
    """forge: forged datagrams per simulated second on the radio."""

    def active(self, t_show: float | None, radio: int) -> bool:
        """Whether this fault applies to `radio` (from 0) at show time `t_show` (None: before take-off)."""
        if self.radio is not None and self.radio - 1 != radio:
            return False
        if t_show is None:
            return self.start_s == -math.inf
        return self.start_s <= t_show < self.end_s


_SPEC = re.compile(r"^([a-z_]+)(?::([^@]*))?(?:@([^@]+))?$")


def link_fault(kind: str, where: str, *, radio: int | None = None, start_s: float = -math.inf,
               end_s: float = math.inf, **params: float) -> LinkFault:
    """Build and check a fault.

    Args:
        kind: one of LINK_FAULT_KINDS.
        where: names the flag or file entry in errors.
        radio: radio number from 1, or None for every radio.
        start_s: show time the fault starts, s.
        end_s: show time it ends, s.
        params: the kind's parameters (percent, mean_ms, rate_hz).

    Raises:
        LinkFaultError: naming `where` and what to change.
    """
    if kind not in LINK_FAULT_KINDS:
        raise LinkFaultError(f"{where}: unknown link fault {kind!r}; known: {', '.join(LINK_FAULT_KINDS)}")
    unknown = set(params) - _PARAMS[kind] - {"radio"}
    if unknown:
        raise LinkFaultError(f"{where}: {kind} takes {', '.join(sorted(_PARAMS[kind])) or 'no parameters'}, "
                             f"not {', '.join(sorted(unknown))}")
    missing = _REQUIRED[kind] - set(params)
    if missing:
        raise LinkFaultError(f"{where}: {kind} needs {', '.join(sorted(missing))}")
    if radio is not None and (radio != int(radio) or radio < 1):
        raise LinkFaultError(f"{where}: radio must be a radio number from 1, got {radio}")
    if not end_s > start_s:
        raise LinkFaultError(f"{where}: the window must end after it starts ({start_s:g} to {end_s:g} s)")
    pct = params.get("percent", 0.0)
    if not 0.0 <= pct <= 100.0 or (kind == "burst" and not 0.0 < pct < 100.0):
        raise LinkFaultError(f"{where}: percent must be in {'(0, 100)' if kind == 'burst' else '[0, 100]'}, got {pct:g}")
    if kind == "burst" and not params["mean_ms"] > 0:
        raise LinkFaultError(f"{where}: mean_ms must be > 0")
    if kind == "forge" and not 0.0 < params["rate_hz"] <= 1000.0:
        raise LinkFaultError(f"{where}: rate_hz must be in (0, 1000]")
    return LinkFault(kind, None if radio is None else int(radio), float(start_s), float(end_s),
                     float(pct), float(params.get("mean_ms", 0.0)), float(params.get("rate_hz", 0.0)))


def parse_link_fault(text: str) -> LinkFault:
    """Parse `KIND[:KEY=VALUE,...][@T0[-T1]]` (times in s of show time).

    Raises:
        LinkFaultError: with what was wrong and the expected form.
    """
    where = f"--link-fault {text!r}"
    m = _SPEC.match(text.strip())
    if not m:
        raise LinkFaultError(f"{where}: expected KIND[:KEY=VALUE,...][@T0[-T1]], e.g. radio_down:radio=2@60-120")
    kind, args, window = m.group(1), m.group(2), m.group(3)
    params: dict[str, float] = {}
    for item in filter(None, (args or "").split(",")):
        key, sep, value = item.partition("=")
        try:
            if not sep:
                raise ValueError
            params[key.strip()] = float(value.strip().rstrip("%"))
        except ValueError:
            raise LinkFaultError(f"{where}: {item!r} is not KEY=NUMBER") from None
    start, end = -math.inf, math.inf
    if window is not None:
        t0, dash, t1 = window.partition("-")
        try:
            start = float(t0)
            end = float(t1) if dash else math.inf
        except ValueError:
            raise LinkFaultError(f"{where}: window {window!r} is not T0 or T0-T1 in seconds") from None
    return link_fault(kind, where, radio=params.pop("radio", None), start_s=start, end_s=end, **params)


def check_radios(faults: tuple[LinkFault, ...] | list[LinkFault], n_radios: int) -> None:
    """Check that every fault's radio exists.

    Args:
        faults: link faults.
        n_radios: radios there are.

    Raises:
        LinkFaultError: a fault names a radio beyond `n_radios`.
    """
    for f in faults:
        if f.radio is not None and f.radio > n_radios:
            raise LinkFaultError(f"link fault {f.kind}: radio {f.radio} does not exist (there are {n_radios})")


class RadioChannel:
    """Whether each datagram crosses each radio: the loss side of the faults (pure, seeded).

    Args:
        faults: the link faults (forge entries are ignored here).
        n_radios: number of radios.
        rng: random source.
    """

    def __init__(self, faults: tuple[LinkFault, ...] | list[LinkFault], n_radios: int, rng: random.Random):
        self.faults = [f for f in faults if f.kind != "forge"]
        self.n_radios = n_radios
        self.rng = rng
        # Per (fault, radio): whether in a fade, and the show time the current spell ends.
        self._fade: dict[tuple[int, int], tuple[bool, float]] = {}

    def passes(self, radio: int, t_show: float | None) -> bool:
        """Whether a datagram sent now on `radio` (from 0) arrives."""
        for i, f in enumerate(self.faults):
            if not f.active(t_show, radio):
                continue
            if f.kind == "radio_down":
                return False
            if f.kind == "loss" and self.rng.random() * 100.0 < f.percent:
                return False
            if f.kind == "burst" and self._in_fade(i, f, radio, 0.0 if t_show is None else t_show):
                return False
        return True

    def _in_fade(self, i: int, f: LinkFault, radio: int, t: float) -> bool:
        mean_bad = f.mean_ms / 1000.0
        mean_good = mean_bad * (100.0 - f.percent) / f.percent
        state = self._fade.get((i, radio))
        if state is None:                       # start in the stationary distribution
            bad = self.rng.random() * 100.0 < f.percent
            state = (bad, t + self.rng.expovariate(1.0 / (mean_bad if bad else mean_good)))
        bad, until = state
        while t >= until:
            bad = not bad
            until += self.rng.expovariate(1.0 / (mean_bad if bad else mean_good))
        self._fade[(i, radio)] = (bad, until)
        return bad


def forge(kind: str, captured: bytes | None, rng: random.Random) -> bytes:
    """One adversarial datagram.

    Args:
        kind: one of FORGERIES.
        captured: a real datagram heard on the radio (None: only random bytes can be made).
        rng: random source.
    """
    if kind == "random" or captured is None or len(captured) < 16:
        return rng.randbytes(rng.randint(1, 199))
    if kind == "oversized":
        return captured[:PREFIX_BYTES] + rng.randbytes(MAX_DATAGRAM + 1 - PREFIX_BYTES)
    version, dtype, key_id, sender = PREFIX.unpack_from(captured)
    if kind == "bit_flip":
        buf = bytearray(captured)
        k = rng.randrange(PREFIX_BYTES, len(buf))
        buf[k] ^= 1 << rng.randrange(8)
        return bytes(buf)
    if kind == "replay":
        return captured
    if kind == "moved_counter":             # the data header's counter field (a handshake's MAC covers it too)
        counter = int.from_bytes(captured[8:16], "big") + rng.randint(1, 1 << 20)
        return captured[:8] + (counter % (1 << 64)).to_bytes(8, "big") + captured[16:]
    if kind == "unknown_sender":
        return PREFIX.pack(version, dtype, key_id, 254 if sender != 254 else 253) + captured[PREFIX_BYTES:]
    if kind == "wrong_key":
        return PREFIX.pack(version, dtype, (key_id + 1) % 256, sender) + captured[PREFIX_BYTES:]
    if kind == "forged_handshake":           # an INIT under a key the forger made up
        return PREFIX.pack(VERSION, TYPE_INIT, key_id, sender) + rng.randbytes(68)
    raise ValueError(f"unknown forgery {kind!r}")


@dataclass
class RadioStats:
    """What one radio of the air carried."""

    up: int = 0
    """Datagrams drone -> ground that arrived."""
    down: int = 0
    """Datagrams ground -> drone that arrived."""
    dropped_up: int = 0
    dropped_down: int = 0
    forged: dict[str, int] = field(default_factory=dict)
    """Forged datagrams sent, by kind."""

    def as_dict(self) -> dict:
        return asdict(self)


class Air:
    """Relay every radio between the drones and the ground station, applying the link faults.

    Args:
        ground: the ground station's (host, port) per radio.
        faults: link faults.
        show_time: current show time, s, or None before take-off is scheduled.
        sim_now: simulated seconds (monotonic), for the forger's rate.
        speed: simulated seconds per wall second.
        seed: random seed.
        host: where the front sockets bind (loopback).
    """

    def __init__(self, ground: list[tuple[str, int]], faults: tuple[LinkFault, ...] | list[LinkFault],
                 show_time: Callable[[], float | None], sim_now: Callable[[], float], speed: float = 1.0,
                 seed: int = 0, host: str = "127.0.0.1"):
        check_radios(faults, len(ground))
        self.ground = list(ground)
        self.faults = tuple(faults)
        self._show_time = show_time
        self._show_time_cache = (-math.inf, None)
        self.sim_now = sim_now
        self.speed = speed
        self.rng = random.Random(seed)
        self.channel = RadioChannel(self.faults, len(ground), self.rng)
        self.host = host
        self.stats = [RadioStats() for _ in ground]
        self._front: list[_Protocol] = []
        self._upstream: list[dict[tuple, _Protocol]] = [{} for _ in ground]
        self._captured: list[list[tuple[bytes, tuple | None]]] = [[] for _ in ground]
        self._tasks: list[asyncio.Task] = []
        self._forging = any(f.kind == "forge" for f in self.faults)

    async def start(self) -> list[tuple[str, int]]:
        """Open the front sockets and start the forgers; returns the address per radio to give the drones."""
        out = []
        for r in range(len(self.ground)):
            sock = _Protocol(lambda data, addr, r=r: self._from_drone(r, data, addr))
            out.append(await sock.open(self.host, 0))
            self._front.append(sock)
        for f in self.faults:
            if f.kind == "forge":
                for r in range(len(self.ground)):
                    if f.radio is None or f.radio - 1 == r:
                        self._tasks.append(asyncio.create_task(self._forger(f, r)))
        return out

    def show_time(self) -> float | None:
        """Show time now, refreshed at most every millisecond of wall time (it is asked per datagram)."""
        wall = time.monotonic()
        if wall - self._show_time_cache[0] > 1e-3:
            self._show_time_cache = (wall, self._show_time())
        return self._show_time_cache[1]

    def _capture(self, r: int, data: bytes, to: tuple | None) -> None:
        if not self._forging:
            return
        cap = self._captured[r]
        if len(cap) < 64:
            cap.append((data, to))
        elif self.rng.random() < 0.05:
            cap[self.rng.randrange(len(cap))] = (data, to)

    def _from_drone(self, r: int, data: bytes, addr: tuple) -> None:
        up = self._upstream[r].get(addr)
        if up is None:
            up = _Protocol(lambda d, _a, r=r, addr=addr: self._from_ground(r, d, addr))
            self._upstream[r][addr] = up
            self._tasks.append(asyncio.ensure_future(up.open(self.host, 0)))
        self._capture(r, data, None)
        if not self.channel.passes(r, self.show_time()):
            self.stats[r].dropped_up += 1
            return
        up.sendto(data, self.ground[r])
        self.stats[r].up += 1

    def _from_ground(self, r: int, data: bytes, drone_addr: tuple) -> None:
        self._capture(r, data, drone_addr)
        if not self.channel.passes(r, self.show_time()):
            self.stats[r].dropped_down += 1
            return
        self._front[r].sendto(data, drone_addr)
        self.stats[r].down += 1

    async def _forger(self, f: LinkFault, r: int) -> None:
        k = 0
        t_next = self.sim_now()
        while True:
            t_next += 1.0 / f.rate_hz
            await asyncio.sleep(max(t_next - self.sim_now(), 0.0) / self.speed)
            if not f.active(self.show_time(), r):
                continue
            kind = FORGERIES[k % len(FORGERIES)]
            cap = self._captured[r]
            data, to = self.rng.choice(cap) if cap else (None, None)
            datagram = forge(kind, data, self.rng)
            # Alternate targets: the ground station, then the drone a captured downlink datagram went to;
            # shifted by one each round of the kinds, so that each kind reaches both sides whatever their count.
            drones = list(self._upstream[r])
            if (k + k // len(FORGERIES)) % 2 == 0 or not drones:
                sock = next(iter(self._upstream[r].values()), None) or self._front[r]
                target = self.ground[r]
            else:
                sock = self._front[r]
                target = to if to is not None else self.rng.choice(drones)
            sock.sendto(datagram, target)
            self.stats[r].forged[kind] = self.stats[r].forged.get(kind, 0) + 1
            k += 1

    def close(self) -> None:
        """Stop the forgers and close every socket."""
        for t in self._tasks:
            t.cancel()
        for s in self._front + [u for ups in self._upstream for u in ups.values()]:
            if s.transport is not None:
                s.transport.close()
