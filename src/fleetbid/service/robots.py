"""AMR Handler: the robot registry (SPEC §9).

Robots register (id, name, ability, position) over the Command broker or the REST API and
report position, status and battery periodically. Heartbeats are buffered and written in one
batch (:func:`flush_heartbeats`), so a thousand robots cost one transaction per flush. A robot
silent for longer than the heartbeat timeout is marked offline and the tasks it holds but has
not picked up go back to the queue (:func:`sweep_offline`, through :func:`take_offline`, which
the VDA 5050 master uses too); a load it carries stays with it, and an operator alert is raised
when it has been silent for ``load_loss_timeout_s`` (:func:`alert_lost_loads`).

A robot id belongs to one transport (``amr.transport``: the robot agent over ZeroMQ and REST
robots, or a VDA 5050 vehicle): :func:`claim_robot_id` refuses it to the other, and commands are
routed by it. A robot that registers again with a lower ability gives back the tasks it holds
and can no longer do; its odometer never runs backwards.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import cast

from pydantic import BaseModel
from sqlalchemy import Table, bindparam, exists, select, update
from sqlalchemy.orm import Session

from fleetbid.contracts import protocol
from fleetbid.contracts.protocol import BACKOFF_MAX_S
from fleetbid.service.db.models import (
    AMR,
    ASSIGNED,
    BUSY,
    HELD_STATES,
    IDLE,
    OFFLINE,
    PAUSED,
    PICKED_UP,
    REMOVED,
    TRANSPORTS,
    VDA5050,
    ZMQ,
    Event,
    Task,
)
from fleetbid.service.errors import Conflict, Invalid, NotFound
from fleetbid.service.fleet import Fleet
from fleetbid.service.schemas import RobotCreate, RobotPublic, RobotState
from fleetbid.service.tasks import fail, held_tasks, iso, log_event, requeue, task_info

log = logging.getLogger("fleetbid.service.robots")

RECONNECT_S = BACKOFF_MAX_S  # the robot agent's longest ZeroMQ reconnect interval
ALERT = "operator"  # the event kind of an operator alert: a person has to act on a task
_TRANSPORT_NAMES = {ZMQ: "ZeroMQ or REST robot", VDA5050: "VDA 5050 vehicle"}


@dataclass
class Report:
    position: tuple[float, float]
    battery: float
    status: str
    distance: float
    at: float
    tasks: list[str] | None = None  # the task ids the robot says it holds (None: not said)
    # on a layout: the node it stands at or last left, the node it drives to, the share of
    # that edge behind it (:func:`place_report` fills them in)
    node: str | None = None
    next_node: str | None = None
    progress: float | None = None


class HeartbeatBuffer:
    """The newest report of each robot since the last flush (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._reports: dict[str, Report] = {}

    def put(self, robot: str, report: Report) -> None:
        with self._lock:
            self._reports[robot] = report

    def take(self) -> dict[str, Report]:
        with self._lock:
            out, self._reports = self._reports, {}
        return out


def _public(s: Session, robot: AMR) -> RobotPublic:
    edge = None
    if robot.node is not None and robot.next_node is not None:
        edge = (robot.node, robot.next_node)
    return RobotPublic(
        node=robot.node,
        edge=edge,
        progress=robot.progress,
        speed=robot.speed,
        id=robot.id,
        name=robot.name,
        ability=robot.ability,
        position=(robot.x, robot.y),
        cell=(round(robot.x), round(robot.y)),
        battery=robot.battery,
        distance=robot.distance,
        status=robot.status,
        bidder=robot.bidder,
        paused=robot.paused,
        held=[t.id for t in held_tasks(s, robot.id)],
        registered=iso(robot.registered_at),  # type: ignore[arg-type]
        last_seen=iso(robot.last_seen),  # type: ignore[arg-type]
    )


def _get(s: Session, robot_id: str) -> AMR:
    robot = s.scalar(select(AMR).where(AMR.id == robot_id))
    if robot is None:
        raise NotFound(f"no robot {robot_id!r}")
    return robot


def list_robots(fleet: Fleet, include_removed: bool = False) -> list[RobotPublic]:
    with fleet.session() as s:
        q = select(AMR).order_by(AMR.seq)
        if not include_removed:
            q = q.where(AMR.status != REMOVED)
        return [_public(s, r) for r in s.scalars(q)]


def get_robot(fleet: Fleet, robot_id: str) -> RobotPublic:
    with fleet.session() as s:
        return _public(s, _get(s, robot_id))


def check_position(fleet: Fleet, position: tuple[float, float], field: str = "position") -> None:
    """``Invalid`` unless the position is finite and its cell on the map's grid (a robot far
    off the grid overflowed the auction's int64 arrays and stopped every round: issue 8); on a
    layout, within a metre of the nodes' bounding box."""
    x, y = position
    plan = fleet.plan
    if plan.on_layout and math.isfinite(x) and math.isfinite(y):
        if not plan.on_floor(x, y):
            raise Invalid(field, f"position [{x}, {y}] is off layout {plan.map_id!r}")
        return
    if not (math.isfinite(x) and math.isfinite(y) and fleet.world.on_grid((round(x), round(y)))):
        w, h = fleet.world.grid
        raise Invalid(field, f"position [{x}, {y}] is not on the {w} x {h} grid")


def place_report(fleet: Fleet, rep: Report, field: str = "node") -> Report:
    """A report placed on the layout: its nodes checked (``Invalid`` naming ``field`` for an
    unknown one), a robot that names none standing at the node nearest its position. On the
    grid the report as it is, without nodes."""
    plan = fleet.plan
    if not plan.on_layout:
        rep.node = rep.next_node = None
        rep.progress = None
        return rep
    for name, node in ((field, rep.node), (f"next_{field}", rep.next_node)):
        if node is not None and plan.index(node) is None:
            raise Invalid(name, f"no node {node!r} on layout {plan.map_id!r}")
    if rep.node is None:
        assert plan.layout is not None
        rep.node = plan.layout.nodes[plan.nearest(*rep.position)].id
        rep.next_node = None
    if rep.next_node is None:
        rep.progress = None
    elif rep.progress is None:
        rep.progress = 0.0
    return rep


class RobotIdTaken(Conflict):
    """A robot id that a robot of another transport owns (HTTP 409)."""

    def __init__(self, robot_id: str, owner: str, wanted: str) -> None:
        super().__init__(
            f"robot id {robot_id!r} belongs to a {_TRANSPORT_NAMES.get(owner, owner)}; "
            f"a {_TRANSPORT_NAMES.get(wanted, wanted)} cannot register under it (choose another "
            "id, or remove the other robot first)"
        )
        self.robot_id = robot_id
        self.owner = owner
        self.wanted = wanted


def claim_robot_id(s: Session, robot_id: str, transport: str) -> AMR | None:
    """The stored robot ``robot_id`` that a robot of ``transport`` (``ZMQ`` or ``VDA5050``)
    registers as: ``None`` for a new id (the caller adds it with this transport), the row when
    the id is this transport's. :class:`RobotIdTaken` when a robot of the other transport owns
    it; a removed robot's id may be taken over (its row then changes transport). Call it inside
    the registering transaction, under the write lock."""
    if transport not in TRANSPORTS:
        raise ValueError(f"unknown transport {transport!r} (known: {', '.join(TRANSPORTS)})")
    robot = s.scalar(select(AMR).where(AMR.id == robot_id))
    if robot is None or robot.transport == transport:
        return robot
    if robot.status != REMOVED:
        raise RobotIdTaken(robot_id, robot.transport, transport)
    robot.transport = transport
    return robot


def transport_of(fleet: Fleet, robot_id: str) -> str | None:
    """The transport that owns ``robot_id`` (``None``: no such robot); cached, the cache kept
    by :func:`register`."""
    transport = fleet.transports.get(robot_id)
    if transport is None:
        with fleet.session() as s:
            transport = s.scalar(select(AMR.transport).where(AMR.id == robot_id))
        if transport is not None:
            fleet.transports[robot_id] = transport
    return transport


def _lower_ability(fleet: Fleet, s: Session, robot: AMR, ability: int, now: float) -> None:
    """A robot registers again with a lower ability: what it holds and can no longer do goes
    back to the queue (it is told to drop it); a load it already carries stays with it, with
    an operator alert."""
    log_event(s, now, "robot", f"ability lowered from {robot.ability} to {ability}", robot=robot.id)
    for task in held_tasks(s, robot.id):
        if task.ability <= ability:
            continue
        why = f"robot {robot.id} registered again with ability {ability} < {task.ability}"
        if task.status == ASSIGNED:
            requeue(fleet, s, task, now, why)
        else:
            log_event(
                s, now, ALERT, f"{why} while carrying the load; finish or cancel the task",
                task=task.id, robot=robot.id,
            )  # fmt: skip


def register(
    fleet: Fleet,
    robot_id: str,
    name: str,
    ability: int,
    position: tuple[float, float],
    battery: float,
    bidder: str,
    transport: str = ZMQ,
    node: str | None = None,
    speed: float | None = None,
) -> tuple[RobotPublic, list[protocol.TaskInfo], bool]:
    """Add a robot, or bring a known one back (same agent index); ``(robot, held, paused)``.
    On a layout it stands at ``node`` (default: the node nearest its position); ``speed`` [m/s]
    is its own (None: the fleet's speed).

    :class:`RobotIdTaken` when the id belongs to a robot of another ``transport``."""
    check_position(fleet, position)
    where = place_report(fleet, Report(position, battery, IDLE, 0.0, 0.0, node=node))
    with fleet.writing() as s:
        now = fleet.now()
        robot = claim_robot_id(s, robot_id, transport)
        if robot is None:
            robot = AMR(
                id=robot_id,
                name=name or robot_id,
                ability=ability,
                x=position[0],
                y=position[1],
                battery=battery,
                distance=0.0,
                status=IDLE,
                bidder=bidder,
                paused=False,
                registered_at=now,
                last_seen=now,
                transport=transport,
                node=where.node,
                speed=speed,
            )
            s.add(robot)
            s.flush()
            log_event(s, now, "robot", "registered", robot=robot_id, to_status=IDLE)
        else:
            old = robot.status
            if ability < robot.ability:
                _lower_ability(fleet, s, robot, ability, now)
            robot.name = name or robot.name
            robot.ability = ability
            robot.speed = speed
            robot.x, robot.y = position
            robot.node, robot.next_node, robot.progress = where.node, None, None
            robot.battery = battery
            robot.bidder = bidder
            robot.last_seen = now
            if old in (OFFLINE, REMOVED):
                robot.status = PAUSED if robot.paused else IDLE
                if old == REMOVED:
                    robot.registered_at = now
            log_event(
                s,
                now,
                "robot",
                "registered again",
                robot=robot_id,
                from_status=old,
                to_status=robot.status,
            )
        held = [task_info(fleet, t) for t in held_tasks(s, robot_id)]
        out = _public(s, robot), held, robot.paused
    fleet.transports[robot_id] = transport
    return out


def register_rest(fleet: Fleet, body: RobotCreate) -> RobotPublic:
    robot, _, _ = register(
        fleet,
        body.id,
        body.name,
        body.ability,
        body.position,
        body.battery,
        bidder="server",
        node=body.node,
        speed=body.speed,
    )
    return robot


def report_rest(fleet: Fleet, robot_id: str, body: RobotState) -> RobotPublic:
    """A robot that talks REST reports its state (counts as a heartbeat)."""
    check_position(fleet, body.position)
    report = Report(
        body.position,
        body.battery,
        body.status,
        body.distance,
        fleet.now(),
        node=body.node,
        next_node=body.next_node,
        progress=body.progress,
    )
    place_report(fleet, report)
    with fleet.session() as s:
        _get(s, robot_id)
    apply_reports(fleet, {robot_id: report})
    return get_robot(fleet, robot_id)


def _odometer(fleet: Fleet, robot_id: str, stored: float, reported: float) -> float:
    """The odometer never runs backwards (a restarted agent counts from 0 again): a smaller
    report keeps the stored value, with one warning per robot and server run."""
    if reported >= stored or not math.isfinite(reported):
        return reported if math.isfinite(reported) else stored
    if ("odometer", robot_id) not in fleet.warned:
        fleet.warned.add(("odometer", robot_id))
        log.warning(
            "robot %s reported odometer %.2f below the stored %.2f cells: kept %.2f "
            "(the odometer never decreases; logged once)",
            robot_id, reported, stored, stored,
        )  # fmt: skip
    return stored


def apply_reports(fleet: Fleet, reports: dict[str, Report]) -> dict[str, list[str]]:
    """Write a batch of reports; returns each reporting robot's held task ids (in order)."""
    if not reports:
        return {}
    held: dict[str, list[str]] = {r: [] for r in reports}
    with fleet.writing() as s:
        rows = s.execute(
            select(AMR.id, AMR.status, AMR.paused, AMR.distance).where(AMR.id.in_(list(reports)))
        ).all()
        known = {r.id: (r.status, r.paused) for r in rows}
        odometer = {r.id: r.distance for r in rows}
        params = []
        revived = []
        for rid, rep in reports.items():
            if rid not in known or known[rid][0] == REMOVED:
                continue
            status, paused = known[rid]
            new = PAUSED if paused else (BUSY if rep.status == "busy" else IDLE)
            if status == OFFLINE:
                revived.append(rid)
            distance = _odometer(fleet, rid, odometer[rid], rep.distance)
            params.append(
                {
                    "rid": rid,
                    "b_x": rep.position[0],
                    "b_y": rep.position[1],
                    "b_battery": rep.battery,
                    "b_distance": distance,
                    "b_status": new,
                    "b_last_seen": rep.at,
                    "b_node": rep.node,
                    "b_next_node": rep.next_node,
                    "b_progress": rep.progress,
                }
            )
        if params:
            table = cast(Table, AMR.__table__)
            s.execute(
                update(table)
                .where(table.c.id == bindparam("rid"))
                .values(
                    x=bindparam("b_x"),
                    y=bindparam("b_y"),
                    battery=bindparam("b_battery"),
                    distance=bindparam("b_distance"),
                    status=bindparam("b_status"),
                    last_seen=bindparam("b_last_seen"),
                    node=bindparam("b_node"),
                    next_node=bindparam("b_next_node"),
                    progress=bindparam("b_progress"),
                ),
                params,
            )
        now = fleet.now()
        for rid in revived:
            log_event(
                s, now, "robot", "heard again", robot=rid, from_status=OFFLINE, to_status=IDLE
            )
        for row in s.execute(
            select(Task.id, Task.robot_id)
            .where(Task.robot_id.in_(list(reports)), Task.status.in_(HELD_STATES))
            .order_by(Task.hold_order, Task.seq)
        ):
            held[str(row.robot_id)].append(row.id)
    return {rid: ids for rid, ids in held.items() if rid in known and known[rid][0] != REMOVED}


def flush_heartbeats(
    fleet: Fleet, buffer: HeartbeatBuffer, send: Callable[[str, BaseModel], None]
) -> None:
    """Write buffered heartbeats; robots whose task list differs from the server's get a sync.

    The heartbeats came over the Command broker, so the answers go back there: ``send`` is
    the brokers' own (not :meth:`Fleet.send`, which would route a VDA 5050 vehicle's id to
    the master)."""
    reports = buffer.take()
    held = apply_reports(fleet, reports)
    for rid in reports.keys() - held.keys():
        send(rid, protocol.Error(reason="unknown robot: register", reregister=True))
    stale = [
        rid
        for rid, ids in held.items()
        if reports[rid].tasks is not None and reports[rid].tasks != ids
    ]
    if not stale:
        return
    with fleet.lock, fleet.session() as s:
        for rid in stale:
            robot = s.scalar(select(AMR).where(AMR.id == rid))
            tasks = [task_info(fleet, t) for t in held_tasks(s, rid)]
            send(rid, protocol.Sync(tasks=tasks, paused=bool(robot and robot.paused)))


def sweep_offline(fleet: Fleet) -> list[str]:
    """Mark robots silent past the timeout offline and re-queue what they have not picked up.

    Silence counts from the newer of the last report, the server's start and the last database
    outage, so a restarted server (or one whose database was away, when reports could not be
    stored) does not drop robots that have had no chance to report yet. A robot not heard since
    a restart gets :data:`RECONNECT_S` more: its ZeroMQ socket retries with back-off up to that
    long (issue 8: robots were dropped, their tasks given to others while they drove them). Taking
    the dispatcher lease over from another server (:mod:`.lease`) counts as a restart."""
    now = fleet.now()
    timeout = fleet.settings.heartbeat_timeout_s
    cutoff = now - timeout
    began = max(fleet.started_at, fleet.took_over_at)  # a take-over counts as a restart
    if max(began, fleet.db_failed_at) > cutoff:
        return []
    silent = select(AMR).where(AMR.last_seen < cutoff, AMR.status.notin_((OFFLINE, REMOVED)))
    if now - began < timeout + RECONNECT_S:
        silent = silent.where(AMR.last_seen >= began)
    gone: list[str] = []
    with fleet.writing() as s:
        robots = s.scalars(silent).all()
        for robot in robots:
            take_offline(
                fleet,
                s,
                robot,
                now,
                event=f"silent for {now - robot.last_seen:.1f} s",
                requeue_cause=f"robot {robot.id} offline before pickup",
            )
            gone.append(robot.id)
    return gone


def take_offline(
    fleet: Fleet,
    s: Session,
    robot: AMR,
    now: float,
    *,
    event: str,
    requeue_cause: str,
    alert: str | None = None,
) -> list[str]:
    """A robot is lost to the fleet (silent past the heartbeat timeout, a VDA 5050 vehicle
    that stopped being dispatchable): mark it offline (an event with cause ``event``) and
    :func:`release_held`. Returns the ids of the tasks it carries."""
    mark_offline(s, robot, now, event)
    return release_held(fleet, s, robot.id, now, requeue_cause=requeue_cause, alert=alert)


def mark_offline(s: Session, robot: AMR, now: float, event: str) -> None:
    """The robot is offline (an event with cause ``event``), unless it is already (or removed)."""
    if robot.status not in (OFFLINE, REMOVED):
        log_event(
            s, now, "robot", event, robot=robot.id, from_status=robot.status, to_status=OFFLINE
        )
        robot.status = OFFLINE


def release_held(
    fleet: Fleet,
    s: Session,
    robot_id: str,
    now: float,
    *,
    requeue_cause: str,
    alert: str | None = None,
) -> list[str]:
    """What an offline robot holds but has not picked up goes back to the queue
    (``requeue_cause``; the robot is told to drop it). A load it carries stays with it (it may
    come back and deliver it): with ``alert`` an operator alert on the task now, else
    :func:`alert_lost_loads` raises one after ``load_loss_timeout_s`` of silence. Returns the
    carried tasks' ids. The one path of both transports (``sweep_offline``, the VDA 5050
    master's vehicles that go away)."""
    carried: list[str] = []
    for task in held_tasks(s, robot_id):
        if task.status == ASSIGNED:
            requeue(fleet, s, task, now, requeue_cause)
        else:
            carried.append(task.id)
            if alert is not None:
                log_event(s, now, ALERT, alert, task=task.id, robot=robot_id)
    return carried


def alert_lost_loads(fleet: Fleet) -> list[str]:
    """An operator alert (an ``operator`` event on the task) for each load carried by a robot
    that has been offline and silent for ``load_loss_timeout_s``: without it a robot killed
    while carrying left its task ``picked_up`` forever, unseen. One alert per task and absence
    (none when one was raised since the robot was last heard). Returns the alerted tasks."""
    now = fleet.now()
    cutoff = now - fleet.settings.load_loss_timeout_s
    already = exists().where(
        Event.task_id == Task.id, Event.kind == ALERT, Event.at >= AMR.last_seen
    )
    lost = (
        select(Task.id, AMR.id.label("robot"), AMR.last_seen)
        .join(AMR, AMR.id == Task.robot_id)
        .where(Task.status == PICKED_UP, AMR.status == OFFLINE, AMR.last_seen < cutoff, ~already)
    )
    with fleet.session() as s:
        if not s.execute(lost.limit(1)).first():
            return []
    out: list[str] = []
    with fleet.writing() as s:
        for row in s.execute(lost).all():
            silent = now - row.last_seen
            cause = (
                f"robot {row.robot} lost while carrying the load: silent for {silent:.0f} s; "
                "finish or cancel the task"
            )
            log_event(s, now, ALERT, cause, task=row.id, robot=row.robot)
            log.warning("operator alert: task %s: %s", row.id, cause)
            out.append(row.id)
    return out


def remove(fleet: Fleet, robot_id: str) -> RobotPublic:
    """Remove a robot at run time: queued-for-it tasks go back, carried ones fail."""
    with fleet.writing() as s:
        robot = _get(s, robot_id)
        now = fleet.now()
        for task in held_tasks(s, robot_id):
            if task.status == ASSIGNED:
                requeue(fleet, s, task, now, f"robot {robot_id} removed")
            else:
                fail(fleet, s, task, now, f"robot {robot_id} removed while carrying the load")
        log_event(
            s, now, "robot", "removed", robot=robot_id, from_status=robot.status, to_status=REMOVED
        )
        robot.status = REMOVED
        s.flush()
        out = _public(s, robot)
    fleet.send(robot_id, protocol.Error(reason="removed by operator", reregister=False))
    return out


def set_paused(fleet: Fleet, robot_id: str, paused: bool) -> RobotPublic:
    """Pause (stop and take no new tasks) or resume a robot."""
    with fleet.writing() as s:
        robot = _get(s, robot_id)
        robot.paused = paused
        now = fleet.now()
        if robot.status not in (OFFLINE, REMOVED):
            old = robot.status
            robot.status = PAUSED if paused else IDLE
            log_event(
                s,
                now,
                "robot",
                "paused" if paused else "resumed",
                robot=robot_id,
                from_status=old,
                to_status=robot.status,
            )
        s.flush()
        out = _public(s, robot)
    fleet.send(robot_id, protocol.Pause() if paused else protocol.Resume())
    return out


def online_count(fleet: Fleet) -> int:
    with fleet.session() as s:
        rows: Sequence[str] = s.scalars(
            select(AMR.id).where(AMR.status.notin_((OFFLINE, REMOVED)))
        ).all()
        return len(rows)
