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
3. Candidates are searched best-first and pruned with exact lower bounds from *potentials*:
   any ``phi`` with ``phi(i) - phi(v) <= d(v, i)``, such as a searched row ``d(w, .)``
   (triangle inequality), a reverse pivot search ``-d(., t)`` and, for ``mean``, a forward one
   ``d(t, .)`` out of the same pivot: the eccentricity bounds of Takes & Kosters for ``max``,
   and for ``mean`` their positive parts summed over the robots -- per potential with sorted
   prefix sums, per robot cluster for many potentials at once, or per robot (in the spirit of
   Bergamini et al.'s cut searches). A candidate whose out-neighbours' rows are known is
   bounded, or evaluated exactly, through them. A candidate is skipped only when its bound is
   beyond the tie band of the incumbent, so ties are resolved exactly.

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
_PIVOTS = 12  # pivot searches for the mean criterion (each gives two potentials)
_MAX_PIVOTS = 12  # more for max: the farthest pivot bounds an eccentricity directly
_CLUSTERS = 128  # robot clusters of the cluster bounds (mean)
# A member with at most this many out-neighbours without an exact row gets the bound through
# its out-neighbours (mean).
_THROUGH_UNKNOWN = 4
_THROUGH_ROWS = 4  # stored rows in an unknown out-neighbour's pointwise bound
_KNOWN_ROWS = 128  # exact rows kept for the bounds through out-neighbours (128 * K floats)
_STORED_ROWS = 32  # full search rows kept for pointwise bounds (32 * K floats)
# Pointwise bound stages: the 2 stored rows nearest the candidate, the pivot potentials (0), then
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
    exact = [v for v in among if stats[v].sum is not None]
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


def _summed_bounds(
    potential: FloatArray, at_members: FloatArray, criterion: Criterion
) -> FloatArray:
    """Lower bounds for every member ``v`` from one potential ``phi`` (sorted prefix sums).

    A *potential* is any ``phi`` with ``phi(i) - phi(v) <= d(v, i)`` for all ``v, i``: a full
    search's row ``d(w, .)`` (triangle inequality) and a negated reverse search ``-d(., t)``
    both are. ``potential`` holds ``phi`` at the robots, ``at_members`` at the members; for
    ``mean`` the bound is the positive part of ``phi(i) - phi(v)`` summed over the robots, for
    ``max`` its largest value.
    """
    # Infinite values (a robot that cannot reach a reverse pivot) have no positive term.
    potential = potential[np.isfinite(potential)]
    if criterion == "max":
        bound: FloatArray = np.maximum(potential.max(initial=0.0) - at_members, 0.0)
        return bound
    ordered, prefix = _sorted_prefix(potential)
    k = np.searchsorted(ordered, at_members, side="right")
    bound = (prefix[-1] - prefix[k]) - (len(ordered) - k) * at_members
    return bound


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

    Every bound comes from *potentials* (see :func:`_summed_bounds`): the pivot searches and
    the rows of the members searched so far. Cheapest first:

    - before any search, one summed bound per pivot potential for every member at once
      (sorted prefix sums); after the first search, the *cluster* bound (:class:`_Clusters`)
      of every member still open;
    - before searching a member (mean), its cluster bound with the stored rows, then its
      bound *through its out-neighbours* (:func:`_through_neighbours`; exact when every
      out-neighbour's row is known, which replaces the search);
    - then its *pointwise* bound: per robot ``i`` the largest term over the stored rows
      nearest to it and the pivot potentials, summed (O(K * rows)), in stages
      (:data:`_POINTWISE_STAGES`) only while the bound is not yet beyond the incumbent;
    - for ``max``, a summed bound for every member after each search, and the search itself
      is cut at the incumbent's value.

    The open members sit in a lazy heap keyed by ``max(bound, priority)``: bounds only grow,
    so a stale key is pushed back re-keyed when popped instead of rebuilding the heap after
    every search. The pivot estimate of the total picks the first member to search (mean);
    after that the bounds alone order the search.
    """
    criterion = incumbent.criterion
    robots = np.flatnonzero(reach & is_robot)
    robot_position = np.full(search.n, -1, dtype=np.int64)
    robot_position[robots] = np.arange(len(robots))
    m = len(members)
    member_position = robot_position[members]
    # The bounds over robot positions need every member to be a reached robot, as in any
    # valid team (a landmark has no in-edge, so it is a component of its own).
    robot_bounds = criterion == "mean" and bool((member_position >= 0).all())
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
        lower = np.maximum(lower, _summed_bounds(-column[robots], -column[members], criterion))
        estimate += column[members]
        nearest = np.minimum(nearest, column[robots])
        far = int(np.argmax(nearest))
        if nearest[far] <= 0.0 or len(pivots) == pivot_count:
            break
        pivots.append(int(robots[far]))
    # Potentials at the robots and at the members: the negated reverse searches -d(., t) and,
    # for mean, the forward searches d(t, .) out of the same pivots (on a symmetric graph the
    # reverse ones again: no extra search).
    pivot_block = -np.vstack(columns)  # potentials x robots
    pivot_members = -np.vstack(to_pivots)  # potentials x members
    if criterion == "mean":
        if search.is_symmetric:
            forward, forward_members = columns, to_pivots
        else:
            rows = search.distances(pivots)
            forward = [row[robots] for row in rows]
            forward_members = [row[members] for row in rows]
        # A pivot that does not reach the members gives them no forward bound (and if it
        # reaches them, it reaches every robot they reach: the potential is finite).
        useful = [j for j, at in enumerate(forward_members) if np.isfinite(at).all()]
        for j in useful:
            lower = np.maximum(lower, _summed_bounds(forward[j], forward_members[j], criterion))
        pivot_block = np.vstack([pivot_block, *[forward[j][None, :] for j in useful]])
        pivot_members = np.vstack([pivot_members, *[forward_members[j][None, :] for j in useful]])
    # Ordering key: the bound, or (for mean, until the first search) the pivot estimate.
    priority = (
        lower if criterion == "max" else np.maximum(lower, estimate * (len(robots) / len(pivots)))
    )
    stored = np.empty((_STORED_ROWS, len(robots)))  # d(w, i) of recent full searches w
    stored_count = searched = 0
    clusters = _Clusters(search, robots, pivot_block, _STORED_ROWS) if robot_bounds else None
    # Every exact row d(v, robots) by robot position, for the bounds through out-neighbours.
    known: dict[int, FloatArray] = {}
    out_start, out_head, out_weight = search.out_edges()
    is_member = np.zeros(len(robots), dtype=np.bool_)
    is_member[member_position[member_position >= 0]] = True
    done = np.zeros(m, dtype=np.bool_)  # popped: searched or pruned by its own bound
    closed = np.zeros(m, dtype=np.bool_)  # beyond the cut: pruned without being popped
    # A lazy heap: bounds only grow, so a popped key that is stale is pushed back re-keyed, and
    # the member popped with a current key is the true minimum (no rebuild after a search).
    heap = _order(priority, lower, done)
    cut = incumbent.cut
    while heap:
        key, position = heapq.heappop(heap)
        if done[position] or lower[position] > cut:
            continue
        current = max(float(lower[position]), float(priority[position]))
        if current > key:  # stale: a search raised its bound since it was pushed
            heapq.heappush(heap, (current, position))
            continue
        done[position] = True
        v = int(members[position])
        pv = int(robot_position[v])
        values: FloatArray | None = None
        if clusters is not None and stored_count:
            bound = clusters.bound(pivot_members[:, position], stored[:stored_count, pv])
            if bound <= cut:
                heads = out_head[out_start[v] : out_start[v + 1]]
                through = _through_neighbours(
                    pv,
                    robot_position[heads].tolist(),
                    out_weight[out_start[v] : out_start[v + 1]].tolist(),
                    known,
                    is_member,
                    stored[:stored_count],
                    pivot_block,
                )
                if through is not None and through[0]:
                    values = through[1]  # exact: no search needed
                elif through is not None:
                    bound = max(bound, float(through[1].sum()))
            lower[position] = max(float(lower[position]), bound)
        if values is None and lower[position] <= cut and stored_count and pv >= 0:
            bound = _pointwise_bound(pv, stored[:stored_count], pivot_block, criterion, cut)
            lower[position] = max(float(lower[position]), bound)
        if values is None and lower[position] > cut:
            stats[v] = CandidateStats(reach_count, lower_bound=float(lower[position]))
            continue
        row: FloatArray | None = None
        if values is None:
            limit = cut if criterion == "max" else math.inf
            row = search.distances([v], limit=limit)[0]
            values = row[robots]
            if not np.isfinite(values).all():  # a cut max-search: a robot beyond the incumbent
                lower[position] = max(float(lower[position]), limit)
                stats[v] = CandidateStats(reach_count, lower_bound=float(lower[position]))
                continue
        total, largest = float(values.sum()), float(values.max())
        stats[v] = CandidateStats(reach_count, total, largest)
        incumbent.offer(total, largest)
        cut = incumbent.cut
        # Members already beyond the cut stay beyond it (bounds only grow, the cut only
        # shrinks): they are settled as pruned and need no more bounds.
        closed |= lower > cut
        open_ = np.flatnonzero(~(done | closed))
        if row is not None and not robot_bounds:
            lower[open_] = np.maximum(
                lower[open_], _summed_bounds(values, row[members[open_]], criterion)
            )
        stored[searched % _STORED_ROWS] = values  # a ring: the oldest row goes first
        if clusters is not None:
            clusters.store(searched % _STORED_ROWS, values)
        searched += 1
        stored_count = min(searched, _STORED_ROWS)
        if pv >= 0 and len(known) < _KNOWN_ROWS:
            known[pv] = values
        if clusters is not None and searched == 1:
            # The first incumbent: cluster bounds of every open member, then the bounds
            # alone order the search (they are tight near the searched rows).
            at_rows = stored[:stored_count][:, member_position[open_]]
            lower[open_] = np.maximum(
                lower[open_], clusters.bounds(pivot_members[:, open_], at_rows)
            )
            closed |= lower > cut
            priority = np.zeros(m)
            heap = _order(priority, lower, done | closed)
    for position in np.flatnonzero(~done).tolist():  # pruned without a search
        v = int(members[position])
        stats[v] = CandidateStats(reach_count, lower_bound=float(lower[position]))


class _Clusters:
    """Robots grouped into clusters, and every potential's mean over each cluster.

    For any cluster ``G`` and potential ``phi``, ``sum_{i in G} d(v, i) >= sum_{i in G}
    (phi(i) - phi(v)) = |G| (mean_G(phi) - phi(v))`` and ``>= 0``, so ``S_v >= sum_G |G|
    max(0, max_phi mean_G(phi) - phi(v))`` for any partition of the robots: the per-robot maximum
    of :func:`_pointwise_bound`, coarsened to clusters (compact ones lose little: their robots
    mostly share their best potential), in ``O(clusters x potentials)`` per member instead of
    ``O(robots x potentials)``. The clusters are the Voronoi cells of evenly spaced robots
    (one multi-source search); any partition would be valid.
    """

    def __init__(
        self, search: SearchGraph, robots: IntArray, pivot_block: FloatArray, rows: int
    ) -> None:
        count = max(1, min(_CLUSTERS, len(robots)))
        centres = robots[:: max(1, len(robots) // count)]
        label = search.nearest_source(centres)[robots]
        label[label < 0] = len(centres)  # robots no centre reaches: one cluster of their own
        self.label = label
        self.size = np.bincount(label, minlength=len(centres) + 1).astype(np.float64)
        # Each potential's mean over each cluster (clusters x potentials): the cluster's terms
        # sum to size * (mean - phi(v)).
        self.pivots = self._sums(pivot_block)
        self.rows = np.zeros((len(self.size), rows))  # the stored rows' means (a ring)

    def _sums(self, block: FloatArray) -> FloatArray:
        out = np.zeros((len(self.size), block.shape[0]))
        for j, row in enumerate(block):
            out[:, j] = np.bincount(self.label, weights=row, minlength=len(self.size))
        return out / np.maximum(self.size, 1.0)[:, None]

    def store(self, slot: int, values: FloatArray) -> None:
        """The stored row in ring slot ``slot`` is now ``values`` (robots)."""
        sums = np.bincount(self.label, weights=values, minlength=len(self.size))
        self.rows[:, slot] = sums / np.maximum(self.size, 1.0)

    def bound(self, at_pivots: FloatArray, at_rows: FloatArray) -> float:
        """The cluster bound of one member from its pivot potentials and stored rows."""
        terms = (self.pivots - at_pivots).max(axis=1)
        if len(at_rows):
            np.maximum(terms, (self.rows[:, : len(at_rows)] - at_rows).max(axis=1), out=terms)
        np.maximum(terms, 0.0, out=terms)
        return float(self.size @ terms)

    def bounds(self, at_pivots: FloatArray, at_rows: FloatArray) -> FloatArray:
        """:meth:`bound` for many members (potentials x members)."""
        members = at_pivots.shape[1]
        out = np.zeros(members)
        means = np.hstack([self.pivots, self.rows[:, : len(at_rows)]])
        at = np.vstack([at_pivots, at_rows])
        step = max(1, (1 << 15) // len(self.size))
        terms = np.empty((len(self.size), step))
        term = np.empty((len(self.size), step))
        for start in range(0, members, step):
            x = at[:, start : start + step]
            width = x.shape[1]
            best, scratch = terms[:, :width], term[:, :width]
            best.fill(0.0)
            for j in range(means.shape[1]):
                np.subtract(means[:, j, None], x[j], out=scratch)
                np.maximum(best, scratch, out=best)
            out[start : start + width] = self.size @ best
        return out


def _through_neighbours(
    pv: int,
    heads: list[int],
    costs: list[float],
    known: dict[int, FloatArray],
    member: BoolArray,
    stored: FloatArray,
    pivot_block: FloatArray,
) -> tuple[bool, FloatArray] | None:
    """``d(v, .)`` or a per-robot lower bound of it, through ``v``'s out-neighbours.

    Every path out of ``v`` starts with an edge ``v -> x``: ``d(v, i) = min_x c(v, x) +
    d(x, i)`` for ``i != v``. With the exact rows of every out-neighbour that is the exact row
    (``(True, row)``); with some of them, the other neighbours' pointwise lower bounds
    (:func:`_pointwise_vector`) in their place give a lower bound (``(False, row)``), exact
    for every robot reached best through a known neighbour. ``None`` when ``v`` has no
    out-neighbour, more than :data:`_THROUGH_UNKNOWN` of them have no known row, or one is not
    a robot (position ``< 0``) or has no known row and is not a member (``member`` by robot
    position). ``heads`` are the out-neighbours' robot positions, ``costs`` the edges'
    weights.
    """
    rows = [known.get(x) for x in heads]
    unknown = sum(r is None for r in rows)
    if not rows or unknown > _THROUGH_UNKNOWN or min(heads) < 0:
        return None
    # A pointwise bound needs finite potentials at its vertex: only members have them.
    if not all(r is not None or member[x] for x, r in zip(heads, rows, strict=True)):
        return None
    values = np.full(stored.shape[1], np.inf)
    for x, c, r in zip(heads, costs, rows, strict=True):
        term = _pointwise_vector(x, stored, pivot_block) if r is None else r
        np.minimum(values, term + c, out=values)
    values[pv] = 0.0
    return unknown == 0, values


def _pointwise_vector(
    pv: int, stored: FloatArray, pivot_block: FloatArray, rows: int = 0
) -> FloatArray:
    """Per robot ``i`` the largest of 0, the pivots' terms and the nearest stored rows' terms.

    The same terms as :func:`_pointwise_bound` (``phi(i) - phi(v)`` for every potential
    ``phi``), with the :data:`_THROUGH_ROWS` stored rows nearest to ``pv``.
    """
    pointwise = np.zeros(stored.shape[1])
    term = np.empty(stored.shape[1])
    for row in pivot_block:
        np.subtract(row, row[pv], out=term)
        np.maximum(pointwise, term, out=pointwise)
    to_v = stored[:, pv]
    for w in np.argsort(to_v, kind="stable")[: rows or _THROUGH_ROWS].tolist():
        np.subtract(stored[w], to_v[w], out=term)
        np.maximum(pointwise, term, out=pointwise)
    return pointwise


def _pointwise_bound(
    pv: int, stored: FloatArray, pivot_block: FloatArray, criterion: Criterion, cut: float
) -> float:
    """A member's pointwise bound, tightened in stages only while it does not exceed ``cut``.

    Per robot ``i`` the largest of ``d(w, i) - d(w, v)`` over stored rows ``w`` (nearest to
    ``v`` first) and of ``phi(i) - phi(v)`` over the pivot potentials ``phi`` (rows of
    ``pivot_block``, e.g. ``-d(., t)``: ``d(v, t) - d(i, t)``), then summed (mean) or
    maximised (max). ``pv`` is ``v``'s robot position. Each stage only adds terms to the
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
        if stage == 0:  # the pivot potentials: phi(i) - phi(v)
            for row in pivot_block:
                np.subtract(row, row[pv], out=term)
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
