"""What the master controller sends to vehicles over MQTT: orders and instant actions.

Used by the master's worker thread only; :attr:`VehicleLink.client` is the paho client while
the master runs (``None`` before start and after stop: nothing is sent then).
"""

from __future__ import annotations

import time
import uuid
from typing import Any

from pydantic import BaseModel

from fleetbid.contracts.vda5050 import models as m
from fleetbid.contracts.vda5050.mapping import NodeMap, build_order
from fleetbid.contracts.vda5050.topics import HeaderIds, Topics
from fleetbid.service.vda5050.layout_orders import LayoutNodes, build_layout_order
from fleetbid.service.vda5050.vehicles import (
    START_DEVIATION_M,
    ActiveOrder,
    Stats,
    Vehicle,
    error_key,
)

# Instant actions every vehicle must know (VDA 5050 2.0, 6.8.1), sent whatever its factsheet
MANDATORY = frozenset({"cancelOrder", "stateRequest"})


class VehicleLink:
    def __init__(self, topics: Topics, nodes: NodeMap, version: str, stats: Stats) -> None:
        self.topics = topics
        self.nodes = nodes
        self.version = version
        self.stats = stats
        self.header_ids = HeaderIds()
        self.client: Any = None
        # orderId → perf_counter time it was sent, until the vehicle accepts it (accept_ms)
        self.send_times: dict[str, float] = {}

    def send_order(
        self,
        v: Vehicle,
        task_id: str,
        here: tuple[int, int],
        start: tuple[int, int],
        end: tuple[int, int],
        picked: bool,
        deviation: float = START_DEVIATION_M,
    ) -> None:
        """Send the vehicle the order for one task and make it the vehicle's active order.

        ``deviation``: the first node's allowedDeviationXY, wide enough that the vehicle is in
        its deviation range (trivially reachable, 6.6.3.1) when it stands between nodes."""
        order_id = f"{task_id}~{uuid.uuid4().hex[:6]}"
        header_id = self.header_ids.next(v.manufacturer, v.serial, "order")
        nodes = self.nodes
        common: dict[str, Any] = {
            "header_id": header_id,
            "manufacturer": v.manufacturer,
            "serial": v.serial,
            "order_id": order_id,
            "task_id": task_id,
            "picked": picked,
            "version": v.version,
            "start_deviation": deviation,
        }
        if isinstance(nodes, LayoutNodes):  # the real route, the layout's node ids and mapId
            ids = (nodes.node_id(here), nodes.node_id(start), nodes.node_id(end))
            order = build_layout_order(nodes, here=ids[0], start=ids[1], end=ids[2], **common)
        else:
            order = build_order(nodes, here=here, start=start, end=end, **common)
        stale = frozenset(error_key(e) for e in v.state.errors) if v.state else frozenset()
        v.order = ActiveOrder(
            order_id,
            task_id,
            time.perf_counter(),
            picked=picked,
            header_id=header_id,
            stale=stale,
        )
        self.send_times[order_id] = time.perf_counter()
        self.publish(v, "order", order, qos=0)  # order: QoS 0 (6.2)
        self.stats.orders_sent += 1

    def cancel_on_vehicle(self, v: Vehicle, order_id: str) -> None:
        if v.cancel is not None and v.cancel[1] == order_id:
            return
        action_id = f"cancel-{uuid.uuid4().hex[:8]}"
        v.cancel = (action_id, order_id, time.monotonic())
        if v.order is not None and v.order.order_id == order_id:
            v.order.cancelled = True
        self.instant(v, "cancelOrder", action_id=action_id)

    def instant(self, v: Vehicle, action_type: str, action_id: str | None = None) -> bool:
        """Send one instant action; ``False`` (nothing sent) when the vehicle's factsheet
        lists its actions and this one is not among them (cancelOrder and stateRequest, which
        every vehicle must know, are always sent)."""
        listed = v.factsheet.actions() if v.factsheet is not None else None
        if listed is not None and action_type not in listed and action_type not in MANDATORY:
            self.stats.instant_actions_skipped += 1
            return False
        msg = m.InstantActions(
            headerId=self.header_ids.next(v.manufacturer, v.serial, "instantActions"),
            timestamp=m.timestamp(),
            version=v.version,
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
        self.publish(v, "instantActions", msg, qos=1)
        self.stats.instant_actions_sent += 1
        self.stats.instant_actions_by_type[action_type] += 1
        return True

    def publish(self, v: Vehicle, kind: str, msg: BaseModel, qos: int) -> None:
        if self.client is None:
            return
        self.client.publish(self.topics.topic(v.manufacturer, v.serial, kind), m.dump(msg), qos=qos)
