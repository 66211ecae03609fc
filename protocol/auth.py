"""Authenticated messages: who may speak on which key, and no message twice.

Every payload a run's process publishes is *sealed* (``Sealer.seal``) and every payload
it hears is *unsealed* (``Opener.unseal``) before it is decoded. The seal is an
*authenticator*: a vector of message authentication codes, one per member of the run,
as PBFT (Castro and Liskov, OSDI 1999) uses instead of signatures, because a MAC is
cheap where a signature check is not: an Ed25519 check costs about a hundred keyed
BLAKE2b MACs (docs/benchmarks.md, Messages; ``benchmarks/bench_swarm.py`` prints what the
seal costs a swarm episode).

Keys. Every member (the world and each defender) holds a static X25519 key pair; the
run's ``Roster`` holds every member's public key. Members a and b share the pairwise key

    K(a, b) = HKDF-SHA256(X25519(a, b), info = "dpdp-auth-v2|<run_id>|<lo>|<hi>")

(``lo`` < ``hi`` their roster indices: the world is 0, defender i is i + 1), which nobody
else can compute. A sealed frame is::

    MAGIC "DPA4" | role u8 (0 world, 1 defender) | id u32 | seq u64 | n u16 | n tags of 16 bytes | payload

big-endian. The tags are for the receivers of the key (``receivers``): on ``world`` and
``peer/<i>``, one per defender, by id (the sender's own slot zero); on ``obs/<i>`` one,
for defender i; on ``to_world/<i>`` one, for the world. Tag j = BLAKE2b-128 keyed with
K(sender, receiver j) (RFC 7693's MAC mode) of the digest D = BLAKE2b-256(head | key |
0x00 | payload), ``head`` the 19 bytes before the tags and ``key`` the Zenoh key the frame
is published on (so a frame moved to another key, or to another run, does not verify).
MACing a collision-resistant digest instead of the frame (hash-then-MAC; "DPA3" MACed the
frame itself) lets the sender hash a frame once for all its receivers, which matters for big teams
(docs/benchmarks.md). ``Opener.unseal`` accepts a frame only if

1. it is a frame with as many tags as its key has receivers (else ``unsealed``),
2. its sender is in the run's roster (else ``unknown_sender``),
3. its sender owns the key (``world`` and ``obs/*`` belong to the world, ``to_world/<i>``
   and ``peer/<i>`` to defender i, keys of another run to nobody; else ``wrong_sender``:
   one member speaking for another),
4. the receiver's own tag verifies (else ``forged``): only the sender and the receiver
   hold their pairwise key, so no third member and no outsider can make it,
5. its sequence number was not seen before from that sender (else ``replay``): each
   process numbers its frames upwards from a start it chooses (the edge uses the wall
   clock in ns, so a restarted process continues above its earlier numbers); the opener
   keeps, per sender, the highest number seen and the numbers seen within
   ``REPLAY_WINDOW`` below it, and refuses a number it has seen or one older than that.

What this protects and what it does not is in docs/protocol.md §8. The primitives are
X25519 (RFC 7748) and HKDF (RFC 5869) from the ``cryptography`` package and keyed BLAKE2b
(RFC 7693) from the standard library; nothing here is home-made cryptography. Pure: no files, no
clocks (``experiments.credentials`` reads and writes keys).
"""

from __future__ import annotations

import hmac
import struct
from dataclasses import dataclass, field
from functools import lru_cache
from hashlib import blake2b

from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric.x25519 import X25519PrivateKey, X25519PublicKey
from cryptography.hazmat.primitives.kdf.hkdf import HKDF

from . import keys
from .errors import ProtocolError

__all__ = [
    "MAGIC",
    "REPLAY_WINDOW",
    "REASONS",
    "TAG_BYTES",
    "DIGEST_BYTES",
    "AuthRejected",
    "Member",
    "Roster",
    "Keyring",
    "Sealer",
    "Opener",
    "key_owner",
    "new_private_key",
    "public_bytes",
    "private_bytes",
    "private_from_bytes",
]

MAGIC = b"DPA4"
TAG_BYTES = 16
DIGEST_BYTES = 32  # the frame's digest that the tags MAC: 256 bits, 128-bit collision resistance
_HEAD = struct.Struct(">4sBIQH")  # magic, role, id, seq, n tags
_ROLES = {"world": 0, "defender": 1}
REPLAY_WINDOW = 1 << 16
"""Sequence numbers this far below a sender's highest are refused outright (``replay``)."""
REASONS = ("unsealed", "unknown_sender", "wrong_sender", "forged", "replay")
"""Every reason ``Opener.unseal`` can give, in the order the checks run."""


class AuthRejected(ProtocolError):
    """A payload that fails authentication; ``reason`` is one of ``REASONS``."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


@dataclass(frozen=True)
class Member:
    """One process of a run: ``role`` "world" (id 0) or "defender" (id = defender id)."""

    role: str
    ident: int

    def __post_init__(self) -> None:
        if self.role not in _ROLES:
            raise ValueError(f"role must be one of {tuple(_ROLES)}, got {self.role!r}")
        if isinstance(self.ident, bool) or not isinstance(self.ident, int) or not 0 <= self.ident < 2**32:
            raise ValueError(f"member id must be an int in [0, 2**32), got {self.ident!r}")
        if self.role == "world" and self.ident != 0:
            raise ValueError("the world's id is 0")

    @property
    def index(self) -> int:
        """Position in the roster: the world 0, defender i at i + 1."""
        return 0 if self.role == "world" else self.ident + 1

    def __str__(self) -> str:
        return "world" if self.role == "world" else f"defender {self.ident}"


def new_private_key() -> X25519PrivateKey:
    return X25519PrivateKey.generate()


def public_bytes(key: X25519PrivateKey | X25519PublicKey) -> bytes:
    """The 32 raw bytes of a public key (of a private key: its public half)."""
    pub = key.public_key() if isinstance(key, X25519PrivateKey) else key
    return pub.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)


def private_bytes(key: X25519PrivateKey) -> bytes:
    """The 32 raw bytes of a private key."""
    return key.private_bytes(serialization.Encoding.Raw, serialization.PrivateFormat.Raw, serialization.NoEncryption())


def private_from_bytes(raw: bytes) -> X25519PrivateKey:
    if len(raw) != 32:
        raise ValueError(f"an X25519 private key is 32 bytes, got {len(raw)}")
    return X25519PrivateKey.from_private_bytes(raw)


@dataclass(frozen=True)
class Roster:
    """The public keys of a run's members: the world's and one per defender id.

    ``defenders[i]`` is defender i's 32-byte X25519 public key. The launcher makes a fresh
    roster per run (``experiments.credentials``); every process of the run holds the same.
    """

    run_id: str
    world: bytes
    defenders: tuple[bytes, ...]

    def __post_init__(self) -> None:
        keys.validate_run_id(self.run_id)
        for who, raw in [("world", self.world)] + [(f"defender {i}", d) for i, d in enumerate(self.defenders)]:
            if not isinstance(raw, bytes) or len(raw) != 32:
                raise ValueError(f"roster: the public key of {who} must be 32 bytes")

    @property
    def size(self) -> int:
        return 1 + len(self.defenders)

    def has(self, member: Member) -> bool:
        return member.role == "world" or member.ident < len(self.defenders)

    def public_key(self, member: Member) -> bytes | None:
        if not self.has(member):
            return None
        return self.world if member.role == "world" else self.defenders[member.ident]

    def members(self) -> list[Member]:
        return [Member("world", 0)] + [Member("defender", i) for i in range(len(self.defenders))]

    def to_doc(self) -> dict:
        return {"run_id": self.run_id, "world": self.world.hex(), "defenders": [d.hex() for d in self.defenders]}

    @classmethod
    def from_doc(cls, doc: object) -> "Roster":
        """A roster from ``to_doc``'s shape; ValueError naming what is wrong."""
        if not isinstance(doc, dict) or set(doc) != {"run_id", "world", "defenders"}:
            raise ValueError("roster: expected the keys run_id, world, defenders")
        try:
            world = bytes.fromhex(doc["world"])
            defenders = tuple(bytes.fromhex(d) for d in doc["defenders"])
        except (TypeError, ValueError, AttributeError):
            raise ValueError("roster: public keys must be hex strings") from None
        return cls(doc["run_id"], world, defenders)


@lru_cache(maxsize=4096)
def key_owner(key: str, run_id: str) -> Member | None:
    """The member of run ``run_id`` that may publish on ``key`` (module doc, rule 3); None if
    nobody may (also for any key of another run)."""
    try:
        info = keys.parse_key(key)
    except ValueError:
        return None
    if info.run_id != run_id:
        return None
    if info.channel in ("world", "obs"):
        return Member("world", 0)
    if info.channel in ("to_world", "peer") and info.ident is not None and info.ident < 2**32:
        return Member("defender", info.ident)
    return None


@dataclass(frozen=True)
class Keyring:
    """One member's pairwise keys with every member of the roster (module doc, Keys)."""

    member: Member
    roster: Roster
    pairwise: tuple[bytes, ...] = field(repr=False)

    @classmethod
    def derive(cls, member: Member, private_key: X25519PrivateKey, roster: Roster) -> "Keyring":
        """ValueError if ``member`` is not in ``roster`` or ``private_key`` is not its key."""
        if roster.public_key(member) != public_bytes(private_key):
            raise ValueError(f"the private key is not the key of {member} in the roster of run {roster.run_id}")
        pair = []
        for other in roster.members():
            if other == member:
                pair.append(b"")
                continue
            shared = private_key.exchange(X25519PublicKey.from_public_bytes(roster.public_key(other)))
            lo, hi = sorted((member.index, other.index))
            info = f"dpdp-auth-v2|{roster.run_id}|{lo}|{hi}".encode()
            pair.append(HKDF(algorithm=hashes.SHA256(), length=32, salt=None, info=info).derive(shared))
        return cls(member, roster, tuple(pair))


@lru_cache(maxsize=4096)
def receivers(key: str, run_id: str, n_defenders: int) -> tuple[Member, ...]:
    """Who a frame on ``key`` carries tags for (module doc), in tag order; () for a key
    nobody of run ``run_id`` publishes on."""
    if key_owner(key, run_id) is None:
        return ()
    info = keys.parse_key(key)
    if info.channel == "obs":
        return (Member("defender", info.ident),)
    if info.channel == "to_world":
        return (Member("world", 0),)
    return _team(n_defenders)


@lru_cache(maxsize=16)
def _team(n_defenders: int) -> tuple[Member, ...]:
    """Defenders 0..n-1, the receivers of every ``world`` and ``peer/<i>`` frame: built once per
    team size, not once per key (a defender of a team of 70 meets 69 new peer keys in its
    first decision; building the tuple for each took almost half of that decision's CPU in
    a profiled run)."""
    return tuple(Member("defender", i) for i in range(n_defenders))


@lru_cache(maxsize=4096)
def _key_bytes(key: str) -> bytes:
    return key.encode() + b"\x00"


_ZERO_TAG = bytes(TAG_BYTES)


def _digest(head: bytes, key: str, payload: bytes) -> bytes:
    """D of the module doc: the BLAKE2b-256 of head | key | 0x00 | payload, which the tags MAC."""
    return blake2b(b"".join((head, _key_bytes(key), payload)), digest_size=DIGEST_BYTES).digest()


class Sealer:
    """Seals one member's payloads: ``seal(key, payload)`` -> frame (module doc)."""

    def __init__(self, keyring: Keyring, start_seq: int) -> None:
        if not 0 <= start_seq < 2**63:
            raise ValueError(f"start_seq must be in [0, 2**63), got {start_seq}")
        self.member = keyring.member
        self._ring = keyring
        self._seq = int(start_seq)
        self._role = _ROLES[keyring.member.role]
        self._n = len(keyring.roster.defenders)
        self._run = keyring.roster.run_id

    def seal(self, key: str, payload: bytes) -> bytes:
        self._seq += 1
        to = receivers(key, self._run, self._n)
        head = _HEAD.pack(MAGIC, self._role, self.member.ident, self._seq, len(to))
        digest = _digest(head, key, payload)
        pair = self._ring.pairwise
        tags = [
            _ZERO_TAG if r == self.member else blake2b(digest, key=pair[r.index], digest_size=TAG_BYTES).digest()
            for r in to
        ]
        return b"".join((head, *tags, payload))


class _Window:
    """Sequence numbers seen from one sender (module doc, rule 5)."""

    __slots__ = ("top", "seen")

    def __init__(self) -> None:
        self.top = -1
        self.seen: set[int] = set()

    def fresh(self, seq: int) -> bool:
        return seq > self.top - REPLAY_WINDOW and seq not in self.seen

    def add(self, seq: int) -> None:
        self.seen.add(seq)
        if seq > self.top:
            self.top = seq
            if len(self.seen) > 2 * REPLAY_WINDOW:
                floor = self.top - REPLAY_WINDOW
                self.seen = {s for s in self.seen if s > floor}


class Opener:
    """Unseals frames for one receiver: ``unseal(key, frame)`` -> payload, or
    ``AuthRejected`` with the reason (module doc)."""

    def __init__(self, keyring: Keyring) -> None:
        self._ring = keyring
        self._roster = keyring.roster
        self._n = len(keyring.roster.defenders)
        me = keyring.member
        # (role byte, id) -> (member, our pairwise key with it, its replay window); us excluded
        self._senders = {
            (_ROLES[m.role], m.ident): (m, keyring.pairwise[m.index], _Window())
            for m in keyring.roster.members()
            if m != me
        }
        self._keys: dict[str, tuple[int, int, Member | None, bytes]] = {}  # key -> (tags, our slot, owner, bytes)

    def _key(self, key: str) -> tuple[int, int, Member | None, bytes]:
        plan = self._keys.get(key)
        if plan is None:
            to = receivers(key, self._roster.run_id, self._n)
            me = self._ring.member
            plan = (len(to), to.index(me) if me in to else -1, key_owner(key, self._roster.run_id), _key_bytes(key))
            if len(self._keys) >= 4096:  # keys of a flood: keep the table bounded
                self._keys.clear()
            self._keys[key] = plan
        return plan

    def unseal(self, key: str, frame: bytes) -> bytes:
        if len(frame) < _HEAD.size or frame[:4] != MAGIC:
            raise AuthRejected("unsealed", f"{len(frame)} bytes without a dpdp seal")
        _magic, role, ident, seq, n = _HEAD.unpack_from(frame)
        n_tags, slot, owner, key_bytes = self._key(key)
        start = _HEAD.size + n * TAG_BYTES
        if n != n_tags or len(frame) < start:
            raise AuthRejected("unsealed", f"a seal of {n} tags in {len(frame)} bytes, the key has {n_tags} receivers")
        known = self._senders.get((role, ident))
        if known is None:
            if (role, ident) == (_ROLES[self._ring.member.role], self._ring.member.ident):
                raise AuthRejected("forged", f"a frame in our own name ({self._ring.member})")
            raise AuthRejected(
                "unknown_sender", f"role {role} id {ident} is not in the roster of run {self._roster.run_id}"
            )
        sender, k, window = known
        if owner != sender:
            raise AuthRejected("wrong_sender", f"{sender} sealed a message on the key of {owner or 'nobody'}")
        if slot < 0:
            raise AuthRejected("forged", f"a frame of {sender} on {key} holds no tag for {self._ring.member}")
        at = _HEAD.size + slot * TAG_BYTES
        payload = frame[start:]
        digest = blake2b(b"".join((frame[: _HEAD.size], key_bytes, payload)), digest_size=DIGEST_BYTES).digest()
        want = blake2b(digest, key=k, digest_size=TAG_BYTES).digest()
        if not hmac.compare_digest(want, frame[at : at + TAG_BYTES]):
            raise AuthRejected("forged", f"the tag of {sender} for {self._ring.member} does not verify")
        if not window.fresh(seq):
            raise AuthRejected("replay", f"{sender} sequence number {seq} seen before (highest {window.top})")
        window.add(seq)
        return payload
