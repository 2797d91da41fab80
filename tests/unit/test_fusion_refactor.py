"""Rounds between full solves re-solve the offsets only (``FusionConfig.refactor_interval_s``).

Every expectation is against a node that solves fully every round (``refactor_interval_s=0``,
the estimator before) or against an explicit solve (``coordinator.crlb.solve``) of the model
the node factorised last.
"""

from __future__ import annotations

import numpy as np
import pytest

from agent.fusion import (
    FusionConfig,
    FusionNode,
    FusionResult,
    Measurement,
    MeasurementSet,
    heading_terms,
)
from coordinator.crlb import RelativeMeasurement, solve
from tests.unit.test_fusion import Own, grid, measure, random_team

EVERY_ROUND = FusionConfig(refactor_interval_s=0.0)


def sets_of(own: Own, stamp: float) -> dict[str, MeasurementSet]:
    return {r: MeasurementSet(r, stamp, 1, tuple(ms.values())) for r, ms in own.items()}


def step(
    node: FusionNode, own: Own, now: float, *, anchor: str = "1", sigma: float = 0.0
) -> FusionResult:
    """Give ``node`` every other robot's set of ``own`` at ``now``, then step it."""
    for robot, message in sets_of(own, now).items():
        if robot != node.robot_id:
            node.receive(message, now)
    return node.step(own[node.robot_id].values(), anchor, now, heading_std_rad=sigma)


def jitter(own: Own, rng: np.random.Generator, size_m: float = 0.002) -> Own:
    """The same measurements, covariances unchanged, offsets moved by a few millimetres."""
    return {
        r: {
            k: Measurement(m.target, m.config, m.offset + rng.normal(0.0, size_m, 2), m.covariance)
            for k, m in ms.items()
        }
        for r, ms in own.items()
    }


def team(seed: int) -> Own:
    rng = np.random.default_rng(seed)
    positions, pairs = random_team(rng, 10, 2, density=0.6)
    return measure(rng, positions, pairs)


def test_config_of_the_refactoring_is_checked() -> None:
    with pytest.raises(ValueError, match="refactor"):
        FusionConfig(refactor_interval_s=-1.0)
    with pytest.raises(ValueError, match="refactor"):
        FusionConfig(refactor_tolerance=-0.1)


@pytest.mark.parametrize("sigma", [0.0, 0.005])
def test_a_round_with_nothing_changed_skips_the_solve_and_gives_the_same_result(
    sigma: float,
) -> None:
    own = team(1)
    node, every = FusionNode("2", 2), FusionNode("2", 2, EVERY_ROUND)
    for now in (0.0, 0.1, 0.2):
        got, want = step(node, own, now, sigma=sigma), step(every, own, now, sigma=sigma)
        assert got.full_solve == (now == 0.0) and want.full_solve
        assert got.fused and want.fused and got.position is not None
        np.testing.assert_allclose(got.position, want.position, rtol=0, atol=1e-12)
        assert got.covariance is not None and want.covariance is not None
        np.testing.assert_array_equal(got.covariance, want.covariance)
        assert got.members == want.members and got.used == want.used
        for vertex, position in want.positions.items():
            np.testing.assert_allclose(got.positions[vertex], position, rtol=0, atol=1e-12)


def test_without_a_compass_model_new_offsets_give_the_exact_solve() -> None:
    """No heading unknowns: the model does not depend on the offsets, so re-solving the offsets
    with the factorised model is the full solve (to rounding), round after round."""
    rng = np.random.default_rng(2)
    own = team(2)
    node, every = FusionNode("3", 2), FusionNode("3", 2, EVERY_ROUND)
    for k in range(5):
        moved = jitter(own, rng)
        got, want = step(node, moved, 0.1 * k), step(every, moved, 0.1 * k)
        assert got.full_solve == (k == 0)
        assert got.position is not None and want.position is not None
        np.testing.assert_allclose(got.position, want.position, rtol=0, atol=1e-9)


def test_with_the_compass_model_a_round_is_the_solve_of_the_factorised_model() -> None:
    """With heading unknowns the model moves a little with the offsets (the heading direction):
    an offsets-only round is exactly the solve of the last full solve's model with this round's
    offsets, and within a small fraction of the errors of the exact solve."""
    rng = np.random.default_rng(4)
    own = team(4)
    sigma = 0.005
    ungated = FusionConfig(gate_probability=None)  # these covariances ignore the compass
    node = FusionNode("3", 2, ungated)
    every = FusionNode("3", 2, FusionConfig(gate_probability=None, refactor_interval_s=0.0))
    first = step(node, own, 0.0, sigma=sigma)
    step(every, own, 0.0, sigma=sigma)
    assert first.full_solve
    # The model the node factorised: every measurement split at the first round's offsets.
    flat = [(r, m) for r, ms in own.items() for m in ms.values()]
    noise, headings = heading_terms(
        np.stack([m.offset for _, m in flat]), np.stack([m.covariance for _, m in flat]), sigma
    )
    moved = jitter(own, rng)
    got, exact = step(node, moved, 0.1, sigma=sigma), step(every, moved, 0.1, sigma=sigma)
    assert not got.full_solve and exact.full_solve
    offsets = {(r, m.target, m.config): m.offset for r, ms in moved.items() for m in ms.values()}
    model = [
        RelativeMeasurement(
            r, m.target, noise[k], offsets[(r, m.target, m.config)], m.config, headings[k]
        )
        for k, (r, m) in enumerate(flat)
    ]
    want = solve(model, "1")
    assert got.position is not None and exact.position is not None
    np.testing.assert_allclose(got.position, want.positions["3"], rtol=0, atol=1e-9)
    assert got.covariance is not None
    np.testing.assert_allclose(got.covariance, want.covariances["3"], rtol=0, atol=1e-12)
    # Against the exact solve of the moved offsets: a few per cent of the estimate's own
    # standard deviation, for moves of 2 mm on every measurement.
    assert exact.covariance is not None
    spread = float(np.sqrt(np.trace(exact.covariance)))
    assert np.linalg.norm(got.position - exact.position) < 0.05 * spread


def test_a_full_solve_follows_a_change_of_measurements_covariance_anchor_or_time() -> None:
    own = team(5)
    config = FusionConfig(refactor_interval_s=0.5, refactor_tolerance=0.05)
    node = FusionNode("2", 2, config)
    assert step(node, own, 0.0).full_solve
    assert not step(node, own, 0.1).full_solve
    # A measurement gone (its key no longer held): a full solve.
    robot = next(r for r in sorted(own) if r != "2" and len(own[r]) > 1)
    fewer = {**own, robot: dict(list(own[robot].items())[1:])}
    assert step(node, fewer, 0.2).full_solve
    assert not step(node, fewer, 0.3).full_solve
    # A covariance 10 % larger (beyond the 5 % tolerance): a full solve; 1 % is not.
    key = next(iter(fewer[robot]))
    m = fewer[robot][key]
    for factor, full in ((1.01, False), (1.10, True)):
        changed = {
            **fewer,
            robot: {
                **fewer[robot],
                key: Measurement(m.target, m.config, m.offset, m.covariance * factor),
            },
        }
        assert step(node, changed, 0.4 if not full else 0.5).full_solve == full
    # Another anchor: a full solve.
    assert step(node, changed, 0.6, anchor="4").full_solve
    assert not step(node, changed, 0.7, anchor="4").full_solve
    # The interval: at most 0.5 s after the last full solve.
    assert not step(node, changed, 1.0, anchor="4").full_solve
    assert step(node, changed, 1.1, anchor="4").full_solve
    # Another compass sigma (every measurement split anew): a full solve.
    assert step(node, changed, 1.2, anchor="4", sigma=0.005).full_solve


@pytest.mark.parametrize("error_m", [0.1, 0.5])
def test_a_gross_error_between_full_solves_is_gated_in_the_round_it_appears(
    error_m: float,
) -> None:
    """The gate tests every round against the factorised covariances: a measurement failing it
    forces a full solve in that round, which gates it as the every-round estimator does."""
    rng = np.random.default_rng(11)
    positions, pairs = grid()
    own = measure(rng, positions, pairs)
    node, every = FusionNode("2", 2), FusionNode("2", 2, EVERY_ROUND)
    for now in (0.0, 0.1):
        step(node, own, now)
        step(every, own, now)
    bad = own["5"][("6", "kinect_rgbd")]
    broken = {
        **own,
        "5": {
            **own["5"],
            ("6", "kinect_rgbd"): Measurement(
                bad.target, bad.config, bad.offset + np.array([0.0, error_m]), bad.covariance
            ),
        },
    }
    got, want = step(node, broken, 0.2), step(every, broken, 0.2)
    assert got.full_solve
    assert [(g.source, g.target) for g in got.gated] == [("5", "6")]
    assert [(g.source, g.target) for g in want.gated] == [("5", "6")]
    assert got.position is not None and want.position is not None
    np.testing.assert_allclose(got.position, want.position, rtol=0, atol=1e-12)
    # While it stays, the following rounds keep it out without a full solve.
    later = step(node, broken, 0.3)
    assert not later.full_solve and [(g.source, g.target) for g in later.gated] == [("5", "6")]
    assert later.position is not None
    np.testing.assert_allclose(later.position, want.position, rtol=0, atol=1e-9)


def test_refactor_interval_zero_solves_fully_every_round() -> None:
    own = team(6)
    node = FusionNode("2", 2, EVERY_ROUND)
    assert all(step(node, own, 0.1 * k).full_solve for k in range(4))
