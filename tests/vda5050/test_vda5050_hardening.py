"""Hardening of the master control: a flood of junk, robot ids per transport, the version
spoken with each vehicle and its factsheet."""

from __future__ import annotations

import json
import time
import uuid
from collections.abc import Callable
from typing import Any

from sqlalchemy import func, select

from fleetbid.contracts.mqtt import make_client, parse_mqtt_url
from fleetbid.service.db.models import Event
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


def _vehicle(live: Live, robot: str) -> dict[str, Any] | None:
    return next((v for v in live.vda()["vehicles"] if v["robot"] == robot), None)


# ---------------------------------------------------------------------- 10a. junk flood


def test_junk_flood__cheap_rejections_good_vehicle_not_delayed(
    live_factory: Callable[..., Live], raw_vehicle: Raw, broker: str, interface: str
) -> None:
    live = _live(live_factory)
    junk = raw_vehicle("junk")
    junk.state()
    live.wait_online("fleetbid-junk", 10)
    host, port, _ = parse_mqtt_url(broker)
    flood = make_client(f"flood-{uuid.uuid4().hex[:6]}", None, None, False)
    flood.connect(host, port)
    flood.loop_start()
    try:
        payloads = [b"{not json", json.dumps({"headerId": "x"}).encode()]
        t0 = time.monotonic()
        for i in range(20_000):
            flood.publish(junk.topic("state"), payloads[i % 2], qos=0)
        sent_s = time.monotonic() - t0
        good = raw_vehicle("good")  # joins right after the flood
        good.state()
        live.wait_online("fleetbid-good", 10)
        joined_s = time.monotonic() - t0
    finally:
        flood.loop_stop()
        flood.disconnect()

    def settled() -> bool:
        a = live.vda()
        time.sleep(0.3)
        b = live.vda()
        return bool(a["received"] == b["received"] and a["throttled"] == b["throttled"])

    wait_until(settled, 5, "the master done with the flood")
    vda = live.vda()
    assert vda["throttled"] > 10_000, vda  # most never reached the worker
    assert vda["rejected"] < 5_000, vda
    with live.fleet.session() as s:
        stored = s.scalar(
            select(func.count()).select_from(Event).where(Event.kind == "broker_rejected")
        )
    assert stored is not None and stored <= 10  # sampled, not one row per junk message
    # the old master needed 26 s for such a flood (one database write per junk message)
    assert joined_s < sent_s + 6.0, (sent_s, joined_s)


# ---------------------------------------------------------------------- 10b. robot ids


def test_robot_ids__unique_by_construction_too_long_refused() -> None:
    from fleetbid.service.vda5050.vehicles import robot_id_of

    assert robot_id_of("a-b", "c") != robot_id_of("a", "b-c")
    assert robot_id_of("a-b", "c") == "a%2Db-c" and robot_id_of("a", "b-c") == "a-b-c"
    assert robot_id_of("a%2Db", "c") != robot_id_of("a-b", "c")
    assert robot_id_of("fleetbid", "vda-1") == "fleetbid-vda-1"  # the usual ids unchanged
    assert robot_id_of("m", "s" * 62) is not None and robot_id_of("m", "s" * 63) is None


def test_robot_ids__vehicle_never_takes_a_zeromq_robots_id(
    live_factory: Callable[..., Live], raw_vehicle: Raw
) -> None:
    live = _live(live_factory)
    r = live.client.post("/api/robots", json={"id": "acme-1", "name": "agent", "position": [5, 5]})
    assert r.status_code in (200, 201), r.text
    acme = raw_vehicle("1", manufacturer="acme")
    acme.state()
    wait_until(
        lambda: (v := _vehicle(live, "acme-1")) is not None and "belongs to" in v["why"],
        5,
        "the vehicle refused the id",
    )
    assert live.robot("acme-1")["name"] == "agent"  # type: ignore[index]
    # ids that the old scheme merged stay two robots
    one = raw_vehicle("c", manufacturer="a-b")
    two = raw_vehicle("b-c", manufacturer="a")
    one.state()
    two.state()
    live.wait_online("a%2Db-c", 10)
    live.wait_online("a-b-c", 10)
    long = raw_vehicle("s" * 70)
    long.state()
    wait_until(lambda: live.vda()["rejected_by_reason"].get("invalid", 0) >= 1, 5, "refused")
    assert _vehicle(live, "fleetbid-" + "s" * 55) is None


# ---------------------------------------------------------------------- 8. versions


def test_version__orders_in_the_vehicles_version(
    live_factory: Callable[..., Live], raw_vehicle: Raw
) -> None:
    live = _live(live_factory)
    new = raw_vehicle("new", version="2.1.0")
    new.state()
    live.wait_online("fleetbid-new", 10)
    task = live.post_task([1, 0], [1, 1])
    order = new.wait_order()
    assert order["version"] == "2.1.0"
    schema = json.loads((SCHEMAS / "2.1.0" / "order.schema").read_text())
    validator("order").__class__(schema).validate(order)
    new.accept(order)
    new.finish(order, ("pick", "FINISHED"), ("drop", "FINISHED"))
    live.wait_status(task["id"], "completed", 5)
    old = raw_vehicle("old", version="2.0.0")
    at = {"x": 9.0, "y": 9.0, "theta": 0.0, "mapId": "report-10x10", "positionInitialized": True}
    old.state(lastNodeId="outbound", agvPosition=at)
    live.wait_online("fleetbid-old", 10)
    task = live.post_task([9, 8], [9, 7])
    assert old.wait_order()["version"] == "2.0.0"
    assert all("stateRequest" in v.instant_types() for v in (new, old))
    assert all(ia["version"] == "2.1.0" for k, _, ia in new.received if k == "instantActions")


# ---------------------------------------------------------------------- 9. factsheet


def _factsheet(raw: RawVehicle, actions: list[str]) -> None:
    msg = {
        **raw._header(),
        "typeSpecification": {"seriesName": "test", "agvKinematic": "DIFF", "agvClass": "CARRIER",
                              "maxLoadMass": 50, "localizationTypes": ["NATURAL"],
                              "navigationTypes": ["AUTONOMOUS"]},
        "physicalParameters": {"speedMax": 1.5},
        "protocolFeatures": {"agvActions": [{"actionType": a, "actionScopes": ["INSTANT"]}
                                            for a in actions]},
    }  # fmt: skip
    raw.client.publish(raw.topic("factsheet"), json.dumps(msg), qos=0)


def test_factsheet__requested_and_its_actions_respected(
    live_factory: Callable[..., Live], raw_vehicle: Raw
) -> None:
    live = _live(live_factory, vda5050_ability_by_load="0:0,40:1,200:2")
    raw = raw_vehicle("facts")
    raw.state()
    live.wait_online("fleetbid-facts", 10)
    wait_until(lambda: "factsheetRequest" in raw.instant_types(), 5, "factsheetRequest")
    _factsheet(raw, ["pick", "drop", "cancelOrder", "stateRequest"])  # no startPause
    wait_until(lambda: _vehicle(live, "fleetbid-facts")["factsheet"], 5, "factsheet stored")  # type: ignore[index]
    # its ability from the load it carries (maxLoadMass 50 kg: level 1)
    wait_until(lambda: live.robot("fleetbid-facts")["ability"] == 1, 5, "ability 1")  # type: ignore[index]
    assert live.robot("fleetbid-facts")["speed"] == 1.5  # type: ignore[index]  # its speedMax
    assert live.client.post("/api/robots/fleetbid-facts/pause").status_code == 200
    wait_until(lambda: live.vda()["instant_actions_skipped"] >= 1, 5, "startPause skipped")
    assert "startPause" not in raw.instant_types()
    # a vehicle that cannot pick and drop is not dispatched
    _factsheet(raw, ["cancelOrder", "stateRequest"])
    wait_until(
        lambda: "pick and drop" in _vehicle(live, "fleetbid-facts")["why"],  # type: ignore[index]
        5,
        "not dispatchable",
    )
