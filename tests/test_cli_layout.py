"""``fleetbid layout check / convert / list`` (SPEC §10): what a user reads, and one line with
exit status 2 naming the element on a broken layout."""

from __future__ import annotations

import json

import pytest

from fleetbid.cli import main
from fleetbid.core.layout import grid_layout, read_json


def floor(**changes):
    """A small hall: pickup P at a, drop D at c, a charger at d, two-way lanes a–b–c–d–a."""
    data = {
        "format": "fleetbid-layout",
        "version": 1,
        "map_id": "hall",
        "name": "Hall",
        "nodes": [
            {"id": "a", "x": 0, "y": 0, "station": {"name": "P", "kind": "pickup"}},
            {"id": "b", "x": 3, "y": 0},
            {"id": "c", "x": 3, "y": 4, "station": {"name": "D", "kind": "drop"}},
            {"id": "d", "x": 0, "y": 4, "station": {"name": "C", "kind": "charger"}},
        ],
        "edges": [
            {"from": "a", "to": "b", "two_way": True},
            {"from": "b", "to": "c", "two_way": True, "max_speed": 0.5},
            {"from": "c", "to": "d", "two_way": True},
            {"from": "d", "to": "a", "two_way": True},
        ],
    }
    data.update(changes)
    return data


def write(tmp_path, data, name="hall.json"):
    path = tmp_path / name
    path.write_text(json.dumps(data))
    return str(path)


def test_layout_check__prints_the_summary(tmp_path, capsys):
    assert main(["layout", "check", write(tmp_path, floor())]) == 0
    text = capsys.readouterr().out
    assert "layout hall (Hall)" in text
    assert "nodes      4" in text
    assert "edges      8 (directed)" in text
    assert "stations   1 pickup, 1 drop, 1 charger" in text
    assert "all stations mutually reachable: yes" in text
    assert "every node reaches every other: yes" in text
    # b → c: 4 m at half speed (8 steps) beats round by a and d (3 + 4 + 3 = 10)
    assert "largest travel time: 8 steps at 1 m/s" in text


def test_layout_check__json_and_speed(tmp_path, capsys):
    assert main(["layout", "check", write(tmp_path, floor()), "--json", "--speed", "2"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["map_id"] == "hall" and summary["stations"] == {
        "pickup": 1,
        "drop": 1,
        "charger": 1,
    }
    # at 2 m/s b → c takes 16 steps: round by a and d (10) is quicker
    assert summary["speed"] == 2.0 and summary["max_travel_steps"] == 10
    assert summary["stations_mutually_reachable"] is True


def test_layout_check__traffic_line_and_a_warning_for_a_floor_without_loops(tmp_path, capsys):
    assert main(["layout", "check", write(tmp_path, floor())]) == 0
    text = capsys.readouterr().out
    assert "traffic    4 nodes on loops, 0 dead-end spurs" in text and "warning" not in text
    corridor = floor(
        nodes=[*floor()["nodes"], {"id": "e", "x": 6, "y": 0}],
        edges=[{"from": u, "to": v, "two_way": True} for u, v in ("ab", "bc", "cd", "be")],
    )
    assert main(["layout", "check", write(tmp_path, corridor, "corridor.json")]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "traffic 0 nodes on loops" in text
    assert "traffic warning: 5 nodes in parts with no loop" in text
    assert main(["layout", "check", write(tmp_path, corridor, "corridor.json"), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["traffic"]["tree_nodes"] == 5 and summary["traffic"]["core_nodes"] == 0


def test_layout_check__grid(capsys):
    assert main(["layout", "check", "grid:10x10"]) == 0
    text = capsys.readouterr().out
    assert "layout grid:10x10" in text and "nodes      100 (grid 10 × 10)" in text
    assert "edges      360" in text and "stations   none" in text
    assert "largest travel time: 18 steps" in text


def test_layout_check__one_way_floor_says_which_pairs_lack_a_route(tmp_path, capsys):
    data = floor()
    data["nodes"].append({"id": "e", "x": 9, "y": 9})
    data["edges"].append({"from": "e", "to": "a"})
    assert main(["layout", "check", write(tmp_path, data)]) == 0
    assert "every node reaches every other: no (4 ordered node pairs" in capsys.readouterr().out


def _broken(mutate):
    data = floor()
    mutate(data)
    return data


BROKEN = {
    "dangling edge": (
        lambda d: d["edges"].append({"from": "c", "to": "x"}),
        "edges[4] edge 'c'→'x': end node 'x' does not exist",
    ),
    "duplicate id": (
        lambda d: d["nodes"].append({"id": "b", "x": 5, "y": 5}),
        "nodes[4] node 'b': duplicate id (nodes 1 and 4 share it)",
    ),
    "unknown station kind": (
        lambda d: d["nodes"][1].update(station={"name": "X", "kind": "dock"}),
        "nodes[1] station 'X' (node 'b'): unknown kind 'dock'",
    ),
    "unreachable pickup and drop": (
        # a second pickup e that c reaches, but that reaches nothing
        lambda d: d.update(
            nodes=[
                *d["nodes"],
                {"id": "e", "x": 6, "y": 4, "station": {"name": "E", "kind": "pickup"}},
            ],
            edges=[*d["edges"], {"from": "c", "to": "e"}],
        ),
        "nodes[4] stations 'E' and 'D': the pickup station 'E' (node 'e') and the drop station 'D' "
        "(node 'c') are not mutually reachable (no route from 'e' to 'c')",
    ),
    "station no one reaches": (
        lambda d: d.update(
            nodes=[
                *d["nodes"],
                {"id": "e", "x": 6, "y": 4, "station": {"name": "E", "kind": "park"}},
            ],
            edges=[*d["edges"], {"from": "e", "to": "c"}],
        ),
        "nodes[4] station 'E' (node 'e'): no other station can reach it",
    ),
}


@pytest.mark.parametrize("case", BROKEN, ids=list(BROKEN))
def test_layout_check__broken_layout_exits_2_with_one_line(tmp_path, capsys, case):
    mutate, needle = BROKEN[case]
    path = write(tmp_path, _broken(mutate))
    assert main(["layout", "check", path]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith(f"fleetbid: error: {path}: {needle}"), lines[0]
    assert captured.out == ""


@pytest.mark.parametrize(
    ("spec", "needle"),
    [
        ("grid:0x3", "grid width: must be a whole number ≥ 1"),
        ("grid:3by3", "grid:3by3: expected grid:WxH"),
        ("nowhere", "nowhere: not a layout: neither grid:WxH, nor a shipped layout"),
        ("missing/floor.json", "missing/floor.json: no such file"),
    ],
)
def test_layout_check__bad_spec_exits_2(capsys, spec, needle):
    assert main(["layout", "check", spec]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("fleetbid: error: ") and needle in err and "\n" not in err


def test_layout_check__bad_speed_names_the_option(capsys):
    assert main(["layout", "check", "grid:3x3", "--speed", "0"]) == 2
    assert "--speed: must be a positive number" in capsys.readouterr().err


def test_layout_convert__grid_to_json_and_back(tmp_path, capsys):
    target = tmp_path / "grid.json"
    assert main(["layout", "convert", "grid:6x4", str(target)]) == 0
    assert f"wrote {target} (grid:6x4: 24 nodes, 76 edges, 0 stations)" in capsys.readouterr().err
    assert read_json(target) == grid_layout(6, 4)
    # refuses to replace unless told
    assert main(["layout", "convert", "grid:6x4", str(target)]) == 2
    assert "exists (give --force to replace it)" in capsys.readouterr().err
    assert main(["layout", "convert", "grid:3x3", str(target), "--force"]) == 0
    assert read_json(target) == grid_layout(3, 3)


def test_layout_convert__json_to_lif_and_back(tmp_path, capsys):
    pytest.importorskip("fleetbid.core.layout.lif")
    source = write(tmp_path, floor())
    lif = tmp_path / "hall.lif.json"
    assert main(["layout", "convert", source, str(lif)]) == 0
    assert main(["layout", "check", str(lif), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["nodes"] == 4 and summary["edges"] == 8 and summary["max_travel_steps"] == 8


def test_layout_convert__broken_input_exits_2(tmp_path, capsys):
    data = floor()
    data["edges"].append({"from": "a", "to": "q"})
    assert main(["layout", "convert", write(tmp_path, data), str(tmp_path / "out.json")]) == 2
    assert "end node 'q' does not exist" in capsys.readouterr().err
    assert not (tmp_path / "out.json").exists()


def test_layout_list__names_the_shipped_and_the_grid(capsys):
    assert main(["layout", "list", "--json"]) == 0
    listing = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert listing["builtin"] == ["grid:WxH"]
    assert isinstance(listing["shipped"], list)
