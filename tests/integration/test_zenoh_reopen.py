"""``ZenohTransport.reopen``: a fresh session on the same endpoint, every declaration made again.

Real Zenoh sessions on loopback: the reopened one listens (as an observer whose endpoint the
team's processes connect to); the other reconnects by itself.
"""

from __future__ import annotations

import asyncio

import pytest

from tests.integration.conftest import wait_for

pytestmark = pytest.mark.asyncio


async def publish_until(transport, key: str, payload: bytes, received) -> None:
    """Put ``payload`` on ``key`` every 20 ms until ``received()`` (puts before a peer knows
    of a fresh session again are lost: keep going)."""

    async def keep_publishing() -> None:
        while True:
            transport.publish(key, payload)
            await asyncio.sleep(0.02)

    task = asyncio.create_task(keep_publishing())
    try:
        await wait_for(received, timeout_s=20.0)
    finally:
        task.cancel()


async def test_reopen_keeps_every_declaration_working(sessions) -> None:
    a = await sessions(listen=True)
    b = await sessions()
    samples: list[tuple[str, bytes]] = []
    alive_at_a: list[tuple[str, bool]] = []
    alive_at_b: list[tuple[str, bool]] = []
    a.subscribe("t/**", lambda k, p: samples.append((k, p)), lossy=False)
    a.watch_liveliness("t/alive/*", lambda k, up: alive_at_a.append((k, up)))
    a.declare_queryable("t/q", lambda: b"answer from a")
    a_token = a.declare_token("t/alive/a")
    b.watch_liveliness("t/alive/*", lambda k, up: alive_at_b.append((k, up)))
    b.declare_token("t/alive/b")
    await wait_for(lambda: ("t/alive/b", True) in alive_at_a and ("t/alive/a", True) in alive_at_b)
    old_zid = str(a.session.info.zid())

    await a.reopen()
    assert a.reopened == 1 and str(a.session.info.zid()) != old_zid
    # b saw the old session's token go and sees the new session's, with no call on b's side.
    await wait_for(lambda: ("t/alive/a", False) in alive_at_b, timeout_s=20.0)
    await wait_for(lambda: alive_at_b[-1] == ("t/alive/a", True), timeout_s=20.0)
    # The liveliness subscription is made again with its history: b's token is reported anew.
    await wait_for(lambda: alive_at_a.count(("t/alive/b", True)) >= 2, timeout_s=20.0)

    # The subscription still delivers (puts before b knows of it again are lost: keep going).
    await publish_until(b, "t/x", b"after", lambda: ("t/x", b"after") in samples)
    # The queryable answers, and a handle from before the reopening undeclares on the new one.
    assert await b.get("t/q", timeout_s=2.0) == [("t/q", b"answer from a")]
    a_token.close()
    await wait_for(lambda: alive_at_b[-1] == ("t/alive/a", False), timeout_s=20.0)
    # Our own puts go out again.
    seen_at_b: list[bytes] = []
    b.subscribe("u/x", lambda k, p: seen_at_b.append(p), lossy=False)

    await publish_until(a, "u/x", b"from a", lambda: b"from a" in seen_at_b)


async def test_reopen_after_close_does_nothing(sessions) -> None:
    a = await sessions(listen=True)
    await a.close()
    await a.reopen()
    assert a.reopened == 0


async def test_what_is_declared_or_queried_while_reopening_works_on_the_fresh_session(
    sessions,
) -> None:
    # An agent may change its local anchor (subscribe, query its pose) while its node reopens
    # the session: that must neither raise ("session closed") nor be lost.
    a = await sessions(listen=True)
    b = await sessions()
    alive_at_b: list[tuple[str, bool]] = []
    b.watch_liveliness("t/alive/*", lambda k, up: alive_at_b.append((k, up)))
    b.declare_queryable("t/q", lambda: b"answer from b")
    b.declare_token("t/alive/b")
    alive_at_a: list[tuple[str, bool]] = []
    a.watch_liveliness("t/alive/*", lambda k, up: alive_at_a.append((k, up)))
    await wait_for(lambda: ("t/alive/b", True) in alive_at_a)

    reopening = asyncio.create_task(a.reopen())
    await asyncio.sleep(0)  # the reopening has started: no session is open on a now
    samples: list[bytes] = []
    a.subscribe("t/x", lambda k, p: samples.append(p), lossy=False)
    a.declare_token("t/alive/new")
    answer = asyncio.create_task(a.get("t/q", timeout_s=20.0))
    await reopening
    assert a.reopened == 1
    # The query waited for the fresh session and went out on it (b may not have reconnected
    # yet, so it may find nobody: what a query on a just-opened session finds).
    assert await answer in ([], [("t/q", b"answer from b")])
    await wait_for(lambda: ("t/alive/new", True) in alive_at_b, timeout_s=20.0)
    assert await a.get("t/q", timeout_s=5.0) == [("t/q", b"answer from b")]

    await publish_until(b, "t/x", b"after", lambda: b"after" in samples)
