"""Partitions heal: a lost defender that comes back is readmitted at the world's next decision.

- ``WorldCore`` alone: lose a defender, bring it back, check what it is sent, when it
  takes part again and what the record says.
- In-memory bus: a defender "crashes" (its endpoint closes, its token goes) and a new
  process of the same id starts; the world readmits it, the team is whole at the end, and
  every episode that started with the whole team after the readmission equals the clean
  in-process run, digest for digest.
- Zenoh processes: a defender frozen (SIGSTOP) for longer than the lease is declared lost;
  when it runs again its session reconnects, it says Hello again and is readmitted.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import time

from swarm_helpers import inprocess, scenarios, start_by_hand, unique_run_id

from dpdp.agents.defender_core import DefenderSettings
from dpdp.agents.mlc_sefron import MLCSefron
from dpdp.agents.node import NodeSettings, run_defender
from dpdp.experiments import swarm
from dpdp.experiments.episode_record import team_report
from dpdp.protocol.messages import EpisodeStart, Observation
from dpdp.protocol.transport import InMemoryHub
from dpdp.worldsim.node import WorldSettings, run_world
from dpdp.worldsim.world_core import EpisodeConfig, ToDefender, WorldCore, WorldPhase


def _play_until(core: WorldCore, tick: int) -> None:
    """Drive ``core`` with defenders that never bid (empty plans) until ``tick``."""
    from dpdp.protocol.messages import RoundDone

    while core.tick < tick and not core.ended:
        if core.phase is WorldPhase.AUCTION:
            for i in core.alive:
                core.handle(
                    RoundDone(
                        sender=i,
                        episode=core.config.episode,
                        tick=core.decision.tick,
                        round=core.round,
                        changed=False,
                        path=(),
                    )
                )
            continue
        core.step()


def test_world_core_readmits_a_returning_defender_at_its_next_decision():
    sc = scenarios(3, 1, 5)[0]
    core = WorldCore(sc, EpisodeConfig(run_id="rj", seed=5, replan_s=0.0, replan_on_sight=False))
    core.start()
    _play_until(core, 3)
    assert core.phase is WorldPhase.FLYING and core.alive == [0, 1, 2]
    core.defender_lost(1)
    assert core.alive == [0, 2] and core.record.lost == [(3, 1)]
    _play_until(core, 5)  # the loss re-decided at tick 4 among 0 and 2
    assert [d.alive for d in core.record.decision_log] == [(0, 1, 2), (0, 2)]
    out = core.defender_rejoined(1)
    (o,) = out
    assert isinstance(o, ToDefender) and o.defender == 1 and isinstance(o.msg, EpisodeStart)
    assert o.msg.episode == 0 and o.msg.alive == (0, 1, 2) and o.msg.run_id == "rj"
    assert core.alive == [0, 2]  # not before the next decision
    assert core.defender_rejoined(1) == [] and core.defender_rejoined(0) == [] and core.defender_rejoined(7) == []
    outs = core.step()  # tick 5 -> 6: the pending re-decision opens with defender 1 in it
    obs_to = sorted(x.defender for x in outs if isinstance(x, ToDefender) and isinstance(x.msg, Observation))
    assert obs_to == [0, 1, 2] and core.alive == [0, 1, 2]
    assert core.record.rejoined == [(5, 1)] and core.record.decision_log[-1].alive == (0, 1, 2)
    _play_until(core, 10**6)
    assert core.ended and core.record.alive_at_end == (0, 1, 2)
    doc = core.record.to_doc()
    assert doc["rejoined"] == [[5, 1]] and doc["alive_at_end"] == [0, 1, 2]
    team = team_report([{"episode": 0, "tick_s": 0.1, **doc}], 3)
    assert team["start"] == 3 and team["end"] == 3
    assert team["losses"] == [{"episode": 0, "tick": 3, "time_s": 0.3, "defender": 1}]
    assert team["rejoins"] == [{"episode": 0, "tick": 5, "time_s": 0.5, "defender": 1}]


def test_lost_again_before_taking_part_counts_as_lost():
    core = WorldCore(scenarios(3, 1, 5)[0], EpisodeConfig(run_id="rj", seed=5))
    core.start()
    _play_until(core, 2)
    core.defender_lost(2)
    core.defender_rejoined(2)
    core.defender_lost(2)
    _play_until(core, 10**6)
    assert core.record.lost == [(2, 2), (2, 2)] and core.record.rejoined == [(2, 2)]
    assert core.record.alive_at_end == (0, 1)


def test_a_restarted_defender_rejoins_and_later_episodes_equal_the_clean_run(tiny_models):
    n, episodes, seed = 3, 8, 6
    run_id = unique_run_id("restart")
    cfg = EpisodeConfig(run_id=run_id, seed=seed)
    model = MLCSefron.load(tiny_models["partial"])

    async def main():
        hub = InMemoryHub()
        seen: list[dict] = []
        ep1 = asyncio.Event()

        def events(ev: dict) -> None:
            seen.append(ev)
            if ev["event"] == "episode_start" and ev["episode"] == 1:
                ep1.set()

        def defender(i: int):
            bus = hub.endpoint()
            task = asyncio.create_task(
                run_defender(bus, run_id, i, model, DefenderSettings(), NodeSettings(hello_period_s=0.05))
            )
            return bus, task

        ds = {i: defender(i) for i in range(n)}
        wbus = hub.endpoint()
        world = asyncio.create_task(
            run_world(
                wbus, run_id, scenarios(n, episodes, seed), cfg, n, WorldSettings(progress_timeout_s=10.0), events
            )
        )
        await ep1.wait()
        bus, task = ds[1]
        task.cancel()  # the crash: the task stops, its endpoint closes, its token goes
        await bus.close()
        ds[1] = defender(1)  # the restarted process: same id, a fresh core
        try:
            recs = await world
            stats = await asyncio.gather(*(t for _, t in ds.values()))
        finally:
            for b, t in ds.values():
                t.cancel()
                await b.close()
            await wbus.close()
        return recs, stats, seen

    recs, stats, seen = asyncio.run(asyncio.wait_for(main(), 60))
    assert all(r["ended"] for r in recs)
    team = team_report(recs, n)
    assert [x["defender"] for x in team["losses"]] == [1] and [x["defender"] for x in team["rejoins"]] == [1]
    assert team["end"] == 3 and recs[-1]["alive_at_end"] == [0, 1, 2]
    assert [e["event"] for e in seen if e["event"].startswith("defender_")] == ["defender_lost", "defender_rejoined"]
    back = team["rejoins"][0]["episode"]
    ref = inprocess(n, episodes, tiny_models["partial"], cfg)
    whole = [e for e in range(episodes) if e > back]
    assert whole, f"readmitted in episode {back} of {episodes}: no whole episode after it"
    for e in whole:
        assert recs[e]["record_digest"] == ref[e]["record_digest"], e
    assert stats[1].exit_reason.startswith("world left")


def test_frozen_defender_is_lost_then_rejoins_when_it_runs_again(tiny_models, tmp_path):
    """SIGSTOP one defender for 3 s (lease 1 s): the world declares it lost; after SIGCONT its
    session reconnects, the world's token is back for it, it says Hello, the world readmits
    it, and the team is whole at the end of the run."""
    run_id = unique_run_id("thaw")
    status, out = tmp_path / "status.jsonl", tmp_path / "out"
    procs = start_by_hand(
        tmp_path,
        run_id,
        3,
        f'episodes = 6\nseed = 2\ntiming = "realtime"\n[world]\nn_defenders = 3\n'
        f'[team]\nmodel = "{tiny_models["partial"]}"\n'
        "[clock]\ntime_scale = 4.0\nprogress_timeout_s = 15.0\njoin_timeout_s = 20.0\n"
        "rejoin_grace_s = 20.0\n[zenoh]\nlease_ms = 1000\n",
        status,
        out,
    )
    try:
        time.sleep(0.5)
        victim = procs[2]  # defender 1
        os.kill(victim.pid, signal.SIGSTOP)
        time.sleep(3.0)
        os.kill(victim.pid, signal.SIGCONT)
        assert procs[0].popen.wait(timeout=40) == 0, swarm._tail(procs[0].log_path)
        for p in procs[1:]:
            assert p.popen.wait(timeout=10) == 0, swarm._tail(p.log_path)
        recs = json.loads((out / "results.json").read_text())
        team = team_report(recs, 3)
        assert [x["defender"] for x in team["losses"]] == [1], team
        assert [x["defender"] for x in team["rejoins"]] == [1], team
        assert team["end"] == 3 and recs[-1]["alive_at_end"] == [0, 1, 2]
        events = [json.loads(line) for line in status.read_text().splitlines()]
        lost = [e for e in events if e["event"] == "defender_lost"]
        back = [e for e in events if e["event"] == "defender_rejoined"]
        assert len(lost) == 1 and len(back) == 1 and back[0]["mono"] > lost[0]["mono"]
        stats = json.loads((tmp_path / "d1.json").read_text())
        assert stats["rejoins"] == 1 and stats["exit_reason"].startswith("world left")
        assert stats["direct"] == 0 and stats["handled"] > 50  # real time: peer messages wait on loop timers
    finally:
        for p in procs:
            if p.popen.poll() is None:
                try:
                    os.kill(p.pid, signal.SIGCONT)
                except ProcessLookupError:
                    pass
        swarm.stop_processes(procs)
