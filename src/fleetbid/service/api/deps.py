"""``Annotated`` dependencies of the routes."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from fleetbid.service.fleet import Fleet


def get_fleet(request: Request) -> Fleet:
    fleet: Fleet = request.app.state.fleet
    return fleet


FleetDep = Annotated[Fleet, Depends(get_fleet)]
