"""An outsider publishes well-formed forgeries into a live lock-step run (issue 9, part 1):
a shared observation naming segment 37 of 36, a world Leave in the middle of an episode,
EpisodeStarts of the current and of a far episode, a replayed observation, RoundDones
on another defender's key and of a far tick. Every one is rejected and counted by reason
where it lands, and the run's records equal the clean in-process run's.

The in-memory variant runs nodes as tasks of this process; the Zenoh variant runs the
swarm launcher's processes and a plain zenoh session of this process as the outsider.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import threading

from swarm_helpers import first_difference, inmemory, inprocess, swarm_beside, unique_run_id

from dpdp.protocol import keys
from dpdp.protocol.codec import decode, encode
from dpdp.protocol.messages import EpisodeStart, Leave, RoundDone, SharedObservation
from dpdp.protocol.transport import ZenohConfig
from dpdp.worldsim.world_core import EpisodeConfig


def forgeries(run_id: str, start_payload: bytes, obs_payload: bytes) -> list[tuple[str, bytes]]:
    """(key, payload) of each forgery, built from the run's first EpisodeStart and defender
    0's first Observation (an outsider can read the run's keys)."""
    obs, start = decode(obs_payload), decode(start_payload)
    P = keys.prefix(run_id)
    seg37 = SharedObservation(sender=1, episode=0, tick=obs.tick, angle=0.0, intruders=((obs.auction_ids[0], 37, 1.0),))
    return [
        (f"{P}/peer/1", encode(seg37)),  # defenders 0 and 2: segment_out_of_range; 1: invalid key
        (f"{P}/world", encode(Leave(role="world", sender=0, reason="forged"))),  # all: out_of_turn
        (f"{P}/world", start_payload),  # all: duplicate (episode 0 is under way)
        (f"{P}/world", encode(dataclasses.replace(start, episode=7))),  # all: future_episode
        (f"{P}/world", encode(dataclasses.replace(start, seed=start.seed + 1))),  # all: duplicate
        (f"{P}/obs/0", obs_payload),  # defender 0: duplicate (or stale_tick once it has moved on)
        (f"{P}/to_world/2", encode(RoundDone(sender=1, episode=0, tick=obs.tick, round=0, changed=True, path=()))),
        (
            f"{P}/to_world/1",
            encode(RoundDone(sender=1, episode=0, tick=obs.tick + 1000, round=0, changed=True, path=())),
        ),
    ]


async def first_start(sub) -> bytes:
    while True:
        _, payload = await sub.get()
        if isinstance(decode(payload), EpisodeStart):
            return payload


def check_defender(i: int, by_reason: dict, live: bool = False) -> None:
    """Every defender: the Leave out of turn, episode 7 in the future, the two copies of the
    current EpisodeStart duplicates; defender 0 also the replayed Observation (a duplicate,
    or a stale tick if it has moved on); 0 and 2 the segment 37 (over Zenoh it may land after
    they moved on: then a stale tick)."""
    got = dict(by_reason)
    assert got.pop("out_of_turn") == 1 and got.pop("future_episode") == 1, (i, by_reason)
    if live:
        assert set(got) <= {"duplicate", "stale_tick", "segment_out_of_range"}, (i, by_reason)
        assert sum(got.values()) == 2 + (i == 0) + (i != 1), (i, by_reason)
        return
    want = {"duplicate": 2 + (i == 0)}
    if i != 1:
        want["segment_out_of_range"] = 1
    got["duplicate"] = got.get("duplicate", 0) + got.pop("stale_tick", 0)
    assert got == want, (i, by_reason)


def test_forgeries_over_the_in_memory_bus_are_rejected_and_change_nothing(tiny_models):
    run_id = unique_run_id("forge")
    cfg = EpisodeConfig(run_id=run_id, seed=3)

    async def attack(hub):
        bus = hub.endpoint()
        world = await bus.subscribe(keys.world_key(run_id))
        sub = await bus.subscribe(keys.obs_key(run_id, 0))
        _, payload = await sub.get()  # defender 0's first Observation: episode 0 is under way
        start = await first_start(world)
        for key, data in forgeries(run_id, start, payload):
            bus.publish(key, data)
        await bus.close()

    ref = inprocess(3, 2, tiny_models["partial"], cfg)
    recs, stats = inmemory(3, 2, tiny_models["partial"], cfg, flood=attack)
    for a, b in zip(ref, recs):
        assert first_difference(a["tick_digests"], b["tick_digests"]) is None
        assert a["record_digest"] == b["record_digest"]
    for i, s in enumerate(stats):
        assert s.exit_reason.startswith("world left") and s.episodes == 2
        # defender 1 never hears itself: a message on its own peer key is another's, garbage
        assert s.invalid_by_reason == ({"key": 1} if i == 1 else {}), (i, s.invalid_by_reason)
        check_defender(i, s.rejected_by_reason)
    assert recs[0]["rejected_by_reason"] == {"future_tick": 1, "sender_key_mismatch": 1}
    assert recs[1]["rejected"] == 0


def test_forgeries_from_an_outside_zenoh_session_in_a_live_swarm(tiny_models, tmp_path):
    """The outsider listens first and the swarm connects to it (as in the flood test), sees
    defender 0's first Observation and publishes the forgeries once. The run is not
    authenticated (``--no-authenticate``): these are the receivers' own checks, which hold
    without authentication (in an authenticated run the seals drop every forgery first,
    tests/swarm/test_swarm_auth.py)."""
    from dpdp.protocol.zenoh_bus import ZenohBus

    run_id = unique_run_id("zforge")
    done = threading.Event()

    async def outsider(endpoint, ready):
        async with ZenohBus(ZenohConfig(listen=(endpoint,))) as bus:
            world = await bus.subscribe(keys.world_key(run_id))
            sub = await bus.subscribe(keys.obs_key(run_id, 0))
            ready.set()
            _, payload = await sub.get()
            start = await first_start(world)
            await asyncio.sleep(0.05)  # let every defender have its observation
            for key, data in forgeries(run_id, start, payload):
                bus.publish(key, data)
            done.set()
            await asyncio.sleep(1.0)  # keep the session (it routes the swarm's gossip) a moment

    summary = swarm_beside(tmp_path, tiny_models["partial"], run_id, outsider)
    assert done.is_set()
    ref = inprocess(3, 2, tiny_models["partial"], EpisodeConfig(run_id=run_id, seed=3))
    assert summary["record_digests"] == [r["record_digest"] for r in ref]
    assert all(code == 0 for code in summary["defender_exit_codes"].values())
    for i, s in summary["defender_stats"].items():
        assert s["exit_reason"].startswith("world left") and s["episodes"] == 2
        assert s["invalid_by_reason"] == ({"key": 1} if i == "1" else {}), (i, s["invalid_by_reason"])
        check_defender(int(i), s["rejected_by_reason"], live=True)
    recs = json.loads((tmp_path / run_id / "results.json").read_text())
    assert sum(r["rejected_by_reason"].get("sender_key_mismatch", 0) for r in recs) == 1
    assert sum(r["rejected_by_reason"].get("future_tick", 0) for r in recs) == 1
