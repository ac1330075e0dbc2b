"""The API's cross-site guard (``fleetbid.service.http_guard``): with authentication off (the
loopback default) another web page must not change the fleet's state, and a page that rebinds
its own name to the server (DNS rebinding) must not read it either.

What a foreign page can send without a CORS preflight is a "simple" request: ``GET``/``POST``
with at most a form or ``text/plain`` body and no custom header. The server refuses state
changes that are simple (no JSON content type, no ``X-Fleetbid-Client``), state changes whose
``Origin`` is not its own, and any request whose ``Host`` is not one of its names, each with
403 naming the reason. With ``--auth tokens`` the bearer token (not CORS-simple) protects the
writes, so only the ``Origin`` rule stays, and ``Host`` is checked when ``--allowed-hosts`` is
given. Real servers (uvicorn in a thread on 127.0.0.1), plain HTTP clients that set the
headers a browser would.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from support.reliability import Live
from support.security import start_secure

ROBOT = {"id": "amr-1", "ability": 0, "position": [0.0, 0.0]}


@pytest.fixture
def make(tmp_path: Path) -> Iterator[Callable[..., Live]]:
    started: list[Live] = []

    def start(**settings: Any) -> Live:
        server = Live(f"sqlite:///{tmp_path / f'fleet{len(started)}.db'}", **settings)
        started.append(server)
        return server

    yield start
    for server in started:
        server.stop()


def _bare(server: Live) -> httpx.Client:
    """A client with no header of its own (as a foreign page's request arrives)."""
    return httpx.Client(base_url=server.url, timeout=10)


def _paused(server: Live) -> bool:
    return bool(server.client.get("/api/robots/amr-1").json()["paused"])


def _refused(r: httpx.Response, *words: str) -> None:
    assert r.status_code == 403, r.text
    detail = r.json()["detail"]
    for word in words:
        assert word in detail, detail


def test_origin__a_foreign_page_cannot_pause_the_fleet(make: Callable[..., Live]) -> None:
    server = make()
    assert server.client.post("/api/robots", json=ROBOT).status_code == 201
    evil = {"Origin": "http://evil.example"}
    with _bare(server) as page:
        # what a cross-site <form> or fetch(…, {mode: "no-cors"}) sends: no custom header
        _refused(page.post("/api/robots/amr-1/pause", headers=evil), "cross-origin", "evil")
        _refused(page.post("/api/auctioneer/round", headers=evil), "cross-origin")
        _refused(
            page.post(
                "/api/tasks",
                content=b'{"start": [1, 1], "end": [2, 2]}',
                headers={**evil, "Content-Type": "text/plain"},
            ),
            "cross-origin",
        )
        # a browser that sends no Origin: the request is still CORS-simple, so refused too
        _refused(page.post("/api/robots/amr-1/pause"), "Content-Type: application/json")
        _refused(
            page.post(
                "/api/tasks",
                content=b'{"start": [1, 1], "end": [2, 2]}',
                headers={"Content-Type": "text/plain"},
            ),
            "X-Fleetbid-Client",
        )
        _refused(page.delete("/api/robots/amr-1"), "X-Fleetbid-Client")
        # a sandboxed or privacy-stripped page says "null"
        _refused(
            page.post(
                "/api/robots/amr-1/pause",
                headers={"Origin": "null", "X-Fleetbid-Client": "x"},
            ),
            "cross-origin",
        )
        # the right header does not help a foreign origin (it needs a preflight anyway)
        _refused(
            page.post("/api/robots/amr-1/pause", headers={**evil, "X-Fleetbid-Client": "x"}),
            "cross-origin",
        )
        assert not _paused(server)
        assert server.client.get("/api/auctioneer").json()["rounds"] == 0
        assert server.client.get("/api/tasks").json() == []
        assert server.client.get("/api/robots/amr-1").status_code == 200

        # the server's own pages (same origin) and the API's clients still work
        own = {"Origin": server.url, "X-Fleetbid-Client": "dashboard"}
        assert page.post("/api/robots/amr-1/pause", headers=own).status_code == 200
        assert _paused(server)
        assert page.post("/api/robots/amr-1/resume", headers=own).status_code == 200
        r = page.post("/api/tasks", json={"start": [1, 1], "end": [2, 2]})  # JSON: not simple
        assert r.status_code == 201, r.text
        r = page.post(
            "/api/tasks/" + r.json()["id"] + "/cancel", headers={"X-Fleetbid-Client": "x"}
        )
        assert r.status_code == 200, r.text
        # reads are not state changes: a GET without the header is fine
        assert page.get("/api/robots").status_code == 200


def test_origin__a_foreign_host_is_refused(make: Callable[..., Live]) -> None:
    server = make()
    port = server.url.rsplit(":", 1)[1]
    with _bare(server) as page:
        # DNS rebinding: evil.example now resolves to 127.0.0.1; the page reads "its own" origin
        for method, path in (
            ("GET", "/api/tasks"),
            ("GET", "/"),
            ("POST", "/api/auctioneer/round"),
        ):
            r = page.request(
                method,
                path,
                headers={
                    "Host": f"evil.example:{port}",
                    "Origin": f"http://evil.example:{port}",
                    "X-Fleetbid-Client": "x",
                },
            )
            _refused(r, "Host", "evil.example", "--allowed-hosts")
        for host in (f"127.0.0.1:{port}", f"localhost:{port}", "127.0.0.1", f"[::1]:{port}"):
            assert page.get("/api/tasks", headers={"Host": host}).status_code == 200, host
    assert server.client.get("/api/auctioneer").json()["rounds"] == 0


def test_origin__allowed_hosts_and_origins_are_settings(make: Callable[..., Live]) -> None:
    server = make(
        allowed_hosts="fleet.example, .robots.example", allowed_origins="https://ops.example"
    )
    assert server.client.post("/api/robots", json=ROBOT).status_code == 201
    with _bare(server) as page:
        for host in ("fleet.example", "fleet.example:8443", "a.robots.example", "robots.example"):
            assert page.get("/api/robots", headers={"Host": host}).status_code == 200, host
        _refused(page.get("/api/robots", headers={"Host": "robots.example.evil"}), "Host")
        ops = {"Origin": "https://ops.example", "X-Fleetbid-Client": "ops"}
        assert page.post("/api/robots/amr-1/pause", headers=ops).status_code == 200
        _refused(
            page.post(
                "/api/robots/amr-1/resume",
                headers={"Origin": "https://ops.example:444", "X-Fleetbid-Client": "ops"},
            ),
            "cross-origin",
        )
    assert _paused(server)
    anything = make(allowed_hosts="*")
    with _bare(anything) as page:
        assert page.get("/api/robots", headers={"Host": "whatever.example"}).status_code == 200


def test_origin__with_tokens_the_bearer_header_is_the_guard(tmp_path: Path) -> None:
    """``--auth tokens``: a write needs ``Authorization: Bearer`` (not CORS-simple), so no
    client header is asked for and a missing token is still 401; a foreign ``Origin`` is still
    refused; ``Host`` is not checked unless ``--allowed-hosts`` is given."""
    secure = start_secure(f"sqlite:///{tmp_path / 'fleet.db'}")
    try:
        admin = secure.headers("admin")
        with _bare(secure.live) as c:
            assert c.post("/api/robots", json=ROBOT, headers=admin).status_code == 201
            r = c.post("/api/robots/amr-1/pause")
            assert r.status_code == 401, r.text  # no token: the usual 401, not the guard
            assert c.post("/api/robots/amr-1/pause", headers=admin).status_code == 200
            r = c.post(
                "/api/robots/amr-1/resume", headers={**admin, "Origin": "http://evil.example"}
            )
            _refused(r, "cross-origin")
            r = c.get("/api/robots", headers={**admin, "Host": "fleet.example"})
            assert r.status_code == 200, r.text
    finally:
        secure.live.stop()
    checked = start_secure(f"sqlite:///{tmp_path / 'fleet2.db'}", allowed_hosts="fleet.example")
    try:
        viewer = checked.headers("viewer")
        with _bare(checked.live) as c:
            assert (
                c.get("/api/robots", headers={**viewer, "Host": "fleet.example"}).status_code == 200
            )
            _refused(c.get("/api/robots", headers={**viewer, "Host": "evil.example"}), "Host")
            assert c.get("/api/robots", headers=viewer).status_code == 200  # 127.0.0.1
    finally:
        checked.live.stop()


def test_origin__host_names_of_a_server_on_every_interface() -> None:
    """Bound to 0.0.0.0 (``--auth tokens`` or ``--insecure``): any address and the machine's
    own names pass (an address cannot be a rebinding, which needs a name), other names do not;
    bound to one address, only it and the loopback names."""
    import socket

    from fleetbid.service.http_guard import HostRule

    everywhere = HostRule("0.0.0.0", [])
    for host in ("192.0.2.7:8000", "[2001:db8::1]:8000", "127.0.0.1", socket.gethostname()):
        assert everywhere.allows(host), host
    assert not everywhere.allows("evil.example:8000")
    one = HostRule("192.0.2.7", ["fleet.example"])
    for host in ("192.0.2.7:8000", "localhost:8000", "[::1]", "fleet.example.", "FLEET.example"):
        assert one.allows(host), host
    for host in ("192.0.2.8", "evil.example", "fleet.example.evil", ""):
        assert not one.allows(host), host
