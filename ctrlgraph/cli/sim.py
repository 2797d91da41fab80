"""``ctrlgraph sim``: reproduce the thesis's evaluation (Table 4) with a real simulated team.

The experiment and its results document are :mod:`sim_harness.experiment`'s, the text is
:mod:`sim_harness.report`'s; this module parses the command line, shows progress and prints.

``--thesis-protocol`` is the protocol of Table 4 (sections 5.2-5.3): each setting, the min-ID
anchor and the optimal one, run 5 times for 2 minutes. ``--gross-failures RATE`` turns on the
perception's gross marker-detection failures (:class:`sim_harness.world.GrossFailures`).

``--compare`` compares two settings on the same trial seeds: ``anchors`` (the default: min-ID
against optimal, Table 4), ``estimators`` (the tree against the fused estimator, with each
robot's Cramér-Rao bound, :mod:`sim_harness.bounds`) or ``gating`` (innovation gating off
against on). ``--estimator``, ``--correct-bias`` and ``--gate`` set every agent's estimator
(the compared setting overrides its own).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ctrlgraph.runtime.options import (
    coordinator_config,
    coordinator_parser,
    estimator_parser,
    estimator_settings,
    logging_parser,
    non_negative_float,
    positive_float,
    positive_int,
    rerun_parser,
    rerun_target,
)

if TYPE_CHECKING:
    from sim_harness.world import GrossFailures

__all__ = [
    "COMPARISONS",
    "THESIS_DURATION_S",
    "THESIS_TRIALS",
    "Progress",
    "add_commands",
    "perception_line",
    "protocol_of",
    "settings_of_args",
]

THESIS_TRIALS = 5  # "Each setting was run 5 times, each trial for two minutes" (5.2, 5.3)
THESIS_DURATION_S = 120.0
DEFAULT_TRIALS = 1
COMPARISONS = ("anchors", "estimators", "gating")
DEFAULT_GATE = 0.9999  # --compare gating without --gate PROBABILITY


def protocol_of(args: argparse.Namespace) -> tuple[bool, int, float | None]:
    """``(compare, trials, duration_s)`` of the command line (``None``: the scenario's).

    Raises
    ------
    ValueError
        ``--thesis-protocol`` with a conflicting ``--trials`` or ``--duration``.
    """
    if not args.thesis_protocol:
        trials = args.trials if args.trials is not None else DEFAULT_TRIALS
        return bool(args.compare), trials, args.duration
    for flag, value, fixed in (
        ("--trials", args.trials, THESIS_TRIALS),
        ("--duration", args.duration, THESIS_DURATION_S),
    ):
        if value is not None and value != fixed:
            raise ValueError(
                f"--thesis-protocol runs {THESIS_TRIALS} trials x {THESIS_DURATION_S:g} s per "
                f"setting; {flag} {value:g} contradicts it"
            )
    return True, THESIS_TRIALS, THESIS_DURATION_S


def settings_of_args(args: argparse.Namespace) -> list[Any]:
    """The settings the command line compares (or the one it runs), in order."""
    from sim_harness.experiment import STRATEGY_KEYS, Setting, settings_of

    agent = estimator_settings(args)
    mode = args.compare or ("anchors" if args.thesis_protocol else None)
    strategy = args.strategy
    if mode == "anchors":
        return settings_of(["min-id", "optimal"], agent)
    if mode == "estimators":
        return [
            Setting(name, name, strategy, {**agent, "estimator": name})
            for name in ("tree", "fused")
        ]
    if mode == "gating":
        gate = agent["gate_probability"] or DEFAULT_GATE
        return [
            Setting("gate_off", "gate off", strategy, {**agent, "gate_probability": None}),
            Setting("gate_on", "gate on", strategy, {**agent, "gate_probability": gate}),
        ]
    return [Setting(STRATEGY_KEYS[strategy], strategy, strategy, agent)]


def _probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a probability") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a probability in [0, 1]")
    return value


def _size_range(text: str) -> tuple[float, float]:
    low_text, _, high_text = text.partition(",")
    try:
        low, high = float(low_text), float(high_text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not MIN,MAX in metres") from None
    if not (0.0 <= low <= high < float("inf")):
        raise argparse.ArgumentTypeError(f"{text!r}: need 0 <= MIN <= MAX")
    return low, high


class Progress:
    """A one-line progress bar on stderr (plain lines when stderr is not a terminal)."""

    def __init__(self, total: int, stream: Any = sys.stderr) -> None:
        self.total = total
        self.done = 0
        self.stream = stream
        self.tty = stream.isatty()
        self._last_plain = -1.0
        self.started = time.monotonic()

    def update(self, fraction: float, text: str) -> None:
        """Show the current trial ``fraction`` done, with ``text``."""
        overall = (self.done + fraction) / self.total
        if self.tty:
            width = 30
            filled = int(width * overall)
            bar = "#" * filled + "-" * (width - filled)
            self.stream.write(
                f"\r[{bar}] {overall * 100:5.1f}%  trial {self.done + 1}/{self.total}  {text:<40}"
            )
            self.stream.flush()
        elif overall - self._last_plain >= 0.1 or overall >= 1.0:
            self._last_plain = overall
            elapsed = time.monotonic() - self.started
            trial = f"{self.done + 1}/{self.total}"
            self.stream.write(
                f"progress {overall * 100:5.1f}% ({elapsed:.0f} s) trial {trial}: {text}\n"
            )
            self.stream.flush()

    def trial_done(self) -> None:
        """One more trial finished."""
        self.done += 1
        if self.tty and self.done == self.total:
            self.stream.write("\n")


async def _run(args: argparse.Namespace) -> int:
    from sim_harness import report
    from sim_harness.experiment import run_experiment
    from sim_harness.runner import SimOptions
    from sim_harness.scenarios import ScenarioError, load_scenario, with_gross_failures
    from sim_harness.world import GrossFailures, PerceptionError, perception_settings

    try:
        compare, trials, duration = protocol_of(args)
        scenario = load_scenario(args.scenario)
        if args.gross_failures is not None:
            low, high = args.gross_failure_m
            failures = GrossFailures(
                rate=args.gross_failures,
                min_m=low,
                max_m=high,
                duration_s=args.gross_failure_s,
            )
            scenario = with_gross_failures(scenario, failures)
        gross = perception_settings(scenario.data)
        coordinator = coordinator_config(args, team="sim", candidate_id="sim")
    except (ScenarioError, PerceptionError, ValueError) as err:
        print(f"ctrlgraph sim: error: {err}", file=sys.stderr)
        return 2
    settings = settings_of_args(args)
    options = SimOptions(
        duration_s=duration if duration is not None else scenario.duration_s,
        rtf=args.rtf,
        rate_hz=args.rate,
        coordinator=coordinator,
        topology=args.topology,
        zenoh_config=args.config,
        ros2=args.ros2,
    )
    target = rerun_target(args)
    recorder = None
    if target is not None:
        from ctrlgraph.runtime.viz import TeamRecorder, open_recording
        from sim_harness.world import World

        world = World(scenario.team, seed=args.seed, motion=scenario.motion, dims=scenario.dims)
        recorder = TeamRecorder(
            open_recording(target, recording_id=f"sim-{scenario.name}-{args.seed}"),
            wall_clock=False,
            robots=[robot.id for robot in scenario.team.graph.robots],
            focus=scenario.focus,
            compare=compare,
            dims=world.dims,
            places={v: (p.x_m, p.y_m, p.z_m) for v, p in world.initial.items()},
        )
    progress = Progress(len(settings) * trials)
    document = await run_experiment(
        scenario,
        settings=settings,
        trials=trials,
        seed=args.seed,
        options=options,
        recorder=recorder,
        progress=progress.update,
        trial_done=progress.trial_done,
    )
    document["protocol"] = "thesis" if args.thesis_protocol else "custom"
    if args.compare == "estimators":
        from sim_harness.bounds import scenario_bound

        anchor = document["anchors"].get("fused") or document["anchors"].get("tree")
        if anchor is not None:
            bound = scenario_bound(scenario, anchor, rate_hz=args.rate, seed=args.seed)
            bound["basis"] = (
                "the error standing targets' tracks have (the filter's response to the "
                "detection noise), with the biased ranges' information, at the scenario's start, "
                "from ground truth and the sensor models"
            )
            document["bound"] = bound
    document["perception"] = {"gross_failures": None if gross is None else gross.to_dict()}
    if args.thesis_protocol:
        print(
            f"protocol: the thesis's Table 4 ({trials} runs x {options.duration_s:g} s per "
            "setting, min-ID against optimal)"
        )
    if gross is not None and gross.enabled:
        print(perception_line(gross))
    print(report.table(scenario, document))
    for text in (report.bounds(document), report.costs(document) if args.compare else ""):
        if text:
            print(text)
    for text in (report.timelines(scenario, document), report.anchor_changes(scenario, document)):
        if text:
            print(text)
    if args.json:
        Path(args.json).write_text(json.dumps(document, indent=2, allow_nan=False))
        print(f"\nresults: {args.json}")
    if recorder is not None:
        if args.compare in (None, "anchors") and compare:
            recorder.log_comparison(document["robots"])
        recorder.rec.flush()
        recorder.rec.disconnect()
        if target is not None and target.endswith(".rrd"):
            print(f"recording: {target}  (open it with: rerun {target})")
    return 0


def perception_line(gross: GrossFailures) -> str:
    """The run header's line for gross failures, with every per-stream rate (``pairs``)."""
    streams = ", ".join(f"{pair} {rate:g}" for pair, rate in sorted(gross.pairs.items()))
    return (
        f"perception: gross marker-detection failures, rate {gross.rate:g} per detection"
        f"{f' ({streams})' if streams else ''}, "
        f"{gross.min_m:g}-{gross.max_m:g} m for {gross.duration_s:g} s"
    )


def _sim(args: argparse.Namespace) -> int:
    logging.basicConfig(
        level=args.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s %(message)s"
    )
    if args.dump:
        from sim_harness.scenarios import ScenarioError, load_scenario

        try:  # a built-in or a file, checked as a run would check it
            print(json.dumps(dict(load_scenario(args.scenario).data), indent=1))
        except ScenarioError as err:
            print(f"ctrlgraph sim: error: {err}", file=sys.stderr)
            return 2
        return 0
    if args.ros2:
        from ctrlgraph.ros2 import missing_extra

        missing = missing_extra(load=False)
        if missing is not None:
            print(f"ctrlgraph sim: error: {missing}", file=sys.stderr)
            return 2
    from ctrlgraph.cli.team import run_async

    return run_async("sim", lambda: _run(args))


def add_commands(commands: Any) -> None:
    """Register ``ctrlgraph sim``."""
    sim = commands.add_parser(
        "sim",
        parents=[
            coordinator_parser(),
            estimator_parser(),
            rerun_parser(),
            logging_parser("warning"),
        ],
        help="run a thesis scenario (or your own) and measure errors",
    )
    sim.add_argument(
        "scenario", metavar="SCENARIO|FILE", help="a built-in scenario or a scenario file"
    )
    sim.add_argument(
        "--compare",
        nargs="?",
        const="anchors",
        default=None,
        choices=COMPARISONS,
        help="compare two settings on the same seeds: anchors (default: min-ID vs optimal), "
        "estimators (tree vs fused, with the Cramér-Rao bound), gating (gate off vs on)",
    )
    sim.add_argument(
        "--thesis-protocol",
        action="store_true",
        help=f"Table 4's protocol: --compare with {THESIS_TRIALS} trials of "
        f"{THESIS_DURATION_S:g} s per setting",
    )
    sim.add_argument(
        "--trials", type=positive_int, default=None, help=f"trials per setting ({DEFAULT_TRIALS})"
    )
    sim.add_argument(
        "--duration", type=positive_float, default=None, help="simulated seconds per trial"
    )
    sim.add_argument(
        "--gross-failures",
        type=_probability,
        default=None,
        metavar="RATE",
        help="gross marker-detection failures: the probability per detection that one starts "
        "(default: the scenario's sim.perception, else none)",
    )
    sim.add_argument(
        "--gross-failure-m",
        type=_size_range,
        default=(0.1, 0.5),
        metavar="MIN,MAX",
        help="a failure's offset in metres, uniform in [MIN, MAX] (default 0.1,0.5)",
    )
    sim.add_argument(
        "--gross-failure-s",
        type=non_negative_float,
        default=1.0,
        metavar="SECONDS",
        help="how long one failure lasts, simulated seconds (default 1)",
    )
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument(
        "-c",
        "--config",
        default=None,
        metavar="FILE",
        help="a zenoh JSON5 config for this process's session and every agent's "
        "(the loopback tcp endpoints are inserted into it)",
    )
    sim.add_argument(
        "--rtf", type=positive_float, default=1.0, help="real-time factor (2 = twice as fast)"
    )
    sim.add_argument(
        "--rate", type=positive_float, default=10.0, help="detections per simulated second"
    )
    sim.add_argument("--json", default=None, metavar="FILE", help="write the results here")
    sim.add_argument(
        "--topology",
        choices=("mesh", "router"),
        default="mesh",
        help="mesh: embedded peers (default); router: this process routes, agents are clients "
        "(large teams)",
    )
    sim.add_argument(
        "--dump", action="store_true", help="print the scenario as a team file and exit"
    )
    sim.add_argument(
        "--ros2",
        action="store_true",
        help="agents fed from ROS 2 topics, the team mirrored onto ROS 2 (docs/ros2.md)",
    )
    sim.set_defaults(handler=_sim)
