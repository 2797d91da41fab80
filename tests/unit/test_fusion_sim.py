"""``ctrlgraph sim`` for issue 12: the compared settings, the offline bound, the report.

The measured figures themselves come from real runs (docs/fusion.md); these check the pieces
that produce them: what each ``--compare`` runs, that the bound's track covariance is the
agents' filter, the new scenarios, and the text.
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import pytest

from agent.tracking import NeighbourTrack
from coordinator.crlb import components, team_measurements
from ctrlgraph.cli import build_parser
from ctrlgraph.cli.sim import settings_of_args
from ctrlgraph.runtime.options import estimator_argv, estimator_settings
from sim_harness import report
from sim_harness.bounds import scenario_bound, steady_track_covariances
from sim_harness.evaluation import ErrorLog, compare
from sim_harness.scenarios import load_scenario


def sim_args(*argv: str) -> argparse.Namespace:
    return build_parser().parse_args(["sim", "zigzag6", *argv])


def test_each_comparison_runs_its_two_settings_with_the_shared_estimator_flags() -> None:
    anchors = settings_of_args(sim_args("--compare", "--estimator", "fused"))
    assert [(s.key, s.strategy) for s in anchors] == [("min_id", "min-id"), ("optimal", "optimal")]
    assert all(s.agent["estimator"] == "fused" for s in anchors)
    assert settings_of_args(sim_args("--thesis-protocol"))[0].key == "min_id"
    estimators = settings_of_args(sim_args("--compare", "estimators", "--correct-bias"))
    assert [(s.key, s.agent["estimator"], s.agent["correct_bias"]) for s in estimators] == [
        ("tree", "tree", True),
        ("fused", "fused", True),
    ]
    assert all(s.strategy == "optimal" for s in estimators)
    gating = settings_of_args(sim_args("--compare", "gating", "--estimator", "fused"))
    assert [(s.key, s.agent["gate_probability"]) for s in gating] == [
        ("gate_off", None),
        ("gate_on", 0.9999),
    ]
    custom = settings_of_args(sim_args("--compare", "gating", "--gate", "0.999"))
    assert custom[1].agent["gate_probability"] == 0.999
    single = settings_of_args(sim_args("--strategy", "min-id"))
    assert [(s.key, s.agent["estimator"]) for s in single] == [("min_id", "tree")]
    with pytest.raises(SystemExit):
        sim_args("--compare", "nonsense")
    with pytest.raises(SystemExit):
        sim_args("--gate", "1.5")


def test_estimator_flags_round_trip_to_a_child() -> None:
    for argv in ([], ["--estimator", "fused", "--correct-bias", "--gate", "0.999"]):
        settings = estimator_settings(sim_args(*argv))
        child = build_parser().parse_args(
            ["agent", "--team", "t", "--id", "1", *estimator_argv(settings)]
        )
        assert estimator_settings(child) == settings
    assert estimator_settings(sim_args()) == {
        "estimator": "tree",
        "correct_bias": False,
        "gate_probability": None,
    }


def test_the_bounds_track_covariance_is_the_agents_filter() -> None:
    r = np.array([[4e-4, 1e-4], [1e-4, 2e-4]])
    track = NeighbourTrack(np.zeros(2), r, 0.0)
    for k in range(1, 301):
        track.update(np.zeros(2), r, k / 10.0)
    (steady,) = steady_track_covariances(r[None], 10.0, seconds=30.0)
    assert steady == pytest.approx(track.covariance, rel=1e-9, abs=1e-15)
    # Filtering shrinks it, but not to nothing (the relative acceleration noise).
    assert 0.05 * np.trace(r) < np.trace(steady) < np.trace(r)


def test_the_offline_bound_covers_the_anchors_component_and_grows_with_distance() -> None:
    bound = scenario_bound(load_scenario("zigzag6"), "3")
    robots = bound["robots"]
    assert robots["3"] == 0.0 and set(robots) == {"1", "2", "3", "4", "5", "6"}
    assert robots["6"] > robots["5"] > robots["4"] > 0.0  # further along the zigzag


@pytest.mark.parametrize("name", ["grid3x3", "random20"])
def test_the_fusion_scenarios_are_connected_and_robots_sense_several_neighbours(
    name: str,
) -> None:
    scenario = load_scenario(name)
    graph = scenario.team.graph
    robots = [v.id for v in graph.robots]
    assert len(robots) == (9 if name == "grid3x3" else 20)
    measurements = team_measurements(graph, lambda e, a, b: np.eye(2) * 1e-4)
    assert len(components(measurements, robots)) == 1
    sensed = {r: {m.target for m in measurements if m.source == r} for r in robots}
    assert sum(len(t) >= 2 for t in sensed.values()) >= len(robots) - 1


def test_rms_and_the_p_value_between_any_two_settings() -> None:
    logs = {"tree": ErrorLog(), "fused": ErrorLog()}
    for k, e in enumerate([0.03, 0.04, 0.05, 0.04]):
        logs["tree"].aligned("2", e, 1, float(k), "1")
        logs["fused"].aligned("2", e / 2, 1, float(k), "1", fused=k > 0)
    out = compare(["2"], logs, baseline="tree", treatment="fused")["2"]
    assert out["tree"]["rms_error_m"] == pytest.approx(
        math.sqrt(np.mean(np.square([3, 4, 5, 4]))) / 100
    )
    assert out["fused"]["fused_fraction"] == 0.75 and out["tree"]["fused_fraction"] == 0.0
    assert out["p_value"] is not None and out["p_value"] < 0.05
    # Without keys: the anchors' comparison as before (no p for other keys).
    assert "p_value" not in compare(["2"], logs)["2"]


def test_the_bound_and_cost_report() -> None:
    document = {
        "settings": [{"key": "tree", "label": "tree"}, {"key": "fused", "label": "fused"}],
        "robots": {
            "1": {
                "tree": {
                    "rms_error_m": 0.02,
                    "mean_error_m": 0.018,
                    "n": 10,
                    "fused_fraction": 0.0,
                },
                "fused": {
                    "rms_error_m": 0.011,
                    "mean_error_m": 0.009,
                    "n": 10,
                    "fused_fraction": 1.0,
                },
            },
            "2": {
                "tree": {"rms_error_m": 0.0, "mean_error_m": 0.0, "n": 10, "fused_fraction": 0.0},
                "fused": {"rms_error_m": 0.0, "mean_error_m": 0.0, "n": 10, "fused_fraction": 0.0},
            },
        },
        "bound": {"anchor": "2", "basis": "test", "robots": {"1": 0.01, "2": 0.0}},
        "cost": {
            "tree": {"agent_cpu_percent": 3.0, "pose_per_s": 60.0},
            "fused": {"agent_cpu_percent": 5.5, "pose_per_s": 61.0, "measurements_per_s": 40.0},
        },
    }
    text = report.bounds(document)
    assert "anchor 2" in text and "1.10" in text and "2.00" in text
    assert "fused mean 1.10, max 1.10" in text
    assert "(robots but the anchor): tree 0.0180 m, fused 0.0090 m (-50.0 %)" in text
    costs = report.costs(document)
    assert "cpu   5.5 %" in costs and "measurements 40" in costs
    assert "warning" not in costs  # no rtf figures: nothing to warn about
    assert report.bounds({"robots": {}}) == "" and report.costs({}) == ""
    # A setting that fell behind the requested rtf is reported, and warned about.
    document["rtf"] = 1.0
    document["cost"]["tree"]["achieved_rtf"] = 0.99
    document["cost"]["fused"]["achieved_rtf"] = 0.15
    costs = report.costs(document)
    assert "rtf  0.99" in costs and "rtf  0.15" in costs
    (warning,) = [line for line in costs.splitlines() if line.startswith("warning")]
    assert "requested rtf 1 (slowest trial: fused 0.15)" in warning and "tree" not in warning
