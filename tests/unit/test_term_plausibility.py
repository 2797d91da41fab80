"""An announcement whose term is more than a day ahead of the receiver's clock is ignored
(protocol/election.py, ``plausible_term``), by coordinators and by every follower.

The attack it closes (found over TLS with the access-control rules on): a stolen candidate
certificate may announce on its own ``control_graph/<id>`` key; a graph there at term 2**53 - 1
made the elected coordinator take that term, after which it could never outbid it and stopped
announcing new graphs for good (the team stopped adapting, though nobody went ``waiting``).
"""

from __future__ import annotations

from agent.core import AgentConfig, AgentCore, ControlGraphReceived, CoordinatorsChanged
from coordinator.core import (
    ControlGraphSeen,
    CoordinatorConfig,
    CoordinatorCore,
    EdgesReceived,
    RobotsChanged,
    StartupDone,
    Tick,
)
from protocol.commands import LogLine, Publish
from protocol.distributions import Constant
from protocol.election import MAX_TERM_AHEAD_MS, GraphFollower, plausible_term
from protocol.messages import (
    MAX_TERM,
    ControlGraphMessage,
    EdgeReport,
    Edges,
    FrameInfo,
    ParentLink,
    decode,
)

NOW = 1.765e9  # a POSIX clock of 2025: terms are claimed as its milliseconds


def announcement(coordinator: str, term: int, epoch: int = 1) -> ControlGraphMessage:
    return ControlGraphMessage(
        term=term,
        epoch=epoch,
        coordinator=coordinator,
        anchor="a",
        parents={"b": ParentLink("a", "cam")},
        frames=(FrameInfo("a", ("b",)),),
        members=("a", "b"),
        objective="error",
        criterion="mean",
        policy="neutral",
        stamp=0.0,
    )


def edges(robot: str, seq: int, other: str, error: float) -> EdgesReceived:
    report = EdgeReport(other, "cam", {"range": Constant(error)})
    return EdgesReceived(Edges(robot=robot, stamp=NOW, seq=seq, edges=(report,)), NOW)


def graphs(commands: list[Publish | LogLine]) -> list[ControlGraphMessage]:
    return [decode(c.payload) for c in commands if isinstance(c, Publish)]  # type: ignore[misc]


def elected(now: float) -> CoordinatorCore:
    """Candidate 1 elected (candidate 2 live too), robots a and b seeing each other."""
    core = CoordinatorCore(CoordinatorConfig(team="t", candidate_id="1", debounce_s=0.01))
    core.handle(CoordinatorsChanged(frozenset({"1", "2"}), now))
    core.handle(StartupDone(now))
    core.handle(RobotsChanged(frozenset({"a", "b"}), now))
    core.handle(edges("a", 1, "b", 0.02))
    core.handle(edges("b", 1, "a", 0.03))
    assert core.elected
    return core


def test_the_rule() -> None:
    assert plausible_term(int(NOW * 1000) + MAX_TERM_AHEAD_MS, NOW)
    assert not plausible_term(int(NOW * 1000) + MAX_TERM_AHEAD_MS + 1, NOW)
    assert plausible_term(MAX_TERM, None)  # no clock at hand: everything counts
    assert not plausible_term(MAX_TERM, float("nan"))


def test_a_live_candidates_top_term_leaves_the_elected_coordinator_working() -> None:
    core = elected(NOW)
    (first,) = graphs(core.handle(Tick(NOW + 0.1)))
    out = core.handle(ControlGraphSeen(announcement("2", MAX_TERM), NOW + 0.2))
    out += core.handle(Tick(NOW + 0.3))
    assert core.max_term == first.term and core.implausible_graphs == 1
    assert not [c for c in out if isinstance(c, LogLine) and c.level == "error"]
    # The team changes: the coordinator still recomputes and announces, in its own term.
    core.handle(edges("a", 2, "b", 0.5))
    (after,) = graphs(core.handle(Tick(NOW + 0.5)))
    assert after.term == first.term and after.epoch > first.epoch


def test_a_term_within_a_day_is_still_learned_and_outbid() -> None:
    core = elected(NOW)
    (first,) = graphs(core.handle(Tick(NOW + 0.1)))
    ahead = int(NOW * 1000) + MAX_TERM_AHEAD_MS - 60_000  # a candidate whose clock is ahead
    core.handle(ControlGraphSeen(announcement("2", ahead), NOW + 0.2))
    (outbid,) = graphs(core.handle(Tick(NOW + 0.3)))
    assert core.implausible_graphs == 0 and outbid.term == ahead + 1
    assert outbid.order() > first.order()


def test_followers_ignore_a_top_term_from_the_elected_coordinator() -> None:
    follower = GraphFollower()
    follower.candidates_changed({"1"})
    genuine = announcement("1", int(NOW * 1000))
    assert follower.offer(genuine, NOW)
    assert not follower.offer(announcement("1", MAX_TERM, epoch=9), NOW)
    later = announcement("1", int(NOW * 1000), epoch=2)
    assert follower.offer(later, NOW + 1.0) and follower.current == later
    # Kept aside for a candidate not yet elected: an implausible one is not even kept.
    assert not follower.offer(announcement("2", MAX_TERM), NOW)
    assert follower.pending == 0


def test_an_agent_keeps_following_the_genuine_graphs() -> None:
    agent = AgentCore(AgentConfig(team="t", robot_id="b"))
    agent.handle(CoordinatorsChanged(frozenset({"1"}), NOW))
    agent.handle(ControlGraphReceived(announcement("1", int(NOW * 1000)), NOW))
    agent.handle(ControlGraphReceived(announcement("1", MAX_TERM, epoch=9), NOW + 0.1))
    later = announcement("1", int(NOW * 1000), epoch=2)
    agent.handle(ControlGraphReceived(later, NOW + 0.2))
    assert agent.graph == later


def test_an_agent_says_once_that_it_ignored_one() -> None:
    agent = AgentCore(AgentConfig(team="t", robot_id="b"))
    agent.handle(CoordinatorsChanged(frozenset({"1"}), NOW))
    lines = []
    for k in range(3):
        out = agent.handle(ControlGraphReceived(announcement("1", MAX_TERM, k + 1), NOW + k))
        lines += [c.text for c in out if isinstance(c, LogLine) and c.level == "warning"]
    assert len(lines) == 1 and "more than a day ahead of our clock" in lines[0]
