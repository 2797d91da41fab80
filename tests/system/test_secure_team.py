"""A whole team under ``ctrlgraph up --secure``: mutual TLS and access control between real agents.

``ctrlgraph secure init`` makes the team directory, ``ctrlgraph up --secure DIR`` runs six agent
processes and the world on their own principals' configs over ``tls/`` endpoints, and the test
watches with the observer's certificate. Then someone who stole robot 2's key and certificate
joins and says what the access-control issue measured on an open team: robot 3's pose shifted by
(+10, +10) m, edges in robot 4's name, liveliness tokens for other ids (a coordinator ``0`` that
would win the election, a robot ``77``), and control graphs naming the elected coordinator with a
higher epoch. None of it has any effect: positions stay put, the anchor and the coordinator stay,
no robot is ``waiting``.
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
import os
import re
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import AsyncIterator, Callable
from pathlib import Path

import pytest
import pytest_asyncio

from ctrlgraph.runtime.observer import TeamObserver, TeamView
from ctrlgraph.runtime.processes import free_port
from ctrlgraph.runtime.security import init_team
from ctrlgraph.runtime.zenoh_transport import ZenohOptions, ZenohTransport, open_transport
from protocol import keys, messages
from tests.system.conftest import processes_with

pytestmark = pytest.mark.asyncio

EXAMPLE = Path(__file__).resolve().parents[2] / "coordinator" / "examples" / "zigzag6.json"
ROBOTS = ("1", "2", "3", "4", "5", "6")
ALIGN_S = 180.0  # generous: six agents start on a shared 2-core machine
ATTACK_S = 6.0  # each attack runs this long (at 50 Hz), then the team is checked
MOVED_M = 1.0  # the forged offset is 14 m; real estimates move by centimetres
SETTLED_S = 3.0  # no new graph for this long: the forming team's first graphs are behind us


def aligned(view: TeamView) -> bool:
    graph = view.graph
    return (
        graph is not None
        and graph.anchor == "3"
        and len(graph.members) == len(ROBOTS)
        and len(graph.frames) == 1  # a forming team passes through anchor 3 in several frames
        and all(
            (pose := view.poses.get(robot)) is not None
            and pose.state == "aligned"
            and pose.epoch == graph.epoch
            for robot in ROBOTS
        )
    )


@dataclasses.dataclass
class SecureRun:
    team: str
    directory: Path
    endpoint: str
    process: subprocess.Popen[bytes]
    observer: TeamObserver
    log_path: Path

    @property
    def view(self) -> TeamView:
        return self.observer.view

    async def wait(
        self, predicate: Callable[[TeamView], bool], timeout_s: float, what: str
    ) -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate(self.view):
            if time.monotonic() > deadline:
                log = self.log_path.read_text(errors="replace")[-3000:]
                raise AssertionError(
                    f"{what}: not within {timeout_s} s\n{self.view.table()}\n{log}"
                )
            if self.process.poll() is not None:
                raise AssertionError(
                    f"up exited\n{self.log_path.read_text(errors='replace')[-3000:]}"
                )
            await asyncio.sleep(0.02)

    async def settled(self) -> None:
        """Aligned on anchor 3, and no new graph for :data:`SETTLED_S`."""
        await self.wait(aligned, ALIGN_S, "the secure team aligned (anchor 3)")
        deadline = time.monotonic() + ALIGN_S
        while True:
            graph, since = self.view.graph, time.monotonic()
            while self.view.graph is graph and time.monotonic() - since < SETTLED_S:
                await asyncio.sleep(0.05)
            if self.view.graph is graph:
                break
            if time.monotonic() > deadline:
                raise AssertionError(f"the team never settled\n{self.view.table()}")
        await self.wait(aligned, 30.0, "the settled team aligned (anchor 3)")


@pytest_asyncio.fixture
async def secure_team(tmp_path: Path) -> AsyncIterator[SecureRun]:
    team = f"sec{uuid.uuid4().hex[:8]}"
    directory = tmp_path / "team"
    init_team(directory, team, list(ROBOTS), observers=["observer"])
    endpoint = f"tls/127.0.0.1:{free_port()}"
    transport = await open_transport(
        ZenohOptions(listen=(endpoint,), config_file=str(directory / "observer.json5"))
    )
    observer = TeamObserver(transport, team)
    observer.start()
    log_path = tmp_path / "up.log"
    with log_path.open("wb") as log:
        process = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "ctrlgraph",
                "up",
                str(EXAMPLE),
                "--team",
                team,
                "--secure",
                str(directory),
                "--connect",
                endpoint,
            ],
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    run = SecureRun(team, directory, endpoint, process, observer, log_path)
    try:
        yield run
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGINT)
            try:
                process.wait(20)
            except subprocess.TimeoutExpired:
                os.killpg(process.pid, signal.SIGKILL)
                process.wait()
        observer.close()
        await transport.close()
        for pid in processes_with(team):
            os.kill(pid, signal.SIGKILL)


def positions(view: TeamView) -> dict[str, tuple[float, ...]]:
    return {
        robot: tuple(pose.position)
        for robot, pose in view.poses.items()
        if pose.position is not None and robot in ROBOTS
    }


def tree(view: TeamView) -> frozenset[tuple[str, str]]:
    """The control graph's (robot, local anchor) pairs."""
    assert view.graph is not None
    return frozenset((robot, link.parent) for robot, link in view.graph.parents.items())


class Snapshot:
    """The team as it was before an attack: anchor, coordinator, positions."""

    def __init__(self, view: TeamView) -> None:
        assert view.graph is not None
        self.anchor = view.graph.anchor
        self.coordinator = view.graph.coordinator
        self.tree = tree(view)
        self.trees: set[frozenset[tuple[str, str]]] = set()
        self.positions = positions(view)
        self.worst_move = 0.0
        self.waiting: set[str] = set()
        self.anchors: set[str] = set()
        self.coordinators: set[str] = set()

    def check(self, view: TeamView) -> None:
        """Record what differs now (called all through an attack)."""
        graph = view.graph
        if graph is not None:
            self.anchors.add(graph.anchor)
            self.coordinators.add(graph.coordinator)
            self.trees.add(tree(view))
        for robot, pose in view.poses.items():
            if robot in ROBOTS and pose.state == "waiting":
                self.waiting.add(robot)
        for robot, now in positions(view).items():
            before = self.positions.get(robot)
            if before is not None:
                self.worst_move = max(self.worst_move, math.dist(before, now))

    def assert_unchanged(self, what: str) -> None:
        assert self.anchors == {self.anchor}, f"{what}: the anchor moved to {self.anchors}"
        assert self.coordinators == {self.coordinator}, f"{what}: coordinators {self.coordinators}"
        assert self.trees == {self.tree}, f"{what}: the control graph changed to {self.trees}"
        assert self.waiting == set(), f"{what}: robots {sorted(self.waiting)} went waiting"
        assert self.worst_move < MOVED_M, f"{what}: a position moved by {self.worst_move:.2f} m"


async def attack(
    run: SecureRun, thief: ZenohTransport, name: str, send: Callable[[], None]
) -> None:
    snapshot = Snapshot(run.view)
    loop = asyncio.get_running_loop()
    end = loop.time() + ATTACK_S
    while loop.time() < end:
        send()
        snapshot.check(run.view)
        await asyncio.sleep(0.02)
    for _ in range(50):  # and a second after it
        snapshot.check(run.view)
        await asyncio.sleep(0.02)
    snapshot.assert_unchanged(name)
    assert aligned(run.view), f"after {name}\n{run.view.table()}"


def forged_pose(view: TeamView, robot: str) -> bytes:
    pose = view.poses[robot]
    assert pose.position is not None
    shifted = tuple(x + 10.0 for x in pose.position[:2]) + tuple(pose.position[2:])
    return messages.encode(dataclasses.replace(pose, position=shifted, stamp=pose.stamp + 0.01))


def forged_edges(view: TeamView, robot: str) -> bytes:
    """``robot`` sensing nobody, under a higher ``seq``: it would be cut off into its own frame."""
    real = view.edges[robot]
    return messages.encode(dataclasses.replace(real, seq=real.seq + 1000, edges=()))


def forged_graph(view: TeamView, anchor: str, coordinator: str | None = None) -> bytes:
    """The current graph with ``anchor`` as everyone's parent and a much higher epoch."""
    graph = view.graph
    assert graph is not None
    others = tuple(m for m in graph.members if m != anchor)
    forged = dataclasses.replace(
        graph,
        epoch=graph.epoch + 1000,
        coordinator=coordinator or graph.coordinator,
        anchor=anchor,
        parents={m: messages.ParentLink(anchor, "kinect_rgbd") for m in others},
        frames=(messages.FrameInfo(anchor, (anchor, *others)),),
        stamp=time.time(),
    )
    return messages.encode(forged)


@pytest.mark.slow
async def test_a_stolen_robot_certificate_speaks_only_for_its_own_robot(
    secure_team: SecureRun,
) -> None:
    run = secure_team
    await run.settled()
    await run.wait(lambda v: all(r in v.edges for r in ROBOTS), 30.0, "every robot's edges")
    thief = await open_transport(
        ZenohOptions(
            listen=("tls/127.0.0.1:0",),
            connect=(run.endpoint,),
            config_file=str(run.directory / "2.json5"),  # robot 2's stolen key and certificate
        )
    )
    try:
        team = run.team
        pose3 = forged_pose(run.view, "3")
        await attack(
            run,
            thief,
            "robot 3's pose +10 m",
            lambda: thief.publish(keys.robot_key(team, "3", "pose"), pose3),
        )
        edges4 = forged_edges(run.view, "4")
        await attack(
            run,
            thief,
            "edges for robot 4",
            lambda: thief.publish(keys.robot_key(team, "4", "edges"), edges4),
        )
        tokens = [thief.declare_token(keys.alive_robot_key(team, r)) for r in ("77", "3")]
        tokens.append(thief.declare_token(keys.alive_coordinator_key(team, "0")))
        graph0 = forged_graph(run.view, "6", coordinator="0")
        await attack(
            run,
            thief,
            "coordinator 0's token and its graph",
            lambda: thief.publish(f"{keys.PREFIX}/{team}/control_graph/0", graph0),
        )
        for token in tokens:
            token.close()
    finally:
        await thief.close()


def stock_natural_key(identifier: str) -> list[tuple[int, int | str]]:
    """Natural order (``2 < 10``), as a stock client writes it: digit runs compare as numbers."""
    runs = re.split(r"(\d+)", identifier)
    return [(0, int(r)) if k % 2 else (1, r) for k, r in enumerate(runs) if r]


def stock_graph(directory: Path, endpoint: str, team: str, timeout_s: float) -> dict[str, object]:
    """The current graph as a stock Zenoh + msgpack client reads it with the observer's files.

    The recipe of docs/security.md: subscribe to ``control_graph/**`` (and ``get`` it for a
    late start), and take what comes on the key of the elected coordinator, the lowest id in
    natural order among the liveliness tokens ``alive/coordinator/*``. Returns the envelope
    from the subscription and from the ``get``.
    """
    import json

    import msgpack
    import zenoh

    config = zenoh.Config.from_file(str(directory / "observer.json5"))
    for name in (
        "root_ca_certificate",
        "listen_certificate",
        "listen_private_key",
        "connect_certificate",
        "connect_private_key",
    ):  # stock zenoh: paths from cwd
        path = json.loads(config.get_json(f"transport/link/tls/{name}"))
        config.insert_json5(f"transport/link/tls/{name}", json.dumps(str(directory / path)))
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("listen/endpoints", json.dumps(["tls/127.0.0.1:0"]))
    prefix = f"ctrlgraph/{team}"
    heard: dict[str, bytes] = {}
    found: dict[str, object] = {}
    deadline = time.monotonic() + timeout_s
    with zenoh.open(config) as session:
        session.declare_subscriber(
            f"{prefix}/control_graph/**",
            lambda sample: heard.__setitem__(str(sample.key_expr), sample.payload.to_bytes()),
        )
        while time.monotonic() < deadline and len(found) < 2:
            tokens = [
                str(reply.ok.key_expr).rsplit("/", 1)[-1]
                for reply in session.liveliness().get(f"{prefix}/alive/coordinator/*", timeout=2.0)
                if reply.ok is not None
            ]
            if tokens:
                elected = f"{prefix}/control_graph/{min(tokens, key=stock_natural_key)}"
                if elected in heard:
                    found["subscribed"] = msgpack.unpackb(heard[elected], raw=False)
                for reply in session.get(f"{prefix}/control_graph/*", timeout=2.0):
                    if reply.ok is not None and str(reply.ok.key_expr) == elected:
                        found["queried"] = msgpack.unpackb(reply.ok.payload.to_bytes(), raw=False)
            time.sleep(0.1)
    return found


@pytest.mark.slow
async def test_a_stolen_robot_certificate_cannot_announce_for_the_coordinator(
    secure_team: SecureRun,
) -> None:
    run = secure_team
    await run.settled()
    elected = run.view.coordinator
    assert elected == "1"
    thief = await open_transport(
        ZenohOptions(
            listen=("tls/127.0.0.1:0",),
            connect=(run.endpoint,),
            config_file=str(run.directory / "2.json5"),
        )
    )
    try:
        graph = forged_graph(run.view, "6")  # names coordinator 1, anchor 6, a higher epoch
        as_itself = forged_graph(run.view, "6", coordinator="2")  # the thief's own voice
        team = run.team
        base = f"{keys.PREFIX}/{team}/control_graph"
        # the elected one's key (the rules forbid it), the thief's own (followers take a graph
        # only from the key of the coordinator it names), the protocol's older shared key
        targets = [f"{base}/{elected}", f"{base}/2", base]
        # and it answers queries on its own key, as coordinator 2
        thief.declare_queryable(f"{base}/2", lambda: as_itself)

        def send() -> None:
            for key in targets:
                thief.publish(key, graph)
            thief.publish(f"{base}/2", as_itself)

        await attack(run, thief, "a control graph in the coordinator's name", send)
        # a stock Zenoh + msgpack client with an observer's certificate reads the current
        # graph by the documented recipe, while the thief still speaks as coordinator 2
        stock = asyncio.create_task(
            asyncio.to_thread(stock_graph, run.directory, run.endpoint, run.team, 30.0)
        )
        while not stock.done():
            send()
            await asyncio.sleep(0.05)
        found = await stock
        assert set(found) == {"subscribed", "queried"}, found
        for envelope in found.values():
            assert isinstance(envelope, dict) and envelope["kind"] == "control_graph"
            body = envelope["body"]
            assert body["coordinator"] == "1" and body["anchor"] == "3", body
    finally:
        await thief.close()


@pytest.mark.slow
@pytest.mark.parametrize("term", ["top", "none"])
async def test_a_stolen_candidate_certificate_cannot_freeze_the_elected_coordinator(
    secure_team: SecureRun, term: str
) -> None:
    """Robot 2 is a live coordinator candidate, so what it announces as itself teaches the elected
    coordinator its fence. One announcement at the top of the term range must not leave the
    elected coordinator unable to announce again: a robot that leaves afterwards is still taken
    out of the graph ("none": the same departure without the announcement, the control). A term
    a day or more ahead of the receiver's clock is ignored (protocol/election.py)."""
    from protocol.messages import MAX_TERM
    from tests.system.conftest import agent_pid

    run = secure_team
    await run.settled()
    assert run.view.coordinator == "1"
    thief = await open_transport(
        ZenohOptions(
            listen=("tls/127.0.0.1:0",),
            connect=(run.endpoint,),
            config_file=str(run.directory / "2.json5"),
        )
    )
    try:
        if term == "top":
            graph = run.view.graph
            assert graph is not None
            forged = dataclasses.replace(
                graph, coordinator="2", term=MAX_TERM, epoch=graph.epoch + 1, stamp=time.time()
            )
            key = keys.control_graph_key(run.team, "2")  # its own key: the rules let it through
            for _ in range(10):
                thief.publish(key, messages.encode(forged))
                await asyncio.sleep(0.05)
            await asyncio.sleep(2.0)
        os.kill(agent_pid(run.team, "6"), signal.SIGKILL)
        await run.wait(
            lambda v: v.graph is not None and "6" not in v.graph.members,
            30.0,
            "a graph without robot 6 after its agent was killed",
        )
        assert run.view.coordinator == "1"
    finally:
        await thief.close()
