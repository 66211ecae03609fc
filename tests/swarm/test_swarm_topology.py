"""How the launcher connects a run (``experiments.swarm.topology``): a peer mesh for small
teams, client mode through a router it starts for large ones (Zenoh peers do not relay, a
router does). Through the router the lock-step episode still equals the in-process run,
digest for digest, and the router is ended with the rest."""

from __future__ import annotations

import json
import os
import time

import pytest
from swarm_helpers import first_difference, swarm_run, unique_run_id

from dpdp.agents.mlc_sefron import MLCSefron
from dpdp.experiments.artifacts import encoding_of
from dpdp.experiments.inprocess import run_episode
from dpdp.experiments.run_config import RunConfig
from dpdp.experiments.swarm import (
    DEFENDER_BATCH,
    DEFENDER_NICE,
    MESH_MAX_DEFENDERS,
    cpu_cycle,
    start_process,
    stop_processes,
    topology,
)
from dpdp.protocol.errors import ConfigError
from dpdp.protocol.transport import ZenohConfig
from dpdp.worldsim.params import WorldParams


def test_a_started_process_has_its_own_group_in_the_launchers_session(tmp_path):
    """Own process group: a terminal's Ctrl-C reaches the launcher only. The launcher's
    session: one scheduling group under Linux autogroup (a session each made each process
    its own CPU group). Started at the niceness asked for, and ended by pid."""
    p = start_process("sleeper", ["-c", "import time; time.sleep(30)"], tmp_path, nice=DEFENDER_NICE + 1)
    try:
        assert os.getsid(p.pid) == os.getsid(0)
        assert os.getpgid(p.pid) == p.pid != os.getpgid(0)
        assert os.getpriority(os.PRIO_PROCESS, p.pid) == os.getpriority(os.PRIO_PROCESS, 0) + DEFENDER_NICE + 1
    finally:
        stop_processes([p])
    assert p.popen.poll() is not None


def test_processes_are_pinned_round_robin_over_the_launchers_cpus(tmp_path, monkeypatch):
    """One CPU each, in start order, over every CPU the launcher may use; no pinning on one
    CPU. A started process is pinned, with every thread it has (and so every later one)."""
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {3, 1, 2})
    cycle = cpu_cycle()
    assert [next(cycle) for _ in range(7)] == [1, 2, 3, 1, 2, 3, 1]
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {5})
    assert cpu_cycle() is None
    monkeypatch.undo()
    cpu = max(os.sched_getaffinity(0))
    code = (
        "import threading, time; threading.Thread(target=time.sleep, args=(30,), daemon=True).start(); time.sleep(30)"
    )
    p = start_process("pinned", ["-c", code], tmp_path, cpu=cpu)
    try:
        assert os.sched_getaffinity(p.pid) == {cpu}
        deadline = time.monotonic() + 10
        while len(os.listdir(f"/proc/{p.pid}/task")) < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert {t: os.sched_getaffinity(int(t)) for t in os.listdir(f"/proc/{p.pid}/task")} == {
            t: {cpu} for t in os.listdir(f"/proc/{p.pid}/task")
        }
    finally:
        stop_processes([p])


@pytest.mark.skipif(not hasattr(os, "SCHED_BATCH"), reason="Linux scheduling policies")
def test_defenders_run_under_the_batch_policy_with_every_thread_and_the_others_do_not(tmp_path):
    """``batch_policy``: the process and every thread it has or starts later are
    SCHED_BATCH at priority 0 (a woken batch thread does not preempt the running one);
    without it the launcher's own policy. The launcher asks it for the defenders only."""
    assert DEFENDER_BATCH is True
    code = (
        "import threading, time; time.sleep(0.5); "
        "threading.Thread(target=time.sleep, args=(30,), daemon=True).start(); time.sleep(30)"
    )
    batch = start_process("batch", ["-c", code], tmp_path, batch_policy=True)
    normal = start_process("normal", ["-c", code], tmp_path)
    try:
        deadline = time.monotonic() + 10
        while len(os.listdir(f"/proc/{batch.pid}/task")) < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        tids = [int(t) for t in os.listdir(f"/proc/{batch.pid}/task")]
        assert len(tids) >= 2  # the thread started after the policy was set inherited it
        assert {os.sched_getscheduler(t) for t in tids} == {os.SCHED_BATCH}
        assert os.sched_getparam(batch.pid).sched_priority == 0
        assert os.sched_getscheduler(normal.pid) == os.sched_getscheduler(0)  # the launcher's own
    finally:
        stop_processes([batch, normal])


def test_topology_is_a_mesh_up_to_the_limit_then_a_router_and_given_endpoints_win():
    assert topology(5, "peer") == "mesh"
    assert topology(MESH_MAX_DEFENDERS, "peer") == "mesh"
    assert topology(MESH_MAX_DEFENDERS + 1, "peer") == "router"
    assert (topology(7, "peer"), topology(8, "peer")) == ("mesh", "router")  # measured (experiments.swarm)
    assert topology(100, "peer") == "router"
    assert topology(3, "client") == "router"  # a client needs a router: the launcher starts one
    assert topology(100, "client", ("tcp/127.0.0.1:7447",)) == "given"
    assert topology(3, "peer", ("tcp/127.0.0.1:7447",)) == "given"


def test_the_mode_flag_states_the_mesh_limit():
    import argparse

    from dpdp.experiments.commands import swarm as swarm_command

    p = argparse.ArgumentParser()
    swarm_command.add_arguments(p)
    text = " ".join(next(a.help for a in p._actions if "--mode" in a.option_strings).split())
    assert f"teams over {MESH_MAX_DEFENDERS} " in text


@pytest.mark.parametrize("n, lease", [(5, 1000), (10, 1000), (11, 1100), (40, 4000), (100, 10000)])
def test_the_default_lease_grows_with_the_team(n, lease):
    cfg = RunConfig(world=WorldParams(n_segments=max(36, n)).for_team(n))
    assert cfg.zenoh.lease_ms == 0 and cfg.lease_ms == lease


def test_an_explicit_lease_is_kept_and_a_too_short_one_is_refused():
    cfg = RunConfig(world=WorldParams(n_segments=100).for_team(100), zenoh=ZenohConfig(lease_ms=1000))
    assert cfg.lease_ms == 1000
    with pytest.raises(ConfigError, match="lease_ms: 50 ms is too short"):
        ZenohConfig(lease_ms=50)


def test_a_team_over_the_mesh_limit_runs_through_the_launchers_router(tiny_models, tmp_path, monkeypatch):
    from dpdp.experiments import swarm
    from dpdp.experiments.cli import build_parser
    from dpdp.experiments.commands._flags import run_config_from_args

    monkeypatch.setattr(swarm, "MESH_MAX_DEFENDERS", 2)  # 3 defenders: "big" for this test
    run_id = unique_run_id("topology")
    flags = ["--defenders", "3", "--episodes", "1", "--seed", "8", "--pipeline", "priority"]
    cfg = run_config_from_args(
        build_parser().parse_args(["swarm", "--run-id", run_id, "--model", tiny_models["partial"], *flags])
    )
    (sc,) = cfg.scenarios()
    model = MLCSefron.load(tiny_models["partial"])
    ref = run_episode(sc, model, cfg.episode_config(0), cfg.team.defender_settings(encoding_of(model)))
    summary = swarm_run(tmp_path, tiny_models["partial"], run_id, *flags)
    assert summary["topology"] == "router" and summary["episodes"] == 1
    if len(os.sched_getaffinity(0)) > 1:  # each process pinned to one CPU, round-robin in start order
        cpus = sorted(os.sched_getaffinity(0))
        order = ["router", "world", "defender_0", "defender_1", "defender_2"]
        assert summary["cpus"] == {name: cpus[k % len(cpus)] for k, name in enumerate(order)}
    assert all(code == 0 for code in summary["defender_exit_codes"].values())
    (rec,) = json.loads((tmp_path / run_id / "results.json").read_text())
    assert first_difference(ref.record.tick_digests, rec["tick_digests"]) is None
    assert rec["record_digest"] == ref.record.digest()
    run = json.loads((tmp_path / run_id / "run.json").read_text())
    assert run["zenoh"]["mode"] == "client"  # every process opened its session as a client
    log = (tmp_path / run_id / "logs" / "router.log").read_text()
    assert "dpdp router: listening on ['tcp/127.0.0.1:" in log
    # the router was one of the launcher's processes and was ended with them
    pid = summary["router_pid"]
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)


def test_a_router_that_dies_ends_the_run_with_an_error_naming_it(tiny_models, tmp_path, monkeypatch):
    import signal
    import threading

    from dpdp.experiments import swarm

    started: dict[str, swarm.Proc] = {}
    real_start = swarm.start_process

    def recording_start(name, argv, log_dir, **kw):
        started[name] = p = real_start(name, argv, log_dir, **kw)
        return p

    monkeypatch.setattr(swarm, "start_process", recording_start)
    run_id = unique_run_id("router-dies")

    def kill_router_once_joined():
        status = tmp_path / run_id / "status.jsonl"
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            if status.exists() and '"episode_start"' in status.read_text():
                os.kill(started["router"].pid, signal.SIGKILL)
                return
            time.sleep(0.02)

    killer = threading.Thread(target=kill_router_once_joined, daemon=True)
    killer.start()
    with pytest.raises(swarm.SwarmError, match="the router exited with code -9 before the world ended"):
        swarm_run(tmp_path, tiny_models["partial"], run_id, "--defenders", "2", "--episodes", "200", "--mode", "client")
    killer.join(5)
    assert started["router"].popen.returncode == -9
    assert all(p.popen.poll() is not None for p in started.values())  # every process ended
