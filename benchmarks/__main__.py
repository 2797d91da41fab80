"""``python -m benchmarks [NAME] [options]``: run one benchmark (default: anchor)."""

from __future__ import annotations

import importlib
import sys

BENCHMARKS = {
    "anchor": "benchmarks.anchor",
    "chaos": "benchmarks.chaos",
    "footprint": "benchmarks.footprint",
    "fuzz": "benchmarks.fuzz",
    "ingest": "benchmarks.ingest",
    "ros2": "benchmarks.ros2",
    "runtime": "benchmarks.runtime",
    "scale": "benchmarks.scale",
    "select_process": "benchmarks.select_process",
    "select_whole": "benchmarks.select_whole",
    "settle": "benchmarks.settle",
}


def main(argv: list[str]) -> int:
    name = argv[0] if argv and not argv[0].startswith("-") else "anchor"
    rest = argv[1:] if argv and not argv[0].startswith("-") else argv
    if name not in BENCHMARKS:
        print(f"unknown benchmark {name!r}; choose from {', '.join(BENCHMARKS)}", file=sys.stderr)
        return 2
    module = importlib.import_module(BENCHMARKS[name])
    return int(module.main(rest))


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
