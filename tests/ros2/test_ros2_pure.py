"""The ROS 2 bridge's rules without ROS: names, conversions, the mirror's scene, command lines.

These need neither rclpy nor a network, and run everywhere.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from coordinator.core import CoordinatorConfig
from ctrlgraph.ros2 import names
from ctrlgraph.ros2.commands import ros2_agent_command, ros2_mirror_command
from ctrlgraph.ros2.convert import (
    GENERIC_CONFIG,
    UNKNOWN_ROTATION_VAR,
    RosInputError,
    RosRangeError,
    detection_from_ros,
    detection_to_ros,
    from_ros_time,
    heading_from_ros,
    pose_fields,
    quaternion_from_yaw,
    to_ros_time,
)
from ctrlgraph.ros2.scene import LEVEL_OK, LEVEL_STALE, LEVEL_WARN, markers, team_rows
from ctrlgraph.runtime.observer import TeamView
from ctrlgraph.runtime.processes import agent_command
from ctrlgraph.runtime.zenoh_transport import ZenohOptions
from protocol.inbound import fault_kind
from protocol.messages import ControlGraphMessage, FrameInfo, ParentLink, Pose

TOKEN = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


# -- names ------------------------------------------------------------------------------------


@given(st.text(min_size=1, max_size=12))
def test_tokens_are_valid_ros_names_and_one_to_one(text: str) -> None:
    body = names.token(text)
    assert names.untoken(body) == text
    for token in (names.robot_token(text), names.team_token(text)):
        assert TOKEN.match(token), token
        assert "__" not in token and not token.endswith("_")


@given(st.text(min_size=1, max_size=6), st.text(min_size=1, max_size=6))
def test_different_ids_get_different_tokens(a: str, b: str) -> None:
    assert (names.token(a) == names.token(b)) == (a == b)


def test_the_names_of_the_issue() -> None:
    assert names.pose_topic("demo", "1") == "/ctrlgraph/demo/r1/pose"
    assert names.control_graph_topic("demo") == "/ctrlgraph/demo/control_graph"
    assert names.markers_topic("demo") == "/ctrlgraph/demo/markers"
    assert names.status_topic("demo") == "/ctrlgraph/demo/status"
    assert names.frame_id("demo", "3") == "ctrlgraph/demo/r3"
    assert names.detections_topic("demo", "2", "kinect_rgbd") == (
        "/ctrlgraph/demo/r2/detections/kinect_rgbd"
    )
    assert names.detections_topic("demo", "2", None) == "/ctrlgraph/demo/r2/detections"
    assert names.heading_topic("demo", "2", "imu") == "/ctrlgraph/demo/r2/imu"
    assert names.team_token("7") == "_37" and names.robot_token("uav-2") == "ruav_2D2"
    assert names.parse_target("landmark/L1") == ("L1", True)
    assert names.parse_target("2") == ("2", False)


# -- time and poses into ROS ---------------------------------------------------------------


@given(st.floats(min_value=-2.0e9, max_value=2.0e9, allow_nan=False))
def test_ros_time_round_trip(stamp: float) -> None:
    sec, nanosec = to_ros_time(stamp)
    assert 0 <= nanosec < 1_000_000_000
    assert from_ros_time(sec, nanosec) == pytest.approx(stamp, abs=1e-6)


@pytest.mark.parametrize("stamp", [5e10, -5e10, 1e11, math.nan, math.inf])
def test_stamps_ros_cannot_hold_are_refused(stamp: float) -> None:
    with pytest.raises(RosRangeError):
        to_ros_time(stamp)


def make_pose(dims: int = 2, state: str = "aligned", stamp: float = 100.5) -> Pose:
    cov = tuple(
        tuple(0.01 * (i + 1) if i == j else 0.001 for j in range(dims)) for i in range(dims)
    )
    return Pose(
        robot="2",
        frame="1",
        epoch=3,
        parent="1",
        position=tuple(float(k + 1) for k in range(dims)) if state != "waiting" else None,
        covariance=cov if state != "waiting" else None,
        hops=1,
        state=state,  # type: ignore[arg-type]
        stamp=stamp,
    )


@pytest.mark.parametrize("dims", [1, 2, 3])
def test_a_pose_fills_the_position_block_and_marks_rotation_unknown(dims: int) -> None:
    pose = make_pose(dims)
    fields = pose_fields(pose)
    assert fields is not None
    assert fields.frame_anchor == "1" and (fields.sec, fields.nanosec) == (100, 500_000_000)
    assert fields.position == tuple([float(k + 1) for k in range(dims)] + [0.0] * (3 - dims))
    cov = np.asarray(fields.covariance).reshape(6, 6)
    assert np.array_equal(cov[:dims, :dims], np.asarray(pose.covariance))
    assert np.all(cov[dims:3, :] == 0.0) and np.all(cov[:3, 3:] == 0.0)
    assert np.array_equal(np.diag(cov)[3:], [UNKNOWN_ROTATION_VAR] * 3)
    assert np.array_equal(cov, cov.T) and np.all(np.isfinite(cov))


def test_nothing_is_published_while_waiting_and_a_stale_pose_is() -> None:
    assert pose_fields(make_pose(state="waiting")) is None
    assert pose_fields(make_pose(state="stale")) is not None
    with pytest.raises(RosRangeError):
        pose_fields(make_pose(stamp=9e10))


# -- input from ROS -------------------------------------------------------------------------


def cov36(*diagonal: float, **entries: float) -> list[float]:
    out = [0.0] * 36
    for k, value in enumerate(diagonal):
        out[7 * k] = value
    for name, value in entries.items():
        i, j = int(name[1]), int(name[2])
        out[6 * i + j] = value
    return out


def convert(child: str = "2", position=(1.0, 0.5, 0.0), covariance=None, **kw):  # type: ignore[no-untyped-def]
    options = {
        "robot_id": "1",
        "config": "hokuyo_utm30lx",
        "dims": 2,
        "known_robots": {"1", "2"},
        "now": 1000.0,
        "max_age_s": 1.0,
    }
    options.update(kw)
    stamp = options.pop("stamp", 1000.0)
    return detection_from_ros(
        child,
        position,
        cov36(1e-4, 1e-4, 1e-4) if covariance is None else covariance,
        stamp,
        **options,  # type: ignore[arg-type]
    )


def test_a_valid_detection() -> None:
    d = convert()
    assert (d.target, d.target_kind, d.config) == ("2", "robot", "hokuyo_utm30lx")
    assert d.position == (1.0, 0.5) and d.covariance == ((1e-4, 0.0), (0.0, 1e-4))
    assert d.error is None and d.cost is None  # the agent's sensor model supplies them
    landmark = convert("landmark/L1", dims=3)
    assert (landmark.target, landmark.target_kind, len(landmark.position)) == ("L1", "landmark", 3)


def test_the_generic_topic_takes_the_error_from_the_covariance() -> None:
    d = convert(config=None, covariance=cov36(0.0009, 0.0016, 5.0))
    assert d.config == GENERIC_CONFIG and d.cost == {}
    assert d.error is not None and d.error["rms"].mean() == pytest.approx(0.05)


@pytest.mark.parametrize(
    ("child", "position", "covariance", "extra", "kind"),
    [
        ("2", (math.nan, 0.0, 0.0), None, {}, "odometry.pose.position"),
        ("2", (1e9, 0.0, 0.0), None, {}, "odometry.pose.position"),
        ("2", (1.0, 0.0, 0.0), cov36(-1e-4, 1e-4), {}, "odometry.pose.covariance"),
        ("2", (1.0, 0.0, 0.0), cov36(1e-4, 1e-4, c01=5e-5), {}, "odometry.pose.covariance"),
        ("2", (1.0, 0.0, 0.0), cov36(1e-4, 1e-4, c01=1.0, c10=1.0), {}, "odometry.pose.covariance"),
        ("2", (1.0, 0.0, 0.0), cov36(1e-4, math.inf), {}, "odometry.pose.covariance"),
        ("base_link", (1.0, 0.0, 0.0), None, {}, "odometry.child_frame_id"),
        ("landmark/a b", (1.0, 0.0, 0.0), None, {}, "odometry.child_frame_id"),
        ("1", (1.0, 0.0, 0.0), None, {}, "odometry.child_frame_id"),
        ("", (1.0, 0.0, 0.0), None, {}, "odometry.child_frame_id"),
        ("2", (1.0, 0.0, 0.0), None, {"stamp": 0.0}, "odometry.header.stamp"),
        ("2", (1.0, 0.0, 0.0), None, {"stamp": 998.5}, "odometry.header.stamp"),
        ("2", (1.0, 0.0, 0.0), None, {"stamp": 1001.5}, "odometry.header.stamp"),
    ],
)
def test_bad_detections_raise_with_a_stable_fault_kind(
    child: str, position: tuple[float, ...], covariance: list[float] | None, extra: dict, kind: str
) -> None:
    with pytest.raises(RosInputError) as caught:
        convert(child, position, covariance, **extra)
    assert fault_kind(caught.value) == kind
    assert "(at [" not in str(caught.value)


def test_stamps_are_not_judged_without_a_clock_or_a_tolerance() -> None:
    assert convert(stamp=0.0, now=None).stamp == 0.0  # a simulated clock that has not started
    assert convert(stamp=5.0, max_age_s=0.0).stamp == 5.0


@given(st.floats(min_value=-math.pi + 1e-9, max_value=math.pi))
def test_heading_round_trip(yaw: float) -> None:
    heading = heading_from_ros(
        quaternion_from_yaw(yaw), 1e-4, 10.0, source="imu", now=10.0, max_age_s=1.0
    )
    assert heading.yaw_rad == pytest.approx(yaw, abs=1e-9)
    assert heading.yaw_std_rad == pytest.approx(0.01)


@pytest.mark.parametrize(
    ("quaternion", "variance", "kw", "kind"),
    [
        ((0.0, 0.0, math.nan, 1.0), 0.0, {}, "imu.orientation"),
        ((0.0, 0.0, 0.0, 0.0), 0.0, {}, "imu.orientation"),
        ((0.0, 0.0, 0.0, 1.2), 0.0, {}, "imu.orientation"),
        ((0.0, 0.0, 0.0, 1.0), 0.0, {"unknown": True}, "imu.orientation"),
        ((0.0, 0.0, 0.0, 1.0), -1.0, {}, "imu.orientation_covariance"),
        ((0.0, 0.0, 0.0, 1.0), math.nan, {}, "imu.orientation_covariance"),
        ((0.0, 0.0, 0.0, 1.0), 0.0, {"stamp": 0.0}, "imu.header.stamp"),
        ((0.0, 0.0, 0.0, 1.0), 0.0, {"source": "odom", "stamp": 0.0}, "odom.header.stamp"),
        ((0.0, 0.0, 0.0, 2.0), 0.0, {"source": "odom"}, "odom.pose.orientation"),
    ],
)
def test_bad_headings(quaternion: tuple[float, ...], variance: float, kw: dict, kind: str) -> None:
    options = {"source": "imu", "now": 10.0, "max_age_s": 1.0, "stamp": 10.0, **kw}
    stamp = options.pop("stamp")
    with pytest.raises(RosInputError) as caught:
        heading_from_ros(quaternion, variance, stamp, **options)  # type: ignore[arg-type]
    assert fault_kind(caught.value) == kind


def test_a_huge_yaw_variance_is_an_unknown_heading() -> None:
    heading = heading_from_ros((0.0, 0.0, 0.0, 1.0), 1e12, 1.0, source="imu", now=None, max_age_s=1)
    assert heading.yaw_std_rad == pytest.approx(2 * math.pi)


def test_the_player_writes_what_the_input_reads() -> None:
    original = convert("landmark/L1", covariance=cov36(1e-4, 4e-4, c01=1e-5, c10=1e-5))
    child, position, covariance = detection_to_ros(original)
    again = convert(child, position, covariance)
    assert again == original


# -- the mirror's scene ---------------------------------------------------------------------


def graph(anchor: str = "1") -> ControlGraphMessage:
    return ControlGraphMessage(
        epoch=4,
        coordinator="1",
        anchor=anchor,
        parents={"2": ParentLink("1", "cam"), "3": ParentLink("2", "cam")},
        frames=(FrameInfo(anchor, ("1", "2", "3")),),
        members=("1", "2", "3"),
        objective="error",
        criterion="mean",
        policy="neutral",
        stamp=1.0,
    )


def test_rows_and_markers() -> None:
    view = TeamView(robots={"1", "2", "3", "4"})
    assert view.follower.candidates_changed(frozenset({"1"})) is False
    assert view.follower.offer(graph())
    for robot, position in (("1", (0.0, 0.0)), ("2", (1.0, 0.0)), ("3", (2.0, 0.0))):
        view.poses[robot] = Pose(
            robot=robot,
            frame="1",
            epoch=4,
            parent=None if robot == "1" else str(int(robot) - 1),
            position=position,
            covariance=((0.01, 0.0), (0.0, 0.01)),
            hops=int(robot) - 1,
            state="aligned",
            stamp=5.0,
        )
    received = {"1": 10.0, "2": 10.0, "3": 7.0}
    rows = {row.robot: row for row in team_rows(view, received, 10.5, timeout_s=1.0)}
    assert set(rows) == {"1", "2", "3", "4"}
    assert rows["1"].anchor and rows["1"].level == LEVEL_OK and rows["1"].hops == 0
    assert rows["2"].parent == "1" and rows["2"].sigma_m == pytest.approx(math.sqrt(0.02))
    assert rows["3"].state == "stale" and rows["3"].level == LEVEL_STALE  # 3.5 s old
    assert rows["4"].state == "waiting" and rows["4"].level == LEVEL_WARN
    specs = markers(list(rows.values()), "1")
    arrows = [s for s in specs if s.kind == "arrow"]
    assert [a.points for a in arrows] == [
        ((1.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
        ((2.0, 0.0, 0.0), (1.0, 0.0, 0.0)),
    ]
    spheres = [s for s in specs if s.kind == "sphere"]
    assert len(spheres) == 3 and max(spheres, key=lambda s: s.scale[0]).position == (0, 0, 0)
    for spec in specs:
        assert all(math.isfinite(v) for v in (*spec.position, *spec.scale, *spec.color))
    # A landmark anchor is a cube at its frame's origin.
    assert [s.kind for s in markers(list(rows.values()), "L1")][-1] == "cube"


# -- command lines --------------------------------------------------------------------------


def test_the_ros_agent_takes_exactly_the_agents_command_line() -> None:
    zenoh = ZenohOptions(connect=("tcp/127.0.0.1:7447",), lease_ms=2000)
    coordinator = CoordinatorConfig(team="t", candidate_id="5", criterion="max")
    kwargs = {"zenoh": zenoh, "coordinator": coordinator, "robot_type": "type1", "dims": 3}
    plain = agent_command("t", "5", **kwargs)  # type: ignore[arg-type]
    ros = ros2_agent_command("t", "5", **kwargs, sim_time=True, ros_args=["-r", "imu:=/x"])  # type: ignore[arg-type]
    at = plain.index("agent")
    assert ros[:at] == plain[:at] and ros[at] == "ros2"
    assert ros[at + 1 : len(plain)] == plain[at + 1 :]
    assert ros[len(plain) :] == [
        "--heading",
        "imu",
        "--ros-args",
        "-p",
        "use_sim_time:=true",
        "-r",
        "imu:=/x",
    ]
    with pytest.raises(ValueError, match="heading"):
        ros2_agent_command("t", "5", zenoh=zenoh, coordinator=None, heading="gps")


def test_the_ros_commands_parse() -> None:
    from ctrlgraph.cli import build_parser

    zenoh = ZenohOptions(connect=("tcp/127.0.0.1:7447",))
    command = ros2_agent_command(
        "t", "5", zenoh=zenoh, coordinator=None, max_age_s=0.5, ros_namespace="/robot5"
    )
    args = build_parser().parse_args(command[3:])
    assert (args.id, args.no_coordinator, args.max_age_s, args.ros_namespace) == (
        "5",
        True,
        0.5,
        "/robot5",
    )
    mirror = ros2_mirror_command("t", zenoh=zenoh, play_perception=True, publish_clock=True)
    args = build_parser().parse_args(mirror[3:])
    assert args.id is None and args.play_perception and args.publish_clock
    assert args.connect == ["tcp/127.0.0.1:7447"] and args.ros_args == []


# -- the ROS-fed transport ------------------------------------------------------------------


@pytest.mark.asyncio
async def test_a_ros_fed_node_hears_its_detections_only_from_ros() -> None:
    import asyncio

    from agent.core import AgentConfig
    from ctrlgraph.ros2.feed import RosFedTransport
    from ctrlgraph.runtime.memory import MemoryNetwork, MemoryTransport
    from ctrlgraph.runtime.node import Node
    from protocol import keys
    from protocol.messages import Detection, Detections, encode

    network = MemoryNetwork()
    key = keys.robot_key("t", "1", "detections")
    fed = RosFedTransport(MemoryTransport(network), key)
    node = Node(fed, team="t", agent=AgentConfig(team="t", robot_id="1"))
    await node.start()
    try:
        subscribed = {key_expr for key_expr, _, _ in network.subscribers}
        assert key not in subscribed and keys.control_graph_wildcard("t") in subscribed
        frame = Detections(
            robot="1",
            stamp=1.0,
            yaw_rad=0.0,
            detections=(
                Detection("2", "kinect_rgbd", (1.0, 0.0), ((1e-4, 0.0), (0.0, 1e-4)), 1.0),
            ),
        )
        MemoryTransport(network).publish(key, encode(frame))  # someone on the Zenoh key
        await asyncio.sleep(0.01)
        assert node.stats.received["detections"] == 0
        fed.deliver(encode(frame))  # the ROS input
        assert node.stats.received["detections"] == 1
        assert node.agent is not None and ("2", "kinect_rgbd") in node.agent.tracks
        fed.deliver(b"\x00 not msgpack")
        assert node.rejections.total == 1 and node.stats.received["detections"] == 1
    finally:
        await node.close()
        await fed.close()
