"""The simulated world, motions, scenarios and the evaluation statistics (pure)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coordinator.control_graph import build_control_graph
from coordinator.graph import MonitoringMultigraph, Vertex, WorldPose
from coordinator.sensors import derive_edges
from sim_harness.evaluation import ErrorLog, compare, welch_one_tailed
from sim_harness.motion import MotionError, parse_motion
from sim_harness.scenarios import BUILTIN, ScenarioError, load_scenario, scenario_data
from sim_harness.world import World


def test_formation_velocity_moves_everyone_and_keeps_headings() -> None:
    motion = parse_motion({"formation": {"velocity": [0.1, -0.2]}})
    pose = motion.pose_at("1", WorldPose(1.0, 1.0, 0.0, 0.5), 10.0)
    assert (pose.x_m, pose.y_m, pose.yaw_rad) == pytest.approx((2.0, -1.0, 0.5))


def test_formation_path_turns_the_formation_rigidly() -> None:
    # An L-shaped path: after the corner the formation has turned 90 degrees about it.
    motion = parse_motion({"formation": {"path": [[0, 0], [1, 0], [1, 5]], "speed": 1.0}})
    ahead = WorldPose(0.5, 0.0, 0.0, 0.0)  # half a metre ahead of the reference point
    late = motion.pose_at("1", ahead, 3.0)  # reference at (1, 2), heading +y
    assert (late.x_m, late.y_m) == pytest.approx((1.0, 2.5))
    assert late.yaw_rad == pytest.approx(math.pi / 2)


def test_robot_paths_face_their_way_and_stop_at_the_end() -> None:
    motion = parse_motion({"robots": {"4": {"path": [[0, 0], [0, 2]], "speed": 0.5}}}, ["4"])
    assert motion.pose_at("4", WorldPose(0, 0), 2.0).y_m == pytest.approx(1.0)
    end = motion.pose_at("4", WorldPose(0, 0), 100.0)
    assert (end.x_m, end.y_m, end.yaw_rad) == pytest.approx((0.0, 2.0, math.pi / 2))


def test_circles_face_the_centre() -> None:
    motion = parse_motion(
        {"robots": {"2": {"circle": {"center": [0, 0, 1], "radius_m": 2, "period_s": 40}}}}, ["2"]
    )
    quarter = motion.pose_at("2", WorldPose(0, 0), 10.0)
    assert (quarter.x_m, quarter.y_m, quarter.z_m) == pytest.approx((0.0, 2.0, 1.0), abs=1e-9)
    assert quarter.yaw_rad == pytest.approx(-math.pi / 2)


@pytest.mark.parametrize(
    ("spec", "fragment"),
    [
        ({"robots": {"9": {"velocity": [1, 0]}}}, "no such robot"),
        ({"robots": {"1": {"velocity": [1, 0], "path": [[0, 0], [1, 1]]}}}, "exactly one of"),
        ({"robots": {"1": {"path": [[0, 0]], "speed": 1}}}, "at least two waypoints"),
        ({"robots": {"1": {"path": [[0, 0], [1, 0]], "speed": 0}}}, "positive number"),
        (
            {"formation": {"circle": {"center": [0, 0], "radius_m": 1, "period_s": 1}}},
            "cannot circle",
        ),
        ({"teleport": {}}, "unknown field 'teleport'"),
    ],
)
def test_bad_motion_is_reported_with_its_entry(spec, fragment) -> None:
    with pytest.raises(MotionError) as info:
        parse_motion(spec, ["1"])
    assert fragment in str(info.value)


@pytest.mark.parametrize("name", sorted(BUILTIN))
def test_every_builtin_scenario_loads_and_has_a_valid_control_graph(name) -> None:
    scenario = load_scenario(name)
    assert scenario.team.graph.robots
    control = build_control_graph(scenario.team.graph)
    assert control.frames
    # The dump is a team file that loads back to the same team.
    data = scenario_data(name)
    assert load_scenario(name).team.graph.edges == scenario.team.graph.edges
    assert data["team"] == scenario.team.name


def test_unknown_scenarios_and_bad_sim_settings_are_errors(tmp_path) -> None:
    with pytest.raises(ScenarioError, match="neither a built-in scenario"):
        load_scenario("nowhere")
    path = tmp_path / "mine.json"
    path.write_text('{"robots": [{"id": "1"}], "sim": {"duration_s": -1}}')
    with pytest.raises(ScenarioError, match="duration_s"):
        load_scenario(str(path))


def _graph_at(world: World, t: float) -> MonitoringMultigraph:
    world.advance(t)
    vertices = [
        Vertex(v.id, v.kind, world.poses[v.id], v.robot_type) for v in world.team.graph.vertices
    ]
    return MonitoringMultigraph(vertices, derive_edges(vertices))


def _overtake_states(scenario, step_s: float = 1.0) -> list[tuple[float, str]]:
    """Robot 4's place in the offline control graph over time: (start, state) per change."""
    world = World(scenario.team, motion=scenario.motion)
    seen: list[tuple[float, str]] = []
    t = 0.0
    while t <= scenario.duration_s:
        control = build_control_graph(_graph_at(world, t))
        if control.anchor == "4":
            state = "anchor"
        elif "4" in control.parents:
            state = control.parents["4"].parent
        else:
            state = "blind"  # robot 4 sees nobody: alone in its own frame
        if not seen or seen[-1][1] != state:
            seen.append((t, state))
        t += step_s
    return seen


def test_overtake4_follows_figure_12_local_anchor_3_2_1_blind_then_global_anchor() -> None:
    scenario = load_scenario("overtake4")
    # Section 5's robots see each other with a Kinect only (Lizi robots).
    assert {v.robot_type for v in scenario.team.graph.robots} == {"kinect"}
    states = _overtake_states(scenario)
    assert [state for _, state in states] == ["3", "2", "1", "blind", "anchor"]
    start = dict((state, t) for t, state in states)
    # Figure 12: local anchor 3 from the start to about 0.5 min, robot 1 until about 1.15 min
    # (69 s), then blind until robot 4 enters robot 1's field of view.
    assert 20 <= start["2"] <= 35
    assert 60 <= start["blind"] <= 75
    assert start["anchor"] - start["blind"] >= 20
    assert scenario.duration_s - start["anchor"] >= 30  # robot 4 stays the anchor to the end


def test_world_detections_follow_motion_and_sensor_limits() -> None:
    scenario = load_scenario("overtake4")
    world = World(scenario.team, motion=scenario.motion, seed=4)
    world.advance(0.0)
    early = {d.target for d in world.detections("4", 0.0).detections}
    world.advance(120.0)
    late = {d.target for d in world.detections("4", 120.0).detections}
    assert "3" in early and late == set()  # in front of everyone, robot 4 sees nobody
    assert "4" in {d.target for d in world.detections("1", 120.0).detections}
    world.advance(85.0)  # the blind phase: beside robot 1, robot 4 sees nobody
    assert {d.target for d in world.detections("4", 85.0).detections} == set()
    assert "4" not in {d.target for d in world.detections("1", 85.0).detections}


def test_uav_error_depends_on_the_viewing_angle() -> None:
    scenario = load_scenario("uav-ugv")
    world = World(scenario.team, motion=scenario.motion, dims=3)
    means = []
    for t in np.linspace(0, 30, 13):
        world.advance(float(t))
        (detection,) = world.detections("2", float(t)).detections
        assert detection.error is not None and len(detection.position) == 3
        means.append(sum(d.mean() for d in detection.error.values()))
    assert max(means) > 2.0 * min(means)


def test_noise_is_reproducible_from_the_seed(example) -> None:
    a = World(example.team("zigzag6"), seed=11).detections("6", 1.0)
    b = World(example.team("zigzag6"), seed=11).detections("6", 1.0)
    c = World(example.team("zigzag6"), seed=12).detections("6", 1.0)
    assert a == b and a != c


def test_kinect_bias_makes_readings_short_on_average(example) -> None:
    world = World(example.team("line3"), seed=3)
    readings = [
        np.linalg.norm(world.detections("3", float(k)).detections[0].position) for k in range(2000)
    ]
    # True distance 1 m; the Kinect curve's mean error there is 0.0189 m, read short.
    assert np.mean(readings) == pytest.approx(1.0 - 0.0189, abs=0.002)


def test_unaligned_samples_are_never_counted_as_zero_error() -> None:
    log = ErrorLog()
    log.not_aligned("5", 0.0)
    log.not_aligned("5", 0.1)
    stats = log.stats("5")
    assert stats.n == 0 and stats.mean_error_m is None and stats.unaligned == 2
    table = compare(["5"], {"optimal": log, "min_id": ErrorLog()})
    assert table["5"]["optimal"]["mean_error_m"] is None and table["5"]["p_value"] is None


def welch_oracle(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Welch's t statistic and its Welch-Satterthwaite degrees of freedom, written out."""
    se_a, se_b = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    t = (a.mean() - b.mean()) / math.sqrt(se_a + se_b)
    df = (se_a + se_b) ** 2 / (se_a**2 / (len(a) - 1) + se_b**2 / (len(b) - 1))
    return float(t), float(df)


def student_t_cdf(t: float, df: float, points: int = 20_001) -> float:
    """P(T <= t) for Student's t with ``df`` degrees of freedom, by quadrature (numpy only).

    With t = sqrt(df) tan(theta) the density becomes proportional to cos(theta)^(df - 1) on
    (-pi/2, pi/2), whose integral is sqrt(pi) Gamma(df/2) / Gamma((df + 1)/2). Simpson's rule
    on (-pi/2, theta_t] alone keeps far tails accurate relative to their own size.
    """
    theta = np.linspace(-math.pi / 2, math.atan(t / math.sqrt(df)), points)
    f = np.cos(theta).clip(0.0) ** (df - 1)
    h = theta[1] - theta[0]
    area = h / 3 * (f[0] + 4 * f[1:-1:2].sum() + 2 * f[2:-1:2].sum() + f[-1])
    norm = math.exp(0.5 * math.log(math.pi) + math.lgamma(df / 2) - math.lgamma((df + 1) / 2))
    return float(area / norm)


def test_the_oracle_reproduces_a_closed_form_welch_test() -> None:
    # a = (0, 2), b = (3, 5): means 1 and 4, sample variances 2 and 2, so t = -3 / sqrt(2) and
    # df = (1 + 1)^2 / (1 + 1) = 2, where P(T <= t) = 1/2 + t / (2 sqrt(2 + t^2)).
    t, df = welch_oracle(np.array([0.0, 2.0]), np.array([3.0, 5.0]))
    assert t == pytest.approx(-3 / math.sqrt(2), rel=1e-12) and df == pytest.approx(2.0)
    closed = 0.5 - 3 / (2 * math.sqrt(13))  # = 0.0839749...
    assert student_t_cdf(t, df) == pytest.approx(closed, rel=1e-9)
    assert student_t_cdf(-t, df) == pytest.approx(1 - closed, rel=1e-9)


def test_welch_one_tailed_on_hand_worked_examples() -> None:
    # The closed-form case above.
    closed = 0.5 - 3 / (2 * math.sqrt(13))
    assert welch_one_tailed([0.0, 2.0], [3.0, 5.0]) == pytest.approx(closed, rel=1e-9)
    assert welch_one_tailed([3.0, 5.0], [0.0, 2.0]) == pytest.approx(1 - closed, rel=1e-9)
    # Unequal sizes and variances: a = (0, 2, 4), mean 2, variance 4; b = (3, 5, 7, 9, 11),
    # mean 7, variance 10. Standard error^2 = 4/3 + 10/5 = 10/3, t = -5 / sqrt(10/3) =
    # -sqrt(7.5), df = (10/3)^2 / ((4/3)^2 / 2 + 2^2 / 4) = 100/17 -- not Student's pooled
    # test (t = -5 / sqrt(8 (1/3 + 1/5)) with 6 degrees of freedom).
    a, b = [0.0, 2.0, 4.0], [3.0, 5.0, 7.0, 9.0, 11.0]
    t, df = welch_oracle(np.array(a), np.array(b))
    assert t == pytest.approx(-math.sqrt(7.5), rel=1e-12) and df == pytest.approx(100 / 17)
    p = welch_one_tailed(a, b)
    assert p == pytest.approx(student_t_cdf(-math.sqrt(7.5), 100 / 17), rel=1e-7)
    assert p == pytest.approx(0.01724, abs=1e-5)
    pooled = student_t_cdf(-5 / math.sqrt(8 * (1 / 3 + 1 / 5)), 6.0)
    assert pooled == pytest.approx(0.02591, abs=1e-5)  # what a pooled test would say


@pytest.mark.parametrize(
    ("mean_a", "std_a", "n_a", "mean_b", "std_b", "n_b"),
    [
        (0.030, 0.010, 40, 0.040, 0.020, 25),  # a modest difference: p of a few percent
        (0.030, 0.010, 200, 0.050, 0.020, 200),  # the demo's kind of gap: a far tail
        (0.050, 0.030, 12, 0.045, 0.005, 300),  # treatment worse: p above one half
    ],
)
def test_welch_one_tailed_matches_the_written_out_statistic(
    mean_a, std_a, n_a, mean_b, std_b, n_b
) -> None:
    rng = np.random.default_rng(1)
    a, b = rng.normal(mean_a, std_a, n_a), rng.normal(mean_b, std_b, n_b)
    t, df = welch_oracle(a, b)
    p = welch_one_tailed(a.tolist(), b.tolist())
    assert p is not None and p == pytest.approx(student_t_cdf(t, df), rel=1e-6, abs=0.0)
    # One-tailed, H1: the first sample has the smaller mean. The two directions add up to 1,
    # and p is below one half exactly when the first sample's mean is the smaller.
    reverse = welch_one_tailed(b.tolist(), a.tolist())
    assert reverse is not None and p + reverse == pytest.approx(1.0, abs=1e-12)
    assert (p < 0.5) == (a.mean() < b.mean())


def test_welch_one_tailed_degenerate_samples() -> None:
    assert welch_one_tailed([0.01], [0.02, 0.03]) is None  # fewer than two samples
    assert welch_one_tailed([0.01, 0.01], [0.02, 0.02]) == 0.0  # no spread: the means decide
    assert welch_one_tailed([0.02, 0.02], [0.01, 0.01]) == 1.0


def test_world_occlusion_hides_robots_behind_others() -> None:
    from coordinator.teamfile import parse_team

    robots = [{"id": str(k), "pose": [float(k), 0.0, 0.0], "type": "type1"} for k in (1, 2, 3)]
    open_team = World(parse_team({"robots": robots}))
    blocked = World(parse_team({"robots": robots, "occlusion_radius_m": 0.2}))
    assert "3" in {d.target for d in open_team.detections("1", 0.0).detections}
    seen = {d.target for d in blocked.detections("1", 0.0).detections}
    assert seen == {"2"}


def test_path_speeds_per_segment() -> None:
    motion = parse_motion(
        {"robots": {"4": {"path": [[0, 0], [1, 0], [2, 0]], "speeds": [0.5, 0.1]}}}, ["4"]
    )
    assert motion.pose_at("4", WorldPose(0, 0), 2.0).x_m == pytest.approx(1.0)
    assert motion.pose_at("4", WorldPose(0, 0), 7.0).x_m == pytest.approx(1.5)
    with pytest.raises(MotionError, match="one speed per segment"):
        parse_motion({"robots": {"4": {"path": [[0, 0], [1, 0]], "speeds": [1, 2]}}}, ["4"])
    with pytest.raises(MotionError, match="speed or speeds"):
        parse_motion(
            {"robots": {"4": {"path": [[0, 0], [1, 0]], "speed": 1, "speeds": [1]}}}, ["4"]
        )


def _pair_team(distance: float = 1.0):
    from coordinator.teamfile import parse_team

    return parse_team(
        {
            "robots": [
                {"id": "1", "pose": [0.0, 0.0, 0.0], "type": "kinect"},
                {"id": "2", "pose": [distance, 0.0, math.pi], "type": "kinect"},
            ]
        }
    )


def _errors(world: World, steps: int, rate_hz: float = 10.0) -> np.ndarray:
    out = []
    for k in range(steps):
        (detection,) = world.detections("1", k / rate_hz).detections
        out.append(float(np.linalg.norm(np.asarray(detection.position) - np.array([1.0, 0.0]))))
    return np.array(out)


def test_gross_failures_give_heavy_tails_like_table_4_and_are_seeded() -> None:
    from sim_harness.world import GrossFailures

    plain = _errors(World(_pair_team(), seed=3), 6000)
    failures = GrossFailures(rate=0.005, min_m=0.2, max_m=0.6, duration_s=1.0)
    world = World(_pair_team(), seed=3, gross_failures=failures)
    gross = _errors(world, 6000)
    # Without failures the error is the Kinect's: a few centimetres, a small spread.
    assert plain.mean() < 0.03 and plain.std() < plain.mean()
    # With them, most readings are unchanged but some streams are off by decimetres for a
    # second: Table 4's min-ID columns (e.g. robot 6: 0.134 m mean, 0.239 m sd), sd > mean.
    assert gross.std() > gross.mean() > plain.mean()
    off = gross > 0.15
    assert 0.02 < off.mean() < 0.12  # ~ rate x 10 detections per failure, 5 % of the time
    assert gross[off].min() >= 0.2 - 0.03 and gross.max() <= 0.6 + 0.05
    # A failure lasts duration_s: runs of failed readings are 10 detections long (1 s at 10 Hz).
    starts = np.flatnonzero(np.diff(off.astype(int)) == 1)
    assert world.failures_started >= len(starts) > 10
    assert 9.5 <= off.sum() / world.failures_started <= 10.5
    # The ordinary noise is the same with and without failures (its own random stream).
    assert np.allclose(gross[~off], plain[~off])
    again = _errors(World(_pair_team(), seed=3, gross_failures=failures), 6000)
    assert np.array_equal(gross, again)


def test_gross_failures_per_pair_and_from_the_scenario_file(tmp_path) -> None:
    from sim_harness.scenarios import with_gross_failures
    from sim_harness.world import GrossFailures

    only = GrossFailures(rate=0.0, pairs={"2->1": 0.5})
    world = World(_pair_team(), seed=1, gross_failures=only)
    assert _errors(world, 200).max() < 0.1  # robot 1's stream of robot 2 never fails
    assert world.failures_started == 0
    scenario = with_gross_failures(load_scenario("line3"), GrossFailures(rate=0.01))
    assert scenario.data["sim"]["perception"]["gross_failures"]["rate"] == 0.01
    assert World(scenario.team, seed=0).gross_failures == GrossFailures(rate=0.01)
    assert World(load_scenario("line3").team).gross_failures is None
    path = tmp_path / "bad.json"
    path.write_text(
        '{"robots": [{"id": "1"}], "sim": {"perception": {"gross_failures": {"rate": 2}}}}'
    )
    with pytest.raises(ScenarioError, match=r"gross_failures.rate: must be in \[0, 1\]"):
        load_scenario(str(path))
    path.write_text('{"robots": [{"id": "1"}], "sim": {"perception": {"outliers": 1}}}')
    with pytest.raises(ScenarioError, match="unknown field 'outliers'"):
        load_scenario(str(path))


def test_the_run_header_names_every_per_stream_failure_rate() -> None:
    from ctrlgraph.cli.sim import perception_line
    from sim_harness.world import GrossFailures

    plain = GrossFailures.from_dict({"rate": 0.005})
    assert perception_line(plain) == (
        "perception: gross marker-detection failures, rate 0.005 per detection, 0.1-0.5 m for 1 s"
    )
    pairs = GrossFailures.from_dict({"rate": 0.0, "pairs": {"3->2": 0.01, "2->1": 0.02}})
    assert perception_line(pairs) == (
        "perception: gross marker-detection failures, rate 0 per detection "
        "(2->1 0.02, 3->2 0.01), 0.1-0.5 m for 1 s"
    )


def test_the_documented_scenario_files_load() -> None:
    from pathlib import Path

    files = sorted((Path(__file__).parents[2] / "docs" / "scenarios").glob("*.json"))
    assert files
    for path in files:
        scenario = load_scenario(str(path))
        assert scenario.team.graph.robots, path
    pairs = load_scenario(str(files[0])).data["sim"]["perception"]["gross_failures"]["pairs"]
    assert pairs == {"2->1": 0.01, "3->2": 0.01}
