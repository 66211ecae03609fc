"""``dpdp world``: the world-simulator process of a run (``dpdp swarm`` starts it for you;
run it by hand for a run across machines)."""

from __future__ import annotations

import argparse

from ..processes import world_main
from ._flags import add_endpoint_flags, add_record_flags, add_run_flags, record_of, run_config_from_args, with_endpoints

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_run_flags(p)
    add_endpoint_flags(p)
    p.add_argument("--out", help="directory for episode records (episode_NNNN.json, results.json)")
    p.add_argument("--status", help="append progress events as JSON lines to this file (used by dpdp swarm)")
    p.add_argument("--log-level", default="INFO")
    add_record_flags(p, "the world's truth")


def run(args: argparse.Namespace) -> int:
    config = with_endpoints(run_config_from_args(args, name_the_run=True), args, ["tcp/127.0.0.1:7447"])
    return world_main(config, args.out, args.status, args.log_level, args.credentials, record_of(args))
