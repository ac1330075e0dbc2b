"""Draw the shipped layouts for the docs: docs/img/layout-fleetbid-warehouse.png,
docs/img/layout-mapd-warehouse.png, and docs/img/render-fleetbid-warehouse.png (a frame of
``fleetbid render --layout fleetbid-warehouse`` mid-episode).

    .venv/bin/python scripts/draw_layouts.py [OUT_DIR] [--only layouts|render]

The drawing is fleetbid.sim.floorplan's, the one ``fleetbid render`` animates on: nodes are small
dots, two-way lanes grey lines, one-way lanes blue lines with an arrow at their middle, lanes
capped below 1 m/s dashed; stations are drawn by kind. The rack rows of fleetbid's warehouse
and the blocked cells of the MAPD warehouse are grey blocks; the MAPD warehouse is drawn with y
pointing down (row 0 of the map file at the top, as its node ids count, see
fleetbid.core.layout.movingai).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from PIL import Image

from fleetbid.core.dispatchers import get_dispatcher
from fleetbid.core.layout import design, load_layout
from fleetbid.core.layout.model import Layout
from fleetbid.sim.floorplan import draw_plan, flips_y, plan_limits
from fleetbid.sim.generator import generate
from fleetbid.sim.reference import ReferenceSim
from fleetbid.sim.types import EnvConfig
from fleetbid.sim.viewer import FleetViewer

ROOT = Path(__file__).resolve().parents[1]
DPI = 110
#: The episode of the render picture: 8 robots, 30 tasks, Hungarian, seed 1, after 64 steps.
RENDER_AGENTS, RENDER_TASKS, RENDER_SEED, RENDER_STEPS = 8, 30, 1, 64
RENDER_DISPATCHER = "hungarian"


def draw(layout: Layout, path: Path, *, size: tuple[float, float]) -> None:
    fig = Figure(figsize=size, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    x0, x1, y0, y1 = plan_limits(layout)
    # points per metre of the axes (about: the layout engine takes the legend's room afterwards)
    pt_per_m = 72.0 * min(0.7 * size[0] / (x1 - x0), 0.8 * size[1] / (y1 - y0))
    plan = draw_plan(ax, layout, pt_per_m=pt_per_m)
    ax.legend(
        handles=plan.handles,
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        fontsize=8,
        frameon=False,
    )
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]" + (" (down: map rows)" if flips_y(layout) else ""))
    f = design.figures(layout)
    ax.set_title(
        f"{layout.map_id}: {f['nodes']} nodes, {f['edges']} edges, "
        f"{sum(f['stations'].values())} stations, one-way {100 * f['one_way_share']:.0f} %",
        fontsize=10,
    )
    fig.savefig(path)


def draw_render(path: Path, size_px: int = 560) -> None:
    """A frame of the episode ``RENDER_*`` on the fleetbid warehouse, mid-episode."""
    cfg = EnvConfig(layout="fleetbid-warehouse", num_agents=RENDER_AGENTS, num_tasks=RENDER_TASKS)
    inst = generate(cfg, RENDER_SEED, 0)
    sim = ReferenceSim(inst, cfg.lookahead, cfg.queue, cfg.horizon)
    dispatcher = get_dispatcher(RENDER_DISPATCHER)
    rng = np.random.default_rng([RENDER_SEED, 0, 3])
    for _ in range(RENDER_STEPS):
        sim.step(np.asarray(dispatcher(sim.view(), rng), dtype=np.int64))
    viewer = FleetViewer(inst, size_px=size_px, dispatcher=RENDER_DISPATCHER)
    Image.fromarray(viewer.draw(sim)).save(path, optimize=True)
    viewer.close()


def main(out: Path, only: str | None = None) -> None:
    out.mkdir(parents=True, exist_ok=True)
    if only in (None, "layouts"):
        draw(
            load_layout("fleetbid-warehouse"), out / "layout-fleetbid-warehouse.png", size=(10, 6.4)
        )
        draw(load_layout("mapd-warehouse"), out / "layout-mapd-warehouse.png", size=(10, 5.4))
    if only in (None, "render"):
        draw_render(out / "render-fleetbid-warehouse.png")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", nargs="?", type=Path, default=ROOT / "docs" / "img")
    parser.add_argument("--only", choices=("layouts", "render"))
    args = parser.parse_args()
    main(args.out, args.only)
