"""Shortest-path tree from a chosen anchor: each robot's local anchor (thesis section 3.4.1).

Once the global anchor ``v_A`` is fixed, a Dijkstra search from it over G'_K (BFS for the
``hops`` objective) gives each robot the accumulated value of its best chain; its parent in the
tree is its local anchor. Equal-value chains are common (symmetric formations, hop counts), so the
parent is chosen by a documented rule every peer applies identically:

1. only *tight* edges (``d(u) + w(u, j) == d(j)`` within a relative 1e-9) are kept;
2. for ``hops``, among those, the chains with the smallest accumulated error (a second search over
   the tight edges with the folded errors), again keeping the tight edges;
3. among what is left, the chains with the fewest hops;
4. then the parent with the smallest natural id.

Step 3 also guarantees a tree when zero-weight edges make equal distances cyclic.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from coordinator.folding import FoldedGraph
from coordinator.paths import SearchGraph

__all__ = ["TIGHT_RTOL", "shortest_path_tree"]

TIGHT_RTOL = 1e-9

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]


def _tight(distance: FloatArray, src: IntArray, dst: IntArray, weight: FloatArray) -> BoolArray:
    via = distance[src] + weight
    target = distance[dst]
    finite = np.isfinite(via) & np.isfinite(target)
    slack = TIGHT_RTOL * np.maximum(1.0, np.abs(np.where(finite, target, 0.0)))
    return finite & (via <= target + slack)


def shortest_path_tree(
    graph: FoldedGraph, root: int, *, search: SearchGraph | None = None
) -> tuple[IntArray, IntArray, FloatArray]:
    """Parents, chosen edge indices and distances of the shortest-path tree rooted at ``root``.

    Returns ``(parent, edge, distance)``: ``parent[v]`` is the local anchor of ``v`` (``-1`` for
    the root and for unreachable vertices), ``edge[v]`` the index of the G'_K edge used (``-1``
    likewise) and ``distance[v]`` the accumulated value (``inf`` if unreachable).
    """
    search = search or SearchGraph(graph.n, graph.src, graph.dst, graph.weight)
    src, dst = graph.src, graph.dst
    distance = search.distances([root])[0]
    keep = _tight(distance, src, dst, graph.weight)
    if graph.tiebreak is not None:
        secondary = search.subgraph_edges(keep, graph.tiebreak).distances([root])[0]
        keep &= _tight(secondary, src, dst, graph.tiebreak)
    hops = search.subgraph_edges(keep, np.ones(len(src))).distances([root])[0]
    keep &= np.isfinite(hops[src]) & (hops[src] + 1.0 == hops[dst])
    parent = np.full(graph.n, -1, dtype=np.int64)
    edge = np.full(graph.n, -1, dtype=np.int64)
    candidates = np.flatnonzero(keep)
    # Sort the usable edges by (child, parent); the first edge per child has the smallest parent
    # position, i.e. the smallest natural id (vertex positions follow natural id order).
    order = candidates[np.lexsort((src[candidates], dst[candidates]))]
    children, first = np.unique(dst[order], return_index=True)
    parent[children] = src[order[first]]
    edge[children] = order[first]
    parent[root] = -1
    edge[root] = -1
    return parent, edge, distance
