"""The one-pass measurements decoder (``protocol.messages._decode_measurements``) agrees with the
checked path (``Measurements.from_body``).

It may decline anything (then the checked path decides, with its message), but what it accepts
the checked path must accept too, with equal values of the same types. Seeded hypothesis
payloads: valid messages, one hostile change to a field of the envelope, the body or a report,
covariances at the limits of symmetry and positive semi-definiteness, and raw bytes changed in a
valid payload.
"""

from __future__ import annotations

import math
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.messages import MAX_SEQ, MeasurementReport, Measurements, decode, encode
from tests.unit import test_messages_edges_decoder as edges_decoder
from tests.unit.test_messages_detections_decoder import (
    COVARIANCES,
    SCALES,
    SEEDS,
    SIZES,
    STAMPS,
    coordinates,
    covariance,
)
from tests.unit.test_messages_edges_decoder import _map as raw_map
from tests.unit.test_messages_edges_decoder import pack
from tests.unit.test_messages_edges_fast import anything

TARGETS = ["7", "r-2", "a" * 64, "L1"]
CONFIGS = ["kinect_rgbd", "", "c" * 64, "laser"]


def agree(payload: bytes) -> Measurements | None:
    """Assert both paths agree on ``payload``; the one-pass decoder's message, if it took it."""
    fast = edges_decoder.agree(payload, "measurements")
    assert fast is None or isinstance(fast, Measurements)
    return fast


# Strategies are built once, here: one built inside a composite is built and validated again
# at every draw, which cost most of these tests' time (the examples drawn are the same).
_VARIANCES = st.floats(0.0, 1e6) | st.integers(0, 1000)


@st.composite
def valid_covariance(draw: st.DrawFn, size: int) -> list[list[Any]]:
    """Positive semi-definite, well inside the limit (or singular, within rounding)."""
    if draw(st.booleans()):
        return [[draw(_VARIANCES) if i == j else 0 for j in range(size)] for i in range(size)]
    rng = np.random.default_rng(draw(SEEDS))
    scale = draw(SCALES)
    a = rng.normal(size=(size, size)) * math.sqrt(scale)
    if draw(st.booleans()) and size > 1:
        a[:, 0] = a[:, 1]  # singular
    matrix = a @ a.T
    rows: list[list[Any]] = (0.5 * (matrix + matrix.T)).tolist()
    return rows


_VALID_COVARIANCES = {size: valid_covariance(size) for size in (1, 2, 3)}
_PAIRS = st.lists(st.tuples(st.sampled_from(TARGETS), st.sampled_from(CONFIGS)), unique=True)
_ROBOTS = st.sampled_from(["1", "r-9", "b" * 64])
_SEQS = st.integers(0, MAX_SEQ)
_CHANGES = st.integers(0, 18)
_ENVELOPE_FIELDS = st.sampled_from(["v", "kind", "body", "extra"])
_TAG_FIELDS = st.sampled_from(["v", "kind"])
_TAGS = st.sampled_from([True, 1.0, 2, "1", "edges", "detections", "pose"])
_BODY_FIELDS = st.sampled_from(["robot", "stamp", "seq", "measurements", "term"])
_BODY_VALUES = anything | st.sampled_from([1e11, -1e11, 1e11 + 1, MAX_SEQ, MAX_SEQ + 1, -1, 1.0])
_BAD_ROBOTS = st.sampled_from(["", "@x", "a/b", "é", "a\x00", "a" * 65, "7"]) | st.text(max_size=4)
_REPORT_FIELDS = st.sampled_from(["target", "config", "offset", "covariance", "x"])
_BAD_TARGETS = st.sampled_from(["", "@x", "a/b", "a*", "é", "\u2028", "a" * 65])
_BAD_TARGETS |= st.text(max_size=4)
_BAD_CONFIGS = st.sampled_from(["é" * 32, "é" * 33, "a" * 65]) | st.text(max_size=4)
_ENTRIES = anything | st.sampled_from([-1e-300, -1.0, 1e6, 1e6 * (1 + 1e-15)])
_OFFSETS = st.lists(anything | coordinates | st.just(1e6 * (1 + 1e-15)), max_size=4)


@st.composite
def measurements_envelope(draw: st.DrawFn, *, mutate: bool = True) -> Any:
    """A valid measurements envelope, and (``mutate``) most of the time one hostile change."""
    size = draw(SIZES)
    pairs = draw(_PAIRS)
    reports: list[dict[Any, Any]] = [
        {
            "target": target,
            "config": config,
            "offset": [draw(coordinates) for _ in range(size)],
            "covariance": draw(_VALID_COVARIANCES[size]),
        }
        for target, config in pairs[:9]
    ]
    robot = draw(_ROBOTS)
    body: dict[Any, Any] = {
        "robot": robot,
        "stamp": draw(STAMPS),
        "seq": draw(_SEQS),
        "measurements": reports,
    }
    envelope: dict[Any, Any] = {"v": 1, "kind": "measurements", "body": body}
    change = draw(_CHANGES) if mutate else 18  # 15 and above: no change
    if change == 0:
        envelope[draw(_ENVELOPE_FIELDS)] = draw(anything)
    elif change == 1:
        envelope[draw(_TAG_FIELDS)] = draw(_TAGS)
    elif change == 2:
        body[draw(_BODY_FIELDS)] = draw(_BODY_VALUES)
    elif change == 3:
        del body[draw(st.sampled_from(sorted(body)))]
    elif change == 4:
        body["robot"] = draw(_BAD_ROBOTS)
    elif change == 5 and reports:
        reports[0]["target"] = robot  # a robot measuring itself
    elif change == 6 and reports:
        reports.append(dict(reports[0]))  # a duplicate pair
    elif change == 7 and reports:
        other = size % 3 + 1  # offsets of different dimensions
        cov = np.eye(other).tolist()
        reports.append({"target": "z", "config": "z", "offset": [0.5] * other, "covariance": cov})
    elif change == 8 and reports:
        report = draw(st.sampled_from(reports))
        report[draw(_REPORT_FIELDS)] = draw(anything)
    elif change == 9 and reports:
        report = draw(st.sampled_from(reports))
        del report[draw(st.sampled_from(sorted(report)))]
    elif change == 10 and reports:
        draw(st.sampled_from(reports))["target"] = draw(_BAD_TARGETS)
    elif change == 11 and reports:
        draw(st.sampled_from(reports))["config"] = draw(_BAD_CONFIGS)
    elif change == 12 and reports:
        # Any covariance, of any size: not semi-definite, at the limits, asymmetric.
        draw(st.sampled_from(reports))["covariance"] = draw(COVARIANCES[draw(SIZES)])
    elif change == 13 and reports:
        rows = draw(st.sampled_from(reports))["covariance"]
        i, j = draw(st.integers(0, size - 1)), draw(st.integers(0, size - 1))
        rows[i][j] = draw(_ENTRIES)
    elif change == 14 and reports:
        report = draw(st.sampled_from(reports))
        report["offset"] = draw(_OFFSETS)
    return envelope


@settings(max_examples=600, derandomize=True, deadline=None)
@given(measurements_envelope())
def test_the_one_pass_decoder_gives_the_checked_paths_verdict_and_values(envelope: Any) -> None:
    agree(pack(envelope))


@settings(max_examples=100, derandomize=True, deadline=None)
@given(measurements_envelope(mutate=False))
def test_every_plain_valid_message_takes_the_one_pass_decoder(envelope: Any) -> None:
    assert agree(pack(envelope)) is not None


@settings(max_examples=300, derandomize=True, deadline=None)
@given(st.integers(1, 3), st.data())
def test_covariances_at_the_limits_get_the_same_verdict_on_both_paths(
    size: int, data: st.DataObject
) -> None:
    report = {
        "target": "2",
        "config": "c",
        "offset": [0.5] * size,
        "covariance": data.draw(covariance(size)),
    }
    three = {**report, "config": "d"}  # two of them: the 3x3 are checked as a stack
    body = {"robot": "1", "stamp": 1.0, "seq": 3, "measurements": [three, report]}
    agree(pack({"v": 1, "kind": "measurements", "body": body}))


@settings(max_examples=300, derandomize=True, deadline=None)
@given(
    measurements_envelope(mutate=False),
    st.lists(
        st.tuples(
            st.integers(0, 10**6),
            st.integers(0, 255) | st.sampled_from([ord("/"), ord("@"), ord("*"), 0x80, 0xC3]),
        ),
        min_size=1,
        max_size=4,
    ),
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


def _envelope(*report: tuple[Any, Any], body: tuple[tuple[Any, Any], ...] = ()) -> bytes:
    reports = bytes([0x91]) + raw_map(*report)  # a list of one report
    fields = (("robot", "1"), ("stamp", 1.0), ("seq", 3), ("measurements", reports), *body)
    return raw_map(("v", 1), ("kind", "measurements"), ("body", raw_map(*fields)))


REPORT = (("target", "2"), ("config", "c"), ("offset", [0.5]), ("covariance", [[0.1]]))


@pytest.mark.parametrize(
    "payload",
    [
        _envelope(*REPORT),
        # a field twice: the last one counts, on both paths
        _envelope(*REPORT, ("offset", [0.5, 1.0])),  # then a 2x2 covariance is missing
        _envelope(*REPORT, ("covariance", [[-1.0]])),
        _envelope(("covariance", [[-1.0]]), *REPORT),
        _envelope(*REPORT, body=(("seq", -1), ("seq", 4))),
        _envelope(*REPORT, body=(("robot", "2"),)),  # then a robot measuring itself
        # keys and strings of other types
        _envelope(*REPORT[1:], (b"target", "2")),
        _envelope(*REPORT[1:], ("target", b"2")),
        _envelope(*REPORT, body=(("stamp", msgpack.Timestamp(1, 0)),)),
        _envelope(*REPORT[:3], ("covariance", [[msgpack.ExtType(1, b"x")]])),
        # an unknown field whose key or value is not valid UTF-8 (msgpack rejects the payload)
        _envelope(*REPORT, (b"\xa2\x80x", 1)),
        _envelope(*REPORT, ("x", b"\xa2\x80x")),
        _envelope(*REPORT, body=((b"\xa2\x80x", 1),)),
        # deep nesting where unknown fields are skipped, and garbage after the message
        _envelope(*REPORT, ("x", bytes([0x91]) * 100_000 + b"\xc0")),
        _envelope(*REPORT) + b"\xc0",
        _envelope(*REPORT)[:-1],
    ],
)
def test_msgpack_corner_cases_get_the_same_verdict_on_both_paths(payload: bytes) -> None:
    agree(payload)


def nine_reports() -> Measurements:
    """A fused agent's typical set: nine 2D reports."""
    cov = ((0.0004, 0.00001), (0.00001, 0.0003))
    reports = tuple(
        MeasurementReport(str(n), config, (1.5 * n, -0.25), cov)
        for n in range(2, 7)
        for config in ("kinect_rgbd", "laser")
    )[:9]
    return Measurements("1", 12.5, 7, reports)


def test_a_typical_measurements_message_takes_the_one_pass_decoder() -> None:
    message = nine_reports()
    fast = agree(encode(message))
    assert fast is not None and fast == message
    assert type(fast.measurements[0]) is MeasurementReport
    assert type(fast.measurements[0].offset) is tuple
    assert type(fast.measurements[0].covariance[1]) is tuple
    assert all(type(x) is float for x in fast.measurements[3].offset)


@pytest.mark.parametrize("where", ["body", "report"])
def test_a_newer_peers_extra_field_is_decoded_by_the_checked_path(where: str) -> None:
    body = nine_reports().body()
    if where == "body":
        body["term"] = 4
    else:
        body["measurements"][3]["quality"] = "good"
    payload = pack({"v": 1, "kind": "measurements", "body": body})
    assert agree(payload) is None
    assert decode(payload, expected="measurements") == nine_reports()


@pytest.mark.parametrize(
    ("b", "verdict"),
    [
        (1.0, True),  # singular: eigenvalues 0 and 2
        (1.0 + 0.4e-9, True),  # smallest -0.4e-9 of the scale: within the limit
        (1.0 + 1.1e-9, False),  # -1.1e-9: past it
        (1.0 + 0.8e-9, True),  # within the limit but inside the margin: the checked path says
    ],
)
def test_a_covariance_near_the_semi_definite_limit_gets_the_checked_paths_verdict(
    b: float, verdict: bool
) -> None:
    report = {"target": "2", "config": "c", "offset": [0, 0], "covariance": [[1, b], [b, 1]]}
    body = {"robot": "1", "stamp": 1.0, "seq": 0, "measurements": [report]}
    payload = pack({"v": 1, "kind": "measurements", "body": body})
    fast = agree(payload)
    assert (fast is not None) is (verdict and b < 1.0 + 0.5e-9)
    assert isinstance(edges_decoder.checked(payload, "measurements"), Measurements) is verdict
