"""What the sans-IO cores ask their runtime to do, and the election rule every peer applies."""

from __future__ import annotations

from dataclasses import dataclass

from protocol.ids import natural_key

__all__ = ["Command", "LogLine", "Publish", "elected_coordinator"]


@dataclass(frozen=True)
class Publish:
    """Put ``payload`` on ``key``."""

    key: str
    payload: bytes

    @property
    def kind(self) -> str:
        """The last chunk of the key (``pose``, ``edges``, ``control_graph`` ...)."""
        return self.key.rsplit("/", 1)[-1]


@dataclass(frozen=True)
class LogLine:
    """Something worth a log line (the runtime adds the robot id)."""

    level: str
    text: str


Command = Publish | LogLine


def elected_coordinator(live: frozenset[str] | set[str]) -> str | None:
    """The live candidate with the lowest id in natural order (``None`` if there is none)."""
    return min(live, key=natural_key) if live else None
