"""A hostile peer built from stock Zenoh and msgpack only -- no ctrlgraph code.

    python benchmarks/attacker.py --team T --connect ENDPOINT ATTACK [--count N] [--seed S]
        [--robots 1,2,3] [--parent-of 2=1] [--rate HZ]

It joins a team's Zenoh network the way anyone on it could and sends what the hostile-input
issue measured, or a seeded fuzz flood over every key and queryable; then it prints one JSON line
(what it sent). ATTACK is one of :data:`ATTACKS` or ``fuzz``. It imports nothing from the
project on purpose: a defence that only holds against our own encoder holds against nobody.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import sys
import time
from collections.abc import Callable, Iterator

import msgpack
import zenoh

U64_MAX = 2**64 - 1
# The mean error of every edge the attacker forges: lets a benchmark tell them from real ones.
FORGED_ERROR_M = 0.001234


def envelope(kind: str, body: object, version: object = 1) -> bytes:
    return msgpack.packb({"v": version, "kind": kind, "body": body}, use_bin_type=True)


def graph_body(
    epoch: int, coordinator: str, robots: list[str], *, padding_robots: int = 0
) -> dict[str, object]:
    members = list(robots) + [f"fake{k:05d}" for k in range(padding_robots)]
    anchor = members[0]
    return {
        "epoch": epoch,
        "coordinator": coordinator,
        "anchor": anchor,
        "parents": {m: {"parent": anchor, "config": "kinect_rgbd"} for m in members[1:]},
        "frames": [{"anchor": anchor, "members": members}],
        "members": members,
        "objective": "error",
        "criterion": "mean",
        "policy": "neutral",
        "strategy": "optimal",
        "stamp": time.time(),
    }


def pose_body(robot: str, **override: object) -> dict[str, object]:
    body: dict[str, object] = {
        "robot": robot,
        "frame": robot,
        "epoch": 1,
        "parent": None,
        "position": [0.0, 0.0],
        "covariance": [[1e-4, 0.0], [0.0, 1e-4]],
        "hops": 0,
        "state": "aligned",
        "stamp": time.time(),
    }
    body.update(override)
    return body


def edges_body(robot: str, target: str, **override: object) -> dict[str, object]:
    body: dict[str, object] = {
        "robot": robot,
        "stamp": time.time(),
        "seq": 1,
        "edges": [
            {
                "target": target,
                "config": "kinect_rgbd",
                "error": {"range": {"dist": "normal", "mean": FORGED_ERROR_M, "std": 0.0001}},
                "cost": {},
                "distance_m": 1.0,
                "target_kind": "robot",
            }
        ],
    }
    body.update(override)
    return body


def detections_body(robot: str, target: str, position: list[float]) -> dict[str, object]:
    return {
        "robot": robot,
        "stamp": time.time(),
        "yaw_rad": 0.0,
        "yaw_std_rad": 0.0,
        "detections": [
            {
                "target": target,
                "config": "kinect_rgbd",
                "position": position,
                "covariance": [[1e-4, 0.0], [0.0, 1e-4]],
                "stamp": time.time(),
            }
        ],
    }


class Attack:
    """What one attack sends, as ``(key, payload)`` pairs."""

    def __init__(
        self,
        team: str,
        robots: list[str],
        parents: dict[str, str],
        *,
        anchor: str | None = None,
        epoch: int = 1,
    ) -> None:
        self.team, self.robots, self.parents = team, robots, parents
        # Poses that look right: in the team's frame, at its current epoch.
        self.anchor, self.epoch = anchor or robots[0], epoch
        self.prefix = f"ctrlgraph/{team}"

    def robot_key(self, robot: str, topic: str) -> str:
        return f"{self.prefix}/robot/{robot}/{topic}"

    def graph_key(self, coordinator: str) -> str:
        """Each coordinator announces on its own key (a graph on another's key is dropped)."""
        return f"{self.prefix}/control_graph/{coordinator}"

    # -- the table ---------------------------------------------------------------
    def graph_epoch_max(self) -> Iterator[tuple[str, bytes]]:
        body = graph_body(U64_MAX, "zz-never-elected", self.robots)
        yield self.graph_key("zz-never-elected"), envelope("control_graph", body)

    def graph_epoch_max_as_coordinator(self) -> Iterator[tuple[str, bytes]]:
        # The lowest id is the elected coordinator in a team without a standalone one.
        body = graph_body(2**53 - 1, self.robots[0], list(reversed(self.robots)))
        yield self.graph_key(self.robots[0]), envelope("control_graph", body)
        body |= {"term": 2**53 - 1}  # the top fence there is
        yield self.graph_key(self.robots[0]), envelope("control_graph", body)

    def detections_huge(self) -> Iterator[tuple[str, bytes]]:
        robot, target = self.robots[-1], self.robots[0]
        body = detections_body(robot, target, [1.7e308, 1.7e308])
        yield self.robot_key(robot, "detections"), envelope("detections", body)

    def pose_hops_max(self) -> Iterator[tuple[str, bytes]]:
        for parent in sorted(set(self.parents.values())):
            body = pose_body(parent, hops=U64_MAX, frame=self.anchor, epoch=self.epoch)
            yield self.robot_key(parent, "pose"), envelope("pose", body)

    def pose_hops_at_bound(self) -> Iterator[tuple[str, bytes]]:
        for parent in sorted(set(self.parents.values())):
            for epoch in (self.epoch, 2**53 - 1):
                body = pose_body(parent, hops=10_000, frame=self.anchor, epoch=epoch)
                yield self.robot_key(parent, "pose"), envelope("pose", body)
            far = [1e6, -1e6]
            big = [[1e6, 0.0], [0.0, 1e6]]
            body = pose_body(
                parent, position=far, covariance=big, frame=self.anchor, epoch=self.epoch
            )
            yield self.robot_key(parent, "pose"), envelope("pose", body)

    def graph_flood_fake_ids(self, count: int = 300) -> Iterator[tuple[str, bytes]]:
        for k in range(count):
            body = graph_body(1000 + k, f"fake{k}", self.robots, padding_robots=3500)
            yield self.graph_key(f"fake{k}"), envelope("control_graph", body)

    def edges_seq_poison(self) -> Iterator[tuple[str, bytes]]:
        robot = self.robots[-1]
        body = edges_body(robot, self.robots[0], seq=2**63, stamp=1e300)
        yield self.robot_key(robot, "edges"), envelope("edges", body)
        body = edges_body(robot, self.robots[0], seq=2**53 - 1, stamp=1e11)
        yield self.robot_key(robot, "edges"), envelope("edges", body)

    def covariance_overflow(self) -> Iterator[tuple[str, bytes]]:
        for parent in sorted(set(self.parents.values()) or {self.robots[0]}):
            cov = [[1e-4, 1e155], [1e155, 1e-4]]
            body = pose_body(parent, covariance=cov, frame=self.anchor, epoch=self.epoch)
            yield self.robot_key(parent, "pose"), envelope("pose", body)

    def version_flood(self, count: int = 20_000) -> Iterator[tuple[str, bytes]]:
        keys = [self.robot_key(r, t) for r in self.robots for t in ("pose", "edges")]
        for k in range(count):
            yield keys[k % len(keys)], envelope("pose", {}, version=10_000 + k)

    def same_family(self) -> Iterator[tuple[str, bytes]]:
        """More of each family: NaN, infinities, bools for numbers, wrong shapes, lies."""
        r0, r1 = self.robots[0], self.robots[-1]
        nan, inf = math.nan, math.inf
        yield (
            self.robot_key(r1, "detections"),
            envelope("detections", detections_body(r1, r0, [nan, 0.0])),
        )
        yield (
            self.robot_key(r1, "detections"),
            envelope("detections", detections_body(r1, r0, [inf, -inf])),
        )
        yield (
            self.robot_key(r1, "detections"),
            envelope("detections", detections_body(r1, r1, [0.0, 0.0])),
        )
        yield (
            self.robot_key(r0, "pose"),
            envelope("pose", pose_body(r0, covariance=[[-1.0, 0.0], [0.0, -1.0]])),
        )
        yield self.robot_key(r0, "pose"), envelope("pose", pose_body(r0, position=[True, False]))
        yield self.robot_key(r0, "pose"), envelope("pose", pose_body(r0, epoch=-1))
        yield self.robot_key(r0, "pose"), envelope("pose", pose_body(r0, stamp=nan))
        yield self.robot_key(r0, "pose"), envelope("pose", pose_body(r0), version=True)
        yield self.robot_key(r0, "pose"), envelope("pose", pose_body(r0), version=1.0)
        yield self.robot_key(r0, "pose"), envelope("pose", pose_body(r1))  # body robot lies
        yield self.robot_key(r1, "edges"), envelope("edges", edges_body(r1, r1))  # a self-loop
        yield (
            self.robot_key(r1, "edges"),
            envelope("edges", edges_body(r1, r0, edges=[edges_body(r1, r0)["edges"][0]] * 2)),
        )  # the same edge twice
        yield self.graph_key(r0), envelope("control_graph", graph_body(0, r0, self.robots))
        yield (
            self.graph_key(r0),
            envelope("control_graph", graph_body(5, r0, self.robots) | {"frames": []}),
        )
        yield self.graph_key(r1), envelope("control_graph", graph_body(9, r0, self.robots))
        cyclic = graph_body(2**40, "zz-never-elected", self.robots)
        cyclic["parents"] = {r: {"parent": r, "config": "x"} for r in self.robots}
        yield self.graph_key("zz-never-elected"), envelope("control_graph", cyclic)

    # -- fuzz ----------------------------------------------------------------------------
    def fuzz(self, count: int, rng: random.Random) -> Iterator[tuple[str, bytes]]:
        """Seeded random payloads on every key of the team (real and invented ids)."""
        topics = ("detections", "edges", "pose")
        valid: list[Callable[[str], tuple[str, object]]] = [
            lambda r: ("pose", pose_body(r)),
            lambda r: ("edges", edges_body(r, rng.choice(self.robots))),
            lambda r: ("detections", detections_body(r, rng.choice(self.robots), [1.0, 0.5])),
            lambda r: ("control_graph", graph_body(rng.randrange(1, 2**53), r, self.robots)),
        ]
        for _ in range(count):
            robot = rng.choice(self.robots) if rng.random() < 0.5 else f"x{rng.randrange(10**6)}"
            topic = rng.choice(topics)
            key = self.graph_key(robot) if rng.random() < 0.15 else self.robot_key(robot, topic)
            kind, body = rng.choice(valid)(robot)
            roll = rng.random()
            if roll < 0.25:
                payload = rng.randbytes(rng.randrange(0, 64))
            elif roll < 0.5:
                payload = envelope(kind, mutate(body, rng))
            elif roll < 0.6:
                payload = envelope(rng.choice(["pose", "edges", "x", 7, None]), body)
            elif roll < 0.7:
                payload = envelope(
                    kind, body, version=rng.choice([0, 2, -1, True, 1.0, "1", 2**64 - 1])
                )
            elif roll < 0.8:
                packed = bytearray(envelope(kind, body))
                for _ in range(rng.randrange(1, 4)):
                    packed[rng.randrange(len(packed))] = rng.randrange(256)
                payload = bytes(packed)
            else:
                payload = envelope(kind, body)  # well-formed but possibly a lie
            yield key, payload


def mutate(value: object, rng: random.Random) -> object:
    """A random structural change somewhere in ``value``."""
    extremes = [
        math.nan,
        math.inf,
        -math.inf,
        1e308,
        -1e308,
        2**64 - 1,
        -(2**63),
        2**53,
        0,
        -1,
        True,
        None,
        "",
        "x" * 300,
        [],
        {},
        [[1e155]],
        b"\x00",
    ]
    if isinstance(value, dict) and value and rng.random() < 0.8:
        key = rng.choice(list(value))
        out = dict(value)
        if rng.random() < 0.15:
            del out[key]
        else:
            out[key] = mutate(value[key], rng)
        return out
    if isinstance(value, list) and value and rng.random() < 0.8:
        out_list = list(value)
        k = rng.randrange(len(out_list))
        out_list[k] = mutate(out_list[k], rng)
        if rng.random() < 0.1:
            out_list *= rng.randrange(2, 50)
        return out_list
    return rng.choice(extremes)


ATTACKS = (
    "graph_epoch_max",
    "graph_epoch_max_as_coordinator",
    "detections_huge",
    "pose_hops_max",
    "pose_hops_at_bound",
    "graph_flood_fake_ids",
    "edges_seq_poison",
    "covariance_overflow",
    "version_flood",
    "same_family",
)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("attack", choices=(*ATTACKS, "fuzz", "liveliness_flood"))
    parser.add_argument("--team", required=True)
    parser.add_argument("--connect", required=True)
    parser.add_argument("--robots", default="1,2,3")
    parser.add_argument("--parent-of", action="append", default=[], metavar="CHILD=PARENT")
    parser.add_argument("--anchor", default=None, help="the team's anchor (frame of forged poses)")
    parser.add_argument("--epoch", type=int, default=1, help="the team's current epoch")
    parser.add_argument("--count", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rate", type=float, default=0.0, help="payloads per second (0: flat out)")
    parser.add_argument("--hold", type=float, default=0.5, help="seconds to stay before leaving")
    args = parser.parse_args(argv)
    robots = args.robots.split(",")
    parents = dict(item.split("=", 1) for item in args.parent_of)
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("connect/endpoints", json.dumps([args.connect]))
    config.insert_json5("scouting/multicast/enabled", "false")
    attack = Attack(args.team, robots, parents, anchor=args.anchor, epoch=args.epoch)
    rng = random.Random(args.seed)
    sent = 0
    gets = 0
    started = time.monotonic()
    with zenoh.open(config) as session:
        time.sleep(0.5)  # let the routing of the new peer settle before the first put
        publishers: dict[str, zenoh.Publisher] = {}
        tokens = []
        if args.attack == "liveliness_flood":
            for k in range(args.count):
                prefix = f"ctrlgraph/{args.team}/alive/{rng.choice(['robot', 'coordinator'])}"
                tokens.append(session.liveliness().declare_token(f"{prefix}/t{k}"))
            sent = args.count
        else:
            items = (
                attack.fuzz(args.count, rng)
                if args.attack == "fuzz"
                else getattr(attack, args.attack)()
            )
            for key, payload in items:
                publisher = publishers.get(key)
                if publisher is None:
                    if len(publishers) > 2000:
                        session.put(key, payload)
                    else:
                        publisher = publishers[key] = session.declare_publisher(key)
                if publisher is not None:
                    publisher.put(payload)
                sent += 1
                if args.attack == "fuzz" and sent % 500 == 0:
                    # The queryables too: a get on the graph and on a pose, replies discarded.
                    for selector in (
                        f"ctrlgraph/{args.team}/control_graph/*",
                        attack.robot_key(rng.choice(robots), "pose"),
                    ):
                        for _ in session.get(selector, timeout=0.2):
                            pass
                        gets += 1
                if args.rate > 0:
                    time.sleep(1.0 / args.rate)
        time.sleep(args.hold)  # let the last puts leave (and tokens be seen) before closing
        for token in tokens:
            token.undeclare()
    print(
        json.dumps(
            {
                "attack": args.attack,
                "sent": sent,
                "gets": gets,
                "seconds": round(time.monotonic() - started, 2),
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
