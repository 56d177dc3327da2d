"""Through `nightshow`: several problems print one line each; no output path problem gives a traceback."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import ROOT, SIMPLE_FORMATIONS, show_text

MINIMAL = """\
[show]
name = "m"
drones = 4
origin = { lat = 47.3977, lon = 8.5456 }

[takeoff]
altitude = 10
home = { kind = "grid", rows = 2, cols = 2, spacing = 3.0 }

[[formation]]
name = "ring"
at = 15
hold = 5
shape = { kind = "circle", radius = 4.0, center = [0, 0, 15] }
"""


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "choreography.cli", *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=600)


@pytest.fixture(scope="module")
def minimal(tmp_path_factory):
    """A 4-drone show on every default, compiled through the CLI (it must compile at the first try)."""
    d = tmp_path_factory.mktemp("minimal")
    (d / "m.toml").write_text(MINIMAL)
    res = run("compile", str(d / "m.toml"), "-o", str(d / "m.nshow"))
    assert res.returncode == 0, res.stderr
    return d / "m.nshow"


def _one_line_error(res: subprocess.CompletedProcess, *needles: str) -> str:
    assert res.returncode == 2, res.stdout + res.stderr
    assert "Traceback" not in res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("nightshow: error: "), res.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


def test_a_show_with_several_typos_prints_each_on_its_own_line(tmp_path):
    src = tmp_path / "typos.toml"
    src.write_text(MINIMAL.replace("altitude", "altitdue").replace("[[formation]]", "[[formations]]")
                   .replace('name = "m"', 'name = "m"\nrat = 10'))
    res = run("compile", str(src), "-o", str(tmp_path / "t.nshow"))
    assert res.returncode == 2 and "Traceback" not in res.stderr
    lines = res.stderr.strip().splitlines()
    assert [t.split(": ")[3] for t in lines] == ["show.rat", "takeoff.altitdue", "formations"], lines
    assert lines[0].endswith("did you mean `rate`?") and lines[1].endswith("did you mean `altitude`?")
    assert lines[2].endswith("unknown table; did you mean `[[formation]]`?")
    assert all(t.startswith(f"nightshow: error: {src}:") for t in lines)
    assert not (tmp_path / "t.nshow").exists()


def test_export_csv_into_an_existing_file(minimal, tmp_path):
    target = tmp_path / "taken"
    target.write_text("x")
    _one_line_error(run("export-csv", str(minimal), str(target)), str(target), "exists and is not a directory")
    assert target.read_text() == "x"
    inside = target / "sub"
    _one_line_error(run("export-csv", str(minimal), str(inside)), "is not a directory")


def test_report_into_proc_or_onto_a_directory(minimal, tmp_path):
    _one_line_error(run("report", str(minimal), "-o", "/proc/nightshow-report.html"), "/proc")
    _one_line_error(run("report", str(minimal), "-o", str(tmp_path)), "is a directory; give a file name")


def test_compile_onto_a_directory_or_under_a_file_fails_before_compiling(tmp_path):
    src = tmp_path / "m.toml"
    src.write_text(MINIMAL)
    _one_line_error(run("compile", str(src), "-o", str(tmp_path)), "is a directory; give a file name")
    blocker = tmp_path / "file"
    blocker.write_text("")
    _one_line_error(run("compile", str(src), "-o", str(blocker / "x" / "m.nshow")), f"{blocker} is not a directory")


def test_compile_into_a_missing_directory_creates_it(minimal, tmp_path):
    src = tmp_path / "m.toml"
    src.write_text(MINIMAL)
    out = tmp_path / "new" / "deeper" / "m.nshow"
    res = run("compile", str(src), "-o", str(out))
    assert res.returncode == 0, res.stderr
    assert out.read_bytes() == minimal.read_bytes()           # deterministic, and written whole


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only directories")
def test_compile_into_a_read_only_directory(tmp_path):
    src = tmp_path / "m.toml"
    src.write_text(MINIMAL)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        _one_line_error(run("compile", str(src), "-o", str(ro / "m.nshow")), "permission denied")
    finally:
        ro.chmod(0o755)


def test_output_checks_unit(tmp_path):
    from choreography.cli import UserError, output_directory, output_file

    assert output_file(str(tmp_path / "a" / "b.nshow")) == tmp_path / "a" / "b.nshow"
    assert output_directory(str(tmp_path / "new")) == tmp_path / "new"
    (tmp_path / "f").write_text("")
    for call in (lambda: output_file(str(tmp_path)), lambda: output_file(str(tmp_path / "f" / "x")),
                 lambda: output_directory(str(tmp_path / "f"))):
        with pytest.raises(UserError):
            call()
    assert not (tmp_path / "a").exists() and not (tmp_path / "new").exists()   # checking creates nothing
