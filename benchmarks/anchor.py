"""Exact optimal-anchor selection: ours against scipy dense APSP and networkx, in one run.

    ./run bench anchor            # K = 10 ... 10,000, both criteria, FOV and omnidirectional teams
    ./run bench anchor --quick    # K <= 1000 only

For every team size it times (best of several repeats, after a warm-up):

- ``ours``: :func:`coordinator.anchor.select_primary` (the anchor alone) and
  :func:`coordinator.control_graph.control_graph_from_folded` (anchor, tree and frames);
- ``scipy-dense``: the thesis's method as written -- scipy's all-pairs Dijkstra into a dense
  K x K matrix, then S_v / M_v and the argmin (the named baseline of the ratios);
- ``networkx``: ``all_pairs_dijkstra_path_length`` then the same argmin (up to
  ``--networkx-max`` robots, it is slow),

and prints the ratio baseline / ours, the peak extra memory of each (tracemalloc) and whether all
three chose anchors with the same criterion value.
"""

from __future__ import annotations

import argparse
import math
import time
import tracemalloc
from collections.abc import Callable
from typing import Any

import numpy as np

from benchmarks.teams import random_team
from coordinator.anchor import select_primary
from coordinator.control_graph import control_graph_from_folded
from coordinator.folding import FoldedGraph

SIZES = (10, 50, 100, 300, 1000, 3000, 10000)


def _timed(fn: Callable[[], Any], *, repeats: int) -> tuple[float, Any]:
    fn()  # warm-up: imports, caches
    best = math.inf
    result = None
    for _ in range(repeats):
        start = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - start)
    return best, result


def _peak_mib(fn: Callable[[], Any]) -> float:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()


def _argmin(
    total: np.ndarray, largest: np.ndarray, reach: np.ndarray, criterion: str
) -> tuple[int, float]:
    best_reach = reach.max()
    primary = np.where(reach == best_reach, total if criterion == "mean" else largest, np.inf)
    v = int(np.argmin(primary))
    return v, float(primary[v])


def dense_scipy(graph: FoldedGraph, criterion: str) -> tuple[int, float]:
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    matrix = csr_matrix((graph.weight, (graph.src, graph.dst)), shape=(graph.n, graph.n))
    dist = dijkstra(matrix, directed=True)
    finite = np.isfinite(dist)
    reach = finite.sum(axis=1)
    clean = np.where(finite, dist, 0.0)
    return _argmin(clean.sum(axis=1), clean.max(axis=1), reach, criterion)


def with_networkx(graph: FoldedGraph, criterion: str) -> tuple[int, float]:
    import networkx as nx

    g = nx.DiGraph()
    g.add_nodes_from(range(graph.n))
    g.add_weighted_edges_from(
        zip(graph.src.tolist(), graph.dst.tolist(), graph.weight.tolist(), strict=True)
    )
    total = np.zeros(graph.n)
    largest = np.zeros(graph.n)
    reach = np.zeros(graph.n, dtype=np.int64)
    for v, lengths in nx.all_pairs_dijkstra_path_length(g):
        values = list(lengths.values())
        total[v], largest[v], reach[v] = math.fsum(values), max(values), len(values)
    return _argmin(total, largest, reach, criterion)


def ours(graph: FoldedGraph, criterion: str) -> tuple[int, float]:
    selection = select_primary(graph, criterion)  # type: ignore[arg-type]
    stat = selection.stats[selection.anchor]
    assert stat.sum is not None and stat.max is not None
    return selection.anchor, stat.sum if criterion == "mean" else stat.max


def _row(layout: str, graph: FoldedGraph, criterion: str, args: argparse.Namespace) -> str:
    k = graph.n
    repeats = 20 if k <= 300 else 5 if k <= 1000 else 2
    t_ours, (_, value_ours) = _timed(lambda: ours(graph, criterion), repeats=repeats)
    t_full, _ = _timed(
        lambda: control_graph_from_folded(graph, criterion=criterion),  # type: ignore[arg-type]
        repeats=max(1, repeats // 2),
    )
    mem_ours = _peak_mib(lambda: ours(graph, criterion))
    values = [value_ours]
    dense = nx_time = dense_ratio = nx_ratio = mem_dense = "-"
    if k <= args.dense_max:
        once = 1 if k > 1000 else repeats
        t_dense, (_, value_dense) = _timed(lambda: dense_scipy(graph, criterion), repeats=once)
        values.append(value_dense)
        dense, dense_ratio = f"{t_dense * 1e3:.2f}ms", f"{t_dense / t_ours:.0f}x"
        if k <= 3000:
            mem_dense = f"{_peak_mib(lambda: dense_scipy(graph, criterion)):.1f}MiB"
        else:  # the K x K result and its masked copy; tracing 1.5 GiB would take minutes
            mem_dense = f"~{k * k * 8 * 2 / 2**20:.0f}MiB"
    if k <= args.networkx_max:
        t_nx, (_, value_nx) = _timed(lambda: with_networkx(graph, criterion), repeats=1)
        values.append(value_nx)
        nx_time, nx_ratio = f"{t_nx * 1e3:.1f}ms", f"{t_nx / t_ours:.0f}x"
    same = all(math.isclose(v, values[0], rel_tol=1e-9, abs_tol=1e-12) for v in values)
    return (
        f"{layout:<6} {k:>6} {criterion:<5} {t_ours * 1e3:>10.3f}ms {t_full * 1e3:>8.2f}ms "
        f"{dense:>12} {dense_ratio:>7} {nx_time:>10} {nx_ratio:>7} {mem_ours:>7.1f}MiB "
        f"{mem_dense:>10} {'yes' if same else 'NO'}"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="benchmarks anchor", description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="*", default=list(SIZES))
    parser.add_argument("--quick", action="store_true", help="K <= 1000 only")
    parser.add_argument("--networkx-max", type=int, default=1000)
    parser.add_argument("--dense-max", type=int, default=10000)
    parser.add_argument("--seed", type=int, default=2015)
    args = parser.parse_args(argv)
    sizes = [k for k in args.sizes if not args.quick or k <= 1000]
    print("exact optimal anchor; times are best of repeats; ratio = baseline time / ours")
    print(
        f"{'team':<6} {'K':>6} {'crit':<5} {'ours anchor':>12} {'ours full':>10} "
        f"{'scipy-dense':>12} {'ratio':>7} {'networkx':>10} {'ratio':>7} {'mem ours':>9} "
        f"{'mem dense':>10} same"
    )
    for layout, fov in (("fov", math.radians(240.0)), ("omni", 2 * math.pi)):
        for k in sizes:
            graph = random_team(k, seed=args.seed + k, fov_rad=fov)
            for criterion in ("mean", "max"):
                print(_row(layout, graph, criterion, args), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
