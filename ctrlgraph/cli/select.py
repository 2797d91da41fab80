"""``ctrlgraph select TEAM_FILE``: the optimal global anchor and control graph, offline.

Prints a table of the candidates and the tree (or, with ``--json``, one JSON document). Heavy
imports happen inside the handler so that ``select`` on a small team stays quick.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import TYPE_CHECKING, Any

# ``select`` is one thread of numpy/scipy work with no BLAS in it: without this, importing
# numpy starts OpenBLAS's thread pool, ~60-80 ms of CPU for nothing (set before numpy loads,
# which the import below does; a value the user set is kept).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from ctrlgraph.runtime.options import selection_parser

if TYPE_CHECKING:
    from collections.abc import Sequence

    from coordinator.control_graph import ControlGraph
    from coordinator.folding import Bound
    from coordinator.teamfile import Team

__all__ = ["EVALUATE_ALL_MAX_VERTICES", "add_commands"]

# Above this many vertices ``select`` reports only the candidates that can win, unless asked.
EVALUATE_ALL_MAX_VERTICES = 2000


def add_commands(commands: Any) -> None:
    """Register ``select`` on the ``ctrlgraph`` subcommand parsers."""
    select = commands.add_parser(
        "select",
        parents=[selection_parser()],
        help="compute the optimal global anchor and control graph of a team file (offline)",
        description="Compute the optimal global anchor and control graph of a team file.",
    )
    select.add_argument("team_file", metavar="TEAM_FILE", help="team file (.json or .toml)")
    select.add_argument(
        "--candidates",
        choices=("auto", "all", "winners"),
        default="auto",
        help="report exact figures for every vertex (all), only those that can win (winners), "
        f"or all up to {EVALUATE_ALL_MAX_VERTICES} vertices (auto, default)",
    )
    select.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object on stdout (indented up to "
        f"{EVALUATE_ALL_MAX_VERTICES} vertices, on one line above: much quicker to write)",
    )
    select.set_defaults(handler=_select)


def _format_number(value: float | None, unit: str) -> str:
    if value is None:
        return "inf"
    return f"{value:.0f}" if unit == "hops" and value == int(value) else f"{value:.4f}"


def _print_report(team: Team, control: ControlGraph, bounds: Sequence[Bound] = ()) -> None:
    unit = control.objective.unit
    graph = team.graph
    mode = "" if control.objective.accumulating else ", non-accumulating"
    print(
        f"team {team.name}: {len(graph.robots)} robots, {len(graph.landmarks)} landmarks, "
        f"{len(graph.edges)} edges"
    )
    print(
        f"objective {control.objective} [{unit}{mode}], criterion {control.criterion}, "
        f"policy {control.policy}, strategy {control.strategy}"
    )
    if bounds:
        print("bounds: " + ", ".join(str(b) for b in bounds) + " (edges beyond them left out)")
    if control.candidates:
        print()
        header = f"  {'candidate':<12} {'kind':<9} {'reach':>9} {'mean':>10} {'max':>10}"
        if not control.objective.accumulating:
            header += f" {'total':>10}"
        print(header)
        robots = len(control.robots)
        for vertex_id, report in control.candidates.items():
            kind = graph.vertex(vertex_id).kind
            mark = "*" if vertex_id == control.anchor else " "
            if report.exact:
                mean = _format_number(report.mean, unit)
                largest = _format_number(report.max, unit)
            else:
                mean = largest = "pruned"
            line = (
                f"{mark} {vertex_id:<12} {kind:<9} {report.reachable:>4}/{robots:<4} "
                f"{mean:>10} {largest:>10}"
            )
            if not control.objective.accumulating:
                line += f" {_format_number(report.total, unit) if report.exact else 'pruned':>10}"
            print(line)
    for number, frame in enumerate(control.frames):
        print()
        title = "primary frame" if number == 0 else f"frame {number + 1}"
        print(
            f"{title}: anchor {frame.anchor}, {len(frame.members)} robots, "
            f"mean {_format_number(frame.mean, unit)}, max {_format_number(frame.max, unit)} {unit}"
        )
        children: dict[str, list[str]] = {}
        for robot in frame.members:
            link = control.parents.get(robot)
            if link is not None:
                children.setdefault(link.parent, []).append(robot)

        def show(node: str, prefix: str, children: dict[str, list[str]] = children) -> None:
            kids = children.get(node, [])
            for k, child in enumerate(kids):
                last = k == len(kids) - 1
                link = control.parents[child]
                value = _format_number(control.path_value[child], unit)
                print(f"{prefix}{'└── ' if last else '├── '}{child}  [{link.config}]  {value}")
                show(child, prefix + ("    " if last else "│   "))

        print(f"{frame.anchor}  (anchor)")
        show(frame.anchor, "")


def _select(args: argparse.Namespace) -> int:
    from coordinator.control_graph import build_control_graph, validate_control_graph
    from coordinator.folding import FoldError, Objective
    from coordinator.teamfile import TeamFileError, load_team_file

    try:
        objective = Objective.parse(args.objective, accumulating=not args.non_accumulating)
        policy = args.policy
        team = load_team_file(args.team_file)
        evaluate_all = args.candidates == "all" or (
            args.candidates == "auto" and len(team.graph) <= EVALUATE_ALL_MAX_VERTICES
        )
        control = build_control_graph(
            team.graph,
            objective=objective,
            criterion=args.criterion,
            policy=policy,
            strategy=args.strategy,
            evaluate_all=evaluate_all,
            bounds=tuple(args.bound),
        )
    except (TeamFileError, FoldError) as err:
        print(f"ctrlgraph select: error: {err}", file=sys.stderr)
        return 2
    validate_control_graph(control)
    if args.json:
        document: dict[str, Any] = {"team": team.name, **control.to_json()}
        document["bounds"] = [str(b) for b in args.bound]
        # json.dumps without an indent runs the C encoder (~3x quicker on a 3000-robot team).
        indent = 2 if len(team.graph) <= EVALUATE_ALL_MAX_VERTICES else None
        sys.stdout.write(json.dumps(document, indent=indent, allow_nan=False) + "\n")
    else:
        _print_report(team, control, tuple(args.bound))
    return 0
