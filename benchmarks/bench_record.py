"""Benchmark: what ``dpdp swarm --record`` costs a lock-step swarm episode.

Launches of ``dpdp swarm`` without ("off") and with ("on") ``--record`` (every process
records to a file of its own, the launcher merges them; needs ``dpdp[viewer]``) take
turns, pair after pair (these machines drift within minutes, so the two are compared
launch by launch). Each launch plays ``--episodes`` episodes of ``--defenders``
defenders (seed 11, the shipped partial model). Prints per variant the median over
launches of the median wall time per episode, the whole launch's wall time (start-up,
join, episodes, the recording written at the end and merged) and its CPU time (every
process), and the median of the launch-by-launch ratios on / off. Feeds the recording
row of docs/benchmarks.md, "Swarm".

    python benchmarks/bench_record.py [--pairs 6] [--episodes 3] [--defenders 5]
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def launch(on: bool, out: Path, run_id: str, episodes: int, defenders: int) -> dict:
    """One ``dpdp swarm`` launch; returns its summary with ``cpu_s`` (every process)."""
    record = ["--record", str(out / f"{run_id}.rrd")] if on else []
    cpu0 = _children_cpu_s()
    subprocess.run(
        [
            sys.executable,
            "-m",
            "dpdp.experiments.cli",
            "swarm",
            "--episodes",
            str(episodes),
            "--seed",
            "11",
            "--defenders",
            str(defenders),
            "--segments",
            str(max(36, defenders)),
            "--quiet",
            "--out",
            str(out),
            "--run-id",
            run_id,
            *record,
        ],
        cwd=str(REPO),
        check=True,
        stdout=subprocess.DEVNULL,
    )
    summary = json.loads((out / run_id / "summary.json").read_text())
    return dict(summary, cpu_s=_children_cpu_s() - cpu0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=6, help="launches of each variant (default 6)")
    ap.add_argument("--episodes", type=int, default=3, help="episodes per launch (default 3)")
    ap.add_argument("--defenders", type=int, default=5, help="team size (default 5)")
    args = ap.parse_args()
    runs: dict[str, list[dict]] = {"off": [], "on": []}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.pairs):
            for name in ("off", "on") if k % 2 == 0 else ("on", "off"):
                runs[name].append(launch(name == "on", Path(tmp), f"rec{k}-{name}", args.episodes, args.defenders))
    episode = {n: [statistics.median(s["episode_wall_s"]) for s in xs] for n, xs in runs.items()}
    for name, xs in runs.items():
        print(
            f"recording {name}: median {statistics.median(episode[name]):.3f} s per episode over {len(xs)} launches "
            f"({', '.join(f'{x:.3f}' for x in episode[name])}); whole launch median "
            f"{statistics.median(s['total_wall_s'] for s in xs):.2f} s wall (join "
            f"{statistics.median(s['join_s'] or 0.0 for s in xs):.2f} s), CPU of every process median "
            f"{statistics.median(s['cpu_s'] for s in xs):.2f} s"
        )
    ratios = [b / a for a, b in zip(episode["off"], episode["on"])]
    launches = [b["total_wall_s"] / a["total_wall_s"] for a, b in zip(runs["off"], runs["on"])]
    print(
        f"on / off per episode, launch by launch: median {statistics.median(ratios):.3f}, below 1 in "
        f"{sum(r < 1 for r in ratios)} of {len(ratios)}; whole launch: median {statistics.median(launches):.3f}"
    )


if __name__ == "__main__":
    main()
