"""The studies' executor seam: the same study gives the same table whichever executor runs
its scenarios (this process, a local pool of 2, a Dask LocalCluster of 2 worker processes),
results come back in submission order, and a bad ``--dask`` is one line and exit 2."""

import io
import socket
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import pytest

from dpdp.agents.mlc_sefron import MLCSefron
from dpdp.agents.sefron import SefronParams
from dpdp.experiments import studies
from dpdp.experiments.cli import main
from dpdp.experiments.dataset import DatasetConfig, generate_dataset
from dpdp.experiments.executor import InProcess, make_executor, map_ordered
from dpdp.experiments.progress import Progress
from dpdp.experiments.studies import StudySettings
from dpdp.protocol.errors import ConfigError


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    d = tmp_path_factory.mktemp("models")
    sets = generate_dataset(DatasetConfig(n_scenarios=40, n_train=200, seed=5))
    paths = {}
    for mode, ds in sets.items():
        m = MLCSefron(SefronParams(epochs=1)).fit(ds.X_train, ds.Y_train).calibrate(ds.X_train, ds.Y_train)
        paths[mode] = str(d / f"{mode}.npz")
        m.save(paths[mode], {"observation_mode": mode})
    return paths


def _slow_square(x: int) -> int:
    time.sleep(0.02 * (5 - x))  # the first job finishes last
    return x * x


def test_results_come_back_in_submission_order_not_completion_order():
    bar = Progress(5, "t", enabled=True, stream=io.StringIO())
    with ThreadPoolExecutor(5) as pool:
        assert map_ordered(pool, _slow_square, range(5), bar) == [0, 1, 4, 9, 16]
    assert "5/5" in bar.stream.getvalue()
    assert map_ordered(InProcess(), _slow_square, range(5)) == [0, 1, 4, 9, 16]


class _Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_progress_shows_done_total_rate_and_eta_after_its_delay(monkeypatch):
    clock = _Clock()
    monkeypatch.setattr("dpdp.experiments.progress.time.perf_counter", clock)
    out = io.StringIO()  # not a terminal: whole lines, at most one per line_every_s
    with Progress(40, "table1", enabled=True, stream=out, delay_s=3.0, line_every_s=10.0) as bar:
        clock.t += 1.0
        bar.update(5)
        assert out.getvalue() == ""  # quick work stays quiet
        clock.t += 3.0
        bar.update(10)
        clock.t += 1.0
        bar.update(12)  # too soon after the last line
        clock.t += 1.0
        bar.update(20)
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("table1 [#######-----------------------] 10/40 4.0s 2.5/s eta 12.0s")
    assert lines[1].startswith("table1 [###############---------------] 20/40 6.0s 3.33/s eta 6.0s")
    assert len(lines) == 2
    quiet = io.StringIO()
    with Progress(3, "x", stream=quiet) as bar:  # not a terminal and not forced: nothing
        bar.update(3)
    assert quiet.getvalue() == ""


def _fails(x: int) -> int:
    if x == 2:
        raise ConfigError("job 2 failed")
    return x


def test_a_failing_job_fails_the_map():
    with ThreadPoolExecutor(2) as pool, pytest.raises(ConfigError, match="job 2 failed"):
        map_ordered(pool, _fails, range(4))


def _table1(models, executor):
    s = StudySettings(6, 4, models, executor, chunk=2)  # 3 jobs per cell, 30 jobs
    return studies.table1(s)


def test_table1_is_identical_in_process_in_a_pool_and_on_a_dask_cluster(models):
    """The dask LocalCluster has 2 worker processes on 127.0.0.1 (no dashboard); its workers
    import this checkout (they must: make_executor checks their code version)."""
    from distributed import Client, LocalCluster

    serial = _table1(models, InProcess())
    with make_executor(2) as pool:
        pooled = _table1(models, pool)
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        with make_executor(dask=cluster.scheduler_address) as executor:
            dasked = _table1(models, executor)
        with Client(cluster.scheduler_address) as client:  # every worker ran this checkout's code
            files = client.run(lambda: __import__("dpdp.experiments.executor").experiments.executor.__file__)
    assert len(files) == 2 and all(f == studies.__file__.replace("studies.py", "executor.py") for f in files.values())
    assert serial.rows == pooled.rows == dasked.rows
    assert len(serial.rows) == 2 and all(isinstance(v, float) for v in serial.rows[0][1:])


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_bad_dask_address_is_one_line_and_exit_2(models, capsys, tmp_path, monkeypatch):
    monkeypatch.setattr("dpdp.experiments.executor.DASK_CONNECT_TIMEOUT_S", 2.0)
    args = [
        "table1",
        "--episodes",
        "1",
        "--out-dir",
        str(tmp_path),
        "--model-partial",
        models["partial"],
        "--model-full",
        models["full"],
    ]
    t = time.perf_counter()
    assert main([*args, "--dask", f"tcp://127.0.0.1:{_free_port()}"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("dpdp table1: error: --dask tcp://127.0.0.1:")
    assert "cannot reach a Dask scheduler within 2 s" in err
    assert time.perf_counter() - t < 15
    assert main([*args, "--dask", "not an address"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--dask not an address: cannot reach a Dask scheduler" in err
    assert main([*args, "--dask", " "]) == 2
    assert "--dask: expected a scheduler address" in capsys.readouterr().err
    assert main([*args, "--workers", "0"]) == 2
    assert "--workers: must be an integer >= 1" in capsys.readouterr().err


def test_dask_missing_is_one_line_naming_the_package(models, capsys, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    assert (
        main(
            [
                "table1",
                "--episodes",
                "1",
                "--out-dir",
                str(tmp_path),
                "--model-partial",
                models["partial"],
                "--model-full",
                models["full"],
                "--dask",
                "tcp://127.0.0.1:8786",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--dask needs the 'distributed' package" in err


def test_the_dask_flag_end_to_end_matches_one_process(models, tmp_path):
    """``dpdp table2 --dask ADDRESS`` writes the same rows as ``--workers 1``."""
    from distributed import LocalCluster

    args = ["table2", "--episodes", "3", "--model-partial", models["partial"], "--model-full", models["full"]]
    assert main([*args, "--workers", "1", "--out-dir", str(tmp_path / "one")]) == 0
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        assert main([*args, "--dask", cluster.scheduler_address, "--out-dir", str(tmp_path / "dask")]) == 0
    rows = [(tmp_path / d / "table2.csv").read_text().splitlines()[1:] for d in ("one", "dask")]
    assert rows[0] == rows[1] and len(rows[0]) == 10
