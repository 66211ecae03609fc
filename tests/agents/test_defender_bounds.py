"""DefenderCore against hostile input, h11-style: scripted message lists with every field of
every kind mutated to its boundary (accepted, exact outputs) and past it (dropped, counted
under its exact reason, the outputs exactly those of the run without it, nothing raised).

The script is one decision of defender 0 (team of 3, defenders 0 and 1 alive) at tick 5 of
episode 3 on the 36-segment circle, as in tests/agents/test_defender_core.py: the world's
EpisodeStart and Observation, defender 1's shared observation and bids of rounds 0 and 1,
the world's AuctionEnd(1) (round 0 changed our bids, so we play round 1 at once; round 1
changed nothing anywhere we know of, so we wait for the world) and the EpisodeEnd, each
delivered with the key it travels on (``origin``), as the defender node delivers it. A
Capture is the run's watchers', not a defender's (protocol version 5): refused wherever it
comes from.
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter

import msgpack
import numpy as np
import pytest

from dpdp.agents.defender_core import (
    MAX_EARLY_PER_SENDER,
    DecisionSettings,
    DefenderCore,
    DefenderPhase,
    DefenderSettings,
    PeerOut,
    WorldOut,
)
from dpdp.protocol import keys
from dpdp.protocol.channel import ChannelParams, LinkParams
from dpdp.protocol.codec import PROTOCOL_VERSION, decode
from dpdp.protocol.errors import MalformedMessage
from dpdp.protocol.fields import to_builtins
from dpdp.protocol.geometry import arc_between, segment_centre
from dpdp.protocol.messages import (
    AuctionEnd,
    Bids,
    Capture,
    EpisodeEnd,
    EpisodeStart,
    Hello,
    Leave,
    Observation,
    RoundDone,
    SharedObservation,
    Welcome,
)
from dpdp.protocol.rejections import REASONS
from tests.protocol.protocol_samples import SAMPLES

N, EP, T, RUN = 36, 3, 5, "t"
HOME = float(segment_centre(0, N))
MINE = ((0, 1, 2.0), (1, 4, 3.0))
PAPER = DefenderSettings(decision=DecisionSettings(pipeline="paper", alpha=0.0))
Y0 = 10.0 - float(arc_between(0, 1, N))
Y1 = min(10.0 - float(arc_between(1, 4, N)), Y0)
BIG = 2**64 - 1  # the largest int the wire carries

WORLD, CAPTURES = keys.parse_key(keys.world_key(RUN)), keys.parse_key(keys.captures_key(RUN))
OBS0, OBS1 = keys.parse_key(keys.obs_key(RUN, 0)), keys.parse_key(keys.obs_key(RUN, 1))
PEER1, PEER2, PEER0 = (keys.parse_key(keys.peer_key(RUN, i)) for i in (1, 2, 0))
TO_WORLD0, TO_WORLD1 = keys.parse_key(keys.to_world_key(RUN, 0)), keys.parse_key(keys.to_world_key(RUN, 1))


class Present:
    """Labels every observed zone whose intruder channel spikes; its confidence is 0.8 there."""

    def predict(self, X):
        return (~np.isnan(X[:, 15:])).astype(np.uint8)

    def predict_proba(self, X):
        return 0.8 * self.predict(X)


START = EpisodeStart(
    run_id=RUN,
    episode=EP,
    seed=7,
    config_digest="cfg",
    n_defenders=3,
    n_segments=N,
    defender_speed=1.1,
    tick_s=0.1,
    channel=ChannelParams(),
    max_cbba_rounds=100,
    timing_mode="lockstep",
    alive=(0, 1),
)
OBS = Observation(
    episode=EP,
    tick=T,
    time_s=0.5,
    defender_id=0,
    own_angle=HOME,
    own_segment=0,
    defenders=((1, 3),),
    intruders=MINE,
    auction_ids=(0, 1),
    alive=(0, 1),
)
SHARED = SharedObservation(sender=1, episode=EP, tick=T, angle=HOME, intruders=((1, 4, 3.0),))
BIDS0 = Bids(
    sender=1,
    episode=EP,
    tick=T,
    round=0,
    task_ids=(0, 1),
    y=(0.0, 0.0),
    z=(-1, -1),
    s_agents=(0, 1),
    s_times=(0.0, 0.0),
    changed=False,
)
BIDS1 = dataclasses.replace(BIDS0, round=1, y=(Y0, Y1), z=(0, 0), s_times=(1.0, 1.0))
END1 = AuctionEnd(episode=EP, tick=T, round=1)
CAPTURE = Capture(episode=EP, tick=8, time_s=0.85, intruder_id=0, defender_id=0)
EP_END = EpisodeEnd(episode=EP, captured=1, total=2, success_percent=50.0, record_digest="")

SCRIPT = [(START, WORLD), (OBS, OBS0), (SHARED, PEER1), (BIDS0, PEER1), (BIDS1, PEER1), (END1, WORLD), (EP_END, WORLD)]


def my_bids(rnd, s_times, changed):
    return PeerOut(
        Bids(
            sender=0,
            episode=EP,
            tick=T,
            round=rnd,
            task_ids=(0, 1),
            y=(Y0, Y1),
            z=(0, 0),
            s_agents=(0, 1),
            s_times=s_times,
            changed=changed,
        )
    )


CLEAN = [
    [],
    [PeerOut(SharedObservation(sender=0, episode=EP, tick=T, angle=HOME, intruders=MINE))],
    [my_bids(0, (0.0, 0.0), True)],
    [
        WorldOut(RoundDone(sender=0, episode=EP, tick=T, round=0, changed=True, path=(0, 1))),
        my_bids(1, (1.0, 1.0), False),
    ],
    [WorldOut(RoundDone(sender=0, episode=EP, tick=T, round=1, changed=False, path=(0, 1)))],
    [],  # the world has our plan: the path of our RoundDone of round 1
    [],
]


def core():
    return DefenderCore(0, Present(), PAPER, run_id=RUN, config_digest="cfg")


def r(msg, **kw):
    return dataclasses.replace(msg, **kw)


# (message, origin, reason, first, last): inserted before SCRIPT[k] for k in first..last
ANY, AFTER_OBS = (1, 6), (2, 6)
MUTATIONS = []


def bad(msg, origin, reason, window=ANY):
    MUTATIONS.append((msg, origin, reason) + window)


for base, origin in [(SHARED, PEER1), (BIDS0, PEER1)]:  # what every peer message shares
    bad(r(base, sender=2), PEER2, "unknown_defender")  # in the team, not alive
    bad(r(base, sender=0), PEER0, "unknown_defender")  # ourselves
    bad(r(base, sender=10**6), keys.parse_key(keys.peer_key(RUN, 10**6)), "unknown_defender")
    bad(base, PEER2, "sender_key_mismatch")
    for wrong in (WORLD, TO_WORLD1, OBS0):
        bad(base, wrong, "wrong_key")
    for e in (0, EP - 1):
        bad(r(base, episode=e), origin, "stale_episode")
    for e in (EP + 2, BIG):
        bad(r(base, episode=e), origin, "future_episode")
    for t in (0, T - 1):
        bad(r(base, tick=t), origin, "stale_tick")
    bad(r(base, tick=BIG), origin, "future_tick")
for seg in (N, N + 1, 10**6):  # the regression: segment 37 of 36
    bad(r(SHARED, intruders=((1, seg, 3.0),)), PEER1, "segment_out_of_range")
for i in (2, 10**6):  # 10**6: the largest intruder id the wire carries
    bad(r(SHARED, intruders=((i, 4, 3.0),)), PEER1, "unknown_intruder")
for z in ((2, -1), (-1, 10**6)):
    bad(r(BIDS0, z=z), PEER1, "unknown_defender")
bad(r(BIDS0, task_ids=(0,), y=(0.0,), z=(-1,)), PEER1, "task_mismatch")
bad(r(BIDS0, task_ids=(0, 1, 2), y=(0.0,) * 3, z=(-1,) * 3), PEER1, "task_mismatch")
bad(r(BIDS0, s_agents=(0, 1, 2), s_times=(0.0,) * 3), PEER1, "task_mismatch")
bad(r(BIDS0, s_agents=(1,), s_times=(0.0,)), PEER1, "task_mismatch")
for s in ((1.0, 0.0), (0.0, 1e300)):
    bad(r(BIDS0, s_times=s), PEER1, "future_timestamp")
for rnd in (5, 100, BIG):  # a peer is at most one round ahead; 100 = max_cbba_rounds
    bad(r(BIDS0, round=rnd), PEER1, "future_round")

for base in (END1, EP_END):  # what every world broadcast shares
    for wrong in (PEER1, TO_WORLD0, OBS0):
        bad(base, wrong, "wrong_key")
    bad(r(base, episode=EP - 1), WORLD, "stale_episode")
    bad(r(base, episode=EP + 1), WORLD, "future_episode")  # the next episode's EpisodeStart comes first
    bad(r(base, episode=BIG), WORLD, "future_episode")
bad(r(END1, tick=BIG), WORLD, "future_tick")
bad(r(END1, tick=T - 1), WORLD, "stale_tick", AFTER_OBS)
bad(r(END1, tick=T + 1), WORLD, "future_tick", AFTER_OBS)
for rnd in (7, 100, BIG):
    bad(r(END1, round=rnd), WORLD, "future_round", AFTER_OBS)
for origin in (WORLD, CAPTURES, PEER1, OBS0):  # the watchers' kind, from anywhere, at any time
    bad(CAPTURE, origin, "wrong_key", (0, 7))
bad(EP_END, WORLD, "duplicate", (7, 7))

# observations: the field checks before ours arrives (a later one starts a new decision)
BEFORE_OBS = (1, 1)
for seg_obs in (
    r(OBS, own_segment=N),
    r(OBS, own_segment=N + 1),
    r(OBS, defenders=((1, N),)),
    r(OBS, intruders=((0, N + 1, 2.0), (1, 4, 3.0))),
):
    bad(seg_obs, OBS0, "segment_out_of_range", BEFORE_OBS)
bad(r(OBS, defender_id=1), OBS1, "wrong_addressee", BEFORE_OBS)
bad(r(OBS, defender_id=1), OBS0, "wrong_addressee", BEFORE_OBS)
bad(OBS, OBS1, "wrong_addressee", BEFORE_OBS)
bad(r(OBS, alive=(1,)), OBS0, "wrong_addressee", BEFORE_OBS)
# (alive=(0, 1, 2) is valid: defender 2, absent at the start, readmitted by the world; see test_swarm_rejoin)
bad(r(OBS, alive=(0, 1, 7)), OBS0, "unknown_defender", BEFORE_OBS)  # 7 is not in the team
bad(r(OBS, defenders=((2, 3),)), OBS0, "unknown_defender", BEFORE_OBS)  # not in this decision
bad(r(OBS, defenders=((0, 0), (1, 3))), OBS0, "unknown_defender", BEFORE_OBS)  # ourselves
for t_s in (0.6, 0.5 + 1e-6):
    bad(r(OBS, time_s=t_s), OBS0, "time_mismatch", BEFORE_OBS)
for wrong in (WORLD, PEER1, TO_WORLD0):
    bad(OBS, wrong, "wrong_key", BEFORE_OBS)
bad(r(OBS, tick=BIG, time_s=BIG * 0.1), OBS0, "future_tick")
bad(r(OBS, episode=EP - 1), OBS0, "stale_episode")
bad(r(OBS, episode=EP + 2), OBS0, "future_episode")
# replays of our observation (the issue: one replay hung the run) and an earlier one
bad(OBS, OBS0, "duplicate", AFTER_OBS)
bad(r(OBS, tick=T - 1, time_s=0.4), OBS0, "stale_tick", AFTER_OBS)

# episode starts: a replay, another run, a jump, a next one before this one ended
bad(START, WORLD, "duplicate")
bad(r(START, episode=EP - 1), WORLD, "stale_episode")
bad(r(START, episode=EP + 2), WORLD, "future_episode")
bad(r(START, episode=BIG), WORLD, "future_episode")
bad(r(START, episode=EP + 1), WORLD, "out_of_turn")
bad(r(START, run_id="other"), WORLD, "wrong_run")
bad(r(START, config_digest="other"), WORLD, "config_mismatch")
for wrong in (PEER1, TO_WORLD0):
    bad(START, wrong, "wrong_key")
bad(START, OBS0, "duplicate")  # on our obs key: a returning defender's catch-up, vetted like any start
bad(START, OBS1, "wrong_addressee")

# kinds that are not a DefenderCore's to take (the node's Welcome / Leave, the world's inbox)
bad(Welcome(defender_id=0, accepted=False, reason="forged"), WORLD, "wrong_key")
bad(Leave(role="world", sender=0, reason="forged"), WORLD, "wrong_key")
bad(Leave(role="world", sender=1, reason="forged"), WORLD, "sender_key_mismatch")
bad(Hello(defender_id=1, observation_mode="partial", model_digest="", config_digest="", pid=1), TO_WORLD1, "wrong_key")
bad(RoundDone(sender=1, episode=EP, tick=T, round=0, changed=True, path=(0,)), TO_WORLD1, "wrong_key")


def play(inserted):
    """Run SCRIPT with ``inserted`` = {k: [(msg, origin), ...]} delivered before SCRIPT[k];
    return the core and the outputs of each SCRIPT message and of each inserted one."""
    c = core()
    outs, bad_outs = [], []
    for k, (msg, origin) in enumerate(SCRIPT + [(None, None)]):
        for m, o in inserted.get(k, []):
            bad_outs.append(c.handle(m, o))
        if msg is not None:
            outs.append(c.handle(msg, origin))
    return c, outs, bad_outs


def assert_clean(c, outs, bad_outs, reasons):
    assert outs == CLEAN
    assert all(b == [] for b in bad_outs)
    assert c.rejections.by_reason() == dict(sorted(Counter(reasons).items())), c.rejections.last_error
    assert c.plan == (0, 1) and c.phase is DefenderPhase.PLANNED and c.dropped == 0 and c.episode_ended


def test_the_clean_script_gives_the_exact_outputs_with_and_without_origins():
    assert_clean(*play({}), [])
    c = core()
    assert [c.handle(m) for m, _ in SCRIPT] == CLEAN and c.rejections.total == 0


def test_every_reason_in_the_mutations_is_a_known_one():
    used = {m[2] for m in MUTATIONS}
    assert used <= set(REASONS)
    assert len(MUTATIONS) > 100


@pytest.mark.parametrize("i", range(len(MUTATIONS)))
def test_each_mutation_at_every_point_of_its_window_is_dropped_with_its_reason(i):
    msg, origin, reason, first, last = MUTATIONS[i]
    for k in range(first, last + 1):
        assert_clean(*play({k: [(msg, origin)]}), [reason])


def test_property_many_bad_messages_at_random_points_over_many_seeds():
    for seed in range(300):
        rng = np.random.default_rng(seed)
        inserted: dict[int, list] = {}
        reasons = []
        for _ in range(int(rng.integers(1, 12))):
            msg, origin, reason, first, last = MUTATIONS[int(rng.integers(len(MUTATIONS)))]
            if reason == "duplicate":
                continue  # a duplicate's reason depends on what else came first
            k = int(rng.integers(first, last + 1))
            inserted.setdefault(k, []).append((msg, origin))
            reasons.append(reason)
        c, outs, bad_outs = play(inserted)
        assert outs == CLEAN, seed
        assert all(b == [] for b in bad_outs), seed
        assert c.rejections.by_reason() == dict(sorted(Counter(reasons).items())), (seed, c.rejections.last_error)


# ---------------------------------------------------------------- boundaries that are valid


def test_segment_n_minus_1_and_the_largest_ids_and_rounds_are_accepted():
    """The valid edge of each bound: segment n-1 in a shared observation and in our own
    observation, the last defender id of the team alive, bids of round max - 1."""
    c = core()
    c.handle(START, WORLD)
    edge_obs = r(OBS, own_segment=N - 1, own_angle=float(segment_centre(N - 1, N)), defenders=((1, N - 1),))
    out = c.handle(edge_obs, OBS0)
    assert out[0] == PeerOut(SharedObservation(sender=0, episode=EP, tick=T, angle=edge_obs.own_angle, intruders=MINE))
    assert c.rejections.total == 0 and c.phase is DefenderPhase.SHARING
    # intruder 1 is known from our own view; the shared segment n-1 is accepted and changes nothing
    c = core()
    c.handle(START, WORLD)
    c.handle(OBS, OBS0)
    assert c.handle(r(SHARED, intruders=((1, N - 1, 3.0),)), PEER1) == CLEAN[2]
    assert c.rejections.total == 0
    # the team's last id, alive
    start3 = r(START, alive=(0, 1, 2))
    c = core()
    c.handle(start3, WORLD)
    c.handle(r(OBS, alive=(0, 1, 2), defenders=((1, 3), (2, N - 1))), OBS0)
    c.handle(r(SHARED, sender=2), PEER2)
    assert c.rejections.total == 0 and c.decision.shared.keys() == {2}


def test_a_round_at_the_cap_minus_one_is_played_and_the_cap_is_not():
    start = r(START, max_cbba_rounds=2)
    c = core()
    for msg, origin in [(start, WORLD), (OBS, OBS0), (SHARED, PEER1)]:
        c.handle(msg, origin)
    assert c.handle(BIDS0, PEER1) == CLEAN[3]  # round 1 = max - 1 is played at once
    assert c.handle(r(BIDS1, changed=True), PEER1) == CLEAN[4]  # no round 2 although 1 changed: the cap
    assert c.phase is DefenderPhase.ROUND_DONE
    assert c.handle(r(END1, round=2), WORLD) == [] and c.rejections.by_reason() == {"future_round": 1}
    assert c.handle(r(BIDS1, round=2), PEER1) == [] and c.rejections["future_round"] == 2
    assert c.handle(END1, WORLD) == CLEAN[5]


def test_a_tick_within_the_bound_waits_and_one_past_it_is_refused():
    """Peer messages of a later tick are kept for their Observation (a peer may be one
    decision ahead); past MAX_AHEAD_S of simulated time they are refused."""
    from dpdp.agents.defender_core import MAX_AHEAD_S

    ahead = int(MAX_AHEAD_S / START.tick_s)
    c = core()
    c.handle(START, WORLD)
    c.handle(OBS, OBS0)  # tick 5: the bound is 5 + ahead
    assert c.handle(r(SHARED, tick=T + ahead), PEER1) == []
    assert c.rejections.total == 0 and len(c._early) == 1
    assert c.handle(r(SHARED, tick=T + ahead + 1), PEER1) == []
    assert c.rejections.by_reason() == {"future_tick": 1}


# ---------------------------------------------------------------- the attacks, one by one


def test_regression_shared_observation_naming_segment_37_of_36():
    c = core()
    for msg, origin in SCRIPT[:2]:
        c.handle(msg, origin)
    forged = SharedObservation(sender=1, episode=EP, tick=T, angle=HOME, intruders=((1, 37, 3.0),))
    assert c.handle(forged, PEER1) == []
    assert c.rejections.by_reason() == {"segment_out_of_range": 1}
    assert c.handle(SHARED, PEER1) == CLEAN[2]  # the real one still starts the auction


def test_replayed_observations_neither_reset_nor_hang_the_decision():
    c = core()
    outs = []
    for k, (msg, origin) in enumerate(SCRIPT):
        outs.append(c.handle(msg, origin))
        if k >= 1:
            assert c.handle(OBS, OBS0) == []  # the replay of any real observation: once per step
    assert outs == CLEAN and c.rejections.by_reason() == {"duplicate": len(SCRIPT) - 1}


def test_forged_episode_starts_do_not_reset_the_episode():
    c = core()
    outs = []
    forged = [
        r(START, episode=EP + 1),
        r(START, episode=EP + 1000),
        r(START, episode=EP - 1),
        START,
        r(START, run_id="evil"),
        r(START, seed=8),
    ]
    for msg, origin in SCRIPT[:-1]:  # up to the EpisodeEnd
        outs.append(c.handle(msg, origin))
        for f in forged[:-1]:
            c.handle(f, WORLD)
    outs.append(c.handle(*SCRIPT[-1]))
    assert outs == CLEAN
    n = len(SCRIPT) - 1
    assert c.rejections.by_reason() == {
        "duplicate": n,
        "future_episode": n,
        "out_of_turn": n,
        "stale_episode": n,
        "wrong_run": n,
    }
    # after EpisodeEnd the next episode may start, with the run's constants only
    assert c.handle(r(START, episode=EP + 1, seed=8), WORLD) == []
    assert c.rejections["config_mismatch"] == 1 and c.start.episode == EP
    assert c.handle(r(START, episode=EP + 1), WORLD) == [] and c.start.episode == EP + 1
    assert c.phase is DefenderPhase.WAITING and not c.episode_ended


def test_messages_of_the_next_episode_wait_for_its_start_and_stale_ones_are_counted():
    c = core()
    for msg, origin in SCRIPT:
        c.handle(msg, origin)
    nxt = r(SHARED, episode=EP + 1, tick=0)
    assert c.handle(nxt, PEER1) == [] and c.rejections.total == 0  # kept for episode EP + 1
    c.handle(r(START, episode=EP + 1), WORLD)
    out = c.handle(r(OBS, episode=EP + 1, tick=0, time_s=0.0), OBS0)
    assert out == [
        PeerOut(SharedObservation(sender=0, episode=EP + 1, tick=0, angle=HOME, intruders=MINE)),
        PeerOut(
            Bids(
                sender=0,
                episode=EP + 1,
                tick=0,
                round=0,
                task_ids=(0, 1),
                y=(Y0, Y1),
                z=(0, 0),
                s_agents=(0, 1),
                s_times=(0.0, 0.0),
                changed=True,
            )
        ),
    ]
    assert c.rejections.total == 0
    # a peer message kept for a tick whose decision never comes here is counted when ours passes it
    c.handle(r(SHARED, episode=EP + 1, tick=3), PEER1)
    c.handle(r(OBS, episode=EP + 1, tick=7, time_s=0.7), OBS0)
    assert c.rejections.by_reason() == {"stale_tick": 1}


def test_a_flood_of_early_messages_from_one_sender_cannot_crowd_out_another():
    c = core()
    c.handle(r(START, alive=(0, 1, 2)), WORLD)
    for t in range(MAX_EARLY_PER_SENDER + 10):
        c.handle(r(SHARED, tick=T + 1 + t), PEER1)
    assert c.rejections.by_reason() == {"early_overflow": 10}
    assert c.handle(r(SHARED, sender=2, tick=T + 1), PEER2) == [] and c.rejections.total == 10


def test_a_forged_bid_first_is_dropped_if_it_does_not_fit_and_a_real_copy_is_a_duplicate():
    c = core()
    for msg, origin in SCRIPT[:3]:
        c.handle(msg, origin)
    assert c.handle(r(BIDS0, z=(2, -1)), PEER1) == []  # names a dead winner: dropped, not taken
    assert c.handle(BIDS0, PEER1) == CLEAN[3]
    assert c.handle(BIDS0, PEER1) == []  # a replay
    assert c.rejections.by_reason() == {"duplicate": 1, "unknown_defender": 1}


def test_auction_end_only_after_a_round_we_finished():
    c = core()
    for msg, origin in SCRIPT[:2]:
        c.handle(msg, origin)
    assert c.handle(r(END1, round=0), WORLD) == []  # no round played yet (we are sharing)
    c.handle(SHARED, PEER1)  # round 0 is played, bids of 1 awaited
    assert c.handle(r(END1, round=0), WORLD) == [] and c.handle(END1, WORLD) == []
    assert c.rejections.by_reason() == {"future_round": 2, "out_of_turn": 1}
    assert c.handle(BIDS0, PEER1) == CLEAN[3]  # round 0 done, round 1 under way
    assert c.handle(END1, WORLD) == [] and c.rejections["out_of_turn"] == 2
    # the world may end after round 0 although we play round 1: the plan is the path after round 0
    assert c.handle(r(END1, round=0), WORLD) == [] and c.plan == c.decision.paths[0]
    assert c.phase is DefenderPhase.PLANNED
    assert c.handle(r(END1, round=0), WORLD) == [] and c.rejections["duplicate"] == 1
    assert c.handle(END1, WORLD) == [] and c.rejections["out_of_turn"] == 3


def test_bids_of_an_ended_auction_are_late_not_rejected():
    """Bids of an auction that ended here, read after the end (a peer's last round, or
    bids the channel dropped), are counted as late (agents.defender_core module doc, 3)."""
    c = core()
    outs = [c.handle(m, o) for m, o in SCRIPT[:6]]
    assert outs == CLEAN[:6] and c.decision.round == 1
    assert c.handle(r(BIDS1, round=2, s_times=(2.0, 2.0)), PEER1) == []  # this tick, after the end
    assert c.late == 1 and c.rejections.total == 0
    assert c.handle(r(BIDS1, round=3), PEER1) == [] and c.rejections.by_reason() == {"future_round": 1}
    # and after the next decision's observation
    c.handle(r(OBS, tick=T + 1, time_s=0.6), OBS0)
    assert c.handle(r(BIDS1, round=2, s_times=(2.0, 2.0)), PEER1) == [] and c.late == 2
    assert c.handle(r(BIDS1, round=1), PEER1) == [] and c.late == 3  # any bid of an ended auction
    assert c.handle(r(BIDS1, tick=T - 1), PEER1) == [] and c.rejections["stale_tick"] == 1  # not ended here


def test_a_round_goes_on_only_when_the_auction_surely_does():
    """After a round that changed nothing we know of, a defender waits: for AuctionEnd, or
    for a neighbour's bids of the next round (that neighbour changed: it knows), or of this
    round saying its bundle changed."""
    for trigger in (r(BIDS1, round=2, s_times=(2.0, 2.0)), r(BIDS1, changed=True)):
        c = core()
        for m, o in SCRIPT[:4]:
            c.handle(m, o)
        if trigger.round == 2:
            assert c.handle(BIDS1, PEER1) == CLEAN[4] and c.phase is DefenderPhase.ROUND_DONE
            out = c.handle(trigger, PEER1)  # defender 1 plays round 2: so do we (and its bids finish it)
            assert out == [
                my_bids(2, (2.0, 2.0), False),
                WorldOut(RoundDone(sender=0, episode=EP, tick=T, round=2, changed=False, path=(0, 1))),
            ]
        else:
            out = c.handle(trigger, PEER1)  # its bundle changed in round 1: round 2 will come
            assert out == CLEAN[4] + [my_bids(2, (2.0, 2.0), False)]
        assert c.rejections.total == 0


def test_a_round_starts_only_once_every_neighbour_sent_the_last_one_dropped_or_not():
    """Defender 1's bids never reach defender 0 (the channel drops them): 0 finishes each
    round alone but plays the next one only when 1's bids of the last one were heard."""
    cut = r(START, channel=ChannelParams(per_link={"1->0": LinkParams(loss=1.0)}))
    c = core()
    c.handle(cut, WORLD)
    out = c.handle(OBS, OBS0)  # 1's shared observation is dropped: round 0 is played and done at once
    assert [type(o.msg).__name__ for o in out] == ["SharedObservation", "Bids", "RoundDone"]
    assert c.phase is DefenderPhase.ROUND_DONE and c.decision.round == 0
    out = c.handle(BIDS0, PEER1)  # dropped, but heard: round 1 may start (round 0 changed), done at once
    assert [(type(o.msg).__name__, o.msg.round) for o in out] == [("Bids", 1), ("RoundDone", 1)]
    assert c.dropped == 1 and c.decision.round == 1 and c.phase is DefenderPhase.ROUND_DONE
    assert c.handle(r(END1, round=0), WORLD) == [] and c.plan == c.decision.paths[0]


def test_alone_a_defender_stops_after_its_quiet_rounds():
    c = core()
    c.handle(r(START, alive=(0,)), WORLD)
    out = c.handle(r(OBS, alive=(0,), defenders=()), OBS0)
    # round 0 changes (first bids), round 1 does not: the world ends after round 1, so no round 2
    assert [(type(o.msg).__name__, getattr(o.msg, "round", None)) for o in out] == [
        ("SharedObservation", None),
        ("Bids", 0),
        ("RoundDone", 0),
        ("Bids", 1),
        ("RoundDone", 1),
    ]
    assert [o.msg.changed for o in out[2::2]] == [True, False] and c.phase is DefenderPhase.ROUND_DONE


def test_world_kinds_before_any_episode_are_out_of_turn_and_peer_ones_wait():
    c = core()
    for m in (END1, EP_END):
        assert c.handle(m, WORLD) == []
    assert c.rejections.by_reason() == {"out_of_turn": 2}
    assert c.handle(SHARED, PEER1) == [] and c.handle(BIDS0, PEER1) == []
    c.handle(START, WORLD)
    assert c.handle(OBS, OBS0) == CLEAN[1] + CLEAN[2] + CLEAN[3]


def test_nothing_raises_out_of_the_core_even_on_internal_errors():
    class Broken(Present):
        def predict(self, X):
            raise RuntimeError("boom")

    c = DefenderCore(0, Broken(), PAPER)
    c.handle(START)
    assert c.handle(OBS) == [] and c.rejections.by_reason() == {"internal_error": 1}
    assert "boom" in c.rejections.last_error


# ---------------------------------------------------------------- what the decoder already refuses


def _float_paths(value, path=()):
    if isinstance(value, float):
        yield path
    elif isinstance(value, dict):
        for k, v in value.items():
            yield from _float_paths(v, path + (k,))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from _float_paths(v, path + (i,))


def _set(value, path, x):
    if not path:
        return x
    value = dict(value) if isinstance(value, dict) else list(value)
    value[path[0]] = _set(value[path[0]], path[1:], x)
    return value


@pytest.mark.parametrize("kind", sorted(SAMPLES))
def test_non_finite_floats_never_reach_a_core(kind):
    """NaN and infinities are refused by the decoder, in every float field of every
    kind, so the cores never see one; the cores check semantics only."""
    body = to_builtins(SAMPLES[kind])
    paths = list(_float_paths(body))
    for path in paths:
        for x in (math.nan, math.inf, -math.inf):
            data = msgpack.packb({"v": PROTOCOL_VERSION, "k": kind, "b": _set(body, path, x)}, use_bin_type=True)
            with pytest.raises(MalformedMessage):
                decode(data)


def test_a_defender_readmitted_by_the_world_is_a_neighbour_from_its_decision_on():
    """Defender 2 is absent from the episode's start (lost earlier) and readmitted: the world's
    next observation names it alive. Its shared observation may arrive before ours (a peer got
    its Observation first): it is kept, and counts once the observation names it."""
    c = core()
    assert c.handle(START, WORLD) == []
    assert c.handle(r(SHARED, sender=2, intruders=()), PEER2) == []  # kept for the decision to come
    assert c.rejections.by_reason() == {}
    obs = r(OBS, alive=(0, 1, 2), defenders=((1, 3), (2, 30)))
    out = c.handle(obs, OBS0)
    assert [type(o.msg).__name__ for o in out] == ["SharedObservation"]
    bids = c.handle(SHARED, PEER1)  # both neighbours have shared now: the first bids go out
    assert [type(o.msg).__name__ for o in bids] == ["Bids"] and bids[0].msg.s_agents == (0, 1, 2)
    assert c.rejections.by_reason() == {}
    # not readmitted: the kept message is dropped when the observation does not name it
    c = core()
    c.handle(START, WORLD)
    c.handle(r(SHARED, sender=2, intruders=()), PEER2)
    c.handle(OBS, OBS0)
    assert c.rejections.by_reason() == {"unknown_defender": 1}
    # a message of the decision under way from a defender it does not name: dropped at once
    c.handle(r(SHARED, sender=2, intruders=()), PEER2)
    assert c.rejections.by_reason() == {"unknown_defender": 2}


def test_an_auction_end_overtaken_by_the_next_observation_is_late_not_rejected():
    """The world publishes AuctionEnd(t) and at once the Observation of the next decision,
    on two keys a node may read in either order: the observation starts the new decision,
    the AuctionEnd read after it, and bids of t still in flight, are late."""
    c = core()
    for m, o in SCRIPT[:5]:  # round 1 played and done, AuctionEnd(1) not read yet
        c.handle(m, o)
    out = c.handle(r(OBS, tick=T + 1, time_s=0.6), OBS0)
    assert [type(o.msg).__name__ for o in out] == ["SharedObservation"] and c.decision.obs.tick == T + 1
    assert c.handle(END1, WORLD) == [] and c.handle(r(BIDS1, round=2, s_times=(2.0, 2.0)), PEER1) == []
    assert c.late == 2 and c.rejections.total == 0
    assert c.handle(r(END1, tick=T - 1), WORLD) == [] and c.rejections.by_reason() == {"stale_tick": 1}
