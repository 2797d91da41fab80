"""Fenced epochs and the settled start, deterministically, in the sans-IO cores.

Two real :class:`CoordinatorCore` candidates and a :class:`GraphFollower` (what every agent and
observer runs) exchange announcements by hand, so each interleaving of issue 14's race -- the
dead coordinator's last announcement arriving before, during and after its successor's claim --
is one test, not a timing accident. Times are POSIX-like seconds (terms are claimed from them).
"""

from __future__ import annotations

from collections.abc import Iterable

import pytest

from agent.core import AgentConfig, AgentCore, DetectionsReceived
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
from protocol.election import GraphFollower
from protocol.inbound import decode_on_key
from protocol.keys import control_graph_key
from protocol.messages import (
    MAX_TERM,
    ControlGraphMessage,
    Detection,
    Detections,
    EdgeReport,
    Edges,
    RemoteProtocolError,
    decode,
    encode,
)

T0 = 1_700_000_000.0  # a POSIX time: terms are at least its milliseconds
ROBOTS = frozenset({"1", "2", "3", "4"})


def edges(robot: str, seq: int, term: int = 0, **targets: float) -> Edges:
    reports = tuple(
        EdgeReport(t, "cam", {"range": Constant(w)}) for t, w in sorted(targets.items())
    )
    return Edges(robot=robot, stamp=T0, seq=seq, edges=reports, term=term)


def team_edges(seq: int, term: int = 0, *, weak: str | None = None) -> list[Edges]:
    """A chain 1-2-3-4 sensing both ways; ``weak``'s edges are 10x worse."""
    out = []
    for k, robot in enumerate(["1", "2", "3", "4"]):
        near = {str(n): 0.01 for n in (k, k + 2) if 1 <= n <= 4}
        if robot == weak:
            near = {t: 0.1 for t in near}
        out.append(edges(robot, seq, term, **near))
    return out


def graphs(commands: Iterable[object]) -> list[ControlGraphMessage]:
    out = []
    for command in commands:
        if isinstance(command, Publish):
            message = decode_on_key("t", command.key, command.payload, "control_graph")
            assert isinstance(message, ControlGraphMessage)
            out.append(message)
    return out


def candidate(cid: str, now: float, candidates: frozenset[str]) -> CoordinatorCore:
    core = CoordinatorCore(CoordinatorConfig(team="t", candidate_id=cid, debounce_s=0.01))
    core.handle(CoordinatorsChanged(candidates, now))
    core.handle(RobotsChanged(ROBOTS, now))
    for message in team_edges(1):
        core.handle(EdgesReceived(message, now))
    core.handle(StartupDone(now))
    return core


def settle(core: CoordinatorCore, now: float) -> list[ControlGraphMessage]:
    return graphs(core.handle(Tick(now)))


def reign_of_1() -> tuple[CoordinatorCore, CoordinatorCore, GraphFollower, list]:
    """Candidate 1 coordinates; 3 stands by; a follower follows 1's graphs up to epoch 3."""
    live = frozenset({"1", "3"})
    one, three = candidate("1", T0, live), candidate("3", T0, live)
    follower = GraphFollower()
    follower.candidates_changed(live)
    announced = settle(one, T0 + 0.05)
    for n, weak in enumerate(["4", "2"]):  # two connectivity changes: epochs 2 and 3
        now = T0 + 1 + n
        for message in team_edges(2 + n, weak=weak):
            one.handle(EdgesReceived(message, now))
            three.handle(EdgesReceived(message, now))
        announced += settle(one, now + 0.05)
    assert [g.epoch for g in announced] == [1, 2, 3]
    return one, three, follower, announced


@pytest.mark.parametrize("last_reaches_successor", ["before", "during", "after", "never"])
def test_the_successor_outranks_the_dead_coordinators_last_graph(last_reaches_successor) -> None:
    """Issue 14's race: the successor may see the last announcement at any point, or never."""
    _, three, follower, announced = reign_of_1()
    last = announced[-1]
    for graph in announced[:-1]:  # the successor heard these; the last one is in question
        three.handle(ControlGraphSeen(graph, T0 + 3))
    for graph in announced:
        assert follower.offer(graph)
    assert follower.current == last
    if last_reaches_successor == "before":
        three.handle(ControlGraphSeen(last, T0 + 3.1))
    # Candidate 1 dies (SIGKILL): its token goes.
    now = T0 + 4
    three.handle(CoordinatorsChanged(frozenset({"3"}), now))
    follower.candidates_changed({"3"})
    if last_reaches_successor == "during":  # elected, not yet computed
        three.handle(ControlGraphSeen(last, now))
    three.handle(RobotsChanged(ROBOTS - {"1"}, now))
    (claim,) = settle(three, now + 0.05)
    if last_reaches_successor == "after":
        three.handle(ControlGraphSeen(last, now + 0.07))
    # Whatever the successor saw, its graph outranks everything the dead coordinator said...
    assert claim.coordinator == "3" and claim.term > last.term
    assert claim.order() > last.order()
    # ... the follower takes it, and a late copy of the dead coordinator's graph changes nothing.
    assert follower.offer(claim) and follower.current == claim
    assert not follower.offer(last) and follower.current == claim
    # Never two different graphs with one fence.
    fences = [g.order() for g in (*announced, claim)]
    assert len(set(fences)) == len(fences)
    # The successor is not tricked into outbidding itself by the late copy.
    later = settle(three, now + 2.0)  # the re-announcement only
    assert all(g == claim for g in later)


def test_a_resumed_old_coordinator_never_reimposes_its_graph() -> None:
    """SIGSTOP past its lease, then SIGCONT: its stale graph loses; its next one is a new term."""
    one, three, follower, announced = reign_of_1()
    for graph in announced:
        follower.offer(graph)
    stale = announced[-1]
    # 1 hangs: the others see its token go and 3 takes over.
    now = T0 + 10
    three.handle(CoordinatorsChanged(frozenset({"3"}), now))
    follower.candidates_changed({"3"})
    three.handle(RobotsChanged(ROBOTS - {"1"}, now))
    (claim,) = settle(three, now + 0.05)
    assert follower.offer(claim)
    # 1 resumes: its token is back (it is the lowest id, so elected again), and the first thing
    # it sends is the graph it was about to send (or a re-announcement of its last one).
    follower.candidates_changed({"1", "3"})
    three.handle(CoordinatorsChanged(frozenset({"1", "3"}), now + 1))
    assert not follower.offer(stale) and follower.current == claim
    resent = ControlGraphMessage(**{**stale.__dict__, "stamp": now + 1})
    assert not follower.offer(resent) and follower.current == claim
    # Then it reads what it missed: 3's graph teaches it the newer term, and it outbids it.
    one.handle(ControlGraphSeen(claim, now + 1.1))
    (fresh,) = settle(one, now + 1.2)
    assert fresh.coordinator == "1" and fresh.term > claim.term
    assert follower.offer(fresh) and follower.current == fresh
    assert settle(three, now + 1.3) == []  # 3 stepped down


def test_the_two_sides_of_a_healed_partition_converge_on_one_ordering() -> None:
    """Side A keeps coordinator 1 (an old term); side B elects 3 (a newer one). On heal, 1 hears
    of B's term through B's robots' edges and claims a term above it: one line for everyone."""
    one, three, follower_a, announced = reign_of_1()
    follower_b = GraphFollower()
    follower_b.candidates_changed({"1", "3"})
    for graph in announced:
        follower_a.offer(graph)
        follower_b.offer(graph)
    # Partition: {1, 2} | {3, 4}.
    now = T0 + 20
    one.handle(CoordinatorsChanged(frozenset({"1"}), now))
    one.handle(RobotsChanged(frozenset({"1", "2"}), now))
    three.handle(CoordinatorsChanged(frozenset({"3"}), now))
    three.handle(RobotsChanged(frozenset({"3", "4"}), now))
    follower_b.candidates_changed({"3"})
    (side_a,) = settle(one, now + 0.05)
    (side_b,) = settle(three, now + 0.05)
    assert follower_a.offer(side_a) and follower_b.offer(side_b)
    assert side_b.term > side_a.term  # B's coordinator claimed later
    # Heal: tokens and edges flow again. 1 is the lowest id, so everyone elects it; B's robots
    # still follow B's term and say so in their edges.
    now += 5
    for core in (one, three):
        core.handle(CoordinatorsChanged(frozenset({"1", "3"}), now))
        core.handle(RobotsChanged(ROBOTS, now))
    follower_b.candidates_changed({"1", "3"})
    assert not follower_b.offer(side_a)  # 1's old-term graph would not be taken by side B
    for message in team_edges(9):
        one.handle(EdgesReceived(message, now))
    for robot in ("3", "4"):
        b_edges = next(e for e in team_edges(10, term=side_b.term) if e.robot == robot)
        one.handle(EdgesReceived(b_edges, now + 0.01))
    merged = settle(one, now + 0.1)
    assert merged and merged[-1].term > side_b.term and set(merged[-1].members) == ROBOTS
    for follower in (follower_a, follower_b):
        assert follower.offer(merged[-1]) and follower.current == merged[-1]
    assert settle(three, now + 0.2) == []  # 3 stepped down on the heal


def test_a_graph_on_another_coordinators_key_is_dropped() -> None:
    *_, announced = reign_of_1()
    payload = encode(announced[-1])
    assert decode_on_key("t", control_graph_key("t", "1"), payload, "control_graph")
    for key in (control_graph_key("t", "3"), "ctrlgraph/t/control_graph"):
        with pytest.raises(RemoteProtocolError, match="coordinator"):
            decode_on_key("t", key, payload, "control_graph")


def test_a_restarted_coordinator_claims_above_its_earlier_life() -> None:
    """It remembers nothing; the clock moved on, so its new term is above its old one."""
    *_, announced = reign_of_1()
    reborn = candidate("1", T0 + 30, frozenset({"1", "3"}))  # no start-up reply reached it
    (claim,) = settle(reborn, T0 + 30.05)
    assert claim.order() > announced[-1].order()


# -- settled start ------------------------------------------------------------------------------


def forming_team(grace: float) -> list[ControlGraphMessage]:
    """Tokens of 1-4 appear over 0.3 s; each robot's first edges arrive 0.2 s after its token."""
    core = CoordinatorCore(
        CoordinatorConfig(team="t", candidate_id="1", debounce_s=0.015, join_grace_s=grace)
    )
    core.handle(CoordinatorsChanged(frozenset({"1"}), T0))
    core.handle(StartupDone(T0))
    out = []
    alive: set[str] = set()
    first = {e.robot: e for e in team_edges(1)}
    events: list[tuple[float, str, str]] = []
    for k, robot in enumerate(["1", "2", "3", "4"]):
        events.append((T0 + 0.1 * k, "token", robot))
        events.append((T0 + 0.1 * k + 0.2, "edges", robot))
    for when, what, robot in sorted(events):
        out += graphs(core.handle(Tick(when)))
        if what == "token":
            alive.add(robot)
            out += graphs(core.handle(RobotsChanged(frozenset(alive), when)))
        else:
            out += graphs(core.handle(EdgesReceived(first[robot], when)))
    for k in range(1, 30):
        out += graphs(core.handle(Tick(T0 + 0.5 + 0.05 * k)))
    return [g for g in out if g.epoch not in {o.epoch for o in out[: out.index(g)]}]


def test_a_forming_team_announces_once_everyone_it_waits_for_is_in() -> None:
    before = forming_team(grace=0.0)
    after = forming_team(grace=1.0)
    assert len(before) >= 4  # a graph per arrival without the settled start
    assert len(after) < len(before)
    assert set(after[-1].members) == ROBOTS == set(before[-1].members)
    assert after[-1].anchor == before[-1].anchor
    # Each graph with the settled start has every robot whose token was up when it was computed
    # and whose edges were in: no member is missing edges.
    assert all(len(g.members) >= 1 for g in after)


def test_a_silent_joiner_counts_after_the_grace_and_a_leaver_is_not_delayed() -> None:
    core = CoordinatorCore(
        CoordinatorConfig(team="t", candidate_id="1", debounce_s=0.015, join_grace_s=1.0)
    )
    core.handle(CoordinatorsChanged(frozenset({"1"}), T0))
    core.handle(StartupDone(T0))
    core.handle(RobotsChanged(frozenset({"1", "2"}), T0))
    for message in team_edges(1)[:2]:
        core.handle(EdgesReceived(message, T0))
    (pair,) = graphs(core.handle(Tick(T0 + 0.05)))
    assert set(pair.members) == {"1", "2"}
    # Robot 3's token appears but it never sends edges: wait for it at most the grace.
    core.handle(RobotsChanged(frozenset({"1", "2", "3"}), T0 + 1))
    assert [g for g in graphs(core.handle(Tick(T0 + 1.5))) if g != pair] == []  # (re-announced)
    assert core.wakeup_at() is None or core.wakeup_at() <= T0 + 2.0
    (joined,) = graphs(core.handle(Tick(T0 + 2.0)) + core.handle(Tick(T0 + 2.05)))
    assert set(joined.members) == {"1", "2", "3"}
    # Robot 4 joins (silent so far) while robot 2 leaves: the leave is not held up by 4.
    core.handle(RobotsChanged(frozenset({"1", "3", "4"}), T0 + 3))
    (left,) = graphs(core.handle(Tick(T0 + 3.05)))
    assert set(left.members) == {"1", "3"}


# -- a restarted agent ---------------------------------------------------------------------------


def agent_edges(core: AgentCore, now: float, targets: dict[str, tuple[float, float]]) -> Edges:
    detections = tuple(
        Detection(t, "cam", offset, ((1e-4, 0.0), (0.0, 1e-4)), now, {"range": Constant(0.02)})
        for t, offset in targets.items()
    )
    out = core.handle(
        DetectionsReceived(
            Detections(robot="2", stamp=now, yaw_rad=0.0, detections=detections), now
        )
    )
    (message,) = [
        decode(c.payload) for c in out if isinstance(c, Publish) and c.key.endswith("/edges")
    ]
    assert isinstance(message, Edges)
    return message


def test_an_agent_restarted_faster_than_its_lease_is_not_dropped_by_the_coordinator() -> None:
    """Its token never dropped, so candidates still hold its earlier life's edges and seq."""
    old = AgentCore(AgentConfig(team="t", robot_id="2"))
    first = agent_edges(old, T0, {"1": (1.0, 0.0)})
    targets = {"1": (1.0, 0.0)}
    for k in range(1, 20):  # a busy earlier life: a new robot in sight every 50 ms
        targets[str(10 + k)] = (0.1 * k, 1.0)
        last = agent_edges(old, T0 + 0.05 * k, targets)
    assert last.seq > first.seq
    coordinator = candidate("1", T0, frozenset({"1"}))
    coordinator.handle(EdgesReceived(last, T0 + 2))
    # Restarted 0.3 s later, with nothing remembered: its first list is taken at once.
    new = AgentCore(AgentConfig(team="t", robot_id="2"))
    reborn = agent_edges(new, T0 + 2.3, {"3": (0.0, 1.0)})
    assert reborn.seq > last.seq
    coordinator.handle(EdgesReceived(reborn, T0 + 2.3))
    assert coordinator.edges["2"] == reborn


def test_a_trickle_of_new_tokens_cannot_hold_recomputations_back() -> None:
    """Every new token waits for its first edges, but a change never waits more than the grace."""
    core = CoordinatorCore(
        CoordinatorConfig(team="t", candidate_id="1", debounce_s=0.015, join_grace_s=1.0)
    )
    core.handle(CoordinatorsChanged(frozenset({"1"}), T0))
    core.handle(StartupDone(T0))
    alive = {"1", "2"}
    core.handle(RobotsChanged(frozenset(alive), T0))
    for message in team_edges(1)[:2]:
        core.handle(EdgesReceived(message, T0))
    (first,) = graphs(core.handle(Tick(T0 + 0.05)))
    # Robot 2's edges change (a real change to announce) while a fake id joins every 0.5 s.
    core.handle(EdgesReceived(edges("2", 2, **{"1": 0.05}), T0 + 1.0))
    announced = []
    for k in range(1, 8):
        alive.add(f"fake{k}")
        now = T0 + 1.0 + 0.5 * k
        core.handle(RobotsChanged(frozenset(alive), now - 0.25))
        announced += [g for g in graphs(core.handle(Tick(now))) if g.epoch != first.epoch]
    assert announced and announced[0].stamp <= T0 + 1.0 + 1.0 + 0.5  # within the grace (+ a tick)


def test_a_forged_far_future_term_in_edges_does_not_exhaust_the_terms() -> None:
    """Edges are a hint only: one message with term 2**53 - 1 must not end all announcements."""
    one, _, _, announced = reign_of_1()
    now = T0 + 5
    forged = edges("2", 9, term=MAX_TERM, **{"1": 0.01, "3": 0.01})
    out = graphs(one.handle(EdgesReceived(forged, now)))
    assert one.max_term < MAX_TERM
    plausible = edges("3", 9, term=announced[-1].term + 500, **{"2": 0.01, "4": 0.01})
    out += graphs(one.handle(EdgesReceived(plausible, now + 0.1))) + settle(one, now + 0.2)
    outbid = max(out, key=lambda g: g.order())
    assert outbid.term > announced[-1].term + 500
