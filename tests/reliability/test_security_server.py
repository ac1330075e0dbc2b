"""Server-side security (issue 8, part 3): exposure defaults, the token CLI, HTTPS, the rate
limit on task creation, and secrets that never reach the logs.

``fleetbid serve`` runs as a real process where its start-up and logs are the point; otherwise
the server runs in the test process on real sockets.
"""

from __future__ import annotations

import json
import os
import ssl
import subprocess
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from sqlalchemy.engine import make_url

from fleetbid.cli import main
from fleetbid.service import auth
from support.common import fleetbid_cmd, free_port, popen_logged, stop_process, wait_port
from support.databases import server_database
from support.mqtt import MQTT_USERS, Broker, private_mosquitto
from support.reliability import Live
from support.security import PEPPER, self_signed, start_secure
from support.servers import FREE_BROKER_PORTS

__all__ = ["private_mosquitto"]


def run_cli(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*fleetbid_cmd(), *args],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, **(env or {})},
    )


def in_process(capsys: pytest.CaptureFixture[str], *args: str) -> subprocess.CompletedProcess[str]:
    """``fleetbid ARGS`` in this process (the same ``main`` as the command; faster)."""
    capsys.readouterr()
    code = main(list(args))
    got = capsys.readouterr()
    return subprocess.CompletedProcess(list(args), code, got.out, got.err)


def one_error_line(done: subprocess.CompletedProcess[str], flag: str) -> str:
    assert done.returncode == 2, (done.returncode, done.stderr)
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"fleetbid: error: {flag}: "), lines[0]
    return lines[0]


class Served:
    """``fleetbid serve`` as a process; ``stop()`` returns everything it printed."""

    def __init__(self, tmp: Path, *args: str, env: dict[str, str] | None = None) -> None:
        self.port = free_port()
        self.log = tmp / f"serve-{self.port}.log"
        argv = [*fleetbid_cmd(), "serve", "--port", str(self.port), *args, *FREE_BROKER_PORTS]
        self.proc = popen_logged(argv, self.log, env={**os.environ, **(env or {})})
        self.url = f"http://127.0.0.1:{self.port}"
        try:
            wait_port(self.port, 60, "fleetbid serve")
        except AssertionError:
            raise AssertionError(self.stop()) from None

    def stop(self) -> str:
        stop_process(self.proc)
        return self.log.read_text(errors="replace")


# ----------------------------------------------------------------------------- exposure


def test_server__not_on_another_interface_without_auth(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    db = f"sqlite:///{tmp_path / 'f.db'}"
    done = run_cli("serve", "--host", "0.0.0.0", "--db", db, "--port", str(free_port()))
    line = one_error_line(done, "--host")  # the real command: exit status 2, one line
    assert "--auth tokens" in line and "--insecure" in line
    done = in_process(capsys, "demo", "--host", "192.0.2.1", "--db", db)
    one_error_line(done, "--host")
    one_error_line(in_process(capsys, "serve", "--auth", "basic", "--db", db), "--auth")
    one_error_line(in_process(capsys, "serve", "--task-rate", "-1", "--db", db), "--task-rate")
    one_error_line(in_process(capsys, "serve", "--config", str(tmp_path / "no.env")), "--config")
    key = tmp_path / "key.pem"
    done = in_process(capsys, "serve", "--ssl-keyfile", str(key), "--db", db)
    one_error_line(done, "--ssl-certfile")
    # on all interfaces with authentication: it starts, and wants a token
    served = Served(tmp_path, "--host", "0.0.0.0", "--auth", "tokens", "--db", db)
    try:
        assert httpx.get(f"{served.url}/api/tasks", timeout=10).status_code == 401
    finally:
        served.stop()
    # or, told --insecure, without; it warns
    served = Served(tmp_path, "--host", "0.0.0.0", "--insecure", "--db", db)
    try:
        assert httpx.get(f"{served.url}/api/tasks", timeout=10).status_code == 200
    finally:
        log = served.stop()
    assert "authentication is off: anyone who reaches 0.0.0.0" in log


# ----------------------------------------------------------------------------- token CLI


def test_server__token_cli_prints_once_lists_and_revokes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    db = f"sqlite:///{tmp_path / 'f.db'}"
    config = tmp_path / "fleetbid.env"
    config.write_text(f"FLEETBID_TOKEN_PEPPER={PEPPER}\n")
    base = ["--db", db, "--config", str(config)]
    done = run_cli("token", "create", "--role", "operator", "--name", "line-3", *base)
    assert done.returncode == 0, done.stderr
    token = done.stdout.strip()
    assert done.stdout == token + "\n" and token.startswith("fbt_")
    assert "shown only this once" in done.stderr and token not in done.stderr
    done = in_process(capsys, "token", "create", "--role", "robot", "--robot", "amr-7", *base)
    robot_token = done.stdout.strip()
    listed = in_process(capsys, "token", "list", "--json", *base)
    assert listed.returncode == 0, listed.stderr
    rows = json.loads(listed.stdout.splitlines()[-1])["tokens"]
    assert [(r["id"], r["name"], r["role"], r["robot"]) for r in rows] == [
        (1, "line-3", "operator", None),
        (2, "amr-7", "robot", "amr-7"),
    ]
    assert token not in listed.stdout and robot_token not in listed.stdout
    one_error_line(in_process(capsys, "token", "create", "--role", "root", *base), "--role")
    one_error_line(in_process(capsys, "token", "create", "--role", "robot", *base), "--robot")
    one_error_line(in_process(capsys, "token", "revoke", "99", *base), "TOKEN_ID")
    one_error_line(in_process(capsys, "token", "revoke", str(10**30), *base), "TOKEN_ID")
    # the server (same database, same pepper) accepts the token, and refuses it once revoked
    live = Live(db, auth="tokens", token_pepper=PEPPER)
    try:
        headers = {"Authorization": f"Bearer {token}"}
        assert live.client.get("/api/tasks", headers=headers).status_code == 200
        wrong = Live(db, auth="tokens", token_pepper="another-pepper")
        try:  # another pepper: the stored hashes do not match
            assert wrong.client.get("/api/tasks", headers=headers).status_code == 401
        finally:
            wrong.stop()
        done = in_process(capsys, "token", "revoke", "1", *base)
        assert done.returncode == 0 and "revoked token 1" in done.stderr
        assert live.client.get("/api/tasks", headers=headers).status_code == 401
    finally:
        live.stop()


# ----------------------------------------------------------------------------- HTTPS


def test_server__serves_https_with_a_self_signed_certificate(tmp_path: Path) -> None:
    key, cert = self_signed(tmp_path)
    live = Live(f"sqlite:///{tmp_path / 'f.db'}", ssl_keyfile=key, ssl_certfile=cert)
    try:
        assert live.url.startswith("https://127.0.0.1:")
        trusting = ssl.create_default_context(cafile=str(cert))
        with httpx.Client(base_url=live.url, verify=trusting, timeout=10) as client:
            r = client.get("/api/health")
            assert r.status_code == 200 and r.json()["status"] == "ok"
        with pytest.raises(httpx.ConnectError):  # not signed by a CA the client trusts
            httpx.get(f"{live.url}/api/health", timeout=10)
        with pytest.raises(httpx.HTTPError):  # plain HTTP on the TLS port
            httpx.get(live.url.replace("https://", "http://") + "/api/health", timeout=10)
    finally:
        live.client.close()
        live.background.stop()


# ----------------------------------------------------------------------------- rate limit


def test_server__task_creation_is_rate_limited_per_token(tmp_path: Path) -> None:
    server = start_secure(f"sqlite:///{tmp_path / 'f.db'}", task_rate=2.0, task_burst=3)
    try:
        c = server.live.client
        robot = {"id": "amr-1", "ability": 0, "position": [0.0, 0.0]}
        assert c.post("/api/robots", json=robot, headers=server.headers("admin")).status_code == 201
        body = {"start": [1, 1], "end": [2, 2]}
        op = server.headers("operator")
        codes = [c.post("/api/tasks", json=body, headers=op).status_code for _ in range(4)]
        assert codes == [201, 201, 201, 429]
        r = c.post("/api/tasks", json=body, headers=op)
        assert r.status_code == 429 and r.headers["retry-after"] == "1"
        assert r.json()["detail"].startswith("rate limit: at most 2 tasks/s (bursts of 3)")
        other = {"Authorization": f"Bearer {server.issue('operator')}"}  # its own bucket
        assert c.post("/api/tasks", json=body, headers=other).status_code == 201
        assert c.get("/api/tasks", headers=op).status_code == 200  # reads are not limited
        time.sleep(0.6)  # 2 per second: one more after 0.5 s
        assert c.post("/api/tasks", json=body, headers=op).status_code == 201
        assert c.post("/api/tasks", json=body, headers=op).status_code == 429
    finally:
        server.live.stop()
    # without authentication: per client address
    live = Live(f"sqlite:///{tmp_path / 'g.db'}", task_rate=1.0, task_burst=1)
    try:
        robot = {"id": "amr-1", "ability": 0, "position": [0.0, 0.0]}
        assert live.client.post("/api/robots", json=robot).status_code == 201
        body = {"start": [1, 1], "end": [2, 2]}
        assert live.client.post("/api/tasks", json=body).status_code == 201
        r = live.client.post("/api/tasks", json=body)
        assert r.status_code == 429 and r.headers["retry-after"] == "1"
    finally:
        live.stop()


# ----------------------------------------------------------------------------- secrets


@pytest.fixture
def postgres_with_password() -> Iterator[tuple[str, str]]:
    """A fresh PostgreSQL database and a URL with a password in it: ``(url, password)``.

    The local server trusts loopback, so a made-up password connects; where the admin URL has
    a real password, that one is the secret the test looks for."""
    with server_database("postgresql") as created:
        url = make_url(created)
        password = url.password or f"db-secret-{uuid.uuid4().hex[:8]}"
        yield url.set(password=password).render_as_string(hide_password=False), str(password)


def test_server__secrets_never_reach_logs_or_api(
    tmp_path: Path, private_mosquitto: Broker, postgres_with_password: tuple[str, str]
) -> None:
    db, db_password = postgres_with_password
    pepper = f"pepper-{uuid.uuid4().hex}"
    mqtt_password = MQTT_USERS["master"]
    config = tmp_path / "fleetbid.env"  # secrets from a file (the database URL: environment)
    config.write_text(f"FLEETBID_TOKEN_PEPPER={pepper}\nFLEETBID_MQTT_PASSWORD={mqtt_password}\n")
    config.chmod(0o600)
    env = {"FLEETBID_DB": db}
    args = ["--auth", "tokens", "--config", str(config), "--mqtt", private_mosquitto.url]
    served = Served(tmp_path, *args, "--mqtt-user", "master", env=env)
    seen: list[str] = []
    try:
        done = run_cli("token", "create", "--role", "admin", "--config", str(config), env=env)
        assert done.returncode == 0, done.stderr
        seen.append(done.stderr)
        headers = {"Authorization": f"Bearer {done.stdout.strip()}"}
        with httpx.Client(base_url=served.url, headers=headers, timeout=10) as c:
            health = c.get("/api/health")
            assert health.status_code == 200, health.text
            assert health.json()["database"]["url"].count("***") == 1
            deadline = time.monotonic() + 15
            while not (vda := c.get("/api/vda5050").json())["connected"]:
                assert time.monotonic() < deadline, f"the master did not log in: {vda}"
                time.sleep(0.1)
            seen += [health.text, json.dumps(vda)]
            seen.append(httpx.get(f"{served.url}/api/tasks", timeout=10).text)  # a 401
            bad = {"Authorization": f"Bearer {pepper}"}
            seen.append(httpx.get(f"{served.url}/api/tasks", headers=bad, timeout=10).text)
            seen.append(c.post("/api/tasks", json={"start": [99, 99], "end": [0, 0]}).text)
    finally:
        log = served.stop()
    assert "settings: {" in log  # the printed configuration
    assert "'token_pepper': '***'" in log and "'mqtt_password': '***'" in log
    assert f":***@{make_url(db).host}" in log
    for what, secret in (("pepper", pepper), ("MQTT", mqtt_password), ("DB", db_password)):
        assert secret not in log, f"the {what} secret is in the server's log"
        for text_ in seen:
            assert secret not in text_, f"the {what} secret is in an answer: {text_[:200]}"
    assert "tokens" in log and auth.PREFIX not in log  # no token either
