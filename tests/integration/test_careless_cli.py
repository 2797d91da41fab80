"""Careless command lines, as real processes: one clear line on stderr, status != 0, no traceback.

Each runs ``python -m ctrlgraph ...`` (or the static world) with a 60 s timeout: bad endpoints,
an endpoint nobody listens on, a busy or impossible listen port, missing and invalid config and
team files. ``select ... | head -1`` ends quietly, and ``up`` stops with an error when its world
process fails.
"""

from __future__ import annotations

import argparse
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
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


@pytest.fixture
def busy_port() -> Iterator[int]:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen()
        yield int(sock.getsockname()[1])


@pytest.fixture
def bad_configs(tmp_path: Path) -> dict[str, str]:
    broken = tmp_path / "broken.json5"
    broken.write_text("{ mode: ")
    wrong = tmp_path / "wrong.json5"
    wrong.write_text('{ mode: "banana" }')
    return {
        "missing": str(tmp_path / "missing.json5"),
        "broken": str(broken),
        "wrong": str(wrong),
    }


AGENT = ("agent", "--team", "t", "--id", "1")


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        ((*AGENT, "--connect", "garbage"), ("ctrlgraph agent: error:", "not an endpoint")),
        ((*AGENT, "--connect", "tcp/999.1.1.1:99999"), ("port 99999 is not in 0-65535",)),
        ((*AGENT, "--listen", "tcp/127.0.0.1:99999"), ("--listen", "port 99999")),
        ((*AGENT, "--listen", "tcp/192.0.2.1:7447"), ("not an address of this machine",)),
        (("watch", "--team", "t", "--connect", "tcp/"), ("ctrlgraph watch: error:",)),
    ],
)
def test_bad_endpoints(argv: tuple[str, ...], expected: tuple[str, ...]) -> None:
    assert_one_clear_line(ctrlgraph(*argv), *expected)


def test_an_endpoint_nobody_listens_on_times_out_with_a_clear_line() -> None:
    port = free_port()
    started = time.monotonic()
    result = ctrlgraph(*AGENT, "--connect", f"tcp/127.0.0.1:{port}")
    line = assert_one_clear_line(result, f"cannot reach tcp/127.0.0.1:{port} within")
    assert result.returncode == 1 and "listening there" in line
    assert time.monotonic() - started < CONNECT_TIMEOUT_S + 30


COMMANDS = {
    "agent": AGENT,
    "watch": ("watch", "--team", "t"),
    "coordinator": ("coordinator", "--team", "t", "--id", "0"),
}


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_a_busy_listen_port(command: str, busy_port: int) -> None:
    result = ctrlgraph(*COMMANDS[command], "--listen", f"tcp/127.0.0.1:{busy_port}")
    assert_one_clear_line(result, f"ctrlgraph {command}: error:", "already in use")


@pytest.mark.parametrize("which", ["missing", "broken", "wrong"])
@pytest.mark.parametrize("command", ["agent", "watch", "coordinator", "world"])
def test_missing_or_invalid_config_files(
    command: str, which: str, bad_configs: dict[str, str]
) -> None:
    path = bad_configs[which]
    if command == "world":
        team_file = str(ROOT / "coordinator/examples/line3.json")
        result = ctrlgraph(team_file, "--config", path, module="sim_harness.static_world")
    else:
        result = ctrlgraph(*COMMANDS[command], "--config", path)
    expected = "no such file" if which == "missing" else "not a valid zenoh config"
    line = assert_one_clear_line(result, f"--config {path}", expected)
    assert result.returncode == 2 and ".rs:" not in line


@pytest.mark.parametrize(
    ("content", "expected"),
    [(None, "cannot read"), ('{"name": "x", "robots": [', "not valid json")],
)
def test_up_with_a_team_file_it_cannot_load(
    tmp_path: Path, content: str | None, expected: str
) -> None:
    path = tmp_path / "team.json"
    if content is not None:
        path.write_text(content)
    assert_one_clear_line(ctrlgraph("up", str(path)), "ctrlgraph up: error:", expected)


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


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (("--robots", "1,9"), ("--robots: 9 is not a robot of", "its robots: 1, 2, 3")),
        (("--world-only", "--robots", "1"), ("--world-only runs no agent",)),
    ],
)
def test_up_placement_mistakes(argv: tuple[str, ...], expected: tuple[str, ...]) -> None:
    line3 = str(ROOT / "coordinator" / "examples" / "line3.json")
    assert_one_clear_line(ctrlgraph("up", line3, *argv), "ctrlgraph up: error:", *expected)


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (("--robots", "1,,2"), "expected comma-separated robot ids"),
        (("--robots", "a/b"), "not a valid Zenoh key chunk"),
        (("--world-only", "--no-world"), "not allowed with argument --world-only"),
    ],
)
def test_up_placement_usage_errors(argv: tuple[str, ...], expected: str) -> None:
    line3 = str(ROOT / "coordinator" / "examples" / "line3.json")
    result = ctrlgraph("up", line3, *argv)
    assert result.returncode == 2, result
    assert "Traceback" not in result.stderr
    last = result.stderr.strip().splitlines()[-1]  # argparse: the usage, then the one error line
    assert last.startswith("ctrlgraph up: error: argument"), last
    assert expected in last, last
