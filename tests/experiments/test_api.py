"""The Python API (``dpdp.experiments.api``) and every Python example of docs/api.md."""

import re
from pathlib import Path

import numpy as np
import pytest

from dpdp.experiments import api
from dpdp.experiments.evaluation import PolicySpec, success_of
from dpdp.protocol.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]
BLOCKS = re.findall(r"```python\n(.*?)```", (ROOT / "docs" / "api.md").read_text(), re.S)

SEEN = """
import numpy as np

def factory(observation):
    m = {"partial": 15, "full": 36}[observation]

    class Seen:
        def predict(self, X):
            return (~np.isnan(np.asarray(X)[:, m:])).astype(np.uint8)

        def predict_proba(self, X):
            return self.predict(X).astype(float)

    return Seen()
"""


def test_the_doc_has_examples_of_every_part_of_the_api():
    assert len(BLOCKS) >= 6
    for call in ("api.evaluate(", "api.table1(", "api.swarm("):
        assert any(call in b for b in BLOCKS), call


@pytest.mark.parametrize("n", range(len(BLOCKS)))
def test_every_python_example_of_the_api_doc_runs(n, monkeypatch, capsys):
    monkeypatch.chdir(ROOT)
    exec(compile(BLOCKS[n], f"docs/api.md block {n + 1}", "exec"), {"__name__": f"api_doc_block_{n}"})
    assert capsys.readouterr().out.strip()  # every example shows its result


@pytest.fixture
def seen_file(tmp_path):
    path = tmp_path / "seen_labels.py"
    path.write_text(SEEN)
    return path


def test_a_plugin_that_labels_every_observed_intruder_is_the_all_seen_ablation(seen_file):
    mine = api.evaluate(f"{seen_file}:factory", 5, seed=4, observation="full")
    seen = api.evaluate("seen", 5, seed=4, observation="full")
    np.testing.assert_array_equal(mine.success, seen.success)
    expected = success_of(PolicySpec("dsl", "full", labels="seen"), 5, seed=4)
    np.testing.assert_array_equal(seen.success, expected)
    assert mine.summary()["mean_success"] == pytest.approx(float(expected.mean()), abs=1e-12)
    assert mine.summary()["all_captured"] == 100.0 * float(np.mean(expected == 100.0))


def test_a_factory_function_becomes_the_spec_of_its_file(seen_file):
    from dpdp.experiments import plugins

    factory = plugins.parse(f"{seen_file}:factory").load_factory()
    assert api.labeller_spec(factory) == f"{seen_file}:factory"
    assert api.labeller_spec(plugins.parse) == "dpdp.experiments.plugins:parse"
    with pytest.raises(ConfigError, match="not a module-level function"):
        api.labeller_spec(lambda observation: None)


def test_evaluate_refuses_an_unknown_policy_in_one_line():
    with pytest.raises(ConfigError, match=r"unknown policy 'greedy'; known: \['adaptive', 'expert'"):
        api.evaluate("greedy", 2)


@pytest.mark.slow
def test_evaluate_gives_the_same_success_on_two_workers(seen_file):
    one = api.evaluate(f"{seen_file}:factory", 4, seed=2, workers=1)
    two = api.evaluate(f"{seen_file}:factory", 4, seed=2, workers=2)
    np.testing.assert_array_equal(one.success, two.success)


def test_a_plugin_module_on_the_path_plays_as_its_file_does(seen_file, monkeypatch):
    from dpdp.experiments import plugins
    from dpdp.experiments.provenance import file_digest

    monkeypatch.syspath_prepend(str(seen_file.parent))
    by_module = api.evaluate("seen_labels:factory", 3, seed=4)
    by_file = api.evaluate(f"{seen_file}:factory", 3, seed=4)
    np.testing.assert_array_equal(by_module.success, by_file.success)
    assert by_module.policy == "dsl with seen_labels:factory"
    assert plugins.parse("seen_labels:factory").digest() == file_digest(seen_file)


@pytest.mark.slow
def test_a_plugin_on_a_dask_cluster_gives_the_success_of_this_process(seen_file):
    """Each Dask worker loads the plug-in itself, from the same file."""
    from distributed import LocalCluster

    here = api.evaluate(f"{seen_file}:factory", 4, seed=6, observation="full")
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        there = api.evaluate(f"{seen_file}:factory", 4, seed=6, observation="full", dask=cluster.scheduler_address)
    np.testing.assert_array_equal(here.success, there.success)
