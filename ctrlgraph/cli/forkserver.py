"""A fork server for ``ctrlgraph up``: agents forked from one pre-imported parent.

An agent pays for numpy, scipy (through filterpy, the estimator's filter library), zenoh and the
project's own modules: about 2 s of CPU and most of its memory, before it does anything. Started
one by one with ``exec``, a 20-robot team pays that 20 times, on a machine that may have two
cores. The fork server pays once: ``ctrlgraph up`` starts it first, it imports everything an
agent imports, freezes the garbage collector's view of those objects (:func:`gc.freeze`, so
that collections in the children do not write to the shared pages) and then forks one child per
agent command line it is sent (and the world process's, which imports nothing more). The
children share the parent's pages until they write to them.

It forks **before any thread or Zenoh session exists** in the server (Zenoh's runtime starts its
threads at the first session; numpy's OpenBLAS is held to one thread, as ``ctrlgraph sim``
already does for its agents): a fork copies only the calling thread, so a parent with a live
runtime would hand its children locks held by threads they do not have.

Each child shows its own command line in ``/proc/<pid>/cmdline`` (``ps``, ``pgrep -f``
and the system tests find a robot's process by ``--id <id>``): the server is started with a
blank argument of :data:`COMMAND_ROOM` bytes, and a child writes its command's words over
that memory, separated by NULs as the kernel expects. Its thread name (``comm``) becomes
``cg-<id>``.

Protocol, one line each way: ``up`` writes a JSON list (a command line, :func:`is_forkable`) on
the server's stdin; the server answers ``started <pid>`` on its status pipe, and ``exit <pid>
<returncode>`` whenever a child ends (the return code as :mod:`subprocess` gives it: ``-9`` for
SIGKILL). :class:`ForkServer` is that client, and each :class:`ForkedAgent` answers
``poll``/``wait``/``send_signal``/``kill`` like a :class:`subprocess.Popen`, so ``up``
supervises forked and exec'ed processes the same way. Closing the server's stdin ends it once
its children have ended. If the server itself dies, its children get SIGTERM (a parent-death
signal) and are reported with status 255, their real status being unknown. Linux only.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import json
import os
import select
import signal
import subprocess
import sys
import time
import traceback
from collections.abc import Sequence
from typing import TextIO

__all__ = [
    "COMMAND_ROOM",
    "PRELOAD",
    "ForkServer",
    "ForkServerError",
    "ForkedAgent",
    "is_forkable",
    "set_command_line",
]

# Everything a ``ctrlgraph agent`` imports before it opens its session (agent.tracking pulls
# in filterpy, and filterpy all of scipy).
PRELOAD = (
    "numpy",
    "scipy.linalg",
    "filterpy.kalman",
    "msgpack",
    "zenoh",
    "agent.core",
    "coordinator.core",
    "ctrlgraph.cli",
    "ctrlgraph.cli.team",
    "ctrlgraph.runtime.lifecycle",
    "ctrlgraph.runtime.node",
    "ctrlgraph.runtime.zenoh_transport",
    "sim_harness.static_world",  # the world process of up, forked too
)
_WORLD = "sim_harness.static_world"
# Bytes of a child's command line (``ps`` shows what fits; a longer one loses its last words,
# never the ``--team``/``--id`` near its start). Agents' command lines are about 500 bytes.
COMMAND_ROOM = 4096
SERVER_WORD = "agent-server"  # in the server's command line (never the word "agent" alone)
START_TIMEOUT_S = 120.0  # the imports, on a loaded 2-core machine
_PR_SET_PDEATHSIG, _PR_SET_NAME = 1, 15


class ForkServerError(RuntimeError):
    """The fork server could not be started or stopped answering."""


def is_forkable(command: Sequence[str], python: str = sys.executable) -> bool:
    """Whether the server can fork ``command``: ``python -m ctrlgraph agent ...`` or a world."""
    head = list(command[:4])
    return head == [python, "-m", "ctrlgraph", "agent"] or head[:3] == [python, "-m", _WORLD]


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL("libc.so.6", use_errno=True)


def set_command_line(words: Sequence[str]) -> None:
    """Write ``words`` over this process's argument memory (``/proc/self/cmdline``).

    The words are NUL-separated and the rest of the area is NUL-filled, so the kernel shows them
    as separate arguments; words that do not fit are dropped from the end.
    """
    with open("/proc/self/stat", "rb") as stat:
        fields = stat.read().rsplit(b")", 1)[1].split()
    start, end = int(fields[45]), int(fields[46])  # arg_start, arg_end (fields 48, 49)
    room = end - start
    data = b""
    for word in words:
        piece = word.encode() + b"\0"
        if len(data) + len(piece) > room:
            break
        data += piece
    ctypes.memmove(start, data.ljust(room, b"\0"), room)


def _name_thread(name: str) -> None:
    with contextlib.suppress(Exception):
        _libc().prctl(_PR_SET_NAME, name.encode()[:15], 0, 0, 0)


# -- the server (its own process) ----------------------------------------------------------


def _preload() -> None:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # no BLAS thread pool in the server
    from ctrlgraph.runtime.zenoh_transport import configure_runtime

    configure_runtime()  # the children's Zenoh runtime settings (ZENOH_RUNTIME), inherited
    import importlib

    gc.disable()  # imports allocate much and free little: collections would only slow them
    for module in PRELOAD:
        importlib.import_module(module)
    gc.enable()
    threads = len(os.listdir("/proc/self/task"))
    if threads != 1:  # e.g. OPENBLAS_NUM_THREADS set higher by the user
        print(f"ctrlgraph agent-server: warning: forking with {threads} threads", file=sys.stderr)
    gc.collect()
    gc.freeze()


def _child(command: list[str], status_fd: int, wakeup: tuple[int, int]) -> int:
    """In the forked child: become ``command``'s agent and run it; the exit status."""
    signal.set_wakeup_fd(-1)
    for fd in (status_fd, *wakeup):
        os.close(fd)
    for number in (signal.SIGCHLD, signal.SIGTERM):
        signal.signal(number, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.close(null)
    with contextlib.suppress(Exception):
        _libc().prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    set_command_line(command)
    if command[2] == _WORLD:
        _name_thread("cg-world")
        sys.argv = [_WORLD, *command[3:]]
        from sim_harness.static_world import main as world

        return world(command[3:])
    robot = command[command.index("--id") + 1] if "--id" in command else "agent"
    _name_thread(f"cg-{robot}")
    sys.argv = ["ctrlgraph", *command[3:]]
    from ctrlgraph.cli import main

    return main(command[3:])


def serve(status_fd: int) -> int:
    """The server's loop: fork an agent per request line, report every child's exit."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is up's to handle: it stops us
    _preload()
    status = os.fdopen(status_fd, "w", buffering=1)
    wakeup_r, wakeup_w = os.pipe()
    os.set_blocking(wakeup_w, False)
    signal.set_wakeup_fd(wakeup_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)
    status.write("ready\n")
    children: set[int] = set()
    pending = b""
    open_input = True

    def reap() -> None:
        while children:
            pid, code = os.waitpid(-1, os.WNOHANG)
            if pid == 0:
                return
            children.discard(pid)
            status.write(f"exit {pid} {os.waitstatus_to_exitcode(code)}\n")

    while open_input or children:
        ready, _, _ = select.select([0, wakeup_r] if open_input else [wakeup_r], [], [])
        if wakeup_r in ready:
            os.read(wakeup_r, 4096)
        reap()
        if 0 not in ready:
            continue
        chunk = os.read(0, 65536)
        open_input = bool(chunk)
        *lines, pending = (pending + chunk).split(b"\n")
        for line in lines:
            children.add(_fork(json.loads(line), status, (wakeup_r, wakeup_w)))
    return 0


def _fork(command: list[str], status: TextIO, wakeup: tuple[int, int]) -> int:
    """Fork a child that runs ``command``; in the parent, report and return its pid."""
    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            code = _child(command, status.fileno(), wakeup)
        except SystemExit as stop:
            code = stop.code if isinstance(stop.code, int) else int(stop.code is not None)
        except BaseException:
            traceback.print_exc()
        finally:
            with contextlib.suppress(Exception):
                sys.stdout.flush()
                sys.stderr.flush()
            os._exit(code)
    status.write(f"started {pid}\n")
    return pid


# -- the client (in ctrlgraph up) ----------------------------------------------------------


class ForkedAgent:
    """A forked agent, supervised like a :class:`subprocess.Popen` (exit reported by the server)."""

    def __init__(self, server: ForkServer, pid: int) -> None:
        self.server, self.pid = server, pid
        self.returncode: int | None = None

    def poll(self) -> int | None:  # noqa: D102
        if self.returncode is None:
            self.server.drain()
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:  # noqa: D102
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(f"agent {self.pid}", timeout or 0.0)
            self.server.drain(0.05)
        assert self.returncode is not None
        return self.returncode

    def send_signal(self, number: int) -> None:  # noqa: D102
        if self.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, number)

    def terminate(self) -> None:  # noqa: D102
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:  # noqa: D102
        self.send_signal(signal.SIGKILL)


class ForkServer:
    """The client side: start the server, ask it for agents, learn when they exit."""

    def __init__(
        self, *, team: str, room: int = COMMAND_ROOM, python: str = sys.executable
    ) -> None:
        status_r, status_w = os.pipe()
        command = [python, "-m", "ctrlgraph.cli.forkserver", SERVER_WORD, "--team", team]
        command += ["--status-fd", str(status_w), " " * max(0, room)]
        from ctrlgraph.runtime.processes import die_with_parent

        self.process = subprocess.Popen(
            command,
            stdin=subprocess.PIPE,
            pass_fds=(status_w,),
            preexec_fn=die_with_parent,
        )
        os.close(status_w)
        os.set_blocking(status_r, False)
        self._status = status_r
        self._buffer = b""
        self._agents: dict[int, ForkedAgent] = {}
        self._started: list[int] = []
        self._ready = False
        self._eof = False

    def drain(self, timeout_s: float = 0.0) -> None:
        """Read what the server has said (waiting up to ``timeout_s`` for something)."""
        if self._eof:
            return
        if timeout_s > 0:
            select.select([self._status], [], [], timeout_s)
        while True:
            try:
                chunk = os.read(self._status, 65536)
            except BlockingIOError:
                break
            if not chunk:
                self._eof = True
                for agent in self._agents.values():  # the server died: so did its children
                    if agent.returncode is None:
                        agent.returncode = 255
                break
            self._buffer += chunk
        *lines, self._buffer = self._buffer.split(b"\n")
        for line in lines:
            word, *rest = line.decode().split()
            if word == "ready":
                self._ready = True
            elif word == "started":
                self._started.append(int(rest[0]))
            elif word == "exit":
                child = self._agents.get(int(rest[0]))
                if child is not None:
                    child.returncode = int(rest[1])

    def _wait_for(self, condition: object, what: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not condition():  # type: ignore[operator]
            if self._eof or self.process.poll() is not None:
                raise ForkServerError(f"the agent server exited before {what}")
            if time.monotonic() > deadline:
                raise ForkServerError(f"the agent server did not answer within {timeout_s} s")
            self.drain(0.1)

    def spawn(self, command: Sequence[str]) -> ForkedAgent:
        """Fork a child running ``command`` (:func:`is_forkable`); its handle."""
        self._wait_for(lambda: self._ready, "it was ready", START_TIMEOUT_S)
        assert self.process.stdin is not None
        self.process.stdin.write(json.dumps(list(command)).encode() + b"\n")
        self.process.stdin.flush()
        self._wait_for(lambda: bool(self._started), "forking an agent", START_TIMEOUT_S)
        agent = ForkedAgent(self, self._started.pop(0))
        self._agents[agent.pid] = agent
        return agent

    def close(self, grace_s: float = 5.0) -> None:
        """Stop the server (after its children: stop them first); kill it after ``grace_s``."""
        with contextlib.suppress(OSError):
            if self.process.stdin is not None:
                self.process.stdin.close()
        try:
            self.process.wait(grace_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        self.drain()
        os.close(self._status)


def main(argv: list[str] | None = None) -> int:
    """``python -m ctrlgraph.cli.forkserver agent-server --team T --status-fd N ROOM``."""
    args = sys.argv[1:] if argv is None else argv
    status_fd = int(args[args.index("--status-fd") + 1])
    set_command_line([sys.executable, "-m", "ctrlgraph.cli.forkserver", *args[:-1]])
    _name_thread("cg-agent-server")
    return serve(status_fd)


if __name__ == "__main__":
    raise SystemExit(main())
