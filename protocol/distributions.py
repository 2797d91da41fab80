"""Probability distributions of edge costs and errors (thesis section 3.1).

A monitoring edge carries, per cost factor and per error component, a distribution that is either
parametric (``constant``, ``uniform``, ``normal``) or explicit (``empirical``: a list of samples).
Each distribution knows its mean, its quantile function, the smallest value it can take and how
to sample itself with an injected ``numpy.random.Generator``.

The wire/file form is a plain map with a ``dist`` tag, for example
``{"dist": "normal", "mean": 0.03, "std": 0.01}``; :func:`from_dict` validates it and
:meth:`Distribution.to_dict` writes it back.

Every parameter read by :func:`from_dict` is finite and bounded, because it may come from a
peer: ``|value| <= MAX_ABS_PARAMETER`` (values, bounds, means, samples), ``0 <= std <=
MAX_ABS_PARAMETER``, and an empirical distribution holds 1 to :data:`MAX_SAMPLES` samples. Sums
of up to a few thousand such terms, their squares and the numeric quantiles of
:func:`sum_quantile` then stay finite, and the discrete convolution of two empirical components
is at most ``MAX_SAMPLES ** 2`` points.

The distributions are frozen :class:`msgspec.Struct` records tagged by ``dist``, their fields
constrained by the same bounds, so that a message decoder
(:mod:`protocol.messages`) can validate and build them from msgpack in one pass in C -- a
coordinator decodes some 40,000 of them a second (1000 robots' edges heartbeats). Building one
in code checks only what :func:`from_dict` checks beyond the bounds (``std >= 0``, ``low <=
high``, at least one sample), as before.

>>> d = from_dict({"dist": "uniform", "low": 20, "high": 30})
>>> d.mean(), d.quantile(0.5)
(25.0, 25.0)
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from statistics import NormalDist
from typing import Annotated, Any, ClassVar, TypeAlias

import msgspec
import numpy as np
import numpy.typing as npt

__all__ = [
    "DISTRIBUTION_KINDS",
    "MAX_ABS_PARAMETER",
    "MAX_SAMPLES",
    "Constant",
    "Distribution",
    "DistributionError",
    "Empirical",
    "Normal",
    "Uniform",
    "from_dict",
    "short_repr",
    "sum_mean",
    "sum_quantile",
]

FloatArray: TypeAlias = npt.NDArray[np.float64]

_STANDARD_NORMAL = NormalDist()

# Resolution of the numeric quantile of a sum of non-normal components: each continuous
# component is represented by this many equally likely quantile midpoints, and an exact discrete
# convolution is re-binned to at most ``_MAX_SUPPORT`` points.
_DISCRETE_POINTS = 512
_MAX_SUPPORT = 4096

MAX_ABS_PARAMETER = 1e6
"""Largest magnitude of any parameter read by :func:`from_dict` (metres for errors, the
factor's unit for costs): a kilometre-scale error, or 16 minutes of latency in ms, is already
far beyond any real sensor, and a million keeps every sum, square and quantile finite."""

MAX_SAMPLES = 1024
"""Most samples of an ``empirical`` distribution: 0.1 % quantile resolution, and the exact
convolution of two of them (:func:`sum_quantile`) stays at a million points."""

_SHOWN_CHARS = 40


def short_repr(value: Any, limit: int = _SHOWN_CHARS) -> str:
    """A bounded description of ``value`` for error texts: a repr of at most ``limit`` characters.

    Values from a peer end up in log lines, so they are never echoed in full: strings and bytes
    are cut, huge integers are described by their size, containers by their type only.
    """
    if isinstance(value, str | bytes):
        text = repr(value[: limit + 1])
    elif isinstance(value, bool) or value is None or isinstance(value, float):
        text = repr(value)
    elif isinstance(value, int):
        text = str(value) if abs(value) < 10**limit else f"<{value.bit_length()}-bit integer>"
    else:
        text = f"<{type(value).__name__}>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


class DistributionError(ValueError):
    """A distribution description is invalid; the message names the offending field."""


def _bounded(value: Any, field: str) -> float:
    """A finite number with ``|value| <= MAX_ABS_PARAMETER`` (ints compared exactly)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise DistributionError(f"{field} must be a number, got {short_repr(value)}")
    if isinstance(value, float) and not math.isfinite(value):
        raise DistributionError(f"{field} must be finite, got {short_repr(value)}")
    # A Python int is compared before float(): float(10**400) would raise OverflowError.
    if not -MAX_ABS_PARAMETER <= value <= MAX_ABS_PARAMETER:
        raise DistributionError(
            f"{field} must be within [{-MAX_ABS_PARAMETER:g}, {MAX_ABS_PARAMETER:g}], "
            f"got {short_repr(value)}"
        )
    return float(value)


def _check_alpha(alpha: float) -> None:
    if not 0.0 <= alpha <= 1.0 or math.isnan(alpha):
        raise ValueError(f"quantile level must be in [0, 1], got {alpha!r}")


_Parameter: TypeAlias = Annotated[float, msgspec.Meta(ge=-MAX_ABS_PARAMETER, le=MAX_ABS_PARAMETER)]
"""A parameter as :func:`from_dict` bounds it (enforced by msgspec when decoding only)."""
_Spread: TypeAlias = Annotated[float, msgspec.Meta(ge=0.0, le=MAX_ABS_PARAMETER)]


class Distribution(
    msgspec.Struct, frozen=True, tag_field="dist", forbid_unknown_fields=True, gc=False
):
    """Base class of all distributions; subclasses are frozen and hashable.

    Records of floats only (``gc=False``: they cannot be part of a reference cycle). Their
    msgspec form is the wire/file form: ``{"dist": <kind>, <fields>}``, nothing else.
    """

    kind: ClassVar[str] = ""

    def mean(self) -> float:
        """Expected value."""
        raise NotImplementedError

    def std(self) -> float:
        """Standard deviation."""
        raise NotImplementedError

    def quantile(self, alpha: float) -> float:
        """Smallest ``x`` with ``P(X <= x) >= alpha`` (exact for every kind)."""
        raise NotImplementedError

    def support_min(self) -> float:
        """Smallest value the variable can take (``-inf`` for a normal with ``std > 0``)."""
        raise NotImplementedError

    def sample(self, rng: np.random.Generator, size: int) -> FloatArray:
        """Draw ``size`` independent samples with the given generator."""
        raise NotImplementedError

    def to_dict(self) -> dict[str, Any]:
        """The wire/file form, accepted back by :func:`from_dict`."""
        raise NotImplementedError

    def _discrete(self) -> tuple[FloatArray, FloatArray]:
        """Support points and probabilities of a discrete approximation (for sums)."""
        levels = (np.arange(_DISCRETE_POINTS, dtype=np.float64) + 0.5) / _DISCRETE_POINTS
        points = np.array([self.quantile(float(a)) for a in levels], dtype=np.float64)
        return points, np.full(_DISCRETE_POINTS, 1.0 / _DISCRETE_POINTS)


class Constant(Distribution, frozen=True, tag="constant"):
    """A deterministic value."""

    value: _Parameter
    kind: ClassVar[str] = "constant"

    def mean(self) -> float:  # noqa: D102
        return self.value

    def std(self) -> float:  # noqa: D102
        return 0.0

    def quantile(self, alpha: float) -> float:  # noqa: D102
        _check_alpha(alpha)
        return self.value

    def support_min(self) -> float:  # noqa: D102
        return self.value

    def sample(self, rng: np.random.Generator, size: int) -> FloatArray:  # noqa: D102
        return np.full(size, self.value, dtype=np.float64)

    def to_dict(self) -> dict[str, Any]:  # noqa: D102
        return {"dist": self.kind, "value": self.value}

    def _discrete(self) -> tuple[FloatArray, FloatArray]:
        return np.array([self.value]), np.array([1.0])


class Uniform(Distribution, frozen=True, tag="uniform"):
    """Uniform on ``[low, high]`` (thesis example: perception latency ``U(20, 30)`` ms)."""

    low: _Parameter
    high: _Parameter
    kind: ClassVar[str] = "uniform"

    def __post_init__(self) -> None:
        if self.low > self.high:
            raise DistributionError(f"low must be <= high, got low={self.low}, high={self.high}")

    def mean(self) -> float:  # noqa: D102
        return 0.5 * (self.low + self.high)

    def std(self) -> float:  # noqa: D102
        return (self.high - self.low) / math.sqrt(12.0)

    def quantile(self, alpha: float) -> float:  # noqa: D102
        _check_alpha(alpha)
        return self.low + alpha * (self.high - self.low)

    def support_min(self) -> float:  # noqa: D102
        return self.low

    def sample(self, rng: np.random.Generator, size: int) -> FloatArray:  # noqa: D102
        return rng.uniform(self.low, self.high, size)

    def to_dict(self) -> dict[str, Any]:  # noqa: D102
        return {"dist": self.kind, "low": self.low, "high": self.high}


class Normal(Distribution, frozen=True, tag="normal"):
    """Normal ``N(mean, std**2)``; ``std == 0`` is allowed and behaves as a constant."""

    mu: _Parameter = msgspec.field(name="mean")
    sigma: _Spread = msgspec.field(name="std")
    kind: ClassVar[str] = "normal"

    def __post_init__(self) -> None:
        if self.sigma < 0:
            raise DistributionError(f"std must be >= 0, got {self.sigma}")

    def mean(self) -> float:  # noqa: D102
        return self.mu

    def std(self) -> float:  # noqa: D102
        return self.sigma

    def quantile(self, alpha: float) -> float:  # noqa: D102
        _check_alpha(alpha)
        if self.sigma == 0.0:
            return self.mu
        if alpha in (0.0, 1.0):
            return -math.inf if alpha == 0.0 else math.inf
        return self.mu + self.sigma * _STANDARD_NORMAL.inv_cdf(alpha)

    def support_min(self) -> float:  # noqa: D102
        return self.mu if self.sigma == 0.0 else -math.inf

    def sample(self, rng: np.random.Generator, size: int) -> FloatArray:  # noqa: D102
        return rng.normal(self.mu, self.sigma, size)

    def to_dict(self) -> dict[str, Any]:  # noqa: D102
        return {"dist": self.kind, "mean": self.mu, "std": self.sigma}


class Empirical(Distribution, frozen=True, tag="empirical"):
    """Explicit distribution: equally likely samples (for example from calibration runs)."""

    samples: Annotated[tuple[_Parameter, ...], msgspec.Meta(min_length=1, max_length=MAX_SAMPLES)]
    kind: ClassVar[str] = "empirical"

    def __post_init__(self) -> None:
        if not self.samples:
            raise DistributionError("samples must hold at least one number")

    def _sorted(self) -> FloatArray:
        return np.sort(np.asarray(self.samples, dtype=np.float64))

    def mean(self) -> float:  # noqa: D102
        return float(np.mean(self.samples))

    def std(self) -> float:  # noqa: D102
        return float(np.std(self.samples))

    def quantile(self, alpha: float) -> float:  # noqa: D102
        _check_alpha(alpha)
        ordered = self._sorted()
        # Inverse of the empirical CDF: the smallest sample x with F(x) >= alpha.
        index = max(0, math.ceil(alpha * len(ordered) - 1e-12) - 1)
        return float(ordered[min(index, len(ordered) - 1)])

    def support_min(self) -> float:  # noqa: D102
        return float(min(self.samples))

    def sample(self, rng: np.random.Generator, size: int) -> FloatArray:  # noqa: D102
        return rng.choice(np.asarray(self.samples, dtype=np.float64), size=size, replace=True)

    def to_dict(self) -> dict[str, Any]:  # noqa: D102
        return {"dist": self.kind, "samples": list(self.samples)}

    def _discrete(self) -> tuple[FloatArray, FloatArray]:
        points, counts = np.unique(np.asarray(self.samples, dtype=np.float64), return_counts=True)
        return points, counts / counts.sum()


DISTRIBUTION_KINDS: tuple[str, ...] = ("constant", "uniform", "normal", "empirical")

_FIELDS: dict[str, tuple[str, ...]] = {
    "constant": ("value",),
    "uniform": ("low", "high"),
    "normal": ("mean", "std"),
    "empirical": ("samples",),
}


def from_dict(data: Any) -> Distribution:
    """Validate and build a distribution from its wire/file form.

    Raises
    ------
    DistributionError
        With a message naming the offending field (unknown ``dist``, missing or extra field,
        non-finite or out-of-range number, ``std < 0``, ``low > high``, no samples or more
        than :data:`MAX_SAMPLES`). Nothing else is raised, whatever ``data`` is.
    """
    if not isinstance(data, Mapping):
        raise DistributionError(
            f"a distribution must be a map with a 'dist' field, got {short_repr(data)}"
        )
    kind = data.get("dist")
    if not isinstance(kind, str) or kind not in _FIELDS:
        raise DistributionError(
            f"dist: unknown distribution {short_repr(kind)} "
            f"(expected one of {', '.join(DISTRIBUTION_KINDS)})"
        )
    expected = _FIELDS[kind]
    missing = [name for name in expected if name not in data]
    if missing:
        raise DistributionError(f"{kind}: missing field {missing[0]!r}")
    # Keys may be str or bytes (msgpack): order them by repr, never compare across types.
    extra = sorted((key for key in data if key not in expected and key != "dist"), key=repr)
    if extra:
        raise DistributionError(f"{kind}: unexpected field {short_repr(extra[0])}")
    if kind == "constant":
        return Constant(_bounded(data["value"], "value"))
    if kind == "uniform":
        return Uniform(_bounded(data["low"], "low"), _bounded(data["high"], "high"))
    if kind == "normal":
        return Normal(_bounded(data["mean"], "mean"), _bounded(data["std"], "std"))
    raw = data["samples"]
    if isinstance(raw, str | bytes) or not isinstance(raw, Sequence):
        raise DistributionError(f"samples must be a list of numbers, got {short_repr(raw)}")
    if len(raw) > MAX_SAMPLES:
        raise DistributionError(f"samples: at most {MAX_SAMPLES} samples, got {len(raw)}")
    fast = _plain_samples(raw)
    if fast is not None:
        return Empirical(fast)
    return Empirical(tuple(_bounded(v, f"samples[{k}]") for k, v in enumerate(raw)))


_PLAIN_NUMBERS: frozenset[type] = frozenset({float, int})


def _plain_samples(raw: Sequence[Any]) -> tuple[float, ...] | None:
    """``raw`` as floats if every sample is a plain in-range number (vectorised), else ``None``.

    A payload can hold a couple of million samples; checking them one call at a time costs
    seconds. Anything unusual returns ``None`` and gets the per-sample check and its message.
    """
    if not raw or not set(map(type, raw)) <= _PLAIN_NUMBERS:  # exact types: no bool, no str
        return None
    try:
        values = np.array(raw, dtype=np.float64)
    except (OverflowError, ValueError, TypeError):
        return None
    # NaN and infinities fail the comparison too.
    if not bool(np.all(np.abs(values) <= MAX_ABS_PARAMETER)):
        return None
    return tuple(values.tolist())


def sum_mean(components: Sequence[Distribution]) -> float:
    """Mean of a sum of independent components (the risk-neutral folded weight)."""
    return math.fsum(c.mean() for c in components)


def sum_quantile(components: Sequence[Distribution], alpha: float) -> float:
    """``alpha``-quantile of the sum of independent components.

    Exact when every component is normal or constant (the sum is normal) and when there is a
    single component. Otherwise numeric: uniform and empirical parts are convolved as discrete
    distributions (uniforms by 512 quantile midpoints), the normal part is kept exact as a
    Gaussian mixture, and the CDF is inverted by bisection. The result is deterministic.
    """
    _check_alpha(alpha)
    if not components:
        return 0.0
    if len(components) == 1:
        return components[0].quantile(alpha)
    normals = [c for c in components if isinstance(c, Normal | Constant)]
    others = [c for c in components if not isinstance(c, Normal | Constant)]
    mu = math.fsum(c.mean() for c in normals)
    sigma = math.sqrt(math.fsum(c.std() ** 2 for c in normals))
    if not others:
        return Normal(mu, sigma).quantile(alpha)
    points, probs = others[0]._discrete()
    for component in others[1:]:
        more_points, more_probs = component._discrete()
        points = np.add.outer(points, more_points).ravel()
        probs = np.multiply.outer(probs, more_probs).ravel()
        points, probs = _rebin(points, probs)
    points = points + mu
    order = np.argsort(points, kind="stable")
    points, probs = points[order], probs[order]
    cumulative = np.cumsum(probs)
    if sigma == 0.0:
        index = int(np.searchsorted(cumulative, alpha - 1e-12, side="left"))
        return float(points[min(index, len(points) - 1)])
    if alpha in (0.0, 1.0):
        return -math.inf if alpha == 0.0 else math.inf
    from scipy.special import ndtr  # only the mixed numeric path needs it

    def cdf(x: float) -> float:
        return float(np.dot(probs, ndtr((x - points) / sigma)))

    spread = 10.0 * sigma
    low, high = float(points[0]) - spread, float(points[-1]) + spread
    for _ in range(200):
        middle = 0.5 * (low + high)
        if cdf(middle) < alpha:
            low = middle
        else:
            high = middle
        if high - low <= 1e-12 * max(1.0, abs(middle)):
            break
    return 0.5 * (low + high)


def _rebin(points: FloatArray, probs: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Merge a large discrete support into ``_MAX_SUPPORT // 4`` equal-mass quantile points."""
    if len(points) <= _MAX_SUPPORT:
        return points, probs
    order = np.argsort(points, kind="stable")
    points, probs = points[order], probs[order]
    cumulative = np.cumsum(probs)
    bins = _MAX_SUPPORT // 4
    levels = (np.arange(bins) + 0.5) / bins
    index = np.minimum(np.searchsorted(cumulative, levels, side="left"), len(points) - 1)
    return points[index], np.full(bins, 1.0 / bins)
