"""dpdp operating-point on a tiny model: the chosen bias maximises micro-F1 and is written."""

import csv
import json

import numpy as np
import pytest

from dpdp.agents.mlc_sefron import MLCSefron
from dpdp.agents.sefron import SefronParams
from dpdp.experiments.cli import main
from dpdp.experiments.dataset import DatasetConfig, generate_dataset
from dpdp.experiments.label_studies import micro_f1


def test_micro_f1_by_hand():
    assert micro_f1([[1, 0], [1, 1]], [[1, 1], [0, 1]]) == 2 * 2 / (2 * 2 + 1 + 1)
    assert micro_f1([[0, 0]], [[0, 0]]) == 0.0


def test_operating_point_writes_the_best_bias(tmp_path, capsys):
    ds = generate_dataset(DatasetConfig(n_scenarios=40, n_train=200, seed=3), ("partial",))["partial"]
    path = tmp_path / "m.npz"
    MLCSefron(SefronParams(epochs=1), update_rule="toolbox").fit(ds.X_train, ds.Y_train).save(
        path, {"observation_mode": "partial"}
    )
    assert (
        main(
            [
                "operating-point",
                "--observation",
                "partial",
                "--model",
                str(path),
                "--validation-scenarios",
                "30",
                "--biases",
                "0,0.5,4",
                "--dsl-episodes",
                "2",
                "--write",
                "--out-dir",
                str(tmp_path),
            ]
        )
        == 0
    )
    lines = (tmp_path / "operating_point_partial.csv").read_text().splitlines()
    prov = json.loads(lines[0][2:])
    rows = list(csv.DictReader(lines[1:]))
    best = max(rows, key=lambda r: (float(r["micro_f1"]), -float(r["bias_ms"])))
    assert prov["chosen_bias_ms"] == float(best["bias_ms"])
    assert MLCSefron.load(path).decision_bias_ms == float(best["bias_ms"])
    # the DSL column is the in-process DSL with that bias on validation scenarios 0, 1 of seed 2
    from dpdp.agents.defender_core import DecisionSettings, DefenderSettings
    from dpdp.experiments.inprocess import run_episode
    from dpdp.worldsim.params import WorldParams
    from dpdp.worldsim.scenario import episode_scenario
    from dpdp.worldsim.world_core import EpisodeConfig

    model = MLCSefron.load(path)
    for r in rows:
        model.decision_bias_ms = float(r["bias_ms"])
        runs = [
            run_episode(
                episode_scenario(WorldParams(), 2, k),
                model,
                EpisodeConfig(seed=2, episode=k, sensing_zones=15, replan_s=0.0, replan_on_sight=False),
                DefenderSettings(decision=DecisionSettings(pipeline="paper", alpha=0.0)),
            ).success
            for k in range(2)
        ]
        assert float(r["dsl_alpha0"]) == pytest.approx(np.mean(runs), abs=1e-4)
