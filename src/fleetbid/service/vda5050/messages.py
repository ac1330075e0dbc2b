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
    MAX_REJECTIONS,
    REJECT_LOG_EVERY_S,
    ActiveOrder,
    Registry,
    Stats,
    Vehicle,
    cell_position,
    error_key,
    executing,
    is_stale,
    robot_id_of,
    stamp,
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
        manufacturers: set[str] | None,
        registry: Registry,
        stats: Stats,
        link: VehicleLink,
        side: FleetSide,
    ) -> None:
        self.fleet = fleet
        self.topics = topics
        self.nodes = nodes
        self.allowed = allowed
        self.manufacturers = manufacturers
        self._reject_log: dict[str, tuple[float, int]] = {}  # reason → (last logged, since)
        self.registry = registry
        self.stats = stats
        self.link = link
        self.side = side

    def reject(self, reason: str, detail: str, topic: str) -> None:
        """Count a dropped message; log it and store a ``broker_rejected`` event at most once
        per reason every ``REJECT_LOG_EVERY_S`` (with the number dropped since), so a flood of
        junk costs a counter increment per message and never a database write."""
        self.stats.rejected += 1
        self.stats.rejected_by_reason[reason] += 1
        now = time.monotonic()
        last, unlogged = self._reject_log.get(reason, (-REJECT_LOG_EVERY_S, 0))
        if now - last < REJECT_LOG_EVERY_S:
            self._reject_log[reason] = (last, unlogged + 1)
            return
        self._reject_log[reason] = (now, 0)
        more = f" (+{unlogged} more since the last report)" if unlogged else ""
        log.warning("vda5050: dropped a message on %s (%s: %s)%s", topic, reason, detail, more)
        try:
            with self.fleet.writing() as s:
                log_event(
                    s,
                    self.fleet.now(),
                    "broker_rejected",
                    f"vda5050 {reason}: {detail}{more}"[:255],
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
        if kind == "connection" and not payload:
            return  # a cleared retained message
        if self.allowed is not None and (manufacturer, serial) not in self.allowed:
            self.reject("unknown_vehicle", f"{manufacturer}/{serial} is not configured", topic)
            return
        if self.manufacturers is not None and manufacturer not in self.manufacturers:
            self.stats.ignored += 1  # another master's vehicle: not ours to judge
            return
        v = self.registry.vehicles.get((manufacturer, serial))
        if v is None and kind != "connection":  # cheap: no parsing for a vehicle never heard
            self.reject(
                "unknown_vehicle", f"{manufacturer}/{serial} sent {kind} before connection", topic
            )
            return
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
        if v is None:
            rid = robot_id_of(manufacturer, serial)
            if rid is None:
                self.reject(
                    "invalid", f"robot id of {manufacturer}/{serial} is over 64 characters", topic
                )
                return
            v = self.registry.add(manufacturer, serial, rid)
        v.version = m.negotiate(msg.version)
        if isinstance(msg, m.Connection):
            self._on_connection(v, msg)
        elif isinstance(msg, m.State):
            self._on_state(v, msg)
        elif isinstance(msg, m.Factsheet):
            v.factsheet = msg
            self.side.factsheet_changed(v)

    # ------------------------------------------------------------------ vehicle messages

    def _on_connection(self, v: Vehicle, msg: m.Connection) -> None:
        was = v.connection
        if msg.connectionState != was:
            v.last_header, v.last_stamp = -1, None  # a new session counts headerIds anew
        v.connection = msg.connectionState
        log.info("vda5050: %s is %s", v.robot_id, msg.connectionState)
        if msg.connectionState == "ONLINE":
            if was != "ONLINE":
                v.broken_since = None
                if v.held_back is not None:
                    log.info("vda5050: %s reconnected; dispatchable again", v.robot_id)
                    v.held_back, v.rejections = None, 0
                self.link.instant(v, "stateRequest")
                if v.factsheet is None:
                    v.factsheet_asked = (0, 0.0)
                    self.side.ask_factsheet(v)
                if v.cancel is not None:
                    self.link.instant(v, "cancelOrder", action_id=v.cancel[0])
        else:
            if msg.connectionState == "CONNECTIONBROKEN" and v.broken_since is None:
                v.broken_since = time.monotonic()  # it keeps its order (6.2); lost later
            self.side.update_availability(v)

    def _on_state(self, v: Vehicle, st: m.State) -> None:
        self.stats.states += 1
        if is_stale(v, st):
            self.stats.stale += 1
            return
        v.last_header, v.last_stamp = st.headerId, stamp(st.timestamp)
        if (
            v.held_back is not None
            and v.state is not None
            and (st.lastNodeId != v.state.lastNodeId or st.operatingMode != "AUTOMATIC")
        ):  # moved, or taken in hand: it may take orders again
            log.info("vda5050: %s recovered (%s)", v.robot_id, v.held_back)
            v.held_back, v.rejections = None, 0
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
        if order is not None and not order.cancelled:
            self._follow(v, st, order)
        if v.cancel is not None:
            self._cancel_progress(v, st)
        if v.order is None and v.cancel is None and executing(st):
            self._adopt_or_cancel(v, st)
        free = v.available and v.order is None and v.cancel is None and not executing(st)
        if free and not was_free:  # just freed or back: its next task now, not at the next poll
            self.side.dispatch(v)

    def _follow(self, v: Vehicle, st: m.State, order: ActiveOrder) -> None:
        """One state against the order the vehicle should run: accepted (orderId and
        orderUpdateId echoed), pick, drop, failures, rejection, or the order gone."""
        fleet = self.fleet
        ours = st.orderId == order.order_id
        if ours and st.orderUpdateId == order.update_id:
            if not order.accepted:
                order.accepted = True
                v.rejections = 0
                sent = self.link.send_times.pop(order.order_id, None)
                if sent is not None:
                    self.stats.accept_ms.append((time.perf_counter() - sent) * 1000.0)
                self.side.task_event(order.task_id, v, f"vehicle accepted order {order.order_id}")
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
                return
            if pick is not None and pick.actionStatus == "FINISHED" and not order.picked:
                order.picked = True
                tasks.progress(fleet, v.robot_id, order.task_id, "picked_up")
            if drop is not None and drop.actionStatus == "FINISHED":
                if order.picked:
                    tasks.progress(fleet, v.robot_id, order.task_id, "completed")
                    v.order = None
                    return
                if not order.drop_unpicked:
                    order.drop_unpicked = True
                    self.side.task_event(
                        order.task_id,
                        v,
                        f"vehicle reports drop FINISHED but the pick never ran "
                        f"(order {order.order_id}): not completed; operator needed",
                        kind="operator",
                    )
        elif order.accepted and not ours:
            v.order = None
            if not st.orderId:  # rebooted: it runs no order; the task is issued again
                self.side.task_event(
                    order.task_id,
                    v,
                    f"vehicle dropped order {order.order_id} (it runs no order); the task is "
                    "given to it again",
                )
                return
            # it runs another order: it is lost to this one (not picked up → the queue)
            self.side.release(v, f"it runs order {st.orderId} instead of {order.order_id}")
            return
        rejection = self._rejection(v, st, order)
        if v.order is not None and rejection is not None:
            self.link.send_times.pop(order.order_id, None)
            tasks.progress(
                fleet, v.robot_id, order.task_id, "failed", f"order rejected: {rejection}"
            )
            v.order = None
            v.rejections += 1
            if v.rejections >= MAX_REJECTIONS:
                v.held_back = (
                    f"rejected {v.rejections} orders in a row (last: {rejection}); "
                    "dispatchable again when it moves, reconnects or is resumed"
                )
                self.side.task_event(order.task_id, v, v.held_back, kind="operator")
                self.side.update_availability(v)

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

    def _rejection(self, v: Vehicle, st: m.State, order: ActiveOrder) -> str | None:
        """The error by which the vehicle rejects ``order``, matched by its references
        (orderId; headerId and topic of the order message, 6.6.4.1); an error the vehicle
        already reported when the order was sent is about an earlier message. An
        ``orderUpdateError`` while the vehicle runs the order rejects an update only: the
        vehicle goes on with the order (6.6.4.3)."""
        for e in st.errors:
            if e.errorType not in m.REJECTION_ERRORS:
                continue
            key = error_key(e)
            if key in order.stale:
                continue
            refs = dict(key[2])
            if "orderId" in refs:
                if refs["orderId"] != order.order_id:
                    continue
            elif "headerId" in refs:
                if refs.get("topic", "order") != "order" or refs["headerId"] != str(
                    order.header_id
                ):
                    continue
            elif refs.get("topic", "order") != "order" or order.accepted:
                continue
            what = f"{e.errorType}: {e.errorDescription or 'no description'}"
            if e.errorType == "orderUpdateError" and st.orderId == order.order_id:
                if key not in order.update_errors:
                    order.update_errors.add(key)
                    self.side.task_event(
                        order.task_id, v, f"vehicle rejected an update of the order ({what})"
                    )
                continue
            return what
        return None

    def _adopt_or_cancel(self, v: Vehicle, st: m.State) -> None:
        """The vehicle runs an order we do not track: adopt it if its task is still the
        vehicle's (a restarted server), cancel it if it is one of our tasks held elsewhere or
        ended (re-queued meanwhile); an order that is not one of our tasks belongs to another
        master and is never cancelled (the vehicle is busy until it ends it)."""
        task_id = task_of_order(st.orderId)
        task = None
        if task_id is not None:
            with self.fleet.session() as s:
                task = s.scalar(select(Task).where(Task.id == task_id))
                if task is not None and task.robot_id == v.robot_id and task.status in HELD_STATES:
                    v.order = ActiveOrder(
                        st.orderId, task_id, time.perf_counter(), True, task.status == PICKED_UP
                    )
                    log.info("vda5050: %s: adopted order %s", v.robot_id, st.orderId)
                    return
        if task is None:
            if v.foreign != st.orderId:
                v.foreign = st.orderId
                log.warning(
                    "vda5050: %s runs order %r that is none of ours; left alone",
                    v.robot_id,
                    st.orderId,
                )
            return
        log.info(
            "vda5050: %s runs order %s of a task no longer its: cancelling", v.robot_id, st.orderId
        )
        self.link.cancel_on_vehicle(v, st.orderId)
