"""The Cramér-Rao bound of a simulated team, offline, for ``ctrlgraph sim --compare estimators``.

From ground truth and the sensor models only (no run needed): every detection the world would
produce at time 0 (:class:`sim_harness.world.World`, the public
:func:`coordinator.sensors.detection_covariance`), turned to north with the compass noise
(:func:`agent.tracking.rotate_to_north`), then filtered the way an agent filters it -- the
bound is of the measurements the estimator actually fuses, the tracks' steady-state
covariances, not one detection's (docs/fusion.md) -- and solved by :func:`coordinator.crlb.crlb`.

The tracks' steady state is the constant-velocity Kalman filter of :mod:`agent.tracking`
iterated on its covariance alone (the Riccati recursion, every track at once) at the
detection rate. The filter's own covariance assumes a target whose velocity wanders with the
tracker's acceleration noise; a standing target's track (a standing team, or a rigid formation
moving at constant velocity) only carries its detections' noise through the filter's gains --
5-15 % less in standard deviation on the bundled teams. The bound (``robots``) is of that
error, so that it stays below what the simulator's tracks can give; ``robots_kalman`` is the
same with the filter's covariances (the bound before, above it). It is the bound of an unbiased
estimator: uncorrected sensor bias (run without ``--correct-bias``) is beyond it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from agent.tracking import DEFAULT_ACCEL_STD, rotate_to_north
from coordinator.crlb import RelativeMeasurement, crlb, fused_anchor
from coordinator.sensors import SENSORS, SensorModel
from sim_harness.scenarios import Scenario
from sim_harness.world import World, body_offset

__all__ = [
    "information_of_biased_range",
    "range_bias_slope",
    "scenario_bound",
    "steady_track_covariances",
    "steady_track_split",
]

FloatArray = npt.NDArray[np.float64]

_INITIAL_VELOCITY_VAR = 1.0  # agent.tracking's


def steady_track_covariances(
    detection_covariances: FloatArray,
    rate_hz: float,
    *,
    accel_std: float = DEFAULT_ACCEL_STD,
    seconds: float = 30.0,
) -> FloatArray:
    """The position covariance of a track after ``seconds`` of detections at ``rate_hz``.

    ``detection_covariances`` is ``(n, d, d)``: one detection covariance (compass frame) per
    track; the answer has the same shape. The recursion is :class:`agent.tracking.NeighbourTrack`'s
    (checked against it in ``tests/unit/test_fusion_agent.py``).
    """
    return steady_track_split(
        detection_covariances, None, rate_hz, accel_std=accel_std, seconds=seconds
    )[0]


def steady_track_split(
    detection_covariances: FloatArray,
    shared: FloatArray | None,
    rate_hz: float,
    *,
    accel_std: float = DEFAULT_ACCEL_STD,
    seconds: float = 30.0,
) -> tuple[FloatArray, FloatArray]:
    """:func:`steady_track_covariances`, and the part of it a share of the detection noise causes.

    ``shared`` (``(n, d, d)``, ``None``: zeros) is the part of each detection covariance that is
    the robot's compass error, ``J J^T sigma^2``: the same recursion, with the filter's own gains
    and that noise alone as input (no process noise), gives the part of the track's covariance
    it causes -- exactly, since the filter is linear. With ``shared`` the whole detection
    covariance, that part is the error a standing target's track has.
    """
    r = np.asarray(detection_covariances, dtype=np.float64)
    n, d, _ = r.shape
    dt = 1.0 / rate_hz
    eye = np.eye(d)
    f = np.block([[eye, dt * eye], [np.zeros((d, d)), eye]])
    q = accel_std**2
    qm = np.block([[eye * q * dt**3 / 3, eye * q * dt**2 / 2], [eye * q * dt**2 / 2, eye * q * dt]])
    h = np.hstack([eye, np.zeros((d, d))])
    p = np.zeros((n, 2 * d, 2 * d))
    p[:, :d, :d] = r
    p[:, d:, d:] = eye * _INITIAL_VELOCITY_VAR
    c = np.zeros((n, d, d)) if shared is None else np.asarray(shared, dtype=np.float64)
    part = np.zeros((n, 2 * d, 2 * d))
    part[:, :d, :d] = c
    identity = np.eye(2 * d)
    for _ in range(max(1, round(seconds * rate_hz))):
        p = f @ p @ f.T + qm
        part = f @ part @ f.T
        s = h @ p @ h.T + r
        k = p @ h.T @ np.linalg.inv(s)
        a = identity - k @ h
        p = a @ p @ np.swapaxes(a, 1, 2) + k @ r @ np.swapaxes(k, 1, 2)  # Joseph form
        part = a @ part @ np.swapaxes(a, 1, 2) + k @ c @ np.swapaxes(k, 1, 2)
    block = p[:, :d, :d]
    shared_block = part[:, :d, :d]
    return (
        np.asarray(0.5 * (block + np.swapaxes(block, 1, 2)), dtype=np.float64),
        np.asarray(0.5 * (shared_block + np.swapaxes(shared_block, 1, 2)), dtype=np.float64),
    )


def range_bias_slope(model: SensorModel, distance_m: float, factor: float = 1.0) -> float:
    """``d bias / d distance`` of ``model``'s range bias at ``distance_m`` (central difference)."""
    step = 1e-4
    ahead = model.range_bias_m(distance_m + step)
    behind = model.range_bias_m(max(distance_m - step, 0.0))
    return factor * (ahead - behind) / (distance_m + step - max(distance_m - step, 0.0))


def information_of_biased_range(
    covariance: FloatArray, offset: FloatArray, model: SensorModel, factor: float = 1.0
) -> FloatArray:
    """A detection's covariance as the information it carries about the true position.

    The simulator reads ``r = d + bias(d) + n`` along the line of sight: a distance-dependent
    bias stretches (or shrinks) the scale, so a reading tells ``d`` with the variance
    ``var(n) / (1 + bias'(d))^2`` -- the Fisher information of ``d`` in ``r`` is
    ``(1 + bias')^2 / var(n)``, whether or not the bias is removed (the removal divides the
    noise by ``1 + bias'``: ``remove_range_bias`` solves ``d + bias(d) = r``). The Kinect and the
    USB camera read more short the further they look (``bias' < 0``): their range variance
    grows by 6-15 % at 0.85-1.2 m (Kinect), 21-34 % (USB camera). The lateral part is left.
    """
    distance = float(np.linalg.norm(offset))
    slope = range_bias_slope(model, distance, factor) if distance > 0 else 0.0
    if slope == 0.0:
        return covariance
    u = offset / distance
    stretch = 1.0 / max(1.0 + slope, 0.1) ** 2
    along = float(u @ covariance @ u)
    return np.asarray(covariance + (stretch - 1.0) * along * np.outer(u, u), dtype=np.float64)


def _rank_one(shared: FloatArray, jacobians: FloatArray) -> FloatArray:
    """Per track, the vector ``a`` with ``a a^T`` the (rank-one) shared covariance, along ``J``."""
    values, vectors = np.linalg.eigh(shared)
    top = vectors[:, :, -1] * np.sqrt(np.maximum(values[:, -1], 0.0))[:, None]
    sign = np.where(np.einsum("mi,mi->m", top, jacobians) < 0, -1.0, 1.0)
    return np.asarray(top * sign[:, None], dtype=np.float64)


def scenario_bound(
    scenario: Scenario,
    anchor: str,
    *,
    rate_hz: float = 10.0,
    accel_std: float = DEFAULT_ACCEL_STD,
    seed: int = 0,
) -> dict[str, Any]:
    """``sqrt(trace(CRLB))`` per robot (metres) in ``anchor``'s frame, at the scenario's start.

    ``robots`` is the bound of standing targets' tracks (see the module docstring),
    ``robots_kalman`` that of the tracks' Kalman covariances, ``robots_independent`` the latter
    with every track independent (no shared compass error). Robots not connected to ``anchor``
    through any measurement have no bound (left out). Also
    the fused-mean and fused-max anchors of the same measurements
    (:func:`coordinator.crlb.fused_anchor`), to report where they differ from ``anchor``.
    """
    world = World(scenario.team, seed=seed, motion=scenario.motion, dims=scenario.dims)
    keys: list[tuple[str, str, str]] = []
    offsets: list[FloatArray] = []
    covariances: list[FloatArray] = []
    compass: list[FloatArray] = []
    for robot in world.robots:
        me = world.poses[robot]
        for detection in world.detections(robot, 0.0).detections:
            other = world.poses[detection.target]
            true = body_offset(me, other, world.dims)
            model = SENSORS.get(detection.config)
            reading = np.asarray(detection.covariance, dtype=np.float64)
            if model is not None:
                factor = model.view_angle_factor(me, other) if world.explicit is None else 1.0
                reading = information_of_biased_range(reading, true, model, factor)
            offset, covariance = rotate_to_north(true, reading, me.yaw_rad, world.compass_std_rad)
            keys.append((robot, detection.target, detection.config))
            offsets.append(offset)
            covariances.append(covariance)
            # What rotate_to_north added for the compass: J J^T sigma^2, J the offset turned
            # by 90 degrees -- one error per robot and frame, shared by all of its detections.
            jacobian = np.zeros(world.dims)
            if world.dims > 1:
                jacobian[:2] = [-offset[1], offset[0]]
            compass.append(np.outer(jacobian, jacobian) * world.compass_std_rad**2)
    if not keys:
        return {"anchor": anchor, "robots": {}, "robots_independent": {}}
    noise = np.stack(covariances)
    steady, shared = steady_track_split(noise, np.stack(compass), rate_hz, accel_std=accel_std)
    # What a standing target's track really has: its filter's response to the detection noise
    # alone -- no process noise, the target does not move (below the filter's own covariance,
    # which assumes a target whose velocity wanders with the tracker's acceleration noise).
    _, standing = steady_track_split(noise, noise, rate_hz, accel_std=accel_std)
    jacobians = np.zeros((len(keys), world.dims))
    if world.dims > 1:
        jacobians[:, 0] = -np.stack(offsets)[:, 1]
        jacobians[:, 1] = np.stack(offsets)[:, 0]
    headings = _rank_one(shared, jacobians)

    def split(tracks: FloatArray) -> list[RelativeMeasurement]:
        return [
            RelativeMeasurement(
                source,
                target,
                tracks[k] - np.outer(headings[k], headings[k]),
                offsets[k],
                config,
                headings[k],
            )
            for k, (source, target, config) in enumerate(keys)
        ]

    measurements = split(standing)
    kalman = split(steady)
    independent = [
        RelativeMeasurement(source, target, steady[k], offsets[k], config)
        for k, (source, target, config) in enumerate(keys)
    ]
    bound = crlb(measurements, anchor, robots=world.robots)
    claimed = crlb(kalman, anchor, robots=world.robots)
    before = crlb(independent, anchor, robots=world.robots)
    best = {
        criterion: fused_anchor(measurements, world.robots, criterion=criterion).anchor
        for criterion in ("mean", "max")
    }
    return {
        "anchor": anchor,
        "measurements": len(measurements),
        # The bound of the simulator's model: each robot's compass error one unknown shared by
        # its tracks (docs/fusion.md, "The compass").
        "robots": {r: math.sqrt(float(np.trace(c))) for r, c in sorted(bound.items())},
        # The same model with the tracks' own (Kalman) covariances, which assume moving
        # targets: above the error a standing target's track has, so not a bound of a standing
        # team (the bound before).
        "robots_kalman": {r: math.sqrt(float(np.trace(c))) for r, c in sorted(claimed.items())},
        # The bound as if every track were independent (the bound before; not a bound of the
        # simulator's compass).
        "robots_independent": {r: math.sqrt(float(np.trace(c))) for r, c in sorted(before.items())},
        # The anchors minimising the mean / largest posterior variance under fusion (exact).
        "fused_anchor": best,
    }
