"""The layout model of SPEC §10 (``fleetbid.core.layout``): checks that name the element, travel
times against brute force, routes (shortest, deterministic, x-then-y on grids), the JSON format."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from fleetbid.contracts.errors import ConfigError
from fleetbid.core.layout import (
    STATION_KINDS,
    UNREACHABLE,
    Edge,
    Layout,
    LayoutError,
    Node,
    Station,
    cell_id,
    grid_layout,
    load_layout,
    read_json,
    save_layout,
    shipped_names,
    write_json,
)
from fleetbid.core.layout.fleetbid_json import to_dict


def N(node_id, x, y, kind=None, name=None):
    return Node(node_id, x, y, Station(name or node_id.upper(), kind) if kind else None)


def two_way(a, b, **kw):
    return [Edge(a, b, **kw), Edge(b, a, **kw)]


def line(*ids):
    """Nodes ``ids`` 1 m apart on the x axis."""
    return [Node(i, float(k), 0.0) for k, i in enumerate(ids)]


# ----------------------------------------------------------------------------- checks

CASES = {
    "dangling end": (
        line("a"),
        [Edge("a", "b", 1.0)],
        "edge 'a'→'b': end node 'b' does not exist",
    ),
    "dangling start": (line("a"), [Edge("x", "a", 1.0)], "edge 'x'→'a': start node 'x' does"),
    "duplicate id": (
        [Node("a", 0, 0), Node("b", 1, 0), Node("a", 2, 0)],
        [],
        "node 'a': duplicate id (nodes 0 and 2 share it)",
    ),
    "empty id": ([Node("", 0, 0)], [], "node '': the id must be a non-empty string"),
    "self-loop": (line("a", "b"), [Edge("a", "a", 1.0)], "edge 'a'→'a': a self-loop"),
    "zero length": (line("a", "b"), [Edge("a", "b", 0.0)], "edge 'a'→'b': length must be a"),
    "negative length": (line("a", "b"), [Edge("a", "b", -2.0)], "edge 'a'→'b': length must"),
    "nan length": (line("a", "b"), [Edge("a", "b", math.nan)], "edge 'a'→'b': length must"),
    "shared position": (
        [Node("a", 1, 1), Node("b", 1, 1)],
        [Edge("a", "b")],
        "edge 'a'→'b': length 0: its nodes share a position",
    ),
    "zero max_speed": (
        line("a", "b"),
        [Edge("a", "b", max_speed=0.0)],
        "edge 'a'→'b': max_speed must be a positive number",
    ),
    "infinite coordinate": (
        [Node("a", math.inf, 0)],
        [],
        "node 'a': coordinates (inf, 0) are not finite",
    ),
    "unknown kind": (
        [N("a", 0, 0, "dock")],
        [],
        "station 'A' (node 'a'): unknown kind 'dock' (one of pickup, drop, both, charger, park)",
    ),
    "duplicate station": (
        [N("a", 0, 0, "pickup", "S"), N("b", 1, 0, "drop", "S")],
        two_way("a", "b"),
        "station 'S' (node 'b'): duplicate station name (node 'a' has it)",
    ),
    "station nobody reaches": (
        [N("a", 0, 0, "pickup"), N("b", 1, 0, "drop"), N("c", 2, 0, "charger")],
        [*two_way("a", "b"), Edge("c", "b")],
        "station 'C' (node 'c'): no other station can reach it",
    ),
    "pickup and drop not mutual": (
        [N("a", 0, 0, "pickup"), N("b", 1, 0, "drop"), N("c", 2, 0, "pickup")],
        [*two_way("a", "b"), Edge("b", "c")],
        "stations 'C' and 'B': the pickup station 'C' (node 'c') and the drop station 'B' "
        "(node 'b') are not mutually reachable (no route from 'c' to 'b')",
    ),
    "no nodes": ([], [], "nodes: a layout needs at least one node"),
}


@pytest.mark.parametrize("case", CASES, ids=list(CASES))
def test_layout__refused_naming_the_element(case):
    nodes, edges, message = CASES[case]
    with pytest.raises(LayoutError) as info:
        Layout("m", nodes, edges)
    assert isinstance(info.value, ConfigError)  # exit 2 in the CLI, 422 in the service
    assert str(info.value).startswith(message)


def test_layout__error_refers_to_the_input_element():
    with pytest.raises(LayoutError) as info:
        Layout("m", line("a", "b"), [Edge("a", "b"), Edge("b", "z")])
    assert info.value.ref == ("edges", 1)
    assert info.value.element == "edge 'b'→'z'"


def test_layout__error_survives_pickling():
    import pickle

    err = LayoutError("edge 'a'→'b'", "end node 'b' does not exist", ref=("edges", 0))
    back = pickle.loads(pickle.dumps(err))
    assert str(back) == str(err) and back.ref == ("edges", 0) and back.field == err.field


def test_layout__map_id_and_grid_checked():
    with pytest.raises(LayoutError, match="map_id: must be a non-empty string"):
        Layout("", line("a"), [])
    with pytest.raises(LayoutError, match=r"node 'b': \(1.5, 0\) is not a cell of the 3 × 1"):
        Layout("m", [Node("a", 0, 0), Node("b", 1.5, 0)], [], grid=(3, 1))
    with pytest.raises(LayoutError, match="node 'b': shares cell"):
        Layout("m", [Node("a", 0, 0), Node("b", 0, 0)], [], grid=(3, 1))


def test_layout__attributes():
    floor = Layout(
        "hall",
        [N("a", 0, 0, "pickup"), Node("b", 3, 4), N("c", 3, 0, "drop"), N("d", 0, 4, "park")],
        [
            *two_way("a", "b"),
            *two_way("b", "c", length=2.0),
            Edge("d", "a", max_speed=0.5),
            Edge("a", "d"),
        ],
        name="Hall",
    )
    assert floor.map_id == "hall" and floor.name == "Hall" and floor.grid is None
    assert floor.index == {"a": 0, "b": 1, "c": 2, "d": 3}
    assert floor.xy.tolist() == [[0, 0], [3, 4], [3, 0], [0, 4]]
    assert floor.xy.dtype == np.float64
    assert [e.length for e in floor.edges] == [5.0, 5.0, 2.0, 2.0, 4.0, 4.0]
    assert floor.stations == {"A": 0, "C": 2, "D": 3}
    assert floor.station_nodes().tolist() == [0, 2, 3]
    assert floor.station_nodes("drop", "pickup").tolist() == [0, 2]
    assert floor.station_nodes("both").tolist() == []
    assert floor.successors("b") == [0, 2] and floor.successors(3) == [0]
    assert floor.successors("a") == [1, 3]
    assert floor.out_edges("b") == [1, 2]
    with pytest.raises(LayoutError, match="unknown station kind 'dock'"):
        floor.station_nodes("dock")
    with pytest.raises(LayoutError, match="node 'zz': not a node of layout 'hall'"):
        floor.route("a", "zz")


def test_layout__station_kinds():
    assert STATION_KINDS == ("pickup", "drop", "both", "charger", "park")


# ----------------------------------------------------------------------------- time


def test_edge_steps__spec_formula():
    floor = Layout(
        "m",
        line("a", "b", "c", "d"),
        [
            Edge("a", "b", 2.5),  # halves round up
            Edge("b", "c", 0.3),  # at least one step
            Edge("c", "d", 4.0, max_speed=0.5),  # v_eff = 0.5 of v = 1: twice the time
            Edge("d", "c", 2.4),
        ],
    )
    assert floor.edge_steps().tolist() == [3, 1, 8, 2]
    assert floor.edge_steps(0.25).tolist() == [3, 1, 4, 2]  # below the cap: no slowdown
    assert floor.edge_steps(2.0).tolist() == [3, 1, 16, 2]
    assert floor.edge_steps().dtype == np.int64
    with pytest.raises(LayoutError, match="speed: must be a positive number"):
        floor.edge_steps(0.0)


def test_edge_steps__speed_classes_share_the_clock_of_step_speed():
    floor = Layout("m", line("a", "b", "c"), [Edge("a", "b", 4.0), Edge("b", "c", 4.0, 0.5)])
    # one step: 1 m at 1 m/s; a 0.5 m/s robot needs twice as many, a 2 m/s robot half
    assert floor.edge_steps(0.5, step_speed=1.0).tolist() == [8, 8]
    assert floor.edge_steps(2.0, step_speed=1.0).tolist() == [2, 8]  # capped at 0.5 on b→c
    assert floor.edge_steps(1.0, step_speed=1.0).tolist() == floor.edge_steps(1.0).tolist()
    assert floor.travel_steps(2.0, step_speed=1.0)[0, 2] == 10
    assert floor.route("a", "c", 2.0, step_speed=1.0) == [0, 1, 2]


def bellman_ford(n, arcs):
    d = np.full((n, n), math.inf)
    np.fill_diagonal(d, 0)
    for _ in range(n):
        for s, t, w in arcs:
            d[:, t] = np.minimum(d[:, t], d[:, s] + w)
    return d


def random_layout(rng, n):
    nodes = [Node(f"n{i}", float(rng.uniform(0, 8)), float(rng.uniform(0, 8))) for i in range(n)]
    edges = []
    for _ in range(int(rng.integers(n, 3 * n))):
        a, b = rng.choice(n, size=2, replace=False)
        length = None if rng.random() < 0.3 else float(rng.uniform(0.2, 6))
        max_speed = None if rng.random() < 0.5 else float(rng.uniform(0.1, 1.5))
        edges.append(Edge(f"n{a}", f"n{b}", length, max_speed))
    return Layout("random", nodes, edges)


@pytest.mark.parametrize("seed", range(40))
def test_travel_steps__equal_bellman_ford(seed):
    rng = np.random.default_rng(seed)
    floor = random_layout(rng, int(rng.integers(2, 12)))
    for speed, step_speed in ((1.0, None), (0.26, None), (1.2, None), (0.5, 1.0), (1.5, 1.0)):
        step = speed if step_speed is None else step_speed
        length = [e.length for e in floor.edges]
        cap = [math.inf if e.max_speed is None else e.max_speed for e in floor.edges]
        steps = [
            max(1, math.floor(x * (1.0 if min(speed, c) == step else step / min(speed, c)) + 0.5))
            for x, c in zip(length, cap, strict=True)
        ]
        assert floor.edge_steps(speed, step_speed=step_speed).tolist() == steps
        arcs = [
            (floor.index[e.start], floor.index[e.end], w)
            for e, w in zip(floor.edges, steps, strict=True)
        ]
        want = bellman_ford(len(floor), arcs)
        want = np.where(np.isinf(want), UNREACHABLE, want).astype(np.int64)
        assert np.array_equal(floor.travel_steps(speed, step_speed=step_speed), want)
        for a in range(len(floor)):
            for b in range(len(floor)):
                if want[a, b] < UNREACHABLE:
                    route = floor.route(a, b, speed, step_speed=step_speed)
                    check_route(floor, route, a, b, steps, want[a, b])


def check_route(floor, route, a, b, steps, want):
    """``route`` leads from a to b along edges (``steps`` each) in the travel time ``want``."""
    assert route[0] == a and route[-1] == b
    total = 0
    for u, v in itertools.pairwise(route):
        total += min(
            int(steps[k]) for k in floor.out_edges(u) if floor.index[floor.edges[k].end] == v
        )
    assert total == want


def test_travel_steps__cached_read_only_and_unreachable_sentinel():
    floor = Layout("m", line("a", "b", "c"), [Edge("a", "b"), Edge("b", "c")])
    t = floor.travel_steps()
    assert t is floor.travel_steps(1.0)
    assert not t.flags.writeable
    assert t.tolist() == [[0, 1, 2], [UNREACHABLE, 0, 1], [UNREACHABLE, UNREACHABLE, 0]]
    assert 2 * UNREACHABLE < 2**31  # two sentinels add up within int32
    with pytest.raises(LayoutError, match="route 'c'→'a': no route leads from 'c' to 'a'"):
        floor.route("c", "a")


def test_travel_steps__parallel_edges_take_the_quickest():
    floor = Layout("m", line("a", "b"), [Edge("a", "b", 5.0), Edge("a", "b", 2.0), Edge("b", "a")])
    assert floor.travel_steps().tolist() == [[0, 2], [1, 0]]
    assert floor.route("a", "b") == [0, 1]


# ----------------------------------------------------------------------------- routes


def test_route__one_way_edges_respected():
    # a → b → c one way, back c → a: from b to a goes round through c
    floor = Layout("m", line("a", "b", "c"), [Edge("a", "b"), Edge("b", "c"), Edge("c", "a")])
    assert floor.travel_steps()[1, 0] == 3  # b→c (1) + c→a (2 m)
    assert floor.route("b", "a") == [1, 2, 0]
    assert floor.route("c", "b") == [2, 0, 1]
    assert floor.route("a", "a") == [0]


def test_route__ties_go_to_the_first_out_edge_in_edge_order():
    nodes = [Node("a", 0, 0), Node("b", 1, 1), Node("c", 1, -1), Node("d", 2, 0)]
    via_b = [Edge("a", "b"), Edge("a", "c"), Edge("b", "d"), Edge("c", "d")]
    via_c = [via_b[1], via_b[0], *via_b[2:]]
    assert Layout("m", nodes, via_b).route("a", "d") == [0, 1, 3]
    assert Layout("m", nodes, via_c).route("a", "d") == [0, 2, 3]
    # deterministic: the same input gives the same route, call after call
    again = Layout("m", nodes, via_b)
    assert [again.route("a", "d") for _ in range(3)] == [[0, 1, 3]] * 3


def x_then_y(a, b):
    """SPEC §3's path from cell a to cell b: first along x, then along y."""
    (x, y), path = a, [a]
    while x != b[0]:
        x += 1 if b[0] > x else -1
        path.append((x, y))
    while y != b[1]:
        y += 1 if b[1] > y else -1
        path.append((x, y))
    return path


def test_grid__travel_steps_equal_manhattan():
    for w, h in ((10, 10), (7, 3), (1, 5)):
        floor = grid_layout(w, h)
        xy = floor.xy.astype(np.int64)
        manhattan = np.abs(xy[:, None, :] - xy[None, :, :]).sum(-1)
        assert np.array_equal(floor.travel_steps(), manhattan)
        assert np.array_equal(floor.travel_steps(0.26), manhattan)  # one step: 1 m at any speed


def test_grid__routes_are_x_then_y_for_all_pairs():
    floor = grid_layout(10, 10)
    cells = [(int(x), int(y)) for x, y in floor.xy]
    for a in range(len(floor)):
        for b in range(len(floor)):
            assert [cells[i] for i in floor.route(a, b)] == x_then_y(cells[a], cells[b])


def test_grid__ids_index_and_map_id():
    floor = grid_layout(4, 3)
    assert floor.map_id == "grid:4x3" and floor.grid == (4, 3)
    assert floor.nodes[floor.index[cell_id(2, 1)]] == Node("cell-2-1", 2.0, 1.0)
    assert floor.index["cell-2-1"] == 1 * 4 + 2
    assert len(floor.edges) == 2 * (3 * 3 + 4 * 2)
    with pytest.raises(LayoutError, match="grid width: must be a whole number ≥ 1"):
        grid_layout(0, 3)


# ----------------------------------------------------------------------------- JSON


def hall():
    return Layout(
        "hall-3",
        [
            N("a", 0, 0, "pickup", "P1"),
            Node("b", 4, 0),
            N("c", 4, 3, "drop", "D1"),
            N("d", 0, 3, "charger", "C1"),
        ],
        [
            *two_way("a", "b", max_speed=0.5),
            Edge("b", "c", 3.2),
            Edge("c", "d"),
            Edge("d", "a"),
        ],
        name="Hall 3 — north",
    )


def test_json__round_trip(tmp_path):
    floor = hall()
    path = write_json(floor, tmp_path / "hall.json")
    back = read_json(path)
    assert back == floor
    assert back.edges == floor.edges and back.nodes == floor.nodes
    assert np.array_equal(back.travel_steps(0.8), floor.travel_steps(0.8))
    data = json.loads(path.read_text())
    assert data["format"] == "fleetbid-layout" and data["version"] == 1
    assert data["edges"][2] == {"from": "b", "to": "c", "length": 3.2}
    assert data["edges"][3] == {"from": "c", "to": "d"}  # Euclidean: no length written
    assert read_json(data) == floor  # the parsed object reads the same
    grid = grid_layout(5, 4)
    assert read_json(write_json(grid, tmp_path / "grid.json")) == grid


def test_json__two_way_adds_the_reverse_edge():
    data = to_dict(hall())
    data["edges"] = [
        {"from": "a", "to": "b", "max_speed": 0.5, "two_way": True},
        {"from": "b", "to": "c", "length": 3.2},
        {"from": "c", "to": "d"},
        {"from": "d", "to": "a"},
    ]
    assert read_json(data) == hall()


BAD_JSON = {
    "dangling edge": (
        lambda d: d["edges"].append({"from": "c", "to": "zz"}),
        "layout: edges[5] edge 'c'→'zz': end node 'zz' does not exist",
    ),
    "dangling reverse": (
        lambda d: d["edges"].append({"from": "zz", "to": "c", "two_way": True}),
        "layout: edges[5] edge 'zz'→'c': start node 'zz' does not exist",
    ),
    "duplicate id": (
        lambda d: d["nodes"].append({"id": "b", "x": 9, "y": 9}),
        "layout: nodes[4] node 'b': duplicate id",
    ),
    "unknown kind": (
        lambda d: d["nodes"][1].update(station={"name": "X", "kind": "dock"}),
        "layout: nodes[1] station 'X' (node 'b'): unknown kind 'dock'",
    ),
    "bad coordinate": (
        lambda d: d["nodes"][2].update(x="4"),
        'layout: nodes[2].x: expected a number, got "4"',
    ),
    "misspelt key": (
        lambda d: d["edges"][0].update(max_sped=1),
        "layout: edges[0]: unknown key 'max_sped'",
    ),
    "missing key": (lambda d: d["nodes"][0].pop("y"), "layout: nodes[0]: missing 'y'"),
    "wrong format": (
        lambda d: d.update(format="lif"),
        "layout: format: expected 'fleetbid-layout', got 'lif'",
    ),
    "newer version": (
        lambda d: d.update(version=2),
        "layout: version: 2 is newer than this fleetbid reads (up to 1)",
    ),
    "two_way not a flag": (
        lambda d: d["edges"][0].update(two_way="yes"),
        'layout: edges[0].two_way: expected true or false, got "yes"',
    ),
    "bad length": (
        lambda d: d["edges"][2].update(length=-1),
        "layout: edges[2] edge 'b'→'c': length must be a positive number",
    ),
}


@pytest.mark.parametrize("case", BAD_JSON, ids=list(BAD_JSON))
def test_json__errors_name_the_path_and_the_element(case):
    mutate, message = BAD_JSON[case]
    data = to_dict(hall())
    mutate(data)
    with pytest.raises(LayoutError) as info:
        read_json(data)
    assert str(info.value).startswith(message), str(info.value)


def test_json__file_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": ')
    with pytest.raises(LayoutError, match=r"bad.json: not JSON \(line 1, column 12"):
        read_json(bad)
    with pytest.raises(LayoutError, match=r"missing\.json: no such file"):
        read_json(tmp_path / "missing.json")
    data = to_dict(hall())
    data["edges"].append({"from": "a", "to": "q"})
    (tmp_path / "hall.json").write_text(json.dumps(data))
    with pytest.raises(LayoutError, match=r"hall.json: edges\[5\] edge 'a'→'q': end node"):
        read_json(tmp_path / "hall.json")


# ----------------------------------------------------------------------------- loading


def test_load_layout__grid_file_and_errors(tmp_path):
    assert load_layout("grid:10x10") == grid_layout(10, 10)
    path = write_json(hall(), tmp_path / "hall.json")
    assert load_layout(path) == hall() and load_layout(str(path)) == hall()
    with pytest.raises(LayoutError, match="grid:10: expected grid:WxH"):
        load_layout("grid:10")
    with pytest.raises(LayoutError, match="no-such-floor: not a layout: neither grid:WxH"):
        load_layout("no-such-floor")
    with pytest.raises(LayoutError, match=r"floor.txt: no such file"):
        load_layout(tmp_path / "floor.txt")
    (tmp_path / "floor.txt").write_text("")
    with pytest.raises(LayoutError, match=r"floor.txt: unknown layout file type '.txt'"):
        load_layout(tmp_path / "floor.txt")
    with pytest.raises(LayoutError, match="unknown layout file type"):
        save_layout(hall(), tmp_path / "hall.yaml")


def test_load_layout__every_shipped_name_loads():
    for name in shipped_names():
        floor = load_layout(name)
        assert len(floor) > 0, name


def test_load_layout__lif_by_content(tmp_path):
    pytest.importorskip("fleetbid.core.layout.lif")
    path = save_layout(hall(), tmp_path / "hall.lif.json")
    back = load_layout(path)
    assert back.map_id == "hall-3"
    assert np.array_equal(back.travel_steps(), hall().travel_steps())
