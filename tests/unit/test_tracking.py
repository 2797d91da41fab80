"""Direct tests of the neighbour tracks and the compass rotation (agent/tracking.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.tracking import NeighbourTrack, rotate_to_north

MEASUREMENT_STD_M = 0.1
MEASUREMENT_COV_M2 = np.eye(2) * MEASUREMENT_STD_M**2
RATE_HZ = 10.0


def rotation(yaw_rad: float) -> np.ndarray:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s], [s, c]])


def assert_symmetric_psd(covariance: np.ndarray) -> None:
    assert np.allclose(covariance, covariance.T, rtol=0.0, atol=1e-15)
    assert np.linalg.eigvalsh(covariance).min() >= -1e-12


def static_track(
    truth: np.ndarray, rng: np.random.Generator, updates: int, *, accel_std: float
) -> tuple[NeighbourTrack, list[np.ndarray]]:
    """Track a neighbour at a fixed ``truth`` offset; every posterior covariance on the way."""
    track = NeighbourTrack(
        truth + rng.normal(0.0, MEASUREMENT_STD_M, 2), MEASUREMENT_COV_M2, 0.0, accel_std=accel_std
    )
    covariances = [track.covariance]
    for k in range(1, updates + 1):
        measured = truth + rng.normal(0.0, MEASUREMENT_STD_M, 2)
        track.update(measured, MEASUREMENT_COV_M2, k / RATE_HZ)
        covariances.append(track.covariance)
    return track, covariances


# -- NeighbourTrack ---------------------------------------------------------------------------


def test_static_neighbour_converges_to_the_true_offset_under_noise() -> None:
    truth = np.array([2.0, -1.0])
    track, _ = static_track(truth, np.random.default_rng(42), 200, accel_std=0.01)
    assert track.updates == 201
    # Far better than one measurement (per-axis std 0.1 m): the filter averages.
    assert np.linalg.norm(track.offset - truth) < 0.03
    assert track.offset.shape == (2,) and track.offset.dtype == np.float64


def test_covariance_shrinks_and_stays_symmetric_positive_semidefinite() -> None:
    truth = np.array([0.5, 1.5])
    _, covariances = static_track(truth, np.random.default_rng(1), 50, accel_std=0.3)
    for covariance in covariances:
        assert_symmetric_psd(covariance)
    first, last = np.trace(covariances[0]), np.trace(covariances[-1])
    assert first == pytest.approx(np.trace(MEASUREMENT_COV_M2))  # the first measurement's
    assert last < first / 2


def test_covariance_is_not_overconfident_over_seeded_trials() -> None:
    truth = np.array([-1.0, 3.0])
    rng = np.random.default_rng(7)
    nees = []  # normalised estimation error squared: its mean is dims (2) if P is honest
    for _ in range(60):
        track, _ = static_track(truth, rng, 20, accel_std=0.3)
        error = track.offset - truth
        nees.append(float(error @ np.linalg.solve(track.covariance, error)))
    # An overconfident covariance gives a much larger mean, a very pessimistic one a smaller.
    assert 0.8 < np.mean(nees) < 2.6


def test_neighbour_moving_at_constant_velocity_is_tracked_without_lag() -> None:
    rng = np.random.default_rng(3)
    velocity_m_s = np.array([0.5, -0.2])
    start = np.array([1.0, 1.0])
    track = NeighbourTrack(start, MEASUREMENT_COV_M2, 0.0)
    for k in range(1, 101):
        t = k / RATE_HZ
        track.update(
            start + velocity_m_s * t + rng.normal(0.0, MEASUREMENT_STD_M, 2), MEASUREMENT_COV_M2, t
        )
    truth = start + velocity_m_s * 10.0  # 5.4 m from the start
    assert np.linalg.norm(track.offset - truth) < 0.12


def test_out_of_order_measurement_is_ignored() -> None:
    track = NeighbourTrack(np.array([1.0, 0.0]), MEASUREMENT_COV_M2, 5.0)
    track.update(np.array([1.2, 0.0]), MEASUREMENT_COV_M2, 6.0)
    offset, covariance = track.offset.copy(), track.covariance.copy()
    track.update(np.array([9.0, 9.0]), MEASUREMENT_COV_M2, 5.5)
    assert np.array_equal(track.offset, offset) and np.array_equal(track.covariance, covariance)
    assert track.updates == 2 and track.last_update == 6.0


def test_distance_is_the_norm_of_the_filtered_offset() -> None:
    assert NeighbourTrack(np.array([3.0, -4.0]), MEASUREMENT_COV_M2, 0.0).distance_m() == 5.0
    three_d = NeighbourTrack(np.array([1.0, 2.0, 2.0]), np.eye(3) * 0.01, 0.0)
    assert three_d.distance_m() == pytest.approx(3.0)
    assert NeighbourTrack(np.array([-2.5]), np.eye(1) * 0.01, 0.0).distance_m() == 2.5


# -- rotate_to_north --------------------------------------------------------------------------


@pytest.mark.parametrize("yaw_rad", [0.0, 0.4, math.pi / 2, -2.5, math.pi])
def test_rotation_turns_the_body_offset_by_the_yaw(yaw_rad: float) -> None:
    body = np.array([1.5, -0.5])
    offset, _ = rotate_to_north(body, np.eye(2) * 0.01, yaw_rad, 0.0)
    # As complex numbers, a rotation by the yaw is a product with exp(i yaw).
    expected = complex(body[0], body[1]) * complex(math.cos(yaw_rad), math.sin(yaw_rad))
    assert offset == pytest.approx([expected.real, expected.imag], abs=1e-12)


def test_facing_north_a_target_ahead_is_north_and_one_to_the_left_is_west() -> None:
    offset, _ = rotate_to_north(np.array([1.0, 0.0]), np.eye(2), math.pi / 2, 0.0)
    assert offset == pytest.approx([0.0, 1.0])
    offset, _ = rotate_to_north(np.array([0.0, 1.0]), np.eye(2), math.pi / 2, 0.0)
    assert offset == pytest.approx([-1.0, 0.0])


def test_exact_compass_rotates_the_covariance_without_adding_to_it() -> None:
    covariance = np.diag([0.04, 0.01])  # long along the body's x axis
    _, rotated = rotate_to_north(np.array([2.0, 0.0]), covariance, math.pi / 2, 0.0)
    assert rotated == pytest.approx(np.diag([0.01, 0.04]))  # now long along north
    _, oblique = rotate_to_north(np.array([2.0, 0.0]), covariance, 0.3, 0.0)
    assert oblique == pytest.approx(rotation(0.3) @ covariance @ rotation(0.3).T)
    assert np.trace(oblique) == pytest.approx(0.05)


def test_compass_noise_adds_the_covariance_found_by_monte_carlo() -> None:
    rng = np.random.default_rng(2024)
    body = np.array([3.0, 1.0])
    covariance = np.array([[0.02, 0.005], [0.005, 0.01]])
    yaw_rad, yaw_std_rad = 0.7, 0.03
    offset, predicted = rotate_to_north(body, covariance, yaw_rad, yaw_std_rad)
    samples = 200_000
    bodies = rng.multivariate_normal(body, covariance, samples)
    yaws = rng.normal(yaw_rad, yaw_std_rad, samples)
    c, s = np.cos(yaws), np.sin(yaws)
    rotated = np.column_stack(
        [c * bodies[:, 0] - s * bodies[:, 1], s * bodies[:, 0] + c * bodies[:, 1]]
    )
    assert offset == pytest.approx(rotated.mean(axis=0), abs=5e-3)
    empirical = np.cov(rotated, rowvar=False)
    # The yaw noise is a large part: without it the prediction would be far off.
    without_yaw = rotation(yaw_rad) @ covariance @ rotation(yaw_rad).T
    assert np.abs(empirical - without_yaw).max() > 0.003
    assert predicted == pytest.approx(empirical, rel=0.03, abs=2e-4)
    assert_symmetric_psd(predicted)


def test_compass_noise_matches_the_analytic_jacobian() -> None:
    body = np.array([-1.0, 2.0])
    yaw_rad, yaw_std_rad = -1.1, 0.05
    _, predicted = rotate_to_north(body, np.zeros((2, 2)), yaw_rad, yaw_std_rad)
    # d(R(yaw) body)/d yaw, written out.
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    jacobian = np.array([-s * body[0] - c * body[1], c * body[0] - s * body[1]])
    assert predicted == pytest.approx(np.outer(jacobian, jacobian) * yaw_std_rad**2, abs=1e-15)


def test_in_3d_the_yaw_turns_the_horizontal_plane_and_keeps_the_vertical() -> None:
    body = np.array([1.0, 0.0, 0.5])
    covariance = np.diag([0.04, 0.01, 0.09])
    offset, rotated = rotate_to_north(body, covariance, math.pi / 2, 0.02)
    assert offset == pytest.approx([0.0, 1.0, 0.5])
    assert rotated[2, 2] == pytest.approx(0.09)
    assert rotated[2, :2] == pytest.approx([0.0, 0.0]) and rotated[:2, 2] == pytest.approx(
        [0.0, 0.0]
    )
    # The compass noise spreads the target across the line of sight (now east-west).
    assert rotated[0, 0] == pytest.approx(0.01 + 0.02**2) and rotated[1, 1] == pytest.approx(0.04)


@pytest.mark.parametrize(
    ("yaw_rad", "sign"), [(0.3, 1.0), (-1.5, 1.0), (math.pi, -1.0), (2.0, -1.0)]
)
def test_in_1d_a_yaw_facing_backwards_flips_the_line(yaw_rad: float, sign: float) -> None:
    covariance = np.array([[0.02]])
    offset, rotated = rotate_to_north(np.array([1.5]), covariance, yaw_rad, 0.1)
    assert offset == pytest.approx([1.5 * sign])
    assert np.array_equal(rotated, covariance) and rotated is not covariance


# -- innovation gating --------------------------------------------------------------------------


def test_chi_square_gate_is_the_quantile() -> None:
    from agent.tracking import chi_square_gate

    assert chi_square_gate(0.9999, 1) == pytest.approx(15.137, abs=1e-3)
    assert chi_square_gate(0.9999, 2) == pytest.approx(-2 * math.log(1e-4), rel=1e-12)
    assert chi_square_gate(0.95, 3) == pytest.approx(7.815, abs=1e-3)
    with pytest.raises(ValueError, match="probability"):
        chi_square_gate(1.0, 2)


def test_the_gate_passes_right_detections_at_its_rate() -> None:
    from agent.tracking import chi_square_gate

    rng = np.random.default_rng(11)
    truth = np.array([1.0, 2.0])
    gate = chi_square_gate(0.99, 2)
    track = NeighbourTrack(truth, MEASUREMENT_COV_M2, 0.0, accel_std=0.3)
    accepted = 0
    statistics = []
    updates = 4000
    for k in range(1, updates + 1):
        measured = truth + rng.normal(0.0, MEASUREMENT_STD_M, 2)
        accepted += track.update(measured, MEASUREMENT_COV_M2, k / RATE_HZ, gate=gate)
        assert track.last_statistic is not None
        statistics.append(track.last_statistic)
    # The statistic of a consistent filter is chi-square(2): mean 2; 1 % beyond the gate.
    assert np.mean(statistics) == pytest.approx(2.0, rel=0.1)
    assert 1 - accepted / updates == pytest.approx(0.01, abs=0.006)
    assert track.rejected == updates - accepted


def test_a_gross_detection_is_rejected_and_does_not_move_the_track() -> None:
    from agent.tracking import chi_square_gate

    rng = np.random.default_rng(5)
    truth = np.array([1.0, 0.0])
    gate = chi_square_gate(0.9999, 2)
    gated = NeighbourTrack(truth, MEASUREMENT_COV_M2, 0.0, accel_std=0.05)
    plain = NeighbourTrack(truth, MEASUREMENT_COV_M2, 0.0, accel_std=0.05)
    t = 0.0
    for _ in range(100):
        t += 0.1
        z = truth + rng.normal(0.0, MEASUREMENT_STD_M, 2)
        gated.update(z, MEASUREMENT_COV_M2, t, gate=gate)
        plain.update(z, MEASUREMENT_COV_M2, t)
    before = gated.offset.copy()
    t += 0.1
    assert not gated.update(truth + np.array([0.0, 1.5]), MEASUREMENT_COV_M2, t, gate=gate)
    plain.update(truth + np.array([0.0, 1.5]), MEASUREMENT_COV_M2, t)
    assert gated.rejected == 1 and gated.rejected_run == 1 and gated.rejected_since == t
    assert np.linalg.norm(gated.offset - before) < 0.01  # only the prediction step (0.1 s)
    assert np.linalg.norm(plain.offset - truth) > 0.05  # absorbed without the gate
    # The next right detection is accepted and ends the run of rejections.
    t += 0.1
    assert gated.update(truth, MEASUREMENT_COV_M2, t, gate=gate)
    assert gated.rejected_run == 0 and gated.rejected_since is None
    # Without a gate nothing is ever rejected; a NaN statistic is.
    nan = np.array([math.nan, 0.0])
    assert not gated.update(nan, MEASUREMENT_COV_M2, t + 0.1, gate=gate)


def test_a_capped_gate_rejects_a_whole_failure_an_uncapped_one_lets_it_in() -> None:
    from agent.tracking import chi_square_gate

    gate = chi_square_gate(0.9999, 2)
    rng = np.random.default_rng(9)
    truth = np.array([1.0, 0.0])
    cov = np.eye(2) * 0.015**2

    def run(horizon: float | None) -> tuple[int, float]:
        track = NeighbourTrack(truth, cov, 0.0, accel_std=0.3)
        t, worst = 0.0, 0.0
        for k in range(80):  # 2 s right, 1 s 0.2 m off (a marker failure), 5 s right
            t += 0.1
            z = truth + rng.normal(0.0, 0.015, 2) + (np.array([0.0, 0.2]) if 20 <= k < 30 else 0)
            track.update(z, cov, t, gate=gate, gate_horizon_s=horizon)
            worst = max(worst, float(np.linalg.norm(track.offset - truth)))
        return track.rejected, worst

    rejected, worst = run(0.2)
    assert rejected >= 10 and worst < 0.05
    _, uncapped_worst = run(None)
    assert uncapped_worst > 0.1  # the failure got in (and took the track away)


@pytest.mark.parametrize("dims", [1, 2, 3])
def test_prediction_is_the_constant_velocity_model_at_every_interval(dims: int) -> None:
    # x' = F x, P' = F P F^T + Q with F = [[I, dt I], [0, I]] and the white-acceleration Q,
    # built here with np.block as the reference; the track writes them entry by entry.
    accel_std = 0.3
    track = NeighbourTrack(np.arange(1.0, dims + 1.0), np.eye(dims) * 1e-2, 0.0, accel_std=0.3)
    x, p = track._kf.x.copy(), track._kf.P.copy()
    eye, zero, q = np.eye(dims), np.zeros((dims, dims)), accel_std**2
    stamp = 0.0
    for dt in (0.1, 0.05, 0.7, 0.1):
        f = np.block([[eye, dt * eye], [zero, eye]])
        noise = q * np.block([[eye * dt**3 / 3, eye * dt**2 / 2], [eye * dt**2 / 2, eye * dt]])
        x, p = f @ x, f @ p @ f.T + noise
        stamp += dt
        track._predict_to(stamp)
        np.testing.assert_allclose(track._kf.x, x, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(track._kf.P, p, rtol=1e-12, atol=1e-15)
