"""The server killed with SIGKILL under load and restarted, on SQLite and on PostgreSQL.

A ``fleetbid serve`` process, 20 simulated robots on its Command broker (``fleetbid loadtest``'s
robots: on-board bids, heartbeats, progress reports resent until acknowledged) and tasks posted
at 20/s with client ids. Mid-stream the server is killed (no shutdown code runs) and started
again on the same database and ports. The client retries what got no answer with the same id
(201 if it was not stored, 200 if it was); the robots register again by themselves and are not
marked offline while their sockets reconnect. Every task the API acknowledged exists afterwards
and is completed exactly once, by one robot; the invariants hold.
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Iterator
from contextlib import ExitStack
from pathlib import Path

import httpx
import pytest
from sqlalchemy import create_engine, select

from fleetbid.programs.loadtest import Fleet, LoadConfig, Poster
from fleetbid.service.db.models import Event
from fleetbid.service.db.session import normalize_url
from support.common import wait_until
from support.databases import fresh_database
from support.faults import assert_invariants
from support.servers import ServeProcess

pytestmark = pytest.mark.slow


@pytest.fixture(params=["sqlite", "postgresql"])
def db(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    with fresh_database(request.param, tmp_path, prefix="fleetbid_fault_") as url:
        yield url


def test_server_sigkill_under_load__nothing_acknowledged_is_lost(db: str, tmp_path: Path) -> None:
    server = ServeProcess(db, tmp_path, "--heartbeat-timeout", "3")
    server.start()
    cfg = LoadConfig(url=server.url, robots=20, hz=4.0, cell_s=0.05, tasks_per_second=20)
    robots = Fleet(cfg, server.command, "kill", (10, 10))
    with ExitStack() as stack:
        stack.callback(server.stop)
        client = stack.enter_context(httpx.Client(base_url=server.url, timeout=10))
        thread = threading.Thread(target=robots.run, daemon=True)
        thread.start()
        stack.callback(robots.close)
        stack.callback(thread.join, 5)
        stack.callback(robots.stop.set)
        wait_until(lambda: robots.counts["registered"] >= 20, 20, "20 robots registered")
        poster = Poster(cfg, client, "kill", (10, 10))
        posting = threading.Thread(target=poster.run_for, args=(6.0, 2), daemon=True)
        posting.start()
        time.sleep(2.0)
        before = len(poster.acknowledged)
        server.kill(signal.SIGKILL)
        time.sleep(0.5)
        server.start()
        posting.join(30)
        assert not posting.is_alive()
        assert before > 10 and len(poster.acknowledged) > before  # load before and after
        assert not poster.failed, poster.failed  # every task got an answer in the end
        acked = set(poster.acknowledged) | set(poster.repeated)

        def all_done() -> bool:
            tasks = client.get("/api/tasks", params={"limit": 10000}).json()
            return {t["id"] for t in tasks if t["status"] == "completed"} >= acked

        wait_until(all_done, 60, "every acknowledged task completed", every=0.5)
        assert robots.counts["registered"] >= 40  # every robot registered again by itself
        assert robots.duplicates == []  # no task driven by two robots
    assert_invariants(db, acked)
    # robots that reconnect after the restart (ZeroMQ's back-off) are not dropped meanwhile
    engine = create_engine(normalize_url(db))
    with engine.connect() as conn:
        dropped = conn.scalars(select(Event.cause).where(Event.cause.like("%offline%"))).all()
    engine.dispose()
    assert dropped == []
