"""The one-pass edges decoder (``protocol.messages._decode_edges``) agrees with the checked path.

It may decline anything (then the checked path -- msgpack, then ``Edges.from_body`` -- decides,
with its message), but what it accepts the checked path must accept too, with equal values of
the same types. Seeded hypothesis payloads: valid messages, one hostile change to a field of
the envelope, the body or an edge, and raw bytes changed in a valid payload; plus the msgpack
cases a schema decoder could read differently (duplicate keys, a second tag, deep nesting,
trailing bytes, bin strings, extension types).
"""

from __future__ import annotations

import math
from typing import Any

import msgpack
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import protocol.messages as messages
from protocol.keys import is_valid_chunk
from protocol.messages import (
    MAX_EDGES,
    MAX_SEQ,
    Edges,
    Message,
    RemoteProtocolError,
    decode,
    encode,
)
from tests.unit.test_messages_edges_fast import TYPICAL_EDGE, anything, edge_item, same_values

ROBOT_IDS = st.sampled_from(["1", "r-9", "b" * 64])  # never a target of edge_item


def checked(payload: bytes, kind: str = "edges") -> Message | str:
    """The checked path's verdict on a ``kind`` message: the message, or the error text."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setitem(messages._ONE_PASS, kind, lambda payload: None)
        try:
            return decode(payload, expected=kind)
        except RemoteProtocolError as err:
            return str(err)


def agree(payload: bytes, kind: str = "edges") -> Any:
    """Assert both paths agree on ``payload``; the one-pass decoder's message, if it took it."""
    fast = messages._ONE_PASS[kind](payload)
    expected = checked(payload, kind)
    if fast is not None:
        assert not isinstance(expected, str), f"the one-pass decoder accepted: {expected}"
        assert same_values(fast, expected)
    try:
        got: Message | str = decode(payload, expected=kind)
    except RemoteProtocolError as err:
        got = str(err)
    if isinstance(expected, str):
        assert got == expected
    else:
        assert not isinstance(got, str) and same_values(got, expected)
        assert decode(encode(got), expected=kind) == got
    return fast


def pack(envelope: Any) -> bytes:
    try:
        return msgpack.packb(envelope, use_bin_type=True)
    except (OverflowError, UnicodeEncodeError, TypeError):
        assume(False)  # what no peer can send: an integer beyond 64 bits, a lone surrogate
        raise AssertionError from None


# Built once (not at every draw, which cost most of the time; the examples are the same).
_ITEMS = st.lists(
    edge_item(mutate=False), max_size=4, unique_by=lambda i: (i["target"], i["config"])
)
_STAMPS = st.floats(-1e11, 1e11) | st.integers(-(10**11), 10**11)
_SEQS = st.integers(0, MAX_SEQ)
_CHANGES = st.integers(0, 16)
_ENVELOPE_FIELDS = st.sampled_from(["v", "kind", "body", "extra"])
_VERSIONS = st.sampled_from([True, 1.0, 2, 0, -1, "1", None])
_BODY_FIELDS = st.sampled_from(["robot", "stamp", "seq", "edges", "term", "x"])
_BODY_VALUES = anything | st.sampled_from([1e11, -1e11, 1e11 + 1, MAX_SEQ, MAX_SEQ + 1, -1])
_HOSTILE_ITEMS = edge_item()
_BAD_ROBOTS = st.sampled_from(["", "@x", "a/b", "a b", "é", "a\x00", "a" * 65, "ü" * 40])
_BAD_ROBOTS |= st.text(max_size=6)
_BAD_TARGETS = st.sampled_from(["", "@x", "a/b", "a*", "a\n", "é", "\u2028", "a" * 65])
_BAD_TARGETS |= st.text(max_size=6)
_BAD_CONFIGS = st.sampled_from(["é" * 32, "é" * 33, "a" * 64, "a" * 65])
_BAD_EDGES = st.sampled_from([(), None, {}, "x", [None], [[]]])
_OTHER_KINDS = st.sampled_from(["pose", "detections", b"edges", "Edges"])
_SPEC_FIELDS = st.sampled_from(["extra", b"mean", "samples", "value", "low", "std"])


@st.composite
def edges_envelope(draw: st.DrawFn, *, mutate: bool = True) -> Any:
    """A valid edges envelope, and (``mutate``) most of the time one hostile change to it."""
    robot = draw(ROBOT_IDS)
    items = draw(_ITEMS)
    body: dict[Any, Any] = {
        "robot": robot,
        "stamp": draw(_STAMPS),
        "seq": draw(_SEQS),
        "edges": items,
    }
    if draw(st.booleans()):
        body["term"] = draw(_SEQS)
    envelope: dict[Any, Any] = {"v": 1, "kind": "edges", "body": body}
    change = draw(_CHANGES) if mutate else 16  # 14 and above: no change
    specs = [
        spec for item in items for name in ("error", "cost") for spec in item.get(name, {}).values()
    ]
    if change == 0:
        envelope[draw(_ENVELOPE_FIELDS)] = draw(anything)
    elif change == 1:
        envelope["v"] = draw(_VERSIONS)
    elif change == 2:
        body[draw(_BODY_FIELDS)] = draw(_BODY_VALUES)
    elif change == 3:
        del body[draw(st.sampled_from(sorted(body)))]
    elif change == 4 and items:
        items[draw(st.integers(0, len(items) - 1))] = draw(_HOSTILE_ITEMS)  # hostile half the time
    elif change == 5 and items:
        items[0] = {**items[0], "target": robot}  # an edge to itself
    elif change == 6 and items:
        items.append(dict(items[0]))  # a duplicate pair
    elif change == 7:
        body["robot"] = draw(_BAD_ROBOTS)
    elif change == 8 and items:
        items[0]["target"] = draw(_BAD_TARGETS)
    elif change == 9 and items:
        items[0]["config"] = draw(_BAD_CONFIGS)
    elif change == 10:
        body["edges"] = draw(_BAD_EDGES)
    elif change == 11:
        envelope["kind"] = draw(_OTHER_KINDS)
    elif change == 12 and specs:  # a field more, or one of another kind's
        spec = draw(st.sampled_from(specs))
        spec[draw(_SPEC_FIELDS)] = draw(anything)
    elif change == 13 and specs:  # a field changed or gone
        spec = draw(st.sampled_from(specs))
        key = draw(st.sampled_from(sorted(spec)))
        if draw(st.booleans()):
            del spec[key]
        else:
            spec[key] = draw(anything)
    return envelope


@settings(max_examples=500, derandomize=True, deadline=None)
@given(edges_envelope())
def test_the_one_pass_decoder_gives_the_checked_paths_verdict_and_values(envelope: Any) -> None:
    agree(pack(envelope))


@settings(max_examples=100, derandomize=True, deadline=None)
@given(edges_envelope(mutate=False))
def test_every_plain_valid_message_takes_the_one_pass_decoder(envelope: Any) -> None:
    names = [
        name
        for item in envelope["body"]["edges"]
        for name in (item["config"], *item["error"], *item.get("cost", {}))
    ]
    assert all(name.isascii() for name in names)  # non-ASCII names take the checked path
    assert agree(pack(envelope)) is not None


@settings(max_examples=300, derandomize=True, deadline=None)
@given(
    edges_envelope(mutate=False),
    st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), min_size=1, max_size=4),
    st.sampled_from(["replace", "insert", "delete", "truncate"]),
)
def test_changed_bytes_get_the_same_verdict_on_both_paths(
    envelope: Any, changes: list[tuple[int, int]], how: str
) -> None:
    data = bytearray(pack(envelope))
    for position, value in changes:
        k = position % len(data)
        if how == "replace":
            data[k] = value
        elif how == "insert":
            data.insert(k, value)
        elif how == "delete" and len(data) > 1:
            del data[k]
        else:
            del data[k:]
            break
    agree(bytes(data))


def _map(*pairs: tuple[Any, Any]) -> bytes:
    """A msgpack map of ``pairs`` as given: duplicate keys kept (msgpack.packb cannot)."""
    assert len(pairs) < 16
    raw = bytes([0x80 | len(pairs)])
    for key, value in pairs:
        raw += key if isinstance(key, bytes) else msgpack.packb(key, use_bin_type=True)
        raw += value if isinstance(value, bytes) else msgpack.packb(value, use_bin_type=True)
    return raw


def _envelope(edge: bytes, *, body: tuple[tuple[Any, Any], ...] = ()) -> bytes:
    edges = bytes([0x91]) + edge  # a list of one edge
    fields = (("robot", "1"), ("stamp", 1.0), ("seq", 3), ("edges", edges), *body)
    return _map(("v", 1), ("kind", "edges"), ("body", _map(*fields)))


NORMAL = {"dist": "normal", "mean": 0.01, "std": 0.002}


def _edge(*error: tuple[Any, Any]) -> bytes:
    return _map(("target", "2"), ("config", "c"), ("error", _map(*error)))


@pytest.mark.parametrize(
    "payload",
    [
        # the tag twice: msgpack keeps the last one (a uniform without its fields)
        _envelope(
            _edge(
                (
                    "range",
                    _map(("dist", "normal"), ("mean", 1.0), ("std", 1.0), ("dist", "uniform")),
                )
            )
        ),
        # a field twice: the last one counts, on both paths
        _envelope(
            _edge(("range", _map(("dist", "normal"), ("mean", 1.0), ("std", 1.0), ("mean", 5.0))))
        ),
        _envelope(
            _edge(("range", _map(("dist", "normal"), ("mean", 1.0), ("std", -1.0), ("std", 1.0))))
        ),
        # a component twice: the last one counts, in the first one's place
        _envelope(
            _edge(
                ("range", NORMAL), ("bearing", NORMAL), ("range", {"dist": "constant", "value": 2})
            )
        ),
        # body fields twice, the first invalid or the last
        _envelope(_edge(("range", NORMAL)), body=(("seq", -1), ("seq", 4))),
        _envelope(_edge(("range", NORMAL)), body=(("seq", 4), ("seq", -1))),
        _envelope(_edge(("range", NORMAL)), body=(("robot", "2"),)),  # then an edge to itself
        # keys and strings of other types
        _envelope(
            _edge(("range", _map(("dist", "normal"), (b"mean", 1.0), ("mean", 1.0), ("std", 1.0))))
        ),
        _envelope(_edge((b"range", NORMAL))),
        _envelope(_edge(("range", _map(("dist", b"normal"), ("mean", 1.0), ("std", 1.0))))),
        _envelope(_edge(("range", NORMAL)), body=(("term", msgpack.ExtType(1, b"x")),)),
        _envelope(_edge(("range", NORMAL)), body=(("stamp", msgpack.Timestamp(1, 0)),)),
        _envelope(_edge(("range", NORMAL)), body=(("stamp", 2**64 - 1),)),
        # an unknown field whose key or value is not valid UTF-8 (msgpack rejects the payload)
        _envelope(_edge(("range", NORMAL)), body=((b"\xa2\x80x", 1),)),
        _envelope(_edge(("range", NORMAL)), body=(("x", b"\xa2\x80x"),)),
        _map(("v", 1), ("kind", "edges"), ("body", b"\xc0"), (b"\xa1\xff", 0)),
        # a known field's key as bin rather than str (the checked path misses the field)
        _envelope(_edge(("range", NORMAL)), body=((b"\xc4\x04term", 1),)),
        _map((b"\xc4\x01v", 1), ("kind", "edges"), ("body", _map())),
        # deep nesting where unknown fields are skipped, and garbage after the message
        _envelope(_edge(("range", NORMAL)), body=(("x", bytes([0x91]) * 100_000 + b"\xc0"),)),
        _envelope(_edge(("range", NORMAL))) + b"\xc0",
        _envelope(_edge(("range", NORMAL)))[:-1],
    ],
)
def test_msgpack_corner_cases_get_the_same_verdict_on_both_paths(payload: bytes) -> None:
    agree(payload)


def test_a_typical_heartbeat_takes_the_one_pass_decoder() -> None:
    calibrated = {"dist": "empirical", "samples": [1, 2.5]}
    item = {**TYPICAL_EDGE, "cost": {**TYPICAL_EDGE["cost"], "calibrated": calibrated}}
    body = {"robot": "1", "stamp": 1.0, "seq": 3, "edges": [item], "term": 5}
    fast = agree(pack({"v": 1, "kind": "edges", "body": body}))
    assert fast is not None
    assert type(fast.edges[0].cost["latency_ms"].low) is float  # type: ignore[attr-defined]
    assert fast.edges[0].cost["calibrated"].samples == (1.0, 2.5)  # type: ignore[attr-defined]


def test_a_message_at_every_bound_takes_the_one_pass_decoder() -> None:
    item = {
        "target": "t" * 64,
        "config": "c" * 64,
        "error": {f"e{k}": {"dist": "normal", "mean": -1e6, "std": 1e6} for k in range(16)},
        "cost": {f"c{k}": {"dist": "uniform", "low": 1e6, "high": 1e6} for k in range(16)},
        "distance_m": messages.MAX_DISTANCE_M,
    }
    edges = [{**item, "config": f"{k}" + "c" * 60} for k in range(MAX_EDGES)]
    body = {
        "robot": "r" * 64,
        "stamp": -1e11,
        "seq": MAX_SEQ,
        "edges": edges[:100],
        "term": MAX_SEQ,
    }
    assert agree(pack({"v": 1, "kind": "edges", "body": body})) is not None
    body["edges"] = edges  # large enough for the re-encoding check: the checked path only
    payload = pack({"v": 1, "kind": "edges", "body": body})
    assert len(payload) > messages._REENCODE_CHECK_BYTES
    assert isinstance(decode(payload, expected="edges"), Edges)


def test_a_non_ascii_name_is_valid_and_decoded_by_the_checked_path() -> None:
    item = {"target": "2", "config": "caméra", "error": {"portée": NORMAL}}
    payload = pack(
        {"v": 1, "kind": "edges", "body": {"robot": "1", "stamp": 1.0, "seq": 3, "edges": [item]}}
    )
    assert messages._decode_edges(payload) is None
    message = decode(payload, expected="edges")
    assert isinstance(message, Edges) and message.edges[0].config == "caméra"


ids = st.lists(
    st.one_of(
        st.sampled_from(["1", "r-2", "@", "@a", "a@", "", "a/b", "\x00", "a\x00", "é", " ", "#"]),
        st.text(max_size=4),
    ),
    max_size=5,
)


@settings(max_examples=500, derandomize=True, deadline=None)
@given(ids)
def test_the_bulk_id_check_is_the_per_id_rule(values: list[str]) -> None:
    expected = all(v.isascii() and is_valid_chunk(v) for v in values)
    assert messages._valid_ascii_ids(values) == expected


def test_a_forged_nan_or_infinite_weight_is_rejected_by_the_one_pass_decoder() -> None:
    for bad in (math.nan, math.inf, -math.inf, 1e6 * (1 + 1e-15), True):
        item = {
            "target": "2",
            "config": "c",
            "error": {"r": {"dist": "normal", "mean": bad, "std": 0}},
        }
        payload = pack(
            {
                "v": 1,
                "kind": "edges",
                "body": {"robot": "1", "stamp": 1.0, "seq": 3, "edges": [item]},
            }
        )
        assert messages._decode_edges(payload) is None
        with pytest.raises(RemoteProtocolError, match=r"edges\.edges\[\]\.error: component 'r'"):
            decode(payload, expected="edges")
