"""Who coordinates, and which announced control graph a peer follows: one rule for every peer.

Agents, observers (``ctrlgraph watch``, the simulator, the ROS bridge) and coordinator candidates
all apply the same two rules, so that they can never disagree about the current graph:

- **Election** (:func:`elected_coordinator`): the live candidate with the lowest id in natural
  order.
- **Acceptance** (:class:`GraphFollower`): a peer follows an announcement only if it comes from
  the coordinator it sees elected and its fence -- ``(term, epoch, coordinator)``,
  :meth:`~protocol.messages.ControlGraphMessage.order` -- is greater than that of the graph it
  follows. A coordinator claims a new term, greater than every term it has seen, each time it
  becomes elected, so the successor of a coordinator outranks everything its predecessor
  announced even if it missed some of it, and a resumed old coordinator's graph (an older term)
  is never taken again. An announcement from a candidate that is not (yet) elected is kept
  aside -- its liveliness token may simply not have arrived yet -- and taken up if that
  candidate becomes the elected one. What is kept aside is bounded: one announcement per
  candidate, at most :data:`MAX_PENDING` candidates. Callers check, with
  :func:`protocol.inbound.decode_on_key`, that an announcement came on the key of the
  coordinator it names.
- **Plausible terms** (:func:`plausible_term`): terms are claimed as POSIX milliseconds (or the
  largest seen + 1), so an announcement whose term is more than :data:`MAX_TERM_AHEAD_MS` ahead
  of the receiver's clock is a forgery -- e.g. by a candidate's stolen certificate, which may
  announce in its own name -- and is ignored: taken, it would fence out every genuine graph and
  exhaust the term space for good.

>>> follower = GraphFollower()
>>> elected_coordinator({"10", "9", "c2"})
'9'
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Iterable

from protocol.ids import natural_key
from protocol.messages import ControlGraphMessage

__all__ = [
    "MAX_PENDING",
    "MAX_TERM_AHEAD_MS",
    "GraphFollower",
    "elected_coordinator",
    "plausible_term",
]

MAX_PENDING = 16
MAX_TERM_AHEAD_MS = 86_400_000
"""How far ahead of the receiver's clock (one day) a term may be to count."""


def plausible_term(term: int, now: float | None) -> bool:
    """Whether ``term`` is at most :data:`MAX_TERM_AHEAD_MS` ahead of ``now`` (POSIX seconds).

    ``None`` (no clock at hand): every term is plausible.
    """
    if now is None:
        return True
    return term <= (now * 1000 if math.isfinite(now) else 0) + MAX_TERM_AHEAD_MS


def elected_coordinator(live: Iterable[str]) -> str | None:
    """The live candidate with the lowest id in natural order (``None`` if there is none)."""
    return min(live, key=natural_key, default=None)


class GraphFollower:
    """The control graph a peer follows (see the module docstring).

    Feed it every announcement with :meth:`offer` and every change of the live candidates with
    :meth:`candidates_changed`; :attr:`current` is the graph to follow.
    """

    def __init__(self, *, max_pending: int = MAX_PENDING) -> None:
        self.current: ControlGraphMessage | None = None
        self.live_candidates: frozenset[str] = frozenset()
        self._max_pending = max_pending
        self._pending: OrderedDict[str, ControlGraphMessage] = OrderedDict()

    @property
    def coordinator(self) -> str | None:
        """The coordinator this peer sees elected."""
        return elected_coordinator(self.live_candidates)

    @property
    def pending(self) -> int:
        """How many announcements from not-elected candidates are kept aside."""
        return len(self._pending)

    def offer(self, message: ControlGraphMessage, now: float | None = None) -> bool:
        """Consider an announcement received at ``now``; ``True`` if it is now :attr:`current`.

        With ``now``, one of an implausible term (:func:`plausible_term`) is ignored.
        """
        if not plausible_term(message.term, now):
            return False
        if message.coordinator != self.coordinator:
            kept = self._pending.get(message.coordinator)
            if kept is None or message.order() > kept.order():
                self._pending[message.coordinator] = message
                self._pending.move_to_end(message.coordinator)
                while len(self._pending) > self._max_pending:
                    self._pending.popitem(last=False)  # the least recently offered goes first
            return False
        self._pending.pop(message.coordinator, None)
        if self.current is not None and message.order() <= self.current.order():
            return False
        self.current = message
        return True

    def candidates_changed(self, live: Iterable[str]) -> bool:
        """Take the new set of live candidates; ``True`` if a kept announcement became current."""
        self.live_candidates = frozenset(live)
        elected = self.coordinator
        kept = self._pending.pop(elected, None) if elected is not None else None
        return kept is not None and self.offer(kept)
