"""An in-memory :class:`~ctrlgraph.runtime.transport.Transport` for unit tests of the runtime.

Peers of one :class:`MemoryNetwork` share an event loop; every delivery is scheduled on it in
order (``loop.call_soon``), like the Zenoh transport's hand-off, but with no threads or sockets.
By default nothing is dropped and the subscriptions' :class:`~ctrlgraph.runtime.inbox.InboxPolicy`
is ignored; a network made with ``buffered=True`` hands every sample and liveliness change
through the same bounded :class:`~ctrlgraph.runtime.inbox.Inbox` as the Zenoh transport (size
limits, conflation, drop-oldest), drained with ``loop.call_soon``.
"""

from __future__ import annotations

import asyncio
import collections
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from ctrlgraph.runtime.inbox import (
    Inbox,
    InboxPolicy,
    control_policy,
    liveliness_policy,
    lossy_policy,
)
from ctrlgraph.runtime.transport import (
    Closeable,
    LivelinessCallback,
    QueryHandler,
    SampleCallback,
    key_matches,
)

__all__ = ["MemoryNetwork", "MemoryTransport"]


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
    buffered: bool = False

    def _loop(self) -> asyncio.AbstractEventLoop:
        return asyncio.get_running_loop()

    def put(self, key: str, payload: bytes) -> None:
        """Deliver to every matching subscriber, on the loop, in order."""
        for key_expr, callback, _ in list(self.subscribers):
            if key_matches(key_expr, key):
                self.delivered += 1
                if isinstance(callback, _Pushed):
                    callback.inbox.push(key, payload, len(payload))
                else:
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
                    _call(self._loop(), callback, key, alive)


@dataclass
class _Pushed:
    """A callback that goes through an inbox (``buffered`` networks)."""

    inbox: Inbox

    def __call__(self, key: str, value: Any) -> None:
        self.inbox.push(key, value)


def _call(loop: asyncio.AbstractEventLoop, callback: Any, key: str, value: Any) -> None:
    if isinstance(callback, _Pushed):
        callback.inbox.push(key, value)
    else:
        loop.call_soon(callback, key, value)


class MemoryTransport:
    """In-memory transport for unit tests of the runtime (see module docstring)."""

    def __init__(self, network: MemoryNetwork) -> None:
        self.network = network
        self._handles: list[_Handle] = []
        self.published: list[tuple[str, bytes]] = []
        self.dropped: collections.Counter[str] = collections.Counter()
        self.reopened = 0

    def _count_drop(self, name: str, reason: str) -> None:
        self.dropped[f"{name}: {reason}"] += 1

    def _wrap(self, policy: InboxPolicy, callback: Any) -> Any:
        if not self.network.buffered:
            return callback
        loop = asyncio.get_running_loop()
        return _Pushed(Inbox(policy, callback, loop.call_soon, on_drop=self._count_drop))

    def _track(self, release: Callable[[], None]) -> _Handle:
        handle = _Handle(release)
        self._handles.append(handle)
        return handle

    def publish(self, key: str, payload: bytes) -> None:  # noqa: D102
        self.published.append((key, payload))
        self.network.put(key, payload)

    def subscribe(  # noqa: D102
        self,
        key_expr: str,
        on_sample: SampleCallback,
        *,
        lossy: bool,
        inbox: InboxPolicy | None = None,
    ) -> Closeable:
        if inbox is None:
            inbox = lossy_policy(key_expr) if lossy else control_policy(key_expr)
        callback = self._wrap(inbox, on_sample)
        entry = (key_expr, callback, self)
        self.network.subscribers.append(entry)
        return self._track(lambda: self._release(entry, self.network.subscribers, callback))

    @staticmethod
    def _release(entry: Any, entries: list[Any], callback: Any) -> None:
        entries.remove(entry)
        if isinstance(callback, _Pushed):
            callback.inbox.close()

    def declare_token(self, key: str) -> Closeable:  # noqa: D102
        self.network.set_token(key, True)
        return self._track(lambda: self.network.set_token(key, False))

    def watch_liveliness(  # noqa: D102
        self,
        key_expr: str,
        on_change: LivelinessCallback,
        *,
        inbox: InboxPolicy | None = None,
    ) -> Closeable:
        callback = self._wrap(inbox or liveliness_policy(f"liveliness {key_expr}"), on_change)
        entry = (key_expr, callback)
        self.network.watchers.append(entry)
        loop = asyncio.get_running_loop()
        for key in sorted(self.network.tokens):
            if key_matches(key_expr, key):
                _call(loop, callback, key, True)
        return self._track(lambda: self._release(entry, self.network.watchers, callback))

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

    async def live_tokens(self, key_expr: str, *, timeout_s: float) -> list[str]:  # noqa: D102
        await asyncio.sleep(0)
        return sorted(key for key in self.network.tokens if key_matches(key_expr, key))

    async def reopen(self) -> None:  # noqa: D102
        await asyncio.sleep(0)  # nothing is ever lost here; counted for the tests
        self.reopened += 1

    async def close(self) -> None:  # noqa: D102
        for handle in reversed(self._handles):
            handle.close()
        self._handles.clear()
