"""Which link network each drone is on, and its MAVLink system id there.

A MAVLink 2 frame names its sender in one byte, and 255 is the ground
station's, so one network holds at most 254 drones (system ids 1..254). A
larger fleet flies on several networks: each has its own ground endpoint
(its own UDP port per radio) and its own keys, derived per (network, system
id) (`link.keys`). Show drones keep their numbers 1..N everywhere above the
link; only the link speaks in (network, system id).

The mapping is a list of networks, each the drones it holds; a drone's
system id on its network is its rank there (the network's lowest-numbered
drone is system id 1). `address` is the one function that maps a drone to
its (network, system id); `drone_at` is its inverse. By default (no
`[[network]]` table, no `show.network_size`) drones fill networks in
consecutive blocks of 254: drones 1-254 on network 1, 255-508 on network 2.

A network is written as a range list, `"1-254"` or `"1-8, 17-24"`: the same
text in the show file and in the `.nshow`'s `show.json` (`networks`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cached_property

import numpy as np

MAX_SYSTEM_IDS = 254
"""Drones one network holds: MAVLink system ids 1..254 (255 is the ground station's)."""


@dataclass(frozen=True)
class Address:
    """Where a drone is on the link."""

    network: int
    """Network number, from 1."""
    system_id: int
    """MAVLink system id on that network, 1..254."""


@dataclass(frozen=True)
class Networks:
    """The fleet's networks: `members[k]` are the drones of network k+1, in system-id order."""

    members: tuple[tuple[int, ...], ...]

    @property
    def count(self) -> int:
        """Number of networks."""
        return len(self.members)

    @cached_property
    def _index(self) -> dict[int, Address]:
        return {n: Address(k + 1, s + 1) for k, drones in enumerate(self.members) for s, n in enumerate(drones)}

    @cached_property
    def network_of(self) -> np.ndarray:
        """(N+1,) int: entry n is drone n's network (entry 0 and drones on no network: 0), for array lookups."""
        out = np.zeros(max((max(m) for m in self.members if m), default=0) + 1, np.int64)
        for k, drones in enumerate(self.members, 1):
            out[list(drones)] = k
        out.flags.writeable = False
        return out

    def address(self, drone: int) -> Address:
        """The (network, system id) of a drone; see the module function `address`."""
        try:
            return self._index[drone]
        except KeyError:
            raise KeyError(f"drone {drone} is on no network") from None

    def drone_at(self, network: int, system_id: int) -> int | None:
        """The drone with `system_id` on `network` (None when there is none)."""
        if not 1 <= network <= len(self.members):
            return None
        drones = self.members[network - 1]
        return drones[system_id - 1] if 1 <= system_id <= len(drones) else None

    def spec(self) -> tuple[str, ...]:
        """Each network's drones as range-list text (what `show.json` stores)."""
        return tuple(format_ranges(m) for m in self.members)


def address(networks: Networks, drone: int) -> Address:
    """The one mapping of a drone number to its (network, system id).

    Args:
        networks: the fleet's networks.
        drone: drone number, from 1.

    Returns:
        Its address: network from 1, system id = its rank among that network's drones, from 1.

    Raises:
        KeyError: the drone is on no network.
    """
    return networks.address(drone)


def default_networks(n_drones: int, size: int = MAX_SYSTEM_IDS) -> Networks:
    """Consecutive blocks of `size` drones: 1..size on network 1, size+1..2 size on network 2, ...

    Args:
        n_drones: fleet size.
        size: drones per network, 1..254.
    """
    if not 1 <= size <= MAX_SYSTEM_IDS:
        raise ValueError(f"a network holds 1..{MAX_SYSTEM_IDS} drones, got {size}")
    return Networks(tuple(tuple(range(a, min(a + size, n_drones + 1))) for a in range(1, n_drones + 1, size)))


def parse_ranges(text: str) -> tuple[int, ...]:
    """`"1-8, 12, 20-22"` -> (1, ..., 8, 12, 20, 21, 22), sorted.

    Raises:
        ValueError: malformed text, a range running backwards, or a drone listed twice (the message says which).
    """
    if not isinstance(text, str) or not text.strip():
        raise ValueError("expected drone numbers such as \"1-254\" or \"1-8, 12\"")
    out: list[int] = []
    for part in text.split(","):
        m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
        if m is None:
            raise ValueError(f"{part.strip()!r} is not a drone number or a range such as \"1-254\"")
        a = int(m.group(1))
        b = int(m.group(2)) if m.group(2) is not None else a
        if b < a:
            raise ValueError(f"range {a}-{b} runs backwards; write {b}-{a}")
        out.extend(range(a, b + 1))
    seen: set[int] = set()
    for n in out:
        if n in seen:
            raise ValueError(f"drone {n} is listed twice")
        seen.add(n)
    return tuple(sorted(out))


def format_ranges(drones) -> str:
    """(1, 2, 3, 7) -> "1-3, 7" (the inverse of `parse_ranges`)."""
    ds = sorted(drones)
    parts = []
    i = 0
    while i < len(ds):
        j = i
        while j + 1 < len(ds) and ds[j + 1] == ds[j] + 1:
            j += 1
        parts.append(str(ds[i]) if i == j else f"{ds[i]}-{ds[j]}")
        i = j + 1
    return ", ".join(parts)


def check_networks(members, n_drones: int) -> list[str]:
    """Every problem with a mapping, each with its fix (empty when every drone is on exactly one network
    and no network holds more than 254).

    Args:
        members: per network (from 1), its drone numbers.
        n_drones: fleet size.

    Returns:
        One line per problem, naming the network (`network 2`) and what to change.
    """
    problems = []
    where: dict[int, int] = {}
    for k, drones in enumerate(members, 1):
        drones = list(drones)
        if not drones:
            problems.append(f"network {k} holds no drone; give it drones or remove it")
        if len(drones) > MAX_SYSTEM_IDS:
            first = sorted(drones)
            problems.append(f"network {k} holds {len(drones)} drones, but one network holds at most "
                            f"{MAX_SYSTEM_IDS} (MAVLink system ids 1..{MAX_SYSTEM_IDS}); keep "
                            f"\"{format_ranges(first[:MAX_SYSTEM_IDS])}\" on it and put "
                            f"\"{format_ranges(first[MAX_SYSTEM_IDS:])}\" on another network")
        outside = sorted(n for n in drones if not 1 <= n <= n_drones)
        if outside:
            problems.append(f"network {k} lists drone(s) {format_ranges(outside)}, but the show has drones "
                            f"1-{n_drones}; remove them")
        for n in drones:
            if n in where and where[n] != k:
                problems.append(f"drone {n} is on network {where[n]} and network {k}; keep it on one")
            where.setdefault(n, k)
    missing = [n for n in range(1, n_drones + 1) if n not in where]
    if missing:
        problems.append(f"drone(s) {format_ranges(missing)} are on no network; add them to a network's drones")
    return problems


def networks_from_spec(spec, n_drones: int) -> Networks:
    """The mapping `show.json` stores (one range list per network), checked.

    Args:
        spec: list of range-list strings, or None (an older file: the default blocks of 254).
        n_drones: fleet size.

    Raises:
        ValueError: malformed or inconsistent (the message says how).
    """
    if spec is None:
        return default_networks(n_drones)
    members = tuple(parse_ranges(s) for s in spec)
    problems = check_networks(members, n_drones)
    if problems:
        raise ValueError("; ".join(problems))
    return Networks(members)
