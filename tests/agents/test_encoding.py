import numpy as np
import pytest

from agents.encoding import EncodingParams, encode_zones, segment_channels, zone_labels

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
    """An Observation from WorldCore, encoded as a DefenderCore encodes it, equals the data
    set's row of that defender (experiments.dataset.encode_scenario), in both modes."""
    from agents.encoding import encode_observation
    from experiments.dataset import encode_scenario
    from worldsim.params import WorldParams
    from worldsim.scenario import episode_scenario
    from worldsim.world_core import EpisodeConfig, WorldCore

    for k in range(20):
        sc = episode_scenario(WorldParams(), 3, k)
        for m in (15, 36):
            rows, _ = encode_scenario(sc, [[] for _ in range(sc.n_defenders)], m, ENC)
            world = WorldCore(sc, EpisodeConfig(sensing_zones=m))
            for i in range(sc.n_defenders):
                obs = world.observation(i)
                x = encode_observation(sc.n_segments, m, obs.own_segment, [s for _, s in obs.defenders],
                                       [s for _, s, _ in obs.intruders], [t for _, _, t in obs.intruders], ENC)
                np.testing.assert_array_equal(x, rows[i])
                assert np.isfinite(x).sum() >= 1 + (m == 36) * len(obs.intruders)
