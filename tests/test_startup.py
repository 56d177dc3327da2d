"""Start-up cost: `nightshow --help` builds every command's parser without the heavy modules."""

from __future__ import annotations

import subprocess
import sys

HEAVY = ("scipy", "link._dialect", "asyncio", "onboard.vehicle", "onboard.batch", "cryptography", "viser",
         "choreography.compile")


def test_help_imports_none_of_the_heavy_modules():
    code = ("import sys\nfrom choreography.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            f"print('heavy:' + ','.join(m for m in {HEAVY!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    assert "usage: nightshow" in out.stdout
    assert out.stdout.strip().splitlines()[-1] == "heavy:"    # none of HEAVY was imported


def test_command_names_match_the_actions():
    from gcs._commands import ACTION_NAMES
    from gcs.command import ACTIONS

    assert ACTION_NAMES == tuple(sorted(ACTIONS))


def test_lazy_package_names_still_resolve():
    import link
    import onboard
    from link.channel import SecureChannel
    from onboard.vehicle import Fleet

    assert link.SecureChannel is SecureChannel and onboard.Fleet is Fleet
    assert set(link.__all__) >= {"SecureChannel", "GroundEndpoint", "ManualClock"}
    assert set(onboard.__all__) == {"Fault", "Fleet", "FleetConfig", "MODES", "parse_fault", "run_batch"}
