"""A track's filter runs when its estimate is used (agent/core.py, ``PENDING_MAX``).

Every detection waits in its track's queue until the track is read; the filter then takes the
queue in order. What is checked here: reading late gives the same filter, to the bit, as reading
after every message (gate, rejections, restarts and resets included); a track read less often
than ``PENDING_MAX`` detections restarts from the kept ones; a tree agent steps only its local
anchor's filter; an edge's distance is the median of the latest detections.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pytest

from agent.core import (
    DISTANCE_SAMPLES,
    PENDING_MAX,
    AgentConfig,
    AgentCore,
    ControlGraphReceived,
    CoordinatorsChanged,
    DetectionsReceived,
    PoseReceived,
    RobotsChanged,
    Tick,
)
from agent.tracking import NeighbourTrack
from protocol.distributions import Constant
from protocol.messages import (
    MAX_ABS_COORDINATE_M,
    MAX_ABS_COVARIANCE_M2,
    ControlGraphMessage,
    Detection,
    Detections,
    Edges,
    FrameInfo,
    ParentLink,
    Pose,
    decode,
)

TEAM = "t"
COORDINATOR = "c"
TARGETS = ("1", "3", "4", "5")
CONFIGS = ("cam", "kinect_rgbd")


def core(**config: object) -> AgentCore:
    agent = AgentCore(AgentConfig(team=TEAM, robot_id="2", **config))  # type: ignore[arg-type]
    agent.handle(CoordinatorsChanged(frozenset({COORDINATOR}), 0.0))
    agent.handle(RobotsChanged(frozenset({"1", "2", *TARGETS}), 0.0))
    return agent


def graph(parent: str, config: str = "cam") -> ControlGraphMessage:
    robots = ("1", "2", *TARGETS[1:])
    return ControlGraphMessage(
        epoch=1,
        coordinator=COORDINATOR,
        anchor="1",
        parents={"2": ParentLink(parent, config)},
        frames=(FrameInfo("1", tuple(r for r in robots if r != "1")),),
        members=robots,
        objective="error",
        criterion="mean",
        policy="neutral",
        stamp=0.0,
    )


def message(now: float, seen: Mapping[tuple[str, str], tuple[float, float]]) -> DetectionsReceived:
    items = tuple(
        Detection(
            target=target,
            config=config,
            position=offset,
            covariance=((1e-4, 0.0), (0.0, 1e-4)),
            stamp=now,
            error={"range": Constant(0.02)},
        )
        for (target, config), offset in seen.items()
    )
    return DetectionsReceived(Detections("2", now, 0.3, items, yaw_std_rad=0.01), now)


def stream(seed: int, count: int, *, gaps: bool = True) -> list[DetectionsReceived]:
    """``count`` messages of several tracks: noise, gross failures, a jump, gaps, old stamps."""
    rng = np.random.default_rng(seed)
    truth = {(t, c): rng.uniform(-3, 3, 2) for t in TARGETS for c in CONFIGS}
    out, now = [], 0.0
    for k in range(count):
        gap = gaps and rng.random() < 0.05
        now += 12.0 if gap else 0.1  # now and then a gap beyond the reset gap
        seen = {}
        for key, point in truth.items():
            if rng.random() < 0.2:
                continue  # not seen this time
            offset = point + rng.normal(0.0, 0.01, 2)
            if rng.random() < 0.05:
                offset = offset + rng.normal(0.0, 1.0, 2)  # a gross failure
            seen[key] = (float(offset[0]), float(offset[1]))
        if k == count // 2:
            truth[("3", "cam")] = truth[("3", "cam")] + 2.0  # the target really moved
        stamp = now - 0.5 if rng.random() < 0.03 else now  # an out-of-order message
        out.append(message(stamp, seen))
        out[-1] = DetectionsReceived(out[-1].message, now)
    return out


def filter_state(track: NeighbourTrack) -> tuple[bytes, bytes, float, int, int, int]:
    kf = track._kf
    return (
        kf.x.tobytes(),
        kf.P.tobytes(),
        track.last_update,
        track.updates,
        track.rejected,
        track.rejected_run,
    )


@pytest.mark.parametrize("gaps", [False, True])
@pytest.mark.parametrize("gate", [None, 0.9999])
@pytest.mark.parametrize("seed", range(4))
def test_a_track_read_late_is_the_track_read_after_every_message(
    seed: int, gate: float | None, gaps: bool
) -> None:
    eager, lazy = core(gate_probability=gate), core(gate_probability=gate)
    events = stream(seed, 3 * PENDING_MAX, gaps=gaps)
    for k, event in enumerate(events):
        eager.handle(event)
        lazy.handle(event)
        eager_tracks = eager.tracks  # read after every message: each detection taken at once
        if k % (PENDING_MAX - 1) == 0 or k == len(events) - 1:
            lazy_tracks = lazy.tracks  # read now and then, never PENDING_MAX detections late
            assert lazy_tracks.keys() == eager_tracks.keys()
            for key, track in eager_tracks.items():
                assert filter_state(lazy_tracks[key]) == filter_state(track), key
            if not gaps:  # (a track that goes out of sight unread never took its last ones)
                assert lazy.gated == eager.gated
                assert lazy.gated_total == eager.gated_total
                assert lazy.gate_restarts == eager.gate_restarts
    if gate is not None:
        assert eager.gated_total > 0 and eager.gate_restarts > 0  # the stream exercised them


def test_a_track_read_less_often_restarts_from_the_detections_kept() -> None:
    lazy, reference = core(), core()
    events = [message(0.1 * k, {("1", "cam"): (1.0 + 0.01 * k, 0.5)}) for k in range(100)]
    for k, event in enumerate(events):
        lazy.handle(event)
        if k == 10:
            lazy.tracks  # noqa: B018 (read once, then not for more than PENDING_MAX detections)
    for event in events[-PENDING_MAX:]:  # a track that only ever saw the kept detections
        reference.handle(event)
    got, want = lazy.tracks[("1", "cam")], reference.tracks[("1", "cam")]
    assert filter_state(got) == filter_state(want)
    assert got.updates == PENDING_MAX


def test_the_restarted_filter_of_a_new_local_anchor_is_within_a_tenth_of_its_spread() -> None:
    rng = np.random.default_rng(7)
    eager, lazy = core(), core()
    for k in range(200):  # 20 s of a neighbour at 10 Hz, read on every message by `eager` only
        noisy = (1.5 + rng.normal(0, 0.01), -0.7 + rng.normal(0, 0.01))
        event = message(0.1 * k, {("3", "cam"): noisy})
        eager.handle(event)
        eager.tracks  # noqa: B018 (brings them up to date)
        lazy.handle(event)
    got, want = lazy.tracks[("3", "cam")], eager.tracks[("3", "cam")]
    spread = np.sqrt(np.diag(want.covariance))
    assert np.all(np.abs(got.offset - want.offset) < 0.1 * spread)
    assert np.allclose(got.covariance, want.covariance, rtol=0.05)


def test_a_tree_agent_steps_only_its_local_anchors_filter(monkeypatch: pytest.MonkeyPatch) -> None:
    steps: list[float] = []
    update = NeighbourTrack.update

    def counted(self: NeighbourTrack, *args: object, **kwargs: object) -> bool:
        steps.append(self.last_update)
        return update(self, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(NeighbourTrack, "update", counted)
    agent = core()
    agent.handle(ControlGraphReceived(graph("1"), 0.0))
    published: list[Pose] = []
    for k in range(50):
        now = 0.1 * k
        seen = {(t, c): (1.0 + int(t), 0.5) for t in TARGETS for c in CONFIGS}
        agent.handle(
            PoseReceived(
                Pose("1", "1", 1, None, (0.0, 0.0), ((0, 0), (0, 0)), 0, "aligned", now), now
            )
        )
        for command in agent.handle(message(now, seen)):
            body = decode(command.payload) if hasattr(command, "payload") else None
            if isinstance(body, Pose):
                published.append(body)
    assert len(steps) == 49  # one filter step a message, the local anchor's: 1 of 8 tracks
    assert published[-1].state == "aligned" and published[-1].parent == "1"
    assert len(agent._tracks) == 1  # the others have not needed a filter yet
    assert len(agent.tracks) == len(TARGETS) * len(CONFIGS)  # read: all of them, up to date


def test_an_edges_distance_is_the_median_of_the_latest_detections() -> None:
    agent = core()
    ranges = [2.0, 2.02, 1.98, 2.01, 1.99, 9.0, 2.0]  # one gross failure among them
    edges: list[Edges] = []
    for k, r in enumerate(ranges):
        for command in agent.handle(message(0.1 * k, {("3", "cam"): (r, 0.0)})):
            body = decode(command.payload) if hasattr(command, "payload") else None
            if isinstance(body, Edges):
                edges.append(body)
    reports = agent.current_edges()
    assert [e.target for e in reports] == ["3"]
    latest = ranges[-DISTANCE_SAMPLES:]
    assert reports[0].distance_m == pytest.approx(sorted(latest)[len(latest) // 2], abs=1e-4)
    assert reports[0].distance_m == pytest.approx(2.0, abs=0.02)  # the failure did not move it
    assert len(edges) == 1  # published once (a new edge), not again for the gross failure


def test_expired_and_evicted_tracks_take_their_pending_detections_with_them() -> None:
    agent = core()
    agent.handle(message(0.0, {("3", "cam"): (1.0, 0.0), ("4", "cam"): (2.0, 0.0)}))
    agent.handle(Tick(5.0))  # both out of sight long since
    assert agent.tracks == {} and agent.current_edges() == []
    agent.handle(message(5.1, {("3", "cam"): (1.5, 0.0)}))
    track = agent.tracks[("3", "cam")]
    assert track.updates == 1 and track.offset.tolist() == pytest.approx(
        [1.5 * np.cos(0.3), 1.5 * np.sin(0.3)]
    )


def near_bounds(seed: int, count: int) -> list[DetectionsReceived]:
    """Messages whose detections are near the bounds turned to north, or far inside them."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(count):
        now = 0.1 * (k + 1)
        items = []
        for target in TARGETS:
            scale = MAX_ABS_COORDINATE_M * rng.choice([1e-6, 0.7, 0.71, 0.9999999, 1.0])
            position = tuple(float(x) for x in rng.uniform(-1, 1, 2) * scale)
            variance = MAX_ABS_COVARIANCE_M2 * rng.choice([1e-8, 0.49, 0.5, 0.9999999])
            covariance = ((variance, 0.0), (0.0, float(variance * rng.uniform(0.1, 1.0))))
            items.append(Detection(target, "cam", position, covariance, now, {"r": Constant(0.1)}))
        yaw, spread = float(rng.uniform(-np.pi, np.pi)), float(rng.choice([0.0, 0.01, 0.5]))
        out.append(DetectionsReceived(Detections("2", now, yaw, tuple(items), spread), now))
    return out


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("bounds", [False, True])
def test_detections_turned_when_taken_give_the_tracks_of_turning_them_at_once(
    seed: int, bounds: bool
) -> None:
    late, at_once = core(gate_probability=0.9999), core(gate_probability=0.9999)
    at_once._turn_late = False  # every detection turned to north as it arrives, all at once
    events = near_bounds(seed, 40) if bounds else stream(seed, 3 * PENDING_MAX)
    for k, event in enumerate(events):
        assert late.handle(event) == at_once.handle(event)
        if k % 7 == 0:
            want = at_once.tracks
            got = late.tracks
            assert got.keys() == want.keys()
            for key, track in want.items():
                assert filter_state(got[key]) == filter_state(track), key
            assert late.current_edges() == at_once.current_edges()
    if bounds:
        assert late._logged_once == at_once._logged_once and "detection range" in late._logged_once
