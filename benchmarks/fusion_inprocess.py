"""Tree against fused against the bound with the agent cores in one process (docs/fusion.md).

    .venv/bin/python benchmarks/fusion_inprocess.py random20 13

The agents' sans-IO cores (``AgentCore``, ``--correct-bias``) fed by the simulated world in
synchronous rounds, exchanging what they publish between rounds (``CoreTeam`` of
``tests/unit/test_fusion_agent.py``): no transport, no processes, so the machine's load does not
enter the errors. Seeds 1 and 2, 20 rounds of warm-up, then 60 rounds sampled every third.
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

from sim_harness.bounds import scenario_bound  # noqa: E402


def main(scenario: str, anchor: str) -> None:
    errors: dict[str, dict[str, list[float]]] = {}
    team: Any = None
    for estimator in ("tree", "fused"):
        start, fused, total = time.process_time(), 0, 0
        samples: dict[str, list[float]] = {}
        for seed in (1, 2):
            team = test_fusion_agent.CoreTeam(
                scenario, anchor, seed=seed, estimator=estimator, correct_bias=True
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
        print(f"{estimator}: fused in {fused}/{total} samples, {cpu_ms:.1f} ms CPU per agent round")
        errors[estimator] = samples
    assert team is not None
    bound = scenario_bound(team.scenario, anchor)["robots"]
    for estimator, samples in errors.items():
        ratios = [math.sqrt(np.mean(np.square(v))) / bound[r] for r, v in samples.items()]
        mean = 1000 * np.mean([np.mean(v) for v in samples.values()])
        print(
            f"{estimator}: {len(samples)} robots, mean error {mean:.1f} mm, RMS / CRLB mean "
            f"{np.mean(ratios):.2f}, max {np.max(ratios):.2f}"
        )


if __name__ == "__main__":
    main(*(sys.argv[1:3] if len(sys.argv) >= 3 else ("random20", "13")))
