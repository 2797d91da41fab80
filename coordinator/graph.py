"""Monitoring multigraph: who can sense whom, with which configuration, at what cost and error.

Thesis section 3.1: an edge ``e_ij^x = <v_i, v_j, C_ij^x, R_ij^x>`` says that robot ``i`` can use
sensor configuration ``x`` to estimate the position of ``j``. Each edge carries one distribution per
measurable cost factor ``k`` (``C^{x,k}``, e.g. ``power_a``, ``latency_ms``) and one per error
component ``m`` (``R^{x,m}``, e.g. ``range``, ``bearing``); the error components are independent
and add up to the edge's total error. Several configurations per ordered pair are allowed.

Vertices are robots or static landmarks (section 6.1). Landmarks are sensed but never sense, so
they may only be the *target* of an edge.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from operator import itemgetter
from types import MappingProxyType
from typing import Literal

import numpy as np
import numpy.typing as npt

from protocol.distributions import Constant, Distribution, Normal, Uniform
from protocol.ids import natural_key
from protocol.keys import validate_chunk

__all__ = [
    "DistributionColumn",
    "EdgeColumns",
    "GraphError",
    "MonitoringEdge",
    "MonitoringMultigraph",
    "Vertex",
    "VertexKind",
    "WorldPose",
]

VertexKind = Literal["robot", "landmark"]


class GraphError(ValueError):
    """The multigraph is inconsistent (duplicate id, unknown endpoint, landmark sensing, ...)."""


@dataclass(frozen=True)
class WorldPose:
    """A vertex's placement in the world: position in metres and heading.

    Yaw is about +z, in radians, counter-clockwise from +x. This is ground truth (a team file's
    pose, the simulator's world), not a robot's estimate: that is the
    :class:`protocol.messages.Pose` message.
    """

    x_m: float
    y_m: float
    z_m: float = 0.0
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        for name in ("x_m", "y_m", "z_m", "yaw_rad"):
            if not math.isfinite(getattr(self, name)):
                raise GraphError(f"pose {name} must be finite")

    def distance_to(self, other: WorldPose) -> float:
        """Euclidean distance in metres."""
        return math.dist((self.x_m, self.y_m, self.z_m), (other.x_m, other.y_m, other.z_m))


@dataclass(frozen=True)
class Vertex:
    """A robot or a static landmark."""

    id: str
    kind: VertexKind = "robot"
    pose: WorldPose | None = None
    robot_type: str | None = None

    @property
    def is_robot(self) -> bool:
        """True for robots, False for static landmarks."""
        return self.kind == "robot"


def _frozen(mapping: Mapping[str, Distribution]) -> Mapping[str, Distribution]:
    """A read-only copy ordered by name (a copy as is when already in order: the wire's)."""
    previous = None
    for name in mapping:
        if previous is not None and not previous < name:
            return MappingProxyType(dict(sorted(mapping.items())))
        previous = name
    return MappingProxyType(dict(mapping))


@dataclass(frozen=True)
class MonitoringEdge:
    """``source`` can sense ``target`` with sensor configuration ``config``."""

    source: str
    target: str
    config: str
    error: Mapping[str, Distribution] = field(default_factory=dict)
    cost: Mapping[str, Distribution] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "error", _frozen(self.error))
        object.__setattr__(self, "cost", _frozen(self.cost))

    def __hash__(self) -> int:
        return hash((self.source, self.target, self.config))

    @property
    def key(self) -> tuple[str, str, str]:
        """``(source, target, config)``: unique within a multigraph."""
        return self.source, self.target, self.config


FloatArray = npt.NDArray[np.float64]

_COLUMN_KINDS: Mapping[str, tuple[str, ...]] = {
    "constant": ("value",),
    "uniform": ("low", "high"),
    "normal": ("mean", "std"),
}


@dataclass(frozen=True, eq=False)
class DistributionColumn:
    """One distribution per edge, all of one parametric ``kind``, as parameter columns.

    ``params`` follow the file form's field order: ``value`` (constant), ``low, high``
    (uniform), ``mean, std`` (normal). Values are already validated (finite, bounded,
    ``std >= 0``, ``low <= high``): the team file's bulk path checks them column by column.
    """

    kind: str
    params: tuple[FloatArray, ...]

    def __post_init__(self) -> None:
        fields = _COLUMN_KINDS.get(self.kind)
        if fields is None or len(fields) != len(self.params):
            raise GraphError(f"not a distribution column: {self.kind} with {len(self.params)}")

    def means(self) -> FloatArray:
        """Each edge's mean, computed exactly as :meth:`Distribution.mean` does."""
        if self.kind == "uniform":
            low, high = self.params
            mean: FloatArray = 0.5 * (low + high)
            return mean
        return self.params[0]

    def item(self, k: int) -> Distribution:
        """The distribution of edge ``k``."""
        values = [float(p[k]) for p in self.params]
        if self.kind == "constant":
            return Constant(values[0])
        if self.kind == "uniform":
            return Uniform(values[0], values[1])
        return Normal(values[0], values[1])

    def take(self, order: npt.NDArray[np.int64]) -> DistributionColumn:
        """The column permuted (or subset) by ``order``."""
        return DistributionColumn(self.kind, tuple(p[order] for p in self.params))


@dataclass(frozen=True, eq=False)
class EdgeColumns:
    """Many monitoring edges of one shape, stored as columns instead of one object each.

    Every edge has the same error components and cost factors (by name, each of one kind).
    :meth:`MonitoringMultigraph.from_columns` validates them in bulk and
    :func:`coordinator.folding.fold` folds them without building an edge object; the edges
    are materialised only when someone asks for :attr:`MonitoringMultigraph.edges`.
    """

    source: tuple[str, ...]
    target: tuple[str, ...]
    config: tuple[str, ...]
    error: Mapping[str, DistributionColumn]
    cost: Mapping[str, DistributionColumn]

    def __len__(self) -> int:
        return len(self.source)

    def edge(self, k: int) -> MonitoringEdge:
        """Edge ``k`` as an object."""
        return MonitoringEdge(
            self.source[k],
            self.target[k],
            self.config[k],
            {name: column.item(k) for name, column in self.error.items()},
            {name: column.item(k) for name, column in self.cost.items()},
        )

    def take(self, order: Sequence[int] | npt.NDArray[np.int64]) -> EdgeColumns:
        """The edges in ``order``."""
        index = np.asarray(order, dtype=np.int64)
        positions = index.tolist()
        pick = (lambda values: ()) if not positions else _picker(positions)
        return EdgeColumns(
            pick(self.source),
            pick(self.target),
            pick(self.config),
            {name: column.take(index) for name, column in sorted(self.error.items())},
            {name: column.take(index) for name, column in sorted(self.cost.items())},
        )


def _picker(positions: list[int]) -> Callable[[tuple[str, ...]], tuple[str, ...]]:
    getter = itemgetter(*positions)
    if len(positions) == 1:
        return lambda values: (getter(values),)
    return getter


class MonitoringMultigraph:
    """An immutable, validated monitoring multigraph.

    Parameters
    ----------
    vertices
        Robots and landmarks; ids must be unique valid Zenoh key chunks.
    edges
        Monitoring edges; ``source`` must be a robot, ``target`` any other vertex, and
        ``(source, target, config)`` unique.
    """

    __slots__ = ("_columns", "_edges", "_index", "_vertices")

    def __init__(self, vertices: Iterable[Vertex], edges: Iterable[MonitoringEdge] = ()) -> None:
        ordered, index = self._checked_vertices(vertices)
        seen: set[tuple[str, str, str]] = set()
        checked: list[MonitoringEdge] = []
        for edge in edges:
            name = f"edge {edge.source}->{edge.target} ({edge.config})"
            if edge.source not in index:
                raise GraphError(f"{name}: unknown source {edge.source!r}")
            if edge.target not in index:
                raise GraphError(f"{name}: unknown target {edge.target!r}")
            if not index[edge.source].is_robot:
                raise GraphError(f"{name}: landmark {edge.source!r} cannot sense")
            if edge.source == edge.target:
                raise GraphError(f"{name}: a robot does not monitor itself")
            if not edge.config:
                raise GraphError(f"{name}: empty config name")
            if edge.key in seen:
                raise GraphError(f"{name}: duplicate configuration")
            seen.add(edge.key)
            checked.append(edge)
        rank = {vertex_id: k for k, vertex_id in enumerate(index)}
        checked.sort(key=lambda e: (rank[e.source], rank[e.target], e.config))
        self._vertices = tuple(ordered)
        self._index = index
        self._edges: tuple[MonitoringEdge, ...] | None = tuple(checked)
        self._columns: EdgeColumns | None = None

    @staticmethod
    def _checked_vertices(vertices: Iterable[Vertex]) -> tuple[list[Vertex], dict[str, Vertex]]:
        ordered = sorted(vertices, key=lambda v: natural_key(v.id))
        index: dict[str, Vertex] = {}
        for vertex in ordered:
            validate_chunk(vertex.id, f"{vertex.kind} id")
            if vertex.id in index:
                raise GraphError(f"duplicate id {vertex.id!r}")
            index[vertex.id] = vertex
        return ordered, index

    @classmethod
    def from_columns(
        cls, vertices: Iterable[Vertex], columns: EdgeColumns, *, checked: bool = False
    ) -> MonitoringMultigraph:
        """The same multigraph as ``MonitoringMultigraph(vertices, edges)``, edges in columns.

        Validated in bulk (the same rules as the constructor; a :class:`GraphError` names the
        first offending edge in the given order) and kept as columns: :func:`fold` reads them
        directly, :attr:`edges` builds the objects on first use. ``checked`` says the caller
        has already checked the edge rules against these very vertices (the team file's bulk
        path does): only the vertices are checked then.
        """
        self = cls.__new__(cls)
        ordered, index = cls._checked_vertices(vertices)
        rank = {vertex_id: k for k, vertex_id in enumerate(index)}
        robots = {v.id for v in ordered if v.is_robot}
        count = len(columns)
        bad = not checked and (
            not set(columns.source) <= robots
            or not set(columns.target) <= index.keys()
            or "" in set(columns.config)
            or any(map(str.__eq__, columns.source, columns.target))
            or len(set(zip(columns.source, columns.target, columns.config, strict=True))) != count
        )
        if bad:  # the constructor's per-edge checks name the first offending edge
            cls(ordered, (columns.edge(k) for k in range(len(columns))))
            raise GraphError("invalid edge columns")  # pragma: no cover (the line above raised)
        configs = sorted(set(columns.config))
        config_rank = {c: k for k, c in enumerate(configs)}
        order = np.lexsort(
            (
                np.fromiter(map(config_rank.__getitem__, columns.config), np.int64, count),
                np.fromiter(map(rank.__getitem__, columns.target), np.int64, count),
                np.fromiter(map(rank.__getitem__, columns.source), np.int64, count),
            )
        )
        self._vertices = tuple(ordered)
        self._index = index
        self._edges = None
        if bool((order[1:] > order[:-1]).all()):  # already in order (a generated file)
            self._columns = EdgeColumns(
                columns.source,
                columns.target,
                columns.config,
                dict(sorted(columns.error.items())),
                dict(sorted(columns.cost.items())),
            )
        else:
            self._columns = columns.take(order)
        return self

    @property
    def vertices(self) -> tuple[Vertex, ...]:
        """All vertices in natural id order."""
        return self._vertices

    @property
    def edges(self) -> tuple[MonitoringEdge, ...]:
        """All edges, sorted by (source, target, config)."""
        if self._edges is None:
            columns = self._columns
            assert columns is not None
            self._edges = tuple(columns.edge(k) for k in range(len(columns)))
        return self._edges

    @property
    def columns(self) -> EdgeColumns | None:
        """The edges as columns (same order as :attr:`edges`) when built from columns."""
        return self._columns

    @property
    def edge_count(self) -> int:
        """Number of edges (without building edge objects)."""
        if self._columns is not None:
            return len(self._columns)
        return len(self.edges)

    @property
    def robots(self) -> tuple[Vertex, ...]:
        """Robot vertices in natural id order."""
        return tuple(v for v in self._vertices if v.is_robot)

    @property
    def landmarks(self) -> tuple[Vertex, ...]:
        """Landmark vertices in natural id order."""
        return tuple(v for v in self._vertices if not v.is_robot)

    def vertex(self, vertex_id: str) -> Vertex:
        """The vertex with this id (``KeyError`` if absent)."""
        return self._index[vertex_id]

    def __contains__(self, vertex_id: object) -> bool:
        return vertex_id in self._index

    def __len__(self) -> int:
        return len(self._vertices)

    def __repr__(self) -> str:
        return (
            f"MonitoringMultigraph({len(self.robots)} robots, {len(self.landmarks)} landmarks, "
            f"{self.edge_count} edges)"
        )

    def subgraph(self, vertex_ids: Iterable[str]) -> MonitoringMultigraph:
        """The multigraph induced by ``vertex_ids``."""
        keep = set(vertex_ids)
        return MonitoringMultigraph(
            (v for v in self._vertices if v.id in keep),
            (e for e in self.edges if e.source in keep and e.target in keep),
        )
