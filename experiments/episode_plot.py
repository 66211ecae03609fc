"""Pictures of episodes: a space-time diagram and a top view, from the record alone.

``picture_of_record`` turns an ``EpisodeRecord`` (what every episode file holds) into an
``EpisodePicture``, the data of the diagram; ``picture_of_plans`` does the same for
central plans flown from t = 0 (``worldsim.episode.execute_plans``). Both drivers of one
lock-step run give equal pictures (the records are equal).

Space-time diagram (``space_time_figure``, ``draw_space_time``): time (s) on x, the
perimeter position on y in segments (segment s spans [s, s + 1); the right axis gives the
angle in degrees). Rules:

- one line per defender, in its colour (``defender_colour``), through its position at
  every sample (record: every tick; plans: every breakpoint of the trajectory). Where the
  angle wraps (2 pi -> 0 or back) the line is cut: it runs to the plot's edge at the
  interpolated crossing time, a NaN breaks it, and it re-enters at the other edge — it
  never crosses the plot. A lost defender's line ends where it was lost.
- each intruder is one marker at (arrival time, centre of its segment): filled in its
  captor's colour if captured, hollow (black edge) if it got through;
- every decision (an auction opened) is a dotted grey vertical line, every loss a dashed
  red one; the title gives the success.

Top view (``write_animation``): the paper's Fig. 3 seen from above, one frame per tick:
the unit circle (the perimeter) cut into its segments, each intruder on the ray of its
segment at radius 1 + v_I (t_j - t) while it is outside the perimeter, each defender at
its angle with its sensing window (the segments of ``protocol.geometry.zone_segments``)
shaded in its colour (a lost defender: a cross where it was lost, no window); arrived
intruders stay on the perimeter, filled or hollow.

Figures are built on ``matplotlib.figure.Figure`` with the Agg canvas (no pyplot state).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from msgspec import Meta

from dpdp.protocol.errors import ConfigError
from dpdp.protocol.fields import FLOAT_MAX, Params
from dpdp.protocol.geometry import central_zone, segment_of_angle
from dpdp.worldsim.episode import Outcome
from dpdp.worldsim.params import WorldParams
from dpdp.worldsim.scenario import Scenario
from dpdp.worldsim.world_core import EpisodeRecord

__all__ = [
    "EpisodePicture",
    "AnimationParams",
    "defender_colour",
    "wrapped_line",
    "picture_of_record",
    "picture_of_plans",
    "run_head",
    "scenario_pictures",
    "draw_space_time",
    "legend_handles",
    "space_time_figure",
    "comparison_figure",
    "save_figure",
    "top_view_frames",
    "write_animation",
]

_MISSED_EDGE = "black"


@dataclass(frozen=True, eq=False)
class EpisodePicture:
    """The data of one space-time diagram.

    Attributes:
        title: the panel's title (ends with the success).
        n_segments: segments of the circle (the y range is [0, n_segments]).
        t_end: right end of the time axis, s.
        lines: per defender (by id), (times s, y in segments) with NaN breaks at wraps.
        intruders: (arrival time s, segment, captor id or -1) per intruder, by id.
        decisions: times of the decisions, s.
        losses: (time s, defender) per defender lost.
        success: captured / total, %.
    """

    title: str
    n_segments: int
    t_end: float
    lines: tuple[tuple[np.ndarray, np.ndarray], ...]
    intruders: tuple[tuple[float, int, int], ...]
    decisions: tuple[float, ...]
    losses: tuple[tuple[float, int], ...]
    success: float

    def plain(self) -> dict:
        """The picture as plain lists (NaN as None), for comparing two pictures."""

        def nums(a):
            return [None if math.isnan(x) else round(float(x), 9) for x in a]

        return {
            "n_segments": self.n_segments,
            "t_end": self.t_end,
            "success": self.success,
            "lines": [[nums(t), nums(y)] for t, y in self.lines],
            "intruders": [list(x) for x in self.intruders],
            "decisions": list(self.decisions),
            "losses": [list(x) for x in self.losses],
        }


def defender_colour(i: int, n: int):
    """Defender i's colour in a team of n: tab10 up to 10 defenders, else evenly along turbo."""
    from matplotlib import colormaps

    if n <= 10:
        return colormaps["tab10"](i % 10)
    return colormaps["turbo"](0.05 + 0.9 * i / max(1, n - 1))


def wrapped_line(times, angles, n_segments: int) -> tuple[np.ndarray, np.ndarray]:
    """(times, y) of a defender's unwrapped ``angles`` (rad) at ``times`` (s), y in segments
    in [0, n_segments], cut where the angle wraps (module doc): at each crossing of a
    multiple of 2 pi the line gets the crossing point on one edge, a NaN, and the crossing
    point on the other edge, at the linearly interpolated time."""
    t = np.asarray(times, dtype=np.float64)
    y = np.asarray(angles, dtype=np.float64) * n_segments / (2.0 * math.pi)
    if t.size == 0:
        return t, y
    n = float(n_segments)
    ts, ys = [t[0]], [y[0] - math.floor(y[0] / n) * n]
    for k in range(1, t.size):
        t0, y0, t1, y1 = t[k - 1], y[k - 1], t[k], y[k]
        lap0, lap1 = math.floor(y0 / n), math.floor(y1 / n)
        step = 1 if lap1 > lap0 else -1
        for lap in range(lap0, lap1, step):  # each multiple of n crossed, in order
            edge = (lap + 1) * n if step > 0 else lap * n
            tc = t0 + (edge - y0) / (y1 - y0) * (t1 - t0)
            ts += [tc, np.nan, tc]
            ys += [n if step > 0 else 0.0, np.nan, 0.0 if step > 0 else n]
        ts.append(t1)
        ys.append(y1 - lap1 * n)
    return np.array(ts), np.array(ys)


def _intruders(scenario: dict, captors: dict[int, int]) -> tuple[tuple[float, int, int], ...]:
    return tuple(
        (float(x["arrival_time"]), int(x["segment"]), captors.get(j, -1)) for j, x in enumerate(scenario["intruders"])
    )


def _title(head: str, captured: int, total: int) -> tuple[str, float]:
    success = 100.0 if total == 0 else 100.0 * captured / total
    sep = "\n" if len(head) > 40 else ": "
    return f"{head}{sep}success {success:.1f} % ({captured}/{total} captured)", success


def picture_of_record(record: EpisodeRecord, head: str = "episode") -> EpisodePicture:
    """The diagram of an episode record (positions every tick; a lost defender's line ends
    at the tick it was lost; absent defenders, lost at tick 0, have an empty line)."""
    sc = record.scenario
    n_seg = int(sc["n_segments"])
    pos = np.asarray(record.positions, dtype=np.float64).reshape(len(record.positions), len(sc["defenders"]))
    times = np.arange(pos.shape[0]) * record.tick_s
    lost_at = {}
    for tick, i in record.lost:
        lost_at.setdefault(i, tick)
    lines = []
    for i in range(pos.shape[1]):
        stop = pos.shape[0] if i not in lost_at else (lost_at[i] + 1 if lost_at[i] > 0 else 0)
        lines.append(wrapped_line(times[:stop], pos[:stop, i], n_seg))
    captors = {j: i for _, j, i in record.captures}
    title, success = _title(head, len(captors), len(sc["intruders"]))
    return EpisodePicture(
        title,
        n_seg,
        float(times[-1]) if times.size else 0.0,
        tuple(lines),
        _intruders(sc, captors),
        tuple(float(d.time_s) for d in record.decision_log),
        tuple((t * record.tick_s, i) for t, i in record.lost),
        success,
    )


def picture_of_plans(scenario: Scenario, outcome: Outcome, head: str, t_end: float | None = None) -> EpisodePicture:
    """The diagram of central plans flown from t = 0 (one decision at t = 0, no losses):
    each trajectory through its breakpoints, held to ``t_end`` (default: the last arrival)."""
    n_seg = scenario.n_segments
    if t_end is None:
        t_end = float(scenario.arrival_times.max()) if scenario.n_intruders else 1.0
    lines = []
    for tr in outcome.trajectories:
        keep = tr.times < t_end
        t = np.append(tr.times[keep], t_end)
        lines.append(wrapped_line(t, tr.angle_at(t), n_seg))
    captors = {j: int(i) for j, i in enumerate(outcome.captor.tolist()) if i >= 0}
    title, success = _title(head, len(captors), scenario.n_intruders)
    return EpisodePicture(
        title, n_seg, t_end, tuple(lines), _intruders(scenario.to_dict(), captors), (0.0,), (), success
    )


def run_head(doc: dict) -> str:
    """A diagram's heading from an episode file: run, episode and the conditions that
    shape it (timing, observation, channel, crash faults)."""
    cfg = doc.get("config") or {}
    ch = cfg.get("channel") or {}
    bits = [
        {"lockstep": "lock-step", "realtime": "real-time"}.get(cfg.get("timing_mode"), "?"),
        f"{cfg.get('sensing_zones', '?')} zones seen",
    ]
    if ch.get("loss"):
        bits.append(f"loss {ch['loss']:g}")
    if ch.get("latency_kind", "none") != "none":
        if ch.get("latency_rounds"):
            bits.append(f"delay {'0..' if ch['latency_kind'] == 'uniform' else ''}{ch['latency_rounds']} rounds")
        if ch.get("latency_ms_max"):
            bits.append(f"latency {'0..' if ch['latency_kind'] == 'uniform' else ''}{ch['latency_ms_max']:g} ms")
    if cfg.get("round_s"):
        bits.append(f"{cfg['round_s']:g} s per round")
    if cfg.get("kills"):
        bits.append("kills " + ", ".join(f"D{i}@{t:g}s" for i, t in cfg["kills"]))
    return f"run {doc.get('run_id', '?')}, episode {doc.get('episode', 0)} ({', '.join(bits)})"


def scenario_pictures(
    scenario: Scenario,
    observation: str = "partial",
    model_path: str | Path | None = None,
) -> list[EpisodePicture]:
    """The expert's, the optimum's and the DSL's episodes on one scenario: the two central
    solvers' plans flown from t = 0, and the DSL as ``dpdp swarm`` runs it by default
    (lock-step, no faults, the shipped model of ``observation`` unless ``model_path``), drawn
    from its in-process episode record (the trajectories actually flown, re-decided over time)."""
    from dpdp.worldsim.episode import execute_plans
    from dpdp.worldsim.expert import expert_plans
    from dpdp.worldsim.optimal import optimal_plans
    from dpdp.worldsim.world_core import EpisodeConfig

    from .artifacts import encoding_of, load_model_for, resolve_model_path
    from .inprocess import run_episode
    from .run_config import TeamConfig

    t_end = float(scenario.arrival_times.max()) if scenario.n_intruders else 1.0
    pics = [
        picture_of_plans(scenario, execute_plans(scenario, solve(scenario)), name, t_end)
        for name, solve in (("expert (t = 0)", expert_plans), ("exact optimum (t = 0)", optimal_plans))
    ]
    team = TeamConfig(observation=observation)
    if team.zones > scenario.n_segments:
        raise ConfigError(
            f"the DSL's {observation} observation covers {team.zones} segments; the scenario has only "
            f"{scenario.n_segments}"
        )
    model = load_model_for(observation, resolve_model_path(observation, model_path), team.decision.needs_calibration)
    r = run_episode(
        scenario, model, EpisodeConfig(sensing_zones=team.zones), team.defender_settings(encoding_of(model))
    )
    pics.append(picture_of_record(r.record, f"DSL ({observation}, in-process)"))
    return pics


def draw_space_time(ax, pic: EpisodePicture, legend: bool = True) -> None:
    """Draw ``pic`` on ``ax`` (module doc). Artists carry gids for tests and tools:
    ``defender:<i>`` (one Line2D per defender), ``intruders`` (one PathCollection, one
    marker per intruder in id order), ``decisions`` and ``losses`` (LineCollections)."""
    n, n_def = pic.n_segments, len(pic.lines)
    colours = [defender_colour(i, n_def) for i in range(n_def)]
    if pic.decisions:
        ax.vlines(pic.decisions, 0, n, colors="0.6", linestyles=":", linewidth=0.9, gid="decisions", zorder=1)
    if pic.losses:
        ax.vlines(
            [t for t, _ in pic.losses], 0, n, colors="red", linestyles="--", linewidth=1.2, gid="losses", zorder=1
        )
        for t, i in pic.losses:
            ax.annotate(f"D{i} lost", (t, n), xytext=(2, -10), textcoords="offset points", color="red", fontsize=7)
    for i, (t, y) in enumerate(pic.lines):
        ax.plot(t, y, color=colours[i], linewidth=1.8, gid=f"defender:{i}", label=f"defender {i}", zorder=2)
    if pic.intruders:
        ts = [t for t, _, _ in pic.intruders]
        ys = [s + 0.5 for _, s, _ in pic.intruders]
        face = [colours[c] if c >= 0 else (0.0, 0.0, 0.0, 0.0) for _, _, c in pic.intruders]
        edge = [colours[c] if c >= 0 else _MISSED_EDGE for _, _, c in pic.intruders]
        ax.scatter(
            ts, ys, s=36, marker="o", facecolors=face, edgecolors=edge, linewidths=1.2, gid="intruders", zorder=3
        )
    ax.set_xlim(0.0, max(pic.t_end, 1e-9) * 1.01)
    ax.set_ylim(0, n)
    ax.set_yticks(np.arange(0, n + 1, max(1, n // 6)))
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"perimeter position (segment, 0..{n - 1})")
    sec = ax.secondary_yaxis("right", functions=(lambda y: y * 360.0 / n, lambda d: d * n / 360.0))
    sec.set_ylabel("angle (°)")
    sec.set_yticks(np.arange(0, 361, 60))
    ax.set_title(pic.title, fontsize=10)
    ax.grid(alpha=0.25, linewidth=0.5)
    if legend:
        ax.legend(
            handles=legend_handles(n_def, bool(pic.losses)),
            loc="upper left",
            bbox_to_anchor=(1.1, 1.0),
            fontsize=8,
            frameon=False,
        )


def legend_handles(n_def: int, losses: bool = True) -> list:
    """Legend entries: one per defender, then the marker and line kinds (the loss line
    only with ``losses``)."""
    handles = [
        Line2D([], [], color=defender_colour(i, n_def), linewidth=1.8, label=f"defender {i}") for i in range(n_def)
    ]
    handles += [
        Line2D(
            [],
            [],
            marker="o",
            linestyle="",
            markerfacecolor="0.45",
            markeredgecolor="0.45",
            label="intruder captured\n(colour of its captor)",
        ),
        Line2D(
            [],
            [],
            marker="o",
            linestyle="",
            markerfacecolor="none",
            markeredgecolor=_MISSED_EDGE,
            label="intruder got through",
        ),
        Line2D([], [], color="0.6", linestyle=":", label="decision (auction)"),
    ]
    if losses:
        handles.append(Line2D([], [], color="red", linestyle="--", label="defender lost"))
    return handles


def _figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def space_time_figure(pic: EpisodePicture) -> Figure:
    """One space-time diagram with its legend."""
    fig = _figure(9.0, 5.0)
    draw_space_time(fig.add_subplot(), pic)
    return fig


def comparison_figure(pictures: Sequence[EpisodePicture], suptitle: str = "") -> Figure:
    """Space-time diagrams side by side (same axes, same defender colours), one legend."""
    fig = _figure(4.6 * len(pictures) + 1.8, 5.0)
    axes = fig.subplots(1, len(pictures), sharey=True, squeeze=False)[0]
    for k, (ax, pic) in enumerate(zip(axes, pictures)):
        draw_space_time(ax, pic, legend=k == len(pictures) - 1)
        if k:
            ax.set_ylabel("")
    if suptitle:
        fig.suptitle(suptitle, fontsize=11)
    return fig


class AnimationParams(Params, frozen=True):
    """How the top view is drawn.

    Attributes:
        sensing_zones: m, segments in each defender's sensing window (15 partial, 36 full).
        intruder_speed: radial speed of the intruders, unit radii/s (the world's
            ``WorldParams.intruder_speed``; records do not hold it).
        view_radius: radius of the drawn area, unit radii (intruders farther out are not drawn).
        fps: frames per second of the file (one frame per tick).
        dpi: resolution of the frames.
    """

    sensing_zones: Annotated[int, Meta(ge=1)] = 15
    intruder_speed: Annotated[float, Meta(gt=0.0, le=FLOAT_MAX)] = WorldParams().intruder_speed
    view_radius: Annotated[float, Meta(gt=1.0, le=FLOAT_MAX)] = 2.6
    fps: Annotated[float, Meta(gt=0.0, le=100.0)] = 10.0
    dpi: Annotated[int, Meta(ge=20, le=600)] = 80


def save_figure(fig: Figure, path: str | Path) -> None:
    """Write ``fig`` (format from the suffix, e.g. .png); an unwritable path is a ConfigError."""
    _check_writable(Path(path))
    try:
        fig.savefig(path)
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{path}: cannot write the figure: {exc}") from None


def _check_writable(path: Path) -> None:
    if not path.parent.is_dir():
        raise ConfigError(f"{path}: no such directory {str(path.parent)!r}")


def _writer(path: Path, fps: float):
    from matplotlib import animation

    suffix = path.suffix.lower()
    if suffix == ".gif":
        return animation.PillowWriter(fps=fps)
    if suffix == ".mp4":
        if not animation.writers.is_available("ffmpeg"):
            raise ConfigError(f"{path}: writing .mp4 needs ffmpeg, which is not installed; write a .gif instead")
        return animation.FFMpegWriter(fps=fps)
    raise ConfigError(f"{path}: the animation must be a .gif (or .mp4 where ffmpeg exists)")


def top_view_frames(record: EpisodeRecord, params: AnimationParams = AnimationParams()):
    """The top view's figure and a function drawing frame k (t = k * tick_s) on it; the
    function returns the artists' data for inspection: {"defenders": [(x, y) or None],
    "windows": [(theta1, theta2) deg or None], "intruders": [(x, y, state)]} with state
    "incoming", "captured" or "missed" (intruders beyond the view radius are left out)."""
    from matplotlib.patches import Circle, Wedge

    sc = record.scenario
    n = int(sc["n_segments"])
    n_def = len(sc["defenders"])
    m = min(params.sensing_zones, n)
    w = 2.0 * math.pi / n
    pos = np.asarray(record.positions, dtype=np.float64).reshape(len(record.positions), n_def)
    arrivals = np.array([x["arrival_time"] for x in sc["intruders"]], dtype=np.float64)
    segs = np.array([x["segment"] for x in sc["intruders"]], dtype=np.int64)
    captor = {j: i for _, j, i in record.captures}
    lost_at = {}
    for tick, i in record.lost:
        lost_at.setdefault(i, tick)
    colours = [defender_colour(i, n_def) for i in range(n_def)]
    R = params.view_radius
    fig = _figure(7.8, 5.6)
    ax = fig.add_subplot()
    ax.set_aspect("equal")
    ax.set_xlim(-R, R)
    ax.set_ylim(-R, R)
    ax.set_axis_off()
    ax.add_patch(Circle((0, 0), 1.0, fill=False, color="0.3", linewidth=1.2))
    for s in range(n):
        a = s * w
        ax.plot(
            [0.96 * math.cos(a), 1.04 * math.cos(a)],
            [0.96 * math.sin(a), 1.04 * math.sin(a)],
            color="0.3",
            linewidth=0.6,
        )
    for s in range(0, n, max(1, n // 12)):
        a = (s + 0.5) * w
        ax.text(0.86 * math.cos(a), 0.86 * math.sin(a), str(s), fontsize=6, ha="center", va="center", color="0.4")
    wedges = [
        ax.add_patch(Wedge((0, 0), R, 0, 0, width=R - 1.0, color=colours[i], alpha=0.12, linewidth=0))
        for i in range(n_def)
    ]
    defenders = [
        ax.plot(
            [],
            [],
            marker="s",
            markersize=9,
            color=colours[i],
            linestyle="",
            markeredgecolor="black",
            label=f"defender {i}",
        )[0]
        for i in range(n_def)
    ]
    incoming = ax.scatter([], [], s=14, c="0.2", marker="o", zorder=4)
    arrived = ax.scatter([], [], s=40, marker="o", zorder=4, linewidths=1.2)
    legend = [
        Line2D([], [], marker="s", linestyle="", color=colours[i], markeredgecolor="black", label=f"defender {i}")
        for i in range(n_def)
    ]
    legend += [
        Line2D([], [], marker="o", markersize=4, linestyle="", color="0.2", label="intruder coming in"),
        Line2D(
            [],
            [],
            marker="o",
            linestyle="",
            markerfacecolor="0.45",
            markeredgecolor="0.45",
            label="captured (captor's colour)",
        ),
        Line2D(
            [], [], marker="o", linestyle="", markerfacecolor="none", markeredgecolor=_MISSED_EDGE, label="got through"
        ),
        Line2D([], [], marker="x", linestyle="", color="0.3", label="defender lost"),
    ]
    ax.legend(handles=legend, loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7, frameon=False)
    title = ax.set_title("", fontsize=9)

    def draw(k: int) -> dict:
        t = k * record.tick_s
        out = {"defenders": [], "windows": [], "intruders": []}
        for i in range(n_def):
            gone = i in lost_at and (lost_at[i] == 0 or k > lost_at[i])
            if gone:  # a cross where it was lost (nothing for a defender absent from the start)
                a = pos[lost_at[i], i]
                defenders[i].set_marker("x")
                defenders[i].set_data(*(([math.cos(a)], [math.sin(a)]) if lost_at[i] > 0 else ([], [])))
                wedges[i].set_theta1(0)
                wedges[i].set_theta2(0)
                out["defenders"].append(None)
                out["windows"].append(None)
                continue
            a = pos[k, i]
            defenders[i].set_marker("s")
            defenders[i].set_data([math.cos(a)], [math.sin(a)])
            c = int(segment_of_angle(a, n))
            first = c - central_zone(m)
            th1, th2 = math.degrees(first * w), math.degrees((first + m) * w)
            wedges[i].set_theta1(th1)
            wedges[i].set_theta2(th2)
            out["defenders"].append((math.cos(a), math.sin(a)))
            out["windows"].append((th1, th2))
        xy_in, xy_done, face, edge = [], [], [], []
        for j in range(arrivals.size):
            a = (segs[j] + 0.5) * w
            r = 1.0 + params.intruder_speed * (arrivals[j] - t)
            if r > 1.0:
                if r <= R:
                    xy_in.append((r * math.cos(a), r * math.sin(a)))
                    out["intruders"].append((*xy_in[-1], "incoming"))
                continue
            xy = (math.cos(a), math.sin(a))
            xy_done.append(xy)
            if j in captor:
                face.append(colours[captor[j]])
                edge.append(colours[captor[j]])
                out["intruders"].append((*xy, "captured"))
            else:
                face.append((0.0, 0.0, 0.0, 0.0))
                edge.append(_MISSED_EDGE)
                out["intruders"].append((*xy, "missed"))
        incoming.set_offsets(np.array(xy_in).reshape(-1, 2))
        arrived.set_offsets(np.array(xy_done).reshape(-1, 2))
        arrived.set_facecolors(face)
        arrived.set_edgecolors(edge)
        got = sum(1 for _, j, _ in record.captures if arrivals[j] <= t)
        done = int((arrivals <= t).sum())
        lost = [f"D{i}" for i in range(n_def) if out["defenders"][i] is None]
        title.set_text(
            f"t = {t:4.1f} s   captured {got} of {done} arrived ({arrivals.size} in all)"
            + (f"   lost: {', '.join(lost)}" if lost else "")
        )
        return out

    return fig, draw


def write_animation(record: EpisodeRecord, path: str | Path, params: AnimationParams = AnimationParams()) -> int:
    """Write the top view, one frame per tick, to a .gif (Pillow) or .mp4 (ffmpeg) file;
    returns the number of frames."""
    path = Path(path)
    _check_writable(path)
    writer = _writer(path, params.fps)
    fig, draw = top_view_frames(record, params)
    frames = len(record.positions)
    with writer.saving(fig, str(path), params.dpi):
        for k in range(frames):
            draw(k)
            writer.grab_frame()
    return frames
