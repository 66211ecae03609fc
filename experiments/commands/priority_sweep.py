"""``dpdp priority-sweep``: the priority pipeline's bonus, urgency and decision times on
validation scenarios (how the defaults were chosen; ``experiments.studies.priority_sweep``)."""

from __future__ import annotations

import argparse

from dpdp.protocol.errors import ConfigError

from .. import studies
from ._flags import add_study_flags, floats, run_study

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_study_flags(p, episodes=200)
    p.set_defaults(seed=2)
    p.add_argument("--bonuses", default="0.5,2,8", help="rad per unit of confidence")
    p.add_argument("--urgencies", default="0,3,10,30", help="rad per second of arrival time")
    p.add_argument(
        "--replans",
        default="0.5:off,1:on,2:off",
        help="decision times to compare at the best weights: REPLAN_S:on|off (on: also on first sightings)",
    )


def _replans(text: str) -> list[tuple[float, bool]]:
    out = []
    for item in text.split(","):
        try:
            s, sight = item.split(":")
            if sight not in ("on", "off"):
                raise ValueError
            out.append((float(s), sight == "on"))
        except ValueError:
            raise ConfigError(f"--replans: expected REPLAN_S:on|off items, got {item!r}") from None
    return out


def run(args: argparse.Namespace) -> int:
    return run_study(
        args,
        studies.priority_sweep,
        bonuses=floats(args.bonuses, "--bonuses"),
        urgencies=floats(args.urgencies, "--urgencies"),
        replans=_replans(args.replans),
    )
