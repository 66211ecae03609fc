"""dpdp train and dpdp evaluate-labels on a tiny data set."""

import json

import numpy as np
import pytest

from dpdp.agents.mlc_sefron import MLCSefron
from dpdp.agents.sefron import SefronParams
from dpdp.experiments.cli import main
from dpdp.experiments.dataset import DatasetConfig, generate_dataset, save_dataset
from dpdp.experiments.provenance import file_digest


def test_train_then_evaluate(tmp_path, capsys):
    data = tmp_path / "data"
    for mode, ds in generate_dataset(DatasetConfig(n_scenarios=80, n_train=200, seed=9, replan_s=0.0)).items():
        save_dataset(ds, data / f"dataset_{mode}.npz")
    model = tmp_path / "m.npz"
    assert (
        main(
            [
                "train",
                "--observation",
                "partial",
                "--data",
                str(data / "dataset_partial.npz"),
                "--out",
                str(model),
                "--epochs",
                "2",
            ]
        )
        == 0
    )
    m = MLCSefron.load(model, expected={"observation_mode": "partial"})
    assert m.meta_["dataset_digest"] == file_digest(data / "dataset_partial.npz")
    assert m.meta_["zones"] == 15 and m.meta_["epochs"] == 2 and m.meta_["update_rule"] == "toolbox"
    assert len(m.history_) == 2 and all(0.0 <= a <= 1.0 for a in m.history_)
    assert "training label accuracy per epoch" in capsys.readouterr().out
    # calibrated on held-out data of the validation seed, drawn as the training data
    cal = m.meta_["calibration"]
    assert cal["seed"] == 2 and cal["scenarios"] == 300 and cal["samples"] == 1500
    P = m.predict_proba(
        generate_dataset(DatasetConfig(n_scenarios=300, n_train=0, seed=2, replan_s=0.0), ("partial",))[
            "partial"
        ].X_test
    )
    from dpdp.experiments.training import log_loss

    Y = generate_dataset(DatasetConfig(n_scenarios=300, n_train=0, seed=2, replan_s=0.0), ("partial",))[
        "partial"
    ].Y_test
    assert log_loss(Y, P) == pytest.approx(cal["log_loss"]) and log_loss(Y, P) < log_loss(Y, np.full(P.shape, 0.5))
    assert (
        main(
            [
                "train",
                "--observation",
                "partial",
                "--data",
                str(data / "dataset_partial.npz"),
                "--out",
                str(tmp_path / "h.npz"),
                "--epochs",
                "2",
                "--holdout",
                "50",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "held-out label accuracy per epoch (50 samples)" in out and "best held-out epoch" in out
    h = MLCSefron.load(tmp_path / "h.npz")
    assert h.meta_["train_samples"] == 150 and len(h.meta_["holdout_accuracy"]) == 2

    out = tmp_path / "res"
    assert (
        main(
            [
                "evaluate-labels",
                "--observation",
                "partial",
                "--data-dir",
                str(data),
                "--model",
                str(model),
                "--out-dir",
                str(out),
            ]
        )
        == 0
    )
    lines = (out / "labels_partial.csv").read_text().splitlines()
    header = json.loads(lines[0][2:])
    assert header["test_samples"] == 200 and lines[1] == "zone,precision,recall,f1,support"
    rows = [l.split(",") for l in lines[2:]]
    assert [int(r[0]) for r in rows] == list(range(1, 16))
    assert all(0.0 <= float(v) <= 1.0 for r in rows for v in r[1:4])
    assert (out / "labels_partial.png").stat().st_size > 1000


def test_train_refuses_a_data_set_of_the_other_mode(tmp_path, capsys):
    ds = generate_dataset(DatasetConfig(n_scenarios=5, n_train=10, seed=1), ("full",))["full"]
    save_dataset(ds, tmp_path / "full.npz")
    assert (
        main(
            [
                "train",
                "--observation",
                "partial",
                "--data",
                str(tmp_path / "full.npz"),
                "--out",
                str(tmp_path / "m.npz"),
            ]
        )
        == 2
    )
    assert "is for 'full' observation, not 'partial'" in capsys.readouterr().err
    assert main(["train", "--observation", "partial", "--data", str(tmp_path / "missing.npz")]) == 2


def test_evaluate_refuses_a_model_of_the_other_mode(tmp_path, capsys):
    data = tmp_path / "data"
    sets = generate_dataset(DatasetConfig(n_scenarios=10, n_train=20, seed=2))
    for mode, ds in sets.items():
        save_dataset(ds, data / f"dataset_{mode}.npz")
    model = tmp_path / "full.npz"
    MLCSefron(SefronParams(epochs=1)).fit(sets["full"].X_train, sets["full"].Y_train).save(
        model, {"observation_mode": "full"}
    )
    assert (
        main(
            [
                "evaluate-labels",
                "--observation",
                "partial",
                "--data-dir",
                str(data),
                "--model",
                str(model),
                "--out-dir",
                str(tmp_path),
            ]
        )
        == 2
    )
    assert "'observation_mode' is 'full', expected 'partial'" in capsys.readouterr().err


def test_train_keeps_the_epoch_with_the_best_held_out_dsl_success(tmp_path, capsys):
    data = tmp_path / "data"
    for mode, ds in generate_dataset(
        DatasetConfig(n_scenarios=40, n_train=200, seed=9, replan_s=0.0), ("partial",)
    ).items():
        save_dataset(ds, data / f"dataset_{mode}.npz")
    model = tmp_path / "m.npz"
    assert (
        main(
            [
                "train",
                "--observation",
                "partial",
                "--data",
                str(data / "dataset_partial.npz"),
                "--out",
                str(model),
                "--epochs",
                "3",
                "--select-episodes",
                "3",
                "--calibration-scenarios",
                "20",
                "--workers",
                "1",
            ]
        )
        == 0
    )
    m = MLCSefron.load(model)
    curve = m.meta_["held_out_dsl_success"]
    assert len(curve) == 3 and m.meta_["selected_epoch"] == 1 + int(np.argmax(curve))
    assert "kept epoch" in capsys.readouterr().out
    # the kept weights are those of the selected epoch: training that many epochs gives them
    again = tmp_path / "again.npz"
    assert (
        main(
            [
                "train",
                "--observation",
                "partial",
                "--data",
                str(data / "dataset_partial.npz"),
                "--out",
                str(again),
                "--epochs",
                str(m.meta_["selected_epoch"]),
                "--calibration-scenarios",
                "20",
            ]
        )
        == 0
    )
    np.testing.assert_array_equal(MLCSefron.load(again).weights_, m.weights_)


def test_train_records_the_test_split_curve(tmp_path, capsys):
    """--test-rows: after every epoch, label accuracy and exact match on the test split's
    first rows, equal to the final model's own predictions at the last epoch."""
    from dpdp.experiments.dataset import load_dataset

    ds = generate_dataset(DatasetConfig(n_scenarios=20, n_train=300, seed=9, labels="local-expert"), ("partial",))[
        "partial"
    ]
    save_dataset(ds, tmp_path / "d.npz")
    assert (
        main(
            [
                "train",
                "--observation",
                "partial",
                "--data",
                str(tmp_path / "d.npz"),
                "--out",
                str(tmp_path / "m.npz"),
                "--epochs",
                "2",
                "--test-rows",
                "100",
                "--calibration-scenarios",
                "20",
            ]
        )
        == 0
    )
    assert "test split (100 rows) per epoch" in capsys.readouterr().out
    m = MLCSefron.load(tmp_path / "m.npz")
    curve = m.meta_["test_curve"]
    assert [c["epoch"] for c in curve] == [1, 2] and m.meta_["labels"] == "local-expert"
    d = load_dataset(tmp_path / "d.npz")
    P = m.predict(d.X_test[:100])
    assert curve[-1]["exact_match"] == float((P == d.Y_test[:100]).all(axis=1).mean())
    assert curve[-1]["label_accuracy"] == float((P == d.Y_test[:100]).mean())
    assert (
        main(
            [
                "train",
                "--observation",
                "partial",
                "--data",
                str(tmp_path / "d.npz"),
                "--out",
                str(tmp_path / "x.npz"),
                "--test-rows",
                "100000",
            ]
        )
        == 2
    )
