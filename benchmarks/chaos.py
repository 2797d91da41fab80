"""A chaos run: a team under a seeded schedule of real faults, checked by an independent observer.

    ./run bench chaos [--robots 10] [--duration 180] [--seed 1] [--json out/chaos.json]
                      [--episodes N] [--lease-ms 1000] [--code REV] [--out DIR]

Every robot's agent runs in its own Linux network namespace (``tests/netlab.py``: one router
namespace joins them all), the simulated world and the observer in one more. The team is a ring
of robots facing its centre, each sensing the three across the ring (:func:`ring_team`):
strongly connected, so losing any one robot leaves one frame. Each agent listens on a fixed
endpoint of its namespace and lists every other agent as ``--connect`` (retried), so links come
back after a heal or a restart (docs/operations.md, "partitions that heal").

The schedule (``random.Random(seed)``) runs *episodes* one after the other, the fault types in a
fresh random order every round, so a short run meets each type:

- ``kill_agent``: SIGKILL an agent that is not the coordinator, restart it 1-4 s later;
- ``kill_coordinator``: SIGKILL the elected coordinator (the lowest live id) right after it was
  heard announcing, restart it 1-4 s later;
- ``double_kill``: the race of issue 14 -- SIGKILL an ordinary robot, then the coordinator the
  moment its first graph without that robot is heard; restart both 1-4 s later;
- ``stop``: SIGSTOP an agent (the coordinator half of the time) for 0.5-3 s -- mostly past the
  lease -- then SIGCONT;
- ``partition``: split the robots in two random groups, one robot alone at times (``prohibit``
  routes both ways; the world and the observer still reach both) for 3-8 s, then heal;
- ``loss``: 20-40 % packet loss (and 0-100 ms delay) on one or two robots' links for 3-8 s,
  with ``tc netem``; where the kernel has no netem qdisc (this machine: "Specified qdisc kind is
  unknown"), the link is blackholed (``NetLab.blackhole``) for each 0.2 s burst with that
  probability instead -- loss in bursts, as a fading radio, and no added delay.

Run ``--code REV`` to run the team from ``git archive REV`` (the observer is the same), e.g. the
protocol before and after a change.

After each action the driver tells the observer (``benchmarks/chaos_observer.py``, stock Zenoh +
msgpack only) which robots should be alive, the partition and the lossy links; the observer
checks the invariants all along and reports when the team is re-aligned. The driver waits for
that (60 s at most) before the next episode. Reported per fault type: faults injected, invariant
violations, time to a re-aligned team after the fault and after its end (p50/p95), restarted
robots' time to re-align, and the messages the agents dropped by validation (from their logs:
first-of-kind lines and their 60 s summaries, so a lower bound for processes killed early).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import random
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from coordinator.core import CoordinatorConfig
from ctrlgraph.runtime.processes import agent_command, terminate
from ctrlgraph.runtime.zenoh_transport import ZenohOptions
from sim_harness.static_world import world_command
from tests.netlab import NetLab, unavailable

__all__ = ["FAULTS", "ChaosConfig", "main", "ring_team", "run_chaos"]

ROOT = Path(__file__).resolve().parents[1]
OBSERVER = Path(__file__).resolve().with_name("chaos_observer.py")
FAULTS = ("kill_agent", "kill_coordinator", "double_kill", "stop", "partition", "loss")
PORT = 7447
OBSERVER_PORT = 7448


def ring_team(count: int, name: str) -> dict[str, Any]:
    """``count`` Kinect robots on a circle of 0.7 m radius, each facing the centre."""
    robots = []
    for k in range(count):
        angle = 2.0 * math.pi * k / count
        x, y = 0.7 * math.cos(angle), 0.7 * math.sin(angle)
        yaw = math.atan2(-y, -x)
        robots.append({"id": str(k + 1), "pose": [round(x, 4), round(y, 4), round(yaw, 6)],
                       "type": "kinect"})  # fmt: skip
    return {
        "team": name,
        "description": f"{count} robots on a ring facing its centre (benchmarks/chaos.py)",
        "robots": robots,
    }


def natural(identifier: str) -> tuple[Any, ...]:
    return tuple(
        (0, int(run), "") if k % 2 else (1, 0, run)
        for k, run in enumerate(re.split(r"(\d+)", identifier))
        if run
    )


@dataclass
class ChaosConfig:
    """One chaos run."""

    robots: int = 10
    duration_s: float = 180.0
    episodes: int | None = None  # stop after this many episodes (else after duration_s)
    seed: int = 1
    lease_ms: int = 1000
    out_dir: Path = ROOT / "out" / "chaos"
    realign_deadline_s: float = 60.0
    rejoin_deadline_s: float = 30.0
    hold_scale: float = 1.0  # shorter faults for the test suite's case
    code: Path | None = None  # run the team from this copy of the code (default: this tree)
    faults: tuple[str, ...] = FAULTS  # the fault types to draw from
    log: Callable[[str], None] = print


@dataclass
class Agent:
    robot: str
    host: str
    command: list[str]
    proc: subprocess.Popen[bytes] | None = None
    instance: int = 0
    stopped: bool = False
    logs: list[Path] = field(default_factory=list)


class ObserverLink:
    """The observer process: commands in on stdin, JSON lines out, waited on by condition."""

    def __init__(self, command: list[str], log_path: Path) -> None:
        self.stderr = log_path.open("wb")
        self.proc = subprocess.Popen(
            command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.stderr,
            text=True, cwd=ROOT,
        )  # fmt: skip
        self.lines: list[dict[str, Any]] = []
        self.cond = threading.Condition()
        self.raw = (log_path.with_suffix(".jsonl")).open("w")
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def close(self) -> None:
        """After the process ended: let the reader finish, close every file."""
        self.reader.join(timeout=5.0)
        for stream in (self.proc.stdin, self.proc.stdout):
            if stream is not None and not stream.closed:
                with contextlib.suppress(OSError):
                    stream.close()
        self.raw.close()
        self.stderr.close()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for text in self.proc.stdout:
            self.raw.write(text)
            try:
                line = json.loads(text)
            except ValueError:
                continue
            with self.cond:
                self.lines.append(line)
                self.cond.notify_all()
        with self.cond:
            self.lines.append({"type": "eof"})
            self.cond.notify_all()

    def send(self, command: dict[str, Any]) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(json.dumps(command) + "\n")
        self.proc.stdin.flush()

    def wait(
        self, predicate: Callable[[dict[str, Any]], bool], timeout_s: float, start: int = 0
    ) -> dict[str, Any] | None:
        """The first line from index ``start`` on that satisfies ``predicate`` (or None)."""
        deadline = time.monotonic() + timeout_s
        with self.cond:
            k = start
            while True:
                while k < len(self.lines):
                    line = self.lines[k]
                    k += 1
                    if predicate(line):
                        return line
                    if line.get("type") == "eof":
                        return None
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self.cond.wait(left)

    def mark(self) -> int:
        with self.cond:
            return len(self.lines)

    def finish(self, timeout_s: float = 15.0) -> dict[str, Any] | None:
        if self.proc.stdin is not None and not self.proc.stdin.closed:
            self.proc.stdin.close()
        summary = self.wait(lambda line: line.get("type") == "summary", timeout_s)
        return summary


BURST_S = 0.2


class Flapper:
    """Packet loss without netem: each robot's link is blackholed for a random share of bursts.

    Every :data:`BURST_S` each lossy robot's traffic is dropped for the next burst with
    probability ``loss`` (seeded), so a fraction ``loss`` of the time it loses everything -- in
    bursts, as a radio fading in and out does, rather than packet by packet.
    """

    def __init__(self, lab: NetLab, robots: Sequence[str], loss: float, seed: int) -> None:
        self.lab, self.robots, self.loss = lab, list(robots), loss
        self.rng = random.Random(seed)
        self.down: set[str] = set()
        self.bursts = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            for robot in self.robots:
                drop = self.rng.random() < self.loss
                if drop != (robot in self.down):
                    self.lab.blackhole(f"r{robot}", on=drop)
                    (self.down.add if drop else self.down.discard)(robot)
                self.bursts += drop
            self._stop.wait(BURST_S)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()
        for robot in list(self.down):
            self.lab.blackhole(f"r{robot}", on=False)
        self.down.clear()


def _percentile(values: Sequence[float], q: float) -> float | None:
    if not values:
        return None
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, max(0, round(q * (len(ordered) - 1))))]


class Chaos:
    """The processes, the faults and the bookkeeping of one run."""

    def __init__(self, config: ChaosConfig, lab: NetLab) -> None:
        self.config = config
        self.lab = lab
        self.rng = random.Random(config.seed)
        self.team = f"chaos{os.getpid() % 100000}"
        self.ids = [str(k) for k in range(1, config.robots + 1)]
        self.out = config.out_dir
        self.out.mkdir(parents=True, exist_ok=True)
        self.procs: list[subprocess.Popen[Any]] = []
        self.commands = (self.out / "commands.jsonl").open("w")
        self.files: list[Any] = [self.commands]  # log files, closed at the end
        self.agents: dict[str, Agent] = {}
        self.partition: list[list[str]] | None = None
        self.lossy: list[str] = []
        self.episodes: list[dict[str, Any]] = []
        self.observer: ObserverLink | None = None

    # -- processes -------------------------------------------------------------------------
    def code(self) -> dict[str, Any]:
        """Where the team's processes import ctrlgraph from (``cwd`` and ``PYTHONPATH``)."""
        if self.config.code is None:
            return {"cwd": ROOT}
        env = dict(os.environ, PYTHONPATH=str(self.config.code))
        return {"cwd": self.config.code, "env": env}

    def host(self, robot: str) -> str:
        return f"r{robot}"

    def endpoint(self, robot: str) -> str:
        return f"tcp/{self.lab.address(self.host(robot))}:{PORT}"

    def start(self) -> None:
        lease = self.config.lease_ms
        seed = f"tcp/{self.lab.address('W')}:{PORT}"
        team_file = self.out / f"ring{len(self.ids)}.json"
        team_file.write_text(json.dumps(ring_team(len(self.ids), self.team), indent=1))
        world = world_command(
            team_file, team=self.team, seed=self.config.seed, rate_hz=10.0,
            zenoh=ZenohOptions(listen=(seed,), lease_ms=lease),
        )  # fmt: skip
        world_log = (self.out / "world.log").open("wb")
        self.files.append(world_log)
        self.procs.append(
            subprocess.Popen(
                self.lab.command("W", world), stdout=world_log, stderr=world_log, **self.code()
            )
        )
        observer = [sys.executable, str(OBSERVER), "--team", self.team, "--connect", seed]
        for robot in self.ids:
            observer += ["--connect", self.endpoint(robot)]
        observer += ["--listen", f"tcp/{self.lab.address('W')}:{OBSERVER_PORT}"]
        observer += ["--lease-ms", str(lease)]
        observer += ["--rejoin-deadline-s", str(self.config.rejoin_deadline_s)]
        self.observer = ObserverLink(self.lab.command("W", observer), self.out / "observer.log")
        self.procs.append(self.observer.proc)
        if self.observer.wait(lambda line: line.get("type") == "ready", 60.0) is None:
            raise RuntimeError("the observer did not start (see observer.log)")
        for robot in self.ids:
            others = tuple(self.endpoint(r) for r in self.ids if r != robot)
            zenoh = ZenohOptions(
                listen=(self.endpoint(robot),), connect=(seed, *others), lease_ms=lease
            )
            coordinator = CoordinatorConfig(team=self.team, candidate_id=robot)
            command = agent_command(
                self.team, robot, zenoh=zenoh, coordinator=coordinator, robot_type="kinect",
                log_level="info",
            )  # fmt: skip
            agent = Agent(robot, self.host(robot), self.lab.command(self.host(robot), command))
            self.agents[robot] = agent
            self.spawn(agent)

    def spawn(self, agent: Agent) -> None:
        agent.instance += 1
        path = self.out / f"agent-{agent.robot}-{agent.instance}.log"
        agent.logs.append(path)
        log = path.open("wb")
        self.files.append(log)
        agent.proc = subprocess.Popen(agent.command, stdout=log, stderr=log, **self.code())
        agent.stopped = False
        self.procs.append(agent.proc)

    def running(self) -> list[str]:
        return [
            r
            for r, a in self.agents.items()
            if a.proc is not None and a.proc.poll() is None and not a.stopped
        ]

    def coordinator(self) -> str:
        return min(self.running(), key=natural)

    def tell(self, mark: str, **extra: Any) -> None:
        assert self.observer is not None
        command = {
            "alive": self.running(),
            "partition": self.partition,
            "lossy": self.lossy,
            "mark": mark,
            **extra,
        }
        self.observer.send(command)
        self.commands.write(json.dumps({"t": time.time(), **command}) + "\n")
        self.commands.flush()

    def kill(self, robot: str) -> None:
        agent = self.agents[robot]
        assert agent.proc is not None
        agent.proc.send_signal(signal.SIGKILL)
        agent.proc.wait()

    def restart(self, robot: str, mark: str) -> None:
        agent = self.agents[robot]
        self.tell(mark, alive=[*self.running(), robot], restarted=[robot])
        self.spawn(agent)

    def stop_process(self, robot: str) -> None:
        agent = self.agents[robot]
        assert agent.proc is not None
        agent.proc.send_signal(signal.SIGSTOP)
        agent.stopped = True

    def cont(self, robot: str) -> None:
        agent = self.agents[robot]
        assert agent.proc is not None
        agent.proc.send_signal(signal.SIGCONT)
        agent.stopped = False

    def close(self) -> None:
        for agent in self.agents.values():
            if agent.proc is not None and agent.stopped:
                agent.proc.send_signal(signal.SIGCONT)
        terminate(self.procs, grace_s=10.0)
        if self.observer is not None:
            self.observer.close()
        for file in self.files:
            file.close()

    # -- the schedule ----------------------------------------------------------------------
    def hold(self, low: float, high: float) -> float:
        return round(self.rng.uniform(low, high) * self.config.hold_scale, 2)

    def episode(self, number: int, fault: str) -> dict[str, Any]:
        obs = self.observer
        assert obs is not None
        rng = self.rng
        record: dict[str, Any] = {"n": number, "fault": fault}
        inject, recover = f"{number}:inject", f"{number}:recover"
        start = obs.mark()
        if fault in ("kill_agent", "kill_coordinator"):
            coordinator = self.coordinator()
            if fault == "kill_agent":
                target = rng.choice([r for r in self.running() if r != coordinator])
            else:
                target = coordinator
                heard = obs.wait(
                    lambda line: (
                        line.get("type") == "announce" and line.get("coordinator") == target
                    ),
                    5.0,
                    obs.mark(),
                )
                record["right_after_announcement"] = heard is not None
            hold = self.hold(1.0, 4.0)
            record.update(targets=[target], hold_s=hold, t_inject=time.time())
            self.kill(target)
            self.tell(inject)
            time.sleep(hold)  # the fault's duration, not a synchronisation
            record["t_recover"] = time.time()
            self.restart(target, recover)
            record["restarted"] = [target]
        elif fault == "double_kill":
            coordinator = self.coordinator()
            victim = rng.choice([r for r in self.running() if r != coordinator])
            hold = self.hold(1.0, 4.0)
            record.update(targets=[victim, coordinator], hold_s=hold, t_inject=time.time())
            seen = obs.mark()
            self.kill(victim)
            self.tell(inject)
            members = len(self.running())
            heard = obs.wait(
                lambda line: (
                    line.get("type") == "announce"
                    and line.get("coordinator") == coordinator
                    and bool(line.get("new"))
                    and line.get("members") == members
                ),
                10.0,
                seen,
            )
            record["right_after_announcement"] = heard is not None
            self.kill(coordinator)
            record["coordinator_killed_after_s"] = round(time.time() - record["t_inject"], 3)
            self.tell(f"{number}:inject2")
            time.sleep(hold)
            record["t_recover"] = time.time()
            self.tell(recover, alive=[*self.running(), victim, coordinator],
                      restarted=[victim, coordinator])  # fmt: skip
            self.spawn(self.agents[coordinator])
            self.spawn(self.agents[victim])
            record["restarted"] = [victim, coordinator]
        elif fault == "stop":
            coordinator = self.coordinator()
            target = coordinator if rng.random() < 0.5 else rng.choice(self.running())
            hold = round(rng.uniform(0.5, 3.0), 2)  # not scaled: mostly past the lease
            record.update(targets=[target], hold_s=hold, coordinator=target == coordinator)
            record["t_inject"] = time.time()
            self.stop_process(target)
            self.tell(inject)
            time.sleep(hold)
            record["t_recover"] = time.time()
            self.cont(target)
            self.tell(recover, resumed=[target])
            record["restarted"] = [target]
        elif fault == "partition":
            robots = list(self.ids)
            rng.shuffle(robots)
            cut = rng.randint(1, len(robots) - 1)  # one robot alone, too
            side_a = sorted(robots[:cut], key=natural)
            side_b = sorted(robots[cut:], key=natural)
            hold = self.hold(3.0, 8.0)
            record.update(targets=[side_a, side_b], hold_s=hold, t_inject=time.time())
            self.lab.partition([self.host(r) for r in side_a], [self.host(r) for r in side_b])
            self.partition = [side_a, side_b]
            self.tell(inject)
            time.sleep(hold)
            record["t_recover"] = time.time()
            self.lab.heal([self.host(r) for r in side_a], [self.host(r) for r in side_b])
            self.partition = None
            self.tell(recover)
        elif fault == "loss":
            count = 1 if len(self.ids) < 8 else rng.randint(1, 2)
            targets = sorted(rng.sample(self.ids, count), key=natural)
            loss = round(rng.uniform(20.0, 40.0))
            delay = rng.choice([0, 50, 100])
            hold = self.hold(3.0, 8.0)
            record.update(targets=targets, hold_s=hold, loss_pct=loss, delay_ms=delay)
            record["t_inject"] = time.time()
            flapper = None
            try:
                for robot in targets:
                    self.lab.netem(self.host(robot), loss_pct=loss, delay_ms=delay)
                record["how"] = "netem"
            except RuntimeError as err:  # no netem qdisc in this kernel
                for robot in targets:
                    self.lab.netem(self.host(robot), loss_pct=0, delay_ms=0)
                flapper = Flapper(self.lab, targets, loss / 100.0, self.rng.randrange(2**32))
                record["how"] = f"{BURST_S * 1000:.0f} ms blackholes ({str(err)[-40:]})"
                record["delay_ms"] = 0
                flapper.start()
            self.lossy = targets
            self.tell(inject)
            time.sleep(hold)
            record["t_recover"] = time.time()
            if flapper is not None:
                flapper.stop()
                record["dropped_bursts"] = flapper.bursts
            for robot in targets:
                self.lab.netem(self.host(robot), loss_pct=0, delay_ms=0)
            self.lossy = []
            self.tell(recover)
        else:
            raise ValueError(fault)
        # Wait for the team to re-align after the fault's end, and for restarted robots.
        got = obs.wait(
            lambda line: line.get("type") == "realigned" and line.get("mark") == recover,
            self.config.realign_deadline_s,
            start,
        )
        # After the fault (for double_kill: after its second kill, the coordinator's).
        last_inject = f"{number}:inject2" if fault == "double_kill" else inject
        for line in obs.lines[start:]:
            if line.get("type") == "realigned" and line.get("mark") == last_inject:
                record["realign_after_fault_s"] = line.get("after_s")
        record["realign_after_end_s"] = None if got is None else got.get("after_s")
        rejoined: dict[str, float | None] = {}
        for robot in record.get("restarted", []):

            def about(line: dict[str, Any], robot: str = robot) -> bool:
                return line.get("type") in ("rejoined", "violation") and line.get("robot") == robot

            found = obs.wait(about, self.config.rejoin_deadline_s + 2.0, start)
            rejoined[robot] = (
                found.get("after_s") if found and found["type"] == "rejoined" else None
            )
        if rejoined:
            record["rejoin_s"] = rejoined
        record["t_end"] = time.time()
        return record

    def run(self) -> dict[str, Any]:
        config = self.config
        obs = self.observer
        assert obs is not None
        started = time.time()
        self.tell("start")
        first = obs.wait(
            lambda line: line.get("type") == "realigned" and line.get("mark") == "start", 120.0
        )
        if first is None:
            raise RuntimeError("the team never aligned at start (see the logs in the out dir)")
        config.log(f"team of {len(self.ids)} aligned after {first['after_s']:.1f} s")
        order: list[str] = []
        number = 0
        chaos_start = time.time()
        while True:
            if config.episodes is not None and number >= config.episodes:
                break
            if config.episodes is None and time.time() - chaos_start >= config.duration_s:
                break
            if not order:
                order = list(config.faults)
                self.rng.shuffle(order)
            fault = order.pop(0)
            number += 1
            record = self.episode(number, fault)
            self.episodes.append(record)
            config.log(
                f"{number:3d} {fault:17s} {json.dumps(record.get('targets'))[:40]:40s} "
                f"hold {record['hold_s']:4.1f} s  re-aligned "
                f"{_fmt(record.get('realign_after_fault_s'))} / "
                f"{_fmt(record['realign_after_end_s'])} s"
            )
            time.sleep(self.rng.uniform(0.5, 1.5) * config.hold_scale)
        summary = obs.finish()
        return self.report(summary, started)

    # -- the report ------------------------------------------------------------------------
    def report(self, summary: dict[str, Any] | None, started: float) -> dict[str, Any]:
        obs = self.observer
        assert obs is not None
        violations = [] if summary is None else summary["violations"]
        suspects = [] if summary is None else summary["suspects"]
        if summary is None:
            violations = [{"invariant": "observer", "detail": "no summary from the observer"}]
        logs = scan_logs([p for a in self.agents.values() for p in a.logs])
        per_fault: dict[str, dict[str, Any]] = {}
        for k, episode in enumerate(self.episodes):
            until = self.episodes[k + 1]["t_inject"] if k + 1 < len(self.episodes) else math.inf
            mine = [v for v in violations if episode["t_inject"] <= v.get("t", 0) < until]
            episode["violations"] = mine
            episode["suspects"] = [s for s in suspects if episode["t_inject"] <= s["t"] < until]
            episode["rejected_logged"] = sum(
                1 for t in logs["rejection_times"] if episode["t_inject"] <= t < until
            )
            row = per_fault.setdefault(
                episode["fault"],
                {"faults": 0, "violations": 0, "liveness": 0, "suspects": 0, "after_fault": [],
                 "after_end": [], "unrecovered": 0, "rejoin": [], "no_rejoin": 0,
                 "rejected_logged": 0},
            )  # fmt: skip
            row["faults"] += 1
            row["violations"] += sum(1 for v in mine if v.get("class") != "liveness")
            row["liveness"] += sum(1 for v in mine if v.get("class") == "liveness")
            row["suspects"] += len(episode["suspects"])
            row["rejected_logged"] += episode["rejected_logged"]
            if episode.get("realign_after_fault_s") is not None:
                row["after_fault"].append(episode["realign_after_fault_s"])
            if episode["realign_after_end_s"] is None:
                row["unrecovered"] += 1
            else:
                row["after_end"].append(episode["realign_after_end_s"])
            for value in episode.get("rejoin_s", {}).values():
                if value is None:
                    row["no_rejoin"] += 1
                else:
                    row["rejoin"].append(value)
        chaos_from = self.episodes[0]["t_inject"] if self.episodes else math.inf
        before = [v for v in violations if v.get("t", 0) < chaos_from]
        table = {}
        for fault, row in per_fault.items():
            table[fault] = {
                "faults": row["faults"],
                "violations": row["violations"],
                "liveness_violations": row["liveness"],
                "suspects": row["suspects"],
                "realigned_after_fault": len(row["after_fault"]),
                "after_fault_p50_s": _percentile(row["after_fault"], 0.5),
                "after_fault_p95_s": _percentile(row["after_fault"], 0.95),
                "unrecovered": row["unrecovered"],
                "after_end_p50_s": _percentile(row["after_end"], 0.5),
                "after_end_p95_s": _percentile(row["after_end"], 0.95),
                "rejoin_p50_s": _percentile(row["rejoin"], 0.5),
                "rejoin_p95_s": _percentile(row["rejoin"], 0.95),
                "no_rejoin": row["no_rejoin"],
                "rejected_logged": row["rejected_logged"],
            }
        return {
            "seed": self.config.seed,
            "robots": len(self.ids),
            "lease_ms": self.config.lease_ms,
            "wall_s": round(time.time() - started, 1),
            "git": _git_head() if self.config.code is None else str(self.config.code),
            "fenced_layout_seen": None if summary is None else summary.get("fenced"),
            "violations": violations,
            "violations_before_chaos": before,
            "suspects": suspects,
            "per_fault": table,
            "episodes": self.episodes,
            "validation": logs["validation"],
            "observer": None
            if summary is None
            else {
                "counts": summary["counts"],
                "identities": summary["identities"],
                "graphs_followed": len(summary["followed"]),
                "per_coordinator_backwards": summary["per_coordinator_backwards"],
                "elected_refused_announcements": summary["elected_refused_announcements"],
            },
            "out_dir": str(self.out),
        }


def _fmt(value: float | None) -> str:
    return "  -  " if value is None else f"{value:5.2f}"


def _git_head() -> str:
    result = subprocess.run(
        ["git", "log", "-1", "--format=%h %s"], capture_output=True, text=True, cwd=ROOT
    )
    dirty = subprocess.run(
        ["git", "status", "--porcelain", "--untracked-files=no"],
        capture_output=True, text=True, cwd=ROOT,
    ).stdout.strip()  # fmt: skip
    return result.stdout.strip()[:80] + (" + uncommitted changes" if dirty else "")


_LOG_TIME = re.compile(r"^(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d),(\d{3}) ")
_IN_ALL = re.compile(r"dropped \d+ malformed message\(s\) since the last summary \((\d+) in all")
_RECEIPT = re.compile(r"dropped \d+ sample\(s\) on receipt since the last summary \((\d+) in all")


def scan_logs(paths: Sequence[Path]) -> dict[str, Any]:
    """What the agents logged about dropped input and internal errors (their own counters)."""
    first_of_kind = 0
    summarised = 0
    receipt = 0
    internal: list[str] = []
    times: list[float] = []
    kinds: dict[str, int] = {}
    for path in paths:
        if not path.exists():
            continue
        logged_here, in_all_here, receipt_here = 0, 0, 0
        for text in path.read_text(errors="replace").splitlines():
            if "dropped a malformed message" in text:
                logged_here += 1
                match = _LOG_TIME.match(text)
                if match:
                    stamp = time.mktime(time.strptime(match.group(1), "%Y-%m-%d %H:%M:%S"))
                    times.append(stamp + int(match.group(2)) / 1000.0)
                fault = text.split(": ", 2)[-1].split(":")[0][:60]
                kinds[fault] = kinds.get(fault, 0) + 1
            elif (found := _IN_ALL.search(text)) is not None:
                in_all_here = max(in_all_here, int(found.group(1)))
            elif (found := _RECEIPT.search(text)) is not None:
                receipt_here = max(receipt_here, int(found.group(1)))
            elif "internal error in" in text or "Traceback" in text:
                internal.append(f"{path.name}: {text[:200]}")
        first_of_kind += logged_here
        summarised += max(in_all_here, logged_here)
        receipt += receipt_here
    return {
        "rejection_times": times,
        "validation": {
            "rejected_at_least": summarised,
            "first_of_kind_lines": first_of_kind,
            "kinds": kinds,
            "dropped_on_receipt": receipt,
            "internal_errors": internal[:20],
        },
    }


def export_revision(revision: str, directory: Path) -> Path:
    """``git archive`` of ``revision`` unpacked into ``directory`` (replaced if present)."""
    import shutil

    if directory.exists():
        shutil.rmtree(directory)
    directory.mkdir(parents=True)
    archive = subprocess.run(
        ["git", "archive", revision], capture_output=True, cwd=ROOT, check=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(directory)], input=archive, check=True)
    return directory


def run_chaos(config: ChaosConfig) -> dict[str, Any]:
    """Run one chaos run (needs root and iproute2: see :func:`tests.netlab.unavailable`)."""
    reason = unavailable()
    if reason is not None:
        raise RuntimeError(reason)
    hosts = ["W", *[f"r{k}" for k in range(1, config.robots + 1)]]
    with NetLab(hosts) as lab:
        chaos = Chaos(config, lab)
        try:
            chaos.start()
            result = chaos.run()
        finally:
            chaos.close()
    (config.out_dir / "result.json").write_text(json.dumps(result, indent=1, default=str))
    return result


def print_report(result: dict[str, Any]) -> None:
    print(
        f"\nchaos: {result['robots']} robots, seed {result['seed']}, lease {result['lease_ms']} "
        f"ms, {len(result['episodes'])} faults in {result['wall_s']} s ({result['git']})"
    )
    print(
        f"{'fault':17s} {'n':>3s} {'safe':>4s} {'live':>4s} {'susp':>4s}  "
        f"{'re-aligned after fault':>22s}  "
        f"{'after its end p50/p95':>21s} {'unrec':>5s}  {'rejoin p50/p95':>14s} {'rej':>4s}"
    )
    for fault in FAULTS:
        row = result["per_fault"].get(fault)
        if row is None:
            continue
        print(
            f"{fault:17s} {row['faults']:3d} {row['violations']:4d} "
            f"{row['liveness_violations']:4d} {row['suspects']:4d}  "
            f"{row['realigned_after_fault']:3d}x {_fmt(row['after_fault_p50_s'])}/"
            f"{_fmt(row['after_fault_p95_s'])} s  "
            f"{_fmt(row['after_end_p50_s'])}/{_fmt(row['after_end_p95_s'])} s "
            f"{row['unrecovered']:5d}"
            f"  {_fmt(row['rejoin_p50_s'])}/{_fmt(row['rejoin_p95_s'])} {row['rejected_logged']:4d}"
        )
    validation = result["validation"]
    print(
        f"dropped by validation (agents' logs): at least {validation['rejected_at_least']} "
        f"({validation['kinds'] or 'none'}); on receipt (inbox bounds): "
        f"{validation['dropped_on_receipt']}; internal errors: {len(validation['internal_errors'])}"
    )
    if result["observer"]:
        obs = result["observer"]
        print(
            f"observer: {obs['counts']}, {obs['identities']} graph identities, "
            f"{obs['graphs_followed']} followed, per-coordinator order broken "
            f"{len(obs['per_coordinator_backwards'])}x, elected coordinator's announcement refused "
            f"{obs['elected_refused_announcements']}x"
        )
    suspects: dict[str, int] = {}
    for line in result["suspects"]:
        suspects[line["invariant"]] = suspects.get(line["invariant"], 0) + 1
    print(f"violations: {len(result['violations'])}, suspects (not asserted): {suspects or 0}")
    for line in result["violations"][:20]:
        print("  " + json.dumps(line)[:400])


def markdown(result: dict[str, Any]) -> str:
    """The per-fault table of a run, as in docs/benchmarks.md."""

    def ms(value: float | None) -> str:
        return "-" if value is None else f"{value:.2f}"

    lines = [
        "| fault | injected | safety violations | liveness violations | re-aligned after the "
        "fault p50 / p95 s | after its end p50 / p95 s | not re-aligned in 60 s | restarted "
        "robots aligned p50 / p95 s | dropped by validation |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for fault in FAULTS:
        row = result["per_fault"].get(fault)
        if row is None:
            continue
        lines.append(
            f"| `{fault}` | {row['faults']} | {row['violations']} | "
            f"{row['liveness_violations']} | {ms(row['after_fault_p50_s'])} / "
            f"{ms(row['after_fault_p95_s'])} ({row['realigned_after_fault']} of {row['faults']})"
            f" | {ms(row['after_end_p50_s'])} / {ms(row['after_end_p95_s'])} | "
            f"{row['unrecovered']} | {ms(row['rejoin_p50_s'])} / {ms(row['rejoin_p95_s'])} | "
            f"{row['rejected_logged']} |"
        )
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="bench chaos", description=__doc__.split("\n\n")[0])
    parser.add_argument("--robots", type=int, default=10)
    parser.add_argument("--duration", type=float, default=180.0, help="seconds of faults")
    parser.add_argument("--episodes", type=int, default=None, help="stop after N faults")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--lease-ms", type=int, default=1000)
    parser.add_argument("--hold-scale", type=float, default=1.0)
    parser.add_argument(
        "--faults", default=",".join(FAULTS), help=f"comma-separated, of {', '.join(FAULTS)}"
    )
    parser.add_argument("--out", type=Path, default=None, help="logs (default out/chaos-SEED)")
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    parser.add_argument(
        "--code",
        default=None,
        help="run the team from this git revision (exported into the out dir), not the tree",
    )
    args = parser.parse_args(argv)
    reason = unavailable()
    if reason is not None:
        print(f"bench chaos: {reason}", file=sys.stderr)
        return 2
    out_dir = args.out or ROOT / "out" / f"chaos-{args.seed}"
    code = None
    if args.code is not None:
        code = export_revision(args.code, out_dir / f"code-{args.code}")
    faults = tuple(f.strip() for f in args.faults.split(",") if f.strip())
    unknown = [f for f in faults if f not in FAULTS]
    if unknown or not faults:
        print(f"bench chaos: unknown fault {unknown} (choose from {', '.join(FAULTS)})")
        return 2
    config = ChaosConfig(
        faults=faults,
        code=code,
        robots=args.robots,
        duration_s=args.duration,
        episodes=args.episodes,
        seed=args.seed,
        lease_ms=args.lease_ms,
        hold_scale=args.hold_scale,
        out_dir=out_dir,
    )
    result = run_chaos(config)
    print_report(result)
    path = args.json or config.out_dir / "result.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=1, default=str))
    print(f"results: {path}  (logs in {config.out_dir})")
    print(markdown(result))
    return 1 if result["violations"] else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
