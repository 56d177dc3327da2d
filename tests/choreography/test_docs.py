"""The show-format documentation compiles as written: every ```toml example, on the documented defaults."""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib

import pytest

from tests.conftest import ROOT

DOC = ROOT / "docs" / "show-format.md"
FRAGMENT = "<!-- fragment -->"


def toml_blocks(text: str) -> list[tuple[int, str, bool]]:
    """(line of the opening fence, body, is a fragment) per ```toml block; a fragment follows the marker line."""
    out = []
    lines = text.splitlines()
    k = 0
    while k < len(lines):
        if lines[k].strip() == "```toml":
            start = k
            k += 1
            body = []
            while lines[k].strip() != "```":
                body.append(lines[k])
                k += 1
            marked = start > 0 and lines[start - 1].strip() == FRAGMENT
            out.append((start + 1, "\n".join(body) + "\n", marked))
        k += 1
    return out


BLOCKS = toml_blocks(DOC.read_text(encoding="utf-8"))
WHOLE = [(line, body) for line, body, fragment in BLOCKS if not fragment]


def test_the_doc_has_a_whole_show_and_marks_its_fragments():
    assert WHOLE, "docs/show-format.md has no complete ```toml show"
    assert any(fragment for _, _, fragment in BLOCKS)
    for line, body, _ in BLOCKS:
        tomllib.loads(body)                       # every block is at least valid TOML (line {line})


def test_block_reader_honours_the_marker_only():
    text = "x\n```toml\na = 1\n```\n<!-- fragment -->\n```toml\nb = 2\n```\n"
    assert toml_blocks(text) == [(2, "a = 1\n", False), (6, "b = 2\n", True)]


@pytest.mark.parametrize("line, body", WHOLE, ids=[f"line{line}" for line, _ in WHOLE])
def test_every_whole_example_compiles_with_the_cli(line, body, tmp_path):
    src = tmp_path / "example.toml"
    src.write_text(body)
    out = tmp_path / "example.nshow"
    res = subprocess.run([sys.executable, "-m", "choreography.cli", "compile", str(src), "-o", str(out)],
                         capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert res.returncode == 0, f"docs/show-format.md:{line}: {res.stderr}"
    assert "validation: PASSED" in res.stdout and out.exists()


def test_the_minimal_example_relies_on_the_defaults():
    """The first whole example leaves [vehicle], [safety], [geofence] and [environment] to their defaults."""
    data = tomllib.loads(WHOLE[0][1])
    assert not {"vehicle", "safety", "geofence", "environment"} & set(data)


def test_documented_breach_speed_default_matches_the_parser():
    from choreography.source import DEFAULT_BREACH_SPEED

    row = next(t for t in DOC.read_text().splitlines() if t.startswith("| `breach_speed` |"))
    assert re.search(rf"\| {DEFAULT_BREACH_SPEED:g}\.0 \|", row) or f"| {DEFAULT_BREACH_SPEED:g} |" in row
