"""Seed streams and the seeded channel model."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from dpdp.protocol.channel import NO_FATE, ChannelParams, Fate, LinkParams, link_fate, link_name
from dpdp.protocol.errors import MalformedMessage
from dpdp.protocol.seeds import Stream, seed_sequence, stream

# ---- seeds ---------------------------------------------------------------------------------


def test_stream_ids_are_fixed():
    # Part of the protocol: renumbering changes every result. Never edit these numbers.
    assert {s.name: int(s) for s in Stream} == {
        "SCENARIO": 1,
        "CHANNEL": 2,
        "TRAIN_ORDER": 3,
        "DATASET": 7,
        "FAULTS": 9,
    }


def test_stream_is_seedsequence_with_spawn_key():
    expected = np.random.Generator(np.random.PCG64(np.random.SeedSequence(42, spawn_key=(1, 0))))
    got = stream(42, Stream.SCENARIO, 0)
    assert got.integers(0, 1000, 5).tolist() == expected.integers(0, 1000, 5).tolist()
    # golden values (numpy guarantees SeedSequence + PCG64 stream stability)
    assert stream(42, "SCENARIO", 0).integers(0, 1000, 5).tolist() == [777, 570, 731, 972, 638]
    assert seed_sequence(42, "CHANNEL", 1, 2).spawn_key == (2, 1, 2)


def test_streams_differ_and_repeat():
    a = stream(1, Stream.SCENARIO, 0).random(4)
    assert np.array_equal(a, stream(1, "SCENARIO", 0).random(4))
    for other in (
        stream(1, Stream.SCENARIO, 1),
        stream(1, Stream.FAULTS, 0),
        stream(2, Stream.SCENARIO, 0),
        stream(1, Stream.SCENARIO, 0, 0),
    ):
        assert not np.array_equal(a, other.random(4))


@pytest.mark.parametrize("bad", [(-1,), (True,), (1.0,)])
def test_stream_indices_validated(bad):
    with pytest.raises((ValueError, TypeError)):
        stream(1, Stream.CHANNEL, *bad)
    with pytest.raises((ValueError, TypeError)):
        stream(bad[0], Stream.CHANNEL)
    with pytest.raises(KeyError):
        stream(1, "NOPE")


# ---- channel -------------------------------------------------------------------------------


def test_perfect_channel_never_touches_rng():
    assert link_fate(ChannelParams(), 1, 0, 0, 0, 0, 1) is NO_FATE
    assert NO_FATE == Fate(False, 0, 0.0)


def test_fate_is_the_documented_function_of_the_stream():
    p = ChannelParams(loss=0.5, latency_kind="uniform", latency_rounds=3, latency_ms=10.0, latency_ms_max=20.0)
    for r in range(20):
        u = np.random.Generator(np.random.PCG64(np.random.SeedSequence(42, spawn_key=(2, 0, 5, r, 3, 1)))).random(3)
        f = link_fate(p, 42, 0, 5, r, 3, 1)
        assert f.dropped == (u[0] < 0.5)
        assert f.delay_rounds == math.floor(u[1] * 4)
        assert f.delay_ms == pytest.approx(10.0 + 10.0 * u[2], abs=1e-12)
    # golden
    got = [link_fate(p, 42, 0, 0, r, 0, 1) for r in range(6)]
    assert [(f.dropped, f.delay_rounds) for f in got] == [
        (False, 1),
        (False, 0),
        (False, 2),
        (True, 0),
        (True, 0),
        (False, 1),
    ]
    assert [round(f.delay_ms, 6) for f in got] == [17.870584, 11.891023, 16.29593, 15.47572, 15.648973, 13.231353]


@pytest.mark.parametrize("loss", [0.05, 0.3, 0.5])
def test_drop_frequency_matches_loss(loss):
    p = ChannelParams(loss=loss)
    n = 0
    dropped = 0
    for tick in range(20):
        for rnd in range(10):
            for s in range(5):
                for r in range(5):
                    if s != r:
                        dropped += link_fate(p, 9, 1, tick, rnd, s, r).dropped
                        n += 1
    sd = math.sqrt(n * loss * (1 - loss))
    assert n == 4000
    assert abs(dropped - n * loss) < 5 * sd, (dropped, n * loss, sd)


def test_loss_extremes():
    for k in range(300):
        assert not link_fate(ChannelParams(loss=0.0, latency_kind="fixed", latency_rounds=1), 3, 0, k, 0, 0, 1).dropped
        assert link_fate(ChannelParams(loss=1.0), 3, 0, k, 0, 0, 1).dropped


def test_uniform_round_delay_is_uniform_on_0_to_k():
    p = ChannelParams(latency_kind="uniform", latency_rounds=3)
    counts = [0, 0, 0, 0]
    n = 4000
    for i in range(n):
        counts[link_fate(p, 5, 0, i // 40, i % 40, 1, 2).delay_rounds] += 1
    sd = math.sqrt(n * 0.25 * 0.75)
    assert all(abs(c - n / 4) < 5 * sd for c in counts), counts


def test_uniform_ms_delay_range_and_mean():
    p = ChannelParams(latency_kind="uniform", latency_ms=20.0, latency_ms_max=60.0)
    d = np.array([link_fate(p, 5, 0, i, 0, 1, 2).delay_ms for i in range(3000)])
    assert d.min() >= 20.0 and d.max() <= 60.0
    # uniform on [20, 60]: mean 40, sd 40/sqrt(12) = 11.55; 5 standard errors
    assert abs(d.mean() - 40.0) < 5 * 11.547 / math.sqrt(3000)


def test_fixed_latency():
    p = ChannelParams(latency_kind="fixed", latency_rounds=2, latency_ms=35.0, latency_ms_max=0.0)
    for i in range(50):
        f = link_fate(p, 1, 0, i, 0, 0, 1)
        assert (f.dropped, f.delay_rounds, f.delay_ms) == (False, 2, 35.0)


def test_same_inputs_same_fate_independent_of_call_order():
    p = ChannelParams(loss=0.4, latency_kind="uniform", latency_rounds=2, latency_ms=1.0, latency_ms_max=9.0)
    keys = [(e, t, r, s, q) for e in range(2) for t in range(3) for r in range(3) for s in range(3) for q in range(3)]
    forward = {k: link_fate(p, 77, *k) for k in keys}
    shuffled = keys[:]
    random.Random(0).shuffle(shuffled)
    backward = {k: link_fate(p, 77, *k) for k in shuffled}
    assert forward == backward
    # the direction of a link matters: (s -> q) and (q -> s) are independent draws
    differ = sum(forward[(e, t, r, s, q)] != forward[(e, t, r, q, s)] for (e, t, r, s, q) in keys if s != q)
    assert differ > 20


def test_per_link_override():
    p = ChannelParams(
        loss=0.0, per_link={"2->0": LinkParams(loss=1.0), "0->2": LinkParams(latency_kind="fixed", latency_rounds=4)}
    )
    assert [k for k, _ in p.per_link] == ["0->2", "2->0"]
    assert p.for_link(2, 0).loss == 1.0 and p.for_link(0, 2).latency_rounds == 4
    assert p.for_link(1, 0) == p.default_link == LinkParams()
    for t in range(100):
        assert link_fate(p, 1, 0, t, 0, 2, 0).dropped
        assert not link_fate(p, 1, 0, t, 0, 1, 0).dropped
        assert link_fate(p, 1, 0, t, 0, 0, 2).delay_rounds == 4
    assert link_name(3, 10) == "3->10"


@pytest.mark.parametrize(
    "kwargs",
    [
        {"loss": -0.01},
        {"loss": 1.01},
        {"loss": float("nan")},
        {"latency_kind": "normal"},
        {"latency_rounds": -1},
        {"latency_kind": "uniform", "latency_ms": 5.0, "latency_ms_max": 4.0},
        {"per_link": {"a->b": LinkParams()}},
        {"per_link": {"01->2": LinkParams()}},
        {"per_link": {"1->0\n": LinkParams()}},
        {"per_link": (("2->1", LinkParams()), ("1->2", LinkParams()))},
    ],
)
def test_channel_params_validated(kwargs):
    with pytest.raises(MalformedMessage):
        ChannelParams(**kwargs)


def test_channel_params_hashable_and_equal_from_dict_or_tuple():
    a = ChannelParams(per_link={"1->0": LinkParams(loss=0.5)})
    b = ChannelParams(per_link=(("1->0", LinkParams(loss=0.5)),))
    assert a == b and hash(a) == hash(b)


def test_decoded_channel_params_work_like_constructed_ones():
    from dpdp.protocol.codec import decode, encode
    from dpdp.protocol.messages import EpisodeStart

    p = ChannelParams(loss=0.25, latency_kind="uniform", latency_rounds=2, per_link={"1->0": LinkParams(loss=1.0)})
    start = EpisodeStart(
        run_id="r",
        episode=0,
        seed=5,
        config_digest="",
        n_defenders=2,
        n_segments=8,
        defender_speed=1.0,
        tick_s=0.1,
        channel=p,
        max_cbba_rounds=5,
        timing_mode="lockstep",
        alive=(0, 1),
    )
    q = decode(encode(start)).channel
    assert q == p
    assert q.for_link(1, 0).loss == 1.0 and q.for_link(0, 1) == p.default_link
    fates = [(link_fate(p, 5, 0, t, 1, 0, 1), link_fate(q, 5, 0, t, 1, 0, 1)) for t in range(50)]
    assert all(a == b for a, b in fates)
    assert any(f.dropped for f, _ in fates) and not all(f.dropped for f, _ in fates)


def test_the_largest_delay_bounds_every_fate_and_sets_the_quiet_rounds():
    """``max_delay_rounds``: the largest lock-step delay any link can give (a fixed link its
    k, a uniform one at most its k, none 0), over the default and every override; no fate
    of 2,000 draws exceeds it, and ``quiet_rounds`` is one more."""
    ch = ChannelParams(
        latency_kind="uniform",
        latency_rounds=3,
        per_link={
            "1->0": LinkParams(latency_kind="fixed", latency_rounds=5),
            "2->0": LinkParams(latency_kind="none", latency_rounds=9),
        },
    )
    assert ch.max_delay_rounds == 5 and ch.quiet_rounds == 6
    assert ChannelParams().max_delay_rounds == 0 and ChannelParams().quiet_rounds == 1
    delays = [link_fate(ch, 7, 0, t, r, s, 0).delay_rounds for t in range(50) for r in range(10) for s in (1, 2, 3, 4)]
    assert max(delays) == 5 and all(0 <= d <= ch.max_delay_rounds for d in delays)
    assert {link_fate(ch, 7, 0, t, 0, 3, 0).delay_rounds for t in range(200)} == {0, 1, 2, 3}


# ---- partition -----------------------------------------------------------------------------


def test_a_partition_cuts_both_ways_inside_its_window_and_draws_nothing_else():
    base = ChannelParams(loss=0.4)
    cut = ChannelParams(loss=0.4, partition=(0, 1), partition_from_tick=10, partition_to_tick=20)
    for tick in (9, 10, 19, 20):
        for s, r in [(0, 2), (2, 1), (0, 1), (3, 4)]:
            across = (s in (0, 1)) != (r in (0, 1))
            f = link_fate(cut, 7, 0, tick, 3, s, r)
            if across and 10 <= tick < 20:
                assert f == Fate(True, 0, 0.0)
            else:  # outside the cut: the loss model's own fate, the same draw
                assert f == link_fate(base, 7, 0, tick, 3, s, r)


def test_a_partition_without_end_lasts_the_episode():
    cut = ChannelParams(partition=(2,), partition_from_tick=0)
    assert link_fate(cut, 1, 0, 10**6, 0, 2, 0).dropped and link_fate(cut, 1, 0, 10**6, 0, 0, 2).dropped
    assert link_fate(cut, 1, 0, 10**6, 0, 0, 1) == NO_FATE


@pytest.mark.parametrize(
    "kw, field",
    [
        ({"partition": (1, 0)}, "partition"),
        ({"partition": (1, 1)}, "partition"),
        ({"partition": (0,), "partition_from_tick": 5, "partition_to_tick": 4}, "partition_to_tick"),
    ],
)
def test_a_bad_partition_is_refused(kw, field):
    with pytest.raises(MalformedMessage, match=field):
        ChannelParams(**kw)
