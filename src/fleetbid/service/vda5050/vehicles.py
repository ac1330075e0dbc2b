"""The master controller's bookkeeping of vehicles: what it knows of each, and where it is.

All of it belongs to the master's worker thread, except :class:`Registry`'s robot-id index,
which other threads read through :meth:`Registry.owns` (the fleet's command routing).
"""

from __future__ import annotations

import threading
from collections import Counter, deque
from dataclasses import dataclass, field

from fleetbid.contracts.vda5050 import models as m
from fleetbid.contracts.vda5050.mapping import NodeMap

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


class Registry:
    """Every vehicle heard, by (manufacturer, serialNumber) and by its robot id."""

    def __init__(self) -> None:
        self.vehicles: dict[tuple[str, str], Vehicle] = {}
        self.by_robot: dict[str, Vehicle] = {}
        self._lock = threading.Lock()  # guards by_robot for owns() from other threads

    def owns(self, robot_id: str) -> bool:
        with self._lock:
            return robot_id in self.by_robot

    def add(self, manufacturer: str, serial: str) -> Vehicle:
        v = Vehicle(manufacturer, serial, f"{manufacturer}-{serial}"[:64])
        self.vehicles[v.key] = v
        with self._lock:
            self.by_robot[v.robot_id] = v
        return v


def cell_position(nodes: NodeMap, st: m.State) -> tuple[float, float] | None:
    """Where a state puts the vehicle, in (fractional) cells of the map."""
    if st.agvPosition is not None and st.agvPosition.positionInitialized:
        return nodes.cell_at(st.agvPosition.x, st.agvPosition.y)
    cell = nodes.cell(st.lastNodeId)
    return None if cell is None else (float(cell[0]), float(cell[1]))


def here(nodes: NodeMap, v: Vehicle) -> tuple[int, int] | None:
    """The cell an order for the vehicle starts from (``None`` while it is off the map)."""
    st = v.state
    if st is None:
        return None
    cell = nodes.cell(st.lastNodeId)
    if cell is not None:
        return cell
    if st.agvPosition is not None and st.agvPosition.positionInitialized:
        return nodes.nearest_cell(st.agvPosition.x, st.agvPosition.y)
    return None
