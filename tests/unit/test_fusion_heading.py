"""The compass model: one heading error per robot, in the solve, the gate and the bound.

Oracles: generalised least squares with each robot's measurements *correlated* through its
heading (``cov = blockdiag(R_m) + a a^T``, solved densely with numpy -- the heading unknowns
never appear), Monte Carlo of the model, and the tracks' exact recursion of
``sim_harness.bounds.steady_track_split`` for :func:`agent.fusion.heading_terms`.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.fusion import FusionConfig, FusionNode, Measurement, MeasurementSet, heading_terms
from coordinator.crlb import RelativeMeasurement, crlb, fused_anchor, solve, tree_covariances
from coordinator.sensors import detection_covariance
from sim_harness.bounds import scenario_bound, steady_track_split
from sim_harness.scenarios import load_scenario

# -- helpers ----------------------------------------------------------------------------------


def rot90(offset: np.ndarray) -> np.ndarray:
    out = np.zeros_like(offset)
    out[0], out[1] = -offset[1], offset[0]
    return out


def random_team(
    rng: np.random.Generator, n: int, dims: int, density: float, sigma: float
) -> tuple[dict[str, np.ndarray], list[RelativeMeasurement]]:
    """A connected random team, each measurement with a heading vector ``sigma * J``."""
    positions = {str(k + 1): rng.uniform(-3.0, 3.0, dims) for k in range(n)}
    ids = list(positions)
    pairs = {(ids[k], ids[int(rng.integers(0, k))]) for k in range(1, n)}
    pairs |= {(s, t) for s in ids for t in ids if s != t and rng.random() < density}
    out = []
    for s, t in sorted(pairs):
        a = rng.normal(size=(dims, dims))
        cov = a @ a.T * 1e-4 + np.eye(dims) * 1e-5
        true = positions[t] - positions[s]
        z = true + rng.multivariate_normal(np.zeros(dims), cov)
        heading = sigma * rot90(true) * rng.uniform(0.5, 1.5)
        out.append(RelativeMeasurement(s, t, cov, z, "x", heading))
    return positions, out


def correlated_gls(
    measurements: list[RelativeMeasurement], anchor: str, unknowns: list[str], dims: int
) -> tuple[np.ndarray, np.ndarray]:
    """Dense GLS: all measurements stacked, covariance with each source's heading correlation."""
    index = {v: k for k, v in enumerate(unknowns)}
    count = len(measurements)
    design = np.zeros((count * dims, len(unknowns) * dims))
    z = np.zeros(count * dims)
    cov = np.zeros((count * dims, count * dims))
    vectors = np.zeros((count * dims, len({m.source for m in measurements})))
    sources = sorted({m.source for m in measurements})
    for k, m in enumerate(measurements):
        rows = slice(k * dims, (k + 1) * dims)
        for vertex, sign in ((m.target, 1.0), (m.source, -1.0)):
            if vertex != anchor:
                cols = slice(index[vertex] * dims, (index[vertex] + 1) * dims)
                design[rows, cols] += sign * np.eye(dims)
        assert m.offset is not None
        z[rows] = m.offset
        cov[rows, rows] = m.covariance
        if m.heading is not None:
            vectors[rows, sources.index(m.source)] = m.heading
    cov += vectors @ vectors.T  # one shared unit heading error per source
    weight = np.linalg.inv(cov)
    information = design.T @ weight @ design
    covariance = np.linalg.inv(information)
    return covariance @ design.T @ weight @ z, covariance


def without_headings(measurements: list[RelativeMeasurement]) -> list[RelativeMeasurement]:
    """The same measurements taken independent: the heading folded into each one's covariance."""
    return [
        RelativeMeasurement(
            m.source,
            m.target,
            m.covariance + (0 if m.heading is None else np.outer(m.heading, m.heading)),
            m.offset,
            m.config,
        )
        for m in measurements
    ]


# -- the augmented solve ----------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(2, 12),
    dims=st.sampled_from([2, 3]),
    density=st.floats(0.0, 0.6),
)
def test_the_augmented_solve_is_the_correlated_least_squares(
    seed: int, n: int, dims: int, density: float
) -> None:
    rng = np.random.default_rng(seed)
    _, measurements = random_team(rng, n, dims, density, sigma=0.01)
    unknowns = [str(k) for k in range(2, n + 1)]
    expected, covariance = correlated_gls(measurements, "1", unknowns, dims)
    for dense_limit in (10**6, 0):  # dense Cholesky and sparse LU
        solution = solve(measurements, "1", dense_limit=dense_limit)
        got = np.concatenate([solution.positions[v] for v in unknowns])
        scale = float(np.max(np.abs(covariance)))
        np.testing.assert_allclose(got, expected, atol=1e-9)
        for k, v in enumerate(unknowns):
            block = covariance[k * dims : (k + 1) * dims, k * dims : (k + 1) * dims]
            np.testing.assert_allclose(solution.covariances[v], block, atol=1e-9 * scale)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 10), density=st.floats(0.0, 0.6))
def test_the_independent_estimator_never_beats_the_compass_bound(
    seed: int, n: int, density: float
) -> None:
    """Gauss-Markov: the estimator that takes every track as independent is unbiased and
    linear, so its true covariance (the sandwich under the correlated noise) is >= the bound."""
    rng = np.random.default_rng(seed)
    dims = 2
    _, measurements = random_team(rng, n, dims, density, sigma=0.01)
    unknowns = [str(k) for k in range(2, n + 1)]
    _, bound = correlated_gls(measurements, "1", unknowns, dims)
    # The independent estimator x = G z with G = (A^T D^-1 A)^-1 A^T D^-1; true cov G S G^T.
    index = {v: k for k, v in enumerate(unknowns)}
    count = len(measurements)
    design = np.zeros((count * dims, len(unknowns) * dims))
    noise = np.zeros((count * dims, count * dims))
    marginal = np.zeros((count * dims, count * dims))
    vectors = np.zeros((count * dims, n))
    for k, m in enumerate(measurements):
        rows = slice(k * dims, (k + 1) * dims)
        for vertex, sign in ((m.target, 1.0), (m.source, -1.0)):
            if vertex != "1":
                cols = slice(index[vertex] * dims, (index[vertex] + 1) * dims)
                design[rows, cols] += sign * np.eye(dims)
        assert m.heading is not None
        noise[rows, rows] = m.covariance
        marginal[rows, rows] = m.covariance + np.outer(m.heading, m.heading)
        vectors[rows, int(m.source) - 1] = m.heading
    true_cov = noise + vectors @ vectors.T  # what the measurements really have
    weight = np.linalg.inv(marginal)
    gain = np.linalg.solve(design.T @ weight @ design, design.T @ weight)
    independent = gain @ true_cov @ gain.T
    gap = np.linalg.eigvalsh(independent - bound)
    assert gap.min() >= -1e-9 * float(np.max(np.abs(bound)))


def test_with_an_exact_compass_the_bound_is_the_independent_one() -> None:
    rng = np.random.default_rng(4)
    _, measurements = random_team(rng, 8, 2, 0.4, sigma=0.0)
    independent = without_headings(measurements)
    new, old = crlb(measurements, "1"), crlb(independent, "1")
    assert set(new) == set(old)
    for v in new:
        np.testing.assert_allclose(new[v], old[v], atol=1e-15)
    # and the estimate is the same
    a, b = solve(measurements, "1"), solve(independent, "1")
    for v in a.positions:
        np.testing.assert_allclose(a.positions[v], b.positions[v], atol=1e-12)


def test_the_compass_bound_is_neither_above_nor_below_the_independent_one_in_general() -> None:
    """The independent bound takes the heading variance of each track as its own. A robot
    seeing the anchor and a known robot on opposite sides has heading errors of opposite sign
    on the two, which cancel in its position: the true bound is *below* the independent one.
    A robot seeing the anchor twice (two sensors, one direction) gets the same heading error
    on both, which do not average out: the true bound is *above*. So there is no order, and
    the old "bound" was not a bound of the simulator's model either way."""
    sigma, r = 0.01, np.eye(2) * 1e-6
    east, west = np.array([1.0, 0.0]), np.array([-1.0, 0.0])
    # robot 2 sees anchor 1 to its east and robot 3 to its west; 3 is tied to 1 by a precise
    # long measurement from 1 (whose heading error is its own).
    opposite = [
        RelativeMeasurement("2", "1", r, east, "a", sigma * rot90(east)),
        RelativeMeasurement("2", "3", r, west, "a", sigma * rot90(west)),
        RelativeMeasurement("1", "3", r * 1e-3, 2 * west, "a", None),
    ]
    new, old = crlb(opposite, "1")["2"], crlb(without_headings(opposite), "1")["2"]
    assert np.trace(new) < 0.8 * np.trace(old)
    same = [
        RelativeMeasurement("2", "1", r, east, "a", sigma * rot90(east)),
        RelativeMeasurement("2", "1", r, east, "b", sigma * rot90(east)),
    ]
    new, old = crlb(same, "1")["2"], crlb(without_headings(same), "1")["2"]
    assert np.trace(new) > 1.5 * np.trace(old)
    # the lateral variance: shared sigma^2 + r/2 against independent (sigma^2 + r)/2
    assert new[1, 1] == pytest.approx(sigma**2 + 0.5e-6, rel=1e-9)
    assert old[1, 1] == pytest.approx(0.5 * (sigma**2 + 1e-6), rel=1e-9)


def test_the_estimate_attains_the_compass_bound_monte_carlo() -> None:
    rng = np.random.default_rng(7)
    truth, template = random_team(rng, 7, 2, 0.5, sigma=0.01)
    bound = crlb(template, "1")
    sources = sorted({m.source for m in template})
    errors: dict[str, list[np.ndarray]] = {v: [] for v in bound if v != "1"}
    naive_errors: dict[str, list[np.ndarray]] = {v: [] for v in errors}
    for _ in range(800):
        eta = {s: rng.normal() for s in sources}
        sample = []
        for m in template:
            assert m.heading is not None
            noise = rng.multivariate_normal(np.zeros(2), m.covariance)
            z = truth[m.target] - truth[m.source] + m.heading * eta[m.source] + noise
            sample.append(RelativeMeasurement(m.source, m.target, m.covariance, z, "x", m.heading))
        fitted = solve(sample, "1", covariances=False).positions
        naive = solve(without_headings(sample), "1", covariances=False).positions
        for v in errors:
            errors[v].append(fitted[v] - (truth[v] - truth["1"]))
            naive_errors[v].append(naive[v] - (truth[v] - truth["1"]))
    ratios = [
        math.sqrt(np.mean(np.sum(np.square(errors[v]), axis=1)) / np.trace(bound[v]))
        for v in errors
    ]
    naive = [
        math.sqrt(np.mean(np.sum(np.square(naive_errors[v]), axis=1)) / np.trace(bound[v]))
        for v in errors
    ]
    assert 0.9 <= np.mean(ratios) <= 1.1, ratios
    assert np.mean(naive) > np.mean(ratios) * 1.05, (naive, ratios)


def test_the_fused_anchor_and_the_tree_see_the_heading() -> None:
    rng = np.random.default_rng(11)
    _, measurements = random_team(rng, 6, 2, 0.5, sigma=0.01)
    chosen = fused_anchor(measurements, [str(k) for k in range(1, 7)])
    for robot, trace in chosen.traces.items():
        if robot != chosen.anchor:
            assert trace == pytest.approx(
                float(np.trace(crlb(measurements, chosen.anchor)[robot])), rel=1e-9
            )
    # the tree's hop covariance includes its compass error
    m = measurements[0]
    chains = tree_covariances(measurements, m.target, {m.source: (m.target, m.config)})
    assert m.heading is not None
    np.testing.assert_allclose(chains[m.source], m.covariance + np.outer(m.heading, m.heading))


# -- the split of a track's covariance -------------------------------------------------------


@pytest.mark.parametrize("distance", [0.4, 1.0, 2.5])
@pytest.mark.parametrize("lateral_std_rad", [0.002, 0.02])
@pytest.mark.parametrize("angle", [0.3, 2.0])
def test_heading_terms_recover_the_compass_share_of_a_steady_track(
    distance: float, lateral_std_rad: float, angle: float
) -> None:
    sigma = 0.005
    offset = distance * np.array([math.cos(angle), math.sin(angle)])
    detection = detection_covariance(offset, 0.012, lateral_std_rad)
    jac = rot90(offset)
    shared = np.outer(jac, jac) * sigma**2
    steady, part = steady_track_split((detection + shared)[None], shared[None], 10.0, seconds=150.0)
    noise, heading = heading_terms(offset[None], steady, sigma)
    np.testing.assert_allclose(np.outer(heading[0], heading[0]), part[0], rtol=1e-4, atol=1e-12)
    np.testing.assert_allclose(noise[0], steady[0] - part[0], rtol=1e-4, atol=1e-12)
    assert heading[0] @ jac > 0  # the sign of J: every track of a robot turns the same way


def test_heading_terms_are_zero_in_1d_without_compass_noise_and_keep_the_noise_positive() -> None:
    offsets = np.array([[1.0, 0.0], [0.0, 0.0], [3.0, 4.0]])
    covs = np.stack([np.eye(2) * 1e-4] * 3)
    noise, heading = heading_terms(offsets, covs, 0.0)
    assert np.all(heading == 0) and np.all(noise == covs)
    noise, heading = heading_terms(offsets[:, :1], covs[:, :1, :1], 0.01)
    assert np.all(heading == 0)
    # a compass far noisier than the track: capped, the noise stays positive definite
    noise, heading = heading_terms(offsets, covs, 1.0)
    assert np.all(heading[1] == 0)  # a zero offset has no lateral direction
    assert np.all(np.linalg.eigvalsh(noise) > 0)


# -- the node -------------------------------------------------------------------------------


def node_inputs(
    rng: np.random.Generator, n: int = 6
) -> tuple[list[MeasurementSet], list[Measurement]]:
    positions = {str(k + 1): rng.uniform(-2.0, 2.0, 2) for k in range(n)}
    sets: dict[str, list[Measurement]] = {v: [] for v in positions}
    for s in positions:
        for t in positions:
            if s != t and (rng.random() < 0.5 or int(t) == int(s) - 1):
                true = positions[t] - positions[s]
                detection = detection_covariance(true, 0.012, 0.003)
                jac = rot90(true)
                steady, _ = steady_track_split(
                    (detection + np.outer(jac, jac) * 0.005**2)[None], None, 10.0
                )
                z = true + rng.normal(size=2) * 0.003
                sets[s].append(Measurement(t, "k", z, steady[0]))
    others = [MeasurementSet(v, 0.0, 1, tuple(ms)) for v, ms in sets.items() if v != "2"]
    return others, sets["2"]


@pytest.mark.parametrize("model_heading", [True, False])
def test_the_node_solves_the_compass_model_exactly_and_only_when_asked(model_heading: bool) -> None:
    """The node's estimate is the augmented solve of its measurements split by heading_terms;
    with model_heading=False (or no compass noise) it is the independent solve -- and the two
    differ, so dropping the heading terms fails this test."""
    others, own = node_inputs(np.random.default_rng(3))
    node = FusionNode("2", 2, FusionConfig(gate_probability=None, model_heading=model_heading))
    for message in others:
        node.receive(message, 0.0)
    result = node.step(own, "1", 0.0, heading_std_rad=0.005)
    assert result.fused and result.position is not None and result.covariance is not None
    everything = [(m, "2") for m in own] + [(m, s.robot) for s in others for m in s.measurements]
    plain = [
        RelativeMeasurement(src, m.target, m.covariance, m.offset, m.config)
        for m, src in everything
    ]
    noise, heading = heading_terms(
        np.stack([np.asarray(m.offset) for m in plain]),
        np.stack([m.covariance for m in plain]),
        0.005,
    )
    modelled = [
        RelativeMeasurement(m.source, m.target, noise[k], m.offset, m.config, heading[k])
        for k, m in enumerate(plain)
    ]
    with_heading, independent = solve(modelled, "1"), solve(plain, "1")
    expected = with_heading if model_heading else independent
    np.testing.assert_allclose(result.position, expected.positions["2"], atol=1e-9)
    np.testing.assert_allclose(result.covariance, expected.covariances["2"], atol=1e-12)
    assert np.linalg.norm(with_heading.positions["2"] - independent.positions["2"]) > 1e-5
    assert abs(np.trace(with_heading.covariances["2"]) - np.trace(independent.covariances["2"])) > (
        1e-3 * np.trace(independent.covariances["2"])
    )
    # what it publishes is the tracks as they are: the split is the receiver's model
    for sent, mine in zip(result.publish.measurements, own, strict=True):
        np.testing.assert_array_equal(sent.covariance, mine.covariance)


def test_the_gate_under_the_compass_model_is_the_innovation_against_the_others() -> None:
    """The leave-one-out statistic with heading unknowns against an explicit re-solve."""
    from agent.fusion import leave_one_out_statistics

    rng = np.random.default_rng(5)
    _, measurements = random_team(rng, 6, 2, 0.6, sigma=0.01)
    solution = solve(measurements, "1", joint=True)
    statistic, dof = leave_one_out_statistics(measurements, solution)
    checked = 0
    for k, m in enumerate(measurements):
        others = measurements[:k] + measurements[k + 1 :]
        rest = solve(others, "1", joint=True)
        if m.source not in rest.positions and m.source != "1":
            continue
        if m.target not in rest.positions and m.target != "1":
            continue
        # predict y = p_t - p_s + a eta_s from the others, with its covariance
        size = rest.joint.shape[0] if rest.joint is not None else 0
        b = np.zeros((2, size))
        order = list(rest.order)
        for vertex, sign in ((m.target, 1.0), (m.source, -1.0)):
            if vertex in order:
                i = order.index(vertex)
                b[:, 2 * i : 2 * i + 2] += sign * np.eye(2)
        predicted = rest.positions.get(m.target, np.zeros(2)) - rest.positions.get(
            m.source, np.zeros(2)
        )
        assert m.heading is not None
        prior = 1.0
        if m.source in rest.headings:
            h = len(order) * 2 + rest.headings.index(m.source)
            b[:, h] = m.heading
            predicted = predicted + m.heading * rest.heading_errors[m.source]
            prior = 0.0
        assert rest.joint is not None
        s = m.covariance + b @ rest.joint @ b.T + prior * np.outer(m.heading, m.heading)
        assert m.offset is not None
        nu = m.offset - predicted
        if dof[k] == 2:
            assert statistic[k] == pytest.approx(float(nu @ np.linalg.solve(s, nu)), rel=1e-6)
            checked += 1
    assert checked >= len(measurements) // 2


# -- the bound of a simulated team ------------------------------------------------------------


def test_the_scenario_bound_models_the_compass_and_reduces_to_the_old_one_without_it() -> None:
    from sim_harness import bounds
    from sim_harness.world import World

    scenario = load_scenario("grid3x3")
    result = scenario_bound(scenario, "5")
    assert set(result["robots"]) == set(result["robots_independent"])
    # on the grid every robot sees neighbours on several sides: modelled, the heading is
    # estimated from the loops and the bound is lower
    assert all(
        result["robots"][r] < result["robots_independent"][r] for r in result["robots"] if r != "5"
    )

    class ExactCompass(World):
        def __init__(self, *args: object, **kwargs: object) -> None:
            kwargs["compass_std_rad"] = 0.0
            super().__init__(*args, **kwargs)  # type: ignore[arg-type]

    original = bounds.World
    bounds.World = ExactCompass  # type: ignore[misc]
    try:
        exact = scenario_bound(scenario, "5")
    finally:
        bounds.World = original  # type: ignore[misc]
    for r, value in exact["robots_kalman"].items():
        assert value == pytest.approx(exact["robots_independent"][r], rel=1e-12)
    # The bound of standing targets' tracks is below the one of their filters' covariances.
    for r, value in result["robots"].items():
        assert value < result["robots_kalman"][r] or r == "5"


def test_a_set_is_checked_once_and_again_when_it_or_the_compass_changes() -> None:
    """Sets are checked and split at the first round that uses them and kept: a new set of the
    same robot, or another compass sigma, is prepared again -- the result is always that of a
    fresh node holding the same sets."""
    rng = np.random.default_rng(8)
    others, own = node_inputs(rng)
    config = FusionConfig(gate_probability=None, refactor_interval_s=0.0)  # every round solved
    node = FusionNode("2", 2, config)
    for message in others:
        node.receive(message, 0.0)
    node.step(own, "1", 0.0, heading_std_rad=0.005)
    changed = MeasurementSet(
        others[0].robot,
        0.1,
        2,
        tuple(
            Measurement(m.target, m.config, np.asarray(m.offset) + 0.01, m.covariance)
            for m in others[0].measurements
        ),
    )
    node.receive(changed, 0.1)
    for sigma in (0.005, 0.02, 0.0):
        got = node.step(own, "1", 0.1, heading_std_rad=sigma)
        fresh = FusionNode("2", 2, config)
        for message in [changed, *others[1:]]:
            fresh.receive(message, 0.1)
        want = fresh.step(own, "1", 0.1, heading_std_rad=sigma)
        assert got.position is not None and want.position is not None
        np.testing.assert_allclose(got.position, want.position, atol=1e-12)
        np.testing.assert_allclose(got.covariance, want.covariance, atol=1e-15)
