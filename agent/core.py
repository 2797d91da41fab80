"""The agent's sans-IO core: events in, commands out, time passed in (h11-style).

One :class:`AgentCore` per robot. It never touches Zenoh, asyncio or a clock; the runtime feeds
it :class:`Event` objects and carries out the returned :class:`~protocol.commands.Publish` /
:class:`~protocol.commands.LogLine` commands. What it does:

- **Edges.** From its perception's detections and its sensor models it maintains its outgoing
  monitoring edges (one per ``(target, config)`` seen within ``detection_timeout_s``, or within
  :data:`SIGHT_PERIODS` of the perception's own period when that is longer, at most
  :data:`MAX_TRACKS`) and publishes them at once when connectivity changes, when an edge drifts
  -- the mean or the spread of any of its error or cost distributions moves by more than
  ``drift_threshold`` (relative), or a component appears or goes; checked at most every
  ``drift_min_interval_s`` -- and otherwise every ``edges_heartbeat_s`` (the last list made, to
  the byte, unless the term we follow changed since). An edge's sensor model
  is evaluated at the median of its latest :data:`DISTANCE_SAMPLES` detections' distances.
- **Tracks.** One constant-velocity Kalman filter per ``(target, config)``
  (:class:`~agent.tracking.NeighbourTrack`), which runs only when its estimate is used: a
  detection waits in its track's queue until the track is read (:data:`PENDING_MAX`), so the
  neighbours that are not the local anchor cost no filter steps (with the fused estimator,
  every track is read at every round).
- **Control graph.** It follows announcements through a :class:`~protocol.election.GraphFollower`,
  the acceptance rule every peer shares: only from the coordinator it sees elected, only with a
  greater fence ``(term, epoch, coordinator)`` than the one it follows; its poses carry the
  graph's ``term`` and ``epoch``, and its edges the term it follows; an announcement from a
  candidate not (yet) elected is kept aside and taken up if that candidate becomes the elected
  one.
- **Hop-by-hop alignment** (thesis section 4, Algorithm 1 made distributed). The frame's anchor
  publishes itself as the origin. Any other robot, once its local anchor has published an
  ``aligned`` pose for the current epoch in the same frame, computes
  ``position = parent_position - filtered_offset_to_parent`` and publishes it with covariance
  ``P_parent + P_offset`` (the filter's, with the compass's rotation uncertainty). A landmark
  anchor is the origin by definition. Frames share compass axes, so alignment is a translation.

The alignment state machine
---------------------------
The robot's estimate is in one of three states (:class:`AlignmentState`; their values are the
wire values of :data:`protocol.messages.PoseState`):

- ``WAITING``: no position (none yet, or the control graph moved us to a chain not aligned yet).
- ``ALIGNED``: a position for the current epoch, from a fresh, aligned local anchor.
- ``STALE``: a position that is degrading -- either our chain broke (we keep the last position
  and inflate its covariance by ``stale_inflation_m2_per_s`` since the break), or our local
  anchor itself is stale (we take its already inflated covariance and add nothing on top).

Every event that may change the estimate re-evaluates it (:meth:`AgentCore._estimate`), which
yields an :class:`Estimate`, a :class:`Hold` or a :class:`NoEstimate` with its reason; accepting a
new control graph may first drop the estimate. The transitions:

============  =====================================================  ============
from          event / condition                                      to
============  =====================================================  ============
ALIGNED,      a new control graph is accepted that moves our chain   WAITING
STALE         (another local anchor or frame) and we are not the
              new frame's anchor: the estimate is dropped
any           :class:`Estimate` from an aligned local anchor (or we  ALIGNED
              are the anchor, or the anchor is a landmark)
any           :class:`Estimate` from a stale local anchor            STALE
ALIGNED       :class:`Hold`: a new epoch keeps our chain, but the    ALIGNED
              local anchor's pose is still of an older epoch (the
              estimate and its epoch are kept until it catches up)
ALIGNED       :class:`NoEstimate` (local anchor gone, lost from      STALE
              sight, its pose older than ``pose_timeout_s``, not
              aligned in our frame, ...): inflation starts now
STALE         :class:`NoEstimate`                                    STALE
WAITING       :class:`NoEstimate`                                    WAITING
============  =====================================================  ============

It never publishes an ``aligned`` pose in a frame it has not aligned to, nor a value outside the
bounds of :mod:`protocol.messages`: an estimate out of range (a position beyond
:data:`~protocol.messages.MAX_ABS_COORDINATE_M`, a covariance entry beyond
:data:`~protocol.messages.MAX_ABS_COVARIANCE_M2` or not positive semi-definite), or a local
anchor already :data:`~protocol.messages.MAX_HOPS` hops from its anchor, is a
:class:`NoEstimate`; a stale covariance grows up to the bound and no further. The reason of a
:class:`NoEstimate` is :attr:`AgentCore.waiting_reason`, logged once each time it changes; every
change of state or frame is logged as ``before -> after``.

When the pose is published depends on why it was re-evaluated (:class:`Trigger`): always on a
new control graph, and on any change of state, frame, epoch or local anchor; otherwise a new
:class:`Estimate` is published at most every ``min_pose_interval_s``, except on the local
anchor's pose (our position follows at our next detection), and a tick publishes the pose
(whatever it is) when none went out for ``pose_heartbeat_s``.

Hostile or broken input
-----------------------
Poses and control graphs come from peers, detections from our own perception; all are decoded
and bounded (:mod:`protocol.messages`), and nothing in them may make :meth:`AgentCore.handle`
raise. A detection whose offset or covariance, turned to north, is beyond the message bounds is
dropped (logged once); a track whose filter fails or leaves the bounds restarts from the
detection, and so does one whose detections jump by more than ``track_reset_gap_s`` on the
perception's clock (a Kalman step over such a gap says nothing). Everything kept per remote id is
bounded: :data:`MAX_TRACKS` tracks (the least recently seen go first), the poses of
:data:`MAX_POSES` robots (the local anchor's is always kept), the announcements the
:class:`~protocol.election.GraphFollower` keeps aside. An interval that started in the future
(the clock went backwards) counts as elapsed.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import re
from collections import Counter, OrderedDict, deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from agent.fusion import (
    FusionConfig,
    FusionNode,
    FusionResult,
    Measurement,
    MeasurementSet,
    correct_detection,
)
from agent.tracking import (
    FloatArray,
    NeighbourTrack,
    chi_square_gate,
    rotate_all_to_north,
    rotate_to_north,
)
from coordinator.sensors import SENSORS, SensorModel
from protocol import keys
from protocol.commands import Command, LogLine, Publish
from protocol.distributions import Distribution
from protocol.election import GraphFollower, plausible_term
from protocol.events import CoordinatorsChanged, RobotsChanged, Tick
from protocol.ids import natural_key
from protocol.messages import (
    COVARIANCE_PSD_RTOL,
    MAX_ABS_COORDINATE_M,
    MAX_ABS_COVARIANCE_M2,
    MAX_EDGES,
    MAX_HOPS,
    MAX_PAYLOAD_BYTES,
    MAX_SEQ,
    ControlGraphMessage,
    Detection,
    Detections,
    EdgeReport,
    Edges,
    LocalProtocolError,
    MeasurementReport,
    Measurements,
    Pose,
    PoseState,
    encode,
)

__all__ = [
    "MAX_POSES",
    "MAX_TRACKS",
    "AgentConfig",
    "AgentCore",
    "AlignmentState",
    "ControlGraphReceived",
    "CoordinatorsChanged",
    "DetectionsReceived",
    "Estimate",
    "EstimatorName",
    "Event",
    "Hold",
    "MeasurementsReceived",
    "NoEstimate",
    "PoseReceived",
    "RobotsChanged",
    "Tick",
    "Trigger",
]

MAX_TRACKS = MAX_EDGES
"""Most neighbour tracks (``(target, config)`` pairs) kept: every track is an edge, and an edges
message holds at most :data:`~protocol.messages.MAX_EDGES`. The least recently seen go first."""
SIGHT_PERIODS = 3.0
"""A target stays in sight for at least this many of the perception's recent periods (its
detections messages' mean gap on our clock), however short ``detection_timeout_s``: a perception
that runs slower than the timeout expects (a simulated world behind real time on a loaded
machine: 2 Hz of wall time instead of 10) must not drop every track between two of its messages."""
SIGHT_PERIOD_MAX_S = 1.0
"""Longer gaps between detections messages are silences, not the perception's period (so the
sight timeout is at most ``max(detection_timeout_s, SIGHT_PERIODS * SIGHT_PERIOD_MAX_S)``)."""
_SIGHT_PERIOD_WEIGHT = 0.2  # the newest gap's weight in the period's moving average
PENDING_MAX = 32
"""Most detections of one track kept for its filter until it is read (3.2 s at 10 Hz: longer
than ``gate_reset_s``). A track's Kalman filter runs when its estimate is used -- the local
anchor's track at every detections message, every track with the fused estimator -- and then
takes its pending detections in order, exactly as if it had taken each as it came. A track not
read for more than this many detections restarts from the ones kept: the other neighbours cost
no filter steps, and the one that becomes the local anchor starts from its last 3 s."""
_SURELY = 1.0 - 1e-9  # a bound's share below which rounding cannot carry a value past it
DISTANCE_SAMPLES = 5
"""An edge's distance (for its sensor model) is the median of this many latest detections: as
steady as the filtered distance, robust to a gross failure, and free of the filter."""
TICK_QUIET_S = 0.1
"""A tick re-evaluates only when our perception has been quiet this long (or the pose's heartbeat
is due): a detections message does all a tick does, so at 10 Hz detections an aligned agent's
10 Hz ticks cost nothing, and when the perception stops or slows the ticks take over (timeouts
are noticed at most this much later)."""
MAX_POSES = 16
"""Most other robots whose latest pose is kept (the local anchor's is always among them)."""
_MAX_UNKNOWN_CONFIGS = 64  # sensor configurations without a model that are warned about

EstimatorName = Literal["tree", "fused"]
"""``tree``: the thesis's hop-by-hop alignment through the local anchor; ``fused``: every
monitoring measurement of the team (:mod:`agent.fusion`), the tree as bootstrap and fallback."""


@dataclass(frozen=True)
class AgentConfig:
    """Per-robot settings (times in seconds of the caller's clock).

    Attributes
    ----------
    team, robot_id
        The team's name and this robot's id (key chunks).
    dims
        The team's dimensionality (1, 2 or 3); detections of another size are dropped.
    sensors
        The sensor models by configuration name, used for detections that carry no error
        distribution of their own.
    robot_type
        The robot's type name from the team file (e.g. ``type1``). The CLI resolves it into
        :attr:`sensors` (the sensor configurations mounted on that robot); the core only carries
        it, for whoever reads :attr:`AgentCore.config`.
    edges_heartbeat_s, drift_threshold, drift_min_interval_s, detection_timeout_s
        When edges are re-published and when a neighbour is no longer sensed (module docstring).
    pose_timeout_s, pose_heartbeat_s, min_pose_interval_s, stale_inflation_m2_per_s
        When the local anchor's pose is too old, when our pose is published, and how fast a stale
        covariance grows (up to :data:`~protocol.messages.MAX_ABS_COVARIANCE_M2`).
    accel_std
        The neighbour tracks' relative acceleration noise (m/s^2).
    track_reset_gap_s
        A detection further than this from its track's last one (on the perception's clock,
        either way) restarts the track instead of a Kalman step over the gap.
    estimator
        ``tree`` (the thesis) or ``fused`` (docs/fusion.md): with ``fused`` the agent publishes
        its measurements every ``measurements_interval_s``, solves the team's measurements with
        :class:`~agent.fusion.FusionNode` at each detection batch, and publishes the fused
        position and covariance when it is connected to its frame's anchor through
        measurements; otherwise (and before it has a tree estimate) it publishes the tree's.
    correct_bias
        Remove the known range bias of a sensor model that has one
        (:attr:`~coordinator.sensors.SensorModel.knows_bias`) from each detection before its
        track (:func:`~agent.fusion.correct_detection`); off by default, so that the thesis's
        figures stay as they were.
    gate_probability
        Innovation gating: a detection whose innovation statistic exceeds the chi-square
        quantile of this probability is not fused into its track (counted and logged every
        ``gate_report_s`` at most); the fused estimator's measurement gate uses the same
        probability. ``None`` (the default): no gate.
    gate_reset_s
        A track whose detections have all been rejected for this long (perception clock)
        restarts from the detection: its target really moved.
    gate_horizon_s
        The gate tests a detection against the track predicted at most this far past its last
        accepted detection (:meth:`~agent.tracking.NeighbourTrack.update`), so that a run of
        rejections does not widen the gate until a gross detection passes.
    fusion
        The fused estimator's settings (its ``gate_probability`` is replaced by ours).
    measurements_interval_s
        With ``fused``: our measurements go out at most this often (one set per round of
        detections otherwise; peers use a set for ``fusion.message_timeout_s``).
    gate_report_s
        Rejected detections are logged at most this often (one line with the counts).
    """

    team: str
    robot_id: str
    dims: int = 2
    sensors: Mapping[str, SensorModel] = field(default_factory=lambda: dict(SENSORS))
    edges_heartbeat_s: float = 1.0
    drift_threshold: float = 0.10
    drift_min_interval_s: float = 0.5
    detection_timeout_s: float = 0.6
    pose_timeout_s: float = 1.0
    pose_heartbeat_s: float = 0.25
    min_pose_interval_s: float = 0.05
    stale_inflation_m2_per_s: float = 0.01
    accel_std: float = 0.3
    robot_type: str | None = None
    track_reset_gap_s: float = 10.0
    estimator: EstimatorName = "tree"
    correct_bias: bool = False
    gate_probability: float | None = None
    gate_reset_s: float = 2.0
    gate_horizon_s: float = 0.2
    gate_report_s: float = 10.0
    measurements_interval_s: float = 0.15
    fusion: FusionConfig = field(default_factory=FusionConfig)

    def __post_init__(self) -> None:
        if self.estimator not in ("tree", "fused"):
            raise ValueError(f"estimator must be 'tree' or 'fused', got {self.estimator!r}")
        if self.gate_probability is not None and not 0.0 < self.gate_probability < 1.0:
            raise ValueError(f"gate_probability must be in (0, 1), got {self.gate_probability}")


# -- events -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class DetectionsReceived:
    """Our own perception's output."""

    message: Detections
    now: float


@dataclass(frozen=True)
class PoseReceived:
    """Another robot's pose."""

    message: Pose
    now: float


@dataclass(frozen=True)
class MeasurementsReceived:
    """Another robot's measurements (the fused estimator's input; ignored by ``tree``)."""

    message: Measurements
    now: float


@dataclass(frozen=True)
class ControlGraphReceived:
    """An announcement from some coordinator (filtered by the acceptance rule)."""

    message: ControlGraphMessage
    now: float


Event = (
    Tick
    | DetectionsReceived
    | PoseReceived
    | MeasurementsReceived
    | ControlGraphReceived
    | RobotsChanged
    | CoordinatorsChanged
)


# -- the alignment state machine --------------------------------------------------------------


class AlignmentState(enum.StrEnum):
    """The states of the robot's estimate (the values are :data:`~protocol.messages.PoseState`)."""

    WAITING = "waiting"
    ALIGNED = "aligned"
    STALE = "stale"

    @property
    def wire(self) -> PoseState:
        """The value for :attr:`protocol.messages.Pose.state`."""
        return _WIRE_STATES[self]


_WIRE_STATES: dict[AlignmentState, PoseState] = {
    AlignmentState.WAITING: "waiting",
    AlignmentState.ALIGNED: "aligned",
    AlignmentState.STALE: "stale",
}


class Trigger(enum.Enum):
    """Why the estimate is re-evaluated, which decides whether the pose is published.

    Every trigger publishes on a change of state, frame, epoch or local anchor. Beyond that:

    - ``DETECTIONS`` (our perception) and ``MEMBERSHIP`` (the live robots changed): a new
      :class:`Estimate`, at most every ``min_pose_interval_s``.
    - ``PARENT_POSE`` (our local anchor's pose): nothing more; our position follows at our next
      detection. While we are aligned through it, a pose on the same footing as the last one
      (state, frame, term, epoch, hops, sizes; only its values differ) is not re-evaluated at
      all: what its values or the time could change is seen at our next detection or tick.
    - ``NEW_GRAPH`` (a control graph was accepted): always.
    - ``TICK`` (time passes): as ``DETECTIONS``, plus the heartbeat -- the pose, whatever it is,
      when none went out for ``pose_heartbeat_s``. A tick less than :data:`TICK_QUIET_S` after
      a detections message does nothing unless the heartbeat is due.
    """

    DETECTIONS = "detections"
    MEMBERSHIP = "membership"
    PARENT_POSE = "parent pose"
    NEW_GRAPH = "new graph"
    TICK = "tick"


@dataclass(frozen=True, eq=False)
class Estimate:
    """A position for the current epoch, to adopt.

    Attributes
    ----------
    state
        ``ALIGNED``, or ``STALE`` when the local anchor is stale.
    frame
        The frame's anchor.
    parent
        The local anchor (``None`` for the frame's anchor itself).
    epoch
        The control graph's epoch.
    position_m, covariance_m2
        The position in the frame and its covariance.
    hops
        Local-anchor hops to the frame's anchor.
    fused
        Whether the position and covariance are the fused estimator's (the tree's otherwise;
        the state, frame, local anchor and hops are the tree's either way).
    """

    state: AlignmentState
    frame: str
    parent: str | None
    epoch: int
    position_m: FloatArray
    covariance_m2: FloatArray
    hops: int
    fused: bool = False
    term: int = 0


@dataclass(frozen=True)
class Hold:
    """Keep the current estimate: a new epoch keeps our chain, the local anchor is not there yet."""


@dataclass(frozen=True)
class NoEstimate:
    """No estimate under the current control graph, and why (a sentence for the log)."""

    reason: str


EstimateResult = Estimate | Hold | NoEstimate


_Pending = tuple[Any, Any, float, tuple[float, float] | None]


@dataclass
class _Observation:
    """What we know of one ``(target, config)`` besides its filter.

    The latest detection's models, when it was seen, its recent distances, and the detections
    its filter has not taken yet (:meth:`AgentCore._track`).
    """

    target_kind: str
    error: Mapping[str, Distribution] | None
    cost: Mapping[str, Distribution] | None
    last_seen: float
    # (offset, covariance, stamp, turn), oldest first, at most PENDING_MAX: in the compass frame,
    # or in the body frame with the compass's (yaw, yaw std) to turn it by when it is taken
    pending: deque[_Pending] = field(default_factory=lambda: deque(maxlen=PENDING_MAX))
    overflowed: bool = False  # pending dropped a detection: the filter restarts from pending
    distances: deque[float] = field(default_factory=lambda: deque(maxlen=DISTANCE_SAMPLES))

    def distance_m(self) -> float:
        """The median of the latest :data:`DISTANCE_SAMPLES` detections' distances."""
        ordered = sorted(self.distances)
        middle = len(ordered) // 2
        if len(ordered) % 2:
            return ordered[middle]
        return 0.5 * (ordered[middle - 1] + ordered[middle])


_AGE = re.compile(r",? [0-9.]+ s old")  # the age in a reason ("... (aligned, 0.1 s old)")

_Snapshot = tuple[AlignmentState, str | None, int, str | None]  # state, frame, epoch, parent
# Per edge: each error and cost component's (mean, spread), by ("error" | "cost", name).
_Signature = dict[tuple[str, str], tuple[float, float]]


def _footing(pose: Pose) -> tuple[object, ...]:
    """What of a local anchor's pose decides our state (all of it but the values)."""
    position = pose.position
    return (
        pose.robot,
        pose.state,
        pose.frame,
        pose.term,
        pose.epoch,
        pose.hops,
        None if position is None else len(position),
        pose.covariance is None,
    )


def _elapsed(now: float, since: float, interval: float) -> bool:
    """Whether ``interval`` has passed since ``since`` (a start in the future counts as passed)."""
    return now - since >= interval or now < since


def _signature(report: EdgeReport) -> _Signature:
    """What the drift check watches of one edge: the mean and spread of every distribution."""
    out: _Signature = {}
    for kind, dists in (("error", report.error), ("cost", report.cost)):
        for name, dist in dists.items():
            out[(kind, name)] = (dist.mean(), dist.std())
    return out


def _drifted(before: _Signature, after: _Signature, threshold: float) -> bool:
    """Whether an edge drifted: one rule for every distribution of it.

    A component came or went, or the mean or the spread of one moved by more than ``threshold``
    relative to its previous value.
    """
    if before.keys() != after.keys():
        return True
    for key, old in before.items():
        for was, now in zip(old, after[key], strict=True):
            if abs(now - was) > threshold * max(abs(was), 1e-9):
                return True
    return False


def _all_within(values: list[float], bound: float) -> bool:
    """Whether every value is at most ``bound`` in magnitude (NaN is not).

    ``np.abs(values).max() <= bound`` on plain floats: on the few entries of an offset or a
    covariance, numpy's reductions cost ten times more than the comparisons.
    """
    return all(map(float(bound).__ge__, map(abs, values)))


def _within(values: FloatArray, bound: float) -> bool:
    """:func:`_all_within` of an array's entries."""
    return _all_within(values.ravel().tolist(), bound)


def _out_of_range(position: FloatArray, covariance: FloatArray) -> str | None:
    """Why an estimate cannot be published (the bounds of :mod:`protocol.messages`), if so.

    ``covariance`` is symmetric; the checks are those of a received pose (NaN fails them all).
    """
    return _out_of_range_rows(position.tolist(), covariance.tolist())


def _out_of_range_rows(position: list[float], covariance: list[list[float]]) -> str | None:
    """:func:`_out_of_range` of plain floats (what it computes, on a few entries, cheaply)."""
    if not _all_within(position, MAX_ABS_COORDINATE_M):
        return f"estimate out of range (position beyond {MAX_ABS_COORDINATE_M:g} m)"
    entries = [x for row in covariance for x in row]
    if not _all_within(entries, MAX_ABS_COVARIANCE_M2):
        return f"estimate out of range (covariance beyond {MAX_ABS_COVARIANCE_M2:g} m^2)"
    scale = max(map(abs, entries))  # (no NaN left: the largest magnitude, as numpy's)
    if min(covariance[i][i] for i in range(len(covariance))) < 0.0:
        return "estimate out of range (negative variance)"
    if len(covariance) == 2:  # the common case, in closed form
        (a, b), (_, c) = covariance
        smallest = 0.5 * (a + c) - math.hypot(0.5 * (a - c), b)
    elif len(covariance) == 3:
        smallest = float(np.linalg.eigvalsh(np.array(covariance))[0])
    else:
        smallest = 0.0
    if smallest < -COVARIANCE_PSD_RTOL * scale:
        return "estimate out of range (covariance not positive semi-definite)"
    return None


def measurements_message(measurements: MeasurementSet) -> Measurements:
    """The wire form of our measurement set (cut to :data:`~protocol.messages.MAX_EDGES`)."""
    return Measurements(
        robot=measurements.robot,
        stamp=measurements.stamp,
        seq=min(measurements.seq, MAX_SEQ),
        measurements=tuple(
            MeasurementReport(
                target=m.target,
                config=m.config,
                offset=tuple(float(x) for x in m.offset),
                covariance=tuple(tuple(float(x) for x in row) for row in m.covariance),
            )
            for m in measurements.measurements[:MAX_EDGES]
        ),
    )


def measurement_set(message: Measurements) -> MeasurementSet:
    """A received measurements message as :class:`~agent.fusion.FusionNode` input."""
    return MeasurementSet(
        robot=message.robot,
        stamp=message.stamp,
        seq=message.seq,
        measurements=tuple(
            Measurement(
                m.target,
                m.config,
                np.asarray(m.offset, dtype=np.float64),
                np.asarray(m.covariance, dtype=np.float64),
            )
            for m in message.measurements
        ),
    )


class AgentCore:
    """Sans-IO agent (see the module docstring)."""

    def __init__(self, config: AgentConfig) -> None:
        self.config = config
        self.robot_id = config.robot_id
        self._pose_key = keys.robot_key(config.team, config.robot_id, "pose")
        self._edges_key = keys.robot_key(config.team, config.robot_id, "edges")
        self._measurements_key = keys.robot_key(config.team, config.robot_id, "measurements")
        # The filters, each as of its last read (:meth:`_track`; :attr:`tracks` reads them all).
        self._tracks: dict[tuple[str, str], NeighbourTrack] = {}
        # In the order last seen (the least recently seen first): the tracks to evict.
        self._observed: OrderedDict[tuple[str, str], _Observation] = OrderedDict()
        self._unknown_configs: set[str] = set()
        self._logged_once: set[str] = set()  # fault kinds of our own input already logged
        self.live_robots: frozenset[str] = frozenset()
        self._follower = GraphFollower()
        # robot -> (pose, received at), the least recently received first
        self.poses: OrderedDict[str, tuple[Pose, float]] = OrderedDict()
        self._edges_seq = 0
        self._edges_published: dict[tuple[str, str], _Signature] | None = None
        self._edges_sent: tuple[int, bytes] | None = None  # (term, payload) of the last list made
        self._edges_last_time = -math.inf
        self._edges_last_drift = -math.inf
        self._detections_at: float | None = None  # our clock at the latest detections message
        self._detections_period: float | None = None  # their mean gap (sight_timeout_s)
        # Our own estimate.
        self.state = AlignmentState.WAITING
        self.frame: str | None = None
        self.epoch = 0
        self.term = 0  # with epoch: the control graph our estimate is in (Pose.version)
        self.parent: str | None = None
        self.position: FloatArray | None = None
        self.covariance: FloatArray | None = None
        self.hops = 0
        self._stale_since: float | None = None
        # The footing (_footing) of the local anchor's pose we last re-evaluated on: a pose on the
        # same footing while we are aligned through it changes no state, and our position is
        # recomputed at our next detection (Trigger.PARENT_POSE publishes nothing more).
        self._parent_footing: tuple[object, ...] | None = None
        self._estimate_key: tuple[str, str] | None = None  # the track of our latest estimate
        self._last_pose_time = -math.inf
        self.yaw_rad = 0.0
        self.yaw_std_rad = 0.0
        self._perception_stamp: float | None = None
        self.waiting_reason: str | None = None
        self._reported_reason: str | None = None
        # Innovation gating of the tracks.
        self._gate = (
            None
            if config.gate_probability is None
            else chi_square_gate(config.gate_probability, config.dims)
        )
        # What the gates rejected, as far as the filters have taken their detections (the
        # properties without the underscore bring every track up to date first).
        self._gated: Counter[tuple[str, str]] = Counter()  # rejected detections per track key
        self._gated_total = 0
        self._gate_restarts = 0  # tracks restarted after gate_reset_s of rejections
        self._gated_reported = 0
        self._gate_report_time = -math.inf
        # The fused estimator (None with the tree).
        self.fusion: FusionNode | None = None
        if config.estimator == "fused":
            fusion_config = dataclasses.replace(
                config.fusion, gate_probability=config.gate_probability
            )
            self.fusion = FusionNode(config.robot_id, config.dims, fusion_config)
        # Detections are turned to north when their track takes them (the tree reads one track
        # a message); the fused estimator reads every track every round: turned all at once.
        self._turn_late = self.fusion is None
        self.fusion_result: FusionResult | None = None
        self._fusion_epoch: int | None = None  # the epoch fusion_result was computed under
        self._fusion_time = -math.inf
        self._fusion_reported: str | None = None
        self._measurements_last_time = -math.inf
        self.measurements_gated_total = 0  # measurements the fusion gate dropped, all rounds
        self.estimator_used: EstimatorName = "tree"  # what the current estimate came from

    @property
    def graph(self) -> ControlGraphMessage | None:
        """The control graph we follow (the last accepted announcement)."""
        return self._follower.current

    @property
    def live_coordinators(self) -> frozenset[str]:
        """The live coordinator candidates."""
        return self._follower.live_candidates

    # -- entry point ------------------------------------------------------------------------
    def handle(self, event: Event) -> list[Command]:
        """Feed one event; return what to do."""
        out: list[Command] = []
        if isinstance(event, DetectionsReceived):
            self._on_detections(event.message, event.now, out)
        elif isinstance(event, PoseReceived):
            self._on_pose(event.message, event.now, out)
        elif isinstance(event, MeasurementsReceived):
            if self.fusion is not None:
                self.fusion.receive(measurement_set(event.message), event.now)
        elif isinstance(event, ControlGraphReceived):
            if self._follower.offer(event.message, event.now):
                self._follow_graph(event.now, out)
            elif not plausible_term(event.message.term, event.now):
                self._log_once(
                    "implausible term",
                    "warning",
                    f"ignored a control graph from {event.message.coordinator}: its term is more "
                    "than a day ahead of our clock (a forgery, or clocks not set; logged once)",
                    out,
                )
        elif isinstance(event, RobotsChanged):
            self.live_robots = event.live
            if self.fusion is not None:
                for robot in self.fusion.senders:
                    if robot not in event.live:
                        self.fusion.forget(robot)
            self._reevaluate(event.now, Trigger.MEMBERSHIP, out)
        elif isinstance(event, CoordinatorsChanged):
            if self._follower.candidates_changed(event.live):
                self._follow_graph(event.now, out)
        elif not self._perception_busy(event.now):
            self._expire_tracks(event.now)
            self._maybe_publish_edges(event.now, out)
            self._reevaluate(event.now, Trigger.TICK, out)
        return out

    def _perception_busy(self, now: float) -> bool:
        """Whether a tick at ``now`` has nothing to add to the latest detections message.

        One came less than :data:`TICK_QUIET_S` ago (our clock) and did all a tick does --
        expiry, edges, the estimate and its pose -- and the pose's heartbeat is not due.
        """
        last = self._detections_at
        return (
            last is not None
            and 0.0 <= now - last < TICK_QUIET_S
            and not _elapsed(now, self._last_pose_time, self.config.pose_heartbeat_s)
        )

    # -- perception -------------------------------------------------------------------------
    def _on_detections(self, message: Detections, now: float, out: list[Command]) -> None:
        self._note_period(now)
        self.yaw_rad, self.yaw_std_rad = message.yaw_rad, message.yaw_std_rad
        self._perception_stamp = message.stamp
        dims = self.config.dims
        me = self.robot_id
        batch = [d for d in message.detections if len(d.position) == dims and d.target != me]
        turned = self._turned_late if self._turn_late else self._turned_to_north
        offsets, covariances, turns, distances, sane = turned(batch, message)
        k = 0
        for detection in message.detections:
            if len(detection.position) != dims:
                self._log_once(
                    f"dims {len(detection.position)}",
                    "warning",
                    f"detection of {detection.target} has {len(detection.position)} "
                    f"coordinates, this team is {dims}D; dropped (logged once)",
                    out,
                )
                continue
            if detection.target == me:
                continue
            pending = (offsets[k], covariances[k], detection.stamp, turns[k])
            self._fuse(detection, pending, distances[k], sane[k], now, out)
            k += 1
        self._expire_tracks(now)
        if self.fusion is not None:
            self._fusion_round(now, out)
        self._maybe_publish_edges(now, out)
        self._reevaluate(now, Trigger.DETECTIONS, out)
        self._report_gating(now, out)  # (after the filters the estimates used have run)

    def _note_period(self, now: float) -> None:
        """Update the perception's period with the gap since its previous message (our clock)."""
        last, self._detections_at = self._detections_at, now
        if last is None or not 0.0 <= now - last <= SIGHT_PERIOD_MAX_S:
            return  # the first message, a silence, or our clock went back
        gap, period = now - last, self._detections_period
        w = _SIGHT_PERIOD_WEIGHT
        self._detections_period = gap if period is None else (1.0 - w) * period + w * gap

    def sight_timeout_s(self) -> float:
        """How long a target stays in sight after its last detection (our clock).

        ``detection_timeout_s``, or :data:`SIGHT_PERIODS` of the perception's period when that
        is longer. The same for the edges, the local anchor's freshness
        and the fused solution's.
        """
        timeout, period = self.config.detection_timeout_s, self._detections_period
        return timeout if period is None else max(timeout, SIGHT_PERIODS * period)

    def _log_once(self, fault: str, level: str, text: str, out: list[Command]) -> None:
        """Log ``text`` the first time ``fault`` (one of a few fixed kinds) happens."""
        if fault not in self._logged_once:
            self._logged_once.add(fault)
            out.append(LogLine(level, text))

    def _turned_to_north(
        self, detections: list[Detection], message: Detections
    ) -> tuple[Any, Any, list[tuple[float, float] | None], list[float], list[bool]]:
        """Each detection's offset, covariance, turn (none left), distance and whether it is sane.

        All at once (:func:`~agent.tracking.rotate_all_to_north`, the same bits as one by one).
        """
        if not detections:
            return [], [], [], [], []
        positions = np.array([d.position for d in detections], dtype=np.float64)
        if self.config.correct_bias:
            positions = np.array(
                [self._corrected(d, p) for d, p in zip(detections, positions, strict=True)]
            )
        offsets, covariances = rotate_all_to_north(
            positions,
            np.array([d.covariance for d in detections], dtype=np.float64),
            message.yaw_rad,
            message.yaw_std_rad,
        )
        rows = covariances.reshape(len(detections), -1).tolist()
        points = offsets.tolist()
        sane = [
            _all_within(offset, MAX_ABS_COORDINATE_M) and _all_within(row, MAX_ABS_COVARIANCE_M2)
            for offset, row in zip(points, rows, strict=True)
        ]
        distances = [math.hypot(*point) for point in points]
        return offsets, covariances, [None] * len(detections), distances, sane

    def _turned_late(
        self, detections: list[Detection], message: Detections
    ) -> tuple[Any, Any, list[tuple[float, float] | None], list[float], list[bool]]:
        """:meth:`_turned_to_north`, but each detection turned when its track takes it.

        A detection is kept in the body frame with the compass reading; whether it is sane is
        decided now, as :meth:`_turned_to_north` would: from bounds that hold whatever the
        turn (turned, an offset's coordinates are at most its horizontal distance, and a
        covariance's entries at most ``d * max|C| + distance^2 * yaw_std^2``), and where they do
        not settle it, by turning it now. So a tree agent turns only its local anchor's track's
        detections (:func:`~agent.tracking.rotate_to_north`: the bits of the batch).
        """
        dims = self.config.dims
        yaw, spread = message.yaw_rad, message.yaw_std_rad
        turn = (yaw, spread)
        positions: list[Any] = [d.position for d in detections]
        if self.config.correct_bias:
            positions = [
                self._corrected(d, np.array(d.position, dtype=np.float64)) for d in detections
            ]
        covariances: list[Any] = [d.covariance for d in detections]
        turns: list[tuple[float, float] | None] = []
        distances, sane = [], []
        reach, spread_sq = _SURELY * MAX_ABS_COORDINATE_M, spread * spread
        for k, (position, covariance) in enumerate(zip(positions, covariances, strict=True)):
            point = [float(x) for x in position]
            distance = math.hypot(*point)
            horizontal = distance if dims < 3 else math.hypot(point[0], point[1])
            entries = [float(x) for row in covariance for x in row]
            if dims == 1:  # a turn is a sign: nothing changes size
                surely = abs(point[0]) <= MAX_ABS_COORDINATE_M and _all_within(
                    entries, MAX_ABS_COVARIANCE_M2
                )
            else:  # (NaN fails every comparison: then it is turned and checked now)
                room = _SURELY * MAX_ABS_COVARIANCE_M2 - horizontal * horizontal * spread_sq
                surely = (
                    horizontal <= reach
                    and (dims < 3 or abs(point[2]) <= reach)
                    and _all_within(entries, room / dims)
                )
            if surely:
                turns.append(turn)
                sane.append(True)
            else:  # near a bound (or not finite): turned now, and checked as the batch does
                offset, rotated = rotate_to_north(
                    np.array(point, dtype=np.float64),
                    np.array(covariance, dtype=np.float64),
                    yaw,
                    spread,
                )
                positions[k], covariances[k] = offset, rotated
                turns.append(None)
                sane.append(
                    _all_within(offset.tolist(), MAX_ABS_COORDINATE_M)
                    and _within(rotated, MAX_ABS_COVARIANCE_M2)
                )
            distances.append(distance)
        return positions, covariances, turns, distances, sane

    def _fuse(
        self,
        detection: Detection,
        entry: _Pending,
        distance: float,
        sane: bool,
        now: float,
        out: list[Command],
    ) -> None:
        """Note one detection (``entry``: see :class:`_Observation`) for its track, unless insane.

        The track's filter takes it when the track is next read (:meth:`_track`).
        """
        if not sane:
            self._log_once(
                "detection range",
                "warning",
                f"detection of {detection.target} ({detection.config}) turned to north is "
                f"beyond {MAX_ABS_COORDINATE_M:g} m or {MAX_ABS_COVARIANCE_M2:g} m^2; dropped "
                "(logged once)",
                out,
            )
            return
        key = (detection.target, detection.config)
        observation = self._observed.get(key)
        if observation is None:
            observation = _Observation(
                detection.target_kind, detection.error or None, detection.cost, now
            )
            self._observed[key] = observation
        else:  # the same observation, seen again: updated in place, now the most recent
            observation.target_kind = detection.target_kind
            observation.error = detection.error or None
            observation.cost = detection.cost
            observation.last_seen = now
            self._observed.move_to_end(key)
        pending = observation.pending
        if len(pending) == PENDING_MAX:
            observation.overflowed = True
        pending.append(entry)
        observation.distances.append(distance)
        while len(self._observed) > MAX_TRACKS:
            stalest, _ = self._observed.popitem(last=False)
            self._tracks.pop(stalest, None)

    @property
    def gated(self) -> Counter[tuple[str, str]]:
        """Detections the gate rejected, per track (every track brought up to date first)."""
        self._update_tracks()
        return self._gated

    @property
    def gated_total(self) -> int:
        """Detections the gate rejected in all (every track brought up to date first)."""
        self._update_tracks()
        return self._gated_total

    @property
    def gate_restarts(self) -> int:
        """Tracks restarted after ``gate_reset_s`` of rejections (every track up to date first)."""
        self._update_tracks()
        return self._gate_restarts

    @property
    def tracks(self) -> dict[tuple[str, str], NeighbourTrack]:
        """Every track's filter, up to date (each takes its pending detections now)."""
        self._update_tracks()
        return self._tracks

    def _update_tracks(self) -> None:
        """Let every track's filter take its pending detections."""
        for key in list(self._observed):
            self._track(key)

    def _track(self, key: tuple[str, str]) -> NeighbourTrack | None:
        """``key``'s filter after its pending detections, in order (None if not observed).

        Each detection is fused as it would have been on arrival (the result does not depend on
        when): a track read at least every :data:`PENDING_MAX` detections is exactly the one
        that takes every detection as it comes; one read less often restarts from the kept ones.
        """
        observation = self._observed.get(key)
        if observation is None:
            return None
        pending = observation.pending
        if not pending:
            return self._tracks.get(key)
        if observation.overflowed:
            observation.overflowed = False
            self._tracks.pop(key, None)
        # A near-singular innovation gives inf or NaN, which the bounds checks catch, not a
        # warning (one error state for the lot: entering one costs a few us).
        with np.errstate(all="ignore"):
            track = self._tracks.get(key)
            for offset, covariance, stamp, turn in pending:
                if turn is not None:  # (kept in the body frame: turned to north now)
                    offset, covariance = rotate_to_north(
                        np.array(offset, dtype=np.float64),
                        np.array(covariance, dtype=np.float64),
                        *turn,
                    )
                track = self._step(key, track, offset, covariance, stamp)
        pending.clear()
        return track

    def _step(
        self,
        key: tuple[str, str],
        track: NeighbourTrack | None,
        offset: FloatArray,
        covariance: FloatArray,
        stamp: float,
    ) -> NeighbourTrack:
        """Fuse one detection into ``key``'s track, or start one (what the filter keeps)."""
        if track is not None and abs(stamp - track.last_update) <= self.config.track_reset_gap_s:
            accepted = True
            try:  # (under the caller's error state: inf or NaN is checked below)
                accepted = track.update(
                    offset,
                    covariance,
                    stamp,
                    gate=self._gate,
                    gate_horizon_s=self.config.gate_horizon_s,
                )
            except (np.linalg.LinAlgError, ValueError):
                track = None  # e.g. a singular innovation (zero covariances at one stamp)
            if track is not None and not self._sane(track.offset, track.covariance):
                track = None
            if track is not None and not accepted:
                self._gated[key] += 1
                self._gated_total += 1
                since = track.rejected_since
                if since is not None and stamp - since >= self.config.gate_reset_s:
                    self._gate_restarts += 1  # rejected for that long: the target really moved
                    track = None
        else:
            track = None
        if track is None:
            track = NeighbourTrack(offset, covariance, stamp, accel_std=self.config.accel_std)
            self._tracks[key] = track
        return track

    def _corrected(self, detection: Detection, position: FloatArray) -> FloatArray:
        """``position`` without its sensor model's known range bias (unchanged without one).

        A model with a view-angle gain scales its bias by the reading's factor, which only the
        perception knows: recovered from the detection's range error distribution, when it
        carries one, as its mean over the model's at the corrected distance.
        """
        model = self.config.sensors.get(detection.config)
        if model is None or not model.knows_bias:
            return position
        corrected = correct_detection(position, model)
        error = detection.error.get("range") if detection.error else None
        if model.view_angle_gain and error is not None:
            expected = model.range_error_mean_m(float(np.linalg.norm(corrected)))
            factor = error.mean() / expected if expected > 0 else 1.0
            if math.isfinite(factor) and 0.0 < factor < 100.0:
                corrected = correct_detection(position, model, factor)
        return corrected

    def _report_gating(self, now: float, out: list[Command]) -> None:
        """At most every ``gate_report_s``: what the gates rejected since the last report."""
        new = self._gated_total - self._gated_reported
        if new <= 0 or not _elapsed(now, self._gate_report_time, self.config.gate_report_s):
            return
        since = self._gate_report_time
        self._gate_report_time = now
        self._gated_reported = self._gated_total
        worst = ", ".join(
            f"{target}/{config} x{n}" for (target, config), n in self._gated.most_common(3)
        )
        window = f" in the last {now - since:.0f} s" if math.isfinite(since) else ""
        out.append(
            LogLine(
                "info",
                f"gate: rejected {new} detection(s){window} ({self._gated_total} in all, most: "
                f"{worst}; {self._gate_restarts} track restart(s))",
            )
        )

    # -- the fused estimator ----------------------------------------------------------------
    def own_measurements(self) -> list[Measurement]:
        """Every fresh track as a fusion measurement (``target - me``, compass frame)."""
        return [
            Measurement(target, config, track.offset, track.covariance)
            for (target, config), track in sorted(
                self.tracks.items(), key=lambda item: (natural_key(item[0][0]), item[0][1])
            )
            if (target, config) in self._observed
        ]

    def _fusion_round(self, now: float, out: list[Command]) -> None:
        """One round of the fused estimator; publish our measurements when due."""
        assert self.fusion is not None
        graph = self.graph
        frame = graph.frame_of(self.robot_id) if graph is not None else None
        anchor = frame.anchor if frame is not None else None
        result = self.fusion.step(
            self.own_measurements(), anchor, now, heading_std_rad=self.yaw_std_rad
        )
        self.fusion_result = result
        self._fusion_epoch = graph.epoch if graph is not None else None
        self._fusion_time = now
        if result.gated:
            self.measurements_gated_total += len(result.gated)
        if _elapsed(now, self._measurements_last_time, self.config.measurements_interval_s):
            self._measurements_last_time = now
            message = measurements_message(result.publish)
            out.append(Publish(self._measurements_key, encode(message)))
        reason = None if result.fused else result.reason
        if reason != self._fusion_reported:
            self._fusion_reported = reason
            if reason is None:
                out.append(LogLine("info", f"fused with {len(result.members) - 1} other vertices"))
            else:
                out.append(LogLine("info", f"not fused ({reason}): using the tree"))

    def _fused(self, estimate: Estimate, now: float) -> Estimate:
        """``estimate`` (the tree's) with the fused position and covariance, when there is one.

        The fused solution counts when it is this round's (at most :meth:`sight_timeout_s` old),
        of the same epoch and frame, and places us; otherwise the tree's estimate stands.
        """
        result = self.fusion_result
        if (
            result is None
            or not result.fused
            or result.anchor != estimate.frame
            or self._fusion_epoch != estimate.epoch
            or now - self._fusion_time > self.sight_timeout_s()
            or result.position is None
            or result.covariance is None
            or estimate.frame == self.robot_id
        ):
            return estimate
        if _out_of_range(result.position, result.covariance) is not None:
            return estimate
        return dataclasses.replace(
            estimate, position_m=result.position, covariance_m2=result.covariance, fused=True
        )

    @staticmethod
    def _sane(offset: FloatArray, covariance: FloatArray) -> bool:
        """An offset and covariance within the message bounds (so sums with a peer's stay so).

        NaN compares false, so it fails the bounds too.
        """
        return _within(offset, MAX_ABS_COORDINATE_M) and _within(covariance, MAX_ABS_COVARIANCE_M2)

    def _expire_tracks(self, now: float) -> None:
        timeout = self.sight_timeout_s()
        for key in [k for k, o in self._observed.items() if now - o.last_seen > timeout]:
            del self._observed[key]
            self._tracks.pop(key, None)

    # -- edges ------------------------------------------------------------------------------
    def current_edges(self, out: list[Command] | None = None) -> list[EdgeReport]:
        """The outgoing monitoring edges we can vouch for now (warnings go to ``out``)."""
        reports = []
        for (target, config), observation in sorted(
            self._observed.items(), key=lambda item: (natural_key(item[0][0]), item[0][1])
        ):
            distance = observation.distance_m()
            model = self.config.sensors.get(config)
            error = observation.error
            if error is None:
                if model is None:
                    if (
                        config not in self._unknown_configs
                        and out is not None
                        and len(self._unknown_configs) < _MAX_UNKNOWN_CONFIGS
                    ):
                        self._unknown_configs.add(config)
                        out.append(
                            LogLine(
                                "warning",
                                f"no sensor model for config {config!r} and the detections carry "
                                "no error distribution: not reported as an edge",
                            )
                        )
                    continue
                error = model.error_distributions(distance)
            cost = observation.cost
            if cost is None:
                cost = model.cost_distributions() if model is not None else {}
            reports.append(
                EdgeReport(
                    target=target,
                    config=config,
                    error=error,
                    cost=cost,
                    distance_m=round(distance, 4),
                    target_kind="landmark" if observation.target_kind == "landmark" else "robot",
                )
            )
        return reports

    def _maybe_publish_edges(self, now: float, out: list[Command]) -> None:
        """Publish edges on a connectivity change, a drift, or the heartbeat (cheap otherwise)."""
        previous = self._edges_published
        changed = previous is None or self._observed.keys() != previous.keys()
        heartbeat = _elapsed(now, self._edges_last_time, self.config.edges_heartbeat_s)
        drift_due = _elapsed(now, self._edges_last_drift, self.config.drift_min_interval_s)
        if not (changed or heartbeat or drift_due):
            return
        reports = self.current_edges(out)
        signatures = {(e.target, e.config): _signature(e) for e in reports}
        drifted = False
        if not changed and previous is not None and drift_due:
            self._edges_last_drift = now
            threshold = self.config.drift_threshold
            drifted = any(
                _drifted(previous[key], signature, threshold)
                for key, signature in signatures.items()
                if key in previous
            )
        if not (changed or drifted or heartbeat):
            return
        if changed or drifted:
            if self._edges_seq == 0 and math.isfinite(now):
                # The first list of this life starts at our clock's milliseconds, so a restarted
                # agent never reuses a seq its earlier life sent (peers would drop its edges).
                self._edges_seq = min(max(int(now * 1000), 0), MAX_SEQ - 1)
            self._edges_seq = min(self._edges_seq + 1, MAX_SEQ)
            if changed and previous is not None:
                out.append(
                    LogLine(
                        "info",
                        f"connectivity changed: now senses {sorted(t for t, _ in signatures)}",
                    )
                )
        self._edges_last_time = now
        term = self.graph.term if self.graph is not None else 0
        sent = self._edges_sent
        if not (changed or drifted) and sent is not None and sent[0] == term:
            # The heartbeat: the list as it was made, again, to the byte (a receiver may know it
            # by its bytes); what drift is measured against stays what it holds.
            out.append(Publish(self._edges_key, sent[1]))
            return
        # Keys of observations we cannot report (no error model) count as published, so that
        # they do not look like a change at every detection.
        self._edges_published = {key: signatures.get(key, {}) for key in self._observed}
        payload = self._edges_payload(now, reports, out)
        self._edges_sent = (term, payload)
        out.append(Publish(self._edges_key, payload))

    def _edges_payload(self, now: float, reports: list[EdgeReport], out: list[Command]) -> bytes:
        """The edges message, cut to what a peer accepts.

        Building it validates it; what can fail is rare and costs a second pass: a sensor model
        far outside its range may give parameters beyond the bounds (those edges are left out),
        and huge error or cost maps may not fit in one payload (the edges that do not are).
        """
        term = self.graph.term if self.graph is not None else 0  # tells coordinators (Fencing)
        try:
            message = Edges(self.robot_id, now, self._edges_seq, tuple(reports), term)
        except LocalProtocolError:
            reports = [r for r in reports if self._sendable(r, out)]
            message = Edges(self.robot_id, now, self._edges_seq, tuple(reports), term)
        payload = encode(message)
        if len(payload) <= MAX_PAYLOAD_BYTES:
            return payload
        empty = len(encode(Edges(self.robot_id, now, self._edges_seq, (), term)))
        budget, kept = MAX_PAYLOAD_BYTES - empty - 64, []
        for report in reports:
            size = len(encode(Edges(self.robot_id, now, self._edges_seq, (report,), term))) - empty
            if size <= budget:
                budget -= size
                kept.append(report)
        self._log_once(
            "edges size",
            "warning",
            f"edges message beyond {MAX_PAYLOAD_BYTES} bytes (error or cost maps too large): "
            f"{len(reports) - len(kept)} edge(s) left out (logged once)",
            out,
        )
        return encode(Edges(self.robot_id, now, self._edges_seq, tuple(kept), term))

    def _sendable(self, report: EdgeReport, out: list[Command]) -> bool:
        """Whether one edge passes the message's checks (logged once if one does not)."""
        try:
            EdgeReport.from_wire(report.to_wire(), "edges.edges[]", False)
        except LocalProtocolError as err:
            self._log_once(
                "edge range",
                "warning",
                f"the edge to {report.target} ({report.config}) cannot be sent ({err}); not "
                "reported (logged once)",
                out,
            )
            return False
        return True

    # -- control graph ----------------------------------------------------------------------
    def _follow_graph(self, now: float, out: list[Command]) -> None:
        """A new control graph was accepted: maybe drop the estimate, then re-evaluate."""
        graph = self._follower.current
        assert graph is not None
        parent, frame = self._chain(graph)
        out.append(
            LogLine(
                "info",
                f"control graph epoch {graph.epoch} from {graph.coordinator}: anchor "
                f"{graph.anchor}, my local anchor {parent or '-'}",
            )
        )
        moved = (self.parent, self.frame) != (parent, frame)
        if self.state is not AlignmentState.WAITING and moved and frame != self.robot_id:
            before = self._snapshot()
            self._drop_estimate()
            self._log_transition(before, out)
        self._reevaluate(now, Trigger.NEW_GRAPH, out)

    def _chain(self, graph: ControlGraphMessage) -> tuple[str | None, str | None]:
        """Where ``graph`` puts us: ``(local anchor, frame's anchor)``."""
        frame = graph.frame_of(self.robot_id)
        link = graph.parents.get(self.robot_id)
        return (link.parent if link else None, frame.anchor if frame else None)

    def parent_in_graph(self) -> str | None:
        """Our local anchor in the accepted control graph."""
        graph = self.graph
        if graph is None:
            return None
        link = graph.parents.get(self.robot_id)
        return link.parent if link else None

    def graph_behind_parent(self, now: float) -> int | None:
        """Our local anchor's epoch when its fresh pose carries a newer graph than ours, else None.

        The elected coordinator re-announces its graph every second, so a parent that stays
        ahead of us means our session no longer hears the graph it follows (the node's cue to
        reopen its session; :class:`ctrlgraph.runtime.node.Node`).
        """
        graph, parent = self.graph, self.parent_in_graph()
        if graph is None or parent is None:
            return None
        received = self.poses.get(parent)
        if received is None:
            return None
        pose, at = received
        if not 0.0 <= now - at <= self.config.pose_timeout_s or pose.version <= graph.version:
            return None
        return pose.epoch

    # -- alignment --------------------------------------------------------------------------
    def _on_pose(self, message: Pose, now: float, out: list[Command]) -> None:
        if message.robot == self.robot_id:
            return
        parent = self.parent_in_graph()
        self.poses[message.robot] = (message, now)
        self.poses.move_to_end(message.robot)
        while len(self.poses) > MAX_POSES:
            robot, received = self.poses.popitem(last=False)
            if robot == parent:  # the local anchor's pose is always kept
                self.poses[robot] = received
        if message.robot == parent:
            footing = _footing(message)
            if not (
                self.state is AlignmentState.ALIGNED
                and self.parent == message.robot
                and footing == self._parent_footing
                and self._track_fresh(now)
            ):
                self._reevaluate(now, Trigger.PARENT_POSE, out)
            self._parent_footing = footing

    def _track_fresh(self, now: float) -> bool:
        """Whether the track our latest estimate used is still in sight."""
        observed = self._observed.get(self._estimate_key) if self._estimate_key else None
        return observed is not None and now - observed.last_seen <= self.sight_timeout_s()

    def _snapshot(self) -> _Snapshot:
        return (self.state, self.frame, self.epoch, self.parent)

    def _drop_estimate(self) -> None:
        """Enter ``WAITING``: no position, no frame, no chain (the epoch is kept)."""
        self.state = AlignmentState.WAITING
        self.frame = None
        self.position = None
        self.covariance = None
        self.parent = None
        self.hops = 0
        self._stale_since = None

    def _log_transition(self, before: _Snapshot, out: list[Command]) -> None:
        state, frame, epoch, parent = self._snapshot()
        if (state, frame) != before[:2]:
            out.append(
                LogLine(
                    "info",
                    f"{before[0]} -> {state} (frame {frame or '-'}, epoch {epoch}, "
                    f"local anchor {parent or '-'})",
                )
            )

    def _reevaluate(self, now: float, trigger: Trigger, out: list[Command]) -> None:
        """Re-evaluate the estimate, take the transition, log it, publish if ``trigger`` says."""
        before = self._snapshot()
        result = self._estimate(now)
        if isinstance(result, Estimate) and self.fusion is not None:
            result = self._fused(result, now)
        if isinstance(result, Estimate):
            self.estimator_used = "fused" if result.fused else "tree"
            self.state, self.frame, self.parent = result.state, result.frame, result.parent
            self.epoch, self.hops, self.term = result.epoch, result.hops, result.term
            self.position, self.covariance = result.position_m, result.covariance_m2
            # A stale parent already inflates its own covariance: ours adds nothing on top.
            self._stale_since = None
        elif isinstance(result, NoEstimate) and self.state is AlignmentState.ALIGNED:
            self.state = AlignmentState.STALE
            self._stale_since = now
        # Otherwise (Hold, or no estimate while stale or waiting) the state stays as it is.
        self.waiting_reason = result.reason if isinstance(result, NoEstimate) else None
        # Logged when the reason changes, not when only an age in it does (that is every tick).
        reported = None if self.waiting_reason is None else _AGE.sub("", self.waiting_reason)
        if reported != self._reported_reason:
            self._reported_reason = reported
            if self.waiting_reason is not None:
                out.append(LogLine("info", f"{self.state}: {self.waiting_reason}"))
        self._log_transition(before, out)
        if self._publish_due(trigger, self._snapshot() != before, result, now):
            out.append(Publish(self._pose_key, encode(self.pose_message(now))))
            self._last_pose_time = now

    def _publish_due(
        self, trigger: Trigger, changed: bool, result: EstimateResult, now: float
    ) -> bool:
        """Whether the pose goes out (the rules of :class:`Trigger`)."""
        if changed or trigger is Trigger.NEW_GRAPH:
            return True
        if trigger is Trigger.PARENT_POSE:
            return False
        last = self._last_pose_time
        if isinstance(result, Estimate) and _elapsed(now, last, self.config.min_pose_interval_s):
            return True
        return trigger is Trigger.TICK and _elapsed(now, last, self.config.pose_heartbeat_s)

    def pose_message(self, now: float) -> Pose:
        """Our current pose as a message (covariance inflated while stale, up to the bound)."""
        position = covariance = None
        waiting = self.state is AlignmentState.WAITING
        if not waiting and self.position is not None and self.covariance is not None:
            cov = self.covariance
            if self.state is AlignmentState.STALE and self._stale_since is not None:
                grow = self.config.stale_inflation_m2_per_s * max(0.0, now - self._stale_since)
                # Each variance grows up to the bound: a non-negative diagonal keeps it PSD.
                room = np.maximum(MAX_ABS_COVARIANCE_M2 - np.diag(cov), 0.0)
                cov = cov + np.diag(np.minimum(grow, room))
            position = tuple(self.position.tolist())
            covariance = tuple(tuple(row) for row in cov.tolist())
        return Pose(
            robot=self.robot_id,
            frame=self.frame if position is not None else None,
            epoch=self.epoch,
            term=self.term,
            parent=self.parent,
            position=position,
            covariance=covariance,
            hops=self.hops,
            state=self.state.wire if position is not None else "waiting",
            # The estimate's time is our perception's (the measurement clock; simulated time in
            # the simulator), so a consumer can compare it with ground truth or other sensors.
            stamp=self._perception_stamp if self._perception_stamp is not None else now,
            estimator=self.estimator_used if position is not None else "tree",
        )

    def _estimate(self, now: float) -> EstimateResult:
        """Our estimate under the current control graph.

        It changes nothing but bringing the local anchor's track up to date (and noting which
        track an estimate used).
        """
        graph = self.graph
        if graph is None:
            return NoEstimate("no control graph yet")
        frame = graph.frame_of(self.robot_id)
        if frame is None:
            return NoEstimate(f"not in control graph epoch {graph.epoch}")
        dims = self.config.dims
        if frame.anchor == self.robot_id:
            origin, zero = np.zeros(dims), np.zeros((dims, dims))
            return Estimate(
                AlignmentState.ALIGNED,
                frame.anchor,
                None,
                graph.epoch,
                origin,
                zero,
                0,
                term=graph.term,
            )
        link = graph.parents.get(self.robot_id)
        if link is None:
            return NoEstimate(f"no local anchor in epoch {graph.epoch}")
        key = (link.parent, link.config)
        if key not in self._observed:
            # Fall back to any configuration we see the parent with.
            key = next((k for k in sorted(self._observed) if k[0] == link.parent), key)
        track = self._track(key)  # (its filter takes its pending detections now)
        observed = self._observed.get(key)
        if track is None or observed is None:
            return NoEstimate(f"local anchor {link.parent} not detected")
        # Freshness by our own receive time: the perception's clock need not be ours.
        if now - observed.last_seen > self.sight_timeout_s():
            return NoEstimate(f"local anchor {link.parent} lost from sight")
        state = AlignmentState.ALIGNED
        landmark_anchor = link.parent == frame.anchor and frame.anchor not in graph.members
        if landmark_anchor:
            parent_position, parent_cov = [0.0] * dims, [[0.0] * dims for _ in range(dims)]
            parent_hops = 0
        else:
            if link.parent not in self.live_robots:
                return NoEstimate(f"local anchor {link.parent} is not alive")
            received = self.poses.get(link.parent)
            if received is None:
                return NoEstimate(f"no pose from local anchor {link.parent} yet")
            pose, at = received
            if (
                pose.state == "waiting"
                or pose.frame != frame.anchor
                or pose.position is None
                or pose.covariance is None
                or len(pose.position) != dims
                or now - at > self.config.pose_timeout_s
            ):
                return NoEstimate(
                    f"local anchor {link.parent} is not aligned in frame {frame.anchor} "
                    f"({pose.state}, frame {pose.frame}, {now - at:.1f} s old)"
                )
            if pose.version != graph.version:
                unchanged = (
                    self.state is AlignmentState.ALIGNED
                    and self.parent == link.parent
                    and self.frame == frame.anchor
                )
                if unchanged and pose.version < graph.version:
                    return Hold()
                return NoEstimate(f"local anchor {link.parent} is at epoch {pose.epoch}")
            if pose.hops >= MAX_HOPS:
                return NoEstimate(f"local anchor {link.parent} is {MAX_HOPS} hops from its anchor")
            if pose.state == "stale":
                state = AlignmentState.STALE  # our parent is degraded, so are we
            parent_position = [float(x) for x in pose.position]
            parent_cov = [[float(x) for x in row] for row in pose.covariance]
            parent_hops = pose.hops
        # parent - offset and the symmetric part of P_parent + P_offset, entry by entry on plain
        # floats: numpy's elementwise arithmetic exactly, without its cost on 2x2 arrays.
        position = [p - o for p, o in zip(parent_position, track.offset.tolist(), strict=True)]
        summed = [
            [p + t for p, t in zip(prow, trow, strict=True)]
            for prow, trow in zip(parent_cov, track.covariance.tolist(), strict=True)
        ]
        covariance = [  # the parent's is symmetric within 1e-6
            [0.5 * (summed[i][j] + summed[j][i]) for j in range(dims)] for i in range(dims)
        ]
        reason = _out_of_range_rows(position, covariance)
        if reason is not None:
            return NoEstimate(reason)
        self._estimate_key = key
        return Estimate(
            state,
            frame.anchor,
            link.parent,
            graph.epoch,
            np.array(position),
            np.array(covariance),
            parent_hops + 1,
            term=graph.term,
        )
