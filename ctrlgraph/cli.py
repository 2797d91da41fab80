"""The ``ctrlgraph`` command line.

``ctrlgraph select TEAM_FILE`` computes the optimal global anchor and control graph offline and
prints a table and the tree (or, with ``--json``, one JSON document). Further subcommands run the
distributed team. Heavy imports happen inside each subcommand so that ``select`` on a small team
stays quick.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from coordinator.control_graph import ControlGraph
    from coordinator.teamfile import Team

__all__ = ["main"]

# Above this many vertices ``select`` reports only the candidates that can win, unless asked.
EVALUATE_ALL_MAX_VERTICES = 2000


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ctrlgraph",
        description="Optimal control graphs and shared coordinate frames for robot teams.",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    select = commands.add_parser(
        "select",
        help="compute the optimal global anchor and control graph of a team file (offline)",
        description="Compute the optimal global anchor and control graph of a team file.",
    )
    select.add_argument("team_file", metavar="TEAM_FILE", help="team file (.json or .toml)")
    select.add_argument(
        "--objective",
        default="error",
        help="error (default, metres), hops, or cost:<factor> (e.g. cost:latency_ms)",
    )
    select.add_argument(
        "--non-accumulating",
        action="store_true",
        help="the factor does not add up along chains (e.g. power): minimum arborescence",
    )
    select.add_argument("--criterion", choices=("mean", "max"), default="mean")
    select.add_argument(
        "--policy", default="neutral", help="neutral (default), averse[:alpha], seeking[:beta]"
    )
    select.add_argument(
        "--strategy",
        choices=("optimal", "min-id"),
        default="optimal",
        help="optimal (default) or min-id, the lowest-id baseline",
    )
    select.add_argument(
        "--candidates",
        choices=("auto", "all", "winners"),
        default="auto",
        help="report exact figures for every vertex (all), only those that can win (winners), "
        f"or all up to {EVALUATE_ALL_MAX_VERTICES} vertices (auto, default)",
    )
    select.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    from ctrlgraph.runtime_cli import add_runtime_commands
    from ctrlgraph.sim_cli import add_sim_command

    handlers = {"select": _select, **add_runtime_commands(commands), **add_sim_command(commands)}
    parser.set_defaults(handlers=handlers)
    return parser


def _format_number(value: float | None, unit: str) -> str:
    if value is None:
        return "inf"
    return f"{value:.0f}" if unit == "hops" and value == int(value) else f"{value:.4f}"


def _print_report(team: Team, control: ControlGraph) -> None:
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
    from coordinator.risk import PolicyError, RiskPolicy
    from coordinator.teamfile import TeamFileError, load_team_file

    try:
        objective = Objective.parse(args.objective, accumulating=not args.non_accumulating)
        policy = RiskPolicy.parse(args.policy)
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
        )
    except (TeamFileError, FoldError, PolicyError) as err:
        print(f"ctrlgraph select: error: {err}", file=sys.stderr)
        return 2
    validate_control_graph(control)
    if args.json:
        document: dict[str, Any] = {"team": team.name, **control.to_json()}
        json.dump(document, sys.stdout, indent=2, allow_nan=False)
        sys.stdout.write("\n")
    else:
        _print_report(team, control)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``ctrlgraph`` command line; returns the exit status."""
    parser = _build_parser()
    args = parser.parse_args(argv)
    return int(args.handlers[args.command](args))


if __name__ == "__main__":
    raise SystemExit(main())
