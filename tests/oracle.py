"""Independent reference implementations for the tests (networkx and brute force).

Nothing here imports ctrlgraph's algorithm modules: G'_K is folded again from the multigraph's
edges and searched with networkx, so a bug in our folding, search or pruning cannot hide.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import networkx as nx

from coordinator.graph import MonitoringMultigraph
from protocol.ids import natural_key


def reversed_graph(team: MonitoringMultigraph, objective: str = "error") -> nx.DiGraph:
    """G'_K with the risk-neutral weights (mean error, 1 per hop, or a cost factor's mean)."""
    graph = nx.DiGraph()
    graph.add_nodes_from(v.id for v in team.vertices)
    for edge in team.edges:
        if objective == "error":
            weight = sum(d.mean() for d in edge.error.values())
        elif objective == "hops":
            weight = 1.0
        else:
            weight = edge.cost[objective.removeprefix("cost:")].mean()
        if (
            not graph.has_edge(edge.target, edge.source)
            or weight < graph[edge.target][edge.source]["weight"]
        ):
            graph.add_edge(edge.target, edge.source, weight=weight)
    return graph


@dataclass(frozen=True)
class Figures:
    reach: int
    total: float
    largest: float


def figures(team: MonitoringMultigraph, objective: str = "error") -> dict[str, Figures]:
    graph = reversed_graph(team, objective)
    robots = {v.id for v in team.robots}
    out = {}
    for v in graph.nodes:
        lengths = nx.single_source_dijkstra_path_length(graph, v, weight="weight")
        values = [d for node, d in lengths.items() if node in robots]
        out[v] = Figures(len(values), math.fsum(values), max(values, default=0.0))
    return out


def expected_anchor(team: MonitoringMultigraph, criterion: str, objective: str = "error") -> str:
    """The thesis's argmin, with the partition rule and the documented tie-breaks."""
    table = figures(team, objective)
    best_reach = max(f.reach for f in table.values())
    pool = [v for v, f in table.items() if f.reach == best_reach]

    def key(v: str) -> tuple[float, float, object]:
        f = table[v]
        first, second = (f.total, f.largest) if criterion == "mean" else (f.largest, f.total)
        return first, second, natural_key(v)

    return min(pool, key=key)


def min_arborescence_total(team: MonitoringMultigraph, root: str, factor: str) -> float:
    """Weight of the minimum arborescence of the robots reached from ``root``, by networkx."""
    graph = reversed_graph(team, f"cost:{factor}")
    reached = nx.descendants(graph, root) | {root}
    keep = {v for v in reached if v == root or team.vertex(v).is_robot}
    sub = nx.DiGraph(graph.subgraph(keep))
    sub.remove_edges_from(list(sub.in_edges(root)))
    if sub.number_of_nodes() == 1:
        return 0.0
    tree = nx.minimum_spanning_arborescence(sub, attr="weight")
    return math.fsum(d["weight"] for _, _, d in tree.edges(data=True))
