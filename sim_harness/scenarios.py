"""Built-in scenarios named after the thesis's experiments, and user scenarios from files.

A scenario is a team file (``docs/team-file.md``) plus, optionally, ``motion``
(:mod:`sim_harness.motion`) and ``sim`` settings: ``duration_s`` (default trial length in
simulated seconds), ``focus`` (the robots the thesis reports on), ``dims`` and ``perception``
(gross marker-detection failures, :class:`sim_harness.world.GrossFailures`).
``ctrlgraph sim --dump NAME`` prints a built-in one as a starting point for your own.

- ``line3`` (5.2, Fig. 4b): three standing robots; optimal anchor 2 instead of 1.
- ``zigzag6`` (5.2, Fig. 4a): six standing robots; robot 6 three hops from the anchor, not five.
- ``center4-moving`` (5.3, Fig. 8a): four robots moving forward in formation; anchor 2 (centre)
  instead of 1 (front).
- ``overtake4`` (5.4, Fig. 11-12): robot 4, three times faster, overtakes; its local anchor moves
  3 -> 2 -> 1, it is blind for a while, then it is the global anchor.
- ``uav-ugv`` (5.5, Fig. 13): a UAV circling a UGV, 3D; the error depends on the viewing angle.
- ``type1-9-line`` (6.2, Fig. 14): nine type 1 robots in a line; fewest hops.
- ``hetero9-line`` (6.2, Fig. 15): nine robots of types 2 and 3 in a line.
- ``type1-7-square`` (6.2, Fig. 16): seven type 1 robots in a square; fewest hops.
- ``hetero7-square`` (6.2, Fig. 17): seven robots of types 2 and 3 in a square; only the upper
  left and upper centre robots can be global anchors, and hops and power pick different ones.
- ``type1-11`` (6.2, Fig. 18): eleven type 1 robots; mean and max criteria pick different
  anchors.

Beyond the thesis, for the fused estimator (docs/fusion.md), where robots sense several
neighbours:

- ``grid3x3``: nine type 1 robots on a 1 m grid, each facing the centre (the centre robot faces
  east).
- ``random20``: twenty type 1 robots placed at random (seeded, at least 0.6 m apart) in a
  6 m x 6 m square with random headings.
"""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from coordinator import examples
from coordinator.sensors import DEFAULT_ROBOT_TYPES, SENSORS
from coordinator.teamfile import Team, TeamFileError, load_team_file, parse_team
from sim_harness.motion import MotionError, ScenarioMotion, parse_motion
from sim_harness.world import GrossFailures, PerceptionError, perception_settings

__all__ = [
    "BUILTIN",
    "DEFAULT_DURATION_S",
    "Scenario",
    "ScenarioError",
    "load_scenario",
    "scenario_data",
    "with_gross_failures",
]

EXAMPLES = examples.DIRECTORY
DEFAULT_DURATION_S = 60.0


class ScenarioError(ValueError):
    """A scenario name or file is not usable."""


@dataclass(frozen=True)
class Scenario:
    """A team, how it moves, and how long a trial lasts."""

    name: str
    team: Team
    motion: ScenarioMotion
    duration_s: float
    focus: tuple[str, ...]
    dims: int | None
    data: Mapping[str, Any]


def _example(name: str) -> dict[str, Any]:
    return dict(json.loads((EXAMPLES / f"{name}.json").read_text()))


def _face(a: tuple[float, float], b: tuple[float, float]) -> float:
    return round(math.atan2(b[1] - a[1], b[0] - a[0]), 6)


def _center4_moving() -> dict[str, Any]:
    data = _example("center4")
    data["team"] = "center4-moving"
    data["description"] = (
        "Thesis 5.3, Figure 8a: the four-robot formation moving forward at 0.1 m/s. Robot 1 "
        "(front) leads, yet robot 2 (centre) is the better anchor for robots 3 and 4."
    )
    data["motion"] = {"formation": {"velocity": [0.0, 0.1]}}
    data["sim"] = {"duration_s": 60, "focus": ["3", "4"]}
    return data


def _overtake4() -> dict[str, Any]:
    # Section 5's robots are Lizi robots with a Kinect only (57 degrees, 1.5 m): robot 4 loses
    # sight of everyone once it has passed robot 1, until it is far enough ahead to enter robot
    # 1's field of view -- the blind phase of Figure 12. Robots 1-3 are 0.6 m apart (the
    # Kinect's most accurate distance, so the primary frame stays with robot 1 while robot 4 is
    # blind); robot 4 starts 1.4 m behind robot 3, overtakes 0.3 m to the side at three times
    # the column's speed and, once ahead, keeps the column's speed.
    robots = [
        {"id": str(k), "pose": [round(0.6 * (4 - k), 6), 0.0, 0.0], "type": "kinect"}
        for k in range(1, 4)
    ]
    robots.append({"id": "4", "pose": [-0.8, 0.0, 0.0], "type": "kinect"})
    return {
        "team": "overtake4",
        "description": (
            "Thesis 5.4, Figures 11-12: Kinect robots 1-3 drive forward in a column at 0.015 "
            "m/s; robot 4, three times faster, pulls out, overtakes them and cuts in ahead of "
            "robot 1. Its local anchor moves 3 -> 2 -> 1 (until about 70 s), then it sees "
            "nobody and nobody sees it (blind, its own frame), until it enters robot 1's field "
            "of view (about 107 s) and becomes the global anchor."
        ),
        "robots": robots,
        "motion": {
            "formation": {"velocity": [0.015, 0.0]},
            "robots": {
                "4": {
                    "path": [[-0.8, 0.0], [0.7, 0.3], [4.465, 0.3], [5.065, 0.0], [8.0, 0.0]],
                    "speeds": [0.045, 0.045, 0.045, 0.015],
                }
            },
        },
        "sim": {"duration_s": 150, "focus": ["4"]},
    }


def _uav_ugv() -> dict[str, Any]:
    return {
        "team": "uav-ugv",
        "description": (
            "Thesis 5.5, Figure 13: a UAV circles a UGV at 1.2 m radius, 1 m above it, keeping "
            "the marker on top of the UGV in sight; the marker error depends on the viewing angle."
        ),
        "robots": [
            {"id": "1", "pose": [0.0, 0.0, 0.0, 0.0], "type": "ugv"},
            {"id": "2", "pose": [1.2, 0.0, 1.0, math.pi], "type": "uav"},
        ],
        "motion": {
            "robots": {
                "2": {"circle": {"center": [0.0, 0.0, 1.0], "radius_m": 1.2, "period_s": 60}}
            }
        },
        "sim": {"duration_s": 60, "focus": ["2"], "dims": 3},
    }


# Figures 16-17: seven robots on the border of a 3 m square, 1.5 m apart. "The upper left robot
# and upper central robot can see each other. Due to this, both of these robots can serve as
# global anchors": 1 (upper left) and 2 (upper centre) sense only each other; every other robot
# senses robots of the upper row or beside it, so 1 and 2 are the only possible global anchors.
_SQUARE = {
    "1": (0.0, 3.0),
    "2": (1.5, 3.0),
    "3": (3.0, 3.0),
    "4": (0.0, 1.5),
    "5": (3.0, 1.5),
    "6": (0.0, 0.0),
    "7": (3.0, 0.0),
}
# Who can identify whom (observer, target), as the figures' arrows.
_SQUARE_ARROWS = (
    ("1", "2"),
    ("2", "1"),
    ("3", "2"),
    ("3", "1"),
    ("4", "1"),
    ("4", "2"),
    ("5", "3"),
    ("5", "2"),
    ("6", "4"),
    ("6", "1"),
    ("7", "5"),
    ("7", "3"),
    ("7", "2"),
)


def _explicit_edges(
    points: Mapping[str, tuple[float, float]],
    types: Mapping[str, str],
    arrows: Sequence[tuple[str, str]],
) -> list[dict[str, Any]]:
    """Team-file edges for ``arrows`` (observer, target), from the section 5.1 sensor models.

    Every sensor of the observer's type (Table 6) whose range covers the distance gives one
    edge, with its error at that distance and its costs.
    """
    edges: list[dict[str, Any]] = []
    for observer, target in arrows:
        distance = math.dist(points[observer], points[target])
        for name in DEFAULT_ROBOT_TYPES[types[observer]].sensors:
            model = SENSORS[name]
            if not model.min_range_m <= distance <= model.max_range_m + 1e-9:
                continue
            edges.append(
                {
                    "from": observer,
                    "to": target,
                    "config": name,
                    "error": {
                        k: d.to_dict() for k, d in model.error_distributions(distance).items()
                    },
                    "cost": {k: d.to_dict() for k, d in model.cost_distributions().items()},
                }
            )
    return edges


def _square(name: str, types: Mapping[str, str], description: str) -> dict[str, Any]:
    first_target: dict[str, str] = {}
    for observer, target in _SQUARE_ARROWS:
        first_target.setdefault(observer, target)
    return {
        "team": name,
        "description": description,
        "robots": [
            {
                "id": r,
                "pose": [x, y, _face((x, y), _SQUARE[first_target[r]])],
                "type": types[r],
            }
            for r, (x, y) in _SQUARE.items()
        ],
        "edges": _explicit_edges(_SQUARE, types, _SQUARE_ARROWS),
        "sim": {"duration_s": 60},
    }


def _hetero7_square() -> dict[str, Any]:
    types = {"1": "type2", "2": "type3", "3": "type2", "4": "type3"}
    types |= {"5": "type3", "6": "type2", "7": "type3"}
    return _square(
        "hetero7-square",
        types,
        "Thesis 6.2, Figure 17: seven robots of types 2 and 3 on a 3 m square, 1.5 m apart. "
        "Only the upper left (1) and upper centre (2) robots, which see each other, can be "
        "global anchors; fewest hops picks 2, least sensor power (non-accumulating) picks 1.",
    )


def _type1_7_square() -> dict[str, Any]:
    return _square(
        "type1-7-square",
        dict.fromkeys(_SQUARE, "type1"),
        "Thesis 6.2, Figure 16: the square of Figure 17 with seven type 1 robots. Fewest hops "
        "makes some robots use a costlier sensor (or a farther robot) than they could.",
    )


def _type1_9_line() -> dict[str, Any]:
    data = _example("hetero9-line")
    data["team"] = "type1-9-line"
    data["description"] = (
        "Thesis 6.2, Figure 14: the nine-robot line of Figure 15 (1.5 m apart, all facing "
        "forward) with type 1 robots only. Robot 1, in front, sees nobody and is the only "
        "possible global anchor; fewest hops uses the URG-04LX laser (4 m) to skip every "
        "other robot."
    )
    for robot in data["robots"]:
        robot["type"] = "type1"
    data["sim"] = {"duration_s": 60}
    return data


def _type1_11() -> dict[str, Any]:
    yaws = [-1.717, 2.905, -2.348, 1.287, -2.606, -1.587, 3.136, -1.826, 0.891, -0.257, -0.294]
    points = [(1.5 * k, 0.0) for k in range(8)] + [(3.0, 1.5), (3.0, 3.0), (3.0, -1.5)]
    return {
        "team": "type1-11",
        "description": (
            "Thesis 6.2, Figure 18: eleven type 1 robots in a T, 1.5 m apart; the mean criterion "
            "picks robot 3, the max criterion robot 4."
        ),
        "robots": [
            {"id": str(k + 1), "pose": [x, y, yaw], "type": "type1"}
            for k, ((x, y), yaw) in enumerate(zip(points, yaws, strict=True))
        ],
        "sim": {"duration_s": 60},
    }


def _grid3x3() -> dict[str, Any]:
    robots = []
    for row in range(3):
        for col in range(3):
            x, y = float(col), float(2 - row)
            yaw = 0.0 if (x, y) == (1.0, 1.0) else math.atan2(1.0 - y, 1.0 - x)
            robots.append(
                {"id": str(3 * row + col + 1), "pose": [x, y, round(yaw, 6)], "type": "type1"}
            )
    return {
        "team": "grid3x3",
        "description": (
            "Nine type 1 robots on a 1 m grid, numbered row by row from the top left, each "
            "facing the centre robot 5 (which faces east): every robot senses several "
            "neighbours (docs/fusion.md)."
        ),
        "robots": robots,
        "sim": {"duration_s": 60},
    }


def _random20() -> dict[str, Any]:
    import numpy as np

    rng = np.random.default_rng(20)
    points: list[tuple[float, float]] = []
    while len(points) < 20:
        x, y = (float(v) for v in rng.uniform(0.0, 6.0, 2))
        if all(math.hypot(x - a, y - b) >= 0.6 for a, b in points):
            points.append((round(x, 3), round(y, 3)))
    yaws = [round(float(v), 4) for v in rng.uniform(-math.pi, math.pi, 20)]
    return {
        "team": "random20",
        "description": (
            "Twenty type 1 robots at random (numpy default_rng(20)), at least 0.6 m apart in a "
            "6 m x 6 m square, with random headings (docs/fusion.md)."
        ),
        "robots": [
            {"id": str(k + 1), "pose": [x, y, yaw], "type": "type1"}
            for k, ((x, y), yaw) in enumerate(zip(points, yaws, strict=True))
        ],
        "sim": {"duration_s": 60},
    }


def _static(name: str, focus: list[str], duration_s: float) -> dict[str, Any]:
    data = _example(name)
    data["sim"] = {"duration_s": duration_s, "focus": focus}
    return data


BUILTIN: dict[str, Any] = {
    "line3": lambda: _static("line3", ["3"], 60),
    "zigzag6": lambda: _static("zigzag6", ["2", "4", "5", "6"], 60),
    "center4-moving": _center4_moving,
    "overtake4": _overtake4,
    "uav-ugv": _uav_ugv,
    "type1-9-line": _type1_9_line,
    "hetero9-line": lambda: _static("hetero9-line", [], 60),
    "type1-7-square": _type1_7_square,
    "hetero7-square": _hetero7_square,
    "type1-11": _type1_11,
    "grid3x3": _grid3x3,
    "random20": _random20,
}


def scenario_data(name: str) -> dict[str, Any]:
    """A built-in scenario as a team-file document (a fresh copy)."""
    if name not in BUILTIN:
        raise ScenarioError(f"unknown scenario {name!r} (built in: {', '.join(BUILTIN)})")
    return copy.deepcopy(BUILTIN[name]())


def _from_data(name: str, data: Mapping[str, Any], team: Team) -> Scenario:
    robots = [v.id for v in team.graph.robots]
    try:
        motion = parse_motion(data.get("motion"), robots)
    except MotionError as err:
        raise ScenarioError(str(err)) from err
    sim = data.get("sim", {})
    if not isinstance(sim, Mapping):
        raise ScenarioError("sim: must be an object")
    allowed = ("duration_s", "focus", "dims", "perception")
    unknown = sorted(set(sim) - set(allowed))
    if unknown:
        raise ScenarioError(f"sim: unknown field {unknown[0]!r} (allowed: {', '.join(allowed)})")
    try:
        perception_settings(data)
    except PerceptionError as err:
        raise ScenarioError(str(err)) from err
    focus = tuple(str(r) for r in sim.get("focus", []))
    for robot in focus:
        if robot not in robots:
            raise ScenarioError(f"sim.focus: no robot {robot!r}")
    dims = sim.get("dims")
    if dims not in (None, 1, 2, 3):
        raise ScenarioError(f"sim.dims: must be 1, 2 or 3, got {dims!r}")
    duration = sim.get("duration_s", DEFAULT_DURATION_S)
    if isinstance(duration, bool) or not isinstance(duration, int | float) or duration <= 0:
        raise ScenarioError(f"sim.duration_s: must be a positive number, got {duration!r}")
    return Scenario(name, team, motion, float(duration), focus, dims, data)


def load_scenario(name_or_path: str) -> Scenario:
    """A built-in scenario by name, or a scenario file (team-file format with motion)."""
    if name_or_path in BUILTIN:
        data = scenario_data(name_or_path)
        return _from_data(name_or_path, data, parse_team(data, source=name_or_path))
    path = Path(name_or_path)
    if not path.exists():
        raise ScenarioError(
            f"{name_or_path!r} is neither a built-in scenario ({', '.join(BUILTIN)}) nor a file"
        )
    try:
        team = load_team_file(path)
    except TeamFileError as err:
        raise ScenarioError(str(err)) from err
    return _from_data(path.stem, team.raw or {}, team)


def with_gross_failures(scenario: Scenario, failures: GrossFailures) -> Scenario:
    """``scenario`` with its perception's gross failures set (``sim.perception``)."""
    data = copy.deepcopy(dict(scenario.data))
    sim = dict(data.get("sim", {}))
    perception = dict(sim.get("perception", {}))
    perception["gross_failures"] = failures.to_dict()
    sim["perception"] = perception
    data["sim"] = sim
    try:
        team = parse_team(data, source=scenario.team.source)
    except TeamFileError as err:
        raise ScenarioError(str(err)) from err
    return _from_data(scenario.name, data, team)
