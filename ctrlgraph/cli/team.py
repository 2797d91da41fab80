"""``ctrlgraph agent``, ``ctrlgraph coordinator``, ``ctrlgraph up`` and ``ctrlgraph watch``.

Each command's options come from :mod:`ctrlgraph.runtime.options`; ``up`` starts its agents with
:func:`ctrlgraph.runtime.processes.agent_command` from the very configuration it parsed, so every
flag it accepts reaches every agent.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys
import time
from collections.abc import Callable, Coroutine, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from ctrlgraph.runtime.options import (
    LOG_LEVELS,
    coordinator_config,
    coordinator_parser,
    estimator_argv,
    estimator_parser,
    estimator_settings,
    identifier,
    logging_parser,
    positive_float,
    positive_int,
    rerun_parser,
    rerun_target,
    zenoh_options,
    zenoh_parser,
)
from ctrlgraph.runtime.transport import TransportError
from ctrlgraph.runtime.zenoh_transport import DEFAULT_LEASE_MS, ZenohOptions

if TYPE_CHECKING:
    from coordinator.sensors import SensorModel
    from coordinator.teamfile import Team
    from ctrlgraph.cli.forkserver import ForkServer
    from ctrlgraph.runtime.node import Node

__all__ = ["UpPlan", "add_commands", "agent_sensors", "plan_up", "run_async"]

log = logging.getLogger("ctrlgraph")


def id_list(text: str) -> tuple[str, ...]:
    """``1,2,3`` -> ``("1", "2", "3")``: robot ids, each a valid key chunk (argparse type)."""
    ids = tuple(part.strip() for part in text.split(","))
    if not ids or any(not part for part in ids):
        raise argparse.ArgumentTypeError(f"expected comma-separated robot ids, got {text!r}")
    return tuple(identifier(part) for part in ids)


def _logging(level: str) -> None:
    logging.basicConfig(
        level=getattr(logging, level.upper(), logging.INFO),
        format="%(asctime)s %(levelname)s %(name)s %(message)s",
        stream=sys.stderr,
    )


def _fail(command: str, text: str, status: int = 2) -> int:
    print(f"ctrlgraph {command}: error: {text}", file=sys.stderr)
    return status


def run_async(command: str, main: Callable[[], Coroutine[Any, Any, int | None]]) -> int:
    """``asyncio.run(main())``; a transport that cannot be opened is one error line."""
    try:
        return asyncio.run(main()) or 0
    except TransportError as err:
        return _fail(command, str(err), err.status)


# -- agent and coordinator ---------------------------------------------------------------------


def agent_sensors(robot_type: str | None, sensors: str | None) -> Mapping[str, SensorModel]:
    """The sensor models mounted on a robot: ``--sensors`` names, else its ``--robot-type``'s.

    Without either, the agent knows every built-in sensor model. Raises ``ValueError`` naming
    an unknown type or sensor.
    """
    from coordinator.sensors import DEFAULT_ROBOT_TYPES, SENSORS

    if sensors is not None:
        names = [name.strip() for name in sensors.split(",") if name.strip()]
        unknown = [name for name in names if name not in SENSORS]
        if unknown:
            known = ", ".join(sorted(SENSORS))
            raise ValueError(f"--sensors: unknown sensor {unknown[0]!r} (known: {known})")
        return {name: SENSORS[name] for name in names}
    if robot_type is None:
        return dict(SENSORS)
    kind = DEFAULT_ROBOT_TYPES.get(robot_type)
    if kind is None:
        known = ", ".join(sorted(DEFAULT_ROBOT_TYPES))
        raise ValueError(
            f"--robot-type: unknown type {robot_type!r} (known: {known}; "
            "for a team file's own type, also give --sensors)"
        )
    return {name: SENSORS[name] for name in kind.sensors}


async def _serve(node: Node) -> None:
    """Run a node until SIGINT/SIGTERM, then close its transport."""
    from ctrlgraph.runtime.lifecycle import stop_on_signals

    try:
        with stop_on_signals(asyncio.Event()) as stop:
            await node.run(stop)
    finally:
        await node.transport.close()


def _agent(args: argparse.Namespace) -> int:
    from agent.core import AgentConfig

    _logging(args.log_level)
    try:
        sensors = agent_sensors(args.robot_type, args.sensors)
    except ValueError as err:
        return _fail("agent", str(err))
    agent = AgentConfig(
        team=args.team,
        robot_id=args.id,
        dims=args.dims,
        robot_type=args.robot_type,
        sensors=sensors,
        **estimator_settings(args),
    )
    coordinator = (
        None
        if args.no_coordinator
        else coordinator_config(args, team=args.team, candidate_id=args.id)
    )
    target = rerun_target(args)

    async def main() -> None:
        from ctrlgraph.runtime.node import Node
        from ctrlgraph.runtime.zenoh_transport import open_transport

        transport = await open_transport(zenoh_options(args))
        node = Node(transport, team=args.team, agent=agent, coordinator=coordinator)
        if target is not None:
            from ctrlgraph.runtime.viz import TeamRecorder, open_recording

            # One recording id per team: agents logging to one viewer share one recording.
            TeamRecorder(open_recording(target, recording_id=args.team)).follow_node(node)
        await _serve(node)

    return run_async("agent", main)


def _coordinator(args: argparse.Namespace) -> int:
    _logging(args.log_level)
    config = coordinator_config(args, team=args.team, candidate_id=args.id)

    async def main() -> None:
        from ctrlgraph.runtime.node import Node
        from ctrlgraph.runtime.zenoh_transport import open_transport

        transport = await open_transport(zenoh_options(args))
        await _serve(Node(transport, team=args.team, coordinator=config))

    return run_async("coordinator", main)


# -- up ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class UpPlan:
    """What ``ctrlgraph up`` starts: the team's name, the seed endpoint, and each command line."""

    team: str
    seed_endpoint: str
    observer: ZenohOptions
    commands: tuple[tuple[str, tuple[str, ...]], ...]  # (label, argv)


def plan_up(args: argparse.Namespace, team: Team, *, seed_endpoint: str) -> UpPlan:
    """The processes of ``ctrlgraph up`` (pure: nothing is started)."""
    from coordinator.sensors import DEFAULT_ROBOT_TYPES
    from ctrlgraph.runtime.processes import agent_command
    from sim_harness.static_world import world_command

    name = args.team or team.name
    listen = args.listen or ("tcp/127.0.0.1:0" if args.secure is None else "tls/127.0.0.1:0")
    children = ZenohOptions(
        listen=(listen,),
        connect=(seed_endpoint, *args.connect),
        lease_ms=args.lease_ms,
        config_file=args.config,
    )
    observer = ZenohOptions(
        listen=(seed_endpoint,),
        connect=tuple(args.connect),
        lease_ms=args.lease_ms,
        config_file=args.config,
    )
    # --secure: every process on its own principal's config (docs/security.md).
    principal = _secure_configs(args)
    observer_name = ""
    if args.secure is not None:
        observer_name = _secure_observer(args)
        observer = principal(observer, observer_name)
    world = world_command(
        args.team_file,
        team=name,
        seed=args.seed,
        rate_hz=args.rate,
        zenoh=principal(children, "world"),
        log_level=args.agent_log_level,
    )
    commands: list[tuple[str, tuple[str, ...]]] = [] if args.no_world else [("world", tuple(world))]
    if args.world_only:
        return UpPlan(name, seed_endpoint, observer, tuple(commands))
    dims = 3 if any(v.pose is not None and v.pose.z_m != 0 for v in team.graph.vertices) else 2
    for robot in team.graph.robots:
        if args.robots is not None and robot.id not in args.robots:
            continue
        kind = team.robot_types.get(robot.robot_type) if robot.robot_type else None
        own_type = kind is not None and DEFAULT_ROBOT_TYPES.get(kind.name) != kind
        build = agent_command
        if args.ros2:
            from ctrlgraph.ros2.commands import ros2_agent_command as build
        command = build(
            name,
            robot.id,
            zenoh=principal(children, robot.id),
            coordinator=coordinator_config(args, team=name, candidate_id=robot.id),
            robot_type=robot.robot_type,
            sensors=kind.sensors if kind is not None and own_type else None,
            dims=dims,
            log_level=args.agent_log_level,
        )
        if not args.ros2:  # the estimator flags of every agent (docs/fusion.md)
            command += estimator_argv(estimator_settings(args))
        commands.append((robot.id, tuple(command)))
    if args.ros2:
        from ctrlgraph.ros2.commands import ros2_mirror_command

        # The mirror only reads the team (it publishes on ROS): an observer's principal.
        mirror_zenoh = children if args.secure is None else principal(children, observer_name)
        mirror = ros2_mirror_command(
            name, zenoh=mirror_zenoh, play_perception=True, log_level=args.agent_log_level
        )
        commands.append(("ros2", tuple(mirror)))
    return UpPlan(name, seed_endpoint, observer, tuple(commands))


def _secure_configs(args: argparse.Namespace) -> Callable[[ZenohOptions, str], ZenohOptions]:
    """``(options, principal) -> options`` on that principal's config under ``--secure``."""
    import dataclasses

    if args.secure is None:
        return lambda options, _name: options
    from pathlib import Path

    directory = Path(args.secure)
    return lambda options, name: dataclasses.replace(
        options, config_file=str(directory / f"{name}.json5")
    )


def _secure_observer(args: argparse.Namespace) -> str:
    from pathlib import Path

    from ctrlgraph.runtime.security import load_team

    return load_team(Path(args.secure)).observers[0]


def _secure_problem(args: argparse.Namespace, team: Team) -> str | None:
    """What keeps ``--secure DIR`` from running this team, if anything."""
    from pathlib import Path

    from ctrlgraph.runtime.security import SecurityError, load_team, missing_principals

    try:
        secure = load_team(Path(args.secure))
    except SecurityError as err:
        return f"--secure {err}"
    name = args.team or team.name
    if secure.team != name:
        return f"--secure {args.secure}: made for team {secure.team!r}, not {name!r}"
    if not secure.observers:
        return f"--secure {args.secure}: has no observer principal for up's own view"
    wanted = [] if args.world_only else [r.id for r in team.graph.robots]
    if args.robots is not None:
        wanted = [r for r in wanted if r in args.robots]
    if not args.no_world:
        wanted.append("world")
    missing = missing_principals(secure, wanted)
    if missing:
        hint = " (secure init without --no-world, or up --no-world)" if "world" in missing else ""
        return f"--secure {args.secure}: no certificate for {', '.join(missing)}{hint}"
    endpoints = [("--listen", args.listen), ("--seed-endpoint", args.seed_endpoint)]
    endpoints += [("--connect", endpoint) for endpoint in args.connect]
    for flag, endpoint in endpoints:
        if endpoint is not None and not endpoint.startswith("tls/"):
            return f"--secure runs over TLS only: {flag} {endpoint} is not a tls/ endpoint"
    return None


def _up(args: argparse.Namespace) -> int:
    from coordinator.teamfile import TeamFileError, load_team_file
    from ctrlgraph.runtime.processes import free_port

    _logging(args.log_level)
    try:
        team = load_team_file(args.team_file)
    except TeamFileError as err:
        return _fail("up", str(err))
    if args.ros2:
        from ctrlgraph.ros2 import missing_extra

        missing = missing_extra(load=False)
        if missing is not None:
            return _fail("up", missing)
    problem = _selection_problem(args, team)
    if problem is None and args.secure is not None:
        problem = _secure_problem(args, team)
    if problem is not None:
        return _fail("up", problem)
    protocol = "tls" if args.secure is not None else "tcp"
    seed = args.seed_endpoint or f"{protocol}/127.0.0.1:{free_port()}"
    # The agent server first: its imports overlap ours (the plan's), our session and the world.
    server = _agent_server(args, args.team or team.name)
    try:
        plan = plan_up(args, team, seed_endpoint=seed)
        return run_async("up", lambda: _run_up(args, plan, server))
    finally:
        if server is not None:  # after _run_up has stopped the agents
            server.close()


def _selection_problem(args: argparse.Namespace, team: Team) -> str | None:
    """What is wrong with ``--robots`` / ``--no-world`` / ``--world-only``, if anything."""
    if args.world_only and (args.robots is not None or args.ros2):
        return "--world-only runs no agent: it cannot be combined with --robots or --ros2"
    if args.robots is not None:
        known = {robot.id for robot in team.graph.robots}
        unknown = sorted(set(args.robots) - known)
        if unknown:
            return (
                f"--robots: {', '.join(unknown)} {'is' if len(unknown) == 1 else 'are'} "
                f"not a robot of {args.team_file} (its robots: {', '.join(sorted(known))})"
            )
    return None


async def _run_up(args: argparse.Namespace, plan: UpPlan, server: ForkServer | None) -> int:
    from ctrlgraph.cli.forkserver import ForkServerError, is_forkable
    from ctrlgraph.runtime.lifecycle import repeat, stop_on_signals
    from ctrlgraph.runtime.observer import TeamObserver
    from ctrlgraph.runtime.processes import Child, spawn, terminate
    from ctrlgraph.runtime.zenoh_transport import open_transport

    started = time.monotonic()

    def report(text: str) -> None:
        print(f"[{time.monotonic() - started:7.2f}s] {text}", flush=True)

    transport = await open_transport(plan.observer)
    observer = TeamObserver(transport, plan.team, on_change=report)
    observer.start()
    children: dict[str, Child] = {}
    status = 0

    def watch_children() -> bool:
        nonlocal status
        observer.tick()
        for label, child in list(children.items()):
            if child.poll() is not None:
                report(f"process {label} exited with status {child.returncode}")
                del children[label]
                if label == "world" and child.returncode != 0:
                    # The simulated perception is gone: the run failed; stop the team.
                    status = _fail(
                        "up",
                        f"the world process exited with status {child.returncode}; "
                        "stopping the team",
                        1,
                    )
                    return False
        return True

    try:
        for label, command in plan.commands:
            if server is not None and is_forkable(command):
                try:
                    children[label] = server.spawn(command)
                    continue
                except ForkServerError as err:
                    report(f"{err}; starting the remaining agents with exec")
                    server = None
            children[label] = spawn(command)
        agents = sum(1 for label in children if label not in ("world", "ros2"))
        world = " and a world" if "world" in children else " (no world)"
        report(
            f"team {plan.team}: started {agents} agents{world} "
            f"(seed endpoint {plan.seed_endpoint}); Ctrl-C stops everything"
        )
        with stop_on_signals(asyncio.Event()) as stop:
            await repeat(watch_children, period_s=0.2, stop=stop, duration_s=args.duration)
        if args.summary and observer.view.graph is not None:
            print(observer.view.table(), flush=True)
    finally:
        observer.close()
        terminate(children.values(), grace_s=5.0)
        await transport.close()
    return status


def _agent_server(args: argparse.Namespace, team: str) -> ForkServer | None:
    """The agent server of ``--agent-start fork`` (docs/operations.md), if it can start."""
    if args.agent_start != "fork" or args.world_only or args.ros2:
        return None
    if not sys.platform.startswith("linux"):
        return None
    from ctrlgraph.cli.forkserver import ForkServer

    try:
        return ForkServer(team=team)
    except OSError as err:
        log.warning("cannot start the agent server (%s); starting agents with exec", err)
        return None


# -- watch -------------------------------------------------------------------------------------


def _watch(args: argparse.Namespace) -> int:
    _logging(args.log_level)
    return run_async("watch", lambda: _run_watch(args))


async def _run_watch(args: argparse.Namespace) -> int:
    from ctrlgraph.runtime.lifecycle import repeat, stop_on_signals
    from ctrlgraph.runtime.observer import TeamObserver
    from ctrlgraph.runtime.zenoh_transport import open_transport

    transport = await open_transport(zenoh_options(args))
    recorder = None
    target = rerun_target(args)
    if target is not None:
        from ctrlgraph.runtime.viz import TeamRecorder, open_recording

        recorder = TeamRecorder(open_recording(target, recording_id=f"{args.team}-watch"))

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
    first = True

    def show() -> None:
        nonlocal first
        observer.tick()
        if not args.quiet and not first:
            print(observer.view.table(), flush=True)
        first = False

    try:
        await observer.fetch_current()
        with stop_on_signals(asyncio.Event()) as stop:
            await repeat(show, period_s=args.interval, stop=stop, duration_s=args.duration)
        show()
    finally:
        observer.close()
        await transport.close()
        if recorder is not None:
            recorder.rec.flush()
            recorder.rec.disconnect()
    return 0


# -- the parsers -------------------------------------------------------------------------------


def add_commands(commands: Any) -> None:
    """Register ``agent``, ``coordinator``, ``up`` and ``watch``."""
    coordinator_flags, zenoh_flags = coordinator_parser(), zenoh_parser()
    estimator_flags = estimator_parser()

    agent = commands.add_parser(
        "agent",
        parents=[
            coordinator_flags,
            estimator_flags,
            zenoh_flags,
            rerun_parser(),
            logging_parser("info"),
        ],
        help="run one robot's agent",
    )
    agent.add_argument("--team", required=True, type=identifier)
    agent.add_argument("--id", required=True, type=identifier, help="this robot's id")
    agent.add_argument("--robot-type", default=None, help="type1, type2, type3, kinect, uav or ugv")
    agent.add_argument(
        "--sensors",
        default=None,
        metavar="A,B",
        help="the sensor configurations mounted on this robot (default: its type's)",
    )
    agent.add_argument("--dims", type=int, choices=(1, 2, 3), default=2)
    agent.add_argument("--no-coordinator", action="store_true", help="never act as coordinator")
    agent.set_defaults(handler=_agent)

    coordinator = commands.add_parser(
        "coordinator",
        parents=[coordinator_flags, zenoh_flags, logging_parser("info")],
        help="run a standalone coordinator candidate",
    )
    coordinator.add_argument("--team", required=True, type=identifier)
    coordinator.add_argument(
        "--id", required=True, type=identifier, help="candidate id (ordered with robot ids)"
    )
    coordinator.set_defaults(handler=_coordinator)

    up = commands.add_parser(
        "up",
        parents=[coordinator_flags, estimator_flags, logging_parser("warning")],
        help="run a simulated team: one agent process per robot",
    )
    up.add_argument("team_file", metavar="TEAM_FILE")
    up.add_argument("--team", default=None, type=identifier, help="override the file's team name")
    up.add_argument(
        "-e",
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="also connect every process to this endpoint (another up, a router, a robot)",
    )
    up.add_argument(
        "--listen",
        default=None,
        metavar="ENDPOINT",
        help="where each started process listens (default: tcp/127.0.0.1:0, a free port; "
        "tls/127.0.0.1:0 with --secure); "
        "use an address other hosts reach when part of the team runs elsewhere",
    )
    up.add_argument(
        "--seed-endpoint",
        default=None,
        metavar="ENDPOINT",
        help="where this up's own observer listens and every process connects "
        "(default: a free loopback port)",
    )
    up.add_argument(
        "--robots",
        type=id_list,
        default=None,
        metavar="ID,ID,...",
        help="start only these robots' agents (default: every robot of the team file)",
    )
    placement = up.add_mutually_exclusive_group()
    placement.add_argument(
        "--no-world",
        action="store_true",
        help="start no simulated perception (another up --world-only or real robots provide it)",
    )
    placement.add_argument(
        "--world-only",
        action="store_true",
        help="run only the simulated perception for the whole team file, no agent",
    )
    up.add_argument("--lease-ms", type=positive_int, default=DEFAULT_LEASE_MS)
    zenoh_config = up.add_mutually_exclusive_group()
    zenoh_config.add_argument(
        "-c",
        "--config",
        default=None,
        metavar="FILE",
        help="a zenoh JSON5 config for every process (endpoint flags are inserted into it)",
    )
    zenoh_config.add_argument(
        "--secure",
        default=None,
        metavar="DIR",
        help="run every process on its own principal's config from DIR (ctrlgraph secure "
        "init), over tls/ endpoints",
    )
    up.add_argument("--seed", type=int, default=0)
    up.add_argument("--rate", type=positive_float, default=10.0, help="detections per second")
    up.add_argument(
        "--duration", type=positive_float, default=None, help="stop after this many seconds"
    )
    up.add_argument("--summary", action="store_true", help="print the team table when stopping")
    up.add_argument(
        "--ros2",
        action="store_true",
        help="agents fed from ROS 2 topics, the team mirrored onto ROS 2 (docs/ros2.md)",
    )
    up.add_argument("--agent-log-level", type=str.lower, choices=LOG_LEVELS, default="warning")
    up.add_argument(
        "--agent-start",
        choices=("fork", "exec"),
        default="fork",
        help="fork: every agent forked from one pre-imported agent server (shared memory, "
        "fast start; Linux); exec: one new Python process per agent (default: fork)",
    )
    up.set_defaults(handler=_up)

    watch = commands.add_parser(
        "watch",
        parents=[zenoh_flags, rerun_parser(), logging_parser("warning")],
        help="live read-only view of a team",
    )
    watch.add_argument("--team", required=True, type=identifier)
    watch.add_argument("--interval", type=positive_float, default=1.0)
    watch.add_argument("--duration", type=positive_float, default=None)
    watch.add_argument("--quiet", action="store_true", help="only print changes")
    watch.set_defaults(handler=_watch)
