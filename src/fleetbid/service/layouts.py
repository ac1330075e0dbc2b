"""The layout the service runs on, kept in the database with its version (SPEC §10, issue 6).

At start (:func:`choose_floor`, inside :meth:`Fleet.open` once the database is migrated):

- ``--layout`` given: the layout is loaded and checked before anything starts (a bad one:
  exit 2 with one line naming the element). Equal to the stored one: that version goes on.
  Otherwise it is stored as the next version, and every open task whose start or end no longer
  exists on it (a station by name, else its node; a task of the grid by its cell on a ``grid:*``
  layout) or whose pair has no route there is **failed**, with a cause naming the vanished
  station or node — never dropped. A task whose station moved to another node follows it.
- no ``--layout``: the stored layout, if the database has one (``--map`` is then refused: the
  database is on a layout); else the grid of ``--map`` exactly as before layouts.

``layout.version`` counts 1, 2, … over the database's life; the newest row is current.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from fleetbid.contracts.errors import ConfigError
from fleetbid.core.layout import UNREACHABLE, Layout, cell_id, load_layout
from fleetbid.core.layout.fleetbid_json import dumps
from fleetbid.service.db.models import AMR, OPEN_STATES, LayoutVersion, Task
from fleetbid.service.fleet import Fleet
from fleetbid.service.floorplan import FloorPlan, read_stored
from fleetbid.service.tasks import fail, log_event

log = logging.getLogger("fleetbid.service")

__all__ = ["choose_floor", "load_requested"]


def load_requested(spec: str) -> Layout:
    """The ``--layout`` layout, checked (``ConfigError`` naming ``--layout`` and the element)."""
    from fleetbid.contracts.world import WorldMap
    from fleetbid.core.layout import LayoutError

    try:
        layout = load_layout(spec)
        FloorPlan(WorldMap(), layout)  # what dispatch needs too: homes that reach the pickups
    except LayoutError as exc:
        raise ConfigError(f"--layout: {exc.field}", exc.reason) from None
    return layout


def loaded_at(fleet: Fleet, version: int | None) -> float | None:
    """When layout ``version`` was stored (``None``: no such version, the grid)."""
    if version is None:
        return None
    with fleet.session() as s:
        return s.scalar(select(LayoutVersion.loaded_at).where(LayoutVersion.version == version))


def current_row(s: Session) -> LayoutVersion | None:
    return s.scalar(select(LayoutVersion).order_by(LayoutVersion.version.desc()).limit(1))


@dataclass
class _End:
    """Where an open task's start or end lies on the new layout (``node`` None: vanished)."""

    node: str | None
    why: str = ""


def _locate(layout: Layout, station: str | None, node: str | None, cell: tuple[int, int]) -> _End:
    if station is not None and station in layout.stations:
        return _End(layout.nodes[layout.stations[station]].id)
    if node is not None:
        if node in layout.index:
            return _End(node)
        what = f"station {station!r} (node {node!r})" if station else f"node {node!r}"
        return _End(None, f"{what} no longer exists")
    # a task of the grid: its station, else its cell on a grid layout
    if station is not None:
        return _End(None, f"station {station!r} does not exist on it")
    if layout.grid is not None and cell_id(*cell) in layout.index:
        return _End(cell_id(*cell))
    return _End(None, f"cell [{cell[0]}, {cell[1]}] of the grid is no node of it")


def _fail_vanished(fleet: Fleet, s: Session, plan: FloorPlan, now: float) -> list[str]:
    """Move every open task onto the new layout, or fail it with the cause; the failed ids."""
    layout = plan.layout
    assert layout is not None and plan.floor is not None
    label = f"layout {layout.map_id!r} version {plan.version}"
    failed: list[str] = []
    tasks = s.scalars(select(Task).where(Task.status.in_(OPEN_STATES)).order_by(Task.seq)).all()
    for task in tasks:
        start = _locate(layout, task.start_station, task.start_node, (task.start_x, task.start_y))
        end = _locate(layout, task.end_station, task.end_node, (task.end_x, task.end_y))
        cause = None
        if start.node is None:
            cause = f"{label}: the start {start.why}"
        elif end.node is None:
            cause = f"{label}: the end {end.why}"
        else:
            a, b = layout.index[start.node], layout.index[end.node]
            if a == b or plan.floor.travel[a, b] >= UNREACHABLE:
                cause = f"{label}: no route leads from {start.node!r} to {end.node!r}"
        if cause is not None:
            fail(fleet, s, task, now, cause)
            failed.append(task.id)
            continue
        assert start.node is not None and end.node is not None
        for prefix, node_id in (("start", start.node), ("end", end.node)):
            node = layout.nodes[layout.index[node_id]]
            setattr(task, f"{prefix}_node", node_id)
            setattr(task, f"{prefix}_x", round(node.x))
            setattr(task, f"{prefix}_y", round(node.y))
    # robots stand where the new layout may have no node: their next report places them
    for robot in s.scalars(select(AMR).where(AMR.node.is_not(None))).all():
        if robot.node not in layout.index:
            robot.node = robot.next_node = None
            robot.progress = None
    return failed


def choose_floor(
    fleet: Fleet, s: Session, requested: Layout | None, may_replace: bool = True
) -> FloorPlan:
    """The floor of this start (see the module); stores a new version and fails the tasks that
    lost their place when ``requested`` differs from the stored layout. Runs inside a write
    transaction ``s`` after :meth:`Fleet.open`. ``may_replace`` False (a server that stands by
    while another dispatches): a layout other than the stored one is refused (``ConfigError``)
    — the dispatching server runs on the stored one."""
    settings = fleet.settings
    row = current_row(s)
    if requested is None:
        if row is None:
            return FloorPlan(fleet.world)
        if settings.map is not None:
            raise ConfigError(
                "--map",
                f"this database runs on layout {row.map_id!r} (version {row.version}); --map "
                "applies only to a database without a layout: use --layout to replace it",
            )
        stored = read_stored(row.data, f"layout version {row.version}")
        return FloorPlan(fleet.world, stored, settings.speed, row.version, row.source)
    source = str(settings.layout)[:255]
    if row is not None and read_stored(row.data, f"layout version {row.version}") == requested:
        return FloorPlan(fleet.world, requested, settings.speed, row.version, row.source)
    if not may_replace:
        runs = f"layout {row.map_id!r} (version {row.version})" if row else "the grid"
        raise ConfigError(
            "--layout",
            f"another server dispatches on this database, on {runs}: a server that stands by "
            "cannot replace the layout; stop that one first, or start this one without --layout",
        )
    version = (s.scalar(select(func.max(LayoutVersion.version))) or 0) + 1
    plan = FloorPlan(fleet.world, requested, settings.speed, version, source)
    now = fleet.now()
    s.add(
        LayoutVersion(
            version=version,
            map_id=requested.map_id[:128],
            source=source,
            data=dumps(requested),
            loaded_at=now,
        )
    )
    failed = _fail_vanished(fleet, s, plan, now)
    before = f"replaces {row.map_id!r} version {row.version}" if row else "first layout"
    log_event(
        s,
        now,
        "layout",
        f"layout {requested.map_id!r} version {version} from {source} ({before}); "
        f"{len(failed)} open task(s) failed",
        detail={"failed": failed[:1000]},
    )
    if failed:
        log.warning(
            "layout %r version %d stored (%s); %d open task(s) failed: their place is gone",
            requested.map_id,
            version,
            before,
            len(failed),
        )
    else:
        log.info("layout %r version %d stored (%s)", requested.map_id, version, before)
    return plan
