"""Learning the local expert (experiments.local_learning) and the decision-cost benchmark's counts."""

import numpy as np
import pytest

from dpdp.experiments.cli import main
from dpdp.experiments.local_learning import agreement, gate_spec


def test_agreement_hand_computed():
    Y = np.array([[1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 0, 0]])
    P = np.array([[1, 0, 0], [0, 0, 0], [1, 1, 1], [0, 0, 0]])
    a = agreement(Y, P)
    assert a["exact_match"] == pytest.approx(0.5)  # rows 0 and 3
    # zone 0: TP 2 -> F1 1; zone 1: TP 1, FN 1 -> P 1, R 0.5, F1 2/3; zone 2: no positive -> NaN
    np.testing.assert_allclose(a["zone_f1"][:2], [1.0, 2 / 3], rtol=1e-12)
    assert np.isnan(a["zone_f1"][2])
    assert a["mean_zone_f1"] == pytest.approx(5 / 6) and a["min_zone_f1"] == pytest.approx(2 / 3)
    # pooled: TP 3, FP 1, FN 1 -> 6 / 8
    assert a["micro_f1"] == pytest.approx(0.75) and a["label_accuracy"] == pytest.approx(10 / 12)


def test_gate_spec_is_the_silent_paper_gate():
    s = gate_spec("full", "network", "m.npz")
    assert (s.pipeline, s.labels, s.loss, s.decision.neighbour_alpha, s.model_path) == (
        "paper",
        "network",
        1.0,
        0.0,
        "m.npz",
    )


def test_bad_data_is_one_line_exit_2(tmp_path, capsys):
    assert main(["learn-local", "--data", str(tmp_path / "none.npz")]) == 2
    assert "no data set" in capsys.readouterr().err


def test_synaptic_operations_count_active_inputs_times_neurons():
    from benchmarks.bench_decision import synaptic_operations

    X = np.array([[0.0, np.nan, 1.5, np.nan], [0.0, 0.0, 0.3, 2.9]])  # 2 and 4 active inputs
    events, macs = synaptic_operations(X, n_neurons=6, n_t=401)
    assert events == pytest.approx(3 * 6) and macs == pytest.approx(3 * 6 * 401)


def test_learning_table_on_a_tiny_data_set(tmp_path):
    """Each row's agreement is the model's own predictions on the test split, and the gate
    column is success_of of the same gate spec (one scenario of seed 1)."""
    from dpdp.agents.mlc_sefron import MLCSefron
    from dpdp.agents.sefron import SefronParams
    from dpdp.experiments.dataset import DatasetConfig, generate_dataset, save_dataset
    from dpdp.experiments.evaluation import success_of
    from dpdp.experiments.local_learning import learning_table

    ds = generate_dataset(DatasetConfig(n_scenarios=8, n_train=200, seed=5, labels="local-expert"), ("partial",))[
        "partial"
    ]
    save_dataset(ds, tmp_path / "d.npz")
    import dataclasses

    model = MLCSefron(dataclasses.replace(SefronParams(), epochs=1), shuffle_seed=0, update_rule="toolbox").fit(
        ds.X_train, ds.Y_train
    )
    model.save(tmp_path / "m.npz", {"observation_mode": "partial", "train_samples": 200, "epochs": 1})
    summary, zones = learning_table("partial", tmp_path / "d.npz", [tmp_path / "m.npz"], episodes=1, seed=1)
    le, row = summary.rows
    a = agreement(ds.Y_test, model.predict(ds.X_test))
    assert row[4] == a["exact_match"] and row[5] == a["micro_f1"]
    assert le[8] == success_of(gate_spec("partial", "local-expert"), 1, 1)[0]
    assert row[8] == success_of(gate_spec("partial", "network", str(tmp_path / "m.npz")), 1, 1)[0]
    assert row[9] == row[8] - le[8] and len(zones.rows) == 15
