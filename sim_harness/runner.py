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
import dataclasses
import math
import os
import subprocess
import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from coordinator.core import CoordinatorConfig
from ctrlgraph.runtime.inbox import lossy_policy
from ctrlgraph.runtime.observer import TeamObserver
from ctrlgraph.runtime.options import estimator_argv
from ctrlgraph.runtime.processes import agent_command, free_port, spawn, terminate
from ctrlgraph.runtime.zenoh_transport import ZenohOptions, ZenohTransport, open_transport
from protocol import keys
from protocol.messages import Message, Pose, encode
from sim_harness.evaluation import ErrorLog
from sim_harness.scenarios import Scenario
from sim_harness.world import World

__all__ = ["SimOptions", "TrialResult", "run_trial"]

STALE_SAMPLE_S = 1.0  # an estimate older than this (simulated) counts as unaligned

Progress = Callable[[float, str], None]


@dataclass(frozen=True)
class SimOptions:
    """How trials run.

    ``coordinator`` is every agent's coordinator configuration (its ``team``, ``candidate_id``
    and ``strategy`` are set per trial and robot).
    """

    duration_s: float
    rtf: float = 1.0
    rate_hz: float = 10.0
    lease_ms: int = 1000
    zenoh_config: str | None = None  # --config: a zenoh JSON5 file for every session
    warmup_timeout_s: float = 60.0
    settle_s: float = 1.0
    coordinator: CoordinatorConfig = field(
        default_factory=lambda: CoordinatorConfig(team="sim", candidate_id="sim")
    )
    agent_log_level: str = "warning"
    # "mesh": embedded peers, gossip builds a full mesh (the default: no router anywhere).
    # "router": this process is a Zenoh router and the agents are clients -- one link each,
    # which is what large teams need (a full mesh of K peers costs every agent K links).
    topology: str = "mesh"
    # Agents fed from ROS 2 topics, onto which a mirror process plays the world's perception
    # (docs/ros2.md); needs the ros2 extra.
    ros2: bool = False
    # AgentConfig fields every agent gets (estimator, correct_bias, gate_probability), passed
    # as flags (ctrlgraph.runtime.options.estimator_argv); empty: the agents' defaults.
    agent_settings: Mapping[str, Any] = field(default_factory=dict)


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
    measured_sim_s: float = 0.0  # simulated time of the same window
    agent_cpu_s: list[float] = field(default_factory=list)  # per agent, during that window
    # Samples the team published during that window, per topic (detections, the world's, left
    # out), as this process received them.
    messages: Counter[str] = field(default_factory=Counter)

    def cpu_percent(self) -> float | None:
        """Mean agent CPU over the measured window, in % of one core."""
        if not self.agent_cpu_s or self.measured_wall_s <= 0:
            return None
        return 100.0 * sum(self.agent_cpu_s) / len(self.agent_cpu_s) / self.measured_wall_s

    def achieved_rtf(self) -> float | None:
        """Simulated seconds per wall-clock second over the measured window.

        Below the requested ``rtf`` when the machine cannot keep up: the world then steps (and
        its perception runs) slower than asked, on the agents' wall clock.
        """
        if self.measured_wall_s <= 0 or self.measured_sim_s <= 0:
            return None
        return self.measured_sim_s / self.measured_wall_s

    def messages_per_s(self) -> dict[str, float] | None:
        """The team's messages per wall-clock second over the measured window, per topic."""
        if self.measured_wall_s <= 0:
            return None
        return {k: n / self.measured_wall_s for k, n in sorted(self.messages.items())}


def _cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a process so far (Linux /proc; 0 if unavailable)."""
    try:
        with open(f"/proc/{pid}/stat") as stat:
            fields = stat.read().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class _Trial:
    """One trial's state; :meth:`step` is one world step (see the module docstring)."""

    def __init__(
        self,
        scenario: Scenario,
        strategy: str,
        seed: int,
        options: SimOptions,
        log: ErrorLog,
        recorder: Any,
        time_offset: float,
        label: str | None = None,
    ) -> None:
        self.label = label or strategy
        tag = "".join(c for c in self.label.lower() if c.isalnum())[:24]
        self.team = f"sim{os.getpid()}x{seed % 100000}{tag}"
        self.world = World(scenario.team, seed=seed, motion=scenario.motion, dims=scenario.dims)
        self.strategy, self.options, self.log = strategy, options, log
        self.recorder, self.time_offset = recorder, time_offset
        self.result = TrialResult(strategy, seed)
        self.sim = 0.0
        self.start_sim = math.inf
        self.latest: dict[str, Pose] = {}
        self.last_sampled: dict[str, float] = {}
        self.last_epoch = -1
        self.measuring = False
        self.wall_started = self.stable_since = time.perf_counter()
        self.measure_started = 0.0
        self.cpu_before: list[float] = []
        self.agents: list[subprocess.Popen[bytes]] = []
        self.helpers: list[subprocess.Popen[bytes]] = []  # not agents: kept out of CPU figures
        self.counter: Any = None  # the subscription counting the team's messages

    # -- the team -------------------------------------------------------------------------------
    async def open(self) -> tuple[ZenohTransport, TeamObserver]:
        """Open this process's session, observe the team, start one agent per robot."""
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        router = self.options.topology == "router"
        transport = await open_transport(
            ZenohOptions(
                mode="router" if router else "peer",
                listen=(endpoint,),
                multicast_scouting=False,
                lease_ms=self.options.lease_ms,
                config_file=self.options.zenoh_config,
            )
        )
        observer = TeamObserver(transport, self.team, on_message=self._on_message)
        observer.start()
        self.counter = transport.subscribe(
            keys.team_wildcard(self.team),
            self._count,
            lossy=True,
            inbox=lossy_policy("message count"),
        )
        agents_zenoh = ZenohOptions(
            mode="client" if router else "peer",
            connect=(endpoint,),
            listen=() if router else ("tcp/127.0.0.1:0",),
            lease_ms=self.options.lease_ms,
            config_file=self.options.zenoh_config,
        )
        # One BLAS thread per agent: the fused estimator's small solves are slower with more
        # threads on a shared machine (docs/fusion.md, Cost), and the agents inherit this.
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
        for robot in self.world.robots:
            coordinator = dataclasses.replace(
                self.options.coordinator,
                team=self.team,
                candidate_id=robot,
                strategy=self.strategy,  # type: ignore[arg-type]
            )
            arguments: dict[str, Any] = {
                "zenoh": agents_zenoh,
                "coordinator": coordinator,
                "dims": self.world.dims,
                "log_level": self.options.agent_log_level,
            }
            if self.options.ros2:
                from ctrlgraph.ros2.commands import ros2_agent_command

                command = ros2_agent_command(self.team, robot, sim_time=True, **arguments)
            else:
                command = agent_command(self.team, robot, **arguments)
                if self.options.agent_settings:
                    command += estimator_argv(self.options.agent_settings)
            self.agents.append(spawn(command))
        if self.options.ros2:
            from ctrlgraph.ros2.commands import ros2_mirror_command

            mirror = ros2_mirror_command(
                self.team,
                zenoh=agents_zenoh,
                play_perception=True,
                publish_clock=True,
                log_level=self.options.agent_log_level,
            )
            self.helpers.append(spawn(mirror))
        return transport, observer

    def _count(self, key: str, payload: bytes) -> None:
        if self.measuring:
            topic = key.rsplit("/", 1)[-1] if "/robot/" in key else key.split("/")[2]
            if topic != "detections":
                self.result.messages[topic] += 1

    def _on_message(self, key: str, message: Message) -> None:
        if isinstance(message, Pose):
            self.latest[message.robot] = message
        if self.recorder is not None:
            self.recorder.on_message(key, message, stamp=self.time_offset + self.sim)

    # -- one world step ---------------------------------------------------------------------------
    def step(self, transport: ZenohTransport, observer: TeamObserver) -> bool:
        """Advance the world, publish detections, follow the team; ``True`` when done."""
        if self.measuring:
            self.world.advance(self.sim - self.start_sim)
        for robot in self.world.robots:
            payload = encode(self.world.detections(robot, self.sim))
            transport.publish(keys.robot_key(self.team, robot, "detections"), payload)
        self._follow_graph(observer)
        return self._measure(observer) if self.measuring else self._warm_up(observer)

    def _follow_graph(self, observer: TeamObserver) -> None:
        graph = observer.view.graph
        if graph is None or graph.epoch == self.last_epoch:
            return
        changes = self.result.anchor_changes
        if not changes or changes[-1][1] != graph.anchor:
            offset = self.sim - self.start_sim if self.measuring else -1.0
            changes.append((offset, graph.anchor, graph.epoch))
        self.last_epoch = graph.epoch
        self.stable_since = time.perf_counter()
        self.result.epochs += 1

    def _warm_up(self, observer: TeamObserver) -> bool:
        graph = observer.view.graph
        formed = graph is not None and all(
            (pose := self.latest.get(robot)) is not None
            and pose.state == "aligned"
            and pose.epoch == graph.epoch
            for robot in self.world.robots
        )
        now = time.perf_counter()
        waited = now - self.wall_started
        settled = formed and now - self.stable_since >= self.options.settle_s
        if settled or waited > self.options.warmup_timeout_s:
            self.measuring = True
            self.measure_started = now
            self.cpu_before = [_cpu_seconds(agent.pid) for agent in self.agents]
            self.start_sim = self.sim
            self.result.formed_after_s = waited if formed else None
            if self.recorder is not None:
                how = f"team formed after {waited:.1f} s" if formed else "team did not form"
                self.recorder.event(self.time_offset + self.sim, f"{self.label}: measuring ({how})")
        return False

    def _measure(self, observer: TeamObserver) -> bool:
        elapsed = self.sim - self.start_sim
        self._sample(elapsed)
        graph = observer.view.graph
        if graph is not None:
            self.result.anchors[graph.anchor] += 1
        if elapsed < self.options.duration_s:
            return False
        self.result.measured_wall_s = time.perf_counter() - self.measure_started
        self.result.measured_sim_s = elapsed
        self.result.agent_cpu_s = [
            _cpu_seconds(agent.pid) - before
            for agent, before in zip(self.agents, self.cpu_before, strict=True)
        ]
        return True

    def _sample(self, elapsed: float) -> None:
        """One sample per robot per world step, from its latest estimate."""
        sim, start, log = self.sim, self.start_sim, self.log
        for robot in self.world.robots:
            pose = self.latest.get(robot)
            if (
                pose is None
                or pose.state != "aligned"
                or pose.frame is None
                or pose.position is None
                or sim - pose.stamp > STALE_SAMPLE_S
            ):
                log.not_aligned(robot, elapsed)
                continue
            if pose.stamp <= self.last_sampled.get(robot, -math.inf) or pose.stamp < start:
                continue  # nothing new since the last step (or from before the measurement)
            self.last_sampled[robot] = pose.stamp
            log.lags_s.append(sim - pose.stamp)
            truth = self.world.truth_at(robot, pose.frame, max(0.0, pose.stamp - start))
            error = float(np.linalg.norm(np.asarray(pose.position) - truth))
            fused = getattr(pose, "estimator", "tree") == "fused"
            log.aligned(robot, error, pose.hops, elapsed, pose.parent, fused=fused)
            if self.recorder is not None:
                stamp = self.time_offset + sim
                self.recorder.log_truth(robot, self.world.truth(robot, pose.frame), stamp)
                self.recorder.log_error(robot, error, self.time_offset + pose.stamp)

    def progress(self, report: Progress) -> None:
        """Tell ``report`` how far the trial is."""
        if self.measuring:
            elapsed = self.sim - self.start_sim
            fraction = min(1.0, elapsed / self.options.duration_s)
            report(fraction, f"{self.label}: t = {elapsed:5.1f} s")
        else:
            waited = time.perf_counter() - self.wall_started
            report(0.0, f"{self.label}: team forming ({waited:.0f} s)")


async def run_trial(
    scenario: Scenario,
    strategy: str,
    seed: int,
    options: SimOptions,
    log: ErrorLog,
    *,
    recorder: Any = None,
    time_offset: float = 0.0,
    progress: Progress | None = None,
    label: str | None = None,
) -> TrialResult:
    """Run one trial of ``scenario`` under ``strategy`` (``min-id`` or ``optimal``)."""
    trial = _Trial(scenario, strategy, seed, options, log, recorder, time_offset, label)
    transport, observer = await trial.open()
    step = 1.0 / options.rate_hz
    next_wall = time.perf_counter()
    try:
        while not trial.step(transport, observer):
            if progress is not None:
                trial.progress(progress)
            trial.sim += step
            next_wall += step / options.rtf
            await asyncio.sleep(max(0.0, next_wall - time.perf_counter()))
            if not trial.measuring and any(a.poll() is not None for a in trial.agents):
                raise RuntimeError("an agent process exited during start-up")
    finally:
        terminate(trial.agents + trial.helpers)
        if trial.counter is not None:
            trial.counter.close()
        observer.close()
        await transport.close()
    return trial.result
