"""``dpdp swarm --segments 72``: the circle reaches the world and every defender process;
the lock-step swarm episode equals the in-process run of the same RunConfig, digest for digest.
The launcher starts the defenders a window at a time (here one: each after the last was
welcomed), as it does for big teams."""

from __future__ import annotations

import json

from swarm_helpers import first_difference, swarm_run, unique_run_id

from dpdp.agents.mlc_sefron import MLCSefron
from dpdp.experiments.artifacts import encoding_of
from dpdp.experiments.inprocess import run_episode


def test_a_swarm_on_72_segments_equals_the_inprocess_run(tiny_models, tmp_path, monkeypatch):
    from dpdp.experiments import swarm
    from dpdp.experiments.cli import build_parser
    from dpdp.experiments.commands._flags import run_config_from_args

    run_id = unique_run_id("segments")
    flags = ["--defenders", "4", "--segments", "72", "--episodes", "1", "--seed", "5", "--pipeline", "priority"]
    cfg = run_config_from_args(
        build_parser().parse_args(["swarm", "--run-id", run_id, "--model", tiny_models["partial"], *flags])
    )
    (sc,) = cfg.scenarios()
    assert sc.n_segments == 72 and len(set(sc.defenders.tolist())) == 4
    model = MLCSefron.load(tiny_models["partial"])
    ref = run_episode(sc, model, cfg.episode_config(0), cfg.team.defender_settings(encoding_of(model)))
    monkeypatch.setattr(swarm, "START_WINDOW", 1)
    summary = swarm_run(tmp_path, tiny_models["partial"], run_id, *flags)
    assert summary["episodes"] == 1
    (rec,) = json.loads((tmp_path / run_id / "results.json").read_text())
    assert first_difference(ref.record.tick_digests, rec["tick_digests"]) is None
    assert rec["record_digest"] == ref.record.digest() and rec["success"] == ref.success
    run = json.loads((tmp_path / run_id / "run.json").read_text())
    assert run["world"]["n_segments"] == 72
    events = [json.loads(line) for line in (tmp_path / run_id / "status.jsonl").read_text().splitlines()]
    assert [e["defender"] for e in events if e["event"] == "welcomed"] == [0, 1, 2, 3]  # one at a time, in order
