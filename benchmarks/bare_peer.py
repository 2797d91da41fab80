"""The footprint benchmark's baseline: a bare zenoh + msgpack peer doing one agent's messaging.

    python -m benchmarks.bare_peer --team T --robot R --parent P --connect ENDPOINT

No project code: it takes robot ``R``'s detections in (10 Hz from the world), its parent ``P``'s
poses in, and puts a small msgpack pose out per detections message, on a key of a sibling team
``<T>-bare`` that the benchmark subscribes to (so Zenoh really routes it, and the real team is not
disturbed). This is the irreducible messaging an agent does; the benchmark runs one such peer
per agent in the same team, at the same time, and reports the agents' CPU and PSS against it.
"""

from __future__ import annotations

import argparse
import json
import threading
import time


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="benchmarks.bare_peer")
    parser.add_argument("--team", required=True)
    parser.add_argument("--robot", required=True)
    parser.add_argument("--parent", default=None)
    parser.add_argument("--connect", required=True)
    parser.add_argument("--lease-ms", type=int, default=None, help="default: zenoh's (10 s)")
    args = parser.parse_args(argv)

    import msgpack
    import zenoh

    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("connect/endpoints", json.dumps([args.connect]))
    config.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    config.insert_json5("scouting/multicast/enabled", "false")
    if args.lease_ms is not None:  # as the agents' links (four keep-alives per lease)
        config.insert_json5("transport/link/tx/lease", str(args.lease_ms))
        config.insert_json5("transport/link/tx/keep_alive", "4")
    session = zenoh.open(config)
    out_key = f"ctrlgraph/{args.team}-bare/robot/{args.robot}/pose"
    publisher = session.declare_publisher(out_key)
    parent_pose: list[object] = [None]

    def on_detections(sample: zenoh.Sample) -> None:
        message = msgpack.unpackb(sample.payload.to_bytes())
        pose = {"robot": args.robot, "stamp": time.time(), "in": len(message)}
        pose["parent"] = parent_pose[0] is not None
        publisher.put(msgpack.packb(pose))

    def on_parent(sample: zenoh.Sample) -> None:
        parent_pose[0] = msgpack.unpackb(sample.payload.to_bytes())

    base = f"ctrlgraph/{args.team}/robot"
    subscribers = [
        session.declare_subscriber(
            f"{base}/{args.robot}/detections",
            zenoh.handlers.Callback(on_detections, indirect=False),
        )
    ]
    if args.parent is not None:
        subscribers.append(
            session.declare_subscriber(
                f"{base}/{args.parent}/pose", zenoh.handlers.Callback(on_parent, indirect=False)
            )
        )
    # The subscriptions live until SIGTERM ends the process (its default action).
    threading.Event().wait()
    return 0 if subscribers else 1


if __name__ == "__main__":
    raise SystemExit(main())
