"""Key files: modes, refusal to overwrite, derivation vectors, clear errors."""

from __future__ import annotations

import os
import stat
import subprocess
import sys

import pytest

from link.errors import KeyFileError
from link.keys import MasterKey, init_master, load_drone, load_master, provision_drone
from tests.conftest import ROOT


def test_derivation_vectors():
    # HKDF-SHA256, salt "nightshow-link-v1", info "drone <N> <dir> <key id>": pinned so that a
    # change to the derivation (which would cut every provisioned drone off) fails here.
    m = MasterKey(1, bytes(range(32)))
    k = m.derive(7)
    assert k.up.key.hex() == VECTOR["up_key"] and k.up.salt.hex() == VECTOR["up_salt"]
    assert k.down.key.hex() == VECTOR["down_key"] and k.down.salt.hex() == VECTOR["down_salt"]
    assert m.derive(8).up.key != k.up.key and MasterKey(2, m.secret).derive(7).up.key != k.up.key


VECTOR = {  # computed once with this derivation and pinned
    "up_key": "66559d61ce3cb0f80bd5fa0b9155d829",
    "up_salt": "d35b5db9",
    "down_key": "347d68be8bf08177981cd37c97135ac3",
    "down_salt": "db739c9b",
}


def test_hkdf_primitive_matches_rfc5869_test_case_1():
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.kdf.hkdf import HKDF

    okm = HKDF(algorithm=hashes.SHA256(), length=42, salt=bytes.fromhex("000102030405060708090a0b0c"),
               info=bytes.fromhex("f0f1f2f3f4f5f6f7f8f9")).derive(bytes.fromhex("0b" * 22))
    assert okm.hex() == ("3cb25f25faacd57a90434f64d0362f2a2d2d0a90cf1a5a4c"
                         "5db02d56ecc4c5bf34007208d5b887185865")


def test_init_and_provision(tmp_path):
    d = tmp_path / "keys"
    path = init_master(d)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    with pytest.raises(KeyFileError, match="already exists"):
        init_master(d)
    p3 = provision_drone(d, 3)
    assert stat.S_IMODE(p3.stat().st_mode) == 0o600
    keys = load_drone(p3)
    assert keys.drone == 3 and keys.up.key == load_master(d).derive(3).up.key
    with pytest.raises(KeyFileError, match="already exists"):
        provision_drone(d, 3)


def test_missing_readable_and_malformed_files(tmp_path):
    with pytest.raises(KeyFileError, match="not found"):
        load_master(tmp_path)
    init_master(tmp_path)
    os.chmod(tmp_path / "master.key", 0o644)
    with pytest.raises(KeyFileError, match="accessible by group or others .*chmod 600"):
        load_master(tmp_path)
    os.chmod(tmp_path / "master.key", 0o600)
    secret_line = (tmp_path / "master.key").read_text().splitlines()[2]
    bad = tmp_path / "drone_009.key"
    bad.write_text("nightshow-drone-key 1\n9\n1\nzz\n")
    os.chmod(bad, 0o600)
    with pytest.raises(KeyFileError) as exc:
        load_drone(bad)
    assert secret_line not in str(exc.value)
    with pytest.raises(KeyFileError, match="1..254"):
        load_master(tmp_path).derive(255)


def test_cli(tmp_path):
    def run(*a):
        return subprocess.run([sys.executable, "-m", "choreography.cli", "keys", *a], capture_output=True,
                              text=True, cwd=ROOT, timeout=60)

    d = str(tmp_path / "k")
    assert run("init", d).returncode == 0
    res = run("init", d)
    assert res.returncode == 2 and res.stderr.startswith("nightshow: error:") and "Traceback" not in res.stderr
    res = run("provision", d, "--drone", "1-4")
    assert res.returncode == 0 and res.stdout.count("wrote") == 4
    secret = (tmp_path / "k" / "master.key").read_text().splitlines()[2]
    assert secret not in res.stdout + res.stderr
    res = run("provision", str(tmp_path / "none"), "--drone", "1")
    assert res.returncode == 2 and "not found" in res.stderr
