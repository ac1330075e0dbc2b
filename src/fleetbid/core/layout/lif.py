"""The VDA 5050 Layout Interchange Format (LIF 1.0) ⇄ fleetbid layouts.

A LIF file is JSON: ``metaInformation`` (``lifVersion`` among it) and ``layouts[]``, each with
``layoutId``, ``nodes[]`` (``nodeId``, ``nodePosition {x, y}`` in metres,
``vehicleTypeNodeProperties[]``), directed ``edges[]`` (``edgeId``, ``startNodeId``,
``endNodeId``, ``vehicleTypeEdgeProperties[]`` with ``maxSpeed`` [m/s] and an optional NURBS
``trajectory``) and ``stations[]`` (``stationId``, ``interactionNodeIds``, ``stationName``,
``stationDescription``, ``stationHeight``, ``stationPosition``).

Reading (:func:`read_lif`):

- Only LIF major version 1 is read (and ``0.11.x``, the draft the 1.0.0 document's own
  examples are labelled with); another (``2.0.0``, older drafts) is refused with a
  ``LayoutError`` naming ``metaInformation.lifVersion``. Unknown keys are ignored (LIF allows
  future extension); what fleetbid uses is checked and refused naming the element
  (``layouts[0].edges[3] (edgeId 'e3')``: a dangling edge names its ``edgeId``).
- One layout is read: ``layout_id`` chooses it, or the file holds exactly one. The layout's
  ``layoutId`` is the fleetbid ``map_id``, its ``layoutName`` the name.
- ``vehicle_type_id`` reads the floor as one vehicle type sees it: nodes and edges without an
  element for that type are left out (LIF: such a node is invalid for that type). Without it,
  every node and edge is read and an edge's ``maxSpeed`` is the lowest any type declares.
- Edge length: ``fleetbid:length=<metres>`` in ``edgeDescription`` (what fleetbid writes for an
  explicit length), else the length of the edge's ``trajectory`` (the NURBS curve, sampled),
  else none (Euclidean). Parallel edges between two nodes (LIF allows them, e.g. for load
  restrictions) stay parallel edges; routes use the quickest.
- Station kind: LIF 1.0 has no station type, so fleetbid writes ``fleetbid:kind=<kind>`` into
  ``stationDescription`` (the other text of the description is kept free). A file without that
  tag gets its kind from the VDA 5050 actions offered on the station's interaction nodes:
  ``pick`` and ``drop`` → ``both``, ``pick`` → ``pickup``, ``drop`` → ``drop``,
  ``startCharging`` → ``charger``; a station offering none of them is ``both``. A station with
  one interaction node is named by its ``stationId``; one with several becomes a station per
  node, named ``<stationId>/<nodeId>`` (a fleetbid station is one node).
- ``fleetbid:grid=<W>x<H>`` in ``layoutDescription`` marks a layout whose nodes are the cells of
  a W × H grid (what fleetbid writes for ``grid:*`` and MovingAI layouts).

Writing (:func:`write_lif`, :func:`lif_document`) gives a file that validates against the LIF
1.0 JSON schema, with one vehicle type (``fleetbid`` unless told), ``mapId`` = the layout id on
every node, the VDA 5050 actions of each station kind on its nodes (``pickup``: ``pick``,
``drop``: ``drop``, ``both``: both, ``charger``: ``startCharging``/``stopCharging``), a station
per station node, edge ids ``<start>-><end>``, and ``fleetbid:length=`` only on an edge whose
length is not the Euclidean distance, so reading the file back gives an equal layout.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from fleetbid.core.layout.model import STATION_KINDS, Edge, Layout, LayoutError, Node, Station

#: The LIF version fleetbid writes; it reads every ``1.x.y``.
LIF_VERSION = "1.0.0"
LIF_MAJOR = 1
#: The draft that became 1.0.0: the examples of the published 1.0.0 document carry it.
LIF_DRAFT = (0, 11)
#: The vehicle type of written files.
VEHICLE_TYPE_ID = "fleetbid"
#: The conventions for what LIF 1.0 has no field for.
KIND_TAG = "fleetbid:kind="
LENGTH_TAG = "fleetbid:length="
GRID_TAG = "fleetbid:grid="
_GRID_RE = re.compile(re.escape(GRID_TAG) + r"(\d+)x(\d+)")
_KIND_RE = re.compile(re.escape(KIND_TAG) + r"([A-Za-z_]+)")
_LENGTH_RE = re.compile(re.escape(LENGTH_TAG) + r"([0-9.eE+-]+)")
#: Station kind → the VDA 5050 actions written on its interaction nodes.
KIND_ACTIONS: dict[str, tuple[str, ...]] = {
    "pickup": ("pick",),
    "drop": ("drop",),
    "both": ("pick", "drop"),
    "charger": ("startCharging", "stopCharging"),
    "park": (),
}
#: Samples per NURBS trajectory when measuring its length.
TRAJECTORY_SAMPLES = 256

_SEMVER = re.compile(r"^(\d+)\.(\d+)\.(\d+)")


# --------------------------------------------------------------------------- checks


def _obj(value: Any, where: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise LayoutError(where, f"expected a JSON object, got {json.dumps(value)[:60]}")
    return value


def _list(value: Any, where: str) -> list[Any]:
    if not isinstance(value, list):
        raise LayoutError(where, f"expected a JSON array, got {json.dumps(value)[:60]}")
    return value


def _str(value: Any, where: str) -> str:
    if not isinstance(value, str) or not value:
        raise LayoutError(where, f"expected a non-empty string, got {json.dumps(value)[:60]}")
    return value


def _num(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise LayoutError(where, f"expected a number, got {json.dumps(value)[:60]}")
    return float(value)


def _version(meta: Mapping[str, Any]) -> str:
    where = "metaInformation.lifVersion"
    version = meta.get("lifVersion")
    if not isinstance(version, str) or not _SEMVER.match(version):
        raise LayoutError(where, f"expected a version MAJOR.MINOR.PATCH, got {json.dumps(version)}")
    found = _SEMVER.match(version)
    assert found is not None
    major, minor = int(found.group(1)), int(found.group(2))
    if major != LIF_MAJOR and (major, minor) != LIF_DRAFT:
        raise LayoutError(
            where,
            f"LIF {version} is not supported: fleetbid reads LIF {LIF_MAJOR}.x "
            f"(major version {LIF_MAJOR})",
        )
    return version


# --------------------------------------------------------------------------- trajectories


def _basis(knots: np.ndarray, degree: int, u: np.ndarray) -> np.ndarray:
    """B-spline basis functions ``N[j, i] = N_{i,degree}(u_j)`` (Cox–de Boor)."""
    count = len(knots) - degree - 1
    spans = len(knots) - 1
    basis = np.zeros((len(u), spans))
    for i in range(spans):
        basis[:, i] = (knots[i] <= u) & (u < knots[i + 1])
    # the domain's end belongs to its last non-empty span
    last = max(i for i in range(degree, count) if knots[i] < knots[i + 1])
    end = u >= knots[count]
    basis[end] = 0.0
    basis[end, last] = 1.0
    for p in range(1, degree + 1):
        nxt = np.zeros((len(u), spans - p))
        for i in range(spans - p):
            left, right = knots[i + p] - knots[i], knots[i + p + 1] - knots[i + 1]
            if left > 0:
                nxt[:, i] += (u - knots[i]) / left * basis[:, i]
            if right > 0:
                nxt[:, i] += (knots[i + p + 1] - u) / right * basis[:, i + 1]
        basis = nxt
    return basis


def trajectory_length(trajectory: Any, where: str) -> float:
    """The length [m] of a LIF NURBS ``trajectory``: the polyline through ``TRAJECTORY_SAMPLES``
    evenly spaced curve points and the points at its knots."""
    traj = _obj(trajectory, where)
    degree_raw = traj.get("degree", 1)
    degree = int(_num(degree_raw, f"{where}.degree"))
    if degree < 1 or degree != degree_raw:
        raise LayoutError(f"{where}.degree", f"expected an integer >= 1, got {degree_raw}")
    points = _list(traj.get("controlPoints"), f"{where}.controlPoints")
    knots_raw = _list(traj.get("knotVector"), f"{where}.knotVector")
    xyw = []
    for i, raw in enumerate(points):
        point = _obj(raw, f"{where}.controlPoints[{i}]")
        weight = _num(point.get("weight", 1.0), f"{where}.controlPoints[{i}].weight")
        if weight <= 0:
            raise LayoutError(f"{where}.controlPoints[{i}].weight", "expected a positive weight")
        xyw.append(
            (
                _num(point.get("x"), f"{where}.controlPoints[{i}].x"),
                _num(point.get("y"), f"{where}.controlPoints[{i}].y"),
                weight,
            )
        )
    knots = np.array([_num(k, f"{where}.knotVector[{i}]") for i, k in enumerate(knots_raw)])
    if len(points) <= degree:
        raise LayoutError(f"{where}.controlPoints", f"a degree-{degree} curve needs more points")
    if len(knots) != len(points) + degree + 1 or np.any(np.diff(knots) < 0):
        raise LayoutError(
            f"{where}.knotVector",
            f"expected {len(points) + degree + 1} non-decreasing knots "
            f"(control points + degree + 1), got {len(knots)}",
        )
    lo, hi = knots[degree], knots[len(points)]
    if not hi > lo:
        raise LayoutError(f"{where}.knotVector", "the curve's domain is empty")
    # the knots inside the domain are sampled too, so a polyline (degree 1) is measured exactly
    inner = knots[(knots > lo) & (knots < hi)]
    u = np.unique(np.concatenate([np.linspace(lo, hi, TRAJECTORY_SAMPLES), inner]))
    basis = _basis(knots, degree, u)
    arr = np.array(xyw)
    weighted = basis * arr[:, 2]
    curve = (weighted @ arr[:, :2]) / weighted.sum(axis=1, keepdims=True)
    return float(np.linalg.norm(np.diff(curve, axis=0), axis=1).sum())


# --------------------------------------------------------------------------- reading


def _load(source: Path | str | Mapping[str, Any]) -> tuple[Mapping[str, Any], str]:
    if isinstance(source, Mapping):
        return source, "LIF"
    path = Path(source)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise LayoutError(str(path), f"cannot read ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise LayoutError(str(path), "not a UTF-8 text file") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise LayoutError(str(path), f"invalid JSON at line {exc.lineno}: {exc.msg}") from None
    return _obj(data, str(path)), str(path)


def _pick_layout(layouts: list[Any], layout_id: str | None) -> tuple[int, Mapping[str, Any]]:
    ids = [
        _str(_obj(raw, f"layouts[{i}]").get("layoutId"), f"layouts[{i}].layoutId")
        for i, raw in enumerate(layouts)
    ]
    if layout_id is None:
        if len(layouts) != 1:
            raise LayoutError(
                "layouts",
                f"the file holds {len(layouts)} layouts ({', '.join(ids) or 'none'}); "
                "choose one by its layoutId",
            )
        return 0, layouts[0]
    if layout_id not in ids:
        raise LayoutError("layouts", f"no layout {layout_id!r} (layoutIds: {', '.join(ids)})")
    return ids.index(layout_id), layouts[ids.index(layout_id)]


def _typed(props: list[Any], where: str, vehicle_type_id: str | None) -> list[Mapping[str, Any]]:
    """The vehicle-type elements that apply (all, or those of ``vehicle_type_id``)."""
    out = []
    for i, raw in enumerate(props):
        prop = _obj(raw, f"{where}[{i}]")
        vt = _str(prop.get("vehicleTypeId"), f"{where}[{i}].vehicleTypeId")
        if vehicle_type_id is None or vt == vehicle_type_id:
            out.append(prop)
    return out


def _node_ids_of_other_layouts(layouts: list[Any], skip: int) -> dict[str, str]:
    out: dict[str, str] = {}
    for li, raw in enumerate(layouts):
        if li == skip or not isinstance(raw, Mapping) or not isinstance(raw.get("nodes"), list):
            continue
        for node in raw["nodes"]:
            if isinstance(node, Mapping) and isinstance(node.get("nodeId"), str):
                out[node["nodeId"]] = str(raw.get("layoutId"))
    return out


def _read_nodes(
    raw_nodes: list[Any], base: str, vehicle_type_id: str | None
) -> tuple[dict[str, tuple[float, float]], dict[str, set[str]], set[str], dict[str, str]]:
    """Positions of the usable nodes, their action types, the ids of all nodes and where
    each usable node stands in the file."""
    positions: dict[str, tuple[float, float]] = {}
    actions: dict[str, set[str]] = {}
    wheres: dict[str, str] = {}
    seen: set[str] = set()
    for i, raw in enumerate(raw_nodes):
        where = f"{base}.nodes[{i}]"
        node = _obj(raw, where)
        nid = _str(node.get("nodeId"), f"{where}.nodeId")
        where = f"{where} (nodeId {nid!r})"
        if nid in seen:
            raise LayoutError(where, "duplicate nodeId")
        seen.add(nid)
        pos = _obj(node.get("nodePosition"), f"{where}.nodePosition")
        xy = (
            _num(pos.get("x"), f"{where}.nodePosition.x"),
            _num(pos.get("y"), f"{where}.nodePosition.y"),
        )
        props = _list(
            node.get("vehicleTypeNodeProperties", []), f"{where}.vehicleTypeNodeProperties"
        )
        typed = _typed(props, f"{where}.vehicleTypeNodeProperties", vehicle_type_id)
        if vehicle_type_id is not None and not typed:
            continue  # invalid for this vehicle type
        positions[nid] = xy
        wheres[nid] = where
        kinds: set[str] = set()
        for j, prop in enumerate(typed):
            acts = _list(prop.get("actions", []), f"{where}.vehicleTypeNodeProperties[{j}].actions")
            for k, act in enumerate(acts):
                kinds.add(
                    _str(
                        _obj(act, f"{where}.vehicleTypeNodeProperties[{j}].actions[{k}]").get(
                            "actionType"
                        ),
                        f"{where}.vehicleTypeNodeProperties[{j}].actions[{k}].actionType",
                    )
                )
        actions[nid] = kinds
    return positions, actions, seen, wheres


def _edge_length(
    edge: Mapping[str, Any], typed: list[Mapping[str, Any]], where: str
) -> float | None:
    description = edge.get("edgeDescription")
    if isinstance(description, str):
        found = _LENGTH_RE.search(description)
        if found:
            try:
                length = float(found.group(1))
            except ValueError:
                length = math.nan
            if not math.isfinite(length) or length <= 0:
                raise LayoutError(
                    f"{where}.edgeDescription",
                    f"{LENGTH_TAG} expects a positive length, got {found.group(1)!r}",
                )
            return length
    for j, prop in enumerate(typed):
        if prop.get("trajectory") is not None:
            return trajectory_length(
                prop["trajectory"], f"{where}.vehicleTypeEdgeProperties[{j}].trajectory"
            )
    return None


def _station_kind(station: Mapping[str, Any], where: str, offered: set[str]) -> str:
    description = station.get("stationDescription")
    if isinstance(description, str):
        found = _KIND_RE.search(description)
        if found:
            kind = found.group(1)
            if kind not in STATION_KINDS:
                raise LayoutError(
                    f"{where}.stationDescription",
                    f"unknown {KIND_TAG}{kind} (kinds: {', '.join(STATION_KINDS)})",
                )
            return kind
    if "pick" in offered and "drop" in offered:
        return "both"
    if "pick" in offered:
        return "pickup"
    if "drop" in offered:
        return "drop"
    if "startCharging" in offered:
        return "charger"
    return "both"


def read_lif(
    source: Path | str | Mapping[str, Any],
    layout_id: str | None = None,
    *,
    vehicle_type_id: str | None = None,
) -> Layout:
    """The layout ``layout_id`` (or the only one) of a LIF 1.x file or parsed document.

    A ``LayoutError`` names the file (when read from one), the JSON path and the element."""
    doc, label = _load(source)
    try:
        return _read(doc, layout_id, vehicle_type_id)
    except LayoutError as exc:
        if label == "LIF":
            raise
        raise LayoutError(f"{label}: {exc.element}", exc.reason) from None


def _read(doc: Mapping[str, Any], layout_id: str | None, vehicle_type_id: str | None) -> Layout:
    meta = _obj(doc.get("metaInformation"), "metaInformation")
    _version(meta)
    layouts = _list(doc.get("layouts"), "layouts")
    li, lay = _pick_layout(layouts, layout_id)
    base = f"layouts[{li}]"
    map_id = _str(lay.get("layoutId"), f"{base}.layoutId")
    name = lay.get("layoutName")
    name = name if isinstance(name, str) and name else None
    positions, actions, all_ids, node_where_of = _read_nodes(
        _list(lay.get("nodes"), f"{base}.nodes"), base, vehicle_type_id
    )
    elsewhere = _node_ids_of_other_layouts(layouts, li)

    edges: list[Edge] = []
    edge_where: list[str] = []
    edge_ids: set[str] = set()
    for i, raw in enumerate(_list(lay.get("edges", []), f"{base}.edges")):
        where = f"{base}.edges[{i}]"
        edge = _obj(raw, where)
        eid = _str(edge.get("edgeId"), f"{where}.edgeId")
        where = f"{where} (edgeId {eid!r})"
        if eid in edge_ids:
            raise LayoutError(where, "duplicate edgeId")
        edge_ids.add(eid)
        ends = []
        for key in ("startNodeId", "endNodeId"):
            nid = _str(edge.get(key), f"{where}.{key}")
            if nid not in all_ids:
                if nid in elsewhere:
                    raise LayoutError(
                        where,
                        f"{key} {nid!r} is a node of layout {elsewhere[nid]!r} (a layout "
                        "transition); fleetbid reads one layout at a time",
                    )
                raise LayoutError(where, f"{key} {nid!r} is no node of layout {map_id!r}")
            ends.append(nid)
        start, end = ends
        if start == end:
            raise LayoutError(where, f"starts and ends at node {start!r}")
        props = _list(
            edge.get("vehicleTypeEdgeProperties", []), f"{where}.vehicleTypeEdgeProperties"
        )
        typed = _typed(props, f"{where}.vehicleTypeEdgeProperties", vehicle_type_id)
        if vehicle_type_id is not None and not typed:
            continue
        if start not in positions or end not in positions:
            continue  # an end node this vehicle type may not use
        speeds = [
            _num(p["maxSpeed"], f"{where}.vehicleTypeEdgeProperties[{j}].maxSpeed")
            for j, p in enumerate(typed)
            if p.get("maxSpeed") is not None
        ]
        if any(s <= 0 for s in speeds):
            raise LayoutError(f"{where}.vehicleTypeEdgeProperties", "maxSpeed must be positive")
        edges.append(
            Edge(start, end, _edge_length(edge, typed, where), min(speeds) if speeds else None)
        )
        edge_where.append(where)

    kinds: dict[str, Station] = {}
    station_ids: set[str] = set()
    for i, raw in enumerate(_list(lay.get("stations", []), f"{base}.stations")):
        where = f"{base}.stations[{i}]"
        station = _obj(raw, where)
        sid = _str(station.get("stationId"), f"{where}.stationId")
        where = f"{where} (stationId {sid!r})"
        if sid in station_ids:
            raise LayoutError(where, "duplicate stationId")
        station_ids.add(sid)
        nodes = _list(station.get("interactionNodeIds"), f"{where}.interactionNodeIds")
        if not nodes:
            raise LayoutError(f"{where}.interactionNodeIds", "must name at least one node")
        usable = []
        for j, nid_raw in enumerate(nodes):
            nid = _str(nid_raw, f"{where}.interactionNodeIds[{j}]")
            if nid not in all_ids:
                raise LayoutError(where, f"interaction node {nid!r} is no node of {map_id!r}")
            if nid in positions:
                usable.append(nid)
        offered = set().union(*(actions[n] for n in usable)) if usable else set()
        kind = _station_kind(station, where, offered)
        for nid in usable:
            if nid in kinds:
                raise LayoutError(where, f"node {nid!r} is already station {kinds[nid].name!r}")
            kinds[nid] = Station(sid if len(nodes) == 1 else f"{sid}/{nid}", kind)

    grid = None
    description = lay.get("layoutDescription")
    if isinstance(description, str) and (found := _GRID_RE.search(description)):
        grid = (int(found.group(1)), int(found.group(2)))
    node_where = list(node_where_of.values())
    nodes_out = [Node(nid, x, y, station=kinds.get(nid)) for nid, (x, y) in positions.items()]
    try:
        return Layout(map_id, nodes_out, edges, name=name, grid=grid)
    except LayoutError as exc:
        if exc.ref is None:
            raise LayoutError(f"{base} {exc.element}", exc.reason) from None
        group, i = exc.ref
        where = node_where[i] if group == "nodes" else edge_where[i]
        raise LayoutError(f"{where} {exc.element}", exc.reason) from None


# --------------------------------------------------------------------------- writing


def _timestamp(when: datetime | str | None) -> str:
    if isinstance(when, str):
        return when
    when = when or datetime.now(UTC)
    return when.astimezone(UTC).strftime("%Y-%m-%dT%H:%M:%S.") + f"{when.microsecond // 10000:02d}Z"


def lif_document(
    layout: Layout,
    *,
    export_timestamp: datetime | str | None = None,
    vehicle_type_id: str = VEHICLE_TYPE_ID,
    creator: str = "fleetbid",
) -> dict[str, Any]:
    """The LIF 1.0 document of ``layout`` (one layout, one vehicle type)."""
    nodes = []
    stations: dict[str, dict[str, Any]] = {}
    for node in layout.nodes:
        prop: dict[str, Any] = {"vehicleTypeId": vehicle_type_id}
        if node.station is not None:
            acts = KIND_ACTIONS[node.station.kind]
            if acts:
                prop["actions"] = [
                    {"actionType": a, "requirementType": "CONDITIONAL", "blockingType": "HARD"}
                    for a in acts
                ]
            entry = stations.get(node.station.name)
            if entry is None:
                stations[node.station.name] = {
                    "stationId": node.station.name,
                    "interactionNodeIds": [node.id],
                    "stationName": node.station.name,
                    "stationDescription": f"{KIND_TAG}{node.station.kind}",
                    "stationPosition": {"x": float(node.x), "y": float(node.y)},
                }
            else:
                entry["interactionNodeIds"].append(node.id)
        nodes.append(
            {
                "nodeId": node.id,
                "mapId": layout.map_id,
                "nodePosition": {"x": float(node.x), "y": float(node.y)},
                "vehicleTypeNodeProperties": [prop],
            }
        )
    edges = []
    used: set[str] = set()
    for edge in layout.edges:
        a, b = layout.nodes[layout.index[edge.start]], layout.nodes[layout.index[edge.end]]
        eid = f"{edge.start}->{edge.end}"
        n = 2
        while eid in used:  # only when node ids themselves contain "->"
            eid, n = f"{edge.start}->{edge.end}#{n}", n + 1
        used.add(eid)
        # fleetbid's robots turn on the spot at nodes and nowhere else is a constraint known
        eprop: dict[str, Any] = {"vehicleTypeId": vehicle_type_id, "rotationAllowed": True}
        if edge.max_speed is not None:
            eprop["maxSpeed"] = float(edge.max_speed)
        out: dict[str, Any] = {"edgeId": eid, "startNodeId": edge.start, "endNodeId": edge.end}
        if edge.length is not None and edge.length != math.hypot(b.x - a.x, b.y - a.y):
            out["edgeDescription"] = f"{LENGTH_TAG}{float(edge.length)!r}"
        out["vehicleTypeEdgeProperties"] = [eprop]
        edges.append(out)
    body: dict[str, Any] = {"layoutId": layout.map_id}
    if layout.name:
        body["layoutName"] = layout.name
    if layout.grid is not None:
        body["layoutDescription"] = f"{GRID_TAG}{layout.grid[0]}x{layout.grid[1]}"
    body.update(
        {"layoutVersion": "1", "nodes": nodes, "edges": edges, "stations": list(stations.values())}
    )
    return {
        "metaInformation": {
            "projectIdentification": layout.name or layout.map_id,
            "creator": creator,
            "exportTimestamp": _timestamp(export_timestamp),
            "lifVersion": LIF_VERSION,
        },
        "layouts": [body],
    }


def write_lif(
    layout: Layout,
    path: Path | str,
    *,
    export_timestamp: datetime | str | None = None,
    vehicle_type_id: str = VEHICLE_TYPE_ID,
) -> None:
    """Write ``layout`` as a LIF 1.0 file (``export_timestamp`` defaults to now, UTC)."""
    doc = lif_document(layout, export_timestamp=export_timestamp, vehicle_type_id=vehicle_type_id)
    Path(path).write_text(json.dumps(doc, indent=2, ensure_ascii=False) + "\n", encoding="utf-8")
