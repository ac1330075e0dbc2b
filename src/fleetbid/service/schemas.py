"""API schemas, one per use (``TaskCreate``, ``TaskPublic``, …): the API never returns a row."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

Key = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.:\-]+$")]
Location = tuple[int, int] | str
Position = tuple[float, float]


class PartIn(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: Annotated[str, Field(min_length=1, max_length=128)]
    quantity: Annotated[int, Field(ge=1)] = 1


class BasketIn(BaseModel):
    model_config = ConfigDict(extra="forbid")

    label: Annotated[str, Field(min_length=1, max_length=64)]
    parts: list[PartIn] = Field(default_factory=list)


class TaskCreate(BaseModel):
    """``POST /api/tasks``. ``start``/``end``: a cell ``[x, y]`` or a station name of the map;
    ``deadline``: a step of the service clock or an ISO 8601 time (default: create + the direct
    travel + the default slack); ``id``: a client key, idempotent; ``robot``: assign to this
    robot instead of auctioning the task."""

    model_config = ConfigDict(extra="forbid")

    start: Location
    end: Location
    deadline: int | datetime | None = None
    ability: Annotated[int, Field(ge=0, le=2)] = 0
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
    ability: Annotated[int, Field(ge=0, le=2)] = 0
    position: Position = (0.0, 0.0)
    battery: Annotated[float, Field(ge=0, le=1)] = 1.0


class RobotState(BaseModel):
    model_config = ConfigDict(extra="forbid")

    position: Position
    battery: Annotated[float, Field(ge=0, le=1)] = 1.0
    status: Literal["idle", "busy", "paused"] = "idle"
    distance: Annotated[float, Field(ge=0)] = 0.0


class RobotPublic(BaseModel):
    id: str
    name: str
    ability: int
    position: Position
    cell: tuple[int, int]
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


class AuctioneerUpdate(BaseModel):
    """Change K, N, the tick or pause the auctioneer at run time."""

    model_config = ConfigDict(extra="forbid")

    lookahead: Annotated[int, Field(ge=1)] | None = None
    queue: Annotated[int, Field(ge=0)] | None = None
    tick_s: Annotated[float, Field(gt=0)] | None = None
    bid_window_s: Annotated[float, Field(ge=0)] | None = None
    paused: bool | None = None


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


class MapPublic(BaseModel):
    name: str
    grid: tuple[int, int]
    cell_size: float
    stations: dict[str, tuple[int, int]]
