from __future__ import annotations

import json
from pathlib import Path

import pytest

from coordinator.teamfile import TeamFileError, load_team_file, parse_team

ROBOT = {"id": "1", "pose": [0, 0, 0], "type": "kinect"}
EDGE = {
    "from": "1",
    "to": "2",
    "config": "kinect_rgbd",
    "error": {"range": {"dist": "normal", "mean": 0.03, "std": 0.01}},
}


def team_with(**changes: object) -> dict[str, object]:
    data: dict[str, object] = {
        "team": "demo",
        "robots": [dict(ROBOT), {"id": "2", "pose": [1, 0, 3.14], "type": "kinect"}],
        "edges": [json.loads(json.dumps(EDGE))],
    }
    data.update(changes)
    return data


@pytest.mark.parametrize(
    ("data", "fragment"),
    [
        (
            team_with(robots=[ROBOT, ROBOT]),
            "robots[1] (id '1'): duplicate id (already used by robots[0])",
        ),
        (
            team_with(robots=[{"id": "a/b"}]),
            "robots[0].id: id 'a/b' is not a valid Zenoh key chunk",
        ),
        (team_with(robots=[{"id": "1", "pose": [0, 0]}]), "robots[0] (id '1'): pose must be"),
        (team_with(robots=[{"id": "1", "pose": [0, "x", 0]}]), "pose[1] must be a finite number"),
        (team_with(robots=[{"id": "1", "type": "typeX"}]), "unknown robot type 'typeX'"),
        (team_with(robots=[{"id": "1", "colour": "red"}]), "robots[0]: unknown field 'colour'"),
        (team_with(robots=[{"pose": [0, 0, 0]}]), "robots[0]: missing field 'id'"),
        (team_with(robots=[]), "at least one robot"),
        (team_with(team="bad team"), "team: team 'bad team' is not a valid Zenoh key chunk"),
        (
            team_with(edges=[{**EDGE, "to": "9"}]),
            "edges[0] (1->9 kinect_rgbd): to: unknown robot or landmark '9'",
        ),
        (
            team_with(
                edges=[{**EDGE, "error": {"range": {"dist": "normal", "mean": 0.03, "std": -0.1}}}]
            ),
            "edges[0] (1->2 kinect_rgbd): error.range: std must be >= 0, got -0.1",
        ),
        (
            team_with(edges=[{**EDGE, "error": {"range": {"dist": "weibull"}}}]),
            "edges[0] (1->2 kinect_rgbd): error.range: dist: unknown distribution 'weibull'",
        ),
        (
            team_with(edges=[{**EDGE, "error": {}}]),
            "edges[0] (1->2 kinect_rgbd): error: needs at least one",
        ),
        (team_with(edges=[EDGE, EDGE]), "edges[1] (1->2 kinect_rgbd): duplicate of edges[0]"),
        (team_with(edges=[{**EDGE, "from": "2", "to": "2"}]), "does not monitor itself"),
        (
            team_with(landmarks=[{"id": "L"}], edges=[{**EDGE, "from": "L"}]),
            "from: landmark 'L' cannot sense",
        ),
        (
            team_with(edges=[{k: v for k, v in EDGE.items() if k != "config"}]),
            "edges[0]: missing field 'config'",
        ),
        (team_with(colour="red"), "team file: unknown field 'colour'"),
        (team_with(robot_types={"t": ["laser9000"]}), "robot_types.t: unknown sensor 'laser9000'"),
        ([], "one object at the top level"),
    ],
)
def test_bad_team_files_name_the_offending_entry_and_field(data: object, fragment: str) -> None:
    with pytest.raises(TeamFileError) as info:
        parse_team(data)
    assert fragment in str(info.value)


def test_integer_ids_are_accepted_as_text() -> None:
    team = parse_team({"robots": [{"id": 1}, {"id": 2}], "edges": [{**EDGE, "from": 1, "to": 2}]})
    assert [v.id for v in team.graph.vertices] == ["1", "2"]


def test_edges_are_derived_from_poses_when_omitted(example) -> None:
    team = example.team("line3")
    assert not team.explicit_edges
    assert {(e.source, e.target, e.config) for e in team.graph.edges} == {
        ("1", "2", "kinect_rgbd"),
        ("2", "1", "kinect_rgbd"),
        ("3", "2", "kinect_rgbd"),
    }


def test_toml_team_files_load(tmp_path: Path) -> None:
    path = tmp_path / "team.toml"
    path.write_text(
        'team = "t"\n[[robots]]\nid = "1"\npose = [0.0, 0.0, 0.0]\ntype = "kinect"\n'
        '[[robots]]\nid = "2"\npose = [1.0, 0.0, 3.14159]\ntype = "kinect"\n'
    )
    team = load_team_file(path)
    assert {(e.source, e.target) for e in team.graph.edges} == {("1", "2"), ("2", "1")}


def test_unreadable_and_invalid_files_are_reported(tmp_path: Path) -> None:
    with pytest.raises(TeamFileError, match="cannot read"):
        load_team_file(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(TeamFileError, match="not valid json"):
        load_team_file(bad)
