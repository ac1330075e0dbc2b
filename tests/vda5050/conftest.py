"""Fixtures of the VDA 5050 tests: the real Mosquitto broker, a live server with master control,
simulated vehicles as real processes, and a spy that validates every message against the
official VDA 5050 JSON schemas.

The broker is ``FLEETBID_TEST_MQTT`` (default ``mqtt://127.0.0.1:1883``, which
``scripts/ensure-mqtt.sh`` starts). When it does not answer the tests skip with the reason,
unless ``FLEETBID_REQUIRE_SERVICES`` is set: then they fail. Each test uses its own
interfaceName, so tests (and demos) sharing the broker do not see each other.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import jsonschema
import pytest

from fleetbid.contracts.mqtt import make_client, parse_mqtt_url
from fleetbid_testing import (  # noqa: F401 (re-exported)
    REQUIRE,
    LiveServer,
    fleetbid_cmd,
    free_port,
    wait_until,
)

MQTT = os.environ.get("FLEETBID_TEST_MQTT", "mqtt://127.0.0.1:1883")
SCHEMAS = Path(__file__).parent / "schemas"
CELL_S = 0.05  # seconds per cell of the simulated vehicles (speed 20 m/s on 1 m cells)
FAST = {
    "tick_s": 0.05,
    "bid_window_s": 0.05,
    "heartbeat_timeout_s": 1.0,
    "step_s": CELL_S,
    "vda5050_state_timeout_s": 2.0,
    "command_port": 0,
    "task_port": 0,
    "bidding_port": 0,
}


def schema(name: str) -> dict[str, Any]:
    """An official schema from ``schemas/``. The repository's ``instantActions.schema`` still
    names the action's type ``actionName`` where the VDA 5050 2.0 document and the order schema
    say ``actionType`` (VDA5050/vd-m-a-5050 issue 20); the copy is kept as published and the
    one word is corrected here."""
    data: dict[str, Any] = json.loads((SCHEMAS / f"{name}.schema").read_text(encoding="utf-8"))
    if name == "instantActions":
        item = data["properties"]["actions"]["items"]
        item["required"] = ["actionType" if r == "actionName" else r for r in item["required"]]
        item["properties"]["actionType"] = item["properties"].pop("actionName")
    return data


def validator(name: str) -> jsonschema.protocols.Validator:
    s = schema(name)
    cls = jsonschema.validators.validator_for(s)
    return cls(s, format_checker=cls.FORMAT_CHECKER)  # type: ignore[call-arg,no-any-return]


def broker_up(url: str) -> str | None:
    host, port, _ = parse_mqtt_url(url)
    try:
        with socket.create_connection((host, port), timeout=1):
            return None
    except OSError as exc:
        return f"MQTT broker {host}:{port} not reachable ({exc})"


@pytest.fixture
def broker() -> str:
    why = broker_up(MQTT)
    if why is not None:
        if REQUIRE:
            pytest.fail(
                f"FLEETBID_REQUIRE_SERVICES is set but the {why}; run scripts/ensure-mqtt.sh"
            )
        pytest.skip(why)
    return MQTT


@pytest.fixture
def interface() -> str:
    return f"fbtest{uuid.uuid4().hex[:8]}"


class Spy:
    """Subscribes to every topic of one interface; validates what it sees."""

    def __init__(self, url: str, interface: str) -> None:
        self.messages: list[tuple[str, dict[str, Any]]] = []
        self.lock = threading.Lock()
        host, port, _ = parse_mqtt_url(url)
        self.client = make_client(f"spy-{uuid.uuid4().hex[:8]}", None, None, False)
        self.client.on_message = self._on_message
        self.client.on_connect = lambda c, *_: c.subscribe(f"{interface}/#", qos=1)
        self.client.connect(host, port, keepalive=10)
        self.client.loop_start()
        wait_until(lambda: self.client.is_connected(), 5, "the spy's connection")

    def _on_message(self, _c: Any, _u: Any, msg: Any) -> None:
        try:
            data = json.loads(msg.payload)
        except ValueError:
            return
        with self.lock:
            self.messages.append((msg.topic, data))

    def of(self, kind: str) -> list[dict[str, Any]]:
        with self.lock:
            return [d for t, d in self.messages if t.endswith("/" + kind)]

    def validate_all(self) -> int:
        """Validate every order and instantActions seen (sent by the server) and every state,
        connection and visualization (sent by the simulator); returns how many."""
        n = 0
        for kind in ("order", "instantActions", "state", "connection", "visualization"):
            v = validator(kind)
            for data in self.of(kind):
                v.validate(data)
                n += 1
        return n

    def stop(self) -> None:
        self.client.loop_stop()
        self.client.disconnect()


@pytest.fixture
def spy(broker: str, interface: str) -> Iterator[Spy]:
    s = Spy(broker, interface)
    yield s
    s.stop()


class Live(LiveServer):
    def __init__(self, db: str, mqtt: str, interface: str, **overrides: Any) -> None:
        values = {"port": 0, "mqtt": mqtt, "vda5050_interface": interface}  # port 0: a free one
        super().__init__(db=db, **{**values, **FAST, **overrides})

    def vda(self) -> dict[str, Any]:
        return dict(self.client.get("/api/vda5050").json())

    def robot(self, robot_id: str) -> dict[str, Any] | None:
        r = self.client.get(f"/api/robots/{robot_id}")
        return dict(r.json()) if r.status_code == 200 else None

    def task(self, task_id: str) -> dict[str, Any]:
        return dict(self.client.get(f"/api/tasks/{task_id}").json())

    def post_task(self, start: Any, end: Any, **fields: Any) -> dict[str, Any]:
        r = self.client.post("/api/tasks", json={"start": start, "end": end, **fields})
        assert r.status_code == 201, r.text
        return dict(r.json())

    def wait_status(self, task_id: str, status: str, timeout: float = 15) -> dict[str, Any]:
        return dict(
            wait_until(
                lambda: (t := self.task(task_id))["status"] == status and t,
                timeout,
                f"task {task_id} {status} (is {self.task(task_id)['status']})",
            )
        )

    def wait_online(self, robot_id: str, timeout: float = 15) -> dict[str, Any]:
        return dict(
            wait_until(
                lambda: (r := self.robot(robot_id)) and r["status"] in ("idle", "busy") and r,
                timeout,
                f"robot {robot_id} online",
            )
        )


@pytest.fixture
def live_factory(tmp_path: Path, broker: str, interface: str) -> Iterator[Callable[..., Live]]:
    started: list[Live] = []

    def make(**overrides: Any) -> Live:
        db = overrides.pop("db", f"sqlite:///{tmp_path / f'fleet{len(started)}.db'}")
        mqtt = overrides.pop("mqtt", broker)
        server = Live(db, mqtt, interface, **overrides)
        started.append(server)
        return server

    yield make
    for server in started:
        if server.background.thread.is_alive():
            server.stop()


@pytest.fixture
def spawn_vehicle(
    tmp_path: Path, broker: str, interface: str
) -> Iterator[Callable[..., subprocess.Popen[bytes]]]:
    """Start ``fleetbid vda5050-sim`` processes; killed, and their retained messages cleared,
    at teardown."""
    procs: list[subprocess.Popen[bytes]] = []
    serials: list[str] = []

    def spawn(
        serial: str,
        position: tuple[int, int] = (0, 0),
        *extra: str,
        speed: float = 1.0 / CELL_S,
        mqtt: str | None = None,
    ) -> subprocess.Popen[bytes]:
        log = open(tmp_path / f"{serial}.log", "wb")  # noqa: SIM115 (closed with the process)
        proc = subprocess.Popen(
            [
                *fleetbid_cmd(),
                "vda5050-sim",
                "--serial",
                serial,
                "--mqtt",
                mqtt or broker,
                "--interface",
                interface,
                "--position",
                f"{position[0]},{position[1]}",
                "--speed",
                str(speed),
                "--action-seconds",
                "0.05",
                "--state-interval",
                "0.25",
                "--visualization-interval",
                "0.5",
                *extra,
            ],
            stdout=log,
            stderr=subprocess.STDOUT,
        )
        procs.append(proc)
        serials.append(serial)
        return proc

    yield spawn
    for proc in procs:
        if proc.poll() is None:
            proc.terminate()
    for proc in procs:
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    if broker_up(broker) is None:
        host, port, _ = parse_mqtt_url(broker)
        c = make_client(f"clean-{uuid.uuid4().hex[:8]}", None, None, False)
        c.connect(host, port)
        c.loop_start()
        for serial in serials:
            c.publish(f"{interface}/v2/fleetbid/{serial}/connection", b"", qos=1, retain=True)
        time.sleep(0.2)
        c.loop_stop()
        c.disconnect()


def publish(url: str, topic: str, payload: bytes, retain: bool = False) -> None:
    """One message from a throw-away client (waits until it is sent)."""
    host, port, _ = parse_mqtt_url(url)
    c = make_client(f"pub-{uuid.uuid4().hex[:8]}", None, None, False)
    c.connect(host, port)
    c.loop_start()
    c.publish(topic, payload, qos=1, retain=retain).wait_for_publish(5)
    c.loop_stop()
    c.disconnect()


def inject(url: str, interface: str, serial: str, fault: str, **params: Any) -> None:
    """The simulator's test hook: an instant action ``fleetbidInjectFault``."""
    msg = {
        "headerId": 0,
        "timestamp": "2026-01-01T00:00:00.000Z",
        "version": "2.0.0",
        "manufacturer": "fleetbid",
        "serialNumber": serial,
        "actions": [
            {
                "actionType": "fleetbidInjectFault",
                "actionId": f"fault-{uuid.uuid4().hex[:6]}",
                "blockingType": "NONE",
                "actionParameters": [
                    {"key": "fault", "value": fault},
                    *({"key": k, "value": v} for k, v in params.items()),
                ],
            }
        ],
    }
    publish(url, f"{interface}/v2/fleetbid/{serial}/instantActions", json.dumps(msg).encode())
