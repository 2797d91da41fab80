"""Events both sans-IO cores understand (agent and coordinator get the very same objects)."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["CoordinatorsChanged", "RobotsChanged", "Tick"]


@dataclass(frozen=True)
class Tick:
    """Time passes (the runtime sends this periodically, and when a core asked to be woken)."""

    now: float


@dataclass(frozen=True)
class RobotsChanged:
    """The set of robots whose liveliness tokens are alive."""

    live: frozenset[str]
    now: float


@dataclass(frozen=True)
class CoordinatorsChanged:
    """The set of live coordinator candidates."""

    live: frozenset[str]
    now: float
