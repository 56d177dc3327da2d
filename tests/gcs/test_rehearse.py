"""`nightshow rehearse` end to end: real processes per drone, the encrypted link, a UTC start."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time

import pytest

from gcs._commands import start_delay
from gcs.rehearse import RehearsalError, load_faults
from link.errors import LinkError
from tests.conftest import ROOT, SIMPLE_FORMATIONS, show_text


@pytest.fixture(scope="module")
def short_source(tmp_path_factory):
    path = tmp_path_factory.mktemp("reh") / "short.toml"
    path.write_text(show_text(SIMPLE_FORMATIONS))
    return path


@pytest.fixture(scope="module")
def tight_nshow(short_source, tmp_path_factory):
    """The short show claiming a 6 m minimum separation it does not keep (its pads are 3 m apart)."""
    import dataclasses

    from choreography.compile import compile_show
    from choreography.showfile import write_show
    from choreography.source import parse_show

    path = tmp_path_factory.mktemp("tight") / "tight.nshow"
    write_show(dataclasses.replace(compile_show(parse_show(short_source)), min_separation_m=6.0), path)
    return path


# The drones' lag behind the shared clock is this machine's speed, not the fleet's behaviour: a benchmark
# (bench/live_bursts.py), so the tests let any lag pass and assert on what the fleet did.
LAG = ("--max-lag-ms", "1e9")


def _rehearse(source, tmp_path, *extra, start=("--start-in", "4s")):
    report = tmp_path / "rehearsal.json"
    res = subprocess.run([sys.executable, "-m", "choreography.cli", "rehearse", str(source), *start,
                          "--speed", "4", "--headless", "--report", str(report), *LAG, *extra],
                         capture_output=True, text=True, timeout=1800, cwd=ROOT)   # a hung run only
    assert report.exists(), res.stdout + res.stderr
    return res, json.loads(report.read_text())


def test_short_show_every_drone_lands_on_its_pad(short_source, tmp_path):
    res, rep = _rehearse(short_source, tmp_path, "--wind", "4")        # the accuracy targets' 4 m/s
    assert res.returncode == 0, res.stdout + res.stderr
    assert "every drone landed on its pad" in res.stdout
    assert set(rep["drones"]) == {"1", "2", "3", "4"}
    for v in rep["drones"].values():
        assert v["final_state"] == "landed" and v["landed_on_pad"]
        assert not any(e["mode"] in ("safety_landing", "safety_descending", "terminated") for e in v["events"])
        assert v["rms_error_m"] < 0.3 and v["max_error_m"] < 1.0
    assert rep["failures"] == []                      # among them: flown separation above the limit
    assert "flown separation: " in res.stdout
    assert rep["min_separation_flown_m"] >= max(rep["min_separation_required_m"] - 1.0,
                                                rep["min_separation_required_m"] / 2)
    # Nothing wrong, nothing flagged (a checkout with uncommitted changes flies "firmware dirty").
    assert all(set(rep["tiles"][k][1]) <= {"firmware dirty"} for k in rep["drones"]), rep["tiles"]
    for link in rep["link"]:
        assert set(link) == {"sent", "received", "lost", "duplicates", "rejected", "downlink"}
        assert link["sent"] > 100 and link["received"] >= 0.99 * link["sent"]
        # Nothing forged or broken. A handshake copy that comes after its handshake is over (a retry on a
        # loaded machine, answered on the other link first) is authentic and dropped as `stale_handshake`.
        benign = {"stale_handshake"}
        assert set(link["rejected"]) <= benign and set(link["downlink"]["rejected"]) <= benign, link
        assert sum(link["rejected"].values()) + sum(link["downlink"]["rejected"].values()) <= 4, link
        assert link["downlink"]["received"] >= 0.99 * link["downlink"]["sent"] > 0
    assert "air" not in rep                          # no link faults: no relay
    assert math.isclose(math.hypot(*rep["wind_mps"]), 4.0, rel_tol=1e-3) and rep["wind_mps"][2] == 0.0
    assert 0 < rep["drone_cores"] < 2 and rep["step_cpu_ms"] > 0
    for v in rep["drones"].values():                  # the ground's time sync finds each drone's clock error
        assert abs(v["clock_offset_measured_ms"] - v["clock_offset_ms"]) <= v["clock_sync_rtt_ms"] / 2 + 0.002


def test_faulty_drones_take_their_precautions_and_the_rest_finish(tight_nshow, tmp_path):
    # RC lost on a rear-row drone just after take-off (a safety landing where nobody passes below)
    # and a primary IMU failure (the secondary takes over). Where a safety landing on the spot has
    # others flying through its column, or a return home runs on the 1.5 m backup GPS in this 3 m
    # pad grid, drones come within a metre: the rehearsal's flown separation reports it.
    res, rep = _rehearse(tight_nshow, tmp_path, "--fault", "1:rc_loss@7.5", "--fault", "4:imu1_fail@8",
                         "--fault", "2:link_loss@9", "--fault", "3:clock_offset=200@8")
    assert res.returncode == 1                        # not every drone finished the show
    d = rep["drones"]
    assert d["1"]["final_state"] == "safety_landing"
    assert any(e["cause"] == "RC link lost" for e in d["1"]["events"])
    for k in ("2", "3"):
        assert d[k]["final_state"] == "landed" and d[k]["landed_on_pad"]
    # link_loss: the drone hears nothing although the ground keeps sending; 10 s later it goes home
    # (the last datagram it heard came up to one heartbeat before the fault: the ground beats every
    # simulated second on a 0.1 s wall tick, up to 1.4 s apart at 4x; a halved timeout is far outside).
    home = [e for e in d["2"]["events"] if e["mode"] == "return_home"]
    assert home and home[0]["cause"] == "GCS link silent over 10 s" and 8.0 <= home[0]["t"] - 9.0 <= 10.1
    # clock_offset: the ground's time sync measures the 200 ms (within half its round trip, however loaded
    # the machine), and the drone's tile says so.
    three = d["3"]
    assert 195 < three["clock_offset_ms"] < 205               # its clock error plus the injected 200 ms
    assert abs(three["clock_offset_measured_ms"] - three["clock_offset_ms"]) <= three["clock_sync_rtt_ms"] / 2 + 0.002
    assert any(r.startswith("clock +") for r in rep["tiles"]["3"][1]), rep["tiles"]["3"]
    assert d["4"]["final_state"] == "landed" and d["4"]["landed_on_pad"]     # the secondary IMU took over
    assert any("secondary IMU took over" in e["cause"] for e in d["4"]["events"])
    assert rep["min_separation_flown_m"] > 1.0        # nobody collided
    # ... but closer than this show's claimed 6 m allows: the run fails naming the pair and the time.
    pair = rep["min_separation_pair"]
    line = next(f for f in rep["failures"] if f.startswith("drones "))
    assert line.startswith(f"drones {pair[0]} and {pair[1]} flew ") and "below 5.00 m" in line
    assert f"FAILED: " in res.stdout and line in res.stdout


def _alive(pid: int) -> bool:
    """Whether `pid` is a live (not zombie) drone process of ours."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            state = f.read().rsplit(")", 1)[1].split()[0]
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            cmd = f.read()
    except OSError:
        return False
    return state != "Z" and b"emulate" in cmd


def test_ctrl_c_lands_every_drone_where_it_is_and_stops_cleanly(short_source, tmp_path):
    report = tmp_path / "rehearsal.json"
    # Its own process group, as a terminal's foreground job: Ctrl-C signals the whole group.
    p = subprocess.Popen([sys.executable, "-m", "choreography.cli", "rehearse", str(short_source), "--start-in", "4s",
                          "--speed", "4", "--headless", "--report", str(report), *LAG], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, cwd=ROOT, start_new_session=True)
    try:
        # Signalled when the rehearsal says every drone is flying the show (its progress line on stderr),
        # however long a loaded machine took to get there: no sleep to guess it.
        lines = []
        while not any("every drone is flying the show" in ln for ln in lines):
            line = p.stderr.readline()
            assert line, "".join(lines) + p.stdout.read()
            lines.append(line)
        os.killpg(p.pid, signal.SIGINT)
        out, err = p.communicate(timeout=1800)                    # a hung run only
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, out + err
    assert "take-off at simulated UTC" in out and "interrupted: landing every drone" in out
    assert "Traceback" not in err
    rep = json.loads(report.read_text())
    assert rep["interrupted"] == "SIGINT" and rep["failures"] == ["interrupted (SIGINT)"]   # all landed
    for k, v in rep["drones"].items():
        assert v["final_state"] == "landed", (k, v["events"])
        assert any(e["mode"] == "land" and e["cause"] == "operator command" for e in v["events"])
        assert not any(e["cause"] == "show complete" for e in v["events"])
    assert rep["min_separation_flown_m"] > 1.0
    assert len(rep["drone_pids"]) == 4 and not any(_alive(p) for p in rep["drone_pids"])   # it reaped them all


def test_bad_source_exits_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[show\n")
    # The timeout only ends a hung run: a loaded machine's slow start is no failure.
    res = subprocess.run([sys.executable, "-m", "choreography.cli", "rehearse", str(bad), "--headless"],
                         capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert res.returncode == 2 and "not valid TOML" in res.stderr and "Traceback" not in res.stderr


FAULTS = """
[[drone]]
drone = 4
fault = "imu1_fail"
at = 8

[[link]]
kind = "radio_down"   # radio 2 dies 10 s into the show and comes back at 30 s
radio = 2
from = 10
until = 30

[[link]]
kind = "burst"        # radio 1 fades: 10 % of the time, 300 ms on average
radio = 1
percent = 10
mean_ms = 300

[[link]]
kind = "forge"        # an attacker on both radios from 5 s on
rate_hz = 20
from = 5
"""


def test_link_faults_from_a_file(short_source, tmp_path):
    faults = tmp_path / "faults.toml"
    faults.write_text(FAULTS)
    res, rep = _rehearse(short_source, tmp_path, "--faults", str(faults), "--link-fault", "loss:percent=5")
    assert res.returncode == 0, res.stdout + res.stderr
    d = rep["drones"]
    assert all(v["final_state"] == "landed" and v["landed_on_pad"] for v in d.values())
    assert any("secondary IMU took over" in e["cause"] for e in d["4"]["events"])
    air1, air2 = rep["air"]
    assert air2["dropped_up"] > 100 and air2["dropped_down"] > 0            # the dead radio
    assert air1["dropped_up"] > 0.05 * air1["up"]                           # fades plus 5 % loss
    radio1, radio2 = rep["link"]
    assert radio2["lost"] > 100            # the gap shows when radio 2 comes back
    assert radio1["lost"] > 0.05 * radio1["sent"]
    for link, air in zip(rep["link"], rep["air"]):
        forged = sum(air["forged"].values())
        # 20 Hz from show time 5 s to the landing: over 100 of each radio's forgeries, all eight kinds.
        assert forged > 100 and set(air["forged"]) == {"random", "bit_flip", "replay", "moved_counter",
                                                       "unknown_sender", "wrong_key", "oversized", "forged_handshake"}
        caught = sum(link["rejected"].values()) + sum(link["downlink"]["rejected"].values())
        assert caught >= 0.8 * forged      # replays of copies first taken on the other radio count as duplicates
        assert {"bad_tag", "unknown_sender", "wrong_key", "oversized"} <= set(link["rejected"])
    assert rep["min_separation_flown_m"] > 1.5 - 0.3
    assert "air, radio 2: dropped" in res.stdout


def test_a_utc_start_time_puts_t1_at_that_instant(short_source, tmp_path):
    # Simulated UTC equals UTC at launch and runs 4x. How long the processes take to start is the
    # machine's load, not the feature: when the rehearsal says the time came before the fleet was ready
    # (its own message, exit 2), the run is repeated with four times the lead. Once t1 is announced the
    # test has what it checks and lands the fleet (Ctrl-C) instead of flying the show.
    report = tmp_path / "rehearsal.json"
    lead = 100
    for _ in range(4):
        target = math.floor(time.time()) + lead
        hhmmss = time.strftime("%H:%M:%S", time.gmtime(target))
        p = subprocess.Popen([sys.executable, "-m", "choreography.cli", "rehearse", str(short_source), "--start-at",
                              hhmmss, "--speed", "4", "--headless", "--report", str(report), *LAG],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, start_new_session=True)
        try:
            out = []
            while not any("take-off at simulated UTC" in ln for ln in out):
                line = p.stdout.readline()
                if not line:
                    break
                out.append(line)
            if out and "take-off at simulated UTC" in out[-1]:
                os.killpg(p.pid, signal.SIGINT)
            rest, err = p.communicate(timeout=1800)                  # a hung run only
        finally:
            if p.poll() is None:
                p.kill()
        if p.returncode == 2 and any(w in err for w in ("in the past", "less than 5 s from now", "was ready only")):
            lead *= 4
            continue
        break
    assert p.returncode in (0, 130), "".join(out) + rest + err
    rep = json.loads(report.read_text())
    assert abs(rep["t1_utc"] - target) < 0.02              # t1 on the 20 ms grid at the asked instant
    assert f"take-off at simulated UTC {rep['t1_utc']:.3f}" in out[-1]


def test_faults_file_errors_name_the_file_and_the_entry(tmp_path):
    f = tmp_path / "f.toml"
    cases = [
        ('[[drone]]\ndrone = 2\nfault = "gps_los"\nat = 3\n', "[[drone]] #1: unknown fault 'gps_los'"),
        ("[[drone]]\ndrone = 2\nat = 3\n", "[[drone]] #1: needs drone, fault and at"),
        ('[[link]]\nkind = "loss"\n', "[[link]] #1: loss needs percent"),
        ('[[link]]\nkind = "radio_down"\n[[link]]\nkind = "jam"\n', "[[link]] #2: kind must be one of"),
        ('[[link]]\nkind = "loss"\npercent = "lots"\n', "parameters must be numbers"),
        ("[[radio]]\n", "unknown section(s) radio"),
        ("[[link]\n", "not valid TOML"),
    ]
    for text, says in cases:
        f.write_text(text)
        with pytest.raises(RehearsalError) as exc:
            load_faults(f)
        assert str(exc.value).startswith(f"{f}: ") and says in str(exc.value), (text, str(exc.value))
    f.write_text('[[drone]]\ndrone = 3\nfault = "gust"\nvalue = [6, 0, 0]\nat = 20\n')
    assert load_faults(f) == (("3:gust=[6, 0, 0]@20",), ())
    with pytest.raises(RehearsalError, match="cannot read"):
        load_faults(tmp_path / "missing.toml")


def test_start_at_is_the_next_such_utc_time_and_refuses_the_past():
    noon = 1_797_163_200.0                               # 12:00:00 UTC
    assert start_delay("12:10", noon) == 600
    assert start_delay("11:59:00", noon + 43200 - 30) == 43170         # from 23:59:30 to 11:59 next morning
    with pytest.raises(LinkError, match="10 min in the past"):
        start_delay("11:50", noon)
    with pytest.raises(LinkError, match="less than 5 s from now"):
        start_delay("12:00:03", noon)
    for bad in ("25:00", "12:60", "noon", "12", "12:00:00:00", "-1:30"):
        with pytest.raises(LinkError, match="expected HH:MM or HH:MM:SS"):
            start_delay(bad, noon)


def test_bad_fault_flags_exit_2_before_anything_starts(short_source):
    for flag in (["--fault", "3:gps_lost@10"], ["--link-fault", "loss:percent=150"],
                 ["--link-fault", "radio_down:radio=3"], ["--wind", "-4"]):
        res = subprocess.run([sys.executable, "-m", "choreography.cli", "rehearse", str(short_source), "--headless",
                              *flag], capture_output=True, text=True, timeout=900, cwd=ROOT)
        assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
        assert len(res.stderr.strip().splitlines()) == 1
