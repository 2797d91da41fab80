"""A read-only view of a running team: what ``ctrlgraph up`` prints and ``ctrlgraph watch`` shows.

:class:`TeamView` is pure state (fed decoded messages and liveliness changes);
:class:`TeamObserver` subscribes a transport to everything a team says and keeps a view up to
date, calling ``on_change(text)`` for membership, coordinator, anchor and epoch changes.

Like a node (:mod:`ctrlgraph.runtime.node`), an observer survives anything a peer sends: what it
keeps per remote id is bounded (:data:`MAX_ROBOTS` live robots, as many candidates, and per-robot
tables that keep live robots first), payloads are size-checked per topic before decoding, every
handler and callback is contained (counted, logged once per kind), and :meth:`TeamObserver.tick`
logs a summary line of what was rejected at most every
:data:`~ctrlgraph.runtime.rejections.SUMMARY_S`.

**Self-healing.** After link stalls, Zenoh 1.10 at times leaves a session that never again hears
a peer's token or samples although the rest of the team does (docs/operations.md, "Lossy
links"). :meth:`TeamObserver.tick` therefore checks two symptoms of that and, seeing one, has
the transport reopen its session (:meth:`~ctrlgraph.runtime.transport.Transport.reopen`; at most
every :data:`REOPEN_INTERVAL_S`, logged): the elected coordinator, which re-announces every
second, unheard for :data:`GRAPH_SILENCE_S` while robots are live; or a member of its current
graph whose token we have not seen for :data:`MISSING_MEMBER_S`.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

from ctrlgraph.runtime.clock import Clock, WallClock
from ctrlgraph.runtime.inbox import TOPIC_MAX_BYTES, liveliness_policy, topic_policy
from ctrlgraph.runtime.rejections import Faults, LineLimiter, Rejections
from ctrlgraph.runtime.transport import Closeable, Transport
from protocol import keys
from protocol.election import GraphFollower
from protocol.ids import natural_sorted
from protocol.inbound import decode_on_key
from protocol.messages import ControlGraphMessage, Edges, Message, Pose, RemoteProtocolError

__all__ = [
    "GRAPH_SILENCE_S",
    "MAX_ROBOTS",
    "MISSING_MEMBER_S",
    "REOPEN_INTERVAL_S",
    "TeamObserver",
    "TeamView",
]

# At most this many live robots (and candidates) are taken from liveliness tokens, and per-robot
# state of robots that hold no liveliness token is kept for at most this many.
MAX_ROBOTS = 4096
_T = TypeVar("_T")

GRAPH_SILENCE_S = 4.0
"""The elected coordinator unheard this long (four re-announcements) while robots are live: the
session is reopened."""
MISSING_MEMBER_S = 10.0
"""A member of the current graph without a token in our view this long: the session is reopened."""
REOPEN_INTERVAL_S = 15.0
"""At most one reopening in this long."""

log = logging.getLogger("ctrlgraph.observer")


@dataclass
class TeamView:
    """What an observer knows about a team."""

    robots: set[str] = field(default_factory=set)
    poses: dict[str, Pose] = field(default_factory=dict)
    edges: dict[str, Edges] = field(default_factory=dict)
    # The agents' own acceptance rule (protocol.election), so a view never disagrees with them.
    follower: GraphFollower = field(default_factory=GraphFollower)

    @property
    def graph(self) -> ControlGraphMessage | None:
        """The control graph the team follows."""
        return self.follower.current

    @property
    def candidates(self) -> frozenset[str]:
        """The live coordinator candidates."""
        return self.follower.live_candidates

    @property
    def coordinator(self) -> str | None:
        """The elected coordinator (lowest live candidate id)."""
        return self.follower.coordinator

    def table(self) -> str:
        """A plain-text summary: coordinator, anchor, epoch, then one line per robot."""
        graph = self.graph
        lines = [
            f"robots {len(self.robots)} | coordinator {self.coordinator or '-'} | "
            f"anchor {graph.anchor if graph else '-'} | epoch {graph.epoch if graph else '-'}"
            + (f" (term {graph.term}) | {len(graph.members)} members" if graph else "")
        ]
        for robot in natural_sorted(self.robots | set(self.poses)):
            pose = self.poses.get(robot)
            link = graph.parents.get(robot) if graph else None
            where = "-"
            if pose is not None and pose.position is not None:
                where = "(" + ", ".join(f"{x:+.3f}" for x in pose.position) + ")"
                if pose.covariance is not None:
                    sigma = max(pose.covariance[k][k] for k in range(len(pose.covariance))) ** 0.5
                    where += f" ±{sigma:.3f} m"
            state = pose.state if pose else "?"
            frame = (pose.frame if pose else None) or "-"
            hops = pose.hops if pose else "-"
            alive = "alive" if robot in self.robots else "gone"
            parent = link.parent if link else "-"
            if pose is not None and graph is not None and pose.version != graph.version:
                where += f" in epoch {pose.epoch} (term {pose.term})"  # not the graph shown
            lines.append(
                f"  {robot:<8} {alive:<6} {state:<8} frame {frame:<6} parent {parent:<6} "
                f"hops {hops!s:<3} {where}"
            )
        return "\n".join(lines)


class TeamObserver:
    """Subscribe to a team and keep a :class:`TeamView` (see the module docstring)."""

    def __init__(
        self,
        transport: Transport,
        team: str,
        *,
        on_change: Callable[[str], None] | None = None,
        on_message: Callable[[str, Message], None] | None = None,
        clock: Clock | None = None,
    ) -> None:
        self.transport = transport
        self.team = team
        self.view = TeamView()
        self.on_change = on_change or (lambda text: None)
        self.on_message = on_message
        self.clock: Clock = clock or WallClock()
        self.rejections = Rejections(log, f"observer {team}")
        self.faults = Faults(log, f"observer {team}")
        self._handles: list[Closeable] = []
        self._candidates: set[str] = set()
        self._candidates_due = False
        self._membership_lines = LineLimiter()
        self._coordinator_since = self.clock.now()  # when the elected coordinator became it
        self._graph_heard_at = -math.inf  # the elected coordinator's latest announcement
        self._missing_since: dict[str, float] = {}  # members without a token in our view
        self._reopen_at = -math.inf
        self._reopening: asyncio.Task[None] | None = None
        self.reopened = 0

    def _contained(self, where: str, call: Callable[..., object]) -> Callable[..., None]:
        def contained(*args: Any) -> None:
            try:
                call(*args)
            except Exception as err:
                self.faults.count(where, err)

        return contained

    def _live_robot_key(self, key: str) -> bool:
        parts = key.split("/")
        return len(parts) == 5 and parts[3] in self.view.robots

    def _live_token(self, key: str) -> bool:
        parts = key.split("/")
        if len(parts) != 5:
            return False
        live = self.view.robots if parts[3] == "robot" else self._candidates
        return parts[4] in live

    def start(self) -> None:
        """Declare the subscriptions."""
        t, team = self.transport, self.team
        token = self._contained("liveliness handler", self._token)
        robots, candidates = keys.alive_robot_wildcard(team), keys.alive_coordinator_wildcard(team)
        self._handles += [
            t.watch_liveliness(
                robots, token, inbox=liveliness_policy(robots, prefer=self._live_token)
            ),
            t.watch_liveliness(
                candidates, token, inbox=liveliness_policy(candidates, prefer=self._live_token)
            ),
            t.subscribe(
                keys.control_graph_wildcard(team),
                self._contained("control graph handler", self._graph),
                lossy=False,
                inbox=topic_policy("control_graph"),
            ),
            t.subscribe(
                keys.robot_wildcard(team, "pose"),
                self._contained("pose handler", self._pose),
                lossy=True,
                inbox=topic_policy("pose", prefer=self._live_robot_key),
            ),
            t.subscribe(
                keys.robot_wildcard(team, "edges"),
                self._contained("edges handler", self._edges),
                lossy=False,
                inbox=topic_policy("edges", prefer=self._live_robot_key),
            ),
        ]

    async def fetch_current(self) -> None:
        """Ask the coordinator for the current graph (late joiners)."""
        try:
            replies = await self.transport.get(
                keys.control_graph_wildcard(self.team), timeout_s=0.5
            )
        except TimeoutError:
            return
        except Exception as err:
            self.faults.count("control graph query", err)
            return
        graph = self._contained("control graph handler", self._graph)
        for key, payload in replies[:64]:
            graph(key, payload)

    def tick(self) -> None:
        """Log a summary of what was rejected or failed, at most every ``SUMMARY_S``.

        Also heals a session that stopped hearing part of the team (module docstring).
        """
        self._flush_candidates()
        self._check_session(self.clock.now())
        hidden = self._membership_lines.take_suppressed()
        if hidden:
            self._changed(f"{hidden} more robot(s) joined or left ({len(self.view.robots)} alive)")
        line = self.rejections.due_summary(self.clock.now())
        if line is not None:
            log.warning("[observer %s] %s", self.team, line)
        faults = self.faults.summary()
        if faults is not None:
            log.warning("[observer %s] %s", self.team, faults)

    def _check_session(self, now: float) -> None:
        """Reopen the session on a symptom of lost declarations (module docstring)."""
        view, reason = self.view, None
        coordinator, graph = view.coordinator, view.graph
        heard = max(self._graph_heard_at, self._coordinator_since)
        if coordinator is not None and view.robots and now - heard > GRAPH_SILENCE_S:
            reason = (
                f"nothing from the elected coordinator {coordinator} for {now - heard:.1f} s "
                "(it re-announces every second)"
            )
        elif graph is not None and graph.coordinator == coordinator:
            missing = {m for m in graph.members if m not in view.robots}
            for robot in list(self._missing_since):
                if robot not in missing:
                    del self._missing_since[robot]
            for robot in missing:
                self._missing_since.setdefault(robot, now)
            if self._missing_since:
                robot, since = min(self._missing_since.items(), key=lambda item: item[1])
                if now - since > MISSING_MEMBER_S:
                    reason = (
                        f"robot {robot} is in coordinator {coordinator}'s graph, but its token "
                        f"has not been seen here for {now - since:.1f} s"
                    )
        else:
            self._missing_since.clear()
        if reason is None or self._reopening is not None:
            return
        if 0.0 <= now - self._reopen_at < REOPEN_INTERVAL_S:
            return
        self._reopen_at = now
        log.warning("[observer %s] %s: reopening the Zenoh session", self.team, reason)
        self._reopening = asyncio.get_running_loop().create_task(self._reopen())

    async def _reopen(self) -> None:
        try:
            await self.transport.reopen()
            self.reopened += 1
            now = self.clock.now()
            self._coordinator_since, self._graph_heard_at = now, -math.inf
            self._missing_since.clear()
            await self.fetch_current()
        except Exception as err:
            self.faults.count("reopening the session", err)
        finally:
            self._reopening = None

    def close(self) -> None:
        """Undeclare everything."""
        if self._reopening is not None:
            self._reopening.cancel()
        for handle in reversed(self._handles):
            handle.close()
        self._handles.clear()

    def _reject(self, key: str, kind: str, error: Exception) -> None:
        parsed = keys.parse_robot_key(self.team, key)
        sender = parsed[0] if parsed is not None else kind
        self.rejections.count(sender, key, error, self.clock.now())

    def _decode(self, key: str, payload: bytes, kind: str) -> Message | None:
        limit = TOPIC_MAX_BYTES[kind]
        if len(payload) > limit:
            error = RemoteProtocolError(
                f"payload: {len(payload)} bytes exceed the {kind} limit of {limit}"
            )
            self._reject(key, kind, error)
            return None
        try:
            message = decode_on_key(self.team, key, payload, kind)
        except RemoteProtocolError as err:
            self._reject(key, kind, err)
            return None
        if self.on_message is not None:
            try:
                self.on_message(key, message)
            except Exception as err:
                self.faults.count("on_message", err)
        return message

    def _changed(self, text: str) -> None:
        try:
            self.on_change(text)
        except Exception as err:
            self.faults.count("on_change", err)

    def _token(self, key: str, alive: bool) -> None:
        parsed = keys.parse_alive_key(self.team, key)
        if parsed is None:
            return
        role, ident = parsed
        view = self.view
        live = view.robots if role == "robot" else self._candidates
        if (ident in live) == alive:
            return
        if alive and len(live) >= MAX_ROBOTS:
            error = RemoteProtocolError(f"liveliness: more than {MAX_ROBOTS} {role} tokens")
            self.rejections.count(ident, key, error, self.clock.now())
            return
        (live.add if alive else live.discard)(ident)
        if role == "robot":
            if self._membership_lines.allow(self.clock.now()):
                what = "joined" if alive else "left"
                self._changed(f"robot {ident} {what} ({len(view.robots)} alive)")
            return
        # Candidates that change together are one election (an election looks at all of them).
        if not self._candidates_due:
            self._candidates_due = True
            asyncio.get_running_loop().call_soon(self._flush_candidates)

    def _flush_candidates(self) -> None:
        if not self._candidates_due:
            return
        self._candidates_due = False
        view = self.view
        before, previous = view.coordinator, view.graph
        took_up = view.follower.candidates_changed(frozenset(self._candidates))
        if view.coordinator != before:
            self._coordinator_since = self.clock.now()
            self._changed(f"coordinator is now {view.coordinator or '-'}")
        if took_up:
            self._report_graph(previous)

    def _graph(self, key: str, payload: bytes) -> None:
        message = self._decode(key, payload, "control_graph")
        if isinstance(message, ControlGraphMessage):
            if message.coordinator == self.view.coordinator:
                self._graph_heard_at = self.clock.now()
            previous = self.view.graph
            if self.view.follower.offer(message, self.clock.now()):
                self._report_graph(previous)

    def _report_graph(self, previous: ControlGraphMessage | None) -> None:
        message = self.view.graph
        assert message is not None
        moved = previous is None or previous.anchor != message.anchor
        self._changed(
            f"epoch {message.epoch} from coordinator {message.coordinator}: anchor "
            f"{message.anchor}{' (new)' if moved else ''}, {len(message.members)} robots, "
            f"{len(message.frames)} frame(s)"
        )

    def _keeps(self, table: dict[str, _T], robot: str) -> bool:
        """Whether to keep per-robot state of ``robot``: bounded, live robots first."""
        return robot in table or robot in self.view.robots or len(table) < MAX_ROBOTS

    def _pose(self, key: str, payload: bytes) -> None:
        message = self._decode(key, payload, "pose")
        if isinstance(message, Pose) and self._keeps(self.view.poses, message.robot):
            self.view.poses[message.robot] = message

    def _edges(self, key: str, payload: bytes) -> None:
        message = self._decode(key, payload, "edges")
        if isinstance(message, Edges) and self._keeps(self.view.edges, message.robot):
            self.view.edges[message.robot] = message
