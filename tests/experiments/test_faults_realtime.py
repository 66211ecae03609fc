"""``dpdp faults --timing realtime``: a fault cell as a swarm run (``PolicySpec.run_config``),
the real-time study's bookkeeping (with a stand-in launcher, no processes) and the options
it refuses. The run over real processes is tests/swarm/test_swarm_faults_realtime.py."""

import csv
import dataclasses
import json

import numpy as np
import pytest

from dpdp.experiments import studies
from dpdp.experiments.cli import main
from dpdp.experiments.evaluation import PolicySpec, success_of
from dpdp.experiments.inprocess import run_inprocess
from dpdp.protocol.channel import ChannelParams
from dpdp.protocol.errors import ConfigError
from dpdp.worldsim.params import WorldParams


@pytest.mark.parametrize("name", ["hybrid", "gate-local", "priority"])
def test_a_cells_swarm_run_replays_the_cell_in_lock_step(name, tmp_path):
    """Run lock-step, the run config of a fault cell gives the study's per-episode success
    exactly (same scenarios, team, decision rules and channel fates)."""
    s = studies.StudySettings(3, seed=1)
    spec = studies.fault_spec(s, "partial", name, loss=0.5)
    config = spec.run_config(s.world, 1, 3, "cell-test")
    assert config.team.decision == spec.decision and config.channel.loss == 0.5 and config.timing == "lockstep"
    got = run_inprocess(config, tmp_path)["success"]
    assert got == list(success_of(spec, 3, seed=1))  # captured / total of the same episodes: exact


def test_the_real_time_run_config_adds_a_fixed_delay_and_nothing_else():
    spec = PolicySpec("dsl", "partial", pipeline="hybrid", labels="local-expert", loss=0.25)
    rt = spec.run_config(WorldParams(), 7, 2, "rt", "realtime", 20.0)
    ls = spec.run_config(WorldParams(), 7, 2, "rt", "lockstep")
    assert rt.timing == "realtime" and rt.seed == 7 and rt.episodes == 2
    assert rt.channel == dataclasses.replace(ls.channel, latency_kind="fixed", latency_ms=20.0, latency_ms_max=20.0)
    assert dataclasses.replace(rt, timing="lockstep", channel=ls.channel) == ls


@pytest.mark.parametrize(
    "spec, timing, ms, word",
    [
        (PolicySpec("dsl", labels="seen"), "realtime", 20.0, "labels 'seen'"),
        (PolicySpec("dsl", labels="expert"), "realtime", 0.0, "labels 'expert'"),
        (PolicySpec("dsl", labels="local-expert", kills=1), "realtime", 0.0, "kills"),
        (PolicySpec("expert"), "realtime", 0.0, "only the DSL"),
        (PolicySpec("dsl", labels="local-expert"), "lockstep", 20.0, "latency_ms"),
    ],
)
def test_what_a_swarm_run_cannot_express_is_a_config_error(spec, timing, ms, word):
    with pytest.raises(ConfigError, match=word):
        spec.run_config(WorldParams(), 1, 1, "x", timing, ms)


def test_the_real_time_study_reads_each_cell_from_its_run_directory(tmp_path):
    """With a stand-in launcher that plays the real-time config lock-step in-process, each
    real-time column equals its lock-step twin, the plans take effect at once (delay 0),
    and the launcher got the cell's real-time config: timing, delay, seed, run id."""
    launched = []

    def launch(config):
        launched.append(config)
        ls = dataclasses.replace(config, timing="lockstep", channel=ChannelParams(loss=config.channel.loss))
        return run_inprocess(ls, tmp_path / "rt")

    s = studies.StudySettings(2, seed=3)
    loads = iter([1.5, 2.5, 3.5, 4.5])
    table = studies.faults_realtime(
        s,
        ["partial"],
        [0.0, 0.75],
        ["hybrid", "gate-local"],
        20.0,
        launch,
        lambda config: run_inprocess(config, tmp_path / "ls"),
        "t",
        load=lambda: next(loads),
    )
    assert [c.run_id for c in launched] == ["t-000", "t-001", "t-002", "t-003"]
    assert all(c.timing == "realtime" and c.channel.latency_ms == 20.0 and c.seed == 3 for c in launched)
    assert [c.team.decision.pipeline for c in launched] == ["hybrid", "paper"] * 2
    assert [c.channel.loss for c in launched] == [0.0, 0.0, 0.75, 0.75]
    assert len(table.rows) == 2 and table.header[2:6] == [
        "hybrid (local expert), real time",
        "gate, local expert, real time",
        "hybrid (local expert), lock-step",
        "gate, local expert, lock-step",
    ]
    for row, loss in zip(table.rows, [0.0, 0.75]):
        assert row[:2] == ["partial", loss]
        assert row[2:4] == row[4:6]  # the stand-in is lock-step: the same episodes, the same success
        want = [
            success_of(studies.fault_spec(s, "partial", p, loss=loss), 2, seed=3).mean()
            for p in ("hybrid", "gate-local")
        ]
        assert row[4:6] == pytest.approx(want, abs=1e-9)
        assert row[6:10] == [0.0, 0.0, 0.0, 0.0]  # paired difference and its standard error
        row = row[:6] + row[10:]
        assert row[6:8] == row[8:10] and all(d >= 2 for d in row[6:8])  # decisions: t = 0, then every 1 s
        assert row[10:12] == [0.0, 0.0]  # lock-step (round_s 0): plans take effect at the decision's tick
        assert row[12:14] == row[14:16] and all(r >= 1 for r in row[12:14])  # rounds per decision
        assert all(np.isnan(row[16:18]))  # no auction wall times in-process
        assert row[-2] == 2
    assert [r[-1] for r in table.rows] == [2.0, 4.0]  # the mean load before the row's two runs
    drawn = [table.header[s.y] for panel in table.figure.panels for s in panel.series]
    assert drawn == [*(table.header[2 + i] for i in (0, 2, 1, 3)), *(table.header[14 + i] for i in (0, 6, 1, 7))]
    assert drawn[4].startswith("plan delay ms") and drawn[5].startswith("auction wall ms")
    assert [r["load_1min_before"] for r in table.extra["runs"]] == [1.5, 2.5, 3.5, 4.5]


def test_a_pipeline_no_swarm_can_run_is_refused_before_any_run():
    def launch(config):
        raise AssertionError("nothing runs")

    s = studies.StudySettings(1)
    with pytest.raises(ConfigError, match="all-seen"):
        studies.faults_realtime(s, ["partial"], [0.0], ["hybrid", "all-seen"], 20.0, launch, launch, "t")


@pytest.mark.parametrize(
    "flags, word",
    [
        (["--crashes", "1"], "--crashes"),
        (["--partitions", "t0"], "--partitions"),
        (["--latency-ms", "10,20"], "--latency-ms"),
        (["--latency-ms", "-5"], "--latency-ms"),
        (["--pipelines", "all-seen"], "all-seen"),
        (["--pipelines", "nope"], "--pipelines"),
    ],
)
def test_real_time_options_it_cannot_take_exit_2_with_one_line(flags, word, tmp_path, capsys):
    argv = ["faults", "--timing", "realtime", "--episodes", "1", "--workers", "1", "--loss", "0"]
    assert main([*argv, "--out-dir", str(tmp_path), "--runs-dir", str(tmp_path / "runs"), *flags]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and word in err[0]
    assert not (tmp_path / "runs").exists()  # refused before any process started


def test_the_lock_step_sweep_still_runs_both_partitions_by_default(tmp_path):
    argv = ["faults", "--episodes", "1", "--workers", "1", "--loss", "0", "--pipelines", "hybrid"]
    assert main([*argv, "--out-dir", str(tmp_path)]) == 0
    lines = (tmp_path / "faults.csv").read_text().splitlines()
    assert json.loads(lines[0][2:])["driver"] == "in-process lock-step"
    rows = list(csv.reader(lines[1:]))
    assert [r[1] for r in rows[1:]] == ["loss", "partition", "partition"]


def test_the_timing_of_a_runs_records_by_hand():
    rec = {
        "tick_s": 0.1,
        "decision_log": [
            {"tick": 0, "applied_tick": 2, "rounds": 3},
            {"tick": 10, "applied_tick": 11, "rounds": 5},
            {"tick": 20, "applied_tick": None, "rounds": None},  # the episode ended before it took effect
        ],
        "auction_wall_s": [[0, 3, 0.25], [10, 5, 0.05]],
    }
    got = studies._timing_of([rec, {**rec, "decision_log": rec["decision_log"][:1], "auction_wall_s": []}])
    assert got["decisions"] == 2.0  # (3 + 1) / 2
    assert got["plan_delay_ms"] == pytest.approx((200 + 100 + 200) / 3)
    assert got["rounds"] == pytest.approx((3 + 5 + 3) / 3)
    assert got["auction_wall_ms"] == pytest.approx(150.0)
    assert all(np.isnan(v) for v in studies._timing_of([]).values())
