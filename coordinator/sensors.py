"""Sensor models and robot types (thesis section 5.1, Tables 5 and 6) and edge derivation.

A :class:`SensorModel` says what a sensor configuration costs (power in A, latency in ms), where
it can see (field of view, range limits) and how wrong it is at a given distance. The error of a
measurement has two independent components, matching how perception stacks report them:

- ``range``: the error along the line of sight. For the Kinect it follows the calibration curve of
  the thesis's Figure 3 -- smallest (about 10 mm) around 0.5--0.7 m, about 55 mm at 1.5 m -- and is
  *biased*: the Kinect reads short by that amount, so averaging does not remove it. The USB camera
  (the Kinect's RGB-only mode) grows from 30 to 150 mm over its range. The Hokuyo lasers follow
  section 3.1 and 5.1: a lidar's range error is *uniform within a bound*, ``U(-b, +b)``, with the
  bound of the data sheet (Table 5) -- URG-04LX: 30 mm up to 1 m, then 3 % of the distance, so
  "for a distance of 150 centimeters the error can be up to 4.5 centimeters" (5.1); UTM-30LX:
  30 mm up to 10 m, then 50 mm. Unbiased.
- ``bearing``: the lateral error ``distance * |bearing noise|``.

Each component is given to the graph as the distribution of the error *magnitude*: for the
Kinect and the camera a normal of the thesis's curves (mean and standard deviation), for the
lasers ``|U(-b, +b)| = U(0, b)`` (mean ``b / 2``, never more than ``b``), for the bearing the
half-normal's moments. The same model drives the simulator's noisy detections
(``sim_harness.world`` draws each reading from :meth:`SensorModel.range_bias_m`,
:meth:`SensorModel.range_noise_std_m` or :meth:`SensorModel.range_error_bound_m`, and the
bearing noise), so the errors a simulated team sees match the distributions the coordinator
optimises over.

Section 3.1's own example reads "a Lidar with a 3 %" as an interval 3 % of ``d`` wide,
``U(-0.015 d, +0.015 d)``; 5.1 and the Hokuyo data sheet read the same 3 % as the bound
(``+-3 %``, 4.5 cm at 1.5 m). The Hokuyo models take 5.1's reading, the one stated for these
sensors; :func:`bounded_lidar` builds a lidar model for either reading.

:func:`derive_edges` builds the monitoring multigraph of a team from poses and robot types:
which robot can sense which vertex, with which configurations.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from coordinator.graph import MonitoringEdge, Vertex, WorldPose
from protocol.distributions import Constant, Distribution, Normal, Uniform

__all__ = [
    "DEFAULT_ROBOT_TYPES",
    "SENSORS",
    "RobotType",
    "SensorModel",
    "bounded_lidar",
    "derive_edges",
    "detection_covariance",
    "occluded",
]

_HALF_NORMAL_MEAN = math.sqrt(2.0 / math.pi)  # E|N(0, 1)|
_HALF_NORMAL_STD = math.sqrt(1.0 - 2.0 / math.pi)  # std |N(0, 1)|
_RANGE_TOLERANCE_M = 1e-9  # adjacent robots exactly at max range (Table 6 teams) are in range


@dataclass(frozen=True)
class SensorModel:
    """One sensor configuration ``x`` of section 3.1 (a sensor plus a processing mode).

    ``range_curve`` selects the range-error model: ``"kinect"`` (biased quadratic around an
    optimum), ``"camera"`` (growing with distance), or ``"bounded"`` (a lidar: unbiased, uniform
    within the data sheet's bound, thesis 3.1 and 5.1).
    """

    name: str
    power_a: float
    latency_ms: tuple[float, float]
    fov_rad: float
    min_range_m: float
    max_range_m: float
    bearing_std_rad: float
    range_curve: str
    # kinect/camera: (min_error_m, optimum_m, curvature, max_error_m, std_base_m, std_slope)
    # bounded: (near_bound_m, knee_m, far_fraction_or_m, far_is_fraction): the bound is
    # near_bound_m up to knee_m, then far_fraction * d (far_is_fraction = 1) or far_m.
    params: tuple[float, ...]
    vertical_fov_rad: float = math.pi
    # Marker pose estimation is better seen head-on than obliquely (thesis 5.5, Figure 13):
    # errors scale by 1 + view_angle_gain * |sin(2 phi)|, phi = the observer's azimuth around
    # the target relative to the target's heading. Only the simulator's perception knows phi, so
    # it reports such errors in its detections.
    view_angle_gain: float = 0.0

    def view_angle_factor(self, observer: WorldPose, target: WorldPose) -> float:
        """Error multiplier for this viewing direction (1 when the model has no gain)."""
        if self.view_angle_gain == 0.0:
            return 1.0
        azimuth = math.atan2(observer.y_m - target.y_m, observer.x_m - target.x_m) - target.yaw_rad
        return 1.0 + self.view_angle_gain * abs(math.sin(2.0 * azimuth))

    # -- the error model -----------------------------------------------------------------
    def range_error_bound_m(self, distance_m: float) -> float | None:
        """The largest range error of a ``bounded`` sensor (a lidar) here, else ``None``.

        The reading's error is uniform on ``[-bound, +bound]`` (thesis 3.1); for the URG-04LX at
        1.5 m the bound is 4.5 cm (5.1).
        """
        if self.range_curve != "bounded":
            return None
        near, knee, far, is_fraction = self.params
        if distance_m <= knee:
            return near
        return far * distance_m if is_fraction else far

    def range_error_mean_m(self, distance_m: float) -> float:
        """Mean magnitude of the range error at ``distance_m``."""
        bound = self.range_error_bound_m(distance_m)
        if bound is not None:
            return 0.5 * bound  # E|U(-b, b)| = b / 2
        low, optimum, curvature, high = self.params[:4]
        return min(high, max(low, low + curvature * (distance_m - optimum) ** 2))

    def range_error_std_m(self, distance_m: float) -> float:
        """Standard deviation of the range error magnitude at ``distance_m``."""
        bound = self.range_error_bound_m(distance_m)
        if bound is not None:
            return bound / math.sqrt(12.0)  # std of |U(-b, b)| = U(0, b)
        base, slope = self.params[4:6]
        return base + slope * distance_m

    def range_bias_m(self, distance_m: float) -> float:
        """Signed systematic range error: the Kinect and camera read short by their mean error."""
        if self.range_curve in ("kinect", "camera"):
            return -self.range_error_mean_m(distance_m)
        return 0.0

    @property
    def knows_bias(self) -> bool:
        """Whether the model has a systematic range error (:meth:`range_bias_m` not zero).

        An agent can then remove it from each reading (``agent.fusion.correct_detection``).
        """
        return self.range_curve in ("kinect", "camera")

    def range_noise_std_m(self, distance_m: float) -> float:
        """Standard deviation of the random part of a range reading (``b / sqrt 3`` for a lidar)."""
        bound = self.range_error_bound_m(distance_m)
        if bound is not None:
            return bound / math.sqrt(3.0)
        return self.range_error_std_m(distance_m)

    def error_distributions(
        self, distance_m: float, factor: float = 1.0
    ) -> dict[str, Distribution]:
        """The edge's error components at this distance (``range`` and ``bearing``).

        ``factor`` scales both (see :meth:`view_angle_factor`).
        """
        lateral = distance_m * self.bearing_std_rad * factor
        bound = self.range_error_bound_m(distance_m)
        range_error: Distribution = (
            Uniform(0.0, bound * factor)
            if bound is not None
            else Normal(
                self.range_error_mean_m(distance_m) * factor,
                self.range_error_std_m(distance_m) * factor,
            )
        )
        return {
            "range": range_error,
            "bearing": Normal(lateral * _HALF_NORMAL_MEAN, lateral * _HALF_NORMAL_STD),
        }

    def cost_distributions(self) -> dict[str, Distribution]:
        """Cost factors: power (A, constant, from the data sheets) and latency (ms, uniform)."""
        return {
            "power_a": Constant(self.power_a),
            "latency_ms": Uniform(*self.latency_ms),
        }

    # -- geometry --------------------------------------------------------------------------
    def can_sense(self, observer: WorldPose, target: WorldPose) -> bool:
        """Whether ``target`` is within range and field of view of a sensor facing ``yaw``."""
        dx, dy, dz = target.x_m - observer.x_m, target.y_m - observer.y_m, target.z_m - observer.z_m
        distance = math.sqrt(dx * dx + dy * dy + dz * dz)
        if (
            not self.min_range_m - _RANGE_TOLERANCE_M
            <= distance
            <= self.max_range_m + _RANGE_TOLERANCE_M
        ):
            return False
        bearing = _wrap(math.atan2(dy, dx) - observer.yaw_rad)
        elevation = math.atan2(dz, math.hypot(dx, dy))
        return (
            abs(bearing) <= 0.5 * self.fov_rad + 1e-12
            and abs(elevation) <= 0.5 * self.vertical_fov_rad + 1e-12
        )


def detection_covariance(
    offset: Sequence[float] | npt.NDArray[np.float64],
    range_std_m: float,
    lateral_std_rad: float,
) -> npt.NDArray[np.float64]:
    """The covariance a perception stack attaches to one reading of ``offset`` (body frame).

    ``range_std_m`` along the line of sight and ``distance * lateral_std_rad`` across it (both
    standard deviations; scale them by :meth:`SensorModel.view_angle_factor` first), plus
    ``1e-10`` m^2 on the diagonal so that it is never exactly singular. The simulator's readings
    (``sim_harness.world``) carry it, and offline bounds (:mod:`coordinator.crlb`) use it.
    """
    true = np.asarray(offset, dtype=np.float64)
    dims = len(true)
    distance = float(np.linalg.norm(true))
    direction = true / distance if distance > 0 else np.eye(dims)[0]
    projector = np.eye(dims) - np.outer(direction, direction)
    lateral_std = distance * lateral_std_rad
    covariance = range_std_m**2 * np.outer(direction, direction) + lateral_std**2 * projector
    return np.asarray(covariance + np.eye(dims) * 1e-10, dtype=np.float64)


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def bounded_lidar(
    name: str,
    *,
    percent: float,
    reading: str = "bound",
    power_a: float = 0.5,
    latency_ms: tuple[float, float] = (100.0, 110.0),
    fov_rad: float = math.radians(240.0),
    min_range_m: float = 0.06,
    max_range_m: float = 4.0,
) -> SensorModel:
    """A lidar whose range error is ``percent`` % of the distance, uniformly distributed.

    ``reading="bound"`` takes the percentage as the bound, ``U(-p d, +p d)`` (thesis 5.1 and the
    Hokuyo data sheets: "up to 4.5 cm" at 1.5 m for 3 %); ``reading="width"`` as the width of
    the interval, ``U(-p d / 2, +p d / 2)`` (section 3.1's example: ``U(-0.015 d, +0.015 d)``
    for "a Lidar with a 3 %").
    """
    if reading not in ("bound", "width"):
        raise ValueError(f"reading must be 'bound' or 'width', got {reading!r}")
    fraction = percent / 100.0 * (1.0 if reading == "bound" else 0.5)
    return SensorModel(
        name,
        power_a,
        latency_ms,
        fov_rad,
        min_range_m,
        max_range_m,
        0.003,
        "bounded",
        (0.0, 0.0, fraction, 1.0),
        vertical_fov_rad=math.radians(10.0),
    )


SENSORS: Mapping[str, SensorModel] = {
    model.name: model
    for model in (
        # Kinect RGB-D (Table 5, Figure 3): 1 A, 10-60 mm, 1.5 m for a 10 x 10 cm marker.
        SensorModel(
            "kinect_rgbd",
            1.0,
            (33.0, 50.0),
            math.radians(57.0),
            0.1,
            1.5,
            0.002,
            "kinect",
            (0.010, 0.6, 0.0556, 0.060, 0.002, 0.012),
            vertical_fov_rad=math.radians(43.0),
        ),
        # USB camera / Kinect in RGB-only mode: 0.3 A, 30-150 mm, 1.5 m.
        SensorModel(
            "usb_camera",
            0.3,
            (33.0, 66.0),
            math.radians(60.0),
            0.1,
            1.5,
            0.002,
            "camera",
            (0.030, 0.1, 0.0612, 0.150, 0.005, 0.015),
            vertical_fov_rad=math.radians(45.0),
        ),
        # Hokuyo URG-04LX: 0.5 A, +-30 mm to 1 m then +-3 % of the distance, 0.06-4 m, 240 degrees.
        SensorModel(
            "hokuyo_urg04lx",
            0.5,
            (100.0, 110.0),
            math.radians(240.0),
            0.06,
            4.0,
            0.003,
            "bounded",
            (0.030, 1.0, 0.03, 1.0),
            vertical_fov_rad=math.radians(10.0),
        ),
        # Hokuyo UTM-30LX: 0.7 A, +-30 mm to 10 m then +-50 mm, 0.1-30 m, 270 degrees.
        SensorModel(
            "hokuyo_utm30lx",
            0.7,
            (25.0, 30.0),
            math.radians(270.0),
            0.1,
            30.0,
            0.003,
            "bounded",
            (0.030, 10.0, 0.050, 0.0),
            vertical_fov_rad=math.radians(10.0),
        ),
        # The UAV's fixed front camera reading the marker on top of the UGV (thesis 5.5): an
        # ar_pose-style marker error growing with distance and with the viewing angle.
        SensorModel(
            "uav_camera",
            0.5,
            (33.0, 50.0),
            math.radians(90.0),
            0.2,
            4.0,
            0.003,
            "camera",
            (0.015, 0.2, 0.004, 0.120, 0.004, 0.006),
            vertical_fov_rad=math.radians(120.0),
            view_angle_gain=1.5,
        ),
    )
}


@dataclass(frozen=True)
class RobotType:
    """A robot type bundles the sensor configurations mounted on it (Table 6)."""

    name: str
    sensors: tuple[str, ...]


DEFAULT_ROBOT_TYPES: Mapping[str, RobotType] = {
    "type1": RobotType("type1", ("kinect_rgbd", "usb_camera", "hokuyo_urg04lx")),
    "type2": RobotType("type2", ("hokuyo_urg04lx", "hokuyo_utm30lx")),
    "type3": RobotType("type3", ("kinect_rgbd", "usb_camera", "hokuyo_utm30lx")),
    "kinect": RobotType("kinect", ("kinect_rgbd",)),  # the Lizi robots of section 5
    "uav": RobotType("uav", ("uav_camera",)),  # the hector quadrotor of section 5.5
    "ugv": RobotType("ugv", ()),  # a marker-carrying ground robot that senses nobody
}


def occluded(a: WorldPose, b: WorldPose, others: Sequence[WorldPose], radius_m: float) -> bool:
    """Whether the segment ``a``-``b`` passes within ``radius_m`` of one of ``others`` (2D)."""
    ax, ay, bx, by = a.x_m, a.y_m, b.x_m, b.y_m
    vx, vy = bx - ax, by - ay
    length2 = vx * vx + vy * vy
    if length2 == 0.0:
        return False
    for other in others:
        t = ((other.x_m - ax) * vx + (other.y_m - ay) * vy) / length2
        if 0.0 < t < 1.0:
            px, py = ax + t * vx - other.x_m, ay + t * vy - other.y_m
            if px * px + py * py < radius_m * radius_m:
                return True
    return False


def derive_edges(
    vertices: Iterable[Vertex],
    *,
    robot_types: Mapping[str, RobotType] = DEFAULT_ROBOT_TYPES,
    sensors: Mapping[str, SensorModel] = SENSORS,
    occlusion_radius_m: float | None = None,
) -> list[MonitoringEdge]:
    """Monitoring edges of a team from poses and robot types.

    Robot ``i`` gets an edge to vertex ``j`` for every sensor of its type that has ``j`` in range
    and field of view (and, with ``occlusion_radius_m``, an unobstructed line of sight past the
    other robots, modelled as discs of that radius), with that sensor's error distributions at
    the true distance and its costs. Vertices without a pose are skipped as targets; robots
    without a type or pose sense nothing.
    """
    placed = [v for v in vertices if v.pose is not None]
    edges: list[MonitoringEdge] = []
    robot_poses = [v.pose for v in placed if v.is_robot and v.pose is not None]
    models_of: dict[str, list[SensorModel]] = {}
    for observer in placed:
        if observer.is_robot and observer.robot_type is not None:
            kind = robot_types.get(observer.robot_type)
            if kind is None:
                raise KeyError(f"robot {observer.id}: unknown robot type {observer.robot_type!r}")
            if kind.sensors:
                models_of[observer.id] = [sensors[name] for name in kind.sensors]
    if not models_of:
        return edges
    # A uniform grid of cells as wide as the longest sensor range: only the 3 x 3 block of cells
    # around an observer can hold targets, so large teams cost O(K * neighbours), not O(K^2).
    cell = max(m.max_range_m for models in models_of.values() for m in models) + 1e-6
    grid: dict[tuple[int, int], list[Vertex]] = {}
    for target in placed:
        assert target.pose is not None
        grid.setdefault(
            (math.floor(target.pose.x_m / cell), math.floor(target.pose.y_m / cell)), []
        ).append(target)
    for observer in placed:
        models = models_of.get(observer.id)
        if models is None or observer.pose is None:
            continue
        reach = max(m.max_range_m for m in models)
        cx, cy = math.floor(observer.pose.x_m / cell), math.floor(observer.pose.y_m / cell)
        nearby = [
            t for dx in (-1, 0, 1) for dy in (-1, 0, 1) for t in grid.get((cx + dx, cy + dy), ())
        ]
        nearby.sort(key=lambda t: t.id)
        for target in nearby:
            if target.id == observer.id or target.pose is None:
                continue
            distance = observer.pose.distance_to(target.pose)
            if distance > reach + _RANGE_TOLERANCE_M:
                continue
            visible = [m for m in models if m.can_sense(observer.pose, target.pose)]
            if not visible:
                continue
            if occlusion_radius_m is not None:
                blockers = [
                    p for p in robot_poses if p is not observer.pose and p is not target.pose
                ]
                if occluded(observer.pose, target.pose, blockers, occlusion_radius_m):
                    continue
            for model in visible:
                edges.append(
                    MonitoringEdge(
                        observer.id,
                        target.id,
                        model.name,
                        error=model.error_distributions(
                            distance, model.view_angle_factor(observer.pose, target.pose)
                        ),
                        cost=model.cost_distributions(),
                    )
                )
    return edges
