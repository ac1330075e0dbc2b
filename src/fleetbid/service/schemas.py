"""API schemas, one per use (``TaskCreate``, ``TaskPublic``, …): the API never returns a row."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    Strict,
    field_validator,
)

from fleetbid.service.auth import parse_duration


def _not_a_dot_segment(value: str) -> str:
    """``.``, ``..`` (any run of dots) would be a dot segment in ``/api/tasks/{id}/…``: a client
    or proxy normalises it away and the URL names another resource."""
    if value.strip(".") == "":
        raise ValueError("an id made only of dots cannot be used in a URL path")
    return value


def _step_or_time(value: Any) -> Any:
    """A deadline is a step (an integer, not a boolean) or an ISO 8601 time (a string)."""
    if value is None or isinstance(value, (str, datetime)):
        return value
    if isinstance(value, int) and not isinstance(value, bool):
        return value
    raise ValueError("expected a step (an integer) or an ISO 8601 time")


# Ids appear in URL paths: letters, digits and _ . : - only, and not only dots (hardening).
Key = Annotated[
    str,
    Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.:\-]+$"),
    AfterValidator(_not_a_dot_segment),
]
Location = tuple[int, int] | str
NodeKey = Annotated[str, Field(min_length=1, max_length=128)]
Position = tuple[float, float]
# Request bodies take strict numbers: JSON ``true``/``false`` were taken as 1 and 0 where a
# number is expected (an integer is still a valid float).
Int = Annotated[int, Strict()]
Float = Annotated[float, Strict()]
Deadline = Annotated[int | datetime | None, BeforeValidator(_step_or_time)]
LocationIn = tuple[Int, Int] | str
PositionIn = tuple[Float, Float]
MAX_PARTS = 1000  # parts in one basket: 200 000 held the write lock 22 s (hardening)
MAX_QUANTITY = 2**31 - 1  # the ``part.quantity`` column: a 32-bit integer on PostgreSQL/MariaDB


class PartIn(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: Annotated[str, Field(min_length=1, max_length=128)]
    quantity: Annotated[Int, Field(ge=1, le=MAX_QUANTITY)] = 1


class BasketIn(BaseModel):
    model_config = ConfigDict(extra="forbid")

    label: Annotated[str, Field(min_length=1, max_length=64)]
    parts: list[PartIn] = Field(default_factory=list, max_length=MAX_PARTS)


class TaskCreate(BaseModel):
    """``POST /api/tasks``. ``start``/``end``: a cell ``[x, y]`` or a station name of the map;
    on a layout a station name or a node id (a cell ``[x, y]`` on ``grid:*`` layouts only);
    ``deadline``: a step of the service clock or an ISO 8601 time (default: create + the direct
    travel + the default slack); ``id``: a client key, idempotent; ``robot``: assign to this
    robot instead of auctioning the task."""

    model_config = ConfigDict(extra="forbid")

    start: LocationIn
    end: LocationIn
    deadline: Deadline = None
    ability: Annotated[Int, Field(ge=0, le=2)] = 0
    id: Key | None = None
    robot: Key | None = None
    basket: BasketIn | None = None


class PartPublic(BaseModel):
    name: str
    quantity: int


class BasketPublic(BaseModel):
    id: int
    label: str
    location: tuple[int, int]
    parts: list[PartPublic]


class TaskSteps(BaseModel):
    """The task's times as steps of the service clock (SPEC §2/§4 units)."""

    create: float
    deadline: float
    assign: float | None = None
    pickup: float | None = None
    complete: float | None = None


class TaskPublic(BaseModel):
    id: str
    status: str
    start: tuple[int, int]
    end: tuple[int, int]
    start_station: str | None
    end_station: str | None
    # on a layout (SPEC §10): the nodes and their coordinates [m]; start/end are these rounded
    start_node: str | None = None
    end_node: str | None = None
    start_xy: Position | None = None
    end_xy: Position | None = None
    ability: int
    robot: str | None
    deadline: datetime
    created: datetime
    assigned: datetime | None
    picked_up: datetime | None
    completed: datetime | None
    ended: datetime | None
    steps: TaskSteps
    basket: BasketPublic | None = None


class TaskEventPublic(BaseModel):
    at: datetime
    kind: str
    from_status: str | None
    to_status: str | None
    robot: str | None
    cause: str


class AssignmentPublic(BaseModel):
    robot: str
    round: int | None
    cause: str
    at: datetime
    ended: datetime | None
    outcome: str | None


class TaskDetail(TaskPublic):
    events: list[TaskEventPublic]
    assignments: list[AssignmentPublic]


class TaskAssign(BaseModel):
    model_config = ConfigDict(extra="forbid")

    robot: Key


class TaskProgress(BaseModel):
    """A robot that talks REST reports progress on a task it holds."""

    model_config = ConfigDict(extra="forbid")

    robot: Key
    event: Literal["picked_up", "completed", "failed"]
    reason: str = ""


class RobotCreate(BaseModel):
    """Register a robot over REST (server-side bids; it reports with ``PUT …/state``)."""

    model_config = ConfigDict(extra="forbid")

    id: Key
    name: Annotated[str, Field(max_length=128)] = ""
    ability: Annotated[Int, Field(ge=0, le=2)] = 0
    position: PositionIn = (0.0, 0.0)
    battery: Annotated[Float, Field(ge=0, le=1)] = 1.0
    node: NodeKey | None = None  # on a layout: where it stands (default: nearest node)
    # its top speed [m/s] (default: the fleet's): on a layout, its travel times
    speed: Annotated[Float, Field(gt=0, le=100)] | None = None


class RobotState(BaseModel):
    """A REST robot's report; on a layout ``position`` is in metres, with the node it stands
    at or last left, the node it drives to and the share of that edge behind it."""

    model_config = ConfigDict(extra="forbid")

    position: PositionIn
    battery: Annotated[Float, Field(ge=0, le=1)] = 1.0
    status: Literal["idle", "busy", "paused"] = "idle"
    distance: Annotated[Float, Field(ge=0)] = 0.0
    node: NodeKey | None = None
    next_node: NodeKey | None = None
    progress: Annotated[Float, Field(ge=0, le=1)] | None = None


class RobotPublic(BaseModel):
    """A robot; on a layout ``position`` is metric x/y, ``node`` the node it stands at or last
    left, ``edge`` the ``[from, to]`` nodes it drives along and ``progress`` (0 … 1) how far."""

    id: str
    name: str
    ability: int
    position: Position
    cell: tuple[int, int]
    node: str | None = None
    edge: tuple[str, str] | None = None
    progress: float | None = None
    speed: float | None = None  # its own speed [m/s]; None: the fleet's (GET /api/fleet)
    battery: float
    distance: float
    status: str
    bidder: str
    paused: bool
    held: list[str]
    registered: datetime
    last_seen: datetime


class AuctioneerPublic(BaseModel):
    lookahead: int
    queue: int
    tick_s: float
    bid_window_s: float
    dispatcher: str
    paused: bool
    rounds: int
    bidding: str = "mixed"
    dispatchers: list[str] = Field(default_factory=list, description="SPEC §5 rules to pick.")


class AuctioneerUpdate(BaseModel):
    """Change K, N, the tick, pause the auctioneer, or switch the server-side bidder at run
    time. ``dispatcher``: a SPEC §5 rule; ``policy``: the name of a run under ``--runs`` whose
    exported policy to load; ``bidding``: ``mixed`` (robots that bid on board do, the server
    bids for the rest) or ``server`` (the server's dispatcher bids for every robot)."""

    model_config = ConfigDict(extra="forbid")

    dispatcher: str | None = None
    policy: Key | None = None
    bidding: Literal["mixed", "server"] | None = None

    # bounded: a huge tick overflowed the auctioneer's wait and ended its thread (issue 8)
    lookahead: Annotated[Int, Field(ge=1, le=10000)] | None = None
    queue: Annotated[Int, Field(ge=0, le=10000)] | None = None
    tick_s: Annotated[Float, Field(gt=0, le=3600)] | None = None
    bid_window_s: Annotated[Float, Field(ge=0, le=60)] | None = None
    paused: bool | None = None

    @field_validator("dispatcher")
    @classmethod
    def _known_dispatcher(cls, value: str | None) -> str | None:
        from fleetbid.core.dispatchers import DISPATCHERS

        if value is not None and value not in DISPATCHERS:
            raise ValueError(
                f"unknown dispatcher {value!r} (known: {', '.join(sorted(DISPATCHERS))})"
            )
        return value


class AwardPublic(BaseModel):
    task: str
    robot: str
    level: int


class RoundPublic(BaseModel):
    id: int
    at: datetime
    t: int
    lookahead: int
    queue: int
    dispatcher: str
    robots: int
    tasks: int
    bids: int
    awards: list[AwardPublic]
    duration_ms: float


class RoundMatrix(BaseModel):
    """One round's full bid matrix (robots x look-ahead tasks), as the report's Tables 1-4:
    ``bids`` after the ability/capacity mask, ``kept`` after the look-ahead rule (each robot's
    highest bid only, the others zeroed), and each task's winner (``None``: not awarded)."""

    id: int
    t: int
    dispatcher: str
    bidding: str
    robots: list[str]
    tasks: list[str]
    source: list[str]
    bids: list[list[int]]
    kept: list[list[int]]
    winners: list[str | None]


class RunSummary(BaseModel):
    """A training run under ``--runs``: its metrics columns, their last values, its config."""

    name: str
    episodes: int
    columns: list[str]
    last: dict[str, float | None]
    has_policy: bool
    modified: float
    config: dict[str, Any]


class RunCurves(BaseModel):
    """A run's ``metrics.csv`` by column (one value per episode; ``None`` where missing)."""

    summary: RunSummary
    metrics: dict[str, list[float | None]]


class KpiSample(BaseModel):
    """The live SPEC §4 metrics at one time (the dashboard's charts over the last hour)."""

    at: float
    completed: int
    completed_per_hour: float | None
    leadtime_mean: float | None
    delay_mean: float | None
    late_rate: float | None
    norm_distance: float | None


class MetricsPublic(BaseModel):
    """SPEC §4 over the completed tasks, in steps of the service clock, live."""

    step_s: float
    t: float
    completed: int
    counts: dict[str, int]
    reward: float | None
    delay_mean: float | None
    delay_sum: float | None
    lateness_mean: float | None
    late_rate: float | None
    leadtime_mean: float | None
    leadtime_sum: float | None
    wait_mean: float | None
    norm_distance: float | None
    makespan: float | None
    throughput_per_min: float
    leadtime_mean_s: float | None


class BrokerHealth(BaseModel):
    running: bool
    command: str
    task: str
    bidding: str
    received: int
    rejected: int
    rejected_by_reason: dict[str, int]
    rejected_by_sender: dict[str, int] = {}  # the senders with the most drops (escaped)
    curve: bool = False  # CURVE encryption on the robot links
    slowest_read_ms: float = 0.0
    slowest_flush_ms: float = 0.0


class LeaseHealth(BaseModel):
    """Which server dispatches on this database (``service/lease.py``)."""

    held: bool  # this server dispatches
    holder: str | None  # HOST:PID:ID of the server that holds the lease, if any
    expires_at: str | None  # ISO 8601


class DatabaseHealth(BaseModel):
    ok: bool
    url: str
    dialect: str
    revision: str | None
    error: str | None = None


class HealthPublic(BaseModel):
    status: str
    version: str
    database: DatabaseHealth
    brokers: BrokerHealth
    auctioneer: AuctioneerPublic
    robots_online: int
    lease: LeaseHealth | None = None


class ApiIndex(BaseModel):
    """``GET /api``: what this server is and where its API is described."""

    name: str
    version: str
    docs: str
    openapi: str
    dashboard: str
    resources: dict[str, str]


class MapPublic(BaseModel):
    name: str
    grid: tuple[int, int]
    cell_size: float
    stations: dict[str, tuple[int, int]]


class LayoutPublic(BaseModel):
    """``GET /api/layout``: the floor the service dispatches on (SPEC §10). ``layout`` is
    fleetbid's layout JSON (docs/layouts.md); on the grid of ``--map`` (no layout stored)
    ``map_id`` is ``grid:WxH``, ``version`` ``None`` and the map's stations are stations of
    kind ``both``."""

    map_id: str = Field(description="The layout's mapId (VDA 5050 orders carry it).")
    version: int | None = Field(description="Its version in the database (1, 2, …).")
    source: str | None = Field(description="The --layout it was loaded from.")
    loaded_at: str | None = Field(description="When this version was stored (ISO 8601).")
    grid: tuple[int, int] | None = Field(description="W, H when the nodes are grid cells.")
    nodes: int
    edges: int
    stations: int
    layout: dict[str, Any]


class TokenCreate(BaseModel):
    """``POST /api/tokens``: a ``robot`` token needs ``robot`` (its id), other roles take none."""

    model_config = ConfigDict(extra="forbid")

    role: Literal["viewer", "operator", "admin", "robot"]
    name: Annotated[str, Field(max_length=128)] = ""
    robot: Key | None = None
    expires_in: Annotated[
        float | None,
        Field(description="Expire after this long: 30d, 12h, 15m, 90s or seconds (default never)."),
    ] = None

    @field_validator("expires_in", mode="before")
    @classmethod
    def _duration(cls, value: object) -> float | None:
        return None if value is None else parse_duration(value)


class TokenPublic(BaseModel):
    """A token as listed: never the token itself, only its first characters (``hint``)."""

    id: int
    name: str
    role: str
    robot: str | None
    hint: str
    created: datetime
    revoked: datetime | None
    expires: datetime | None = None
    expired: bool = False


class TokenIssued(TokenPublic):
    """The new token, shown this once (the server keeps only its hash)."""

    token: str
