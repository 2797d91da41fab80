"""The shortcuts the coordinator takes on every edges heartbeat give the general rule's values."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coordinator.folding import Objective, edge_weights
from coordinator.graph import MonitoringEdge
from coordinator.risk import RiskPolicy
from protocol.distributions import Constant, Distribution, Normal, Uniform, sum_mean

means = st.floats(-1e3, 1e3)
distributions = st.one_of(
    st.builds(Constant, means),
    st.builds(Normal, means, st.floats(0.0, 10.0)),
    st.tuples(means, st.floats(0.0, 10.0)).map(lambda p: Uniform(p[0], p[0] + p[1])),
)


@pytest.mark.parametrize("names", [["a", "b", "c"], ["c", "a", "b"], ["b"], []])
def test_edge_maps_are_read_only_and_ordered_by_name(names: list[str]) -> None:
    error: dict[str, Distribution] = {name: Constant(1.0) for name in names}
    edge = MonitoringEdge("1", "2", "c", error, error)
    assert list(edge.error) == sorted(names) == list(edge.cost)
    with pytest.raises(TypeError):
        edge.error["z"] = Constant(0.0)  # type: ignore[index]
    error["z"] = Constant(0.0)  # a copy: the caller's map does not leak in
    assert "z" not in edge.error


@settings(max_examples=200, derandomize=True, deadline=None)
@given(st.dictionaries(st.text(min_size=1, max_size=5), distributions, min_size=1, max_size=6))
def test_neutral_error_weight_is_sum_mean(error: dict[str, Distribution]) -> None:
    edge = MonitoringEdge("1", "2", "c", error)
    weight, tiebreak = edge_weights(edge, Objective("error"), RiskPolicy("neutral"))
    expected = sum_mean(list(edge.error.values()))
    assert weight == expected or (math.isnan(weight) and math.isnan(expected))
    assert tiebreak == 0.0
