"""The bounded hand-off of received samples (ctrlgraph.runtime.inbox), without Zenoh.

The inboxes are plain Python: pushed from any thread, drained by whatever ``schedule`` runs.
Most tests drive them with a fake loop (a list of scheduled drains run by hand); a few use the
real asyncio loop with pushes from foreign threads, as Zenoh does.
"""

from __future__ import annotations

import asyncio
import logging
import threading
from collections.abc import Callable
from typing import Any

import pytest

from ctrlgraph.runtime import inbox as inbox_module
from ctrlgraph.runtime.inbox import (
    DRAIN_SLICE_S,
    EDGES_PER_KEY,
    ITEM_OVERHEAD,
    TOPIC_MAX_BYTES,
    Inbox,
    InboxPolicy,
    control_policy,
    liveliness_policy,
    lossy_policy,
    topic_policy,
)
from ctrlgraph.runtime.memory import MemoryNetwork, MemoryTransport
from ctrlgraph.runtime.transport import TransportError
from ctrlgraph.runtime.zenoh_transport import (
    MAX_MESSAGE_BYTES,
    ZenohOptions,
    check_endpoint,
    zenoh_text,
)
from protocol.messages import MAX_PAYLOAD_BYTES


class FakeLoop:
    """Collects scheduled drains; :meth:`run` runs them (and whatever they schedule)."""

    def __init__(self) -> None:
        self.ready: list[Callable[[], None]] = []
        self.scheduled = 0

    def call_soon(self, callback: Callable[[], None]) -> None:
        self.scheduled += 1
        self.ready.append(callback)

    def run(self, max_rounds: int = 10_000) -> int:
        rounds = 0
        while self.ready and rounds < max_rounds:
            callback = self.ready.pop(0)
            callback()
            rounds += 1
        return rounds


def make(policy: InboxPolicy, **kwargs: Any) -> tuple[Inbox, list[tuple[str, Any]], FakeLoop]:
    got: list[tuple[str, Any]] = []
    loop = FakeLoop()
    inbox = Inbox(policy, lambda k, v: got.append((k, v)), loop.call_soon, **kwargs)
    return inbox, got, loop


def edges_key(robot: str) -> str:
    return f"ctrlgraph/t/robot/{robot}/edges"


# -- size first -----------------------------------------------------------------------------


def test_an_oversized_payload_is_refused_before_it_is_copied_and_counted() -> None:
    drops: list[tuple[str, str]] = []
    inbox, got, loop = make(topic_policy("pose"), on_drop=lambda n, r: drops.append((n, r)))
    limit = TOPIC_MAX_BYTES["pose"]
    assert inbox.admits(limit)
    assert not inbox.admits(limit + 1)
    inbox.push("ctrlgraph/t/robot/1/pose", b"x" * (limit + 1), limit + 1)
    assert inbox.pending == 0 and loop.ready == []
    assert inbox.dropped["oversized"] == 2 and drops == [("pose", "oversized")] * 2
    inbox.push("ctrlgraph/t/robot/1/pose", b"ok", 2)
    loop.run()
    assert got == [("ctrlgraph/t/robot/1/pose", b"ok")]


def test_topic_limits_are_the_documented_ones() -> None:
    assert TOPIC_MAX_BYTES == {
        "pose": 4 * 1024,
        "detections": 512 * 1024,
        "edges": 512 * 1024,
        "control_graph": MAX_PAYLOAD_BYTES,
        "measurements": 512 * 1024,
    }
    for topic, limit in TOPIC_MAX_BYTES.items():
        assert topic_policy(topic).max_payload_bytes == limit
    # Zenoh reassembles nothing much larger than the largest payload we accept.
    assert MAX_PAYLOAD_BYTES < MAX_MESSAGE_BYTES <= 8 * 1024 * 1024


def test_a_policy_must_hold_its_largest_sample() -> None:
    with pytest.raises(ValueError, match="max_bytes"):
        InboxPolicy(max_payload_bytes=1024, max_bytes=1024)
    with pytest.raises(ValueError, match="per_key"):
        InboxPolicy(per_key=0)
    with pytest.raises(ValueError, match="max_large_bytes"):
        InboxPolicy(large_bytes=10, max_payload_bytes=1000, max_large_bytes=999, max_bytes=10**6)


# -- FIFOs: drop the oldest ------------------------------------------------------------------


def test_a_fifo_keeps_the_newest_and_counts_what_it_drops() -> None:
    inbox, got, loop = make(lossy_policy("detections"))
    limit = lossy_policy().max_items
    for n in range(limit + 10):
        inbox.push("k", n, 1)
    assert inbox.pending == limit
    assert inbox.dropped["overflow"] == 10
    assert len(loop.ready) == 1  # one drain scheduled for the whole burst
    loop.run()
    assert [v for _, v in got] == list(range(10, limit + 10))


def test_a_fifo_is_bounded_in_bytes_too() -> None:
    policy = InboxPolicy(max_payload_bytes=1000, max_items=10**6, max_bytes=10 * (1000 + 200))
    inbox, _, _ = make(policy)
    for n in range(100):
        inbox.push("key", n, 1000)
    assert inbox.pending_bytes <= policy.max_bytes
    assert inbox.pending == 10 and inbox.dropped["overflow"] == 90


def test_large_payloads_wait_in_their_own_lane_and_cannot_push_out_a_small_graph() -> None:
    policy = topic_policy("control_graph")
    assert policy.large_bytes is not None
    inbox, got, loop = make(policy)
    big = policy.large_bytes + 1
    inbox.push("g", "legit", 500)
    for n in range(200):  # 200 junk payloads of ~1-2 MiB each: far more than the lane holds
        inbox.push("g", f"junk{n}", big + n * 8000)
    assert inbox.pending_bytes <= policy.max_bytes + policy.max_large_bytes
    assert inbox.dropped["overflow"] > 150
    loop.run(max_rounds=1)  # one drain: every small sample, then at most one large one
    assert got[0] == ("g", "legit")
    assert len(got) == 2 and got[1][1].startswith("junk")
    loop.run()
    assert inbox.pending == 0


def test_a_flood_of_small_junk_still_lets_large_samples_through_one_per_drain() -> None:
    policy = control_policy("g")
    inbox, got, loop = make(policy)
    assert policy.large_bytes is not None
    inbox.push("g", "big", policy.large_bytes + 1)
    for n in range(50):
        inbox.push("g", n, 10)
    loop.run(max_rounds=1)
    assert [v for _, v in got] == [*range(50), "big"]


# -- conflation per key, bounded keys, live robots first --------------------------------------


def test_state_streams_keep_only_the_newest_samples_of_each_key() -> None:
    inbox, got, loop = make(topic_policy("edges"))
    for n in range(100):
        inbox.push(edges_key("1"), ("1", n), 100)
        inbox.push(edges_key("2"), ("2", n), 100)
    assert inbox.pending == 2 * EDGES_PER_KEY
    assert inbox.dropped["superseded"] == 2 * (100 - EDGES_PER_KEY)
    loop.run()
    newest = list(range(100 - EDGES_PER_KEY, 100))
    assert [v for _, v in got] == [("1", n) for n in newest] + [("2", n) for n in newest]


def test_liveliness_keeps_the_latest_state_of_each_token() -> None:
    inbox, got, loop = make(liveliness_policy())
    for _ in range(3):
        inbox.push("alive/a", True)
        inbox.push("alive/a", False)
    inbox.push("alive/b", True)
    loop.run()
    assert got == [("alive/a", False), ("alive/b", True)]


def test_100k_distinct_fake_keys_keep_the_live_robots_sample_and_stay_bounded() -> None:
    live = {"1", "2"}
    policy = topic_policy("edges", prefer=lambda key: key.split("/")[3] in live)
    inbox, got, loop = make(policy)
    inbox.push(edges_key("1"), "legit 1", 300)
    for n in range(100_000):
        inbox.push(edges_key(f"fake{n}"), "junk", 300)
        if n == 50_000:
            inbox.push(edges_key("2"), "legit 2", 300)
    assert inbox.pending <= policy.max_keys
    assert inbox.pending_bytes <= policy.max_bytes
    assert inbox.dropped["overflow"] >= 100_000 - policy.max_keys
    loop.run()
    assert got[:2] == [(edges_key("1"), "legit 1"), (edges_key("2"), "legit 2")]
    # Among the strangers, the newest are kept.
    assert got[-1] == (edges_key("fake99999"), "junk")


def test_a_stranger_never_pushes_out_a_live_robot() -> None:
    policy = InboxPolicy(
        max_payload_bytes=100, per_key=1, max_keys=8, max_bytes=10**6, prefer=lambda k: True
    )
    inbox, got, loop = make(policy)
    for n in range(8):
        inbox.push(f"live{n}", n, 10)
    strangers = InboxPolicy(**{**policy.__dict__, "prefer": lambda k: k.startswith("live")})
    inbox.policy = strangers
    for n in range(100):
        inbox.push(f"stranger{n}", n, 10)
    assert inbox.dropped["overflow"] == 100
    loop.run()
    assert [k for k, _ in got] == [f"live{n}" for n in range(8)]


def test_a_keyed_inbox_is_bounded_in_bytes_and_evicts_strangers_first() -> None:
    size = 400 * 1024
    policy = topic_policy("edges", prefer=lambda key: "live" in key)
    inbox, got, loop = make(policy)
    inbox.push(edges_key("live"), "legit", size)
    for n in range(200):  # 80 MB of junk at 400 KiB each, on fresh keys
        inbox.push(edges_key(f"junk{n}"), n, size)
    assert inbox.pending_bytes <= policy.max_bytes
    assert inbox.pending_bytes > policy.max_bytes - 2 * (size + ITEM_OVERHEAD + 64)
    loop.run()
    assert got[0] == (edges_key("live"), "legit")


# -- drains: fair, contained ------------------------------------------------------------------


def test_a_drain_yields_to_the_loop_after_its_slice() -> None:
    now = [0.0]
    inbox, got, loop = make(lossy_policy(), clock=lambda: now[0])

    def slow(key: str, value: Any) -> None:
        got.append((key, value))
        now[0] += DRAIN_SLICE_S / 4

    inbox.deliver = slow
    for n in range(20):
        inbox.push("k", n, 1)
    loop.run(max_rounds=1)
    assert 3 <= len(got) <= 6  # about one slice's worth
    assert len(loop.ready) == 1  # and it rescheduled itself behind everything else
    loop.run()
    assert [v for _, v in got] == list(range(20))


def test_handler_exceptions_are_counted_logged_once_per_type_and_delivery_goes_on(
    caplog: pytest.LogCaptureFixture,
) -> None:
    seen: list[int] = []

    def handler(key: str, value: int) -> None:
        seen.append(value)
        if value % 2:
            raise KeyError(value)
        if value % 3 == 0:
            raise ValueError(value)

    loop = FakeLoop()
    inbox = Inbox(control_policy("c"), handler, loop.call_soon)
    with caplog.at_level(logging.ERROR, logger="ctrlgraph.transport"):
        for n in range(1000):
            inbox.push("k", n, 1)
        loop.run()
    assert seen == list(range(1000))
    assert inbox.faults["KeyError"] == 500 and inbox.faults["ValueError"] == 167
    lines = [r for r in caplog.records if "handler for c failed" in r.getMessage()]
    assert len(lines) == 2 and all(r.exc_info for r in lines)


def test_a_closed_inbox_delivers_nothing() -> None:
    inbox, got, loop = make(lossy_policy())
    inbox.push("k", 1, 1)
    inbox.close()
    inbox.push("k", 2, 1)
    loop.run()
    assert got == [] and inbox.pending == 0


def test_a_closed_loop_does_not_break_a_push() -> None:
    def closed(callback: Callable[[], None]) -> None:
        raise RuntimeError("Event loop is closed")

    inbox = Inbox(lossy_policy(), lambda k, v: None, closed)
    inbox.push("k", 1, 1)
    inbox.push("k", 2, 1)  # tries to schedule again, quietly
    assert inbox.pending == 2


# -- the real loop, pushes from foreign threads -----------------------------------------------


@pytest.mark.asyncio
async def test_pushes_from_threads_are_delivered_on_the_loop_and_every_one_is_accounted() -> None:
    loop = asyncio.get_running_loop()
    loop_thread = threading.get_ident()
    threads_seen: set[int] = set()
    got: list[tuple[str, Any]] = []

    def deliver(key: str, value: Any) -> None:
        threads_seen.add(threading.get_ident())
        got.append((key, value))

    policy = topic_policy("edges")
    inbox = Inbox(policy, deliver, loop.call_soon_threadsafe)
    per_thread = 5000

    def flood(name: str) -> None:
        for n in range(per_thread):
            inbox.push(edges_key(f"{name}{n % 300}"), n, 50)

    workers = [threading.Thread(target=flood, args=(f"t{i}x",)) for i in range(4)]
    for worker in workers:
        worker.start()
    while any(w.is_alive() for w in workers) or inbox.pending:
        await asyncio.sleep(0.001)
    for worker in workers:
        worker.join()
    await asyncio.sleep(0)
    assert threads_seen == {loop_thread}
    accounted = len(got) + sum(inbox.dropped.values())
    assert accounted == 4 * per_thread


@pytest.mark.asyncio
async def test_a_control_graph_after_a_junk_flood_from_a_thread_gets_through() -> None:
    loop = asyncio.get_running_loop()
    got: list[Any] = []
    inbox = Inbox(
        topic_policy("control_graph"), lambda k, v: got.append(v), loop.call_soon_threadsafe
    )
    done = threading.Event()

    def flood() -> None:
        for n in range(20_000):
            inbox.push("ctrlgraph/t/control_graph", f"junk{n}", 100 if n % 10 else 300_000)
        inbox.push("ctrlgraph/t/control_graph", "legit", 800)
        done.set()

    threading.Thread(target=flood).start()
    deadline = loop.time() + 30
    while not (done.is_set() and "legit" in got) and loop.time() < deadline:
        await asyncio.sleep(0.001)
    assert "legit" in got


# -- the memory transport can use the same inboxes --------------------------------------------


@pytest.mark.asyncio
async def test_a_buffered_memory_network_applies_the_policies() -> None:
    network = MemoryNetwork(buffered=True)
    receiver, sender = MemoryTransport(network), MemoryTransport(network)
    got: list[tuple[str, bytes]] = []
    receiver.subscribe(
        "ctrlgraph/t/robot/*/pose",
        lambda k, p: got.append((k, p)),
        lossy=True,
        inbox=topic_policy("pose"),
    )
    for n in range(10):
        sender.publish("ctrlgraph/t/robot/1/pose", bytes([n]))
    sender.publish("ctrlgraph/t/robot/2/pose", b"x" * 5000)
    for _ in range(5):
        await asyncio.sleep(0)
    assert got == [("ctrlgraph/t/robot/1/pose", bytes([8])), ("ctrlgraph/t/robot/1/pose", b"\t")]
    assert receiver.dropped == {"pose: superseded": 8, "pose: oversized": 1}
    await receiver.close()


# -- endpoints and configs: one clear line, no session needed ---------------------------------


@pytest.mark.parametrize(
    ("endpoint", "flag", "text"),
    [
        ("garbage", "--connect", "not an endpoint"),
        ("tcp/999.1.1.1:99999", "--connect", "port 99999 is not in 0-65535"),
        ("tcp/127.0.0.1:99999", "--listen", "port 99999 is not in 0-65535"),
        ("tcp/127.0.0.1", "--listen", "expected tcp/<host>:<port>"),
        ("tcp/127.0.0.1:0", "--connect", "cannot connect to port 0"),
        ("", "--connect", "not an endpoint"),
    ],
)
def test_malformed_endpoints_are_one_clear_error(endpoint: str, flag: str, text: str) -> None:
    with pytest.raises(TransportError, match=text) as raised:
        check_endpoint(endpoint, flag)
    assert raised.value.status == 2 and "\n" not in str(raised.value)


@pytest.mark.parametrize(
    "endpoint",
    ["tcp/127.0.0.1:7447", "tcp/[::1]:0", "udp/0.0.0.0:7447", "tcp/robot-3.local:7447"],
)
def test_well_formed_endpoints_pass(endpoint: str) -> None:
    assert check_endpoint(endpoint, "--listen") == endpoint


def test_zenoh_errors_lose_their_rust_source_locations() -> None:
    error = RuntimeError(
        "Can not create a new TCP listener bound to tcp/127.0.0.1:7447: [127.0.0.1:7447: "
        "Address already in use (os error 98) at /root/.cargo/git/x/io/tcp.rs:61.] at "
        "/root/.cargo/git/x/zenoh/src/lib.rs:62."
    )
    text = zenoh_text(error)
    assert ".rs" not in text and "Address already in use" in text
    parse = RuntimeError(
        " --> 1:9\n  |\n1 | { mode: \n  |         ^---\n  |\n  = expected value at /a/b.rs:1."
    )
    assert zenoh_text(parse) == "line 1, column 9: expected value"


def test_config_files_are_checked_and_their_connect_settings_respected(tmp_path: Any) -> None:
    with pytest.raises(TransportError, match="no such file") as raised:
        ZenohOptions(config_file=str(tmp_path / "missing.json5")).to_config()
    assert raised.value.status == 2
    broken = tmp_path / "broken.json5"
    broken.write_text("{ mode: ")
    with pytest.raises(TransportError, match=r"broken.json5: not a valid zenoh config \(line 1"):
        ZenohOptions(config_file=str(broken)).to_config()
    options = ZenohOptions(connect=("tcp/127.0.0.1:7447",))
    config = options.to_config()
    assert options.connect_wait_s(config) == options.connect_timeout_s
    assert config.get_json("transport/link/rx/max_message_size") == str(MAX_MESSAGE_BYTES)
    assert ZenohOptions().connect_wait_s(ZenohOptions().to_config()) is None  # nothing to reach
    patient = tmp_path / "patient.json5"
    patient.write_text("{ connect: { exit_on_failure: false } }")
    options = ZenohOptions(connect=("tcp/127.0.0.1:7447",), config_file=str(patient))
    assert options.connect_wait_s(options.to_config()) is None
    timed = tmp_path / "timed.json5"
    timed.write_text("{ connect: { timeout_ms: 1500 } }")
    options = ZenohOptions(connect=("tcp/127.0.0.1:7447",), config_file=str(timed))
    assert options.connect_wait_s(options.to_config()) == 1.5


def test_module_docstring_states_the_overflow_policy() -> None:
    doc = inbox_module.__doc__ or ""
    for rule in (
        "One inbox per subscription",
        "Size first",
        "conflated per key",
        "drops the oldest",
    ):
        assert rule in doc
