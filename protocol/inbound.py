"""The one rule for reading a payload off a key: decode, then check the key and body agree.

Every receiver (agent and coordinator nodes, observers, bridges) goes through
:func:`decode_on_key`, so a message published on robot 2's key that claims to come from robot 3
is rejected the same way everywhere. :func:`fault_kind` names the kind of a rejection for
logging and counting: the text before the first ``:`` of the error, which never contains an
attacker-chosen value.
"""

from __future__ import annotations

from protocol import keys
from protocol.messages import ControlGraphMessage, Message, RemoteProtocolError, decode

__all__ = ["decode_on_key", "fault_kind"]

_MAX_FAULT_KIND = 48


def decode_on_key(team: str, key: str, payload: bytes, expected: str) -> Message:
    """Decode ``payload`` received on ``key`` as an ``expected`` message of ``team``.

    Raises
    ------
    RemoteProtocolError
        The payload is not a valid ``expected`` message, its robot differs from the key's, or a
        control graph's coordinator differs from the id of the key it came on.
    """
    message = decode(payload, expected=expected)
    if isinstance(message, ControlGraphMessage):
        if keys.parse_control_graph_key(team, key) != message.coordinator:
            raise RemoteProtocolError(
                "control_graph.coordinator: body coordinator differs from the key's id"
            )
        return message
    parsed = keys.parse_robot_key(team, key)
    robot = getattr(message, "robot", None)
    # (A put on a key expression that names no one robot, e.g. robot/*/pose, speaks for none.)
    if robot is not None and (parsed is None or parsed[0] != robot):
        raise RemoteProtocolError(f"{expected}.robot: body robot differs from the key's robot")
    return message


def fault_kind(error: Exception) -> str:
    """A short, bounded name for the kind of fault (for once-per-kind logging and counters)."""
    return str(error).split(":", 1)[0][:_MAX_FAULT_KIND]
