"""The pruned best-first anchor search is exact: against dense all-pairs on random teams."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from coordinator import anchor
from coordinator.anchor import TIE_RTOL, select_primary
from coordinator.folding import FoldedGraph


def _team(k: int, seed: int, *, omni_fraction: float, integer: bool) -> FoldedGraph:
    """A random geometric digraph; ``integer`` weights make many exact ties."""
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
    weight = (
        rng.integers(1, 4, len(observer)).astype(np.float64)
        if integer
        else 0.01 + 0.05 * distance[observer, target] ** 2
    )
    return FoldedGraph(
        ids=tuple(str(v) for v in range(k)),
        is_robot=np.ones(k, dtype=np.bool_),
        src=target.astype(np.int64),
        dst=observer.astype(np.int64),
        weight=weight,
        tiebreak=None,
        config=("c",) * len(observer),
    )


def _reference(graph: FoldedGraph, criterion: str) -> float:
    matrix = csr_matrix((graph.weight, (graph.src, graph.dst)), shape=(graph.n, graph.n))
    dist = dijkstra(matrix, directed=True)
    finite = np.isfinite(dist)
    reach = finite.sum(axis=1)
    clean = np.where(finite, dist, 0.0)
    value = clean.sum(axis=1) if criterion == "mean" else clean.max(axis=1)
    return float(value[reach == reach.max()].min())


@pytest.mark.parametrize("criterion", ["mean", "max"])
@pytest.mark.parametrize(
    ("seed", "k", "omni_fraction", "integer"),
    [(1, 400, 1.0, False), (2, 600, 0.5, False), (3, 500, 1.0, True), (4, 700, 0.5, True)],
)
def test_pruned_anchor_has_the_optimal_value(
    criterion: str,
    seed: int,
    k: int,
    omni_fraction: float,
    integer: bool,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(anchor, "_EXHAUSTIVE_MAX_WORK", 0)
    graph = _team(k, seed, omni_fraction=omni_fraction, integer=integer)
    selection = select_primary(graph, criterion)  # type: ignore[arg-type]
    stat = selection.stats[selection.anchor]
    assert stat.sum is not None and stat.max is not None
    best = _reference(graph, criterion)
    assert (stat.sum if criterion == "mean" else stat.max) <= best * (1 + TIE_RTOL) + 1e-12
    # Every pruned candidate's bound is a true lower bound of its value.
    matrix = csr_matrix((graph.weight, (graph.src, graph.dst)), shape=(graph.n, graph.n))
    pruned = [v for v, s in selection.stats.items() if not s.exact][:50]
    if pruned:
        rows = dijkstra(matrix, directed=True, indices=pruned)
        for v, row in zip(pruned, rows, strict=True):
            finite = row[np.isfinite(row)]
            true = finite.sum() if criterion == "mean" else finite.max()
            bound = selection.stats[v].lower_bound
            assert bound is not None and bound <= true * (1 + 1e-12) + 1e-12


@pytest.mark.parametrize("stages", [(2,), (0,), (4, 0), (1, 2, 3, 0, 32)])
def test_pointwise_stages_do_not_change_the_anchor(
    stages: tuple[int, ...], monkeypatch: pytest.MonkeyPatch
) -> None:
    graph = _team(500, 7, omni_fraction=1.0, integer=False)
    expected = select_primary(graph, "mean").anchor
    monkeypatch.setattr(anchor, "_EXHAUSTIVE_MAX_WORK", 0)
    monkeypatch.setattr(anchor, "_POINTWISE_STAGES", stages)
    assert select_primary(graph, "mean").anchor == expected


@pytest.mark.parametrize("criterion", ["mean", "max"])
@pytest.mark.parametrize(("seed", "integer"), [(21, False), (22, True)])
def test_pointwise_bound_is_the_per_robot_maximum_and_a_lower_bound(
    criterion: str, seed: int, integer: bool
) -> None:
    """Every stage's value is the block formula over the rows used so far, and bounds S_v / M_v.

    Reference: per robot the largest of 0, ``d(w, i) - d(w, v)`` over the stored rows nearest
    ``v`` first and ``d(v, t) - d(i, t)`` over the pivots (potentials ``-d(., t)``), as one
    rows x K block (numpy).
    """
    graph = _team(300, seed, omni_fraction=1.0, integer=integer)
    matrix = csr_matrix((graph.weight, (graph.src, graph.dst)), shape=(graph.n, graph.n))
    dist = dijkstra(matrix, directed=True)
    reach = np.isfinite(dist).sum(axis=1)
    robots = np.flatnonzero(np.isfinite(dist[int(np.argmax(reach))]))
    members = np.flatnonzero(np.isfinite(dist[:, robots]).all(axis=1))
    rng = np.random.default_rng(seed)
    stored = dist[rng.choice(members, 9, replace=False)][:, robots]  # d(w, i)
    pivot_block = -dist[robots][:, rng.choice(robots, 5, replace=False)].T  # -d(i, t)
    for pv in rng.choice(len(robots), 25, replace=False).tolist():
        v = int(robots[pv])
        exact = dist[v, robots]
        ranked = np.argsort(stored[:, pv], kind="stable")
        used = np.zeros(len(robots))
        for stage in (2, 0, 4, 9):
            block = (
                pivot_block - pivot_block[:, pv, None]
                if stage == 0
                else stored[ranked[:stage]] - stored[ranked[:stage], pv, None]
            )
            used = np.maximum(used, block.max(axis=0))
            expected = float(used.sum() if criterion == "mean" else used.max())
            # The stages' values only grow: a cut just below this one's stops at a stage of
            # this very value.
            cut = math.nextafter(expected, -math.inf)
            assert anchor._pointwise_bound(pv, stored, pivot_block, criterion, cut) == expected  # type: ignore[arg-type]
        got = anchor._pointwise_bound(pv, stored, pivot_block, criterion, math.inf)  # type: ignore[arg-type]
        assert got == expected
        truth = float(exact.sum() if criterion == "mean" else exact.max())
        assert got <= truth * (1 + 1e-12) + 1e-12
