"""Interop mode: plain MAVLink 2 (optionally signed) with standard messages only.

A stock MAVLink tool (MAVProxy, QGroundControl, pymavlink's mavutil) sees a
drone speaking this as a normal vehicle: HEARTBEAT, SYS_STATUS,
GLOBAL_POSITION_INT, LOCAL_POSITION_NED, BATTERY_STATUS, GPS_RAW_INT and
SYSTEM_TIME. This is the only place NED appears: positions arrive in the
show frame and are turned into north-east-down here.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass

from . import _dialect as d
from .clock import Clock
from .mavlink import MavCodec, sign_frame

_EPOCH_2015 = 1420070400.0


@dataclass(frozen=True)
class VehicleSnapshot:
    """What interop telemetry reports, in SI units and the show frame."""

    time_boot_s: float
    utc_s: float
    lat_deg: float
    lon_deg: float
    amsl_m: float
    p_show: tuple[float, float, float]
    """Position in the show frame (x along heading, y left, z up), m."""
    v_show: tuple[float, float, float]
    """Velocity in the show frame, m/s."""
    heading_deg: float
    """Show heading (show x axis from north), deg."""
    yaw_deg: float
    """Vehicle yaw from north, deg."""
    battery_v: float
    battery_remaining_pct: int
    satellites: int
    fix_type: int
    armed: bool


def show_to_ned(v: tuple[float, float, float], heading_deg: float) -> tuple[float, float, float]:
    """A show-frame vector in north-east-down.

    Args:
        v: (x, y, z) in the show frame (x along heading, y left of x, z up).
        heading_deg: heading of the show x axis, degrees clockwise from north.

    Returns:
        (north, east, down).
    """
    h = math.radians(heading_deg)
    x, y, z = v
    return x * math.cos(h) + y * math.sin(h), x * math.sin(h) - y * math.cos(h), -z


def standard_telemetry(s: VehicleSnapshot) -> list:
    """The seven standard messages for one snapshot."""
    n, e, dn = show_to_ned(s.p_show, s.heading_deg)
    vn, ve, vd = show_to_ned(s.v_show, s.heading_deg)
    boot_ms = int(s.time_boot_s * 1000) & 0xFFFFFFFF
    base = d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (d.MAV_MODE_FLAG_SAFETY_ARMED if s.armed else 0)
    cells_mv = [int(s.battery_v * 1000 / 6)] * 6 + [65535] * 4
    return [
        d.MAVLink_heartbeat_message(d.MAV_TYPE_QUADROTOR, d.MAV_AUTOPILOT_GENERIC, base, 0,
                                    d.MAV_STATE_ACTIVE if s.armed else d.MAV_STATE_STANDBY, 3),
        d.MAVLink_sys_status_message(0, 0, 0, 500, int(s.battery_v * 1000), -1, s.battery_remaining_pct,
                                     0, 0, 0, 0, 0, 0),
        d.MAVLink_global_position_int_message(boot_ms, int(s.lat_deg * 1e7), int(s.lon_deg * 1e7),
                                              int(s.amsl_m * 1000), int(s.p_show[2] * 1000),
                                              int(vn * 100), int(ve * 100), int(vd * 100),
                                              int((s.yaw_deg % 360) * 100)),
        d.MAVLink_local_position_ned_message(boot_ms, n, e, dn, vn, ve, vd),
        d.MAVLink_battery_status_message(0, d.MAV_BATTERY_FUNCTION_ALL, d.MAV_BATTERY_TYPE_LIPO, 2500,
                                         cells_mv, -1, -1, -1, s.battery_remaining_pct),
        d.MAVLink_gps_raw_int_message(int(s.utc_s * 1e6), s.fix_type, int(s.lat_deg * 1e7), int(s.lon_deg * 1e7),
                                      int(s.amsl_m * 1000), 70, 100, int(math.hypot(vn, ve) * 100),
                                      int((math.degrees(math.atan2(ve, vn)) % 360) * 100), s.satellites),
        d.MAVLink_system_time_message(int(s.utc_s * 1e6), boot_ms),
    ]


class InteropSender:
    """Sends plain MAVLink 2 to one UDP address, optionally signed.

    Args:
        system_id: MAVLink system id.
        clock: for signing timestamps.
        target: (host, port) of the listening tool.
        signing_key: 32-byte secret; None sends unsigned frames.
        link_id: signing link id.
    """

    def __init__(self, system_id: int, clock: Clock, target: tuple[str, int], signing_key: bytes | None = None,
                 link_id: int = 0):
        self.codec = MavCodec(system_id)
        self.clock = clock
        self.target = target
        self._key = signing_key
        self._link_id = link_id
        self._last_ts = 0
        self._transport: asyncio.DatagramTransport | None = None

    def __repr__(self) -> str:
        return f"InteropSender(system={self.codec.system_id}, signed={self._key is not None})"

    async def start(self) -> None:
        """Open the socket."""
        loop = asyncio.get_running_loop()
        self._transport, _ = await loop.create_datagram_endpoint(asyncio.DatagramProtocol,
                                                                 remote_addr=self.target)

    def frames(self, messages: list) -> list[bytes]:
        """The frames (signed when a key is set) for some messages."""
        out = []
        for m in messages:
            frame = self.codec.pack(m)
            if self._key is not None:
                # 10 us units since 2015-01-01, strictly increasing (MAVLink 2 signing spec).
                ts = max(int((self.clock.utc() - _EPOCH_2015) * 1e5), self._last_ts + 1)
                self._last_ts = ts
                frame = sign_frame(frame, self._key, self._link_id, ts)
            out.append(frame)
        return out

    def send(self, messages: list) -> None:
        """Send each message as its own datagram."""
        if self._transport is None:
            raise RuntimeError("InteropSender.start() was not awaited")
        for f in self.frames(messages):
            self._transport.sendto(f)

    def close(self) -> None:
        """Close the socket."""
        if self._transport is not None:
            self._transport.close()
