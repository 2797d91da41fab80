"""The Zenoh implementation of :class:`ctrlgraph.runtime.transport.Transport`.

Zenoh callbacks run on Zenoh's own threads and must not block or call Zenoh (zenoh-python
docs). So every callback here only checks the sample's size and pushes ``(key, bytes)`` into
the subscription's :class:`~ctrlgraph.runtime.inbox.Inbox`, which schedules a drain on the event
loop with ``loop.call_soon_threadsafe``; the loop then delivers. Callbacks are declared with
``indirect=False`` so that no Python thread is started per declaration (zenoh-python starts one
thread per callback otherwise, measured with Zenoh 1.10).

Overflow policy: :mod:`ctrlgraph.runtime.inbox` -- one bounded inbox per subscription, sizes
checked per topic before a payload is even copied, state-like streams (edges, poses,
liveliness) conflated per key with live robots' keys kept first, drop-oldest FIFOs for the
rest, fair drains. Every drop is counted in :attr:`ZenohTransport.dropped` and the first of each
kind per subscription is logged. Zenoh itself reassembles no message larger than
:data:`MAX_MESSAGE_BYTES` (``transport/link/rx/max_message_size``; zenoh's default is 1 GiB).

Opening (:func:`open_transport`) fails with a :class:`~ctrlgraph.runtime.transport.TransportError`
of one clear line for a malformed endpoint or ``--config`` file, a listen endpoint that cannot
be bound, or ``--connect`` endpoints none of which is reachable within
:data:`CONNECT_TIMEOUT_S` (zenoh's peers would otherwise run alone, retrying forever). A config
file that sets ``connect/exit_on_failure: false`` keeps zenoh's retry-forever behaviour (robots
that boot in any order); one that sets ``connect/timeout_ms`` sets the wait.

A ``--config`` file is loaded first and the flags are inserted into it. It never turns
multicast scouting on by itself: without ``--multicast-scouting``, the file's own
``scouting/multicast/enabled`` decides if it sets one, else scouting is off whenever endpoints
are given (flags or the file) and zenoh's default otherwise -- as without a file. Relative
``transport/link/tls`` paths are resolved against the file's directory (zenoh would use the
working directory), and a file that allows only ``tls`` (or ``quic``) links but lists no listen
endpoint listens on ``tls/[::]:0`` instead of zenoh's default ``tcp/[::]:0``, which it would
refuse.

:meth:`ZenohTransport.reopen` closes the session and opens a fresh one with the same options,
making every declaration again (subscriptions keep their inboxes, tokens and queryables their
keys): the cure for a session whose routing state went inconsistent after link stalls (Zenoh
1.10 at times never reports a peer's re-declared token, or never routes a peer's samples to a
subscription again), which only a new session -- a new Zenoh id -- makes every peer redo.

A queryable's handler is called on a Zenoh thread; it must only read a snapshot (the coordinator
keeps the encoded current graph in an attribute and returns it).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import logging
import os
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ctrlgraph.runtime.inbox import (
    CONTROL_BUFFER,
    LOSSY_BUFFER,
    Inbox,
    InboxPolicy,
    control_policy,
    liveliness_policy,
    lossy_policy,
)
from ctrlgraph.runtime.transport import (
    Closeable,
    LivelinessCallback,
    QueryHandler,
    SampleCallback,
    TransportError,
)
from protocol.messages import MAX_PAYLOAD_BYTES

__all__ = [
    "CONNECT_TIMEOUT_S",
    "CONTROL_BUFFER",
    "DEFAULT_LEASE_MS",
    "LOSSY_BUFFER",
    "MAX_MESSAGE_BYTES",
    "TransportError",
    "ZenohOptions",
    "ZenohTransport",
    "check_endpoint",
    "open_transport",
]

log = logging.getLogger("ctrlgraph.transport")

DEFAULT_LEASE_MS = 1000
CONNECT_TIMEOUT_S = 5.0
MAX_MESSAGE_BYTES = 2 * MAX_PAYLOAD_BYTES
_ZENOH_DEFAULT_MAX_MESSAGE = 1073741824
_PORTED = ("tcp", "udp", "tls", "quic", "ws")
_ENDPOINT = re.compile(r"^(?P<proto>[A-Za-z0-9_-]+)/(?P<address>[^?#]+)(?:\?[^#]*)?(?:#.*)?$")
_RUST_LOCATION = re.compile(r"\s*\bat\s+/\S+?\.rs:\d+\.?")


def check_endpoint(endpoint: str, flag: str) -> str:
    """``endpoint`` if it is a well-formed zenoh endpoint, else a :class:`TransportError`."""
    shown = endpoint[:120]
    match = _ENDPOINT.match(endpoint)
    if match is None:
        raise TransportError(
            f"{flag} {shown!r}: not an endpoint (expected <protocol>/<address>, "
            "e.g. tcp/192.0.2.10:7447)",
            status=2,
        )
    proto, address = match["proto"], match["address"]
    if proto in _PORTED:
        host, colon, port = address.rpartition(":")
        if not colon or not host or not port.isdigit():
            raise TransportError(
                f"{flag} {shown}: expected {proto}/<host>:<port>, e.g. {proto}/127.0.0.1:7447",
                status=2,
            )
        if not 0 <= int(port) <= 65535:
            raise TransportError(f"{flag} {shown}: port {port} is not in 0-65535", status=2)
        if flag == "--connect" and int(port) == 0:
            raise TransportError(f"{flag} {shown}: cannot connect to port 0", status=2)
    return endpoint


def zenoh_text(error: BaseException) -> str:
    """One line of a zenoh error's text, without the Rust source locations."""
    text = _RUST_LOCATION.sub("", str(error))
    parse = re.search(r"-->\s*(\d+):(\d+).*?=\s*([^\n]+)", text, re.DOTALL)
    serde = re.search(r'msg: "(.*?)", location: Some\(Location \{ line: (\d+), column: (\d+)', text)
    if parse is not None:
        text = f"line {parse[1]}, column {parse[2]}: {parse[3]}"
    elif serde is not None:
        text = f"line {serde[2]}, column {serde[3]}: {serde[1]}"
    text = " ".join(text.split()).strip(" .")
    return text[:300]


def _json(config: Any, key: str) -> Any:
    try:
        return json.loads(config.get_json(key))
    except Exception:
        return None


@dataclass(frozen=True)
class ZenohOptions:
    """Session options, named after zenoh's own example flags.

    ``lease_ms`` is the lease *this* process announces: how long a peer waits before declaring
    it dead when it hangs without closing its sockets. Short by default for local teams; raise it
    (2000-5000 ms) on lossy Wi-Fi so that a few lost keep-alives do not look like a crash.
    ``connect_timeout_s``: how long :func:`open_transport` waits for a ``connect`` endpoint.
    """

    mode: str = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: str | None = None
    lease_ms: int = DEFAULT_LEASE_MS
    multicast_scouting: bool | None = None  # None: zenoh's default (on) unless endpoints given
    connect_timeout_s: float = CONNECT_TIMEOUT_S

    def to_config(self) -> Any:
        """A ``zenoh.Config`` with these options applied over the file or zenoh's defaults.

        Raises :class:`TransportError` for a malformed endpoint or config file.
        """
        import zenoh

        for endpoint in self.connect:
            check_endpoint(endpoint, "--connect")
        for endpoint in self.listen:
            check_endpoint(endpoint, "--listen")
        config = zenoh.Config()
        if self.config_file:
            path = self.config_file
            if not os.path.isfile(path):
                raise TransportError(f"--config {path}: no such file", status=2)
            try:
                config = zenoh.Config.from_file(path)
            except Exception as err:
                raise TransportError(
                    f"--config {path}: not a valid zenoh config ({zenoh_text(err)})", status=2
                ) from None
        try:
            if self.config_file:
                _resolve_tls_paths(config, os.path.dirname(os.path.abspath(self.config_file)))
            self._apply(config)
        except TransportError:
            raise
        except Exception as err:
            raise TransportError(f"invalid zenoh options: {zenoh_text(err)}", status=2) from None
        return config

    def _apply(self, config: Any) -> None:
        # What the file itself says, before our flags are inserted.
        file_multicast = _json(config, "scouting/multicast/enabled") if self.config_file else None
        file_endpoints = False
        if self.config_file:
            import zenoh

            default_listen = _json(zenoh.Config(), "listen/endpoints")
            file_endpoints = bool(_mode_value(_json(config, "connect/endpoints"), self.mode)) or (
                _json(config, "listen/endpoints") != default_listen
            )
        config.insert_json5("mode", json.dumps(self.mode))
        if self.connect:
            config.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
            config.insert_json5(
                "connect/retry",
                json.dumps(
                    {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}
                ),
            )
        if _json(config, "connect/timeout_ms") is None:
            # Clients wait this long for a router (zenoh's default: not at all); peers return
            # at once and retry in the background, and open_transport waits for a link.
            config.insert_json5("connect/timeout_ms", str(int(self.connect_timeout_s * 1000)))
        if self.listen:
            config.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        else:
            _default_listener(config, self.mode)
        multicast = self.multicast_scouting
        if multicast is None and isinstance(file_multicast, bool):
            multicast = file_multicast  # the file says so explicitly
        if multicast is None and (self.connect or self.listen or file_endpoints):
            multicast = False  # explicit endpoints: do not also join strangers on the LAN
        if multicast is not None:
            config.insert_json5("scouting/multicast/enabled", json.dumps(multicast))
        config.insert_json5("transport/link/tx/lease", str(int(self.lease_ms)))
        config.insert_json5("transport/link/tx/keep_alive", "4")
        max_message = _json(config, "transport/link/rx/max_message_size")
        if max_message in (None, _ZENOH_DEFAULT_MAX_MESSAGE):
            config.insert_json5("transport/link/rx/max_message_size", str(MAX_MESSAGE_BYTES))

    def connect_wait_s(self, config: Any) -> float | None:
        """How long to wait for a link to a ``connect`` endpoint (``None``: do not wait)."""
        endpoints = _json(config, "connect/endpoints")
        if isinstance(endpoints, dict):  # mode-dependent
            endpoints = endpoints.get(self.mode)
        if not endpoints:
            return None
        exit_on_failure = _json(config, "connect/exit_on_failure")
        if isinstance(exit_on_failure, dict):
            exit_on_failure = exit_on_failure.get(self.mode)
        if exit_on_failure is False:
            return None  # the file asks for zenoh's retry-forever behaviour
        timeout_ms = _json(config, "connect/timeout_ms")
        if isinstance(timeout_ms, dict):
            timeout_ms = timeout_ms.get(self.mode)
        if isinstance(timeout_ms, int | float) and not isinstance(timeout_ms, bool):
            if timeout_ms < 0:
                return None
            return max(float(timeout_ms) / 1000.0, 0.5)
        return self.connect_timeout_s


_TLS_PATHS = (
    "root_ca_certificate",
    "listen_certificate",
    "listen_private_key",
    "connect_certificate",
    "connect_private_key",
)


def _mode_value(value: Any, mode: str) -> Any:
    """A config value that may be given per mode (``{peer: ..., router: ...}``)."""
    return value.get(mode) if isinstance(value, dict) else value


def _resolve_tls_paths(config: Any, directory: str) -> None:
    """Make relative ``transport/link/tls`` paths relative to the config file's directory.

    Zenoh resolves them against the working directory; a path that exists only there is kept.
    """
    for name in _TLS_PATHS:
        path = _json(config, f"transport/link/tls/{name}")
        if not isinstance(path, str) or not path or os.path.isabs(path):
            continue
        beside = os.path.join(directory, path)
        if os.path.exists(beside) or not os.path.exists(path):
            config.insert_json5(f"transport/link/tls/{name}", json.dumps(beside))


def _default_listener(config: Any, mode: str) -> None:
    """Listen on an ephemeral port of an allowed protocol when the config restricts them.

    Zenoh's default listener is ``tcp/[::]:0``; a config that allows only, say, ``tls`` links
    would otherwise fail to open with "Unsupported protocol: tcp".
    """
    protocols = _json(config, "transport/link/protocols")
    if not isinstance(protocols, list) or not protocols or "tcp" in protocols:
        return
    listen = _mode_value(_json(config, "listen/endpoints"), mode)
    if not isinstance(listen, list) or not listen:
        return  # nothing to listen on (a client), or the file lists none
    if all(str(e).split("/", 1)[0] in protocols for e in listen):
        return  # the file's own endpoints
    for proto in ("tls", "quic"):
        if proto in protocols:
            config.insert_json5("listen/endpoints", json.dumps([f"{proto}/[::]:0"]))
            return
    raise TransportError(
        f"the config allows only {', '.join(map(str, protocols))} links: give a listen "
        "endpoint of one of them (--listen)",
        status=2,
    )


class _Declared:
    """One declaration; ``declare(session)`` makes it on a session and returns its undeclare.

    Kept so that :meth:`ZenohTransport.reopen` can make it again on a fresh session.
    """

    def __init__(
        self,
        declare: Callable[[Any], Callable[[], object]],
        session: Any,
        inbox: Inbox | None = None,
    ) -> None:
        self._declare = declare
        # ``session`` is None while :meth:`ZenohTransport.reopen` has none open: declared when
        # the fresh one is.
        self._undeclare: Callable[[], object] | None = None if session is None else declare(session)
        self._inbox = inbox
        self.closed = False

    def detach(self) -> None:
        """Undeclare it from the current session (which is about to close)."""
        undeclare, self._undeclare = self._undeclare, None
        if undeclare is not None:
            try:
                undeclare()
            except Exception as err:  # the session may already be closed
                log.debug("undeclare failed: %s", err)

    def redeclare(self, session: Any) -> None:
        if not self.closed and self._undeclare is None:
            self._undeclare = self._declare(session)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        if self._inbox is not None:
            self._inbox.close()
        self.detach()


MAX_LIVE_REPLIES = 2 * 4096
"""Most tokens a liveliness query keeps (twice the largest team: robots and candidates)."""


class ZenohTransport:
    """A :class:`~ctrlgraph.runtime.transport.Transport` over one Zenoh session."""

    def __init__(
        self, session: Any, loop: asyncio.AbstractEventLoop, options: ZenohOptions | None = None
    ) -> None:
        self.session = session
        self.loop = loop
        self.options = options
        self.dropped: collections.Counter[str] = collections.Counter()
        self.reopened = 0
        self._declared: list[_Declared] = []
        self._closed = False
        self._reopening = False
        self._reopened = asyncio.Event()  # set whenever a session is open (not reopening)
        self._reopened.set()
        self._drop_logged: set[str] = set()
        self._drop_lock = threading.Lock()

    def _count_drop(self, name: str, reason: str) -> None:  # on any thread
        label = f"{name}: {reason}"
        with self._drop_lock:
            self.dropped[label] += 1
            first = label not in self._drop_logged and reason != "superseded"
            if first:
                self._drop_logged.add(label)
        if first:
            what = {
                "oversized": "a payload larger than this topic allows",
                "overflow": "receive buffer full",
            }.get(reason, reason)
            log.warning("dropped on %s: %s; counting further drops", name, what)

    def _inbox(self, policy: InboxPolicy, deliver: Any) -> Inbox:
        return Inbox(policy, deliver, self.loop.call_soon_threadsafe, on_drop=self._count_drop)

    def publish(self, key: str, payload: bytes) -> None:  # noqa: D102
        if self._closed or self._reopening:
            return  # (while reopening: lost, as on a stalled link; everything we put repeats)
        # Plain puts, not declared publishers: with Zenoh 1.10 a declared publisher's key mapping
        # towards a peer can go wrong after lossy links re-establish (samples then arrive on
        # another key, and keep doing so), while a plain put names its key every time
        # (docs/operations.md, "Lossy links"; tests/system/test_lossy_links.py).
        self.session.put(key, payload)

    def subscribe(  # noqa: D102
        self,
        key_expr: str,
        on_sample: SampleCallback,
        *,
        lossy: bool,
        inbox: InboxPolicy | None = None,
    ) -> Closeable:
        import zenoh

        if inbox is None:
            inbox = lossy_policy(key_expr) if lossy else control_policy(key_expr)
        buffer = self._inbox(inbox, on_sample)

        def callback(sample: Any) -> None:  # on a Zenoh thread: size first, then copy
            try:
                payload = sample.payload
                size = len(payload)
                if buffer.admits(size):
                    buffer.push(str(sample.key_expr), payload.to_bytes(), size)
            except Exception:  # never let a sample raise on Zenoh's thread
                self._count_drop(inbox.name, "unreadable")

        def declare(session: Any) -> Callable[[], object]:
            handler = zenoh.handlers.Callback(callback, indirect=False)
            return session.declare_subscriber(key_expr, handler).undeclare  # type: ignore[no-any-return]

        return self._keep(_Declared(declare, self._open_session(), buffer))

    def declare_token(self, key: str) -> Closeable:  # noqa: D102
        def declare(session: Any) -> Callable[[], object]:
            return session.liveliness().declare_token(key).undeclare  # type: ignore[no-any-return]

        return self._keep(_Declared(declare, self._open_session()))

    def watch_liveliness(  # noqa: D102
        self,
        key_expr: str,
        on_change: LivelinessCallback,
        *,
        inbox: InboxPolicy | None = None,
    ) -> Closeable:
        import zenoh

        policy = inbox or liveliness_policy(f"liveliness {key_expr}")
        buffer = self._inbox(policy, on_change)
        put = zenoh.SampleKind.PUT

        def callback(sample: Any) -> None:
            try:
                buffer.push(str(sample.key_expr), sample.kind == put)
            except Exception:  # never let a sample raise on Zenoh's thread
                self._count_drop(policy.name, "unreadable")

        def declare(session: Any) -> Callable[[], object]:
            handler = zenoh.handlers.Callback(callback, indirect=False)
            subscriber = session.liveliness().declare_subscriber(key_expr, handler, history=True)
            return subscriber.undeclare  # type: ignore[no-any-return]

        return self._keep(_Declared(declare, self._open_session(), buffer))

    def declare_queryable(self, key: str, handler: QueryHandler) -> Closeable:  # noqa: D102
        import zenoh

        failures: collections.Counter[str] = collections.Counter()

        def callback(query: Any) -> None:  # on a Zenoh thread: read a snapshot, reply
            try:
                payload = handler()
                if payload is not None:
                    query.reply(key, payload)
            except Exception as err:
                if self._closed:
                    return  # a query that raced our own close (zenoh: "session closed")
                kind = type(err).__name__
                failures[kind] += 1
                if failures[kind] == 1:  # once per kind, not per query
                    log.exception("queryable %s failed (further failures are counted)", key)

        def declare(session: Any) -> Callable[[], object]:
            handler = zenoh.handlers.Callback(callback, indirect=False)
            return session.declare_queryable(key, handler).undeclare  # type: ignore[no-any-return]

        return self._keep(_Declared(declare, self._open_session()))

    async def get(self, selector: str, *, timeout_s: float) -> list[tuple[str, bytes]]:  # noqa: D102
        import zenoh

        future: asyncio.Future[list[tuple[str, bytes]]] = self.loop.create_future()
        replies: list[tuple[str, bytes]] = []
        lock = threading.Lock()

        def on_reply(reply: Any) -> None:
            if reply.ok is not None:
                with lock:
                    replies.append((str(reply.ok.key_expr), reply.ok.payload.to_bytes()))

        def finish() -> None:
            if not future.done():
                with lock:
                    future.set_result(list(replies))

        def on_done() -> None:
            with contextlib.suppress(RuntimeError):
                self.loop.call_soon_threadsafe(finish)

        session = await self._session_for_query(timeout_s)
        session.get(
            selector,
            zenoh.handlers.Callback(on_reply, drop=on_done, indirect=False),
            timeout=timeout_s,
        )
        return await asyncio.wait_for(future, timeout_s + 1.0)

    async def live_tokens(self, key_expr: str, *, timeout_s: float) -> list[str]:  # noqa: D102
        import zenoh

        future: asyncio.Future[list[str]] = self.loop.create_future()
        found: list[str] = []
        lock = threading.Lock()

        def on_reply(reply: Any) -> None:
            if reply.ok is not None:
                with lock:
                    if len(found) < MAX_LIVE_REPLIES:
                        found.append(str(reply.ok.key_expr))

        def finish() -> None:
            if not future.done():
                with lock:
                    future.set_result(list(found))

        def on_done() -> None:
            with contextlib.suppress(RuntimeError):
                self.loop.call_soon_threadsafe(finish)

        session = await self._session_for_query(timeout_s)
        session.liveliness().get(
            key_expr,
            zenoh.handlers.Callback(on_reply, drop=on_done, indirect=False),
            timeout=timeout_s,
        )
        return await asyncio.wait_for(future, timeout_s + 1.0)

    def _open_session(self) -> Any:
        """The session to declare on now; None while :meth:`reopen` has none open."""
        return None if self._reopening else self.session

    async def _session_for_query(self, timeout_s: float) -> Any:
        """The session to query, waiting (up to ``timeout_s``) while :meth:`reopen` has none.

        Raises :class:`TimeoutError` as an unanswered query does.
        """
        if self._reopening:
            await asyncio.wait_for(self._reopened.wait(), timeout_s)
        return self.session

    def _keep(self, declared: _Declared) -> _Declared:
        if len(self._declared) >= 64:  # e.g. an agent re-subscribing to its local anchor
            self._declared = [d for d in self._declared if not d.closed]
        self._declared.append(declared)
        return declared

    def is_closed(self) -> bool:
        """Whether :meth:`close` was called (it may be, while :meth:`reopen` awaits)."""
        return self._closed

    async def reopen(self) -> None:  # noqa: D102
        if self._closed or self._reopening or self.options is None:
            return
        import zenoh

        self._reopening = True
        self._reopened.clear()
        try:
            for declared in self._declared:
                declared.detach()
            await asyncio.to_thread(self.session.close)
            config = self.options.to_config()
            session, attempt = None, 0
            while session is None:  # without a session we are of no use: keep trying
                if self.is_closed():
                    return
                try:
                    session = await asyncio.to_thread(zenoh.open, config)
                except Exception as err:
                    attempt += 1
                    if attempt == REOPEN_ATTEMPTS:  # the old listener may take a moment to go
                        log.warning(
                            "reopening the Zenoh session: %s; trying again every second",
                            _open_failure(self.options, err),
                        )
                    await asyncio.sleep(0.1 if attempt < REOPEN_ATTEMPTS else 1.0)
            if self.is_closed():  # closed while we were opening it
                await asyncio.to_thread(session.close)
                return
            self.session = session
            # Everything still open, with what was declared while no session was.
            self._declared = [d for d in self._declared if not d.closed]
            for declared in self._declared:
                declared.redeclare(session)
            self.reopened += 1
        finally:
            self._reopening = False
            self._reopened.set()

    async def close(self) -> None:  # noqa: D102
        if self._closed:
            return
        self._closed = True
        for declared in reversed(self._declared):
            declared.close()
        await asyncio.to_thread(self.session.close)


REOPEN_ATTEMPTS = 50
"""Tries 0.1 s apart to open the fresh session of :meth:`ZenohTransport.reopen` (then one a
second, logged once)."""


# Zenoh's receive pool, unless the user sets ZENOH_RUNTIME. When a link dies without a FIN (a
# partition, a radio dropout), closing its TCP socket blocks one receive worker for up to 10 s
# (the socket's linger); with the default two workers on a 2-core machine two dead links starve
# every healthy one, and the whole team stops hearing its detections for ~10 s. Measured between
# network namespaces (tests/system/test_partitions.py): 16 workers keep every healthy link
# served; idle workers are started on demand and cost no measurable memory.
RX_WORKER_THREADS = 16


def configure_runtime() -> None:
    """Size Zenoh's thread pools for a team (before the first session of this process opens)."""
    os.environ.setdefault("ZENOH_RUNTIME", f"(rx: (worker_threads: {RX_WORKER_THREADS}))")


async def open_transport(options: ZenohOptions) -> ZenohTransport:
    """Open a Zenoh session (off the loop: opening can block on scouting) and wrap it.

    Raises
    ------
    TransportError
        The options cannot work (one clear line; see the module docstring).
    """
    configure_runtime()
    import zenoh

    config = options.to_config()
    wait_s = options.connect_wait_s(config)
    try:
        session = await asyncio.to_thread(zenoh.open, config)
    except Exception as err:
        raise TransportError(_open_failure(options, err)) from None
    if wait_s is not None:
        try:
            await _await_link(session, wait_s, _endpoints(config, options))
        except BaseException:
            await asyncio.to_thread(session.close)
            raise
    return ZenohTransport(session, asyncio.get_running_loop(), options)


def _open_failure(options: ZenohOptions, error: BaseException) -> str:
    text = zenoh_text(error)
    bound = re.search(r"bound to (\S+?):? \[", text)
    if "Address already in use" in text:
        where = bound[1] if bound else ", ".join(options.listen)
        return f"cannot listen on {where}: the address is already in use"
    if "Cannot assign requested address" in text or "lookup address" in text:
        where = bound[1] if bound else ", ".join(options.listen)
        return f"cannot listen on {where}: not an address of this machine"
    if "Unable to connect" in text:
        where = ", ".join(options.connect) or "any connect endpoint"
        return f"cannot reach {where}: is a Zenoh router or peer listening there?"
    return f"cannot open a Zenoh session: {text}"


async def _await_link(session: Any, wait_s: float, endpoints: str) -> None:
    """Return once the session has a link to a peer or router; else :class:`TransportError`."""
    deadline = time.monotonic() + wait_s

    def linked() -> bool:
        info = session.info
        return bool(list(info.peers_zid()) or list(info.routers_zid()))

    while not await asyncio.to_thread(linked):
        if time.monotonic() > deadline:
            raise TransportError(
                f"cannot reach {endpoints} within {wait_s:g} s: is a Zenoh peer or router "
                "listening there? (a --config file with connect/exit_on_failure: false keeps "
                "retrying instead)"
            )
        await asyncio.sleep(0.05)


def _endpoints(config: Any, options: ZenohOptions) -> str:
    endpoints = _json(config, "connect/endpoints")
    if isinstance(endpoints, dict):
        endpoints = endpoints.get(options.mode)
    if isinstance(endpoints, list) and endpoints:
        return ", ".join(str(e)[:120] for e in endpoints[:8])
    return "any connect endpoint"
