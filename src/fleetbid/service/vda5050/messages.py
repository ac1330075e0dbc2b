"""What vehicles tell the master controller: ``connection`` and ``state`` messages.

A message on a topic that is not VDA 5050, that does not parse, whose header names another
vehicle, or from a vehicle not configured (``--vda5050-vehicles``) is dropped, logged and
counted (``/api/vda5050``). A ``state`` drives the vehicle's order: accepted, picked up,
delivered, failed or rejected (each reported through :func:`tasks.progress`), the answer to a
cancelOrder, and an order the master does not track (adopted or cancelled). Worker thread only.
"""

from __future__ import annotations

import logging
import time
from typing import TYPE_CHECKING

from sqlalchemy import select

from fleetbid.contracts.vda5050 import models as m
from fleetbid.contracts.vda5050.mapping import NodeMap, drop_id, pick_id, task_of_order
from fleetbid.contracts.vda5050.topics import Topics
from fleetbid.service import tasks
from fleetbid.service.db.models import HELD_STATES, PICKED_UP, Task
from fleetbid.service.tasks import log_event
from fleetbid.service.vda5050.fleetside import FleetSide
from fleetbid.service.vda5050.link import VehicleLink
from fleetbid.service.vda5050.vehicles import (
    CANCEL_GRACE_S,
    ActiveOrder,
    Registry,
    Stats,
    Vehicle,
    cell_position,
    executing,
)

if TYPE_CHECKING:
    from fleetbid.service.fleet import Fleet

log = logging.getLogger("fleetbid.service.vda5050")


class MessageHandler:
    def __init__(
        self,
        fleet: Fleet,
        topics: Topics,
        nodes: NodeMap,
        allowed: set[tuple[str, str]] | None,
        registry: Registry,
        stats: Stats,
        link: VehicleLink,
        side: FleetSide,
    ) -> None:
        self.fleet = fleet
        self.topics = topics
        self.nodes = nodes
        self.allowed = allowed
        self.registry = registry
        self.stats = stats
        self.link = link
        self.side = side

    def reject(self, reason: str, detail: str, topic: str) -> None:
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

    def on_mqtt(self, topic: str, payload: bytes) -> None:
        self.stats.received += 1
        where = self.topics.split(topic)
        if where is None:
            self.reject("invalid", "not a VDA 5050 topic", topic)
            return
        manufacturer, serial, kind = where
        if kind == "factsheet":
            return  # stored by nobody yet; accepted
        if kind == "connection" and not payload:
            return  # a cleared retained message
        model = m.TOPIC_MODELS.get(kind)
        if model is None:
            self.reject("invalid", f"unexpected topic {kind}", topic)
            return
        try:
            msg = m.parse(payload, model)
        except m.BadMessage as exc:
            self.reject(exc.reason, exc.detail, topic)
            return
        if msg.manufacturer != manufacturer or msg.serialNumber != serial:
            self.reject(
                "invalid", f"header {msg.manufacturer}/{msg.serialNumber} on {topic}", topic
            )
            return
        if self.allowed is not None and (manufacturer, serial) not in self.allowed:
            self.reject("unknown_vehicle", f"{manufacturer}/{serial} is not configured", topic)
            return
        v = self.registry.vehicles.get((manufacturer, serial))
        if isinstance(msg, m.Connection):
            if v is None:
                v = self.registry.add(manufacturer, serial)
            self._on_connection(v, msg)
        elif isinstance(msg, m.State):
            if v is None:
                self.reject(
                    "unknown_vehicle",
                    f"{manufacturer}/{serial} sent state before connection",
                    topic,
                )
                return
            self._on_state(v, msg)

    # ------------------------------------------------------------------ vehicle messages

    def _on_connection(self, v: Vehicle, msg: m.Connection) -> None:
        was = v.connection
        v.connection = msg.connectionState
        log.info("vda5050: %s is %s", v.robot_id, msg.connectionState)
        if msg.connectionState == "ONLINE":
            if was != "ONLINE":
                self.link.instant(v, "stateRequest")
                if v.cancel is not None:
                    self.link.instant(v, "cancelOrder", action_id=v.cancel[0])
        else:
            self.side.update_availability(v)

    def _on_state(self, v: Vehicle, st: m.State) -> None:
        self.stats.states += 1
        v.state = st
        v.state_at = time.monotonic()
        if v.connection is None:
            v.connection = "ONLINE"
        pos = cell_position(self.nodes, st)
        if pos is not None:
            if v.last_cell is not None:
                v.distance += abs(pos[0] - v.last_cell[0]) + abs(pos[1] - v.last_cell[1])
            v.last_cell = pos
        was_free = v.available and v.order is None and v.cancel is None
        self.side.update_availability(v)
        order = v.order
        fleet = self.fleet
        if order is not None and not order.cancelled:
            if st.orderId == order.order_id:
                if not order.accepted:
                    order.accepted = True
                    sent = self.link.send_times.pop(order.order_id, None)
                    if sent is not None:
                        self.stats.accept_ms.append((time.perf_counter() - sent) * 1000.0)
                    self.side.task_event(
                        order.task_id, v, f"vehicle accepted order {order.order_id}"
                    )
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
                        self.link.cancel_on_vehicle(v, order.order_id)
                else:
                    if pick is not None and pick.actionStatus == "FINISHED" and not order.picked:
                        order.picked = True
                        tasks.progress(fleet, v.robot_id, order.task_id, "picked_up")
                    if drop is not None and drop.actionStatus == "FINISHED":
                        tasks.progress(fleet, v.robot_id, order.task_id, "completed")
                        v.order = None
            rejection = self._rejection(st, order)
            if v.order is not None and rejection is not None:
                self.link.send_times.pop(order.order_id, None)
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
            self.side.dispatch(v)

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
            self.side.task_event(task_id, v, cause, kind=kind)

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
