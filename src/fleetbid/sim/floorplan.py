"""Pictures of a floor layout (SPEC §10): the static plan, and the episode viewer on it.

:func:`draw_plan` draws a :class:`~fleetbid.core.layout.Layout` into matplotlib axes — the one
drawing code of the docs' layout pictures (``scripts/draw_layouts.py``) and of
``fleetbid render --layout`` (:class:`LayoutViewer`, which draws the plan once and animates
the fleet on it):

- what robots cannot cross as light grey blocks: the rack rows of the shipped
  ``fleetbid-warehouse``, the blocked cells of a grid map (MovingAI);
- two-way lanes (an edge and its reverse) as grey lines, one-way lanes (an edge without a
  reverse) as blue lines with an arrow at their middle pointing the way; lanes capped below
  :data:`SLOW` m/s dashed;
- nodes as small dots, stations by kind (marker and colour, a legend entry with their count);
- colours from :mod:`fleetbid.contracts.palette` (``STATION_COLORS``, ``LAYOUT_COLORS``).

A map read from a MovingAI grid (a layout with a ``grid`` other than ``grid:WxH``) counts y in
rows from the top of the file, so its pictures invert the y axis (:func:`flips_y`).

A :class:`LayoutViewer` frame shows, on top of the plan, what :class:`~fleetbid.sim.viewer.
FleetViewer` shows on the grid: robots as squares coloured by ability with their index and
``q<n>``, on their node or part-way along the edge they drive (``steps done / hop steps`` of
it); each robot's route as its real path through the layout (:meth:`Floor.route` from where
it is, or from the node ahead when on an edge, via the task's start to its end); task starts
(circles) and ends (crosses) by status; the clock and counts above, the legend at the right.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PatchCollection, PathCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle
from matplotlib.quiver import Quiver

from fleetbid.contracts.palette import (
    ABILITY_COLORS,
    LAYOUT_COLORS,
    STATION_COLORS,
    TASK_COLORS,
    dispatcher_color,
)
from fleetbid.core.floor import Floor
from fleetbid.core.layout import STATION_KINDS, Layout, design

if TYPE_CHECKING:
    from fleetbid.sim.reference import AgentRecord, ReferenceSim
    from fleetbid.sim.types import Instance

SLOW = 1.0  # lanes capped below this [m/s] are drawn dashed
DPI = 100
#: Station kind → marker; none a robot's square, a task's circle or cross or a lane's arrow.
STATION_MARKERS = {"pickup": "p", "drop": "*", "both": "D", "charger": "P", "park": "h"}
STATION_LABELS = {
    "pickup": "pickup",
    "drop": "drop",
    "both": "pickup + drop",
    "charger": "charger",
    "park": "park",
}
QUEUED_COLOR = TASK_COLORS["queued"]
ASSIGNED_COLOR = TASK_COLORS["assigned"]
CARRIED_COLOR = TASK_COLORS["picked_up"]
#: The colours a GIF of a layout keeps exactly (added to the grid viewer's own).
PLAN_KEY_COLORS = (*STATION_COLORS.values(), *LAYOUT_COLORS.values())

Points = npt.NDArray[np.float64]


# ------------------------------------------------------------------------------ the plan


def flips_y(layout: Layout) -> bool:
    """Whether pictures of ``layout`` point y down: a grid map that is not ``grid:WxH`` (a
    MovingAI map, whose y is the row counted from the top of its file)."""
    return layout.grid is not None and not layout.map_id.startswith("grid:")


def obstacles(layout: Layout) -> list[tuple[float, float, float, float]]:
    """``(x, y, width, height)`` blocks robots cannot cross: the rack rows of the shipped
    ``fleetbid-warehouse`` (from :mod:`~fleetbid.core.layout.design`), the cells of a grid map
    that hold no node; none for any other layout."""
    if layout.map_id == "fleetbid-warehouse":  # 1.8 m racks half a pitch off each aisle
        y0, y1 = design.AISLE_Y[0] - 0.4, design.AISLE_Y[-1] + 0.4
        return [
            (design.AISLE_X0 + design.AISLE_PITCH * (r - 0.5) - 0.9, y0, 1.8, y1 - y0)
            for r in range(design.AISLES + 1)
        ]
    if layout.grid is not None:
        w, h = layout.grid
        free = np.zeros((h, w), dtype=bool)
        cells = layout.xy.astype(np.int64)
        free[cells[:, 1], cells[:, 0]] = True
        ys, xs = np.nonzero(~free)
        return [(x - 0.5, y - 0.5, 1.0, 1.0) for x, y in zip(xs.tolist(), ys.tolist(), strict=True)]
    return []


def lanes(layout: Layout) -> tuple[list[tuple[int, int, bool]], list[tuple[int, int, bool]]]:
    """``(two_way, one_way)``: node index pairs ``(u, v, slow)``, a two-way lane once (``u <
    v``), a one-way lane in its direction, parallel edges once; ``slow``: an edge of the lane
    is capped below :data:`SLOW` m/s."""
    slow: dict[tuple[int, int], bool] = {}
    for e in layout.edges:
        key = (layout.index[e.start], layout.index[e.end])
        capped = e.max_speed is not None and e.max_speed < SLOW
        slow[key] = slow.get(key, False) or capped
    two_way, one_way = [], []
    for (u, v), capped in slow.items():
        if (v, u) in slow:
            if u < v:
                two_way.append((u, v, capped or slow[(v, u)]))
        else:
            one_way.append((u, v, capped))
    return two_way, one_way


@dataclass
class Plan:
    """The artists :func:`draw_plan` made, and the legend entries that explain them."""

    obstacles: PatchCollection
    two_way: LineCollection
    one_way: LineCollection
    arrows: Quiver | None  # at the one-way lanes' middles; None without one-way lanes
    nodes: PathCollection
    stations: dict[str, PathCollection]  # kind → markers (kinds the layout has)
    handles: list[Line2D]
    limits: tuple[float, float, float, float]  # x0, x1, y0, y1 [m]


def plan_limits(layout: Layout) -> tuple[float, float, float, float]:
    """``(x0, x1, y0, y1)``: the nodes and obstacles with a margin around them [m]."""
    boxes = obstacles(layout)
    lo = layout.xy.min(axis=0)
    hi = layout.xy.max(axis=0)
    if boxes:
        b = np.asarray(boxes)
        lo = np.minimum(lo, b[:, :2].min(axis=0))
        hi = np.maximum(hi, (b[:, :2] + b[:, 2:]).max(axis=0))
    pad = max(0.8, 0.02 * float((hi - lo).max()))
    return (float(lo[0] - pad), float(hi[0] + pad), float(lo[1] - pad), float(hi[1] + pad))


def draw_plan(
    ax: Axes, layout: Layout, *, pt_per_m: float, flip_y: bool | None = None, counts: bool = True
) -> Plan:
    """Draw ``layout`` into ``ax`` (see the module docstring), sized for ``pt_per_m`` points
    per metre; ``flip_y`` None: :func:`flips_y`. Sets the limits and the equal aspect; the
    caller places ``Plan.handles`` in a legend (station entries with their count unless
    ``counts`` is False)."""
    xy = layout.xy
    lw = float(np.clip(0.07 * pt_per_m, 0.6, 1.3))
    boxes = PatchCollection(
        [Rectangle((x, y), w, h) for x, y, w, h in obstacles(layout)],
        facecolor=LAYOUT_COLORS["obstacle"],
        edgecolor="none",
        zorder=0,
    )
    ax.add_collection(boxes)
    two, one = lanes(layout)

    def collection(pairs: list[tuple[int, int, bool]], color: str, z: float) -> LineCollection:
        lines = LineCollection(
            [xy[[u, v]] for u, v, _ in pairs],
            colors=color,
            linewidths=lw,
            linestyles=["--" if s else "-" for _, _, s in pairs] or "-",
            zorder=z,
        )
        ax.add_collection(lines)
        return lines

    two_way = collection(two, LAYOUT_COLORS["two_way"], 1.0)
    one_way = collection(one, LAYOUT_COLORS["one_way"], 1.1)
    arrows = None
    if one:
        u = np.asarray([p[0] for p in one])
        v = np.asarray([p[1] for p in one])
        d = xy[v] - xy[u]
        length = np.hypot(d[:, 0], d[:, 1])
        # one arrowhead size for the layout: 0.45 of the typical edge, kept within 5…9 pt
        size = float(np.clip(0.45 * np.median(length), 5.0 / pt_per_m, 9.0 / pt_per_m))
        arrow = d / length[:, None] * np.minimum(size, 0.8 * length)[:, None]
        mid = (xy[u] + xy[v]) / 2
        arrows = ax.quiver(
            mid[:, 0],
            mid[:, 1],
            arrow[:, 0],
            arrow[:, 1],
            angles="xy",
            scale_units="xy",
            scale=1.0,
            units="xy",
            width=size / 6,  # a head only: 6 widths long, 5 wide
            headwidth=5.0,
            headlength=6.0,
            headaxislength=5.0,
            pivot="mid",
            color=LAYOUT_COLORS["one_way"],
            zorder=1.2,
        )
    plain = np.asarray([n.station is None for n in layout.nodes])
    node_s = float(np.clip(0.16 * pt_per_m, 1.0, 3.0)) ** 2
    nodes = ax.scatter(
        xy[plain, 0], xy[plain, 1], s=node_s, color=LAYOUT_COLORS["node"], lw=0, zorder=1.5
    )
    station_s = float(np.clip(0.55 * pt_per_m, 3.5, 7.5)) ** 2
    stations: dict[str, PathCollection] = {}
    handles: list[Line2D] = []
    for kind in STATION_KINDS:
        at = layout.station_nodes(kind)
        if not at.size:
            continue
        marker, color = STATION_MARKERS[kind], STATION_COLORS[kind]
        stations[kind] = ax.scatter(
            xy[at, 0],
            xy[at, 1],
            s=station_s * (1.7 if marker == "*" else 1.0),  # a star looks smaller
            marker=marker,
            color=color,
            edgecolors="0.25",
            linewidths=0.5,
            zorder=1.6,
        )
        label = STATION_LABELS[kind] + (f" ({at.size})" if counts else "")
        handles.append(
            Line2D([], [], ls="", marker=marker, ms=6, mfc=color, mec="0.25", mew=0.5, label=label)
        )
    if two:
        handles.append(Line2D([], [], color=LAYOUT_COLORS["two_way"], lw=1.2, label="two-way lane"))
    if one:
        handles.append(
            Line2D(
                [],
                [],
                color=LAYOUT_COLORS["one_way"],
                lw=1.2,
                marker=">",
                ms=4,
                label="one-way lane",
            )
        )
    if any(s for *_, s in two + one):
        handles.append(
            Line2D([], [], color="0.45", ls="--", lw=1.2, label=f"slow lane (< {SLOW:g} m/s)")
        )
    limits = plan_limits(layout)
    ax.set_xlim(limits[0], limits[1])
    ax.set_ylim(limits[2], limits[3])
    ax.set_aspect("equal")
    if flips_y(layout) if flip_y is None else flip_y:
        ax.invert_yaxis()
    ax.grid(False)
    return Plan(boxes, two_way, one_way, arrows, nodes, stations, handles, limits)


# ------------------------------------------------------------------------------ the viewer


def _points(xy: Sequence[tuple[float, float]] | Points) -> Points:
    return np.asarray(xy, dtype=np.float64).reshape(-1, 2)


class LayoutViewer:
    """One reusable Agg figure for episodes on ``inst``'s floor with ``A`` robots.

    The frame is ``size_px`` high and as wide as the layout needs (its plan at an equal scale
    plus the legend at the right). ``draw(sim)`` returns it as ``(H, W, 3)`` uint8; the plan,
    ticks and legend are drawn once, each frame redraws only the fleet and the tasks.
    """

    LEFT_PX, BOTTOM_PX, TOP_PX, GAP_PX, LEGEND_PX = 42, 28, 40, 10, 150

    def __init__(self, inst: Instance, size_px: int = 500, dispatcher: str | None = None) -> None:
        if inst.floor is None:
            raise ValueError("LayoutViewer needs an instance on a layout (inst.floor)")
        self.floor: Floor = inst.floor
        self.layout = self.floor.layout
        self.num_agents = inst.num_agents
        self.xy = np.asarray(self.layout.xy, dtype=np.float64)
        x0, x1, y0, y1 = plan_limits(self.layout)
        ah = size_px - self.BOTTOM_PX - self.TOP_PX
        aw = int(np.clip(round(ah * (x1 - x0) / (y1 - y0)), 0.5 * size_px, 3.0 * size_px))
        width = self.LEFT_PX + aw + self.GAP_PX + self.LEGEND_PX
        self.size = (width, size_px)  # (W, H) pixels
        self.fig = Figure(figsize=(width / DPI, size_px / DPI), dpi=DPI)
        self.canvas = FigureCanvasAgg(self.fig)
        ax = self.fig.add_axes(
            (self.LEFT_PX / width, self.BOTTOM_PX / size_px, aw / width, ah / size_px)
        )
        self.ax = ax
        pt_per_m = 72.0 / DPI * min(aw / (x1 - x0), ah / (y1 - y0))
        self.plan = draw_plan(ax, self.layout, pt_per_m=pt_per_m)
        ax.set_aspect("equal", adjustable="datalim")
        ax.tick_params(labelsize=7)
        for side in ("top", "right"):
            ax.spines[side].set_visible(False)

        robot_pt = float(np.clip(0.95 * pt_per_m, 7.0, 14.0))
        self.robot_m = robot_pt / pt_per_m  # a robot's side [m], for the q<n> label offset
        task_s = float(np.clip(0.5 * pt_per_m, 4.0, 8.0)) ** 2
        self.font = float(np.clip(0.5 * robot_pt, 4.0, 7.0))
        empty = np.empty((0, 2))
        self.routes = [
            ax.plot([], [], "-", lw=2.0, alpha=0.75, solid_capstyle="round", zorder=2)[0]
            for _ in range(self.num_agents)
        ]

        def tasks(marker: str, color: str, edge: str) -> Any:
            return ax.scatter(
                empty[:, 0],
                empty[:, 1],
                s=task_s,
                marker=marker,
                c=color,
                edgecolors=edge,
                linewidths=0.6,
                zorder=3,
            )

        self.queued_start = tasks("o", QUEUED_COLOR, "0.3")
        self.queued_end = tasks("X", QUEUED_COLOR, "0.3")
        self.assigned_start = tasks("o", ASSIGNED_COLOR, "0.2")
        self.assigned_end = tasks("X", ASSIGNED_COLOR, "0.2")
        self.carried_end = tasks("X", CARRIED_COLOR, "0.2")
        self.robots = ax.scatter(
            np.zeros(self.num_agents),
            np.zeros(self.num_agents),
            s=robot_pt**2,
            marker="s",
            c=[ABILITY_COLORS[0]] * self.num_agents,
            edgecolors="black",
            linewidths=0.8,
            zorder=4,
        )
        self.robot_ids = [
            ax.text(
                0,
                0,
                str(j),
                ha="center",
                va="center",
                fontsize=self.font,
                color="white",
                fontweight="bold",
                zorder=5,
            )
            for j in range(self.num_agents)
        ]
        self.robot_queues = [
            ax.text(0, 0, "", ha="left", va="bottom", fontsize=self.font * 0.95, zorder=5)
            for _ in range(self.num_agents)
        ]
        self.title = ax.set_title("", fontsize=8, loc="left")
        if dispatcher is not None:
            self.fig.text(
                0.99,
                0.985,
                f"\u25a0 {dispatcher}",
                ha="right",
                va="top",
                fontsize=9,
                fontweight="bold",
                color=dispatcher_color(dispatcher),
            )

        def proxy(marker: str, color: str, label: str, size: float = 6.0) -> Line2D:
            return Line2D([], [], ls="", marker=marker, ms=size, mfc=color, mec="0.2", label=label)

        handles = [proxy("s", c, f"robot, ability {a}") for a, c in enumerate(ABILITY_COLORS)]
        handles += [
            Line2D([], [], color="0.3", lw=2.0, label="route"),
            proxy("o", QUEUED_COLOR, "queued start"),
            proxy("X", QUEUED_COLOR, "queued end"),
            proxy("o", ASSIGNED_COLOR, "assigned start"),
            proxy("X", ASSIGNED_COLOR, "assigned end"),
            proxy("X", CARRIED_COLOR, "carried: end"),
            Line2D([], [], ls="", label="q<n>: robot's queue"),
            *self.plan.handles,
        ]
        self.legend = self.fig.legend(
            handles=handles,
            loc="upper left",
            bbox_to_anchor=((self.LEFT_PX + aw + self.GAP_PX) / width, 1 - self.TOP_PX / size_px),
            fontsize=7,
            frameon=False,
            handletextpad=0.4,
            borderaxespad=0.0,
            labelspacing=0.45,
        )
        self._dynamic: list[Any] = [
            *self.routes,
            self.queued_start,
            self.queued_end,
            self.assigned_start,
            self.assigned_end,
            self.carried_end,
            self.robots,
            *self.robot_ids,
            *self.robot_queues,
            self.title,
        ]
        for artist in self._dynamic:
            artist.set_animated(True)
        self._background: Any = None

    # -------------------------------------------------------------------------- geometry

    def _target(self, sim: ReferenceSim, agent: AgentRecord) -> int | None:
        if agent.current is None:
            return None
        task = sim.tasks[agent.current]
        return int((task.end if agent.loaded else task.start)[0])

    def position(self, sim: ReferenceSim, j: int) -> tuple[float, float]:
        """Where robot ``j`` is drawn [m]: its node, or on the edge to ``next`` after
        ``hop − left`` of the edge's ``hop`` steps (``hop``: :attr:`Floor.hop_steps` of its
        node toward its target, the steps the simulator gave the edge)."""
        agent = sim.agents[j]
        u = int(agent.pos[0])
        if agent.next < 0:
            return (float(self.xy[u, 0]), float(self.xy[u, 1]))
        target = self._target(sim, agent)
        hop = int(self.floor.hop_steps[u, target]) if target is not None else 0
        if hop <= 0:  # not the simulator's own edge: draw it halfway
            hop, done = 2, 1
        else:
            done = hop - agent.left
        p = self.xy[u] + (self.xy[agent.next] - self.xy[u]) * (done / hop)
        return (float(p[0]), float(p[1]))

    def route(self, sim: ReferenceSim, j: int) -> list[int]:
        """The nodes robot ``j`` drives through to finish its current task: from its node (the
        node ahead when on an edge) via the task's start (unless picked up) to its end; empty
        when it holds no task."""
        agent = sim.agents[j]
        if agent.current is None:
            return []
        task = sim.tasks[agent.current]
        here = int(agent.next) if agent.next >= 0 else int(agent.pos[0])
        end = int(task.end[0])
        if agent.loaded:
            return self.floor.route(here, end)
        start = int(task.start[0])
        return self.floor.route(here, start) + self.floor.route(start, end)[1:]

    # -------------------------------------------------------------------------- frames

    def draw(self, sim: ReferenceSim) -> npt.NDArray[np.uint8]:
        """Update the artists to ``sim``'s state and return the frame."""
        if sim.floor is not self.floor or len(sim.agents) != self.num_agents:
            raise ValueError(
                f"viewer is for layout {self.layout.map_id!r} with {self.num_agents} robots, got "
                f"{'the grid' if sim.floor is None else repr(sim.floor.map_id)} "
                f"with {len(sim.agents)}"
            )
        xy = self.xy

        def at(nodes: list[int]) -> Points:
            return xy[np.asarray(nodes, dtype=np.int64)].reshape(-1, 2)

        queued_start = [sim.tasks[i].start[0] for i in sim.queue]
        queued_end = [sim.tasks[i].end[0] for i in sim.queue]
        assigned_start: list[int] = []
        assigned_end: list[int] = []
        carried_end: list[int] = []
        colors, places = [], []
        pad = 0.4 * self.robot_m
        for j, agent in enumerate(sim.agents):
            color = ABILITY_COLORS[agent.ability]
            colors.append(color)
            held = ([agent.current] if agent.current is not None else []) + agent.queue
            for i in held:
                task = sim.tasks[i]
                if i == agent.current and agent.loaded:
                    carried_end.append(task.end[0])
                else:
                    assigned_start.append(task.start[0])
                    assigned_end.append(task.end[0])
            x, y = self.position(sim, j)
            places.append((x, y))
            line = self.routes[j]
            nodes = self.route(sim, j)
            if not nodes:
                line.set_data([], [])
            else:
                path = at(nodes)
                if agent.next >= 0:
                    path = np.vstack([[x, y], path])
                line.set_data(path[:, 0], path[:, 1])
                line.set_color(color)
            self.robot_ids[j].set_position((x, y))
            self.robot_queues[j].set_position((x + pad, y + pad))
            self.robot_queues[j].set_text(f"q{len(agent.queue)}")
        self.robots.set_offsets(_points(places))
        self.robots.set_facecolor(colors)
        self.queued_start.set_offsets(at(queued_start))
        self.queued_end.set_offsets(at(queued_end))
        self.assigned_start.set_offsets(at(assigned_start))
        self.assigned_end.set_offsets(at(assigned_end))
        self.carried_end.set_offsets(at(carried_end))
        status = "done" if sim.terminated else ("truncated" if sim.truncated else "")
        self.title.set_text(
            f"{self.layout.map_id}   t = {sim.t} / {sim.max_steps}   "
            f"global queue: {len(sim.queue)}\n"
            f"completed: {sim.completed} / {len(sim.tasks)}   K = {sim.K}, N = {sim.N}"
            + (f"   [{status}]" if status else "")
        )
        if self._background is None:
            self.canvas.draw()
            self._background = self.canvas.copy_from_bbox(self.fig.bbox)
        else:
            self.canvas.restore_region(self._background)
        for artist in self._dynamic:
            self.fig.draw_artist(artist)
        frame = np.asarray(self.canvas.buffer_rgba())[:, :, :3]
        return np.array(frame, dtype=np.uint8)  # copy: the buffer is reused by the next draw

    def close(self) -> None:
        self._background = None
        self.fig.clear()
