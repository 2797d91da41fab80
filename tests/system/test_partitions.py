"""Partitions between real Linux network namespaces: a team split in two keeps two frames, and
heals into one.

Robots 1-3 run in one namespace and 4-6 in another; the simulated world (it still reaches both,
as a motion-capture system or each robot's own perception would) and an observer run in a third;
a router namespace joins them. The path between the two robot namespaces is cut with
``prohibit`` routes on both sides, as a firewall or a radio dropout between two groups would.
Skipped with the reason where namespaces cannot be made (not root, no iproute2).
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from coordinator import examples
from coordinator.control_graph import build_control_graph
from coordinator.core import CoordinatorConfig
from coordinator.graph import MonitoringMultigraph
from coordinator.teamfile import load_team_file
from ctrlgraph.runtime.processes import agent_command, terminate
from ctrlgraph.runtime.zenoh_transport import ZenohOptions
from sim_harness.static_world import world_command
from tests.netlab import NetLab, unavailable

REASON = unavailable()
pytestmark = [pytest.mark.slow, pytest.mark.skipif(REASON is not None, reason=REASON or "")]

ROOT = Path(__file__).resolve().parents[2]
LEASE_MS = 1000
SIDE_A, SIDE_B = ("1", "2", "3"), ("4", "5", "6")


def side_anchor(team: MonitoringMultigraph, side: tuple[str, ...]) -> str:
    """The optimal anchor of the robots of one side alone (what its coordinator must pick)."""
    vertices = [v for v in team.vertices if v.id in side]
    edges = [e for e in team.edges if e.source in side and e.target in side]
    return build_control_graph(MonitoringMultigraph(vertices, edges)).anchor


@dataclass
class Watched:
    """What the observer in the third namespace reports, line by line."""

    lines: list[dict] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def last(self) -> dict | None:
        with self.lock:
            return self.lines[-1] if self.lines else None

    def since(self, t: float) -> list[dict]:
        with self.lock:
            return [line for line in self.lines if line["t"] >= t]

    def follow(self, watcher: subprocess.Popen[str]) -> None:
        """Read ``tests.netwatch``'s JSON lines in the background."""

        def read() -> None:
            assert watcher.stdout is not None
            for text in watcher.stdout:
                with self.lock:
                    self.lines.append(json.loads(text))

        threading.Thread(target=read, daemon=True).start()

    def wait(self, predicate: Callable[[dict], bool], timeout_s: float, what: str) -> float:
        started = time.time()
        while time.time() - started < timeout_s:
            line = self.last()
            if line is not None and predicate(line):
                return time.time() - started
            time.sleep(0.05)
        raise AssertionError(f"{what} not within {timeout_s} s; last: {self.last()}")


def poses_in(line: dict, robots: tuple[str, ...]) -> dict[str, list]:
    return {r: p for r, p in line["poses"].items() if r in robots}


def merged_under(anchor: str, robots: tuple[str, ...]) -> Callable[[dict], bool]:
    """A line where the graph's anchor is ``anchor`` and all ``robots`` are aligned in its frame."""

    def merged(line: dict) -> bool:
        return (
            line["graph"] is not None
            and line["graph"]["anchor"] == anchor
            and aligned_in_frame(line, robots, anchor, 1.0)
        )

    return merged


def aligned_in_frame(line: dict, robots: tuple[str, ...], frame: str, fresh_s: float) -> bool:
    """Every robot of ``robots`` aligned in ``frame`` with an estimate at most ``fresh_s`` old."""
    poses = poses_in(line, robots)
    return len(poses) == len(robots) and all(
        p[0] == "aligned" and p[1] == frame and line["t"] - p[4] <= fresh_s for p in poses.values()
    )


@pytest.fixture
def split_team(tmp_path: Path) -> Iterator[tuple[NetLab, Watched, str]]:
    with running_split_team(tmp_path, LEASE_MS) as running:
        yield running


@contextlib.contextmanager
def running_split_team(tmp_path: Path, lease_ms: int) -> Iterator[tuple[NetLab, Watched, str]]:
    """The team of this module's docstring, each process announcing a lease of ``lease_ms``."""
    team_file = examples.path("zigzag6")
    team = f"part{int(time.time() * 1000) % 10**8}"
    lab = NetLab(["A", "B", "C"]).open()
    procs: list[subprocess.Popen[bytes]] = []
    log = (tmp_path / "team.log").open("wb")
    watched = Watched()
    try:
        seed = f"tcp/{lab.address('C')}:7447"
        world = world_command(
            team_file,
            team=team,
            seed=0,
            rate_hz=10.0,
            zenoh=ZenohOptions(listen=(seed,), lease_ms=lease_ms),
        )
        procs.append(subprocess.Popen(lab.command("C", world), stdout=log, stderr=log))
        # An agent whose --connect endpoints all stay silent for 5 s exits (docs/operations.md):
        # on a loaded machine the world may take longer than that to listen.
        lab.wait_listening("A", lab.address("C"), 7447, timeout_s=60.0)
        # Each agent listens on a known port and connects (with retry) to the seed and to every
        # other agent: gossip alone does not re-link peers after a partition heals.
        endpoints = {
            robot: f"tcp/{lab.address('A' if robot in SIDE_A else 'B')}:{7450 + k}"
            for k, robot in enumerate(SIDE_A + SIDE_B)
        }
        for robot in SIDE_A + SIDE_B:
            host = "A" if robot in SIDE_A else "B"
            others = tuple(e for r, e in endpoints.items() if r != robot)
            zenoh = ZenohOptions(
                listen=(endpoints[robot],), connect=(seed, *others), lease_ms=lease_ms
            )
            coordinator = CoordinatorConfig(team=team, candidate_id=robot)
            command = agent_command(
                team, robot, zenoh=zenoh, coordinator=coordinator, log_level="info"
            )
            procs.append(subprocess.Popen(lab.command(host, command), stdout=log, stderr=log))
        # The observer too lists every agent: after a fault that reaches it (a lossy link of a
        # whole namespace), gossip alone would leave it blind to the robots behind that link.
        watch = [sys.executable, "-m", "tests.netwatch", team, "--connect", seed]
        watch += [arg for endpoint in endpoints.values() for arg in ("--connect", endpoint)]
        watch += ["--listen", f"tcp/{lab.address('C')}:0", "--lease-ms", str(lease_ms)]
        watcher = subprocess.Popen(
            lab.command("C", watch), stdout=subprocess.PIPE, stderr=log, text=True, cwd=ROOT
        )
        procs.append(watcher)  # type: ignore[arg-type]
        watched.follow(watcher)
        yield lab, watched, team
    finally:
        terminate(procs, grace_s=5.0)
        for proc in procs:
            if proc.stdout is not None:
                proc.stdout.close()
        log.close()
        lab.close()


def test_a_partition_keeps_two_aligned_frames_and_heals_into_the_optimal_one(split_team) -> None:
    lab, watched, _ = split_team
    graph = load_team_file(examples.path("zigzag6")).graph
    optimal = build_control_graph(graph).anchor
    anchor_a, anchor_b = side_anchor(graph, SIDE_A), side_anchor(graph, SIDE_B)
    everyone = SIDE_A + SIDE_B
    lease_s = LEASE_MS / 1000.0
    watched.wait(
        merged_under(optimal, everyone),
        90.0,
        "the team aligned under the optimal anchor",
    )
    cut = time.time()
    lab.partition(["A"], ["B"])
    # Each side settles in its own frame within the lease plus two seconds, and stays there.
    watched.wait(
        lambda line: (
            aligned_in_frame(line, SIDE_A, anchor_a, 1.0)
            and aligned_in_frame(line, SIDE_B, anchor_b, 1.0)
        ),
        lease_s + 2.0 + 8.0,  # the bound asserted below; the margin only reports a miss better
        "both sides aligned in their own frames",
    )
    settled = time.time() - cut
    assert settled <= lease_s + 2.0, f"sides settled {settled:.1f} s after the cut"
    time.sleep(3.0)
    for line in watched.since(cut + lease_s + 1.0):
        for robot, pose in line["poses"].items():
            side = SIDE_A if robot in SIDE_A else SIDE_B
            if pose[0] == "aligned" and pose[3] is not None:
                assert pose[3] in side, f"robot {robot} aligned through {pose[3]} across the cut"
    assert aligned_in_frame(watched.last(), SIDE_A, anchor_a, 1.0)
    assert aligned_in_frame(watched.last(), SIDE_B, anchor_b, 1.0)
    # Heal: one coordinator, one frame, the optimal anchor, within the lease plus two seconds.
    healed = time.time()
    lab.heal(["A"], ["B"])
    watched.wait(
        merged_under(optimal, everyone),
        lease_s + 2.0 + 8.0,
        "the team merged into the optimal frame",
    )
    merged = time.time() - healed
    assert merged <= lease_s + 2.0, f"merged {merged:.1f} s after the heal"
    after = [g for line in watched.since(healed + merged) for g in line["announced"]]
    assert {g["coordinator"] for g in after} <= {"1"}, after
    fences = [(g["term"], g["epoch"]) for g in after]
    assert fences == sorted(fences), fences  # one line of fences
