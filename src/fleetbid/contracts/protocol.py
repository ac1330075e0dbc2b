"""The wire protocol between the server's brokers and the robots (JSON, versioned).

Every message is one JSON object in one ZeroMQ frame with ``"v"`` (the protocol version, now
:data:`VERSION`) and ``"type"``. A receiver validates each message against the models below
and drops what does not fit: wrong version, unknown type, missing or ill-typed field.

Sockets (the report's three brokers):

- **Command broker** — server ROUTER, robot DEALER (identity = robot id). Robot → server:
  ``register``, ``heartbeat``, ``task_update``, ``deregister``. Server → robot: ``registered``,
  ``heartbeat_ack``, ``sync``, ``assign``, ``cancel``, ``pause``, ``resume``, ``update_ack``,
  ``error``.
- **Task broker** — server PUB, robot SUB: ``announce`` (a round opens with its look-ahead
  set) and ``result`` (who won what).
- **Bidding broker** — server PULL, robot PUSH: ``bid``.

Cells are ``[x, y]`` integers; positions are ``[x, y]`` in cells (floats while moving);
``deadline`` and ``create`` are steps of the service clock; bid levels are 0 … 10.

On a floor layout (SPEC §10, ``fleetbid serve --layout``) the same messages carry node ids
beside the cells, in optional fields that a robot of the grid ignores: a task's ``start_node``
/ ``end_node`` (its ``start``/``end`` are then the nodes' coordinates rounded, at least 0),
``registered.layout`` (the layout as fleetbid's layout JSON, with ``layout_version``) and the
announcement's ``map_id`` / ``layout_version``; a robot reports ``position`` in metres and
``node`` (the node it stands at or last left), ``next_node`` and ``progress`` (0 … 1 along that
edge). Messages of the grid are unchanged. Every
robot → server message may carry ``token``, the robot's own (needed when the server runs with
``--auth tokens``).
"""

from __future__ import annotations

import json
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError
from pydantic_core import from_json

VERSION = 1

# A robot's ZeroMQ reconnect interval doubles from BACKOFF_MIN_S up to BACKOFF_MAX_S; the server
# waits that long before it calls a silent robot offline.
BACKOFF_MIN_S = 0.5
BACKOFF_MAX_S = 10.0

# The largest frame either side takes (ZeroMQ ``MAXMSGSIZE``): a bigger one makes ZeroMQ drop
# the connection before the frame is read into memory (the peer reconnects). The server's
# ``--zmq-max-message-bytes`` sets its own; this is the robot agent's and the server's default.
MAX_MESSAGE_BYTES = 8 * 1024 * 1024

Cell = tuple[Annotated[int, Field(ge=0)], Annotated[int, Field(ge=0)]]
Position = tuple[float, float]
# No control character (C0, DEL, C1) nor line separator: a newline in an id would forge log
# lines.
ID_PATTERN = r"^[^\x00-\x1f\x7f-\x9f\u2028\u2029]+$"
RobotId = Annotated[str, Field(min_length=1, max_length=64, pattern=ID_PATTERN)]
TaskId = Annotated[str, Field(min_length=1, max_length=64)]
Level = Annotated[int, Field(ge=0, le=10)]
Ability = Annotated[int, Field(ge=0, le=2)]
NodeId = Annotated[str, Field(min_length=1, max_length=128)]
Progress = Annotated[float, Field(ge=0.0, le=1.0)]
Speed = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]  # m/s (any positive, finite)
#: The default of the layout fields: left out of the JSON while unset, so the messages of the
#: grid stay exactly what they were.
_UNSET: Any = Field(None, exclude_if=lambda v: v is None)


class _Msg(BaseModel):
    model_config = ConfigDict(extra="ignore", frozen=True, allow_inf_nan=False)

    v: Literal[1] = 1


class TaskInfo(BaseModel):
    """What a robot needs to know of a task: to bid on it and to drive it."""

    model_config = ConfigDict(extra="ignore", frozen=True)

    id: TaskId
    start: Cell
    end: Cell
    ability: Ability = 0
    deadline: int
    create: int
    status: Literal["queued", "assigned", "picked_up"] = "queued"
    start_node: NodeId | None = _UNSET  # on a layout: the nodes (None on the grid)
    end_node: NodeId | None = _UNSET


# ----------------------------------------------------------------------------- robot → server


class _FromRobot(_Msg):
    # The robot's token (fleetbid token create --role robot): required by a server with
    # --auth tokens, which drops a message whose token is not the claimed robot's; optional
    # otherwise.
    token: Annotated[str, Field(max_length=128)] | None = None


class Register(_FromRobot):
    type: Literal["register"] = "register"
    robot: RobotId
    name: Annotated[str, Field(max_length=128)] = ""  # amr.name is 128 characters
    ability: Ability = 0
    position: Position
    battery: float = Field(1.0, ge=0.0, le=1.0)
    bidder: Literal["robot", "server"] = "robot"
    node: NodeId | None = _UNSET  # on a layout: where it stands
    speed: Speed | None = _UNSET  # its top speed [m/s]: on a layout, its travel times


class Heartbeat(_FromRobot):
    type: Literal["heartbeat"] = "heartbeat"
    robot: RobotId
    position: Position
    battery: float = Field(1.0, ge=0.0, le=1.0)
    status: Literal["idle", "busy", "paused"] = "idle"
    distance: float = Field(0.0, ge=0.0)  # odometer [cells]
    tasks: list[TaskId] = Field(default_factory=list)  # held, in order
    node: NodeId | None = _UNSET  # on a layout: the node it stands at or last left,
    next_node: NodeId | None = _UNSET  # the node it drives to (None: standing)
    progress: Progress | None = _UNSET  # and the share of that edge behind it


class TaskUpdate(_FromRobot):
    type: Literal["task_update"] = "task_update"
    robot: RobotId
    task: TaskId
    event: Literal["picked_up", "completed", "failed"]
    position: Position | None = None
    reason: str = ""


class Deregister(_FromRobot):
    type: Literal["deregister"] = "deregister"
    robot: RobotId


class BidEntry(BaseModel):
    model_config = ConfigDict(extra="ignore", frozen=True)

    task: TaskId
    level: Level


class BidMsg(_FromRobot):
    """A robot's bids in one round; the server applies the look-ahead rule to them again."""

    type: Literal["bid"] = "bid"
    robot: RobotId
    round: int
    bids: list[BidEntry] = Field(max_length=1000)


RobotMessage = Annotated[
    Register | Heartbeat | TaskUpdate | Deregister | BidMsg, Field(discriminator="type")
]

# ----------------------------------------------------------------------------- server → robot


class Registered(_Msg):
    type: Literal["registered"] = "registered"
    robot: RobotId
    task_endpoint: str
    bidding_endpoint: str
    heartbeat_s: float
    paused: bool = False
    tasks: list[TaskInfo] = Field(default_factory=list)
    layout: dict[str, Any] | None = _UNSET  # on a layout: fleetbid's layout JSON
    layout_version: int | None = _UNSET
    step_speed: float | None = _UNSET  # on a layout: the speed [m/s] of 1 m per clock step


class HeartbeatAck(_Msg):
    type: Literal["heartbeat_ack"] = "heartbeat_ack"


class Sync(_Msg):
    """The tasks the server has the robot hold, in order; the robot replaces its own list."""

    type: Literal["sync"] = "sync"
    tasks: list[TaskInfo]
    paused: bool = False


class Assign(_Msg):
    type: Literal["assign"] = "assign"
    task: TaskInfo


class Cancel(_Msg):
    type: Literal["cancel"] = "cancel"
    task: TaskId
    reason: str = ""


class Pause(_Msg):
    type: Literal["pause"] = "pause"


class Resume(_Msg):
    type: Literal["resume"] = "resume"


class UpdateAck(_Msg):
    type: Literal["update_ack"] = "update_ack"
    task: TaskId
    event: str


class Error(_Msg):
    type: Literal["error"] = "error"
    reason: str
    reregister: bool = False  # True: register again; False: stop (removed)


class Announce(_Msg):
    type: Literal["announce"] = "announce"
    round: int
    t: int
    lookahead: int
    queue: int
    grid: tuple[int, int]
    horizon: int
    tasks: list[TaskInfo]
    map_id: str | None = _UNSET  # on a layout
    layout_version: int | None = _UNSET


class Result(_Msg):
    type: Literal["result"] = "result"
    round: int
    awards: dict[str, str]  # task id → robot id


ServerMessage = Annotated[
    Registered
    | HeartbeatAck
    | Sync
    | Assign
    | Cancel
    | Pause
    | Resume
    | UpdateAck
    | Error
    | Announce
    | Result,
    Field(discriminator="type"),
]

_robot_adapter: TypeAdapter[Any] = TypeAdapter(RobotMessage)
_server_adapter: TypeAdapter[Any] = TypeAdapter(ServerMessage)


class BadMessage(ValueError):
    """A message that fails validation; ``reason`` is a short tag for counters."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


def _parse(frame: bytes, adapter: TypeAdapter[Any]) -> Any:
    try:
        data = from_json(frame)  # pydantic's parser (Rust): a junk flood costs little
    except ValueError as exc:
        if "recursion limit" in str(exc):
            raise BadMessage("malformed", "JSON nested too deeply") from None
        raise BadMessage("malformed", f"not JSON ({exc})") from None
    except RecursionError:
        raise BadMessage("malformed", "JSON nested too deeply") from None
    if not isinstance(data, dict):
        raise BadMessage("malformed", "not a JSON object")
    if data.get("v") != VERSION or isinstance(data.get("v"), bool):
        raise BadMessage("version", f"expected v={VERSION}, got {json.dumps(data.get('v'))}")
    try:
        return adapter.validate_python(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise BadMessage("invalid", f"{where}: {first['msg']}") from None


def parse_robot_message(frame: bytes) -> Register | Heartbeat | TaskUpdate | Deregister | BidMsg:
    """Validate a frame a robot sent; ``BadMessage`` says why it is dropped."""
    msg: Register | Heartbeat | TaskUpdate | Deregister | BidMsg = _parse(frame, _robot_adapter)
    return msg


def parse_server_message(frame: bytes) -> Any:
    """Validate a frame the server sent; ``BadMessage`` says why it is dropped."""
    return _parse(frame, _server_adapter)


def valid_id(text: str) -> bool:
    """Is ``text`` a robot id the protocol takes: 1 to 64 characters, no control character,
    not only dots (``.``, ``..``: dot segments in ``/api/robots/{id}``, as the REST schemas
    refuse them)?"""
    return 0 < len(text) <= 64 and text.isprintable() and text.strip(".") != ""


def shown(value: object, limit: int = 80) -> str:
    """An untrusted string (an identity, an id, an error detail) fit for a log line: escaped as
    Python's ``repr`` does (a newline as ``\\n``, other control characters as ``\\xNN``) and
    cut to ``limit`` characters, so that it cannot forge or flood log lines."""
    text = value.decode(errors="backslashreplace") if isinstance(value, bytes) else str(value)
    out = repr(text)
    return out if len(out) <= limit else out[: limit - 4] + "…" + out[0]


def encode(msg: BaseModel) -> bytes:
    return msg.model_dump_json().encode()
