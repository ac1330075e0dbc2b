"""Bounded sizes and times on the REST API (``fleetbid.service.http_guard``, ``schemas``,
``http_protocol``).

- A body over ``--max-body-bytes`` is 413: with a ``Content-Length`` before a byte of it is
  read, chunked as soon as it passes the limit; the server's memory does not grow with it
  (it grew by 600 MB for a 200 MB body, read and parsed before the 401).
- A basket holds at most 1000 parts (200 000 held the write lock for 22 s) and a quantity fits
  the 32-bit ``part.quantity`` column (a 500 on PostgreSQL and MariaDB): 422 naming the field,
  on all three databases.
- Booleans are not numbers (``deadline: true``, ``start: [true, 0]``), and ids made of dots
  (``.``, ``..``, dot segments in a URL) are refused: 422 naming the field.
- A request whose head or body does not arrive within ``--request-timeout-s`` has its
  connection closed (slowloris), while a complete request's long answer (the live feed) runs on.

Real servers: ``fleetbid serve`` as a process (``--auth tokens``, the unauthenticated case of
the report) and uvicorn in a thread for the schema checks; raw sockets on 127.0.0.1.
"""

from __future__ import annotations

import os
import select
import signal
import socket
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest

from support.common import fleetbid_cmd, free_port, popen_logged, stop_process, wait_until
from support.databases import KINDS, fresh_database
from support.reliability import Live
from support.servers import FREE_BROKER_PORTS

LIMIT = 64 * 1024  # --max-body-bytes of the served process
TIMEOUT = 1.0  # --request-timeout-s of the served process
BIG = 30 * 1024 * 1024  # the oversize body (the report's was 200 MB; this keeps the test quick)
PEPPER = "pepper-limits-not-a-real-one"


@dataclass
class Served:
    proc: subprocess.Popen[bytes]
    port: int
    url: str
    viewer: str  # a viewer token
    log: Path

    def rss(self) -> int:
        """The server process's resident memory [bytes]."""
        for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
        raise AssertionError("no VmRSS")


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    folder = tmp_path_factory.mktemp("limits")
    db = f"sqlite:///{folder / 'fleet.db'}"
    env = {**os.environ, "FLEETBID_TOKEN_PEPPER": PEPPER}
    made = subprocess.run(
        [*fleetbid_cmd(), "token", "create", "--role", "viewer", "--db", db],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert made.returncode == 0, made.stderr
    viewer = made.stdout.strip().splitlines()[-1].strip()
    port = free_port()
    cmd = [*fleetbid_cmd(), "serve", "--db", db, "--port", str(port), *FREE_BROKER_PORTS]
    cmd += ["--auth", "tokens", "--max-body-bytes", str(LIMIT)]
    cmd += ["--request-timeout-s", str(TIMEOUT)]
    log = folder / "serve.log"
    proc = popen_logged(cmd, log, env=env)
    url = f"http://127.0.0.1:{port}"

    def up() -> bool:
        if proc.poll() is not None:
            raise AssertionError(f"fleetbid serve exited: {log.read_text()[-2000:]}")
        try:
            return httpx.get(f"{url}/api", timeout=2).status_code == 200
        except httpx.HTTPError:
            return False

    try:
        wait_until(up, 60, "fleetbid serve to answer", every=0.2)
        yield Served(proc, port, url, viewer, log)
    finally:
        stop_process(proc, signal.SIGINT, 15)


def _status(head: bytes) -> int:
    return int(head.split(b" ", 2)[1])


def _read_head(sock: socket.socket, deadline: float) -> bytes:
    """The answer's status line and headers (what arrived before the close)."""
    data = b""
    while b"\r\n\r\n" not in data and time.monotonic() < deadline:
        try:
            sock.settimeout(max(0.01, deadline - time.monotonic()))
            part = sock.recv(65536)
        except (ConnectionResetError, TimeoutError):
            break
        if not part:
            break
        data += part
    return data


def _post_big(port: int, size: int, chunked: bool) -> tuple[int, float, int]:
    """POST ``size`` bytes to ``/api/tasks`` without a token, sending while the server does not
    answer; (status, seconds to the answer, bytes sent)."""
    head = "POST /api/tasks HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
    head += "Transfer-Encoding: chunked\r\n\r\n" if chunked else f"Content-Length: {size}\r\n\r\n"
    piece = b"[" * 65536
    if chunked:
        piece = b"%x\r\n" % len(piece) + piece + b"\r\n"
    sent = 0
    t0 = time.monotonic()
    with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
        sock.sendall(head.encode())
        sock.setblocking(False)
        pending = b""
        while sent < size:
            readable, writable, _ = select.select([sock], [sock], [], 5)
            if readable:
                break
            if writable:
                pending = pending or piece
                try:
                    n = sock.send(pending)
                except (BrokenPipeError, ConnectionResetError):
                    break
                pending = pending[n:]
                sent += n
            if time.monotonic() - t0 > 60:
                raise AssertionError("the server neither answered nor took the body in 60 s")
        sock.setblocking(True)
        answer = _read_head(sock, time.monotonic() + 10)
        elapsed = time.monotonic() - t0
    assert answer, f"no answer after {sent} bytes"
    return _status(answer), elapsed, sent


@pytest.mark.parametrize("chunked", [False, True], ids=["content-length", "chunked"])
def test_limits__oversize_body_is_413_quickly_and_memory_stays(
    served: Served, chunked: bool
) -> None:
    before = served.rss()
    status, elapsed, sent = _post_big(served.port, BIG, chunked)
    after = served.rss()
    assert status == 413, f"{status} after {sent} bytes sent"
    assert elapsed < 3.0, f"the 413 took {elapsed:.2f} s"
    assert sent < BIG // 2, f"the server took {sent} of {BIG} bytes before answering"
    assert after - before < 20 * 1024 * 1024, f"RSS {before >> 20} → {after >> 20} MB"
    # the answer names the limit, as JSON, and the server goes on serving
    r = httpx.post(f"{served.url}/api/tasks", content=b"x" * (LIMIT + 1), timeout=10)
    assert r.status_code == 413
    assert str(LIMIT) in r.json()["detail"] and "--max-body-bytes" in r.json()["detail"]
    assert httpx.get(f"{served.url}/api", timeout=10).status_code == 200


def _closed_within(sock: socket.socket, bound: float) -> float:
    """Seconds until the server closed ``sock`` (it sends nothing); fails after ``bound``."""
    t0 = time.monotonic()
    sock.settimeout(bound)
    try:
        data = sock.recv(65536)
    except TimeoutError:
        raise AssertionError(f"the connection was still open after {bound} s") from None
    except ConnectionResetError:
        data = b""
    assert data == b"", f"the server answered {data[:80]!r}"
    return time.monotonic() - t0


def test_limits__half_sent_requests_are_closed(served: Served) -> None:
    bound = TIMEOUT + 2.0
    addr = ("127.0.0.1", served.port)
    # half a request head
    with socket.create_connection(addr, timeout=5) as sock:
        sock.sendall(b"POST /api/tasks HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-")
        took = _closed_within(sock, bound)
        assert took >= TIMEOUT * 0.5, f"closed after {took:.2f} s, before the timeout"
    # a head sent one byte at a time, never idle for long (slowloris proper)
    with socket.create_connection(addr, timeout=5) as sock:
        t0 = time.monotonic()
        line = b"GET /api/tasks HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: " + b"a" * 200
        closed = False
        for byte in line:
            try:
                sock.sendall(bytes([byte]))
            except (BrokenPipeError, ConnectionResetError):
                closed = True
                break
            readable, _, _ = select.select([sock], [], [], 0.1)
            if readable:
                try:
                    closed = sock.recv(1) == b""
                except ConnectionResetError:
                    closed = True
                break
            if time.monotonic() - t0 > bound:
                break
        assert closed, f"still open after {time.monotonic() - t0:.1f} s of a trickled head"
    # a complete head whose body never comes
    with socket.create_connection(addr, timeout=5) as sock:
        sock.sendall(
            b"POST /api/tasks HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
            b"Authorization: Bearer " + served.viewer.encode() + b"\r\n"
            b"Content-Length: 100\r\n\r\n" + b'{"start": [1'
        )
        _closed_within(sock, bound)
    # a connection that sends nothing
    with socket.create_connection(addr, timeout=5) as sock:
        _closed_within(sock, bound)


def test_limits__complete_requests_and_the_live_feed_are_not_cut(served: Served) -> None:
    headers = {"Authorization": f"Bearer {served.viewer}"}
    with httpx.Client(base_url=served.url, headers=headers, timeout=10) as c:
        assert c.get("/api/tasks").status_code == 200
        time.sleep(TIMEOUT + 0.5)  # kept alive past the request timeout: still usable
        assert c.get("/api/tasks").status_code == 200
        events = 0
        t0 = time.monotonic()
        with c.stream("GET", "/api/events") as stream:
            assert stream.status_code == 200
            for line in stream.iter_lines():
                if line.startswith("event: state"):
                    events += 1
                if time.monotonic() - t0 > 3 * TIMEOUT:
                    break
        assert time.monotonic() - t0 > 3 * TIMEOUT and events >= 3, events


# ----------------------------------------------------------------------------- schema bounds


def _names(r: httpx.Response, field: str) -> None:
    assert r.status_code == 422, r.text[:500]
    locs = [item["loc"] for item in r.json()["detail"]]
    assert any(field in loc for loc in locs), locs


@pytest.fixture(scope="module")
def roomy(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Live]:
    """A server whose body limit lets 200 000 parts through to the schema."""
    server = Live(
        f"sqlite:///{tmp_path_factory.mktemp('parts') / 'fleet.db'}",
        max_body_bytes=16 * 1024 * 1024,
    )
    _robot(server)
    yield server
    server.stop()


def _robot(server: Live) -> None:
    """A REST robot, so that tasks of ability 0 are accepted."""
    r = server.client.post("/api/robots", json={"id": "amr-0", "position": [0.0, 0.0]})
    assert r.status_code == 201, r.text


def _task(**fields: Any) -> dict[str, Any]:
    return {"start": [1, 1], "end": [2, 3], **fields}


def test_limits__a_basket_holds_at_most_1000_parts(roomy: Live) -> None:
    parts = [{"name": "p", "quantity": 1}] * 200_000
    t0 = time.monotonic()
    r = roomy.client.post("/api/tasks", json=_task(basket={"label": "b", "parts": parts}))
    took = time.monotonic() - t0
    _names(r, "parts")
    assert "1000" in r.text
    assert took < 5.0, f"the 422 took {took:.1f} s"
    r = roomy.client.post("/api/tasks", json=_task(basket={"label": "b", "parts": parts[:1001]}))
    _names(r, "parts")
    r = roomy.client.post("/api/tasks", json=_task(basket={"label": "b", "parts": parts[:1000]}))
    assert r.status_code == 201, r.text[:300]
    assert len(r.json()["basket"]["parts"]) == 1000
    assert roomy.client.get("/api/tasks").json()[-1]["id"] == r.json()["id"]


@pytest.mark.parametrize("kind", KINDS)
def test_limits__part_quantity_fits_the_column(kind: str, tmp_path: Path) -> None:
    with fresh_database(kind, tmp_path) as url:
        server = Live(url)
        try:
            _robot(server)
            for quantity in (2**31, 2**63, 10**30, True, 0):
                basket = {"label": "b", "parts": [{"name": "p", "quantity": quantity}]}
                _names(server.client.post("/api/tasks", json=_task(basket=basket)), "quantity")
            basket = {"label": "b", "parts": [{"name": "p", "quantity": 2**31 - 1}]}
            r = server.client.post("/api/tasks", json=_task(basket=basket))
            assert r.status_code == 201, r.text
            stored = server.client.get(f"/api/tasks/{r.json()['id']}").json()
            assert stored["basket"]["parts"] == [{"name": "p", "quantity": 2**31 - 1}]
        finally:
            server.stop()


def test_limits__booleans_are_not_numbers_and_ids_are_not_dots(live_module: Live) -> None:
    c = live_module.client
    assert c.post("/api/robots", json={"id": "amr-b", "position": [0, 0]}).status_code == 201
    cases: list[tuple[str, str, dict[str, Any], str]] = [
        ("post", "/api/tasks", _task(deadline=True), "deadline"),
        ("post", "/api/tasks", _task(deadline=False), "deadline"),
        ("post", "/api/tasks", _task(deadline=12.0), "deadline"),
        ("post", "/api/tasks", {"start": [True, 0], "end": [2, 3]}, "start"),
        ("post", "/api/tasks", {"start": [1, 1], "end": [2, False]}, "end"),
        ("post", "/api/tasks", _task(ability=True), "ability"),
        ("post", "/api/tasks", _task(id="."), "id"),
        ("post", "/api/tasks", _task(id=".."), "id"),
        ("post", "/api/tasks", _task(id="..."), "id"),
        ("post", "/api/tasks", _task(robot=".."), "robot"),
        ("post", "/api/robots", {"id": "..", "position": [0, 0]}, "id"),
        ("post", "/api/robots", {"id": "amr-c", "position": [True, 0]}, "position"),
        ("post", "/api/robots", {"id": "amr-c", "battery": True}, "battery"),
        ("put", "/api/robots/amr-b/state", {"position": [0, True]}, "position"),
        ("put", "/api/robots/amr-b/state", {"position": [0, 0], "distance": True}, "distance"),
        ("patch", "/api/auctioneer", {"lookahead": True}, "lookahead"),
        ("patch", "/api/auctioneer", {"tick_s": True}, "tick_s"),
        ("patch", "/api/auctioneer", {"queue": False}, "queue"),
    ]
    for method, path, body, field in cases:
        r = c.request(method.upper(), path, json=body)
        assert r.status_code == 422, (method, path, body, r.status_code, r.text[:300])
        _names(r, field)
    assert c.get("/api/tasks").json() == []
    assert c.get("/api/auctioneer").json()["lookahead"] != 1
    # what stays valid: integers where floats go, ISO times, ids with dots among other characters
    assert c.post("/api/tasks", json=_task(deadline=10**6, id="a.b")).status_code == 201
    r = c.post("/api/tasks", json=_task(deadline="2999-01-01T00:00:00Z", id=".hidden"))
    assert r.status_code == 201, r.text
    assert c.put("/api/robots/amr-b/state", json={"position": [1, 2]}).status_code == 200
    for tid in ("a.b", ".hidden"):
        assert c.post(f"/api/tasks/{tid}/cancel").status_code == 200
