"""Floor layouts (SPEC §10): the graph model, routes, and the ways to read and write one.

>>> from fleetbid.core.layout import load_layout
>>> floor = load_layout("grid:10x10")
>>> int(floor.travel_steps()[floor.index["cell-0-0"], floor.index["cell-3-2"]])
5
>>> [floor.nodes[i].id for i in floor.route("cell-0-0", "cell-2-1")]
['cell-0-0', 'cell-1-0', 'cell-2-0', 'cell-2-1']

Readers of other formats live beside it: :mod:`.lif` (VDA 5050 LIF) and :mod:`.movingai`
(MovingAI ``.map`` / ``.pd``); :func:`load_layout` picks the reader.
"""

from __future__ import annotations

from fleetbid.core.layout.fleetbid_json import read_json, write_json
from fleetbid.core.layout.grid import cell_id, grid_layout
from fleetbid.core.layout.load import load_layout, save_layout, shipped_names
from fleetbid.core.layout.model import (
    STATION_KINDS,
    UNREACHABLE,
    Edge,
    Layout,
    LayoutError,
    Node,
    Station,
)

__all__ = [
    "STATION_KINDS",
    "UNREACHABLE",
    "Edge",
    "Layout",
    "LayoutError",
    "Node",
    "Station",
    "cell_id",
    "grid_layout",
    "load_layout",
    "read_json",
    "save_layout",
    "shipped_names",
    "write_json",
]
