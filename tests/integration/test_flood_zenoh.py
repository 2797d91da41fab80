"""Control traffic survives a junk flood, over real Zenoh sessions on loopback.

A separate process -- a stock Zenoh client, ``flooder.py`` -- floods
``ctrlgraph/<team>/robot/*/edges`` (thousands of invented robot ids, small and large payloads,
junk on robot 1's own key too), ``control_graph`` (small, big and oversized junk) and the
liveliness space; a second session holds robot 1's token and publishes a legitimate edges
message and control graph every 200 ms. The receiving node must get both *while the flood is
still going on* and within 3 s, drop what it must by the inbox policy, and keep running without
an exception.
"""

from __future__ import annotations

import asyncio
import subprocess
import sys
from pathlib import Path

import pytest

from coordinator.core import CoordinatorConfig
from ctrlgraph.runtime.node import Node
from protocol import keys
from protocol.messages import (
    MAX_ID_BYTES,
    MAX_ROBOTS,
    ControlGraphMessage,
    Edges,
    FrameInfo,
    Message,
    ParentLink,
    encode,
)
from tests.integration.conftest import wait_for

pytestmark = pytest.mark.asyncio

TEAM = "flood"


def expensive_graph() -> bytes:
    """A valid 1.5 MiB announcement from a stranger: 0.1 s for the receiver to decode."""

    def ident(prefix: str, n: int) -> str:
        return f"{prefix}{n:05d}".ljust(MAX_ID_BYTES, "x")

    robots = [ident("r", n) for n in range(MAX_ROBOTS)]
    return encode(
        ControlGraphMessage(
            epoch=5,
            coordinator="zz",
            anchor=ident("L", 0),
            parents={r: ParentLink(ident("L", n), "c") for n, r in enumerate(robots)},
            frames=tuple(FrameInfo(ident("L", n), (r,)) for n, r in enumerate(robots)),
            members=tuple(robots),
            objective="error",
            criterion="mean",
            policy="neutral",
            stamp=0.0,
        )
    )


def legit_graph() -> ControlGraphMessage:
    return ControlGraphMessage(
        epoch=77,
        coordinator="1",
        anchor="1",
        parents={},
        frames=(FrameInfo("1", ("1",)),),
        members=("1",),
        objective="error",
        criterion="mean",
        policy="neutral",
        stamp=0.0,
    )


async def test_legitimate_edges_and_graphs_get_through_a_junk_flood(
    sessions, endpoint, tmp_path
) -> None:
    receiver_transport = await sessions(listen=True)
    legit = await sessions()
    node = Node(
        receiver_transport, team=TEAM, coordinator=CoordinatorConfig(team=TEAM, candidate_id="9")
    )
    got: list[tuple[str, Message]] = []
    node.add_listener(lambda key, message: got.append((key, message)))
    run = asyncio.create_task(node.run())
    legit.declare_token(keys.alive_robot_key(TEAM, "1"))
    # Candidate 1 is elected, so the receiver only keeps state: the elected coordinator would
    # recompute over the flood's 2,000 invented robots, which costs the core minutes.
    legit.declare_token(keys.alive_coordinator_key(TEAM, "1"))
    await wait_for(lambda: "1" in node._live_robots and "1" in node._live_candidates)
    edges_key, graph_key = keys.robot_key(TEAM, "1", "edges"), keys.control_graph_key(TEAM, "1")

    def received() -> tuple[bool, bool]:
        edges = any(k == edges_key and isinstance(m, Edges) and m.seq >= 1 for k, m in got)
        graph = any(
            k == graph_key and isinstance(m, ControlGraphMessage) and m.epoch == 77 for k, m in got
        )
        return edges, graph

    script = Path(__file__).with_name("flooder.py")
    expensive = tmp_path / "expensive.msgpack"
    expensive.write_bytes(expensive_graph())
    flooder = subprocess.Popen(
        [sys.executable, "-I", str(script), TEAM, endpoint, "40", str(expensive)],
        stdout=subprocess.PIPE,
        text=True,
        cwd="/",
    )
    try:
        assert flooder.stdout is not None
        assert (await asyncio.to_thread(flooder.stdout.readline)).strip() == "flooding"
        await wait_for(lambda: node.rejections.total > 5000, timeout_s=30)
        junk_before = node.rejections.total
        seq = 0
        # Within 3 s (it takes one or two rounds; a plain FIFO of the same size takes 25 or so).
        while not all(received()) and seq < 15:
            seq += 1
            legit.publish(edges_key, encode(Edges("1", float(seq), seq)))
            legit.publish(graph_key, encode(legit_graph()))
            await asyncio.sleep(0.2)
        flooding = flooder.poll() is None
        dropped = dict(receiver_transport.dropped)
        print(f"\n{seq} legitimate round(s); {node.rejections.total} rejected; dropped {dropped}")
        assert received() == (True, True), f"after {seq} legitimate rounds: {received()}"
        assert flooding, "the flood ended before the legitimate messages got through"
        assert node.rejections.total > junk_before  # the flood was still being received
        assert any(k.endswith("oversized") for k in dropped), dropped
        assert node.coordinator is not None and "1" in node.coordinator.edges
        assert len(node._live_robots) <= 2001
        assert dict(node.stats.faults) == {}  # nothing raised
    finally:
        flooder.kill()
        await asyncio.to_thread(flooder.wait)
        if flooder.stdout is not None:
            flooder.stdout.close()
        node.stop()
        await run
