"""The process entry points of a swarm: ``world_main``, ``defender_main`` and ``router_main``.

Each takes a validated ``RunConfig`` (the file ``dpdp swarm`` writes beside the run, or
one a user writes for a run across machines) and opens one Zenoh session with
``config.zenoh`` (its endpoints already set for this process), in the shape of the
zenoh-python examples: ``main(config)``; the command-line parsing lives in
``experiments.commands``. Exit codes: 0 done, 1 the run failed (timeout), 2 bad input
(raised as ``ConfigError`` before any session opens), 3 a defender was refused or never
welcomed.
"""

from __future__ import annotations

import asyncio
import json
import signal
import sys
import threading
from pathlib import Path
from typing import TYPE_CHECKING

from dpdp.agents.node import JoinTimeout as DefenderJoinTimeout
from dpdp.agents.node import NodeSettings, NodeStats, Refused, run_defender
from dpdp.protocol.auth import Member
from dpdp.protocol.edge import Guard, setup_logging
from dpdp.protocol.errors import ConfigError
from dpdp.protocol.transport import ZenohConfig
from dpdp.worldsim.node import EpisodeTimeout, JoinTimeout, run_world

from .credentials import load_guard
from .plugins import team_labeller
from .run_config import RunConfig

if TYPE_CHECKING:
    from .recording import RecordTarget

__all__ = ["world_main", "defender_main", "router_main", "check_zenoh_config"]


def check_zenoh_config(zenoh: ZenohConfig) -> None:
    """Build the Zenoh configuration now: a missing or malformed config file or a bad
    endpoint is one ``ConfigError`` here, not a traceback inside a process."""
    from dpdp.protocol.zenoh_bus import build_config

    if zenoh.config_file and not Path(zenoh.config_file).is_file():
        raise ConfigError(f"zenoh.config_file: no such file {zenoh.config_file!r}")
    try:
        build_config(zenoh)
    except Exception as exc:  # noqa: BLE001 - zenoh raises its own ZError for every bad setting
        raise ConfigError(f"zenoh: {' '.join(str(exc).split())}") from None


def guard_of(config: RunConfig, member: Member, credentials: str | None) -> Guard:
    """The Guard of one process: its keys from ``credentials`` if the run authenticates
    (none given: ``ConfigError``), else a pass-through."""
    if not config.authenticate:
        return Guard()
    if not credentials:
        raise ConfigError(
            f"run {config.run_id!r} authenticates its messages: give {member}'s --credentials DIR "
            f"(made by dpdp credentials or dpdp swarm), or run every process with --no-authenticate"
        )
    return load_guard(credentials, member, config.run_id)


def world_main(
    config: RunConfig,
    out_dir: str | None = None,
    status: str | None = None,
    log_level: str = "INFO",
    credentials: str | None = None,
    record: RecordTarget | None = None,
) -> int:
    """Run the world of ``config`` until its last episode; records go to ``out_dir``, and
    the truth of every tick to the rerun recording ``record`` if given."""
    from dpdp.protocol.zenoh_bus import ZenohBus

    check_zenoh_config(config.zenoh)
    guard = guard_of(config, Member("world", 0), credentials)
    setup_logging("world", log_level)
    scenarios = config.scenarios()
    episode_config = config.episode_config(0)
    settings = config.world_settings(out_dir)
    events_file = open(status, "a", buffering=1) if status else None
    recorder, observer = None, None
    if record is not None:
        from .recording import Recorder, WorldRecorder

        recorder = Recorder(record, config.run_id)
        observer = WorldRecorder(recorder, config.max_cbba_rounds)

    def events(ev: dict) -> None:
        if events_file is not None:
            events_file.write(json.dumps(ev) + "\n")

    async def amain() -> list[dict]:
        async with ZenohBus(config.zenoh) as bus:
            try:
                return await run_world(
                    bus,
                    config.run_id,
                    scenarios,
                    episode_config,
                    config.world.n_defenders,
                    settings,
                    events,
                    guard,
                    observer,
                )
            finally:
                await asyncio.sleep(0.1)  # let the Leave reach the defenders before the session closes

    try:
        records = asyncio.run(amain())
    except (EpisodeTimeout, JoinTimeout) as exc:
        print(f"dpdp world: error: {exc}", file=sys.stderr)
        return 1
    finally:
        if events_file is not None:
            events_file.close()
        if recorder is not None:
            recorder.close()
    for r in records:
        print(
            json.dumps(
                {
                    "episode": r["episode"],
                    "success": r["success"],
                    "wall_s": round(r["wall_s"], 4),
                    "record_digest": r["record_digest"],
                }
            ),
            flush=True,
        )
    return 0


def defender_main(
    config: RunConfig,
    defender_id: int,
    stats: str | None = None,
    log_level: str = "INFO",
    credentials: str | None = None,
    record: RecordTarget | None = None,
) -> int:
    """Play defender ``defender_id`` of ``config`` until the world leaves; its belief goes to
    the rerun recording ``record`` if given."""
    from dpdp.protocol.zenoh_bus import ZenohBus

    if not 0 <= defender_id < config.world.n_defenders:
        raise ConfigError(f"--id {defender_id}: no defender {defender_id} in a team of {config.world.n_defenders}")
    model, digest, encoding = team_labeller(config)  # the plug-in or the MLC-SEFRON; else ConfigError, exit 2
    if hasattr(model, "warm"):
        model.warm()  # before joining: the first decision would otherwise build the tables in every process
    check_zenoh_config(config.zenoh)
    guard = guard_of(config, Member("defender", defender_id), credentials)
    setup_logging(f"defender-{defender_id}", log_level)
    node = NodeSettings(
        join_timeout_s=config.join_timeout_s,
        rejoin_grace_s=config.clock.rejoin_grace_s,
        rehello_after_s=config.clock.rehello_after_s,
        model_digest=digest,
        config_digest=config.digest(),
    )
    recorder, observer = None, None
    if record is not None:
        from .recording import DefenderRecorder, Recorder

        recorder = Recorder(record, config.run_id)
        observer = DefenderRecorder(recorder, defender_id, config.team.zones)

    async def amain() -> NodeStats:
        async with ZenohBus(config.zenoh) as bus:
            return await run_defender(
                bus, config.run_id, defender_id, model, config.team.defender_settings(encoding), node, guard, observer
            )

    rc, result = 0, None
    try:
        result = asyncio.run(amain())
    except (Refused, DefenderJoinTimeout) as exc:
        print(f"dpdp defender: error: {exc}", file=sys.stderr)
        rc = 3
    finally:
        if recorder is not None:
            recorder.close()
    if stats and result is not None:
        Path(stats).write_text(json.dumps(result.to_dict()))
    return rc


def router_main(zenoh: ZenohConfig) -> int:
    """A Zenoh router (there is no zenohd package here) until SIGTERM or Ctrl-C."""
    from dpdp.protocol.zenoh_bus import run_router

    check_zenoh_config(zenoh)
    stop = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        print(f"dpdp router: listening on {list(zenoh.listen)}, connected to {list(zenoh.connect)}", flush=True)
        run_router(zenoh.listen, zenoh.connect, lease_ms=zenoh.lease_ms, stop=stop, config_file=zenoh.config_file)
    finally:
        signal.signal(signal.SIGTERM, previous)
    return 0
