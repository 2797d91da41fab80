"""A node and an observer under hostile input, over the in-memory transport (no sockets).

Nothing a peer sends makes the runtime raise, log without bound, or keep state without bound:
exceptions in cores, handlers, listeners and hooks are contained, counted and logged once per
kind; liveliness sets and per-robot tables are bounded whatever the number of invented ids
(measured with tracemalloc); oversized payloads are rejected before decoding; a summary line
comes every SUMMARY_S from the tick.
"""

from __future__ import annotations

import asyncio
import gc
import logging
import tracemalloc
from typing import Any

import pytest

from agent.core import AgentConfig
from coordinator.core import CoordinatorConfig
from ctrlgraph.runtime import node as node_module
from ctrlgraph.runtime.clock import ManualClock
from ctrlgraph.runtime.inbox import TOPIC_MAX_BYTES
from ctrlgraph.runtime.memory import MemoryNetwork, MemoryTransport
from ctrlgraph.runtime.node import MAX_LIVE, Node
from ctrlgraph.runtime.observer import MAX_ROBOTS, TeamObserver
from ctrlgraph.runtime.rejections import SUMMARY_S
from protocol import keys
from protocol.events import RobotsChanged
from protocol.messages import Edges, Pose, encode
from tests.memteam import MemoryTeam, settle

pytestmark = pytest.mark.asyncio

TEAM = "t"


def pose(robot: str) -> Pose:
    return Pose(
        robot=robot,
        frame=robot,
        epoch=1,
        parent=None,
        position=(1.0, 2.0),
        covariance=((0.01, 0.0), (0.0, 0.01)),
        hops=0,
        state="aligned",
        stamp=1.0,
    )


async def lone_node(
    *, agent: bool = True, coordinator: bool = True, robot: str = "5"
) -> tuple[Node, MemoryNetwork, ManualClock]:
    network = MemoryNetwork()
    clock = ManualClock()
    node = Node(
        MemoryTransport(network),
        team=TEAM,
        agent=AgentConfig(team=TEAM, robot_id=robot) if agent else None,
        coordinator=CoordinatorConfig(team=TEAM, candidate_id=robot) if coordinator else None,
        clock=clock,
    )
    await node.start()
    await settle()
    return node, network, clock


def watchers(network: MemoryNetwork, role: str) -> list[Any]:
    return [cb for expr, cb in network.watchers if f"/alive/{role}/" in expr]


# -- containment ---------------------------------------------------------------------------


async def test_an_exception_in_a_core_is_contained_counted_and_logged_once(
    example: Any, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    team = MemoryTeam(example.team("line3"))
    await team.start()
    await team.run(1.0)
    node = team.nodes["3"]
    assert node.agent is not None

    def broken(event: Any) -> list[Any]:
        raise ZeroDivisionError("a bug in the core")

    monkeypatch.setattr(node.agent, "handle", broken)
    with caplog.at_level(logging.ERROR):
        await team.run(1.0)  # ten ticks, tens of detections: every one raises
    kinds = {k: n for k, n in node.stats.faults.items() if "ZeroDivisionError" in k}
    assert sum(kinds.values()) >= 20
    tracebacks = [r for r in caplog.records if r.exc_info and "ZeroDivisionError" in r.exc_text]
    assert len(tracebacks) == len(kinds) <= 4  # once per kind (tick, detections, ...), not each
    monkeypatch.undo()
    await team.run(1.0)
    assert node.agent.state == "aligned"  # and the node is still running


async def test_listeners_hooks_and_a_broken_transport_cannot_stop_a_node(example: Any) -> None:
    team = MemoryTeam(example.team("line3"))
    await team.start()
    node = team.nodes["2"]

    def bad_listener(key: str, message: Any) -> None:
        raise RuntimeError("listener bug")

    def bad_hook(key: str, payload: bytes) -> None:
        raise KeyError("hook bug")

    node.add_listener(bad_listener)
    node.add_publish_hook(bad_hook)
    await team.run(2.0)
    assert node.stats.faults["listener: RuntimeError"] > 0
    assert node.stats.faults["publish hook: KeyError"] > 0
    assert node.agent is not None and node.agent.state == "aligned"

    def refuse(key: str, payload: bytes) -> None:
        raise OSError("session closed underneath")

    node.transport.publish = refuse  # type: ignore[method-assign]
    await team.run(0.5)
    assert node.stats.faults["publish: OSError"] > 0


async def test_a_handler_exception_in_an_unbuffered_transport_does_not_reach_the_loop(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    node, network, _ = await lone_node()
    loop = asyncio.get_running_loop()
    errors: list[Any] = []
    loop.set_exception_handler(lambda loop, context: errors.append(context))

    def explode(*args: Any, **kwargs: Any) -> Any:
        raise MemoryError("decoder bug")

    monkeypatch.setattr(node_module, "decode_on_key", explode)
    hostile = MemoryTransport(network)
    for _ in range(100):
        hostile.publish(keys.robot_key(TEAM, "9", "edges"), b"\x80")
    await settle()
    assert errors == []
    assert node.stats.faults["edges handler: MemoryError"] == 100
    loop.set_exception_handler(None)
    await node.close()


# -- bounded state keyed by remote ids ------------------------------------------------------


async def test_40k_fake_ids_cost_bounded_memory() -> None:
    """40,000 invented ids, each holding a robot and a candidate token and sending edges, a pose
    or junk: the runtime keeps O(MAX_LIVE), whatever the number of ids."""
    node, network, clock = await lone_node()
    real = MemoryTransport(network)
    # Candidate 0 is elected, so our node only keeps state (no recomputation over the fakes).
    real.declare_token(keys.alive_coordinator_key(TEAM, "0"))
    observer = TeamObserver(MemoryTransport(network), TEAM, clock=clock)
    observer.start()
    await settle()
    robot_watchers = watchers(network, "robot")
    candidate_watchers = watchers(network, "coordinator")
    edges_subscribers = [cb for expr, cb, _ in network.subscribers if expr.endswith("*/edges")]
    pose_subscribers = [cb for expr, cb, _ in network.subscribers if expr.endswith("*/pose")]
    assert len(edges_subscribers) == 2 and len(pose_subscribers) == 1  # node, observer
    # Valid messages under an id of fixed width, so that each fake's payload is a byte swap.
    template = "fake000000"
    template_b = template.encode()
    edges = encode(Edges(template, 1.0, 1))
    waiting = encode(Pose(template, None, 0, None, None, None, hops=0, state="waiting", stamp=1.0))

    async def flood(ids: range) -> None:
        for n in ids:
            fake = f"fake{n:06d}"
            # Straight to the callbacks the node and the observer declared (the network then
            # keeps neither these tokens nor the payloads), as the transport would deliver them.
            for watcher in robot_watchers:
                watcher(f"ctrlgraph/{TEAM}/alive/robot/{fake}", True)
            for watcher in candidate_watchers:
                watcher(f"ctrlgraph/{TEAM}/alive/coordinator/z{fake}", True)
            # And one message each, in turn: valid edges, a valid pose, junk on a pose key.
            ident = fake.encode()
            if n % 3 == 0:
                payload = edges.replace(template_b, ident)
                for subscriber in edges_subscribers:
                    subscriber(f"ctrlgraph/{TEAM}/robot/{fake}/edges", payload)
            else:
                payload = waiting.replace(template_b, ident) if n % 3 == 1 else b"\xc1junk"
                for subscriber in pose_subscribers:
                    subscriber(f"ctrlgraph/{TEAM}/robot/{fake}/pose", payload)
            if n % 500 == 0:
                await settle(3)
        await settle()
        clock.set(clock.now() + 1.0)
        clock.run_due()
        await settle()

    async def traced(ids: range) -> int:
        gc.collect()
        tracemalloc.start()
        try:
            before = tracemalloc.take_snapshot()
            await flood(ids)
            gc.collect()
            after = tracemalloc.take_snapshot()
        finally:
            tracemalloc.stop()
        return sum(d.size_diff for d in after.compare_to(before, "filename"))

    # Traced from nothing until every bound is reached, then untraced (tracemalloc makes this
    # five times slower), then traced again for the last 10,000 ids (from 30,000 on,
    # seven times the bounds): there it must not grow.
    first = await traced(range(15_000))
    await flood(range(15_000, 30_000))
    last = await traced(range(30_000, 40_000))
    print(
        f"\n40k fake ids: the first 15k cost {first / 2**20:.1f} MiB (all the bounded state), "
        f"the last 10k {last / 2**10:+.0f} KiB"
    )
    assert len(node._live_robots) <= MAX_LIVE + 1
    assert len(node._live_candidates) <= MAX_LIVE + 1
    assert node.agent is not None and len(node.agent.live_robots) <= MAX_LIVE + 1
    assert len(observer.view.robots) <= MAX_ROBOTS and len(observer.view.candidates) <= MAX_ROBOTS
    # Per-robot tables: the live robots, and at most MAX_ROBOTS more without a token.
    assert len(observer.view.poses) <= 2 * MAX_ROBOTS
    assert len(observer.view.edges) <= 2 * MAX_ROBOTS
    assert len(node.rejections.by_sender) <= 257 and len(observer.rejections.by_sender) <= 257
    assert node.rejections.total >= 2 * (40_000 - MAX_LIVE)  # the tokens beyond the cap
    # 4,096 live fakes with their edges and poses in node, cores and observer: a few MiB; and
    # nothing more per id once the bounds are reached.
    assert first < 40 * 2**20
    assert last < 512 * 2**10
    await node.close()
    observer.close()


async def test_a_burst_of_tokens_reaches_the_cores_as_one_membership_event() -> None:
    node, network, _ = await lone_node(coordinator=False)
    assert node.agent is not None
    seen: list[RobotsChanged] = []
    handle = node.agent.handle

    def spy(event: Any) -> Any:
        if isinstance(event, RobotsChanged):
            seen.append(event)
        return handle(event)

    node.agent.handle = spy  # type: ignore[method-assign]
    hostile = MemoryTransport(network)
    for n in range(300):
        hostile.declare_token(keys.alive_robot_key(TEAM, f"r{n}"))
    await settle()
    assert len(seen) == 1 and len(seen[0].live) == 301
    await node.close()


async def test_membership_lines_are_rate_limited_and_summarised(
    caplog: pytest.LogCaptureFixture,
) -> None:
    node, network, clock = await lone_node(coordinator=False)
    hostile = MemoryTransport(network)
    with caplog.at_level(logging.INFO):
        for n in range(1000):
            hostile.declare_token(keys.alive_robot_key(TEAM, f"r{n}"))
        await settle()
        joined = [r for r in caplog.records if "joined" in r.getMessage()]
        assert len(joined) <= 21
        clock.set(clock.now() + SUMMARY_S + 1)
        clock.run_due()
        await settle()
    assert any("membership change line(s) not logged" in r.getMessage() for r in caplog.records)
    await node.close()


# -- sizes first, summaries -----------------------------------------------------------------


async def test_oversized_payloads_are_rejected_before_decoding(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    node, network, _ = await lone_node()
    decoded: list[str] = []
    real_decode = node_module.decode_on_key

    def counting(team: str, key: str, payload: bytes, expected: str) -> Any:
        decoded.append(expected)
        return real_decode(team, key, payload, expected)

    monkeypatch.setattr(node_module, "decode_on_key", counting)
    hostile = MemoryTransport(network)
    hostile.publish(keys.robot_key(TEAM, "5", "detections"), b"\x00" * (512 * 1024 + 1))
    hostile.publish(keys.robot_key(TEAM, "7", "edges"), b"\x00" * (TOPIC_MAX_BYTES["edges"] + 1))
    hostile.publish(keys.control_graph_key(TEAM, "1"), b"\x00" * (2 * 1024 * 1024 + 1))
    await settle()
    assert decoded == []
    assert node.rejections.by_kind["payload"] == 3
    hostile.publish(keys.robot_key(TEAM, "7", "edges"), b"\x00")
    await settle()
    assert decoded == ["edges"]
    await node.close()


async def test_the_tick_logs_one_summary_line_per_period(caplog: pytest.LogCaptureFixture) -> None:
    node, network, clock = await lone_node()
    hostile = MemoryTransport(network)
    with caplog.at_level(logging.WARNING):
        for n in range(20_000):
            hostile.publish(keys.control_graph_key(TEAM, "1"), bytes([0x81, 0xA1, 0x76, n % 100]))
        await settle()
        for _ in range(int(SUMMARY_S * 2.5 / node.tick_s)):
            clock.set(clock.now() + node.tick_s)
            clock.run_due()
        await settle()
    lines = [r.getMessage() for r in caplog.records]
    summaries = [line for line in lines if "since the last summary" in line]
    assert len(summaries) == 1 and "20000" in summaries[0]
    assert len(lines) <= 12  # a few first-of-a-kind lines and the summary, not 20,000
    await node.close()
