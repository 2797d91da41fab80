"""The one-pass detections decoder (``protocol.messages._decode_detections``) agrees with the
checked path (``Detections.from_body``).

It may decline anything (then the checked path decides, with its message), but what it accepts
the checked path must accept too, with equal values of the same types. Seeded hypothesis
payloads: valid messages, one hostile change to a field of the envelope, the body, a detection
or a distribution, covariances at the limits of symmetry and positive semi-definiteness, and raw
bytes changed in a valid payload.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.messages import (
    COVARIANCE_PSD_RTOL,
    MAX_ANGLE_STD_RAD,
    Detections,
)
from tests.unit import test_messages_edges_decoder as edges_decoder
from tests.unit.test_messages_edges_decoder import pack
from tests.unit.test_messages_edges_fast import anything, valid_distribution


def agree(payload: bytes) -> Detections | None:
    """Assert both paths agree on ``payload``; the one-pass decoder's message, if it took it."""
    fast = edges_decoder.agree(payload, "detections")
    assert fast is None or isinstance(fast, Detections)
    return fast


coordinates = st.floats(-1e6, 1e6) | st.integers(-1000, 1000) | st.sampled_from([-0.0, 1e6])


# Strategies are built once, here: one built inside a composite is built and validated again
# at every draw, which cost most of these tests' time (the examples drawn are the same).
_COVARIANCE_KINDS = st.sampled_from(["random", "singular", "boundary", "asymmetric", "diagonal"])
SEEDS = st.integers(0, 2**32 - 1)
SCALES = st.sampled_from([1e-6, 1e-3, 1.0, 1e3])
_SHIFTS = st.sampled_from([0.0, -0.4, -0.5, -0.6, -0.9, -1.0, -1.1, -2.0])
_FACTORS = st.sampled_from([1e-7, 1e-6, 2e-6, 1e-3])
_OFFSETS = st.sampled_from([0.0, 1e-12, 2e-12])


@st.composite
def covariance(draw: st.DrawFn, size: int) -> list[list[Any]]:
    """Positive semi-definite, singular, just not, or asymmetric within or past the tolerance."""
    kind = draw(_COVARIANCE_KINDS)
    if kind == "diagonal":
        return [[draw(coordinates) if i == j else 0 for j in range(size)] for i in range(size)]
    seed = draw(SEEDS)
    rng = np.random.default_rng(seed)
    scale = draw(SCALES)
    a = rng.normal(size=(size, size)) * math.sqrt(scale)
    matrix = a @ a.T
    if kind in ("singular", "boundary"):
        values, vectors = np.linalg.eigh(matrix)
        shift = draw(_SHIFTS)
        values[0] = shift * COVARIANCE_PSD_RTOL * float(np.max(np.abs(matrix)))
        if kind == "singular":
            values[0] = 0.0
        matrix = vectors @ np.diag(values) @ vectors.T
        matrix = 0.5 * (matrix + matrix.T)
    rows = matrix.tolist()
    if kind == "asymmetric" and size > 1:
        factor = draw(_FACTORS)
        rows[1][0] = rows[0][1] * (1 + factor) + draw(_OFFSETS)
    return rows


SIZES = st.integers(1, 3)
COVARIANCES = {size: covariance(size) for size in (1, 2, 3)}
_MAPS = st.dictionaries(
    st.sampled_from(["range", "bearing", "latency_ms", ""]), valid_distribution(), max_size=3
)
_MAPS_OR_NONE = _MAPS | st.none()
_TARGETS = st.sampled_from(["7", "r-2", "a" * 64, "L1"])
_CONFIGS = st.sampled_from(["kinect_rgbd", "", "c" * 64])
STAMPS = st.floats(-1e11, 1e11) | st.integers(-(10**11), 10**11)
_TARGET_KINDS = st.sampled_from(["robot", "landmark"])
_ITEM_CHANGES = st.integers(0, 14)
_POSITIONS = st.lists(anything | coordinates, max_size=4)
_ENTRIES = anything | st.sampled_from([-1e-300, -1.0, 1e6, 1e6 * (1 + 1e-15)])
_SPEC_FIELDS = st.sampled_from(["extra", "dist", "mean", "low", "value"])
_BAD_TARGETS = st.sampled_from(["", "@x", "a/b", "é", "a" * 65]) | st.text(max_size=4)
_BAD_CONFIGS = st.sampled_from(["é" * 32, "é" * 33, "a" * 65]) | st.text(max_size=4)


@st.composite
def detection_item(draw: st.DrawFn, *, mutate: bool = True) -> Any:
    size = draw(SIZES)
    item: dict[Any, Any] = {
        "target": draw(_TARGETS),
        "config": draw(_CONFIGS),
        "position": [draw(coordinates) for _ in range(size)],
        "covariance": draw(COVARIANCES[size]),
        "stamp": draw(STAMPS),
    }
    for name in ("error", "cost"):
        if draw(st.booleans()):
            item[name] = draw(_MAPS_OR_NONE)
    if draw(st.booleans()):
        item["target_kind"] = draw(_TARGET_KINDS)
    change = draw(_ITEM_CHANGES) if mutate else 14  # 9 and above: no change
    specs = [spec for name in ("error", "cost") for spec in (item.get(name) or {}).values()]
    if change == 0:
        return draw(anything)
    if change == 1:
        item[draw(st.sampled_from(sorted(item)))] = draw(anything)
    elif change == 2:
        del item[draw(st.sampled_from(sorted(item)))]
    elif change == 3:
        item["position"] = draw(_POSITIONS)
    elif change == 4:
        item["covariance"] = draw(COVARIANCES[draw(SIZES)])  # perhaps another size
    elif change == 5:
        rows = item["covariance"]
        i, j = draw(st.integers(0, size - 1)), draw(st.integers(0, size - 1))
        rows[i][j] = draw(_ENTRIES)
    elif change == 6 and specs:
        spec = draw(st.sampled_from(specs))
        spec[draw(_SPEC_FIELDS)] = draw(anything)
    elif change == 7:
        item["target"] = draw(_BAD_TARGETS)
    elif change == 8:
        item["config"] = draw(_BAD_CONFIGS)
    return item


_ROBOTS = st.sampled_from(["1", "r-9", "b" * 64])
_BODY_STAMPS = st.floats(-1e11, 1e11)
_YAWS = st.floats(-1e6, 1e6) | st.integers(-10, 10)
_DETECTIONS = {
    mutate: st.lists(detection_item(mutate=mutate), max_size=4) for mutate in (True, False)
}
_YAW_STDS = st.sampled_from([0, 0.0, 0.01, MAX_ANGLE_STD_RAD])
_ENVELOPE_CHANGES = st.integers(0, 8)
_ENVELOPE_FIELDS = st.sampled_from(["v", "kind", "body"])
_BODY_FIELDS = st.sampled_from(["robot", "stamp", "yaw_rad", "yaw_std_rad", "detections"])
_BODY_VALUES = anything | st.sampled_from([MAX_ANGLE_STD_RAD * (1 + 1e-15), -0.0, 1e6 + 1])
_BAD_ROBOTS = st.sampled_from(["", "@x", "a/b", "é"])
_OTHER_KINDS = st.sampled_from(["edges", "pose"])


@st.composite
def detections_envelope(draw: st.DrawFn, *, mutate: bool = True) -> Any:
    body: dict[Any, Any] = {
        "robot": draw(_ROBOTS),
        "stamp": draw(_BODY_STAMPS),
        "yaw_rad": draw(_YAWS),
        "detections": draw(_DETECTIONS[mutate]),
    }
    if draw(st.booleans()):
        body["yaw_std_rad"] = draw(_YAW_STDS)
    envelope: dict[Any, Any] = {"v": 1, "kind": "detections", "body": body}
    change = draw(_ENVELOPE_CHANGES) if mutate else 8  # 5 and above: no change
    if change == 0:
        envelope[draw(_ENVELOPE_FIELDS)] = draw(anything)
    elif change == 1:
        body[draw(_BODY_FIELDS)] = draw(_BODY_VALUES)
    elif change == 2:
        del body[draw(st.sampled_from(sorted(body)))]
    elif change == 3:
        body["robot"] = draw(_BAD_ROBOTS)
    elif change == 4:
        envelope["kind"] = draw(_OTHER_KINDS)
    return envelope


@settings(max_examples=600, derandomize=True, deadline=None)
@given(detections_envelope())
def test_the_one_pass_decoder_gives_the_checked_paths_verdict_and_values(envelope: Any) -> None:
    agree(pack(envelope))


@settings(max_examples=300, derandomize=True, deadline=None)
@given(st.integers(1, 3), st.data())
def test_covariances_at_the_limits_get_the_same_verdict_on_both_paths(
    size: int, data: st.DataObject
) -> None:
    item = {
        "target": "2",
        "config": "c",
        "position": [0.5] * size,
        "covariance": data.draw(covariance(size)),
        "stamp": 1.0,
    }
    body = {"robot": "1", "stamp": 1.0, "yaw_rad": 0.0, "detections": [item]}
    agree(pack({"v": 1, "kind": "detections", "body": body}))


@settings(max_examples=200, derandomize=True, deadline=None)
@given(
    detections_envelope(mutate=False),
    st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), min_size=1, max_size=3),
)
def test_changed_bytes_get_the_same_verdict_on_both_paths(
    envelope: Any, changes: list[tuple[int, int]]
) -> None:
    data = bytearray(pack(envelope))
    for position, value in changes:
        data[position % len(data)] = value
    agree(bytes(data))


def test_a_typical_detections_message_takes_the_one_pass_decoder() -> None:
    item = {
        "target": "2",
        "target_kind": "robot",
        "config": "kinect_rgbd",
        "position": [1.2, -0.3],
        "covariance": [[0.0004, 0.00001], [0.00001, 0.0003]],
        "stamp": 12.5,
        "error": {
            "bearing": {"dist": "normal", "mean": 0.0016, "std": 0.0012},
            "range": {"dist": "normal", "mean": 0.019, "std": 0.014},
        },
        "cost": {"latency_ms": {"dist": "uniform", "low": 33, "high": 50.0}},
    }
    three = {**item, "target": "L1", "position": [1, 2, 3], "covariance": np.eye(3).tolist()}
    body = {"robot": "1", "stamp": 12.5, "yaw_rad": 0.1, "detections": [item, three, item]}
    fast = agree(pack({"v": 1, "kind": "detections", "body": body}))
    assert fast is not None
    assert type(fast.detections[1].position[0]) is float
    assert fast.yaw_std_rad == 0.0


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
    item = {"target": "2", "config": "c", "position": [0, 0], "covariance": [[1, b], [b, 1]]}
    body = {"robot": "1", "stamp": 1.0, "yaw_rad": 0.0, "detections": [{**item, "stamp": 1.0}]}
    payload = pack({"v": 1, "kind": "detections", "body": body})
    agree(payload)
    assert isinstance(edges_decoder.checked(payload, "detections"), Detections) is verdict
