"""Auctioneer: the SPEC §3 dispatch round on the live state, every ``tick_s`` seconds.

A round:

1. takes the first K queued tasks (queue order: creation, then arrival) and the eligible
   robots (online, not paused, holding fewer than N + 1 tasks), in registration order — the
   agent index that breaks ties;
2. if some of them bid on board, announces the look-ahead set on the Task broker and waits
   for their bids on the Bidding broker until all have bid, at most ``bid_window_s``; robots
   that cannot bid get bids from the server-side bidder (any SPEC §5 dispatcher, or an
   exported policy);
3. runs :func:`fleetbid.core.dispatch_round` — the mask and the one award rule of
   :func:`fleetbid.core.lookahead_auction` — and stores the round, the bids that counted (each
   robot's kept bid under the look-ahead rule) and the awards; winners are told on the
   Command broker and everyone learns the result on the Task broker.

``duration_ms`` of a round is the server's own work (state, bids, award, storage), without
the bid window.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, cast

import numpy as np
from pydantic import BaseModel
from sqlalchemy import Table, func, insert, select, update
from sqlalchemy.orm import Session

from fleetbid.contracts import protocol
from fleetbid.core.auction import apply_lookahead_rule
from fleetbid.core.dispatchers import DISPATCHERS, dispatch_round, mask_bids
from fleetbid.core.types import AuctionView
from fleetbid.service.db.models import AMR, BUSY, HELD_STATES, IDLE, QUEUED, AuctionRound, Bid, Task
from fleetbid.service.db_health import is_unavailable, outage_log
from fleetbid.service.errors import Conflict
from fleetbid.service.lease import Lease, LeaseLost
from fleetbid.service.robots import alert_lost_loads, sweep_offline
from fleetbid.service.schemas import AuctioneerPublic, AwardPublic, RoundMatrix, RoundPublic
from fleetbid.service.tasks import award_many, iso, task_info

if TYPE_CHECKING:
    from fleetbid.service.fleet import Fleet

log = logging.getLogger("fleetbid.service.auctioneer")


@dataclass
class OpenRound:
    id: int
    tasks: list[str]
    bids: dict[str, list[protocol.BidEntry]] = field(default_factory=dict)
    expected: frozenset[str] = frozenset()  # the on-board bidders of the round
    complete: threading.Event = field(default_factory=threading.Event)  # all of them have bid


@dataclass
class LiveState:
    """The eligible robots and the look-ahead set, as the arrays of an ``AuctionView``."""

    robot_ids: list[str]
    bidder: list[str]  # "robot" or "server", per robot
    task_ids: list[str]
    view: AuctionView
    next_order: list[int]  # per robot: the hold order a new task gets (tail of its queue)


def _live_state(fleet: Fleet, s: Session, now: float) -> LiveState | None:
    run = fleet.run
    tasks = s.execute(
        select(
            Task.id,
            Task.start_x,
            Task.start_y,
            Task.end_x,
            Task.end_y,
            Task.ability,
            Task.deadline,
            Task.create_at,
            Task.start_node,
            Task.end_node,
        )
        .where(Task.status == QUEUED)
        .order_by(Task.create_at, Task.seq)
        .limit(run.lookahead)
    ).all()
    if not tasks:
        return None
    robots = s.execute(
        select(AMR.id, AMR.ability, AMR.x, AMR.y, AMR.bidder, AMR.node, AMR.next_node, AMR.speed)
        .where(AMR.status.in_((IDLE, BUSY)), AMR.paused.is_(False))
        .order_by(AMR.seq)
    ).all()
    if not robots:
        return None
    held_n: dict[str, int] = {}
    last_end: dict[str, tuple[int, int]] = {}
    last_order: dict[str, int] = {}
    last_node: dict[str, str | None] = {}
    for h in s.execute(
        select(Task.robot_id, Task.end_x, Task.end_y, Task.hold_order, Task.end_node)
        .where(Task.status.in_(HELD_STATES))
        .order_by(Task.hold_order, Task.seq)
    ):
        rid = str(h.robot_id)
        held_n[rid] = held_n.get(rid, 0) + 1
        last_end[rid] = (h.end_x, h.end_y)
        last_node[rid] = h.end_node
        last_order[rid] = max(last_order.get(rid, 0), h.hold_order or 0)
    cap = run.queue + 1
    robots = [r for r in robots if held_n.get(r.id, 0) < cap]
    if not robots:
        return None
    plan = fleet.plan
    if plan.on_layout:  # tasks whose nodes the layout lacks wait (layouts.py fails them)
        tasks = [x for x in tasks if plan.index(x.start_node) is not None]
        tasks = [x for x in tasks if plan.index(x.end_node) is not None]
        if not tasks:
            return None
    a, k = len(robots), len(tasks)
    if plan.on_layout:
        # effective position: the end node of the last held task, else the node the robot
        # drives to (or stands at), else the node nearest its position
        pos = np.empty((a, 1), dtype=np.int64)
        for j, r in enumerate(robots):
            i = plan.index(last_node.get(r.id)) if r.id in last_node else None
            i = i if i is not None else plan.index(r.next_node or r.node)
            pos[j, 0] = i if i is not None else plan.nearest(r.x, r.y)
        starts = [[plan.index(x.start_node)] for x in tasks]
        ends = [[plan.index(x.end_node)] for x in tasks]
    else:
        pos = np.empty((a, 2), dtype=np.int64)
        for j, r in enumerate(robots):
            pos[j] = last_end.get(r.id, (round(r.x), round(r.y)))
        starts = [[x.start_x, x.start_y] for x in tasks]
        ends = [[x.end_x, x.end_y] for x in tasks]
    width = pos.shape[1]
    t = int(fleet.steps(now))
    agent_floors = None  # a fleet of mixed speeds: each robot's travel times at its own speed
    if plan.floor is not None and any(plan.floor_at(r.speed) is not plan.floor for r in robots):
        agent_floors = tuple(plan.floor_at(r.speed) or plan.floor for r in robots)
    view = AuctionView(
        floor=plan.floor,
        agent_floors=agent_floors,
        grid=plan.grid,
        t=t,
        queue_capacity=run.queue,
        agent_pos=pos,
        agent_ability=np.fromiter((r.ability for r in robots), dtype=np.int64, count=a),
        agent_held=np.fromiter((held_n.get(r.id, 0) for r in robots), dtype=np.int64, count=a),
        agent_eligible=np.ones(a, dtype=bool),
        slot_valid=np.ones(k, dtype=bool),
        task_start=np.asarray(starts, dtype=np.int64).reshape(k, width),
        task_end=np.asarray(ends, dtype=np.int64).reshape(k, width),
        task_ability=np.asarray([x.ability for x in tasks], dtype=np.int64),
        task_deadline=np.asarray([round(fleet.steps(x.deadline)) for x in tasks], dtype=np.int64),
        task_create=np.asarray([int(fleet.steps(x.create_at)) for x in tasks], dtype=np.int64),
        max_steps=fleet.settings.horizon,
    )
    return LiveState(
        [r.id for r in robots],
        [r.bidder for r in robots],
        [x.id for x in tasks],
        view,
        [last_order.get(r.id, 0) + 1 for r in robots],
    )


def _info(fleet: Fleet, view: AuctionView, state: LiveState, k: int) -> protocol.TaskInfo:
    if view.floor is not None:  # node indices: the nodes' ids and rounded coordinates
        a, b = fleet.plan.place_of(view.task_start[k, 0]), fleet.plan.place_of(view.task_end[k, 0])
        ends: dict[str, object] = {
            "start": (max(a.cell[0], 0), max(a.cell[1], 0)),
            "end": (max(b.cell[0], 0), max(b.cell[1], 0)),
            "start_node": a.node_id,
            "end_node": b.node_id,
        }
    else:
        ends = {
            "start": (int(view.task_start[k, 0]), int(view.task_start[k, 1])),
            "end": (int(view.task_end[k, 0]), int(view.task_end[k, 1])),
        }
    return protocol.TaskInfo(
        id=state.task_ids[k],
        ability=int(view.task_ability[k]),
        deadline=int(view.task_deadline[k]),
        create=int(view.task_create[k]),
        **ends,  # type: ignore[arg-type]
    )


MATRICES = 50  # the last rounds whose full bid matrices are kept in memory (dashboard)


@dataclass(frozen=True)
class MatrixRecord:
    """A round's bid matrices as kept in memory: NumPy arrays, a handful of objects a round.

    Kept as nested Python lists (the API's ``RoundMatrix``), 50 rounds of 1000 robots are
    ~100 000 lists the garbage collector walks at every full collection: 100-200 ms pauses in
    the middle of dispatch rounds. The public model is built only when someone asks."""

    id: int
    t: int
    dispatcher: str
    bidding: str
    robots: tuple[str, ...]
    tasks: tuple[str, ...]
    source: np.ndarray
    bids: np.ndarray
    kept: np.ndarray
    winners: np.ndarray

    def public(self) -> RoundMatrix:
        return RoundMatrix.model_construct(
            id=self.id,
            t=self.t,
            dispatcher=self.dispatcher,
            bidding=self.bidding,
            robots=list(self.robots),
            tasks=list(self.tasks),
            source=[str(x) for x in self.source.tolist()],
            bids=self.bids.tolist(),
            kept=self.kept.tolist(),
            winners=[self.robots[j] if j >= 0 else None for j in self.winners.tolist()],
        )


def sub_view(view: AuctionView, rows: np.ndarray) -> AuctionView:
    """The view restricted to some agents (the robots the server bids for)."""
    return AuctionView(
        grid=view.grid,
        t=view.t,
        queue_capacity=view.queue_capacity,
        agent_pos=view.agent_pos[rows],
        agent_ability=view.agent_ability[rows],
        agent_held=view.agent_held[rows],
        agent_eligible=view.agent_eligible[rows],
        slot_valid=view.slot_valid,
        task_start=view.task_start,
        task_end=view.task_end,
        task_ability=view.task_ability,
        task_deadline=view.task_deadline,
        task_create=view.task_create,
        max_steps=view.max_steps,
        floor=view.floor,
        agent_floors=(
            None if view.agent_floors is None else tuple(view.agent_floors[i] for i in rows)
        ),
    )


class Auctioneer:
    """The dispatch rounds; ``publish`` puts a message on the Task broker for every robot.

    With a ``lease`` (:mod:`.lease`) rounds, the offline sweep and the lost-load alerts run only
    while this server holds it; without one (a context of the tests) always."""

    def __init__(
        self, fleet: Fleet, publish: Callable[[BaseModel], None], lease: Lease | None = None
    ) -> None:
        self.fleet = fleet
        self.publish = publish
        self.lease = lease
        self._was_holding: bool | None = None  # what the last look at the lease found
        # told True when this server comes to hold the lease, False when it loses it (the
        # composition starts and stops the VDA 5050 master with it)
        self.on_lease_change: Callable[[bool], None] | None = None
        self.rng = np.random.default_rng(fleet.settings.seed)
        self.late_bids = 0
        self._bid_lock = threading.Lock()
        self._open: OpenRound | None = None
        self._next_id = 1
        self._stop = threading.Event()
        self._round_lock = threading.Lock()
        self._thread: threading.Thread | None = None
        # "mixed": robots that bid on board bid, the server bids for the rest;
        # "server": the server's dispatcher bids for every robot (on-board bids are not asked).
        self.bidding = "mixed"
        self.matrices: deque[MatrixRecord] = deque(maxlen=MATRICES)

    def set_bidder(self, dispatcher: str | None, policy: Path | None, bidding: str | None) -> None:
        """Switch the server-side bidder (a SPEC §5 rule or a policy folder) between rounds."""
        from fleetbid.core.bidders import load_bidder

        with self._round_lock:
            if policy is not None:
                self.fleet.server_bidder = load_bidder(None, policy)
                self.fleet.bidder_name = f"policy:{policy}"
            elif dispatcher is not None:
                self.fleet.server_bidder = load_bidder(dispatcher, None)
                self.fleet.bidder_name = dispatcher
            if bidding is not None:
                self.bidding = bidding

    def matrix(self, round_id: int) -> RoundMatrix | None:
        for m in list(self.matrices):
            if m.id == round_id:
                return m.public()
        return None

    def start(self) -> None:
        with self.fleet.session() as s:
            self._next_id = (s.scalar(select(func.max(AuctionRound.id))) or 0) + 1
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name="fleetbid-auctioneer", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)

    def dispatching(self) -> bool:
        """Does this server dispatch now? Keeps (renews or tries to take) the lease and logs
        one line when that changes: standing by, taking over, losing it."""
        if self.lease is None:
            return True
        held = self.lease.keep()
        if held != self._was_holding:
            self._on_lease_change(held)
        return held

    def _on_lease_change(self, held: bool) -> None:
        lease = self.lease
        assert lease is not None
        first = self._was_holding is None
        self._was_holding = held
        if self.on_lease_change is not None:
            try:
                self.on_lease_change(held)
            except Exception:
                log.exception("auctioneer: following the lease change failed")
        if held:
            with self.fleet.session() as s:  # rounds the previous holder stored go on
                self._next_id = (s.scalar(select(func.max(AuctionRound.id))) or 0) + 1
            if not first:
                self.fleet.took_over_at = time.time()  # its robots get time to report here
                log.warning("took over the %s lease: this server dispatches now", lease.name)
            return
        try:
            other = lease.current()
            who = f"{other.holder} (until {time.ctime(other.expires_at)})" if other else "nobody"
        except Exception:  # the database is away: the next look says more
            who = "another server"
        log.warning(
            "standing by: the %s lease is held by %s; this server runs no rounds until it is "
            "released or expires",
            lease.name,
            who,
        )

    def _loop(self) -> None:
        while not self._stop.is_set():
            t0 = time.monotonic()
            try:
                if self.dispatching():
                    gone = sweep_offline(self.fleet)
                    if gone:
                        log.warning("robots offline (heartbeat timeout): %s", ", ".join(gone))
                    alert_lost_loads(self.fleet)
                    if not self.fleet.run.paused:
                        with self._round_lock:
                            self._round(True)
            except LeaseLost:
                self._on_lease_change(False)
            except Exception as exc:
                if is_unavailable(exc):  # a database outage: one line, not a traceback a tick
                    self.fleet.db_failed_at = time.time()
                    outage_log.warn("the auctioneer", exc)
                else:
                    log.exception("auctioneer: round failed")
            # in slices, so that a tick changed at run time (PATCH /api/auctioneer) applies at
            # once rather than after the old one, which may be an hour (issue 8)
            while not self._stop.is_set():
                left = self.fleet.run.tick_s - (time.monotonic() - t0)
                if left <= 0:
                    break
                self._stop.wait(min(left, 0.25))

    # ------------------------------------------------------------------ bids from robots

    def receive_bid(self, msg: protocol.BidMsg) -> bool:
        """Keep a robot's bids for the open round; ``False`` for a late or stray bid."""
        with self._bid_lock:
            if self._open is None or msg.round != self._open.id:
                self.late_bids += 1
                return False
            self._open.bids[msg.robot] = list(msg.bids)
            if self._open.expected <= self._open.bids.keys():
                self._open.complete.set()  # every on-board bidder has bid: close the window
            return True

    # ------------------------------------------------------------------ a round

    def run_round(self, wait: bool = True) -> RoundPublic | None:
        """One dispatch round now; ``None`` when there is nothing to dispatch. ``Conflict``
        on a server that stands by (another one holds the dispatcher lease)."""
        if self.lease is not None and not self.lease.held and not self.dispatching():
            other = self.lease.current()
            raise Conflict(
                "this server stands by: the dispatcher lease is held by "
                f"{other.holder if other else 'another server'}"
            )
        try:
            with self._round_lock:
                return self._round(wait)
        except LeaseLost as exc:
            self._on_lease_change(False)
            raise Conflict(f"this server stands by now: {exc}") from None

    def _round(self, wait: bool) -> RoundPublic | None:
        fleet = self.fleet
        round_id = self._next_id
        window = fleet.run.bid_window_s
        if wait and window > 0:
            with fleet.session() as s:
                state = _live_state(fleet, s, fleet.now())
                if state is None:
                    return None
                if "robot" in state.bidder and self.bidding == "mixed":
                    infos = [
                        task_info(fleet, t)
                        for t in s.scalars(select(Task).where(Task.id.in_(state.task_ids)))
                    ]
                    infos.sort(key=lambda i: state.task_ids.index(i.id))
                    pairs = zip(state.robot_ids, state.bidder, strict=True)
                    expected = frozenset(r for r, b in pairs if b == "robot")
                    with self._bid_lock:
                        self._open = OpenRound(round_id, state.task_ids, expected=expected)
                    self.publish(
                        protocol.Announce(
                            round=round_id,
                            t=state.view.t,
                            lookahead=fleet.run.lookahead,
                            queue=fleet.run.queue,
                            grid=fleet.plan.grid,
                            horizon=fleet.settings.horizon,
                            tasks=infos,
                            **fleet.plan.announce_extra(),
                        )
                    )
            if self._open is not None:  # until every on-board bidder has bid, at most the window
                self._open.complete.wait(window)
        with self._bid_lock:
            received = self._open.bids if self._open is not None else {}
            self._open = None
        return self._resolve(round_id, received)

    def _resolve(
        self, round_id: int, received: dict[str, list[protocol.BidEntry]]
    ) -> RoundPublic | None:
        fleet = self.fleet
        t0 = time.perf_counter()
        with fleet.writing() as s:
            now = fleet.now()
            state = _live_state(fleet, s, now)
            if state is None:
                return None
            if self.lease is not None:
                self.lease.fence(s, now)  # LeaseLost: another server took over; roll back
            view = state.view
            bids = np.zeros((view.num_agents, view.num_slots), dtype=np.int64)
            source = np.array(
                state.bidder if self.bidding == "mixed" else ["server"] * len(state.bidder)
            )
            server_rows = np.flatnonzero(source == "server")
            if server_rows.size:
                bids[server_rows] = fleet.server_bidder(sub_view(view, server_rows), self.rng)
            slot = {tid: k for k, tid in enumerate(state.task_ids)}
            row = {rid: j for j, rid in enumerate(state.robot_ids)}
            for rid, entries in received.items():
                j = row.get(rid)
                if j is None or source[j] != "robot":
                    continue
                for e in entries:
                    k = slot.get(e.task)
                    if k is not None:
                        bids[j, k] = e.level
            winners = dispatch_round(view, bids)
            masked = mask_bids(view, bids)
            kept = apply_lookahead_rule(masked)
            self.matrices.append(
                MatrixRecord(
                    id=round_id,
                    t=int(view.t),
                    dispatcher=fleet.bidder_name,
                    bidding=self.bidding,
                    robots=tuple(state.robot_ids),
                    tasks=tuple(state.task_ids),
                    source=source,
                    bids=masked,
                    kept=kept,
                    winners=np.asarray(winners),
                )
            )
            rows_j, rows_k = np.nonzero(kept)
            won = winners[rows_k] == rows_j
            awards = [(k, int(j)) for k, j in enumerate(winners.tolist()) if j >= 0]
            s.execute(
                insert(AuctionRound),
                [
                    {
                        "id": round_id,
                        "at": now,
                        "t": view.t,
                        "lookahead": fleet.run.lookahead,
                        "queue": fleet.run.queue,
                        "dispatcher": fleet.bidder_name,
                        "robots": view.num_agents,
                        "tasks": view.num_slots,
                        "bids": int(rows_j.size),
                        "awards": len(awards),
                        "duration_ms": 0.0,
                    }
                ],
            )
            if rows_j.size:
                s.execute(
                    insert(cast(Table, Bid.__table__)),  # Core: no per-row ORM work
                    [
                        {
                            "round_id": round_id,
                            "robot_id": state.robot_ids[j],
                            "task_id": state.task_ids[k],
                            "level": int(kept[j, k]),
                            "source": str(source[j]),
                            "won": bool(w),
                        }
                        for j, k, w in zip(
                            rows_j.tolist(), rows_k.tolist(), won.tolist(), strict=True
                        )
                    ],
                )
            award_many(
                fleet,
                s,
                [
                    (_info(fleet, view, state, k), state.robot_ids[j], state.next_order[j])
                    for k, j in awards
                ],
                now,
                round_id,
            )
            self._next_id = round_id + 1
        # The round's time includes its commit; it is stored right after, outside the timing.
        duration = (time.perf_counter() - t0) * 1000.0
        with fleet.writing() as s:
            s.execute(
                update(AuctionRound).where(AuctionRound.id == round_id).values(duration_ms=duration)
            )
        award_map = {state.task_ids[k]: state.robot_ids[j] for k, j in awards}
        self.publish(protocol.Result(round=round_id, awards=award_map))
        return RoundPublic(
            id=round_id,
            at=iso(now),  # type: ignore[arg-type]
            t=view.t,
            lookahead=fleet.run.lookahead,
            queue=fleet.run.queue,
            dispatcher=fleet.bidder_name,
            robots=view.num_agents,
            tasks=view.num_slots,
            bids=int(rows_j.size),
            awards=[
                AwardPublic(task=state.task_ids[k], robot=state.robot_ids[j], level=int(kept[j, k]))
                for k, j in awards
            ],
            duration_ms=duration,
        )

    # ------------------------------------------------------------------ views

    def public(self) -> AuctioneerPublic:
        run = self.fleet.run
        return AuctioneerPublic(
            lookahead=run.lookahead,
            queue=run.queue,
            tick_s=run.tick_s,
            bid_window_s=run.bid_window_s,
            dispatcher=self.fleet.bidder_name,
            paused=run.paused,
            rounds=self._next_id - 1,
            bidding=self.bidding,
            dispatchers=sorted(DISPATCHERS),
        )


def recent_rounds(fleet: Fleet, limit: int) -> list[RoundPublic]:
    with fleet.session() as s:
        rounds = s.scalars(select(AuctionRound).order_by(AuctionRound.id.desc()).limit(limit)).all()
        ids = [r.id for r in rounds]
        won: dict[int, list[AwardPublic]] = {i: [] for i in ids}
        if ids:
            for b in s.scalars(select(Bid).where(Bid.round_id.in_(ids), Bid.won.is_(True))):
                won[b.round_id].append(AwardPublic(task=b.task_id, robot=b.robot_id, level=b.level))
        return [
            RoundPublic(
                id=r.id,
                at=iso(r.at),  # type: ignore[arg-type]
                t=r.t,
                lookahead=r.lookahead,
                queue=r.queue,
                dispatcher=r.dispatcher,
                robots=r.robots,
                tasks=r.tasks,
                bids=r.bids,
                awards=won[r.id],
                duration_ms=r.duration_ms,
            )
            for r in rounds
        ]
