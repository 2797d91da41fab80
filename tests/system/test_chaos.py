"""A short seeded chaos run (``benchmarks/chaos.py``) breaks no invariant; the observer's checks.

The run: five robots, each agent in its own network namespace, one episode of every fault type
(SIGKILL and restart of an agent, of the coordinator, of both in the race of issue 14,
SIGSTOP/SIGCONT, a partition and its heal, packet loss), checked all along by the independent
stock Zenoh + msgpack observer (``benchmarks/chaos_observer.py``): zero safety violations
(liveness is reported: see the test). Skipped with the reason where
namespaces cannot be made (not root, no iproute2).

The observer's own checks are tested first on hand-made wire bodies, so that "zero violations"
means something: each invariant is shown to fire.
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path
from typing import Any

import msgpack
import pytest

from benchmarks.chaos import FAULTS, ChaosConfig, run_chaos
from benchmarks.chaos_observer import Observer, natural_key
from tests.netlab import unavailable

REASON = unavailable()


def envelope(kind: str, body: dict[str, Any]) -> bytes:
    packed: bytes = msgpack.packb({"v": 1, "kind": kind, "body": body}, use_bin_type=True)
    return packed


def graph(epoch: int, coordinator: str, members: list[str], term: int | None = None) -> bytes:
    body: dict[str, Any] = {
        "epoch": epoch,
        "coordinator": coordinator,
        "anchor": members[0],
        "parents": {m: {"parent": members[0], "config": "kinect_rgbd"} for m in members[1:]},
        "frames": [{"anchor": members[0], "members": members}],
        "members": members,
        "objective": "error",
        "criterion": "mean",
        "policy": "neutral",
        "strategy": "optimal",
        "stamp": time.time(),
    }
    if term is not None:
        body["term"] = term
    return envelope("control_graph", body)


def pose(
    robot: str, epoch: int, parent: str | None, state: str = "aligned", term: int = 0
) -> bytes:
    body = {
        "robot": robot,
        "frame": "1",
        "epoch": epoch,
        "term": term,
        "parent": parent,
        "position": [0.0, 0.0],
        "covariance": [[1e-4, 0.0], [0.0, 1e-4]],
        "hops": 1,
        "state": state,
        "stamp": 0.0,
    }
    return envelope("pose", body)


def observer_with(robots: list[str]) -> Observer:
    seen = Observer("t", lease_s=1.0, rejoin_deadline_s=5.0)
    for robot in robots:
        seen.on_token(f"ctrlgraph/t/alive/robot/{robot}", True, 0.0)
        seen.on_token(f"ctrlgraph/t/alive/coordinator/{robot}", True, 0.0)
    return seen


def followed_epoch(seen: Observer) -> int | None:
    return None if seen.followed is None else seen.followed.epoch


def kinds(seen: Observer) -> list[str]:
    return [v["invariant"] for v in seen.violations]


def test_natural_order_of_ids() -> None:
    assert sorted(["10", "9", "r10", "r9", "a"], key=natural_key) == ["9", "10", "a", "r9", "r10"]


def test_two_graphs_with_one_identity_are_a_violation_in_either_layout() -> None:
    old = observer_with(["1", "2", "3"])
    old.on_graph("ctrlgraph/t/control_graph", graph(11, "1", ["1", "2", "3"]), 1.0)
    old.on_graph("ctrlgraph/t/control_graph", graph(11, "1", ["1", "2", "3"]), 2.0)  # repeated
    assert kinds(old) == []
    old.on_graph("ctrlgraph/t/control_graph", graph(11, "3", ["3", "2"]), 3.0)  # issue 14
    assert kinds(old) == ["same-identity"]
    fenced = observer_with(["1", "2", "3"])
    fenced.on_graph("ctrlgraph/t/control_graph/1", graph(11, "1", ["1", "2"], term=5), 1.0)
    fenced.on_graph("ctrlgraph/t/control_graph/3", graph(11, "3", ["3", "2"], term=5), 2.0)
    assert kinds(fenced) == []  # (term, epoch, coordinator) differ
    fenced.on_graph("ctrlgraph/t/control_graph/3", graph(11, "3", ["3"], term=5), 3.0)
    assert kinds(fenced) == ["same-identity"]


def test_the_acceptance_rule_follows_only_the_elected_and_only_forwards() -> None:
    seen = observer_with(["2", "10"])
    seen.on_graph("ctrlgraph/t/control_graph/10", graph(9, "10", ["2", "10"], term=1), 1.0)
    assert followed_epoch(seen) is None  # 2 < 10: 10 is not elected
    seen.on_graph("ctrlgraph/t/control_graph/2", graph(3, "2", ["2", "10"], term=1), 1.0)
    assert followed_epoch(seen) == 3
    seen.on_graph("ctrlgraph/t/control_graph/2", graph(2, "2", ["2"], term=1), 2.0)
    assert followed_epoch(seen) == 3 and seen.elected_backwards == 1
    for now in (2.0, 3.0, 4.0, 5.5):  # refused for longer than the lease + 2 s
        seen.periodic(now)
    assert kinds(seen) == ["stuck"]


def test_poses_going_backwards_and_parents_dead_or_across_a_partition() -> None:
    seen = observer_with(["1", "2", "3"])
    seen.on_pose("ctrlgraph/t/robot/2/pose", pose("2", 5, "1"), 1.0)
    seen.on_pose("ctrlgraph/t/robot/2/pose", pose("2", 4, "1"), 1.1)
    assert kinds(seen) == ["pose-backwards"]
    seen.on_command({"alive": ["1", "2", "3"], "restarted": ["2"]}, 1.2)  # a new process
    seen.on_pose("ctrlgraph/t/robot/2/pose", pose("2", 0, None, "waiting"), 1.3)
    assert kinds(seen) == ["pose-backwards"]
    seen.on_token("ctrlgraph/t/alive/robot/1", False, 2.0)
    seen.on_pose("ctrlgraph/t/robot/2/pose", pose("2", 6, "1"), 2.5)  # within the lease + 1 s
    assert kinds(seen) == ["pose-backwards"]
    seen.on_pose("ctrlgraph/t/robot/2/pose", pose("2", 6, "1"), 4.1)
    assert kinds(seen) == ["pose-backwards", "dead-parent"]
    seen.on_command({"alive": ["2", "3"], "partition": [["2"], ["3"]]}, 5.0)
    seen.on_pose("ctrlgraph/t/robot/3/pose", pose("3", 6, "2"), 6.0)
    assert kinds(seen)[-1] == "dead-parent"
    seen.on_pose("ctrlgraph/t/robot/3/pose", pose("3", 6, "2"), 7.1)
    assert kinds(seen)[-1] == "cross-partition"
    seen.on_command({"alive": ["2", "3"], "lossy": ["2"]}, 8.0)
    seen.on_token("ctrlgraph/t/alive/robot/2", False, 8.0)
    seen.on_pose("ctrlgraph/t/robot/3/pose", pose("3", 6, "2"), 10.5)
    assert [s["invariant"] for s in seen.suspects] == ["dead-parent"]  # a lossy parent


def test_a_connected_team_under_two_graphs_is_a_split() -> None:
    seen = observer_with(["1", "2"])
    seen.on_command({"alive": ["1", "2"]}, 0.0)
    for now in (0.5, 1.5, 2.5, 3.5, 4.5, 5.5):
        seen.on_pose("ctrlgraph/t/robot/1/pose", pose("1", 6, None, term=7), now)
        seen.on_pose("ctrlgraph/t/robot/2/pose", pose("2", 7, None, term=8), now)
        seen.periodic(now)
    assert kinds(seen) == ["split"]
    assert seen.violations[0]["class"] == "liveness"


def test_realigned_means_every_expected_robot_aligned_under_the_followed_graph() -> None:
    seen = observer_with(["1", "2"])
    seen.on_graph("ctrlgraph/t/control_graph/1", graph(4, "1", ["1", "2"], term=7), 0.5)
    seen.on_command({"alive": ["1", "2"], "mark": "m"}, 0.6)
    seen.on_pose("ctrlgraph/t/robot/1/pose", pose("1", 4, None, term=7), 0.7)
    assert not seen.realigned(0.8)
    seen.on_pose("ctrlgraph/t/robot/2/pose", pose("2", 3, "1", term=7), 0.8)
    assert not seen.realigned(0.9)  # robot 2 is still under epoch 3
    seen.on_pose("ctrlgraph/t/robot/2/pose", pose("2", 4, "1", term=7), 0.9)
    assert seen.realigned(1.0)
    assert not seen.realigned(2.5)  # poses no longer fresh


@pytest.mark.slow
@pytest.mark.skipif(REASON is not None, reason=REASON or "")
def test_a_short_seeded_chaos_run_breaks_no_invariant(tmp_path: Path) -> None:
    config = ChaosConfig(
        robots=5,
        episodes=len(FAULTS),
        seed=14,
        hold_scale=0.6,
        out_dir=tmp_path,
        log=lambda line: None,
    )
    result = run_chaos(config)
    assert {e["fault"] for e in result["episodes"]} == set(FAULTS)
    safety = [v for v in result["violations"] if v.get("class") != "liveness"]
    assert safety == [], (safety, tmp_path)
    # Liveness (restarted robots aligned again within 30 s, one graph for a connected team, the
    # team re-aligned after each fault) is reported, not asserted: two Zenoh defects reproduced
    # without project code by benchmarks/chaos_probe.py (a peer not seeing a resumed peer
    # again; a subscription declared during a stall never matched) leave a team split or a
    # robot waiting in some runs here (docs/benchmarks.md). ``./run bench chaos`` counts them.
    late = [v for v in result["violations"] if v.get("class") == "liveness"]
    late += [e for e in result["episodes"] if e["realign_after_end_s"] is None]
    late += [e for e in result["episodes"] if None in e.get("rejoin_s", {}).values()]
    if late:
        warnings.warn(f"chaos liveness: {late} ({tmp_path})", stacklevel=1)
