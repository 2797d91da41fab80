"""`ctrlgraph sim` end to end: real agent processes, the world, Table 4 and the recording."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from tests.system.test_watch_rerun import entity_paths


def sim(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "ctrlgraph", "sim", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        stdin=subprocess.DEVNULL,
    )


def test_line3_compare_reproduces_the_thesis_effect(tmp_path: Path) -> None:
    out, rrd = tmp_path / "line3.json", tmp_path / "line3.rrd"
    result = sim(
        "line3",
        "--compare",
        "--trials",
        "1",
        "--duration",
        "12",
        "--rtf",
        "3",
        "--seed",
        "5",
        "--json",
        str(out),
        "--rrd",
        str(rrd),
    )
    assert result.returncode == 0, result.stderr[-3000:]
    doc = json.loads(out.read_text())
    assert (doc["scenario"], doc["trials"], doc["seed"]) == ("line3", 1, 5)
    assert doc["anchors"] == {"min_id": "1", "optimal": "2"}
    robot3 = doc["robots"]["3"]
    assert robot3["min_id"]["n"] > 30 and robot3["optimal"]["n"] > 30
    # Two hops (3 -> 2 -> 1) against one (3 -> 2): the optimal anchor roughly halves the error,
    # errors of a few centimetres as in Table 4.
    assert robot3["optimal"]["mean_error_m"] < robot3["min_id"]["mean_error_m"]
    assert 0.005 < robot3["optimal"]["mean_error_m"] < 0.1
    assert robot3["p_value"] < 0.01
    assert (robot3["min_id"]["hops"], robot3["optimal"]["hops"]) == (2, 1)
    # How fast the world really ran is recorded per trial (simulated over wall-clock seconds;
    # at rtf 3 on a loaded machine it may fall behind, but it ran).
    assert all(0.0 < run["achieved_rtf"] < 4.0 for run in doc["runs"])
    # The table on stdout, and where the recording is.
    assert "p (one-tailed Welch)" in result.stdout and f"recording: {rrd}" in result.stdout
    assert "progress" in result.stderr
    paths = entity_paths(rrd)
    for expected in (
        "/team/control_graph",
        "/team/monitoring",
        "/events",
        "/world/truth/3",
        "/world/estimate/3",
        "/world/estimate/3/covariance",
        "/metrics/3/error_m",
        "/metrics/3/sigma_m",
    ):
        assert expected in paths, sorted(paths)


def test_overtake4_switches_the_anchor_to_robot_4(tmp_path: Path) -> None:
    out = tmp_path / "overtake.json"
    result = sim("overtake4", "--rtf", "6", "--json", str(out), timeout=400)
    assert result.returncode == 0, result.stderr[-3000:]
    doc = json.loads(out.read_text())
    (run,) = doc["runs"]
    moving = [c["anchor"] for c in run["anchor_changes"] if c["t_s"] is not None]
    assert moving and moving[-1] == "4"  # robot 4 ends up the global anchor
    rows = doc["timeline"]["4"]["optimal"]
    anchors = [r["local_anchor"] for r in rows if r["local_anchor"]]
    order = [a for k, a in enumerate(anchors) if k == 0 or anchors[k - 1] != a]
    assert order[:3] == ["3", "2", "1"] and order[-1] == "(anchor)"
    # Closer to the anchor, smaller error (Figure 12): early windows worse than the last ones
    # before robot 4 takes over.
    through_1 = [r["mean_error_m"] for r in rows if r["local_anchor"] == "1"]
    through_3 = [r["mean_error_m"] for r in rows if r["local_anchor"] == "3"]
    assert min(through_1) < max(through_3)
    assert "robot 4 over time" in result.stdout


def sims(*commands: tuple[str, ...]) -> list[subprocess.CompletedProcess[str]]:
    """``sim`` of each command line, run side by side (most of each is its imports)."""
    with ThreadPoolExecutor(max_workers=len(commands)) as pool:
        return list(pool.map(lambda argv: sim(*argv), commands))


def test_bad_scenarios_exit_with_a_message(tmp_path: Path) -> None:
    result, dumped = sims(("atlantis",), ("zigzag6", "--dump"))
    assert result.returncode == 2 and "neither a built-in scenario" in result.stderr
    assert dumped.returncode == 0 and json.loads(dumped.stdout)["team"] == "zigzag6"
    # A scenario file dumps as it loads (checked), e.g. one edited from a built-in's dump.
    data = json.loads(dumped.stdout)
    data["sim"]["perception"] = {"gross_failures": {"rate": 0.0, "pairs": {"2->1": 0.01}}}
    edited = tmp_path / "edited.json"
    edited.write_text(json.dumps(data))
    perception = copy.deepcopy(data["sim"]["perception"])
    data["sim"]["perception"]["gross_failures"]["pairs"] = {"2-1": 0.01}
    mistaken = tmp_path / "mistaken.json"
    mistaken.write_text(json.dumps(data))
    again, broken = sims((str(edited), "--dump"), (str(mistaken), "--dump"))
    assert again.returncode == 0, again.stderr
    assert json.loads(again.stdout)["sim"]["perception"] == perception
    assert broken.returncode == 2 and "'2-1' is not 'observer->target'" in broken.stderr
