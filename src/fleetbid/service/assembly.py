"""The composition of the fleet service: the one place that builds its components and wires them.

A :class:`FleetService` is the shared :class:`~fleetbid.service.fleet.Fleet` context plus the
components that act on it — the :class:`~.auth.Authenticator`, the ZeroMQ
:class:`~.brokers.Brokers`, the :class:`~.auctioneer.Auctioneer` and, with ``--mqtt``, the VDA
5050 :class:`~.vda5050.master.MasterController` — and their life cycle. Each component gets
what it needs as constructor arguments (the brokers hand bids to the auctioneer, the
auctioneer publishes on the brokers); the context's command port is a :class:`CommandRouter`
over the brokers and the master. The handlers below see only the context, so they import
neither one another's owners nor this module; the REST API and the app sit above it.
"""

from __future__ import annotations

import logging

from pydantic import BaseModel

from fleetbid.contracts.errors import ConfigError
from fleetbid.service.auctioneer import Auctioneer
from fleetbid.service.auth import Authenticator
from fleetbid.service.brokers import BindError, Brokers
from fleetbid.service.fleet import Fleet
from fleetbid.service.settings import Settings
from fleetbid.service.vda5050.master import MasterController

log = logging.getLogger("fleetbid.service")


class CommandRouter:
    """The fleet's command port: a VDA 5050 vehicle's commands go to the master controller,
    any other robot's over the Command broker (both non-blocking, safe inside a transaction)."""

    def __init__(self, brokers: Brokers, master: MasterController | None) -> None:
        self.brokers = brokers
        self.master = master

    def send(self, robot_id: str, msg: BaseModel) -> None:
        if self.master is not None and self.master.owns(robot_id):
            self.master.command(robot_id, msg)
        else:
            self.brokers.send(robot_id, msg)


class FleetService(Fleet):
    """The running service of one server process: the context, its components, start and stop."""

    def __init__(self, settings: Settings) -> None:
        super().__init__(settings)
        self.auth = Authenticator(self)
        # Each needs the other: bids are the hot path, so the brokers get the auctioneer's
        # bound method; the auctioneer, built first, finds the brokers when it publishes
        # (an announcement and a result a round).
        self.auctioneer = Auctioneer(self, publish=lambda msg: self.brokers.publish(msg))
        self.brokers = Brokers(self, self.auth, on_bid=self.auctioneer.receive_bid)
        self.vda5050: MasterController | None = None
        if settings.mqtt:
            self.vda5050 = MasterController(self)
        self.commands = CommandRouter(self.brokers, self.vda5050)

    def start(self, threads: bool = True) -> None:
        """Migrate the database, restore the clock and K/N, start brokers and auctioneer."""
        self.open()
        if threads:
            try:
                self.brokers.start()
            except BindError as exc:
                flag = f"--{exc.broker}-port"
                raise ConfigError(
                    flag, f"{exc}: choose another port, or {flag} 0 for any free port"
                ) from None
            if self.vda5050 is not None:
                try:
                    self.vda5050.start()
                except ConfigError:
                    self.brokers.stop()
                    raise
            self.auctioneer.start()
        log.info(
            "fleetbid service: db=%s K=%d N=%d bidder=%s step=%.3fs",
            self.engine.url.render_as_string(hide_password=True),
            self.run.lookahead,
            self.run.queue,
            self.bidder_name,
            self.step_s,
        )

    def stop(self) -> None:
        self.running = False
        self.auctioneer.stop()
        if self.vda5050 is not None:
            self.vda5050.stop()
        self.brokers.stop()
        self.engine.dispose()
