"""Benchmark: what a defender's peer deliveries cost in CPU, warm and after a wake-up.

Launches ``dpdp swarm`` (lock-step, the launcher's defaults) with a probe in every defender
process: a ``sitecustomize`` module on ``PYTHONPATH`` (written to a temporary folder) that
wraps ``agents.node._Defender.direct``, the handler of a peer message on Zenoh's callback
thread (teams up to ``agents.node.DIRECT_MAX_TEAM``), and records for every call its thread
CPU time (``time.thread_time_ns``), its wall time, the time since the thread's previous
delivery ended and whether it published: the delivery that completes a round (consensus,
the next round's bundle, ``bids`` sealed and put) or, in round 0, the last shared
observation, which starts the auction (printed as "completes a round" too). Prints, per kind and per gap class:
the deliveries per defender and episode, their CPU median and mean, and their share of all
deliveries' CPU. A delivery "after a wake-up" follows a gap of more than 1 ms, in which the
thread slept and the other processes ran on its core; deliveries within 20 us of the last
one came in the same burst (Zenoh hands a burst to the thread back to back).

The probe costs four clock reads per delivery; the run's results are the swarm's own
(its digests are checked by ``bench_swarm.py``, not here). Any ``sitecustomize`` of the
environment is shadowed for the launch.

    python benchmarks/bench_wakeups.py [--defenders 10] [--episodes 8] [--seed 11]
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from dpdp.agents.node import DIRECT_MAX_TEAM  # noqa: E402

#: The probe each defender imports at start-up (``sitecustomize``): it waits for
#: ``agents.node`` and ``protocol.zenoh_bus`` to be imported, wraps ``direct`` and
#: ``publish``, and dumps [start ns, wall ns, CPU ns, puts] per delivery at exit.
PROBE = '''
import os, sys
if os.environ.get("DPDP_WAKEUP_PROBE") and "defender" in sys.argv:
    import atexit, json, threading, time
    rows, puts = [], [0]
    def _install():
        import dpdp.agents.node as node, dpdp.protocol.zenoh_bus as zb
        publish, direct = zb.ZenohBus.publish, node._Defender.direct
        def counted(self, key, payload):
            puts[0] += 1
            return publish(self, key, payload)
        def probed(self, item):
            p0, c0, w0 = puts[0], time.thread_time_ns(), time.perf_counter_ns()
            try:
                return direct(self, item)
            finally:
                rows.append((w0, time.perf_counter_ns() - w0, time.thread_time_ns() - c0, puts[0] - p0))
        zb.ZenohBus.publish, node._Defender.direct = counted, probed
    def _wait():
        while not (hasattr(sys.modules.get("dpdp.agents.node"), "run_defender")
                   and hasattr(sys.modules.get("dpdp.protocol.zenoh_bus"), "ZenohBus")):
            time.sleep(0.0005)
        _install()
    threading.Thread(target=_wait, daemon=True).start()
    atexit.register(lambda: json.dump(rows, open(f"{os.environ['DPDP_WAKEUP_PROBE']}.{os.getpid()}", "w")))
'''

GAPS = ((20e3, "< 20 us"), (100e3, "20-100 us"), (1e6, "0.1-1 ms"), (10e6, "1-10 ms"), (float("inf"), "> 10 ms"))


def gap_class(gap_ns: float) -> str:
    return next(name for limit, name in GAPS if gap_ns < limit)


def launch(defenders: int, episodes: int, seed: int, folder: Path) -> list[list[tuple[int, int, int, int]]]:
    """Run the probed swarm; one list of (start, wall, cpu, puts) per defender process."""
    (folder / "sitecustomize.py").write_text(PROBE)
    out = folder / "dumps" / "d"
    out.parent.mkdir()
    env = dict(os.environ, DPDP_WAKEUP_PROBE=str(out),
               PYTHONPATH=os.pathsep.join([str(folder), str(REPO), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    cmd = [sys.executable, "-m", "dpdp.experiments.cli", "swarm", "--defenders", str(defenders), "--episodes", str(episodes),
           "--seed", str(seed), "--quiet", "--out", str(folder / "runs")]
    done = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"dpdp swarm failed ({done.returncode}): {done.stderr.strip()[-400:]}")
    return [json.loads(Path(f).read_text()) for f in sorted(glob.glob(f"{out}.*"))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--defenders", type=int, default=10, help=f"team size, 2..{DIRECT_MAX_TEAM} (default 10)")
    ap.add_argument("--episodes", type=int, default=8, help="episodes (default 8)")
    ap.add_argument("--seed", type=int, default=11)
    args = ap.parse_args()
    if not 2 <= args.defenders <= DIRECT_MAX_TEAM:
        ap.error(f"--defenders must be 2..{DIRECT_MAX_TEAM}: a larger team's peer messages take the loop's way "
                 f"(agents.node.DIRECT_MAX_TEAM), which this probe does not see")
    if args.episodes < 1:
        ap.error("--episodes must be at least 1")
    with tempfile.TemporaryDirectory(prefix="bench-wakeups-") as tmp:
        per_process = launch(args.defenders, args.episodes, args.seed, Path(tmp))
    cells: dict[tuple[bool, str], list[int]] = {}
    for rows in per_process:
        prev_end = None
        for start, wall, cpu, puts in rows:
            if prev_end is not None:  # the first delivery of a process has no gap
                cells.setdefault((puts > 0, gap_class(start - prev_end)), []).append(cpu)
            prev_end = start + wall
    total = sum(sum(v) for v in cells.values())
    per = len(per_process) * args.episodes
    n_rounds = sum(len(v) for (pub, _), v in cells.items() if pub)
    woken = sum(len(v) for (pub, g), v in cells.items() if g in ("1-10 ms", "> 10 ms"))
    print(f"peer deliveries on Zenoh's callback thread, {len(per_process)} defenders x {args.episodes} episodes "
          f"(seed {args.seed}); CPU of the handling thread per delivery:")
    for pub in (False, True):
        for _, g in GAPS:
            cpu = cells.get((pub, g))
            if not cpu:
                continue
            kind = "completes a round" if pub else "stores a message "
            print(f"  {kind}  after a gap {g:>9s}: {len(cpu) / per:6.1f} per defender-episode, "
                  f"median {statistics.median(cpu) / 1e3:6.0f} us, mean {statistics.mean(cpu) / 1e3:6.0f} us, "
                  f"{100 * sum(cpu) / total:4.1f} % of the deliveries' CPU")
    print(f"  deliveries after a wake-up (gap > 1 ms) per round completed: {woken / max(n_rounds, 1):.2f}; "
          f"all deliveries' CPU {total / 1e9 / args.episodes:.3f} s per episode")


if __name__ == "__main__":
    main()
