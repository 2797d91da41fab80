"""The coordinator's sans-IO core driven event by event, with a hand-made clock."""

from __future__ import annotations

import pytest

from coordinator.core import (
    MAX_TOKENLESS_EDGES,
    ControlGraphSeen,
    CoordinatorConfig,
    CoordinatorCore,
    CoordinatorsChanged,
    EdgesReceived,
    RobotsChanged,
    StartupDone,
    Tick,
)
from coordinator.folding import Objective
from coordinator.risk import RiskPolicy
from protocol.commands import LogLine, Publish
from protocol.distributions import Constant, Distribution, Normal
from protocol.election import MAX_PENDING
from protocol.messages import (
    MAX_EPOCH,
    MAX_ROBOTS,
    MAX_SEQ,
    MAX_TERM,
    ControlGraphMessage,
    EdgeReport,
    Edges,
    FrameInfo,
    decode,
)


def edges(robot: str, seq: int, **targets: float) -> Edges:
    reports = tuple(
        EdgeReport(t, "cam", {"range": Constant(w)}, {"power_a": Constant(1.0)})
        for t, w in sorted(targets.items())
    )
    return Edges(robot=robot, stamp=float(seq), seq=seq, edges=reports)


def edges_with(
    robot: str, seq: int, target: str, error: Distribution, latency_ms: float = 10.0
) -> Edges:
    """One edge ``robot -> target`` with one error component and a latency cost factor."""
    report = EdgeReport(
        target,
        "cam",
        {"range": error},
        {"power_a": Constant(1.0), "latency_ms": Constant(latency_ms)},
    )
    return Edges(robot=robot, stamp=float(seq), seq=seq, edges=(report,))


def announcements(commands) -> list[ControlGraphMessage]:
    return [decode(c.payload) for c in commands if isinstance(c, Publish)]  # type: ignore[misc]


def anchor_of(core: CoordinatorCore) -> str | None:
    return core.current.anchor if core.current is not None else None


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


def graph_from(
    coordinator: str, epoch: int, *, anchor: str = "a", term: int = 0
) -> ControlGraphMessage:
    return ControlGraphMessage(
        term=term,
        epoch=epoch,
        coordinator=coordinator,
        anchor=anchor,
        parents={},
        frames=(FrameInfo(anchor, (anchor,)),),
        members=(anchor,),
        objective="error",
        criterion="mean",
        policy="neutral",
        stamp=0.0,
    )


def test_new_coordinator_continues_after_the_largest_epoch_seen() -> None:
    core = CoordinatorCore(CoordinatorConfig(team="t", candidate_id="c", debounce_s=0.01))
    core.handle(CoordinatorsChanged(frozenset({"b", "c", "d"}), 0.0))
    core.handle(ControlGraphSeen(graph_from("b", 41), 0.0))  # b, live, coordinates
    core.handle(CoordinatorsChanged(frozenset({"c", "d"}), 0.05))  # b left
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


def test_an_epoch_counts_only_once_its_candidates_token_is_seen_in_either_order() -> None:
    core = CoordinatorCore(CoordinatorConfig(team="t", candidate_id="c", debounce_s=0.01))
    # Announcement first, token later (the start-up reply can beat the liveliness history).
    core.handle(ControlGraphSeen(graph_from("b", 41), 0.0))
    assert core.max_epoch == 0
    core.handle(ControlGraphSeen(graph_from("b", 40), 0.0))  # older: the latest per sender stays
    core.handle(CoordinatorsChanged(frozenset({"b", "c"}), 0.1))
    assert core.max_epoch == 41
    # Token first, announcement later.
    core.handle(CoordinatorsChanged(frozenset({"b", "c", "e"}), 0.2))
    core.handle(ControlGraphSeen(graph_from("e", 50), 0.3))
    assert core.max_epoch == 50
    # Never live: never counted, however high.
    core.handle(ControlGraphSeen(graph_from("ghost", MAX_EPOCH), 0.4))
    assert core.max_epoch == 50
    core.handle(CoordinatorsChanged(frozenset({"c"}), 0.5))  # b and e left: what counted stays
    core.handle(StartupDone(0.5))
    core.handle(RobotsChanged(frozenset({"a"}), 0.5))
    core.handle(EdgesReceived(edges("a", 1), 0.5))
    core.handle(Tick(0.6))
    assert core.current is not None and core.current.epoch == 51


def test_pending_epochs_are_bounded_and_the_newest_senders_are_kept() -> None:
    core = CoordinatorCore(CoordinatorConfig(team="t", candidate_id="c"))
    core.handle(ControlGraphSeen(graph_from("real", 7), 0.0))
    for k in range(MAX_PENDING):
        core.handle(ControlGraphSeen(graph_from(f"fake{k}", MAX_EPOCH), 0.0))
    assert len(core._pending_epochs) == MAX_PENDING and "real" not in core._pending_epochs
    # Evicted: the real candidate's epoch is learned at its next announcement instead.
    core.handle(CoordinatorsChanged(frozenset({"real", "c"}), 0.1))
    assert core.max_epoch == 0
    core.handle(ControlGraphSeen(graph_from("real", 8), 1.0))
    assert core.max_epoch == 8


def test_a_healed_split_is_outbid_when_the_other_coordinators_token_arrives() -> None:
    core = elected_core(debounce_s=0.01)
    pair_team(core, 0.02, 0.03, now=1.0, seq=1)
    (first,) = announcements(core.handle(Tick(1.05)))
    # The other part's coordinator d claimed a later term; its announcement arrives first.
    later = graph_from("d", 9, term=first.term + 500)
    assert announcements(core.handle(ControlGraphSeen(later, 2.0))) == []
    assert core.max_epoch == first.epoch
    core.handle(CoordinatorsChanged(frozenset({"c", "d"}), 2.1))
    (outbid,) = announcements(core.handle(Tick(2.2)))
    assert outbid.coordinator == "c" and core.elected
    assert outbid.order() > later.order() and outbid.term > later.term and outbid.epoch == 10
    # An earlier term from the other part needs no outbidding: followers rank ours above it.
    core.handle(CoordinatorsChanged(frozenset({"c", "d", "e"}), 3.0))
    assert announcements(core.handle(ControlGraphSeen(graph_from("e", 99, term=1), 3.0))) == []
    assert [g.epoch for g in announcements(core.handle(Tick(3.05)))] == []


def test_a_graph_in_our_name_that_we_did_not_send_is_outbid_at_once() -> None:
    core = elected_core(debounce_s=0.01, reannounce_s=1.0)
    pair_team(core, 0.02, 0.03, now=1.0, seq=1)
    (ours,) = announcements(core.handle(Tick(1.05)))
    # Our own announcement coming back changes nothing.
    core.handle(ControlGraphSeen(ours, 1.1))
    assert announcements(core.handle(Tick(1.2))) == []
    # Same fence, other content, in our name: followers cannot tell; outbid it.
    forged = graph_from("c", ours.epoch, anchor="b", term=ours.term)
    core.handle(ControlGraphSeen(forged, 1.3))
    (outbid,) = announcements(core.handle(Tick(1.35)))
    assert outbid.version == (ours.term, ours.epoch + 1) and outbid.anchor == ours.anchor
    # A higher epoch in our name: outbid above it.
    core.handle(ControlGraphSeen(graph_from("c", 1000, anchor="b", term=ours.term), 1.4))
    (again,) = announcements(core.handle(Tick(1.45)))
    assert again.version == (ours.term, 1001) and again.anchor == ours.anchor
    # A higher term in our name: a new term above it.
    core.handle(ControlGraphSeen(graph_from("c", 5, anchor="b", term=ours.term + 7), 1.46))
    (third,) = announcements(core.handle(Tick(1.48)))
    assert third.term > ours.term + 7 and third.epoch == 1002 and third.anchor == ours.anchor
    outbid = third
    # An older one in our name (a late copy of an earlier announcement) is not outbid.
    core.handle(ControlGraphSeen(outbid, 1.5))
    assert announcements(core.handle(Tick(1.55))) == []


def test_exhausted_epochs_start_a_new_term() -> None:
    core = elected_core(debounce_s=0.01, reannounce_s=1.0)
    pair_team(core, 0.02, 0.03, now=1.0, seq=1)
    (ours,) = announcements(core.handle(Tick(1.05)))
    out = core.handle(ControlGraphSeen(graph_from("c", MAX_EPOCH, anchor="b", term=ours.term), 2.0))
    (outbid,) = announcements(out + core.handle(Tick(2.05)))
    assert outbid.term > ours.term and outbid.epoch == 1 and outbid.order() > ours.order()
    assert outbid.anchor == ours.anchor


def test_exhausted_terms_log_an_error_once_and_keep_the_current_graph() -> None:
    # Input can no longer exhaust the terms: a term more than a day ahead of the clock is ignored
    # (test_term_plausibility.py), and message stamps keep clocks below 1e11 s, so terms below
    # 1e14. The branch stays as a defence, reached here by setting the largest term seen.
    core = elected_core(debounce_s=0.01, reannounce_s=1.0)
    pair_team(core, 0.02, 0.03, now=1.0, seq=1)
    (ours,) = announcements(core.handle(Tick(1.05)))
    core.max_term = MAX_TERM
    # Graphs in our name at our fence that we did not send: outbid them -- in a new term.
    out = core.handle(ControlGraphSeen(graph_from("c", 3, anchor="b", term=ours.term), 2.0))
    out += core.handle(Tick(2.05))
    out += core.handle(ControlGraphSeen(graph_from("c", 4, anchor="a", term=ours.term), 2.1))
    out += core.handle(Tick(2.15))
    errors = [c.text for c in out if isinstance(c, LogLine) and c.level == "error"]
    assert len(errors) == 1 and "term space exhausted" in errors[0]
    assert core.current == ours and core.max_term == MAX_TERM
    (kept,) = announcements(core.handle(Tick(3.1)))  # still re-announced
    assert kept == ours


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


def latency_pair(core: CoordinatorCore) -> ControlGraphMessage:
    """Robots a and b see each other; a's edge to b is faster (10 ms against 20 ms)."""
    core.handle(RobotsChanged(frozenset({"a", "b"}), 1.0))
    core.handle(EdgesReceived(edges_with("a", 1, "b", Constant(0.02), latency_ms=10.0), 1.0))
    core.handle(EdgesReceived(edges_with("b", 1, "a", Constant(0.02), latency_ms=20.0), 1.0))
    (first,) = announcements(core.handle(Tick(1.05)))
    assert first.anchor == "b"  # anchor b: a reaches it in 10 ms; anchor a: 20 ms
    return first


def test_a_drifting_cost_factor_recomputes_under_a_cost_objective() -> None:
    # Drift is measured on what the objective folds (latency here), not on the mean error.
    latency = Objective("cost", "latency_ms")
    core = elected_core(debounce_s=0.01, drift_threshold=0.2, objective=latency)
    first = latency_pair(core)
    base = core.recomputations
    # Below the threshold (+10 %): nothing to do.
    core.handle(EdgesReceived(edges_with("a", 2, "b", Constant(0.02), latency_ms=11.0), 1.5))
    assert announcements(core.handle(Tick(1.6))) == [] and core.recomputations == base
    # +200 %: recompute, and b is no longer the better anchor (30 ms against 20 ms).
    out = core.handle(EdgesReceived(edges_with("a", 3, "b", Constant(0.02), latency_ms=30.0), 2.0))
    out += core.handle(Tick(2.05))
    (second,) = announcements(out)
    assert core.recomputations == base + 1
    assert second.anchor == "a" and second.epoch == first.epoch + 1


def test_the_error_drifting_alone_does_not_recompute_under_a_cost_objective() -> None:
    core = elected_core(
        debounce_s=0.01, drift_threshold=0.2, objective=Objective("cost", "latency_ms")
    )
    latency_pair(core)
    base = core.recomputations
    core.handle(EdgesReceived(edges_with("a", 2, "b", Constant(0.08), latency_ms=10.0), 1.5))
    assert announcements(core.handle(Tick(1.6))) == [] and core.recomputations == base


def test_a_spread_drift_recomputes_under_a_risk_averse_policy() -> None:
    # The means stay put; only the standard deviation, hence the 0.95-quantile, changes.
    core = elected_core(debounce_s=0.01, drift_threshold=0.2, policy=RiskPolicy.parse("averse"))
    core.handle(RobotsChanged(frozenset({"a", "b"}), 1.0))
    core.handle(EdgesReceived(edges_with("a", 1, "b", Normal(0.02, 0.001)), 1.0))
    core.handle(EdgesReceived(edges_with("b", 1, "a", Normal(0.03, 0.001)), 1.0))
    (first,) = announcements(core.handle(Tick(1.05)))
    assert first.anchor == "b"  # quantiles: 0.0216 into b, 0.0316 into a
    base = core.recomputations
    out = core.handle(EdgesReceived(edges_with("a", 2, "b", Normal(0.02, 0.02)), 2.0))
    out += core.handle(Tick(2.05))
    (second,) = announcements(out)
    assert core.recomputations == base + 1
    assert second.anchor == "a"  # the quantile into b is now 0.0529


def test_drift_marks_respect_the_debounce_and_its_cap_from_the_first_change() -> None:
    debounce = 0.01
    core = elected_core(debounce_s=debounce, drift_threshold=0.2)
    pair_team(core, 0.02, 0.03, now=1.0, seq=1)
    core.handle(Tick(1.05))
    base = core.recomputations
    # A drift long after the last change: debounced like any change, not recomputed at once.
    assert announcements(core.handle(EdgesReceived(edges("a", 2, b=0.05), 2.0))) == []
    assert core.recomputations == base
    assert core.wakeup_at() == pytest.approx(2.0 + debounce)
    # Drift keeps arriving every 0.8 debounce: the trailing debounce waits, but at most 4x
    # the debounce after the first drift.
    for k in range(1, 5):
        now = 2.0 + 0.8 * debounce * k
        core.handle(EdgesReceived(edges("a", 2 + k, b=0.05 + 0.01 * k), now))
        assert core.recomputations == base
    assert core.wakeup_at() == pytest.approx(2.0 + 4 * debounce)
    assert core.handle(Tick(2.0 + 3.9 * debounce)) == [] and core.recomputations == base
    core.handle(Tick(2.0 + 4 * debounce + 1e-9))
    assert core.recomputations == base + 1
    assert core.wakeup_at() is None


# -- edges ordering -----------------------------------------------------------------------------


def test_a_restarted_robot_is_taken_at_once_after_its_token_drops() -> None:
    core = elected_core(debounce_s=0.01)
    pair_team(core, 0.02, 0.03, now=1.0, seq=40)
    core.handle(Tick(1.05))
    core.handle(RobotsChanged(frozenset({"b"}), 2.0))  # a's process ends
    assert "a" not in core.edges
    core.handle(RobotsChanged(frozenset({"a", "b"}), 2.5))  # and starts again: seq from 1
    restarted = edges("a", 1, b=0.05)
    core.handle(EdgesReceived(restarted, 2.6))
    assert core.edges["a"] is restarted


def test_a_lie_about_seq_holds_a_robots_edges_for_a_bounded_time_only() -> None:
    core = elected_core(debounce_s=0.01, edges_stale_s=3.0)
    pair_team(core, 0.02, 0.03, now=1.0, seq=4)
    core.handle(Tick(1.05))
    lie = Edges(robot="b", stamp=1e11, seq=MAX_SEQ, edges=())  # "b sees no one"
    core.handle(EdgesReceived(lie, 1.5))
    assert core.edges["b"] is lie
    # The real robot goes on with 5, 6, ... (and heartbeats): held off at first ...
    for now, seq in [(2.0, 5), (2.5, 5), (3.0, 6), (3.5, 6), (4.0, 7), (4.49, 7)]:
        core.handle(EdgesReceived(edges("b", seq, a=0.03), now))
        assert core.edges["b"] is lie, now
    # ... and wins once the lie has not been refreshed for edges_stale_s of our own time.
    real = edges("b", 8, a=0.03)
    core.handle(EdgesReceived(real, 1.5 + 3.0))
    assert core.edges["b"] is real
    assert {(e.source, e.target) for e in core.team_graph().edges} == {("a", "b"), ("b", "a")}
    # From then on, ordering by seq again: an older message does not replace it.
    core.handle(EdgesReceived(edges("b", 7, a=0.09), 4.7))
    assert core.edges["b"] is real


def test_heartbeats_with_the_same_seq_refresh_the_held_edges() -> None:
    core = elected_core(debounce_s=0.01, edges_stale_s=3.0)
    core.handle(RobotsChanged(frozenset({"a", "b"}), 1.0))
    core.handle(EdgesReceived(edges("a", 9, b=0.02), 1.0))
    for now in (2.0, 3.0, 4.0, 5.0):
        core.handle(EdgesReceived(edges("a", 9, b=0.02), now))  # heartbeat
        core.handle(EdgesReceived(edges("a", 8, b=0.07), now + 0.5))  # a late or lying copy
        assert core.edges["a"].seq == 9


def test_time_going_backwards_does_not_stretch_a_held_message() -> None:
    core = elected_core(debounce_s=0.01, edges_stale_s=3.0)
    core.handle(RobotsChanged(frozenset({"a"}), 10.0))
    core.handle(EdgesReceived(Edges(robot="a", stamp=1e11, seq=MAX_SEQ), 10.0))
    real = edges("a", 2)
    core.handle(EdgesReceived(real, 5.0))  # our clock stepped back: the held one is not fresh
    assert core.edges["a"] is real


def test_edges_of_robots_without_a_token_are_bounded_newest_first() -> None:
    core = elected_core(debounce_s=0.01)
    core.handle(RobotsChanged(frozenset({"a"}), 0.0))
    for k in range(300):
        core.handle(EdgesReceived(edges(f"fake{k}", 1, a=0.02), 1.0 + k * 0.001))
    assert len(core.edges) == MAX_TOKENLESS_EDGES
    assert set(core.edges) == {f"fake{k}" for k in range(300 - MAX_TOKENLESS_EDGES, 300)}
    # Edges that arrive just before their robot's token are kept and used.
    core.handle(EdgesReceived(edges("b", 1, a=0.02), 2.0))
    core.handle(EdgesReceived(edges("a", 1, b=0.02), 2.0))
    core.handle(RobotsChanged(frozenset({"a", "b"}), 2.1))
    core.handle(Tick(2.2))
    assert core.current is not None and set(core.current.members) == {"a", "b"}
    assert "b" in core.edges and len(core.edges) <= MAX_TOKENLESS_EDGES + 2


def test_an_edge_that_cannot_be_folded_is_left_out_not_the_whole_team() -> None:
    core = elected_core(debounce_s=0.01)
    pair_team(core, 0.02, 0.03, now=1.0, seq=1)
    (first,) = announcements(core.handle(Tick(1.05)))
    # c joins; its edge to a has a negative error (a broken model, or a forgery on c's key).
    core.handle(RobotsChanged(frozenset({"a", "b", "c"}), 2.0))
    broken = EdgeReport("a", "cam", {"range": Constant(-1.0)})
    out = core.handle(EdgesReceived(Edges(robot="c", stamp=2.0, seq=1, edges=(broken,)), 2.0))
    out += core.handle(Tick(2.05))
    (second,) = announcements(out)
    assert set(second.members) == {"a", "b", "c"} and "c" not in second.parents  # c: own frame
    warnings = [c.text for c in out if isinstance(c, LogLine) and c.level == "warning"]
    assert warnings == [
        "1 edge(s) cannot be folded under error and neutral (negative, infinite, or without the "
        "cost factor) and are left out, e.g. c->a (cam)"
    ]
    assert not any(isinstance(c, LogLine) and c.level == "error" for c in out)
    assert second.epoch == first.epoch + 1


def test_beyond_the_largest_team_robots_sending_edges_come_first() -> None:
    # not elected; tokens count at once (the ranking, not the settled start, is tested here)
    core = CoordinatorCore(CoordinatorConfig(team="t", candidate_id="c", join_grace_s=0.0))
    core.handle(RobotsChanged(frozenset({"a", "b"}), 0.0))
    core.handle(EdgesReceived(edges("a", 1, b=0.02), 0.0))
    core.handle(EdgesReceived(edges("b", 1, a=0.02), 0.0))
    fakes = frozenset(str(k) for k in range(MAX_ROBOTS + 10))  # tokens without agents
    out = core.handle(RobotsChanged(fakes | {"a", "b"}, 1.0))
    assert len(core._members) == MAX_ROBOTS and {"a", "b"} <= core._members
    assert "0" in core._members and str(MAX_ROBOTS + 9) not in core._members  # lowest ids next
    (line,) = [c.text for c in out if isinstance(c, LogLine)]
    assert line.startswith(f"{MAX_ROBOTS + 12} live robots, more than a control graph can hold")
    assert [
        c for c in core.handle(RobotsChanged(fakes | {"a"}, 2.0)) if isinstance(c, LogLine)
    ] == []


# -- robots counted from their edges ------------------------------------------------------------


def test_a_robot_whose_token_zenoh_never_reports_counts_once_its_edges_keep_coming() -> None:
    """Zenoh 1.10 at times never reports a re-declared token; the robot's edges still arrive."""
    core = elected_core(debounce_s=0.01, edges_stale_s=3.0, tokenless_live_s=3.0)
    core.handle(RobotsChanged(frozenset({"a", "b"}), 1.0))
    core.handle(EdgesReceived(edges("a", 1, b=0.02), 1.0))
    core.handle(EdgesReceived(edges("b", 1, a=0.02), 1.0))
    core.handle(Tick(1.1))
    assert core.current is not None and set(core.current.members) == {"a", "b"}
    core.handle(RobotsChanged(frozenset({"a"}), 2.0))  # b's token "goes" (it is still running)
    core.handle(Tick(2.1))
    assert set(core.current.members) == {"a"}
    lines: list[str] = []
    for k, now in enumerate((2.5, 3.5, 4.5, 5.4)):  # heartbeats, not yet tokenless_live_s
        out = core.handle(EdgesReceived(edges("b", 2 + k, a=0.02), now))
        lines += [c.text for c in out if isinstance(c, LogLine)]
        core.handle(Tick(now + 0.05))
        assert set(core.current.members) == {"a"}, now
    out = core.handle(EdgesReceived(edges("b", 6, a=0.02), 5.5))  # 3 s of edges in a row
    lines += [c.text for c in out if isinstance(c, LogLine)]
    core.handle(Tick(5.6))
    assert set(core.current.members) == {"a", "b"}
    assert any("robot b" in line and "liveliness token" in line for line in lines), lines
    # Its token reported at last: nothing changes.
    epoch = core.current.epoch
    core.handle(RobotsChanged(frozenset({"a", "b"}), 6.0))
    core.handle(Tick(6.1))
    assert set(core.current.members) == {"a", "b"} and core.current.epoch == epoch


def test_a_robot_counted_from_its_edges_goes_when_they_stop() -> None:
    core = elected_core(debounce_s=0.01, edges_stale_s=3.0, tokenless_live_s=2.0)
    core.handle(RobotsChanged(frozenset({"a"}), 0.0))
    core.handle(EdgesReceived(edges("a", 1, b=0.02), 0.0))
    for k in range(4):
        core.handle(EdgesReceived(edges("b", 1 + k, a=0.02), 1.0 + k))
    core.handle(Tick(4.1))
    assert core.current is not None and set(core.current.members) == {"a", "b"}
    core.handle(Tick(6.9))  # the last edges at 4.0: still within edges_stale_s
    assert set(core.current.members) == {"a", "b"}
    out = core.handle(Tick(7.0))
    core.handle(Tick(7.1))
    assert set(core.current.members) == {"a"} and "b" not in core.edges
    assert any("b (counted from its edges)" in c.text for c in out if isinstance(c, LogLine))


def test_edges_with_gaps_or_too_few_of_them_do_not_count_a_robot() -> None:
    core = elected_core(debounce_s=0.01, edges_stale_s=3.0, tokenless_live_s=3.0)
    core.handle(RobotsChanged(frozenset({"a"}), 0.0))
    core.handle(EdgesReceived(edges("a", 1, b=0.02, c=0.02), 0.0))
    # b: a message every 3.5 s (gaps longer than edges_stale_s) -- never a run of three.
    # c: two messages 3 s apart -- long enough, but too few.
    for k in range(5):
        core.handle(EdgesReceived(edges("b", 1 + k, a=0.02), 1.0 + 3.5 * k))
    core.handle(EdgesReceived(edges("c", 1, a=0.02), 1.0))
    core.handle(EdgesReceived(edges("c", 2, a=0.02), 4.0))
    core.handle(Tick(16.0))
    assert core.current is not None and set(core.current.members) == {"a"}


def test_zero_tokenless_live_s_never_counts_a_robot_without_a_token() -> None:
    core = elected_core(debounce_s=0.01, tokenless_live_s=0.0)
    core.handle(RobotsChanged(frozenset({"a"}), 0.0))
    core.handle(EdgesReceived(edges("a", 1, b=0.02), 0.0))
    for k in range(20):
        core.handle(EdgesReceived(edges("b", 1 + k, a=0.02), 1.0 + 0.5 * k))
    core.handle(Tick(12.0))
    assert core.current is not None and set(core.current.members) == {"a"}


def test_a_flood_of_tokenless_ids_evicts_a_robot_counted_from_its_edges() -> None:
    """At most MAX_TOKENLESS_EDGES robots without a token are kept, counted ones included."""
    core = elected_core(debounce_s=0.01, tokenless_live_s=1.0)
    core.handle(RobotsChanged(frozenset({"a"}), 0.0))
    core.handle(EdgesReceived(edges("a", 1, b=0.02), 0.0))
    for k in range(3):
        core.handle(EdgesReceived(edges("b", 1 + k, a=0.02), 1.0 + 0.5 * k))
    core.handle(Tick(2.1))
    assert core.current is not None and set(core.current.members) == {"a", "b"}
    for k in range(MAX_TOKENLESS_EDGES):
        core.handle(EdgesReceived(edges(f"fake{k}", 1, a=0.02), 2.2 + k * 0.001))
    core.handle(Tick(2.5))
    assert set(core.current.members) == {"a"}
    assert len(core.edges) <= MAX_TOKENLESS_EDGES + 1
