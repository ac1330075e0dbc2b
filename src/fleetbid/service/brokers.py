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

Dropping is cheap, so that a flood of junk cannot stop the fleet (fleet service hardening):
a dropped message is counted in memory (per reason and per sender, :meth:`Brokers.health`);
the first few of each reason in an interval (``--zmq-reject-log-s``) are logged, escaped, and
at the end of the interval one WARNING line per reason and one ``broker_rejected`` event row
sum up the rest. No database work happens for a dropped message but the token check. Each
Command broker connection (identity) has a budget (``--zmq-peer-rate``, ``--zmq-peer-burst``):
beyond it its messages are dropped unread (``throttled``). The Bidding broker's PULL socket
does not tell its connections apart, only their address: an address that sent nothing valid
for a while and spent its budget of dropped messages has its further bids dropped unread.
The sockets are read in turns, in short slices, and ZeroMQ queues each connection on its own,
so a flooding connection cannot starve the heartbeats of the others. Frames above
``--zmq-max-message-bytes`` make ZeroMQ drop the connection before the frame is in memory.

With ``--curve-secret-key`` the three sockets are ZeroMQ CURVE servers (encrypted links, the
robots authenticate the server); with ``--curve-clients`` only the listed robots' keys are let
in (:mod:`fleetbid.contracts.curve`).
"""

from __future__ import annotations

import logging
import queue
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable, Hashable
from typing import TYPE_CHECKING

import zmq
from pydantic import BaseModel

from fleetbid.contracts import curve, protocol
from fleetbid.contracts.errors import ConfigError
from fleetbid.contracts.protocol import shown
from fleetbid.service import robots, tasks
from fleetbid.service.db_health import is_unavailable, outage_log
from fleetbid.service.errors import Invalid, ServiceError
from fleetbid.service.robots import HeartbeatBuffer, Report, flush_heartbeats
from fleetbid.service.settings import WILDCARD_HOSTS
from fleetbid.service.tasks import log_event

if TYPE_CHECKING:
    from fleetbid.service.auth import Authenticator
    from fleetbid.service.fleet import Fleet

log = logging.getLogger("fleetbid.service.brokers")

POLL_MS = 5
SLICE_S = 0.05  # the longest read of the sockets before heartbeats are flushed and replies sent
BATCH = 64  # messages read from one socket before the other's turn
SAMPLES = 5  # dropped messages of one reason logged in full per interval
MAX_SENDERS = 1000  # senders counted by name; the rest as "(others)"
BID_QUIET_S = 2.0  # an address that sent a valid bid this recently is never dropped unread
ALLOW_LIST_S = 2.0  # the CURVE allow-list folder is read again this often
LOOKUP_RATE, LOOKUP_BURST = 20.0, 50  # token look-ups per s per sender (pairs not seen valid)
VERIFIED_S = 5.0  # a (robot, token) pair seen valid is not charged to that budget this long


def machine_address() -> str:
    """This machine's address on its default route (no packet is sent), else its host name's."""
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.connect(("192.0.2.1", 9))  # TEST-NET-1: only a route lookup
            return str(s.getsockname()[0])
    except OSError:
        try:
            return socket.gethostbyname(socket.gethostname())
        except OSError:
            return "127.0.0.1"


def advertised_host(host: str, advertise_host: str | None) -> tuple[str, bool]:
    """``(address, guessed)``: what robots are told to connect to for a bind on ``host``;
    ``guessed`` when ``host`` is a wildcard and no advertise host was given."""
    if advertise_host:
        return advertise_host, False
    if host in WILDCARD_HOSTS:
        return machine_address(), True
    return host, False


def _raw(ident: bytes) -> str:
    return ident.decode(errors="backslashreplace")


def _tcp(host: str, port: int) -> str:
    return f"tcp://[{host}]:{port}" if ":" in host else f"tcp://{host}:{port}"


class Budget:
    """Token buckets per key: ``rate`` per second up to ``burst`` (``rate`` 0: no limit);
    at most ``max_keys`` keys are kept (full buckets are forgotten first)."""

    def __init__(self, rate: float, burst: int, max_keys: int = 10000) -> None:
        self.rate = rate
        self.burst = float(burst)
        self.max_keys = max_keys
        self._buckets: dict[Hashable, list[float]] = {}

    def _level(self, key: Hashable, now: float) -> list[float]:
        bucket = self._buckets.get(key)
        if bucket is None:
            if len(self._buckets) >= self.max_keys:
                self._prune(now)
            bucket = self._buckets[key] = [self.burst, now]
        else:
            bucket[0] = min(self.burst, bucket[0] + (now - bucket[1]) * self.rate)
            bucket[1] = now
        return bucket

    def _prune(self, now: float) -> None:
        full = [
            k
            for k, (tokens, at) in self._buckets.items()
            if tokens + (now - at) * self.rate >= self.burst
        ]
        for k in full:
            del self._buckets[k]
        if len(self._buckets) >= self.max_keys:
            self._buckets.clear()

    def take(self, key: Hashable, now: float) -> bool:
        """Spend one token of ``key``; ``False`` when there is none left."""
        if self.rate <= 0:
            return True
        bucket = self._level(key, now)
        if bucket[0] >= 1.0:
            bucket[0] -= 1.0
            return True
        return False

    def spent(self, key: Hashable, now: float) -> bool:
        """Has ``key`` no token left (without spending one)?"""
        return self.rate > 0 and key in self._buckets and self._level(key, now)[0] < 1.0


class Rejections:
    """Dropped messages, counted in memory and logged sampled: the first :data:`SAMPLES` of a
    reason in an interval in full, then one summary line per reason and interval."""

    def __init__(self, every_s: float) -> None:
        self.every_s = every_s
        self.total = 0
        self.by_reason: Counter[str] = Counter()
        self.by_sender: Counter[str] = Counter()
        self._window: Counter[str] = Counter()
        self._window_senders: dict[str, Counter[str]] = {}
        self._logged: Counter[str] = Counter()
        self.window_start = time.monotonic()

    def add(self, reason: str, detail: str, sender: str) -> None:
        self.total += 1
        self.by_reason[reason] += 1
        name = sender  # escaped where shown (health, log lines)
        if name not in self.by_sender and len(self.by_sender) >= MAX_SENDERS:
            name = "(others)"
        self.by_sender[name] += 1
        self._window[reason] += 1
        senders = self._window_senders.get(reason)
        if senders is None:
            senders = self._window_senders[reason] = Counter()
        if name in senders or len(senders) < 100:
            senders[name] += 1
        if self._logged[reason] < SAMPLES:
            self._logged[reason] += 1
            log.warning(
                "brokers: dropped a message from %s (%s: %s)",
                shown(name, 66),
                reason,
                shown(detail, 200),
            )

    def top_senders(self, n: int = 20) -> dict[str, int]:
        """The ``n`` senders with the most dropped messages, their names escaped."""
        return {shown(k, 66): v for k, v in self.by_sender.most_common(n)}

    def due(self, now: float) -> bool:
        return now - self.window_start >= self.every_s

    def summary(self, now: float) -> dict[str, object] | None:
        """End the interval: log one line per reason; ``None`` if nothing was dropped, else
        what the event row records."""
        window, senders, logged = self._window, self._window_senders, self._logged
        seconds = now - self.window_start
        self._window, self._window_senders, self._logged = Counter(), {}, Counter()
        self.window_start = now
        if not window:
            return None
        top: dict[str, dict[str, int]] = {}
        for reason, count in sorted(window.items()):
            top[reason] = {
                shown(k, 66): v for k, v in senders.get(reason, Counter()).most_common(3)
            }
            if count > logged[reason]:
                log.warning(
                    "brokers: dropped %d message(s) (%s) in the last %.0f s, %d logged; "
                    "most from %s",
                    count,
                    reason,
                    seconds,
                    logged[reason],
                    ", ".join(f"{k} ({v})" for k, v in top[reason].items()),
                )
        return {"seconds": round(seconds, 1), "dropped": dict(window), "senders": top}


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
        st = fleet.settings
        self.rejections = Rejections(st.zmq_reject_log_s)
        self.rejected_by_reason = self.rejections.by_reason
        self._peers = Budget(st.zmq_peer_rate, st.zmq_peer_burst)  # per Command identity
        self._bid_junk = Budget(st.zmq_peer_rate, st.zmq_peer_burst)  # per Bidding address
        self._bid_ok_at: dict[str, float] = {}
        # Token checks that may need the database (a pair not seen valid lately) per sender:
        # a flood of made-up tokens is refused without a look-up beyond this budget.
        self._lookups = Budget(LOOKUP_RATE, LOOKUP_BURST)
        self._verified: dict[tuple[str, str], float] = {}  # (robot, token) → valid until
        self.endpoints = {"command": "", "task": "", "bidding": ""}  # what robots are told
        self.bound = {"command": "", "task": "", "bidding": ""}  # what the sockets listen on
        self.timing = {"read_max_s": 0.0, "flush_max_s": 0.0}  # the longest turn's parts
        self._zap: object | None = None
        self._allowed: frozenset[bytes] = frozenset()
        self._allowed_at = 0.0
        self.running = False
        self._outbox: queue.SimpleQueue[tuple[bytes | None, bytes]] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._ctx: zmq.Context[zmq.Socket[bytes]] | None = None
        self._sockets: dict[str, zmq.Socket[bytes]] = {}

    # ------------------------------------------------------------------ life cycle

    @property
    def rejected(self) -> int:
        return self.rejections.total

    def _bind(self, sock: zmq.Socket[bytes], port: int, advertise: str) -> tuple[str, str]:
        host = self.fleet.settings.host
        addr = "*" if host in WILDCARD_HOSTS else host
        if port == 0:
            port = sock.bind_to_random_port(f"tcp://{addr}")
        else:
            sock.bind(f"tcp://{addr}:{port}")
        return f"tcp://{addr}:{port}", _tcp(advertise, port)

    def _curve(self, ctx: zmq.Context[zmq.Socket[bytes]]) -> tuple[bytes, bytes] | None:
        """The server's CURVE key pair, and the allow-list's ZAP handler started (``None``:
        CURVE is off)."""
        st = self.fleet.settings
        if st.curve_secret_key is None:
            return None
        if not curve.available():
            raise ConfigError("--curve-secret-key", "this libzmq has no CURVE support")
        keys = curve.load_secret(st.curve_secret_key, "--curve-secret-key")
        if st.curve_clients is not None:
            from zmq.auth.thread import ThreadAuthenticator

            self._allowed = curve.load_allowed(st.curve_clients)
            self._allowed_at = time.monotonic()
            zap = ThreadAuthenticator(ctx, log=logging.getLogger("fleetbid.service.zap"))
            zap.start()
            zap.configure_curve_callback("*", credentials_provider=self)
            self._zap = zap
            log.info(
                "brokers: CURVE on, %d robot key(s) allowed from %s",
                len(self._allowed),
                st.curve_clients,
            )
        else:
            log.info("brokers: CURVE on, any robot that knows the server key is let in")
        return keys

    def callback(self, domain: str, client_key: bytes) -> bool:
        """The ZAP handler's question (its thread): is this robot's public key (Z85) allowed?"""
        allowed = client_key in self._allowed
        if not allowed:
            log.warning(
                "brokers: refused a CURVE client key %s (not in --curve-clients)", shown(client_key)
            )
        return allowed

    def _reload_allowed(self, now: float) -> None:
        st = self.fleet.settings
        if st.curve_clients is None or now - self._allowed_at < ALLOW_LIST_S:
            return
        self._allowed_at = now
        try:
            fresh = curve.load_allowed(st.curve_clients)
        except ConfigError as exc:
            log.warning("brokers: allow-list kept: %s", exc)
            return
        if fresh != self._allowed:
            log.info("brokers: CURVE allow-list now %d key(s)", len(fresh))
            self._allowed = fresh

    def start(self) -> None:
        """Bind the sockets (so a taken port fails here, in the caller) and start the thread."""
        st = self.fleet.settings
        self._ctx = zmq.Context()
        try:
            keys = self._curve(self._ctx)
        except Exception:
            self._ctx.destroy(0)
            self._ctx = None
            raise
        cmd = self._ctx.socket(zmq.ROUTER)
        cmd.setsockopt(zmq.ROUTER_HANDOVER, 1)
        pub = self._ctx.socket(zmq.PUB)
        bids = self._ctx.socket(zmq.PULL)
        for sock in (cmd, pub, bids):
            sock.setsockopt(zmq.LINGER, 0)
            sock.setsockopt(zmq.MAXMSGSIZE, st.zmq_max_message_bytes)
            if keys is not None:
                curve.make_server(sock, *keys)
        advertise, guessed = advertised_host(st.host, st.advertise_host)
        wanted = (
            ("command", cmd, st.command_port),
            ("task", pub, st.task_port),
            ("bidding", bids, st.bidding_port),
        )
        for name, sock, port in wanted:
            try:
                self.bound[name], self.endpoints[name] = self._bind(sock, port, advertise)
            except zmq.ZMQError as exc:
                for s in (cmd, pub, bids):
                    s.close(0)
                self._stop_zap()
                raise BindError(name, port, exc.strerror.split(" (addr=")[0]) from None
        if guessed:
            log.warning(
                "brokers: --host %s listens on every interface; robots are told %s and %s "
                "(this machine's address; --advertise-host sets another)",
                st.host,
                self.endpoints["task"],
                self.endpoints["bidding"],
            )
        self._sockets = {"command": cmd, "task": pub, "bidding": bids}
        self._stop.clear()
        self.running = True
        self._thread = threading.Thread(target=self._run, name="fleetbid-brokers", daemon=True)
        self._thread.start()

    def _stop_zap(self) -> None:
        zap, self._zap = self._zap, None
        if zap is not None:
            zap.stop()  # type: ignore[attr-defined]

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        self.running = False
        for sock in self._sockets.values():
            sock.close(0)
        self._sockets = {}
        self._stop_zap()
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
                t0 = time.monotonic()
                if poller.poll(POLL_MS):
                    self._read(cmd, bids)
                t1 = now = time.monotonic()
                if now >= next_flush:
                    next_flush = now + flush_every
                    flush_heartbeats(self.fleet, self.heartbeats, self.send)
                    now = time.monotonic()
                self.timing["read_max_s"] = max(self.timing["read_max_s"], t1 - t0)
                self.timing["flush_max_s"] = max(self.timing["flush_max_s"], now - t1)
                if self.rejections.due(now):
                    self._summarize(now)
                self._reload_allowed(now)
                self._drain(cmd, pub)
            except Exception as exc:  # keep serving whatever one message did
                if is_unavailable(exc):  # a database outage: the robots resend (issue 8)
                    self.fleet.db_failed_at = time.time()
                    outage_log.warn("the brokers", exc)
                    continue
                log.exception("brokers: error while handling messages")
                self.rejected_by_reason["handler_error"] += 1

    def _read(self, cmd: zmq.Socket[bytes], bids: zmq.Socket[bytes]) -> None:
        """Read both sockets in turns of :data:`BATCH` until both are empty or
        :data:`SLICE_S` has passed (then the caller flushes heartbeats and sends replies)."""
        deadline = time.monotonic() + SLICE_S
        busy = True
        while busy and time.monotonic() < deadline:
            busy = False
            for _ in range(BATCH):
                try:
                    frames = cmd.recv_multipart(zmq.NOBLOCK)
                except zmq.Again:
                    break
                busy = True
                self._on_command(frames)
            for _ in range(BATCH):
                try:
                    frame = bids.recv(zmq.NOBLOCK, copy=False)
                except zmq.Again:
                    break
                busy = True
                self._on_bid_frame(frame)

    def _summarize(self, now: float) -> None:
        """The interval's dropped messages: one log line per reason, one event row."""
        summary = self.rejections.summary(now)
        if summary is None:
            return
        dropped = summary["dropped"]
        assert isinstance(dropped, dict)
        cause = f"dropped {sum(dropped.values())} ZeroMQ message(s) in {summary['seconds']} s: "
        cause += ", ".join(f"{reason} {count}" for reason, count in sorted(dropped.items()))
        try:
            with self.fleet.writing() as s:
                log_event(s, self.fleet.now(), "broker_rejected", cause, detail=summary)
        except Exception as exc:
            if not is_unavailable(exc):
                log.exception("brokers: cannot record the dropped messages")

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
        """Count and (sampled) log a dropped message: no database work, no lock."""
        self.rejections.add(reason, detail, sender)

    def _on_bid_frame(self, frame: zmq.Frame) -> None:
        self.received += 1
        try:
            addr = str(frame.get("Peer-Address"))
        except zmq.ZMQError:  # not over TCP
            addr = "?"
        now = time.monotonic()
        if self._bid_junk.spent(addr, now) and now - self._bid_ok_at.get(addr, -1e9) > BID_QUIET_S:
            self._reject("throttled", "only dropped messages from this address", f"bidding {addr}")
            return
        if not self._on_bid(frame.bytes, addr):
            self._bid_junk.take(addr, now)
        else:
            if addr not in self._bid_ok_at and len(self._bid_ok_at) >= MAX_SENDERS:
                self._bid_ok_at.clear()
            self._bid_ok_at[addr] = now

    def _on_bid(self, frame: bytes, addr: str = "?") -> bool:
        """Take a frame of the Bidding socket; ``False`` if it was dropped."""
        try:
            msg = protocol.parse_robot_message(frame)
        except protocol.BadMessage as exc:
            self._reject(exc.reason, exc.detail, f"bidding {addr}")
            return False
        if not isinstance(msg, protocol.BidMsg):
            self._reject("invalid", f"{msg.type} on the bidding socket", msg.robot)
            return False
        if not self._authentic(msg, f"bidding {addr}"):
            return False
        self.on_bid(msg)
        return True

    def _on_command(self, frames: list[bytes]) -> None:
        self.received += 1
        ident = frames[0]
        if not self._peers.take(ident, time.monotonic()):
            self._reject("throttled", "over its budget (--zmq-peer-rate)", _raw(ident))
            return
        if len(frames) != 2:
            self._reject("malformed", f"expected 1 frame, got {len(frames) - 1}", _raw(ident))
            return
        frame = frames[1]
        try:
            sender = ident.decode()
        except UnicodeDecodeError:
            sender = ""
        if not protocol.valid_id(sender):
            self._reject(
                "invalid",
                "identity is not a robot id (1 to 64 characters, no control characters)",
                _raw(ident),
            )
            return
        try:
            msg = protocol.parse_robot_message(frame)
        except protocol.BadMessage as exc:
            self._reject(exc.reason, exc.detail, sender)
            return
        if not self._authentic(msg, sender):
            return
        if isinstance(msg, protocol.BidMsg):
            self.on_bid(msg)
            return
        if msg.robot != sender:
            self._reject(
                "invalid", f"robot {shown(msg.robot)} sent with identity {shown(sender)}", sender
            )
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
        sender: str,
    ) -> bool:
        """With ``--auth tokens``: is ``msg.token`` the token of the robot it claims to be?
        If not, the message is dropped and counted as ``auth`` (the token is never logged).
        A token not seen valid lately may need a database look-up: ``sender`` (the connection
        or address) has a budget of those; beyond it the message is dropped (``throttled``)."""
        if not self.auth.enabled:
            return True
        if not msg.token:
            self._reject(
                "auth", f"{msg.type} for {shown(msg.robot)} with no robot token", msg.robot
            )
            return False
        now = time.monotonic()
        pair = (msg.robot, self.auth.hash(msg.token))  # no token kept in memory
        if self._verified.get(pair, 0.0) < now and not self._lookups.take(sender, now):
            self._reject("throttled", "too many unknown tokens (look-ups)", sender)
            return False
        if self.auth.robot_ok(msg.robot, msg.token):
            if len(self._verified) >= MAX_SENDERS:
                self._verified.clear()
            self._verified[pair] = now + VERIFIED_S
            return True
        self._verified.pop(pair, None)
        why = "a token that is not this robot's"
        self._reject("auth", f"{msg.type} for {shown(msg.robot)} with {why}", msg.robot)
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
            try:
                _, held, paused = robots.register(
                    fleet,
                    msg.robot,
                    msg.name,
                    msg.ability,
                    msg.position,
                    msg.battery,
                    msg.bidder,
                    node=msg.node,
                    speed=msg.speed,
                )
            except robots.RobotIdTaken as exc:  # a VDA 5050 vehicle's id: the agent stops
                self._reject("invalid", exc.message, msg.robot)
                self._reply(ident, protocol.Error(reason=exc.message, reregister=False))
                return
            self._reply(
                ident,
                protocol.Registered(
                    robot=msg.robot,
                    task_endpoint=self.endpoints["task"],
                    bidding_endpoint=self.endpoints["bidding"],
                    heartbeat_s=fleet.settings.heartbeat_timeout_s / 4,
                    paused=paused,
                    tasks=held,
                    **fleet.plan.registered_extra(),
                ),
            )
        elif isinstance(msg, protocol.Heartbeat):
            report = Report(
                msg.position,
                msg.battery,
                msg.status,
                msg.distance,
                fleet.now(),
                msg.tasks,
                node=msg.node,
                next_node=msg.next_node,
                progress=msg.progress,
            )
            try:
                robots.check_position(fleet, msg.position)
                robots.place_report(fleet, report)
            except Invalid as exc:
                self._reject("invalid", exc.message, msg.robot)
                return
            self.heartbeats.put(msg.robot, report)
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
            "rejected_by_sender": self.rejections.top_senders(),
            "curve": self.fleet.settings.curve_secret_key is not None,
            "slowest_read_ms": round(1000 * self.timing["read_max_s"], 1),
            "slowest_flush_ms": round(1000 * self.timing["flush_max_s"], 1),
        }
