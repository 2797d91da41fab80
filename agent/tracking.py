"""Kalman tracking of one neighbour's relative position (pure; filterpy underneath).

An agent keeps one :class:`NeighbourTrack` per ``(target, config)`` it senses. Each detection is
rotated from the robot's body frame into the compass-aligned frame (thesis section 4.1: all robots
share north/east axes through their compass, so aligning frames is then a translation), and
filtered with a constant-velocity model, so formations moving together keep a constant offset and
overtaking robots a moving one. The filter's covariance -- not a constant -- is what the agent
publishes, plus the rotation uncertainty of the compass.

Innovation gating (issue 10, robust to real perception): :meth:`NeighbourTrack.update` can test
each detection before it is fused. With the prediction ``x`` (covariance ``P``) and the
detection ``z`` (covariance ``R``), the innovation ``nu = z - H x`` has covariance
``S = H P H^T + R``; when the detection is right, ``nu^T S^-1 nu`` is chi-square with ``d``
degrees of freedom. A detection beyond :func:`chi_square_gate` of the gate's probability is
rejected -- the track keeps its prediction and counts it (:attr:`NeighbourTrack.rejected`,
:attr:`NeighbourTrack.rejected_run`) -- so a gross marker-detection failure does not pull the
track. A real jump (the target moved, the track was wrong) is rejected too, so the agent
restarts a track whose detections have been rejected for a while (``agent.core``).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import scipy.special
from filterpy.kalman import KalmanFilter

__all__ = [
    "DEFAULT_ACCEL_STD",
    "NeighbourTrack",
    "chi_square_gate",
    "rotate_all_to_north",
    "rotate_to_north",
]

FloatArray = npt.NDArray[np.float64]

# Spectral density of the relative acceleration (m/s^2): how fast a neighbour may change course.
DEFAULT_ACCEL_STD = 0.3
_INITIAL_VELOCITY_VAR = 1.0


def chi_square_gate(probability: float, dof: int) -> float:
    """The chi-square quantile: a right measurement's statistic stays below it with ``probability``.

    ``chi_square_gate(0.9999, 2)`` is 18.42.
    """
    if not 0.0 < probability < 1.0:
        raise ValueError(f"the gate's probability must be in (0, 1), got {probability}")
    return float(scipy.special.chdtri(dof, 1.0 - probability))


def rotate_to_north(
    body: FloatArray, covariance: FloatArray, yaw_rad: float, yaw_std_rad: float
) -> tuple[FloatArray, FloatArray]:
    """Rotate a body-frame offset and its covariance by the compass yaw (about +z).

    The compass's own noise adds ``J sigma_yaw^2 J^T`` with ``J = dR/dyaw * body``. In 1D the
    body axis is the line; a yaw near pi flips it.

    Parameters
    ----------
    body
        The target's offset in the body frame (x forward, y left, z up; metres).
    covariance
        Its covariance (m^2).
    yaw_rad, yaw_std_rad
        The compass heading (about +z, from the shared frame's x axis) and its standard
        deviation.

    Returns
    -------
    tuple of ndarray
        The offset in the compass frame and its covariance, including the compass's noise.
    """
    dims = len(body)
    if dims == 1:
        sign = 1.0 if math.cos(yaw_rad) >= 0 else -1.0
        return body * sign, covariance.copy()
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    rotation = np.eye(dims)
    rotation[:2, :2] = [[c, -s], [s, c]]
    offset = rotation @ body
    rotated = rotation @ covariance @ rotation.T
    if yaw_std_rad > 0:
        jacobian = np.zeros(dims)
        jacobian[:2] = [-offset[1], offset[0]]
        rotated = rotated + np.outer(jacobian, jacobian) * yaw_std_rad**2
    return offset, rotated


def rotate_all_to_north(
    bodies: FloatArray, covariances: FloatArray, yaw_rad: float, yaw_std_rad: float
) -> tuple[FloatArray, FloatArray]:
    """:func:`rotate_to_north` of ``n`` offsets ``(n, d)`` and covariances ``(n, d, d)`` at once.

    The same result to the bit as ``n`` calls (numpy's stacked products run the same small
    BLAS product per offset; the compass term is elementwise), for a tenth of the cost on a
    message of a dozen detections: the per-call overhead of numpy on 2x2 arrays was most of
    a detection's rotation.
    """
    count, dims = bodies.shape
    if dims == 1:
        sign = 1.0 if math.cos(yaw_rad) >= 0 else -1.0
        return bodies * sign, covariances.copy()
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    rotation = np.eye(dims)
    rotation[:2, :2] = [[c, -s], [s, c]]
    offsets = (rotation @ bodies[:, :, None])[:, :, 0]
    rotated = rotation @ covariances @ rotation.T
    if yaw_std_rad > 0:
        jacobians = np.zeros((count, dims))
        jacobians[:, 0] = -offsets[:, 1]
        jacobians[:, 1] = offsets[:, 0]
        rotated = rotated + (jacobians[:, :, None] * jacobians[:, None, :]) * yaw_std_rad**2
    return offsets, rotated


class NeighbourTrack:
    """Constant-velocity Kalman filter of ``neighbour - me`` in the compass frame."""

    __slots__ = (
        "_accel_var",
        "_covariance",
        "_kf",
        "_offset",
        "dims",
        "last_statistic",
        "last_update",
        "rejected",
        "rejected_run",
        "rejected_since",
        "updates",
    )

    def __init__(
        self,
        offset: FloatArray,
        covariance: FloatArray,
        stamp: float,
        *,
        accel_std: float = DEFAULT_ACCEL_STD,
    ) -> None:
        dims = len(offset)
        self.dims = dims
        kf = KalmanFilter(dim_x=2 * dims, dim_z=dims)
        kf.x = np.concatenate([offset, np.zeros(dims)]).reshape(-1, 1)
        kf.P = np.zeros((2 * dims, 2 * dims))
        kf.P[:dims, :dims] = covariance
        kf.P[dims:, dims:] = np.eye(dims) * _INITIAL_VELOCITY_VAR
        kf.H = np.hstack([np.eye(dims), np.zeros((dims, dims))])
        kf.F = np.eye(2 * dims)  # the dt terms are written in place by each prediction
        kf.Q = np.zeros((2 * dims, 2 * dims))
        self._kf = kf
        self._accel_var = accel_std**2
        # offset and covariance as last read, until the filter moves (read several times a step)
        self._offset: FloatArray | None = None
        self._covariance: FloatArray | None = None
        self.last_update = stamp
        self.updates = 1
        self.rejected = 0  # detections the gate rejected over the track's life
        self.rejected_run = 0  # ... since the last accepted one
        self.rejected_since: float | None = None  # stamp of the first of that run
        self.last_statistic: float | None = None  # the last gated detection's statistic

    def _predict_to(self, stamp: float) -> None:
        dt = max(0.0, stamp - self.last_update)
        if dt == 0.0:
            return
        self._offset = self._covariance = None
        # F = [[I, dt I], [0, I]] and Q = q [[dt^3/3 I, dt^2/2 I], [dt^2/2 I, dt I]], written
        # entry by entry: np.block on these 4x4 matrices was a tenth of an agent's CPU.
        d, q, kf = self.dims, self._accel_var, self._kf
        f, noise = kf.F, kf.Q
        for i in range(d):
            f[i, i + d] = dt
            noise[i, i] = q * dt**3 / 3
            noise[i, i + d] = noise[i + d, i] = q * dt**2 / 2
            noise[i + d, i + d] = q * dt
        kf.predict()
        self.last_update = stamp

    def update(
        self,
        offset: FloatArray,
        covariance: FloatArray,
        stamp: float,
        *,
        gate: float | None = None,
        gate_horizon_s: float | None = None,
    ) -> bool:
        """Fuse one measurement (already in the compass frame); ``False`` if it was rejected.

        With ``gate`` (a threshold on ``nu^T S^-1 nu``, e.g. :func:`chi_square_gate`), a
        detection beyond it is not fused: the track moves to its prediction and counts it. A
        detection older than the track is ignored (``True``: nothing to reject).

        ``gate_horizon_s`` caps the time over which the test lets the prediction's uncertainty
        grow: during a run of rejections the constant-velocity prediction's covariance grows
        like ``dt^3``, so after a fraction of a second an uncapped gate would accept a gross
        detection with a large gain -- and the velocity it then learns takes the track away,
        so that the right detections after it are rejected in turn. Capped, a failure is
        rejected for as long as it lasts, and a target that really moved is caught by the
        agent's restart of a track rejected for ``gate_reset_s``.
        """
        if stamp < self.last_update:
            return True  # out of order: older than what we already have
        self._offset = self._covariance = None
        kf = self._kf
        capped = gate is not None and gate_horizon_s is not None
        saved = (kf.x.copy(), kf.P.copy(), self.last_update) if capped else None
        gate_p = None
        horizon = self.last_update + max(0.0, gate_horizon_s or 0.0)
        if saved is not None and horizon < stamp:  # else the capped prediction is this one
            self._predict_to(horizon)
            gate_p = kf.P.copy()
            kf.x, kf.P, self.last_update = saved[0].copy(), saved[1].copy(), saved[2]
        self._predict_to(stamp)
        if gate is not None:
            innovation = offset - (kf.H @ kf.x)[:, 0]
            p = kf.P if gate_p is None else gate_p
            s = kf.H @ p @ kf.H.T + covariance
            statistic = float(innovation @ np.linalg.solve(s, innovation))
            self.last_statistic = statistic
            if not statistic <= gate:  # NaN is rejected too
                self.rejected += 1
                if self.rejected_run == 0:
                    self.rejected_since = stamp
                self.rejected_run += 1
                if saved is not None:  # capped: the prediction starts from the last accepted
                    kf.x, kf.P, self.last_update = saved
                return False
        # H given: filterpy then takes z as the (d, 1) column it is (no reshape_z, same values).
        kf.update(offset.reshape(-1, 1), R=covariance, H=kf.H)
        self.updates += 1
        self.rejected_run = 0
        self.rejected_since = None
        return True

    @property
    def offset(self) -> FloatArray:
        """Filtered ``neighbour - me`` (metres; read-only)."""
        if self._offset is None:
            offset = np.array(self._kf.x[: self.dims, 0], dtype=np.float64)
            offset.flags.writeable = False
            self._offset = offset
        return self._offset

    @property
    def covariance(self) -> FloatArray:
        """Covariance of :attr:`offset` (m^2; read-only)."""
        if self._covariance is None:
            if self.dims == 2:  # 0.5 (B + B^T) on plain floats: the same sums, exactly
                (a, b), (c, d) = self._kf.P[:2, :2].tolist()
                covariance = np.array(
                    ((0.5 * (a + a), 0.5 * (b + c)), (0.5 * (c + b), 0.5 * (d + d)))
                )
            else:
                block = np.asarray(self._kf.P[: self.dims, : self.dims], dtype=np.float64)
                covariance = 0.5 * (block + block.T)
            covariance.flags.writeable = False
            self._covariance = covariance
        return self._covariance

    def distance_m(self) -> float:
        """Filtered distance to the neighbour."""
        return float(np.linalg.norm(self.offset))
