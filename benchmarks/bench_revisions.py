"""Two revisions side by side in one run: CPU time of in-process episodes (or of the codec),
trials interleaved, because these machines drift in wall time within minutes.

Each revision runs from its own tree: ``--base`` (a git revision, extracted with ``git
archive`` into a temporary directory) and ``--head`` (a revision, or ``.``, the working
tree, the default). A tree is put first on ``PYTHONPATH`` as the ``dpdp`` package
(``dpdp/agents`` -> ``agents/`` and so on), so a trial imports that tree's code and nothing
else of the editable install. A trial is one subprocess that plays ``--episodes``
in-process DSL episodes (5 defenders, the shipped model of the mode, seed ``--seed``,
scenarios 0..episodes-1) per observation mode after one warm-up episode, and reports the
CPU time (``time.process_time``: user + system of that process) of each episode. Trials
alternate base, head, head, base, ... for ``--pairs`` pairs. Printed per mode: the median
CPU ms per episode of each revision over all its episodes, head / base, and in how many
pairs head's median was below base's.

``--probe swarm`` launches instead ``dpdp swarm`` (lock-step, 5 defenders, seed 11,
``--episodes`` episodes) from each tree: the CPU of the whole launch (every process it
started, start-up and join included) and the wall time of each episode.

``--probe cli --cli "ARGS"`` runs instead ``dpdp ARGS`` from each tree (``{out}`` in ARGS:
a fresh directory per trial): the CPU s of the command (every process) and its wall s.

``--probe codec`` times instead the messages of a 5-defender decision
(``benchmarks/bench_codec.py``'s, built with each revision's code): microseconds of CPU
per build, encode and decode, the best of 3 timings per trial.

    python benchmarks/bench_revisions.py --base 3938b07 --pairs 5 --episodes 20
    python benchmarks/bench_revisions.py --base 3938b07 --probe codec --pairs 5
    python benchmarks/bench_revisions.py --base 3938b07 --probe swarm --pairs 4 --episodes 3
    python benchmarks/bench_revisions.py --base 3938b07 --probe cli --pairs 3 \
        --cli "generate --scenarios 10000 --replan-s 0 --train 10000 --workers 1 --out-dir {out}"
"""

from __future__ import annotations

import argparse
import io
import json
import os
import resource
import shlex
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("agents", "worldsim", "protocol", "experiments")

EPISODE_PROBE = r"""
import json, sys, time
from dpdp.experiments.evaluation import PolicySpec, _one, _resolved
from dpdp.worldsim.params import WorldParams
seed, episodes, modes = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3].split(",")
world, out = WorldParams(), {}
for mode in modes:
    spec = _resolved(PolicySpec("dsl", mode))
    _one(spec, world, seed, episodes)  # warm-up: model load, first-call caches
    cpu = []
    for k in range(episodes):
        t = time.process_time()
        _one(spec, world, seed, k)
        cpu.append(1e3 * (time.process_time() - t))
    out[mode] = cpu
print(json.dumps(out))
"""

CODEC_PROBE = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1])
from bench_codec import builders  # the head's messages of a decision, built with either revision's code
from dpdp.protocol.codec import decode, encode
calls = int(sys.argv[2])
def us(fn, args):
    t = time.process_time()
    for a in args:
        fn(a)
    return 1e6 * (time.process_time() - t) / len(args)
out = {}
for kind, b in builders().items():
    ks = list(range(calls))
    msgs = [b(k) for k in ks]
    data = [encode(m) for m in msgs]
    assert [decode(d) for d in data] == msgs
    for what, fn, args in (("build", b, ks), ("encode", encode, msgs), ("decode", decode, data)):
        out[f"{kind} {what}"] = [min(us(fn, args) for _ in range(3))]
print(json.dumps(out))
"""


def tree_of(rev: str, tmp: Path) -> Path:
    """A directory holding ``rev``'s top-level packages: the working tree for ``.``, else an
    extraction of the revision."""
    if rev == ".":
        return REPO
    dest = tmp / f"src-{rev}"
    data = subprocess.run(["git", "-C", str(REPO), "archive", rev, *PACKAGES], check=True, capture_output=True).stdout
    with tarfile.open(fileobj=io.BytesIO(data)) as tar:
        tar.extractall(dest, filter="data")
    return dest


def layout(tree: Path, dest: Path) -> Path:
    """``dest``, holding a ``dpdp`` directory whose packages link to ``tree``'s folders."""
    pkg = dest / "dpdp"
    pkg.mkdir(parents=True)
    for name in PACKAGES:
        (pkg / name).symlink_to(tree / name, target_is_directory=True)
    return dest


def trial(path: Path, probe: str, args: list[str]) -> dict[str, list[float]]:
    env = {**os.environ, "PYTHONPATH": str(path)}
    out = subprocess.run(
        [sys.executable, "-c", probe, *args], env=env, check=True, capture_output=True, text=True, cwd=str(path)
    ).stdout
    return json.loads(out.strip().splitlines()[-1])


def _cpu_children() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def cli_trial(path: Path, argv: list[str]) -> tuple[float, float]:
    """``dpdp argv`` run from the tree on ``path``: (CPU s of every process it ran, wall s)."""
    cpu, wall = _cpu_children(), time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "dpdp.experiments.cli", *argv],
        env={**os.environ, "PYTHONPATH": str(path)},
        cwd=str(path),
        check=True,
        stdout=subprocess.DEVNULL,
    )
    return _cpu_children() - cpu, time.perf_counter() - wall


def swarm_trial(path: Path, out: Path, run_id: str, episodes: int) -> dict[str, list[float]]:
    """One ``dpdp swarm`` launch from the tree on ``path``: its CPU s (every process) and the
    wall s of each episode (its ``summary.json``)."""
    cpu, _ = cli_trial(
        path,
        [
            "swarm",
            "--episodes",
            str(episodes),
            "--seed",
            "11",
            "--defenders",
            "5",
            "--quiet",
            "--out",
            str(out),
            "--run-id",
            run_id,
        ],
    )
    walls = json.loads((out / run_id / "summary.json").read_text())["episode_wall_s"]
    return {"launch CPU s": [cpu], "episode wall s": list(walls)}


def command_trial(path: Path, args: str, out: Path) -> dict[str, list[float]]:
    out.mkdir(parents=True)
    cpu, wall = cli_trial(path, [a.replace("{out}", str(out)) for a in shlex.split(args)])
    return {"command CPU s": [cpu], "command wall s": [wall]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="git revision of the base (e.g. main's commit)")
    ap.add_argument("--head", default=".", help="git revision of the head, or '.': the working tree (default)")
    ap.add_argument("--probe", choices=("episode", "codec", "swarm", "cli"), default="episode")
    ap.add_argument("--cli", default="", help="cli probe: the dpdp command's arguments ({out}: a fresh directory)")
    ap.add_argument("--pairs", type=int, default=5, help="trials of each revision, interleaved (default 5)")
    ap.add_argument("--episodes", type=int, default=20, help="episodes per mode and trial (default 20)")
    ap.add_argument("--modes", default="partial,full", help="observation modes (default partial,full)")
    ap.add_argument("--seed", type=int, default=1, help="scenario seed (default 1)")
    ap.add_argument("--calls", type=int, default=3000, help="codec probe: calls per timing (default 3000)")
    args = ap.parse_args()
    if args.probe == "cli" and not args.cli:
        ap.error("--probe cli needs --cli ARGS")
    probe, pargs = (
        (EPISODE_PROBE, [str(args.seed), str(args.episodes), args.modes])
        if args.probe == "episode"
        else (CODEC_PROBE, [str(REPO / "benchmarks"), str(args.calls)])
    )
    names = {"base": args.base, "head": args.head}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        paths = {k: layout(tree_of(rev, tmp), tmp / f"path-{k}") for k, rev in names.items()}
        runs: dict[str, list[dict[str, list[float]]]] = {"base": [], "head": []}
        for k in range(args.pairs):
            for who in ("base", "head") if k % 2 == 0 else ("head", "base"):
                if args.probe == "swarm":
                    runs[who].append(swarm_trial(paths[who], tmp / "runs", f"rev{k}{who}", args.episodes))
                elif args.probe == "cli":
                    runs[who].append(command_trial(paths[who], args.cli, tmp / f"out{k}{who}"))
                else:
                    runs[who].append(trial(paths[who], probe, pargs))
    unit = {
        "episode": "ms of CPU per episode",
        "codec": "us of CPU per call (best of 3 per trial)",
        "swarm": "per launch and per episode",
        "cli": f"of `dpdp {args.cli}`",
    }[args.probe]
    print(f"base {names['base']}, head {names['head']}: {args.pairs} interleaved trials each; medians, {unit}")
    for key in runs["base"][0]:
        base = [x for r in runs["base"] for x in r[key]]
        head = [x for r in runs["head"] for x in r[key]]
        mb, mh = statistics.median(base), statistics.median(head)
        wins = sum(statistics.median(h[key]) < statistics.median(b[key]) for b, h in zip(runs["base"], runs["head"]))
        print(
            f"  {key:28s} base {mb:9.2f}  head {mh:9.2f}  head/base {mh / mb:6.3f}  "
            f"(n = {len(base)} / {len(head)}; head below base in {wins} of {args.pairs} pairs)"
        )


if __name__ == "__main__":
    main()
