"""Sealed frames (protocol.auth): every rejection reason, hand-built, and the replay window."""

from __future__ import annotations

import logging
import struct

import pytest

from protocol import keys
from protocol.auth import (MAGIC, REPLAY_WINDOW, AuthRejected, Member, Opener, Roster, Sealer, new_private_key,
                           public_bytes)
from protocol.codec import decode, encode
from protocol.edge import Complaints, Guard
from tests.protocol.protocol_samples import SAMPLES

RUN = "auth-test"
WORLD = Member("world", 0)


@pytest.fixture(scope="module")
def team():
    """(roster, {member: private key}) of a world and 3 defenders."""
    private = {WORLD: new_private_key(), **{Member("defender", i): new_private_key() for i in range(3)}}
    roster = Roster(RUN, public_bytes(private[WORLD]), tuple(public_bytes(private[Member("defender", i)])
                                                              for i in range(3)))
    return roster, private


def sealer(team, member, start=1000):
    return Sealer(member, team[1][member], start)


def reason(opener: Opener, key: str, frame: bytes) -> str:
    with pytest.raises(AuthRejected) as err:
        opener.unseal(key, frame)
    return err.value.reason


def test_every_member_seals_on_its_own_keys_and_the_payload_comes_back(team):
    roster, _ = team
    opener = Opener(roster)
    for msg in SAMPLES.values():
        payload = encode(msg)
        for member, key in [(WORLD, keys.world_key(RUN)), (WORLD, keys.obs_key(RUN, 2)),
                            (Member("defender", 1), keys.peer_key(RUN, 1)),
                            (Member("defender", 2), keys.to_world_key(RUN, 2))]:
            frame = sealer(team, member).seal(key, payload)
            assert len(frame) == 4 + 1 + 4 + 8 + 64 + len(payload)
            assert frame[:4] == MAGIC
            assert decode(opener.unseal(key, frame)) == msg
            opener = Opener(roster)  # the same start number again: a fresh receiver


def test_each_rejection_reason(team):
    roster, private = team
    opener = Opener(roster)
    peer0 = keys.peer_key(RUN, 0)
    payload = encode(next(iter(SAMPLES.values())))
    good = sealer(team, Member("defender", 0)).seal(peer0, payload)
    # not a frame: the bare message, or a truncated frame
    assert reason(opener, peer0, payload) == "unsigned"
    assert reason(opener, peer0, good[:70]) == "unsigned"
    # a signer outside the roster: an outsider's own key under a made-up id, a role byte that is no role
    outsider = Sealer(Member("defender", 7), new_private_key(), 5).seal(keys.peer_key(RUN, 7), payload)
    assert reason(opener, keys.peer_key(RUN, 7), outsider) == "unknown_signer"
    assert reason(opener, peer0, good[:4] + b"\x02" + good[5:]) == "unknown_signer"
    # one member speaking for another: defender 1 on defender 0's key, a defender on the world's keys
    assert reason(opener, peer0, sealer(team, Member("defender", 1)).seal(peer0, payload)) == "wrong_signer"
    for key in (keys.world_key(RUN), keys.obs_key(RUN, 0)):
        assert reason(opener, key, sealer(team, Member("defender", 0)).seal(key, payload)) == "wrong_signer"
    assert reason(opener, peer0, sealer(team, WORLD).seal(peer0, payload)) == "wrong_signer"
    # an outsider claiming to be defender 0 (its own key), a flipped payload byte, a frame moved to another key
    forged = Sealer(Member("defender", 0), new_private_key(), 10**12).seal(peer0, payload)
    assert reason(opener, peer0, forged) == "bad_signature"
    assert reason(opener, peer0, good[:-1] + bytes([good[-1] ^ 1])) == "bad_signature"
    other_run = keys.peer_key("another-run", 0)
    of_other_run = sealer(team, Member("defender", 0)).seal(other_run, payload)
    assert reason(opener, peer0, of_other_run) == "bad_signature"
    assert reason(opener, other_run, of_other_run) == "wrong_signer"  # nobody of this run owns that key
    tw = keys.to_world_key(RUN, 0)
    assert reason(opener, tw, good) == "bad_signature"  # sealed for peer/0, replayed on to_world/0
    # replay: the good frame twice
    assert opener.unseal(peer0, good) == payload
    assert reason(opener, peer0, good) == "replay"
    assert private  # the fixture's keys were used above


def test_replay_window_accepts_reordering_refuses_old_and_seen_numbers(team):
    roster, _ = team
    key = keys.peer_key(RUN, 2)
    me = Member("defender", 2)
    frames = {n: Sealer(me, team[1][me], n - 1).seal(key, b"x%d" % n) for n in
              (10, 11, 12, 9, 10 + REPLAY_WINDOW, 10 + REPLAY_WINDOW + 1)}
    opener = Opener(roster)
    assert opener.unseal(key, frames[12]) == b"x12"
    assert opener.unseal(key, frames[10]) == b"x10"  # late but within the window, never seen: accepted
    assert opener.unseal(key, frames[11]) == b"x11"
    assert reason(opener, key, frames[10]) == "replay"
    assert opener.unseal(key, frames[10 + REPLAY_WINDOW + 1]) == b"x%d" % (10 + REPLAY_WINDOW + 1)
    assert reason(opener, key, frames[9]) == "replay"  # below the window: refused though never seen
    assert opener.unseal(key, frames[10 + REPLAY_WINDOW]) == b"x%d" % (10 + REPLAY_WINDOW)


def test_a_restarted_process_continues_above_its_old_numbers(team):
    """The edge starts numbering at the wall clock in ns: a restart's numbers are above the old ones."""
    roster, private = team
    key = keys.to_world_key(RUN, 1)
    me = Member("defender", 1)
    opener = Opener(roster)
    first = Sealer(me, private[me], 1_700_000_000_000_000_000)
    for _ in range(5):
        opener.unseal(key, first.seal(key, b"a"))
    restarted = Sealer(me, private[me], 1_700_000_000_500_000_000)
    assert opener.unseal(key, restarted.seal(key, b"b")) == b"b"


def test_sequence_number_is_in_the_signed_bytes(team):
    roster, _ = team
    key = keys.peer_key(RUN, 0)
    frame = sealer(team, Member("defender", 0)).seal(key, b"payload")
    magic, role, ident, seq = struct.unpack_from(">4sBIQ", frame)
    bumped = frame[:9] + struct.pack(">Q", seq + 1) + frame[17:]
    assert reason(Opener(roster), key, bumped) == "bad_signature"


def test_guard_counts_rejections_by_reason_and_passes_through_when_off(team):
    roster, _ = team
    c = Complaints(logging.getLogger("test"))
    guard = Guard(sealer(team, Member("defender", 0)), Opener(roster))
    key = keys.peer_key(RUN, 0)
    frame = guard.seal(key, b"m")
    assert guard.open_or_complain(key, frame, c) == b"m"
    assert guard.open_or_complain(key, frame, c) is None
    assert guard.open_or_complain(key, b"m", c) is None
    assert c.by_reason == {"auth/replay": 1, "auth/unsigned": 1}
    off = Guard()
    assert off.seal(key, b"m") == b"m" and off.open_or_complain(key, b"m", c) == b"m"
    with pytest.raises(ValueError):
        Guard(sealer(team, WORLD), None)


def test_roster_round_trips_and_refuses_bad_documents(team):
    roster, _ = team
    assert Roster.from_doc(roster.to_doc()) == roster
    for bad in ({}, {"run_id": RUN, "world": "zz", "defenders": []},
                {"run_id": RUN, "world": roster.world.hex()[:10], "defenders": []},
                {"run_id": "bad/run", "world": roster.world.hex(), "defenders": []},
                {"run_id": RUN, "world": roster.world.hex(), "defenders": [], "extra": 1}):
        with pytest.raises(ValueError):
            Roster.from_doc(bad)
