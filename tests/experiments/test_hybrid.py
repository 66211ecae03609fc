"""The hybrid pipeline (agents.defender_core): a prior when heard, the gate when cut off.

Oracles: with every message lost it flies what the paper's gate flies on the same labels
(alpha 0); with none lost and full observation (nothing heard is new) it is the priority
pipeline with its labels as 0/1 confidence and the prior as bonus."""

import pytest

from dpdp.agents.local_expert import LocalExpert
from dpdp.experiments.evaluation import PolicySpec
from dpdp.experiments.inprocess import run_episode
from dpdp.worldsim.params import WorldParams
from dpdp.worldsim.scenario import episode_scenario


def digests(spec: PolicySpec, seed: int = 2, episodes: int = 4) -> list[str]:
    out = []
    for k in range(episodes):
        sc = episode_scenario(WorldParams(), seed, k)
        r = run_episode(
            sc,
            LocalExpert(sc.n_segments, spec.zones, sc.defender_speed),
            spec.episode_config(seed, k, sc.n_defenders),
            spec.defender_settings(),
        )
        out.append(r.record.digest())
    return out


@pytest.mark.parametrize("mode", ["partial", "full"])
def test_silence_flies_the_gate(mode):
    hybrid = PolicySpec("dsl", mode, pipeline="hybrid", labels="local-expert", loss=1.0)
    gate = PolicySpec("dsl", mode, pipeline="paper", labels="local-expert", alpha=0.0, loss=1.0)
    prior = PolicySpec("dsl", mode, pipeline="priority", labels="local-expert", confidence="hard", bonus=10.0, loss=1.0)
    assert digests(hybrid) == digests(gate)
    assert digests(hybrid) != digests(prior)  # the fallback changes what silence flies


def test_full_hearing_in_full_observation_is_the_prior_auction():
    """Seeing everything, a defender hears nothing new: its prior is its labels' plan."""
    hybrid = PolicySpec("dsl", "full", pipeline="hybrid", labels="local-expert", prior=10.0)
    prior = PolicySpec("dsl", "full", pipeline="priority", labels="local-expert", confidence="hard", bonus=10.0)
    gate = PolicySpec("dsl", "full", pipeline="paper", labels="local-expert", alpha=0.0)
    assert digests(hybrid) == digests(prior)
    assert digests(hybrid) != digests(gate)


def test_full_hearing_in_partial_observation_pools_the_views():
    """Told of intruders out of its view, a defender's prior is its chain on the pooled view,
    not its labels' plan: the episodes differ from the labels' prior auction."""
    hybrid = PolicySpec("dsl", "partial", pipeline="hybrid", labels="local-expert", prior=10.0)
    prior = PolicySpec("dsl", "partial", pipeline="priority", labels="local-expert", confidence="hard", bonus=10.0)
    assert all(a != b for a, b in zip(digests(hybrid), digests(prior)))


def test_a_partition_mid_episode_changes_the_episode_and_only_inside_its_window():
    base = PolicySpec("dsl", "partial", pipeline="hybrid", labels="local-expert")
    cut = PolicySpec(
        "dsl",
        "partial",
        pipeline="hybrid",
        labels="local-expert",
        partition=2,
        partition_from_s=2.5,
        partition_to_s=5.0,
    )
    firsts = []
    for k in range(4):
        sc = episode_scenario(WorldParams(), 2, k)
        a, b = (
            run_episode(sc, LocalExpert(36, 15, sc.defender_speed), s.episode_config(2, k, 5), s.defender_settings())
            for s in (base, cut)
        )
        firsts += [
            next((t for t, (x, y) in enumerate(zip(a.record.tick_digests, b.record.tick_digests)) if x != y), None)
        ]
    changed = [t for t in firsts if t is not None]
    assert changed and min(changed) >= 25  # tick 25 = 2.5 s: nothing differs before the cut starts
