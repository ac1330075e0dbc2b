"""The composition of the fleet service: the one place that builds its components and wires them.

A :class:`FleetService` is the shared :class:`~fleetbid.service.fleet.Fleet` context plus the
components that act on it — the :class:`~.auth.Authenticator`, the ZeroMQ
:class:`~.brokers.Brokers`, the :class:`~.auctioneer.Auctioneer` and, with ``--mqtt``, the VDA
5050 :class:`~.vda5050.master.MasterController` — and their life cycle. Each component gets
what it needs as constructor arguments (the brokers hand bids to the auctioneer, the
auctioneer publishes on the brokers); the context's command port is a :class:`CommandRouter`
over the brokers and the master, routing by the transport stored on each robot. The
single-instance :class:`~.lease.Lease` decides whether this server dispatches (see
:mod:`.lease`). The handlers below see only the context, so they import
neither one another's owners nor this module; the REST API and the app sit above it.
"""

from __future__ import annotations

import logging
import time

from pydantic import BaseModel

from fleetbid.contracts.errors import ConfigError
from fleetbid.service.auctioneer import Auctioneer
from fleetbid.service.audit import AuditLog
from fleetbid.service.auth import Authenticator
from fleetbid.service.brokers import BindError, Brokers
from fleetbid.service.db.models import VDA5050, ZMQ
from fleetbid.service.fleet import Fleet
from fleetbid.service.layouts import choose_floor, load_requested
from fleetbid.service.lease import Lease
from fleetbid.service.robots import transport_of
from fleetbid.service.settings import Settings
from fleetbid.service.vda5050.master import MasterController

log = logging.getLogger("fleetbid.service")


class CommandRouter:
    """The fleet's command port, by the transport stored on the robot (``amr.transport``): a
    VDA 5050 vehicle's commands go to the master controller, a ZeroMQ robot's over the Command
    broker (both non-blocking). A robot id not (yet) in the database goes to the master if it
    knows the vehicle, else to the brokers. A VDA 5050 vehicle's command on a server without
    ``--mqtt`` is dropped with one warning per robot."""

    def __init__(self, fleet: Fleet, brokers: Brokers, master: MasterController | None) -> None:
        self.fleet = fleet
        self.brokers = brokers
        self.master = master

    def send(self, robot_id: str, msg: BaseModel) -> None:
        transport = transport_of(self.fleet, robot_id)
        if transport is None:
            known = self.master is not None and self.master.owns(robot_id)
            transport = VDA5050 if known else ZMQ
        if transport == ZMQ:
            self.brokers.send(robot_id, msg)
        elif self.master is not None:
            self.master.command(robot_id, msg)
        elif ("no master", robot_id) not in self.fleet.warned:
            self.fleet.warned.add(("no master", robot_id))
            log.warning(
                "cannot tell VDA 5050 vehicle %s anything: this server has no --mqtt", robot_id
            )


class FleetService(Fleet):
    """The running service of one server process: the context, its components, start and stop."""

    def __init__(self, settings: Settings) -> None:
        # a bad --layout fails here, before the database is touched or anything started
        self.requested_layout = load_requested(settings.layout) if settings.layout else None
        super().__init__(settings)
        self.auth = Authenticator(self)
        self.audit = AuditLog(self)  # who did what: written by its own thread (service/audit.py)
        # Each needs the other: bids are the hot path, so the brokers get the auctioneer's
        # bound method; the auctioneer, built first, finds the brokers when it publishes
        # (an announcement and a result a round).
        self.lease = Lease(self.sessions, settings.lease_ttl_s)
        self.auctioneer = Auctioneer(
            self, publish=lambda msg: self.brokers.publish(msg), lease=self.lease
        )
        self.brokers = Brokers(self, self.auth, on_bid=self.auctioneer.receive_bid)
        self.vda5050: MasterController | None = None
        self._master_running = False
        if settings.mqtt:
            self.vda5050 = MasterController(self)
        self.commands = CommandRouter(self, self.brokers, self.vda5050)

    def start(self, threads: bool = True) -> None:
        """Migrate the database, restore the clock and K/N, take the dispatcher lease (or stand
        by, or with ``--lease refuse`` fail when another server holds it), start brokers and
        auctioneer."""
        self.open()
        held = self.lease.acquire()
        if not held and self.settings.lease == "refuse":
            other = self.lease.current()
            until = time.strftime("%H:%M:%S", time.localtime(other.expires_at)) if other else ""
            who = f"{other.holder} holds it until {until}" if other else "another server holds it"
            self.engine.dispose()
            raise ConfigError(
                "--lease",
                f"another server dispatches on this database (the dispatcher lease: {who}); "
                "stop it, or start this one with --lease standby to take over when it stops",
            )
        try:  # the layout of this start (service/layouts.py); only a dispatcher replaces it
            with self.writing() as s:
                self.use_floor(choose_floor(self, s, self.requested_layout, may_replace=held))
            if self.vda5050 is not None and self.plan.floor is not None:
                self.vda5050.use_layout(self.plan.floor)  # orders of the layout's routes
        except BaseException:
            if held:
                self._release_lease()
            self.engine.dispose()
            raise
        if threads:
            try:
                self._start_threads()
            except BaseException:  # a start that fails gives the lease back at once
                self._release_lease()
                raise
        log.info(
            "fleetbid service: db=%s K=%d N=%d bidder=%s step=%.3fs",
            self.engine.url.render_as_string(hide_password=True),
            self.run.lookahead,
            self.run.queue,
            self.bidder_name,
            self.step_s,
        )

    def _start_threads(self) -> None:
        """Brokers, the VDA 5050 master (on the lease holder), auctioneer, audit writer."""
        try:
            self.brokers.start()
        except BindError as exc:
            flag = f"--{exc.broker}-port"
            raise ConfigError(
                flag, f"{exc}: choose another port, or {flag} 0 for any free port"
            ) from None
        # Only the dispatcher talks to VDA 5050 vehicles: a standing-by server starts its
        # master when it takes the lease over (and stops it if it loses the lease), so two
        # servers on one database never drive one vehicle.
        if self.vda5050 is not None and self.lease.held:
            try:
                self._follow_lease(True)
            except ConfigError:
                self.brokers.stop()
                raise
        elif self.vda5050 is not None:
            log.warning("VDA 5050 master: starts when this server takes the dispatcher lease")
        self.auctioneer.on_lease_change = self._follow_lease
        self.auctioneer.start()
        self.audit.start()

    def _release_lease(self) -> None:
        try:
            self.lease.release()  # a standing-by server takes over at once
        except Exception as exc:  # the database is away: the lease expires by itself
            log.warning("cannot release the dispatcher lease (%s); it expires by itself", exc)

    def _follow_lease(self, held: bool) -> None:
        """Start the VDA 5050 master when this server holds the lease, stop it when not."""
        master = self.vda5050
        if master is None or held == self._master_running:
            return
        if held:
            master.start()
        else:
            master.stop()
            log.warning("VDA 5050 master stopped: this server no longer holds the lease")
        self._master_running = held

    def stop(self) -> None:
        self.running = False
        self.auctioneer.stop()
        self._release_lease()
        if self.vda5050 is not None and self._master_running:
            self.vda5050.stop()
            self._master_running = False
        self.brokers.stop()
        self.audit.stop()  # writes what is queued
        self.engine.dispose()
