"""The master controller's side facing the fleet: vehicles join and leave it, get their tasks.

A vehicle joins (:func:`robots.register`, ``bidder="server"``) when it becomes dispatchable
and leaves (offline; its not-yet-picked tasks re-queued) when it stops being so; while it is
free it gets the order for the first task it holds; every ``REPORT_EVERY_S`` the dispatchable
vehicles' positions are written as the robots' reports. Worker thread only.
"""

from __future__ import annotations

import logging
import time
from typing import TYPE_CHECKING

from sqlalchemy import select

from fleetbid.contracts.vda5050.mapping import NodeMap
from fleetbid.service import robots
from fleetbid.service.db.models import AMR, ASSIGNED, HELD_STATES, OFFLINE, PICKED_UP, REMOVED, Task
from fleetbid.service.robots import Report, apply_reports
from fleetbid.service.tasks import held_tasks, log_event, requeue
from fleetbid.service.vda5050.link import VehicleLink
from fleetbid.service.vda5050.vehicles import (
    REPORT_EVERY_S,
    Vehicle,
    cell_position,
    executing,
    here,
)

if TYPE_CHECKING:
    from fleetbid.service.fleet import Fleet

log = logging.getLogger("fleetbid.service.vda5050")


class FleetSide:
    def __init__(self, fleet: Fleet, nodes: NodeMap, link: VehicleLink) -> None:
        self.fleet = fleet
        self.nodes = nodes
        self.link = link
        self._next_report = 0.0

    # ------------------------------------------------------------------ availability

    def why_not(self, v: Vehicle) -> str | None:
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
        if here(self.nodes, v) is None:
            return f"position unknown (lastNodeId {st.lastNodeId!r} is not on the map)"
        return None

    def update_availability(self, v: Vehicle) -> None:
        why = self.why_not(v)
        if why is None and not v.available:
            self._register(v)
        elif why is not None and v.available:
            self._went_away(v, why)
        v.why = why or "dispatchable"

    def _register(self, v: Vehicle) -> None:
        st = v.state
        assert st is not None
        pos = v.last_cell or cell_position(self.nodes, st) or (0.0, 0.0)
        cell = here(self.nodes, v)
        if cell is not None and not self.fleet.world.on_grid((round(pos[0]), round(pos[1]))):
            pos = (float(cell[0]), float(cell[1]))  # off the map: its nearest cell (issue 8)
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

    def dispatch(self, v: Vehicle) -> None:
        """Send the order for the first task the vehicle holds, if it has no order."""
        cell = here(self.nodes, v)
        if cell is None:
            return
        with self.fleet.lock, self.fleet.session() as s:  # the lock: the award has committed
            held = held_tasks(s, v.robot_id)
            task = held[0] if held else None
            if task is None:
                return
            task_id, status = task.id, task.status
            start, end = (task.start_x, task.start_y), (task.end_x, task.end_y)
        self.link.send_order(v, task_id, cell, start, end, picked=status == PICKED_UP)

    def task_event(self, task_id: str, v: Vehicle, cause: str, kind: str = "vda5050") -> None:
        with self.fleet.writing() as s:
            log_event(s, self.fleet.now(), kind, cause, task=task_id, robot=v.robot_id)

    # ------------------------------------------------------------------ housekeeping

    def housekeeping(self, vehicles: dict[tuple[str, str], Vehicle]) -> None:
        """Every tick: silence ends availability; every ``REPORT_EVERY_S``: the reports, and
        the next order for each free vehicle that holds a task."""
        for v in vehicles.values():
            if v.available:
                self.update_availability(v)  # state silence
        now = time.monotonic()
        if now < self._next_report:
            return
        self._next_report = now + REPORT_EVERY_S
        reports: dict[str, Report] = {}
        for v in vehicles.values():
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
            for v in vehicles.values()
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
                    self.dispatch(v)
