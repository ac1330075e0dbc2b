"""The master controller's bookkeeping of vehicles: what it knows of each, and where it is.

All of it belongs to the master's worker thread, except :class:`Registry`'s robot-id index,
which other threads read through :meth:`Registry.owns` (the fleet's command routing).
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from datetime import datetime

from fleetbid.contracts.vda5050 import models as m
from fleetbid.contracts.vda5050.mapping import NodeMap

TICK_S = 0.05
REPORT_EVERY_S = 0.25
CANCEL_GRACE_S = 3.0  # an idle vehicle that never answers a cancelOrder is free after this
REJECT_LOG_EVERY_S = 10.0  # a dropped message is logged (and stored) once per reason per this
FACTSHEET_RETRY_S = 1.0  # a factsheetRequest unanswered this long is sent again …
FACTSHEET_TRIES = 4  # … this many times in all (a vehicle may subscribe after its ONLINE)
MAX_REJECTIONS = 3  # orders rejected in a row after which a vehicle is not dispatched
ROBOT_ID_MAX = 64
START_DEVIATION_M = 0.1  # allowedDeviationXY of the nodes of an order


def robot_id_of(manufacturer: str, serial: str) -> str | None:
    """The robot id of a vehicle: ``{manufacturer}-{serialNumber}`` with ``%`` and ``-`` of the
    manufacturer percent-encoded, so the first ``-`` always ends the manufacturer and two
    vehicles never share an id (``a-b``/``c`` → ``a%2Db-c``, ``a``/``b-c`` → ``a-b-c``).
    ``None`` when the id would be longer than ``ROBOT_ID_MAX`` (refused, never truncated)."""
    man = manufacturer.replace("%", "%25").replace("-", "%2D")
    rid = f"{man}-{serial}"
    return rid if len(rid) <= ROBOT_ID_MAX else None


def error_key(e: m.Error) -> tuple[str, str, tuple[tuple[str, str], ...]]:
    refs = tuple(sorted((r.referenceKey, r.referenceValue) for r in e.errorReferences or []))
    return (e.errorType, e.errorDescription or "", refs)


@dataclass
class ActiveOrder:
    order_id: str
    task_id: str
    sent_at: float
    accepted: bool = False
    picked: bool = False
    cancelled: bool = False
    update_id: int = 0  # the orderUpdateId sent; a state must echo it (with the orderId)
    header_id: int = -1  # the order message's headerId (errors may reference it)
    # errors the vehicle already reported when the order was sent: not about this order
    stale: frozenset[tuple[str, str, tuple[tuple[str, str], ...]]] = frozenset()
    drop_unpicked: bool = False  # a drop FINISHED without the pick was reported
    update_errors: set[tuple[str, str, tuple[tuple[str, str], ...]]] = field(default_factory=set)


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
    rejections: int = 0  # orders rejected in a row
    held_back: str | None = None  # why it is out of dispatch until it recovers / an operator
    broken_since: float | None = None  # monotonic time its connection broke (order kept)
    version: str = m.VERSION  # the VDA 5050 version it speaks (from its headers)
    factsheet: m.Factsheet | None = None
    factsheet_asked: tuple[int, float] = (0, 0.0)  # (requests sent, monotonic time of the last)
    foreign: str | None = None  # an order of another master it was last seen running
    # headerId and time of the last state used: an older one (a re-delivery) changes nothing
    last_header: int = -1
    last_stamp: datetime | None = None

    @property
    def key(self) -> tuple[str, str]:
        return (self.manufacturer, self.serial)


@dataclass
class Stats:
    received: int = 0
    states: int = 0
    rejected: int = 0
    ignored: int = 0  # messages of vehicles of manufacturers not managed
    stale: int = 0  # states older than the last one used (re-delivered): ignored
    throttled: int = 0  # dropped unparsed: the sender exceeded its message rate
    rejected_by_reason: Counter[str] = field(default_factory=Counter)
    orders_sent: int = 0
    instant_actions_sent: int = 0
    instant_actions_skipped: int = 0  # not sent: the factsheet does not list them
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

    def add(self, manufacturer: str, serial: str, robot_id: str) -> Vehicle:
        v = Vehicle(manufacturer, serial, robot_id)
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


def start_of(nodes: NodeMap, v: Vehicle) -> tuple[tuple[int, int], float] | None:
    """The node an order for the vehicle starts on, and its allowedDeviationXY: the vehicle's
    last node while it stands there; between nodes (a cancelled order, a manual move) the node
    nearest its position, with a deviation range that takes the vehicle in, so the first node is
    trivially reachable (6.6.3.1). ``None`` while the vehicle is off the map."""
    cell = here(nodes, v)
    st = v.state
    if cell is None or st is None:
        return None
    pos = st.agvPosition
    if pos is None or not pos.positionInitialized:
        return cell, START_DEVIATION_M
    nx, ny = nodes.position(cell)
    if math.hypot(pos.x - nx, pos.y - ny) <= START_DEVIATION_M:
        return cell, START_DEVIATION_M
    cell = nodes.nearest_cell(pos.x, pos.y)
    nx, ny = nodes.position(cell)
    reach = math.hypot(pos.x - nx, pos.y - ny)
    return cell, max(START_DEVIATION_M, math.ceil((reach + 0.05) * 100) / 100)


class Throttle:
    """A token bucket per sender (``manufacturer/serialNumber`` of the topic): ``rate``
    messages/s, bursts of ``rate``; a sender over it has its messages dropped before they are
    parsed or queued, so a flood of one sender never delays the others. Used by paho's network
    thread only. ``rate`` 0: off."""

    MAX_SENDERS = 10000

    def __init__(self, rate: float) -> None:
        self.rate = rate
        self._buckets: dict[str, tuple[float, float]] = {}  # sender → (tokens, monotonic)

    def allow(self, topic: str) -> bool:
        if self.rate <= 0:
            return True
        parts = topic.split("/", 4)
        sender = "/".join(parts[2:4])
        now = time.monotonic()
        tokens, at = self._buckets.get(sender, (self.rate, now))
        tokens = min(self.rate, tokens + (now - at) * self.rate)
        if len(self._buckets) >= self.MAX_SENDERS and sender not in self._buckets:
            self._buckets.clear()  # many senders: start over rather than grow without bound
        if tokens < 1.0:
            self._buckets[sender] = (tokens, now)
            return False
        self._buckets[sender] = (tokens - 1.0, now)
        return True


def stamp(text: str) -> datetime | None:
    try:
        return datetime.fromisoformat(text)
    except ValueError:
        return None


def is_stale(v: Vehicle, st: m.State) -> bool:
    """A state older than the last one used: a lower or equal headerId and no newer timestamp
    (a vehicle that restarts counts headerIds from 0 again, at a later time)."""
    if st.headerId > v.last_header:
        return False
    at = stamp(st.timestamp)
    if at is None or v.last_stamp is None:
        return True
    try:
        return at <= v.last_stamp
    except TypeError:  # one naive, one aware
        return True
