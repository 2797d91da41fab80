"""Optimal global anchor selection (thesis section 3.4.2), exact and without the K x K matrix.

The thesis runs an all-pairs shortest-path algorithm over G'_K and picks the vertex ``v`` that
minimises ``S_v`` (mean accumulated error over the K robots) or ``M_v`` (the largest). We compute
the same argmin with one single-source search per *candidate that can still win*:

1. Only vertices of a *source component* can win: a strongly connected component of G'_K that no
   other robot-holding component reaches (landmarks are singleton sources, section 6.1). Any other
   vertex is reached from such a component, which then reaches strictly more robots. Components
   are found in linear time.
2. Among those, the candidates reaching the most robots compete; when that is every robot this is
   the thesis's rule, otherwise it is our partition rule (criterion over the robots reached).
3. Candidates are searched best-first and pruned with exact lower bounds from the searches done so
   far (triangle inequality ``d(v,i) >= d(w,i) - d(w,v)`` for a searched ``w``, and
   ``d(v,i) >= d(v,t) - d(i,t)`` for a few reverse pivot searches ``t``): the
   eccentricity bounds of Takes & Kosters for ``max``, and summed, sorted-prefix versions of them
   for ``mean`` (in the spirit of Bergamini et al.'s cut searches). A candidate is skipped only
   when its bound is beyond the tie band of the incumbent, so ties are resolved exactly.

Ties: the primary criterion (within a relative ``TIE_RTOL``, so that rounding of sums taken in a
different order cannot decide), then the other criterion, then natural id order. Every peer runs
this same code on the same folded graph and gets the same anchor.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from coordinator.folding import FoldedGraph
from coordinator.paths import SearchGraph

__all__ = [
    "TIE_RTOL",
    "CandidateStats",
    "Criterion",
    "PrimarySelection",
    "candidate_components",
    "choose",
    "select_primary",
]

Criterion = Literal["mean", "max"]

TIE_RTOL = 1e-9
_TIE_ATOL = 1e-12
# Below this many candidates in a component every candidate is searched (no bookkeeping).
_PRUNE_MIN_CANDIDATES = 48
# Below this many (vertices x candidates) all candidates are searched in one batched call.
_EXHAUSTIVE_MAX_WORK = 40_000
_PIVOTS = 12  # reverse pivot searches for the mean criterion
_REGIONS = 16  # member regions of the regional bounds (mean)
_MAX_PIVOTS = 12  # more for max: the farthest pivot bounds an eccentricity directly
_STORED_ROWS = 32  # full search rows kept for pointwise bounds (32 * K floats)
# Pointwise bound stages: the 2 stored rows nearest the candidate, the reverse pivots (0), then
# up to the 4th and 12th nearest rows and every stored row -- each only while still needed.
_POINTWISE_STAGES = (2, 0, 4, 12, _STORED_ROWS)

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class CandidateStats:
    """What is known about one candidate anchor.

    ``reachable`` counts the robots it reaches (itself included). ``sum`` and ``max`` are the
    exact total and largest accumulated value over those robots, or ``None`` when the candidate
    was pruned (then ``lower_bound`` says why it cannot win) or not evaluated.
    """

    reachable: int
    sum: float | None = None
    max: float | None = None
    lower_bound: float | None = None

    @property
    def exact(self) -> bool:
        """Whether ``sum`` and ``max`` were computed."""
        return self.sum is not None


@dataclass(frozen=True)
class PrimarySelection:
    """Result of :func:`select_primary` on one (sub)graph."""

    anchor: int
    reach: BoolArray
    stats: dict[int, CandidateStats]
    robot_count: int


def _tie_limit(value: float) -> float:
    return value + TIE_RTOL * abs(value) + _TIE_ATOL


def candidate_components(
    search: SearchGraph, is_robot: BoolArray
) -> tuple[IntArray, list[IntArray]]:
    """Labels and the member lists of the source components (see module docstring, step 1)."""
    count, labels = search.strong_components()
    crossing = (labels[search.src] != labels[search.dst]) & is_robot[search.src]
    has_robot_in = np.zeros(count, dtype=np.bool_)
    has_robot_in[labels[search.dst[crossing]]] = True
    order = np.argsort(labels, kind="stable")
    starts = np.searchsorted(labels[order], np.arange(count + 1))
    members = [order[starts[c] : starts[c + 1]] for c in range(count) if not has_robot_in[c]]
    return labels, members


def _row_stats(rows: FloatArray, is_robot: BoolArray) -> tuple[IntArray, FloatArray, FloatArray]:
    robot_rows = rows[:, is_robot]
    finite = np.isfinite(robot_rows)
    count = finite.sum(axis=1)
    clean = np.where(finite, robot_rows, 0.0)
    total = clean.sum(axis=1)
    largest = np.where(count > 0, clean.max(axis=1, initial=0.0), 0.0)
    return count.astype(np.int64), total, largest


def _key(criterion: Criterion, stat: CandidateStats) -> tuple[float, float]:
    assert stat.sum is not None and stat.max is not None
    return (stat.sum, stat.max) if criterion == "mean" else (stat.max, stat.sum)


def choose(criterion: Criterion, stats: dict[int, CandidateStats], among: Sequence[int]) -> int:
    """The winner among exactly evaluated candidates ``among`` (see the module's tie rules).

    Order-independent: the tie band is taken around the minimum of each criterion in turn.
    """
    exact = [v for v in among if stats[v].exact]
    if not exact:
        raise ValueError("no exactly evaluated candidate")
    keys = {v: _key(criterion, stats[v]) for v in exact}
    first = _tie_limit(min(keys[v][0] for v in exact))
    tied = [v for v in exact if keys[v][0] <= first]
    second = _tie_limit(min(keys[v][1] for v in tied))
    return min(v for v in tied if keys[v][1] <= second)


class _Incumbent:
    """Smallest primary criterion value found so far (drives pruning)."""

    def __init__(self, criterion: Criterion) -> None:
        self.criterion = criterion
        self.best = math.inf

    def offer(self, total: float, largest: float) -> None:
        self.best = min(self.best, total if self.criterion == "mean" else largest)

    @property
    def cut(self) -> float:
        """A candidate whose primary lower bound exceeds this cannot win or tie."""
        return _tie_limit(self.best) if math.isfinite(self.best) else math.inf


def _sorted_prefix(values: FloatArray) -> tuple[FloatArray, FloatArray]:
    ordered = np.sort(values)
    prefix = np.concatenate(([0.0], np.cumsum(ordered)))
    return ordered, prefix


def _forward_bounds(
    row: FloatArray, robots: IntArray, members: IntArray, criterion: Criterion
) -> FloatArray:
    """Lower bounds for every member ``v`` from a full search out of ``w`` (``row = d(w, .)``).

    ``d(v, i) >= d(w, i) - d(w, v)`` (triangle inequality in G'_K); for ``mean`` sum its positive
    part over the robots, for ``max`` take its largest value ``ecc(w) - d(w, v)``.
    """
    x = row[members]
    values = row[robots]
    if criterion == "max":
        bound: FloatArray = np.maximum(values.max() - x, 0.0)
        return bound
    ordered, prefix = _sorted_prefix(values)
    k = np.searchsorted(ordered, x, side="right")
    bound = (prefix[-1] - prefix[k]) - (len(ordered) - k) * x
    return bound


def _reverse_bounds(
    column: FloatArray, robots: IntArray, members: IntArray, criterion: Criterion
) -> FloatArray:
    """Lower bounds from a reverse search into pivot ``t`` (``column = d(., t)``).

    ``d(v, i) >= d(v, t) - d(i, t)``; its largest value is ``d(v, t)`` itself (``i = t``).
    """
    x = column[members]
    if criterion == "max":
        return x.copy()
    ordered, prefix = _sorted_prefix(column[robots])
    k = np.searchsorted(ordered, x, side="left")
    return k * x - prefix[k]


def _evaluate_all(
    search: SearchGraph, members: Sequence[int] | IntArray, is_robot: BoolArray
) -> dict[int, tuple[int, float, float]]:
    out: dict[int, tuple[int, float, float]] = {}
    members = np.asarray(members, dtype=np.int64)
    batch = max(1, min(len(members), (1 << 21) // max(1, search.n)))
    for start in range(0, len(members), batch):
        chunk = members[start : start + batch]
        count, total, largest = _row_stats(search.distances(chunk), is_robot)
        for k, v in enumerate(chunk.tolist()):
            out[v] = (int(count[k]), float(total[k]), float(largest[k]))
    return out


def _prune_component(
    search: SearchGraph,
    members: IntArray,
    reach: BoolArray,
    is_robot: BoolArray,
    incumbent: _Incumbent,
    stats: dict[int, CandidateStats],
    reach_count: int,
) -> None:
    """Best-first search of one large source component with exact lower-bound pruning.

    Three layers of bounds, cheapest first:

    - after each search, *summed* bounds for every member at once (sorted prefix sums,
      O(K log K));
    - before searching a member, its *pointwise* bound: per robot ``i`` the largest of
      ``d(w, i) - d(w, v)`` over the stored rows ``w`` nearest to it and ``d(v, t) - d(i, t)``
      over the reverse pivots ``t``, then summed (O(K * rows), far tighter near the centre),
      in stages (:data:`_POINTWISE_STAGES`): the two nearest rows first, the pivots and more
      rows only while the bound is not yet beyond the incumbent;
    - for ``max``, the search itself is cut at the incumbent's value.

    The open members sit in a lazy heap keyed by ``max(bound, priority)``: bounds only grow,
    so a stale key is pushed back re-keyed when popped instead of rebuilding the heap after
    every search.
    """
    criterion = incumbent.criterion
    robots = np.flatnonzero(reach & is_robot)
    robot_position = np.full(search.n, -1, dtype=np.int64)
    robot_position[robots] = np.arange(len(robots))
    m = len(members)
    lower = np.zeros(m)
    estimate = np.zeros(m)
    # Reverse pivots spread by farthest-point sampling over the reached robots (deterministic).
    pivot_count = min(_PIVOTS if criterion == "mean" else _MAX_PIVOTS, len(robots))
    pivots: list[int] = [int(robots[0])]
    columns: list[FloatArray] = []
    to_pivots: list[FloatArray] = []
    nearest = np.full(len(robots), np.inf)
    while True:
        column = search.reverse_distances([pivots[-1]])[0]
        columns.append(column[robots])
        to_pivots.append(column[members])
        lower = np.maximum(lower, _reverse_bounds(column, robots, members, criterion))
        estimate += column[members]
        nearest = np.minimum(nearest, column[robots])
        far = int(np.argmax(nearest))
        if nearest[far] <= 0.0 or len(pivots) == pivot_count:
            break
        pivots.append(int(robots[far]))
    pivot_block = np.vstack(columns)  # d(i, t): pivots x robots
    if criterion == "mean":
        lower = np.maximum(lower, _regional_bounds(np.vstack(to_pivots), pivot_block))
    # Ordering key: the bound, or (for mean) the pivot estimate of the total when larger.
    priority = (
        lower if criterion == "max" else np.maximum(lower, estimate * (len(robots) / len(pivots)))
    )
    stored = np.empty((_STORED_ROWS, len(robots)))  # d(w, i) of recent full searches w
    stored_count = searched = 0
    done = np.zeros(m, dtype=np.bool_)  # popped: searched or pruned by its pointwise bound
    closed = np.zeros(m, dtype=np.bool_)  # beyond the cut: pruned without being popped
    # A lazy heap: bounds only grow, so a popped key that is stale is pushed back re-keyed, and
    # the member popped with a current key is the true minimum (no rebuild after a search).
    heap = _order(priority, lower, done)
    while heap:
        key, position = heapq.heappop(heap)
        if done[position] or lower[position] > incumbent.cut:
            continue
        current = max(float(lower[position]), float(priority[position]))
        if current > key:  # stale: a search raised its bound since it was pushed
            heapq.heappush(heap, (current, position))
            continue
        done[position] = True
        v = int(members[position])
        pv = int(robot_position[v])
        if stored_count and pv >= 0:
            bound = _pointwise_bound(
                pv, stored[:stored_count], pivot_block, criterion, incumbent.cut
            )
            lower[position] = max(float(lower[position]), bound)
            if lower[position] > incumbent.cut:
                stats[v] = CandidateStats(reach_count, lower_bound=float(lower[position]))
                continue
        limit = incumbent.cut if criterion == "max" else math.inf
        row = search.distances([v], limit=limit)[0]
        values = row[robots]
        if not np.isfinite(values).all():  # a cut max-search: a robot lies beyond the incumbent
            lower[position] = max(float(lower[position]), limit)
            stats[v] = CandidateStats(reach_count, lower_bound=float(lower[position]))
            continue
        total, largest = float(values.sum()), float(values.max())
        stats[v] = CandidateStats(reach_count, total, largest)
        incumbent.offer(total, largest)
        # Members already beyond the cut stay beyond it (bounds only grow, the cut only
        # shrinks): they are settled as pruned and need no more bounds.
        closed |= lower > incumbent.cut
        open_ = np.flatnonzero(~(done | closed))
        lower[open_] = np.maximum(
            lower[open_], _forward_bounds(row, robots, members[open_], criterion)
        )
        stored[searched % _STORED_ROWS] = values  # a ring: the oldest row goes first
        searched += 1
        stored_count = min(searched, _STORED_ROWS)
    for position in np.flatnonzero(~done).tolist():  # pruned without a search
        v = int(members[position])
        stats[v] = CandidateStats(reach_count, lower_bound=float(lower[position]))


def _regions(embed: FloatArray) -> tuple[list[int], IntArray]:
    """Up to :data:`_REGIONS` representative members and each member's region.

    Farthest-point sampling in L-infinity over ``embed`` (one row per member: its distances to
    the pivots), starting at the member nearest to all pivots; each member belongs to the
    nearest representative. Deterministic.
    """
    reps = [int(np.argmin(embed.sum(axis=1)))]
    gap = np.abs(embed - embed[reps[0]]).max(axis=1)
    region = np.zeros(len(embed), dtype=np.int64)
    while len(reps) < _REGIONS:
        far = int(np.argmax(gap))
        if not gap[far] > 0.0:
            break
        reps.append(far)
        distance = np.abs(embed - embed[far]).max(axis=1)
        closer = distance < gap
        region[closer] = len(reps) - 1
        gap = np.where(closer, distance, gap)
    return reps, region


def _regional_bounds(to_pivot: FloatArray, robot_to_pivot: FloatArray) -> FloatArray:
    """Pivot lower bounds on ``S_v`` for every member at once (mean criterion).

    For *any* assignment ``t(i)`` of robots to pivots, ``S_v >= sum_i max(0, d(v, t(i)) -
    d(i, t(i)))``, because ``d(v, i) >= d(v, t) - d(i, t)`` for every ``t`` and ``d >= 0``.
    Grouped by pivot, each group's sum for all members at once is one ``searchsorted`` over
    sorted prefix sums. The best assignment depends on where ``v`` is, so the members are split
    into regions (:func:`_regions`) and each region assigns every robot the pivot that bounds
    it best at the region's representative: close to the per-robot maximum over pivots for the
    members of the region, at a fraction of its cost (it settles most members of a large team
    without a per-member bound). ``to_pivot[t, a] = d(member a, pivot t)``,
    ``robot_to_pivot[t, i] = d(robot i, pivot t)``.
    """
    reps, region = _regions(np.ascontiguousarray(to_pivot.T))
    bound = np.zeros(to_pivot.shape[1])
    for r, rep in enumerate(reps):
        chosen = np.flatnonzero(region == r)
        owner = np.argmax(to_pivot[:, rep, None] - robot_to_pivot, axis=0)
        for t in np.unique(owner).tolist():
            values = np.sort(robot_to_pivot[t, owner == t])
            prefix = np.concatenate(([0.0], np.cumsum(values)))
            x = to_pivot[t, chosen]
            k = np.searchsorted(values, x, side="left")
            bound[chosen] += k * x - prefix[k]
    return bound


def _pointwise_bound(
    pv: int, stored: FloatArray, pivot_block: FloatArray, criterion: Criterion, cut: float
) -> float:
    """A member's pointwise bound, tightened in stages only while it does not exceed ``cut``.

    Per robot ``i`` the largest of ``d(w, i) - d(w, v)`` over stored rows ``w`` (nearest to
    ``v`` first) and of ``d(v, t) - d(i, t)`` over the reverse pivots ``t``, then summed (mean)
    or maximised (max). ``pv`` is ``v``'s robot position. Each stage only adds terms to the
    per-robot maximum, so every stage's value is a valid lower bound; most members are
    pruned after the first, cheap one.
    """
    to_v = stored[:, pv]
    ranked = np.argsort(to_v, kind="stable").tolist()
    # One row at a time into two K-sized buffers (they stay in cache): the same maxima as a
    # rows x K block, without allocating and sweeping one.
    pointwise = np.zeros(stored.shape[1])
    term = np.empty(stored.shape[1])
    bound = 0.0
    done = 0
    for stage in _POINTWISE_STAGES:
        if stage == 0:  # the reverse pivots: d(v, t) - d(i, t)
            for row in pivot_block:
                np.subtract(row[pv], row, out=term)
                np.maximum(pointwise, term, out=pointwise)
        elif done < len(ranked):  # the stored rows nearest v: d(w, i) - d(w, v)
            for w in ranked[done:stage]:
                np.subtract(stored[w], to_v[w], out=term)
                np.maximum(pointwise, term, out=pointwise)
            done = stage
        else:
            continue
        bound = float(pointwise.sum()) if criterion == "mean" else float(pointwise.max())
        if bound > cut:
            break
    return bound


def _order(priority: FloatArray, lower: FloatArray, done: BoolArray) -> list[tuple[float, int]]:
    """A heap of the open members by (max(bound, priority), position)."""
    open_ = np.flatnonzero(~done)
    keys = np.maximum(lower, priority)[open_]
    heap = list(zip(keys.tolist(), open_.tolist(), strict=True))
    heapq.heapify(heap)
    return heap


def select_primary(
    graph: FoldedGraph,
    criterion: Criterion = "mean",
    *,
    search: SearchGraph | None = None,
    evaluate_all: bool = False,
) -> PrimarySelection:
    """Choose the anchor of the primary frame of ``graph`` (accumulating objectives).

    Parameters
    ----------
    graph
        G'_K with at least one robot.
    criterion
        ``mean`` (S_v) or ``max`` (M_v).
    search
        A prepared :class:`SearchGraph` over ``graph`` (built if omitted).
    evaluate_all
        Compute exact statistics for *every* vertex (for reports), not only the ones that can win.

    Returns
    -------
    PrimarySelection
        The anchor's position, the mask of vertices it reaches and per-vertex statistics.
    """
    if graph.robot_count == 0:
        raise ValueError("the graph has no robots")
    search = search or SearchGraph(graph.n, graph.src, graph.dst, graph.weight)
    is_robot = graph.is_robot
    _, components = candidate_components(search, is_robot)
    reach_of: list[tuple[int, BoolArray]] = []
    for members in components:
        mask = search.reachable(int(members[0]))
        reach_of.append((int((mask & is_robot).sum()), mask))
    best_reach = max(count for count, _ in reach_of)
    incumbent = _Incumbent(criterion)
    stats: dict[int, CandidateStats] = {}
    winners = [
        (members, mask)
        for members, (count, mask) in zip(components, reach_of, strict=True)
        if count == best_reach
    ]
    if evaluate_all:
        for v, (count, total, largest) in _evaluate_all(search, range(graph.n), is_robot).items():
            stats[v] = CandidateStats(count, total, largest)
    else:
        # With the dense backend every row is already computed, and on small sparse graphs one
        # batched search of every candidate is cheaper than the bookkeeping: no pruning there.
        work = graph.n * sum(len(members) for members, _ in winners)
        prune = not search.is_dense and work > _EXHAUSTIVE_MAX_WORK
        small = [
            v
            for members, _ in winners
            if not prune or len(members) < _PRUNE_MIN_CANDIDATES
            for v in members.tolist()
        ]
        for v, (count, total, largest) in _evaluate_all(search, small, is_robot).items():
            stats[v] = CandidateStats(count, total, largest)
            incumbent.offer(total, largest)
        for members, mask in winners:
            if prune and len(members) >= _PRUNE_MIN_CANDIDATES:
                _prune_component(search, members, mask, is_robot, incumbent, stats, best_reach)
    anchor = choose(criterion, stats, [v for members, _ in winners for v in members.tolist()])
    reach = next(mask for members, mask in winners if anchor in set(members.tolist()))
    return PrimarySelection(anchor=anchor, reach=reach, stats=stats, robot_count=graph.robot_count)
