"""VDA 5050 conformance: fleetbid's master against vehicles of an independent implementation.

The vehicles are ``tests/vda5050/conformance/vehicle.js``, built on the npm package
``vda-5050-lib`` (its AgvController and VirtualAgvAdapter: order acceptance and rejection, node
and edge processing, instant actions, state, connection and last will), not on fleetbid's code.
A spy on the broker validates every message of the test's interface against the official
VDA 5050 schemas of the vehicle's version with unknown keys refused
(:mod:`support.vda_conformance`). Each test names the clause it checks; the table is in
``docs/vda5050.md``.

Needs Node.js and ``scripts/ensure-node-deps.sh`` (else the tests skip, or fail under
``FLEETBID_REQUIRE_SERVICES``) and the broker of ``tests/vda5050``.
"""

from __future__ import annotations

import json
import math
import time
from typing import Any

import pytest

from fleetbid.contracts.vda5050.mapping import load_node_map
from support.common import wait_until
from support.mqtt import publish
from support.vda5050 import Live
from support.vda_conformance import (
    MANUFACTURER,
    Bench,
    ConformanceSpy,
    NodeVehicles,
    bench,
    require_node_vehicle,
    shared_master,
)

__all__ = ["bench", "shared_master"]

pytestmark = pytest.mark.slow

NODES = load_node_map(None)  # the servers' map: the default 10 × 10 grid, 1 m cells
Cell = tuple[int, int]


@pytest.fixture(autouse=True)
def _node() -> None:
    require_node_vehicle()


def rid(serial: str) -> str:
    return f"{MANUFACTURER}-{serial}"


def start(
    vehicles: NodeVehicles,
    live: Live,
    serial: str,
    cell: Cell,
    *extra: str,
    offset: tuple[float, float] = (0.0, 0.0),
    wait: bool = True,
    **kw: Any,
) -> None:
    """A vehicle standing on ``cell``'s node (``offset`` metres off it); waits until the server
    has it as a robot (unless ``wait`` is false)."""
    x, y = NODES.position(cell)
    at = (x + offset[0], y + offset[1])
    map_id = NODES.map_id
    vehicles.spawn(serial, at, *extra, last_node=NODES.node_id(cell), map_id=map_id, **kw)
    if wait:
        live.wait_online(rid(serial), 10)


def events(live: Live, task_id: str) -> list[dict[str, Any]]:
    return list(live.task(task_id)["events"])


def causes(live: Live, task_id: str) -> list[str]:
    return [str(e["cause"]) for e in events(live, task_id)]


def statuses(live: Live, task_id: str) -> list[str]:
    return [str(e["to_status"]) for e in events(live, task_id) if e["to_status"]]


def completed(live: Live, task_id: str, timeout: float = 10) -> dict[str, Any]:
    """The task once completed; fails at once (with its events) when it fails or is
    cancelled."""

    def done() -> dict[str, Any] | None:
        t = live.task(task_id)
        if t["status"] in ("failed", "cancelled"):
            raise AssertionError(f"task {task_id} {t['status']}: {causes(live, task_id)}")
        return t if t["status"] == "completed" else None

    try:
        return dict(wait_until(done, timeout, f"task {task_id} completed"))
    except AssertionError as exc:
        raise AssertionError(f"{exc}; events: {causes(live, task_id)}") from None


def orders_to(spy: ConformanceSpy, serial: str) -> list[dict[str, Any]]:
    return spy.of("order", serial)


def accepted_state(spy: ConformanceSpy, serial: str, order: dict[str, Any]) -> bool:
    return any(
        s.get("orderId") == order["orderId"] and s.get("orderUpdateId") == order["orderUpdateId"]
        for s in spy.of("state", serial)
    )


def wait_accepted(spy: ConformanceSpy, serial: str, timeout: float = 8) -> dict[str, Any]:
    """The first order to ``serial`` once the vehicle's state echoes it."""

    def echoed() -> dict[str, Any] | None:
        orders = orders_to(spy, serial)
        return orders[0] if orders and accepted_state(spy, serial, orders[0]) else None

    return dict(wait_until(echoed, timeout, f"{serial} to accept an order"))


def vehicle_entry(live: Live, serial: str) -> dict[str, Any]:
    for v in live.vda()["vehicles"]:
        if v["robot"] == rid(serial):
            return dict(v)
    raise AssertionError(f"the master does not list {rid(serial)}")


def picked_by(vehicles: NodeVehicles, serials: list[str], task_id: str) -> list[str]:
    """The vehicles whose log says they picked the load of ``task_id``."""
    out = []
    for serial in serials:
        for line in vehicles.log(serial).splitlines():
            if not line.startswith("{"):
                continue
            rec = json.loads(line)
            if rec.get("event") == "picked" and rec.get("loadId") == task_id:
                out.append(serial)
                break
    return out


# ---------------------------------------------------------------------------------- baseline


def test_baseline__tasks_complete_and_every_message_fits_the_strict_schemas(bench: Bench) -> None:
    """Orders, pick/drop, state following (6.6, 6.8, 6.10): two library vehicles complete a
    task each; every message seen (both ways) fits the 2.0.0 schemas with unknown keys
    refused."""
    live = bench.live
    node_vehicles, conformance_spy = bench.vehicles, bench.spy
    rejected = live.vda()["rejected"]
    start(node_vehicles, live, "base1", (0, 0))
    start(node_vehicles, live, "base2", (9, 9))
    a = live.post_task([1, 0], [3, 2])
    b = live.post_task("outbound", "shelf-d")
    done = [completed(live, a["id"]), completed(live, b["id"])]
    assert sorted(str(t["robot"]) for t in done) == [rid("base1"), rid("base2")]
    for t in done:
        assert statuses(live, t["id"]) == ["queued", "assigned", "picked_up", "completed"]
    assert len(conformance_spy.of("order")) == 2
    assert all(o["version"].startswith("2.0.") for o in conformance_spy.of("order"))
    assert conformance_spy.assert_valid() > 10
    assert live.vda()["rejected"] == rejected, live.vda()["rejected_by_reason"]


# ---------------------------------------------------------------------------------- item 1


def test_node_position__allowedDeviationXY__vehicle_4cm_off_its_node_accepts_orders(
    bench: Bench,
) -> None:
    """nodePosition.allowedDeviationXY (2.0: 6.7, 2.1: 6.6.6, order schema): a vehicle that
    stands 4 cm off its node (and stops 4 cm off every node) accepts the first order and the
    next one, because the master sends the deviation range under the standard's key."""
    live = bench.live
    node_vehicles, conformance_spy = bench.vehicles, bench.spy
    off = ("--arrive-offset", "0.04")
    start(node_vehicles, live, "offset", (1, 1), *off, offset=(0.04, 0.0))
    first = live.post_task([2, 1], [3, 1])
    completed(live, first["id"])
    second = live.post_task([3, 2], [4, 2])
    completed(live, second["id"])
    for order in orders_to(conformance_spy, "offset"):
        for node in order["nodes"]:
            pos = node["nodePosition"]
            assert "allowedDeviationXY" in pos and pos["allowedDeviationXY"] >= 0.04, pos
    conformance_spy.assert_valid()


# ---------------------------------------------------------------------------------- item 2


def test_paused_action__state_accepted_no_silence_timeout_task_not_requeued(bench: Bench) -> None:
    """actionStatus PAUSED (6.11, startPause/stopPause 6.8.1): the vehicle pauses its running
    pick; its states (PAUSED) keep it dispatchable past the 2 s state timeout; the task stays
    with it and completes after stopPause."""
    live = bench.live
    node_vehicles, conformance_spy = bench.vehicles, bench.spy
    invalid = live.vda()["rejected_by_reason"].get("invalid", 0)
    start(node_vehicles, live, "napper", (2, 2), action_seconds=1.5)
    task = live.post_task([2, 2], [3, 2])
    wait_until(
        lambda: conformance_spy.action_states("napper", "pick", "RUNNING"), 8, "pick RUNNING"
    )
    assert live.client.post(f"/api/robots/{rid('napper')}/pause").status_code == 200
    wait_until(lambda: conformance_spy.action_states("napper", "pick", "PAUSED"), 5, "pick PAUSED")
    time.sleep(2.6)  # longer than the server's vda5050_state_timeout_s (2 s)
    robot = live.robot(rid("napper"))
    assert robot is not None and robot["status"] != "offline", robot
    detail = live.task(task["id"])
    assert detail["status"] == "assigned" and detail["robot"] == rid("napper"), detail
    assert "queued" not in statuses(live, task["id"])[1:], causes(live, task["id"])
    assert live.vda()["rejected_by_reason"].get("invalid", 0) == invalid, live.vda()
    assert live.client.post(f"/api/robots/{rid('napper')}/resume").status_code == 200
    completed(live, task["id"])
    kinds = [a["actionType"] for a in conformance_spy.actions("napper")]
    assert "startPause" in kinds and "stopPause" in kinds
    conformance_spy.assert_valid()


# ---------------------------------------------------------------------------------- item 3


def test_cancel_between_nodes__the_next_order_starts_trivially_reachable(bench: Bench) -> None:
    """cancelOrder (6.8.1) leaves the library vehicle where it stopped, between two nodes; the
    next order's first node must be trivially reachable (6.6.3.1: within its
    allowedDeviationXY), so the vehicle accepts it and the task completes."""
    live = bench.live
    node_vehicles, conformance_spy = bench.vehicles, bench.spy
    start(node_vehicles, live, "halt", (0, 0), speed=2.0)
    task = live.post_task([6, 0], [6, 1])
    wait_until(
        lambda: any(
            s["lastNodeId"] == NODES.node_id((1, 0)) for s in conformance_spy.of("state", "halt")
        ),
        8,
        "the vehicle past its first node",
    )
    time.sleep(0.25)  # half-way along the next edge
    assert live.client.post(f"/api/tasks/{task['id']}/cancel").status_code == 200
    cancel = wait_until(
        lambda: conformance_spy.action_states("halt", "cancelOrder", "FINISHED"),
        5,
        "cancelOrder FINISHED",
    )
    assert cancel
    last = conformance_spy.of("state", "halt")[-1]
    pos = last["agvPosition"]
    nearest = min(
        math.dist((pos["x"], pos["y"]), NODES.position((x, y)))
        for x in range(10)
        for y in range(10)
    )
    assert nearest > 0.1, f"the vehicle stopped on a node ({pos}); the test needs it between"
    n_orders = len(orders_to(conformance_spy, "halt"))
    nxt = live.post_task([2, 0], [3, 0])
    completed(live, nxt["id"])
    order = orders_to(conformance_spy, "halt")[n_orders]
    first = order["nodes"][0]["nodePosition"]
    reach = math.dist((pos["x"], pos["y"]), (first["x"], first["y"]))
    assert reach <= first.get("allowedDeviationXY", 0.0), (pos, first)
    conformance_spy.assert_valid()


def test_vehicle_that_keeps_rejecting_orders__is_not_dispatched(bench: Bench) -> None:
    """Order rejection (6.6.4, noRouteError): a vehicle that rejects every order is taken out
    of dispatch after a few rejections instead of getting every task of the queue."""
    live = bench.live
    node_vehicles, conformance_spy = bench.vehicles, bench.spy
    start(node_vehicles, live, "grumpy", (0, 0), "--reject-orders")
    for i in range(6):
        live.post_task([1 + i % 3, 1], [1 + i % 3, 2])
    wait_until(
        lambda: not vehicle_entry(live, "grumpy")["dispatchable"],
        8,
        "the rejecting vehicle out of dispatch",
    )
    sent = len(orders_to(conformance_spy, "grumpy"))
    time.sleep(1.0)
    assert len(orders_to(conformance_spy, "grumpy")) == sent
    assert 1 <= sent < 6, sent
    errors = [e["errorType"] for s in conformance_spy.of("state", "grumpy") for e in s["errors"]]
    assert "noRouteError" in errors
    conformance_spy.assert_valid()


# ---------------------------------------------------------------------------------- item 4


def test_order_update_error__does_not_fail_the_running_task(bench: Bench) -> None:
    """orderUpdateError (6.6.2, 6.6.4): an update of the running order that does not extend its
    base is rejected by the vehicle, which goes on with the order it runs; the master must not
    fail that order's task. The update is a copy of the master's order with orderUpdateId 1
    (as a late retransmission or a second sender would make it)."""
    live = bench.live
    node_vehicles, conformance_spy = bench.vehicles, bench.spy
    start(node_vehicles, live, "steady", (0, 0), speed=3.0)
    task = live.post_task([3, 0], [3, 2])
    order = wait_accepted(conformance_spy, "steady")
    update = {**order, "orderUpdateId": 1, "headerId": order["headerId"] + 1000}
    topic = f"{bench.interface}/v2/{MANUFACTURER}/steady/order"
    publish(bench.url, topic, json.dumps(update).encode())
    wait_until(
        lambda: any(
            e["errorType"] == "orderUpdateError"
            for s in conformance_spy.of("state", "steady")
            for e in s["errors"]
        ),
        5,
        "the vehicle's orderUpdateError",
    )
    completed(live, task["id"])
    conformance_spy.assert_valid()


# ---------------------------------------------------------------------------------- item 5


def test_old_validation_error_kept_in_state__does_not_fail_the_next_task(bench: Bench) -> None:
    """Errors stay in the state until resolved (6.10.5): a vehicle that keeps an old
    validationError (of an order before this run, no orderId reference) and takes 0.7 s to
    accept an order reports that error in the states between the order and its acceptance;
    it is not a rejection of the new order."""
    live = bench.live
    node_vehicles, conformance_spy = bench.vehicles, bench.spy
    extra = ("--keep-validation-error", "--accept-delay-ms", "700")
    start(node_vehicles, live, "grudge", (0, 0), *extra)
    task = live.post_task([1, 0], [2, 0])
    completed(live, task["id"])
    states = conformance_spy.of("state", "grudge")
    assert all(any(e["errorType"] == "validationError" for e in s["errors"]) for s in states)
    order = orders_to(conformance_spy, "grudge")[0]
    before = [s for s in states if s["orderId"] != order["orderId"]]
    assert before, "no state showed the old error before the order was accepted"
    conformance_spy.assert_valid()


# ---------------------------------------------------------------------------------- item 6


def test_connection_broken__vehicle_keeps_its_task_and_no_load_is_picked_twice(
    bench: Bench,
) -> None:
    """connection CONNECTIONBROKEN (6.14, the last will; 6.2: a disconnected vehicle keeps
    and fulfils its order): the vehicle lost its network but
    goes on with its order (its connection comes back after 2 s, within the state timeout
    of 5 s); the task is not re-queued, no second vehicle is sent to the same load, and the
    task completes."""
    live = bench.isolate(vda5050_state_timeout_s=5.0)
    node_vehicles, conformance_spy = bench.vehicles, bench.spy
    start(node_vehicles, live, "lonely", (0, 0), "--offline-ms", "2000", speed=1.5)
    start(node_vehicles, live, "eager", (9, 9))
    task = live.post_task([3, 0], [3, 1])
    wait_accepted(conformance_spy, "lonely")
    node_vehicles.drop_network("lonely")
    wait_until(
        lambda: any(
            c["connectionState"] == "CONNECTIONBROKEN"
            for c in conformance_spy.of("connection", "lonely")
        ),
        5,
        "the last will CONNECTIONBROKEN",
    )
    done = completed(live, task["id"], 15)
    assert done["robot"] == rid("lonely")
    assert "queued" not in statuses(live, task["id"])[1:], causes(live, task["id"])
    assert picked_by(node_vehicles, ["lonely", "eager"], task["id"]) == ["lonely"]
    assert orders_to(conformance_spy, "eager") == []
    conformance_spy.assert_valid()


# ---------------------------------------------------------------------------------- item 7


def test_order__published_with_qos_0_and_accepted_on_the_echo_of_orderId_and_orderUpdateId(
    bench: Bench,
) -> None:
    """QoS (6.2: order QoS 0) and acceptance (6.6.2, 6.10.6: the state echoes orderId and
    orderUpdateId)."""
    live = bench.live
    node_vehicles, conformance_spy = bench.vehicles, bench.spy
    start(node_vehicles, live, "qos", (0, 0))
    task = live.post_task([1, 0], [1, 1])
    completed(live, task["id"])
    seen = conformance_spy.messages("order", "qos")
    assert seen and [m.qos for m in seen] == [0] * len(seen), [m.qos for m in seen]
    order = seen[0].data
    assert order["orderUpdateId"] == 0 and accepted_state(conformance_spy, "qos", order)
    assert any(c.startswith("vehicle accepted order") for c in causes(live, task["id"]))
    conformance_spy.assert_valid()


def test_reboot__order_lost_orderId_empty__the_task_still_completes(bench: Bench) -> None:
    """A vehicle whose control restarts reports orderId "" (6.10.6: empty when it has no previous
    orderId): the master must not wait forever for an order the vehicle forgot;
    the task completes (re-sent or re-queued)."""
    live = bench.live
    node_vehicles, conformance_spy = bench.vehicles, bench.spy
    start(node_vehicles, live, "amnesia", (0, 0), speed=2.0)
    task = live.post_task([4, 0], [4, 1])
    order = wait_accepted(conformance_spy, "amnesia")
    node_vehicles.reboot("amnesia")

    def forgot() -> bool:
        states = conformance_spy.of("state", "amnesia")
        echo = next(i for i, st in enumerate(states) if st["orderId"] == order["orderId"])
        return any(st["orderId"] == "" for st in states[echo:])

    wait_until(forgot, 5, 'a state with orderId "" after the reboot')
    completed(live, task["id"], 12)
    assert len(orders_to(conformance_spy, "amnesia")) >= 2
    conformance_spy.assert_valid()


def test_two_masters_on_one_broker__do_not_fight_over_a_vehicle(bench: Bench) -> None:
    """Two fleetbid masters on one broker and interface share a vehicle without fighting: while
    it runs the order of one, the other neither cancels it nor sends an order of its own (which
    the vehicle would have to reject); its task waits until the vehicle is free, then both
    complete."""
    a = bench.live
    b = bench.another_master()
    node_vehicles, conformance_spy = bench.vehicles, bench.spy
    a_cancels = a.vda()["instant_actions_by_type"].get("cancelOrder", 0)  # earlier tests'
    start(node_vehicles, a, "shared", (0, 0), speed=3.0)
    b.wait_online(rid("shared"), 10)
    first = a.post_task([4, 0], [4, 2])
    wait_accepted(conformance_spy, "shared")
    second = b.post_task([4, 3], [5, 3])
    completed(a, first["id"])
    completed(b, second["id"])
    kinds = [x["actionType"] for x in conformance_spy.actions("shared")]
    assert "cancelOrder" not in kinds, kinds
    errors = [e for s in conformance_spy.of("state", "shared") for e in s["errors"]]
    assert errors == [], errors
    assert len(orders_to(conformance_spy, "shared")) == 2
    assert a.vda()["instant_actions_by_type"].get("cancelOrder", 0) == a_cancels
    assert b.vda()["instant_actions_by_type"].get("cancelOrder", 0) == 0
    conformance_spy.assert_valid()


# ---------------------------------------------------------------------------------- versions


def test_vda_2_1_vehicle__gets_2_1_messages_that_fit_the_2_1_schemas(bench: Bench) -> None:
    """Protocol version (6.4): a vehicle whose headers say 2.1.0 gets orders and instant
    actions with version 2.1.x that fit the 2.1.0 schemas; a 2.0 vehicle beside it still gets
    2.0.x."""
    live = bench.live
    node_vehicles, conformance_spy = bench.vehicles, bench.spy
    start(node_vehicles, live, "new21", (0, 0), version="2.1.0")
    start(node_vehicles, live, "old20", (9, 9))
    a = live.post_task([1, 0], [2, 1])
    b = live.post_task([8, 9], [8, 8])
    completed(live, a["id"])
    completed(live, b["id"])
    to21 = conformance_spy.of("order", "new21") + conformance_spy.of("instantActions", "new21")
    to20 = conformance_spy.of("order", "old20") + conformance_spy.of("instantActions", "old20")
    assert conformance_spy.of("order", "new21") and conformance_spy.of("order", "old20")
    assert {m["version"][:4] for m in to21} == {"2.1."}, {m["version"] for m in to21}
    assert {m["version"][:4] for m in to20} == {"2.0."}, {m["version"] for m in to20}
    conformance_spy.assert_valid()


# ---------------------------------------------------------------------------------- factsheet


def test_factsheet__requested_answered_and_used_for_dispatch(bench: Bench) -> None:
    """factsheetRequest (6.8.1) / factsheet (2.0: 6.16, 2.1: 6.15): the master asks each
    vehicle for its factsheet, again when the first request went unanswered (the vehicle was
    not subscribed yet); a vehicle whose factsheet lists no pick and drop is not sent
    transport orders; one that lists them gets the task."""
    live = bench.live
    node_vehicles, conformance_spy = bench.vehicles, bench.spy
    # vda-5050-lib subscribes to instantActions one SUBACK after it announced ONLINE; 0.5 s
    # later here, so that a factsheetRequest sent only at ONLINE is always lost
    late = ("--late-subscribe-ms", "500")
    start(node_vehicles, live, "nohands", (0, 0), "--no-load-actions", *late, wait=False)
    wait_until(
        lambda: conformance_spy.of("factsheet", "nohands"),
        5,
        "the factsheet of a vehicle that subscribed after it announced ONLINE (the master "
        "must ask again when the first factsheetRequest got no answer)",
    )
    kinds = [a["actionType"] for a in conformance_spy.actions("nohands")]
    assert "factsheetRequest" in kinds, kinds
    time.sleep(0.5)  # the master has read it
    task = live.post_task([1, 0], [2, 0])
    time.sleep(1.5)
    assert orders_to(conformance_spy, "nohands") == [], "sent an order it cannot do"
    start(node_vehicles, live, "hands", (3, 3))
    done = completed(live, task["id"])
    assert done["robot"] == rid("hands")
    assert any(a["actionType"] == "factsheetRequest" for a in conformance_spy.actions("hands"))
    # its physicalParameters.speedMax (the vehicle's --speed) is the robot's speed class
    (sheet, *_) = conformance_spy.of("factsheet", "hands")
    top = sheet["physicalParameters"]["speedMax"]
    assert wait_until(lambda: (r := live.robot(rid("hands"))) and r["speed"] == top, 5, "speed")
    conformance_spy.assert_valid()
