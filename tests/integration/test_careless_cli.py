"""Careless command lines, as real processes: one clear line on stderr, status != 0, no traceback.

Each runs ``python -m ctrlgraph ...`` (or the static world) with a 60 s timeout: bad endpoints,
an endpoint nobody listens on, a busy or impossible listen port, missing and invalid config and
team files. ``select ... | head -1`` ends quietly, and ``up`` stops with an error when its world
process fails.

The parametrized command lines are started together when the module's first one is needed, as
many at a time as there are cores (each process spends about a second importing the runtime);
every test then checks its own process's result.
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from ctrlgraph.cli.team import UpPlan, _run_up
from ctrlgraph.runtime.processes import free_port
from ctrlgraph.runtime.zenoh_transport import CONNECT_TIMEOUT_S, ZenohOptions

ROOT = Path(__file__).resolve().parents[2]


def ctrlgraph(*argv: str, module: str = "ctrlgraph") -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", module, *argv],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
        stdin=subprocess.DEVNULL,
    )


def assert_one_clear_line(result: subprocess.CompletedProcess[str], *expected: str) -> str:
    lines = result.stderr.strip().splitlines()
    assert result.returncode != 0, result
    assert "Traceback" not in result.stderr, result.stderr
    assert len(lines) == 1, result.stderr
    for text in expected:
        assert text in lines[0], lines[0]
    return lines[0]


AGENT = ("agent", "--team", "t", "--id", "1")
COMMANDS = {
    "agent": AGENT,
    "watch": ("watch", "--team", "t"),
    "coordinator": ("coordinator", "--team", "t", "--id", "0"),
}
BAD_ENDPOINTS = [
    ((*AGENT, "--connect", "garbage"), ("ctrlgraph agent: error:", "not an endpoint")),
    ((*AGENT, "--connect", "tcp/999.1.1.1:99999"), ("port 99999 is not in 0-65535",)),
    ((*AGENT, "--listen", "tcp/127.0.0.1:99999"), ("--listen", "port 99999")),
    ((*AGENT, "--listen", "tcp/192.0.2.1:7447"), ("not an address of this machine",)),
    (("watch", "--team", "t", "--connect", "tcp/"), ("ctrlgraph watch: error:",)),
]
CONFIG_COMMANDS = ["agent", "watch", "coordinator", "world"]
CONFIG_FILES = ["missing", "broken", "wrong"]
TEAM_FILES = [(None, "cannot read"), ('{"name": "x", "robots": [', "not valid json")]
PLACEMENT_MISTAKES = [
    (("--robots", "1,9"), ("--robots: 9 is not a robot of", "its robots: 1, 2, 3")),
    (("--world-only", "--robots", "1"), ("--world-only runs no agent",)),
]
PLACEMENT_USAGE_ERRORS = [
    (("--robots", "1,,2"), "expected comma-separated robot ids"),
    (("--robots", "a/b"), "not a valid Zenoh key chunk"),
    (("--world-only", "--no-world"), "not allowed with argument --world-only"),
]
LINE3 = str(ROOT / "coordinator" / "examples" / "line3.json")


@dataclass(frozen=True)
class Run:
    """One command line's process: its result, and how long it took from its start."""

    result: subprocess.CompletedProcess[str]
    seconds: float


def timed(argv: tuple[str, ...], module: str) -> Run:
    started = time.monotonic()
    result = ctrlgraph(*argv, module=module)
    return Run(result, time.monotonic() - started)


@dataclass
class Started:
    """The module's command lines by case, each started once, as many at a time as cores."""

    busy_port: int
    configs: dict[str, str]
    unreachable_port: int
    lines: dict[tuple[object, ...], tuple[tuple[str, ...], str]]
    pool: ThreadPoolExecutor
    runs: dict[tuple[object, ...], Future[Run]] = field(default_factory=dict)

    def start(self, case: tuple[object, ...]) -> None:
        if case not in self.runs:
            argv, module = self.lines[case]
            self.runs[case] = self.pool.submit(timed, argv, module)

    def __call__(self, *case: object) -> Run:
        self.start(case)
        return self.runs[case].result()


def case_of(item: pytest.Item) -> tuple[object, ...] | None:
    """The command line case a test of this module checks (``None``: it runs its own)."""
    params = getattr(getattr(item, "callspec", None), "params", {})
    name = getattr(item, "originalname", item.name)
    if name == "test_bad_endpoints":
        return ("endpoint", params["argv"])
    if name == "test_an_endpoint_nobody_listens_on_times_out_with_a_clear_line":
        return ("unreachable",)
    if name == "test_a_busy_listen_port":
        return ("busy", params["command"])
    if name == "test_missing_or_invalid_config_files":
        return ("config", params["command"], params["which"])
    if name == "test_up_with_a_team_file_it_cannot_load":
        return ("team file", params["content"])
    if name in ("test_up_placement_mistakes", "test_up_placement_usage_errors"):
        return ("placement", params["argv"])
    return None


@pytest.fixture(scope="module")
def started(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Started]:
    """Starts the command lines of every selected test of this module at once."""
    tmp_path = tmp_path_factory.mktemp("careless")
    broken = tmp_path / "broken.json5"
    broken.write_text("{ mode: ")
    wrong = tmp_path / "wrong.json5"
    wrong.write_text('{ mode: "banana" }')
    configs = {
        "missing": str(tmp_path / "missing.json5"),
        "broken": str(broken),
        "wrong": str(wrong),
    }
    with socket.socket() as sock, ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        sock.bind(("127.0.0.1", 0))
        sock.listen()
        busy_port = int(sock.getsockname()[1])
        unreachable_port = free_port()
        lines: dict[tuple[object, ...], tuple[tuple[str, ...], str]] = {
            ("unreachable",): (
                (*AGENT, "--connect", f"tcp/127.0.0.1:{unreachable_port}"),
                "ctrlgraph",
            ),
        }
        for argv, _ in BAD_ENDPOINTS:
            lines["endpoint", argv] = (argv, "ctrlgraph")
        for command in sorted(COMMANDS):
            listen = ("--listen", f"tcp/127.0.0.1:{busy_port}")
            lines["busy", command] = ((*COMMANDS[command], *listen), "ctrlgraph")
        for which in CONFIG_FILES:
            for command in sorted(COMMANDS):
                lines["config", command, which] = (
                    (*COMMANDS[command], "--config", configs[which]),
                    "ctrlgraph",
                )
            lines["config", "world", which] = (
                (LINE3, "--config", configs[which]),
                "sim_harness.static_world",
            )
        for k, (content, _) in enumerate(TEAM_FILES):
            path = tmp_path / f"team{k}.json"
            if content is not None:
                path.write_text(content)
            lines["team file", content] = (("up", str(path)), "ctrlgraph")
        for argv, _ in PLACEMENT_MISTAKES + PLACEMENT_USAGE_ERRORS:
            lines["placement", argv] = (("up", LINE3, *argv), "ctrlgraph")
        runs = Started(busy_port, configs, unreachable_port, lines, pool)
        here = request.module.__file__
        for item in request.session.items:
            case = case_of(item)
            if case is not None and str(item.path) == here:
                runs.start(case)
        yield runs


@pytest.mark.parametrize(("argv", "expected"), BAD_ENDPOINTS)
def test_bad_endpoints(argv: tuple[str, ...], expected: tuple[str, ...], started: Started) -> None:
    assert_one_clear_line(started("endpoint", argv).result, *expected)


def test_an_endpoint_nobody_listens_on_times_out_with_a_clear_line(started: Started) -> None:
    port = started.unreachable_port
    run = started("unreachable")
    line = assert_one_clear_line(run.result, f"cannot reach tcp/127.0.0.1:{port} within")
    assert run.result.returncode == 1 and "listening there" in line
    assert run.seconds < CONNECT_TIMEOUT_S + 30


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_a_busy_listen_port(command: str, started: Started) -> None:
    result = started("busy", command).result
    assert_one_clear_line(result, f"ctrlgraph {command}: error:", "already in use")


@pytest.mark.parametrize("which", CONFIG_FILES)
@pytest.mark.parametrize("command", CONFIG_COMMANDS)
def test_missing_or_invalid_config_files(command: str, which: str, started: Started) -> None:
    path = started.configs[which]
    result = started("config", command, which).result
    expected = "no such file" if which == "missing" else "not a valid zenoh config"
    line = assert_one_clear_line(result, f"--config {path}", expected)
    assert result.returncode == 2 and ".rs:" not in line


@pytest.mark.parametrize(("content", "expected"), TEAM_FILES)
def test_up_with_a_team_file_it_cannot_load(
    content: str | None, expected: str, started: Started
) -> None:
    result = started("team file", content).result
    assert_one_clear_line(result, "ctrlgraph up: error:", expected)


def test_select_into_head_ends_quietly() -> None:
    """``ctrlgraph select ... | head -1``: a real pipe that closes after one line."""
    process = subprocess.Popen(
        [sys.executable, "-m", "ctrlgraph", "select", "coordinator/examples/zigzag6.json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        cwd=ROOT,
    )
    assert process.stdout is not None and process.stderr is not None
    first = process.stdout.readline()
    process.stdout.close()  # what head does after its line
    try:
        status = process.wait(timeout=60)
        stderr = process.stderr.read().decode()
    finally:
        process.stderr.close()
    assert first.strip()
    assert "Traceback" not in stderr and "BrokenPipe" not in stderr, stderr
    assert status == 0


@pytest.mark.asyncio
async def test_up_stops_and_fails_when_its_world_fails(capsys: pytest.CaptureFixture[str]) -> None:
    seed = f"tcp/127.0.0.1:{free_port()}"
    plan = UpPlan(
        team="careless",
        seed_endpoint=seed,
        observer=ZenohOptions(listen=(seed,), multicast_scouting=False),
        commands=(("world", (sys.executable, "-c", "import sys; sys.exit(3)")),),
    )
    args = argparse.Namespace(duration=60.0, summary=False)
    started = time.monotonic()
    status = await _run_up(args, plan, None)  # no agent server: exec, as without forking
    assert status == 1
    assert time.monotonic() - started < 30  # it stopped at once, not after --duration
    out, err = capsys.readouterr()
    assert "process world exited with status 3" in out
    assert err.strip().splitlines() == [
        "ctrlgraph up: error: the world process exited with status 3; stopping the team"
    ]


@pytest.mark.parametrize(("argv", "expected"), PLACEMENT_MISTAKES)
def test_up_placement_mistakes(
    argv: tuple[str, ...], expected: tuple[str, ...], started: Started
) -> None:
    result = started("placement", argv).result
    assert_one_clear_line(result, "ctrlgraph up: error:", *expected)


@pytest.mark.parametrize(("argv", "expected"), PLACEMENT_USAGE_ERRORS)
def test_up_placement_usage_errors(argv: tuple[str, ...], expected: str, started: Started) -> None:
    result = started("placement", argv).result
    assert result.returncode == 2, result
    assert "Traceback" not in result.stderr
    last = result.stderr.strip().splitlines()[-1]  # argparse: the usage, then the one error line
    assert last.startswith("ctrlgraph up: error: argument"), last
    assert expected in last, last
