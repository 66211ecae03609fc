"""A swarm across two network namespaces joined by a veth pair, through two Zenoh routers,
over mutual TLS, with authenticated messages: the README's multi-host recipe.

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

from worldsim.world_core import EpisodeConfig

from swarm_helpers import first_difference, inprocess, unique_run_id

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
    r = subprocess.run(["ip", "netns", "exec", ns, "ss", "-Htln"], capture_output=True,
                       text=True, timeout=10)
    return r.returncode == 0 and f"{addr}:{port}" in r.stdout


_PROBE = """
import json, sys, zenoh
from protocol.transport import ZenohConfig
from protocol.zenoh_bus import build_config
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
    bare.write_text(json.dumps({"transport": {"link": {"protocols": ["tls"],
                                                       "tls": {"root_ca_certificate": str(certs / "ca.pem")}}}}))
    tries = {"no certificate": (f"tls/{addr}:{PORT}", str(bare)), "plain tcp": (f"tcp/{addr}:{PORT}", ""),
             "certificate of the CA": (f"tls/{addr}:{PORT}", str(certs / "b.json5"))}
    out = {}
    for what, (endpoint, conf) in tries.items():
        r = subprocess.run(["ip", "netns", "exec", ns, sys.executable, "-c", _PROBE, endpoint, conf],
                           capture_output=True, text=True, timeout=30, cwd=str(REPO))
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


def test_swarm_across_two_namespaces_via_two_routers_equals_inprocess(tiny_models, tmp_path):
    reason = _netns_unavailable()
    if reason:
        pytest.skip(reason)
    t_start = time.monotonic()
    deadline = t_start + DEADLINE_S
    pid = os.getpid()
    ns_a, ns_b = f"dpdp-a-{pid}", f"dpdp-b-{pid}"
    veth_a, veth_b = f"dpa{pid}"[:15], f"dpb{pid}"[:15]
    net = 16 + pid % 200  # 10.213.<net>.0/30: exists only inside the two namespaces
    addr_a, addr_b = f"10.213.{net}.1", f"10.213.{net}.2"
    ep_a, ep_b = f"tls/{addr_a}:{PORT}", f"tls/{addr_b}:{PORT}"
    run_id = unique_run_id("netns")
    out = tmp_path / "out"
    creds = tmp_path / "credentials"
    assert subprocess.run([sys.executable, "-m", "experiments.cli", "credentials", "--run-id", run_id, "--defenders",
                           str(N), "--out", str(creds)], cwd=str(REPO), capture_output=True).returncode == 0
    certs = tmp_path / "certs"
    assert subprocess.run([sys.executable, "-m", "experiments.cli", "certificates", "--out", str(certs),
                           "--host", f"a={addr_a}", "--host", f"b={addr_b}"], cwd=str(REPO),
                          capture_output=True).returncode == 0
    tls_a, tls_b = str(certs / "a.json5"), str(certs / "b.json5")
    procs: dict[str, subprocess.Popen] = {}
    logs: dict[str, Path] = {}

    def start(name: str, ns: str, argv: list[str]) -> None:
        logs[name] = tmp_path / f"{name}.log"
        with open(logs[name], "wb") as log:
            procs[name] = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, *argv], stdout=log,
                                           stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=str(REPO),
                                           env=dict(os.environ, PYTHONUNBUFFERED="1"), start_new_session=True)

    created: list[str] = []
    try:
        for ns in (ns_a, ns_b):
            _ip("netns", "add", ns)
            created.append(ns)
            _ip("-n", ns, "link", "set", "lo", "up")
        _ip("-n", ns_a, "link", "add", veth_a, "type", "veth", "peer", "name", veth_b, "netns", ns_b)
        _ip("-n", ns_a, "addr", "add", f"{addr_a}/30", "dev", veth_a)
        _ip("-n", ns_b, "addr", "add", f"{addr_b}/30", "dev", veth_b)
        _ip("-n", ns_a, "link", "set", veth_a, "up")
        _ip("-n", ns_b, "link", "set", veth_b, "up")

        start("router_a", ns_a, ["-m", "experiments.cli", "router", "--listen", ep_a, "--zenoh-config", tls_a])
        _wait(lambda: _listening(ns_a, addr_a, PORT), deadline, "router A to listen", procs)
        start("router_b", ns_b, ["-m", "experiments.cli", "router", "--listen", ep_b, "--connect", ep_a,
                                 "--zenoh-config", tls_b])
        _wait(lambda: _listening(ns_b, addr_b, PORT), deadline, "router B to listen", procs)
        run = ["--run-id", run_id, "--defenders", str(N), "--episodes", "1", "--seed", str(SEED), "--mode", "client",
               "--model", tiny_models["partial"], "--timeout", "15", "--join-timeout", "25",
               "--credentials", str(creds)]
        start("world", ns_a, ["-m", "experiments.cli", "world", *run, "--connect", ep_a, "--out", str(out),
                              "--zenoh-config", tls_a])
        for i in range(N):
            start(f"defender_{i}", ns_b, ["-m", "experiments.cli", "defender", "--id", str(i), *run, "--connect", ep_b,
                                          "--zenoh-config", tls_b,
                                          "--stats", str(tmp_path / f"defender_{i}.json")])
        world = procs["world"]
        try:
            world.wait(timeout=max(1.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            raise AssertionError(f"the world did not finish in time: {_tail(logs['world'])}") from None
        assert world.returncode == 0, f"world exited {world.returncode}: {_tail(logs['world'])}"
        for i in range(N):
            p = procs[f"defender_{i}"]
            try:
                assert p.wait(timeout=max(1.0, min(10.0, deadline - time.monotonic()))) == 0, _tail(logs[f"defender_{i}"])
            except subprocess.TimeoutExpired:
                raise AssertionError(f"defender {i} did not exit: {_tail(logs[f'defender_{i}'])}") from None
        refused = _outsider_refused(ns_b, addr_b, certs)  # the routers are still up
    finally:
        for p in procs.values():
            if p.poll() is None:
                try:
                    os.kill(p.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        grace = time.monotonic() + 3.0
        for p in procs.values():
            while p.poll() is None and time.monotonic() < grace:
                time.sleep(0.02)
            if p.poll() is None:
                try:
                    os.kill(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait(5)
        for ns in created:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, timeout=10).stdout
    assert ns_a not in listed and ns_b not in listed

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
