"""WorldCore against hostile input, h11-style: scripted defenders drive whole episodes
(RoundDone of every alive defender per round, the quiet one naming its plan, then time), and before
every defender message a set of mutations of it is delivered first: every field to its
boundary and past it, wrong keys, wrong kinds, duplicates, out-of-turn kinds. Each bad
message must return nothing and be counted under its exact reason; the outputs of the
real messages and the episode record must equal the clean run's; nothing may raise.
"""

from __future__ import annotations

import dataclasses
from collections import Counter

import numpy as np
import pytest

from dpdp.protocol import keys
from dpdp.protocol.channel import ChannelParams
from dpdp.protocol.messages import Bids, Hello, Leave, Observation, RoundDone, SharedObservation
from dpdp.protocol.rejections import REASONS
from dpdp.worldsim.params import WorldParams
from dpdp.worldsim.scenario import episode_scenario
from dpdp.worldsim.world_core import EpisodeConfig, KillRequest, WorldCore, WorldPhase

RUN, EP, BIG = "w", 2, 2**64 - 1


def to_world(i):
    return keys.parse_key(keys.to_world_key(RUN, i))


WORLD = keys.parse_key(keys.world_key(RUN))


def peer(i):
    return keys.parse_key(keys.peer_key(RUN, i))


def obs_key(i):
    return keys.parse_key(keys.obs_key(RUN, i))


def scenario(seed, n_def=3):
    return episode_scenario(dataclasses.replace(WorldParams(), n_defenders=n_def), seed, 0)


def config(**kw):
    return EpisodeConfig(run_id=RUN, episode=EP, seed=1, **kw)


def next_message(w: WorldCore):
    """The next message a scripted defender sends: every defender changes in round 0 only;
    the even ones report round 0 (``changed``: an older or outside defender may; its path
    empty), then every one reports round 1 (quiet, as protocol v4 defenders do), naming its
    plan (auction ids dealt round-robin), which the world flies at once (v5)."""
    d = w.decision
    for k, who in ((0, [i for i in w.alive if i % 2 == 0]), (1, w.alive)):
        i = next((i for i in who if i not in d.done.get(k, {})), None)
        if i is not None:
            path = d.auction_ids[w.alive.index(i) :: len(w.alive)] if k == 1 else ()
            return RoundDone(sender=i, episode=EP, tick=d.tick, round=k, changed=k == 0, path=path)
    raise AssertionError("the world should have ended the auction")


def play(sc, cfg, mutate=None):
    """Run one episode; ``mutate(msg, world)`` gives (bad message, origin, reason) to deliver
    before the real ``msg``. Returns the world, the outputs of every real call, the bad
    messages' outputs and the reasons expected."""
    w = WorldCore(sc, cfg)
    outs, bad_outs, reasons = [w.start()], [], []
    while not w.ended:
        if w.phase is WorldPhase.AUCTION:
            msg = next_message(w)
            for bad, origin, reason in mutate(msg, w) if mutate else []:
                bad_outs.append(w.handle(bad, origin))
                reasons.append(reason)
            outs.append(w.handle(msg, to_world(msg.sender)))
            continue
        out = w.step()
        outs.append(out)
        for o in out:
            if isinstance(o, KillRequest):
                outs.append(w.defender_lost(o.defender))
    return w, outs, bad_outs, reasons


def mutations(msg, w: WorldCore):
    """Every mutation of ``msg`` (the next real message) that ``w`` must drop, with its reason."""
    d, n, i = w.decision, w.scenario.n_defenders, msg.sender
    r = dataclasses.replace
    out = [
        (r(msg, episode=EP - 1), to_world(i), "stale_episode"),
        (r(msg, episode=EP + 1), to_world(i), "future_episode"),
        (r(msg, episode=BIG), to_world(i), "future_episode"),
        (r(msg, sender=n), to_world(n), "unknown_defender"),
        (r(msg, sender=10**6), to_world(10**6), "unknown_defender"),
        (r(msg, tick=d.tick + 1), to_world(i), "future_tick"),
        (r(msg, tick=BIG), to_world(i), "future_tick"),
        (msg, to_world(i + 1), "sender_key_mismatch"),
        (msg, WORLD, "wrong_key"),
        (msg, peer(i), "wrong_key"),
        (msg, obs_key(i), "wrong_key"),
        (
            Hello(defender_id=i, observation_mode="partial", model_digest="", config_digest="", pid=1),
            to_world(i),
            "wrong_key",
        ),
        (Leave(role="defender", sender=i, reason="x"), to_world(i), "wrong_key"),
        (Leave(role="world", sender=0, reason="x"), to_world(i), "wrong_key"),
        (
            Bids(
                sender=i,
                episode=EP,
                tick=d.tick,
                round=0,
                task_ids=(),
                y=(),
                z=(),
                s_agents=(i,),
                s_times=(0.0,),
                changed=False,
            ),
            to_world(i),
            "wrong_key",
        ),
        (SharedObservation(sender=i, episode=EP, tick=d.tick, angle=0.0, intruders=()), to_world(i), "wrong_key"),
        (
            Observation(
                episode=EP,
                tick=d.tick,
                time_s=0.0,
                defender_id=i,
                own_angle=0.0,
                own_segment=0,
                defenders=(),
                intruders=(),
                auction_ids=(),
                alive=(i,),
            ),
            to_world(i),
            "wrong_key",
        ),
    ]
    if d.tick > 0:
        out.append((r(msg, tick=d.tick - 1), to_world(i), "stale_tick"))
    dead = [j for j in range(n) if j not in w.alive]
    for j in dead:
        out.append((r(msg, sender=j), to_world(j), "unknown_defender"))
    out += [
        (r(msg, round=w.config.max_cbba_rounds), to_world(i), "future_round"),
        (r(msg, round=BIG), to_world(i), "future_round"),
        (r(msg, path=msg.path + (w.scenario.n_intruders,)), to_world(i), "unknown_intruder"),
        (r(msg, path=(10**6,)), to_world(i), "unknown_intruder"),
    ]  # the largest id the wire carries
    gone = [j for j in range(w.scenario.n_intruders) if j not in set(d.auction_ids)]
    if gone:  # an intruder no longer in play (captured or arrived) is not in this auction
        out.append((r(msg, path=(gone[0],)), to_world(i), "unknown_intruder"))
    for j, changed in d.done.get(msg.round, {}).items():  # one RoundDone per defender and round
        out.append((r(msg, sender=j, changed=not changed), to_world(j), "duplicate"))
    return out


CASES = [
    (0, {}),
    (5, {"kills": ((1, 0.45),)}),
    (9, {"replan_s": 0.5, "round_s": 0.2}),
    (11, {"timing_mode": "realtime"}),
]


@pytest.mark.parametrize("seed, kw", CASES)
def test_every_mutation_before_every_defender_message_is_dropped_with_its_reason(seed, kw):
    sc, cfg = scenario(seed), config(**kw)
    clean, clean_outs, _, _ = play(sc, cfg)
    assert clean.rejections.total == 0 and len(clean.record.decisions) >= 2
    w, outs, bad_outs, reasons = play(sc, cfg, mutations)
    assert outs == clean_outs
    assert all(b == [] for b in bad_outs)
    assert w.record.digest() == clean.record.digest() and w.success == clean.success
    assert w.rejections.by_reason() == dict(sorted(Counter(reasons).items())), w.rejections.last_error
    assert set(reasons) <= set(REASONS) and "internal_error" not in reasons
    assert len(reasons) > 500


def test_property_random_mutations_over_many_seeds():
    for seed in range(40):
        rng = np.random.default_rng(seed)
        sc = scenario(100 + seed, n_def=int(rng.integers(1, 6)))
        kw = {"kills": ((0, float(rng.uniform(0.1, 2.0))),)} if rng.random() < 0.3 else {}
        cfg = config(replan_s=float(rng.choice([0.0, 0.5, 1.0])), **kw)
        clean, clean_outs, _, _ = play(sc, cfg)

        def pick(msg, w):
            options = mutations(msg, w)
            return [options[int(k)] for k in rng.integers(len(options), size=int(rng.integers(0, 3)))]

        w, outs, bad_outs, reasons = play(sc, cfg, pick)
        assert outs == clean_outs, seed
        assert all(b == [] for b in bad_outs), seed
        assert w.record.digest() == clean.record.digest(), seed
        assert w.rejections.by_reason() == dict(sorted(Counter(reasons).items())), (seed, w.rejections.last_error)


def test_plans_at_the_edge_are_accepted():
    """The valid edge: an empty plan, and a plan holding the largest intruder id in play,
    each the path of a quiet RoundDone: the world flies them as the auction ends."""
    sc, cfg = scenario(3), config()
    w = WorldCore(sc, cfg)
    w.start()
    top = max(w.decision.auction_ids)
    for i in w.alive:
        w.handle(
            RoundDone(sender=i, episode=EP, tick=0, round=0, changed=False, path=(top,) if i == 0 else ()), to_world(i)
        )
    assert w.rejections.total == 0 and w.phase is WorldPhase.FLYING
    assert w.record.plans == {i: (top,) if i == 0 else () for i in w.alive}


def test_a_forged_round_done_cannot_end_a_round_twice_or_for_the_dead():
    sc, cfg = scenario(4), config()
    w = WorldCore(sc, cfg)
    w.start()
    w.handle(_done(0, 0, changed=True), to_world(0))
    w.handle(_done(0, 0, changed=False), to_world(0))  # first one stands
    assert w.decision.done == {0: {0: True}} and w.rejections.by_reason() == {"duplicate": 1}
    w.defender_lost(1)
    w.handle(_done(1, 0), to_world(1))
    assert w.rejections["unknown_defender"] == 1


def _done(i, rnd, changed=False, tick=0):
    return RoundDone(sender=i, episode=EP, tick=tick, round=rnd, changed=changed, path=())


def test_the_earliest_round_the_reports_allow_ends_the_auction_in_any_order_and_later_rounds_are_late():
    """Defenders pace the rounds and report the quiet ones (docs/protocol.md §6.2, v4):
    reports come in any order; one with ``changed`` rules its round out; the earliest
    round quiet for every alive defender ends the auction, whether or not its earlier
    rounds were reported; RoundDones of rounds played after the end are late (counted,
    not rejected); an earlier round heard after the end is out of turn."""
    w = WorldCore(scenario(4), config())
    w.start()
    team = w.alive
    assert w.handle(_done(team[0], 1), to_world(team[0])) == []  # a later round first
    for i in team[1:]:
        assert w.handle(_done(i, 0, changed=True), to_world(i)) == []  # round 0 is ruled out
    outs = [w.handle(_done(i, 1), to_world(i)) for i in team[1:]]
    assert outs[:-1] == [[]] * (len(team) - 2)  # round 1 ends it once every defender said so
    assert [type(o.msg).__name__ for o in outs[-1]] == ["AuctionEnd"] and outs[-1][0].msg.round == 1
    assert w.record.decisions == [(0, 2)] and w.phase is WorldPhase.FLYING
    for i in team:
        assert w.handle(_done(i, 2), to_world(i)) == []
    assert w.late == len(team) and w.rejections.total == 0
    w.handle(_done(team[0], 0, changed=True), to_world(team[0]))
    w.handle(_done(team[0], 1), to_world(team[0]))
    assert w.rejections.by_reason() == {"duplicate": 1, "out_of_turn": 1}


def test_with_two_quiet_rounds_needed_a_quiet_round_after_a_changed_one_does_not_end_it():
    """quiet_rounds = 2 (a link delayed by a round): the auction ends after the first round
    that closes two quiet rounds in a row for everyone, counted from round 0 (which
    changes, so it is never reported)."""
    w = WorldCore(scenario(4), config(channel=ChannelParams(latency_kind="fixed", latency_rounds=1)))
    assert w.config.quiet_rounds == 2
    w.start()
    for rnd in (1, 2):
        outs = [w.handle(_done(i, rnd), to_world(i)) for i in w.alive]
        assert all(o == [] for o in outs[:-1])
        assert (outs[-1] == []) == (rnd == 1)
    assert w.record.decisions == [(0, 3)] and w.rejections.total == 0


def test_at_the_cap_every_report_ends_the_auction_changed_or_not():
    w = WorldCore(scenario(4), config(max_cbba_rounds=3))
    w.start()
    outs = [w.handle(_done(i, 2, changed=True), to_world(i)) for i in w.alive]
    assert all(o == [] for o in outs[:-1]) and outs[-1][0].msg.round == 2
    assert w.record.decisions == [(0, 3)] and w.rejections.total == 0


def test_nothing_raises_out_of_the_world_core():
    sc, cfg = scenario(2), config()
    w = WorldCore(sc, cfg)
    w.start()

    def boom():
        raise RuntimeError("boom")

    w._maybe_end_auction = boom  # a bug past the checks: counted, not raised
    w.handle(_done(0, 0))
    assert w.rejections.by_reason() == {"internal_error": 1} and "boom" in w.rejections.last_error
