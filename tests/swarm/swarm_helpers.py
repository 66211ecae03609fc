"""Shared helpers of the swarm tests: the three drivers of one run, and digest comparison."""

from __future__ import annotations

import argparse
import asyncio
import itertools
import os
import threading

from dpdp.agents.defender_core import DefenderSettings
from dpdp.agents.mlc_sefron import MLCSefron
from dpdp.agents.node import NodeSettings, run_defender
from dpdp.experiments import swarm
from dpdp.experiments.inprocess import run_episode
from dpdp.protocol.transport import InMemoryHub
from dpdp.worldsim.node import WorldSettings, run_world
from dpdp.worldsim.params import WorldParams
from dpdp.worldsim.scenario import episode_scenario
from dpdp.worldsim.world_core import EpisodeConfig, episode_config

_ids = itertools.count()


def unique_run_id(tag: str) -> str:
    return f"t-{tag}-{os.getpid()}-{next(_ids)}"


def scenarios(n: int, episodes: int, seed: int) -> list:
    """Episode e's scenario of a team of n: as ``RunConfig.scenarios`` draws it."""
    return [episode_scenario(WorldParams().for_team(n), seed, e) for e in range(episodes)]


def first_difference(a: list[str], b: list[str]) -> str | None:
    """None if the tick digests agree, else a description of the first tick that differs."""
    for t, (x, y) in enumerate(zip(a, b)):
        if x != y:
            return f"tick {t}: {x} != {y}"
    if len(a) != len(b):
        return f"lengths differ: {len(a)} vs {len(b)} ticks (first {min(len(a), len(b))} agree)"
    return None


def inprocess(n: int, episodes: int, model_path: str, cfg: EpisodeConfig, zones: int = 15) -> list[dict]:
    model = MLCSefron.load(model_path)
    out = []
    for e, sc in enumerate(scenarios(n, episodes, cfg.seed)):
        r = run_episode(sc, model, episode_config(cfg, e), DefenderSettings(zones=zones))
        out.append(
            {
                "success": r.success,
                "tick_digests": r.record.tick_digests,
                "record_digest": r.record.digest(),
                "lost": [list(x) for x in r.record.lost],
            }
        )
    return out


async def _inmemory(n, episodes, model_path, cfg, zones, flood, settings, node):
    model = MLCSefron.load(model_path)
    hub = InMemoryHub()
    buses = [hub.endpoint() for _ in range(n)]
    defenders = [
        asyncio.create_task(run_defender(buses[i], cfg.run_id, i, model, DefenderSettings(zones=zones), node))
        for i in range(n)
    ]
    flooder = asyncio.create_task(flood(hub)) if flood is not None else None
    wbus = hub.endpoint()
    try:
        recs = await run_world(wbus, cfg.run_id, scenarios(n, episodes, cfg.seed), cfg, n, settings)
        stats = await asyncio.gather(*defenders)
        if flooder is not None:
            await flooder
    finally:
        tasks = defenders + ([flooder] if flooder else [])
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)  # let them end before their buses close
        for b in buses + [wbus]:
            await b.close()
    return recs, stats


def inmemory(
    n: int,
    episodes: int,
    model_path: str,
    cfg: EpisodeConfig,
    zones: int = 15,
    flood=None,
    settings: WorldSettings = WorldSettings(progress_timeout_s=10.0),
    timeout: float = 30.0,
    node: NodeSettings = NodeSettings(hello_period_s=0.05),
):
    """World and defender nodes as asyncio tasks of this process over one InMemoryHub.
    ``flood(hub)`` (async) runs as a task beside them."""
    return asyncio.run(asyncio.wait_for(_inmemory(n, episodes, model_path, cfg, zones, flood, settings, node), timeout))


def swarm_run(tmp_path, model: str, run_id: str, *flags: str) -> dict:
    """``dpdp swarm --model MODEL --pipeline priority --run-id RUN_ID ... FLAGS`` through the
    launcher, results under tmp_path (the priority pipeline: ``inprocess``'s settings)."""
    from dpdp.experiments.commands import _flags
    from dpdp.experiments.commands import swarm as command

    p = argparse.ArgumentParser()
    command.add_arguments(p)
    args = p.parse_args(
        [
            "--model",
            model,
            "--pipeline",
            "priority",
            "--run-id",
            run_id,
            "--out",
            str(tmp_path),
            "--wall-timeout",
            "40",
            "--timeout",
            "15",
            "--join-timeout",
            "20",
            *flags,
        ]
    )
    return swarm.launch(
        _flags.run_config_from_args(args), args.out, args.port, tuple(args.connect), _flags.record_of(args)
    )


def swarm_beside(tmp_path, model: str, run_id: str, outsider) -> dict:
    """A 3-defender, 2-episode, unauthenticated swarm run (seed 3) whose processes connect
    to an outside Zenoh session of this process: ``outsider(endpoint, ready)`` is a
    coroutine run in a thread (60 s at most) that listens on ``endpoint`` and sets the
    ``threading.Event`` ``ready`` once it has subscribed. Returns the launcher's summary."""
    endpoint, ready = f"tcp/127.0.0.1:{swarm.free_port()}", threading.Event()
    th = threading.Thread(target=lambda: asyncio.run(asyncio.wait_for(outsider(endpoint, ready), 60)), daemon=True)
    th.start()
    try:
        assert ready.wait(10)
        return swarm_run(
            tmp_path,
            model,
            run_id,
            "--defenders",
            "3",
            "--episodes",
            "2",
            "--seed",
            "3",
            "--connect",
            endpoint,
            "--no-authenticate",
        )
    finally:
        th.join(15)


def dpdp(*argv: str) -> list[str]:
    """The argv of ``python -m experiments.cli ...`` for ``swarm.start_process``."""
    return ["-m", "dpdp.experiments.cli", *argv]


def start_by_hand(tmp_path, run_id: str, n: int, toml_body: str, status, out) -> list:
    """A run started process by process, as across machines: the run config written as
    ``run.toml`` (``run_id`` line first, then ``toml_body``), fresh credentials, the world
    listening on a free port with ``--status`` / ``--out``, n defenders connecting to it
    (``--stats tmp_path/d<i>.json``). Returns the ``swarm.Proc``s, the world first, once
    its first episode has started; the caller ends them (``swarm.stop_processes``)."""
    import time

    from dpdp.experiments.credentials import make_credentials

    ep = f"tcp/127.0.0.1:{swarm.free_port()}"
    config = tmp_path / "run.toml"
    config.write_text(f'run_id = "{run_id}"\n{toml_body}')
    creds = tmp_path / "credentials"
    make_credentials(creds, run_id, n)
    common = ["--config", str(config), "--credentials", str(creds)]
    procs = [
        swarm.start_process(
            "world", dpdp("world", *common, "--listen", ep, "--status", str(status), "--out", str(out)), tmp_path
        )
    ]
    try:
        for i in range(n):
            procs.append(
                swarm.start_process(
                    f"d{i}",
                    dpdp("defender", *common, "--id", str(i), "--connect", ep, "--stats", str(tmp_path / f"d{i}.json")),
                    tmp_path,
                )
            )
        deadline = time.monotonic() + 30
        while "episode_start" not in (status.read_text() if status.exists() else ""):
            assert time.monotonic() < deadline, "the episode did not start"
            time.sleep(0.01)
    except BaseException:
        swarm.stop_processes(procs)
        raise
    return procs
