"""The thesis's Table 4, measured: per-robot position error against ground truth (pure).

Every pose a robot publishes while ``aligned`` is one sample: the distance between its estimate
and its true position in the same frame (origin at that frame's anchor, compass axes), at the
estimate's own (simulated) time. A pose that is ``waiting`` or ``stale`` is counted as an
*unaligned* sample, never as an error of zero. Comparisons use a one-tailed Welch t-test
(H1: the optimal anchor's mean error is smaller), as the thesis did.
"""

from __future__ import annotations

import math
import statistics
from collections import Counter, defaultdict
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

__all__ = ["ErrorLog", "RobotStats", "compare", "welch_one_tailed"]


@dataclass(frozen=True)
class RobotStats:
    """Error summary of one robot under one anchor strategy."""

    mean_error_m: float | None
    std_m: float | None
    n: int
    unaligned: int
    hops: int | None

    def to_json(self) -> dict[str, Any]:  # noqa: D102
        return {
            "mean_error_m": self.mean_error_m,
            "std_m": self.std_m,
            "n": self.n,
            "unaligned": self.unaligned,
            "hops": self.hops,
        }


@dataclass
class ErrorLog:
    """Samples of one strategy over all its trials."""

    errors: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))
    unaligned: Counter[str] = field(default_factory=Counter)
    hops: dict[str, Counter[int]] = field(default_factory=lambda: defaultdict(Counter))
    series: dict[str, list[tuple[float, float | None, str | None]]] = field(
        default_factory=lambda: defaultdict(list)
    )
    anchors: Counter[str] = field(default_factory=Counter)
    lags_s: list[float] = field(default_factory=list)  # simulated age of each sampled estimate

    def aligned(self, robot: str, error_m: float, hops: int, t: float, parent: str | None) -> None:
        """An aligned estimate with this error."""
        self.errors[robot].append(error_m)
        self.hops[robot][hops] += 1
        self.series[robot].append((t, error_m, parent if parent is not None else "(anchor)"))

    def not_aligned(self, robot: str, t: float) -> None:
        """An estimate that was waiting or stale."""
        self.unaligned[robot] += 1
        self.series[robot].append((t, None, None))

    def stats(self, robot: str) -> RobotStats:
        """Mean, standard deviation and counts for one robot."""
        values = self.errors.get(robot, [])
        hops = self.hops[robot].most_common(1)[0][0] if self.hops.get(robot) else None
        if not values:
            return RobotStats(None, None, 0, self.unaligned[robot], hops)
        std = statistics.stdev(values) if len(values) > 1 else 0.0
        return RobotStats(statistics.fmean(values), std, len(values), self.unaligned[robot], hops)


def welch_one_tailed(treatment: Iterable[float], control: Iterable[float]) -> float | None:
    """p-value of a one-tailed Welch t-test that ``treatment`` has the smaller mean."""
    a, b = list(treatment), list(control)
    if len(a) < 2 or len(b) < 2:
        return None
    if statistics.pvariance(a) == 0.0 and statistics.pvariance(b) == 0.0:
        return 0.0 if statistics.fmean(a) < statistics.fmean(b) else 1.0
    from scipy.stats import ttest_ind

    result = ttest_ind(a, b, equal_var=False, alternative="less")
    p = float(result.pvalue)
    return None if math.isnan(p) else p


def compare(robots: Iterable[str], logs: Mapping[str, ErrorLog]) -> dict[str, dict[str, Any]]:
    """Per robot: each strategy's :class:`RobotStats` and the p-value optimal < min-id."""
    out: dict[str, dict[str, Any]] = {}
    for robot in robots:
        entry: dict[str, Any] = {key: log.stats(robot).to_json() for key, log in logs.items()}
        if "optimal" in logs and "min_id" in logs:
            entry["p_value"] = welch_one_tailed(
                logs["optimal"].errors.get(robot, []), logs["min_id"].errors.get(robot, [])
            )
        out[robot] = entry
    return out
