"""The database server stopped and started while the fleet server runs (issue 8, faults).

A private PostgreSQL (the shared one stays up) under a live server with simulated robots on the
Command broker: while it is down the API answers 503 with ``Retry-After`` (task creation, reads,
``/api/health``) and nothing is written; when it is back the server resumes by itself (no
restart): the refused task is created on retry with the same client id, robots that kept
reporting are not marked offline, and every task completes; the invariants hold afterwards.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import pytest

from fleetbid.programs.loadtest import Fleet, LoadConfig
from support.common import wait_until
from support.databases import PrivatePostgres
from support.faults import assert_invariants
from support.reliability import Live

pytestmark = pytest.mark.slow


@pytest.fixture
def private_pg() -> Iterator[PrivatePostgres]:
    pg = PrivatePostgres()
    pg.start()
    yield pg
    pg.destroy()


def test_db_outage__503_with_retry_after_then_resumes_by_itself(
    private_pg: PrivatePostgres,
) -> None:
    live = Live(private_pg.url, heartbeat_timeout_s=2.0, lookahead=10)
    cfg = LoadConfig(url=live.url, robots=6, hz=4.0, cell_s=0.1, bidders="robot")
    robots = Fleet(cfg, live.command, "db", (10, 10))
    thread = threading.Thread(target=robots.run, daemon=True)
    thread.start()
    c = live.client
    try:
        wait_until(lambda: len(c.get("/api/robots").json()) == 6, 20, "six robots")
        acked = []
        for i in range(6):
            r = c.post("/api/tasks", json={"id": f"before{i}", "start": [i, 0], "end": [i, 9]})
            assert r.status_code == 201, r.text
            acked.append(f"before{i}")
        # some work under way when the database goes: held, picked up, or done
        wait_until(
            lambda: c.get("/api/tasks", params={"status": "queued"}).json() == [],
            20,
            "the first tasks dispatched",
        )

        private_pg.stop()
        r = c.post("/api/tasks", json={"id": "during", "start": [1, 1], "end": [5, 5]})
        assert r.status_code == 503, r.text
        assert r.headers["Retry-After"] == "2"
        assert "database unavailable" in r.json()["detail"]
        for path in ("/api/tasks", "/api/robots", "/api/tasks/before0"):
            r = c.get(path)
            assert r.status_code == 503 and r.headers.get("Retry-After") == "2", (path, r.text)
        r = c.get("/api/health")
        assert r.status_code == 503 and r.headers.get("Retry-After") == "2"
        assert r.json()["database"]["ok"] is False
        time.sleep(3.0)  # longer than the heartbeat timeout: robots keep reporting meanwhile
        assert thread.is_alive()

        private_pg.start()
        r = wait_until(
            lambda: (x := c.get("/api/health")).status_code == 200 and x, 20, "health 200 again"
        )
        r = c.post("/api/tasks", json={"id": "during", "start": [1, 1], "end": [5, 5]})
        assert r.status_code == 201, r.text  # not half-written during the outage: new now
        acked.append("during")
        for i in range(4):
            r = c.post("/api/tasks", json={"id": f"after{i}", "start": [9, i], "end": [0, i]})
            assert r.status_code == 201, r.text
            acked.append(f"after{i}")

        def all_done() -> bool:
            tasks = c.get("/api/tasks").json()
            return len(tasks) == len(acked) and all(t["status"] == "completed" for t in tasks)

        wait_until(all_done, 30, "every task completed after the outage", every=0.2)
        # silence during the outage is not counted: no robot went offline, nothing re-queued
        offline = [
            e
            for t in acked
            for e in c.get(f"/api/tasks/{t}").json()["events"]
            if "offline" in e["cause"]
        ]
        assert offline == []
        assert robots.duplicates == []
    finally:
        robots.stop.set()
        thread.join(5)
        robots.close()
        live.stop()
    assert_invariants(private_pg.url, acked)
