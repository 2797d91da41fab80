"""An independent invariant checker for a ctrlgraph team, built from stock Zenoh and msgpack only.

    python benchmarks/chaos_observer.py --team T --connect ENDPOINT [--listen ENDPOINT]
        [--lease-ms 1000] [--rejoin-deadline-s 30]

It imports nothing from the project on purpose (like ``benchmarks/attacker.py``): a check that
reuses the code it checks proves nothing. It reads the wire contract of ``docs/protocol.md``
directly, in both layouts: control graphs on ``ctrlgraph/<team>/control_graph`` without a
``term`` (read as term 0: the identity of an announcement is its epoch, which the protocol
promises is strictly increasing over the team's lifetime) and on
``ctrlgraph/<team>/control_graph/<candidate>`` with a ``term`` (fenced epochs: the identity and
order of an announcement is ``(term, epoch, coordinator)``, coordinators in natural id order).

The driver (``benchmarks/chaos.py``) tells it on standard input, one JSON line per fault action,
what the team should look like now: ``{"alive": [...], "partition": [[...], [...]] | null,
"lossy": [...], "restarted": [...], "mark": NAME}``. It prints JSON lines on standard output:

- ``{"type": "violation", "invariant": ..., ...}`` the moment an invariant breaks:
  ``same-identity`` (two different graph bodies, ``stamp`` ignored, with one identity),
  ``pose-backwards`` (a robot's reported ``(term, epoch)`` went down within one process),
  ``dead-parent`` / ``cross-partition`` (a robot publishing ``aligned`` through a parent whose
  liveliness token has been gone, or which has been on the other side of a partition, for longer
  than the lease + 1 s) -- these four are *safety* invariants -- and the *liveness* ones:
  ``stuck`` (the elected coordinator's current graph is refused by the acceptance rule for
  longer than the lease + 2 s), ``no-rejoin`` (a restarted or resumed robot not aligned within
  the deadline), ``split`` (no partition, yet robots aligned under two different graphs for
  longer than the lease + 3 s);
- ``{"type": "suspect", ...}`` the same about a robot or parent on a lossy link (the observer
  cannot tell its own lost keep-alives from a dead peer there), and ``unaligned-parent``: a robot
  ``aligned`` through a live parent whose own poses have not been ``aligned`` for longer than
  the lease + 1 s (reported, not asserted: the protocol makes a child stale when its parent is);
- ``{"type": "realigned", "mark": NAME, "after_s": x}`` the first time after a mark that the team
  is re-aligned (every expected robot publishing fresh ``aligned`` poses; without a partition all
  under the graph the election rule follows, whose members are exactly the expected robots; with
  one, each side under one graph and every parent on its own side);
- ``{"type": "rejoined", "robot": R, "after_s": x}``, ``{"type": "announce", ...}`` for every
  announcement received, ``{"type": "status", ...}`` every second, and at the end of input a
  ``{"type": "summary", ...}``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import queue
import re
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

os.environ.setdefault("ZENOH_RUNTIME", "(rx: (worker_threads: 16))")  # as the agents do

import msgpack
import zenoh

FRESH_S = 1.0  # a pose counts as current for this long (agents publish every 0.25 s)
LIVENESS = ("stuck", "no-rejoin", "split")  # the rest are safety invariants
_RUNS = re.compile(r"(\d+)")


def natural_key(identifier: str) -> tuple[tuple[tuple[int, int, str], ...], str]:
    """Digit runs compare as numbers (``2 < 10``), the rest as text; ties by the plain text."""
    parts: list[tuple[int, int, str]] = []
    for k, run in enumerate(_RUNS.split(identifier)):
        if run:
            parts.append((0, int(run), "") if k % 2 else (1, 0, run))
    return tuple(parts), identifier


def emit(line: dict[str, Any]) -> None:
    print(json.dumps(line, default=str), flush=True)


@dataclass(frozen=True)
class Graph:
    """One received announcement, reduced to what the checks need."""

    term: int
    epoch: int
    coordinator: str
    fenced: bool  # new layout (term present or per-candidate key)
    digest: str
    members: tuple[str, ...]
    anchor: str
    frames: int

    @property
    def identity(self) -> tuple[Any, ...]:
        # Old layout: the epoch alone names a graph ("strictly increasing ... also across
        # coordinator changes"); fenced: (term, epoch, coordinator).
        if self.fenced:
            return (self.term, self.epoch, self.coordinator)
        return (0, self.epoch)

    @property
    def order(self) -> tuple[Any, ...]:
        if self.fenced:
            return (self.term, self.epoch, natural_key(self.coordinator))
        return (0, self.epoch)

    def brief(self) -> dict[str, Any]:
        return {
            "term": self.term,
            "epoch": self.epoch,
            "coordinator": self.coordinator,
            "anchor": self.anchor,
            "members": list(self.members),
            "frames": self.frames,
        }


@dataclass
class PoseSeen:
    t: float
    state: str
    parent: str | None
    frame: str | None
    term: int
    epoch: int


@dataclass
class Observer:
    """All the state of the checks; fed by one thread (the queue's consumer)."""

    team: str
    lease_s: float
    rejoin_deadline_s: float
    robots_live: set[str] = field(default_factory=set)
    absent_since: dict[str, float] = field(default_factory=dict)
    coordinators: set[str] = field(default_factory=set)
    poses: dict[str, PoseSeen] = field(default_factory=dict)
    unaligned_since: dict[str, float] = field(default_factory=dict)
    pose_max: dict[str, tuple[int, int]] = field(default_factory=dict)
    identities: dict[tuple[Any, ...], Graph] = field(default_factory=dict)
    latest_from: dict[str, Graph] = field(default_factory=dict)
    per_coordinator_last: dict[str, Graph] = field(default_factory=dict)
    followed: Graph | None = None
    followed_history: list[dict[str, Any]] = field(default_factory=list)
    elected: str | None = None
    expected: set[str] | None = None
    partition: list[set[str]] | None = None
    partition_since: float = 0.0
    lossy: set[str] = field(default_factory=set)
    lossy_until: dict[str, float] = field(default_factory=dict)
    marks: dict[str, float] = field(default_factory=dict)
    rejoin_due: dict[str, float] = field(default_factory=dict)
    stuck_since: float | None = None
    stuck_reported: bool = False
    split_since: float | None = None
    split_reported: bool = False
    reported: set[tuple[Any, ...]] = field(default_factory=set)
    violations: list[dict[str, Any]] = field(default_factory=list)
    suspects: list[dict[str, Any]] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    per_coordinator_backwards: list[dict[str, Any]] = field(default_factory=list)
    elected_backwards: int = 0

    def bump(self, name: str, n: int = 1) -> None:
        self.counts[name] = self.counts.get(name, 0) + n

    # -- reports ---------------------------------------------------------------------------
    def violation(self, invariant: str, key: tuple[Any, ...], now: float, **detail: Any) -> None:
        if (invariant, *key) in self.reported:
            return
        self.reported.add((invariant, *key))
        lossy = detail.pop("lossy", False)
        kind = "liveness" if invariant in LIVENESS else "safety"
        line = {"t": now, "invariant": invariant, "class": kind, **detail}
        if lossy:
            self.suspects.append(line)
            emit({"type": "suspect", **line})
        else:
            self.violations.append(line)
            emit({"type": "violation", **line})

    def is_lossy(self, robot: str | None, now: float) -> bool:
        if robot is None:
            return False
        return robot in self.lossy or now < self.lossy_until.get(robot, -1.0)

    # -- inputs ----------------------------------------------------------------------------
    def on_token(self, key: str, alive: bool, now: float) -> None:
        parts = key.split("/")
        # ctrlgraph/<team>/alive/robot|coordinator/<id>
        if len(parts) != 5 or parts[2] != "alive":
            self.bump("tokens unreadable")
            return
        role, ident = parts[3], parts[4]
        if role == "robot":
            if alive:
                self.robots_live.add(ident)
                self.absent_since.pop(ident, None)
            else:
                self.robots_live.discard(ident)
                self.absent_since.setdefault(ident, now)
        elif role == "coordinator":
            if alive:
                self.coordinators.add(ident)
            else:
                self.coordinators.discard(ident)
            self.elect(now)

    def elect(self, now: float) -> None:
        elected = min(self.coordinators, key=natural_key) if self.coordinators else None
        if elected != self.elected:
            self.elected = elected
            emit({"type": "elected", "t": now, "coordinator": elected})
        if elected is not None and elected in self.latest_from:
            self.consider(self.latest_from[elected], now)

    def consider(self, graph: Graph, now: float) -> None:
        """The acceptance rule: only the elected one's, only if greater than the followed."""
        if graph.coordinator != self.elected:
            return
        if self.followed is None or graph.order > self.followed.order:
            self.followed = graph
            self.followed_history.append({"t": now, **graph.brief()})
            self.stuck_since, self.stuck_reported = None, False
            emit({"type": "followed", "t": now, **graph.brief()})
        elif graph.digest != self.followed.digest:
            self.elected_backwards += 1

    def decode(self, payload: bytes, kind: str) -> dict[str, Any] | None:
        try:
            message = msgpack.unpackb(payload, raw=False)
        except Exception:
            self.bump(f"{kind}: not msgpack")
            return None
        if not isinstance(message, dict) or type(message.get("v")) is not int:
            self.bump(f"{kind}: envelope")
            return None
        if message.get("v") != 1 or message.get("kind") != kind:
            self.bump(f"{kind}: version or kind")
            return None
        body = message.get("body")
        if not isinstance(body, dict):
            self.bump(f"{kind}: body")
            return None
        return body

    def on_graph(self, key: str, payload: bytes, now: float) -> None:
        body = self.decode(payload, "control_graph")
        if body is None:
            return
        try:
            term = int(body.get("term", 0))
            epoch = int(body["epoch"])
            coordinator = str(body["coordinator"])
            members = tuple(str(m) for m in body["members"])
            anchor = str(body["anchor"])
            frames = len(body["frames"])
        except Exception:
            self.bump("control_graph: fields")
            return
        fenced = "term" in body or key.rstrip("/") != f"ctrlgraph/{self.team}/control_graph"
        if fenced and key.rsplit("/", 1)[-1] not in (coordinator, "control_graph"):
            self.bump("control_graph: coordinator differs from key")
        content = {k: v for k, v in body.items() if k != "stamp"}
        digest = hashlib.sha256(
            json.dumps(content, sort_keys=True, default=str).encode()
        ).hexdigest()[:16]
        graph = Graph(term, epoch, coordinator, fenced, digest, members, anchor, frames)
        self.bump("announcements" if fenced else "announcements (v1 layout)")
        new = graph.identity not in self.identities
        emit(
            {
                "type": "announce",
                "t": now,
                "term": term,
                "epoch": epoch,
                "coordinator": coordinator,
                "members": len(members),
                "new": new,
            }
        )
        # (1) one identity, one graph body.
        first = self.identities.setdefault(graph.identity, graph)
        if first.digest != graph.digest:
            self.violation(
                "same-identity",
                (graph.identity, graph.digest),
                now,
                identity=list(graph.identity),
                first=first.brief(),
                second=graph.brief(),
            )
        # Per-coordinator order of distinct announcements (reported, not asserted).
        last = self.per_coordinator_last.get(coordinator)
        if last is None or last.digest != graph.digest or last.identity != graph.identity:
            if last is not None and not graph.order > last.order:
                self.per_coordinator_backwards.append(
                    {
                        "t": now,
                        "coordinator": coordinator,
                        "from": last.brief(),
                        "to": graph.brief(),
                    }
                )
            self.per_coordinator_last[coordinator] = graph
        self.latest_from[coordinator] = graph
        self.consider(graph, now)

    def on_pose(self, key: str, payload: bytes, now: float) -> None:
        parts = key.split("/")
        if len(parts) != 5:
            self.bump("pose: key")
            return
        robot = parts[3]
        body = self.decode(payload, "pose")
        if body is None:
            return
        try:
            state = str(body["state"])
            parent = body.get("parent")
            parent = None if parent is None else str(parent)
            frame = body.get("frame")
            term, epoch = int(body.get("term", 0)), int(body["epoch"])
        except Exception:
            self.bump("pose: fields")
            return
        self.bump("poses")
        fenced = self.followed is not None and self.followed.term
        if state == "aligned" and ("term" not in body or (term == 0 and fenced)):
            self.bump("aligned poses without a term")
        self.poses[robot] = PoseSeen(now, state, parent, frame, term, epoch)
        if state == "aligned":
            self.unaligned_since.pop(robot, None)
        else:
            self.unaligned_since.setdefault(robot, now)
        # (2) the graphs a robot follows never go backwards (within one process).
        fence = (term, epoch)
        top = self.pose_max.get(robot)
        if top is not None and fence < top:
            self.violation(
                "pose-backwards",
                (robot, top, fence),
                now,
                robot=robot,
                had=list(top),
                now_reports=list(fence),
                state=state,
            )
        if top is None or fence > top:
            self.pose_max[robot] = fence
        if robot in self.rejoin_due and state == "aligned":
            started = self.rejoin_due.pop(robot)
            emit({"type": "rejoined", "t": now, "robot": robot, "after_s": now - started})
        if state != "aligned" or parent is None:
            return
        # (3) aligned through a dead parent, or one across the partition.
        lossy = self.is_lossy(parent, now) or self.is_lossy(robot, now)
        # Reported, not asserted: aligned through a live parent that is not aligned itself.
        parent_unaligned = self.unaligned_since.get(parent)
        if parent_unaligned is not None and now - parent_unaligned > self.lease_s + 1.0:
            self.violation(
                "unaligned-parent",
                (robot, parent, parent_unaligned),
                now,
                robot=robot,
                parent=parent,
                parent_unaligned_for_s=round(now - parent_unaligned, 2),
                parent_state=self.poses[parent].state if parent in self.poses else None,
                lossy=True,
            )
        gone = self.absent_since.get(parent)
        if parent not in self.robots_live and gone is not None and now - gone > self.lease_s + 1:
            self.violation(
                "dead-parent",
                (robot, parent, gone),
                now,
                robot=robot,
                parent=parent,
                parent_gone_for_s=round(now - gone, 2),
                term=term,
                epoch=epoch,
                lossy=lossy,
            )
        if self.partition is not None and now - self.partition_since > self.lease_s + 1.0:
            side = next((s for s in self.partition if robot in s), None)
            if side is not None and parent not in side:
                self.violation(
                    "cross-partition",
                    (robot, parent, self.partition_since),
                    now,
                    robot=robot,
                    parent=parent,
                    partitioned_for_s=round(now - self.partition_since, 2),
                    term=term,
                    epoch=epoch,
                    lossy=lossy,
                )

    def on_command(self, command: dict[str, Any], now: float) -> None:
        self.expected = set(command.get("alive", []))
        sides = command.get("partition")
        new_partition = None if not sides else [set(s) for s in sides]
        if new_partition != self.partition:
            self.partition = new_partition
            self.partition_since = now
        lossy = set(command.get("lossy", []))
        for robot in self.lossy - lossy:  # its links may still be re-forming
            self.lossy_until[robot] = now + self.lease_s + 1.0
        self.lossy = lossy
        for robot in command.get("restarted", []):
            self.pose_max.pop(robot, None)
            self.poses.pop(robot, None)
            self.unaligned_since.pop(robot, None)
            self.rejoin_due[robot] = now
        for robot in command.get("resumed", []):
            self.rejoin_due[robot] = now
        for robot in list(self.rejoin_due):
            if robot not in self.expected:
                del self.rejoin_due[robot]  # killed again before it re-aligned
        mark = command.get("mark")
        if mark:
            for old in self.marks:  # the team did not re-align before the next action
                emit({"type": "realigned", "t": now, "mark": old, "after_s": None})
            self.marks = {str(mark): now}

    # -- periodic --------------------------------------------------------------------------
    def realigned(self, now: float) -> bool:
        if self.expected is None or not self.expected:
            return False
        poses = {}
        for robot in self.expected:
            pose = self.poses.get(robot)
            if pose is None or now - pose.t > FRESH_S or pose.state != "aligned":
                return False
            if pose.parent is not None and pose.parent not in self.expected:
                return False
            poses[robot] = pose
        if self.partition is None:
            graph = self.followed
            if graph is None or set(graph.members) != self.expected:
                return False
            # A pose without a term (a v1 agent) names its graph by the epoch alone.
            return all(p.epoch == graph.epoch and p.term in (0, graph.term) for p in poses.values())
        for side in self.partition:
            here = [poses[r] for r in side if r in poses]
            if len({(p.term, p.epoch) for p in here}) > 1:
                return False
            if any(p.parent is not None and p.parent not in side for p in here):
                return False
        return True

    def periodic(self, now: float) -> None:
        if self.marks and self.realigned(now):
            for mark, at in self.marks.items():
                emit({"type": "realigned", "t": now, "mark": mark, "after_s": now - at})
            self.marks.clear()
        for robot, started in list(self.rejoin_due.items()):
            if now - started > self.rejoin_deadline_s:
                del self.rejoin_due[robot]
                self.violation(
                    "no-rejoin",
                    (robot, started),
                    now,
                    robot=robot,
                    deadline_s=self.rejoin_deadline_s,
                    last_pose=None if robot not in self.poses else vars(self.poses[robot]),
                )
        self.check_split(now)
        # The elected coordinator's graph refused by the acceptance rule (the team cannot
        # follow its own coordinator) for longer than the lease + 2 s.
        latest = self.latest_from.get(self.elected) if self.elected is not None else None
        refused = (
            latest is not None
            and self.followed is not None
            and latest.digest != self.followed.digest
            and not latest.order > self.followed.order
        )
        if refused:
            if self.stuck_since is None:
                self.stuck_since = now
            elif now - self.stuck_since > self.lease_s + 2.0 and not self.stuck_reported:
                self.stuck_reported = True
                assert latest is not None and self.followed is not None
                self.violation(
                    "stuck",
                    (self.stuck_since,),
                    now,
                    elected=self.elected,
                    refused=latest.brief(),
                    followed=self.followed.brief(),
                    for_s=round(now - self.stuck_since, 2),
                )
        else:
            self.stuck_since, self.stuck_reported = None, False

    def check_split(self, now: float) -> None:
        """A connected team aligned under two graphs for longer than the lease + 3 s."""
        groups: dict[tuple[int, int], list[str]] = {}
        if self.partition is None and self.expected:
            for robot in self.expected:
                pose = self.poses.get(robot)
                if pose is None or pose.state != "aligned" or now - pose.t > FRESH_S:
                    continue
                if not self.is_lossy(robot, now):
                    groups.setdefault((pose.term, pose.epoch), []).append(robot)
        if len(groups) < 2:
            self.split_since, self.split_reported = None, False
            return
        if self.split_since is None:
            self.split_since = now
        elif now - self.split_since > self.lease_s + 3.0 and not self.split_reported:
            self.split_reported = True
            self.violation(
                "split",
                (self.split_since,),
                now,
                graphs={f"{t}/{e}": sorted(r, key=natural_key) for (t, e), r in groups.items()},
                for_s=round(now - self.split_since, 2),
            )

    def status(self, now: float) -> dict[str, Any]:
        graph = self.followed
        return {
            "type": "status",
            "t": now,
            "robots": sorted(self.robots_live, key=natural_key),
            "coordinators": sorted(self.coordinators, key=natural_key),
            "elected": self.elected,
            "followed": None if graph is None else [graph.term, graph.epoch, graph.coordinator],
            "aligned": sorted(
                (r for r, p in self.poses.items() if p.state == "aligned" and now - p.t <= FRESH_S),
                key=natural_key,
            ),
            "realigned": self.realigned(now),
            "poses": {
                r: [p.state, p.parent, p.term, p.epoch, round(now - p.t, 2)]
                for r, p in sorted(self.poses.items())
            },
        }

    def summary(self, now: float) -> dict[str, Any]:
        return {
            "type": "summary",
            "t": now,
            "violations": self.violations,
            "suspects": self.suspects,
            "counts": self.counts,
            "identities": len(self.identities),
            "fenced": self.counts.get("announcements", 0) > 0,
            "followed": self.followed_history,
            "per_coordinator_backwards": self.per_coordinator_backwards,
            "elected_refused_announcements": self.elected_backwards,
        }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--team", required=True)
    parser.add_argument("--connect", action="append", default=[])
    parser.add_argument("--listen", action="append", default=[])
    parser.add_argument("--lease-ms", type=int, default=1000)
    parser.add_argument("--rejoin-deadline-s", type=float, default=30.0)
    args = parser.parse_args(argv)
    lease_s = args.lease_ms / 1000.0
    observer = Observer(args.team, lease_s, args.rejoin_deadline_s)
    events: queue.Queue[tuple[str, str, Any, float]] = queue.Queue()

    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    if args.connect:
        config.insert_json5("connect/endpoints", json.dumps(args.connect))
        # Retry every endpoint in the background (a robot may be dead or not started yet).
        retry = {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}
        config.insert_json5("connect/retry", json.dumps(retry))
        config.insert_json5("connect/exit_on_failure", "false")
    if args.listen:
        config.insert_json5("listen/endpoints", json.dumps(args.listen))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("transport/link/tx/lease", str(args.lease_ms))
    config.insert_json5("transport/link/tx/keep_alive", "4")
    prefix = f"ctrlgraph/{args.team}"

    def on_sample(kind: str) -> Any:
        def callback(sample: Any) -> None:
            try:
                events.put((kind, str(sample.key_expr), sample.payload.to_bytes(), time.time()))
            except Exception:
                events.put(("unreadable", "", None, time.time()))

        return callback

    def on_token(sample: Any) -> None:
        try:
            alive = sample.kind == zenoh.SampleKind.PUT
            events.put(("token", str(sample.key_expr), alive, time.time()))
        except Exception:
            events.put(("unreadable", "", None, time.time()))

    def read_input() -> None:
        for text in sys.stdin:
            try:
                command = json.loads(text)
            except ValueError:
                continue
            events.put(("command", "", command, time.time()))
        events.put(("end", "", None, time.time()))

    with zenoh.open(config) as session:
        handles = [
            session.liveliness().declare_subscriber(f"{prefix}/alive/**", on_token, history=True),
            session.declare_subscriber(f"{prefix}/control_graph/**", on_sample("graph")),
            session.declare_subscriber(f"{prefix}/robot/*/pose", on_sample("pose")),
        ]
        threading.Thread(target=read_input, daemon=True).start()
        emit({"type": "ready", "t": time.time()})
        next_tick = next_status = time.time()
        while True:
            try:
                kind, key, value, at = events.get(timeout=0.05)
            except queue.Empty:
                kind = ""
            if kind == "token":
                observer.on_token(key, value, at)
            elif kind == "graph":
                observer.on_graph(key, value, at)
            elif kind == "pose":
                observer.on_pose(key, value, at)
            elif kind == "command":
                observer.on_command(value, at)
            elif kind == "unreadable":
                observer.bump("unreadable samples")
            elif kind == "end":
                break
            now = time.time()
            if now >= next_tick:
                next_tick = now + 0.05
                observer.periodic(now)
            if now >= next_status:
                next_status = now + 1.0
                emit(observer.status(now))
        emit(observer.summary(time.time()))
        for handle in handles:
            handle.undeclare()  # type: ignore[no-untyped-call]
    return 0


if __name__ == "__main__":
    sys.exit(main())
