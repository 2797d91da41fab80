from __future__ import annotations

import pytest

from protocol.ids import natural_key, natural_sorted
from protocol.keys import (
    InvalidChunkError,
    alive_robot_key,
    control_graph_key,
    control_graph_wildcard,
    parse_control_graph_key,
    parse_robot_key,
    robot_key,
    validate_chunk,
)


def test_natural_order_is_numeric_for_integer_ids() -> None:
    assert natural_sorted(["10", "9", "2", "1"]) == ["1", "2", "9", "10"]
    assert natural_sorted(["r10", "r9", "r1"]) == ["r1", "r9", "r10"]
    assert natural_key("07") != natural_key("7")  # total order, no two ids equal


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "$x", "q?", "h#", "@admin", "a b", "tab\t"])
def test_invalid_chunks_are_rejected(bad: str) -> None:
    with pytest.raises(InvalidChunkError):
        validate_chunk(bad)


def test_keys_follow_the_documented_layout() -> None:
    assert robot_key("demo", "7", "edges") == "ctrlgraph/demo/robot/7/edges"
    assert control_graph_key("demo", "1") == "ctrlgraph/demo/control_graph/1"
    assert control_graph_wildcard("demo") == "ctrlgraph/demo/control_graph/*"
    assert parse_control_graph_key("demo", "ctrlgraph/demo/control_graph/c7") == "c7"
    assert parse_control_graph_key("demo", "ctrlgraph/demo/control_graph") is None
    assert parse_control_graph_key("other", "ctrlgraph/demo/control_graph/1") is None
    assert alive_robot_key("demo", "r1") == "ctrlgraph/demo/alive/robot/r1"
    assert parse_robot_key("demo", "ctrlgraph/demo/robot/7/pose") == ("7", "pose")
    assert parse_robot_key("demo", "ctrlgraph/other/robot/7/pose") is None
    with pytest.raises(InvalidChunkError):
        robot_key("demo", "a/b", "pose")
