"""The fused estimator's wire data (issue 12): the ``measurements`` topic and ``Pose.estimator``.

Bounded like every other message (protocol/messages.py), with defaults so that v1 agents keep
working: a v1 pose (no ``estimator``) is a tree pose, and a tree agent's pose is byte-for-byte
what it was.
"""

from __future__ import annotations

import msgpack
import pytest

from protocol import keys
from protocol.messages import (
    MAX_EDGES,
    LocalProtocolError,
    MeasurementReport,
    Measurements,
    Pose,
    RemoteProtocolError,
    decode,
    encode,
)

COV = ((0.01, 0.0), (0.0, 0.02))


def report(
    target: str = "1", config: str = "cam", offset: tuple[float, ...] = (1.0, 2.0)
) -> MeasurementReport:
    return MeasurementReport(target, config, offset, COV if len(offset) == 2 else ((0.01,),))


def envelope(body: dict[str, object], kind: str = "measurements") -> bytes:
    packed: bytes = msgpack.packb({"v": 1, "kind": kind, "body": body}, use_bin_type=True)
    return packed


def test_measurements_round_trip_on_their_own_key() -> None:
    message = Measurements("2", 12.5, 7, (report("1"), report("3", "laser", (-0.5, 0.25))))
    assert decode(encode(message)) == message
    assert decode(encode(message), expected="measurements") == message
    assert keys.robot_key("t", "2", "measurements") == "ctrlgraph/t/robot/2/measurements"
    assert keys.robot_wildcard("t", "measurements") == "ctrlgraph/t/robot/*/measurements"
    assert keys.parse_robot_key("t", "ctrlgraph/t/robot/2/measurements") == ("2", "measurements")


@pytest.mark.parametrize(
    ("body", "fault"),
    [
        ({"robot": "2", "stamp": 1.0, "seq": 1}, "measurements.measurements"),  # no list
        ({"robot": "2", "stamp": 1.0, "seq": -1, "measurements": []}, "measurements.seq"),
        ({"robot": "2", "stamp": float("nan"), "seq": 1, "measurements": []}, "measurements.stamp"),
        (
            {"robot": "2", "stamp": 1.0, "seq": 1, "measurements": [report("2").to_wire()]},
            "measurements.measurements",
        ),
        (
            {
                "robot": "2",
                "stamp": 1.0,
                "seq": 1,
                "measurements": [report("1").to_wire(), report("1").to_wire()],
            },
            "measurements.measurements",
        ),
        (
            {
                "robot": "2",
                "stamp": 1.0,
                "seq": 1,
                "measurements": [report("1").to_wire(), report("3", offset=(1.0,)).to_wire()],
            },
            "measurements.measurements",
        ),
        (
            {
                "robot": "2",
                "stamp": 1.0,
                "seq": 1,
                "measurements": [
                    {"target": "1", "config": "cam", "offset": [1e9, 0.0], "covariance": COV}
                ],
            },
            "measurements.measurements[].offset[]",
        ),
        (
            {
                "robot": "2",
                "stamp": 1.0,
                "seq": 1,
                "measurements": [
                    {
                        "target": "1",
                        "config": "cam",
                        "offset": [1.0, 0.0],
                        "covariance": [[0.01, 0.5], [0.5, 0.01]],  # not PSD
                    }
                ],
            },
            "measurements.measurements[].covariance",
        ),
        (
            {
                "robot": "2",
                "stamp": 1.0,
                "seq": 1,
                "measurements": [report(str(k)).to_wire() for k in range(3, MAX_EDGES + 4)],
            },
            "measurements.measurements",
        ),
    ],
)
def test_malformed_measurements_are_rejected_with_their_field(
    body: dict[str, object], fault: str
) -> None:
    with pytest.raises(RemoteProtocolError) as err:
        decode(envelope(body))
    assert str(err.value).split(":", 1)[0] == fault


def test_building_a_malformed_set_is_our_own_bug() -> None:
    with pytest.raises(LocalProtocolError):
        Measurements("2", 1.0, 1, (report("2"),))


def pose(**extra: object) -> Pose:
    return Pose("2", "1", 3, "1", (1.0, 0.0), COV, 1, "aligned", 4.0, **extra)  # type: ignore[arg-type]


def test_a_v1_pose_is_a_tree_pose_and_a_tree_pose_is_encoded_as_before() -> None:
    tree = pose()
    body = msgpack.unpackb(encode(tree))["body"]
    assert "estimator" not in body  # byte-for-byte what a v1 agent sends
    assert decode(encode(tree)).estimator == "tree"  # type: ignore[attr-defined]
    fused = pose(estimator="fused")
    assert msgpack.unpackb(encode(fused))["body"]["estimator"] == "fused"
    assert decode(encode(fused)) == fused
    # A v1 receiver ignores the field: decoding the fused pose without it gives the tree pose.
    body2 = msgpack.unpackb(encode(fused))["body"]
    body2.pop("estimator")
    assert decode(envelope(body2, "pose")) == tree


def test_an_unknown_estimator_is_rejected() -> None:
    body = msgpack.unpackb(encode(pose(estimator="fused")))["body"]
    body["estimator"] = "magic"
    with pytest.raises(RemoteProtocolError, match=r"^pose\.estimator"):
        decode(envelope(body, "pose"))
