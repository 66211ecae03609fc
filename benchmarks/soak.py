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

The partition profile (``--profile partition``, 200 episodes by default) plays a lock-step
run of 5 defenders on the in-memory bus (``protocol.transport.InMemoryHub``, whose
``cut``/``heal`` drop publications and tokens one direction at a time) while a schedule of
the seed cuts a random non-empty subset of the team off from the rest (the world and the
other defenders) for 0.2-5 s, both ways or one way only, then heals it, 0.1-1 s later the
next. It prints the episodes completed, hangs (the world aborting, or an episode longer
than ``--hang-s``: must be 0), the records written, every loss by reason, and the rejoin
times: wall s from a heal to the world's readmission of each defender the cut had cost
it, and whether the first decision after the readmission named it.

    python benchmarks/soak.py --profile partition      # 200 episodes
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
    targets = [
        f"{P}/world",
        f"{P}/obs/0",
        f"{P}/obs/1",
        f"{P}/peer/0",
        f"{P}/peer/1",
        f"{P}/to_world/0",
        f"{P}/to_world/1",
    ]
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
    doc = {
        "run_id": run_id,
        "seed": seed,
        "episodes": episodes,
        "world": {"n_defenders": 5},
        "team": {"model": model},
        "channel": {"loss": 0.1, "latency_kind": "uniform", "latency_rounds": 1},
        "clock": {"progress_timeout_s": 20.0, "join_timeout_s": 60.0, "rejoin_grace_s": 30.0},
    }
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
        p = swarm.start_process(
            f"defender_{i}" + (f"_r{generation}" if generation else ""),
            swarm.dpdp_argv(
                "defender",
                *common,
                "--id",
                str(i),
                "--connect",
                endpoint,
                "--listen",
                "tcp/127.0.0.1:0",
                "--stats",
                str(run_dir / f"defender_{i}.json"),
            ),
            run_dir / "logs",
            cpu=cpus[2 + i],
            batch_policy=swarm.DEFENDER_BATCH,
        )
        procs.append(p)
        defenders[i] = p
        return p

    t0 = time.monotonic()
    world_rc = None
    try:
        world = swarm.start_process(
            "world",
            swarm.dpdp_argv("world", *common, "--listen", endpoint, "--out", str(run_dir), "--status", str(status)),
            run_dir / "logs",
            cpu=cpus[0],
        )
        procs.append(world)
        flooders = (
            [
                swarm.start_process(
                    "flooder",
                    [
                        str(Path(__file__).resolve()),
                        "--flood",
                        endpoint,
                        run_id,
                        str(creds / "roster.json"),
                        str(stop_file),
                    ],
                    run_dir / "logs",
                    cpu=cpus[1],
                )
            ]
            if flood
            else []
        )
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
                restarts.append(
                    {"defender": i, "after_episode": ended, "killed_pid": victim.pid, "new_pid": defenders[i].pid}
                )
                print(
                    f"  after {ended} episodes: SIGKILL defender {i} (pid {victim.pid}), restarted as pid "
                    f"{defenders[i].pid}",
                    flush=True,
                )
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
    return {
        "config": config,
        "run_dir": run_dir,
        "records": records,
        "world_rc": world_rc,
        "wall_s": wall,
        "restarts": restarts,
        "flooder_log": (run_dir / "logs" / "flooder.log"),
        "defender_stats": {
            i: json.loads(f.read_text())
            for i in range(config.world.n_defenders)
            if (f := run_dir / f"defender_{i}.json").exists()
        },
    }


# ---------------------------------------------------------------------------- partitions


def partition_soak(out: Path, episodes: int, seed: int, model: str, n: int = 5) -> dict:
    """The partition profile (module doc): returns the records, the world's events, the
    cuts done (with their heal times) and whether the world aborted."""
    import random

    sys.path.insert(0, str(REPO / "tests" / "swarm"))
    from partition_hub import HoldingHub, run_team  # noqa: E402 - the tests' hub with cuts

    from dpdp.agents.node import NodeSettings
    from dpdp.worldsim.node import EpisodeTimeout, WorldSettings

    rng = random.Random(seed)
    run_id = f"soakcut-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}"
    run_dir = (out / run_id).resolve()
    run_dir.mkdir(parents=True)
    cuts: list[dict] = []
    tasks: list[asyncio.Task] = []

    async def schedule(team) -> None:
        loop = asyncio.get_running_loop()
        while True:
            await asyncio.sleep(rng.uniform(0.1, 1.0))
            subset = sorted(rng.sample(range(n), rng.randint(1, n)))
            mode = rng.choice(("both", "inbound", "outbound"))
            length = rng.uniform(0.2, 5.0)
            team.split(subset, both=mode == "both", inbound=mode == "inbound")
            cut = {"subset": subset, "mode": mode, "length_s": round(length, 3), "cut_at": loop.time()}
            cuts.append(cut)
            await asyncio.sleep(length)
            team.join(subset)
            cut["healed_at"] = loop.time()

    def on_event(team, ev) -> None:
        ev["loop_time"] = asyncio.get_running_loop().time()
        if ev["event"] == "joined":
            tasks.append(asyncio.create_task(schedule(team)))

    settings = WorldSettings(progress_timeout_s=30.0, round_deadline_s=1.0, out_dir=str(run_dir))
    node = NodeSettings(hello_period_s=0.1, rehello_after_s=2.0, rejoin_grace_s=3600.0)
    hub = HoldingHub()
    aborted = None
    t0 = time.monotonic()

    async def main():
        try:
            return await run_team(hub, model, n, episodes, seed, run_id, on_event, settings, node)
        finally:
            for t in tasks:
                t.cancel()

    events: list[dict] = []
    try:
        _, _, team = asyncio.run(main())
        events = team.events
    except EpisodeTimeout as exc:
        aborted = str(exc)
    wall = time.monotonic() - t0
    records = json.loads((run_dir / "results.json").read_text()) if (run_dir / "results.json").exists() else []
    written = sum(1 for e in range(episodes) if (run_dir / f"episode_{e:04d}.json").exists())
    return {
        "run_dir": run_dir,
        "records": records,
        "events": events,
        "cuts": cuts,
        "aborted": aborted,
        "wall_s": wall,
        "written": written,
        "run_id": run_id,
    }


def rejoin_times(events: list[dict], cuts: list[dict], records: list[dict]) -> tuple[list[float], int, int]:
    """Per healed cut and per defender in it that the world had lost during the cut and
    not readmitted before the heal: wall s from the heal to its readmission. Also how many
    of those were never back, and how many were not named by the first decision after
    their readmission (0 expected)."""
    times, never, not_named = [], 0, 0
    end = max((ev["loop_time"] for ev in events), default=0.0)
    for c in cuts:
        h = c.get("healed_at")
        if h is None or h > end:
            continue
        for i in c["subset"]:
            mine = [
                ev for ev in events if ev.get("defender") == i and ev["event"] in ("defender_lost", "defender_rejoined")
            ]
            before = [ev for ev in mine if ev["loop_time"] <= h]
            if not before or before[-1]["event"] != "defender_lost":
                continue  # not out at the heal
            back = [ev for ev in mine if ev["loop_time"] > h and ev["event"] == "defender_rejoined"]
            if not back:
                never += 1
                continue
            times.append(back[0]["loop_time"] - h)
            rec = records[back[0]["episode"]] if back[0]["episode"] < len(records) else None
            later = [d for d in rec["decision_log"] if d["tick"] > back[0]["tick"]] if rec else []
            if not later and rec and back[0]["episode"] + 1 < len(records):
                later = records[back[0]["episode"] + 1]["decision_log"]
            if later and i not in later[0]["alive"]:
                not_named += 1
    return times, never, not_named


def partition_main(args) -> int:
    import logging

    model = str(resolve_model_path("partial", args.model).resolve())
    episodes = args.episodes if args.episodes_given else 200
    args.out.mkdir(parents=True, exist_ok=True)
    log_file = args.out / f"partition-soak-{os.getpid()}.log"
    logging.basicConfig(level=logging.INFO, filename=str(log_file))  # the nodes' warnings: one per cut and loss
    print(
        f"soak, partition profile: {episodes} lock-step episodes, 5 defenders on the in-memory bus, random cuts "
        f"of random subsets for 0.2-5 s (both ways or one way); seed {args.seed}",
        flush=True,
    )
    r = partition_soak(args.out, episodes, args.seed, model)
    recs = r["records"]
    done = sum(1 for x in recs if x["ended"] and not x.get("aborted"))
    long = [(x["episode"], round(x["wall_s"], 2)) for x in recs if x["wall_s"] > args.hang_s]
    hangs = len(long) + (1 if r["aborted"] else 0)
    print(
        f"episodes completed: {done} of {episodes} in {r['wall_s']:.0f} s; records written: {r['written']}; "
        f"hangs: {hangs} (aborted: {r['aborted'] or 'no'}; episodes over {args.hang_s:g} s: {long or 'none'}; "
        f"max episode {max((x['wall_s'] for x in recs), default=0):.2f} s)"
    )
    modes: dict = {}
    for c in r["cuts"]:
        modes[c["mode"]] = modes.get(c["mode"], 0) + 1
    spans, last_loss = 0, {}
    for ev in (ev for x in recs for ev in x.get("team_events", [])):  # in the order they happened
        if ev["event"] == "lost":
            last_loss[ev["defender"]] = ev["episode"]
        elif ev["defender"] in last_loss and ev["episode"] > last_loss[ev["defender"]]:
            spans += 1  # readmitted in a later episode than it was lost in
    lengths = [c["length_s"] for c in r["cuts"]] or [0.0]
    print(f"cuts: {len(r['cuts'])} ({json.dumps(modes)}), lengths {min(lengths):.2f}-{max(lengths):.2f} s")
    why: dict = {}
    for x in recs:
        for ev in x.get("team_events", []):
            if ev["event"] == "lost":
                k = ev.get("why", "?").split(" of ")[0]
                why[k] = why.get(k, 0) + 1
    print(
        f"losses by reason: {json.dumps(dict(sorted(why.items())))}; readmissions: "
        f"{sum(1 for x in recs for ev in x.get('team_events', []) if ev['event'] == 'rejoined')} "
        f"({spans} of them in a later episode than the loss)"
    )
    times, never, not_named = rejoin_times(r["events"], r["cuts"], recs)
    ts = sorted(times)
    if ts:
        print(
            f"rejoin after a heal: {len(ts)} readmissions, median {ts[len(ts) // 2]:.3f} s, 90th percentile "
            f"{ts[int(0.9 * (len(ts) - 1))]:.3f} s, max {ts[-1]:.3f} s; never back: {never}; "
            f"not in the first decision after it: {not_named}"
        )
    ok = hangs == 0 and done == episodes and r["written"] == episodes and never == 0 and not_named == 0
    print(f"soak (partition) {'PASSED' if ok else 'FAILED'}; run directory {r['run_dir']}; log {log_file}")
    return 0 if ok else 1


def _add(into: dict, counts: dict) -> None:
    for k, v in counts.items():
        into[k] = into.get(k, 0) + v


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--profile",
        choices=("faults", "partition"),
        default="faults",
        help="faults: Zenoh, loss, restarts, a flooder; partition: random cuts (module doc)",
    )
    ap.add_argument("--episodes", type=int, default=None, help="default 1000 (faults), 200 (partition)")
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
    args.episodes_given = args.episodes is not None
    if args.profile == "partition":
        return partition_main(args)
    args.episodes = args.episodes or 1000
    model = str(resolve_model_path("partial", args.model).resolve())
    print(
        f"soak: {args.episodes} lock-step episodes, 5 defenders, loss 0.1, delay 0..1 round, a restart every "
        f"{args.restart_every} episodes, an outside flooder; seed {args.seed}",
        flush=True,
    )
    r = soak(args.out, args.episodes, args.restart_every, args.seed, model, flood=not args.no_flood)
    recs, config = r["records"], r["config"]
    long = [(x["episode"], round(x["wall_s"], 2)) for x in recs if x["wall_s"] > args.hang_s]
    hangs = len(long) + (0 if r["world_rc"] == 0 else 1)
    print(
        f"episodes completed: {sum(x['ended'] for x in recs)} of {args.episodes} in {r['wall_s']:.0f} s; world exit "
        f"code {r['world_rc']}; hangs: {hangs} (episodes over {args.hang_s:g} s: {long or 'none'}; max episode "
        f"{max((x['wall_s'] for x in recs), default=0):.2f} s)"
    )
    world_rej: dict = {}
    for x in recs:
        _add(world_rej, x.get("garbage_by_reason", {}))
        _add(world_rej, x.get("rejected_by_reason", {}))
    print(f"world: messages rejected by reason: {json.dumps(dict(sorted(world_rej.items())))}")
    defs: dict = {}
    for i, s in sorted(r["defender_stats"].items()):
        _add(defs, s.get("invalid_by_reason", {}))
        _add(defs, s.get("rejected_by_reason", {}))
    print(
        f"defenders (the {len(r['defender_stats'])} processes alive at the end): messages rejected by reason: "
        f"{json.dumps(dict(sorted(defs.items())))}"
    )
    flood = r["flooder_log"].read_text().strip().splitlines() if r["flooder_log"].exists() else []
    print(f"flooder sent: {flood[-1] if flood else '?'}")
    team = team_report(recs, config.world.n_defenders)
    print(
        f"team: {team['start']} at the start, {team['end']} at the end; {len(team['losses'])} losses, "
        f"{len(team['rejoins'])} rejoins; restarts done: {len(r['restarts'])}"
    )
    for a, b in zip(team["losses"], team["rejoins"] + [None] * len(team["losses"])):
        print(
            f"    lost d{a['defender']} ep {a['episode']} t={a['time_s']:g} s"
            + (f"; back ep {b['episode']} t={b['time_s']:g} s" if b else "; never back")
        )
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
    print(
        f"equal to the clean in-process run: {equal} of the {len(whole)} episodes the whole team played "
        f"(differ: {differ or 'none'}); {len(recs) - len(whole)} episodes had a loss or rejoin"
    )
    ok = hangs == 0 and not differ and len(recs) == args.episodes
    print(f"soak {'PASSED' if ok else 'FAILED'}; run directory {r['run_dir']}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
