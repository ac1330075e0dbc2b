"""The audit log route (admin): who did what, when (``service/audit.py``)."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Literal

from fastapi import APIRouter, Query

from fleetbid.service import audit
from fleetbid.service.api.deps import FleetDep
from fleetbid.service.auth import ADMIN_RULE

router = APIRouter(prefix="/audit", tags=["audit"])


@router.get("", response_model=audit.AuditPage, dependencies=[ADMIN_RULE])
def read_audit(
    fleet: FleetDep,
    since: Annotated[
        datetime | None, Query(description="Entries at or after this time (ISO 8601, UTC).")
    ] = None,
    until: Annotated[datetime | None, Query(description="Entries before this time.")] = None,
    actor: Annotated[
        str | None, Query(max_length=128, description="Only this actor (a token's name).")
    ] = None,
    action: Annotated[Literal["POST", "PUT", "PATCH", "DELETE"] | None, Query()] = None,
    status: Annotated[int | None, Query(ge=100, le=599, description="Only this status.")] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    before: Annotated[
        int | None,
        Query(ge=1, le=2**31 - 1, description="Paging: entries older than this id (next_before)."),
    ] = None,
) -> audit.AuditPage:
    """Every state-changing API request, newest first: time, actor (token name), role,
    method, path, status and a bounded detail (query, body digest and canonical excerpt)."""
    return audit.read(
        fleet,
        fleet.audit,
        since=since,
        until=until,
        actor=actor,
        action=action,
        status=status,
        limit=limit,
        before=before,
    )
