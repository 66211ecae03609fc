import math

import numpy as np
import pytest

from dpdp.protocol.geometry import (
    arc_between,
    arc_between1,
    arc_from_angle,
    arc_from_angle1,
    central_zone,
    leg_feasible,
    leg_feasible1,
    segment_centre,
    segment_gap,
    segment_of_angle,
    segment_of_angle1,
    segment_zone,
    segment_zone1,
    wrap_angle,
    wrap_angle1,
    zone_segments,
)

W = 2 * math.pi / 36


def test_arc_distances_by_hand():
    assert arc_between(0, 0, 36) == 0.0
    assert arc_between(0, 1, 36) == pytest.approx(W)
    assert arc_between(0, 35, 36) == pytest.approx(W)  # wrap-around: one step clockwise
    assert arc_between(2, 34, 36) == pytest.approx(4 * W)
    assert arc_between(0, 18, 36) == pytest.approx(math.pi)  # opposite side
    assert arc_between(5, 24, 36) == pytest.approx(17 * W)
    assert segment_gap(35, 0, 36) == 1


def test_arc_matrix_is_symmetric_and_bounded():
    a = np.arange(36)
    d = arc_between(a[:, None], a[None, :], 36)
    assert np.allclose(d, d.T)
    assert d.max() == pytest.approx(math.pi)
    assert np.all(np.diag(d) == 0)


def test_segment_of_angle_and_centres():
    assert segment_of_angle(segment_centre(7, 36), 36) == 7
    assert segment_of_angle(-1e-12, 36) == 35
    assert segment_of_angle(2 * math.pi, 36) == 0
    assert segment_of_angle(W * 3 - 1e-9, 36) == 2


def test_central_zone_matches_paper():
    # ceil((m + 1) / 2), 1-based: 8 for m = 15 (paper: z8), 19 for m = 36
    assert central_zone(15) == 7
    assert central_zone(36) == 18
    assert central_zone(1) == 0


def test_zone_segments_partial_wraps_anticlockwise():
    segs = zone_segments(2, 15, 36)
    assert segs[7] == 2
    assert list(segs[:7]) == [31, 32, 33, 34, 35, 0, 1]
    assert list(segs[8:]) == [3, 4, 5, 6, 7, 8, 9]
    assert list(segment_zone(2, [31, 2, 9, 10, 30], 15, 36)) == [0, 7, 14, -1, -1]


def test_zone_segments_full_covers_every_segment_once():
    for c in range(36):
        segs = zone_segments(c, 36, 36)
        assert sorted(segs) == list(range(36))
        assert segs[18] == c
        assert np.all(segment_zone(c, segs, 36, 36) == np.arange(36))


@pytest.mark.parametrize("n", [15, 36, 100])
def test_scalar_forms_are_the_vectorised_rules_bit_for_bit(n):
    """arc_between1 / arc_from_angle1 / leg_feasible1 (CBBA's hot loop) give exactly the
    floats and verdicts of the vectorised forms, over many random inputs (angles of any
    winding, legs on the tolerance's edge)."""
    rng = np.random.default_rng(n)
    a, b = rng.integers(0, n, 4000), rng.integers(0, n, 4000)
    angles = np.concatenate([rng.uniform(-20, 20, 2000), segment_centre(rng.integers(0, n, 2000), n)])
    vec = arc_between(a, b, n)
    assert [arc_between1(int(x), int(y), n) for x, y in zip(a, b)] == vec.tolist()
    vec = arc_from_angle(angles, b, n)
    assert [arc_from_angle1(float(x), int(y), n) for x, y in zip(angles, b)] == vec.tolist()
    d, speed = vec, rng.uniform(0.1, 3.0, 4000)
    budget = np.where(rng.random(4000) < 0.5, d / speed, rng.uniform(0, 3, 4000))  # half exactly on the edge
    assert [leg_feasible1(float(x), float(v), float(t)) for x, v, t in zip(d, speed, budget)] == leg_feasible(
        d, speed, budget
    ).tolist()


@pytest.mark.parametrize("n", [7, 36, 100])
def test_scalar_angle_and_zone_forms_are_the_vectorised_rules_bit_for_bit(n):
    """wrap_angle1 / segment_of_angle1 / segment_zone1 (the world's observations) give
    exactly the values of the vectorised forms: angles of any winding, segment borders,
    multiples of pi and signed zeros."""
    rng = np.random.default_rng(n)
    border = np.arange(-3 * n, 3 * n) * (2 * math.pi / n)
    angles = np.concatenate([rng.uniform(-50, 50, 4000), border, border + 1e-15, [-0.0, 0.0, 2 * math.pi, -1e-300]])
    assert [wrap_angle1(float(x)) for x in angles] == wrap_angle(angles).tolist()
    assert [segment_of_angle1(float(x), n) for x in angles] == segment_of_angle(angles, n).tolist()
    for m in sorted({1, 5, min(15, n), n}):
        for own in range(n):
            assert [segment_zone1(own, s, m, n) for s in range(n)] == segment_zone(own, np.arange(n), m, n).tolist()
