"""The layout formats beside fleetbid's JSON (SPEC §10): VDA 5050 LIF 1.0, MovingAI maps with
the MAPD marks, and the shipped layouts (fleetbid's warehouse design and the MAPD warehouse)."""

from __future__ import annotations

import copy
import json
import math
import subprocess
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest

from fleetbid.contracts.errors import ConfigError
from fleetbid.core.layout import design
from fleetbid.core.layout.fleetbid_json import read_json
from fleetbid.core.layout.grid import grid_layout
from fleetbid.core.layout.lif import (
    LIF_VERSION,
    lif_document,
    read_lif,
    trajectory_length,
    write_lif,
)
from fleetbid.core.layout.load import load_layout, shipped_names
from fleetbid.core.layout.model import UNREACHABLE, Edge, Layout, LayoutError, Node, Station
from fleetbid.core.layout.movingai import parse_map, read_movingai
from support.common import unavailable

SCHEMAS = Path(__file__).resolve().parent / "schemas" / "lif"
SHIPPED = design.SHIPPED
MAP = SHIPPED / "mapd-warehouse.map"
PD = SHIPPED / "mapd-warehouse.map.pd"
TS = "2026-01-02T03:04:05.06Z"


# --------------------------------------------------------------------------- helpers


def lif_schema() -> dict[str, Any]:
    return json.loads((SCHEMAS / "LIF.schema.json").read_text())


def strict(schema: dict[str, Any]) -> dict[str, Any]:
    """The schema with ``additionalProperties: false`` on every object it describes."""
    out = copy.deepcopy(schema)

    def walk(node: Any) -> None:
        if isinstance(node, dict):
            if "properties" in node and "additionalProperties" not in node:
                node["additionalProperties"] = False
            for value in node.values():
                walk(value)
        elif isinstance(node, list):
            for value in node:
                walk(value)

    walk(out)
    return out


def validate(doc: dict[str, Any]) -> None:
    jsonschema.Draft7Validator.check_schema(lif_schema())
    jsonschema.validate(doc, lif_schema(), cls=jsonschema.Draft7Validator)
    jsonschema.validate(doc, strict(lif_schema()), cls=jsonschema.Draft7Validator)


def hall() -> Layout:
    """A small floor with every feature: stations of each kind, a one-way lane, a speed limit
    and an edge longer than its chord."""
    nodes = [
        Node("a", 0.0, 0.0, Station("P1", "pickup")),
        Node("b", 2.0, 0.0),
        Node("c", 2.0, 1.5, Station("D1", "drop")),
        Node("d", 0.0, 1.5, Station("B1", "both")),
        Node("e", 3.0, 0.0, Station("C1", "charger")),
        Node("f", 3.0, 1.5, Station("K1", "park")),
    ]
    edges = [
        Edge("a", "b"),
        Edge("b", "a"),
        Edge("b", "c", max_speed=0.5),
        Edge("c", "d", length=2.75),  # a curved lane
        Edge("d", "a"),
        Edge("b", "e", max_speed=0.3),
        Edge("e", "b", max_speed=0.3),
        Edge("c", "f"),
        Edge("f", "c"),
    ]
    return Layout("hall-1", nodes, edges, name="Hall 1")


def mini_lif(**layout: Any) -> dict[str, Any]:
    """A hand-written LIF document of two nodes and one edge (``layout`` overrides)."""
    body: dict[str, Any] = {
        "layoutId": "L1",
        "layoutVersion": "1",
        "nodes": [
            {
                "nodeId": "n1",
                "nodePosition": {"x": 0.0, "y": 0.0},
                "vehicleTypeNodeProperties": [{"vehicleTypeId": "agv"}],
            },
            {
                "nodeId": "n2",
                "nodePosition": {"x": 3.0, "y": 4.0},
                "vehicleTypeNodeProperties": [{"vehicleTypeId": "agv"}],
            },
        ],
        "edges": [
            {
                "edgeId": "e12",
                "startNodeId": "n1",
                "endNodeId": "n2",
                "vehicleTypeEdgeProperties": [{"vehicleTypeId": "agv", "rotationAllowed": False}],
            }
        ],
        "stations": [],
    }
    body.update(layout)
    return {
        "metaInformation": {
            "projectIdentification": "test",
            "creator": "test",
            "exportTimestamp": TS,
            "lifVersion": "1.0.0",
        },
        "layouts": [body],
    }


# --------------------------------------------------------------------------- LIF


@pytest.mark.parametrize("make", [hall, lambda: grid_layout(4, 3), design.fleetbid_warehouse])
def test_lif__round_trip_gives_the_same_layout(make, tmp_path):
    layout = make()
    path = tmp_path / "floor.lif.json"
    write_lif(layout, path, export_timestamp=TS)
    back = read_lif(path)
    assert back == layout
    assert back.stations == layout.stations
    assert read_lif(json.loads(path.read_text())) == layout  # a parsed document reads the same


@pytest.mark.parametrize("make", [hall, lambda: grid_layout(4, 3), design.fleetbid_warehouse])
def test_lif__written_files_validate_against_the_schema_with_no_unknown_key(make, tmp_path):
    path = tmp_path / "floor.lif.json"
    write_lif(make(), path, export_timestamp=TS)
    validate(json.loads(path.read_text()))


def test_lif__the_strict_schema_does_refuse_unknown_keys():
    doc = lif_document(hall(), export_timestamp=TS)
    doc["layouts"][0]["nodes"][0]["fleetbidKind"] = "pickup"
    jsonschema.validate(doc, lif_schema())  # LIF itself allows extension
    with pytest.raises(jsonschema.ValidationError, match="fleetbidKind"):
        jsonschema.validate(doc, strict(lif_schema()))


def test_lif__what_the_writer_writes():
    doc = lif_document(hall(), export_timestamp=TS)
    assert doc["metaInformation"] == {
        "projectIdentification": "Hall 1",
        "creator": "fleetbid",
        "exportTimestamp": TS,
        "lifVersion": LIF_VERSION,
    }
    (body,) = doc["layouts"]
    assert (body["layoutId"], body["layoutName"]) == ("hall-1", "Hall 1")
    assert {n["mapId"] for n in body["nodes"]} == {"hall-1"}
    stations = {s["stationId"]: s for s in body["stations"]}
    assert {k: s["stationDescription"] for k, s in stations.items()} == {
        "P1": "fleetbid:kind=pickup",
        "D1": "fleetbid:kind=drop",
        "B1": "fleetbid:kind=both",
        "C1": "fleetbid:kind=charger",
        "K1": "fleetbid:kind=park",
    }
    assert stations["C1"]["interactionNodeIds"] == ["e"]
    actions = {
        n["nodeId"]: [a["actionType"] for a in n["vehicleTypeNodeProperties"][0].get("actions", [])]
        for n in body["nodes"]
    }
    assert actions == {
        "a": ["pick"],
        "b": [],
        "c": ["drop"],
        "d": ["pick", "drop"],
        "e": ["startCharging", "stopCharging"],
        "f": [],
    }
    edges = {e["edgeId"]: e for e in body["edges"]}
    assert edges["b->c"]["vehicleTypeEdgeProperties"][0]["maxSpeed"] == 0.5
    assert edges["c->d"]["edgeDescription"] == "fleetbid:length=2.75"
    assert "edgeDescription" not in edges["a->b"]  # Euclidean: nothing to say
    assert "maxSpeed" not in edges["a->b"]["vehicleTypeEdgeProperties"][0]


def test_lif__default_timestamp_is_now_in_lif_format():
    stamp = lif_document(hall())["metaInformation"]["exportTimestamp"]
    assert len(stamp) == len("2017-04-15T11:40:03.12Z") and stamp.endswith("Z")


@pytest.mark.parametrize("version", ["2.0.0", "0.9.0", "3.1.4"])
def test_lif__another_major_version_is_refused(version):
    doc = mini_lif()
    doc["metaInformation"]["lifVersion"] = version
    with pytest.raises(LayoutError, match=r"metaInformation\.lifVersion.*not supported") as info:
        read_lif(doc)
    assert isinstance(info.value, ConfigError)  # exit status 2 in the CLI


@pytest.mark.parametrize("version", ["1.0.0", "1.2.3", "0.11.0"])
def test_lif__major_version_1_and_its_draft_are_read(version):
    doc = mini_lif()
    doc["metaInformation"]["lifVersion"] = version
    assert len(read_lif(doc).nodes) == 2


def test_lif__a_missing_version_is_refused():
    doc = mini_lif()
    del doc["metaInformation"]["lifVersion"]
    with pytest.raises(LayoutError, match=r"metaInformation\.lifVersion"):
        read_lif(doc)


def test_lif__a_dangling_edge_is_refused_naming_its_edge_id():
    doc = mini_lif()
    doc["layouts"][0]["edges"][0]["endNodeId"] = "nowhere"
    with pytest.raises(LayoutError, match=r"edgeId 'e12'.*endNodeId 'nowhere' is no node"):
        read_lif(doc)


def test_lif__an_edge_into_another_layout_is_refused_as_a_transition():
    doc = mini_lif()
    other = copy.deepcopy(doc["layouts"][0])
    other["layoutId"] = "L2"
    for n in other["nodes"]:
        n["nodeId"] = "up-" + n["nodeId"]
    other["edges"] = []
    doc["layouts"].append(other)
    doc["layouts"][0]["edges"][0]["endNodeId"] = "up-n1"
    with pytest.raises(LayoutError, match="transition"):
        read_lif(doc, "L1")
    with pytest.raises(LayoutError, match=r"2 layouts \(L1, L2\)"):
        read_lif(doc)
    with pytest.raises(LayoutError, match="no layout 'L3'"):
        read_lif(doc, "L3")
    assert read_lif(doc, "L2").map_id == "L2"


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (lambda b: b["nodes"][1].update(nodeId="n1"), r"nodes\[1\] \(nodeId 'n1'\): duplicate"),
        (lambda b: b["nodes"][0]["nodePosition"].pop("x"), r"nodePosition\.x: expected a number"),
        (lambda b: b["edges"].append(dict(b["edges"][0])), r"edgeId 'e12'\): duplicate edgeId"),
        (
            lambda b: b["edges"][0]["vehicleTypeEdgeProperties"][0].update(maxSpeed=0),
            "maxSpeed must be positive",
        ),
        (
            lambda b: b["stations"].append({"stationId": "S", "interactionNodeIds": ["n9"]}),
            r"stationId 'S'\).*'n9' is no node",
        ),
        (
            lambda b: b["stations"].append(
                {
                    "stationId": "S",
                    "interactionNodeIds": ["n1"],
                    "stationDescription": "fleetbid:kind=dock",
                }
            ),
            "unknown fleetbid:kind=dock",
        ),
        (lambda b: b["edges"][0].update(endNodeId="n1"), "starts and ends at node 'n1'"),
    ],
)
def test_lif__bad_elements_are_refused_by_name(change, match):
    doc = mini_lif()
    change(doc["layouts"][0])
    with pytest.raises(LayoutError, match=match):
        read_lif(doc)


def test_lif__model_errors_name_the_lif_element():
    # a pickup no drop can reach back from: the model refuses, naming the file's node
    doc = mini_lif(
        stations=[
            {
                "stationId": "P",
                "interactionNodeIds": ["n1"],
                "stationDescription": "fleetbid:kind=pickup",
            },
            {
                "stationId": "D",
                "interactionNodeIds": ["n2"],
                "stationDescription": "fleetbid:kind=drop",
            },
        ]
    )
    with pytest.raises(LayoutError, match=r"layouts\[0\]\.nodes\[\d\] \(nodeId 'n\d'\)"):
        read_lif(doc)


def test_lif__station_kind_without_the_tag_comes_from_the_node_actions():
    doc = mini_lif()
    nodes = doc["layouts"][0]["nodes"]
    nodes.append(
        {
            "nodeId": "n3",
            "nodePosition": {"x": 6.0, "y": 4.0},
            "vehicleTypeNodeProperties": [{"vehicleTypeId": "agv"}],
        }
    )

    def act(i: int, *types: str) -> None:
        nodes[i]["vehicleTypeNodeProperties"][0]["actions"] = [
            {"actionType": t, "blockingType": "HARD"} for t in types
        ]

    act(0, "pick")
    act(1, "pick", "drop")
    act(2, "startCharging")
    doc["layouts"][0]["edges"] = [
        {
            "edgeId": f"{a}{b}",
            "startNodeId": a,
            "endNodeId": b,
            "vehicleTypeEdgeProperties": [{"vehicleTypeId": "agv", "rotationAllowed": True}],
        }
        for a, b in [("n1", "n2"), ("n2", "n1"), ("n2", "n3"), ("n3", "n2")]
    ]
    doc["layouts"][0]["stations"] = [
        {"stationId": "S1", "interactionNodeIds": ["n1"], "stationDescription": "rack 1"},
        {"stationId": "S2", "interactionNodeIds": ["n2"]},
        {"stationId": "S3", "interactionNodeIds": ["n3"]},
    ]
    layout = read_lif(doc)
    kinds = {n.station.name: n.station.kind for n in layout.nodes if n.station}
    assert kinds == {"S1": "pickup", "S2": "both", "S3": "charger"}


def test_lif__a_station_of_several_nodes_is_one_station_per_node():
    doc = mini_lif()
    doc["layouts"][0]["edges"].append(
        {
            "edgeId": "e21",
            "startNodeId": "n2",
            "endNodeId": "n1",
            "vehicleTypeEdgeProperties": [{"vehicleTypeId": "agv", "rotationAllowed": False}],
        }
    )
    doc["layouts"][0]["stations"] = [
        {
            "stationId": "Rack",
            "interactionNodeIds": ["n1", "n2"],
            "stationDescription": "fleetbid:kind=both",
        }
    ]
    layout = read_lif(doc)
    assert layout.stations == {"Rack/n1": 0, "Rack/n2": 1}


def test_lif__vehicle_types_choose_nodes_edges_and_speed():
    doc = mini_lif()
    body = doc["layouts"][0]
    body["nodes"].append(
        {
            "nodeId": "n3",
            "nodePosition": {"x": 3.0, "y": 0.0},
            "vehicleTypeNodeProperties": [{"vehicleTypeId": "forklift"}],
        }
    )
    body["edges"][0]["vehicleTypeEdgeProperties"] = [
        {"vehicleTypeId": "agv", "rotationAllowed": False, "maxSpeed": 1.2},
        {"vehicleTypeId": "forklift", "rotationAllowed": False, "maxSpeed": 0.8},
    ]
    body["edges"].append(
        {
            "edgeId": "e13",
            "startNodeId": "n1",
            "endNodeId": "n3",
            "vehicleTypeEdgeProperties": [{"vehicleTypeId": "forklift", "rotationAllowed": False}],
        }
    )
    everyone = read_lif(doc)
    assert [n.id for n in everyone.nodes] == ["n1", "n2", "n3"]
    assert everyone.edges[0].max_speed == 0.8  # the lowest any type declares
    agv = read_lif(doc, vehicle_type_id="agv")
    assert [n.id for n in agv.nodes] == ["n1", "n2"]
    assert agv.edges == (Edge("n1", "n2", 5.0, 1.2),)


def test_lif__edge_length_from_a_trajectory():
    # a quarter circle of radius 2 as a rational quadratic NURBS: length pi
    w = math.sqrt(0.5)
    quarter = {
        "degree": 2,
        "knotVector": [0, 0, 0, 1, 1, 1],
        "controlPoints": [
            {"x": 2.0, "y": 0.0},
            {"x": 2.0, "y": 2.0, "weight": w},
            {"x": 0.0, "y": 2.0},
        ],
    }
    assert trajectory_length(quarter, "t") == pytest.approx(math.pi, rel=1e-4)
    polyline = {
        "degree": 1,
        "knotVector": [0, 0, 0.5, 1, 1],
        "controlPoints": [{"x": 0, "y": 0}, {"x": 3, "y": 0}, {"x": 3, "y": 4}],
    }
    assert trajectory_length(polyline, "t") == pytest.approx(7.0)
    doc = mini_lif()
    doc["layouts"][0]["edges"][0]["vehicleTypeEdgeProperties"][0]["trajectory"] = {
        "degree": 1,
        "knotVector": [0, 0, 0.5, 1, 1],
        "controlPoints": [{"x": 0, "y": 0}, {"x": 0, "y": 4}, {"x": 3, "y": 4}],
    }
    assert read_lif(doc).edges[0].length == pytest.approx(7.0)
    bad = dict(polyline, knotVector=[0, 1])
    with pytest.raises(LayoutError, match=r"t\.knotVector: expected 5"):
        trajectory_length(bad, "t")


def test_lif__the_official_charging_example_reads():
    layout = read_lif(SCHEMAS / "example-10.13-battery-charging-station.json")
    assert layout.map_id == "Layout_Ground_Level"
    charger = layout.nodes[layout.stations["N_CHARGER"]]
    assert charger.station == Station("N_CHARGER", "charger")  # from its startCharging action
    assert layout.travel_steps(1.0)[layout.index["N1"], layout.index["N_CHARGER"]] == 5


def test_lif__unreadable_files_are_refused(tmp_path):
    with pytest.raises(LayoutError, match="cannot read"):
        read_lif(tmp_path / "missing.lif.json")
    bad = tmp_path / "bad.lif.json"
    bad.write_text("{nope")
    with pytest.raises(LayoutError, match="invalid JSON at line 1"):
        read_lif(bad)


# --------------------------------------------------------------------------- MovingAI / MAPD


def mapd() -> Layout:
    return read_movingai(MAP, PD)


def test_movingai__free_cells_and_marks_match_the_files():
    rows = MAP.read_text().splitlines()[3:]
    marks = PD.read_text().splitlines()
    layout = mapd()
    assert layout.grid == (35, 21)
    assert len(layout.nodes) == sum(row.count(".") for row in rows) == 635
    kinds: dict[str, int] = {}
    for n in layout.nodes:
        if n.station is not None:
            kinds[n.station.kind] = kinds.get(n.station.kind, 0) + 1
    text = "".join(marks)
    assert kinds.get("pickup", 0) == text.count("p")
    assert kinds.get("drop", 0) == text.count("d")
    assert kinds.get("both", 0) == text.count("s") + text.count("a") == 302
    assert kinds.get("park", 0) == text.count("e") == 50
    # every free cell has its 4-neighbour free cells, both ways
    free = {(int(n.x), int(n.y)) for n in layout.nodes}
    expected = sum(
        (x + dx, y + dy) in free for x, y in free for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1))
    )
    assert len(layout.edges) == expected == 2208


def test_movingai__y_is_the_row_from_the_top_of_the_file():
    layout = mapd()
    rows = MAP.read_text().splitlines()[3:]
    assert rows[2][7] == "T" and "cell-7-2" not in layout.index
    assert rows[1][7] == "." and "cell-7-1" in layout.index
    node = layout.nodes[layout.index["cell-7-1"]]
    assert (node.x, node.y) == (7.0, 1.0)
    marks = PD.read_text().splitlines()
    assert marks[1][7] == "s"
    assert node.station == Station("s-7-1", "both")


def test_movingai__travel_time_between_known_cells():
    layout = mapd()
    travel = layout.travel_steps(1.0)
    at = layout.index
    # open border rows: the Manhattan distance
    assert travel[at["cell-0-0"], at["cell-34-20"]] == 54
    # (10, 1) → (10, 3): rack row 2 blocks x = 7…16, so round its west end at x = 6:
    # 4 west + 2 south + 4 east = 10 steps (the gap at x = 17 would be 7 + 2 + 7 = 16)
    assert travel[at["cell-10-1"], at["cell-10-3"]] == 10
    # 1 m cells: the same in steps at any speed (a step is the time for 1 m)
    assert layout.travel_steps(0.26)[at["cell-10-1"], at["cell-10-3"]] == 10
    route = [layout.nodes[i].id for i in layout.route("cell-10-1", "cell-10-3")]
    assert len(route) == 11 and route[0] == "cell-10-1" and route[-1] == "cell-10-3"


def test_movingai__every_pickup_reaches_every_drop():
    layout = mapd()
    travel = layout.travel_steps(1.0)
    pick = layout.station_nodes("pickup", "both")
    drop = layout.station_nodes("drop", "both")
    assert pick.size == drop.size == 302
    assert (travel[np.ix_(pick, drop)] < UNREACHABLE).all()
    assert (travel[np.ix_(drop, pick)] < UNREACHABLE).all()
    assert layout.strongly_connected()


def test_movingai__plain_map_and_header_variants(tmp_path):
    path = tmp_path / "tiny.map"
    path.write_text("type octile\nheight 2\nwidth 3\nmap\n.@G\nS.T\n")
    layout = read_movingai(path)
    assert layout.map_id == "tiny" and layout.grid == (3, 2)
    assert [n.id for n in layout.nodes] == ["cell-0-0", "cell-2-0", "cell-0-1", "cell-1-1"]
    assert [(e.start, e.end) for e in layout.edges] == [
        ("cell-0-0", "cell-0-1"),
        ("cell-0-1", "cell-1-1"),
        ("cell-0-1", "cell-0-0"),
        ("cell-1-1", "cell-0-1"),
    ]
    assert layout.stations == {}


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("height 2\nwidth 2\nmap\n..\n", r"height: header says 2 rows, the map has 1"),
        ("height 1\nwidth 3\nmap\n..\n", r"tiny\.map:4 \(row y=0\): expected 3 characters"),
        ("height 1\nwidth 2\nmap\n.x\n", r"x=1: unknown map character 'x'"),
        ("type tile\nheight 1\nwidth 1\nmap\n.\n", "type: expected 'octile'"),
        ("height 1\nmap\n.\n", "width: missing from the header"),
        ("height 1\nwidth 2\n..\n", "expected a header line"),
        ("height 1\nwidth 2\n", "no 'map' line"),
    ],
)
def test_movingai__bad_maps_are_refused_by_line(tmp_path, text, match):
    path = tmp_path / "tiny.map"
    path.write_text(text)
    with pytest.raises(LayoutError, match=match):
        read_movingai(path)


@pytest.mark.parametrize(
    ("marks", "match"),
    [
        ("p@T\n..d\n", r"tiny\.pd:1, cell \(2, 0\): obstacle 'T' on a free map cell '\.'"),
        ("p..\n..d\n", r"cell \(1, 0\): mark '\.' on a blocked map cell '@'"),
        ("pp.\n..d\n", r"cell \(1, 0\): mark 'p' on a blocked map cell '@'"),
        ("p@.\n..\n", r"tiny\.pd:2: expected 3 characters"),
        ("p@.\n", "expected 2 rows like the map"),
        ("p@x\n..d\n", "unknown mark 'x'"),
    ],
)
def test_movingai__bad_marks_are_refused_by_cell(tmp_path, marks, match):
    path = tmp_path / "tiny.map"
    path.write_text("height 2\nwidth 3\nmap\n.@.\n...\n")
    pd = tmp_path / "tiny.pd"
    pd.write_text(marks)
    with pytest.raises(LayoutError, match=match):
        read_movingai(path, pd)


def test_movingai__marks_to_kinds(tmp_path):
    path = tmp_path / "tiny.map"
    path.write_text("height 1\nwidth 6\nmap\n......\n")
    pd = tmp_path / "tiny.pd"
    pd.write_text("pdsae.\n")
    layout = read_movingai(path, pd)
    assert [n.station for n in layout.nodes] == [
        Station("p-0-0", "pickup"),
        Station("d-1-0", "drop"),
        Station("s-2-0", "both"),
        Station("a-3-0", "both"),
        Station("e-4-0", "park"),
        None,
    ]


def test_movingai__parse_map_of_the_benchmark_file():
    rows = parse_map(MAP.read_text(), "warehouse.map")
    assert (len(rows), len(rows[0])) == (21, 35)


# --------------------------------------------------------------------------- shipped layouts


def test_shipped__every_layout_loads_and_is_valid():
    names = shipped_names()
    assert {"fleetbid-warehouse", "fleetbid-warehouse.lif", "mapd-warehouse"} <= set(names)
    for name in ("fleetbid-warehouse", "fleetbid-warehouse.lif", "mapd-warehouse"):
        layout = load_layout(name)
        summary = layout.summary(1.0)
        assert summary["strongly_connected"] and summary["unreachable_pairs"] == 0, name
        assert summary["stations_mutually_reachable"], name


def test_shipped__the_lif_twin_is_the_same_layout_and_valid_lif():
    assert load_layout("fleetbid-warehouse.lif") == load_layout("fleetbid-warehouse")
    validate(json.loads((SHIPPED / "fleetbid-warehouse.lif.json").read_text()))


def test_shipped__mapd_warehouse_is_the_benchmark_map():
    shipped = read_json(SHIPPED / "mapd-warehouse.json")
    direct = mapd()
    assert shipped.map_id == "mapd-warehouse"
    assert (shipped.nodes, shipped.edges, shipped.grid) == (direct.nodes, direct.edges, direct.grid)


def _shared_data() -> Path | None:
    """The project's shared/data beside this checkout, or beside the repository it was cloned
    from (CI runs in a fresh clone elsewhere)."""
    checkout = Path(__file__).resolve().parents[2]
    places = [checkout.parent]
    try:
        origin = subprocess.run(
            ["git", "-C", str(checkout), "remote", "get-url", "origin"],
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        origin = ""
    if origin and "://" not in origin and Path(origin).is_dir():
        places.append(Path(origin).resolve().parent)
    for place in places:
        if (place / "shared" / "data" / "warehouse.map").is_file():
            return place / "shared" / "data"
    return None


def test_shipped__mapd_copies_match_the_shared_data():
    shared = _shared_data()
    if shared is None:
        unavailable(
            "no shared/data beside this checkout or its origin",
            "the MAPD warehouse benchmark files are compared with the project's shared/data",
        )
    assert MAP.read_bytes() == (shared / "warehouse.map").read_bytes()
    assert PD.read_bytes() == (shared / "warehouse.map.pd").read_bytes()


def test_shipped__design_reproduces_the_files_exactly(tmp_path):
    design.write_shipped(tmp_path)
    for name in ("fleetbid-warehouse.json", "fleetbid-warehouse.lif.json", "mapd-warehouse.json"):
        assert (tmp_path / name).read_bytes() == (SHIPPED / name).read_bytes(), name


def test_design__the_warehouse_figures():
    layout = design.fleetbid_warehouse()
    assert layout == design.fleetbid_warehouse()  # deterministic
    figures = design.figures(layout)
    assert figures["nodes"] == 259
    assert figures["edges"] == 378
    assert figures["stations"] == {"both": 4, "charger": 6, "drop": 6, "park": 7, "pickup": 70}
    assert figures["one_way_edges"] == 160
    assert figures["edge_lengths_m"] == [1.0, 1.5]  # node spacing
    speeds = {e.max_speed for e in layout.edges}
    assert speeds == {None, design.AISLE_SPEED, design.DOCK_SPEED, design.CHARGER_SPEED}


def test_design__aisles_alternate_and_docks_are_slow():
    layout = design.fleetbid_warehouse()
    pairs = {(e.start, e.end) for e in layout.edges}
    # aisle 1 runs north (y grows), aisle 2 south
    assert ("aisle-01-00", "aisle-01-01") in pairs and ("aisle-01-01", "aisle-01-00") not in pairs
    assert ("aisle-02-01", "aisle-02-00") in pairs and ("aisle-02-00", "aisle-02-01") not in pairs
    by_pair = {(e.start, e.end): e for e in layout.edges}
    assert by_pair[("dock-1-stage", "dock-1")].max_speed == design.DOCK_SPEED
    assert by_pair[("main-00", "main-01")].max_speed is None
    # a robot at 1 m/s: a dock edge (1.5 m at 0.5 m/s) takes 3 steps, an aisle edge 1
    steps = layout.edge_steps(1.0)
    k = layout.edges.index(by_pair[("dock-1-stage", "dock-1")])
    assert steps[k] == 3
    # every rack pickup reaches every outbound dock
    travel = layout.travel_steps(1.0)
    pick, drop = layout.station_nodes("pickup", "both"), layout.station_nodes("drop", "both")
    assert (travel[np.ix_(pick, drop)] < UNREACHABLE).all()


def test_load_layout__a_map_path_takes_the_marks_beside_it():
    layout = load_layout(MAP)
    assert layout.map_id == "mapd-warehouse"
    assert (layout.nodes, layout.edges) == (mapd().nodes, mapd().edges)
