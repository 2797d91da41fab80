"""Starting and stopping the agent and world processes of a simulated team (Linux-aware)."""

from __future__ import annotations

import contextlib
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterable, Sequence

__all__ = ["free_port", "spawn", "stop"]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (for a listening Zenoh session)."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def _die_with_parent() -> None:  # runs in the child between fork and exec
    with contextlib.suppress(Exception):
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def spawn(command: Sequence[str], *, quiet: bool = False) -> subprocess.Popen[bytes]:
    """Start a child that gets SIGTERM if we die (Linux), with no standard input."""
    return subprocess.Popen(
        list(command),
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL if quiet else None,
        preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None,
    )


def stop(processes: Iterable[subprocess.Popen[bytes]], *, grace_s: float = 10.0) -> None:
    """SIGTERM every live process, wait up to ``grace_s`` in all, then SIGKILL what is left."""
    children = list(processes)
    for child in children:
        if child.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                child.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    for child in children:
        try:
            child.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
