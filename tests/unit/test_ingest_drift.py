"""The coordinator's inline drift check decides as the general rule does (issue 11, ingest).

``CoordinatorCore._sender_drifted`` folds a heartbeat's reports inline when the rule is the
neutral sum of error means; two cores fed the same random events, one of them held to the
general rule (``MonitoringEdge`` + ``edge_weights`` + ``_drifted``), must mark and recompute at
the same moments and announce the same graphs; and after every event each robot's inline
verdict is the general one.
"""

from __future__ import annotations

from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from coordinator.core import (
    CoordinatorConfig,
    CoordinatorCore,
    CoordinatorsChanged,
    EdgesReceived,
    RobotsChanged,
    StartupDone,
    Tick,
)
from coordinator.folding import Bound, Objective
from coordinator.risk import RiskPolicy
from protocol.distributions import Constant, Distribution, Empirical, Normal, Uniform
from protocol.messages import EdgeReport, Edges

POOL = ("1", "2", "3", "4")
ME = "1"

# A component's mean around a base: the drift threshold is crossed or not, exactly at it too.
_means = st.sampled_from(
    (0.0, 0.01, 0.0119, 0.012, 0.01201, 0.0121, 0.008, 0.00799, 0.02, 0.5, -0.01, 1e-12)
)


@st.composite
def _component(draw: st.DrawFn) -> Distribution:
    mean = draw(_means)
    kind = draw(st.sampled_from(("normal", "constant", "uniform", "empirical")))
    if kind == "normal":
        return Normal(mean, 0.003)
    if kind == "constant":
        return Constant(mean)
    if kind == "uniform":
        return Uniform(mean - 0.001, mean + 0.001)
    return Empirical((mean, mean + 0.002, mean - 0.002))


_reports = st.lists(
    st.tuples(
        st.sampled_from((*POOL, "L1", "9")),
        st.sampled_from(("cam", "lidar")),
        st.dictionaries(st.sampled_from(("range", "bearing", "z")), _component(), min_size=1),
        st.sampled_from(({}, {"latency_ms": Constant(30.0)})),
    ),
    max_size=4,
)
_events = st.lists(
    st.one_of(
        st.tuples(st.just("edges"), st.sampled_from(POOL), st.integers(0, 3), _reports),
        st.tuples(st.just("robots"), st.frozensets(st.sampled_from(POOL))),
        st.tuples(st.just("tick")),
    ),
    max_size=30,
)
_configs = st.builds(
    lambda objective, policy, bounds, threshold: CoordinatorConfig(
        team="t",
        candidate_id=ME,
        objective=Objective.parse(objective),
        policy=RiskPolicy.parse(policy),
        bounds=bounds,
        drift_threshold=threshold,
        debounce_s=0.01,
        join_grace_s=0.0,
    ),
    st.sampled_from(("error", "hops", "cost:latency_ms")),
    st.sampled_from(("neutral", "neutral", "averse")),
    st.sampled_from(((), (), (Bound.parse("error:0.03"),))),
    st.sampled_from((0.2, 0.0, 1.0, 0.19)),
)


def _edges(robot: str, seq: int, reports: list[tuple[Any, ...]]) -> Edges:
    seen: dict[tuple[str, str], EdgeReport] = {}
    for target, config, error, cost in reports:
        if target != robot:
            kind = "landmark" if target.startswith("L") else "robot"
            seen[(target, config)] = EdgeReport(target, config, error, cost, target_kind=kind)
    return Edges(robot=robot, stamp=float(seq), seq=seq, edges=tuple(seen.values()))


def _start(config: CoordinatorConfig, *, inline: bool) -> CoordinatorCore:
    core = CoordinatorCore(config)
    core._inline_fold = inline and core._inline_fold
    core.handle(CoordinatorsChanged(frozenset({ME}), 0.0))
    core.handle(RobotsChanged(frozenset(POOL), 0.0))
    core.handle(StartupDone(0.0))
    return core


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    config=_configs,
    events=_events,
    steps=st.lists(st.sampled_from((0.001, 0.3)), min_size=30, max_size=30),
)
def test_inline_drift_check_makes_the_general_rules_decisions(
    config: CoordinatorConfig, events: list[tuple[Any, ...]], steps: list[float]
) -> None:
    inline, general = _start(config, inline=True), _start(config, inline=False)
    assert not general._inline_fold
    now = 0.0
    for event, step in zip(events, steps, strict=False):
        now += step
        if event[0] == "edges":
            happening: Any = EdgesReceived(_edges(event[1], event[2], event[3]), now)
        elif event[0] == "robots":
            happening = RobotsChanged(event[1], now)
        else:
            happening = Tick(now)
        assert inline.handle(happening) == general.handle(happening)
        assert inline._dirty_since == general._dirty_since
        assert inline.recomputations == general.recomputations
        assert inline.current == general.current
        for robot in POOL:
            assert inline._sender_drifted(robot) == inline._drifted(inline._current_weights(robot))


def test_the_default_configuration_takes_the_inline_fold() -> None:
    assert CoordinatorCore(CoordinatorConfig(team="t", candidate_id=ME))._inline_fold
    bounded = CoordinatorConfig(team="t", candidate_id=ME, bounds=(Bound.parse("error:1"),))
    assert not CoordinatorCore(bounded)._inline_fold


@pytest.mark.parametrize("objective", ["error", "hops"])
@pytest.mark.parametrize(
    ("mean", "drifts"), [(0.012, False), (0.01201, True), (0.008, False), (0.00799, True)]
)
def test_a_weight_moving_past_the_threshold_marks_a_recomputation_inline(
    objective: str, mean: float, drifts: bool
) -> None:
    config = CoordinatorConfig(
        team="t", candidate_id=ME, objective=Objective.parse(objective), join_grace_s=0.0
    )
    for inline in (True, False):
        core = _start(config, inline=inline)
        for robot in POOL:
            reports = [("1", "cam", {"r": Constant(0.01)}, {})]
            core.handle(EdgesReceived(_edges(robot, 0, reports), 0.0))
        core.handle(Tick(1.0))
        assert core.current is not None and core._dirty_since is None
        recomputations = core.recomputations
        # 20 % (0.012 or 0.008) is not past the threshold; 20.1 % is.
        reports = [("1", "cam", {"r": Constant(mean)}, {})]
        core.handle(EdgesReceived(_edges("2", 1, reports), 1.1))
        assert (core._dirty_since == 1.1) is drifts
        core.handle(Tick(1.5))
        assert core.recomputations == recomputations + drifts
