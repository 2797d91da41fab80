"""A results document of :mod:`sim_harness.experiment`, as text a person reads (Table 4 style).

Pure formatting: every function takes the document (and the scenario) and returns a string.
"""

from __future__ import annotations

import math
from typing import Any

from sim_harness.motion import Circle
from sim_harness.scenarios import Scenario

__all__ = ["anchor_changes", "bounds", "costs", "table", "timelines"]


def _fmt(value: float | None, digits: int = 3) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _p(value: float | None) -> str:
    if value is None:
        return "-"
    return f"{value:.2e}" if value < 0.001 else f"{value:.4f}"


def table(scenario: Scenario, document: dict[str, Any]) -> str:
    """Per-robot error, hops and the one-tailed Welch p between the settings (Table 4)."""
    keys, labels = _settings(document)
    anchors = document["anchors"]
    lines = [
        f"scenario {document['scenario']}: {document['trials']} trial(s) x "
        f"{document['duration_s']:.0f} s simulated per setting, seed {document['seed']}",
        "anchors: " + ", ".join(f"{labels[k]} {anchors[k]}" for k in keys),
        "",
    ]
    header = f"{'robot':<7}"
    for key in keys:
        header += f" {labels[key] + ' error m (sd)':<24} {'hops':>4} {'n':>6} {'unal.':>6}"
    if len(keys) == 2:
        header += f" {'p (one-tailed Welch)':>22}"
    lines.append(header)
    focus = set(scenario.focus)
    used = {a for counts in document["anchor_counts"].values() for a in counts}
    for robot, entry in document["robots"].items():
        if robot in used and robot not in focus:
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


def _settings(document: dict[str, Any]) -> tuple[list[str], dict[str, str]]:
    """The settings' keys in order and their labels (Table 4's two strategies by default)."""
    if "settings" in document:
        keys = [s["key"] for s in document["settings"]]
        return keys, {s["key"]: s["label"] for s in document["settings"]}
    keys = [k for k in ("min_id", "optimal") if k in document["anchors"]]
    return keys, {k: k.replace("_", "-") for k in keys}


def bounds(document: dict[str, Any]) -> str:
    """Per robot: each setting's RMS error beside the Cramér-Rao bound, and their ratio.

    Empty without ``document["bound"]`` (``ctrlgraph sim --compare estimators``).
    """
    bound = document.get("bound")
    if not bound:
        return ""
    keys, labels = _settings(document)
    lines = [
        "",
        f"RMS error against the Cramér-Rao bound (anchor {bound['anchor']}; {bound['basis']}):",
    ]
    header = f"{'robot':<7}" + "".join(f" {labels[k] + ' RMS m':>14}" for k in keys)
    header += f" {'CRLB m':>9}" + "".join(f" {labels[k] + '/CRLB':>12}" for k in keys)
    header += "".join(f" {labels[k] + ' fused %':>14}" for k in keys)
    lines.append(header)
    ratios: dict[str, list[float]] = {k: [] for k in keys}
    for robot, entry in document["robots"].items():
        crlb = bound["robots"].get(robot)
        if crlb is None or crlb == 0.0:
            continue
        row = f"{robot:<7}"
        for key in keys:
            row += f" {_fmt(entry[key].get('rms_error_m'), 4):>14}"
        row += f" {crlb:>9.4f}"
        for key in keys:
            rms = entry[key].get("rms_error_m")
            ratio = None if rms is None else rms / crlb
            if ratio is not None:
                ratios[key].append(ratio)
            row += f" {_fmt(ratio, 2):>12}"
        for key in keys:
            fused = entry[key].get("fused_fraction")
            row += f" {_fmt(None if fused is None else 100 * fused, 0):>14}"
        lines.append(row)
    summary = ", ".join(
        f"{labels[k]} mean {sum(r) / len(r):.2f}, max {max(r):.2f}" for k, r in ratios.items() if r
    )
    if summary:
        lines.append(f"ratio to the bound: {summary}")
    best = bound.get("fused_anchor")
    if best:
        same = all(a == bound["anchor"] for a in best.values())
        lines.append(
            f"fused-mean anchor {best['mean']}, fused-max anchor {best['max']} "
            + ("(the same as the run's)" if same else f"(the run's anchor: {bound['anchor']})")
        )
    counted = [r for r, c in bound["robots"].items() if c and r in document["robots"]]
    means = {
        k: [
            document["robots"][r][k]["mean_error_m"]
            for r in counted
            if document["robots"][r][k]["n"]
        ]
        for k in keys
    }
    if len(keys) == 2 and all(means.values()):
        first, second = (sum(means[k]) / len(means[k]) for k in keys)
        lines.append(
            f"mean error (robots but the anchor): {labels[keys[0]]} {first:.4f} m, "
            f"{labels[keys[1]]} {second:.4f} m "
            f"({100 * (second - first) / first:+.1f} %)"
        )
    return "\n".join(lines)


def costs(document: dict[str, Any]) -> str:
    """Agent CPU and the team's messages per second, per setting (``document["cost"]``)."""
    cost = document.get("cost")
    if not cost:
        return ""
    keys, labels = _settings(document)
    lines = ["", "cost (measured window, wall clock): agent CPU % of a core; messages/s, team"]
    behind: list[str] = []
    asked = document.get("rtf")
    for key in keys:
        figures = cost.get(key) or {}
        rates = ", ".join(
            f"{name[: -len('_per_s')]} {value:.0f}"
            for name, value in sorted(figures.items())
            if name.endswith("_per_s") and value is not None
        )
        achieved = figures.get("achieved_rtf")
        lines.append(
            f"  {labels[key]:<12} cpu {_fmt(figures.get('agent_cpu_percent'), 1):>5} %   "
            f"rtf {_fmt(achieved, 2):>5}   {rates}"
        )
        if isinstance(asked, int | float) and achieved is not None and achieved < 0.9 * asked:
            behind.append(f"{labels[key]} {achieved:.2f}")
    if behind:
        lines.append(
            f"warning: the simulation fell behind the requested rtf {asked:g} "
            f"(slowest trial: {', '.join(behind)}): this machine did not keep up, so the world "
            "and its perception ran slower than asked on the agents' clock, and settings run at "
            "different speeds are not like for like"
        )
    return "\n".join(lines)


def timelines(scenario: Scenario, document: dict[str, Any]) -> str:
    """The focus robots' error and local anchor over time (Figures 12 and 13), or ``""``."""
    if not scenario.focus or not scenario.motion.robots or "timeline" not in document:
        return ""
    window = document["timeline_window_s"]
    lines: list[str] = []
    for robot in scenario.focus:
        circle = scenario.motion.robots.get(robot)
        figure = "Figure 13" if isinstance(circle, Circle) else "Figure 12"
        for key, rows in document["timeline"][robot].items():
            lines.append(f"\nrobot {robot} over time ({key.replace('_', '-')}; thesis {figure}):")
            for row in rows:
                where = ""
                if isinstance(circle, Circle):
                    mid = row["t_s"] + window / 2
                    turned = circle.phase_rad + 2 * math.pi * mid / circle.period_s
                    where = f"  viewing angle {math.degrees(turned) % 360:5.1f} deg"
                lines.append(
                    f"  t {row['t_s']:5.0f} s{where}  error {_fmt(row['mean_error_m']):>6} m  "
                    f"local anchor {row['local_anchor'] or '-':<9} "
                    f"aligned {row['aligned_fraction'] * 100:3.0f} %"
                )
    return "\n".join(lines)


def anchor_changes(scenario: Scenario, document: dict[str, Any]) -> str:
    """The global anchor's changes while the team moved, or ``""``."""
    if not scenario.focus or not scenario.motion.robots:
        return ""
    changes = [c for run in document["runs"] for c in run["anchor_changes"] if c["t_s"] is not None]
    if not changes:
        return ""
    return "\nglobal anchor changes while moving: " + ", ".join(
        f"t {c['t_s']:.0f} s -> {c['anchor']}" for c in changes
    )
