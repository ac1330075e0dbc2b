"""AMR Handler: the robot registry (SPEC §9).

Robots register (id, name, ability, position) over the Command broker or the REST API and
report position, status and battery periodically. Heartbeats are buffered and written in one
batch (:func:`flush_heartbeats`), so a thousand robots cost one transaction per flush. A robot
silent for longer than the heartbeat timeout is marked offline and the tasks it holds but has
not picked up go back to the queue (:func:`sweep_offline`).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import cast

from pydantic import BaseModel
from sqlalchemy import Table, bindparam, select, update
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
    REMOVED,
    Task,
)
from fleetbid.service.errors import Invalid, NotFound
from fleetbid.service.fleet import Fleet
from fleetbid.service.schemas import RobotCreate, RobotPublic, RobotState
from fleetbid.service.tasks import fail, held_tasks, iso, log_event, requeue, task_info

RECONNECT_S = BACKOFF_MAX_S  # the robot agent's longest ZeroMQ reconnect interval


@dataclass
class Report:
    position: tuple[float, float]
    battery: float
    status: str
    distance: float
    at: float
    tasks: list[str] | None = None  # the task ids the robot says it holds (None: not said)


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
    return RobotPublic(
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
    off the grid overflowed the auction's int64 arrays and stopped every round: issue 8)."""
    x, y = position
    if not (math.isfinite(x) and math.isfinite(y) and fleet.world.on_grid((round(x), round(y)))):
        w, h = fleet.world.grid
        raise Invalid(field, f"position [{x}, {y}] is not on the {w} x {h} grid")


def register(
    fleet: Fleet,
    robot_id: str,
    name: str,
    ability: int,
    position: tuple[float, float],
    battery: float,
    bidder: str,
) -> tuple[RobotPublic, list[protocol.TaskInfo], bool]:
    """Add a robot, or bring a known one back (same agent index); ``(robot, held, paused)``."""
    check_position(fleet, position)
    with fleet.writing() as s:
        now = fleet.now()
        robot = s.scalar(select(AMR).where(AMR.id == robot_id))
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
            )
            s.add(robot)
            s.flush()
            log_event(s, now, "robot", "registered", robot=robot_id, to_status=IDLE)
        else:
            old = robot.status
            robot.name = name or robot.name
            robot.ability = ability
            robot.x, robot.y = position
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
        return _public(s, robot), held, robot.paused


def register_rest(fleet: Fleet, body: RobotCreate) -> RobotPublic:
    robot, _, _ = register(
        fleet, body.id, body.name, body.ability, body.position, body.battery, bidder="server"
    )
    return robot


def report_rest(fleet: Fleet, robot_id: str, body: RobotState) -> RobotPublic:
    """A robot that talks REST reports its state (counts as a heartbeat)."""
    check_position(fleet, body.position)
    with fleet.session() as s:
        _get(s, robot_id)
    apply_reports(
        fleet,
        {robot_id: Report(body.position, body.battery, body.status, body.distance, fleet.now())},
    )
    return get_robot(fleet, robot_id)


def apply_reports(fleet: Fleet, reports: dict[str, Report]) -> dict[str, list[str]]:
    """Write a batch of reports; returns each reporting robot's held task ids (in order)."""
    if not reports:
        return {}
    held: dict[str, list[str]] = {r: [] for r in reports}
    with fleet.writing() as s:
        rows = s.execute(
            select(AMR.id, AMR.status, AMR.paused).where(AMR.id.in_(list(reports)))
        ).all()
        known = {r.id: (r.status, r.paused) for r in rows}
        params = []
        revived = []
        for rid, rep in reports.items():
            if rid not in known or known[rid][0] == REMOVED:
                continue
            status, paused = known[rid]
            new = PAUSED if paused else (BUSY if rep.status == "busy" else IDLE)
            if status == OFFLINE:
                revived.append(rid)
            params.append(
                {
                    "rid": rid,
                    "b_x": rep.position[0],
                    "b_y": rep.position[1],
                    "b_battery": rep.battery,
                    "b_distance": rep.distance,
                    "b_status": new,
                    "b_last_seen": rep.at,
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
    long (issue 8: robots were dropped, their tasks given to others while they drove them)."""
    now = fleet.now()
    timeout = fleet.settings.heartbeat_timeout_s
    cutoff = now - timeout
    if max(fleet.started_at, fleet.db_failed_at) > cutoff:
        return []
    silent = select(AMR).where(AMR.last_seen < cutoff, AMR.status.notin_((OFFLINE, REMOVED)))
    if now - fleet.started_at < timeout + RECONNECT_S:
        silent = silent.where(AMR.last_seen >= fleet.started_at)
    gone: list[str] = []
    with fleet.writing() as s:
        robots = s.scalars(silent).all()
        for robot in robots:
            log_event(
                s,
                now,
                "robot",
                f"silent for {now - robot.last_seen:.1f} s",
                robot=robot.id,
                from_status=robot.status,
                to_status=OFFLINE,
            )
            robot.status = OFFLINE
            for task in held_tasks(s, robot.id):
                if task.status == ASSIGNED:
                    requeue(fleet, s, task, now, f"robot {robot.id} offline before pickup")
            gone.append(robot.id)
    return gone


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
