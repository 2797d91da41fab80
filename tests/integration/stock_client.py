"""A stock Zenoh + msgpack client with no ctrlgraph code: prints the team's control graph as JSON.

    python stock_client.py TEAM ENDPOINT TIMEOUT_S

It subscribes to ``ctrlgraph/<team>/control_graph/**`` (every coordinator announces on its own
``control_graph/<id>``) and also queries it (``get``), and prints the
first envelope it receives, decoded with plain msgpack, as one JSON line.
"""

import json
import sys
import threading

import msgpack
import zenoh

team, endpoint, timeout = sys.argv[1], sys.argv[2], float(sys.argv[3])
config = zenoh.Config()
config.insert_json5("mode", '"peer"')
config.insert_json5("connect/endpoints", json.dumps([endpoint]))
config.insert_json5("scouting/multicast/enabled", "false")
key = f"ctrlgraph/{team}/control_graph/**"
got = []
done = threading.Event()


def take(payload):
    if not done.is_set():
        got.append(msgpack.unpackb(payload, raw=False))
        done.set()


with zenoh.open(config) as session:
    subscriber = session.declare_subscriber(key, lambda sample: take(sample.payload.to_bytes()))
    for reply in session.get(key, timeout=min(2.0, timeout)):
        if reply.ok is not None:
            take(reply.ok.payload.to_bytes())
    done.wait(timeout)
    subscriber.undeclare()
print(json.dumps(got[0] if got else None))
