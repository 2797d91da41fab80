"""Tree against fused against the bound with the agent cores in one process (docs/fusion.md).

    .venv/bin/python benchmarks/fusion_inprocess.py random20 13 [tree,independent,fused]

The agents' sans-IO cores (``AgentCore``, ``--correct-bias``) fed by the simulated world in
synchronous rounds, exchanging what they publish between rounds (``CoreTeam`` of
``tests/unit/test_fusion_agent.py``): no transport, no processes, so the machine's load does not
enter the errors. Seeds 1 and 2, 20 rounds of warm-up, then 60 rounds sampled every third. A
moving scenario (``center4-moving``) moves; its bound is that of its start.

``fused`` models each robot's compass error (``FusionConfig.model_heading``), ``independent``
is the fused estimator without it (every track independent, as before). The errors are set
against both bounds of ``sim_harness.bounds.scenario_bound``: the bound of the simulator's
compass model (``robots``) and the bound as if every track were independent
(``robots_independent``).
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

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


def main(scenario: str, anchor: str, which: str = "tree,independent,fused") -> None:
    errors: dict[str, dict[str, list[float]]] = {}
    team: Any = None
    moving = not load_scenario(scenario).motion.is_static  # e.g. center4-moving
    for name in which.split(","):
        start, fused, total = time.process_time(), 0, 0
        samples: dict[str, list[float]] = {}
        for seed in (1, 2):
            team = test_fusion_agent.CoreTeam(
                scenario, anchor, seed=seed, correct_bias=True, moving=moving, **SETTINGS[name]
            )
            team.run(20)
            for _ in range(20):
                team.run(3)
                for robot, error in team.errors().items():
                    samples.setdefault(robot, []).append(error)
                    total += 1
                    fused += team.poses[robot].estimator == "fused"
        rounds = 2 * 80 * len(team.cores)
        cpu_ms = 1000 * (time.process_time() - start) / rounds
        print(f"{name}: fused in {fused}/{total} samples, {cpu_ms:.1f} ms CPU per agent round")
        errors[name] = samples
    assert team is not None
    bounds = scenario_bound(team.scenario, anchor)
    for name, samples in errors.items():
        mean = 1000 * np.mean([np.mean(v) for v in samples.values()])
        line = f"{name}: {len(samples)} robots, mean error {mean:.1f} mm"
        for label, key in (("compass modelled", "robots"), ("independent", "robots_independent")):
            bound = bounds[key]
            ratios = [math.sqrt(np.mean(np.square(v))) / bound[r] for r, v in samples.items()]
            line += f"; RMS / CRLB ({label}) mean {np.mean(ratios):.2f}, max {np.max(ratios):.2f}"
        print(line)


if __name__ == "__main__":
    args = sys.argv[1:4] if len(sys.argv) >= 3 else ["random20", "13"]
    main(*args)
