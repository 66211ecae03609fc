"""Scenarios: where the defenders start and where and when the intruders arrive.

A scenario is everything the expert needs (the paper's STMTA is solved at t = 0 with
every intruder's arrival segment and time known). Generation follows the paper
("Expert policy-based data generation"): a Poisson number of arrivals with mean
``arrival_rate * horizon``, arrival times uniform on (0, horizon] (the order statistics
of a Poisson process), segments uniform without replacement when at most one intruder
per segment is allowed (so at most ``n_segments`` intruders), defenders at uniformly
random (distinct) segments.

The JSON interchange format (segments 0-based anticlockwise, times in seconds from now,
speed in rad/s on the unit circle)::

    {"n_segments": 36, "defender_speed": 1.2, "defenders": [segment, ...],
     "intruders": [{"segment": s, "arrival_time": t}, ...]}
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from msgspec import Meta

from dpdp.protocol.errors import ConfigError
from dpdp.protocol.fields import FLOAT_MAX, Params, from_doc
from dpdp.protocol.geometry import arc_from_angle, segment_centre
from dpdp.protocol.seeds import Stream, stream

from .params import WorldParams

__all__ = [
    "Scenario",
    "ScenarioDoc",
    "IntruderDoc",
    "generate_scenario",
    "episode_scenario",
    "load_scenario",
    "scenario_from_dict",
    "save_scenario",
]


@dataclass(frozen=True, eq=False)
class Scenario:
    """One d-PDP instance.

    Attributes:
        n_segments: segments of the circle.
        defender_speed: angular speed limit, rad/s.
        defenders: (N,) int64 start segment of each defender.
        intruder_segments: (M,) int64 arrival segment of each intruder.
        arrival_times: (M,) float64 arrival time at the perimeter, s (> 0).
        start_angles: (N,) float64 angle of each defender, rad, when it does not start at
            its segment's centre (a snapshot of an episode under way, ``WorldCore.snapshot``);
            None: every defender starts at the centre of its segment.
    """

    n_segments: int
    defender_speed: float
    defenders: np.ndarray
    intruder_segments: np.ndarray
    arrival_times: np.ndarray
    start_angles: np.ndarray | None = None

    @property
    def n_defenders(self) -> int:
        return int(self.defenders.shape[0])

    @property
    def n_intruders(self) -> int:
        return int(self.intruder_segments.shape[0])

    def to_dict(self) -> dict:
        return {
            "n_segments": int(self.n_segments),
            "defender_speed": float(self.defender_speed),
            "defenders": [int(s) for s in np.asarray(self.defenders).tolist()],
            "intruders": [
                {"segment": int(s), "arrival_time": float(t)}
                for s, t in zip(np.asarray(self.intruder_segments).tolist(), np.asarray(self.arrival_times).tolist())
            ],
        }

    def with_defenders(self, defenders) -> "Scenario":
        """The same intruders with another team (team-size studies), starting at segment centres."""
        return Scenario(
            self.n_segments,
            self.defender_speed,
            np.asarray(defenders, dtype=np.int64),
            self.intruder_segments,
            self.arrival_times,
        )

    @property
    def start_angle_of(self) -> np.ndarray:
        """(N,) where each defender starts, rad: ``start_angles`` or its segment's centre."""
        if self.start_angles is not None:
            return self.start_angles
        return segment_centre(self.defenders, self.n_segments)

    def first_leg_distances(self, segments: np.ndarray) -> np.ndarray:
        """(N, K) arc from each defender's start angle to the centre of each of ``segments``, rad
        (``protocol.geometry.arc_from_angle``, the distance every solver and the world use)."""
        segs = np.asarray(segments, dtype=np.int64)
        return arc_from_angle(self.start_angle_of[:, None], segs[None, :], self.n_segments)


def episode_scenario(world: WorldParams, seed: int, k: int) -> Scenario:
    """Scenario k of run seed ``seed``: ``generate_scenario(world, stream(seed, SCENARIO, k))``.

    The one definition of "scenario k of seed s", shared by the data set, the evaluation
    studies, the in-process driver and the world process.
    """
    return generate_scenario(world, stream(seed, Stream.SCENARIO, k))


def generate_scenario(params: WorldParams, rng: np.random.Generator) -> Scenario:
    """Draw one scenario from the paper's distribution (see module docstring).

    Draw order (fixed, so a seed always gives the same scenario): defender segments,
    intruder count, intruder segments, arrival times.
    """
    n = params.n_segments
    if params.distinct_defender_segments:
        defenders = rng.choice(n, size=params.n_defenders, replace=False)
    else:
        defenders = rng.integers(0, n, size=params.n_defenders)
    count = int(rng.poisson(params.arrival_rate * params.horizon))
    if params.one_intruder_per_segment:
        count = min(count, n)
        segments = rng.choice(n, size=count, replace=False)
    else:
        segments = rng.integers(0, n, size=count)
    # 1 - U is in (0, 1], so no intruder arrives at exactly t = 0.
    times = np.sort(params.horizon * (1.0 - rng.random(count)))
    return Scenario(
        n, params.defender_speed, defenders.astype(np.int64), segments.astype(np.int64), times.astype(np.float64)
    )


class IntruderDoc(Params, frozen=True):
    """One intruder of a scenario file: ``segment`` (0-based) and ``arrival_time`` (s, > 0)."""

    segment: Annotated[int, Meta(ge=0)]
    arrival_time: Annotated[float, Meta(gt=0.0, le=FLOAT_MAX)]


class ScenarioDoc(Params, frozen=True):
    """The scenario file format (module docstring); validated by msgspec (``protocol.fields``)."""

    n_segments: Annotated[int, Meta(ge=2, le=1_000_000)]
    defender_speed: Annotated[float, Meta(gt=0.0, le=FLOAT_MAX)]
    defenders: Annotated[tuple[Annotated[int, Meta(ge=0)], ...], Meta(min_length=1, max_length=1_000_000)]
    intruders: tuple[IntruderDoc, ...]

    def __post_init__(self) -> None:
        n = self.n_segments
        for i, s in enumerate(self.defenders):
            if s >= n:
                raise ConfigError(f"defenders[{i}]: segment {s} out of range 0..{n - 1}")
        for j, item in enumerate(self.intruders):
            if item.segment >= n:
                raise ConfigError(f"intruders[{j}].segment: segment {item.segment} out of range 0..{n - 1}")


def scenario_from_dict(data: Any, one_intruder_per_segment: bool = True) -> Scenario:
    """Validate a decoded scenario document and build the Scenario.

    Raises ConfigError naming the offending field for: a non-object document, missing or
    unknown keys, wrong types, n_segments < 2, a non-positive speed, a segment out of
    range, a non-positive arrival time, or two intruders in one segment when
    ``one_intruder_per_segment`` is set.
    """
    doc = from_doc(ScenarioDoc, data)
    if one_intruder_per_segment:
        seen: dict[int, int] = {}
        for j, item in enumerate(doc.intruders):
            if item.segment in seen:
                raise ConfigError(
                    f"intruders[{j}].segment: segment {item.segment} already holds "
                    f"intruders[{seen[item.segment]}] (at most one intruder per segment)"
                )
            seen[item.segment] = j
    return Scenario(
        doc.n_segments,
        doc.defender_speed,
        np.array(doc.defenders, dtype=np.int64),
        np.array([i.segment for i in doc.intruders], dtype=np.int64),
        np.array([i.arrival_time for i in doc.intruders], dtype=np.float64),
    )


def load_scenario(path: str | Path, one_intruder_per_segment: bool = True) -> Scenario:
    """Read and validate a scenario JSON file (errors name the file and the field)."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read scenario file: {exc.strerror}") from exc
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}: not valid JSON: {exc}") from exc
    try:
        return scenario_from_dict(data, one_intruder_per_segment)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc


def save_scenario(scenario: Scenario, path: str | Path) -> None:
    Path(path).write_text(json.dumps(scenario.to_dict(), indent=1) + "\n")
