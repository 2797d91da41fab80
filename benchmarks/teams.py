"""Random geometric teams for the benchmarks, built straight into G'_K arrays.

Robots are spread uniformly over a square whose size gives the requested mean out-degree; each
faces a random heading and senses the vertices within ``range_m`` and inside its field of view,
with the Kinect error curve of thesis Figure 3 (capped at 60 mm) as the edge error. With a
limited field of view a few robots sense nobody, as in real layouts; ``fov_rad = 2 pi`` gives a
strongly connected team, the hard case for the mean criterion.
"""

from __future__ import annotations

import math

import numpy as np

from coordinator.folding import FoldedGraph


def random_team(
    k: int,
    *,
    seed: int,
    mean_out_degree: float = 8.0,
    fov_rad: float = math.radians(240.0),
    range_m: float = 1.5,
) -> FoldedGraph:
    """A folded random geometric team of ``k`` robots (ids ``"0"``..``str(k-1)``)."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    # Expected out-degree = density * (fov / 2) * range^2, so pick the density that gives it.
    density = mean_out_degree / (0.5 * fov_rad * range_m**2)
    side = math.sqrt(k / density)
    xy = rng.uniform(0.0, side, (k, 2))
    yaw = rng.uniform(-math.pi, math.pi, k)
    pairs = cKDTree(xy).query_pairs(range_m, output_type="ndarray")
    observer = np.concatenate([pairs[:, 0], pairs[:, 1]])
    target = np.concatenate([pairs[:, 1], pairs[:, 0]])
    delta = xy[target] - xy[observer]
    bearing = np.arctan2(delta[:, 1], delta[:, 0]) - yaw[observer]
    bearing = (bearing + math.pi) % (2.0 * math.pi) - math.pi
    seen = np.abs(bearing) <= 0.5 * fov_rad
    observer, target = observer[seen], target[seen]
    distance = np.hypot(*(xy[target] - xy[observer]).T)
    error = np.minimum(0.060, 0.010 + 0.0556 * (distance - 0.6) ** 2)
    order = np.lexsort((observer, target))  # G'_K edge: sensed (target) -> sensing (observer)
    ids = tuple(str(v) for v in range(k))
    return FoldedGraph(
        ids=ids,
        is_robot=np.ones(k, dtype=np.bool_),
        src=target[order].astype(np.int64),
        dst=observer[order].astype(np.int64),
        weight=error[order].astype(np.float64),
        tiebreak=None,
        config=("kinect_rgbd",) * len(order),
    )
