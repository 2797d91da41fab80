from __future__ import annotations

import math

import numpy as np
import pytest

from coordinator.graph import Vertex, WorldPose
from coordinator.sensors import SENSORS, bounded_lidar, derive_edges
from coordinator.teamfile import parse_team
from protocol.distributions import Uniform
from sim_harness.world import World


def test_kinect_curve_matches_thesis_figure_3() -> None:
    kinect = SENSORS["kinect_rgbd"]
    curve = {d: kinect.range_error_mean_m(d) for d in np.arange(0.1, 1.51, 0.1).round(2)}
    best = min(curve, key=curve.get)
    assert 0.5 <= best <= 0.7  # smallest error around 0.5-0.7 m
    assert curve[0.6] == pytest.approx(0.010, abs=0.002)
    assert kinect.range_error_mean_m(1.5) == pytest.approx(0.055, abs=0.002)
    assert all(0.010 <= e <= 0.060 for e in curve.values())  # Table 5: 10-60 mm
    assert kinect.range_bias_m(1.5) == pytest.approx(-0.055, abs=0.002)  # reads short: 1.445 m


def test_lasers_follow_their_data_sheets() -> None:
    urg, utm = SENSORS["hokuyo_urg04lx"], SENSORS["hokuyo_utm30lx"]
    # Table 5 / the data sheets, as bounds of a uniform error (thesis 3.1 and 5.1).
    assert urg.range_error_bound_m(0.8) == pytest.approx(0.030)
    assert urg.range_error_bound_m(1.5) == pytest.approx(0.045)  # "up to 4.5 centimeters"
    assert utm.range_error_bound_m(5.0) == pytest.approx(0.030)
    assert utm.range_error_bound_m(20.0) == pytest.approx(0.050)
    assert (urg.max_range_m, utm.max_range_m) == (4.0, 30.0)
    assert [
        SENSORS[s].power_a
        for s in ("kinect_rgbd", "usb_camera", "hokuyo_urg04lx", "hokuyo_utm30lx")
    ] == [
        1.0,
        0.3,
        0.5,
        0.7,
    ]


def test_lidar_range_error_is_uniform_within_the_bound_as_in_sections_3_1_and_5_1() -> None:
    urg = SENSORS["hokuyo_urg04lx"]
    declared = urg.error_distributions(1.5)["range"]
    # The edge carries the error's magnitude |U(-b, b)| = U(0, b): mean b / 2, at most b.
    assert isinstance(declared, Uniform)
    assert (declared.low, declared.high) == pytest.approx((0.0, 0.045))
    assert declared.mean() == pytest.approx(0.0225)
    assert declared.quantile(1.0) == pytest.approx(0.045)  # the bound, never exceeded
    assert urg.range_bias_m(1.5) == 0.0
    # Section 3.1's reading of "a Lidar with a 3 %": U(-0.015 d, +0.015 d).
    narrow = bounded_lidar("lidar3", percent=3.0, reading="width")
    assert narrow.range_error_bound_m(2.0) == pytest.approx(0.030)
    wide = bounded_lidar("lidar3", percent=3.0)
    assert wide.range_error_bound_m(1.5) == pytest.approx(urg.range_error_bound_m(1.5))


def test_simulated_lidar_readings_are_uniform_within_the_bound() -> None:
    d = 1.5
    team = parse_team(
        {
            "robots": [
                {"id": "1", "pose": [0.0, 0.0, 0.0], "type": "probe"},
                {"id": "2", "pose": [d, 0.0, math.pi], "type": "ugv"},
            ],
            "robot_types": {"probe": ["hokuyo_urg04lx"]},
        }
    )
    world = World(team, seed=9)
    error = np.array(
        [
            float(np.linalg.norm(world.detections("1", float(k)).detections[0].position)) - d
            for k in range(4000)
        ]
    )
    bound = 0.03 * d
    assert np.abs(error).max() <= bound + 1e-4  # the lateral noise adds micrometres
    assert np.mean(error) == pytest.approx(0.0, abs=0.002)  # unbiased
    # Uniform: a quarter of the readings in each quarter of [-b, b], std b / sqrt(3).
    counts = np.histogram(error, bins=4, range=(-bound, bound))[0] / len(error)
    assert counts == pytest.approx([0.25] * 4, abs=0.03)
    assert np.std(error) == pytest.approx(bound / math.sqrt(3.0), rel=0.05)


@pytest.mark.parametrize("name", sorted(SENSORS))
def test_simulated_readings_have_the_declared_error_distribution(name: str) -> None:
    # The simulator's own perception (sim_harness.world): robot 1 observes robot 2 1.2 m ahead,
    # facing it head-on (so the UAV camera's view-angle factor is 1).
    d = 1.2
    team = parse_team(
        {
            "robots": [
                {"id": "1", "pose": [0.0, 0.0, 0.0], "type": "probe"},
                {"id": "2", "pose": [d, 0.0, math.pi], "type": "ugv"},
            ],
            "robot_types": {"probe": [name]},
        }
    )
    world = World(team, seed=5)
    readings = []
    for k in range(2000):
        (detection,) = world.detections("1", float(k)).detections
        readings.append(float(np.linalg.norm(detection.position)))
    error = np.array(readings) - d
    declared = SENSORS[name].error_distributions(d)["range"]
    if SENSORS[name].range_bias_m(d) != 0.0:
        # Biased (Kinect, cameras): the reading is short by the declared mean, with its spread.
        assert np.mean(error) == pytest.approx(-declared.mean(), rel=0.05)
        assert np.std(error) == pytest.approx(declared.std(), rel=0.05)
    else:
        # Unbiased (lasers): the declared moments are those of the error's magnitude.
        assert np.mean(np.abs(error)) == pytest.approx(declared.mean(), rel=0.05)
        assert np.std(np.abs(error)) == pytest.approx(declared.std(), rel=0.05)


def test_field_of_view_and_range_limit_sensing() -> None:
    kinect = SENSORS["kinect_rgbd"]
    me = WorldPose(0, 0, 0, 0)
    assert kinect.can_sense(me, WorldPose(1.0, 0.0))
    assert kinect.can_sense(me, WorldPose(1.5, 0.0))  # exactly at max range
    assert not kinect.can_sense(me, WorldPose(1.6, 0.0))
    assert not kinect.can_sense(me, WorldPose(-1.0, 0.0))  # behind
    assert not kinect.can_sense(me, WorldPose(1.0, 1.0))  # 45 degrees off, FOV is 57
    assert kinect.can_sense(me, WorldPose(1.0, math.tan(math.radians(28))))


def test_occlusion_blocks_the_line_of_sight() -> None:
    robots = [
        Vertex("1", pose=WorldPose(0, 0, 0, 0), robot_type="type1"),
        Vertex("2", pose=WorldPose(1.0, 0, 0, 0), robot_type="type1"),
        Vertex("3", pose=WorldPose(2.0, 0, 0, 0), robot_type="type1"),
    ]
    seen = {(e.source, e.target) for e in derive_edges(robots)}
    hidden = {(e.source, e.target) for e in derive_edges(robots, occlusion_radius_m=0.2)}
    assert ("1", "3") in seen and ("1", "3") not in hidden
    assert ("1", "2") in hidden


def test_detection_covariance_is_range_along_the_line_of_sight_and_bearing_across() -> None:
    from coordinator.sensors import detection_covariance

    offset = np.array([3.0, 4.0])  # 5 m away, direction (0.6, 0.8)
    cov = detection_covariance(offset, 0.02, 0.01)
    direction, across = np.array([0.6, 0.8]), np.array([-0.8, 0.6])
    assert direction @ cov @ direction == pytest.approx(0.02**2 + 1e-10, rel=1e-9)
    assert across @ cov @ across == pytest.approx((5 * 0.01) ** 2 + 1e-10, rel=1e-9)
    assert direction @ cov @ across == pytest.approx(0.0, abs=1e-15)
    assert np.allclose(cov, cov.T, atol=0.0)
    # 3D: the lateral noise spans the plane across the line of sight; 1D: only the range.
    cov3 = detection_covariance(np.array([0.0, 0.0, 2.0]), 0.01, 0.1)
    assert np.diag(cov3) == pytest.approx([0.04 + 1e-10, 0.04 + 1e-10, 1e-4 + 1e-10])
    assert detection_covariance(np.array([-2.0]), 0.05, 0.3)[0, 0] == pytest.approx(0.0025 + 1e-10)
    # Never singular, even at a zero offset or with zero noise.
    assert np.linalg.eigvalsh(detection_covariance(np.zeros(2), 0.0, 0.0)).min() > 0


@pytest.mark.parametrize("name", sorted(SENSORS))
def test_the_simulators_detections_carry_the_public_detection_covariance(name: str) -> None:
    from coordinator.sensors import detection_covariance
    from sim_harness.world import body_offset

    team = parse_team(
        {
            "robots": [
                {"id": "1", "pose": [0.0, 0.0, 0.3], "type": "probe"},
                {"id": "2", "pose": [1.0, 0.4, 2.0], "type": "ugv"},
            ],
            "robot_types": {"probe": [name]},
        }
    )
    world = World(team, seed=1)
    model = SENSORS[name]
    (detection,) = world.detections("1", 0.0).detections
    me, other = world.poses["1"], world.poses["2"]
    true = body_offset(me, other, world.dims)
    factor = model.view_angle_factor(me, other)
    distance = float(np.linalg.norm(true))
    expected = detection_covariance(
        true, model.range_noise_std_m(distance) * factor, model.bearing_std_rad * factor
    )
    assert np.array(detection.covariance) == pytest.approx(expected, rel=1e-12, abs=1e-18)


def test_models_that_know_their_bias_say_so() -> None:
    for name, model in SENSORS.items():
        biased = any(model.range_bias_m(d) != 0.0 for d in (0.5, 0.85, 1.2, 2.0))
        assert model.knows_bias == biased, name
    assert SENSORS["kinect_rgbd"].knows_bias and not SENSORS["hokuyo_urg04lx"].knows_bias
