import math

import numpy as np
import pytest

from dpdp.protocol.geometry import segment_centre
from dpdp.worldsim.episode import execute_plans
from dpdp.worldsim.motion import fly_chain, intruder_radius, signed_arc
from dpdp.worldsim.scenario import Scenario

W = 2 * math.pi / 36


def sc(defenders, segs, times, speed=1.0):
    return Scenario(36, speed, np.array(defenders), np.array(segs), np.array(times, dtype=float))


def test_intruder_reaches_perimeter_at_arrival_time():
    assert intruder_radius(2.0, 2.0, 0.25) == 1.0
    assert intruder_radius(2.0, 0.0, 0.25) == pytest.approx(1.5)


def test_signed_arc_takes_shorter_way():
    assert signed_arc(segment_centre(0, 36), segment_centre(35, 36)) == pytest.approx(-W)
    assert signed_arc(segment_centre(35, 36), segment_centre(1, 36)) == pytest.approx(2 * W)


def test_motion_respects_speed_limit_and_waits():
    # 3 segments away at 1 rad/s takes 3W = 0.5236 s; the defender then waits until t = 2
    tr = fly_chain(float(segment_centre(0, 36)), 0.0, [3], [2.0], 1.0, 36)
    assert tr.angle_at(3 * W) == pytest.approx(segment_centre(3, 36))
    assert tr.angle_at(0.5 * 3 * W) == pytest.approx(segment_centre(0, 36) + 1.5 * W)
    assert tr.angle_at(1.9) == pytest.approx(segment_centre(3, 36))
    speeds = np.abs(np.diff(tr.angles)) / np.diff(tr.times)
    assert np.all(speeds <= 1.0 + 1e-12)


def test_motion_wraps_clockwise_through_zero():
    tr = fly_chain(float(segment_centre(1, 36)), 0.0, [34], [5.0], 1.0, 36)
    assert tr.segment_at(5.0, 36) == 34
    assert tr.angles[-1] == pytest.approx(segment_centre(1, 36) - 3 * W)  # went clockwise, 3 steps


def test_unreachable_task_is_skipped_not_an_error():
    # segment 18 is pi away: needs pi s at 1 rad/s, only 1 s available; the next task is still served
    s = sc([0], [18, 2], [1.0, 4.0])
    out = execute_plans(s, [[0, 1]])
    assert list(out.captured) == [False, True]
    assert out.success == 50.0


def test_capture_in_passing_counts():
    # flying 0 -> 4 passes segment 2 at t = 2W / 1.0 ... intruder 0 arrives in seg 2 just then
    t_pass = 2 * W
    s = sc([0], [2, 4], [t_pass, 3.0])
    out = execute_plans(s, [[1]])
    assert list(out.captured) == [True, True]
    assert list(out.captor) == [0, 0]


def test_exactly_tight_leg_is_captured():
    s = sc([0], [6], [6 * W], speed=1.0)
    assert execute_plans(s, [[0]]).captured[0]
    s_late = sc([0], [6], [6 * W * 0.999], speed=1.0)
    assert not execute_plans(s_late, [[0]]).captured[0]


def test_bad_plans_rejected():
    s = sc([0, 5], [1, 2], [1.0, 2.0])
    with pytest.raises(ValueError, match="one per defender"):
        execute_plans(s, [[0]])
    with pytest.raises(ValueError, match="out of range"):
        execute_plans(s, [[7], []])
    with pytest.raises(ValueError, match="plans of defenders 0 and 1"):
        execute_plans(s, [[0], [0]])


def test_angle_at1_is_np_interp_bit_for_bit():
    """Trajectory.angle_at1 (the world's per-tick read) is np.interp's arithmetic on one
    time: exactly its value at, between, before and after breakpoints, waits included."""
    rng = np.random.default_rng(5)
    for _ in range(300):
        k = int(rng.integers(1, 7))
        times = np.sort(np.cumsum(rng.random(k) * rng.choice([0.0, 0.3, 2.0], k)))  # zero-length legs too
        tr = fly_chain(0.0, 0.0, [], [], 1.0, 36)
        tr = type(tr)(times, rng.normal(0, 5, k))
        ts = np.concatenate([rng.uniform(times[0] - 1, times[-1] + 1, 50), times])
        assert [tr.angle_at1(float(t)) for t in ts] == tr.angle_at(ts).tolist()
