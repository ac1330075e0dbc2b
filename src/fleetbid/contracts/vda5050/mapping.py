"""The map as VDA 5050 sees it, and the order that one transport task becomes.

Every grid cell is a node. A cell with a station has the station's name as node id (the first
name in sorted order when several share a cell); any other cell is ``cell-X-Y``. A node's
position is ``origin + cell · cell_size`` metres on the map ``mapId``. Both come from an
optional ``"vda5050"`` section of the map file::

    {"name": "hall-3", "grid": [10, 10], "cell_size": 1.0, "stations": {"dock": [0, 0]},
     "vda5050": {"map_id": "hall-3", "origin": [12.5, -4.0]}}

Without it, ``mapId`` is the map's name and the origin is ``(0, 0)``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from fleetbid.contracts.errors import ConfigError
from fleetbid.contracts.vda5050 import models as m
from fleetbid.contracts.world import Cell, WorldMap, load_map


class NodeMap:
    def __init__(
        self, world: WorldMap, map_id: str | None = None, origin: tuple[float, float] = (0, 0)
    ) -> None:
        self.world = world
        self.map_id = map_id or world.name
        self.origin = (float(origin[0]), float(origin[1]))
        by_cell: dict[Cell, str] = {}
        for name in sorted(world.stations):
            by_cell.setdefault(world.stations[name], name)
        self._id: dict[Cell, str] = {}
        self._cell: dict[str, Cell] = {}
        for x in range(world.width):
            for y in range(world.height):
                node = by_cell.get((x, y), f"cell-{x}-{y}")
                self._id[(x, y)] = node
                self._cell[node] = (x, y)
                self._cell.setdefault(f"cell-{x}-{y}", (x, y))

    def node_id(self, cell: Cell) -> str:
        return self._id[cell]

    def cell(self, node_id: str) -> Cell | None:
        return self._cell.get(node_id)

    def position(self, cell: Cell) -> tuple[float, float]:
        cs = self.world.cell_size
        return (self.origin[0] + cell[0] * cs, self.origin[1] + cell[1] * cs)

    def cell_at(self, x: float, y: float) -> tuple[float, float]:
        """A position in metres as a (fractional) position in cells."""
        cs = self.world.cell_size
        return ((x - self.origin[0]) / cs, (y - self.origin[1]) / cs)

    def nearest_cell(self, x: float, y: float) -> Cell:
        cx, cy = self.cell_at(x, y)
        return (
            min(max(round(cx), 0), self.world.width - 1),
            min(max(round(cy), 0), self.world.height - 1),
        )

    def node_position(self, cell: Cell, deviation: float = 0.1) -> m.NodePosition:
        x, y = self.position(cell)
        return m.NodePosition(x=x, y=y, mapId=self.map_id, allowedDeviationXY=deviation)


def load_node_map(path: Path | None) -> NodeMap:
    world = load_map(path)
    section: Any = {}
    if path is not None:
        section = json.loads(Path(path).read_text()).get("vda5050", {})
    if not isinstance(section, dict):
        raise ConfigError("map.vda5050", "expected an object with map_id and origin")
    origin = section.get("origin", [0.0, 0.0])
    if (
        not isinstance(origin, list)
        or len(origin) != 2
        or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in origin)
    ):
        raise ConfigError("map.vda5050.origin", f"expected [x, y] metres, got {origin!r}")
    map_id = section.get("map_id")
    if map_id is not None and not isinstance(map_id, str):
        raise ConfigError("map.vda5050.map_id", f"expected a string, got {map_id!r}")
    return NodeMap(world, map_id, (float(origin[0]), float(origin[1])))


def grid_path(a: Cell, b: Cell) -> list[Cell]:
    """Cells from ``a`` to ``b`` inclusive, first along x, then along y (SPEC §3)."""
    out = [a]
    x, y = a
    while x != b[0]:
        x += 1 if b[0] > x else -1
        out.append((x, y))
    while y != b[1]:
        y += 1 if b[1] > y else -1
        out.append((x, y))
    return out


def pick_id(order_id: str) -> str:
    return f"{order_id}:pick"


def drop_id(order_id: str) -> str:
    return f"{order_id}:drop"


def node_actions(order_id: str, task_id: str, pick: bool, drop: bool) -> list[m.Action]:
    """The actions of one order node: the task's ``pick`` and/or ``drop`` (HARD, ``loadId``)."""
    param = [m.ActionParameter(key="loadId", value=task_id)]
    return [
        m.Action(
            actionType=kind,
            actionId=make_id(order_id),
            blockingType="HARD",
            actionParameters=param,
        )
        for kind, make_id, wanted in (("pick", pick_id, pick), ("drop", drop_id, drop))
        if wanted
    ]


def build_order(
    nodes: NodeMap,
    *,
    header_id: int,
    manufacturer: str,
    serial: str,
    order_id: str,
    task_id: str,
    here: Cell,
    start: Cell,
    end: Cell,
    picked: bool = False,
    version: str = m.VERSION,
    start_deviation: float = 0.1,
) -> m.Order:
    """One transport task as one order, all of it released (base, no horizon).

    The vehicle's last node → the start node with a ``pick`` action (HARD) → the end node with
    a ``drop`` action (HARD), through the grid cells between; sequence ids are even for nodes
    and odd for edges. With ``picked`` (the load is already on board) the order goes from the
    last node to the end node with the drop only. ``start_deviation``: the first node's
    allowedDeviationXY (the vehicle must be in its deviation range, VDA 5050 6.6.3.1)."""
    path = grid_path(here, end) if picked else grid_path(here, start) + grid_path(start, end)[1:]
    start_at = -1 if picked else len(grid_path(here, start)) - 1
    node_list: list[m.Node] = []
    edge_list: list[m.Edge] = []
    for i, cell in enumerate(path):
        actions = node_actions(order_id, task_id, i == start_at, i == len(path) - 1)
        node_list.append(
            m.Node(
                nodeId=nodes.node_id(cell),
                sequenceId=2 * i,
                released=True,
                nodePosition=nodes.node_position(cell, start_deviation if i == 0 else 0.1),
                actions=actions,
            )
        )
        if i > 0:
            a, b = node_list[i - 1].nodeId, node_list[i].nodeId
            edge_list.append(
                m.Edge(
                    edgeId=f"{a}>{b}",
                    sequenceId=2 * i - 1,
                    released=True,
                    startNodeId=a,
                    endNodeId=b,
                    length=nodes.world.cell_size,
                    actions=[],
                )
            )
    return m.Order(
        headerId=header_id,
        timestamp=m.timestamp(),
        version=version,
        manufacturer=manufacturer,
        serialNumber=serial,
        orderId=order_id,
        orderUpdateId=0,
        nodes=node_list,
        edges=edge_list,
    )


def task_of_order(order_id: str) -> str | None:
    """The task id an order id was made from (``{task}~{n}``), else ``None``."""
    task, sep, _ = order_id.rpartition("~")
    return task if sep and task else None
