"""The paper's studies (and the ones that explain them) as pure functions: settings in, a
``report.Table`` out.

Each study evaluates policies on the same evaluation scenarios (``experiments.evaluation``)
and returns its table (with a figure where there is one); the commands under
``experiments.commands`` only parse flags, call one of these and write the table with
``report.write_table``. Two DSL pipelines appear side by side (``agents.defender_core``):

- the **paper's** (``PAPER``): the network's labels gate which intruders a defender may bid
  on, the paper's cost, one decision at t = 0, as the paper describes it;
- the **priority** pipeline, re-deciding over time (the defaults of ``PolicySpec``): the
  network's calibrated confidence is a bonus on a capture-aware score over every intruder
  a defender knows. Its *all-seen* control is the same pipeline with a confidence of 1
  for every observed intruder (no learning): the learning earns its place only where the
  network beats it.

Studies: ``table1`` (paper Table I), ``table2`` (Table II), ``scalability`` (Fig. 6),
``alpha_sweep`` and ``priority_sweep`` (how the defaults were chosen, on validation seed
2), ``ablation`` (labels and pipelines crossed), ``faults`` (loss, latency, crashes) and
``faults_realtime`` (its loss sweep on a real-time swarm over Zenoh, beside lock-step).

Beside the mean success %, every table gives the share of episodes in which every
intruder was captured ("all captured %", ``report.all_captured``) for the same cells, in
columns after the existing ones. With a plug-in labeller (``StudySettings.labeller``,
``experiments.plugins``) it takes the MLC-SEFRON's place in every DSL column.
"""

from __future__ import annotations

import json
import os
from concurrent.futures import Executor
from dataclasses import dataclass, field, replace
from importlib import metadata
from pathlib import Path
from typing import Callable, Mapping, TypeVar

import numpy as np

from dpdp.protocol.errors import ConfigError
from dpdp.protocol.geometry import OBSERVATION_ZONES, check_observation
from dpdp.worldsim.params import WorldParams

from . import plugins
from .artifacts import load_model_for, resolve_model_path
from .evaluation import PolicySpec, successes_of
from .progress import Progress
from .report import Figure, Panel, Series, Table, all_captured, mean_3sigma, provenance
from .run_config import RunConfig

__all__ = [
    "Cell",
    "StudySettings",
    "PAPER",
    "ONCE",
    "table1",
    "table2",
    "scalability",
    "alpha_sweep",
    "priority_sweep",
    "ablation",
    "faults",
    "faults_realtime",
    "fault_spec",
    "FAULT_PIPELINES",
]

MODES = ("full", "partial")
#: One decision at t = 0 (plus re-auctions after losses), as the paper's DSL.
ONCE = {"replan_s": 0.0, "replan_on_sight": False}
#: The paper's pipeline as the paper runs it: labels gate the tasks, its cost, t = 0 only.
PAPER = {"pipeline": "paper", **ONCE}
#: The pipelines of the fault study (``faults``): name -> the PolicySpec changes of the DSL.
#: The paper's gate re-decides over time like the others (only the labels and the gate differ).
FAULT_PIPELINES = {
    "priority": {},
    "gate-mlc": {"pipeline": "paper", "alpha": 0.0},
    "gate-local": {"pipeline": "paper", "alpha": 0.0, "labels": "local-expert"},
    "all-seen": {"labels": "seen"},
    "hybrid": {"pipeline": "hybrid", "labels": "local-expert"},
}
FAULT_LABELS = {
    "priority": "DSL priority (MLC-SEFRON)",
    "gate-mlc": "gate, MLC-SEFRON",
    "gate-local": "gate, local expert",
    "all-seen": "priority, all seen",
    "hybrid": "hybrid (local expert)",
}
#: A study's progress bar appears once it has run this long, s.
PROGRESS_DELAY_S = 3.0
K = TypeVar("K")


@dataclass(frozen=True)
class Cell:
    """One cell of a study: ``spec`` on the evaluation scenarios of ``seed`` (None: the
    study's) with a team of ``n_defenders`` (None: the world's)."""

    spec: PolicySpec
    n_defenders: int | None = None
    seed: int | None = None


@dataclass(frozen=True, eq=False)
class StudySettings:
    """What every study shares: ``episodes`` evaluation scenarios of seed ``seed`` in
    ``world`` (its team size is the default of every cell), the MLC-SEFRON file per
    observation mode (``models``; empty: the shipped ones), the executor that runs the
    scenarios (``experiments.executor``; None: this process) and whether to show progress
    on stderr (None: when stderr is a terminal; it appears after a few seconds), labelled
    ``label``. ``chunk`` scenarios of one cell make one job; results do not depend on it.
    ``labeller``: a plug-in spec (``experiments.plugins``) that replaces the MLC-SEFRON in
    the DSL cells with network labels (None: the MLC-SEFRON of ``models``)."""

    episodes: int
    seed: int = 1
    models: dict[str, str | None] = field(default_factory=dict)
    executor: Executor | None = None
    world: WorldParams = WorldParams()
    progress: bool | None = None
    label: str = "study"
    chunk: int = 50
    labeller: str | None = None

    def __post_init__(self) -> None:
        for name, low in (("episodes", 1), ("seed", 0), ("chunk", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ConfigError(f"--{name}: must be an integer >= {low}, got {value!r}")
        object.__setattr__(self, "_checked", {})
        if self.labeller:
            plugins.parse(self.labeller)  # a malformed spec or a missing file fails now

    @property
    def learner(self) -> str:
        """What gives the DSL's labels, as the tables name it."""
        return f"plug-in {self.labeller}" if self.labeller else "MLC-SEFRON"

    def plugin(self, mode: str) -> str:
        """The canonical spec of the plug-in labeller, loaded and probed once for ``mode``
        (one clear error, not one in a worker)."""
        key = ("labeller", mode)
        if key not in self._checked:
            plugin, _ = plugins.check(self.labeller, mode)
            self._checked[key] = plugin.spec
        return self._checked[key]

    def model(self, mode: str) -> str:
        """The model path of ``mode``, checked once (one clear error, not one in a worker)."""
        if mode not in self._checked:
            path = resolve_model_path(mode, self.models.get(mode))
            load_model_for(mode, path, calibrated=True)
            self._checked[mode] = str(path)
        return self._checked[mode]

    def dsl(self, mode: str, **changes) -> PolicySpec:
        """The DSL with the network of ``mode`` (priority pipeline defaults unless changed)."""
        if changes.get("labels", "network") != "network":
            return PolicySpec("dsl", mode, "", **changes)
        if self.labeller:
            return PolicySpec("dsl", mode, "", labeller=self.plugin(mode), **changes)
        return PolicySpec("dsl", mode, self.model(mode), **changes)

    def team(self, n_defenders: int | None) -> WorldParams:
        """The study's world with a team of ``n_defenders`` (None: the world's own)."""
        return self.world if n_defenders is None else self.world.for_team(n_defenders)

    def successes(self, cells: Mapping[K, PolicySpec | Cell]) -> dict[K, np.ndarray]:
        """Per-scenario success % of every cell, all cells run at once on the executor;
        the keys of ``cells`` in their order."""
        cells = {k: c if isinstance(c, Cell) else Cell(c) for k, c in cells.items()}
        worlds = {k: self.team(c.n_defenders) for k, c in cells.items()}
        for k, c in cells.items():
            check_observation(c.spec.observation if c.spec.name == "dsl" else "", worlds[k].n_segments)
        triples = [(c.spec, worlds[k], self.seed if c.seed is None else c.seed) for k, c in cells.items()]
        with Progress(
            len(triples) * self.episodes,
            f"{self.label}: {len(triples)} cells x {self.episodes} scenarios",
            enabled=self.progress,
            delay_s=PROGRESS_DELAY_S,
        ) as bar:
            values = successes_of(triples, self.episodes, self.executor, bar, self.chunk)
        return dict(zip(cells, values))

    def means(self, cells: Mapping[K, PolicySpec | Cell]) -> dict[K, float]:
        """Mean success % of every cell (``successes``)."""
        return {k: float(v.mean()) for k, v in self.successes(cells).items()}

    def means_all_captured(self, cells: Mapping[K, PolicySpec | Cell]) -> tuple[dict[K, float], dict[K, float]]:
        """Mean success % and all-captured % (``report.all_captured``) of every cell, one run."""
        success = self.successes(cells)
        return ({k: float(v.mean()) for k, v in success.items()}, {k: all_captured(v) for k, v in success.items()})

    def success(self, spec: PolicySpec, n_defenders: int | None = None, seed: int | None = None) -> np.ndarray:
        return self.successes({0: Cell(spec, n_defenders, seed)})[0]

    def mean(self, spec: PolicySpec, n_defenders: int | None = None, seed: int | None = None) -> float:
        return float(self.success(spec, n_defenders, seed).mean())

    def provenance(self, **fields) -> dict:
        if self.labeller:  # the plug-in replaces the networks: no model file is used
            plugin = plugins.parse(self.labeller)
            fields = {"labeller": {"spec": self.labeller, "digest": plugin.digest()}, **fields}
            return provenance({}, episodes=self.episodes, seed=self.seed, world=self.world.to_dict(), **fields)
        models = {mode: resolve_model_path(mode, self.models.get(mode)) for mode in MODES}
        return provenance(models, episodes=self.episodes, seed=self.seed, world=self.world.to_dict(), **fields)


#: What every table's notes say about its all-captured columns.
ALL_CAPTURED_NOTE = "All captured %: the share of episodes in which every intruder was captured."


def _all_captured_header(names: list[str]) -> list[str]:
    """The headers of the all-captured columns of the success columns ``names``."""
    return [f"all captured % ({name})" for name in names]


def _defaults() -> dict:
    d = PolicySpec("dsl")
    return {
        "bonus": d.bonus,
        "urgency": d.urgency,
        "replan_s": d.replan_s,
        "replan_on_sight": d.replan_on_sight,
        "alpha_priority": d.decision.neighbour_alpha,
        "alpha_paper": replace(d, pipeline="paper").decision.neighbour_alpha,
        "prior": d.prior,
    }


def table1(s: StudySettings) -> Table:
    """Expert vs the paper's DSL (without / with the neighbour effect) vs the priority DSL
    and its all-seen control, both observation modes (paper Table I)."""
    cells = {"expert": PolicySpec("expert"), "optimum": PolicySpec("optimal")}
    for mode in MODES:
        cells |= {
            (mode, "paper"): s.dsl(mode, **PAPER, alpha=0.0),
            (mode, "paper_nb"): s.dsl(mode, **PAPER),
            (mode, "dsl"): s.dsl(mode),
            (mode, "seen"): s.dsl(mode, labels="seen"),
            (mode, "gate_local"): s.dsl(mode, **FAULT_PIPELINES["gate-local"]),
            (mode, "hybrid"): s.dsl(mode, **FAULT_PIPELINES["hybrid"]),
        }
    m, a = s.means_all_captured(cells)
    expert, optimum = m["expert"], m["optimum"]
    rows = []
    for mode in MODES:
        paper, paper_nb, dsl, seen, gate_local, hybrid = (
            m[mode, k] for k in ("paper", "paper_nb", "dsl", "seen", "gate_local", "hybrid")
        )
        rows.append(
            [
                f"{mode} observation",
                expert,
                paper,
                paper_nb,
                dsl,
                seen,
                dsl - seen,
                100 * dsl / expert,
                gate_local,
                hybrid,
                optimum,
                a["expert"],
                *(a[mode, k] for k in ("paper", "paper_nb", "dsl", "seen", "gate_local", "hybrid")),
                a["optimum"],
            ]
        )
    d = _defaults()
    policies = [
        "expert",
        "paper DSL",
        f"paper DSL + nb (alpha={d['alpha_paper']})",
        f"DSL (priority, {s.learner})",
        "same pipeline, all seen",
    ]
    local = ["gate, local expert", "hybrid, local expert"]
    return Table(
        "table1",
        f"Table I: success % over {s.episodes} scenarios (seed {s.seed})",
        [
            "observation",
            *policies,
            "learning gain (points)",
            "learning efficiency %",
            *local,
            "optimum",
            *_all_captured_header([*policies, *local, "optimum"]),
        ],
        rows,
        "Paper DSL: the network's labels gate the tasks, the paper's cost, one decision at t = 0. "
        "DSL (priority): every known intruder is a task, the network's calibrated confidence is a bonus "
        f"({d['bonus']} rad) on a capture-aware score with urgency {d['urgency']} rad/s, re-deciding every "
        f"{d['replan_s']} s{' and on first sightings' if d['replan_on_sight'] else ''}. All seen: the "
        "same pipeline with confidence 1 for every observed intruder (no learning). Learning gain = DSL "
        "minus all seen; learning efficiency = DSL / expert. Local expert: no learning, each defender solves "
        "the expert on its own view; the gate with its labels (alpha 0) and the hybrid pipeline (its plan as "
        f"a prior of {d['prior']} rad when neighbours are heard, flown when none is) re-decide like the "
        "priority DSL. The expert and the optimum are centralised and see everything, so both rows show the "
        f"same value. {ALL_CAPTURED_NOTE}",
        extra={"defaults": d},
    )


def table2(s: StudySettings) -> Table:
    cells = [
        ("Naive partitioning", PolicySpec("naive")),
        ("Adaptive partitioning (reconstruction)", PolicySpec("adaptive")),
        ("Expert (centralised, t = 0)", PolicySpec("expert")),
        ("Expert (centralised, re-deciding)", PolicySpec("expert-replan")),
        ("DSL, full observation", s.dsl("full")),
        ("DSL, partial observation", s.dsl("partial")),
        ("Paper DSL + nb, full observation", s.dsl("full", **PAPER)),
        ("Paper DSL + nb, partial observation", s.dsl("partial", **PAPER)),
        ("Exact optimum (t = 0)", PolicySpec("optimal")),
    ]
    success = s.successes(dict(cells))
    rows = [[label, *mean_3sigma(success[label]), all_captured(success[label])] for label, _ in cells]
    return Table(
        "table2",
        f"Table II: success % (mean, 3 sigma) over {s.episodes} runs (seed {s.seed})",
        ["policy", "mean success %", "3 sigma", "all captured %"],
        rows,
        "DSL = the priority pipeline re-deciding over time (Table I); the re-deciding expert plans at the same "
        f"decision times. 3 sigma is of the per-scenario success. {ALL_CAPTURED_NOTE}",
        extra={"defaults": _defaults()},
    )


def scalability(s: StudySettings, teams: list[int]) -> Table:
    for size in teams:
        if size < 1:
            raise ConfigError(f"--teams: a team needs at least one defender, got {size}")
        s.team(size)  # a team larger than the circle is an error now, not after the smaller teams ran
    # full observation exists only on the paper's circle: on another its columns are nan
    modes = [mode for mode in ("partial", "full") if mode != "full" or s.world.n_segments == OBSERVATION_ZONES["full"]]
    specs = {"expert": PolicySpec("expert"), "optimal": PolicySpec("optimal")}
    for mode in modes:
        specs |= {("dsl", mode): s.dsl(mode), ("seen", mode): s.dsl(mode, labels="seen")}
    m, a = s.means_all_captured({(size, k): Cell(spec, size) for size in teams for k, spec in specs.items()})
    columns = ["expert", "optimal", ("dsl", "partial"), ("seen", "partial"), ("dsl", "full"), ("seen", "full")]
    rows = [
        [size, *(m.get((size, k), float("nan")) for k in columns), *(a.get((size, k), float("nan")) for k in columns)]
        for size in teams
    ]
    names = ["expert", "optimum", "DSL partial", "all seen partial", "DSL full", "all seen full"]
    panels = tuple(
        Panel(
            0,
            (
                Series(1, "Expert (STMTA)"),
                Series(col, "DSL (trained with 5)", "-s"),
                Series(col + 1, "same pipeline, all seen", "--", color="gray"),
                Series(2, "Exact optimum", ":", color="black"),
            ),
            "defenders",
            "success %" if col == 3 else "",
            title,
            legend=col == 3,
        )
        for col, title in ((3, "(a) partial observation"), (5, "(b) full observation"))
    )
    return Table(
        "scalability",
        f"Scalability: success % vs team size ({s.episodes} scenarios each, seed {s.seed})",
        ["defenders", *names, *_all_captured_header(names)],
        rows,
        "DSL networks were trained with 5 defenders on 36 segments and not retrained"
        f"{'' if 'full' in modes else f'; full observation needs the 36-segment circle (nan on {s.world.n_segments})'}. "
        f"{ALL_CAPTURED_NOTE}",
        Figure(panels, size=(9.0, 3.6), sharey=True),
        extra={"teams": teams, "defaults": _defaults()},
    )


def alpha_sweep(s: StudySettings, alphas: list[float]) -> Table:
    """The neighbour-effect weight in both pipelines (the paper's at t = 0, the priority one re-deciding)."""
    cells = [[s.dsl(mode, alpha=a, **extra) for extra in (PAPER, {}) for mode in ("partial", "full")] for a in alphas]
    m, ac = s.means_all_captured({(n, i): spec for n, specs in enumerate(cells) for i, spec in enumerate(specs)})
    rows = [
        [a] + [m[n, i] for i in range(len(specs))] + [ac[n, i] for i in range(len(specs))]
        for n, (a, specs) in enumerate(zip(alphas, cells))
    ]
    names = ["paper partial", "paper full", "priority partial", "priority full"]
    best = {
        name: rows[int(np.argmax([(r[i] + r[i + 1]) / 2 for r in rows]))][0]
        for i, name in ((1, "paper"), (3, "priority"))
    }
    figure = Figure(
        (
            Panel(
                0,
                (
                    Series(1, "paper, partial"),
                    Series(2, "paper, full", "-s"),
                    Series(3, "priority, partial", "--o"),
                    Series(4, "priority, full", "--s"),
                ),
                "alpha (neighbour effect)",
                "DSL success %",
            ),
        )
    )
    return Table(
        "alpha_sweep",
        f"Neighbour effect: DSL success % vs alpha ({s.episodes} scenarios, seed {s.seed})",
        ["alpha", *names, *_all_captured_header(names)],
        rows,
        f"Best alpha (mean of both modes): paper pipeline {best['paper']}, priority pipeline "
        f"{best['priority']}. {ALL_CAPTURED_NOTE}",
        figure,
        extra={"alphas": alphas, "best": best},
    )


def priority_sweep(
    s: StudySettings, bonuses: list[float], urgencies: list[float], replans: list[tuple[float, bool]]
) -> Table:
    """The priority pipeline's score weights and decision times, with the network and with
    all-seen labels. Rows: every (bonus, urgency) at the default decision times, then every
    (replan_s, on sight) at the best (bonus, urgency) of the network."""
    d = _defaults()
    for b in bonuses:  # every cell's settings are valid before the first cell runs
        for u in urgencies:
            s.dsl("partial", bonus=b, urgency=u)
    for replan_s, sight in replans:
        s.dsl("partial", replan_s=replan_s, replan_on_sight=sight)

    def rows_of(settings: list[tuple[float, float, float, bool]]) -> list[list]:
        """One row per (bonus, urgency, replan_s, on sight), all run as one batch."""
        cells = {}
        for n, (bonus, urgency, replan_s, sight) in enumerate(settings):
            knobs = {"bonus": bonus, "urgency": urgency, "replan_s": replan_s, "replan_on_sight": sight}
            for mode in ("partial", "full"):
                cells[n, "net", mode] = s.dsl(mode, **knobs)
                cells[n, "seen", mode] = s.dsl(mode, labels="seen", **knobs)
        m, a = s.means_all_captured(cells)
        out = []
        for n, (bonus, urgency, replan_s, sight) in enumerate(settings):
            net = [m[n, "net", mode] for mode in ("partial", "full")]
            seen = [m[n, "seen", mode] for mode in ("partial", "full")]
            out.append(
                [
                    bonus,
                    urgency,
                    replan_s,
                    str(sight),
                    *net,
                    float(np.mean(net)),
                    *seen,
                    float(np.mean(seen)),
                    *(a[n, src, mode] for src in ("net", "seen") for mode in ("partial", "full")),
                ]
            )
        return out

    rows = rows_of([(b, u, d["replan_s"], d["replan_on_sight"]) for u in urgencies for b in bonuses])
    best = max(rows, key=lambda r: r[6])
    rows += rows_of(
        [
            (best[0], best[1], replan_s, sight)
            for replan_s, sight in replans
            if (replan_s, str(sight)) != (best[2], best[3])
        ]
    )
    chosen = max(rows, key=lambda r: r[6])
    return Table(
        "priority_sweep",
        f"Priority pipeline: score weights and decision times ({s.episodes} validation scenarios, seed {s.seed})",
        [
            "bonus (rad)",
            "urgency (rad/s)",
            "replan_s",
            "on sight",
            "network partial",
            "network full",
            "network mean",
            "all seen partial",
            "all seen full",
            "all seen mean",
            *_all_captured_header(["network partial", "network full", "all seen partial", "all seen full"]),
        ],
        rows,
        f"Best mean with the network: bonus {chosen[0]}, urgency {chosen[1]}, replan every {chosen[2]} s, "
        f"on first sightings {chosen[3]}. With all-seen labels the bonus is the same for every observed "
        f"intruder. {ALL_CAPTURED_NOTE}",
        extra={"chosen": chosen[:4]},
    )


def ablation(s: StudySettings) -> Table:
    """The same pipelines with five sources of zone labels, both modes."""
    variants = [
        ("paper, t = 0, alpha 0", {**PAPER, "alpha": 0.0}),
        ("paper, t = 0, nb", PAPER),
        ("priority, t = 0", ONCE),
        ("priority, re-deciding", {}),
        ("priority, re-deciding, no urgency", {"urgency": 0.0}),
        ("hybrid, re-deciding", {"pipeline": "hybrid"}),
    ]
    sources = [
        ("network", {}),
        ("network 0/1", {"confidence": "hard"}),
        ("all seen", {"labels": "seen"}),
        ("expert", {"labels": "expert"}),
        ("local expert", {"labels": "local-expert"}),
    ]

    def applicable(extra, src) -> bool:
        # the paper's and the hybrid's labels are 0/1 already
        return not (extra.get("pipeline") in ("paper", "hybrid") and src.get("confidence") == "hard")

    cells = {"expert": PolicySpec("expert"), "optimum": PolicySpec("optimal")}
    for mode in MODES:
        cells[mode, "replan"] = PolicySpec("expert-replan", mode)
        cells |= {
            (mode, v, i): s.dsl(mode, **extra, **src)
            for v, (_, extra) in enumerate(variants)
            for i, (_, src) in enumerate(sources)
            if applicable(extra, src)
        }
    m, a = s.means_all_captured(cells)
    rows = []
    for mode in MODES:
        for v, (name, extra) in enumerate(variants):
            row = [m.get((mode, v, i), float("nan")) for i in range(len(sources))]  # nan: not applicable
            rows.append(
                [
                    mode,
                    name,
                    *row,
                    row[0] - row[2],
                    m["expert"],
                    m[mode, "replan"],
                    m["optimum"],
                    *(a.get((mode, v, i), float("nan")) for i in range(len(sources))),
                    a["expert"],
                    a[mode, "replan"],
                    a["optimum"],
                ]
            )
    labels = [f"{s.learner} (soft)", f"{s.learner} (0/1)", "all seen", "expert labels", "local expert"]
    baselines = ["expert (t = 0)", "expert (re-deciding)", "optimum"]
    header = [
        "observation",
        "pipeline",
        *labels,
        "learning gain",
        *baselines,
        *_all_captured_header(labels + baselines),
    ]
    return Table(
        "ablation",
        f"DSL with five sources of zone labels, success % over {s.episodes} scenarios (seed {s.seed})",
        header,
        rows,
        "Expert labels = the expert's own assignment for that defender, re-solved from the world's state "
        "at each decision (a perfect classifier of the training labels). All seen = 1 for every observed "
        "zone holding an intruder. Local expert = the expert solved on the defender's own view (no learning, "
        "no world). Learning gain = MLC-SEFRON (soft) minus all seen (for the paper's "
        f"pipeline the network's labels are 0/1). nan: not applicable. {ALL_CAPTURED_NOTE}",
        extra={"defaults": _defaults()},
    )


def fault_spec(s: StudySettings, mode: str, name: str, prior: float | None = None, **fault) -> PolicySpec:
    """The DSL cell of pipeline ``name`` (``FAULT_PIPELINES``) in observation ``mode`` under
    ``fault`` (``PolicySpec`` fields: loss, round_s, kills, kill_time, partition...), as the
    fault studies build it; ``prior``: the hybrid pipeline's (None: its default)."""
    knobs = {**FAULT_PIPELINES[name], **({} if prior is None or name != "hybrid" else {"prior": prior})}
    return s.dsl(mode, **knobs, **fault)


def _check_pipelines(pipelines: list[str]) -> None:
    unknown = sorted(set(pipelines) - set(FAULT_PIPELINES))
    if unknown or not pipelines:
        raise ConfigError(f"--pipelines: unknown {unknown or pipelines}; known: {sorted(FAULT_PIPELINES)}")


def faults(
    s: StudySettings,
    modes: list[str],
    losses: list[float],
    latencies_ms: list[float],
    crashes: list[int],
    partitions: list[str],
    pipelines: list[str],
    seeds: int = 1,
    kill_time: float = 2.0,
    partition_size: int = 2,
    window_s: tuple[float, float] = (2.5, 5.0),
    prior: float | None = None,
) -> Table:
    """Every pipeline of ``pipelines`` (``FAULT_PIPELINES``) in every observation mode of
    ``modes`` under message loss, latency (``round_s``), crashed defenders and partitions
    (defenders 0..partition_size-1 cut off from the rest: "t0" from the start, "window"
    during ``window_s``), each on the lock-step in-process driver; a row per (mode, fault,
    value) with one column per pipeline (the mean over ``seeds`` seeds)."""
    _check_pipelines(pipelines)
    bad = sorted(set(partitions) - {"t0", "window"})
    if bad:
        raise ConfigError(f"--partitions: unknown {bad}; known: t0, window")
    if not 0 <= window_s[0] <= window_s[1]:
        raise ConfigError(f"--partition-window: expected FROM <= TO, s, got {window_s}")
    cut = {
        "t0": {"partition": partition_size, "partition_from_s": 0.0, "partition_to_s": None},
        "window": {"partition": partition_size, "partition_from_s": window_s[0], "partition_to_s": window_s[1]},
    }
    sweeps = [
        ("loss", losses, lambda v: {"loss": v}),
        ("latency_ms", latencies_ms, lambda v: {"round_s": v / 1000.0}),
        ("crashes", crashes, lambda v: {"kills": int(v)}),
        ("partition", partitions, lambda v: cut[v]),
    ]
    cells = {}
    for mode in modes:
        for key, values, change in sweeps:
            for n, v in enumerate(values):
                for name in pipelines:
                    spec = fault_spec(s, mode, name, prior, kill_time=kill_time, **change(v))
                    for k in range(seeds):
                        cells[mode, key, n, name, k] = Cell(spec, seed=s.seed + k)
    m, a = s.means_all_captured(cells)
    rows = []
    for mode in modes:
        for key, values, _ in sweeps:
            for n, v in enumerate(values):
                rows.append(
                    [
                        mode,
                        key,
                        v if key != "partition" else ("from t = 0" if v == "t0" else f"{window_s[0]}-{window_s[1]} s"),
                        *(float(np.mean([m[mode, key, n, name, k] for k in range(seeds)])) for name in pipelines),
                        *(float(np.mean([a[mode, key, n, name, k] for k in range(seeds)])) for name in pipelines),
                    ]
                )
    series = tuple(
        Series(3 + i, FAULT_LABELS[name], ("-o", "-s", "--o", ":", "-D")[i % 5]) for i, name in enumerate(pipelines)
    )
    panels = tuple(
        Panel(
            2,
            series,
            {"loss": "message loss", "latency_ms": "latency (ms)", "crashes": "defenders killed"}[key],
            "success %" if j == 0 else "",
            f"{mode} observation",
            where=lambda r, key=key, mode=mode: r[0] == mode and r[1] == key,
            legend=j == 0,
        )
        for j, (mode, key) in enumerate(
            (mode, key) for mode in modes for key, values, _ in sweeps[:3] if len(values) > 1
        )
    )
    d = _defaults()
    return Table(
        "faults",
        f"Pipelines under faults, in-process lock-step, {s.episodes} scenarios x {seeds} seed(s) "
        f"per cell (seed {s.seed})",
        [
            "observation",
            "fault",
            "value",
            *(FAULT_LABELS[p] for p in pipelines),
            *_all_captured_header([FAULT_LABELS[p] for p in pipelines]),
        ],
        rows,
        "Loss: every defender-to-defender message is dropped with that probability (the seeded channel "
        "model). Latency: plans take effect after the auction's rounds of that many ms each. Crashes: "
        f"defenders killed at {kill_time} s. Partition: defenders 0..{partition_size - 1} cut off from the "
        "others (both ways), from t = 0 or during the window. Gate = the paper's pipeline (labels gate the "
        "tasks, its cost, alpha 0), re-deciding like the others; local expert = the expert solved on the "
        "defender's own view; hybrid = a local plan (the local expert's, or the defender's chain in the "
        "expert on the views its neighbours shared) as a prior when heard, flown when no neighbour is "
        f"heard (agents.defender_core). {ALL_CAPTURED_NOTE}",
        figure=Figure(panels, size=(4.2 * max(1, len(panels)), 3.6), sharey=True) if panels else None,
        extra={
            "observations": modes,
            "seeds": seeds,
            "kill_time": kill_time,
            "pipelines": pipelines,
            "partition_size": partition_size,
            "partition_window_s": list(window_s),
            "prior": d["prior"] if prior is None else prior,
            "driver": "in-process lock-step",
            "defaults": d,
        },
    )


def _episode_records(run_dir: Path, episodes: int) -> list[dict]:
    """The records of the episodes a run completed (``episode_NNNN.json`` of its directory,
    ended and not aborted), in episode order."""
    records = []
    for e in range(episodes):
        f = run_dir / f"episode_{e:04d}.json"
        rec = json.loads(f.read_text()) if f.exists() else None
        if rec is not None and rec.get("ended") and not rec.get("aborted"):
            records.append(rec)
    return records


def _timing_of(records: list[dict]) -> dict:
    """What a run's episode records say about time: decisions per episode, the mean delay
    from a decision's tick to the tick its plans took effect (ms of simulated time), the
    mean CBBA rounds per decision and the mean wall ms per auction (swarm runs only; nan
    without)."""
    delays = [
        (d["applied_tick"] - d["tick"]) * rec["tick_s"] * 1000.0
        for rec in records
        for d in rec["decision_log"]
        if d.get("applied_tick") is not None
    ]
    rounds = [d["rounds"] for rec in records for d in rec["decision_log"] if d.get("rounds")]
    walls = [a[2] * 1000.0 for rec in records for a in rec.get("auction_wall_s", [])]
    return {
        "decisions": float(np.mean([len(rec["decision_log"]) for rec in records])) if records else float("nan"),
        "plan_delay_ms": float(np.mean(delays)) if delays else float("nan"),
        "rounds": float(np.mean(rounds)) if rounds else float("nan"),
        "auction_wall_ms": float(np.mean(walls)) if walls else float("nan"),
    }


def _host() -> dict:
    """What a real-time result depends on besides the code: the CPUs and the Zenoh release."""
    try:
        zenoh = metadata.version("eclipse-zenoh")
    except metadata.PackageNotFoundError:
        zenoh = None
    return {"cpus": os.cpu_count(), "zenoh": zenoh}


def faults_realtime(
    s: StudySettings,
    modes: list[str],
    losses: list[float],
    pipelines: list[str],
    latency_ms: float,
    launch: Callable[[RunConfig], dict],
    lockstep: Callable[[RunConfig], dict],
    run_prefix: str,
    seeds: int = 1,
    prior: float | None = None,
    load: Callable[[], float] | None = None,
) -> Table:
    """The loss sweep of ``faults`` in real time over Zenoh, beside lock-step. Every (mode,
    pipeline, loss) cell, built as ``faults`` builds it (``fault_spec``), on the evaluation
    scenarios of seed ``s.seed`` (+ k for the k-th of ``seeds``), runs twice:

    - real time: ``launch`` (the swarm launcher, ``experiments.swarm.launch``) runs its
      ``PolicySpec.run_config`` with ``timing="realtime"`` and a fixed delay of
      ``latency_ms`` ms on every peer message, as processes over Zenoh;
    - lock-step: ``lockstep`` (``experiments.inprocess.run_inprocess``) runs the same
      cell lock-step, which gives the ``faults`` study's numbers for these episodes.

    Each takes a ``RunConfig`` and returns a summary whose ``out`` is its run directory;
    success and timing (``_timing_of``) are read from that directory's episode records,
    the lock-step ones on the episodes the real-time run completed. Run ``n`` is named
    ``<run_prefix>-<n>`` (its lock-step twin ``<run_prefix>-<n>-lockstep``); ``load``
    (the host's 1-minute load average) is read before each real-time run and recorded.
    A pipeline a swarm cannot run (all-seen's labels) is a ConfigError before any run."""
    _check_pipelines(pipelines)
    if not losses:
        raise ConfigError("--loss: the real-time sweep needs at least one loss probability")
    keys = [
        (mode, n, name, k) for mode in modes for n in range(len(losses)) for name in pipelines for k in range(seeds)
    ]
    configs = {}
    for i, key in enumerate(keys):
        mode, n, name, k = key
        spec = fault_spec(s, mode, name, prior, loss=losses[n])
        if spec.labels == "network" and not spec.labeller:
            s.model(mode)  # a missing model: one line now, not after the first runs
        try:
            configs[key] = tuple(
                spec.run_config(s.world, s.seed + k, s.episodes, f"{run_prefix}-{i:03d}{suffix}", timing, ms)
                for suffix, timing, ms in (("", "realtime", latency_ms), ("-lockstep", "lockstep", 0.0))
            )
        except ConfigError as exc:
            raise ConfigError(f"--timing realtime, pipeline {name}: {exc}") from None
    # every lock-step twin first (cheap, in this process), so that the real-time runs follow
    # one another with nothing else of the study on the CPU
    twin_records = {
        key: _episode_records(Path(lockstep(twin)["out"]), twin.episodes) for key, (_, twin) in configs.items()
    }
    runs, measured = [], {}
    for key, (realtime, _) in configs.items():
        before = load() if load else None
        summary = launch(realtime)
        records = _episode_records(Path(summary["out"]), realtime.episodes)
        done = {rec["episode"] for rec in records}
        twins = [r for r in twin_records[key] if r["episode"] in done]
        measured[key] = {
            "success": np.array([r["success"] for r in records], dtype=np.float64),
            "lockstep": np.array([r["success"] for r in twins], dtype=np.float64),
            "episodes": len(records),
            **_timing_of(records),
            **{f"lockstep_{k}": v for k, v in _timing_of(twins).items()},
        }
        mode, n, name, k = key
        runs.append(
            {
                "run_id": realtime.run_id,
                "observation": mode,
                "pipeline": name,
                "loss": losses[n],
                "seed": realtime.seed,
                "episodes_completed": len(records),
                "mean_success": float(measured[key]["success"].mean()) if records else None,
                "wall_s": summary.get("total_wall_s"),
                "load_1min_before": before,
                "config_digest": realtime.digest(),
            }
        )
    load_of = {key: r["load_1min_before"] for key, r in zip(configs, runs)}

    def pooled(mode, n, name, what, of=lambda v: float(v.mean()) if v.size else float("nan")) -> float:
        """Success (``of``) over the completed episodes of every seed together."""
        return of(np.concatenate([measured[mode, n, name, k][what] for k in range(seeds)]))

    def paired(mode, n, name) -> tuple[float, float]:
        """Real time minus lock-step, points, over the same episodes: the mean and its
        standard error (nan below two episodes)."""
        diff = np.concatenate(
            [measured[mode, n, name, k]["success"] - measured[mode, n, name, k]["lockstep"] for k in range(seeds)]
        )
        if diff.size < 2:
            return (float(diff.mean()) if diff.size else float("nan")), float("nan")
        return float(diff.mean()), float(diff.std(ddof=1) / np.sqrt(diff.size))

    def mean(mode, n, name, what) -> float:
        vals = [measured[mode, n, name, k][what] for k in range(seeds)]
        vals = [v for v in vals if not np.isnan(v)]
        return float(np.mean(vals)) if vals else float("nan")

    labels = [FAULT_LABELS[p] for p in pipelines]
    rows = []
    for mode in modes:
        for n, v in enumerate(losses):
            cell_keys = [(mode, n, name, k) for name in pipelines for k in range(seeds)]
            loads = [load_of[key] for key in cell_keys if load_of[key] is not None]
            rows.append(
                [
                    mode,
                    v,
                    *(pooled(mode, n, name, "success") for name in pipelines),
                    *(pooled(mode, n, name, "lockstep") for name in pipelines),
                    *(x for name in pipelines for x in paired(mode, n, name)),
                    *(mean(mode, n, name, "decisions") for name in pipelines),
                    *(mean(mode, n, name, "lockstep_decisions") for name in pipelines),
                    *(mean(mode, n, name, "plan_delay_ms") for name in pipelines),
                    *(mean(mode, n, name, "rounds") for name in pipelines),
                    *(mean(mode, n, name, "lockstep_rounds") for name in pipelines),
                    *(mean(mode, n, name, "auction_wall_ms") for name in pipelines),
                    *(pooled(mode, n, name, "success", all_captured) for name in pipelines),
                    *(pooled(mode, n, name, "lockstep", all_captured) for name in pipelines),
                    min(measured[key]["episodes"] for key in cell_keys),
                    float(np.mean(loads)) if loads else float("nan"),
                ]
            )
    p = len(pipelines)
    series = tuple(
        x
        for i, label in enumerate(labels)
        for x in (
            Series(2 + i, f"{label}, real time", "-o", color=f"C{i}"),
            Series(2 + p + i, f"{label}, lock-step", "--", color=f"C{i}"),
        )
    )
    panels = tuple(
        Panel(
            1,
            series,
            "message loss",
            "success %" if j == 0 else "",
            f"{mode} observation: real time ({latency_ms:g} ms) vs lock-step",
            where=lambda r, mode=mode: r[0] == mode,
            legend=j == 0,
        )
        for j, mode in enumerate(modes)
    )
    delay, wall = 2 + 6 * p, 2 + 9 * p  # the columns of the plan delay and the auction wall time
    panels += tuple(
        Panel(
            1,
            tuple(
                x
                for i, label in enumerate(labels)
                for x in (
                    Series(delay + i, f"{label}: plan delay (simulated)", "-o", color=f"C{i}"),
                    Series(wall + i, f"{label}: auction (wall)", ":", color=f"C{i}"),
                )
            ),
            "message loss",
            "ms per decision",
            f"{mode} observation: what a real-time decision takes",
            where=lambda r, mode=mode: r[0] == mode,
        )
        for mode in modes
    )
    d = _defaults()
    return Table(
        "faults_realtime",
        f"Pipelines under message loss in real time over Zenoh ({latency_ms:g} ms per peer message) and in "
        f"lock-step, {s.episodes} scenarios x {seeds} seed(s) per cell (seed {s.seed})",
        [
            "observation",
            "loss",
            *(f"{x}, real time" for x in labels),
            *(f"{x}, lock-step" for x in labels),
            *(h for x in labels for h in (f"real time - lock-step, points ({x})", f"its standard error ({x})")),
            *(f"decisions per episode, real time ({x})" for x in labels),
            *(f"decisions per episode, lock-step ({x})" for x in labels),
            *(f"plan delay ms, real time ({x})" for x in labels),
            *(f"rounds per decision, real time ({x})" for x in labels),
            *(f"rounds per decision, lock-step ({x})" for x in labels),
            *(f"auction wall ms, real time ({x})" for x in labels),
            *_all_captured_header([f"{x}, real time" for x in labels]),
            *_all_captured_header([f"{x}, lock-step" for x in labels]),
            "real-time episodes per cell",
            "host load (1-min average before the runs)",
        ],
        rows,
        "Real time: each cell is one run of the swarm (the world and one process per defender over Zenoh, "
        f"--timing realtime, every peer message handed to the algorithm {latency_ms:g} ms after it arrived); "
        "lock-step: the same cell on the same episodes in-process (the faults study's numbers). Success is "
        "read from each run directory's episode records; real time - lock-step is paired over the same episodes "
        "(its standard error: of the mean per-episode difference). Loss: every defender-to-defender message is "
        "dropped with that probability (the seeded channel model: the same fates in both). Plan delay: "
        "simulated ms from a decision's tick to the tick its plans took effect (0 in lock-step; a re-decision "
        "that falls due while an auction runs waits for it to end, so real time may decide less often). Rounds per "
        "decision: the CBBA rounds of each auction. Auction wall ms: from the decision's first observation "
        f"published to its auction end. {ALL_CAPTURED_NOTE}",
        figure=Figure(panels, size=(5.6 * len(panels), 4.0)) if len(losses) > 1 else None,
        extra={
            "observations": modes,
            "seeds": seeds,
            "pipelines": pipelines,
            "prior": d["prior"] if prior is None else prior,
            "driver": "swarm over Zenoh in real time; beside it in-process lock-step",
            "timing": "realtime",
            "latency_ms": latency_ms,
            "host": _host(),
            "runs": runs,
            "defaults": d,
        },
    )
