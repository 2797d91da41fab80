"""A simulated world with ground truth that produces each robot's perception (pure, no I/O).

Given a team (poses, types, optional explicit edges) the world says, for every robot, what its
perception stack would report: its compass heading (with compass noise) and one detection per
target and sensor configuration it can use, in its body frame, with the noise of that sensor
model (:class:`coordinator.sensors.SensorModel`, including the Kinect's bias) and the covariance
a perception stack would attach. Where the team lists explicit edges, the detections carry
exactly those edges and their error and cost distributions, so the distributed team optimises
over the same multigraph that ``ctrlgraph select`` sees offline. Robots of such a team without
poses are laid out on a circle, 1 m apart.

Randomness is injected: one ``numpy.random.Generator`` per robot, spawned from a master seed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from coordinator.graph import MonitoringEdge, Pose
from coordinator.sensors import SENSORS, SensorModel
from coordinator.teamfile import Team
from protocol.messages import Detection, Detections

__all__ = ["DEFAULT_COMPASS_STD_RAD", "World", "body_offset"]

DEFAULT_COMPASS_STD_RAD = 0.005
FloatArray = npt.NDArray[np.float64]


def body_offset(observer: Pose, target: Pose, dims: int) -> FloatArray:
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
) -> tuple[FloatArray, FloatArray]:
    """A reading of ``true``: biased, noisy range along the line of sight, lateral bearing noise."""
    dims = len(true)
    distance = float(np.linalg.norm(true))
    direction = true / distance if distance > 0 else np.eye(dims)[0]
    reading = max(0.0, distance + range_bias + rng.normal(0.0, range_std))
    lateral_std = distance * lateral_std_rad
    projector = np.eye(dims) - np.outer(direction, direction)
    lateral = projector @ rng.normal(0.0, lateral_std, dims) if dims > 1 else np.zeros(1)
    position = direction * reading + lateral
    covariance = range_std**2 * np.outer(direction, direction) + lateral_std**2 * projector
    covariance += np.eye(dims) * 1e-10  # never exactly singular
    return position, covariance


@dataclass(frozen=True)
class _Link:
    target: str
    target_kind: str
    config: str
    model: SensorModel | None
    explicit: MonitoringEdge | None


class World:
    """Ground truth of a team and the perception it produces (see the module docstring)."""

    def __init__(
        self,
        team: Team,
        *,
        seed: int = 0,
        dims: int | None = None,
        compass_std_rad: float = DEFAULT_COMPASS_STD_RAD,
        sensors: Mapping[str, SensorModel] = SENSORS,
    ) -> None:
        self.team = team
        graph = team.graph
        self.robots = [v.id for v in graph.robots]
        self.poses: dict[str, Pose] = {}
        missing = [v for v in graph.vertices if v.pose is None]
        radius = max(1.0, len(missing) / (2 * math.pi))
        for vertex in graph.vertices:
            if vertex.pose is not None:
                self.poses[vertex.id] = vertex.pose
        for k, vertex in enumerate(missing):
            angle = 2 * math.pi * k / max(1, len(missing))
            self.poses[vertex.id] = Pose(
                radius * math.cos(angle), radius * math.sin(angle), 0.0, 0.0
            )
        if dims is None:
            dims = 3 if any(p.z_m != 0.0 for p in self.poses.values()) else 2
        self.dims = dims
        self.compass_std_rad = compass_std_rad
        self.sensors = sensors
        kinds = {v.id: v.kind for v in graph.vertices}
        self.links: dict[str, list[_Link]] = {robot: [] for robot in self.robots}
        for edge in graph.edges:
            self.links[edge.source].append(
                _Link(
                    edge.target,
                    kinds[edge.target],
                    edge.config,
                    sensors.get(edge.config),
                    edge if team.explicit_edges else None,
                )
            )
        streams = np.random.SeedSequence(seed).spawn(len(self.robots))
        self.rng = {
            robot: np.random.default_rng(s) for robot, s in zip(self.robots, streams, strict=True)
        }

    def move(self, robot: str, pose: Pose) -> None:
        """Place a vertex somewhere else (scenarios with motion)."""
        self.poses[robot] = pose

    def detections(self, robot: str, stamp: float) -> Detections:
        """What ``robot``'s perception reports now."""
        rng = self.rng[robot]
        me = self.poses[robot]
        items = []
        for link in self.links[robot]:
            target = self.poses[link.target]
            true = body_offset(me, target, self.dims)
            distance = float(np.linalg.norm(true))
            if link.model is not None:
                model = link.model
                range_std = model.range_noise_std_m(distance)
                bias = model.range_bias_m(distance)
                lateral = model.bearing_std_rad
            else:  # an explicit edge of a config we have no model for: its declared error
                assert link.explicit is not None
                range_std = sum(d.mean() for d in link.explicit.error.values())
                bias, lateral = 0.0, 0.0
            if (
                link.explicit is None
                and link.model is not None
                and not link.model.can_sense(me, target)
            ):
                continue
            position, covariance = _noisy(true, range_std, bias, lateral, rng)
            items.append(
                Detection(
                    target=link.target,
                    config=link.config,
                    position=tuple(float(x) for x in position),
                    covariance=tuple(tuple(float(x) for x in row) for row in covariance),
                    stamp=stamp,
                    error=dict(link.explicit.error) if link.explicit is not None else None,
                    cost=dict(link.explicit.cost) if link.explicit is not None else None,
                    target_kind="landmark" if link.target_kind == "landmark" else "robot",
                )
            )
        yaw = me.yaw_rad + rng.normal(0.0, self.compass_std_rad)
        return Detections(
            robot=robot,
            stamp=stamp,
            yaw_rad=float(yaw),
            yaw_std_rad=self.compass_std_rad,
            detections=tuple(items),
        )

    def truth(self, robot: str, anchor: str) -> FloatArray:
        """Ground truth of ``robot`` in the compass-aligned frame whose origin is ``anchor``."""
        a, r = self.poses[anchor], self.poses[robot]
        return np.array([r.x_m - a.x_m, r.y_m - a.y_m, r.z_m - a.z_m][: self.dims])
