"""``ctrlgraph sim``: reproduce the thesis's evaluation (Table 4) with a real simulated team."""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import math
import sys
import time
from pathlib import Path
from typing import Any

__all__ = ["add_sim_command"]

STRATEGY_KEYS = {"min-id": "min_id", "optimal": "optimal"}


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
        self.done += 1
        if self.tty and self.done == self.total:
            self.stream.write("\n")


def _fmt(value: float | None, digits: int = 3) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _p(value: float | None) -> str:
    if value is None:
        return "-"
    return f"{value:.2e}" if value < 0.001 else f"{value:.4f}"


def _table(scenario: Any, document: dict[str, Any], anchors_in: dict[str, set[str]]) -> str:
    keys = [k for k in ("min_id", "optimal") if k in document["anchors"]]
    lines = [
        f"scenario {document['scenario']}: {document['trials']} trial(s) x "
        f"{document['duration_s']:.0f} s simulated per setting, seed {document['seed']}",
        "anchors: " + ", ".join(f"{k.replace('_', '-')} {document['anchors'][k]}" for k in keys),
        "",
    ]
    header = f"{'robot':<7}"
    for key in keys:
        header += (
            f" {key.replace('_', '-') + ' error m (sd)':<24} {'hops':>4} {'n':>6} {'unal.':>6}"
        )
    if len(keys) == 2:
        header += f" {'p (one-tailed Welch)':>22}"
    lines.append(header)
    focus = set(scenario.focus)
    for robot, entry in document["robots"].items():
        if anchors_in.get(robot) and not focus & {robot}:
            continue  # like Table 4: robots acting as global anchor in either setting are omitted
        row = f"{robot:<7}"
        for key in keys:
            stats = entry[key]
            cell = (
                "unaligned"
                if stats["n"] == 0
                else f"{_fmt(stats['mean_error_m'])} ({_fmt(stats['std_m'])})"
            )
            hops = stats["hops"] if stats["hops"] is not None else "-"
            row += f" {cell:<24} {hops:>4} {stats['n']:>6} {stats['unaligned']:>6}"
        if len(keys) == 2:
            row += f" {_p(entry.get('p_value')):>22}"
        if robot in focus:
            row += "   <- thesis focus"
        lines.append(row)
    return "\n".join(lines)


def _timeline(log: Any, robot: str, window_s: float = 10.0) -> list[dict[str, Any]]:
    """Figure 12 style: a robot's mean error and local anchor per window of simulated time."""
    rows: dict[int, list[tuple[float | None, str | None]]] = {}
    for t, error, parent in log.series.get(robot, []):
        rows.setdefault(int(t // window_s), []).append((error, parent))
    out = []
    for k in sorted(rows):
        samples = rows[k]
        errors = [e for e, _ in samples if e is not None]
        parents = [p for _, p in samples if p is not None]
        out.append(
            {
                "t_s": k * window_s,
                "mean_error_m": sum(errors) / len(errors) if errors else None,
                "aligned_fraction": len(errors) / len(samples),
                "local_anchor": max(set(parents), key=parents.count) if parents else None,
            }
        )
    return out


async def _run(args: argparse.Namespace) -> int:
    from sim_harness.evaluation import ErrorLog, compare
    from sim_harness.runner import SimOptions, run_trial
    from sim_harness.scenarios import ScenarioError, load_scenario

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as err:
        print(f"ctrlgraph sim: error: {err}", file=sys.stderr)
        return 2
    strategies = ["min-id", "optimal"] if args.compare else [args.anchor]
    duration = args.duration if args.duration is not None else scenario.duration_s
    agent_args = (
        "--criterion",
        args.criterion,
        "--objective",
        args.objective,
        "--policy",
        args.policy,
    )
    options = SimOptions(
        duration_s=duration,
        rtf=args.rtf,
        rate_hz=args.rate,
        agent_args=agent_args,
        topology=args.topology,
    )
    import numpy as np

    seeds = [
        int(s.generate_state(1)[0]) for s in np.random.SeedSequence(args.seed).spawn(args.trials)
    ]
    recorder = None
    if args.rrd or args.rerun:
        from ctrlgraph.viz import TeamRecorder, open_recording

        target = args.rerun if args.rerun else str(args.rrd)
        recorder = TeamRecorder(
            open_recording(target, recording_id=f"sim-{scenario.name}-{args.seed}"),
            wall_clock=False,
        )
    logs = {STRATEGY_KEYS[s]: ErrorLog() for s in strategies}
    anchors_seen: dict[str, Any] = {}
    trials_info: list[dict[str, Any]] = []
    progress = Progress(len(strategies) * args.trials)
    offset = 0.0
    for strategy in strategies:
        for trial, seed in enumerate(seeds):
            if recorder is not None:
                recorder.reset()  # a new team: its epochs start again at 1
                recorder.event(
                    offset, f"trial {trial + 1} with the {strategy} anchor (seed {seed})"
                )
            result = await run_trial(
                scenario,
                strategy,
                seed,
                options,
                logs[STRATEGY_KEYS[strategy]],
                recorder=recorder,
                time_offset=offset,
                progress=progress.update,
            )
            progress.trial_done()
            offset += duration + 5.0
            anchors_seen.setdefault(strategy, []).append(result)
            trials_info.append(
                {
                    "strategy": strategy,
                    "trial": trial + 1,
                    "seed": seed,
                    "formed_after_s": result.formed_after_s,
                    "anchor_changes": [
                        {"t_s": t if t >= 0 else None, "anchor": a, "epoch": e}
                        for t, a, e in result.anchor_changes
                    ],
                }
            )
    robots = [v.id for v in scenario.team.graph.robots]
    anchors = {}
    anchors_in: dict[str, set[str]] = {}
    for strategy, results in anchors_seen.items():
        counts = sum((r.anchors for r in results), start=__import__("collections").Counter())
        main = counts.most_common(1)[0][0] if counts else None
        anchors[STRATEGY_KEYS[strategy]] = main
        for anchor in counts:
            anchors_in.setdefault(anchor, set()).add(strategy)
    document: dict[str, Any] = {
        "scenario": scenario.name,
        "trials": args.trials,
        "seed": args.seed,
        "duration_s": duration,
        "rtf": args.rtf,
        "anchors": anchors,
        "robots": compare(robots, logs),
        "runs": trials_info,
    }
    window = max(1.0, duration / 15.0)
    for robot in scenario.focus:
        document.setdefault("timeline", {})[robot] = {
            key: _timeline(log, robot, window) for key, log in logs.items()
        }
    print(_table(scenario, document, anchors_in))
    if scenario.focus and scenario.motion.robots:
        from sim_harness.motion import Circle

        for robot in scenario.focus:
            circle = scenario.motion.robots.get(robot)
            figure = "Figure 13" if isinstance(circle, Circle) else "Figure 12"
            for key, rows in document["timeline"][robot].items():
                print(f"\nrobot {robot} over time ({key.replace('_', '-')}; thesis {figure}):")
                for row in rows:
                    mean = _fmt(row["mean_error_m"])
                    where = ""
                    if isinstance(circle, Circle):
                        mid = row["t_s"] + window / 2
                        turned = circle.phase_rad + 2 * math.pi * mid / circle.period_s
                        where = f"  viewing angle {math.degrees(turned) % 360:5.1f} deg"
                    anchor = row["local_anchor"] or "-"
                    aligned = row["aligned_fraction"] * 100
                    print(
                        f"  t {row['t_s']:5.0f} s{where}  error {mean:>6} m  "
                        f"local anchor {anchor:<9} aligned {aligned:3.0f} %"
                    )
        changes = [
            c for info in trials_info for c in info["anchor_changes"] if c["t_s"] is not None
        ]
        if changes:
            print(
                "\nglobal anchor changes while moving: "
                + ", ".join(f"t {c['t_s']:.0f} s -> {c['anchor']}" for c in changes)
            )
    if args.json:
        Path(args.json).write_text(json.dumps(document, indent=2, allow_nan=False))
        print(f"\nresults: {args.json}")
    if recorder is not None:
        recorder.rec.flush()
        recorder.rec.disconnect()
        if args.rrd:
            print(f"recording: {args.rrd}  (open it with: rerun {args.rrd})")
    return 0


def _sim(args: argparse.Namespace) -> int:
    logging.basicConfig(
        level=args.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s %(message)s"
    )
    if args.dump:
        from sim_harness.scenarios import ScenarioError, scenario_data

        try:
            print(json.dumps(scenario_data(args.scenario), indent=1))
        except ScenarioError as err:
            print(f"ctrlgraph sim: error: {err}", file=sys.stderr)
            return 2
        return 0
    if args.trials < 1 or args.rtf <= 0:
        print("ctrlgraph sim: error: --trials must be >= 1 and --rtf > 0", file=sys.stderr)
        return 2
    return asyncio.run(_run(args))


def add_sim_command(commands: Any) -> dict[str, Any]:
    """Register ``ctrlgraph sim``."""
    sim = commands.add_parser("sim", help="run a thesis scenario (or your own) and measure errors")
    sim.add_argument(
        "scenario", metavar="SCENARIO|FILE", help="a built-in scenario or a scenario file"
    )
    sim.add_argument("--compare", action="store_true", help="min-ID anchor vs optimal anchor")
    sim.add_argument("--anchor", choices=("optimal", "min-id"), default="optimal")
    sim.add_argument("--trials", type=int, default=1)
    sim.add_argument("--duration", type=float, default=None, help="simulated seconds per trial")
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument("--rtf", type=float, default=1.0, help="real-time factor (2 = twice as fast)")
    sim.add_argument("--rate", type=float, default=10.0, help="detections per simulated second")
    sim.add_argument("--criterion", choices=("mean", "max"), default="mean")
    sim.add_argument("--objective", default="error")
    sim.add_argument("--policy", default="neutral")
    sim.add_argument("--json", default=None, metavar="FILE", help="write the results here")
    sim.add_argument("--rrd", default=None, metavar="FILE", help="save a Rerun recording here")
    sim.add_argument(
        "--rerun",
        default=None,
        metavar="TARGET",
        help="log live to Rerun: 'spawn', 'connect' or a rerun+http:// URL",
    )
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
    sim.add_argument("--log-level", default="warning")
    return {"sim": _sim}
