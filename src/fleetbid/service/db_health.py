"""A database outage as ``503 Service Unavailable`` with ``Retry-After`` (issue 8, faults).

While the database server is down (stopped, restarting, unreachable), every request that needs
it fails inside the driver. Without this module that is a 500 with a traceback; with it:

- SQLAlchemy's ``OperationalError`` and ``InterfaceError`` (the DBAPI's "cannot connect",
  "server closed the connection", SQLite's "database is locked") and the pool's
  ``TimeoutError`` are answered ``503`` with ``Retry-After: RETRY_AFTER_S`` and a one-line
  ``detail``; they are logged as one WARNING line, not a traceback.
- Any other ``503`` of the API (``/api/health`` while the database is down) gets the same
  ``Retry-After`` header.

Nothing is half-written: each handler writes in one transaction (``Fleet.writing``), which the
outage rolls back whole; the client retries (a client ``id`` makes a task creation idempotent).
Service resumes by itself: the engine's ``pool_pre_ping`` (``db/session.py``) replaces the
pooled connections the outage killed when the database is back.
"""

from __future__ import annotations

import logging
import time
from typing import Any

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from sqlalchemy.exc import DBAPIError, InterfaceError, OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeout

log = logging.getLogger("fleetbid.service.db")

RETRY_AFTER_S = 2
UNAVAILABLE = (OperationalError, InterfaceError, PoolTimeout)


def is_unavailable(exc: BaseException) -> bool:
    """True for errors that mean "the database is not there now", not "the request is bad"."""
    if isinstance(exc, UNAVAILABLE):
        return True
    return isinstance(exc, DBAPIError) and bool(exc.connection_invalidated)


def reason(exc: BaseException) -> str:
    """The first line of the driver's message (no SQL, no parameters)."""
    orig = exc.orig if isinstance(exc, DBAPIError) else exc
    lines = str(orig).strip().splitlines()
    return (lines[0] if lines else type(orig).__name__)[:200]


class _Throttle:
    """At most one log line per ``every_s`` seconds (an outage would log every request)."""

    def __init__(self, every_s: float = 5.0) -> None:
        self.every_s = every_s
        self.last = 0.0
        self.suppressed = 0

    def warn(self, what: str, exc: BaseException) -> None:
        now = time.monotonic()
        if now - self.last < self.every_s:
            self.suppressed += 1
            return
        more = f" (+{self.suppressed} more)" if self.suppressed else ""
        log.warning("database unavailable in %s: %s%s", what, reason(exc), more)
        self.last, self.suppressed = now, 0


outage_log = _Throttle()


def unavailable_response(exc: BaseException) -> JSONResponse:
    return JSONResponse(
        status_code=503,
        content={"detail": f"database unavailable, retry later ({reason(exc)})"},
        headers={"Retry-After": str(RETRY_AFTER_S)},
    )


class _RetryAfter:
    """Pure ASGI middleware (streams pass untouched): adds ``Retry-After`` to every 503."""

    def __init__(self, app: Any) -> None:
        self.app = app

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_with_header(message: Any) -> None:
            if message["type"] == "http.response.start" and message.get("status") == 503:
                headers = list(message.get("headers", []))
                if not any(k.lower() == b"retry-after" for k, _ in headers):
                    headers.append((b"retry-after", str(RETRY_AFTER_S).encode()))
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, send_with_header)


def install(app: FastAPI) -> None:
    """Map database outages to 503 + ``Retry-After`` on ``app``."""

    async def handler(request: Request, exc: Exception) -> JSONResponse:
        request.app.state.fleet.db_failed_at = time.time()
        outage_log.warn(f"{request.method} {request.url.path}", exc)
        return unavailable_response(exc)

    for cls in UNAVAILABLE:
        app.add_exception_handler(cls, handler)
    app.add_middleware(_RetryAfter)
