"""The linear model's solution, its Cramer-Rao bound and the fused anchor (coordinator/crlb.py).

The oracles: an independent whitened least squares (``numpy.linalg.lstsq``), a Monte Carlo of
the estimator, and one solve per candidate anchor. Edge covariances of the bundled teams come
from the simulator itself (``sim_harness.world.World``'s detections turned to north), so that
nothing here re-derives the simulator's formula.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.tracking import rotate_to_north
from coordinator import examples
from coordinator.control_graph import build_control_graph
from coordinator.crlb import (
    EdgeCovariance,
    RelativeMeasurement,
    compare_with_path_sum,
    components,
    crlb,
    fused_anchor,
    information_matrix,
    solve,
    team_measurements,
    tree_covariances,
)
from coordinator.graph import MonitoringEdge, MonitoringMultigraph, Vertex, WorldPose
from coordinator.teamfile import Team, load_team_file
from protocol.distributions import Constant
from sim_harness.world import World, body_offset

# -- helpers ----------------------------------------------------------------------------------


def random_measurements(
    rng: np.random.Generator, n: int, dims: int, density: float, *, connected: bool = True
) -> tuple[dict[str, np.ndarray], list[RelativeMeasurement]]:
    positions = {str(k + 1): rng.uniform(0.0, 3.0, dims) for k in range(n)}
    ids = list(positions)
    pairs = set()
    if connected:
        for k in range(1, n):
            pairs.add((ids[k], ids[int(rng.integers(0, k))]))
    for s in ids:
        for t in ids:
            if s != t and rng.random() < density:
                pairs.add((s, t))
    out = []
    for s, t in sorted(pairs):
        a = rng.normal(size=(dims, dims))
        cov = a @ a.T * 1e-3 + np.eye(dims) * 1e-4
        z = positions[t] - positions[s] + rng.multivariate_normal(np.zeros(dims), cov)
        out.append(RelativeMeasurement(s, t, cov, z, "x"))
    return positions, out


def lstsq_solution(
    measurements: list[RelativeMeasurement], anchor: str, unknowns: list[str], dims: int
) -> tuple[np.ndarray, np.ndarray]:
    """Whitened least squares over ``unknowns``: positions and the covariance (A^T A)^-1."""
    index = {v: k for k, v in enumerate(unknowns)}
    rows, rhs = [], []
    for m in measurements:
        if m.source not in index and m.source != anchor:
            continue
        a = np.zeros((dims, len(unknowns) * dims))
        for vertex, sign in ((m.target, 1.0), (m.source, -1.0)):
            if vertex != anchor:
                a[:, index[vertex] * dims : (index[vertex] + 1) * dims] += sign * np.eye(dims)
        whitening = np.linalg.inv(np.linalg.cholesky(m.covariance))
        rows.append(whitening @ a)
        assert m.offset is not None
        rhs.append(whitening @ m.offset)
    design = np.vstack(rows)
    x = np.linalg.lstsq(design, np.concatenate(rhs), rcond=None)[0]
    return x, np.linalg.inv(design.T @ design)


def world_covariances(team: Team) -> EdgeCovariance:
    """Each edge's covariance as the simulator's detections report it, turned to north."""
    world = World(team, seed=0)
    table: dict[tuple[str, str, str], np.ndarray] = {}
    for robot in world.robots:
        me = world.poses[robot]
        for detection in world.detections(robot, 0.0).detections:
            true = body_offset(me, world.poses[detection.target], world.dims)
            _, cov = rotate_to_north(
                true, np.asarray(detection.covariance), me.yaw_rad, world.compass_std_rad
            )
            table[(robot, detection.target, detection.config)] = cov

    def covariance_of(edge: MonitoringEdge, observer: WorldPose, target: WorldPose) -> np.ndarray:
        return table[(edge.source, edge.target, edge.config)]

    return covariance_of


POSED_TEAMS = ["center4", "hetero9-line", "landmark", "line3", "zigzag6"]


def bundled(name: str) -> tuple[Team, list[RelativeMeasurement], list[str]]:
    team = load_team_file(examples.path(name))
    measurements = team_measurements(team.graph, world_covariances(team))
    return team, measurements, [v.id for v in team.graph.robots]


# -- the solution and the bound ---------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    dims=st.sampled_from([1, 2, 3]),
    n=st.integers(2, 12),
    density=st.sampled_from([0.0, 0.2, 0.6]),
)
def test_solve_matches_an_independent_whitened_least_squares(
    seed: int, dims: int, n: int, density: float
) -> None:
    rng = np.random.default_rng(seed)
    _, measurements = random_measurements(rng, n, dims, density)
    solution = solve(measurements, "1", joint=True)
    unknowns = [str(k + 1) for k in range(1, n)]
    x, cov = lstsq_solution(measurements, "1", unknowns, dims)
    for k, v in enumerate(unknowns):
        block = slice(k * dims, (k + 1) * dims)
        np.testing.assert_allclose(solution.positions[v], x[block], rtol=0, atol=1e-9)
        scale = float(np.max(np.abs(cov[block, block])))
        np.testing.assert_allclose(solution.covariances[v], cov[block, block], atol=1e-9 * scale)
    assert solution.joint is not None
    np.testing.assert_allclose(solution.joint, cov, atol=1e-9 * float(np.max(np.abs(cov))))
    assert solution.order == tuple(unknowns)
    assert not solution.positions["1"].any() and not solution.covariances["1"].any()


@pytest.mark.parametrize("seed", range(3))
def test_the_sparse_factorisation_gives_the_dense_answer(seed: int) -> None:
    rng = np.random.default_rng(seed)
    _, measurements = random_measurements(rng, 30, 2, 0.1)
    dense = solve(measurements, "1")
    sparse = solve(measurements, "1", dense_limit=0)
    for v in dense.positions:
        np.testing.assert_allclose(sparse.positions[v], dense.positions[v], atol=1e-12)
        np.testing.assert_allclose(sparse.covariances[v], dense.covariances[v], atol=1e-15)


def test_the_information_matrix_is_the_grounded_block_laplacian() -> None:
    rng = np.random.default_rng(1)
    _, measurements = random_measurements(rng, 6, 2, 0.4)
    matrix, b, order = information_matrix(measurements, "1")
    dense = matrix.toarray()
    np.testing.assert_allclose(dense, dense.T, atol=0)
    assert np.linalg.eigvalsh(dense).min() > 0
    # Adding the anchor's rows back gives a Laplacian: every block row sums to zero.
    weights = {id(m): np.linalg.inv(m.covariance) for m in measurements}
    full = np.zeros((6 * 2, 6 * 2))
    everyone = ["1", *order]
    at = {v: k for k, v in enumerate(everyone)}
    for m in measurements:
        w = weights[id(m)]
        s, t = at[m.source] * 2, at[m.target] * 2
        full[s : s + 2, s : s + 2] += w
        full[t : t + 2, t : t + 2] += w
        full[s : s + 2, t : t + 2] -= w
        full[t : t + 2, s : s + 2] -= w
    np.testing.assert_allclose(full[2:, 2:], dense, atol=1e-9)
    np.testing.assert_allclose(full.reshape(6, 2, 6, 2).sum(axis=2), 0.0, atol=1e-6)
    assert b.shape == (len(order) * 2,)


def test_vertices_not_connected_to_the_anchor_are_unreached() -> None:
    cov = np.eye(2) * 1e-4
    measurements = [
        RelativeMeasurement("1", "2", cov, np.array([1.0, 0.0])),
        RelativeMeasurement("3", "4", cov, np.array([0.0, 1.0])),
        RelativeMeasurement("4", "L", cov, np.array([0.0, 1.0])),
    ]
    solution = solve(measurements, "2")
    assert set(solution.positions) == {"1", "2"}
    np.testing.assert_allclose(solution.positions["1"], [-1.0, 0.0])
    assert solution.unreached == ("3", "4", "L")
    assert crlb(measurements, "2", robots=["1", "3"]).keys() == {"1"}
    assert components(measurements, ["9"]) == [["1", "2"], ["3", "4", "L"], ["9"]]
    alone = solve(measurements, "9")
    assert set(alone.positions) == {"9"} and alone.unreached == ("1", "2", "3", "4", "L")


def test_malformed_measurements_are_rejected_naming_the_culprit() -> None:
    good = RelativeMeasurement("1", "2", np.eye(2), np.zeros(2))
    cases = {
        "not positive definite": RelativeMeasurement("2", "3", -np.eye(2), np.zeros(2)),
        "finite and symmetric": RelativeMeasurement("2", "3", np.array([[1, 0.5], [0, 1.0]])),
        "a measurement of itself": RelativeMeasurement("3", "3", np.eye(2)),
        "3D among 2D": RelativeMeasurement("2", "3", np.eye(3)),
        "finite numbers": RelativeMeasurement("2", "3", np.eye(2), np.array([math.nan, 0.0])),
    }
    for message, bad in cases.items():
        with pytest.raises(ValueError, match=message) as info:
            solve([good, bad], "1")
        assert f"{bad.source}->{bad.target}" in str(info.value)


def test_the_estimator_reaches_the_bound_monte_carlo() -> None:
    """WLS is unbiased and its spread is H^-1: the bound is met, not just respected."""
    rng = np.random.default_rng(2)
    positions, measurements = random_measurements(rng, 6, 2, 0.3)
    bound = crlb(measurements, "1")
    truth = {v: p - positions["1"] for v, p in positions.items()}
    draws: dict[str, list[np.ndarray]] = {v: [] for v in bound}
    for _ in range(3000):
        noisy = [
            RelativeMeasurement(
                m.source,
                m.target,
                m.covariance,
                truth[m.target]
                - truth[m.source]
                + rng.multivariate_normal(np.zeros(2), m.covariance),
            )
            for m in measurements
        ]
        for v, p in solve(noisy, "1", covariances=False).positions.items():
            draws[v].append(p - truth[v])
    for v, errors in draws.items():
        if v == "1":
            continue
        sample = np.array(errors)
        assert np.abs(sample.mean(axis=0)).max() < 4 * math.sqrt(np.trace(bound[v]) / len(sample))
        ratio = np.trace(np.cov(sample.T)) / np.trace(bound[v])
        assert ratio == pytest.approx(1.0, abs=0.08)


def test_known_biases_propagate_linearly_and_reciprocal_readings_do_not_cancel() -> None:
    """Solving with the biases as offsets gives the estimate's systematic error."""
    cov = np.diag([2e-4, 1e-5])
    d = np.array([1.2, 0.0])
    short = -0.03 * d / np.linalg.norm(d)  # both read 3 cm short along their line of sight
    truth = [RelativeMeasurement("1", "2", cov, d), RelativeMeasurement("2", "1", cov, -d)]
    biased = [
        RelativeMeasurement("1", "2", cov, d + short),
        RelativeMeasurement("2", "1", cov, -d - short),
    ]
    only = [RelativeMeasurement("1", "2", cov, short), RelativeMeasurement("2", "1", cov, -short)]
    error = solve(biased, "1").positions["2"] - solve(truth, "1").positions["2"]
    np.testing.assert_allclose(error, short, atol=1e-15)  # still 3 cm short: no cancellation
    np.testing.assert_allclose(solve(only, "1").positions["2"], short, atol=1e-15)
    rng = np.random.default_rng(3)
    _, measurements = random_measurements(rng, 8, 2, 0.3)
    biases = [rng.normal(0, 0.01, 2) for _ in measurements]
    plus = [
        RelativeMeasurement(m.source, m.target, m.covariance, m.offset + b)
        for m, b in zip(measurements, biases, strict=True)
    ]
    alone = [
        RelativeMeasurement(m.source, m.target, m.covariance, b)
        for m, b in zip(measurements, biases, strict=True)
    ]
    base, shifted, propagated = (solve(x, "1").positions for x in (measurements, plus, alone))
    for v in base:
        np.testing.assert_allclose(shifted[v] - base[v], propagated[v], atol=1e-12)


def test_the_tree_sums_covariances_along_each_chain_and_never_beats_the_bound() -> None:
    for name in POSED_TEAMS:
        team, measurements, _ = bundled(name)
        control = build_control_graph(team.graph)
        parents = {r: (link.parent, link.config) for r, link in control.parents.items()}
        tree = tree_covariances(measurements, control.anchor, parents)
        bound = crlb(measurements, control.anchor)
        assert tree.keys() == set(control.frames[0].members) | {control.anchor}
        for robot, cov in tree.items():
            # Fusion uses every measurement, the tree one chain: H^-1 <= tree (Loewner order).
            assert np.linalg.eigvalsh(cov - bound[robot]).min() >= -1e-12, (name, robot)
        for robot, link in control.parents.items():
            m = next(
                m
                for m in measurements
                if (m.source, m.target, m.config) == (robot, link.parent, link.config)
            )
            np.testing.assert_allclose(tree[robot], tree[link.parent] + m.covariance)
    # A chain that does not reach the anchor is left out.
    cov = np.eye(2)
    loop = tree_covariances(
        [RelativeMeasurement("2", "3", cov)], "1", {"2": ("3", ""), "3": ("2", "")}
    )
    assert loop.keys() == {"1"}


def test_team_measurements_are_the_edges_at_ground_truth_with_the_simulators_covariances() -> None:
    team = load_team_file(examples.path("zigzag6"))
    covariance_of = world_covariances(team)
    measurements = team_measurements(team.graph, covariance_of)
    assert len(measurements) == len(team.graph.edges)
    poses = {v.id: v.pose for v in team.graph.vertices}
    for m, edge in zip(measurements, team.graph.edges, strict=True):
        assert (m.source, m.target, m.config) == edge.key
        a, b = poses[m.source], poses[m.target]
        assert a is not None and b is not None
        np.testing.assert_allclose(m.offset, [b.x_m - a.x_m, b.y_m - a.y_m])
        np.testing.assert_array_equal(m.covariance, covariance_of(edge, a, b))
    # Edges without a measurement, and vertices without a pose, are left out.
    assert team_measurements(team.graph, lambda e, a, b: None) == []
    figure1 = load_team_file(examples.path("figure1"))  # abstract edges, no poses
    assert team_measurements(figure1.graph, lambda e, a, b: np.eye(2)) == []


# -- the fused anchor -------------------------------------------------------------------------


def brute_force(
    measurements: list[RelativeMeasurement], robots: list[str], candidate: str
) -> tuple[int, float, float]:
    """One solve with ``candidate`` as the anchor: robots reached, mean and max trace."""
    solution = solve(measurements, candidate)
    traces = [np.trace(solution.covariances[r]) for r in robots if r in solution.covariances]
    return len(traces), sum(traces) / len(robots), max(traces, default=0.0)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    dims=st.sampled_from([1, 2, 3]),
    n=st.integers(2, 9),
    criterion=st.sampled_from(["mean", "max"]),
)
def test_the_fused_anchor_is_exact_against_one_solve_per_candidate(
    seed: int, dims: int, n: int, criterion: str
) -> None:
    rng = np.random.default_rng(seed)
    _, measurements = random_measurements(rng, n, dims, 0.15, connected=bool(rng.random() < 0.7))
    robots = [str(k + 1) for k in range(n)]
    result = fused_anchor(measurements, robots, criterion=criterion)
    for candidate, figures in result.candidates.items():
        reached, mean, worst = brute_force(measurements, robots, candidate)
        assert figures.reached == reached
        assert figures.mean_reached == pytest.approx(mean * n / reached, rel=1e-9, abs=1e-18)
        assert figures.max_reached == pytest.approx(worst, rel=1e-9, abs=1e-18)
        assert (figures.mean is None) == (reached < n)
    # The winner: most robots reached, then the criterion, the other criterion, the id.
    most = max(f.reached for f in result.candidates.values())
    finalists = [v for v, f in result.candidates.items() if f.reached == most]
    primary = {
        v: result.candidates[v].mean_reached
        if criterion == "mean"
        else result.candidates[v].max_reached
        for v in finalists
    }
    best = min(primary.values())
    assert result.candidates[result.anchor].reached == most
    assert primary[result.anchor] <= best * (1 + 1e-9) + 1e-15
    assert result.traces.keys() == {
        r for r in robots if r in solve(measurements, result.anchor).positions
    }


EXPECTED_ANCHORS = {
    # name: (path-sum mean, fused-mean, path-sum max, fused-max)
    "center4": ("2", "2", "2", "2"),
    "line3": ("2", "2", "2", "2"),
    # 3 and 4 tie on the fused mean (the zigzag is symmetric about them); the max decides.
    "zigzag6": ("3", "4", "3", "4"),
    # Robot 1 sees nobody: only it can anchor the tree; fusion uses 2's view of 1 as well.
    "hetero9-line": ("1", "5", "1", "5"),
    "landmark": ("L1", "3", "L1", "3"),
}


@pytest.mark.parametrize("name", POSED_TEAMS)
def test_the_fused_anchor_of_the_bundled_teams(name: str) -> None:
    team, measurements, robots = bundled(name)
    path_mean, fused_mean, path_max, fused_max = EXPECTED_ANCHORS[name]
    for criterion, path, fused in (("mean", path_mean, fused_mean), ("max", path_max, fused_max)):
        result = fused_anchor(measurements, robots, criterion=criterion)
        control = build_control_graph(team.graph, criterion=criterion)
        comparison = compare_with_path_sum(result, control)
        assert (control.anchor, result.anchor) == (path, fused)
        assert comparison.differs == (path != fused)
        for candidate in result.candidates:
            _, mean, worst = brute_force(measurements, robots, candidate)
            figures = result.candidates[candidate]
            assert figures.mean == pytest.approx(mean, rel=1e-9)
            assert figures.max == pytest.approx(worst, rel=1e-9)
        if comparison.differs:
            text = comparison.describe()
            assert text is not None and f"anchor {fused} differs" in text
            assert comparison.fused_value is not None and comparison.path_sum_value is not None
            assert comparison.fused_value <= comparison.path_sum_value * (1 + 1e-9)
            assert ("tied" in text) == (name == "zigzag6" and criterion == "mean")
        else:
            assert comparison.describe() is None


def explicit_team(
    edges: dict[tuple[str, str], float],
) -> tuple[MonitoringMultigraph, list[RelativeMeasurement]]:
    """Both directions of every pair, error ``sigma`` (path sum) and covariance ``sigma^2 I``."""
    ids = sorted({v for pair in edges for v in pair})
    monitoring, measurements = [], []
    for (a, b), sigma in edges.items():
        for s, t in ((a, b), (b, a)):
            monitoring.append(MonitoringEdge(s, t, "x", error={"range": Constant(sigma)}))
            measurements.append(RelativeMeasurement(s, t, np.eye(2) * sigma**2, np.zeros(2), "x"))
    return MonitoringMultigraph([Vertex(v) for v in ids], monitoring), measurements


def test_fused_and_path_sum_max_anchors_differ_on_a_chain() -> None:
    """Errors add in metres along the path sum, in variance under fusion.

    The chain 1 -2- 2 -1- 3 -1- 4 -1- 5 -1- 6: in metres the middle of its length (6) is robot 3
    (3 either way); in variance (4 + 1 + 1 + 1 + 1 = 8) it is robot 2 (4 either way).
    """
    graph, measurements = explicit_team(
        {("1", "2"): 2.0, ("2", "3"): 1.0, ("3", "4"): 1.0, ("4", "5"): 1.0, ("5", "6"): 1.0}
    )
    robots = [v.id for v in graph.robots]
    control = build_control_graph(graph, criterion="max")
    result = fused_anchor(measurements, robots, criterion="max")
    comparison = compare_with_path_sum(result, control)
    assert (comparison.path_sum, comparison.fused) == ("3", "2")
    # Reciprocal measurements halve every variance: 4 / 2 from robot 2 either way.
    assert result.candidates["2"].max == pytest.approx(2 * 4.0 / 2)
    assert result.candidates["3"].max == pytest.approx(2 * 5.0 / 2)
    assert comparison.differs and not comparison.tied
    assert "fused-max anchor 2 differs from the path-sum anchor 3" in (comparison.describe() or "")


def test_fused_and_path_sum_mean_anchors_differ_around_a_loop() -> None:
    """A loop: the path sum sees one path per robot, fusion combines both (in parallel)."""
    graph, measurements = explicit_team(
        {("1", "2"): 2.0, ("1", "3"): 3.0, ("1", "4"): 3.0, ("3", "5"): 1.0, ("4", "5"): 2.0}
    )
    robots = [v.id for v in graph.robots]
    control = build_control_graph(graph, criterion="mean")
    result = fused_anchor(measurements, robots, criterion="mean")
    assert (control.anchor, result.anchor) == ("1", "5")
    assert result.candidates["5"].mean is not None and result.candidates["1"].mean is not None
    assert result.candidates["5"].mean < 0.96 * result.candidates["1"].mean


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(3, 9))
def test_on_a_tree_the_mean_anchors_agree(seed: int, n: int) -> None:
    """On a tree both mean anchors are the tree's median, whatever the edge errors."""
    rng = np.random.default_rng(seed)
    edges = {
        (str(int(rng.integers(1, k + 1))), str(k + 1)): float(rng.choice([0.5, 1.0, 2.0, 3.0]))
        for k in range(1, n)
    }
    graph, measurements = explicit_team(edges)
    robots = [v.id for v in graph.robots]
    control = build_control_graph(graph, criterion="mean", evaluate_all=True)
    result = fused_anchor(measurements, robots, criterion="mean")
    path_best = min(c.mean for c in control.candidates.values() if c.mean is not None)
    path_of_fused = control.candidates[result.anchor].mean
    assert path_of_fused is not None and path_of_fused <= path_best * (1 + 1e-9)


def test_a_partitioned_team_competes_on_the_robots_reached() -> None:
    cov = np.eye(2) * 1e-4
    measurements = [
        RelativeMeasurement("1", "2", cov, np.zeros(2)),
        RelativeMeasurement("3", "4", cov, np.zeros(2)),
        RelativeMeasurement("4", "5", cov, np.zeros(2)),
    ]
    result = fused_anchor(measurements, ["1", "2", "3", "4", "5", "6"])
    assert result.anchor == "4"  # the middle of the largest component
    assert result.candidates["4"].reached == 3 and result.candidates["4"].mean is None
    assert result.unreached == ("1", "2", "6")
    assert result.traces.keys() == {"3", "4", "5"}
    assert result.candidates["6"].reached == 1
    with pytest.raises(ValueError, match="criterion"):
        fused_anchor(measurements, ["1"], criterion="median")
    with pytest.raises(ValueError, match="candidates"):
        fused_anchor(measurements, ["1"], candidates=["nobody"])


def test_the_live_coordinators_fused_anchor_on_the_folded_graph() -> None:
    """``--criterion fused-max`` on the chain above: the folded errors as isotropic variances."""
    from coordinator.crlb import fused_control_graph
    from coordinator.folding import Objective, fold

    graph, _ = explicit_team(
        {("1", "2"): 2.0, ("2", "3"): 1.0, ("3", "4"): 1.0, ("4", "5"): 1.0, ("5", "6"): 1.0}
    )
    folded = fold(graph)
    chosen = fused_control_graph(folded, "fused-max")
    assert (chosen.control_graph.anchor, chosen.path_sum_anchor) == ("2", "3")
    assert chosen.differs and chosen.note is None and chosen.fused is not None
    # The tree from the fused anchor: every robot reached, its chain towards 2.
    tree = chosen.control_graph
    assert set(tree.robots) == {"1", "2", "3", "4", "5", "6"}
    assert tree.parents["3"].parent == "2" and tree.parents["1"].parent == "2"
    # fused-mean agrees with the path sum on a tree (the median), so nothing changes.
    same = fused_control_graph(folded, "fused-mean")
    assert not same.differs and same.control_graph.anchor == build_control_graph(graph).anchor
    # Not with another objective or the min-id strategy: the path-sum result, with a note.
    by_hops = Objective("hops")
    hops = fused_control_graph(fold(graph, by_hops), "fused-max", objective=by_hops)
    assert hops.fused is None and hops.note is not None and not hops.differs
    assert fused_control_graph(folded, "fused-max", strategy="min-id").control_graph.anchor == "1"


def test_a_fused_anchor_nobody_senses_keeps_the_path_sum_tree() -> None:
    """Robot 9 senses two robots but nobody senses it: no tree can hang from it."""
    from coordinator.crlb import fused_control_graph
    from coordinator.folding import fold

    monitoring = [
        MonitoringEdge("9", "1", "x", error={"range": Constant(0.01)}),
        MonitoringEdge("9", "2", "x", error={"range": Constant(0.01)}),
        MonitoringEdge("1", "2", "x", error={"range": Constant(1.0)}),
        MonitoringEdge("2", "1", "x", error={"range": Constant(1.0)}),
    ]
    graph = MonitoringMultigraph([Vertex(v) for v in ("1", "2", "9")], monitoring)
    chosen = fused_control_graph(fold(graph), "fused-mean")
    assert chosen.fused is not None and chosen.fused.anchor == "9"
    assert chosen.control_graph.anchor == chosen.path_sum_anchor != "9"
    assert "reaches fewer robots" in (chosen.note or "")
