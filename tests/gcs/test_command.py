"""`nightshow command` end to end: a live drone process, a recording relay, restarts on either side, replays.

Through the command line and raw UDP only: the relay sees what a radio would (nothing is decrypted), keeps
every datagram, and replays the earlier sessions' datagrams into the later ones.
"""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import time

import pytest

from choreography.cli import main
from gcs.command import parse_drones
from gcs.errors import GcsError
from link.air import Air
from tests.browser.conftest import free_port, serving, wait
from tests.conftest import ROOT, SIMPLE_FORMATIONS, show_text


class RecordingRelay(Air):
    """The rehearsal's air without faults, keeping every datagram that crosses it, both ways."""

    def __init__(self, ground):
        super().__init__(ground, [], show_time=lambda: None, sim_now=lambda: 0.0)
        self.up: list[tuple[int, tuple, bytes]] = []
        self.down: list[tuple[int, tuple, bytes]] = []
        self.loop = None

    def _from_drone(self, r, data, addr):
        self.up.append((r, addr, bytes(data)))
        super()._from_drone(r, data, addr)

    def _from_ground(self, r, data, drone_addr):
        self.down.append((r, drone_addr, bytes(data)))
        super()._from_ground(r, data, drone_addr)

    def replay(self, up, down, drone_addrs):
        """Send recorded datagrams again: drone-to-ground ones to the ground, the others to the drone now."""
        for r, addr, data in up:
            sock = self._upstream[r].get(addr) or next(iter(self._upstream[r].values()))
            sock.sendto(data, self.ground[r])
        for r, _, data in down:
            self._front[r].sendto(data, drone_addrs[r])


@pytest.fixture(scope="module")
def fleet_files(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("command")
    src = tmp / "show.toml"
    src.write_text(show_text(SIMPLE_FORMATIONS))
    nshow = tmp / "show.nshow"
    assert main(["compile", str(src), "-o", str(nshow)]) == 0
    assert main(["keys", "init", str(tmp / "keys")]) == 0
    assert main(["keys", "provision", str(tmp / "keys"), "--drone", "1-4"]) == 0
    return tmp, nshow


def _drone(tmp, nshow, front, report):
    gcs = ",".join(f"{h}:{p}" for h, p in front)
    return subprocess.Popen([sys.executable, "-m", "choreography.cli", "emulate", str(nshow), "--live", "--drone", "1",
                             "--keys", str(tmp / "keys" / "drone_001.key"), "--gcs", gcs, "--bind", "127.0.0.1",
                             "--state-dir", str(tmp / "state"), "--report-file", str(report)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=ROOT)


def _command(capsys, tmp, links, *args):
    argv = ["command", "--keys", str(tmp / "keys"), "--drone", "1", "--timeout", "15"]
    for h, p in links:
        argv += ["--link", f"{h}:{p}"]
    t0 = time.monotonic()
    status = main(argv + list(args))
    out = capsys.readouterr().out
    return status, out, time.monotonic() - t0


def _stop(proc):
    proc.terminate()                                 # SIGTERM: the drone writes its report and exits
    try:
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    assert proc.returncode == 0, proc.stderr.read().decode()


def test_commands_survive_restarts_on_either_side_and_replays_never_repeat_them(fleet_files, capsys):
    tmp, nshow = fleet_files
    ground = [("127.0.0.1", free_port()), ("127.0.0.1", free_port())]
    state = {}

    async def run_relay(stop):
        relay = RecordingRelay(ground)
        state["front"] = await relay.start()
        relay.loop = asyncio.get_running_loop()
        state["relay"] = relay
        await stop.wait()
        relay.close()

    with serving(run_relay):
        wait(lambda: "relay" in state, "the relay")
        relay = state["relay"]
        first = _drone(tmp, nshow, state["front"], tmp / "run1.json")
        try:
            wait(lambda: relay.up, "the drone's first handshake", 60)
            status, out, _ = _command(capsys, tmp, ground, "abort")
            assert status == 0 and "drone 1: abort accepted (session " in out, out
            # The command tool restarts (a new ground process): the drone is hinted and shakes hands again.
            status, out, _ = _command(capsys, tmp, ground, "origin_sync", "--show", str(nshow))
            assert status == 0 and "origin_sync accepted" in out, out
            status, out, _ = _command(capsys, tmp, ground, "land")
            assert status == 1 and "land refused: not flying" in out and "not accepted: 1 (refused" in out, out
            drone_addrs = [next(a for r, a, _ in relay.up if r == k) for k in range(2)]
            # Every datagram of the three earlier sessions, into the drone and into a fourth ground.
            earlier_up, earlier_down = list(relay.up), list(relay.down)
            relay.loop.call_soon_threadsafe(relay.replay, [], earlier_down, drone_addrs)
            replaying = {"on": True}

            def keep_replaying():
                if replaying["on"]:
                    relay.replay(earlier_up, earlier_down, drone_addrs)
                    relay.loop.call_later(0.05, keep_replaying)

            relay.loop.call_soon_threadsafe(keep_replaying)
            status, out, _ = _command(capsys, tmp, ground, "abort")
            replaying["on"] = False
            assert status == 0 and "abort accepted" in out, out
        finally:
            _stop(first)
        # The drone restarts (a new process, the same key and state directory).
        second = _drone(tmp, nshow, state["front"], tmp / "run2.json")
        try:
            n_up = len(relay.up)
            wait(lambda: len(relay.up) > n_up, "the restarted drone's handshake", 60)
            status, out, took = _command(capsys, tmp, ground, "abort")
            assert status == 0 and "abort accepted" in out, out
            assert took < 10.0
            drone_addrs = [next(a for r, a, _ in reversed(relay.up) if r == k) for k in range(2)]
            relay.loop.call_soon_threadsafe(relay.replay, [], list(relay.down), drone_addrs)
            time.sleep(0.5)
        finally:
            _stop(second)
    one = json.loads((tmp / "run1.json").read_text())
    two = json.loads((tmp / "run2.json").read_text())
    assert [c["command"] for c in one["commands_accepted"]] == ["abort", "origin_sync", "abort"]
    assert [c["command"] for c in one["commands_refused"]] == ["land"]
    assert [c["command"] for c in two["commands_accepted"]] == ["abort"] and not two["commands_refused"]
    sessions = [c["session"] for c in one["commands_accepted"] + one["commands_refused"] + two["commands_accepted"]]
    assert len(set(sessions)) == 5                                   # five ground processes, five sessions
    # The replays were seen and refused (by reason), never obeyed.
    refused = {}
    for rep in (one, two):
        for link in rep["received"]:
            for reason, n in link["rejected"].items():
                refused[reason] = refused.get(reason, 0) + n
    assert refused.get("stale_handshake", 0) + refused.get("unknown_session", 0) + refused.get("replayed", 0) > 10
    log = [json.loads(line) for line in (tmp / "state" / "drone_001.log").read_text().splitlines()]
    audited = [(e["command"], e["result"]) for e in log if "command" in e]
    assert audited == [("abort", "accepted"), ("origin_sync", "accepted"), ("land", "refused"),
                       ("abort", "accepted"), ("abort", "accepted")]


def test_bad_input_is_one_line_and_exit_2(fleet_files, capsys):
    tmp, nshow = fleet_files
    keys = str(tmp / "keys")
    cases = [
        (["terminate", "--drone", "1"], "add --confirm"),
        (["takeoff", "--drone", "1"], "add --show"),
        (["takeoff", "--drone", "1", "--show", str(nshow), "--in", "2"], "at least 5 s"),
        (["land", "--drone", "1-x"], "--drone '1-x'"),
        (["land", "--drone", "300"], "1..254"),
        (["land", "--drone", "7", "--show", str(nshow)], "drone 7 is not in the show"),
        (["land", "--drone", "1", "--timeout", "0"], "--timeout"),
    ]
    for args, says in cases:
        status = main(["command", "--keys", keys, "--link", f"127.0.0.1:{free_port()}", *args])
        err = capsys.readouterr().err
        assert status == 2 and says in err and len(err.strip().splitlines()) == 1, (args, err)
    status = main(["command", "--keys", str(tmp / "nokeys"), "--link", "127.0.0.1:1", "--drone", "1", "land"])
    assert status == 2 and "not found" in capsys.readouterr().err
    status = main(["command", "--keys", keys, "--link", "localhost", "--drone", "1", "land"])
    assert status == 2 and "expected HOST:PORT" in capsys.readouterr().err


def test_a_drone_never_heard_is_named_and_exit_1(fleet_files, capsys):
    tmp, _ = fleet_files
    status = main(["command", "--keys", str(tmp / "keys"), "--link", f"127.0.0.1:{free_port()}", "--drone", "all",
                   "--timeout", "0.3", "return_home"])
    out = capsys.readouterr().out
    assert status == 1
    assert out.splitlines()[:4] == [f"drone {n}: not heard on any link" for n in range(1, 5)]
    assert "return_home: 0 of 4 drone(s) accepted; not accepted: 1 (not heard), 2 (not heard)" in out


def test_the_ground_stations_lock_and_ports_keep_a_second_ground_out(fleet_files, capsys):
    from link.keys import lock_key, master_path

    tmp, _ = fleet_files
    with lock_key(master_path(tmp / "keys")):                       # as a running `nightshow gcs` holds it
        status = main(["command", "--keys", str(tmp / "keys"), "--link", f"127.0.0.1:{free_port()}", "--drone", "1",
                       "land"])
        assert status == 2 and "in use by another running process" in capsys.readouterr().err


def test_drone_lists():
    assert parse_drones("3", "/nonexistent", None) == (3,)
    assert parse_drones("1-3,7", "/nonexistent", None) == (1, 2, 3, 7)
    assert parse_drones("all", "/nonexistent", 5) == (1, 2, 3, 4, 5)
    with pytest.raises(GcsError, match="no drone key files"):
        parse_drones("all", "/nonexistent", None)
