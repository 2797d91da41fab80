"""Real `ctrlgraph up` process trees, observed over Zenoh from the test process."""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path

import pytest_asyncio

from ctrlgraph.runtime.observer import TeamObserver
from ctrlgraph.runtime.processes import free_port
from ctrlgraph.runtime.zenoh_transport import ZenohOptions, ZenohTransport, open_transport


def processes_with(text: str) -> dict[int, list[str]]:
    """PIDs of live processes whose command line contains ``text`` (Linux /proc)."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            argv = (entry / "cmdline").read_bytes().split(b"\0")
            status = (entry / "stat").read_text().split()
        except OSError:
            continue
        if len(status) > 2 and status[2] == "Z":
            continue  # a zombie is already dead
        words = [a.decode(errors="replace") for a in argv if a]
        if any(text in w for w in words):
            found[int(entry.name)] = words
    return found


def agent_alive(team: str, robot: str) -> bool:
    """Whether robot ``robot`` of ``team`` has a live (not zombie) agent process."""
    try:
        agent_pid(team, robot)
    except LookupError:
        return False
    return True


def agent_pid(team: str, robot: str) -> int:
    for pid, argv in processes_with(team).items():
        if "agent" in argv and "--id" in argv and argv[argv.index("--id") + 1] == robot:
            return pid
    raise LookupError(f"no agent process for robot {robot} of team {team}")


@dataclass
class UpRun:
    team: str
    process: subprocess.Popen[bytes]
    observer: TeamObserver
    transport: ZenohTransport
    log_path: Path
    transport_endpoint: str

    @property
    def view(self):
        return self.observer.view

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    async def wait(self, predicate, timeout_s: float = 30.0, what: str = "condition") -> float:
        """Wait for ``predicate(view)``; return the seconds it took."""
        start = time.monotonic()
        while not predicate(self.view):
            if time.monotonic() - start > timeout_s:
                table, log = self.view.table(), self.log()[-3000:]
                healed = f"(the test's observer reopened its session {self.observer.reopened}x)"
                raise AssertionError(
                    f"{what} not met within {timeout_s} s {healed}\n{table}\n{log}"
                )
            if self.process.poll() is not None:
                raise AssertionError(f"ctrlgraph up exited early\n{self.log()[-3000:]}")
            self.observer.tick()  # as `watch` does: summaries, and healing its session
            await asyncio.sleep(0.01)
        return time.monotonic() - start

    def stop(self, timeout_s: float = 20.0) -> None:
        if self.process.poll() is None:
            os.killpg(self.process.pid, signal.SIGINT)  # what Ctrl-C in a terminal does
            try:
                self.process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                os.killpg(self.process.pid, signal.SIGKILL)
                self.process.wait()
                raise


@pytest_asyncio.fixture
async def up(tmp_path: Path) -> AsyncIterator:
    runs: list[UpRun] = []

    async def start(team_file: Path, *extra: str, team: str | None = None) -> UpRun:
        team = team or f"sys{uuid.uuid4().hex[:8]}"
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        transport = await open_transport(ZenohOptions(listen=(endpoint,), multicast_scouting=False))
        observer = TeamObserver(transport, team)
        observer.start()
        log_path = tmp_path / f"{team}-{len(runs)}.log"
        with log_path.open("wb") as log:
            process = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "ctrlgraph",
                    "up",
                    str(team_file),
                    "--team",
                    team,
                    "--connect",
                    endpoint,
                    "--agent-log-level",
                    "info",
                    *extra,
                ],
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,  # its own process group, as a shell job would have
            )
        run = UpRun(team, process, observer, transport, log_path, endpoint)
        runs.append(run)
        return run

    yield start
    for run in runs:
        try:
            run.stop()
        finally:
            run.observer.close()
            await run.transport.close()
            for pid in processes_with(run.team):
                os.kill(pid, signal.SIGKILL)
