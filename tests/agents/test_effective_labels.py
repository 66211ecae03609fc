"""Effective labels: zone->segment scatter and the paper's neighbour effect."""

import numpy as np
import pytest

from dpdp.agents.effective_labels import effective_labels, zone_labels_to_segments

N = 36


def test_partial_view_scatter_m15():
    # m = 15: central zone 7 (0-based); observer in segment 10 sees segments 3..17.
    labels = np.arange(1, 16, dtype=float)
    out = zone_labels_to_segments(labels, 10, N)
    assert out.shape == (N,)
    np.testing.assert_array_equal(out[3:18], labels)
    assert out[:3].sum() == 0 and out[18:].sum() == 0
    assert out[10] == 8.0  # the observer's own zone is zone 8 (1-based)


def test_partial_view_wraps_around_segment_0():
    # observer in segment 2: zones 0..14 are segments 31,32,...,35,0,1,...,9
    labels = np.zeros(15)
    labels[0], labels[4], labels[5], labels[14] = 1.0, 2.0, 3.0, 4.0
    out = zone_labels_to_segments(labels, 2, N)
    assert out[31] == 1.0 and out[35] == 2.0 and out[0] == 3.0 and out[9] == 4.0
    assert np.count_nonzero(out) == 4


def test_full_view_m36_is_a_rotation():
    # m = 36: central zone 18; zone z is segment (c + z - 18) mod 36.
    labels = np.arange(36, dtype=float)
    out = zone_labels_to_segments(labels, 5, N)
    for z in range(36):
        assert out[(5 + z - 18) % 36] == z
    np.testing.assert_array_equal(np.sort(out), labels)


def test_neighbour_effect_hand_computed():
    l = np.zeros(N)
    l[10], l[11], l[12] = 1.0, 0.5, 1.0
    present = np.zeros(N, bool)
    present[[9, 11, 12, 20]] = True
    out = effective_labels(l, present, 0.25)
    # s9: 0 + 0.25*(1 + 0) ; s11: 0.5 + 0.25*(1 + 1) ; s12: 1 + 0.25*(0 + 0.5); s20: 0
    assert out[9] == pytest.approx(0.25)
    assert out[11] == pytest.approx(1.0)
    assert out[12] == pytest.approx(1.125)
    assert out[20] == 0.0
    assert out[10] == 0.0  # labelled but no intruder: dropped
    assert np.count_nonzero(out) == 3


def test_neighbour_effect_wraps_at_0_and_35():
    l = np.zeros(N)
    l[0], l[35], l[1] = 1.0, 2.0, 4.0
    present = np.zeros(N, bool)
    present[[0, 35]] = True
    out = effective_labels(l, present, 0.5)
    assert out[0] == pytest.approx(1.0 + 0.5 * (4.0 + 2.0))  # neighbours s1 and s35
    assert out[35] == pytest.approx(2.0 + 0.5 * (1.0 + 0.0))  # neighbours s0 and s34


def test_alpha_zero_keeps_labels_where_present():
    rng = np.random.default_rng(3)
    l = rng.integers(0, 2, N).astype(float)
    present = rng.random(N) < 0.5
    np.testing.assert_array_equal(effective_labels(l, present, 0.0), np.where(present, l, 0.0))


def test_matches_loop_definition_random():
    rng = np.random.default_rng(7)
    for _ in range(50):
        l = rng.random(N)
        present = rng.random(N) < 0.4
        alpha = float(rng.random())
        out = effective_labels(l, present, alpha)
        for j in range(N):
            want = l[j] + alpha * (l[(j + 1) % N] + l[(j - 1) % N]) if present[j] else 0.0
            assert out[j] == pytest.approx(want, abs=1e-12)


def test_partial_view_edge_neighbour_unseen_contributes_nothing():
    # observer in 10 (m=15) sees 3..17; label 1 on every zone; intruders at 3 and 10
    seg = zone_labels_to_segments(np.ones(15), 10, N)
    present = np.zeros(N, bool)
    present[[3, 10, 25]] = True
    out = effective_labels(seg, present, 0.5)
    assert out[3] == pytest.approx(1.5)  # neighbour 2 unseen
    assert out[10] == pytest.approx(2.0)
    assert out[25] == 0.0  # unseen segment: label 0


@pytest.mark.parametrize("alpha", [-0.1, 1.5])
def test_alpha_validated(alpha):
    with pytest.raises(ValueError):
        effective_labels(np.zeros(N), np.zeros(N, bool), alpha)


def test_shape_checks():
    with pytest.raises(ValueError):
        effective_labels(np.zeros(N), np.zeros(N - 1, bool), 0.5)
    with pytest.raises(ValueError):
        zone_labels_to_segments(np.zeros(37), 0, N)
    with pytest.raises(ValueError):
        zone_labels_to_segments(np.zeros(15), 36, N)
