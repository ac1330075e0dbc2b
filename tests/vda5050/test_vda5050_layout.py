"""VDA 5050 on a floor layout (SPEC §10, issue 6): the master's orders carry the real node and
edge sequence of the route, with the nodes' coordinates, the layout's mapId and node ids and
``allowedDeviationXY``; the repository's vehicle simulator (``fleetbid vda5050-sim --layout``)
follows them, and the fleet sees the vehicle on the layout's nodes.

The floor (metres): a corridor a(0,0) → b(4,0) → c(4,3), two-way, with a slow lane b–c
(``max_speed`` 10 m/s) and a direct a–c edge that is one-way c → a only, so the route from a to
c must go through b; P1 (pickup) at c, D1 (drop) at a.
"""

from __future__ import annotations

import json
import subprocess
from collections.abc import Callable
from pathlib import Path

from support.common import wait_until
from support.vda5050 import Live, Spy, validator

Spawn = Callable[..., subprocess.Popen[bytes]]

LAYOUT = {
    "format": "fleetbid-layout",
    "map_id": "corridor-7",
    "nodes": [
        {"id": "a", "x": 0.0, "y": 0.0, "station": {"name": "D1", "kind": "drop"}},
        {"id": "b", "x": 4.0, "y": 0.0},
        {"id": "c", "x": 4.0, "y": 3.0, "station": {"name": "P1", "kind": "pickup"}},
    ],
    "edges": [
        {"from": "a", "to": "b", "two_way": True},
        {"from": "b", "to": "c", "max_speed": 10.0, "two_way": True},
        {"from": "c", "to": "a"},
    ],
}


def test_orders_on_a_layout__carry_the_route_coordinates_and_map_id_and_the_sim_follows(
    live_factory: Callable[..., Live], spawn_vehicle: Spawn, spy: Spy, tmp_path: Path
) -> None:
    path = tmp_path / "corridor.json"
    path.write_text(json.dumps(LAYOUT))
    live = live_factory(layout=str(path))
    spawn_vehicle("lay1", (0, 0), "--layout", str(path), "--node", "a")
    robot = live.wait_online("fleetbid-lay1")
    assert robot["node"] == "a" and robot["position"] == [0.0, 0.0]
    task = live.post_task("P1", "D1")  # c → a; the vehicle stands at a
    done = live.wait_status(task["id"], "completed", 20)
    assert done["robot"] == "fleetbid-lay1"

    (order,) = spy.of("order")
    validator("order").validate(order)
    nodes, edges = order["nodes"], order["edges"]
    # a → b → c (pick) → a (drop) along the layout's edges: c → a is the one-way edge
    assert [n["nodeId"] for n in nodes] == ["a", "b", "c", "a"]
    assert [n["sequenceId"] for n in nodes] == [0, 2, 4, 6]
    assert [(n["nodePosition"]["x"], n["nodePosition"]["y"]) for n in nodes] == [
        (0.0, 0.0),
        (4.0, 0.0),
        (4.0, 3.0),
        (0.0, 0.0),
    ]
    assert {n["nodePosition"]["mapId"] for n in nodes} == {"corridor-7"}
    assert all(n["nodePosition"]["allowedDeviationXY"] > 0 for n in nodes)
    assert [a["actionType"] for a in nodes[2]["actions"]] == ["pick"]
    assert [a["actionType"] for a in nodes[3]["actions"]] == ["drop"]
    assert [(e["startNodeId"], e["endNodeId"], e["edgeId"]) for e in edges] == [
        ("a", "b", "a->b"),
        ("b", "c", "b->c"),
        ("c", "a", "c->a"),
    ]
    assert [e["sequenceId"] for e in edges] == [1, 3, 5]
    assert [e["length"] for e in edges] == [4.0, 3.0, 5.0]
    assert [e.get("maxSpeed") for e in edges] == [None, 10.0, None]

    states = spy.of("state")
    assert {s["agvPosition"]["mapId"] for s in states if s.get("agvPosition")} == {"corridor-7"}
    assert "b" in {s["lastNodeId"] for s in states}  # it drove the route, node by node
    here = wait_until(
        lambda: (r := live.robot("fleetbid-lay1")) and r["node"] == "a" and r, 5, "back at a"
    )
    assert here["position"] == [0.0, 0.0] and here["edge"] is None
    assert spy.validate_all() > 5


def test_vda5050_sim__a_node_not_on_its_layout_is_refused(tmp_path: Path) -> None:
    from support.common import fleetbid_cmd

    path = tmp_path / "corridor.json"
    path.write_text(json.dumps(LAYOUT))
    proc = subprocess.run(
        [*fleetbid_cmd(), "vda5050-sim", "--serial", "x", "--layout", str(path), "--node", "q"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and "--node: no node 'q'" in proc.stderr, proc.stderr


def test_factsheet_speed__a_faster_vehicle_farther_away_gets_the_task(
    live_factory: Callable[..., Live], spawn_vehicle: Spawn, tmp_path: Path
) -> None:
    """The factsheet's ``physicalParameters.speedMax`` is the vehicle's speed class (SPEC §10
    time; the fleet's clock is 1 m a step at 20 m/s). To P1 at c: "near" at b, 3 m over the
    10 m/s lane at its 5 m/s = 12 steps; "far" at a, 4 m at 20 m/s + 3 m at 10 m/s = 10 steps.
    At one speed for all, near (6 steps) would win; it registered first, so a tie would too."""
    path = tmp_path / "corridor.json"
    path.write_text(json.dumps(LAYOUT))
    live = live_factory(layout=str(path), dispatcher="hungarian")
    spawn_vehicle("near", (4, 0), "--layout", str(path), "--node", "b", speed=5.0)
    wait_until(lambda: (r := live.robot("fleetbid-near")) and r["speed"] == 5.0, 10, "near")
    spawn_vehicle("far", (0, 0), "--layout", str(path), "--node", "a", speed=20.0)
    wait_until(lambda: (r := live.robot("fleetbid-far")) and r["speed"] == 20.0, 10, "far")
    task = live.post_task("P1", "D1")
    done = live.wait_status(task["id"], "completed", 20)
    assert done["robot"] == "fleetbid-far"
