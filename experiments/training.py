"""Training an MLC-SEFRON on a data set of ``dpdp generate`` (the library behind ``dpdp train``).

The presentation order is seeded (a fresh permutation per epoch from ``order_seed``;
None keeps the data set's order). ``update_rule``: the authors' toolbox rule applied to
each zone's neuron pair (default) or the paper's eqs. d1/d2 (agents.mlc_sefron; the
training study compares them). ``oversample_seed`` balances rare zones with the
spike-aware SMOTE of agents.oversample, as the paper does.

After training, the network's margins are calibrated (per-zone Platt scaling,
``MLCSefron.calibrate``) on a held-out data set drawn like the training data but from
the validation seed (default 2, ``calibration_scenarios`` scenarios), so its
``predict_proba`` is a probability the priority pipeline can use as a confidence. With
``select_episodes`` > 0 the weights of the epoch with the best held-out DSL success (the
default pipeline on that many episodes of another held-out seed, default 3) are kept:
epochs chosen by what the network is for, not by label accuracy.

The model file records its parameters, the observation mode, the data set's digest, the
calibration and selection and the code version, so a defender of another observation
mode refuses it.
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from dpdp.agents.mlc_sefron import MLCSefron
from dpdp.agents.oversample import smote_spikes
from dpdp.agents.sefron import SefronParams
from dpdp.protocol.errors import ConfigError
from dpdp.protocol.seeds import Stream, stream

from .dataset import DatasetConfig, generate_dataset, load_dataset
from .provenance import code_version, file_digest

__all__ = ["DEFAULT_EPOCHS", "train_model", "train_file", "log_loss", "TrainingCandidate", "training_table"]

#: Epochs of the shipped models (toolbox rule, T_m = 0.2 ms), from ``dpdp training-study``
#: (results/training_<mode>.md): every candidate's held-out DSL success lies within 0.5
#: points (the noise of 100 episodes), so the default is the configuration with the best
#: held-out log-loss of the calibrated confidence, which is what the priority pipeline uses.
DEFAULT_EPOCHS = {"partial": 6, "full": 6}


def train_model(
    X: np.ndarray,
    Y: np.ndarray,
    epochs: int,
    order_seed: int | None,
    oversample_seed: int | None,
    update_rule: str = "toolbox",
    margin_ms: float = 0.2,
    progress=None,
    holdout: tuple[np.ndarray, np.ndarray] | None = None,
    on_model: Callable[[MLCSefron], None] | None = None,
) -> tuple[MLCSefron, dict]:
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
    if on_model is not None:
        on_model(model)
    held: list[float] = []

    def on_epoch(epoch: int, n_epochs: int, acc: float) -> None:
        if holdout is not None:
            held.append(float((model.predict(holdout[0]) == holdout[1]).mean()))
        if progress is not None:
            progress(epoch, n_epochs, acc)

    t0 = time.perf_counter()
    model.fit(X, Y, progress=on_epoch)
    summary = {
        "train_samples": n_orig,
        "synthetic_samples": int(X.shape[0] - n_orig),
        "train_seconds": round(time.perf_counter() - t0, 1),
        "final_train_accuracy": model.history_[-1] if model.history_ else None,
    }
    if holdout is not None:
        summary["holdout_samples"] = int(holdout[0].shape[0])
        summary["holdout_accuracy"] = held
    return model, summary


def _calibration_data(ds_meta: dict, mode: str, seed: int, n_scenarios: int) -> tuple[np.ndarray, np.ndarray]:
    config = DatasetConfig.from_dict(
        {**ds_meta.get("config", {}), "seed": seed, "n_scenarios": n_scenarios, "n_train": 0}
    )
    held = generate_dataset(config, (mode,))[mode]
    return held.X_test, held.Y_test


def _held_out_dsl(
    model: MLCSefron, mode: str, X_cal, Y_cal, seed: int, episodes: int, workers: int, encoding: dict | None
) -> float:
    """The default DSL's mean success on validation episodes with ``model`` (calibrated on X_cal, Y_cal)."""
    from .evaluation import PolicySpec, forget_model, success_of

    model.calibrate(X_cal, Y_cal)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "epoch.npz"
        model.save(path, {"observation_mode": mode, "encoding": encoding})
        try:
            return float(success_of(PolicySpec("dsl", mode, str(path)), episodes, seed, workers=workers).mean())
        finally:
            forget_model(path)


def train_file(
    mode: str,
    data: Path,
    out: Path,
    epochs: int | None = None,
    order_seed: int | None = 0,
    update_rule: str = "toolbox",
    margin_ms: float = 0.2,
    oversample_seed: int | None = None,
    holdout: int = 0,
    progress: Callable[[int, int, float], None] | None = None,
    n_train: int = 0,
    calibration_seed: int = 2,
    calibration_scenarios: int = 300,
    select_episodes: int = 0,
    workers: int = 1,
    select_seed: int = 3,
    test_rows: int = 0,
    decision_bias_ms: float = 0.0,
) -> tuple[MLCSefron, dict]:
    """Train on the data set file ``data`` (of observation ``mode``), calibrate, and write the
    model to ``out``; returns the model and its metadata. ``n_train`` > 0 uses only the
    first N training samples; ``holdout`` > 0 keeps the last N of them out and records
    their label accuracy per epoch; ``select_episodes`` > 0 keeps the epoch with the best
    held-out DSL success on episodes of ``select_seed`` (module doc); ``test_rows`` > 0
    records after every epoch the label accuracy and exact match (all zones of a row right)
    on the first N rows of the data set's test split (``test_curve``, never trained on);
    ``decision_bias_ms`` is the operating point stored in the file (``MLCSefron``: label 1
    iff t(assign) < t(do not assign) + bias; it does not change training)."""
    if not data.exists():
        raise ConfigError(f"{data}: no data set; run `dpdp generate` first")
    ds = load_dataset(data)
    if ds.meta.get("observation_mode") != mode:
        raise ConfigError(f"{data}: data set is for {ds.meta.get('observation_mode')!r} observation, not {mode!r}")
    epochs = DEFAULT_EPOCHS[mode] if epochs is None else epochs
    if epochs < 1:
        raise ConfigError(f"--epochs must be >= 1, got {epochs}")
    X, Y = ds.X_train, ds.Y_train
    if n_train:
        if not 0 < n_train <= X.shape[0]:
            raise ConfigError(f"--n-train must be in 1..{X.shape[0]}, got {n_train}")
        X, Y = X[:n_train], Y[:n_train]
    held = None
    if holdout:
        if not 0 < holdout < X.shape[0]:
            raise ConfigError(f"--holdout must be in 1..{X.shape[0] - 1}, got {holdout}")
        X, Y, held = X[:-holdout], Y[:-holdout], (X[-holdout:], Y[-holdout:])
    if test_rows and not 0 < test_rows <= ds.X_test.shape[0]:
        raise ConfigError(f"--test-rows must be in 1..{ds.X_test.shape[0]} (the test split), got {test_rows}")
    X_cal, Y_cal = _calibration_data(ds.meta, mode, calibration_seed, calibration_scenarios)
    curve: list[float] = []
    test_curve: list[dict] = []
    best: dict = {}
    model_ref: list[MLCSefron] = []

    def on_epoch(epoch: int, n_epochs: int, acc: float) -> None:
        if test_rows:
            P = model_ref[0].predict(ds.X_test[:test_rows])
            Yt = ds.Y_test[:test_rows].astype(P.dtype)
            test_curve.append(
                {
                    "epoch": epoch,
                    "label_accuracy": float((P == Yt).mean()),
                    "exact_match": float((P == Yt).all(axis=1).mean()),
                }
            )
        if select_episodes:
            m = model_ref[0]
            curve.append(
                _held_out_dsl(
                    m,
                    mode,
                    X_cal,
                    Y_cal,
                    select_seed,
                    select_episodes,
                    workers,
                    ds.meta.get("config", {}).get("encoding"),
                )
            )
            if curve[-1] > best.get("dsl", -1.0):
                best.update(dsl=curve[-1], epoch=epoch, weights=m.weights_.copy(), thresholds=m.thresholds_.copy())
        if progress is not None:
            progress(epoch, n_epochs, acc)

    model, summary = train_model(
        X, Y, epochs, order_seed, oversample_seed, update_rule, margin_ms, on_epoch, held, on_model=model_ref.append
    )
    if select_episodes:
        model.weights_, model.thresholds_ = best["weights"], best["thresholds"]
        summary.update(
            selected_epoch=best["epoch"],
            held_out_dsl_success=curve,
            select_episodes=select_episodes,
            select_seed=select_seed,
        )
    if test_rows:
        summary.update(test_rows=test_rows, test_curve=test_curve)
    model.decision_bias_ms = float(decision_bias_ms)
    model.calibrate(X_cal, Y_cal)
    P = model.predict_proba(X_cal)
    meta = {
        "observation_mode": mode,
        "zones": int(ds.Y_train.shape[1]),
        "dataset_digest": file_digest(data),
        "dataset_config_digest": ds.meta.get("config_digest"),
        "dataset_seed": ds.meta.get("seed"),
        "teacher": ds.meta.get("teacher"),
        "labels": ds.meta.get("labels", "teacher"),
        "sampling": {k: ds.meta.get("config", {}).get(k) for k in ("replan_s", "replan_on_sight")},
        "encoding": ds.meta.get("config", {}).get("encoding"),
        "order_seed": order_seed,
        "update_rule": update_rule,
        "T_m_ms": margin_ms,
        "decision_bias_ms": float(decision_bias_ms),
        "epochs": epochs,
        "oversample_seed": oversample_seed,
        "calibration": {
            "seed": calibration_seed,
            "scenarios": calibration_scenarios,
            "samples": int(X_cal.shape[0]),
            "log_loss": log_loss(Y_cal, P),
        },
        "code_version": code_version(),
        **summary,
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    model.save(out, meta)
    return model, meta


def log_loss(Y: np.ndarray, P: np.ndarray) -> float:
    """Mean binary cross-entropy of probabilities P against 0/1 labels Y (nats per label)."""
    Yb = np.asarray(Y, dtype=bool)
    P = np.clip(np.asarray(P, dtype=np.float64), 1e-12, 1 - 1e-12)
    return float(-np.mean(np.where(Yb, np.log(P), np.log1p(-P))))


@dataclass(frozen=True)
class TrainingCandidate:
    """One training configuration of the training study."""

    update_rule: str = "toolbox"
    margin_ms: float = 0.2
    n_train: int = 0
    epochs: int = 3
    order_seed: int | None = 0
    oversample: bool = False

    @classmethod
    def parse(cls, text: str) -> "TrainingCandidate":
        """``rule=toolbox,margin=0.2,n=30000,epochs=3,order=0,smote=0`` (any subset, in any order)."""
        names = {
            "rule": ("update_rule", str),
            "margin": ("margin_ms", float),
            "n": ("n_train", int),
            "epochs": ("epochs", int),
            "order": ("order_seed", int),
            "smote": ("oversample", lambda v: v == "1"),
        }
        values = {}
        for item in filter(None, text.split(",")):
            key, _, value = item.partition("=")
            if key not in names:
                raise ConfigError(f"training candidate {text!r}: unknown key {key!r}; known: {sorted(names)}")
            field_name, kind = names[key]
            try:
                values[field_name] = kind(value)
            except ValueError:
                raise ConfigError(f"training candidate {text!r}: bad value for {key!r}") from None
        return cls(**values)


def training_table(
    mode: str,
    data: Path,
    candidates: list[TrainingCandidate],
    select_episodes: int = 100,
    calibration_seed: int = 2,
    calibration_scenarios: int = 300,
    workers: int = 1,
    report: Callable[[str], None] = print,
):
    """Train every candidate (epochs chosen by held-out DSL success) and tabulate its held-out
    label quality (micro-F1 of p > 0.5, log-loss) and DSL success; returns a report.Table."""
    from .label_studies import micro_f1
    from .report import Table

    if select_episodes < 1:
        raise ConfigError(f"--select-episodes must be >= 1 for the training study, got {select_episodes}")
    X_cal, Y_cal = _calibration_data(load_dataset(data).meta, mode, calibration_seed, calibration_scenarios)
    rows = []
    for c in candidates:
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            model, meta = train_file(
                mode,
                data,
                Path(d) / "m.npz",
                c.epochs,
                c.order_seed,
                c.update_rule,
                c.margin_ms,
                0 if c.oversample else None,
                n_train=c.n_train,
                calibration_seed=calibration_seed,
                calibration_scenarios=calibration_scenarios,
                select_episodes=select_episodes,
                workers=workers,
            )
        f1 = micro_f1(Y_cal, model.predict_proba(X_cal) > 0.5)
        rows.append(
            [
                c.update_rule,
                c.margin_ms,
                meta["train_samples"],
                str(c.oversample),
                str(c.order_seed),
                meta["selected_epoch"],
                c.epochs,
                f1,
                meta["calibration"]["log_loss"],
                max(meta["held_out_dsl_success"]),
                round(time.perf_counter() - t0, 1),
            ]
        )
        report(
            f"{c}: epoch {meta['selected_epoch']}/{c.epochs}, micro-F1 {f1:.3f}, log-loss "
            f"{meta['calibration']['log_loss']:.4f}, held-out DSL {rows[-1][9]:.2f} %"
        )
    return Table(
        f"training_{mode}",
        f"Training the {mode}-observation MLC-SEFRON: held-out quality per configuration "
        f"({select_episodes} held-out episodes of seed 3 per epoch)",
        [
            "update rule",
            "T_m (ms)",
            "train samples",
            "SMOTE",
            "order seed",
            "selected epoch",
            "epochs",
            "micro-F1",
            "log-loss",
            "held-out DSL %",
            "train + select s",
        ],
        rows,
        f"Micro-F1 of p > 0.5 and log-loss are on the calibration set (seed {calibration_seed}); held-out "
        "DSL % is the default pipeline's success with the network at the selected epoch (seed 3).",
        extra={"data": str(data), "data_digest": file_digest(data)},
    )
