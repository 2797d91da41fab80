"""Team files: a team's robots, landmarks and (optionally) explicit monitoring edges.

JSON or TOML, one document::

    {"team": "demo",
     "robots":    [{"id": "1", "pose": [x_m, y_m, yaw_rad], "type": "type1"}],
     "landmarks": [{"id": "L1", "pose": [x_m, y_m, yaw_rad]}],
     "edges": [{"from": "1", "to": "2", "config": "kinect_rgbd",
                "error": {"range": {"dist": "normal", "mean": 0.03, "std": 0.01}},
                "cost":  {"power_a": {"dist": "constant", "value": 1.0}}}]}

Poses are ``[x, y, yaw]`` or ``[x, y, z, yaw]`` (metres, radians). Without ``edges``, the sensor
models of :mod:`coordinator.sensors` derive them from poses and robot types. ``robot_types`` may
define extra types (``{"name": ["kinect_rgbd", ...]}``) and ``occlusion_radius_m`` turns on
occlusion by other robots. Every error names the entry and field at fault, for example
``edges[3] (1->2 kinect_rgbd): error.range: std must be >= 0, got -0.1``.

Edges are validated in bulk when they all share one shape (the same fields, error components
and cost factors, each of one parametric kind -- what generated files hold): field by field over
the whole list, numbers as numpy columns, into :class:`coordinator.graph.EdgeColumns` rather
than an object per edge and distribution. The bulk check only ever *accepts*: whenever it is
not sure an edge list is valid it hands over to the per-entry check, which finds the first
offending entry and names it, so the messages are the same either way.
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from operator import itemgetter
from pathlib import Path
from typing import Any

import numpy as np

from coordinator.graph import (
    DistributionColumn,
    EdgeColumns,
    MonitoringEdge,
    MonitoringMultigraph,
    Vertex,
    WorldPose,
)
from coordinator.sensors import DEFAULT_ROBOT_TYPES, SENSORS, RobotType, derive_edges
from protocol.distributions import (
    MAX_ABS_PARAMETER,
    Distribution,
    DistributionError,
    from_dict,
)
from protocol.keys import InvalidChunkError, validate_chunk

__all__ = ["TOP_LEVEL_KEYS", "Team", "TeamFileError", "load_team_file", "parse_team"]

TOP_LEVEL_KEYS = frozenset(
    {
        "team",
        "robots",
        "landmarks",
        "edges",
        "robot_types",
        "occlusion_radius_m",
        "description",
        "motion",  # read by the simulator (sim_harness.motion)
        "sim",  # simulator settings (sim_harness.scenarios)
    }
)


class TeamFileError(ValueError):
    """A team file is malformed; the message names the offending entry and field."""


@dataclass(frozen=True)
class Team:
    """A parsed team file."""

    name: str
    graph: MonitoringMultigraph
    robot_types: Mapping[str, RobotType]
    explicit_edges: bool
    source: str = "<memory>"
    raw: Mapping[str, Any] | None = None


def _identifier(value: Any, where: str) -> str:
    if isinstance(value, int) and not isinstance(value, bool):
        value = str(value)
    try:
        return validate_chunk(value, "id")
    except InvalidChunkError as err:
        raise TeamFileError(f"{where}: {err}") from err


def _pose(value: Any, where: str) -> WorldPose | None:
    if value is None:
        return None
    if (
        isinstance(value, str | bytes)
        or not isinstance(value, Sequence)
        or len(value) not in (3, 4)
    ):
        raise TeamFileError(f"{where}: pose must be [x, y, yaw] or [x, y, z, yaw], got {value!r}")
    numbers = []
    for k, item in enumerate(value):
        if isinstance(item, bool) or not isinstance(item, int | float) or not math.isfinite(item):
            raise TeamFileError(f"{where}: pose[{k}] must be a finite number, got {item!r}")
        numbers.append(float(item))
    if len(numbers) == 3:
        return WorldPose(numbers[0], numbers[1], 0.0, numbers[2])
    return WorldPose(*numbers)


def _entries(data: Mapping[str, Any], key: str) -> list[Any]:
    value = data.get(key, [])
    if not isinstance(value, list):
        raise TeamFileError(f"{key}: must be a list, got {type(value).__name__}")
    return value


def _check_keys(entry: Mapping[str, Any], allowed: set[str], where: str) -> None:
    unknown = sorted(set(entry) - allowed)
    if unknown:
        raise TeamFileError(
            f"{where}: unknown field {unknown[0]!r} (allowed: {', '.join(sorted(allowed))})"
        )


def _distributions(value: Any, where: str) -> dict[str, Distribution]:
    if not isinstance(value, Mapping):
        raise TeamFileError(f"{where}: must be a map of name -> distribution")
    out: dict[str, Distribution] = {}
    for name, spec in value.items():
        try:
            out[str(name)] = from_dict(spec)
        except DistributionError as err:
            raise TeamFileError(f"{where}.{name}: {err}") from err
    return out


_EDGE_FIELDS = frozenset({"from", "to", "config", "error", "cost"})
_COLUMN_FIELDS = {"constant": ("value",), "uniform": ("low", "high"), "normal": ("mean", "std")}
_PLAIN_NUMBERS: frozenset[type] = frozenset({float, int})


def _bulk_column(specs: list[Any]) -> DistributionColumn | None:
    """One component's distributions over every edge as a column, or ``None`` if unsure.

    Each spec must hold exactly ``dist`` and its kind's fields: every spec has that many keys
    and each of them is read (a missing one is a ``KeyError``), so no per-spec key set is built.
    """
    if set(map(type, specs)) != {dict}:
        return None
    try:
        kinds = set(map(itemgetter("dist"), specs))
    except KeyError:
        return None
    if len(kinds) != 1:
        return None
    kind = next(iter(kinds))
    if not isinstance(kind, str) or kind not in _COLUMN_FIELDS:
        return None
    fields = _COLUMN_FIELDS[kind]
    if set(map(len, specs)) != {1 + len(fields)}:
        return None
    params = []
    for name in fields:
        try:
            values = list(map(itemgetter(name), specs))
        except KeyError:
            return None
        if not set(map(type, values)) <= _PLAIN_NUMBERS:  # exact types: no bool, no str
            return None
        try:
            column = np.array(values, dtype=np.float64)
        except (OverflowError, ValueError, TypeError):
            return None
        if not (np.abs(column) <= MAX_ABS_PARAMETER).all():  # NaN and infinities fail too
            return None
        params.append(column)
    if kind == "normal" and not (params[1] >= 0.0).all():
        return None
    if kind == "uniform" and not (params[0] <= params[1]).all():
        return None
    return DistributionColumn(kind, tuple(params))


def _bulk_components(maps: list[Any], *, required: bool) -> dict[str, DistributionColumn] | None:
    if not maps or set(map(type, maps)) != {dict}:
        return None
    shared = tuple(maps[0])
    # The same names in every map: as many keys as the first, and each of its names present.
    if set(map(len, maps)) != {len(shared)}:
        return None
    if (required and not shared) or not all(isinstance(name, str) for name in shared):
        return None
    out: dict[str, DistributionColumn] = {}
    for name in shared:
        try:
            specs = list(map(itemgetter(name), maps))
        except KeyError:
            return None
        column = _bulk_column(specs)
        if column is None:
            return None
        out[name] = column
    return out


def _bulk_edges(entries: list[Any], kinds: Mapping[str, str]) -> EdgeColumns | None:
    """Every edge entry validated field by field in bulk, or ``None`` if unsure (see above)."""
    if not entries or set(map(type, entries)) != {dict}:
        return None
    # One shape: as many keys as the first entry, each of its fields read from every entry.
    shape = frozenset(entries[0])
    if not {"from", "to", "config", "error"} <= shape <= _EDGE_FIELDS:
        return None
    if set(map(len, entries)) != {len(shape)}:
        return None
    try:
        sources = list(map(itemgetter("from"), entries))
        targets = list(map(itemgetter("to"), entries))
        configs = list(map(itemgetter("config"), entries))
        errors = list(map(itemgetter("error"), entries))
        costs = list(map(itemgetter("cost"), entries)) if "cost" in shape else None
    except KeyError:
        return None
    if set(map(type, sources)) | set(map(type, targets)) | set(map(type, configs)) != {str}:
        return None
    # The vertex ids are validated key chunks already: belonging to them validates an id.
    robots = {vertex_id for vertex_id, kind in kinds.items() if kind == "robot"}
    if not set(sources) <= robots or not set(targets) <= kinds.keys() or "" in set(configs):
        return None
    if any(map(str.__eq__, sources, targets)):
        return None
    if len(set(zip(sources, targets, configs, strict=True))) != len(entries):
        return None
    error = _bulk_components(errors, required=True)
    if error is None:
        return None
    cost = {} if costs is None else _bulk_components(costs, required=False)
    if cost is None:
        return None
    return EdgeColumns(tuple(sources), tuple(targets), tuple(configs), error, cost)


def _robot_types(data: Mapping[str, Any]) -> dict[str, RobotType]:
    types = dict(DEFAULT_ROBOT_TYPES)
    raw = data.get("robot_types", {})
    if not isinstance(raw, Mapping):
        raise TeamFileError("robot_types: must be a map of type name -> list of sensor names")
    for name, sensors in raw.items():
        where = f"robot_types.{name}"
        if isinstance(sensors, str) or not isinstance(sensors, list) or not sensors:
            raise TeamFileError(f"{where}: must be a non-empty list of sensor names")
        for sensor in sensors:
            if sensor not in SENSORS:
                raise TeamFileError(
                    f"{where}: unknown sensor {sensor!r} (known: {', '.join(sorted(SENSORS))})"
                )
        types[str(name)] = RobotType(str(name), tuple(sensors))
    return types


def parse_team(data: Any, *, source: str = "<memory>") -> Team:
    """Validate a team document (already decoded from JSON or TOML) and build its multigraph."""
    if not isinstance(data, Mapping):
        raise TeamFileError("the team file must hold one object at the top level")
    _check_keys(data, set(TOP_LEVEL_KEYS), "team file")
    name = data.get("team", "team")
    try:
        validate_chunk(name, "team")
    except InvalidChunkError as err:
        raise TeamFileError(f"team: {err}") from err
    types = _robot_types(data)
    vertices: list[Vertex] = []
    seen: dict[str, str] = {}
    for kind, key in (("robot", "robots"), ("landmark", "landmarks")):
        for k, entry in enumerate(_entries(data, key)):
            where = f"{key}[{k}]"
            if not isinstance(entry, Mapping):
                raise TeamFileError(f"{where}: must be an object")
            allowed = {"id", "pose", "type"} if kind == "robot" else {"id", "pose"}
            _check_keys(entry, allowed, where)
            if "id" not in entry:
                raise TeamFileError(f"{where}: missing field 'id'")
            vertex_id = _identifier(entry["id"], f"{where}.id")
            where = f"{where} (id {vertex_id!r})"
            if vertex_id in seen:
                raise TeamFileError(f"{where}: duplicate id (already used by {seen[vertex_id]})")
            seen[vertex_id] = f"{key}[{k}]"
            robot_type = entry.get("type")
            if robot_type is not None and robot_type not in types:
                known = ", ".join(sorted(types))
                raise TeamFileError(f"{where}: unknown robot type {robot_type!r} (known: {known})")
            vertices.append(
                Vertex(
                    vertex_id,
                    "robot" if kind == "robot" else "landmark",
                    _pose(entry.get("pose"), where),
                    robot_type,
                )
            )
    if not any(v.is_robot for v in vertices):
        raise TeamFileError("robots: the team needs at least one robot")
    explicit = "edges" in data
    edges: list[MonitoringEdge] = []
    kinds = {v.id: v.kind for v in vertices}
    triples: dict[tuple[str, str, str], int] = {}
    entries = _entries(data, "edges")
    columns = _bulk_edges(entries, kinds) if explicit else None
    for k, entry in enumerate(() if columns is not None else entries):
        where = f"edges[{k}]"
        if not isinstance(entry, Mapping):
            raise TeamFileError(f"{where}: must be an object")
        _check_keys(entry, {"from", "to", "config", "error", "cost"}, where)
        for field in ("from", "to", "config", "error"):
            if field not in entry:
                raise TeamFileError(f"{where}: missing field {field!r}")
        source = _identifier(entry["from"], f"{where}.from")
        target = _identifier(entry["to"], f"{where}.to")
        config = entry["config"]
        if not isinstance(config, str) or not config:
            raise TeamFileError(f"{where}.config: must be a non-empty string")
        where = f"{where} ({source}->{target} {config})"
        for field, vertex_id in (("from", source), ("to", target)):
            if vertex_id not in kinds:
                raise TeamFileError(f"{where}: {field}: unknown robot or landmark {vertex_id!r}")
        if kinds[source] != "robot":
            raise TeamFileError(f"{where}: from: landmark {source!r} cannot sense")
        if source == target:
            raise TeamFileError(f"{where}: a robot does not monitor itself")
        if (source, target, config) in triples:
            raise TeamFileError(f"{where}: duplicate of edges[{triples[(source, target, config)]}]")
        triples[(source, target, config)] = k
        error = _distributions(entry["error"], f"{where}: error")
        if not error:
            raise TeamFileError(f"{where}: error: needs at least one error component")
        cost = _distributions(entry.get("cost", {}), f"{where}: cost")
        edges.append(MonitoringEdge(source, target, config, error, cost))
    occlusion = data.get("occlusion_radius_m")
    if occlusion is not None and (
        isinstance(occlusion, bool)
        or not isinstance(occlusion, int | float)
        or not math.isfinite(occlusion)
        or occlusion < 0
    ):
        raise TeamFileError(f"occlusion_radius_m: must be a number >= 0, got {occlusion!r}")
    if not explicit:
        edges = derive_edges(
            vertices,
            robot_types=types,
            occlusion_radius_m=None if occlusion is None else float(occlusion),
        )
    return Team(
        name=name,
        graph=(
            MonitoringMultigraph(vertices, edges)
            if columns is None
            else MonitoringMultigraph.from_columns(vertices, columns, checked=True)
        ),
        robot_types=types,
        explicit_edges=explicit,
        source=source,
        raw=data,
    )


def load_team_file(path: str | Path) -> Team:
    """Read and parse a ``.json`` or ``.toml`` team file."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise TeamFileError(f"{path}: cannot read: {err.strerror or err}") from err
    try:
        if path.suffix.lower() == ".toml":
            data = tomllib.loads(raw.decode("utf-8"))
        else:
            data = json.loads(raw)
    except (ValueError, UnicodeDecodeError) as err:
        raise TeamFileError(
            f"{path}: not valid {path.suffix.lstrip('.') or 'JSON'}: {err}"
        ) from err
    return parse_team(data, source=str(path))
