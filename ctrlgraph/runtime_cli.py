"""``ctrlgraph agent``, ``ctrlgraph coordinator``, ``ctrlgraph up`` and ``ctrlgraph watch``."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import signal
import subprocess
import sys
import time
from typing import Any

from protocol.keys import InvalidChunkError, validate_chunk

__all__ = ["add_runtime_commands"]

log = logging.getLogger("ctrlgraph")


def _coordinator_flags(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("coordinator")
    group.add_argument("--objective", default="error", help="error, hops or cost:<factor>")
    group.add_argument("--non-accumulating", action="store_true")
    group.add_argument("--criterion", choices=("mean", "max"), default="mean")
    group.add_argument("--policy", default="neutral")
    group.add_argument("--strategy", choices=("optimal", "min-id"), default="optimal")
    group.add_argument(
        "--hysteresis",
        type=float,
        default=0.10,
        help="keep the anchor unless beaten by this (0.10)",
    )
    group.add_argument("--debounce-ms", type=float, default=15.0)
    group.add_argument(
        "--drift-threshold", type=float, default=0.20, help="relative weight drift that recomputes"
    )


def _coordinator_config(args: argparse.Namespace, candidate_id: str) -> Any:
    from coordinator.core import CoordinatorConfig
    from coordinator.folding import Objective
    from coordinator.risk import RiskPolicy

    return CoordinatorConfig(
        team=args.team,
        candidate_id=candidate_id,
        objective=Objective.parse(args.objective, accumulating=not args.non_accumulating),
        criterion=args.criterion,
        policy=RiskPolicy.parse(args.policy),
        strategy=args.strategy,
        debounce_s=args.debounce_ms / 1000.0,
        hysteresis=args.hysteresis,
        drift_threshold=args.drift_threshold,
    )


def _logging(level: str) -> None:
    logging.basicConfig(
        level=getattr(logging, level.upper(), logging.INFO),
        format="%(asctime)s %(levelname)s %(name)s %(message)s",
        stream=sys.stderr,
    )


async def _serve(node: Any) -> None:
    from protocol.zenoh_transport import ZenohTransport

    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    try:
        await node.run(stop)
    finally:
        transport = node.transport
        if isinstance(transport, ZenohTransport):
            await transport.close()


def _check_ids(args: argparse.Namespace, *names: str) -> None:
    for name in names:
        try:
            validate_chunk(getattr(args, name), name)
        except InvalidChunkError as err:
            raise SystemExit(f"ctrlgraph: error: --{name}: {err}") from err


def _agent(args: argparse.Namespace) -> int:
    from agent.core import AgentConfig
    from agent.runtime import Node
    from coordinator.sensors import DEFAULT_ROBOT_TYPES
    from protocol.zenoh_transport import open_transport, options_from_args

    _check_ids(args, "team", "id")
    _logging(args.log_level)
    if args.robot_type is not None and args.robot_type not in DEFAULT_ROBOT_TYPES:
        raise SystemExit(
            f"ctrlgraph agent: error: unknown --robot-type {args.robot_type!r} "
            f"(known: {', '.join(sorted(DEFAULT_ROBOT_TYPES))})"
        )
    agent = AgentConfig(team=args.team, robot_id=args.id, dims=args.dims)
    coordinator = None if args.no_coordinator else _coordinator_config(args, args.id)

    async def main() -> None:
        transport = await open_transport(options_from_args(args))
        node = Node(transport, team=args.team, agent=agent, coordinator=coordinator)
        if args.rerun is not None:
            # One recording id per team: agents logging to one viewer share one recording.
            _record_node(node, args.rerun, args.team)
        await _serve(node)

    asyncio.run(main())
    return 0


def _record_node(node: Any, target: str, recording_id: str) -> Any:
    """Log what an agent publishes and the graphs it accepts (``--rerun``); the recorder."""
    from ctrlgraph.viz import TeamRecorder, open_recording
    from protocol.messages import RemoteProtocolError, decode

    recorder = TeamRecorder(open_recording(target, recording_id=recording_id))

    def published(key: str, payload: bytes) -> None:
        with contextlib.suppress(RemoteProtocolError):
            recorder.on_message(key, decode(payload))

    node.add_publish_hook(published)
    node.add_listener(lambda key, message: recorder.on_message(key, message))
    return recorder


def _rerun_flag(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--rerun",
        nargs="?",
        const="spawn",
        default=None,
        metavar="TARGET",
        help="log to Rerun: spawn a viewer (default), 'connect' to the local one, a "
        "rerun+http:// URL, or a FILE.rrd to save",
    )


def _coordinator(args: argparse.Namespace) -> int:
    from agent.runtime import Node
    from protocol.zenoh_transport import open_transport, options_from_args

    _check_ids(args, "team", "id")
    _logging(args.log_level)
    config = _coordinator_config(args, args.id)

    async def main() -> None:
        transport = await open_transport(options_from_args(args))
        await _serve(Node(transport, team=args.team, coordinator=config))

    asyncio.run(main())
    return 0


def _up(args: argparse.Namespace) -> int:
    from coordinator.teamfile import TeamFileError, load_team_file
    from sim_harness.processes import free_port, spawn

    _logging(args.log_level)
    try:
        team = load_team_file(args.team_file)
    except TeamFileError as err:
        print(f"ctrlgraph up: error: {err}", file=sys.stderr)
        return 2
    name = args.team or team.name
    seed_endpoint = f"tcp/127.0.0.1:{free_port()}"
    connect = [seed_endpoint, *args.connect]
    zenoh_args = ["--listen", "tcp/127.0.0.1:0", "--lease-ms", str(args.lease_ms)]
    for endpoint in connect:
        zenoh_args += ["--connect", endpoint]
    python = sys.executable
    children: list[tuple[str, subprocess.Popen[bytes]]] = []
    log_level = ["--log-level", args.agent_log_level]
    world_cmd = [python, "-m", "sim_harness.static_world", str(args.team_file), "--team", name]
    world_cmd += ["--seed", str(args.seed), "--rate", str(args.rate), *zenoh_args, *log_level]
    strategy = ["--strategy", args.strategy, "--criterion", args.criterion]
    strategy += ["--objective", args.objective, "--policy", args.policy]
    if args.non_accumulating:
        strategy.append("--non-accumulating")
    dims = 3 if any(v.pose is not None and v.pose.z_m != 0 for v in team.graph.vertices) else 2

    async def main() -> int:
        from ctrlgraph.observer import TeamObserver
        from protocol.zenoh_transport import ZenohOptions, open_transport

        transport = await open_transport(
            ZenohOptions(
                listen=(seed_endpoint,), connect=tuple(args.connect), lease_ms=args.lease_ms
            )
        )
        started = time.monotonic()

        def report(text: str) -> None:
            print(f"[{time.monotonic() - started:7.2f}s] {text}", flush=True)

        observer = TeamObserver(transport, name, on_change=report)
        observer.start()
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        try:
            children.append(("world", spawn(world_cmd)))
            for robot in team.graph.robots:
                command = [python, "-m", "ctrlgraph", "agent", "--team", name, "--id", robot.id]
                if robot.robot_type in (None, "type1", "type2", "type3", "kinect"):
                    command += ["--robot-type", robot.robot_type] if robot.robot_type else []
                command += ["--dims", str(dims), *strategy, *zenoh_args, *log_level]
                children.append((robot.id, spawn(command)))
            report(
                f"team {name}: started {len(children) - 1} agents and a world "
                f"(seed endpoint {seed_endpoint}); Ctrl-C stops everything"
            )
            deadline = None if args.duration is None else time.monotonic() + args.duration
            while not stop.is_set():
                for label, child in children:
                    if child.poll() is not None:
                        report(f"process {label} exited with status {child.returncode}")
                        children.remove((label, child))
                        break
                if deadline is not None and time.monotonic() >= deadline:
                    break
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(stop.wait(), 0.2)
            if args.summary and observer.view.graph is not None:
                print(observer.view.table(), flush=True)
        finally:
            from sim_harness.processes import stop as stop_processes

            observer.close()
            stop_processes([child for _, child in children], grace_s=5.0)
            await transport.close()
        return 0

    return asyncio.run(main())


def _watch(args: argparse.Namespace) -> int:
    _check_ids(args, "team")
    _logging(args.log_level)

    async def main() -> int:
        from ctrlgraph.observer import TeamObserver
        from protocol.zenoh_transport import open_transport, options_from_args

        transport = await open_transport(options_from_args(args))
        recorder = None
        if args.rerun is not None:
            from ctrlgraph.viz import TeamRecorder, open_recording

            recorder = TeamRecorder(open_recording(args.rerun, recording_id=f"{args.team}-watch"))

        def changed(text: str) -> None:
            print(text, flush=True)
            if recorder is not None:
                recorder.event(time.time(), text)

        observer = TeamObserver(
            transport,
            args.team,
            on_change=changed,
            on_message=recorder.on_message if recorder is not None else None,
        )
        observer.start()
        await observer.fetch_current()
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        deadline = None if args.duration is None else time.monotonic() + args.duration
        try:
            while not stop.is_set():
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(stop.wait(), args.interval)
                if not args.quiet:
                    print(observer.view.table(), flush=True)
                if deadline is not None and time.monotonic() >= deadline:
                    break
        finally:
            observer.close()
            await transport.close()
            if recorder is not None:
                recorder.rec.flush()
                recorder.rec.disconnect()
        return 0

    return asyncio.run(main())


def add_runtime_commands(commands: Any) -> dict[str, Any]:
    """Register the runtime subcommands on the ``ctrlgraph`` parser; return their handlers."""
    from protocol.zenoh_transport import zenoh_flags

    agent = commands.add_parser("agent", help="run one robot's agent")
    agent.add_argument("--team", required=True)
    agent.add_argument("--id", required=True, help="this robot's id")
    agent.add_argument("--robot-type", default=None, help="type1, type2, type3 or kinect")
    agent.add_argument("--dims", type=int, choices=(1, 2, 3), default=2)
    agent.add_argument("--no-coordinator", action="store_true", help="never act as coordinator")
    agent.add_argument("--log-level", default="info")
    _rerun_flag(agent)
    _coordinator_flags(agent)
    zenoh_flags(agent)

    coordinator = commands.add_parser("coordinator", help="run a standalone coordinator candidate")
    coordinator.add_argument("--team", required=True)
    coordinator.add_argument("--id", required=True, help="candidate id (ordered with robot ids)")
    coordinator.add_argument("--log-level", default="info")
    _coordinator_flags(coordinator)
    zenoh_flags(coordinator)

    up = commands.add_parser("up", help="run a simulated team: one agent process per robot")
    up.add_argument("team_file", metavar="TEAM_FILE")
    up.add_argument("--team", default=None, help="override the file's team name")
    up.add_argument("-e", "--connect", action="append", default=[], metavar="ENDPOINT")
    up.add_argument("--lease-ms", type=int, default=1000)
    up.add_argument("--seed", type=int, default=0)
    up.add_argument("--rate", type=float, default=10.0, help="detections per second")
    up.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    up.add_argument("--summary", action="store_true", help="print the team table when stopping")
    up.add_argument("--log-level", default="warning")
    up.add_argument("--agent-log-level", default="warning")
    _coordinator_flags(up)

    watch = commands.add_parser("watch", help="live read-only view of a team")
    watch.add_argument("--team", required=True)
    watch.add_argument("--interval", type=float, default=1.0)
    watch.add_argument("--duration", type=float, default=None)
    watch.add_argument("--quiet", action="store_true", help="only print changes")
    watch.add_argument("--log-level", default="warning")
    _rerun_flag(watch)
    zenoh_flags(watch)
    return {"agent": _agent, "coordinator": _coordinator, "up": _up, "watch": _watch}
