"""Tree against fused against the bound with the agent cores in one process (docs/fusion.md).

    .venv/bin/python benchmarks/fusion_inprocess.py random20 13 [tree,independent,fused]
    .venv/bin/python benchmarks/fusion_inprocess.py zigzag6 3 fused --seeds 40 --per-robot

The agents' sans-IO cores (``AgentCore``, ``--correct-bias``) fed by the simulated world in
synchronous rounds, exchanging what they publish between rounds (``CoreTeam`` of
``tests/unit/test_fusion_agent.py``): no transport, no processes, so the machine's load does not
enter the errors. By default seeds 1 and 2, 20 rounds of warm-up, then 60 rounds sampled every
third. A moving scenario (``center4-moving``) moves; its bound is that of its start.

``fused`` models each robot's compass error (``FusionConfig.model_heading``), ``independent``
is the fused estimator without it (every track independent, as before), ``fused-every-round``
is ``fused`` with a full solve every round (``FusionConfig(refactor_interval_s=0)``). The errors
are set against the bounds of ``sim_harness.bounds.scenario_bound``: of the simulator's compass
model with the error standing targets' tracks have (``robots``), the same with the tracks'
Kalman covariances (``robots_kalman``, the bound before), and as if every track were
independent (``robots_independent``).

``--per-robot`` prints each robot's RMS / CRLB with a 95 % confidence interval. A robot's error
is strongly correlated in time (its tracks average over about a second), so the samples of one
run are not independent; the seeds are: each seed's mean squared error is one sample, the
interval is Student's on their mean, taken through the square root.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import scipy.stats

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests" / "unit")]

import test_fusion_agent  # type: ignore[import-not-found]  # noqa: E402

from agent.fusion import FusionConfig  # noqa: E402
from sim_harness.bounds import scenario_bound  # noqa: E402
from sim_harness.scenarios import load_scenario  # noqa: E402

SETTINGS: dict[str, dict[str, Any]] = {
    "tree": {"estimator": "tree"},
    "independent": {"estimator": "fused", "fusion": FusionConfig(model_heading=False)},
    "fused": {"estimator": "fused", "fusion": FusionConfig(model_heading=True)},
}
if "refactor_interval_s" in FusionConfig.__dataclass_fields__:  # the code after the fast path
    SETTINGS["fused-every-round"] = {
        "estimator": "fused",
        "fusion": FusionConfig(refactor_interval_s=0.0),
    }


def interval(per_seed: list[float], bound: float) -> tuple[float, float, float]:
    """RMS / bound and its 95 % interval, from each seed's mean squared error."""
    values = np.asarray(per_seed)
    mean = float(values.mean())
    if len(values) < 2:
        return math.sqrt(mean) / bound, math.nan, math.nan
    half = float(scipy.stats.t.ppf(0.975, len(values) - 1) * values.std(ddof=1))
    half /= math.sqrt(len(values))
    low, high = max(mean - half, 0.0), mean + half
    return math.sqrt(mean) / bound, math.sqrt(low) / bound, math.sqrt(high) / bound


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario", nargs="?", default="random20")
    parser.add_argument("anchor", nargs="?", default="13")
    parser.add_argument("which", nargs="?", default="tree,independent,fused")
    parser.add_argument("--seeds", default="1,2", help="a comma list, or N for seeds 1..N")
    parser.add_argument("--warmup", type=int, default=20, help="rounds before sampling")
    parser.add_argument("--rounds", type=int, default=60, help="rounds sampled over")
    parser.add_argument("--every", type=int, default=3, help="sample every this many rounds")
    parser.add_argument("--per-robot", action="store_true", help="each robot's ratio, with CI")
    args = parser.parse_args(argv)
    seeds = (
        [int(s) for s in args.seeds.split(",")]
        if "," in args.seeds
        else list(range(1, int(args.seeds) + 1))
    )
    scenario, anchor = args.scenario, args.anchor
    # name -> robot -> one mean squared error per seed
    errors: dict[str, dict[str, list[float]]] = {}
    mean_errors: dict[str, float] = {}
    team: Any = None
    moving = not load_scenario(scenario).motion.is_static  # e.g. center4-moving
    for name in args.which.split(","):
        start, fused, total = time.process_time(), 0, 0
        per_seed: dict[str, list[float]] = {}
        absolute: dict[str, list[float]] = {}
        for seed in seeds:
            team = test_fusion_agent.CoreTeam(
                scenario, anchor, seed=seed, correct_bias=True, moving=moving, **SETTINGS[name]
            )
            team.run(args.warmup)
            samples: dict[str, list[float]] = {}
            for _ in range(args.rounds // args.every):
                team.run(args.every)
                for robot, error in team.errors().items():
                    samples.setdefault(robot, []).append(error)
                    total += 1
                    fused += team.poses[robot].estimator == "fused"
            for robot, values in samples.items():
                per_seed.setdefault(robot, []).append(float(np.mean(np.square(values))))
                absolute.setdefault(robot, []).extend(values)
        rounds = len(seeds) * (args.warmup + args.rounds // args.every * args.every)
        cpu_ms = 1000 * (time.process_time() - start) / (rounds * len(team.cores))
        print(f"{name}: fused in {fused}/{total} samples, {cpu_ms:.1f} ms CPU per agent round")
        errors[name] = per_seed
        mean_errors[name] = float(np.mean([np.mean(v) for v in absolute.values()]))
    assert team is not None
    bounds = scenario_bound(team.scenario, anchor)
    for name, per_seed in errors.items():
        rms = {r: math.sqrt(np.mean(v)) for r, v in per_seed.items()}
        line = f"{name}: {len(per_seed)} robots, mean error {1000 * mean_errors[name]:.1f} mm"
        for label, key in (
            ("standing tracks", "robots"),
            ("Kalman covariances", "robots_kalman"),
            ("independent", "robots_independent"),
        ):
            bound = bounds[key]
            ratios = [rms[r] / bound[r] for r in per_seed]
            line += f"; RMS / CRLB ({label}) mean {np.mean(ratios):.2f}, max {np.max(ratios):.2f}"
        print(line)
        if args.per_robot:
            for robot in sorted(per_seed, key=int):
                line = f"  robot {robot}: RMS {1000 * rms[robot]:.2f} mm"
                for key in ("robots", "robots_kalman"):
                    bound = bounds[key][robot]
                    ratio, low, high = interval(per_seed[robot], bound)
                    line += (
                        f"; {key} {1000 * bound:.2f} mm, ratio {ratio:.3f}"
                        f" [95 % CI {low:.3f}, {high:.3f}]"
                    )
                print(line + f" ({len(seeds)} seeds)")


if __name__ == "__main__":
    main()
