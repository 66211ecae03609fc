"""The in-process driver of WorldCore + DefenderCores."""

import math

import numpy as np
import pytest

from dpdp.agents.defender_core import DecisionSettings, DefenderSettings
from dpdp.experiments.evaluation import SeenLabels as PresentZones  # labels every observed zone holding an intruder
from dpdp.experiments.inprocess import run_episode
from dpdp.protocol.channel import ChannelParams
from dpdp.worldsim.episode import execute_plans
from dpdp.worldsim.params import WorldParams
from dpdp.worldsim.scenario import episode_scenario
from dpdp.worldsim.world_core import EpisodeConfig

ONCE = {"replan_s": 0.0, "replan_on_sight": False}  # one decision at t = 0 (plus re-auctions after losses)


class NoZones(PresentZones):
    def predict(self, X):
        return np.zeros((X.shape[0], self.zones), np.uint8)


def scenario(k, n_def=5):
    import dataclasses

    return episode_scenario(dataclasses.replace(WorldParams(), n_defenders=n_def), 31, k)


@pytest.mark.parametrize("m", [15, 36])
def test_world_flies_the_agreed_plans_exactly_like_execute_plans(m):
    for k in range(4):
        sc = scenario(k)
        r = run_episode(sc, PresentZones(m), EpisodeConfig(sensing_zones=m, **ONCE), DefenderSettings(zones=m))
        plans = [list(r.record.plans.get(i, ())) for i in range(sc.n_defenders)]
        flat = [j for p in plans for j in p]
        assert len(flat) == len(set(flat)), "CBBA without faults must be conflict-free"
        assert r.success == pytest.approx(execute_plans(sc, plans).success)
        assert r.total == sc.n_intruders and r.record.decisions[0][0] == 0


def test_no_labels_no_bids_no_captures_except_in_passing():
    """The paper's pipeline gates the tasks by the labels: no label, no bid."""
    sc = scenario(0)
    r = run_episode(
        sc, NoZones(15), EpisodeConfig(**ONCE), DefenderSettings(decision=DecisionSettings(pipeline="paper"))
    )
    assert all(p == () for p in r.record.plans.values())
    # defenders that never move capture only intruders arriving in their own segments
    own = set(sc.defenders.tolist())
    assert r.captured == sum(1 for s in sc.intruder_segments.tolist() if s in own)


def test_same_seed_same_record_and_delivery_order_does_not_matter():
    sc = scenario(1)
    cfg = EpisodeConfig(seed=3, channel=ChannelParams(loss=0.2, latency_kind="uniform", latency_rounds=2))
    a = run_episode(sc, PresentZones(15), cfg)
    b = run_episode(sc, PresentZones(15), cfg)
    assert a.record.digest() == b.record.digest()
    for seed in range(3):
        c = run_episode(sc, PresentZones(15), cfg, delivery_rng=np.random.default_rng(seed))
        assert c.record.digest() == a.record.digest()
        assert c.record.tick_digests == a.record.tick_digests
    assert a.dropped > 0


def test_channel_seed_changes_lossy_runs_only():
    sc = scenario(2)
    lossless = [run_episode(sc, PresentZones(15), EpisodeConfig(seed=s)).record.digest() for s in (1, 2)]
    assert lossless[0] == lossless[1]
    runs = [
        run_episode(sc, PresentZones(15), EpisodeConfig(seed=s, channel=ChannelParams(loss=0.5))) for s in range(1, 6)
    ]
    assert all(r.dropped > 0 for r in runs)
    assert len({r.dropped for r in runs}) > 1 and len({r.record.digest() for r in runs}) > 1
    # CBBA needs more rounds when half the bids are lost than without loss
    clean = run_episode(sc, PresentZones(15), EpisodeConfig(seed=1)).record.decisions[0][1]
    assert min(r.record.decisions[0][1] for r in runs) >= clean


def test_killed_defender_is_replaced_by_a_re_auction():
    sc = scenario(3)
    r = run_episode(sc, PresentZones(15), EpisodeConfig(kills=((1, 2.0),), **ONCE))
    assert r.record.lost == [(20, 1)]
    assert [t for t, _ in r.record.decisions] == [0, 21]
    assert 1 not in r.record.plans
    assert all(i != 1 or t <= 2.0 for t, _, i in r.record.captures)
    # the survivors' new plans only hold intruders still to come after the replan
    for i, plan in r.record.plans.items():
        assert all(sc.arrival_times[j] > 2.1 - 1e-9 for j in plan)


def test_periodic_replanning_and_team_sizes():
    for n_def in (2, 8):
        sc = scenario(4, n_def)
        r = run_episode(sc, PresentZones(15), EpisodeConfig(replan_s=1.0, replan_on_sight=False))
        n_ticks = len(r.record.tick_digests)
        assert [t for t, _ in r.record.decisions] == list(range(0, n_ticks, 10))  # every 10 ticks, none at the end
        assert set(r.record.plans) == set(range(n_def))


def test_slow_auctions_delay_the_plans_and_cost_captures():
    base, slow = [], []
    for k in range(6):
        sc = scenario(k)
        a = run_episode(sc, PresentZones(15), EpisodeConfig(**ONCE))
        b = run_episode(sc, PresentZones(15), EpisodeConfig(round_s=0.2, **ONCE))
        assert a.record.decisions == b.record.decisions  # same auction, later effect
        base.append(a.success)
        slow.append(b.success)
        # until the plans apply (rounds x 0.2 s) only intruders in the start segments can be caught
        t_apply = b.record.decisions[0][1] * 0.2
        starts = set(sc.defenders.tolist())
        assert all(sc.intruder_segments[j] in starts for t, j, _ in b.record.captures if t <= t_apply - 0.1)
    assert np.mean(slow) < np.mean(base)


def test_realtime_world_keeps_flying_during_an_auction():
    from dpdp.worldsim.world_core import WorldCore, WorldPhase

    sc = scenario(0)
    lock = WorldCore(sc, EpisodeConfig())
    rt = WorldCore(sc, EpisodeConfig(timing_mode="realtime"))
    lock.start()
    rt.start()
    assert lock.phase == rt.phase == WorldPhase.AUCTION
    assert not lock.ready and rt.ready
    rt.step()  # one tick passes with the defenders holding, the auction still open
    assert rt.phase is WorldPhase.AUCTION and rt.tick == 1
    # the defenders' answers for the tick-0 auction still count after the world moved on
    from dpdp.protocol.messages import RoundDone

    for i in rt.alive:
        rt.handle(RoundDone(sender=i, episode=0, tick=0, round=0, changed=False, path=()))
    assert rt.phase is WorldPhase.FLYING and rt.record.decisions == [(0, 1)]


def test_slow_auctions_and_periodic_re_decisions_still_apply_every_decision():
    """With round_s x rounds longer than replan_s, each decision's plans take effect before
    the next periodic decision opens (a decision never discards plans still pending)."""
    sc = scenario(0)
    r = run_episode(sc, PresentZones(15), EpisodeConfig(round_s=0.5, replan_s=1.0, replan_on_sight=False))
    ticks = [t for t, _ in r.record.decisions]
    assert len(ticks) >= 3
    for (t0, rounds), t1 in zip(r.record.decisions, ticks[1:]):
        applied = t0 + math.ceil(rounds * 0.5 / 0.1 - 1e-9)  # ticks until the plans take effect
        assert t1 >= max(applied, t0 + 10)
    fast = run_episode(sc, PresentZones(15), EpisodeConfig(replan_s=1.0, replan_on_sight=False))
    assert r.success <= fast.success and r.record.plans


@pytest.mark.parametrize("mode, pipeline", [("partial", "priority"), ("full", "priority"), ("partial", "paper")])
def test_shortcuts_change_no_decision(mode, pipeline, monkeypatch):
    """Delivering the validated structs (not their codec round trip) and predicting a
    decision's Observations in one call per network give every tick, plan and count of
    the episode that each defender predicting alone, with every message encoded and
    decoded, gives; on a lossy, delayed channel too."""
    import dpdp.experiments.inprocess as inprocess
    from dpdp.experiments.artifacts import encoding_of, load_model_for
    from dpdp.experiments.inprocess import Episode

    zones = {"partial": 15, "full": 36}[mode]
    model = load_model_for(mode, calibrated=pipeline == "priority")
    settings = DefenderSettings(zones=zones, decision=DecisionSettings(pipeline=pipeline), encoding=encoding_of(model))
    cfg = EpisodeConfig(
        sensing_zones=zones, seed=4, channel=ChannelParams(loss=0.2, latency_kind="uniform", latency_rounds=1)
    )

    def played(codec):
        out = []
        for k in range(3):
            e = Episode(scenario(k), model, cfg, settings, codec=codec)
            e.run()
            r = e.result()
            out.append(
                (r.record.tick_digests, r.record.digest(), r.messages, r.dropped, r.ignored, r.rejected_by_reason)
            )
        return out

    fast = played(codec=False)
    calls = []
    monkeypatch.setattr(inprocess, "decision_labels", lambda *a: calls.append(a) or [])  # each core predicts alone
    slow = played(codec=True)
    assert calls  # the shortcut was there to switch off
    assert fast == slow
    assert sum(len(r[0]) for r in fast) > 30 and any(r[3] > 0 for r in fast)  # ticks played, losses dealt
