"""Authenticated messages: who may speak on which key, and no message twice.

Every payload a run's process publishes is *sealed* (``Sealer.seal``) and every payload
it hears is *opened* (``Opener.unseal``) before it is decoded. A sealed frame is::

    MAGIC (4 bytes "DPA1") | role (1: 0 world, 1 defender) | id (u32) | seq (u64)
    | Ed25519 signature (64) | payload

all big-endian. The signature covers ``MAGIC | role | id | seq | key | 0x00 | payload``,
so a frame is bound to the key it was published on (the run id is in the key: a frame of
another run or another key does not verify). ``Opener.unseal`` accepts a frame only if

1. it is a frame at all (else ``unsigned``),
2. its signer is in the run's ``Roster`` (else ``unknown_signer``),
3. its signer owns the key (``world`` and ``obs/*`` belong to the world, ``to_world/<i>``
   and ``peer/<i>`` to defender i; else ``wrong_signer``: one member speaking for another),
4. the signature verifies with the signer's public key (else ``bad_signature``),
5. its sequence number was not seen before from that signer (else ``replay``): each
   process numbers its frames from a start it chooses (the edge uses the wall clock in
   ns, so a restarted process continues above its earlier numbers); the opener keeps,
   per signer, the highest number seen and the numbers seen within ``REPLAY_WINDOW``
   below it, and refuses a number it has seen or one older than the window.

What this protects and what it does not is stated in docs/protocol.md (threat model).
Keys are Ed25519 (RFC 8032) from the ``cryptography`` package; nothing here is home-made
cryptography. Pure: no files, no clocks (``experiments.credentials`` reads and writes keys).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from . import keys
from .errors import ProtocolError

__all__ = ["MAGIC", "REPLAY_WINDOW", "REASONS", "AuthRejected", "Member", "Roster", "Sealer", "Opener",
           "new_private_key", "public_bytes", "private_bytes", "private_from_bytes"]

MAGIC = b"DPA1"
_HEAD = struct.Struct(">4sBIQ")  # magic, role, id, seq
_SIG = 64
_ROLES = {"world": 0, "defender": 1}
_ROLE_NAMES = {v: k for k, v in _ROLES.items()}
REPLAY_WINDOW = 1 << 16
"""Sequence numbers this far below a signer's highest are refused outright (``replay``)."""
REASONS = ("unsigned", "unknown_signer", "wrong_signer", "bad_signature", "replay")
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

    def __str__(self) -> str:
        return "world" if self.role == "world" else f"defender {self.ident}"


def new_private_key() -> Ed25519PrivateKey:
    return Ed25519PrivateKey.generate()


def public_bytes(key: Ed25519PrivateKey | Ed25519PublicKey) -> bytes:
    """The 32 raw bytes of a public key (of a private key: its public half)."""
    from cryptography.hazmat.primitives import serialization

    pub = key.public_key() if isinstance(key, Ed25519PrivateKey) else key
    return pub.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)


def private_bytes(key: Ed25519PrivateKey) -> bytes:
    """The 32 raw bytes of a private key (RFC 8032 seed)."""
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(serialization.Encoding.Raw, serialization.PrivateFormat.Raw,
                             serialization.NoEncryption())


def private_from_bytes(raw: bytes) -> Ed25519PrivateKey:
    if len(raw) != 32:
        raise ValueError(f"an Ed25519 private key is 32 bytes, got {len(raw)}")
    return Ed25519PrivateKey.from_private_bytes(raw)


@dataclass(frozen=True)
class Roster:
    """The public keys of a run's members: the world's and one per defender id.

    ``defenders[i]`` is defender i's 32-byte public key. The launcher makes a fresh roster
    per run (``experiments.credentials``); every process of the run holds the same one.
    """

    run_id: str
    world: bytes
    defenders: tuple[bytes, ...]
    _keys: dict = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        keys.validate_run_id(self.run_id)
        for who, raw in [("world", self.world)] + [(f"defender {i}", d) for i, d in enumerate(self.defenders)]:
            if not isinstance(raw, bytes) or len(raw) != 32:
                raise ValueError(f"roster: the public key of {who} must be 32 bytes")
        built = {Member("world", 0): Ed25519PublicKey.from_public_bytes(self.world)}
        built.update({Member("defender", i): Ed25519PublicKey.from_public_bytes(d)
                      for i, d in enumerate(self.defenders)})
        object.__setattr__(self, "_keys", built)

    def public_key(self, member: Member) -> Ed25519PublicKey | None:
        return self._keys.get(member)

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


def _signed(head: bytes, key: str, payload: bytes) -> bytes:
    return b"".join((head, key.encode(), b"\x00", payload))


class Sealer:
    """Seals one member's payloads: ``seal(key, payload)`` -> frame (module doc)."""

    def __init__(self, member: Member, private_key: Ed25519PrivateKey, start_seq: int) -> None:
        if not 0 <= start_seq < 2**63:
            raise ValueError(f"start_seq must be in [0, 2**63), got {start_seq}")
        self.member = member
        self._key = private_key
        self._seq = int(start_seq)

    def seal(self, key: str, payload: bytes) -> bytes:
        self._seq += 1
        head = _HEAD.pack(MAGIC, _ROLES[self.member.role], self.member.ident, self._seq)
        return b"".join((head, self._key.sign(_signed(head, key, payload)), payload))


class _Window:
    """Sequence numbers seen from one signer (module doc, rule 5)."""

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
    """Opens frames for one receiver against the run's roster: ``unseal(key, frame)`` ->
    payload, or ``AuthRejected`` with the reason (module doc)."""

    def __init__(self, roster: Roster) -> None:
        self.roster = roster
        self._windows: dict[Member, _Window] = {}

    def unseal(self, key: str, frame: bytes) -> bytes:
        if len(frame) < _HEAD.size + _SIG or frame[:4] != MAGIC:
            raise AuthRejected("unsigned", f"{len(frame)} bytes without a dpdp seal")
        magic, role, ident, seq = _HEAD.unpack_from(frame)
        if role not in _ROLE_NAMES or (role == 0 and ident != 0):
            raise AuthRejected("unknown_signer", f"role {role} id {ident}")
        signer = Member(_ROLE_NAMES[role], ident)
        public = self.roster.public_key(signer)
        if public is None:
            raise AuthRejected("unknown_signer", f"{signer} is not in the roster of run {self.roster.run_id}")
        owner = key_owner(key, self.roster.run_id)
        if owner != signer:
            raise AuthRejected("wrong_signer", f"{signer} sealed a message on the key of {owner or 'nobody'}")
        head, sig, payload = frame[:_HEAD.size], frame[_HEAD.size:_HEAD.size + _SIG], frame[_HEAD.size + _SIG:]
        try:
            public.verify(sig, _signed(head, key, payload))
        except InvalidSignature:
            raise AuthRejected("bad_signature", f"the seal of {signer} does not verify") from None
        window = self._windows.setdefault(signer, _Window())
        if not window.fresh(seq):
            raise AuthRejected("replay", f"{signer} sequence number {seq} seen before (highest {window.top})")
        window.add(seq)
        return payload
