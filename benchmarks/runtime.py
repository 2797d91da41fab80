"""Reaction time of a running team: 20 real agent processes on this machine.

    ./run bench runtime [--agents 20] [--changes 50] [--tls]

The benchmark process plays the world (10 Hz detections for every robot) and watches the team
over Zenoh. Twenty robots stand in a chain, each sensing its neighbours; the anchor is in the
middle. A *change* makes the last robot start (or stop) sensing the anchor directly -- a
connectivity change that moves it in the control graph. For each change it measures, from the
first detections message that carries the change:

- (a) until the new control graph is announced;
- (b) until every affected robot has published an aligned pose under that graph's epoch.

Appearing edges are reported at once by the agent; a disappearing edge is only noticed after the
agent's detection timeout (0.6 s by default: six missed frames at 10 Hz), reported separately.
Then agent CPU (share of one core) and RSS at steady state, from /proc. The named baseline for
the ratios is the target of issue 3: (a) p95 < 100 ms, (b) p95 < 300 ms, CPU < 5 % of a core.

``--tls`` runs the same team secured as ``ctrlgraph up --secure`` does (docs/security.md): a
team directory from ``ctrlgraph secure init`` in a temporary folder, every agent on its own
principal's config (mutual TLS and the access-control rules) over ``tls/`` endpoints, and the
benchmark process on the ``world`` principal (it plays every robot's perception).
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import os
import statistics
import tempfile
import time
from pathlib import Path

from coordinator.core import CoordinatorConfig
from coordinator.graph import WorldPose
from ctrlgraph.runtime.observer import TeamObserver
from ctrlgraph.runtime.processes import agent_command, free_port, spawn, terminate
from ctrlgraph.runtime.zenoh_transport import ZenohOptions, open_transport
from protocol import keys
from protocol.distributions import Constant, Normal
from protocol.messages import Detection, Detections, encode

TARGET_A_MS, TARGET_B_MS, TARGET_CPU = 100.0, 300.0, 0.05


class ChainWorld:
    """A chain of robots 1 m apart sensing their neighbours, plus one switchable shortcut."""

    def __init__(self, count: int) -> None:
        self.robots = [str(k) for k in range(1, count + 1)]
        self.poses = {r: WorldPose(float(k), 0.0, 0.0, 0.0) for k, r in enumerate(self.robots)}
        self.links: dict[str, list[str]] = {}
        for k, robot in enumerate(self.robots):
            self.links[robot] = [self.robots[j] for j in (k - 1, k + 1) if 0 <= j < count]
        self.anchor = self.robots[(count - 1) // 2]
        self.last = self.robots[-1]
        self.shortcut = False

    def detections(self, robot: str, stamp: float) -> Detections:
        targets = list(self.links[robot])
        if self.shortcut and robot == self.last:
            targets.append(self.anchor)
        me = self.poses[robot]
        items = []
        for target in targets:
            other = self.poses[target]
            offset = (other.x_m - me.x_m, other.y_m - me.y_m)
            # 2 cm per hop; the shortcut is a good long-range sensor (3 cm), worth taking.
            error = 0.03 if target == self.anchor and robot == self.last else 0.02
            items.append(
                Detection(
                    target=target,
                    config="cam",
                    position=offset,
                    covariance=((1e-4, 0.0), (0.0, 1e-4)),
                    stamp=stamp,
                    error={"range": Normal(error, 0.1 * error)},
                    cost={"power_a": Constant(0.3)},
                )
            )
        return Detections(robot=robot, stamp=stamp, yaw_rad=0.0, detections=tuple(items))


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, max(0, round(q * (len(ordered) - 1))))]


async def _run(args: argparse.Namespace) -> int:
    team = f"bench{os.getpid()}"
    world = ChainWorld(args.agents)
    folder = tempfile.TemporaryDirectory(prefix="ctrlgraph-bench-") if args.tls else None

    def config(principal: str) -> str | None:
        return None if folder is None else str(Path(folder.name) / "team" / f"{principal}.json5")

    if folder is not None:
        from ctrlgraph.runtime.security import init_team

        init_team(Path(folder.name) / "team", team, world.robots, observers=())
    protocol = "tls" if args.tls else "tcp"
    endpoint = f"{protocol}/127.0.0.1:{free_port()}"
    transport = await open_transport(
        ZenohOptions(listen=(endpoint,), multicast_scouting=False, config_file=config("world"))
    )
    arrivals: dict[tuple[str, int], float] = {}
    graphs: dict[int, tuple[float, object]] = {}

    def on_message(key: str, message: object) -> None:
        now = time.perf_counter()
        kind = getattr(message, "kind", "")
        if kind == "control_graph":
            graphs.setdefault(message.epoch, (now, message))  # type: ignore[attr-defined]
        elif kind == "pose" and message.state == "aligned":  # type: ignore[attr-defined]
            arrivals.setdefault((message.robot, message.epoch), now)  # type: ignore[attr-defined]

    observer = TeamObserver(transport, team, on_message=on_message)
    observer.start()
    agents = []
    agents_zenoh = ZenohOptions(connect=(endpoint,), listen=(f"{protocol}/127.0.0.1:0",))
    for robot in world.robots:
        coordinator = CoordinatorConfig(team=team, candidate_id=robot)
        zenoh = dataclasses.replace(agents_zenoh, config_file=config(robot))
        command = agent_command(team, robot, zenoh=zenoh, coordinator=coordinator)
        agents.append(spawn(command))
    period = 1.0 / args.rate
    stop = asyncio.Event()
    change_stamp: list[float] = []

    async def play() -> None:
        next_time = time.perf_counter()
        while not stop.is_set():
            stamp = time.time()
            flagged = None
            for robot in world.robots:
                transport.publish(
                    keys.robot_key(team, robot, "detections"),
                    encode(world.detections(robot, stamp)),
                )
                if robot == world.last:
                    flagged = time.perf_counter()
            if change_stamp and change_stamp[-1] < 0:
                change_stamp[-1] = flagged or time.perf_counter()
            next_time += period
            await asyncio.sleep(max(0.0, next_time - time.perf_counter()))

    player = asyncio.create_task(play())
    results: dict[str, list[tuple[float, float]]] = {"appear": [], "disappear": []}
    try:
        start = time.perf_counter()
        while not (
            observer.view.graph is not None
            and len(observer.view.graph.members) == args.agents
            and len(observer.view.graph.frames) == 1
        ):
            if time.perf_counter() - start > 120:
                raise SystemExit("the team did not form within 120 s")
            await asyncio.sleep(0.05)
        print(
            f"{args.agents} agents formed one frame, anchor {observer.view.graph.anchor}, "
            f"{time.perf_counter() - start:.1f} s after spawning",
            flush=True,
        )
        # Wait for the graph to settle (no new epoch for 2 s), then aim the shortcut at its anchor.
        settled_epoch, settled_at = observer.view.graph.epoch, time.perf_counter()
        while time.perf_counter() - settled_at < 2.0:
            if observer.view.graph.epoch != settled_epoch:
                settled_epoch, settled_at = observer.view.graph.epoch, time.perf_counter()
            await asyncio.sleep(0.05)
        world.anchor = observer.view.graph.anchor
        print(f"settled on anchor {world.anchor} at epoch {settled_epoch}", flush=True)
        for n in range(2 * args.changes):
            appear = n % 2 == 0
            epoch_before = observer.view.graph.epoch
            change_stamp.append(-1.0)
            world.shortcut = appear
            expected_parent = world.anchor if appear else world.robots[-2]
            deadline = time.perf_counter() + 5.0
            while True:
                graph = observer.view.graph
                if (
                    graph.epoch > epoch_before
                    and graph.parents[world.last].parent == expected_parent
                ):
                    break
                if time.perf_counter() > deadline:
                    raise SystemExit(f"change {n} was not announced within 5 s")
                await asyncio.sleep(0.002)
            announced_at = graphs[graph.epoch][0]
            while (world.last, graph.epoch) not in arrivals:
                if time.perf_counter() > deadline:
                    raise SystemExit(f"robot {world.last} did not re-align within 5 s")
                await asyncio.sleep(0.002)
            t0 = change_stamp[-1]
            a_ms = (announced_at - t0) * 1e3
            b_ms = (arrivals[(world.last, graph.epoch)] - t0) * 1e3
            results["appear" if appear else "disappear"].append((a_ms, b_ms))
            if (n + 1) % 10 == 0:
                print(f"  {n + 1}/{2 * args.changes} changes", flush=True)
            await asyncio.sleep(0.3)
        # Steady state: CPU and memory of every agent over a quiet window.
        before = {p.pid: _cpu_seconds(p.pid) for p in agents}
        window = 10.0
        await asyncio.sleep(window)
        cpu = [(_cpu_seconds(p.pid) - before[p.pid]) / window for p in agents]
        rss = [_rss_mib(p.pid) for p in agents]
    finally:
        stop.set()
        await player
        terminate(agents)
        observer.close()
        await transport.close()
        if folder is not None:
            folder.cleanup()
    print()
    over = "mutual TLS + access control" if args.tls else "tcp"
    print(
        f"{args.agents} agents, {args.rate:.0f} Hz detections, {args.changes} changes each way, "
        f"over {over}"
    )
    for label, rows in results.items():
        a = [r[0] for r in rows]
        b = [r[1] for r in rows]
        note = "" if label == "appear" else "  (includes the 0.6 s detection timeout)"
        a50, a95, b50, b95 = (
            statistics.median(a),
            _percentile(a, 0.95),
            statistics.median(b),
            _percentile(b, 0.95),
        )
        print(
            f"{label:<9} (a) graph announced  p50 {a50:7.1f} ms  p95 {a95:7.1f} ms   "
            f"(b) re-aligned  p50 {b50:7.1f} ms  p95 {b95:7.1f} ms{note}"
        )
    a95 = _percentile([r[0] for r in results["appear"]], 0.95)
    b95 = _percentile([r[1] for r in results["appear"]], 0.95)
    print(
        f"ratios to the targets: (a) {a95 / TARGET_A_MS:.2f}x of {TARGET_A_MS:.0f} ms, "
        f"(b) {b95 / TARGET_B_MS:.2f}x of {TARGET_B_MS:.0f} ms"
    )
    print(
        f"agent CPU at steady state: mean {statistics.mean(cpu) * 100:.1f} %, "
        f"max {max(cpu) * 100:.1f} % of a core ({max(cpu) / TARGET_CPU:.2f}x of the 5 % target)"
    )
    print(f"agent RSS: mean {statistics.mean(rss):.0f} MiB, max {max(rss):.0f} MiB")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="benchmarks runtime", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--agents", type=int, default=20)
    parser.add_argument("--changes", type=int, default=50)
    parser.add_argument("--rate", type=float, default=10.0)
    parser.add_argument("--profile", default=None, help="cProfile one agent into this file")
    parser.add_argument(
        "--tls", action="store_true", help="every process on its own principal's TLS config"
    )
    return asyncio.run(_run(parser.parse_args(argv)))


if __name__ == "__main__":
    raise SystemExit(main())
