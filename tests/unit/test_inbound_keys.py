"""A robot's message counts only on its own robot key (protocol/inbound.py ``decode_on_key``).

Found by the TLS audit (issue 9): robot 3's pose put on the key expression
``ctrlgraph/T/robot/*/pose`` reached subscribers as robot 3's; the access-control rules drop such
puts, and this check drops them without the rules too.
"""

from __future__ import annotations

import pytest

from protocol.inbound import decode_on_key
from protocol.keys import robot_key
from protocol.messages import Pose, RemoteProtocolError, encode

POSE = Pose("3", "1", 1, "2", (1.0, 2.0), ((0.01, 0.0), (0.0, 0.01)), 2, "aligned", 5.0)


def test_a_pose_on_its_robots_key_is_taken() -> None:
    assert decode_on_key("T", robot_key("T", "3", "pose"), encode(POSE), "pose") == POSE


@pytest.mark.parametrize(
    "key",
    [
        "ctrlgraph/T/robot/2/pose",  # another robot's key
        "ctrlgraph/T/robot/*/pose",  # a wildcard put: it names no one robot
        "ctrlgraph/T/robot/**",
        "ctrlgraph/T/robot/3",
        "ctrlgraph/U/robot/3/pose",  # another team's key
        "ctrlgraph/T/control_graph/3",
    ],
)
def test_a_pose_on_any_other_key_is_dropped(key: str) -> None:
    with pytest.raises(RemoteProtocolError, match=r"^pose\.robot: body robot differs"):
        decode_on_key("T", key, encode(POSE), "pose")
