import numpy as np
import pytest

from dpdp.agents.encoding import EncodingParams, encode_zones, segment_channels, zone_labels

NAN = np.nan
ENC = EncodingParams()


def test_spike_time_maps_horizon_onto_window():
    assert ENC.spike_time(0.0) == 0.0
    assert ENC.spike_time(8.0) == 3.0
    assert ENC.spike_time(4.0) == 1.5
    assert ENC.spike_time(20.0) == 3.0  # beyond the horizon: end of window
    assert ENC.spike_time(2.15) == pytest.approx(0.81)  # 2.15/8*3 = 0.80625 -> grid 0.81


def test_partial_encoding_by_hand():
    # observer at segment 2 (central zone 7 of 15 = segment 2), another defender at 5 (zone 10),
    # a defender at 20 (unseen); intruders at 31 (zone 0, t=4 s), 9 (zone 14, t=8 s), 15 (unseen)
    dch, ich = segment_channels(36, [2, 5, 20], [31, 9, 15], [4.0, 8.0, 1.0], ENC)
    x = encode_zones(2, 15, dch, ich)
    assert x.shape == (30,)
    d, i = x[:15], x[15:]
    assert list(np.flatnonzero(~np.isnan(d))) == [7, 10]
    assert np.all(d[[7, 10]] == 0.0)
    assert list(np.flatnonzero(~np.isnan(i))) == [0, 14]
    assert i[0] == 1.5 and i[14] == 3.0


def test_full_encoding_puts_observer_in_zone_18():
    dch, ich = segment_channels(36, [0], [35, 1], [0.8, 1.6], ENC)
    x = encode_zones(0, 36, dch, ich)
    assert list(np.flatnonzero(~np.isnan(x[:36]))) == [18]
    assert list(np.flatnonzero(~np.isnan(x[36:]))) == [17, 19]
    assert x[36 + 17] == pytest.approx(0.3) and x[36 + 19] == pytest.approx(0.6)


def test_shared_segment_encodes_the_earliest_intruder():
    _, ich = segment_channels(36, [0], [4, 4], [6.0, 2.0], ENC)
    assert ich[4] == 0.75


def test_labels_round_trip_through_zones():
    lab = zone_labels(2, 15, [31, 3, 20], 36)  # 20 is outside the window and is dropped
    assert list(np.flatnonzero(lab)) == [0, 8]
    full = zone_labels(2, 36, [31, 3, 20], 36)
    # zone z of observer 2 is segment (2 + z - 18) mod 36
    assert sorted(((2 + np.flatnonzero(full) - 18) % 36).tolist()) == [3, 20, 31]


def test_the_defender_road_and_the_data_set_road_give_the_same_spikes():
    """What each DefenderCore feeds its network at its first decision (after the codec, in
    the in-process driver) equals the data set's t = 0 row of that defender, in both modes."""
    from dpdp.agents.defender_core import DefenderSettings
    from dpdp.experiments.dataset import DatasetConfig, scenario_samples
    from dpdp.experiments.evaluation import SeenLabels
    from dpdp.experiments.inprocess import run_episode
    from dpdp.worldsim.scenario import episode_scenario
    from dpdp.worldsim.world_core import EpisodeConfig

    class Recorder(SeenLabels):
        def __init__(self, zones):
            super().__init__(zones)
            self.seen = []

        def predict_proba(self, X):
            self.seen.append(np.array(X))
            return super().predict_proba(X)

    config = DatasetConfig(n_scenarios=1, n_train=0, seed=3, replan_s=0.0)
    for k in range(12):
        sc = episode_scenario(config.world, 3, k)
        for mode, m in (("partial", 15), ("full", 36)):
            X, _ = scenario_samples(config, mode, k)
            models = [Recorder(m) for _ in range(sc.n_defenders)]
            run_episode(
                sc, models, EpisodeConfig(seed=3, episode=k, sensing_zones=m, replan_s=0.0), DefenderSettings(zones=m)
            )
            assert X.shape == (sc.n_defenders, 2 * m)
            for i, model in enumerate(models):
                np.testing.assert_array_equal(model.seen[0][0], X[i])
            assert all(np.isfinite(x).sum() >= 1 for x in X)


def test_segments_off_the_circle_are_refused_not_wrapped():
    import pytest

    for d, i in (([36], [1]), ([0], [36]), ([-1], [1]), ([0], [-1])):
        with pytest.raises(ValueError, match="segment out of range 0..35"):
            segment_channels(36, d, i, [1.0], ENC)


def test_spike_times_of_python_floats_equal_numpy_spike_time_bit_for_bit():
    """The list form (Python floats) gives the same floats as the array form, ties of the
    rounding (half to even) and the clip at the horizon included; anything else goes to numpy."""
    from dpdp.agents.encoding import _spike_times

    p = EncodingParams()
    rng = np.random.default_rng(3)
    times = rng.uniform(1e-6, 12.0, 5000).tolist()
    times += [8.0, 7.999999999, 8.000000001, 5e-324, 0.0013333333333333333, 16.0 / 3.0]
    times += [(k + 0.5) * p.dt_ms * p.horizon_s / p.window_ms for k in range(300)]  # rounding ties
    want = np.asarray(p.spike_time(times)).tolist()
    got = _spike_times(p, times)
    assert [float(v).hex() for v in got] == [v.hex() for v in want]
    assert _spike_times(p, [1.0, 0.0, -1.0]) == [0.38, 0.0, 0.0]  # not all positive: numpy's
    assert _spike_times(p, np.array([4.0])) == [1.5]
