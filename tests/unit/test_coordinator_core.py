"""The coordinator's sans-IO core driven event by event, with a hand-made clock."""

from __future__ import annotations

from coordinator.core import (
    ControlGraphSeen,
    CoordinatorConfig,
    CoordinatorCore,
    CoordinatorsChanged,
    EdgesReceived,
    RobotsChanged,
    StartupDone,
    Tick,
)
from protocol.commands import Publish
from protocol.distributions import Constant
from protocol.messages import ControlGraphMessage, EdgeReport, Edges, FrameInfo, decode


def edges(robot: str, seq: int, **targets: float) -> Edges:
    reports = tuple(
        EdgeReport(t, "cam", {"range": Constant(w)}, {"power_a": Constant(1.0)})
        for t, w in sorted(targets.items())
    )
    return Edges(robot=robot, stamp=float(seq), seq=seq, edges=reports)


def announcements(commands) -> list[ControlGraphMessage]:
    return [decode(c.payload) for c in commands if isinstance(c, Publish)]  # type: ignore[misc]


def elected_core(**options) -> CoordinatorCore:
    core = CoordinatorCore(CoordinatorConfig(team="t", candidate_id="c", **options))
    core.handle(CoordinatorsChanged(frozenset({"c"}), 0.0))
    core.handle(StartupDone(0.0))
    core.handle(Tick(0.5))  # the election's own recomputation (no robots yet)
    assert core.elected
    return core


def pair_team(core: CoordinatorCore, w12: float, w21: float, now: float, seq: int) -> list:
    """Robots a and b see each other; c... only a and b are robots here."""
    out = core.handle(RobotsChanged(frozenset({"a", "b"}), now))
    out += core.handle(EdgesReceived(edges("a", seq, b=w12), now))
    out += core.handle(EdgesReceived(edges("b", seq, a=w21), now))
    return out


def test_bursts_are_debounced_into_one_recomputation() -> None:
    core = elected_core(debounce_s=0.015)
    out = pair_team(core, 0.02, 0.03, now=1.0, seq=1)
    assert announcements(out) == []  # not before the debounce
    out = core.handle(Tick(1.06))
    (graph,) = announcements(out)
    assert core.recomputations == 1 and graph.epoch == 1
    # Edges re-sent with the same connectivity and weights: nothing to do.
    out = core.handle(EdgesReceived(edges("a", 1, b=0.02), 1.1)) + core.handle(Tick(1.2))
    assert announcements(out) == [] and core.recomputations == 1


def test_small_drift_keeps_quiet_and_large_drift_recomputes() -> None:
    core = elected_core(debounce_s=0.01, drift_threshold=0.2)
    pair_team(core, 0.02, 0.03, now=1.0, seq=1)
    core.handle(Tick(1.05))
    base = core.recomputations
    core.handle(EdgesReceived(edges("a", 2, b=0.022), 1.5))  # +10 %
    core.handle(Tick(1.55))
    assert core.recomputations == base
    core.handle(EdgesReceived(edges("a", 3, b=0.05), 1.6))  # +150 %
    core.handle(Tick(1.65))
    assert core.recomputations == base + 1


def test_hysteresis_keeps_the_anchor_within_the_margin() -> None:
    core = elected_core(debounce_s=0.01, hysteresis=0.10)
    # Two robots: anchor a means S = w(b->a)/2, anchor b means S = w(a->b)/2.
    pair_team(core, 0.030, 0.020, now=1.0, seq=1)  # b senses a at 0.020: a is the better anchor
    (first,) = announcements(core.handle(Tick(1.05)))
    assert first.anchor == "a"
    # Now b is better by 5 % only: keep a.
    core.handle(EdgesReceived(edges("a", 2, b=0.0190), 2.0))
    core.handle(EdgesReceived(edges("b", 2, a=0.0200), 2.0))
    core.handle(Tick(2.05))
    assert core.current.anchor == "a"
    # Better by 50 %: switch.
    core.handle(EdgesReceived(edges("a", 3, b=0.010), 3.0))
    core.handle(Tick(3.05))
    assert core.current.anchor == "b" and core.current.epoch == 2


def test_an_identical_result_is_not_a_new_epoch_but_is_reannounced() -> None:
    core = elected_core(debounce_s=0.01, reannounce_s=1.0)
    pair_team(core, 0.02, 0.03, now=1.0, seq=1)
    core.handle(Tick(1.05))
    core.handle(RobotsChanged(frozenset({"a", "b"}), 1.2))
    assert announcements(core.handle(Tick(1.5))) == []
    (again,) = announcements(core.handle(Tick(2.2)))
    assert again.epoch == 1
    assert core.snapshot is not None


def test_new_coordinator_continues_after_the_largest_epoch_seen() -> None:
    core = CoordinatorCore(CoordinatorConfig(team="t", candidate_id="c", debounce_s=0.01))
    seen = ControlGraphMessage(
        epoch=41,
        coordinator="b",
        anchor="a",
        parents={},
        frames=(FrameInfo("a", ("a",)),),
        members=("a",),
        objective="error",
        criterion="mean",
        policy="neutral",
        stamp=0.0,
    )
    core.handle(ControlGraphSeen(seen, 0.0))
    core.handle(CoordinatorsChanged(frozenset({"c", "d"}), 0.0))
    pair_team(core, 0.02, 0.03, now=0.1, seq=1)
    assert not core.elected  # not before the start-up query is answered
    core.handle(StartupDone(0.2))
    core.handle(Tick(0.25))  # the election's recomputation
    graph = core.current
    assert graph is not None and graph.epoch == 42 and graph.coordinator == "c"
    # A lower id appears: step down, stop announcing.
    core.handle(CoordinatorsChanged(frozenset({"b", "c", "d"}), 0.4))
    assert not core.elected and core.snapshot is None
    assert announcements(core.handle(Tick(5.0))) == []


def test_edges_to_robots_that_left_are_ignored_but_landmarks_stay() -> None:
    core = elected_core(debounce_s=0.01)
    core.handle(RobotsChanged(frozenset({"a", "b"}), 1.0))
    report = EdgeReport("L", "cam", {"range": Constant(0.01)}, target_kind="landmark")
    lost = EdgeReport("z", "cam", {"range": Constant(0.01)})
    core.handle(EdgesReceived(Edges(robot="a", stamp=1.0, seq=1, edges=(report, lost)), 1.0))
    core.handle(EdgesReceived(Edges(robot="b", stamp=1.0, seq=1, edges=(report,)), 1.0))
    (graph,) = announcements(core.handle(Tick(1.05)))
    assert graph.anchor == "L" and set(graph.members) == {"a", "b"}
    assert "z" not in str(graph.body())
