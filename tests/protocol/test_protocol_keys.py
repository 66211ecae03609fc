"""Key expressions: exact layout, parsing, run isolation."""

from __future__ import annotations

import itertools

import pytest

from dpdp.protocol import keys
from dpdp.protocol.transport import key_expr_intersects
from dpdp.protocol.zenoh_bus import zenoh_intersects


def test_layout_is_exact():
    assert keys.prefix("r1") == "dpdp/v8/r1"
    assert keys.world_key("r1") == "dpdp/v8/r1/world"
    assert keys.captures_key("r1") == "dpdp/v8/r1/captures"
    assert keys.obs_key("r1", 3) == "dpdp/v8/r1/obs/3"
    assert keys.to_world_key("r1", 0) == "dpdp/v8/r1/to_world/0"
    assert keys.peer_key("r1", 12) == "dpdp/v8/r1/peer/12"
    assert keys.peer_wildcard("r1") == "dpdp/v8/r1/peer/*"
    assert keys.to_world_wildcard("r1") == "dpdp/v8/r1/to_world/*"
    assert keys.obs_wildcard("r1") == "dpdp/v8/r1/obs/*"
    assert keys.alive_key("r1", "defender", 2) == "dpdp/v8/r1/alive/defender/2"
    assert keys.alive_key("r1", "world", 0) == "dpdp/v8/r1/alive/world/0"
    assert keys.alive_wildcard("r1") == "dpdp/v8/r1/alive/*/*"
    assert keys.alive_wildcard("r1", "defender") == "dpdp/v8/r1/alive/defender/*"
    assert keys.run_wildcard("r1") == "dpdp/v8/r1/**"


def test_parse_round_trip():
    run = "Run_2.b-3"
    cases = [
        (keys.world_key(run), ("world", "world", None)),
        (keys.captures_key(run), ("captures", "world", None)),
        (keys.obs_key(run, 4), ("obs", "defender", 4)),
        (keys.to_world_key(run, 5), ("to_world", "defender", 5)),
        (keys.peer_key(run, 6), ("peer", "defender", 6)),
        (keys.alive_key(run, "defender", 7), ("alive", "defender", 7)),
        (keys.alive_key(run, "world", 0), ("alive", "world", 0)),
    ]
    for key, (channel, role, ident) in cases:
        info = keys.parse_key(key)
        assert (info.run_id, info.channel, info.role, info.ident) == (run, channel, role, ident)
    assert keys.parse_alive(keys.alive_key(run, "defender", 9)) == ("defender", 9)
    with pytest.raises(ValueError):
        keys.parse_alive(keys.peer_key(run, 9))


@pytest.mark.parametrize(
    "bad",
    ["", "a/b", "a*", "**", "$x", "a#", "a?", "a b", "x" * 65, "é", "a\n"],
)
def test_bad_run_ids_rejected(bad):
    with pytest.raises(ValueError):
        keys.validate_run_id(bad)
    with pytest.raises(ValueError):
        keys.world_key(bad)


@pytest.mark.parametrize(
    "bad",
    [
        "dpdp/v2/r/world",
        "dpdp/v8/r/worlds",
        "dpdp/v8/r/peer/01",
        "dpdp/v8/r/peer/-1",
        "dpdp/v8/r/peer/x",
        "dpdp/v8/r/alive/router/1",
        "dpdp/v8/r/alive/defender",
        "other/v1/r/world",
        "dpdp/v8/r/obs/1/2",
        "dpdp/v8/a*b/world",
    ],
)
def test_parse_rejects_foreign_keys(bad):
    with pytest.raises(ValueError):
        keys.parse_key(bad)


@pytest.mark.parametrize("bad", [-1, True, 1.0, "1"])
def test_bad_ids_rejected(bad):
    with pytest.raises(ValueError):
        keys.peer_key("r", bad)
    with pytest.raises(ValueError):
        keys.alive_key("r", "defender", bad)
    with pytest.raises(ValueError):
        keys.alive_key("r", "robot", 1)


def _all_keys(run: str) -> list[str]:
    return [
        keys.world_key(run),
        keys.obs_key(run, 1),
        keys.to_world_key(run, 1),
        keys.peer_key(run, 1),
        keys.alive_key(run, "defender", 1),
        keys.alive_key(run, "world", 0),
    ]


def _all_wildcards(run: str) -> list[str]:
    return [
        keys.run_wildcard(run),
        keys.peer_wildcard(run),
        keys.obs_wildcard(run),
        keys.to_world_wildcard(run),
        keys.alive_wildcard(run),
        keys.alive_wildcard(run, "defender"),
    ]


def test_two_runs_never_overlap():
    runs = ["run1", "run10", "run1-b", "Run1", "run1.", "r"]
    for a, b in itertools.permutations(runs, 2):
        for w in _all_wildcards(a):
            for k in _all_keys(b) + _all_wildcards(b):
                assert not key_expr_intersects(w, k), (w, k)
                assert not zenoh_intersects(w, k), (w, k)
    # and within one run the wildcards do select their keys
    run = "run1"
    assert all(key_expr_intersects(keys.run_wildcard(run), k) for k in _all_keys(run))
    assert key_expr_intersects(keys.peer_wildcard(run), keys.peer_key(run, 3))
    assert not key_expr_intersects(keys.peer_wildcard(run), keys.obs_key(run, 3))
    assert key_expr_intersects(keys.alive_wildcard(run), keys.alive_key(run, "world", 0))
    assert not key_expr_intersects(keys.alive_wildcard(run, "defender"), keys.alive_key(run, "world", 0))


def test_parsed_keys_are_remembered_boundedly_and_bad_ones_never():
    """A node hears a few keys over and over: each is parsed once. A flood of distinct keys
    cannot grow the table past its bound, and a key that does not parse is refused every time."""
    keys._PARSED.clear()
    k = keys.peer_key("run-1", 3)
    first = keys.parse_key(k)
    assert keys.parse_key(k) is first and first == keys.KeyInfo("run-1", "peer", "defender", 3)
    for i in range(keys._PARSED_MAX + 10):
        assert keys.parse_key(keys.peer_key("run-1", i)).ident == i
        assert len(keys._PARSED) <= keys._PARSED_MAX
    bad = f"dpdp/v{keys.PROTOCOL_VERSION}/run-1/peer/x"
    for _ in range(2):
        with pytest.raises(ValueError):
            keys.parse_key(bad)
    assert bad not in keys._PARSED
