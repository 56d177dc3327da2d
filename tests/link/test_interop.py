"""Interop mode: an unmodified pymavlink mavutil client reads position and battery."""

from __future__ import annotations

import asyncio
import os
import socket

import pytest
from pymavlink import mavutil

from link.clock import SystemClock
from link.interop import InteropSender, VehicleSnapshot, show_to_ned, standard_telemetry

SNAP = VehicleSnapshot(12.0, 1.8e9, 1.2793553, 103.8622635, 35.0, (3.0, 4.0, 30.0), (1.0, 0.0, 0.0), 0.0, 90.0,
                       24.3, 80, 17, 6, True)


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_show_frame_to_ned():
    assert show_to_ned((1.0, 0.0, 2.0), 0.0) == pytest.approx((1.0, 0.0, -2.0))
    assert show_to_ned((0.0, 1.0, 0.0), 0.0) == pytest.approx((0.0, -1.0, 0.0))   # y is left of x (west at 0 deg)
    assert show_to_ned((1.0, 0.0, 0.0), 90.0) == pytest.approx((0.0, 1.0, 0.0))   # heading 90: x points east


@pytest.mark.parametrize("signed", [False, True])
def test_stock_mavutil_sees_a_normal_vehicle(signed):
    port = _free_port()
    key = os.urandom(32) if signed else None
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    if signed:
        conn.setup_signing(key, sign_outgoing=False)

    async def send():
        s = InteropSender(7, SystemClock(), ("127.0.0.1", port), signing_key=key)
        await s.start()
        for _ in range(3):
            s.send(standard_telemetry(SNAP))
        await asyncio.sleep(0)
        s.close()

    asyncio.run(send())
    got = {}
    for _ in range(30):
        m = conn.recv_match(blocking=True, timeout=2)
        if m is None:
            break
        got[m.get_type()] = m
    conn.close()
    assert {"HEARTBEAT", "SYS_STATUS", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "BATTERY_STATUS",
            "GPS_RAW_INT", "SYSTEM_TIME"} <= set(got)
    pos = got["GLOBAL_POSITION_INT"]
    assert pos.lat == 12793553 and pos.lon == 1038622635 and pos.relative_alt == 30000
    assert got["BATTERY_STATUS"].battery_remaining == 80
    assert got["SYS_STATUS"].voltage_battery == 24300
    assert got["HEARTBEAT"].type == mavutil.mavlink.MAV_TYPE_QUADROTOR
    if signed:
        assert conn.mav.signing.badsig_count == 0 and conn.mav.signing.unsigned_count == 0
