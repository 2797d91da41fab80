"""Starting and stopping a team's processes, and the one builder of an agent's command line.

:func:`agent_command` is the only place that writes an agent's command line: ``ctrlgraph up``,
the simulator and the benchmarks all start agents with it, from the same configuration objects
that the agent then rebuilds from its flags (:mod:`ctrlgraph.runtime.options`). Every agent
process shows ``--id <id>`` on its command line: operators (and the system tests) find a
robot's process that way.
"""

from __future__ import annotations

import contextlib
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterable, Sequence
from typing import Protocol

from coordinator.core import CoordinatorConfig
from ctrlgraph.runtime.options import coordinator_argv, zenoh_argv
from ctrlgraph.runtime.zenoh_transport import ZenohOptions

__all__ = ["Child", "agent_command", "die_with_parent", "free_port", "spawn", "terminate"]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (for a listening Zenoh session)."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def agent_command(
    team: str,
    robot_id: str,
    *,
    zenoh: ZenohOptions,
    coordinator: CoordinatorConfig | None,
    robot_type: str | None = None,
    sensors: Sequence[str] | None = None,
    dims: int = 2,
    log_level: str = "warning",
    python: str = sys.executable,
) -> list[str]:
    """The command line of robot ``robot_id``'s agent.

    ``coordinator`` is the candidate's configuration (its ``team`` and ``candidate_id`` are the
    agent's own), or ``None`` for ``--no-coordinator``. ``sensors`` names the sensor
    configurations of a robot type the agent does not know by name (a team file's own types).
    """
    command = [python, "-m", "ctrlgraph", "agent", "--team", team, "--id", robot_id]
    command += ["--dims", str(dims), "--log-level", log_level]
    if robot_type is not None:
        command += ["--robot-type", robot_type]
    if sensors is not None:
        command += ["--sensors", ",".join(sensors)]
    command += ["--no-coordinator"] if coordinator is None else coordinator_argv(coordinator)
    return command + zenoh_argv(zenoh)


class Child(Protocol):
    """What a supervisor needs of a child: a :class:`subprocess.Popen`, or a forked agent."""

    pid: int
    returncode: int | None

    def poll(self) -> int | None: ...  # noqa: D102
    def wait(self, timeout: float | None = None) -> int: ...  # noqa: D102
    def send_signal(self, number: int) -> None: ...  # noqa: D102
    def kill(self) -> None: ...  # noqa: D102


def die_with_parent() -> None:
    """Ask for SIGTERM when our parent dies (Linux; runs in a child between fork and exec)."""
    with contextlib.suppress(Exception):
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def spawn(command: Sequence[str], *, quiet: bool = False) -> subprocess.Popen[bytes]:
    """Start a child that gets SIGTERM if we die (Linux), with no standard input."""
    return subprocess.Popen(
        list(command),
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL if quiet else None,
        preexec_fn=die_with_parent if sys.platform.startswith("linux") else None,
    )


def terminate(processes: Iterable[Child], *, grace_s: float = 10.0) -> None:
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
