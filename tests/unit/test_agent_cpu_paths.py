"""The agent's cheap paths give the numpy forms' results to the bit (agent/core.py, tracking.py).

Detections are turned to north all at once, bounds are checked on plain floats and the estimate
is summed entry by entry (issue 11: numpy's per-call cost on 2x2 arrays was most of an agent's
CPU). Each is checked here against the numpy form it replaced, written out as the reference:
the published poses, covariances and gating decisions must not move by a bit.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.core import (
    AgentConfig,
    AgentCore,
    ControlGraphReceived,
    CoordinatorsChanged,
    DetectionsReceived,
    PoseReceived,
    RobotsChanged,
    _all_within,
    _out_of_range_rows,
)
from agent.tracking import NeighbourTrack, rotate_all_to_north, rotate_to_north
from protocol.messages import (
    COVARIANCE_PSD_RTOL,
    MAX_ABS_COORDINATE_M,
    MAX_ABS_COVARIANCE_M2,
    ControlGraphMessage,
    Detection,
    Detections,
    FrameInfo,
    ParentLink,
    Pose,
)

TEAM = "t"

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
scales = st.sampled_from([0.0, -0.0, 1e-300, 1e-9, 1e-3, 1.0, 1e3, 1e5])


def same(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal to the bit (signed zeros included), of the same shape and type."""
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


# -- turning detections to north --------------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(
    dims=st.sampled_from([1, 2, 3]),
    count=st.integers(1, 16),
    seed=st.integers(0, 2**32 - 1),
    scale=scales,
    yaw_rad=st.one_of(finite, st.sampled_from([0.0, math.pi, -math.pi / 2, 1e-300])),
    yaw_std_rad=st.sampled_from([0.0, 1e-9, 0.02, 0.1, 2 * math.pi]),
)
def test_all_detections_at_once_turn_to_north_as_each_alone(
    dims: int, count: int, seed: int, scale: float, yaw_rad: float, yaw_std_rad: float
) -> None:
    rng = np.random.default_rng(seed)
    bodies = rng.normal(size=(count, dims)) * scale
    factors = rng.normal(size=(count, dims, dims))
    covariances = factors @ factors.transpose(0, 2, 1) * abs(scale)
    offsets, rotated = rotate_all_to_north(bodies, covariances, yaw_rad, yaw_std_rad)
    for k in range(count):
        offset, covariance = rotate_to_north(bodies[k], covariances[k], yaw_rad, yaw_std_rad)
        assert same(offsets[k], offset) and same(rotated[k], covariance)


def test_signed_zeros_turn_as_each_alone() -> None:
    for dims in (2, 3):
        for yaw_rad in (0.0, math.pi, -2.5, 2.5):
            bodies = np.array([np.zeros(dims), -np.zeros(dims), np.ones(dims)])
            covariances = np.array([np.zeros((dims, dims)), -np.eye(dims), np.eye(dims)])
            offsets, rotated = rotate_all_to_north(bodies, covariances, yaw_rad, 0.05)
            for k in range(3):
                offset, covariance = rotate_to_north(bodies[k], covariances[k], yaw_rad, 0.05)
                assert same(offsets[k], offset) and same(rotated[k], covariance)


# -- bounds on plain floats -------------------------------------------------------------------

awkward = st.one_of(
    finite,
    st.sampled_from(
        [math.nan, math.inf, -math.inf, 1e6, -1e6, 1e6 + 1e-9, -0.0, 2e6, 1e300, -1e300]
    ),
)


def reference_out_of_range(position: np.ndarray, covariance: np.ndarray) -> str | None:
    """The numpy form the agent used before (issue 11), verbatim."""
    if not np.abs(position).max() <= MAX_ABS_COORDINATE_M:
        return f"estimate out of range (position beyond {MAX_ABS_COORDINATE_M:g} m)"
    scale = float(np.abs(covariance).max())
    if not scale <= MAX_ABS_COVARIANCE_M2:
        return f"estimate out of range (covariance beyond {MAX_ABS_COVARIANCE_M2:g} m^2)"
    if float(np.diagonal(covariance).min()) < 0.0:
        return "estimate out of range (negative variance)"
    if len(covariance) == 2:
        a, b, c = float(covariance[0, 0]), float(covariance[0, 1]), float(covariance[1, 1])
        smallest = 0.5 * (a + c) - math.hypot(0.5 * (a - c), b)
    elif len(covariance) == 3:
        smallest = float(np.linalg.eigvalsh(covariance)[0])
    else:
        smallest = 0.0
    if smallest < -COVARIANCE_PSD_RTOL * scale:
        return "estimate out of range (covariance not positive semi-definite)"
    return None


@settings(max_examples=500, deadline=None)
@given(
    values=st.lists(awkward, min_size=1, max_size=9),
    bound=st.sampled_from([MAX_ABS_COORDINATE_M, MAX_ABS_COVARIANCE_M2, 0.0, 1.0]),
)
def test_bounds_on_plain_floats_are_numpys(values: list[float], bound: float) -> None:
    assert _all_within(values, bound) == bool(np.abs(np.array(values)).max() <= bound)


@settings(max_examples=500, deadline=None)
@given(
    dims=st.sampled_from([1, 2, 3]),
    entries=st.lists(awkward, min_size=12, max_size=12),
    psd=st.booleans(),
)
def test_estimate_bounds_on_plain_floats_are_numpys(
    dims: int, entries: list[float], psd: bool
) -> None:
    position = np.array(entries[:dims])
    square = np.array(entries[3 : 3 + dims * dims]).reshape(dims, dims)
    with np.errstate(all="ignore"):
        covariance = square @ square.T if psd else 0.5 * (square + square.T)
    expected = reference_out_of_range(position, covariance)
    assert _out_of_range_rows(position.tolist(), covariance.tolist()) == expected


# -- the tracks' cached readings --------------------------------------------------------------


@pytest.mark.parametrize("dims", [1, 2, 3])
def test_track_readings_are_the_filters_and_follow_every_update(dims: int) -> None:
    rng = np.random.default_rng(dims)
    track = NeighbourTrack(rng.normal(size=dims), np.eye(dims) * 0.01, 0.0)
    for k in range(1, 30):
        for _ in range(2):  # read twice: the second reading is the cached one
            block = track._kf.P[:dims, :dims]
            assert same(track.covariance, 0.5 * (block + block.T))
            assert same(track.offset, np.asarray(track._kf.x[:dims, 0], dtype=np.float64))
        with pytest.raises(ValueError, match="read-only"):
            track.offset[0] = 0.0
        with pytest.raises(ValueError, match="read-only"):
            track.covariance[0, 0] = 0.0
        gate = 5.0 if k % 3 == 0 else None  # the gate's restore path too
        offset = rng.normal(size=dims) * (10.0 if k % 5 == 0 else 0.1)
        track.update(offset, np.eye(dims) * 0.01, k / 10.0, gate=gate, gate_horizon_s=0.05)


# -- the whole detections path against the per-detection numpy form --------------------------


def graph() -> ControlGraphMessage:
    robots = ("1", "2", "3", "4")
    return ControlGraphMessage(
        epoch=1,
        coordinator="c",
        anchor="1",
        parents={"2": ParentLink("1", "cam"), "3": ParentLink("2", "cam")},
        frames=(FrameInfo("1", robots[1:]),),
        members=robots,
        objective="error",
        criterion="mean",
        policy="neutral",
        stamp=0.0,
    )


@pytest.mark.parametrize("gate", [None, 0.99])
def test_tracks_and_estimates_are_the_per_detection_numpy_forms(gate: float | None) -> None:
    rng = np.random.default_rng(11)
    config = AgentConfig(team=TEAM, robot_id="3", gate_probability=gate, gate_horizon_s=0.15)
    core = AgentCore(config)
    core.handle(CoordinatorsChanged(frozenset({"c"}), 0.0))
    core.handle(RobotsChanged(frozenset({"1", "2", "3", "4"}), 0.0))
    core.handle(ControlGraphReceived(graph(), 0.0))
    reference: dict[tuple[str, str], NeighbourTrack] = {}
    truth = {"1": (2.0, 1.0), "2": (1.0, -0.5), "4": (-1.5, 0.3)}
    for k in range(1, 80):
        now = k / 10.0
        yaw, yaw_std = 0.4 + rng.normal(0.0, 0.02), 0.02
        detections = []
        for target, (x, y) in truth.items():
            for name in ("cam", "lidar"):
                shift = 3.0 if rng.random() < 0.05 else 0.0  # gross failures for the gate
                position = (x + rng.normal(0, 0.02) + shift, y + rng.normal(0, 0.02))
                a = rng.normal(size=(2, 2)) * 0.05
                covariance = tuple(map(tuple, (a @ a.T + np.eye(2) * 1e-4).tolist()))
                detections.append(Detection(target, name, position, covariance, now))
        message = Detections("3", now, yaw, tuple(detections), yaw_std)
        core.handle(DetectionsReceived(message, now))
        # The form before (issue 11): one detection at a time, numpy all the way.
        for detection in detections:
            offset, covariance = rotate_to_north(
                np.asarray(detection.position, dtype=np.float64),
                np.asarray(detection.covariance, dtype=np.float64),
                yaw,
                yaw_std,
            )
            key = (detection.target, detection.config)
            track = reference.get(key)
            if track is None:
                reference[key] = NeighbourTrack(offset, covariance, now)
            else:
                with np.errstate(all="ignore"):
                    accepted = track.update(
                        offset, covariance, now, gate=core._gate, gate_horizon_s=0.15
                    )
                since = track.rejected_since
                if not accepted and since is not None and now - since >= config.gate_reset_s:
                    reference[key] = NeighbourTrack(offset, covariance, now)
        assert set(core.tracks) == set(reference)
        for key, track in core.tracks.items():
            assert same(track.offset, reference[key].offset)
            assert same(track.covariance, reference[key].covariance)
            assert track.rejected == reference[key].rejected
        parent = Pose(
            "2", "1", 1, None, (1.25, -0.75), ((0.02, 0.001), (0.001, 0.03)), 1, "aligned", now
        )
        core.handle(PoseReceived(parent, now))
        ours = reference[("2", "cam")]
        position = np.asarray(parent.position, dtype=np.float64) - ours.offset
        summed = np.asarray(parent.covariance, dtype=np.float64) + ours.covariance
        assert core.position is not None and core.covariance is not None
        assert same(core.position, position)
        assert same(core.covariance, 0.5 * (summed + summed.T))
    assert gate is None or core.gated_total > 0
