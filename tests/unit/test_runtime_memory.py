"""The real agent and coordinator cores and nodes, over the in-memory transport and clock."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coordinator.control_graph import build_control_graph
from coordinator.teamfile import parse_team
from protocol import keys
from protocol.messages import ControlGraphMessage, FrameInfo, ParentLink, encode
from tests.memteam import MemoryTeam, settle

pytestmark = pytest.mark.asyncio


def errors(team: MemoryTeam) -> dict[str, float]:
    out = {}
    for robot, node in team.nodes.items():
        agent = node.agent
        assert agent is not None
        if agent.state == "aligned" and agent.position is not None and agent.frame is not None:
            out[robot] = float(
                np.linalg.norm(agent.position - team.world.truth(robot, agent.frame))
            )
    return out


async def test_team_converges_on_the_offline_anchor_and_aligns(example) -> None:
    team = MemoryTeam(example.team("zigzag6"))
    await team.start()
    await team.run(3.0)
    offline = build_control_graph(team.team.graph)
    for robot in team.nodes:
        graph = team.graph_of(robot)
        assert graph is not None and graph.anchor == offline.anchor == "3"
        assert {r: link.parent for r, link in graph.parents.items()} == {
            r: link.parent for r, link in offline.parents.items()
        }
    err = errors(team)
    assert set(err) == set(team.nodes)  # everyone aligned
    assert max(err.values()) < 0.15
    # Robot 6 is three hops from the anchor; its covariance is the chain's, not a constant.
    agent6 = team.nodes["6"].agent
    agent2 = team.nodes["2"].agent
    assert agent6.hops == 3 and agent2.hops == 1
    assert np.trace(agent6.covariance) > np.trace(agent2.covariance) > 0


async def test_explicit_edges_give_the_same_control_graph_as_select(example) -> None:
    team = MemoryTeam(example.team("figure1"))
    await team.start()
    await team.run(2.0)
    offline = build_control_graph(team.team.graph)
    graph = team.graph_of("S")
    assert graph.anchor == offline.anchor == "G"
    assert graph.parents["S"].parent == offline.parents["S"].parent == "A"


async def test_leaving_robot_is_dropped_and_its_children_realign(example) -> None:
    team = MemoryTeam(example.team("zigzag6"))
    await team.start()
    await team.run(2.0)
    before = team.graph_of("6").epoch
    await team.remove("4")  # 5 and 6 aligned through 4
    await team.run(1.0)
    graph = team.graph_of("6")
    assert graph.epoch > before
    assert "4" not in graph.members and "4" not in graph.parents
    # 5 now senses only 4 (gone): the partition rule gives 5 and 6 a frame of their own.
    assert graph.frame_of("5").anchor == "5"
    assert team.nodes["6"].agent.frame == "5" and team.nodes["6"].agent.state == "aligned"


async def test_coordinator_handover_continues_the_epoch_sequence(example) -> None:
    team = MemoryTeam(example.team("zigzag6"))
    await team.start()
    await team.run(2.0)
    assert team.coordinator().name == "1"
    epoch = team.graph_of("3").epoch
    await team.remove("1")
    await team.run(0.5)
    assert team.coordinator().name == "2"
    graph = team.graph_of("3")
    assert graph.coordinator == "2" and graph.epoch > epoch
    # A restarted robot 1 (fresh state) learns the epoch before claiming: no stale epoch 1.
    await team.add("1")
    await team.run(1.0)
    assert team.coordinator().name == "1"
    latest = team.graph_of("3")
    assert latest.coordinator == "1" and latest.epoch > graph.epoch


async def test_announcements_from_others_or_with_old_epochs_are_ignored(example) -> None:
    team = MemoryTeam(example.team("line3"))
    await team.start()
    await team.run(2.0)
    current = team.graph_of("3")
    forged = ControlGraphMessage(
        epoch=current.epoch + 10,
        coordinator="3",
        anchor="3",
        parents={},
        frames=(FrameInfo("3", ("3",)),),
        members=("3",),
        objective="error",
        criterion="mean",
        policy="neutral",
        stamp=0.0,
    )
    old = ControlGraphMessage(
        epoch=current.epoch,
        coordinator="1",
        anchor="1",
        parents={"2": ParentLink("1", "x")},
        frames=(FrameInfo("1", ("1", "2")),),
        members=("1", "2"),
        objective="error",
        criterion="mean",
        policy="neutral",
        stamp=0.0,
    )
    for message in (forged, old):
        team.world_transport.publish(
            keys.control_graph_key(team.name, message.coordinator), encode(message)
        )
        await settle()
    assert team.graph_of("3") == current


async def test_malformed_payloads_are_counted_dropped_and_change_nothing(example) -> None:
    team = MemoryTeam(example.team("line3"))
    await team.start()
    await team.run(2.0)
    node = team.nodes["3"]
    agent = node.agent
    snapshot = (agent.graph, agent.state, agent.parent, agent.position.copy())
    good_pose = encode(team.nodes["2"].agent.pose_message(team.clock.now()))
    bad = [
        (keys.robot_key(team.name, "2", "pose"), b"\x00\x01 not msgpack"),
        (keys.robot_key(team.name, "9", "pose"), good_pose),  # body robot 2 on robot 9's key
        (keys.robot_key(team.name, "2", "pose"), good_pose.replace(b"aligned", b"alignex")),
        (keys.robot_key(team.name, "2", "edges"), good_pose),  # a pose where edges belong
        (keys.control_graph_key(team.name, "1"), b"\x93\x01\x02\x03"),
        (keys.robot_key(team.name, "3", "detections"), b"{}"),
    ]
    for key, payload in bad:
        team.world_transport.publish(key, payload)
    await settle()
    assert node.rejections.total >= 5
    assert (agent.graph, agent.state, agent.parent) == snapshot[:3]
    assert np.array_equal(agent.position, snapshot[3])
    await team.run(0.5)  # and it keeps working
    assert agent.state == "aligned"


async def test_robot_goes_stale_when_its_local_anchor_vanishes_then_reparents(example) -> None:
    team = MemoryTeam(example.team("center4"))
    await team.start()
    await team.run(2.0)
    child = team.nodes["3"].agent
    assert child.parent == "2" and child.state == "aligned"
    # Robot 2's agent dies but the coordinator (robot 1) has not recomputed yet: stale first.
    node2 = team.nodes.pop("2")
    await node2.close()
    await team.step(0.01, robots=["3"])
    assert child.state == "stale" and child.frame == "2"
    now = team.clock.now()
    early, late = child.pose_message(now), child.pose_message(now + 2.0)
    assert early.state == late.state == "stale"
    assert late.covariance[0][0] > early.covariance[0][0] + 0.015  # inflated with time
    await team.run(1.0)
    # Robot 2 is gone for good: 3 senses only 2, so it becomes its own frame's anchor.
    assert child.state == "aligned" and child.frame == "3"


async def test_landmark_anchor_aligns_robots_to_it(example) -> None:
    team = MemoryTeam(example.team("landmark"))
    await team.start()
    await team.run(3.0)
    graph = team.graph_of("1")
    assert graph.anchor == "L1" and "L1" not in graph.members
    err = errors(team)
    assert set(err) == {"1", "2", "3", "4"}
    assert all(team.nodes[r].agent.frame == "L1" for r in err)
    assert max(err.values()) < 0.1


@pytest.mark.parametrize("dims", [1, 3])
async def test_one_and_three_dimensional_teams_align(dims: int) -> None:
    if dims == 1:  # robots on a line, facing each other in pairs (yaw 0 or pi)
        robots = [
            {"id": "1", "pose": [0.0, 0.0, 0.0], "type": "kinect"},
            {"id": "2", "pose": [1.0, 0.0, math.pi], "type": "kinect"},
            {"id": "3", "pose": [2.0, 0.0, math.pi], "type": "kinect"},
        ]
    else:  # a UAV one metre above a ground robot, both seeing each other
        robots = [
            {"id": "1", "pose": [0.0, 0.0, 0.0, 0.0], "type": "kinect"},
            {"id": "2", "pose": [1.2, 0.0, 0.3, math.pi], "type": "kinect"},
            {"id": "3", "pose": [2.4, 0.0, 0.0, math.pi], "type": "kinect"},
        ]
    team = MemoryTeam(parse_team({"team": f"d{dims}", "robots": robots}))
    team.world.dims = dims
    await team.start()
    await team.run(2.0)
    err = errors(team)
    assert set(err) == {"1", "2", "3"}, {r: n.agent.state for r, n in team.nodes.items()}
    assert max(err.values()) < 0.15
    assert all(len(team.nodes[r].agent.position) == dims for r in err)


async def test_standalone_coordinator_with_the_lowest_id_runs_the_team(example) -> None:
    from coordinator.core import CoordinatorConfig
    from ctrlgraph.runtime.memory import MemoryTransport
    from ctrlgraph.runtime.node import Node

    team = MemoryTeam(example.team("center4"))
    laptop = Node(
        MemoryTransport(team.network),
        team=team.name,
        coordinator=CoordinatorConfig(team=team.name, candidate_id="0"),
        clock=team.clock,
    )
    await laptop.start()
    team.nodes["0"] = laptop
    await team.start()
    await team.run(2.0)
    graph = team.graph_of("3")
    assert graph.coordinator == "0" and graph.anchor == "2"
    assert laptop.agent is None and laptop.coordinator.elected


async def test_min_id_strategy_anchors_the_lowest_id(example) -> None:
    team = MemoryTeam(example.team("zigzag6"), coordinator_options={"strategy": "min-id"})
    await team.start()
    await team.run(2.0)
    graph = team.graph_of("6")
    assert graph.anchor == "1" and graph.strategy == "min-id"
    assert team.nodes["6"].agent.hops == 5


async def test_the_perception_clock_need_not_match_the_agents_clock(example) -> None:
    # Simulated time starts at 0 while the agents' clocks read about 1000 s: freshness is judged
    # by receive time, the Kalman filter by the perception's own stamps.
    team = MemoryTeam(example.team("zigzag6"), perception_offset_s=-1000.0)
    await team.start()
    await team.run(3.0)
    err = errors(team)
    assert set(err) == set(team.nodes)
    pose = team.nodes["6"].agent.pose_message(team.clock.now())
    assert pose.stamp == pytest.approx(team.clock.now() - 1000.0, abs=0.2)  # the perception's time


async def test_an_agent_asked_to_log_to_rerun_records_its_estimates(example, tmp_path) -> None:
    from ctrlgraph.runtime.viz import TeamRecorder, open_recording
    from tests.system.test_watch_rerun import entity_paths

    team = MemoryTeam(example.team("line3"))
    await team.start()
    path = tmp_path / "agent3.rrd"
    recorder = TeamRecorder(open_recording(str(path), recording_id=team.name))
    recorder.follow_node(team.nodes["3"])
    await team.run(1.5)
    recorder.rec.flush()
    recorder.rec.disconnect()
    paths = entity_paths(path)
    assert {"/world/estimate/3", "/world/estimate/3/covariance", "/metrics/3/sigma_m"} <= paths
    assert {"/team/control_graph", "/events"} <= paths  # the graphs it accepted
