"""The observer reopens its session on the symptoms of lost Zenoh declarations, and only then.

Over the in-memory transport (which counts ``reopen`` calls) and a manual clock: the two
symptoms (the elected coordinator unheard; a member of its graph without a token here), the
interval between reopenings, and a healthy team that never triggers one.
"""

from __future__ import annotations

import logging

import pytest

from ctrlgraph.runtime.clock import ManualClock
from ctrlgraph.runtime.memory import MemoryNetwork, MemoryTransport
from ctrlgraph.runtime.observer import (
    GRAPH_SILENCE_S,
    MISSING_MEMBER_S,
    REOPEN_INTERVAL_S,
    TeamObserver,
)
from protocol import keys
from protocol.messages import ControlGraphMessage, FrameInfo, ParentLink, encode
from tests.memteam import settle

pytestmark = pytest.mark.asyncio

TEAM = "heal"


def graph(epoch: int, members: tuple[str, ...], coordinator: str = "1") -> bytes:
    anchor = members[0]
    return encode(
        ControlGraphMessage(
            term=7,
            epoch=epoch,
            coordinator=coordinator,
            anchor=anchor,
            parents={m: ParentLink(anchor, "cam") for m in members[1:]},
            frames=(FrameInfo(anchor, members),),
            members=members,
            objective="error",
            criterion="mean",
            policy="neutral",
            stamp=1.0,
        )
    )


async def team(robots: tuple[str, ...]) -> tuple[TeamObserver, MemoryTransport, ManualClock]:
    network = MemoryNetwork()
    clock = ManualClock(start=100.0)
    peer = MemoryTransport(network)
    for robot in robots:
        peer.declare_token(keys.alive_robot_key(TEAM, robot))
    peer.declare_token(keys.alive_coordinator_key(TEAM, "1"))
    transport = MemoryTransport(network)
    observer = TeamObserver(transport, TEAM, clock=clock)
    observer.start()
    await settle()
    return observer, peer, clock


async def announce_for(
    observer: TeamObserver, peer: MemoryTransport, clock: ManualClock, seconds: int, members
) -> None:
    """The coordinator re-announces every second; the observer ticks every 0.5 s."""
    for half in range(2 * seconds):
        if half % 2 == 0:
            peer.publish(keys.control_graph_key(TEAM, "1"), graph(3, members))
        clock.set(clock.now() + 0.5)
        observer.tick()
        await settle()


async def test_a_healthy_team_never_reopens_the_session() -> None:
    observer, peer, clock = await team(("1", "2", "3"))
    await announce_for(observer, peer, clock, 60, ("1", "2", "3"))
    assert observer.view.graph is not None and observer.reopened == 0
    assert observer.transport.reopened == 0  # type: ignore[attr-defined]


async def test_an_unheard_elected_coordinator_reopens_the_session_once_per_interval(
    caplog: pytest.LogCaptureFixture,
) -> None:
    observer, peer, clock = await team(("1", "2"))
    await announce_for(observer, peer, clock, 3, ("1", "2"))
    assert observer.reopened == 0
    caplog.set_level(logging.WARNING, "ctrlgraph.observer")
    # Its announcements stop reaching us; its token (and the robots') stays.
    silent_from = clock.now() - 1.0  # the last announcement came a second ago
    while clock.now() + 0.5 - silent_from <= GRAPH_SILENCE_S:
        clock.set(clock.now() + 0.5)
        observer.tick()
        await settle()
    assert observer.reopened == 0
    clock.set(clock.now() + 1.0)
    observer.tick()
    await settle()
    assert observer.reopened == 1
    assert "nothing from the elected coordinator 1" in caplog.text
    assert "reopening the Zenoh session" in caplog.text
    # Still unheard: the next reopening only after REOPEN_INTERVAL_S.
    reopened_at = clock.now()
    while clock.now() - reopened_at < REOPEN_INTERVAL_S - 0.5:
        clock.set(clock.now() + 0.5)
        observer.tick()
        await settle()
    assert observer.reopened == 1
    clock.set(reopened_at + REOPEN_INTERVAL_S + 0.1)
    observer.tick()
    await settle()
    assert observer.reopened == 2


async def test_a_member_whose_token_we_never_see_reopens_the_session() -> None:
    observer, peer, clock = await team(("1", "2"))  # robot 3's token does not reach us
    await announce_for(observer, peer, clock, int(MISSING_MEMBER_S) - 1, ("1", "2", "3"))
    assert observer.reopened == 0
    await announce_for(observer, peer, clock, 3, ("1", "2", "3"))
    assert observer.reopened == 1


async def test_a_member_that_comes_back_in_time_does_not_reopen_the_session() -> None:
    observer, peer, clock = await team(("1", "2"))
    await announce_for(observer, peer, clock, int(MISSING_MEMBER_S) - 2, ("1", "2", "3"))
    peer.declare_token(keys.alive_robot_key(TEAM, "3"))  # its token arrives after all
    await settle()
    await announce_for(observer, peer, clock, 30, ("1", "2", "3"))
    assert observer.reopened == 0


async def test_no_robots_or_no_coordinator_is_not_a_symptom() -> None:
    network = MemoryNetwork()
    clock = ManualClock(start=100.0)
    peer = MemoryTransport(network)
    peer.declare_token(keys.alive_coordinator_key(TEAM, "1"))  # a coordinator alone: silent
    observer = TeamObserver(MemoryTransport(network), TEAM, clock=clock)
    observer.start()
    await settle()
    for _ in range(100):
        clock.set(clock.now() + 0.5)
        observer.tick()
        await settle()
    assert observer.reopened == 0
