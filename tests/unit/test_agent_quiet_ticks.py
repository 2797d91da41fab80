"""Events that add nothing are not re-evaluated (agent/core.py).

A tick right after a detections message (``TICK_QUIET_S``): the detections message did all a tick
does, so the tick changes nothing and publishes nothing unless the pose's heartbeat is due; once
the perception stops the ticks take over. A local anchor's pose on the same footing as the last
(``_footing``: only its values differ) while we are aligned through it: what it could change is
seen at our next detection, and what is published is what evaluating every pose would publish.
"""

from __future__ import annotations

import numpy as np
import pytest

import agent.core as agent_core
from agent.core import TICK_QUIET_S, AgentCore, AlignmentState, Tick
from protocol.commands import Publish
from protocol.messages import MAX_ABS_COORDINATE_M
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


def run_child(core: AgentCore, seed: int) -> list[bytes]:
    """Detections and the parent's poses at 10 Hz each, out of phase; what the core published."""
    rng = np.random.default_rng(seed)
    out: list[bytes] = []
    t = 1.0
    for k in range(60):
        t += 0.1
        seen_at = (1.0 + rng.normal(0, 0.01), 0.5 + rng.normal(0, 0.01))
        out += [c.payload for c in core.handle(seen(t, {"1": seen_at})) if isinstance(c, Publish)]
        state = "stale" if 20 <= k < 25 else "aligned"  # the parent degraded for a while
        position = (3.0 + rng.normal(0, 0.05), 4.0 + rng.normal(0, 0.05))
        event = parent_pose(t + 0.04, position=position, state=state)  # type: ignore[arg-type]
        out += [c.payload for c in core.handle(event) if isinstance(c, Publish)]
        out += [c.payload for c in core.handle(Tick(t + 0.07)) if isinstance(c, Publish)]
    return out


@pytest.mark.parametrize("seed", range(3))
def test_parent_poses_on_the_same_footing_publish_what_every_pose_evaluated_would(
    seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    skipping, _ = aligned_child(now=1.0)
    got = run_child(skipping, seed)
    # The reference re-evaluates on every pose of its local anchor.
    monkeypatch.setattr(agent_core.AgentCore, "_track_fresh", lambda self, now: False)
    every, _ = aligned_child(now=1.0)
    assert run_child(every, seed) == got
    assert len(got) > 60  # the run published poses all along


def test_a_parent_pose_out_of_range_is_noticed_at_the_next_detection() -> None:
    core, _ = aligned_child(now=1.0)
    core.handle(parent_pose(1.05))
    far = (MAX_ABS_COORDINATE_M, 4.0)  # our estimate from it: beyond the coordinate bound
    core.handle(parent_pose(1.08, position=far))
    (pose,) = poses(core.handle(seen(1.1, {"1": (-1.0, 0.5)})))
    assert pose.state == "stale" and core.waiting_reason is not None
    assert "out of range" in core.waiting_reason
