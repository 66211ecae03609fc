"""Rerun recordings of an episode file (``dpdp show --out ep.rrd``), read back with rerun's
own loader and its dataframe API (``rerun.chunk.RrdReader`` -> ``ChunkStore.reader``), not
with our code."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from dpdp.experiments.cli import main
from dpdp.experiments.episode_record import read_episode

EXAMPLE = Path(__file__).resolve().parents[2] / "docs" / "figures" / "example-lossy"
#: The record keeps angles to 1e-6 rad (``POSITION_DECIMALS``); rerun stores positions as
#: float32, whose spacing near 1 is 1.2e-7: cos and sin of the recorded angle agree within 1e-6.
TOL = 1e-6


def _table(path: Path, contents: str, index: str = "tick"):
    from rerun.chunk import RrdReader

    store = RrdReader(str(path)).stream().collect()
    return store.reader(index=index, contents=contents).to_arrow_table().to_pylist()


def _texts(path: Path, entity: str) -> list[str]:
    """Every text row of ``entity`` (the dataframe view keeps one row per tick; the chunks keep all)."""
    from rerun.chunk import RrdReader

    out = []
    for chunk in RrdReader(str(path)).stream():
        if chunk.entity_path == entity:
            batch = chunk.to_record_batch()
            col = [n for n in batch.schema.names if n.endswith("TextLog:text")][0]
            out += [t for row in batch.column(col).to_pylist() if row for t in row]
    return out


def test_show_writes_a_recording_whose_defenders_follow_the_record_tick_by_tick(tmp_path, capsys):
    pytest.importorskip("rerun")
    pytest.importorskip("datafusion")
    out = tmp_path / "ep.rrd"
    assert main(["show", str(EXAMPLE), "--episode", "0", "--out", str(out)]) == 0
    assert "-> " + str(out) in capsys.readouterr().out
    rec = read_episode(EXAMPLE, 0).record
    rows = _table(out, "/world/defenders")
    assert [r["tick"] for r in rows] == list(range(len(rec.positions))) == list(range(76))
    for r in rows:
        k = r["tick"]
        assert r["sim_time"].total_seconds() == pytest.approx(k * 0.1, abs=1e-9)
        got = np.array(r["/world/defenders:Points2D:positions"])
        want = np.array([[math.cos(a), math.sin(a)] for a in rec.positions[k]])
        assert got.shape == (5, 2)
        assert np.abs(got - want).max() < TOL, k
        labels = r["/world/defenders:Points2D:labels"]
        # defender 2 is killed at 3.0 s (tick 30): grey and labelled lost from then on
        assert labels[2] == ("D2 lost" if k >= 30 else "D2") and labels[0] == "D0"
    # every capture and miss of the record is one text event at the tick that resolved it
    texts = _texts(out, "/world/events")
    assert sum("captured by" in t for t in texts) == len(rec.captures) == 24
    assert sum("got through" in t for t in texts) == len(rec.misses) == 9
    assert sum(t.startswith("decision at") for t in texts) == len(rec.decision_log) == 9
    assert [t for t in texts if "lost" in t] == ["D2 lost at 3.00 s"]
    # at the last tick: 24 filled intruders in their captors' colours, 9 hollow rings
    last = _table(out, "/world/intruders/**")[-1]
    assert len(last["/world/intruders/captured:Points2D:positions"]) == 24
    assert len(last["/world/intruders/missed:LineStrips2D:strips"]) == 9
    captor = {j: i for _, j, i in rec.captures}
    tab10 = {0: 0x1F77B4FF, 1: 0xFF7F0EFF, 2: 0x2CA02CFF, 3: 0xD62728FF, 4: 0x9467BDFF}
    caught = sorted(captor)
    assert last["/world/intruders/captured:Points2D:colors"] == [tab10[captor[j]] for j in caught]


def test_without_the_viewer_extra_a_recording_is_one_line_and_exit_2(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "rerun", None)  # import rerun now raises ImportError
    assert main(["show", str(EXAMPLE), "--out", str(tmp_path / "ep.rrd")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].endswith("install dpdp[viewer]") and not (tmp_path / "ep.rrd").exists()


def test_swarm_record_without_the_extra_is_one_line_and_exit_2_before_anything_starts(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "rerun", None)
    for flags in (["--record", str(tmp_path / "ep.rrd")], ["--record-live"], ["--in-process", "--record", "x.rrd"]):
        assert main(["swarm", "--defenders", "3", "--out", str(tmp_path / "runs"), *flags]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].endswith("install dpdp[viewer]"), err
    assert not (tmp_path / "runs").exists()


def test_a_recording_file_must_be_an_rrd_in_an_existing_directory(tmp_path, capsys):
    pytest.importorskip("rerun")
    assert main(["swarm", "--in-process", "--record", str(tmp_path / "ep.json")]) == 2
    assert capsys.readouterr().err.strip().endswith("a rerun recording file must end in .rrd")
    assert main(["swarm", "--in-process", "--record", str(tmp_path / "nowhere" / "ep.rrd")]) == 2
    assert "no such directory" in capsys.readouterr().err


def test_a_run_without_a_recording_never_imports_rerun(tmp_path):
    """Recording off costs nothing: neither rerun nor the recording module is imported."""
    import subprocess

    code = (
        "import sys; from dpdp.experiments.cli import main; "
        f"rc = main(['swarm', '--in-process', '--defenders', '3', '--quiet', '--out', {str(tmp_path)!r}]); "
        "print(rc, 'rerun' in sys.modules, 'dpdp.experiments.recording' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip().splitlines()[-1] == "0 False False"


def _listening(port: int) -> bool:
    import socket

    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def test_record_live_streams_truth_and_beliefs_to_a_viewer(tmp_path):
    """``--record-live URL``: rerun's own gRPC server (``rerun --serve-grpc --save``, on
    loopback) stands in for a viewer and writes what it receives to a file."""
    pytest.importorskip("rerun")
    pytest.importorskip("datafusion")
    import os
    import shutil
    import signal
    import subprocess
    import time
    import warnings

    from dpdp.experiments.swarm import free_port

    exe = shutil.which("rerun", path=str(Path(sys.executable).parent))
    if exe is None:
        pytest.skip("no rerun executable beside this interpreter")
    port, got = free_port(), tmp_path / "live.rrd"
    # its own process group: the rerun script starts the viewer binary as a child, ended with it
    server = subprocess.Popen(
        [exe, "--serve-grpc", "--bind", "127.0.0.1", "--port", str(port), "--save", str(got)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        process_group=0,
    )
    try:
        deadline = time.monotonic() + 30
        while not _listening(port):
            assert time.monotonic() < deadline and server.poll() is None, "the rerun server did not start"
            time.sleep(0.1)
        url = f"rerun+http://127.0.0.1:{port}/proxy"
        assert (
            main(
                [
                    "swarm",
                    "--in-process",
                    "--defenders",
                    "3",
                    "--seed",
                    "4",
                    "--quiet",
                    "--run-id",
                    "live",
                    "--out",
                    str(tmp_path / "runs"),
                    "--record-live",
                    url,
                ]
            )
            == 0
        )
    finally:
        time.sleep(1.0)
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(10)
    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the server's file has no footer (it was stopped, not closed)
        store = RrdReader(str(got)).stream().collect()
    entities = {line.split()[0] for line in store.summary().splitlines()}
    assert {"/world/defenders", "/world/events"} <= entities
    assert {f"/defenders/{i}/cbba/bundle" for i in range(3)} <= entities
    rec = read_episode(tmp_path / "runs" / "live", 0).record
    rows = store.reader(index="tick", contents="/world/defenders").to_arrow_table().to_pylist()
    assert [r["tick"] for r in rows] == list(range(len(rec.positions)))
