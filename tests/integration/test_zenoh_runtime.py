"""Real Zenoh sessions on loopback (free ports, multicast scouting off), in one process."""

from __future__ import annotations

import ast
import asyncio
import contextlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agent.core import AgentConfig
from coordinator.control_graph import build_control_graph
from coordinator.core import CoordinatorConfig
from ctrlgraph.runtime.node import Node
from protocol import keys
from sim_harness.static_world import run_world
from sim_harness.world import World
from tests.integration.conftest import wait_for

pytestmark = pytest.mark.asyncio


async def test_transport_carries_samples_liveliness_and_queries(sessions) -> None:
    a = await sessions(listen=True)
    b = await sessions()
    samples: list[tuple[str, bytes]] = []
    alive: list[tuple[str, bool]] = []
    a.subscribe("t/**", lambda k, p: samples.append((k, p)), lossy=False)
    a.watch_liveliness("t/alive/*", lambda k, up: alive.append((k, up)))
    b.declare_queryable("t/q", lambda: b"answer")
    token = b.declare_token("t/alive/b")
    await wait_for(lambda: ("t/alive/b", True) in alive)

    # Publish until the subscription is known on b's side (puts before that are lost).
    async def keep_publishing() -> None:
        while True:
            b.publish("t/x", b"hello")
            await asyncio.sleep(0.02)

    task = asyncio.create_task(keep_publishing())
    await wait_for(lambda: ("t/x", b"hello") in samples)
    task.cancel()
    assert await a.get("t/q", timeout_s=2.0) == [("t/q", b"answer")]
    token.close()
    await wait_for(lambda: ("t/alive/b", False) in alive)


async def test_two_agents_and_a_world_over_zenoh_agree_and_fail_over(sessions, example) -> None:
    team = example.team("line3")
    hub = await sessions(listen=True)
    world = World(team, seed=3)
    stop = asyncio.Event()
    world_task = asyncio.create_task(run_world(world, hub, team=team.name, rate_hz=20, stop=stop))
    nodes = {}
    tasks = {}
    for robot in ("1", "2", "3"):
        transport = await sessions()
        nodes[robot] = Node(
            transport,
            team=team.name,
            agent=AgentConfig(team=team.name, robot_id=robot),
            coordinator=CoordinatorConfig(team=team.name, candidate_id=robot),
        )
        tasks[robot] = asyncio.create_task(nodes[robot].run())
    try:
        offline = build_control_graph(team.graph)

        def agreed() -> bool:
            graphs = [n.agent.graph for n in nodes.values()]
            return all(
                g is not None and g.anchor == offline.anchor and len(g.members) == 3 for g in graphs
            )

        await wait_for(agreed)
        await wait_for(lambda: all(n.agent.state == "aligned" for n in nodes.values()))
        for robot, node in nodes.items():
            truth = world.truth(robot, node.agent.frame)
            assert np.linalg.norm(node.agent.position - truth) < 0.15
        epoch = nodes["3"].agent.graph.epoch
        # The coordinator (robot 1) leaves: robot 2 takes over and continues the epochs.
        nodes["1"].stop()
        await tasks.pop("1")
        await wait_for(lambda: nodes["3"].agent.graph.coordinator == "2")
        assert nodes["3"].agent.graph.epoch > epoch
        assert "1" not in nodes["3"].agent.graph.members
    finally:
        for robot, task in tasks.items():
            nodes[robot].stop()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        stop.set()
        await world_task


async def test_a_stock_zenoh_client_reads_the_control_graph_without_project_code(
    sessions, endpoint, example
) -> None:
    team = example.team("line3")
    hub = await sessions(listen=True)
    stop = asyncio.Event()
    world_task = asyncio.create_task(
        run_world(World(team), hub, team=team.name, rate_hz=20, stop=stop)
    )
    transports = [await sessions() for _ in range(3)]
    nodes = [
        Node(
            t,
            team=team.name,
            agent=AgentConfig(team=team.name, robot_id=r),
            coordinator=CoordinatorConfig(team=team.name, candidate_id=r),
        )
        for t, r in zip(transports, ("1", "2", "3"), strict=True)
    ]
    tasks = [asyncio.create_task(n.run()) for n in nodes]
    try:
        await wait_for(
            lambda: all(
                n.agent.graph is not None and len(n.agent.graph.members) == 3 for n in nodes
            )
        )
        script = Path(__file__).with_name("stock_client.py")
        # The client imports nothing of ours: only the standard library, zenoh and msgpack.
        tree = ast.parse(script.read_text())
        imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        imported |= {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
        assert imported == {"json", "sys", "threading", "msgpack", "zenoh"}
        result = await asyncio.to_thread(
            subprocess.run,
            [sys.executable, "-I", str(script), team.name, endpoint, "10"],
            capture_output=True,
            text=True,
            timeout=60,
            cwd="/",
        )
        assert result.returncode == 0, result.stderr
        envelope = json.loads(result.stdout)
        assert envelope["v"] == 1 and envelope["kind"] == "control_graph"
        body = envelope["body"]
        assert body["anchor"] == "2" and body["coordinator"] == "1"
        assert body["parents"]["3"] == {"parent": "2", "config": "kinect_rgbd"}
        assert set(body["members"]) == {"1", "2", "3"} and body["epoch"] >= 1
        for field in ("frames", "objective", "criterion", "policy", "stamp"):
            assert field in body
    finally:
        for node in nodes:
            node.stop()
        for task in tasks:
            await task
        stop.set()
        await world_task
    assert keys.control_graph_key(team.name, "1") == f"ctrlgraph/{team.name}/control_graph/1"


async def test_clients_behind_a_router_reach_each_other(endpoint) -> None:
    """The multi-hop setup of docs/operations.md: a Python router, agents in client mode."""
    from ctrlgraph.runtime.zenoh_transport import ZenohOptions, open_transport

    router = await open_transport(
        ZenohOptions(mode="router", listen=(endpoint,), multicast_scouting=False)
    )
    a = await open_transport(
        ZenohOptions(mode="client", connect=(endpoint,), multicast_scouting=False)
    )
    b = await open_transport(
        ZenohOptions(mode="client", connect=(endpoint,), multicast_scouting=False)
    )
    try:
        got: list[bytes] = []
        alive: list[bool] = []
        a.subscribe("t/pose", lambda k, p: got.append(p), lossy=True)
        a.watch_liveliness("t/alive/*", lambda k, up: alive.append(up))
        token = b.declare_token("t/alive/b")
        await wait_for(lambda: alive == [True])

        async def keep_publishing() -> None:
            while True:
                b.publish("t/pose", b"routed")
                await asyncio.sleep(0.02)

        task = asyncio.create_task(keep_publishing())
        await wait_for(lambda: b"routed" in got)
        task.cancel()
        token.close()
        await wait_for(lambda: alive == [True, False])
    finally:
        for transport in (b, a, router):
            await transport.close()
