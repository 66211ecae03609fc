"""MC-SEFRON reproduces the authors' toolbox (github Abeegithan/MC-SEFRON) on its own iris files.

Setting (docs/design.md §8.6): the toolbox's shipped ``iris_train_1.csv`` / ``iris_test_1.csv``
(75 + 75 rows, 4 features pre-scaled to [0, 1], class 1..3 in the last column), its
population encoder (6 fields, overlap 0.7, ``PopulationEncoder.encode``: no re-scaling),
its constants (``SefronParams()`` defaults), its file order, no shuffling, 100 epochs.
Accuracies are measured as the toolbox does: after each epoch, on the whole set.

The data files are public test data, kept byte for byte in ``tests/data/mc_sefron_iris``
(its README names the source; ``$DPDP_IRIS_DIR`` points elsewhere) and checked by their
SHA-256. Random presentation orders: ``python -m benchmarks.bench_iris_fit --orders 20``.
"""

import hashlib
import os
from pathlib import Path

import numpy as np
import pytest

from dpdp.agents.mc_sefron import MCSefron
from dpdp.agents.population import PopulationEncoder
from dpdp.agents.sefron import SefronParams

IRIS_DIR = Path(os.environ.get("DPDP_IRIS_DIR", Path(__file__).resolve().parents[1] / "data" / "mc_sefron_iris"))
SHA256 = {  # the files of the toolbox's repository (commit 6fe6c34)
    "iris_train_1.csv": "17b17d82d13e8b3b48e1f92a889eba666d85ede9a324ad56cc5b1526ee87f458",
    "iris_test_1.csv": "4e7e5cd186777a6f15772b7493f6e4c34da115a603587d953452a71e76fb4e09",
}


def load_split(name: str) -> tuple[np.ndarray, np.ndarray]:
    path = IRIS_DIR / name
    raw = path.read_bytes()
    assert hashlib.sha256(raw).hexdigest() == SHA256[name], f"{path} is not the toolbox's file (sha256 differs)"
    table = np.loadtxt(path, delimiter=",")
    return PopulationEncoder().encode(table[:, :-1]), table[:, -1].astype(np.int64)


@pytest.fixture(scope="module")
def toolbox_run():
    """Train 100 epochs in file order; record (train, test) correct counts after every epoch."""
    (Xtr, ytr), (Xte, yte) = load_split("iris_train_1.csv"), load_split("iris_test_1.csv")
    model = MCSefron(SefronParams())
    counts = []

    def after_epoch(epoch, n_epochs, online_acc):
        counts.append((int((model.predict(Xtr) == ytr).sum()), int((model.predict(Xte) == yte).sum())))

    model.fit(Xtr, ytr, progress=after_epoch)
    return model, counts, (Xtr, Xte)


def test_encoding_is_the_toolboxs(toolbox_run):
    _, _, (Xtr, Xte) = toolbox_run
    assert Xtr.shape == Xte.shape == (75, 24)
    steps = np.round(np.concatenate([Xtr, Xte]) / 0.01)
    assert steps.min() == 1 and steps.max() <= 300  # round(300 (1 - phi)) + 1, never at 0 ms


def test_thresholds_after_initialisation(toolbox_run):
    model, _, _ = toolbox_run
    np.testing.assert_array_equal(model.init_sample_, [0, 1, 2])  # file order: classes 1, 2, 3 come first
    np.testing.assert_allclose(model.thresholds_, [0.579158, 0.533078, 0.635418], rtol=0, atol=5e-7)


def test_published_accuracies(toolbox_run):
    _, counts, _ = toolbox_run
    assert len(counts) == 100
    # 80.00 / 82.67 % after epoch 1, 98.67 / 97.33 % after epoch 100 (of 75 samples each)
    assert counts[0] == (60, 62)
    assert counts[-1] == (74, 73)
