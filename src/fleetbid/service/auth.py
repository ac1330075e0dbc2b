"""API tokens with roles, robot tokens, and the rate limit on task creation (issue 8).

Roles, each including the ones before it: ``viewer`` (read), ``operator`` (create, cancel and
assign tasks, pause robots, change dispatch settings), ``admin`` (register and remove robots,
issue and revoke tokens, read the audit log). A ``robot`` token belongs to one robot id: it may
report, bid and complete only for that robot, over ZeroMQ (``token`` in every message) and over
the two REST routes robots use (``PUT /api/robots/{id}/state``, ``POST /api/tasks/{id}/progress``).

Every route declares its rule with one :class:`Require` dependency (``tests/reliability/
test_security_auth.py`` walks ``app.routes`` and fails for a route without one). With
``auth = "off"`` (the default, for a server on loopback) every request passes as an anonymous
admin and robot messages need no token.

Tokens are 256-bit random strings (``fbt_`` + 43 URL-safe characters), shown once when issued.
The database keeps only ``HMAC-SHA256(pepper, token)``: a stolen table gives no usable token,
and since a token has 256 bits of entropy, a fast keyed hash is enough (a slow password hash
such as bcrypt protects low-entropy passwords against guessing; nobody can guess 2^256). The
pepper (``FLEETBID_TOKEN_PEPPER``) keeps even a database dump from checking candidate tokens.
The same HMAC is the lookup key (unique index), so a check is one indexed read.

A token may expire (``expires_at``, set from ``--expires-in 30d`` or the API's ``expires_in``):
after it, the API answers 401 ``token expired …`` and the brokers drop the robot's messages.
Removing a robot (``DELETE /api/robots/{id}``) revokes every token of that robot, so a removed
robot cannot come back with a token it was given before; an admin re-admits it by issuing a
new robot token.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import math
import re
import secrets
import threading
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Annotated

from fastapi import Depends, HTTPException, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy import select, update

from fleetbid.service.db.models import ApiToken

if TYPE_CHECKING:
    from sqlalchemy.orm import Session

    from fleetbid.service.fleet import Fleet

VIEWER = "viewer"
OPERATOR = "operator"
ADMIN = "admin"
ROBOT = "robot"
ROLES = (VIEWER, OPERATOR, ADMIN, ROBOT)
LEVEL = {VIEWER: 1, OPERATOR: 2, ADMIN: 3}  # a robot token is outside this order
PUBLIC = "public"  # a rule: no token needed (the dashboard's static pages)
ROBOT_SELF = "robot-self"  # a rule: operator, or the robot the request is about

COOKIE = "fleetbid_token"
PREFIX = "fbt_"
CACHE_S = 5.0  # a revoked robot token is refused within this time on the brokers
EXPIRED = "token expired"  # the start of the 401 detail for an expired token
INVALID = "invalid or revoked token"

log = logging.getLogger("fleetbid.service.auth")


def new_token() -> str:
    return PREFIX + secrets.token_urlsafe(32)


def hash_token(token: str, pepper: str | None) -> str:
    return hmac.new((pepper or "").encode(), token.encode(), hashlib.sha256).hexdigest()


@dataclass(frozen=True)
class Principal:
    """Who sent a request: a token's id, name, role and (robot tokens) robot id."""

    id: int | None
    name: str
    role: str
    robot: str | None = None

    def may(self, role: str) -> bool:
        return LEVEL.get(self.role, 0) >= LEVEL[role]

    def may_act_for(self, robot: str) -> bool:
        """Operators and admins act for any robot; a robot token only for its own."""
        return self.may(OPERATOR) or (self.role == ROBOT and self.robot == robot)


ANONYMOUS = Principal(None, "anonymous", ADMIN)  # every request while auth is off


# ----------------------------------------------------------------------------- durations

UNITS = {"s": 1.0, "m": 60.0, "h": 3600.0, "d": 86400.0}
MAX_EXPIRY_S = 3650 * 86400.0  # ten years
_DURATION = re.compile(r"\s*(\d+(?:\.\d+)?)\s*([smhd]?)\s*", re.IGNORECASE)


def parse_duration(value: object) -> float:
    """Seconds of a duration: ``30d``, ``12h``, ``15m``, ``90s`` or a number of seconds; more
    than 0 and at most ten years (``ValueError`` naming what was expected)."""
    seconds: float | None = None
    if isinstance(value, int | float) and not isinstance(value, bool):
        seconds = float(value)
    elif isinstance(value, str) and len(value) <= 32:
        m = _DURATION.fullmatch(value)
        if m is not None:
            seconds = float(m.group(1)) * UNITS[(m.group(2) or "s").lower()]
    if seconds is None or not math.isfinite(seconds):
        raise ValueError(
            f"expected a duration such as 30d, 12h, 15m, 90s or a number of seconds, got {value!r}"
        )
    if not 0 < seconds <= MAX_EXPIRY_S:
        raise ValueError(f"a duration must be more than 0 s and at most 3650d, got {value!r}")
    return seconds


def iso(ts: float) -> str:
    """A time stamp as ISO 8601 in UTC, to the second."""
    return datetime.fromtimestamp(ts, tz=UTC).isoformat(timespec="seconds")


# ----------------------------------------------------------------------------- the token table


def create_token(
    s: Session,
    role: str,
    name: str,
    robot: str | None,
    pepper: str | None,
    now: float,
    expires_in: float | None = None,
) -> tuple[ApiToken, str]:
    """Store a new token (its hash) and return the row and the token, shown only now;
    ``expires_in`` seconds from ``now`` it expires (``None``: it lives until revoked)."""
    if expires_in is not None:
        try:
            expires_in = parse_duration(expires_in)
        except ValueError as exc:
            raise ValueError(f"expires-in: {exc}") from None
    if role not in ROLES:
        raise ValueError(f"role: expected one of {', '.join(ROLES)}, got {role!r}")
    if (role == ROBOT) != (robot is not None):
        raise ValueError("robot: a robot token needs the robot id, other roles take none")
    token = new_token()
    row = ApiToken(
        name=name or (robot or role),
        role=role,
        robot_id=robot,
        hash=hash_token(token, pepper),
        hint=token[: len(PREFIX) + 4],
        created_at=now,
        revoked_at=None,
        expires_at=None if expires_in is None else now + expires_in,
    )
    s.add(row)
    s.flush()
    return row, token


def list_tokens(s: Session) -> list[ApiToken]:
    return list(s.scalars(select(ApiToken).order_by(ApiToken.id)))


def revoke_token(s: Session, token_id: int, now: float) -> ApiToken | None:
    row = s.get(ApiToken, token_id)
    if row is not None and row.revoked_at is None:
        row.revoked_at = now
    return row


def revoke_robot_tokens(s: Session, robot: str, now: float) -> list[int]:
    """Revoke every unrevoked token of ``robot`` (its removal); returns their ids."""
    ids = list(
        s.scalars(
            select(ApiToken.id).where(ApiToken.robot_id == robot, ApiToken.revoked_at.is_(None))
        )
    )
    if ids:
        s.execute(update(ApiToken).where(ApiToken.id.in_(ids)).values(revoked_at=now))
    return ids


def is_expired(row: ApiToken, now: float) -> bool:
    return row.expires_at is not None and row.expires_at <= now


class Authenticator:
    """Checks tokens against the database: API requests, and robot messages (cached)."""

    def __init__(self, fleet: Fleet) -> None:
        self.fleet = fleet
        self.enabled = fleet.settings.auth == "tokens"
        pepper = fleet.settings.token_pepper
        self.pepper = pepper.get_secret_value() if pepper is not None else None
        self._robots: dict[str, tuple[str | None, float]] = {}  # hash → (robot id, until)
        self._forgotten = 0  # bumped by forget_robot: a check begun before it is not cached
        self._lock = threading.Lock()

    def hash(self, token: str) -> str:
        return hash_token(token, self.pepper)

    def check(self, token: str) -> tuple[Principal | None, float | None, str]:
        """``(principal, expires_at, "")`` for a valid token; ``(None, None, why)`` for any
        other (why: :data:`INVALID`, or :data:`EXPIRED` and when)."""
        if not token.startswith(PREFIX) or len(token) > 128:
            return None, None, INVALID
        with self.fleet.session() as s:
            row = s.scalars(select(ApiToken).where(ApiToken.hash == self.hash(token))).first()
            if row is None or row.revoked_at is not None:
                return None, None, INVALID
            if is_expired(row, self.fleet.now()):
                assert row.expires_at is not None
                return None, None, f"{EXPIRED} at {iso(row.expires_at)} (issue a new one)"
            return Principal(row.id, row.name, row.role, row.robot_id), row.expires_at, ""

    def lookup(self, token: str) -> Principal | None:
        """The principal of a valid token (unrevoked, unexpired); ``None`` for anything else."""
        return self.check(token)[0]

    def forget_robot(self, robot: str) -> None:
        """Drop the brokers' cached checks of ``robot``'s tokens (revoked: refused at once)."""
        with self._lock:
            self._forgotten += 1
            for key in [k for k, (owner, _) in self._robots.items() if owner == robot]:
                del self._robots[key]

    def robot_ok(self, robot: str, token: str | None) -> bool:
        """May this message, claiming to come from ``robot``, be accepted?"""
        if not self.enabled:
            return True
        if not token:
            return False
        key = self.hash(token)
        now = time.monotonic()
        with self._lock:
            hit = self._robots.get(key)
            forgotten = self._forgotten
        if hit is None or hit[1] < now:
            p, expires_at, why = self.check(token)
            owner = p.robot if p is not None and p.role == ROBOT else None
            until = now + CACHE_S
            if owner is not None and expires_at is not None:  # not trusted past its expiry
                until = min(until, now + max(0.0, expires_at - self.fleet.now()))
            if why.startswith(EXPIRED):
                log.warning("a message for robot %r with an expired token (%s)", robot, why)
            with self._lock:
                if len(self._robots) > 10000:  # bounded: a flood of wrong tokens
                    self._robots.clear()
                if forgotten == self._forgotten:  # else a revocation raced this check
                    self._robots[key] = (owner, until)
            hit = (owner, 0.0)
        return hit[0] == robot


# ----------------------------------------------------------------------------- the dependencies


def _presented(request: Request) -> str | None:
    header = request.headers.get("authorization")
    if header:
        scheme, _, value = header.partition(" ")
        return value.strip() if scheme.lower() == "bearer" else ""
    if request.method in ("GET", "HEAD"):  # EventSource cannot send headers (docs/service.md)
        return request.cookies.get(COOKIE)
    return None


def _unauthorized(message: str) -> HTTPException:
    return HTTPException(401, detail=message, headers={"WWW-Authenticate": "Bearer"})


BEARER = HTTPBearer(auto_error=False, description="An API token: fleetbid token create")


class Require:
    """The rule of one route: the least role it needs (or :data:`PUBLIC`, :data:`ROBOT_SELF`).

    A FastAPI dependency: 401 without a valid token, 403 with too small a role. Returns the
    :class:`Principal` (kept on ``request.state.principal`` for the rate limit)."""

    def __init__(self, role: str) -> None:
        self.role = role

    def __repr__(self) -> str:
        return f"Require({self.role!r})"

    def __call__(
        self,
        request: Request,
        _bearer: Annotated[HTTPAuthorizationCredentials | None, Depends(BEARER)] = None,
    ) -> Principal:
        # ``_bearer`` only declares the scheme in the OpenAPI schema (/docs: "Authorize");
        # the token is read below, from the header or, for reads, the cookie.
        auth: Authenticator = request.app.state.auth
        if not auth.enabled or self.role == PUBLIC:
            request.state.principal = ANONYMOUS
            return ANONYMOUS
        token = _presented(request)
        if token is None:
            raise _unauthorized(
                "authentication required: send the header 'Authorization: Bearer <token>' "
                "(tokens: fleetbid token create)"
            )
        principal, _, why = auth.check(token) if token else (None, None, INVALID)
        if principal is None:
            raise _unauthorized(why)
        request.state.principal = principal
        if self.role == ROBOT_SELF:
            if principal.role == ROBOT or principal.may(OPERATOR):
                return principal  # the route checks the robot id
            need = "operator role or the robot's own token"
        elif principal.role != ROBOT and principal.may(self.role):
            return principal
        else:
            need = f"{self.role} role"
        raise HTTPException(
            403, detail=f"forbidden: this needs the {need}; the token has role {principal.role}"
        )


def act_for(principal: Principal, robot: str) -> None:
    """403 unless ``principal`` may report for ``robot`` (a robot token only for itself)."""
    if not principal.may_act_for(robot):
        raise HTTPException(
            403, detail=f"forbidden: a token of robot {principal.robot!r} cannot act for {robot!r}"
        )


PUBLIC_RULE = Depends(Require(PUBLIC))
VIEWER_RULE = Depends(Require(VIEWER))
OPERATOR_RULE = Depends(Require(OPERATOR))
ADMIN_RULE = Depends(Require(ADMIN))
RobotSelf = Annotated[Principal, Depends(Require(ROBOT_SELF))]


# ----------------------------------------------------------------------------- the rate limit


class TokenBucket:
    """Per-key token buckets: ``rate`` per second, at most ``burst`` in a row."""

    def __init__(self, rate: float, burst: int) -> None:
        self.rate = rate
        self.burst = float(burst)
        self._buckets: dict[str, tuple[float, float]] = {}  # key → (tokens, at)
        self._lock = threading.Lock()

    def take(self, key: str) -> float:
        """0 when allowed now; else the seconds until the next request would be."""
        now = time.monotonic()
        with self._lock:
            tokens, at = self._buckets.get(key, (self.burst, now))
            tokens = min(self.burst, tokens + (now - at) * self.rate)
            if tokens >= 1.0:
                self._buckets[key] = (tokens - 1.0, now)
                if len(self._buckets) > 100000:
                    self._buckets = {key: (tokens - 1.0, now)}
                return 0.0
            self._buckets[key] = (tokens, now)
            return (1.0 - tokens) / self.rate


def task_rate_limit(request: Request) -> None:
    """429 with ``Retry-After`` when a token (or, without auth, a client address) creates
    tasks faster than ``task_rate`` per second (bursts of ``task_burst``); off when 0."""
    bucket: TokenBucket | None = request.app.state.task_bucket
    if bucket is None:
        return
    principal: Principal | None = getattr(request.state, "principal", None)
    if principal is not None and principal.id is not None:
        key = f"token:{principal.id}"
    else:
        key = f"addr:{request.client.host if request.client else '?'}"
    wait = bucket.take(key)
    if wait > 0:
        raise HTTPException(
            429,
            detail=(
                f"rate limit: at most {bucket.rate:g} tasks/s (bursts of {bucket.burst:g}) "
                f"per client; retry in {wait:.2f} s"
            ),
            headers={"Retry-After": str(max(1, math.ceil(wait)))},
        )


TASK_RATE_RULE = Depends(task_rate_limit)
