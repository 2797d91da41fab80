"""Every ctrlgraph payload is defined, encoded and decoded here, and nowhere else.

A payload is msgpack of the envelope ``{"v": 1, "kind": <kind>, "body": {...}}``. Bodies are
plain maps of strings, numbers, lists and maps, so any msgpack library can read them (see
``docs/protocol.md``). Evolution rules (msgspec's): new fields get defaults, fields are never
re-typed, unknown kinds are rejected.

:func:`decode` validates everything that arrives from the network and raises
:class:`RemoteProtocolError` -- counted, logged once per sender and fault, and dropped by the
runtime -- for anything malformed: not msgpack, a ``v`` that is not the integer
:data:`VERSION`, unknown ``kind``, missing or mistyped fields, NaN or infinite numbers, numbers
outside the bounds below, lists or strings longer than a real team produces, negative
variances, covariances that are not symmetric positive semi-definite, invalid ids. It never
raises anything else, whatever the bytes.

Values are bounded by *range*, not only by type, so that whatever a peer sends, the arithmetic a
receiver does on it (``epoch + 1``, ``hops + 1``, an offset plus a position, a covariance plus a
covariance, a time difference) stays finite and encodable: counters stay below ``2**53`` (exact
in a float, far inside msgpack's 64-bit integers), coordinates, covariance entries and stamps
are bounded well inside a float's range. The bounds are the module constants ``MAX_*`` and are
listed with their fields in ``docs/protocol.md``.

Building a message validates it exactly as a received one and raises
:class:`LocalProtocolError` (our own bug) instead, so we never publish a value our peers reject,
or one that is not finite or cannot be encoded.

Error texts start with a stable fault kind -- the field's path without list indices, e.g.
``pose.hops`` or ``detections.detections[].position`` -- then ``": "`` and the detail; values
from the peer are echoed at most 40 characters long.

>>> payload = encode(Pose(robot="2", frame="1", epoch=3, parent="1", position=(1.0, 0.0),
...                       covariance=((0.01, 0.0), (0.0, 0.01)), hops=1, state="aligned",
...                       stamp=12.5))
>>> decode(payload).hops
1
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, Any, ClassVar, Literal, TypeAlias, TypeVar

import msgpack
import msgspec
import numpy as np

from protocol.distributions import (
    MAX_ABS_PARAMETER,
    Constant,
    Distribution,
    DistributionError,
    Empirical,
    Normal,
    Uniform,
    from_dict,
    short_repr,
)
from protocol.ids import natural_key
from protocol.keys import is_valid_chunk

__all__ = [
    "COVARIANCE_PSD_RTOL",
    "COVARIANCE_SYMMETRY_ATOL",
    "COVARIANCE_SYMMETRY_RTOL",
    "MAX_ABS_ANGLE_RAD",
    "MAX_ABS_COORDINATE_M",
    "MAX_ABS_COVARIANCE_M2",
    "MAX_ABS_STAMP_S",
    "MAX_ANGLE_STD_RAD",
    "MAX_COMPONENTS",
    "MAX_COUNTER",
    "MAX_DETECTIONS",
    "MAX_DISTANCE_M",
    "MAX_EDGES",
    "MAX_EPOCH",
    "MAX_HOPS",
    "MAX_ID_BYTES",
    "MAX_NAME_BYTES",
    "MAX_PAYLOAD_BYTES",
    "MAX_ROBOTS",
    "MAX_SEQ",
    "MAX_TERM",
    "MAX_TEXT_BYTES",
    "VERSION",
    "ControlGraphMessage",
    "Detection",
    "Detections",
    "EdgeReport",
    "Edges",
    "FrameInfo",
    "GraphOrder",
    "LocalProtocolError",
    "MeasurementReport",
    "Measurements",
    "Message",
    "ParentLink",
    "Pose",
    "PoseEstimator",
    "PoseState",
    "RemoteProtocolError",
    "decode",
    "encode",
]

VERSION = 1
"""The protocol version: the envelope's ``v`` must be exactly this integer (not a bool or float)."""

# -- bounds (docs/protocol.md lists each next to its field) ------------------------------------

MAX_COUNTER = 2**53 - 1
"""Largest epoch or edges ``seq``: ``+ 1`` is still exact as a float and far inside msgpack's
64-bit integers; at a million increments a second it lasts 285 years."""
GraphOrder: TypeAlias = tuple[int, int, tuple[tuple[tuple[int, int, str], ...], str]]
"""``(term, epoch, natural_key(coordinator))``: see :meth:`ControlGraphMessage.order`."""

MAX_EPOCH = MAX_COUNTER
"""Largest control-graph epoch (a pose's epoch is at least 0, an announcement's at least 1)."""
MAX_TERM = MAX_COUNTER
"""Largest ``term`` (a coordinator claims at least POSIX milliseconds: 285,000 years of them)."""
MAX_SEQ = MAX_COUNTER
"""Largest edges ``seq`` (at least 0)."""
MAX_HOPS = 10_000
"""Largest local-anchor hop count: more than any chain in a team of :data:`MAX_ROBOTS`."""
MAX_ROBOTS = 4096
"""Most robots in a team: bounds ``members``, ``parents``, ``frames`` and their members."""
MAX_DETECTIONS = 1024
"""Most detections in one ``detections`` message (targets times sensor configurations)."""
MAX_EDGES = 1024
"""Most edges in one ``edges`` message (targets times sensor configurations)."""
MAX_COMPONENTS = 16
"""Most distributions in one ``error`` or ``cost`` map."""
MAX_ID_BYTES = 64
"""Longest id (robot, landmark, frame, coordinator), in bytes of UTF-8 (64 ASCII characters)."""
MAX_NAME_BYTES = 64
"""Longest name (sensor configuration, error or cost component), in bytes of UTF-8."""
MAX_TEXT_BYTES = 256
"""Longest free text (``objective``, ``criterion``, ``policy``, ``strategy``), bytes of UTF-8."""
MAX_ABS_STAMP_S = 1e11
"""Largest magnitude of a time stamp in seconds: POSIX time for three millennia, or any
simulated clock; stamps near the bound still resolve 20 microseconds."""
MAX_ABS_COORDINATE_M = 1e6
"""Largest magnitude of a coordinate in metres (a thousand kilometres from the frame's origin)."""
MAX_DISTANCE_M = 4 * MAX_ABS_COORDINATE_M
"""Largest ``distance_m`` of an edge: more than the diameter of the coordinate bounds."""
MAX_ABS_COVARIANCE_M2 = 1e6
"""Largest magnitude of a covariance entry in square metres (a standard deviation of 1 km)."""
COVARIANCE_SYMMETRY_RTOL = 1e-6
"""Relative tolerance of ``cov[i][j] == cov[j][i]``."""
COVARIANCE_SYMMETRY_ATOL = 1e-12
"""Absolute tolerance (m^2) of ``cov[i][j] == cov[j][i]``."""
COVARIANCE_PSD_RTOL = 1e-9
"""Smallest eigenvalue allowed, as a fraction of the largest entry's magnitude (``>= -rtol *
max|cov|``): far above rounding, far below any real negative eigenvalue."""
MAX_ABS_ANGLE_RAD = 1e6
"""Largest magnitude of a heading in radians (an unwrapped compass may count turns)."""
MAX_ANGLE_STD_RAD = 2 * math.pi
"""Largest compass standard deviation in radians (beyond it the heading is simply unknown)."""
MAX_PAYLOAD_BYTES = 2 * 1024 * 1024
"""Largest payload accepted. The largest valid control graph (every list at its bound, every id
at :data:`MAX_ID_BYTES`) is about 1.7 MiB; ``tests/unit/test_messages_hostile.py`` checks that
it fits."""

# A re-encoding can be at most about 9 times larger than what was received (a 1-byte integer
# becomes a 9-byte float, defaults get written out); payloads above this size are re-encoded on
# decoding to make sure that what we accept we could also send on.
_REENCODE_CHECK_BYTES = MAX_PAYLOAD_BYTES // 16

Vector: TypeAlias = tuple[float, ...]
Matrix: TypeAlias = tuple[tuple[float, ...], ...]
_M = TypeVar("_M")
PoseState = Literal["aligned", "waiting", "stale"]
TargetKind = Literal["robot", "landmark"]
POSE_STATES: tuple[str, ...] = ("aligned", "waiting", "stale")
PoseEstimator = Literal["tree", "fused"]
"""What a pose's position and covariance come from: the hop-by-hop ``tree`` (the thesis; the
default, and what a v1 agent's pose, without the field, means) or the ``fused`` estimator."""
POSE_ESTIMATORS: tuple[str, ...] = ("tree", "fused")


class LocalProtocolError(ValueError):
    """We tried to build or send something the protocol does not allow."""


class RemoteProtocolError(ValueError):
    """A peer sent something the protocol does not allow; drop it, never crash."""


# -- validation helpers (shared by decoding and construction) ----------------------------------

_INDEX = re.compile(r"\[(\d+)\]")


def _fail(remote: bool, where: str, detail: str) -> Exception:
    """The error for a bad value at ``where`` (a path such as ``detections.detections[3].stamp``).

    The text starts with the path without its indices (the stable fault kind that log lines are
    keyed on); the indices follow the detail. ``where`` never holds text from the peer.
    """
    indices = "".join(f"[{index}]" for index in _INDEX.findall(where))
    text = f"{_INDEX.sub('[]', where)}: {detail}" + (f" (at {indices})" if indices else "")
    return RemoteProtocolError(text) if remote else LocalProtocolError(text)


def _number(
    value: Any, where: str, remote: bool, *, bound: float, low: float | None = None
) -> float:
    """A finite number in ``[low, bound]`` (``low`` defaults to ``-bound``), as a float."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _fail(remote, where, f"expected a number, got {type(value).__name__}")
    if isinstance(value, float) and not math.isfinite(value):
        raise _fail(remote, where, f"must be finite, got {short_repr(value)}")
    lowest = -bound if low is None else low
    # Compared before float(): an int is compared exactly, and float(10**400) would overflow.
    if not lowest <= value <= bound:
        raise _fail(
            remote, where, f"must be within [{lowest:g}, {bound:g}], got {short_repr(value)}"
        )
    return float(value)


def _integer(value: Any, where: str, remote: bool, *, low: int, high: int) -> int:
    """An integer (not a bool) in ``[low, high]``."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise _fail(remote, where, f"expected an integer, got {type(value).__name__}")
    if not low <= value <= high:
        raise _fail(remote, where, f"must be within [{low}, {high}], got {short_repr(value)}")
    return int(value)


def _text(value: Any, where: str, remote: bool, *, max_bytes: int) -> str:
    """A string of at most ``max_bytes`` bytes of UTF-8."""
    if not isinstance(value, str):
        raise _fail(remote, where, f"expected a string, got {type(value).__name__}")
    if len(value) > max_bytes:  # every character is at least one byte: no need to encode
        raise _fail(remote, where, f"longer than {max_bytes} bytes ({len(value)} characters)")
    try:
        size = len(value.encode("utf-8"))
    except UnicodeEncodeError:  # a lone surrogate: msgpack could not encode it
        raise _fail(remote, where, "not valid UTF-8") from None
    if size > max_bytes:
        raise _fail(remote, where, f"longer than {max_bytes} bytes ({size} bytes of UTF-8)")
    return value


def _identifier(value: Any, where: str, remote: bool) -> str:
    text = _text(value, where, remote, max_bytes=MAX_ID_BYTES)
    if not is_valid_chunk(text):
        raise _fail(remote, where, f"{short_repr(text)} is not a valid id")
    return text


def _optional_id(value: Any, where: str, remote: bool) -> str | None:
    return None if value is None else _identifier(value, where, remote)


def _name(value: Any, where: str, remote: bool) -> str:
    return _text(value, where, remote, max_bytes=MAX_NAME_BYTES)


def _sequence(value: Any, where: str, remote: bool, what: str) -> Sequence[Any]:
    if isinstance(value, str | bytes) or not isinstance(value, list | tuple):
        raise _fail(remote, where, f"expected a list{what}, got {type(value).__name__}")
    return value


def _vector(value: Any, where: str, remote: bool, dims: Sequence[int] = (1, 2, 3)) -> Vector:
    """A position: 1, 2 or 3 coordinates of at most :data:`MAX_ABS_COORDINATE_M`."""
    items = _sequence(value, where, remote, " of numbers")
    if len(items) not in dims:
        raise _fail(remote, where, f"expected {' or '.join(map(str, dims))} numbers")
    return tuple(
        _number(x, f"{where}[{k}]", remote, bound=MAX_ABS_COORDINATE_M) for k, x in enumerate(items)
    )


def _covariance(value: Any, size: int, where: str, remote: bool) -> Matrix:
    """A ``size`` x ``size`` symmetric positive semi-definite matrix with bounded entries."""
    rows_in = _sequence(value, where, remote, " of rows")
    if len(rows_in) != size:
        raise _fail(remote, where, f"expected a {size}x{size} matrix")
    rows: list[tuple[float, ...]] = []
    for i, row in enumerate(rows_in):
        cells = _sequence(row, f"{where}[{i}]", remote, " of numbers")
        if len(cells) != size:
            raise _fail(remote, where, f"expected a {size}x{size} matrix")
        rows.append(
            tuple(
                _number(x, f"{where}[{i}][{j}]", remote, bound=MAX_ABS_COVARIANCE_M2)
                for j, x in enumerate(cells)
            )
        )
    for i in range(size):
        if rows[i][i] < 0:
            raise _fail(remote, where, f"negative variance {rows[i][i]:g} at [{i}][{i}]")
        for j in range(i):
            if not math.isclose(
                rows[i][j],
                rows[j][i],
                rel_tol=COVARIANCE_SYMMETRY_RTOL,
                abs_tol=COVARIANCE_SYMMETRY_ATOL,
            ):
                raise _fail(remote, where, f"not symmetric at [{i}][{j}]")
    if size > 1:
        # Entries are at most 1e6, so nothing here can overflow.
        matrix = np.array(rows, dtype=np.float64)
        scale = float(np.max(np.abs(matrix)))
        smallest = float(np.linalg.eigvalsh(0.5 * (matrix + matrix.T))[0])
        if smallest < -COVARIANCE_PSD_RTOL * scale:
            raise _fail(
                remote, where, f"not positive semi-definite (smallest eigenvalue {smallest:.3g})"
            )
    return tuple(rows)


def _distributions(
    value: Any, where: str, remote: bool, *, at_least: int = 0
) -> dict[str, Distribution]:
    """A map of component name to distribution (at most :data:`MAX_COMPONENTS`)."""
    if not isinstance(value, Mapping):
        raise _fail(remote, where, "expected a map of name -> distribution")
    if not at_least <= len(value) <= MAX_COMPONENTS:
        raise _fail(
            remote,
            where,
            f"expected {at_least} to {MAX_COMPONENTS} components, got {len(value)}",
        )
    out: dict[str, Distribution] = {}
    for name, spec in value.items():
        key = _name(name, f"{where} name", remote)
        try:
            out[key] = from_dict(spec)
        except DistributionError as err:
            raise _fail(remote, where, f"component {short_repr(key)}: {err}") from err
    return out


def _target_kind(value: Any, where: str, remote: bool) -> TargetKind:
    if value == "robot":
        return "robot"
    if value == "landmark":
        return "landmark"
    raise _fail(remote, where, f"expected 'robot' or 'landmark', got {short_repr(value)}")


def _map(value: Any, where: str, remote: bool, *, max_len: int | None = None) -> Mapping[Any, Any]:
    if not isinstance(value, Mapping):
        raise _fail(remote, where, f"expected a map, got {type(value).__name__}")
    if max_len is not None and len(value) > max_len:
        raise _fail(remote, where, f"more than {max_len} entries ({len(value)})")
    return value


def _list(value: Any, where: str, remote: bool, *, max_len: int) -> Sequence[Any]:
    items = _sequence(value, where, remote, "")
    if len(items) > max_len:
        raise _fail(remote, where, f"more than {max_len} entries ({len(items)})")
    return items


def _field(body: Mapping[Any, Any], name: str, where: str, remote: bool) -> Any:
    if name not in body:
        raise _fail(remote, f"{where}.{name}", f"missing field {name!r}")
    return body[name]


def _stamp(value: Any, where: str, remote: bool) -> float:
    return _number(value, where, remote, bound=MAX_ABS_STAMP_S)


def _construct(cls: type[_M], **fields: Any) -> _M:
    """Build a frozen message from already validated fields (no second validation pass)."""
    obj = object.__new__(cls)
    obj.__dict__.update(fields)  # what the frozen dataclass's __init__ stores, in one call
    return obj


def _dists_out(dists: Mapping[str, Distribution]) -> dict[str, Any]:
    return {name: d.to_dict() for name, d in sorted(dists.items())}


# -- messages ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Message:
    """Base of every message kind."""

    kind: ClassVar[str] = ""

    def __post_init__(self) -> None:
        # Building a message validates it exactly as a received one (LocalProtocolError), so
        # what we publish is always something every peer accepts: finite, bounded, encodable.
        try:
            type(self).from_body(self.body(), remote=False)
        except LocalProtocolError:
            raise
        except Exception as err:  # a field of the wrong shape that body() cannot even write
            raise LocalProtocolError(
                f"{self.kind}: cannot be built ({type(err).__name__}: {short_repr(str(err))})"
            ) from err

    def body(self) -> dict[str, Any]:
        """The msgpack-ready body map."""
        raise NotImplementedError

    @classmethod
    def from_body(cls, body: Mapping[str, Any], *, remote: bool = True) -> Message:
        """Validate ``body`` and build the message."""
        raise NotImplementedError


# The wire types of a detection's and an edge's fields, as msgspec checks them while decoding a
# detections or edges message in one pass (``_decode_detections``, ``_decode_edges`` below).
# Type checkers see them as what they are to the code (a map of names to any
# :class:`Distribution`, a vector, a matrix); msgspec needs the tagged union of the concrete
# kinds, and the bounds.
_WireId: TypeAlias = Annotated[str, msgspec.Meta(max_length=MAX_ID_BYTES)]
_WireName: TypeAlias = Annotated[str, msgspec.Meta(max_length=MAX_NAME_BYTES)]
_WireCounter: TypeAlias = Annotated[int, msgspec.Meta(ge=0, le=MAX_COUNTER)]
_WireStamp: TypeAlias = Annotated[float, msgspec.Meta(ge=-MAX_ABS_STAMP_S, le=MAX_ABS_STAMP_S)]
if TYPE_CHECKING:
    _WireError: TypeAlias = Mapping[str, Distribution]
    _WireCost: TypeAlias = Mapping[str, Distribution]
    _WirePosition: TypeAlias = Vector
    _WireCovariance: TypeAlias = Matrix
else:
    _WireError = Annotated[
        dict[_WireName, Constant | Uniform | Normal | Empirical],
        msgspec.Meta(min_length=1, max_length=MAX_COMPONENTS),
    ]
    _WireCost = Annotated[
        dict[_WireName, Constant | Uniform | Normal | Empirical],
        msgspec.Meta(max_length=MAX_COMPONENTS),
    ]
    _WirePosition = Annotated[
        tuple[
            Annotated[float, msgspec.Meta(ge=-MAX_ABS_COORDINATE_M, le=MAX_ABS_COORDINATE_M)], ...
        ],
        msgspec.Meta(min_length=1, max_length=3),
    ]
    _WireCovariance = Annotated[
        tuple[
            Annotated[
                tuple[
                    Annotated[
                        float, msgspec.Meta(ge=-MAX_ABS_COVARIANCE_M2, le=MAX_ABS_COVARIANCE_M2)
                    ],
                    ...,
                ],
                msgspec.Meta(min_length=1, max_length=3),
            ],
            ...,
        ],
        msgspec.Meta(min_length=1, max_length=3),
    ]


class Detection(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One sensed target in the robot's body frame (x forward, y left, z up; metres).

    A frozen record (a :class:`msgspec.Struct`, so that a detections message decodes into it
    directly); built in code it checks nothing: a :class:`Detections` message holding it does.
    """

    target: _WireId
    config: _WireName
    position: _WirePosition
    covariance: _WireCovariance
    stamp: _WireStamp
    error: _WireCost | None = None
    cost: _WireCost | None = None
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
            config=_name(_field(data, "config", where, remote), f"{where}.config", remote),
            position=position,
            covariance=_covariance(
                _field(data, "covariance", where, remote),
                len(position),
                f"{where}.covariance",
                remote,
            ),
            stamp=_stamp(_field(data, "stamp", where, remote), f"{where}.stamp", remote),
            error=None if error is None else _distributions(error, f"{where}.error", remote),
            cost=None if cost is None else _distributions(cost, f"{where}.cost", remote),
            target_kind=_target_kind(
                data.get("target_kind", "robot"), f"{where}.target_kind", remote
            ),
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
        items = _list(
            _field(body, "detections", k, remote), f"{k}.detections", remote, max_len=MAX_DETECTIONS
        )
        yaw_std = _number(
            body.get("yaw_std_rad", 0.0),
            f"{k}.yaw_std_rad",
            remote,
            bound=MAX_ANGLE_STD_RAD,
            low=0.0,
        )
        detections = tuple(
            Detection.from_wire(item, f"{k}.detections[{n}]", remote)
            for n, item in enumerate(items)
        )
        return _construct(
            cls,
            robot=_identifier(_field(body, "robot", k, remote), f"{k}.robot", remote),
            stamp=_stamp(_field(body, "stamp", k, remote), f"{k}.stamp", remote),
            yaw_rad=_number(
                _field(body, "yaw_rad", k, remote), f"{k}.yaw_rad", remote, bound=MAX_ABS_ANGLE_RAD
            ),
            detections=detections,
            yaw_std_rad=yaw_std,
        )


class EdgeReport(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One outgoing monitoring edge: this robot can sense ``target`` with ``config``.

    A frozen record (a :class:`msgspec.Struct`, so that an edges message decodes into it
    directly); built in code it checks nothing, as a dataclass would: an :class:`Edges` message
    holding it does.
    """

    target: _WireId
    config: _WireName
    error: _WireError
    cost: _WireCost = msgspec.field(default_factory=dict)
    distance_m: Annotated[float, msgspec.Meta(ge=0.0, le=MAX_DISTANCE_M)] | None = None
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
        fast = _plain_edge(item)
        if fast is not None:
            return fast
        data = _map(item, where, remote)
        error = _distributions(
            _field(data, "error", where, remote), f"{where}.error", remote, at_least=1
        )
        distance = data.get("distance_m")
        return EdgeReport(
            target=_identifier(_field(data, "target", where, remote), f"{where}.target", remote),
            config=_name(_field(data, "config", where, remote), f"{where}.config", remote),
            error=error,
            cost=_distributions(data.get("cost", {}), f"{where}.cost", remote),
            distance_m=None
            if distance is None
            else _number(distance, f"{where}.distance_m", remote, bound=MAX_DISTANCE_M, low=0.0),
            target_kind=_target_kind(
                data.get("target_kind", "robot"), f"{where}.target_kind", remote
            ),
        )


# -- the checked path's shortcut for a plain edge ----------------------------------------------
#
# Every edges message an agent builds is validated as a received one, and so is every payload
# the one-pass decoder below declines: the common case is checked with exact types and plain
# comparisons first. The shortcut accepts a subset of what the checked path accepts and builds
# the same values; anything else -- a wrong type, a bound crossed, a non-ASCII name, an
# empirical distribution -- returns ``None``, and the checked path gives the verdict and its
# message.
# ``tests/unit/test_messages_edges_fast.py`` checks both paths agree on valid and hostile items.

_PARAMETER_BOUND = MAX_ABS_PARAMETER


def _plain_distributions(value: Any, at_least: int) -> dict[str, Distribution] | None:
    """A map of parametric distributions with plain, in-range fields, else ``None``."""
    if type(value) is not dict or not at_least <= len(value) <= MAX_COMPONENTS:
        return None
    out: dict[str, Distribution] = {}
    distribution: Distribution
    a: Any
    b: Any
    bound = _PARAMETER_BOUND
    # Exact types (no bool); NaN fails every comparison; ints are compared exactly.
    for name, spec in value.items():
        # ASCII: one byte per character, so the length is the UTF-8 size.
        if type(name) is not str or len(name) > MAX_NAME_BYTES or not name.isascii():
            return None
        if type(spec) is not dict:
            return None
        kind = spec.get("dist")
        if kind == "normal":  # mean, std >= 0
            a, b = spec.get("mean"), spec.get("std")
            ta, tb = type(a), type(b)
            if not (
                len(spec) == 3
                and (ta is float or ta is int)
                and (tb is float or tb is int)
                and -bound <= a <= bound
                and 0 <= b <= bound
            ):
                return None
            distribution = Normal(float(a), float(b))
        elif kind == "uniform":  # low <= high
            a, b = spec.get("low"), spec.get("high")
            ta, tb = type(a), type(b)
            if not (
                len(spec) == 3
                and (ta is float or ta is int)
                and (tb is float or tb is int)
                and -bound <= a <= b <= bound
            ):
                return None
            distribution = Uniform(float(a), float(b))
        elif kind == "constant":
            a = spec.get("value")
            ta = type(a)
            if not (len(spec) == 2 and (ta is float or ta is int) and -bound <= a <= bound):
                return None
            distribution = Constant(float(a))
        else:  # empirical, unknown, or not a string: the checked path
            return None
        out[name] = distribution
    return out


def _plain_edge(item: Any) -> EdgeReport | None:
    """:meth:`EdgeReport.from_wire` for a plain, valid item, else ``None`` (see above)."""
    if type(item) is not dict:
        return None
    target = item.get("target")
    config = item.get("config")
    if (
        type(target) is not str
        or len(target) > MAX_ID_BYTES
        or not target.isascii()
        or not is_valid_chunk(target)
        or type(config) is not str
        or len(config) > MAX_NAME_BYTES
        or not config.isascii()
    ):
        return None
    error = _plain_distributions(item.get("error"), 1)
    if error is None:
        return None
    cost = _plain_distributions(item.get("cost", {}), 0)
    if cost is None:
        return None
    distance: Any = item.get("distance_m")
    if distance is not None:
        number_type = type(distance)
        if (number_type is not float and number_type is not int) or not (
            0.0 <= distance <= MAX_DISTANCE_M
        ):
            return None
        distance = float(distance)
    raw_kind = item.get("target_kind", "robot")
    target_kind: TargetKind
    if raw_kind == "robot":
        target_kind = "robot"
    elif raw_kind == "landmark":
        target_kind = "landmark"
    else:
        return None
    return EdgeReport(target, config, error, cost, distance, target_kind)


@dataclass(frozen=True)
class Edges(Message):
    """A robot's outgoing monitoring edges (complete list; ``seq`` increases per change).

    ``term`` is the term of the control graph the robot follows (0: none, or a v1 agent): it
    tells a coordinator that a newer term exists somewhere (docs/protocol.md, "Fencing").
    """

    robot: str
    stamp: float
    seq: int
    edges: tuple[EdgeReport, ...] = ()
    term: int = 0
    kind: ClassVar[str] = "edges"

    def body(self) -> dict[str, Any]:  # noqa: D102
        return {
            "robot": self.robot,
            "stamp": self.stamp,
            "seq": self.seq,
            "edges": [e.to_wire() for e in self.edges],
            "term": self.term,
        }

    @classmethod
    def from_body(cls, body: Mapping[str, Any], *, remote: bool = True) -> Edges:  # noqa: D102
        k = cls.kind
        robot = _identifier(_field(body, "robot", k, remote), f"{k}.robot", remote)
        seq = _integer(_field(body, "seq", k, remote), f"{k}.seq", remote, low=0, high=MAX_SEQ)
        stamp = _stamp(_field(body, "stamp", k, remote), f"{k}.stamp", remote)
        items = _list(_field(body, "edges", k, remote), f"{k}.edges", remote, max_len=MAX_EDGES)
        edges = tuple(
            EdgeReport.from_wire(item, f"{k}.edges[{n}]", remote) for n, item in enumerate(items)
        )
        seen = set()
        for edge in edges:
            if edge.target == robot:
                raise _fail(
                    remote, f"{k}.edges", f"robot {short_repr(robot)} reports an edge to itself"
                )
            if (edge.target, edge.config) in seen:
                raise _fail(
                    remote,
                    f"{k}.edges",
                    f"duplicate edge to {short_repr(edge.target)} ({short_repr(edge.config)})",
                )
            seen.add((edge.target, edge.config))
        term = _integer(body.get("term", 0), f"{k}.term", remote, low=0, high=MAX_TERM)
        return _construct(cls, robot=robot, stamp=stamp, seq=seq, edges=edges, term=term)


# -- decoding an edges message in one pass (msgspec) ------------------------------------------
#
# What a coordinator does with every robot's heartbeat (1000 robots at 1 Hz). The wire schema
# below states the checked path's types and bounds; msgspec checks them in C while it decodes,
# building the distributions themselves (protocol.distributions: tagged, constrained structs).
# What the schema cannot say is checked after it: ids are valid key chunks, names are ASCII (so
# their length is their size in UTF-8), no self-edge, no duplicate pair. Anything it declines --
# whatever msgspec rejects, a non-ASCII name, a payload large enough for the re-encoding check
# -- goes to the checked path (msgpack, then Edges.from_body), which gives the verdict and its
# message as before. Every record forbids unknown fields: msgspec would skip them without
# checking that their strings are valid UTF-8, where msgpack rejects the payload; a newer
# peer's extra field is decoded (and ignored) by the checked path.
# ``tests/unit/test_messages_edges_decoder.py`` checks that both paths agree on valid and
# hostile payloads.


class _WireEdges(msgspec.Struct, forbid_unknown_fields=True):
    robot: _WireId
    stamp: Annotated[float, msgspec.Meta(ge=-MAX_ABS_STAMP_S, le=MAX_ABS_STAMP_S)]
    seq: _WireCounter
    edges: Annotated[list[EdgeReport], msgspec.Meta(max_length=MAX_EDGES)]
    term: _WireCounter = 0


class _WireEdgesEnvelope(msgspec.Struct, forbid_unknown_fields=True):
    v: Literal[1]  # VERSION: the integer (msgspec takes no bool or float for it)
    kind: Literal["edges"]
    body: _WireEdges


_EDGES_DECODER = msgspec.msgpack.Decoder(_WireEdgesEnvelope)


def _valid_ascii_ids(ids: Sequence[str]) -> bool:
    r"""Whether each of ``ids`` is an ASCII id (:func:`~protocol.keys.is_valid_chunk`), in bulk.

    One check of their concatenation finds any forbidden character; ``"\x00"`` (itself
    forbidden) marks where each id starts, to find an empty one or one starting with ``@``.
    ASCII, and at most :data:`MAX_ID_BYTES` characters (the schema's bound), is at most that
    many bytes of UTF-8.
    """
    if not ids:
        return True
    joined = "".join(ids)
    marked = "\x00" + "\x00".join(ids)
    return (
        joined.isascii()
        and is_valid_chunk(joined)
        and "\x00@" not in marked
        and "\x00\x00" not in marked
        and not marked.endswith("\x00")
    )


def _decode_edges(payload: bytes) -> Edges | None:
    """The edges message in ``payload`` if the one-pass decoder accepts it, else ``None``."""
    try:
        body = _EDGES_DECODER.decode(payload).body
    except Exception:  # a validation error, malformed msgpack, too deep: the checked path says
        return None
    robot, edges = body.robot, body.edges
    targets = [edge.target for edge in edges]
    names = [name for edge in edges for name in (edge.config, *edge.error, *edge.cost)]
    if (
        robot in targets  # an edge to itself
        or len({(edge.target, edge.config) for edge in edges}) != len(edges)  # a duplicate
        or not _valid_ascii_ids([robot, *targets])
        or not "".join(names).isascii()
    ):
        return None
    return _construct(
        Edges, robot=robot, stamp=body.stamp, seq=body.seq, edges=tuple(edges), term=body.term
    )


# -- decoding a detections message in one pass (msgspec) -------------------------------------
#
# What every agent does ten times a second. As for edges: the schema (``Detection``'s fields,
# the body below) is checked by msgspec while it decodes; ids, ASCII names and each covariance's
# shape, symmetry, variances and positive semi-definiteness after it (the smallest eigenvalue of
# a 2x2 matrix in closed form, those of a message's 3x3 matrices in one call). One near the
# checked path's limit is left to it (``_PSD_MARGIN``), so that rounding cannot make the paths
# differ.
# ``tests/unit/test_messages_detections_decoder.py`` checks both paths agree.


class _WireDetections(msgspec.Struct, forbid_unknown_fields=True):
    robot: _WireId
    stamp: _WireStamp
    yaw_rad: Annotated[float, msgspec.Meta(ge=-MAX_ABS_ANGLE_RAD, le=MAX_ABS_ANGLE_RAD)]
    detections: Annotated[list[Detection], msgspec.Meta(max_length=MAX_DETECTIONS)]
    yaw_std_rad: Annotated[float, msgspec.Meta(ge=0.0, le=MAX_ANGLE_STD_RAD)] = 0.0


class _WireDetectionsEnvelope(msgspec.Struct, forbid_unknown_fields=True):
    v: Literal[1]  # VERSION: the integer (msgspec takes no bool or float for it)
    kind: Literal["detections"]
    body: _WireDetections


_DETECTIONS_DECODER = msgspec.msgpack.Decoder(_WireDetectionsEnvelope)

_PSD_MARGIN = 0.5
"""The one-pass decoder takes a covariance whose smallest eigenvalue is no lower than this
fraction of the checked path's limit (``-COVARIANCE_PSD_RTOL * max|cov|``): computed in closed
form, or for a stack of matrices, it differs from the checked path's by rounding (a few 1e-16 of
the scale), a million times less than the margin."""


def _plain_covariances(records: Iterable[tuple[Vector, Matrix]]) -> bool:
    """Whether every covariance is one :func:`_covariance` accepts (else unsure).

    ``records`` are ``(vector, covariance)`` pairs: the covariance must be of the vector's size.
    """
    stacks: dict[int, list[Matrix]] = {}
    isclose = math.isclose
    for vector, covariance in records:
        size = len(vector)
        if len(covariance) != size:
            return False
        for i, row in enumerate(covariance):
            if len(row) != size or row[i] < 0:
                return False
            for j in range(i):
                if not isclose(
                    row[j],
                    covariance[j][i],
                    rel_tol=COVARIANCE_SYMMETRY_RTOL,
                    abs_tol=COVARIANCE_SYMMETRY_ATOL,
                ):
                    return False
        if size == 2:
            # The smallest eigenvalue of the symmetric part in closed form: within a few
            # rounding errors of the scale of what the checked path's eigvalsh gives.
            (a, b), (b2, c) = covariance
            off = 0.5 * (b + b2)
            smallest = 0.5 * (a + c) - math.sqrt((0.5 * (a - c)) ** 2 + off * off)
            limit = COVARIANCE_PSD_RTOL * max(a, c, abs(b), abs(b2))  # a, c >= 0
            if smallest < -_PSD_MARGIN * limit:
                return False
        elif size == 3:
            stacks.setdefault(size, []).append(covariance)
    for matrices in stacks.values():
        stack = np.array(matrices, dtype=np.float64)
        scale = np.max(np.abs(stack), axis=(1, 2))
        lowest = np.linalg.eigvalsh(0.5 * (stack + stack.transpose(0, 2, 1)))[:, 0]
        if not bool(np.all(lowest >= -_PSD_MARGIN * COVARIANCE_PSD_RTOL * scale)):
            return False
    return True


def _decode_detections(payload: bytes) -> Detections | None:
    """The detections message in ``payload`` if the one-pass decoder accepts it, else ``None``."""
    try:
        body = _DETECTIONS_DECODER.decode(payload).body
    except Exception:  # a validation error, malformed msgpack, too deep: the checked path says
        return None
    detections = body.detections
    names = [
        name
        for detection in detections
        for name in (detection.config, *(detection.error or ()), *(detection.cost or ()))
    ]
    if (
        not _valid_ascii_ids([body.robot, *[detection.target for detection in detections]])
        or not "".join(names).isascii()
        or not _plain_covariances((d.position, d.covariance) for d in detections)
    ):
        return None
    return _construct(
        Detections,
        robot=body.robot,
        stamp=body.stamp,
        yaw_rad=body.yaw_rad,
        detections=tuple(detections),
        yaw_std_rad=body.yaw_std_rad,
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
    term: int = 0
    estimator: PoseEstimator = "tree"
    kind: ClassVar[str] = "pose"

    def __post_init__(self) -> None:
        if not _plain_pose(self):  # (what an agent builds, checked in one pass)
            super().__post_init__()  # anything else: the checked path, with its verdict

    @property
    def version(self) -> tuple[int, int]:
        """``(term, epoch)`` of the control graph this pose was computed in."""
        return (self.term, self.epoch)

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
            "term": self.term,
            **({} if self.estimator == "tree" else {"estimator": self.estimator}),
        }

    @classmethod
    def from_body(cls, body: Mapping[str, Any], *, remote: bool = True) -> Pose:  # noqa: D102
        k = cls.kind
        estimator = body.get("estimator", "tree")
        if not isinstance(estimator, str) or estimator not in POSE_ESTIMATORS:
            raise _fail(remote, f"{k}.estimator", f"unknown estimator {short_repr(estimator)}")
        state = _field(body, "state", k, remote)
        if not isinstance(state, str) or state not in POSE_STATES:
            raise _fail(remote, f"{k}.state", f"unknown state {short_repr(state)}")
        raw_position = body.get("position")
        position = None if raw_position is None else _vector(raw_position, f"{k}.position", remote)
        raw_cov = body.get("covariance")
        covariance = None
        if raw_cov is not None:
            if position is None:
                raise _fail(remote, f"{k}.covariance", "given without a position")
            covariance = _covariance(raw_cov, len(position), f"{k}.covariance", remote)
        frame = _optional_id(body.get("frame"), f"{k}.frame", remote)
        if state != "waiting" and (frame is None or position is None or covariance is None):
            article = "an" if state == "aligned" else "a"
            raise _fail(remote, k, f"{article} {state} pose needs frame, position and covariance")
        hops = _integer(_field(body, "hops", k, remote), f"{k}.hops", remote, low=0, high=MAX_HOPS)
        epoch = _integer(
            _field(body, "epoch", k, remote), f"{k}.epoch", remote, low=0, high=MAX_EPOCH
        )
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
            stamp=_stamp(_field(body, "stamp", k, remote), f"{k}.stamp", remote),
            term=_integer(body.get("term", 0), f"{k}.term", remote, low=0, high=MAX_TERM),
            estimator=estimator,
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
    term: int = 0
    kind: ClassVar[str] = "control_graph"

    @property
    def version(self) -> tuple[int, int]:
        """``(term, epoch)``: what a pose computed in this graph carries."""
        return (self.term, self.epoch)

    def order(self) -> GraphOrder:
        """The fence: ``(term, epoch, coordinator)``, the coordinator in natural id order.

        Announcements are ordered by it and a follower takes only a greater one; two different
        graphs never share it (docs/protocol.md, "Fencing").
        """
        return (self.term, self.epoch, natural_key(self.coordinator))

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
            "term": self.term,
        }

    @classmethod
    def from_body(  # noqa: D102
        cls, body: Mapping[str, Any], *, remote: bool = True
    ) -> ControlGraphMessage:
        k = cls.kind
        epoch = _integer(
            _field(body, "epoch", k, remote), f"{k}.epoch", remote, low=1, high=MAX_EPOCH
        )
        raw_parents = _map(
            _field(body, "parents", k, remote), f"{k}.parents", remote, max_len=MAX_ROBOTS
        )
        parents: dict[str, ParentLink] = {}
        for n, (robot, link) in enumerate(raw_parents.items()):
            where = f"{k}.parents[{n}]"
            robot_id = _identifier(robot, where, remote)
            data = _map(link, where, remote)
            parents[robot_id] = ParentLink(
                _identifier(_field(data, "parent", where, remote), f"{where}.parent", remote),
                _name(_field(data, "config", where, remote), f"{where}.config", remote),
            )
        raw_frames = _list(
            _field(body, "frames", k, remote), f"{k}.frames", remote, max_len=MAX_ROBOTS
        )
        frames = []
        in_frames = 0
        for n, item in enumerate(raw_frames):
            where = f"{k}.frames[{n}]"
            data = _map(item, where, remote)
            anchor_id = _identifier(
                _field(data, "anchor", where, remote), f"{where}.anchor", remote
            )
            raw_members = _list(
                _field(data, "members", where, remote),
                f"{where}.members",
                remote,
                max_len=MAX_ROBOTS,
            )
            in_frames += len(raw_members)
            if in_frames > MAX_ROBOTS:
                raise _fail(remote, f"{k}.frames", f"more than {MAX_ROBOTS} members in all frames")
            members_of = tuple(
                _identifier(m, f"{where}.members[{j}]", remote) for j, m in enumerate(raw_members)
            )
            frames.append(FrameInfo(anchor_id, members_of))
        members = tuple(
            _identifier(m, f"{k}.members[{j}]", remote)
            for j, m in enumerate(
                _list(
                    _field(body, "members", k, remote), f"{k}.members", remote, max_len=MAX_ROBOTS
                )
            )
        )
        anchor = _identifier(_field(body, "anchor", k, remote), f"{k}.anchor", remote)
        if not frames or frames[0].anchor != anchor:
            raise _fail(
                remote,
                f"{k}.frames",
                f"frames[0] must be the primary frame of anchor {short_repr(anchor)}",
            )

        def text(name: str, value: Any) -> str:
            return _text(value, f"{k}.{name}", remote, max_bytes=MAX_TEXT_BYTES)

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
            objective=text("objective", _field(body, "objective", k, remote)),
            criterion=text("criterion", _field(body, "criterion", k, remote)),
            policy=text("policy", _field(body, "policy", k, remote)),
            stamp=_stamp(_field(body, "stamp", k, remote), f"{k}.stamp", remote),
            strategy=text("strategy", body.get("strategy", "optimal")),
            term=_integer(body.get("term", 0), f"{k}.term", remote, low=0, high=MAX_TERM),
        )

    def frame_of(self, robot: str) -> FrameInfo | None:
        """The frame a robot belongs to, if any."""
        for frame in self.frames:
            if robot in frame.members or robot == frame.anchor:
                return frame
        return None


class MeasurementReport(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One of a robot's measurements for the fused estimator: ``target - robot``, compass frame.

    ``offset`` (metres) and ``covariance`` (m^2, symmetric positive semi-definite) are the
    filtered track of ``(target, config)``, known range bias removed when the agent corrects it.
    A frozen record (a :class:`msgspec.Struct`, so that a measurements message decodes into it
    directly); built in code it checks nothing: a :class:`Measurements` message holding it does.
    """

    target: _WireId
    config: _WireName
    offset: _WirePosition
    covariance: _WireCovariance

    def to_wire(self) -> dict[str, Any]:  # noqa: D102
        return {
            "target": self.target,
            "config": self.config,
            "offset": list(self.offset),
            "covariance": [list(row) for row in self.covariance],
        }

    @staticmethod
    def from_wire(item: Any, where: str, remote: bool) -> MeasurementReport:  # noqa: D102
        data = _map(item, where, remote)
        offset = _vector(_field(data, "offset", where, remote), f"{where}.offset", remote)
        return MeasurementReport(
            target=_identifier(_field(data, "target", where, remote), f"{where}.target", remote),
            config=_name(_field(data, "config", where, remote), f"{where}.config", remote),
            offset=offset,
            covariance=_covariance(
                _field(data, "covariance", where, remote),
                len(offset),
                f"{where}.covariance",
                remote,
            ),
        )


@dataclass(frozen=True)
class Measurements(Message):
    """A robot's measurements, for the fused estimator (docs/fusion.md); one set per round."""

    robot: str
    stamp: float
    seq: int
    measurements: tuple[MeasurementReport, ...] = ()
    kind: ClassVar[str] = "measurements"

    def body(self) -> dict[str, Any]:  # noqa: D102
        return {
            "robot": self.robot,
            "stamp": self.stamp,
            "seq": self.seq,
            "measurements": [m.to_wire() for m in self.measurements],
        }

    @classmethod
    def from_body(cls, body: Mapping[str, Any], *, remote: bool = True) -> Measurements:  # noqa: D102
        k = cls.kind
        robot = _identifier(_field(body, "robot", k, remote), f"{k}.robot", remote)
        items = _list(
            _field(body, "measurements", k, remote), f"{k}.measurements", remote, max_len=MAX_EDGES
        )
        measurements = tuple(
            MeasurementReport.from_wire(item, f"{k}.measurements[{n}]", remote)
            for n, item in enumerate(items)
        )
        seen: set[tuple[str, str]] = set()
        dims = {len(m.offset) for m in measurements}
        if len(dims) > 1:
            raise _fail(remote, f"{k}.measurements", "offsets of different dimensions")
        for m in measurements:
            if m.target == robot:
                raise _fail(
                    remote, f"{k}.measurements", f"robot {short_repr(robot)} measures itself"
                )
            if (m.target, m.config) in seen:
                raise _fail(
                    remote,
                    f"{k}.measurements",
                    f"duplicate measurement of {short_repr(m.target)} ({short_repr(m.config)})",
                )
            seen.add((m.target, m.config))
        seq = _integer(_field(body, "seq", k, remote), f"{k}.seq", remote, low=0, high=MAX_SEQ)
        return _construct(
            cls,
            robot=robot,
            stamp=_stamp(_field(body, "stamp", k, remote), f"{k}.stamp", remote),
            seq=seq,
            measurements=measurements,
        )


# -- decoding a measurements message in one pass (msgspec) -----------------------------------
#
# What a fused agent does with every peer's measurement set, every round. As for detections:
# the schema (``MeasurementReport``'s fields, the body below) is checked by msgspec while it
# decodes; ids, ASCII configs, offsets of one dimension, no self-measurement, no duplicate pair
# and each covariance (``_plain_covariances``) after it. Anything declined takes the checked
# path (msgpack, then Measurements.from_body), which gives the verdict and its message.
# ``tests/unit/test_messages_measurements_decoder.py`` checks both paths agree.


class _WireMeasurements(msgspec.Struct, forbid_unknown_fields=True):
    robot: _WireId
    stamp: _WireStamp
    seq: _WireCounter
    measurements: Annotated[list[MeasurementReport], msgspec.Meta(max_length=MAX_EDGES)]


class _WireMeasurementsEnvelope(msgspec.Struct, forbid_unknown_fields=True):
    v: Literal[1]  # VERSION: the integer (msgspec takes no bool or float for it)
    kind: Literal["measurements"]
    body: _WireMeasurements


_MEASUREMENTS_DECODER = msgspec.msgpack.Decoder(_WireMeasurementsEnvelope)


def _decode_measurements(payload: bytes) -> Measurements | None:
    """The measurements message in ``payload`` if the one-pass decoder accepts it, else ``None``."""
    try:
        body = _MEASUREMENTS_DECODER.decode(payload).body
    except Exception:  # a validation error, malformed msgpack, too deep: the checked path says
        return None
    robot, reports = body.robot, body.measurements
    targets = [m.target for m in reports]
    if (
        robot in targets  # a robot measuring itself
        or len({(m.target, m.config) for m in reports}) != len(reports)  # a duplicate
        or len({len(m.offset) for m in reports}) > 1  # offsets of different dimensions
        or not _valid_ascii_ids([robot, *targets])
        or not "".join([m.config for m in reports]).isascii()
        or not _plain_covariances((m.offset, m.covariance) for m in reports)
    ):
        return None
    return _construct(
        Measurements, robot=robot, stamp=body.stamp, seq=body.seq, measurements=tuple(reports)
    )


# -- a pose in one pass (msgspec), and a pose built here checked without a second pass --------
#
# Every agent decodes its local anchor's pose and builds its own at its detection rate. The
# schema below is checked by msgspec while it decodes; ids, the state's needs and the covariance
# after it (``_plain_covariances``). A pose built in code is checked the same way on its plain
# fields (``_plain_pose``) and otherwise by the checked path, which gives the verdict and text.
# ``tests/unit/test_messages_pose_paths.py`` checks both paths agree.


class _WirePose(msgspec.Struct, forbid_unknown_fields=True):
    robot: _WireId
    epoch: Annotated[int, msgspec.Meta(ge=0, le=MAX_EPOCH)]
    hops: Annotated[int, msgspec.Meta(ge=0, le=MAX_HOPS)]
    state: Literal["aligned", "waiting", "stale"]
    stamp: _WireStamp
    frame: _WireId | None = None
    parent: _WireId | None = None
    position: _WirePosition | None = None
    covariance: _WireCovariance | None = None
    term: Annotated[int, msgspec.Meta(ge=0, le=MAX_TERM)] = 0
    estimator: Literal["tree", "fused"] = "tree"


class _WirePoseEnvelope(msgspec.Struct, forbid_unknown_fields=True):
    v: Literal[1]  # VERSION: the integer (msgspec takes no bool or float for it)
    kind: Literal["pose"]
    body: _WirePose


_POSE_DECODER = msgspec.msgpack.Decoder(_WirePoseEnvelope)


def _pose_fields_ok(
    ids: list[str],
    state: str,
    frame: str | None,
    position: Vector | None,
    covariance: Matrix | None,
) -> bool:
    """What the schema leaves of a pose's checks: ids, what its state needs, its covariance."""
    if covariance is not None and position is None:
        return False
    if state != "waiting" and (frame is None or position is None or covariance is None):
        return False
    if not _valid_ascii_ids(ids):
        return False
    return covariance is None or _plain_covariances(((position or (), covariance),))


def _decode_pose(payload: bytes) -> Pose | None:
    """The pose in ``payload`` if the one-pass decoder accepts it, else ``None``."""
    try:
        body = _POSE_DECODER.decode(payload).body
    except Exception:  # a validation error, malformed msgpack, too deep: the checked path says
        return None
    ids = [body.robot, *(x for x in (body.frame, body.parent) if x is not None)]
    if not _pose_fields_ok(ids, body.state, body.frame, body.position, body.covariance):
        return None
    return _construct(
        Pose,
        robot=body.robot,
        frame=body.frame,
        epoch=body.epoch,
        parent=body.parent,
        position=body.position,
        covariance=body.covariance,
        hops=body.hops,
        state=body.state,
        stamp=body.stamp,
        term=body.term,
        estimator=body.estimator,
    )


def _plain_floats(values: Any, bound: float) -> bool:
    """Whether ``values`` is a tuple of 1 to 3 floats (not ints, not NaN) within ``bound``."""
    return (
        type(values) is tuple
        and 1 <= len(values) <= 3
        and all(type(x) is float and -bound <= x <= bound for x in values)
    )


def _plain_counter(value: Any, high: int) -> bool:
    return type(value) is int and 0 <= value <= high


def _one_of(value: Any, choices: tuple[str, ...]) -> bool:
    return type(value) is str and value in choices


def _plain_pose(pose: Pose) -> bool:
    """Whether ``pose``'s fields are plain values the checked path surely accepts (else unsure)."""
    ids = [pose.robot, *(x for x in (pose.frame, pose.parent) if x is not None)]
    position, covariance = pose.position, pose.covariance
    return (
        all(type(x) is str and len(x) <= MAX_ID_BYTES for x in ids)
        and _one_of(pose.state, POSE_STATES)
        and _one_of(pose.estimator, POSE_ESTIMATORS)
        and _plain_counter(pose.epoch, MAX_EPOCH)
        and _plain_counter(pose.hops, MAX_HOPS)
        and _plain_counter(pose.term, MAX_TERM)
        and type(pose.stamp) is float
        and -MAX_ABS_STAMP_S <= pose.stamp <= MAX_ABS_STAMP_S
        and (position is None or _plain_floats(position, MAX_ABS_COORDINATE_M))
        and (
            covariance is None
            or (
                type(covariance) is tuple
                and all(_plain_floats(row, MAX_ABS_COVARIANCE_M2) for row in covariance)
            )
        )
        and _pose_fields_ok(ids, pose.state, pose.frame, position, covariance)
    )


_ONE_PASS: dict[str, Callable[[bytes], Message | None]] = {
    "edges": _decode_edges,
    "detections": _decode_detections,
    "measurements": _decode_measurements,
    "pose": _decode_pose,
}
"""The kinds decoded in one pass first (the checked path decides whatever they decline)."""

_KINDS: dict[str, type[Message]] = {
    cls.kind: cls for cls in (Detections, Edges, Pose, ControlGraphMessage, Measurements)
}


def encode(message: Message) -> bytes:
    """The envelope ``{"v": 1, "kind": ..., "body": ...}`` as msgpack bytes.

    A message is validated when it is built, so this cannot fail for a :class:`Message`.
    Peers drop payloads larger than :data:`MAX_PAYLOAD_BYTES`; only a control graph can come
    close, and the largest valid one fits.
    """
    packed: bytes = msgpack.packb(
        {"v": VERSION, "kind": message.kind, "body": message.body()}, use_bin_type=True
    )
    return packed


def decode(payload: bytes, *, expected: str | None = None) -> Message:
    """Validate and decode a payload from the network.

    Whatever the bytes, the only exception is :class:`RemoteProtocolError`, and a message that
    is returned can be encoded again (:func:`encode`) to a payload that decodes equal.

    An ``expected`` edges, detections or measurements message (a coordinator's and an agent's
    steady traffic) is first decoded in one pass, validated by msgspec as it is read; whatever
    that declines is decided by the checked path below, with its messages.

    Raises
    ------
    RemoteProtocolError
        For anything that is not a valid envelope of a known kind (or not of ``expected``); its
        text starts with a stable fault kind, ``"<kind>.<field>: "`` for a bad body field.
    """
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise RemoteProtocolError(
            f"payload: {len(payload)} bytes exceed the limit of {MAX_PAYLOAD_BYTES}"
        )
    one_pass = _ONE_PASS.get(expected) if expected is not None else None
    if one_pass is not None and len(payload) <= _REENCODE_CHECK_BYTES:
        fast = one_pass(payload)  # the common case in one pass; else the checked path
        if fast is not None:
            return fast
    try:
        envelope = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as err:  # msgpack raises several unrelated types for garbage
        raise RemoteProtocolError(f"envelope: not msgpack ({type(err).__name__})") from err
    if not isinstance(envelope, Mapping):
        raise RemoteProtocolError("envelope: not a map")
    version = envelope.get("v")
    # Exactly the integer: True == 1 and 1.0 == 1 in Python, but they are not version 1.
    if type(version) is not int or version != VERSION:
        raise RemoteProtocolError(
            f"version: unsupported version {short_repr(version)} (expected the integer {VERSION})"
        )
    kind = envelope.get("kind")
    cls = _KINDS.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise RemoteProtocolError(f"kind: unknown kind {short_repr(kind)}")
    if expected is not None and kind != expected:
        raise RemoteProtocolError(f"kind: expected a {expected} message, got {kind}")
    body = envelope.get("body")
    if not isinstance(body, Mapping):
        raise RemoteProtocolError(f"{kind}: body is not a map")
    try:
        message = cls.from_body(body, remote=True)
        if len(payload) > _REENCODE_CHECK_BYTES and len(encode(message)) > MAX_PAYLOAD_BYTES:
            raise RemoteProtocolError(
                f"payload: re-encoded, it would exceed the limit of {MAX_PAYLOAD_BYTES} bytes"
            )
    except RemoteProtocolError:
        raise
    except Exception as err:  # a bug of ours or a case we did not foresee: still only a drop
        raise RemoteProtocolError(f"{kind}: invalid body ({type(err).__name__})") from err
    return message
