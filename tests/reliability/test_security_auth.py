"""API tokens and roles (issue 8, part 3): every route has a rule and enforces it over HTTP.

``EXPECTED`` is the rule of every route of the app. A route added without a ``Require`` rule,
or one whose rule is not listed here, fails ``test_auth__every_route_has_its_rule``.
"""

from __future__ import annotations

import hashlib
import hmac
from pathlib import Path
from typing import Any

import httpx
from fastapi.routing import APIRoute, RouteContext, iter_route_contexts
from sqlalchemy import select
from starlette.routing import Mount, Route

from fleetbid.service import auth
from fleetbid.service.app import create_app
from fleetbid.service.assembly import FleetService
from fleetbid.service.db.models import ApiToken
from fleetbid.service.settings import Settings
from support.security import PEPPER, Secure, secure

__all__ = ["secure"]

V, OP, A, R, P = auth.VIEWER, auth.OPERATOR, auth.ADMIN, auth.ROBOT_SELF, auth.PUBLIC

EXPECTED: dict[tuple[str, str], str] = {
    ("GET", "/"): P,
    ("GET", "/training"): P,
    ("GET", "/api"): P,  # the API's index: no fleet data
    ("GET", "/dashboard/palette.json"): P,  # the one palette the dashboard draws with
    ("POST", "/api/tasks"): OP,
    ("GET", "/api/tasks"): V,
    ("GET", "/api/tasks/{task_id}"): V,
    ("POST", "/api/tasks/{task_id}/cancel"): OP,
    ("POST", "/api/tasks/{task_id}/assign"): OP,
    ("POST", "/api/tasks/{task_id}/progress"): R,
    ("GET", "/api/robots"): V,
    ("POST", "/api/robots"): A,
    ("GET", "/api/robots/{robot_id}"): V,
    ("PUT", "/api/robots/{robot_id}/state"): R,
    ("DELETE", "/api/robots/{robot_id}"): A,
    ("POST", "/api/robots/{robot_id}/pause"): OP,
    ("POST", "/api/robots/{robot_id}/resume"): OP,
    ("GET", "/api/auctioneer"): V,
    ("PATCH", "/api/auctioneer"): OP,
    ("POST", "/api/auctioneer/round"): OP,
    ("GET", "/api/rounds"): V,
    ("GET", "/api/rounds/{round_id}/matrix"): V,
    ("GET", "/api/metrics"): V,
    ("GET", "/api/map"): V,
    ("GET", "/api/layout"): V,
    ("GET", "/api/health"): V,
    ("GET", "/api/events"): V,
    ("GET", "/api/metrics/history"): V,
    ("GET", "/api/runs"): V,
    ("GET", "/api/runs/{name}"): V,
    ("GET", "/api/vda5050"): V,
    ("POST", "/api/tokens"): A,
    ("GET", "/api/tokens"): A,
    ("DELETE", "/api/tokens/{token_id}"): A,
    ("GET", "/api/audit"): A,  # the audit log: who did what (service/audit.py)
}
#: Not API routes: the OpenAPI schema and its viewers, and the dashboard's static files.
OPEN = {"/openapi.json", "/docs", "/docs/oauth2-redirect", "/redoc", "/dashboard"}


def rules_of(route: RouteContext) -> list[str]:
    """The roles of the ``Require`` dependencies of a route (route-level and parameters)."""
    found: list[str] = []

    def walk(dependant: Any) -> None:
        for dep in dependant.dependencies:
            if isinstance(dep.call, auth.Require):
                found.append(dep.call.role)
            walk(dep)

    walk(route.dependant)
    return found


def test_auth__every_route_has_its_rule(tmp_path: Path) -> None:
    # MQTT set (never connected: the app is not started) so that the VDA 5050 route is there too
    settings = Settings(db=f"sqlite:///{tmp_path / 'f.db'}", mqtt="mqtt://127.0.0.1:1")
    app = create_app(FleetService(settings), start=False)
    seen: dict[tuple[str, str], str] = {}
    for route in iter_route_contexts(app.routes):  # routers included with their prefix
        if isinstance(route.original_route, APIRoute):
            rules = rules_of(route)
            assert len(rules) == 1, f"{route.methods} {route.path}: rules {rules} (want one)"
            for method in route.methods or ():
                seen[(method, str(route.path))] = rules[0]
        else:
            assert isinstance(route.original_route, Route | Mount) and route.path in OPEN, (
                f"{route.original_route}: not an API route with a rule, nor in the open list"
            )
    missing = set(seen) - set(EXPECTED)
    assert not missing, f"routes without an expected rule (add them to EXPECTED): {missing}"
    assert seen == EXPECTED


def _call(
    client: httpx.Client, method: str, path: str, headers: dict[str, str] | None = None
) -> int:
    url = path.replace("{round_id}", "999999").replace("{token_id}", "999999")
    for name in ("{task_id}", "{robot_id}", "{name}"):
        url = url.replace(name, "nope")
    body = {} if method in ("POST", "PUT", "PATCH") else None
    with client.stream(method, url, json=body, headers=headers or {}) as resp:
        if resp.status_code in (401, 403):
            resp.read()
            detail = resp.json()["detail"]
            assert isinstance(detail, str) and len(detail) > 10, detail
        return resp.status_code  # /api/events: the stream is closed unread


def test_auth__every_route_enforces_its_role(secure: Secure) -> None:
    client = secure.live.client
    order = [V, OP, A]
    for (method, path), rule in EXPECTED.items():
        if path == "/api/vda5050":
            continue  # only with --mqtt (its rule is checked above)
        where = f"{method} {path}"
        if rule == P:
            assert _call(client, method, path) == 200, where
            continue
        assert _call(client, method, path) == 401, f"{where} without a token"
        bad = {"Authorization": "Bearer fbt_not-a-token"}
        assert _call(client, method, path, bad) == 401, f"{where} with a wrong token"
        for role in order:
            code = _call(client, method, path, secure.headers(role))
            allowed = order.index(role) >= order.index(OP if rule == R else rule)
            if allowed:
                assert code not in (401, 403), f"{where} as {role}: {code}"
            else:
                assert code == 403, f"{where} as {role}: {code}, want 403"
        if rule != R:  # robot-self routes: test_auth__a_rest_robot_reports_only_for_itself
            robot = _call(client, method, path, secure.headers(auth.ROBOT))
            assert robot == 403, f"{where} with a robot token: {robot}"


def test_auth__401_and_403_say_why(secure: Secure) -> None:
    c = secure.live.client
    r = c.get("/api/tasks")
    assert r.status_code == 401
    assert r.headers["www-authenticate"] == "Bearer"
    assert "Authorization: Bearer" in r.json()["detail"]
    r = c.get("/api/tasks", headers={"Authorization": "Bearer fbt_x"})
    assert r.status_code == 401 and r.json() == {"detail": "invalid or revoked token"}
    r = c.get("/api/tasks", headers={"Authorization": "Basic dXNlcjpwdw=="})
    assert r.status_code == 401
    r = c.post("/api/tasks", json={"start": [1, 1], "end": [2, 2]}, headers=secure.headers(V))
    assert r.status_code == 403
    assert r.json() == {
        "detail": "forbidden: this needs the operator role; the token has role viewer"
    }
    r = c.post("/api/tokens", json={"role": "viewer"}, headers=secure.headers(OP))
    assert r.status_code == 403 and "admin role" in r.json()["detail"]


def test_auth__live_feed_takes_the_cookie_for_reads_only(secure: Secure) -> None:
    c = secure.live.client
    with c.stream("GET", "/api/events") as resp:
        assert resp.status_code == 401
    cookie = {auth.COOKIE: secure.tokens[V]}
    with httpx.Client(base_url=secure.live.url, cookies=cookie, timeout=10) as browser:
        with browser.stream("GET", "/api/events") as resp:
            assert resp.status_code == 200
            assert resp.headers["content-type"].startswith("text/event-stream")
            first = next(resp.iter_lines())
            assert first.startswith(("event:", "data:", "retry:", ":")), first
        assert browser.get("/api/tasks").status_code == 200
    # a write with the cookie alone is refused (no cross-site request can use it)
    op = {auth.COOKIE: secure.tokens[OP]}
    with httpx.Client(base_url=secure.live.url, cookies=op, timeout=10) as browser:
        r = browser.post("/api/tasks", json={"start": [1, 1], "end": [2, 2]})
        assert r.status_code == 401
    # the token in the query string is not accepted (it would end up in logs and history)
    r = c.get("/api/tasks", params={"token": secure.tokens[V]})
    assert r.status_code == 401


def test_auth__tokens_are_stored_hashed_and_revocable(secure: Secure) -> None:
    c = secure.live.client
    admin = secure.headers(A)
    r = c.post("/api/tokens", json={"role": "operator", "name": "line-3"}, headers=admin)
    assert r.status_code == 201, r.text
    issued = r.json()
    token = issued["token"]
    assert token.startswith("fbt_") and len(token) == 47
    assert issued["role"] == "operator" and issued["name"] == "line-3"
    op = {"Authorization": f"Bearer {token}"}
    assert c.patch("/api/auctioneer", json={"lookahead": 4}, headers=op).status_code == 200
    listed = c.get("/api/tokens", headers=admin).json()
    assert token not in str(listed)
    assert [t["hint"] for t in listed if t["id"] == issued["id"]] == [token[:8]]
    with secure.live.fleet.session() as s:
        row = s.scalars(select(ApiToken).where(ApiToken.id == issued["id"])).one()
        values = [row.name, row.role, row.robot_id, row.hash, row.hint]
    assert all(token not in str(v) for v in values)
    assert row.hash == hmac.new(PEPPER.encode(), token.encode(), hashlib.sha256).hexdigest()
    assert row.hash != hashlib.sha256(token.encode()).hexdigest()  # keyed, not a plain digest
    r = c.delete(f"/api/tokens/{issued['id']}", headers=admin)
    assert r.status_code == 200 and r.json()["revoked"] is not None
    assert c.get("/api/tasks", headers=op).status_code == 401
    assert c.patch("/api/auctioneer", json={"lookahead": 5}, headers=op).status_code == 401
    # bad input: 422 naming the field
    r = c.post("/api/tokens", json={"role": "robot"}, headers=admin)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "robot"]
    r = c.post("/api/tokens", json={"role": "root"}, headers=admin)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "role"]
    assert c.delete("/api/tokens/424242", headers=admin).status_code == 404


def test_auth__a_rest_robot_reports_only_for_itself(secure: Secure) -> None:
    c = secure.live.client
    for rid in ("amr-1", "amr-2"):
        body = {"id": rid, "ability": 0, "position": [0.0, 0.0]}
        assert c.post("/api/robots", json=body, headers=secure.headers(A)).status_code == 201
    mine = secure.headers(auth.ROBOT)  # a token of amr-1
    state = {"position": [1.0, 1.0], "battery": 0.9}
    assert c.put("/api/robots/amr-1/state", json=state, headers=mine).status_code == 200
    r = c.put("/api/robots/amr-2/state", json=state, headers=mine)
    assert r.status_code == 403 and "cannot act for 'amr-2'" in r.json()["detail"]
    task = c.post(
        "/api/tasks",
        json={"start": [1, 1], "end": [2, 2], "robot": "amr-2"},
        headers=secure.headers(OP),
    ).json()["id"]
    r = c.post(
        f"/api/tasks/{task}/progress", json={"robot": "amr-2", "event": "picked_up"}, headers=mine
    )
    assert r.status_code == 403
    assert c.get(f"/api/tasks/{task}", headers=secure.headers(V)).json()["status"] == "assigned"
    r = c.post(
        f"/api/tasks/{task}/progress",
        json={"robot": "amr-2", "event": "picked_up"},
        headers=secure.headers(OP),
    )
    assert r.status_code == 200 and r.json()["status"] == "picked_up"
