"""Sessions: the handshake that gives every run of every endpoint fresh keys, without I/O.

The drone always initiates; the ground station (or `nightshow command`)
answers. Both hold the drone's long-term key (`keys`), which only
authenticates the handshake; each session's keys come from an ephemeral
X25519 exchange mixed with it through HKDF (RFC 7748, RFC 5869), so they
are new every time even if both sides lost every file, and recorded traffic
of one session means nothing in another (and past sessions stay secret if
the long-term key leaks later). The message layouts are in
docs/link-protocol.md; in short (after the 4-byte prefix of `channel`):

- INIT (drone -> ground, 72 B): drone's session index, ephemeral public key,
  cookie (zeros unless asked for), MAC.
- RESPONSE (ground -> drone, 64 B): ground's index, the drone's index,
  ground's ephemeral public key, the ground's run id (random per process:
  sessions with one ground process share it), MAC bound to the init's MAC.
- COOKIE (ground -> drone, 40 B): under load, a fresh value the drone must
  MAC into its init before the ground does any public-key work.
- HINT (ground -> drone, 32 B): "I hold no session for index X" (a ground
  that restarted hears a drone's datagrams of the old session); bound to
  the index and counter it answers.

MACs are HMAC-SHA256 truncated to 16 bytes under a key derived from the
drone's key. What makes each case safe (WireGuard's rules, adapted):

- A replayed INIT gets an answer but never a session: the keys need the
  drone's ephemeral private key, and the ground keeps its old session until
  the new one is *confirmed* by a data datagram under the new keys.
- A replayed RESPONSE, COOKIE or HINT is bound to a handshake or a session
  that no longer exists and is dropped (`stale_handshake`).
- A flood of replayed INITs spends at most `COOKIELESS_BURST` handshakes per
  drone (plus `COOKIELESS_PER_S`); beyond that the ground answers with a
  cookie, which only the real drone can MAC into a new INIT. A genuine drone
  is therefore never starved, and the flood costs HMACs, not X25519.
- Restarts: a restarted drone initiates at once; a restarted ground answers
  the first datagram of an unknown session with a HINT, which makes the
  drone initiate. Either way the new session is up one round trip after the
  other side hears it. A drone that hears nothing authenticated for
  `SILENCE_REKEY_S`, or whose session is `REKEY_AFTER_S` old, initiates too;
  the old session keeps working until the new one is up (no lock-out), and
  is still accepted for `PREVIOUS_TTL_S` after it for datagrams in flight.

`DroneSessions` and `GroundSessions` are the two state machines; they take
datagrams and the clock time, and queue what to send in `outbox`.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
import struct
from dataclasses import dataclass, field

from cryptography.hazmat.primitives import hashes
from cryptography.hazmat.primitives.asymmetric.x25519 import X25519PrivateKey, X25519PublicKey
from cryptography.hazmat.primitives.kdf.hkdf import HKDF

from ._aead import KEY_BYTES, SALT_BYTES
from .channel import (GROUND_ID, PREFIX, TYPE_COOKIE, TYPE_HINT, TYPE_INIT, TYPE_RESPONSE, VERSION,
                      SecureChannel)
from .keys import DirectionKey, DroneKeys, MasterKey

INIT = struct.Struct(">BBBBI32s16s16s")
RESPONSE = struct.Struct(">BBBBII32s4s16s")
COOKIE = struct.Struct(">BBBBI16s16s")
HINT = struct.Struct(">BBBBIQ16s")
MAC_BYTES = 16
NO_COOKIE = bytes(16)

HANDSHAKE_RETRY_S = 0.5
"""A drone's handshake unanswered this long is started afresh (new ephemeral key, new index)."""
SILENCE_REKEY_S = 3.0
"""A drone that heard nothing authenticated from the ground this long starts a new handshake (three
missed 1 Hz heartbeats), keeping its current session meanwhile."""
REKEY_AFTER_S = 600.0
"""A session this old is replaced by a new one (forward secrecy over a long night)."""
REKEY_AFTER_MESSAGES = 1 << 60
"""A session that has sent this many datagrams is replaced (far below the 2**64 counter space)."""
PREVIOUS_TTL_S = 2.0
"""After a new session takes over, datagrams still in flight on the old one are accepted this long."""
PENDING_TTL_S = 5.0
"""An answered handshake not confirmed within this time is forgotten when the drone's next INIT comes."""
MAX_PENDING = 8
"""Answered handshakes awaiting confirmation kept per drone (replays cannot push the real one out: see
COOKIELESS_BURST)."""
COOKIELESS_BURST = 3
COOKIELESS_PER_S = 1.0
"""Handshakes per drone the ground answers without a cookie: a burst, then a rate."""
KEYED_BURST = 10
KEYED_PER_S = 5.0
"""Handshakes with a valid cookie answered per drone (bounds what a misbehaving key holder can cost)."""
REPLY_INTERVAL_S = 0.1
"""Cookies and hints go to addresses nothing authenticated: at most one per drone, link, source address
and kind in this time (each is smaller than the datagram that asked for it, so nothing is amplified)."""
REPLY_TABLE = 1024
"""Addresses the reply limiter remembers; beyond that it forgets the oldest (more permissive, never
stricter, so a flood from many addresses cannot starve the real drone of its cookie)."""
RESEND_S = 0.25
"""An answered INIT arriving again (its copy on the other link, or a retransmission) is answered again
on a link at most this often."""
COOKIE_ROTATE_S = 30.0
"""The ground's cookie secret changes this often; a cookie is valid for one or two periods."""
SEEN_INITS = 64
"""INIT MACs remembered per drone to refuse exact replays within a run."""


@dataclass(frozen=True)
class HandshakeKeys:
    """What a drone's long-term key gives the handshake: the MAC key and the key-derivation salt."""

    drone: int
    key_id: int
    mac_key: bytes = field(repr=False)
    kdf_key: bytes = field(repr=False)


def handshake_keys(keys: DroneKeys) -> HandshakeKeys:
    """Derive the handshake keys from a drone's key file contents (HKDF-SHA256, RFC 5869).

    Args:
        keys: the drone's long-term keys (both directions).

    Returns:
        Its handshake keys; the same on the ground (derived from the master) and on the drone.
    """
    ikm = keys.up.key + keys.up.salt + keys.down.key + keys.down.salt
    scope = "" if keys.network == 1 else f" network {keys.network}"     # network 1: as a one-network fleet
    out = HKDF(algorithm=hashes.SHA256(), length=64, salt=b"nightshow-session-v2",
               info=f"handshake drone {keys.drone} key {keys.key_id}{scope}".encode()).derive(ikm)
    return HandshakeKeys(keys.drone, keys.key_id, out[:32], out[32:])


def _mac(key: bytes, data: bytes) -> bytes:
    return hmac.digest(key, data, "sha256")[:MAC_BYTES]


def _public(private: X25519PrivateKey) -> bytes:
    return private.public_key().public_bytes_raw()


def build_init(hk: HandshakeKeys, index: int, ephemeral_public: bytes, cookie: bytes = NO_COOKIE) -> bytes:
    """An INIT datagram (72 bytes).

    Args:
        hk: the drone's handshake keys.
        index: the drone's index for the new session (u32).
        ephemeral_public: the drone's ephemeral X25519 public key (32 bytes).
        cookie: the ground's cookie when it asked for one (16 bytes), else zeros.
    """
    body = INIT.pack(VERSION, TYPE_INIT, hk.key_id, hk.drone, index, ephemeral_public, cookie, NO_COOKIE)
    return body[:-MAC_BYTES] + _mac(hk.mac_key, body[:-MAC_BYTES])


def build_response(hk: HandshakeKeys, index: int, init: bytes, ephemeral_public: bytes, run_id: bytes) -> bytes:
    """A RESPONSE datagram (64 bytes) answering `init`.

    Args:
        hk: the drone's handshake keys.
        index: the ground's index for the new session.
        init: the INIT answered.
        ephemeral_public: the ground's ephemeral X25519 public key.
        run_id: the ground process's 4-byte run id.
    """
    body = RESPONSE.pack(VERSION, TYPE_RESPONSE, hk.key_id, GROUND_ID, index, _u32(init, 4), ephemeral_public,
                         run_id, NO_COOKIE)
    return body[:-MAC_BYTES] + _mac(hk.mac_key, init[-MAC_BYTES:] + body[:-MAC_BYTES])


def build_cookie_reply(hk: HandshakeKeys, init: bytes, cookie: bytes) -> bytes:
    """A COOKIE datagram (40 bytes) asking the drone to repeat `init` with `cookie`.

    Args:
        hk: the drone's handshake keys.
        init: the INIT answered.
        cookie: the 16-byte cookie.
    """
    body = COOKIE.pack(VERSION, TYPE_COOKIE, hk.key_id, GROUND_ID, _u32(init, 4), cookie, NO_COOKIE)
    return body[:-MAC_BYTES] + _mac(hk.mac_key, init[-MAC_BYTES:] + body[:-MAC_BYTES])


def build_hint(hk: HandshakeKeys, unknown_index: int, counter: int) -> bytes:
    """A HINT datagram (32 bytes): the ground holds no session for `unknown_index`.

    Args:
        hk: the drone's handshake keys.
        unknown_index: the receiver index of the datagram that could not be placed.
        counter: that datagram's counter.
    """
    body = HINT.pack(VERSION, TYPE_HINT, hk.key_id, GROUND_ID, unknown_index, counter, NO_COOKIE)
    return body[:-MAC_BYTES] + _mac(hk.mac_key, body[:-MAC_BYTES])


def session_keys(hk: HandshakeKeys, init: bytes, response: bytes, shared: bytes
                 ) -> tuple[DirectionKey, DirectionKey, str]:
    """The session's keys from the X25519 shared secret and the two handshake messages.

    HKDF-SHA256 with the handshake's KDF key as salt and the whole transcript
    in the info: 40 bytes = up key, up salt, down key, down salt (up is
    drone to ground).

    Args:
        hk: the drone's handshake keys.
        init: the INIT.
        response: the RESPONSE.
        shared: the X25519 shared secret.

    Returns:
        (up, down, session id): the session id is 8 hex digits of SHA-256 of the transcript, public.
    """
    out = HKDF(algorithm=hashes.SHA256(), length=2 * (KEY_BYTES + SALT_BYTES), salt=hk.kdf_key,
               info=b"nightshow session v2" + init + response).derive(shared)
    k = KEY_BYTES + SALT_BYTES
    up = DirectionKey(out[:KEY_BYTES], out[KEY_BYTES:k])
    down = DirectionKey(out[k:k + KEY_BYTES], out[k + KEY_BYTES:])
    return up, down, hashlib.sha256(init + response).hexdigest()[:8]


def _u32(data: bytes, offset: int) -> int:
    return int.from_bytes(data[offset:offset + 4], "big")


def _verify(key: bytes, data: bytes, prefix: bytes = b"") -> bool:
    return hmac.compare_digest(_mac(key, prefix + data[:-MAC_BYTES]), data[-MAC_BYTES:])


class AddressLimiter:
    """At most one event per key (drone, link, address, kind) every `interval_s`.

    Args:
        interval_s: the spacing.
        max_keys: keys remembered.
    """

    __slots__ = ("interval_s", "max_keys", "last")

    def __init__(self, interval_s: float, max_keys: int):
        self.interval_s, self.max_keys = interval_s, max_keys
        self.last: dict[tuple, float] = {}

    def allow(self, key: tuple, now: float) -> bool:
        """Whether an event for `key` may happen now (and note it)."""
        t = self.last.get(key)
        if t is not None and now - t < self.interval_s:
            return False
        if len(self.last) >= self.max_keys:
            self.last = {k: v for k, v in self.last.items() if now - v < self.interval_s}
            while len(self.last) >= self.max_keys:
                del self.last[next(iter(self.last))]
        self.last.pop(key, None)
        self.last[key] = now
        return True


class TokenBucket:
    """At most `burst` events at once, refilled at `per_s` a second of the clock.

    Args:
        burst: capacity.
        per_s: refill rate.
    """

    __slots__ = ("burst", "per_s", "tokens", "at")

    def __init__(self, burst: float, per_s: float):
        self.burst, self.per_s = float(burst), float(per_s)
        self.tokens = float(burst)
        self.at: float | None = None

    def take(self, now: float) -> bool:
        """Spend one token if there is one."""
        if self.at is not None:
            self.tokens = min(self.burst, self.tokens + (now - self.at) * self.per_s)
        self.at = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False


def _new_index(taken) -> int:
    while True:
        index = secrets.randbits(32)
        if index and index not in taken:
            return index


# ---------------------------------------------------------------------------------------------- drone side


@dataclass
class _Outstanding:
    """A handshake the drone started and has not seen answered."""

    index: int
    private: X25519PrivateKey = field(repr=False)
    init: bytes
    started_at: float
    cookie_used: bool = False


class DroneSessions:
    """The initiator: a drone's sessions with the ground station.

    Args:
        keys: the drone's keys.
        n_links: radio links.
    """

    def __init__(self, keys: DroneKeys, n_links: int):
        self.keys = keys
        self.hk = handshake_keys(keys)
        self.n_links = n_links
        self.current: SecureChannel | None = None
        """The session we send on."""
        self.previous: SecureChannel | None = None
        """The session replaced last, accepted until its `expires`."""
        self.by_index: dict[int, SecureChannel] = {}
        """Our index -> session, for the receive path (current and previous)."""
        self.senders = frozenset({GROUND_ID})
        """Who may talk to a drone: the ground station only."""
        self.outstanding: _Outstanding | None = None
        self._answered_at: float | None = None
        self.handshakes_started = 0
        self.established: list[str] = []
        """Session ids in the order they were established."""
        self._last_response: bytes | None = None
        self.outbox: list[tuple[bytes, int | None, tuple | None]] = []
        """Datagrams to send: (bytes, link or None for every link, None: to the ground)."""

    def __repr__(self) -> str:
        return f"DroneSessions(drone={self.keys.drone}, session={self.current and self.current.session_id})"

    @property
    def last_heard(self) -> float | None:
        """Clock time of the last authenticated word from the ground (a datagram, or the handshake's answer)."""
        times = [t for t in (self._answered_at, self.current and self.current.last_rx,
                             self.previous and self.previous.last_rx) if t is not None]
        return max(times) if times else None

    def lookup(self, index: int, now: float) -> SecureChannel | None:
        """The session a datagram addressed to `index` belongs to (the receive path inlines this)."""
        ch = self.by_index.get(index)
        return ch if ch is None or now <= ch.expires else self.expire(ch)

    def expire(self, ch: SecureChannel) -> None:
        """Forget a replaced session whose grace is over; returns None (no session)."""
        self.by_index.pop(ch.local_index, None)
        if ch is self.previous:
            self.previous = None

    def sending(self) -> SecureChannel | None:
        """The session to seal with (None before the first handshake completes)."""
        return self.current

    def start(self, now: float) -> None:
        """Begin the first handshake."""
        self._initiate(now)

    def poll(self, now: float) -> None:
        """Start a handshake when one is due: none yet, unanswered, silence, age or counter."""
        out, cur = self.outstanding, self.current
        if out is not None:
            if now - out.started_at >= HANDSHAKE_RETRY_S:
                self._initiate(now)
            return
        if cur is None:
            self._initiate(now)
        elif self.last_heard is None or now - self.last_heard >= SILENCE_REKEY_S:
            self._initiate(now)
        elif now - cur.created_at >= REKEY_AFTER_S or cur.counter.value >= REKEY_AFTER_MESSAGES:
            self._initiate(now)

    def next_due(self) -> float:
        """Clock time of the next moment `poll` might act (a retry, silence, age); it may act later."""
        out, cur = self.outstanding, self.current
        if out is not None:
            return out.started_at + HANDSHAKE_RETRY_S
        if cur is None or self.last_heard is None:
            return float("-inf")
        return min(self.last_heard + SILENCE_REKEY_S, cur.created_at + REKEY_AFTER_S)

    def _initiate(self, now: float) -> None:
        private = X25519PrivateKey.generate()
        index = _new_index(self.by_index)
        init = build_init(self.hk, index, _public(private))
        self.outstanding = _Outstanding(index, private, init, now)
        self.handshakes_started += 1
        self.outbox.append((init, None, None))

    def on_unknown_session(self, sender: int, index: int, counter: int, link: int, addr, now: float) -> None:
        """A data datagram for no session we hold: nothing to do (a drone initiates by itself)."""

    def on_handshake(self, data: bytes, link: int, addr, now: float) -> str | None:
        """Take a RESPONSE, COOKIE or HINT; returns None when it was authentic, else the rejection reason."""
        kind = data[1]
        if kind == TYPE_RESPONSE:
            return self._on_response(data, now)
        if kind == TYPE_COOKIE:
            return self._on_cookie(data, now)
        if kind == TYPE_HINT:
            return self._on_hint(data, now)
        return "bad_handshake"                              # a drone never receives an INIT

    def _on_response(self, data: bytes, now: float) -> str | None:
        if len(data) != RESPONSE.size:
            return "bad_handshake"
        out = self.outstanding
        if out is None or _u32(data, 8) != out.index:
            # The same response arriving on the second link after it established the session: benign.
            return None if data == self._last_response else "stale_handshake"
        if not _verify(self.hk.mac_key, data, out.init[-MAC_BYTES:]):
            return "bad_handshake"
        try:
            shared = out.private.exchange(X25519PublicKey.from_public_bytes(data[12:44]))
        except ValueError:                                  # a low-order point: all-zero shared secret
            return "bad_handshake"
        up, down, sid = session_keys(self.hk, out.init, data, shared)
        ch = SecureChannel(self.keys.drone, GROUND_ID, self.keys.key_id, out.index, _u32(data, 4), up, down, sid,
                           self.n_links, now)
        ch.peer_run = data[44:48].hex()
        if self.current is not None:
            if self.previous is not None:
                self.by_index.pop(self.previous.local_index, None)
            self.previous = self.current
            self.previous.expires = now + PREVIOUS_TTL_S
        self.current = ch
        self.by_index[ch.local_index] = ch
        self.outstanding = None
        self._answered_at = now
        self._last_response = data
        self.established.append(sid)
        # An empty datagram at once: it confirms the session to the ground, which then sends on it.
        self.outbox.append((ch.seal(b""), None, None))
        return None

    def _on_cookie(self, data: bytes, now: float) -> str | None:
        if len(data) != COOKIE.size:
            return "bad_handshake"
        out = self.outstanding
        if out is None or _u32(data, 4) != out.index or out.cookie_used:
            return "stale_handshake"
        if not _verify(self.hk.mac_key, data, out.init[-MAC_BYTES:]):
            return "bad_handshake"
        out.init = build_init(self.hk, out.index, _public(out.private), data[8:24])
        out.cookie_used = True
        out.started_at = now                                # a full retry period for the second round trip
        self.outbox.append((out.init, None, None))
        return None

    def _on_hint(self, data: bytes, now: float) -> str | None:
        if len(data) != HINT.size:
            return "bad_handshake"
        if not _verify(self.hk.mac_key, data):
            return "bad_handshake"
        cur = self.current
        index, counter = _u32(data, 4), int.from_bytes(data[8:16], "big")
        if cur is None or index != cur.peer_index or not 0 < counter <= cur.counter.value:
            return "stale_handshake"                        # about a session that is gone already
        if self.outstanding is None:
            self._initiate(now)
        return None


# --------------------------------------------------------------------------------------------- ground side


@dataclass
class _Pending:
    """A handshake the ground answered, waiting for the drone's first datagram under it."""

    channel: SecureChannel
    init_mac: bytes
    response: bytes
    created_at: float
    answered: dict[int, float] = field(default_factory=dict)
    """Link -> clock time it was last answered on."""


@dataclass
class _Peer:
    """The ground's sessions with one drone."""

    hk: HandshakeKeys
    current: SecureChannel | None = None
    previous: SecureChannel | None = None
    """The session replaced last, accepted until its `expires`."""
    pending: list[_Pending] = field(default_factory=list)
    seen: dict[bytes, float] = field(default_factory=dict)
    cookieless: TokenBucket = field(default_factory=lambda: TokenBucket(COOKIELESS_BURST, COOKIELESS_PER_S))
    keyed: TokenBucket = field(default_factory=lambda: TokenBucket(KEYED_BURST, KEYED_PER_S))


class GroundSessions:
    """The responder: the ground station's sessions with every drone.

    Args:
        master: the fleet master key.
        allowed: drone system ids that may talk.
        n_links: radio links.
        network: the network these drones are on (from 1): their keys are derived for it, so a drone of
            another network with the same system id fails every MAC here.
    """

    def __init__(self, master: MasterKey, allowed: set[int], n_links: int, network: int = 1):
        self._master = master
        self.network = network
        self.key_id = master.key_id
        self.allowed = allowed
        self.senders = allowed
        """Who may talk to the ground: the drones allowed."""
        self.n_links = n_links
        self._peers: dict[int, _Peer] = {}
        self.by_index: dict[int, SecureChannel] = {}
        self._replies = AddressLimiter(REPLY_INTERVAL_S, REPLY_TABLE)
        self._cookie_secret = (secrets.token_bytes(32), secrets.token_bytes(32))
        self._cookie_born: float | None = None
        self.run_id = secrets.token_bytes(4)
        """This ground process's id, sent in every RESPONSE (a drone tells a retransmission from this process
        in a new session from a new process's command with the same sequence number)."""
        self.handshakes_answered = 0
        self.outbox: list[tuple[bytes, int, tuple]] = []
        """Datagrams to send: (bytes, link, address)."""

    def __repr__(self) -> str:
        return f"GroundSessions(drones={len(self.allowed)}, sessions={len(self.by_index)}, <keys hidden>)"

    def peer(self, drone: int) -> _Peer | None:
        """The session state of one drone (None when not allowed)."""
        p = self._peers.get(drone)
        if p is None and drone in self.allowed:
            p = self._peers[drone] = _Peer(handshake_keys(self._master.derive(drone, self.network)))
        return p

    def sending(self, drone: int) -> SecureChannel | None:
        """The confirmed session to send to `drone` on (None: none yet)."""
        p = self._peers.get(drone)
        return p.current if p is not None else None

    def addresses(self, drone: int) -> list:
        """Per link, where the drone's current session was heard from (None: not heard on that link)."""
        ch = self.sending(drone)
        return list(ch.addrs) if ch is not None else [None] * self.n_links

    def lookup(self, index: int, now: float) -> SecureChannel | None:
        """The session a datagram addressed to `index` belongs to (current, recent previous or pending)."""
        # A pending session is found however late its confirmation comes (a ground stalled for seconds must
        # not lock the drone out: only the drone can seal under its keys); pendings are swept, for memory,
        # when the next INIT comes. Only a replaced session expires. (The receive path inlines this.)
        ch = self.by_index.get(index)
        return ch if ch is None or now <= ch.expires else self.expire(ch)

    def expire(self, ch: SecureChannel) -> None:
        """Forget a replaced session whose grace is over; returns None (no session)."""
        self._forget(ch)
        p = self._peers[ch.peer]
        if ch is p.previous:
            p.previous = None

    def _forget(self, ch: SecureChannel | None) -> None:
        if ch is not None:
            self.by_index.pop(ch.local_index, None)

    def _drop_pending(self, p: _Peer, pend: _Pending) -> None:
        p.pending.remove(pend)
        self._forget(pend.channel)

    def confirm(self, channel: SecureChannel, now: float) -> None:
        """The drone's first datagram under a pending session verified: it takes over from the current one."""
        p = self._peers[channel.peer]
        for pend in list(p.pending):
            if pend.channel is channel:
                p.pending.remove(pend)
            elif pend.created_at <= channel.created_at:
                self._drop_pending(p, pend)             # older answers the drone will never use
        channel.pending = False
        if p.current is not None:
            self._forget(p.previous)
            p.previous = p.current
            p.previous.expires = now + PREVIOUS_TTL_S
        p.current = channel

    def on_unknown_session(self, sender: int, index: int, counter: int, link: int, addr, now: float) -> None:
        """A drone's datagram for a session we do not hold (we restarted): hint it to start a new one."""
        p = self.peer(sender)
        if p is None or addr is None:
            return
        if self._replies.allow((sender, link, addr, TYPE_HINT), now):
            self.outbox.append((build_hint(p.hk, index, counter), link, addr))

    def on_handshake(self, data: bytes, link: int, addr, now: float) -> str | None:
        """Take an INIT; returns None when it was answered (or was a copy of one answered), else the reason."""
        if data[1] != TYPE_INIT or len(data) != INIT.size:
            return "bad_handshake"                          # the ground only ever receives INITs
        p = self.peer(data[3])
        if p is None:
            return "unknown_sender"
        if not _verify(p.hk.mac_key, data):
            return "bad_handshake"
        mac = data[-MAC_BYTES:]
        for pend in p.pending:
            if pend.init_mac == mac:                        # a copy: the other link's, or a retransmission
                if now - pend.answered.get(link, -1e18) < RESEND_S:
                    return "stale_handshake"
                pend.answered[link] = now
                self.outbox.append((pend.response, link, addr))
                return None
        if mac in p.seen:
            return "stale_handshake"                        # an INIT this run already answered
        cookie = data[40:56]
        if cookie != NO_COOKIE and self._cookie_ok(p, data, cookie, now):
            if not p.keyed.take(now):
                return "handshake_limited"
        elif not p.cookieless.take(now):
            # Under load: make the initiator prove it holds the key now, before any X25519 work.
            if addr is not None and self._replies.allow((p.hk.drone, link, addr, TYPE_COOKIE), now):
                cookie = self._cookie(p, data, self._secrets(now)[0])
                self.outbox.append((build_cookie_reply(p.hk, data, cookie), link, addr))
            return "cookie_required"
        private = X25519PrivateKey.generate()
        try:
            shared = private.exchange(X25519PublicKey.from_public_bytes(data[8:40]))
        except ValueError:
            return "bad_handshake"
        index = _new_index(self.by_index)
        response = build_response(p.hk, index, data, _public(private), self.run_id)
        up, down, sid = session_keys(p.hk, data, response, shared)
        ch = SecureChannel(GROUND_ID, p.hk.drone, self.key_id, index, _u32(data, 4), down, up, sid, self.n_links, now)
        ch.pending = True
        for pend in list(p.pending):
            if now - pend.created_at > PENDING_TTL_S:
                self._drop_pending(p, pend)
        if len(p.pending) >= MAX_PENDING:
            self._drop_pending(p, p.pending[0])
        p.pending.append(_Pending(ch, mac, response, now, {link: now}))
        self.by_index[index] = ch
        p.seen[mac] = now
        if len(p.seen) > SEEN_INITS:
            del p.seen[next(iter(p.seen))]
        self.handshakes_answered += 1
        self.outbox.append((response, link, addr))
        return None

    def _secrets(self, now: float) -> tuple[bytes, bytes]:
        if self._cookie_born is None:
            self._cookie_born = now
        elif now - self._cookie_born >= COOKIE_ROTATE_S:
            self._cookie_secret = (secrets.token_bytes(32), self._cookie_secret[0])
            self._cookie_born = now
        return self._cookie_secret

    @staticmethod
    def _cookie(p: _Peer, init: bytes, secret: bytes) -> bytes:
        return _mac(secret, bytes([p.hk.drone]) + init[4:40])

    def _cookie_ok(self, p: _Peer, init: bytes, cookie: bytes, now: float) -> bool:
        return any(hmac.compare_digest(self._cookie(p, init, s), cookie) for s in self._secrets(now))
