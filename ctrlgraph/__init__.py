"""ctrlgraph: optimal control graphs for multi-robot teams."""

__version__ = "0.1.0"
