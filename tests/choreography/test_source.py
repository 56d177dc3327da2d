"""Show source parsing: typed model, every error names file, key path and line."""

from __future__ import annotations

import math
import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from choreography.errors import ShowError, ShowSourceError
from choreography.source import parse_color, parse_show, parse_show_data
from tests.conftest import ROOT, SIMPLE_FORMATIONS, show_text


def test_bundled_shows_parse():
    src = parse_show(ROOT / "shows" / "singapore16.toml")
    assert src.show.n_drones == 16
    assert src.show.origin.lat_deg == pytest.approx(1.2793553)
    assert src.geofence.performance == (80.0, 80.0, 60.0)
    assert [f.name for f in src.formations][:3] == ["ferris wheel", "star", "fountain"]
    assert len(src.sha256) == 64
    grid = parse_show(ROOT / "shows" / "grid100.toml")
    assert grid.show.n_drones == 100


def test_defaults_fill_optional_tables(write_show):
    path = write_show(SIMPLE_FORMATIONS)
    text = path.read_text().split("[vehicle]")[0] + "[takeoff]" + path.read_text().split("[takeoff]")[1]
    path.write_text(text)
    src = parse_show(path)
    assert src.vehicle.max_speed_xy == 6.0 and src.safety.min_separation == 1.5
    assert src.formations[0].lights.fade_s == 1.0
    assert src.formations[1].hold_s == 5.0


def test_malformed_toml_names_file(write_show):
    path = write_show(SIMPLE_FORMATIONS)
    path.write_text(path.read_text() + "\n[[formation]\n")
    with pytest.raises(ShowSourceError, match=r"show\.toml: not valid TOML"):
        parse_show(path)


def test_unknown_key_names_path_and_line(write_show):
    path = write_show(SIMPLE_FORMATIONS.replace('hold = 5.0\nshape = { kind = "line"',
                                                'hold = 5.0\ncolour = "red"\nshape = { kind = "line"'))
    with pytest.raises(ShowSourceError) as exc:
        parse_show(path)
    msg = str(exc.value)
    line = next(i for i, t in enumerate(path.read_text().splitlines(), 1) if t.startswith("colour"))
    assert f"show.toml:{line}: formation[2].colour: unknown key" in msg


def test_unknown_key_in_inline_table(write_show):
    path = write_show(SIMPLE_FORMATIONS.replace("spacing = 4.0,", "spacing = 4.0, spin = 2,"))
    with pytest.raises(ShowSourceError, match=r"formation\[1\]\.shape\.spin: unknown key"):
        parse_show(path)


def test_bad_value_names_key_path(write_show):
    bad = SIMPLE_FORMATIONS + """
[[formation]]
name = "ring"
at = 50
shape = { kind = "circle", radius = -2.0, center = [0, 0, 20] }
"""
    path = write_show(bad)
    with pytest.raises(ShowSourceError) as exc:
        parse_show(path)
    assert "formation[3].shape.radius: expected a number > 0" in str(exc.value)
    assert "got -2" in str(exc.value)
    assert exc.value.line == len(path.read_text().splitlines())


@pytest.mark.parametrize("snippet, match", [
    ('shape = { kind = "blob", center = [0, 0, 20] }', r"shape\.kind: expected one of"),
    ('shape = { kind = "circle", radius = 5, center = [0, 0] }', r"shape\.center: expected a list of 3"),
    ('shape = { kind = "star", points = 5, outer = 5, inner = 6, center = [0, 0, 20] }', r"shape\.inner"),
    ('shape = { kind = "points", center = [0, 0, 20] }', r"exactly one of 'points'"),
    ('shape = { kind = "points", center = [0, 0, 20], file = "missing.csv" }', r"shape\.file: cannot read"),
    ('shape = { kind = "circle", radius = 5, center = [0, 0, 20], plane = "zz" }', r"shape\.plane"),
    ('shape = { kind = "circle", radius = 5, center = [0, 0, 20] }\nlights = { color = "#12" }',
     r"lights\.color: expected a colour"),
    ('shape = { kind = "circle", radius = 5, center = [0, 0, 20] }\nlights = { color = "red", rainbow = true }',
     r"exactly one of 'color', 'gradient', 'rainbow' or 'image'"),
    ('shape = { kind = "circle", radius = 5, center = [0, 0, 20] }\nmotion = { kind = "rotate" }',
     r"motion\.turns: is required but missing"),
    ('hold = 5\nshape = { kind = "circle", radius = 5, center = [0, 0, 20] }\n'
     'motion = { kind = "path", waypoints = [[1, 0, 0], [2, 0, 0]] }', r"motion\.waypoints\[1\]: the path starts"),
    ('hold = 5\nshape = { kind = "circle", radius = 5, center = [0, 0, 20] }\n'
     'motion = { kind = "fountain" }', r"motion\.height: a fountain needs height > 0 or spread > 0"),
    ('shape = { kind = "circle", radius = 5, center = [0, 0, 20] }\nmotion = { kind = "rotate", turns = 1 }',
     r"hold: a formation with a motion needs hold > 0"),
    ('hold = 5\nshape = { kind = "circle", radius = 5, center = [0, 0, 20] }\n'
     'motion = { kind = "wobble" }', r"motion\.kind: expected one of 'rotate'"),
])
def test_shape_and_light_errors(write_show, snippet, match):
    path = write_show(f'[[formation]]\nname = "x"\nat = 20\n{snippet}\n')
    with pytest.raises(ShowSourceError, match=match):
        parse_show(path)


def test_formations_must_be_in_time_order(write_show):
    path = write_show(SIMPLE_FORMATIONS.replace("at = 35.0", "at = 22.0"))
    with pytest.raises(ShowSourceError, match=r"formation\[2\]\.at: formations must be in time order"):
        parse_show(path)


def test_geofence_must_nest(write_show):
    path = write_show(SIMPLE_FORMATIONS)
    path.write_text(path.read_text().replace("soft = [100, 100, 70]", "soft = [100, 70, 70]"))
    with pytest.raises(ShowSourceError, match=r"geofence\.soft: expected every side larger than performance"):
        parse_show(path)


def test_missing_file_and_missing_table(tmp_path):
    with pytest.raises(ShowSourceError, match="cannot read the show file"):
        parse_show(tmp_path / "nope.toml")
    path = tmp_path / "x.toml"
    path.write_text('[show]\nname = "x"\ndrones = 2\norigin = { lat = 1, lon = 2 }\n')
    with pytest.raises(ShowSourceError, match=r"takeoff: is required but missing"):
        parse_show(path)


def test_points_from_csv_with_header(tmp_path, write_show):
    (tmp_path / "pts.csv").write_text("x,y,z\n0,0,0\n3,0,0\n# a comment\n0,0,3\n6,0,3\n")
    path = write_show('[[formation]]\nname = "csv"\nat = 20\n'
                      'shape = { kind = "points", center = [0, 0, 15], file = "pts.csv" }\n')
    src = parse_show(path)
    assert src.formations[0].shape.points == ((0, 0, 0), (3, 0, 0), (0, 0, 3), (6, 0, 3))
    (tmp_path / "pts.csv").write_text("0,0,0\n1,2\n")
    with pytest.raises(ShowSourceError, match=r"pts\.csv:2: expected three numbers"):
        parse_show(path)


@given(st.tuples(st.integers(0, 255), st.integers(0, 255), st.integers(0, 255)))
def test_hex_colour_round_trip(rgb):
    text = "#%02x%02X%02x" % rgb
    assert parse_color(text, lambda m: pytest.fail(m)) == rgb


_VALUES = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True),
                    st.text(max_size=8), st.lists(st.integers(-5, 5), max_size=4),
                    st.dictionaries(st.text(max_size=5), st.integers(), max_size=3))


@settings(max_examples=200, deadline=None)
@given(section=st.sampled_from(["show", "vehicle", "safety", "geofence", "takeoff"]),
       key=st.sampled_from(["name", "drones", "rate", "max_speed_xy", "min_separation", "performance",
                            "altitude", "home", "origin", "heading", "bogus"]),
       value=_VALUES)
def test_mutated_sources_fail_cleanly(section, key, value):
    """Any single-key mutation either parses or raises ShowSourceError naming the key, never anything else."""
    import tomllib

    data = tomllib.loads(show_text(SIMPLE_FORMATIONS))
    if value is None:
        data[section].pop(key, None)
    else:
        data[section][key] = value
    try:
        src = parse_show_data(data, file="m.toml")
    except ShowSourceError as exc:
        assert str(exc).startswith("m.toml")
        assert isinstance(exc, (ShowError, ValueError))
    else:
        assert src.show.n_drones >= 1
        assert math.isfinite(src.vehicle.max_speed_xy)


# --- typos, indices from 1, all errors together ---------------------------------------------------------------


def test_a_typo_in_a_required_key_names_the_typo_not_a_missing_key(write_show):
    path = write_show(SIMPLE_FORMATIONS)
    path.write_text(path.read_text().replace("altitude = 10", "altitdue = 10"))
    with pytest.raises(ShowSourceError) as exc:
        parse_show(path)
    line = next(i for i, t in enumerate(path.read_text().splitlines(), 1) if t.startswith("altitdue"))
    assert str(exc.value) == f"{path}:{line}: takeoff.altitdue: unknown key; did you mean `altitude`?"
    assert "missing" not in str(exc.value)


def test_a_typo_in_a_table_name_names_the_table_meant(write_show):
    path = write_show(SIMPLE_FORMATIONS.replace("[[formation]]", "[[formations]]"))
    with pytest.raises(ShowSourceError) as exc:
        parse_show(path)
    first = path.read_text().splitlines().index("[[formations]]") + 1
    assert str(exc.value).splitlines() == [f"{path}:{first}: formations: unknown table; did you mean `[[formation]]`?"]
    path.write_text(path.read_text().replace("[[formations]]", "[[formation]]").replace("[takeoff]", "[takeof]"))
    line = path.read_text().splitlines().index("[takeof]") + 1
    with pytest.raises(ShowSourceError) as exc:
        parse_show(path)
    assert str(exc.value) == f"{path}:{line}: takeof: unknown table; did you mean `[takeoff]`?"


def test_an_optional_key_typo_and_a_lights_typo_name_the_nearest_key(write_show):
    path = write_show(SIMPLE_FORMATIONS.replace("hold = 5.0\nshape = { kind = \"line\"",
                                                "hodl = 5.0\nshape = { kind = \"line\"")
                      .replace('lights = { color = "#ff0000", fade = 1.0 }', 'lights = { colr = "#ff0000" }'))
    with pytest.raises(ShowSourceError) as exc:
        parse_show(path)
    lines = str(exc.value).splitlines()
    assert any(t.endswith("formation[1].lights.colr: unknown key; did you mean `color`?") for t in lines), lines
    assert any(t.endswith("formation[2].hodl: unknown key; did you mean `hold`?") for t in lines), lines


_TYPO_KEYS = [("takeoff", "altitude"), ("show", "drones"), ("vehicle", "max_accel"), ("safety", "min_altitude"),
              ("geofence", "performance"), ("show", "origin")]


@settings(max_examples=60, deadline=None)
@given(which=st.sampled_from(_TYPO_KEYS), pos=st.integers(0, 20), edit=st.sampled_from(["drop", "swap", "double"]))
def test_any_small_typo_of_a_key_is_named_with_the_key_meant(which, pos, edit):
    """Drop, double or swap one letter of a key: the error names the typo and suggests the key, never 'missing'."""
    import difflib
    import tomllib

    from hypothesis import assume

    section, key = which
    k = pos % len(key)
    typo = {"drop": key[:k] + key[k + 1:], "double": key[:k] + key[k] + key[k:],
            "swap": key[:k] + key[k + 1:k + 2] + key[k:k + 1] + key[k + 2:]}[edit]
    assume(typo != key and difflib.SequenceMatcher(None, typo, key).ratio() >= 0.75)
    data = tomllib.loads(show_text(SIMPLE_FORMATIONS))
    data[section][typo] = data[section].pop(key)
    with pytest.raises(ShowSourceError) as exc:
        parse_show_data(data, file="t.toml")
    kind = "table" if isinstance(data[section][typo], dict) else "key"
    assert f"t.toml: {section}.{typo}: unknown {kind}; did you mean `{key}`?" in str(exc.value).splitlines()
    assert "missing" not in str(exc.value)


def test_every_problem_is_reported_together_one_line_each(write_show):
    path = write_show(SIMPLE_FORMATIONS.replace("radius", "r").replace("length = 12.0", "length = -1")
                      .replace('"#0000ff"', '"#00f0"'))
    path.write_text(path.read_text().replace("max_accel = 3.0", "max_accel = 0").replace("rate = 10", "rate = -1")
                    .replace("altitude = 10", "altitude = 1"))
    with pytest.raises(ShowSourceError) as exc:
        parse_show(path)
    lines = str(exc.value).splitlines()
    keys = [t.split(": ")[1] for t in lines]
    assert keys == ["show.rate", "vehicle.max_accel", "takeoff.altitude", "formation[2].shape.length",
                    "formation[2].lights.gradient[1]"], lines
    assert all(re.match(rf"{re.escape(str(path))}:\d+: ", t) for t in lines)


def test_indices_count_from_one_in_key_paths_and_lines(write_show):
    path = write_show(SIMPLE_FORMATIONS.replace("length = 12.0", "length = -1"))
    with pytest.raises(ShowSourceError) as exc:
        parse_show(path)
    text = path.read_text().splitlines()
    assert exc.value.key == "formation[2].shape.length"
    assert "length = -1" in text[exc.value.line - 1]
    assert [f.key for f in parse_show(write_show(SIMPLE_FORMATIONS)).formations] == ["formation[1]", "formation[2]"]
    bad = write_show(SIMPLE_FORMATIONS + '\n[[formation]]\nat = 50\nshape = '
                                         '{ kind = "points", center = [0, 0, 20], points = [[0, 0, 0], [1, 2]] }\n')
    with pytest.raises(ShowSourceError, match=r"formation\[3\]\.shape\.points\[2\]: expected \[x, y, z\]"):
        parse_show(bad)
