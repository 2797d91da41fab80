"""Wire contract of ctrlgraph: keys, messages, distributions, id order."""
