"""Stock Zenoh alone: is a subscriber declared while its link stalls ever matched?

    python -m benchmarks.chaos_probe [--trials 16] [--wait 20]

Found by the chaos run (docs/benchmarks.md): a robot re-parented onto a robot whose link was
losing packets waited 67 s for its new parent's first pose, although the parent kept
publishing and every other peer heard it. This reproduces it with nothing but ``zenoh``: peer A
(network namespace A) publishes on ``probe/pose`` at 20 Hz and holds a liveliness token; peer B
(namespace B, linked to A directly) declares a subscriber on that key in the middle of a
0.7-1.0 s blackout of A's link (``NetLab.blackhole``: every packet silently dropped, shorter
than the 1 s lease), then counts what it receives in the 3 s after the blackout -- and, if
nothing, in the next ``--wait`` seconds. One JSON line per trial and a summary line; exit 1 if a
subscriber was never matched. Needs root and iproute2.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

from tests.netlab import NetLab, unavailable

_SESSION = r"""
import json, sys, time, zenoh
config = zenoh.Config()
config.insert_json5("mode", '"peer"')
config.insert_json5("listen/endpoints", json.dumps([sys.argv[1]]))
config.insert_json5("connect/endpoints", json.dumps([sys.argv[2]]))
retry = {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}
config.insert_json5("connect/retry", json.dumps(retry))
config.insert_json5("scouting/multicast/enabled", "false")
config.insert_json5("transport/link/tx/lease", "1000")
config.insert_json5("transport/link/tx/keep_alive", "4")
session = zenoh.open(config)
"""

PUBLISHER = (
    _SESSION
    + r"""
token = session.liveliness().declare_token("probe/alive/a")
publisher = session.declare_publisher("probe/pose")
k = 0
while True:
    k += 1
    publisher.put(str(k))
    time.sleep(0.05)
"""
)

SUBSCRIBER = (
    _SESSION
    + r"""
got, tokens, sub, declared = [], [], None, 0.0
session.liveliness().declare_subscriber(
    "probe/alive/**", lambda s: tokens.append(str(s.kind)), history=True
)
for line in sys.stdin:
    command = line.strip()
    if command == "declare":
        got.clear()
        declared, changes = time.time(), len(tokens)
        sub = session.declare_subscriber("probe/pose", lambda s: got.append(time.time()))
        print(json.dumps({"declared": declared}), flush=True)
    elif command in ("count", "undeclare"):
        first = got[0] - declared if got else None
        print(json.dumps({"received": len(got), "first_after_s": first,
                          "token_changes": len(tokens) - changes}), flush=True)
        if command == "undeclare" and sub is not None:
            sub.undeclare()
"""
)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=16)
    parser.add_argument("--wait", type=float, default=20.0)
    args = parser.parse_args(argv)
    reason = unavailable()
    if reason is not None:
        print(f"chaos_probe: {reason}", file=sys.stderr)
        return 2
    never = 0
    with NetLab(["A", "B"]) as lab:
        a, b = f"tcp/{lab.address('A')}:7447", f"tcp/{lab.address('B')}:7447"
        publisher = subprocess.Popen(lab.command("A", [sys.executable, "-c", PUBLISHER, a, b]))
        subscriber = subprocess.Popen(
            lab.command("B", [sys.executable, "-c", SUBSCRIBER, b, a]),
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert subscriber.stdin is not None and subscriber.stdout is not None

        def ask(command: str) -> dict[str, object]:
            assert subscriber.stdin is not None and subscriber.stdout is not None
            subscriber.stdin.write(command + "\n")
            subscriber.stdin.flush()
            answer: dict[str, object] = json.loads(subscriber.stdout.readline())
            return answer

        try:
            time.sleep(3.0)  # the two peers link up
            for trial in range(args.trials):
                blackout = (0.7, 0.8, 0.9, 1.0)[trial % 4]
                lab.blackhole("A", on=True)
                time.sleep(blackout / 2)
                ask("declare")
                time.sleep(blackout / 2)
                lab.blackhole("A", on=False)
                time.sleep(3.0)
                line: dict[str, object] = {"trial": trial + 1, "blackout_s": blackout}
                line.update(ask("count"))
                if line["received"] == 0:
                    time.sleep(args.wait)
                    later = ask("count")
                    line[f"received_after_{3 + args.wait:.0f}_s"] = later["received"]
                    line["token_changes"] = later["token_changes"]
                    never += later["received"] == 0
                ask("undeclare")
                print(json.dumps(line), flush=True)
                time.sleep(0.5)
        finally:
            publisher.kill()
            subscriber.kill()
            publisher.wait()
            subscriber.wait()
    print(
        json.dumps({"trials": args.trials, "never_matched": never, "zenoh": _zenoh_version()}),
        flush=True,
    )
    return 1 if never else 0


def _zenoh_version() -> str:
    from importlib.metadata import version

    return version("eclipse-zenoh")


if __name__ == "__main__":
    raise SystemExit(main())
