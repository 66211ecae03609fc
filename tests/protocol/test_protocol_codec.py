"""Codec: round trips, golden bytes, strict rejection with typed errors, fuzzing."""

from __future__ import annotations

import dataclasses
import math
import pathlib
import random
import re
import struct

import msgpack
import numpy as np
import pytest
from protocol_samples import SAMPLES

from dpdp.protocol import codec
from dpdp.protocol.channel import ChannelParams
from dpdp.protocol.codec import PROTOCOL_VERSION, decode, encode
from dpdp.protocol.errors import MalformedMessage, ProtocolError, UnknownKind, VersionMismatch
from dpdp.protocol.messages import MESSAGE_TYPES, Bids, Observation

DOC = (pathlib.Path(__file__).resolve().parents[2] / "docs" / "protocol.md").read_text()

# Golden envelope bytes of SAMPLES, protocol version 8. If one of these changes, the wire
# format changed: bump codec.PROTOCOL_VERSION (and docs/protocol.md), then regenerate.
GOLDEN_HEX = {
    "hello": "83a16ba568656c6c6fa17608a16285ab646566656e6465725f696403b06f62736572766174696f6e5f6d6f6465a77061727469616cac6d6f64656c5f646967657374ab7368613235363a61623132ad636f6e6669675f646967657374a66366673a3966a3706964cd1092",
    "welcome": "83a16ba777656c636f6d65a17608a16283ab646566656e6465725f696403a86163636570746564c3a6726561736f6ea0",
    "episode_start": "83a16bad657069736f64655f7374617274a17608a1628ca672756e5f6964a572756e2d37a7657069736f646502a473656564cd3039ad636f6e6669675f646967657374a66366673a3966ab6e5f646566656e6465727304aa6e5f7365676d656e747324ae646566656e6465725f7370656564cb3fe0000000000000a67469636b5f73cb3fa999999999999aa76368616e6e656c89a46c6f7373cb3fb999999999999aac6c6174656e63795f6b696e64a7756e69666f726dae6c6174656e63795f726f756e647302aa6c6174656e63795f6d73cb4024000000000000ae6c6174656e63795f6d735f6d6178cb4049000000000000a87065725f6c696e6b9192a4312d3e3085a46c6f7373cb3ff0000000000000ac6c6174656e63795f6b696e64a46e6f6e65ae6c6174656e63795f726f756e647300aa6c6174656e63795f6d73cb0000000000000000ae6c6174656e63795f6d735f6d6178cb0000000000000000a9706172746974696f6e90b3706172746974696f6e5f66726f6d5f7469636b00b1706172746974696f6e5f746f5f7469636bc0af6d61785f636262615f726f756e647314ab74696d696e675f6d6f6465a86c6f636b73746570a5616c69766593000103",
    "observation": "83a16bab6f62736572766174696f6ea17608a1628aa7657069736f646502a47469636b07a674696d655f73cb3fd6666666666666ab646566656e6465725f696401a96f776e5f616e676c65cb3fee666666666666ab6f776e5f7365676d656e7405a9646566656e6465727392920002920309a9696e7472756465727392930b06cb3ff4000000000000930403cb3fe0000000000000ab61756374696f6e5f6964739302040ba5616c69766593000103",
    "shared_observation": "83a16bb27368617265645f6f62736572766174696f6ea17608a16285a673656e64657201a7657069736f646502a47469636b07a5616e676c65cb3fe0000000000000a9696e7472756465727391930b06cb3ff4000000000000",
    "bids": "83a16ba462696473a17608a1628aa673656e64657201a7657069736f646502a47469636b07a5726f756e6403a87461736b5f69647392040ba17992cb3fe8000000000000cb3fe0000000000000a17a9201ffa8735f6167656e747393000103a7735f74696d657393cb4000000000000000cb4008000000000000cb3ff0000000000000a76368616e676564c3",
    "round_done": "83a16baa726f756e645f646f6e65a17608a16286a673656e64657201a7657069736f646502a47469636b07a5726f756e6403a76368616e676564c2a470617468920b04",
    "auction_end": "83a16bab61756374696f6e5f656e64a17608a16283a7657069736f646502a47469636b07a5726f756e6404",
    "capture": "83a16ba763617074757265a17608a16285a7657069736f646502a47469636b09a674696d655f73cb3fdccccccccccccdab696e7472756465725f69640bab646566656e6465725f696401",
    "episode_end": "83a16bab657069736f64655f656e64a17608a16285a7657069736f646502a8636170747572656403a5746f74616c04af737563636573735f70657263656e74cb4052c00000000000ad7265636f72645f646967657374a67265633a3737",
    "leave": "83a16ba56c65617665a17608a16283a4726f6c65a8646566656e646572a673656e64657201a6726561736f6ea873687574646f776e",
}

# The same messages as an outside client writes them from docs/protocol.md with plain msgpack:
# the envelope map k, v, b; each body's fields in the order of the document's table (§2, §2.1);
# sequences as arrays, floats as float64.
_LINK = {"loss": 1.0, "latency_kind": "none", "latency_rounds": 0, "latency_ms": 0.0, "latency_ms_max": 0.0}
PLAIN_BODIES = {
    "hello": {
        "defender_id": 3,
        "observation_mode": "partial",
        "model_digest": "sha256:ab12",
        "config_digest": "cfg:9f",
        "pid": 4242,
    },
    "welcome": {"defender_id": 3, "accepted": True, "reason": ""},
    "episode_start": {
        "run_id": "run-7",
        "episode": 2,
        "seed": 12345,
        "config_digest": "cfg:9f",
        "n_defenders": 4,
        "n_segments": 36,
        "defender_speed": 0.5,
        "tick_s": 0.05,
        "channel": {
            "loss": 0.1,
            "latency_kind": "uniform",
            "latency_rounds": 2,
            "latency_ms": 10.0,
            "latency_ms_max": 50.0,
            "per_link": [["1->0", _LINK]],
            "partition": [],
            "partition_from_tick": 0,
            "partition_to_tick": None,
        },
        "max_cbba_rounds": 20,
        "timing_mode": "lockstep",
        "alive": [0, 1, 3],
    },
    "observation": {
        "episode": 2,
        "tick": 7,
        "time_s": 0.35,
        "defender_id": 1,
        "own_angle": 0.95,
        "own_segment": 5,
        "defenders": [[0, 2], [3, 9]],
        "intruders": [[11, 6, 1.25], [4, 3, 0.5]],
        "auction_ids": [2, 4, 11],
        "alive": [0, 1, 3],
    },
    "shared_observation": {"sender": 1, "episode": 2, "tick": 7, "angle": 0.5, "intruders": [[11, 6, 1.25]]},
    "bids": {
        "sender": 1,
        "episode": 2,
        "tick": 7,
        "round": 3,
        "task_ids": [4, 11],
        "y": [0.75, 0.5],
        "z": [1, -1],
        "s_agents": [0, 1, 3],
        "s_times": [2.0, 3.0, 1.0],
        "changed": True,
    },
    "round_done": {"sender": 1, "episode": 2, "tick": 7, "round": 3, "changed": False, "path": [11, 4]},
    "auction_end": {"episode": 2, "tick": 7, "round": 4},
    "capture": {"episode": 2, "tick": 9, "time_s": 0.45, "intruder_id": 11, "defender_id": 1},
    "episode_end": {"episode": 2, "captured": 3, "total": 4, "success_percent": 75.0, "record_digest": "rec:77"},
    "leave": {"role": "defender", "sender": 1, "reason": "shutdown"},
}


def _doc_fields(kind: str) -> list[str]:
    """The field names of ``kind`` in the order of docs/protocol.md's §2 table."""
    section = DOC[DOC.index("## 2. Message kinds") : DOC.index("### 2.1")]
    (row,) = re.findall(rf"^\| `{kind}` \|[^|]*\|(.*)\|$", section, flags=re.M)
    return [m.group(1) for m in re.finditer(r"(?:^|; )`([a-z_]+)`", row.strip())]


def _doc_channel_fields() -> list[str]:
    section = DOC[DOC.index("### 2.1") : DOC.index("## 3.")]
    return re.findall(r"^\| `([a-z_]+)` \|", section, flags=re.M)


def _raw(msg) -> dict:
    return msgpack.unpackb(encode(msg), raw=False)


def _pack(env) -> bytes:
    return msgpack.packb(env, use_bin_type=True)


def _f64(*xs: float) -> bytes:
    """Float64 items back to back in one bin (version 6's packed lists)."""
    return struct.pack(f"<{len(xs)}d", *xs)


def _body_variant(kind: str, **changes) -> bytes:
    env = _raw(SAMPLES[kind])
    env["b"].update(changes)
    return _pack(env)


def test_samples_cover_every_kind():
    assert set(SAMPLES) == set(MESSAGE_TYPES) == set(GOLDEN_HEX)
    assert len(MESSAGE_TYPES) == 11
    for kind, cls in MESSAGE_TYPES.items():
        assert cls.KIND == kind


@pytest.mark.parametrize("kind", sorted(SAMPLES))
def test_round_trip(kind):
    msg = SAMPLES[kind]
    back = decode(encode(msg))
    assert back == msg
    assert type(back) is type(msg)
    # tuples are rebuilt, never lists, at any depth
    for f in dataclasses.fields(back):
        v = getattr(back, f.name)
        assert not isinstance(v, list)
        if isinstance(v, tuple):
            assert all(not isinstance(x, list) for x in v)
    assert hash(back) == hash(msg)


@pytest.mark.parametrize("kind", sorted(SAMPLES))
def test_golden_bytes(kind):
    assert encode(SAMPLES[kind]).hex() == GOLDEN_HEX[kind]
    assert decode(bytes.fromhex(GOLDEN_HEX[kind])) == SAMPLES[kind]


@pytest.mark.parametrize("kind", sorted(SAMPLES))
def test_plain_msgpack_and_the_document_write_and_read_every_kind(kind):
    """An outside client with only msgpack and docs/protocol.md: the body it writes, with the
    document's fields in the document's order, packs to the golden bytes, and the golden
    bytes unpack to exactly that body."""
    body = PLAIN_BODIES[kind]
    assert list(body) == _doc_fields(kind)
    if kind == "episode_start":
        assert list(body["channel"]) == _doc_channel_fields()[:9] and list(_LINK) == _doc_channel_fields()[:5]
    frame = msgpack.packb({"k": kind, "v": 8, "b": body})
    assert frame.hex() == GOLDEN_HEX[kind]
    assert msgpack.unpackb(bytes.fromhex(GOLDEN_HEX[kind])) == {"k": kind, "v": 8, "b": body}
    assert decode(frame) == SAMPLES[kind]


def test_envelope_layout():
    env = msgpack.unpackb(encode(SAMPLES["auction_end"]), raw=False)
    assert list(env) == ["k", "v", "b"]
    assert env == {"k": "auction_end", "v": PROTOCOL_VERSION, "b": {"episode": 2, "tick": 7, "round": 4}}
    assert PROTOCOL_VERSION == 8
    # keys and fields in any order decode (a client's map may be ordered differently)
    shuffled = {"b": {"round": 4, "episode": 2, "tick": 7}, "v": 8, "k": "auction_end"}
    assert decode(_pack(shuffled)) == SAMPLES["auction_end"]


def test_channel_fields_left_out_take_their_defaults():
    """docs/protocol.md §2.1: a ``channel`` map, and each ``per_link`` map, may leave out fields."""
    env = _raw(SAMPLES["episode_start"])
    env["b"]["channel"] = {"loss": 0.25, "per_link": [["2->0", {"latency_kind": "fixed", "latency_rounds": 1}]]}
    ch = decode(_pack(env)).channel
    assert ch.loss == 0.25 and ch.latency_kind == "none" and ch.latency_ms_max == 0.0
    assert ch.for_link(2, 0).latency_rounds == 1 and ch.for_link(2, 0).loss == 0.0


def test_numpy_inputs_encode_like_python():
    py = SAMPLES["bids"]
    npb = Bids(
        sender=np.int64(1),
        episode=np.int32(2),
        tick=np.uint8(7),
        round=np.int16(3),
        task_ids=np.array([4, 11]),
        y=np.array([0.75, 0.5], dtype=np.float32),
        z=np.array([1, -1]),
        s_agents=np.arange(4)[[0, 1, 3]],
        s_times=np.array([2, 3, 1]),
        changed=np.bool_(True),
    )
    assert npb == py
    assert encode(npb) == encode(py)
    assert type(npb.y[0]) is float and type(npb.task_ids[0]) is int and type(npb.changed) is bool


def test_int_accepted_for_float_and_becomes_float():
    msg = decode(_body_variant("observation", time_s=3))
    assert msg.time_s == 3.0 and type(msg.time_s) is float
    msg = decode(_body_variant("episode_start", defender_speed=2))
    assert msg.defender_speed == 2.0 and type(msg.defender_speed) is float


def test_big_seed_round_trips():
    m = dataclasses.replace(SAMPLES["episode_start"], seed=2**64 - 1)
    assert decode(encode(m)).seed == 2**64 - 1
    with pytest.raises(MalformedMessage, match="seed"):
        dataclasses.replace(SAMPLES["episode_start"], seed=2**64)


# ---- envelope errors -------------------------------------------------------------------


@pytest.mark.parametrize(
    "data, field",
    [
        (b"", "<envelope>"),
        (b"\xc1", "<envelope>"),  # reserved msgpack byte
        (encode(SAMPLES["round_done"]) + b"\x00", "<envelope>"),  # trailing bytes
        (encode(SAMPLES["round_done"])[:-1], "<envelope>"),  # truncated
        (_pack([1, "round_done", {}]), "<envelope>"),
        (_pack({"v": PROTOCOL_VERSION, "k": "round_done"}), "<envelope>.b"),
        (_pack({"k": "round_done", "b": {}}), "<envelope>.v"),
        (_pack({"v": PROTOCOL_VERSION, "b": {}}), "<envelope>.k"),
        (_pack({"v": PROTOCOL_VERSION, "k": "round_done", "b": {}, "x": 0}), "<envelope>.x"),
        (_pack({1: 1}), "<envelope>"),  # int map key
        (_pack({"v": "1", "k": "round_done", "b": {}}), "<envelope>.v"),
        (_pack({"v": True, "k": "round_done", "b": {}}), "<envelope>.v"),
        (_pack({"v": PROTOCOL_VERSION, "k": "round_done", "b": [1]}), "<body>"),
    ],
)
def test_envelope_malformed(data, field):
    with pytest.raises(MalformedMessage) as ei:
        decode(data)
    assert ei.value.field == field


@pytest.mark.parametrize("v", [0, 1, 2, 3, 4, 5, 6, 7, 9, -1, 99])
def test_version_mismatch(v):
    env = _raw(SAMPLES["round_done"])
    env["v"] = v
    with pytest.raises(VersionMismatch) as ei:
        decode(_pack(env))
    assert ei.value.got == v and ei.value.expected == PROTOCOL_VERSION


@pytest.mark.parametrize("k", ["nope", "plan", "Plan", "", 5, None, b"plan"])  # "plan": gone in v5
def test_unknown_kind(k):
    env = _raw(SAMPLES["round_done"])
    env["k"] = k
    with pytest.raises(UnknownKind):
        decode(_pack(env))


def test_non_bytes_input_rejected():
    with pytest.raises(MalformedMessage):
        decode("not bytes")  # type: ignore[arg-type]


# ---- body errors: every field of every kind ---------------------------------------------


def _top(field: str) -> str:
    return field.split(".")[0].split("[")[0]


@pytest.mark.parametrize("kind", sorted(SAMPLES))
def test_every_missing_field_is_named(kind):
    for f in dataclasses.fields(MESSAGE_TYPES[kind]):
        env = _raw(SAMPLES[kind])
        del env["b"][f.name]
        with pytest.raises(MalformedMessage) as ei:
            decode(_pack(env))
        assert ei.value.field == f.name and "missing" in ei.value.reason


@pytest.mark.parametrize("kind", sorted(SAMPLES))
def test_extra_field_is_named(kind):
    with pytest.raises(MalformedMessage) as ei:
        decode(_body_variant(kind, surprise=1))
    assert ei.value.field == "surprise"


@pytest.mark.parametrize("kind", sorted(SAMPLES))
def test_every_mistyped_field_is_named(kind):
    # A map is the wrong type for every field; a nested parameter map gets a missing field.
    for f in dataclasses.fields(MESSAGE_TYPES[kind]):
        for bad in ({"x": 1}, b"\x00", [[[]]]):
            with pytest.raises(MalformedMessage) as ei:
                decode(_body_variant(kind, **{f.name: bad}))
            assert _top(ei.value.field) == f.name, (f.name, bad, ei.value)


@pytest.mark.parametrize(
    "kind, changes, field",
    [
        ("round_done", {"round": True}, "round"),  # bool is not an int
        ("round_done", {"changed": 1}, "changed"),  # int is not a bool
        ("auction_end", {"tick": 1.0}, "tick"),  # float is not an int
        ("observation", {"own_segment": -1}, "own_segment"),
        ("observation", {"time_s": float("nan")}, "time_s"),
        ("observation", {"time_s": float("inf")}, "time_s"),
        ("observation", {"time_s": -0.5}, "time_s"),
        ("observation", {"intruders": [[11, 6]]}, "intruders[0]"),
        ("observation", {"intruders": [[11, -6, 1.0]]}, "intruders[0][1]"),
        ("observation", {"intruders": [[11, 6, float("nan")]]}, "intruders[0][2]"),
        ("observation", {"intruders": [[1, 6, 1.0], [1, 7, 2.0]]}, "intruders[1]"),
        ("observation", {"defenders": [[3, 9], [0, 2]]}, "defenders[1]"),
        ("observation", {"auction_ids": [2, 11]}, "intruders[1][0]"),  # observed intruder 4 not in play
        ("observation", {"auction_ids": [4, 2, 11]}, "auction_ids[1]"),
        ("observation", {"alive": [0, 0]}, "alive[1]"),
        ("hello", {"observation_mode": "half"}, "observation_mode"),
        ("hello", {"pid": 0}, "pid"),
        ("hello", {"model_digest": "x" * 129}, "model_digest"),
        ("episode_start", {"run_id": ""}, "run_id"),
        ("episode_start", {"tick_s": 0.0}, "tick_s"),
        ("episode_start", {"timing_mode": "fast"}, "timing_mode"),
        ("episode_start", {"alive": [1, 0]}, "alive[1]"),
        ("episode_start", {"alive": [0, 4]}, "alive[1]"),
        ("episode_start", {"max_cbba_rounds": 0}, "max_cbba_rounds"),
        ("bids", {"y": [0.5]}, "y"),
        ("bids", {"z": [1, -2]}, "z[1]"),
        ("bids", {"s_times": [1.0]}, "s_times"),
        ("bids", {"task_ids": [11, 4]}, "task_ids[1]"),
        ("bids", {"task_ids": [4, 1_000_001]}, "task_ids[1]"),
        ("bids", {"y": [0.5, float("-inf")]}, "y[1]"),
        ("bids", {"y": [float("inf"), float("-inf")]}, "y[0]"),
        ("bids", {"y": [0.5, float("nan")]}, "y[1]"),
        ("bids", {"s_times": [1.0, -0.5]}, "s_times[1]"),
        ("bids", {"s_agents": [0, 1_000_001]}, "s_agents[1]"),
        ("bids", {"s_agents": [0, 3, 3]}, "s_agents[2]"),  # a repeat is not increasing
        ("bids", {"y": _f64(0.75, 0.5)}, "y"),  # version 6's packed bin where an array is due
        ("bids", {"z": b"\x01\x00\x00\x00"}, "z"),
        ("bids", {"changed": None}, "changed"),
        ("round_done", {"path": [4, 4]}, "path[1]"),
        ("episode_end", {"success_percent": 100.5}, "success_percent"),
        ("episode_end", {"captured": 5}, "captured"),
        ("leave", {"role": "router"}, "role"),
        ("capture", {"intruder_id": -1}, "intruder_id"),
    ],
)
def test_out_of_range_or_mistyped(kind, changes, field):
    with pytest.raises(MalformedMessage) as ei:
        decode(_body_variant(kind, **changes))
    assert ei.value.field == field


def test_large_finite_floats_decode():
    msg = decode(_body_variant("bids", y=[1e308, 1e308]))
    assert msg.y == (1e308, 1e308)


def test_bids_lists_are_msgpack_arrays():
    """docs/protocol.md §2: the five lists of a bids are plain arrays."""
    body = _raw(SAMPLES["bids"])["b"]
    assert body["task_ids"] == [4, 11] and body["z"] == [1, -1] and body["s_agents"] == [0, 1, 3]
    assert body["y"] == [0.75, 0.5] and body["s_times"] == [2.0, 3.0, 1.0]


def test_bids_lists_round_trip_their_extremes():
    m = dataclasses.replace(
        SAMPLES["bids"], task_ids=(0, 1_000_000), y=(-0.0, 5e-324), z=(-1, 1_000_000), s_agents=(), s_times=()
    )
    back = decode(encode(m))
    assert back == m and math.copysign(1.0, back.y[0]) == -1.0 and back.y[1] == 5e-324
    assert back.s_agents == () and type(back.task_ids) is tuple and type(back.task_ids[0]) is int
    assert _raw(m)["b"]["s_agents"] == []


def test_increasing_sets_name_the_first_item_not_above_the_one_before():
    """From the constructor and from the wire alike; the item's own bounds come first."""
    for ids, field in (((11, 4), "task_ids[1]"), ((4, 4), "task_ids[1]"), ((1, 4, 4), "task_ids[2]")):
        y, z = (0.0,) * len(ids), (-1,) * len(ids)
        with pytest.raises(MalformedMessage, match=rf"^{re.escape(field)}: must be strictly increasing"):
            dataclasses.replace(SAMPLES["bids"], task_ids=ids, y=y, z=z)
        with pytest.raises(MalformedMessage) as ei:
            decode(_body_variant("bids", task_ids=list(ids), y=list(y), z=list(z)))
        assert ei.value.field == field
    with pytest.raises(MalformedMessage, match=r"^task_ids\[0\]: must be <= 1000000"):
        decode(_body_variant("bids", task_ids=[1_000_001, 3]))


@pytest.mark.parametrize(
    "channel_change, field",
    [
        ({"loss": 1.5}, "channel.loss"),
        ({"loss": -0.1}, "channel.loss"),
        ({"loss": float("nan")}, "channel.loss"),
        ({"latency_kind": "gauss"}, "channel.latency_kind"),
        ({"latency_rounds": -1}, "channel.latency_rounds"),
        ({"latency_ms_max": 5.0}, "channel.latency_ms_max"),  # < latency_ms for uniform
        ({"per_link": [["1-0", {"loss": 2}]]}, "channel.per_link[0][1].loss"),
        ({"per_link": [["1-0", {}]]}, "channel.per_link[0][0]"),  # a left-out field takes its default
        (
            {"per_link": [["1>0", _raw(SAMPLES["episode_start"])["b"]["channel"]["per_link"][0][1]]]},
            "channel.per_link[0][0]",
        ),
        ({"extra": 1}, "channel.extra"),
    ],
)
def test_nested_channel_errors(channel_change, field):
    env = _raw(SAMPLES["episode_start"])
    env["b"]["channel"].update(channel_change)
    with pytest.raises(MalformedMessage) as ei:
        decode(_pack(env))
    assert ei.value.field == field


def test_constructor_validates_too():
    with pytest.raises(MalformedMessage, match="own_segment"):
        dataclasses.replace(SAMPLES["observation"], own_segment=-1)
    with pytest.raises(MalformedMessage, match="loss"):
        ChannelParams(loss=2.0)
    with pytest.raises(TypeError):
        encode({"not": "a message"})  # type: ignore[arg-type]


def test_errors_are_value_errors_and_protocol_errors():
    for cls in (VersionMismatch, UnknownKind, MalformedMessage):
        assert issubclass(cls, ProtocolError) and issubclass(cls, ValueError)
    assert codec.ProtocolError is ProtocolError


# ---- fuzz --------------------------------------------------------------------------------


def _check_decode(data: bytes) -> str:
    try:
        msg = decode(data)
    except ProtocolError:
        return "rejected"
    # Whatever decodes must be a valid message that re-encodes to an equal message.
    assert decode(encode(msg)) == msg
    return "accepted"


def _junk(rng: random.Random, depth: int = 0):
    choices = [
        lambda: rng.randint(-(2**63), 2**64 - 1),
        lambda: rng.randint(-3, 40),
        lambda: rng.random() * 10 ** rng.randint(-3, 3),
        lambda: rng.choice([float("nan"), float("inf"), -0.0, 1e308]),
        lambda: rng.choice([True, False, None]),
        lambda: rng.choice(["", "a", "partial", "lockstep", "x" * 300, "1->0", "\u00e9"]),
        lambda: bytes(rng.randrange(256) for _ in range(rng.randint(0, 4))),
        lambda: msgpack.ExtType(rng.randint(0, 127), b"xy"),
        lambda: msgpack.Timestamp(rng.randint(0, 2**32), 0),
    ]
    if depth < 3:
        choices.append(lambda: [_junk(rng, depth + 1) for _ in range(rng.randint(0, 3))])
        choices.append(lambda: {rng.choice(["loss", "a", "tick"]): _junk(rng, depth + 1)})
    return rng.choice(choices)()


def _mutate_structure(rng: random.Random, obj):
    """Replace one random node of a decoded msgpack tree with junk."""
    if isinstance(obj, dict) and obj and rng.random() < 0.8:
        key = rng.choice(list(obj))
        obj[key] = _mutate_structure(rng, obj[key])
        return obj
    if isinstance(obj, list) and obj and rng.random() < 0.8:
        i = rng.randrange(len(obj))
        obj[i] = _mutate_structure(rng, obj[i])
        return obj
    return _junk(rng)


def test_fuzz_random_bytes():
    rng = random.Random(20240601)
    outcomes = {"rejected": 0, "accepted": 0}
    for _ in range(4000):
        data = bytes(rng.randrange(256) for _ in range(rng.randint(0, 80)))
        outcomes[_check_decode(data)] += 1
    assert outcomes["rejected"] == 4000  # random bytes are never a valid envelope
    for data in (b"\x91" * 100_000, b"\xdd\xff\xff\xff\xff", b"\xc7\xff\x01", b"\xdb\xff\xff\xff\x7f"):
        assert _check_decode(data) == "rejected"


def test_fuzz_byte_mutations_of_valid_messages():
    rng = random.Random(7)
    valid = [encode(m) for m in SAMPLES.values()]
    outcomes = {"rejected": 0, "accepted": 0}
    for i in range(6000):
        data = bytearray(rng.choice(valid))
        op = i % 4
        if op == 0:
            for _ in range(rng.randint(1, 3)):
                data[rng.randrange(len(data))] = rng.randrange(256)
        elif op == 1:
            data = data[: rng.randrange(len(data))]
        elif op == 2:
            p = rng.randrange(len(data) + 1)
            data[p:p] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 4)))
        else:
            p = rng.randrange(len(data))
            del data[p : p + rng.randint(1, 4)]
        outcomes[_check_decode(bytes(data))] += 1
    # most mutations must be caught, and some (e.g. a changed digit) still decode
    assert outcomes["rejected"] > 3000
    assert outcomes["accepted"] > 50


def test_fuzz_structural_mutations():
    rng = random.Random(11)
    raws = [msgpack.unpackb(encode(m), raw=False) for m in SAMPLES.values()]
    outcomes = {"rejected": 0, "accepted": 0}
    for _ in range(4000):
        env = _mutate_structure(rng, msgpack.unpackb(msgpack.packb(rng.choice(raws)), raw=False))
        try:
            data = msgpack.packb(env, use_bin_type=True)
        except (TypeError, ValueError, OverflowError):
            continue
        outcomes[_check_decode(data)] += 1
    assert outcomes["rejected"] > 2000
    assert sum(outcomes.values()) > 3500


def _outcome(fn, *args):
    try:
        return "ok", fn(*args)
    except MalformedMessage as exc:
        return "error", exc.field


def _python_value(rng: random.Random, value):
    """``value`` as a caller may pass it: numpy scalars and arrays, lists, or junk."""
    r = rng.random()
    if r < 0.15:
        return _junk(rng)
    if isinstance(value, bool):
        return np.bool_(value) if r < 0.5 else value
    if isinstance(value, int):
        return rng.choice([np.int64(value), np.int32(value) if abs(value) < 2**31 else value, float(value), value + 1])
    if isinstance(value, float):
        return rng.choice([np.float64(value), np.float32(value), int(value), -value, math.nan])
    if isinstance(value, tuple) and value and r < 0.6:
        return rng.choice(
            [
                list(value),
                np.asarray(value) if not isinstance(value[0], tuple) else list(value),
                value[:-1],
                value + value[-1:],
            ]
        )
    return value


def _plain(value):
    """``value`` as plain msgpack carries it: numpy values as Python scalars and lists,
    structs as maps; TypeError for what msgpack has no plain form of (extension types)."""
    if isinstance(value, (np.ndarray, np.generic)):
        return value.tolist()
    if type(value) in (list, tuple):
        return [_plain(x) for x in value]
    if type(value) is dict:
        return {k: _plain(x) for k, x in value.items()}
    if isinstance(value, ChannelParams):
        return msgpack.unpackb(msgpack.packb(_raw(dataclasses.replace(SAMPLES["episode_start"], channel=value))))["b"][
            "channel"
        ]
    if value is None or type(value) in (int, float, str, bool, bytes):
        return value
    raise TypeError(type(value).__name__)


def test_construction_and_decoding_follow_one_rule():
    """6,000 random constructions of every kind, with numpy scalars and arrays, lists and junk
    in their fields: a construction succeeds exactly when the same values, sent as plain
    msgpack, decode, to an equal message with canonical Python types, or both name the same
    field."""
    rng = random.Random(9)
    kinds = sorted(SAMPLES)
    outcomes = {"ok": 0, "error": 0}
    for _ in range(6000):
        msg = SAMPLES[rng.choice(kinds)]
        cls = type(msg)
        values = {f.name: getattr(msg, f.name) for f in dataclasses.fields(msg)}
        for name in rng.sample(sorted(values), rng.randint(1, 3)):
            values[name] = _python_value(rng, values[name])
        built = _outcome(lambda: cls(**values))
        try:
            body = {k: _plain(v) for k, v in values.items()}
            data = _pack({"k": cls.KIND, "v": PROTOCOL_VERSION, "b": body})
        except (TypeError, ValueError, OverflowError):
            continue
        decoded = _outcome(decode, data)
        assert built == decoded, (cls.KIND, values)
        if built[0] == "ok":
            assert encode(built[1]) == encode(decoded[1])
            for name in values:
                v = getattr(built[1], name)
                assert type(v) in (int, float, bool, str, tuple, ChannelParams), (name, type(v))
        outcomes[built[0]] += 1
    assert outcomes["ok"] > 1500 and outcomes["error"] > 1500


def test_nan_never_decodes_anywhere():
    # Every float field of every sample set to NaN is rejected and named.
    for kind, msg in SAMPLES.items():
        for f in dataclasses.fields(msg):
            if isinstance(getattr(msg, f.name), float):
                with pytest.raises(MalformedMessage) as ei:
                    decode(_body_variant(kind, **{f.name: math.nan}))
                assert ei.value.field == f.name


def test_observation_from_numpy_arrays_round_trip():
    rng = np.random.default_rng(3)
    ids = rng.permutation(50)[:5]
    obs = Observation(
        episode=0,
        tick=1,
        time_s=0.05,
        defender_id=0,
        own_angle=np.float64(1.5),
        own_segment=int(rng.integers(36)),
        defenders=np.stack([np.arange(1, 4), rng.integers(0, 36, 3)], axis=1),
        intruders=tuple(zip(ids, rng.integers(0, 36, 5), rng.random(5) * 3)),
        auction_ids=np.sort(ids),
        alive=np.arange(4),
    )
    back = decode(encode(obs))
    assert back == obs
    assert all(type(x) is int for x, _, _ in back.intruders)


def test_the_documented_example_is_the_codec_s_bytes():
    """docs/protocol.md's worked example (AuctionEnd) and the kinds it lists are this codec's."""
    from dpdp.protocol.messages import AuctionEnd

    doc = DOC
    (hexed,) = re.findall(r"^= ([0-9a-f]+)$", doc, flags=re.M)
    assert bytes.fromhex(hexed) == encode(AuctionEnd(episode=2, tick=7, round=4))
    assert f"# dpdp wire protocol, version {PROTOCOL_VERSION}" in doc
    listed = set(re.findall(r"^\| `([a-z_]+)` \| (?:world|defender|either)", doc, flags=re.M))
    assert listed == set(MESSAGE_TYPES)
