"""``dpdp faults``: DSL success under message loss, latency and crashed defenders (``experiments.studies.faults``).

The sweep runs the lock-step in-process driver, which the equivalence tests show gives
exactly the Zenoh swarm's result for the same seed and faults; ``dpdp swarm --loss ...
--kill ...`` runs any single cell on real processes.
"""

from __future__ import annotations

import argparse

from .. import studies
from ._flags import add_study_flags, floats, ints, run_study

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_study_flags(p, episodes=100)
    p.add_argument("--observation", choices=["partial", "full"], default="partial")
    p.add_argument("--seeds", type=int, default=3, help="repetitions per cell (seeds seed .. seed+n-1)")
    p.add_argument("--loss", default="0,0.1,0.2,0.3,0.4,0.5", help="loss probabilities to sweep")
    p.add_argument("--latency-ms", default="0,25,50,100,200", help="latencies to sweep, ms")
    p.add_argument("--crashes", default="0,1,2", help="numbers of defenders killed")
    p.add_argument("--kill-time", type=float, default=2.0, help="when the victims die, s")


def run(args: argparse.Namespace) -> int:
    return run_study(args, studies.faults, mode=args.observation, losses=floats(args.loss, "--loss"),
                     latencies_ms=floats(args.latency_ms, "--latency-ms"), crashes=ints(args.crashes, "--crashes"),
                     seeds=args.seeds, kill_time=args.kill_time)
