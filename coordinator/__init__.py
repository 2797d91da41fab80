"""Control-graph algorithms (pure) and, later, the coordinator runtime."""
