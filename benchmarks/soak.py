"""Soak: a long lossy lock-step swarm run with crashes, restarts and an outside attacker.

Runs E lock-step episodes (default 1,000) of a 5-defender authenticated swarm over Zenoh on
loopback with 10 % peer-message loss and a uniform delay of up to 1 CBBA round. Every K
episodes (default 100) one defender (in turn) is SIGKILLed and at once restarted (a new
process, same id, same keys): the world loses it and readmits it at its next decision.
Throughout, an outside process on the same Zenoh network floods the run with random
bytes, well-formed but unsealed messages of every kind on every key, a replay of every
frame it hears, every frame moved to other keys, and frames sealed with keys of its own
in the names of defender 0, the world and a defender outside the roster.

Prints: episodes completed; hangs (the world aborting on a timeout, or an episode longer
than ``--hang-s``: must be 0); messages rejected by reason (the world's, over the run,
and the defenders' that exited normally: a SIGKILLed process takes its counters with it);
every loss and rejoin; and the comparison with the clean in-process run of the same
config: every episode played by the whole team from start to end (no loss, no rejoin)
must have the in-process run's record digest.

Feeds docs/benchmarks.md, "Soak and partitions", and ``results/soak.txt`` (docs/results.md).

    python benchmarks/soak.py                          # 1,000 episodes (about 15 min on 2 cores)
    python benchmarks/soak.py --episodes 40 --restart-every 10
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import os
import signal
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from dpdp.experiments import swarm  # noqa: E402
from dpdp.experiments.artifacts import resolve_model_path  # noqa: E402
from dpdp.experiments.credentials import make_credentials  # noqa: E402
from dpdp.experiments.episode_record import team_report  # noqa: E402
from dpdp.experiments.run_config import RunConfig  # noqa: E402

__all__ = ["main", "soak"]


# ---------------------------------------------------------------------------- the attacker

async def _flood(endpoint: str, run_id: str, roster_file: str, stop_file: str) -> None:
    import numpy as np

    from dpdp.protocol import keys
    from dpdp.protocol.auth import Keyring, Member, Roster, Sealer
    from dpdp.protocol.codec import encode
    from dpdp.protocol.transport import ZenohConfig
    from dpdp.protocol.zenoh_bus import ZenohBus
    from tests.protocol.protocol_samples import SAMPLES

    rng = np.random.default_rng(7)
    roster = Roster.from_doc(json.loads(Path(roster_file).read_text()))
    n = len(roster.defenders)

    def made_up(member: Member) -> Sealer:  # a member's name, keys of our own
        return Sealer(Keyring(member, roster, tuple(rng.bytes(32) for _ in range(n + 1))), 1)

    impostors = [made_up(Member("defender", 0)), made_up(Member("world", 0)), made_up(Member("defender", n + 50))]
    P = keys.prefix(run_id)
    targets = [f"{P}/world", f"{P}/obs/0", f"{P}/obs/1", f"{P}/peer/0", f"{P}/peer/1", f"{P}/to_world/0",
               f"{P}/to_world/1"]
    unsealed = []
    for msg in SAMPLES.values():
        if hasattr(msg, "run_id"):
            msg = dataclasses.replace(msg, run_id=run_id)
        unsealed += [(k, encode(msg)) for k in targets]
    sent = {"random": 0, "unsealed": 0, "replayed": 0, "moved": 0, "impostor": 0}
    async with ZenohBus(ZenohConfig(connect=(endpoint,), listen=("tcp/127.0.0.1:0",))) as bus:
        heard = await bus.subscribe(keys.run_wildcard(run_id))
        mine: set[bytes] = set()

        async def pub(key: str, frame: bytes) -> None:
            mine.add(frame)
            bus.publish(key, frame)

        loop = 0
        while not os.path.exists(stop_file):
            loop += 1
            while True:
                try:
                    key, frame = heard.get_nowait()
                except asyncio.QueueEmpty:
                    break
                if frame in mine:
                    continue
                await pub(key, frame)  # a replay on its own key
                sent["replayed"] += 1
                if loop % 4 == 0:
                    await pub(targets[loop % len(targets)], frame)  # moved to another key
                    sent["moved"] += 1
            if loop % 5 == 0:
                for _ in range(3):
                    await pub(targets[int(rng.integers(len(targets)))], rng.bytes(int(rng.integers(0, 200))))
                    sent["random"] += 1
                k, payload = unsealed[int(rng.integers(len(unsealed)))]
                await pub(k, payload)
                sent["unsealed"] += 1
                for s in impostors:
                    k = targets[int(rng.integers(len(targets)))]
                    await pub(k, s.seal(k, payload))
                    sent["impostor"] += 1
            if len(mine) > 200_000:
                mine.clear()
            await asyncio.sleep(0.005)
    print(json.dumps(sent), flush=True)


# ---------------------------------------------------------------------------- the soak

def soak(out: Path, episodes: int, restart_every: int, seed: int, model: str, flood: bool = True) -> dict:
    run_id = f"soak-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}"
    doc = {"run_id": run_id, "seed": seed, "episodes": episodes, "world": {"n_defenders": 5},
           "team": {"model": model},
           "channel": {"loss": 0.1, "latency_kind": "uniform", "latency_rounds": 1},
           "clock": {"progress_timeout_s": 20.0, "join_timeout_s": 60.0, "rejoin_grace_s": 30.0}}
    config = RunConfig.from_doc(doc)
    run_dir = (out / run_id).resolve()
    (run_dir / "logs").mkdir(parents=True)
    run_file, status = run_dir / "run.json", run_dir / "status.jsonl"
    config.write(run_file)
    status.write_text("")
    creds = run_dir / "credentials"
    make_credentials(creds, run_id, config.world.n_defenders)
    endpoint = f"tcp/127.0.0.1:{swarm.free_port()}"
    stop_file = run_dir / "stop-flood"
    common = ["--config", str(run_file), "--credentials", str(creds)]
    procs: list[swarm.Proc] = []
    defenders: dict[int, swarm.Proc] = {}
    restarts: list[dict] = []
    # pinned as the launcher pins (experiments.swarm.cpu_cycle): world, flooder, defenders in
    # turn; a restarted defender takes its predecessor's CPU; the defenders under the
    # launcher's policy (experiments.swarm.DEFENDER_BATCH)
    cycle = swarm.cpu_cycle()
    cpus = [None if cycle is None else next(cycle) for _ in range(2 + config.world.n_defenders)]

    def start_defender(i: int, generation: int) -> swarm.Proc:
        p = swarm.start_process(f"defender_{i}" + (f"_r{generation}" if generation else ""),
                                swarm.dpdp_argv("defender", *common, "--id", str(i), "--connect", endpoint,
                                                "--listen", "tcp/127.0.0.1:0",
                                                "--stats", str(run_dir / f"defender_{i}.json")), run_dir / "logs",
                                cpu=cpus[2 + i], batch_policy=swarm.DEFENDER_BATCH)
        procs.append(p)
        defenders[i] = p
        return p

    t0 = time.monotonic()
    world_rc = None
    try:
        world = swarm.start_process("world", swarm.dpdp_argv("world", *common, "--listen", endpoint, "--out",
                                                             str(run_dir), "--status", str(status)), run_dir / "logs",
                                    cpu=cpus[0])
        procs.append(world)
        flooders = [swarm.start_process("flooder", [str(Path(__file__).resolve()), "--flood", endpoint, run_id,
                                                    str(creds / "roster.json"), str(stop_file)], run_dir / "logs",
                                          cpu=cpus[1])
                    ] if flood else []
        procs += flooders
        for i in range(config.world.n_defenders):
            start_defender(i, 0)
        offset, ended, next_restart = 0, 0, restart_every
        while world.popen.poll() is None:
            events, offset = swarm._read_events(status, offset)
            ended += sum(ev["event"] == "episode_end" for ev in events)
            if restart_every and ended >= next_restart and next_restart < episodes:
                i = (next_restart // restart_every - 1) % config.world.n_defenders
                victim = defenders[i]
                os.kill(victim.pid, signal.SIGKILL)
                start_defender(i, len(restarts) + 1)
                restarts.append({"defender": i, "after_episode": ended, "killed_pid": victim.pid,
                                 "new_pid": defenders[i].pid})
                print(f"  after {ended} episodes: SIGKILL defender {i} (pid {victim.pid}), restarted as pid "
                      f"{defenders[i].pid}", flush=True)
                next_restart += restart_every
            time.sleep(0.02)
        world_rc = world.popen.returncode
        stop_file.write_text("")
        deadline = time.monotonic() + 15
        for p in [*flooders, *defenders.values()]:
            while p.popen.poll() is None and time.monotonic() < deadline:
                time.sleep(0.05)
    finally:
        stop_file.write_text("")
        swarm.stop_processes(procs)
    wall = time.monotonic() - t0
    records = json.loads((run_dir / "results.json").read_text()) if (run_dir / "results.json").exists() else []
    return {"config": config, "run_dir": run_dir, "records": records, "world_rc": world_rc, "wall_s": wall,
            "restarts": restarts, "flooder_log": (run_dir / "logs" / "flooder.log"),
            "defender_stats": {i: json.loads(f.read_text()) for i in range(config.world.n_defenders)
                               if (f := run_dir / f"defender_{i}.json").exists()}}


def _add(into: dict, counts: dict) -> None:
    for k, v in counts.items():
        into[k] = into.get(k, 0) + v


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--restart-every", type=int, default=100, help="SIGKILL and restart a defender every K episodes")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--hang-s", type=float, default=10.0, help="an episode longer than this many wall s is a hang")
    ap.add_argument("--out", type=Path, default=REPO / "runs")
    ap.add_argument("--no-flood", action="store_true", help="without the outside attacker")
    ap.add_argument("--model", default="", help="MLC-SEFRON file (default: the shipped partial-observation model)")
    ap.add_argument("--flood", nargs=4, metavar=("ENDPOINT", "RUN_ID", "ROSTER", "STOP_FILE"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.flood:
        asyncio.run(_flood(*args.flood))
        return 0
    model = str(resolve_model_path("partial", args.model).resolve())
    print(f"soak: {args.episodes} lock-step episodes, 5 defenders, loss 0.1, delay 0..1 round, a restart every "
          f"{args.restart_every} episodes, an outside flooder; seed {args.seed}", flush=True)
    r = soak(args.out, args.episodes, args.restart_every, args.seed, model, flood=not args.no_flood)
    recs, config = r["records"], r["config"]
    long = [(x["episode"], round(x["wall_s"], 2)) for x in recs if x["wall_s"] > args.hang_s]
    hangs = len(long) + (0 if r["world_rc"] == 0 else 1)
    print(f"episodes completed: {sum(x['ended'] for x in recs)} of {args.episodes} in {r['wall_s']:.0f} s; world exit "
          f"code {r['world_rc']}; hangs: {hangs} (episodes over {args.hang_s:g} s: {long or 'none'}; max episode "
          f"{max((x['wall_s'] for x in recs), default=0):.2f} s)")
    world_rej: dict = {}
    for x in recs:
        _add(world_rej, x.get("garbage_by_reason", {}))
        _add(world_rej, x.get("rejected_by_reason", {}))
    print(f"world: messages rejected by reason: {json.dumps(dict(sorted(world_rej.items())))}")
    defs: dict = {}
    for i, s in sorted(r["defender_stats"].items()):
        _add(defs, s.get("invalid_by_reason", {}))
        _add(defs, s.get("rejected_by_reason", {}))
    print(f"defenders (the {len(r['defender_stats'])} processes alive at the end): messages rejected by reason: "
          f"{json.dumps(dict(sorted(defs.items())))}")
    flood = r["flooder_log"].read_text().strip().splitlines() if r["flooder_log"].exists() else []
    print(f"flooder sent: {flood[-1] if flood else '?'}")
    team = team_report(recs, config.world.n_defenders)
    print(f"team: {team['start']} at the start, {team['end']} at the end; {len(team['losses'])} losses, "
          f"{len(team['rejoins'])} rejoins; restarts done: {len(r['restarts'])}")
    for a, b in zip(team["losses"], team["rejoins"] + [None] * len(team["losses"])):
        print(f"    lost d{a['defender']} ep {a['episode']} t={a['time_s']:g} s"
              + (f"; back ep {b['episode']} t={b['time_s']:g} s" if b else "; never back"))
    # the clean in-process run of the same config
    from dpdp.agents.mlc_sefron import MLCSefron
    from dpdp.experiments.artifacts import encoding_of
    from dpdp.experiments.inprocess import run_episode

    model = MLCSefron.load(config.team.model)
    settings = config.team.defender_settings(encoding_of(model))
    whole = [x for x in recs if x["ended"] and not x["lost"] and not x.get("rejoined")]
    equal = 0
    differ = []
    scenarios = config.scenarios()
    for x in whole:
        e = x["episode"]
        ref = run_episode(scenarios[e], model, config.episode_config(e), settings)
        if ref.record.digest() == x["record_digest"]:
            equal += 1
        else:
            differ.append(e)
    print(f"equal to the clean in-process run: {equal} of the {len(whole)} episodes the whole team played "
          f"(differ: {differ or 'none'}); {len(recs) - len(whole)} episodes had a loss or rejoin")
    ok = hangs == 0 and not differ and len(recs) == args.episodes
    print(f"soak {'PASSED' if ok else 'FAILED'}; run directory {r['run_dir']}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
