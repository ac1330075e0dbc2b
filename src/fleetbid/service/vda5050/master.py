"""The VDA 5050 master controller: MQTT vehicles as robots of the fleet that cannot bid.

The seam to fleet logic is narrow (Open-RMF style): the Task and AMR handlers tell a robot
what to do through :meth:`Fleet.send` (``assign``, ``cancel``, ``pause``, ``resume``,
``error``), and the master reports back through the handlers' own calls —
:func:`robots.register`, :func:`robots.apply_reports`, :func:`tasks.progress`,
:func:`tasks.requeue`. The auctioneer bids for the vehicles with the server-side bidder
(registered with ``bidder="server"``), so they meet the robot agents in one auction.

Threads: paho's network thread only queues what arrives; one worker thread owns all vehicle
state and does all the work (messages, commands, housekeeping every ``TICK_S``).

The pieces, each used by the worker thread only: :mod:`.vehicles` (what is known of each
vehicle), :mod:`.messages` (``connection`` and ``state`` in), :mod:`.link` (orders and instant
actions out) and :mod:`.fleetside` (joining and leaving the fleet, dispatching, reports). This
module holds the controller that owns them: life cycle, the MQTT callbacks, the worker loop,
the fleet's commands, and the views of ``GET /api/vda5050``.

Policy (``docs/vda5050.md``):

- a vehicle is dispatchable while its ``connection`` is ONLINE, its last ``state`` is younger
  than ``vda5050_state_timeout_s``, its operatingMode is AUTOMATIC and it has no FATAL error;
- when it stops being so, the tasks it holds but has not picked up go back to the queue (and
  their order is cancelled on the vehicle as soon as it can hear it); a task already picked up
  stays with the vehicle, marked for an operator (an ``operator`` event), who finishes it with
  ``POST /api/tasks/{id}/progress`` or cancels it; when the vehicle comes back still carrying
  the order, the order goes on;
- a vehicle whose connection broke (CONNECTIONBROKEN) keeps and fulfils its order (VDA 5050
  6.2): its tasks stay with it until it is back or ``vda5050_lost_after_s`` has passed;
- an order the vehicle rejects (an error that references it), or a pick/drop action that
  FAILS, fails the task; an ``orderUpdateError`` while the order runs rejects an update only; a
  vehicle that rejects ``MAX_REJECTIONS`` orders in a row is held back until it recovers;
- each vehicle is spoken to in the VDA 5050 version of its headers (2.0.0 or 2.1.0), and its
  factsheet (asked for with ``factsheetRequest``) limits the actions it is sent.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
import uuid
from typing import TYPE_CHECKING, Any

from pydantic import BaseModel

from fleetbid.contracts import protocol
from fleetbid.contracts.errors import ConfigError
from fleetbid.contracts.mqtt import make_client, parse_mqtt_url
from fleetbid.contracts.vda5050.mapping import NodeMap, load_node_map
from fleetbid.contracts.vda5050.topics import Topics
from fleetbid.core.floor import Floor
from fleetbid.service.settings import secret
from fleetbid.service.vda5050.fleetside import FleetSide
from fleetbid.service.vda5050.layout_orders import LayoutNodes
from fleetbid.service.vda5050.link import VehicleLink
from fleetbid.service.vda5050.messages import MessageHandler
from fleetbid.service.vda5050.vehicles import (
    CANCEL_GRACE_S,
    REPORT_EVERY_S,
    TICK_S,
    ActiveOrder,
    Registry,
    Stats,
    Throttle,
    Vehicle,
    executing,
)

if TYPE_CHECKING:
    from fleetbid.service.fleet import Fleet

__all__ = [
    "CANCEL_GRACE_S",
    "REPORT_EVERY_S",
    "TICK_S",
    "ActiveOrder",
    "MasterController",
    "Stats",
    "Vehicle",
    "executing",
    "make_client",
]

log = logging.getLogger("fleetbid.service.vda5050")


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
        self.manufacturers: set[str] | None = None
        if st.vda5050_manufacturers:
            self.manufacturers = {x.strip() for x in st.vda5050_manufacturers.split(",")} - {""}
        self.throttle = Throttle(st.vda5050_max_rate)
        self.registry = Registry()
        self.vehicles = self.registry.vehicles
        self.by_robot = self.registry.by_robot
        self.stats = Stats()
        self.link = VehicleLink(self.topics, self.nodes, self.version, self.stats)
        self.side = FleetSide(fleet, self.nodes, self.link)
        self.messages = MessageHandler(
            fleet,
            self.topics,
            self.nodes,
            self.allowed,
            self.manufacturers,
            self.registry,
            self.stats,
            self.link,
            self.side,
        )
        self.connected = False
        self._inbox: queue.SimpleQueue[tuple[str, Any, Any]] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def use_layout(self, floor: Floor) -> None:
        """The service runs on a layout: orders carry its routes, node ids and mapId
        (:mod:`.layout_orders`). Called before :meth:`start`."""
        nodes = LayoutNodes(floor)
        self.nodes = self.link.nodes = self.side.nodes = self.messages.nodes = nodes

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
        self.link.client = client
        client.loop_start()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="fleetbid-vda5050", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        client = self.link.client
        if client is not None:
            client.disconnect()
            client.loop_stop()
            self.link.client = None

    # ------------------------------------------------------------------ fleet side

    def owns(self, robot_id: str) -> bool:
        return self.registry.owns(robot_id)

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
        if not self.throttle.allow(msg.topic):  # a flooding sender: dropped unparsed
            self.stats.throttled += 1
            return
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
                    self.side.housekeeping(self.vehicles)
                except Exception:
                    log.exception("vda5050: housekeeping failed")

    def _handle(self, kind: str, a: Any, b: Any) -> None:
        if kind == "mqtt":
            self.messages.on_mqtt(a, b)
        elif kind == "command":
            self._on_command(a, b)
        elif kind == "connected":
            for v in self.vehicles.values():  # resynchronise after a reconnect
                self.link.instant(v, "stateRequest")

    # ------------------------------------------------------------------ commands

    def _on_command(self, robot_id: str, msg: BaseModel) -> None:
        v = self.by_robot.get(robot_id)
        if v is None:
            return
        if isinstance(msg, protocol.Assign):
            idle = v.state is None or not executing(v.state)
            if v.available and v.order is None and v.cancel is None and idle:
                self.side.dispatch(v)
        elif isinstance(msg, protocol.Cancel):
            if v.order is not None and v.order.task_id == msg.task:
                if v.order.picked:
                    self.side.task_event(
                        msg.task,
                        v,
                        f"task cancelled with its load on vehicle {v.robot_id}: unload it",
                        kind="operator",
                    )
                self.link.cancel_on_vehicle(v, v.order.order_id)
        elif isinstance(msg, protocol.Pause):
            self.link.instant(v, "startPause")
        elif isinstance(msg, protocol.Resume):
            if v.held_back is not None:  # the operator's word: dispatch it again
                log.info("vda5050: %s resumed by the operator (%s)", robot_id, v.held_back)
                v.held_back, v.rejections = None, 0
                self.side.update_availability(v)
            self.link.instant(v, "stopPause")
        elif isinstance(msg, protocol.Error) and not msg.reregister:
            v.removed = True
            v.available = False
            if v.order is not None:
                self.link.cancel_on_vehicle(v, v.order.order_id)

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
            "throttled": self.stats.throttled,
            "stale": self.stats.stale,
            "ignored": self.stats.ignored,
            "instant_actions_skipped": self.stats.instant_actions_skipped,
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
                    "version": v.version,
                    "factsheet": v.factsheet is not None,
                    "orderId": v.order.order_id if v.order else None,
                    "task": v.order.task_id if v.order else None,
                    "accepted": v.order.accepted if v.order else None,
                    "cancelPending": v.cancel[1] if v.cancel else None,
                    "errors": [e.model_dump(exclude_none=True) for e in st.errors] if st else [],
                }
            )
        return out
