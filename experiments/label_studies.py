"""Studies of the classifier's labels: per-zone metrics (paper Fig. 5) and the decision bias.

- ``zone_label_table``: per-zone precision, recall, F1 and support of a model on the test
  split of a data set, with the paper's figure (three curves over the zones).
- ``operating_point_table``: the decision bias b (label 1 iff t(assign) < t(do not
  assign) + b) against label accuracy, macro-F1 and micro-F1 on a validation set of its
  own seed (default 2; training used seed 0, the reported tables use seed 1) holding the
  views at t = 0 (the paper's data: the gate pipeline decides once, at t = 0), and
  optionally the DSL success on validation scenarios (the paper's pipeline, whose gate
  the bias moves, deciding once at t = 0 as the paper does); the chosen bias is the one with the best micro-F1 (a classifier
  criterion, not the DSL's).

Trained on the expert's labels, which are noisy given one defender's view, the network
is conservative: it predicts few 1s, and the DSL pipeline (which can only bid on
labelled zones) then captures little; the bias trades precision for recall.
"""

from __future__ import annotations

import copy
from concurrent.futures import Executor
from pathlib import Path

import numpy as np

from dpdp.agents.defender_core import DecisionSettings, DefenderSettings
from dpdp.agents.mlc_sefron import MLCSefron, decide
from dpdp.protocol.geometry import OBSERVATION_ZONES
from dpdp.worldsim.params import WorldParams
from dpdp.worldsim.scenario import episode_scenario
from dpdp.worldsim.world_core import EpisodeConfig

from .dataset import DatasetConfig, generate_dataset, load_dataset
from .evaluation import _model, forget_model
from .executor import InProcess, map_ordered
from .inprocess import run_episode
from .label_metrics import zone_metrics
from .progress import Progress
from .provenance import file_digest
from .report import Figure, Panel, Series, Table, shown_path

__all__ = ["micro_f1", "zone_label_table", "operating_point_table"]


def micro_f1(Y_true: np.ndarray, Y_pred: np.ndarray) -> float:
    """F1 over all (sample, zone) labels pooled: 2 TP / (2 TP + FP + FN)."""
    yt, yp = np.asarray(Y_true).astype(bool), np.asarray(Y_pred).astype(bool)
    tp, fp, fn = (yt & yp).sum(), (~yt & yp).sum(), (yt & ~yp).sum()
    return float(2 * tp / (2 * tp + fp + fn)) if tp + fp + fn else 0.0


def zone_label_table(mode: str, model: MLCSefron, model_path: Path, data_path: Path, limit: int = 0) -> Table:
    """Per-zone label metrics of ``model`` on the test split of ``data_path``."""
    ds = load_dataset(data_path)
    X, Y = (ds.X_test[:limit], ds.Y_test[:limit]) if limit else (ds.X_test, ds.Y_test)
    m = zone_metrics(Y, model.predict(X))
    figure = Figure(
        (
            Panel(
                0,
                (
                    Series(2, "Recall", "-o", color="purple"),
                    Series(3, "F1-score", "-s", color="blue"),
                    Series(1, "Precision", "-^", color="red"),
                ),
                "zone",
                "score",
                f"MLC-SEFRON, {mode} observation ({X.shape[0]} test samples)",
                ylim=(0.0, 1.02),
            ),
        ),
        size=(7.0, 3.6),
    )
    return Table(
        f"labels_{mode}",
        f"Per-zone labels, {mode} observation ({X.shape[0]} test samples)",
        ["zone", "precision", "recall", "f1", "support"],
        [list(r) for r in m.rows()],
        f"Label accuracy {m.label_accuracy:.4f}.",
        figure,
        extra={
            "model": shown_path(model_path),
            "model_digest": file_digest(model_path),
            "data": str(data_path),
            "data_digest": file_digest(data_path),
            "test_samples": int(X.shape[0]),
            "label_accuracy": round(m.label_accuracy, 6),
        },
    )


def _bias_chunk(args) -> list[float]:
    """DSL success of episodes start..stop-1 with the model at ``path`` at decision bias ``bias``
    (the paper's pipeline deciding once at t = 0, neighbour weight ``alpha``)."""
    path, mode, bias, alpha, seed, start, stop = args
    model = copy.copy(_model(path, mode, False))  # the cached network, with this bias
    model.decision_bias_ms = bias
    m = OBSERVATION_ZONES[mode]
    settings = DefenderSettings(zones=m, decision=DecisionSettings(pipeline="paper", alpha=alpha))
    return [
        run_episode(
            episode_scenario(WorldParams(), seed, k),
            model,
            EpisodeConfig(seed=seed, episode=k, sensing_zones=m, replan_s=0.0, replan_on_sight=False),
            settings,
        ).success
        for k in range(start, stop)
    ]


def operating_point_table(
    mode: str,
    model: MLCSefron,
    model_path: Path,
    biases: list[float],
    validation_seed: int = 2,
    validation_scenarios: int = 1000,
    dsl_episodes: int = 100,
    executor: Executor | None = None,
    progress: bool | None = None,
    chunk: int = 25,
) -> tuple[Table, float]:
    """The bias sweep of ``model`` (module doc); returns the table and the chosen bias (ms).
    The DSL episodes run on ``executor`` (``experiments.executor``; None: this process)."""
    # the views the paper's pipeline decides on: t = 0 only (the paper's data), whatever the training data
    ds = generate_dataset(
        DatasetConfig(
            n_scenarios=validation_scenarios, n_train=0, seed=validation_seed, replan_s=0.0, replan_on_sight=False
        ),
        (mode,),
    )[mode]
    # the bias only moves the decision, not the spikes: decide on grid steps, as predict does
    steps = np.round(model.first_spike_times(ds.X_test) / model.params.dt).astype(np.int64)
    alphas = (0.0, 0.5)
    path = str(Path(model_path).resolve())
    jobs = [
        (path, mode, float(b), alpha, validation_seed, s, min(s + chunk, dsl_episodes))
        for b in biases
        for alpha in alphas
        for s in range(0, dsl_episodes, chunk)
    ]
    with Progress(
        dsl_episodes * len(biases) * len(alphas), f"operating-point {mode}: DSL episodes", enabled=progress, delay_s=3.0
    ) as bar:
        try:
            parts = map_ordered(executor or InProcess(), _bias_chunk, jobs, bar, sizes=[j[6] - j[5] for j in jobs])
        finally:
            forget_model(path)  # this process's copy (the file may be rewritten with the chosen bias)
    per_cell = -(-dsl_episodes // chunk)
    dsl = (
        [
            float(np.mean([v for p in parts[i * per_cell : (i + 1) * per_cell] for v in p]))
            for i in range(len(biases) * len(alphas))
        ]
        if dsl_episodes
        else []
    )
    rows = []
    for n, b in enumerate(biases):
        labels = decide(steps, model.params.steps(b))
        zm = zone_metrics(ds.Y_test, labels)
        row = [b, zm.label_accuracy, float(zm.f1.mean()), micro_f1(ds.Y_test, labels)]
        row += dsl[n * len(alphas) : (n + 1) * len(alphas)] if dsl_episodes else [""] * len(alphas)
        rows.append(row)
    best = max(rows, key=lambda r: (r[3], -r[0]))[0]
    table = Table(
        f"operating_point_{mode}",
        f"Decision bias of the {mode}-observation MLC-SEFRON (validation seed {validation_seed})",
        ["bias_ms", "label_accuracy", "macro_f1", "micro_f1", "dsl_alpha0", "dsl_alpha0.5"],
        rows,
        f"Best micro-F1 at bias {best} ms.",
        extra={
            "model": shown_path(model_path),
            "model_digest": file_digest(model_path),
            "validation_seed": validation_seed,
            "validation_scenarios": validation_scenarios,
            "dsl_episodes": dsl_episodes,
            "criterion": "max micro-F1",
            "chosen_bias_ms": best,
        },
    )
    return table, best
