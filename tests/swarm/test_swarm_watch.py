"""A watcher of a live run: a plain Zenoh session that subscribes to everything of the run
hears every capture on the run's captures key (protocol version 5), exactly the captures
the world recorded, while no defender hears one (they do not subscribe to that key)."""

from __future__ import annotations

import json

from swarm_helpers import swarm_beside, unique_run_id

from dpdp.protocol import keys
from dpdp.protocol.codec import decode
from dpdp.protocol.messages import Capture, EpisodeEnd
from dpdp.protocol.transport import ZenohConfig


def test_a_watcher_hears_every_capture_on_the_captures_key_and_no_defender_does(tiny_models, tmp_path):
    from dpdp.protocol.zenoh_bus import ZenohBus

    run_id = unique_run_id("watch")
    heard = []

    async def watcher(endpoint, ready):
        async with ZenohBus(ZenohConfig(listen=(endpoint,))) as bus:
            sub = await bus.subscribe(keys.run_wildcard(run_id))
            ready.set()
            while True:
                key, payload = await sub.get()
                msg = decode(payload)
                heard.append((key, msg))
                if isinstance(msg, EpisodeEnd) and msg.episode == 1:
                    return

    summary = swarm_beside(tmp_path, tiny_models["partial"], run_id, watcher)
    assert all(code == 0 for code in summary["defender_exit_codes"].values())
    captures = [(k, m) for k, m in heard if isinstance(m, Capture)]
    assert {k for k, _ in captures} == {keys.captures_key(run_id)}
    recs = json.loads((tmp_path / run_id / "results.json").read_text())
    want = sorted((r["episode"], j, i, t) for r in recs for t, j, i in r["captures"])
    assert len(want) > 0
    assert sorted((m.episode, m.intruder_id, m.defender_id, m.time_s) for _, m in captures) == want
    for s in summary["defender_stats"].values():  # nothing arrived that a defender had to refuse
        assert s["invalid"] == 0 and "wrong_key" not in s["rejected_by_reason"], s
