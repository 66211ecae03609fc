"""The swarm launcher: run a ``RunConfig`` as OS processes over Zenoh on this machine.

``launch(config)`` validates what it can before starting anything (the model file and
its observation mode), writes ``run.json`` (the config) under ``<out>/<run_id>/``, then
starts one world process (``dpdp world --config run.json``) and N defender processes
(``dpdp defender --config run.json --id i``), each with ``subprocess.Popen([sys.executable,
...], process_group=0)`` (``start_process``), multicast scouting off, connected in one of
three topologies (``topology``):

- ``mesh`` (peer mode, teams up to ``MESH_MAX_DEFENDERS``): the world listens on a free
  ``tcp/127.0.0.1:<port>``, every defender listens on ``tcp/127.0.0.1:0`` and connects to
  the world; gossip meshes them.
- ``router`` (client mode; larger teams, or ``mode="client"``): the launcher first starts
  a router (``dpdp router``) on that port and everyone connects to it as a client.
- ``given``: with ``connect`` every process connects to those endpoints instead (e.g. the
  local router of a multi-host run).

Outputs under ``<out>/<run_id>/``: ``run.json``, ``episode_NNNN.json`` and ``results.json``
(the world's records), ``status.jsonl`` (the world's progress events), ``defender_<i>.json``
(each defender's counters), ``logs/*.log`` and ``summary.json``.

Crash faults (``config.kills``): the world emits a ``kill_request`` event in its status
file when the core asks for the kill; the launcher (polling the file every 10 ms)
SIGKILLs that defender's process by pid. In lock-step mode the world waits for its token
to disappear before it steps, so the run equals ``experiments.inprocess.run_episode``
with the same config; in real-time mode it does not wait. The kill time and the world's
detection time (both ``time.monotonic()``, one clock for every process of the machine)
give the detection delay in the summary.

One member never stops the run: a defender process that exits with an error once the
episodes have started is reported (``defender_failures`` in the summary) and the world
plays on without it, as after a crash; before that it ends the launch. When the world
fails, the launcher still writes the summary of the records it wrote (``aborted``: the
world's last words) and says how many of the episodes completed.

Every process this launcher starts is ended by pid (SIGTERM, then SIGKILL after a grace
period), also on Ctrl-C, errors and timeouts.
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

from . import plugins
from .artifacts import load_model_for, resolve_model_path
from .credentials import make_credentials
from .episode_record import team_report
from .processes import check_zenoh_config
from .run_config import RunConfig

if TYPE_CHECKING:
    from .recording import RecordTarget

__all__ = ["launch", "free_port", "Proc", "start_process", "stop_processes", "SwarmError", "REPO"]

REPO = Path(__file__).resolve().parent.parent


class SwarmError(RuntimeError):
    """The swarm did not finish (a process failed, or the overall timeout expired).
    ``summary``: the run's summary when the world wrote records (how far it came), else None."""

    def __init__(self, message: str, summary: dict | None = None) -> None:
        super().__init__(message)
        self.summary = summary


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


#: Niceness of the defender processes relative to the launcher (the world and the router
#: keep its priority): 0, because a lower priority for the defenders measured slower
#: (docs/benchmarks.md, "Measurements behind design constants").
DEFENDER_NICE = 0

#: Defenders run under ``SCHED_BATCH`` (the world and the router keep the launcher's policy),
#: so a woken defender waits for the process on its CPU instead of preempting it and
#: evicting its caches (faster for teams of 10 and 40: docs/benchmarks.md).
DEFENDER_BATCH = True


def cpu_cycle() -> itertools.cycle | None:
    """The CPUs the launcher pins its processes to, one each, round-robin in start order
    (router, world, defender 0, 1, ...): every CPU it may run on, or None (no pinning) when
    that is a single one or the platform cannot say. Pinned, a process keeps its caches and
    the scheduler stops moving busy processes between the cores at every message (faster for
    teams of 10 and 20: docs/benchmarks.md)."""
    try:
        cpus = sorted(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return None
    return itertools.cycle(cpus) if len(cpus) > 1 else None


def _threads(pid: int) -> list[int]:
    """The thread ids of process ``pid`` (just ``pid`` where /proc cannot say)."""
    try:
        return [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        return [pid]


def pin(pid: int, cpu: int) -> None:
    """Pin every thread of process ``pid`` to ``cpu`` (threads it starts later inherit it)."""
    for tid in _threads(pid):
        try:
            os.sched_setaffinity(tid, {cpu})
        except OSError:  # gone meanwhile: the launcher reports its exit
            pass


#: Linux's batch scheduling policy, None where the platform has none (then ``batch`` does nothing).
SCHED_BATCH = getattr(os, "SCHED_BATCH", None)


def batch(pid: int) -> None:
    """Put every thread of process ``pid`` under Linux's ``SCHED_BATCH`` policy (threads it
    starts later inherit it; no privilege needed). A batch thread gets the same share of
    the CPU as a normal one but never preempts the thread running when it wakes up: see
    ``DEFENDER_BATCH``."""
    if SCHED_BATCH is None:
        return
    for tid in _threads(pid):
        try:
            os.sched_setscheduler(tid, SCHED_BATCH, os.sched_param(0))
        except OSError:  # gone meanwhile: the launcher reports its exit
            pass


def start_process(
    name: str,
    argv: list[str],
    log_dir: Path,
    nice: int = 0,
    cpu: int | None = None,
    batch_policy: bool = False,
    env: dict[str, str] | None = None,
) -> Proc:
    """Start ``python <argv>`` in its own process group, output to ``log_dir/<name>.log``,
    ``nice`` steps below the launcher's priority, pinned to ``cpu`` (if given) and under
    ``SCHED_BATCH`` if ``batch_policy`` (all set before the child starts any thread: the
    interpreter is still importing when ``Popen`` returns, and threads inherit them), with
    ``env`` added to the launcher's environment.

    Its own process group: a terminal's Ctrl-C reaches the launcher only, which ends the
    rest by pid. The launcher's session, not a new one: Linux with autogroup scheduling
    (``/proc/sys/kernel/sched_autogroup_enabled``, on here) makes every session one
    scheduling group that shares the CPU equally with the others, and niceness then
    counts only inside it, so with a session each the defenders' niceness did nothing
    and a run of 5 was slower (docs/benchmarks.md)."""
    log_path = log_dir / f"{name}.log"
    with open(log_path, "ab") as log:
        popen = subprocess.Popen(
            [sys.executable, *argv],
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            cwd=str(REPO),
            env=dict(os.environ, **(env or {}), PYTHONUNBUFFERED="1"),
            process_group=0,
        )
    if nice:
        try:
            os.setpriority(os.PRIO_PROCESS, popen.pid, os.getpriority(os.PRIO_PROCESS, 0) + nice)
        except OSError:  # already gone: the launcher reports its exit
            pass
    if cpu is not None:
        pin(popen.pid, cpu)
    if batch_policy:
        batch(popen.pid)
    return Proc(name, popen, log_path)


def dpdp_argv(command: str, *args: str) -> list[str]:
    """``python -m experiments.cli <command> ...`` (the ``dpdp`` console script, without PATH)."""
    return ["-m", "dpdp.experiments.cli", command, *args]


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


def _endpoint_flags(flag: str, endpoints) -> list[str]:
    return [x for e in endpoints for x in (flag, e)]


#: Defenders the launcher lets start at once (started, not yet welcomed by the world): the
#: join stays about linear in the team size instead of an import storm that starves the
#: world's liveliness lease (a team of 100 on 2 cores lost its world that way).
START_WINDOW = 4 * (os.cpu_count() or 2)

#: The largest team the launcher runs as a full peer mesh: Zenoh peers do not relay, so a
#: mesh needs all N(N-1)/2 links (a team of 100 stalls), and a router measured faster from
#: 8 defenders up (docs/benchmarks.md); up to 7 no process but the world is a single point
#: of failure.
MESH_MAX_DEFENDERS = 7


def topology(n_defenders: int, mode: str, connect: tuple[str, ...] = ()) -> str:
    """How the launcher connects the run's processes: ``"given"`` (every process connects
    to ``connect``, e.g. the local router of a multi-host run), ``"router"`` (client mode
    through a router the launcher starts: asked for with ``mode="client"``, or a peer team
    of more than ``MESH_MAX_DEFENDERS``) or ``"mesh"`` (peer mode; the world listens, the
    defenders connect to it and gossip meshes them)."""
    if connect:
        return "given"
    if mode == "client" or n_defenders > MESH_MAX_DEFENDERS:
        return "router"
    return "mesh"


def _wait_listening(port: int, proc: Proc, timeout_s: float = 30.0) -> None:
    """Return once something accepts TCP connections on 127.0.0.1:``port``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.popen.poll() is not None:
            raise SwarmError(
                f"the router exited with code {proc.popen.returncode}; see {proc.log_path}: {_tail(proc.log_path)}"
            )
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise SwarmError(f"the router did not listen on 127.0.0.1:{port} within {timeout_s} s; see {proc.log_path}")


def _read_events(path: Path, offset: int) -> tuple[list[dict], int]:
    if not path.exists():
        return [], offset
    with open(path, "rb") as fh:
        fh.seek(offset)
        data = fh.read()
    end = data.rfind(b"\n") + 1
    events = [json.loads(line) for line in data[:end].splitlines() if line.strip()]
    return events, offset + end


def _tail(path: Path, n: int = 3) -> str:
    try:
        lines = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return " | ".join(lines[-n:])


#: Wall s more the launcher waits for a recording defender to exit: it imports rerun and
#: writes its file once the run is over (experiments.recording.Recorder).
RECORD_CLOSE_S = 60.0


def _record_flags(record: RecordTarget | None, part: Path) -> list[str]:
    """A process's ``--record`` / ``--record-live`` flags: its own file ``part``, the viewer's URL."""
    if record is None:
        return []
    return (["--record", str(part)] if record.path else []) + (
        ["--record-live", record.live_url] if record.live_url is not None else []
    )


def launch(
    config: RunConfig,
    out: str | Path = "runs",
    port: int = 0,
    connect: tuple[str, ...] = (),
    record: RecordTarget | None = None,
) -> dict:
    """Run ``config`` as a swarm (module doc) and return the summary dict.

    ``record``: every process records (the world its truth, each defender its belief) to a
    file of its own under ``<out>/<run_id>/recording/`` (and/or streams to a viewer); the
    files of each episode are merged into ``record.path`` (``recording.episode_part`` per
    episode after the first).

    Raises ``ConfigError`` before starting anything when the model is missing or of the
    other observation mode; ``SwarmError`` if the world fails or the wall timeout expires
    (its ``summary``: how far the run came, when the world wrote any record).
    Every started process is ended by pid before this returns or raises.
    """
    team = config.team
    model = resolve_model_path(team.observation, team.model).resolve() if team.label_source == "network" else None
    env = None
    if team.labeller:  # the plug-in replaces the model: check it (one line, before any process)
        config = plugins.pin(config)
        if not plugins.parse(team.labeller).is_file:  # the processes start in the repository
            env = {"PYTHONPATH": os.pathsep.join(p for p in (os.getcwd(), os.environ.get("PYTHONPATH")) if p)}
    elif team.label_source == "network":
        load_model_for(team.observation, model, team.decision.needs_calibration)
    zenoh_file = config.zenoh.config_file
    if zenoh_file:
        check_zenoh_config(config.zenoh)
        zenoh_file = str(Path(zenoh_file).resolve())
    topo = topology(config.world.n_defenders, config.zenoh.mode, connect)
    # the processes start in the repository: every path they read is absolute
    config = replace(
        config,
        team=replace(
            config.team, model=str(model) if team.label_source == "network" else team.model, labels=team.label_source
        ),
        zenoh=replace(config.zenoh, config_file=zenoh_file, mode="client" if topo == "router" else config.zenoh.mode),
    )
    out = (Path(out) / config.run_id).resolve()
    (out / "logs").mkdir(parents=True, exist_ok=True)
    parts = out / "recording"
    if record is not None and record.path:
        parts.mkdir(exist_ok=True)
    run_file = out / "run.json"
    config.write(run_file)
    creds: list[str] = []
    if config.authenticate:  # fresh keys per run; each process reads the roster and its own key
        make_credentials(out / "credentials", config.run_id, config.world.n_defenders)
        creds = ["--credentials", str(out / "credentials")]
    port = port or free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    peers = list(connect) or [endpoint]
    world_listen = [endpoint] if topo == "mesh" else []
    world_connect = {"given": list(connect), "router": [endpoint], "mesh": []}[topo]
    wall_timeout = config.wall_timeout_s
    status = out / "status.jsonl"
    status.write_text("")
    procs: list[Proc] = []
    pids: dict[int, Proc] = {}
    kills: list[dict] = []
    t0 = time.monotonic()
    joined_at = None
    router = None
    cpus = cpu_cycle()
    placed: dict[str, int] = {}  # process name -> the CPU it is pinned to
    failures: dict[int, int] = {}  # defender -> its exit code, once the episodes started
    failure: str | None = None  # why the run did not finish

    def start(name: str, argv: list[str], **kw) -> Proc:
        cpu = None if cpus is None else next(cpus)
        if cpu is not None:
            placed[name] = cpu
        return start_process(name, argv, out / "logs", cpu=cpu, env=env, **kw)

    try:
        if topo == "router":
            zconf = ["--zenoh-config", config.zenoh.config_file] if config.zenoh.config_file else []
            router = start(
                "router", dpdp_argv("router", "--listen", endpoint, "--lease-ms", str(config.lease_ms), *zconf)
            )
            procs.append(router)
            _wait_listening(port, router)
        world = start(
            "world",
            dpdp_argv(
                "world",
                "--config",
                str(run_file),
                "--out",
                str(out),
                "--status",
                str(status),
                *creds,
                *_endpoint_flags("--listen", world_listen),
                *_endpoint_flags("--connect", world_connect),
                *_record_flags(record, parts / "world.rrd"),
            ),
        )
        procs.append(world)
        offset, welcomed = 0, set()
        for i in range(config.world.n_defenders):
            # at most START_WINDOW defenders starting at once (started, not yet welcomed): a
            # hundred Python processes importing at once starve the world past its lease
            while i - len(welcomed) >= START_WINDOW:
                if (
                    world.popen.poll() is not None
                    or time.monotonic() - t0 > wall_timeout
                    or any(p.popen.poll() not in (None, 0) for p in pids.values())
                ):
                    break  # the main loop below reports it
                events, offset = _read_events(status, offset)
                welcomed.update(ev["defender"] for ev in events if ev["event"] == "welcomed")
                time.sleep(0.01)
            listen = ["tcp/127.0.0.1:0"] if config.zenoh.mode == "peer" else []
            p = start(
                f"defender_{i}",
                dpdp_argv(
                    "defender",
                    "--config",
                    str(run_file),
                    "--id",
                    str(i),
                    "--stats",
                    str(out / f"defender_{i}.json"),
                    *creds,
                    *_endpoint_flags("--listen", listen),
                    *_endpoint_flags("--connect", peers),
                    *_record_flags(record, parts / f"defender_{i}.rrd"),
                ),
                nice=DEFENDER_NICE,
                batch_policy=DEFENDER_BATCH,
            )
            procs.append(p)
            pids[i] = p
        while world.popen.poll() is None:
            if time.monotonic() - t0 > wall_timeout:
                raise SwarmError(f"wall timeout: the swarm did not finish within {wall_timeout} s")
            if router is not None and router.popen.poll() is not None:
                raise SwarmError(
                    f"the router exited with code {router.popen.returncode} before the world ended; see "
                    f"{router.log_path}: {_tail(router.log_path)}"
                )
            events, offset = _read_events(status, offset)
            for ev in events:
                if ev["event"] == "joined" and joined_at is None:
                    joined_at = ev["mono"]
                if ev["event"] == "kill_request":
                    p = pids[ev["defender"]]
                    p.killed_at = time.monotonic()  # just before the signal: the delay is an upper bound
                    _signal(p.pid, signal.SIGKILL)
                    kills.append(
                        {
                            "defender": ev["defender"],
                            "pid": p.pid,
                            "episode": ev["episode"],
                            "tick": ev["tick"],
                            "time_s": ev["time_s"],
                            "killed_at_mono": p.killed_at,
                        }
                    )
            for i, p in pids.items():
                if p.killed_at is None and i not in failures and p.popen.poll() not in (None, 0):
                    if joined_at is None:
                        raise SwarmError(
                            f"defender {i} exited with code {p.popen.returncode}; see {p.log_path}: {_tail(p.log_path)}"
                        )
                    failures[i] = p.popen.returncode  # the world loses it and plays on
                    print(
                        f"dpdp swarm: defender {i} exited with code {p.popen.returncode}; the run goes on without "
                        f"it; see {p.log_path}",
                        file=sys.stderr,
                    )
            time.sleep(0.01)
        if world.popen.returncode != 0:
            failure = (
                f"the world exited with code {world.popen.returncode}; see {world.log_path}: {_tail(world.log_path)}"
            )
        # the defenders leave once the world has ended the run; a big team on 2 cores
        # needs a while to close its sessions and interpreters (0.1 s of CPU each, say)
        deadline = time.monotonic() + 5.0 + 0.1 * config.world.n_defenders + (RECORD_CLOSE_S if record else 0.0)
        for p in pids.values():
            while p.popen.poll() is None and time.monotonic() < deadline:
                time.sleep(0.02)
    finally:
        stop_processes(procs)
    wall = time.monotonic() - t0
    try:
        records = json.loads((out / "results.json").read_text())
    except (OSError, ValueError):
        if failure is not None:
            raise SwarmError(f"{failure}; 0 of {config.episodes} episodes completed") from None
        raise
    stats = {}
    for i in range(config.world.n_defenders):
        f = out / f"defender_{i}.json"
        stats[str(i)] = json.loads(f.read_text()) if f.exists() else None
    for k in kills:
        lost = records[k["episode"]]["lost_at_mono"].get(str(k["defender"]))
        k["detected_after_s"] = None if lost is None else lost - k["killed_at_mono"]
    successes = [rec["success"] for rec in records]
    recordings = []
    if record is not None and record.path:
        from .recording import merge_episode_parts

        recordings = merge_episode_parts(parts, config.run_id, len(records), record.path)
    summary = {
        "run_id": config.run_id,
        "out": str(out),
        "defenders": config.world.n_defenders,
        "episodes": len(records),
        "recordings": recordings,
        "topology": topo,
        "router_pid": router.pid if router else None,
        "cpus": placed,
        "defender_policy": "batch" if DEFENDER_BATCH and SCHED_BATCH is not None else "normal",
        "timing": config.timing,
        "observation": config.team.observation,
        "seed": config.seed,
        "round_s": config.round_s,
        "model": config.team.labeller or str(model),
        "config_digest": config.digest(),
        "success": successes,
        "mean_success": sum(successes) / len(successes) if successes else None,
        "episode_wall_s": [rec["wall_s"] for rec in records],
        "total_wall_s": wall,
        "join_s": None if joined_at is None else joined_at - t0,
        "record_digests": [rec["record_digest"] for rec in records],
        "kills": kills,
        "episodes_planned": config.episodes,
        "episodes_completed": sum(1 for rec in records if rec.get("ended") and not rec.get("aborted")),
        "aborted": next((rec["aborted"] for rec in records if rec.get("aborted")), None) or failure,
        "defender_failures": {str(i): c for i, c in sorted(failures.items())},
        "defender_exit_codes": {str(i): p.popen.returncode for i, p in pids.items()},
        "defender_stats": stats,
        "team": team_report(records, config.world.n_defenders),
        "team_events": [ev for rec in records for ev in rec.get("team_events", [])],
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    if failure is not None or summary["episodes_completed"] < config.episodes:
        raise SwarmError(
            f"{failure or summary['aborted'] or 'the run ended early'}; "
            f"{summary['episodes_completed']} of {config.episodes} episodes completed",
            summary,
        )
    return summary
