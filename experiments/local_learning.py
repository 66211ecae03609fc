"""Learning the local expert: MLC-SEFRONs trained on local-expert labels, measured where it matters.

A data set of ``dpdp generate --labels local-expert`` labels every sample with the local
expert's chain on that sample's own encoded view (``experiments.dataset``,
``agents.local_expert``), so its labels are a function of the network's input. This
study measures, for each given model of one observation mode:

- label agreement with the local expert on the data set's held-out rows (its test split,
  never trained on): exact match (every zone of a row right), micro-F1 (all labels
  pooled), the mean and the minimum over zones of the per-zone F1
  (``experiments.label_metrics``; zones that never hold a positive are left out of the
  minimum and the mean);
- success of the paper's gate (pipeline "paper", alpha 0) under silence (message loss
  ``loss``, default 1.0: no defender hears another) on evaluation scenarios 0..n-1 of
  ``seed``, with the model as the labeller, against the same gate with the local expert
  itself.

Run as ``dpdp learn-local --observation partial --data D --model M [--model M2 ...]``
(``experiments.commands.learn_local``); it writes ``learning_local_<mode>.{md,csv}`` (and the
per-zone F1 as ``learning_local_<mode>_zones``) under ``--out-dir``. With ``--pool K``
it also trains, in this process, a ``PooledMLCSefron`` with K neurons per class and zone
(``agents.mlc_sefron_pool``; toolbox rule, ``--pool-n`` first training rows,
``--pool-epochs``, ``--pool-margin`` ms, presentation order seed 0) and measures it the
same way (its gate runs in this process: the model is not a file).
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

from dpdp.agents.mlc_sefron import MLCSefron
from dpdp.agents.mlc_sefron_pool import PooledMLCSefron
from dpdp.agents.sefron import SefronParams
from dpdp.protocol.errors import ConfigError
from dpdp.protocol.geometry import OBSERVATION_ZONES
from dpdp.worldsim.params import WorldParams
from dpdp.worldsim.scenario import episode_scenario

from .dataset import load_dataset
from .evaluation import PolicySpec, successes_of
from .executor import make_executor
from .inprocess import run_episode
from .label_metrics import zone_metrics
from .label_studies import micro_f1
from .progress import Progress
from .provenance import file_digest
from .report import Table, shown_path

__all__ = ["agreement", "gate_spec", "gate_success_in_process", "train_pooled", "learning_table"]


def agreement(Y_true: np.ndarray, Y_pred: np.ndarray) -> dict:
    """Exact match, micro-F1 and per-zone F1 of (n, m) 0/1 predictions against 0/1 targets
    (module doc); ``zone_f1`` has NaN on zones without a positive target."""
    yt, yp = np.asarray(Y_true).astype(bool), np.asarray(Y_pred).astype(bool)
    zm = zone_metrics(yt, yp)
    f1 = np.where(zm.support > 0, zm.f1, np.nan)
    return {
        "exact_match": float(np.all(yt == yp, axis=1).mean()),
        "micro_f1": micro_f1(yt, yp),
        "label_accuracy": zm.label_accuracy,
        "zone_f1": f1,
        "mean_zone_f1": float(np.nanmean(f1)) if np.isfinite(f1).any() else float("nan"),
        "min_zone_f1": float(np.nanmin(f1)) if np.isfinite(f1).any() else float("nan"),
    }


def gate_spec(mode: str, labels: str, model_path: str = "", loss: float = 1.0) -> PolicySpec:
    """The paper's gate (alpha 0) under message loss ``loss`` with the given labeller."""
    return PolicySpec("dsl", mode, model_path, alpha=0.0, pipeline="paper", labels=labels, loss=loss)


def gate_success_in_process(
    labeller, mode: str, episodes: int, seed: int, loss: float = 1.0, world: WorldParams = WorldParams()
) -> float:
    """Mean success % of the gate under ``loss`` with an in-memory ``labeller`` on scenarios
    0..n-1 of ``seed`` (the in-process driver, as ``experiments.evaluation`` runs a file)."""
    spec = gate_spec(mode, "local-expert", loss=loss)  # labels unused: the labeller is given
    out = []
    for k in range(episodes):
        sc = episode_scenario(world, seed, k)
        out.append(
            run_episode(sc, labeller, spec.episode_config(seed, k, sc.n_defenders), spec.defender_settings()).success
        )
    return float(np.mean(out))


def train_pooled(
    data: Path,
    k: int,
    n_train: int,
    epochs: int,
    margin_ms: float,
    order_seed: int = 0,
    calibration: tuple[np.ndarray, np.ndarray] | None = None,
) -> PooledMLCSefron:
    """A PooledMLCSefron (K per class) on the first ``n_train`` training rows of ``data``."""
    ds = load_dataset(data)
    if not 0 < n_train <= ds.X_train.shape[0]:
        raise ConfigError(f"--pool-n must be in 1..{ds.X_train.shape[0]}, got {n_train}")
    params = dataclasses.replace(SefronParams(), epochs=epochs, T_m=margin_ms)
    model = PooledMLCSefron(params, k, shuffle_seed=order_seed)
    t0 = time.perf_counter()
    model.fit(ds.X_train[:n_train], ds.Y_train[:n_train])
    model.meta_ = {
        "train_samples": n_train,
        "epochs": epochs,
        "T_m_ms": margin_ms,
        "neurons_per_class": k,
        "order_seed": order_seed,
        "train_seconds": round(time.perf_counter() - t0, 1),
    }
    return model


def learning_table(
    mode: str,
    data: Path,
    models: list[Path],
    episodes: int,
    seed: int,
    loss: float = 1.0,
    workers: int = 1,
    world: WorldParams = WorldParams(),
    show_progress: bool = False,
    pooled: list[PooledMLCSefron] = (),
    gate: bool = True,
    local_expert: bool = True,
    biases_ms: list[float] = (),
) -> tuple[Table, Table]:
    """The study of the module doc: (summary table, per-zone F1 table); ``gate`` False
    measures the agreement only (the success columns are NaN); ``local_expert`` False skips
    the local expert's own gate run (deterministic: the same scenarios give the same figure);
    ``biases_ms`` measures every model at each of these operating points (``MLCSefron.
    decision_bias_ms``: label 1 iff t(assign) < t(do not assign) + bias; empty: the bias of
    the file), through a copy of the model with that bias in a temporary directory."""
    if mode not in OBSERVATION_ZONES:
        raise ConfigError(f"--observation must be one of {sorted(OBSERVATION_ZONES)}, got {mode!r}")
    if not data.exists():
        raise ConfigError(f"{data}: no data set; run `dpdp generate --labels local-expert` first")
    ds = load_dataset(data)
    if ds.meta.get("observation_mode") != mode or ds.meta.get("labels") != "local-expert":
        raise ConfigError(
            f"{data}: not a local-expert-labelled {mode} data set (observation "
            f"{ds.meta.get('observation_mode')!r}, labels {ds.meta.get('labels', 'teacher')!r})"
        )
    if ds.X_test.shape[0] == 0:
        raise ConfigError(f"{data}: the test split is empty; generate with --train below the sample count")
    for m in models:
        if not m.exists():
            raise ConfigError(f"{m}: no model file")
    tmp = tempfile.TemporaryDirectory()
    names = [shown_path(m) for m in models]
    if biases_ms:
        files, names = [], []
        for i, m in enumerate(models):
            for b in biases_ms:
                model = MLCSefron.load(m, {"observation_mode": mode})
                model.decision_bias_ms = float(b)
                files.append(Path(tmp.name) / f"m{i}_{b}.npz")
                model.save(files[-1], {**model.meta_, "decision_bias_ms": float(b)})
                names.append(f"{shown_path(m)} @ bias {b:g} ms")
        source, models = models, files
    else:
        source = models
    loaded = [MLCSefron.load(m, {"observation_mode": mode}) for m in models]
    cells = [(gate_spec(mode, "local-expert", loss=loss), world, seed)]
    cells += [(gate_spec(mode, "network", str(m.resolve()), loss), world, seed) for m in models]
    if gate and not local_expert:
        with (
            make_executor(workers) as ex,
            Progress(episodes * len(models), f"gate {mode}", enabled=show_progress) as bar,
        ):
            success = [float("nan")] + [float(s.mean()) for s in successes_of(cells[1:], episodes, ex, bar)]
    elif gate:
        with (
            make_executor(workers) as ex,
            Progress(episodes * len(cells), f"gate {mode}", enabled=show_progress) as bar,
        ):
            success = [float(s.mean()) for s in successes_of(cells, episodes, ex, bar)]
    else:
        success = [float("nan")] * len(cells)
    rows = [["local expert", "", "", "", 1.0, 1.0, 1.0, 1.0, success[0], success[0] - success[0]]]
    for pm in pooled:
        success.append(gate_success_in_process(pm, mode, episodes, seed, loss, world) if gate else float("nan"))
        loaded.append(pm)
        names.append(f"pooled K={pm.K} (in memory)")
    zone_cols, zone_rows = [], []
    for name, model, ok in zip(names, loaded, success[1:]):
        a = agreement(ds.Y_test, model.predict(ds.X_test))
        meta = model.meta_
        rows.append(
            [
                name,
                meta.get("train_samples"),
                meta.get("epochs"),
                meta.get("T_m_ms"),
                a["exact_match"],
                a["micro_f1"],
                a["mean_zone_f1"],
                a["min_zone_f1"],
                ok,
                ok - success[0],
            ]
        )
        zone_cols.append(name)
        zone_rows.append(a["zone_f1"])
    zones = [[j + 1, int(ds.Y_test[:, j].sum()), *[float(z[j]) for z in zone_rows]] for j in range(ds.Y_test.shape[1])]
    extra = {
        "observation": mode,
        "episodes": episodes,
        "seed": seed,
        "loss": loss,
        "pipeline": "paper, alpha 0",
        "data": shown_path(data),
        "data_digest": file_digest(data),
        "held_out_rows": int(ds.X_test.shape[0]),
        "models": {shown_path(m): file_digest(m) for m in source},
        "biases_ms": list(biases_ms),
        "world": world.to_dict(),
        "pooled": [pm.meta_ for pm in pooled],
        "gate": gate,
        "local_expert_run": local_expert,
    }
    summary = Table(
        f"learning_local_{mode}",
        f"MLC-SEFRON trained on local-expert labels ({mode} observation): agreement with the local expert "
        f"on {ds.X_test.shape[0]} held-out rows and the gate's success at loss {loss:g} over {episodes} "
        f"scenarios (seed {seed})",
        [
            "labeller",
            "train samples",
            "epochs",
            "T_m (ms)",
            "exact match",
            "micro-F1",
            "mean zone F1",
            "min zone F1",
            "gate success %",
            "vs local expert",
        ],
        rows,
        "Agreement is on the data set's test split (rows after the training split; labels = the local "
        "expert on each row's own X). Gate = pipeline paper, alpha 0; at loss 1.0 no message arrives. "
        "Zone F1 leaves out zones with no positive label.",
        extra=extra,
    )
    tmp.cleanup()
    per_zone = Table(
        f"learning_local_{mode}_zones",
        f"Per-zone F1 against the local expert ({mode} observation, held-out rows)",
        ["zone", "positives", *zone_cols],
        zones,
        extra=extra,
    )
    return summary, per_zone
