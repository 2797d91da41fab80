"""An agent's waiting reason is logged when it changes, not at every tick.

Seen in a lossy-link run: ``waiting: local anchor 4 is not aligned in frame 3 (aligned, frame 2,
0.1 s old)`` logged every 50 ms, because the age in the reason changed at every pose.
"""

from __future__ import annotations

from agent.core import Tick
from tests.unit.test_agent_core import following, graph, logs, parent_pose, seen


def test_a_waiting_reason_with_an_age_in_it_is_logged_once() -> None:
    core = following("2", graph(1, {"2": "1"}))
    out = core.handle(seen(0.0, {"1": (1.0, 0.0)}))
    for k in range(1, 20):  # the parent keeps publishing in another frame, 100 ms apart
        now = 0.1 * k
        out += core.handle(parent_pose(now, frame="9"))  # the reason says "0.0 s old"
        out += core.handle(seen(now, {"1": (1.0, 0.0)}))
        out += core.handle(Tick(now + 0.07))  # ... and then "0.1 s old"
    lines = [line for line in logs(out) if "is not aligned in frame 1" in line]
    assert len(lines) == 1, lines
    assert core.waiting_reason is not None and "s old" in core.waiting_reason
    # A different reason is logged again.
    out = core.handle(parent_pose(2.05, frame="1", state="waiting"))
    assert any("not aligned in frame 1 (waiting" in line for line in logs(out)), logs(out)
