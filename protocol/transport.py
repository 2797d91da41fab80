"""The transport seam: agents and coordinators receive a :class:`Transport`, never a session.

Like httpx's ``BaseTransport``/``MockTransport``: the runtime talks to this small interface, the
Zenoh implementation (:mod:`protocol.zenoh_transport`) carries it over a real network, and
:class:`MemoryTransport` carries it in memory for unit tests of the cores (no threads, no
sockets; deliveries happen on the event loop in order).

Everything a transport delivers arrives *on the asyncio loop* through the callbacks given here:
``on_sample(key, payload)`` for subscriptions and ``on_change(key, alive)`` for liveliness.
Implementations must never call back from a foreign thread.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Protocol

__all__ = [
    "Closeable",
    "LivelinessCallback",
    "MemoryNetwork",
    "MemoryTransport",
    "QueryHandler",
    "SampleCallback",
    "Transport",
    "key_matches",
]

SampleCallback = Callable[[str, bytes], None]
LivelinessCallback = Callable[[str, bool], None]
QueryHandler = Callable[[], bytes | None]


class Closeable(Protocol):
    """A declaration that can be undone (subscriber, token, queryable)."""

    def close(self) -> None:
        """Undeclare it."""


class Transport(Protocol):
    """What the runtime needs from a network."""

    def publish(self, key: str, payload: bytes) -> None:
        """Put ``payload`` on ``key`` (non-blocking)."""

    def subscribe(self, key_expr: str, on_sample: SampleCallback, *, lossy: bool) -> Closeable:
        """Deliver every sample on ``key_expr``; ``lossy`` ones may drop the oldest."""

    def declare_token(self, key: str) -> Closeable:
        """Hold a liveliness token while the returned object lives."""

    def watch_liveliness(self, key_expr: str, on_change: LivelinessCallback) -> Closeable:
        """Report current tokens (as alive) and every later appearance and disappearance."""

    def declare_queryable(self, key: str, handler: QueryHandler) -> Closeable:
        """Answer ``get`` on ``key`` with ``handler()`` (``None`` = no reply)."""

    def get(self, selector: str, *, timeout_s: float) -> Awaitable[list[tuple[str, bytes]]]:
        """All replies to a query, awaited."""

    async def close(self) -> None:
        """Close everything; safe to call twice."""


def key_matches(key_expr: str, key: str) -> bool:
    """Zenoh key-expression matching for ``*`` (one chunk) and ``**`` (any chunks)."""
    pattern = key_expr.split("/")
    chunks = key.split("/")

    def match(p: int, c: int) -> bool:
        if p == len(pattern):
            return c == len(chunks)
        if pattern[p] == "**":
            return any(match(p + 1, c2) for c2 in range(c, len(chunks) + 1))
        if c == len(chunks):
            return False
        if pattern[p] in ("*", chunks[c]):
            return match(p + 1, c + 1)
        return False

    return match(0, 0)


@dataclass
class _Handle:
    release: Callable[[], None]
    closed: bool = False

    def close(self) -> None:
        """Release the declaration (idempotent)."""
        if not self.closed:
            self.closed = True
            self.release()


@dataclass
class MemoryNetwork:
    """A shared in-memory 'network' for :class:`MemoryTransport` peers in one event loop."""

    subscribers: list[tuple[str, SampleCallback, MemoryTransport]] = field(default_factory=list)
    watchers: list[tuple[str, LivelinessCallback]] = field(default_factory=list)
    tokens: dict[str, int] = field(default_factory=dict)
    queryables: list[tuple[str, QueryHandler]] = field(default_factory=list)
    delivered: int = 0

    def _loop(self) -> asyncio.AbstractEventLoop:
        return asyncio.get_running_loop()

    def put(self, key: str, payload: bytes) -> None:
        """Deliver to every matching subscriber, on the loop, in order."""
        for key_expr, callback, _ in list(self.subscribers):
            if key_matches(key_expr, key):
                self.delivered += 1
                self._loop().call_soon(callback, key, payload)

    def set_token(self, key: str, alive: bool) -> None:
        """Count a token up or down and tell the watchers on first and last."""
        count = self.tokens.get(key, 0) + (1 if alive else -1)
        if count > 0:
            self.tokens[key] = count
        else:
            self.tokens.pop(key, None)
        if (alive and count == 1) or (not alive and count == 0):
            for key_expr, callback in list(self.watchers):
                if key_matches(key_expr, key):
                    self._loop().call_soon(callback, key, alive)


class MemoryTransport:
    """In-memory transport for unit tests of the runtime (see module docstring)."""

    def __init__(self, network: MemoryNetwork) -> None:
        self.network = network
        self._handles: list[_Handle] = []
        self.published: list[tuple[str, bytes]] = []

    def _track(self, release: Callable[[], None]) -> _Handle:
        handle = _Handle(release)
        self._handles.append(handle)
        return handle

    def publish(self, key: str, payload: bytes) -> None:  # noqa: D102
        self.published.append((key, payload))
        self.network.put(key, payload)

    def subscribe(  # noqa: D102
        self, key_expr: str, on_sample: SampleCallback, *, lossy: bool
    ) -> Closeable:
        entry = (key_expr, on_sample, self)
        self.network.subscribers.append(entry)
        return self._track(lambda: self.network.subscribers.remove(entry))

    def declare_token(self, key: str) -> Closeable:  # noqa: D102
        self.network.set_token(key, True)
        return self._track(lambda: self.network.set_token(key, False))

    def watch_liveliness(self, key_expr: str, on_change: LivelinessCallback) -> Closeable:  # noqa: D102
        entry = (key_expr, on_change)
        self.network.watchers.append(entry)
        loop = asyncio.get_running_loop()
        for key in sorted(self.network.tokens):
            if key_matches(key_expr, key):
                loop.call_soon(on_change, key, True)
        return self._track(lambda: self.network.watchers.remove(entry))

    def declare_queryable(self, key: str, handler: QueryHandler) -> Closeable:  # noqa: D102
        entry = (key, handler)
        self.network.queryables.append(entry)
        return self._track(lambda: self.network.queryables.remove(entry))

    async def get(self, selector: str, *, timeout_s: float) -> list[tuple[str, bytes]]:  # noqa: D102
        await asyncio.sleep(0)
        replies = []
        for key, handler in list(self.network.queryables):
            if key_matches(selector, key):
                payload = handler()
                if payload is not None:
                    replies.append((key, payload))
        return replies

    async def close(self) -> None:  # noqa: D102
        for handle in reversed(self._handles):
            handle.close()
        self._handles.clear()
