"""Training an MLC-SEFRON on a data set of ``dpdp generate`` (the library behind ``dpdp train``).

The presentation order is seeded (a fresh permutation per epoch from ``order_seed``;
None keeps the data set's order). The paper's update rule (eqs. d1/d2) does not converge
on this data (its label accuracy falls with every epoch), so the default is the authors'
toolbox rule applied to each zone's neuron pair with a 0.2 ms margin (agents.mlc_sefron;
README). ``oversample_seed`` balances rare zones with the spike-aware SMOTE of
agents.oversample, as the paper does; it did not help here. The model file records its
parameters, the observation mode, the data set's digest and the code version, so a
defender of another observation mode refuses it.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Callable

import numpy as np

from agents.mlc_sefron import MLCSefron
from agents.oversample import smote_spikes
from agents.sefron import SefronParams
from protocol.errors import ConfigError
from protocol.seeds import Stream, stream

from .dataset import load_dataset
from .provenance import code_version, file_digest

__all__ = ["DEFAULT_EPOCHS", "train_model", "train_file"]

#: Epochs with the best held-out label accuracy under the toolbox rule with T_m = 0.2 ms:
#: ``dpdp train --observation MODE --epochs 20 --holdout 2000 --out /tmp/m.npz`` (README;
#: full observation is flat from epoch 5 on, within 0.002 of its best).
DEFAULT_EPOCHS = {"partial": 6, "full": 12}


def train_model(X: np.ndarray, Y: np.ndarray, epochs: int, order_seed: int | None, oversample_seed: int | None,
                update_rule: str = "toolbox", margin_ms: float = 0.2, progress=None,
                holdout: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[MLCSefron, dict]:
    """Fit an MLCSefron; returns the model and a summary of what was done.

    With ``holdout`` = (X, Y), the label accuracy on it after every epoch is recorded in
    the summary (``holdout_accuracy``): how the shipped epoch counts were chosen.
    """
    n_orig = X.shape[0]
    if oversample_seed is not None:
        Xn, Yn = smote_spikes(X, Y, stream(oversample_seed, Stream.TRAIN_ORDER, 1_000_000))
        X, Y = np.concatenate([X, Xn]), np.concatenate([Y, Yn])
    params = dataclasses.replace(SefronParams(), epochs=epochs, T_m=margin_ms)
    model = MLCSefron(params, shuffle_seed=order_seed, update_rule=update_rule)
    held: list[float] = []

    def on_epoch(epoch: int, n_epochs: int, acc: float) -> None:
        if holdout is not None:
            held.append(float((model.predict(holdout[0]) == holdout[1]).mean()))
        if progress is not None:
            progress(epoch, n_epochs, acc)

    t0 = time.perf_counter()
    model.fit(X, Y, progress=on_epoch)
    summary = {"train_samples": n_orig, "synthetic_samples": int(X.shape[0] - n_orig),
               "train_seconds": round(time.perf_counter() - t0, 1),
               "final_train_accuracy": model.history_[-1] if model.history_ else None}
    if holdout is not None:
        summary["holdout_samples"] = int(holdout[0].shape[0])
        summary["holdout_accuracy"] = held
    return model, summary


def train_file(mode: str, data: Path, out: Path, epochs: int | None = None, order_seed: int | None = 0,
               update_rule: str = "toolbox", margin_ms: float = 0.2, oversample_seed: int | None = None,
               holdout: int = 0, progress: Callable[[int, int, float], None] | None = None) -> tuple[MLCSefron, dict]:
    """Train on the data set file ``data`` (of observation ``mode``) and write the model to
    ``out``; returns the model and its metadata. ``holdout`` > 0 keeps the last N training
    samples out and records their accuracy per epoch."""
    if not data.exists():
        raise ConfigError(f"{data}: no data set; run `dpdp generate` first")
    ds = load_dataset(data)
    if ds.meta.get("observation_mode") != mode:
        raise ConfigError(f"{data}: data set is for {ds.meta.get('observation_mode')!r} observation, not {mode!r}")
    epochs = DEFAULT_EPOCHS[mode] if epochs is None else epochs
    if epochs < 1:
        raise ConfigError(f"--epochs must be >= 1, got {epochs}")
    X, Y = ds.X_train, ds.Y_train
    held = None
    if holdout:
        if not 0 < holdout < X.shape[0]:
            raise ConfigError(f"--holdout must be in 1..{X.shape[0] - 1}, got {holdout}")
        X, Y, held = X[:-holdout], Y[:-holdout], (X[-holdout:], Y[-holdout:])
    model, summary = train_model(X, Y, epochs, order_seed, oversample_seed, update_rule, margin_ms, progress, held)
    meta = {
        "observation_mode": mode,
        "zones": int(ds.Y_train.shape[1]),
        "dataset_digest": file_digest(data),
        "dataset_config_digest": ds.meta.get("config_digest"),
        "dataset_seed": ds.meta.get("seed"),
        "teacher": ds.meta.get("teacher"),
        "encoding": ds.meta.get("config", {}).get("encoding"),
        "order_seed": order_seed,
        "update_rule": update_rule,
        "T_m_ms": margin_ms,
        "epochs": epochs,
        "oversample_seed": oversample_seed,
        "code_version": code_version(),
        **summary,
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    model.save(out, meta)
    return model, meta
