"""Controller: the robot agent's connection and lifecycle (the report's AMR Controller).

It connects a DEALER (identity = robot id) to the server's Command broker, registers, and
then sends a heartbeat (position, battery, status, odometer, held task ids) every
``heartbeat_s``. When the server stops answering for ``3 × heartbeat_s`` — a network cut or a
server restart — it registers again with exponential back-off (0.5 s doubling to 10 s); the
``registered`` reply carries the tasks the server has it hold, so nothing is lost or doubled.
Task progress reports are resent until the server acknowledges them.

It wires the Receiver (bids, on the Task and Bidding brokers) and the Driver (motion), and
runs everything in one thread: ZeroMQ sockets are not thread-safe, and one loop keeps the
order of events plain.

With a server key (``--server-key``) every socket is a ZeroMQ CURVE client: the links are
encrypted and only a server holding the matching secret key completes the handshake, so a
robot never registers with an impostor (:mod:`fleetbid.contracts.curve`). Frames above
``protocol.MAX_MESSAGE_BYTES`` drop the connection before they are read into memory.
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import zmq

if TYPE_CHECKING:
    from fleetbid.core.floor import Floor

from fleetbid.contracts import curve, protocol
from fleetbid.contracts.errors import ConfigError
from fleetbid.contracts.protocol import shown
from fleetbid.core.bidders import load_bidder
from fleetbid.robot.backend import LayoutSimBackend, MotionBackend, SimBackend
from fleetbid.robot.driver import Driver
from fleetbid.robot.receiver import Receiver

log = logging.getLogger("fleetbid.robot")

BACKOFF_MIN_S = protocol.BACKOFF_MIN_S
BACKOFF_MAX_S = protocol.BACKOFF_MAX_S
REOPEN_S = 2 * BACKOFF_MAX_S  # not registered this long: a new Command connection


@dataclass(frozen=True)
class RobotConfig:
    """Everything ``fleetbid robot`` can be told."""

    id: str
    server: str = "tcp://127.0.0.1:5555"  # the Command broker
    name: str = ""
    ability: int = 0
    position: tuple[float, float] = (0.0, 0.0)
    policy: Path | None = None  # exported DQN policy; None: the auction rule
    bidder: str = "auction"
    server_bids: bool = False  # a robot that cannot bid: the server bids for it
    driver: str = "sim"
    speed: float = 0.26  # m/s (TurtleBot3)
    cell_size: float = 1.0  # m
    heartbeat_s: float = 1.0
    seed: int = 0
    parent_pid: int | None = None  # stop when this process is gone (agents a demo started)
    log_level: str = "INFO"
    token: str | None = field(default=None, repr=False)  # the robot's token (--auth tokens)
    # CURVE (curve.load_public / load_secret): the server's public key; the robot's key pair
    # (None with a server key: a fresh pair at start)
    server_key: bytes | None = None
    client_keys: tuple[bytes, bytes] | None = field(default=None, repr=False)
    max_message_bytes: int = protocol.MAX_MESSAGE_BYTES
    node: str | None = None  # on a layout: the node it starts at (default: nearest position)

    def __post_init__(self) -> None:
        if not protocol.valid_id(self.id):
            raise ConfigError(
                "--id",
                "must be 1 to 64 characters, none a control character, not only dots: "
                + shown(self.id),
            )
        if self.client_keys is not None and self.server_key is None:
            raise ConfigError("--client-key", "needs --server-key (the server's public key)")
        if self.max_message_bytes < 1024:
            raise ConfigError("max_message_bytes", f"must be >= 1024, got {self.max_message_bytes}")
        if not self.server.startswith(("tcp://", "ipc://", "inproc://")):
            raise ConfigError("--server", f"expected tcp://HOST:PORT, got {self.server!r}")
        if self.server.startswith("tcp://") and ":" not in self.server[len("tcp://") :]:
            object.__setattr__(self, "server", f"{self.server}:5555")
        if self.ability not in (0, 1, 2):
            raise ConfigError("--ability", f"must be 0, 1 or 2, got {self.ability}")
        if self.driver != "sim":
            raise ConfigError("--driver", f"unknown driver {self.driver!r} (known: sim)")
        if self.speed <= 0:
            raise ConfigError("--speed", f"must be > 0, got {self.speed}")
        if self.cell_size <= 0:
            raise ConfigError("--cell-size", f"must be > 0, got {self.cell_size}")
        if self.heartbeat_s <= 0:
            raise ConfigError("--heartbeat", f"must be > 0, got {self.heartbeat_s}")


class Controller:
    def __init__(self, cfg: RobotConfig, backend: MotionBackend | None = None) -> None:
        self.cfg = cfg
        self._own_backend = backend is None
        self.backend: MotionBackend = backend or SimBackend(cfg.position, cfg.speed, cfg.cell_size)
        self.floor: Floor | None = None  # the server's layout, once it has told (SPEC §10)
        self.layout_key: tuple[object, int | None] | None = None
        self.bidder = load_bidder(cfg.bidder, cfg.policy)
        self.driver = Driver(self.backend)
        self.receiver = Receiver(cfg.id, cfg.ability, self.bidder, cfg.seed)
        self.registered = False
        self.removed = False
        self.heartbeat_s = cfg.heartbeat_s
        self.odometer = 0.0
        self._odometer_base = 0.0
        self.unacked: dict[tuple[str, str], protocol.TaskUpdate] = {}
        self.completed: list[str] = []
        self.broadcasts = 0  # valid messages heard on the Task broker
        self._last_pos = self.backend.position()
        self._stop = threading.Event()
        self._ctx: zmq.Context[zmq.Socket[bytes]] | None = None
        self._cmd: zmq.Socket[bytes] | None = None
        self._sub: zmq.Socket[bytes] | None = None
        self._push: zmq.Socket[bytes] | None = None
        self._endpoints: tuple[str, str] | None = None
        self._cmd_opened = 0.0
        self._keys = cfg.client_keys
        if cfg.server_key is not None and self._keys is None:
            self._keys = zmq.curve_keypair()  # one pair for all three sockets

    # ------------------------------------------------------------------ sockets

    def _socket(self, kind: int) -> zmq.Socket[bytes]:
        assert self._ctx is not None
        sock = self._ctx.socket(kind)
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.MAXMSGSIZE, self.cfg.max_message_bytes)
        if self.cfg.server_key is not None:
            curve.make_client(sock, self.cfg.server_key, self._keys)
        return sock

    def _open(self) -> None:
        self._ctx = zmq.Context()
        self._open_command()

    def _open_command(self) -> None:
        """A new DEALER on the Command broker (replacing the old one): ZeroMQ does not
        reconnect a socket whose CURVE handshake the server refused (a key not yet on its
        allow-list), so one that has heard nothing for :data:`REOPEN_S` starts afresh."""
        if self._cmd is not None:
            self._cmd.close(0)
        self._cmd_opened = time.monotonic()
        cmd = self._socket(zmq.DEALER)
        cmd.setsockopt(zmq.IDENTITY, self.cfg.id.encode())
        cmd.setsockopt(zmq.IMMEDIATE, 1)
        cmd.setsockopt(zmq.RECONNECT_IVL, int(BACKOFF_MIN_S * 1000))
        cmd.setsockopt(zmq.RECONNECT_IVL_MAX, int(BACKOFF_MAX_S * 1000))
        cmd.connect(self.cfg.server)
        self._cmd = cmd

    def _connect_brokers(self, task_ep: str, bidding_ep: str) -> None:
        if self._endpoints == (task_ep, bidding_ep):
            return
        assert self._ctx is not None
        for sock in (self._sub, self._push):
            if sock is not None:
                sock.close(0)
        sub = self._socket(zmq.SUB)
        sub.setsockopt(zmq.SUBSCRIBE, b"")
        sub.connect(task_ep)
        push = self._socket(zmq.PUSH)
        push.setsockopt(zmq.IMMEDIATE, 1)
        push.connect(bidding_ep)
        self._sub, self._push = sub, push
        self._endpoints = (task_ep, bidding_ep)

    def _close(self) -> None:
        for sock in (self._cmd, self._sub, self._push):
            if sock is not None:
                sock.close(0)
        if self._ctx is not None:
            self._ctx.term()
        self._cmd = self._sub = self._push = None
        self._ctx = None
        self._endpoints = None

    def _signed(self, msg: protocol.BaseModel) -> bytes:
        """The message with the robot's token, when it has one (every robot → server one)."""
        if self.cfg.token:
            msg = msg.model_copy(update={"token": self.cfg.token})
        return protocol.encode(msg)

    def _send(self, msg: protocol.BaseModel) -> None:
        if self._cmd is None:
            return
        # Not connected: dropped; heartbeats and unacknowledged reports are sent again.
        with contextlib.suppress(zmq.Again):
            self._cmd.send(self._signed(msg), zmq.NOBLOCK)

    # ------------------------------------------------------------------ messages

    def _status(self) -> str:
        return "paused" if self.driver.paused else ("busy" if self.driver.busy else "idle")

    def _register(self) -> None:
        pos = self.backend.position()
        node = self.cfg.node
        if isinstance(self.backend, LayoutSimBackend):
            node = self.backend.place()[0]
        self._send(
            protocol.Register(
                robot=self.cfg.id,
                name=self.cfg.name or self.cfg.id,
                ability=self.cfg.ability,
                position=pos,
                battery=self.backend.battery(),
                bidder="server" if self.cfg.server_bids else "robot",
                node=node,  # None: left out of the message (the grid's)
                speed=self.cfg.speed,
            )
        )

    def _heartbeat(self) -> None:
        node: str | None = None
        nxt: str | None = None
        share: float | None = None
        if isinstance(self.backend, LayoutSimBackend):
            node, nxt, share = self.backend.place()
        self._send(
            protocol.Heartbeat(
                robot=self.cfg.id,
                position=self.backend.position(),
                battery=self.backend.battery(),
                status=self._status(),  # type: ignore[arg-type]
                distance=self.odometer,
                tasks=self.driver.held_ids,
                node=node,  # on a layout only: None is left out of the message
                next_node=nxt,
                progress=share,
            )
        )
        for update in list(self.unacked.values()):
            self._send(update)

    def _not_done(self, tasks: list[protocol.TaskInfo]) -> list[protocol.TaskInfo]:
        """The server's list without the tasks this robot has completed but whose report the
        server has not stored yet (it resends it): a sync raced by a report that was lost, e.g.
        in a database outage, would have the robot drive a finished task again (issue 8)."""
        return [t for t in tasks if (t.id, "completed") not in self.unacked]

    def _on_command(self, frame: bytes) -> None:
        try:
            msg = protocol.parse_server_message(frame)
        except protocol.BadMessage as exc:
            log.warning("dropped a message from the server (%s)", shown(exc, 200))
            return
        if isinstance(msg, protocol.Registered):
            if msg.layout is not None:
                self._use_layout(msg.layout, msg.layout_version, msg.step_speed)
            self.registered = True
            self.heartbeat_s = min(self.cfg.heartbeat_s, msg.heartbeat_s)
            self._connect_brokers(msg.task_endpoint, msg.bidding_endpoint)
            self.driver.sync(self._not_done(msg.tasks))
            if msg.paused:
                self.driver.pause()
            else:
                self.driver.resume()
            log.info("%s: registered, holding %d task(s)", self.cfg.id, len(msg.tasks))
        elif isinstance(msg, protocol.Assign):
            log.info(
                "%s: assigned %s %s -> %s",
                self.cfg.id,
                shown(msg.task.id),
                msg.task.start,
                msg.task.end,
            )
            self.driver.assign(msg.task)
        elif isinstance(msg, protocol.Cancel):
            log.info("%s: drop %s (%s)", self.cfg.id, shown(msg.task), shown(msg.reason, 200))
            self.driver.cancel(msg.task)
        elif isinstance(msg, protocol.Sync):
            self.driver.sync(self._not_done(msg.tasks))
            if msg.paused:
                self.driver.pause()
        elif isinstance(msg, protocol.Pause):
            self.driver.pause()
        elif isinstance(msg, protocol.Resume):
            self.driver.resume()
        elif isinstance(msg, protocol.UpdateAck):
            self.unacked.pop((msg.task, msg.event), None)
        elif isinstance(msg, protocol.Error):
            if msg.reregister:
                self.registered = False
            else:
                log.warning("%s: %s; stopping", self.cfg.id, shown(msg.reason, 200))
                self.removed = True
                self._stop.set()

    def _use_layout(
        self, data: dict[str, object], version: int | None, step_speed: float | None = None
    ) -> None:
        """The server runs on a layout: drive it with a :class:`LayoutSimBackend` (the
        simulated robot only; a backend given to the controller stays), placed at ``--node``
        at the first registration, else at the node it stands at or nearest its position.
        Its floor counts steps on the server's clock (1 m at ``step_speed``), so that its
        on-board bids are travel times at its own ``--speed`` in the server's steps."""
        if self.cfg.driver != "sim" or self._own_backend is False:
            return
        if self.floor is not None and self.layout_key == (data.get("map_id"), version):
            return
        from fleetbid.core.floor import Floor
        from fleetbid.core.layout import LayoutError, read_json

        try:
            floor = Floor.from_layout(read_json(data), self.cfg.speed, step_speed=step_speed)
        except LayoutError as exc:
            log.warning("%s: cannot use the server's layout (%s)", self.cfg.id, shown(exc, 200))
            return
        index = floor.layout.index
        old = self.backend
        start: int | None = None
        if isinstance(old, LayoutSimBackend):
            start = index.get(old.place()[0])
        elif self.floor is None and self.cfg.node is not None:
            start = index.get(self.cfg.node)
        if start is None:
            x, y = old.position()
            xy = floor.layout.xy
            start = int(((xy[:, 0] - x) ** 2 + (xy[:, 1] - y) ** 2).argmin())
        backend = LayoutSimBackend(floor, start, self.cfg.speed)
        self.driver.use_floor(backend)
        self._odometer_base = self.odometer
        self.backend = backend
        self.floor = floor
        self.layout_key = (data.get("map_id"), version)
        self._last_pos = backend.position()
        log.info(
            "%s: on layout %s (version %s) at node %s",
            self.cfg.id,
            shown(floor.map_id),
            version,
            shown(floor.layout.nodes[start].id),
        )

    def _on_broadcast(self, frame: bytes) -> None:
        try:
            msg = protocol.parse_server_message(frame)
        except protocol.BadMessage as exc:
            log.warning("dropped a broadcast (%s)", shown(exc, 200))
            return
        self.broadcasts += 1
        if isinstance(msg, protocol.Announce):
            if not self.registered or self.cfg.server_bids or self.driver.paused:
                return
            if self.floor is not None and self.driver.on_layout:
                bid = self.receiver.on_announce_layout(
                    msg, self.floor, self.driver.effective_node(), len(self.driver.tasks)
                )
            else:
                bid = self.receiver.on_announce(
                    msg, self.driver.effective_position(), len(self.driver.tasks)
                )
            if bid is not None and self._push is not None:
                with contextlib.suppress(zmq.Again):
                    self._push.send(self._signed(bid), zmq.NOBLOCK)
        elif isinstance(msg, protocol.Result):
            self.receiver.on_result(msg)

    # ------------------------------------------------------------------ the loop

    def stop(self) -> None:
        self._stop.set()

    def run(self) -> None:
        """Run until :meth:`stop` (or removal by the server)."""
        self._open()
        backoff = BACKOFF_MIN_S
        now = time.monotonic()
        next_register = now
        next_heartbeat = now
        last_heard = now
        next_parent_check = now + 1.0
        try:
            while not self._stop.is_set():
                poller = zmq.Poller()
                assert self._cmd is not None
                poller.register(self._cmd, zmq.POLLIN)
                if self._sub is not None:
                    poller.register(self._sub, zmq.POLLIN)
                events = dict(poller.poll(10))
                if self._cmd in events:
                    while True:
                        try:
                            frame = self._cmd.recv(zmq.NOBLOCK)
                        except zmq.Again:
                            break
                        last_heard = time.monotonic()
                        was = self.registered
                        self._on_command(frame)
                        if self.registered and not was:
                            backoff = BACKOFF_MIN_S
                            next_heartbeat = time.monotonic()
                if self._sub is not None and self._sub in events:
                    while True:
                        try:
                            frame = self._sub.recv(zmq.NOBLOCK)
                        except zmq.Again:
                            break
                        self._on_broadcast(frame)
                self._drive()
                now = time.monotonic()
                if self.registered:
                    if now - last_heard > 3 * self.heartbeat_s:
                        log.warning("%s: server silent; registering again", self.cfg.id)
                        self.registered = False
                        next_register = now
                    elif now >= next_heartbeat:
                        self._heartbeat()
                        next_heartbeat = now + self.heartbeat_s
                if self.cfg.parent_pid is not None and now >= next_parent_check:
                    next_parent_check = now + 1.0
                    if os.getppid() != self.cfg.parent_pid:
                        log.warning(
                            "%s: the process that started it is gone; stopping", self.cfg.id
                        )
                        break
                if not self.registered and now >= next_register:
                    if now - max(last_heard, self._cmd_opened) > REOPEN_S:
                        self._open_command()  # the register below waits for the connection
                        next_register = now + BACKOFF_MIN_S
                        continue
                    self._register()
                    next_register = now + backoff
                    backoff = min(backoff * 2, BACKOFF_MAX_S)
        finally:
            self.backend.stop()
            self._close()

    def _drive(self) -> None:
        for task_id, event in self.driver.step():
            log.info("%s: %s %s", self.cfg.id, event, shown(task_id))
            why = dict(self.driver.failed).get(task_id, "") if event == "failed" else ""
            update = protocol.TaskUpdate(
                robot=self.cfg.id,
                task=task_id,
                event=event,  # type: ignore[arg-type]
                position=self.backend.position(),
                reason=why,
            )
            self.unacked[(task_id, event)] = update
            self._send(update)
            if event == "completed":
                self.completed.append(task_id)
        pos = self.backend.position()
        if isinstance(self.backend, LayoutSimBackend):  # metres along the edges driven
            self.odometer = self._odometer_base + self.backend.metres
        else:
            self.odometer += abs(pos[0] - self._last_pos[0]) + abs(pos[1] - self._last_pos[1])
        self._last_pos = pos


def run_robot(cfg: RobotConfig) -> None:
    """Run one robot agent in this process until SIGINT or SIGTERM."""
    import signal

    logging.basicConfig(
        level=cfg.log_level, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    controller = Controller(cfg)

    def _term(_signum: int, _frame: object) -> None:
        controller.stop()

    signal.signal(signal.SIGTERM, _term)
    signal.signal(signal.SIGINT, _term)
    controller.run()
