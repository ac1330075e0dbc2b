"""The FastAPI application: routes under ``/api``, OpenAPI at ``/docs``.

``create_app(fleet)`` wires a :class:`Fleet`; its lifespan starts the brokers and the
auctioneer and stops them on shutdown.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse, RedirectResponse

from fleetbid import __version__
from fleetbid.service.api.routes import robots, system, tasks
from fleetbid.service.errors import Invalid, ServiceError
from fleetbid.service.fleet import Fleet


def create_app(fleet: Fleet, start: bool = True) -> FastAPI:
    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if start:
            fleet.start()
        try:
            yield
        finally:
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

    @app.exception_handler(ServiceError)
    async def service_error(_request: Request, exc: ServiceError) -> JSONResponse:
        if isinstance(exc, Invalid):
            return JSONResponse(status_code=exc.status_code, content={"detail": exc.detail()})
        return JSONResponse(status_code=exc.status_code, content={"detail": exc.message})

    @app.get("/", include_in_schema=False)
    def root() -> RedirectResponse:
        return RedirectResponse("/docs")

    for module in (tasks, robots, system):
        app.include_router(module.router, prefix="/api")
    return app
