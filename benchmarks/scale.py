"""How large a simulated team this machine sustains: real agent processes, 10 Hz detections.

    ./run bench scale [--sizes 10 20 30 40] [--duration 30]

For each team size the simulator (this process) plays a standing grid of Kinect robots 1 m
apart with seeded random headings at real time (rtf 1, detections at 10 Hz per robot) for
``--duration`` simulated seconds once the team has formed, and reports:

- achieved real-time factor (simulated seconds per wall second of the measured window);
- the share of samples in which robots were aligned, and the p95 age of their estimates;
- mean agent CPU (share of one core) and the formation time.

A size is *sustained* when the achieved rtf is at least 0.95, at least 99 % of the samples are
aligned and the p95 estimate age is under 0.3 s. The named baseline of the ratios is real time
(rtf 1). Then a team of ``--large`` agents (default 50) runs at ``--large-rtf`` (default 0.5).
"""

from __future__ import annotations

import argparse
import asyncio
import math
import statistics
from typing import Any

import numpy as np

from coordinator.teamfile import parse_team
from sim_harness.evaluation import ErrorLog
from sim_harness.motion import ScenarioMotion
from sim_harness.runner import SimOptions, run_trial
from sim_harness.scenarios import Scenario


def grid_team(count: int, seed: int) -> Scenario:
    """``count`` Kinect robots on a square grid 1 m apart, random headings (seeded)."""
    rng = np.random.default_rng(seed)
    side = math.ceil(math.sqrt(count))
    robots = [
        {
            "id": str(k + 1),
            "pose": [float(k % side), float(k // side), float(rng.uniform(-math.pi, math.pi))],
            "type": "kinect",
        }
        for k in range(count)
    ]
    data = {"team": f"grid{count}", "robots": robots}
    team = parse_team(data)
    return Scenario(f"grid{count}", team, ScenarioMotion(), 30.0, (), 2, data)


def _percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return (
        ordered[min(len(ordered) - 1, max(0, round(q * (len(ordered) - 1))))]
        if ordered
        else math.nan
    )


async def measure(
    count: int, rtf: float, duration_s: float, seed: int, topology: str = "mesh"
) -> dict[str, Any]:
    """One measured run of a ``count``-robot grid at ``rtf``."""
    scenario = grid_team(count, seed)
    log = ErrorLog()
    options = SimOptions(duration_s=duration_s, rtf=rtf, warmup_timeout_s=180.0, topology=topology)
    result = await run_trial(scenario, "optimal", seed, options, log)
    robots = [v.id for v in scenario.team.graph.robots]
    aligned = sum(len(log.errors.get(r, [])) for r in robots)
    unaligned = sum(log.unaligned[r] for r in robots)
    achieved = duration_s / result.measured_wall_s if result.measured_wall_s else math.nan
    cpu = [c / result.measured_wall_s for c in result.agent_cpu_s] if result.measured_wall_s else []
    return {
        "topology": topology,
        "agents": count,
        "rtf": rtf,
        "achieved_rtf": achieved,
        "aligned_share": aligned / max(1, aligned + unaligned),
        "lag_p95_s": _percentile(log.lags_s, 0.95),
        "cpu_mean": statistics.fmean(cpu) if cpu else math.nan,
        "formed_after_s": result.formed_after_s,
    }


def _line(row: dict[str, Any]) -> str:
    formed = row["formed_after_s"]
    ratio = row["achieved_rtf"] / row["rtf"]
    formed_text = "-" if formed is None else f"{formed:.1f} s"
    return (
        f"{row['topology']:<6} {row['agents']:>4} agents  rtf {row['rtf']:.2f} "
        f"-> achieved {row['achieved_rtf']:.3f} "
        f"({ratio:.2f}x of target)  aligned {row['aligned_share'] * 100:5.1f} %  "
        f"estimate age p95 {row['lag_p95_s'] * 1e3:5.0f} ms  "
        f"agent CPU {row['cpu_mean'] * 100:4.1f} %  formed {formed_text}"
    )


def sustained(row: dict[str, Any]) -> bool:
    """The criteria of the module docstring."""
    return (
        row["achieved_rtf"] >= 0.95 * row["rtf"]
        and row["aligned_share"] >= 0.99
        and row["lag_p95_s"] < 0.3
    )


async def _main(args: argparse.Namespace) -> int:
    print("real time (rtf 1, 10 Hz detections); baseline = real time", flush=True)
    for topology in args.topologies:
        best = None
        for count in args.sizes:
            row = await measure(count, 1.0, args.duration, args.seed, topology)
            ok = sustained(row)
            print(_line(row) + ("  sustained" if ok else "  NOT sustained"), flush=True)
            if ok:
                best = count
        print(
            f"{topology}: largest team sustained in real time: {best or 'none'} agents", flush=True
        )
        if args.large:
            row = await measure(args.large, args.large_rtf, args.duration, args.seed, topology)
            print(_line(row) + ("  sustained" if sustained(row) else "  NOT sustained"), flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="benchmarks scale", description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="*", default=[10, 20, 30, 40])
    parser.add_argument("--duration", type=float, default=30.0)
    parser.add_argument("--large", type=int, default=50)
    parser.add_argument("--large-rtf", type=float, default=0.5)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--topologies", nargs="*", default=["mesh", "router"])
    return asyncio.run(_main(parser.parse_args(argv)))


if __name__ == "__main__":
    raise SystemExit(main())
