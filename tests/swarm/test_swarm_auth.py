"""An authenticated swarm under attack from a process on its Zenoh network.

The attacker listens first and every swarm process connects to it (so it is in the mesh
from the very start). Throughout the run it

- replays every frame it hears, on the key it heard it on (``replay``),
- moves every frame it hears to the world key, peer/0 and to_world/0 (``wrong_sender`` /
  ``forged``: a frame is bound to its key and its sender),
- publishes well-formed but unsealed messages of every kind on every key (``unsealed``),
- seals messages with defender 2's real keys (it read the run's credentials, as a member
  gone rogue would) on the world's keys and on defender 0's keys (``wrong_sender``:
  one member speaking for another),
- seals messages as "defender 0" and as "the world" with keys of its own (``forged``) and
  as a defender id outside the roster (``unknown_sender``).

The run must replay the clean in-process run digest for digest, every process must exit 0,
and the receivers must have counted each kind of rejection.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import os
import threading
import time

from swarm_helpers import inprocess, swarm_run, unique_run_id

from dpdp.experiments import swarm
from dpdp.protocol import keys
from dpdp.protocol.auth import Keyring, Member, Roster, Sealer, private_from_bytes
from dpdp.protocol.codec import decode, encode
from dpdp.protocol.transport import ZenohConfig
from dpdp.protocol.zenoh_bus import ZenohBus
from dpdp.worldsim.world_core import EpisodeConfig
from tests.protocol.protocol_samples import SAMPLES

N, E, SEED = 3, 2, 4


def _forgeries(run_id: str) -> list[tuple[str, bytes]]:
    """Every sample message, with this run's id where it names one, on every key: unsealed."""
    P = keys.prefix(run_id)
    out = []
    for msg in SAMPLES.values():
        if hasattr(msg, "run_id"):
            msg = dataclasses.replace(msg, run_id=run_id)
        for key in (f"{P}/world", f"{P}/obs/0", f"{P}/obs/1", f"{P}/peer/0", f"{P}/peer/1", f"{P}/to_world/0"):
            out.append((key, encode(msg)))
    return out


def test_forged_cross_speaking_and_replayed_messages_are_rejected_and_the_run_is_unchanged(tiny_models, tmp_path):
    run_id = unique_run_id("auth")
    port = swarm.free_port()
    ready, stop = threading.Event(), threading.Event()
    sent: dict[str, int] = {"replay": 0, "moved": 0, "unsealed": 0, "rogue": 0, "outsider": 0}
    creds = tmp_path / run_id / "credentials"
    P = keys.prefix(run_id)

    async def attack():
        def made_up(member: Member) -> Sealer:  # a member's name, keys of our own
            return Sealer(Keyring(member, roster, tuple(os.urandom(32) for _ in range(N + 1))), 1)

        roster = rogue = None
        async with ZenohBus(ZenohConfig(listen=(f"tcp/127.0.0.1:{port}",))) as bus:
            heard = await bus.subscribe(keys.run_wildcard(run_id))
            ready.set()
            forgeries = _forgeries(run_id)
            loop = 0
            done: set[bytes] = set()  # every frame we published or replayed

            async def pub(key: str, frame: bytes) -> None:
                done.add(frame)
                bus.publish(key, frame)

            while not stop.is_set():
                loop += 1
                while True:
                    try:
                        key, frame = heard.get_nowait()
                    except asyncio.QueueEmpty:
                        break
                    if frame in done:
                        continue  # our own publications come back to our subscriber: replay each frame once
                    await pub(key, frame)
                    sent["replay"] += 1
                    ch = key.split("/")[3]
                    sent[f"heard {ch}"] = sent.get(f"heard {ch}", 0) + 1
                    for other in (f"{P}/world", f"{P}/peer/0", f"{P}/to_world/0"):
                        if other != key:
                            await pub(other, frame)
                            sent["moved"] += 1
                await asyncio.sleep(0.002)
                if loop % 10:
                    continue  # replay promptly; forge now and then
                for key, payload in forgeries[::5]:
                    await pub(key, payload)
                    sent["unsealed"] += 1
                if rogue is None and (creds / "roster.json").exists():  # written last, atomically
                    roster = Roster.from_doc(json.loads((creds / "roster.json").read_text()))
                    d2 = private_from_bytes(bytes.fromhex((creds / "defender_2.key").read_text()))
                    rogue = Sealer(Keyring.derive(Member("defender", 2), d2, roster), time.time_ns())
                    impostor, fake_world = made_up(Member("defender", 0)), made_up(Member("world", 0))
                    stranger = made_up(Member("defender", 9))  # not in the roster of 3
                if rogue is None:
                    continue
                for key, payload in forgeries[::7]:
                    await pub(key, rogue.seal(key, payload))
                    sent["rogue"] += 1
                for key, payload in forgeries[3::11]:
                    await pub(f"{P}/peer/0", impostor.seal(f"{P}/peer/0", payload))
                    await pub(f"{P}/to_world/0", impostor.seal(f"{P}/to_world/0", payload))
                    await pub(f"{P}/peer/9", stranger.seal(f"{P}/peer/9", payload))
                    await pub(f"{P}/world", fake_world.seal(f"{P}/world", payload))
                    sent["outsider"] += 4

    th = threading.Thread(target=lambda: asyncio.run(asyncio.wait_for(attack(), 90)), daemon=True)
    th.start()
    try:
        assert ready.wait(10)
        summary = swarm_run(
            tmp_path,
            tiny_models["partial"],
            run_id,
            "--defenders",
            str(N),
            "--episodes",
            str(E),
            "--seed",
            str(SEED),
            "--connect",
            f"tcp/127.0.0.1:{port}",
        )
    finally:
        stop.set()
        th.join(10)
    ref = inprocess(N, E, tiny_models["partial"], EpisodeConfig(run_id=run_id, seed=SEED))
    assert summary["record_digests"] == [r["record_digest"] for r in ref]
    assert all(code == 0 for code in summary["defender_exit_codes"].values())
    assert all(v > 0 for v in sent.values()), sent
    recs = json.loads((tmp_path / run_id / "results.json").read_text())
    world = {}
    for r in recs:
        for reason, n in r["garbage_by_reason"].items():
            world[reason] = world.get(reason, 0) + n
    for reason in ("auth/replay", "auth/unsealed", "auth/wrong_sender", "auth/forged"):
        assert world.get(reason, 0) > 0, (world, sent)
    for i, s in summary["defender_stats"].items():
        got = s["invalid_by_reason"]
        for reason in ("auth/replay", "auth/unsealed", "auth/wrong_sender", "auth/forged", "auth/unknown_sender"):
            assert got.get(reason, 0) > 0, (i, got)
        assert not any(k.startswith(("decode", "core")) for k in got), (i, got)  # nothing unsealed got through
    # the unsealed forgeries were well-formed messages of every kind: only their seal was missing
    assert {type(decode(p)).KIND for _, p in _forgeries(run_id)} == set(SAMPLES)
