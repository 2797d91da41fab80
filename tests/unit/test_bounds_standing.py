"""The bound of the simulator's model (sim_harness/bounds.py): standing tracks, biased ranges.

A biased range sensor's reading carries ``(1 + bias')^2 / var`` of information about the
distance, not ``1 / var`` (the last tests).

A track's Kalman covariance assumes a target whose velocity wanders with the tracker's
acceleration noise; a standing target's track only carries its detections' noise through the
filter. The reference is the track itself (:class:`agent.tracking.NeighbourTrack`): linear in
its detections, so its error is ``sum_k G_k v_k`` with ``G_k`` its response to a unit
detection at step ``k`` -- measured here by feeding it one unit detection at a time.
"""

from __future__ import annotations

import numpy as np
import pytest

from agent.tracking import NeighbourTrack
from sim_harness.bounds import scenario_bound, steady_track_split
from sim_harness.scenarios import load_scenario

RATE_HZ = 10.0


def track_error_covariance(r: np.ndarray, steps: int) -> np.ndarray:
    """The covariance of a standing target's track after ``steps`` detections of noise ``r``."""
    dims = r.shape[0]
    covariance = np.zeros((dims, dims))
    for k in range(steps):
        response = np.zeros((dims, dims))
        for i in range(dims):
            unit = np.zeros(dims)
            unit[i] = 1.0
            track = NeighbourTrack(unit if k == 0 else np.zeros(dims), r, 0.0)
            for j in range(1, steps):
                track.update(unit if j == k else np.zeros(dims), r, j / RATE_HZ)
            response[:, i] = track.offset
        covariance += response @ r @ response.T
    return covariance


def test_a_standing_targets_track_error_is_its_filters_response_to_the_noise() -> None:
    r = np.array([[4e-4, 1e-4], [1e-4, 2e-4]])
    steps = 60
    exact = track_error_covariance(r, steps)
    kalman, standing = steady_track_split(r[None], r[None], RATE_HZ, seconds=(steps - 1) / RATE_HZ)
    np.testing.assert_allclose(standing[0], exact, rtol=1e-9, atol=1e-15)
    # ... and below the filter's own covariance, which also counts the acceleration noise.
    assert np.all(np.linalg.eigvalsh(kalman[0] - standing[0]) > 0)


@pytest.mark.parametrize(("name", "anchor"), [("zigzag6", "3"), ("grid3x3", "5")])
def test_the_bound_of_a_standing_team_is_below_the_one_of_the_kalman_covariances(
    name: str, anchor: str
) -> None:
    bound = scenario_bound(load_scenario(name), anchor)
    assert set(bound["robots"]) == set(bound["robots_kalman"])
    for robot, value in bound["robots"].items():
        if robot == anchor:
            assert value == 0.0
            continue
        # 0.85-0.95 on the bundled teams (docs/fusion.md)
        assert 0.8 * bound["robots_kalman"][robot] < value < bound["robots_kalman"][robot]


# -- a distance-dependent bias stretches the range ----------------------------------------------


@pytest.mark.parametrize(("name", "distance"), [("kinect_rgbd", 1.2), ("usb_camera", 0.85)])
def test_the_bound_takes_the_range_information_of_a_biased_reading(
    name: str, distance: float
) -> None:
    """The simulator reads ``d + bias(d) + n``; removing the bias divides the noise by
    ``1 + bias'(d)``, the Fisher information of ``d`` in the reading. Monte Carlo of the reading
    and its correction (``agent.fusion.remove_range_bias``) against the stretched variance, and
    not the reading's own."""
    from agent.fusion import remove_range_bias
    from coordinator.sensors import SENSORS, detection_covariance
    from sim_harness.bounds import information_of_biased_range, range_bias_slope

    model = SENSORS[name]
    sigma = model.range_noise_std_m(distance)
    offset = np.array([distance, 0.0])
    covariance = detection_covariance(offset, sigma, model.bearing_std_rad)
    stretched = information_of_biased_range(covariance, offset, model)
    slope = range_bias_slope(model, distance)
    assert slope < -0.05  # these sensors read more short the further they look
    assert stretched[0, 0] == pytest.approx(covariance[0, 0] / (1.0 + slope) ** 2, rel=1e-12)
    assert stretched[1, 1] == pytest.approx(covariance[1, 1], rel=1e-12)
    rng = np.random.default_rng(5)
    readings = distance + model.range_bias_m(distance) + rng.normal(0.0, sigma, 20000)
    corrected = np.array(
        [remove_range_bias(np.array([r, 0.0]), model.range_bias_m)[0] for r in readings]
    )
    spread = float(np.std(corrected))
    assert spread == pytest.approx(float(np.sqrt(stretched[0, 0])), rel=0.02)
    assert spread > 1.04 * sigma


def test_unbiased_sensors_keep_their_covariance() -> None:
    from coordinator.sensors import SENSORS, detection_covariance
    from sim_harness.bounds import information_of_biased_range

    model = SENSORS["hokuyo_urg04lx"]
    offset = np.array([1.0, 0.5])
    covariance = detection_covariance(offset, 0.017, model.bearing_std_rad)
    assert information_of_biased_range(covariance, offset, model) is covariance
