"""The shared context of the running service: settings, map, database, clock, write lock, bidder.

One ``Fleet`` lives in each server process. Every state change goes through the handlers
(:mod:`.tasks`, :mod:`.robots`, :mod:`.auctioneer`) inside ``fleet.lock``, so a task is never
changed by two threads at once; the database is the only state that survives a restart.

This module imports no handler: the handlers import it. What the context cannot do itself —
tell a robot something — goes through the :class:`CommandPort` that the composition
(:mod:`.assembly`) installs, so the Task and AMR handlers never import the brokers or the VDA
5050 master.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Protocol

from pydantic import BaseModel
from sqlalchemy import select
from sqlalchemy.exc import DBAPIError, SQLAlchemyError
from sqlalchemy.orm import Session

from fleetbid.contracts.errors import ConfigError
from fleetbid.contracts.world import WorldMap, load_map
from fleetbid.core.bidders import load_bidder
from fleetbid.core.dispatchers import Dispatcher
from fleetbid.service.db.models import ServiceState
from fleetbid.service.db.session import make_engine, make_sessionmaker, upgrade
from fleetbid.service.floorplan import FloorPlan
from fleetbid.service.settings import Settings


@dataclass
class RunConfig:
    """What can change at run time (``PATCH /api/auctioneer``); stored in ``service_state``."""

    lookahead: int
    queue: int
    tick_s: float
    bid_window_s: float
    paused: bool = False


class CommandPort(Protocol):
    """Where :meth:`Fleet.send` delivers a command for one robot (non-blocking, any thread)."""

    def send(self, robot_id: str, msg: BaseModel) -> None: ...


class Unrouted:
    """The command port of a context nobody has wired yet: sending is a programming error."""

    def send(self, robot_id: str, msg: BaseModel) -> None:
        raise RuntimeError(
            f"no command port installed: cannot send {type(msg).__name__} to {robot_id!r}"
        )


def resolve_bidder(settings: Settings) -> tuple[str, Dispatcher]:
    """The server-side bidder of ``settings`` and its name (``ConfigError`` for a bad one)."""
    if settings.policy is not None:
        return f"policy:{settings.policy}", load_bidder(None, settings.policy)
    return settings.dispatcher, load_bidder(settings.dispatcher, None)


class Fleet:
    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.world: WorldMap = load_map(settings.map)
        # the floor: the grid of --map until the composition picks the layout of this start
        # (service/layouts.py: --layout, or the one stored in the database)
        self.plan = FloorPlan(self.world)
        self.step_s = settings.step_s or self.world.cell_size / settings.speed
        self.bidder_name, self.server_bidder = resolve_bidder(settings)
        self.engine = make_engine(settings.db)
        self.sessions = make_sessionmaker(self.engine)
        self.lock = threading.RLock()
        self.epoch = time.time()
        self.started_at = time.time()
        self.db_failed_at = 0.0  # the last database outage seen (service/db_health.py)
        self.run = RunConfig(
            settings.lookahead, settings.queue, settings.tick_s, settings.bid_window_s
        )
        self.commands: CommandPort = Unrouted()
        self.running = False
        self.took_over_at = 0.0  # when this server last took the dispatcher lease (lease.py)
        self.warned: set[tuple[str, str]] = set()  # (what, robot): warnings logged once
        self.transports: dict[str, str] = {}  # robot id -> its transport (robots.transport_of)
        self._tx = threading.local()  # per thread: the outboxes of the open write transactions

    # ------------------------------------------------------------------ life cycle

    def open(self) -> None:
        """Migrate the database and restore the clock and K/N (``ConfigError`` when the
        database cannot be used); the service's threads are started by its composition."""
        try:
            upgrade(self.engine)
        except SQLAlchemyError as exc:
            first = str(exc.orig if isinstance(exc, DBAPIError) else exc).strip().splitlines()
            raise ConfigError(
                "--db", f"cannot use the database ({first[0] if first else exc})"
            ) from None
        with self.session() as s:
            state = {row.key: row.value for row in s.scalars(select(ServiceState))}
            if "epoch" in state:
                self.epoch = float(state["epoch"])
            else:
                s.add(ServiceState(key="epoch", value=repr(self.epoch)))
            for key in ("lookahead", "queue"):
                if key in state:
                    setattr(self.run, key, int(state[key]))
            s.commit()
        self.started_at = time.time()
        self.running = True

    def use_floor(self, plan: FloorPlan) -> None:
        """Dispatch on ``plan`` from now on; on a layout one step is the time for 1 m at the
        fleet's speed (SPEC §10) unless ``--step-s`` says otherwise."""
        self.plan = plan
        if plan.on_layout:
            self.step_s = self.settings.step_s or 1.0 / self.settings.speed

    def save_run_config(self) -> None:
        with self.session() as s:
            for key in ("lookahead", "queue"):
                s.merge(ServiceState(key=key, value=str(getattr(self.run, key))))
            s.commit()

    def send(self, robot_id: str, msg: BaseModel) -> None:
        """Tell one robot something through the installed :class:`CommandPort` (a VDA 5050
        vehicle through the master controller, any other robot over the Command broker;
        non-blocking).

        Inside :meth:`writing` the command waits in the transaction's outbox and goes out only
        after the commit (dropped on a rollback): a robot is never told of an award, a cancel
        or a re-queue that the database does not hold (a server killed during a slow commit
        had robots complete tasks the database still had ``queued``)."""
        outboxes: list[list[tuple[str, BaseModel]]] | None = getattr(self._tx, "outboxes", None)
        if outboxes:
            outboxes[-1].append((robot_id, msg))
        else:
            self.commands.send(robot_id, msg)

    # ------------------------------------------------------------------ helpers

    @contextmanager
    def session(self) -> Iterator[Session]:
        with self.sessions() as s:
            yield s

    @contextmanager
    def writing(self) -> Iterator[Session]:
        """A session under the write lock; commits on success, rolls back on error.

        Commands sent meanwhile (:meth:`send`) are kept in this transaction's outbox and sent,
        in order and still under the lock, once the commit has succeeded; a rollback drops
        them."""
        outboxes: list[list[tuple[str, BaseModel]]] | None = getattr(self._tx, "outboxes", None)
        if outboxes is None:
            outboxes = self._tx.outboxes = []
        with self.lock, self.sessions() as s:
            box: list[tuple[str, BaseModel]] = []
            outboxes.append(box)
            try:
                yield s
                s.commit()
            except BaseException:
                s.rollback()
                raise
            finally:
                outboxes.pop()
            for robot_id, msg in box:
                self.commands.send(robot_id, msg)

    def now(self) -> float:
        return time.time()

    def steps(self, ts: float) -> float:
        """A time as steps of the service clock (steps since the service's epoch)."""
        return (ts - self.epoch) / self.step_s

    def at_step(self, step: float) -> float:
        return self.epoch + step * self.step_s
