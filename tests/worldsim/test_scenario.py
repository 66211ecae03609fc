import json

import numpy as np
import pytest

from dpdp.protocol.errors import ConfigError
from dpdp.worldsim.params import WorldParams
from dpdp.worldsim.scenario import generate_scenario, load_scenario, save_scenario, scenario_from_dict

GOOD = {
    "n_segments": 36,
    "defender_speed": 1.1,
    "defenders": [0, 7, 20],
    "intruders": [{"segment": 3, "arrival_time": 1.5}, {"segment": 30, "arrival_time": 0.25}],
}


def with_(**changes):
    d = json.loads(json.dumps(GOOD))
    d.update(changes)
    return d


def test_good_file_round_trips(tmp_path):
    p = tmp_path / "s.json"
    p.write_text(json.dumps(GOOD))
    s = load_scenario(p)
    assert list(s.defenders) == [0, 7, 20]
    assert list(s.intruder_segments) == [3, 30]
    assert list(s.arrival_times) == [1.5, 0.25]
    save_scenario(s, tmp_path / "t.json")
    assert json.loads((tmp_path / "t.json").read_text()) == GOOD


@pytest.mark.parametrize(
    "doc, message",
    [
        ([1, 2], "document: expected an object"),
        ({k: v for k, v in GOOD.items() if k != "defenders"}, "missing key 'defenders'"),
        (with_(colour="red"), "unknown key"),
        (with_(n_segments="36"), "n_segments: expected an integer"),
        (with_(n_segments=True), "n_segments: expected an integer"),
        (with_(n_segments=1), "n_segments: must be >= 2"),
        (with_(defender_speed=-1), "defender_speed: must be > 0"),
        (with_(defender_speed="fast"), "defender_speed: expected a number"),
        (with_(defenders=[]), "defenders: expected a non-empty list"),
        (with_(defenders=[0, 36]), r"defenders\[1\]: segment 36 out of range"),
        (with_(defenders=[0, 1.5]), r"defenders\[1\]: expected an integer"),
        (with_(intruders={"segment": 1}), "intruders: expected a list"),
        (with_(intruders=[5]), r"intruders\[0\]: expected an object"),
        (with_(intruders=[{"segment": 1}]), r"intruders\[0\]\.arrival_time: missing key 'arrival_time'"),
        (with_(intruders=[{"segment": -1, "arrival_time": 1.0}]), r"intruders\[0\].segment: must be >= 0, got -1"),
        (with_(intruders=[{"segment": 1, "arrival_time": -0.5}]), r"intruders\[0\].arrival_time: must be > 0"),
        (with_(intruders=[{"segment": 1, "arrival_time": "soon"}]), r"intruders\[0\].arrival_time: expected a number"),
        (with_(intruders=[{"segment": 1, "arrival_time": 1.0, "speed": 2}]), r"intruders\[0\]: unknown key"),
        (
            with_(intruders=[{"segment": 4, "arrival_time": 1.0}, {"segment": 4, "arrival_time": 2.0}]),
            r"intruders\[1\].segment: segment 4 already holds intruders\[0\]",
        ),
    ],
)
def test_bad_documents_name_the_field(doc, message):
    with pytest.raises(ConfigError, match=message):
        scenario_from_dict(doc)


def test_shared_segments_allowed_when_config_allows():
    doc = with_(intruders=[{"segment": 4, "arrival_time": 1.0}, {"segment": 4, "arrival_time": 2.0}])
    assert scenario_from_dict(doc, one_intruder_per_segment=False).n_intruders == 2


def test_unreadable_and_invalid_json_files(tmp_path):
    with pytest.raises(ConfigError, match="cannot read scenario file"):
        load_scenario(tmp_path / "missing.json")
    p = tmp_path / "bad.json"
    p.write_text("{not json")
    with pytest.raises(ConfigError, match="bad.json: not valid JSON"):
        load_scenario(p)
    p.write_text(json.dumps(with_(defenders=[99])))
    with pytest.raises(ConfigError, match=r"bad.json: defenders\[0\]"):
        load_scenario(p)


def test_generation_follows_the_paper_distribution():
    rng = np.random.default_rng(3)
    counts = []
    for _ in range(2000):
        s = generate_scenario(WorldParams(), rng)
        assert len(set(s.defenders.tolist())) == 5
        assert len(set(s.intruder_segments.tolist())) == s.n_intruders  # one per segment
        assert np.all((s.arrival_times > 0) & (s.arrival_times <= 8.0))
        assert np.all(np.diff(s.arrival_times) >= 0)
        counts.append(s.n_intruders)
    # E[min(Poisson(32), 36)] = 31.17; the standard error of 2000 draws is about 0.11
    assert np.mean(counts) == pytest.approx(31.17, abs=0.4)
    assert max(counts) <= 36


def test_same_seed_same_scenario():
    a = generate_scenario(WorldParams(), np.random.default_rng(11))
    b = generate_scenario(WorldParams(), np.random.default_rng(11))
    assert a.to_dict() == b.to_dict()


def test_world_params_strict():
    assert WorldParams.from_dict({"n_defenders": 7}).n_defenders == 7
    with pytest.raises(ConfigError, match="unknown key"):
        WorldParams.from_dict({"n_defender": 7})
    with pytest.raises(ConfigError, match="world.defender_speed: expected a number"):
        WorldParams.from_dict({"defender_speed": "1"})
    with pytest.raises(ConfigError, match="world.defender_speed: must be > 0, got 0.0"):
        WorldParams.from_dict({"defender_speed": 0.0})
    with pytest.raises(ConfigError, match="do not fit"):
        WorldParams(n_segments=4, n_defenders=5)
