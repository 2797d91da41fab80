"""A tick right after a detections message adds nothing (agent/core.py, ``TICK_QUIET_S``).

A detections message does everything a tick does; a tick then changes nothing and publishes
nothing unless the pose's heartbeat is due, and once the perception stops the ticks take over.
"""

from __future__ import annotations

from agent.core import TICK_QUIET_S, AlignmentState, Tick
from tests.unit.test_agent_core import aligned_child, following, graph, parent_pose, poses, seen


def test_a_tick_right_after_detections_changes_nothing_and_publishes_nothing() -> None:
    core, _ = aligned_child(now=1.0)
    t = 1.0
    for _ in range(20):  # 2 s of detections at 10 Hz, each followed by a tick 60 ms later
        t += 0.1
        assert len(poses(core.handle(seen(t, {"1": (1.0, 0.5)})))) == 1
        core.handle(parent_pose(t))
        snapshot = (core.state, core.frame, core.epoch, core.parent, core.position.tolist())
        assert poses(core.handle(Tick(t + 0.06))) == []
        assert (core.state, core.frame, core.epoch, core.parent, core.position.tolist()) == snapshot


def test_once_the_perception_stops_the_ticks_notice_it() -> None:
    core, _ = aligned_child(now=1.0)
    core.handle(seen(1.1, {"1": (1.0, 0.5)}))
    timeout = core.sight_timeout_s()
    t = 1.1
    while t < 1.1 + timeout + 2 * TICK_QUIET_S:  # ticks only, every 0.1 s; the parent's pose on
        t += 0.1
        core.handle(parent_pose(t))
        core.handle(Tick(t))
        if core.state is AlignmentState.STALE:
            break
    assert core.state is AlignmentState.STALE
    assert t - 1.1 <= timeout + TICK_QUIET_S + 0.1 + 1e-9  # noticed within a tick of the timeout
    assert core.waiting_reason in ("local anchor 1 lost from sight", "local anchor 1 not detected")


def test_a_waiting_agent_with_busy_perception_still_sends_its_heartbeat() -> None:
    core = following("2", graph(1, {"2": "1"}))  # never gets its parent's pose: waiting
    heartbeat = core.config.pose_heartbeat_s
    sent = []
    t = 1.0
    while t < 1.0 + 10 * heartbeat:
        t += 0.1
        core.handle(seen(t, {"1": (1.0, 0.5)}))
        sent += poses(core.handle(Tick(t + 0.01)))
    assert sent and all(p.state == "waiting" for p in sent)
    assert 8 <= len(sent) <= 11  # one every heartbeat (0.3 s at these 0.1 s steps)
