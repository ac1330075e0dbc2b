"""The audit log of operator actions (fleet service hardening): who did what, when.

Every state-changing API request — accepted or refused — is a row of ``audit`` with the
token's name and role, the method, the path, the status and a bounded detail without secrets;
admins read it at ``GET /api/audit`` (filters, paging), nobody else. The rows are written by
a thread of their own, and a database outage neither fails the API nor loses them.
Real components: live servers (uvicorn, ZeroMQ) on SQLite and on a private PostgreSQL that
the test stops and starts.
"""

from __future__ import annotations

import hashlib
import json
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import httpx
import pytest

from fleetbid.service import auth
from fleetbid.service.audit import BODY_CHARS, AuditLog, Entry
from support.common import wait_until
from support.databases import PrivatePostgres, server_database
from support.reliability import Live
from support.security import PEPPER, Secure, secure, start_secure

__all__ = ["secure"]

V, OP, A = auth.VIEWER, auth.OPERATOR, auth.ADMIN


def read_all(client: httpx.Client, headers: dict[str, str], **params: Any) -> list[dict[str, Any]]:
    """Every entry (newest first), page by page (``next_before``)."""
    out: list[dict[str, Any]] = []
    before = None
    for _ in range(1000):
        query = {**params, **({"before": before} if before else {})}
        r = client.get("/api/audit", params=query, headers=headers)
        assert r.status_code == 200, r.text
        page = r.json()
        out += page["entries"]
        before = page["next_before"]
        if before is None:
            return out
    raise AssertionError("paging does not end")


def test_audit__operator_actions_with_actor_role_and_status(secure: Secure) -> None:
    c, admin = secure.live.client, secure.headers(A)
    alice = {"Authorization": f"Bearer {secure.issue(OP, name='alice')}"}
    t0 = datetime.now(UTC) - timedelta(seconds=1)
    r = c.post("/api/robots", json={"id": "amr-1", "position": [0.0, 0.0]}, headers=admin)
    assert r.status_code == 201, r.text
    r = c.patch("/api/auctioneer", json={"paused": True}, headers=alice)
    assert r.status_code == 200, r.text
    body = json.dumps({"id": "t1", "start": [1, 1], "end": [2, 2]}).encode()
    as_json = {**alice, "content-type": "application/json"}
    r = c.post("/api/tasks", content=body, headers=as_json)
    assert r.status_code == 201, r.text
    assert c.post("/api/tasks/t1/cancel", headers=alice).status_code == 200
    # refused attempts are recorded too: 403, 401 (no token, a wrong one), 404, 422
    viewer = secure.headers(V)
    assert (
        c.post("/api/tasks", json={"start": [1, 1], "end": [2, 2]}, headers=viewer).status_code
        == 403
    )
    assert c.delete("/api/robots/amr-1").status_code == 401
    assert (
        c.delete("/api/robots/amr-1", headers={"Authorization": "Bearer fbt_x"}).status_code == 401
    )
    assert c.post("/api/tasks/nope/cancel", headers=alice).status_code == 404
    assert c.patch("/api/auctioneer", json={"lookahead": -1}, headers=alice).status_code == 422
    assert c.post("/api/tasks", content=b"{not json", headers=as_json).status_code == 422
    assert c.get("/api/tasks", headers=alice).status_code == 200  # a read: not audited

    entries = read_all(c, admin, since=t0.isoformat())
    got = [(e["actor"], e["role"], e["action"], e["target"], e["status"]) for e in entries]
    assert got[::-1] == [
        ("admin", "admin", "POST", "/api/robots", 201),
        ("alice", "operator", "PATCH", "/api/auctioneer", 200),
        ("alice", "operator", "POST", "/api/tasks", 201),
        ("alice", "operator", "POST", "/api/tasks/t1/cancel", 200),
        ("viewer", "viewer", "POST", "/api/tasks", 403),
        ("unauthenticated", "-", "DELETE", "/api/robots/amr-1", 401),
        ("unknown token", "-", "DELETE", "/api/robots/amr-1", 401),
        ("alice", "operator", "POST", "/api/tasks/nope/cancel", 404),
        ("alice", "operator", "PATCH", "/api/auctioneer", 422),
        ("alice", "operator", "POST", "/api/tasks", 422),  # named though the body failed first
    ]
    created = next(e for e in entries if e["status"] == 201 and e["target"] == "/api/tasks")
    assert created["detail"]["body"] == '{"end":[2,2],"id":"t1","start":[1,1]}'  # canonical
    assert created["detail"]["bytes"] == len(body)
    assert created["detail"]["sha256"] == hashlib.sha256(body).hexdigest()
    times = [datetime.fromisoformat(e["at"]) for e in entries]
    assert all(t0 <= t <= datetime.now(UTC) for t in times) and times == sorted(times)[::-1]

    # filters: actor, action, status, since/until, limit and paging
    mine = read_all(c, admin, actor="alice")
    assert len(mine) == 6 and {e["actor"] for e in mine} == {"alice"}
    assert [e["target"] for e in read_all(c, admin, action="DELETE")] == ["/api/robots/amr-1"] * 2
    assert len(read_all(c, admin, status=401)) == 2
    assert read_all(c, admin, since=(datetime.now(UTC) + timedelta(hours=1)).isoformat()) == []
    assert read_all(c, admin, until=t0.isoformat()) == []
    paged = read_all(c, admin, limit=3)
    assert [e["id"] for e in paged] == [e["id"] for e in read_all(c, admin)]
    assert len({e["id"] for e in paged}) == len(paged) >= 10
    first = c.get("/api/audit", params={"limit": 3}, headers=admin).json()
    assert len(first["entries"]) == 3 and first["next_before"] == first["entries"][-1]["id"]
    assert first["dropped"] == 0
    for bad in ({"limit": 0}, {"limit": 1001}, {"since": "yesterday"}, {"status": 42}):
        assert c.get("/api/audit", params=bad, headers=admin).status_code == 422, bad


def test_audit__only_admins_read_it(secure: Secure) -> None:
    c = secure.live.client
    for role in (V, OP):
        r = c.get("/api/audit", headers=secure.headers(role))
        assert r.status_code == 403 and "admin role" in r.json()["detail"], (role, r.text)
    assert c.get("/api/audit", headers=secure.headers(auth.ROBOT)).status_code == 403
    assert c.get("/api/audit").status_code == 401
    assert c.get("/api/audit", headers=secure.headers(A)).status_code == 200


def test_audit__keeps_no_secret(secure: Secure) -> None:
    c, admin = secure.live.client, secure.headers(A)
    r = c.post("/api/tokens", json={"role": "operator", "name": "night"}, headers=admin)
    issued = r.json()["token"]  # in the answer only: the audit keeps requests, not answers
    viewer_token = secure.tokens[V]
    # a token in the query string and in a body field, a long body
    c.post("/api/tasks", params={"token": viewer_token}, json={"start": [1, 1]}, headers=admin)
    c.post("/api/tokens", json={"role": "viewer", "name": viewer_token}, headers=admin)
    c.post("/api/tasks", json={"start": [1, 1], "token": issued, "x": "y" * 5000}, headers=admin)
    c.put("/api/robots/amr-1/state", json={"position": [0, 0]}, headers=secure.headers(auth.ROBOT))
    assert c.delete(f"/api/robots/{viewer_token}", headers=admin).status_code == 404  # in a path
    entries = read_all(c, admin)
    text = json.dumps(entries)
    assert any(e["target"] == "/api/robots/***" for e in entries)
    for secret in (*secure.tokens.values(), issued):
        assert secret not in text and secret[4:] not in text
    assert PEPPER not in text
    long = next(e for e in entries if e["detail"] and e["detail"].get("body_truncated"))
    assert len(long["detail"]["body"]) == BODY_CHARS and long["detail"]["bytes"] > 5000
    named = next(e for e in entries if e["target"] == "/api/robots/amr-1/state")
    assert (named["actor"], named["role"]) == ("amr-1", "robot")


def test_audit__anonymous_with_auth_off(tmp_path: Path) -> None:
    live = Live(f"sqlite:///{tmp_path / 'f.db'}")
    try:
        c = live.client
        assert c.post("/api/robots", json={"id": "r1", "position": [0.0, 0.0]}).status_code == 201
        assert c.post("/api/robots/r1/pause").status_code == 200
        entries = c.get("/api/audit").json()["entries"]
        assert [(e["actor"], e["role"], e["target"], e["status"]) for e in entries] == [
            ("anonymous", "admin", "/api/robots/r1/pause", 200),
            ("anonymous", "admin", "/api/robots", 201),
        ]
        # written by the thread as well (no read needed): within a second
        c.delete("/api/robots/r1")
        wait_until(lambda: live.fleet.audit.pending == 0, 5, "the writer wrote the queue")
    finally:
        live.stop()


def test_audit__a_full_queue_drops_and_counts(tmp_path: Path) -> None:
    """No thread here: the queue's bound holds, the drop is counted, what is kept is written."""
    live = Live(f"sqlite:///{tmp_path / 'f.db'}")
    try:
        log = AuditLog(live.fleet, capacity=5, batch=2)
        for i in range(8):
            log.record(Entry(time.time(), "a", "admin", "POST", f"/api/x/{i}", 200, None))
        assert (log.pending, log.dropped) == (5, 3)
        assert log.flush() == 5 and log.pending == 0
    finally:
        live.stop()


@pytest.mark.slow
def test_audit__survives_a_database_outage() -> None:
    """The database server stops: the API answers 503 as before, the audit rows of that time
    stay queued, and they are written when it is back (no restart)."""
    pg = PrivatePostgres()
    pg.start()
    live = Live(pg.url)
    try:
        c = live.client
        assert c.post("/api/robots", json={"id": "r1", "position": [0.0, 0.0]}).status_code == 201
        wait_until(lambda: live.fleet.audit.pending == 0, 10, "written before the outage")
        pg.stop()
        started = time.monotonic()
        codes = [c.post("/api/robots/r1/pause").status_code for _ in range(3)]
        assert codes == [503, 503, 503]
        assert time.monotonic() - started < 30  # answered, not hung on the audit
        assert live.fleet.audit.pending >= 3
        time.sleep(1.5)  # the writer retries meanwhile, and keeps the rows
        assert live.fleet.audit.pending >= 3 and live.fleet.audit.dropped == 0
        pg.start()
        wait_until(lambda: live.fleet.audit.pending == 0, 30, "the queued rows written")
        entries = c.get("/api/audit").json()["entries"]
        got = [(e["target"], e["status"]) for e in entries]
        assert got[:3] == [("/api/robots/r1/pause", 503)] * 3
        assert got[-1] == ("/api/robots", 201)
        assert c.post("/api/robots/r1/pause").status_code == 200
    finally:
        live.stop()
        pg.destroy()


@pytest.mark.parametrize("kind", ["postgresql", "mariadb"])
def test_audit__and_token_expiry_on_server_databases(kind: str) -> None:
    """The same on PostgreSQL and MariaDB (the writer without the write lock there)."""
    with server_database(kind) as url:
        server = start_secure(url)
        try:
            c, admin = server.live.client, server.headers(A)
            r = c.post("/api/tokens", json={"role": "operator", "expires_in": 2}, headers=admin)
            assert r.status_code == 201, r.text
            op = {"Authorization": f"Bearer {r.json()['token']}"}
            r = c.patch("/api/auctioneer", json={"lookahead": 3}, headers=op)
            assert r.status_code == 200, r.text
            wait_until(
                lambda: (
                    c.patch("/api/auctioneer", json={"lookahead": 4}, headers=op).status_code == 401
                ),
                10,
                "the 2 s token expired",
            )
            viewer = server.headers(V)
            assert c.post("/api/robots/x/pause", headers=viewer).status_code == 403
            entries = read_all(c, admin)
            got = [(e["actor"], e["role"], e["target"], e["status"]) for e in entries]
            assert got[-1] == ("admin", "admin", "/api/tokens", 201)
            assert got[-2] == ("operator", "operator", "/api/auctioneer", 200)
            assert got[0] == ("viewer", "viewer", "/api/robots/x/pause", 403)
            assert ("operator", "operator", "/api/auctioneer", 401) in got  # the expired token
        finally:
            server.live.stop()
