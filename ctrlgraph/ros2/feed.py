"""The transport of a ROS-fed agent: Zenoh for everything but the robot's own ``detections``.

Pure (no rclpy): :class:`RosFedTransport` wraps any :class:`~ctrlgraph.runtime.transport.Transport`
and passes every call through, except a subscription to exactly its ``detections_key``, which
it serves from :meth:`RosFedTransport.deliver` instead -- the ROS input hands each converted
``detections`` payload to the node there, on the loop, as if it were a Zenoh sample. So the
node is unchanged, decodes and validates the payload with the one decoder, and never hears the
Zenoh ``detections`` key (``docs/ros2.md`` explains the choice).
"""

from __future__ import annotations

import collections
from collections.abc import Callable
from typing import Any

from ctrlgraph.runtime.transport import (
    Closeable,
    LivelinessCallback,
    QueryHandler,
    SampleCallback,
    Transport,
)

__all__ = ["RosFedTransport"]


class _Handle:
    def __init__(self, close: Callable[[], None]) -> None:
        self._close = close

    def close(self) -> None:
        self._close()


class RosFedTransport:
    """A :class:`~ctrlgraph.runtime.transport.Transport` whose ``detections`` key comes from ROS.

    Every call goes to ``inner`` except a subscription to exactly ``detections_key``, which is
    served by :meth:`deliver` instead: the node never hears the Zenoh ``detections`` key.
    """

    def __init__(self, inner: Transport, detections_key: str) -> None:
        self.inner = inner
        self.detections_key = detections_key
        dropped = getattr(inner, "dropped", None)  # the inner transport's drop counter
        self.dropped: collections.Counter[str] = (
            dropped if isinstance(dropped, collections.Counter) else collections.Counter()
        )
        self._callbacks: list[SampleCallback] = []

    def deliver(self, payload: bytes) -> None:
        """Hand ``payload`` to the node as a sample on the ``detections`` key (on the loop)."""
        for callback in list(self._callbacks):
            callback(self.detections_key, payload)

    def publish(self, key: str, payload: bytes) -> None:  # noqa: D102
        self.inner.publish(key, payload)

    def subscribe(  # noqa: D102
        self, key_expr: str, on_sample: SampleCallback, *, lossy: bool, **options: Any
    ) -> Closeable:
        if key_expr != self.detections_key:
            return self.inner.subscribe(key_expr, on_sample, lossy=lossy, **options)
        self._callbacks.append(on_sample)

        def close() -> None:
            if on_sample in self._callbacks:
                self._callbacks.remove(on_sample)

        return _Handle(close)

    def declare_token(self, key: str) -> Closeable:  # noqa: D102
        return self.inner.declare_token(key)

    def watch_liveliness(  # noqa: D102
        self, key_expr: str, on_change: LivelinessCallback, **options: Any
    ) -> Closeable:
        return self.inner.watch_liveliness(key_expr, on_change, **options)

    def declare_queryable(self, key: str, handler: QueryHandler) -> Closeable:  # noqa: D102
        return self.inner.declare_queryable(key, handler)

    async def get(self, selector: str, *, timeout_s: float) -> list[tuple[str, bytes]]:  # noqa: D102
        return await self.inner.get(selector, timeout_s=timeout_s)

    async def live_tokens(self, key_expr: str, *, timeout_s: float) -> list[str]:  # noqa: D102
        return await self.inner.live_tokens(key_expr, timeout_s=timeout_s)

    async def reopen(self) -> None:  # noqa: D102
        await self.inner.reopen()

    async def close(self) -> None:  # noqa: D102
        self._callbacks.clear()
        await self.inner.close()
