"""Readmission holds in any order (docs/protocol.md §6.4), on the in-memory bus.

Defender 2 of 3 is cut off (both ways) when episode 1 starts; the world loses it. The cut
heals at once (the return falls in the same episode) or when episode 3 starts (across two
episode boundaries: the defender missed two episode ends). From the heal on, the hub holds
what reaches defender 2 of its readmission: the welcome, the catch-up start and the
Observation of its first decision back, and hands them over in one of the 6 orders. In
every order the defender takes part in that decision: its alive set names defender 2, the
run plays every episode to its end, and the team is whole at the end with one loss and one
rejoin.
"""

from __future__ import annotations

import asyncio
import itertools

import pytest
from partition_hub import KINDS, HoldingHub, run_team
from swarm_helpers import unique_run_id

from dpdp.agents.node import NodeSettings
from dpdp.experiments.episode_record import team_report
from dpdp.worldsim.node import WorldSettings

N, EPISODES, SEED, VICTIM = 3, 5, 4, 2


def _run(model: str, order: tuple[str, ...], heal_episode: int | None):
    hub = HoldingHub()
    state = {"cut": False, "healed": False}

    def heal(team):
        hub.hold(team.defenders[VICTIM], VICTIM, order)
        team.join([VICTIM])
        state["healed"] = True

    def on_event(team, ev):
        if ev["event"] == "episode_start" and ev["episode"] == 1 and not state["cut"]:
            state["cut"] = True
            team.split([VICTIM])
        elif state["cut"] and not state["healed"]:
            if heal_episode is None and ev["event"] == "defender_lost":
                asyncio.get_running_loop().call_soon(heal, team)
            elif heal_episode is not None and ev["event"] == "episode_start" and ev["episode"] == heal_episode:
                heal(team)

    settings = WorldSettings(progress_timeout_s=8.0, round_deadline_s=4.0)
    node = NodeSettings(hello_period_s=0.05)
    recs, stats, team = asyncio.run(
        asyncio.wait_for(run_team(hub, model, N, EPISODES, SEED, unique_run_id("order"), on_event, settings, node), 30)
    )
    return recs, stats, hub


@pytest.mark.parametrize("heal_episode", [None, 3], ids=["same_episode", "two_episodes_later"])
@pytest.mark.parametrize("order", list(itertools.permutations(KINDS)), ids="-".join)
def test_readmission_in_any_order_takes_part_in_the_next_decision(tiny_models, order, heal_episode):
    recs, stats, hub = _run(tiny_models["partial"], order, heal_episode)
    assert hub.released == list(order)
    assert len(recs) == EPISODES and all(r["ended"] and "aborted" not in r for r in recs)
    team = team_report(recs, N)
    assert [x["defender"] for x in team["losses"]] == [VICTIM], team
    assert [x["defender"] for x in team["rejoins"]] == [VICTIM], team
    lost, back = team["losses"][0], team["rejoins"][0]
    assert lost["episode"] == 1
    assert back["episode"] == (1 if heal_episode is None else heal_episode)
    rec = recs[back["episode"]]
    after = [d for d in rec["decision_log"] if d["tick"] > back["tick"]]
    first = after[0]  # the first decision after the return: the victim is in it and was given a plan
    assert VICTIM in first["alive"] and str(VICTIM) in first["plans"] and first["applied_tick"] >= 0, first
    assert all(r["alive_at_end"] == [0, 1, 2] for r in recs[back["episode"] :])
    assert stats[VICTIM].rejoins >= 1 and stats[VICTIM].exit_reason.startswith("world left")
