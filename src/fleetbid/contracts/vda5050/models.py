"""Pydantic v2 models of the VDA 5050 2.0 messages fleetbid sends and reads.

Field names are the protocol's own (camelCase), so a model dumps to the wire format as it is.
:func:`dump` serialises without empty (``None``) fields; the tests validate what it writes
against the official JSON schemas of the VDA 5050 repository (``tests/vda5050/schemas``).
Incoming messages are parsed with :func:`parse`; extra fields are ignored, as the standard
allows vendors to add their own.
"""

from __future__ import annotations

import json
from datetime import UTC, datetime
from typing import Annotated, Any, Literal, TypeVar

from pydantic import AliasChoices, BaseModel, ConfigDict, Field, ValidationError

VERSION = "2.0.0"
VERSIONS = ("2.0.0", "2.1.0")  # the minor versions fleetbid speaks; a vehicle's header picks
SUPPORTED_MAJOR = 2

BlockingType = Literal["NONE", "SOFT", "HARD"]
# PAUSED: an action paused by startPause (VDA 5050 2.0, 6.8.2), absent from the 2.0 schema.
ActionStatus = Literal["WAITING", "INITIALIZING", "RUNNING", "PAUSED", "FINISHED", "FAILED"]
OperatingMode = Literal["AUTOMATIC", "SEMIAUTOMATIC", "MANUAL", "SERVICE", "TEACHIN"]
ConnectionState = Literal["ONLINE", "OFFLINE", "CONNECTIONBROKEN"]
ErrorLevel = Literal["WARNING", "FATAL"]
NonNegInt = Annotated[int, Field(ge=0)]

# Errors by which a vehicle rejects an order (VDA 5050 2.0, 6.6).
REJECTION_ERRORS = frozenset({"validationError", "orderError", "orderUpdateError", "noRouteError"})
FINAL_ACTION = frozenset({"FINISHED", "FAILED"})


def timestamp(at: datetime | None = None) -> str:
    """ISO 8601 UTC with milliseconds and ``Z``: ``2026-12-13T09:40:03.123Z``."""
    at = at or datetime.now(UTC)
    return at.astimezone(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


class _Model(BaseModel):
    model_config = ConfigDict(extra="ignore", allow_inf_nan=False)


class Header(_Model):
    headerId: NonNegInt
    timestamp: str
    version: str = VERSION
    manufacturer: str
    serialNumber: str


class ActionParameter(_Model):
    key: str
    value: list[Any] | bool | float | str


class Action(_Model):
    actionType: str
    actionId: str
    actionDescription: str | None = None
    blockingType: BlockingType
    actionParameters: list[ActionParameter] | None = None


class NodePosition(_Model):
    x: float
    y: float
    theta: float | None = None
    # The standard's spelling (VDA 5050 2.0 text, 2.1 schema); the 2.0 JSON schema's
    # ``allowedDeviationXy`` is accepted on input.
    allowedDeviationXY: float | None = Field(
        default=None,
        ge=0,
        validation_alias=AliasChoices("allowedDeviationXY", "allowedDeviationXy"),
    )
    allowedDeviationTheta: float | None = None
    mapId: str
    mapDescription: str | None = None


class Node(_Model):
    nodeId: str
    sequenceId: NonNegInt
    nodeDescription: str | None = None
    released: bool
    nodePosition: NodePosition | None = None
    actions: list[Action] = Field(default_factory=list)


class Edge(_Model):
    edgeId: str
    sequenceId: NonNegInt
    edgeDescription: str | None = None
    released: bool
    startNodeId: str
    endNodeId: str
    maxSpeed: float | None = None
    length: float | None = None
    actions: list[Action] = Field(default_factory=list)


class Order(Header):
    orderId: str
    orderUpdateId: NonNegInt
    zoneSetId: str | None = None
    nodes: list[Node]
    edges: list[Edge]


class InstantActions(Header):
    actions: list[Action]


class Connection(Header):
    connectionState: ConnectionState


class AgvPosition(_Model):
    x: float
    y: float
    theta: float
    mapId: str
    mapDescription: str | None = None
    positionInitialized: bool
    localizationScore: float | None = Field(default=None, ge=0.0, le=1.0)
    deviationRange: float | None = None


class Velocity(_Model):
    vx: float | None = None
    vy: float | None = None
    omega: float | None = None


class NodeState(_Model):
    nodeId: str
    sequenceId: int
    nodeDescription: str | None = None
    released: bool


class EdgeState(_Model):
    edgeId: str
    sequenceId: int
    edgeDescription: str | None = None
    released: bool


class ActionState(_Model):
    actionId: str
    actionType: str | None = None
    actionDescription: str | None = None
    actionStatus: ActionStatus
    resultDescription: str | None = None


class BatteryState(_Model):
    batteryCharge: float
    batteryVoltage: float | None = None
    batteryHealth: int | None = None
    charging: bool
    reach: int | None = None


class ErrorReference(_Model):
    referenceKey: str
    referenceValue: str


class Error(_Model):
    errorType: str
    errorReferences: list[ErrorReference] | None = None
    errorDescription: str | None = None
    errorLevel: ErrorLevel


class SafetyState(_Model):
    eStop: Literal["AUTOACK", "MANUAL", "REMOTE", "NONE"]
    fieldViolation: bool


class State(Header):
    orderId: str
    orderUpdateId: NonNegInt
    zoneSetId: str | None = None
    lastNodeId: str
    lastNodeSequenceId: NonNegInt
    driving: bool
    paused: bool | None = None
    newBaseRequest: bool | None = None
    distanceSinceLastNode: float | None = None
    operatingMode: OperatingMode
    nodeStates: list[NodeState]
    edgeStates: list[EdgeState]
    agvPosition: AgvPosition | None = None
    velocity: Velocity | None = None
    loads: list[dict[str, Any]] | None = None
    actionStates: list[ActionState]
    batteryState: BatteryState
    errors: list[Error]
    information: list[dict[str, Any]] | None = None
    safetyState: SafetyState


class Visualization(Header):
    agvPosition: AgvPosition | None = None
    velocity: Velocity | None = None


class PhysicalParameters(_Model):
    speedMax: float | None = None


class AgvAction(_Model):
    actionType: str
    actionScopes: list[str] = Field(default_factory=list)


class ProtocolFeatures(_Model):
    agvActions: list[AgvAction] = Field(default_factory=list)


class LoadSpecification(_Model):
    loadPositions: list[str] | None = None
    loadSets: list[dict[str, Any]] | None = None


class Factsheet(Header):
    """The parts of a factsheet (VDA 5050 2.0/2.1, 6.17) fleetbid uses; the rest is ignored."""

    typeSpecification: dict[str, Any] | None = None
    physicalParameters: PhysicalParameters | None = None
    protocolFeatures: ProtocolFeatures | None = None
    loadSpecification: LoadSpecification | None = None

    def actions(self) -> frozenset[str] | None:
        """The actionTypes the vehicle lists (``None``: it lists none, nothing is known)."""
        if self.protocolFeatures is None or not self.protocolFeatures.agvActions:
            return None
        return frozenset(a.actionType for a in self.protocolFeatures.agvActions)


TOPIC_MODELS: dict[str, type[Header]] = {
    "factsheet": Factsheet,
    "order": Order,
    "instantActions": InstantActions,
    "state": State,
    "connection": Connection,
    "visualization": Visualization,
}

M = TypeVar("M", bound=Header)


class BadMessage(Exception):
    """A message that cannot be used; ``reason`` is ``malformed``, ``version`` or ``invalid``."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


def dump(msg: BaseModel) -> bytes:
    """The wire form: JSON without ``None`` fields (empty lists the schema requires stay)."""
    return msg.model_dump_json(exclude_none=True).encode()


def negotiate(version: str) -> str:
    """The version fleetbid speaks with a vehicle whose headers carry ``version``: 2.1.0 to a
    2.1.x vehicle (or a later 2.x), 2.0.0 otherwise."""
    parts = version.split(".")
    try:
        minor = int(parts[1]) if len(parts) > 1 else 0
    except ValueError:
        minor = 0
    return "2.1.0" if minor >= 1 else VERSION


def _major_ok(version: object) -> None:
    if isinstance(version, str) and version.split(".", 1)[0] != str(SUPPORTED_MAJOR):
        raise BadMessage("version", f"version {version!r}, expected {SUPPORTED_MAJOR}.x.x")


def parse(payload: bytes, model: type[M]) -> M:
    """Parse and validate one message; :class:`BadMessage` says why it is refused.

    The fast path validates the raw JSON in one pass; only a refused message is decoded again
    to tell malformed JSON, another major version and a schema violation apart."""
    try:
        msg = model.model_validate_json(payload)
    except ValidationError:
        pass
    else:
        _major_ok(msg.version)
        return msg
    try:
        data = json.loads(payload)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BadMessage("malformed", f"not JSON ({exc})") from None
    except RecursionError:
        raise BadMessage("malformed", "JSON nested too deeply") from None
    if not isinstance(data, dict):
        raise BadMessage("malformed", "not a JSON object")
    _major_ok(data.get("version"))
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "message"
        raise BadMessage("invalid", f"{where}: {first['msg']}") from None
