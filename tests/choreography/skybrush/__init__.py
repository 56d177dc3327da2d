"""Tests of the Skybrush interchange; test files in tests/data/skybrush, real Skybrush files in shared/skybrush."""

from tests.conftest import ROOT

DATA = ROOT / "tests" / "data" / "skybrush"
"""Files written by nightshow's exporter and what libskybrush computed from them."""
SHARED = next((p for p in (ROOT.parent / "shared" / "skybrush", ROOT.parent.parent / "shared" / "skybrush")
               if p.exists()), ROOT.parent / "shared" / "skybrush")
"""The real Skybrush files beside the checkout (shared/ in development and CI)."""
