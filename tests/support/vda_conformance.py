"""VDA 5050 conformance machinery: fleetbid's master against vehicles of an independent
implementation (the npm package ``vda-5050-lib``, ``tests/vda5050/conformance/vehicle.js``),
every message checked against the official schemas with unknown keys refused.

- ``strict_schema(version, name)``: the official schema of ``tests/vda5050/schemas/<version>/``
  with ``additionalProperties: false`` set on every object schema (:func:`refuse_unknown_keys`),
  so a misspelt key (``allowedDeviationXy`` for ``allowedDeviationXY``) fails;
  ``strict_validator`` caches the validators;
- ``ConformanceSpy``: subscribes to every topic of one interface at QoS 2 (so each message
  arrives with the QoS it was published with) and validates every message on arrival against
  the schemas of its vehicle's version (a vehicle's own messages: their header version; the
  master's messages to it: the version the vehicle was started with, else the one it
  announced);
- ``NodeVehicles``: ``vehicle.js`` processes (``spawn``), with signals for the test hooks
  (``drop_network``, ``reboot``), stopped at ``close``; their retained ``connection`` and
  ``factsheet`` are cleared by ``clear_retained`` once no server listens any more (a master
  counts an empty ``factsheet`` as malformed);
- ``Bench``: one test's server, spy and vehicles: by default the module's shared server (one
  start, about 3 s, for most tests; its unfinished tasks are cancelled after each test),
  ``isolate(**settings)`` for a server of the test's own on an interface of its own,
  ``another_master()`` for a second server on the same interface;
- ``require_node_vehicle()``: skips (or under ``FLEETBID_REQUIRE_SERVICES`` fails) when Node.js
  or ``tests/vda5050/conformance/node_modules`` is missing (``scripts/ensure-node-deps.sh``).
"""

from __future__ import annotations

import functools
import json
import re
import shutil
import signal
import subprocess
import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jsonschema
import pytest

from fleetbid.contracts.mqtt import make_client, parse_mqtt_url
from support.common import popen_logged, stop_processes, unavailable, wait_until
from support.mqtt import broker_up

ROOT = Path(__file__).resolve().parents[2]
SCHEMAS = ROOT / "tests" / "vda5050" / "schemas"
CONFORMANCE = ROOT / "tests" / "vda5050" / "conformance"
VEHICLE_JS = CONFORMANCE / "vehicle.js"
MANUFACTURER = "vdalib"
VERSIONS = ("2.0.0", "2.1.0")
VEHICLE_TOPICS = ("state", "connection", "factsheet", "visualization")
MASTER_TOPICS = ("order", "instantActions")


def _load(path: Path) -> dict[str, Any]:
    """A schema file as published. The 2.0.0 bug-fix ``state.schema`` has one trailing comma
    (``"required": ["x", "y",]`` of a NURBS control point), which JSON refuses; trailing commas
    are dropped in memory, the file is kept as published."""
    text = path.read_text(encoding="utf-8")
    try:
        return dict(json.loads(text))
    except json.JSONDecodeError:
        return dict(json.loads(re.sub(r",(\s*[\]}])", r"\1", text)))


def refuse_unknown_keys(schema: Any) -> Any:
    """A copy of ``schema`` with ``additionalProperties: false`` on every object schema (one with
    ``"type": "object"`` or ``properties``) that does not say otherwise."""
    if isinstance(schema, list):
        return [refuse_unknown_keys(s) for s in schema]
    if not isinstance(schema, dict):
        return schema
    out = {k: refuse_unknown_keys(v) for k, v in schema.items()}
    kind = out.get("type")
    is_object = kind == "object" or (isinstance(kind, list) and "object" in kind)
    if (is_object or "properties" in out) and "additionalProperties" not in out:
        out["additionalProperties"] = False
    return out


def schema_version(version: str) -> str:
    """The schema folder of a header version: 2.0.x → 2.0.0, 2.1.x → 2.1.0."""
    major_minor = ".".join(version.split(".")[:2])
    folder = f"{major_minor}.0"
    if folder not in VERSIONS:
        raise AssertionError(f"no official schemas kept for VDA 5050 version {version!r}")
    return folder


@functools.cache
def strict_schema(version: str, name: str) -> dict[str, Any]:
    return dict(refuse_unknown_keys(_load(SCHEMAS / schema_version(version) / f"{name}.schema")))


@functools.cache
def strict_validator(version: str, name: str) -> Any:
    s = strict_schema(version, name)
    cls = jsonschema.validators.validator_for(s)
    return cls(s, format_checker=cls.FORMAT_CHECKER)


def problems(version: str, name: str, data: Any) -> list[str]:
    """Why ``data`` does not fit the strict official schema (empty when it fits)."""
    out = []
    for e in strict_validator(version, name).iter_errors(data):
        where = "/".join(str(p) for p in e.absolute_path) or "(top)"
        out.append(f"{where}: {e.message}")
    return out


@dataclass
class Seen:
    topic: str
    kind: str
    serial: str
    qos: int
    retain: bool
    data: dict[str, Any]
    at: float = field(default_factory=time.monotonic)


class ConformanceSpy:
    """Sees every message of one interface; validates each one against the strict official
    schemas of its vehicle's version and keeps what did not fit in ``invalid``."""

    def __init__(self, url: str, interface: str) -> None:
        self.interface = interface
        self.seen: list[Seen] = []
        self.invalid: list[str] = []
        self.versions: dict[str, str] = {}  # serial → version the vehicle was started with
        self.lock = threading.Lock()
        host, port, _ = parse_mqtt_url(url)
        self.client = make_client(f"conformance-spy-{uuid.uuid4().hex[:8]}", None, None, False)
        self.client.on_message = self._on_message
        self.client.on_connect = lambda c, *_: c.subscribe(f"{interface}/#", qos=2)
        self.client.connect(host, port, keepalive=10)
        self.client.loop_start()
        wait_until(lambda: self.client.is_connected(), 5, "the conformance spy's connection")
        time.sleep(0.1)  # the SUBACK

    def _on_message(self, _c: Any, _u: Any, msg: Any) -> None:
        parts = msg.topic.split("/")
        if len(parts) != 5 or not msg.payload:
            return  # not a VDA 5050 topic of ours, or a cleared retained message
        kind, serial = parts[4], parts[3]
        try:
            data = json.loads(msg.payload)
        except ValueError:
            with self.lock:
                self.invalid.append(f"{msg.topic}: not JSON")
            return
        seen = Seen(msg.topic, kind, serial, int(msg.qos), bool(msg.retain), data)
        with self.lock:
            self.seen.append(seen)
            if kind in MASTER_TOPICS:
                version = self.versions.get(serial) or self._announced(serial)
            else:
                version = str(data.get("version", ""))
            if kind not in MASTER_TOPICS + VEHICLE_TOPICS:
                self.invalid.append(f"{msg.topic}: not a VDA 5050 topic")
                return
            try:
                why = problems(version, kind, data)
            except AssertionError as exc:
                why = [str(exc)]
            for w in why:
                self.invalid.append(f"{msg.topic} (VDA 5050 {version}): {w}")

    def _announced(self, serial: str) -> str:
        for s in reversed(self.seen):
            if s.serial == serial and s.kind in VEHICLE_TOPICS and "version" in s.data:
                return str(s.data["version"])
        return "2.0.0"

    def of(self, kind: str, serial: str | None = None) -> list[dict[str, Any]]:
        with self.lock:
            return [
                s.data
                for s in self.seen
                if s.kind == kind and (serial is None or s.serial == serial)
            ]

    def messages(self, kind: str, serial: str | None = None) -> list[Seen]:
        with self.lock:
            return [
                s for s in self.seen if s.kind == kind and (serial is None or s.serial == serial)
            ]

    def actions(self, serial: str | None = None) -> list[dict[str, Any]]:
        """Every instant action the master sent (to ``serial``)."""
        return [a for ia in self.of("instantActions", serial) for a in ia.get("actions", [])]

    def action_states(self, serial: str, action_type: str, status: str) -> list[dict[str, Any]]:
        return [
            a
            for st in self.of("state", serial)
            for a in st.get("actionStates", [])
            if a.get("actionType") == action_type and a.get("actionStatus") == status
        ]

    def assert_valid(self) -> int:
        """Every message seen fits its strict schema; returns how many were seen."""
        with self.lock:
            invalid = list(self.invalid)
            n = len(self.seen)
        unique = list(dict.fromkeys(invalid))
        assert not unique, (
            f"{len(invalid)} schema problems ({len(unique)} distinct):\n" + "\n".join(unique[:12])
        )
        return n

    def stop(self) -> None:
        self.client.disconnect()  # first: it ends the network loop at once
        self.client.loop_stop()


def require_node_vehicle() -> str:
    """The ``node`` executable, once ``vda-5050-lib`` is installed; else skip (or fail)."""
    node = shutil.which("node")
    if node is None:
        unavailable("Node.js is not installed (the conformance vehicle runs on it)")
    if not (CONFORMANCE / "node_modules" / "vda-5050-lib").is_dir():
        unavailable(
            "vda-5050-lib is not installed in tests/vda5050/conformance",
            "run scripts/ensure-node-deps.sh",
        )
    return str(node)


class NodeVehicles:
    """``vehicle.js`` processes of one test, on one broker and interface."""

    def __init__(self, workdir: Path, url: str, interface: str, spy: ConformanceSpy) -> None:
        self.node = require_node_vehicle()
        self.workdir = workdir
        self.url = url
        self.interface = interface
        self.spy = spy
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.all: list[subprocess.Popen[bytes]] = []

    def spawn(
        self,
        serial: str,
        at: tuple[float, float] = (0.0, 0.0),
        *extra: str,
        last_node: str = "",
        map_id: str,
        version: str = "2.0.0",
        speed: float = 10.0,
        action_seconds: float = 0.1,
    ) -> subprocess.Popen[bytes]:
        """Start a vehicle at ``at`` (metres) on ``map_id``; ``extra``: more options."""
        cmd = [self.node, str(VEHICLE_JS), "--serial", serial, "--manufacturer", MANUFACTURER]
        cmd += ["--broker", self.url, "--interface", self.interface, "--vda-version", version]
        cmd += ["--map-id", map_id, "--x", str(at[0]), "--y", str(at[1])]
        cmd += ["--last-node", last_node, "--speed", str(speed)]
        cmd += ["--action-seconds", str(action_seconds), "--state-interval-ms", "300", *extra]
        self.spy.versions[serial] = version
        proc = popen_logged(cmd, self.workdir / f"vehicle-{serial}.log", append=True)
        self.procs[serial] = proc
        self.all.append(proc)
        return proc

    def log(self, serial: str) -> str:
        path = self.workdir / f"vehicle-{serial}.log"
        return path.read_text(errors="replace") if path.exists() else ""

    def drop_network(self, serial: str) -> None:
        self.procs[serial].send_signal(signal.SIGUSR1)

    def reboot(self, serial: str) -> None:
        self.procs[serial].send_signal(signal.SIGUSR2)

    def stop(self, serial: str) -> None:
        stop_processes([self.procs[serial]])

    def close(self) -> None:
        stop_processes(self.all)
        self.all.clear()

    def retained_topics(self) -> list[str]:
        return [
            f"{self.interface}/v2/{MANUFACTURER}/{serial}/{kind}"
            for serial in self.procs
            for kind in ("connection", "factsheet")
        ]


def clear_retained(url: str, topics: list[str]) -> None:
    """Clear the retained messages of ``topics`` (an empty retained message each)."""
    if not topics or broker_up(url) is not None:
        return
    host, port, _ = parse_mqtt_url(url)
    c = make_client(f"clean-{uuid.uuid4().hex[:8]}", None, None, False)
    c.connect(host, port)
    c.loop_start()
    for topic in topics:
        c.publish(topic, b"", qos=1, retain=True)
    time.sleep(0.2)
    c.disconnect()
    c.loop_stop()


FINAL = ("completed", "failed", "cancelled")


class Bench:
    """One test's server (``live``), spy and vehicles; see the module docstring."""

    def __init__(self, shared: Any, url: str, workdir: Path, leftovers: list[str]) -> None:
        self.shared = shared
        self.url = url
        self.workdir = workdir
        self.leftovers = leftovers  # retained topics to clear when the module ends
        self.own: list[Any] = []
        self.interface = shared.settings.vda5050_interface
        self.live = shared
        self.spy = ConformanceSpy(url, self.interface)
        self.vehicles = NodeVehicles(workdir, url, self.interface, self.spy)

    def isolate(self, **settings: Any) -> Any:
        """A server of this test's own with ``settings`` on an interface of its own (spy and
        vehicles follow); call it before starting vehicles."""
        assert not self.vehicles.procs, "isolate() before any vehicle is started"
        self.spy.stop()
        self.interface = f"fbconf{uuid.uuid4().hex[:8]}"
        self.spy = ConformanceSpy(self.url, self.interface)
        self.vehicles = NodeVehicles(self.workdir, self.url, self.interface, self.spy)
        self.live = self.another_master(**settings)
        return self.live

    def another_master(self, **settings: Any) -> Any:
        """One more server on this test's interface (stopped at teardown)."""
        from support.vda5050 import Live

        db = f"sqlite:///{self.workdir / f'own{len(self.own)}.db'}"
        server = Live(db, self.url, self.interface, **settings)
        self.own.append(server)
        return server

    def close(self) -> None:
        self.vehicles.close()
        self.leftovers.extend(self.vehicles.retained_topics())
        for server in self.own:
            if server.background.thread.is_alive():
                server.stop()
        if self.own:
            clear_retained(self.url, self.vehicles.retained_topics())
        self.spy.stop()
        # the shared server's unfinished tasks would go to the next test's vehicles
        for status in ("queued", "assigned", "picked_up"):
            r = self.shared.client.get(f"/api/tasks?status={status}&limit=500")
            for t in r.json() if r.status_code == 200 else []:
                if t["status"] not in FINAL:
                    self.shared.client.post(f"/api/tasks/{t['id']}/cancel")


@pytest.fixture(scope="module")
def shared_master(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Any, list[str]]]:
    """The module's server with master control (``support.vda5050.Live`` defaults: state
    timeout 2 s) on an interface of its own; the retained topics its tests left are cleared
    after it stopped."""
    from support.mqtt import MQTT, require_broker
    from support.vda5050 import Live

    url = require_broker(MQTT)
    require_node_vehicle()
    folder = tmp_path_factory.mktemp("conformance")
    live = Live(f"sqlite:///{folder / 'shared.db'}", url, f"fbconf{uuid.uuid4().hex[:8]}")
    leftovers: list[str] = []
    yield live, leftovers
    live.stop()
    clear_retained(url, leftovers)


@pytest.fixture
def bench(shared_master: tuple[Any, list[str]], tmp_path: Path) -> Iterator[Bench]:
    live, leftovers = shared_master
    b = Bench(live, live.settings.mqtt, tmp_path, leftovers)
    yield b
    b.close()


def header(serial: str, header_id: int, version: str = "2.0.0") -> dict[str, Any]:
    """Header fields of a message to or from vehicle ``serial`` of :data:`MANUFACTURER`."""
    return {
        "headerId": header_id,
        "timestamp": "2026-01-01T00:00:00.000Z",
        "version": version,
        "manufacturer": MANUFACTURER,
        "serialNumber": serial,
    }
