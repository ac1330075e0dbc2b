"""Robots authenticate (issue 8, part 3): with ``--auth tokens`` every ZeroMQ message carries the
robot's token, and a message whose token is not the claimed robot's is dropped and counted.

Real robot agents (``fleetbid robot`` processes taking the token from the environment or a
file) and raw ZeroMQ sockets playing an impostor robot.
"""

from __future__ import annotations

import os
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zmq

from fleetbid.contracts import protocol
from fleetbid.service import auth
from support.common import fleetbid_cmd, stop_processes, wait_until
from support.robots import RobotProcs
from support.security import Secure, secure

__all__ = ["secure"]


def rejected(server: Secure, reason: str) -> int:
    health = server.live.client.get("/api/health", headers=server.headers(auth.VIEWER)).json()
    return int(health["brokers"]["rejected_by_reason"].get(reason, 0))


def robots(server: Secure) -> dict[str, dict[str, object]]:
    listed = server.live.client.get("/api/robots", headers=server.headers(auth.VIEWER)).json()
    return {r["id"]: r for r in listed}


def task_status(server: Secure, task: str) -> str:
    r = server.live.client.get(f"/api/tasks/{task}", headers=server.headers(auth.VIEWER))
    return str(r.json()["status"])


@pytest.fixture
def spawn(tmp_path: Path) -> Iterator[Callable[..., None]]:
    """``spawn(command, robot_id, *extra, env=None)``: a ``fleetbid robot`` process without this
    environment's ``FLEETBID_ROBOT_TOKEN`` (but with ``env``); all are stopped at teardown."""
    robots = RobotProcs(tmp_path)

    def start(command: str, rid: str, *extra: str, env: dict[str, str] | None = None) -> None:
        full_env = {k: v for k, v in os.environ.items() if k != "FLEETBID_ROBOT_TOKEN"}
        robots.spawn(command, rid, (0, 0), *extra, env={**full_env, **(env or {})})

    yield start
    stop_processes(robots.procs)


def test_robots__agents_with_and_without_their_token(
    secure: Secure, spawn: Callable[..., None], tmp_path: Path
) -> None:
    other = tmp_path / "amr-4.token"
    other.write_text(secure.issue(auth.ROBOT, "amr-2") + "\n")  # a real token, of another robot
    command = secure.live.command
    spawn(command, "amr-1", env={"FLEETBID_ROBOT_TOKEN": secure.tokens[auth.ROBOT]})
    spawn(command, "amr-3")
    spawn(command, "amr-4", "--token-file", str(other))
    wait_until(lambda: "amr-1" in robots(secure), 30, "amr-1 registered")
    c = secure.live.client
    r = c.post(
        "/api/tasks", json={"start": [1, 1], "end": [2, 3]}, headers=secure.headers("operator")
    )
    assert r.status_code == 201, r.text
    task = r.json()["id"]
    wait_until(lambda: task_status(secure, task) == "completed", 30, f"{task} completed")
    assert c.get(f"/api/tasks/{task}", headers=secure.headers("viewer")).json()["robot"] == "amr-1"
    wait_until(lambda: rejected(secure, "auth") >= 4, 10, "the two impostors' messages dropped")
    assert set(robots(secure)) == {"amr-1"}  # amr-3 (no token), amr-4 (amr-2's) never joined


def test_robots__an_impostor_cannot_report_bid_or_complete_for_another(secure: Secure) -> None:
    """amr-2 (with its own valid token) claims to be amr-1: every message is dropped."""
    own, theirs = secure.tokens[auth.ROBOT], secure.issue(auth.ROBOT, "amr-2")
    ctx = zmq.Context()

    def dealer(identity: str) -> zmq.Socket[bytes]:
        sock = ctx.socket(zmq.DEALER)
        sock.setsockopt(zmq.IDENTITY, identity.encode())
        sock.setsockopt(zmq.LINGER, 0)
        sock.connect(secure.live.command)
        return sock

    try:
        real, fake = dealer("amr-1"), dealer("amr-2")
        real.send(protocol.encode(protocol.Register(robot="amr-1", position=(0, 0), token=own)))
        assert real.poll(10000), "no answer to a register with the right token"
        assert protocol.parse_server_message(real.recv()).type == "registered"
        r = secure.live.client.post(
            "/api/tasks",
            json={"start": [1, 1], "end": [2, 3], "robot": "amr-1"},
            headers=secure.headers("operator"),
        )
        task = r.json()["id"]
        before = rejected(secure, "auth")
        forged = [
            protocol.TaskUpdate(robot="amr-1", task=task, event="picked_up", token=theirs),
            protocol.TaskUpdate(robot="amr-1", task=task, event="completed", token=theirs),
            protocol.Heartbeat(robot="amr-1", position=(9, 9), token=theirs),
            protocol.Deregister(robot="amr-1", token=theirs),
            protocol.TaskUpdate(robot="amr-1", task=task, event="completed"),  # no token
        ]
        for msg in forged:
            fake.send(protocol.encode(msg))
        push = ctx.socket(zmq.PUSH)
        push.setsockopt(zmq.LINGER, 0)
        push.connect(secure.live.fleet.brokers.endpoints["bidding"])
        push.send(
            protocol.encode(
                protocol.BidMsg(
                    robot="amr-1",
                    round=1,
                    bids=[protocol.BidEntry(task=task, level=10)],
                    token=theirs,
                )
            )
        )
        wait_until(lambda: rejected(secure, "auth") >= before + 6, 10, "6 forged messages dropped")
        assert task_status(secure, task) == "assigned"
        amr1 = robots(secure)["amr-1"]
        assert amr1["status"] != "removed" and amr1["position"] == [0.0, 0.0]
        assert not fake.poll(300), "the server answered a forged message"
        # the real robot, with its own token, completes its task
        for event in ("picked_up", "completed"):
            real.send(
                protocol.encode(
                    protocol.TaskUpdate(robot="amr-1", task=task, event=event, token=own)
                )
            )
        wait_until(lambda: task_status(secure, task) == "completed", 10, f"{task} completed")
        # a revoked token is refused on the brokers within auth.CACHE_S
        admin = secure.headers(auth.ADMIN)
        listed = secure.live.client.get("/api/tokens", headers=admin).json()
        mine = next(t["id"] for t in listed if t["robot"] == "amr-1")
        assert secure.live.client.delete(f"/api/tokens/{mine}", headers=admin).status_code == 200
        time.sleep(auth.CACHE_S + 0.2)
        before = rejected(secure, "auth")
        real.send(protocol.encode(protocol.Heartbeat(robot="amr-1", position=(1, 1), token=own)))
        wait_until(lambda: rejected(secure, "auth") == before + 1, 10, "revoked token refused")
    finally:
        ctx.destroy(linger=0)  # closes every socket of the context, then terminates it


def test_robots__token_field_is_optional_with_auth_off() -> None:
    msg = protocol.parse_robot_message(b'{"v": 1, "type": "deregister", "robot": "amr-1"}')
    assert msg.token is None
    with pytest.raises(protocol.BadMessage, match="invalid"):
        protocol.parse_robot_message(
            b'{"v": 1, "type": "deregister", "robot": "a", "token": "' + b"x" * 200 + b'"}'
        )


def test_robots__cli_token_file_errors_exit_2(tmp_path: Path) -> None:
    for path in (tmp_path / "missing", tmp_path / "empty"):
        if path.name == "empty":
            path.write_text("\n")
        done = subprocess.run(
            [*fleetbid_cmd(), "robot", "--id", "a", "--token-file", str(path)],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert done.returncode == 2, done.stderr
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("fleetbid: error: --token-file: "), lines
