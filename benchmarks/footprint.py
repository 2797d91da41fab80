"""Agent footprint and start-up time of real ``ctrlgraph up`` teams, against a bare peer baseline.

    ./run bench footprint [--agents 10] [--start-agents 20] [--modes fork,exec] [--window 20]
    ./run bench footprint --start-agents 0 --modes fork --tree before=DIR --tree after=. --repeat 2

Two measurements per start mode (``ctrlgraph up --agent-start``; docs/operations.md):

- **Start-up**: ``ctrlgraph up`` of the ``random20`` scenario (docs/fusion.md), timed from the
  moment the ``up`` process is started to the first control graph with every robot a member of
  one frame and every robot's pose aligned under that graph's epoch (observed over Zenoh from
  this process).
- **Footprint**: ``ctrlgraph up`` of a 10-robot team (two rows of type 1 robots 1 m apart, each
  facing the middle) at 10 Hz detections. Once it is aligned, one bare zenoh + msgpack peer per
  agent starts (:mod:`benchmarks.bare_peer`: its robot's detections in, its parent's pose in, a
  small pose out per detections message -- the agent's messaging without the agent) and, after
  a warm-up, every process's CPU over the same window, proportional set size (PSS, from
  ``/proc/<pid>/smaps_rollup``: shared pages divided among the processes sharing them) and RSS
  are read, and each agent's CPU split per thread (``/proc/<pid>/task/*/stat``: the main thread
  runs the Python event loop; Zenoh's threads are named by pool, e.g. ``rx-0``, ``net-1``).

``--tree before=DIR --tree after=.`` runs the footprint team from each source tree in turn (its
modules first on ``PYTHONPATH``), ``--repeat N`` N times each, in the same run against the same
bare peers, and prints the ratios per tree at the end (a before/after comparison on a shared,
loaded machine: one tree's run right after the other's).

The bare peers keep zenoh's default lease (10 s) unless ``--bare-lease-ms 1000`` gives them the
agents' (1 s, four keep-alives a second on every link): the share of the lease in the agents'
Zenoh threads. The named baseline is the bare peer measured in the same run; the goals (issue
11) are agents' mean PSS <= 60 MiB, mean CPU <= 2x the bare peers' mean, and start-up of 20
robots < 5 s.
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import json
import math
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Callable
from pathlib import Path

from ctrlgraph.runtime.observer import TeamObserver
from ctrlgraph.runtime.processes import free_port
from ctrlgraph.runtime.zenoh_transport import ZenohOptions, open_transport

GOAL_PSS_MIB, GOAL_CPU_RATIO, GOAL_START_S = 60.0, 2.0, 5.0
MODES = {"current": (), "fork": ("--agent-start", "fork"), "exec": ("--agent-start", "exec")}
CLOCK_TICK = os.sysconf("SC_CLK_TCK")


def grid_team(count: int) -> dict[str, object]:
    """``count`` type 1 robots in two rows 1 m apart, each facing the middle of the grid."""
    columns = math.ceil(count / 2)
    points = [(float(k % columns), float(k // columns)) for k in range(count)]
    cx, cy = (columns - 1) / 2, 0.5
    robots = [
        {"id": str(k + 1), "pose": [x, y, round(math.atan2(cy - y, cx - x), 6)], "type": "type1"}
        for k, (x, y) in enumerate(points)
    ]
    return {"team": f"grid{count}", "robots": robots}


def _argv(pid: int) -> list[str]:
    try:
        raw = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return []
    return [word.decode(errors="replace") for word in raw.split(b"\0") if word]


def team_processes(team: str) -> dict[str, int]:
    """``robot id -> pid`` of the team's agents, plus ``"@server"`` for a fork server."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        argv = _argv(int(entry.name))
        if team not in argv:
            continue
        if "agent" in argv and "--id" in argv:
            found[argv[argv.index("--id") + 1]] = int(entry.name)
        elif "agent-server" in argv:
            found["@server"] = int(entry.name)
    return found


def thread_cpu(pid: int) -> dict[str, float]:
    """CPU seconds of each of a process's threads, grouped: ``main`` or the pool's name."""
    out: dict[str, float] = collections.defaultdict(float)
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            text = (task / "stat").read_text()
        except OSError:
            continue
        comm = text[text.index("(") + 1 : text.rindex(")")]
        fields = text.rsplit(")", 1)[1].split()
        seconds = (int(fields[11]) + int(fields[12])) / CLOCK_TICK
        name = "main" if task.name == str(pid) else re.sub(r"[-_]?\d+$", "", comm) or comm
        out[name] += seconds
    return dict(out)


def thread_counts(pid: int) -> dict[str, int]:
    """How many threads a process has, grouped as :func:`thread_cpu` groups them."""
    counts: dict[str, int] = collections.Counter()
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            comm = (task / "comm").read_text().strip()
        except OSError:
            continue
        counts["main" if task.name == str(pid) else re.sub(r"[-_]?\d+$", "", comm) or comm] += 1
    return dict(counts)


def memory_mib(pid: int) -> tuple[float, float]:
    """(PSS, RSS) in MiB."""
    pss = rss = float("nan")
    for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
        if line.startswith("Pss:"):
            pss = int(line.split()[1]) / 1024
        elif line.startswith("Rss:"):
            rss = int(line.split()[1]) / 1024
    return pss, rss


def aligned(view: object, size: int) -> bool:
    graph = view.graph  # type: ignore[attr-defined]
    if graph is None or len(graph.members) != size or len(graph.frames) != 1:
        return False
    poses = view.poses.values()  # type: ignore[attr-defined]
    return sum(1 for p in poses if p.state == "aligned" and p.epoch == graph.epoch) == size


class Up:
    """One ``ctrlgraph up`` process tree, observed from this process over Zenoh."""

    def __init__(self, team_file: Path, mode: str, log: Path, tree: Path | None = None) -> None:
        self.team_file, self.mode, self.log_path = team_file, mode, log
        self.tree = tree  # the source tree the team runs (None: this one)
        self.team = f"fp{uuid.uuid4().hex[:8]}"

    async def __aenter__(self) -> Up:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.transport = await open_transport(
            ZenohOptions(listen=(self.endpoint,), multicast_scouting=False)
        )
        self.observer = TeamObserver(self.transport, self.team)
        self.observer.start()
        command = [sys.executable, "-m", "ctrlgraph", "up", str(self.team_file)]
        command += ["--team", self.team, "--connect", self.endpoint, *MODES[self.mode]]
        env = None
        if self.tree is not None:  # its modules first (-m puts the working directory first)
            env = os.environ | {"PYTHONPATH": str(self.tree)}
        with self.log_path.open("wb") as log:
            self.started = time.monotonic()
            self.process = subprocess.Popen(
                command,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                env=env,
                cwd=self.tree,
            )
        return self

    async def wait_aligned(self, size: int, timeout_s: float = 180.0) -> float:
        self.first_graph_s = self.one_frame_s = math.nan
        while not aligned(self.observer.view, size):
            graph = self.observer.view.graph
            now = time.monotonic() - self.started
            if graph is not None and math.isnan(self.first_graph_s):
                self.first_graph_s = now
            whole = graph is not None and len(graph.members) == size and len(graph.frames) == 1
            if whole and math.isnan(self.one_frame_s):
                self.one_frame_s = now
            if time.monotonic() - self.started > timeout_s:
                raise SystemExit(f"{size} robots not aligned within {timeout_s} s")
            if self.process.poll() is not None:
                raise SystemExit(f"ctrlgraph up exited: {self.log_path.read_text()[-2000:]}")
            await asyncio.sleep(0.01)
        return time.monotonic() - self.started

    async def __aexit__(self, *exc: object) -> None:
        if self.process.poll() is None:
            os.killpg(self.process.pid, signal.SIGINT)
            try:
                self.process.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(self.process.pid, signal.SIGKILL)
                self.process.wait()
        self.observer.close()
        await self.transport.close()


async def start_up(mode: str, folder: Path, count: int) -> tuple[float, float, float]:
    """Seconds from starting ``up`` to its first graph, to one frame, to every robot aligned."""
    from sim_harness.scenarios import scenario_data

    data = scenario_data("random20") if count == 20 else grid_team(count)
    data.pop("sim", None)
    team_file = folder / f"start{count}.json"
    team_file.write_text(json.dumps(data))
    async with Up(team_file, mode, folder / f"start-{mode}.log") as up:
        took = await up.wait_aligned(count)
        return up.first_graph_s, up.one_frame_s, took


async def footprint(
    mode: str,
    folder: Path,
    count: int,
    window_s: float,
    bare_lease_ms: int | None = None,
    tree: Path | None = None,
) -> dict[str, object]:
    team_file = folder / f"grid{count}.json"
    team_file.write_text(json.dumps(grid_team(count)))
    async with Up(team_file, mode, folder / f"footprint-{mode}.log", tree) as up:
        await up.wait_aligned(count)
        graph = up.observer.view.graph
        assert graph is not None
        parents = {r: link.parent for r, link in graph.parents.items()}
        processes = team_processes(up.team)
        agents = {r: pid for r, pid in processes.items() if not r.startswith("@")}
        bare = {}
        for robot in agents:
            command = [sys.executable, "-m", "benchmarks.bare_peer", "--team", up.team]
            command += ["--robot", robot, "--connect", up.endpoint]
            if bare_lease_ms is not None:
                command += ["--lease-ms", str(bare_lease_ms)]
            if parents.get(robot):
                command += ["--parent", str(parents[robot])]
            bare[robot] = subprocess.Popen(command, stdin=subprocess.DEVNULL)
        try:
            await asyncio.sleep(5.0)  # warm-up: bare peers connected, agents at steady state
            watched = {f"agent {r}": pid for r, pid in agents.items()}
            watched |= {f"bare {r}": p.pid for r, p in bare.items()}
            before = {name: thread_cpu(pid) for name, pid in watched.items()}
            await asyncio.sleep(window_s)
            after = {name: thread_cpu(pid) for name, pid in watched.items()}
            memory = {name: memory_mib(pid) for name, pid in watched.items()}
            counts = {name: thread_counts(pid) for name, pid in watched.items()}
            server = memory_mib(processes["@server"]) if "@server" in processes else None
        finally:
            for peer in bare.values():
                peer.send_signal(signal.SIGTERM)
            for peer in bare.values():
                try:
                    peer.wait(10)
                except subprocess.TimeoutExpired:
                    peer.kill()
                    peer.wait()
    threads: dict[str, dict[str, float]] = {}
    for name in watched:
        threads[name] = {
            group: (after[name].get(group, 0.0) - before[name].get(group, 0.0)) / window_s
            for group in after[name]
        }
    return {"threads": threads, "memory": memory, "server": server, "counts": counts}


def report_footprint(mode: str, result: dict[str, object]) -> tuple[float, float, float]:
    """Print one footprint; return the agents' and bare peers' mean CPU and the main thread's."""
    threads: dict[str, dict[str, float]] = result["threads"]  # type: ignore[assignment]
    memory: dict[str, tuple[float, float]] = result["memory"]  # type: ignore[assignment]

    def mean(kind: str, value: Callable[[str], float]) -> float:
        return statistics.mean(value(n) for n in threads if n.startswith(kind))

    agent_cpu = mean("agent", lambda n: sum(threads[n].values()))
    bare_cpu = mean("bare", lambda n: sum(threads[n].values()))
    agent_pss, bare_pss = (
        mean("agent", lambda n: memory[n][0]),
        mean("bare", lambda n: memory[n][0]),
    )
    agent_rss, bare_rss = (
        mean("agent", lambda n: memory[n][1]),
        mean("bare", lambda n: memory[n][1]),
    )
    agent_main = mean("agent", lambda n: threads[n].get("main", 0.0))
    agents = sum(1 for n in threads if n.startswith("agent"))
    print(f"\nfootprint, --agent-start {mode}: {agents} agents at 10 Hz, {agents} bare peers")
    print(
        f"  agents:     CPU {agent_cpu * 100:5.2f} % of a core   PSS {agent_pss:6.1f} MiB   "
        f"RSS {agent_rss:6.1f} MiB  (means)"
    )
    print(
        f"  bare peers: CPU {bare_cpu * 100:5.2f} % of a core   PSS {bare_pss:6.1f} MiB   "
        f"RSS {bare_rss:6.1f} MiB"
    )
    print(
        f"  ratios: CPU {agent_cpu / bare_cpu:.2f}x the bare peer (goal <= {GOAL_CPU_RATIO:.0f}x); "
        f"PSS {agent_pss / GOAL_PSS_MIB:.2f}x of the {GOAL_PSS_MIB:.0f} MiB goal"
    )
    server: tuple[float, float] | None = result["server"]  # type: ignore[assignment]
    if server is not None:
        print(
            f"  fork server: PSS {server[0]:.1f} MiB, RSS {server[1]:.1f} MiB (not counted above)"
        )
    for kind in ("agent", "bare"):
        groups: dict[str, list[float]] = collections.defaultdict(list)
        names = [n for n in threads if n.startswith(kind)]
        for n in names:
            for group, share in threads[n].items():
                groups[group].append(share)
        parts = sorted(((sum(v) / len(names), g) for g, v in groups.items()), reverse=True)
        text = ", ".join(f"{g} {s * 100:.2f}" for s, g in parts if s >= 0.0005)
        print(f"  {kind} CPU per thread group (% of a core, mean per process): {text}")
        counts: dict[str, dict[str, int]] = result["counts"]  # type: ignore[assignment]
        some = counts[names[0]]
        print(f"  {kind} threads ({names[0]}): " + ", ".join(f"{g} {n}" for g, n in some.items()))
    return agent_cpu, bare_cpu, agent_main


def report_trees(rows: list[tuple[str, float, float, float]]) -> None:
    """Per source tree, over its runs: agents' CPU, the bare peers', their ratio, main thread."""
    print("\nfootprint by source tree (% of a core, means over the runs; ratio per run):")
    for name in dict.fromkeys(row[0] for row in rows):
        mine = [row for row in rows if row[0] == name]
        ratios = ", ".join(f"{a / b:.2f}" for _, a, b, _ in mine)
        agent = statistics.mean(row[1] for row in mine) * 100
        bare = statistics.mean(row[2] for row in mine) * 100
        main = statistics.mean(row[3] for row in mine) * 100
        print(
            f"  {name:>10}: agent {agent:5.2f} (main thread {main:5.2f}), bare peer {bare:5.2f}, "
            f"ratio {ratios} (goal <= {GOAL_CPU_RATIO:.0f}x)"
        )


async def _run(args: argparse.Namespace) -> int:
    with tempfile.TemporaryDirectory(prefix="ctrlgraph-footprint-") as name:
        folder = Path(name)
        for mode in args.modes:
            if args.start_agents:
                times = [
                    await start_up(mode, folder, args.start_agents) for _ in range(args.starts)
                ]
                text = ", ".join(
                    f"{t[2]:.1f} (graph {t[0]:.1f}, one frame {t[1]:.1f})" for t in times
                )
                median = statistics.median(t[2] for t in times)
                print(
                    f"start-up, --agent-start {mode}: up of {args.start_agents} robots to "
                    f"every robot aligned: {text} s (median {median:.1f} s; "
                    f"goal < {GOAL_START_S:.0f} s)",
                    flush=True,
                )
            if not args.agents:
                continue
            rows = []
            for _ in range(args.repeat):
                for name, tree in args.trees or [("this", None)]:
                    result = await footprint(
                        mode,
                        folder,
                        args.agents,
                        args.window,
                        bare_lease_ms=args.bare_lease_ms,
                        tree=tree,
                    )
                    label = mode if tree is None else f"{mode} ({name}: {tree})"
                    rows.append((name, *report_footprint(label, result)))
            if args.trees or args.repeat > 1:
                report_trees(rows)
    return 0


def _tree(text: str) -> tuple[str, Path]:
    name, equals, path = text.partition("=")
    if not equals or not name or not (Path(path) / "ctrlgraph").is_dir():
        raise argparse.ArgumentTypeError(f"expected NAME=DIR of a ctrlgraph source tree: {text}")
    return name, Path(path).resolve()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="benchmarks footprint", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--agents", type=int, default=10, help="footprint team (0: skip)")
    parser.add_argument("--start-agents", type=int, default=20, help="start-up team (0: skip)")
    parser.add_argument("--starts", type=int, default=1, help="start-ups per mode")
    parser.add_argument("--window", type=float, default=20.0, help="CPU window, seconds")
    parser.add_argument(
        "--bare-lease-ms",
        type=int,
        default=None,
        help="the bare peers' Zenoh lease (default zenoh's 10 s; the agents' is 1 s)",
    )
    parser.add_argument(
        "--modes",
        type=lambda text: text.split(","),
        default=["fork", "exec"],
        help=f"comma-separated --agent-start modes of up ({', '.join(MODES)}; current: none)",
    )
    parser.add_argument(
        "--tree",
        dest="trees",
        action="append",
        type=_tree,
        metavar="NAME=DIR",
        help="run the footprint team from this source tree (repeat: one footprint each, in "
        "turn, e.g. before=/tmp/old after=.; default: this one)",
    )
    parser.add_argument("--repeat", type=int, default=1, help="footprints per tree, in turn")
    return asyncio.run(_run(parser.parse_args(argv)))


if __name__ == "__main__":
    raise SystemExit(main())
