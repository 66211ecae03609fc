"""Sealed frames (protocol.auth): every rejection reason, hand-built, and the replay window."""

from __future__ import annotations

import logging
import struct
from hashlib import blake2b

import pytest

from dpdp.protocol import keys
from dpdp.protocol.auth import (
    MAGIC,
    REPLAY_WINDOW,
    TAG_BYTES,
    AuthRejected,
    Keyring,
    Member,
    Opener,
    Roster,
    Sealer,
    new_private_key,
    public_bytes,
)
from dpdp.protocol.codec import decode, encode
from dpdp.protocol.edge import Complaints, Guard
from tests.protocol.protocol_samples import SAMPLES

RUN = "auth-test"
WORLD = Member("world", 0)
D = [Member("defender", i) for i in range(3)]


@pytest.fixture(scope="module")
def team():
    """(roster, {member: private key}) of a world and 3 defenders."""
    private = {WORLD: new_private_key(), **{d: new_private_key() for d in D}}
    roster = Roster(RUN, public_bytes(private[WORLD]), tuple(public_bytes(private[d]) for d in D))
    return roster, private


def ring(team, member) -> Keyring:
    return Keyring.derive(member, team[1][member], team[0])


def sealer(team, member, start=1000) -> Sealer:
    return Sealer(ring(team, member), start)


def opener(team, member) -> Opener:
    return Opener(ring(team, member))


def reason(o: Opener, key: str, frame: bytes) -> str:
    with pytest.raises(AuthRejected) as err:
        o.unseal(key, frame)
    return err.value.reason


def test_pairwise_keys_agree_and_differ_per_pair(team):
    rings = {m: ring(team, m) for m in [WORLD, *D]}
    for a in rings:
        for b in rings:
            if a != b:
                assert rings[a].pairwise[b.index] == rings[b].pairwise[a.index]
                assert len(rings[a].pairwise[b.index]) == 32
    all_keys = {rings[a].pairwise[b.index] for a in rings for b in rings if a != b}
    assert len(all_keys) == 6  # 4 members: 6 pairs, 6 different keys


def test_every_receiver_unseals_what_a_member_sealed_on_its_own_keys(team):
    for msg in SAMPLES.values():
        payload = encode(msg)
        for member, key, receivers, n_tags in [
            (WORLD, keys.world_key(RUN), D, 3),
            (WORLD, keys.obs_key(RUN, 2), D[2:], 1),
            (D[1], keys.peer_key(RUN, 1), [D[0], D[2]], 3),
            (D[2], keys.to_world_key(RUN, 2), [WORLD], 1),
        ]:
            frame = sealer(team, member).seal(key, payload)
            assert len(frame) == 4 + 1 + 4 + 8 + 2 + n_tags * TAG_BYTES + len(payload)
            assert frame[:4] == MAGIC
            for r in receivers:
                assert decode(opener(team, r).unseal(key, frame)) == msg


def test_the_tag_is_the_hmac_of_the_digest_under_the_pairwise_key(team):
    """Golden construction ("DPA4"): on a peer key one tag per defender by id, tag j =
    BLAKE2b-128 keyed with K(sender, defender j) of D = BLAKE2b-256(head | key | 0 |
    payload), the sender's own zero; on to_world one tag, the world's."""
    key = keys.peer_key(RUN, 0)
    frame = sealer(team, D[0], start=41).seal(key, b"hello")
    head = struct.pack(">4sBIQH", MAGIC, 1, 0, 42, 3)
    assert frame[: len(head)] == head and frame.endswith(b"hello") and len(frame) == len(head) + 3 * TAG_BYTES + 5
    k01 = ring(team, D[0]).pairwise[D[1].index]
    tag_of_d1 = frame[len(head) + TAG_BYTES : len(head) + 2 * TAG_BYTES]
    digest = blake2b(head + key.encode() + b"\x00" + b"hello", digest_size=32).digest()
    assert MAGIC == b"DPA4" and tag_of_d1 == blake2b(digest, key=k01, digest_size=16).digest()
    assert frame[len(head) : len(head) + TAG_BYTES] == bytes(TAG_BYTES)  # its own slot
    key = keys.to_world_key(RUN, 0)
    frame = sealer(team, D[0], start=41).seal(key, b"plan")
    head = struct.pack(">4sBIQH", MAGIC, 1, 0, 42, 1)
    k0w = ring(team, D[0]).pairwise[WORLD.index]
    digest = blake2b(head + key.encode() + b"\x00" + b"plan", digest_size=32).digest()
    assert frame == head + blake2b(digest, key=k0w, digest_size=16).digest() + b"plan"


def test_each_rejection_reason(team):
    o = opener(team, D[1])
    peer0 = keys.peer_key(RUN, 0)
    payload = encode(next(iter(SAMPLES.values())))
    good = sealer(team, D[0]).seal(peer0, payload)
    # not a frame: the bare message, a truncated frame, a frame with tags for 5 defenders
    assert reason(o, peer0, payload) == "unsealed"
    assert reason(o, peer0, good[:40]) == "unsealed"
    assert reason(o, peer0, good[:17] + b"\x00\x05" + good[19:] + bytes(2 * TAG_BYTES)) == "unsealed"
    # a sender outside the roster, a role byte that is no role
    big_private = {m: new_private_key() for m in [WORLD] + [Member("defender", i) for i in range(8)]}
    big = Roster(
        RUN, public_bytes(big_private[WORLD]), tuple(public_bytes(big_private[Member("defender", i)]) for i in range(8))
    )
    stranger = Sealer(Keyring.derive(Member("defender", 7), big_private[Member("defender", 7)], big), 5)
    frame7 = stranger.seal(keys.peer_key(RUN, 7), payload)
    frame7 = frame7[:17] + struct.pack(">H", 3) + frame7[19 : 19 + 3 * TAG_BYTES] + frame7[19 + 8 * TAG_BYTES :]
    assert reason(o, keys.peer_key(RUN, 7), frame7) == "unknown_sender"
    assert reason(o, peer0, good[:4] + b"\x02" + good[5:]) == "unknown_sender"
    # one member speaking for another: defender 2 on defender 0's key, a defender on the world's keys
    assert reason(o, peer0, sealer(team, D[2]).seal(peer0, payload)) == "wrong_sender"
    for key in (keys.world_key(RUN), keys.obs_key(RUN, 1)):
        assert reason(o, key, sealer(team, D[0]).seal(key, payload)) == "wrong_sender"
    assert reason(o, peer0, sealer(team, WORLD).seal(peer0, payload)) == "wrong_sender"
    # defender 2 (a member) forging defender 0's message to defender 1: it lacks K(0, 1)
    forged = bytearray(sealer(team, D[2]).seal(keys.peer_key(RUN, 2), payload))
    forged[5:9] = struct.pack(">I", 0)
    assert reason(o, peer0, bytes(forged)) == "forged"
    # an outsider with keys of its own, a flipped payload byte, a frame moved to another key or run
    outsider = Sealer(Keyring.derive(D[0], big_private[Member("defender", 0)], big), 10**12).seal(peer0, payload)
    outsider = outsider[:17] + struct.pack(">H", 3) + outsider[19 : 19 + 3 * TAG_BYTES] + outsider[19 + 8 * TAG_BYTES :]
    assert reason(o, peer0, outsider) == "forged"
    assert reason(o, peer0, good[:-1] + bytes([good[-1] ^ 1])) == "forged"
    other_run = keys.peer_key("another-run", 0)
    of_other_run = sealer(team, D[0]).seal(other_run, payload)
    assert reason(o, peer0, of_other_run) == "unsealed"  # no receiver of this run: no tags
    assert reason(o, other_run, of_other_run) == "wrong_sender"  # nobody of this run owns that key
    assert reason(opener(team, WORLD), keys.to_world_key(RUN, 0), good) == "unsealed"  # moved: 3 tags, 1 expected
    moved = sealer(team, D[0]).seal(keys.to_world_key(RUN, 1), payload)  # defender 0's frame on to_world/1
    assert reason(opener(team, WORLD), keys.to_world_key(RUN, 1), moved) == "wrong_sender"
    tw0 = sealer(team, D[0]).seal(keys.to_world_key(RUN, 0), payload)  # only the world has a tag in it
    assert reason(o, keys.to_world_key(RUN, 0), tw0) == "forged"
    # replay: the good frame twice; each receiver keeps its own window
    assert o.unseal(peer0, good) == payload
    assert reason(o, peer0, good) == "replay"
    assert opener(team, D[2]).unseal(peer0, good) == payload


def test_replay_window_accepts_reordering_refuses_old_and_seen_numbers(team):
    key = keys.peer_key(RUN, 2)
    frames = {
        n: sealer(team, D[2], n - 1).seal(key, b"x%d" % n)
        for n in (10, 11, 12, 9, 10 + REPLAY_WINDOW, 10 + REPLAY_WINDOW + 1)
    }
    o = opener(team, D[0])
    assert o.unseal(key, frames[12]) == b"x12"
    assert o.unseal(key, frames[10]) == b"x10"  # late but within the window, never seen: accepted
    assert o.unseal(key, frames[11]) == b"x11"
    assert reason(o, key, frames[10]) == "replay"
    assert o.unseal(key, frames[10 + REPLAY_WINDOW + 1]) == b"x%d" % (10 + REPLAY_WINDOW + 1)
    assert reason(o, key, frames[9]) == "replay"  # below the window: refused though never seen
    assert o.unseal(key, frames[10 + REPLAY_WINDOW]) == b"x%d" % (10 + REPLAY_WINDOW)


def test_a_restarted_process_continues_above_its_old_numbers(team):
    """The edge starts numbering at the wall clock in ns: a restart's numbers are above the old ones."""
    key = keys.to_world_key(RUN, 1)
    o = opener(team, WORLD)
    first = sealer(team, D[1], 1_700_000_000_000_000_000)
    for _ in range(5):
        o.unseal(key, first.seal(key, b"a"))
    restarted = sealer(team, D[1], 1_700_000_000_500_000_000)
    assert o.unseal(key, restarted.seal(key, b"b")) == b"b"


def test_sequence_number_is_in_the_authenticated_bytes(team):
    key = keys.peer_key(RUN, 0)
    frame = sealer(team, D[0]).seal(key, b"payload")
    seq = struct.unpack_from(">Q", frame, 9)[0]
    bumped = frame[:9] + struct.pack(">Q", seq + 1) + frame[17:]
    assert reason(opener(team, D[1]), key, bumped) == "forged"


def test_keyring_refuses_a_key_that_is_not_the_members(team):
    roster, private = team
    with pytest.raises(ValueError, match="not the key of defender 1"):
        Keyring.derive(D[1], private[D[0]], roster)
    with pytest.raises(ValueError, match="not the key of defender 5"):
        Keyring.derive(Member("defender", 5), private[D[0]], roster)


def test_guard_counts_rejections_by_reason_and_passes_through_when_off(team):
    c = Complaints(logging.getLogger("test"))
    key = keys.peer_key(RUN, 0)
    frame = sealer(team, D[0]).seal(key, b"m")
    guard = Guard(sealer(team, D[1]), opener(team, D[1]))
    assert guard.open_or_complain(key, frame, c) == b"m"
    assert guard.open_or_complain(key, frame, c) is None
    assert guard.open_or_complain(key, b"m", c) is None
    assert c.by_reason == {"auth/replay": 1, "auth/unsealed": 1}
    off = Guard()
    assert off.seal(key, b"m") == b"m" and off.open_or_complain(key, b"m", c) == b"m"
    with pytest.raises(ValueError):
        Guard(sealer(team, WORLD), None)


def test_roster_round_trips_and_refuses_bad_documents(team):
    roster, _ = team
    assert Roster.from_doc(roster.to_doc()) == roster
    for bad in (
        {},
        {"run_id": RUN, "world": "zz", "defenders": []},
        {"run_id": RUN, "world": roster.world.hex()[:10], "defenders": []},
        {"run_id": "bad/run", "world": roster.world.hex(), "defenders": []},
        {"run_id": RUN, "world": roster.world.hex(), "defenders": [], "extra": 1},
    ):
        with pytest.raises(ValueError):
            Roster.from_doc(bad)
