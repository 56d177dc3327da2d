"""Private files: key and state directories 0700, files 0600, owned by us, written durably, locked.

Key files and a drone's state (its flight log) must not be readable by other
users, must not be swapped by another user (a directory others can write
lets them replace a file), must survive a power cut once written (the file
and the directory entry both synced), and must not be shared by two running
processes (two ground stations, or two drones, holding one key would fight
over every session): `lock_exclusive` takes an advisory `flock` on the file
that the kernel drops when the process dies, so a crash never leaves a
stale lock behind.

Every refusal raises `KeyFileError` naming the path and what to change.
"""

from __future__ import annotations

import fcntl
import os
import stat
import tempfile
from pathlib import Path

from .errors import KeyFileError

DIR_MODE = 0o700
FILE_MODE = 0o600


def _check_private(path: Path, st: os.stat_result, what: str, chmod: str) -> None:
    """Refuse what another user owns or group or others may use."""
    if st.st_uid != os.geteuid():
        raise KeyFileError(f"{path}: {what} belongs to uid {st.st_uid}, not to this user (uid {os.geteuid()}); "
                           f"use a {what.split()[-1]} of your own")
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise KeyFileError(f"{path}: {what} is accessible by group or others (mode "
                           f"{stat.S_IMODE(st.st_mode):o}); run chmod {chmod} {path}")


def private_dir(path: str | Path, create: bool = True) -> Path:
    """Make sure `path` is a directory only we can use: ours, mode 0700 (created so if missing).

    Args:
        path: the directory.
        create: create it (and its parents) when missing; False refuses a missing one.

    Returns:
        The path.

    Raises:
        KeyFileError: not a directory, someone else's, or open to group or others.
    """
    path = Path(path)
    if create and not path.exists():
        path.mkdir(mode=DIR_MODE, parents=True, exist_ok=True)
        os.chmod(path, DIR_MODE)               # mkdir's mode is filtered by the umask
        _sync_dir(path.parent)
    try:
        st = path.stat()
    except FileNotFoundError:
        raise KeyFileError(f"{path}: directory not found") from None
    if not stat.S_ISDIR(st.st_mode):
        raise KeyFileError(f"{path}: not a directory")
    _check_private(path, st, "directory", "700")
    return path


def check_private_file(path: str | Path) -> os.stat_result:
    """Refuse a file that is missing, not ours, or open to group or others, or whose directory others can write.

    Args:
        path: the file.

    Returns:
        Its stat.

    Raises:
        KeyFileError: naming the file and the fix.
    """
    path = Path(path)
    try:
        st = path.stat()
    except FileNotFoundError:
        raise KeyFileError(f"{path}: key file not found") from None
    if not stat.S_ISREG(st.st_mode):
        raise KeyFileError(f"{path}: not a regular file")
    _check_private(path, st, "key file", "600")
    parent = path.resolve().parent
    pst = parent.stat()
    if pst.st_mode & (stat.S_IWGRP | stat.S_IWOTH) and not pst.st_mode & stat.S_ISVTX:
        raise KeyFileError(f"{path}: its directory {parent} can be written by group or others, who could replace "
                           f"the file; run chmod 700 {parent}")
    return st


def create_private_file(path: str | Path, data: bytes) -> Path:
    """Create `path` with mode 0600 holding `data`, durably; refuses to overwrite.

    Args:
        path: the new file (its directory must exist).
        data: the contents.

    Returns:
        The path.

    Raises:
        KeyFileError: the file already exists.
    """
    path = Path(path)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, FILE_MODE)
    except FileExistsError:
        raise KeyFileError(f"{path} already exists; refusing to overwrite a key") from None
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    except BaseException:
        path.unlink(missing_ok=True)
        raise
    _sync_dir(path.parent)
    return path


def write_private_atomic(path: str | Path, data: bytes) -> Path:
    """Replace `path` with `data` through a 0600 temporary file, a rename and a directory sync.

    Nothing half-written is ever at `path`, and once this returns the new
    contents survive a power cut (the rename is made durable by syncing the
    directory, which `os.replace` alone does not do).

    Args:
        path: the destination (its directory is created 0700 if missing).
        data: the contents.

    Returns:
        The path.
    """
    path = Path(path)
    if not path.parent.exists():
        private_dir(path.parent)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)   # mkstemp: 0600
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _sync_dir(path.parent)
    return path


def open_private_append(path: str | Path):
    """Open `path` for appending text, creating it 0600 (an existing file must be ours and private).

    Args:
        path: the file; its directory must already be private (see `private_dir`).

    Returns:
        A line-buffered text file object.
    """
    path = Path(path)
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, FILE_MODE)
    try:
        _check_private(path, os.fstat(fd), "file", "600")
    except BaseException:
        os.close(fd)
        raise
    _sync_dir(path.parent)
    return os.fdopen(fd, "a", buffering=1)


class FileLock:
    """An exclusive advisory lock on a file, held until `release` (or the process ends).

    Args:
        path: the file to lock (it must exist).
        what: how the refusal names the holder's role, e.g. "the fleet master key".

    Raises:
        KeyFileError: another process (or another open in this one) holds it.
    """

    def __init__(self, path: str | Path, what: str = "this key"):
        self.path = Path(path)
        self._fd: int | None = os.open(self.path, os.O_RDONLY | os.O_CLOEXEC)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(self._fd)
            self._fd = None
            raise KeyFileError(f"{self.path} is in use by another running process: two processes must not "
                               f"share {what} (their sessions would displace each other); stop the other "
                               "one first") from None

    @property
    def held(self) -> bool:
        """Whether the lock is still held."""
        return self._fd is not None

    def release(self) -> None:
        """Drop the lock (idempotent)."""
        if self._fd is not None:
            os.close(self._fd)                  # closing the descriptor releases the flock
            self._fd = None

    def __enter__(self) -> "FileLock":
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    def __del__(self) -> None:
        self.release()


def lock_exclusive(path: str | Path, what: str = "this key") -> FileLock:
    """Lock `path` for this process; see `FileLock`.

    Args:
        path: the file.
        what: names what the file is in the refusal.

    Returns:
        The held lock.
    """
    return FileLock(path, what)


def _sync_dir(path: Path) -> None:
    """fsync a directory so that a create or a rename in it survives a power cut."""
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
