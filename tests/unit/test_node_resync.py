"""A node takes up what Zenoh failed to deliver after a link stall (docs/operations.md).

Stock Zenoh 1.10 loses two things after a stall (benchmarks/chaos_probe.py): a liveliness token
re-declared by a resumed peer is at times never reported to a subscriber, and a subscriber
declared during the stall is at times never matched. Here the in-memory network loses them the
same way -- a token counted without telling the watchers, a pose subscription that is never
served -- and the node must recover on its own clock.
"""

from __future__ import annotations

import pytest

from agent.core import AgentConfig
from coordinator.core import CoordinatorConfig
from ctrlgraph.runtime.clock import ManualClock
from ctrlgraph.runtime.memory import MemoryNetwork, MemoryTransport
from ctrlgraph.runtime.node import (
    EDGES_REOPEN_S,
    EDGES_SILENCE_S,
    GRAPH_BEHIND_S,
    PARENT_SILENCE_S,
    REOPEN_INTERVAL_S,
    RESYNC_S,
    Node,
)
from protocol import keys
from protocol.messages import ControlGraphMessage, Edges, FrameInfo, ParentLink, Pose, encode
from tests.memteam import settle

pytestmark = pytest.mark.asyncio


async def follow_robot_1(network: MemoryNetwork) -> MemoryTransport:
    """Coordinator ``c`` and robot 1 live, and ``c``'s graph: robot 2 follows robot 1.

    Returns the transport that speaks for them.
    """
    others = MemoryTransport(network)
    for key in (keys.alive_coordinator_key("t", "c"), keys.alive_robot_key("t", "1")):
        others.declare_token(key)
    graph = ControlGraphMessage(
        epoch=1,
        coordinator="c",
        anchor="1",
        parents={"2": ParentLink("1", "cam")},
        frames=(FrameInfo("1", ("1", "2")),),
        members=("1", "2"),
        objective="error",
        criterion="mean",
        policy="neutral",
        stamp=100.0,
        term=100_000,
    )
    await settle()
    others.publish(keys.control_graph_key("t", "c"), encode(graph))
    await settle()
    return others


async def test_a_token_the_subscription_missed_is_taken_up_at_the_next_resync() -> None:
    network, clock = MemoryNetwork(), ManualClock(100.0)
    node = Node(
        MemoryTransport(network), team="t", agent=AgentConfig(team="t", robot_id="1"), clock=clock
    )
    await node.start()
    await settle()
    # Robot 7's token exists on the network, but no watcher was told (the lost declaration).
    network.tokens[keys.alive_robot_key("t", "7")] = 1
    network.tokens[keys.alive_coordinator_key("t", "7")] = 1
    for _ in range(int(RESYNC_S / 0.1) - 5):
        clock.advance(0.1)
        await settle()
    assert "7" not in node._live_robots  # not before the resync is due
    for _ in range(20):
        clock.advance(0.1)
        await settle()
    assert "7" in node._live_robots and "7" in node._live_candidates
    assert node.stats.resynced == 2
    assert node.agent is not None and "7" in node.agent.live_coordinators
    await node.close()


async def test_a_silent_local_anchor_is_subscribed_to_again() -> None:
    network, clock = MemoryNetwork(), ManualClock(100.0)
    node = Node(
        MemoryTransport(network), team="t", agent=AgentConfig(team="t", robot_id="2"), clock=clock
    )
    await node.start()
    others = await follow_robot_1(network)
    parent_key = keys.robot_key("t", "1", "pose")
    assert any(s[0] == parent_key for s in network.subscribers)  # following its local anchor
    # Nothing ever arrives from robot 1, though its token is up: to the node, that is what an
    # unmatched subscriber looks like.
    before = [s for s in network.subscribers if s[0] == parent_key]
    steps = int(PARENT_SILENCE_S / 0.1) + 3
    for _ in range(steps):
        clock.advance(0.1)
        await settle()
    assert node.stats.resubscribed == 1
    after = [s for s in network.subscribers if s[0] == parent_key]
    assert len(after) == 1 and after[0] is not before[0]  # declared again
    # A pose from it resets the watch; a local anchor that is gone is not chased.
    pose = Pose("1", "1", 1, None, (0.0, 0.0), ((1e-4, 0.0), (0.0, 1e-4)), 0, "aligned", 100.0)
    others.publish(parent_key, encode(pose))
    await settle()
    for key in (keys.alive_robot_key("t", "1"),):
        network.set_token(key, False)  # its token goes
    await settle()
    for _ in range(2 * steps):
        clock.advance(0.1)
        await settle()
    assert node.stats.resubscribed == 1
    await node.close()


async def lone(robot: str = "1") -> tuple[Node, MemoryNetwork, ManualClock]:
    network, clock = MemoryNetwork(), ManualClock(100.0)
    node = Node(
        MemoryTransport(network), team="t", agent=AgentConfig(team="t", robot_id=robot), clock=clock
    )
    await node.start()
    await settle()
    return node, network, clock


async def run_for(clock: ManualClock, seconds: float) -> None:
    for _ in range(round(seconds / 0.1)):
        clock.advance(0.1)
        await settle()


async def test_an_answer_older_than_a_reported_departure_does_not_bring_the_token_back() -> None:
    """The hostile system test's liveliness flood left phantom robots in the coordinator: a
    query answered while 500 tokens went re-added some of them after their departures."""
    node, network, clock = await lone()
    key = keys.alive_robot_key("t", "t114")
    network.set_token(key, True)
    await settle()
    assert "t114" in node._live_robots
    await run_for(clock, RESYNC_S - 0.5)  # the first resync is due in half a second
    network.set_token(key, False)  # reported gone ...
    await settle()
    network.tokens[key] = 1  # ... but the query's answer still has it
    await run_for(clock, 1.0)
    assert "t114" not in node._live_robots and node.stats.resynced == 0
    # Still there a resync later, long after its departure: a token the subscription missed
    # (a robot that came back), taken up then.
    await run_for(clock, RESYNC_S)
    assert "t114" in node._live_robots and node.stats.resynced == 1
    await node.close()


async def test_a_token_taken_up_from_a_query_goes_when_a_later_query_no_longer_finds_it() -> None:
    node, network, clock = await lone()
    key = keys.alive_robot_key("t", "7")
    network.tokens[key] = 1  # never reported by the subscription
    await run_for(clock, RESYNC_S + 1.0)
    assert "7" in node._live_robots
    del network.tokens[key]  # and its departure is not reported either
    await run_for(clock, RESYNC_S + 1.0)
    assert "7" not in node._live_robots
    assert node.agent is not None and "7" not in node.agent.live_robots
    await node.close()


async def test_a_token_the_subscription_confirmed_stays_when_a_query_misses_it() -> None:
    """Departures come from the subscription: a query answered over a stalled link may miss a
    live token."""
    node, network, clock = await lone()
    key = keys.alive_robot_key("t", "7")
    network.tokens[key] = 1
    await run_for(clock, RESYNC_S + 1.0)
    assert "7" in node._live_robots
    del network.tokens[key]
    network.set_token(key, True)  # the subscription reports it after all
    await settle()
    network.tokens.pop(key)  # and a later query's answer misses it
    await run_for(clock, 2 * RESYNC_S)
    assert "7" in node._live_robots
    await node.close()


async def test_silent_edges_of_live_robots_make_a_candidate_subscribe_to_edges_again() -> None:
    """Zenoh at times stops routing a peer's samples to a subscription after link stalls: to a
    coordinator candidate that looks like a live robot whose edges stopped."""
    network, clock = MemoryNetwork(), ManualClock(100.0)
    node = Node(
        MemoryTransport(network),
        team="t",
        coordinator=CoordinatorConfig(team="t", candidate_id="c"),
        clock=clock,
    )
    await node.start()
    robot = MemoryTransport(network)
    robot.declare_token(keys.alive_robot_key("t", "5"))
    await settle()
    edges_key = keys.robot_key("t", "5", "edges")
    assert node.coordinator is not None

    async def heartbeats(seconds: float, seq: int) -> None:
        for k in range(round(seconds)):
            robot.publish(edges_key, encode(Edges("5", clock.now(), seq + k)))
            await run_for(clock, 1.0)

    await heartbeats(3, 1)
    assert node.coordinator.edges["5"].seq == 3
    # The node's edges subscription stops being served (the lost declaration).
    lost = [s for s in network.subscribers if s[0].endswith("/*/edges")]
    assert len(lost) == 1
    network.subscribers.remove(lost[0])
    await heartbeats(EDGES_SILENCE_S - 1, 10)
    assert node.stats.edges_resubscribed == 0 and node.coordinator.edges["5"].seq == 3
    await heartbeats(3, 20)
    assert node.stats.edges_resubscribed == 1
    assert node.coordinator.edges["5"].seq >= 20  # heard again
    # A robot whose token went is not chased; nor one that never sent edges.
    robot.declare_token(keys.alive_robot_key("t", "6"))
    network.set_token(keys.alive_robot_key("t", "5"), False)
    await run_for(clock, 4 * EDGES_SILENCE_S)
    assert node.stats.edges_resubscribed == 1
    await node.close()


async def test_edges_silent_after_subscribing_again_make_the_node_reopen_its_session() -> None:
    """A chaos run: a coordinator resumed after a SIGSTOP heard nothing from two live robots for
    minutes although it subscribed again every 5 s; only a new session helps then."""
    network, clock = MemoryNetwork(), ManualClock(100.0)
    transport = MemoryTransport(network)
    node = Node(
        transport, team="t", coordinator=CoordinatorConfig(team="t", candidate_id="c"), clock=clock
    )
    await node.start()
    robot = MemoryTransport(network)
    robot.declare_token(keys.alive_robot_key("t", "5"))
    await settle()
    robot.publish(keys.robot_key("t", "5", "edges"), encode(Edges("5", clock.now(), 1)))
    await settle()
    # Nothing more from robot 5, whose token stays up.
    await run_for(clock, EDGES_REOPEN_S - 0.5)
    assert transport.reopened == 0 and node.stats.edges_resubscribed >= 2
    await run_for(clock, 1.5)
    assert transport.reopened == 1 and node.stats.reopened == 1
    # Not again before REOPEN_INTERVAL_S, however long it stays silent.
    await run_for(clock, REOPEN_INTERVAL_S - 2.0)
    assert transport.reopened == 1
    await run_for(clock, 3.0)
    assert transport.reopened == 2
    await node.close()


async def test_a_robot_counted_from_its_edges_alone_makes_the_node_reopen_its_session() -> None:
    """Its messages reach us and its token does not: our session's view is inconsistent."""
    network, clock = MemoryNetwork(), ManualClock(100.0)
    transport = MemoryTransport(network)
    node = Node(
        transport, team="t", coordinator=CoordinatorConfig(team="t", candidate_id="c"), clock=clock
    )
    await node.start()
    robot = MemoryTransport(network)
    # Robot 1's token is never reported to us (nor found by a liveliness query).
    for k in range(3):
        robot.publish(keys.robot_key("t", "1", "edges"), encode(Edges("1", clock.now(), 1 + k)))
        await run_for(clock, 1.0)
    assert transport.reopened == 0
    for k in range(3):
        robot.publish(keys.robot_key("t", "1", "edges"), encode(Edges("1", clock.now(), 4 + k)))
        await run_for(clock, 1.0)
    assert node.coordinator is not None
    assert node.coordinator.counted_from_edges == {"1"}
    assert transport.reopened == 1 and node.stats.reopened == 1
    for k in range(20):  # not again before REOPEN_INTERVAL_S
        robot.publish(keys.robot_key("t", "1", "edges"), encode(Edges("1", clock.now(), 7 + k)))
        await run_for(clock, 1.0)
    assert transport.reopened == 1
    await node.close()


async def test_a_local_anchor_ahead_of_our_graph_makes_the_node_reopen_its_session() -> None:
    """Its poses carry a newer graph than ours for long: we no longer hear that graph.

    The hostile suite's case: after a flood of fake tokens robot 5 lost coordinator 1's token
    for good, so it would not follow 1's graphs, and stayed stale at epoch 5 while its local
    anchor was at epoch 9.
    """
    network, clock = MemoryNetwork(), ManualClock(100.0)
    transport = MemoryTransport(network)
    node = Node(transport, team="t", agent=AgentConfig(team="t", robot_id="2"), clock=clock)
    await node.start()
    others = await follow_robot_1(network)
    assert node.agent is not None and node.agent.graph is not None

    async def parent_at(epoch: int, seconds: float) -> None:
        for _ in range(round(seconds / 0.5)):
            pose = Pose(
                "1",
                "1",
                epoch,
                None,
                (0.0, 0.0),
                ((1e-4, 0.0), (0.0, 1e-4)),
                0,
                "aligned",
                clock.now(),
                term=100_000,
            )
            others.publish(keys.robot_key("t", "1", "pose"), encode(pose))
            await run_for(clock, 0.5)

    await parent_at(1, 2 * GRAPH_BEHIND_S)  # in step with us: nothing to heal
    assert transport.reopened == 0
    await parent_at(2, GRAPH_BEHIND_S - 1.0)  # ahead, but not for long yet
    assert transport.reopened == 0
    await parent_at(2, 2.0)
    assert transport.reopened == 1 and node.stats.reopened == 1
    await parent_at(2, 3 * GRAPH_BEHIND_S)  # not again before REOPEN_INTERVAL_S
    assert transport.reopened == 1
    await node.close()
