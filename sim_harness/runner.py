"""Run a scenario trial: real agent processes against the simulated world, errors measured.

This process plays the world: it owns simulated time and ground truth, moves the robots, and
publishes every robot's detections on the same keys a real robot's perception would use. The
team is real: one ``ctrlgraph agent`` process per robot, on the embedded Zenoh peer default
(they connect to this process's session and find each other by gossip). Meanwhile it watches the
team over Zenoh, samples each robot's latest estimate at every world step and compares it with
ground truth at the estimate's own simulated time.

Simulated time runs at ``rtf`` times the wall clock. A trial first waits, robots standing still,
until the team has formed (every robot aligned under one stable graph); motion and measurement
start then, for ``duration_s`` simulated seconds.
"""

from __future__ import annotations

import asyncio
import math
import os
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ctrlgraph.observer import TeamObserver
from protocol import keys
from protocol.messages import Message, Pose, encode
from protocol.zenoh_transport import ZenohOptions, open_transport
from sim_harness.evaluation import ErrorLog
from sim_harness.processes import free_port, spawn, stop
from sim_harness.scenarios import Scenario
from sim_harness.world import World

__all__ = ["SimOptions", "TrialResult", "run_trial"]

STALE_SAMPLE_S = 1.0  # an estimate older than this (simulated) counts as unaligned


@dataclass(frozen=True)
class SimOptions:
    """How trials run."""

    duration_s: float
    rtf: float = 1.0
    rate_hz: float = 10.0
    lease_ms: int = 1000
    warmup_timeout_s: float = 60.0
    settle_s: float = 1.0
    agent_args: tuple[str, ...] = ()
    agent_log_level: str = "warning"
    # "mesh": embedded peers, gossip builds a full mesh (the default: no router anywhere).
    # "router": this process is a Zenoh router and the agents are clients -- one link each,
    # which is what large teams need (a full mesh of K peers costs every agent K links).
    topology: str = "mesh"


@dataclass
class TrialResult:
    """What one trial measured."""

    strategy: str
    seed: int
    anchors: Counter[str] = field(default_factory=Counter)
    anchor_changes: list[tuple[float, str, int]] = field(default_factory=list)
    formed_after_s: float | None = None
    epochs: int = 0
    measured_wall_s: float = 0.0  # wall-clock time of the measured window
    agent_cpu_s: list[float] = field(default_factory=list)  # per agent, during that window


def _cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a process so far (Linux /proc; 0 if unavailable)."""
    try:
        fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()  # noqa: SIM115
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


async def run_trial(
    scenario: Scenario,
    strategy: str,
    seed: int,
    options: SimOptions,
    log: ErrorLog,
    *,
    recorder: Any = None,
    time_offset: float = 0.0,
    progress: Callable[[float, str], None] | None = None,
) -> TrialResult:
    """Run one trial of ``scenario`` under ``strategy`` (``min-id`` or ``optimal``)."""
    team = f"sim{os.getpid()}x{seed % 100000}{strategy.replace('-', '')}"
    world = World(scenario.team, seed=seed, motion=scenario.motion, dims=scenario.dims)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    mode = "router" if options.topology == "router" else "peer"
    transport = await open_transport(
        ZenohOptions(
            mode=mode, listen=(endpoint,), multicast_scouting=False, lease_ms=options.lease_ms
        )
    )
    result = TrialResult(strategy, seed)
    clock = {"sim": 0.0, "start": math.inf}
    latest: dict[str, Pose] = {}

    def on_message(key: str, message: Message) -> None:
        if isinstance(message, Pose):
            latest[message.robot] = message
        if recorder is not None:
            recorder.on_message(key, message, stamp=time_offset + clock["sim"])

    observer = TeamObserver(transport, team, on_message=on_message)
    observer.start()
    agents: list[subprocess.Popen[bytes]] = []
    python = sys.executable
    for robot in world.robots:
        command = [python, "-m", "ctrlgraph", "agent", "--team", team, "--id", robot]
        command += ["--strategy", strategy, "--dims", str(world.dims), *options.agent_args]
        if options.topology == "router":
            command += ["--mode", "client", "--connect", endpoint]
        else:
            command += ["--connect", endpoint, "--listen", "tcp/127.0.0.1:0"]
        command += ["--lease-ms", str(options.lease_ms), "--log-level", options.agent_log_level]
        agents.append(spawn(command))
    step = 1.0 / options.rate_hz
    robots = world.robots
    last_sampled: dict[str, float] = {}
    wall_started = time.perf_counter()
    try:
        stable_since = time.perf_counter()
        last_epoch = -1
        next_wall = time.perf_counter()
        measuring = False
        measure_started = 0.0
        cpu_before: list[float] = []
        while True:
            now_wall = time.perf_counter()
            sim = clock["sim"]
            if measuring:
                world.advance(sim - clock["start"])
            for robot in robots:
                transport.publish(
                    keys.robot_key(team, robot, "detections"), encode(world.detections(robot, sim))
                )
            graph = observer.view.graph
            if graph is not None and graph.epoch != last_epoch:
                if result.anchor_changes == [] or result.anchor_changes[-1][1] != graph.anchor:
                    offset = sim - clock["start"] if measuring else -1.0
                    result.anchor_changes.append((offset, graph.anchor, graph.epoch))
                last_epoch = graph.epoch
                stable_since = now_wall
                result.epochs += 1
            if not measuring:
                formed = graph is not None and all(
                    (p := latest.get(r)) is not None
                    and p.state == "aligned"
                    and p.epoch == graph.epoch
                    for r in robots
                )
                waited = now_wall - wall_started
                if (
                    formed and now_wall - stable_since >= options.settle_s
                ) or waited > options.warmup_timeout_s:
                    measuring = True
                    measure_started = now_wall
                    cpu_before = [_cpu_seconds(a.pid) for a in agents]
                    clock["start"] = sim
                    result.formed_after_s = waited if formed else None
                    if recorder is not None:
                        recorder.event(
                            time_offset + sim,
                            f"{strategy}: measuring"
                            + (
                                f" (team formed after {waited:.1f} s)"
                                if formed
                                else " (team did not form)"
                            ),
                        )
                elif progress is not None:
                    progress(0.0, f"{strategy}: team forming ({waited:.0f} s)")
            else:
                elapsed = sim - clock["start"]
                _sample(
                    world,
                    robots,
                    latest,
                    last_sampled,
                    sim,
                    clock["start"],
                    elapsed,
                    log,
                    recorder,
                    time_offset,
                )
                if graph is not None:
                    result.anchors[graph.anchor] += 1
                if progress is not None:
                    progress(
                        min(1.0, elapsed / options.duration_s), f"{strategy}: t = {elapsed:5.1f} s"
                    )
                if elapsed >= options.duration_s:
                    result.measured_wall_s = time.perf_counter() - measure_started
                    result.agent_cpu_s = [
                        _cpu_seconds(a.pid) - before
                        for a, before in zip(agents, cpu_before, strict=True)
                    ]
                    break
            clock["sim"] = sim + step
            next_wall += step / options.rtf
            await asyncio.sleep(max(0.0, next_wall - time.perf_counter()))
            if any(a.poll() is not None for a in agents) and not measuring:
                raise RuntimeError("an agent process exited during start-up")
    finally:
        stop(agents)
        observer.close()
        await transport.close()
    return result


def _sample(
    world: World,
    robots: list[str],
    latest: dict[str, Pose],
    last_sampled: dict[str, float],
    sim: float,
    start: float,
    elapsed: float,
    log: ErrorLog,
    recorder: Any,
    time_offset: float,
) -> None:
    """One sample per robot per world step, from its latest estimate."""
    for robot in robots:
        pose = latest.get(robot)
        if pose is None or pose.state != "aligned" or pose.frame is None or pose.position is None:
            log.not_aligned(robot, elapsed)
            continue
        if sim - pose.stamp > STALE_SAMPLE_S:
            log.not_aligned(robot, elapsed)
            continue
        if pose.stamp <= last_sampled.get(robot, -math.inf) or pose.stamp < start:
            continue  # nothing new since the last step (or from before the measurement)
        last_sampled[robot] = pose.stamp
        log.lags_s.append(sim - pose.stamp)
        frame = pose.frame
        truth = world.truth_at(robot, frame, max(0.0, pose.stamp - start))
        error = float(np.linalg.norm(np.asarray(pose.position) - truth))
        log.aligned(robot, error, pose.hops, elapsed, pose.parent)
        if recorder is not None:
            recorder.log_truth(robot, world.truth(robot, frame), time_offset + sim)
            recorder.log_error(robot, error, time_offset + pose.stamp)
