"""One member never stops the run.

- ``WorldCore.silent_members``: whom a stalled auction waits on, by hand.
- In-memory bus: a member that joins and then never answers is declared lost at the round
  deadline (lock-step), reported as such, and every episode completes with the others.
- A world that cannot go on (its round deadline longer than its progress timeout) aborts
  with ``EpisodeTimeout``, but first writes the record of every episode, the aborted one
  marked ``aborted``.
- The launcher's last line says how many episodes completed.
"""

from __future__ import annotations

import asyncio
import json

import pytest
from swarm_helpers import scenarios, unique_run_id

from dpdp.agents.defender_core import DefenderSettings
from dpdp.agents.mlc_sefron import MLCSefron
from dpdp.agents.node import NodeSettings, run_defender
from dpdp.experiments.commands.swarm import _last_line
from dpdp.protocol import keys
from dpdp.protocol.codec import encode
from dpdp.protocol.messages import Hello, RoundDone
from dpdp.protocol.transport import InMemoryHub
from dpdp.worldsim.node import EpisodeTimeout, WorldSettings, run_world
from dpdp.worldsim.world_core import EpisodeConfig, WorldCore, WorldPhase


def test_silent_members_are_those_behind_else_the_unheard_readmitted_else_all():
    core = WorldCore(scenarios(4, 1, 5)[0], EpisodeConfig(run_id="dl", seed=5))
    core.start()
    assert core.phase is WorldPhase.AUCTION and core.alive == [0, 1, 2, 3]
    t = core.decision.tick
    assert core.silent_members() == [0, 1, 2, 3]  # nobody reported: nothing tells them apart
    assert core.silent_members({2, 7}) == [2]  # readmitted and not heard since
    for i in (0, 1, 3):
        core.handle(RoundDone(sender=i, episode=0, tick=t, round=0, changed=True, path=()))
    assert core.silent_members() == [2] and core.silent_members({0}) == [2]  # one round behind
    core.handle(RoundDone(sender=2, episode=0, tick=t, round=0, changed=True, path=()))
    core.handle(RoundDone(sender=0, episode=0, tick=t, round=1, changed=True, path=()))
    assert core.silent_members({0}) == [1, 2, 3]  # behind the one that reported round 1
    core.defender_lost(3)
    assert core.silent_members() == []  # the decision was abandoned: nobody to wait on


async def _silent_member(bus, run_id: str, i: int, hello_s: float = 0.3) -> None:
    """A process that joins (token, Hello for ``hello_s``) and then never says anything."""
    await bus.declare_liveliness(keys.alive_key(run_id, "defender", i))
    loop = asyncio.get_running_loop()
    end = loop.time() + hello_s
    while loop.time() < end:
        bus.publish(
            keys.to_world_key(run_id, i),
            encode(Hello(defender_id=i, observation_mode="partial", model_digest="", config_digest="", pid=4242)),
        )
        await asyncio.sleep(0.05)
    await asyncio.Event().wait()


async def _run(
    model_path: str,
    n: int,
    episodes: int,
    settings: WorldSettings,
    silent: int,
    node: NodeSettings = NodeSettings(hello_period_s=0.05),
):
    run_id = unique_run_id("deadline")
    model = MLCSefron.load(model_path)
    hub = InMemoryHub()
    buses = [hub.endpoint() for _ in range(n)]
    tasks = [
        asyncio.create_task(_silent_member(buses[i], run_id, i))
        if i == silent
        else asyncio.create_task(run_defender(buses[i], run_id, i, model, DefenderSettings(), node))
        for i in range(n)
    ]
    wbus = hub.endpoint()
    events: list[dict] = []
    try:
        return await run_world(
            wbus, run_id, scenarios(n, episodes, 3), EpisodeConfig(run_id=run_id, seed=3), n, settings, events.append
        ), events
    finally:
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        for b in buses + [wbus]:
            await b.close()


def test_a_member_silent_from_the_start_costs_one_decision_and_the_run_goes_on(tiny_models):
    """Nothing tells the world who keeps the first decision waiting: it lets every member
    go at the round deadline; those still playing say Hello again when the next episode
    starts without them, and are back."""
    settings = WorldSettings(progress_timeout_s=10.0, round_deadline_s=0.5)
    node = NodeSettings(hello_period_s=0.05, rehello_after_s=0.5)
    recs, events = asyncio.run(asyncio.wait_for(_run(tiny_models["partial"], 3, 3, settings, silent=2, node=node), 30))
    assert len(recs) == 3 and all(r["ended"] and "aborted" not in r for r in recs)
    lost = [e for e in events if e["event"] == "defender_lost"]
    assert [e["defender"] for e in lost] == [0, 1, 2] and {e["why"] for e in lost} == {
        "no answer within the round deadline of 0.5 s"
    }
    back = [(e["defender"], e["episode"]) for e in events if e["event"] == "defender_rejoined"]
    assert sorted(back) == [(0, 1), (1, 1)]  # as episode 1 starts without them; the silent one stays out
    assert recs[0]["decision_log"][0]["alive"] == [0, 1, 2] and recs[0]["decision_log"][0]["applied_tick"] == -1
    assert recs[0]["alive_at_end"] == [] and all(r["alive_at_end"] == [0, 1] for r in recs[1:])


def test_a_readmitted_member_that_never_answers_is_lost_again_and_the_others_play_on(tiny_models):
    """Defender 2 is cut off and comes back (its token), but none of its messages get
    through any more: the world readmits it, waits on it in its next decision, declares it
    lost again at the round deadline, and the decision completes with the others."""
    from partition_hub import HoldingHub, run_team

    hub = HoldingHub()
    state = {"cut": False, "healed": False}

    def on_event(team, ev):
        if ev["event"] == "episode_start" and ev["episode"] == 1 and not state["cut"]:
            state["cut"] = True
            team.split([2])
        elif state["cut"] and not state["healed"] and ev["event"] == "defender_lost":
            state["healed"] = True
            hub.mute(team.defenders[2])
            asyncio.get_running_loop().call_soon(team.join, [2])

    settings = WorldSettings(progress_timeout_s=10.0, round_deadline_s=0.5)
    recs, stats, team = asyncio.run(
        asyncio.wait_for(
            run_team(
                hub,
                tiny_models["partial"],
                3,
                4,
                3,
                unique_run_id("mute"),
                on_event,
                settings,
                NodeSettings(hello_period_s=0.05, rejoin_grace_s=60.0),
            ),
            30,
        )
    )
    assert len(recs) == 4 and all(r["ended"] and "aborted" not in r for r in recs)
    ev = [(e["event"], e["defender"], e.get("why", "")) for e in team.events if e["event"].startswith("defender_")]
    assert ev == [
        ("defender_lost", 2, "token gone"),
        ("defender_rejoined", 2, ""),
        ("defender_lost", 2, "no answer within the round deadline of 0.5 s"),
    ]
    back = [e for e in team.events if e["event"] == "defender_rejoined"][0]
    rec = recs[back["episode"]]
    waited, then = [d for d in rec["decision_log"] if d["tick"] > back["tick"]][:2]
    assert waited["alive"] == [0, 1, 2] and waited["applied_tick"] == -1  # abandoned at the deadline
    assert then["alive"] == [0, 1] and then["applied_tick"] >= 0
    assert all(r["alive_at_end"] == [0, 1] for r in recs[1:])


def test_a_world_that_cannot_go_on_writes_every_record_first(tiny_models, tmp_path):
    # the round deadline longer than the progress timeout: nothing routes around the silent member
    settings = WorldSettings(progress_timeout_s=0.5, round_deadline_s=60.0, out_dir=str(tmp_path))
    with pytest.raises(EpisodeTimeout, match="episode 0: no progress for 0.5 s at tick 0"):
        asyncio.run(asyncio.wait_for(_run(tiny_models["partial"], 3, 3, settings, silent=2), 30))
    (rec,) = json.loads((tmp_path / "results.json").read_text())
    assert rec["episode"] == 0 and not rec["ended"] and rec["aborted"].startswith("episode 0: no progress")
    assert json.loads((tmp_path / "episode_0000.json").read_text()) == rec


def _summary(completed: int, planned: int, **kw) -> dict:
    s = {
        "run_id": "r",
        "episodes_completed": completed,
        "episodes_planned": planned,
        "defenders": 5,
        "topology": "mesh",
        "mean_success": 50.0,
        "total_wall_s": 12.345,
        "join_s": 1.5,
        "out": "runs/r",
        "team": {"start": 5, "end": 5, "alive_at_end": [0, 1, 2, 3, 4], "losses": [], "rejoins": []},
    }
    return dict(s, **kw)


def test_the_last_line_says_how_many_episodes_completed():
    assert _last_line(_summary(6, 6)) == (
        "swarm r: 6 of 6 episodes completed, 5 defenders, mean success 50.00 %, "
        "wall 12.35 s (join 1.50 s); results in runs/r"
    )
    assert _last_line(_summary(3, 6, mean_success=None)).startswith(
        "swarm r: 3 of 6 episodes completed, 5 defenders, mean success n/a,"
    )


def test_a_run_configs_round_deadline_is_at_most_half_its_progress_timeout():
    from dpdp.experiments.run_config import RunConfig

    def deadline(**clock) -> float:
        return RunConfig.from_doc({"run_id": "x", "clock": clock}).world_settings().round_deadline_s

    assert deadline() == 10.0 and deadline(progress_timeout_s=5.0) == 2.5
    assert deadline(progress_timeout_s=60.0, round_deadline_s=3.0) == 3.0


def test_the_round_deadline_and_rehello_flags_set_the_clock():
    import argparse

    from dpdp.experiments.commands import _flags
    from dpdp.experiments.commands import swarm as command

    p = argparse.ArgumentParser()
    command.add_arguments(p)
    config = _flags.run_config_from_args(
        p.parse_args(["--model", "m.npz", "--round-deadline", "3", "--rehello-after", "4.5", "--timeout", "5"])
    )
    assert (config.clock.round_deadline_s, config.clock.rehello_after_s) == (3.0, 4.5)
    assert config.world_settings().round_deadline_s == 2.5  # half the progress timeout
