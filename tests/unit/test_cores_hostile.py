"""Hostile input to the sans-IO cores: nothing a peer can send makes ``handle()`` raise.

:mod:`protocol.messages` bounds every field on decoding (``test_messages_hostile.py``); these
tests feed the cores *valid* messages -- decodable, within bounds, often exactly at them -- with
random ids, liveliness changes and time steps (time going backwards included) and check that no
exception escapes, that everything published decodes, and that state kept per remote id stays
bounded. Then each attack measured on a running team is replayed against the cores.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent.core import (
    MAX_POSES,
    MAX_TRACKS,
    AgentConfig,
    AgentCore,
    ControlGraphReceived,
    DetectionsReceived,
    PoseReceived,
)
from coordinator.core import (
    MAX_TOKENLESS_EDGES,
    ControlGraphSeen,
    CoordinatorConfig,
    CoordinatorCore,
    EdgesReceived,
    StartupDone,
)
from coordinator.folding import Objective
from coordinator.risk import RiskPolicy
from protocol.commands import Command, LogLine, Publish
from protocol.distributions import (
    MAX_ABS_PARAMETER,
    Constant,
    Distribution,
    Empirical,
    Normal,
    Uniform,
)
from protocol.election import MAX_PENDING
from protocol.events import CoordinatorsChanged, RobotsChanged, Tick
from protocol.messages import (
    MAX_ABS_ANGLE_RAD,
    MAX_ABS_COORDINATE_M,
    MAX_ABS_COVARIANCE_M2,
    MAX_ABS_STAMP_S,
    MAX_ANGLE_STD_RAD,
    MAX_EPOCH,
    MAX_HOPS,
    MAX_SEQ,
    MAX_TERM,
    ControlGraphMessage,
    Detection,
    Detections,
    EdgeReport,
    Edges,
    FrameInfo,
    LocalProtocolError,
    Message,
    ParentLink,
    Pose,
    decode,
)

TEAM = "t"
ME = "2"  # the agent under test, and the coordinator candidate under test
POOL = ("1", "2", "3", "4", "10", "c", "L")  # ids that collide with each other on purpose

# -- values at and inside the bounds ------------------------------------------------------------


def bounded(bound: float, *, low: float | None = None) -> st.SearchStrategy[float]:
    """Floats in ``[low, bound]``, often exactly at either end or next to zero."""
    lowest = -bound if low is None else low
    edges = [lowest, bound, 0.0, math.nextafter(bound, 0.0), 1e-300]
    return st.one_of(
        st.sampled_from([x for x in edges if lowest <= x <= bound]),
        st.floats(lowest, bound, allow_nan=False, allow_infinity=False),
    )


def counters(high: int, low: int = 0) -> st.SearchStrategy[int]:
    return st.one_of(st.sampled_from([low, low + 1, high - 1, high]), st.integers(low, high))


ids = st.one_of(
    st.sampled_from(POOL),
    st.text("abcxyz019_-.", min_size=1, max_size=64),
)
parameters = bounded(MAX_ABS_PARAMETER)
distributions: st.SearchStrategy[Distribution] = st.one_of(
    st.builds(Constant, parameters),
    st.tuples(parameters, parameters).map(lambda p: Uniform(min(p), max(p))),
    st.builds(Normal, parameters, bounded(MAX_ABS_PARAMETER, low=0.0)),
    st.lists(parameters, min_size=1, max_size=8).map(lambda s: Empirical(tuple(s))),
)
names = st.sampled_from(["range", "bearing", "power_a", "latency_ms", "x"])
dist_maps = st.dictionaries(names, distributions, max_size=3)


@st.composite
def covariances(draw: st.DrawFn, dims: int) -> tuple[tuple[float, ...], ...]:
    """Symmetric PSD matrices with entries up to the bound (eigenvalues in [0, bound])."""
    eigen = [draw(bounded(MAX_ABS_COVARIANCE_M2, low=0.0)) for _ in range(dims)]
    if dims == 1:
        return ((eigen[0],),)
    angle = draw(st.floats(0.0, math.pi))
    rotation = np.eye(dims)
    c, s = math.cos(angle), math.sin(angle)
    rotation[:2, :2] = [[c, -s], [s, c]]
    matrix = rotation @ np.diag(eigen) @ rotation.T
    matrix = np.clip(np.triu(matrix) + np.triu(matrix, 1).T, -MAX_ABS_COVARIANCE_M2, None)
    return tuple(tuple(float(x) for x in row) for row in matrix)


def vectors(dims: int) -> st.SearchStrategy[tuple[float, ...]]:
    coordinate = st.floats(-10.0, 10.0) | bounded(MAX_ABS_COORDINATE_M)
    return st.tuples(*[coordinate] * dims)


stamps = bounded(MAX_ABS_STAMP_S)


def often(value: object, other: st.SearchStrategy) -> st.SearchStrategy:
    """``value`` three times in four, else ``other``."""
    return mostly(st.just(value), other)


def mostly(strategy: st.SearchStrategy, other: st.SearchStrategy) -> st.SearchStrategy:
    """``strategy`` three times in four, else ``other``."""
    return st.one_of(strategy, strategy, strategy, other)


pool_ids = mostly(st.sampled_from(POOL), ids)


dims_of = st.sampled_from([2, 2, 2, 1, 3])  # the team is 2D; other sizes now and then


def valid(build: st.SearchStrategy[Message | None]) -> st.SearchStrategy[Message]:
    """Only what could be sent (a covariance that rounding made non-PSD is not)."""
    return build.filter(lambda m: m is not None)


def attempt(make: object, *args: object, **kwargs: object) -> Message | None:
    try:
        return make(*args, **kwargs)
    except LocalProtocolError:
        return None


@st.composite
def edge_lists(draw: st.DrawFn, robot: str) -> tuple[EdgeReport, ...]:
    pairs = draw(
        st.lists(
            st.tuples(
                pool_ids.filter(lambda t: t != robot),
                st.sampled_from(["cam", "kinect_rgbd"]),
            ),
            max_size=4,
            unique=True,
        )
    )
    return tuple(
        EdgeReport(
            target=target,
            config=config,
            error=draw(st.dictionaries(names, distributions, min_size=1, max_size=3)),
            cost=draw(dist_maps),
            distance_m=draw(st.none() | bounded(4 * MAX_ABS_COORDINATE_M, low=0.0)),
            target_kind=draw(st.sampled_from(["robot", "robot", "landmark"])),
        )
        for target, config in pairs
    )


@st.composite
def edges_messages(draw: st.DrawFn) -> Message | None:
    robot = draw(pool_ids)
    seq = draw(st.integers(0, 9) | counters(MAX_SEQ))
    return attempt(Edges, robot, draw(stamps), seq, draw(edge_lists(robot)))


@st.composite
def poses(draw: st.DrawFn, robot: str = "1", frame: str = "1") -> Message | None:
    """Any pose; mostly from ``robot`` in ``frame`` at a small epoch, with values at the bounds."""
    robot = draw(often(robot, st.sampled_from(POOL) | ids))
    state = draw(st.sampled_from(["aligned", "aligned", "stale", "waiting"]))
    epoch = draw(often(1, counters(MAX_EPOCH)))
    hops = draw(st.integers(0, 3) | counters(MAX_HOPS))
    if state == "waiting":
        return attempt(Pose, robot, None, epoch, None, None, None, hops, "waiting", draw(stamps))
    dims = draw(often(2, dims_of))
    return attempt(
        Pose,
        robot,
        draw(often(frame, st.sampled_from(POOL) | ids)),
        epoch,
        draw(st.none() | ids),
        draw(vectors(dims)),
        draw(covariances(dims)),
        hops,
        state,
        draw(stamps),
    )


@st.composite
def graphs(draw: st.DrawFn) -> Message | None:
    """Any graph, or (half of the time) one that gives us a local anchor from the pool."""
    if draw(st.booleans()):
        anchor = draw(st.sampled_from(POOL))
        parent = draw(st.sampled_from([r for r in POOL if r != ME]))
        robots = sorted({anchor, parent, ME} - ({anchor} if anchor == "L" else set()))
        parents = {ME: ParentLink(parent, "cam")} if anchor != ME else {}
        if parent != anchor:
            parents[parent] = ParentLink(anchor, "cam")
        frames = [FrameInfo(anchor, tuple(r for r in robots if r != anchor))]
        coordinator = draw(st.sampled_from(["1", "1", "c", ME]))
        epoch = draw(st.integers(1, 4) | counters(MAX_EPOCH, low=1))
    else:
        robots = draw(st.lists(ids, min_size=1, max_size=5, unique=True))
        anchor = draw(st.sampled_from(robots) | ids)
        parents = {
            robot: ParentLink(draw(st.sampled_from([*robots, anchor])), "cam")
            for robot in robots
            if robot != anchor and draw(st.booleans())
        }
        frames = [FrameInfo(anchor, tuple(r for r in robots if r != anchor))]
        if draw(st.booleans()):
            frames.append(FrameInfo(draw(ids), tuple(draw(st.lists(ids, max_size=2)))))
        coordinator = draw(st.sampled_from([ME, "1", "c", "10"]) | ids)
        epoch = draw(counters(MAX_EPOCH, low=1))
    return attempt(
        ControlGraphMessage,
        epoch=epoch,
        coordinator=coordinator,
        anchor=anchor,
        parents=parents,
        frames=tuple(frames),
        members=tuple(robots),
        objective="error",
        criterion="mean",
        policy="neutral",
        stamp=draw(stamps),
    )


@st.composite
def detections(draw: st.DrawFn, target: str = "1") -> Message | None:
    """Our perception's output, mostly about ``target``, with values at the bounds."""
    items = []
    for _ in range(draw(st.integers(0, 4))):
        dims = draw(dims_of)
        items.append(
            Detection(
                target=draw(often(target, st.sampled_from(POOL) | ids)),
                config=draw(st.sampled_from(["cam", "kinect_rgbd", "hokuyo_urg04lx"])),
                position=draw(vectors(dims)),
                covariance=draw(covariances(dims)),
                stamp=draw(st.floats(0.0, 100.0) | stamps),
                error=draw(st.none() | dist_maps),
                cost=draw(st.none() | dist_maps),
                target_kind=draw(st.sampled_from(["robot", "robot", "landmark"])),
            )
        )
    return attempt(
        Detections,
        robot=ME,
        stamp=draw(stamps),
        yaw_rad=draw(st.floats(-4.0, 4.0) | bounded(MAX_ABS_ANGLE_RAD)),
        detections=tuple(items),
        yaw_std_rad=draw(st.just(0.0) | bounded(MAX_ANGLE_STD_RAD, low=0.0)),
    )


live_sets = st.frozensets(st.sampled_from(POOL) | ids, max_size=6)
time_steps = st.one_of(
    st.sampled_from([0.0, 0.01, 0.05, 0.3, 1.0, 3.1, -0.5, -100.0, 1e6]),
    st.floats(-10.0, 1e4),
)

# An event is (kind, payload, time step); the test turns it into the core's event at its time.
agent_events = st.tuples(
    st.sampled_from(
        ["detections"] * 4 + ["pose"] * 3 + ["graph"] * 2 + ["robots", "coords", "tick"]
    ),
    st.integers(0, 2**32),
    time_steps,
)


def clamp_time(now: float) -> float:
    return min(max(now, 0.0), 1e10)  # our own clock: within the stamp bounds


def check_published(commands: Iterable[Command], team: str = TEAM) -> list[Message]:
    """Every payload decodes, and is of the kind its key says."""
    out = []
    for command in commands:
        if isinstance(command, Publish):
            message = decode(command.payload)
            assert command.kind == message.kind
            assert command.key.startswith(f"ctrlgraph/{team}/")
            out.append(message)
        else:
            assert isinstance(command, LogLine) and command.level in {"info", "warning", "error"}
    return out


def check_agent_bounds(core: AgentCore) -> None:
    assert len(core.tracks) == len(core._observed) <= MAX_TRACKS
    assert set(core.tracks) == set(core._observed)
    assert len(core.poses) <= MAX_POSES
    assert core._follower.pending <= MAX_PENDING
    assert len(core._unknown_configs) <= 64 and len(core._logged_once) <= 16


# -- property tests -----------------------------------------------------------------------------


@settings(
    max_examples=150,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
@given(
    data=st.data(),
    plan=st.lists(agent_events, min_size=1, max_size=30),
    parent=st.sampled_from(["1", "3", "L"]),
)
def test_the_agent_survives_any_valid_input(data: st.DataObject, plan: list, parent: str) -> None:
    # Start aligned: robot 2 under local anchor ``parent`` (the anchor 1, a robot 3 under 1, or
    # the landmark L as anchor), then anything at all.
    anchor = "1" if parent != "L" else "L"
    core = AgentCore(AgentConfig(team=TEAM, robot_id=ME))
    now = 0.0
    out = core.handle(CoordinatorsChanged(frozenset({"1"}), now))
    out += core.handle(RobotsChanged(frozenset(POOL), now))
    out += core.handle(ControlGraphReceived(chain(anchor, parent), now))
    cov = ((0.01, 0.0), (0.0, 0.01))
    seen = Detection(parent, "cam", (1.0, 0.0), cov, 0.0, {"r": Constant(0.1)})
    out += core.handle(DetectionsReceived(Detections(ME, 0.0, 0.0, (seen,)), now))
    hops = 0 if parent == anchor else 1
    out += core.handle(
        PoseReceived(Pose(parent, anchor, 1, None, (0.0, 0.0), cov, hops, "aligned", 0.0), now)
    )
    assert core.state == "aligned"
    for kind, _, step in plan:
        now = clamp_time(now + step)
        if kind == "detections":
            event: object = DetectionsReceived(data.draw(valid(detections(parent))), now)
        elif kind == "pose":
            event = PoseReceived(data.draw(valid(poses(parent, anchor))), now)
        elif kind == "graph":
            event = ControlGraphReceived(data.draw(valid(graphs())), now)
        elif kind == "robots":
            event = RobotsChanged(data.draw(live_sets), now)
        elif kind == "coords":
            event = CoordinatorsChanged(data.draw(live_sets), now)
        else:
            event = Tick(now)
        commands = core.handle(event)
        out += commands
        for message in check_published(commands):
            assert getattr(message, "robot", ME) == ME
        check_agent_bounds(core)


@settings(
    max_examples=150,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
@given(
    data=st.data(),
    plan=st.lists(
        st.tuples(
            st.sampled_from(["edges"] * 5 + ["graph"] * 2 + ["robots"] * 2 + ["coords", "tick"]),
            st.integers(0, 2**32),
            time_steps,
        ),
        min_size=1,
        max_size=30,
    ),
    objective=st.sampled_from(["error", "hops", "cost:power_a"]),
    policy=st.sampled_from(["neutral", "averse:0.9", "seeking:0.5"]),
)
def test_the_coordinator_survives_any_valid_input(
    data: st.DataObject, plan: list, objective: str, policy: str
) -> None:
    config = CoordinatorConfig(
        team=TEAM,
        candidate_id=ME,
        objective=Objective.parse(objective),
        policy=RiskPolicy.parse(policy),
        debounce_s=0.01,
    )
    core = CoordinatorCore(config)
    now = 0.0
    core.handle(CoordinatorsChanged(frozenset({ME}), now))
    core.handle(RobotsChanged(frozenset(POOL), now))
    core.handle(StartupDone(now))
    announced = (0, 0)
    for kind, _, step in plan:
        now = clamp_time(now + step)
        if kind == "edges":
            event: object = EdgesReceived(data.draw(valid(edges_messages())), now)
        elif kind == "graph":
            event = ControlGraphSeen(data.draw(valid(graphs())), now)
        elif kind == "robots":
            event = RobotsChanged(data.draw(live_sets), now)
        elif kind == "coords":
            event = CoordinatorsChanged(data.draw(live_sets | st.just(frozenset({ME}))), now)
        else:
            event = Tick(now)
        for message in check_published(core.handle(event)):
            assert isinstance(message, ControlGraphMessage) and message.coordinator == ME
            assert message.version >= announced  # never backwards (term, then epoch)
            announced = message.version
        assert len(core.edges) <= len(core.live_robots) + MAX_TOKENLESS_EDGES
        assert len(core._pending_epochs) <= MAX_PENDING
        assert 0 <= core.max_epoch <= MAX_EPOCH


# -- the measured attacks, replayed -------------------------------------------------------------


def announcement(
    coordinator: str, epoch: int, members: Sequence[str] = ("1", "2"), term: int = 0
) -> ControlGraphMessage:
    anchor = members[0]
    return ControlGraphMessage(
        term=term,
        epoch=epoch,
        coordinator=coordinator,
        anchor=anchor,
        parents={m: ParentLink(anchor, "cam") for m in members[1:]},
        frames=(FrameInfo(anchor, tuple(members[1:])),),
        members=tuple(members),
        objective="error",
        criterion="mean",
        policy="neutral",
        stamp=0.0,
    )


def chain(anchor: str, parent: str, epoch: int = 1, coordinator: str = "1") -> ControlGraphMessage:
    """Robot 2 under ``parent``, itself under ``anchor`` (unless it is the anchor)."""
    parents = {ME: ParentLink(parent, "cam")}
    if parent != anchor:
        parents[parent] = ParentLink(anchor, "cam")
    robots = sorted({ME, parent, anchor} - {"L"})
    return ControlGraphMessage(
        epoch=epoch,
        coordinator=coordinator,
        anchor=anchor,
        parents=parents,
        frames=(FrameInfo(anchor, tuple(r for r in robots if r != anchor)),),
        members=tuple(robots),
        objective="error",
        criterion="mean",
        policy="neutral",
        stamp=0.0,
    )


def pair_edges(robot: str, other: str, seq: int = 1) -> Edges:
    report = EdgeReport(other, "cam", {"range": Constant(0.02)}, {"power_a": Constant(1.0)})
    return Edges(robot=robot, stamp=float(seq), seq=seq, edges=(report,))


def candidates(ids_: Sequence[str]) -> dict[str, CoordinatorCore]:
    """Candidates of a team of robots 1 and 2, the first of ``ids_`` elected (not announced yet)."""
    cores = {}
    for candidate in ids_:
        core = CoordinatorCore(
            CoordinatorConfig(team=TEAM, candidate_id=candidate, debounce_s=0.01)
        )
        core.handle(CoordinatorsChanged(frozenset(ids_), 0.0))
        core.handle(RobotsChanged(frozenset({"1", "2"}), 0.0))
        core.handle(EdgesReceived(pair_edges("1", "2"), 0.0))
        core.handle(EdgesReceived(pair_edges("2", "1"), 0.0))
        core.handle(StartupDone(0.0))
        cores[candidate] = core
    return cores


def published(commands: Iterable[Command]) -> list[ControlGraphMessage]:
    return [m for m in check_published(commands) if isinstance(m, ControlGraphMessage)]


def test_attack_a_forged_top_epoch_from_an_id_that_never_runs_changes_no_epoch() -> None:
    """One graph at epoch 2**53 - 1 from "ghost" made every candidate announce 2**53 in turn."""
    cores = candidates(["1", "2", "3"])
    forged = announcement("ghost", MAX_EPOCH)
    out = []
    for core in cores.values():
        out += core.handle(ControlGraphSeen(forged, 0.5))
    (first,) = published(out)
    assert first.epoch == 1 and first.coordinator == "1"
    for core in cores.values():
        core.handle(ControlGraphSeen(first, 0.7))
    # The elected one leaves: the next one continues after its epoch, not after the forgery.
    out = []
    for core in cores.values():
        out += core.handle(CoordinatorsChanged(frozenset({"2", "3"}), 1.0))
        out += core.handle(Tick(1.1))
    (second,) = published(out)
    assert second.epoch == 2 and second.coordinator == "2"
    assert all(core.max_epoch <= 2 for core in cores.values())


def test_attack_a_forged_top_epoch_in_the_coordinators_name_does_not_crash_it() -> None:
    (core,) = candidates(["1"]).values()
    (ours,) = published(core.handle(Tick(0.5)))
    # The top epoch of our own term: outbid in a new term.
    out = core.handle(ControlGraphSeen(announcement("1", MAX_EPOCH, ("2", "1"), ours.term), 1.0))
    (outbid,) = published(out + core.handle(Tick(1.1)))
    assert outbid.order() > ours.order() and outbid.anchor == ours.anchor
    # The top fence there is, far more than a day ahead of our clock: a forgery, ignored (taken,
    # nothing could outbid it); we keep announcing our graph (the exhausted term space itself:
    # test_coordinator_core.py, at a clock where such a term is plausible).
    top = announcement("1", MAX_EPOCH, ("2", "1"), MAX_TERM)
    out = core.handle(ControlGraphSeen(top, 1.5))
    out += core.handle(Tick(1.6)) + core.handle(Tick(2.7))
    assert [m.version for m in published(out)] == [outbid.version]
    assert not any(isinstance(c, LogLine) and c.level == "error" for c in out)
    assert core.max_term == outbid.term and core.implausible_graphs == 1


def test_attack_a_peer_at_the_coordinate_bound_does_not_crash_its_child() -> None:
    """1.7e308 m is refused by decoding; at the bound, parent + offset still leaves it."""
    core = AgentCore(AgentConfig(team=TEAM, robot_id="2"))
    core.handle(CoordinatorsChanged(frozenset({"c"}), 0.0))
    core.handle(RobotsChanged(frozenset({"1", "2"}), 0.0))
    core.handle(ControlGraphReceived(announcement("c", 1), 0.0))
    cov = ((0.01, 0.0), (0.0, 0.01))
    seen = Detection("1", "cam", (MAX_ABS_COORDINATE_M, 0.0), cov, 1.0, {"r": Constant(0.1)})
    out = core.handle(DetectionsReceived(Detections("2", 1.0, 0.0, (seen,)), 1.0))
    pose = Pose("1", "1", 1, None, (-MAX_ABS_COORDINATE_M, 0.0), cov, 0, "aligned", 1.0)
    out += core.handle(PoseReceived(pose, 1.0)) + core.handle(Tick(1.3))
    assert core.state == "waiting" and core.waiting_reason is not None
    assert "out of range" in core.waiting_reason
    assert all(p.state == "waiting" for p in check_published(out) if isinstance(p, Pose))


def test_attack_a_parent_pose_at_the_hop_bound_does_not_crash_its_child() -> None:
    core = AgentCore(AgentConfig(team=TEAM, robot_id="2"))
    core.handle(CoordinatorsChanged(frozenset({"c"}), 0.0))
    core.handle(RobotsChanged(frozenset({"1", "2"}), 0.0))
    core.handle(ControlGraphReceived(announcement("c", 1), 0.0))
    cov = ((0.01, 0.0), (0.0, 0.01))
    seen = Detection("1", "cam", (1.0, 0.0), cov, 1.0, {"r": Constant(0.1)})
    out = core.handle(DetectionsReceived(Detections("2", 1.0, 0.0, (seen,)), 1.0))
    pose = Pose("1", "1", 1, None, (0.0, 0.0), cov, MAX_HOPS, "aligned", 1.0)
    out += core.handle(PoseReceived(pose, 1.0)) + core.handle(Tick(1.3))
    assert core.state == "waiting"
    assert all(p.hops <= MAX_HOPS for p in check_published(out) if isinstance(p, Pose))


def test_attack_graphs_from_many_fake_coordinators_keep_state_bounded() -> None:
    agent = AgentCore(AgentConfig(team=TEAM, robot_id="2"))
    agent.handle(CoordinatorsChanged(frozenset({"1"}), 0.0))
    (coordinator,) = candidates(["1"]).values()
    for k in range(300):
        forged = announcement(f"fake{k}", 1 + k)
        agent.handle(ControlGraphReceived(forged, 1.0))
        coordinator.handle(ControlGraphSeen(forged, 1.0))
    assert agent._follower.pending <= MAX_PENDING and agent.graph is None
    assert len(coordinator._pending_epochs) <= MAX_PENDING
    assert (
        coordinator.current is not None and coordinator.max_epoch == coordinator.current.epoch == 1
    )


def test_attack_edges_at_the_seq_and_stamp_bounds_do_not_hold_a_robot_for_ever() -> None:
    """seq 2**53 - 1 and stamp 1e11 from a liar: the robot's real edges win within the bound."""
    (core,) = candidates(["1"]).values()
    core.handle(Tick(0.5))
    lie = Edges(robot="2", stamp=MAX_ABS_STAMP_S, seq=MAX_SEQ, edges=())
    core.handle(EdgesReceived(lie, 1.0))
    stale_s = core.config.edges_stale_s
    now, seq = 1.0, 2
    while core.edges["2"] is lie:
        now += 1.0  # the real robot's heartbeat
        seq += 1
        core.handle(EdgesReceived(pair_edges("2", "1", seq), now))
        assert now <= 1.0 + stale_s + 1.0
    assert core.edges["2"].seq == seq
