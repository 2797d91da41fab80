"""The agent's side of issue 12 and of issue 10's gating (agent/core.py): bias correction,
innovation gating of the tracks, and the fused estimator wired into the alignment.

A team here is a set of :class:`AgentCore` objects in one process, fed by the simulated world
(:class:`sim_harness.world.World`) and exchanging what they publish in synchronous rounds.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
import pytest

from agent.core import (
    AgentConfig,
    AgentCore,
    ControlGraphReceived,
    CoordinatorsChanged,
    DetectionsReceived,
    RobotsChanged,
    Tick,
)
from agent.tracking import chi_square_gate
from coordinator.sensors import SENSORS
from protocol.commands import Command, LogLine, Publish
from protocol.distributions import Constant
from protocol.messages import (
    ControlGraphMessage,
    Detection,
    Detections,
    FrameInfo,
    ParentLink,
    Pose,
    decode,
)

TEAM = "t"
COORDINATOR = "c"


def graph(epoch: int, parents: Mapping[str, tuple[str, str]], anchor: str) -> ControlGraphMessage:
    robots = sorted({anchor} | set(parents) | {p for p, _ in parents.values()})
    return ControlGraphMessage(
        epoch=epoch,
        coordinator=COORDINATOR,
        anchor=anchor,
        parents={r: ParentLink(p, c) for r, (p, c) in parents.items()},
        frames=(FrameInfo(anchor, tuple(r for r in robots if r != anchor)),),
        members=tuple(robots),
        objective="error",
        criterion="mean",
        policy="neutral",
        stamp=0.0,
    )


def detections(
    now: float, targets: Mapping[str, tuple[float, ...]], *, config: str, robot: str = "2"
) -> DetectionsReceived:
    items = tuple(
        Detection(
            target=target,
            config=config,
            position=offset,
            covariance=tuple(
                tuple(1e-4 if i == j else 0.0 for j in range(len(offset)))
                for i in range(len(offset))
            ),
            stamp=now,
            error={"range": Constant(0.02)},
        )
        for target, offset in targets.items()
    )
    return DetectionsReceived(
        Detections(robot=robot, stamp=now, yaw_rad=0.0, detections=items), now
    )


def logs(commands: Sequence[Command]) -> list[str]:
    return [c.text for c in commands if isinstance(c, LogLine)]


def core(robot: str = "2", **config: object) -> AgentCore:
    agent = AgentCore(AgentConfig(team=TEAM, robot_id=robot, **config))  # type: ignore[arg-type]
    agent.handle(CoordinatorsChanged(frozenset({COORDINATOR}), 0.0))
    agent.handle(RobotsChanged(frozenset({"1", "2", "3"}), 0.0))
    return agent


# -- known bias ---------------------------------------------------------------------------------


@pytest.mark.parametrize("correct", [False, True])
def test_known_kinect_bias_is_removed_before_the_track_only_when_asked(correct: bool) -> None:
    kinect = SENSORS["kinect_rgbd"]
    truth = 1.2
    reading = truth + kinect.range_bias_m(truth)  # 30 mm short
    agent = core(correct_bias=correct)
    agent.handle(detections(0.0, {"1": (reading, 0.0)}, config="kinect_rgbd"))
    distance = agent.tracks[("1", "kinect_rgbd")].distance_m()
    if correct:
        assert distance == pytest.approx(truth, abs=1e-9)
    else:
        assert distance == pytest.approx(reading, abs=1e-12)


def test_unbiased_sensors_are_left_as_they_are() -> None:
    agent = core(correct_bias=True)
    agent.handle(detections(0.0, {"1": (1.2, 0.3)}, config="hokuyo_urg04lx"))
    assert agent.tracks[("1", "hokuyo_urg04lx")].offset == pytest.approx([1.2, 0.3], abs=1e-15)


def test_a_view_angle_model_corrects_with_the_factor_its_detection_carries() -> None:
    camera = SENSORS["uav_camera"]
    assert camera.knows_bias and camera.view_angle_gain > 0
    truth, factor = 1.0, 1.4
    reading = truth + camera.range_bias_m(truth) * factor
    agent = core(correct_bias=True, dims=3)
    error = camera.error_distributions(truth, factor)
    message = Detections(
        robot="2",
        stamp=0.0,
        yaw_rad=0.0,
        detections=(
            Detection(
                "1",
                "uav_camera",
                (0.0, 0.0, -reading),
                ((1e-4, 0, 0), (0, 1e-4, 0), (0, 0, 1e-4)),
                0.0,
                error=error,
            ),
        ),
    )
    agent.handle(DetectionsReceived(message, 0.0))
    # The factor is recovered at the corrected distance, so the correction is close, not exact.
    assert agent.tracks[("1", "uav_camera")].distance_m() == pytest.approx(truth, abs=2e-3)


# -- innovation gating in the agent --------------------------------------------------------------


def test_gross_detections_are_gated_counted_and_reported_at_most_every_report_interval() -> None:
    agent = core(gate_probability=0.9999, gate_report_s=10.0)
    # Robot 1 is our local anchor: the filter of its track runs at every detections message
    # (the other tracks' when they are read), so the gate's report follows at once.
    agent.handle(CoordinatorsChanged(frozenset({COORDINATOR}), 0.0))
    agent.handle(ControlGraphReceived(graph(1, {"2": ("1", "cam")}, "1"), 0.0))
    rng = np.random.default_rng(3)
    out: list[Command] = []
    t = 0.0
    for _ in range(50):
        t += 0.1
        noisy = tuple(float(x) for x in np.array([1.0, 0.5]) + rng.normal(0, 0.01, 2))
        out += agent.handle(detections(t, {"1": noisy}, config="cam"))
    before = agent.tracks[("1", "cam")].offset.copy()
    assert agent.gated_total == 0 and not [x for x in logs(out) if x.startswith("gate")]
    t += 0.1
    out = agent.handle(detections(t, {"1": (1.0, 1.5)}, config="cam"))  # a marker mis-detection
    assert agent.gated_total == 1 and agent.gated[("1", "cam")] == 1
    assert np.linalg.norm(agent.tracks[("1", "cam")].offset - before) < 0.02
    assert [x for x in logs(out) if x.startswith("gate: rejected 1 detection")]
    t += 0.1
    out = agent.handle(detections(t, {"1": (1.0, 1.5)}, config="cam"))
    assert agent.gated_total == 2 and not [x for x in logs(out) if x.startswith("gate")]
    later = agent.handle(detections(t + 10.0, {"1": (1.0, 0.5)}, config="cam"))
    assert [x for x in logs(later) if "gate: rejected 1 detection(s) in the last 10 s" in x]


def test_a_target_that_really_moved_restarts_its_track_after_the_reset_time() -> None:
    agent = core(gate_probability=0.9999, gate_reset_s=1.0)
    t = 0.0
    for _ in range(30):
        t += 0.1
        agent.handle(detections(t, {"1": (1.0, 0.5)}, config="cam"))
    for _ in range(12):
        t += 0.1
        agent.handle(detections(t, {"1": (2.0, 0.5)}, config="cam"))
    assert agent.gate_restarts == 1
    assert agent.tracks[("1", "cam")].offset == pytest.approx([2.0, 0.5], abs=0.05)


def test_without_a_gate_nothing_is_rejected() -> None:
    agent = core()
    for k in range(20):
        agent.handle(detections(0.1 * k, {"1": (1.0, 0.5 + 2.0 * (k == 10))}, config="cam"))
    assert agent.gated_total == 0


def test_gate_settings_are_checked() -> None:
    with pytest.raises(ValueError, match="gate_probability"):
        AgentConfig(team=TEAM, robot_id="1", gate_probability=1.0)
    with pytest.raises(ValueError, match="estimator"):
        AgentConfig(team=TEAM, robot_id="1", estimator="mystery")  # type: ignore[arg-type]
    assert chi_square_gate(0.9999, 2) == pytest.approx(18.42, abs=0.01)


# -- the fused estimator in a team of cores -------------------------------------------------------


class CoreTeam:
    """Agent cores fed by the simulated world, exchanging what they publish in rounds.

    Round ``k``: every robot gets its detections at ``t = k / rate``; what the robots publish
    in round ``k`` (poses, measurements) reaches the others before round ``k + 1``. The control
    graph is a breadth-first tree of the sensing graph from ``anchor`` (a robot's local anchor
    is one it senses).
    """

    def __init__(
        self,
        scenario: str,
        anchor: str,
        *,
        seed: int = 0,
        rate_hz: float = 10.0,
        gross: Mapping[tuple[str, str], tuple[float, ...]] | None = None,
        blind: Sequence[tuple[str, str]] = (),
        moving: bool = False,
        **config: object,
    ) -> None:
        from sim_harness.scenarios import load_scenario
        from sim_harness.world import World

        self.scenario = load_scenario(scenario)
        self.moving = moving  # the scenario's motion (else everyone stands at the start)
        self.world = World(
            self.scenario.team,
            seed=seed,
            dims=self.scenario.dims,
            motion=self.scenario.motion if moving else None,
        )
        self.rate_hz = rate_hz
        self.gross = dict(gross or {})  # (observer, target) -> offset added to every reading
        self.blind = set(blind)  # (observer, target) never detected
        robots = self.world.robots
        self.cores = {
            r: AgentCore(AgentConfig(team=TEAM, robot_id=r, dims=self.world.dims, **config))  # type: ignore[arg-type]
            for r in robots
        }
        senses: dict[str, set[tuple[str, str]]] = {
            r: {
                (d.target, d.config)
                for d in self.world.detections(r, 0.0).detections
                if (r, d.target) not in self.blind
            }
            for r in robots
        }
        parents: dict[str, tuple[str, str]] = {}
        frontier, placed = [anchor], {anchor}
        while frontier:
            nxt = []
            for p in frontier:
                for r in robots:
                    if r in placed:
                        continue
                    configs = sorted(c for t, c in senses[r] if t == p)
                    if configs:
                        parents[r] = (p, configs[0])
                        placed.add(r)
                        nxt.append(r)
            frontier = nxt
        assert placed == set(robots), "the scenario's sensing graph does not reach every robot"
        self.anchor, self.parents = anchor, parents
        self.graph = graph(1, parents, anchor)
        self.round = 0
        self.pending: list[tuple[str, object]] = []
        self.poses: dict[str, Pose] = {}
        self.out: dict[str, list[Command]] = {r: [] for r in robots}
        for core_ in self.cores.values():
            core_.handle(CoordinatorsChanged(frozenset({COORDINATOR}), 0.0))
            core_.handle(RobotsChanged(frozenset(robots), 0.0))
            core_.handle(ControlGraphReceived(self.graph, 0.0))

    def _detections(self, robot: str, t: float) -> Detections:
        message = self.world.detections(robot, t)
        if not any(o == robot for o, _ in (*self.gross, *self.blind)):
            return message
        items = []
        for d in message.detections:
            if (robot, d.target) in self.blind:
                continue
            shift = self.gross.get((robot, d.target))
            if shift is not None:
                d = Detection(
                    d.target,
                    d.config,
                    tuple(x + s for x, s in zip(d.position, shift, strict=True)),
                    d.covariance,
                    d.stamp,
                    d.error,
                    d.cost,
                    d.target_kind,
                )
            items.append(d)
        return Detections(
            message.robot, message.stamp, message.yaw_rad, tuple(items), message.yaw_std_rad
        )

    def step(self) -> None:
        from agent.core import MeasurementsReceived, PoseReceived
        from protocol.messages import Measurements

        t = self.round / self.rate_hz
        if self.moving:
            self.world.advance(t)
        delivered, self.pending = self.pending, []
        for sender, message in delivered:
            for robot, core_ in self.cores.items():
                if robot == sender:
                    continue
                if isinstance(message, Pose):
                    core_.handle(PoseReceived(message, t))
                elif isinstance(message, Measurements):
                    core_.handle(MeasurementsReceived(message, t))
        for robot, core_ in self.cores.items():
            out = core_.handle(DetectionsReceived(self._detections(robot, t), t))
            out += core_.handle(Tick(t))
            self.out[robot] += out
            for command in out:
                if isinstance(command, Publish) and command.kind in ("pose", "measurements"):
                    message = decode(command.payload)
                    if isinstance(message, Pose):
                        self.poses[robot] = message
                    self.pending.append((robot, message))
        self.round += 1

    def run(self, rounds: int) -> None:
        for _ in range(rounds):
            self.step()

    def errors(self) -> dict[str, float]:
        """Each aligned robot's latest published error against ground truth."""
        out = {}
        for robot, pose in self.poses.items():
            if pose.state == "aligned" and pose.position is not None and robot != self.anchor:
                truth = self.world.truth(robot, self.anchor)
                out[robot] = float(np.linalg.norm(np.asarray(pose.position) - truth))
        return out


@pytest.mark.parametrize("model_heading", [True, False])
def test_fused_agents_publish_the_fused_solution_of_what_they_hold_exactly(
    model_heading: bool,
) -> None:
    from agent.fusion import FusionConfig, heading_terms
    from coordinator.crlb import RelativeMeasurement, solve

    team = CoreTeam(
        "grid3x3",
        "5",
        estimator="fused",
        correct_bias=True,
        # every round a full solve (the rounds between re-solve the offsets only:
        # tests/unit/test_fusion_refactor.py)
        fusion=FusionConfig(model_heading=model_heading, refactor_interval_s=0.0),
    )
    team.run(30)
    for robot, core_ in team.cores.items():
        pose = team.poses[robot]
        if robot == "5":
            assert pose.position == (0.0, 0.0)
            continue
        assert pose.estimator == "fused" and core_.estimator_used == "fused", robot
        result = core_.fusion_result
        assert result is not None and result.fused
        # The direct solve of its own tracks and the sets it holds gives the same, to 1e-9.
        held = [(robot, core_.own_measurements())]
        assert core_.fusion is not None
        for sender, (message, _) in core_.fusion._sets.items():
            held.append((sender, list(message.measurements)))
        measurements = [
            RelativeMeasurement(
                s, m.target, np.asarray(m.covariance), np.asarray(m.offset), m.config
            )
            for s, ms in held
            for m in ms
        ]
        if model_heading:  # each robot's compass error one unknown, our compass's sigma
            assert core_.yaw_std_rad > 0
            noise, headings = heading_terms(
                np.stack([np.asarray(m.offset) for m in measurements]),
                np.stack([m.covariance for m in measurements]),
                core_.yaw_std_rad,
            )
            measurements = [
                RelativeMeasurement(m.source, m.target, noise[k], m.offset, m.config, headings[k])
                for k, m in enumerate(measurements)
            ]
        expected = solve(measurements, "5")
        assert np.asarray(pose.position) == pytest.approx(expected.positions[robot], abs=1e-9)
        assert np.asarray(pose.covariance) == pytest.approx(expected.covariances[robot], abs=1e-9)


def test_fused_error_is_lower_than_the_trees_on_a_grid() -> None:
    samples: dict[str, list[float]] = {"tree": [], "fused": []}
    covariances: dict[str, dict[str, float]] = {}
    for estimator in samples:
        team = CoreTeam("grid3x3", "5", seed=3, estimator=estimator, correct_bias=True)
        team.run(20)
        for _ in range(8):
            team.run(5)
            samples[estimator] += list(team.errors().values())
        covariances[estimator] = {
            r: float(np.trace(np.asarray(p.covariance)))
            for r, p in team.poses.items()
            if r != "5" and p.covariance is not None
        }
    tree, fused = (math.sqrt(np.mean(np.square(samples[k]))) for k in ("tree", "fused"))
    assert fused < 0.8 * tree, (tree, fused)
    # The published covariance is the fused one: below the tree's chain sum for every robot.
    for robot, trace in covariances["fused"].items():
        assert trace < covariances["tree"][robot], robot


def test_a_robot_is_fused_once_the_measurements_connect_it_to_the_anchor() -> None:
    team = CoreTeam("grid3x3", "5", estimator="fused")
    team.run(1)  # round 0: every robot holds its own measurements only
    for robot, core_ in team.cores.items():
        if robot == "5":
            continue
        result = core_.fusion_result
        assert result is not None
        senses_anchor = any(target == "5" for target, _ in core_.tracks)
        assert result.fused == senses_anchor, robot
        if not result.fused:
            assert "not connected to anchor 5" in (result.reason or "")
    team.run(1)  # round 1: everyone's round-0 set has arrived
    assert all(c.fusion_result.fused for c in team.cores.values())  # type: ignore[union-attr]
    team.run(8)  # the tree's chain has formed: every estimate is aligned and fused
    for robot, pose in team.poses.items():
        assert pose.state == "aligned", robot
        assert pose.estimator == ("tree" if robot == "5" else "fused"), robot


def test_a_robot_cut_off_from_the_measurements_falls_back_to_the_tree() -> None:
    # Robot 1 does not sense the anchor 5 itself: the others' sets connect it.
    team = CoreTeam("grid3x3", "5", estimator="fused", blind=[("1", "5")])
    team.run(10)
    victim = team.cores["1"]
    assert team.parents["1"][0] != "5"
    assert team.poses["1"].estimator == "fused"
    assert victim.fusion is not None
    # A partition of the measurements: no set reaches robot 1 any more (poses still do).
    for _ in range(5):
        team.pending = [(s, m) for s, m in team.pending if isinstance(m, Pose) or s == "1"]
        for sender in victim.fusion.senders:
            victim.fusion.forget(sender)
        team.step()
    pose = team.poses["1"]
    assert pose.state == "aligned" and pose.estimator == "tree"
    assert victim.estimator_used == "tree"
    assert [
        x
        for x in logs(team.out["1"])
        if x == "not fused (anchor 5 is in no measurement): using the tree"
    ]
    # Healed: the sets arrive again, robot 1 is fused in the round after.
    team.run(2)
    assert team.poses["1"].estimator == "fused"


def test_a_biased_neighbour_is_gated_not_absorbed() -> None:
    # Robot 2 reads robot 5 (the anchor) 0.3 m off, all the time: a lying measurement.
    gross = {("2", "5"): (0.0, 0.3)}
    clean = CoreTeam(
        "grid3x3", "5", seed=4, estimator="fused", correct_bias=True, gate_probability=0.9999
    )
    dirty = CoreTeam(
        "grid3x3",
        "5",
        seed=4,
        gross=gross,
        estimator="fused",
        correct_bias=True,
        gate_probability=0.9999,
    )
    plain = CoreTeam("grid3x3", "5", seed=4, gross=gross, estimator="fused", correct_bias=True)
    for team in (clean, dirty, plain):
        team.run(20)
    gated = sum(c.measurements_gated_total for c in dirty.cores.values())
    assert gated > 0
    for robot in dirty.cores:
        if robot in ("5",):
            continue
        moved = np.linalg.norm(
            np.asarray(dirty.poses[robot].position) - np.asarray(clean.poses[robot].position)
        )
        absorbed = np.linalg.norm(
            np.asarray(plain.poses[robot].position) - np.asarray(clean.poses[robot].position)
        )
        assert moved < 0.01, (robot, moved)
        if robot == "2":
            assert absorbed > 0.02, absorbed  # without the gate the lie moves robot 2


def test_without_compass_noise_the_fused_error_is_within_ten_percent_of_the_bound() -> None:
    """Without compass noise (the world's compass exact) there is no heading error to model:
    the bound is the independent one, and the fused error meets it."""
    from sim_harness import bounds
    from sim_harness.world import World

    class ExactCompass(World):
        def __init__(self, *args: object, **kwargs: object) -> None:
            kwargs["compass_std_rad"] = 0.0
            super().__init__(*args, **kwargs)  # type: ignore[arg-type]

    errors: dict[str, list[float]] = {}
    for seed in (1, 2):
        team = CoreTeam("grid3x3", "5", seed=seed, estimator="fused", correct_bias=True)
        team.world = ExactCompass(team.scenario.team, seed=seed, dims=team.scenario.dims)
        team.run(15)
        for _ in range(12):
            team.run(3)
            for robot, error in team.errors().items():
                errors.setdefault(robot, []).append(error)
    original = bounds.World
    bounds.World = ExactCompass  # type: ignore[misc]
    try:
        bound = bounds.scenario_bound(team.scenario, "5")["robots"]
    finally:
        bounds.World = original  # type: ignore[misc]
    ratios = [math.sqrt(np.mean(np.square(e))) / bound[r] for r, e in errors.items()]
    assert len(ratios) == 8
    assert np.mean(ratios) <= 1.10, ratios
    assert np.mean(ratios) >= 0.85, ratios  # nor better than the bound (beyond sampling)


@pytest.mark.parametrize("model_heading", [True, False])
def test_with_compass_noise_the_fused_error_is_within_ten_percent_of_the_bound_only_if_modelled(
    model_heading: bool,
) -> None:
    """The world's compass (5 mrad per frame) turns all of one robot's detections at once. The
    bound of that model (each robot's heading one unknown) is met by the estimator that models
    it; the estimator that takes every track as independent is well above it (1.4 measured)."""
    from agent.fusion import FusionConfig
    from sim_harness import bounds

    errors: dict[str, list[float]] = {}
    for seed in (1, 2):
        team = CoreTeam(
            "grid3x3",
            "5",
            seed=seed,
            estimator="fused",
            correct_bias=True,
            fusion=FusionConfig(model_heading=model_heading),
        )
        team.run(15)
        for _ in range(12):
            team.run(3)
            for robot, error in team.errors().items():
                errors.setdefault(robot, []).append(error)
    bound = bounds.scenario_bound(team.scenario, "5")["robots"]
    ratios = [math.sqrt(np.mean(np.square(e))) / bound[r] for r, e in errors.items()]
    assert len(ratios) == 8
    if model_heading:
        assert 0.8 <= np.mean(ratios) <= 1.10, ratios
    else:
        assert np.mean(ratios) >= 1.25, ratios
