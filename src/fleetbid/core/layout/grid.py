"""``grid:WxH``: the report's empty grid (SPEC §2) as a layout.

Node ``cell-x-y`` stands at ``(x, y)`` metres (1 m cells) with index ``y · W + x``; each cell has
two-way edges to its four neighbours. A cell's out-edges are listed x moves first (``x + 1``,
``x − 1``, then ``y + 1``, ``y − 1``), so :meth:`Layout.route`'s tie rule walks SPEC §3's
x-then-y path, and every travel time is the Manhattan distance.
"""

from __future__ import annotations

from fleetbid.core.layout.model import Edge, Layout, LayoutError, Node

__all__ = ["cell_id", "grid_layout"]


def cell_id(x: int, y: int) -> str:
    """The node id of cell ``(x, y)``."""
    return f"cell-{x}-{y}"


def grid_layout(width: int, height: int) -> Layout:
    """The empty ``width × height`` grid, map id ``grid:WxH``."""
    for field, value in (("width", width), ("height", height)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise LayoutError(f"grid {field}", f"must be a whole number ≥ 1, got {value!r}")
    nodes = [Node(cell_id(x, y), float(x), float(y)) for y in range(height) for x in range(width)]
    edges = []
    for y in range(height):
        for x in range(width):
            here = cell_id(x, y)
            for nx, ny in ((x + 1, y), (x - 1, y), (x, y + 1), (x, y - 1)):
                if 0 <= nx < width and 0 <= ny < height:
                    edges.append(Edge(here, cell_id(nx, ny), 1.0))
    return Layout(f"grid:{width}x{height}", nodes, edges, grid=(width, height))
