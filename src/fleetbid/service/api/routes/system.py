"""Auctioneer, metrics, health and map routes."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Request, Response, status
from fastapi.routing import iter_route_contexts
from sqlalchemy import text

from fleetbid.contracts.errors import ConfigError
from fleetbid.contracts.version import __version__
from fleetbid.service import robots
from fleetbid.service.api.deps import FleetDep
from fleetbid.service.auctioneer import recent_rounds
from fleetbid.service.auth import OPERATOR_RULE, PUBLIC_RULE, VIEWER_RULE, iso
from fleetbid.service.dashboard.runs import run_dir
from fleetbid.service.db.session import current_revision
from fleetbid.service.errors import Invalid, NotFound
from fleetbid.service.metrics import live_metrics
from fleetbid.service.schemas import (
    ApiIndex,
    AuctioneerPublic,
    AuctioneerUpdate,
    BrokerHealth,
    DatabaseHealth,
    HealthPublic,
    LayoutPublic,
    LeaseHealth,
    MapPublic,
    MetricsPublic,
    RoundMatrix,
    RoundPublic,
)

router = APIRouter(tags=["system"])


@router.get("", response_model=ApiIndex, dependencies=[PUBLIC_RULE])
def index(request: Request) -> ApiIndex:
    """The API's index: version, the OpenAPI description and the main resources (open to all:
    it holds no fleet data)."""
    app = request.app
    resources: dict[str, str] = {}
    for route in iter_route_contexts(app.routes):  # routers included with their prefix
        parts = str(route.path).split("/")
        if len(parts) > 2 and parts[1] == "api" and parts[2] and "{" not in parts[2]:
            resources.setdefault(parts[2], f"/api/{parts[2]}")
    return ApiIndex(
        name=str(app.title),
        version=__version__,
        docs=str(app.docs_url or ""),
        openapi=str(app.openapi_url or ""),
        dashboard="/",
        resources=dict(sorted(resources.items())),
    )


@router.get("/auctioneer", response_model=AuctioneerPublic, dependencies=[VIEWER_RULE])
def get_auctioneer(fleet: FleetDep) -> AuctioneerPublic:
    return fleet.auctioneer.public()


@router.patch("/auctioneer", response_model=AuctioneerPublic, dependencies=[OPERATOR_RULE])
def update_auctioneer(fleet: FleetDep, body: AuctioneerUpdate) -> AuctioneerPublic:
    """Change K, N, the tick or the bid window, pause the auctioneer, or switch the
    server-side bidder (``dispatcher``, ``policy`` = a run under ``--runs``, ``bidding``),
    at run time."""
    changes = body.model_dump(exclude_none=True)
    bidder = {key: changes.pop(key, None) for key in ("dispatcher", "policy", "bidding")}
    policy = None
    if bidder["policy"] is not None:
        policy = run_dir(fleet, bidder["policy"], "policy")
    if any(v is not None for v in bidder.values()):
        try:
            fleet.auctioneer.set_bidder(bidder["dispatcher"], policy, bidder["bidding"])
        except ConfigError as exc:
            raise Invalid("policy" if policy is not None else "dispatcher", exc.reason) from None
    for key, value in changes.items():
        setattr(fleet.run, key, value)
    fleet.save_run_config()
    return fleet.auctioneer.public()


@router.post(
    "/auctioneer/round",
    response_model=RoundPublic,
    responses={204: {"description": "Nothing to dispatch"}},
    dependencies=[OPERATOR_RULE],
)
def run_round(fleet: FleetDep) -> RoundPublic | Response:
    """Run one round now (204 when there is nothing to dispatch)."""
    rnd = fleet.auctioneer.run_round()
    if rnd is None:
        return Response(status_code=status.HTTP_204_NO_CONTENT)
    return rnd


@router.get("/rounds", response_model=list[RoundPublic], dependencies=[VIEWER_RULE])
def list_rounds(
    fleet: FleetDep, limit: Annotated[int, Query(ge=1, le=10000)] = 100
) -> list[RoundPublic]:
    """The newest rounds first, with their awards and durations."""
    return recent_rounds(fleet, limit)


@router.get("/rounds/{round_id}/matrix", response_model=RoundMatrix, dependencies=[VIEWER_RULE])
def round_matrix(fleet: FleetDep, round_id: int) -> RoundMatrix:
    """A recent round's full bid matrix before and after the look-ahead rule, and its winners
    (the last rounds only, kept in memory; 404 for older ones)."""
    m = fleet.auctioneer.matrix(round_id)
    if m is None:
        raise NotFound(f"round {round_id} is not among the last rounds kept in memory")
    return m


@router.get("/metrics", response_model=MetricsPublic, dependencies=[VIEWER_RULE])
def metrics(fleet: FleetDep) -> MetricsPublic:
    """SPEC §4 over the completed tasks, live, in steps of the service clock."""
    return live_metrics(fleet)


@router.get("/map", response_model=MapPublic, dependencies=[VIEWER_RULE])
def get_map(fleet: FleetDep) -> MapPublic:
    return MapPublic.model_validate(fleet.world.to_json())


@router.get("/layout", response_model=LayoutPublic, dependencies=[VIEWER_RULE])
def get_layout(fleet: FleetDep) -> LayoutPublic:
    """The floor layout the service dispatches on, as fleetbid's layout JSON, with its
    version and mapId (the grid of ``--map`` as ``grid:WxH`` when no layout is stored)."""
    from fleetbid.service.layouts import loaded_at

    plan = fleet.plan
    data = plan.layout_json()
    stored = loaded_at(fleet, plan.version)
    return LayoutPublic(
        map_id=plan.map_id,
        version=plan.version,
        source=plan.source,
        loaded_at=None if stored is None else iso(stored),
        grid=(data["grid"][0], data["grid"][1]) if data.get("grid") else None,
        nodes=len(data["nodes"]),
        edges=len(data["edges"]),
        stations=sum(1 for n in data["nodes"] if "station" in n),
        layout=data,
    )


@router.get("/health", response_model=HealthPublic, dependencies=[VIEWER_RULE])
def health(fleet: FleetDep, response: Response) -> HealthPublic:
    """Liveness and the state of database and brokers (503 when the database does not answer)."""
    url = fleet.engine.url
    db = DatabaseHealth(
        ok=True,
        url=url.render_as_string(hide_password=True),
        dialect=url.get_backend_name(),
        revision=None,
    )
    online = 0
    lease = getattr(fleet, "lease", None)  # the running service's (assembly.FleetService)
    lease_health: LeaseHealth | None = None
    try:
        with fleet.engine.connect() as conn:
            conn.execute(text("SELECT 1"))
        db.revision = current_revision(fleet.engine)
        online = robots.online_count(fleet)
        if lease is not None:
            current = lease.current()
            lease_health = LeaseHealth(
                held=bool(lease.held),
                holder=current.holder if current else None,
                expires_at=iso(current.expires_at) if current else None,
            )
    except Exception as exc:
        db.ok = False
        db.error = str(exc).splitlines()[0][:200]
    ok = db.ok and fleet.brokers.running
    if not ok:
        response.status_code = status.HTTP_503_SERVICE_UNAVAILABLE
    return HealthPublic(
        status="ok" if ok else "degraded",
        version=__version__,
        database=db,
        brokers=BrokerHealth.model_validate(fleet.brokers.health()),
        auctioneer=fleet.auctioneer.public(),
        robots_online=online,
        lease=lease_health,
    )
