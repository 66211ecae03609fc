"""Benchmark of the Zenoh swarm: episode wall time, one CBBA round, and the largest team on 2 cores.

Feeds the rows of docs/benchmarks.md, "Swarm": (a) the 5-defender episode against
in-process, authentication, round 0 and start-up; (b) the CBBA round against a round trip
and the message pattern alone; (c) the teams of 10 to 100, joining and peak RSS. Prints
medians of several runs (these machines are noisy):

(a) wall s per episode of a 5-defender lock-step swarm (``experiments.swarm.launch``; from
    the world's ``EpisodeStart`` to its last tick, so process start-up and join are
    excluded and reported separately) against the same episodes in-process
    (``experiments.inprocess.run_episode``). Target: ratio <= 3, read on the median of the
    paired ratios: each launch against the in-process episodes run right after it (this
    machine's speed drifts within minutes, up to 2x in a session: a ratio of neighbours in
    time carries less of it than one of medians gathered minutes apart, which is printed
    too, over every in-process run). The same swarm with
    ``--no-authenticate`` (launches interleaved) gives the cost of sealing and opening
    every message (``protocol.auth``). Target: at most 10 % of the episode wall time.
(b) one CBBA round over Zenoh (``round_walls``: from the end of round r - 1, when the last
    defender finished its consensus, to that of round r, rounds r >= 1, the defenders
    pacing the rounds themselves; round 0, from the first defender taking the decision's
    Observation, also holds the observation exchange and is shown apart) against a bare
    pub/sub round trip between two processes on loopback with ``ZenohBus`` (peer mode, the
    swarm's settings): the mean round to the mean round trip and the median to the median
    (the mean is immune to the bursts of pipelined rounds, the median to the host's
    occasional stall of 20-100 ms). Target: ratio <= 5, read as in (a) on the median of
    the paired ratios: each launch's rounds against a round trip measured right after it
    (the pooled ratios are printed too). The same message pattern without
    any computation is shown for scale.
(c) the largest team that completes lock-step episodes on this machine: N = 10, 20, 30,
    36, 40, 50, 70, 100 (``--teams``); a team larger than the paper's 36 segments gets the
    smallest circle that holds it, ``--segments N``, each defender in its own segment); wall
    s per episode against the same episodes in-process (run just before and just after
    the swarm, pooled, so the machine's drift weighs on both sides; teams up to
    ``SMALL_TEAM`` play 3 episodes, 5 without ``--quick``, in 3 launches, each also set
    against the in-process run right after it: ``team_launches``), join time (launch until every
    defender joined) in total and per defender, peak RSS per process. Every setting is ``dpdp swarm``'s default (timeouts and
    link lease grow with the team; teams over ``experiments.swarm.MESH_MAX_DEFENDERS`` run
    in client mode through a router the launcher starts); ``--client`` runs every team so.

On a busy host the swarm's ratios grow more than the in-process times do, so read a ratio
with the in-process times printed beside it.

Uses experiments/models/mlc_sefron_partial.npz if present, else a tiny MLC-SEFRON trained
in a temp dir with the recipe of tests/swarm/conftest.py (one epoch on 40 expert scenarios).

    python benchmarks/bench_swarm.py [--quick] [--repeats K] [--teams 10,20,...] [--teams-only] [--client]
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import os
import statistics
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

# this checkout's code, also when another one is the installed (editable) one, and
# ``benchmarks`` importable when run as a script
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from dpdp.agents.defender_core import DefenderSettings  # noqa: E402
from dpdp.agents.mlc_sefron import MLCSefron  # noqa: E402
from dpdp.experiments import swarm  # noqa: E402
from dpdp.experiments.artifacts import default_model_path  # noqa: E402
from dpdp.experiments.commands import _flags  # noqa: E402
from dpdp.experiments.commands import swarm as swarm_command  # noqa: E402
from dpdp.experiments.inprocess import run_episode  # noqa: E402
from dpdp.worldsim.params import WorldParams  # noqa: E402
from dpdp.worldsim.scenario import episode_scenario  # noqa: E402
from dpdp.worldsim.world_core import EpisodeConfig  # noqa: E402

REPO = Path(__file__).resolve().parent.parent


# ---------------------------------------------------------------------------- model


def tiny_model(directory: Path) -> str:
    """A one-epoch, calibrated partial-observation MLC-SEFRON (the tests/swarm/conftest.py recipe)."""
    from dpdp.agents.sefron import SefronParams
    from dpdp.experiments.dataset import DatasetConfig, generate_dataset

    ds = generate_dataset(DatasetConfig(n_scenarios=40, n_train=200, seed=12345), ("partial",))["partial"]
    m = MLCSefron(dataclasses.replace(SefronParams(), epochs=1)).fit(ds.X_train, ds.Y_train)
    m.calibrate(ds.X_train, ds.Y_train)
    path = directory / "tiny_partial.npz"
    m.save(path, {"observation_mode": "partial"})
    return str(path)


# ---------------------------------------------------------------------------- peak RSS of our children


class RssSampler:
    """Polls /proc every ``period`` s for this process's children; keeps each one's VmHWM (peak RSS)."""

    def __init__(self, period: float = 0.1) -> None:
        self.period, self.peak_kb = period, {}
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> "RssSampler":
        self._th.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._th.join()

    def _run(self) -> None:
        me = str(os.getpid())
        while not self._stop.wait(self.period):
            for d in os.listdir("/proc"):
                if not d.isdigit():
                    continue
                try:
                    with open(f"/proc/{d}/stat") as fh:
                        ppid = fh.read().rsplit(")", 1)[1].split()[1]
                    if ppid != me:
                        continue
                    with open(f"/proc/{d}/status") as fh:
                        for line in fh:
                            if line.startswith("VmHWM:"):
                                kb = int(line.split()[1])
                                self.peak_kb[d] = max(kb, self.peak_kb.get(d, 0))
                except (OSError, IndexError, ValueError):
                    continue


# ---------------------------------------------------------------------------- runs

#: Teams up to this size play more episodes in (c): they are cheap, and one episode of a
#: small team against one in-process episode swung by 2x between runs on 2 cores.
SMALL_TEAM = 20


def team_launches(n: int) -> int:
    """Swarm launches of a team of n in (c): a small team's launch is short, and one launch
    against its neighbours in time can carry a swing of the machine (a team of 10 once
    met an in-process run of 0.164 s just before it and of 0.281 s just after), so small
    teams play three, each set against the in-process run right after it."""
    return 3 if n <= SMALL_TEAM else 1


def team_episodes(n: int, quick: bool) -> int:
    """Episodes of a team of n in (c)."""
    if n <= SMALL_TEAM:
        return 3 if quick else 5
    return 1 if quick else 2


def segments_for(n: int) -> int:
    """The circle of a team of n: the paper's 36 segments, or the smallest that holds the team."""
    return max(WorldParams().n_segments, n)


def launch(model: str, out: Path, n: int, episodes: int, seed: int, *extra: str) -> dict:
    p = argparse.ArgumentParser()
    swarm_command.add_arguments(p)
    args = p.parse_args(
        [
            "--model",
            model,
            "--out",
            str(out),
            "--defenders",
            str(n),
            "--episodes",
            str(episodes),
            "--segments",
            str(segments_for(n)),
            "--seed",
            str(seed),
            "--quiet",
            *extra,
        ]
    )
    return swarm.launch(_flags.run_config_from_args(args), args.out, args.port, tuple(args.connect))


def round_walls(run_dir: Path) -> tuple[list[float], list[float]]:
    """Wall s of the CBBA rounds of a swarm run, from its defenders' ``round_ends``
    (``agents.node.NodeStats``; one clock for every process of the machine): round r of a
    decision ends when the last defender finished its consensus; a round r >= 1 lasts from
    the end of round r - 1 to its own, round 0 from the first defender taking the
    decision's Observation. Only the rounds the world used (the episode files'
    ``decisions``); returns (rounds >= 1, rounds 0)."""
    ends: dict[tuple[int, int, int], float] = {}
    for f in sorted(run_dir.glob("defender_*.json")):
        for e, t, r, m in json.loads(f.read_text())["round_ends"]:
            k = (e, t, r)
            ends[k] = min(ends.get(k, m), m) if r < 0 else max(ends.get(k, m), m)
    later, first = [], []
    for f in sorted(run_dir.glob("episode_*.json")):
        rec = json.loads(f.read_text())
        e = rec["episode"]
        for t, n in rec["decisions"]:
            times = [ends.get((e, t, r)) for r in range(-1, n)]
            if None in times:
                continue  # a defender lost its stats (or was lost): not a clean measurement
            first.append(times[1] - times[0])
            later += [b - a for a, b in zip(times[1:], times[2:])]
    return later, first


def inprocess_walls(model: str, n: int, episodes: int, seed: int) -> tuple[list[float], list[str]]:
    m = MLCSefron.load(model)
    walls, digests = [], []
    world = WorldParams(n_segments=segments_for(n)).for_team(n)
    for e, sc in enumerate(episode_scenario(world, seed, k) for k in range(episodes)):
        t = time.perf_counter()
        r = run_episode(sc, m, EpisodeConfig(run_id="bench", seed=seed, episode=e), DefenderSettings(zones=15))
        walls.append(time.perf_counter() - t)
        digests.append(r.record.digest())
    return walls, digests


def fmt(xs: list[float], unit: str = "s", scale: float = 1.0, nd: int = 3) -> str:
    return ", ".join(f"{x * scale:.{nd}f}" for x in xs) + f" {unit}"


# ---------------------------------------------------------------------------- (b) bare round trip


async def _echo(endpoint: str, prefix: str) -> None:
    from dpdp.protocol.transport import ZenohConfig
    from dpdp.protocol.zenoh_bus import ZenohBus

    async with ZenohBus(ZenohConfig(listen=("tcp/127.0.0.1:0",), connect=(endpoint,))) as bus:
        sub = await bus.subscribe(f"{prefix}/ping")
        await bus.declare_liveliness(f"{prefix}/alive/echo")
        async for _key, payload in sub:
            if payload == b"stop":
                return
            bus.publish(f"{prefix}/pong", payload)


async def _ping(n: int, prefix: str) -> list[float]:
    from dpdp.protocol.transport import ZenohConfig
    from dpdp.protocol.zenoh_bus import ZenohBus

    port = swarm.free_port()
    ep = f"tcp/127.0.0.1:{port}"
    async with ZenohBus(ZenohConfig(listen=(ep,))) as bus:
        pongs = await bus.subscribe(f"{prefix}/pong")
        live = await bus.liveliness_events(f"{prefix}/alive/*")
        child = subprocess.Popen(
            [sys.executable, __file__, "--echo", ep, prefix], cwd=str(REPO), stdin=subprocess.DEVNULL, process_group=0
        )
        try:
            await asyncio.wait_for(live.get(), 30)
            payload = bytes(213)  # about the size of a Bids message
            while True:  # a put before the echo's subscription is routed is lost: retry the first
                bus.publish(f"{prefix}/ping", payload)
                try:
                    await asyncio.wait_for(pongs.get(), 0.5)
                    break
                except TimeoutError:
                    continue
            rtts = []
            for _ in range(n):
                t = time.perf_counter()
                bus.publish(f"{prefix}/ping", payload)
                await asyncio.wait_for(pongs.get(), 5)
                rtts.append(time.perf_counter() - t)
                await asyncio.sleep(0.001)
            bus.publish(f"{prefix}/ping", b"stop")
            child.wait(10)
            return rtts
        finally:
            if child.poll() is None:
                child.kill()
                child.wait(5)


def bare_rtt(n: int) -> list[float]:
    return asyncio.run(_ping(n, f"bench-rtt-{os.getpid()}"))


# (b') the CBBA round's message pattern with no computation, as the defenders pace rounds
# (docs/protocol.md §6.2): on "go" every node broadcasts round 0 to its peers; a node that
# has heard the n-1 others' round k notes the time (time.monotonic, one clock for every
# process of the machine) and broadcasts round k + 1 at once; after the auction's last
# round it sends its times to the coordinator in one "done" (as a defender reports only
# the quiet rounds at the end; n + 1 processes). One round: the time between two
# completions (round k ends when the last node finished it), as ``round_walls`` measures
# the swarm's.


async def _mesh_node(endpoint: str, prefix: str, me: int, n: int) -> None:
    from dpdp.protocol.edge import Inbox, Listen, run_node
    from dpdp.protocol.transport import ZenohConfig
    from dpdp.protocol.zenoh_bus import ZenohBus

    async def body(inbox: Inbox) -> None:
        heard: dict[int, set[int]] = {}  # round (numbered across auctions) -> peers heard
        playing = -1  # the round this node broadcast last
        last = -1  # the auction's last round
        times: list[float] = []  # when this node finished each round of the auction

        async def play(k: int) -> None:
            nonlocal playing
            playing = k
            bus.publish(f"{prefix}/peer/{me}", k.to_bytes(8, "little") + me.to_bytes(8, "little") + bytes(197))

        while True:
            _tag, (key, payload) = await inbox.get()
            if payload == b"stop":
                return
            k, other = int.from_bytes(payload[:8], "little"), int.from_bytes(payload[8:16], "little")
            if key.endswith("/go"):  # rounds k .. other - 1
                last, times = other - 1, []
                await play(k)
            elif other != me:
                heard.setdefault(k, set()).add(other)
            while playing >= 0 and len(heard.get(playing, ())) == n - 1:
                times.append(time.monotonic())
                heard.pop(playing)
                if playing >= last:
                    bus.publish(f"{prefix}/done/{me}", struct.pack(f"<{len(times)}d", *times))
                    playing = -1
                    break
                await play(playing + 1)

    async with ZenohBus(ZenohConfig(listen=("tcp/127.0.0.1:0",), connect=(endpoint,))) as bus:
        await run_node(
            bus, [Listen("data", f"{prefix}/go"), Listen("data", f"{prefix}/peer/*")], f"{prefix}/alive/{me}", body
        )


async def _mesh_rounds(n: int, rounds: int, prefix: str) -> list[float]:
    from dpdp.protocol.transport import ZenohConfig
    from dpdp.protocol.zenoh_bus import ZenohBus

    ep = f"tcp/127.0.0.1:{swarm.free_port()}"
    async with ZenohBus(ZenohConfig(listen=(ep,))) as bus:
        done = await bus.subscribe(f"{prefix}/done/*")
        live = await bus.liveliness_events(f"{prefix}/alive/*")
        kids = [
            subprocess.Popen(
                [sys.executable, __file__, "--mesh-node", ep, prefix, str(i), str(n)],
                cwd=str(REPO),
                stdin=subprocess.DEVNULL,
                process_group=0,
            )
            for i in range(n)
        ]
        try:
            seen: set[str] = set()
            while len(seen) < n:
                seen.add((await asyncio.wait_for(live.get(), 60))[0])
            await asyncio.sleep(1.0)  # let gossip finish the peer mesh

            base = 0

            async def auction(k_rounds: int, timeout: float) -> list[float]:
                """Completion times (time.monotonic) of the next k_rounds rounds: the latest node's."""
                nonlocal base
                first, base = base, base + k_rounds
                bus.publish(f"{prefix}/go", first.to_bytes(8, "little") + base.to_bytes(8, "little") + bytes(197))
                reports: list[tuple[float, ...]] = []
                while len(reports) < n:
                    _key, payload = await asyncio.wait_for(done.get(), timeout)
                    if len(payload) == 8 * k_rounds:
                        reports.append(struct.unpack(f"<{k_rounds}d", payload))
                return [max(r[k] for r in reports) for k in range(k_rounds)]

            while True:  # warm-up until an auction completes (a put before routing is lost)
                try:
                    await auction(3, 1.0)
                    break
                except TimeoutError:
                    await asyncio.sleep(0.2)
            out = []
            per = 10  # rounds per auction, as in a decision of the swarm
            while len(out) < rounds:
                ends = await auction(per, 5.0)
                out += [b - a for a, b in zip(ends, ends[1:])]
                await asyncio.sleep(0.005)
            bus.publish(f"{prefix}/go", b"stop")
            bus.publish(f"{prefix}/peer/stop", b"stop")
            for k in kids:
                k.wait(10)
            return out
        finally:
            for k in kids:
                if k.poll() is None:
                    k.kill()
                    k.wait(5)


def mesh_rounds(n: int, rounds: int) -> list[float]:
    return asyncio.run(_mesh_rounds(n, rounds, f"bench-mesh-{os.getpid()}"))


# ---------------------------------------------------------------------------- main


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer episodes and runs; teams N = 10, 20 only")
    ap.add_argument("--repeats", type=int, default=0, help="swarm launches for (a)/(b) (default 3, quick 2)")
    ap.add_argument(
        "--teams", help="team sizes of (c), comma-separated (default 10,20,30,36,40,50,70,100; quick 10,20)"
    )
    ap.add_argument("--teams-only", action="store_true", help="run (c) only")
    ap.add_argument(
        "--client",
        action="store_true",
        help="(c) every team in client mode through the launcher's router (default: teams over 50 only)",
    )
    ap.add_argument("--echo", nargs=2, metavar=("ENDPOINT", "PREFIX"), help=argparse.SUPPRESS)
    ap.add_argument("--mesh-node", nargs=4, metavar=("ENDPOINT", "PREFIX", "ID", "N"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.echo:
        asyncio.run(_echo(*args.echo))
        return
    if args.mesh_node:
        ep, prefix, me, n = args.mesh_node
        asyncio.run(_mesh_node(ep, prefix, int(me), int(n)))
        return
    repeats = args.repeats or (2 if args.quick else 3)
    episodes = 3 if args.quick else 5
    teams = (
        [int(v) for v in args.teams.split(",")]
        if args.teams
        else [10, 20]
        if args.quick
        else [10, 20, 30, 36, 40, 50, 70, 100]
    )
    seed = 11
    with tempfile.TemporaryDirectory(prefix="bench_swarm_") as tmp:
        tmpd = Path(tmp)
        shipped = default_model_path("partial")
        model = str(shipped) if shipped.exists() else tiny_model(tmpd)
        print(
            f"model: {model if shipped.exists() else 'tiny (conftest recipe, trained in a temp dir)'}; "
            f"{os.cpu_count()} cores; {repeats} swarm launches x {episodes} episodes, seed {seed}"
        )

        if not args.teams_only:
            # (a) episodes, swarm vs in-process
            sw_med, startups, rounds, rounds0, ok, plain_med = [], [], [], [], True, []
            ip_med, ip_next, rtt_runs, round_pairs = [], [], [], []
            ref_digests = inprocess_walls(model, 5, episodes, seed)[1]
            for k in range(repeats):  # sealed and unsealed launches back to back, their order alternating
                pair = {}
                for sealed in (True, False) if k % 2 else (False, True):
                    pair[sealed] = launch(
                        model, tmpd / "a", 5, episodes, seed, *(() if sealed else ("--no-authenticate",))
                    )
                    ok &= pair[sealed]["record_digests"] == ref_digests
                plain, s = pair[False], pair[True]
                plain_med.append(statistics.median(plain["episode_wall_s"]))
                sw_med.append(statistics.median(s["episode_wall_s"]))
                startups.append(s["join_s"])
                later, first = round_walls(Path(s["out"]))
                rounds += later
                rounds0 += first
                # the launch's neighbours in time: the same episodes in-process, and (b)'s bare round trip
                ip_walls, ip_digests = inprocess_walls(model, 5, episodes, seed)
                ok &= s["record_digests"] == ip_digests
                ip_next.append(statistics.median(ip_walls))
                rtt_runs.append(bare_rtt(300 if args.quick else 1000))
                if later:
                    round_pairs.append(
                        (
                            statistics.fmean(later) / statistics.fmean(rtt_runs[-1]),
                            statistics.median(later) / statistics.median(rtt_runs[-1]),
                        )
                    )
            for _ in range(repeats):
                ip_med.append(statistics.median(inprocess_walls(model, 5, episodes, seed)[0]))
            ip_med += ip_next
            a_sw, a_ip = statistics.median(sw_med), statistics.median(ip_med)
            a_pairs = [a / b for a, b in zip(sw_med, ip_next)]
            print(
                f"(a) 5 defenders, lock-step, per episode: swarm median {a_sw:.3f} s (launch medians "
                f"{fmt(sw_med)}), in-process median {a_ip:.3f} s ({fmt(ip_med)}); ratio of the medians "
                f"{a_sw / a_ip:.2f}x; record digests equal: {ok}"
            )
            print(
                f"    each launch against the in-process episodes run right after it: "
                f"{', '.join(f'{x:.2f}x' for x in a_pairs)}; median {statistics.median(a_pairs):.2f}x "
                f"(target <= 3x)"
            )
            a_plain = statistics.median(plain_med)
            pairs = [a / b for a, b in zip(sw_med, plain_med)]
            print(
                f"    authentication: unauthenticated swarm median {a_plain:.3f} s ({fmt(plain_med)}); sealed "
                f"{a_sw:.3f} s: overhead {100 * (a_sw / a_plain - 1):+.1f} % of the medians, median of the "
                f"{len(pairs)} back-to-back pairs {100 * (statistics.median(pairs) - 1):+.1f} % (target <= 10 %)"
            )
            print(
                f"    start-up (launch -> every defender joined): median {statistics.median(startups):.2f} s "
                f"({fmt(startups, nd=2)})"
            )

            # (b) one CBBA round vs a bare round trip
            rtt = statistics.median([statistics.median(r) for r in rtt_runs])
            allr = sorted(x for r in rtt_runs for x in r)
            rtt_mean = statistics.fmean(allr)
            # rounds are pipelined (a defender may be one round ahead), so completions can come
            # in bursts: the mean of all rounds >= 1 is the figure that burst cannot bias; the
            # median is the one a stall of the host (now and then a round of 20-100 ms, the
            # processes of one core held up at once) cannot. Each is set against the round
            # trip's statistic of the same kind.
            rnd, rnd_med = statistics.fmean(rounds), statistics.median(rounds)
            print(
                f"(b) bare ZenohBus pub/sub round trip, 2 processes, loopback, peer mode: median {rtt * 1e3:.3f} ms "
                f"(run medians {fmt([statistics.median(r) for r in rtt_runs], 'ms', 1e3)}; mean "
                f"{rtt_mean * 1e3:.3f} ms, p90 {allr[int(0.9 * len(allr))] * 1e3:.3f} ms)"
            )
            print(
                f"    one CBBA round in the 5-defender swarm (end of round r-1 -> of round r, the last defender's, "
                f"rounds >= 1, n = {len(rounds)}): "
                f"mean {rnd * 1e3:.3f} ms, median {rnd_med * 1e3:.3f} ms, p90 "
                f"{sorted(rounds)[int(0.9 * len(rounds))] * 1e3:.3f} ms, max {max(rounds) * 1e3:.1f} ms; "
                f"to the round trip: means {rnd / rtt_mean:.2f}x, medians {rnd_med / rtt:.2f}x"
            )
            if round_pairs:
                print(
                    f"    each launch's rounds against the round trip measured right after it: means "
                    f"{', '.join(f'{m:.2f}x' for m, _ in round_pairs)}, median "
                    f"{statistics.median(m for m, _ in round_pairs):.2f}x; medians "
                    f"{', '.join(f'{m:.2f}x' for _, m in round_pairs)}, median "
                    f"{statistics.median(m for _, m in round_pairs):.2f}x (target <= 5x)"
                )
            mesh = [statistics.fmean(mesh_rounds(5, 100 if args.quick else 300)) for _ in range(repeats)]
            print(
                f"    the round's message pattern without computation (5 processes pace rounds: each "
                f"broadcasts, waits for the 4 others and goes on; a 6th collects the times): mean, median of runs "
                f"{statistics.median(mesh) * 1e3:.3f} ms (runs {fmt(mesh, 'ms', 1e3)}; "
                f"{statistics.median(mesh) / rtt:.2f}x the round trip's median); mean CBBA round / this = "
                f"{rnd / statistics.median(mesh):.2f}x"
            )
            print(
                f"    round 0 (first observation taken -> last consensus of round 0: shared observations and "
                f"first bids, n = {len(rounds0)}): median "
                f"{statistics.median(rounds0) * 1e3:.3f} ms"
            )

        # (c) largest team
        via = ("--mode", "client") if args.client else ()
        how = (
            "client mode through the launcher's router"
            if args.client
            else f"peer mode up to {swarm.MESH_MAX_DEFENDERS}, then client mode through the launcher's router"
        )
        print(
            f"(c) team size on this machine (lock-step, {how}, every setting dpdp swarm's default, "
            f"{team_episodes(SMALL_TEAM, args.quick)} episodes each up to {SMALL_TEAM} defenders, "
            f"{team_episodes(SMALL_TEAM + 1, args.quick)} above; the in-process reference run just before and "
            f"just after the swarm, its episodes pooled; teams up to {SMALL_TEAM} in {team_launches(SMALL_TEAM)} "
            f"launches, the first one's figures shown, each launch also against the in-process run right after "
            f"it):"
        )
        for n in teams:
            e = team_episodes(n, args.quick)
            before = inprocess_walls(model, n, e, seed)[0]
            t0 = time.monotonic()
            more = []  # a small team's further launches: (swarm median, in-process median right after)
            try:
                with RssSampler() as rss:
                    s = launch(model, tmpd / "c", n, e, seed, *via)
                after, ip_digests = inprocess_walls(model, n, e, seed)
                for _ in range(team_launches(n) - 1):
                    extra = launch(model, tmpd / "c", n, e, seed, *via)
                    walls, digests = inprocess_walls(model, n, e, seed)
                    more.append(
                        (
                            statistics.median(extra["episode_wall_s"]),
                            statistics.median(walls),
                            extra["record_digests"] == digests,
                        )
                    )
            except (swarm.SwarmError, OSError) as exc:
                print(
                    f"    N = {n} ({segments_for(n)} segments): FAILED after {time.monotonic() - t0:.1f} s: {str(exc)[:300]}"
                )
                continue
            ip = statistics.median(before + after)
            resent = sum((st or {}).get("resent", 0) for st in s["defender_stats"].values())
            peaks = sorted(rss.peak_kb.values())
            mb = [x / 1024 for x in peaks]
            ep = statistics.median(s["episode_wall_s"])
            paired = ""
            if more:
                ratios = [ep / statistics.median(after)] + [a / b for a, b, _ in more]
                paired = (
                    f"; {len(ratios)} launches, each against the in-process episodes right after it: "
                    f"{', '.join(f'{x:.1f}x' for x in ratios)}, median {statistics.median(ratios):.1f}x "
                    f"(the later launches' digests equal too: {all(ok for _, _, ok in more)})"
                )
            print(
                f"    N = {n} ({segments_for(n)} segments, {s['topology']}): completed {s['episodes']}/{e} episodes, "
                f"all defenders exit 0: {all(c == 0 for c in s['defender_exit_codes'].values())}; defenders lost "
                f"{len(s['team']['losses'])}, resends {resent}; record digests equal the in-process run: "
                f"{s['record_digests'] == ip_digests}; per episode {ep:.3f} s "
                f"(in-process {ip:.3f} s: {statistics.median(before):.3f} before, {statistics.median(after):.3f} "
                f"after; ratio {ep / ip:.1f}x{paired}); join {s['join_s']:.2f} s "
                f"({s['join_s'] / n * 1e3:.0f} ms per defender); total "
                f"{s['total_wall_s']:.1f} s; peak RSS per process median {statistics.median(mb):.0f} MB, "
                f"max {max(mb):.0f} MB ({len(mb)} processes sampled)"
            )


if __name__ == "__main__":
    main()
