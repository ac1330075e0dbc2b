"""VDA 5050 on a floor layout (SPEC §10): the layout's nodes as the master sees them, and the
order one transport task becomes on it.

:class:`LayoutNodes` stands in for the grid's :class:`~fleetbid.contracts.vda5050.mapping.
NodeMap` when the service runs on a layout: the master's "cells" are then the nodes'
coordinates in metres (a vehicle's ``agvPosition`` is one already), node ids are the layout's
own, and ``mapId`` is the layout's ``map_id``.

:func:`build_layout_order` makes an order of the real route: the floor's quickest route from the
vehicle's node to the task's start (``pick``, HARD) and on to its end (``drop``, HARD), each
node with its coordinates, the layout's ``mapId`` and ``allowedDeviationXY`` (the standard's
spelling), each edge with the layout edge's ``length`` and ``maxSpeed`` and the id
``<start>-><end>`` (what fleetbid's LIF writer names edges). Sequence ids: even for nodes, odd
for edges; everything released (base, no horizon).
"""

from __future__ import annotations

import numpy as np

from fleetbid.contracts.vda5050 import models as m
from fleetbid.contracts.vda5050.mapping import NodeMap, node_actions
from fleetbid.core.floor import Floor
from fleetbid.core.layout import Layout
from fleetbid.service.robots import Report

__all__ = ["NODE_DEVIATION_M", "LayoutNodes", "build_layout_order", "place_vehicle"]

NODE_DEVIATION_M = 0.1  # allowedDeviationXY of the nodes after the first


class LayoutNodes(NodeMap):
    """The layout's nodes for the master controller; its "cells" are node coordinates [m]."""

    def __init__(self, floor: Floor) -> None:  # no grid: NodeMap's tables are not built
        self.floor = floor
        self.layout: Layout = floor.layout
        self.map_id = floor.layout.map_id
        self.origin = (0.0, 0.0)
        self._at: dict[tuple[float, float], str] = {}
        for node in floor.layout.nodes:
            self._at.setdefault((node.x, node.y), node.id)

    def node_id(self, cell: tuple[float, float]) -> str:
        """The node at ``cell`` (its coordinates), else the nearest one."""
        found = self._at.get((float(cell[0]), float(cell[1])))
        return found if found is not None else self.layout.nodes[self.nearest(*cell)].id

    def cell(self, node_id: str) -> tuple[float, float] | None:  # type: ignore[override]
        i = self.layout.index.get(node_id)
        if i is None:
            return None
        node = self.layout.nodes[i]
        return (node.x, node.y)

    def position(self, cell: tuple[float, float]) -> tuple[float, float]:
        return (float(cell[0]), float(cell[1]))

    def cell_at(self, x: float, y: float) -> tuple[float, float]:
        return (x, y)

    def nearest(self, x: float, y: float) -> int:
        xy = self.layout.xy
        return int(np.argmin(np.hypot(xy[:, 0] - x, xy[:, 1] - y)))

    def nearest_cell(self, x: float, y: float) -> tuple[float, float]:  # type: ignore[override]
        node = self.layout.nodes[self.nearest(x, y)]
        return (node.x, node.y)

    def node_position(
        self, cell: tuple[float, float], deviation: float = NODE_DEVIATION_M
    ) -> m.NodePosition:
        return m.NodePosition(
            x=float(cell[0]), y=float(cell[1]), mapId=self.map_id, allowedDeviationXY=deviation
        )

    def edge_between(self, a: int, b: int) -> int:
        """The quickest layout edge from node ``a`` to node ``b`` (parallel edges: the one
        routes take)."""
        steps = self.layout.edge_steps(self.floor.speed)
        best = [
            k for k in self.layout.out_edges(a) if self.layout.index[self.layout.edges[k].end] == b
        ]
        return min(best, key=lambda k: (int(steps[k]), k))


def build_layout_order(
    nodes: LayoutNodes,
    *,
    header_id: int,
    manufacturer: str,
    serial: str,
    order_id: str,
    task_id: str,
    here: str,
    start: str,
    end: str,
    picked: bool = False,
    version: str = m.VERSION,
    start_deviation: float = 0.1,
) -> m.Order:
    """The order of one task on the layout: node ids ``here`` (the vehicle's node), ``start``
    and ``end``; with ``picked`` from ``here`` to ``end`` with the drop only."""
    floor, layout = nodes.floor, nodes.layout
    a, s, e = (layout.index[x] for x in (here, start, end))
    if picked:
        path, start_at = floor.route(a, e), -1
    else:
        first = floor.route(a, s)
        path, start_at = first + floor.route(s, e)[1:], len(first) - 1
    node_list: list[m.Node] = []
    edge_list: list[m.Edge] = []
    for i, u in enumerate(path):
        actions = node_actions(order_id, task_id, i == start_at, i == len(path) - 1)
        node = layout.nodes[u]
        node_list.append(
            m.Node(
                nodeId=node.id,
                sequenceId=2 * i,
                released=True,
                nodePosition=nodes.node_position(
                    (node.x, node.y), start_deviation if i == 0 else NODE_DEVIATION_M
                ),
                actions=actions,
            )
        )
        if i > 0:
            edge = layout.edges[nodes.edge_between(path[i - 1], u)]
            edge_list.append(
                m.Edge(
                    edgeId=f"{edge.start}->{edge.end}",
                    sequenceId=2 * i - 1,
                    released=True,
                    startNodeId=edge.start,
                    endNodeId=edge.end,
                    length=edge.length,
                    maxSpeed=edge.max_speed,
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


def place_vehicle(nodes: LayoutNodes, st: m.State, report: Report) -> Report:
    """A vehicle's report on the layout: ``node`` its ``lastNodeId`` (the node nearest its
    position when that is no layout node); driving an order, the next node of it
    (``nodeStates`` first) and the share of that edge behind it, from its position."""
    layout = nodes.layout
    i = layout.index.get(st.lastNodeId)
    x, y = report.position
    if i is None:
        i = nodes.nearest(x, y)
    report.node = layout.nodes[i].id
    upcoming = sorted(st.nodeStates, key=lambda n: n.sequenceId)
    nxt = layout.index.get(upcoming[0].nodeId) if upcoming else None
    if nxt is not None and nxt != i:
        a, b = layout.xy[i], layout.xy[nxt]
        span = float(np.hypot(*(b - a)))
        done = float(np.hypot(x - a[0], y - a[1]))
        report.next_node = layout.nodes[nxt].id
        report.progress = min(max(done / span, 0.0), 1.0) if span > 0 else 0.0
    return report
