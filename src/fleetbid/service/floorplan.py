"""The floor the service dispatches on: the report's grid of ``--map``, or a layout (SPEC §10).

A :class:`FloorPlan` answers what the handlers ask of the floor, on both: where a task's
``start``/``end`` is (:meth:`FloorPlan.resolve`: a cell ``[x, y]`` or a station name on the
grid; a station name, a node id, or — on ``grid:*`` layouts only — a cell on a layout), how far
two places are apart in steps, and where a robot stands.

On the grid (no layout: the service as it always was) places are cells and distances
Manhattan. On a layout places are nodes; the plan holds the core's
:class:`~fleetbid.core.floor.Floor` of the fleet's speed, whose travel times every dispatcher
uses (``AuctionView(floor=…)``, positions as node indices of shape ``(…, 1)``).

Lookup order of a name on a layout: a station name first, then a node id.

A fleet of mixed speeds (a robot's own ``speed``: a VDA 5050 factsheet's ``speedMax``, a robot
agent's ``--speed``) shares the one clock of the fleet's speed; :meth:`FloorPlan.floor_at`
gives each speed class its floor (built once per speed, on that clock), whose travel times
the dispatchers use for that robot (``AuctionView(agent_floors=…)``). On the grid every robot
moves one cell a step, as in the report.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import numpy as np

from fleetbid.contracts.errors import ConfigError
from fleetbid.contracts.world import WorldMap
from fleetbid.core.floor import Floor
from fleetbid.core.layout import UNREACHABLE, Layout, LayoutError, cell_id, grid_layout, read_json
from fleetbid.core.layout.fleetbid_json import to_dict

__all__ = ["MAX_NODE_ID", "FloorPlan", "Place", "layout_of_world"]

MAX_NODE_ID = 128  # the node columns of the database (task.start_node, amr.node)


@dataclass(frozen=True)
class Place:
    """A task's start or end: ``cell`` (the grid cell; on a layout the node's rounded
    coordinates), the station name if one was named, and on a layout the node (index, id)
    and its coordinates [m]."""

    cell: tuple[int, int]
    station: str | None = None
    node: int | None = None
    node_id: str | None = None
    xy: tuple[float, float] | None = None


def layout_of_world(world: WorldMap) -> Layout:
    """The grid map as a layout (``GET /api/layout`` on the grid): ``grid:WxH`` with the map's
    named stations as stations of kind ``both`` (a cell with several names keeps the first)."""
    base = grid_layout(world.width, world.height)
    if not world.stations:
        return base
    names: dict[str, str] = {}
    for name, (x, y) in world.stations.items():
        names.setdefault(cell_id(x, y), name)
    from fleetbid.core.layout import Node, Station

    nodes = [
        Node(n.id, n.x, n.y, Station(names[n.id], "both")) if n.id in names else n
        for n in base.nodes
    ]
    return Layout(base.map_id, nodes, base.edges, name=world.name, grid=base.grid)


class FloorPlan:
    """The grid of ``world`` (``layout`` None) or a layout with its version and its floor."""

    def __init__(
        self,
        world: WorldMap,
        layout: Layout | None = None,
        speed: float = 1.0,
        version: int | None = None,
        source: str | None = None,
    ) -> None:
        self.world = world
        self.layout = layout
        self.version = version
        self.source = source
        self.floor: Floor | None = None
        self._json: dict[str, Any] | None = None
        self._classes: dict[float, Floor] = {}
        if layout is not None:
            for node in layout.nodes:
                if len(node.id) > MAX_NODE_ID:
                    raise LayoutError(
                        f"node {node.id[:40]!r}…", f"ids longer than {MAX_NODE_ID} characters"
                    )
            self.floor = Floor.from_layout(layout, speed, source=source)

    # ------------------------------------------------------------------ what it is

    @property
    def on_layout(self) -> bool:
        return self.layout is not None

    @property
    def map_id(self) -> str:
        if self.layout is not None:
            return self.layout.map_id
        return f"grid:{self.world.width}x{self.world.height}"

    @property
    def grid(self) -> tuple[int, int]:
        """``(W, H)`` of an ``AuctionView``: the grid, a grid layout's size, else the nodes'
        bounding box in whole metres (only observations of the grid read it)."""
        if self.layout is None:
            return self.world.grid
        if self.layout.grid is not None:
            return self.layout.grid
        top = np.ceil(self.layout.xy.max(axis=0)).astype(int) + 1
        return (max(int(top[0]), 1), max(int(top[1]), 1))

    def layout_json(self) -> dict[str, Any]:
        """fleetbid's layout JSON of the floor (on the grid: :func:`layout_of_world`); built
        once, not to be changed."""
        if self._json is None:
            self._json = to_dict(
                self.layout if self.layout is not None else layout_of_world(self.world)
            )
        return self._json

    def registered_extra(self) -> dict[str, Any]:
        """What a ``registered`` reply adds on a layout: the layout, its version and the speed
        of the clock (1 m per step at ``step_speed``)."""
        if self.layout is None or self.floor is None:
            return {}
        return {
            "layout": self.layout_json(),
            "layout_version": self.version,
            "step_speed": self.floor.clock_speed,
        }

    def floor_at(self, speed: float | None) -> Floor | None:
        """The floor of robots of ``speed`` [m/s] on the fleet's clock (None: the fleet's
        speed; on the grid None)."""
        if self.floor is None or speed is None or float(speed) == self.floor.speed:
            return self.floor
        key = float(speed)
        floor = self._classes.get(key)
        if floor is None:
            floor = self._classes[key] = self.floor.with_speed(key)
        return floor

    def announce_extra(self) -> dict[str, Any]:
        """What a round's ``announce`` adds on a layout: its mapId and version."""
        if self.layout is None:
            return {}
        return {"map_id": self.layout.map_id, "layout_version": self.version}

    def place_of(self, i: int) -> Place:
        """The place of node index ``i``."""
        return self._node_place(int(i))

    # ------------------------------------------------------------------ places

    def _node_place(self, i: int, station: str | None = None) -> Place:
        assert self.layout is not None
        node = self.layout.nodes[i]
        return Place((round(node.x), round(node.y)), station, i, node.id, (node.x, node.y))

    def node_place(self, node_id: str) -> Place | None:
        """The place of a node id (``None``: no such node, or on the grid)."""
        if self.layout is None or node_id not in self.layout.index:
            return None
        return self._node_place(self.layout.index[node_id])

    def resolve(self, where: Any) -> Place:
        """``where`` of a request (a station name, a node id, a cell ``[x, y]``) → its
        :class:`Place`; ``ValueError`` saying why not."""
        if self.layout is None:
            cell, station = self.world.resolve(where)
            return Place(cell, station)
        layout = self.layout
        if isinstance(where, str):
            if where in layout.stations:
                return self._node_place(layout.stations[where], where)
            if where in layout.index:
                return self._node_place(layout.index[where])
            raise ValueError(
                f"no station or node {where!r} on layout {layout.map_id!r} "
                f"({len(layout.stations)} stations, {len(layout)} nodes; GET /api/layout)"
            )
        if (
            isinstance(where, list | tuple)
            and len(where) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) for v in where)
        ):
            if layout.grid is None:
                raise ValueError(
                    f"cells [x, y] name places on grid layouts only; layout {layout.map_id!r} "
                    "takes a station name or a node id"
                )
            node = cell_id(int(where[0]), int(where[1]))
            if node not in layout.index:
                raise ValueError(
                    f"cell [{where[0]}, {where[1]}] is no node of layout {layout.map_id!r}"
                )
            return self._node_place(layout.index[node])
        raise ValueError(
            f"expected a station name or a node id, got {json.dumps(where, default=str)}"
        )

    def travel(self, a: Place, b: Place) -> int:
        """Steps from ``a`` to ``b``: Manhattan on the grid, the floor's travel time on a
        layout (``UNREACHABLE`` when no route leads there)."""
        if self.floor is None or a.node is None or b.node is None:
            return abs(a.cell[0] - b.cell[0]) + abs(a.cell[1] - b.cell[1])
        return int(self.floor.travel[a.node, b.node])

    def check_pair(self, a: Place, b: Place) -> None:
        """``ValueError`` when no route leads from ``a`` to ``b``."""
        if self.travel(a, b) >= UNREACHABLE:
            raise ValueError(f"no route leads from {a.node_id!r} to {b.node_id!r}")

    def index(self, node_id: str | None) -> int | None:
        if self.layout is None or node_id is None:
            return None
        return self.layout.index.get(node_id)

    def nearest(self, x: float, y: float) -> int:
        """The index of the node nearest to ``(x, y)`` [m] (the first on ties)."""
        assert self.layout is not None
        d = np.hypot(self.layout.xy[:, 0] - x, self.layout.xy[:, 1] - y)
        return int(np.argmin(d))

    def on_floor(self, x: float, y: float, margin: float = 1.0) -> bool:
        """Is ``(x, y)`` [m] within the nodes' bounding box (plus ``margin``)?"""
        assert self.layout is not None
        lo = self.layout.xy.min(axis=0) - margin
        hi = self.layout.xy.max(axis=0) + margin
        return bool(lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1])


def read_stored(data: str, where: str) -> Layout:
    """The layout of a stored ``layout.data`` (fleetbid's layout JSON)."""
    try:
        return read_json(json.loads(data))
    except (ValueError, LayoutError) as exc:
        raise ConfigError(where, f"the stored layout cannot be read ({exc})") from None
