"""One writer for every result the project reports: CSV, Markdown and (optionally) a figure.

A study returns a ``Table`` (header, rows, title, notes and an optional ``Figure``: line
panels over columns of the rows). ``write_table`` writes ``<name>.csv`` (a ``# {json}``
provenance first line), ``<name>.md`` (the table, the notes and a provenance block) and
``<name>.png``. The provenance record (``provenance``) names the command, the seeds and
configs, the model files with their digests and the code version.
"""

from __future__ import annotations

import csv
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .provenance import code_version, file_digest

__all__ = [
    "Series",
    "Panel",
    "Figure",
    "Table",
    "write_table",
    "plot",
    "print_rows",
    "provenance",
    "shown_path",
    "mean_3sigma",
    "all_captured",
]


@dataclass(frozen=True)
class Series:
    """One line of a panel: y values from column ``y`` (error bars from column ``yerr``)."""

    y: int
    label: str = ""
    style: str = "-o"
    yerr: int | None = None
    color: str | None = None


@dataclass(frozen=True)
class Panel:
    """One axes: x from column ``x`` of the rows ``where`` selects (all by default)."""

    x: int
    series: tuple[Series, ...]
    xlabel: str
    ylabel: str = ""
    title: str = ""
    where: Callable[[list], bool] | None = None
    ylim: tuple[float, float] | None = None
    legend: bool = True


@dataclass(frozen=True)
class Figure:
    panels: tuple[Panel, ...]
    size: tuple[float, float] = (5.0, 3.4)
    sharey: bool = False


@dataclass(frozen=True)
class Table:
    """A study's result. ``name`` is the file stem under the output directory."""

    name: str
    title: str
    header: list[str]
    rows: list[list]
    notes: str = ""
    figure: Figure | None = None
    extra: dict = field(default_factory=dict)  # recorded in the provenance block

    def column(self, j: int) -> list:
        return [r[j] for r in self.rows]


def shown_path(path) -> str:
    """A path as given, relative to the working directory when it lies below it."""
    p = Path(path).resolve()
    try:
        return str(p.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


def provenance(models: dict[str, Path] | None = None, **fields: Any) -> dict:
    """The record every result file carries: the command line, the code version, the
    given fields (seeds, configs) and each model file with its digest."""
    argv = sys.argv[1:] if sys.argv and Path(sys.argv[0]).name in ("dpdp", "cli.py", "__main__.py") else None
    rec = {"command": "dpdp " + " ".join(argv) if argv is not None else None, "code_version": code_version()}
    for mode, path in sorted((models or {}).items()):
        if Path(path).exists():
            rec[f"model_{mode}"] = {"path": shown_path(path), "digest": file_digest(path)}
    rec.update(fields)
    return rec


def mean_3sigma(values: np.ndarray) -> tuple[float, float]:
    """Mean and 3 x standard deviation (population) of per-scenario success %."""
    return float(np.mean(values)), 3.0 * float(np.std(values))


def all_captured(values: np.ndarray) -> float:
    """Share (%) of episodes in which every intruder was captured: a per-scenario success of
    exactly 100 (``worldsim.episode.success_percent`` is 100.0 then, and below 100 otherwise)."""
    values = np.asarray(values, dtype=np.float64)
    return 100.0 * float(np.mean(values == 100.0)) if values.size else float("nan")


def _cell(v: Any, digits: int) -> str:
    return f"{v:.{digits}f}" if isinstance(v, float) else str(v)


def write_table(table: Table, out_dir: str | Path, prov: dict) -> list[Path]:
    """Write the table's CSV, Markdown and figure; returns the paths written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    prov = {**prov, **table.extra}
    csv_path = out / f"{table.name}.csv"
    with open(csv_path, "w", newline="") as fh:
        fh.write(f"# {json.dumps(prov, sort_keys=True)}\n")
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(table.header)
        for r in table.rows:
            writer.writerow([_cell(v, 4) for v in r])
    lines = [f"# {table.title}", "", "| " + " | ".join(table.header) + " |", "|" + "---|" * len(table.header)]
    lines += ["| " + " | ".join(_cell(v, 2) for v in r) + " |" for r in table.rows]
    if table.notes:
        lines += ["", table.notes]
    lines += ["", "Provenance:", "", "```json", json.dumps(prov, indent=1, sort_keys=True), "```", ""]
    md = out / f"{table.name}.md"
    md.write_text("\n".join(lines))
    written = [csv_path, md]
    if table.figure is not None:
        png = out / f"{table.name}.png"
        plot(table, png)
        written.append(png)
    return written


def plot(table: Table, path: Path) -> None:
    """Draw ``table.figure`` (matplotlib, Agg) to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    spec = table.figure
    fig, axes = plt.subplots(1, len(spec.panels), figsize=spec.size, dpi=120, sharey=spec.sharey, squeeze=False)
    for ax, panel in zip(axes[0], spec.panels):
        rows = [r for r in table.rows if panel.where is None or panel.where(r)]
        xs = [r[panel.x] for r in rows]
        for s in panel.series:
            ys = [r[s.y] for r in rows]
            kw = {"label": s.label or table.header[s.y], "ms": 4}
            if s.color:
                kw["color"] = s.color
            if s.yerr is not None:
                ax.errorbar(xs, ys, yerr=[r[s.yerr] for r in rows], fmt=s.style, capsize=3, **kw)
            else:
                ax.plot(xs, ys, s.style, **kw)
        ax.set_xlabel(panel.xlabel)
        if panel.ylabel:
            ax.set_ylabel(panel.ylabel)
        if panel.title:
            ax.set_title(panel.title)
        if panel.ylim:
            ax.set_ylim(*panel.ylim)
        ax.grid(alpha=0.3)
        if panel.legend and len(panel.series) > 1:
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def print_rows(table: Table, stream=None, digits: int = 2) -> None:
    """The table as aligned text (what a study command prints)."""
    stream = stream or sys.stdout
    widths = [max(len(str(h)), *(len(_cell(r[j], digits)) for r in table.rows)) for j, h in enumerate(table.header)]
    stream.write("  ".join(str(h).ljust(w) for h, w in zip(table.header, widths)) + "\n")
    for r in table.rows:
        stream.write("  ".join(_cell(v, digits).ljust(w) for v, w in zip(r, widths)) + "\n")
