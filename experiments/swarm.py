"""``dpdp swarm``: run episodes as a swarm of OS processes over Zenoh on this machine.

One world process (``python -m worldsim.node``, peer mode, listening on a free
``tcp/127.0.0.1:<port>``, multicast off) and N defender processes (``python -m agents.node``,
peer mode, listening on ``tcp/127.0.0.1:0`` and connecting to the world; gossip meshes
them), each started with ``subprocess.Popen([sys.executable, ...], start_new_session=True)``.
``--round-s S`` (simulated seconds per CBBA round, default 0) is passed to the world's
``EpisodeConfig.round_s``: the plans of a decision that took R rounds take effect R * S
simulated seconds later, as in a ``dpdp faults`` latency cell, so such a cell can be replayed
on the real swarm. With ``--connect ENDPOINT`` every process connects to that endpoint instead (e.g. the
local router of a multi-host run) and ``--zenoh-config FILE`` is loaded by every process.

Outputs under ``<out>/<run_id>/`` (default ``runs/<run_id>/``): ``episode_NNNN.json`` and
``results.json`` (the world's records), ``status.jsonl`` (the world's progress events),
``defender_<i>.json`` (each defender's counters), ``logs/*.log`` and ``summary.json``.

Crash faults ``--kill D@T``: the world emits a ``kill_request`` event in its status file
when episode 0 reaches the first tick boundary at or after T simulated seconds; the
launcher (polling the file every 10 ms) SIGKILLs defender D's process by pid. In lock-step
mode the world waits for D's token to disappear before it steps, so the run equals
``experiments.inprocess.run_episode(..., kills=((D, T),))``; in real-time mode it does not
wait. The kill time and the world's detection time (both ``time.monotonic()``, one clock
for every process of the machine) give the detection delay in the summary.

Every process this launcher starts is ended by pid (SIGTERM, then SIGKILL after a grace
period), also on Ctrl-C, errors and timeouts.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from worldsim.node import add_episode_arguments
from protocol.errors import ConfigError

from .train_cmd import default_model_path

__all__ = ["add_arguments", "run", "launch", "free_port", "Proc", "stop_processes", "SwarmError"]

REPO = Path(__file__).resolve().parent.parent


class SwarmError(RuntimeError):
    """The swarm did not finish (a process failed, or the overall timeout expired)."""


def free_port() -> int:
    """A currently free TCP port on 127.0.0.1 (bind to port 0, read it, close)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Proc:
    """One started process: its name, Popen handle and log file."""

    name: str
    popen: subprocess.Popen
    log_path: Path
    killed_at: float | None = None

    @property
    def pid(self) -> int:
        return self.popen.pid


def start_process(name: str, argv: list[str], log_dir: Path) -> Proc:
    log_path = log_dir / f"{name}.log"
    with open(log_path, "ab") as log:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        popen = subprocess.Popen([sys.executable, *argv], stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                 cwd=str(REPO), env=env, start_new_session=True)
    return Proc(name, popen, log_path)


def _signal(pid: int, sig: int) -> None:
    try:
        os.kill(pid, sig)
    except ProcessLookupError:
        pass


def stop_processes(procs: list[Proc], grace_s: float = 3.0) -> None:
    """SIGTERM every process still running, wait up to ``grace_s``, then SIGKILL; reap all."""
    for p in procs:
        if p.popen.poll() is None:
            _signal(p.pid, signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    for p in procs:
        while p.popen.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        if p.popen.poll() is None:
            _signal(p.pid, signal.SIGKILL)
            p.popen.wait(5)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_episode_arguments(p)
    p.add_argument("--model", help="MLC-SEFRON model file (default experiments/models/mlc_sefron_<mode>.npz)")
    p.add_argument("--score", choices=["paper", "dmg"], default="paper")
    p.add_argument("--zenoh-config", help="Zenoh JSON5 config file for every process (multicast is forced off)")
    p.add_argument("--connect", action="append", default=[],
                   help="endpoint every process connects to (e.g. a router), instead of the world's port")
    p.add_argument("--port", type=int, default=0, help="the world's port on 127.0.0.1 (default: a free one)")
    p.add_argument("--run-id", help="run id (default swarm-<date>-<time>-<pid>)")
    p.add_argument("--out", default="runs", help="results go to OUT/<run_id>/ (default runs/)")
    p.add_argument("--wall-timeout", type=float, default=0.0,
                   help="abort the whole swarm after this many wall s (0: 120 + 60 per episode)")
    p.add_argument("--quiet", action="store_true", help="print only the summary line")


@dataclass
class _Run:
    args: argparse.Namespace
    run_id: str
    out: Path
    procs: list[Proc] = field(default_factory=list)
    kills: list[dict] = field(default_factory=list)


def _world_argv(r: _Run, endpoint: str, connect: list[str]) -> list[str]:
    a = r.args
    argv = ["-m", "worldsim.node", "--run-id", r.run_id, "--defenders", str(a.defenders), "--episodes", str(a.episodes),
            "--observation", a.observation, "--seed", str(a.seed), "--loss", repr(a.loss),
            "--latency-rounds", str(a.latency_rounds), "--latency-ms", repr(a.latency_ms),
            "--latency-kind", a.latency_kind, "--timing", a.timing, "--time-scale", repr(a.time_scale),
            "--tick-s", repr(a.tick_s), "--alpha", repr(a.alpha), "--max-cbba-rounds", str(a.max_cbba_rounds),
            "--replan-every", str(a.replan_every), "--round-s", repr(a.round_s), "--timeout", repr(a.timeout),
            "--join-timeout", repr(a.join_timeout), "--listen", endpoint,
            "--out", str(r.out), "--status", str(r.out / "status.jsonl")]
    for d, t in a.kill:
        argv += ["--kill", f"{d}@{t!r}"]
    for name, p in a.link_loss:
        argv += ["--link-loss", f"{name}={p!r}"]
    for c in connect:
        argv += ["--connect", c]
    if a.zenoh_config:
        argv += ["--zenoh-config", a.zenoh_config]
    return argv


def _defender_argv(r: _Run, i: int, model: str, connect: list[str]) -> list[str]:
    a = r.args
    argv = ["-m", "agents.node", "--id", str(i), "--model", model, "--run-id", r.run_id,
            "--observation", a.observation, "--score", a.score, "--listen", "tcp/127.0.0.1:0",
            "--join-timeout", repr(a.join_timeout), "--stats", str(r.out / f"defender_{i}.json")]
    for c in connect:
        argv += ["--connect", c]
    if a.zenoh_config:
        argv += ["--zenoh-config", a.zenoh_config]
    return argv


def _read_events(path: Path, offset: int) -> tuple[list[dict], int]:
    if not path.exists():
        return [], offset
    with open(path, "rb") as fh:
        fh.seek(offset)
        data = fh.read()
    end = data.rfind(b"\n") + 1
    events = [json.loads(line) for line in data[:end].splitlines() if line.strip()]
    return events, offset + end


def launch(args: argparse.Namespace) -> dict:
    """Run the swarm described by ``args`` (see ``add_arguments``) and return the summary dict.

    Raises ``SwarmError`` if the world fails or the wall timeout expires; every started
    process is ended by pid before this returns or raises.
    """
    if args.defenders < 1 or args.episodes < 1:
        raise ConfigError("--defenders and --episodes must be >= 1")
    model = str(Path(args.model) if args.model else default_model_path(args.observation))
    if not Path(model).exists():
        raise ConfigError(f"{model}: no model file; run `dpdp train --observation {args.observation}` or pass --model")
    if not 0.0 <= args.round_s < 1e6:
        raise ConfigError(f"--round-s must be >= 0 s, got {args.round_s}")
    for d, _ in args.kill:
        if d >= args.defenders:
            raise ConfigError(f"--kill {d}@...: no defender {d} in a team of {args.defenders}")
    run_id = args.run_id or f"swarm-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}"
    out = (Path(args.out) / run_id).resolve()
    (out / "logs").mkdir(parents=True, exist_ok=True)
    r = _Run(args, run_id, out)
    port = args.port or free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    connect = list(args.connect) or [endpoint]
    wall_timeout = args.wall_timeout or (120.0 + 60.0 * args.episodes)
    status = out / "status.jsonl"
    status.write_text("")
    t0 = time.monotonic()
    pids: dict[int, Proc] = {}
    try:
        world = start_process("world", _world_argv(r, endpoint, list(args.connect)), out / "logs")
        r.procs.append(world)
        for i in range(args.defenders):
            p = start_process(f"defender_{i}", _defender_argv(r, i, model, connect), out / "logs")
            r.procs.append(p)
            pids[i] = p
        offset, joined_at = 0, None
        while world.popen.poll() is None:
            if time.monotonic() - t0 > wall_timeout:
                raise SwarmError(f"wall timeout: the swarm did not finish within {wall_timeout} s")
            events, offset = _read_events(status, offset)
            for ev in events:
                if ev["event"] == "joined" and joined_at is None:
                    joined_at = ev["mono"]
                if ev["event"] == "kill_request":
                    p = pids[ev["defender"]]
                    p.killed_at = time.monotonic()  # just before the signal: the delay is an upper bound
                    _signal(p.pid, signal.SIGKILL)
                    r.kills.append({"defender": ev["defender"], "pid": p.pid, "episode": ev["episode"],
                                    "tick": ev["tick"], "time_s": ev["time_s"], "killed_at_mono": p.killed_at})
            for i, p in pids.items():
                if p.killed_at is None and p.popen.poll() not in (None, 0):
                    raise SwarmError(f"defender {i} exited with code {p.popen.returncode}; see {p.log_path}: "
                                     f"{_tail(p.log_path)}")
            time.sleep(0.01)
        if world.popen.returncode != 0:
            raise SwarmError(f"the world exited with code {world.popen.returncode}; see {world.log_path}: "
                             f"{_tail(world.log_path)}")
        deadline = time.monotonic() + 5.0
        for p in pids.values():
            while p.popen.poll() is None and time.monotonic() < deadline:
                time.sleep(0.02)
    finally:
        stop_processes(r.procs)
    wall = time.monotonic() - t0
    records = json.loads((out / "results.json").read_text())
    stats = {}
    for i in range(args.defenders):
        f = out / f"defender_{i}.json"
        stats[str(i)] = json.loads(f.read_text()) if f.exists() else None
    for k in r.kills:
        lost = records[k["episode"]]["lost_at_mono"].get(str(k["defender"]))
        k["detected_after_s"] = None if lost is None else lost - k["killed_at_mono"]
    successes = [rec["success"] for rec in records]
    summary = {
        "run_id": run_id, "out": str(out), "defenders": args.defenders, "episodes": len(records),
        "timing": args.timing, "observation": args.observation, "seed": args.seed, "round_s": args.round_s,
        "model": model,
        "success": successes, "mean_success": sum(successes) / len(successes) if successes else None,
        "episode_wall_s": [rec["wall_s"] for rec in records], "total_wall_s": wall,
        "join_s": None if joined_at is None else joined_at - t0,
        "record_digests": [rec["record_digest"] for rec in records], "kills": r.kills,
        "defender_exit_codes": {str(i): p.popen.returncode for i, p in pids.items()},
        "defender_stats": stats,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def _tail(path: Path, n: int = 3) -> str:
    try:
        lines = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return " | ".join(lines[-n:])


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt  # SIGTERM to the launcher: unwind through ``finally`` (ends the processes)


def run(args: argparse.Namespace) -> int:
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        s = launch(args)
    except SwarmError as exc:
        print(f"dpdp swarm: error: {exc}", file=sys.stderr)
        return 1
    finally:
        signal.signal(signal.SIGTERM, previous)
    if not args.quiet:
        for e, (succ, w) in enumerate(zip(s["success"], s["episode_wall_s"])):
            print(f"episode {e}: success {succ:.1f} %  ({w:.3f} s wall)")
        for k in s["kills"]:
            d = k["detected_after_s"]
            print(f"killed defender {k['defender']} (pid {k['pid']}) at t = {k['time_s']:.2f} s; "
                  f"world saw it after {'?' if d is None else f'{d * 1000:.1f} ms'}")
    print(f"swarm {s['run_id']}: {s['defenders']} defenders, {s['episodes']} episodes, mean success "
          f"{s['mean_success']:.2f} %, wall {s['total_wall_s']:.2f} s (join {s['join_s'] or 0:.2f} s); "
          f"results in {s['out']}")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="dpdp swarm", description=__doc__.splitlines()[0])
    add_arguments(p)
    try:
        return run(p.parse_args(argv))
    except ConfigError as exc:
        print(f"dpdp swarm: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("dpdp swarm: interrupted (all processes ended)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
