"""Frames and animations of one reference episode (matplotlib Agg, no display needed).

A frame shows the state between two steps, i.e. what the coming dispatch round sees:

- the ``W × H`` grid, ``y`` growing upwards, one cell per unit;
- robots as squares coloured by ability (0, 1, 2), their index inside, and ``q<n>``
  beside them: the number of tasks in the robot's individual queue;
- each robot's current route as a line in its colour: the x-then-y path to its task's start
  cell and on to the end cell, or only to the end cell once the load is picked up;
- task start cells as circles and end cells as crosses, by status: queued (grey, in the global
  queue), assigned (orange, held by a robot and not yet picked up) and carried (red end cross,
  picked up); completed tasks are not drawn;
- the clock ``t`` against ``max_steps``, the global queue length, completed tasks, K and N;
- the dispatcher's name at the top right, in its colour (when the viewer is given one).

Colours come from :mod:`fleetbid.contracts.palette`, the palette the comparison figure and
the dashboard use too (ability, task status and dispatcher colours).

On a floor layout (SPEC §10, ``inst.floor``) the frame is the layout's plan instead of the grid
— lanes, one-way arrows, stations by kind — with robots on their node or part-way along their
edge and routes through the layout: :class:`~fleetbid.sim.floorplan.LayoutViewer`, which
:class:`FleetViewer` hands such an instance to.

:class:`FleetViewer` keeps one figure and updates its artists frame after frame;
:func:`render_episode` runs a classical dispatcher and writes an animated GIF and a PNG.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator
from PIL import Image

from fleetbid.contracts.palette import (
    ABILITY_COLORS,
    DISPATCHER_COLORS,
    TASK_COLORS,
    dispatcher_color,
)
from fleetbid.core.dispatchers import get_dispatcher
from fleetbid.sim.floorplan import PLAN_KEY_COLORS, LayoutViewer
from fleetbid.sim.generator import scenario_config
from fleetbid.sim.metrics import reference_metrics
from fleetbid.sim.reference import ReferenceSim
from fleetbid.sim.types import Instance

QUEUED_COLOR = TASK_COLORS["queued"]
ASSIGNED_COLOR = TASK_COLORS["assigned"]
CARRIED_COLOR = TASK_COLORS["picked_up"]
FRAME_PX = 500
DPI = 100
GIF_COLORS = 64
KEY_COLORS = (
    "white",
    "black",
    "0.2",
    "0.3",
    "0.88",
    QUEUED_COLOR,
    ASSIGNED_COLOR,
    CARRIED_COLOR,
    *ABILITY_COLORS,
    *DISPATCHER_COLORS.values(),
)
RANDOM_STREAM = 3  # rng stream of the random dispatcher: default_rng([seed, episode, 3])

Points = npt.NDArray[np.float64]


def _points(cells: Sequence[tuple[int, ...]]) -> Points:
    return np.asarray(cells, dtype=np.float64).reshape(-1, 2)


def _leg(a: tuple[float, float], b: tuple[float, float]) -> list[tuple[float, float]]:
    """The x-then-y path from ``a`` to ``b`` (report Fig. 7), corner included."""
    return [a, (b[0], a[1]), b]


class FleetViewer:
    """One reusable Agg figure for episodes on a ``W × H`` grid with ``A`` robots.

    ``draw(sim)`` returns the frame as a ``(size_px, size_px, 3)`` uint8 array; ``dispatcher``
    (a name) is written at the top right in its palette colour. On a layout (``inst.floor``)
    it draws with a :class:`~fleetbid.sim.floorplan.LayoutViewer` (``self.floorplan``), whose
    frame is ``size_px`` high and as wide as the layout needs.
    """

    def __init__(
        self, inst: Instance, size_px: int = FRAME_PX, dispatcher: str | None = None
    ) -> None:
        self.floorplan: LayoutViewer | None = None
        self.key_colors: tuple[str, ...] = KEY_COLORS  # the colours a GIF keeps exactly
        if inst.floor is not None:
            self.floorplan = LayoutViewer(inst, size_px, dispatcher)
            self.fig, self.canvas, self.ax = (
                self.floorplan.fig,
                self.floorplan.canvas,
                self.floorplan.ax,
            )
            self.num_agents = inst.num_agents
            self.key_colors = KEY_COLORS + PLAN_KEY_COLORS
            return
        self.width, self.height = inst.grid
        self.num_agents = inst.num_agents
        self.size_px = size_px
        self.fig = Figure(figsize=(size_px / DPI, size_px / DPI), dpi=DPI)
        self.canvas = FigureCanvasAgg(self.fig)
        ax = self.fig.add_axes((0.09, 0.2, 0.86, 0.7))
        self.ax = ax
        w, h = self.width, self.height
        ax.set_xlim(-0.5, w - 0.5)
        ax.set_ylim(-0.5, h - 0.5)
        ax.set_aspect("equal")
        ax.set_xticks(np.arange(-0.5, w, 1.0), minor=True)
        ax.set_yticks(np.arange(-0.5, h, 1.0), minor=True)
        ax.xaxis.set_major_locator(MaxNLocator(nbins=min(w, 11), integer=True))
        ax.yaxis.set_major_locator(MaxNLocator(nbins=min(h, 11), integer=True))
        ax.grid(which="minor", color="0.88", linewidth=0.6)
        ax.tick_params(which="minor", length=0)
        ax.tick_params(labelsize=7)

        cell_pt = 72.0 * size_px * 0.7 / max(w, h) / DPI  # one cell in points, about
        robot_s = (0.6 * cell_pt) ** 2
        task_s = (0.32 * cell_pt) ** 2
        self.font = float(np.clip(0.28 * cell_pt, 4.0, 9.0))
        empty = np.empty((0, 2))
        self.routes = [
            ax.plot([], [], "-", lw=1.6, alpha=0.7, solid_capstyle="round", zorder=2)[0]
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
            s=robot_s,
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
            ax.text(0, 0, "", ha="left", va="bottom", fontsize=self.font * 0.9, zorder=5)
            for _ in range(self.num_agents)
        ]
        self.title = ax.set_title("", fontsize=9, loc="left")
        if dispatcher is not None:
            self.fig.text(
                0.97,
                0.985,
                f"\u25a0 {dispatcher}",
                ha="right",
                va="top",
                fontsize=9,
                fontweight="bold",
                color=dispatcher_color(dispatcher),
            )

        def proxy(marker: str, color: str, label: str, size: float = 7.0) -> Line2D:
            return Line2D([], [], ls="", marker=marker, ms=size, mfc=color, mec="0.2", label=label)

        handles = [proxy("s", c, f"robot, ability {a}") for a, c in enumerate(ABILITY_COLORS)]
        handles += [
            Line2D([], [], color="0.3", lw=1.6, label="route"),
            proxy("o", QUEUED_COLOR, "queued start"),
            proxy("X", QUEUED_COLOR, "queued end"),
            proxy("o", ASSIGNED_COLOR, "assigned start"),
            proxy("X", ASSIGNED_COLOR, "assigned end"),
            proxy("X", CARRIED_COLOR, "carried: end"),
            Line2D([], [], ls="", label="q<n>: robot's queue"),
        ]
        self.fig.legend(
            handles=handles,
            loc="lower center",
            ncol=3,
            fontsize=7,
            frameon=False,
            bbox_to_anchor=(0.5, 0.0),
            handletextpad=0.4,
            columnspacing=1.2,
        )

        # Blitting: the grid, ticks and legend are drawn once into a background; each frame
        # restores it and draws only these artists, in z-order.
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

    def draw(self, sim: ReferenceSim) -> npt.NDArray[np.uint8]:
        """Update the artists to ``sim``'s state and return the frame."""
        if self.floorplan is not None:
            return self.floorplan.draw(sim)
        if (
            sim.floor is not None
            or sim.inst.grid != (self.width, self.height)
            or len(sim.agents) != self.num_agents
        ):
            raise ValueError(
                f"viewer is for a {self.width} x {self.height} grid with {self.num_agents} robots, "
                f"got {sim.inst.width} x {sim.inst.height} with {len(sim.agents)}"
            )
        queued_start: list[tuple[int, ...]] = []
        queued_end: list[tuple[int, ...]] = []
        for i in sim.queue:
            queued_start.append(sim.tasks[i].start)
            queued_end.append(sim.tasks[i].end)
        assigned_start: list[tuple[int, ...]] = []
        assigned_end: list[tuple[int, ...]] = []
        carried_end: list[tuple[int, ...]] = []
        colors = []
        pad = 0.3
        for j, agent in enumerate(sim.agents):
            color = ABILITY_COLORS[agent.ability]
            colors.append(color)
            held = ([agent.current] if agent.current is not None else []) + agent.queue
            for i in held:
                task = sim.tasks[i]
                if i == agent.current and agent.loaded:
                    carried_end.append(task.end)
                else:
                    assigned_start.append(task.start)
                    assigned_end.append(task.end)
            route = self.routes[j]
            if agent.current is None:
                route.set_data([], [])
            else:
                task = sim.tasks[agent.current]
                pos = (float(agent.pos[0]), float(agent.pos[1]))
                end = (float(task.end[0]), float(task.end[1]))
                if agent.loaded:
                    path = _leg(pos, end)
                else:
                    start = (float(task.start[0]), float(task.start[1]))
                    path = _leg(pos, start) + _leg(start, end)[1:]
                xy = np.asarray(path)
                route.set_data(xy[:, 0], xy[:, 1])
                route.set_color(color)
            x, y = agent.pos
            self.robot_ids[j].set_position((x, y))
            self.robot_queues[j].set_position((x + pad, y + pad))
            self.robot_queues[j].set_text(f"q{len(agent.queue)}")
        self.robots.set_offsets(_points([a.pos for a in sim.agents]))
        self.robots.set_facecolor(colors)
        self.queued_start.set_offsets(_points(queued_start))
        self.queued_end.set_offsets(_points(queued_end))
        self.assigned_start.set_offsets(_points(assigned_start))
        self.assigned_end.set_offsets(_points(assigned_end))
        self.carried_end.set_offsets(_points(carried_end))
        status = "done" if sim.terminated else ("truncated" if sim.truncated else "")
        self.title.set_text(
            f"t = {sim.t} / {sim.max_steps}   global queue: {len(sim.queue)}\n"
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
        if self.floorplan is not None:
            self.floorplan.close()
            return
        self._background = None
        self.fig.clear()


def render_frame(sim: ReferenceSim, viewer: FleetViewer | None = None) -> npt.NDArray[np.uint8]:
    """``(500, 500, 3)`` uint8 frame of ``sim`` (on a layout 500 high, as wide as the layout
    needs); pass a ``viewer`` to reuse its figure."""
    return (viewer if viewer is not None else FleetViewer(sim.inst)).draw(sim)


def write_gif(
    frames: Sequence[npt.NDArray[np.uint8]],
    path: str | Path,
    fps: float,
    key_colors: Sequence[str] = KEY_COLORS,
) -> None:
    """Animated GIF, looping, with one shared palette of :data:`GIF_COLORS` colours.

    The palette holds the viewer's own colours exactly (``key_colors``, by default the grid's
    :data:`KEY_COLORS`, so that small markers keep their colour) plus median-cut colours of
    up to 8 frames spread over the episode; one palette for all frames keeps colours stable (no
    flicker) and the file small.
    """
    if not frames:
        raise ValueError("frames: need at least one frame")
    picks = np.unique(np.linspace(0, len(frames) - 1, min(len(frames), 8)).round().astype(int))
    sample = Image.fromarray(np.concatenate([frames[i] for i in picks], axis=0))
    key = [round(255 * v) for c in key_colors for v in to_rgb(c)]
    rest = sample.quantize(colors=GIF_COLORS - len(key_colors), method=Image.Quantize.MEDIANCUT)
    colors = key + (rest.getpalette() or [])[: 3 * (GIF_COLORS - len(key_colors))]
    palette = Image.new("P", (1, 1))
    palette.putpalette(colors + colors[:3] * (256 - len(colors) // 3))
    images = [
        Image.fromarray(f).quantize(palette=palette, dither=Image.Dither.NONE) for f in frames
    ]
    images[0].save(
        path,
        save_all=True,
        append_images=images[1:],
        duration=max(round(1000 / fps), 20),
        loop=0,
    )


def render_episode(
    inst: Instance,
    lookahead: int,
    queue: int,
    max_steps: int | None,
    dispatcher_name: str,
    seed: int,
    gif_path: str | Path,
    png_path: str | Path,
    *,
    episode: int = 0,
    rng: np.random.Generator | None = None,
    fps: float = 4.0,
    max_frames: int = 300,
    size_px: int = FRAME_PX,
) -> dict[str, Any]:
    """Run ``inst`` with a classical dispatcher and write an animated GIF and the last frame.

    ``max_steps`` ``None`` means the default horizon (SPEC §3). The random dispatcher draws
    from ``rng``, by default ``np.random.default_rng([seed, episode, 3])``.

    The GIF has ``min(steps + 1, max_frames)`` frames of ``size_px × size_px`` pixels (on a
    layout ``size_px`` high and as wide as the layout needs): the state before the first step,
    after every step, evenly thinned to ``max_frames`` if the episode is longer (the first and
    the final state always included). The PNG is the final state. Returns ``gif``, ``png``
    (paths as strings), ``frames``, ``steps``, ``size`` (``[width, height]`` in pixels),
    ``dispatcher``, ``seed``, ``episode`` and ``metrics`` (SPEC §4).
    """
    if max_frames < 1:
        raise ValueError(f"max_frames: must be >= 1, got {max_frames}")
    if fps <= 0:
        raise ValueError(f"fps: must be > 0, got {fps}")
    dispatcher = get_dispatcher(dispatcher_name)
    horizon = (
        max_steps if max_steps is not None else scenario_config(inst, lookahead, queue).horizon
    )
    gen = rng if rng is not None else np.random.default_rng([seed, episode, RANDOM_STREAM])

    # Run once to learn the length, then replay the recorded bids to draw the chosen states.
    sim = ReferenceSim(inst, lookahead, queue, horizon)
    bids = []
    while not sim.done:
        b = np.asarray(dispatcher(sim.view(), gen), dtype=np.int64)
        bids.append(b)
        sim.step(b)
    metrics = reference_metrics(sim)
    steps = sim.t
    count = min(steps + 1, max_frames)
    keep = set(np.linspace(0, steps, count).round().astype(int).tolist())

    viewer = FleetViewer(inst, size_px=size_px, dispatcher=dispatcher_name)
    replay = ReferenceSim(inst, lookahead, queue, horizon)
    frames = [viewer.draw(replay)] if 0 in keep else []
    for s, b in enumerate(bids, start=1):
        replay.step(b)
        if s in keep:
            frames.append(viewer.draw(replay))
    viewer.close()

    gif, png = Path(gif_path), Path(png_path)
    for p in (gif, png):
        p.parent.mkdir(parents=True, exist_ok=True)
    write_gif(frames, gif, fps, viewer.key_colors)
    Image.fromarray(frames[-1]).save(png)
    return {
        "gif": str(gif),
        "png": str(png),
        "frames": len(frames),
        "steps": steps,
        "size": [int(frames[-1].shape[1]), int(frames[-1].shape[0])],
        "dispatcher": dispatcher_name,
        "seed": seed,
        "episode": episode,
        "metrics": metrics,
    }
