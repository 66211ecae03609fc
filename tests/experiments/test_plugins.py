"""Plug-in labellers (``--labeller``): every fault is one line and exit 2 before any process
starts; a plug-in that labels every observed intruder plays exactly the all-seen control."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from dpdp.agents.encoding import EncodingParams
from dpdp.experiments import plugins
from dpdp.experiments.cli import main
from dpdp.experiments.evaluation import SeenLabels
from dpdp.experiments.inprocess import run_episode
from dpdp.experiments.provenance import config_digest, file_digest
from dpdp.experiments.report import all_captured
from dpdp.experiments.run_config import RunConfig
from dpdp.protocol.errors import ConfigError

PLUGIN = '''
import numpy as np

ZONES = {"partial": 15, "full": 36}


class Seen:
    """1 for every zone whose intruder input spikes (the all-seen control)."""

    def __init__(self, m, shape_extra=0, scale=1.0):
        self.m, self.shape_extra, self.scale = m, shape_extra, scale

    def predict(self, X):
        y = (~np.isnan(np.asarray(X)[:, self.m:])).astype(np.uint8)
        return np.hstack([y, np.zeros((y.shape[0], self.shape_extra), np.uint8)]) * self.scale

    def predict_proba(self, X):
        return self.predict(X).astype(float)


class TooBig(Seen):
    def predict_proba(self, X):
        return self.predict(X).astype(float) * 2.0


def factory(observation):
    return Seen(ZONES[observation])


def not_a_labeller(observation):
    return 42


def wrong_shape(observation):
    return Seen(ZONES[observation], shape_extra=1)


def out_of_range(observation):
    return TooBig(ZONES[observation])


def not_binary(observation):
    return Seen(ZONES[observation], scale=0.5)


def raises(observation):
    raise RuntimeError("no weights for " + observation)


NOT_CALLABLE = 3
'''


@pytest.fixture(scope="module")
def plugin_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("plugins")
    (d / "seen_plugin.py").write_text(PLUGIN)
    (d / "broken.py").write_text("import numpy as np\nraise ImportError('needs torch')\n")
    (d / "syntax.py").write_text("def factory(observation:\n")
    return d


def cli(*args, cwd):
    return subprocess.run(
        [sys.executable, "-m", "dpdp.experiments.cli", *args], capture_output=True, text=True, cwd=cwd, timeout=120
    )


@pytest.mark.parametrize(
    "spec, words",
    [
        ("broken.py:factory", "cannot import"),
        ("no_such_module_of_dpdp:factory", "cannot import module 'no_such_module_of_dpdp'"),
        ("seen_plugin.py:not_a_labeller", "returned a int, not a Labeller (no predict or predict_proba method)"),
        ("seen_plugin.py:wrong_shape", "returned shape (11, 37), expected (11, 36)"),
        ("seen_plugin.py:out_of_range", "predict_proba returned values in [0, 2]; expected [0, 1]"),
    ],
)
def test_a_broken_plugin_is_one_line_and_exit_2_in_table1(plugin_file, spec, words, tmp_path):
    r = cli(
        "table1", "--labeller", spec, "--episodes", "1", "--workers", "1", "--out-dir", str(tmp_path), cwd=plugin_file
    )
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("dpdp table1: error: --labeller "), r.stderr
    assert words in r.stderr
    assert not (tmp_path / "table1.csv").exists()


@pytest.mark.parametrize(
    "spec, words",
    [
        ("syntax.py:factory", "cannot import"),
        ("missing.py:factory", "no such file missing.py"),
        ("seen_plugin.py:nowhere", "has no attribute 'nowhere'"),
        ("seen_plugin.py:NOT_CALLABLE", "not a callable factory"),
        ("seen_plugin.py:raises", "raised RuntimeError: no weights for"),
        ("seen_plugin.py:not_binary", "predict returned 0.5; labels must be 0 or 1"),
    ],
)
def test_more_broken_plugins_are_one_line_each(plugin_file, spec, words, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(plugin_file)
    assert main(["table1", "--labeller", spec, "--episodes", "1", "--workers", "1", "--out-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err, err


@pytest.mark.parametrize("command", ["ablation", "evaluate-labels", "swarm", "defender"])
def test_every_command_refuses_a_broken_plugin_before_starting(plugin_file, command, tmp_path):
    extra = {
        "ablation": ["--episodes", "1", "--workers", "1", "--out-dir", str(tmp_path)],
        "evaluate-labels": ["--data-dir", str(tmp_path / "no_data"), "--out-dir", str(tmp_path)],
        "swarm": ["--defenders", "3", "--out", str(tmp_path / "runs"), "--run-id", "broken"],
        "defender": ["--id", "0", "--run-id", "broken", "--no-authenticate"],
    }[command]
    r = cli(command, "--labeller", "seen_plugin.py:wrong_shape", *extra, cwd=plugin_file)
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and "returned shape (11, " in r.stderr, r.stderr
    assert not (tmp_path / "runs").exists()  # the launcher started nothing, wrote nothing


def test_the_probe_holds_real_views_and_a_silent_one():
    for mode, m in (("partial", 15), ("full", 36)):
        X = plugins.probe(mode)
        assert X.shape == (5 * plugins.PROBE_SCENARIOS + 1, 2 * m)
        assert np.isnan(X[-1]).all()
        assert (X[:-1, :m] == 0.0).sum(1).min() >= 1  # every real view holds the observer's own spike at 0 ms
        spikes = X[:-1, m:][~np.isnan(X[:-1, m:])]
        assert spikes.size > 0 and spikes.min() >= 0.0 and spikes.max() <= EncodingParams().window_ms


def test_a_spec_names_a_module_or_a_file(plugin_file):
    assert plugins.parse("examples_mod.sub:make") == plugins.Plugin("examples_mod.sub", "make", False)
    p = plugins.parse(str(plugin_file / "seen_plugin.py") + ":factory")
    assert p.is_file and p.spec == f"{plugin_file / 'seen_plugin.py'}:factory"
    assert p.digest() == file_digest(plugin_file / "seen_plugin.py")
    for bad in ("nofactory", "mod:", ":factory", "mod:not-an-identifier", "9mod:factory"):
        with pytest.raises(ConfigError):
            plugins.parse(bad)


def test_all_captured_is_the_share_of_episodes_at_100_percent():
    assert all_captured(np.array([100.0, 100.0, 50.0, 0.0])) == 50.0
    assert all_captured(np.array([100.0 * 16 / 17, 100.0])) == 50.0
    assert np.isnan(all_captured(np.array([])))


def test_the_run_digest_keeps_its_value_without_a_plugin_and_covers_the_plugins_source():
    plain = RunConfig(run_id="r")
    doc = plain.to_dict()
    assert doc["team"]["labeller"] == "" and doc["team"]["labeller_digest"] == ""
    for key in ("clock", "zenoh"):
        del doc[key]
    for key in ("model", "labeller", "labeller_digest"):
        del doc["team"][key]
    assert plain.digest() == config_digest(doc)  # the digest of a run config from before plug-ins existed
    with_plugin = RunConfig.from_doc({"run_id": "r", "team": {"labeller": "a.py:f", "labeller_digest": "ab" * 8}})
    moved = RunConfig.from_doc({"run_id": "r", "team": {"labeller": "b/a.py:f", "labeller_digest": "ab" * 8}})
    other = RunConfig.from_doc({"run_id": "r", "team": {"labeller": "a.py:f", "labeller_digest": "cd" * 8}})
    assert with_plugin.digest() == moved.digest() != plain.digest() and other.digest() != with_plugin.digest()


def read_csv(path):
    lines = path.read_text().splitlines()
    return json.loads(lines[0][2:]), list(csv.reader(lines[1:]))


@pytest.mark.parametrize("workers", [1, pytest.param(2, marks=pytest.mark.slow)])
def test_table1_with_an_all_seen_plugin_equals_the_all_seen_column(plugin_file, tmp_path, workers):
    spec = f"{plugin_file / 'seen_plugin.py'}:factory"
    assert (
        main(["table1", "--labeller", spec, "--episodes", "2", "--workers", str(workers), "--out-dir", str(tmp_path)])
        == 0
    )
    prov, rows = read_csv(tmp_path / "table1.csv")
    header = rows[0]
    assert prov["labeller"] == {"spec": spec, "digest": file_digest(plugin_file / "seen_plugin.py")}
    assert not any(k.startswith("model_") for k in prov)  # no MLC-SEFRON was used
    dsl, seen = header.index(f"DSL (priority, plug-in {spec})"), header.index("same pipeline, all seen")
    for row in rows[1:]:
        assert row[dsl] == row[seen] and float(row[header.index("learning gain (points)")]) == 0.0
        assert (
            row[header.index(f"all captured % (DSL (priority, plug-in {spec}))")]
            == row[header.index("all captured % (same pipeline, all seen)")]
        )
    assert len(header) == 11 + 8


def test_a_three_defender_lockstep_swarm_with_a_plugin_equals_the_inprocess_all_seen_run(plugin_file, tmp_path):
    spec = f"{plugin_file / 'seen_plugin.py'}:factory"
    assert (
        main(
            [
                "swarm",
                "--labeller",
                spec,
                "--defenders",
                "3",
                "--episodes",
                "1",
                "--seed",
                "3",
                "--out",
                str(tmp_path),
                "--run-id",
                "plugged",
                "--quiet",
            ]
        )
        == 0
    )
    summary = json.loads((tmp_path / "plugged" / "summary.json").read_text())
    config = RunConfig.load(tmp_path / "plugged" / "run.json")
    assert config.team.labeller == spec and config.team.labeller_digest == file_digest(plugin_file / "seen_plugin.py")
    oracle = run_episode(
        config.scenarios()[0], SeenLabels(15), config.episode_config(0), config.team.defender_settings(EncodingParams())
    )
    assert summary["record_digests"] == [oracle.doc["record_digest"]]
    assert summary["success"] == [oracle.success]


def test_a_defender_refuses_a_plugin_whose_source_differs_from_the_run_config(plugin_file):
    spec = f"{plugin_file / 'seen_plugin.py'}:factory"
    assert isinstance(plugins.labeller(spec, "partial", file_digest(plugin_file / "seen_plugin.py")), object)
    with pytest.raises(ConfigError, match="its source has digest .*, the run config says 0000000000000000"):
        plugins.labeller(spec, "partial", "0" * 16)
    config = RunConfig.from_doc({"run_id": "r", "team": {"labeller": spec, "labeller_digest": "0" * 16}})
    with pytest.raises(ConfigError, match="the run config says 0000000000000000"):
        plugins.pin(config)
    pinned = plugins.pin(RunConfig.from_doc({"run_id": "r", "team": {"labeller": spec}}))
    assert pinned.team.labeller_digest == file_digest(plugin_file / "seen_plugin.py")
