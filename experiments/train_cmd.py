"""``dpdp train``: train an MLC-SEFRON on a data set from ``dpdp generate``.

The presentation order is seeded (``--order-seed``: a fresh permutation per epoch from
that seed; ``--order-seed -1`` keeps the data set's order). The paper's update rule
(eqs. d1/d2) does not converge on this data (its label accuracy falls with every epoch),
so the default is the authors' toolbox rule applied to each zone's neuron pair with a
0.2 ms margin (agents.mlc_sefron; README). ``--oversample`` balances rare zones with the
spike-aware SMOTE of agents.oversample, as the paper does; it did not help here. The model
file records its parameters, the observation mode, the data set's digest and the code
version, so a defender of another observation mode refuses it.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from agents.mlc_sefron import UPDATE_RULES, MLCSefron
from agents.oversample import smote_spikes
from agents.sefron import SefronParams
from protocol.seeds import Stream, stream
from protocol.errors import ConfigError

from .dataset import load_dataset
from .generate_cmd import default_dataset_path
from .progress import Progress
from .provenance import code_version, file_digest

__all__ = ["add_arguments", "run", "default_model_path", "train_model"]

MODEL_DIR = Path(__file__).resolve().parent / "models"

#: Epochs with the best held-out label accuracy under the toolbox rule with T_m = 0.2 ms:
#: ``dpdp train --observation MODE --epochs 20 --holdout 2000 --out /tmp/m.npz`` (README;
#: full observation is flat from epoch 5 on, within 0.002 of its best).
DEFAULT_EPOCHS = {"partial": 6, "full": 12}


def default_model_path(mode: str) -> Path:
    """The shipped model of an observation mode: experiments/models/mlc_sefron_<mode>.npz."""
    return MODEL_DIR / f"mlc_sefron_{mode}.npz"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--observation", choices=["partial", "full"], default="partial")
    p.add_argument("--data", help="data set (default data/dataset_<mode>.npz)")
    p.add_argument("--out", help="model file (default experiments/models/mlc_sefron_<mode>.npz)")
    p.add_argument("--epochs", type=int, help=f"passes over the data (default {DEFAULT_EPOCHS})")
    p.add_argument("--order-seed", type=int, default=0, help="seed of the per-epoch presentation order; -1: as given")
    p.add_argument("--update-rule", choices=list(UPDATE_RULES), default="toolbox",
                   help="toolbox: each zone's neuron pair trained as the authors' MC-SEFRON toolbox does "
                        "(default, it converges on this data); paper: eqs. d1/d2 as printed")
    p.add_argument("--margin", type=float, default=0.2, help="T_m, ms (sefron.md default 0.05)")
    p.add_argument("--oversample", action="store_true", help="balance rare zones with spike-aware SMOTE (paper)")
    p.add_argument("--oversample-seed", type=int, default=0)
    p.add_argument("--holdout", type=int, default=0,
                   help="keep the last N training samples out and print their label accuracy after every epoch "
                        "(how the default epoch counts were chosen)")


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


def run(args: argparse.Namespace) -> int:
    data = Path(args.data) if args.data else default_dataset_path(args.observation)
    if not data.exists():
        raise ConfigError(f"{data}: no data set; run `dpdp generate` first")
    ds = load_dataset(data)
    if ds.meta.get("observation_mode") != args.observation:
        raise ConfigError(f"{data}: data set is for {ds.meta.get('observation_mode')!r} observation, "
                          f"not {args.observation!r}")
    epochs = DEFAULT_EPOCHS[args.observation] if args.epochs is None else args.epochs
    if epochs < 1:
        raise ConfigError(f"--epochs must be >= 1, got {epochs}")
    order_seed = None if args.order_seed < 0 else args.order_seed
    oversample_seed = args.oversample_seed if args.oversample else None
    X, Y = ds.X_train, ds.Y_train
    holdout = None
    if args.holdout:
        if not 0 < args.holdout < X.shape[0]:
            raise ConfigError(f"--holdout must be in 1..{X.shape[0] - 1}, got {args.holdout}")
        X, Y, holdout = X[:-args.holdout], Y[:-args.holdout], (X[-args.holdout:], Y[-args.holdout:])
    with Progress(epochs, f"train {args.observation}") as bar:
        model, summary = train_model(X, Y, epochs, order_seed, oversample_seed, args.update_rule, args.margin,
                                     progress=lambda e, n, acc: bar.update(e, note=f"train label acc {acc:.4f}",
                                                                           force=True),
                                     holdout=holdout)
    out = Path(args.out) if args.out else default_model_path(args.observation)
    out.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "observation_mode": args.observation,
        "zones": int(ds.Y_train.shape[1]),
        "dataset_digest": file_digest(data),
        "dataset_config_digest": ds.meta.get("config_digest"),
        "dataset_seed": ds.meta.get("seed"),
        "teacher": ds.meta.get("teacher"),
        "encoding": ds.meta.get("config", {}).get("encoding"),
        "order_seed": order_seed,
        "update_rule": args.update_rule,
        "T_m_ms": args.margin,
        "epochs": epochs,
        "oversample_seed": oversample_seed,
        "code_version": code_version(),
        **summary,
    }
    model.save(out, meta)
    acc = ", ".join(f"{a:.4f}" for a in model.history_)
    print(f"{out}: {epochs} epochs on {summary['train_samples']} samples "
          f"(+{summary['synthetic_samples']} synthetic) in {summary['train_seconds']} s")
    print(f"training label accuracy per epoch: {acc}")
    if holdout is not None:
        curve = summary["holdout_accuracy"]
        best = int(np.argmax(curve)) + 1
        print(f"held-out label accuracy per epoch ({args.holdout} samples): {', '.join(f'{a:.4f}' for a in curve)}")
        print(f"best held-out epoch: {best} ({curve[best - 1]:.4f})")
    return 0
