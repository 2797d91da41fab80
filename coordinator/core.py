"""The coordinator's sans-IO core: election, recomputation and announcements.

Every coordinator candidate (each agent unless ``--no-coordinator``, and any standalone
``ctrlgraph coordinator``) runs one :class:`CoordinatorCore`. All of them keep the multigraph of
the live robots' latest edges; only the *elected* one -- the live candidate with the lowest id in
natural order -- computes and announces.

- **Fenced epochs** (docs/protocol.md, "Fencing"): announcements are ordered by
  ``(term, epoch, coordinator)``. Each time a candidate becomes elected it claims a new *term*,
  ``max(largest term seen + 1, POSIX milliseconds)``; epochs go on increasing as before (the
  largest seen + 1; a new term starts again at 1 only when they run out). So a successor
  outranks everything its predecessor announced even if it missed the last announcements, a
  restarted candidate outranks its earlier life (the clock moved on), and a
  resumed old coordinator's graphs (an older term) are never followed again. Terms are learned
  from announcements of *live* candidates (its own included, and the answers to the ``get`` it
  makes on start-up) and from the ``term`` that live robots' edges say they follow -- the way a
  coordinator hears that the other side of a healed partition followed a newer term, or that it
  missed a whole reign. A newer term than ours, an announcement at or above our fence from
  another live candidate (a split healed), or one in *our* name that we did not send, is outbid
  at once. An announcement from a candidate whose liveliness token has not been seen is kept
  aside (its latest term and epoch, per candidate, at most
  :data:`~protocol.election.MAX_PENDING` of them) and counted when the token appears, so a
  forged announcement from an id that never runs cannot push the team's terms to the end of
  their range. An exhausted epoch range starts a new term; if the term range is exhausted
  (:data:`~protocol.messages.MAX_TERM`, only by forged input) the error is logged once and the
  current graph is kept. A candidate does not claim until its start-up query is answered
  (``StartupDone``).
- **Settled start** (docs/protocol.md): a robot whose token appeared counts once its first edges
  are in, or ``join_grace_s`` after its token appeared, whichever is first; while a robot is
  joining, a recomputation waits for it (bounded by that grace) unless a robot left, so a
  forming team's first graph already has everyone whose edges are in.
- **Edges ordering**: a robot's edges replace the ones held for it if their ``seq`` is at least
  the held one's, or if the held ones have not been refreshed for ``edges_stale_s`` of our own
  receive time (whatever the new ``seq``); what is held for a robot is forgotten when its
  liveliness token goes. A sender that lies about ``seq`` (or restarted without its token
  dropping) thus holds a robot's edges for at most ``edges_stale_s``. Edges of robots that hold
  no token are kept for at most :data:`MAX_TOKENLESS_EDGES` robots (the most recently received).
- **Robots counted from their edges**: Zenoh 1.10 at times never reports a token re-declared by
  a peer (or held while we were stopped past our lease), although that robot's messages keep
  arriving. A robot without a token whose edges keep coming -- at least
  :data:`TOKENLESS_LIVE_MESSAGES` of them, none more than ``edges_stale_s`` apart, over
  ``tokenless_live_s`` -- counts as live until they stop for ``edges_stale_s`` (or its token
  appears). Such robots are among the :data:`MAX_TOKENLESS_EDGES` kept; each change is logged.
- **Recompute only when connectivity changes** (a robot joins or leaves, an edge appears or
  disappears) or when an edge's folded weight drifts by more than ``drift_threshold``; bursts are
  debounced by ``debounce_s``. A result identical to the current graph is not re-announced as a
  new epoch. At most :data:`~protocol.messages.MAX_ROBOTS` live robots are considered (those with
  edges first). An edge that cannot be folded (a negative or infinite weight, a missing cost
  factor) is left out of the computation, with a warning when the set of those changes, so one
  robot's broken or forged edge cannot stop the team's control graph.
- **Hysteresis:** keep the current anchor unless it is gone, reaches fewer robots than the best,
  or the best candidate is better by more than ``hysteresis`` (relative), so the frame does not
  flap between near-equal anchors.
- **Late joiners:** the current announcement is re-published every ``reannounce_s`` and served
  to ``get`` through :attr:`CoordinatorCore.snapshot`.

Time is the ``now`` of each event (our clock). An interval that started in the future (the clock
went backwards) counts as elapsed, so a clock step never stretches a wait.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Iterable
from dataclasses import dataclass, field

from coordinator.anchor import Criterion
from coordinator.control_graph import (
    AnchorStrategy,
    ControlGraph,
    control_graph_from_folded,
)
from coordinator.crlb import FUSED_CRITERIA, FusedCriterionName, fused_control_graph
from coordinator.folding import Bound, FoldError, Objective, edge_weights, fold, within_bounds
from coordinator.graph import MonitoringEdge, MonitoringMultigraph, Vertex
from coordinator.risk import RiskPolicy
from protocol import keys
from protocol.commands import LogLine, Publish
from protocol.election import MAX_PENDING, MAX_TERM_AHEAD_MS, elected_coordinator, plausible_term
from protocol.events import CoordinatorsChanged, RobotsChanged, Tick
from protocol.ids import natural_key
from protocol.messages import (
    MAX_EPOCH,
    MAX_ROBOTS,
    MAX_TERM,
    ControlGraphMessage,
    EdgeReport,
    Edges,
    FrameInfo,
    ParentLink,
    encode,
)

__all__ = [
    "MAX_TERM_AHEAD_MS",
    "MAX_TOKENLESS_EDGES",
    "TOKENLESS_LIVE_MESSAGES",
    "ControlGraphSeen",
    "CoordinatorConfig",
    "CoordinatorCore",
    "CoordinatorsChanged",
    "EdgesReceived",
    "RobotsChanged",
    "StartupDone",
    "Tick",
]

MAX_TOKENLESS_EDGES = 16
"""Robots without a liveliness token whose latest edges are kept (their edges may arrive just
before their token); beyond it the least recently received go first."""


TOKENLESS_LIVE_MESSAGES = 3
"""Edges messages in a row (``edges_stale_s`` apart at most) that count a robot without a token."""


@dataclass(frozen=True)
class CoordinatorConfig:
    """Settings of a coordinator candidate (times in seconds).

    ``edges_stale_s`` is how long a robot's held edges stand against edges with a lower ``seq``
    when they are not refreshed (a few of the agents' 1 s edges heartbeats; module docstring).
    ``join_grace_s`` is how long a robot whose token appeared may be waited for before its first
    edges (about one edges heartbeat; 0 counts robots at once, as before the settled start).
    ``tokenless_live_s`` is how long a robot's edges must keep coming without its liveliness
    token before it counts as live anyway (module docstring; 0 never counts such robots).
    """

    team: str
    candidate_id: str
    objective: Objective = field(default_factory=Objective)
    criterion: Criterion | FusedCriterionName = "mean"
    policy: RiskPolicy = field(default_factory=RiskPolicy)
    strategy: AnchorStrategy = "optimal"
    debounce_s: float = 0.015
    hysteresis: float = 0.10
    drift_threshold: float = 0.20
    reannounce_s: float = 1.0
    edges_stale_s: float = 3.0
    bounds: tuple[Bound, ...] = ()
    join_grace_s: float = 1.0
    tokenless_live_s: float = 3.0


@dataclass(frozen=True)
class EdgesReceived:
    """A robot's edges message."""

    message: Edges
    now: float


@dataclass(frozen=True)
class ControlGraphSeen:
    """Any announcement or query reply, from anyone: teaches us the epoch of a live candidate."""

    message: ControlGraphMessage
    now: float


@dataclass(frozen=True)
class StartupDone:
    """The start-up query for the current control graph has been answered (or timed out)."""

    now: float


CoordinatorEvent = (
    Tick | EdgesReceived | RobotsChanged | CoordinatorsChanged | ControlGraphSeen | StartupDone
)

# The members and each member's valid (target, config) pairs (members without any left out).
_Structure = tuple[frozenset[str], dict[str, frozenset[tuple[str, str]]]]
# Per edge (robot, target, config): its folded (weight, tiebreak), or None if it cannot be folded.
_Weights = dict[tuple[str, str, str], tuple[float, float] | None]


# Per edge of _Weights: (weight, its drift tolerance, tiebreak, its tolerance), or None.
_DriftBands = dict[tuple[str, str, str], tuple[float, float, float, float] | None]
_UNSEEN = (math.nan, math.nan, math.nan, math.nan)  # an edge the last recomputation did not see


def _drift_bands(weights: _Weights, threshold: float) -> _DriftBands:
    """Each weight and tiebreak with the change that counts as drift (``_drifted``'s rule)."""
    return {
        key: None
        if folded is None
        else (
            folded[0],
            threshold * max(abs(folded[0]), 1e-9),
            folded[1],
            threshold * max(abs(folded[1]), 1e-9),
        )
        for key, folded in weights.items()
    }


def _elapsed(now: float, since: float, interval: float) -> bool:
    """Whether ``interval`` has passed since ``since`` (a start in the future counts as passed)."""
    return now - since >= interval or now < since


class CoordinatorCore:
    """Sans-IO coordinator candidate (see the module docstring)."""

    def __init__(self, config: CoordinatorConfig) -> None:
        self.config = config
        self._key = keys.control_graph_key(config.team, config.candidate_id)
        self.edges: dict[str, Edges] = {}  # robot -> its latest accepted edges
        self._edges_at: dict[str, float] = {}  # robot -> when they were accepted (our clock)
        # Robots whose edges come without a token: since when, and how many in a row.
        self._tokenless: OrderedDict[str, tuple[float, int]] = OrderedDict()
        self._edge_live: set[str] = set()  # tokenless robots counted live from their edges
        self.live_robots: frozenset[str] = frozenset()
        self._members: frozenset[str] = frozenset()  # the live robots considered
        self.live_candidates: frozenset[str] = frozenset()
        self.term = 0  # the term we announce in (claimed when elected)
        self.max_term = 0  # the largest term seen (live candidates, our own, live robots' edges)
        self.implausible_graphs = 0  # announcements ignored for a term far ahead of our clock
        self.max_epoch = 0  # the largest epoch seen (epochs also increase across terms)
        # Latest (term, epoch) announced by each candidate whose token we have not seen (yet).
        self._pending_epochs: OrderedDict[str, tuple[int, int]] = OrderedDict()
        self._joining: dict[str, float] = {}  # robot -> until when we wait for its first edges
        self._left = False  # a robot left since the last recomputation: do not wait for joiners
        self._exhausted = False
        self._too_many_logged = False
        self._left_out: frozenset[tuple[str, str, str]] = frozenset()
        self.ready = False
        self.elected = False
        self.current: ControlGraphMessage | None = None
        self.result: ControlGraph | None = None
        self.snapshot: bytes | None = None  # what the queryable serves (read from Zenoh threads)
        self._encoded: tuple[ControlGraphMessage, bytes] | None = None  # current, as published
        self._structure: _Structure | None = None  # as of the last recomputation
        self._pairs_members: frozenset[str] | None = None  # the members _pairs_of is for
        self._pairs_of: dict[str, frozenset[tuple[str, str]]] = {}  # valid pairs, per robot
        self._differs: set[str] = set()  # robots whose pairs differ from _structure's
        self._weights: _Weights = {}
        self._drift_bands: _DriftBands = {}  # the same edges: each weight with its tolerance
        self._dirty_since: float | None = None
        self._first_dirty = 0.0
        self._last_announce = -math.inf
        self.recomputations = 0
        self._force_epoch = False
        # The drift check folds a report inline when the rule is the neutral sum of error means.
        self._inline_fold = (
            config.policy.kind == "neutral"
            and not config.bounds
            and config.objective.kind in ("error", "hops")
        )

    # -- entry point ------------------------------------------------------------------------
    def handle(self, event: CoordinatorEvent) -> list[Publish | LogLine]:
        """Feed one event; return what to do."""
        out: list[Publish | LogLine] = []
        if isinstance(event, EdgesReceived):
            self._on_edges(event.message, event.now, out)
        elif isinstance(event, RobotsChanged):
            self._on_robots(event.live, event.now, out)
        elif isinstance(event, CoordinatorsChanged):
            self.live_candidates = event.live
            for candidate in [c for c in self._pending_epochs if c in event.live]:
                self._learn(*self._pending_epochs.pop(candidate), event.now)
            self._elect(event.now, out)
        elif isinstance(event, ControlGraphSeen):
            self._on_graph(event.message, event.now)
        elif isinstance(event, StartupDone):
            self.ready = True
            self._elect(event.now, out)
        self._step(event.now, out)
        return out

    def wakeup_at(self) -> float | None:
        """When a pending recomputation is due (the runtime wakes us then), if any."""
        if not self.elected or self._dirty_since is None:
            return None
        debounce = self.config.debounce_s
        due = min(self._dirty_since + debounce, self._first_dirty + 4 * debounce)
        if self._joining and not self._left:
            joiner = next(iter(self._joining.values()))  # waiting for a joiner's first edges
            due = max(due, min(joiner, self._first_dirty + self.config.join_grace_s))
        return due

    # -- edges ------------------------------------------------------------------------------
    def _on_edges(self, message: Edges, now: float, out: list[Publish | LogLine]) -> None:
        """Take a robot's edges if they supersede the held ones (module docstring)."""
        robot = message.robot
        held = self.edges.get(robot)
        if (
            held is not None
            and message.seq < held.seq
            and not _elapsed(now, self._edges_at[robot], self.config.edges_stale_s)
        ):
            return  # older than what we hold, and what we hold is fresh
        first = held is None
        previous_at = self._edges_at.get(robot)
        self.edges[robot] = message
        self._edges_at[robot] = now
        if robot in self.live_robots:
            self._learn_followed(message.term, now)
            if self._joining.pop(robot, None) is not None:
                self._update_members(out)
        if robot not in self.live_robots:
            self._on_tokenless_edges(robot, previous_at, now, out)
            return
        if first and len(self.live_robots) > MAX_ROBOTS:
            self._update_members(out)
        self._check(now, robot)

    def _on_tokenless_edges(
        self, robot: str, previous_at: float | None, now: float, out: list[Publish | LogLine]
    ) -> None:
        """Edges of a robot without a token: kept, and counted live once they keep coming."""
        since, heard = self._tokenless.pop(robot, (now, 0))
        if previous_at is None or _elapsed(now, previous_at, self.config.edges_stale_s):
            since, heard = now, 0  # a new run of messages
        heard = min(heard + 1, TOKENLESS_LIVE_MESSAGES)
        self._tokenless[robot] = (since, heard)
        evicted = False
        while len(self._tokenless) > MAX_TOKENLESS_EDGES:
            stalest = next(iter(self._tokenless))
            evicted |= stalest in self._edge_live
            self._forget_edges(stalest)
        if evicted:
            self._left = True
            self._update_members(out)
            self._check(now)
        if robot in self._edge_live:
            self._check(now, robot)
            return
        wait = self.config.tokenless_live_s
        if wait <= 0 or heard < TOKENLESS_LIVE_MESSAGES or not now - since >= wait:
            return  # not a member (yet): nothing to recompute
        self._edge_live.add(robot)
        out.append(
            LogLine(
                "warning",
                f"robot {robot}: its edges have kept coming for {now - since:.1f} s but its "
                "liveliness token was never reported; counting it live from its edges",
            )
        )
        self._update_members(out)
        self._check(now, robot)

    def _expire_edge_live(self, now: float, out: list[Publish | LogLine]) -> None:
        """Robots counted from their edges are gone once those stop for ``edges_stale_s``."""
        stale = self.config.edges_stale_s
        gone = [r for r in self._edge_live if _elapsed(now, self._edges_at[r], stale)]
        for robot in gone:
            self._forget_edges(robot)
            out.append(
                LogLine(
                    "info",
                    f"robot {robot} (counted from its edges) sent none for {stale:g} s: gone",
                )
            )
        if gone:
            self._left = True
            self._update_members(out)
            self._check(now)

    @property
    def counted_from_edges(self) -> frozenset[str]:
        """Robots counted live from their edges alone (their token never reported to us)."""
        return frozenset(self._edge_live)

    def _forget_edges(self, robot: str) -> None:
        self.edges.pop(robot, None)
        self._edges_at.pop(robot, None)
        self._tokenless.pop(robot, None)
        self._edge_live.discard(robot)

    def _on_robots(self, live: frozenset[str], now: float, out: list[Publish | LogLine]) -> None:
        # What a robot said is scoped to its liveliness session: forgotten when its token goes.
        for gone in self.live_robots - live:
            self._forget_edges(gone)
            self._joining.pop(gone, None)
            self._left = True
        for joined in live - self.live_robots:
            self._tokenless.pop(joined, None)  # its edges (if any) are a member's now
            self._edge_live.discard(joined)  # if counted from its edges: its token is in at last
            if joined not in self.edges and self.config.join_grace_s > 0:
                self._joining[joined] = now + self.config.join_grace_s
            elif joined in self.edges:
                self._learn_followed(self.edges[joined].term, now)
        self.live_robots = live
        self._update_members(out)
        self._check(now)

    def _update_members(self, out: list[Publish | LogLine]) -> None:
        """The live robots considered: all of them, or the first :data:`MAX_ROBOTS`.

        Beyond the largest team a control graph can describe, robots whose edges we hold (every
        running agent sends them) come first, then the lowest ids.
        """
        live = (self.live_robots | self._edge_live) - self._joining.keys()
        if len(live) <= MAX_ROBOTS:
            self._members = live
            self._too_many_logged = False
            return
        ranked = sorted(live, key=lambda robot: (robot not in self.edges, natural_key(robot)))
        self._members = frozenset(ranked[:MAX_ROBOTS])
        if not self._too_many_logged:
            self._too_many_logged = True
            out.append(
                LogLine(
                    "error",
                    f"{len(live)} live robots, more than a control graph can hold "
                    f"({MAX_ROBOTS}): considering {MAX_ROBOTS} of them, those sending edges first",
                )
            )

    # -- epochs -----------------------------------------------------------------------------
    def _on_graph(self, message: ControlGraphMessage, now: float) -> None:
        """An announcement from anyone: learn its fence if its sender is live (docstring).

        One of an implausible term (:func:`~protocol.election.plausible_term`) is a forgery and
        is ignored, whoever it names: taken, it would exhaust the term space for good.
        """
        if not plausible_term(message.term, now):
            self.implausible_graphs += 1
            return
        sender = message.coordinator
        fence = (message.term, message.epoch)
        if sender == self.config.candidate_id:
            self.max_term = max(self.max_term, message.term)
            self.max_epoch = max(self.max_epoch, message.epoch)
            current = self.current
            if (
                self.elected
                and current is not None
                and fence >= current.version
                and message != current
            ):
                # In our name, but not what we sent: followers may take it, so outbid it now.
                self._force_epoch = True
                self._mark(now)
        elif sender in self.live_candidates:
            self._learn(*fence, now)
        else:
            kept = self._pending_epochs.get(sender)
            self._pending_epochs[sender] = fence if kept is None else max(kept, fence)
            self._pending_epochs.move_to_end(sender)
            while len(self._pending_epochs) > MAX_PENDING:
                self._pending_epochs.popitem(last=False)

    def _learn(self, term: int, epoch: int, now: float) -> None:
        """A live peer's ``(term, epoch)`` counts: outbid it if it reaches our fence."""
        self.max_term = max(self.max_term, term)
        self.max_epoch = max(self.max_epoch, epoch)
        if self.current is not None and self.elected and (term, epoch) >= self.current.version:
            # Someone else announced at least our fence (a split healed), or robots follow a
            # newer term than ours: outbid it.
            self._force_epoch = True
            self._mark(now)

    def _learn_followed(self, term: int, now: float) -> None:
        """The term a live robot's edges say it follows, unless it is implausibly far ahead.

        Only a graph can make a robot follow a term, and graphs are learned directly; a hint
        more than :data:`~protocol.election.MAX_TERM_AHEAD_MS` ahead of our clock is a forgery
        (edges are easy to forge without access control), and taking it would exhaust the term
        space for good.
        """
        if plausible_term(term, now):
            self._learn(term, 0, now)

    def _next_version(self, now: float) -> tuple[int, int] | None:
        """The ``(term, epoch)`` of our next announcement, or ``None`` if none is left."""
        epoch = max(self.max_epoch, self.current.epoch if self.current is not None else 0) + 1
        if self.current is not None and self.term >= self.max_term and epoch <= MAX_EPOCH:
            return self.term, epoch
        # A new reign, a newer term seen, or the epochs used up: a new term.
        claim = max(self.max_term + 1, int(now * 1000) if math.isfinite(now) else 0)
        if claim > MAX_TERM:
            return None
        return claim, epoch if epoch <= MAX_EPOCH else 1

    # -- election ---------------------------------------------------------------------------
    def _elect(self, now: float, out: list[Publish | LogLine]) -> None:
        live = set(self.live_candidates) | {self.config.candidate_id}
        elected = self.ready and elected_coordinator(live) == self.config.candidate_id
        if elected and not self.elected:
            out.append(
                LogLine(
                    "info",
                    f"elected coordinator (a new term after term {self.max_term}, "
                    f"epoch {self.max_epoch})",
                )
            )
            self.elected = True
            self.current = None
            self.snapshot = None
            self._structure = None
            self._dirty_since = None  # a mark left from an earlier term must not cut the debounce
            self._mark(now)
        elif not elected and self.elected:
            out.append(LogLine("info", f"stepping down for {elected_coordinator(live)}"))
            self.elected = False
            self.snapshot = None
            self._dirty_since = None

    # -- change detection -------------------------------------------------------------------
    def _valid_edges(self, only: str | None = None) -> Iterable[tuple[str, str, str, str, Edges]]:
        members = self._members
        robots = sorted(members) if only is None else [only]
        for robot in robots:
            if robot not in members:
                continue
            message = self.edges.get(robot)
            if message is None:
                continue
            for edge in message.edges:
                if edge.target_kind == "landmark" or edge.target in members:
                    yield robot, edge.target, edge.config, edge.target_kind, message

    def _monitoring_edges(self, only: str | None = None) -> Iterable[tuple[str, MonitoringEdge]]:
        """Each valid edge (of robot ``only`` if given) as a G_K edge, with its target's kind."""
        first: dict[tuple[str, str], EdgeReport] = {}
        held: Edges | None = None
        for robot, target, config, kind, message in self._valid_edges(only):
            if message is not held:  # the first report of each pair, in one pass per message
                held, first = message, {}
                for edge in message.edges:
                    first.setdefault((edge.target, edge.config), edge)
            edge = first[(target, config)]
            yield kind, MonitoringEdge(robot, target, config, edge.error, edge.cost)

    def _check(self, now: float, sender: str | None = None) -> None:
        """Mark a recomputation if connectivity or a folded weight changed.

        Connectivity is checked over the whole team; drift only over the edges of ``sender``
        (the robot whose edges just arrived), the only ones that can have moved.
        """
        self._update_structure(sender)
        if not self.elected:
            return
        if self._structure_changed() or (sender is not None and self._sender_drifted(sender)):
            self._mark(now)

    def _pairs(self, robot: str) -> frozenset[tuple[str, str]]:
        """``robot``'s valid ``(target, config)`` pairs among the current members."""
        members = self._members
        message = self.edges.get(robot)
        if message is None or robot not in members:
            return frozenset()
        return frozenset(
            (e.target, e.config)
            for e in message.edges
            if e.target_kind == "landmark" or e.target in members
        )

    def _update_structure(self, sender: str | None = None) -> None:
        """Keep the valid pairs per robot: only ``sender``'s, unless the members changed.

        The structure of the team (its members and every valid edge) is then compared with the
        one of the last recomputation through the set of robots whose pairs differ from it, in
        O(one robot's edges) per edges message instead of O(every edge of the team).
        """
        if sender is None or self._pairs_members is not self._members:
            self._pairs_members = self._members
            self._pairs_of = {r: p for r in self._members if (p := self._pairs(r))}
            snapshot = self._structure[1] if self._structure is not None else {}
            self._differs = {
                r
                for r in self._pairs_of.keys() | snapshot.keys()
                if self._pairs_of.get(r) != snapshot.get(r)
            }
            return
        pairs = self._pairs(sender)
        if pairs:
            self._pairs_of[sender] = pairs
        else:
            self._pairs_of.pop(sender, None)
        held = self._structure[1].get(sender) if self._structure is not None else None
        if pairs == (held or frozenset()):
            self._differs.discard(sender)
        else:
            self._differs.add(sender)

    def _structure_changed(self) -> bool:
        """Whether the members or any valid edge differ from the last recomputation's."""
        if self._structure is None:
            return True
        members = self._structure[0]
        return bool(self._differs) or (members is not self._members and members != self._members)

    def _mark(self, now: float) -> None:
        """Trailing debounce: recompute once changes stop for ``debounce_s`` (at most 4x later)."""
        if self._dirty_since is None:
            self._first_dirty = now
        self._dirty_since = now

    def _current_weights(self, only: str | None = None) -> _Weights:
        """Folded weights (:func:`edge_weights`) of the valid edges, of robot ``only`` if given.

        ``None`` for an edge that cannot be folded: it lacks the objective's cost factor, or its
        weight is negative, infinite or NaN (shortest paths need non-negative finite weights).
        """
        weights: _Weights = {}
        for _, edge in self._monitoring_edges(only):
            try:
                folded = edge_weights(edge, self.config.objective, self.config.policy)
            except FoldError:
                folded = None
            if folded is not None and not all(0.0 <= w < math.inf for w in folded):
                folded = None  # NaN fails the comparison too
            if folded is not None and not self._within_bounds(edge):
                folded = None  # beyond a bound (thesis 3.3): crossing one counts as drift
            weights[edge.key] = folded
        return weights

    def _within_bounds(self, edge: MonitoringEdge) -> bool:
        """Whether ``edge`` is within every per-edge bound of the configuration."""
        bounds = self.config.bounds
        if not bounds:
            return True
        try:
            return within_bounds(edge, bounds, self.config.policy)
        except FoldError:
            return False

    def _sender_drifted(self, robot: str) -> bool:
        """:meth:`_drifted` of ``robot``'s edges (the sender's), without building G_K edges.

        Under the neutral policy without bounds and the ``error`` or ``hops`` objective (the
        default), an edge's folded error is the exact sum of its error components' means
        (:func:`~coordinator.folding.edge_weights`; ``math.fsum`` is exact, so the order of the
        components does not matter), computed here from the report itself and compared as it
        is computed. Any other configuration takes the general rule. Every heartbeat of every
        robot comes through here (``tests/unit/test_ingest_drift.py``: the same verdicts).
        """
        if not self._inline_fold:
            return self._drifted(self._current_weights(robot))
        members = self._members
        message = self.edges.get(robot)
        if message is None or robot not in members:
            return False
        bands = self._drift_bands
        hops = self.config.objective.kind == "hops"
        fsum, inf = math.fsum, math.inf
        for edge in message.edges:
            if edge.target_kind != "landmark" and edge.target not in members:
                continue
            old = bands.get((robot, edge.target, edge.config), _UNSEEN)
            if old is _UNSEEN:
                continue  # new since the last recomputation: a change of structure, not drift
            error = edge.error
            total = fsum([component.mean() for component in error.values()]) if error else -1.0
            if not 0.0 <= total < inf:  # no components, negative, infinite or NaN: unfoldable
                if old is not None:
                    return True
                continue
            if old is None:
                return True
            # _drifted's comparisons, term by term (its tolerances computed at the recomputation):
            # the new weight and tiebreak are (1, total) for hops, else (total, 0).
            weight, weight_tolerance, tiebreak, tiebreak_tolerance = old
            if hops:
                if (
                    abs(1.0 - weight) > weight_tolerance
                    or abs(total - tiebreak) > tiebreak_tolerance
                ):
                    return True
            elif abs(total - weight) > weight_tolerance or abs(tiebreak) > tiebreak_tolerance:
                return True
        return False

    def _drifted(self, weights: _Weights) -> bool:
        """Whether an edge's weight drifted since the last recomputation.

        Drift: its folded weight or tiebreak moved by more than ``drift_threshold`` (relative),
        or it became foldable or stopped being so.
        """
        threshold = self.config.drift_threshold
        for key, new in weights.items():
            if key not in self._weights:
                continue
            old = self._weights[key]
            if old is None or new is None:
                if old is not new:
                    return True
                continue
            for before, after in zip(old, new, strict=True):
                if abs(after - before) > threshold * max(abs(before), 1e-9):
                    return True
        return False

    # -- computing and announcing -----------------------------------------------------------
    def _step(self, now: float, out: list[Publish | LogLine]) -> None:
        if self._edge_live:
            self._expire_edge_live(now, out)
        if self._joining:
            # Joiners whose grace ran out count without edges (a clock step back ends it too).
            # In insertion order, which is deadline order on a monotonic clock: O(expired).
            expired = []
            for robot, until in self._joining.items():
                if not (now >= until or until - now > self.config.join_grace_s):
                    break
                expired.append(robot)
            for robot in expired:
                del self._joining[robot]
            if expired:
                self._update_members(out)
                self._check(now)
        if not self.elected:
            return
        debounce = self.config.debounce_s
        if (
            self._dirty_since is not None
            and (
                not self._joining
                or self._left
                # Never more than the grace: a trickle of new tokens must not hold it forever.
                or _elapsed(now, self._first_dirty, self.config.join_grace_s)
            )
            and (
                _elapsed(now, self._dirty_since, debounce)
                or _elapsed(now, self._first_dirty, 4 * debounce)
            )
        ):
            self._dirty_since = None
            self._left = False
            self._recompute(now, out)
        if self.current is not None and _elapsed(
            now, self._last_announce, self.config.reannounce_s
        ):
            self._announce(now, out)

    def team_graph(self, weights: _Weights | None = None) -> MonitoringMultigraph:
        """The multigraph of the live robots considered, the landmarks they see, their edges.

        Given ``weights`` (:meth:`_current_weights`), the edges that cannot be folded are left out.
        """
        vertices = {robot: Vertex(robot) for robot in self._members}
        edges = []
        for kind, edge in self._monitoring_edges():
            if weights is not None and weights.get(edge.key) is None:
                continue
            if kind == "landmark" and edge.target not in vertices:
                vertices[edge.target] = Vertex(edge.target, "landmark")
            edges.append(edge)
        return MonitoringMultigraph(vertices.values(), edges)

    def _recompute(self, now: float, out: list[Publish | LogLine]) -> None:
        self._update_structure()
        self._structure = (self._members, dict(self._pairs_of))
        self._differs = set()
        self._weights = self._current_weights()
        self._drift_bands = _drift_bands(self._weights, self.config.drift_threshold)
        if not self._members:
            return
        self.recomputations += 1
        config = self.config
        # One robot's unfoldable edge (a negative error, a missing cost factor) must not stop the
        # team's control graph: it is left out, and said so when the set of those changes.
        beyond = frozenset(
            edge.key for _, edge in self._monitoring_edges(None) if not self._within_bounds(edge)
        )
        left_out = frozenset(
            key for key, weight in self._weights.items() if weight is None and key not in beyond
        )
        if left_out and left_out != self._left_out:
            robot, target, sensor = min(left_out)
            out.append(
                LogLine(
                    "warning",
                    f"{len(left_out)} edge(s) cannot be folded under {config.objective} and "
                    f"{config.policy} (negative, infinite, or without the cost factor) and are "
                    f"left out, e.g. {robot}->{target} ({sensor})",
                )
            )
        self._left_out = left_out
        try:
            graph = fold(
                self.team_graph(self._weights),
                config.objective,
                config.policy,
                bounds=config.bounds,
            )
        except FoldError as err:
            out.append(LogLine("error", f"cannot fold the team's edges: {err}"))
            return
        options = {
            "objective": config.objective,
            "criterion": config.criterion,
            "policy": config.policy,
            "strategy": config.strategy,
        }
        if config.criterion in FUSED_CRITERIA:  # docs/fusion.md, the fused anchor
            options.pop("criterion")
            selection = fused_control_graph(graph, config.criterion, **options)  # type: ignore[arg-type]
            result = selection.control_graph
            note = (
                f"{config.criterion} anchor {result.anchor}"
                + (
                    f" (the path-sum anchor: {selection.path_sum_anchor})"
                    if selection.differs
                    else ""
                )
                + (f"; {selection.note}" if selection.note else "")
            )
            if note != getattr(self, "_fused_note", None):
                self._fused_note = note
                out.append(LogLine("info", note))
        else:
            result = control_graph_from_folded(graph, **options)  # type: ignore[arg-type]
        previous = self.current.anchor if self.current is not None else None
        if (
            config.strategy == "optimal"
            and config.criterion not in FUSED_CRITERIA
            and config.hysteresis > 0  # 0 is Algorithm 1: always GetBestAnchor's choice
            and previous is not None
            and previous != result.anchor
            and previous in graph.ids
        ):
            kept = control_graph_from_folded(graph, anchor=previous, **options)  # type: ignore[arg-type]
            if self._keeps(kept, result):
                result = kept
        self._adopt(result, now, out)

    def _keeps(self, kept: ControlGraph, best: ControlGraph) -> bool:
        """Hysteresis: whether the current anchor is within the margin of the best one."""
        mine, theirs = kept.frames[0], best.frames[0]
        if len(mine.members) < len(theirs.members):
            return False
        if not self.config.objective.accumulating and self.config.criterion == "mean":
            value, best_value = mine.total or 0.0, theirs.total or 0.0
        elif self.config.criterion == "mean":
            value, best_value = mine.mean, theirs.mean
        else:
            value, best_value = mine.max, theirs.max
        return value <= best_value * (1.0 + self.config.hysteresis) + 1e-12

    def _adopt(self, result: ControlGraph, now: float, out: list[Publish | LogLine]) -> None:
        parents = {r: ParentLink(link.parent, link.config) for r, link in result.parents.items()}
        frames = tuple(FrameInfo(f.anchor, f.members) for f in result.frames)
        force, self._force_epoch = self._force_epoch, False
        if (
            not force
            and self.current is not None
            and self.current.anchor == result.anchor
            and dict(self.current.parents) == parents
            and self.current.frames == frames
        ):
            return  # same control graph: no new epoch
        version = self._next_version(now)
        if version is None:
            if not self._exhausted:
                self._exhausted = True
                out.append(
                    LogLine(
                        "error",
                        f"term space exhausted (an announcement of a live candidate, an edges "
                        f"message of a live robot or one in our name reached {MAX_TERM}): "
                        "keeping the current control graph",
                    )
                )
            return
        if version[0] != self.term:
            out.append(LogLine("info", f"term {version[0]} claimed"))
        self.term, epoch = version
        self.max_term, self.max_epoch = max(self.max_term, self.term), max(self.max_epoch, epoch)
        self.result = result
        self.current = ControlGraphMessage(
            term=self.term,
            epoch=epoch,
            coordinator=self.config.candidate_id,
            anchor=result.anchor,
            parents=parents,
            frames=frames,
            members=tuple(result.robots),
            objective=str(self.config.objective)
            + ("" if self.config.objective.accumulating else " (non-accumulating)"),
            criterion=self.config.criterion,
            policy=str(self.config.policy),
            stamp=now,
            strategy=self.config.strategy,
        )
        out.append(
            LogLine(
                "info",
                f"epoch {epoch} (term {self.term}): anchor {result.anchor}, "
                f"{len(result.robots)} robots, "
                f"{len(frames)} frame(s)",
            )
        )
        self._announce(now, out)

    def _announce(self, now: float, out: list[Publish | LogLine]) -> None:
        assert self.current is not None
        if self._encoded is None or self._encoded[0] is not self.current:
            self._encoded = (self.current, encode(self.current))  # re-announcements reuse it
        payload = self._encoded[1]
        self.snapshot = payload
        self._last_announce = now
        out.append(Publish(self._key, payload))
