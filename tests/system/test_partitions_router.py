"""A partition in the router topology: client agents behind two routers whose link is cut.

docs/operations.md, network setup 3: each group of robots reaches the team through its own
Zenoh router (``--mode client`` agents), and the routers link to each other. Robots 1-3 and
their router run in namespace A, robots 4-6 and theirs in B; the simulated world and the
observer run in C, connected to both routers (as a motion-capture system or each robot's own
perception would be). Cutting the path between A and B separates the routers: each side must
elect its own coordinator and stay aligned in its own frame, never through a parent on the other
side; on heal the routers re-link and the team merges into the optimal frame, in one line of
fences. The routers are plain Zenoh sessions in router mode (``tests.netwatch --mode router``).
"""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from coordinator import examples
from coordinator.control_graph import build_control_graph
from coordinator.core import CoordinatorConfig
from coordinator.teamfile import load_team_file
from ctrlgraph.runtime.processes import agent_command, terminate
from ctrlgraph.runtime.zenoh_transport import ZenohOptions
from sim_harness.static_world import world_command
from tests.netlab import NetLab, unavailable
from tests.system.test_partitions import (
    SIDE_A,
    SIDE_B,
    Watched,
    aligned_in_frame,
    merged_under,
    side_anchor,
)

REASON = unavailable()
pytestmark = [pytest.mark.slow, pytest.mark.skipif(REASON is not None, reason=REASON or "")]

ROOT = Path(__file__).resolve().parents[2]
LEASE_MS = 1000


@pytest.fixture
def routed_team(tmp_path: Path) -> Iterator[tuple[NetLab, Watched]]:
    team_file = examples.path("zigzag6")
    team = f"rout{int(time.time() * 1000) % 10**8}"
    lab = NetLab(["A", "B", "C"]).open()
    procs: list[subprocess.Popen[bytes]] = []
    log = (tmp_path / "team.log").open("wb")
    watched = Watched()
    routers = {side: f"tcp/{lab.address(side)}:7447" for side in ("A", "B")}
    try:
        for side, other in (("A", "B"), ("B", "A")):
            router = [sys.executable, "-m", "tests.netwatch", f"{team}-router{side}"]
            router += ["--mode", "router", "--listen", routers[side], "--connect", routers[other]]
            router += ["--lease-ms", str(LEASE_MS)]
            procs.append(
                subprocess.Popen(
                    lab.command(side, router), stdout=subprocess.DEVNULL, stderr=log, cwd=ROOT
                )
            )
        for side in ("A", "B"):  # clients whose router is silent for 5 s exit
            lab.wait_listening("C", lab.address(side), 7447, timeout_s=60.0)
        both = (routers["A"], routers["B"])
        world = world_command(
            team_file,
            team=team,
            seed=0,
            rate_hz=10.0,
            zenoh=ZenohOptions(
                listen=(f"tcp/{lab.address('C')}:7447",), connect=both, lease_ms=LEASE_MS
            ),
        )
        procs.append(subprocess.Popen(lab.command("C", world), stdout=log, stderr=log))
        for robot in SIDE_A + SIDE_B:
            side = "A" if robot in SIDE_A else "B"
            zenoh = ZenohOptions(mode="client", connect=(routers[side],), lease_ms=LEASE_MS)
            coordinator = CoordinatorConfig(team=team, candidate_id=robot)
            command = agent_command(
                team, robot, zenoh=zenoh, coordinator=coordinator, log_level="info"
            )
            procs.append(subprocess.Popen(lab.command(side, command), stdout=log, stderr=log))
        watch = [sys.executable, "-m", "tests.netwatch", team, "--lease-ms", str(LEASE_MS)]
        watch += ["--listen", f"tcp/{lab.address('C')}:0", "--connect", both[0]]
        watch += ["--connect", both[1]]
        watcher = subprocess.Popen(
            lab.command("C", watch), stdout=subprocess.PIPE, stderr=log, text=True, cwd=ROOT
        )
        procs.append(watcher)  # type: ignore[arg-type]
        watched.follow(watcher)
        yield lab, watched
    finally:
        terminate(procs, grace_s=5.0)
        for proc in procs:
            if proc.stdout is not None:
                proc.stdout.close()
        log.close()
        lab.close()


def test_cut_routers_keep_two_frames_and_heal_into_the_optimal_one(routed_team) -> None:
    lab, watched = routed_team
    graph = load_team_file(examples.path("zigzag6")).graph
    optimal = build_control_graph(graph).anchor
    anchor_a, anchor_b = side_anchor(graph, SIDE_A), side_anchor(graph, SIDE_B)
    everyone = SIDE_A + SIDE_B
    lease_s = LEASE_MS / 1000.0

    merged = merged_under(optimal, everyone)

    watched.wait(merged, 90.0, "the team aligned under the optimal anchor")
    cut = time.time()
    lab.partition(["A"], ["B"])
    watched.wait(
        lambda line: (
            aligned_in_frame(line, SIDE_A, anchor_a, 1.0)
            and aligned_in_frame(line, SIDE_B, anchor_b, 1.0)
        ),
        lease_s + 2.0 + 8.0,
        "both sides aligned in their own frames",
    )
    settled = time.time() - cut
    assert settled <= lease_s + 2.0, f"sides settled {settled:.1f} s after the cut"
    time.sleep(3.0)  # what each side does while cut off, observed below
    for line in watched.since(cut + lease_s + 1.0):
        for robot, pose in line["poses"].items():
            side = SIDE_A if robot in SIDE_A else SIDE_B
            if pose[0] == "aligned" and pose[3] is not None:
                assert pose[3] in side, f"robot {robot} aligned through {pose[3]} across the cut"
    healed = time.time()
    lab.heal(["A"], ["B"])
    watched.wait(merged, lease_s + 2.0 + 8.0, "the team merged into the optimal frame")
    took = time.time() - healed
    assert took <= lease_s + 2.0, f"merged {took:.1f} s after the heal"
    after = [g for line in watched.since(healed + took) for g in line["announced"]]
    assert {g["coordinator"] for g in after} <= {"1"}, after
    fences = [(g["term"], g["epoch"]) for g in after]
    assert fences == sorted(fences), fences  # one line of fences
