"""A team observer for tests whose team lives in other network namespaces.

    python -m tests.netwatch TEAM [zenoh flags]

Prints, every 0.1 s, one JSON line of what it sees: the live robots and candidates, the graph it
follows (the agents' own acceptance rule), every robot's latest pose, and every graph announced
by anyone (coordinator, epoch, anchor, frames) since the last line -- so a test in the root
namespace can follow a team it cannot reach directly
(``ip netns exec NS python -m tests.netwatch``).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time

from ctrlgraph.runtime.lifecycle import repeat, stop_on_signals
from ctrlgraph.runtime.observer import TeamObserver
from ctrlgraph.runtime.options import zenoh_options, zenoh_parser
from ctrlgraph.runtime.zenoh_transport import open_transport
from protocol.messages import ControlGraphMessage, Message


async def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(parents=[zenoh_parser()])
    parser.add_argument("team")
    args = parser.parse_args(argv)
    transport = await open_transport(zenoh_options(args))
    announced: list[dict[str, object]] = []

    def on_message(key: str, message: Message) -> None:
        if isinstance(message, ControlGraphMessage):
            announced.append(
                {
                    "coordinator": message.coordinator,
                    "term": message.term,
                    "epoch": message.epoch,
                    "anchor": message.anchor,
                    "frames": [[f.anchor, list(f.members)] for f in message.frames],
                    "parents": {r: link.parent for r, link in message.parents.items()},
                }
            )

    observer = TeamObserver(transport, args.team, on_message=on_message)
    observer.start()

    def emit() -> None:
        view, graph = observer.view, observer.view.graph
        line = {
            "t": time.time(),
            "robots": sorted(view.robots),
            "candidates": sorted(view.candidates),
            "graph": None
            if graph is None
            else {
                "coordinator": graph.coordinator,
                "term": graph.term,
                "epoch": graph.epoch,
                "anchor": graph.anchor,
            },
            "poses": {
                r: [p.state, p.frame, p.epoch, p.parent, p.stamp] for r, p in view.poses.items()
            },
            "announced": list(announced),
        }
        announced.clear()
        print(json.dumps(line), flush=True)

    try:
        with stop_on_signals(asyncio.Event()) as stop:
            await repeat(emit, period_s=0.1, stop=stop)
    finally:
        observer.close()
        await transport.close()
    return 0


if __name__ == "__main__":
    sys.exit(asyncio.run(main(sys.argv[1:])))
