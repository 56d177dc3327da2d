"""Import and export end to end through `nightshow`: the real test show, our own shows both ways, errors."""

from __future__ import annotations

import io
import json
import re
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from choreography.cli import main
from choreography.showfile import read_show
from choreography.skybrush import skyb, skyc
from choreography.skybrush.bytecode import run_program
from choreography.skybrush.convert import EXPORT_TOLERANCE_M, export_skyb, export_skyc, import_skyc
from tests.choreography.skybrush import SHARED
from tests.conftest import ROOT


@pytest.fixture(scope="module")
def s16(tmp_path_factory, singapore16):
    """The bundled show's `.nshow` (the run-wide compile, as `nightshow compile` writes it)."""
    from choreography.showfile import write_show

    out = tmp_path_factory.mktemp("s16") / "s16.nshow"
    write_show(singapore16, out)
    return out


def test_import_the_skybrush_test_show_validate_and_emulate(tmp_path, capsys):
    out = tmp_path / "t.nshow"
    assert main(["compile", str(SHARED / "test-show.skyc"), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "imported" in text and "validation: PASSED" in text
    assert "a climb from the pad was added" in text and "velocity jumps" in text
    show = read_show(out)
    assert show.n_drones == 3 and show.validation.passed
    # The climb starts on the pad and meets the Skybrush trajectory at its first point.
    for i, tr in enumerate(show.trajectories):
        assert np.allclose(tr.evaluate(0.0), show.home[i])
        assert np.allclose(tr.evaluate(tr.breaks[-1]), [show.home[i][0], show.home[i][1], 0.0], atol=1e-9)
    sky = skyc.read_skyc(SHARED / "test-show.skyc")
    shift = float(re.search(r"show time 0 is Skybrush time ([0-9.]+) s", text).group(1))
    t_sky = sky.drones[0].trajectory.times_s[5]
    got = show.trajectories[0].evaluate(t_sky - shift)
    assert np.allclose(got, sky.drones[0].trajectory.segments[4][-1], atol=1e-9)
    # Lights decoded from the bytecode.
    tl = run_program(sky.drones[0].lights)
    t = np.arange(0.0, show.duration_s, 0.1)
    prog = tl.color_at(np.rint((t + shift) * 1000).astype(np.int64))
    assert np.abs(show.lights[0].evaluate(t) - prog).max() <= 1.0 and prog.std() > 10
    assert main(["validate", str(out)]) == 0
    assert main(["emulate", str(out), "--batch", "--report", str(tmp_path / "emu.json")]) == 0
    rep = json.loads((tmp_path / "emu.json").read_text())
    assert all(d["final_state"] == "landed" for d in rep["drones"].values())


def _skyc_bytes(spec_extra: dict, points: list, home=(0, 0, 0), n=2, spacing=5.0) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        drones = []
        for i in range(n):
            pts = [[t, [p[0] + i * spacing, p[1], p[2]], [[c[0] + i * spacing, c[1], c[2]] for c in ctrl]]
                   for t, p, ctrl in points]
            zf.writestr(f"d{i}.json", json.dumps({"version": 1, "points": pts}))
            drones.append({"settings": {"home": [home[0] + i * spacing, home[1], home[2]],
                                        "trajectory": {"$ref": f"./d{i}.json"}}})
        zf.writestr("show.json", json.dumps({"version": 1, "swarm": {"drones": drones}, **spec_extra}))
    return buf.getvalue()


SMOOTH = [[0, [0, 0, 0], []], [8, [0, 0, 10], [[0, 0, 0], [0, 0, 10]]], [18, [10, 0, 10], [[0, 0, 10], [10, 0, 10]]],
          [26, [10, 0, 0], [[10, 0, 10], [10, 0, 0]]]]


SHORT = [[0, [0, 0, 0], []], [4, [0, 0, 5], [[0, 0, 0], [0, 0, 5]]], [8, [0, 0, 0], [[0, 0, 5], [0, 0, 0]]]]


def test_a_show_that_breaks_a_limit_is_refused_with_drones_and_time(tmp_path, capsys):
    src = tmp_path / "close.skyc"
    src.write_bytes(_skyc_bytes({"settings": {"validation": {"minDistance": 8.0}}}, SHORT, spacing=5.0))
    assert main(["compile", str(src), "-o", str(tmp_path / "x.nshow")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "separation" in err and "drones 1 and 2" in err and "t=" in err
    assert not (tmp_path / "x.nshow").exists()


def test_speed_limit_from_the_file_and_geofence_polygon(tmp_path, capsys):
    src = tmp_path / "fast.skyc"
    src.write_bytes(_skyc_bytes({"settings": {"validation": {"maxVelocityXY": 0.5}}}, SMOOTH))
    assert main(["compile", str(src), "-o", str(tmp_path / "x.nshow")]) == 2
    assert "horizontal speed" in capsys.readouterr().err
    fence = {"settings": {"geofence": {"version": 1, "polygons": [
        {"isInclusion": True, "points": [[8, 20, 0], [-20, 20, 0], [-20, -20, 0], [8, -20, 0]]}]}}}
    src.write_bytes(_skyc_bytes(fence, SMOOTH))
    assert main(["compile", str(src), "-o", str(tmp_path / "x.nshow")]) == 2
    assert "outside the geofence polygons" in capsys.readouterr().err


def test_cues_music_origin_travel_in_and_out(tmp_path):
    extra = {"environment": {"type": "outdoor", "location": {"origin": [474962880, 190476350, 120000],
                                                             "orientation": 20.0}},
             "media": {"audio": {"data": {"$ref": "./assets/a.mp3"}, "mediaType": "audio/mpeg", "startTime": 1.5}},
             "settings": {"cues": {"version": 1, "items": [{"name": "drop", "time": 9.0}]}}}
    raw = _skyc_bytes(extra, SMOOTH)
    buf = io.BytesIO(raw)
    with zipfile.ZipFile(buf, "a") as zf:
        zf.writestr("assets/a.mp3", b"ID3 not really music")
    src = tmp_path / "m.skyc"
    src.write_bytes(buf.getvalue())
    out = tmp_path / "m.nshow"
    assert main(["compile", str(src), "-o", str(out)]) == 0
    show = read_show(out)
    assert show.music.data == b"ID3 not really music" and show.music.offset_s == pytest.approx(1.5)
    assert show.cues[0].name == "drop" and show.cues[0].t_s == pytest.approx(9.0)
    assert show.origin.lat_deg == pytest.approx(47.496288) and show.heading_deg == 20.0
    back = tmp_path / "back.skyc"
    assert main(["export-skyc", str(out), "-o", str(back)]) == 0
    sky = skyc.read_skyc(back)
    assert sky.audio.data == b"ID3 not really music" and sky.audio.start_time_s == pytest.approx(1.5)
    assert sky.cues[0].time_s == pytest.approx(9.0) and sky.origin == pytest.approx((show.origin.lat_deg, show.origin.lon_deg, show.origin.amsl_m))


def _deviation(show, times_fn, n=4001):
    worst = 0.0
    for i, tr in enumerate(show.trajectories):
        t = np.linspace(0, show.duration_s, n)
        worst = max(worst, float(np.linalg.norm(times_fn(i, t) - tr.evaluate(t), axis=1).max()))
    return worst


def test_export_skyc_is_within_a_centimetre_and_reads_back(s16, tmp_path, capsys):
    out = tmp_path / "s16.skyc"
    assert main(["export-skyc", str(s16), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "certified bound" in text
    show = read_show(s16)
    sky = skyc.read_skyc(out)

    def ev(i, t):
        tr = sky.drones[i].trajectory
        k = np.clip(np.searchsorted(tr.times_s, t, side="right") - 1, 0, len(tr.segments) - 1)
        u = np.clip((t - tr.times_s[k]) / (tr.times_s[k + 1] - tr.times_s[k]), 0, 1)
        from choreography.skybrush.bezier import bezier_eval
        return np.array([bezier_eval(tr.segments[kk][:, None], np.array([uu]))[0] for kk, uu in zip(k, u)])

    assert _deviation(show, ev, 1501) <= EXPORT_TOLERANCE_M
    assert all(len(seg) == 4 for d in sky.drones for seg in d.trajectory.segments)     # cubic everywhere
    # Lights as bytecode: the program's colours follow the compiled keys.
    tl = run_program(sky.drones[0].lights)
    t = np.arange(0, show.duration_s, 0.5)
    assert np.abs(tl.color_at(np.rint(t * 1000).astype(np.int64)) - show.lights[0].evaluate(t)).max() <= 1.0
    assert sky.validation["minDistance"] == show.min_separation_m


def test_export_skyb_v2_crc_within_a_centimetre_and_inspect(s16, tmp_path, capsys):
    d = tmp_path / "skyb"
    assert main(["export-skyb", str(s16), str(d)]) == 0
    assert "version 2 with CRC32" in capsys.readouterr().out
    files = sorted(d.glob("*.skyb"))
    assert len(files) == 16 and not list(d.glob(".*"))
    show = read_show(s16)
    for i, f in enumerate(files):
        sk = skyb.read_skyb(f)
        assert sk.version == 2 and sk.crc_ok and sk.trajectory.duration_ms.max() < 65000
        tr = sk.trajectory.to_trajectory()
        t = np.linspace(0, show.duration_s, 3001)
        assert np.linalg.norm(tr.evaluate(t) - show.trajectories[i].evaluate(t), axis=1).max() <= EXPORT_TOLERANCE_M
        assert sk.rth_plan is not None and len(sk.rth_plan.entries) > 10
        assert np.allclose(sk.rth_plan.points_mm[0] / 1000, show.home[i], atol=0.002)
    assert main(["inspect", str(files[0])]) == 0
    text = capsys.readouterr().out
    for word in ("skyb version 2", "CRC32 ok", "trajectory", "cubic", "lights", "rth plan", "comment"):
        assert word in text
    csv_dir = tmp_path / "csv"
    assert main(["export-csv", str(d), str(csv_dir)]) == 0
    rows = np.loadtxt(csv_dir / "drone_01.csv", delimiter=",", skiprows=1)
    assert rows.shape[1] == 13
    assert np.abs(rows[:, 1:4] - show.trajectories[0].evaluate(rows[:, 0])).max() <= EXPORT_TOLERANCE_M + 1e-6


def test_export_csv_on_a_real_skyb(tmp_path):
    assert main(["export-csv", str(SHARED / "forward_left_back.skyb"), str(tmp_path)]) == 0
    rows = np.loadtxt(tmp_path / "drone_01.csv", delimiter=",", skiprows=1)
    ref = json.loads((SHARED / "forward_left_back.libskybrush.json").read_text())
    s = np.array(ref["samples"])
    k = np.searchsorted(rows[:, 0], 1.0)
    j = np.argmin(np.abs(s[:, 0] - 1.0))
    assert np.allclose(rows[k, 1:4] * 1000, s[j, 1:4], atol=0.5)


def test_cli_errors_are_one_line_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.skyb"
    bad.write_bytes((SHARED / "hover_3m_with_rth_plan.skyb").read_bytes()[:40])
    assert main(["inspect", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "truncated" in err
    notzip = tmp_path / "x.skyc"
    notzip.write_bytes(b"nope")
    res = subprocess.run([sys.executable, "-m", "choreography.cli", "compile", str(notzip), "-o",
                          str(tmp_path / "y.nshow")], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 2 and "not a Skybrush compiled show" in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "y.nshow").exists()


def test_a_show_too_far_from_its_origin_for_skyb_is_refused(tmp_path):
    far = [[t, [p[0] + 1500.0, p[1], p[2]], [[c[0] + 1500.0, c[1], c[2]] for c in ctrl]] for t, p, ctrl in SMOOTH]
    src = tmp_path / "far.skyc"
    src.write_bytes(_skyc_bytes({}, far, home=(1500.0, 0, 0)))
    out = tmp_path / "far.nshow"
    assert main(["compile", str(src), "-o", str(out)]) == 0
    from choreography.skybrush.errors import SkybrushExportError
    with pytest.raises(SkybrushExportError, match=r"coordinates up to 1515 m need a .skyb scale of 47 mm"):
        export_skyb(read_show(out))
    sky, report = export_skyc(read_show(out))          # a .skyc stores floats: no such limit
    assert report.bound_m.max() <= EXPORT_TOLERANCE_M
