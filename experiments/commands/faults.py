"""``dpdp faults``: every pipeline under message loss, latency, crashed defenders and
partitions (``experiments.studies.faults``).

The sweep runs the lock-step in-process driver, which the equivalence tests show gives
exactly the Zenoh swarm's result for the same seed and faults; ``dpdp swarm --loss ...
--kill ... --partition ...`` runs any single cell on real processes.
"""

from __future__ import annotations

import argparse

from dpdp.protocol.errors import ConfigError

from .. import studies
from ._flags import add_study_flags, floats, ints, run_study

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_study_flags(p, episodes=100)
    p.add_argument("--observation", choices=["partial", "full", "both"], default="partial")
    p.add_argument("--seeds", type=int, default=1, help="repetitions per cell (seeds seed .. seed+n-1)")
    p.add_argument(
        "--pipelines",
        default=",".join(studies.FAULT_PIPELINES),
        help=f"comma-separated, of {', '.join(studies.FAULT_PIPELINES)}",
    )
    p.add_argument("--loss", default="0,0.25,0.5,0.75,0.9,1.0", help="loss probabilities to sweep")
    p.add_argument("--latency-ms", default="", help="latencies to sweep, ms (e.g. 0,25,50,100,200)")
    p.add_argument("--crashes", default="", help="numbers of defenders killed (e.g. 1,2)")
    p.add_argument("--kill-time", type=float, default=2.0, help="when the victims die, s")
    p.add_argument(
        "--partitions",
        default="t0,window",
        help="partitions to run: t0 (from the start), window (during --partition-window); '' none",
    )
    p.add_argument("--partition-size", type=int, default=2, help="defenders 0..K-1 are cut off from the rest")
    p.add_argument("--partition-window", default="2.5,5.0", help="FROM,TO s of the window partition")
    p.add_argument("--prior", type=float, help="the hybrid pipeline's prior, rad (default: its default)")


def run(args: argparse.Namespace) -> int:
    window = floats(args.partition_window, "--partition-window")
    if len(window) != 2:
        raise ConfigError(f"--partition-window: expected FROM,TO, got {args.partition_window!r}")
    if args.partition_size < 1:
        raise ConfigError(f"--partition-size: at least 1 defender, got {args.partition_size}")
    modes = ["partial", "full"] if args.observation == "both" else [args.observation]
    return run_study(
        args,
        studies.faults,
        modes=modes,
        losses=floats(args.loss, "--loss"),
        latencies_ms=floats(args.latency_ms, "--latency-ms"),
        crashes=ints(args.crashes, "--crashes"),
        partitions=[v.strip() for v in args.partitions.split(",") if v.strip()],
        pipelines=[v.strip() for v in args.pipelines.split(",") if v.strip()],
        seeds=args.seeds,
        kill_time=args.kill_time,
        partition_size=args.partition_size,
        window_s=tuple(window),
        prior=args.prior,
    )
