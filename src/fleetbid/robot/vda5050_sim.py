"""``fleetbid vda5050-sim``: simulated VDA 5050 vehicles on the grid.

Each vehicle is one MQTT client with its own last will (``connection`` CONNECTIONBROKEN,
retained). It accepts released orders whose first node is trivially reachable (it stands in
the node's deviation range, VDA 5050 6.6.3.1), drives node to node at ``speed`` (straight
lines between node positions), executes ``pick`` and ``drop`` (HARD: it stands still for
``action_s``), and publishes ``state`` on every event and every ``state_s``, and
``visualization`` every ``visualization_s``. Instant actions: ``cancelOrder``,
``stateRequest``, ``startPause`` / ``stopPause`` (a running action is PAUSED meanwhile),
``factsheetRequest`` (it publishes its ``factsheet``), and the test hook
``fleetbidInjectFault`` with the parameter ``fault``:

- ``disconnect``: drop the TCP connection without a DISCONNECT (the broker sends the will),
  then reconnect after the parameter ``seconds`` (default: never);
- ``failAction``: the next pick or drop (parameter ``action``: pick, drop or any) FAILS;
- ``fatal`` / ``clearFatal``: raise or clear a FATAL error;
- ``mode``: set operatingMode to the parameter ``value`` (e.g. MANUAL).

The same faults can be set at start (``--fail-action``, ``--fatal-after``,
``--disconnect-after``). Several vehicles can run in one process (``count``), serials
``S-1 … S-N``.
"""

from __future__ import annotations

import contextlib
import logging
import math
import signal
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from fleetbid.contracts.errors import ConfigError
from fleetbid.contracts.mqtt import make_client, parse_mqtt_url
from fleetbid.contracts.vda5050 import models as m
from fleetbid.contracts.vda5050.mapping import NodeMap, load_node_map
from fleetbid.contracts.vda5050.topics import HeaderIds, Topics

log = logging.getLogger("fleetbid.vda5050_sim")

DT = 0.02
# unique per process, so two simulators of the same serial do not take over each other's
# MQTT session (the broker drops the older client of a client id)
CLIENT_TAG = uuid.uuid4().hex[:8]
LOAD = ("pick", "drop")
ACTIONS = (*LOAD, "cancelOrder", "stateRequest", "startPause", "stopPause")


@dataclass
class SimConfig:
    serial: str
    manufacturer: str = "fleetbid"
    mqtt: str = "mqtt://127.0.0.1:1883"
    user: str | None = None
    password: str | None = None
    tls: bool = False
    interface: str = "uagv"
    major: str = "v2"
    version: str = "2.0.0"
    map: Path | None = None
    position: tuple[int, int] = (0, 0)
    speed: float = 1.0  # m/s
    action_s: float = 1.0
    state_s: float = 1.0
    visualization_s: float = 1.0  # 0: off
    count: int = 1
    fail_action: str | None = None  # pick, drop or any: the first such action fails
    fatal_after: float | None = None
    disconnect_after: float | None = None
    reconnect_after: float | None = None
    layout: str | None = None  # a floor layout (SPEC §10): start at its nodes, its mapId
    node: str | None = None  # on a layout: the node of the (first) vehicle


@dataclass
class RunningAction:
    action: m.Action
    node_seq: int
    status: str = "WAITING"
    until: float = 0.0
    result: str | None = None


@dataclass
class SimVehicle:
    cfg: SimConfig
    serial: str
    nodes: NodeMap
    topics: Topics
    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0
    last_node: str = ""
    last_seq: int = 0
    order_id: str = ""
    order_update: int = 0
    route: list[m.Node] = field(default_factory=list)  # nodes still to reach
    edges: list[m.Edge] = field(default_factory=list)
    actions: dict[str, RunningAction] = field(default_factory=dict)
    instant_states: list[m.ActionState] = field(default_factory=list)
    errors: list[m.Error] = field(default_factory=list)
    mode: str = "AUTOMATIC"
    paused: bool = False
    driving: bool = False
    fail_next: str | None = None
    battery: float = 100.0
    client: Any = None
    dirty: bool = True
    next_state: float = 0.0
    next_vis: float = 0.0
    lock: threading.RLock = field(default_factory=threading.RLock)
    ids: HeaderIds = field(default_factory=HeaderIds)
    online: bool = False
    map_id: str = ""  # on a layout: its mapId (else the grid map's)

    def topic(self, kind: str) -> str:
        return self.topics.topic(self.cfg.manufacturer, self.serial, kind)

    def header(self, kind: str) -> dict[str, Any]:
        return {
            "headerId": self.ids.next(self.cfg.manufacturer, self.serial, kind),
            "timestamp": m.timestamp(),
            "version": self.cfg.version,
            "manufacturer": self.cfg.manufacturer,
            "serialNumber": self.serial,
        }

    # -------------------------------------------------------------- connection

    def connect(self) -> None:
        c = make_client(
            f"sim-{self.cfg.manufacturer}-{self.serial}-{CLIENT_TAG}",
            self.cfg.user,
            self.cfg.password,
            self.cfg.tls,
        )
        will = m.Connection(**self.header("connection"), connectionState="CONNECTIONBROKEN")
        c.will_set(self.topic("connection"), m.dump(will), qos=1, retain=True)
        c.on_connect = self._on_connect
        c.on_message = self._on_message
        host, port, _ = parse_mqtt_url(self.cfg.mqtt)
        c.connect_async(host, port, keepalive=5)
        c.loop_start()
        self.client = c

    def _on_connect(self, client: Any, _u: Any, _f: Any, reason: Any, _p: Any = None) -> None:
        if getattr(reason, "is_failure", False):
            return
        client.subscribe(self.topic("order"), qos=1)
        client.subscribe(self.topic("instantActions"), qos=1)
        online = m.Connection(**self.header("connection"), connectionState="ONLINE")
        client.publish(self.topic("connection"), m.dump(online), qos=1, retain=True)
        self.online = True
        with self.lock:
            self.dirty = True

    def drop_connection(self) -> None:
        """Vanish without DISCONNECT: the broker publishes the last will."""
        if self.client is None:
            return
        self.online = False
        c, self.client = self.client, None
        with contextlib.suppress(Exception):
            c.socket().close()
        with contextlib.suppress(Exception):
            c.loop_stop()

    def close(self) -> None:
        if self.client is None:
            return
        off = m.Connection(**self.header("connection"), connectionState="OFFLINE")
        info = self.client.publish(self.topic("connection"), m.dump(off), qos=1, retain=True)
        with contextlib.suppress(Exception):
            info.wait_for_publish(1.0)
        self.client.disconnect()
        self.client.loop_stop()
        self.client = None

    # -------------------------------------------------------------- messages in

    def _on_message(self, _c: Any, _u: Any, msg: Any) -> None:
        kind = msg.topic.rsplit("/", 1)[-1]
        try:
            if kind == "order":
                self.on_order(bytes(msg.payload))
            elif kind == "instantActions":
                self.on_instant(bytes(msg.payload))
        except Exception:
            log.exception("sim %s: cannot handle %s", self.serial, kind)

    def _error(self, kind: str, text: str, refs: dict[str, str], level: str = "WARNING") -> None:
        self.errors.append(
            m.Error(
                errorType=kind,
                errorDescription=text,
                errorLevel=level,  # type: ignore[arg-type]
                errorReferences=[
                    m.ErrorReference(referenceKey=k, referenceValue=v) for k, v in refs.items()
                ],
            )
        )

    def busy(self) -> bool:
        return bool(self.route) or any(
            a.status not in m.FINAL_ACTION for a in self.actions.values()
        )

    def on_order(self, payload: bytes) -> None:
        with self.lock:
            self.dirty = True
            stale = m.REJECTION_ERRORS | {"noOrderToCancel"}
            self.errors = [e for e in self.errors if e.errorType not in stale]
            try:
                order = m.Order.model_validate_json(payload)
            except ValidationError as exc:
                self._error("validationError", str(exc.errors()[0]["msg"]), {"topic": "order"})
                return
            refs = {"orderId": order.orderId, "orderUpdateId": str(order.orderUpdateId)}
            nodes = sorted(order.nodes, key=lambda n: n.sequenceId)
            if not nodes or any(n.nodePosition is None for n in nodes):
                self._error("validationError", "every node needs a nodePosition", refs)
                return
            if order.orderId == self.order_id:
                if order.orderUpdateId < self.order_update:
                    self._error("orderUpdateError", "orderUpdateId went back", refs)
                return  # a repeated order or an update: nothing new on a fully released order
            if self.mode != "AUTOMATIC" or any(e.errorLevel == "FATAL" for e in self.errors):
                self._error("orderError", f"not in AUTOMATIC mode ({self.mode})", refs)
                return
            if self.busy():
                self._error("orderError", f"still executing order {self.order_id}", refs)
                return
            first = nodes[0].nodePosition
            assert first is not None
            reach = max(first.allowedDeviationXY or 0.0, 1e-3)
            if math.hypot(first.x - self.x, first.y - self.y) > reach:  # 6.6.3.1
                self._error(
                    "noRouteError",
                    f"first node {nodes[0].nodeId} is not trivially reachable from "
                    f"({self.x:.2f}, {self.y:.2f})",
                    refs,
                )
                return
            self.order_id, self.order_update = order.orderId, order.orderUpdateId
            self.route = [n for n in nodes if n.released]
            self.edges = sorted((e for e in order.edges if e.released), key=lambda e: e.sequenceId)
            self.actions = {}
            self.instant_states = []
            for n in self.route:
                for a in n.actions:
                    self.actions[a.actionId] = RunningAction(a, n.sequenceId)
            for e in self.edges:
                for a in e.actions:
                    self.actions[a.actionId] = RunningAction(
                        a, e.sequenceId, status="FAILED", result="edge actions unsupported"
                    )
            self._publish_state()

    def on_instant(self, payload: bytes) -> None:
        with self.lock:
            self.dirty = True
            try:
                msg = m.InstantActions.model_validate_json(payload)
            except ValidationError as exc:
                self._error(
                    "validationError", str(exc.errors()[0]["msg"]), {"topic": "instantActions"}
                )
                return
            for a in msg.actions:
                self._instant(a)
            self._publish_state()

    def _instant(self, a: m.Action) -> None:
        status: m.ActionStatus = "FINISHED"
        result: str | None = None
        params = {p.key: p.value for p in a.actionParameters or []}
        if a.actionType == "cancelOrder":
            if self.busy():
                self.route, self.edges = [], []
                for ra in self.actions.values():
                    if ra.status not in m.FINAL_ACTION:
                        ra.status, ra.result = "FAILED", "cancelled"
                self.driving = False
            else:
                status, result = "FAILED", "no order to cancel"
                self._error("noOrderToCancel", "no order to cancel", {"actionId": a.actionId})
        elif a.actionType == "stateRequest":
            pass
        elif a.actionType == "startPause":
            self.paused = True
            for ra in self.actions.values():  # a running action pauses with the vehicle
                if ra.status == "RUNNING":
                    ra.status = "PAUSED"
                    ra.until -= time.monotonic()  # the time it has left
        elif a.actionType == "stopPause":
            self.paused = False
            for ra in self.actions.values():
                if ra.status == "PAUSED":
                    ra.status = "RUNNING"
                    ra.until += time.monotonic()
        elif a.actionType == "factsheetRequest":
            self._publish("factsheet", self.factsheet())
        elif a.actionType == "fleetbidInjectFault":
            self._fault(str(params.get("fault", "")), params)
        else:
            status, result = "FAILED", f"unsupported instant action {a.actionType}"
        self.instant_states.append(
            m.ActionState(
                actionId=a.actionId,
                actionType=a.actionType,
                actionStatus=status,
                resultDescription=result,
            )
        )

    def _fault(self, fault: str, params: dict[str, Any]) -> None:
        if fault == "disconnect":
            secs = params.get("seconds")
            threading.Thread(target=self._disconnect_for, args=(secs,), daemon=True).start()
        elif fault == "failAction":
            self.fail_next = str(params.get("action", "any"))
        elif fault == "fatal":
            self._error("fleetbidInjectedFatal", "injected FATAL error", {}, level="FATAL")
        elif fault == "clearFatal":
            self.errors = [e for e in self.errors if e.errorLevel != "FATAL"]
        elif fault == "mode":
            self.mode = str(params.get("value", "MANUAL"))

    def _disconnect_for(self, seconds: Any) -> None:
        time.sleep(0.1)  # let the state with the action's FINISHED go out first
        self.drop_connection()
        if seconds is not None:
            time.sleep(float(seconds))
            self.connect()

    # -------------------------------------------------------------- motion

    def step(self, now: float, dt: float) -> None:
        with self.lock:
            self._step(dt)
            if self.dirty or now >= self.next_state:
                self._publish_state()
                self.next_state = now + self.cfg.state_s
            if self.cfg.visualization_s > 0 and now >= self.next_vis:
                self.next_vis = now + self.cfg.visualization_s
                self._publish(
                    "visualization",
                    m.Visualization(**self.header("visualization"), agvPosition=self._position()),
                )

    def _step(self, dt: float) -> None:
        if not self.route or self.paused or self.mode != "AUTOMATIC":
            self.driving = False
            return
        if any(e.errorLevel == "FATAL" for e in self.errors):
            self.driving = False
            return
        node = self.route[0]
        if node.sequenceId == 0 or (
            self.last_seq == node.sequenceId and self.last_node == node.nodeId
        ):
            if self._run_actions(node, dt):
                self._leave(node)
            return
        pos = node.nodePosition
        assert pos is not None
        dx, dy = pos.x - self.x, pos.y - self.y
        dist = math.hypot(dx, dy)
        speed = self.cfg.speed
        for e in self.edges:  # the edge into the node: its maxSpeed caps the speed
            if e.sequenceId == node.sequenceId - 1 and e.maxSpeed is not None and e.maxSpeed > 0:
                speed = min(speed, e.maxSpeed)
        step = speed * dt
        if dist > step:
            self.x += dx / dist * step
            self.y += dy / dist * step
            self.theta = math.atan2(dy, dx)
            self.driving = True
            self.battery = max(0.0, self.battery - 0.0005 * step)
            return
        self.x, self.y = pos.x, pos.y
        self.driving = False
        self.last_node, self.last_seq = node.nodeId, node.sequenceId
        self.edges = [e for e in self.edges if e.sequenceId > node.sequenceId]
        self.dirty = True

    def _run_actions(self, node: m.Node, dt: float) -> bool:
        """Run the node's actions in order; ``True`` when all are final."""
        now = time.monotonic()
        for a in node.actions:
            ra = self.actions[a.actionId]
            if ra.status in m.FINAL_ACTION:
                continue
            if ra.status == "WAITING":
                ra.status, ra.until = "RUNNING", now + self.cfg.action_s
                self.dirty = True
                return False
            if now < ra.until:
                return False
            want = self.fail_next
            if want is not None and want in (a.actionType, "any"):
                self.fail_next = None
                ra.status, ra.result = "FAILED", f"injected failure of {a.actionType}"
            else:
                ra.status = "FINISHED"
            self.dirty = True
            if ra.status == "FAILED":
                self.route, self.edges = [], []
                for other in self.actions.values():
                    if other.status not in m.FINAL_ACTION:
                        other.status, other.result = "FAILED", "order aborted"
                return False
            return False
        return True

    def _leave(self, node: m.Node) -> None:
        if node.sequenceId == 0:
            self.last_node, self.last_seq = node.nodeId, 0
        self.route.pop(0)
        self.dirty = True

    # -------------------------------------------------------------- messages out

    def _position(self) -> m.AgvPosition:
        return m.AgvPosition(
            x=round(self.x, 4),
            y=round(self.y, 4),
            theta=round(self.theta, 4),
            mapId=self.map_id or self.nodes.map_id,
            positionInitialized=True,
        )

    def state(self) -> m.State:
        return m.State(
            **self.header("state"),
            orderId=self.order_id,
            orderUpdateId=self.order_update,
            lastNodeId=self.last_node,
            lastNodeSequenceId=self.last_seq,
            driving=self.driving,
            paused=self.paused,
            operatingMode=self.mode,  # type: ignore[arg-type]
            nodeStates=[
                m.NodeState(nodeId=n.nodeId, sequenceId=n.sequenceId, released=n.released)
                for n in self.route
            ],
            edgeStates=[
                m.EdgeState(edgeId=e.edgeId, sequenceId=e.sequenceId, released=e.released)
                for e in self.edges
            ],
            agvPosition=self._position(),
            velocity=m.Velocity(vx=self.cfg.speed if self.driving else 0.0, vy=0.0, omega=0.0),
            loads=[],
            actionStates=[
                m.ActionState(
                    actionId=ra.action.actionId,
                    actionType=ra.action.actionType,
                    actionStatus=ra.status,  # type: ignore[arg-type]
                    resultDescription=ra.result,
                )
                for ra in self.actions.values()
            ]
            + self.instant_states,
            batteryState=m.BatteryState(batteryCharge=round(self.battery, 2), charging=False),
            errors=list(self.errors),
            safetyState=m.SafetyState(eStop="NONE", fieldViolation=False),
        )

    def factsheet(self) -> m.Factsheet:
        return m.Factsheet(
            **self.header("factsheet"),
            typeSpecification={
                "seriesName": "fleetbid-sim",
                "agvKinematic": "OMNI",
                "agvClass": "CARRIER",
                "maxLoadMass": 100.0,
                "localizationTypes": ["NATURAL"],
                "navigationTypes": ["AUTONOMOUS"],
            },
            physicalParameters=m.PhysicalParameters(speedMax=self.cfg.speed),
            protocolFeatures=m.ProtocolFeatures(
                agvActions=[
                    m.AgvAction(actionType=t, actionScopes=["NODE" if t in LOAD else "INSTANT"])
                    for t in (*ACTIONS, "factsheetRequest")
                ]
            ),
        )

    def _publish_state(self) -> None:
        self.dirty = False
        self._publish("state", self.state())

    def _publish(self, kind: str, msg: m.Header) -> None:
        if self.client is not None and self.online:
            self.client.publish(self.topic(kind), m.dump(msg), qos=0)


def layout_vehicles(cfg: SimConfig) -> list[SimVehicle]:
    """The vehicles on a floor layout: the first at ``cfg.node`` (default: the first park
    station, else the first node), the others at every 7th park station (or node) after it;
    positions are the nodes' coordinates [m], ``lastNodeId`` their ids."""
    from fleetbid.core.layout import LayoutError, load_layout

    assert cfg.layout is not None
    try:
        layout = load_layout(cfg.layout)
    except LayoutError as exc:
        raise ConfigError(f"--layout: {exc.field}", exc.reason) from None
    places = [int(i) for i in layout.station_nodes("park")] or list(range(len(layout)))
    first = 0
    if cfg.node is not None:
        if cfg.node not in layout.index:
            raise ConfigError("--node", f"no node {cfg.node!r} on layout {layout.map_id!r}")
        at = layout.index[cfg.node]
        places = [at, *(p for p in places if p != at)]
    nodes = load_node_map(None)
    topics = Topics(cfg.interface, cfg.major)
    serials = (
        [cfg.serial] if cfg.count == 1 else [f"{cfg.serial}-{i + 1}" for i in range(cfg.count)]
    )
    out = []
    for i, serial in enumerate(serials):
        node = layout.nodes[places[(first + i * 7) % len(places)]]
        v = SimVehicle(cfg, serial, nodes, topics, map_id=layout.map_id)
        v.x, v.y = node.x, node.y
        v.last_node = node.id
        v.fail_next = cfg.fail_action
        out.append(v)
    return out


def make_vehicles(cfg: SimConfig) -> list[SimVehicle]:
    if cfg.layout is not None:
        return layout_vehicles(cfg)
    nodes = load_node_map(cfg.map)
    if not nodes.world.on_grid(cfg.position):
        w, h = nodes.world.grid
        raise ConfigError("--position", f"cell {cfg.position} is outside the {w} x {h} grid")
    topics = Topics(cfg.interface, cfg.major)
    serials = (
        [cfg.serial] if cfg.count == 1 else [f"{cfg.serial}-{i + 1}" for i in range(cfg.count)]
    )
    out = []
    for i, serial in enumerate(serials):
        cell = cfg.position
        if cfg.count > 1:
            w, h = nodes.world.grid
            k = (cfg.position[0] + cfg.position[1] * w + i * 7) % (w * h)
            cell = (k % w, k // w)
        v = SimVehicle(cfg, serial, nodes, topics)
        v.x, v.y = nodes.position(cell)
        v.last_node = nodes.node_id(cell)
        v.fail_next = cfg.fail_action
        out.append(v)
    return out


def run_sim(cfg: SimConfig, stop: threading.Event | None = None) -> None:
    """Run the vehicles until ``stop`` is set, SIGTERM or Ctrl-C."""
    stop = stop or threading.Event()
    vehicles = make_vehicles(cfg)
    for v in vehicles:
        v.connect()
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
    t0 = time.monotonic()
    fatal_done = disconnect_done = False
    try:
        while not stop.is_set():
            now = time.monotonic()
            for v in vehicles:
                v.step(now, DT)
            if cfg.fatal_after is not None and not fatal_done and now - t0 >= cfg.fatal_after:
                fatal_done = True
                for v in vehicles:
                    with v.lock:
                        v._fault("fatal", {})
                        v.dirty = True
            if (
                cfg.disconnect_after is not None
                and not disconnect_done
                and now - t0 >= cfg.disconnect_after
            ):
                disconnect_done = True
                for v in vehicles:
                    threading.Thread(
                        target=v._disconnect_for, args=(cfg.reconnect_after,), daemon=True
                    ).start()
            stop.wait(max(0.0, DT - (time.monotonic() - now)))
    except KeyboardInterrupt:
        pass
    finally:
        for v in vehicles:
            v.close()
