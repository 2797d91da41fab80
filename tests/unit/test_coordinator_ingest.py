"""The coordinator's incremental structure check is the whole-team one (issue 11, ingest).

Each edges message updates only its sender's valid pairs; after any sequence of events the
kept pairs and the "changed since the last recomputation" answer must be exactly what a
rebuild over every edge of the team gives.
"""

from __future__ import annotations

from typing import Any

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
from protocol.distributions import Constant
from protocol.messages import EdgeReport, Edges

POOL = ("1", "2", "3", "4", "5")
ME = "1"


def _edges(robot: str, seq: int, targets: list[tuple[str, str, float]]) -> Edges:
    seen: dict[tuple[str, str], EdgeReport] = {}
    for target, config, weight in targets:
        if target != robot:
            landmark = target.startswith("L")
            seen[(target, config)] = EdgeReport(
                target,
                config,
                {"range": Constant(weight)},
                target_kind="landmark" if landmark else "robot",
            )
    return Edges(robot=robot, stamp=float(seq), seq=seq, edges=tuple(seen.values()))


def _triples(core: CoordinatorCore) -> frozenset[tuple[str, str, str]]:
    return frozenset((r, t, c) for r, t, c, _, _ in core._valid_edges())


_SAME: tuple[list[tuple[str, str, float]], ...] = (
    [],
    [("2", "cam", 0.01), ("3", "cam", 0.02)],
    [("2", "cam", 0.02), ("3", "cam", 0.02)],  # a weight moved: the same structure
    [("1", "cam", 0.01), ("L1", "lidar", 0.5)],
)
_events = st.lists(
    st.one_of(
        st.tuples(
            st.just("edges"),
            st.sampled_from(POOL),
            st.integers(0, 3),
            st.one_of(
                st.sampled_from(_SAME),  # heartbeats and changes back to what was held
                st.lists(
                    st.tuples(
                        st.sampled_from((*POOL, "L1", "9")),
                        st.sampled_from(("cam", "lidar")),
                        st.sampled_from((0.01, 0.02, 0.5)),
                    ),
                    max_size=4,
                ),
            ),
        ),
        st.tuples(st.just("robots"), st.frozensets(st.sampled_from(POOL))),
        st.tuples(st.just("tick")),
    ),
    max_size=25,
)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    events=_events,
    steps=st.lists(st.sampled_from((0.001, 0.3)), min_size=25, max_size=25),
    grace=st.sampled_from((0.0, 1.0)),
)
def test_incremental_structure_matches_a_whole_team_rebuild(
    events: list[tuple[Any, ...]], steps: list[float], grace: float
) -> None:
    core = CoordinatorCore(
        CoordinatorConfig(team="t", candidate_id=ME, debounce_s=0.01, join_grace_s=grace)
    )
    now = 0.0
    core.handle(CoordinatorsChanged(frozenset({ME}), now))
    core.handle(RobotsChanged(frozenset(POOL), now))
    core.handle(StartupDone(now))
    snapshot: tuple[frozenset[str], frozenset[tuple[str, str, str]]] | None = None
    seen = core._structure
    for event, step in zip(events, steps, strict=False):
        now += step  # within the debounce, or past it
        if event[0] == "edges":
            core.handle(EdgesReceived(_edges(event[1], event[2], event[3]), now))
        elif event[0] == "robots":
            core.handle(RobotsChanged(event[1], now))
        else:
            core.handle(Tick(now))
        if core._structure is not seen:  # a recomputation ran (at the end of the event)
            seen = core._structure
            snapshot = (core._members, _triples(core))
        if core._pairs_members is not core._members:
            continue  # a rebuild is due at the next check, which makes it first
        expected = {
            r: frozenset((t, c) for rr, t, c in _triples(core) if rr == r) for r in core._members
        }
        assert core._pairs_of == {r: p for r, p in expected.items() if p}
        if snapshot is not None and core._structure is not None:
            changed = snapshot[0] != core._members or snapshot[1] != _triples(core)
            assert core._structure_changed() == changed


def test_a_change_and_its_revert_within_the_debounce_leave_the_structure_unchanged() -> None:
    config = CoordinatorConfig(team="t", candidate_id=ME, debounce_s=0.01, join_grace_s=0.0)
    core = CoordinatorCore(config)
    core.handle(CoordinatorsChanged(frozenset({ME}), 0.0))
    core.handle(RobotsChanged(frozenset(POOL), 0.0))
    core.handle(StartupDone(0.0))
    held = [("2", "cam", 0.01), ("3", "cam", 0.02)]
    core.handle(EdgesReceived(_edges("2", 0, held), 0.0))
    core.handle(Tick(0.5))
    recomputations = core.recomputations
    assert not core._structure_changed()
    core.handle(EdgesReceived(_edges("2", 0, []), 0.501))  # robot 2 lost sight of 2 and 3...
    assert core._structure_changed()
    core.handle(EdgesReceived(_edges("2", 0, held), 0.502))  # ...and sees them again
    assert not core._structure_changed()
    core.handle(EdgesReceived(_edges("2", 0, [("2", "cam", 0.02), ("3", "cam", 0.03)]), 0.503))
    assert not core._structure_changed()  # weights moved (less than the drift): same structure
    assert core.recomputations == recomputations
