"""A pose decoded in one pass (``protocol.messages._decode_pose``) and a pose built in code
(``_plain_pose``) agree with the checked path (``Pose.from_body``).

Either may decline anything (then the checked path decides, with its message); what they accept
the checked path must accept too, with equal values of the same types. Seeded hypothesis cases:
valid poses of every state and size, one hostile change to a field of the envelope or the body,
covariances at the limits of symmetry and positive semi-definiteness, raw bytes changed in a
valid payload, and poses built in code with fields of the wrong type or beyond the bounds.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import protocol.messages as messages
from protocol.messages import (
    MAX_ABS_COORDINATE_M,
    MAX_ABS_STAMP_S,
    MAX_EPOCH,
    MAX_HOPS,
    LocalProtocolError,
    Pose,
    decode,
    encode,
)
from tests.unit import test_messages_edges_decoder as edges_decoder
from tests.unit.test_messages_detections_decoder import coordinates, covariance
from tests.unit.test_messages_edges_decoder import pack
from tests.unit.test_messages_edges_fast import anything

IDS = st.sampled_from(["1", "r-9", "b" * 64, "L1"])


def agree(payload: bytes) -> Pose | None:
    """Assert both paths agree on ``payload``; the one-pass decoder's pose, if it took it."""
    fast = edges_decoder.agree(payload, "pose")
    assert fast is None or isinstance(fast, Pose)
    return fast


@st.composite
def pose_envelope(draw: st.DrawFn, *, mutate: bool = True) -> Any:
    size = draw(st.integers(1, 3))
    state = draw(st.sampled_from(["aligned", "waiting", "stale"]))
    placed = state != "waiting" or draw(st.booleans())
    body: dict[Any, Any] = {
        "robot": draw(IDS),
        "frame": draw(IDS) if placed else None,
        "epoch": draw(st.integers(0, MAX_EPOCH)),
        "parent": draw(IDS | st.none()),
        "position": [draw(coordinates) for _ in range(size)] if placed else None,
        "covariance": draw(covariance(size)) if placed else None,
        "hops": draw(st.integers(0, MAX_HOPS)),
        "state": state,
        "stamp": draw(st.floats(-1e11, 1e11) | st.integers(-(10**11), 10**11)),
    }
    for name, values in (("term", st.integers(0, 99)), ("estimator", st.just("fused"))):
        if draw(st.booleans()):
            body[name] = draw(values)
    envelope: dict[Any, Any] = {"v": 1, "kind": "pose", "body": body}
    change = draw(st.integers(0, 8)) if mutate else 8  # 5 and above: no change
    if change == 0:
        envelope[draw(st.sampled_from(["v", "kind", "body"]))] = draw(anything)
    elif change == 1:
        body[draw(st.sampled_from(sorted(body)))] = draw(
            anything | st.sampled_from([MAX_HOPS + 1, MAX_EPOCH + 1, -1, True, 1e6 + 1, [0.5]])
        )
    elif change == 2:
        del body[draw(st.sampled_from(sorted(body)))]
    elif change == 3:
        body[draw(st.sampled_from(["robot", "frame", "parent"]))] = draw(
            st.sampled_from(["", "@x", "a/b", "é", "c" * 65])
        )
    elif change == 4:
        body[draw(st.sampled_from(["state", "estimator", "extra"]))] = draw(
            st.sampled_from(["aligned", "waiting", "stale", "tree", "fused", "lost"])
        )
    return envelope


@settings(max_examples=300, derandomize=True, deadline=None)
@given(pose_envelope())
def test_the_one_pass_decoder_gives_the_checked_paths_verdict_and_values(envelope: Any) -> None:
    agree(pack(envelope))


@settings(max_examples=100, derandomize=True, deadline=None)
@given(
    pose_envelope(mutate=False),
    st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), min_size=1, max_size=3),
)
def test_changed_bytes_get_the_same_verdict_on_both_paths(
    envelope: Any, changes: list[tuple[int, int]]
) -> None:
    data = bytearray(pack(envelope))
    for position, value in changes:
        data[position % len(data)] = value
    agree(bytes(data))


def test_an_agents_pose_takes_the_one_pass_decoder() -> None:
    pose = Pose("3", "1", 7, "2", (1.25, -0.5), ((4e-4, 1e-5), (1e-5, 3e-4)), 2, "aligned", 9.5)
    fast = agree(encode(pose))
    assert fast == pose and type(fast.position[0]) is float  # type: ignore[index]
    waiting = Pose("3", None, 0, None, None, None, 0, "waiting", 9.5, term=2, estimator="fused")
    assert agree(encode(waiting)) == waiting


def built(pose: Pose, **change: Any) -> Pose | str:
    """``pose`` with ``change`` built in code: the pose, or the error text."""
    try:
        return dataclasses.replace(pose, **change)
    except LocalProtocolError as err:
        return str(err)


def checked_build(pose: Pose, **change: Any) -> Pose | str:
    """The same with the one-pass check switched off (the checked path's verdict)."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(messages, "_plain_pose", lambda pose: False)
        return built(pose, **change)


BASE = Pose("3", "1", 7, "2", (1.25, -0.5), ((4e-4, 1e-5), (1e-5, 3e-4)), 2, "aligned", 9.5)
FIELDS = {
    "robot": IDS | st.sampled_from(["", "@x", "a/b", "é", "c" * 65, 3]),
    "frame": IDS | st.none() | st.sampled_from(["", "a/b", 1]),
    "parent": IDS | st.none() | st.sampled_from(["@x", b"2"]),
    "epoch": st.integers(-1, MAX_EPOCH + 1) | st.sampled_from([True, 1.0]),
    "hops": st.integers(-1, MAX_HOPS + 1) | st.just(False),
    "term": st.integers(-1, 10) | st.just(2.0),
    "state": st.sampled_from(["aligned", "waiting", "stale", "lost", 1]),
    "estimator": st.sampled_from(["tree", "fused", "kalman", None]),
    "stamp": st.floats(allow_nan=True)
    | st.sampled_from([MAX_ABS_STAMP_S, MAX_ABS_STAMP_S * 1.5, 3, True]),
    "position": st.none()
    | st.lists(coordinates, min_size=0, max_size=4).map(tuple)
    | st.sampled_from([(float("nan"), 0.0), (MAX_ABS_COORDINATE_M * 2, 0.0), [1.0, 2.0]]),
}


@settings(max_examples=300, derandomize=True, deadline=None)
@given(st.data())
def test_a_pose_built_in_code_gets_the_checked_paths_verdict(data: st.DataObject) -> None:
    names = data.draw(st.lists(st.sampled_from(sorted(FIELDS)), max_size=3, unique=True))
    change = {name: data.draw(FIELDS[name]) for name in names}
    if data.draw(st.booleans()):
        size = data.draw(st.integers(1, 3))
        change["position"] = tuple(0.5 for _ in range(size))
        rows = data.draw(covariance(data.draw(st.sampled_from([size, size, 2]))))
        change["covariance"] = tuple(tuple(float(x) for x in row) for row in rows)
    elif data.draw(st.booleans()):
        change["covariance"] = data.draw(st.none() | st.just(((1.0,),)) | st.just([[1.0]]))
    got, want = built(BASE, **change), checked_build(BASE, **change)
    assert got == want
    if isinstance(got, Pose):  # what we publish, every peer takes
        assert isinstance(decode(encode(got), expected="pose"), Pose)


def test_an_agents_pose_is_checked_in_one_pass(monkeypatch: pytest.MonkeyPatch) -> None:
    slow: list[Any] = []
    monkeypatch.setattr(Pose, "from_body", classmethod(lambda cls, body, **kw: slow.append(body)))
    Pose("3", "1", 7, "2", (1.25, -0.5), ((4e-4, 1e-5), (1e-5, 3e-4)), 2, "aligned", 9.5)
    Pose("3", None, 0, None, None, None, 0, "waiting", 9.5)
    assert slow == []
    Pose("3", "1", 7, "2", (1, -0.5), ((4e-4, 1e-5), (1e-5, 3e-4)), 2, "aligned", 9.5)
    assert len(slow) == 1  # an int coordinate: the checked path decides
