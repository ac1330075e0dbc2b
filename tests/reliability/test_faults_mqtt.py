"""VDA 5050 faults on a private Mosquitto (the shared one on 1883 stays up): the broker restarted
while a vehicle runs an order, and states re-delivered.

- Broker killed mid-order and started again: the master reconnects, resynchronises every
  vehicle with ``stateRequest`` (seen on the wire), the running order is still tracked and the
  task completes exactly once; the next task is dispatched as usual.
- The vehicle's state that finished an order, published again (a re-delivery, QoS 1 allows
  it) twice, and an old mid-order state after it: nothing changes — no second completion, the
  task that runs now is not touched.

The invariants hold on the database afterwards.
"""

from __future__ import annotations

import json
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from fleetbid.contracts.vda5050.mapping import task_of_order
from fleetbid.service.vda5050.master import make_client
from support.common import popen_logged, wait_until
from support.faults import assert_invariants
from support.mqtt import PrivateBroker, private_broker
from support.reliability import Live
from support.vda5050 import vehicle_command

__all__ = ["private_broker"]

pytestmark = pytest.mark.slow


class Wire:
    """Every message on one interface's topics, raw (reconnects by itself)."""

    def __init__(self, port: int, interface: str) -> None:
        self.messages: list[tuple[float, str, bytes]] = []
        self.lock = threading.Lock()
        self.client = make_client(f"wire-{uuid.uuid4().hex[:8]}", None, None, False)
        self.client.on_connect = lambda c, *_: c.subscribe(f"{interface}/#", qos=1)
        self.client.on_message = self._on
        self.client.reconnect_delay_set(min_delay=1, max_delay=1)
        self.client.connect("127.0.0.1", port, keepalive=5)
        self.client.loop_start()
        wait_until(self.client.is_connected, 5, "the wire's connection")

    def _on(self, _c: Any, _u: Any, msg: Any) -> None:
        with self.lock:
            self.messages.append((time.time(), msg.topic, bytes(msg.payload)))

    def of(self, kind: str, since: float = 0.0) -> list[tuple[str, dict[str, Any]]]:
        with self.lock:
            got = [(t, p) for at, t, p in self.messages if at >= since and t.endswith("/" + kind)]
        return [(t, json.loads(p)) for t, p in got if p]

    def publish(self, topic: str, payload: dict[str, Any]) -> None:
        self.client.publish(topic, json.dumps(payload).encode(), qos=1).wait_for_publish(5)

    def stop(self) -> None:
        self.client.loop_stop()
        self.client.disconnect()


@pytest.fixture
def setup(tmp_path: Path, private_broker: PrivateBroker) -> Iterator[tuple[Live, Wire, str]]:
    interface = f"fault{uuid.uuid4().hex[:8]}"
    live = Live(
        f"sqlite:///{tmp_path / 'fleet.db'}", mqtt=private_broker.url, vda5050_interface=interface
    )
    wire = Wire(private_broker.port, interface)
    vehicle = popen_logged(
        vehicle_command("v1", private_broker.url, interface, speed=4),
        tmp_path / "vehicle.log",
        append=True,
    )
    try:
        wait_until(
            lambda: (
                (r := live.client.get("/api/robots/fleetbid-v1")).status_code == 200
                and r.json()["status"] in ("idle", "busy")
            ),
            20,
            "the vehicle online",
        )
        yield live, wire, str(live.settings.db)
    finally:
        vehicle.kill()
        vehicle.wait(5)
        wire.stop()
        live.stop()


def post(live: Live, task_id: str, start: list[int], end: list[int]) -> None:
    r = live.client.post("/api/tasks", json={"id": task_id, "start": start, "end": end})
    assert r.status_code == 201, r.text


def status(live: Live, task_id: str) -> str:
    return str(live.client.get(f"/api/tasks/{task_id}").json()["status"])


def test_mqtt_broker_restart_mid_order__state_request_and_one_completion(
    setup: tuple[Live, Wire, str], private_broker: PrivateBroker
) -> None:
    live, wire, db = setup
    post(live, "long", [0, 0], [9, 9])  # 18 cells at 4 cells/s: about 5 s under way
    wait_until(lambda: status(live, "long") == "picked_up", 15, "the order under way")

    def state_requests() -> int:
        sent = live.client.get("/api/vda5050").json()["instant_actions_by_type"]
        return int(sent.get("stateRequest", 0))

    before = state_requests()
    private_broker.kill()
    wait_until(lambda: not live.client.get("/api/vda5050").json()["connected"], 10, "lost")
    time.sleep(0.5)
    restarted = time.time()
    private_broker.start()
    wait_until(lambda: live.client.get("/api/vda5050").json()["connected"], 15, "reconnected")
    # the master sends it on reconnecting; the wire, reconnecting on its own back-off, may
    # subscribe too late to see it, so the master's count says it was sent, and the wire
    # (once back) that nothing else went wrong
    wait_until(lambda: state_requests() > before, 15, "a stateRequest after the reconnect")
    wait_until(lambda: wire.of("state", restarted), 15, "the wire to hear the vehicle again")
    wait_until(lambda: status(live, "long") == "completed", 20, "the order completed")
    post(live, "next", [1, 1], [2, 2])
    wait_until(lambda: status(live, "next") == "completed", 15, "the next task")
    ends = [e for e in live.client.get("/api/tasks/long").json()["events"]]
    assert sum(e["to_status"] == "completed" for e in ends) == 1
    assert_invariants(db, ["long", "next"])


def test_mqtt_redelivered_states__change_nothing(setup: tuple[Live, Wire, str]) -> None:
    live, wire, db = setup
    post(live, "first", [0, 0], [3, 0])
    wait_until(lambda: status(live, "first") == "completed", 15, "the first task")
    time.sleep(0.5)
    states = [(t, s) for t, s in wire.of("state") if task_of_order(s.get("orderId", "")) == "first"]

    def finished(s: dict[str, Any]) -> bool:
        return any(a["actionStatus"] == "FINISHED" and a["actionId"].endswith(":drop")
                   for a in s["actionStates"])  # fmt: skip

    done = next((t, s) for t, s in states if finished(s))
    mid = states[0]  # the order just accepted: an old state, re-delivered late
    assert not finished(mid[1])
    before = live.client.get("/api/tasks/first").json()

    post(live, "second", [9, 9], [0, 9])  # long enough to be under way during the replay
    wait_until(lambda: status(live, "second") in ("assigned", "picked_up"), 10, "second held")
    for topic, state in (done, done, mid):
        wire.publish(topic, state)
    time.sleep(1.0)
    after = live.client.get("/api/tasks/first").json()
    assert after["events"] == before["events"] and after["assignments"] == before["assignments"]
    assert status(live, "second") in ("assigned", "picked_up")
    wait_until(lambda: status(live, "second") == "completed", 20, "the second task")
    second = live.client.get("/api/tasks/second").json()
    assert sum(e["to_status"] == "completed" for e in second["events"]) == 1
    assert live.client.get("/api/metrics").json()["counts"]["completed"] == 2
    assert_invariants(db, ["first", "second"])
