"""In-process == in-memory bus == Zenoh processes, lock-step, same seed, with and without faults.

The three drivers run the same cores; the lock-step protocol makes the world's per-tick
digests a pure function of (seed, config, model). On failure the first tick that differs
is reported.
"""

from __future__ import annotations

import pytest
from swarm_helpers import first_difference, inmemory, inprocess, swarm_run, unique_run_id

from dpdp.agents.node import NodeSettings
from dpdp.protocol.channel import ChannelParams
from dpdp.worldsim.world_core import EpisodeConfig

N, E, SEED = 3, 2, 11
CHANNELS = {
    "perfect": (ChannelParams(), []),
    "lossy": (
        ChannelParams(loss=0.25, latency_kind="uniform", latency_rounds=2),
        ["--loss", "0.25", "--latency-rounds", "2", "--latency-kind", "uniform"],
    ),
}


def _assert_same(ref: list[dict], got: list[dict], what: str) -> None:
    assert len(got) == len(ref), f"{what}: {len(got)} episodes, expected {len(ref)}"
    for e, (a, b) in enumerate(zip(ref, got)):
        diff = first_difference(a["tick_digests"], b["tick_digests"])
        assert diff is None, f"{what}, episode {e}: first difference at {diff}"
        assert b["record_digest"] == a["record_digest"], f"{what}, episode {e}: record digests differ"
        assert b["success"] == a["success"]


@pytest.mark.parametrize("name", sorted(CHANNELS))
def test_inprocess_equals_inmemory_bus_equals_zenoh_processes(name, tiny_models, tmp_path):
    channel, flags = CHANNELS[name]
    run_id = unique_run_id(f"eq-{name}")
    cfg = EpisodeConfig(run_id=run_id, seed=SEED, channel=channel)
    ref = inprocess(N, E, tiny_models["partial"], cfg)
    assert all(len(r["tick_digests"]) > 10 for r in ref)

    mem, stats = inmemory(N, E, tiny_models["partial"], cfg)
    _assert_same(ref, mem, "in-memory bus")
    assert all(s.invalid == 0 and s.episodes == E and s.exit_reason.startswith("world left") for s in stats)
    assert all(s.direct == 0 for s in stats)  # an in-memory bus delivers in the loop
    if name == "lossy":
        assert sum(s.dropped for s in stats) > 0  # the channel model really dropped peer messages
    else:
        assert sum(s.dropped for s in stats) == 0

    summary = swarm_run(
        tmp_path,
        tiny_models["partial"],
        run_id,
        "--defenders",
        str(N),
        "--episodes",
        str(E),
        "--seed",
        str(SEED),
        *flags,
    )
    import json

    recs = json.loads((tmp_path / run_id / "results.json").read_text())
    _assert_same(ref, recs, "Zenoh processes")
    assert summary["success"] == [r["success"] for r in ref]
    assert all(code == 0 for code in summary["defender_exit_codes"].values())
    assert all(s is not None and s["invalid"] == 0 and s["episodes"] == E for s in summary["defender_stats"].values())
    # lock-step peer messages are handled on Zenoh's callback thread (agents.node, module doc, 2)
    assert all(0 < s["direct"] < s["handled"] for s in summary["defender_stats"].values())


def test_first_difference_names_the_tick():
    assert first_difference(["a", "b", "c"], ["a", "b", "c"]) is None
    assert first_difference(["a", "b", "c"], ["a", "x", "c"]) == "tick 1: b != x"
    assert first_difference(["a", "b"], ["a", "b", "c"]).startswith("lengths differ: 2 vs 3")


def test_round_s_latency_of_a_swarm_equals_the_inprocess_run(tiny_models, tmp_path):
    """``dpdp swarm --round-s 0.2`` reaches the world's EpisodeConfig: the lock-step swarm
    equals the in-process run with ``EpisodeConfig(round_s=0.2)``, which differs from round_s=0."""
    import json

    run_id = unique_run_id("rounds")
    ref = inprocess(N, 1, tiny_models["partial"], EpisodeConfig(run_id=run_id, seed=SEED, round_s=0.2))
    ref0 = inprocess(N, 1, tiny_models["partial"], EpisodeConfig(run_id=run_id, seed=SEED))
    # the latency really changes the episode (else the check below could not fail)
    assert first_difference(ref0[0]["tick_digests"], ref[0]["tick_digests"]) is not None
    summary = swarm_run(
        tmp_path,
        tiny_models["partial"],
        run_id,
        "--defenders",
        str(N),
        "--episodes",
        "1",
        "--seed",
        str(SEED),
        "--round-s",
        "0.2",
    )
    (rec,) = json.loads((tmp_path / run_id / "results.json").read_text())
    assert rec["config"]["round_s"] == 0.2 and summary["round_s"] == 0.2
    _assert_same(ref, [rec], "Zenoh processes, round_s=0.2")
    # the world timed every auction ([tick, rounds, wall s]); every defender noted when it took
    # each decision's Observation (round -1) and finished each of its rounds, in time order
    assert [r[:2] for r in rec["auction_wall_s"]] == [list(x) for x in rec["decisions"]]
    assert all(0 < r[2] < 5.0 for r in rec["auction_wall_s"])
    for i in range(N):
        ends = json.loads((tmp_path / run_id / f"defender_{i}.json").read_text())["round_ends"]
        assert [e[3] for e in ends] == sorted(e[3] for e in ends)
        for t, n in rec["decisions"]:
            assert {e[2] for e in ends if e[1] == t} >= set(range(-1, n)), (i, t, n)


def test_per_link_loss_of_a_swarm_equals_the_inprocess_run(tiny_models, tmp_path):
    """``--link-loss 0->1=1 --link-loss 1->0=1`` cuts one pair of defenders apart; the swarm
    equals the in-process run with the same per-link ChannelParams."""
    import json

    from dpdp.protocol.channel import ChannelParams, LinkParams

    run_id = unique_run_id("links")
    channel = ChannelParams(per_link={"0->1": LinkParams(loss=1.0), "1->0": LinkParams(loss=1.0)})
    ref = inprocess(N, 1, tiny_models["partial"], EpisodeConfig(run_id=run_id, seed=SEED, channel=channel))
    summary = swarm_run(
        tmp_path,
        tiny_models["partial"],
        run_id,
        "--defenders",
        str(N),
        "--episodes",
        "1",
        "--seed",
        str(SEED),
        "--link-loss",
        "0->1=1",
        "--link-loss",
        "1->0=1",
    )
    (rec,) = json.loads((tmp_path / run_id / "results.json").read_text())
    assert summary["episodes"] == 1
    _assert_same(ref, [rec], "Zenoh processes, per-link loss")


def test_defenders_keep_the_reports_of_rounds_they_changed_in_unless_silent_and_the_run_is_unchanged(
    tiny_models, monkeypatch
):
    """Protocol v4 (agents.node, 8): in fast rounds a defender publishes RoundDone only for
    quiet rounds (and the cap's last), so the world hears fewer reports than rounds were
    played; with ``report_after_s=0`` it reports every round, as before. Either way the
    run equals the in-process one."""
    from dpdp.protocol.codec import decode
    from dpdp.protocol.messages import RoundDone
    from dpdp.protocol.transport import Subscription

    heard: list = []
    deliver = Subscription._deliver

    def count(self, item):
        key, payload = item
        if "/to_world/" in key and isinstance(payload, bytes):
            msg = decode(payload)
            if isinstance(msg, RoundDone):
                heard.append(msg)
        deliver(self, item)

    monkeypatch.setattr(Subscription, "_deliver", count)
    cfg = EpisodeConfig(run_id=unique_run_id("reports"), seed=SEED)
    ref = inprocess(N, 1, tiny_models["partial"], cfg)
    runs = {}
    for after in (0.5, 0.0):
        heard.clear()
        mem, stats = inmemory(
            N, 1, tiny_models["partial"], cfg, node=NodeSettings(hello_period_s=0.05, report_after_s=after)
        )
        _assert_same(ref, mem, f"in-memory bus, report_after_s={after}")
        runs[after] = (list(heard), sum(s.unreported for s in stats))
    (quiet_only, kept), (every, none_kept) = runs[0.5], runs[0.0]
    assert none_kept == 0 and kept > 0 and len(quiet_only) + kept == len(every)
    assert any(m.changed for m in every) and sum(m.changed for m in quiet_only) < sum(m.changed for m in every)


@pytest.mark.parametrize("lost", ["bids", "round_done", "observation", "auction_end"])
def test_a_message_lost_on_the_way_is_sent_again_and_the_run_is_unchanged(lost, tiny_models, monkeypatch):
    """The bus loses one real message (as Zenoh drops a put whose peer queue stays full):
    after 1 s of silence the decision's messages are published again (agents.node 7,
    worldsim.node 4; a lost AuctionEnd is never repeated: the next Observation ends the
    auction for that defender), the run completes equal to the in-process one, and the
    copies a receiver already had are its ``duplicate`` rejections."""
    from dpdp.protocol.codec import decode
    from dpdp.protocol.transport import Subscription

    gone: list = []
    deliver = Subscription._deliver

    def lossy(self, item):
        key, payload = item
        if not gone and isinstance(payload, bytes) and "/alive/" not in key:
            try:
                msg = decode(payload)
            except Exception:  # noqa: BLE001 - not ours to judge here
                msg = None
            if msg is not None and type(msg).KIND == lost and getattr(msg, "tick", 0) > 0:
                gone.append((key, msg))  # the first one of that kind after tick 0, to one receiver
                return
        deliver(self, item)

    monkeypatch.setattr(Subscription, "_deliver", lossy)
    cfg = EpisodeConfig(run_id=unique_run_id(f"lost-{lost}"), seed=SEED)
    ref = inprocess(N, 1, tiny_models["partial"], cfg)
    mem, stats = inmemory(N, 1, tiny_models["partial"], cfg)
    assert len(gone) == 1, "the bus lost nothing"
    _assert_same(ref, mem, f"in-memory bus, one {lost} lost")
    resent = sum(s.resent for s in stats)
    # the world resends observations; a lost auction_end is overtaken by the next observation (v5)
    assert resent >= 1 or lost in ("observation", "auction_end")
    assert all(set(s.rejected_by_reason) <= {"duplicate", "stale_round", "stale_tick", "out_of_turn"} for s in stats)


def test_hybrid_local_expert_swarm_equals_the_inprocess_run_under_loss_and_a_partition(tmp_path):
    """The hybrid pipeline with local-expert labels (no model file) under loss and a
    partition (defender 0 cut off for ticks 5..30): the lock-step swarm's digests equal the
    in-process run's, and the faults change the episode (else the check could not fail)."""
    import json

    from swarm_helpers import scenarios

    from dpdp.agents.defender_core import DecisionSettings, DefenderSettings
    from dpdp.agents.local_expert import LocalExpert
    from dpdp.experiments.inprocess import run_episode
    from dpdp.worldsim.world_core import episode_config

    run_id = unique_run_id("hybrid")
    channel = ChannelParams(loss=0.6, partition=(0,), partition_from_tick=5, partition_to_tick=30)
    settings = DefenderSettings(zones=15, decision=DecisionSettings(pipeline="hybrid"))

    def ref_of(ch):
        cfg = EpisodeConfig(run_id=run_id, seed=SEED, channel=ch)
        out = []
        for e, sc in enumerate(scenarios(N, E, SEED)):
            r = run_episode(sc, LocalExpert(sc.n_segments, 15, sc.defender_speed), episode_config(cfg, e), settings)
            out.append(
                {"success": r.success, "tick_digests": r.record.tick_digests, "record_digest": r.record.digest()}
            )
        return out

    ref = ref_of(channel)
    clean = ref_of(ChannelParams())
    assert any(first_difference(a["tick_digests"], b["tick_digests"]) for a, b in zip(ref, clean))
    summary = swarm_run(
        tmp_path,
        "",
        run_id,
        "--defenders",
        str(N),
        "--episodes",
        str(E),
        "--seed",
        str(SEED),
        "--labels",
        "local-expert",
        "--pipeline",
        "hybrid",
        "--loss",
        "0.6",
        "--partition",
        "0",
        "--partition-ticks",
        "5,30",
    )
    recs = json.loads((tmp_path / run_id / "results.json").read_text())
    _assert_same(ref, recs, "Zenoh processes")
    assert summary["success"] == [r["success"] for r in ref]
