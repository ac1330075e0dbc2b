"""The simulated side of ``fleetbid loadtest``: its configuration, N robots on one thread
(:class:`Fleet`) and the task stream (:class:`Poster`); :mod:`fleetbid.programs.loadtest`
runs them against a server and reads the figures back.
"""

from __future__ import annotations

import heapq
import logging
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import httpx
import numpy as np
import zmq

from fleetbid.contracts import protocol
from fleetbid.contracts.errors import ConfigError
from fleetbid.core.auction import apply_lookahead_rule
from fleetbid.core.bidders import announce_view
from fleetbid.core.dispatchers import auction_bids, mask_bids

log = logging.getLogger("fleetbid.loadtest")

BACKOFF_MIN_S = 0.5
BACKOFF_MAX_S = 10.0


@dataclass(frozen=True)
class LoadConfig:
    """Everything ``fleetbid loadtest`` can be told."""

    url: str = "http://127.0.0.1:8000"  # the REST API
    server: str | None = None  # the Command broker; None: as /api/health shows it
    robots: int = 100
    tasks_per_second: float = 10.0
    duration: float = 30.0
    hz: float = 1.0  # state reports per robot per second
    cell_s: float = 0.25  # seconds per cell of simulated motion
    bidders: str = "robot"  # "robot": bid on board; "server": the server bids for them
    drain: float = 60.0  # seconds the robots get to finish what they hold at the end
    db: str | None = None  # the server's database URL: also check the invariants there
    token: str | None = None  # API token, when the server asks for one
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.url.startswith(("http://", "https://")):
            raise ConfigError("--url", f"expected http://HOST:PORT, got {self.url!r}")
        if self.server is not None and not self.server.startswith("tcp://"):
            raise ConfigError("--server", f"expected tcp://HOST:PORT, got {self.server!r}")
        if not 1 <= self.robots <= 5000:
            raise ConfigError("--robots", f"must be 1 … 5000, got {self.robots}")
        if not 0 <= self.tasks_per_second <= 10000:
            raise ConfigError(
                "--tasks-per-second", f"must be 0 … 10000, got {self.tasks_per_second}"
            )
        if not 0 < self.duration <= 86400:
            raise ConfigError("--duration", f"must be > 0 s and <= a day, got {self.duration}")
        if not 0 < self.hz <= 100:
            raise ConfigError("--hz", f"must be > 0 and <= 100, got {self.hz}")
        if not 0 < self.cell_s <= 3600:
            raise ConfigError("--cell-seconds", f"must be > 0, got {self.cell_s}")
        if self.bidders not in ("robot", "server"):
            raise ConfigError("--bidders", f"must be robot or server, got {self.bidders!r}")
        if not 0 <= self.drain <= 86400:
            raise ConfigError("--drain", f"must be >= 0 s, got {self.drain}")


# ----------------------------------------------------------------------------- robots


@dataclass
class SimRobot:
    id: str
    index: int
    ability: int
    cell: tuple[int, int]
    sock: zmq.Socket[bytes]
    registered: bool = False
    paused: bool = False
    tasks: list[protocol.TaskInfo] = field(default_factory=list)  # held, in order
    leg: tuple[str, str] | None = None  # (task, event at its end) under way
    unacked: dict[tuple[str, str], protocol.TaskUpdate] = field(default_factory=dict)
    distance: float = 0.0
    next_heartbeat: float = 0.0
    next_register: float = 0.0
    backoff: float = BACKOFF_MIN_S
    last_heard: float = 0.0
    heartbeat_s: float = 1.0


def _d(a: tuple[int, int], b: tuple[int, int]) -> int:
    return abs(a[0] - b[0]) + abs(a[1] - b[1])


class Fleet:
    """N simulated robots on one thread (ZeroMQ sockets are not thread-safe)."""

    def __init__(self, cfg: LoadConfig, command: str, run: str, grid: tuple[int, int]) -> None:
        self.cfg = cfg
        self.grid = grid
        self.ctx: zmq.Context[zmq.Socket[bytes]] = zmq.Context()
        self.ctx.setsockopt(zmq.MAX_SOCKETS, max(1024, 2 * cfg.robots + 64))
        rng = np.random.default_rng(cfg.seed)
        cells = rng.integers(0, [grid[0], grid[1]], size=(cfg.robots, 2))
        self.robots: list[SimRobot] = []
        self.by_sock: dict[zmq.Socket[bytes], SimRobot] = {}
        self.poller = zmq.Poller()
        for j in range(cfg.robots):
            sock = self.ctx.socket(zmq.DEALER)
            rid = f"lt{run}-{j}"
            sock.setsockopt(zmq.IDENTITY, rid.encode())
            sock.setsockopt(zmq.LINGER, 0)
            sock.setsockopt(zmq.IMMEDIATE, 1)  # as the robot agent: nothing queued while away
            sock.setsockopt(zmq.RECONNECT_IVL, int(BACKOFF_MIN_S * 1000))
            sock.setsockopt(zmq.RECONNECT_IVL_MAX, int(BACKOFF_MAX_S * 1000))
            sock.connect(command)
            r = SimRobot(rid, j, j % 3, (int(cells[j, 0]), int(cells[j, 1])), sock)
            r.heartbeat_s = 1.0 / cfg.hz
            # spread the first reports over one period, so they do not all come at once
            r.next_register = time.monotonic() + j / cfg.robots / cfg.hz
            self.robots.append(r)
            self.by_sock[sock] = r
            self.poller.register(sock, zmq.POLLIN)
        self.sub: zmq.Socket[bytes] | None = None
        self.push: zmq.Socket[bytes] | None = None
        self.legs: list[tuple[float, int, str, str]] = []  # heap: (time, robot, task, event)
        self.completed: dict[str, str] = {}  # task → robot that completed it (first report)
        self.duplicates: list[str] = []  # tasks completed by two robots, or twice
        self.counts: Counter[str] = Counter()
        self.stop = threading.Event()
        self.error: BaseException | None = None

    # ---------------------------------------------------------------- sending

    def _send(self, r: SimRobot, msg: protocol.BaseModel) -> None:
        try:
            r.sock.send(protocol.encode(msg), zmq.NOBLOCK)
            self.counts["sent"] += 1
        except zmq.Again:
            self.counts["send_dropped"] += 1

    def _register(self, r: SimRobot) -> None:
        self._send(
            r,
            protocol.Register(
                robot=r.id,
                ability=r.ability,
                position=(float(r.cell[0]), float(r.cell[1])),
                battery=1.0,
                bidder="robot" if self.cfg.bidders == "robot" else "server",
            ),
        )

    def _heartbeat(self, r: SimRobot) -> None:
        status = "paused" if r.paused else ("busy" if r.tasks else "idle")
        self._send(
            r,
            protocol.Heartbeat(
                robot=r.id,
                position=(float(r.cell[0]), float(r.cell[1])),
                battery=1.0,
                status=status,  # type: ignore[arg-type]
                distance=r.distance,
                tasks=[t.id for t in r.tasks],
            ),
        )
        self.counts["heartbeats"] += 1
        for update in list(r.unacked.values()):
            self._send(r, update)

    # ---------------------------------------------------------------- motion

    def _next_leg(self, r: SimRobot, now: float) -> None:
        """Start the leg toward the first held task, if none is under way."""
        if r.leg is not None or not r.tasks or r.paused:
            return
        task = r.tasks[0]
        if task.status == "picked_up":
            r.leg = (task.id, "completed")
            cells = _d(r.cell, task.end)
        else:
            r.leg = (task.id, "picked_up")
            cells = _d(r.cell, task.start)
        heapq.heappush(self.legs, (now + cells * self.cfg.cell_s, r.index, task.id, r.leg[1]))

    def _arrive(self, r: SimRobot, task_id: str, event: str, now: float) -> None:
        if r.leg != (task_id, event) or not r.tasks or r.tasks[0].id != task_id:
            return  # cancelled or re-synced meanwhile
        task = r.tasks[0]
        r.leg = None
        target = task.start if event == "picked_up" else task.end
        r.distance += _d(r.cell, target)
        r.cell = (int(target[0]), int(target[1]))
        update = protocol.TaskUpdate(
            robot=r.id,
            task=task_id,
            event=event,  # type: ignore[arg-type]
            position=(float(r.cell[0]), float(r.cell[1])),
        )
        r.unacked[(task_id, event)] = update
        self._send(r, update)
        if event == "picked_up":
            r.tasks[0] = task.model_copy(update={"status": "picked_up"})
        else:
            r.tasks.pop(0)
            if task_id in self.completed:
                self.duplicates.append(task_id)
            self.completed[task_id] = r.id
        self._next_leg(r, now)

    def _set_tasks(self, r: SimRobot, tasks: list[protocol.TaskInfo], now: float) -> None:
        # as the robot agent does: a task completed here whose report is not acknowledged yet
        # stays done, whatever a sync that crossed the report says
        tasks = [t for t in tasks if (t.id, "completed") not in r.unacked]
        if r.leg is not None and (not tasks or tasks[0].id != r.leg[0]):
            r.leg = None
        r.tasks = list(tasks)
        self._next_leg(r, now)

    # ---------------------------------------------------------------- receiving

    def _on_command(self, r: SimRobot, frame: bytes, now: float) -> None:
        try:
            msg = protocol.parse_server_message(frame)
        except protocol.BadMessage:
            self.counts["bad_from_server"] += 1
            return
        r.last_heard = now
        if isinstance(msg, protocol.Registered):
            if not r.registered:
                self.counts["registered"] += 1
            r.registered, r.backoff = True, BACKOFF_MIN_S
            r.heartbeat_s = min(1.0 / self.cfg.hz, msg.heartbeat_s)
            r.paused = msg.paused
            if self.sub is None:
                self._connect_brokers(msg.task_endpoint, msg.bidding_endpoint)
            self._set_tasks(r, list(msg.tasks), now)
        elif isinstance(msg, protocol.Assign):
            self.counts["assigned"] += 1
            if all(t.id != msg.task.id for t in r.tasks):
                r.tasks.append(msg.task)
            self._next_leg(r, now)
        elif isinstance(msg, protocol.Cancel):
            self.counts["cancelled"] += 1
            self._set_tasks(r, [t for t in r.tasks if t.id != msg.task], now)
        elif isinstance(msg, protocol.Sync):
            self.counts["synced"] += 1
            r.paused = msg.paused
            self._set_tasks(r, list(msg.tasks), now)
        elif isinstance(msg, protocol.Pause):
            r.paused = True
        elif isinstance(msg, protocol.Resume):
            r.paused = False
            self._next_leg(r, now)
        elif isinstance(msg, protocol.UpdateAck):
            r.unacked.pop((msg.task, msg.event), None)
        elif isinstance(msg, protocol.Error):
            if msg.reregister:
                r.registered = False
                r.next_register = now
            else:
                self.counts["removed"] += 1
                r.registered, r.next_register = False, float("inf")

    def _connect_brokers(self, task_ep: str, bidding_ep: str) -> None:
        self.sub = self.ctx.socket(zmq.SUB)
        self.sub.setsockopt(zmq.LINGER, 0)
        self.sub.setsockopt(zmq.SUBSCRIBE, b"")
        self.sub.connect(task_ep)
        self.push = self.ctx.socket(zmq.PUSH)
        self.push.setsockopt(zmq.LINGER, 0)
        self.push.connect(bidding_ep)
        if self.cfg.bidders == "robot":
            self.poller.register(self.sub, zmq.POLLIN)

    def _on_announce(self, msg: protocol.Announce) -> None:
        """Every eligible robot's one best bid (the Receiver's rule, all robots at once)."""
        bidders = [
            r for r in self.robots if r.registered and not r.paused and len(r.tasks) <= msg.queue
        ]
        if not bidders or not msg.tasks or self.push is None:
            return
        pos = [r.tasks[-1].end if r.tasks else r.cell for r in bidders]  # effective position
        view = announce_view(
            msg, pos, [r.ability for r in bidders], [len(r.tasks) for r in bidders]
        )
        kept = apply_lookahead_rule(mask_bids(view, auction_bids(view, np.random.default_rng())))
        best = np.argmax(kept, axis=1)
        for j, r in enumerate(bidders):
            level = int(kept[j, best[j]])
            if level == 0:
                continue
            bid = protocol.BidMsg(
                robot=r.id,
                round=msg.round,
                bids=[protocol.BidEntry(task=msg.tasks[int(best[j])].id, level=level)],
            )
            try:
                self.push.send(protocol.encode(bid), zmq.NOBLOCK)
                self.counts["bids"] += 1
            except zmq.Again:
                self.counts["send_dropped"] += 1

    # ---------------------------------------------------------------- the loop

    def run(self) -> None:
        try:
            self._run()
        except BaseException as exc:  # reported by the caller
            self.error = exc
            raise

    def _run(self) -> None:
        while not self.stop.is_set():
            now = time.monotonic()
            wait = 0.02
            if self.legs:
                wait = min(wait, max(0.0, self.legs[0][0] - now))
            for sock, _ in self.poller.poll(int(wait * 1000)):
                if sock is self.sub:
                    self._drain_sub()
                    continue
                r = self.by_sock[sock]
                for _ in range(100):
                    try:
                        frame = sock.recv(zmq.NOBLOCK)
                    except zmq.Again:
                        break
                    self._on_command(r, frame, time.monotonic())
            now = time.monotonic()
            while self.legs and self.legs[0][0] <= now:
                _, j, task, event = heapq.heappop(self.legs)
                self._arrive(self.robots[j], task, event, now)
            for r in self.robots:
                if r.registered:
                    if now - r.last_heard > 3 * r.heartbeat_s + 1.0:
                        self.counts["server_silent"] += 1
                        r.registered, r.next_register = False, now
                    elif now >= r.next_heartbeat:
                        self._heartbeat(r)
                        r.next_heartbeat = now + r.heartbeat_s
                if not r.registered and now >= r.next_register:
                    self._register(r)
                    r.last_heard = now
                    r.next_heartbeat = now + r.heartbeat_s
                    r.next_register = now + r.backoff
                    r.backoff = min(r.backoff * 2, BACKOFF_MAX_S)

    def _drain_sub(self) -> None:
        assert self.sub is not None
        latest: protocol.Announce | None = None
        while True:
            try:
                frame = self.sub.recv(zmq.NOBLOCK)
            except zmq.Again:
                break
            try:
                msg = protocol.parse_server_message(frame)
            except protocol.BadMessage:
                continue
            if isinstance(msg, protocol.Announce):
                latest = msg
        if latest is not None:
            self._on_announce(latest)

    def held(self) -> int:
        return sum(len(r.tasks) for r in self.robots)

    def close(self, deregister: bool = True) -> None:
        for r in self.robots:
            if deregister and r.registered:
                self._send(r, protocol.Deregister(robot=r.id))
        time.sleep(0.2 if deregister else 0)
        self.ctx.destroy(linger=0)


# ----------------------------------------------------------------------------- tasks


class Poster:
    """Posts tasks at a steady rate with client ids; retries a 503 / 429 with the same id."""

    def __init__(self, cfg: LoadConfig, client: httpx.Client, run: str, grid: tuple[int, int]):
        self.cfg, self.client, self.run, self.grid = cfg, client, run, grid
        self.rng = np.random.default_rng(cfg.seed + 1)
        self.acknowledged: list[str] = []  # 201
        self.repeated: list[str] = []  # 200: the server had it already (retry of a lost answer)
        self.failed: Counter[str] = Counter()  # never acknowledged, by final answer
        self.errors: Counter[str] = Counter()  # connection errors (retried)
        self.retries = 0
        self.stop = threading.Event()
        self.behind_s = 0.0

    def _body(self, i: int, max_ability: int) -> dict[str, Any]:
        w, h = self.grid
        while True:
            s = [int(self.rng.integers(0, w)), int(self.rng.integers(0, h))]
            e = [int(self.rng.integers(0, w)), int(self.rng.integers(0, h))]
            if s != e:
                break
        ability = int(self.rng.integers(0, max_ability + 1))
        return {"id": f"lt{self.run}-t{i}", "start": s, "end": e, "ability": ability}

    def post(self, body: dict[str, Any]) -> None:
        for _ in range(20):
            try:
                r = self.client.post("/api/tasks", json=body)
            except httpx.HTTPError as exc:  # no answer: retried with the same id
                self.errors[type(exc).__name__] += 1
                time.sleep(0.5)
                self.retries += 1
                continue
            if r.status_code == 201:
                self.acknowledged.append(body["id"])
                return
            if r.status_code == 200:
                self.repeated.append(body["id"])
                return
            if r.status_code in (429, 503):
                self.retries += 1
                time.sleep(min(float(r.headers.get("Retry-After", "1") or 1), 5.0))
                continue
            self.failed[str(r.status_code)] += 1
            return
        self.failed["gave_up"] += 1

    def run_for(self, seconds: float, max_ability: int) -> None:
        rate = self.cfg.tasks_per_second
        if rate <= 0:
            return
        t0 = time.monotonic()
        i = 0
        while not self.stop.is_set():
            due = t0 + i / rate
            now = time.monotonic()
            if due - t0 >= seconds:
                return
            if due > now:
                self.stop.wait(due - now)
                continue
            self.behind_s = max(self.behind_s, now - due)
            self.post(self._body(i, max_ability))
            i += 1
