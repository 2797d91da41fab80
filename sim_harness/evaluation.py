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
    rms_error_m: float | None = None
    """Root mean square of the errors: what a covariance's ``sqrt(trace)`` predicts."""
    fused_fraction: float | None = None
    """Of the aligned samples, those whose pose says ``estimator: fused``."""

    def to_json(self) -> dict[str, Any]:  # noqa: D102
        return {
            "mean_error_m": self.mean_error_m,
            "std_m": self.std_m,
            "rms_error_m": self.rms_error_m,
            "n": self.n,
            "unaligned": self.unaligned,
            "hops": self.hops,
            "fused_fraction": self.fused_fraction,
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
    fused: Counter[str] = field(default_factory=Counter)  # aligned samples that were fused

    def aligned(
        self,
        robot: str,
        error_m: float,
        hops: int,
        t: float,
        parent: str | None,
        *,
        fused: bool = False,
    ) -> None:
        """An aligned estimate with this error (``fused``: from the fused estimator)."""
        self.errors[robot].append(error_m)
        if fused:
            self.fused[robot] += 1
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
        rms = math.sqrt(statistics.fmean(v * v for v in values))
        return RobotStats(
            statistics.fmean(values),
            std,
            len(values),
            self.unaligned[robot],
            hops,
            rms,
            self.fused[robot] / len(values),
        )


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


def compare(
    robots: Iterable[str],
    logs: Mapping[str, ErrorLog],
    *,
    baseline: str | None = None,
    treatment: str | None = None,
) -> dict[str, dict[str, Any]]:
    """Per robot: each setting's :class:`RobotStats` and the p-value ``treatment < baseline``.

    Without ``baseline`` and ``treatment``: optimal < min-id, when both were run.
    """
    if baseline is None and treatment is None and "optimal" in logs and "min_id" in logs:
        baseline, treatment = "min_id", "optimal"
    out: dict[str, dict[str, Any]] = {}
    for robot in robots:
        entry: dict[str, Any] = {key: log.stats(robot).to_json() for key, log in logs.items()}
        if baseline in logs and treatment in logs:
            assert baseline is not None and treatment is not None
            entry["p_value"] = welch_one_tailed(
                logs[treatment].errors.get(robot, []), logs[baseline].errors.get(robot, [])
            )
        out[robot] = entry
    return out
