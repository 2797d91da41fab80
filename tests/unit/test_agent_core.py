"""The agent's sans-IO core driven event by event, with explicit times (no transport, no clock).

Detections carry their own error distribution, so edge weights are exact; a neighbour's first
detection initialises its track at exactly the measured offset and covariance, so aligned
positions and covariances are exact too.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping, Sequence

import numpy as np
import pytest

from agent.core import (
    MAX_POSES,
    MAX_TRACKS,
    SIGHT_PERIODS,
    AgentConfig,
    AgentCore,
    AlignmentState,
    ControlGraphReceived,
    CoordinatorsChanged,
    DetectionsReceived,
    PoseReceived,
    RobotsChanged,
    Tick,
)
from coordinator.sensors import SENSORS, SensorModel
from protocol import keys
from protocol.commands import Command, LogLine, Publish
from protocol.distributions import Constant, Distribution, Empirical, Normal, Uniform
from protocol.messages import (
    MAX_ABS_COORDINATE_M,
    MAX_ABS_COVARIANCE_M2,
    MAX_DETECTIONS,
    MAX_EDGES,
    MAX_HOPS,
    MAX_PAYLOAD_BYTES,
    ControlGraphMessage,
    Detection,
    Detections,
    Edges,
    FrameInfo,
    ParentLink,
    Pose,
    PoseState,
    decode,
    encode,
)

TEAM = "t"
COORDINATOR = "c"
OWN_VARIANCE_M2 = 0.01  # of every detection below


# -- message builders -------------------------------------------------------------------------


def graph(
    epoch: int,
    parents: Mapping[str, str],
    *,
    anchor: str = "1",
    coordinator: str = COORDINATOR,
    landmarks: Sequence[str] = (),
    config: str = "cam",
) -> ControlGraphMessage:
    """One frame of anchor ``anchor``; ``parents`` maps robot -> local anchor."""
    robots = sorted(({anchor} | set(parents) | set(parents.values())) - set(landmarks))
    return ControlGraphMessage(
        epoch=epoch,
        coordinator=coordinator,
        anchor=anchor,
        parents={robot: ParentLink(parent, config) for robot, parent in parents.items()},
        frames=(FrameInfo(anchor, tuple(r for r in robots if r != anchor)),),
        members=tuple(robots),
        objective="error",
        criterion="mean",
        policy="neutral",
        stamp=0.0,
    )


def seen(
    now: float,
    targets: Mapping[str, tuple[float, float]],
    *,
    robot: str = "2",
    yaw_rad: float = 0.0,
    error_m: float = 0.02,
    config: str = "cam",
    landmarks: Sequence[str] = (),
) -> DetectionsReceived:
    """Our perception at ``now``: each target at a body-frame offset (metres)."""
    detections = tuple(
        Detection(
            target=target,
            config=config,
            position=offset,
            covariance=((OWN_VARIANCE_M2, 0.0), (0.0, OWN_VARIANCE_M2)),
            stamp=now,
            error={"range": Constant(error_m)},
            target_kind="landmark" if target in landmarks else "robot",
        )
        for target, offset in targets.items()
    )
    return DetectionsReceived(
        Detections(robot=robot, stamp=now, yaw_rad=yaw_rad, detections=detections), now
    )


def parent_pose(
    now: float,
    *,
    robot: str = "1",
    epoch: int = 1,
    position: tuple[float, float] = (3.0, 4.0),
    variance_m2: float = 0.04,
    state: PoseState = "aligned",
    frame: str = "1",
    hops: int = 0,
) -> PoseReceived:
    """Another robot's pose, received at ``now``."""
    if state == "waiting":
        message = Pose(robot, None, epoch, None, None, None, 0, "waiting", now)
    else:
        covariance = ((variance_m2, 0.0), (0.0, variance_m2))
        message = Pose(robot, frame, epoch, None, position, covariance, hops, state, now)
    return PoseReceived(message, now)


# -- reading commands -------------------------------------------------------------------------


def poses(commands: Iterable[Command]) -> list[Pose]:
    out = []
    for command in commands:
        if isinstance(command, Publish) and command.kind == "pose":
            message = decode(command.payload)
            assert isinstance(message, Pose)
            out.append(message)
    return out


def edges(commands: Iterable[Command]) -> list[Edges]:
    out = []
    for command in commands:
        if isinstance(command, Publish) and command.kind == "edges":
            message = decode(command.payload)
            assert isinstance(message, Edges)
            out.append(message)
    return out


def logs(commands: Iterable[Command]) -> list[str]:
    return [command.text for command in commands if isinstance(command, LogLine)]


def diagonal(pose: Pose) -> list[float]:
    assert pose.covariance is not None
    return [pose.covariance[i][i] for i in range(len(pose.covariance))]


# -- set-ups ----------------------------------------------------------------------------------


def following(
    robot: str, *graphs: ControlGraphMessage, live: Iterable[str] = ("1", "2")
) -> AgentCore:
    """A core that sees coordinator ``c`` elected, robots ``live`` alive, and follows ``graphs``."""
    core = AgentCore(AgentConfig(team=TEAM, robot_id=robot))
    core.handle(CoordinatorsChanged(frozenset({COORDINATOR}), 0.0))
    core.handle(RobotsChanged(frozenset(live), 0.0))
    for message in graphs:
        core.handle(ControlGraphReceived(message, 0.0))
    return core


def aligned_child(now: float = 1.0) -> tuple[AgentCore, list[Command]]:
    """Robot 2, local anchor 1 (the frame's anchor), 1 seen at (1, 0.5), 1 at (3, 4)."""
    core = following("2", graph(1, {"2": "1"}))
    out = core.handle(seen(now, {"1": (1.0, 0.5)}))
    out += core.handle(parent_pose(now))
    assert core.state == "aligned"
    return core, out


# -- alignment --------------------------------------------------------------------------------


def test_anchor_publishes_itself_as_the_origin() -> None:
    core = AgentCore(AgentConfig(team=TEAM, robot_id="1"))
    core.handle(CoordinatorsChanged(frozenset({COORDINATOR}), 0.0))
    out = core.handle(ControlGraphReceived(graph(3, {"2": "1"}), 0.5))
    (pose,) = poses(out)
    assert (pose.state, pose.frame, pose.epoch, pose.parent, pose.hops) == (
        "aligned",
        "1",
        3,
        None,
        0,
    )
    assert pose.position == (0.0, 0.0)
    assert pose.covariance == ((0.0, 0.0), (0.0, 0.0))
    assert [c.key for c in out if isinstance(c, Publish)] == [keys.robot_key(TEAM, "1", "pose")]
    assert core.state is AlignmentState.ALIGNED and core.waiting_reason is None


def test_child_aligns_at_parent_minus_offset_once_parent_pose_arrives() -> None:
    core = following("2", graph(1, {"2": "1"}))
    # Not a new estimate and no change of state: nothing to publish.
    assert poses(core.handle(seen(1.0, {"1": (1.0, 0.5)}))) == []
    assert core.state == "waiting" and core.position is None
    assert core.waiting_reason == "no pose from local anchor 1 yet"

    out = core.handle(parent_pose(1.1, position=(3.0, 4.0), variance_m2=0.04))
    (pose,) = poses(out)
    assert (pose.state, pose.frame, pose.epoch, pose.parent, pose.hops) == (
        "aligned",
        "1",
        1,
        "1",
        1,
    )
    assert pose.position == pytest.approx((2.0, 3.5))
    assert diagonal(pose) == pytest.approx([0.04 + OWN_VARIANCE_M2] * 2)
    assert "waiting -> aligned (frame 1, epoch 1, local anchor 1)" in logs(out)
    assert core.waiting_reason is None


def test_detection_is_rotated_to_north_by_the_compass_yaw() -> None:
    core = following("2", graph(1, {"2": "1"}))
    # Facing north (yaw pi/2), the parent 1 m ahead is 1 m north of us.
    core.handle(seen(1.0, {"1": (1.0, 0.0)}, yaw_rad=math.pi / 2))
    (pose,) = poses(core.handle(parent_pose(1.0, position=(0.0, 0.0))))
    assert pose.position == pytest.approx((0.0, -1.0))


def test_child_of_a_landmark_anchor_aligns_without_any_pose() -> None:
    core = following("2", graph(1, {"2": "L"}, anchor="L", landmarks=["L"]), live=["2"])
    (pose,) = poses(core.handle(seen(1.0, {"L": (2.0, -1.0)}, landmarks=["L"])))
    assert (pose.state, pose.frame, pose.parent, pose.hops) == ("aligned", "L", "L", 1)
    assert pose.position == pytest.approx((-2.0, 1.0))
    assert diagonal(pose) == pytest.approx([OWN_VARIANCE_M2] * 2)


def test_aligned_pose_is_rate_limited_and_not_republished_on_the_parents_pose() -> None:
    core, _ = aligned_child(now=1.0)  # last published at 1.0
    min_interval = core.config.min_pose_interval_s
    assert poses(core.handle(seen(1.0 + min_interval / 2, {"1": (1.0, 0.5)}))) == []
    assert poses(core.handle(parent_pose(1.0 + min_interval, position=(3.5, 4.0)))) == []
    (pose,) = poses(core.handle(seen(1.0 + min_interval, {"1": (1.0, 0.5)})))
    assert pose.position == pytest.approx((2.5, 3.5), abs=1e-3)  # follows the parent's new pose


def test_tick_republishes_the_pose_every_heartbeat_even_while_waiting() -> None:
    core = following("2", graph(1, {"2": "1"}))
    heartbeat = core.config.pose_heartbeat_s
    core.handle(Tick(1.0))
    assert poses(core.handle(Tick(1.0 + heartbeat / 2))) == []
    (pose,) = poses(core.handle(Tick(1.0 + heartbeat)))
    assert pose.state == "waiting" and pose.position is None


def test_parent_pose_older_than_timeout_makes_us_stale_with_growing_covariance() -> None:
    core, _ = aligned_child(now=1.0)
    config = core.config
    # Our detections go on, the parent's pose does not.
    broke = 1.0 + config.pose_timeout_s + 0.1
    out = core.handle(seen(broke, {"1": (1.0, 0.5)}))
    (pose,) = poses(out)
    assert core.state is AlignmentState.STALE
    assert (pose.state, pose.frame, pose.parent) == ("stale", "1", "1")
    assert pose.position == pytest.approx((2.0, 3.5))
    assert diagonal(pose) == pytest.approx([0.05] * 2)
    assert core.waiting_reason is not None and "is not aligned in frame 1" in core.waiting_reason
    assert "aligned -> stale (frame 1, epoch 1, local anchor 1)" in logs(out)
    later = core.pose_message(broke + 3.0)
    growth = config.stale_inflation_m2_per_s * 3.0
    assert diagonal(later) == pytest.approx([0.05 + growth] * 2)
    assert later.position == pose.position


def test_parent_leaving_liveliness_makes_us_stale() -> None:
    core, _ = aligned_child(now=1.0)
    (pose,) = poses(core.handle(RobotsChanged(frozenset({"2"}), 1.2)))
    assert pose.state == "stale" and pose.position == pytest.approx((2.0, 3.5))
    assert core.waiting_reason == "local anchor 1 is not alive"
    (heartbeat,) = poses(core.handle(Tick(3.2)))
    growth = core.config.stale_inflation_m2_per_s * 2.0
    assert diagonal(heartbeat) == pytest.approx([0.05 + growth] * 2)


def test_stale_parent_makes_us_stale_without_inflating_twice() -> None:
    core, _ = aligned_child(now=1.0)
    (pose,) = poses(core.handle(parent_pose(1.1, state="stale", variance_m2=0.09)))
    assert (pose.state, pose.frame) == ("stale", "1")
    assert diagonal(pose) == pytest.approx([0.09 + OWN_VARIANCE_M2] * 2)
    # Our own covariance does not grow: the parent's already does.
    assert diagonal(core.pose_message(10.0)) == pytest.approx([0.09 + OWN_VARIANCE_M2] * 2)
    (again,) = poses(core.handle(parent_pose(1.2)))
    assert again.state == "aligned"


def test_parent_lost_from_sight_makes_us_stale_and_its_track_expires() -> None:
    core, _ = aligned_child(now=1.0)
    late = 1.0 + core.config.detection_timeout_s + 0.1
    (pose,) = poses(core.handle(parent_pose(late)))  # a fresh pose, but no fresh detection
    assert pose.state == "stale"
    assert core.waiting_reason == "local anchor 1 lost from sight"
    core.handle(Tick(late))
    assert core.tracks == {} and core.state == "stale"
    assert core.waiting_reason == "local anchor 1 not detected"


# -- epoch changes ------------------------------------------------------------------------------


def test_epoch_change_that_keeps_the_chain_holds_the_estimate_until_the_parent_catches_up() -> None:
    core, _ = aligned_child(now=1.0)
    out = core.handle(ControlGraphReceived(graph(2, {"2": "1"}), 1.1))
    (held,) = poses(out)  # a new graph is always answered
    assert (held.state, held.epoch, held.frame) == ("aligned", 1, "1")
    assert held.position == pytest.approx((2.0, 3.5))
    assert core.state == "aligned" and core.epoch == 1 and core.waiting_reason is None
    assert not any("->" in line for line in logs(out))
    # Detections while the parent is still at epoch 1 keep holding.
    core.handle(seen(1.2, {"1": (1.0, 0.5)}))
    assert core.epoch == 1 and core.state == "aligned"

    (caught_up,) = poses(core.handle(parent_pose(1.3, epoch=2, position=(5.0, 5.0))))
    assert (caught_up.state, caught_up.epoch) == ("aligned", 2)
    assert caught_up.position == pytest.approx((4.0, 4.5))


def test_epoch_change_that_moves_the_chain_waits_until_the_new_parent_is_aligned() -> None:
    # 3 aligns through 2 (child of 1); then the graph hangs 3 directly on 1.
    core = following("3", graph(1, {"2": "1", "3": "2"}), live=["1", "2", "3"])
    core.handle(seen(1.0, {"1": (2.0, 0.0), "2": (1.0, 0.0)}, robot="3"))
    core.handle(parent_pose(1.0, robot="2", position=(1.0, 0.0), variance_m2=0.02, hops=1))
    assert core.state == "aligned" and core.hops == 2

    out = core.handle(ControlGraphReceived(graph(2, {"2": "1", "3": "1"}), 1.1))
    (moved,) = poses(out)
    assert (moved.state, moved.position, moved.frame, moved.parent) == ("waiting", None, None, None)
    assert core.position is None and core.parent is None
    assert "aligned -> waiting (frame -, epoch 1, local anchor -)" in logs(out)
    assert core.waiting_reason == "no pose from local anchor 1 yet"

    # The old parent's aligned pose for the new epoch changes nothing; neither does a
    # new parent's pose that is still of the old epoch.
    out = core.handle(parent_pose(1.2, robot="2", epoch=2, position=(1.0, 0.0), hops=1))
    out += core.handle(seen(1.2, {"1": (2.0, 0.0), "2": (1.0, 0.0)}, robot="3"))
    out += core.handle(parent_pose(1.25, robot="1", epoch=1, position=(0.0, 0.0)))
    out += core.handle(Tick(1.3))
    assert all(p.state == "waiting" and p.position is None for p in poses(out))
    assert core.waiting_reason == "local anchor 1 is at epoch 1"

    (aligned,) = poses(core.handle(parent_pose(1.4, robot="1", epoch=2, position=(0.0, 0.0))))
    assert (aligned.state, aligned.epoch, aligned.parent, aligned.hops) == ("aligned", 2, "1", 1)
    assert aligned.position == pytest.approx((-2.0, 0.0))
    track_variance_m2 = np.diag(core.tracks[("1", "cam")].covariance)  # two detections fused
    assert diagonal(aligned) == pytest.approx(list(0.04 + track_variance_m2))
    assert all(v < OWN_VARIANCE_M2 for v in track_variance_m2)


def test_robot_left_out_of_the_new_graph_drops_its_estimate() -> None:
    core, _ = aligned_child(now=1.0)
    out = core.handle(ControlGraphReceived(graph(2, {"3": "1"}), 1.1))
    (pose,) = poses(out)
    assert pose.state == "waiting" and pose.position is None
    assert core.waiting_reason == "not in control graph epoch 2"


def test_waiting_reason_is_logged_once_per_change_of_reason() -> None:
    core = AgentCore(AgentConfig(team=TEAM, robot_id="2"))
    out = core.handle(CoordinatorsChanged(frozenset({COORDINATOR}), 0.0))
    out += core.handle(RobotsChanged(frozenset({"1", "2"}), 0.0))
    out += core.handle(Tick(0.1))
    out += core.handle(ControlGraphReceived(graph(1, {"2": "1"}), 0.2))
    out += core.handle(Tick(0.3))
    out += core.handle(Tick(0.4))
    out += core.handle(seen(0.5, {"1": (1.0, 0.5)}))
    out += core.handle(seen(0.6, {"1": (1.0, 0.5)}))
    out += core.handle(Tick(0.7))
    out += core.handle(parent_pose(0.8))  # aligned: no reason any more
    out += core.handle(RobotsChanged(frozenset({"2"}), 0.9))
    out += core.handle(Tick(1.0))
    out += core.handle(seen(1.1, {"1": (1.0, 0.5)}))
    states = {state.value for state in AlignmentState}
    assert [line for line in logs(out) if line.split(":")[0] in states] == [
        "waiting: no control graph yet",
        "waiting: local anchor 1 not detected",
        "waiting: no pose from local anchor 1 yet",
        "stale: local anchor 1 is not alive",
    ]


# -- edges ------------------------------------------------------------------------------------


def test_edges_are_published_at_once_on_a_connectivity_change() -> None:
    core = following("2")
    (first,) = edges(core.handle(seen(0.0, {"1": (1.0, 0.0)})))
    assert [(e.target, e.config) for e in first.edges] == [("1", "cam")]
    assert first.edges[0].error["range"].mean() == pytest.approx(0.02)
    assert first.edges[0].distance_m == pytest.approx(1.0)
    out = core.handle(seen(0.05, {"1": (1.0, 0.0), "3": (0.0, 2.0)}))
    (second,) = edges(out)
    assert [e.target for e in second.edges] == ["1", "3"]
    assert second.seq == first.seq + 1
    assert "connectivity changed: now senses ['1', '3']" in logs(out)
    # Same connectivity and weights again: nothing.
    assert edges(core.handle(seen(0.1, {"1": (1.0, 0.0), "3": (0.0, 2.0)}))) == []


def test_edges_are_republished_on_drift_above_threshold_but_not_below() -> None:
    core = following("2")
    config = core.config
    assert config.drift_threshold == pytest.approx(0.10)
    (first,) = edges(core.handle(seen(0.0, {"1": (1.0, 0.0)}, error_m=0.020)))
    # +5 %: checked, below the threshold.
    assert edges(core.handle(seen(0.25, {"1": (1.0, 0.0)}, error_m=0.021))) == []
    # +50 %, but the last drift check was less than drift_min_interval_s ago.
    assert edges(core.handle(seen(0.5, {"1": (1.0, 0.0)}, error_m=0.030))) == []
    (drifted,) = edges(
        core.handle(seen(0.25 + config.drift_min_interval_s, {"1": (1.0, 0.0)}, error_m=0.030))
    )
    assert drifted.seq == first.seq + 1
    assert drifted.edges[0].error["range"].mean() == pytest.approx(0.030)


def test_edges_heartbeat_republishes_unchanged_edges_with_the_same_seq() -> None:
    core = following("2")
    heartbeat = core.config.edges_heartbeat_s
    (first,) = edges(core.handle(seen(0.0, {"1": (1.0, 0.0)})))
    for now in (0.25, 0.5):
        assert edges(core.handle(seen(now, {"1": (1.0, 0.0)}))) == []
    core.handle(seen(heartbeat - 0.25, {"1": (1.0, 0.0)}))
    out = core.handle(Tick(heartbeat))
    (beat,) = edges(out)
    assert beat == first  # the list as it was made (its stamp included), to the byte:
    (payload,) = [c.payload for c in out if isinstance(c, Publish) and c.kind == "edges"]
    assert payload == encode(first)
    # A new term followed: the heartbeat carries it (a list made again, same seq).
    core.handle(ControlGraphReceived(dataclasses.replace(graph(1, {"2": "1"}), term=5), heartbeat))
    core.handle(seen(2 * heartbeat - 0.25, {"1": (1.0, 0.0)}))
    (again,) = edges(core.handle(Tick(2 * heartbeat + 0.01)))
    assert again.seq == first.seq and again.term == 5 and again.stamp > first.stamp


def test_edge_expires_after_detection_timeout() -> None:
    core = following("2")
    timeout = core.config.detection_timeout_s
    (first,) = edges(core.handle(seen(0.0, {"1": (1.0, 0.0)})))
    assert edges(core.handle(Tick(timeout))) == []  # not yet: exactly at the timeout
    out = core.handle(Tick(timeout + 0.01))
    (expired,) = edges(out)
    assert expired.edges == () and expired.seq == first.seq + 1
    assert core.tracks == {} and core.current_edges() == []
    assert "connectivity changed: now senses []" in logs(out)


def test_a_slow_perception_keeps_its_edges_between_messages() -> None:
    """A perception slower than the timeout (0.7 s apart, ticks between) drops nothing.

    With ``detection_timeout_s`` (0.6 s) alone, the tick 0.65 s after each message dropped every
    track until the next message brought them back: two connectivity changes a message.
    """
    core = following("2")
    period = 0.7
    published = edges(core.handle(seen(0.0, {"1": (1.0, 0.0)})))  # no period known yet
    for k in range(1, 10):
        now = k * period
        published += edges(core.handle(seen(now, {"1": (1.0, 0.0)})))
        for late in (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.65):
            published += edges(core.handle(Tick(now + late)))
            assert list(core.tracks) == [("1", "cam")]
    assert all([e.target for e in message.edges] == ["1"] for message in published)
    assert len({message.seq for message in published}) == 1  # heartbeats after the first
    # Silent for good: gone after SIGHT_PERIODS of its period.
    timeout = core.sight_timeout_s()
    assert timeout == pytest.approx(SIGHT_PERIODS * period)
    last = 9 * period
    core.handle(Tick(last + timeout - 0.01))
    assert list(core.tracks) == [("1", "cam")]
    (gone,) = edges(core.handle(Tick(last + timeout + 0.01)))
    assert gone.edges == () and core.tracks == {}


def test_a_ten_hertz_perception_keeps_the_configured_timeout() -> None:
    core = following("2")
    for k in range(10):
        core.handle(seen(0.1 * k, {"1": (1.0, 0.0)}))
    assert core.sight_timeout_s() == core.config.detection_timeout_s
    core.handle(seen(1.0, {}))  # the perception goes on without 1
    assert edges(core.handle(Tick(0.9 + core.config.detection_timeout_s))) == []
    (gone,) = edges(core.handle(Tick(0.9 + core.config.detection_timeout_s + 0.01)))
    assert gone.edges == ()


def test_detection_of_the_wrong_dimensionality_is_dropped_with_a_warning() -> None:
    core = following("2")
    detection = Detection(
        "1",
        "cam",
        (1.0, 0.0, 0.0),
        tuple(tuple(float(i == j) for j in range(3)) for i in range(3)),
        0.0,
    )
    out = core.handle(DetectionsReceived(Detections("2", 0.0, 0.0, (detection,)), 0.0))
    assert core.tracks == {}
    assert any("has 3 coordinates, this team is 2D" in line for line in logs(out))


# -- control graph acceptance -----------------------------------------------------------------


def test_graph_from_a_non_elected_coordinator_is_followed_once_it_is_elected() -> None:
    core = AgentCore(AgentConfig(team=TEAM, robot_id="1"))
    core.handle(CoordinatorsChanged(frozenset({"a", "b"}), 0.0))  # a is elected
    from_b = graph(4, {"2": "1"}, coordinator="b")
    assert core.handle(ControlGraphReceived(from_b, 0.1)) == []
    followed = core.graph
    assert followed is None and core.parent_in_graph() is None

    out = core.handle(CoordinatorsChanged(frozenset({"b"}), 0.2))  # a left: b is elected
    assert core.graph is from_b
    assert logs(out)[0] == "control graph epoch 4 from b: anchor 1, my local anchor -"
    (pose,) = poses(out)
    assert (pose.state, pose.epoch) == ("aligned", 4)


def test_older_or_repeated_epoch_is_ignored() -> None:
    core = following("2", graph(5, {"2": "1"}))
    current = core.graph
    assert current is not None and core.parent_in_graph() == "1"
    assert core.handle(ControlGraphReceived(graph(4, {"2": "3"}), 1.0)) == []
    assert core.handle(ControlGraphReceived(graph(5, {"2": "3"}), 1.0)) == []
    assert core.graph is current and core.parent_in_graph() == "1"
    newer = graph(6, {"2": "3"})
    core.handle(ControlGraphReceived(newer, 1.1))
    assert core.graph is newer and core.parent_in_graph() == "3"


def test_robot_type_is_carried_by_the_config() -> None:
    assert AgentConfig(team=TEAM, robot_id="2").robot_type is None
    core = AgentCore(AgentConfig(team=TEAM, robot_id="2", robot_type="type1"))
    assert core.config.robot_type == "type1"


def test_positions_are_numpy_arrays_of_the_team_dims() -> None:
    core, _ = aligned_child()
    assert isinstance(core.position, np.ndarray) and core.position.shape == (2,)
    assert core.covariance is not None and core.covariance.shape == (2, 2)


# -- drift: every distribution of every edge, mean and spread -----------------------------------


def detected(
    now: float,
    *,
    error: Mapping[str, Distribution] | None = None,
    cost: Mapping[str, Distribution] | None = None,
    target: str = "1",
) -> DetectionsReceived:
    """Robot 2 sees ``target`` 1 m ahead with the given error and cost maps."""
    detection = Detection(
        target=target,
        config="cam",
        position=(1.0, 0.0),
        covariance=((OWN_VARIANCE_M2, 0.0), (0.0, OWN_VARIANCE_M2)),
        stamp=now,
        error=error if error is not None else {"range": Constant(0.02)},
        cost=cost,
    )
    return DetectionsReceived(Detections("2", now, 0.0, (detection,)), now)


@pytest.mark.parametrize(
    ("label", "before", "small", "large"),
    [
        (
            "error mean",
            {"error": {"range": Normal(0.02, 0.005)}},
            {"error": {"range": Normal(0.021, 0.005)}},
            {"error": {"range": Normal(0.03, 0.005)}},
        ),
        (
            "error spread",
            {"error": {"range": Normal(0.02, 0.005)}},
            {"error": {"range": Normal(0.02, 0.0052)}},
            {"error": {"range": Normal(0.02, 0.02)}},
        ),
        (
            "cost mean",
            {"cost": {"latency_ms": Constant(10.0)}},
            {"cost": {"latency_ms": Constant(10.5)}},
            {"cost": {"latency_ms": Constant(30.0)}},
        ),
        (
            "cost spread",
            {"cost": {"latency_ms": Uniform(40.0, 50.0)}},
            {"cost": {"latency_ms": Uniform(40.2, 49.8)}},
            {"cost": {"latency_ms": Uniform(30.0, 60.0)}},
        ),
        (
            "second error component",
            {"error": {"range": Constant(0.02), "bearing": Normal(0.01, 0.001)}},
            {"error": {"range": Constant(0.02), "bearing": Normal(0.0105, 0.001)}},
            {"error": {"range": Constant(0.02), "bearing": Normal(0.01, 0.004)}},
        ),
        (
            "a component appears",
            {"cost": {"power_a": Constant(1.0)}},
            {"cost": {"power_a": Constant(1.0)}},
            {"cost": {"power_a": Constant(1.0), "latency_ms": Constant(1.0)}},
        ),
    ],
)
def test_any_distribution_of_an_edge_drifting_republishes_at_once(
    label: str,
    before: Mapping[str, Mapping[str, Distribution]],
    small: Mapping[str, Mapping[str, Distribution]],
    large: Mapping[str, Mapping[str, Distribution]],
) -> None:
    core = following("2")
    config = core.config
    assert config.drift_threshold == pytest.approx(0.10)
    (first,) = edges(core.handle(detected(0.0, **before)))
    # Below the threshold (at most +5 %): checked, nothing sent.
    assert edges(core.handle(detected(0.25, **small))) == [], label
    # Far above, but the last check was less than drift_min_interval_s ago.
    assert edges(core.handle(detected(0.5, **large))) == [], label
    later = 0.25 + config.drift_min_interval_s
    assert later < config.edges_heartbeat_s  # so not the heartbeat
    (drifted,) = edges(core.handle(detected(later, **large)))
    assert drifted.seq == first.seq + 1, label
    edge = drifted.edges[0]
    kind, dists = next(iter(large.items()))
    assert dict(edge.error if kind == "error" else edge.cost) == dict(dists)


# -- bounds: nothing the agent publishes can be out of range ------------------------------------


def test_an_estimate_beyond_the_coordinate_bound_is_not_published() -> None:
    core = following("2", graph(1, {"2": "1"}))
    core.handle(seen(1.0, {"1": (-1.0, 0.0)}))  # the parent is 1 m behind us
    out = core.handle(parent_pose(1.0, position=(MAX_ABS_COORDINATE_M, 0.0)))
    assert core.state == "waiting" and core.position is None
    assert core.waiting_reason is not None
    assert core.waiting_reason.startswith("estimate out of range (position")
    assert [p.state for p in poses(out + core.handle(Tick(1.05)))] == ["waiting"]
    # Logged once, however often it is re-evaluated.
    out = core.handle(seen(1.1, {"1": (-1.0, 0.0)})) + core.handle(seen(1.2, {"1": (-1.0, 0.0)}))
    assert not any("out of range" in line for line in logs(out))
    # Back in range: aligned again.
    (pose,) = poses(core.handle(parent_pose(1.3, position=(MAX_ABS_COORDINATE_M - 2.0, 0.0))))
    assert pose.state == "aligned" and pose.position == pytest.approx((1e6 - 1.0, 0.0))


def test_an_estimate_beyond_the_covariance_bound_makes_an_aligned_robot_stale() -> None:
    core, _ = aligned_child(now=1.0)
    out = core.handle(parent_pose(1.1, variance_m2=MAX_ABS_COVARIANCE_M2))
    out += core.handle(seen(1.2, {"1": (1.0, 0.5)}))
    assert core.state == "stale"  # keeps its last estimate, degrading
    assert core.waiting_reason == "estimate out of range (covariance beyond 1e+06 m^2)"
    assert all(p.covariance is None or max(diagonal(p)) <= 1e6 for p in poses(out))


def test_a_local_anchor_at_the_hop_bound_cannot_be_aligned_to() -> None:
    core = following("2", graph(1, {"2": "1"}))
    core.handle(seen(1.0, {"1": (1.0, 0.5)}))
    core.handle(parent_pose(1.0, hops=MAX_HOPS))
    assert core.state == "waiting"
    assert core.waiting_reason == f"local anchor 1 is {MAX_HOPS} hops from its anchor"
    (pose,) = poses(core.handle(parent_pose(1.1, hops=MAX_HOPS - 1)))
    assert pose.state == "aligned" and pose.hops == MAX_HOPS


def test_stale_inflation_stops_at_the_covariance_bound() -> None:
    core, _ = aligned_child(now=1.0)
    core.handle(parent_pose(1.05, variance_m2=MAX_ABS_COVARIANCE_M2 - 1.0))
    core.handle(seen(1.06, {"1": (1.0, 0.5)}))
    assert core.state == "aligned"
    core.handle(RobotsChanged(frozenset({"2"}), 1.1))  # the parent left: stale
    for later in (2.0, 1e4, 1e9):
        pose = core.pose_message(later)
        assert pose.state == "stale" and max(diagonal(pose)) == pytest.approx(1e6)
        assert max(abs(x) for row in pose.covariance or () for x in row) <= MAX_ABS_COVARIANCE_M2
    (beat,) = poses(core.handle(Tick(1e9)))
    assert decode(encode(beat)) == beat


def test_own_detections_beyond_the_bounds_are_dropped_without_breaking_the_filter() -> None:
    core = following("2", graph(1, {"2": "1"}))
    core.handle(seen(1.0, {"1": (1.0, 0.5)}))
    before = core.tracks[("1", "cam")].offset.copy()
    # (1e6, 1e6) turned by 45 degrees is 1.41e6 m north: beyond the coordinate bound.
    out = core.handle(seen(1.1, {"1": (1e6, 1e6)}, yaw_rad=math.pi / 4))
    # 1 km away with a compass noise of 2 pi: a variance of 4e7 m^2.
    far = Detection("1", "cam", (1e3, 0.0), ((1.0, 0.0), (0.0, 1.0)), 1.2)
    out += core.handle(DetectionsReceived(Detections("2", 1.2, 0.0, (far,), 2 * math.pi), 1.2))
    assert core.tracks[("1", "cam")].offset == pytest.approx(before)
    assert sum("dropped (logged once)" in line for line in logs(out)) == 1


def test_a_singular_update_restarts_the_track_instead_of_raising() -> None:
    core = following("2")
    zero = ((0.0, 0.0), (0.0, 0.0))
    twice = tuple(Detection("1", "cam", (1.0, float(k)), zero, 1.0) for k in range(2))
    core.handle(DetectionsReceived(Detections("2", 1.0, 0.0, twice), 1.0))
    track = core.tracks[("1", "cam")]
    assert track.offset == pytest.approx((1.0, 1.0))  # restarted from the second
    assert np.all(np.isfinite(track.covariance))


def test_a_jump_of_the_perception_clock_restarts_the_track() -> None:
    core = following("2")
    core.handle(seen(0.0, {"1": (1.0, 0.0)}))
    core.handle(seen(0.1, {"1": (1.0, 0.0)}))
    assert core.tracks[("1", "cam")].updates == 2
    # Stamps jump by 1e11 s (a clock reset or a broken stamp), then go back to normal.
    for stamp in (1e11, 0.2):
        detection = Detection("1", "cam", (2.0, 0.0), ((0.01, 0.0), (0.0, 0.01)), stamp)
        core.handle(DetectionsReceived(Detections("2", stamp, 0.0, (detection,)), 0.2))
        track = core.tracks[("1", "cam")]
        assert track.updates == 1 and track.offset == pytest.approx((2.0, 0.0))


def test_an_empty_error_map_falls_back_to_the_sensor_model() -> None:
    core = following("2")
    detection = Detection("1", "kinect_rgbd", (1.0, 0.0), ((0.01, 0.0), (0.0, 0.01)), 0.0, {})
    (sent,) = edges(core.handle(DetectionsReceived(Detections("2", 0.0, 0.0, (detection,)), 0.0)))
    assert set(sent.edges[0].error) == {"range", "bearing"}


def test_tracks_are_bounded_and_the_least_recently_seen_go_first() -> None:
    core = following("2")
    cov = ((0.01, 0.0), (0.0, 0.01))
    sent: list[Edges] = []
    for frame in range(3):
        batch = tuple(
            Detection(f"t{frame}-{k}", "cam", (1.0, 0.0), cov, float(frame), {"r": Constant(0.1)})
            for k in range(MAX_DETECTIONS)
        )
        now = frame * 0.1
        sent += edges(core.handle(DetectionsReceived(Detections("2", now, 0.0, batch), now)))
        assert len(core.tracks) == len(core._observed) <= MAX_TRACKS
    assert {target for target, _ in core.tracks} == {f"t2-{k}" for k in range(MAX_DETECTIONS)}
    assert all(len(message.edges) <= MAX_EDGES for message in sent)


def test_poses_of_other_robots_are_bounded_and_the_local_anchors_is_kept() -> None:
    core = following("2", graph(1, {"2": "1"}))
    core.handle(parent_pose(0.5))
    for k in range(100):
        core.handle(parent_pose(1.0 + k, robot=f"r{k}"))
    assert len(core.poses) <= MAX_POSES and "1" in core.poses


def test_edges_too_large_for_one_message_are_cut_to_fit() -> None:
    core = following("2")
    huge = {f"c{k}": Empirical(tuple(0.001 * (j + 1) for j in range(1024))) for k in range(16)}
    cov = ((0.01, 0.0), (0.0, 0.01))
    batch = tuple(Detection(f"t{k}", "cam", (1.0, 0.0), cov, 0.0, huge) for k in range(20))
    out = core.handle(DetectionsReceived(Detections("2", 0.0, 0.0, batch), 0.0))
    (payload,) = [c.payload for c in out if isinstance(c, Publish) and c.kind == "edges"]
    assert len(payload) <= MAX_PAYLOAD_BYTES
    message = decode(payload)
    assert isinstance(message, Edges) and 0 < len(message.edges) < 20
    assert sum("edge(s) left out" in line for line in logs(out)) == 1


def test_a_sensor_model_beyond_the_bounds_leaves_its_edge_out_with_a_warning() -> None:
    wild = SensorModel(
        "wild", 1.0, (1.0, 2.0), math.pi, 0.0, 10.0, 0.002, "camera", (0.01, 0.1, 1e6, 1e12, 0, 0)
    )
    core = AgentCore(AgentConfig(team=TEAM, robot_id="2", sensors={"wild": wild, **SENSORS}))
    cov = ((0.01, 0.0), (0.0, 0.01))
    far = Detection("1", "wild", (1000.0, 0.0), cov, 0.0)  # a range error of 1e12 m at 1 km
    near = Detection("3", "kinect_rgbd", (1.0, 0.0), cov, 0.0)
    out = core.handle(DetectionsReceived(Detections("2", 0.0, 0.0, (far, near)), 0.0))
    (sent,) = edges(out)
    assert [e.target for e in sent.edges] == ["3"]
    assert sum("cannot be sent" in line for line in logs(out)) == 1
