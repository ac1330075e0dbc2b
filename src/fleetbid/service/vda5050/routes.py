"""``GET /api/vda5050``: the master controller's health and its vehicles."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from fleetbid.service.api.deps import FleetDep
from fleetbid.service.auth import VIEWER_RULE
from fleetbid.service.errors import NotFound

router = APIRouter(tags=["vda5050"])


@router.get("/vda5050", dependencies=[VIEWER_RULE])
def vda5050_status(fleet: FleetDep) -> dict[str, Any]:
    """Broker connection, counters (received, rejected by reason, orders sent, median order
    acceptance) and every vehicle heard: connection, dispatchable and why, order, errors."""
    master = fleet.vda5050
    if master is None:
        raise NotFound("VDA 5050 master control is off (start the server with --mqtt)")
    return {**master.health(), "vehicles": master.vehicles_public()}
