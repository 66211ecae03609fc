"""World parameters of the discrete perimeter defense problem (d-PDP).

The paper ("Simulation results", "Expert policy-based data generation") fixes the
circle (36 segments), the team (5 defenders at random segments) and the intruder
process (Poisson, rate 4 per second over 8 s, segments uniform, at most one intruder
per segment). It gives no speeds. ``defender_speed`` is calibrated so that the paper's
expert captures about 85 % of the intruders (``experiments/calibrate.py``; docs/results.md).
"""

from __future__ import annotations

import dataclasses
from typing import Annotated, Any, Mapping

from msgspec import Meta

from dpdp.protocol.errors import ConfigError
from dpdp.protocol.fields import FLOAT_MAX, Params, from_doc

__all__ = ["WorldParams", "CALIBRATED_DEFENDER_SPEED"]

#: Defender speed (rad/s) at which the paper's expert captures 85 % on the default
#: scenario distribution; bisection by ``dpdp calibrate`` over 2,000 scenarios gave 1.098 (docs/results.md).
CALIBRATED_DEFENDER_SPEED = 1.1

_Positive = Annotated[float, Meta(gt=0.0, le=FLOAT_MAX)]


class WorldParams(Params, frozen=True):
    """The d-PDP world and its scenario distribution.

    Attributes:
        n_segments: segments of the unit circle (paper: 36; ``--segments``). A team larger
            than 36 needs a larger circle: defenders start in distinct segments.
        n_defenders: team size (paper: 5).
        arrival_rate: Poisson rate of intruder arrivals, 1/s (paper: 4).
        horizon: length of the arrival window, s (paper: 8).
        one_intruder_per_segment: at most one intruder per segment per scenario (paper: yes).
        distinct_defender_segments: defenders start in distinct segments.
        defender_speed: angular speed limit of a defender, rad/s (calibrated, see module doc).
        intruder_speed: radial speed of intruders, unit radii/s; intruder j starts at
            radius 1 + intruder_speed * t_j so that it reaches the perimeter at t_j.
    """

    n_segments: Annotated[int, Meta(ge=3, le=1_000_000)] = 36
    n_defenders: Annotated[int, Meta(ge=1, le=1_000_000)] = 5
    arrival_rate: _Positive = 4.0
    horizon: _Positive = 8.0
    one_intruder_per_segment: bool = True
    distinct_defender_segments: bool = True
    defender_speed: _Positive = CALIBRATED_DEFENDER_SPEED
    intruder_speed: _Positive = 0.25

    def __post_init__(self) -> None:
        if self.distinct_defender_segments and self.n_defenders > self.n_segments:
            raise ConfigError(
                f"n_defenders: {self.n_defenders} defenders do not fit in {self.n_segments} segments (each starts "
                f"in its own); a team of {self.n_defenders} needs --segments {self.n_defenders} or more"
            )

    def for_team(self, n_defenders: int) -> "WorldParams":
        """The same world with another team size (a team larger than the circle is a
        ``ConfigError``, unless the world lets defenders share segments)."""
        return dataclasses.replace(self, n_defenders=n_defenders)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "WorldParams":
        return from_doc(cls, dict(data), "world")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)
