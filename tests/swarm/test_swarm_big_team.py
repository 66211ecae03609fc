"""A team of 100 on 2 cores with ``dpdp swarm``'s default settings (slow: about 2 minutes
for the swarm and half a minute for the in-process reference; ``pytest -m slow``).

The launcher runs it in client mode through the router it starts (``topology``), with
the lease, join and wall timeouts of a team of 100; the lock-step episode equals the
in-process run of the same ``RunConfig``, digest for digest, and every process exits 0.
A defender whose link went under the load and was readmitted changes the episode (it
is then not the in-process one): that is reported, not failed, since a short lease can
let that happen on a loaded host."""

from __future__ import annotations

import json

import pytest
from swarm_helpers import first_difference, unique_run_id

from dpdp.agents.mlc_sefron import MLCSefron
from dpdp.experiments.artifacts import encoding_of
from dpdp.experiments.inprocess import run_episode

pytestmark = pytest.mark.slow


def test_a_team_of_100_completes_on_the_defaults_and_equals_the_inprocess_run(tiny_models, tmp_path):
    from dpdp.experiments import swarm
    from dpdp.experiments.cli import build_parser
    from dpdp.experiments.commands._flags import run_config_from_args

    run_id = unique_run_id("hundred")
    args = build_parser().parse_args(
        [
            "swarm",
            "--run-id",
            run_id,
            "--model",
            tiny_models["partial"],
            "--defenders",
            "100",
            "--segments",
            "100",
            "--seed",
            "7",
        ]
    )
    cfg = run_config_from_args(args)
    assert cfg.lease_ms == 10_000 and cfg.join_timeout_s == 150.0
    summary = swarm.launch(cfg, tmp_path)
    assert summary["topology"] == "router" and summary["episodes"] == 1
    assert all(code == 0 for code in summary["defender_exit_codes"].values())
    # over DIRECT_MAX_TEAM every message goes through the loop (agents.node, module doc, 2)
    assert all(s is not None and s["direct"] == 0 and s["handled"] > 0 for s in summary["defender_stats"].values())
    if summary["team"]["losses"]:
        pytest.xfail(f"links lost under load (readmitted): {summary['team']['losses']}")
    (sc,) = cfg.scenarios()
    model = MLCSefron.load(tiny_models["partial"])
    ref = run_episode(sc, model, cfg.episode_config(0), cfg.team.defender_settings(encoding_of(model)))
    (rec,) = json.loads((tmp_path / run_id / "results.json").read_text())
    assert first_difference(ref.record.tick_digests, rec["tick_digests"]) is None
    assert rec["record_digest"] == ref.record.digest() and rec["success"] == ref.success
