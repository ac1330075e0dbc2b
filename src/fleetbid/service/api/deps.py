"""``Annotated`` dependencies of the routes."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from fleetbid.service.assembly import FleetService


def get_fleet(request: Request) -> FleetService:
    fleet: FleetService = request.app.state.fleet
    return fleet


FleetDep = Annotated[FleetService, Depends(get_fleet)]
