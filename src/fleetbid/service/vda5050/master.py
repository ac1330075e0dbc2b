"""The VDA 5050 master controller: MQTT vehicles as robots of the fleet that cannot bid.

The seam to fleet logic is narrow (Open-RMF style): the Task and AMR handlers tell a robot
what to do through :meth:`Fleet.send` (``assign``, ``cancel``, ``pause``, ``resume``,
``error``), and the master reports back through the handlers' own calls —
:func:`robots.register`, :func:`robots.apply_reports`, :func:`tasks.progress`,
:func:`tasks.requeue`. The auctioneer bids for the vehicles with the server-side bidder
(registered with ``bidder="server"``), so they meet the robot agents in one auction.

Threads: paho's network thread only queues what arrives; one worker thread owns all vehicle
state and does all the work (messages, commands, housekeeping every ``TICK_S``).

Policy (``docs/vda5050.md``):

- a vehicle is dispatchable while its ``connection`` is ONLINE, its last ``state`` is younger
  than ``vda5050_state_timeout_s``, its operatingMode is AUTOMATIC and it has no FATAL error;
- when it stops being so, the tasks it holds but has not picked up go back to the queue (and
  their order is cancelled on the vehicle as soon as it can hear it); a task already picked up
  stays with the vehicle, marked for an operator (an ``operator`` event), who finishes it with
  ``POST /api/tasks/{id}/progress`` or cancels it; when the vehicle comes back still carrying
  the order, the order goes on;
- an order the vehicle rejects, or a pick/drop action that FAILS, fails the task.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
import uuid
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from pydantic import BaseModel
from sqlalchemy import select

from fleetbid.contracts import protocol
from fleetbid.contracts.errors import ConfigError
from fleetbid.contracts.mqtt import make_client, parse_mqtt_url
from fleetbid.contracts.vda5050 import models as m
from fleetbid.contracts.vda5050.mapping import (
    NodeMap,
    build_order,
    drop_id,
    load_node_map,
    pick_id,
    task_of_order,
)
from fleetbid.contracts.vda5050.topics import HeaderIds, Topics
from fleetbid.service.db.models import AMR, ASSIGNED, HELD_STATES, OFFLINE, PICKED_UP, REMOVED, Task
from fleetbid.service.settings import secret

if TYPE_CHECKING:
    from fleetbid.service.fleet import Fleet

log = logging.getLogger("fleetbid.service.vda5050")

TICK_S = 0.05
REPORT_EVERY_S = 0.25
CANCEL_GRACE_S = 3.0  # an idle vehicle that never answers a cancelOrder is free after this


@dataclass
class ActiveOrder:
    order_id: str
    task_id: str
    sent_at: float
    accepted: bool = False
    picked: bool = False
    cancelled: bool = False


@dataclass
class Vehicle:
    manufacturer: str
    serial: str
    robot_id: str
    connection: str | None = None
    state: m.State | None = None
    state_at: float = 0.0  # monotonic time of the last state
    available: bool = False  # as the database knows it
    registered: bool = False
    removed: bool = False
    order: ActiveOrder | None = None
    # (actionId, orderId, monotonic time sent) of a cancelOrder the vehicle has not answered
    cancel: tuple[str, str, float] | None = None
    distance: float = 0.0
    last_cell: tuple[float, float] | None = None
    why: str = "never heard"

    @property
    def key(self) -> tuple[str, str]:
        return (self.manufacturer, self.serial)


@dataclass
class Stats:
    received: int = 0
    states: int = 0
    rejected: int = 0
    rejected_by_reason: Counter[str] = field(default_factory=Counter)
    orders_sent: int = 0
    instant_actions_sent: int = 0
    instant_actions_by_type: Counter[str] = field(default_factory=Counter)
    accept_ms: deque[float] = field(default_factory=lambda: deque(maxlen=10000))


def executing(state: m.State) -> bool:
    """The vehicle still works on its order (nodes to go, or actions not finished)."""
    return bool(state.nodeStates) or any(
        a.actionStatus not in m.FINAL_ACTION for a in state.actionStates
    )


class MasterController:
    def __init__(self, fleet: Fleet) -> None:
        st = fleet.settings
        assert st.mqtt is not None
        self.fleet = fleet
        self.host, self.port, tls = parse_mqtt_url(st.mqtt)
        self.tls = tls or st.mqtt_tls
        self.topics = Topics(st.vda5050_interface, st.vda5050_major)
        self.nodes: NodeMap = load_node_map(st.map)
        self.version = st.vda5050_version
        self.allowed: set[tuple[str, str]] | None = None
        if st.vda5050_vehicles:
            self.allowed = set()
            for item in st.vda5050_vehicles.split(","):
                man, sep, ser = item.strip().partition("/")
                if not sep or not man or not ser:
                    raise ConfigError(
                        "--vda5050-vehicles", f"expected MANUFACTURER/SERIAL, got {item!r}"
                    )
                self.allowed.add((man, ser))
        self.header_ids = HeaderIds()
        self.vehicles: dict[tuple[str, str], Vehicle] = {}
        self.by_robot: dict[str, Vehicle] = {}
        self.stats = Stats()
        self.connected = False
        self._inbox: queue.SimpleQueue[tuple[str, Any, Any]] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._client: Any = None
        self._lock = threading.Lock()  # guards by_robot for owns() from other threads
        self._next_report = 0.0
        self._send_times: dict[str, float] = {}

    # ------------------------------------------------------------------ life cycle

    def start(self) -> None:
        st = self.fleet.settings
        client = make_client(
            f"fleetbid-master-{uuid.uuid4().hex[:8]}",
            st.mqtt_user,
            secret(st.mqtt_password),
            self.tls,
            str(st.mqtt_ca) if st.mqtt_ca else None,
        )
        client.on_connect = self._on_connect
        client.on_disconnect = self._on_disconnect
        client.on_message = self._on_message
        try:
            client.connect(self.host, self.port, keepalive=10)
        except (OSError, ValueError) as exc:
            raise ConfigError(
                "--mqtt",
                f"cannot reach the MQTT broker {self.host}:{self.port} ({exc}); "
                "a local Mosquitto: scripts/ensure-mqtt.sh",
            ) from None
        self._client = client
        client.loop_start()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="fleetbid-vda5050", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        if self._client is not None:
            self._client.disconnect()
            self._client.loop_stop()
            self._client = None

    # ------------------------------------------------------------------ fleet side

    def owns(self, robot_id: str) -> bool:
        with self._lock:
            return robot_id in self.by_robot

    def command(self, robot_id: str, msg: BaseModel) -> None:
        """A command of the Task or AMR handler for a vehicle (any thread; non-blocking)."""
        self._inbox.put(("command", robot_id, msg))

    # ------------------------------------------------------------------ MQTT callbacks

    def _on_connect(self, client: Any, _u: Any, _f: Any, reason: Any, _p: Any = None) -> None:
        if getattr(reason, "is_failure", False):
            log.warning("vda5050: broker refused the connection (%s)", reason)
            return
        for kind in ("connection", "factsheet", "state"):
            client.subscribe(self.topics.wildcard(kind), qos=1 if kind != "state" else 0)
        self.connected = True
        self._inbox.put(("connected", None, None))
        log.info("vda5050: connected to mqtt://%s:%d", self.host, self.port)

    def _on_disconnect(self, _c: Any, _u: Any, _f: Any, reason: Any, _p: Any = None) -> None:
        self.connected = False
        log.warning("vda5050: lost the broker (%s); reconnecting", reason)

    def _on_message(self, _c: Any, _u: Any, msg: Any) -> None:
        self._inbox.put(("mqtt", msg.topic, bytes(msg.payload)))

    # ------------------------------------------------------------------ worker

    def _run(self) -> None:
        next_tick = time.monotonic()
        while not self._stop.is_set():
            timeout = max(0.0, next_tick - time.monotonic())
            try:
                kind, a, b = self._inbox.get(timeout=timeout)
                self._handle(kind, a, b)
            except queue.Empty:
                pass
            except Exception:
                log.exception("vda5050: error while handling a message")
                self.stats.rejected_by_reason["handler_error"] += 1
            if time.monotonic() >= next_tick:
                next_tick = time.monotonic() + TICK_S
                try:
                    self._housekeeping()
                except Exception:
                    log.exception("vda5050: housekeeping failed")

    def _handle(self, kind: str, a: Any, b: Any) -> None:
        if kind == "mqtt":
            self._on_mqtt(a, b)
        elif kind == "command":
            self._on_command(a, b)
        elif kind == "connected":
            for v in self.vehicles.values():  # resynchronise after a reconnect
                self._instant(v, "stateRequest")

    def _reject(self, reason: str, detail: str, topic: str) -> None:
        from fleetbid.service.tasks import log_event

        self.stats.rejected += 1
        self.stats.rejected_by_reason[reason] += 1
        log.warning("vda5050: dropped a message on %s (%s: %s)", topic, reason, detail)
        try:
            with self.fleet.writing() as s:
                log_event(
                    s, self.fleet.now(), "broker_rejected", f"vda5050 {reason}: {detail}"[:255]
                )
        except Exception:
            log.exception("vda5050: cannot log a rejected message")

    def _on_mqtt(self, topic: str, payload: bytes) -> None:
        self.stats.received += 1
        where = self.topics.split(topic)
        if where is None:
            self._reject("invalid", "not a VDA 5050 topic", topic)
            return
        manufacturer, serial, kind = where
        if kind == "factsheet":
            return  # stored by nobody yet; accepted
        if kind == "connection" and not payload:
            return  # a cleared retained message
        model = m.TOPIC_MODELS.get(kind)
        if model is None:
            self._reject("invalid", f"unexpected topic {kind}", topic)
            return
        try:
            msg = m.parse(payload, model)
        except m.BadMessage as exc:
            self._reject(exc.reason, exc.detail, topic)
            return
        if msg.manufacturer != manufacturer or msg.serialNumber != serial:
            self._reject(
                "invalid", f"header {msg.manufacturer}/{msg.serialNumber} on {topic}", topic
            )
            return
        if self.allowed is not None and (manufacturer, serial) not in self.allowed:
            self._reject("unknown_vehicle", f"{manufacturer}/{serial} is not configured", topic)
            return
        v = self.vehicles.get((manufacturer, serial))
        if isinstance(msg, m.Connection):
            if v is None:
                v = self._add(manufacturer, serial)
            self._on_connection(v, msg)
        elif isinstance(msg, m.State):
            if v is None:
                self._reject(
                    "unknown_vehicle",
                    f"{manufacturer}/{serial} sent state before connection",
                    topic,
                )
                return
            self._on_state(v, msg)

    def _add(self, manufacturer: str, serial: str) -> Vehicle:
        v = Vehicle(manufacturer, serial, f"{manufacturer}-{serial}"[:64])
        self.vehicles[v.key] = v
        with self._lock:
            self.by_robot[v.robot_id] = v
        return v

    # ------------------------------------------------------------------ vehicle messages

    def _on_connection(self, v: Vehicle, msg: m.Connection) -> None:
        was = v.connection
        v.connection = msg.connectionState
        log.info("vda5050: %s is %s", v.robot_id, msg.connectionState)
        if msg.connectionState == "ONLINE":
            if was != "ONLINE":
                self._instant(v, "stateRequest")
                if v.cancel is not None:
                    self._instant(v, "cancelOrder", action_id=v.cancel[0])
        else:
            self._update_availability(v)

    def _on_state(self, v: Vehicle, st: m.State) -> None:
        from fleetbid.service import tasks

        self.stats.states += 1
        v.state = st
        v.state_at = time.monotonic()
        if v.connection is None:
            v.connection = "ONLINE"
        pos = self._cell_position(st)
        if pos is not None:
            if v.last_cell is not None:
                v.distance += abs(pos[0] - v.last_cell[0]) + abs(pos[1] - v.last_cell[1])
            v.last_cell = pos
        was_free = v.available and v.order is None and v.cancel is None
        self._update_availability(v)
        order = v.order
        fleet = self.fleet
        if order is not None and not order.cancelled:
            if st.orderId == order.order_id:
                if not order.accepted:
                    order.accepted = True
                    sent = self._send_times.pop(order.order_id, None)
                    if sent is not None:
                        self.stats.accept_ms.append((time.perf_counter() - sent) * 1000.0)
                    self._task_event(order.task_id, v, f"vehicle accepted order {order.order_id}")
                states = {a.actionId: a for a in st.actionStates}
                pick = states.get(pick_id(order.order_id))
                drop = states.get(drop_id(order.order_id))
                failed = [a for a in (pick, drop) if a is not None and a.actionStatus == "FAILED"]
                if failed:
                    a = failed[0]
                    why = a.resultDescription or "no description"
                    tasks.progress(
                        fleet, v.robot_id, order.task_id, "failed", f"{a.actionType} failed: {why}"
                    )
                    v.order = None
                    if executing(st):
                        self._cancel_on_vehicle(v, order.order_id)
                else:
                    if pick is not None and pick.actionStatus == "FINISHED" and not order.picked:
                        order.picked = True
                        tasks.progress(fleet, v.robot_id, order.task_id, "picked_up")
                    if drop is not None and drop.actionStatus == "FINISHED":
                        tasks.progress(fleet, v.robot_id, order.task_id, "completed")
                        v.order = None
            rejection = self._rejection(st, order)
            if v.order is not None and rejection is not None:
                self._send_times.pop(order.order_id, None)
                tasks.progress(
                    fleet, v.robot_id, order.task_id, "failed", f"order rejected: {rejection}"
                )
                v.order = None
        if v.cancel is not None:
            self._cancel_progress(v, st)
        if v.order is None and v.cancel is None and executing(st):
            self._adopt_or_cancel(v, st)
        free = v.available and v.order is None and v.cancel is None and not executing(st)
        if free and not was_free:  # just freed or back: its next task now, not at the next poll
            self._dispatch(v)

    def _cancel_progress(self, v: Vehicle, st: m.State) -> None:
        """A cancelOrder is done when the vehicle reports it FINISHED (or FAILED because it
        runs no order); an idle vehicle that never answers is taken as free after a grace."""
        assert v.cancel is not None
        action_id, cancelled, sent = v.cancel
        done = next((a for a in st.actionStates if a.actionId == action_id), None)
        busy = executing(st)
        if done is not None and done.actionStatus == "FINISHED":
            cause, kind = f"vehicle confirmed cancelOrder of {cancelled} (FINISHED)", "task"
        elif done is not None and done.actionStatus == "FAILED":
            if busy:
                cause = f"cancelOrder of {cancelled} FAILED while the order runs: operator needed"
                kind = "operator"
            else:
                cause, kind = f"cancelOrder of {cancelled} not needed: no order runs", "task"
        elif not busy and time.monotonic() - sent > CANCEL_GRACE_S:
            cause, kind = f"no answer to cancelOrder of {cancelled}; the vehicle is idle", "task"
        else:
            return
        v.cancel = None
        if v.order is not None and v.order.order_id == cancelled:
            v.order = None
        task_id = task_of_order(cancelled)
        if task_id is not None:
            self._task_event(task_id, v, cause, kind=kind)

    def _rejection(self, st: m.State, order: ActiveOrder) -> str | None:
        for e in st.errors:
            if e.errorType not in m.REJECTION_ERRORS:
                continue
            refs = {r.referenceKey: r.referenceValue for r in e.errorReferences or []}
            if refs.get("orderId", order.order_id) != order.order_id:
                continue
            if order.accepted and "orderId" not in refs:
                continue
            return f"{e.errorType}: {e.errorDescription or 'no description'}"
        return None

    def _adopt_or_cancel(self, v: Vehicle, st: m.State) -> None:
        """The vehicle runs an order we do not track: adopt it if its task is still the
        vehicle's (a restarted server), else cancel it (a task re-queued meanwhile)."""
        task_id = task_of_order(st.orderId)
        if task_id is not None:
            with self.fleet.session() as s:
                task = s.scalar(select(Task).where(Task.id == task_id))
                if task is not None and task.robot_id == v.robot_id and task.status in HELD_STATES:
                    v.order = ActiveOrder(
                        st.orderId, task_id, time.perf_counter(), True, task.status == PICKED_UP
                    )
                    return
        self._cancel_on_vehicle(v, st.orderId)

    def _cell_position(self, st: m.State) -> tuple[float, float] | None:
        if st.agvPosition is not None and st.agvPosition.positionInitialized:
            return self.nodes.cell_at(st.agvPosition.x, st.agvPosition.y)
        cell = self.nodes.cell(st.lastNodeId)
        return None if cell is None else (float(cell[0]), float(cell[1]))

    def _here(self, v: Vehicle) -> tuple[int, int] | None:
        st = v.state
        if st is None:
            return None
        cell = self.nodes.cell(st.lastNodeId)
        if cell is not None:
            return cell
        if st.agvPosition is not None and st.agvPosition.positionInitialized:
            return self.nodes.nearest_cell(st.agvPosition.x, st.agvPosition.y)
        return None

    # ------------------------------------------------------------------ availability

    def _why_not(self, v: Vehicle) -> str | None:
        if v.removed:
            return "removed by operator"
        if v.connection != "ONLINE":
            return f"connection {v.connection or 'unknown'}"
        st = v.state
        timeout = self.fleet.settings.vda5050_state_timeout_s
        if st is None:
            return "no state yet"
        if time.monotonic() - v.state_at > timeout:
            return f"no state for {timeout:g} s"
        if st.operatingMode != "AUTOMATIC":
            return f"operatingMode {st.operatingMode}"
        fatal = [e for e in st.errors if e.errorLevel == "FATAL"]
        if fatal:
            return f"FATAL error {fatal[0].errorType}"
        if self._here(v) is None:
            return f"position unknown (lastNodeId {st.lastNodeId!r} is not on the map)"
        return None

    def _update_availability(self, v: Vehicle) -> None:
        why = self._why_not(v)
        if why is None and not v.available:
            self._register(v)
        elif why is not None and v.available:
            self._went_away(v, why)
        v.why = why or "dispatchable"

    def _register(self, v: Vehicle) -> None:
        from fleetbid.service import robots

        st = v.state
        assert st is not None
        pos = v.last_cell or self._cell_position(st) or (0.0, 0.0)
        here = self._here(v)
        if here is not None and not self.fleet.world.on_grid((round(pos[0]), round(pos[1]))):
            pos = (float(here[0]), float(here[1]))  # off the map: its nearest cell (issue 8)
        robots.register(
            self.fleet,
            v.robot_id,
            f"{v.manufacturer} {v.serial}",
            self.fleet.settings.vda5050_ability,
            pos,
            min(1.0, max(0.0, st.batteryState.batteryCharge / 100.0)),
            bidder="server",
        )
        v.available = v.registered = True
        log.info("vda5050: %s joined the fleet at %s", v.robot_id, pos)

    def _went_away(self, v: Vehicle, why: str) -> None:
        from fleetbid.service.tasks import held_tasks, log_event, requeue

        v.available = False
        log.warning("vda5050: %s is not dispatchable (%s)", v.robot_id, why)
        fleet = self.fleet
        with fleet.writing() as s:
            robot = s.scalar(select(AMR).where(AMR.id == v.robot_id))
            if robot is None or robot.status == REMOVED:
                return
            now = fleet.now()
            if robot.status != OFFLINE:
                log_event(
                    s,
                    now,
                    "robot",
                    f"vda5050: {why}",
                    robot=v.robot_id,
                    from_status=robot.status,
                    to_status=OFFLINE,
                )
                robot.status = OFFLINE
            for task in held_tasks(s, v.robot_id):
                if task.status == ASSIGNED:
                    requeue(fleet, s, task, now, f"vehicle {v.robot_id} went away ({why})")
                else:
                    log_event(
                        s,
                        now,
                        "operator",
                        f"vehicle {v.robot_id} went away carrying the load ({why}); "
                        "finish or cancel the task",
                        task=task.id,
                        robot=v.robot_id,
                    )

    # ------------------------------------------------------------------ orders

    def _dispatch(self, v: Vehicle) -> None:
        """Send the order for the first task the vehicle holds, if it has no order."""
        from fleetbid.service.tasks import held_tasks

        here = self._here(v)
        if here is None:
            return
        with self.fleet.lock, self.fleet.session() as s:  # the lock: the award has committed
            held = held_tasks(s, v.robot_id)
            task = held[0] if held else None
            if task is None:
                return
            task_id, status = task.id, task.status
            start, end = (task.start_x, task.start_y), (task.end_x, task.end_y)
        order_id = f"{task_id}~{uuid.uuid4().hex[:6]}"
        order = build_order(
            self.nodes,
            header_id=self.header_ids.next(v.manufacturer, v.serial, "order"),
            manufacturer=v.manufacturer,
            serial=v.serial,
            order_id=order_id,
            task_id=task_id,
            here=here,
            start=start,
            end=end,
            picked=status == PICKED_UP,
            version=self.version,
        )
        v.order = ActiveOrder(order_id, task_id, time.perf_counter(), picked=status == PICKED_UP)
        self._send_times[order_id] = time.perf_counter()
        self._publish(v, "order", order, qos=1)
        self.stats.orders_sent += 1

    def _cancel_on_vehicle(self, v: Vehicle, order_id: str) -> None:
        if v.cancel is not None and v.cancel[1] == order_id:
            return
        action_id = f"cancel-{uuid.uuid4().hex[:8]}"
        v.cancel = (action_id, order_id, time.monotonic())
        if v.order is not None and v.order.order_id == order_id:
            v.order.cancelled = True
        self._instant(v, "cancelOrder", action_id=action_id)

    def _instant(self, v: Vehicle, action_type: str, action_id: str | None = None) -> None:
        msg = m.InstantActions(
            headerId=self.header_ids.next(v.manufacturer, v.serial, "instantActions"),
            timestamp=m.timestamp(),
            version=self.version,
            manufacturer=v.manufacturer,
            serialNumber=v.serial,
            actions=[
                m.Action(
                    actionType=action_type,
                    actionId=action_id or f"{action_type}-{uuid.uuid4().hex[:8]}",
                    blockingType="HARD" if action_type == "cancelOrder" else "NONE",
                )
            ],
        )
        self._publish(v, "instantActions", msg, qos=1)
        self.stats.instant_actions_sent += 1
        self.stats.instant_actions_by_type[action_type] += 1

    def _publish(self, v: Vehicle, kind: str, msg: BaseModel, qos: int) -> None:
        if self._client is None:
            return
        self._client.publish(
            self.topics.topic(v.manufacturer, v.serial, kind), m.dump(msg), qos=qos
        )

    # ------------------------------------------------------------------ commands

    def _on_command(self, robot_id: str, msg: BaseModel) -> None:
        v = self.by_robot.get(robot_id)
        if v is None:
            return
        if isinstance(msg, protocol.Assign):
            idle = v.state is None or not executing(v.state)
            if v.available and v.order is None and v.cancel is None and idle:
                self._dispatch(v)
        elif isinstance(msg, protocol.Cancel):
            if v.order is not None and v.order.task_id == msg.task:
                self._cancel_on_vehicle(v, v.order.order_id)
        elif isinstance(msg, protocol.Pause):
            self._instant(v, "startPause")
        elif isinstance(msg, protocol.Resume):
            self._instant(v, "stopPause")
        elif isinstance(msg, protocol.Error) and not msg.reregister:
            v.removed = True
            v.available = False
            if v.order is not None:
                self._cancel_on_vehicle(v, v.order.order_id)

    # ------------------------------------------------------------------ housekeeping

    def _housekeeping(self) -> None:
        from fleetbid.service.robots import Report, apply_reports

        for v in self.vehicles.values():
            if v.available:
                self._update_availability(v)  # state silence
        now = time.monotonic()
        if now < self._next_report:
            return
        self._next_report = now + REPORT_EVERY_S
        reports: dict[str, Report] = {}
        for v in self.vehicles.values():
            if not v.available or v.state is None:
                continue
            st = v.state
            reports[v.robot_id] = Report(
                position=v.last_cell or (0.0, 0.0),
                battery=min(1.0, max(0.0, st.batteryState.batteryCharge / 100.0)),
                status="busy" if v.order is not None else "idle",
                distance=v.distance,
                at=self.fleet.now(),
            )
        apply_reports(self.fleet, reports)
        idle = [
            v
            for v in self.vehicles.values()
            if v.available
            and v.order is None
            and v.cancel is None
            and v.state is not None
            and not executing(v.state)
        ]
        if idle:
            with self.fleet.session() as s:
                holders = set(
                    s.scalars(
                        select(Task.robot_id).where(
                            Task.robot_id.in_([v.robot_id for v in idle]),
                            Task.status.in_(HELD_STATES),
                        )
                    )
                )
            for v in idle:
                if v.robot_id in holders:
                    self._dispatch(v)

    def _task_event(self, task_id: str, v: Vehicle, cause: str, kind: str = "vda5050") -> None:
        from fleetbid.service.tasks import log_event

        with self.fleet.writing() as s:
            log_event(s, self.fleet.now(), kind, cause, task=task_id, robot=v.robot_id)

    # ------------------------------------------------------------------ views

    def health(self) -> dict[str, Any]:
        acc = sorted(self.stats.accept_ms)
        return {
            "broker": f"mqtt://{self.host}:{self.port}",
            "connected": self.connected,
            "interface": self.topics.interface,
            "major": self.topics.major,
            "version": self.version,
            "map_id": self.nodes.map_id,
            "received": self.stats.received,
            "states": self.stats.states,
            "rejected": self.stats.rejected,
            "rejected_by_reason": dict(self.stats.rejected_by_reason),
            "orders_sent": self.stats.orders_sent,
            "instant_actions_sent": self.stats.instant_actions_sent,
            "instant_actions_by_type": dict(self.stats.instant_actions_by_type),
            "accept_ms_median": acc[len(acc) // 2] if acc else None,
        }

    def vehicles_public(self) -> list[dict[str, Any]]:
        out = []
        for v in list(self.vehicles.values()):
            st = v.state
            out.append(
                {
                    "robot": v.robot_id,
                    "manufacturer": v.manufacturer,
                    "serialNumber": v.serial,
                    "connection": v.connection,
                    "dispatchable": v.available,
                    "why": v.why,
                    "operatingMode": st.operatingMode if st else None,
                    "lastNodeId": st.lastNodeId if st else None,
                    "orderId": v.order.order_id if v.order else None,
                    "task": v.order.task_id if v.order else None,
                    "accepted": v.order.accepted if v.order else None,
                    "cancelPending": v.cancel[1] if v.cancel else None,
                    "errors": [e.model_dump(exclude_none=True) for e in st.errors] if st else [],
                }
            )
        return out
