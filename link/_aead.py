"""The only place that touches AES-GCM directly.

AES-128-GCM (`cryptography`'s AESGCM) with a 96-bit nonce = 4-byte salt ||
64-bit big-endian counter (NIST SP 800-38D section 8.2.1, deterministic
construction): a nonce is never reused as long as the counter never repeats
under one key, which `channel.SendCounter` guarantees.
"""

from __future__ import annotations

import struct

from cryptography.exceptions import InvalidTag
from cryptography.hazmat.primitives.ciphers.aead import AESGCM

from .errors import AuthenticationError

KEY_BYTES = 16
SALT_BYTES = 4
TAG_BYTES = 16


class Aead:
    """AES-128-GCM under one key and nonce salt.

    Args:
        key: 16 bytes.
        salt: 4 bytes, the fixed field of the nonce.
    """

    __slots__ = ("_gcm", "_salt")

    def __init__(self, key: bytes, salt: bytes):
        if len(key) != KEY_BYTES or len(salt) != SALT_BYTES:
            raise ValueError("AES-128-GCM needs a 16-byte key and a 4-byte salt")
        self._gcm = AESGCM(key)
        self._salt = salt

    def __repr__(self) -> str:  # never show key material
        return "Aead(<key hidden>)"

    def seal(self, counter: int, plaintext: bytes, aad: bytes) -> bytes:
        """Encrypt and authenticate; returns ciphertext || 16-byte tag."""
        return self._gcm.encrypt(self._salt + struct.pack(">Q", counter), plaintext, aad)

    def seal_raw(self, counter_bytes: bytes, plaintext: bytes, aad: bytes) -> bytes:
        """`seal` with the counter already as its 8 big-endian bytes (the datagram's own field)."""
        return self._gcm.encrypt(self._salt + counter_bytes, plaintext, aad)

    def open_raw(self, counter_bytes: bytes, ciphertext: bytes, aad: bytes) -> bytes:
        """`open` with the counter as its 8 big-endian bytes.

        Raises:
            AuthenticationError: the tag does not verify (any cause).
        """
        try:
            return self._gcm.decrypt(self._salt + counter_bytes, ciphertext, aad)
        except InvalidTag:
            raise AuthenticationError() from None

    def open(self, counter: int, ciphertext: bytes, aad: bytes) -> bytes:
        """Verify and decrypt.

        Raises:
            AuthenticationError: the tag does not verify (any cause).
        """
        try:
            return self._gcm.decrypt(self._salt + struct.pack(">Q", counter), ciphertext, aad)
        except InvalidTag:
            raise AuthenticationError() from None
