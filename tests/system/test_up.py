"""`ctrlgraph up` with real agent processes: agreement with `select`, faults, clean shutdown."""

from __future__ import annotations

import asyncio
import json
import math
import os
import signal
import time
from pathlib import Path

import msgpack
import pytest

from coordinator.control_graph import build_control_graph
from coordinator.teamfile import load_team_file
from protocol import keys
from tests.system.conftest import agent_alive, agent_pid, processes_with

pytestmark = pytest.mark.asyncio

ZIGZAG = {1: (0, 0), 2: (0.5, 1), 3: (1, 0), 4: (1.5, 1), 5: (2, 0), 6: (2.5, 1)}


def explicit_team(path: Path) -> Path:
    """The zigzag's poses with explicit edges whose errors make robot 2 the optimal anchor."""

    def edge(a: int, b: int, mean: float) -> dict:
        return {
            "from": str(a),
            "to": str(b),
            "config": "cam",
            "error": {"range": {"dist": "normal", "mean": mean, "std": 0.004}},
            "cost": {"power_a": {"dist": "constant", "value": 0.3}},
        }

    robots = [{"id": str(i), "pose": [x, y, 0.0]} for i, (x, y) in ZIGZAG.items()]
    edges = [
        edge(1, 2, 0.01),
        edge(2, 1, 0.01),
        edge(2, 3, 0.05),
        edge(3, 2, 0.01),
        edge(4, 3, 0.02),
        edge(5, 4, 0.02),
        edge(6, 5, 0.02),
        edge(4, 2, 0.01),
    ]
    path.write_text(json.dumps({"team": "explicit", "robots": robots, "edges": edges}))
    return path


def complete(view, size: int) -> bool:
    return (
        view.graph is not None and len(view.graph.members) == size and len(view.graph.frames) == 1
    )


def all_aligned(view, size: int) -> bool:
    graph = view.graph
    return (
        graph is not None
        and sum(1 for p in view.poses.values() if p.state == "aligned" and p.epoch == graph.epoch)
        == size
    )


async def test_up_announces_the_anchor_select_computes_and_aligns_everyone(up, tmp_path) -> None:
    team_file = explicit_team(tmp_path / "team.json")
    offline = build_control_graph(load_team_file(team_file).graph)
    assert offline.anchor == "2"
    run = await up(team_file)
    # Graphs announced while the robots' first edges are still arriving may differ; once every
    # edge is in, the team must settle on exactly the offline answer.
    await run.wait(
        lambda v: complete(v, 6) and v.graph.anchor == offline.anchor, what="the offline anchor"
    )
    await run.wait(lambda v: all_aligned(v, 6), what="every robot aligned")
    graph = run.view.graph
    assert {r: link.parent for r, link in graph.parents.items()} == {
        r: link.parent for r, link in offline.parents.items()
    }
    truth = {r: (x - ZIGZAG[2][0], y - ZIGZAG[2][1]) for r, (x, y) in ZIGZAG.items()}
    for robot, pose in run.view.poses.items():
        assert pose.frame == "2"
        error = math.dist(pose.position, truth[int(robot)])
        assert error < 0.1, (robot, pose.position)


async def test_killed_agent_and_killed_coordinator_are_replaced_in_time(up, example) -> None:
    run = await up(example.path("zigzag6"), "--lease-ms", "1000")
    await run.wait(lambda v: complete(v, 6) and v.graph.anchor == "3", what="the zigzag's graph")
    await run.wait(lambda v: all_aligned(v, 6), what="every robot aligned")
    # SIGKILL a non-coordinator (robot 6, a leaf): a graph without it follows quickly.
    os.kill(agent_pid(run.team, "6"), signal.SIGKILL)
    took = await run.wait(
        lambda v: v.graph is not None and "6" not in v.graph.members, 5.0, "robot 6 dropped"
    )
    assert took < 3.0
    # SIGKILL the coordinator (robot 1): robot 2 takes over within the lease plus one second.
    epoch = run.view.graph.epoch
    assert run.view.graph.coordinator == "1"
    os.kill(agent_pid(run.team, "1"), signal.SIGKILL)
    took = await run.wait(
        lambda v: v.graph is not None and v.graph.coordinator == "2" and v.graph.epoch > epoch,
        5.0,
        "a new coordinator",
    )
    assert took < 1.0 + 1.0
    assert "1" not in run.view.graph.members
    # Robot 2, aligned through robot 3 before, keeps a valid chain; robot 1 is gone.
    await run.wait(lambda v: all_aligned(v, 4), 10.0, "the four survivors aligned")
    # A hung agent (SIGSTOP: sockets stay open) is noticed after the lease it announced (1 s).
    hung = agent_pid(run.team, "5")
    os.kill(hung, signal.SIGSTOP)
    try:
        took = await run.wait(lambda v: "5" not in v.graph.members, 5.0, "robot 5 dropped")
        assert 0.5 < took < 1.0 + 1.0
    finally:
        os.kill(hung, signal.SIGCONT)


async def test_malformed_traffic_does_not_disturb_the_team(up, example) -> None:
    run = await up(example.path("line3"))
    await run.wait(lambda v: complete(v, 3), what="a complete graph")
    await run.wait(lambda v: all_aligned(v, 3), what="every robot aligned")
    before = run.view.graph.epoch
    t = run.transport
    good = msgpack.packb({"v": 1, "kind": "pose", "body": {"robot": "2"}})
    hostile = [
        (keys.robot_key(run.team, "2", "pose"), b"\xff\xfe garbage"),
        (keys.robot_key(run.team, "2", "pose"), good),  # missing fields
        (
            keys.robot_key(run.team, "3", "edges"),
            msgpack.packb({"v": 9, "kind": "edges", "body": {}}),
        ),
        (
            keys.robot_key(run.team, "1", "detections"),
            msgpack.packb(
                {
                    "v": 1,
                    "kind": "detections",
                    "body": {"robot": "2", "stamp": 0.0, "yaw_rad": 0.0, "detections": []},
                }
            ),
        ),  # id mismatch
        (keys.control_graph_key(run.team, "1"), b"\x00" * 64),
    ]
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:
        for key, payload in hostile:
            t.publish(key, payload)
        await asyncio.sleep(0.02)
    # Everyone is still there, still aligned, and no new epoch was caused by the noise.
    await asyncio.sleep(0.5)
    for robot in ("1", "2", "3"):
        assert agent_alive(run.team, robot), f"agent {robot} died"
    await run.wait(lambda v: all_aligned(v, 3), 5.0, "still aligned")
    assert run.view.graph.epoch == before
    assert "dropped a malformed message" in run.log()


async def test_a_team_split_over_three_ups_aligns_as_one(up, example) -> None:
    """``--world-only`` here, ``--robots ... --no-world`` there: one team, one frame."""
    path = example.path("zigzag6")
    world = await up(path, "--world-only")
    first = await up(
        path, "--robots", "1,2,3", "--no-world", "-e", world.transport_endpoint, team=world.team
    )
    second = await up(
        path, "--robots", "4,5,6", "--no-world", "-e", world.transport_endpoint, team=world.team
    )
    await world.wait(lambda view: complete(view, 6), 60.0, "one graph with all six robots")
    await world.wait(lambda view: all_aligned(view, 6), 60.0, "all six aligned")
    assert "started 0 agents and a world" in world.log()
    assert "started 3 agents (no world)" in first.log()
    assert "started 3 agents (no world)" in second.log()
    agents = [argv for argv in processes_with(world.team).values() if "agent" in argv]
    assert sorted(argv[argv.index("--id") + 1] for argv in agents) == [str(i) for i in range(1, 7)]


async def test_ctrl_c_to_the_process_group_stops_every_process(up, example) -> None:
    run = await up(example.path("center4"))
    await run.wait(lambda v: complete(v, 4), what="a complete graph")
    assert len(processes_with(run.team)) >= 6  # up, a world, four agents
    run.stop()
    assert run.process.returncode == 0, run.log()[-2000:]
    for _ in range(200):
        if not processes_with(run.team):
            break
        await asyncio.sleep(0.05)
    assert processes_with(run.team) == {}
