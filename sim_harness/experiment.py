"""An experiment: trials of one scenario under one or both anchor strategies, aggregated.

:func:`run_experiment` runs the trials (:func:`sim_harness.runner.run_trial`) and returns the
results document that ``ctrlgraph sim --json`` writes (docs/simulation.md): per-robot statistics
and the one-tailed Welch test between strategies (:func:`sim_harness.evaluation.compare`), the
anchors used, every run's anchor changes, and per-window timelines of the focus robots.
Formatting it for a person is :mod:`sim_harness.report`'s job.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sim_harness.evaluation import ErrorLog, compare
from sim_harness.runner import SimOptions, TrialResult, run_trial
from sim_harness.scenarios import Scenario

__all__ = [
    "STRATEGY_KEYS",
    "TRIAL_GAP_S",
    "Setting",
    "run_experiment",
    "settings_of",
    "timeline",
    "trial_seeds",
]

# Keys of the results document per strategy (JSON-friendly names).
STRATEGY_KEYS = {"min-id": "min_id", "optimal": "optimal"}


@dataclass(frozen=True)
class Setting:
    """One side of an experiment: an anchor strategy and the agents' estimator settings.

    ``key`` names it in the results document (``min_id``, ``optimal``, ``tree``, ``fused``,
    ``gate_off``, ``gate_on``), ``label`` in the text; ``agent`` holds
    :class:`~agent.core.AgentConfig` fields (``estimator``, ``correct_bias``,
    ``gate_probability``) given to every agent.
    """

    key: str
    label: str
    strategy: str
    agent: Mapping[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:  # noqa: D102
        return {
            "key": self.key,
            "label": self.label,
            "strategy": self.strategy,
            "agent": dict(self.agent),
        }


def settings_of(strategies: Sequence[str], agent: Mapping[str, Any] | None = None) -> list[Setting]:
    """The anchor comparison's settings (Table 4): one per strategy, the same agents."""
    return [Setting(STRATEGY_KEYS[s], s, s, dict(agent or {})) for s in strategies]


TRIAL_GAP_S = 5.0  # recorded time left between two trials in one recording


def trial_seeds(seed: int, trials: int) -> list[int]:
    """One seed per trial, fanned out from the master seed."""
    return [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(seed).spawn(trials)]


def _cost(results: Sequence[TrialResult]) -> dict[str, float | None]:
    """Agent CPU (% of a core, mean per agent) and messages per second (whole team), averaged."""
    cpu = [c for r in results if (c := r.cpu_percent()) is not None]
    rates = [m for r in results for m in [r.messages_per_s()] if m is not None]
    keys = sorted({k for m in rates for k in m})
    achieved = [a for r in results if (a := r.achieved_rtf()) is not None]
    out: dict[str, float | None] = {
        "agent_cpu_percent": sum(cpu) / len(cpu) if cpu else None,
        # the slowest trial's: a setting is only as comparable as its slowest trial
        "achieved_rtf": min(achieved) if achieved else None,
    }
    for k in keys:
        values = [m.get(k, 0.0) for m in rates]
        out[f"{k}_per_s"] = sum(values) / len(values)
    return out


def timeline(log: ErrorLog, robot: str, window_s: float) -> list[dict[str, Any]]:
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


async def run_experiment(
    scenario: Scenario,
    *,
    strategies: Sequence[str] = (),
    settings: Sequence[Setting] | None = None,
    trials: int,
    seed: int,
    options: SimOptions,
    recorder: Any = None,
    progress: Callable[[float, str], None] | None = None,
    trial_done: Callable[[], None] | None = None,
) -> dict[str, Any]:
    """Run every trial and return the results document (see the module docstring).

    ``settings`` (default: one per strategy of ``strategies``) are run one after the other,
    each for every trial seed; the first is the baseline of the p-values.
    """
    if settings is None:
        settings = settings_of(strategies)
    seeds = trial_seeds(seed, trials)
    logs = {s.key: ErrorLog() for s in settings}
    results: dict[str, list[TrialResult]] = {s.key: [] for s in settings}
    runs: list[dict[str, Any]] = []
    offset = 0.0
    anchors_only = all(s.key == STRATEGY_KEYS.get(s.strategy) for s in settings)
    for setting in settings:
        strategy = setting.strategy
        trial_options = dataclasses.replace(options, agent_settings=dict(setting.agent))
        for trial, trial_seed in enumerate(seeds):
            if recorder is not None:
                # A new team: epochs start again at 1 (coloured by strategy when comparing them).
                recorder.reset(offset, strategy if anchors_only else None)
                recorder.event(
                    offset, f"trial {trial + 1} with {setting.label} (seed {trial_seed})"
                )
            result = await run_trial(
                scenario,
                strategy,
                trial_seed,
                trial_options,
                logs[setting.key],
                recorder=recorder,
                time_offset=offset,
                progress=progress,
                label=setting.label,
            )
            if trial_done is not None:
                trial_done()
            offset += options.duration_s + TRIAL_GAP_S
            if recorder is not None:  # the recorded trial also holds its warm-up
                offset = max(offset, recorder.latest_stamp + TRIAL_GAP_S)
            results[setting.key].append(result)
            runs.append(
                {
                    "setting": setting.key,
                    "strategy": strategy,
                    "trial": trial + 1,
                    "seed": trial_seed,
                    "formed_after_s": result.formed_after_s,
                    "agent_cpu_percent": result.cpu_percent(),
                    "achieved_rtf": result.achieved_rtf(),
                    "messages_per_s": result.messages_per_s(),
                    "anchor_changes": [
                        {"t_s": t if t >= 0 else None, "anchor": a, "epoch": e}
                        for t, a, e in result.anchor_changes
                    ],
                }
            )
    anchor_counts = {
        key: dict(sum((r.anchors for r in rs), start=Counter()).most_common())
        for key, rs in results.items()
    }
    window = max(1.0, options.duration_s / 15.0)
    document: dict[str, Any] = {
        "scenario": scenario.name,
        "trials": trials,
        "seed": seed,
        "duration_s": options.duration_s,
        "rtf": options.rtf,
        "anchors": {k: next(iter(c), None) for k, c in anchor_counts.items()},
        "anchor_counts": anchor_counts,
        "settings": [s.to_json() for s in settings],
        "robots": compare(
            [v.id for v in scenario.team.graph.robots],
            logs,
            baseline=settings[0].key if len(settings) == 2 else None,
            treatment=settings[1].key if len(settings) == 2 else None,
        ),
        "cost": {key: _cost(rs) for key, rs in results.items()},
        "runs": runs,
    }
    if scenario.focus:
        document["timeline_window_s"] = window
        document["timeline"] = {
            robot: {key: timeline(log, robot, window) for key, log in logs.items()}
            for robot in scenario.focus
        }
    return document
