"""The master controller's side facing the fleet: vehicles join and leave it, get their tasks.

A vehicle joins (:func:`robots.register`, ``bidder="server"``) when it becomes dispatchable
and leaves (offline; its not-yet-picked tasks re-queued) when it stops being so; while it is
free it gets the order for the first task it holds; every ``REPORT_EVERY_S`` the dispatchable
vehicles' positions are written as the robots' reports. Worker thread only.
"""

from __future__ import annotations

import logging
import math
import time
from typing import TYPE_CHECKING

from sqlalchemy import select
from sqlalchemy.orm import Session

from fleetbid.contracts.errors import ConfigError
from fleetbid.contracts.vda5050.mapping import NodeMap
from fleetbid.service import robots
from fleetbid.service.db.models import (
    AMR,
    HELD_STATES,
    PICKED_UP,
    REMOVED,
    VDA5050,
    Task,
)
from fleetbid.service.robots import Report, apply_reports
from fleetbid.service.tasks import held_tasks, log_event
from fleetbid.service.vda5050.layout_orders import LayoutNodes, place_vehicle
from fleetbid.service.vda5050.link import VehicleLink
from fleetbid.service.vda5050.vehicles import (
    FACTSHEET_RETRY_S,
    FACTSHEET_TRIES,
    REPORT_EVERY_S,
    Vehicle,
    cell_position,
    executing,
    here,
    start_of,
)

if TYPE_CHECKING:
    from fleetbid.service.fleet import Fleet

log = logging.getLogger("fleetbid.service.vda5050")


def parse_ability_by_load(text: str | None) -> list[tuple[float, int]]:
    """``KG:LEVEL,…`` as ``[(kg, level), …]``; :class:`ConfigError` when malformed."""
    out: list[tuple[float, int]] = []
    for item in (text or "").split(","):
        if not item.strip():
            continue
        kg, sep, level = item.partition(":")
        try:
            pair = (float(kg), int(level))
        except ValueError:
            pair = (-1.0, -1)
        if not sep or pair[0] < 0 or not 0 <= pair[1] <= 2:
            raise ConfigError(
                "--vda5050-ability-by-load", f"expected KG:LEVEL (level 0-2), got {item!r}"
            )
        out.append(pair)
    return out


class FleetSide:
    def __init__(self, fleet: Fleet, nodes: NodeMap, link: VehicleLink) -> None:
        self.fleet = fleet
        self.nodes = nodes
        self.link = link
        self._next_report = 0.0
        self.by_load = parse_ability_by_load(fleet.settings.vda5050_ability_by_load)

    def ability(self, v: Vehicle) -> int:
        """The vehicle's ability: from its factsheet's ``maxLoadMass`` by
        ``vda5050_ability_by_load`` (the highest level whose mass it carries), else
        ``vda5050_ability``."""
        default = self.fleet.settings.vda5050_ability
        spec = v.factsheet.typeSpecification if v.factsheet is not None else None
        mass = spec.get("maxLoadMass") if isinstance(spec, dict) else None
        if not self.by_load or not isinstance(mass, int | float) or isinstance(mass, bool):
            return default
        levels = [level for kg, level in self.by_load if mass >= kg]
        return max(levels) if levels else default

    def speed(self, v: Vehicle) -> float | None:
        """The vehicle's speed [m/s]: its factsheet's ``physicalParameters.speedMax`` (a
        positive finite number), else None (the fleet's speed)."""
        phys = v.factsheet.physicalParameters if v.factsheet is not None else None
        top = phys.speedMax if phys is not None else None
        if not isinstance(top, int | float) or isinstance(top, bool):
            return None
        return float(top) if math.isfinite(top) and 0 < top <= 100 else None

    def ask_factsheet(self, v: Vehicle) -> None:
        """``factsheetRequest``, again every ``FACTSHEET_RETRY_S`` while unanswered, up to
        ``FACTSHEET_TRIES`` times (a vehicle may subscribe to instantActions only after it
        announced itself ONLINE, and lose the first request)."""
        tries, at = v.factsheet_asked
        now = time.monotonic()
        if v.factsheet is not None or tries >= FACTSHEET_TRIES or now - at < FACTSHEET_RETRY_S:
            return
        if v.connection != "ONLINE":
            return
        v.factsheet_asked = (tries + 1, now)
        self.link.instant(v, "factsheetRequest")

    def factsheet_changed(self, v: Vehicle) -> None:
        """A new factsheet: availability (the actions it lists) and, joined, its ability and
        speed."""
        if v.available:
            self._register(v)  # the same robot, its ability and speed from the factsheet
        self.update_availability(v)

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
        if v.held_back is not None:
            return v.held_back
        listed = v.factsheet.actions() if v.factsheet is not None else None
        if listed is not None and not {"pick", "drop"} <= listed:
            return "its factsheet lists no pick and drop actions"
        return None

    def update_availability(self, v: Vehicle) -> None:
        why = self.why_not(v)
        if why is None and not v.available:
            self._register(v)
            if not v.available:
                why = v.held_back or "not registered"
        elif why is not None and v.available:
            self._went_away(v, why)
        v.why = why or "dispatchable"

    def _register(self, v: Vehicle) -> None:
        st = v.state
        assert st is not None
        pos = v.last_cell or cell_position(self.nodes, st) or (0.0, 0.0)
        cell = here(self.nodes, v)
        if isinstance(self.nodes, LayoutNodes):  # metres; off the floor: its nearest node
            if cell is not None and not self.fleet.plan.on_floor(*pos):
                pos = (float(cell[0]), float(cell[1]))
        elif cell is not None and not self.fleet.world.on_grid((round(pos[0]), round(pos[1]))):
            pos = (float(cell[0]), float(cell[1]))  # off the map: its nearest cell (issue 8)
        try:
            robots.register(
                self.fleet,
                v.robot_id,
                f"{v.manufacturer} {v.serial}",
                self.ability(v),
                pos,
                min(1.0, max(0.0, st.batteryState.batteryCharge / 100.0)),
                bidder="server",
                transport=VDA5050,
                speed=self.speed(v),
            )
        except robots.RobotIdTaken as exc:  # a ZeroMQ robot has the id: never taken over
            log.warning("vda5050: %s/%s refused: %s", v.manufacturer, v.serial, exc)
            v.held_back = f"robot id {v.robot_id} belongs to a {exc.owner} robot"
            v.why = v.held_back
            return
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
            robots.mark_offline(s, robot, now, f"vda5050: {why}")  # the fleet's one offline path
            if v.broken_since is not None and self.fleet.settings.vda5050_lost_after_s > 0:
                # a vehicle whose connection broke keeps and fulfils its order (6.2): its
                # tasks stay with it until it is back or declared lost (housekeeping)
                lost = self.fleet.settings.vda5050_lost_after_s
                for task in held_tasks(s, v.robot_id):
                    log_event(
                        s,
                        now,
                        "vda5050",
                        f"vehicle {v.robot_id}: {why}; it keeps the task, lost after {lost:g} s",
                        task=task.id,
                        robot=v.robot_id,
                    )
                return
            v.broken_since = None
            self._release(s, v, why, now)

    def _release(self, s: Session, v: Vehicle, why: str, now: float) -> None:
        """The vehicle's tasks leave it: not picked up → the queue; picked up → an operator
        (the fleet's one offline path, :func:`robots.release_held`)."""
        robots.release_held(
            self.fleet,
            s,
            v.robot_id,
            now,
            requeue_cause=f"vehicle {v.robot_id} went away ({why})",
            alert=f"vehicle {v.robot_id} went away carrying the load ({why}); "
            "finish or cancel the task",
        )

    def release(self, v: Vehicle, why: str) -> None:
        """The vehicle's tasks leave it (it runs another order than the one it was sent)."""
        log.warning("vda5050: %s: %s", v.robot_id, why)
        with self.fleet.writing() as s:
            self._release(s, v, why, self.fleet.now())

    def declare_lost(self, v: Vehicle) -> None:
        """A vehicle silent since its connection broke, ``vda5050_lost_after_s`` ago."""
        v.broken_since = None
        lost = self.fleet.settings.vda5050_lost_after_s
        why = f"lost: connection broken for {lost:g} s"
        log.warning("vda5050: %s is %s", v.robot_id, why)
        with self.fleet.writing() as s:
            self._release(s, v, why, self.fleet.now())

    # ------------------------------------------------------------------ orders

    def dispatch(self, v: Vehicle) -> None:
        """Send the order for the first task the vehicle holds, if it has no order."""
        start_at = start_of(self.nodes, v)
        if start_at is None or v.held_back is not None:
            return
        cell, deviation = start_at
        with self.fleet.lock, self.fleet.session() as s:  # the lock: the award has committed
            held = held_tasks(s, v.robot_id)
            task = held[0] if held else None
            if task is None:
                return
            task_id, status = task.id, task.status
            start, end = (task.start_x, task.start_y), (task.end_x, task.end_y)
            if isinstance(self.nodes, LayoutNodes):  # the nodes' coordinates, the master's cells
                here_at = (
                    self.nodes.cell(task.start_node or ""),
                    self.nodes.cell(task.end_node or ""),
                )
                if here_at[0] is None or here_at[1] is None:
                    return  # not on this layout: the layout change fails it
                start, end = here_at  # type: ignore[assignment]
        self.link.send_order(
            v, task_id, cell, start, end, picked=status == PICKED_UP, deviation=deviation
        )

    def task_event(self, task_id: str, v: Vehicle, cause: str, kind: str = "vda5050") -> None:
        with self.fleet.writing() as s:
            log_event(s, self.fleet.now(), kind, cause, task=task_id, robot=v.robot_id)

    # ------------------------------------------------------------------ housekeeping

    def housekeeping(self, vehicles: dict[tuple[str, str], Vehicle]) -> None:
        """Every tick: silence ends availability; every ``REPORT_EVERY_S``: the reports, and
        the next order for each free vehicle that holds a task."""
        now = time.monotonic()
        lost = self.fleet.settings.vda5050_lost_after_s
        for v in vehicles.values():
            if v.factsheet is None and 0 < v.factsheet_asked[0] < FACTSHEET_TRIES:
                self.ask_factsheet(v)
            if v.available:
                self.update_availability(v)  # state silence
            elif v.broken_since is not None and lost > 0 and now - v.broken_since > lost:
                self.declare_lost(v)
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
            if isinstance(self.nodes, LayoutNodes):  # on a layout: its last node, and where to
                reports[v.robot_id] = place_vehicle(self.nodes, st, reports[v.robot_id])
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
