"""Minimum spanning arborescence for non-accumulating factors (thesis section 3.2, Table 1).

When a factor does not accumulate along anchor chains (e.g. the power each robot spends to keep
its local anchor in sight), the best control graph for a given root is the directed minimum
spanning tree of G'_K rooted there: Chu--Liu/Edmonds. Greedily taking each robot's cheapest edge
may not connect the team; Edmonds contracts the cycles that greedy choice makes.

This is the textbook O(V * E) contraction algorithm. Ties between equal in-edges go to the smaller
(weight, source position, edge index), so the result is deterministic.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

__all__ = ["NoArborescenceError", "minimum_arborescence"]

# One edge: (tail, head, weight, id); ids are the caller's edge indices.
Edge = tuple[int, int, float, int]


class NoArborescenceError(ValueError):
    """Some vertex cannot be reached from the root."""


def _find_cycle(best: dict[int, Edge], root: int) -> list[int] | None:
    state: dict[int, int] = {}
    for start in best:
        path: list[int] = []
        v = start
        while v != root and v not in state:
            state[v] = -1  # on the current path
            path.append(v)
            v = best[v][0]
        if v != root and state.get(v) == -1:
            return path[path.index(v) :]
        for u in path:
            state[u] = 1
    return None


def _edmonds(vertices: set[int], edges: Sequence[Edge], root: int, next_id: int) -> list[int]:
    best: dict[int, Edge] = {}
    for edge in edges:
        tail, head, weight, ident = edge
        if head == root or tail == head:
            continue
        current = best.get(head)
        if current is None or (weight, tail, ident) < (current[2], current[0], current[3]):
            best[head] = edge
    for v in vertices:
        if v != root and v not in best:
            raise NoArborescenceError(f"vertex {v} is not reachable from the root")
    cycle = _find_cycle(best, root)
    if cycle is None:
        return [best[v][3] for v in sorted(best)]
    in_cycle = set(cycle)
    merged = next_id
    contracted: list[Edge] = []
    origin: dict[int, Edge] = {}  # contracted edge id -> the edge it stands for at this level
    for k, edge in enumerate(edges):
        tail, head, weight, _ = edge
        if tail in in_cycle and head in in_cycle:
            continue
        if head in in_cycle:
            new: Edge = (tail, merged, weight - best[head][2], k)
        elif tail in in_cycle:
            new = (merged, head, weight, k)
        else:
            new = (tail, head, weight, k)
        origin[k] = edge
        contracted.append(new)
    chosen_here = _edmonds((vertices - in_cycle) | {merged}, contracted, root, next_id + 1)
    result: list[int] = []
    entering_head: int | None = None
    for k in chosen_here:
        edge = origin[k]
        result.append(edge[3])
        if edge[1] in in_cycle:
            entering_head = edge[1]
    result.extend(best[v][3] for v in cycle if v != entering_head)
    return result


def minimum_arborescence(
    n: int, tails: Sequence[int], heads: Sequence[int], weights: Sequence[float], root: int
) -> tuple[list[int], float]:
    """Edge indices and total weight of a minimum arborescence rooted at ``root``.

    Every vertex of ``range(n)`` must be reachable from ``root``; restrict the graph first
    otherwise. Raises :class:`NoArborescenceError` if one is not.
    """
    edges: list[Edge] = [
        (int(t), int(h), float(w), k)
        for k, (t, h, w) in enumerate(zip(tails, heads, weights, strict=True))
    ]
    chosen = sorted(_edmonds(set(range(n)), edges, root, n))
    return chosen, math.fsum(float(weights[k]) for k in chosen)
