"""``dpdp defender``: one defender process of a run (``dpdp swarm`` starts them for you;
run them by hand for a run across machines)."""

from __future__ import annotations

import argparse

from ..processes import defender_main
from ._flags import add_endpoint_flags, add_record_flags, add_run_flags, record_of, run_config_from_args, with_endpoints

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--id", type=int, required=True, help="defender id (0..N-1)")
    add_run_flags(p)
    add_endpoint_flags(p)
    p.add_argument("--stats", help="write the exit counters as JSON to this file")
    p.add_argument("--log-level", default="INFO")
    add_record_flags(p, "this defender's belief")


def run(args: argparse.Namespace) -> int:
    config = with_endpoints(run_config_from_args(args, name_the_run=True), args, ["tcp/127.0.0.1:0"])
    return defender_main(config, args.id, args.stats, args.log_level, args.credentials, record_of(args))
