"""Seed-stream derivation shared by every process of a run.

Every random stream of the project is derived from the run seed alone:

    stream(seed, Stream.X, i, j, ...) = np.random.Generator(
        np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(Stream.X, i, j, ...))))

so any process can rebuild any stream it needs without coordination, streams never
overlap (distinct spawn keys), and adding a stream later does not shift the others.
The integer ids below are part of the protocol: **never renumber or reuse one**; add new
streams with new ids (changing an id changes every result of that stream).

Conventional indices (callers may add more, but keep the order fixed):

- ``SCENARIO``    (episode,)                          initial positions, intruder arrivals
- ``CHANNEL``     (episode, tick, round, sender, receiver)  link fates, see ``channel.link_fate``
- ``TRAIN_ORDER`` (purpose,)                          training-side draws (SMOTE: purpose 1_000_000)
- ``DATASET``     (k,)                                small test data sets drawn apart from SCENARIO
- ``FAULTS``      (episode,)                          which defenders a fault sweep kills

Retired ids, never to be reused: 4 (WEIGHT_INIT), 5 (DEFENDER), 6 (WORLD), 8 (EVALUATION).
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np

__all__ = ["Stream", "seed_sequence", "stream"]


class Stream(IntEnum):
    """Fixed stream ids (the first spawn-key entry). Never renumber."""

    SCENARIO = 1
    CHANNEL = 2
    TRAIN_ORDER = 3
    DATASET = 7
    FAULTS = 9


_STREAM_IDS = {s: s for s in Stream}


def _as_uint(x: object, what: str) -> int:
    if type(x) is int and x >= 0:
        return x
    if isinstance(x, bool) or not isinstance(x, (int, np.integer)):
        raise TypeError(f"{what} must be an int, got {type(x).__name__}")
    v = int(x)
    if v < 0:
        raise ValueError(f"{what} must be >= 0, got {v}")
    return v


def seed_sequence(seed: int, name: Stream | str, *indices: int) -> np.random.SeedSequence:
    """``SeedSequence(seed, spawn_key=(Stream[name], *indices))``; all entries ints >= 0."""
    sid = Stream[name] if isinstance(name, str) else _STREAM_IDS.get(name) or Stream(name)
    key = (int(sid),) + tuple(_as_uint(i, "stream index") for i in indices)
    return np.random.SeedSequence(_as_uint(seed, "seed"), spawn_key=key)


def stream(seed: int, name: Stream | str, *indices: int) -> np.random.Generator:
    """The generator of stream ``name`` at ``indices`` for run ``seed`` (PCG64)."""
    return np.random.Generator(np.random.PCG64(seed_sequence(seed, name, *indices)))
