"""End to end through the `nightshow` command: compile, inspect, export-csv, and every error path."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests import csvcheck
from tests.conftest import ROOT, SIMPLE_FORMATIONS


def run(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "choreography.cli", *args], capture_output=True, text=True,
                          cwd=cwd or ROOT, timeout=300)


@pytest.fixture(scope="module")
def compiled(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "build" / "singapore16.nshow"
    res = run("compile", "shows/singapore16.toml", "-o", str(out))
    assert res.returncode == 0, res.stderr
    return out, res.stdout


def test_compile_prints_the_validation_summary(compiled):
    out, stdout = compiled
    assert out.exists()
    assert "16 drones" in stdout and "min separation" in stdout and "validation: PASSED" in stdout
    assert "peak speed xy 6.00/6 m/s" in stdout
    plan = next(line for line in stdout.splitlines() if "contingency plan:" in line)
    assert "return-home" in plan and "safety-landing" in plan and "proven to 3 m" in plan and "longest wait" in plan
    assert "safety descending:" in stdout


def test_validate_proves_the_plan_again_and_lists_the_residual_risk(compiled):
    res = run("validate", str(compiled[0]))
    assert res.returncode == 0, res.stdout + res.stderr
    for name in ("contingency plan", "contingency: single return", "contingency: fleet return",
                 "contingency: single landing", "contingency: fleet landing"):
        assert f"ok   {name}: " in res.stdout
    assert "info safety descending (no GPS): " in res.stdout


def test_compile_and_validate_print_the_same_closest_approaches(compiled):
    # One computation, one wording: the compiler's figures are the ones `validate` proves again.
    _, stdout = compiled
    res = run("validate", str(compiled[0]))
    printed = {line.strip() for line in stdout.splitlines() if line.strip().startswith("contingency: ")}
    checked = {line[5:].strip() for line in res.stdout.splitlines() if line.startswith("ok   contingency: ")}
    assert len(printed) == 4 and printed == checked
    assert "warn" not in res.stdout                                   # no contingency warning left


def test_a_file_from_before_the_plan_is_refused_in_one_line(compiled, tmp_path):
    import io
    import json
    import zipfile

    zin = zipfile.ZipFile(compiled[0])
    members = {i.filename: zin.read(i) for i in zin.infolist()}
    meta = json.loads(members["show.json"])
    meta["format_version"] = 1
    members["show.json"] = (json.dumps(meta, sort_keys=True, indent=1) + "\n").encode()
    import hashlib

    members["MANIFEST"] = "".join(f"{hashlib.sha256(members[n]).hexdigest()}  {n}\n"
                                  for n in ("show.json", "trajectories.npz", "lights.npz", "contingency.npz")).encode()
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zout:
        for name, data in members.items():
            zout.writestr(name, data)
    old = tmp_path / "old.nshow"
    old.write_bytes(buf.getvalue())
    for cmd in ("validate", "inspect"):
        res = run(cmd, str(old))
        assert res.returncode == 2 and "Traceback" not in res.stderr
        assert res.stderr.strip().count("\n") == 0 and "format version 1 is not supported" in res.stderr
        assert "compile the show again" in res.stderr


def test_inspect_summary_table(compiled):
    res = run("inspect", str(compiled[0]))
    assert res.returncode == 0, res.stderr
    for text in ("Future of Us", "min separation", "closest encounters", "ferris wheel", "flight s",
                 "endurance", "validation: PASSED", "... 6 more drones"):
        assert text in res.stdout
    full = run("inspect", str(compiled[0]), "--all")
    assert full.stdout.count("%") >= 16


def test_a_closed_pipe_stops_quietly(compiled):
    # `nightshow inspect FILE | head -3`: the reader leaves early; no traceback.
    proc = subprocess.Popen([sys.executable, "-m", "choreography.cli", "inspect", str(compiled[0]), "--all"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT)
    proc.stdout.close()                     # before it writes anything (its imports take a while)
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 141 and "Traceback" not in err, err


def test_export_csv_and_independent_check(compiled, tmp_path):
    res = run("export-csv", str(compiled[0]), str(tmp_path / "csv"))
    assert res.returncode == 0, res.stderr
    files = sorted((tmp_path / "csv").iterdir())
    assert [f.name for f in files] == [f"drone_{i:02d}.csv" for i in range(1, 17)]
    t, data = csvcheck.load(tmp_path / "csv")
    assert np.allclose(np.diff(t), 1 / 50)
    assert t[0] == 0.0 and t[-1] >= 300.0
    assert set(np.unique(data[:, :, 10:13])) <= set(range(256))
    lim = csvcheck.Limits(3.0, 6.0, 2.5, 2.0, 3.0, 10.0, 2.5, (80, 80, 60))
    assert csvcheck.violations(tmp_path / "csv", lim) == []
    # The checker is not toothless: tighter limits than the show's fail.
    strict = csvcheck.Limits(3.2, 5.0, 2.5, 2.0, 2.0, 10.0, 20.0, (30, 30, 40))
    assert len(csvcheck.violations(tmp_path / "csv", strict)) >= 4


def test_generated_show_of_unseen_size_passes_the_independent_check(tmp_path):
    sys.path.insert(0, str(ROOT / "bench"))
    try:
        from make_show import make_show
    finally:
        sys.path.pop(0)
    src = tmp_path / "gen.toml"
    src.write_text(make_show(23, 2.0, 4))
    out = tmp_path / "gen.nshow"
    assert run("compile", str(src), "-o", str(out)).returncode == 0
    assert run("export-csv", str(out), str(tmp_path / "csv")).returncode == 0
    lim = csvcheck.Limits(1.5, 6.0, 2.5, 2.0, 3.0, 10.0, 2.5, (80, 80, 60))
    assert csvcheck.violations(tmp_path / "csv", lim) == []


BAD = {
    "malformed": ("[show\nname = 1\n", r"bad.toml: not valid TOML"),
    "unknown key": (SIMPLE_FORMATIONS.replace("hold = 5.0\nshape = { kind = \"grid\"",
                                              "hold = 5.0\nwobble = 1\nshape = { kind = \"grid\""),
                    r"bad.toml:\d+: formation\[1\]\.wobble: unknown key"),
    "infeasible timing": (SIMPLE_FORMATIONS.replace("at = 35.0", "at = 26.0"),
                          r"formation\[2\]\.at: .* needs at least [\d.]+ s but has [\d.]+ s; set at >= "),
    "too dense": ('[[formation]]\nname = "d"\nat = 30\nshape = { kind = "circle", radius = 0.4, '
                  'center = [0, 0, 15] }\n', r"formation\[1\]\.shape: .*'d': points \d+ .* and \d+ .* apart"),
    "too many points": ('[[formation]]\nname = "m"\nat = 30\nshape = { kind = "line", count = 5, length = 20, '
                        'center = [0, 0, 15] }\n', r"has 5 points but the show has only 4 drones"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_shows_exit_2_with_one_line_and_no_output(case, tmp_path):
    from tests.conftest import show_text

    body, pattern = BAD[case]
    src = tmp_path / "bad.toml"
    src.write_text(body if case == "malformed" else show_text(body))
    out = tmp_path / "out" / "bad.nshow"
    res = run("compile", str(src), "-o", str(out))
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("nightshow: error: ")
    assert "Traceback" not in res.stderr
    import re
    assert re.search(pattern, lines[0]), lines[0]
    assert not out.exists()
    assert not out.parent.exists() or not any(out.parent.iterdir())


def test_failed_compile_keeps_the_previous_output(compiled, tmp_path):
    from tests.conftest import show_text

    out = tmp_path / "keep.nshow"
    out.write_bytes(compiled[0].read_bytes())
    src = tmp_path / "bad.toml"
    src.write_text(show_text(SIMPLE_FORMATIONS.replace("at = 35.0", "at = 26.0")))
    assert run("compile", str(src), "-o", str(out)).returncode == 2
    assert out.read_bytes() == compiled[0].read_bytes()


def test_tampered_or_missing_show_exits_2(compiled, tmp_path):
    data = bytearray(compiled[0].read_bytes())
    data[200] ^= 0xFF
    bad = tmp_path / "tampered.nshow"
    bad.write_bytes(bytes(data))
    for path in (bad, tmp_path / "missing.nshow"):
        for cmd in (["inspect", str(path)], ["export-csv", str(path), str(tmp_path / "x")]):
            res = run(*cmd)
            assert res.returncode == 2 and "Traceback" not in res.stderr
            assert len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists() or not any((tmp_path / "x").iterdir())


def test_usage_errors_exit_2():
    res = run("compile")
    assert res.returncode == 2 and "usage:" in res.stderr
