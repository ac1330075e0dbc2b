"""End to end on the real Mosquitto broker: server with master control, simulated vehicles as
processes (``fleetbid vda5050-sim``), robot agents over ZeroMQ, the REST API."""

from __future__ import annotations

import json
import signal
import subprocess
from collections.abc import Callable
from typing import Any

from support.common import stop_process, wait_until
from support.mqtt import publish
from support.robots import RobotProcs
from support.vda5050 import Live, Spy, inject, validator, vda_state

Spawn = Callable[..., subprocess.Popen[bytes]]


def _events(live: Live, task_id: str) -> list[str]:
    return [str(e["cause"]) for e in live.task(task_id)["events"]]


def _wait_accepted(live: Live, task_id: str) -> None:
    wait_until(
        lambda: any(c.startswith("vehicle accepted") for c in _events(live, task_id)),
        10,
        "the order accepted",
    )


def test_vehicles__come_online_receive_orders_complete_through_pick_and_drop(
    live_factory: Callable[..., Live], spawn_vehicle: Spawn, spy: Spy
) -> None:
    live = live_factory()
    spawn_vehicle("v1", (0, 0))
    spawn_vehicle("v2", (9, 9))
    for rid in ("fleetbid-v1", "fleetbid-v2"):
        robot = live.wait_online(rid)
        assert robot["bidder"] == "server"
    assert live.robot("fleetbid-v2")["cell"] == [9, 9]  # type: ignore[index]
    tasks = [live.post_task([1, 0], [3, 2]), live.post_task("outbound", "shelf-d")]
    done = [live.wait_status(t["id"], "completed", 20) for t in tasks]
    # the nearer vehicle (hungarian) takes each task
    assert [t["robot"] for t in done] == ["fleetbid-v1", "fleetbid-v2"]
    for t in done:
        causes = _events(live, t["id"])
        assert any(c.startswith("vehicle accepted order") for c in causes), causes
        statuses = [e["to_status"] for e in live.task(t["id"])["events"] if e["to_status"]]
        assert statuses == ["queued", "assigned", "picked_up", "completed"]
    orders = spy.of("order")
    assert len(orders) == 2
    for order in orders:
        validator("order").validate(order)
    by_serial = {o["serialNumber"]: o for o in orders}
    assert by_serial["v2"]["nodes"][0]["nodeId"] == "outbound"  # the vehicle's last node
    assert spy.validate_all() > 10
    vda = live.vda()
    assert vda["connected"] and vda["rejected"] == 0
    assert {v["robot"]: v["dispatchable"] for v in vda["vehicles"]} == {
        "fleetbid-v1": True,
        "fleetbid-v2": True,
    }


def test_mixed_fleet__robot_agents_and_vda5050_vehicles_share_one_auction(
    live_factory: Callable[..., Live], spawn_vehicle: Spawn, spy: Spy, tmp_path: Any
) -> None:
    live = live_factory()
    spawn_vehicle("mix", (0, 0))
    agent = RobotProcs(tmp_path).spawn(live.command, "amr-1", (9, 9))
    try:
        live.wait_online("fleetbid-mix")
        live.wait_online("amr-1")
        near_vehicle = live.post_task([1, 1], [2, 2])
        near_agent = live.post_task([8, 8], [7, 7])
        a = live.wait_status(near_vehicle["id"], "completed", 20)
        b = live.wait_status(near_agent["id"], "completed", 20)
        assert (a["robot"], b["robot"]) == ("fleetbid-mix", "amr-1")
        rounds = live.client.get("/api/rounds?limit=50").json()
        assert any(r["robots"] == 2 for r in rounds), rounds
        assert spy.validate_all() > 0
    finally:
        stop_process(agent, grace=10)


def test_killed_vehicle__last_will_requeues_unstarted_tasks(
    live_factory: Callable[..., Live], spawn_vehicle: Spawn, spy: Spy
) -> None:
    # only the last will can tell; a vehicle whose connection broke keeps its order (6.2)
    # until it is declared lost, 2 s later
    live = live_factory(vda5050_state_timeout_s=30.0, vda5050_lost_after_s=2.0)
    proc = spawn_vehicle("slow", (0, 0), speed=0.5)
    live.wait_online("fleetbid-slow")
    task = live.post_task([9, 9], [9, 0])
    _wait_accepted(live, task["id"])
    proc.send_signal(signal.SIGKILL)
    proc.wait(5)
    wait_until(
        lambda: any("CONNECTIONBROKEN" in c for c in _events(live, task["id"])), 10, "the will"
    )
    assert live.task(task["id"])["status"] == "assigned"  # kept while not yet lost
    back = live.wait_status(task["id"], "queued", 10)
    assert back["robot"] is None
    assert any("CONNECTIONBROKEN" in c for c in _events(live, task["id"])), _events(
        live, task["id"]
    )
    assert live.robot("fleetbid-slow")["status"] == "offline"  # type: ignore[index]
    # the spy's own subscription hears the last will too, possibly after the server did
    wait_until(
        lambda: [c["connectionState"] for c in spy.of("connection")][-1:] == ["CONNECTIONBROKEN"],
        10,
        "the spy to see the last will as the last connection state",
    )


def test_action_failure__fails_the_task(
    live_factory: Callable[..., Live], spawn_vehicle: Spawn, spy: Spy
) -> None:
    live = live_factory()
    spawn_vehicle("clumsy", (0, 0), "--fail-action", "pick")
    live.wait_online("fleetbid-clumsy")
    first = live.post_task([2, 0], [2, 3])
    failed = live.wait_status(first["id"], "failed", 15)
    assert any("pick failed" in c for c in _events(live, failed["id"]))
    second = live.post_task([3, 0], [3, 3])  # the next pick works: the vehicle goes on
    assert live.wait_status(second["id"], "completed", 15)["robot"] == "fleetbid-clumsy"
    assert spy.validate_all() > 0


def test_cancel__active_order_is_cancelled_on_the_vehicle(
    live_factory: Callable[..., Live], spawn_vehicle: Spawn, spy: Spy
) -> None:
    live = live_factory()
    spawn_vehicle("busy", (0, 0), speed=1.0)
    live.wait_online("fleetbid-busy")
    task = live.post_task([9, 9], [0, 9])
    _wait_accepted(live, task["id"])
    r = live.client.post(f"/api/tasks/{task['id']}/cancel")
    assert r.status_code == 200 and r.json()["status"] == "cancelled"
    wait_until(
        lambda: any("confirmed cancelOrder" in c for c in _events(live, task["id"])),
        10,
        "the vehicle's FINISHED cancelOrder",
    )
    cancels = [
        a
        for ia in spy.of("instantActions")
        for a in ia["actions"]
        if a["actionType"] == "cancelOrder"
    ]
    assert len(cancels) == 1
    finished = [
        s
        for s in spy.of("state")
        if any(
            a["actionId"] == cancels[0]["actionId"] and a["actionStatus"] == "FINISHED"
            for a in s["actionStates"]
        )
    ]
    assert finished and finished[-1]["nodeStates"] == []
    assert spy.validate_all() > 0


def test_bad_messages__rejected_counted_logged_and_the_server_goes_on(
    live_factory: Callable[..., Live], spawn_vehicle: Spawn, broker: str, interface: str
) -> None:
    live = live_factory()
    spawn_vehicle("ok", (0, 0))
    live.wait_online("fleetbid-ok")
    base = f"{interface}/v2"
    publish(broker, f"{base}/fleetbid/ok/state", b"{this is not json")
    publish(broker, f"{base}/fleetbid/ok/state", json.dumps({"headerId": 1}).encode())
    good_state = vda_state("ghost", "g1")
    validator("state").validate(good_state)
    publish(broker, f"{base}/ghost/g1/state", json.dumps(good_state).encode())
    publish(
        broker, f"{base}/fleetbid/ok/state", json.dumps({**good_state, "version": "1.1.0"}).encode()
    )
    wait_until(lambda: live.vda()["rejected"] >= 4, 5, "four rejections")
    by_reason = live.vda()["rejected_by_reason"]
    assert by_reason == {"malformed": 1, "invalid": 1, "unknown_vehicle": 1, "version": 1}
    assert live.robot("ghost-g1") is None
    task = live.post_task([1, 1], [2, 2])
    assert live.wait_status(task["id"], "completed", 15)["robot"] == "fleetbid-ok"


def test_fatal_error_and_manual_mode__not_dispatched_carried_task_for_operator(
    live_factory: Callable[..., Live],
    spawn_vehicle: Spawn,
    spy: Spy,
    broker: str,
    interface: str,
) -> None:
    live = live_factory()
    spawn_vehicle("frail", (0, 0), speed=2.0)
    live.wait_online("fleetbid-frail")
    task = live.post_task([1, 0], [9, 0])
    live.wait_status(task["id"], "picked_up", 10)
    inject(broker, interface, "frail", "fatal")
    wait_until(
        lambda: live.robot("fleetbid-frail")["status"] == "offline",  # type: ignore[index]
        5,
        "the vehicle offline",
    )
    detail = live.task(task["id"])
    assert detail["status"] == "picked_up" and detail["robot"] == "fleetbid-frail"
    ops = [e for e in detail["events"] if e["kind"] == "operator"]
    assert ops and "FATAL" in ops[0]["cause"]
    queued = live.post_task([2, 2], [3, 3])
    import time

    time.sleep(0.5)
    assert live.task(queued["id"])["status"] == "queued"  # nobody to take it
    inject(broker, interface, "frail", "clearFatal")
    live.wait_status(task["id"], "completed", 15)  # the order goes on
    live.wait_status(queued["id"], "completed", 15)
    inject(broker, interface, "frail", "mode", value="MANUAL")
    wait_until(
        lambda: live.robot("fleetbid-frail")["status"] == "offline",  # type: ignore[index]
        5,
        "offline in MANUAL mode",
    )
    why = {v["robot"]: v["why"] for v in live.vda()["vehicles"]}
    assert why["fleetbid-frail"] == "operatingMode MANUAL"
    assert spy.validate_all() > 0
