"""Fleet keys: a master key file, per-drone per-direction keys derived with HKDF.

Files are text, mode 0600, and refused when group or others can read them.
Key bytes never appear in a repr, a log line or an exception message.

    master.key        nightshow-master-key 1 / key_id / 32-byte secret (hex)
    drone_NNN.key     nightshow-drone-key 1 / drone / key_id / up key+salt / down key+salt

Derivation (RFC 5869, HKDF-SHA256): 20 bytes = AES-128 key || 4-byte nonce
salt, with salt b"nightshow-link-v1" and info b"drone <N> <up|down> <key_id>".
`up` is drone to ground, `down` ground to drone.
"""

from __future__ import annotations

import os
import secrets
import stat
from dataclasses import dataclass, field
from pathlib import Path

from cryptography.hazmat.primitives import hashes
from cryptography.hazmat.primitives.kdf.hkdf import HKDF

from ._aead import KEY_BYTES, SALT_BYTES
from .errors import KeyFileError

MASTER_FILE = "master.key"
_SALT = b"nightshow-link-v1"


@dataclass(frozen=True)
class DirectionKey:
    """Key and nonce salt for one direction of one drone's traffic."""

    key: bytes = field(repr=False)
    salt: bytes = field(repr=False)


@dataclass(frozen=True)
class DroneKeys:
    """What one drone holds: its id, the key id, and both directions."""

    drone: int
    key_id: int
    up: DirectionKey = field(repr=False)
    down: DirectionKey = field(repr=False)


@dataclass(frozen=True)
class MasterKey:
    """The fleet master key (ground station only)."""

    key_id: int
    secret: bytes = field(repr=False)

    def derive(self, drone: int) -> DroneKeys:
        """Both directions' keys for a drone (system id 1..254)."""
        _check_drone(drone)
        return DroneKeys(drone, self.key_id, _hkdf(self.secret, drone, "up", self.key_id),
                         _hkdf(self.secret, drone, "down", self.key_id))


def _hkdf(secret: bytes, drone: int, direction: str, key_id: int) -> DirectionKey:
    out = HKDF(algorithm=hashes.SHA256(), length=KEY_BYTES + SALT_BYTES, salt=_SALT,
               info=f"drone {drone} {direction} {key_id}".encode()).derive(secret)
    return DirectionKey(out[:KEY_BYTES], out[KEY_BYTES:])


def _check_drone(drone: int) -> None:
    if not 1 <= drone <= 254:
        raise KeyFileError(f"drone must be a MAVLink system id 1..254, got {drone}")


def init_master(directory: str | Path, key_id: int = 1) -> Path:
    """Create `DIR/master.key` (mode 0600). Refuses to overwrite.

    Args:
        directory: key directory (created 0700 if missing).
        key_id: identifier carried in every datagram header (1..255).

    Returns:
        The file path.

    Raises:
        KeyFileError: the file already exists.
    """
    d = Path(directory)
    d.mkdir(mode=0o700, parents=True, exist_ok=True)
    path = d / MASTER_FILE
    secret = secrets.token_bytes(32)
    _write_private(path, f"nightshow-master-key 1\n{key_id}\n{secret.hex()}\n")
    return path


def provision_drone(directory: str | Path, drone: int) -> Path:
    """Write `DIR/drone_NNN.key` for one drone from the master key (mode 0600, refuses to overwrite).

    Args:
        directory: key directory holding master.key.
        drone: system id 1..254.

    Returns:
        The file path.
    """
    master = load_master(directory)
    keys = master.derive(drone)
    path = Path(directory) / f"drone_{drone:03d}.key"
    _write_private(path, f"nightshow-drone-key 1\n{drone}\n{keys.key_id}\n"
                         f"{keys.up.key.hex()} {keys.up.salt.hex()}\n{keys.down.key.hex()} {keys.down.salt.hex()}\n")
    return path


def load_master(directory: str | Path) -> MasterKey:
    """Read `DIR/master.key`.

    Raises:
        KeyFileError: missing, readable by others, or malformed.
    """
    path = Path(directory) / MASTER_FILE
    lines = _read_private(path)
    if len(lines) != 3 or lines[0] != "nightshow-master-key 1":
        raise KeyFileError(f"{path}: not a nightshow master key file")
    try:
        key_id, secret = int(lines[1]), bytes.fromhex(lines[2])
    except ValueError:
        raise KeyFileError(f"{path}: malformed master key file") from None
    if not 1 <= key_id <= 255 or len(secret) != 32:
        raise KeyFileError(f"{path}: malformed master key file")
    return MasterKey(key_id, secret)


def load_drone(path: str | Path) -> DroneKeys:
    """Read a drone key file.

    Raises:
        KeyFileError: missing, readable by others, or malformed.
    """
    path = Path(path)
    lines = _read_private(path)
    try:
        if len(lines) != 5 or lines[0] != "nightshow-drone-key 1":
            raise ValueError
        drone, key_id = int(lines[1]), int(lines[2])
        up_k, up_s = (bytes.fromhex(x) for x in lines[3].split())
        dn_k, dn_s = (bytes.fromhex(x) for x in lines[4].split())
        if len(up_k) != KEY_BYTES or len(dn_k) != KEY_BYTES or len(up_s) != SALT_BYTES or len(dn_s) != SALT_BYTES:
            raise ValueError
    except ValueError:
        raise KeyFileError(f"{path}: not a valid nightshow drone key file") from None
    _check_drone(drone)
    return DroneKeys(drone, key_id, DirectionKey(up_k, up_s), DirectionKey(dn_k, dn_s))


def _write_private(path: Path, text: str) -> None:
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise KeyFileError(f"{path} already exists; refusing to overwrite a key") from None
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())


def _read_private(path: Path) -> list[str]:
    try:
        st = path.stat()
    except FileNotFoundError:
        raise KeyFileError(f"{path}: key file not found") from None
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise KeyFileError(f"{path}: key file is accessible by group or others (mode "
                           f"{stat.S_IMODE(st.st_mode):o}); run chmod 600 {path}")
    try:
        return path.read_text().splitlines()
    except (OSError, UnicodeDecodeError):
        raise KeyFileError(f"{path}: cannot read the key file") from None
