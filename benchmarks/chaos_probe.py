"""Stock Zenoh alone: two faults of the chaos run reproduced without any project code.

    python -m benchmarks.chaos_probe declare [--trials 16] [--wait 20]
    python -m benchmarks.chaos_probe resume [--trials 9] [--peers 5]

``declare``: is a subscriber declared while its link stalls ever matched?

Found by the chaos run (docs/benchmarks.md): a robot re-parented onto a robot whose link was
losing packets waited 67 s for its new parent's first pose, although the parent kept
publishing and every other peer heard it. This reproduces it with nothing but ``zenoh``: peer A
(network namespace A) publishes on ``probe/pose`` at 20 Hz and holds a liveliness token; peer B
(namespace B, linked to A directly) declares a subscriber on that key in the middle of a
0.7-1.0 s blackout of A's link (``NetLab.blackhole``: every packet silently dropped, shorter
than the 1 s lease), then counts what it receives in the 3 s after the blackout -- and, if
nothing, in the next ``--wait`` seconds. One JSON line per trial and a summary line; exit 1 if a
subscriber was never matched.

``resume``: do peers see a SIGSTOPped peer again after SIGCONT? ``--peers`` peers in their own
namespaces, each listing every other one's endpoint (with ``connect/retry``, as the agents do)
and holding a liveliness token; the first is stopped for 1.5, 2.2 or 3 s (past the 1 s lease),
then resumed; a trial passes when every peer sees every token again within 15 s. Exit 1 if one
did not. Found by the chaos run: a coordinator resumed after 2.2 s was never seen again by two
of its four peers (60 s), so the team followed two coordinators' graphs at once.

Both need root and iproute2.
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


RESUMABLE = (
    _SESSION
    + r"""
me = sys.argv[3]
token = session.liveliness().declare_token(f"probe/alive/{me}")
seen = set()
def on_token(sample):
    who = str(sample.key_expr).rsplit("/", 1)[-1]
    (seen.add if sample.kind == zenoh.SampleKind.PUT else seen.discard)(who)
session.liveliness().declare_subscriber("probe/alive/*", on_token, history=True)
while True:
    print(json.dumps({"t": time.time(), "sees": sorted(seen)}), flush=True)
    time.sleep(0.2)
"""
)


def resume(trials: int, peers: int) -> int:
    """The ``resume`` probe (module docstring)."""
    import signal
    import threading

    hosts = [f"p{k}" for k in range(1, peers + 1)]
    failed = 0
    with NetLab(hosts) as lab:
        endpoint = {h: f"tcp/{lab.address(h)}:7447" for h in hosts}
        procs: dict[str, subprocess.Popen[str]] = {}
        last: dict[str, dict[str, object]] = {}
        for h in hosts:
            # Every other peer's endpoint in the connect list (argv[2] is unused here).
            others = json.dumps([endpoint[o] for o in hosts if o != h])
            script = RESUMABLE.replace("json.dumps([sys.argv[2]])", repr(others))
            argv = [sys.executable, "-c", script, endpoint[h], "-", h]
            procs[h] = subprocess.Popen(lab.command(h, argv), stdout=subprocess.PIPE, text=True)

        def read(host: str) -> None:
            stream = procs[host].stdout
            assert stream is not None
            for text in stream:
                last[host] = json.loads(text)

        for h in hosts:
            threading.Thread(target=read, args=(h,), daemon=True).start()
        try:
            time.sleep(4.0)
            victim = hosts[0]
            for trial in range(trials):
                hold = (1.5, 2.2, 3.0)[trial % 3]
                procs[victim].send_signal(signal.SIGSTOP)
                time.sleep(hold)
                procs[victim].send_signal(signal.SIGCONT)
                resumed = time.time()
                ok = False
                while time.time() - resumed < 15.0:
                    views = {h: last.get(h, {}) for h in hosts}
                    if all(
                        float(v.get("t", 0.0)) > resumed + 0.5  # type: ignore[arg-type]
                        and len(v.get("sees", [])) == peers  # type: ignore[arg-type]
                        for v in views.values()
                    ):
                        ok = True
                        break
                    time.sleep(0.1)
                failed += not ok
                line = {
                    "trial": trial + 1,
                    "stopped_s": hold,
                    "all_seen_again": ok,
                    "after_s": round(time.time() - resumed, 2),
                    "views": {h: last.get(h, {}).get("sees") for h in hosts},
                }
                print(json.dumps(line), flush=True)
                time.sleep(1.0)
        finally:
            for proc in procs.values():
                proc.send_signal(signal.SIGCONT)
                proc.kill()
                proc.wait()
    print(json.dumps({"trials": trials, "not_seen_again": failed, "zenoh": _zenoh_version()}))
    return 1 if failed else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("probe", choices=("declare", "resume"))
    parser.add_argument("--trials", type=int, default=None)
    parser.add_argument("--wait", type=float, default=20.0)
    parser.add_argument("--peers", type=int, default=5)
    args = parser.parse_args(argv)
    reason = unavailable()
    if reason is not None:
        print(f"chaos_probe: {reason}", file=sys.stderr)
        return 2
    if args.probe == "resume":
        return resume(args.trials or 9, args.peers)
    args.trials = args.trials or 16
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
