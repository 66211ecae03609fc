"""The paper's table commands run end to end on a tiny configuration."""

import csv
import json

import numpy as np
import pytest

from dpdp.agents.mlc_sefron import MLCSefron
from dpdp.agents.sefron import SefronParams
from dpdp.experiments.cli import main
from dpdp.experiments.dataset import DatasetConfig, generate_dataset
from dpdp.experiments.evaluation import PolicySpec, success_of
from dpdp.experiments.label_metrics import zone_metrics


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    d = tmp_path_factory.mktemp("models")
    sets = generate_dataset(DatasetConfig(n_scenarios=60, n_train=300, seed=4))
    paths = {}
    for mode, ds in sets.items():
        m = MLCSefron(SefronParams(epochs=1)).fit(ds.X_train, ds.Y_train).calibrate(ds.X_train, ds.Y_train)
        paths[mode] = d / f"{mode}.npz"
        m.save(paths[mode], {"observation_mode": mode})
    return paths


def read_csv(path):
    lines = path.read_text().splitlines()
    prov = json.loads(lines[0][2:])
    return prov, list(csv.reader(lines[1:]))


def test_table1_and_table2_end_to_end(models, tmp_path, capsys):
    common = [
        "--episodes",
        "4",
        "--workers",
        "1",
        "--out-dir",
        str(tmp_path),
        "--model-partial",
        str(models["partial"]),
        "--model-full",
        str(models["full"]),
    ]
    assert main(["table1", *common]) == 0
    prov, rows = read_csv(tmp_path / "table1.csv")
    assert prov["episodes"] == 4 and prov["seed"] == 1 and prov["defaults"]["alpha_paper"] == 1.0
    assert rows[0][0] == "observation" and len(rows) == 3 and len(rows[0]) == 11 + 8
    assert rows[0][8:10] == ["gate, local expert", "hybrid, local expert"]
    assert rows[0][11:] == [f"all captured % ({name})" for name in rows[0][1:6] + rows[0][8:11]]
    expert = success_of(PolicySpec("expert"), 4, seed=1)
    assert float(rows[1][11]) == pytest.approx(100 * np.mean(expert == 100.0), abs=1e-4)  # the same 4 scenarios
    full = [float(v) for v in rows[1][1:]]
    assert full[9] >= full[0] - 1e-9  # the optimum is at least the expert
    assert all(0.0 <= v <= 100.0 for v in full[7:9])
    assert full[5] == pytest.approx(full[3] - full[4], abs=1e-3)  # learning gain = DSL - all seen
    assert full[6] == pytest.approx(100 * full[3] / full[0], abs=1e-3)  # efficiency = DSL / expert
    assert (tmp_path / "table1.md").read_text().startswith("# Table I")
    assert main(["table2", *common]) == 0
    _, rows = read_csv(tmp_path / "table2.csv")
    assert [r[0] for r in rows[1:]][0] == "Naive partitioning" and len(rows) == 10
    assert rows[0] == ["policy", "mean success %", "3 sigma", "all captured %"]
    assert all(0.0 <= float(r[3]) <= 100.0 and (float(r[3]) == 0.0 or float(r[1]) > 0.0) for r in rows[1:])


def test_scalability_and_alpha_sweep_end_to_end(models, tmp_path):
    common = [
        "--episodes",
        "2",
        "--workers",
        "1",
        "--out-dir",
        str(tmp_path),
        "--model-partial",
        str(models["partial"]),
        "--model-full",
        str(models["full"]),
    ]
    assert main(["scalability", "--teams", "2,3", *common]) == 0
    _, rows = read_csv(tmp_path / "scalability.csv")
    assert [r[0] for r in rows[1:]] == ["2", "3"] and len(rows[0]) == 7 + 6
    assert (tmp_path / "scalability.png").stat().st_size > 1000
    assert main(["alpha-sweep", "--alphas", "0,1", *common]) == 0
    prov, rows = read_csv(tmp_path / "alpha_sweep.csv")
    assert [float(r[0]) for r in rows[1:]] == [0.0, 1.0] and prov["seed"] == 2 and len(rows[0]) == 5 + 4
    assert (
        main(["priority-sweep", "--bonuses", "0.5,2", "--urgencies", "0,30", "--replans", "0:off,1:off", *common]) == 0
    )
    prov, rows = read_csv(tmp_path / "priority_sweep.csv")
    # the 2 x 2 weight grid at the default decision times, then the other decision times at the best weights
    assert len(rows) == 1 + 4 + 1 and len(rows[0]) == 10 + 4
    means = [float(r[6]) for r in rows[1:]]
    best = rows[1 + int(np.argmax(means))]
    assert prov["chosen"] == [float(best[0]), float(best[1]), float(best[2]), best[3]]


def test_missing_model_is_a_clear_error(tmp_path, capsys):
    assert (
        main(
            [
                "table1",
                "--episodes",
                "1",
                "--model-partial",
                str(tmp_path / "none.npz"),
                "--model-full",
                str(tmp_path / "none.npz"),
                "--out-dir",
                str(tmp_path),
            ]
        )
        == 2
    )
    assert "no full-observation model" in capsys.readouterr().err


def test_model_of_the_other_mode_is_refused(models, capsys, tmp_path):
    assert (
        main(
            [
                "table1",
                "--episodes",
                "1",
                "--model-partial",
                str(models["full"]),
                "--model-full",
                str(models["full"]),
                "--out-dir",
                str(tmp_path),
            ]
        )
        == 2
    )
    assert "observation_mode" in capsys.readouterr().err


def test_centralised_policies_and_workers_agree():
    a = success_of(PolicySpec("expert"), 6, seed=2, workers=1, chunk=2)
    b = success_of(PolicySpec("expert"), 6, seed=2, workers=2, chunk=2)
    np.testing.assert_array_equal(a, b)


def test_zone_metrics_by_hand():
    yt = np.array([[1, 0], [1, 1], [0, 0], [0, 1]])
    yp = np.array([[1, 0], [0, 1], [1, 0], [0, 0]])
    m = zone_metrics(yt, yp)
    # zone 1: TP=1 FP=1 FN=1 -> P=R=F=0.5; zone 2: TP=1 FP=0 FN=1 -> P=1, R=0.5, F=2/3
    np.testing.assert_allclose(m.precision, [0.5, 1.0])
    np.testing.assert_allclose(m.recall, [0.5, 0.5])
    np.testing.assert_allclose(m.f1, [0.5, 2 / 3])
    assert m.label_accuracy == 5 / 8


def test_faults_sweep_end_to_end(models, tmp_path):
    assert (
        main(
            [
                "faults",
                "--episodes",
                "3",
                "--seeds",
                "2",
                "--workers",
                "1",
                "--loss",
                "0,1.0",
                "--latency-ms",
                "0,500",
                "--crashes",
                "0,4",
                "--pipelines",
                "priority,gate-local,hybrid",
                "--out-dir",
                str(tmp_path),
                "--model-partial",
                str(models["partial"]),
                "--model-full",
                str(models["full"]),
            ]
        )
        == 0
    )
    _, rows = read_csv(tmp_path / "faults.csv")
    assert rows[0][3:6] == ["DSL priority (MLC-SEFRON)", "gate, local expert", "hybrid (local expert)"]
    cells = {(r[1], r[2]): [float(v) for v in r[3:6]] for r in rows[1:]}
    assert set(cells) == {
        ("loss", "0.0000"),
        ("loss", "1.0000"),
        ("latency_ms", "0.0000"),
        ("latency_ms", "500.0000"),
        ("crashes", "0"),
        ("crashes", "4"),
        ("partition", "from t = 0"),
        ("partition", "2.5-5.0 s"),
    }
    assert cells["loss", "0.0000"] == cells["latency_ms", "0.0000"] == cells["crashes", "0"]
    assert all(a <= b for a, b in zip(cells["crashes", "4"], cells["crashes", "0"]))
    assert (
        cells["latency_ms", "500.0000"][0] < cells["latency_ms", "0.0000"][0]
    )  # plans take effect late: fewer captures
    assert cells["loss", "1.0000"][2] == cells["loss", "1.0000"][1]  # silence: the hybrid flies the gate's plans
    n = 3
    assert rows[0][3 + n :] == [f"all captured % ({name})" for name in rows[0][3 : 3 + n]]
    assert all(float(r[3 + n + i]) == 0.0 for r in rows[1:] for i in range(n) if float(r[3 + i]) == 0.0)
    assert (tmp_path / "faults.png").stat().st_size > 1000


def test_expert_labels_reproduce_the_expert_under_full_observation():
    """A perfect classifier (the expert's own labels) in the paper's pipeline (one decision
    at t = 0, alpha 0, full observation) gives back the expert's plans, scenario by scenario."""
    from dpdp.experiments.studies import PAPER

    dsl = success_of(PolicySpec("dsl", "full", alpha=0.0, labels="expert", **PAPER), 8, seed=3)
    expert = success_of(PolicySpec("expert"), 8, seed=3)
    np.testing.assert_allclose(dsl, expert)


def test_ablation_end_to_end(models, tmp_path):
    assert (
        main(
            [
                "ablation",
                "--episodes",
                "2",
                "--workers",
                "1",
                "--out-dir",
                str(tmp_path),
                "--model-partial",
                str(models["partial"]),
                "--model-full",
                str(models["full"]),
            ]
        )
        == 0
    )
    _, rows = read_csv(tmp_path / "ablation.csv")
    assert len(rows) == 1 + 2 * 6 and len(rows[1]) == 11 + 8 and rows[0][6] == "local expert"
    for r in rows[1:]:
        if r[1].startswith(("paper", "hybrid")):
            assert r[3] == "nan"  # these pipelines' labels are 0/1 already
        assert 0.0 <= float(r[6]) <= 100.0
        assert float(r[7]) == pytest.approx(float(r[2]) - float(r[4]), abs=1e-3)
