"""Partitions that cross episodes, as a property over seeds (in-memory bus).

Each seed draws a schedule of cuts, one after the other: a random non-empty subset of the
team is cut off from the rest (the world and the other defenders) for 0.2-5 s (0.2-1 s in
the default suite), both ways or one way only (the subset stops hearing the rest, or the
rest stops hearing it), then healed; the first heal waits, if need be, until an episode
has started since the world lost one of the subset. A lock-step run of many short episodes plays
meanwhile, so cuts and heals fall in any episode and across episode ends. Properties:

- every episode completes (``ended``, no ``aborted``) and every record is written;
- every defender cut off and lost is readmitted within ``BACK_S`` of the heal, and takes
  part in the world's first decision after its readmission (that decision names it),
  unless the run ended first.
"""

from __future__ import annotations

import asyncio
import json
import random

import pytest
from partition_hub import HoldingHub, run_team
from swarm_helpers import unique_run_id

from dpdp.agents.node import NodeSettings
from dpdp.worldsim.node import WorldSettings

N = 4
#: A healed defender is readmitted within this many wall s (Hello every 0.05 s; the world
#: readmits on its first Hello or its token back: milliseconds on an idle host, the rest is
#: room for a host shared with other jobs).
BACK_S = 2.0
MODES = ("both", "inbound", "outbound")


def schedule(
    seed: int, windows: int, longest_s: float, first_both: bool = False
) -> list[tuple[float, float, list[int], str]]:
    """(gap before the cut s, cut length s, subset, mode) per window; ``first_both``: the
    first cut goes both ways (a one-way cut may let the subset talk its way back before the
    heal, so only a two-way one is sure to cross an episode end)."""
    rng = random.Random(seed)
    out = []
    for w in range(windows):
        k = rng.randint(1, N - 1)
        mode = rng.choice(MODES)
        out.append(
            (
                rng.uniform(0.05, 0.5),
                rng.uniform(0.2, longest_s),
                sorted(rng.sample(range(N), k)),
                "both" if first_both and w == 0 else mode,
            )
        )
    return out


def run_partitioned(
    model: str,
    seed: int,
    windows: int,
    longest_s: float,
    episodes: int,
    out_dir,
    timeout_s: float = 120.0,
    first_both: bool = False,
) -> dict:
    plan = schedule(seed, windows, longest_s, first_both)
    hub = HoldingHub()
    heals: list[tuple[float, list[int]]] = []
    loop_tasks: list[asyncio.Task] = []

    def crossed(subset: list[int], since: float) -> bool:
        """An episode started after the world lost one of ``subset`` (after ``since``)."""
        lost = [
            ev["loop_time"]
            for ev in team_events
            if ev["event"] == "defender_lost" and ev["defender"] in subset and ev["loop_time"] >= since
        ]
        return bool(lost) and any(ev["event"] == "episode_start" and ev["loop_time"] > min(lost) for ev in team_events)

    async def cuts(team) -> None:
        loop = asyncio.get_running_loop()
        for k, (gap, length, subset, mode) in enumerate(plan):
            await asyncio.sleep(gap)
            team.split(subset, both=mode == "both", inbound=mode == "inbound")
            at = loop.time()
            await asyncio.sleep(length)
            while k == 0 and not crossed(subset, at) and loop.time() < at + 10.0:
                await asyncio.sleep(0.05)  # the first heal falls in a later episode, however slow the host
            team.join(subset)
            heals.append((loop.time(), subset))

    team_events: list[dict] = []

    def on_event(team, ev) -> None:
        ev["loop_time"] = asyncio.get_running_loop().time()
        team_events.append(ev)
        if ev["event"] == "joined":
            loop_tasks.append(asyncio.create_task(cuts(team)))

    settings = WorldSettings(progress_timeout_s=20.0, round_deadline_s=0.5, out_dir=str(out_dir))
    node = NodeSettings(hello_period_s=0.05, rehello_after_s=1.0, rejoin_grace_s=60.0)

    async def main():
        try:
            return await run_team(hub, model, N, episodes, seed, unique_run_id(f"cuts{seed}"), on_event, settings, node)
        finally:
            for t in loop_tasks:
                t.cancel()

    recs, stats, team = asyncio.run(asyncio.wait_for(main(), timeout_s))
    return {"plan": plan, "recs": recs, "events": team.events, "heals": heals, "stats": stats}


def check(run: dict, episodes: int, out_dir) -> tuple[list[float], list[int]]:
    """Assert the properties (module doc); return the readmission delays after the heals (s)
    and, per readmission, how many episode ends the defender was out for."""
    recs, events = run["recs"], run["events"]
    assert len(recs) == episodes and all(r["ended"] and "aborted" not in r for r in recs)
    assert [r["episode"] for r in json.loads((out_dir / "results.json").read_text())] == list(range(episodes))
    for e in range(episodes):
        assert json.loads((out_dir / f"episode_{e:04d}.json").read_text())["ended"]
    end = next(ev["loop_time"] for ev in reversed(events) if ev["event"] == "episode_end")
    delays, spans = [], []
    for healed_at, subset in run["heals"]:
        if healed_at + 0.2 > end:
            continue  # the run ended (or nearly) before they could be back
        for i in subset:
            lost = [
                ev
                for ev in events
                if ev["event"] == "defender_lost" and ev["defender"] == i and ev["loop_time"] <= healed_at
            ]
            back = [
                ev
                for ev in events
                if ev["event"] == "defender_rejoined" and ev["defender"] == i and ev["loop_time"] >= healed_at - 1e-9
            ]
            was_out = lost and not any(
                ev["event"] == "defender_rejoined"
                and ev["defender"] == i
                and lost[-1]["loop_time"] < ev["loop_time"] < healed_at
                for ev in events
            )
            if not was_out:
                continue  # never lost, or back before the heal (a one-sided cut it could talk through)
            if not back and end - healed_at < BACK_S:
                continue  # the run ended before it had BACK_S to come back
            assert back, f"defender {i} not back after the heal at {healed_at:.2f}"
            delays.append(back[0]["loop_time"] - healed_at)
            spans.append(back[0]["episode"] - lost[-1]["episode"])
            assert delays[-1] <= BACK_S, (i, delays[-1])
            rec = recs[back[0]["episode"]]
            later = [d for d in rec["decision_log"] if d["tick"] > back[0]["tick"]]
            if not later and back[0]["episode"] + 1 < episodes:
                later = recs[back[0]["episode"] + 1]["decision_log"]
            if later:  # the first decision after its readmission names it
                assert i in later[0]["alive"], (i, back[0], later[0])
    return delays, spans


@pytest.mark.parametrize("seed", [1, 2])
def test_random_cuts_across_episodes_every_episode_completes_and_the_cut_off_come_back(tiny_models, tmp_path, seed):
    run = run_partitioned(
        tiny_models["partial"], seed, windows=2, longest_s=1.0, episodes=120, out_dir=tmp_path, first_both=True
    )
    delays, spans = check(run, 120, tmp_path)
    assert delays and max(spans) >= 1, f"no heal in a later episode: {run['plan']}, {spans}"


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(3, 11))
def test_random_cuts_of_up_to_5_s_across_episodes(tiny_models, tmp_path, seed):
    run = run_partitioned(
        tiny_models["partial"],
        seed,
        windows=4,
        longest_s=5.0,
        episodes=300,
        out_dir=tmp_path,
        timeout_s=900.0,
        first_both=True,
    )  # a world that stops making progress fails at once (EpisodeTimeout)
    delays, spans = check(run, 300, tmp_path)
    assert delays and max(spans) >= 1, f"no heal in a later episode: {run['plan']}, {spans}"
