"""The elected coordinator ingesting edges heartbeats: CPU per second of a 1000-robot team.

    ./run bench ingest                  # 1000 robots, 1 Hz heartbeats, 10 s of recorded traffic
    ./run bench ingest --robots 300 --seconds 5

Issue 11's goal: 1000 robots' ``edges`` heartbeats at 1 Hz cost the coordinator under 10 % of
a core. The messages are *recorded* first: a random geometric team of Kinect robots (about ten
edges each, the sensor model's distributions at each measured distance), one ``edges``
message per robot per second, encoded with msgpack exactly as agents publish them (heartbeats
keep their ``seq``; the distances jitter by a few millimetres, as re-measured ones do, so the
weights move a little but never drift past the threshold). The clock is simulated; only CPU
is measured (``time.process_time``, this process).

Three paths over the same payloads, each once per recorded second:

- ``decode``: :func:`protocol.inbound.decode_on_key` -- validation of every field and
  distribution while decoding (msgspec, in one pass; the checked path for anything it
  declines), the key/body check (what every receiver runs);
- ``core``: :class:`coordinator.core.CoordinatorCore` fed the decoded messages as
  ``EdgesReceived`` events (elected, every robot live, a 10 Hz ``Tick`` as the runtime sends),
  after the team's first graph is computed: what the sans-IO core costs per heartbeat;
- ``baseline``: ``msgpack.unpackb`` alone: decoding to plain maps and lists, no validation.

Prints the CPU fraction of each (CPU seconds per second of traffic) and the ratio of decode +
core to the 10 % target.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from collections.abc import Callable

import msgpack
import numpy as np

from coordinator.core import CoordinatorConfig, CoordinatorCore, EdgesReceived, StartupDone
from coordinator.sensors import SENSORS
from protocol import keys
from protocol.events import CoordinatorsChanged, RobotsChanged, Tick
from protocol.inbound import decode_on_key
from protocol.messages import EdgeReport, Edges, encode

TEAM = "bench"
TARGET = 0.10  # of a core


def record(robots: int, seconds: int, *, seed: int = 11) -> list[list[tuple[str, bytes]]]:
    """``seconds`` rounds of one encoded ``edges`` heartbeat per robot: ``[(key, payload)]``."""
    from scipy.spatial import cKDTree

    model = SENSORS["kinect_rgbd"]
    rng = np.random.default_rng(seed)
    mean_degree, range_m = 10.0, 1.5
    side = math.sqrt(robots * math.pi * range_m**2 / mean_degree)
    xy = rng.uniform(0.0, side, (robots, 2))
    pairs = cKDTree(xy).query_pairs(range_m, output_type="ndarray")
    out: dict[int, list[int]] = {v: [] for v in range(robots)}
    for a, b in pairs.tolist():
        out[a].append(b)
        out[b].append(a)
    cost = model.cost_distributions()
    rounds: list[list[tuple[str, bytes]]] = []
    for second in range(seconds):
        payloads = []
        for robot in range(robots):
            reports = []
            for target in sorted(out[robot]):
                distance = float(np.hypot(*(xy[target] - xy[robot])))
                distance = max(0.1, distance + float(rng.normal(0.0, 0.003)))
                reports.append(
                    EdgeReport(
                        target=str(target),
                        config=model.name,
                        error=model.error_distributions(distance),
                        cost=cost,
                        distance_m=round(distance, 4),
                    )
                )
            message = Edges(str(robot), 100.0 + second + robot / robots, 1, tuple(reports))
            payloads.append((keys.robot_key(TEAM, str(robot), "edges"), encode(message)))
        rounds.append(payloads)
    return rounds


def _edges(key: str, payload: bytes) -> Edges:
    message = decode_on_key(TEAM, key, payload, "edges")
    assert isinstance(message, Edges)
    return message


def _cpu(fn: Callable[[], object]) -> float:
    start = time.process_time()
    fn()
    return time.process_time() - start


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="benchmarks ingest")
    parser.add_argument("--robots", type=int, default=1000)
    parser.add_argument("--seconds", type=int, default=10, help="recorded seconds of traffic")
    args = parser.parse_args(argv)
    rounds = record(args.robots, args.seconds + 1)
    first, heartbeats = rounds[0], rounds[1:]
    sizes = [len(p) for _, p in first]
    edge_count = sum(len(_edges(k, p).edges) for k, p in first)
    print(
        f"recorded: {args.robots} robots, {edge_count} edges, {args.seconds} s of 1 Hz "
        f"heartbeats, payload median {statistics.median(sizes):.0f} B"
    )
    ids = frozenset(str(v) for v in range(args.robots))
    core = CoordinatorCore(CoordinatorConfig(team=TEAM, candidate_id="0"))
    now = 0.0
    core.handle(RobotsChanged(ids, now))
    core.handle(CoordinatorsChanged(frozenset({"0"}), now))
    core.handle(StartupDone(now))
    for key, payload in first:
        core.handle(EdgesReceived(_edges(key, payload), now))
    now = 2.0
    core.handle(Tick(now))  # the first graph of the whole team
    assert core.current is not None, "the coordinator announced no graph"
    recomputations = core.recomputations

    decoded = [[_edges(k, p) for k, p in batch] for batch in heartbeats]

    def run_baseline() -> None:
        for batch in heartbeats:
            for _, payload in batch:
                msgpack.unpackb(payload)

    def run_decode() -> None:
        for batch in heartbeats:
            for key, payload in batch:
                decode_on_key(TEAM, key, payload, "edges")

    def run_core() -> None:
        clock = now
        for batch in decoded:
            step = 1.0 / len(batch)
            for k, message in enumerate(batch):
                t = clock + k * step
                core.handle(EdgesReceived(message, t))
                if k % max(1, len(batch) // 10) == 0:
                    core.handle(Tick(t))  # the runtime's 10 Hz tick
            clock += 1.0

    seconds = len(heartbeats)
    figures = {
        "baseline": _cpu(run_baseline) / seconds,
        "decode": _cpu(run_decode) / seconds,
        "core": _cpu(run_core) / seconds,
    }
    labels = {
        "baseline": "msgpack.unpackb alone",
        "decode": "protocol.inbound.decode_on_key",
        "core": "CoordinatorCore EdgesReceived",
    }
    for name, label in labels.items():
        print(f"{name + ':':<10}{label:<34}{figures[name] * 100:7.2f} % of a core")
    total = figures["decode"] + figures["core"]
    print(
        f"decode + core: {total * 100:.2f} % of a core, {total / TARGET:.2f}x the 10 % target; "
        f"{total / figures['baseline']:.1f}x the bare msgpack decoding; "
        f"recomputations during the heartbeats: {core.recomputations - recomputations}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
