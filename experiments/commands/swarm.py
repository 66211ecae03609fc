"""``dpdp swarm``: run episodes as a swarm of processes over Zenoh (world + N defenders);
``--in-process`` runs the same lock-step episodes in this process and writes the same run
directory."""

from __future__ import annotations

import argparse
import signal
import sys

from ..episode_record import team_line
from ..inprocess import run_inprocess
from ..swarm import SwarmError, launch
from ._flags import add_record_flags, add_run_flags, record_of, run_config_from_args

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_run_flags(p)
    p.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint every process connects to (e.g. a router), instead of the world's port",
    )
    p.add_argument("--port", type=int, default=0, help="the world's port on 127.0.0.1 (default: a free one)")
    p.add_argument("--out", default="runs", help="results go to OUT/<run_id>/ (default runs/)")
    p.add_argument("--quiet", action="store_true", help="print only the summary line")
    p.add_argument(
        "--in-process",
        action="store_true",
        help="run the same lock-step episodes in this process (no Zenoh, no processes); writes the same run directory",
    )
    add_record_flags(p, "the run (the world's truth and every defender's belief)")


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt  # SIGTERM to the launcher: unwind through ``finally`` (ends the processes)


def run(args: argparse.Namespace) -> int:
    config = run_config_from_args(args)
    record = record_of(args)
    if args.in_process:
        s = run_inprocess(config, args.out, record)
        if not args.quiet:
            for e, (succ, w) in enumerate(zip(s["success"], s["episode_wall_s"])):
                print(f"episode {e}: success {succ:.1f} %  ({w:.3f} s wall)")
        print(
            f"in-process {s['run_id']}: {s['defenders']} defenders, {s['episodes']} episodes, mean success "
            f"{s['mean_success']:.2f} %, wall {s['total_wall_s']:.2f} s; results in {s['out']}"
            + _team(s)
            + _recordings(s)
        )
        return 0
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        s = launch(config, args.out, args.port, tuple(args.connect), record)
    except SwarmError as exc:
        print(f"dpdp swarm: error: {exc}", file=sys.stderr)
        if exc.summary is not None:
            print(_last_line(exc.summary))
        return 1
    finally:
        signal.signal(signal.SIGTERM, previous)
    if not args.quiet:
        for e, (succ, w) in enumerate(zip(s["success"], s["episode_wall_s"])):
            print(f"episode {e}: success {succ:.1f} %  ({w:.3f} s wall)")
        for k in s["kills"]:
            d = k["detected_after_s"]
            print(
                f"killed defender {k['defender']} (pid {k['pid']}) at t = {k['time_s']:.2f} s; "
                f"world saw it after {'?' if d is None else f'{d * 1000:.1f} ms'}"
            )
    print(_last_line(s) + _recordings(s))
    return 0


def _last_line(s: dict) -> str:
    """The run in one line, first how many episodes completed (the exit status is 0 only
    when all did)."""
    via = " (client mode through the launcher's router)" if s["topology"] == "router" else ""
    mean = "n/a" if s["mean_success"] is None else f"{s['mean_success']:.2f} %"
    return (
        f"swarm {s['run_id']}: {s['episodes_completed']} of {s['episodes_planned']} episodes completed, "
        f"{s['defenders']} defenders{via}, mean success {mean}, wall {s['total_wall_s']:.2f} s "
        f"(join {s['join_s'] or 0:.2f} s); results in {s['out']}" + _team(s)
    )


def _team(summary: dict) -> str:
    line = team_line(summary["team"])
    return f"; {line}" if line else ""


def _recordings(summary: dict) -> str:
    files = summary.get("recordings") or []
    return f"; recording {', '.join(files)} (open it with rerun FILE)" if files else ""
