"""The dashboard's live feed: one snapshot of the fleet pushed as server-sent events.

``GET /api/events`` streams ``event: state`` messages (``data``: one JSON object, see
:meth:`LiveFeed.snapshot`) every ``interval`` seconds; the browser's ``EventSource``
reconnects by itself. A stream ends after ``STREAM_S`` seconds (the client reconnects at
once), so a server shutting down never waits long for an open dashboard.

All clients share one snapshot per interval (:class:`LiveFeed` caches it), so a dashboard on
ten screens costs the database what one does. A sampler thread records the SPEC §4 metrics
every ``sample_s`` seconds for the charts over the last hour (``GET /api/metrics/history``).
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
from collections import deque
from collections.abc import AsyncIterator
from typing import TYPE_CHECKING, Annotated, Any

from fastapi import APIRouter, Query, Request
from fastapi.responses import StreamingResponse
from sqlalchemy import func, select
from starlette.concurrency import run_in_threadpool

from fleetbid.service.api.deps import FleetDep
from fleetbid.service.auctioneer import recent_rounds
from fleetbid.service.auth import VIEWER_RULE
from fleetbid.service.dashboard import runs
from fleetbid.service.db.models import OPEN_STATES, Task
from fleetbid.service.metrics import live_metrics
from fleetbid.service.robots import list_robots
from fleetbid.service.schemas import KpiSample, RunCurves, RunSummary

if TYPE_CHECKING:
    from fleetbid.service.assembly import FleetService
    from fleetbid.service.fleet import Fleet

HOUR_S = 3600.0
STREAM_S = 15.0  # one stream's lifetime; EventSource reconnects after `retry`
RECENT_DONE = 30  # finished tasks kept on the map


def _task(fleet: Fleet, t: Task) -> dict[str, Any]:
    return {
        "id": t.id,
        "status": t.status,
        "start": [t.start_x, t.start_y],
        "end": [t.end_x, t.end_y],
        "ability": t.ability,
        "robot": t.robot_id,
        "deadline": round(fleet.steps(t.deadline), 1),
        "create": round(fleet.steps(t.create_at), 1),
    }


class LiveFeed:
    def __init__(self, fleet: FleetService, interval: float = 0.5, sample_s: float = 5.0) -> None:
        self.fleet = fleet
        self.interval = interval
        self.sample_s = sample_s
        self.history: deque[KpiSample] = deque(maxlen=int(HOUR_S / sample_s) + 1)
        self._lock = threading.Lock()
        self._cached: tuple[float, str] = (0.0, "")
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ KPI sampler

    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._sample_loop, name="fleetbid-kpi", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)

    def _sample_loop(self) -> None:
        while not self._stop.wait(0 if not self.history else self.sample_s):
            try:
                self.sample()
            except Exception:  # a database hiccup must not end the sampler
                continue

    def sample(self) -> KpiSample:
        m = live_metrics(self.fleet)
        now = time.time()
        rate = None
        # completions per hour over the last ten minutes of samples (or since the first one)
        old = next((h for h in self.history if h.at >= now - 600.0), None)
        if old is not None and now - old.at > 0:
            rate = (m.completed - old.completed) * HOUR_S / (now - old.at)
        sample = KpiSample(
            at=now,
            completed=m.completed,
            completed_per_hour=rate,
            leadtime_mean=m.leadtime_mean,
            delay_mean=m.delay_mean,
            late_rate=m.late_rate,
            norm_distance=m.norm_distance,
        )
        self.history.append(sample)
        return sample

    # ------------------------------------------------------------------ snapshot

    def snapshot(self) -> str:
        """The fleet now, as one JSON text (cached for ``interval`` seconds)."""
        with self._lock:
            at, text = self._cached
            if time.monotonic() - at < self.interval * 0.9 and text:
                return text
            text = json.dumps(self._build(), separators=(",", ":"), default=str)
            self._cached = (time.monotonic(), text)
            return text

    def _build(self) -> dict[str, Any]:
        fleet = self.fleet
        with fleet.session() as s:
            active = s.scalars(
                select(Task).where(Task.status.in_(OPEN_STATES)).order_by(Task.create_at, Task.seq)
            ).all()
            done = s.scalars(
                select(Task)
                .where(Task.status.not_in(OPEN_STATES))
                .order_by(func.coalesce(Task.complete_at, Task.ended_at).desc())
                .limit(RECENT_DONE)
            ).all()
            tasks = [_task(fleet, t) for t in (*active, *done)]
        rounds = recent_rounds(fleet, 8)
        matrices = list(fleet.auctioneer.matrices)[-4:]
        return {
            "at": time.time(),
            "t": round(fleet.steps(time.time()), 2),
            "robots": [r.model_dump(mode="json") for r in list_robots(fleet)],
            "tasks": tasks,
            "auctioneer": fleet.auctioneer.public().model_dump(mode="json"),
            "rounds": [r.model_dump(mode="json") for r in rounds],
            "matrices": [m.public().model_dump(mode="json") for m in reversed(matrices)],
            "metrics": live_metrics(fleet).model_dump(mode="json"),
            "kpi": self.history[-1].model_dump(mode="json") if self.history else None,
        }


router = APIRouter(tags=["dashboard"])


def _feed(request: Request) -> LiveFeed:
    feed: LiveFeed = request.app.state.live
    return feed


@router.get("/events", response_class=StreamingResponse, dependencies=[VIEWER_RULE])
async def events(request: Request) -> StreamingResponse:
    """Server-sent events: ``event: state`` with the fleet's snapshot every ``interval`` s."""
    feed = _feed(request)

    async def stream() -> AsyncIterator[str]:
        yield "retry: 500\n\n"
        end = time.monotonic() + STREAM_S
        while time.monotonic() < end and not await request.is_disconnected():
            text = await run_in_threadpool(feed.snapshot)
            yield f"event: state\ndata: {text}\n\n"
            await asyncio.sleep(feed.interval)

    return StreamingResponse(
        stream(),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )


@router.get("/metrics/history", response_model=list[KpiSample], dependencies=[VIEWER_RULE])
def metrics_history(
    request: Request, minutes: Annotated[float, Query(gt=0, le=60)] = 60
) -> list[KpiSample]:
    """The SPEC §4 metrics sampled every few seconds over the last ``minutes`` (≤ 60)."""
    since = time.time() - minutes * 60.0
    return [h for h in _feed(request).history if h.at >= since]


@router.get("/runs", response_model=list[RunSummary], dependencies=[VIEWER_RULE])
def list_runs(fleet: FleetDep) -> list[RunSummary]:
    """Training runs under ``--runs`` (newest first; empty without ``--runs``)."""
    return runs.list_runs(fleet)


@router.get("/runs/{name}", response_model=RunCurves, dependencies=[VIEWER_RULE])
def get_run(fleet: FleetDep, name: str) -> RunCurves:
    """One run's learning curves: every numeric column of its ``metrics.csv``."""
    return runs.run_curves(fleet, name)
