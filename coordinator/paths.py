"""Shortest-path searches over G'_K: the one seam between our algorithms and a search backend.

Small graphs (``n <= DENSE_MAX_VERTICES``) use an in-memory Floyd--Warshall on a dense ``n x n``
array: a few hundred microseconds for a typical team, and no scipy import at all, which keeps
``ctrlgraph select`` quick. Larger graphs use scipy's compiled Dijkstra on a CSR matrix, one row
block of sources at a time, so memory stays O(batch * n + |E|) and the dense K x K matrix is never
built.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["DENSE_MAX_VERTICES", "SearchGraph"]

DENSE_MAX_VERTICES = 96

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


class SearchGraph:
    """A weighted digraph ``src[k] -> dst[k]`` (weights >= 0, at most one edge per pair)."""

    __slots__ = (
        "_csr",
        "_csr_t",
        "_dense",
        "_out",
        "_symmetric",
        "dst",
        "n",
        "src",
        "weight",
    )

    def __init__(self, n: int, src: IntArray, dst: IntArray, weight: FloatArray) -> None:
        self.n = n
        self.src = src
        self.dst = dst
        self.weight = weight
        self._dense: FloatArray | None = None
        self._csr: Any = None
        self._csr_t: Any = None
        self._symmetric: bool | None = None
        self._out: tuple[IntArray, IntArray, FloatArray] | None = None

    @property
    def is_dense(self) -> bool:
        """Whether this graph is small enough for the dense in-memory backend."""
        return self.n <= DENSE_MAX_VERTICES

    @property
    def is_symmetric(self) -> bool:
        """Whether every edge ``u -> v`` has a reverse ``v -> u`` of the same weight.

        Then ``d(u, v) = d(v, u)``: a reverse search is also the forward one. Checked once,
        exactly (the same pairs and bit-identical weights).
        """
        if self._symmetric is None:
            if self.is_dense:
                matrix = np.full((self.n, self.n), np.inf)
                if len(self.src):
                    np.minimum.at(matrix, (self.src, self.dst), self.weight)
                self._symmetric = bool(np.array_equal(matrix, matrix.T))
            else:
                forward, backward = self._sparse(), self._sparse(transpose=True)
                forward.sort_indices()
                backward.sort_indices()
                self._symmetric = bool(
                    np.array_equal(forward.indptr, backward.indptr)
                    and np.array_equal(forward.indices, backward.indices)
                    and np.array_equal(forward.data, backward.data)
                )
        return self._symmetric

    def out_edges(self) -> tuple[IntArray, IntArray, FloatArray]:
        """``(start, head, weight)``: the edges out of ``v`` are ``start[v]:start[v + 1]``."""
        if self._out is None:
            order = np.argsort(self.src, kind="stable")
            start = np.searchsorted(self.src[order], np.arange(self.n + 1)).astype(np.int64)
            self._out = (start, self.dst[order], self.weight[order])
        return self._out

    # -- dense backend -------------------------------------------------------------------
    def _matrix(self) -> FloatArray:
        if self._dense is None:
            n = self.n
            dist = np.full((n, n), np.inf)
            if len(self.src):
                np.minimum.at(dist, (self.src, self.dst), self.weight)
            np.fill_diagonal(dist, 0.0)
            for k in range(n):
                np.minimum(dist, dist[:, k, None] + dist[None, k, :], out=dist)
            self._dense = dist
        return self._dense

    def _bellman_ford(self, source: int) -> FloatArray:
        """One source on a small graph: vectorised relaxation rounds, no n x n matrix."""
        distance = np.full(self.n, np.inf)
        distance[source] = 0.0
        for _ in range(self.n):
            relaxed = distance.copy()
            np.minimum.at(relaxed, self.dst, distance[self.src] + self.weight)
            if np.array_equal(relaxed, distance):
                break
            distance = relaxed
        return distance

    # -- sparse backend ------------------------------------------------------------------
    def _sparse(self, transpose: bool = False) -> Any:
        if self._csr is None:
            from scipy.sparse import csr_matrix

            # Explicit zeros stay edges in scipy.sparse.csgraph (zero-error edges are legal).
            self._csr = csr_matrix((self.weight, (self.src, self.dst)), shape=(self.n, self.n))
        if transpose:
            if self._csr_t is None:
                self._csr_t = self._csr.transpose().tocsr()
            return self._csr_t
        return self._csr

    # -- searches ------------------------------------------------------------------------
    def distances(
        self, sources: Sequence[int] | IntArray, *, limit: float = math.inf
    ) -> FloatArray:
        """``out[a, v]`` = distance from ``sources[a]`` to ``v`` (``inf`` if beyond ``limit``)."""
        rows = np.asarray(sources, dtype=np.int64)
        if self.is_dense:
            if self._dense is None and len(rows) == 1:
                out = self._bellman_ford(int(rows[0]))[None, :]
            else:
                out = self._matrix()[rows].copy()
            if math.isfinite(limit):
                out[out > limit] = np.inf
            return out
        from scipy.sparse.csgraph import dijkstra

        result = dijkstra(self._sparse(), directed=True, indices=rows, limit=limit)
        return np.atleast_2d(np.asarray(result, dtype=np.float64))

    def nearest_source(self, sources: Sequence[int] | IntArray) -> IntArray:
        """``out[v]`` = the index in ``sources`` of a source nearest to ``v`` (``-1``: none)."""
        rows = np.asarray(sources, dtype=np.int64)
        index: IntArray = np.full(self.n, -1, dtype=np.int64)
        if not len(rows):
            return index
        if self.is_dense:
            block = self._matrix()[rows]
            index = np.argmin(block, axis=0).astype(np.int64)
            index[~np.isfinite(block.min(axis=0))] = -1
            return index
        from scipy.sparse.csgraph import dijkstra

        _, _, origin = dijkstra(
            self._sparse(), directed=True, indices=rows, min_only=True, return_predecessors=True
        )
        origin = np.asarray(origin, dtype=np.int64)  # the nearest source's vertex, -9999: none
        position = np.full(self.n, -1, dtype=np.int64)
        position[rows] = np.arange(len(rows))
        found = origin >= 0
        index[found] = position[origin[found]]
        return index

    def reverse_distances(self, targets: Sequence[int] | IntArray) -> FloatArray:
        """``out[a, v]`` = distance from ``v`` to ``targets[a]``."""
        cols = np.asarray(targets, dtype=np.int64)
        if self.is_dense:
            return np.ascontiguousarray(self._matrix()[:, cols].T)
        from scipy.sparse.csgraph import dijkstra

        result = dijkstra(self._sparse(transpose=True), directed=True, indices=cols)
        return np.atleast_2d(np.asarray(result, dtype=np.float64))

    def reachable(self, source: int) -> npt.NDArray[np.bool_]:
        """Mask of the vertices reachable from ``source`` (itself included)."""
        if self.is_dense:
            mask: npt.NDArray[np.bool_] = np.isfinite(self._matrix()[source])
            return mask
        from scipy.sparse.csgraph import breadth_first_order

        order = breadth_first_order(
            self._sparse(), source, directed=True, return_predecessors=False
        )
        mask = np.zeros(self.n, dtype=np.bool_)
        mask[np.asarray(order, dtype=np.int64)] = True
        return mask

    def strong_components(self) -> tuple[int, IntArray]:
        """``(count, labels)`` of the strongly connected components (linear time when sparse)."""
        if self.is_dense:
            reach = np.isfinite(self._matrix())
            mutual = reach & reach.T
            labels = np.full(self.n, -1, dtype=np.int64)
            count = 0
            for v in range(self.n):
                if labels[v] < 0:
                    labels[mutual[v]] = count
                    count += 1
            return count, labels
        from scipy.sparse.csgraph import connected_components

        count, labels = connected_components(self._sparse(), directed=True, connection="strong")
        return int(count), np.asarray(labels, dtype=np.int64)

    def subgraph_edges(
        self, keep: npt.NDArray[np.bool_], weight: FloatArray | None = None
    ) -> SearchGraph:
        """Same vertices, only the edges where ``keep`` is True (optionally new weights)."""
        new_weight = self.weight if weight is None else weight
        return SearchGraph(self.n, self.src[keep], self.dst[keep], new_weight[keep])
