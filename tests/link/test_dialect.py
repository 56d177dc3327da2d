"""The committed dialect module is what mavgen makes of link/nightshow.xml today."""

from __future__ import annotations

import contextlib
import io

from link import _generate


def test_committed_module_matches_a_fresh_generation(tmp_path):
    out = tmp_path / "fresh.py"
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        _generate.generate(out)
    assert out.read_text() == _generate.MODULE.read_text(), "run `make dialect` and commit link/_dialect.py"
