"""What the sans-IO cores ask their runtime to do."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Command", "LogLine", "Publish"]


@dataclass(frozen=True)
class Publish:
    """Put ``payload`` on ``key``."""

    key: str
    payload: bytes

    @property
    def kind(self) -> str:
        """The topic of the key: ``pose``, ``edges``, ... or ``control_graph``."""
        parts = self.key.split("/")
        return "control_graph" if len(parts) == 4 and parts[2] == "control_graph" else parts[-1]


@dataclass(frozen=True)
class LogLine:
    """Something worth a log line (the runtime adds the robot id)."""

    level: str
    text: str


Command = Publish | LogLine
