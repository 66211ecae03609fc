"""Fixtures of the swarm tests: tiny MLC-SEFRON models trained here, in a tmp dir (fast)."""

from __future__ import annotations

import dataclasses

import pytest

from dpdp.agents.mlc_sefron import MLCSefron
from dpdp.agents.sefron import SefronParams
from dpdp.experiments.dataset import DatasetConfig, generate_dataset


@pytest.fixture(scope="session")
def tiny_models(tmp_path_factory) -> dict[str, str]:
    """{"partial": path, "full": path}: one-epoch, calibrated MLC-SEFRONs on 200 t = 0 samples
    of 40 expert-labelled scenarios of seed 12345 (built here, no files outside the repo)."""
    d = tmp_path_factory.mktemp("models")
    out = {}
    for mode, ds in generate_dataset(DatasetConfig(n_scenarios=40, n_train=200, seed=12345)).items():
        m = MLCSefron(dataclasses.replace(SefronParams(), epochs=1)).fit(ds.X_train, ds.Y_train)
        m.calibrate(ds.X_train, ds.Y_train)
        path = d / f"tiny_{mode}.npz"
        m.save(path, {"observation_mode": mode})
        out[mode] = str(path)
    return out
