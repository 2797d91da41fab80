"""The edges fast path (``protocol.messages._plain_edge``) agrees with the checked path.

The fast path may decline anything (then the checked path decides, with its message), but what it
accepts the checked path must accept too, and build equal values of the same types. Seeded
hypothesis items: valid ones near every bound, and each field replaced by hostile values
(bools, NaN, infinities, huge integers, bytes, non-ASCII and too long names, missing and extra
fields, empirical distributions).
"""

from __future__ import annotations

import math
from typing import Any

import msgpack
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import protocol.messages as messages
from protocol.distributions import MAX_ABS_PARAMETER
from protocol.messages import (
    MAX_DISTANCE_M,
    EdgeReport,
    Edges,
    RemoteProtocolError,
    decode,
    encode,
)

HOSTILE: list[Any] = [
    True,
    False,
    None,
    math.nan,
    math.inf,
    -math.inf,
    2**64,
    -(2**64),
    MAX_ABS_PARAMETER,
    -MAX_ABS_PARAMETER,
    MAX_ABS_PARAMETER * (1 + 1e-15),
    -0.0,
    -1.0,
    0,
    1,
    "1",
    b"x",
    [],
    {},
    "é",
    "a" * 65,
    "a/b",
    "@x",
]

numbers = st.one_of(
    st.floats(-2 * MAX_ABS_PARAMETER, 2 * MAX_ABS_PARAMETER),
    st.sampled_from([math.nan, math.inf, -math.inf]),
    st.integers(-(2**70), 2**70),
    st.sampled_from([MAX_ABS_PARAMETER, -MAX_ABS_PARAMETER, 0.0, -0.0, 1e-300]),
)
plain = st.one_of(
    st.floats(-MAX_ABS_PARAMETER, MAX_ABS_PARAMETER),
    st.integers(-1000, 1000),
    st.sampled_from([MAX_ABS_PARAMETER, -MAX_ABS_PARAMETER, 0.0, -0.0]),
)
names = st.one_of(
    st.sampled_from(["range", "bearing", "latency_ms", "", "a" * 64]),
    st.sampled_from(["a" * 65, "é" * 33, "é", "\ud800"]),
    st.text(max_size=70),
)
good_names = st.sampled_from(["range", "bearing", "latency_ms", "power_a", "", "a" * 64])
anything = st.one_of(st.sampled_from(HOSTILE), numbers, names)


# Strategies are built once, here: a strategy made inside a composite is built and validated
# again at every draw, most of these tests' time (the examples drawn are the same).
_KINDS = st.sampled_from(["normal", "uniform", "constant"])


@st.composite
def valid_distribution(draw: st.DrawFn) -> dict[str, Any]:
    kind = draw(_KINDS)
    if kind == "normal":
        return {"dist": "normal", "mean": draw(plain), "std": abs(draw(plain))}
    if kind == "uniform":
        low, high = sorted([draw(plain), draw(plain)])
        return {"dist": "uniform", "low": low, "high": high}
    return {"dist": "constant", "value": draw(plain)}


_COST_MAPS = st.dictionaries(good_names, valid_distribution(), max_size=3)
_ERROR_MAPS = st.dictionaries(good_names, valid_distribution(), min_size=1, max_size=3)
_TARGETS = st.sampled_from(["7", "r-2", "a" * 64])
_DISTANCES = st.floats(0.0, 10.0) | st.integers(0, 10)
_TARGET_KINDS = st.sampled_from(["robot", "landmark"])
_CHANGES = st.integers(0, 21)
_BAD_DISTANCES = anything | st.sampled_from([MAX_DISTANCE_M, MAX_DISTANCE_M * 1.01, -0.0, -1e-300])
_BAD_TARGET_KINDS = st.sampled_from(["x", b"robot", 1, None, True])
_EXTRA_FIELDS = st.sampled_from(["extra", b"mean", "samples"])
_ANY_DISTRIBUTION = valid_distribution() | anything
_ERROR_OR_COST = st.sampled_from(["error", "cost"])
_SAMPLES = st.lists(plain | numbers, max_size=3)


@st.composite
def edge_item(draw: st.DrawFn, *, mutate: bool = True) -> Any:
    """A valid item, and (``mutate``) half the time one hostile change to it."""
    item: dict[Any, Any] = {
        "target": draw(_TARGETS),
        "config": draw(good_names),
        "error": draw(_ERROR_MAPS),
    }
    if draw(st.booleans()):
        item["cost"] = draw(_COST_MAPS)
    if draw(st.booleans()):
        item["distance_m"] = draw(_DISTANCES)
    if draw(st.booleans()):
        item["target_kind"] = draw(_TARGET_KINDS)
    change = draw(_CHANGES) if mutate else 21  # 11 and above: no change
    specs = [spec for name in ("error", "cost") for spec in item.get(name, {}).values()]
    if change == 0:
        return draw(anything)
    if change == 1:
        item[draw(st.sampled_from(sorted(item)))] = draw(anything)
    elif change == 2:
        del item[draw(st.sampled_from(sorted(item)))]
    elif change == 3:
        item["distance_m"] = draw(_BAD_DISTANCES)
    elif change == 4:
        item["target_kind"] = draw(_BAD_TARGET_KINDS)
    elif change in (5, 6) and specs:
        spec = draw(st.sampled_from(specs))
        spec[draw(st.sampled_from(sorted(spec)))] = draw(anything)
    elif change == 7 and specs:
        spec = draw(st.sampled_from(specs))
        spec[draw(_EXTRA_FIELDS)] = draw(anything)
    elif change == 8 and specs:
        spec = draw(st.sampled_from(specs))
        del spec[draw(st.sampled_from(sorted(spec)))]
    elif change == 9:
        item["error"][draw(names)] = draw(_ANY_DISTRIBUTION)
    elif change == 10:
        item[draw(_ERROR_OR_COST)] = {"e": {"dist": "empirical", "samples": draw(_SAMPLES)}}
    return item


def checked(item: Any, monkeypatch: pytest.MonkeyPatch) -> EdgeReport | Exception:
    with monkeypatch.context() as patch:
        patch.setattr(messages, "_plain_edge", lambda item: None)
        try:
            return EdgeReport.from_wire(item, "edges.edges[0]", True)
        except RemoteProtocolError as err:
            return err


def same_values(a: Any, b: Any) -> bool:
    """Equal, with the same types and float signs all the way down."""
    if type(a) is not type(b):
        return False
    if isinstance(a, float):
        return math.copysign(1.0, a) == math.copysign(1.0, b) and a == b
    if isinstance(a, dict):
        return list(a) == list(b) and all(same_values(a[k], b[k]) for k in a)
    if isinstance(a, tuple | list):
        return len(a) == len(b) and all(same_values(x, y) for x, y in zip(a, b, strict=True))
    # Records: dataclasses (messages) and msgspec structs (edge reports, distributions).
    fields = getattr(a, "__dataclass_fields__", None) or getattr(a, "__struct_fields__", None)
    if fields is not None:
        return all(same_values(getattr(a, f), getattr(b, f)) for f in fields)
    return bool(a == b)


@settings(max_examples=400, derandomize=True, deadline=None)
@given(edge_item())
def test_fast_path_accepts_only_what_the_checked_path_accepts_and_builds_the_same_values(
    item: Any,
) -> None:
    fast = messages._plain_edge(item)
    with pytest.MonkeyPatch.context() as patch:
        slow = checked(item, patch)
    if fast is None:
        return
    assert isinstance(slow, EdgeReport), f"the fast path accepted what was rejected: {slow}"
    assert same_values(fast, slow)


@settings(max_examples=200, derandomize=True, deadline=None)
@given(edge_item())
def test_decoding_an_edges_message_rejects_with_the_checked_paths_reason(item: Any) -> None:
    body = {"robot": "1", "stamp": 1.0, "seq": 3, "edges": [item]}
    try:
        payload = msgpack.packb({"v": 1, "kind": "edges", "body": body}, use_bin_type=True)
    except (OverflowError, UnicodeEncodeError):
        assume(False)  # what no peer can send: an integer beyond 64 bits, a lone surrogate
    with pytest.MonkeyPatch.context() as patch:
        expected = checked(item, patch)
    if isinstance(expected, Exception):
        with pytest.raises(RemoteProtocolError) as caught:
            decode(payload)
        assert str(caught.value) == str(expected)
    else:
        message = decode(payload)
        assert isinstance(message, Edges)
        assert same_values(message.edges[0], expected)
        assert decode(encode(message)) == message


@settings(max_examples=100, derandomize=True, deadline=None)
@given(edge_item(mutate=False))
def test_every_plain_valid_item_takes_the_fast_path(item: Any) -> None:
    fast = messages._plain_edge(item)
    assert fast is not None
    with pytest.MonkeyPatch.context() as patch:
        assert same_values(fast, checked(item, patch))


# One report of a Kinect robot's heartbeat, as agents send them.
TYPICAL_EDGE: dict[str, Any] = {
    "target": "2",
    "target_kind": "robot",
    "config": "kinect_rgbd",
    "error": {
        "bearing": {"dist": "normal", "mean": 0.0016, "std": 0.0012},
        "range": {"dist": "normal", "mean": 0.019, "std": 0.014},
    },
    "cost": {
        "latency_ms": {"dist": "uniform", "low": 33, "high": 50.0},
        "power_a": {"dist": "constant", "value": 1.0},
    },
    "distance_m": 1.2,
}


def test_a_typical_heartbeat_takes_the_fast_path() -> None:
    item = dict(TYPICAL_EDGE)
    fast = messages._plain_edge(item)
    assert fast is not None
    with pytest.MonkeyPatch.context() as patch:
        assert same_values(fast, checked(item, patch))
    assert type(fast.cost["latency_ms"].low) is float  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"std": True}, "edges.edges[].error: component 'range': std must be a number"),
        ({"std": -1e-300}, "edges.edges[].error: component 'range': std must be >= 0"),
        ({"mean": math.nan}, "edges.edges[].error: component 'range': mean must be finite"),
        ({"mean": 2**63}, "edges.edges[].error: component 'range': mean must be within"),
        ({"extra": 1}, "edges.edges[].error: component 'range': normal: unexpected field"),
    ],
)
def test_a_bad_distribution_is_still_named_by_field(change: dict[str, Any], reason: str) -> None:
    spec = {"dist": "normal", "mean": 0.01, "std": 0.01} | change
    item = {"target": "2", "config": "c", "error": {"range": spec}}
    body = {"robot": "1", "stamp": 1.0, "seq": 3, "edges": [item]}
    payload = msgpack.packb({"v": 1, "kind": "edges", "body": body}, use_bin_type=True)
    with pytest.raises(RemoteProtocolError) as caught:
        decode(payload)
    assert str(caught.value).startswith(reason)
