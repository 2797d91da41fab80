"""Lossy and slow links between real network namespaces (issue 14, section 3).

The team of tests/system/test_partitions.py (robots 1-3 in namespace A, 4-6 in B, the world and
an observer in C). For ten seconds robot group B's link is made lossy -- with ``tc netem`` (30 %
loss and 200 ms delay both ways) where the kernel has it, and everywhere by dropping all of B's
traffic in random 0.2 s bursts (30 % of them, ``NetLab.blackhole``), which is what loss looks
like to TCP at a coarser grain -- or cut (``ip link set ... down`` on both ends). Asserted: no
robot stays ``aligned`` through a parent whose liveliness token has been gone for longer than
the lease + 1 s, and once the link is back the team is in the optimal frame, under one
coordinator, within the lease + 2 s. Printed: how often robots were declared gone (false alarms
when the link only lost packets: every agent kept running), the figure the lease trade-off in
docs/operations.md is made of.
"""

from __future__ import annotations

import os
import random
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from coordinator import examples
from coordinator.control_graph import build_control_graph
from coordinator.teamfile import load_team_file
from tests.netlab import NetLab
from tests.system.test_partitions import (
    REASON,
    SIDE_A,
    SIDE_B,
    Watched,
    merged_under,
    running_split_team,
)

pytestmark = [pytest.mark.slow, pytest.mark.skipif(REASON is not None, reason=REASON or "")]

LOSSY_S = 10.0
BURST_S = 0.2
# Knobs for the lease trade-off table of docs/operations.md (the suite runs the defaults).
LEASE_MS = int(os.environ.get("CTRLGRAPH_LOSSY_LEASE_MS", "1000"))
SHARE = float(os.environ.get("CTRLGRAPH_LOSSY_SHARE", "0.3"))


@pytest.fixture
def split_team(tmp_path: Path) -> Iterator[tuple[NetLab, Watched, str]]:
    with running_split_team(tmp_path, LEASE_MS) as running:
        yield running


def netem_missing() -> str | None:
    """Why ``tc netem`` cannot be used here (``None`` if it can)."""
    with NetLab(["P"]) as lab:
        result = subprocess.run(
            [
                *("ip", "netns", "exec", lab.ns("P"), "tc", "qdisc", "add", "dev", "lo", "root"),
                *("netem", "loss", "30%", "delay", "200ms"),
            ],
            capture_output=True,
            text=True,
        )
    if result.returncode != 0:
        return f"this kernel has no netem qdisc (sch_netem): {result.stderr.strip()}"
    return None


def lossy_for(lab: NetLab, how: str, seconds: float, rng: random.Random) -> None:
    if how == "cut":  # the link itself goes down (a cable pulled, a radio out of range)
        lab.link("B", up=False)
        time.sleep(seconds)
        lab.link("B", up=True)
        return
    if how == "netem":
        lab.netem("B", loss_pct=30.0, delay_ms=200.0)
        time.sleep(seconds)
        lab.netem("B")
        return
    end, dropping = time.monotonic() + seconds, False
    try:
        while time.monotonic() < end:
            drop = rng.random() < SHARE
            if drop != dropping:
                lab.blackhole("B", on=drop)
                dropping = drop
            time.sleep(BURST_S)
    finally:
        if dropping:
            lab.blackhole("B", on=False)


def false_alarms(lines: list[dict]) -> int:
    """How many times a robot vanished from the observer's view (each agent kept running)."""
    count, before = 0, None
    for line in lines:
        now = set(line["robots"])
        if before is not None:
            count += len(before - now)
        before = now
    return count


def dead_parent_violations(lines: list[dict], grace_s: float) -> list[str]:
    """Robots ``aligned`` through a parent absent from the view for longer than ``grace_s``."""
    absent_since: dict[str, float] = {}
    found = []
    for line in lines:
        live = set(line["robots"])
        for robot in SIDE_A + SIDE_B:
            if robot in live:
                absent_since.pop(robot, None)
            else:
                absent_since.setdefault(robot, line["t"])
        for robot, pose in line["poses"].items():
            parent = pose[3]
            if pose[0] != "aligned" or parent is None or parent not in absent_since:
                continue
            # A pose is only as new as its stamp: judge poses published after the grace.
            if pose[4] - absent_since[parent] > grace_s:
                found.append(f"{robot} aligned through {parent} at t={line['t']:.1f}")
    return found


@pytest.mark.parametrize(
    "faults", [("bursts", "cut"), ("netem",)], ids=["bursts-then-cut", "netem"]
)
def test_a_lossy_link_never_aligns_through_the_dead_and_recovers(
    split_team, faults: tuple[str, ...]
) -> None:
    """One team meets each fault in turn (one start-up for all: they cost the suite's time)."""
    if "netem" in faults and (missing := netem_missing()) is not None:
        pytest.skip(missing)
    lab, watched, _ = split_team
    watched_: Watched = watched
    graph = load_team_file(examples.path("zigzag6")).graph
    optimal = build_control_graph(graph).anchor
    everyone = SIDE_A + SIDE_B
    lease_s = LEASE_MS / 1000.0

    merged = merged_under(optimal, everyone)

    watched_.wait(merged, 90.0, "the team aligned under the optimal anchor")
    for how in faults:
        start = time.time()
        lossy_for(lab, how, LOSSY_S, random.Random(14))
        clean = time.time()
        took = watched_.wait(merged, lease_s + 2.0 + 8.0, f"the team back after {how}")
        during = watched_.since(start)
        alarms = false_alarms([line for line in during if line["t"] <= clean + lease_s])
        share = {"netem": "30 % + 200 ms", "cut": "link down"}.get(
            how, f"{SHARE:.0%} of {BURST_S} s bursts"
        )
        print(
            f"\n{how} ({share}): {alarms} {'' if how == 'cut' else 'false '}'robot gone' alarms "
            f"in {LOSSY_S:.0f} s, lease {LEASE_MS} ms"
        )
        assert dead_parent_violations(during, lease_s + 1.0) == [], how
        assert took <= lease_s + 2.0, f"back in the optimal frame {took:.1f} s after {how} ended"
        last = watched_.last()
        assert last is not None and last["graph"]["coordinator"] == "1"
