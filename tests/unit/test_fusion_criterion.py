"""``--criterion fused-mean|fused-max`` in the live coordinator (docs/fusion.md)."""

from __future__ import annotations

import pytest

from coordinator.core import (
    CoordinatorConfig,
    CoordinatorCore,
    CoordinatorsChanged,
    EdgesReceived,
    RobotsChanged,
    StartupDone,
    Tick,
)
from ctrlgraph.cli import build_parser
from ctrlgraph.runtime.options import coordinator_argv, coordinator_config
from protocol.commands import LogLine
from protocol.distributions import Constant
from protocol.messages import EdgeReport, Edges

# The chain 1 -2- 2 -1- 3 -1- 4 -1- 5 -1- 6, both directions: path-sum max picks 3, fused-max 2.
CHAIN = {("1", "2"): 2.0, ("2", "3"): 1.0, ("3", "4"): 1.0, ("4", "5"): 1.0, ("5", "6"): 1.0}


def run(criterion: str) -> tuple[str | None, list[str]]:
    core = CoordinatorCore(CoordinatorConfig(team="t", candidate_id="c", criterion=criterion))  # type: ignore[arg-type]
    core.handle(CoordinatorsChanged(frozenset({"c"}), 0.0))
    core.handle(StartupDone(0.0))
    core.handle(Tick(0.5))
    out = core.handle(RobotsChanged(frozenset({"1", "2", "3", "4", "5", "6"}), 1.0))
    targets: dict[str, dict[str, float]] = {}
    for (a, b), w in CHAIN.items():
        targets.setdefault(a, {})[b] = w
        targets.setdefault(b, {})[a] = w
    for robot, seen in targets.items():
        reports = tuple(
            EdgeReport(t, "cam", {"range": Constant(w)}, {"power_a": Constant(1.0)})
            for t, w in sorted(seen.items())
        )
        out += core.handle(EdgesReceived(Edges(robot, 1.0, 1, reports), 1.0))
    for k in range(1, 40):
        out += core.handle(Tick(1.0 + 0.1 * k))
    anchor = core.current.anchor if core.current is not None else None
    return anchor, [c.text for c in out if isinstance(c, LogLine)]


def test_the_live_coordinator_announces_the_fused_anchor_and_says_where_it_differs() -> None:
    assert run("max")[0] == "3"
    anchor, lines = run("fused-max")
    assert anchor == "2"
    assert "fused-max anchor 2 (the path-sum anchor: 3)" in lines
    anchor, lines = run("fused-mean")
    assert anchor == run("mean")[0]  # on a tree the mean anchors agree
    assert [x for x in lines if x.startswith("fused-mean anchor") and "path-sum" not in x]


@pytest.mark.parametrize("criterion", ["fused-mean", "fused-max"])
def test_the_fused_criterion_reaches_every_agent_and_is_not_offered_to_select(
    criterion: str,
) -> None:
    args = build_parser().parse_args(
        ["agent", "--team", "t", "--id", "1", "--criterion", criterion]
    )
    config = coordinator_config(args, team="t", candidate_id="1")
    assert config.criterion == criterion
    child = build_parser().parse_args(
        ["agent", "--team", "t", "--id", "1", *coordinator_argv(config)]
    )
    assert coordinator_config(child, team="t", candidate_id="1") == config
    with pytest.raises(SystemExit):
        build_parser().parse_args(["select", "team.json", "--criterion", criterion])


def test_up_passes_the_estimator_flags_to_every_agent() -> None:
    from coordinator.examples import DIRECTORY
    from coordinator.teamfile import load_team_file
    from ctrlgraph.cli.team import plan_up
    from ctrlgraph.runtime.options import estimator_settings

    team_file = str(DIRECTORY / "zigzag6.json")
    args = build_parser().parse_args(
        ["up", team_file, "--estimator", "fused", "--correct-bias", "--gate", "0.999"]
    )
    plan = plan_up(args, load_team_file(team_file), seed_endpoint="tcp/127.0.0.1:7000")
    agents = [command for label, command in plan.commands if label != "world"]
    assert len(agents) == 6
    for command in agents:
        at = command.index("agent")
        child = build_parser().parse_args(list(command[at:]))
        assert estimator_settings(child) == {
            "estimator": "fused",
            "correct_bias": True,
            "gate_probability": 0.999,
        }
