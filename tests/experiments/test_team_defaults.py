"""The default team (experiments.run_config.TeamConfig): the hybrid pipeline, and labels
that follow the pipeline unless they are named."""

import pytest

from dpdp.agents.defender_core import DecisionSettings
from dpdp.experiments.run_config import RunConfig, TeamConfig
from dpdp.protocol.errors import ConfigError


@pytest.mark.parametrize(
    "team, source",
    [
        (TeamConfig(), "local-expert"),
        (TeamConfig(model="my.npz"), "network"),
        (TeamConfig(labeller="mod:factory"), "network"),
        (TeamConfig(decision=DecisionSettings(pipeline="priority")), "network"),
        (TeamConfig(decision=DecisionSettings(pipeline="paper")), "network"),
        (TeamConfig(labels="network"), "network"),
        (TeamConfig(decision=DecisionSettings(pipeline="priority"), labels="local-expert"), "local-expert"),
        (TeamConfig(model="my.npz", labels="local-expert"), "local-expert"),
    ],
)
def test_the_label_source_follows_the_pipeline_unless_named(team, source):
    assert team.label_source == source


def test_the_default_run_is_the_hybrid_on_the_local_expert():
    team = RunConfig().team
    assert team.decision.pipeline == "hybrid" and team.labels is None and team.label_source == "local-expert"
    assert RunConfig.from_doc(RunConfig().to_dict()).team == team  # a written run.json reads back the same


def test_local_expert_labels_and_a_plug_in_still_conflict():
    with pytest.raises(ConfigError, match="choose one"):
        TeamConfig(labels="local-expert", labeller="mod:factory")
