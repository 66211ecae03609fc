"""Zone labels to per-segment effective labels (the paper's neighbour effect).

The paper (section "Trajectory generation from MLC-SEFRON output") refines a
defender's MLC-SEFRON prediction l_j for segment s_j with its neighbours and drops
segments with no intruder:

    l_eff_j = l_j + alpha * (l_{j+1} + l_{j-1})   if an intruder is present in s_j,
    l_eff_j = 0                                    otherwise,

with alpha in [0, 1] (alpha = 0: no neighbour effect). Segment indices are cyclic
(segment n-1 neighbours segment 0). Labels come per *zone* of the observing defender;
``zone_labels_to_segments`` maps them onto the global segments with
``protocol.geometry.zone_segments``. Segments the defender does not observe get label
0, so at the edge of a partial view (m < n) the unseen neighbour contributes nothing;
an unseen segment next to a labelled one, where a shared observation reports an
intruder, gets alpha times that label (the defender knows the intruder from its
neighbours and may bid on it).

The values are 0/1 labels in the paper's pipeline, where only intruders with l_eff > 0
may be bid on and l_eff weights the bid cost (``agents.cbba_tasks.PaperCostScore``),
and calibrated confidences in the priority pipeline, where l_eff is the bonus weight
(``agents.cbba_tasks.PriorityScore``; ``agents.defender_core``).
"""

from __future__ import annotations

import numpy as np

from dpdp.protocol.geometry import zone_segments

__all__ = ["zone_labels_to_segments", "effective_labels"]


def zone_labels_to_segments(zone_labels, observer_segment: int, n_segments: int) -> np.ndarray:
    """Scatter an observer's zone labels onto the n global segments.

    ``zone_labels`` has shape (m,) with m = number of observed zones (1..n); zone z
    (0-based) is segment ``zone_segments(observer_segment, m, n)[z]``. Returns a float64
    array of shape (n,); segments outside the observer's view are 0.
    """
    labels = np.asarray(zone_labels, dtype=np.float64)
    if labels.ndim != 1:
        raise ValueError(f"zone_labels must be 1-D, got shape {labels.shape}")
    if not 0 <= int(observer_segment) < n_segments:
        raise ValueError(f"observer_segment {observer_segment} outside 0..{n_segments - 1}")
    if not np.all(np.isfinite(labels)):
        raise ValueError("zone_labels must be finite")
    segs = zone_segments(int(observer_segment), labels.shape[0], n_segments)
    out = np.zeros(n_segments, dtype=np.float64)
    out[segs] = labels
    return out


def effective_labels(segment_labels, intruder_present, alpha: float) -> np.ndarray:
    """Effective labels l_eff (paper, eq. of l^eff_j), shape (n,), float64.

    l_eff_j = l_j + alpha * (l_{(j+1) mod n} + l_{(j-1) mod n}) where
    ``intruder_present[j]`` is true, else 0. ``alpha`` must lie in [0, 1].
    For n = 2 both neighbours of a segment are the same segment, counted twice;
    for n = 1 the segment is its own neighbour.
    """
    labels = np.asarray(segment_labels, dtype=np.float64)
    present = np.asarray(intruder_present)
    if labels.ndim != 1 or labels.shape[0] == 0:
        raise ValueError(f"segment_labels must be a non-empty 1-D array, got shape {labels.shape}")
    if present.shape != labels.shape:
        raise ValueError(f"intruder_present shape {present.shape} != segment_labels shape {labels.shape}")
    if present.dtype != np.bool_:
        if not np.all((present == 0) | (present == 1)):
            raise ValueError("intruder_present must be boolean (or 0/1)")
        present = present.astype(bool)
    alpha = float(alpha)
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha={alpha} must be in [0, 1]")
    if not np.all(np.isfinite(labels)):
        raise ValueError("segment_labels must be finite")
    # l[j+1] and l[j-1], cyclic (what np.roll(l, -1) and np.roll(l, 1) give, built directly)
    neighbour_sum = np.concatenate((labels[1:], labels[:1])) + np.concatenate((labels[-1:], labels[:-1]))
    return np.where(present, labels + alpha * neighbour_sum, 0.0)
