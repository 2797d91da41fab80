"""Every Zenoh key expression of the ctrlgraph wire contract is built here, and nowhere else.

Team names and robot ids become single key *chunks* (the text between two ``/``), so they are
validated with :func:`validate_chunk`: non-empty, no ``/``, no wildcard or reserved characters
(``*``, ``$``, ``?``, ``#``), not starting with ``@`` (Zenoh's admin and verbatim space) and no
white space or control characters.

>>> robot_key("demo", "7", "edges")
'ctrlgraph/demo/robot/7/edges'
"""

from __future__ import annotations

import re

__all__ = [
    "PREFIX",
    "ROBOT_TOPICS",
    "InvalidChunkError",
    "alive_coordinator_key",
    "alive_coordinator_wildcard",
    "alive_robot_key",
    "alive_robot_wildcard",
    "control_graph_key",
    "control_graph_wildcard",
    "is_valid_chunk",
    "parse_alive_key",
    "parse_control_graph_key",
    "parse_robot_key",
    "robot_key",
    "robot_wildcard",
    "team_wildcard",
    "validate_chunk",
]

PREFIX = "ctrlgraph"
ROBOT_TOPICS: tuple[str, ...] = ("detections", "edges", "pose", "measurements")

_FORBIDDEN = re.compile(r"[/*$?#\s\x00-\x1f\x7f]")


class InvalidChunkError(ValueError):
    """A team name or id cannot be used as a single Zenoh key chunk."""


def is_valid_chunk(text: str) -> bool:
    """Whether ``text`` can stand as one chunk of a Zenoh key expression."""
    return bool(text) and not text.startswith("@") and _FORBIDDEN.search(text) is None


def validate_chunk(text: object, what: str = "id") -> str:
    """Return ``text`` if it is a valid key chunk, else raise :class:`InvalidChunkError`."""
    if not isinstance(text, str):
        raise InvalidChunkError(f"{what} must be a string, got {text!r}")
    if not is_valid_chunk(text):
        raise InvalidChunkError(
            f"{what} {text!r} is not a valid Zenoh key chunk "
            "(non-empty; no '/', '*', '$', '?', '#', white space; must not start with '@')"
        )
    return text


def robot_key(team: str, robot_id: str, topic: str) -> str:
    """``ctrlgraph/<team>/robot/<id>/<topic>`` for topic in :data:`ROBOT_TOPICS`."""
    if topic not in ROBOT_TOPICS:
        raise ValueError(f"unknown robot topic {topic!r}")
    return f"{PREFIX}/{validate_chunk(team, 'team')}/robot/{validate_chunk(robot_id)}/{topic}"


def robot_wildcard(team: str, topic: str) -> str:
    """``ctrlgraph/<team>/robot/*/<topic>``: one subscriber for the whole team."""
    if topic not in ROBOT_TOPICS:
        raise ValueError(f"unknown robot topic {topic!r}")
    return f"{PREFIX}/{validate_chunk(team, 'team')}/robot/*/{topic}"


def team_wildcard(team: str) -> str:
    """``ctrlgraph/<team>/**``: everything a team says (for observers and recorders)."""
    return f"{PREFIX}/{validate_chunk(team, 'team')}/**"


def control_graph_key(team: str, coordinator_id: str) -> str:
    """``ctrlgraph/<team>/control_graph/<id>``: one coordinator's announcements (and queryable).

    Each candidate announces on its own key, so that access control can let a robot announce
    only as itself (docs/security.md); followers take a graph only from the key of the id it
    names, and only while that id is elected.
    """
    return f"{PREFIX}/{validate_chunk(team, 'team')}/control_graph/{validate_chunk(coordinator_id)}"


def control_graph_wildcard(team: str) -> str:
    """``ctrlgraph/<team>/control_graph/*``: every coordinator's announcements."""
    return f"{PREFIX}/{validate_chunk(team, 'team')}/control_graph/*"


def parse_control_graph_key(team: str, key: str) -> str | None:
    """The coordinator id of a control graph key of this team, else ``None``.

    >>> parse_control_graph_key("demo", "ctrlgraph/demo/control_graph/1")
    '1'
    """
    parts = key.split("/")
    if (
        len(parts) == 4
        and parts[0] == PREFIX
        and parts[1] == team
        and parts[2] == "control_graph"
        and is_valid_chunk(parts[3])
    ):
        return parts[3]
    return None


def alive_robot_key(team: str, robot_id: str) -> str:
    """Liveliness token of a robot's agent."""
    return f"{PREFIX}/{validate_chunk(team, 'team')}/alive/robot/{validate_chunk(robot_id)}"


def alive_coordinator_key(team: str, candidate_id: str) -> str:
    """Liveliness token of a coordinator candidate."""
    return (
        f"{PREFIX}/{validate_chunk(team, 'team')}/alive/coordinator/{validate_chunk(candidate_id)}"
    )


def alive_robot_wildcard(team: str) -> str:
    """``ctrlgraph/<team>/alive/robot/*``: every robot's liveliness token."""
    return f"{PREFIX}/{validate_chunk(team, 'team')}/alive/robot/*"


def alive_coordinator_wildcard(team: str) -> str:
    """``ctrlgraph/<team>/alive/coordinator/*``: every coordinator candidate's token."""
    return f"{PREFIX}/{validate_chunk(team, 'team')}/alive/coordinator/*"


def parse_alive_key(team: str, key: str) -> tuple[str, str] | None:
    """``(role, id)`` of a liveliness token of this team (role ``robot`` or ``coordinator``).

    >>> parse_alive_key("demo", "ctrlgraph/demo/alive/robot/7")
    ('robot', '7')
    """
    parts = key.split("/")
    if (
        len(parts) == 5
        and parts[0] == PREFIX
        and parts[1] == team
        and parts[2] == "alive"
        and parts[3] in ("robot", "coordinator")
        and is_valid_chunk(parts[4])
    ):
        return parts[3], parts[4]
    return None


def parse_robot_key(team: str, key: str) -> tuple[str, str] | None:
    """``(robot_id, topic)`` for a key of this team's robot space, else ``None``."""
    parts = key.split("/")
    if (
        len(parts) == 5
        and parts[0] == PREFIX
        and parts[1] == team
        and parts[2] == "robot"
        and parts[4] in ROBOT_TOPICS
        and is_valid_chunk(parts[3])
    ):
        return parts[3], parts[4]
    return None
