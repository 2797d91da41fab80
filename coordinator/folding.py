"""Transform the stochastic multigraph G_K into the deterministic, reversed digraph G'_K.

Thesis section 3.4.2, "Transformation of G_K into G'_K": for every ordered pair keep the one
configuration whose folded weight is smallest (ties: the smallest config name) and reverse the
edge, so that a search *from* a candidate anchor follows the chains of robots that monitor it.

Two refinements of section 3, both applied here so that every search downstream sees them:

- **Several cost factors at once** (3.1: an edge's cost is "drawn from the joint distribution of
  all" its factors): ``cost:power_a=1,latency_ms=0.01`` minimises the weighted sum of the
  factors, the factors taken as independent (as the error components are); the risk policy
  folds the sum, so ``averse`` takes the quantile of the weighted sum, not the sum of quantiles.
- **Bounded decisions** (3.3: "a decision may also be bounded by either constant cost or risk"):
  a :class:`Bound` such as ``error:0.05`` or ``cost:power_a:0.6`` removes every configuration
  whose folded value (the same risk policy) exceeds it *before* the best one per pair is kept,
  so a pair keeps its best configuration within the bounds, or no edge at all. The partition
  rules (``coordinator.control_graph``) then apply to the graph that is left.

The result is a :class:`FoldedGraph` of plain numpy arrays indexed by vertex position in natural
id order -- the input of every search in :mod:`coordinator.anchor`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from coordinator.graph import EdgeColumns, MonitoringEdge, MonitoringMultigraph
from coordinator.risk import RiskPolicy
from protocol.distributions import Constant, Distribution, Empirical, Normal, Uniform

__all__ = [
    "Bound",
    "FoldError",
    "FoldedGraph",
    "Objective",
    "edge_weights",
    "fold",
    "within_bounds",
]

ObjectiveKind = Literal["error", "hops", "cost"]
BoundKind = Literal["error", "cost"]


class FoldError(ValueError):
    """An edge cannot be folded for the requested objective (missing factor, negative weight)."""


def _number(value: float) -> str:
    """Shortest text that parses back to exactly ``value`` (``1`` rather than ``1.0``)."""
    text = repr(float(value))
    return text[:-2] if text.endswith(".0") else text


def _positive_number(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise FoldError(f"{what}: {text!r} is not a number") from None
    if not (math.isfinite(value) and value > 0):
        raise FoldError(f"{what}: must be a positive finite number, got {text!r}")
    return value


def _factor_name(name: str, where: str) -> str:
    name = name.strip()
    if not name or any(c in name for c in ",=: \t"):
        raise FoldError(f"{where}: {name!r} is not a cost factor name")
    return name


@dataclass(frozen=True)
class Objective:
    """What the control graph minimises (thesis Table 1).

    ``error``: accumulated expected position error (metres). ``hops``: number of anchor hops,
    ties broken by accumulated error. ``cost:<factor>``: a cost factor of the edges, accumulated
    along chains (e.g. latency) or, with ``accumulating=False``, summed over the tree's edges
    (e.g. power: a minimum spanning arborescence). ``cost:<f1>=<w1>,<f2>=<w2>``: the weighted
    sum ``w1 C^f1 + w2 C^f2`` of several factors (``weights``; then ``factor`` is ``None``).

    The form is canonical, so that ``Objective.parse(str(o)) == o``: one factor of weight 1 is
    ``factor``, several are sorted by name.
    """

    kind: ObjectiveKind = "error"
    factor: str | None = None
    accumulating: bool = True
    weights: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        if self.kind == "cost":
            if self.weights:
                if self.factor is not None:
                    raise FoldError("give a cost objective one factor or weights, not both")
                names = [name for name, _ in self.weights]
                if len(set(names)) != len(names):
                    raise FoldError(f"cost objective names a factor twice: {', '.join(names)}")
                for name, weight in self.weights:
                    _factor_name(name, "cost objective")
                    if not (math.isfinite(weight) and weight > 0):
                        raise FoldError(
                            f"cost objective: weight of {name} must be a positive finite "
                            f"number, got {weight!r}"
                        )
                ordered = tuple(sorted((n, float(w)) for n, w in self.weights))
                if len(ordered) == 1 and ordered[0][1] == 1.0:
                    object.__setattr__(self, "factor", ordered[0][0])
                    object.__setattr__(self, "weights", ())
                else:
                    object.__setattr__(self, "weights", ordered)
            elif not self.factor:
                raise FoldError("the cost objective needs a factor: cost:<factor>")
        elif self.factor is not None or self.weights:
            raise FoldError(f"the {self.kind} objective takes no factor")

    @classmethod
    def parse(cls, text: str, *, accumulating: bool = True) -> Objective:
        """Parse ``error``, ``hops``, ``cost:<factor>`` or ``cost:<f1>=<w1>,<f2>=<w2>,...``."""
        name, _, spec = text.strip().partition(":")
        if name == "cost":
            spec = spec.strip()
            if "=" not in spec and "," not in spec:
                return cls("cost", spec or None, accumulating)
            weights = []
            for item in spec.split(","):
                factor, equals, weight = item.partition("=")
                where = f"cost objective {item.strip()!r}"
                factor = _factor_name(factor, where)
                value = _positive_number(weight, f"{where}: weight") if equals else 1.0
                weights.append((factor, value))
            return cls("cost", None, accumulating, tuple(weights))
        if name in ("error", "hops") and not spec:
            return cls("error" if name == "error" else "hops", None, accumulating)
        raise FoldError(
            f"unknown objective {text!r} (expected error, hops, cost:<factor> or "
            "cost:<factor>=<weight>,<factor>=<weight>,...)"
        )

    def __str__(self) -> str:
        if self.kind != "cost":
            return self.kind
        if self.factor is not None:
            return f"cost:{self.factor}"
        return "cost:" + ",".join(f"{name}={_number(w)}" for name, w in self.weights)

    @property
    def factors(self) -> tuple[tuple[str, float], ...]:
        """The cost factors and their weights (empty unless ``kind`` is ``cost``)."""
        if self.kind != "cost":
            return ()
        return ((self.factor, 1.0),) if self.factor is not None else self.weights

    @property
    def unit(self) -> str:
        """Unit of path values and criteria."""
        if self.kind == "error":
            return "m"
        if self.kind == "hops":
            return "hops"
        if self.factor is not None:
            return self.factor
        return " + ".join(name if w == 1.0 else f"{_number(w)} {name}" for name, w in self.weights)


@dataclass(frozen=True)
class Bound:
    """A per-edge limit (thesis 3.3, "bounded by either constant cost or risk").

    ``error:<limit>`` bounds an edge's total error (metres), ``cost:<factor>:<limit>`` one cost
    factor, both as the risk policy folds them (``averse:0.95`` then bounds the 95 % quantile).
    A configuration beyond any bound is not an edge of G'_K.
    """

    kind: BoundKind
    limit: float
    factor: str | None = None

    def __post_init__(self) -> None:
        if self.kind == "cost":
            if not self.factor:
                raise FoldError("a cost bound needs a factor: cost:<factor>:<limit>")
            _factor_name(self.factor, "cost bound")
        elif self.kind == "error":
            if self.factor is not None:
                raise FoldError("an error bound takes no factor: error:<limit>")
        else:
            raise FoldError(f"unknown bound {self.kind!r} (expected error or cost)")
        if not (math.isfinite(self.limit) and self.limit >= 0):
            raise FoldError(f"a bound's limit must be a finite number >= 0, got {self.limit!r}")

    @classmethod
    def parse(cls, text: str) -> Bound:
        """Parse ``error:<limit>`` or ``cost:<factor>:<limit>``."""
        parts = text.strip().split(":")
        if parts[0] == "error" and len(parts) == 2:
            return cls("error", _limit(parts[1], text))
        if parts[0] == "cost" and len(parts) == 3:
            return cls("cost", _limit(parts[2], text), _factor_name(parts[1], f"bound {text!r}"))
        raise FoldError(f"unknown bound {text!r} (expected error:<limit> or cost:<factor>:<limit>)")

    def __str__(self) -> str:
        middle = "" if self.factor is None else f"{self.factor}:"
        return f"{self.kind}:{middle}{_number(self.limit)}"

    def value(self, edge: MonitoringEdge, policy: RiskPolicy) -> float:
        """The edge's folded value of the bounded quantity."""
        if self.kind == "error":
            return _folded(edge, Objective("error"), policy)
        assert self.factor is not None
        return _folded(edge, Objective("cost", self.factor), policy)


def _limit(text: str, bound: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise FoldError(f"bound {bound!r}: limit {text!r} is not a number") from None
    if not (math.isfinite(value) and value >= 0):
        raise FoldError(f"bound {bound!r}: the limit must be a finite number >= 0")
    return value


IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True, eq=False)
class FoldedGraph:
    """G'_K as arrays. Edge ``k`` goes ``src[k] -> dst[k]`` where ``dst`` *monitors* ``src``.

    Attributes
    ----------
    ids
        Vertex ids in natural order; array positions index into it.
    is_robot
        Per vertex: robot (True) or landmark (False).
    src, dst, weight
        One edge per ordered pair, in G'_K direction, with its folded weight (>= 0).
    tiebreak
        Folded error of the kept configuration when the objective is ``hops`` (used to break ties
        between equal hop counts), else ``None``.
    config
        Name of the kept configuration per edge.
    """

    ids: tuple[str, ...]
    is_robot: BoolArray
    src: IntArray
    dst: IntArray
    weight: FloatArray
    tiebreak: FloatArray | None
    config: tuple[str, ...]

    @property
    def n(self) -> int:
        """Number of vertices."""
        return len(self.ids)

    @property
    def robot_count(self) -> int:
        """Number of robots (landmarks excluded)."""
        return int(self.is_robot.sum())

    def index(self) -> dict[str, int]:
        """Map from id to array position."""
        return {vertex_id: k for k, vertex_id in enumerate(self.ids)}

    def restricted(self, keep: BoolArray) -> FoldedGraph:
        """The graph induced by the vertices where ``keep`` is True (positions renumbered)."""
        position = np.cumsum(keep) - 1
        edge_keep = keep[self.src] & keep[self.dst]
        config = tuple(c for c, k in zip(self.config, edge_keep.tolist(), strict=True) if k)
        return FoldedGraph(
            ids=tuple(v for v, k in zip(self.ids, keep.tolist(), strict=True) if k),
            is_robot=self.is_robot[keep],
            src=position[self.src[edge_keep]],
            dst=position[self.dst[edge_keep]],
            weight=self.weight[edge_keep],
            tiebreak=None if self.tiebreak is None else self.tiebreak[edge_keep],
            config=config,
        )


def _scaled(distribution: Distribution, weight: float) -> Distribution:
    """``weight * X`` for ``weight > 0`` (a weighted cost factor)."""
    if weight == 1.0:
        return distribution
    if isinstance(distribution, Constant):
        return Constant(weight * distribution.value)
    if isinstance(distribution, Uniform):
        return Uniform(weight * distribution.low, weight * distribution.high)
    if isinstance(distribution, Normal):
        return Normal(weight * distribution.mu, weight * distribution.sigma)
    if isinstance(distribution, Empirical):
        return Empirical(tuple(weight * x for x in distribution.samples))
    raise FoldError(f"cannot weight a {type(distribution).__name__} distribution")


def _folded(edge: MonitoringEdge, objective: Objective, policy: RiskPolicy) -> float:
    if objective.kind == "cost":
        components = []
        for factor, weight in objective.factors:
            distribution = edge.cost.get(factor)
            if distribution is None:
                raise FoldError(
                    f"edge {edge.source}->{edge.target} ({edge.config}) has no cost factor "
                    f"{factor!r} (it has: {', '.join(edge.cost) or 'none'})"
                )
            components.append(_scaled(distribution, weight))
        return policy.fold(components)
    if not edge.error:
        raise FoldError(
            f"edge {edge.source}->{edge.target} ({edge.config}) has no error components"
        )
    if policy.kind == "neutral":  # sum_mean, inline: the coordinator folds every heartbeat
        return math.fsum([c.mean() for c in edge.error.values()])
    return policy.fold(list(edge.error.values()))


def within_bounds(edge: MonitoringEdge, bounds: Sequence[Bound], policy: RiskPolicy) -> bool:
    """Whether the edge's folded values are within every bound (thesis 3.3).

    Raises
    ------
    FoldError
        The edge lacks a bounded cost factor, or has no error components for an error bound.
    """
    return all(bound.value(edge, policy) <= bound.limit for bound in bounds)


def edge_weights(
    edge: MonitoringEdge, objective: Objective, policy: RiskPolicy
) -> tuple[float, float]:
    """The folded ``(weight, tiebreak)`` of one edge, as :func:`fold` ranks and keeps it.

    Thesis sections 3.3 and 3.4.2 step 1: ``policy`` folds the distribution the objective
    names -- the error components' total for ``error``, the cost factor for ``cost:<factor>``.
    For ``hops`` the weight is 1 and the tiebreak is the folded error; otherwise the tiebreak
    is 0. This is the one place that rule lives: the coordinator measures weight drift with it.

    Parameters
    ----------
    edge
        A monitoring edge of G_K.
    objective
        What the control graph minimises.
    policy
        The risk policy folding distributions into scalars.

    Returns
    -------
    tuple[float, float]
        The weight and the tiebreak, unchecked (:func:`fold` rejects negative or infinite ones).

    Raises
    ------
    FoldError
        The edge lacks the objective's cost factor, or has no error components.
    """
    if objective.kind == "hops":
        return 1.0, _folded(edge, Objective("error"), policy)
    return _folded(edge, objective, policy), 0.0


def _fold_columns(
    graph: MonitoringMultigraph, columns: EdgeColumns, objective: Objective
) -> FoldedGraph | None:
    """:func:`fold` for edges held as columns, the neutral policy and no bounds, vectorised.

    Gives exactly the per-edge result: each mean as :meth:`Distribution.mean` computes it,
    their exact sum (``math.fsum``, as :func:`sum_mean`), the same tie rule per pair. ``None``
    (use the per-edge path, and its messages) for cost objectives and for any edge whose
    folded weight is negative or not finite.
    """
    if objective.kind == "cost" or not columns.error:
        return None
    means = [column.means() for column in columns.error.values()]  # sorted by name
    if len(means) == 1:
        error = means[0].copy()
    elif len(means) == 2:
        error = means[0] + means[1]  # one rounding: what fsum of two terms gives
    else:
        error = np.fromiter(
            map(math.fsum, zip(*(m.tolist() for m in means), strict=True)),
            np.float64,
            len(columns),
        )
    if not (np.isfinite(error).all() and (error >= 0.0).all()):
        return None
    if objective.kind == "hops":
        weight, tiebreak = np.ones(len(columns)), error
    else:
        weight, tiebreak = error, np.zeros(len(columns))
    ids = tuple(v.id for v in graph.vertices)
    position = {vertex_id: k for k, vertex_id in enumerate(ids)}
    count = len(columns)
    src = np.fromiter(map(position.__getitem__, columns.target), np.int64, count)  # reversed
    dst = np.fromiter(map(position.__getitem__, columns.source), np.int64, count)
    configs = sorted(set(columns.config))
    config_rank = {c: k for k, c in enumerate(configs)}
    ranks = np.fromiter(map(config_rank.__getitem__, columns.config), np.int64, count)
    order = np.lexsort((ranks, tiebreak, weight, dst, src))
    src, dst = src[order], dst[order]
    first = np.ones(count, dtype=np.bool_)
    first[1:] = (src[1:] != src[:-1]) | (dst[1:] != dst[:-1])
    keep = order[first]
    return FoldedGraph(
        ids=ids,
        is_robot=np.fromiter((v.is_robot for v in graph.vertices), dtype=np.bool_, count=len(ids)),
        src=src[first],
        dst=dst[first],
        weight=weight[keep],
        tiebreak=tiebreak[keep] if objective.kind == "hops" else None,
        config=tuple(configs[r] for r in ranks[keep].tolist()),
    )


def fold(
    graph: MonitoringMultigraph,
    objective: Objective | None = None,
    policy: RiskPolicy | None = None,
    *,
    bounds: Sequence[Bound] = (),
) -> FoldedGraph:
    """Build G'_K: fold distributions with ``policy``, keep the best config per pair, reverse.

    Configurations beyond one of ``bounds`` are dropped first (see the module docstring). Runs
    in O(|E| log |E|). Ties between configurations of one pair go to the smallest folded
    weight, then (for ``hops``) the smallest folded error, then the smallest config name, so
    every peer keeps the same edge.
    """
    objective = objective or Objective()
    policy = policy or RiskPolicy()
    columns = graph.columns
    if columns is not None and not bounds and policy.kind == "neutral" and len(columns):
        folded = _fold_columns(graph, columns, objective)
        if folded is not None:
            return folded
    ids = tuple(v.id for v in graph.vertices)
    position = {vertex_id: k for k, vertex_id in enumerate(ids)}
    best: dict[tuple[int, int], tuple[float, float, str]] = {}
    for edge in graph.edges:
        if bounds and not within_bounds(edge, bounds, policy):
            continue
        candidate = (*edge_weights(edge, objective, policy), edge.config)
        if math.isnan(candidate[0]) or candidate[0] < 0 or candidate[1] < 0:
            raise FoldError(
                f"edge {edge.source}->{edge.target} ({edge.config}): folded weight "
                f"{candidate[0] if candidate[0] < 0 else candidate[1]:g} is negative; shortest "
                "paths need non-negative weights"
            )
        if math.isinf(candidate[0]) or math.isinf(candidate[1]):
            raise FoldError(
                f"edge {edge.source}->{edge.target} ({edge.config}): folded weight is infinite"
            )
        pair = (position[edge.target], position[edge.source])  # reversed: sensed -> sensing
        current = best.get(pair)
        if current is None or candidate < current:
            best[pair] = candidate
    pairs = sorted(best)
    src = np.fromiter((p[0] for p in pairs), dtype=np.int64, count=len(pairs))
    dst = np.fromiter((p[1] for p in pairs), dtype=np.int64, count=len(pairs))
    weight = np.fromiter((best[p][0] for p in pairs), dtype=np.float64, count=len(pairs))
    tiebreak = (
        np.fromiter((best[p][1] for p in pairs), dtype=np.float64, count=len(pairs))
        if objective.kind == "hops"
        else None
    )
    return FoldedGraph(
        ids=ids,
        is_robot=np.fromiter((v.is_robot for v in graph.vertices), dtype=np.bool_, count=len(ids)),
        src=src,
        dst=dst,
        weight=weight,
        tiebreak=tiebreak,
        config=tuple(best[p][2] for p in pairs),
    )
