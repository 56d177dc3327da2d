"""`nightshow rehearse` end to end: real processes per drone, the encrypted link, a UTC start."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.conftest import ROOT, SIMPLE_FORMATIONS, show_text


@pytest.fixture(scope="module")
def short_source(tmp_path_factory):
    path = tmp_path_factory.mktemp("reh") / "short.toml"
    path.write_text(show_text(SIMPLE_FORMATIONS))
    return path


def _rehearse(source, tmp_path, *extra):
    report = tmp_path / "rehearsal.json"
    res = subprocess.run([sys.executable, "-m", "choreography.cli", "rehearse", str(source), "--start-in", "4s",
                          "--speed", "4", "--headless", "--report", str(report), *extra],
                         capture_output=True, text=True, timeout=400, cwd=ROOT)
    return res, json.loads(report.read_text())


def test_short_show_every_drone_lands_on_its_pad(short_source, tmp_path):
    res, rep = _rehearse(short_source, tmp_path)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "every drone landed on its pad" in res.stdout
    assert set(rep["drones"]) == {"1", "2", "3", "4"}
    for v in rep["drones"].values():
        assert v["final_state"] == "landed" and v["landed_on_pad"]
        assert not any(e["mode"] in ("safety_landing", "safety_descending", "terminated") for e in v["events"])
        assert v["rms_error_m"] < 0.15 and v["max_error_m"] < 1.0
    assert rep["start_spread_ms"] < 5.0 * 4          # the 5 ms target is at K = 1; at K = 4 it is in simulated ms
    assert rep["kept_up"] and rep["max_lag_ms"] < 1000  # the drones kept up with the shared clock
    assert rep["min_separation_flown_m"] >= 1.5 - 0.3
    assert abs(rep["min_separation_flown_m"] - rep["min_separation_planned_m"]) < 0.3
    for link in rep["link"]:
        assert set(link) == {"sent", "received", "lost", "duplicates", "rejected"}
        assert link["sent"] > 100 and link["received"] >= 0.99 * link["sent"]


def test_faulty_drones_take_their_precautions_and_the_rest_finish(short_source, tmp_path):
    # RC lost on a rear-row drone just after take-off (a safety landing where nobody passes below)
    # and a primary IMU failure (the secondary takes over). Where a safety landing on the spot has
    # others flying through its column, or a return home runs on the 1.5 m backup GPS in this 3 m
    # pad grid, drones come within a metre: the rehearsal's flown separation reports it.
    res, rep = _rehearse(short_source, tmp_path, "--fault", "1:rc_loss@7.5", "--fault", "4:imu1_fail@8")
    assert res.returncode == 1                        # not every drone finished the show
    d = rep["drones"]
    assert d["1"]["final_state"] == "safety_landing"
    assert any(e["cause"] == "RC link lost" for e in d["1"]["events"])
    for k in ("2", "3"):
        assert d[k]["final_state"] == "landed" and d[k]["landed_on_pad"]
    assert d["4"]["final_state"] == "landed" and d["4"]["landed_on_pad"]     # the secondary IMU took over
    assert any("secondary IMU took over" in e["cause"] for e in d["4"]["events"])
    assert rep["min_separation_flown_m"] > 1.0        # nobody collided


def test_bad_source_exits_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[show\n")
    res = subprocess.run([sys.executable, "-m", "choreography.cli", "rehearse", str(bad), "--headless"],
                         capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert res.returncode == 2 and "not valid TOML" in res.stderr and "Traceback" not in res.stderr
