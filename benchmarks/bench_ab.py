"""A/B of a lock-step swarm episode (5 defenders unless ``--defenders``), launches interleaved
(these machines drift within minutes, so two variants are only comparable launch by launch).

Two kinds of variants:

- ``--revs A B``: two git revisions of this repository, each checked out in a temporary
  worktree and run there with ``dpdp swarm`` (the same Python environment; a process
  started in a worktree imports that worktree's code). Answers "did a change, or the
  machine, move the figure?".
- ``--nice A B``: this checkout with the defenders at two niceness values
  (``experiments.swarm.DEFENDER_NICE``).
- ``--revs A B --in-process``: the same episodes in-process in each revision
  (``dpdp swarm --in-process``), for a change of the shared core or codec.
- ``--record``: this checkout without ("off") and with ("on") ``dpdp swarm --record``
  (every process records to a file of its own, the launcher merges them; needs
  ``dpdp[viewer]``); also prints the whole launch's wall time and its join.

Each launch plays ``--episodes`` episodes of ``--defenders`` defenders (default 5; seed 11, the
shipped partial model); prints
the median per-episode wall time of every launch and the median over launches, the CPU
time the whole launch took (every process; less noisy than wall time on a loaded machine), and the
mean wall time of one CBBA round (``bench_swarm.round_walls``, timed by the defenders;
rounds >= 1, and round 0, which also holds the observation exchange) over all launches of a
variant, and the host's steal share during each launch (``benchmarks/host_load.py``).

    python benchmarks/bench_ab.py --revs f5a842a HEAD --pairs 6
    python benchmarks/bench_ab.py --nice 0 10 --pairs 6
    python benchmarks/bench_ab.py --revs d8dc2a9 HEAD --in-process --pairs 12 --episodes 16
    python benchmarks/bench_ab.py --record --pairs 6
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
sys.path.insert(0, str(REPO))

from benchmarks.host_load import HostLoad  # noqa: E402 - after the path insert


def _median_episode(summary_file: Path) -> float:
    return statistics.median(json.loads(summary_file.read_text())["episode_wall_s"])


def _round_walls(run_dir: Path) -> tuple[list[float], list[float], str]:
    """Wall s of every CBBA round of a run's episodes: (rounds >= 1, rounds 0, how timed).
    From the defenders' ``round_ends`` (``bench_swarm.round_walls``); a revision before
    protocol v4 has none, and then the world's ``round_wall_s`` (the completions it heard,
    one hop later) stands in."""
    if "round_ends" in json.loads(next(run_dir.glob("defender_*.json")).read_text()):
        from benchmarks.bench_swarm import round_walls
        return (*round_walls(run_dir), "defenders")
    later, first = [], []
    for f in sorted(run_dir.glob("episode_*.json")):
        for _tick, r, w in json.loads(f.read_text())["round_wall_s"]:
            (later if r >= 1 else first).append(w)
    return later, first, "world"


def _children_cpu_s() -> float:
    """User + system CPU s of every finished child process and of the children they waited
    for (the launcher waits for the world, the defenders and the router)."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_rev(tree: Path, out: Path, run_id: str, episodes: int, defenders: int, in_process: bool = False) -> float:
    subprocess.run([sys.executable, "-m", "dpdp.experiments.cli", "swarm", "--episodes", str(episodes), "--seed", "11",
                    "--defenders", str(defenders), "--segments", str(max(36, defenders)), "--quiet", "--out", str(out),
                    "--run-id", run_id, *(["--in-process"] if in_process else [])], cwd=str(tree), check=True,
                   stdout=subprocess.DEVNULL)
    return _median_episode(out / run_id / "summary.json")


def run_nice(nice: int, out: Path, run_id: str, episodes: int, defenders: int) -> float:
    from dpdp.experiments import swarm
    from dpdp.experiments.cli import build_parser
    from dpdp.experiments.commands._flags import run_config_from_args

    swarm.DEFENDER_NICE = nice
    args = build_parser().parse_args(["swarm", "--episodes", str(episodes), "--seed", "11", "--defenders", str(defenders),
                                          "--segments", str(max(36, defenders)), "--run-id", run_id])
    swarm.launch(run_config_from_args(args), out)
    return _median_episode(out / run_id / "summary.json")


def run_record(on: bool, out: Path, run_id: str, episodes: int, defenders: int) -> float:
    """This checkout's ``dpdp swarm``, with ``--record`` when ``on``."""
    record = ["--record", str(out / f"{run_id}.rrd")] if on else []
    out.mkdir(parents=True, exist_ok=True)
    subprocess.run([sys.executable, "-m", "dpdp.experiments.cli", "swarm", "--episodes", str(episodes), "--seed", "11",
                    "--defenders", str(defenders), "--segments", str(max(36, defenders)), "--quiet", "--out", str(out),
                    "--run-id", run_id, *record], cwd=str(REPO), check=True, stdout=subprocess.DEVNULL)
    return _median_episode(out / run_id / "summary.json")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--revs", nargs=2, metavar=("A", "B"), help="two git revisions")
    g.add_argument("--nice", nargs=2, type=int, metavar=("A", "B"), help="two defender niceness values")
    g.add_argument("--record", action="store_true", help="this checkout without and with dpdp swarm --record")
    ap.add_argument("--pairs", type=int, default=6, help="launches of each variant (default 6)")
    ap.add_argument("--episodes", type=int, default=3, help="episodes per launch (default 3)")
    ap.add_argument("--defenders", type=int, default=5, help="team size (default 5; over 36 on a circle of as many segments)")
    ap.add_argument("--in-process", action="store_true",
                    help="with --revs: the same episodes in-process (``dpdp swarm --in-process``), no processes")
    args = ap.parse_args()
    if args.in_process and not args.revs:
        ap.error("--in-process compares two revisions (--revs A B)")
    names = args.revs or (["off", "on"] if args.record else [str(x) for x in args.nice])
    walls: dict[str, list[float]] = {n: [] for n in names}
    rounds: dict[str, tuple[list[float], list[float]]] = {n: ([], []) for n in names}
    timed: dict[str, str] = {}
    cpus: dict[str, list[float]] = {n: [] for n in names}
    steals: dict[str, list[float]] = {n: [] for n in names}
    launches: dict[str, list[tuple[float, float]]] = {n: [] for n in names}  # (total wall, join) s
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        trees = {}
        try:
            if args.revs:
                for i, rev in enumerate(args.revs):
                    trees[rev] = tmp / f"tree{i}"
                    subprocess.run(["git", "-C", str(REPO), "worktree", "add", "-q", "--detach", str(trees[rev]), rev],
                                   check=True)
            for k in range(args.pairs):
                for i, name in enumerate(names if k % 2 == 0 else names[::-1]):
                    run_id = f"ab{k}-{names.index(name)}"
                    cpu0 = _children_cpu_s()
                    with HostLoad() as load:
                        if args.revs:
                            w = run_rev(trees[name], tmp / "runs", run_id, args.episodes, args.defenders, args.in_process)
                        elif args.record:
                            w = run_record(name == "on", tmp / "runs", run_id, args.episodes, args.defenders)
                        else:
                            w = run_nice(int(name), tmp / "runs", run_id, args.episodes, args.defenders)
                    summary = json.loads((tmp / "runs" / run_id / "summary.json").read_text())
                    launches[name].append((summary["total_wall_s"], summary["join_s"] or 0.0))
                    if load.steal is not None:
                        steals[name].append(load.steal)
                    cpus[name].append(_children_cpu_s() - cpu0)
                    walls[name].append(w)
                    if not args.in_process:
                        later, first, timed[name] = _round_walls(tmp / "runs" / run_id)
                        rounds[name][0].extend(later)
                        rounds[name][1].extend(first)
        finally:
            for tree in trees.values():
                subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(tree)], check=False)
    what = "revision" if args.revs else "recording" if args.record else "defender nice"
    for name, xs in walls.items():
        later, first = rounds[name]
        print(f"{what} {name}{' in-process' if args.in_process else ''}: median {statistics.median(xs):.3f} s per "
              f"episode over {len(xs)} launches ({', '.join(f'{x:.3f}' for x in xs)}); "
              + ("" if args.in_process else
                 f"one CBBA round {1000 * statistics.mean(later):.2f} ms (mean, n = {len(later)}), round 0 "
                 f"{1000 * statistics.mean(first):.2f} ms (n = {len(first)}; timed by the {timed[name]}); ")
              + f"CPU of the whole launch (every process: start-up, join, episodes) "
              f"median {statistics.median(cpus[name]):.2f} s ({', '.join(f'{x:.2f}' for x in cpus[name])})"
              + (f"; host steal per launch {', '.join(f'{100 * x:.1f}' for x in steals[name])} %" if steals[name] else "")
              + f"; whole launch median {statistics.median(t for t, _ in launches[name]):.2f} s wall, join "
              f"{statistics.median(j for _, j in launches[name]):.2f} s")
    if len(names) == 2:
        a, b = walls[names[0]], walls[names[1]]
        ratios = [y / x for x, y in zip(a, b)]
        print(f"{names[1]} / {names[0]}, launch by launch (pair k ran one after the other): median "
              f"{statistics.median(ratios):.3f}, below 1 in {sum(r < 1 for r in ratios)} of {len(ratios)}")


if __name__ == "__main__":
    main()
