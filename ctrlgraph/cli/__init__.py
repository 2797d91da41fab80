"""The ``ctrlgraph`` command line: one parser, one module per family of subcommands.

- :mod:`ctrlgraph.cli.select` -- ``select``: the control graph of a team file, offline;
- :mod:`ctrlgraph.cli.team` -- ``agent``, ``coordinator``, ``up``, ``watch``: a live team;
- :mod:`ctrlgraph.cli.sim` -- ``sim``: the thesis's experiments with a real simulated team;
- :mod:`ctrlgraph.cli.secure` -- ``secure``: a team's certificates and Zenoh configs.

Options shared by several commands are defined once, in :mod:`ctrlgraph.runtime.options`.
Every handler returns an exit status; a careless command line gets one clear line on stderr and
status 2, never a traceback, and a closed output pipe (``ctrlgraph select ... | head -1``) ends
the command quietly.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

__all__ = ["FAMILIES", "build_parser", "main"]

# Subcommand -> the module that defines it. Running one command imports only its module, so
# ``ctrlgraph select`` never pays for the runtime's imports; help lists them all.
FAMILIES = {
    "select": "ctrlgraph.cli.select",
    "agent": "ctrlgraph.cli.team",
    "coordinator": "ctrlgraph.cli.team",
    "up": "ctrlgraph.cli.team",
    "watch": "ctrlgraph.cli.team",
    "sim": "ctrlgraph.cli.sim",
    "ros2": "ctrlgraph.cli.ros2",
    "secure": "ctrlgraph.cli.secure",
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``ctrlgraph`` parser: every subcommand, or only ``command``'s family if it is one."""
    parser = argparse.ArgumentParser(
        prog="ctrlgraph",
        description="Optimal control graphs and shared coordinate frames for robot teams.",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    wanted = [FAMILIES[command]] if command in FAMILIES else list(dict.fromkeys(FAMILIES.values()))
    for name in wanted:
        importlib.import_module(name).add_commands(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``ctrlgraph`` command line; returns the exit status."""
    words = list(sys.argv[1:] if argv is None else argv)
    args = build_parser(words[0] if words else None).parse_args(words)
    try:
        status = int(args.handler(args))
        sys.stdout.flush()
    except BrokenPipeError:
        # The reader went away (``| head``): stop quietly, and keep Python's final flush quiet.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except KeyboardInterrupt:
        return 130
    return status
