"""Messages, topics, the map and the order builder, checked against the official schemas."""

from __future__ import annotations

import itertools
import json
import re

import pytest

from fleetbid.contracts.vda5050 import models as m
from fleetbid.contracts.vda5050.mapping import NodeMap, build_order, grid_path, task_of_order
from fleetbid.contracts.vda5050.topics import HeaderIds, Topics
from fleetbid.contracts.world import load_map
from fleetbid.robot.vda5050_sim import SimConfig, make_vehicles
from support.vda5050 import validator

ISO = re.compile(r"^\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}Z$")


@pytest.fixture
def nodes() -> NodeMap:
    return NodeMap(load_map(None), origin=(10.0, -2.0))


def _order(nodes: NodeMap, **kw: object) -> m.Order:
    args: dict[str, object] = {
        "header_id": 7,
        "manufacturer": "acme",
        "serial": "agv-1",
        "order_id": "t1~abc",
        "task_id": "t1",
        "here": (0, 0),
        "start": (2, 1),
        "end": (2, 4),
    }
    args.update(kw)
    return build_order(nodes, **args)  # type: ignore[arg-type]


def test_order__last_node_pick_drop_even_odd_sequence_all_released(nodes: NodeMap) -> None:
    order = _order(nodes)
    data = json.loads(m.dump(order))
    validator("order").validate(data)
    ids = [n["nodeId"] for n in data["nodes"]]
    # x first, then y (SPEC §3); (0, 0) is the dock, (2, 4) shelf-a, (2, 1) the start
    assert ids == [
        "dock",
        "cell-1-0",
        "cell-2-0",
        "cell-2-1",
        "cell-2-2",
        "cell-2-3",
        "shelf-a",
    ]
    assert [n["sequenceId"] for n in data["nodes"]] == [0, 2, 4, 6, 8, 10, 12]
    assert [e["sequenceId"] for e in data["edges"]] == [1, 3, 5, 7, 9, 11]
    assert all(n["released"] for n in data["nodes"]) and all(e["released"] for e in data["edges"])
    assert [(e["startNodeId"], e["endNodeId"]) for e in data["edges"]] == list(
        itertools.pairwise(ids)
    )
    actions = {n["nodeId"]: n["actions"] for n in data["nodes"]}
    assert [a["actionType"] for a in actions["cell-2-1"]] == ["pick"]
    assert [a["actionType"] for a in actions["shelf-a"]] == ["drop"]
    assert all(a["blockingType"] == "HARD" for a in actions["cell-2-1"] + actions["shelf-a"])
    assert all(actions[i] == [] for i in ids if i not in ("cell-2-1", "shelf-a"))
    assert data["nodes"][0]["nodePosition"] == {
        "x": 10.0,
        "y": -2.0,
        "allowedDeviationXY": 0.1,  # the standard's spelling (was the 2.0 schema's "Xy")
        "mapId": "report-10x10",
    }
    assert data["nodes"][-1]["nodePosition"]["x"] == 12.0
    assert data["nodes"][-1]["nodePosition"]["y"] == 2.0
    assert ISO.match(data["timestamp"]) and data["version"] == "2.0.0"
    assert "zoneSetId" not in data  # empty fields are left out
    assert task_of_order(data["orderId"]) == "t1"


def test_order__vehicle_on_start_and_picked_variants(nodes: NodeMap) -> None:
    on_start = json.loads(m.dump(_order(nodes, here=(2, 1))))
    validator("order").validate(on_start)
    assert on_start["nodes"][0]["nodeId"] == "cell-2-1"
    assert [a["actionType"] for a in on_start["nodes"][0]["actions"]] == ["pick"]
    picked = json.loads(m.dump(_order(nodes, here=(2, 2), picked=True)))
    validator("order").validate(picked)
    kinds = [a["actionType"] for n in picked["nodes"] for a in n["actions"]]
    assert kinds == ["drop"] and picked["nodes"][0]["nodeId"] == "cell-2-2"


def test_grid_path__x_then_y() -> None:
    assert grid_path((3, 3), (1, 5)) == [(3, 3), (2, 3), (1, 3), (1, 4), (1, 5)]
    assert grid_path((1, 1), (1, 1)) == [(1, 1)]


def test_nodes__stations_and_cells_round_trip(nodes: NodeMap) -> None:
    world = nodes.world
    for x in range(world.width):
        for y in range(world.height):
            assert nodes.cell(nodes.node_id((x, y))) == (x, y)
            assert nodes.cell(f"cell-{x}-{y}") == (x, y)
    assert nodes.node_id((9, 9)) == "outbound" and nodes.cell("outbound") == (9, 9)
    assert nodes.cell("nowhere") is None
    assert nodes.nearest_cell(12.4, 1.6) == (2, 4)


def test_topics__build_and_split() -> None:
    t = Topics("uagv", "v2")
    assert t.topic("acme", "7", "order") == "uagv/v2/acme/7/order"
    assert t.split("uagv/v2/acme/7/state") == ("acme", "7", "state")
    assert t.split("uagv/v1/acme/7/state") is None
    assert t.split("uagv/v2/acme/7/bogus") is None
    assert t.wildcard("state") == "uagv/v2/+/+/state"


def test_header_ids__per_topic_monotonic() -> None:
    ids = HeaderIds()
    assert [ids.next("a", "1", "order") for _ in range(3)] == [0, 1, 2]
    assert ids.next("a", "1", "instantActions") == 0
    assert ids.next("a", "2", "order") == 0


def test_simulator_messages__validate_against_schemas() -> None:
    (v,) = make_vehicles(SimConfig(serial="s1", position=(3, 4)))
    state = json.loads(m.dump(v.state()))
    validator("state").validate(state)
    assert state["lastNodeId"] == "cell-3-4" and state["orderId"] == ""
    vis = m.Visualization(**v.header("visualization"), agvPosition=v._position())
    validator("visualization").validate(json.loads(m.dump(vis)))
    conn = m.Connection(**v.header("connection"), connectionState="CONNECTIONBROKEN")
    validator("connection").validate(json.loads(m.dump(conn)))
    ia = m.InstantActions(
        **v.header("instantActions"),
        actions=[m.Action(actionType="cancelOrder", actionId="c1", blockingType="HARD")],
    )
    validator("instantActions").validate(json.loads(m.dump(ia)))


def test_simulator__follows_an_order_through_pick_and_drop(nodes: NodeMap) -> None:
    cfg = SimConfig(serial="s2", position=(0, 0), speed=50.0, action_s=0.0)
    (v,) = make_vehicles(cfg)
    order = _order(NodeMap(load_map(None)), serial="s2")
    v.on_order(m.dump(order))
    assert v.order_id == "t1~abc" and len(v.route) == 7
    import time

    for _ in range(2000):
        v._step(0.02)
        if not v.busy():
            break
        time.sleep(0.0005)
    st = v.state()
    assert st.lastNodeId == "shelf-a" and st.nodeStates == [] and st.edgeStates == []
    assert {a.actionId: a.actionStatus for a in st.actionStates} == {
        "t1~abc:pick": "FINISHED",
        "t1~abc:drop": "FINISHED",
    }


def test_simulator__rejects_an_order_not_starting_at_its_last_node() -> None:
    (v,) = make_vehicles(SimConfig(serial="s3", position=(5, 5)))
    v.on_order(m.dump(_order(NodeMap(load_map(None)), serial="s3")))
    st = v.state()
    assert st.orderId == "" and [e.errorType for e in st.errors] == ["noRouteError"]
    refs = {r.referenceKey: r.referenceValue for r in st.errors[0].errorReferences or []}
    assert refs["orderId"] == "t1~abc"


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"{not json", "malformed"),
        (b"[1, 2]", "malformed"),
        (b'{"version": "1.1.0"}', "version"),
        (b'{"headerId": 1, "version": "2.0.0"}', "invalid"),
    ],
)
def test_parse__refuses_with_a_reason(payload: bytes, reason: str) -> None:
    with pytest.raises(m.BadMessage) as exc:
        m.parse(payload, m.State)
    assert exc.value.reason == reason
