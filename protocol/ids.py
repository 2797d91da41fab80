"""The one ordering of ids that every peer uses to break ties (natural order).

Digit runs compare as numbers, so ``"2" < "10"`` and ``"r2" < "r10"``; ids that are equal as
numbers (``"7"`` and ``"07"``) fall back to plain text order, so the order is total and the same
on every peer.

>>> sorted(["10", "9", "r10", "r9", "a"], key=natural_key)
['9', '10', 'a', 'r9', 'r10']
"""

from __future__ import annotations

import re
from collections.abc import Iterable

__all__ = ["natural_key", "natural_sorted"]

_RUNS = re.compile(r"(\d+)")


def natural_key(identifier: str) -> tuple[tuple[tuple[int, int, str], ...], str]:
    """Sort key for :func:`sorted`: numeric where the id has digits, text elsewhere."""
    parts: list[tuple[int, int, str]] = []
    for k, run in enumerate(_RUNS.split(identifier)):
        if not run:
            continue
        # Odd positions of re.split with a capturing group are the digit runs.
        parts.append((0, int(run), "") if k % 2 else (1, 0, run))
    return tuple(parts), identifier


def natural_sorted(identifiers: Iterable[str]) -> list[str]:
    """The ids in natural order."""
    return sorted(identifiers, key=natural_key)
