"""fleetbid's layout JSON (SPEC §10): the reader and the writer.

::

    {"format": "fleetbid-layout", "version": 1, "map_id": "hall-3", "name": "Hall 3",
     "grid": [W, H],                                   (optional: the nodes are grid cells)
     "nodes": [{"id": "a", "x": 0.0, "y": 0.0, "station": {"name": "P1", "kind": "pickup"}},
               {"id": "b", "x": 4.0, "y": 0.0}],
     "edges": [{"from": "a", "to": "b", "length": 4.2, "max_speed": 0.5, "two_way": true}]}

``length`` [m] defaults to the Euclidean distance, ``max_speed`` [m/s] to none, ``two_way``
to false; ``two_way: true`` adds the reverse edge (same length and max_speed) right after it.
Unknown keys are refused (a misspelt ``max_sped`` would otherwise be lost silently). Every
error names the file, the JSON path and the element: ``hall.json: edges[3] edge 'a'→'x': end
node 'x' does not exist``. The writer writes every directed edge on its own (no ``two_way``),
so reading back gives an equal :class:`Layout`, edge order included.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from fleetbid.core.layout.model import Edge, Layout, LayoutError, Node, Station

__all__ = ["FORMAT", "VERSION", "dumps", "read_json", "to_dict", "write_json"]

FORMAT = "fleetbid-layout"
VERSION = 1

_TOP = {"format", "version", "map_id", "name", "grid", "nodes", "edges"}
_NODE = {"id", "x", "y", "station"}
_STATION = {"name", "kind"}
_EDGE = {"from", "to", "length", "max_speed", "two_way"}


class _Reader:
    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, where: str, reason: str) -> LayoutError:
        return LayoutError(f"{self.source}: {where}", reason)

    def obj(self, value: Any, where: str, keys: set[str], required: tuple[str, ...]) -> dict:
        if not isinstance(value, dict):
            raise self.fail(where, f"expected an object, got {_kind(value)}")
        unknown = sorted(set(value) - keys)
        if unknown:
            raise self.fail(where, f"unknown key {unknown[0]!r} (known: {', '.join(sorted(keys))})")
        for key in required:
            if key not in value:
                raise self.fail(where, f"missing {key!r}")
        return value

    def string(self, value: Any, where: str) -> str:
        if not isinstance(value, str) or not value:
            raise self.fail(where, f"expected a non-empty string, got {_kind(value)}")
        return value

    def number(self, value: Any, where: str, *, optional: bool = False) -> float | None:
        if value is None and optional:
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(where, f"expected a number, got {_kind(value)}")
        return float(value)

    def layout(self, data: Any) -> Layout:
        top = self.obj(data, "(top level)", _TOP, ("format", "map_id", "nodes", "edges"))
        if top["format"] != FORMAT:
            raise self.fail("format", f"expected {FORMAT!r}, got {top['format']!r}")
        version = top.get("version", VERSION)
        if isinstance(version, bool) or not isinstance(version, int) or version < 1:
            raise self.fail("version", f"expected a whole number ≥ 1, got {_kind(version)}")
        if version > VERSION:
            raise self.fail(
                "version", f"{version} is newer than this fleetbid reads (up to {VERSION})"
            )
        map_id = self.string(top["map_id"], "map_id")
        name = top.get("name")
        if name is not None and not isinstance(name, str):
            raise self.fail("name", f"expected a string, got {_kind(name)}")
        grid = top.get("grid")
        if grid is not None:
            if not (
                isinstance(grid, list)
                and len(grid) == 2
                and all(isinstance(v, int) and not isinstance(v, bool) for v in grid)
            ):
                raise self.fail("grid", f"expected [width, height], got {_kind(grid)}")
            grid = (grid[0], grid[1])
        if not isinstance(top["nodes"], list):
            raise self.fail("nodes", f"expected a list, got {_kind(top['nodes'])}")
        if not isinstance(top["edges"], list):
            raise self.fail("edges", f"expected a list, got {_kind(top['edges'])}")
        nodes = [self.node(n, f"nodes[{i}]") for i, n in enumerate(top["nodes"])]
        edges: list[Edge] = []
        origin: list[str] = []  # the JSON path of each directed edge
        for j, e in enumerate(top["edges"]):
            where = f"edges[{j}]"
            edge, two_way = self.edge(e, where)
            edges.append(edge)
            origin.append(where)
            if two_way:
                edges.append(Edge(edge.end, edge.start, edge.length, edge.max_speed))
                origin.append(f"{where} (its reverse)")
        try:
            return Layout(map_id, nodes, edges, name=name, grid=grid)
        except LayoutError as exc:
            if exc.ref is None:
                raise self.fail(exc.element, exc.reason) from None
            group, i = exc.ref
            where = f"nodes[{i}]" if group == "nodes" else origin[i]
            raise self.fail(f"{where} {exc.element}", exc.reason) from None

    def node(self, value: Any, where: str) -> Node:
        node = self.obj(value, where, _NODE, ("id", "x", "y"))
        node_id = self.string(node["id"], f"{where}.id")
        x = self.number(node["x"], f"{where}.x")
        y = self.number(node["y"], f"{where}.y")
        assert x is not None and y is not None
        station = None
        if node.get("station") is not None:
            s = self.obj(node["station"], f"{where}.station", _STATION, ("name", "kind"))
            station = Station(
                self.string(s["name"], f"{where}.station.name"),
                self.string(s["kind"], f"{where}.station.kind"),
            )
        return Node(node_id, x, y, station)

    def edge(self, value: Any, where: str) -> tuple[Edge, bool]:
        edge = self.obj(value, where, _EDGE, ("from", "to"))
        two_way = edge.get("two_way", False)
        if not isinstance(two_way, bool):
            raise self.fail(f"{where}.two_way", f"expected true or false, got {_kind(two_way)}")
        return (
            Edge(
                self.string(edge["from"], f"{where}.from"),
                self.string(edge["to"], f"{where}.to"),
                self.number(edge.get("length"), f"{where}.length", optional=True),
                self.number(edge.get("max_speed"), f"{where}.max_speed", optional=True),
            ),
            two_way,
        )


def _kind(value: Any) -> str:
    text = json.dumps(value) if _jsonable(value) else repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _jsonable(value: Any) -> bool:
    try:
        json.dumps(value)
    except (TypeError, ValueError):
        return False
    return True


def read_json(source: str | Path | Mapping[str, Any]) -> Layout:
    """The layout in fleetbid's JSON: a file path, or the parsed object itself."""
    if isinstance(source, Mapping):
        return _Reader("layout").layout(dict(source))
    path = Path(source)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise LayoutError(str(path), "no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise LayoutError(str(path), f"cannot read it ({exc})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise LayoutError(
            str(path), f"not JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})"
        ) from None
    return _Reader(str(path)).layout(data)


def _node_dict(node: Node) -> dict[str, Any]:
    d: dict[str, Any] = {"id": node.id, "x": node.x, "y": node.y}
    if node.station is not None:
        d["station"] = {"name": node.station.name, "kind": node.station.kind}
    return d


def _edge_dict(layout: Layout, edge: Edge) -> dict[str, Any]:
    d: dict[str, Any] = {"from": edge.start, "to": edge.end}
    a, b = layout.nodes[layout.index[edge.start]], layout.nodes[layout.index[edge.end]]
    if edge.length != math.hypot(b.x - a.x, b.y - a.y):
        d["length"] = edge.length
    if edge.max_speed is not None:
        d["max_speed"] = edge.max_speed
    return d


def to_dict(layout: Layout) -> dict[str, Any]:
    """``layout`` as fleetbid's layout JSON object."""
    d: dict[str, Any] = {"format": FORMAT, "version": VERSION, "map_id": layout.map_id}
    if layout.name is not None:
        d["name"] = layout.name
    if layout.grid is not None:
        d["grid"] = list(layout.grid)
    d["nodes"] = [_node_dict(n) for n in layout.nodes]
    d["edges"] = [_edge_dict(layout, e) for e in layout.edges]
    return d


def dumps(layout: Layout) -> str:
    """``layout`` as fleetbid's layout JSON text: the header, then one node or edge a line."""
    d = to_dict(layout)
    head = {k: v for k, v in d.items() if k not in ("nodes", "edges")}
    lines = ["{"]
    lines += [f" {json.dumps(k)}: {json.dumps(v, ensure_ascii=False)}," for k, v in head.items()]
    for key in ("nodes", "edges"):
        items = [json.dumps(x, ensure_ascii=False, allow_nan=False) for x in d[key]]
        body = ",\n".join(f"  {x}" for x in items)
        end = "," if key == "nodes" else ""
        lines.append(f' "{key}": [\n{body}\n ]{end}' if items else f' "{key}": []{end}')
    lines.append("}")
    return "\n".join(lines) + "\n"


def write_json(layout: Layout, path: str | Path) -> Path:
    """Write ``layout`` to ``path`` in fleetbid's layout JSON; the path written."""
    path = Path(path)
    try:
        path.write_text(dumps(layout), encoding="utf-8")
    except OSError as exc:
        raise LayoutError(str(path), f"cannot write it ({exc})") from None
    return path
