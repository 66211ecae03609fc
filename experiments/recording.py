"""Rerun recordings of episodes: the world's truth and every defender's belief on one timeline.

A recording (rerun-sdk, the optional extra ``dpdp[viewer]``; the JSON episode records stay
the canonical output) is written by ``dpdp show RUN_DIR --out ep.rrd`` from an episode file,
and by ``dpdp swarm --record ep.rrd`` (or ``--record-live``) while the run goes. Its timelines:
``tick`` (the world's tick), ``sim_time`` (simulated time, tick * tick_s) and, for the CBBA
rounds, ``cbba_step`` = tick * max_cbba_rounds + round (round r of the decision opened at
tick k: one point for every process of the run).

Truth, under ``world/`` (``Truth``, from the world's ``EpisodeRecord`` tick by tick: the
offline converter, the world process and the in-process driver run the same code, so
recordings of one lock-step episode hold the same truth):

- ``world/perimeter`` (static): the unit circle and its segment boundaries;
  ``world/segment_ids`` every few segments' numbers;
- ``world/defenders``: each defender at its angle on the circle in its colour
  (``defender_rgba``), grey and labelled "lost" while lost; ``world/trails``: each
  defender's last ``TRAIL_TICKS`` positions (up to its loss);
- ``world/intruders/incoming``: each intruder on its segment's ray at radius
  1 + v_I (t_j - t) while outside the perimeter and within ``VIEW_RADIUS``, and
  ``world/intruders/tracks`` the rest of its radial track to the perimeter;
  ``world/intruders/captured``: arrived and caught, filled in the captor's colour;
  ``world/intruders/missed``: arrived uncaught, a hollow ring;
- ``world/events``: captures, misses (warn), decisions (rounds, plans), losses (error)
  and rejoins as text; ``world/score/captured`` and ``world/score/missed``: counts so far.

Belief, under ``defenders/<id>/`` (``Belief``, from the messages the defender's core took
and sent; it never sees the world):

- ``view``: the intruders its Observation showed, on their rays at 1 + v_I * (time to
  arrival), ``view/neighbours`` the defenders it saw (segment centres), ``view/self``;
- ``confidence``: its network's value per zone (bar chart, zone 0 first; the own zone is
  ``protocol.geometry.central_zone``);
- ``cbba/bundle`` (text, one per round): the tasks it wins after the round's bundle phase
  (its Bids) and its path after the round's consensus (its RoundDone), changed or not;
  ``cbba/path``: that path drawn from its position through the planned intruders' points
  on the perimeter; ``cbba/bundle_size``;
- ``plan`` (text): the plan after the world's AuctionEnd (when that comes before the next
  decision's Observation; the world publishes both at once, on two keys);
- ``lost`` (text): per round, the neighbours whose bids the channel model dropped on the way
  to it, and every time a lock-step decision waited on a lost message (it sent its last
  messages again, agents.node module doc 7); ``lost/waits``: how many times so far.

Rows are kept as plain lists and sent in columns (``rr.send_columns``). A process of a
swarm hands its events to a ``Recorder`` (an append, whatever the thread, Zenoh's callback
thread included), which turns them into rows and sends them when the process's run is over
(a file) or every ``LIVE_FLUSH_S`` on a thread of its own (a viewer): rerun never runs on
a Zenoh thread. Every process logs with the run's ``recording_id``, so their files merge
into one recording (``merge_recordings``, or ``rerun a.rrd b.rrd``); a run of several
episodes makes one recording per episode (``episode_part``: ``ep.rrd``,
``ep.episode_0001.rrd``, ...).

rerun is imported only here, and only when a recording is asked for (``import_rerun``).
"""

from __future__ import annotations

import logging
import math
import threading
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from dpdp.protocol.channel import link_fate
from dpdp.protocol.errors import ConfigError
from dpdp.protocol.geometry import segment_centre
from dpdp.protocol.messages import AuctionEnd, Bids, EpisodeStart, Observation, RoundDone, SharedObservation
from dpdp.worldsim.params import WorldParams

__all__ = [
    "APP_ID",
    "INSTALL_HINT",
    "TRAIL_TICKS",
    "VIEW_RADIUS",
    "LIVE_FLUSH_S",
    "FLUSH_TIMEOUT_S",
    "check_rerun",
    "import_rerun",
    "recording_id",
    "defender_rgba",
    "Columns",
    "Truth",
    "TruthCursor",
    "TruthSlice",
    "record_truth",
    "Belief",
    "RecordTarget",
    "Recorder",
    "WorldRecorder",
    "DefenderRecorder",
    "record_episode_file",
    "episode_part",
    "merge_episode_parts",
    "merge_recordings",
]

APP_ID = "dpdp"
INSTALL_HINT = "install dpdp[viewer]"
#: Ticks of a defender's trail (2 s at the default 0.1 s per tick).
TRAIL_TICKS = 20
#: Radius of the drawn area, unit radii (intruders farther out are not drawn).
VIEW_RADIUS = 2.6
#: Seconds between two sends of a live stream (a file is written when its process ends).
LIVE_FLUSH_S = 0.25
#: Seconds a closing stream waits for its data to reach the file or viewer.
FLUSH_TIMEOUT_S = 30.0

log = logging.getLogger("dpdp.experiments.recording")
#: Matplotlib's tab10, the colours of ``episode_plot.defender_colour`` for teams up to 10.
_TAB10 = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf")
_GREY, _MISSED, _INCOMING, _TRACK = 0xA0A0A0FF, 0x202020FF, 0x606060FF, 0x90909060
_RING = 24  # points of a missed intruder's ring


def check_rerun() -> None:
    """ConfigError (one line: how to get it) unless rerun can be imported; imports nothing."""
    import importlib.util

    try:
        found = importlib.util.find_spec("rerun") is not None
    except (ImportError, ValueError):  # a broken or blocked installation
        found = False
    if not found:
        raise ConfigError(f"a rerun recording needs the rerun SDK: {INSTALL_HINT}")


def import_rerun():
    """The rerun module, or one ConfigError line saying how to get it."""
    try:
        import rerun
    except ImportError:
        raise ConfigError(f"a rerun recording needs the rerun SDK: {INSTALL_HINT}") from None
    return rerun


def recording_id(run_id: str, episode: int = 0) -> str:
    """The recording id every process of a run logs an episode with (so their files merge)."""
    return f"dpdp-{run_id}-episode-{episode:04d}"


def defender_rgba(i: int, n: int) -> int:
    """Defender i's colour in a team of n as 0xRRGGBBAA: tab10 up to 10 defenders (the
    colours of ``episode_plot.defender_colour``), else evenly along turbo."""
    if n <= 10:
        return int(_TAB10[i % 10][1:], 16) << 8 | 0xFF
    from matplotlib import colormaps

    r, g, b, _ = colormaps["turbo"](0.05 + 0.9 * i / max(1, n - 1))
    return int(r * 255) << 24 | int(g * 255) << 16 | int(b * 255) << 8 | 0xFF


def _xy(angle: float, radius: float = 1.0) -> tuple[float, float]:
    return radius * math.cos(angle), radius * math.sin(angle)


# ---------------------------------------------------------------------- rows, sent in columns


@dataclass
class _Entity:
    kind: str  # "points", "strips", "text", "scalar", "bars"
    times: dict[str, list] = field(default_factory=dict)
    rows: list[dict] = field(default_factory=list)


class Columns:
    """Rows of entities kept as plain Python values until ``send`` writes them to a
    recording stream in columns, one ``send_columns`` call per entity."""

    def __init__(self) -> None:
        self.entities: dict[str, _Entity] = {}
        self.static: list[tuple[str, str, dict]] = []

    def add(self, path: str, kind: str, times: dict[str, Any], **row) -> None:
        """One row of ``path`` at ``times`` ({timeline: tick / seconds / step})."""
        e = self.entities.get(path)
        if e is None:
            e = self.entities[path] = _Entity(kind, {k: [] for k in times})
        if e.kind != kind or e.times.keys() != times.keys():
            raise ValueError(f"{path}: rows of one entity must have the same kind and timelines")
        for k, v in times.items():
            e.times[k].append(v)
        e.rows.append(row)

    def add_static(self, path: str, kind: str, **row) -> None:
        self.static.append((path, kind, row))

    def __len__(self) -> int:
        return len(self.static) + sum(len(e.rows) for e in self.entities.values())

    def send(self, rec) -> None:
        """Write every row to ``rec`` (a ``rerun.RecordingStream``) and forget them."""
        rr = import_rerun()
        for path, kind, row in self.static:
            rec.log(path, _archetype(rr, kind, row), static=True)
        for path, e in self.entities.items():
            indexes = [_time_column(rr, name, values) for name, values in e.times.items()]
            if e.kind == "bars":  # a tensor per row: logged one by one (a few per decision)
                for k, row in enumerate(e.rows):
                    for name, values in e.times.items():
                        _set_time(rec, name, values[k])
                    rec.log(path, _archetype(rr, "bars", row))
                continue
            rec.send_columns(path, indexes=indexes, columns=_columns(rr, e.kind, e.rows))
        rec.reset_time()
        self.entities, self.static = {}, []


def _warm(rr) -> None:
    """Build one column of every kind once: the first build imports and sets up most of the
    SDK (near a second of CPU), which must not fall into a run's first episode."""
    one = {
        "positions": [(0.0, 0.0)],
        "colors": [0],
        "labels": [""],
        "radii": [0.0],
        "strips": [[(0.0, 0.0), (1.0, 0.0)]],
        "text": "",
        "level": "INFO",
        "value": 0.0,
    }
    for kind in ("points", "strips", "text", "scalar"):
        _columns(rr, kind, [one])
    _archetype(rr, "bars", {"values": [0.0]})


def _time_column(rr, name: str, values: list):
    if name == "sim_time":
        return rr.TimeColumn(name, duration=np.asarray(values, dtype=np.float64))
    return rr.TimeColumn(name, sequence=np.asarray(values, dtype=np.int64))


def _set_time(rec, name: str, value) -> None:
    if name == "sim_time":
        rec.set_time(name, duration=float(value))
    else:
        rec.set_time(name, sequence=int(value))


def _archetype(rr, kind: str, row: dict):
    if kind == "points":
        return rr.Points2D(
            np.asarray(row["positions"], dtype=np.float64).reshape(-1, 2),
            colors=np.asarray(row["colors"], dtype=np.uint32),
            labels=row.get("labels"),
            radii=row.get("radii"),
        )
    if kind == "strips":
        return rr.LineStrips2D(row["strips"], colors=np.asarray(row["colors"], dtype=np.uint32), radii=row.get("radii"))
    if kind == "text":
        return rr.TextLog(row["text"], level=row["level"])
    if kind == "bars":
        return rr.BarChart(np.asarray(row["values"], dtype=np.float64))
    raise ValueError(f"unknown kind {kind!r}")


def _columns(rr, kind: str, rows: list[dict]):
    if kind == "text":
        return rr.TextLog.columns(text=[r["text"] for r in rows], level=[r["level"] for r in rows])
    if kind == "scalar":
        return rr.Scalars.columns(scalars=np.asarray([r["value"] for r in rows], dtype=np.float64))
    lengths = [len(r["colors"]) for r in rows]
    colors = np.asarray([c for r in rows for c in r["colors"]], dtype=np.uint32)
    radii = np.asarray([x for r in rows for x in r["radii"]], dtype=np.float32)
    if kind == "points":
        pos = np.asarray([p for r in rows for p in r["positions"]], dtype=np.float64).reshape(-1, 2)
        labels = [x for r in rows for x in r["labels"]]
        return rr.Points2D.columns(positions=pos, colors=colors, labels=labels, radii=radii).partition(lengths)
    if kind == "strips":
        strips = [np.asarray(s, dtype=np.float64).reshape(-1, 2) for r in rows for s in r["strips"]]
        return rr.LineStrips2D.columns(strips=strips, colors=colors, radii=radii).partition(lengths)
    raise ValueError(f"unknown kind {kind!r}")


# ---------------------------------------------------------------------- truth


@dataclass(frozen=True)
class TruthSlice:
    """What a world's record gained since the last slice (``TruthCursor.take``): the
    position rows from tick ``first`` on, the new captures, misses, losses and rejoins, the
    decisions (``DecisionEntry.to_doc``) settled since (a later row exists, or the episode
    ended), and whether the episode has ended."""

    first: int
    positions: tuple[tuple[float, ...], ...]
    captures: tuple[tuple[float, int, int], ...]
    misses: tuple[tuple[float, int], ...]
    lost: tuple[tuple[int, int], ...]
    rejoined: tuple[tuple[int, int], ...]
    decisions: tuple[dict, ...]
    ended: bool


@dataclass
class TruthCursor:
    """How much of a growing ``EpisodeRecord`` has been taken; ``take`` copies the rest (a
    few tuples per tick: it runs where the world runs, the rerun work elsewhere)."""

    rows: int = 0
    captures: int = 0
    misses: int = 0
    lost: int = 0
    rejoined: int = 0
    decisions: int = 0

    def take(self, record, ended: bool = False) -> TruthSlice:
        rows = len(record.positions)
        # a decision is settled once a tick after it exists (its rounds and plans are known)
        settled = len(record.decision_log) if ended else sum(1 for d in record.decision_log if d.tick < rows - 1)
        s = TruthSlice(
            self.rows,
            tuple(record.positions[self.rows : rows]),
            tuple(record.captures[self.captures :]),
            tuple(record.misses[self.misses :]),
            tuple(record.lost[self.lost :]),
            tuple(record.rejoined[self.rejoined :]),
            tuple(d.to_doc() for d in record.decision_log[self.decisions : settled]),
            ended,
        )
        self.rows, self.captures, self.misses = rows, len(record.captures), len(record.misses)
        self.lost, self.rejoined, self.decisions = len(record.lost), len(record.rejoined), max(self.decisions, settled)
        return s


class Truth:
    """The world of one episode as rows of ``Columns`` (module doc), from ``TruthSlice`` s
    in order. ``scenario``: the record's scenario (``Scenario.to_dict``)."""

    def __init__(
        self,
        columns: Columns,
        scenario: dict,
        tick_s: float,
        max_cbba_rounds: int = 100,
        intruder_speed: float = WorldParams().intruder_speed,
    ) -> None:
        self.c, self.tick_s, self.rounds, self.v = columns, float(tick_s), int(max_cbba_rounds), float(intruder_speed)
        self.n_seg = int(scenario["n_segments"])
        self.n_def = len(scenario["defenders"])
        self.arrival = np.array([x["arrival_time"] for x in scenario["intruders"]], dtype=np.float64)
        self.ray = segment_centre(np.array([x["segment"] for x in scenario["intruders"]], dtype=np.int64), self.n_seg)
        self.colours = [defender_rgba(i, self.n_def) for i in range(self.n_def)]
        self.captor: dict[int, int] = {}
        self.missed: set[int] = set()
        self.down: dict[int, int] = {}  # defender -> tick it was lost (while lost)
        self.team_events: list[tuple[int, int, bool]] = []  # (tick, defender, lost?) not yet applied
        self.trail: dict[int, list[tuple[float, float]]] = {i: [] for i in range(self.n_def)}
        self._static()

    def _times(self, k: int) -> dict:
        return {"tick": k, "sim_time": k * self.tick_s}

    def _static(self) -> None:
        circle = [_xy(a) for a in np.linspace(0.0, 2.0 * math.pi, 181)]
        w = 2.0 * math.pi / self.n_seg
        ticks = [[_xy(s * w, 0.96), _xy(s * w, 1.04)] for s in range(self.n_seg)]
        self.c.add_static(
            "world/perimeter",
            "strips",
            strips=[circle] + ticks,
            colors=[0x505050FF] * (1 + self.n_seg),
            radii=[0.006] + [0.003] * self.n_seg,
        )
        every = max(1, self.n_seg // 12)
        ids = list(range(0, self.n_seg, every))
        self.c.add_static(
            "world/segment_ids",
            "points",
            positions=[_xy((s + 0.5) * w, 0.88) for s in ids],
            colors=[0x808080FF] * len(ids),
            labels=[str(s) for s in ids],
            radii=[0.004] * len(ids),
        )

    def add(self, s: TruthSlice) -> None:
        for t, i in s.lost:
            self.team_events.append((t, i, True))
        for t, i in s.rejoined:
            self.team_events.append((t, i, False))
        self.team_events.sort()
        for tj, j, i in s.captures:
            self.captor[j] = i
            self._event(self._tick_of(tj), "INFO", f"I{j} captured by D{i} at {tj:.3f} s")
        for tj, j in s.misses:
            self.missed.add(j)
            self._event(self._tick_of(tj), "WARN", f"I{j} got through (segment {self._segment(j)}) at {tj:.3f} s")
        for d in s.decisions:
            plans = ", ".join(f"D{i}: {p}" for i, p in d["plans"].items()) or "none"
            how = (
                f"{d['rounds']} CBBA rounds, plans from tick {d['applied_tick']}: {plans}"
                if d["rounds"]
                else "abandoned (a defender was lost)"
            )
            self._event(d["tick"], "INFO", f"decision at {d['time_s']:.2f} s among {d['alive']}: {how}")
        for k, row in enumerate(s.positions, start=s.first):
            self._row(k, row)

    def _tick_of(self, t: float) -> int:
        """The tick whose step resolved an arrival at ``t`` s: the first k with k * tick_s >= t."""
        return max(0, math.ceil(t / self.tick_s - 1e-9))

    def _segment(self, j: int) -> int:
        return int(round(self.ray[j] / (2.0 * math.pi / self.n_seg) - 0.5))

    def _event(self, k: int, level: str, text: str) -> None:
        self.c.add("world/events", "text", self._times(k), text=text, level=level)

    def _row(self, k: int, angles: Sequence[float]) -> None:
        while self.team_events and self.team_events[0][0] <= k:
            t, i, lost = self.team_events.pop(0)
            if lost:
                self.down.setdefault(i, t)
                self._event(t, "ERROR", f"D{i} lost at {t * self.tick_s:.2f} s" if t else f"D{i} absent")
            else:
                self.down.pop(i, None)
                self._event(t, "INFO", f"D{i} rejoined at {t * self.tick_s:.2f} s")
        times = self._times(k)
        pos = [_xy(a) for a in angles]
        up = [i not in self.down for i in range(self.n_def)]
        self.c.add(
            "world/defenders",
            "points",
            times,
            positions=pos,
            colors=[self.colours[i] if up[i] else _GREY for i in range(self.n_def)],
            labels=[f"D{i}" if up[i] else f"D{i} lost" for i in range(self.n_def)],
            radii=[0.05] * self.n_def,
        )
        strips, colours = [], []
        for i in range(self.n_def):
            if up[i]:
                self.trail[i] = (self.trail[i] + [pos[i]])[-TRAIL_TICKS:]
            if len(self.trail[i]) > 1:
                strips.append(list(self.trail[i]))
                colours.append(self.colours[i] if up[i] else _GREY)
        self.c.add("world/trails", "strips", times, strips=strips, colors=colours, radii=[0.012] * len(strips))
        t = k * self.tick_s
        r = 1.0 + self.v * (self.arrival - t)
        coming = [j for j in range(self.arrival.size) if r[j] > 1.0 and r[j] <= VIEW_RADIUS]
        self.c.add(
            "world/intruders/incoming",
            "points",
            times,
            positions=[_xy(self.ray[j], r[j]) for j in coming],
            colors=[_INCOMING] * len(coming),
            labels=[f"I{j}" for j in coming],
            radii=[0.03] * len(coming),
        )
        self.c.add(
            "world/intruders/tracks",
            "strips",
            times,
            strips=[[_xy(self.ray[j], r[j]), _xy(self.ray[j])] for j in coming],
            colors=[_TRACK] * len(coming),
            radii=[0.004] * len(coming),
        )
        arrived = self.arrival <= t + 1e-9
        caught = [j for j in sorted(self.captor) if arrived[j]]
        self.c.add(
            "world/intruders/captured",
            "points",
            times,
            positions=[_xy(self.ray[j]) for j in caught],
            colors=[self.colours[self.captor[j]] for j in caught],
            labels=[f"I{j}" for j in caught],
            radii=[0.045] * len(caught),
        )
        missed = [j for j in sorted(self.missed) if arrived[j]]
        ring = np.linspace(0.0, 2.0 * math.pi, _RING + 1)
        self.c.add(
            "world/intruders/missed",
            "strips",
            times,
            strips=[
                [(x + 0.045 * math.cos(a), y + 0.045 * math.sin(a)) for a in ring]
                for x, y in (_xy(self.ray[j]) for j in missed)
            ],
            colors=[_MISSED] * len(missed),
            radii=[0.008] * len(missed),
        )
        self.c.add("world/score/captured", "scalar", times, value=float(len(caught)))
        self.c.add("world/score/missed", "scalar", times, value=float(len(missed)))


def record_truth(columns: Columns, record, max_cbba_rounds: int = 100) -> Truth:
    """The whole of a finished ``EpisodeRecord`` as truth rows (what the offline converter writes)."""
    truth = Truth(columns, record.scenario, record.tick_s, max_cbba_rounds)
    truth.add(TruthCursor().take(record, ended=True))
    return truth


# ---------------------------------------------------------------------- belief


class Belief:
    """One defender's belief as rows of ``Columns`` (module doc), from the messages its
    core took and sent (``observed``, ``bids``, ``round_done``, ``planned``) and its
    waits (``waited``)."""

    def __init__(
        self, columns: Columns, defender: int, zones: int, intruder_speed: float = WorldParams().intruder_speed
    ) -> None:
        self.c, self.me, self.zones, self.v = columns, int(defender), int(zones), float(intruder_speed)
        self.root = f"defenders/{self.me}"
        self.start: EpisodeStart | None = None
        self.obs: Observation | None = None
        self.known: dict[int, int] = {}  # intruder id -> segment, of the decision under way
        self.waits = 0

    def _times(self, tick: int, rnd: int | None = None) -> dict:
        s = self.start
        out = {"tick": tick, "sim_time": tick * s.tick_s}
        out["cbba_step"] = tick * s.max_cbba_rounds + (0 if rnd is None else rnd)
        return out

    def _text(self, path: str, times: dict, text: str, level: str = "INFO") -> None:
        self.c.add(f"{self.root}/{path}", "text", times, text=text, level=level)

    def observed(self, start: EpisodeStart, obs: Observation, labels: np.ndarray) -> None:
        """A decision opened: its Observation and the network's zone values."""
        self.start, self.obs = start, obs
        n = start.n_segments
        self.known = {int(j): int(seg) for j, seg, _ in obs.intruders}
        times = self._times(obs.tick)
        colour = defender_rgba(self.me, start.n_defenders)
        seen = list(obs.intruders)
        self.c.add(
            f"{self.root}/view",
            "points",
            times,
            positions=[_xy(float(segment_centre(seg, n)), 1.0 + self.v * tta) for _, seg, tta in seen],
            colors=[colour] * len(seen),
            labels=[f"I{j}" for j, _, _ in seen],
            radii=[0.022] * len(seen),
        )
        self.c.add(
            f"{self.root}/view/neighbours",
            "points",
            times,
            positions=[_xy(float(segment_centre(seg, n)), 0.93) for _, seg in obs.defenders],
            colors=[colour] * len(obs.defenders),
            labels=[f"D{j}" for j, _ in obs.defenders],
            radii=[0.02] * len(obs.defenders),
        )
        self.c.add(
            f"{self.root}/view/self",
            "points",
            times,
            positions=[_xy(obs.own_angle, 0.93)],
            colors=[colour],
            labels=[f"D{self.me} view"],
            radii=[0.025],
        )
        self.c.add(f"{self.root}/confidence", "bars", times, values=[float(x) for x in np.ravel(labels)])
        self._text(
            "cbba/bundle",
            times,
            f"tick {obs.tick}: sees {[j for j, _, _ in seen]}, neighbours "
            f"{[j for j, _ in obs.defenders]}, zone values "
            f"{[round(float(x), 3) for x in np.ravel(labels)]}",
        )

    def shared(self, msgs: Sequence[SharedObservation]) -> None:
        """The neighbours' shared observations its auction started from (intruder segments)."""
        for m in msgs:
            for j, seg, _ in m.intruders:
                self.known.setdefault(int(j), int(seg))

    def bids(self, b: Bids) -> None:
        """Round ``b.round``'s bundle phase: the tasks we win, and the channel's drops to us."""
        if self.obs is None or b.tick != self.obs.tick:
            return
        times = self._times(b.tick, b.round)
        mine = [t for t, z in zip(b.task_ids, b.z) if z == self.me]
        self._text(
            "cbba/bundle",
            times,
            f"tick {b.tick}, round {b.round}: bundle phase wins {mine}{' (changed)' if b.changed else ''}",
        )
        self.c.add(f"{self.root}/cbba/bundle_size", "scalar", times, value=float(len(mine)))
        s = self.start
        dropped = [
            j
            for j in self.obs.alive
            if j != self.me and link_fate(s.channel, s.seed, s.episode, b.tick, b.round, j, self.me).dropped
        ]
        if dropped:
            self._text(
                "lost",
                times,
                f"tick {b.tick}, round {b.round}: the channel dropped the bids of {['D%d' % j for j in dropped]}",
                "WARN",
            )

    def round_done(self, m: RoundDone) -> None:
        """Round ``m.round``'s consensus: our path after it."""
        if self.obs is None or m.tick != self.obs.tick:
            return
        times = self._times(m.tick, m.round)
        self._text(
            "cbba/bundle",
            times,
            f"tick {m.tick}, round {m.round}: path after consensus {list(m.path)}"
            f"{' (changed)' if m.changed else ' (quiet)'}",
        )
        n = self.start.n_segments
        pts = [_xy(self.obs.own_angle)] + [
            _xy(float(segment_centre(self.known[j], n)), 1.0) for j in m.path if j in self.known
        ]
        self.c.add(
            f"{self.root}/cbba/path",
            "strips",
            times,
            strips=[pts] if len(pts) > 1 else [],
            colors=[defender_rgba(self.me, self.start.n_defenders)] * (len(pts) > 1),
            radii=[0.01] * (len(pts) > 1),
        )

    def planned(self, end: AuctionEnd, plan: Sequence[int]) -> None:
        if self.obs is None or end.tick != self.obs.tick:
            return
        self._text(
            "plan", self._times(end.tick, end.round), f"tick {end.tick}: plan after round {end.round}: {list(plan)}"
        )

    def waited(self, tick: int, rnd: int, phase: str, waited_s: float, messages: int) -> None:
        if self.start is None:
            return
        self.waits += 1
        times = self._times(tick, max(rnd, 0))
        self._text(
            "lost",
            times,
            f"tick {tick}, round {rnd} ({phase}): nothing moved for {waited_s:g} s; sent our "
            f"last {messages} messages again",
            "ERROR",
        )
        self.c.add(f"{self.root}/lost/waits", "scalar", times, value=float(self.waits))


# ---------------------------------------------------------------------- sinks


@dataclass(frozen=True)
class RecordTarget:
    """Where a process's recording goes: ``path`` (an .rrd file) and/or ``live_url`` (a
    viewer's gRPC address, e.g. rerun+http://127.0.0.1:9876/proxy; "" for that default)."""

    path: str | None = None
    live_url: str | None = None

    def __post_init__(self) -> None:
        if self.path is None and self.live_url is None:
            raise ConfigError("a recording needs a file or a viewer to go to")
        if self.path is not None and not self.path.endswith(".rrd"):
            raise ConfigError(f"{self.path}: a rerun recording file must end in .rrd")


def _stream(rr, target: RecordTarget, rid: str):
    rec = rr.RecordingStream(APP_ID, recording_id=rid)
    if target.path is not None:
        rec.save(target.path)
    if target.live_url is not None:
        rec.connect_grpc(target.live_url or None)
    return rec


class Recorder:
    """A process's recording. ``submit(fn, *args)`` keeps a call for later (a deque append:
    any thread may call it, none is woken); the calls run, in order, on the recorder's
    ``Columns``, which are then sent:

    - to a file: all at ``close``, when the process's run is over, so that recording costs
      an episode nothing but the observers' hand-over (a process killed before ``close``
      leaves no file);
    - to a viewer: every ``LIVE_FLUSH_S`` on a thread of the recorder's own (never a Zenoh
      callback thread), rerun imported before the run starts, and at ``close``.

    An episode's rows go to the recording of that episode's id (``recording_id``); with
    more than one episode a file gets one part per episode (``episode_part``)."""

    def __init__(self, target: RecordTarget, run_id: str) -> None:
        self.target, self.run_id = target, run_id
        self.columns = Columns()
        self._calls: deque = deque()
        self._rec = None
        self._rr = None
        self._episode: int | None = None
        self._lock = threading.Lock()  # one drain at a time (the live thread, close)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if target.live_url is not None:
            self._rr = import_rerun()  # seconds of CPU: before the run, not in its first episode
            _warm(self._rr)
            self._thread = threading.Thread(target=self._live, name="dpdp-recorder", daemon=True)
            self._thread.start()

    def submit(self, fn, *args) -> None:
        self._calls.append((fn, args))

    def _live(self) -> None:
        while not self._stop.wait(LIVE_FLUSH_S):
            self._drain()

    def _drain(self) -> None:
        with self._lock:
            if self._rr is None:
                self._rr = import_rerun()
            while self._calls:
                fn, args = self._calls.popleft()
                fn(*args)
            self._send()

    def episode(self, episode: int) -> None:
        """(While draining.) Rows from now on belong to ``episode``."""
        if episode == self._episode:
            return
        self._send()
        self._finish()
        target = self.target
        if episode > 0 and target.path is not None:
            target = RecordTarget(episode_part(target.path, episode), target.live_url)
        self._rec = _stream(self._rr, target, recording_id(self.run_id, episode))
        self._episode = episode

    def _send(self) -> None:
        if self._rec is not None and len(self.columns):
            self.columns.send(self._rec)

    def _finish(self) -> None:
        """Flush and close the current stream; a viewer that is not there is one warning."""
        if self._rec is None:
            return
        rec, self._rec = self._rec, None
        try:
            rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
        except RuntimeError as exc:  # rerun's flush: the viewer never answered (a file raises nothing here)
            if self.target.path is not None and self.target.live_url is None:
                raise
            log.warning("rerun viewer at %s: %s", self.target.live_url, exc)
        rec.disconnect()

    def close(self) -> None:
        """Run the calls left, send their rows and close the file or stream."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self._drain()
        with self._lock:
            self._finish()


def episode_part(path: str | Path, episode: int) -> str:
    """The file of episode ``episode`` of a recording asked for at ``path`` (the first: itself)."""
    p = Path(path)
    return str(p) if episode == 0 else str(p.with_name(f"{p.stem}.episode_{episode:04d}{p.suffix}"))


class WorldRecorder:
    """The world process's observer (``worldsim.node.WorldObserver``): after every tick it
    takes what the record gained (``TruthCursor.take``, on the world's loop) and hands it
    to the recorder."""

    def __init__(self, recorder: Recorder, max_cbba_rounds: int = 100) -> None:
        self.r, self.rounds = recorder, max_cbba_rounds
        self.cursor: TruthCursor | None = None
        self.truth: Truth | None = None
        self._core = None  # the WorldCore of the episode under way

    def stepped(self, core) -> None:
        if self._core is not core:
            self._core, self.cursor = core, TruthCursor()
            self.r.submit(self._begin, core.config.episode, core.record.scenario, core.record.tick_s)
        self.r.submit(self._add, self.cursor.take(core.record))

    def ended(self, core) -> None:
        if self._core is not core:
            self.stepped(core)
        self.r.submit(self._add, self.cursor.take(core.record, ended=True))
        self.r.submit(self.r._send)

    def _begin(self, episode: int, scenario: dict, tick_s: float) -> None:
        self.r.episode(episode)
        self.truth = Truth(self.r.columns, scenario, tick_s, self.rounds)

    def _add(self, s: TruthSlice) -> None:
        self.truth.add(s)


class DefenderRecorder:
    """A defender process's observer (``agents.node.DefenderObserver``): from the messages
    its core took and sent it picks the belief events (a new decision, each round's bids
    and RoundDone, the plan, the waits) and hands them to the recorder. It may be
    called on Zenoh's callback thread, under the node's lock: it only reads the core's
    current decision (immutable messages and arrays) and appends."""

    def __init__(self, recorder: Recorder, defender: int, zones: int) -> None:
        self.r, self.me = recorder, int(defender)
        self.belief = Belief(recorder.columns, defender, zones)
        self._episode: int | None = None
        self._auction: tuple[int, int] | None = None  # (episode, tick) whose auction start was taken

    def handled(self, core, msg, outs) -> None:
        d, s = core.decision, core.start
        for o in outs:
            m = o.msg
            if isinstance(m, SharedObservation) and d is not None and d.obs.tick == m.tick:
                if s.episode != self._episode:
                    self._episode = s.episode
                    self.r.submit(self.r.episode, s.episode)
                self.r.submit(self.belief.observed, s, d.obs, d.labels)
            elif isinstance(m, Bids):
                if m.round == 0 and d is not None and d.obs.tick == m.tick and self._auction != (m.episode, m.tick):
                    self._auction = (m.episode, m.tick)
                    self.r.submit(self.belief.shared, tuple(d.shared.values()))
                self.r.submit(self.belief.bids, m)
            elif isinstance(m, RoundDone):
                self.r.submit(self.belief.round_done, m)
        if isinstance(msg, AuctionEnd) and d is not None and d.end_round == msg.round and d.obs.tick == msg.tick:
            self.r.submit(self.belief.planned, msg, core.plan)

    def resent(self, core, waited_s: float, messages: int) -> None:
        d = core.decision
        if d is not None:
            self.r.submit(self.belief.waited, d.obs.tick, d.round, core.phase.value, waited_s, messages)


# ---------------------------------------------------------------------- files


def record_episode_file(ep, out: str | Path) -> int:
    """Write the recording of an episode file (``episode_record.EpisodeFile``) to ``out``
    (the truth only: a record holds no beliefs); returns the rows written."""
    rr = import_rerun()
    out = Path(out)
    if not out.parent.is_dir():
        raise ConfigError(f"{out}: no such directory {str(out.parent)!r}")
    if out.suffix != ".rrd":
        raise ConfigError(f"{out}: a rerun recording file must end in .rrd")
    cfg = ep.doc.get("config") or {}
    columns = Columns()
    record_truth(columns, ep.record, int(cfg.get("max_cbba_rounds", 100)))
    rows = len(columns)
    rec = _stream(rr, RecordTarget(str(out)), recording_id(str(ep.doc.get("run_id", "episode")), ep.episode))
    columns.send(rec)
    rec.flush()
    rec.disconnect()
    return rows


def merge_episode_parts(parts_dir: str | Path, run_id: str, episodes: int, out: str | Path) -> list[str]:
    """Merge the per-process files of a swarm run (``parts_dir``: world.rrd, defender_<i>.rrd
    and their ``episode_part`` s) into one recording per episode at ``out`` (its
    ``episode_part`` s after the first); returns the files written. A part that cannot be
    read (a killed process's, cut short) is left out."""
    written = []
    for e in range(episodes):
        files = sorted(Path(parts_dir).glob(Path(episode_part("x.rrd", e)).name.replace("x", "*", 1)))
        if e == 0:
            files = [f for f in files if ".episode_" not in f.name]
        good = [f for f in files if f.stat().st_size > 0]
        if not good:
            continue
        target = episode_part(out, e)
        merge_recordings(good, target, recording_id(run_id, e))
        written.append(target)
    return written


def merge_recordings(parts: Sequence[str | Path], out: str | Path, rid: str) -> None:
    """Merge per-process recording files of one recording id into one file (rerun's chunk
    API: the same as opening them together, ``rerun a.rrd b.rrd``)."""
    import_rerun()
    from rerun.chunk import LazyChunkStream, RrdReader

    streams = [RrdReader(str(p)).stream() for p in parts]
    LazyChunkStream.merge(*streams).write_rrd(str(out), application_id=APP_ID, recording_id=rid)
