"""The paper's studies as pure functions: settings in, a ``report.Table`` out.

Each study evaluates policies on the same evaluation scenarios (``experiments.evaluation``)
and returns its table (with a figure where the paper has one); the commands under
``experiments.commands`` only parse flags, call one of these and write the table with
``report.write_table``.

- ``table1``: expert vs DSL, with and without the neighbour effect (paper Table I);
- ``table2``: mean and 3 sigma over many runs, with the partitioning baselines (Table II);
- ``scalability``: success against team size, networks trained with 5 (Fig. 6);
- ``alpha_sweep``: DSL success against the neighbour-effect weight;
- ``ablation``: the same pipeline with the network's, the expert's and all-seen labels;
- ``faults``: DSL success under message loss, latency and crashed defenders.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from worldsim.world_core import DEFAULT_ALPHA

from .artifacts import load_model_for, resolve_model_path
from .evaluation import PolicySpec, success_of
from .report import Figure, Panel, Series, Table, mean_3sigma, provenance

__all__ = ["StudySettings", "table1", "table2", "scalability", "alpha_sweep", "ablation", "faults"]

MODES = ("full", "partial")


@dataclass(frozen=True, eq=False)
class StudySettings:
    """What every study shares: ``episodes`` evaluation scenarios of seed ``seed``, the
    MLC-SEFRON file per observation mode (``models``; empty: the shipped ones), the DSL's
    CBBA ``score`` and the number of worker processes."""

    episodes: int
    seed: int = 1
    models: dict[str, str] = field(default_factory=dict)
    score: str = "paper"
    workers: int = 1

    def model(self, mode: str) -> str:
        """The model path of ``mode``, checked now (one clear error, not one in a worker)."""
        path = resolve_model_path(mode, self.models.get(mode))
        load_model_for(mode, path)
        return str(path)

    def dsl(self, mode: str, alpha: float, **changes) -> PolicySpec:
        return PolicySpec("dsl", mode, self.model(mode), alpha, self.score, **changes)

    def mean(self, spec: PolicySpec, n_defenders: int | None = None, seed: int | None = None) -> float:
        return float(self.success(spec, n_defenders, seed).mean())

    def success(self, spec: PolicySpec, n_defenders: int | None = None, seed: int | None = None) -> np.ndarray:
        return success_of(spec, self.episodes, self.seed if seed is None else seed, n_defenders=n_defenders,
                          workers=self.workers)

    def provenance(self, **fields) -> dict:
        models = {mode: resolve_model_path(mode, self.models.get(mode)) for mode in MODES}
        return provenance(models, episodes=self.episodes, seed=self.seed, score=self.score, **fields)


def table1(s: StudySettings, alpha: float = DEFAULT_ALPHA) -> Table:
    expert, optimum = s.mean(PolicySpec("expert")), s.mean(PolicySpec("optimal"))
    rows = []
    for mode in MODES:
        dsl = s.mean(s.dsl(mode, 0.0))
        nb = s.mean(s.dsl(mode, alpha))
        rows.append([f"{mode} observation", expert, dsl, nb, 100 * nb / expert, optimum])
    return Table("table1", f"Table I: success % over {s.episodes} scenarios (seed {s.seed})",
                 ["observation", "expert", "DSL", f"DSL+nb (alpha={alpha})", "learning efficiency %", "optimum"], rows,
                 "The expert and the optimum are centralised and see everything; they do not depend on the "
                 "observation mode, so both rows show the same value.", extra={"alpha": alpha})


def table2(s: StudySettings, alpha: float = DEFAULT_ALPHA) -> Table:
    cells = [("Naive partitioning", PolicySpec("naive")),
             ("Adaptive partitioning (reconstruction)", PolicySpec("adaptive")),
             ("Expert (centralised)", PolicySpec("expert")),
             ("DSL, full observation", s.dsl("full", alpha)),
             ("DSL, partial observation", s.dsl("partial", alpha)),
             ("Exact optimum", PolicySpec("optimal"))]
    rows = [[label, *mean_3sigma(s.success(spec))] for label, spec in cells]
    return Table("table2", f"Table II: success % (mean, 3 sigma) over {s.episodes} runs (seed {s.seed})",
                 ["policy", "mean success %", "3 sigma"], rows, extra={"alpha": alpha})


def scalability(s: StudySettings, teams: list[int], alpha: float = DEFAULT_ALPHA) -> Table:
    rows = []
    for size in teams:
        row = [size, s.mean(PolicySpec("expert"), size), s.mean(PolicySpec("optimal"), size)]
        row += [s.mean(s.dsl(mode, alpha), size) for mode in ("partial", "full")]
        rows.append(row)
    panels = tuple(Panel(0, (Series(1, "Expert (STMTA)"), Series(col, "DSL (trained with 5)", "-s"),
                             Series(2, "Exact optimum", ":", color="gray")), "defenders",
                         "success %" if col == 3 else "", title, legend=col == 3)
                   for col, title in ((3, "(a) partial observation"), (4, "(b) full observation")))
    return Table("scalability", f"Scalability: success % vs team size ({s.episodes} scenarios each, seed {s.seed})",
                 ["defenders", "expert", "optimum", "DSL partial", "DSL full"], rows,
                 "DSL networks were trained with 5 defenders and not retrained.",
                 Figure(panels, size=(9.0, 3.6), sharey=True), extra={"alpha": alpha, "teams": teams})


def alpha_sweep(s: StudySettings, alphas: list[float]) -> Table:
    rows = [[a, s.mean(s.dsl("partial", a)), s.mean(s.dsl("full", a))] for a in alphas]
    best = {mode: rows[int(np.argmax([r[i] for r in rows]))][0] for i, mode in ((1, "partial"), (2, "full"))}
    figure = Figure((Panel(0, (Series(1, "partial"), Series(2, "full", "-s")), "alpha (neighbour effect)",
                           "DSL success %"),))
    return Table("alpha_sweep", f"Neighbour effect: DSL success % vs alpha ({s.episodes} scenarios, seed {s.seed})",
                 ["alpha", "DSL partial", "DSL full"], rows,
                 f"Best alpha: partial {best['partial']}, full {best['full']}.", figure, extra={"alphas": alphas})


def ablation(s: StudySettings, alpha: float = DEFAULT_ALPHA) -> Table:
    expert, optimum = s.mean(PolicySpec("expert")), s.mean(PolicySpec("optimal"))
    rows = []
    for mode in MODES:
        row = [f"{mode} observation"]
        for labels in ("network", "expert", "seen"):
            for a in (0.0, alpha):
                row.append(s.mean(s.dsl(mode, a, labels=labels)))
        rows.append(row + [expert, optimum])
    a = alpha
    header = ["observation", "MLC-SEFRON labels", f"MLC-SEFRON, alpha={a}", "expert labels", f"expert labels, alpha={a}",
              "all seen", f"all seen, alpha={a}", "expert", "optimum"]
    return Table("ablation", f"DSL with three sources of zone labels, success % over {s.episodes} scenarios "
                 f"(seed {s.seed})", header, rows,
                 "Expert labels = each defender's zone labels from the expert's plan at t = 0 (a perfect "
                 "classifier); all seen = 1 for every observed zone holding an intruder.", extra={"alpha": a})


def faults(s: StudySettings, mode: str, losses: list[float], latencies_ms: list[float], crashes: list[int],
           seeds: int = 3, kill_time: float = 2.0, alpha: float = DEFAULT_ALPHA) -> Table:
    base = s.dsl(mode, alpha, kill_time=kill_time)
    sweeps = [("loss", "loss", losses, lambda v: {"loss": v}),
              ("latency_ms", "latency (ms)", latencies_ms, lambda v: {"round_s": v / 1000.0}),
              ("crashes", "defenders killed", crashes, lambda v: {"kills": v})]
    rows = []
    for key, _, values, change in sweeps:
        for v in values:
            spec = replace(base, **change(v))
            per_seed = [s.mean(spec, seed=s.seed + k) for k in range(seeds)]
            rows.append([key, v, float(np.mean(per_seed)), float(np.std(per_seed)), len(per_seed)])
    panels = tuple(Panel(1, (Series(2, yerr=3),), label, f"DSL success % ({mode})" if n == 0 else "",
                         where=lambda r, key=key: r[0] == key, legend=False)
                   for n, (key, label, _, _) in enumerate(sweeps))
    return Table("faults", f"DSL ({mode} observation) under faults, {s.episodes} scenarios x {seeds} seeds per cell",
                 ["fault", "value", "mean success %", "std over seeds", "seeds"], rows,
                 figure=Figure(panels, size=(11.0, 3.4), sharey=True),
                 extra={"observation": mode, "alpha": alpha, "seeds": seeds, "kill_time": kill_time,
                        "driver": "in-process lock-step"})
