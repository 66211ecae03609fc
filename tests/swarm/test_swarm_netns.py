"""A swarm across two network namespaces joined by a veth pair, through two Zenoh routers,
over mutual TLS, with authenticated messages: the multi-host recipe of docs/multihost.md.

Namespace A holds router A and the world (client of router A); namespace B holds router B
(connected to router A over the veth link) and three defenders (clients of router B). This
is the multi-host layout of docs/protocol.md §4 (one router per host, routers linked,
processes as clients of their local router) with the two "hosts" on one kernel. Every
address is a private /30 that exists only inside the two namespaces, so nothing leaves
them. Every link is TLS with certificates of one CA (``dpdp certificates``) and every
message is sealed with the run's keys (``dpdp credentials``). The episode must end with
the in-process run's record digest for the same seed, and a session without a
certificate (and one speaking plain TCP) must be refused by router B.

Needs root and ``ip netns``; marked slow (``pytest -m slow``).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from swarm_helpers import first_difference, inprocess, unique_run_id

from dpdp.worldsim.world_core import EpisodeConfig

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]
N, SEED, PORT = 3, 7, 7447
DEADLINE_S = 50.0  # the whole test, wall seconds


def _netns_unavailable() -> str | None:
    if os.geteuid() != 0:
        return "needs root (ip netns add)"
    if shutil.which("ip") is None:
        return "iproute2 `ip` not found"
    probe = f"dpdp-probe-{os.getpid()}"
    r = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True, timeout=10)
    if r.returncode != 0:
        return f"`ip netns add` failed: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True, timeout=10)
    return None


def _ip(*argv: str) -> None:
    r = subprocess.run(["ip", *argv], capture_output=True, text=True, timeout=10)
    if r.returncode != 0:
        raise RuntimeError(f"ip {' '.join(argv)}: {r.stderr.strip()}")


def _listening(ns: str, addr: str, port: int) -> bool:
    r = subprocess.run(["ip", "netns", "exec", ns, "ss", "-Htln"], capture_output=True, text=True, timeout=10)
    return r.returncode == 0 and f"{addr}:{port}" in r.stdout


_PROBE = """
import json, sys, zenoh
from dpdp.protocol.transport import ZenohConfig
from dpdp.protocol.zenoh_bus import build_config
endpoint, config_file = sys.argv[1], sys.argv[2] or None
conf = build_config(ZenohConfig(mode="client", connect=(endpoint,), config_file=config_file))
try:
    zenoh.open(conf).close()
    print("connected")
except Exception as exc:
    print(" ".join(str(exc).split())[:300], file=sys.stderr)
    print("refused")
"""


def _outsider_refused(ns: str, addr: str, certs: Path) -> dict[str, str]:
    """What router B (mTLS, listening on ``addr``) says to three clients in its namespace."""
    bare = certs / "no_certificate.json5"
    bare.write_text(
        json.dumps(
            {"transport": {"link": {"protocols": ["tls"], "tls": {"root_ca_certificate": str(certs / "ca.pem")}}}}
        )
    )
    tries = {
        "no certificate": (f"tls/{addr}:{PORT}", str(bare)),
        "plain tcp": (f"tcp/{addr}:{PORT}", ""),
        "certificate of the CA": (f"tls/{addr}:{PORT}", str(certs / "b.json5")),
    }
    out = {}
    for what, (endpoint, conf) in tries.items():
        r = subprocess.run(
            ["ip", "netns", "exec", ns, sys.executable, "-c", _PROBE, endpoint, conf],
            capture_output=True,
            text=True,
            timeout=30,
            cwd=str(REPO),
        )
        out[what] = (r.stdout.strip().splitlines() or [f"exit {r.returncode}"])[-1]
    return out


def _wait(cond, deadline: float, what: str, procs: dict) -> None:
    while not cond():
        for name, p in procs.items():
            if p.poll() is not None and name.startswith("router"):
                raise AssertionError(f"{name} exited with code {p.returncode} while waiting for {what}")
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def _tail(path: Path, n: int = 5) -> str:
    try:
        return " | ".join(path.read_text(errors="replace").strip().splitlines()[-n:])
    except OSError:
        return ""


class TwoHosts:
    """Two namespaces ("hosts" A and B) joined by a veth pair, a Zenoh router on each over
    mutual TLS, the run's credentials and certificates; ``start`` runs a ``dpdp`` command
    in one of them. Use as a context manager: everything ends and is deleted on exit."""

    def __init__(self, tmp_path: Path, run_id: str, n: int) -> None:
        pid = os.getpid()
        self.tmp, self.run_id = tmp_path, run_id
        self.ns_a, self.ns_b = f"dpdp-a-{pid}", f"dpdp-b-{pid}"
        self.veth_a, self.veth_b = f"dpa{pid}"[:15], f"dpb{pid}"[:15]
        net = 16 + pid % 200  # 10.213.<net>.0/30: exists only inside the two namespaces
        self.addr_a, self.addr_b = f"10.213.{net}.1", f"10.213.{net}.2"
        self.ep_a, self.ep_b = f"tls/{self.addr_a}:{PORT}", f"tls/{self.addr_b}:{PORT}"
        self.creds, self.certs = tmp_path / "credentials", tmp_path / "certs"
        for argv in (
            ["credentials", "--run-id", run_id, "--defenders", str(n), "--out", str(self.creds)],
            ["certificates", "--out", str(self.certs), "--host", f"a={self.addr_a}", "--host", f"b={self.addr_b}"],
        ):
            assert (
                subprocess.run(
                    [sys.executable, "-m", "dpdp.experiments.cli", *argv], cwd=str(REPO), capture_output=True
                ).returncode
                == 0
            )
        self.tls_a, self.tls_b = str(self.certs / "a.json5"), str(self.certs / "b.json5")
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}
        self.created: list[str] = []

    def start(self, name: str, ns: str, argv: list[str]) -> subprocess.Popen:
        self.logs[name] = self.tmp / f"{name}.log"
        with open(self.logs[name], "wb") as log:
            self.procs[name] = subprocess.Popen(
                ["ip", "netns", "exec", ns, sys.executable, "-m", "dpdp.experiments.cli", *argv],
                stdout=log,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                cwd=str(REPO),
                env=dict(os.environ, PYTHONUNBUFFERED="1"),
                start_new_session=True,
            )
        return self.procs[name]

    def cut(self, on: bool) -> None:
        """Drop every packet on the veth pair (a pfifo of length 0 on both ends), or stop."""
        for ns, dev in ((self.ns_a, self.veth_a), (self.ns_b, self.veth_b)):
            if on:
                _tc(ns, "replace", "dev", dev, "root", "pfifo", "limit", "0")
            else:
                _tc(ns, "del", "dev", dev, "root")

    def __enter__(self) -> "TwoHosts":
        deadline = time.monotonic() + 20
        try:
            for ns in (self.ns_a, self.ns_b):
                _ip("netns", "add", ns)
                self.created.append(ns)
                _ip("-n", ns, "link", "set", "lo", "up")
            _ip(
                "-n",
                self.ns_a,
                "link",
                "add",
                self.veth_a,
                "type",
                "veth",
                "peer",
                "name",
                self.veth_b,
                "netns",
                self.ns_b,
            )
            _ip("-n", self.ns_a, "addr", "add", f"{self.addr_a}/30", "dev", self.veth_a)
            _ip("-n", self.ns_b, "addr", "add", f"{self.addr_b}/30", "dev", self.veth_b)
            _ip("-n", self.ns_a, "link", "set", self.veth_a, "up")
            _ip("-n", self.ns_b, "link", "set", self.veth_b, "up")
            self.start("router_a", self.ns_a, ["router", "--listen", self.ep_a, "--zenoh-config", self.tls_a])
            _wait(lambda: _listening(self.ns_a, self.addr_a, PORT), deadline, "router A to listen", self.procs)
            self.start(
                "router_b",
                self.ns_b,
                ["router", "--listen", self.ep_b, "--connect", self.ep_a, "--zenoh-config", self.tls_b],
            )
            _wait(lambda: _listening(self.ns_b, self.addr_b, PORT), deadline, "router B to listen", self.procs)
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                try:
                    os.kill(p.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        grace = time.monotonic() + 3.0
        for p in self.procs.values():
            while p.poll() is None and time.monotonic() < grace:
                time.sleep(0.02)
            if p.poll() is None:
                try:
                    os.kill(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait(5)
        for ns in self.created:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)
        listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, timeout=10).stdout
        assert self.ns_a not in listed and self.ns_b not in listed

    def wait_all(self, names: list[str], deadline: float) -> None:
        for name in names:
            p = self.procs[name]
            try:
                p.wait(timeout=max(1.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                raise AssertionError(f"{name} did not finish in time: {_tail(self.logs[name])}") from None
            assert p.returncode == 0, f"{name} exited {p.returncode}: {_tail(self.logs[name])}"


def _tc(ns: str, *argv: str) -> None:
    r = subprocess.run(["ip", "netns", "exec", ns, "tc", "qdisc", *argv], capture_output=True, text=True, timeout=10)
    if r.returncode != 0:
        raise RuntimeError(f"tc qdisc {' '.join(argv)} in {ns}: {r.stderr.strip()}")


def test_swarm_across_two_namespaces_via_two_routers_equals_inprocess(tiny_models, tmp_path):
    reason = _netns_unavailable()
    if reason:
        pytest.skip(reason)
    t_start = time.monotonic()
    deadline = t_start + DEADLINE_S
    run_id = unique_run_id("netns")
    out = tmp_path / "out"
    with TwoHosts(tmp_path, run_id, N) as h:
        run = [
            "--run-id",
            run_id,
            "--defenders",
            str(N),
            "--episodes",
            "1",
            "--seed",
            str(SEED),
            "--mode",
            "client",
            "--model",
            tiny_models["partial"],
            "--pipeline",
            "priority",  # swarm_helpers.inprocess's settings
            "--timeout",
            "15",
            "--join-timeout",
            "25",
            "--credentials",
            str(h.creds),
        ]
        h.start("world", h.ns_a, ["world", *run, "--connect", h.ep_a, "--out", str(out), "--zenoh-config", h.tls_a])
        for i in range(N):
            h.start(
                f"defender_{i}",
                h.ns_b,
                [
                    "defender",
                    "--id",
                    str(i),
                    *run,
                    "--connect",
                    h.ep_b,
                    "--zenoh-config",
                    h.tls_b,
                    "--stats",
                    str(tmp_path / f"defender_{i}.json"),
                ],
            )
        h.wait_all(["world"] + [f"defender_{i}" for i in range(N)], deadline)
        refused = _outsider_refused(h.ns_b, h.addr_b, h.certs)  # the routers are still up

    assert refused == {"no certificate": "refused", "plain tcp": "refused", "certificate of the CA": "connected"}
    (rec,) = json.loads((out / "results.json").read_text())
    (ref,) = inprocess(N, 1, tiny_models["partial"], EpisodeConfig(run_id=run_id, seed=SEED))
    assert rec["ended"] and len(rec["tick_digests"]) > 10
    diff = first_difference(ref["tick_digests"], rec["tick_digests"])
    assert diff is None, f"first difference at {diff}"
    assert rec["record_digest"] == ref["record_digest"] and rec["success"] == ref["success"]
    for i in range(N):
        stats = json.loads((tmp_path / f"defender_{i}.json").read_text())
        assert stats["invalid"] == 0 and stats["episodes"] == 1 and stats["exit_reason"].startswith("world left")
    assert time.monotonic() - t_start < 60.0


def test_a_partition_heals_and_the_team_is_whole_again(tiny_models, tmp_path):
    """Real time, 4 episodes of about 7.5 s at time scale 2; the world and defender 0 on
    host A, defenders 1 and 2 on host B. After the first episode starts, every packet on
    the veth pair is dropped for 4 s: the world loses defenders 1 and 2 after about the
    1 s lease (defender 0 plays on alone), and they lose the world. When the link heals,
    router B reconnects to router A, defenders 1 and 2 see the world's token again, say
    Hello, and the world readmits them at its next decision: the team is whole again
    before the run ends, and the record says so."""
    reason = _netns_unavailable()
    if reason:
        pytest.skip(reason)
    run_id = unique_run_id("cut")
    out, status = tmp_path / "out", tmp_path / "status.jsonl"
    with TwoHosts(tmp_path, run_id, N) as h:
        run = [
            "--run-id",
            run_id,
            "--defenders",
            str(N),
            "--episodes",
            "4",
            "--seed",
            str(SEED),
            "--mode",
            "client",
            "--model",
            tiny_models["partial"],
            "--timeout",
            "20",
            "--join-timeout",
            "25",
            "--timing",
            "realtime",
            "--time-scale",
            "2",
            "--rejoin-grace",
            "30",
            "--credentials",
            str(h.creds),
        ]
        h.start(
            "world",
            h.ns_a,
            ["world", *run, "--connect", h.ep_a, "--out", str(out), "--status", str(status), "--zenoh-config", h.tls_a],
        )
        for i in range(N):
            ns, ep, tls = (h.ns_a, h.ep_a, h.tls_a) if i == 0 else (h.ns_b, h.ep_b, h.tls_b)
            h.start(
                f"defender_{i}",
                ns,
                [
                    "defender",
                    "--id",
                    str(i),
                    *run,
                    "--connect",
                    ep,
                    "--zenoh-config",
                    tls,
                    "--stats",
                    str(tmp_path / f"defender_{i}.json"),
                ],
            )
        _wait(
            lambda: status.exists() and "episode_start" in status.read_text(),
            time.monotonic() + 40,
            "the first episode",
            h.procs,
        )
        time.sleep(1.0)
        t_cut = time.monotonic()
        h.cut(True)
        time.sleep(4.0)
        h.cut(False)
        t_heal = time.monotonic()
        h.wait_all(["world"] + [f"defender_{i}" for i in range(N)], time.monotonic() + 60)

    events = [json.loads(line) for line in status.read_text().splitlines()]
    lost = [e for e in events if e["event"] == "defender_lost"]
    back = [e for e in events if e["event"] == "defender_rejoined"]
    assert sorted(e["defender"] for e in lost) == [1, 2], lost
    assert sorted(e["defender"] for e in back) == [1, 2], back
    assert all(t_cut < e["mono"] < t_heal for e in lost)  # declared lost during the cut
    assert all(e["mono"] > t_heal for e in back)
    recs = json.loads((out / "results.json").read_text())
    assert all(r["ended"] for r in recs) and recs[-1]["alive_at_end"] == list(range(N))
    last = recs[-1]["decision_log"][-1]
    assert list(last["alive"]) == list(range(N))  # the whole team decides again
    for i in range(N):
        stats = json.loads((tmp_path / f"defender_{i}.json").read_text())
        assert stats["rejoins"] == (i > 0) and stats["exit_reason"].startswith("world left"), stats
    sizes = [len(d["alive"]) for r in recs for d in r["decision_log"]]
    assert sizes[0] == 3 and 1 in sizes and sizes[-1] == 3
    assert sizes[sizes.index(1) :].count(3) > 0  # whole again after the cut
    print(
        f"team size per decision: {sizes}; lost after {min(e['mono'] for e in lost) - t_cut:.2f} s of cut, "
        f"back {max(e['mono'] for e in back) - t_heal:.2f} s after the heal"
    )


def test_a_partition_healed_in_a_later_episode_costs_no_episode(tiny_models, tmp_path):
    """The multi-host layout of issue reports: lock-step, authenticated; the world and
    defender 0 on host A, defenders 1-4 on host B. Every packet on the veth pair is
    dropped for 4 s from 0.5 s into episode 0: the world loses defenders 1-4 after about
    the lease and plays on with defender 0, episode after episode (alone, a lock-step
    episode takes 0.02-0.1 s: 250 episodes outlast the cut), so the heal falls in a later
    episode. The defenders are readmitted there (its catch-up start, in whatever order it
    and the welcome arrive), take part in the world's first decision after their return,
    and all 250 episodes complete with every process exiting 0."""
    reason = _netns_unavailable()
    if reason:
        pytest.skip(reason)
    n, episodes = 5, 250
    run_id = unique_run_id("cutlater")
    out, status = tmp_path / "out", tmp_path / "status.jsonl"
    with TwoHosts(tmp_path, run_id, n) as h:
        run = [
            "--run-id",
            run_id,
            "--defenders",
            str(n),
            "--episodes",
            str(episodes),
            "--seed",
            str(SEED),
            "--mode",
            "client",
            "--model",
            tiny_models["partial"],
            "--timeout",
            "20",
            "--join-timeout",
            "25",
            "--rejoin-grace",
            "30",
            "--credentials",
            str(h.creds),
        ]
        h.start(
            "world",
            h.ns_a,
            ["world", *run, "--connect", h.ep_a, "--out", str(out), "--status", str(status), "--zenoh-config", h.tls_a],
        )
        for i in range(n):
            ns, ep, tls = (h.ns_a, h.ep_a, h.tls_a) if i == 0 else (h.ns_b, h.ep_b, h.tls_b)
            h.start(
                f"defender_{i}",
                ns,
                [
                    "defender",
                    "--id",
                    str(i),
                    *run,
                    "--connect",
                    ep,
                    "--zenoh-config",
                    tls,
                    "--stats",
                    str(tmp_path / f"defender_{i}.json"),
                ],
            )
        _wait(
            lambda: status.exists() and "episode_start" in status.read_text(),
            time.monotonic() + 40,
            "the first episode",
            h.procs,
        )
        time.sleep(0.5)
        t_cut = time.monotonic()
        h.cut(True)
        time.sleep(4.0)
        h.cut(False)
        t_heal = time.monotonic()
        h.wait_all(["world"] + [f"defender_{i}" for i in range(n)], time.monotonic() + 300)

    events = [json.loads(line) for line in status.read_text().splitlines()]
    lost = [e for e in events if e["event"] == "defender_lost"]
    back = [e for e in events if e["event"] == "defender_rejoined"]
    assert sorted(e["defender"] for e in lost) == [1, 2, 3, 4], lost
    assert sorted({e["defender"] for e in back}) == [1, 2, 3, 4], back
    assert all(t_cut < e["mono"] < t_heal for e in lost)
    assert all(e["mono"] > t_heal for e in back)
    assert max(e["episode"] for e in back) > max(e["episode"] for e in lost)  # healed in a later episode
    recs = json.loads((out / "results.json").read_text())
    assert len(recs) == episodes and all(r["ended"] and "aborted" not in r for r in recs)
    for e in back:  # each takes part in the first decision after its return
        later = [d for d in recs[e["episode"]]["decision_log"] if d["tick"] > e["tick"]]
        if not later and e["episode"] + 1 < len(recs):
            later = recs[e["episode"] + 1]["decision_log"]
        assert later and e["defender"] in later[0]["alive"], (e, later[:1])
    assert recs[-1]["alive_at_end"] == list(range(n))
    for i in range(1, n):
        stats = json.loads((tmp_path / f"defender_{i}.json").read_text())
        assert stats["rejoins"] >= 1 and stats["exit_reason"].startswith("world left"), stats
    print(
        f"lost in episode {sorted({e['episode'] for e in lost})}, back in {sorted({e['episode'] for e in back})}, "
        f"{max(e['mono'] for e in back) - t_heal:.2f} s after the heal"
    )
