"""The episode record is enough on its own: scenario, positions per tick, decisions,
captures, misses and losses; it round-trips through its document with the same digest."""

import json
import math

import numpy as np
import pytest

from dpdp.experiments.evaluation import SeenLabels
from dpdp.experiments.inprocess import run_episode
from dpdp.protocol.channel import ChannelParams
from dpdp.protocol.errors import ConfigError
from dpdp.worldsim.params import WorldParams
from dpdp.worldsim.scenario import episode_scenario
from dpdp.worldsim.world_core import EpisodeConfig, EpisodeRecord

CFG = EpisodeConfig(seed=1, channel=ChannelParams(loss=0.2), kills=((1, 2.0),))


@pytest.fixture(scope="module")
def lossy():
    sc = episode_scenario(WorldParams(), 1, 0)
    return sc, run_episode(sc, SeenLabels(15), CFG)


def test_the_record_holds_the_scenario_positions_and_every_outcome(lossy):
    sc, r = lossy
    rec = r.record
    assert rec.scenario == sc.to_dict() and rec.tick_s == 0.1
    assert len(rec.positions) == len(rec.tick_digests) + 1 == 76  # t = 0 and after each of the 75 ticks
    assert all(len(p) == 5 for p in rec.positions)
    # positions start at the segment centres and never move faster than the speed limit
    w = 2 * math.pi / 36
    assert rec.positions[0] == tuple(round((s + 0.5) * w, 6) for s in sc.defenders.tolist())
    steps = np.abs(np.diff(np.array(rec.positions), axis=0))
    assert steps.max() <= sc.defender_speed * 0.1 + 2e-6
    # every intruder is captured or missed, exactly once, at its arrival time
    done = sorted([j for _, j, _ in rec.captures] + [j for _, j in rec.misses])
    assert done == list(range(sc.n_intruders))
    assert all(t == sc.arrival_times[j] for t, j in rec.misses)
    assert len(rec.captures) == r.captured == 24 and len(rec.misses) == 9
    # the decision log: every 1 s, and once at the tick after the loss at t = 2 s
    assert rec.lost == [(20, 1)]
    assert [(d.tick, d.alive) for d in rec.decision_log][:5] == [
        (0, (0, 1, 2, 3, 4)),
        (10, (0, 1, 2, 3, 4)),
        (20, (0, 1, 2, 3, 4)),
        (21, (0, 2, 3, 4)),
        (31, (0, 2, 3, 4)),
    ]
    assert [(d.tick, d.rounds) for d in rec.decision_log] == rec.decisions
    assert all(d.applied_tick == d.tick for d in rec.decision_log)  # round_s = 0: plans in effect at once
    assert rec.decision_log[-1].plans == rec.plans


def test_the_record_round_trips_through_json_with_the_same_digest(lossy):
    _, r = lossy
    doc = json.loads(json.dumps(r.record.to_doc()))
    back = EpisodeRecord.from_doc(doc)
    assert back.digest() == r.record.digest()
    assert back.to_doc() == doc
    assert back.positions == r.record.positions and back.decision_log == r.record.decision_log


def test_the_episode_document_holds_the_record_and_the_outcome(lossy):
    _, r = lossy
    d = r.doc
    assert d["record_digest"] == r.record.digest() and d["success"] == r.success
    assert d["captured"] == 24 and d["total"] == 33 and d["ended"] is True
    assert d["config"]["kills"] == ((1, 2.0),) and d["positions"][0] == list(r.record.positions[0])


@pytest.mark.parametrize(
    "change, where",
    [
        (lambda d: d.pop("positions"), "missing key(s) ['positions']"),
        (lambda d: d.update(tick_s=-1), "tick_s"),
        (lambda d: d["captures"].append([1.0, 99, 0]), "captures[24]"),
        (lambda d: d["positions"].pop(), "positions: 75 rows for 75 ticks"),
        (lambda d: d["positions"][3].pop(), "positions[3]"),
        (lambda d: d.update(plans={"x": [1]}), "plans: keys must be defender ids"),
        (lambda d: d["decision_log"][0].pop("alive"), "decision_log[0].alive"),
        (lambda d: d["scenario"].update(n_segments="36"), "scenario.n_segments"),
    ],
)
def test_a_malformed_record_is_one_error_naming_the_key(lossy, change, where):
    doc = json.loads(json.dumps(lossy[1].record.to_doc()))
    change(doc)
    with pytest.raises(ConfigError, match="^record") as exc:
        EpisodeRecord.from_doc(doc)
    assert where in str(exc.value)
