"""The .skyc reader and writer: the real Skybrush test show, references, assets, errors."""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest

from choreography.skybrush import skyc
from choreography.skybrush.errors import SkybrushFormatError
from tests.choreography.skybrush import SHARED


def test_reads_the_skybrush_test_show():
    s = skyc.read_skyc(SHARED / "test-show.skyc")
    assert s.title == "Test show for Skybrush Live Demo" and len(s.drones) == 3
    d = s.drones[0]
    assert np.allclose(d.home_m, [17.5, 10.0, 0.0])
    tr = d.trajectory
    assert tr.takeoff_time_s == pytest.approx(11.66)
    assert tr.times_s[0] == pytest.approx(11.66)               # shifted by takeoffTime, as skybrush.js does
    assert len(tr.segments) == 20 and all(len(seg) == 2 for seg in tr.segments)
    assert np.allclose(tr.segments[0][0], [17.5, 10.0, 1.0])
    assert d.lights[:1] == b"\x04"


def _zip(members: dict[str, object]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name, v in members.items():
            zf.writestr(name, v if isinstance(v, bytes) else json.dumps(v))
    return buf.getvalue()


def _show(**extra):
    traj = {"version": 1, "points": [[0, [0, 0, 0], []], [2, [0, 0, 5], [[0, 0, 1], [0, 0, 4]]],
                                     [4, [1, 0, 5], [[0.2, 0, 5], [0.4, 0, 5], [0.5, 0, 5], [0.6, 0, 5],
                                                     [0.7, 0, 5], [0.9, 0, 5]]], [5, [1, 0, 5], [[1, 0, 5]]]]}
    spec = {"version": 1, "meta": {"title": "t"}, "swarm": {"drones": [
        {"type": "generic", "settings": {"home": [0, 0, 0], "trajectory": {"$ref": "./d/traj.json#"},
                                         "lights": {"version": 1, "data": "BwA="}}}]}}
    spec.update(extra)
    return {"show.json": spec, "d/traj.json": traj}


def test_every_control_point_count_and_refs():
    s = skyc.decode_skyc(_zip(_show()), "x.skyc")
    segs = s.drones[0].trajectory.segments
    assert [len(x) for x in segs] == [4, 8, 3]


def test_assets_location_cues_validation_geofence():
    members = _show(
        environment={"type": "outdoor", "location": {"origin": [474962880, 190476350, 120500], "orientation": 33.5}},
        media={"audio": {"data": {"$ref": "./assets/score.mp3"}, "mediaType": "audio/mpeg", "startTime": 2.5}},
        settings={"cues": {"version": 1, "items": [{"name": "drop", "time": 12.0}]},
                  "validation": {"minDistance": 2.0, "maxVelocityXY": 7, "maxAltitude": 90},
                  "geofence": {"version": 1, "polygons": [{"isInclusion": True,
                                                           "points": [[50, 50, 0], [-50, 50, 0], [-50, -50, 0]]}]}})
    members["assets/score.mp3"] = b"ID3fake"
    s = skyc.decode_skyc(_zip(members), "x.skyc")
    assert s.origin == pytest.approx((47.496288, 19.047635, 120.5)) and s.orientation_deg == 33.5
    assert s.audio.data == b"ID3fake" and s.audio.filename == "score.mp3" and s.audio.start_time_s == 2.5
    assert s.cues == (skyc.SkycCue("drop", 12.0),)
    assert s.validation == {"minDistance": 2.0, "maxVelocityXY": 7.0, "maxAltitude": 90.0}
    assert s.geofence[0].is_inclusion and s.geofence[0].points_m.shape == (3, 3)
    # And back: the writer keeps all of it.
    back = skyc.decode_skyc(skyc.encode_skyc(s), "y.skyc")
    assert back.origin == pytest.approx(s.origin) and back.audio.data == b"ID3fake"
    assert back.cues == s.cues and back.validation == s.validation
    assert np.allclose(back.drones[0].trajectory.times_s, s.drones[0].trajectory.times_s)
    for a, b in zip(back.drones[0].trajectory.segments, s.drones[0].trajectory.segments):
        assert np.allclose(a, b)


def test_encoding_is_deterministic():
    s = skyc.decode_skyc(_zip(_show()), "x.skyc")
    assert skyc.encode_skyc(s) == skyc.encode_skyc(s)


@pytest.mark.parametrize("mutate, match", [
    (lambda m: m.pop("d/traj.json"), r"refers to 'd/traj.json', which is not in the archive"),
    (lambda m: m["d/traj.json"]["points"][1].__setitem__(2, [[0, 0, 1]] * 3), r"points\[1\]\[2\]: expected 0, 1, 2 or 6"),
    (lambda m: m["d/traj.json"]["points"][2].__setitem__(0, 1.0), r"points\[2\]\[0\]: time 1 s is earlier"),
    (lambda m: m["show.json"].__setitem__("version", 2), r"version: expected 1"),
    (lambda m: m["show.json"]["swarm"].__setitem__("drones", []), r"swarm.drones: expected one or more drones"),
    (lambda m: m["d/traj.json"]["points"][1].__setitem__(1, [0, "x", 0]), r"points\[1\]\[1\]: expected \[x, y, z\]"),
])
def test_errors_name_the_key(mutate, match):
    m = _show()
    mutate(m)
    with pytest.raises(SkybrushFormatError, match=match):
        skyc.decode_skyc(_zip(m), "x.skyc")


def test_not_a_zip():
    with pytest.raises(SkybrushFormatError, match="not a Skybrush compiled show"):
        skyc.decode_skyc(b"hello", "x.skyc")
