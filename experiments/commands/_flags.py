"""Flag groups shared by several commands, and their translation into configs.

``add_run_flags`` / ``run_config_from_args``: the options of one run (``dpdp swarm``,
``dpdp world``, ``dpdp defender``). Every flag defaults to None and overrides one key of
the ``RunConfig`` document; with ``--config FILE`` the file is the base. The result is
validated once (``RunConfig.from_doc``): a bad value is one ``ConfigError`` line naming
the field, before any process starts.

``add_endpoint_flags`` / ``zenoh_of``: one process's own Zenoh endpoints.
``add_study_flags``: what every paper study takes (scenarios, seed, models, ``--segments``,
and the executor group: ``--workers`` / ``--dask ADDRESS`` / ``--progress``).
"""

from __future__ import annotations

import argparse
import math
import os
import time

from dpdp.protocol.channel import link_name
from dpdp.protocol.errors import ConfigError
from dpdp.worldsim.params import WorldParams

from ..run_config import RunConfig

__all__ = [
    "add_labeller_flag",
    "add_run_flags",
    "run_config_from_args",
    "add_endpoint_flags",
    "with_endpoints",
    "add_study_flags",
    "add_executor_flags",
    "executor_of",
    "add_world_flags",
    "world_of",
    "run_study",
    "floats",
    "ints",
    "add_record_flags",
    "record_of",
]


def _kill_spec(text: str) -> tuple[int, float]:
    try:
        d, t = text.split("@")
        i, ts = int(d), float(t)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected DEFENDER@SECONDS, got {text!r}") from None
    if i < 0 or not (math.isfinite(ts) and ts >= 0):
        raise argparse.ArgumentTypeError(f"bad kill {text!r}")
    return i, ts


def _link_loss(text: str) -> tuple[str, float]:
    """``S->R=P``: loss probability P on the directed link from defender S to defender R."""
    try:
        link, p = text.split("=")
        s, r = link.split("->")
        return link_name(int(s), int(r)), float(p)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"bad link loss {text!r}; expected SENDER->RECEIVER=P, e.g. 0->3=0.5"
        ) from None


def add_labeller_flag(p: argparse.ArgumentParser, default=None) -> None:
    """``--labeller SPEC``: a user's labeller in place of the MLC-SEFRON (``experiments.plugins``)."""
    p.add_argument(
        "--labeller",
        metavar="MODULE:FACTORY",
        default=default,
        help="a plug-in labeller in place of the MLC-SEFRON: module:factory or path/to/file.py:factory, "
        "a callable of the observation mode returning an object with predict and predict_proba "
        "((n, 2m) spike times -> (n, m) values in [0, 1])",
    )


def add_run_flags(p: argparse.ArgumentParser) -> None:
    """The options of a run (``RunConfig``); each overrides the same key of ``--config``."""
    p.add_argument(
        "--config",
        help="run config file (run.json from a launcher, or .toml with the same keys); "
        "the flags below override its keys",
    )
    p.add_argument("--run-id", help="run id ([A-Za-z0-9_.-]{1,64}; default swarm-<date>-<time>-<pid>)")
    p.add_argument("--defenders", type=int, help="team size N (default 5; at most --segments)")
    p.add_argument(
        "--segments",
        type=int,
        help="segments of the circle (default 36; a team larger than 36 needs more; full observation needs 36)",
    )
    p.add_argument("--episodes", type=int, help="episodes E (default 1)")
    p.add_argument("--observation", choices=["partial", "full"], help="default partial")
    p.add_argument("--model", help="MLC-SEFRON model file (default experiments/models/mlc_sefron_<mode>.npz)")
    add_labeller_flag(p)
    p.add_argument(
        "--pipeline",
        choices=["priority", "paper", "hybrid"],
        help="decision pipeline (default hybrid: a local plan (the labels' own, or its chain in the expert "
        "on the views its neighbours shared) as a prior when neighbours are heard, flown as it is when none "
        "is; priority: the network's confidence as a bonus on a capture-aware score; paper: labels gate the "
        "tasks, the paper's cost)",
    )
    p.add_argument(
        "--labels",
        choices=["network", "local-expert"],
        help="where each defender's zone labels come from (network: its MLC-SEFRON; local-expert: the "
        "expert solved on its own view, no model file; default: local-expert for the hybrid pipeline, "
        "network for the others and with --labeller)",
    )
    p.add_argument("--prior", type=float, help="hybrid pipeline: rad of score for a task of the local plan")
    p.add_argument(
        "--confidence",
        choices=["soft", "hard"],
        help="priority pipeline: calibrated probabilities (default) or 0/1 labels",
    )
    p.add_argument("--bonus", type=float, help="priority pipeline: rad of score per unit of confidence")
    p.add_argument("--urgency", type=float, help="priority pipeline: rad of score per second of arrival time")
    p.add_argument("--seed", type=int, help="run seed: scenarios and channel fates (default 0)")
    p.add_argument("--loss", type=float, help="drop probability of a peer message")
    p.add_argument(
        "--link-loss",
        action="append",
        type=_link_loss,
        metavar="S->R=P",
        help="drop probability on one directed defender link (repeatable; overrides --loss there)",
    )
    p.add_argument("--partition", help="defender ids cut off from the others, comma-separated (e.g. 0,1)")
    p.add_argument(
        "--partition-ticks",
        metavar="FROM,TO",
        help="the partition's ticks: from (inclusive), to (exclusive; omitted: the end), e.g. 25,50",
    )
    p.add_argument("--latency-rounds", type=int, help="lock-step delay of bids, CBBA rounds")
    p.add_argument("--latency-ms", type=float, help="real-time delay of peer messages, ms")
    p.add_argument(
        "--latency-kind",
        choices=["fixed", "uniform"],
        help="fixed: exactly K rounds / MS ms; uniform: 0..K rounds / 0..MS ms (default fixed)",
    )
    p.add_argument("--timing", choices=["lockstep", "realtime"], help="default lockstep")
    p.add_argument("--time-scale", type=float, help="real time: simulated s per wall s (default 1)")
    p.add_argument("--tick-s", type=float, help="simulated seconds per tick (default 0.1)")
    p.add_argument("--alpha", type=float, help="neighbour-effect weight in [0, 1]")
    p.add_argument("--max-cbba-rounds", type=int, help="default 100")
    p.add_argument("--replan-s", type=float, help="re-decide every S simulated seconds (0: never)")
    p.add_argument(
        "--replan-on-sight",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="also re-decide when a defender first sees an intruder",
    )
    p.add_argument(
        "--round-s",
        type=float,
        help="simulated s per CBBA round: plans take effect R * S s after a decision (lock-step latency)",
    )
    p.add_argument(
        "--kill",
        action="append",
        type=_kill_spec,
        metavar="DEFENDER@SECONDS",
        help="crash fault: SIGKILL that defender at that simulated time of episode 0",
    )
    p.add_argument("--timeout", type=float, help="abort after this many wall s without progress (default 30)")
    p.add_argument(
        "--join-timeout",
        type=float,
        help="wall s to wait for every defender (default 60, or 1.5 per defender for teams over 40)",
    )
    p.add_argument(
        "--rejoin-grace",
        type=float,
        help="wall s a defender waits for a world whose token went "
        "before it exits (default 30); a world back in time readmits it",
    )
    p.add_argument(
        "--round-deadline",
        type=float,
        help="lock-step: wall s without a valid message in an auction "
        "after which the world declares lost those it waits on "
        "(default 10, at most half the --timeout)",
    )
    p.add_argument(
        "--rehello-after",
        type=float,
        help="lock-step: wall s a defender's decision may stand still before it says Hello again (default 10)",
    )
    p.add_argument(
        "--wall-timeout",
        type=float,
        help="abort the whole swarm after this many wall s "
        "(default 120 + the join timeout + per episode 60, "
        "or 4 per defender for teams over 15)",
    )
    p.add_argument(
        "--mode",
        choices=["peer", "client"],
        help="Zenoh session mode (default peer; dpdp swarm runs teams over 7 (experiments.swarm."
        "MESH_MAX_DEFENDERS), or client mode, through a router it starts)",
    )
    p.add_argument(
        "--lease-ms", type=int, help="transport/link/tx/lease, ms (default 1000, or 100 per defender for teams over 10)"
    )
    p.add_argument("--zenoh-config", help="Zenoh JSON5 config file, loaded first (multicast is forced off)")
    p.add_argument(
        "--authenticate",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="seal every message with the process's pairwise keys (MACs) and refuse messages not sealed by "
        "the run's members (default on)",
    )


def _set(doc: dict, path: str, value) -> None:
    *parents, last = path.split(".")
    for key in parents:
        doc = doc.setdefault(key, {})
    doc[last] = value


def run_config_from_args(args: argparse.Namespace, name_the_run: bool = False) -> RunConfig:
    """The validated ``RunConfig`` of ``--config`` (if any) with every given flag applied.

    Without a run id a launcher makes one up; processes started by hand must be told
    (``name_the_run``), or they would never find each other."""
    doc = RunConfig.load(args.config).to_dict() if args.config else {}
    simple = {
        "run_id": "run_id",
        "defenders": "world.n_defenders",
        "segments": "world.n_segments",
        "episodes": "episodes",
        "observation": "team.observation",
        "model": "team.model",
        "labeller": "team.labeller",
        "pipeline": "team.decision.pipeline",
        "labels": "team.labels",
        "prior": "team.decision.prior",
        "confidence": "team.decision.confidence",
        "bonus": "team.decision.bonus",
        "urgency": "team.decision.urgency",
        "seed": "seed",
        "loss": "channel.loss",
        "timing": "timing",
        "time_scale": "clock.time_scale",
        "tick_s": "tick_s",
        "alpha": "team.decision.alpha",
        "max_cbba_rounds": "max_cbba_rounds",
        "replan_s": "replan_s",
        "replan_on_sight": "replan_on_sight",
        "round_s": "round_s",
        "timeout": "clock.progress_timeout_s",
        "join_timeout": "clock.join_timeout_s",
        "rejoin_grace": "clock.rejoin_grace_s",
        "round_deadline": "clock.round_deadline_s",
        "rehello_after": "clock.rehello_after_s",
        "wall_timeout": "clock.wall_timeout_s",
        "mode": "zenoh.mode",
        "lease_ms": "zenoh.lease_ms",
        "zenoh_config": "zenoh.config_file",
        "authenticate": "authenticate",
    }
    for flag, path in simple.items():
        value = getattr(args, flag, None)
        if value is not None:
            _set(doc, path, value)
    if args.kill:
        _set(doc, "kills", [list(k) for k in args.kill])
    rounds, ms, kind = args.latency_rounds, args.latency_ms, args.latency_kind
    if rounds is not None or ms is not None or kind is not None:
        # only the given keys change; the kind follows: fixed unless told (or configured) uniform,
        # "none" when no latency is left
        channel = doc.setdefault("channel", {})
        kind = kind or (channel.get("latency_kind") if channel.get("latency_kind", "none") != "none" else "fixed")
        if rounds is not None:
            channel["latency_rounds"] = rounds
        if ms is not None:
            channel["latency_ms"], channel["latency_ms_max"] = (ms if kind == "fixed" else 0.0), ms
        some = channel.get("latency_rounds", 0) > 0 or channel.get("latency_ms_max", 0.0) > 0
        channel["latency_kind"] = kind if some else "none"
    if getattr(args, "partition", None) is not None:
        _set(doc, "channel.partition", sorted(set(ints(args.partition, "--partition"))))
    if getattr(args, "partition_ticks", None) is not None:
        ticks = ints(args.partition_ticks, "--partition-ticks")
        if len(ticks) not in (1, 2):
            raise ConfigError(f"--partition-ticks: expected FROM or FROM,TO, got {args.partition_ticks!r}")
        _set(doc, "channel.partition_from_tick", ticks[0])
        _set(doc, "channel.partition_to_tick", ticks[1] if len(ticks) == 2 else None)
    if args.link_loss:
        base = {k: v for k, v in doc.get("channel", {}).items() if k.startswith("latency")}
        per_link = dict(doc.get("channel", {}).get("per_link", []))
        per_link.update({name: {**base, "loss": p} for name, p in args.link_loss})
        _set(doc, "channel.per_link", sorted([k, v] for k, v in per_link.items()))
    if "run_id" not in doc:
        if name_the_run:
            raise ConfigError("--run-id or --config is needed: every process of a run must name the same run")
        doc["run_id"] = f"swarm-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}"
    return RunConfig.from_doc(doc)


def add_endpoint_flags(p: argparse.ArgumentParser) -> None:
    """One process's own Zenoh endpoints (they replace those of the run config) and credentials."""
    p.add_argument("--listen", action="append", help="endpoint to listen on (repeatable)")
    p.add_argument("--connect", action="append", help="endpoint to connect to (repeatable)")
    p.add_argument(
        "--credentials",
        metavar="DIR",
        help="the run's credentials (roster.json and this process's key; see dpdp credentials); "
        "needed unless the run is --no-authenticate",
    )


def with_endpoints(config: RunConfig, args: argparse.Namespace, default_listen: list[str]) -> RunConfig:
    """``config`` with this process's ``--listen`` / ``--connect`` (peer mode listens on
    ``default_listen`` unless told otherwise; client mode listens nowhere)."""
    listen = args.listen if args.listen is not None else (default_listen if config.zenoh.mode == "peer" else [])
    connect = args.connect if args.connect is not None else list(config.zenoh.connect)
    return config.with_zenoh(listen=tuple(listen), connect=tuple(connect), lease_ms=config.lease_ms)


def add_executor_flags(p: argparse.ArgumentParser) -> None:
    """Where the scenarios of a study run (``experiments.executor``), and its progress bar."""
    g = p.add_argument_group("executor")
    g.add_argument(
        "--workers",
        type=int,
        default=min(2, os.cpu_count() or 1),
        help="local worker processes (1: run in this process)",
    )
    g.add_argument(
        "--dask",
        metavar="ADDRESS",
        help="run the scenarios on the Dask distributed cluster whose scheduler is at ADDRESS "
        "(e.g. tcp://10.0.0.5:8786; needs the 'distributed' package; --workers is then ignored)",
    )
    g.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="progress on stderr (default: when stderr is a terminal, after a few seconds)",
    )


def executor_of(args: argparse.Namespace):
    """The executor of ``--workers`` / ``--dask`` (a context manager)."""
    from ..executor import make_executor

    return make_executor(args.workers, args.dask)


def add_world_flags(p: argparse.ArgumentParser) -> None:
    """The world of the evaluation scenarios (``WorldParams``) where it can change."""
    p.add_argument(
        "--segments",
        type=int,
        default=WorldParams().n_segments,
        help="segments of the circle (default 36; teams larger than that need more; full observation needs 36)",
    )


def world_of(args: argparse.Namespace) -> WorldParams:
    """The world of ``--segments`` (and ``--defenders`` where the command has it)."""
    defenders = getattr(args, "defenders", None)
    return WorldParams(
        n_segments=args.segments, n_defenders=WorldParams().n_defenders if defenders is None else defenders
    )


def add_study_flags(p: argparse.ArgumentParser, episodes: int) -> None:
    """What every paper study takes."""
    p.add_argument("--episodes", type=int, default=episodes, help="evaluation scenarios per cell")
    p.add_argument("--seed", type=int, default=1, help="evaluation seed (the data set uses seed 0)")
    p.add_argument("--model-partial", help="MLC-SEFRON for partial observation (default: the shipped one)")
    p.add_argument("--model-full", help="MLC-SEFRON for full observation (default: the shipped one)")
    p.add_argument("--out-dir", default="results")
    add_world_flags(p)
    add_executor_flags(p)


def run_study(args: argparse.Namespace, study, **kwargs) -> int:
    """The one template of every study command: settings from the study flags, the study
    on the executor of ``--workers`` / ``--dask``, its rows printed, its files written
    under ``--out-dir``."""
    from ..report import print_rows, write_table
    from ..studies import StudySettings

    models = {"partial": args.model_partial, "full": args.model_full}
    world = world_of(args)
    labeller = getattr(args, "labeller", None)
    StudySettings(args.episodes, args.seed, models, world=world, labeller=labeller)  # bad settings fail first
    with executor_of(args) as executor:
        settings = StudySettings(
            args.episodes, args.seed, models, executor, world, args.progress, label=args.command, labeller=labeller
        )
        table = study(settings, **kwargs)
    print_rows(table)
    files = write_table(table, args.out_dir, settings.provenance())
    print(f"-> {', '.join(str(f) for f in files)}")
    return 0


def ints(text: str, what: str) -> list[int]:
    """A comma-separated list of integers (a ConfigError naming the option otherwise)."""
    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ConfigError(f"{what}: expected comma-separated integers, got {text!r}") from None


def floats(text: str, what: str) -> list[float]:
    """A comma-separated list of numbers (a ConfigError naming the option otherwise)."""
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ConfigError(f"{what}: expected comma-separated numbers, got {text!r}") from None


#: The viewer's gRPC address ``--record-live`` streams to when given no URL.
DEFAULT_VIEWER_URL = "rerun+http://127.0.0.1:9876/proxy"


def add_record_flags(p: argparse.ArgumentParser, what: str) -> None:
    """``--record FILE`` / ``--record-live [URL]``: a rerun recording of ``what`` (dpdp[viewer])."""
    p.add_argument(
        "--record",
        metavar="FILE.rrd",
        help=f"write a rerun recording of {what} to FILE.rrd (needs dpdp[viewer]; open it with rerun FILE.rrd)",
    )
    p.add_argument(
        "--record-live",
        nargs="?",
        const=DEFAULT_VIEWER_URL,
        metavar="URL",
        help=f"stream {what} to a rerun viewer already open (default {DEFAULT_VIEWER_URL}; needs dpdp[viewer])",
    )


def record_of(args: argparse.Namespace):
    """The ``RecordTarget`` of ``--record`` / ``--record-live``, or None; ConfigError (exit 2)
    when rerun is not installed or the file is not an .rrd in an existing directory."""
    if args.record is None and args.record_live is None:
        return None
    from ..recording import RecordTarget, check_rerun

    check_rerun()
    path = args.record
    if path is not None:
        parent = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(parent):
            raise ConfigError(f"--record {path}: no such directory {parent!r}")
        path = os.path.abspath(path)
    return RecordTarget(path, args.record_live)
