"""``dpdp faults``: every pipeline under message loss, latency, crashed defenders and
partitions (``experiments.studies.faults``).

The sweep runs the lock-step in-process driver, which the equivalence tests show gives
exactly the Zenoh swarm's result for the same seed and faults; ``dpdp swarm --loss ...
--kill ... --partition ...`` runs any single cell on real processes.

``--timing realtime`` runs the loss sweep on real processes instead
(``experiments.studies.faults_realtime``): each (observation, pipeline, loss) cell is one
swarm run over Zenoh (``experiments.swarm.launch``, as ``dpdp swarm --timing realtime``)
with ``--latency-ms`` on every peer message, its run directory under ``--runs-dir``,
beside the same cells in lock-step. Crashes and partitions are lock-step only there.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from pathlib import Path

from dpdp.protocol.errors import ConfigError

from .. import studies
from ..inprocess import run_inprocess
from ._flags import add_study_flags, floats, ints, run_study

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_study_flags(p, episodes=100)
    p.add_argument("--observation", choices=["partial", "full", "both"], default="partial")
    p.add_argument("--seeds", type=int, default=1, help="repetitions per cell (seeds seed .. seed+n-1)")
    p.add_argument(
        "--pipelines",
        default=",".join(studies.FAULT_PIPELINES),
        help=f"comma-separated, of {', '.join(studies.FAULT_PIPELINES)} (real time: all but all-seen)",
    )
    p.add_argument("--loss", default="0,0.25,0.5,0.75,0.9,1.0", help="loss probabilities to sweep")
    p.add_argument(
        "--latency-ms",
        default="",
        help="lock-step: latencies to sweep, ms (e.g. 0,25,50,100,200); real time: the one delay of "
        "every peer message, ms (default 0)",
    )
    p.add_argument("--crashes", default="", help="numbers of defenders killed (e.g. 1,2); lock-step only")
    p.add_argument("--kill-time", type=float, default=2.0, help="when the victims die, s")
    p.add_argument(
        "--partitions",
        default=None,
        help="partitions to run: t0 (from the start), window (during --partition-window); '' none "
        "(default t0,window; lock-step only)",
    )
    p.add_argument("--partition-size", type=int, default=2, help="defenders 0..K-1 are cut off from the rest")
    p.add_argument("--partition-window", default="2.5,5.0", help="FROM,TO s of the window partition")
    p.add_argument("--prior", type=float, help="the hybrid pipeline's prior, rad (default: its default)")
    p.add_argument(
        "--timing",
        choices=["lockstep", "realtime"],
        default="lockstep",
        help="lockstep: the in-process sweep (default); realtime: the loss sweep as swarms of processes "
        "over Zenoh, paced by the wall clock, beside lock-step",
    )
    p.add_argument(
        "--runs-dir",
        default="runs",
        help="real time: the swarm run directories go to RUNS_DIR/<run_id>/ (default runs/)",
    )


def run(args: argparse.Namespace) -> int:
    modes = ["partial", "full"] if args.observation == "both" else [args.observation]
    pipelines = [v.strip() for v in args.pipelines.split(",") if v.strip()]
    if args.timing == "realtime":
        return _run_realtime(args, modes, pipelines)
    window = floats(args.partition_window, "--partition-window")
    if len(window) != 2:
        raise ConfigError(f"--partition-window: expected FROM,TO, got {args.partition_window!r}")
    if args.partition_size < 1:
        raise ConfigError(f"--partition-size: at least 1 defender, got {args.partition_size}")
    partitions = "t0,window" if args.partitions is None else args.partitions
    return run_study(
        args,
        studies.faults,
        modes=modes,
        losses=floats(args.loss, "--loss"),
        latencies_ms=floats(args.latency_ms, "--latency-ms"),
        crashes=ints(args.crashes, "--crashes"),
        partitions=[v.strip() for v in partitions.split(",") if v.strip()],
        pipelines=pipelines,
        seeds=args.seeds,
        kill_time=args.kill_time,
        partition_size=args.partition_size,
        window_s=tuple(window),
        prior=args.prior,
    )


def _run_realtime(args: argparse.Namespace, modes: list[str], pipelines: list[str]) -> int:
    """The real-time loss sweep (module doc): the options it cannot take are one line each."""
    if ints(args.crashes, "--crashes"):
        raise ConfigError("--crashes: lock-step only; --timing realtime sweeps --loss")
    if args.partitions and args.partitions.strip():
        raise ConfigError("--partitions: lock-step only; --timing realtime sweeps --loss")
    latencies = floats(args.latency_ms, "--latency-ms")
    if len(latencies) > 1:
        raise ConfigError(
            f"--latency-ms: --timing realtime takes one delay for every peer message, got {args.latency_ms!r}"
        )
    latency = latencies[0] if latencies else 0.0
    if latency < 0:
        raise ConfigError(f"--latency-ms: a delay >= 0 ms, got {latency:g}")
    if args.seeds < 1:
        raise ConfigError(f"--seeds: at least 1, got {args.seeds}")
    runs_dir = Path(args.runs_dir)
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        return run_study(
            args,
            studies.faults_realtime,
            modes=modes,
            losses=floats(args.loss, "--loss"),
            pipelines=pipelines,
            latency_ms=latency,
            launch=lambda config: _launch(config, runs_dir),
            lockstep=lambda config: run_inprocess(config, runs_dir),
            run_prefix=f"faults-rt-{time.strftime('%Y%m%d-%H%M%S')}",
            seeds=args.seeds,
            prior=args.prior,
            load=lambda: os.getloadavg()[0],
        )
    finally:
        signal.signal(signal.SIGTERM, previous)


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt  # SIGTERM: unwind through the launcher's ``finally`` (it ends its processes)


def _launch(config, runs_dir: Path) -> dict:
    """One real-time cell as a swarm run (``experiments.swarm.launch``); a run that did not
    finish is reported on stderr and counted with the episodes its world completed."""
    from ..swarm import SwarmError, launch

    t0 = time.monotonic()
    try:
        summary = launch(config, runs_dir)
    except SwarmError as exc:
        print(f"dpdp faults: run {config.run_id}: {exc}", file=sys.stderr)
        summary = exc.summary or {"out": str((runs_dir / config.run_id).resolve()), "total_wall_s": None}
    mean = summary.get("mean_success")
    print(
        f"dpdp faults: run {config.run_id} ({config.team.decision.pipeline}, {config.team.labels}, loss "
        f"{config.channel.loss:g}): {summary.get('episodes_completed', 0)} of {config.episodes} episodes, mean "
        f"success {'n/a' if mean is None else f'{mean:.2f} %'}, {time.monotonic() - t0:.1f} s wall",
        file=sys.stderr,
        flush=True,
    )
    return summary
