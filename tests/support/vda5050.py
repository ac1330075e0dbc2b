"""VDA 5050 tests' machinery: the official JSON schemas (``tests/vda5050/schemas``), a spy that
validates every message it sees, a live server with master control on the broker of
:mod:`support.mqtt`, simulated vehicles as real ``fleetbid vda5050-sim`` processes, and the
simulator's fault-injection hook.

Each test uses its own interfaceName (the ``interface`` fixture), so tests (and demos) sharing
the broker do not see each other.
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, ClassVar

import jsonschema
import pytest

from fleetbid.contracts.mqtt import make_client, parse_mqtt_url
from support.common import fleetbid_cmd, popen_logged, stop_processes, wait_until
from support.mqtt import broker_up, publish
from support.servers import CELL_S
from support.servers import Live as BaseLive

SCHEMAS = Path(__file__).resolve().parents[1] / "vda5050" / "schemas"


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


class Live(BaseLive):
    """A live server with VDA 5050 master control on ``mqtt`` under ``interface``; a vehicle
    whose state is silent for 2 s is not used."""

    defaults: ClassVar[dict[str, Any]] = {**BaseLive.defaults, "vda5050_state_timeout_s": 2.0}

    def __init__(self, db: str, mqtt: str, interface: str, **overrides: Any) -> None:
        super().__init__(db, **{"mqtt": mqtt, "vda5050_interface": interface, **overrides})

    def vda(self) -> dict[str, Any]:
        return dict(self.client.get("/api/vda5050").json())


@pytest.fixture(name="live_factory")
def vda_live_factory(tmp_path: Path, broker: str, interface: str) -> Iterator[Callable[..., Live]]:
    """``make(**settings)``: a started :class:`Live` on SQLite, the broker and this test's
    interface (``db``, ``mqtt`` override them); all are stopped at teardown."""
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


def vehicle_command(
    serial: str, mqtt: str, interface: str, speed: float = 1.0 / CELL_S, *extra: str
) -> list[str]:
    """``fleetbid vda5050-sim`` for one vehicle on ``mqtt`` with fast actions (0.05 s) and a
    state every 0.25 s; ``extra``: more options."""
    cmd = [*fleetbid_cmd(), "vda5050-sim", "--serial", serial, "--mqtt", mqtt]
    cmd += ["--interface", interface, "--speed", str(speed)]
    return [*cmd, "--action-seconds", "0.05", "--state-interval", "0.25", *extra]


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
        at = ["--position", f"{position[0]},{position[1]}", "--visualization-interval", "0.5"]
        cmd = vehicle_command(serial, mqtt or broker, interface, speed, *at, *extra)
        proc = popen_logged(cmd, tmp_path / f"{serial}.log")
        procs.append(proc)
        serials.append(serial)
        return proc

    yield spawn
    stop_processes(procs)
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


def vda_header(manufacturer: str, serial: str, header_id: int = 1) -> dict[str, Any]:
    """The header fields of a VDA 5050 2.0.0 message (a fixed timestamp)."""
    return {
        "headerId": header_id,
        "timestamp": "2026-01-01T00:00:00.000Z",
        "version": "2.0.0",
        "manufacturer": manufacturer,
        "serialNumber": serial,
    }


def vda_state(manufacturer: str, serial: str, **fields: Any) -> dict[str, Any]:
    """A valid VDA 5050 state of an idle vehicle at node ``dock``; ``fields`` override."""
    return {
        **vda_header(manufacturer, serial),
        "orderId": "",
        "orderUpdateId": 0,
        "lastNodeId": "dock",
        "lastNodeSequenceId": 0,
        "driving": False,
        "operatingMode": "AUTOMATIC",
        "nodeStates": [],
        "edgeStates": [],
        "actionStates": [],
        "batteryState": {"batteryCharge": 90.0, "charging": False},
        "errors": [],
        "safetyState": {"eStop": "NONE", "fieldViolation": False},
        **fields,
    }


def inject(url: str, interface: str, serial: str, fault: str, **params: Any) -> None:
    """The simulator's test hook: an instant action ``fleetbidInjectFault``."""
    msg = {
        **vda_header("fleetbid", serial, header_id=0),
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


class RawVehicle:
    """A VDA 5050 vehicle the test scripts message by message (a raw paho client): it
    announces itself ONLINE (retained; last will CONNECTIONBROKEN), publishes the states the test
    writes (:meth:`state`: fields merged into the last state), and records the orders and
    instant actions it receives with their QoS (its subscription is QoS 1, so a message
    arrives with the QoS it was published with)."""

    def __init__(
        self,
        url: str,
        interface: str,
        serial: str,
        manufacturer: str = "fleetbid",
        version: str = "2.0.0",
        online: bool = True,
    ) -> None:
        self.url, self.interface, self.serial, self.manufacturer = (
            url,
            interface,
            serial,
            manufacturer,
        )
        self.version = version
        self.received: list[tuple[str, int, dict[str, Any]]] = []  # (kind, qos, message)
        self.lock = threading.Lock()
        self.header_id = 0
        self.last: dict[str, Any] = {
            **vda_state(manufacturer, serial),
            "agvPosition": {"x": 0.0, "y": 0.0, "theta": 0.0, "mapId": "report-10x10",
                            "positionInitialized": True},
        }  # fmt: skip
        host, port, _ = parse_mqtt_url(url)
        self.client = make_client(f"raw-{serial}-{uuid.uuid4().hex[:6]}", None, None, False)
        will = {**self._header(), "connectionState": "CONNECTIONBROKEN"}
        self.client.will_set(self.topic("connection"), json.dumps(will), qos=1, retain=True)
        self.client.on_message = self._on_message
        self.client.connect(host, port, keepalive=5)
        self.client.subscribe(self.topic("order"), qos=1)
        self.client.subscribe(self.topic("instantActions"), qos=1)
        self.client.loop_start()
        wait_until(lambda: self.client.is_connected(), 5, "the raw vehicle's connection")
        if online:
            self.connection("ONLINE")

    def topic(self, kind: str) -> str:
        return f"{self.interface}/v2/{self.manufacturer}/{self.serial}/{kind}"

    def _header(self) -> dict[str, Any]:
        self.header_id += 1
        return {**vda_header(self.manufacturer, self.serial, self.header_id),
                "version": self.version}  # fmt: skip

    def _on_message(self, _c: Any, _u: Any, msg: Any) -> None:
        with self.lock:
            self.received.append((msg.topic.rsplit("/", 1)[-1], msg.qos, json.loads(msg.payload)))

    def connection(self, state: str) -> None:
        msg = {**self._header(), "connectionState": state}
        self.client.publish(self.topic("connection"), json.dumps(msg), qos=1, retain=True)

    def state(self, **fields: Any) -> dict[str, Any]:
        """Publish a state: the last one with ``fields`` replaced."""
        self.last = {**self.last, **fields, **self._header()}
        self.client.publish(self.topic("state"), json.dumps(self.last), qos=0)
        return self.last

    def orders(self) -> list[dict[str, Any]]:
        with self.lock:
            return [m for k, _, m in self.received if k == "order"]

    def order_qos(self) -> list[int]:
        with self.lock:
            return [q for k, q, _ in self.received if k == "order"]

    def instant_types(self) -> list[str]:
        with self.lock:
            msgs = [m for k, _, m in self.received if k == "instantActions"]
        return [a["actionType"] for msg in msgs for a in msg["actions"]]

    def instant_ids(self, action_type: str) -> list[str]:
        with self.lock:
            msgs = [m for k, _, m in self.received if k == "instantActions"]
        return [a["actionId"] for msg in msgs for a in msg["actions"]
                if a["actionType"] == action_type]  # fmt: skip

    def wait_order(self, n: int = 1, timeout: float = 10) -> dict[str, Any]:
        """The ``n``-th order received (1 = the first)."""
        wait_until(lambda: len(self.orders()) >= n, timeout, f"order {n} at {self.serial}")
        return self.orders()[n - 1]

    def accept(self, order: dict[str, Any], **fields: Any) -> dict[str, Any]:
        """A state that runs ``order``: its nodes and edges to go, its actions WAITING."""
        actions = [
            {"actionId": a["actionId"], "actionType": a["actionType"], "actionStatus": "WAITING"}
            for n in order["nodes"] for a in n["actions"]
        ]  # fmt: skip
        return self.state(
            orderId=order["orderId"],
            orderUpdateId=order["orderUpdateId"],
            nodeStates=[{"nodeId": n["nodeId"], "sequenceId": n["sequenceId"], "released": True}
                        for n in order["nodes"][1:]],
            edgeStates=[{"edgeId": e["edgeId"], "sequenceId": e["sequenceId"], "released": True}
                        for e in order["edges"]],
            actionStates=actions,
            **fields,
        )  # fmt: skip

    def finish(self, order: dict[str, Any], *statuses: tuple[str, str], **fields: Any) -> None:
        """A state of ``order`` with the actions of ``statuses`` ((actionType, status), …) set
        and, with all final, nothing left to go (at the order's last node)."""
        states = {s[0]: s[1] for s in statuses}
        actions = [
            {"actionId": a["actionId"], "actionType": a["actionType"],
             "actionStatus": states.get(a["actionType"], "WAITING")}
            for n in order["nodes"] for a in n["actions"]
        ]  # fmt: skip
        done = all(a["actionStatus"] in ("FINISHED", "FAILED") for a in actions)
        last = order["nodes"][-1]
        self.state(
            orderId=order["orderId"],
            orderUpdateId=order["orderUpdateId"],
            actionStates=actions,
            **({"nodeStates": [], "edgeStates": [], "lastNodeId": last["nodeId"],
                "lastNodeSequenceId": last["sequenceId"],
                "agvPosition": {**self.last["agvPosition"], "x": last["nodePosition"]["x"],
                                "y": last["nodePosition"]["y"]}} if done else {}),
            **fields,
        )  # fmt: skip

    def close(self) -> None:
        """Leave: OFFLINE, then the retained message cleared."""
        self.client.publish(self.topic("connection"), b"", qos=1, retain=True).wait_for_publish(5)
        self.client.disconnect()
        self.client.loop_stop()


@pytest.fixture
def raw_vehicle(broker: str, interface: str) -> Iterator[Callable[..., RawVehicle]]:
    """``make(serial, **options)``: a :class:`RawVehicle` on the broker and this test's
    interface; closed (its retained connection cleared) at teardown."""
    made: list[RawVehicle] = []

    def make(serial: str, **options: Any) -> RawVehicle:
        v = RawVehicle(broker, interface, serial, **options)
        made.append(v)
        return v

    yield make
    for v in made:
        with contextlib.suppress(Exception):
            v.close()
