"""Private files: modes, ownership, durable writes, and the lock that keeps two processes off one key."""

from __future__ import annotations

import os
import signal
import stat
import subprocess
import sys

import pytest

from link.errors import KeyFileError
from link.files import (check_private_file, create_private_file, lock_exclusive, open_private_append, private_dir,
                        write_private_atomic)
from link.keys import init_master, load_drone, load_master, lock_key, master_path, provision_drone
from tests.conftest import ROOT

ROOT_USER = os.geteuid() == 0


def _mode(p) -> int:
    return stat.S_IMODE(os.stat(p).st_mode)


def test_directories_are_made_0700_whatever_the_umask(tmp_path):
    old = os.umask(0)
    try:
        d = private_dir(tmp_path / "a" / "b")
    finally:
        os.umask(old)
    assert _mode(d) == 0o700


def test_an_open_directory_is_refused_with_the_fix(tmp_path):
    d = tmp_path / "keys"
    d.mkdir(mode=0o755)
    os.chmod(d, 0o755)
    with pytest.raises(KeyFileError, match=r"accessible by group or others \(mode 755\); run chmod 700"):
        private_dir(d)
    with pytest.raises(KeyFileError, match="chmod 700"):
        init_master(d)                                   # an existing key directory no longer keeps its mode
    assert not (d / "master.key").exists()
    with pytest.raises(KeyFileError, match="not a directory"):
        (tmp_path / "f").write_text("x")
        private_dir(tmp_path / "f")


def test_files_are_0600_created_once_and_replaced_atomically(tmp_path):
    d = private_dir(tmp_path / "s")
    f = create_private_file(d / "k", b"one")
    assert _mode(f) == 0o600 and f.read_bytes() == b"one"
    with pytest.raises(KeyFileError, match="refusing to overwrite"):
        create_private_file(d / "k", b"two")
    old = os.umask(0)
    try:
        g = write_private_atomic(d / "report.json", b"{}")
    finally:
        os.umask(old)
    assert _mode(g) == 0o600 and g.read_bytes() == b"{}"
    write_private_atomic(g, b"[]")
    assert g.read_bytes() == b"[]" and sorted(p.name for p in d.iterdir()) == ["k", "report.json"]
    with open_private_append(d / "log") as fh:
        fh.write("a\n")
    assert _mode(d / "log") == 0o600


def test_a_failed_atomic_write_leaves_nothing_behind(tmp_path, monkeypatch):
    d = private_dir(tmp_path / "s")
    write_private_atomic(d / "r", b"old")

    def boom(*a):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        write_private_atomic(d / "r", b"new")
    assert (d / "r").read_bytes() == b"old" and [p.name for p in d.iterdir()] == ["r"]


def test_renames_and_creates_sync_the_directory(tmp_path, monkeypatch):
    synced = []
    real = os.fsync

    def spy(fd):
        synced.append(stat.S_ISDIR(os.fstat(fd).st_mode))
        return real(fd)

    monkeypatch.setattr(os, "fsync", spy)
    d = private_dir(tmp_path / "s")
    synced.clear()
    write_private_atomic(d / "r", b"x")
    assert synced == [False, True]                       # the file, then the directory holding the rename
    synced.clear()
    create_private_file(d / "k", b"x")
    assert synced == [False, True]


def test_readable_or_foreign_key_files_are_refused(tmp_path):
    init_master(tmp_path / "k")
    key = master_path(tmp_path / "k")
    os.chmod(key, 0o640)
    with pytest.raises(KeyFileError, match="chmod 600"):
        load_master(tmp_path / "k")
    os.chmod(key, 0o600)
    os.chmod(tmp_path / "k", 0o777)
    with pytest.raises(KeyFileError, match="could replace the file"):
        load_master(tmp_path / "k")
    os.chmod(tmp_path / "k", 0o700)
    load_master(tmp_path / "k")


@pytest.mark.skipif(not ROOT_USER, reason="changing a file's owner needs root")
def test_files_and_directories_of_another_user_are_refused(tmp_path):
    init_master(tmp_path / "k")
    drone = provision_drone(tmp_path / "k", 2)
    os.chown(drone, 65534, 65534)
    with pytest.raises(KeyFileError, match="belongs to uid 65534"):
        load_drone(drone)
    os.chown(drone, 0, 0)
    load_drone(drone)
    os.chown(tmp_path / "k", 65534, 65534)
    with pytest.raises(KeyFileError, match="belongs to uid 65534"):
        provision_drone(tmp_path / "k", 3)
    os.chown(tmp_path / "k", 0, 0)
    log = tmp_path / "k" / "log"
    log.write_text("")
    os.chmod(log, 0o600)
    os.chown(log, 65534, 65534)
    with pytest.raises(KeyFileError, match="belongs to uid 65534"):
        open_private_append(log)


def test_a_key_is_locked_for_one_process_and_released_when_it_ends(tmp_path):
    init_master(tmp_path / "k")
    key = master_path(tmp_path / "k")
    lock = lock_key(key)
    with pytest.raises(KeyFileError, match="in use by another running process: two processes must not share the "
                                           "fleet master key"):
        lock_key(key)
    lock.release()
    assert not lock.held
    with lock_key(key):
        pass
    # Another process holds it; killed, it leaves no stale lock behind.
    code = (f"import sys, time; sys.path.insert(0, {str(ROOT)!r}); from link.keys import lock_key; "
            f"l = lock_key({str(key)!r}); print('locked', flush=True); time.sleep(60)")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "locked"
        with pytest.raises(KeyFileError, match="in use"):
            lock_key(key)
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=10)
    lock_key(key).release()


def test_drone_key_files_are_locked_too(tmp_path):
    init_master(tmp_path / "k")
    f = provision_drone(tmp_path / "k", 5)
    with lock_key(f):
        with pytest.raises(KeyFileError, match="a drone key"):
            lock_exclusive(f, "a drone key")
    check_private_file(f)
