"""Every ctrlgraph payload is defined, encoded and decoded here, and nowhere else.

A payload is msgpack of the envelope ``{"v": 1, "kind": <kind>, "body": {...}}``. Bodies are
plain maps of strings, numbers, lists and maps, so any msgpack library can read them (see
``docs/protocol.md``). Evolution rules (msgspec's): new fields get defaults, fields are never
re-typed, unknown kinds are rejected.

:func:`decode` validates everything that arrives from the network and raises
:class:`RemoteProtocolError` -- counted, logged once per sender and dropped by the runtime --
for anything malformed: not msgpack, wrong ``v``, unknown ``kind``, missing or mistyped fields,
NaN or infinite numbers, negative variances, non-symmetric covariances, invalid ids.
Building a message with bad values raises :class:`LocalProtocolError` (our own bug).

>>> payload = encode(Pose(robot="2", frame="1", epoch=3, parent="1", position=(1.0, 0.0),
...                       covariance=((0.01, 0.0), (0.0, 0.01)), hops=1, state="aligned",
...                       stamp=12.5))
>>> decode(payload).hops
1
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal, TypeAlias, TypeVar

import msgpack

from protocol.distributions import Distribution, DistributionError, from_dict
from protocol.keys import is_valid_chunk

__all__ = [
    "VERSION",
    "ControlGraphMessage",
    "Detection",
    "Detections",
    "EdgeReport",
    "Edges",
    "FrameInfo",
    "LocalProtocolError",
    "Message",
    "ParentLink",
    "Pose",
    "PoseState",
    "RemoteProtocolError",
    "decode",
    "encode",
]

VERSION = 1
MAX_PAYLOAD_BYTES = 4 * 1024 * 1024

Vector: TypeAlias = tuple[float, ...]
Matrix: TypeAlias = tuple[tuple[float, ...], ...]
_M = TypeVar("_M")
PoseState = Literal["aligned", "waiting", "stale"]
TargetKind = Literal["robot", "landmark"]
POSE_STATES: tuple[str, ...] = ("aligned", "waiting", "stale")


class LocalProtocolError(ValueError):
    """We tried to build or send something the protocol does not allow."""


class RemoteProtocolError(ValueError):
    """A peer sent something the protocol does not allow; drop it, never crash."""


# -- validation helpers (shared by decoding and construction) ----------------------------------


def _fail(remote: bool, message: str) -> Exception:
    return RemoteProtocolError(message) if remote else LocalProtocolError(message)


def _number(value: Any, where: str, remote: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _fail(remote, f"{where}: expected a number, got {type(value).__name__}")
    number = float(value)
    if not math.isfinite(number):
        raise _fail(remote, f"{where}: must be finite, got {value!r}")
    return number


def _integer(value: Any, where: str, remote: bool) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise _fail(remote, f"{where}: expected an integer, got {type(value).__name__}")
    return int(value)


def _text(value: Any, where: str, remote: bool) -> str:
    if not isinstance(value, str):
        raise _fail(remote, f"{where}: expected a string, got {type(value).__name__}")
    return value


def _identifier(value: Any, where: str, remote: bool) -> str:
    text = _text(value, where, remote)
    if not is_valid_chunk(text):
        raise _fail(remote, f"{where}: {text!r} is not a valid id")
    return text


def _optional_id(value: Any, where: str, remote: bool) -> str | None:
    return None if value is None else _identifier(value, where, remote)


def _vector(value: Any, where: str, remote: bool, dims: Sequence[int] = (1, 2, 3)) -> Vector:
    if isinstance(value, str | bytes) or not isinstance(value, Sequence):
        raise _fail(remote, f"{where}: expected a list of numbers")
    if len(value) not in dims:
        raise _fail(remote, f"{where}: expected {' or '.join(map(str, dims))} numbers")
    return tuple(_number(x, f"{where}[{k}]", remote) for k, x in enumerate(value))


def _covariance(value: Any, size: int, where: str, remote: bool) -> Matrix:
    if isinstance(value, str | bytes) or not isinstance(value, Sequence) or len(value) != size:
        raise _fail(remote, f"{where}: expected a {size}x{size} matrix")
    rows = tuple(_vector(row, f"{where}[{k}]", remote, (size,)) for k, row in enumerate(value))
    for i in range(size):
        if rows[i][i] < 0:
            raise _fail(remote, f"{where}: negative variance {rows[i][i]} at [{i}][{i}]")
        for j in range(i):
            if not math.isclose(rows[i][j], rows[j][i], rel_tol=1e-6, abs_tol=1e-12):
                raise _fail(remote, f"{where}: not symmetric at [{i}][{j}]")
            if rows[i][j] ** 2 > rows[i][i] * rows[j][j] * (1 + 1e-9) + 1e-18:
                raise _fail(remote, f"{where}: not positive semi-definite at [{i}][{j}]")
    return rows


def _distributions(value: Any, where: str, remote: bool) -> dict[str, Distribution]:
    if not isinstance(value, Mapping):
        raise _fail(remote, f"{where}: expected a map of name -> distribution")
    out: dict[str, Distribution] = {}
    for name, spec in value.items():
        key = _text(name, f"{where} key", remote)
        try:
            out[key] = from_dict(spec)
        except DistributionError as err:
            raise _fail(remote, f"{where}.{key}: {err}") from err
    return out


def _target_kind(value: Any, where: str, remote: bool) -> TargetKind:
    if value == "robot":
        return "robot"
    if value == "landmark":
        return "landmark"
    raise _fail(remote, f"{where}.target_kind: expected 'robot' or 'landmark', got {value!r}")


def _map(value: Any, where: str, remote: bool) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise _fail(remote, f"{where}: expected a map")
    return value


def _list(value: Any, where: str, remote: bool) -> list[Any]:
    if not isinstance(value, list | tuple):
        raise _fail(remote, f"{where}: expected a list")
    return list(value)


def _field(body: Mapping[str, Any], name: str, kind: str, remote: bool) -> Any:
    if name not in body:
        raise _fail(remote, f"{kind}: missing field {name!r}")
    return body[name]


def _construct(cls: type[_M], **fields: Any) -> _M:
    """Build a frozen message from already validated fields (no second validation pass)."""
    obj = object.__new__(cls)
    for name, value in fields.items():
        object.__setattr__(obj, name, value)
    return obj


def _dists_out(dists: Mapping[str, Distribution]) -> dict[str, Any]:
    return {name: d.to_dict() for name, d in sorted(dists.items())}


# -- messages ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Message:
    """Base of every message kind."""

    kind: ClassVar[str] = ""

    def __post_init__(self) -> None:
        # Building a message validates it exactly as a received one (LocalProtocolError).
        type(self).from_body(self.body(), remote=False)

    def body(self) -> dict[str, Any]:
        """The msgpack-ready body map."""
        raise NotImplementedError

    @classmethod
    def from_body(cls, body: Mapping[str, Any], *, remote: bool = True) -> Message:
        """Validate ``body`` and build the message."""
        raise NotImplementedError


@dataclass(frozen=True)
class Detection:
    """One sensed target in the robot's body frame (x forward, y left, z up; metres)."""

    target: str
    config: str
    position: Vector
    covariance: Matrix
    stamp: float
    error: Mapping[str, Distribution] | None = None
    cost: Mapping[str, Distribution] | None = None
    target_kind: TargetKind = "robot"

    def to_wire(self) -> dict[str, Any]:  # noqa: D102
        out: dict[str, Any] = {
            "target": self.target,
            "target_kind": self.target_kind,
            "config": self.config,
            "position": list(self.position),
            "covariance": [list(row) for row in self.covariance],
            "stamp": self.stamp,
        }
        if self.error is not None:
            out["error"] = _dists_out(self.error)
        if self.cost is not None:
            out["cost"] = _dists_out(self.cost)
        return out

    @staticmethod
    def from_wire(item: Any, where: str, remote: bool) -> Detection:  # noqa: D102
        data = _map(item, where, remote)
        position = _vector(_field(data, "position", where, remote), f"{where}.position", remote)
        error = data.get("error")
        cost = data.get("cost")
        return Detection(
            target=_identifier(_field(data, "target", where, remote), f"{where}.target", remote),
            config=_text(_field(data, "config", where, remote), f"{where}.config", remote),
            position=position,
            covariance=_covariance(
                _field(data, "covariance", where, remote),
                len(position),
                f"{where}.covariance",
                remote,
            ),
            stamp=_number(_field(data, "stamp", where, remote), f"{where}.stamp", remote),
            error=None if error is None else _distributions(error, f"{where}.error", remote),
            cost=None if cost is None else _distributions(cost, f"{where}.cost", remote),
            target_kind=_target_kind(data.get("target_kind", "robot"), where, remote),
        )


@dataclass(frozen=True)
class Detections(Message):
    """A robot's perception output: compass heading and the targets it senses now."""

    robot: str
    stamp: float
    yaw_rad: float
    detections: tuple[Detection, ...] = ()
    yaw_std_rad: float = 0.0
    kind: ClassVar[str] = "detections"

    def body(self) -> dict[str, Any]:  # noqa: D102
        return {
            "robot": self.robot,
            "stamp": self.stamp,
            "yaw_rad": self.yaw_rad,
            "yaw_std_rad": self.yaw_std_rad,
            "detections": [d.to_wire() for d in self.detections],
        }

    @classmethod
    def from_body(cls, body: Mapping[str, Any], *, remote: bool = True) -> Detections:  # noqa: D102
        k = cls.kind
        items = _list(_field(body, "detections", k, remote), f"{k}.detections", remote)
        yaw_std = _number(body.get("yaw_std_rad", 0.0), f"{k}.yaw_std_rad", remote)
        if yaw_std < 0:
            raise _fail(remote, f"{k}.yaw_std_rad: must be >= 0")
        detections = tuple(
            Detection.from_wire(item, f"{k}.detections[{n}]", remote)
            for n, item in enumerate(items)
        )
        return _construct(
            cls,
            robot=_identifier(_field(body, "robot", k, remote), f"{k}.robot", remote),
            stamp=_number(_field(body, "stamp", k, remote), f"{k}.stamp", remote),
            yaw_rad=_number(_field(body, "yaw_rad", k, remote), f"{k}.yaw_rad", remote),
            detections=detections,
            yaw_std_rad=yaw_std,
        )


@dataclass(frozen=True)
class EdgeReport:
    """One outgoing monitoring edge: this robot can sense ``target`` with ``config``."""

    target: str
    config: str
    error: Mapping[str, Distribution]
    cost: Mapping[str, Distribution] = field(default_factory=dict)
    distance_m: float | None = None
    target_kind: TargetKind = "robot"

    def to_wire(self) -> dict[str, Any]:  # noqa: D102
        out: dict[str, Any] = {
            "target": self.target,
            "target_kind": self.target_kind,
            "config": self.config,
            "error": _dists_out(self.error),
            "cost": _dists_out(self.cost),
        }
        if self.distance_m is not None:
            out["distance_m"] = self.distance_m
        return out

    @staticmethod
    def from_wire(item: Any, where: str, remote: bool) -> EdgeReport:  # noqa: D102
        data = _map(item, where, remote)
        error = _distributions(_field(data, "error", where, remote), f"{where}.error", remote)
        if not error:
            raise _fail(remote, f"{where}.error: needs at least one component")
        distance = data.get("distance_m")
        return EdgeReport(
            target=_identifier(_field(data, "target", where, remote), f"{where}.target", remote),
            config=_text(_field(data, "config", where, remote), f"{where}.config", remote),
            error=error,
            cost=_distributions(data.get("cost", {}), f"{where}.cost", remote),
            distance_m=None
            if distance is None
            else _number(distance, f"{where}.distance_m", remote),
            target_kind=_target_kind(data.get("target_kind", "robot"), where, remote),
        )


@dataclass(frozen=True)
class Edges(Message):
    """A robot's outgoing monitoring edges (complete list; ``seq`` increases per change)."""

    robot: str
    stamp: float
    seq: int
    edges: tuple[EdgeReport, ...] = ()
    kind: ClassVar[str] = "edges"

    def body(self) -> dict[str, Any]:  # noqa: D102
        return {
            "robot": self.robot,
            "stamp": self.stamp,
            "seq": self.seq,
            "edges": [e.to_wire() for e in self.edges],
        }

    @classmethod
    def from_body(cls, body: Mapping[str, Any], *, remote: bool = True) -> Edges:  # noqa: D102
        k = cls.kind
        robot = _identifier(_field(body, "robot", k, remote), f"{k}.robot", remote)
        items = _list(_field(body, "edges", k, remote), f"{k}.edges", remote)
        edges = tuple(
            EdgeReport.from_wire(item, f"{k}.edges[{n}]", remote) for n, item in enumerate(items)
        )
        seen = set()
        for edge in edges:
            if edge.target == robot:
                raise _fail(remote, f"{k}: robot {robot} reports an edge to itself")
            if (edge.target, edge.config) in seen:
                raise _fail(remote, f"{k}: duplicate edge to {edge.target} ({edge.config})")
            seen.add((edge.target, edge.config))
        return _construct(
            cls,
            robot=robot,
            stamp=_number(_field(body, "stamp", k, remote), f"{k}.stamp", remote),
            seq=_integer(_field(body, "seq", k, remote), f"{k}.seq", remote),
            edges=edges,
        )


@dataclass(frozen=True)
class Pose(Message):
    """A robot's estimate of its own position in a shared frame (``frame`` = the anchor id)."""

    robot: str
    frame: str | None
    epoch: int
    parent: str | None
    position: Vector | None
    covariance: Matrix | None
    hops: int
    state: PoseState
    stamp: float
    kind: ClassVar[str] = "pose"

    def body(self) -> dict[str, Any]:  # noqa: D102
        return {
            "robot": self.robot,
            "frame": self.frame,
            "epoch": self.epoch,
            "parent": self.parent,
            "position": None if self.position is None else list(self.position),
            "covariance": None
            if self.covariance is None
            else [list(row) for row in self.covariance],
            "hops": self.hops,
            "state": self.state,
            "stamp": self.stamp,
        }

    @classmethod
    def from_body(cls, body: Mapping[str, Any], *, remote: bool = True) -> Pose:  # noqa: D102
        k = cls.kind
        state = _text(_field(body, "state", k, remote), f"{k}.state", remote)
        if state not in POSE_STATES:
            raise _fail(remote, f"{k}.state: unknown state {state!r}")
        raw_position = body.get("position")
        position = None if raw_position is None else _vector(raw_position, f"{k}.position", remote)
        raw_cov = body.get("covariance")
        covariance = None
        if raw_cov is not None:
            if position is None:
                raise _fail(remote, f"{k}.covariance: given without a position")
            covariance = _covariance(raw_cov, len(position), f"{k}.covariance", remote)
        frame = _optional_id(body.get("frame"), f"{k}.frame", remote)
        if state != "waiting" and (frame is None or position is None or covariance is None):
            raise _fail(remote, f"{k}: an {state} pose needs frame, position and covariance")
        hops = _integer(_field(body, "hops", k, remote), f"{k}.hops", remote)
        epoch = _integer(_field(body, "epoch", k, remote), f"{k}.epoch", remote)
        if hops < 0 or epoch < 0:
            raise _fail(remote, f"{k}: hops and epoch must be >= 0")
        return _construct(
            cls,
            robot=_identifier(_field(body, "robot", k, remote), f"{k}.robot", remote),
            frame=frame,
            epoch=epoch,
            parent=_optional_id(body.get("parent"), f"{k}.parent", remote),
            position=position,
            covariance=covariance,
            hops=hops,
            state=state,
            stamp=_number(_field(body, "stamp", k, remote), f"{k}.stamp", remote),
        )


@dataclass(frozen=True)
class ParentLink:
    """A robot's local anchor in an announced control graph."""

    parent: str
    config: str


@dataclass(frozen=True)
class FrameInfo:
    """One frame of an announcement: its anchor and member robots."""

    anchor: str
    members: tuple[str, ...]


@dataclass(frozen=True)
class ControlGraphMessage(Message):
    """The coordinator's announcement of the team's control graph."""

    epoch: int
    coordinator: str
    anchor: str
    parents: Mapping[str, ParentLink]
    frames: tuple[FrameInfo, ...]
    members: tuple[str, ...]
    objective: str
    criterion: str
    policy: str
    stamp: float
    strategy: str = "optimal"
    kind: ClassVar[str] = "control_graph"

    def body(self) -> dict[str, Any]:  # noqa: D102
        return {
            "epoch": self.epoch,
            "coordinator": self.coordinator,
            "anchor": self.anchor,
            "parents": {
                robot: {"parent": link.parent, "config": link.config}
                for robot, link in sorted(self.parents.items())
            },
            "frames": [{"anchor": f.anchor, "members": list(f.members)} for f in self.frames],
            "members": list(self.members),
            "objective": self.objective,
            "criterion": self.criterion,
            "policy": self.policy,
            "strategy": self.strategy,
            "stamp": self.stamp,
        }

    @classmethod
    def from_body(  # noqa: D102
        cls, body: Mapping[str, Any], *, remote: bool = True
    ) -> ControlGraphMessage:
        k = cls.kind
        epoch = _integer(_field(body, "epoch", k, remote), f"{k}.epoch", remote)
        if epoch < 1:
            raise _fail(remote, f"{k}.epoch: must be >= 1")
        raw_parents = _map(_field(body, "parents", k, remote), f"{k}.parents", remote)
        parents: dict[str, ParentLink] = {}
        for robot, link in raw_parents.items():
            where = f"{k}.parents[{robot!r}]"
            robot_id = _identifier(robot, where, remote)
            data = _map(link, where, remote)
            parents[robot_id] = ParentLink(
                _identifier(_field(data, "parent", where, remote), f"{where}.parent", remote),
                _text(_field(data, "config", where, remote), f"{where}.config", remote),
            )
        frames = []
        for n, item in enumerate(_list(_field(body, "frames", k, remote), f"{k}.frames", remote)):
            data = _map(item, f"{k}.frames[{n}]", remote)
            frames.append(
                FrameInfo(
                    _identifier(
                        _field(data, "anchor", k, remote), f"{k}.frames[{n}].anchor", remote
                    ),
                    tuple(
                        _identifier(m, f"{k}.frames[{n}].members", remote)
                        for m in _list(
                            _field(data, "members", k, remote), f"{k}.frames[{n}]", remote
                        )
                    ),
                )
            )
        members = tuple(
            _identifier(m, f"{k}.members", remote)
            for m in _list(_field(body, "members", k, remote), f"{k}.members", remote)
        )
        anchor = _identifier(_field(body, "anchor", k, remote), f"{k}.anchor", remote)
        if not frames or frames[0].anchor != anchor:
            raise _fail(remote, f"{k}: frames[0] must be the primary frame of anchor {anchor}")
        return _construct(
            cls,
            epoch=epoch,
            coordinator=_identifier(
                _field(body, "coordinator", k, remote), f"{k}.coordinator", remote
            ),
            anchor=anchor,
            parents=parents,
            frames=tuple(frames),
            members=members,
            objective=_text(_field(body, "objective", k, remote), f"{k}.objective", remote),
            criterion=_text(_field(body, "criterion", k, remote), f"{k}.criterion", remote),
            policy=_text(_field(body, "policy", k, remote), f"{k}.policy", remote),
            stamp=_number(_field(body, "stamp", k, remote), f"{k}.stamp", remote),
            strategy=_text(body.get("strategy", "optimal"), f"{k}.strategy", remote),
        )

    def frame_of(self, robot: str) -> FrameInfo | None:
        """The frame a robot belongs to, if any."""
        for frame in self.frames:
            if robot in frame.members or robot == frame.anchor:
                return frame
        return None

    def hops(self, robot: str) -> int:
        """Local-anchor hops from ``robot`` to its frame's anchor (0 for an anchor)."""
        count, current = 0, robot
        while current in self.parents and count <= len(self.parents):
            current = self.parents[current].parent
            count += 1
        return count


_KINDS: dict[str, type[Message]] = {
    cls.kind: cls for cls in (Detections, Edges, Pose, ControlGraphMessage)
}


def encode(message: Message) -> bytes:
    """The envelope ``{"v": 1, "kind": ..., "body": ...}`` as msgpack bytes."""
    packed: bytes = msgpack.packb(
        {"v": VERSION, "kind": message.kind, "body": message.body()}, use_bin_type=True
    )
    return packed


def decode(payload: bytes, *, expected: str | None = None) -> Message:
    """Validate and decode a payload from the network.

    Raises
    ------
    RemoteProtocolError
        For anything that is not a valid envelope of a known kind (or not of ``expected``).
    """
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise RemoteProtocolError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    try:
        envelope = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as err:  # msgpack raises several unrelated types for garbage
        raise RemoteProtocolError(f"not msgpack: {type(err).__name__}") from err
    if not isinstance(envelope, Mapping):
        raise RemoteProtocolError("envelope is not a map")
    if envelope.get("v") != VERSION:
        raise RemoteProtocolError(f"unsupported version {envelope.get('v')!r} (expected {VERSION})")
    kind = envelope.get("kind")
    cls = _KINDS.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise RemoteProtocolError(f"unknown kind {kind!r}")
    if expected is not None and kind != expected:
        raise RemoteProtocolError(f"expected a {expected} message, got {kind}")
    body = envelope.get("body")
    if not isinstance(body, Mapping):
        raise RemoteProtocolError(f"{kind}: body is not a map")
    try:
        return cls.from_body(body, remote=True)
    except RemoteProtocolError:
        raise
    except (TypeError, ValueError, KeyError, AttributeError) as err:
        raise RemoteProtocolError(f"{kind}: {err}") from err
