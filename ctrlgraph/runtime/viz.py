"""Rerun logging of a team, from the messages it publishes (the only module that calls rerun).

One recorder process -- ``ctrlgraph watch --rerun`` or the simulator -- logs everything a team
says into one recording: ``import rerun`` costs about 90 MB per process, too much for every
agent, so agents log only when asked. Every function takes an explicit
``rerun.RecordingStream``; timelines use the message's own stamp, not the moment of logging.

Entity paths (stable, documented in docs/simulation.md "The recording"):

- ``map/...`` -- the team top-down in the anchor's frame, for 1D and 2D teams (a 2D view;
  ``map`` itself carries a static transform that flips y, so that the view is y-up while the
  logged coordinates stay the frame's):

  - ``map/truth/<robot>`` -- ground truth (simulation only), a small white dot;
  - ``map/estimate/<robot>`` -- the published position, coloured by state, labelled, and
    ``map/estimate/<robot>/covariance``, its 2-sigma ellipse;
  - ``map/control_graph`` -- an arrow from every robot to its local anchor, drawn on the
    estimates, and ``map/anchor``, a ring round the anchor;
  - ``map/monitoring`` -- the monitoring edges between robots, faint lines;

- ``world/...`` -- the same in 3D (the team's view when it is 3D): ``world/estimate/<robot>``
  with ``world/estimate/<robot>/covariance`` (2-sigma ellipsoid), ``world/truth/<robot>``, and
  for 3D teams ``world/control_graph`` and ``world/monitoring``;
- ``team/control_graph`` and ``team/monitoring`` -- the same two graphs as abstract graphs
  (anchor highlighted, landmarks grey), and ``team/meta`` (epoch, anchor, coordinator);
- ``metrics/<robot>/error_m`` and ``metrics/<robot>/sigma_m`` -- in simulation the error against
  ground truth, and the published standard deviation; one plot per robot, over every trial
  (each trial breaks the lines; when comparing, the error is drawn in its strategy's colour);
- ``comparison/mean_error_m/min_id`` and ``comparison/mean_error_m/optimal`` -- at the end of
  ``ctrlgraph sim --compare``, per-robot mean errors as bar charts (bar ``k`` is the ``k``-th
  robot in natural order, which is robot ``k`` in the built-in scenarios), and
  ``comparison/table``, the same numbers with the one-tailed Welch p-value as a table;
- ``events`` -- trial, anchor, epoch and membership changes as text.

The layout (:func:`blueprint`) depends on the team's dimension, which the recorder learns from
the first pose it logs unless it is told; it is sent then.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.spatial.transform import Rotation

from protocol.ids import natural_sorted
from protocol.messages import ControlGraphMessage, Edges, Message, Pose, RemoteProtocolError, decode

if TYPE_CHECKING:
    from ctrlgraph.runtime.node import Node

__all__ = [
    "APPLICATION_ID",
    "TeamRecorder",
    "blueprint",
    "covariance_ellipse",
    "covariance_ellipsoid",
    "open_recording",
]

APPLICATION_ID = "ctrlgraph"
TIMELINE = "time"
MAX_PLOTS = 9  # one error plot per robot up to this many robots, else the focus robots

_ANCHOR = (230, 80, 40)
_ROBOT = (60, 130, 220)
_LANDMARK = (150, 150, 150)
_TRUTH = (235, 235, 235)
_LINK = (240, 170, 60)
_MONITORING = (170, 170, 170, 110)
_SIGMA = (150, 150, 150)
_STRATEGY_COLOURS = {"min_id": (110, 120, 220), "optimal": (240, 150, 40)}
_STATE_COLOURS = {"aligned": (60, 170, 90), "stale": (230, 160, 40), "waiting": (160, 160, 160)}
_PALETTE = [
    (90, 160, 240),
    (240, 120, 90),
    (110, 200, 120),
    (220, 120, 220),
    (240, 200, 80),
    (80, 210, 210),
    (200, 160, 120),
    (170, 140, 240),
    (240, 150, 180),
]
_REDRAW_S = 0.5  # the graphs on the map follow the estimates at most this often


def _metrics_views(robots: Sequence[str], focus: Sequence[str]) -> Any:
    import rerun.blueprint as rrb
    from rerun.encodings import TimeRange

    everything = TimeRange(
        start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite()
    )
    axis = rrb.TimeAxis(view_range=everything)  # every trial (LinkToGlobal would undo it)
    whole = rrb.VisibleTimeRange(  # every trial, wherever the time cursor is
        TIMELINE,
        start=rrb.TimeRangeBoundary.infinite(),
        end=rrb.TimeRangeBoundary.infinite(),
    )

    def plot(robot: str) -> Any:
        tag = " (focus)" if robot in focus else ""
        return rrb.TimeSeriesView(
            origin=f"/metrics/{robot}",
            name=f"robot {robot}{tag}: error, sigma (m)",
            plot_legend=rrb.PlotLegend(visible=False),
            time_ranges=whole,
            axis_x=axis,
        )

    if robots and len(robots) <= MAX_PLOTS:
        return rrb.Grid(*[plot(r) for r in robots], grid_columns=3 if len(robots) > 4 else 2)
    overall = rrb.TimeSeriesView(
        origin="/metrics", name="per-robot error and sigma (m)", time_ranges=whole, axis_x=axis
    )
    if focus:
        return rrb.Grid(*[plot(r) for r in focus], overall)
    return overall


def blueprint(
    dims: int | None = None,
    robots: Sequence[str] = (),
    focus: Sequence[str] = (),
    compare: bool = False,
    bounds: tuple[float, float, float, float] | None = None,
) -> Any:
    """The layout: the team's map beside its error plots (and the comparison), events below.

    ``dims`` 3 draws the team in 3D (``world``), otherwise top-down (``map``); ``robots``
    gives one error plot per robot (up to :data:`MAX_PLOTS`, else the ``focus`` robots and one
    plot of all); ``compare`` adds the min-ID against optimal bar chart and table; ``bounds``
    ``(x_min, x_max, y_min, y_max)`` is the map's initial extent in metres.
    """
    import rerun.blueprint as rrb

    team: Any
    if dims == 3:
        team = rrb.Spatial3DView(
            origin="/world", name="team in the anchor's frame (estimates, truth, graphs)"
        )
    else:
        extent = None
        if bounds is not None:
            x_min, x_max, y_min, y_max = bounds
            extent = rrb.VisualBounds2D(x_range=[x_min, x_max], y_range=[-y_max, -y_min])
        team = rrb.Spatial2DView(
            origin="/",
            contents="/map/**",
            name="team top-down: estimates with 2-sigma ellipses, truth (white), "
            "local anchors (arrows), monitoring (faint)",
            visual_bounds=extent,
        )
    below = rrb.Tabs(
        rrb.TextLogView(origin="/events", name="events"),
        rrb.GraphView(origin="/team/control_graph", name="control graph"),
        rrb.GraphView(origin="/team/monitoring", name="monitoring multigraph"),
    )
    left = rrb.Vertical(team, below, row_shares=[3, 1])
    metrics = _metrics_views(robots, focus)
    if compare:
        comparison = rrb.Horizontal(
            rrb.BarChartView(
                origin="/comparison/mean_error_m",
                name="mean error per robot (m): min-ID anchor vs optimal anchor",
                plot_legend=rrb.PlotLegend(corner="LeftTop"),
            ),
            rrb.TextDocumentView(origin="/comparison/table", name="comparison"),
            column_shares=[3, 2],
        )
        right = rrb.Vertical(comparison, metrics, row_shares=[2, 3])
    else:
        right = metrics
    return rrb.Blueprint(rrb.Horizontal(left, right, column_shares=[1, 1]), collapse_panels=True)


def open_recording(
    target: str | None, *, recording_id: str | None = None, layout: Any = None
) -> Any:
    """A recording stream for ``--rerun TARGET``.

    ``None`` or ``spawn``: spawn a viewer; ``connect``: the default local viewer; a
    ``rerun+http://...`` URL: that viewer or recorder; anything else: save to that ``.rrd`` file.
    ``layout`` is a :func:`blueprint` to start with; without it :class:`TeamRecorder` sends one
    when it learns the team's dimension.
    """
    import rerun as rr

    rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
    kwargs = {} if layout is None else {"default_blueprint": layout}
    if target in (None, "", "spawn"):
        rec.spawn(**kwargs)
    elif target == "connect":
        rec.connect_grpc(**kwargs)
    elif target.startswith("rerun+") or target.startswith("rerun://"):
        rec.connect_grpc(target, **kwargs)
    else:
        rec.save(target, **kwargs)
    return rec


def covariance_ellipsoid(covariance: Sequence[Sequence[float]]) -> tuple[list[float], list[float]]:
    """Half-sizes (2 sigma) and a quaternion (xyzw) of a 1-3D covariance, as a 3D ellipsoid."""
    dims = len(covariance)
    full = np.eye(3) * 1e-8
    full[:dims, :dims] = np.asarray(covariance, dtype=np.float64)
    values, vectors = np.linalg.eigh(full)
    if np.linalg.det(vectors) < 0:
        vectors[:, 0] = -vectors[:, 0]
    half = 2.0 * np.sqrt(np.maximum(values, 0.0))
    quaternion = Rotation.from_matrix(vectors).as_quat()  # (x, y, z, w), as rerun takes it
    return [float(v) for v in half], [float(q) for q in quaternion]


def covariance_ellipse(
    centre: Sequence[float], covariance: Sequence[Sequence[float]], points: int = 48
) -> list[list[float]]:
    """The 2-sigma ellipse of the x-y block of a 1-3D covariance, as a closed polygon."""
    full = np.zeros((2, 2))
    block = np.asarray(covariance, dtype=np.float64)[:2, :2]
    full[: block.shape[0], : block.shape[1]] = block
    values, vectors = np.linalg.eigh(full)
    axes = vectors * (2.0 * np.sqrt(np.maximum(values, 0.0)))
    angles = np.linspace(0.0, 2.0 * math.pi, points + 1)
    ring = axes @ np.vstack([np.cos(angles), np.sin(angles)])
    x, y = _xyz(centre)[:2]
    return [[float(x + dx), float(y + dy)] for dx, dy in ring.T]


def _xyz(position: Sequence[float]) -> list[float]:
    return [float(v) for v in position][:3] + [0.0] * (3 - len(position))


def _shortened(a: np.ndarray, b: np.ndarray, gap: float) -> tuple[np.ndarray, np.ndarray]:
    """Origin and vector of an arrow from ``a`` to ``b`` that stops ``gap`` short of both."""
    d = b - a
    length = float(np.linalg.norm(d))
    if length <= 2.5 * gap:
        return a, d
    unit = d / length
    return a + gap * unit, d - 2.0 * gap * unit


class TeamRecorder:
    """Turns a team's messages into Rerun entities (see the module docstring).

    ``robots``, ``focus`` and ``compare`` shape the layout (:func:`blueprint`); ``dims``, when
    known, sends it at once, otherwise it is sent with the first pose. ``places`` (simulation:
    the robots' initial positions in the scenario) puts each frame on the map at its anchor's
    place, so that every trial's team is drawn where the scenario has it whichever robot
    anchors; without it frames are drawn at the origin.
    """

    def __init__(
        self,
        rec: Any,
        *,
        wall_clock: bool = True,
        robots: Sequence[str] = (),
        focus: Sequence[str] = (),
        compare: bool = False,
        dims: int | None = None,
        places: Mapping[str, Sequence[float]] | None = None,
    ) -> None:
        import rerun as rr

        self.rr = rr
        self.rec = rec
        self.wall_clock = wall_clock
        self.robots = natural_sorted(robots)
        self.focus = list(focus)
        self.compare = compare
        self.dims: int | None = None
        self.graph: ControlGraphMessage | None = None
        self._monitoring: dict[str, list[tuple[str, str]]] = {}
        self._landmarks: set[str] = set()
        self._styled: set[str] = set()
        self._estimates: dict[str, tuple[str | None, list[float]]] = {}
        self._drawn_at = -math.inf
        self.latest_stamp = -math.inf  # the latest time logged on the timeline
        self.places = {k: _xyz(v) for k, v in (places or {}).items()}
        if dims is not None:
            self._lay_out(dims)

    def _lay_out(self, dims: int) -> None:
        self.dims = dims
        if dims != 3:
            self.rec.log("map", self.rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
        bounds = None
        if self.places and dims != 3:
            xs = [p[0] for p in self.places.values()]
            ys = [p[1] for p in self.places.values()]
            margin = max(0.5, 0.1 * max(max(xs) - min(xs), max(ys) - min(ys)))
            bounds = (min(xs) - margin, max(xs) + margin, min(ys) - margin, max(ys) + margin)
        self.rec.send_blueprint(
            blueprint(dims, self.robots, self.focus, self.compare, bounds=bounds)
        )

    def _placed(self, frame: str | None, centre: Sequence[float]) -> list[float]:
        """``centre`` in ``frame`` where the map draws it (see ``places``)."""
        offset = self.places.get(frame or "", [0.0, 0.0, 0.0])
        return [c + o for c, o in zip(_xyz(centre), offset, strict=True)]

    def follow_node(self, node: Node) -> None:
        """Record what ``node`` publishes and every valid message it receives (agent --rerun)."""

        def published(key: str, payload: bytes) -> None:
            with contextlib.suppress(RemoteProtocolError):
                self.on_message(key, decode(payload))

        node.add_publish_hook(published)
        node.add_listener(self.on_message)

    def reset(self, stamp: float | None = None, strategy: str | None = None) -> None:
        """Forget the team's state (a new trial: epochs start again at 1).

        With ``stamp``, the error and sigma plots break there (no line joins two trials); with
        ``strategy`` too (``min-id`` or ``optimal``, when comparing), the error lines take its
        colour from there on, the colour of its bars.
        """
        if stamp is not None:
            self._time(stamp)
            for robot in self._styled:
                self.rec.log(f"metrics/{robot}/error_m", self.rr.Scalars(math.nan))
                self.rec.log(f"metrics/{robot}/sigma_m", self.rr.Scalars(math.nan))
            colour = _STRATEGY_COLOURS.get((strategy or "").replace("-", "_"))
            if self.compare and colour is not None:
                for robot in set(self.robots) | self._styled:
                    self.rec.log(f"metrics/{robot}/error_m", self.rr.SeriesLines(colors=[colour]))
        self.graph = None
        self._monitoring.clear()
        self._landmarks.clear()
        self._estimates.clear()
        self._drawn_at = -math.inf

    def _time(self, stamp: float) -> None:
        self.latest_stamp = max(self.latest_stamp, stamp)
        if self.wall_clock:
            self.rec.set_time(TIMELINE, timestamp=stamp)
        else:  # simulated seconds since the start of a run
            self.rec.set_time(TIMELINE, duration=stamp)

    def _colour(self, robot: str) -> tuple[int, int, int]:
        known = self.robots or natural_sorted(self._styled)
        index = known.index(robot) if robot in known else len(self._styled)
        return _PALETTE[index % len(_PALETTE)]

    def _style(self, robot: str) -> None:
        if robot in self._styled:
            return
        self._styled.add(robot)
        rr = self.rr
        self.rec.log(
            f"metrics/{robot}/sigma_m",
            rr.SeriesLines(names=f"{robot} sigma", colors=[_SIGMA], widths=[1.0]),
            static=True,
        )
        if self.compare:  # coloured by strategy, from each trial's start (see reset)
            style = rr.SeriesLines(names=f"{robot} error", widths=[1.5])
        else:
            style = rr.SeriesLines(
                names=f"{robot} error", colors=[self._colour(robot)], widths=[1.5]
            )
        self.rec.log(f"metrics/{robot}/error_m", style, static=True)

    def event(self, stamp: float, text: str, level: str = "INFO") -> None:
        """A line in ``events``."""
        self._time(stamp)
        self.rec.log("events", self.rr.TextLog(text, level=level))

    def on_message(self, key: str, message: Message, stamp: float | None = None) -> None:
        """Log one decoded message (the observer's ``on_message`` hook)."""
        if isinstance(message, ControlGraphMessage):
            self.log_control_graph(message, stamp if stamp is not None else message.stamp)
        elif isinstance(message, Pose):
            self.log_pose(message, stamp if stamp is not None else message.stamp)
        elif isinstance(message, Edges):
            self.log_edges(message, stamp if stamp is not None else message.stamp)

    def log_control_graph(self, graph: ControlGraphMessage, stamp: float) -> None:
        """``team/control_graph`` with the anchor highlighted, and an event on changes."""
        if self.graph is not None and graph.order() <= self.graph.order():
            return
        previous, self.graph = self.graph, graph
        rr = self.rr
        self._time(stamp)
        anchors = {frame.anchor for frame in graph.frames}
        nodes = natural_sorted(set(graph.members) | anchors)
        colours = [
            _ANCHOR if n in anchors else _LANDMARK if n not in graph.members else _ROBOT
            for n in nodes
        ]
        labels = [f"{n} (anchor)" if n == graph.anchor else n for n in nodes]
        self.rec.log(
            "team/control_graph",
            rr.GraphNodes(node_ids=nodes, labels=labels, colors=colours),
            rr.GraphEdges(
                [(robot, link.parent) for robot, link in sorted(graph.parents.items())],
                graph_type="directed",
            ),
        )
        self.rec.log(
            "team/meta",
            rr.AnyValues(
                term=graph.term,
                epoch=graph.epoch,
                anchor=graph.anchor,
                coordinator=graph.coordinator,
            ),
        )
        moved = previous is None or previous.anchor != graph.anchor
        self.event(
            stamp,
            f"epoch {graph.epoch} from {graph.coordinator}: anchor {graph.anchor}"
            + (" (changed)" if moved and previous is not None else "")
            + f", {len(graph.members)} robots, {len(graph.frames)} frame(s)",
            "WARN" if moved and previous is not None else "INFO",
        )
        self._draw_graphs(stamp, force=True)

    def log_edges(self, edges: Edges, stamp: float) -> None:
        """``team/monitoring``: the multigraph of everyone's latest edges."""
        rr = self.rr
        before = self._monitoring.get(edges.robot)
        self._monitoring[edges.robot] = [(edges.robot, e.target) for e in edges.edges]
        for e in edges.edges:
            if e.target_kind == "landmark":
                self._landmarks.add(e.target)
        pairs = sorted({p for ps in self._monitoring.values() for p in ps})
        nodes = natural_sorted({n for p in pairs for n in p} | set(self._monitoring))
        colours = [_LANDMARK if n in self._landmarks else _ROBOT for n in nodes]
        self._time(stamp)
        self.rec.log(
            "team/monitoring",
            rr.GraphNodes(node_ids=nodes, labels=nodes, colors=colours),
            rr.GraphEdges(pairs, graph_type="directed"),
        )
        self._draw_graphs(stamp, force=before != self._monitoring[edges.robot])

    def log_pose(self, pose: Pose, stamp: float) -> None:
        """``world/estimate/<robot>`` (+ covariance), its ``map`` twin, ``metrics/.../sigma_m``."""
        rr = self.rr
        self._style(pose.robot)
        self._time(stamp)
        path = f"world/estimate/{pose.robot}"
        if pose.position is None or pose.covariance is None:
            self.rec.log(path, rr.Clear(recursive=True))
            self.rec.log(f"map/estimate/{pose.robot}", rr.Clear(recursive=True))
            if self._estimates.pop(pose.robot, None) is not None:
                self._draw_graphs(stamp, force=True)
            return
        if self.dims is None:
            self._lay_out(len(pose.position))
        colour = _STATE_COLOURS.get(pose.state, _ROBOT)
        centre = _xyz(pose.position)
        self.rec.log(
            path,
            rr.Points3D(
                [centre], radii=0.04, colors=[colour], labels=[f"{pose.robot} ({pose.state})"]
            ),
        )
        half, quaternion = covariance_ellipsoid(pose.covariance)
        self.rec.log(
            f"{path}/covariance",
            rr.Ellipsoids3D(
                centers=[centre], half_sizes=[half], quaternions=[quaternion], colors=[colour]
            ),
        )
        placed = self._placed(pose.frame, centre) if self.dims != 3 else centre
        if self.dims != 3:
            is_anchor = self.graph is not None and pose.robot == self.graph.anchor
            self.rec.log(
                f"map/estimate/{pose.robot}",
                rr.Points2D(
                    [placed[:2]],
                    radii=-3.5,  # negative: screen points, so that the ellipse stays visible
                    colors=[colour],
                    labels=[f"{pose.robot} (anchor)" if is_anchor else pose.robot],
                    draw_order=30.0,
                ),
            )
            self.rec.log(
                f"map/estimate/{pose.robot}/covariance",
                rr.LineStrips2D(
                    [covariance_ellipse(placed, pose.covariance)],
                    radii=-1.0,
                    colors=[colour],
                    draw_order=25.0,
                ),
            )
        moved = pose.robot not in self._estimates
        self._estimates[pose.robot] = (pose.frame, placed)
        sigma = math.sqrt(max(pose.covariance[k][k] for k in range(len(pose.covariance))))
        self.rec.log(f"metrics/{pose.robot}/sigma_m", rr.Scalars(sigma))
        self._draw_graphs(stamp, force=moved)

    def _draw_graphs(self, stamp: float, *, force: bool = False) -> None:
        """The control graph (arrows to local anchors) and monitoring edges on the estimates."""
        if self.dims is None or (not force and stamp - self._drawn_at < _REDRAW_S):
            return
        self._drawn_at = stamp
        rr = self.rr
        self._time(stamp)
        flat = self.dims != 3
        root = "map" if flat else "world"
        where = self._estimates

        def both(a: str, b: str) -> tuple[np.ndarray, np.ndarray] | None:
            if a not in where or b not in where or where[a][0] != where[b][0]:
                return None
            return np.asarray(where[a][1]), np.asarray(where[b][1])

        origins, vectors = [], []
        if self.graph is not None:
            for robot, link in sorted(self.graph.parents.items()):
                ends = both(robot, link.parent)
                if ends is not None:
                    origin, vector = _shortened(*ends, gap=0.09)
                    origins.append(origin)
                    vectors.append(vector)
        seen: set[frozenset[str]] = set()
        strips = []
        for pairs in self._monitoring.values():
            for a, b in pairs:
                key = frozenset((a, b))
                ends = both(a, b)
                if key in seen or ends is None:
                    continue
                seen.add(key)
                strips.append([list(ends[0]), list(ends[1])])
        dim = 2 if flat else 3
        if origins:
            arrows = rr.Arrows2D if flat else rr.Arrows3D
            kwargs: dict[str, Any] = {"draw_order": 20.0} if flat else {}
            self.rec.log(
                f"{root}/control_graph",
                arrows(
                    origins=[o[:dim] for o in origins],
                    vectors=[v[:dim] for v in vectors],
                    radii=-2.0 if flat else 0.012,
                    colors=[_LINK],
                    **kwargs,
                ),
            )
        else:
            self.rec.log(f"{root}/control_graph", rr.Clear(recursive=False))
        anchor = self.graph.anchor if self.graph is not None else None
        if anchor in where:
            centre = where[anchor][1]
            if flat:
                self.rec.log(
                    "map/anchor",
                    rr.Points2D(
                        [centre[:2]],
                        radii=-11.0,
                        colors=[_ANCHOR],
                        labels=[f"anchor {anchor}"],
                        show_labels=False,
                        draw_order=10.0,
                    ),
                )
            else:
                self.rec.log("world/anchor", rr.Points3D([centre], radii=0.09, colors=[_ANCHOR]))
        if strips:
            lines = rr.LineStrips2D if flat else rr.LineStrips3D
            kwargs = {"draw_order": 5.0} if flat else {}
            self.rec.log(
                f"{root}/monitoring",
                lines(
                    [[p[:dim] for p in s] for s in strips],
                    radii=-1.0 if flat else 0.004,
                    colors=[_MONITORING],
                    **kwargs,
                ),
            )

    def log_truth(self, robot: str, position: Sequence[float], stamp: float) -> None:
        """``world/truth/<robot>`` (and ``map/truth/<robot>``): ground truth (simulation)."""
        self._time(stamp)
        centre = _xyz(position)
        self.rec.log(
            f"world/truth/{robot}",
            self.rr.Points3D([centre], radii=0.025, colors=[_TRUTH], labels=[robot]),
        )
        if self.dims is not None and self.dims != 3:
            frame = self._estimates.get(robot, (None, None))[0]  # the pose just sampled
            placed = self._placed(frame, centre)
            self.rec.log(
                f"map/truth/{robot}",
                self.rr.Points2D([placed[:2]], radii=-2.0, colors=[_TRUTH], draw_order=40.0),
            )

    def log_error(self, robot: str, error_m: float, stamp: float) -> None:
        """``metrics/<robot>/error_m``: distance between estimate and truth (simulation)."""
        self._style(robot)
        self._time(stamp)
        self.rec.log(f"metrics/{robot}/error_m", self.rr.Scalars(error_m))

    def log_comparison(self, robots: Mapping[str, Mapping[str, Any]]) -> None:
        """``comparison/...``: per-robot mean error of each strategy, as bars and a table.

        ``robots`` is the results document's ``robots`` (per robot, per strategy key
        ``min_id``/``optimal``, ``mean_error_m``; and ``p_value``). A robot's bars stand at its
        number when every id is a number, else at its rank in natural order (the table's
        ``bar`` column).
        """
        rr = self.rr
        order = natural_sorted(robots)
        numeric = all(r.isdigit() for r in order)
        where = [float(r) if numeric else float(k) for k, r in enumerate(order, start=1)]
        for key, shift in (("min_id", -0.2), ("optimal", 0.2)):
            if not any(key in robots[r] for r in order):
                continue
            values = [float((robots[r].get(key) or {}).get("mean_error_m") or 0.0) for r in order]
            self.rec.log(
                f"comparison/mean_error_m/{key}",
                rr.BarChart(
                    values,
                    abscissa=[x + shift for x in where],
                    widths=[0.38] * len(order),
                    color=_STRATEGY_COLOURS[key],
                ),
                static=True,
            )

        def mm(value: Any) -> str:
            return "-" if value is None else f"{1000.0 * float(value):.1f}"

        rows = [
            ("" if numeric else "| bar ") + "| robot | min-ID (mm) | optimal (mm) | change | p |",
            ("" if numeric else "|---:") + "|---|---:|---:|---:|---:|",
        ]
        for k, robot in enumerate(order, start=1):
            entry = robots[robot]
            low = (entry.get("min_id") or {}).get("mean_error_m")
            high = (entry.get("optimal") or {}).get("mean_error_m")
            change = f"{100.0 * (high - low) / low:+.0f} %" if low and high is not None else "-"
            p = entry.get("p_value")
            p_text = "-" if p is None or not math.isfinite(p) else f"{p:.1e}"
            if p is not None and math.isfinite(p) and p < 0.05:
                p_text = f"**{p_text}**"
            name = f"{robot} (focus)" if robot in self.focus else robot
            bar = "" if numeric else f"| {k} "
            rows.append(f"{bar}| {name} | {mm(low)} | {mm(high)} | {change} | {p_text} |")
        rows.append("")
        rows.append("p: one-tailed Welch test that the optimal anchor's error is lower.")
        self.rec.log(
            "comparison/table",
            rr.TextDocument("\n".join(rows), media_type=rr.MediaType.MARKDOWN),
            static=True,
        )
