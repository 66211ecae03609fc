"""Event-triggered spike encoding of one defender's observation (no population coding).

Paper, "Spike-based representation for d-PDP": a defender observing m zones feeds its
MLC-SEFRON 2m input neurons. For 0-based zone z (segment mapping in protocol.geometry):

- input z (defender channel) spikes at 0 ms when a defender is in zone z — always true
  for the observer's own, central zone;
- input m + z (intruder channel) spikes at ``window_ms * min(t_a / horizon_s, 1)``
  where t_a is the intruder's time to arrival, rounded to the ``dt_ms`` grid, so the
  arrival horizon maps onto the SEFRON input window [0, T];
- inputs of empty zones are silent (NaN).

If a zone holds several intruders (only where the world allows it) the earliest one
is encoded. m = 15 is the paper's partial observation (150 degrees), m = 36 the full.
"""

from __future__ import annotations

import functools
import math
from typing import Annotated

import numpy as np
from msgspec import Meta

from dpdp.protocol.fields import FLOAT_MAX, Params
from dpdp.protocol.geometry import zone_segments

__all__ = ["EncodingParams", "encode_observation", "segment_channels", "encode_zones", "zone_labels"]


class EncodingParams(Params, frozen=True):
    """Spike encoding constants.

    Attributes:
        window_ms: SEFRON input window T, ms (docs/design.md §8.1: 3 ms).
        horizon_s: arrival time mapped to the end of the window, s (the 8 s scenario horizon).
        dt_ms: time grid, ms; spike times are rounded to it (docs/design.md §8.1: 0.01 ms).
    """

    window_ms: Annotated[float, Meta(gt=0.0, le=FLOAT_MAX)] = 3.0
    horizon_s: Annotated[float, Meta(gt=0.0, le=FLOAT_MAX)] = 8.0
    dt_ms: Annotated[float, Meta(gt=0.0, le=FLOAT_MAX)] = 0.01

    def spike_time(self, time_to_arrival):
        """Intruder-channel spike time in ms for a time to arrival in s (clipped to the window)."""
        frac = np.clip(np.asarray(time_to_arrival, dtype=float) / self.horizon_s, 0.0, 1.0)
        return np.round(frac * self.window_ms / self.dt_ms) * self.dt_ms


def _segments(values, n_segments: int, what: str) -> np.ndarray:
    seg = np.asarray(values, dtype=np.int64).reshape(-1)
    if seg.size and (seg.min() < 0 or seg.max() >= n_segments):
        raise ValueError(f"{what} segment out of range 0..{n_segments - 1}: {seg.tolist()}")
    return seg


def segment_channels(
    n_segments: int, defender_segments, intruder_segments, times_to_arrival, params: EncodingParams
) -> tuple[np.ndarray, np.ndarray]:
    """Per-segment channel values: defender spikes (0 or NaN) and intruder spikes (ms or NaN).

    Raises ValueError for a segment outside 0..n_segments-1 (numpy would wrap a negative
    index silently); receivers check segments before they get here (docs/protocol.md §9).
    """
    dseg = _segments(defender_segments, n_segments, "defender")
    iseg = _segments(intruder_segments, n_segments, "intruder")
    dch = np.full(n_segments, np.nan)
    dch[dseg] = 0.0
    ich = np.full(n_segments, np.inf)
    np.minimum.at(ich, iseg, params.spike_time(times_to_arrival))
    ich[np.isinf(ich)] = np.nan
    return dch, ich


def encode_zones(
    observer_segment: int, m: int, defender_channel: np.ndarray, intruder_channel: np.ndarray
) -> np.ndarray:
    """The 2m-input spike vector of a defender in ``observer_segment`` (defender channel first)."""
    idx = zone_segments(observer_segment, m, defender_channel.shape[0])
    return np.concatenate([defender_channel[idx], intruder_channel[idx]])


def encode_observation(
    n_segments: int,
    m: int,
    own_segment: int,
    defender_segments,
    intruder_segments,
    times_to_arrival,
    params: EncodingParams,
) -> np.ndarray:
    """The 2m input spike times (ms, NaN silent) of a defender in ``own_segment`` observing m zones.

    ``defender_segments``: the other defenders' segments (any may lie outside the view;
    only observed zones are encoded); ``intruder_segments`` / ``times_to_arrival`` (s): the
    intruders. The one road from an observation to spikes: the defender (from its
    Observation message) and the data set (from a scenario) both call it.
    """
    # ``encode_zones(segment_channels(...))`` on Python lists: a view is a few dozen numbers,
    # and the array calls cost more than the work (same values, same errors)
    n = n_segments
    own = int(own_segment)
    dseg = [own] + _int_list(defender_segments)
    iseg = _int_list(intruder_segments)
    for what, seg in (("defender", dseg), ("intruder", iseg)):
        if seg and (min(seg) < 0 or max(seg) >= n):
            raise ValueError(f"{what} segment out of range 0..{n - 1}: {seg}")
    times = _spike_times(params, times_to_arrival)
    dch = [math.nan] * n
    for sg in dseg:
        dch[sg] = 0.0
    ich = [math.inf] * n
    for sg, t in zip(iseg, times, strict=True):
        if t < ich[sg]:  # the earliest intruder of a segment (np.minimum.at)
            ich[sg] = t
    zones = _zone_list(own, m, n)
    return np.array([dch[z] for z in zones] + [math.nan if ich[z] == math.inf else ich[z] for z in zones])


def _int_list(values) -> list[int]:
    """``values`` as a list of Python ints (a list or tuple of ints as it is; anything else
    through ``np.asarray(values, dtype=np.int64)``)."""
    if type(values) in (list, tuple) and all(type(v) is int for v in values):
        return list(values)
    return np.asarray(values, dtype=np.int64).reshape(-1).tolist()


def _spike_times(params: EncodingParams, times_to_arrival) -> list[float]:
    """``params.spike_time`` of each time, as a list: the same operations on Python floats
    (``round``: half to even, as numpy's) for a list or tuple of positive finite floats,
    numpy's for anything else."""
    if type(times_to_arrival) in (list, tuple):
        h, w, dt = params.horizon_s, params.window_ms, params.dt_ms
        out = []
        for t in times_to_arrival:
            if type(t) is not float or not 0.0 < t < math.inf:
                break
            frac = t / h
            out.append(round((frac if frac < 1.0 else 1.0) * w / dt) * dt)
        else:
            return out
    return np.asarray(params.spike_time(times_to_arrival)).reshape(-1).tolist()


@functools.lru_cache(maxsize=1024)
def _zone_list(own: int, m: int, n: int) -> list[int]:
    """``zone_segments(own, m, n)`` as a list (read only)."""
    return zone_segments(own, m, n).tolist()


def zone_labels(observer_segment: int, m: int, assigned_segments, n_segments: int) -> np.ndarray:
    """The m-zone label vector: 1 where the defender is assigned an intruder in that zone's segment.

    Assigned segments outside the observed zones cannot be labelled and are dropped.
    """
    seg = np.zeros(n_segments, dtype=np.uint8)
    seg[np.asarray(assigned_segments, dtype=np.int64)] = 1
    return seg[zone_segments(observer_segment, m, n_segments)]
