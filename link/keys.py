"""Fleet keys: a master key file, per-drone per-direction keys derived with HKDF.

Files are text, mode 0600 in a 0700 directory, created durably, and refused
when group or others can read them, when they belong to another user, or
when others could replace them (`files`). A running process locks the key
file it uses (`lock_key`), so two processes never share a key unnoticed.
Key bytes never appear in a repr, a log line or an exception message.

The per-drone keys are long-term secrets: no datagram is ever encrypted
under them. They only authenticate the handshake that derives each
session's fresh keys (`handshake`).

    master.key               nightshow-master-key 1 / key_id / 32-byte secret (hex)
    drone_NNN.key            nightshow-drone-key 1 / drone / key_id / up key+salt / down key+salt
    net_KK_drone_NNN.key     nightshow-drone-key 2 / network / drone / key_id / up key+salt / down key+salt

A fleet larger than one network (254 MAVLink system ids) flies on several
networks, and keys are per (network, system id): NNN is the system id on
network KK. Network 1 keeps the single-network names and derivation, so its
key files are those of a one-network fleet; system id 5 on network 2 has
keys of its own, which network 1's ground endpoint cannot verify.

Derivation (RFC 5869, HKDF-SHA256): 20 bytes = AES-128 key || 4-byte nonce
salt, with salt b"nightshow-link-v1" and info b"drone <N> <up|down> <key_id>"
on network 1, b"network <K> drone <N> <up|down> <key_id>" on network K > 1.
`up` is drone to ground, `down` ground to drone.
"""

from __future__ import annotations

import secrets
from dataclasses import dataclass, field
from pathlib import Path

from cryptography.hazmat.primitives import hashes
from cryptography.hazmat.primitives.kdf.hkdf import HKDF

from ._aead import KEY_BYTES, SALT_BYTES
from .errors import KeyFileError
from .files import FileLock, check_private_file, create_private_file, lock_exclusive, private_dir

MASTER_FILE = "master.key"
_SALT = b"nightshow-link-v1"
MAX_SYSTEM_ID = 254
"""Highest drone system id on a network (255 is the ground station's)."""
MAX_NETWORKS = 255
"""Highest network number a key file may name."""


@dataclass(frozen=True)
class DirectionKey:
    """Key and nonce salt for one direction of one drone's traffic."""

    key: bytes = field(repr=False)
    salt: bytes = field(repr=False)


@dataclass(frozen=True)
class DroneKeys:
    """What one drone holds: its system id, the key id, both directions, and its network."""

    drone: int
    """MAVLink system id on its network, 1..254."""
    key_id: int
    up: DirectionKey = field(repr=False)
    down: DirectionKey = field(repr=False)
    network: int = 1
    """Network number, from 1."""


@dataclass(frozen=True)
class MasterKey:
    """The fleet master key (ground station only)."""

    key_id: int
    secret: bytes = field(repr=False)

    def derive(self, drone: int, network: int = 1) -> DroneKeys:
        """Both directions' keys for a drone: system id 1..254 on `network` (from 1)."""
        _check_drone(drone, network)
        return DroneKeys(drone, self.key_id, _hkdf(self.secret, drone, "up", self.key_id, network),
                         _hkdf(self.secret, drone, "down", self.key_id, network), network)


def _hkdf(secret: bytes, drone: int, direction: str, key_id: int, network: int = 1) -> DirectionKey:
    scope = "" if network == 1 else f"network {network} "
    out = HKDF(algorithm=hashes.SHA256(), length=KEY_BYTES + SALT_BYTES, salt=_SALT,
               info=f"{scope}drone {drone} {direction} {key_id}".encode()).derive(secret)
    return DirectionKey(out[:KEY_BYTES], out[KEY_BYTES:])


def _check_drone(drone: int, network: int = 1) -> None:
    if not 1 <= network <= MAX_NETWORKS:
        raise KeyFileError(f"network must be 1..{MAX_NETWORKS}, got {network}")
    if not 1 <= drone <= MAX_SYSTEM_ID:
        raise KeyFileError(f"drone must be a MAVLink system id 1..{MAX_SYSTEM_ID}, got {drone}: a fleet of more "
                           f"than {MAX_SYSTEM_ID} drones flies on several networks (show.network_size or "
                           "[[network]] in the show file), each drone keyed by its network and system id there")


def drone_key_name(drone: int, network: int = 1) -> str:
    """The key file name of system id `drone` on `network`: `drone_NNN.key` on network 1, else
    `net_KK_drone_NNN.key`."""
    return f"drone_{drone:03d}.key" if network == 1 else f"net_{network:02d}_drone_{drone:03d}.key"


def init_master(directory: str | Path, key_id: int = 1) -> Path:
    """Create `DIR/master.key` (mode 0600). Refuses to overwrite.

    Args:
        directory: key directory (created 0700 if missing; an existing one must be ours and 0700).
        key_id: identifier carried in every datagram header (1..255).

    Returns:
        The file path.

    Raises:
        KeyFileError: the file already exists, or the directory is not private.
    """
    d = private_dir(directory)
    path = d / MASTER_FILE
    secret = secrets.token_bytes(32)
    _write_private(path, f"nightshow-master-key 1\n{key_id}\n{secret.hex()}\n")
    return path


def provision_drone(directory: str | Path, drone: int, network: int = 1) -> Path:
    """Write a drone's key file from the master key (mode 0600, refuses to overwrite).

    Args:
        directory: key directory holding master.key.
        drone: system id 1..254 on its network.
        network: its network, from 1 (`drone_key_name` gives the file name).

    Returns:
        The file path.
    """
    master = load_master(directory)
    private_dir(directory, create=False)
    keys = master.derive(drone, network)
    path = Path(directory) / drone_key_name(drone, network)
    head = "nightshow-drone-key 1\n" if network == 1 else f"nightshow-drone-key 2\n{network}\n"
    _write_private(path, f"{head}{drone}\n{keys.key_id}\n"
                         f"{keys.up.key.hex()} {keys.up.salt.hex()}\n{keys.down.key.hex()} {keys.down.salt.hex()}\n")
    return path


def load_master(directory: str | Path) -> MasterKey:
    """Read `DIR/master.key`.

    Raises:
        KeyFileError: missing, readable by others, someone else's, or malformed.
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
        KeyFileError: missing, readable by others, someone else's, or malformed.
    """
    path = Path(path)
    lines = _read_private(path)
    try:
        network = 1
        if len(lines) == 6 and lines[0] == "nightshow-drone-key 2":
            network = int(lines.pop(1))                    # version 2: a drone of network K > 1
            if network < 2:
                raise ValueError
            lines[0] = "nightshow-drone-key 1"
        if len(lines) != 5 or lines[0] != "nightshow-drone-key 1":
            raise ValueError
        drone, key_id = int(lines[1]), int(lines[2])
        up_k, up_s = (bytes.fromhex(x) for x in lines[3].split())
        dn_k, dn_s = (bytes.fromhex(x) for x in lines[4].split())
        if len(up_k) != KEY_BYTES or len(dn_k) != KEY_BYTES or len(up_s) != SALT_BYTES or len(dn_s) != SALT_BYTES:
            raise ValueError
    except ValueError:
        raise KeyFileError(f"{path}: not a valid nightshow drone key file") from None
    _check_drone(drone, network)
    return DroneKeys(drone, key_id, DirectionKey(up_k, up_s), DirectionKey(dn_k, dn_s), network)


def lock_key(path: str | Path) -> FileLock:
    """Lock a key file for this process (released when it ends); a second user of the key is refused.

    Args:
        path: `DIR/master.key` or a drone key file.

    Returns:
        The held lock.

    Raises:
        KeyFileError: another running process holds the key.
    """
    path = Path(path)
    what = "the fleet master key" if path.name == MASTER_FILE else "a drone key"
    return lock_exclusive(path, what)


def master_path(directory: str | Path) -> Path:
    """The master key file of a key directory."""
    return Path(directory) / MASTER_FILE


def _write_private(path: Path, text: str) -> None:
    create_private_file(path, text.encode())


def _read_private(path: Path) -> list[str]:
    check_private_file(path)
    try:
        return path.read_text().splitlines()
    except (OSError, UnicodeDecodeError):
        raise KeyFileError(f"{path}: cannot read the key file") from None
