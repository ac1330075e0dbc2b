"""Draw the shipped layouts for the docs: docs/img/layout-fleetbid-warehouse.png and
docs/img/layout-mapd-warehouse.png.

    .venv/bin/python scripts/draw_layouts.py [OUT_DIR]

Nodes are small dots, two-way lanes grey lines, one-way lanes blue arrows, edges capped below
1 m/s dashed; stations are drawn by kind. The rack rows of fleetbid's warehouse are grey blocks; the
MAPD warehouse is drawn with y pointing down (row 0 of the map file at the top, as its node ids
count, see fleetbid.core.layout.movingai), its blocked cells as grey squares.
"""

from __future__ import annotations

import sys
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle

from fleetbid.core.layout import design, load_layout
from fleetbid.core.layout.model import Layout

ROOT = Path(__file__).resolve().parents[1]
SLOW = 1.0  # edges capped below this [m/s] are drawn dashed
KIND_STYLE = {  # kind → (marker, colour, label)
    "pickup": ("s", "#0072b2", "pickup"),
    "drop": ("v", "#d55e00", "drop"),
    "both": ("D", "#cc79a7", "pickup + drop"),
    "charger": ("P", "#009e73", "charger"),
    "park": ("o", "#e69f00", "park"),
}


def draw(layout: Layout, path: Path, *, racks: list[Rectangle], flip_y: bool, size: tuple) -> None:
    fig = Figure(figsize=size, dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    for rect in racks:
        ax.add_patch(rect)
    pairs = {(e.start, e.end) for e in layout.edges}
    xy = {n.id: (n.x, n.y) for n in layout.nodes}
    drawn: set[tuple[str, str]] = set()
    for e in layout.edges:
        (x0, y0), (x1, y1) = xy[e.start], xy[e.end]
        style = "--" if e.max_speed is not None and e.max_speed < SLOW else "-"
        if (e.end, e.start) in pairs:
            if (e.end, e.start) in drawn:
                continue
            drawn.add((e.start, e.end))
            ax.plot([x0, x1], [y0, y1], style, color="#9a9a9a", lw=1.0, zorder=1)
        else:
            ax.annotate(
                "",
                xy=(x1, y1),
                xytext=(x0, y0),
                arrowprops={
                    "arrowstyle": "-|>",
                    "color": "#3a6ea5",
                    "lw": 1.0,
                    "linestyle": style,
                    "shrinkA": 2,
                    "shrinkB": 2,
                    "mutation_scale": 8,
                },
                zorder=2,
            )
    plain = [n for n in layout.nodes if n.station is None]
    ax.scatter([n.x for n in plain], [n.y for n in plain], s=5, color="#444444", zorder=3)
    handles = []
    for kind, (marker, colour, label) in KIND_STYLE.items():
        at = [n for n in layout.nodes if n.station is not None and n.station.kind == kind]
        if not at:
            continue
        ax.scatter(
            [n.x for n in at],
            [n.y for n in at],
            s=40,
            marker=marker,
            color=colour,
            edgecolors="white",
            linewidths=0.5,
            zorder=4,
        )
        handles.append(
            Line2D([], [], ls="", marker=marker, color=colour, label=f"{label} ({len(at)})")
        )
    handles.append(Line2D([], [], color="#9a9a9a", label="two-way lane"))
    if any((e.end, e.start) not in pairs for e in layout.edges):
        handles.append(
            Line2D([], [], color="#3a6ea5", marker=">", markersize=5, label="one-way lane")
        )
    if any(e.max_speed is not None and e.max_speed < SLOW for e in layout.edges):
        handles.append(
            Line2D([], [], color="#777777", ls="--", label=f"slow edge (< {SLOW:g} m/s)")
        )
    ax.legend(
        handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False
    )
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]" + (" (down: map rows)" if flip_y else ""))
    if flip_y:
        ax.invert_yaxis()
    f = design.figures(layout)
    ax.set_title(
        f"{layout.map_id}: {f['nodes']} nodes, {f['edges']} edges, "
        f"{sum(f['stations'].values())} stations, one-way {100 * f['one_way_share']:.0f} %",
        fontsize=10,
    )
    ax.grid(False)
    fig.tight_layout()
    fig.savefig(path)


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    floor = load_layout("fleetbid-warehouse")
    racks = [
        Rectangle(
            (2.5 + 3 * r - 0.9, design.AISLE_Y[0] - 0.4),
            1.8,
            design.AISLE_Y[-1] - design.AISLE_Y[0] + 0.8,
            color="#dddddd",
            zorder=0,
        )
        for r in range(design.AISLES + 1)
    ]
    draw(floor, out / "layout-fleetbid-warehouse.png", racks=racks, flip_y=False, size=(10, 6.4))
    mapd = load_layout("mapd-warehouse")
    assert mapd.grid is not None
    free = {(int(n.x), int(n.y)) for n in mapd.nodes}
    w, h = mapd.grid
    blocks = [
        Rectangle((x - 0.5, y - 0.5), 1, 1, color="#bbbbbb", zorder=0)
        for y in range(h)
        for x in range(w)
        if (x, y) not in free
    ]
    draw(mapd, out / "layout-mapd-warehouse.png", racks=blocks, flip_y=True, size=(10, 5.4))


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "docs" / "img")
