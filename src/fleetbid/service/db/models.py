"""SQLAlchemy 2 typed models: the report's tables AMR, Task, Basket and Part, plus auction rounds,
bids, assignments, an event log and the service's own state.

Times are stored as seconds since the Unix epoch (double precision), so that SQLite, MariaDB
and PostgreSQL store and compare them alike; the API shows them as ISO 8601 and as steps of
the service clock. The schema changes only by migration (``service/migrations``).
"""

from __future__ import annotations

from sqlalchemy import Boolean, Double, ForeignKey, Index, Integer, String, Text
from sqlalchemy.dialects import mysql
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column


class Base(DeclarativeBase):
    pass


# Task states of SPEC §9.
QUEUED = "queued"
ASSIGNED = "assigned"
PICKED_UP = "picked_up"
COMPLETED = "completed"
CANCELLED = "cancelled"
FAILED = "failed"
TASK_STATES = (QUEUED, ASSIGNED, PICKED_UP, COMPLETED, CANCELLED, FAILED)
HELD_STATES = (ASSIGNED, PICKED_UP)
OPEN_STATES = (QUEUED, ASSIGNED, PICKED_UP)

# Robot states.
IDLE = "idle"
BUSY = "busy"
PAUSED = "paused"
OFFLINE = "offline"
REMOVED = "removed"
ROBOT_STATES = (IDLE, BUSY, PAUSED, OFFLINE, REMOVED)

# Robot transports: the robot agent over ZeroMQ (and robots registered over REST), or a VDA 5050
# vehicle over MQTT.
ZMQ = "zmq"
VDA5050 = "vda5050"
TRANSPORTS = (ZMQ, VDA5050)


class AMR(Base):
    """A robot of the fleet. ``seq`` (registration order) is its agent index for auction ties."""

    __tablename__ = "amr"

    seq: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    id: Mapped[str] = mapped_column(String(64), unique=True)
    name: Mapped[str] = mapped_column(String(128))
    ability: Mapped[int] = mapped_column(Integer)
    x: Mapped[float] = mapped_column(Double)  # position in cells
    y: Mapped[float] = mapped_column(Double)
    battery: Mapped[float] = mapped_column(Double)  # 0 … 1
    distance: Mapped[float] = mapped_column(Double)  # odometer [cells]
    status: Mapped[str] = mapped_column(String(16))  # ROBOT_STATES
    bidder: Mapped[str] = mapped_column(String(16))  # "robot": bids on board; "server"
    paused: Mapped[bool] = mapped_column(Boolean)  # operator's request
    registered_at: Mapped[float] = mapped_column(Double)
    last_seen: Mapped[float] = mapped_column(Double)
    # the transport that owns the id (TRANSPORTS): refused to the other; commands go by it
    transport: Mapped[str] = mapped_column(String(16), default="zmq", server_default="zmq")
    # on a layout (SPEC §10): the node it is at or last left, the node it drives to, and the
    # share of that edge behind it (0 … 1); x, y are then metres. None on the grid.
    node: Mapped[str | None] = mapped_column(String(128))
    next_node: Mapped[str | None] = mapped_column(String(128))
    progress: Mapped[float | None] = mapped_column(Double)
    # its own top speed [m/s] (a VDA 5050 factsheet's speedMax, a robot agent's --speed): on a
    # layout its travel times are those of its speed class; None: the fleet's speed
    speed: Mapped[float | None] = mapped_column(Double)


class Basket(Base):
    """A load carrier that a task moves; it holds parts."""

    __tablename__ = "basket"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    label: Mapped[str] = mapped_column(String(64))
    x: Mapped[int] = mapped_column(Integer)  # where the basket is now
    y: Mapped[int] = mapped_column(Integer)


class Part(Base):
    """Parts in a basket."""

    __tablename__ = "part"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    basket_id: Mapped[int] = mapped_column(ForeignKey("basket.id"), index=True)
    name: Mapped[str] = mapped_column(String(128))
    quantity: Mapped[int] = mapped_column(Integer)


class Task(Base):
    """A transport task (report Eq. 2). ``seq`` is its place in creation order."""

    __tablename__ = "task"
    __table_args__ = (Index("ix_task_status_create", "status", "create_at", "seq"),)

    seq: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    id: Mapped[str] = mapped_column(String(64), unique=True)
    start_x: Mapped[int] = mapped_column(Integer)
    start_y: Mapped[int] = mapped_column(Integer)
    end_x: Mapped[int] = mapped_column(Integer)
    end_y: Mapped[int] = mapped_column(Integer)
    start_station: Mapped[str | None] = mapped_column(String(64))
    end_station: Mapped[str | None] = mapped_column(String(64))
    ability: Mapped[int] = mapped_column(Integer)
    deadline: Mapped[float] = mapped_column(Double)
    create_at: Mapped[float] = mapped_column(Double)
    assign_at: Mapped[float | None] = mapped_column(Double)
    pickup_at: Mapped[float | None] = mapped_column(Double)
    complete_at: Mapped[float | None] = mapped_column(Double)
    ended_at: Mapped[float | None] = mapped_column(Double)  # cancelled or failed
    status: Mapped[str] = mapped_column(String(16))  # TASK_STATES
    robot_id: Mapped[str | None] = mapped_column(ForeignKey("amr.id"), index=True)
    hold_order: Mapped[int | None] = mapped_column(Integer)  # place in the holder's queue
    basket_id: Mapped[int | None] = mapped_column(ForeignKey("basket.id"))
    request: Mapped[str] = mapped_column(Text)  # canonical JSON of the request (idempotency)
    # on a layout: the nodes it starts and ends at (start_x … end_y: their coordinates, rounded,
    # for display); None on the grid
    start_node: Mapped[str | None] = mapped_column(String(128))
    end_node: Mapped[str | None] = mapped_column(String(128))


class AuctionRound(Base):
    """One dispatch round of SPEC §3 on the live state."""

    __tablename__ = "auction_round"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    at: Mapped[float] = mapped_column(Double)
    t: Mapped[int] = mapped_column(Integer)  # service clock [steps]
    lookahead: Mapped[int] = mapped_column(Integer)
    queue: Mapped[int] = mapped_column(Integer)
    dispatcher: Mapped[str] = mapped_column(String(64))  # server-side bidder
    robots: Mapped[int] = mapped_column(Integer)  # eligible robots
    tasks: Mapped[int] = mapped_column(Integer)  # look-ahead set
    bids: Mapped[int] = mapped_column(Integer)
    awards: Mapped[int] = mapped_column(Integer)
    duration_ms: Mapped[float] = mapped_column(Double)


class Bid(Base):
    """A bid that counted in a round: the one each robot keeps under the look-ahead rule."""

    __tablename__ = "bid"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    round_id: Mapped[int] = mapped_column(ForeignKey("auction_round.id"), index=True)
    robot_id: Mapped[str] = mapped_column(String(64))
    task_id: Mapped[str] = mapped_column(String(64))
    level: Mapped[int] = mapped_column(Integer)
    source: Mapped[str] = mapped_column(String(16))  # "robot" or "server"
    won: Mapped[bool] = mapped_column(Boolean)


class Assignment(Base):
    """A task held by a robot, from award (auction or operator) to its end."""

    __tablename__ = "assignment"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    task_id: Mapped[str] = mapped_column(ForeignKey("task.id"), index=True)
    robot_id: Mapped[str] = mapped_column(ForeignKey("amr.id"), index=True)
    round_id: Mapped[int | None] = mapped_column(ForeignKey("auction_round.id"))
    cause: Mapped[str] = mapped_column(String(32))  # "auction" or "operator"
    at: Mapped[float] = mapped_column(Double)
    ended_at: Mapped[float | None] = mapped_column(Double)
    outcome: Mapped[str | None] = mapped_column(
        String(32)
    )  # completed, cancelled, requeued, failed


class Event(Base):
    """The event log: every task transition (time, cause) and what robots and brokers did."""

    __tablename__ = "event"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    at: Mapped[float] = mapped_column(Double)
    kind: Mapped[str] = mapped_column(String(32), index=True)
    task_id: Mapped[str | None] = mapped_column(String(64), index=True)
    robot_id: Mapped[str | None] = mapped_column(String(64))
    from_status: Mapped[str | None] = mapped_column(String(16))
    to_status: Mapped[str | None] = mapped_column(String(16))
    cause: Mapped[str] = mapped_column(String(255))
    detail: Mapped[str | None] = mapped_column(Text)


class ServiceState(Base):
    """Key/value state that must survive a restart: the clock's epoch, K, N, the bidder."""

    __tablename__ = "service_state"

    key: Mapped[str] = mapped_column(String(64), primary_key=True)
    value: Mapped[str] = mapped_column(Text)


class ApiToken(Base):
    """An API or robot token (``service/auth.py``): only its keyed hash is stored."""

    __tablename__ = "api_token"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    name: Mapped[str] = mapped_column(String(128))
    role: Mapped[str] = mapped_column(String(16))  # viewer, operator, admin, robot
    robot_id: Mapped[str | None] = mapped_column(String(64))  # robot tokens: their robot
    hash: Mapped[str] = mapped_column(String(64), unique=True)  # HMAC-SHA256, hex
    hint: Mapped[str] = mapped_column(String(16))  # the first characters, to tell tokens apart
    created_at: Mapped[float] = mapped_column(Double)
    revoked_at: Mapped[float | None] = mapped_column(Double)
    expires_at: Mapped[float | None] = mapped_column(Double)  # None: no expiry


class Audit(Base):
    """The operators' audit log: who did what, when (every state-changing API request)."""

    __tablename__ = "audit"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    at: Mapped[float] = mapped_column(Double, index=True)
    actor: Mapped[str] = mapped_column(String(128))  # the token's name, or "anonymous"
    role: Mapped[str] = mapped_column(String(16))
    action: Mapped[str] = mapped_column(String(16))  # HTTP method
    target: Mapped[str] = mapped_column(String(255))  # the path
    status: Mapped[int] = mapped_column(Integer)  # HTTP status of the answer
    detail: Mapped[str | None] = mapped_column(Text)  # JSON: query, body digest …


class ServiceLease(Base):
    """A named lease (``"dispatcher"``): one server instance dispatches on a database at a time."""

    __tablename__ = "service_lease"

    name: Mapped[str] = mapped_column(String(64), primary_key=True)
    holder: Mapped[str] = mapped_column(String(128))  # host:pid:uuid of the holder
    acquired_at: Mapped[float] = mapped_column(Double)
    renewed_at: Mapped[float] = mapped_column(Double)
    expires_at: Mapped[float] = mapped_column(Double)


#: A layout's JSON runs to hundreds of kilobytes: MariaDB's TEXT holds 64 KiB, LONGTEXT 4 GiB.
LONG_TEXT = Text().with_variant(mysql.LONGTEXT(), "mysql", "mariadb")


class LayoutVersion(Base):
    """A floor layout the service was started on (SPEC §10), one row a version; the newest is
    the current one. ``data``: fleetbid's layout JSON; ``source``: the ``--layout`` it came from."""

    __tablename__ = "layout"

    version: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=False)
    map_id: Mapped[str] = mapped_column(String(128))
    source: Mapped[str] = mapped_column(String(255))
    data: Mapped[str] = mapped_column(LONG_TEXT)
    loaded_at: Mapped[float] = mapped_column(Double)
