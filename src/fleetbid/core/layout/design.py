"""The shipped layouts: fleetbid's own warehouse, designed here, and the MAPD warehouse.

:func:`fleetbid_warehouse` builds the warehouse of ``shipped/fleetbid-warehouse.json`` (and its
LIF twin ``shipped/fleetbid-warehouse.lif.json``) deterministically; :func:`mapd_warehouse`
converts the MAPD benchmark's grid into ``shipped/mapd-warehouse.json``; :func:`write_shipped`
writes all three, so the files can always be rebuilt and a test checks that they are this
module's output byte for byte.

The warehouse (x east, y north, metres; nodes span 35 × 23 m)::

      y=24  inbound docks (4, "both": receiving and returns), slow approach (0.5 m/s)
      y=21  north cross-aisle ─────────────────────────────── two-way, 1.5 m node spacing
            │   ↑  ↓  ↑  ↓  ↑  ↓  ↑  ↓  ↑  ↓   │
      y=5.5 │  10 one-way rack aisles (1 m spacing, 1 m/s), alternating north/south;   │
     …19.5  │  pickup stations every other node along the racks                        │
            west corridor (two-way)                    east corridor (two-way)
            + 7 parking spurs (x=0)                     + 6 charger spurs (x=35, 0.3 m/s)
      y=4   main corridor ─────────────────────────────── two-way, 1.5 m node spacing
      y=1   6 outbound docks ("drop"), staging node at y=2.5, slow (0.5 m/s)

Aisle ``a`` (0…9) runs at ``x = 4 + 3a`` between rack rows (1.8 m racks + 1.2 m aisle); even
aisles run north, odd ones south, so the floor is one strongly connected loop system with no
head-on traffic in the aisles.
"""

from __future__ import annotations

from itertools import pairwise
from pathlib import Path
from typing import Any

from fleetbid.core.layout.model import Edge, Layout, Node, Station

#: Where the shipped layout files live (package data).
SHIPPED = Path(__file__).resolve().parent / "shipped"
#: The ``exportTimestamp`` of the shipped LIF file (fixed, so the file is reproducible).
SHIPPED_TIMESTAMP = "2026-12-17T00:00:00.00Z"

AISLES = 10
AISLE_X0, AISLE_PITCH = 4.0, 3.0
AISLE_Y = [5.5 + k for k in range(15)]  # 5.5 … 19.5, 1 m spacing
SOUTH_Y, NORTH_Y = 4.0, 21.0
CORRIDOR_X = [1.0 + 1.5 * k for k in range(23)]  # 1.0 … 34.0, 1.5 m spacing
WEST_X, EAST_X = CORRIDOR_X[0], CORRIDOR_X[-1]
DOCKS_X = [7.0, 11.5, 16.0, 20.5, 25.0, 29.5]  # outbound (drop), south wall
INBOUND_X = [7.0, 13.0, 19.0, 25.0]  # inbound (both), north wall
CHARGER_Y = [7.5, 9.5, 11.5, 13.5, 15.5, 17.5]  # east wall
PARK_Y = [6.5, 8.5, 10.5, 12.5, 14.5, 16.5, 18.5]  # west wall
PICK_Y = AISLE_Y[1::2]  # 6.5, 8.5, … 18.5: one pick face every 2 m

#: Speed limits [m/s].
AISLE_SPEED = 1.0  # narrow aisles between racks
DOCK_SPEED = 0.5  # dock approaches, inbound and outbound
CHARGER_SPEED = 0.3  # docking onto a charger
PARK_SPEED = 0.5


class _Builder:
    def __init__(self) -> None:
        self.nodes: list[Node] = []
        self.edges: list[Edge] = []
        self.at: dict[tuple[float, float], str] = {}

    def node(self, nid: str, x: float, y: float, station: Station | None = None) -> str:
        self.nodes.append(Node(nid, x, y, station))
        self.at[(x, y)] = nid
        return nid

    def one_way(self, a: str, b: str, max_speed: float | None = None) -> None:
        self.edges.append(Edge(a, b, None, max_speed))

    def two_way(self, a: str, b: str, max_speed: float | None = None) -> None:
        self.one_way(a, b, max_speed)
        self.one_way(b, a, max_speed)

    def chain(self, ids: list[str], max_speed: float | None = None) -> None:
        for a, b in pairwise(ids):
            self.two_way(a, b, max_speed)


def fleetbid_warehouse() -> Layout:
    """fleetbid's reference warehouse (see the module docstring), built deterministically."""
    b = _Builder()
    south = [b.node(f"main-{k:02d}", x, SOUTH_Y) for k, x in enumerate(CORRIDOR_X)]
    north = [b.node(f"north-{k:02d}", x, NORTH_Y) for k, x in enumerate(CORRIDOR_X)]
    b.chain(south)
    b.chain(north)
    # west and east corridors join the two cross-aisles at their ends
    west = [b.node(f"west-{k:02d}", WEST_X, y) for k, y in enumerate(AISLE_Y)]
    east = [b.node(f"east-{k:02d}", EAST_X, y) for k, y in enumerate(AISLE_Y)]
    b.chain([south[0], *west, north[0]])
    b.chain([south[-1], *east, north[-1]])
    # one-way rack aisles, alternating north- and southbound
    for a in range(AISLES):
        x = AISLE_X0 + AISLE_PITCH * a
        lane = []
        for k, y in enumerate(AISLE_Y):
            station = None
            if y in PICK_Y:
                station = Station(f"rack-{a + 1:02d}-{PICK_Y.index(y) + 1}", "pickup")
            lane.append(b.node(f"aisle-{a + 1:02d}-{k:02d}", x, y, station))
        path = [b.at[(x, SOUTH_Y)], *lane, b.at[(x, NORTH_Y)]]
        if a % 2:
            path.reverse()
        for p, q in pairwise(path):
            b.one_way(p, q, AISLE_SPEED)
    # outbound docks on the south wall: staging node, then the dock (drop)
    for d, x in enumerate(DOCKS_X):
        stage = b.node(f"dock-{d + 1}-stage", x, 2.5)
        dock = b.node(f"dock-{d + 1}", x, 1.0, Station(f"outbound-{d + 1}", "drop"))
        b.chain([b.at[(x, SOUTH_Y)], stage, dock], DOCK_SPEED)
    # inbound docks on the north wall (receiving, and returns going back)
    for d, x in enumerate(INBOUND_X):
        stage = b.node(f"inbound-{d + 1}-stage", x, 22.5)
        dock = b.node(f"inbound-{d + 1}", x, 24.0, Station(f"inbound-{d + 1}", "both"))
        b.chain([b.at[(x, NORTH_Y)], stage, dock], DOCK_SPEED)
    # chargers east of the east corridor, parking west of the west corridor
    for c, y in enumerate(CHARGER_Y):
        spot = b.node(f"charger-{c + 1}", EAST_X + 1.0, y, Station(f"charger-{c + 1}", "charger"))
        b.two_way(b.at[(EAST_X, y)], spot, CHARGER_SPEED)
    for k, y in enumerate(PARK_Y):
        spot = b.node(f"park-{k + 1}", WEST_X - 1.0, y, Station(f"park-{k + 1}", "park"))
        b.two_way(b.at[(WEST_X, y)], spot, PARK_SPEED)
    name = (
        f"fleetbid warehouse: {AISLES} one-way rack aisles, {len(DOCKS_X)} outbound docks, "
        f"{len(INBOUND_X)} inbound docks, {len(CHARGER_Y)} chargers, {len(PARK_Y)} parking spots"
    )
    return Layout("fleetbid-warehouse", b.nodes, b.edges, name=name)


def mapd_warehouse(map_path: Path | str | None = None, pd_path: Path | str | None = None) -> Layout:
    """The MAPD benchmark warehouse (``warehouse.map`` + ``.pd``; default: the copies in
    ``shipped/``) as the layout ``mapd-warehouse``."""
    from fleetbid.core.layout.movingai import read_movingai

    return read_movingai(
        SHIPPED / "mapd-warehouse.map" if map_path is None else map_path,
        SHIPPED / "mapd-warehouse.map.pd" if pd_path is None else pd_path,
        map_id="mapd-warehouse",
        name="MAPD warehouse benchmark (35 x 21 cells of 1 m; MovingAI map with .pd marks)",
    )


def figures(layout: Layout) -> dict[str, Any]:
    """The design's figures: nodes, edges, stations by kind, one-way share, extent."""
    pairs = {(e.start, e.end) for e in layout.edges}
    one_way = sum((e.end, e.start) not in pairs for e in layout.edges)
    kinds: dict[str, int] = {}
    for n in layout.nodes:
        if n.station is not None:
            kinds[n.station.kind] = kinds.get(n.station.kind, 0) + 1
    limited = sum(e.max_speed is not None for e in layout.edges)
    spacing = sorted({round(e.length or 0.0, 3) for e in layout.edges})
    return {
        "nodes": len(layout.nodes),
        "edges": len(layout.edges),
        "stations": dict(sorted(kinds.items())),
        "one_way_edges": one_way,
        "one_way_share": round(one_way / len(layout.edges), 3),
        "speed_limited_edges": limited,
        "edge_lengths_m": spacing,
        "extent_m": [
            float(layout.xy[:, 0].max() - layout.xy[:, 0].min()),
            float(layout.xy[:, 1].max() - layout.xy[:, 1].min()),
        ],
    }


def write_shipped(folder: Path | str | None = None) -> None:
    """(Re)write the shipped layout files into ``folder`` (default: the package's ``shipped/``)::

    .venv/bin/python -c "from fleetbid.core.layout.design import write_shipped; write_shipped()"
    """
    from fleetbid.core.layout.fleetbid_json import write_json
    from fleetbid.core.layout.lif import write_lif

    folder = SHIPPED if folder is None else Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    warehouse = fleetbid_warehouse()
    write_json(warehouse, folder / "fleetbid-warehouse.json")
    write_lif(warehouse, folder / "fleetbid-warehouse.lif.json", export_timestamp=SHIPPED_TIMESTAMP)
    write_json(mapd_warehouse(), folder / "mapd-warehouse.json")
