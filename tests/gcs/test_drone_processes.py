"""No drone process outlives the rehearsal that started it, even one killed by SIGKILL.

The test follows the drones by their own pids (and start times, against pid reuse); it never looks at the
machine's other processes.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from onboard.parent import parent_death_signal, parent_gone, watch_parent
from tests.conftest import ROOT, SIMPLE_FORMATIONS, show_text

# A rehearsal-like parent: it starts its drones as `rehearse` does (gcs.rehearse.start_drone), prints their
# pids and waits, until it is killed.
PARENT = """
import json, sys, time
from gcs.rehearse import start_drone
nshow, keys, gcs, tmp = sys.argv[1:5]
procs = []
for k in (1, 2):
    argv = [sys.executable, "-m", "choreography.cli", "emulate", nshow, "--live", "--drone", str(k),
            "--keys", keys.split(",")[k - 1], "--gcs", gcs,
            "--bind", "127.0.0.1", "--state-dir", f"{tmp}/d{k}", "--report-file", f"{tmp}/d{k}.json"]
    procs.append(start_drone(argv))
print(json.dumps([p.pid for p in procs]), flush=True)
time.sleep(3600)
"""


def _start_time(pid: int) -> str | None:
    """The process's start time (field 22 of /proc/PID/stat), None if gone or a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None if fields[0] in ("Z", "X") else fields[19]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_drones_exit_when_their_rehearsal_is_killed(tmp_path):
    from choreography.compile import compile_show
    from choreography.showfile import write_show
    from choreography.source import parse_show
    from link.keys import init_master, provision_drone

    src = tmp_path / "short.toml"
    src.write_text(show_text(SIMPLE_FORMATIONS))
    nshow = tmp_path / "short.nshow"
    write_show(compile_show(parse_show(src)), nshow)
    init_master(tmp_path / "keys")
    keys = [str(provision_drone(tmp_path / "keys", k)) for k in (1, 2)]
    # The ground's two radios: sockets of this test, so it sees the drones running (their datagrams).
    radios = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    for s in radios:
        s.bind(("127.0.0.1", 0))
        s.settimeout(1.0)
    gcs = ",".join(f"127.0.0.1:{s.getsockname()[1]}" for s in radios)
    parent = subprocess.Popen([sys.executable, "-c", PARENT, str(nshow), ",".join(keys), gcs, str(tmp_path)],
                              stdout=subprocess.PIPE, text=True, cwd=ROOT, start_new_session=True)
    drones: list[int] = []
    try:
        drones = json.loads(parent.stdout.readline())
        started = {pid: _start_time(pid) for pid in drones}
        assert len(drones) == 2 and all(started.values())
        # Both drones running: a datagram from each (sent from two different ports) within 120 s of wall.
        heard: set = set()
        end = time.monotonic() + 120.0
        while len(heard) < 2 and time.monotonic() < end:
            try:
                heard.add(radios[0].recvfrom(2048)[1])
            except socket.timeout:
                pass
        assert len(heard) == 2, "the drones never sent anything"
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=30)

        def alive():
            return [pid for pid in drones if _start_time(pid) is not None and _start_time(pid) == started[pid]]

        end = time.monotonic() + 60.0                 # generous: a loaded machine; exits take well under 1 s
        while alive() and time.monotonic() < end:
            time.sleep(0.2)
        assert alive() == [], "drone processes outlived their killed parent"
        for k in (1, 2):                              # stopped as on SIGTERM: they wrote their reports
            assert (tmp_path / f"d{k}.json").exists()
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()
        for pid in drones:
            if _start_time(pid) is not None:
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
        for s in radios:
            s.close()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl is Linux's")
def test_the_kernel_is_asked_for_sigterm_on_the_parents_death():
    code = ("from onboard.parent import parent_death_signal, set_parent_death_signal; "
            "print(parent_death_signal(), set_parent_death_signal(), parent_death_signal())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert out.stdout.split() == ["0", "True", str(int(signal.SIGTERM))]
    assert parent_death_signal() == 0                 # nothing set in this process by importing it


def test_the_watch_stops_the_drone_once_its_parent_is_gone():
    async def run(pid):
        stop = asyncio.Event()
        task = asyncio.create_task(watch_parent(pid, stop, every_s=0.01))
        for _ in range(20):                             # 20 looks at the parent
            await asyncio.sleep(0.01)
        done = stop.is_set()
        stop.set()
        await task
        return done

    assert not parent_gone(os.getppid()) and parent_gone(os.getppid() + 1)
    assert asyncio.run(run(os.getppid())) is False    # its parent alive: it runs on
    assert asyncio.run(run(os.getppid() + 1)) is True   # another pid: the parent died, we were re-parented
