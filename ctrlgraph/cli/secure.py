"""``ctrlgraph secure init`` and ``ctrlgraph secure add-robot``: a team only its members can join.

The certificates and configs are made by :mod:`ctrlgraph.runtime.security`; docs/security.md
describes the design and what each file is for.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ctrlgraph.runtime.options import identifier, positive_int

__all__ = ["add_commands"]


def _fail(command: str, text: str, status: int = 2) -> int:
    print(f"ctrlgraph secure {command}: error: {text}", file=sys.stderr)
    return status


def _init(args: argparse.Namespace) -> int:
    from coordinator.teamfile import TeamFileError, load_team_file
    from ctrlgraph.runtime.security import SecurityError, init_team

    try:
        team = load_team_file(args.team_file)
    except TeamFileError as err:
        return _fail("init", str(err))
    observers = args.observer or ["observer"]
    robots = [robot.id for robot in team.graph.robots]
    out = Path(args.out)
    try:
        secure = init_team(
            out,
            args.team or team.name,
            robots,
            observers=observers,
            world=not args.no_world,
            reserve=args.reserve,
            hosts=["localhost", "127.0.0.1", *args.host],
            days=args.days,
        )
    except SecurityError as err:
        return _fail("init", str(err))
    except OSError as err:
        return _fail("init", f"--out {out}: {err.strerror or err}", 1)
    names = [p.name for p in secure.principals()]
    print(f"team {secure.team}: a CA and {len(names)} principals in {out}")
    print(f"  robots:    {', '.join(secure.robots)}")
    print(f"  observers: {', '.join(secure.observers)}")
    if secure.world:
        print("  world:     world (the simulated perception: never deploy it on a robot)")
    if secure.reserved:
        print(f"  reserved:  {', '.join(secure.reserved)} (admit later with secure add-robot)")
    print(
        "give each principal only its <name>.key, <name>.pem and <name>.json5 and ca.pem; "
        f"keep {out / 'ca.key'} offline"
    )
    return 0


def _add_robot(args: argparse.Namespace) -> int:
    from ctrlgraph.runtime.security import SecurityError, add_robot

    try:
        admission = add_robot(
            Path(args.dir),
            args.id,
            update_others=args.update_others,
            hosts=["localhost", "127.0.0.1", *args.host],
            days=args.days,
        )
    except SecurityError as err:
        return _fail("add-robot", str(err))
    except OSError as err:
        return _fail("add-robot", f"{args.dir}: {err.strerror or err}", 1)
    print(f"robot {args.id} admitted to team {admission.team.team}: {', '.join(admission.written)}")
    if admission.rewritten:
        print(
            f"rewrote {', '.join(admission.rewritten)} (their keys and certificates are "
            "unchanged): redeploy them and restart those processes"
        )
    else:
        print("no other file changed: the id was reserved in every principal's rules")
    return 0


def add_commands(commands: Any) -> None:
    """Register ``secure`` with its ``init`` and ``add-robot`` subcommands."""
    secure = commands.add_parser(
        "secure", help="make a team's certificates and Zenoh configs (mutual TLS and ACL)"
    )
    actions = secure.add_subparsers(dest="action", required=True, metavar="ACTION")

    init = actions.add_parser(
        "init", help="a team CA and, per robot and observer, a key, a certificate and a config"
    )
    init.add_argument("team_file", metavar="TEAM_FILE")
    init.add_argument("--out", required=True, metavar="DIR", help="the new team directory")
    init.add_argument("--team", default=None, type=identifier, help="override the file's name")
    init.add_argument(
        "--observer",
        action="append",
        type=identifier,
        default=[],
        metavar="NAME",
        help="a read-only principal (repeatable; default: one named 'observer')",
    )
    init.add_argument(
        "--reserve",
        action="append",
        type=identifier,
        default=[],
        metavar="ID",
        help="a robot id admitted in every rule now, its certificate made later by add-robot "
        "(repeatable)",
    )
    init.add_argument(
        "--no-world",
        action="store_true",
        help="no 'world' principal (the simulator's perception, needed by up without --no-world)",
    )
    init.add_argument(
        "--host",
        action="append",
        default=[],
        metavar="NAME",
        help="also name this host or address in the certificates (repeatable)",
    )
    init.add_argument("--days", type=positive_int, default=825, help="certificate lifetime")
    init.set_defaults(handler=_init)

    add = actions.add_parser("add-robot", help="admit a robot to a team directory")
    add.add_argument("dir", metavar="DIR")
    add.add_argument("id", metavar="ID", type=identifier)
    add.add_argument(
        "--update-others",
        action="store_true",
        help="for an id not reserved at init: also rewrite every other principal's config",
    )
    add.add_argument("--host", action="append", default=[], metavar="NAME")
    add.add_argument("--days", type=positive_int, default=825, help="certificate lifetime")
    add.set_defaults(handler=_add_robot)
