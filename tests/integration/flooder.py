"""A stock Zenoh client with no ctrlgraph code that floods a team with junk until killed.

    python flooder.py TEAM ENDPOINT SECONDS EXPENSIVE_PAYLOAD_FILE

Junk on ``ctrlgraph/<team>/robot/<fake id>/edges`` under 20,000 invented ids (small, and every
20th a 300 KiB msgpack structure that takes milliseconds to unpack), on robot 1's own edges key,
on ``control_graph`` (small; every 10th the payload of EXPENSIVE_PAYLOAD_FILE, a valid 1.5 MiB
graph that takes 0.1 s to decode; every 200th 3 MiB, beyond the limit), and 2,000 invented
liveliness tokens. It prints ``flooding`` once connected and the number of rounds when done.
"""

import json
import os
import sys
import time

import msgpack
import zenoh

team, endpoint, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
with open(sys.argv[4], "rb") as file:
    expensive = file.read()
config = zenoh.Config()
config.insert_json5("mode", '"peer"')
config.insert_json5("connect/endpoints", json.dumps([endpoint]))
config.insert_json5("scouting/multicast/enabled", "false")
graph_key = f"ctrlgraph/{team}/control_graph/1"
small = os.urandom(64)
big = msgpack.packb({"v": 2, "kind": "edges", "body": list(range(60_000))})
oversized = os.urandom(3 * 1024 * 1024)

with zenoh.open(config) as session:
    tokens = [
        session.liveliness().declare_token(f"ctrlgraph/{team}/alive/robot/fake{n}")
        for n in range(2000)
    ]
    publishers = {}

    def put(key, payload):
        publisher = publishers.get(key)
        if publisher is None:
            if len(publishers) > 1000:
                publishers.popitem()[1].undeclare()
            publisher = publishers[key] = session.declare_publisher(key)
        publisher.put(payload)

    print("flooding", flush=True)
    n = 0
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        fake = f"fake{n % 20_000}"
        session.put(f"ctrlgraph/{team}/robot/{fake}/edges", small)
        put(graph_key, small + n.to_bytes(4, "little"))
        if n % 20 == 0:
            session.put(f"ctrlgraph/{team}/robot/{fake}/edges", big)
            put(f"ctrlgraph/{team}/robot/1/edges", small)
        if n % 10 == 0:
            put(graph_key, expensive)
        if n % 200 == 0:
            put(graph_key, oversized)
        n += 1
    for token in tokens:
        token.undeclare()
print(n, flush=True)
