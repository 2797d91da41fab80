"""ctrlgraph benchmarks: ``./run bench`` (or ``python -m benchmarks``)."""
