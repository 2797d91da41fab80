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

>>> follower = GraphFollower()
>>> elected_coordinator({"10", "9", "c2"})
'9'
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Iterable

from protocol.ids import natural_key
from protocol.messages import ControlGraphMessage

__all__ = ["MAX_PENDING", "GraphFollower", "elected_coordinator"]

MAX_PENDING = 16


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

    def offer(self, message: ControlGraphMessage) -> bool:
        """Consider an announcement; ``True`` if it is now :attr:`current`."""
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
