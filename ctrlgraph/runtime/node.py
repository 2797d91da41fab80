"""The asyncio shell around the sans-IO cores: feeds events in, carries commands out.

:class:`Node` runs, over one :class:`~ctrlgraph.runtime.transport.Transport`, an
:class:`~agent.core.AgentCore` (a robot), a :class:`~coordinator.core.CoordinatorCore` (a
coordinator candidate), or both: every ctrlgraph process on a team's network that takes part in
it is a node (``ctrlgraph agent`` runs both cores, ``ctrlgraph coordinator`` only the second).
It owns every subscription, the liveliness tokens, the queryables, and the timers -- the tick
and the coordinator's debounce wake-ups, both on the one :class:`~ctrlgraph.runtime.clock.Clock`
that also tells the cores the time. It decodes every payload
with :func:`protocol.messages.decode` and checks that the robot id in a body matches its key.
Anything malformed or hostile is a :class:`RemoteProtocolError`: counted per sender in
:attr:`Node.rejections` (:mod:`ctrlgraph.runtime.rejections`: bounded, logged once per sender
and kind of fault, rate-limited) and dropped -- the cores never see it, so their state is
untouched. A payload larger than its topic allows
(:data:`~ctrlgraph.runtime.inbox.TOPIC_MAX_BYTES`) is rejected before it is decoded.

No exception from remote input is fatal: every call into a core, every handler, listener and
publish hook is contained -- an exception is caught, counted in :attr:`NodeStats.faults` per
place and type (bounded), logged once per kind with its traceback (it is a bug of ours), and the
node keeps running.

State keyed by remote ids is bounded: at most :data:`MAX_LIVE` robots and as many coordinator
candidates are taken from liveliness tokens (further tokens are rejections; the cores bound
what they keep of robots without a token themselves). Liveliness changes
that arrive together reach the cores as one membership event, once per turn of the loop (and
before each tick): the cores do not depend on the order of membership and messages -- Zenoh
keeps none across subscriptions -- and a flood alternating tokens with messages must not make
them rebuild the membership for every message. Every
:data:`~ctrlgraph.runtime.rejections.SUMMARY_S` the tick logs one summary line of what was
rejected, dropped or failed since the last one.

Subscriptions go through the transports' bounded inboxes (:mod:`ctrlgraph.runtime.inbox`): the
edges and liveliness inboxes keep the keys of robots holding a token first.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

from agent import core as agent_core
from agent.core import AgentConfig, AgentCore
from coordinator import core as coord_core
from coordinator.core import CoordinatorConfig, CoordinatorCore
from ctrlgraph.runtime.clock import Clock, Timer, WallClock
from ctrlgraph.runtime.inbox import TOPIC_MAX_BYTES, liveliness_policy, topic_policy
from ctrlgraph.runtime.rejections import SUMMARY_S, Faults, LineLimiter, Rejections
from ctrlgraph.runtime.transport import Closeable, Transport
from protocol import keys
from protocol.commands import LogLine, Publish
from protocol.events import CoordinatorsChanged, RobotsChanged, Tick
from protocol.ids import natural_sorted
from protocol.inbound import decode_on_key
from protocol.messages import (
    MAX_ROBOTS,
    ControlGraphMessage,
    Detections,
    Edges,
    Measurements,
    Message,
    Pose,
    RemoteProtocolError,
)

__all__ = ["DEFAULT_TICK_S", "MAX_LIVE", "Node", "NodeStats"]

DEFAULT_TICK_S = 0.1
STARTUP_QUERY_TIMEOUT_S = 0.5
RESYNC_S = 5.0
"""How often a node asks for the live tokens, to take up any its subscription missed."""
PARENT_SILENCE_S = 1.5
EDGES_SILENCE_S = 5.0
"""How long a live robot that sent edges may stay silent (it sends them every second) before a
coordinator candidate subscribes to edges again."""
EDGES_REOPEN_S = 15.0
"""Silent that long (three subscriptions later), the node reopens its Zenoh session."""
"""How long our local anchor may stay silent (while its token is up) before we subscribe again."""
REOPEN_INTERVAL_S = 60.0
"""At most one reopening of the session in this long."""
GRAPH_BEHIND_S = 5.0
"""How long our local anchor's pose may carry a newer graph than ours (its coordinator
re-announces every second) before the node reopens its session."""
MAX_LIVE = MAX_ROBOTS
KNOWN_EDGES = 256
"""Most robots whose latest edges payload is kept to recognise its heartbeat (the most recent)."""
KNOWN_EDGES_MAX_BYTES = 16_384
"""Larger edges payloads are decoded every time (what is kept stays within 4 MiB)."""
"""Most robots (and, separately, coordinator candidates) a node takes from liveliness tokens."""
_SHOWN_NAMES = 10

_T = TypeVar("_T")


def _names(ids: list[str]) -> str:
    """``ids`` for a log line: the first :data:`_SHOWN_NAMES`, then ``...`` if there are more."""
    return ", ".join(ids[:_SHOWN_NAMES]) + (" ..." if len(ids) > _SHOWN_NAMES else "")


@dataclass
class NodeStats:
    """Counters a test or an operator can read."""

    received: collections.Counter[str] = field(default_factory=collections.Counter)
    published: collections.Counter[str] = field(default_factory=collections.Counter)
    faults: collections.Counter[str] = field(default_factory=collections.Counter)
    resubscribed: int = 0  # times our silent local anchor's pose was subscribed to again
    resynced: int = 0  # live tokens a liveliness query found that the subscription missed
    edges_resubscribed: int = 0  # times live robots' silent edges made us subscribe again
    reopened: int = 0  # times they stayed silent and we reopened our session


class Node:
    """One process's participation in a team (see the module docstring)."""

    def __init__(
        self,
        transport: Transport,
        *,
        team: str,
        agent: AgentConfig | None = None,
        coordinator: CoordinatorConfig | None = None,
        clock: Clock | None = None,
        tick_s: float = DEFAULT_TICK_S,
        logger: logging.Logger | None = None,
    ) -> None:
        if agent is None and coordinator is None:
            raise ValueError("a node runs an agent, a coordinator candidate, or both")
        self.transport = transport
        self.team = team
        self.agent = AgentCore(agent) if agent is not None else None
        self.coordinator = CoordinatorCore(coordinator) if coordinator is not None else None
        self.name = agent.robot_id if agent is not None else coordinator.candidate_id  # type: ignore[union-attr]
        self.clock: Clock = clock or WallClock()
        self.tick_s = tick_s
        self.log = logger or logging.getLogger(f"ctrlgraph.node.{self.name}")
        self.stats = NodeStats()
        self.rejections = Rejections(self.log, self.name)
        self.faults = Faults(self.log, self.name)
        self.faults.counts = self.stats.faults
        self._handles: list[Closeable] = []
        self._live_robots: set[str] = set()
        self._live_candidates: set[str] = set()
        self._membership_due: set[str] = set()  # roles whose change the cores have not seen
        self._membership_lines = LineLimiter()
        self._summary_at: float | None = None
        self._dropped_seen = 0
        self._stopped = asyncio.Event()
        self._listeners: list[Callable[[str, Message], None]] = []
        self._publish_hooks: list[Callable[[str, bytes], None]] = []
        self._parent_subscription: tuple[str, Closeable] | None = None
        self._parent_heard_at = 0.0  # when our local anchor's pose last came (or we subscribed)
        self._resync_at: float | None = None
        self._resyncing = False
        # Tokens the subscription reported gone, and when (a query's answer may be older);
        # tokens taken up from a query and not reported by the subscription since.
        self._gone_at: collections.OrderedDict[str, float] = collections.OrderedDict()
        self._edges_subscription: Closeable | None = None
        self._edges_heard: dict[str, float] = {}  # live robot -> its latest edges (our clock)
        # Edges key of a live robot -> its latest payload and what it decoded to: an agent's
        # heartbeat re-sends its last list to the byte, and is not decoded again.
        self._edges_known: collections.OrderedDict[str, tuple[bytes, Edges]] = (
            collections.OrderedDict()
        )
        self._edges_checked_at = -math.inf
        self._edges_resubscribed_at = -math.inf
        self._reopened_at = -math.inf
        self._behind_since: float | None = None  # since when our local anchor is ahead of us
        self._taken_up: set[str] = set()
        self._own_pose: bytes | None = None  # served to a new child's query
        self._tasks: set[asyncio.Task[None]] = set()
        self._wakeup: Timer | None = None
        self._ticker: Timer | None = None

    # -- observers (tests, the up/watch commands) -------------------------------------------
    def add_listener(self, listener: Callable[[str, Message], None]) -> None:
        """Call ``listener(key, message)`` for every valid message this node receives."""
        self._listeners.append(listener)

    def add_publish_hook(self, hook: Callable[[str, bytes], None]) -> None:
        """Call ``hook(key, payload)`` for everything this node publishes."""
        self._publish_hooks.append(hook)

    # -- containment ------------------------------------------------------------------------
    def _contain(self, where: str, call: Callable[..., _T], *args: Any) -> _T | None:
        """``call(*args)``; an exception is counted, logged once per kind, and swallowed."""
        try:
            return call(*args)
        except Exception as err:
            self.faults.count(where, err)
            return None

    def _handler(
        self, where: str, handler: Callable[[str, Any], None]
    ) -> Callable[[str, Any], None]:
        """``handler`` for a transport, contained (see :meth:`_contain`)."""

        def contained(key: str, value: Any) -> None:
            self._contain(where, handler, key, value)

        return contained

    # -- commands -----------------------------------------------------------------------------
    def _carry_out(self, commands: list[Publish | LogLine]) -> None:
        for command in commands:
            if isinstance(command, Publish):
                self._contain("publish", self.transport.publish, command.key, command.payload)
                if command.kind == "pose":
                    self._own_pose = command.payload
                for hook in self._publish_hooks:
                    self._contain("publish hook", hook, command.key, command.payload)
                self.stats.published[command.kind] += 1
            else:
                level = getattr(logging, command.level.upper(), logging.INFO)
                self.log.log(level, "[%s] %s", self.name, command.text)

    def _agent(self, event: agent_core.Event) -> None:
        agent = self.agent
        if agent is not None:
            commands = self._contain(f"agent core ({type(event).__name__})", agent.handle, event)
            self._carry_out(list(commands or ()))
            self._contain("following the local anchor", self._follow_parent)

    def _coordinator(self, event: coord_core.CoordinatorEvent) -> None:
        coordinator = self.coordinator
        if coordinator is not None:
            commands = self._contain(
                f"coordinator core ({type(event).__name__})", coordinator.handle, event
            )
            self._carry_out(list(commands or ()))
            self._contain("coordinator wake-up", self._schedule_wakeup)

    def _both(self, event: Tick | RobotsChanged | CoordinatorsChanged) -> None:
        """Events both cores take: the same object goes to each."""
        self._agent(event)
        self._coordinator(event)

    def _schedule_wakeup(self) -> None:
        """Wake the coordinator exactly when its debounce ends, not at the next tick."""
        assert self.coordinator is not None
        due = self.coordinator.wakeup_at()
        if due is None or self._wakeup is not None:
            return
        self._wakeup = self.clock.call_at(due, self._wake)

    def _wake(self) -> None:
        self._wakeup = None
        self._flush_membership()
        self._coordinator(Tick(self.clock.now()))

    # -- inbound ------------------------------------------------------------------------------
    def _reject(self, key: str, error: Exception) -> None:
        parsed = keys.parse_robot_key(self.team, key)
        sender = parsed[0] if parsed is not None else key.rsplit("/", 1)[-1][:64]
        self.rejections.count(sender, key, error, self.clock.now())

    def _decode(self, key: str, payload: bytes, expected: str) -> Message | None:
        limit = TOPIC_MAX_BYTES[expected]
        if len(payload) > limit:
            error = RemoteProtocolError(
                f"payload: {len(payload)} bytes exceed the {expected} limit of {limit}"
            )
            self._reject(key, error)
            return None
        try:
            message = decode_on_key(self.team, key, payload, expected)
        except RemoteProtocolError as err:
            self._reject(key, err)
            return None
        self._received(key, message, expected)
        return message

    def _received(self, key: str, message: Message, expected: str) -> None:
        """Count a valid message and show it to the listeners."""
        self.stats.received[expected] += 1
        for listener in self._listeners:
            self._contain("listener", listener, key, message)

    def _live_robot_key(self, key: str) -> bool:
        """Whether ``key``'s robot holds a liveliness token (read on transport threads)."""
        parts = key.split("/")
        return len(parts) == 5 and parts[3] in self._live_robots

    def _live_token(self, key: str) -> bool:
        """Whether ``key`` is the token of a robot or candidate we count as live."""
        parts = key.split("/")
        if len(parts) != 5:
            return False
        live = self._live_robots if parts[3] == "robot" else self._live_candidates
        return parts[4] in live

    def _on_detections(self, key: str, payload: bytes) -> None:
        message = self._decode(key, payload, "detections")
        if isinstance(message, Detections):
            self._agent(agent_core.DetectionsReceived(message, self.clock.now()))

    def _on_pose(self, key: str, payload: bytes) -> None:
        message = self._decode(key, payload, "pose")
        if isinstance(message, Pose):
            now = self.clock.now()
            if (
                self._parent_subscription is not None
                and message.robot == self._parent_subscription[0]
            ):
                self._parent_heard_at = now
            self._agent(agent_core.PoseReceived(message, now))

    def _on_measurements(self, key: str, payload: bytes) -> None:
        message = self._decode(key, payload, "measurements")
        if isinstance(message, Measurements):
            self._agent(agent_core.MeasurementsReceived(message, self.clock.now()))

    def _follow_parent(self) -> None:
        """Subscribe to our local anchor's pose only, and ask it for its latest one at once.

        An agent needs one other robot's pose, so it does not take the whole team's pose stream;
        each agent answers queries for its own latest pose, so a new child need not wait for the
        parent's next publication.
        """
        if self.agent is None:
            return
        parent = self.agent.parent_in_graph()
        current = self._parent_subscription[0] if self._parent_subscription else None
        if parent == current:
            return
        self._subscribe_parent(parent)

    def _subscribe_parent(self, parent: str | None) -> None:
        """(Re)subscribe to ``parent``'s pose and query its latest one."""
        if self._parent_subscription is not None:
            self._parent_subscription[1].close()
            self._parent_subscription = None
        if parent is None:
            return
        key = keys.robot_key(self.team, parent, "pose")
        self._parent_heard_at = self.clock.now()
        self._parent_subscription = (
            parent,
            self.transport.subscribe(
                key,
                self._handler("pose handler", self._on_pose),
                lossy=True,
                inbox=topic_policy("pose", f"pose of {parent}"),
            ),
        )
        task = asyncio.get_running_loop().create_task(self._fetch_pose(key))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _fetch_pose(self, key: str) -> None:
        try:
            replies = await self.transport.get(key, timeout_s=STARTUP_QUERY_TIMEOUT_S)
        except (TimeoutError, asyncio.CancelledError):
            return
        except Exception as err:
            self.faults.count("pose query", err)
            return
        for reply_key, payload in replies[:8]:
            if reply_key == key:
                self._contain("pose handler", self._on_pose, reply_key, payload)

    def _subscribe_edges(self) -> None:
        """(Re)subscribe to every robot's edges (coordinator candidates)."""
        previous = self._edges_subscription
        self._edges_subscription = self.transport.subscribe(
            keys.robot_wildcard(self.team, "edges"),
            self._handler("edges handler", self._on_edges),
            lossy=False,
            inbox=topic_policy("edges", prefer=self._live_robot_key),
        )
        if previous is not None:
            previous.close()

    def _on_edges(self, key: str, payload: bytes) -> None:
        known = self._edges_known.get(key)
        if known is not None and known[0] == payload:  # a heartbeat: the same list, to the byte
            message: Message | None = known[1]
            self._received(key, known[1], "edges")
        else:
            message = self._decode(key, payload, "edges")
            if (
                isinstance(message, Edges)
                and message.robot in self._live_robots
                and len(payload) <= KNOWN_EDGES_MAX_BYTES
            ):
                self._edges_known[key] = (payload, message)
                self._edges_known.move_to_end(key)
                while len(self._edges_known) > KNOWN_EDGES:
                    self._edges_known.popitem(last=False)
        if isinstance(message, Edges):
            now = self.clock.now()
            if message.robot in self._live_robots:
                self._edges_heard[message.robot] = now
            self._coordinator(coord_core.EdgesReceived(message, now))

    def _on_graph(self, key: str, payload: bytes) -> None:
        message = self._decode(key, payload, "control_graph")
        if isinstance(message, ControlGraphMessage):
            now = self.clock.now()
            self._coordinator(coord_core.ControlGraphSeen(message, now))
            self._agent(agent_core.ControlGraphReceived(message, now))

    def _on_queried_token(self, key: str, alive: bool) -> None:
        self._on_token(key, alive, queried=True)

    def _on_token(self, key: str, alive: bool, *, queried: bool = False) -> None:
        parsed = keys.parse_alive_key(self.team, key)
        if parsed is None:
            self._reject(key, RemoteProtocolError("liveliness token: not a valid key"))
            return
        if not queried:  # the subscription's word: what a query took up is confirmed or gone
            self._taken_up.discard(key)
            if alive:
                self._gone_at.pop(key, None)
            else:
                self._gone_at[key] = self.clock.now()
                self._gone_at.move_to_end(key)
                while len(self._gone_at) > 2 * MAX_LIVE:
                    self._gone_at.popitem(last=False)
        role, ident = parsed
        live = self._live_robots if role == "robot" else self._live_candidates
        if (ident in live) == alive:
            return
        if alive and len(live) >= MAX_LIVE:
            error = RemoteProtocolError(f"liveliness: more than {MAX_LIVE} {role} tokens")
            self._reject(key, error)
            return
        (live.add if alive else live.discard)(ident)
        if role == "robot" and not alive:
            self._edges_heard.pop(ident, None)
            self._edges_known.pop(keys.robot_key(self.team, ident, "edges"), None)
        if self._membership_lines.allow(self.clock.now()):
            if role == "robot":
                self.log.info("[%s] robot %s %s", self.name, ident, "joined" if alive else "left")
            else:
                shown = natural_sorted(live)
                names = ", ".join(shown[:_SHOWN_NAMES])
                more = f" and {len(shown) - _SHOWN_NAMES} more" if len(shown) > _SHOWN_NAMES else ""
                self.log.info("[%s] coordinator candidates: %s%s", self.name, names or "-", more)
        if not self._membership_due:
            asyncio.get_running_loop().call_soon(self._flush_membership)
        self._membership_due.add(role)

    def _flush_membership(self) -> None:
        """Tell the cores the membership changes they have not seen yet (one event per role)."""
        if not self._membership_due:
            return
        due, self._membership_due = self._membership_due, set()
        now = self.clock.now()
        if "robot" in due:
            self._both(RobotsChanged(frozenset(self._live_robots), now))
        if "coordinator" in due:
            self._both(CoordinatorsChanged(frozenset(self._live_candidates), now))

    # -- lifecycle ----------------------------------------------------------------------------
    async def start(self) -> None:
        """Declare everything, learn the current graph, then start ticking."""
        t, team = self.transport, self.team
        on_token = self._handler("liveliness handler", self._on_token)
        for wildcard in (keys.alive_robot_wildcard(team), keys.alive_coordinator_wildcard(team)):
            policy = liveliness_policy(f"liveliness {wildcard}", prefer=self._live_token)
            self._handles.append(t.watch_liveliness(wildcard, on_token, inbox=policy))
        self._handles.append(
            t.subscribe(
                keys.control_graph_wildcard(team),
                self._handler("control graph handler", self._on_graph),
                lossy=False,
                inbox=topic_policy("control_graph"),
            )
        )
        if self.agent is not None:
            robot = self.agent.robot_id
            self._handles.append(
                t.subscribe(
                    keys.robot_key(team, robot, "detections"),
                    self._handler("detections handler", self._on_detections),
                    lossy=True,
                    inbox=topic_policy("detections"),
                )
            )
            own_pose = keys.robot_key(team, robot, "pose")
            self._handles.append(t.declare_queryable(own_pose, lambda: self._own_pose))
            if self.agent.fusion is not None:  # the fused estimator takes every robot's set
                self._handles.append(
                    t.subscribe(
                        keys.robot_wildcard(team, "measurements"),
                        self._handler("measurements handler", self._on_measurements),
                        lossy=True,
                        inbox=topic_policy("measurements", prefer=self._live_robot_key),
                    )
                )
        if self.coordinator is not None:
            self._subscribe_edges()
            coordinator = self.coordinator
            self._handles.append(
                t.declare_queryable(
                    keys.control_graph_key(team, coordinator.config.candidate_id),
                    lambda: coordinator.snapshot if coordinator.elected else None,
                )
            )
        # Late joiners get the current graph at once; candidates learn the epoch before claiming.
        try:
            replies = await t.get(
                keys.control_graph_wildcard(team), timeout_s=STARTUP_QUERY_TIMEOUT_S
            )
        except TimeoutError:
            replies = []
        except Exception as err:
            self.faults.count("control graph query", err)
            replies = []
        for key, payload in replies[:64]:  # a reply per candidate; more is a flood
            self._contain("control graph handler", self._on_graph, key, payload)
        if self.agent is not None:
            self._handles.append(t.declare_token(keys.alive_robot_key(team, self.agent.robot_id)))
        if self.coordinator is not None:
            self._handles.append(
                t.declare_token(
                    keys.alive_coordinator_key(team, self.coordinator.config.candidate_id)
                )
            )
            self._coordinator(coord_core.StartupDone(self.clock.now()))
        self._summary_at = self.clock.now()
        self._ticker = self.clock.call_at(self.clock.now() + self.tick_s, self._on_tick)
        self.log.info("[%s] started", self.name)

    async def run(self, stop: asyncio.Event | None = None) -> None:
        """Start, then run until ``stop`` is set (or :meth:`stop` is called); then close."""
        await self.start()
        events = [self._stopped] if stop is None else [self._stopped, stop]
        waiters = [asyncio.ensure_future(event.wait()) for event in events]
        try:
            await asyncio.wait(waiters, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for waiter in waiters:
                waiter.cancel()
            await self.close()

    def _on_tick(self) -> None:
        self._ticker = self.clock.call_at(self.clock.now() + self.tick_s, self._on_tick)
        self._contain("tick", self.tick)

    def tick(self) -> None:
        """Let time pass for both cores (the node's timer does this every ``tick_s``)."""
        self._flush_membership()
        now = self.clock.now()
        self._both(Tick(now))
        self._summarise(now)
        self._check_parent(now)
        self._check_edges(now)
        self._check_graph(now)
        self._resync(now)

    # -- anti-entropy: what Zenoh failed to deliver after a link stall ------------------------
    def _check_parent(self, now: float) -> None:
        """Subscribe again when our live local anchor stays silent for :data:`PARENT_SILENCE_S`.

        Measured with stock Zenoh 1.10 (benchmarks/chaos_probe.py ``declare``): a subscriber
        declared while its link stalls is at times never matched, though the publisher goes on.
        """
        if self._parent_subscription is None:
            return
        parent = self._parent_subscription[0]
        silent = now - self._parent_heard_at
        if parent not in self._live_robots or 0.0 <= silent < PARENT_SILENCE_S:
            return
        self.stats.resubscribed += 1
        self.log.info(
            "[%s] nothing from local anchor %s for %.1f s: subscribing to its pose again",
            self.name,
            parent,
            silent,
        )
        self._subscribe_parent(parent)

    def _check_edges(self, now: float) -> None:
        """Subscribe to edges again when live robots that sent them go silent.

        Silent for :data:`EDGES_SILENCE_S` (they send every second), checked every second: the
        Zenoh defect of :meth:`_check_parent` (a coordinator was seen holding a robot's old edges
        for good after link stalls, its graph never recomputed). Still silent after
        :data:`EDGES_REOPEN_S`, our session itself is broken towards them (a chaos run: a
        coordinator resumed after a SIGSTOP heard nothing from two live robots for minutes,
        subscribing again every 5 s, and a restarted robot never heard its graphs): the node
        reopens it, at most every :data:`REOPEN_INTERVAL_S` -- a new Zenoh id, so every peer
        makes its declarations again (peers see our tokens go and come back). So does a robot
        the coordinator core counts from its edges alone (its messages reach us, its token does
        not: the same chaos run, robot 6 never saw robot 1's tokens again and would not follow
        its graphs).
        """
        if self._edges_subscription is None or 0.0 <= now - self._edges_checked_at < 1.0:
            return
        self._edges_checked_at = now
        assert self.coordinator is not None
        tokenless = self.coordinator.counted_from_edges
        if tokenless and not 0.0 <= now - self._reopened_at < REOPEN_INTERVAL_S:
            # Their messages reach us, their tokens do not: our session's view is inconsistent.
            self._reopen(now, sorted(tokenless), "whose tokens we do not see")
            return
        silent = [r for r, at in self._edges_heard.items() if not 0.0 <= now - at < EDGES_SILENCE_S]
        if not silent:
            return
        lost = [r for r in silent if not 0.0 <= now - self._edges_heard[r] < EDGES_REOPEN_S]
        if lost and not 0.0 <= now - self._reopened_at < REOPEN_INTERVAL_S:
            self._reopen(
                now, lost, f"silent for {EDGES_REOPEN_S:.0f} s or more, after subscribing again"
            )
            return
        if 0.0 <= now - self._edges_resubscribed_at < EDGES_SILENCE_S:
            return
        self._edges_resubscribed_at = now
        self.stats.edges_resubscribed += 1
        shown = natural_sorted(silent)
        self.log.info(
            "[%s] no edges from live robot(s) %s for %.0f s or more: subscribing to edges again",
            self.name,
            _names(shown),
            EDGES_SILENCE_S,
        )
        self._subscribe_edges()

    def _check_graph(self, now: float) -> None:
        """Reopen the session when our local anchor stays ahead of our graph.

        Its pose carrying a newer graph than ours for :data:`GRAPH_BEHIND_S`, while the elected
        coordinator re-announces every second, means our session no longer hears that graph or
        that coordinator's token (measured: after a flood of fake tokens, robot 5 of a 6-robot
        team lost coordinator 1's token for good, so it would not follow 1's graphs, and stayed
        stale at epoch 5 while its local anchor was at epoch 9). At most every
        :data:`REOPEN_INTERVAL_S`, as the other reopenings.
        """
        ahead = None if self.agent is None else self.agent.graph_behind_parent(now)
        if ahead is None or self._behind_since is None or now < self._behind_since:
            self._behind_since = None if ahead is None else now
            return
        if now - self._behind_since < GRAPH_BEHIND_S:
            return
        if 0.0 <= now - self._reopened_at < REOPEN_INTERVAL_S:
            return
        assert self.agent is not None and self.agent.graph is not None
        self._behind_since = None
        self._reopen_because(
            now,
            f"local anchor {self.agent.parent_in_graph()} has been at epoch {ahead} and we at "
            f"{self.agent.graph.epoch} for {GRAPH_BEHIND_S:.0f} s or more",
        )

    def _reopen(self, now: float, robots: list[str], why: str) -> None:
        self._reopen_because(now, f"edges of robot(s) {_names(natural_sorted(robots))} {why}")

    def _reopen_because(self, now: float, what: str) -> None:
        self._reopened_at = now
        for robot in self._edges_heard:
            self._edges_heard[robot] = now  # the new session's links need a moment
        self.log.warning("[%s] %s: reopening the Zenoh session", self.name, what)
        task = asyncio.get_running_loop().create_task(self._reopen_session())
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _reopen_session(self) -> None:
        try:
            await self.transport.reopen()
            self.stats.reopened += 1
        except asyncio.CancelledError:
            raise
        except Exception as err:
            self.faults.count("reopening the session", err)

    def _resync(self, now: float) -> None:
        """Every :data:`RESYNC_S`, take up the live tokens our liveliness subscription missed.

        Measured with stock Zenoh 1.10 (benchmarks/chaos_probe.py ``resume``): after a peer is
        resumed past its lease, others at times never see its re-declared token. Tokens that
        went are still learned only from the subscription (a query answered on a stalled link
        would look like a departure) -- except for tokens a query took up and the subscription
        never reported: they go when a later query no longer finds them. A token the
        subscription reported gone since :data:`RESYNC_S` before the query is not taken up (the
        answer may predate the departure; taken up, it would never go).
        """
        if self._resync_at is None or self._resync_at - now > RESYNC_S:
            self._resync_at = now + RESYNC_S  # the first tick, or our clock stepped back
            return
        if now < self._resync_at or self._resyncing:
            return
        self._resync_at = now + RESYNC_S
        self._resyncing = True
        task = asyncio.get_running_loop().create_task(self._resync_tokens())
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _resync_tokens(self) -> None:
        asked_at = self.clock.now()
        try:
            found: list[str] = []
            for wildcard in (
                keys.alive_robot_wildcard(self.team),
                keys.alive_coordinator_wildcard(self.team),
            ):
                found += await self.transport.live_tokens(wildcard, timeout_s=1.0)
        except (TimeoutError, asyncio.CancelledError):
            return
        except Exception as err:
            self.faults.count("liveliness query", err)
            return
        finally:
            self._resyncing = False
        found = found[: 2 * MAX_LIVE]
        missed = [
            key
            for key in found
            if not self._live_token(key)
            and not self._gone_at.get(key, -math.inf) >= asked_at - RESYNC_S
        ]
        vanished = sorted(self._taken_up - set(found))
        if vanished:
            self.log.info(
                "[%s] %d token(s) taken up from an earlier query are gone: %s",
                self.name,
                len(vanished),
                ", ".join(vanished[:_SHOWN_NAMES]),
            )
        for key in vanished:
            self._taken_up.discard(key)
            self._contain("liveliness handler", self._on_queried_token, key, False)
        if missed:
            self.stats.resynced += len(missed)
            self.log.info(
                "[%s] %d live token(s) our liveliness subscription missed, taken up: %s",
                self.name,
                len(missed),
                ", ".join(missed[:_SHOWN_NAMES]),
            )
        for key in missed:
            self._taken_up.add(key)
            self._contain("liveliness handler", self._on_queried_token, key, True)

    def _summarise(self, now: float) -> None:
        """Every :data:`SUMMARY_S`, one line of what was rejected, dropped or failed."""
        if self._summary_at is None:
            self._summary_at = now
        if now - self._summary_at < SUMMARY_S:
            return
        self._summary_at = now
        lines = [self.rejections.summary(), self.faults.summary()]
        dropped = getattr(self.transport, "dropped", None) or {}
        counted = {k: n for k, n in dropped.items() if not k.endswith(": superseded")}
        total = sum(counted.values())
        if total > self._dropped_seen:
            most = sorted(counted.items(), key=lambda item: -item[1])[:5]
            shown = ", ".join(f"{k} x{n}" for k, n in most)
            lines.append(
                f"dropped {total - self._dropped_seen} sample(s) on receipt since the last "
                f"summary ({total} in all; {shown})"
            )
            self._dropped_seen = total
        suppressed = self._membership_lines.take_suppressed()
        if suppressed:
            lines.append(f"{suppressed} membership change line(s) not logged")
        for line in lines:
            if line is not None:
                self.log.warning("[%s] %s", self.name, line)

    def stop(self) -> None:
        """Ask :meth:`run` to return."""
        self._stopped.set()

    async def close(self) -> None:
        """Undeclare everything (tokens first, so peers see us leave at once)."""
        for timer in (self._wakeup, self._ticker):
            if timer is not None:
                timer.cancel()
        self._wakeup = self._ticker = None
        for task in list(self._tasks):
            task.cancel()
        if self._parent_subscription is not None:
            self._parent_subscription[1].close()
            self._parent_subscription = None
        if self._edges_subscription is not None:
            self._edges_subscription.close()
            self._edges_subscription = None
        for handle in reversed(self._handles):
            handle.close()
        self._handles.clear()
