"""The master control against the rules of VDA 5050 2.0/2.1, each with a vehicle the test
scripts message by message (:class:`support.vda5050.RawVehicle`) on the real broker."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

import fleetbid.robot.vda5050_sim as sim
from fleetbid.contracts.vda5050 import models as m
from fleetbid.contracts.vda5050.mapping import NodeMap, build_order, load_node_map, task_of_order
from support.common import wait_until
from support.vda5050 import SCHEMAS, Live, RawVehicle, raw_vehicle, validator

__all__ = ["raw_vehicle"]

Raw = Callable[..., RawVehicle]


def _live(live_factory: Callable[..., Live], **settings: Any) -> Live:
    # the vehicles' liveness is their states': the registry's heartbeat sweep must not race it
    # on a loaded machine
    return live_factory(
        **{"vda5050_state_timeout_s": 30.0, "heartbeat_timeout_s": 10.0, **settings}
    )


def _join(live: Live, raw: RawVehicle, **fields: Any) -> None:
    raw.state(**fields)
    live.wait_online(f"{raw.manufacturer}-{raw.serial}", 10)


def _causes(live: Live, task_id: str) -> list[str]:
    return [str(e["cause"]) for e in live.task(task_id)["events"]]


def _stays(check: Callable[[], bool], seconds: float) -> bool:
    """``check`` holds all along ``seconds``."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if not check():
            return False
        time.sleep(0.05)
    return check()


def _error(kind: str, level: str = "WARNING", **refs: str) -> dict[str, Any]:
    return {
        "errorType": kind,
        "errorLevel": level,
        "errorDescription": f"{kind} of the test",
        "errorReferences": [{"referenceKey": k, "referenceValue": v} for k, v in refs.items()],
    }


# ---------------------------------------------------------------------- 1. allowedDeviationXY


def test_node_position__standard_spelling_out_both_spellings_in() -> None:
    nodes = NodeMap(load_node_map(None).world)
    order = build_order(
        nodes, header_id=0, manufacturer="a", serial="b", order_id="t~1", task_id="t",
        here=(0, 0), start=(1, 0), end=(1, 1),
    )  # fmt: skip
    data = json.loads(m.dump(order))
    pos = data["nodes"][0]["nodePosition"]
    assert pos["allowedDeviationXY"] == 0.1 and "allowedDeviationXy" not in pos
    for version in ("2.0.0", "2.1.0"):  # both official schemas take it
        s = json.loads((SCHEMAS / version / "order.schema").read_text())
        validator_cls = validator("order").__class__
        validator_cls(s).validate(data)
    for key in ("allowedDeviationXY", "allowedDeviationXy"):
        raw = {"x": 1, "y": 2, "mapId": "m", key: 0.25, "allowedDeviationTheta": 0.1}
        parsed = m.NodePosition.model_validate_json(json.dumps(raw))
        assert parsed.allowedDeviationXY == 0.25 and parsed.allowedDeviationTheta == 0.1


# ---------------------------------------------------------------------- 2. PAUSED


def test_paused_action_state__accepted(live_factory: Callable[..., Live], raw_vehicle: Raw) -> None:
    live = _live(live_factory)
    raw = raw_vehicle("napper")
    paused = {"actionId": "p1", "actionType": "startPause", "actionStatus": "PAUSED"}
    _join(live, raw, actionStates=[paused], paused=True)
    assert live.vda()["rejected"] == 0


# ---------------------------------------------------------------------- 3. trivially reachable


def test_between_nodes__first_node_takes_the_vehicle_in_its_deviation_range(
    live_factory: Callable[..., Live], raw_vehicle: Raw
) -> None:
    live = _live(live_factory)
    raw = raw_vehicle("between")
    # a cancelled order left it 0.6 m past the dock, towards cell-1-0
    at = {"x": 0.6, "y": 0.0, "theta": 0.0, "mapId": "report-10x10", "positionInitialized": True}
    _join(live, raw, lastNodeId="dock", agvPosition=at, distanceSinceLastNode=0.6)
    live.post_task([3, 0], [3, 3])
    order = raw.wait_order()
    first = order["nodes"][0]["nodePosition"]
    reach = math.hypot(first["x"] - 0.6, first["y"] - 0.0)
    assert reach <= first["allowedDeviationXY"], first
    assert order["nodes"][0]["sequenceId"] == 0
    assert raw.order_qos() == [0]  # 7: order is published with QoS 0 (6.2)


def test_rejecting_vehicle__taken_out_of_dispatch_until_it_moves(
    live_factory: Callable[..., Live], raw_vehicle: Raw
) -> None:
    live = _live(live_factory)
    raw = raw_vehicle("stubborn")
    _join(live, raw)
    for i in range(1, 4):
        task = live.post_task([3, 0], [3, 3])
        order = raw.wait_order(i)
        raw.state(errors=[_error("noRouteError", orderId=order["orderId"])])
        live.wait_status(task["id"], "failed", 10)
    wait_until(lambda: "rejected 3 orders" in live.vda()["vehicles"][0]["why"], 5, "held back")
    assert live.robot("fleetbid-stubborn")["status"] == "offline"  # type: ignore[index]
    fourth = live.post_task([3, 0], [3, 3])
    assert _stays(lambda: live.task(fourth["id"])["status"] == "queued", 1.5)
    assert len(raw.orders()) == 3
    # it is moved to another node: it may take orders again
    at = {"x": 1.0, "y": 0.0, "theta": 0.0, "mapId": "report-10x10", "positionInitialized": True}
    raw.state(lastNodeId="cell-1-0", agvPosition=at, errors=[])
    order = raw.wait_order(4)
    assert task_of_order(order["orderId"]) == fourth["id"]


# ---------------------------------------------------------------------- 4. orderUpdateError


def test_order_update_error__rejects_the_update_only(
    live_factory: Callable[..., Live], raw_vehicle: Raw
) -> None:
    live = _live(live_factory)
    raw = raw_vehicle("updater")
    _join(live, raw)
    task = live.post_task([1, 0], [1, 1])
    order = raw.wait_order()
    raw.accept(order)
    wait_until(lambda: any("accepted" in c for c in _causes(live, task["id"])), 5, "accepted")
    refs = {"orderId": order["orderId"], "orderUpdateId": "1"}
    raw.state(errors=[_error("orderUpdateError", **refs)])
    assert _stays(lambda: live.task(task["id"])["status"] == "assigned", 1.0)
    assert "cancelOrder" not in raw.instant_types()
    raw.finish(order, ("pick", "FINISHED"), ("drop", "FINISHED"))
    live.wait_status(task["id"], "completed", 5)
    assert any("rejected an update" in c for c in _causes(live, task["id"]))


# ---------------------------------------------------------------------- 5. stale errors


def test_error_of_an_earlier_message__does_not_fail_the_next_order(
    live_factory: Callable[..., Live], raw_vehicle: Raw
) -> None:
    live = _live(live_factory)
    raw = raw_vehicle("grudge")
    old = _error("validationError", topic="instantActions", headerId="42")
    _join(live, raw, errors=[old])
    task = live.post_task([1, 0], [1, 1])
    order = raw.wait_order()
    raw.state()  # a periodic state before it takes the order: the old error still there
    time.sleep(0.3)
    raw.accept(order)
    raw.finish(order, ("pick", "FINISHED"), ("drop", "FINISHED"))
    live.wait_status(task["id"], "completed", 5)


def test_validation_error_referencing_the_order_header__rejects_it(
    live_factory: Callable[..., Live], raw_vehicle: Raw
) -> None:
    live = _live(live_factory)
    raw = raw_vehicle("picky")
    _join(live, raw)
    task = live.post_task([1, 0], [1, 1])
    order = raw.wait_order()
    raw.state(errors=[_error("validationError", topic="order", headerId=str(order["headerId"]))])
    live.wait_status(task["id"], "failed", 5)


# ---------------------------------------------------------------------- 6. connection broken


def test_connection_broken__vehicle_keeps_its_task_and_completes_it(
    live_factory: Callable[..., Live], raw_vehicle: Raw
) -> None:
    live = _live(live_factory, vda5050_lost_after_s=30.0)
    raw = raw_vehicle("tunnel")
    _join(live, raw)
    task = live.post_task([1, 0], [1, 1])
    order = raw.wait_order()
    raw.accept(order)
    wait_until(lambda: any("accepted" in c for c in _causes(live, task["id"])), 5, "accepted")
    raw.connection("CONNECTIONBROKEN")  # what the broker sends as its last will
    wait_until(
        lambda: live.robot("fleetbid-tunnel")["status"] == "offline",  # type: ignore[index]
        5,
        "the vehicle offline",
    )
    assert _stays(lambda: live.task(task["id"])["status"] == "assigned", 1.0)
    # back: it went on meanwhile and finished
    raw.connection("ONLINE")
    raw.finish(order, ("pick", "FINISHED"), ("drop", "FINISHED"))
    done = live.wait_status(task["id"], "completed", 5)
    assert done["robot"] == "fleetbid-tunnel"
    assert len(raw.orders()) == 1


def test_connection_broken__task_requeued_once_declared_lost(
    live_factory: Callable[..., Live], raw_vehicle: Raw
) -> None:
    live = _live(live_factory, vda5050_lost_after_s=1.0)
    raw = raw_vehicle("gone")
    _join(live, raw)
    task = live.post_task([1, 0], [1, 1])
    raw.accept(raw.wait_order())
    wait_until(lambda: any("accepted" in c for c in _causes(live, task["id"])), 5, "accepted")
    raw.connection("CONNECTIONBROKEN")
    t0 = time.monotonic()
    live.wait_status(task["id"], "queued", 5)
    assert time.monotonic() - t0 >= 0.9
    assert any("lost" in c for c in _causes(live, task["id"]))


# ---------------------------------------------------------------------- 7. smaller rules


def test_order_update_id_must_be_echoed(
    live_factory: Callable[..., Live], raw_vehicle: Raw
) -> None:
    live = _live(live_factory)
    raw = raw_vehicle("echo")
    _join(live, raw)
    task = live.post_task([1, 0], [1, 1])
    order = raw.wait_order()
    raw.finish({**order, "orderUpdateId": 5}, ("pick", "FINISHED"), ("drop", "FINISHED"))
    assert _stays(lambda: live.task(task["id"])["status"] == "assigned", 1.0)
    assert not any("accepted" in c for c in _causes(live, task["id"]))


def test_reboot__dead_order_is_issued_again(
    live_factory: Callable[..., Live], raw_vehicle: Raw
) -> None:
    live = _live(live_factory)
    raw = raw_vehicle("reboot")
    _join(live, raw)
    task = live.post_task([1, 0], [1, 1])
    first = raw.wait_order()
    raw.accept(first)
    wait_until(lambda: any("accepted" in c for c in _causes(live, task["id"])), 5, "accepted")
    raw.state(orderId="", orderUpdateId=0, nodeStates=[], edgeStates=[], actionStates=[])
    again = raw.wait_order(2)
    assert task_of_order(again["orderId"]) == task["id"] and again["orderId"] != first["orderId"]
    raw.accept(again)
    raw.finish(again, ("pick", "FINISHED"), ("drop", "FINISHED"))
    live.wait_status(task["id"], "completed", 5)


def test_back_with_another_order__its_unstarted_task_requeued(
    live_factory: Callable[..., Live], raw_vehicle: Raw
) -> None:
    live = _live(live_factory, vda5050_lost_after_s=30.0)
    raw = raw_vehicle("switched")
    _join(live, raw)
    task = live.post_task([1, 0], [1, 1])
    raw.accept(raw.wait_order())
    wait_until(lambda: any("accepted" in c for c in _causes(live, task["id"])), 5, "accepted")
    raw.connection("CONNECTIONBROKEN")
    time.sleep(0.3)
    raw.connection("ONLINE")  # back, running an order another master gave it meanwhile
    running = {"nodeStates": [{"nodeId": "cell-1-0", "sequenceId": 2, "released": True}]}
    raw.state(orderId="their-order-9", orderUpdateId=0, actionStates=[], **running)
    wait_until(
        lambda: any("instead of" in c for c in _causes(live, task["id"])), 5, "the task re-queued"
    )
    assert "cancelOrder" not in raw.instant_types()  # never another master's order


def test_cancel_after_pick__operator_told_of_the_load(
    live_factory: Callable[..., Live], raw_vehicle: Raw
) -> None:
    live = _live(live_factory)
    raw = raw_vehicle("loaded")
    _join(live, raw)
    task = live.post_task([1, 0], [1, 1])
    order = raw.wait_order()
    raw.accept(order)
    raw.finish(order, ("pick", "FINISHED"))
    live.wait_status(task["id"], "picked_up", 5)
    assert live.client.post(f"/api/tasks/{task['id']}/cancel").status_code == 200
    wait_until(
        lambda: any(e["kind"] == "operator" and "load" in e["cause"]
                    for e in live.task(task["id"])["events"]),
        5,
        "an operator event about the load",
    )  # fmt: skip
    wait_until(lambda: "cancelOrder" in raw.instant_types(), 5, "cancelOrder")


def test_drop_without_pick__not_a_completion(
    live_factory: Callable[..., Live], raw_vehicle: Raw
) -> None:
    live = _live(live_factory)
    raw = raw_vehicle("shortcut")
    _join(live, raw)
    task = live.post_task([1, 0], [1, 1])
    order = raw.wait_order()
    raw.accept(order)
    raw.finish(order, ("drop", "FINISHED"))
    assert _stays(lambda: live.task(task["id"])["status"] == "assigned", 1.0)
    assert any("pick never ran" in c for c in _causes(live, task["id"]))


def test_orders_of_another_master__never_cancelled(
    live_factory: Callable[..., Live], raw_vehicle: Raw
) -> None:
    live = _live(live_factory)
    running = {"nodeStates": [{"nodeId": "cell-1-0", "sequenceId": 2, "released": True}]}
    other = raw_vehicle("other")
    _join(live, other, orderId="t-of-another-master~abc123", **running)
    plain = raw_vehicle("plain")
    _join(live, plain, orderId="their-order-7", **running)
    time.sleep(1.0)
    assert "cancelOrder" not in other.instant_types() + plain.instant_types()


def test_order_of_our_task_held_elsewhere__cancelled(
    live_factory: Callable[..., Live], raw_vehicle: Raw
) -> None:
    live = _live(live_factory)
    r = live.client.post("/api/robots", json={"id": "rest-1", "position": [5, 5]})
    assert r.status_code in (200, 201), r.text
    task = live.post_task([5, 5], [5, 6])  # our task, held by another robot
    live.wait_status(task["id"], "assigned", 5)
    running = {"nodeStates": [{"nodeId": "cell-1-0", "sequenceId": 2, "released": True}]}
    raw = raw_vehicle("stale")
    _join(live, raw, orderId=f"{task['id']}~dead00", **running)
    wait_until(lambda: "cancelOrder" in raw.instant_types(), 5, "cancelOrder of the stale order")


def test_simulators_have_unique_client_ids() -> None:
    """Two simulator processes never share an MQTT client id (the broker would drop one)."""
    code = "import fleetbid.robot.vda5050_sim as s; print(s.CLIENT_TAG)"
    tags = {
        subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, check=True
        ).stdout.strip()
        for _ in range(2)
    }
    assert len(tags) == 2 and sim.CLIENT_TAG not in tags
