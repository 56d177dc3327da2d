"""An in-memory air for link tests: endpoints without sockets, every datagram recorded, time by ManualClock.

Addresses are ("ground", link) and ("drone N", link) (restarted endpoints get a new generation in the
address, as a restarted process gets new ports). `deliver()` carries queued datagrams until the air is
quiet, through an optional `drop(record) -> bool` filter.
"""

from __future__ import annotations

from dataclasses import dataclass

from link import _dialect as d
from link.clock import ManualClock
from link.keys import MasterKey
from link.udp import DroneEndpoint, GroundEndpoint

MASTER = MasterKey(1, bytes(range(32)))


@dataclass(frozen=True)
class Record:
    """One datagram that went into the air."""

    src: tuple
    dst: tuple
    link: int
    data: bytes


class _Port:
    """A socket-like end of one link."""

    def __init__(self, air: "Air", addr: tuple, link: int):
        self.air, self.addr, self.link = air, addr, link
        self.errors = 0
        self.last_error = None

    def sendto(self, data: bytes, to) -> bool:
        self.air.queue.append(Record(self.addr, to, self.link, bytes(data)))
        return True


class Air:
    """Routes datagrams between one ground endpoint and any number of drone endpoints."""

    def __init__(self, clock: ManualClock | None = None, n_links: int = 2):
        self.clock = clock or ManualClock()
        self.n_links = n_links
        self.queue: list[Record] = []
        self.log: list[Record] = []
        self.ground: GroundEndpoint | None = None
        self.drones: dict[int, DroneEndpoint] = {}
        self._where: dict[tuple, tuple] = {}           # address -> (endpoint, link)
        self._generation = 0
        self.drop = None

    def ground_addrs(self) -> list[tuple]:
        return [("ground", k) for k in range(self.n_links)]

    def start_ground(self, master: MasterKey = MASTER, drones=None, on_message=None) -> GroundEndpoint:
        """A (new) ground endpoint on the ground's addresses; the previous one, if any, is gone."""
        g = GroundEndpoint(master, self.clock, [("ground", 0)] * self.n_links, drones=drones, on_message=on_message)
        g.attach([_Port(self, a, k) for k, a in enumerate(self.ground_addrs())])
        for k, a in enumerate(self.ground_addrs()):
            self._where[a] = (g, k)
        self.ground = g
        return g

    def start_drone(self, n: int, master: MasterKey = MASTER, on_message=None, keys=None) -> DroneEndpoint:
        """A (new) drone endpoint with fresh addresses; its first INIT is queued."""
        self._generation += 1
        d = DroneEndpoint(keys or master.derive(n), self.clock, self.ground_addrs(), on_message=on_message)
        addrs = [(f"drone {n}.{self._generation}", k) for k in range(self.n_links)]
        old = self.drones.get(n)
        if old is not None:
            for a, (ep, _) in list(self._where.items()):
                if ep is old:
                    del self._where[a]
        d.attach([_Port(self, a, k) for k, a in enumerate(addrs)])
        for k, a in enumerate(addrs):
            self._where[a] = (d, k)
        self.drones[n] = d
        d.begin()
        return d

    def inject(self, data: bytes, dst: tuple, src: tuple = ("attacker", 0), link: int | None = None) -> None:
        """Put a datagram into the air (an attacker's, or a replay)."""
        self.queue.append(Record(src, dst, dst[1] if link is None else link, bytes(data)))

    def deliver(self, max_rounds: int = 100) -> int:
        """Carry every queued datagram (and what they cause) until the air is quiet; returns how many."""
        n = 0
        for _ in range(max_rounds):
            if not self.queue:
                return n
            batch, self.queue = self.queue, []
            for r in batch:
                self.log.append(r)
                if self.drop is not None and self.drop(r):
                    continue
                target = self._where.get(r.dst)
                if target is None:
                    continue
                ep, link = target
                ep.datagram_received(r.data, r.src, link)
                n += 1
        raise AssertionError("the air never went quiet")

    def step(self, dt: float) -> None:
        """Advance time, run every drone's timers, deliver."""
        self.clock.advance(dt)
        for d in self.drones.values():
            d.poll()
        self.deliver()


def cmd(seq: int, target: int = 3, command: int = d.NS_CMD_LAND):
    return d.MAVLink_ns_fleet_command_message(seq, target, command)


def status(k: int):
    return d.MAVLink_ns_fleet_status_message(k, 1, 2, 3, 0, 0, 0, 0, 24000, 0, 4, 15, 6, 0, [0] * 8)


class Fleet:
    """One ground, one drone (id 3) on an Air, with what each side delivered."""

    def __init__(self, n_links: int = 2):
        self.air = Air(n_links=n_links)
        self.ground_got: list = []
        self.drone_got: list = []
        self.start_ground()
        self.start_drone()
        self.air.deliver()

    def start_ground(self):
        self.ground = self.air.start_ground(drones=[3], on_message=lambda s, m, link: self.ground_got.append(m))
        return self.ground

    def start_drone(self):
        self.drone = self.air.start_drone(3, on_message=lambda s, m, link: self.drone_got.append(m))
        return self.drone

    def commands(self) -> list[int]:
        return [m.seq for m in self.drone_got if m.get_type() == "NS_FLEET_COMMAND"]

    def fly(self, seconds: float, dt: float = 0.01) -> None:
        """The drone sends status at 10 Hz while time passes."""
        for k in range(round(seconds / dt)):
            if k % round(0.1 / dt) == 0:
                self.drone.send([status(k)])
            self.air.step(dt)
