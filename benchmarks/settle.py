"""How a forming team settles: epochs and anchor changes from ``ctrlgraph up`` to the last graph.

    ./run bench settle [--baseline REV] [--duration S] [--runs N] [--teams a,b]

For each bundled team, ``ctrlgraph up TEAM --duration S`` runs N times from this tree and N
times from the baseline revision (default: the commit before the settled start and the fenced
epochs), checked out into a temporary git worktree and run with the same interpreter. Its
output names every announcement (``epoch N from coordinator C: anchor A``); per run we count
the graphs announced, the anchor changes, and when the last graph came (seconds since ``up``
started). Printed: the median per team, and the ratio this tree / baseline.
"""

from __future__ import annotations

import argparse
import itertools
import os
import re
import statistics
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BASELINE = "a9b0019"  # up --robots ...; before fenced epochs and the settled start
TEAMS = ("line3", "center4", "landmark", "zigzag6", "hetero9-line")
UP = (sys.executable, "-m", "ctrlgraph", "up")
LINE = re.compile(r"^\[\s*([\d.]+)s\] epoch (\d+) from coordinator (\S+): anchor (\S+)")


@dataclass(frozen=True)
class Run:
    graphs: int
    anchor_changes: int
    last_graph_s: float


def one_run(tree: Path, team: str, duration: float) -> Run:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    result = subprocess.run(
        [*UP, str(tree / "coordinator/examples" / f"{team}.json"), "--duration", str(duration)],
        capture_output=True,
        text=True,
        cwd=tree,
        env=env,
        timeout=duration + 60,
        stdin=subprocess.DEVNULL,
    )
    anchors, last = [], 0.0
    for line in result.stdout.splitlines():
        match = LINE.match(line)
        if match:
            last = float(match.group(1))
            anchors.append(match.group(4))
    if not anchors:
        print(f"  {team} from {tree}: no graph within {duration} s (a loaded machine?)", flush=True)
        return Run(0, 0, float("nan"))
    changes = sum(1 for a, b in itertools.pairwise(anchors) if a != b)
    return Run(len(anchors), changes, last)


def median(runs: list[Run]) -> Run:
    runs = [r for r in runs if r.graphs] or runs
    return Run(
        int(statistics.median(r.graphs for r in runs)),
        int(statistics.median(r.anchor_changes for r in runs)),
        statistics.median(r.last_graph_s for r in runs),
    )


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="bench settle", description=__doc__.split("\n")[0])
    parser.add_argument("--baseline", default=BASELINE, help="git revision to compare with")
    parser.add_argument("--duration", type=float, default=15.0)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--teams", default=",".join(TEAMS))
    args = parser.parse_args(argv)
    teams = [t for t in args.teams.split(",") if t]
    with tempfile.TemporaryDirectory(prefix="ctrlgraph-settle-") as tmp:
        base = Path(tmp) / "baseline"
        subprocess.run(
            ["git", "worktree", "add", "--detach", str(base), args.baseline],
            cwd=ROOT,
            check=True,
            capture_output=True,
        )
        try:
            print(f"{'team':14} {'':9} {'graphs':>6} {'anchor changes':>15} {'last graph':>11}")
            for team in teams:
                rows = {}
                for label, tree in (("baseline", base), ("this", ROOT)):
                    runs = [one_run(tree, team, args.duration) for _ in range(args.runs)]
                    rows[label] = median(runs)
                    row = rows[label]
                    print(
                        f"{team:14} {label:9} {row.graphs:6d} {row.anchor_changes:15d} "
                        f"{row.last_graph_s:10.2f}s",
                        flush=True,
                    )
                b, t = rows["baseline"], rows["this"]
                ratio = t.graphs / b.graphs if b.graphs else float("nan")
                print(f"{team:14} {'ratio':9} {ratio:6.2f}x", flush=True)
        finally:
            subprocess.run(
                ["git", "worktree", "remove", "--force", str(base)], cwd=ROOT, capture_output=True
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
