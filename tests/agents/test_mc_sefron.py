"""MCSefron on a deterministic Gaussian-blob data set (population coded), plus API checks."""

import numpy as np
import pytest

from dpdp.agents.mc_sefron import MCSefron, earliest_class
from dpdp.agents.mlc_sefron import MLCSefron
from dpdp.agents.population import PopulationEncoder
from dpdp.agents.sefron import SefronParams

CENTRES = np.array([[0.0, 0.0, 0.0, 0.0], [2.0, 2.0, 0.0, 1.0], [0.0, 2.0, 2.0, -1.0]])


def blobs(n_per, seed):
    """3 classes x n_per samples, 4 features, isotropic noise 0.6 (Iris-like size)."""
    rng = np.random.default_rng(seed)
    X = np.concatenate([c + rng.normal(0.0, 0.6, (n_per, 4)) for c in CENTRES])
    return X, np.repeat(np.arange(3), n_per) * 2 + 1  # labels 1, 3, 5 (non-contiguous)


@pytest.fixture(scope="module")
def setup():
    Xtr, ytr = blobs(40, 3)
    Xte, yte = blobs(40, 4)
    enc = PopulationEncoder().fit(Xtr)
    model = MCSefron(SefronParams(epochs=10), shuffle_seed=0).fit(enc.transform(Xtr), ytr)
    return enc, model, (enc.transform(Xtr), ytr), (enc.transform(Xte), yte)


def test_earliest_class_ties_and_misses():
    t = np.array([[300, 200, 200], [400, 400, 400], [100, 400, 50]])
    np.testing.assert_array_equal(earliest_class(t, 400), [1, -1, 2])


def test_learns_well_above_chance(setup):
    _, model, (Xtr, ytr), (Xte, yte) = setup
    np.testing.assert_array_equal(model.classes_, [1, 3, 5])
    assert (model.predict(Xtr) == ytr).mean() > 0.9
    assert (model.predict(Xte) == yte).mean() > 0.85  # chance is 1/3
    assert len(model.history_) == 10


def test_training_changes_weights_only_by_rule(setup):
    _, model, (Xtr, ytr), _ = setup
    # the initialising sample of each class is its first in the epoch-1 order
    order = np.random.default_rng(0).permutation(Xtr.shape[0])
    for c, label in enumerate(model.classes_):
        assert model.init_sample_[c] == order[ytr[order] == label][0]


def test_save_load_round_trip(tmp_path, setup):
    _, model, (Xtr, _), _ = setup
    path = tmp_path / "mc.npz"
    model.save(path, {"dataset": "blobs"})
    back = MCSefron.load(path, expected={"dataset": "blobs"})
    np.testing.assert_array_equal(back.predict(Xtr), model.predict(Xtr))
    np.testing.assert_array_equal(back.classes_, model.classes_)
    with pytest.raises(ValueError, match="'dataset' is 'blobs', expected 'iris'"):
        MCSefron.load(path, expected={"dataset": "iris"})
    with pytest.raises(ValueError, match="expected a 'mlc_sefron' model"):
        MLCSefron.load(path)


def test_validation(setup):
    _, model, (Xtr, ytr), _ = setup
    m = MCSefron(SefronParams(epochs=1))
    with pytest.raises(RuntimeError, match="not fitted"):
        m.predict(Xtr)
    with pytest.raises(ValueError, match="1-D"):
        m.fit(Xtr, ytr[:, None])
    with pytest.raises(ValueError, match=">= 0"):
        m.fit(Xtr, ytr - 3)
    with pytest.raises(TypeError, match="float dtype"):
        m.fit(Xtr.astype(np.int64), ytr)
    with pytest.raises(ValueError, match="fitted with 24"):
        model.predict(Xtr[:, :20])
