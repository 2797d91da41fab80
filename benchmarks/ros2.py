"""Latency and CPU of the ROS 2 team mirror for a 20-robot team.

    ./run bench ros2 [--robots 20] [--rate 10] [--seconds 20]

The benchmark process plays a team on Zenoh: liveliness tokens for every robot and a coordinator,
a control graph (a chain), and every robot's ``pose`` at ``--rate`` Hz (the agents' rate at 10 Hz
detections), spread evenly over each period, each stamped with the wall clock when it is
published. One ``ctrlgraph ros2 --team T`` process mirrors the team; this process subscribes to
all twenty ``/ctrlgraph/<team>/r<id>/pose`` topics with rclpy (best-effort, as a ROS consumer
would) and measures, for every pose, receive time minus stamp: **Zenoh pose -> ROS pose**, end to
end (both clocks are this machine's). Meanwhile it reads the mirror's CPU and RSS from /proc.

Baseline, measured the same way right after: a stock Python Zenoh relay process (subscribe to the
poses, put each payload back on another key; no ctrlgraph code) -- the latency of one more Python
hop on Zenoh alone. The bridge's own share is the difference.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import random
import statistics
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

from ctrlgraph.ros2 import missing_extra, names
from ctrlgraph.ros2.commands import ros2_mirror_command
from ctrlgraph.runtime.processes import free_port, spawn, terminate
from ctrlgraph.runtime.zenoh_transport import ZenohOptions, open_transport
from protocol import keys
from protocol.messages import ControlGraphMessage, FrameInfo, ParentLink, Pose, decode, encode

RELAY = """
import sys, zenoh
team, endpoint = sys.argv[1], sys.argv[2]
config = zenoh.Config()
config.insert_json5("connect/endpoints", '["%s"]' % endpoint)
config.insert_json5("scouting/multicast/enabled", "false")
session = zenoh.open(config)
publishers = {}
def relay(sample):
    robot = str(sample.key_expr).split("/")[-2]
    publisher = publishers.get(robot)
    if publisher is None:
        publisher = publishers[robot] = session.declare_publisher(f"bench/{team}/echo/{robot}")
    publisher.put(sample.payload.to_bytes())
session.declare_subscriber(f"ctrlgraph/{team}/robot/*/pose", relay)
sys.stdin.read()
"""


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return 0.0


def _graph(robots: list[str]) -> ControlGraphMessage:
    return ControlGraphMessage(
        epoch=1,
        coordinator=robots[0],
        anchor=robots[0],
        parents={r: ParentLink(robots[k], "cam") for k, r in enumerate(robots[1:])},
        frames=(FrameInfo(robots[0], tuple(robots)),),
        members=tuple(robots),
        objective="error",
        criterion="mean",
        policy="neutral",
        stamp=time.time(),
    )


def _pose(robot: int, anchor: str) -> bytes:
    variance = 1e-4 * (robot + 1)
    return encode(
        Pose(
            robot=str(robot),
            frame=anchor,
            epoch=1,
            parent=None if robot == 1 else str(robot - 1),
            position=(float(robot - 1), 0.0),
            covariance=((variance, 0.0), (0.0, variance)),
            hops=robot - 1,
            state="aligned",
            stamp=time.time(),
        )
    )


def _percentiles(samples: list[float]) -> tuple[float, float, float]:
    ms = sorted(1000.0 * s for s in samples)
    q = statistics.quantiles(ms, n=100)
    return q[49], q[94], q[98]


class RosListener:
    """rclpy subscriptions to every robot's mirrored pose, in a thread of this process."""

    def __init__(self, team: str, robots: list[str]) -> None:
        import rclpy
        from geometry_msgs.msg import PoseWithCovarianceStamped
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import qos_profile_sensor_data

        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("bench_listener", context=self.context)
        self.latencies: list[float] = []
        self.heard: set[str] = set()
        self.measuring = False
        for robot in robots:

            def on_pose(message: PoseWithCovarianceStamped, robot: str = robot) -> None:
                now = time.time()
                self.heard.add(robot)
                if self.measuring:
                    stamp = message.header.stamp
                    self.latencies.append(now - (stamp.sec + stamp.nanosec * 1e-9))

            self.node.create_subscription(
                PoseWithCovarianceStamped,
                names.pose_topic(team, robot),
                on_pose,
                qos_profile_sensor_data,
            )
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=2.0)
        self.thread.join(2.0)
        self.node.destroy_node()
        self.context.try_shutdown()


async def _run(args: argparse.Namespace) -> int:
    problem = missing_extra()
    if problem is not None:
        print(f"benchmark ros2: {problem}", file=sys.stderr)
        return 1
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_DOMAIN_ID", str(random.randint(1, 100)))  # the mirror inherits it
    team = f"bench{uuid.uuid4().hex[:6]}"
    robots = [str(k) for k in range(1, args.robots + 1)]
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    transport = await open_transport(ZenohOptions(listen=(endpoint,), multicast_scouting=False))
    for robot in robots:
        transport.declare_token(keys.alive_robot_key(team, robot))
    transport.declare_token(keys.alive_coordinator_key(team, robots[0]))
    graph = encode(_graph(robots))
    children = ZenohOptions(
        connect=(endpoint,), listen=("tcp/127.0.0.1:0",), multicast_scouting=False
    )
    mirror = spawn(ros2_mirror_command(team, zenoh=children), quiet=True)
    listener = RosListener(team, robots)
    period = 1.0 / args.rate
    step = period / len(robots)

    async def play(seconds: float) -> None:
        """Publish every robot's pose at the rate, spread over the period, for ``seconds``."""
        start = time.perf_counter()
        n = 0
        while time.perf_counter() - start < seconds:
            k = n % len(robots)
            if k == 0 and n % (len(robots) * int(args.rate)) == 0:
                # the 1 s heartbeat
                transport.publish(keys.control_graph_key(team, robots[0]), graph)
            transport.publish(keys.robot_key(team, robots[k], "pose"), _pose(k + 1, robots[0]))
            n += 1
            await asyncio.sleep(max(0.0, start + n * step - time.perf_counter()))

    try:
        print(f"{args.robots} robots at {args.rate:g} Hz; waiting for ROS discovery", flush=True)
        warm = time.monotonic()
        while len(listener.heard) < len(robots):
            await play(1.0)
            if mirror.poll() is not None or time.monotonic() - warm > 60:
                print("the mirror did not come up", file=sys.stderr)
                return 1
        await play(2.0)
        cpu0, wall0 = _cpu_s(mirror.pid), time.perf_counter()
        listener.measuring = True
        await play(args.seconds)
        listener.measuring = False
        cpu = (_cpu_s(mirror.pid) - cpu0) / (time.perf_counter() - wall0)
        rss = _rss_mib(mirror.pid)
        bridge = list(listener.latencies)
    finally:
        listener.close()
        terminate([mirror])

    # Baseline: one more Python hop on Zenoh alone.
    echoed: list[float] = []
    measuring = False

    def on_echo(key: str, payload: bytes) -> None:
        if measuring:
            message = decode(payload)
            assert isinstance(message, Pose)
            echoed.append(time.time() - message.stamp)

    transport.subscribe(f"bench/{team}/echo/*", on_echo, lossy=True)
    relay = subprocess.Popen([sys.executable, "-c", RELAY, team, endpoint], stdin=subprocess.PIPE)
    try:
        await play(3.0)
        relay_cpu0, wall0 = _cpu_s(relay.pid), time.perf_counter()
        measuring = True
        await play(args.seconds)
        measuring = False
        relay_cpu = (_cpu_s(relay.pid) - relay_cpu0) / (time.perf_counter() - wall0)
    finally:
        assert relay.stdin is not None
        relay.stdin.close()
        terminate([relay])
        await transport.close()

    expected = args.robots * args.rate * args.seconds
    b50, b95, b99 = _percentiles(bridge)
    r50, r95, r99 = _percentiles(echoed)
    print(f"\nZenoh pose -> ROS pose through the mirror ({len(bridge)} of {expected:.0f} poses):")
    print(f"  p50 {b50:.2f} ms   p95 {b95:.2f} ms   p99 {b99:.2f} ms")
    print(f"baseline, Zenoh pose -> stock Python Zenoh relay -> Zenoh ({len(echoed)} poses):")
    print(f"  p50 {r50:.2f} ms   p95 {r95:.2f} ms   p99 {r99:.2f} ms")
    print(f"added by the bridge over the relay: p50 {b50 - r50:+.2f} ms, p95 {b95 - r95:+.2f} ms")
    print(
        f"mirror CPU {100 * cpu:.1f} % of a core, RSS {rss:.0f} MiB "
        f"(relay: {100 * relay_cpu:.1f} % of a core)"
    )
    return 0


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="benchmarks ros2", description=__doc__)
    parser.add_argument("--robots", type=int, default=20)
    parser.add_argument("--rate", type=float, default=10.0, help="poses per robot per second")
    parser.add_argument("--seconds", type=float, default=20.0, help="measured seconds per phase")
    return asyncio.run(_run(parser.parse_args(argv)))
