"""Fusion of every monitoring measurement: the estimator's sans-IO core (pure).

The thesis aligns a robot through one edge, its local anchor's. This estimator uses all of them
(docs/fusion.md). With compass-aligned axes each track of :mod:`agent.tracking` is a linear
measurement ``z = p_target - p_me`` with covariance ``R``, so the best estimate of every position
in the anchor's frame is one weighted least-squares problem, and its covariance is the
Cramér-Rao bound of the measurement graph (:mod:`coordinator.crlb`).

The compass
-----------
One robot's compass error turns all of its detections of a frame at once, so its tracks share
one error: each robot's heading is one unknown of the solve (``FusionConfig.model_heading``,
on by default), and :func:`heading_terms` tells, from a track's offset and covariance alone,
which part of that covariance the compass caused (docs/fusion.md, "The compass"). Every
receiver splits a set the same way; what is published is the track as it is.

The algorithm: shared measurements, replicated exact solve
----------------------------------------------------------
Every robot publishes its own measurements (one :class:`MeasurementSet` per round: offset and
covariance per ``(target, config)``, already in the compass frame and corrected for known
sensor bias) and keeps the latest set of every other robot. Each round, each robot solves the
whole team's problem itself (:meth:`FusionNode.step`): the anchor's connected component of the
measurement graph, ``H p = b`` by Cholesky, and ``H^-1`` for its own covariance and for the
gate. No iteration: the estimate after a round *is* the direct solve of the measurements held,
so

- **convergence** needs no condition beyond the model's own: the robot is connected to the
  anchor through measurements (the graph taken undirected), every covariance positive definite;
- **rounds after a change**: one. The round in which a robot's changed measurements arrive is
  the round every robot's estimate reflects them; its own change, at once;
- the **covariance is exact**: the marginal block of ``H^-1``, on any graph, loops included;
- every robot holding the same sets computes the same solution and the same gating decisions:
  the team agrees on the positions and on which measurements are outliers.

It costs one message per robot per round (``O(degree)`` numbers), every robot receiving every
other's, and one dense Cholesky of ``K d`` unknowns per round -- 40 for a 20-robot planar team.
Message-passing alternatives that only talk to neighbours (Gaussian belief propagation, Jacobi
sweeps) were measured and rejected: docs/fusion.md gives the figures.

The gate
--------
A measurement is tested against all the others (Baarda's data snooping): with the residual
``r = z - (p_t - p_s)`` of the full solution and ``P`` the covariance of the fitted difference,
the leave-one-out innovation statistic is ``r^T (R - P)^-1 r``, chi-square with ``d`` degrees of
freedom if the measurement is right. Only the directions in which the rest of the graph checks
the measurement count (the eigenvalues of ``I - R^-1/2 P R^-1/2``, its redundancy, above
``min_redundancy``); a measurement nothing else checks (a bridge) cannot be tested and is kept.
The measurement with the largest statistic beyond the gate is dropped, the system solved again,
and so on, at most ``max_rejections`` times a round: one gross error in a loop is removed instead
of being spread over the loop. Gating is re-decided every round from scratch.

Connectivity and partitions
---------------------------
A robot is fused when it is in the anchor's component after gating. Otherwise -- no frame, the
anchor nowhere in the measurements, cut off by a partition or by the gate -- the result says why
and the agent falls back to the tree. A robot that leaves stops publishing: its set expires after
``message_timeout_s`` (or at once with :meth:`FusionNode.forget`); measurements *of* it by others
remain (it is still physically there while they see it). The anchor may be a landmark: it is a
vertex fixed at the origin like any other anchor.

Hostile input
-------------
Received sets are bounded (``max_robots`` senders, the least recently received evicted; at most
``max_measurements`` and ``max_vertices`` solved a round, so that made-up targets cannot grow the
system) and every measurement is checked (dimension, finite, symmetric positive definite
covariance with every eigenvalue within ``[MIN_VARIANCE_M2, MAX_ABS_COVARIANCE_M2]``, no
measurement of itself); bad ones are dropped and counted, never raised. A peer can only lie
about its own measurements, and the gate catches gross lies wherever another path checks them.

Known sensor bias
-----------------
:func:`remove_range_bias` and :func:`correct_detection` undo a sensor's known, distance-dependent
range bias on a reading (the Kinect and USB camera read short, ``SensorModel.range_bias_m``); the
agent applies them to each detection before its track, so that the tree and fusion both see
unbiased offsets.
"""

from __future__ import annotations

import functools
import math
from collections import OrderedDict
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import scipy.special

from agent.tracking import DEFAULT_ACCEL_STD
from coordinator.crlb import RelativeMeasurement, Solution, components, solve
from coordinator.sensors import SensorModel
from protocol.ids import natural_key
from protocol.messages import MAX_ABS_COORDINATE_M, MAX_ABS_COVARIANCE_M2, MAX_EDGES

__all__ = [
    "MIN_VARIANCE_M2",
    "FusionConfig",
    "FusionNode",
    "FusionResult",
    "Gated",
    "Measurement",
    "MeasurementSet",
    "correct_detection",
    "heading_terms",
    "leave_one_out_statistics",
    "remove_range_bias",
    "track_response",
]

FloatArray = npt.NDArray[np.float64]

MIN_VARIANCE_M2 = 1e-12
"""Smallest eigenvalue a measurement covariance may have (a micrometre); below, it is dropped:
its information would swamp every other measurement's in floating point."""


# -- known sensor bias ------------------------------------------------------------------------


def remove_range_bias(
    offset: FloatArray,
    bias_m: Callable[[float], float],
    *,
    max_iterations: int = 50,
    tolerance_m: float = 1e-12,
) -> FloatArray:
    """The offset a reading ``offset`` stands for, once a known range bias is removed.

    A biased range sensor reads ``r = d + bias(d)`` along the line of sight at true distance
    ``d`` (``bias < 0``: it reads short). This solves ``d + bias(d) = |offset|`` for ``d`` by the
    fixed-point iteration ``d <- r - bias(d)`` (a contraction wherever ``|bias'| < 1``: the
    Kinect's and the USB camera's curves have ``|bias'| <= 0.18`` over their range) and returns
    the offset scaled to length ``d``, direction kept. Without convergence (a bias curve steeper
    than the reading) it falls back to the first-order ``r - bias(r)``; a zero offset is returned
    as it is.

    Parameters
    ----------
    offset
        The reading's offset (any frame: the correction is along it; metres).
    bias_m
        The signed range bias at a true distance (e.g. ``SensorModel.range_bias_m``).
    """
    offset = np.asarray(offset, dtype=np.float64)
    reading = float(np.linalg.norm(offset))
    if reading == 0.0 or not math.isfinite(reading):
        return offset.copy()
    distance = reading
    for _ in range(max_iterations):
        updated = max(0.0, reading - bias_m(distance))
        if abs(updated - distance) <= tolerance_m:
            distance = updated
            break
        distance = updated
    else:
        distance = max(0.0, reading - bias_m(reading))
    return np.asarray(offset * (distance / reading), dtype=np.float64)


def correct_detection(offset: FloatArray, model: SensorModel, factor: float = 1.0) -> FloatArray:
    """:func:`remove_range_bias` with ``model``'s bias, scaled by its view-angle ``factor``.

    Unbiased models (the lasers) return the offset unchanged. ``factor`` is the
    ``SensorModel.view_angle_factor`` the reading was taken with (1 for models without a
    view-angle gain; see docs/fusion.md for how an agent recovers it from a detection).
    """
    return remove_range_bias(offset, lambda d: model.range_bias_m(d) * factor)


# -- messages and results ---------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Measurement:
    """One of a robot's measurements: ``target - me`` in the compass frame, and its covariance.

    Use the track's filtered offset and covariance (:class:`agent.tracking.NeighbourTrack`),
    from detections already corrected for known bias.
    """

    target: str
    config: str
    offset: FloatArray
    covariance: FloatArray


@dataclass(frozen=True, eq=False)
class MeasurementSet:
    """What a robot publishes each round: all its measurements (docs/fusion.md, wire form)."""

    robot: str
    stamp: float
    seq: int
    measurements: tuple[Measurement, ...] = ()


@dataclass(frozen=True)
class Gated:
    """A measurement the chi-square gate dropped this round."""

    source: str
    target: str
    config: str
    statistic: float
    """The leave-one-out innovation statistic ``r^T (R - P)^-1 r``."""
    dof: int
    """Its degrees of freedom (the directions the rest of the graph checks)."""
    threshold: float


@dataclass(frozen=True, eq=False)
class FusionResult:
    """The outcome of one round.

    Attributes
    ----------
    fused
        Whether :attr:`position` and :attr:`covariance` are the fused estimate in the frame of
        :attr:`anchor`; when not, :attr:`reason` says why and the agent falls back to the tree.
    members
        The vertices connected to the anchor after gating (natural order), the anchor included.
    positions
        The solution for every member (observers, tests); empty when not fused.
    gated
        The measurements dropped by the gate this round.
    used
        How many measurements the solution used.
    dropped
        How many received or own measurements were malformed and left out this round.
    full_solve
        Whether this round assembled and factorised ``H`` and gated from scratch; ``False``:
        it re-solved this round's offsets with the last full solve's model
        (``FusionConfig.refactor_interval_s``).
    publish
        What to publish: this robot's own measurements.
    """

    fused: bool
    anchor: str | None
    position: FloatArray | None
    covariance: FloatArray | None
    reason: str | None
    publish: MeasurementSet
    members: tuple[str, ...] = ()
    positions: dict[str, FloatArray] = field(default_factory=dict)
    gated: tuple[Gated, ...] = ()
    used: int = 0
    dropped: int = 0
    full_solve: bool = True


@dataclass(frozen=True)
class FusionConfig:
    """Settings of :class:`FusionNode` (times on the caller's clock).

    Attributes
    ----------
    gate_probability
        The chi-square gate's probability (a correct measurement passes with this
        probability); ``None`` turns the gate off.
    min_redundancy
        Directions in which the rest of the graph checks a measurement less than this (its
        redundancy, in ``[0, 1]``) are not tested.
    max_rejections
        Most measurements the gate drops in one round.
    message_timeout_s
        A robot's set older than this (by our receive time) is no longer used.
    max_robots
        Most other robots whose sets are kept (the least recently received go first).
    max_measurements
        Most measurements solved in one round: our own first, then the sets of the most recently
        heard robots, whole, while they fit.
    max_vertices
        Most vertices solved in one round. Beyond, only robots that publish sets, our own
        targets and the anchor are kept (a peer naming many made-up targets cannot grow the
        system); if that is still too many, there is no fused estimate this round.
    model_heading
        Model each robot's compass error as one unknown shared by all of its measurements
        (:func:`heading_terms`; docs/fusion.md, "The compass"), with the compass standard
        deviation :meth:`FusionNode.step` is given. ``False``: every measurement independent
        (the estimator before; its bound is not the bound of the simulator's compass).
    detection_rate_hz, track_accel_std
        The rate of the detections the tracks filter and the tracks' acceleration noise
        (:class:`agent.tracking.NeighbourTrack`): what :func:`heading_terms` needs to tell the
        share of a track's covariance that its robot's compass caused.
    refactor_interval_s, refactor_tolerance
        Between full solves a round re-solves only the offsets: while the anchor, the compass
        sigma and the measurements held (sources, targets, configurations) stay the same and
        each track's covariance is within ``refactor_tolerance`` (relative, Frobenius) of the
        last full solve's -- its heading vector within that share of the track's scale -- the
        round's positions are that solve's ``H^-1`` applied to this round's ``b`` (that solve's
        weights, this round's offsets), its covariance is that solve's, and the gate tests
        every measurement against that solve's covariances with this round's residuals (any
        failure: a full solve this round). A full solve -- ``H`` assembled and factorised, the
        gate decided from scratch -- happens at least every ``refactor_interval_s`` (0: every
        round, the estimator before). docs/fusion.md ("Cost") gives what it saves and changes.
    """

    gate_probability: float | None = 0.9999
    min_redundancy: float = 1e-6
    max_rejections: int = 16
    message_timeout_s: float = 1.0
    max_robots: int = 128
    max_measurements: int = 8192
    max_vertices: int = 512
    model_heading: bool = True
    detection_rate_hz: float = 10.0
    track_accel_std: float = DEFAULT_ACCEL_STD
    refactor_interval_s: float = 0.5
    refactor_tolerance: float = 0.05

    def __post_init__(self) -> None:
        if self.gate_probability is not None and not 0.0 < self.gate_probability < 1.0:
            raise ValueError(f"gate_probability must be in (0, 1), got {self.gate_probability}")
        if not 0.0 < self.min_redundancy < 1.0:
            raise ValueError(f"min_redundancy must be in (0, 1), got {self.min_redundancy}")
        counts = (self.max_rejections, self.max_robots, self.max_measurements, self.max_vertices)
        if min(counts) < 0 or self.message_timeout_s <= 0:
            raise ValueError("the max_* settings must be >= 0 and message_timeout_s > 0")
        if not (self.detection_rate_hz > 0 and self.track_accel_std > 0):
            raise ValueError("detection_rate_hz and track_accel_std must be > 0")
        if not (self.refactor_interval_s >= 0 and self.refactor_tolerance >= 0):
            raise ValueError("refactor_interval_s and refactor_tolerance must be >= 0")


# -- the compass: one heading error per robot -------------------------------------------------


@functools.lru_cache(maxsize=8)
def track_response(
    rate_hz: float, accel_std: float, *, points: int = 561, steps: int = 1500
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """A track's steady state along one axis, as a function of its detections' variance.

    Returns ``(log R, log P, n)`` on a grid of ``R`` from 1e-12 to 1e2 m^2: for detections of
    variance ``R`` at ``rate_hz``, the steady-state position variance ``P(R)`` of
    :class:`agent.tracking.NeighbourTrack`'s constant-velocity filter (after an update), and
    ``n(R)``, the share of a unit-variance detection noise in it (``sum_k g_k^2`` over the
    filter's impulse response ``g``): a detection noise of variance ``v`` through this filter
    leaves ``n(R) v`` in the track. ``P`` increases with ``R`` (so it can be inverted), ``n``
    decreases (the noisier the detections, the more the track averages them).
    """
    dt = 1.0 / rate_hz
    q = accel_std**2
    log_r = np.linspace(math.log(1e-12), math.log(1e2), points)
    r = np.exp(log_r)
    # The 2 x 2 recursions written out per element, all grid points at once: the covariance
    # (a, b; b, c) and the unit noise's response (ua, ub; ub, uc).
    a, b, c = r.copy(), np.zeros(points), np.ones(points)
    ua, ub, uc = np.ones(points), np.zeros(points), np.zeros(points)
    q11, q12, q22 = q * dt**3 / 3, q * dt**2 / 2, q * dt
    for _ in range(steps):
        # predict: F P F^T + Q, F = (1, dt; 0, 1)
        a, b, c = a + 2 * dt * b + dt * dt * c + q11, b + dt * c + q12, c + q22
        k1, k2 = a / (a + r), b / (a + r)
        # Joseph update with A = I - K H: A P A^T + K R K^T
        a, b, c = (
            (1 - k1) ** 2 * a + k1 * k1 * r,
            (1 - k1) * (b - k2 * a) + k1 * k2 * r,
            c - 2 * k2 * b + k2 * k2 * a + k2 * k2 * r,
        )
        ua, ub, uc = ua + 2 * dt * ub + dt * dt * uc, ub + dt * uc, uc
        ua, ub, uc = (
            (1 - k1) ** 2 * ua + k1 * k1,
            (1 - k1) * (ub - k2 * ua) + k1 * k2,
            uc - 2 * k2 * ub + k2 * k2 * ua + k2 * k2,
        )
    return log_r, np.log(a), ua


def heading_terms(
    offsets: FloatArray,
    covariances: FloatArray,
    heading_std_rad: float,
    *,
    rate_hz: float = 10.0,
    accel_std: float = DEFAULT_ACCEL_STD,
    max_share: float = 0.99,
) -> tuple[FloatArray, FloatArray]:
    """Split tracks' covariances into their own noise and their robot's compass error.

    A robot's compass error ``eps`` (per frame, standard deviation ``heading_std_rad``) turns
    every one of its detections of that frame by the same angle, i.e. adds ``J eps`` with
    ``J = [-y, x, 0]`` the measured offset turned by 90 degrees (``agent.tracking.rotate_to_north``
    adds ``J J^T sigma^2`` to each detection's covariance for it). Along the lateral direction
    ``u = J / |J|`` the track is a scalar filter of detections of variance ``R`` (its steady state
    :func:`track_response`), so of the track's lateral variance ``P(R)`` the compass caused
    ``h = n(R) sigma^2 |J|^2``, where ``R`` is found from the track's own ``u^T P u``. The model
    of the measurement is then ``z = p_t - p_s + sqrt(h) u eta_s + e`` with one unit unknown
    ``eta_s`` per robot (:class:`coordinator.crlb.RelativeMeasurement`) and
    ``cov(e) = P - h u u^T``; ``h`` is capped below ``max_share`` of what keeps ``cov(e)``
    positive definite.

    ``offsets`` is ``(M, d)``, ``covariances`` ``(M, d, d)`` (compass frame, the tracks'). Returns
    the noise covariances ``(M, d, d)`` and the heading vectors ``(M, d)`` (zeros in 1D, for a
    zero offset or without compass noise). Every robot computes the same from the same set.
    """
    offsets = np.asarray(offsets, dtype=np.float64)
    covariances = np.asarray(covariances, dtype=np.float64)
    count, dims = offsets.shape
    headings = np.zeros((count, dims))
    if dims == 1 or heading_std_rad <= 0 or count == 0:
        return covariances.copy(), headings
    jac = np.zeros((count, dims))
    jac[:, 0], jac[:, 1] = -offsets[:, 1], offsets[:, 0]
    rho = np.linalg.norm(jac, axis=1)
    live = rho > 1e-9
    u = np.where(live[:, None], jac / np.where(live, rho, 1.0)[:, None], 0.0)
    lateral = np.einsum("mi,mij,mj->m", u, covariances, u)
    log_r, log_p, noise = track_response(float(rate_hz), float(accel_std))
    log_lateral = np.log(np.maximum(lateral, 1e-300))
    r_lat = np.exp(np.interp(log_lateral, log_p, log_r))
    share = np.interp(log_lateral, log_p, noise)
    h = share * np.minimum((heading_std_rad * rho) ** 2, r_lat)
    # cov(e) = P - h u u^T stays positive definite while h < 1 / (u^T P^-1 u).
    precision = np.einsum("mi,mi->m", u, np.linalg.solve(covariances, u[:, :, None])[:, :, 0])
    h = np.where(live, np.minimum(h, max_share / np.maximum(precision, 1e-300)), 0.0)
    noise_cov = covariances - h[:, None, None] * u[:, :, None] * u[:, None, :]
    headings = np.sqrt(h)[:, None] * u
    return np.asarray(noise_cov, dtype=np.float64), np.asarray(headings, dtype=np.float64)


def _validated(
    sets: Iterable[tuple[str, Iterable[Measurement]]], dims: int, limit: int = MAX_EDGES
) -> tuple[list[RelativeMeasurement], int]:
    """The well-formed measurements of ``(source, measurements)`` pairs, and how many were not.

    Left out: a wrong shape, not finite, beyond the message bounds, a covariance not symmetric or
    with an eigenvalue outside ``[MIN_VARIANCE_M2, MAX_ABS_COVARIANCE_M2]``, a measurement of
    itself, a repeated ``(target, config)`` of one source (the first is kept), or beyond
    ``limit`` per source. One vectorised pass for everything given.
    """
    out, bad, _, _ = _validated_by_source(sets, dims, limit)
    return out, sum(bad.values())


def _validated_by_source(
    sets: Iterable[tuple[str, Iterable[Measurement]]], dims: int, limit: int = MAX_EDGES
) -> tuple[list[RelativeMeasurement], dict[str, int], FloatArray, FloatArray]:
    """:func:`_validated`, with the count of malformed measurements per source.

    Also the offsets and covariances of the well-formed ones, stacked in their order.
    """
    keys, bad, offsets, covs = _checked(sets, dims, limit)
    out = [
        RelativeMeasurement(source, target, covs[k], offsets[k], config)
        for k, (source, target, config) in enumerate(keys)
    ]
    return out, bad, offsets, covs


def _checked(
    sets: Iterable[tuple[str, Iterable[Measurement]]], dims: int, limit: int = MAX_EDGES
) -> tuple[list[tuple[str, str, str]], dict[str, int], FloatArray, FloatArray]:
    """:func:`_validated_by_source` as ``(source, target, config)`` keys and stacked arrays."""
    shaped: list[tuple[str, Measurement]] = []
    offsets: list[FloatArray] = []
    covs: list[FloatArray] = []
    bad: dict[str, int] = {}
    for source, measurements in sets:
        seen: set[tuple[str, str]] = set()
        bad[source] = 0
        for k, m in enumerate(measurements):
            if k >= limit:
                bad[source] += 1
                continue
            offset = np.asarray(m.offset, dtype=np.float64)
            cov = np.asarray(m.covariance, dtype=np.float64)
            key = (m.target, m.config)
            if (
                m.target == source
                or key in seen
                or offset.shape != (dims,)
                or cov.shape != (dims, dims)
            ):
                bad[source] += 1
                continue
            seen.add(key)
            shaped.append((source, m))
            offsets.append(offset)
            covs.append(cov)
    if not shaped:
        return [], bad, np.zeros((0, dims)), np.zeros((0, dims, dims))
    offset_array = np.stack(offsets)
    cov_array = np.stack(covs)
    finite = np.all(np.isfinite(offset_array), axis=1) & np.all(np.isfinite(cov_array), axis=(1, 2))
    offset_array[~finite] = 0.0
    cov_array[~finite] = np.eye(dims)
    scale = np.maximum(np.max(np.abs(cov_array), axis=(1, 2)), 1.0)
    symmetric = np.all(
        np.abs(cov_array - np.swapaxes(cov_array, 1, 2))
        <= 1e-6 * np.abs(cov_array) + 1e-12 * scale[:, None, None],
        axis=(1, 2),
    )
    cov_array = 0.5 * (cov_array + np.swapaxes(cov_array, 1, 2))
    eigenvalues = np.linalg.eigvalsh(cov_array)
    ok = (
        finite
        & symmetric
        & (np.max(np.abs(offset_array), axis=1) <= MAX_ABS_COORDINATE_M)
        & (eigenvalues[:, 0] >= MIN_VARIANCE_M2)
        & (eigenvalues[:, -1] <= MAX_ABS_COVARIANCE_M2)
    ).tolist()
    out = []
    for k, (source, m) in enumerate(shaped):
        if ok[k]:
            out.append((source, m.target, m.config))
        else:
            bad[source] += 1
    good = np.asarray(ok, dtype=bool)
    return out, bad, offset_array[good], cov_array[good]


class FusionNode:
    """One robot's share of the fused estimator (see the module docstring).

    Feed it the other robots' :class:`MeasurementSet` as they arrive (:meth:`receive`), and once
    a round its own measurements and its frame's anchor (:meth:`step`); publish what
    :attr:`FusionResult.publish` holds.
    """

    def __init__(self, robot_id: str, dims: int, config: FusionConfig | None = None) -> None:
        if dims not in (1, 2, 3):
            raise ValueError(f"dims must be 1, 2 or 3, got {dims}")
        self.robot_id = robot_id
        self.dims = dims
        self.config = config or FusionConfig()
        # robot -> (its latest set, received at); the least recently received first. Checked
        # at each step, all together (cheaper than one small check per message).
        self._sets: OrderedDict[str, tuple[MeasurementSet, float]] = OrderedDict()
        # robot -> (the set, the compass sigma, its measurements checked and split, how many
        # were malformed): a set is checked once, at the first step that uses it, not every
        # round (sets arrive at about half the rate of the steps).
        self._prepared: dict[
            str, tuple[MeasurementSet, float, list[RelativeMeasurement], int, _Block]
        ] = {}
        self._seq = 0
        # The last full solve's model, for the rounds that only re-solve the offsets.
        self._linear: _Linearised | None = None
        threshold: dict[int, float] = {}
        if self.config.gate_probability is not None:
            for dof in range(1, dims + 1):
                # The chi-square quantile: chdtri is its inverse survival function.
                threshold[dof] = float(
                    scipy.special.chdtri(dof, 1.0 - self.config.gate_probability)
                )
        self._threshold = threshold

    # -- input ------------------------------------------------------------------------------
    def receive(self, message: MeasurementSet, now: float) -> None:
        """Keep the latest set of another robot (checked at :meth:`step`; bad ones left out)."""
        if message.robot == self.robot_id or self.config.max_robots == 0:
            return
        self._sets[message.robot] = (message, now)
        self._sets.move_to_end(message.robot)
        while len(self._sets) > self.config.max_robots:
            self._sets.popitem(last=False)

    def forget(self, robot: str) -> None:
        """Drop a robot's set at once (it left the team)."""
        self._sets.pop(robot, None)

    @property
    def senders(self) -> tuple[str, ...]:
        """The robots whose sets are held (least recently received first)."""
        return tuple(self._sets)

    # -- one round --------------------------------------------------------------------------
    def step(
        self,
        own: Iterable[Measurement],
        anchor: str | None,
        now: float,
        *,
        heading_std_rad: float = 0.0,
    ) -> FusionResult:
        """One round: our estimate in ``anchor``'s frame from everything held, and what to send.

        Never raises on what peers sent. ``anchor`` is our frame's anchor in the control graph
        (``None``: no frame yet). ``heading_std_rad`` is the compass's standard deviation per
        detection (our own compass's, taken for every robot of the team: sets do not carry
        it); with ``config.model_heading`` each robot's compass error is one unknown of the
        solve (:func:`heading_terms`), 0 models none.
        """
        timeout = self.config.message_timeout_s
        for robot in [r for r, (_, at) in self._sets.items() if not 0 <= now - at <= timeout]:
            del self._sets[robot]
        own = list(own)
        budget = self.config.max_measurements - len(own)
        chosen: list[tuple[str, MeasurementSet]] = []
        skipped = 0
        for robot, (message, _) in reversed(self._sets.items()):  # the most recent first
            size = min(len(message.measurements), MAX_EDGES)
            if size > budget:
                skipped += size
                continue
            budget -= size
            chosen.append((robot, message))
        sigma = heading_std_rad if self.config.model_heading and self.dims > 1 else 0.0
        sigma = sigma if sigma > 0 else 0.0
        prepared = self._prepared
        for robot in [r for r in prepared if r not in self._sets]:
            del prepared[robot]
        fresh: list[tuple[str, Iterable[Measurement]]] = [(self.robot_id, own)]
        for robot, message in chosen:
            cached = prepared.get(robot)
            if cached is None or cached[0] is not message or cached[1] != sigma:
                fresh.append((robot, message.measurements))
        keys, bad, offsets, covariances = _checked(fresh, self.dims)
        # what we publish: our tracks as they are (the split is every receiver's own model)
        published = [
            Measurement(target, config, offsets[k], covariances[k])
            for k, (source, target, config) in enumerate(keys)
            if source == self.robot_id
        ]
        checked, headings = self._model(keys, offsets, covariances, sigma)
        by_source: dict[str, list[RelativeMeasurement]] = {source: [] for source, _ in fresh}
        for m in checked:
            by_source[m.source].append(m)
        fresh_blocks = _Block.split(by_source, offsets, covariances, headings)
        for robot, message in chosen:
            if robot in by_source:
                listed = by_source[robot]
                prepared[robot] = (message, sigma, listed, bad[robot], fresh_blocks[robot])
        mine = by_source[self.robot_id]
        everything = list(mine)
        held = [fresh_blocks[self.robot_id]]
        dropped = skipped + bad[self.robot_id]
        for robot, _ in chosen:
            _, _, measurements, malformed, block = prepared[robot]
            everything.extend(measurements)
            held.append(block)
            dropped += malformed
        blocks: list[_Block] | None = held
        self._seq += 1
        publish = MeasurementSet(self.robot_id, now, self._seq, tuple(published))
        dims = self.dims
        if anchor is None:
            return FusionResult(False, None, None, None, "no frame yet", publish, dropped=dropped)
        result: FusionResult | None = None
        vertices = {v for m in everything for v in (m.source, m.target)}
        if len(vertices) > self.config.max_vertices:
            known = {self.robot_id, anchor, *self._sets}
            known |= {m.target for m in everything if m.source == self.robot_id}
            kept = [m for m in everything if m.source in known and m.target in known]
            dropped += len(everything) - len(kept)
            everything, blocks = kept, None
            vertices = {v for m in everything for v in (m.source, m.target)}
            if len(vertices) > self.config.max_vertices:
                reason = f"{len(vertices)} vertices, more than {self.config.max_vertices}"
                result = FusionResult(False, anchor, None, None, reason, publish, dropped=dropped)
        if result is None:
            result = self._offsets_only(blocks, anchor, sigma, publish, dropped, now)
        if result is None:
            result = self._solve(everything, blocks, anchor, sigma, publish, dropped, now)
        elif not result.fused:
            self._linear = None
        if anchor != self.robot_id or result.fused:
            return result
        # The anchor is the origin by definition, even when nothing measures it.
        zero = np.zeros(dims)
        return FusionResult(
            True,
            anchor,
            zero,
            np.zeros((dims, dims)),
            None,
            publish,
            members=(anchor,),
            positions={anchor: zero},
            dropped=dropped,
        )

    def _model(
        self,
        keys: list[tuple[str, str, str]],
        offsets: FloatArray,
        covs: FloatArray,
        heading_std_rad: float,
    ) -> tuple[list[RelativeMeasurement], FloatArray]:
        """Checked measurements (keys, stacked offsets and covariances) as the solve's model.

        With compass noise each one gets its share of its robot's compass error
        (:func:`heading_terms`); also returns the heading vectors, stacked (zeros: none).
        """
        headings = np.zeros(offsets.shape)
        if heading_std_rad <= 0 or not keys:
            model = [
                RelativeMeasurement(source, target, covs[k], offsets[k], config)
                for k, (source, target, config) in enumerate(keys)
            ]
            return model, headings
        noise, headings = heading_terms(
            offsets,
            covs,
            heading_std_rad,
            rate_hz=self.config.detection_rate_hz,
            accel_std=self.config.track_accel_std,
        )
        # A zero heading vector (a zero offset) is no heading at all.
        live = np.any(headings != 0.0, axis=1).tolist()
        model = [
            RelativeMeasurement(
                source, target, noise[k], offsets[k], config, headings[k] if live[k] else None
            )
            for k, (source, target, config) in enumerate(keys)
        ]
        return model, headings

    def _solve(
        self,
        measurements: list[RelativeMeasurement],
        blocks: list[_Block] | None,
        anchor: str,
        sigma: float,
        publish: MeasurementSet,
        dropped: int,
        now: float,
    ) -> FusionResult:
        """The full solve: assemble, factorise, gate from scratch; keep its model for later."""
        self._linear = None
        offered = measurements
        me, dims = self.robot_id, self.dims
        gated: list[Gated] = []
        terms: tuple[_Layout, _GateTerms | None, FloatArray] | None = None
        for _ in range(self.config.max_rejections + 1):
            component = next((c for c in components(measurements) if anchor in c), None)
            if component is None:
                reason = f"anchor {anchor} is in no measurement"
                return FusionResult(False, anchor, None, None, reason, publish, dropped=dropped)
            ordered: list[str] = component
            members = set(component)
            if me not in members:
                reason = f"not connected to anchor {anchor} through any measurement"
                if gated:
                    reason += f" (after gating {len(gated)})"
                return FusionResult(
                    False, anchor, None, None, reason, publish, gated=tuple(gated), dropped=dropped
                )
            inside = [m for m in measurements if m.source in members]
            try:
                solution = solve(
                    inside, anchor, covariances=False, joint=True, check=False, component=ordered
                )
            except (np.linalg.LinAlgError, ValueError) as err:
                reason = f"information matrix not positive definite ({err})"
                return FusionResult(False, anchor, None, None, reason, publish, dropped=dropped)
            terms = self._gate_terms(inside, solution)
            rejected = self._gate(inside, solution, terms)
            if rejected is None or len(gated) == self.config.max_rejections:
                break
            index, record = rejected
            gated.append(record)
            measurements = [m for m in measurements if m is not inside[index]]
        assert terms is not None and solution.joint is not None
        if me == anchor:  # the origin by definition
            block = np.zeros((dims, dims))
        else:
            k = solution.order.index(me)
            block = solution.joint[k * dims : (k + 1) * dims, k * dims : (k + 1) * dims]
        result = FusionResult(
            True,
            anchor,
            solution.positions[me],
            np.asarray(0.5 * (block + block.T), dtype=np.float64),
            None,
            publish,
            members=tuple(ordered),
            positions=solution.positions,
            gated=tuple(gated),
            used=len(inside),
            dropped=dropped,
        )
        if self.config.refactor_interval_s > 0 and blocks is not None:
            self._linear = _Linearised.of(
                offered,
                blocks,
                inside,
                solution,
                terms,
                anchor,
                sigma,
                now,
                result,
                self._threshold,
                self.config.refactor_tolerance,
            )
        return result

    def _gate_terms(
        self, measurements: list[RelativeMeasurement], solution: Solution
    ) -> tuple[_Layout, _GateTerms | None, FloatArray]:
        """The layout of ``measurements`` on ``solution``, the gate's terms, the noise whitening."""
        layout = _Layout.of(measurements, solution)
        whitening = _noise_whitening(measurements)
        if not self._threshold:
            return layout, None, whitening
        assert solution.joint is not None
        gate = _GateTerms.of(layout, solution.joint, whitening, self.config.min_redundancy)
        return layout, gate, whitening

    def _gate(
        self,
        measurements: list[RelativeMeasurement],
        solution: Solution,
        terms: tuple[_Layout, _GateTerms | None, FloatArray],
    ) -> tuple[int, Gated] | None:
        """The measurement to drop (index, record), or ``None`` when every one passes."""
        layout, gate, _ = terms
        if gate is None or not measurements:
            return None
        offsets = np.stack([_offset_of(m) for m in measurements])
        statistic = gate.statistics(layout.residuals(offsets, _unknowns(solution)))
        return self._worst(measurements, statistic, gate.dof)

    def _worst(
        self,
        measurements: list[RelativeMeasurement],
        statistic: FloatArray,
        dof: npt.NDArray[np.intp],
    ) -> tuple[int, Gated] | None:
        """The failing measurement with the largest statistic relative to its gate, if any."""
        limits = _limits(self._threshold, dof)
        ratio = statistic / limits
        failing = np.flatnonzero(statistic > limits).tolist()
        if not failing:
            return None
        # The largest statistic relative to its gate; ties in natural order of the measurement.
        k = min(
            failing,
            key=lambda j: (
                -float(ratio[j]),
                natural_key(measurements[j].source),
                natural_key(measurements[j].target),
                measurements[j].config,
            ),
        )
        m = measurements[k]
        threshold = self._threshold[int(dof[k])]
        return k, Gated(m.source, m.target, m.config, float(statistic[k]), int(dof[k]), threshold)

    def _offsets_only(
        self,
        blocks: list[_Block] | None,
        anchor: str,
        sigma: float,
        publish: MeasurementSet,
        dropped: int,
        now: float,
    ) -> FusionResult | None:
        """The round from the last full solve's model and this round's offsets, if it may be.

        ``None`` -- a full solve is due -- when the interval has passed, the anchor or the
        measurements held changed, some measurement's covariance moved beyond the tolerance, or
        some measurement fails the gate (``FusionConfig.refactor_interval_s``).
        """
        linear = self._linear
        if linear is None or blocks is None or (linear.anchor, linear.sigma) != (anchor, sigma):
            return None
        if not 0 <= now - linear.at < self.config.refactor_interval_s:
            return None
        if len(blocks) != len(linear.blocks):
            return None
        changed = [
            (new, old) for new, old in zip(blocks, linear.blocks, strict=True) if new is not old
        ]
        if any(new.keys != old.keys for new, old in changed):
            return None
        if changed and _Block.moved(
            [new for new, _ in changed], [old for _, old in changed], linear.tolerance
        ):
            return None
        offsets = np.concatenate([block.offsets for block in blocks])[linear.used]
        rhs = np.einsum("mkj,mj->mk", linear.gain, offsets)
        b = np.bincount(linear.rows.ravel(), rhs.ravel(), minlength=linear.size + 1)
        unknowns = np.concatenate([linear.joint @ b[: linear.size], np.zeros(1)])
        if linear.gate is not None:
            statistic = linear.gate.statistics(linear.layout.residuals(offsets, unknowns))
            if np.any(statistic > linear.limits):
                return None  # a measurement fails: the gate decides afresh
        base, dims = linear.result, self.dims
        positions = {v: unknowns[k * dims : (k + 1) * dims] for k, v in enumerate(linear.order)}
        positions[anchor] = np.zeros(dims)
        return FusionResult(
            True,
            anchor,
            positions[self.robot_id],
            base.covariance,
            None,
            publish,
            members=base.members,
            positions=positions,
            gated=base.gated,
            used=base.used,
            dropped=dropped,
            full_solve=False,
        )


@dataclass(frozen=True, eq=False)
class _Block:
    """One source's measurements as arrays: keys, offsets, track covariances, heading vectors.

    The track covariance is the one received or tracked (before the compass split): with the
    heading vectors, the quantity whose change forces a full solve.
    """

    keys: tuple[tuple[str, str, str], ...]
    offsets: FloatArray
    marginal: FloatArray
    heading: FloatArray

    @classmethod
    def split(
        cls,
        by_source: dict[str, list[RelativeMeasurement]],
        offsets: FloatArray,
        covariances: FloatArray,
        headings: FloatArray,
    ) -> dict[str, _Block]:
        """One block per source, from the stacked offsets, covariances and heading vectors.

        ``by_source`` lists the measurements in the order they are stacked, source by source.
        """
        out, start = {}, 0
        for source, listed in by_source.items():
            end = start + len(listed)
            keys = tuple((m.source, m.target, m.config) for m in listed)
            out[source] = cls(keys, offsets[start:end], covariances[start:end], headings[start:end])
            start = end
        return out

    @staticmethod
    def moved(new: list[_Block], old: list[_Block], tolerance: float) -> bool:
        """Whether any block of ``new`` is beyond ``tolerance`` of its ``old`` one (same keys).

        A track covariance that changed by more than ``tolerance`` relative (Frobenius), or a
        heading vector by more than ``tolerance`` of the track's standard deviation scale.
        """
        before = np.concatenate([block.marginal for block in old])
        if not len(before):
            return False
        after = np.concatenate([block.marginal for block in new])
        turned = np.concatenate([block.heading for block in new])
        turned -= np.concatenate([block.heading for block in old])
        scale = np.linalg.norm(before, axis=(1, 2))
        change = np.linalg.norm(after - before, axis=(1, 2)) / scale
        turn = np.linalg.norm(turned, axis=1) / np.sqrt(scale)
        return bool(np.max(change) > tolerance or np.max(turn) > tolerance)


def _limits(threshold: dict[int, float], dof: npt.NDArray[np.intp]) -> FloatArray:
    """The gate's threshold per measurement (infinite where nothing is tested)."""
    table = np.array([math.inf] + [threshold[k] for k in range(1, len(threshold) + 1)])
    return np.asarray(table[dof], dtype=np.float64)


@dataclass(frozen=True, eq=False)
class _Linearised:
    """What a full solve leaves for the rounds until the next (``FusionConfig.refactor_*``).

    The solve's linear model: the measurements offered (``keys``, in order) with their noise
    covariances and heading vectors, which of them it used (``used``, after gating), their
    layout on its unknowns, ``B^T W`` per used measurement (``gain``), ``H^-1`` and the gate's
    terms -- everything but the offsets.
    """

    anchor: str
    sigma: float
    at: float
    blocks: tuple[_Block, ...]
    tolerance: float
    used: npt.NDArray[np.intp]
    layout: _Layout
    gain: FloatArray
    joint: FloatArray
    gate: _GateTerms | None
    limits: FloatArray
    order: tuple[str, ...]
    result: FusionResult

    @property
    def rows(self) -> npt.NDArray[np.intp]:
        return self.layout.rows

    @property
    def size(self) -> int:
        return self.layout.size

    @classmethod
    def of(
        cls,
        offered: list[RelativeMeasurement],
        blocks: list[_Block],
        inside: list[RelativeMeasurement],
        solution: Solution,
        terms: tuple[_Layout, _GateTerms | None, FloatArray],
        anchor: str,
        sigma: float,
        now: float,
        result: FusionResult,
        threshold: dict[int, float],
        tolerance: float,
    ) -> _Linearised:
        assert solution.joint is not None
        layout, gate, whitening = terms
        position = {id(m): k for k, m in enumerate(offered)}
        used = np.array([position[id(m)] for m in inside], dtype=np.intp)
        # B^T W: W = L^-T L^-1 of the used measurements' noise.
        weight = np.einsum("mji,mjk->mik", whitening, whitening)
        gain = np.einsum("mil,mij->mlj", layout.design, weight)
        limits = _limits(threshold, gate.dof) if gate is not None else np.zeros(0)
        return cls(
            anchor,
            sigma,
            now,
            tuple(blocks),
            tolerance,
            used,
            layout,
            gain,
            solution.joint,
            gate,
            limits,
            solution.order,
            result,
        )


def leave_one_out_statistics(
    measurements: list[RelativeMeasurement],
    solution: Solution,
    min_redundancy: float = 1e-6,
) -> tuple[FloatArray, npt.NDArray[np.intp]]:
    """Each measurement's leave-one-out innovation statistic and its degrees of freedom.

    ``solution`` is ``coordinator.crlb.solve(measurements, anchor, joint=True)``. For
    measurement ``m`` with residual ``r = z - (p_t - p_s)`` and ``P`` the covariance of the
    fitted ``p_t - p_s``, the innovation of ``z`` against the solution *without* ``m`` has the
    statistic ``r^T (R - P)^-1 r`` (docs/fusion.md derives it), chi-square with ``d`` degrees of
    freedom when ``m`` is right. With heading unknowns (the compass model) the fitted value is
    ``p_t - p_s + a eta_s`` and ``P`` its covariance, heading included; ``R`` is the noise of
    ``m`` alone. Only the directions whose redundancy -- the eigenvalues of
    ``I - L^-1 P L^-T``, ``R = L L^T``, in ``[0, 1]`` -- reaches ``min_redundancy`` count; a
    bridge has none (``dof = 0``, statistic 0).
    """
    if solution.joint is None:
        raise ValueError("the solution needs its joint covariance (solve(..., joint=True))")
    if not measurements:
        return np.zeros(0), np.zeros(0, dtype=np.intp)
    layout = _Layout.of(measurements, solution)
    terms = _GateTerms.of(layout, solution.joint, _noise_whitening(measurements), min_redundancy)
    offsets = np.stack([_offset_of(m) for m in measurements])
    return terms.statistics(layout.residuals(offsets, _unknowns(solution))), terms.dof


def _offset_of(m: RelativeMeasurement) -> FloatArray:
    return np.zeros(m.dims) if m.offset is None else np.asarray(m.offset, dtype=np.float64)


def _noise_whitening(measurements: list[RelativeMeasurement]) -> FloatArray:
    """``L^-1`` per measurement, ``R = L L^T`` its noise covariance (M x d x d)."""
    chol = np.linalg.cholesky(np.stack([m.covariance for m in measurements]))
    return np.asarray(np.linalg.inv(chol), dtype=np.float64)


def _unknowns(solution: Solution) -> FloatArray:
    """The solution as one vector in ``H``'s row order (positions, then headings), and a 0."""
    parts = [solution.positions[v] for v in solution.order]
    parts.append(np.array([solution.heading_errors[v] for v in solution.headings]))
    parts.append(np.zeros(1))
    return np.asarray(np.concatenate(parts), dtype=np.float64)


@dataclass(frozen=True, eq=False)
class _Layout:
    """Each measurement as ``z = B x + e`` over a solution's unknowns (vectorised).

    ``B`` is ``[-I (source), +I (target), a (the source's heading)]``; ``rows[m, c]`` is the
    unknown column ``c`` of measurement ``m`` multiplies, ``size`` (one past the last) for the
    anchor, a vertex outside the component or no heading -- a zero-padded row.
    """

    rows: npt.NDArray[np.intp]
    design: FloatArray
    size: int

    @classmethod
    def of(cls, measurements: list[RelativeMeasurement], solution: Solution) -> _Layout:
        dims = measurements[0].dims
        order = solution.order
        n = len(order)
        size = n * dims + len(solution.headings)
        index = {v: k for k, v in enumerate(order)}
        h_index = {v: n * dims + k for k, v in enumerate(solution.headings)}
        span = np.arange(dims)
        count = len(measurements)
        s = np.array([index.get(m.source, -1) for m in measurements], dtype=np.intp)
        t = np.array([index.get(m.target, -1) for m in measurements], dtype=np.intp)
        local = 2 * dims + 1
        rows = np.full((count, local), size, dtype=np.intp)
        rows[:, :dims] = np.where(s[:, None] >= 0, s[:, None] * dims + span, size)
        rows[:, dims : 2 * dims] = np.where(t[:, None] >= 0, t[:, None] * dims + span, size)
        design = np.zeros((count, dims, local))
        design[:, :, :dims] = -np.eye(dims)
        design[:, :, dims : 2 * dims] = np.eye(dims)
        which = [
            (k, h_index[m.source], m.heading)
            for k, m in enumerate(measurements)
            if m.heading is not None and m.source in h_index
        ]
        if which:
            at = np.array([k for k, _, _ in which], dtype=np.intp)
            rows[at, 2 * dims] = np.array([h for _, h, _ in which], dtype=np.intp)
            design[at, :, 2 * dims] = np.stack([np.asarray(a, dtype=np.float64) for *_, a in which])
        return cls(rows, design, size)

    def residuals(self, offsets: FloatArray, unknowns: FloatArray) -> FloatArray:
        """``z - B x`` per measurement (``unknowns``: :func:`_unknowns`, the padding 0 last)."""
        fitted = np.einsum("mik,mk->mi", self.design, unknowns[self.rows])
        return np.asarray(offsets - fitted, dtype=np.float64)


@dataclass(frozen=True, eq=False)
class _GateTerms:
    """What the leave-one-out statistic needs besides the residuals (fixed by the solve)."""

    project: FloatArray
    """``V^T L^-1`` per measurement: residual -> its coordinates along the redundancy axes."""
    scale: FloatArray
    """``1 / redundancy`` along each axis that is tested, 0 along the others."""
    dof: npt.NDArray[np.intp]

    @classmethod
    def of(
        cls, layout: _Layout, joint: FloatArray, whitening: FloatArray, min_redundancy: float
    ) -> _GateTerms:
        size = layout.size
        padded = np.zeros((size + 1, size + 1))
        padded[:size, :size] = joint
        rows, design = layout.rows, layout.design
        sub = padded[rows[:, :, None], rows[:, None, :]]
        fitted = np.einsum("mik,mkl,mjl->mij", design, sub, design)
        scaled = np.einsum("mij,mjk,mlk->mil", whitening, fitted, whitening)
        dims = whitening.shape[1]
        redundancy, vectors = np.linalg.eigh(
            np.eye(dims)[None] - 0.5 * (scaled + np.swapaxes(scaled, 1, 2))
        )
        tested = redundancy >= min_redundancy
        scale = np.where(tested, 1.0 / np.where(tested, redundancy, 1.0), 0.0)
        project = np.einsum("mji,mjk->mik", vectors, whitening)
        return cls(project, scale, np.asarray(tested.sum(axis=1), dtype=np.intp))

    def statistics(self, residuals: FloatArray) -> FloatArray:
        """``r^T (R - P)^-1 r`` over the tested directions, per measurement."""
        projected = np.einsum("mij,mj->mi", self.project, residuals) ** 2
        return np.asarray((projected * self.scale).sum(axis=1), dtype=np.float64)
