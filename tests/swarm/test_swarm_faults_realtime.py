"""``dpdp faults --timing realtime`` runs a real swarm per cell and reports what its run
directory records (slow: one real-time episode is about 8 s of wall time; ``pytest -m slow``)."""

from __future__ import annotations

import csv
import json

import pytest

from dpdp.experiments import studies
from dpdp.experiments.cli import main
from dpdp.experiments.evaluation import success_of

pytestmark = pytest.mark.slow


def test_a_real_time_cell_is_a_swarm_run_and_reports_its_records(tmp_path):
    runs = tmp_path / "runs"
    argv = ["faults", "--timing", "realtime", "--latency-ms", "20", "--loss", "0.5", "--pipelines", "hybrid"]
    argv += ["--episodes", "1", "--seed", "1", "--workers", "1", "--out-dir", str(tmp_path), "--runs-dir", str(runs)]
    assert main(argv) == 0
    lines = (tmp_path / "faults_realtime.csv").read_text().splitlines()
    prov = json.loads(lines[0][2:])
    header, row = list(csv.reader(lines[1:]))
    (run,) = prov["runs"]
    assert prov["timing"] == "realtime" and prov["latency_ms"] == 20.0 and prov["seed"] == 1
    rec = json.loads((runs / run["run_id"] / "episode_0000.json").read_text())
    summary = json.loads((runs / run["run_id"] / "summary.json").read_text())
    # the world process's record: a real-time episode with the cell's channel
    assert rec["config"]["timing_mode"] == "realtime" and rec["config"]["channel"]["loss"] == 0.5
    assert rec["config"]["channel"]["latency_ms"] == 20.0 and summary["timing"] == "realtime"
    assert rec["success"] == pytest.approx(100.0 * rec["captured"] / rec["total"], abs=1e-9)
    success = float(row[header.index("hybrid (local expert), real time")])
    assert 0.0 <= success <= 100.0
    assert success == pytest.approx(rec["success"], abs=1e-4) == pytest.approx(summary["mean_success"], abs=1e-4)
    assert run["mean_success"] == rec["success"] and run["episodes_completed"] == 1
    # beside it the lock-step study's number for the same episode
    spec = studies.fault_spec(studies.StudySettings(1), "partial", "hybrid", loss=0.5)
    lockstep = float(row[header.index("hybrid (local expert), lock-step")])
    assert lockstep == pytest.approx(success_of(spec, 1, seed=1)[0], abs=1e-4)
    assert float(row[header.index("rounds per decision, real time (hybrid (local expert))")]) >= 1.0
    assert float(row[header.index("plan delay ms, real time (hybrid (local expert))")]) >= 0.0
    assert (runs / f"{run['run_id']}-lockstep" / "episode_0000.json").exists()
