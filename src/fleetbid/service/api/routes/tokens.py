"""Token routes (admin): issue, list and revoke API and robot tokens (``service/auth.py``);
a token may expire (``expires_in``)."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated

from fastapi import APIRouter, Path, status

from fleetbid.service import auth
from fleetbid.service.api.deps import FleetDep
from fleetbid.service.auth import ADMIN_RULE
from fleetbid.service.db.models import ApiToken
from fleetbid.service.errors import Invalid, NotFound
from fleetbid.service.schemas import TokenCreate, TokenIssued, TokenPublic

router = APIRouter(prefix="/tokens", tags=["tokens"])


def _iso(ts: float | None) -> datetime | None:
    return None if ts is None else datetime.fromtimestamp(ts, tz=UTC)


def public(row: ApiToken, now: float | None = None) -> TokenPublic:
    return TokenPublic(
        id=row.id,
        name=row.name,
        role=row.role,
        robot=row.robot_id,
        hint=row.hint,
        created=datetime.fromtimestamp(row.created_at, tz=UTC),
        revoked=_iso(row.revoked_at),
        expires=_iso(row.expires_at),
        expired=now is not None and auth.is_expired(row, now),
    )


@router.post(
    "", status_code=status.HTTP_201_CREATED, response_model=TokenIssued, dependencies=[ADMIN_RULE]
)
def create_token(fleet: FleetDep, body: TokenCreate) -> TokenIssued:
    """Issue a token; the response is the only place it is ever shown. ``expires_in`` (30d,
    12h, 15m, 90s or seconds): it expires then (401 ``token expired``); default never."""
    if (body.role == auth.ROBOT) != (body.robot is not None):
        raise Invalid("robot", "a robot token needs the robot id; other roles take none")
    with fleet.writing() as s:
        now = fleet.now()
        row, token = auth.create_token(
            s, body.role, body.name, body.robot, fleet.auth.pepper, now, body.expires_in
        )
        return TokenIssued(**public(row, now).model_dump(), token=token)


@router.get("", response_model=list[TokenPublic], dependencies=[ADMIN_RULE])
def list_tokens(fleet: FleetDep) -> list[TokenPublic]:
    """Every token: never the token, its first characters; created, revoked, expires."""
    now = fleet.now()
    with fleet.session() as s:
        return [public(row, now) for row in auth.list_tokens(s)]


@router.delete("/{token_id}", response_model=TokenPublic, dependencies=[ADMIN_RULE])
def revoke_token(
    fleet: FleetDep, token_id: Annotated[int, Path(ge=1, le=2**31 - 1)]
) -> TokenPublic:
    """Revoke a token: refused from now on, by the API and the brokers (a token revoked with
    ``fleetbid token revoke`` reaches the brokers within 5 s)."""
    with fleet.writing() as s:
        row = auth.revoke_token(s, token_id, fleet.now())
        if row is None:
            raise NotFound(f"no token {token_id}")
        out = public(row, fleet.now())
    if out.robot is not None:
        fleet.auth.forget_robot(out.robot)  # after the commit: no check can cache it again
    return out
