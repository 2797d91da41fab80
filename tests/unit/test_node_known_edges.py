"""An edges payload that repeats a live robot's previous one, to the byte, is not decoded again
(ctrlgraph/runtime/node.py): an agent's heartbeat re-sends its last list unchanged.

The coordinator core still receives every message (an equal one), so nothing it does changes;
what is kept is bounded and forgotten when the robot's token goes.
"""

from __future__ import annotations

import pytest

import ctrlgraph.runtime.node as node_module
from coordinator import core as coord_core
from ctrlgraph.runtime.memory import MemoryTransport
from protocol import keys
from protocol.distributions import Constant
from protocol.messages import EdgeReport, Edges, encode
from tests.memteam import settle
from tests.unit.test_node_hostile import lone_node

pytestmark = pytest.mark.asyncio

TEAM = "t"


def edges_payload(robot: str, seq: int, error: float = 0.02) -> bytes:
    report = EdgeReport("5", "cam", {"range": Constant(error)}, distance_m=1.0)
    return encode(Edges(robot=robot, stamp=1.0, seq=seq, edges=(report,)))


async def test_a_repeated_payload_reaches_the_core_without_a_second_decode(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    node, network, _ = await lone_node()
    decoded: list[str] = []
    decode = node_module.Node._decode

    def counting(self: node_module.Node, key: str, payload: bytes, expected: str) -> object:
        decoded.append(expected)
        return decode(self, key, payload, expected)

    monkeypatch.setattr(node_module.Node, "_decode", counting)
    assert node.coordinator is not None
    seen: list[Edges] = []
    handle = node.coordinator.handle

    def recording(event: coord_core.CoordinatorEvent) -> object:
        if isinstance(event, coord_core.EdgesReceived):
            seen.append(event.message)
        return handle(event)

    monkeypatch.setattr(node.coordinator, "handle", recording)
    robot = MemoryTransport(network)
    robot.declare_token(keys.alive_robot_key(TEAM, "7"))
    await settle()
    key = keys.robot_key(TEAM, "7", "edges")
    first = edges_payload("7", 1)
    for payload in (first, first, first, edges_payload("7", 2), edges_payload("7", 2)):
        robot.publish(key, payload)
        await settle()
    assert decoded.count("edges") == 2  # the first of each list
    assert len(seen) == 5 and seen[0] == seen[1] == seen[2] and seen[3] == seen[4]
    assert seen[3].seq == 2 and node.stats.received["edges"] == 5
    # A robot without a token is decoded every time (nothing kept for it).
    stranger = keys.robot_key(TEAM, "8", "edges")
    for _ in range(3):
        robot.publish(stranger, edges_payload("8", 1))
        await settle()
    assert decoded.count("edges") == 5
    # Its token gone, what was kept for robot 7 goes too.
    assert key in node._edges_known
    network.set_token(keys.alive_robot_key(TEAM, "7"), False)
    await settle(40)
    assert key not in node._edges_known
    await node.close()


async def test_what_is_kept_is_bounded(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(node_module, "KNOWN_EDGES", 4)
    node, network, _ = await lone_node()
    robot = MemoryTransport(network)
    for n in range(10):
        robot.declare_token(keys.alive_robot_key(TEAM, f"r{n}"))
    await settle()
    for n in range(10):
        robot.publish(keys.robot_key(TEAM, f"r{n}", "edges"), edges_payload(f"r{n}", 1))
        await settle()
    assert list(node._edges_known) == [keys.robot_key(TEAM, f"r{n}", "edges") for n in range(6, 10)]
    await node.close()
