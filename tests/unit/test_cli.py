"""``ctrlgraph select`` as a user runs it: a real subprocess, real files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from ctrlgraph.cli import main


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "ctrlgraph", *args], capture_output=True, text=True, timeout=60
    )


def test_select_json_has_the_documented_fields(example) -> None:
    result = run("select", str(example.path("zigzag6")), "--json")
    assert result.returncode == 0, result.stderr
    doc = json.loads(result.stdout)
    assert doc["anchor"] == "3"
    assert set(doc["candidates"]) == {"1", "2", "3", "4", "5", "6"}
    assert doc["candidates"]["4"]["mean"] is None  # robot 4 cannot reach 1..3
    assert doc["candidates"]["3"]["reachable"] == 6
    assert doc["parents"]["6"] == {
        "parent": "5",
        "config": "kinect_rgbd",
        "weight": doc["parents"]["6"]["weight"],
    }
    assert doc["frames"] == [
        {
            "anchor": "3",
            "members": ["3", "1", "2", "4", "5", "6"],
            "mean": doc["frames"][0]["mean"],
            "max": doc["frames"][0]["max"],
        }
    ]
    assert doc["path_value"]["3"] == 0.0


def test_select_prints_a_table_and_the_tree(example, capsys) -> None:
    assert main(["select", str(example.path("center4"))]) == 0
    out = capsys.readouterr().out
    assert "* 2" in out and "primary frame: anchor 2" in out
    assert "├── 1  [kinect_rgbd]" in out


def test_non_accumulating_json_reports_totals(example, capsys) -> None:
    args = [
        "select",
        str(example.path("hetero9-line")),
        "--objective",
        "cost:power_a",
        "--non-accumulating",
        "--json",
    ]
    assert main(args) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["candidates"]["1"]["total"] == 3.2  # 4 cameras at 0.3 A + 4 URG-04LX at 0.5 A
    assert doc["frames"][0]["total"] == 3.2


def test_bad_file_exits_nonzero_with_a_message_and_no_traceback(tmp_path: Path) -> None:
    bad = tmp_path / "team.json"
    bad.write_text(json.dumps({"robots": [{"id": "1"}, {"id": "1"}]}))
    result = run("select", str(bad))
    assert result.returncode == 2
    assert "robots[1] (id '1'): duplicate id" in result.stderr
    assert "Traceback" not in result.stderr
    result = run("select", str(bad), "--policy", "reckless")
    assert result.returncode == 2 and "unknown risk policy" in result.stderr


def test_missing_cost_factor_is_an_error_not_a_crash(example) -> None:
    result = run("select", str(example.path("figure1")), "--objective", "cost:power_a")
    assert result.returncode == 2
    assert "has no cost factor 'power_a'" in result.stderr
