"""A simulated world with ground truth that produces each robot's perception (pure, no I/O).

Given a team (poses, types, optional explicit edges) and its motion, the world says, for every
robot at simulated time ``t``, what its perception stack would report: its compass heading (with
compass noise) and one detection per target and sensor configuration it can use *now* -- in
range, in its field of view and, with the team's ``occlusion_radius_m``, in line of sight -- in
its body frame, with the noise of that sensor model (:class:`coordinator.sensors.SensorModel`,
the Kinect's bias included) and the covariance a perception stack would attach. Where the
sensor's error depends on the viewing angle (the UAV camera of section 5.5), the detection
carries that error distribution, as a perception stack that knows its error model would.

Where the team lists explicit edges, the detections carry exactly those edges and their error
and cost distributions, so the distributed team optimises over the same multigraph that
``ctrlgraph select`` sees offline. Robots of such a team without poses are laid out on a circle.

Beyond the sensor models, the perception can suffer **gross marker-detection failures**
(:class:`GrossFailures`, off by default): what made the standard deviations of the thesis's
Table 4 large (0.1-0.24 m against means of a few centimetres) in its Gazebo simulator. A failure
holds one detection stream -- a (target, configuration) pair of one robot -- off by a fixed
offset for a while, without the reported covariance knowing. A scenario turns it on with
``"sim": {"perception": {"gross_failures": {...}}}``; ``ctrlgraph sim --gross-failures RATE``
does so from the command line.

Randomness is injected: one ``numpy.random.Generator`` per robot, spawned from a master seed, for
the ordinary noise, and a second one per robot for gross failures, so that turning failures on
leaves the ordinary noise of every reading unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from coordinator.graph import MonitoringEdge, WorldPose
from coordinator.sensors import SENSORS, SensorModel, detection_covariance, occluded
from coordinator.teamfile import Team
from protocol.messages import Detection, Detections
from sim_harness.motion import ScenarioMotion

__all__ = [
    "DEFAULT_COMPASS_STD_RAD",
    "GrossFailures",
    "PerceptionError",
    "World",
    "body_offset",
    "perception_settings",
]

DEFAULT_COMPASS_STD_RAD = 0.005
FloatArray = npt.NDArray[np.float64]


class PerceptionError(ValueError):
    """A perception setting is malformed (the message names the field)."""


def _number(value: Any, where: str, *, low: float, high: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise PerceptionError(f"{where}: must be a finite number, got {value!r}")
    if not low <= value <= high:
        raise PerceptionError(f"{where}: must be in [{low:g}, {high:g}], got {value!r}")
    return float(value)


@dataclass(frozen=True)
class GrossFailures:
    """Gross marker-detection failures of the simulated perception (see the module docstring).

    Attributes
    ----------
    rate
        Probability that a detection starts a failure of its stream (when none is running):
        at 10 detections per second, ``0.005`` starts one every 20 s per stream on average.
    min_m, max_m
        A failure's offset has a length uniform in ``[min_m, max_m]``, in a random direction.
    duration_s
        How long (simulated seconds) one failure holds its stream off by that offset.
    pairs
        Per-stream rates overriding ``rate``, keyed ``"observer->target"`` (for example the
        edges that only one setting uses).
    """

    rate: float = 0.0
    min_m: float = 0.1
    max_m: float = 0.5
    duration_s: float = 1.0
    pairs: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        _number(self.rate, "gross_failures.rate", low=0.0, high=1.0)
        _number(self.min_m, "gross_failures.min_m", low=0.0)
        _number(self.max_m, "gross_failures.max_m", low=self.min_m)
        _number(self.duration_s, "gross_failures.duration_s", low=0.0)
        for pair, rate in self.pairs.items():
            observer, arrow, target = pair.partition("->")
            if not (arrow and observer and target):
                raise PerceptionError(f"gross_failures.pairs: {pair!r} is not 'observer->target'")
            _number(rate, f"gross_failures.pairs.{pair}", low=0.0, high=1.0)

    @classmethod
    def from_dict(cls, data: Any) -> GrossFailures:
        """Parse ``{"rate": r, "min_m": a, "max_m": b, "duration_s": d, "pairs": {...}}``."""
        if not isinstance(data, Mapping):
            raise PerceptionError("gross_failures: must be an object")
        allowed = {"rate", "min_m", "max_m", "duration_s", "pairs"}
        unknown = sorted(set(data) - allowed)
        if unknown:
            names = ", ".join(sorted(allowed))
            raise PerceptionError(
                f"gross_failures: unknown field {unknown[0]!r} (allowed: {names})"
            )
        pairs = data.get("pairs", {})
        if not isinstance(pairs, Mapping):
            raise PerceptionError("gross_failures.pairs: must map 'observer->target' to rates")
        values = {k: data[k] for k in ("rate", "min_m", "max_m", "duration_s") if k in data}
        for key, value in values.items():
            _number(value, f"gross_failures.{key}", low=0.0)
        return cls(**{k: float(v) for k, v in values.items()}, pairs=dict(pairs))

    def to_dict(self) -> dict[str, Any]:
        """The scenario-file form, accepted back by :meth:`from_dict`."""
        out: dict[str, Any] = {
            "rate": self.rate,
            "min_m": self.min_m,
            "max_m": self.max_m,
            "duration_s": self.duration_s,
        }
        if self.pairs:
            out["pairs"] = dict(self.pairs)
        return out

    def rate_of(self, observer: str, target: str) -> float:
        """The failure rate of ``observer``'s detections of ``target``."""
        return self.pairs.get(f"{observer}->{target}", self.rate)

    @property
    def enabled(self) -> bool:
        """Whether any stream can fail."""
        return self.rate > 0 or any(r > 0 for r in self.pairs.values())


def perception_settings(raw: Mapping[str, Any] | None) -> GrossFailures | None:
    """The gross-failure settings of a scenario or team document (``sim.perception``), if any."""
    sim = (raw or {}).get("sim")
    if not isinstance(sim, Mapping):
        return None
    perception = sim.get("perception")
    if perception is None:
        return None
    if not isinstance(perception, Mapping):
        raise PerceptionError("sim.perception: must be an object")
    unknown = sorted(set(perception) - {"gross_failures"})
    if unknown:
        raise PerceptionError(
            f"sim.perception: unknown field {unknown[0]!r} (allowed: gross_failures)"
        )
    if "gross_failures" not in perception:
        return None
    return GrossFailures.from_dict(perception["gross_failures"])


def body_offset(observer: WorldPose, target: WorldPose, dims: int) -> FloatArray:
    """``target - observer`` in the observer's body frame (x forward, y left, z up)."""
    dx, dy, dz = target.x_m - observer.x_m, target.y_m - observer.y_m, target.z_m - observer.z_m
    c, s = math.cos(observer.yaw_rad), math.sin(observer.yaw_rad)
    forward, left = c * dx + s * dy, -s * dx + c * dy
    return np.array([forward, left, dz][:dims], dtype=np.float64)


def _noisy(
    true: FloatArray,
    range_std: float,
    range_bias: float,
    lateral_std_rad: float,
    rng: np.random.Generator,
    range_bound: float | None = None,
) -> tuple[FloatArray, FloatArray]:
    """A reading of ``true``: biased, noisy range along the line of sight, lateral bearing noise.

    The range noise is normal with ``range_std``, or with ``range_bound`` (a lidar, thesis 3.1)
    uniform on ``[-range_bound, +range_bound]``; ``range_std`` is then its standard deviation.
    """
    dims = len(true)
    distance = float(np.linalg.norm(true))
    direction = true / distance if distance > 0 else np.eye(dims)[0]
    noise = (
        rng.normal(0.0, range_std)
        if range_bound is None
        else rng.uniform(-range_bound, range_bound)
    )
    reading = max(0.0, distance + range_bias + noise)
    lateral_std = distance * lateral_std_rad
    projector = np.eye(dims) - np.outer(direction, direction)
    lateral = projector @ rng.normal(0.0, lateral_std, dims) if dims > 1 else np.zeros(1)
    position = direction * reading + lateral
    covariance = detection_covariance(true, range_std, lateral_std_rad)
    return position, covariance


@dataclass(frozen=True)
class _Explicit:
    target: str
    target_kind: str
    config: str
    model: SensorModel | None
    edge: MonitoringEdge


class World:
    """Ground truth of a team and the perception it produces (see the module docstring)."""

    def __init__(
        self,
        team: Team,
        *,
        seed: int = 0,
        dims: int | None = None,
        motion: ScenarioMotion | None = None,
        compass_std_rad: float = DEFAULT_COMPASS_STD_RAD,
        sensors: Mapping[str, SensorModel] = SENSORS,
        occlusion_radius_m: float | None = None,
        gross_failures: GrossFailures | None = None,
    ) -> None:
        self.team = team
        graph = team.graph
        self.robots = [v.id for v in graph.robots]
        self.kinds = {v.id: v.kind for v in graph.vertices}
        self.initial: dict[str, WorldPose] = {}
        missing = [v for v in graph.vertices if v.pose is None]
        radius = max(1.0, len(missing) / (2 * math.pi))
        for vertex in graph.vertices:
            if vertex.pose is not None:
                self.initial[vertex.id] = vertex.pose
        for k, vertex in enumerate(missing):
            angle = 2 * math.pi * k / max(1, len(missing))
            self.initial[vertex.id] = WorldPose(
                radius * math.cos(angle), radius * math.sin(angle), 0.0, 0.0
            )
        if dims is None:
            dims = 3 if any(p.z_m != 0.0 for p in self.initial.values()) else 2
        self.dims = dims
        self.motion = motion or ScenarioMotion()
        self.compass_std_rad = compass_std_rad
        self.sensors = sensors
        self.occlusion_radius_m = occlusion_radius_m
        raw = team.raw or {}
        if occlusion_radius_m is None and raw.get("occlusion_radius_m") is not None:
            self.occlusion_radius_m = float(raw["occlusion_radius_m"])
        self.explicit: dict[str, list[_Explicit]] | None = None
        if team.explicit_edges:
            self.explicit = {robot: [] for robot in self.robots}
            for edge in graph.edges:
                self.explicit[edge.source].append(
                    _Explicit(
                        edge.target,
                        self.kinds[edge.target],
                        edge.config,
                        sensors.get(edge.config),
                        edge,
                    )
                )
        self.models: dict[str, list[SensorModel]] = {}
        for vertex in graph.robots:
            kind = team.robot_types.get(vertex.robot_type) if vertex.robot_type else None
            self.models[vertex.id] = [sensors[name] for name in kind.sensors] if kind else []
        # The first len(robots) children are the ordinary noise (as before failures existed),
        # the next ones the failures' own streams.
        streams = np.random.SeedSequence(seed).spawn(2 * len(self.robots))
        self.rng = {
            robot: np.random.default_rng(s)
            for robot, s in zip(self.robots, streams[: len(self.robots)], strict=True)
        }
        self.failure_rng = {
            robot: np.random.default_rng(s)
            for robot, s in zip(self.robots, streams[len(self.robots) :], strict=True)
        }
        if gross_failures is None:
            gross_failures = perception_settings(raw)
        self.gross_failures = gross_failures
        # (robot, target, config) -> (failing until, offset); gross failures per detection stream
        self._failing: dict[tuple[str, str, str], tuple[float, FloatArray]] = {}
        self.failures_started = 0
        self.time = 0.0
        self.poses: dict[str, WorldPose] = dict(self.initial)

    # -- ground truth ----------------------------------------------------------------------
    def pose_at(self, vertex: str, t: float) -> WorldPose:
        """Where a robot or landmark is at simulated time ``t``."""
        initial = self.initial[vertex]
        if self.kinds[vertex] != "robot":
            return initial
        return self.motion.pose_at(vertex, initial, t)

    def advance(self, t: float) -> None:
        """Move everything to simulated time ``t``."""
        self.time = t
        if not self.motion.is_static:
            self.poses = {v: self.pose_at(v, t) for v in self.initial}

    def move(self, vertex: str, pose: WorldPose) -> None:
        """Place a vertex somewhere else, by hand (tests)."""
        self.initial[vertex] = pose
        self.poses[vertex] = pose

    def truth(self, robot: str, anchor: str) -> FloatArray:
        """Ground truth of ``robot`` in the compass-aligned frame whose origin is ``anchor``."""
        a, r = self.poses[anchor], self.poses[robot]
        return np.array([r.x_m - a.x_m, r.y_m - a.y_m, r.z_m - a.z_m][: self.dims])

    def truth_at(self, robot: str, anchor: str, t: float) -> FloatArray:
        """:meth:`truth` at simulated time ``t`` (for estimates stamped in the past)."""
        a, r = self.pose_at(anchor, t), self.pose_at(robot, t)
        return np.array([r.x_m - a.x_m, r.y_m - a.y_m, r.z_m - a.z_m][: self.dims])

    # -- perception --------------------------------------------------------------------------
    def visible(self, robot: str) -> list[tuple[str, SensorModel]]:
        """``(target, sensor)`` pairs the robot can use now (derived teams)."""
        me = self.poses[robot]
        blockers = None
        out = []
        for target, pose in self.poses.items():
            if target == robot:
                continue
            for model in self.models[robot]:
                if not model.can_sense(me, pose):
                    continue
                if self.occlusion_radius_m is not None:
                    if blockers is None:
                        blockers = [
                            p
                            for v, p in self.poses.items()
                            if v not in (robot,) and self.kinds[v] == "robot"
                        ]
                    others = [p for p in blockers if p is not pose]
                    if occluded(me, pose, others, self.occlusion_radius_m):
                        break
                out.append((target, model))
        return out

    def detections(self, robot: str, stamp: float) -> Detections:
        """What ``robot``'s perception reports now (``stamp`` = simulated time)."""
        rng = self.rng[robot]
        me = self.poses[robot]
        items = []
        if self.explicit is not None:
            for link in self.explicit[robot]:
                true = body_offset(me, self.poses[link.target], self.dims)
                bound: float | None = None
                if link.model is not None:
                    distance = float(np.linalg.norm(true))
                    range_std = link.model.range_noise_std_m(distance)
                    bias, lateral = link.model.range_bias_m(distance), link.model.bearing_std_rad
                    bound = link.model.range_error_bound_m(distance)
                else:  # a config we have no model for: noise of its declared error
                    range_std, bias, lateral = (
                        sum(d.mean() for d in link.edge.error.values()),
                        0.0,
                        0.0,
                    )
                position, covariance = _noisy(true, range_std, bias, lateral, rng, bound)
                position = self._gross(robot, link.target, link.config, stamp, position)
                items.append(
                    self._detection(
                        link.target,
                        link.config,
                        position,
                        covariance,
                        stamp,
                        dict(link.edge.error),
                        dict(link.edge.cost),
                    )
                )
        else:
            for target, model in self.visible(robot):
                other = self.poses[target]
                true = body_offset(me, other, self.dims)
                distance = float(np.linalg.norm(true))
                factor = model.view_angle_factor(me, other)
                bound = model.range_error_bound_m(distance)
                position, covariance = _noisy(
                    true,
                    model.range_noise_std_m(distance) * factor,
                    model.range_bias_m(distance) * factor,
                    model.bearing_std_rad * factor,
                    rng,
                    None if bound is None else bound * factor,
                )
                position = self._gross(robot, target, model.name, stamp, position)
                error = (
                    model.error_distributions(distance, factor) if model.view_angle_gain else None
                )
                items.append(
                    self._detection(target, model.name, position, covariance, stamp, error, None)
                )
        yaw = me.yaw_rad + rng.normal(0.0, self.compass_std_rad)
        return Detections(
            robot=robot,
            stamp=stamp,
            yaw_rad=float(yaw),
            yaw_std_rad=self.compass_std_rad,
            detections=tuple(items),
        )

    def _gross(
        self, robot: str, target: str, config: str, stamp: float, position: FloatArray
    ) -> FloatArray:
        """``position`` with the stream's gross failure applied, if one is running or starts."""
        failures = self.gross_failures
        if failures is None or not failures.enabled:
            return position
        key = (robot, target, config)
        running = self._failing.get(key)
        if running is not None and stamp < running[0]:
            return position + running[1]
        rng = self.failure_rng[robot]
        if rng.random() >= failures.rate_of(robot, target):
            self._failing.pop(key, None)
            return position
        size = rng.uniform(failures.min_m, failures.max_m)
        if self.dims == 1:
            direction = np.array([1.0 if rng.random() < 0.5 else -1.0])
        else:
            direction = rng.normal(size=self.dims)
            direction /= max(float(np.linalg.norm(direction)), 1e-12)
        offset = size * direction
        self._failing[key] = (stamp + failures.duration_s, offset)
        self.failures_started += 1
        return position + offset

    def _detection(
        self,
        target: str,
        config: str,
        position: FloatArray,
        covariance: FloatArray,
        stamp: float,
        error: Mapping[str, object] | None,
        cost: Mapping[str, object] | None,
    ) -> Detection:
        return Detection(
            target=target,
            config=config,
            position=tuple(float(x) for x in position),
            covariance=tuple(tuple(float(x) for x in row) for row in covariance),
            stamp=stamp,
            error=error,  # type: ignore[arg-type]
            cost=cost,  # type: ignore[arg-type]
            target_kind="landmark" if self.kinds[target] == "landmark" else "robot",
        )
