"""DefenderCore on scripted message lists: exact outputs, phases and counters.

Two defenders on the 36-segment circle. Defender 0 sits at the centre of segment 0 and
sees intruder 0 (segment 1, arriving in 2 s) and intruder 1 (segment 4, in 3 s); defender
1 sits in segment 3. The stand-in network labels every observed zone that holds an
intruder. Under the paper's pipeline (alpha = 0) defender 0 bids B - arc for each task,
warped: task 0 from its start, 10 - arc(0, 1); task 1 after task 0, min(10 - arc(1, 4),
that bid). Under the priority pipeline it bids bonus * p + 2 pi - d - urgency * t.
"""

import dataclasses

import numpy as np
import pytest

from dpdp.agents.defender_core import (
    SHARE_ROUND,
    DecisionSettings,
    DefenderCore,
    DefenderPhase,
    DefenderSettings,
    PeerOut,
    WorldOut,
)
from dpdp.protocol.channel import ChannelParams, LinkParams
from dpdp.protocol.geometry import arc_between, segment_centre
from dpdp.protocol.messages import AuctionEnd, Bids, EpisodeStart, Observation, RoundDone, SharedObservation

N = 36
SPEED = 1.1
HOME = float(segment_centre(0, N))
MINE = ((0, 1, 2.0), (1, 4, 3.0))


class Present:
    """Labels every observed zone whose intruder channel spikes; its confidence is 0.8 there."""

    def predict(self, X):
        return (~np.isnan(X[:, 15:])).astype(np.uint8)

    def predict_proba(self, X):
        return 0.8 * self.predict(X)


PAPER = DefenderSettings(decision=DecisionSettings(pipeline="paper", alpha=0.0))


def start(channel=ChannelParams(), alive=(0, 1)):
    return EpisodeStart(
        run_id="t",
        episode=0,
        seed=7,
        config_digest="",
        n_defenders=2,
        n_segments=N,
        defender_speed=SPEED,
        tick_s=0.1,
        channel=channel,
        max_cbba_rounds=100,
        timing_mode="lockstep",
        alive=alive,
    )


def observation(tick=0, alive=(0, 1)):
    return Observation(
        episode=0,
        tick=tick,
        time_s=0.1 * tick,
        defender_id=0,
        own_angle=HOME,
        own_segment=0,
        defenders=((1, 3),) if 1 in alive else (),
        intruders=MINE,
        auction_ids=(0, 1),
        alive=alive,
    )


def peer_bids(rnd=0, tick=0, y=(0.0, 0.0), z=(-1, -1), s=(0.0, 0.0)):
    return Bids(
        sender=1, episode=0, tick=tick, round=rnd, task_ids=(0, 1), y=y, z=z, s_agents=(0, 1), s_times=s, changed=False
    )


def shared(tick=0):
    return SharedObservation(sender=1, episode=0, tick=tick, angle=HOME, intruders=((1, 4, 3.0),))


Y0 = 10.0 - float(arc_between(0, 1, N))
Y1 = min(10.0 - float(arc_between(1, 4, N)), Y0)


def my_bids(rnd, s_times, changed):
    return PeerOut(
        Bids(
            sender=0,
            episode=0,
            tick=0,
            round=rnd,
            task_ids=(0, 1),
            y=(Y0, Y1),
            z=(0, 0),
            s_agents=(0, 1),
            s_times=s_times,
            changed=changed,
        )
    )


def test_one_decision_step_by_step():
    core = DefenderCore(0, Present(), PAPER)
    assert core.phase is DefenderPhase.IDLE
    assert core.handle(start()) == [] and core.phase is DefenderPhase.WAITING
    out = core.handle(observation())
    assert out == [PeerOut(SharedObservation(sender=0, episode=0, tick=0, angle=HOME, intruders=MINE))]
    assert core.phase is DefenderPhase.SHARING
    np.testing.assert_array_equal(core.labels, [0] * 8 + [1, 0, 0, 1, 0, 0, 0])  # zones 8 and 11
    out = core.handle(shared())
    assert out == [my_bids(0, (0.0, 0.0), True)] and core.phase is DefenderPhase.BIDDING
    out = core.handle(peer_bids())  # round 0 done: report it and play round 1 at once
    assert out == [
        WorldOut(RoundDone(sender=0, episode=0, tick=0, round=0, changed=True, path=(0, 1))),
        my_bids(1, (1.0, 1.0), False),
    ]
    assert core.phase is DefenderPhase.BIDDING and core.decision.round == 1
    assert core.handle(peer_bids(rnd=1, y=(Y0, Y1), z=(0, 0), s=(1.0, 1.0))) == [
        WorldOut(RoundDone(sender=0, episode=0, tick=0, round=1, changed=False, path=(0, 1)))
    ]  # nothing changed: wait
    assert core.decision.paths == {0: (0, 1), 1: (0, 1)}
    assert core.handle(AuctionEnd(episode=0, tick=0, round=1)) == []  # the world has the plan from round 1
    assert core.phase is DefenderPhase.PLANNED and core.plan == (0, 1)
    assert core.ignored == 0 and core.dropped == 0


def test_early_messages_are_replayed_in_order_after_our_observation():
    core = DefenderCore(0, Present(), PAPER)
    # a whole episode's first messages overtake our EpisodeStart and our Observation
    assert core.handle(shared()) == [] and core.handle(peer_bids()) == []
    assert core.handle(start()) == []
    out = core.handle(observation())
    assert out == [
        PeerOut(SharedObservation(sender=0, episode=0, tick=0, angle=HOME, intruders=MINE)),
        my_bids(0, (0.0, 0.0), True),
        WorldOut(RoundDone(sender=0, episode=0, tick=0, round=0, changed=True, path=(0, 1))),
        my_bids(1, (1.0, 1.0), False),
    ]
    assert core.ignored == 0


def test_a_shared_observation_the_channel_drops_is_not_waited_for():
    cut = ChannelParams(per_link={"1->0": LinkParams(loss=1.0)})
    core = DefenderCore(0, Present(), PAPER)
    core.handle(start(cut))
    out = core.handle(observation())
    # nothing from defender 1 survives the channel: bid at once and finish round 0 alone
    assert out == [
        PeerOut(SharedObservation(sender=0, episode=0, tick=0, angle=HOME, intruders=MINE)),
        my_bids(0, (0.0, 0.0), True),
        WorldOut(RoundDone(sender=0, episode=0, tick=0, round=0, changed=True, path=(0, 1))),
    ]
    assert core.decision.expect_shared == frozenset()
    assert core.handle(shared()) == []
    # its round-0 bids are dropped too, but heard: defender 1 has played round 0, so round 1 may start
    assert core.handle(peer_bids()) == [
        PeerOut(
            Bids(
                sender=0,
                episode=0,
                tick=0,
                round=1,
                task_ids=(0, 1),
                y=(Y0, Y1),
                z=(0, 0),
                s_agents=(0, 1),
                s_times=(1.0, 0.0),
                changed=False,
            )
        ),
        WorldOut(RoundDone(sender=0, episode=0, tick=0, round=1, changed=False, path=(0, 1))),
    ]
    assert core.dropped == 2 and core.ignored == 0


def test_stale_and_out_of_turn_messages_are_ignored_and_counted():
    core = DefenderCore(0, Present(), PAPER)
    core.handle(start())
    core.handle(observation(tick=5))
    assert core.handle(shared(tick=4)) == []  # an earlier decision
    assert core.handle(AuctionEnd(episode=0, tick=5, round=0)) == []  # no round 0 played yet
    assert core.handle(AuctionEnd(episode=0, tick=3, round=1)) == []
    assert core.ignored == 3 and core.phase is DefenderPhase.SHARING
    other = Observation(
        episode=0,
        tick=5,
        time_s=0.5,
        defender_id=1,
        own_angle=0.6,
        own_segment=3,
        defenders=(),
        intruders=(),
        auction_ids=(0, 1),
        alive=(0, 1),
    )
    assert core.handle(other) == [] and core.ignored == 4  # addressed to defender 1


def test_after_a_lost_peer_the_survivor_decides_alone():
    core = DefenderCore(0, Present(), PAPER)
    core.handle(start())
    core.handle(observation())
    out = core.handle(observation(tick=21, alive=(0,)))
    # alone it knows the world's verdict: round 1 changes nothing, so it ends after round 1
    assert out == [
        PeerOut(SharedObservation(sender=0, episode=0, tick=21, angle=HOME, intruders=MINE)),
        PeerOut(
            Bids(
                sender=0,
                episode=0,
                tick=21,
                round=0,
                task_ids=(0, 1),
                y=(Y0, Y1),
                z=(0, 0),
                s_agents=(0,),
                s_times=(0.0,),
                changed=True,
            )
        ),
        WorldOut(RoundDone(sender=0, episode=0, tick=21, round=0, changed=True, path=(0, 1))),
        PeerOut(
            Bids(
                sender=0,
                episode=0,
                tick=21,
                round=1,
                task_ids=(0, 1),
                y=(Y0, Y1),
                z=(0, 0),
                s_agents=(0,),
                s_times=(1.0,),
                changed=False,
            )
        ),
        WorldOut(RoundDone(sender=0, episode=0, tick=21, round=1, changed=False, path=(0, 1))),
    ]
    # the lost peer's late messages are not from a neighbour any more
    assert core.handle(peer_bids(tick=21)) == [] and core.ignored == 1


def test_the_fates_of_shared_observations_use_their_own_channel_slot():
    from dpdp.protocol.channel import link_fate

    lossy = ChannelParams(loss=0.5)
    seen = set()
    for seed in range(20):
        core = DefenderCore(0, Present(), PAPER)  # one run per seed (a run's seed never changes)
        core.handle(dataclasses.replace(start(lossy), seed=seed))
        core.handle(observation())
        dropped = link_fate(lossy, seed, 0, 0, SHARE_ROUND, 1, 0).dropped
        assert core.decision.expect_shared == (frozenset() if dropped else frozenset({1}))
        seen.add(dropped)
    assert seen == {True, False}


def test_settings_are_checked():
    from dpdp.protocol.errors import ConfigError

    with pytest.raises(ConfigError, match="pipeline"):
        DecisionSettings(pipeline="best")
    with pytest.raises(ConfigError, match="urgency: must be >= 0"):
        DecisionSettings(urgency=-1.0)


def test_priority_pipeline_bids_on_every_known_intruder_with_its_confidence():
    """Defender 0 also bids on intruder 2, known only from defender 1's shared observation
    (segment 6, 4 s), with no bonus (outside its view); its first leg starts mid-segment."""
    settings = DefenderSettings(decision=DecisionSettings(bonus=2.0, urgency=3.0, confidence="soft", alpha=0.0))
    core = DefenderCore(0, Present(), settings)
    core.handle(start())
    angle = HOME + 0.02
    obs = Observation(
        episode=0,
        tick=0,
        time_s=0.0,
        defender_id=0,
        own_angle=angle,
        own_segment=0,
        defenders=((1, 3),),
        intruders=MINE,
        auction_ids=(0, 1, 2),
        alive=(0, 1),
    )
    core.handle(obs)
    out = core.handle(SharedObservation(sender=1, episode=0, tick=0, angle=HOME, intruders=((2, 6, 4.0),)))
    (bids,) = [o.msg for o in out]

    def value(p, seg, t):
        d = abs(float(segment_centre(seg, N)) - angle)
        return 2.0 * p + 2 * np.pi - d - 3.0 * t

    assert bids.task_ids == (0, 1, 2) and bids.z == (0, 0, 0)
    np.testing.assert_allclose(bids.y, [value(0.8, 1, 2.0), value(0.8, 4, 3.0), value(0.0, 6, 4.0)])
    np.testing.assert_allclose(core.labels, 0.8 * np.array([0] * 8 + [1, 0, 0, 1, 0, 0, 0]))


def test_messages_that_do_not_fit_the_episode_are_ignored_not_fatal():
    """Valid on the wire, wrong for this episode: a segment off the circle, a winner outside
    the team, an observation that leaves us out. Each is counted; nothing raises."""
    core = DefenderCore(0, Present(), PAPER)
    core.handle(start())
    bad_obs = [
        Observation(
            episode=0,
            tick=0,
            time_s=0.0,
            defender_id=0,
            own_angle=HOME,
            own_segment=36,
            defenders=(),
            intruders=(),
            auction_ids=(),
            alive=(0, 1),
        ),
        Observation(
            episode=0,
            tick=0,
            time_s=0.0,
            defender_id=0,
            own_angle=HOME,
            own_segment=0,
            defenders=(),
            intruders=((0, 40, 1.0),),
            auction_ids=(0,),
            alive=(0, 1),
        ),
        Observation(
            episode=0,
            tick=0,
            time_s=0.0,
            defender_id=0,
            own_angle=HOME,
            own_segment=0,
            defenders=(),
            intruders=(),
            auction_ids=(),
            alive=(1,),
        ),
        Observation(
            episode=0,
            tick=0,
            time_s=0.0,
            defender_id=0,
            own_angle=HOME,
            own_segment=0,
            defenders=((7, 3),),
            intruders=(),
            auction_ids=(),
            alive=(0, 1, 7),
        ),
    ]
    for obs in bad_obs:
        assert core.handle(obs) == []
    assert core.ignored == 4 and core.decision is None
    core.handle(observation())
    assert core.handle(SharedObservation(sender=1, episode=0, tick=0, angle=HOME, intruders=((1, 99, 3.0),))) == []
    core.handle(shared())
    assert core.handle(peer_bids(z=(5, -1))) == []  # defender 5 is not in this run
    assert core.ignored == 6 and core.phase is DefenderPhase.BIDDING
    assert core.handle(peer_bids()) == [
        WorldOut(RoundDone(sender=0, episode=0, tick=0, round=0, changed=True, path=(0, 1))),
        my_bids(1, (1.0, 1.0), False),
    ]


def test_a_catch_up_start_starts_its_episode_from_any_earlier_one():
    """The world readmits us (DefenderCore.catch_up): the episode under way (not ended,
    EpisodeEnds missed) gives way to the catch-up's, two episodes later; the Observation
    of that episode kept early (it overtook the start) is replayed; a catch-up of the
    episode we play changes nothing; a stale one or another run's is rejected."""
    import dataclasses

    core = DefenderCore(0, Present(), PAPER, run_id="t")
    core.handle(start())
    core.handle(observation())
    assert core.phase is DefenderPhase.SHARING and core.start.episode == 0
    later = dataclasses.replace(start(), episode=2)
    assert core.vet_start(later) == "future_episode" and core.vet_catch_up(later) is None
    assert core.vet_catch_up(start()) == "duplicate" and core.catch_up(start()) == []
    assert core.start.episode == 0 and core.phase is DefenderPhase.SHARING and core.ignored == 0
    assert core.handle(dataclasses.replace(observation(tick=3), episode=1)) == []  # the next episode's: kept
    out = core.catch_up(dataclasses.replace(start(), episode=1))
    assert out == [
        PeerOut(SharedObservation(sender=0, episode=1, tick=3, angle=HOME, intruders=MINE))
    ]  # kept one replayed
    assert core.start.episode == 1 and core.phase is DefenderPhase.SHARING
    assert core.decision.obs.tick == 3 and core.decision.obs.episode == 1
    assert core.catch_up(dataclasses.replace(start(), episode=0)) == [] and core.rejections["stale_episode"] == 1
    assert core.catch_up(dataclasses.replace(later, run_id="other")) == [] and core.rejections["wrong_run"] == 1
    assert core.catch_up(dataclasses.replace(later, seed=8)) == [] and core.rejections["config_mismatch"] == 1
    assert core.catch_up(later) == [] and core.start.episode == 2 and core.phase is DefenderPhase.WAITING
    assert core.decision is None and not core.episode_ended and core.ignored == 3


def test_the_hybrid_prior_is_the_chain_on_the_pooled_view():
    """Defender 0 in segment 10 sees intruder 3 (segment 12, in 1 s); its teammate, out of
    view in segment 30, tells it of intruder 5 (segment 19, in 3 s), out of its view. On
    the pooled view the expert gives defender 0 both (2 + 7 segments, the second leg 1.11
    s of a 2 s budget) rather than 3 alone and 5 to the teammate (2 + 11 segments). Told
    nothing new, the prior stays its labels' plan: 3 alone (5 is not in its view)."""
    from dpdp.agents.local_expert import LocalExpert

    here = float(segment_centre(10, N))
    obs = dataclasses.replace(
        observation(), own_angle=here, own_segment=10, defenders=(), intruders=((3, 12, 1.0),), auction_ids=(3, 5)
    )
    hybrid = DefenderSettings(decision=DecisionSettings(pipeline="hybrid"))
    plans = {}
    for told in [((5, 19, 3.0),), ()]:
        core = DefenderCore(0, LocalExpert(N, 15, SPEED), hybrid)
        core.handle(start())
        core.handle(obs)
        core.handle(SharedObservation(sender=1, episode=0, tick=0, angle=float(segment_centre(30, N)), intruders=told))
        plans[told] = core.decision.local_plan
    assert plans == {((5, 19, 3.0),): (3, 5), (): (3,)}
