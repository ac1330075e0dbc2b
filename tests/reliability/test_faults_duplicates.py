"""Messages duplicated or re-delivered change nothing (issue 8, faults): ZeroMQ and REST.

A robot on the Command broker (a raw DEALER socket, so the test decides every frame) sends its
pickup and completion, then the completion again, the stale pickup, and the completion once more
from a new connection with the same identity (a robot that reconnected and resends what was not
acknowledged). Every report is acknowledged; the task is completed once, with one pickup, one
assignment and one completion event. A completion from a robot that does not hold the task is
answered with ``cancel`` and changes nothing. Over REST: the same progress twice, the same
client id twice. (MQTT re-deliveries: ``test_faults_mqtt.py``.)
"""

from __future__ import annotations

import json
from typing import Any

import zmq

from fleetbid.contracts import protocol
from support.common import wait_until
from support.faults import assert_invariants
from support.reliability import Live


class RawRobot:
    def __init__(self, ctx: zmq.Context[zmq.Socket[bytes]], endpoint: str, robot: str) -> None:
        self.robot = robot
        self.sock = ctx.socket(zmq.DEALER)
        self.sock.setsockopt(zmq.IDENTITY, robot.encode())
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.connect(endpoint)

    def send(self, msg: protocol.BaseModel) -> None:
        self.sock.send(protocol.encode(msg))

    def recv_until(self, kind: str, timeout: float = 10) -> list[dict[str, Any]]:
        """Every message up to and including the first of type ``kind``."""
        got: list[dict[str, Any]] = []

        def one() -> bool:
            if self.sock.poll(50):
                got.append(json.loads(self.sock.recv()))
                return got[-1]["type"] == kind
            return False

        wait_until(one, timeout, f"{kind} for {self.robot}", every=0)
        return got

    def update(self, task: str, event: str) -> None:
        self.send(protocol.TaskUpdate(robot=self.robot, task=task, event=event))  # type: ignore[arg-type]


def test_duplicate_reports_zmq__one_completion(live: Live) -> None:
    ctx: zmq.Context[zmq.Socket[bytes]] = zmq.Context()
    try:
        a = RawRobot(ctx, live.command, "dup-a")
        b = RawRobot(ctx, live.command, "dup-b")
        for r in (a, b):
            r.send(protocol.Register(robot=r.robot, position=(0.0, 0.0), bidder="server"))
            r.recv_until("registered")
        created = live.client.post(
            "/api/tasks", json={"id": "d1", "start": [1, 1], "end": [4, 4], "robot": "dup-a"}
        )
        assert created.status_code == 201, created.text
        assert any(m["type"] == "assign" for m in a.recv_until("assign"))

        a.update("d1", "picked_up")
        a.recv_until("update_ack")
        for event in ("completed", "completed", "picked_up", "completed"):
            a.update("d1", event)
            acks = [m for m in a.recv_until("update_ack") if m["type"] == "update_ack"]
            assert acks[-1] == {"v": 1, "type": "update_ack", "task": "d1", "event": event}
        again = RawRobot(ctx, live.command, "dup-a")  # reconnected, resends what it had sent
        again.update("d1", "completed")
        again.recv_until("update_ack")
        b.update("d1", "completed")  # not its task
        replies = b.recv_until("update_ack")
        assert {"v": 1, "type": "cancel", "task": "d1", "reason": "not held by this robot"} in [
            {k: m[k] for k in ("v", "type", "task", "reason")} for m in replies if "reason" in m
        ]
    finally:
        ctx.destroy(linger=0)

    task = live.client.get("/api/tasks/d1").json()
    assert task["status"] == "completed" and task["robot"] == "dup-a"
    moves = [(e["from_status"], e["to_status"]) for e in task["events"] if e["to_status"]]
    assert moves == [(None, "queued"), ("queued", "assigned"), ("assigned", "picked_up"),
                     ("picked_up", "completed")]  # fmt: skip
    assert [(x["robot"], x["outcome"]) for x in task["assignments"]] == [("dup-a", "completed")]
    assert live.client.get("/api/metrics").json()["counts"]["completed"] == 1
    assert_invariants(str(live.settings.db), ["d1"])


def test_duplicate_requests_rest__one_task_one_completion(live: Live) -> None:
    c = live.client
    assert c.post("/api/robots", json={"id": "rest-1", "position": [0, 0]}).status_code == 201
    body = {"id": "r1", "start": [1, 0], "end": [1, 5], "robot": "rest-1"}
    first = c.post("/api/tasks", json=body)
    second = c.post("/api/tasks", json=body)  # the client did not see the first answer
    assert (first.status_code, second.status_code) == (201, 200)
    assert second.json()["id"] == first.json()["id"]
    for event in ("picked_up", "completed", "completed", "picked_up"):
        r = c.post("/api/tasks/r1/progress", json={"robot": "rest-1", "event": event})
        assert r.status_code == 200, r.text
    assert len(c.get("/api/tasks").json()) == 1
    task = c.get("/api/tasks/r1").json()
    assert sum(e["to_status"] == "completed" for e in task["events"]) == 1
    assert_invariants(str(live.settings.db), ["r1"])
