"""Bounded hand-off of received samples to the event loop, so that junk cannot starve control.

Anyone on a team's network can publish anything on any key, at any rate. A transport pushes
every received sample into the :class:`Inbox` of its subscription (from any thread) and the
loop drains it; what arrives faster than the loop handles it is dropped by the rules below,
decided here and nowhere else (the Zenoh transport uses them on Zenoh's threads, the memory
transport optionally, unit tests directly).

Overflow policy
---------------
1. **One inbox per subscription.** Detections, edges, poses, control graphs and each liveliness
   watch have their own: a flood on one key expression never touches another's samples.
2. **Size first.** A sample larger than its topic's limit (:data:`TOPIC_MAX_BYTES`: pose
   4 KiB, detections, edges and measurements 512 KiB, control graph 2 MiB =
   :data:`protocol.messages.MAX_PAYLOAD_BYTES`) is dropped before it is copied, buffered or
   decoded -- decoding a 2 MiB payload can take the loop half a second.
3. **State-like streams are conflated per key** (``per_key``): edges keep the newest
   :data:`EDGES_PER_KEY` samples of each robot's key, poses the newest :data:`POSE_PER_KEY`,
   liveliness the latest state of each token. So junk on one key costs at most that many
   decodes per drain however fast it comes, and cannot push out another key's samples.
4. **Bounded distinct keys and bytes, live robots kept.** At most ``max_keys`` keys and
   ``max_bytes`` bytes are pending. A key is *preferred* if ``policy.prefer(key)`` (the node:
   the key's robot holds a liveliness token). To make room, the oldest sample of the oldest
   non-preferred key goes first; a non-preferred key never pushes out a preferred one (it is
   dropped itself instead); a preferred key pushes out the oldest preferred ones only when no
   other is left. Preferred keys are delivered first.
5. **Everything else is a FIFO that drops the oldest** (detections, control graphs): fresh
   information is what counts, and control graphs are re-announced every second. Samples
   larger than ``large_bytes`` wait in a lane of their own with its own byte budget, and a drain
   delivers all small ones before at most one large one: a flood of big payloads cannot push
   out, or hold up for long, a small legitimate control graph.
6. **Fair drains.** A drain delivers for at most :data:`DRAIN_SLICE_S` and then yields to the
   loop (other inboxes, timers, the tick) before it continues.
7. **Never silent.** Every drop is counted in :attr:`Inbox.dropped` by reason (``oversized``,
   ``overflow``; ``superseded`` for conflation, which is by design) and the transport logs the
   first of each reason per subscription. An exception from a handler is caught, counted per
   exception type (bounded), logged once per type with its traceback -- it is our bug, not the
   peer's -- and delivery goes on.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from protocol.messages import MAX_PAYLOAD_BYTES

__all__ = [
    "CONTROL_BUFFER",
    "DRAIN_SLICE_S",
    "EDGES_PER_KEY",
    "LOSSY_BUFFER",
    "POSE_PER_KEY",
    "TOPIC_MAX_BYTES",
    "Inbox",
    "InboxPolicy",
    "control_policy",
    "liveliness_policy",
    "lossy_policy",
    "topic_policy",
]

log = logging.getLogger("ctrlgraph.transport")

KIB = 1024
MIB = 1024 * KIB
LOSSY_BUFFER = 256
CONTROL_BUFFER = 4096
EDGES_PER_KEY = 4
POSE_PER_KEY = 2
DRAIN_SLICE_S = 0.02
MAX_KEYS = 4096
# What one pending sample costs besides its payload: the key, the tuple, the deque slot.
ITEM_OVERHEAD = 128
MAX_FAULT_KINDS = 64

TOPIC_MAX_BYTES: dict[str, int] = {
    "pose": 4 * KIB,
    "detections": 512 * KIB,
    "edges": 512 * KIB,
    "control_graph": MAX_PAYLOAD_BYTES,
    "measurements": 512 * KIB,
}
"""Largest payload accepted per topic, checked before anything is copied or decoded.

A valid pose is under 1 KiB; a robot reporting 1,000 edges with a two-component error model is
about 150 KiB."""


@dataclass(frozen=True)
class InboxPolicy:
    """How one subscription's samples wait for the loop (see the module docstring).

    ``per_key=None`` is a FIFO over all keys (``max_items``, drop oldest; samples above
    ``large_bytes`` in their own lane of ``max_large_bytes``); ``per_key=n`` keeps the newest
    ``n`` samples of each key, for at most ``max_keys`` keys. ``max_bytes`` bounds everything
    pending (payloads plus :data:`ITEM_OVERHEAD` each).
    """

    name: str = "subscription"
    max_payload_bytes: int = MAX_PAYLOAD_BYTES
    per_key: int | None = None
    max_keys: int = MAX_KEYS
    max_items: int = LOSSY_BUFFER
    max_bytes: int = 8 * MIB
    large_bytes: int | None = None
    max_large_bytes: int = 4 * MIB
    prefer: Callable[[str], bool] | None = None

    def __post_init__(self) -> None:
        if self.max_payload_bytes + ITEM_OVERHEAD > self.max_bytes:
            raise ValueError(f"{self.name}: max_bytes must hold one largest sample")
        if self.per_key is not None and self.per_key < 1:
            raise ValueError(f"{self.name}: per_key must be >= 1")
        if self.large_bytes is not None and self.max_payload_bytes > self.max_large_bytes:
            raise ValueError(f"{self.name}: max_large_bytes must hold one largest sample")

    def named(self, name: str) -> InboxPolicy:
        """The same policy under another name (for logs and counters)."""
        return replace(self, name=name)


def lossy_policy(name: str = "lossy") -> InboxPolicy:
    """A sensor stream with no topic of its own: FIFO of :data:`LOSSY_BUFFER`, drop oldest."""
    return InboxPolicy(name=name, max_items=LOSSY_BUFFER, max_bytes=8 * MIB)


def control_policy(name: str = "control") -> InboxPolicy:
    """A control stream with no topic of its own: FIFO of :data:`CONTROL_BUFFER`, large lane."""
    return InboxPolicy(
        name=name,
        max_items=CONTROL_BUFFER,
        max_bytes=16 * MIB,
        large_bytes=64 * KIB,
        max_large_bytes=2 * MAX_PAYLOAD_BYTES + 2 * ITEM_OVERHEAD,
    )


def liveliness_policy(
    name: str = "liveliness", prefer: Callable[[str], bool] | None = None
) -> InboxPolicy:
    """Liveliness changes: the latest state of each token, live ones kept first."""
    return InboxPolicy(
        name=name,
        max_payload_bytes=0,
        per_key=1,
        max_keys=2 * MAX_KEYS,
        max_bytes=2 * MAX_KEYS * (ITEM_OVERHEAD + 64),
        prefer=prefer,
    )


def topic_policy(
    topic: str, name: str | None = None, *, prefer: Callable[[str], bool] | None = None
) -> InboxPolicy:
    """The policy of a ctrlgraph topic (``pose``, ``detections``, ``edges``, ``control_graph``).

    ``measurements`` (the fused estimator's sets) are conflated per key like poses.
    """
    limit = TOPIC_MAX_BYTES[topic]
    name = name or topic
    if topic == "control_graph":
        return replace(control_policy(name), max_items=1024, max_payload_bytes=limit)
    if topic == "detections":
        return InboxPolicy(name=name, max_payload_bytes=limit, max_items=LOSSY_BUFFER)
    per_key = EDGES_PER_KEY if topic == "edges" else POSE_PER_KEY
    return InboxPolicy(
        name=name,
        max_payload_bytes=limit,
        per_key=per_key,
        max_keys=MAX_KEYS,
        max_bytes=16 * MIB if topic in ("edges", "measurements") else 4 * MIB,
        prefer=prefer,
    )


_Item = tuple[str, Any, int]  # key, value, cost in bytes


class Inbox:
    """One subscription's bounded hand-off (module docstring).

    :meth:`push` may be called from any thread; :meth:`drain` runs on the loop and is scheduled
    with ``schedule(drain)`` (``loop.call_soon_threadsafe`` for Zenoh's threads,
    ``loop.call_soon`` in memory) whenever samples are waiting and no drain is pending.
    ``deliver(key, value)`` is the subscription's callback.
    """

    def __init__(
        self,
        policy: InboxPolicy,
        deliver: Callable[[str, Any], None],
        schedule: Callable[[Callable[[], None]], object],
        *,
        on_drop: Callable[[str, str], None] | None = None,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self.policy = policy
        self.deliver = deliver
        self.schedule = schedule
        self.on_drop = on_drop
        self.clock = clock
        self.dropped: collections.Counter[str] = collections.Counter()
        self.faults: collections.Counter[str] = collections.Counter()
        self.delivered = 0
        self.closed = False
        self._lock = threading.Lock()
        self._scheduled = False
        self._bytes = 0
        self._large_bytes = 0
        # FIFO mode: two lanes. Keyed mode: preferred and other keys, oldest first.
        self._small: collections.deque[_Item] = collections.deque()
        self._large: collections.deque[_Item] = collections.deque()
        self._kept: collections.OrderedDict[str, collections.deque[_Item]] = (
            collections.OrderedDict()
        )
        self._others: collections.OrderedDict[str, collections.deque[_Item]] = (
            collections.OrderedDict()
        )

    # -- any thread ---------------------------------------------------------------------------
    def admits(self, size: int) -> bool:
        """Whether a sample of ``size`` bytes may be pushed (call before copying it)."""
        if size <= self.policy.max_payload_bytes:
            return True
        self._drop("oversized")
        return False

    def push(self, key: str, value: Any, size: int = 0) -> None:
        """Queue ``value`` received on ``key`` (``size``: its payload's length in bytes)."""
        if not self.admits(size):
            return
        cost = size + len(key) + ITEM_OVERHEAD
        dropped: list[str] = []
        with self._lock:
            if self.closed:
                return
            if self.policy.per_key is None:
                self._push_fifo((key, value, cost), size, dropped)
            else:
                self._push_keyed((key, value, cost), dropped)
            wake = not self._scheduled and self._pending()
            if wake:
                self._scheduled = True
        for reason in dropped:
            self._drop(reason)
        if wake:
            self._wake()

    def _wake(self) -> None:
        try:
            self.schedule(self.drain)
        except RuntimeError:  # the loop is closed: we are shutting down
            with self._lock:
                self._scheduled = False

    def _push_fifo(self, item: _Item, size: int, dropped: list[str]) -> None:
        policy = self.policy
        cost = item[2]
        if policy.large_bytes is not None and size > policy.large_bytes:
            self._large.append(item)
            self._large_bytes += cost
            while self._large_bytes > policy.max_large_bytes:
                self._large_bytes -= self._large.popleft()[2]
                dropped.append("overflow")
            return
        self._small.append(item)
        self._bytes += cost
        while len(self._small) > policy.max_items or self._bytes > policy.max_bytes:
            self._bytes -= self._small.popleft()[2]
            dropped.append("overflow")

    def _push_keyed(self, item: _Item, dropped: list[str]) -> None:
        policy = self.policy
        key, _, cost = item
        if key in self._kept:
            table, preferred = self._kept, True
        elif key in self._others:
            table, preferred = self._others, False
        else:
            preferred = policy.prefer is not None and self._prefers(policy.prefer, key)
            table = self._kept if preferred else self._others
            while len(self._kept) + len(self._others) >= policy.max_keys:
                dropped.append("overflow")
                if not self._evict(preferred, protect=None):
                    return  # nothing may make room: the newcomer is the one dropped
            table[key] = collections.deque()
        samples = table[key]
        samples.append(item)
        self._bytes += cost
        assert policy.per_key is not None
        if len(samples) > policy.per_key:
            self._bytes -= samples.popleft()[2]
            dropped.append("superseded")
        while self._bytes > policy.max_bytes:
            if not self._evict(preferred, protect=key):
                # Nothing else may go: give up the newest sample (ours) instead.
                self._bytes -= samples.pop()[2]
                if not samples:
                    del table[key]
                dropped.append("overflow")
                return
            dropped.append("overflow")

    def _prefers(self, prefer: Callable[[str], bool], key: str) -> bool:
        try:
            return bool(prefer(key))
        except Exception:  # a bug in the predicate: treat the key as a stranger's
            self.faults["prefer"] += 1
            return False

    def _evict(self, preferred: bool, *, protect: str | None) -> bool:
        """Drop the oldest sample that may make room for a (preferred?) newcomer."""
        tables = (self._others, self._kept) if preferred else (self._others,)
        for table in tables:
            for key, samples in table.items():
                if key == protect and len(samples) <= 1:
                    continue
                self._bytes -= samples.popleft()[2]
                if not samples:
                    del table[key]
                return True
        return False

    def _pending(self) -> bool:
        return bool(self._small or self._large or self._kept or self._others)

    # -- the loop -----------------------------------------------------------------------------
    def _pop(self, *, large_allowed: bool) -> tuple[_Item | None, bool]:
        """The next sample to deliver, and whether it came from the large lane."""
        if self._small:
            item = self._small.popleft()
            self._bytes -= item[2]
            return item, False
        if self._large and large_allowed:
            item = self._large.popleft()
            self._large_bytes -= item[2]
            return item, True
        for table in (self._kept, self._others):
            if table:
                key, samples = next(iter(table.items()))
                item = samples.popleft()
                if not samples:
                    del table[key]
                self._bytes -= item[2]
                return item, False
        return None, False

    def drain(self) -> None:
        """Deliver waiting samples for at most :data:`DRAIN_SLICE_S`, then yield (on the loop)."""
        deadline = self.clock() + DRAIN_SLICE_S
        large_done = False
        while True:
            with self._lock:
                if self.closed:
                    self._scheduled = False
                    return
                item, large = None, False
                if self.clock() <= deadline:
                    item, large = self._pop(large_allowed=not large_done)
                if item is None:  # all delivered, or the slice is used up: yield to the loop
                    again = self._pending()
                    self._scheduled = again
                    break
            large_done = large_done or large
            self._call(item[0], item[1])
        if again:
            self._wake()

    def _call(self, key: str, value: Any) -> None:
        self.delivered += 1
        try:
            self.deliver(key, value)
        except Exception as err:  # a handler bug must not stop delivery of the rest
            kind = type(err).__name__
            if kind not in self.faults and len(self.faults) >= MAX_FAULT_KINDS:
                kind = "(others)"
            self.faults[kind] += 1
            if self.faults[kind] == 1:
                log.exception(
                    "handler for %s failed with %s (further ones of this kind are counted)",
                    self.policy.name,
                    kind,
                )

    def close(self) -> None:
        """Drop everything waiting and deliver nothing more."""
        with self._lock:
            self.closed = True
            self._small.clear()
            self._large.clear()
            self._kept.clear()
            self._others.clear()
            self._bytes = self._large_bytes = 0

    def _drop(self, reason: str) -> None:
        with self._lock:
            self.dropped[reason] += 1
        if self.on_drop is not None:
            self.on_drop(self.policy.name, reason)

    # -- introspection (tests) ----------------------------------------------------------------
    @property
    def pending(self) -> int:
        """How many samples are waiting."""
        with self._lock:
            keyed = sum(len(s) for s in self._kept.values()) + sum(
                len(s) for s in self._others.values()
            )
            return len(self._small) + len(self._large) + keyed

    @property
    def pending_bytes(self) -> int:
        """What the waiting samples cost, in bytes (payloads plus overhead)."""
        with self._lock:
            return self._bytes + self._large_bytes
