"""The agent server's command-line rewriting and what it forks (ctrlgraph/cli/forkserver.py)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from ctrlgraph.cli.forkserver import is_forkable

REWRITE = """
import sys
from ctrlgraph.cli.forkserver import set_command_line
set_command_line(sys.stdin.read().split(","))
sys.stdout.write(open("/proc/self/cmdline", "rb").read().hex())
"""


def command_line_after(words: str, room: int) -> bytes:
    """``/proc/self/cmdline`` of a process started with ``room`` blank bytes, then rewritten."""
    argv = [sys.executable, "-c", REWRITE, " " * room]
    done = subprocess.run(argv, input=words, capture_output=True, check=True, text=True)
    return bytes.fromhex(done.stdout)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc and prctl: Linux only")
def test_rewritten_command_line_reads_as_separate_words_padded_with_nuls() -> None:
    raw = command_line_after("python,-m,ctrlgraph,agent,--team,t,--id,7", 200)
    words = [w.decode() for w in raw.split(b"\0") if w]
    assert words == ["python", "-m", "ctrlgraph", "agent", "--team", "t", "--id", "7"]
    assert raw.endswith(b"\0" * 100)  # the kernel shows NUL-separated words only so


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc and prctl: Linux only")
def test_words_that_do_not_fit_are_dropped_from_the_end() -> None:
    long = ",".join(["python", "-m", "ctrlgraph", "agent", "--id", "7"] + ["x" * 50] * 200)
    raw = command_line_after(long, 1000)
    words = [w.decode() for w in raw.split(b"\0") if w]
    assert words[:6] == ["python", "-m", "ctrlgraph", "agent", "--id", "7"]
    assert 6 < len(words) < 206 and set(words[6:]) == {"x" * 50}
    assert raw.endswith(b"\0")


def test_only_agents_and_the_world_are_forked() -> None:
    python = sys.executable
    assert is_forkable([python, "-m", "ctrlgraph", "agent", "--id", "1"])
    assert is_forkable([python, "-m", "sim_harness.static_world", "team.json"])
    assert not is_forkable([python, "-m", "ctrlgraph", "up", "team.json"])
    assert not is_forkable(["/other/python", "-m", "ctrlgraph", "agent", "--id", "1"])
    assert not is_forkable([python, "-m", "ctrlgraph.ros2", "agent"])
