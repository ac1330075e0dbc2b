"""Robot removal revokes the robot's tokens, and tokens expire (fleet service hardening).

A removed robot used to come back: after ``DELETE /api/robots/z1`` the agent, restarted with
its still-valid robot token, registered again and took work. Now the removal revokes every
token of the robot (the brokers refuse them at once, not after their 5 s cache), and an admin
re-admits the robot by issuing a new token. Tokens take an optional expiry (``--expires-in``,
the API's ``expires_in``): an expired token is 401 ``token expired …`` on the API and dropped
on the robot link. Real components: a live server with ``--auth tokens``, ``fleetbid robot``
processes, raw ZeroMQ sockets, the ``fleetbid token`` command.
"""

from __future__ import annotations

import json
import os
import subprocess
import time
from collections.abc import Callable, Iterator
from datetime import datetime
from pathlib import Path

import pytest
import zmq
from sqlalchemy import select

from fleetbid.cli import main
from fleetbid.contracts import protocol
from fleetbid.service import auth
from fleetbid.service.db.models import ApiToken
from support.common import stop_processes, wait_until
from support.reliability import Live
from support.robots import RobotProcs
from support.security import PEPPER, Secure, secure

__all__ = ["secure"]

A, OP, V = auth.ADMIN, auth.OPERATOR, auth.VIEWER


def rejected(server: Secure) -> int:
    health = server.live.client.get("/api/health", headers=server.headers(V)).json()
    return int(health["brokers"]["rejected_by_reason"].get("auth", 0))


def robot_status(server: Secure, rid: str) -> str | None:
    r = server.live.client.get(
        "/api/robots", params={"include_removed": True}, headers=server.headers(V)
    )
    return next((str(x["status"]) for x in r.json() if x["id"] == rid), None)


def token_rows(server: Secure, rid: str) -> list[ApiToken]:
    with server.live.fleet.session() as s:
        return list(s.scalars(select(ApiToken).where(ApiToken.robot_id == rid)))


@pytest.fixture
def agents(tmp_path: Path) -> Iterator[Callable[[str, str, str], subprocess.Popen[bytes]]]:
    """``agents(command, robot_id, token)``: a ``fleetbid robot`` process with that token in
    ``FLEETBID_ROBOT_TOKEN``; all are stopped at teardown."""
    procs = RobotProcs(tmp_path)

    def start(command: str, rid: str, token: str) -> subprocess.Popen[bytes]:
        env = {**os.environ, "FLEETBID_ROBOT_TOKEN": token}
        return procs.spawn(command, rid, (0, 0), env=env)

    yield start
    stop_processes(procs.procs)


def dealer(ctx: zmq.Context[zmq.Socket[bytes]], server: Secure, rid: str) -> zmq.Socket[bytes]:
    sock = ctx.socket(zmq.DEALER)
    sock.setsockopt(zmq.IDENTITY, rid.encode())
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(server.live.command)
    return sock


# ----------------------------------------------------------------------------- removal


def test_tokens__a_removed_robot_cannot_come_back_with_its_old_token(
    secure: Secure, agents: Callable[[str, str, str], subprocess.Popen[bytes]]
) -> None:
    c, admin = secure.live.client, secure.headers(A)
    old = secure.issue(auth.ROBOT, "z1")
    first = agents(secure.live.command, "z1", old)
    wait_until(lambda: robot_status(secure, "z1") == "idle", 30, "z1 registered")
    r = c.delete("/api/robots/z1", headers=admin)
    assert r.status_code == 200 and r.json()["status"] == "removed", r.text
    rows = token_rows(secure, "z1")
    assert rows and all(row.revoked_at is not None for row in rows)  # revoked by the removal
    listed = c.get("/api/tokens", headers=admin).json()
    assert all(t["revoked"] is not None for t in listed if t["robot"] == "z1")
    wait_until(lambda: first.poll() is not None, 15, "the removed agent stopped")

    # the agent restarted with the token it had: its register is dropped, it stays removed
    before = rejected(secure)
    again = agents(secure.live.command, "z1", old)
    wait_until(lambda: rejected(secure) >= before + 1, 30, "the old token's register dropped")
    time.sleep(1.0)  # its retries meanwhile: dropped as well
    assert robot_status(secure, "z1") == "removed"
    state = {"position": [1.0, 1.0], "battery": 0.9}
    r = c.put("/api/robots/z1/state", json=state, headers={"Authorization": f"Bearer {old}"})
    assert r.status_code == 401 and r.json()["detail"] == "invalid or revoked token"
    assert robot_status(secure, "z1") == "removed"
    again.kill()
    again.wait(10)

    # re-admitted: an admin issues a new robot token; with it the robot joins and takes work
    r = c.post("/api/tokens", json={"role": "robot", "robot": "z1"}, headers=admin)
    assert r.status_code == 201, r.text
    agents(secure.live.command, "z1", r.json()["token"])
    wait_until(lambda: robot_status(secure, "z1") == "idle", 30, "z1 registered again")
    r = c.post("/api/tasks", json={"start": [1, 1], "end": [2, 3]}, headers=secure.headers(OP))
    assert r.status_code == 201, r.text
    task = r.json()["id"]

    def completed() -> bool:
        got = c.get(f"/api/tasks/{task}", headers=secure.headers(V)).json()
        return bool(got["status"] == "completed" and got["robot"] == "z1")

    wait_until(completed, 30, f"{task} completed by the re-admitted z1")


def test_tokens__removal_refuses_the_old_token_at_once_on_both_links(secure: Secure) -> None:
    """No wait for the brokers' 5 s cache; REST and ZeroMQ alike; other robots untouched."""
    c, admin = secure.live.client, secure.headers(A)
    old, other = secure.issue(auth.ROBOT, "z2"), secure.issue(auth.ROBOT, "z3")
    ctx: zmq.Context[zmq.Socket[bytes]] = zmq.Context()
    try:
        z2, z3 = dealer(ctx, secure, "z2"), dealer(ctx, secure, "z3")
        for sock, rid, token in ((z2, "z2", old), (z3, "z3", other)):
            sock.send(protocol.encode(protocol.Register(robot=rid, position=(0, 0), token=token)))
            assert sock.poll(10000), f"no answer to {rid}'s register"
            assert protocol.parse_server_message(sock.recv()).type == "registered"
        z2.send(protocol.encode(protocol.Heartbeat(robot="z2", position=(0, 0), token=old)))
        assert z2.poll(10000)  # the check is cached now
        z2.recv()
        started = time.monotonic()
        assert c.delete("/api/robots/z2", headers=admin).status_code == 200
        assert z2.poll(10000), "no word of the removal"
        told = protocol.parse_server_message(z2.recv())
        assert isinstance(told, protocol.Error) and told.reregister is False
        before = rejected(secure)
        z2.send(protocol.encode(protocol.Register(robot="z2", position=(0, 0), token=old)))
        wait_until(lambda: rejected(secure) == before + 1, 10, "the old token's register dropped")
        assert time.monotonic() - started < auth.CACHE_S, "not at once (the cache's 5 s)"
        answers = []  # a heartbeat flushed after the removal may still be answered
        while z2.poll(300):
            answers.append(protocol.parse_server_message(z2.recv()).type)
        assert "registered" not in answers, answers
        assert robot_status(secure, "z2") == "removed"
        r = c.put(
            "/api/robots/z2/state",
            json={"position": [1.0, 1.0]},
            headers={"Authorization": f"Bearer {old}"},
        )
        assert r.status_code == 401
        # z3 keeps its token and its place
        z3.send(protocol.encode(protocol.Heartbeat(robot="z3", position=(1, 1), token=other)))
        assert z3.poll(10000) and protocol.parse_server_message(z3.recv()).type == "heartbeat_ack"
        assert all(row.revoked_at is None for row in token_rows(secure, "z3"))
        # an unknown robot: 404, and a token issued for it in advance stays valid
        spare = secure.issue(auth.ROBOT, "z9")
        assert c.delete("/api/robots/z9", headers=admin).status_code == 404
        assert [row.revoked_at for row in token_rows(secure, "z9")] == [None]
        assert secure.live.fleet.auth.lookup(spare) is not None
    finally:
        ctx.destroy(linger=0)


# ----------------------------------------------------------------------------- expiry


def test_tokens__api_tokens_expire(secure: Secure) -> None:
    c, admin = secure.live.client, secure.headers(A)
    r = c.post(
        "/api/tokens", json={"role": "operator", "name": "shift", "expires_in": "2s"}, headers=admin
    )
    assert r.status_code == 201, r.text
    issued = r.json()
    created, expires = (datetime.fromisoformat(issued[k]) for k in ("created", "expires"))
    assert abs((expires - created).total_seconds() - 2.0) < 0.01 and issued["expired"] is False
    op = {"Authorization": f"Bearer {issued['token']}"}
    assert c.get("/api/tasks", headers=op).status_code == 200
    assert c.patch("/api/auctioneer", json={"lookahead": 4}, headers=op).status_code == 200

    def refused() -> bool:
        return c.get("/api/tasks", headers=op).status_code == 401

    wait_until(refused, 10, "the token expired")
    r = c.patch("/api/auctioneer", json={"lookahead": 5}, headers=op)
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
    assert r.json()["detail"].startswith("token expired at "), r.json()
    listed = {t["id"]: t for t in c.get("/api/tokens", headers=admin).json()}
    assert listed[issued["id"]]["expired"] is True
    assert listed[issued["id"]]["expires"] is not None and listed[issued["id"]]["revoked"] is None
    never = [t for t in listed.values() if t["id"] != issued["id"]]
    assert never and all(t["expires"] is None and t["expired"] is False for t in never)
    # accepted forms: 30d, 12h, 15m, 90s, a bare number of seconds (JSON number or string)
    for value, seconds in (("30d", 30 * 86400), ("12h", 43200), ("15m", 900), (90, 90), ("45", 45)):
        r = c.post("/api/tokens", json={"role": "viewer", "expires_in": value}, headers=admin)
        assert r.status_code == 201, (value, r.text)
        got = r.json()
        span = datetime.fromisoformat(got["expires"]) - datetime.fromisoformat(got["created"])
        assert abs(span.total_seconds() - seconds) < 0.01, (value, span)
    # bad input: 422 naming the field
    for bad in ("soon", "0s", -5, "30x", "", True, 1e12, "1e3", [1]):
        r = c.post("/api/tokens", json={"role": "viewer", "expires_in": bad}, headers=admin)
        assert r.status_code == 422, (bad, r.text)
        assert r.json()["detail"][0]["loc"] == ["body", "expires_in"], (bad, r.json())


def test_tokens__robot_tokens_expire_on_both_links(secure: Secure) -> None:
    c, admin = secure.live.client, secure.headers(A)
    r = c.post("/api/tokens", json={"role": "robot", "robot": "e1", "expires_in": 2}, headers=admin)
    assert r.status_code == 201, r.text
    token = r.json()["token"]
    bearer = {"Authorization": f"Bearer {token}"}
    ctx: zmq.Context[zmq.Socket[bytes]] = zmq.Context()
    try:
        sock = dealer(ctx, secure, "e1")
        sock.send(protocol.encode(protocol.Register(robot="e1", position=(0, 0), token=token)))
        assert sock.poll(10000) and protocol.parse_server_message(sock.recv()).type == "registered"
        state = {"position": [1.0, 1.0], "battery": 0.9}
        assert c.put("/api/robots/e1/state", json=state, headers=bearer).status_code == 200
        wait_until(
            lambda: c.put("/api/robots/e1/state", json=state, headers=bearer).status_code == 401,
            10,
            "the robot token expired on the API",
        )
        r = c.put("/api/robots/e1/state", json=state, headers=bearer)
        assert "token expired" in r.json()["detail"]
        # the brokers do not trust the cached check past the expiry
        before = rejected(secure)
        sock.send(protocol.encode(protocol.Heartbeat(robot="e1", position=(2, 2), token=token)))
        wait_until(lambda: rejected(secure) == before + 1, 10, "the expired token's heartbeat")
        assert not sock.poll(300), "the server answered a message with an expired token"
    finally:
        ctx.destroy(linger=0)


def _cli(capsys: pytest.CaptureFixture[str], *args: str) -> subprocess.CompletedProcess[str]:
    capsys.readouterr()
    code = main(list(args))
    got = capsys.readouterr()
    return subprocess.CompletedProcess(list(args), code, got.out, got.err)


def test_tokens__cli_expires_in(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    db = f"sqlite:///{tmp_path / 'f.db'}"
    config = tmp_path / "fleetbid.env"
    config.write_text(f"FLEETBID_TOKEN_PEPPER={PEPPER}\n")
    base = ["--db", db, "--config", str(config)]
    for bad in ("soon", "0", "0s", "-1h", "30x", "99999d"):
        done = _cli(capsys, "token", "create", "--role", "viewer", "--expires-in", bad, *base)
        assert done.returncode == 2, (bad, done.stderr)
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("fleetbid: error: --expires-in: "), lines
    done = _cli(capsys, "token", "create", "--role", "viewer", "--expires-in", "2s", *base)
    assert done.returncode == 0, done.stderr
    short = done.stdout.strip()
    assert short.startswith("fbt_") and "expires 20" in done.stderr
    done = _cli(capsys, "token", "create", "--role", "viewer", "--expires-in", "30d", *base)
    assert done.returncode == 0, done.stderr
    done = _cli(capsys, "token", "create", "--role", "admin", *base)
    assert done.returncode == 0, done.stderr
    listed = _cli(capsys, "token", "list", "--json", *base)
    rows = json.loads(listed.stdout.splitlines()[-1])["tokens"]
    spans = [
        None
        if r["expires"] is None
        else (datetime.fromisoformat(r["expires"]) - datetime.fromisoformat(r["created"]))
        for r in rows
    ]
    assert [None if s is None else round(s.total_seconds()) for s in spans] == [2, 30 * 86400, None]
    table = _cli(capsys, "token", "list", *base)
    assert table.returncode == 0 and "expires" in table.stdout
    live = Live(db, auth="tokens", token_pepper=PEPPER)
    try:
        headers = {"Authorization": f"Bearer {short}"}
        wait_until(
            lambda: live.client.get("/api/tasks", headers=headers).status_code == 401,
            10,
            "the 2 s token expired",
        )
        assert "token expired" in live.client.get("/api/tasks", headers=headers).json()["detail"]
    finally:
        live.stop()
    rows = json.loads(_cli(capsys, "token", "list", "--json", *base).stdout.splitlines()[-1])
    assert [r["expired"] for r in rows["tokens"]] == [True, False, False]
