"""The transport seam: agents and coordinators receive a :class:`Transport`, never a session.

Like httpx's ``BaseTransport``/``MockTransport``: the runtime talks to this small interface, the
Zenoh implementation (:mod:`ctrlgraph.runtime.zenoh_transport`) carries it over a real network,
and :class:`~ctrlgraph.runtime.memory.MemoryTransport` carries it in memory for unit tests of the
cores (no threads, no sockets; deliveries happen on the event loop in order).

Everything a transport delivers arrives *on the asyncio loop* through the callbacks given here:
``on_sample(key, payload)`` for subscriptions and ``on_change(key, alive)`` for liveliness.
Implementations must never call back from a foreign thread. What waits to be delivered is
bounded by an :class:`~ctrlgraph.runtime.inbox.InboxPolicy` per subscription (size limits per
topic, conflation per key, drop-oldest FIFOs; :mod:`ctrlgraph.runtime.inbox`); what a transport
drops is counted in its ``dropped`` counter.

Opening a transport that cannot work (a bad endpoint or config file, a busy port, no peer
reachable) raises :class:`TransportError` with one clear line of text, never a traceback.
"""

from __future__ import annotations

import collections
from collections.abc import Awaitable, Callable
from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:
    from ctrlgraph.runtime.inbox import InboxPolicy

__all__ = [
    "Closeable",
    "LivelinessCallback",
    "QueryHandler",
    "SampleCallback",
    "Transport",
    "TransportError",
    "key_matches",
]

SampleCallback = Callable[[str, bytes], None]
LivelinessCallback = Callable[[str, bool], None]
QueryHandler = Callable[[], bytes | None]


class TransportError(Exception):
    """A transport could not be opened; ``str(error)`` is one line for the user.

    ``status`` is the exit status a command should end with: 2 for a careless value (an
    endpoint or config file that cannot work anywhere), 1 for the environment (a busy port, no
    peer reachable).
    """

    def __init__(self, text: str, *, status: int = 1) -> None:
        super().__init__(text)
        self.status = status


class Closeable(Protocol):
    """A declaration that can be undone (subscriber, token, queryable)."""

    def close(self) -> None:
        """Undeclare it."""


class Transport(Protocol):
    """What the runtime needs from a network."""

    dropped: collections.Counter[str]  # "<subscription>: <reason>" -> samples dropped

    def publish(self, key: str, payload: bytes) -> None:
        """Put ``payload`` on ``key`` (non-blocking)."""

    def subscribe(
        self,
        key_expr: str,
        on_sample: SampleCallback,
        *,
        lossy: bool,
        inbox: InboxPolicy | None = None,
    ) -> Closeable:
        """Deliver the samples on ``key_expr`` as ``inbox`` bounds them.

        Without ``inbox``: a drop-oldest FIFO, short if ``lossy``
        (:func:`~ctrlgraph.runtime.inbox.lossy_policy`, else
        :func:`~ctrlgraph.runtime.inbox.control_policy`).
        """

    def declare_token(self, key: str) -> Closeable:
        """Hold a liveliness token while the returned object lives."""

    def watch_liveliness(
        self,
        key_expr: str,
        on_change: LivelinessCallback,
        *,
        inbox: InboxPolicy | None = None,
    ) -> Closeable:
        """Report current tokens (as alive) and every later appearance and disappearance.

        Changes wait as ``inbox`` says (default
        :func:`~ctrlgraph.runtime.inbox.liveliness_policy`: the latest state per token).
        """

    def declare_queryable(self, key: str, handler: QueryHandler) -> Closeable:
        """Answer ``get`` on ``key`` with ``handler()`` (``None`` = no reply)."""

    def get(self, selector: str, *, timeout_s: float) -> Awaitable[list[tuple[str, bytes]]]:
        """All replies to a query, awaited."""

    def live_tokens(self, key_expr: str, *, timeout_s: float) -> Awaitable[list[str]]:
        """The keys of the liveliness tokens alive now under ``key_expr`` (a liveliness query)."""

    async def reopen(self) -> None:
        """Start again on a fresh session with every declaration made again.

        A no-op where the network cannot lose declarations.
        """

    async def close(self) -> None:
        """Close everything; safe to call twice."""


def key_matches(key_expr: str, key: str) -> bool:
    """Zenoh key-expression matching for ``*`` (one chunk) and ``**`` (any chunks)."""
    pattern = key_expr.split("/")
    chunks = key.split("/")
    if "**" not in pattern:  # the common case, without recursion
        return len(pattern) == len(chunks) and all(
            p in ("*", c) for p, c in zip(pattern, chunks, strict=True)
        )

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
