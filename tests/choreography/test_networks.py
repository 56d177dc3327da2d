"""Fleets on several link networks: the one drone -> (network, system id) mapping, the show-file keys that
declare it, the compile's checks and the `.nshow` that stores it."""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import zipfile

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from choreography.errors import ShowFileError, ShowSourceError
from choreography.showfile import decode_show, deterministic_zip, encode_show
from choreography.showfile.networks import (MAX_SYSTEM_IDS, Address, Networks, address, check_networks,
                                            default_networks, format_ranges, networks_from_spec, parse_ranges)
from choreography.source import parse_show
from tests.conftest import show_text

GRID16 = """\
[[formation]]
name = "wall"
at = 20.0
hold = 4.0
shape = { kind = "grid", rows = 4, cols = 4, spacing = 4.0, center = [0, 0, 15], plane = "xz" }
lights = { color = "#ff0000" }
"""


def _source(tmp_path, networks: str, drones: int = 16, rows: int = 4, cols: int = 4, show_extra: str = ""):
    text = show_text(GRID16, drones=drones, rows=rows, cols=cols)
    if show_extra:
        text = text.replace("rate = 10\n", f"rate = 10\n{show_extra}\n", 1)
    path = tmp_path / "net.toml"
    path.write_text(text + "\n" + networks)
    return path


# ------------------------------------------------------------------------------------------ the mapping


@given(st.sets(st.integers(1, 2000), min_size=1, max_size=300))
def test_range_text_round_trips(drones):
    assert parse_ranges(format_ranges(drones)) == tuple(sorted(drones))


@given(st.integers(1, 1200), st.integers(1, MAX_SYSTEM_IDS))
@settings(max_examples=60)
def test_default_blocks_map_every_drone_to_one_address_and_back(n, size):
    nets = default_networks(n, size)
    assert check_networks(nets.members, n) == []
    seen = set()
    for drone in range(1, n + 1):
        a = address(nets, drone)
        assert 1 <= a.system_id <= min(size, MAX_SYSTEM_IDS)
        assert a.network == (drone - 1) // size + 1 and a.system_id == (drone - 1) % size + 1
        assert nets.drone_at(a.network, a.system_id) == drone
        assert nets.network_of[drone] == a.network          # the array form the dashboard reads
        seen.add((a.network, a.system_id))
    assert len(seen) == n                                   # one address per drone


@given(st.lists(st.integers(1, 60), min_size=1, max_size=6), st.randoms(use_true_random=False))
@settings(max_examples=60)
def test_any_partition_maps_system_ids_by_rank(sizes, rnd):
    n = sum(sizes)
    drones = list(range(1, n + 1))
    rnd.shuffle(drones)
    members, at = [], 0
    for s in sizes:
        members.append(tuple(sorted(drones[at:at + s])))
        at += s
    nets = networks_from_spec([format_ranges(m) for m in members], n)
    for k, m in enumerate(members, 1):
        for rank, drone in enumerate(m, 1):
            assert nets.address(drone) == Address(k, rank)


def test_the_default_for_300_drones_is_254_then_46():
    nets = default_networks(300)
    assert [len(m) for m in nets.members] == [254, 46]
    assert address(nets, 254) == Address(1, 254) and address(nets, 255) == Address(2, 1)
    assert nets.spec() == ("1-254", "255-300")
    with pytest.raises(KeyError):
        address(nets, 301)


def test_checks_name_the_network_and_the_fix():
    assert any("network 1 holds 255 drones" in p and '"1-254"' in p and '"255"' in p
               for p in check_networks([tuple(range(1, 256))], 255))
    assert any("drone 3 is on network 1 and network 2" in p for p in check_networks([(1, 2, 3), (3, 4)], 4))
    assert any("drone(s) 5-6 are on no network" in p for p in check_networks([(1, 2), (3, 4)], 6))
    assert any("lists drone(s) 9" in p for p in check_networks([(1, 2, 9)], 2))
    for bad in ("", "1-", "a", "5-3", "1,1"):
        with pytest.raises(ValueError):
            parse_ranges(bad)


# ------------------------------------------------------------------------------------------ the show file


def test_network_tables_declare_the_mapping(tmp_path):
    src = parse_show(_source(tmp_path, '[[network]]\ndrones = "1-8"\n\n[[network]]\ndrones = "9-16"\n'))
    assert src.networks.members == (tuple(range(1, 9)), tuple(range(9, 17)))
    assert src.networks.address(9) == Address(2, 1)
    # A list of numbers works too, any split.
    src = parse_show(_source(tmp_path, "[[network]]\ndrones = [1, 3, 5]\n\n[[network]]\ndrones = \"2, 4, 6-16\"\n"))
    assert src.networks.address(5) == Address(1, 3) and src.networks.address(4) == Address(2, 2)


def test_network_size_gives_blocks_and_the_default_is_254(tmp_path):
    assert parse_show(_source(tmp_path, "", show_extra="network_size = 5")).networks.members[-1] == (16,)
    assert parse_show(_source(tmp_path, "")).networks == default_networks(16)


@pytest.mark.parametrize("networks, extra, words", [
    ('[[network]]\ndrones = "1-8"\n', "", ['network[1].drones', 'drone(s) 9-16 are on no network']),
    ('[[network]]\ndrones = "1-9"\n\n[[network]]\ndrones = "9-16"\n', "",
     ['drone 9 is on network 1 and network 2', 'keep it on one']),
    ('[[network]]\ndrones = "1-17"\n', "", ['drone(s) 17', 'remove them']),
    ('[[network]]\ndrones = "1-x"\n', "", ['network[1].drones', "'1-x' is not a drone number"]),
    ('[[network]]\ndrones = "1-16"\nport = 3\n', "", ['network[1].port', 'unknown key']),
    ('[[network]]\ndrones = "1-16"\n', "network_size = 8", ['either show.network_size or [[network]]']),
    ("", "network_size = 255", ['show.network_size', '1..254', 'network_size = 254']),
])
def test_bad_networks_are_refused_with_the_fix(tmp_path, networks, extra, words):
    with pytest.raises(ShowSourceError) as exc:
        parse_show(_source(tmp_path, networks, show_extra=extra))
    for w in words:
        assert w in str(exc.value), str(exc.value)


def test_a_network_of_255_is_refused_with_the_split_that_works(tmp_path):
    path = _source(tmp_path, '[[network]]\ndrones = "1-255"\n', drones=255, rows=15, cols=17)
    with pytest.raises(ShowSourceError) as exc:
        parse_show(path)
    text = str(exc.value)
    assert "network[1].drones" in text and "255 drones" in text and "at most 254" in text
    assert 'drones = "1-254"' in text and '"255" in another [[network]]' in text
    assert f"{path}:" in text                       # file and line
    # Written as the message says, it parses.
    fixed = _source(tmp_path, '[[network]]\ndrones = "1-254"\n\n[[network]]\ndrones = "255"\n', drones=255,
                    rows=15, cols=17)
    assert parse_show(fixed).networks.address(255) == Address(2, 1)


def test_the_cli_refuses_a_network_of_255_in_one_line(tmp_path):
    import subprocess
    import sys

    from tests.conftest import ROOT

    path = _source(tmp_path, '[[network]]\ndrones = "1-255"\n', drones=255, rows=15, cols=17)
    # 15 rows of pads 3 m apart around y = -20 would reach y = -41, outside the zone: a second error, which
    # the compiler now reports in the same round. Moved in, the network is the one thing wrong.
    path.write_text(path.read_text().replace("center = [0, -20, 0]", "center = [0, -15, 0]", 1))
    res = subprocess.run([sys.executable, "-m", "choreography.cli", "compile", str(path), "-o",
                          str(tmp_path / "x.nshow")], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and 'drones = "1-254"' in res.stderr
    assert not (tmp_path / "x.nshow").exists()


# ------------------------------------------------------------------------------------------ the .nshow


def _rewrite_json(data: bytes, edit) -> bytes:
    zf = zipfile.ZipFile(io.BytesIO(data))
    members = {i.filename: zf.read(i) for i in zf.infolist()}
    meta = json.loads(members["show.json"])
    edit(meta)
    members["show.json"] = (json.dumps(meta, sort_keys=True, indent=1) + "\n").encode()
    del members["MANIFEST"]
    members["MANIFEST"] = "".join(f"{hashlib.sha256(v).hexdigest()}  {k}\n" for k, v in members.items()).encode()
    return deterministic_zip(members)


def test_the_nshow_stores_the_mapping_and_an_older_file_reads_with_the_default(singapore16):
    two = dataclasses.replace(singapore16, networks=Networks((tuple(range(1, 9)), tuple(range(9, 17)))))
    data = encode_show(two)
    assert json.loads(zipfile.ZipFile(io.BytesIO(data)).read("show.json"))["networks"] == ["1-8", "9-16"]
    back = decode_show(data)
    assert back.networks == two.networks and back.networks.address(12) == Address(2, 4)
    # A file written before shows carried networks: the default blocks of 254.
    old = decode_show(_rewrite_json(data, lambda m: m.pop("networks")))
    assert old.networks == default_networks(16)
    # An inconsistent mapping is refused, saying so.
    with pytest.raises(ShowFileError, match="networks in show.json are inconsistent"):
        decode_show(_rewrite_json(data, lambda m: m.update(networks=["1-8", "8-16"])))


BIG300 = """\
[show]
name = "big"
drones = 300
origin = { lat = 1.2793553, lon = 103.8622635, amsl = 5.0 }
rate = 10

[safety]
min_separation = 1.5

[environment]
breach_speed = 2.0

[takeoff]
altitude = 10
home = { kind = "grid", rows = 15, cols = 20, spacing = 2.5, center = [0, 0, 0] }

[[formation]]
name = "sheet"
at = 15.0
hold = 3.0
shape = { kind = "grid", rows = 15, cols = 20, spacing = 2.5, center = [0, 0, 15], plane = "xy" }
lights = { color = "#ff0000" }
"""


def test_a_300_drone_show_compiles_on_the_default_networks_and_every_drone_gets_a_key(tmp_path):
    # Once refused only at rehearsal ("drone must be a MAVLink system id 1..254, got 255").
    from choreography.compile import compile_show
    from choreography.showfile import read_show, write_show
    from link.keys import init_master, load_drone, provision_drone

    path = tmp_path / "big300.toml"
    path.write_text(BIG300)
    show = compile_show(parse_show(path))
    assert show.validation.passed
    write_show(show, tmp_path / "big300.nshow")
    back = read_show(tmp_path / "big300.nshow")
    assert back.networks.spec() == ("1-254", "255-300")
    import subprocess
    import sys

    from tests.conftest import ROOT

    res = subprocess.run([sys.executable, "-m", "choreography.cli", "inspect", str(tmp_path / "big300.nshow")],
                         capture_output=True, text=True, cwd=ROOT)
    assert "networks    1: drones 1-254; 2: drones 255-300" in res.stdout, res.stdout + res.stderr
    init_master(tmp_path / "keys")
    for n in (1, 254, 255, 300):
        a = back.networks.address(n)
        keys = load_drone(provision_drone(tmp_path / "keys", a.system_id, a.network))
        assert (keys.network, keys.drone) == {1: (1, 1), 254: (1, 254), 255: (2, 1), 300: (2, 46)}[n]
