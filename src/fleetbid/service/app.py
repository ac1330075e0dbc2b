"""The FastAPI application: routes under ``/api``, OpenAPI at ``/docs``.

``create_app(fleet)`` serves a :class:`~fleetbid.service.assembly.FleetService`; its lifespan
starts the brokers and the auctioneer and stops them on shutdown.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from fleetbid.contracts.version import __version__
from fleetbid.service import db_health, http_guard
from fleetbid.service.api.routes import audit, robots, system, tasks, tokens
from fleetbid.service.assembly import FleetService
from fleetbid.service.audit import AuditMiddleware
from fleetbid.service.auth import TokenBucket
from fleetbid.service.dashboard import live, pages
from fleetbid.service.errors import Invalid, ServiceError


def create_app(fleet: FleetService, start: bool = True) -> FastAPI:
    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if start:
            fleet.start()
        app.state.live.start()
        try:
            yield
        finally:
            app.state.live.stop()
            if start:
                fleet.stop()

    app = FastAPI(
        title="fleetbid fleet manager",
        version=__version__,
        description=(
            "Task Handler, AMR Handler and Auctioneer of the fleetbid service (SPEC §9). "
            "Robots speak ZeroMQ to the Task, Bidding and Command brokers; see docs/service.md."
        ),
        lifespan=lifespan,
    )
    app.state.fleet = fleet
    app.state.auth = fleet.auth  # the routes' rules (service/auth.py: Require)
    app.state.live = live.LiveFeed(fleet)
    st = fleet.settings  # the rate limit on task creation (service/auth.py)
    app.state.task_bucket = TokenBucket(st.task_rate, st.task_burst) if st.task_rate else None

    @app.exception_handler(ServiceError)
    async def service_error(_request: Request, exc: ServiceError) -> JSONResponse:
        if isinstance(exc, Invalid):
            return JSONResponse(status_code=exc.status_code, content={"detail": exc.detail()})
        return JSONResponse(status_code=exc.status_code, content={"detail": exc.message})

    @app.exception_handler(RequestValidationError)
    async def request_invalid(_request: Request, exc: RequestValidationError) -> JSONResponse:
        # FastAPI's shape without ``input`` and ``ctx``: a NaN there made the 422 a 500 (issue 8)
        detail = [
            {"loc": list(e.get("loc", ())), "msg": str(e.get("msg", "")), "type": str(e["type"])}
            for e in exc.errors()
        ]
        return JSONResponse(status_code=422, content={"detail": detail})

    db_health.install(app)  # a database outage: 503 + Retry-After (issue 8)
    http_guard.install(app, st)  # Host, Origin, body size: before any route reads (hardening)
    # the audit log, outermost: every POST/PUT/PATCH/DELETE, the guard's refusals too, with its
    # actor and status (service/audit.py)
    app.add_middleware(AuditMiddleware, audit=fleet.audit, auth=fleet.auth)
    for module in (tasks, robots, system, live, tokens, audit):
        app.include_router(module.router, prefix="/api")
    if fleet.settings.mqtt:  # VDA 5050 master control (docs/vda5050.md)
        from fleetbid.service.vda5050.routes import router as vda5050_router

        app.include_router(vda5050_router, prefix="/api")
    app.include_router(pages.router)
    app.mount("/dashboard", pages.static_files(), name="dashboard")
    return app
