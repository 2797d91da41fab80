"""The linear relative-position model: exact solution, Cramér-Rao bound, and the fused anchor.

Pure (numpy/scipy). The model of docs/fusion.md: with compass-aligned axes every monitoring
measurement is linear in the positions,

    z_m = p_t - p_s + e_m,    e_m ~ N(0, R_m),    d = 1, 2 or 3 coordinates,

where ``s`` measured ``t`` (so ``i`` measuring ``j`` and ``j`` measuring ``i`` are two
measurements). With the anchor fixed at the origin, the weighted least-squares (= MAP, = maximum
likelihood) estimate of every other position solves the sparse system ``H p = b`` with

    H = sum_m A_m^T R_m^-1 A_m,    b = sum_m A_m^T R_m^-1 z_m,    A_m p = p_t - p_s,

and its covariance is ``H^-1``. ``H`` is the Fisher information of this linear Gaussian model,
so ``H^-1`` is its Cramér-Rao bound -- no unbiased estimator using the same measurements does
better -- and the WLS estimate (linear, unbiased) attains it. The same linearity gives the
systematic error of the estimate under known per-measurement biases: solve with the biases as
offsets (:func:`solve`).

A robot's compass error is shared by all of its measurements: with ``RelativeMeasurement.heading``
set, the model is ``z_m = p_t - p_s + a_m eta_s + e_m`` with one unknown ``eta_s ~ N(0, 1)`` per
source, the system is augmented with those unknowns and their prior, and the positions'
covariance is the position block of the augmented inverse -- the CRLB of that model
(docs/fusion.md, "The compass").

What this module offers:

- :func:`solve`: positions and marginal covariances of the anchor's connected component (the
  measurement graph taken undirected: a measurement constrains both ends); vertices not
  connected to the anchor are reported in :attr:`Solution.unreached`.
- :func:`crlb`: the bound per robot, from covariances alone (ground truth needs no offsets).
- :func:`team_measurements`: the measurements of a team from its ground-truth poses and a
  function giving each monitoring edge's covariance in the compass frame. The simulator's
  detection covariance lives in ``sim_harness.world`` (a layer above), so it is passed in,
  never re-derived here.
- :func:`fused_anchor`: the anchor minimising the mean (``fused-mean``) or the largest
  (``fused-max``) trace of the robots' posterior covariances, exact: one inverse per connected
  component gives every candidate at once, because the covariance of ``p_i - p_v`` does not
  depend on which vertex grounds the system; :func:`compare_with_path_sum` says when it differs
  from the thesis's path-sum anchor.
- :func:`tree_covariances`: what the thesis's hop-by-hop alignment publishes (the sum of the
  covariances along each robot's chain), to compare with the bound.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from coordinator.anchor import TIE_RTOL
from coordinator.control_graph import AnchorStrategy, ControlGraph, control_graph_from_folded
from coordinator.folding import FoldedGraph, Objective
from coordinator.graph import MonitoringEdge, MonitoringMultigraph, WorldPose
from protocol.ids import natural_key, natural_sorted

__all__ = [
    "DENSE_LIMIT",
    "FUSED_CRITERIA",
    "AnchorComparison",
    "EdgeCovariance",
    "FusedAnchor",
    "FusedCandidate",
    "FusedCriterion",
    "FusedCriterionName",
    "FusedSelection",
    "RelativeMeasurement",
    "Solution",
    "compare_with_path_sum",
    "components",
    "crlb",
    "fused_anchor",
    "fused_control_graph",
    "heading_sources",
    "information_matrix",
    "solve",
    "team_measurements",
    "tree_covariances",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]
FusedCriterion = Literal["mean", "max"]
FusedCriterionName = Literal["fused-mean", "fused-max"]
"""``--criterion fused-mean|fused-max``: the live coordinator's fused anchor."""
FUSED_CRITERIA: tuple[str, ...] = ("fused-mean", "fused-max")

DENSE_LIMIT = 1500
"""Unknowns (robots x dims) up to which :func:`solve` factorises ``H`` densely (Cholesky);
beyond, a sparse LU (SuperLU)."""

EdgeCovariance = Callable[[MonitoringEdge, WorldPose, WorldPose], "FloatArray | None"]
"""``(edge, observer pose, target pose) -> covariance`` of the edge's measurement in the compass
frame (``None``: the edge gives no measurement)."""


@dataclass(frozen=True, eq=False)
class RelativeMeasurement:
    """One measurement ``z = p_target - p_source`` (compass axes) and its covariance.

    ``offset`` may be left out (zeros) where only covariances matter (:func:`crlb`).

    ``heading`` is the measurement's sensitivity to its source's compass error (metres per
    standard deviation): the model is then ``z = p_t - p_s + heading * eta_s + e`` with one
    unknown ``eta_s ~ N(0, 1)`` per source robot, shared by all of its measurements, and
    ``covariance`` the covariance of ``e`` alone -- the part the source's other measurements do
    not share (docs/fusion.md, "The compass"). ``None``: no shared heading error.
    """

    source: str
    target: str
    covariance: FloatArray
    offset: FloatArray | None = None
    config: str = ""
    heading: FloatArray | None = None

    @property
    def dims(self) -> int:
        """Coordinates of the measurement."""
        return int(self.covariance.shape[0])


@dataclass(frozen=True)
class Solution:
    """The WLS solution in the frame of ``anchor``.

    Attributes
    ----------
    anchor
        The vertex fixed at the origin.
    positions, covariances
        Every vertex connected to the anchor (the anchor itself included, at the origin with a
        zero covariance); covariances only when asked for.
    unreached
        Vertices of the measurements that are not connected to the anchor, in natural order.
    order
        The vertices of the component other than the anchor, in the row order of ``H``: vertex
        ``k`` occupies rows ``k*d .. k*d + d - 1``.
    joint
        With ``solve(..., joint=True)``: the full covariance ``H^-1``, rows in :attr:`order`,
        then one row per :attr:`headings` entry.
    headings
        The sources with a heading unknown (measurements with a ``heading``), in the row order
        after the positions: source ``k`` is row ``len(order) * d + k``.
    heading_errors
        The estimate of each of those unknowns (in standard deviations of its prior).
    """

    anchor: str
    positions: dict[str, FloatArray]
    covariances: dict[str, FloatArray] = field(default_factory=dict)
    unreached: tuple[str, ...] = ()
    order: tuple[str, ...] = ()
    joint: FloatArray | None = None
    headings: tuple[str, ...] = ()
    heading_errors: dict[str, float] = field(default_factory=dict)


def _check(measurements: Sequence[RelativeMeasurement]) -> int:
    """The common dimension of ``measurements`` (ValueError naming the first malformed one)."""
    if not measurements:
        return 0
    first = np.shape(measurements[0].covariance)
    dims = first[0] if len(first) == 2 and first[0] == first[1] and first[0] in (1, 2, 3) else 0
    shapes_ok = dims > 0 and all(
        np.shape(m.covariance) == (dims, dims)
        and (m.offset is None or np.shape(m.offset) == (dims,))
        and (m.heading is None or np.shape(m.heading) == (dims,))
        and m.source != m.target
        for m in measurements
    )
    if shapes_ok:
        covs = np.stack([np.asarray(m.covariance, dtype=np.float64) for m in measurements])
        offsets = [
            np.asarray(v, dtype=np.float64)
            for m in measurements
            for v in (m.offset, m.heading)
            if v is not None
        ]
        finite = bool(np.all(np.isfinite(covs))) and all(np.all(np.isfinite(o)) for o in offsets)
        scale = np.max(np.abs(covs), axis=(1, 2))
        symmetric = bool(
            np.all(np.abs(covs - np.swapaxes(covs, 1, 2)) <= 1e-9 * scale[:, None, None])
        )
        if finite and symmetric:
            try:
                np.linalg.cholesky(covs)
                return int(dims)
            except np.linalg.LinAlgError:
                pass
    for m in measurements:  # something is wrong: name the first culprit
        where = f"{m.source}->{m.target}"
        cov = np.asarray(m.covariance, dtype=np.float64)
        if cov.ndim != 2 or cov.shape[0] != cov.shape[1] or cov.shape[0] not in (1, 2, 3):
            raise ValueError(f"{where}: covariance must be d x d, d in 1..3")
        if cov.shape[0] != dims:
            raise ValueError(f"{where}: {cov.shape[0]}D among {dims}D measurements")
        if m.source == m.target:
            raise ValueError(f"{where}: a measurement of itself")
        if m.offset is not None and (
            np.shape(m.offset) != (dims,) or not np.all(np.isfinite(m.offset))
        ):
            raise ValueError(f"{where}: offset must be {dims} finite numbers")
        if m.heading is not None and (
            np.shape(m.heading) != (dims,) or not np.all(np.isfinite(m.heading))
        ):
            raise ValueError(f"{where}: heading must be {dims} finite numbers")
        if not np.all(np.isfinite(cov)) or not np.allclose(cov, cov.T, rtol=1e-9, atol=0.0):
            raise ValueError(f"{where}: covariance not finite and symmetric")
        try:
            np.linalg.cholesky(cov)
        except np.linalg.LinAlgError as err:
            raise ValueError(f"{where}: covariance not positive definite") from err
    raise AssertionError("unreachable: a batch check failed but no measurement does")


def components(
    measurements: Iterable[RelativeMeasurement], vertices: Iterable[str] = ()
) -> list[list[str]]:
    """Connected components of the undirected measurement graph, each in natural order.

    ``vertices`` adds vertices without measurements (singletons). Components are ordered by
    their first member.
    """
    parent: dict[str, str] = {v: v for v in vertices}

    def find(v: str) -> str:
        parent.setdefault(v, v)
        root = v
        while parent[root] != root:
            root = parent[root]
        while parent[v] != root:
            parent[v], v = root, parent[v]
        return root

    for m in measurements:
        a, b = find(m.source), find(m.target)
        if a != b:
            parent[a] = b
    groups: dict[str, list[str]] = {}
    for v in parent:
        groups.setdefault(find(v), []).append(v)
    out = [natural_sorted(g) for g in groups.values()]
    out.sort(key=lambda g: natural_key(g[0]))
    return out


def _weights(measurements: Sequence[RelativeMeasurement]) -> FloatArray:
    """The information matrices ``R_m^-1``, stacked (M x d x d), exactly symmetric."""
    covs = np.stack([np.asarray(m.covariance, dtype=np.float64) for m in measurements])
    weights = np.linalg.inv(covs)
    return np.asarray(0.5 * (weights + np.swapaxes(weights, 1, 2)), dtype=np.float64)


def heading_sources(
    measurements: Iterable[RelativeMeasurement], within: Iterable[str] | None = None
) -> tuple[str, ...]:
    """The sources with a heading unknown, in natural order (only those in ``within``).

    A source has one when some measurement of it has a nonzero ``heading``.
    """
    allowed = None if within is None else set(within)
    candidates = [
        m
        for m in measurements
        if m.heading is not None and (allowed is None or m.source in allowed)
    ]
    if not candidates:
        return ()
    nonzero = np.any(np.stack([np.asarray(m.heading) for m in candidates]) != 0.0, axis=1)
    found = {m.source for m, live in zip(candidates, nonzero.tolist(), strict=True) if live}
    return tuple(natural_sorted(found))


def _assemble(
    measurements: Sequence[RelativeMeasurement],
    index: Mapping[str, int],
    dims: int,
    weights: FloatArray,
    *,
    dense: bool = False,
    headings: Sequence[str] = (),
) -> tuple[scipy.sparse.csr_matrix | FloatArray, FloatArray]:
    """``H`` (sparse, or a dense array) and ``b`` over ``index``'s vertices (not the anchor).

    With ``headings``, one more unknown per source named there (rows after the positions, in
    that order) with the prior information 1: the augmented system of the compass model
    (:class:`RelativeMeasurement`).
    """
    n = len(index)
    size = n * dims + len(headings)
    # Each measurement is z = B_m x + e with B_m = [-I (source), +I (target), a_m (heading of
    # the source)]: its local block B^T W B and B^T W z, scattered to the global rows. Rows of
    # the anchor and of sources without a heading unknown are -1 (left out).
    count = len(measurements)
    eye = np.eye(dims)
    s_idx = np.array([index.get(m.source, -1) for m in measurements], dtype=np.intp)
    t_idx = np.array([index.get(m.target, -1) for m in measurements], dtype=np.intp)
    offsets = np.stack(
        [
            np.zeros(dims) if m.offset is None else np.asarray(m.offset, dtype=np.float64)
            for m in measurements
        ]
    )
    local = 2 * dims + (1 if headings else 0)
    design = np.zeros((count, dims, local))
    design[:, :, :dims] = -eye
    design[:, :, dims : 2 * dims] = eye
    span = np.arange(dims)
    rows_of = np.full((count, local), -1, dtype=np.intp)
    rows_of[:, :dims] = np.where(s_idx[:, None] >= 0, s_idx[:, None] * dims + span, -1)
    rows_of[:, dims : 2 * dims] = np.where(t_idx[:, None] >= 0, t_idx[:, None] * dims + span, -1)
    if headings:
        h_index = {v: k for k, v in enumerate(headings)}
        which = [
            (k, h_index[m.source], m.heading)
            for k, m in enumerate(measurements)
            if m.heading is not None and m.source in h_index
        ]
        if which:
            at = np.array([k for k, _, _ in which], dtype=np.intp)
            design[at, :, 2 * dims] = np.stack([np.asarray(a, dtype=np.float64) for *_, a in which])
            rows_of[at, 2 * dims] = n * dims + np.array([h for _, h, _ in which], dtype=np.intp)
    wb = np.einsum("mij,mjk->mik", weights, design)  # W B
    blocks = np.einsum("mik,mil->mkl", design, wb)  # B^T W B
    rhs = np.einsum("mik,mi->mk", wb, offsets)  # B^T W z
    valid = rows_of >= 0
    b = np.asarray(
        np.bincount(rows_of[valid], weights=rhs[valid], minlength=size), dtype=np.float64
    )
    keep = valid[:, :, None] & valid[:, None, :]
    flat_rows = np.broadcast_to(rows_of[:, :, None], blocks.shape)[keep]
    flat_cols = np.broadcast_to(rows_of[:, None, :], blocks.shape)[keep]
    data = blocks[keep]
    prior = n * dims + np.arange(len(headings), dtype=np.intp)
    all_rows = np.concatenate([flat_rows, prior])
    all_cols = np.concatenate([flat_cols, prior])
    all_data = np.concatenate([data, np.ones(len(headings))])
    if dense:  # small systems: skip the sparse machinery
        full = np.bincount(all_rows * size + all_cols, weights=all_data, minlength=size * size)
        return np.asarray(full.reshape(size, size), dtype=np.float64), b
    if all_rows.size == 0:
        return scipy.sparse.csr_matrix((size, size)), b
    matrix = scipy.sparse.coo_matrix((all_data, (all_rows, all_cols)), shape=(size, size)).tocsr()
    matrix.sum_duplicates()
    return matrix, b


def information_matrix(
    measurements: Sequence[RelativeMeasurement], anchor: str
) -> tuple[scipy.sparse.csr_matrix, FloatArray, tuple[str, ...]]:
    """``H``, ``b`` and the vertex order of the anchor's component (the anchor left out).

    Vertex ``k`` of the order occupies rows ``k*d .. k*d + d - 1``; with heading unknowns
    (:class:`RelativeMeasurement`), their rows follow (:func:`heading_sources` of the
    component, in that order).
    """
    measurements = list(measurements)
    matrix, b, order, _ = _information(measurements, anchor, _check(measurements))
    assert isinstance(matrix, scipy.sparse.csr_matrix)
    return matrix, b, order


def _information(
    measurements: list[RelativeMeasurement],
    anchor: str,
    dims: int,
    *,
    component: Sequence[str] | None = None,
    dense_limit: int = -1,
) -> tuple[scipy.sparse.csr_matrix | FloatArray, FloatArray, tuple[str, ...], tuple[str, ...]]:
    """:func:`information_matrix` without the checks; dense up to ``dense_limit`` unknowns.

    Also returns the heading unknowns' sources (rows after the positions).
    """
    if not measurements:
        return scipy.sparse.csr_matrix((0, 0)), np.zeros(0), (), ()
    if component is None:
        component = next((c for c in components(measurements) if anchor in c), [anchor])
    order = tuple(v for v in component if v != anchor)
    index = {v: k for k, v in enumerate(order)}
    inside = [m for m in measurements if m.source in index or m.target in index]
    if not inside:
        return scipy.sparse.csr_matrix((0, 0)), np.zeros(0), (), ()
    headings = heading_sources(inside)
    dense = len(order) * dims + len(headings) <= dense_limit
    matrix, b = _assemble(inside, index, dims, _weights(inside), dense=dense, headings=headings)
    return matrix, b, order, headings


def solve(
    measurements: Sequence[RelativeMeasurement],
    anchor: str,
    *,
    covariances: bool = True,
    joint: bool = False,
    dense_limit: int = DENSE_LIMIT,
    check: bool = True,
    component: Sequence[str] | None = None,
) -> Solution:
    """The WLS positions (and marginal covariances) of the anchor's component.

    With heading sensitivities on the measurements (:class:`RelativeMeasurement`), the system
    is augmented with one heading unknown per source and its prior; the positions and their
    covariances are then the position part of the augmented solution -- the marginal, i.e. the
    heading errors integrated out, not fixed.

    ``joint`` also keeps the full covariance (dense; it forces the dense factorisation).
    Raises ``ValueError`` on a malformed measurement (see :class:`RelativeMeasurement`), unless
    ``check=False`` says the caller has validated them (same dimension, finite, positive
    definite, no measurement of itself) -- the per-round path of ``agent.fusion``, which also
    passes the anchor's ``component`` (from :func:`components`) it has already computed.
    """
    measurements = list(measurements)
    given = measurements[0].dims if measurements else 1
    dims = (_check(measurements) or 1) if check else given
    limit = 2**62 if joint else dense_limit
    matrix, b, order, headings = _information(
        measurements, anchor, dims, component=component, dense_limit=limit
    )
    everyone = {v for m in measurements for v in (m.source, m.target)} | {anchor}
    unreached = tuple(natural_sorted(everyone - set(order) - {anchor}))
    positions: dict[str, FloatArray] = {anchor: np.zeros(dims)}
    covs: dict[str, FloatArray] = {anchor: np.zeros((dims, dims))} if covariances else {}
    if not order:
        return Solution(anchor, positions, covs, unreached)
    size = len(order) * dims + len(headings)
    if not scipy.sparse.issparse(matrix):
        factor = scipy.linalg.cho_factor(matrix, lower=True, check_finite=False)
        x = scipy.linalg.cho_solve(factor, b, check_finite=False)
        inverse = (
            scipy.linalg.cho_solve(factor, np.eye(size), check_finite=False)
            if covariances or joint
            else None
        )
    else:
        assert isinstance(matrix, scipy.sparse.csr_matrix)
        lu = scipy.sparse.linalg.splu(matrix.tocsc())
        x = lu.solve(b)
        inverse = None
    for k, v in enumerate(order):
        positions[v] = np.asarray(x[k * dims : (k + 1) * dims], dtype=np.float64)
    if covariances:
        for k, v in enumerate(order):
            sl = slice(k * dims, (k + 1) * dims)
            if inverse is not None:
                block = inverse[sl, sl]
            else:
                rhs = np.zeros((size, dims))
                rhs[sl, :] = np.eye(dims)
                block = lu.solve(rhs)[sl, :]
            covs[v] = np.asarray(0.5 * (block + block.T), dtype=np.float64)
    full = None
    if joint and inverse is not None:
        full = np.asarray(0.5 * (inverse + inverse.T), dtype=np.float64)
    errors = {v: float(x[len(order) * dims + k]) for k, v in enumerate(headings)}
    return Solution(anchor, positions, covs, unreached, order, full, headings, errors)


def crlb(
    measurements: Sequence[RelativeMeasurement],
    anchor: str,
    robots: Iterable[str] | None = None,
) -> dict[str, FloatArray]:
    """The Cramér-Rao bound (``H^-1`` block) of every robot connected to ``anchor``.

    ``robots`` restricts the answer (default: every vertex of the measurements); a robot not
    connected to the anchor has no bound (it is absent: nothing can place it in this frame).
    """
    solution = solve(measurements, anchor, covariances=True)
    wanted = set(solution.covariances) if robots is None else set(robots)
    return {v: c for v, c in solution.covariances.items() if v in wanted}


def team_measurements(
    graph: MonitoringMultigraph,
    covariance_of: EdgeCovariance,
    *,
    dims: int | None = None,
) -> list[RelativeMeasurement]:
    """Every monitoring edge of ``graph`` as a measurement at ground truth.

    The offset is the true ``target - source`` in the compass frame (first ``dims``
    coordinates; default 3 if any pose has a height, else 2) and the covariance is
    ``covariance_of(edge, observer pose, target pose)`` -- for a simulated team the simulator's
    detection covariance turned to north (see the module docstring). Edges whose vertices have
    no pose, or for which ``covariance_of`` returns ``None``, are left out.
    """
    poses = {v.id: v.pose for v in graph.vertices if v.pose is not None}
    if dims is None:
        dims = 3 if any(p.z_m != 0.0 for p in poses.values()) else 2
    out = []
    for edge in graph.edges:
        observer, target = poses.get(edge.source), poses.get(edge.target)
        if observer is None or target is None:
            continue
        covariance = covariance_of(edge, observer, target)
        if covariance is None:
            continue
        offset = np.array(
            [target.x_m - observer.x_m, target.y_m - observer.y_m, target.z_m - observer.z_m]
        )[:dims]
        out.append(
            RelativeMeasurement(
                edge.source,
                edge.target,
                np.asarray(covariance, dtype=np.float64),
                offset,
                edge.config,
            )
        )
    return out


def tree_covariances(
    measurements: Sequence[RelativeMeasurement],
    anchor: str,
    parents: Mapping[str, tuple[str, str]],
) -> dict[str, FloatArray]:
    """What the thesis's hop-by-hop alignment publishes: covariances summed along each chain.

    ``parents`` maps a robot to ``(local anchor, config)``; robot ``i`` uses its measurement of
    its local anchor with that configuration (``source = i``). Robots whose chain misses a
    measurement or does not end at ``anchor`` are left out.
    """
    by_key = {(m.source, m.target, m.config): m for m in measurements}
    dims = _check(list(measurements)) or 1
    out: dict[str, FloatArray] = {anchor: np.zeros((dims, dims))}

    def chain(robot: str, seen: frozenset[str]) -> FloatArray | None:
        if robot in out:
            return out[robot]
        link = parents.get(robot)
        if link is None or robot in seen:
            return None
        m = by_key.get((robot, link[0], link[1]))
        if m is None:
            return None
        above = chain(link[0], seen | {robot})
        if above is None:
            return None
        marginal = np.asarray(m.covariance, dtype=np.float64)
        if m.heading is not None:  # the chain's hop with its compass error (not shared by it)
            marginal = marginal + np.outer(m.heading, m.heading)
        out[robot] = above + marginal
        return out[robot]

    for robot in parents:
        chain(robot, frozenset())
    return out


# -- the fused anchor -------------------------------------------------------------------------


@dataclass(frozen=True)
class FusedCandidate:
    """A candidate anchor's figures under fusion: traces of posterior covariances (m²).

    ``mean`` divides the sum over robots by the team's robot count (the anchor counts 0);
    ``mean`` and ``max`` are ``None`` (infinite) when some robot is not connected to the
    candidate, ``mean_reached`` and ``max_reached`` are taken over those that are.
    """

    reached: int
    mean: float | None
    max: float | None
    mean_reached: float
    max_reached: float


@dataclass(frozen=True)
class FusedAnchor:
    """The fused-mean or fused-max anchor and every candidate's figures."""

    anchor: str
    criterion: FusedCriterion
    candidates: dict[str, FusedCandidate]
    traces: dict[str, float]
    """Per robot connected to :attr:`anchor`: the trace of its posterior covariance (m²)."""
    unreached: tuple[str, ...] = ()


def _component_traces(
    measurements: Sequence[RelativeMeasurement], members: Sequence[str], dims: int
) -> FloatArray:
    """``T[i, v]`` = trace of the covariance of ``p_i - p_v`` over one component's members.

    Grounded at the first member: with ``S = H_g^-1`` (zero rows for the ground),
    ``cov(p_i - p_v) = S_ii + S_vv - S_iv - S_vi`` -- the same for every grounding, since
    relative positions do not depend on which vertex is fixed. Heading unknowns (the compass
    model) are integrated out: only the position block of the augmented inverse is used, and
    the heading errors are not a gauge, so the grounding still does not matter.
    """
    n = len(members)
    if n == 1:
        return np.zeros((1, 1))
    index = {v: k for k, v in enumerate(members[1:])}
    inside = [m for m in measurements if m.source in index or m.target in index]
    headings = heading_sources(inside)
    matrix, _ = _assemble(inside, index, dims, _weights(inside), dense=True, headings=headings)
    size = (n - 1) * dims
    factor = scipy.linalg.cho_factor(matrix, lower=True, check_finite=False)
    inverse = scipy.linalg.cho_solve(factor, np.eye(size + len(headings)), check_finite=False)
    blocks = inverse[:size, :size].reshape(n - 1, dims, n - 1, dims)
    cross = np.zeros((n, n))
    cross[1:, 1:] = np.einsum("ikjk->ij", blocks)
    own = np.diag(cross).copy()
    traces = own[:, None] + own[None, :] - cross - cross.T
    return np.asarray(np.maximum(traces, 0.0), dtype=np.float64)


def _tie_limit(value: float) -> float:
    return value + TIE_RTOL * abs(value) + 1e-15


def fused_anchor(
    measurements: Sequence[RelativeMeasurement],
    robots: Sequence[str],
    *,
    criterion: FusedCriterion = "mean",
    candidates: Iterable[str] | None = None,
) -> FusedAnchor:
    """The anchor minimising the mean (or max) posterior-covariance trace over the robots.

    Exact: every candidate's figures come from one inverse of its component's grounded
    information matrix (:func:`_component_traces`), ``O((K d)^3)`` per component -- for small
    teams (a few hundred robots). Candidates default to every vertex (robots and landmarks, thesis
    6.1); landmarks are never summed. The rules of ``coordinator.anchor`` apply: the candidates
    connected to the most robots compete; then the criterion within a relative ``TIE_RTOL``,
    then the other criterion, then natural id order.
    """
    if criterion not in ("mean", "max"):
        raise ValueError(f"criterion must be 'mean' or 'max', got {criterion!r}")
    measurements = list(measurements)
    dims = _check(measurements) or 1
    robot_set = set(robots)
    if not robot_set:
        raise ValueError("no robots")
    vertices = set(robot_set) | {v for m in measurements for v in (m.source, m.target)}
    pool = vertices if candidates is None else set(candidates)
    if not pool:
        raise ValueError("no candidates")
    unknown = pool - vertices
    if unknown:
        raise ValueError(f"candidates without measurements or robot: {natural_sorted(unknown)}")
    count = len(robot_set)
    figures: dict[str, FusedCandidate] = {}
    per_robot: dict[str, dict[str, float]] = {}
    for members in components(measurements, vertices):
        wanted = [v for v in members if v in pool]
        if not wanted:
            continue
        traces = _component_traces(measurements, members, dims)
        rows = [k for k, v in enumerate(members) if v in robot_set]
        for v in wanted:
            col = members.index(v)
            values = traces[rows, col] if rows else np.zeros(0)
            reached = len(rows)
            total = float(values.sum())
            largest = float(values.max()) if reached else 0.0
            everyone = reached == count
            figures[v] = FusedCandidate(
                reached=reached,
                mean=total / count if everyone else None,
                max=largest if everyone else None,
                mean_reached=total / reached if reached else 0.0,
                max_reached=largest,
            )
            per_robot[v] = {members[k]: float(traces[k, col]) for k in rows}
    best_reach = max(f.reached for f in figures.values())
    tied = [v for v, f in figures.items() if f.reached == best_reach]

    def key(v: str) -> tuple[float, float]:
        f = figures[v]
        mean, worst = f.mean_reached, f.max_reached
        return (mean, worst) if criterion == "mean" else (worst, mean)

    first = _tie_limit(min(key(v)[0] for v in tied))
    tied = [v for v in tied if key(v)[0] <= first]
    second = _tie_limit(min(key(v)[1] for v in tied))
    winner = min((v for v in tied if key(v)[1] <= second), key=natural_key)
    unreached = tuple(natural_sorted(robot_set - set(per_robot[winner])))
    return FusedAnchor(winner, criterion, figures, per_robot[winner], unreached)


@dataclass(frozen=True)
class AnchorComparison:
    """The fused anchor against the path-sum anchor of a control graph."""

    fused: str
    path_sum: str
    criterion: FusedCriterion
    fused_value: float | None
    """The fused criterion (m²) at the fused anchor (``None``: infinite)."""
    path_sum_value: float | None
    """The fused criterion at the path-sum anchor."""

    @property
    def differs(self) -> bool:
        """Whether the two choices are different vertices."""
        return self.fused != self.path_sum

    @property
    def tied(self) -> bool:
        """Whether both anchors have the same fused criterion (the tie rules chose)."""
        a, b = self.fused_value, self.path_sum_value
        if a is None or b is None:
            return a is None and b is None
        return abs(a - b) <= TIE_RTOL * max(abs(a), abs(b)) + 1e-15

    def describe(self) -> str | None:
        """A sentence for reports when the anchors differ, else ``None``."""
        if not self.differs:
            return None

        def show(value: float | None) -> str:
            return "inf" if value is None else f"{math.sqrt(value) * 1000:.1f} mm"

        text = (
            f"fused-{self.criterion} anchor {self.fused} differs from the path-sum anchor "
            f"{self.path_sum}: RMS {show(self.fused_value)} vs {show(self.path_sum_value)} "
            "under fusion"
        )
        if self.tied:
            text += " (tied: the other criterion, then the id, decided)"
        return text


def compare_with_path_sum(fused: FusedAnchor, control: ControlGraph) -> AnchorComparison:
    """Compare :func:`fused_anchor`'s choice with the control graph's (primary frame) anchor."""

    def value(v: str) -> float | None:
        f = fused.candidates.get(v)
        if f is None:
            return None
        return f.mean if fused.criterion == "mean" else f.max

    return AnchorComparison(
        fused=fused.anchor,
        path_sum=control.anchor,
        criterion=fused.criterion,
        fused_value=value(fused.anchor),
        path_sum_value=value(control.anchor),
    )


# -- the live coordinator's fused anchor --------------------------------------------------------


@dataclass(frozen=True)
class FusedSelection:
    """What :func:`fused_control_graph` chose and what the path-sum rule would have."""

    control_graph: ControlGraph
    fused: FusedAnchor | None
    path_sum_anchor: str
    note: str | None
    """Why the path-sum anchor was kept, if it was."""

    @property
    def differs(self) -> bool:
        """Whether the fused anchor is not the thesis's path-sum choice."""
        return self.control_graph.anchor != self.path_sum_anchor


def fused_control_graph(
    graph: FoldedGraph,
    criterion: FusedCriterionName,
    *,
    objective: Objective | None = None,
    strategy: AnchorStrategy = "optimal",
    **options: object,
) -> FusedSelection:
    """The control graph whose anchor minimises the mean (max) posterior variance under fusion.

    The coordinator knows each edge's folded error ``w`` (metres, the expected error magnitude)
    but not its direction, so each edge is taken as an isotropic measurement of variance
    ``w^2`` (per coordinate: the argmin does not depend on the dimension) -- the fused anchor is
    exact for that model (:func:`fused_anchor`), not for the anisotropic detection covariances
    (``ctrlgraph sim --compare estimators`` reports the anchor of those). The tree is then the
    path-sum rule's shortest-path tree from that anchor, the bootstrap and fallback of fused
    agents. The path-sum anchor is kept when the fused one's tree would reach fewer robots (the
    tree needs robots *sensing* their parents, fusion does not), with the objective not an
    accumulating error, or with the ``min-id`` strategy.
    """
    base: FusedCriterion = "mean" if criterion == "fused-mean" else "max"
    objective = objective or Objective()
    path_sum = control_graph_from_folded(
        graph,
        objective=objective,
        criterion=base,
        strategy=strategy,
        **options,  # type: ignore[arg-type]
    )
    if strategy != "optimal" or objective.kind != "error" or not objective.accumulating:
        note = "the fused criterion needs the error objective and the optimal strategy"
        return FusedSelection(path_sum, None, path_sum.anchor, note)
    measurements = [
        RelativeMeasurement(
            graph.ids[int(d)],
            graph.ids[int(s)],
            np.array([[max(float(w), 1e-6) ** 2]]),
            None,
            graph.config[k],
        )
        for k, (s, d, w) in enumerate(zip(graph.src, graph.dst, graph.weight, strict=True))
    ]
    robots = [v for v, r in zip(graph.ids, graph.is_robot.tolist(), strict=True) if r]
    if not measurements:
        return FusedSelection(path_sum, None, path_sum.anchor, "no edges")
    fused = fused_anchor(measurements, robots, criterion=base)
    if fused.anchor == path_sum.anchor:
        return FusedSelection(path_sum, fused, path_sum.anchor, None)
    chosen = control_graph_from_folded(
        graph,
        objective=objective,
        criterion=base,
        strategy=strategy,
        anchor=fused.anchor,
        **options,  # type: ignore[arg-type]
    )
    if len(chosen.frames[0].members) < len(path_sum.frames[0].members):
        note = f"the tree of fused anchor {fused.anchor} reaches fewer robots"
        return FusedSelection(path_sum, fused, path_sum.anchor, note)
    return FusedSelection(chosen, fused, path_sum.anchor, None)
