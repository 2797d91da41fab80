"""The static world process: publishes every robot's noisy detections from a team file.

This is what ``ctrlgraph up`` starts beside the agents: it plays the perception stacks of a team
standing still, on the same ``ctrlgraph/<team>/robot/<id>/detections`` keys a real robot's
perception would use. ``python -m sim_harness.static_world TEAM_FILE [zenoh flags]``.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import signal
import time
from collections.abc import Sequence

from coordinator.teamfile import TeamFileError, load_team_file
from protocol import keys
from protocol.messages import encode
from protocol.zenoh_transport import open_transport, options_from_args, zenoh_flags
from sim_harness.world import World

__all__ = ["main", "run_world"]

log = logging.getLogger("ctrlgraph.world")


async def run_world(
    world: World, transport: object, *, team: str, rate_hz: float, stop: asyncio.Event
) -> None:
    """Publish every robot's detections at ``rate_hz`` until ``stop`` is set."""
    period = 1.0 / rate_hz
    next_time = time.monotonic()
    while not stop.is_set():
        stamp = time.time()
        for robot in world.robots:
            payload = encode(world.detections(robot, stamp))
            transport.publish(keys.robot_key(team, robot, "detections"), payload)  # type: ignore[attr-defined]
        next_time += period
        delay = max(0.0, next_time - time.monotonic())
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stop.wait(), delay)


async def _main(args: argparse.Namespace) -> int:
    team = load_team_file(args.team_file)
    world = World(team, seed=args.seed)
    transport = await open_transport(options_from_args(args))
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    log.info("world of team %s: %d robots at %.0f Hz", team.name, len(world.robots), args.rate)
    try:
        await run_world(world, transport, team=args.team or team.name, rate_hz=args.rate, stop=stop)
    finally:
        await transport.close()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run the static world."""
    parser = argparse.ArgumentParser(prog="ctrlgraph-world", description=__doc__.split("\n\n")[0])
    parser.add_argument("team_file")
    parser.add_argument("--team", default=None, help="override the team name of the file")
    parser.add_argument("--rate", type=float, default=10.0, help="detections per second per robot")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--log-level", default="warning")
    zenoh_flags(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(name)s %(message)s")
    try:
        return asyncio.run(_main(args))
    except TeamFileError as err:
        print(f"ctrlgraph world: error: {err}")
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
