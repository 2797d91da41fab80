"""The mean anchor search's potential bounds never exceed the exact totals, and stay exact.

Each bound of the pruned search (``coordinator/anchor.py``) is checked against the exact totals
of dense all-pairs distances on random teams: the summed bounds of forward and reverse pivot
potentials, the cluster bounds, the bound through a member's out-neighbours, and the whole
search on small random digraphs (hypothesis) with the pruned path forced on.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from coordinator import anchor, paths
from coordinator.anchor import TIE_RTOL, select_primary
from coordinator.folding import FoldedGraph
from coordinator.paths import SearchGraph


def _team(k: int, seed: int, *, omni_fraction: float, integer: bool) -> FoldedGraph:
    """A random geometric digraph; ``omni_fraction = 1`` makes it symmetric."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0.0, math.sqrt(k / 2.5), (k, 2))
    fov = np.where(rng.uniform(size=k) < omni_fraction, 2 * math.pi, math.radians(200))
    yaw = rng.uniform(-math.pi, math.pi, k)
    delta = xy[None, :, :] - xy[:, None, :]
    distance = np.hypot(delta[..., 0], delta[..., 1])
    bearing = (np.arctan2(delta[..., 1], delta[..., 0]) - yaw[:, None] + math.pi) % (
        2 * math.pi
    ) - math.pi
    sees = (distance <= 1.5) & (np.abs(bearing) <= fov[:, None] / 2) & (distance > 0)
    observer, target = np.nonzero(sees)
    length = distance[observer, target]
    weight = np.ceil(length * 2.0) if integer else 0.01 + 0.05 * length**2
    return FoldedGraph(
        ids=tuple(str(v) for v in range(k)),
        is_robot=np.ones(k, dtype=np.bool_),
        src=target.astype(np.int64),
        dst=observer.astype(np.int64),
        weight=weight,
        tiebreak=None,
        config=("c",) * len(observer),
    )


def _all_pairs(graph: FoldedGraph) -> np.ndarray:
    matrix = csr_matrix((graph.weight, (graph.src, graph.dst)), shape=(graph.n, graph.n))
    return np.asarray(dijkstra(matrix, directed=True))


def _strong_core(dist: np.ndarray) -> np.ndarray:
    """The largest set of vertices that all reach each other (one strong component)."""
    mutual = np.isfinite(dist) & np.isfinite(dist.T)
    return np.flatnonzero(mutual[int(np.argmax(mutual.sum(axis=1)))])


def _below(bound: np.ndarray, exact: np.ndarray) -> bool:
    return bool(np.all(bound <= exact * (1 + 1e-12) + 1e-12))


CASES = [(31, 1.0, False), (32, 1.0, True), (33, 0.5, False), (34, 0.5, True)]


@pytest.mark.parametrize(("seed", "omni_fraction", "integer"), CASES)
def test_forward_and_reverse_pivot_potentials_bound_every_total(
    seed: int, omni_fraction: float, integer: bool
) -> None:
    """``d(t, i) - d(t, v)`` and ``d(v, t) - d(i, t)``, positive parts summed, stay below S_v."""
    graph = _team(260, seed, omni_fraction=omni_fraction, integer=integer)
    dist = _all_pairs(graph)
    core = _strong_core(dist)
    sub = dist[np.ix_(core, core)]
    total, largest = sub.sum(axis=1), sub.max(axis=1)
    rng = np.random.default_rng(seed)
    for t in rng.choice(len(core), 6, replace=False).tolist():
        for potential in (sub[t], -sub[:, t]):  # forward d(t, .), reverse -d(., t)
            mean = anchor._summed_bounds(potential, potential, "mean")
            worst = anchor._summed_bounds(potential, potential, "max")
            assert _below(mean, total) and _below(worst, largest)
            # Exactly the per-robot sum it stands for (sorted prefix sums).
            direct = np.maximum(potential[None, :] - potential[:, None], 0.0).sum(axis=1)
            np.testing.assert_allclose(mean, direct, rtol=1e-12, atol=1e-9)
            assert mean.max() > 0.0


@pytest.mark.parametrize(("seed", "omni_fraction", "integer"), CASES)
@pytest.mark.parametrize("clusters", [1, 7, 64, 10_000])
def test_cluster_bounds_stay_below_the_totals_and_agree_one_by_one(
    seed: int, omni_fraction: float, integer: bool, clusters: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Any partition of the robots gives a valid bound; the batch equals one member at a time.

    With one robot per cluster the cluster bound is the per-robot maximum itself.
    """
    monkeypatch.setattr(anchor, "_CLUSTERS", clusters)
    monkeypatch.setattr(paths, "DENSE_MAX_VERTICES", 0)
    graph = _team(240, seed, omni_fraction=omni_fraction, integer=integer)
    dist = _all_pairs(graph)
    core = _strong_core(dist)
    sub = dist[np.ix_(core, core)]
    total = sub.sum(axis=1)
    keep = np.isin(graph.src, core) & np.isin(graph.dst, core)
    relabel = np.full(graph.n, -1, dtype=np.int64)
    relabel[core] = np.arange(len(core))
    search = SearchGraph(
        len(core), relabel[graph.src[keep]], relabel[graph.dst[keep]], graph.weight[keep]
    )
    rng = np.random.default_rng(seed)
    pivots = rng.choice(len(core), 5, replace=False)
    pivot_block = np.vstack([-sub[:, pivots].T, sub[pivots]])  # -d(., t) and d(t, .)
    rows = rng.choice(len(core), 3, replace=False)
    robots = np.arange(len(core))
    found = anchor._Clusters(search, robots, pivot_block, 4)
    for slot, w in enumerate(rows.tolist()):
        found.store(slot, sub[w])
    stored = sub[rows]
    batch = found.bounds(pivot_block, stored)
    single = np.array([found.bound(pivot_block[:, v], stored[:, v]) for v in robots])
    np.testing.assert_allclose(batch, single, rtol=1e-12, atol=1e-9)
    assert _below(batch, total)
    assert batch.max() > 0.0
    if clusters >= len(core):  # singletons: the per-robot maximum over the same potentials
        block = np.vstack([pivot_block, stored])
        per_robot = np.maximum((block[:, None, :] - block[:, :, None]).max(axis=0), 0.0)
        np.testing.assert_allclose(batch, per_robot.sum(axis=1), rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize(("seed", "omni_fraction", "integer"), CASES)
def test_the_bound_through_out_neighbours_is_exact_with_their_rows_and_below_without(
    seed: int, omni_fraction: float, integer: bool
) -> None:
    graph = _team(220, seed, omni_fraction=omni_fraction, integer=integer)
    dist = _all_pairs(graph)
    core = _strong_core(dist)
    position = np.full(graph.n, -1, dtype=np.int64)
    position[core] = np.arange(len(core))
    sub = dist[np.ix_(core, core)]
    search = SearchGraph(graph.n, graph.src, graph.dst, graph.weight)
    start, head, weight = search.out_edges()
    rng = np.random.default_rng(seed)
    stored = sub[rng.choice(len(core), 4, replace=False)]
    pivot_block = -sub[:, rng.choice(len(core), 3, replace=False)].T
    checked = 0
    for v in rng.permutation(core).tolist():
        heads = head[start[v] : start[v + 1]]
        if not len(heads) or not np.isin(heads, core).all():
            continue
        pv = int(position[v])
        exact = sub[pv]
        costs = weight[start[v] : start[v + 1]].tolist()
        every = {int(position[x]): sub[position[x]] for x in heads.tolist()}
        member = np.ones(len(core), dtype=np.bool_)
        full = anchor._through_neighbours(
            pv, position[heads].tolist(), costs, every, member, stored, pivot_block
        )
        assert full is not None and full[0]
        np.testing.assert_allclose(full[1], exact, rtol=1e-12, atol=1e-12)
        some = dict(list(every.items())[: len(every) // 2])
        partial = anchor._through_neighbours(
            pv, position[heads].tolist(), costs, some, member, stored, pivot_block
        )
        if partial is not None:
            assert not partial[0] or len(some) == len(every)
            assert np.all(partial[1] <= exact * (1 + 1e-12) + 1e-12)
        checked += 1
        if checked == 25:
            break
    assert checked == 25


def test_search_graph_symmetry_nearest_sources_and_out_edges(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(paths, "DENSE_MAX_VERTICES", 0)
    omni = _team(200, 41, omni_fraction=1.0, integer=False)
    mixed = _team(200, 41, omni_fraction=0.5, integer=False)
    for graph, symmetric in ((omni, True), (mixed, False)):
        search = SearchGraph(graph.n, graph.src, graph.dst, graph.weight)
        assert search.is_symmetric is symmetric
        sources = [3, 50, 120, 7]
        index = search.nearest_source(sources)
        rows = search.distances(sources)
        best = rows.min(axis=0)
        reached = np.isfinite(best)
        assert np.all(index[~reached] == -1)
        assert np.array_equal(rows[index[reached], np.flatnonzero(reached)], best[reached])
        start, head, weight = search.out_edges()
        assert start[-1] == len(graph.src)
        for v in (0, 17, 199):
            mine = sorted(
                zip(
                    head[start[v] : start[v + 1]].tolist(),
                    weight[start[v] : start[v + 1]].tolist(),
                    strict=True,
                )
            )
            theirs = sorted(
                (int(d), float(w))
                for s, d, w in zip(graph.src, graph.dst, graph.weight, strict=True)
                if s == v
            )
            assert mine == theirs
    # The dense backend answers the same.
    monkeypatch.setattr(paths, "DENSE_MAX_VERTICES", 10_000)
    dense = SearchGraph(omni.n, omni.src, omni.dst, omni.weight)
    assert dense.is_symmetric
    sparse_index = SearchGraph(mixed.n, mixed.src, mixed.dst, mixed.weight).nearest_source([3, 9])
    monkeypatch.setattr(paths, "DENSE_MAX_VERTICES", 0)
    other = SearchGraph(mixed.n, mixed.src, mixed.dst, mixed.weight).nearest_source([3, 9])
    rows = SearchGraph(mixed.n, mixed.src, mixed.dst, mixed.weight).distances([3, 9])
    reached = np.isfinite(rows.min(axis=0))
    # Either backend picks a source at the smallest distance (ties may differ).
    for index in (sparse_index, other):
        assert np.array_equal(
            rows[index[reached], np.flatnonzero(reached)], rows.min(axis=0)[reached]
        )


@st.composite
def digraphs(draw: st.DrawFn) -> FoldedGraph:
    """Small random digraphs, symmetric or not, with dyadic weights (real ties)."""
    n = draw(st.integers(4, 24))
    symmetric = draw(st.booleans())
    density = draw(st.sampled_from([0.15, 0.3, 0.6]))
    edges: dict[tuple[int, int], float] = {}
    for a in range(n):
        for b in range(a + 1 if symmetric else 0, n):
            if a == b or draw(st.floats(0, 1)) > density:
                continue
            w = draw(st.integers(0, 16)) / 8
            edges[(a, b)] = w
            if symmetric:
                edges[(b, a)] = w
    pairs = sorted(edges)
    return FoldedGraph(
        ids=tuple(str(v) for v in range(n)),
        is_robot=np.ones(n, dtype=np.bool_),
        src=np.array([a for a, _ in pairs], dtype=np.int64),
        dst=np.array([b for _, b in pairs], dtype=np.int64),
        weight=np.array([edges[p] for p in pairs], dtype=np.float64),
        tiebreak=None,
        config=("c",) * len(pairs),
    )


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(graph=digraphs(), criterion=st.sampled_from(["mean", "max"]), clusters=st.integers(1, 9))
def test_pruned_search_on_small_digraphs_has_the_optimal_value(
    graph: FoldedGraph, criterion: str, clusters: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every bound on: pruned path forced even on tiny components (sparse backend)."""
    monkeypatch.setattr(paths, "DENSE_MAX_VERTICES", 0)
    monkeypatch.setattr(anchor, "_EXHAUSTIVE_MAX_WORK", 0)
    monkeypatch.setattr(anchor, "_PRUNE_MIN_CANDIDATES", 2)
    monkeypatch.setattr(anchor, "_CLUSTERS", clusters)
    monkeypatch.setattr(anchor, "_PIVOTS", 3)
    monkeypatch.setattr(anchor, "_STORED_ROWS", 3)
    selection = select_primary(graph, criterion)  # type: ignore[arg-type]
    dist = _all_pairs(graph)
    finite = np.isfinite(dist)
    reach = finite.sum(axis=1)
    clean = np.where(finite, dist, 0.0)
    value = clean.sum(axis=1) if criterion == "mean" else clean.max(axis=1)
    best = float(value[reach == reach.max()].min())
    stat = selection.stats[selection.anchor]
    assert stat.sum is not None and stat.max is not None
    got = stat.sum if criterion == "mean" else stat.max
    assert got <= best * (1 + TIE_RTOL) + 1e-12
    assert math.isclose(float(stat.sum), float(clean[selection.anchor].sum()), rel_tol=1e-12)
    for v, s in selection.stats.items():
        if not s.exact and s.lower_bound is not None and reach[v] == reach.max():
            assert s.lower_bound <= value[v] * (1 + 1e-12) + 1e-12
