"""`ctrlgraph up` with agents forked from its agent server (``--agent-start fork``, the default)."""

from __future__ import annotations

import asyncio
import os
import signal
from pathlib import Path

import pytest

from tests.system.conftest import agent_pid, processes_with

pytestmark = pytest.mark.asyncio


def _aligned(view, size: int) -> bool:
    graph = view.graph
    return (
        graph is not None
        and len(graph.members) == size
        and len(graph.frames) == 1
        and sum(1 for p in view.poses.values() if p.state == "aligned" and p.epoch == graph.epoch)
        == size
    )


def _parent(pid: int) -> int:
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])


async def test_forked_agents_align_show_their_id_and_a_killed_one_is_reported(up, example) -> None:
    run = await up(example.path("zigzag6"), "--agent-start", "fork")
    await run.wait(lambda v: _aligned(v, 6), 120.0, "every robot aligned")
    # Every agent is found by its --id, and is a child of the one agent server (not of up).
    servers = {pid for pid, argv in processes_with(run.team).items() if "agent-server" in argv}
    assert len(servers) == 1
    pids = {robot: agent_pid(run.team, robot) for robot in map(str, range(1, 7))}
    assert {_parent(pid) for pid in pids.values()} == servers
    assert Path(f"/proc/{pids['6']}/comm").read_text().strip() == "cg-6"
    # SIGKILL of one forked agent: up reports it with the robot's label, the team drops it.
    os.kill(pids["6"], signal.SIGKILL)
    await run.wait(lambda v: v.graph is not None and "6" not in v.graph.members, 30.0, "6 dropped")
    for _ in range(600):
        if "process 6 exited with status -9" in run.log():
            break
        await asyncio.sleep(0.05)
    assert "process 6 exited with status -9" in run.log()
    await run.wait(lambda v: _aligned(v, 5), 60.0, "the five others aligned")
    # Ctrl-C to the process group stops every process, the agent server included.
    run.stop()
    assert run.process.returncode == 0, run.log()[-2000:]
    for _ in range(400):
        if not processes_with(run.team):
            break
        await asyncio.sleep(0.05)
    assert processes_with(run.team) == {}


async def test_exec_started_agents_align_as_children_of_up(up, example) -> None:
    run = await up(example.path("line3"), "--agent-start", "exec")
    await run.wait(lambda v: _aligned(v, 3), 120.0, "every robot aligned")
    team = processes_with(run.team)
    assert not any("agent-server" in argv for argv in team.values())
    assert {_parent(agent_pid(run.team, robot)) for robot in ("1", "2", "3")} == {run.process.pid}
