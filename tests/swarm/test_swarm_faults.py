"""Crash faults, garbage floods, refused models and real-time mode of the swarm nodes."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from swarm_helpers import (
    dpdp,
    first_difference,
    inmemory,
    inprocess,
    scenarios,
    start_by_hand,
    swarm_run,
    unique_run_id,
)

from dpdp.agents.defender_core import DefenderSettings
from dpdp.agents.mlc_sefron import MLCSefron
from dpdp.agents.node import NodeSettings, Refused, run_defender
from dpdp.experiments import swarm
from dpdp.experiments.credentials import make_credentials
from dpdp.protocol import keys
from dpdp.protocol.channel import ChannelParams
from dpdp.protocol.codec import encode
from dpdp.protocol.messages import Bids, EpisodeStart, Hello, Leave, Observation, RoundDone, Welcome
from dpdp.protocol.transport import InMemoryHub, ZenohConfig
from dpdp.protocol.zenoh_bus import ZenohBus
from dpdp.worldsim.node import WorldSettings, run_world
from dpdp.worldsim.world_core import EpisodeConfig

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_killed_defender_is_detected_within_1s_and_the_episode_ends(tiny_models, tmp_path):
    run_id = unique_run_id("kill")
    summary = swarm_run(
        tmp_path,
        tiny_models["partial"],
        run_id,
        "--defenders",
        "3",
        "--episodes",
        "2",
        "--seed",
        "5",
        "--kill",
        "1@1.0",
        "--replan-s",
        "0",
        "--no-replan-on-sight",
    )
    (kill,) = summary["kills"]
    assert kill["defender"] == 1 and kill["tick"] == 10 and kill["time_s"] == pytest.approx(1.0)
    assert kill["detected_after_s"] is not None and 0 <= kill["detected_after_s"] < 1.0
    assert summary["defender_exit_codes"]["1"] == -signal.SIGKILL
    assert summary["defender_exit_codes"]["0"] == 0 and summary["defender_exit_codes"]["2"] == 0
    recs = json.loads((tmp_path / run_id / "results.json").read_text())
    assert all(r["ended"] for r in recs) and recs[0]["lost"] == [[10, 1]]
    assert [d[0] for d in recs[0]["decisions"]] == [0, 11]  # the survivors re-decided at the next tick
    assert recs[1]["lost"] == [[0, 1]]  # and the dead defender stays dead in the next episode
    # the lock-step kill point is the in-process runner's, so the run replays exactly, episode by episode
    ref = inprocess(
        3,
        2,
        tiny_models["partial"],
        EpisodeConfig(run_id=run_id, seed=5, kills=((1, 1.0),), replan_s=0.0, replan_on_sight=False),
    )
    for a, b in zip(ref, recs):
        assert first_difference(a["tick_digests"], b["tick_digests"]) is None
        assert b["record_digest"] == a["record_digest"] and a["lost"] == b["lost"]


def _garbage(run_id: str, target: int, rng: np.random.Generator) -> list[tuple[str, bytes]]:
    """(key, payload) pairs, each one a message defender ``target`` (or the world) must drop."""
    P = keys.prefix(run_id)
    ep = EpisodeStart(
        run_id="other-run",
        episode=0,
        seed=0,
        config_digest="",
        n_defenders=3,
        n_segments=36,
        defender_speed=1.0,
        tick_s=0.1,
        channel=ChannelParams(),
        max_cbba_rounds=5,
        timing_mode="lockstep",
        alive=(0, 1, 2),
    )
    other_obs = Observation(
        episode=0,
        tick=0,
        time_s=0.0,
        defender_id=2,
        own_angle=0.6,
        own_segment=3,
        defenders=(),
        intruders=(),
        auction_ids=(),
        alive=(0, 1, 2),
    )
    forged = Bids(
        sender=2,
        episode=0,
        tick=0,
        round=0,
        task_ids=(),
        y=(),
        z=(),
        s_agents=(0, 1, 2),
        s_times=(0.0, 0.0, 0.0),
        changed=False,
    )
    hello = Hello(defender_id=target, observation_mode="partial", model_digest="x", config_digest="", pid=1)
    out = []
    for k in range(20):
        junk = rng.bytes(int(rng.integers(0, 64)))
        out += [(f"{P}/world", junk), (f"{P}/obs/{target}", junk), (f"{P}/peer/0", junk)]
    out += [
        (f"{P}/world", encode(hello)),
        (f"{P}/world", encode(ep)),
        (f"{P}/world", encode(Leave(role="defender", sender=0, reason="x"))),
        (f"{P}/obs/{target}", encode(other_obs)),
        (f"{P}/obs/{target}", encode(forged)),
        (f"{P}/peer/0", encode(forged)),
        (f"{P}/peer/0", encode(hello)),
    ]
    return out


def _world_garbage(run_id: str, rng: np.random.Generator) -> list[tuple[str, bytes]]:
    P = keys.prefix(run_id)
    out = [(f"{P}/to_world/1", rng.bytes(16)) for _ in range(10)]
    out += [
        (f"{P}/to_world/1", encode(Welcome(defender_id=1, accepted=True, reason=""))),
        (f"{P}/to_world/1", encode(RoundDone(sender=2, episode=0, tick=0, round=0, changed=False, path=()))),
        (f"{P}/to_world/x", b"\x93\x01\x02\x03"),
    ]
    return out


def test_flooded_agents_keep_working_and_count_the_garbage(tiny_models):
    run_id = unique_run_id("flood")
    cfg = EpisodeConfig(run_id=run_id, seed=3)
    junk = _garbage(run_id, 1, np.random.default_rng(0))
    wjunk = _world_garbage(run_id, np.random.default_rng(1))

    async def flood(hub):
        want = [keys.alive_key(run_id, "world", 0)] + [keys.alive_key(run_id, "defender", i) for i in range(3)]
        while not all(k in hub.alive_keys() for k in want):  # tokens come after the subscriptions
            await asyncio.sleep(0)
        bus = hub.endpoint()
        for key, payload in junk + wjunk:
            bus.publish(key, payload)
        await bus.close()

    ref = inprocess(3, 2, tiny_models["partial"], cfg)
    recs, stats = inmemory(3, 2, tiny_models["partial"], cfg, flood=flood)
    for a, b in zip(ref, recs):
        assert first_difference(a["tick_digests"], b["tick_digests"]) is None
    # defender 1 hears the world key, its obs key and peer/0: every item of ``junk``; the
    # undecodable ones are invalid, the well-formed ones rejected by its core, each for its reason
    assert stats[1].invalid == 60 and stats[1].invalid_by_reason == {"decode": 60}
    assert stats[1].rejected_by_reason == {
        "wrong_key": 4,
        "wrong_run": 1,
        "wrong_addressee": 1,
        "sender_key_mismatch": 1,
    }
    assert stats[1].rejected == len(junk) - 60
    # defender 0 never hears obs/1, and what arrives on its own peer key is another's (its bus
    # never hands it its own): 20 junk + 2 well-formed, invalid for their key before decoding
    assert stats[0].invalid_by_reason == {"decode": 20, "key": 22}
    assert stats[0].rejected_by_reason == {"wrong_key": 2, "wrong_run": 1}
    # the world hears every to_world key (the '/x' one is a bad key, random bytes do not decode,
    # a Welcome is not a defender's and defender 2 does not speak on defender 1's key)
    assert recs[0]["garbage"] == 11 and recs[0]["rejected_by_reason"] == {"sender_key_mismatch": 1, "wrong_key": 1}


def test_zenoh_flood_during_a_swarm_run(tiny_models, tmp_path):
    """Random bytes and wrong messages from a foreign process while real processes play.

    The flooder listens first and every swarm process connects to it (``--connect``), so it
    floods from the very start (join included); gossip meshes the rest through it.
    """
    run_id = unique_run_id("zflood")
    port = swarm.free_port()
    ready, stop = threading.Event(), threading.Event()
    sent = {"n": 0}

    async def flood():
        rng = np.random.default_rng(2)
        async with ZenohBus(ZenohConfig(listen=(f"tcp/127.0.0.1:{port}",))) as bus:
            ready.set()
            while not stop.is_set():
                for key, payload in _garbage(run_id, 1, rng)[::7] + _world_garbage(run_id, rng)[::3]:
                    bus.publish(key, payload)
                    sent["n"] += 1
                await asyncio.sleep(0.01)

    th = threading.Thread(target=lambda: asyncio.run(asyncio.wait_for(flood(), 60)), daemon=True)
    th.start()
    try:
        assert ready.wait(10)
        summary = swarm_run(
            tmp_path,
            tiny_models["partial"],
            run_id,
            "--defenders",
            "3",
            "--episodes",
            "3",
            "--seed",
            "3",
            "--connect",
            f"tcp/127.0.0.1:{port}",
        )
    finally:
        stop.set()
        th.join(10)
    ref = inprocess(3, 3, tiny_models["partial"], EpisodeConfig(run_id=run_id, seed=3))
    assert summary["record_digests"] == [r["record_digest"] for r in ref]
    assert sent["n"] > 0
    assert all(code == 0 for code in summary["defender_exit_codes"].values())
    counted = {i: s["invalid"] for i, s in summary["defender_stats"].items()}
    recs = json.loads((tmp_path / run_id / "results.json").read_text())
    assert all(c > 0 for c in counted.values()) and recs[-1]["garbage"] > 0, (counted, recs[-1]["garbage"], sent)


def test_model_of_the_other_observation_mode_is_refused_at_start(tiny_models, tmp_path):
    from dpdp.experiments.artifacts import load_model_for
    from dpdp.protocol.errors import ConfigError

    with pytest.raises(ConfigError, match="observation_mode' is 'full', expected 'partial'"):
        load_model_for("partial", tiny_models["full"])
    proc = subprocess.run(
        [
            sys.executable,
            *dpdp(
                "defender",
                "--id",
                "0",
                "--model",
                tiny_models["full"],
                "--observation",
                "partial",
                "--run-id",
                "refuse",
            ),
        ],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dpdp defender: error:") and "'full'" in lines[0]
    # the launcher refuses it before starting any process
    proc = subprocess.run(
        [sys.executable, *dpdp("swarm", "--model", tiny_models["full"], "--out", str(tmp_path), "--run-id", "refuse2")],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
    )
    assert proc.returncode == 2 and "'full'" in proc.stderr and not (tmp_path / "refuse2").exists()


def test_world_refuses_a_defender_of_the_other_mode(tiny_models):
    run_id = unique_run_id("mode")
    full = MLCSefron.load(tiny_models["full"])

    async def main():
        hub = InMemoryHub()
        d = asyncio.create_task(
            run_defender(hub.endpoint(), run_id, 0, full, DefenderSettings(zones=36), NodeSettings(hello_period_s=0.05))
        )
        w = asyncio.create_task(
            run_world(
                hub.endpoint(),
                run_id,
                scenarios(1, 1, 0),
                EpisodeConfig(run_id=run_id),
                1,
                WorldSettings(join_timeout_s=0.5),
            )
        )
        with pytest.raises(Refused, match="observation mode 'full', the world runs 'partial'"):
            await d
        from dpdp.worldsim.node import JoinTimeout

        with pytest.raises(JoinTimeout, match=r"defenders \[0\] did not join"):
            await w

    asyncio.run(asyncio.wait_for(main(), 20))


def test_a_defender_without_a_world_gives_up_after_its_join_timeout_saying_hello_meanwhile(tiny_models):
    """No world: Hello every ``hello_period_s``, then ``JoinTimeout`` at ``join_timeout_s``
    (the defender's watchdog: its inbox serves a handler, nothing waits on it)."""
    from dpdp.agents.node import JoinTimeout

    run_id = unique_run_id("nojoin")
    model = MLCSefron.load(tiny_models["partial"])

    async def main():
        hub = InMemoryHub()
        ear = await hub.endpoint().subscribe(keys.to_world_wildcard(run_id))
        t = time.monotonic()
        with pytest.raises(JoinTimeout, match=r"defender 3: no Welcome within 0.3 s"):
            await run_defender(
                hub.endpoint(),
                run_id,
                3,
                model,
                DefenderSettings(),
                NodeSettings(hello_period_s=0.05, join_timeout_s=0.3),
            )
        return time.monotonic() - t, ear.queue.qsize()

    waited, heard = asyncio.run(asyncio.wait_for(main(), 20))
    assert 0.3 <= waited < 1.5
    assert heard >= 4  # Hellos (and the Leave at the end)


def test_realtime_mode_paces_ticks_and_delays_peer_messages(tiny_models):
    run_id = unique_run_id("rt")
    ch = ChannelParams(latency_kind="fixed", latency_ms=20.0)
    cfg = EpisodeConfig(run_id=run_id, seed=4, timing_mode="realtime", channel=ch)
    scale = 40.0
    t0 = time.monotonic()
    recs, stats = inmemory(3, 1, tiny_models["partial"], cfg, settings=WorldSettings(time_scale=scale))
    wall = time.monotonic() - t0
    (rec,) = recs
    n_ticks = len(rec["tick_digests"])
    assert rec["ended"]
    # every intruder is captured once or missed once, and the success is the captured share
    captured = [j for _, j, _ in rec["captures"]]
    missed = [j for _, j in rec["misses"]]
    assert len(set(captured)) == len(captured) == rec["captured"] and set(captured).isdisjoint(missed)
    assert len(captured) + len(missed) == rec["total"] > 0
    assert rec["success"] == pytest.approx(100.0 * rec["captured"] / rec["total"], abs=1e-9)
    assert wall >= n_ticks * 0.1 / scale * 0.95  # paced: tick_s / time_scale per tick at least
    # every peer message was delivered 20 ms late: each defender delayed some (not always an
    # even number: a neighbour's bids of a round the world's next tick cut short may not come)
    assert all(s.delayed > 0 for s in stats)


def test_defenders_exit_cleanly_when_the_world_dies(tiny_models, tmp_path):
    run_id = unique_run_id("wdie")
    port = swarm.free_port()
    ep = f"tcp/127.0.0.1:{port}"
    status = tmp_path / "status.jsonl"
    procs = []
    try:
        creds = tmp_path / "credentials"
        make_credentials(creds, run_id, 2)
        procs.append(
            swarm.start_process(
                "world",
                dpdp(
                    "world",
                    "--run-id",
                    run_id,
                    "--defenders",
                    "2",
                    "--timing",
                    "realtime",
                    "--listen",
                    ep,
                    "--status",
                    str(status),
                    "--credentials",
                    str(creds),
                ),
                tmp_path,
            )
        )
        for i in range(2):
            procs.append(
                swarm.start_process(
                    f"d{i}",
                    dpdp(
                        "defender",
                        "--id",
                        str(i),
                        "--model",
                        tiny_models["partial"],
                        "--run-id",
                        run_id,
                        "--defenders",
                        "2",
                        "--timing",
                        "realtime",
                        "--connect",
                        ep,
                        "--credentials",
                        str(creds),
                        "--rejoin-grace",
                        "1",
                        "--stats",
                        str(tmp_path / f"d{i}.json"),
                    ),
                    tmp_path,
                )
            )
        deadline = time.monotonic() + 30
        while "episode_start" not in (status.read_text() if status.exists() else ""):
            assert time.monotonic() < deadline, "the episode did not start"
            time.sleep(0.02)
        os.kill(procs[0].pid, signal.SIGKILL)
        t_kill = time.monotonic()
        for p in procs[1:]:
            assert p.popen.wait(timeout=10) == 0
        assert 1.0 < time.monotonic() - t_kill < 4.0  # they waited the grace period (1 s) for the world
        for i in range(2):
            assert json.loads((tmp_path / f"d{i}.json").read_text())["exit_reason"] == "world token gone for 1 s"
    finally:
        swarm.stop_processes(procs)


def test_a_silent_defender_aborts_the_episode_with_a_clear_timeout():
    from dpdp.worldsim.node import EpisodeTimeout

    run_id = unique_run_id("silent")

    async def main():
        hub = InMemoryHub()
        mute = hub.endpoint()
        watch = await mute.subscribe(keys.world_key(run_id))
        await mute.declare_liveliness(keys.alive_key(run_id, "defender", 0))
        world = asyncio.create_task(
            run_world(
                hub.endpoint(),
                run_id,
                scenarios(1, 1, 0),
                EpisodeConfig(run_id=run_id),
                1,
                WorldSettings(progress_timeout_s=0.3),
            )
        )
        await asyncio.sleep(0)
        mute.publish(
            keys.to_world_key(run_id, 0),
            encode(Hello(defender_id=0, observation_mode="partial", model_digest="", config_digest="", pid=1)),
        )
        t0 = time.monotonic()
        with pytest.raises(
            EpisodeTimeout,
            match=r"episode 0: no progress for 0.3 s at tick 0 \(phase auction\); "
            r"waiting for round_done of a quiet round from \[0\] \(none reported yet\)",
        ):
            await world
        assert 0.25 < time.monotonic() - t0 < 2.0
        from dpdp.protocol.codec import decode

        kinds = []
        while not watch.queue.empty():
            kinds.append(type(decode(watch.get_nowait()[1])).__name__)
        assert kinds[0] == "Welcome" and kinds[-1] == "Leave"  # the world said goodbye on its way out

    asyncio.run(asyncio.wait_for(main(), 20))


def test_frozen_defender_is_declared_lost_after_about_the_lease_and_the_run_ends(tiny_models, tmp_path):
    """SIGSTOP one defender (its sockets stay open, so only the 1000 ms link lease can tell):
    the world declares it lost within 1.5 s, the survivors finish every episode, exit 0."""
    run_id = unique_run_id("frozen")
    status, out = tmp_path / "status.jsonl", tmp_path / "out"
    procs = start_by_hand(
        tmp_path,
        run_id,
        3,
        f"episodes = 3\nseed = 2\n[world]\nn_defenders = 3\n"
        f'[team]\nmodel = "{tiny_models["partial"]}"\n'
        "[clock]\nprogress_timeout_s = 15.0\njoin_timeout_s = 20.0\n[zenoh]\nlease_ms = 1000\n",
        status,
        out,
    )
    try:
        victim = procs[2]  # defender 1
        os.kill(victim.pid, signal.SIGSTOP)
        t_stop = time.monotonic()
        assert procs[0].popen.wait(timeout=25) == 0, swarm._tail(procs[0].log_path)
        for p in (procs[1], procs[3]):
            assert p.popen.wait(timeout=10) == 0, swarm._tail(p.log_path)
        recs = json.loads((out / "results.json").read_text())
        assert len(recs) == 3 and all(r["ended"] for r in recs)
        (lost_at,) = [r["lost_at_mono"]["1"] for r in recs if "1" in r["lost_at_mono"]]  # in the episode it died
        detected = lost_at - t_stop
        assert 0.3 < detected < 1.5, detected  # frozen: about the lease (a killed process: a few ms)
        assert any(d == 1 for r in recs for _t, d in r["lost"])
        assert [d for _t, d in recs[-1]["lost"]] == [1]
    finally:
        for p in procs:
            if p.popen.poll() is None:
                try:
                    os.kill(p.pid, signal.SIGCONT)
                    os.kill(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
        swarm.stop_processes(procs)


def test_world_refuses_a_defender_started_from_another_run_config(tiny_models):
    """Same run id, different config (here another seed): the world says so and waits on."""
    run_id = unique_run_id("digest")
    model = MLCSefron.load(tiny_models["partial"])

    async def main():
        hub = InMemoryHub()
        d = asyncio.create_task(
            run_defender(
                hub.endpoint(),
                run_id,
                0,
                model,
                DefenderSettings(),
                NodeSettings(hello_period_s=0.05, config_digest="other"),
            )
        )
        w = asyncio.create_task(
            run_world(
                hub.endpoint(),
                run_id,
                scenarios(1, 1, 0),
                EpisodeConfig(run_id=run_id, config_digest="mine"),
                1,
                WorldSettings(join_timeout_s=0.5),
            )
        )
        with pytest.raises(Refused, match="run config digest 'other', the world's is 'mine'"):
            await d
        from dpdp.worldsim.node import JoinTimeout

        with pytest.raises(JoinTimeout):
            await w

    asyncio.run(asyncio.wait_for(main(), 20))


def test_processes_started_by_hand_must_name_their_run(tmp_path):
    for command in (["world"], ["defender", "--id", "0"]):
        proc = subprocess.run([sys.executable, *dpdp(*command)], capture_output=True, text=True, timeout=60, cwd=REPO)
        assert proc.returncode == 2 and proc.stderr.strip().splitlines() == [
            f"dpdp {command[0]}: error: --run-id or --config is needed: every process of a run must name the same run"
        ]
