"""The .nshow archive: round trip, deterministic bytes, tamper refusal."""

from __future__ import annotations

import dataclasses
import io
import zipfile

import numpy as np
import pytest

from choreography.compile import compile_show
from choreography.errors import ShowFileError
from choreography.showfile import decode_show, encode_show, read_show, write_show
from choreography.showfile.model import LightTrack, Trajectory
from choreography.source import parse_show
from tests.conftest import SIMPLE_FORMATIONS


@pytest.fixture(scope="module")
def small_show(tmp_path_factory):
    from tests.conftest import show_text

    path = tmp_path_factory.mktemp("s") / "show.toml"
    path.write_text(show_text(SIMPLE_FORMATIONS))
    return compile_show(parse_show(path))


def _assert_same(a, b):
    if dataclasses.is_dataclass(a):
        assert type(a) is type(b)
        for f in dataclasses.fields(a):
            _assert_same(getattr(a, f.name), getattr(b, f.name))
    elif isinstance(a, np.ndarray):
        assert a.dtype == np.asarray(b).dtype or a.dtype.kind == np.asarray(b).dtype.kind
        assert np.array_equal(a, b)
    elif isinstance(a, (tuple, list)):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            _assert_same(x, y)
    else:
        assert a == b


def test_every_dataclass_round_trips(small_show):
    back = decode_show(encode_show(small_show))
    _assert_same(small_show, back)


def test_bytes_are_deterministic(small_show, tmp_path):
    from tests.conftest import show_text

    path = tmp_path / "again.toml"
    path.write_text(show_text(SIMPLE_FORMATIONS))
    again = compile_show(parse_show(path))
    assert encode_show(again) == encode_show(small_show)


def test_write_is_atomic_and_readable(small_show, tmp_path):
    out = tmp_path / "deep" / "x.nshow"
    write_show(small_show, out)
    assert [p.name for p in out.parent.iterdir()] == ["x.nshow"]
    assert read_show(out).n_drones == small_show.n_drones


def _rezip(data: bytes, change) -> bytes:
    src = zipfile.ZipFile(io.BytesIO(data))
    members = {i.filename: src.read(i) for i in src.infolist()}
    change(members)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name, payload in members.items():
            zf.writestr(name, payload)
    return buf.getvalue()


def test_tampered_member_is_refused(small_show):
    data = encode_show(small_show)

    def edit(m):
        m["show.json"] = m["show.json"].replace(b'"min_separation_m": 1.5', b'"min_separation_m": 0.5')

    with pytest.raises(ShowFileError, match="show.json does not match its SHA-256"):
        decode_show(_rezip(data, edit), "x.nshow")

    def flip(m):
        b = bytearray(m["trajectories.npz"])
        b[len(b) // 2] ^= 0x01
        m["trajectories.npz"] = bytes(b)

    with pytest.raises(ShowFileError, match="trajectories.npz does not match"):
        decode_show(_rezip(data, flip))


def test_missing_or_extra_member_is_refused(small_show):
    data = encode_show(small_show)
    with pytest.raises(ShowFileError, match="missing lights.npz"):
        decode_show(_rezip(data, lambda m: m.pop("lights.npz")))
    with pytest.raises(ShowFileError, match="unexpected evil.py"):
        decode_show(_rezip(data, lambda m: m.update({"evil.py": b"x"})))


def test_garbage_and_unknown_version_are_refused(small_show, tmp_path):
    with pytest.raises(ShowFileError, match="not a compiled show archive"):
        decode_show(b"PK\x03\x04 not really a zip", "junk.nshow")
    with pytest.raises(ShowFileError, match="cannot read"):
        read_show(tmp_path / "missing.nshow")
    future = dataclasses.replace(small_show, format_version=99)
    with pytest.raises(ShowFileError, match="format version 99 is not supported"):
        decode_show(encode_show(future))


def test_light_track_fades():
    lt = LightTrack(np.array([10.0, 20.0]), np.array([[255, 0, 0], [0, 0, 255]], np.uint8), np.array([2.0, 0.0]))
    c = lt.evaluate(np.array([0.0, 10.0, 11.0, 12.0, 19.9, 20.0]))
    assert np.allclose(c[0], 0) and np.allclose(c[1], 0)
    assert np.allclose(c[2], [127.5, 0, 0]) and np.allclose(c[3], [255, 0, 0])
    assert np.allclose(c[4], [255, 0, 0]) and np.allclose(c[5], [0, 0, 255])


def test_trajectory_holds_outside_its_span():
    c = np.zeros((6, 1, 3))
    c[-2, 0] = [1.0, 0, 0]   # velocity 1 m/s along x
    tr = Trajectory(np.array([0.0, 2.0]), c)
    assert np.allclose(tr.evaluate(5.0), [2, 0, 0])
    assert np.allclose(tr.evaluate(np.array([-1.0, 1.0, 3.0]), 1), [[0, 0, 0], [1, 0, 0], [0, 0, 0]])


from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_any_corruption_is_refused_cleanly(small_show, data):
    raw = bytearray(encode_show(small_show))
    for _ in range(data.draw(st.integers(1, 4))):
        k = data.draw(st.integers(0, len(raw) - 1))
        raw[k] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(raw)))
    blob = bytes(raw[:cut]) if data.draw(st.booleans()) else bytes(raw)
    try:
        back = decode_show(blob)
    except ShowFileError:
        return
    # Only a change that altered nothing the manifest covers can load (e.g. a zip comment byte).
    assert encode_show(back) == encode_show(small_show)


def test_a_version_1_file_is_refused_with_what_to_do(small_show):
    old = dataclasses.replace(small_show, format_version=1)
    with pytest.raises(ShowFileError, match=r"old\.nshow: format version 1 is not supported: .*contingency plan.*"
                                            r"compile the show again"):
        decode_show(encode_show(old), "old.nshow")


def test_the_plan_round_trips_and_looks_up_windows(small_show):
    plan = decode_show(encode_show(small_show)).contingency
    assert plan is not None and plan.return_windows and plan.landing_windows
    for kind in ("return", "landing"):
        ws = plan.windows(kind)
        assert plan.window_index(kind, -5.0) == 0                     # before the first: the first
        assert plan.window_index(kind, 1e9) == len(ws) - 1
        for k, w in enumerate(ws):
            assert plan.window_index(kind, w.abort_to_s) == k           # a window holds its last instant
            if k + 1 < len(ws):
                assert plan.window_index(kind, w.abort_to_s + 1e-6) == k + 1
    assert plan.covers(plan.span_s[1]) and not plan.covers(plan.span_s[1] + 0.01)
    with pytest.raises(ValueError, match="route kind"):
        plan.windows("home")


def test_a_plan_whose_arrays_disagree_with_its_index_is_refused(small_show):
    data = encode_show(small_show)

    def edit(m):
        import json as _json

        meta = _json.loads(m["show.json"])
        meta["contingency"]["shapes"][0]["waypoints"] += 1
        m["show.json"] = (_json.dumps(meta, sort_keys=True, indent=1) + "\n").encode()
        import hashlib as _h

        m["MANIFEST"] = "".join(f"{_h.sha256(m[n]).hexdigest()}  {n}\n"
                                for n in ("show.json", "trajectories.npz", "lights.npz", "contingency.npz")).encode()

    with pytest.raises(ShowFileError, match="inconsistent contents"):
        decode_show(_rezip(data, edit), "x.nshow")
