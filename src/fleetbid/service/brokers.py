"""The report's Task, Bidding and Command brokers on ZeroMQ (no external broker process).

One thread owns the three sockets (ZeroMQ sockets are not thread-safe): it receives and
validates robots' messages, hands them to the AMR and Task handlers and the auctioneer, and
sends what other threads queued with :meth:`Brokers.send` and :meth:`Brokers.publish`.

- Command broker: ROUTER on ``command_port``; robots connect a DEALER whose identity is their id.
- Task broker: PUB on ``task_port`` (round announcements and results to every robot).
- Bidding broker: PULL on ``bidding_port`` (robots' bids).

A message that is not JSON, has another protocol version or does not fit the schema of
:mod:`fleetbid.contracts.protocol` is dropped, logged and counted (``/api/health``); the server
keeps serving. With ``--auth tokens`` so is a message whose ``token`` is not the robot's own
(reason ``auth``).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import TYPE_CHECKING

import zmq
from pydantic import BaseModel

from fleetbid.contracts import protocol
from fleetbid.service import robots, tasks
from fleetbid.service.db_health import is_unavailable, outage_log
from fleetbid.service.errors import Invalid, ServiceError
from fleetbid.service.robots import HeartbeatBuffer, Report, flush_heartbeats
from fleetbid.service.tasks import log_event

if TYPE_CHECKING:
    from fleetbid.service.auth import Authenticator
    from fleetbid.service.fleet import Fleet

log = logging.getLogger("fleetbid.service.brokers")

POLL_MS = 5


class BindError(OSError):
    """A broker's port cannot be bound (``broker``: command, task or bidding)."""

    def __init__(self, broker: str, port: int, reason: str) -> None:
        super().__init__(f"the {broker} broker cannot listen on port {port} ({reason})")
        self.broker = broker
        self.port = port


class Brokers:
    """The three brokers; ``auth`` checks robots' tokens, ``on_bid`` takes every valid bid
    (the auctioneer's :meth:`~fleetbid.service.auctioneer.Auctioneer.receive_bid`)."""

    def __init__(
        self,
        fleet: Fleet,
        auth: Authenticator,
        on_bid: Callable[[protocol.BidMsg], object],
    ) -> None:
        self.fleet = fleet
        self.auth = auth
        self.on_bid = on_bid
        self.heartbeats = HeartbeatBuffer()
        self.received = 0
        self.rejected = 0
        self.rejected_by_reason: Counter[str] = Counter()
        self.endpoints = {"command": "", "task": "", "bidding": ""}
        self.running = False
        self._outbox: queue.SimpleQueue[tuple[bytes | None, bytes]] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._ctx: zmq.Context[zmq.Socket[bytes]] | None = None
        self._sockets: dict[str, zmq.Socket[bytes]] = {}

    # ------------------------------------------------------------------ life cycle

    def _bind(self, sock: zmq.Socket[bytes], port: int) -> str:
        host = self.fleet.settings.host
        addr = "*" if host in ("0.0.0.0", "") else host
        if port == 0:
            port = sock.bind_to_random_port(f"tcp://{addr}")
        else:
            sock.bind(f"tcp://{addr}:{port}")
        shown = "127.0.0.1" if addr == "*" else addr
        return f"tcp://{shown}:{port}"

    def start(self) -> None:
        """Bind the sockets (so a taken port fails here, in the caller) and start the thread."""
        st = self.fleet.settings
        self._ctx = zmq.Context()
        cmd = self._ctx.socket(zmq.ROUTER)
        cmd.setsockopt(zmq.ROUTER_HANDOVER, 1)
        pub = self._ctx.socket(zmq.PUB)
        bids = self._ctx.socket(zmq.PULL)
        for sock in (cmd, pub, bids):
            sock.setsockopt(zmq.LINGER, 0)
        wanted = (
            ("command", cmd, st.command_port),
            ("task", pub, st.task_port),
            ("bidding", bids, st.bidding_port),
        )
        for name, sock, port in wanted:
            try:
                self.endpoints[name] = self._bind(sock, port)
            except zmq.ZMQError as exc:
                for s in (cmd, pub, bids):
                    s.close(0)
                raise BindError(name, port, exc.strerror.split(" (addr=")[0]) from None
        self._sockets = {"command": cmd, "task": pub, "bidding": bids}
        self._stop.clear()
        self.running = True
        self._thread = threading.Thread(target=self._run, name="fleetbid-brokers", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        self.running = False
        for sock in self._sockets.values():
            sock.close(0)
        self._sockets = {}
        if self._ctx is not None:
            self._ctx.term()
            self._ctx = None

    # ------------------------------------------------------------------ sending (any thread)

    def send(self, robot_id: str, msg: BaseModel) -> None:
        """Queue a command for one robot (dropped by ZeroMQ if the robot is not connected)."""
        self._outbox.put((robot_id.encode(), protocol.encode(msg)))

    def publish(self, msg: BaseModel) -> None:
        """Queue a message for every robot on the Task broker."""
        self._outbox.put((None, protocol.encode(msg)))

    # ------------------------------------------------------------------ the thread

    def _run(self) -> None:
        cmd, pub, bids = self._sockets["command"], self._sockets["task"], self._sockets["bidding"]
        poller = zmq.Poller()
        poller.register(cmd, zmq.POLLIN)
        poller.register(bids, zmq.POLLIN)
        flush_every = min(0.25, self.fleet.settings.heartbeat_timeout_s / 4)
        next_flush = time.monotonic() + flush_every
        while not self._stop.is_set():
            try:
                events = dict(poller.poll(POLL_MS))
                if cmd in events:
                    for _ in range(1000):
                        try:
                            frames = cmd.recv_multipart(zmq.NOBLOCK)
                        except zmq.Again:
                            break
                        self._on_command(frames)
                if bids in events:
                    for _ in range(10000):
                        try:
                            frame = bids.recv(zmq.NOBLOCK)
                        except zmq.Again:
                            break
                        self._on_bid(frame)
                if time.monotonic() >= next_flush:
                    next_flush = time.monotonic() + flush_every
                    flush_heartbeats(self.fleet, self.heartbeats, self.send)
                self._drain(cmd, pub)
            except Exception as exc:  # keep serving whatever one message did
                if is_unavailable(exc):  # a database outage: the robots resend (issue 8)
                    self.fleet.db_failed_at = time.time()
                    outage_log.warn("the brokers", exc)
                    continue
                log.exception("brokers: error while handling messages")
                self.rejected_by_reason["handler_error"] += 1

    def _drain(self, cmd: zmq.Socket[bytes], pub: zmq.Socket[bytes]) -> None:
        while True:
            try:
                ident, frame = self._outbox.get_nowait()
            except queue.Empty:
                return
            try:
                if ident is None:
                    pub.send(frame, zmq.NOBLOCK)
                else:
                    cmd.send_multipart([ident, frame], zmq.NOBLOCK)
            except zmq.ZMQError:
                pass  # unreachable peer: it re-syncs when it reconnects

    def _reject(self, reason: str, detail: str, sender: str) -> None:
        self.rejected += 1
        self.rejected_by_reason[reason] += 1
        log.warning("brokers: dropped a message from %s (%s: %s)", sender, reason, detail)
        try:
            with self.fleet.writing() as s:
                log_event(
                    s,
                    self.fleet.now(),
                    "broker_rejected",
                    f"{reason}: {detail}",
                    robot=sender[:64] if sender != "?" else None,
                )
        except Exception:
            log.exception("brokers: cannot log a rejected message")

    def _on_bid(self, frame: bytes) -> None:
        self.received += 1
        try:
            msg = protocol.parse_robot_message(frame)
        except protocol.BadMessage as exc:
            self._reject(exc.reason, exc.detail, "bidding")
            return
        if not isinstance(msg, protocol.BidMsg):
            self._reject("invalid", f"{msg.type} on the bidding socket", msg.robot)
            return
        if not self._authentic(msg):
            return
        self.on_bid(msg)

    def _on_command(self, frames: list[bytes]) -> None:
        self.received += 1
        if len(frames) != 2:
            self._reject("malformed", f"expected 1 frame, got {len(frames) - 1}", "?")
            return
        ident, frame = frames
        sender = ident.decode(errors="replace")
        try:
            msg = protocol.parse_robot_message(frame)
        except protocol.BadMessage as exc:
            self._reject(exc.reason, exc.detail, sender)
            return
        if not self._authentic(msg):
            return
        if isinstance(msg, protocol.BidMsg):
            self.on_bid(msg)
            return
        if msg.robot != sender:
            self._reject("invalid", f"robot {msg.robot!r} sent with identity {sender!r}", sender)
            return
        try:
            self._handle(ident, msg)
        except ServiceError as exc:  # e.g. deregister of an unknown robot, an off-grid register
            self._reject("invalid", exc.message, sender)

    def _authentic(
        self,
        msg: protocol.Register
        | protocol.Heartbeat
        | protocol.TaskUpdate
        | protocol.Deregister
        | protocol.BidMsg,
    ) -> bool:
        """With ``--auth tokens``: is ``msg.token`` the token of the robot it claims to be?
        If not, the message is dropped and counted as ``auth`` (the token is never logged)."""
        if self.auth.robot_ok(msg.robot, msg.token):
            return True
        why = "no robot token" if not msg.token else "a token that is not this robot's"
        self._reject("auth", f"{msg.type} for {msg.robot!r} with {why}", msg.robot)
        return False

    def _reply(self, ident: bytes, msg: BaseModel) -> None:
        self._outbox.put((ident, protocol.encode(msg)))

    def _handle(
        self,
        ident: bytes,
        msg: protocol.Register | protocol.Heartbeat | protocol.TaskUpdate | protocol.Deregister,
    ) -> None:
        fleet = self.fleet
        if isinstance(msg, protocol.Register):
            _, held, paused = robots.register(
                fleet, msg.robot, msg.name, msg.ability, msg.position, msg.battery, msg.bidder
            )
            self._reply(
                ident,
                protocol.Registered(
                    robot=msg.robot,
                    task_endpoint=self.endpoints["task"],
                    bidding_endpoint=self.endpoints["bidding"],
                    heartbeat_s=fleet.settings.heartbeat_timeout_s / 4,
                    paused=paused,
                    tasks=held,
                ),
            )
        elif isinstance(msg, protocol.Heartbeat):
            try:
                robots.check_position(fleet, msg.position)
            except Invalid as exc:
                self._reject("invalid", exc.message, msg.robot)
                return
            self.heartbeats.put(
                msg.robot,
                Report(msg.position, msg.battery, msg.status, msg.distance, fleet.now(), msg.tasks),
            )
            self._reply(ident, protocol.HeartbeatAck())
        elif isinstance(msg, protocol.TaskUpdate):
            if msg.position is not None:
                pass  # the next heartbeat carries it
            ok = tasks.progress(fleet, msg.robot, msg.task, msg.event, msg.reason)
            if not ok:
                self._reply(ident, protocol.Cancel(task=msg.task, reason="not held by this robot"))
            self._reply(ident, protocol.UpdateAck(task=msg.task, event=msg.event))
        elif isinstance(msg, protocol.Deregister):
            robots.remove(fleet, msg.robot)

    def health(self) -> dict[str, object]:
        return {
            "running": self.running,
            **self.endpoints,
            "received": self.received,
            "rejected": self.rejected,
            "rejected_by_reason": dict(self.rejected_by_reason),
        }
