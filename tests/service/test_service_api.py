"""The REST API of SPEC §9 on a live server (SQLite): bad input, idempotency, cancel, operator
assignment, run-time K/N, robots added and removed; and malformed broker messages."""

from __future__ import annotations

import json
from datetime import UTC, datetime, timedelta
from typing import Any

import httpx
import pytest
import zmq

from fleetbid.contracts import protocol
from support.common import wait_until
from support.servers import Live


@pytest.fixture
def live(sqlite_url: str, live_factory: Any) -> Live:
    server: Live = live_factory(sqlite_url, tick_s=0.05)
    server.fleet.run.paused = True  # rounds only when a test asks
    for rid, ability in (("r0", 0), ("r1", 1)):
        r = server.client.post("/api/robots", json={"id": rid, "ability": ability})
        assert r.status_code == 201, r.text
    return server


def field_of(r: httpx.Response) -> list[Any]:
    assert r.status_code == 422, r.text
    return list(r.json()["detail"][0]["loc"])


@pytest.mark.parametrize(
    ("body", "loc"),
    [
        ({"start": [10, 0], "end": [0, 0]}, ["body", "start"]),
        ({"start": [0, 0], "end": [0, -1]}, ["body", "end"]),
        ({"start": "nowhere", "end": [1, 1]}, ["body", "start"]),
        ({"start": [3, 3], "end": [3, 3]}, ["body", "end"]),
        ({"start": "dock", "end": [0, 0]}, ["body", "end"]),  # dock is [0, 0]
        ({"start": [0, 0], "end": [1, 1], "ability": 2}, ["body", "ability"]),
        ({"start": [0, 0], "end": [1, 1], "ability": 3}, ["body", "ability"]),
        ({"start": [0, 0], "end": [1, 1], "deadline": 0}, ["body", "deadline"]),
        (
            {"start": [0, 0], "end": [1, 1], "deadline": "2000-01-01T00:00:00Z"},
            ["body", "deadline"],
        ),
        ({"start": [0, 0]}, ["body", "end"]),
        ({"start": [0, 0], "end": [1, 1], "colour": "red"}, ["body", "colour"]),
    ],
)
def test_api__bad_task_is_422_naming_the_field(
    live: Live, body: dict[str, Any], loc: list[Any]
) -> None:
    assert field_of(live.client.post("/api/tasks", json=body))[: len(loc)] == loc
    assert live.client.get("/api/tasks").json() == []


def test_api__malformed_json_is_422(live: Live) -> None:
    r = live.client.post(
        "/api/tasks",
        content=b'{"start": [0, 0], "end": ',
        headers={"content-type": "application/json"},
    )
    assert field_of(r)[0] == "body"
    assert r.json()["detail"][0]["type"] == "json_invalid"


def test_api__task_from_stations_has_cells_default_deadline_and_basket(live: Live) -> None:
    body = {
        "start": "shelf-a",
        "end": "outbound",
        "basket": {"label": "B-17", "parts": [{"name": "bolt M6", "quantity": 40}]},
    }
    r = live.client.post("/api/tasks", json=body)
    assert r.status_code == 201, r.text
    task = r.json()
    assert (task["start"], task["end"]) == ([2, 4], [9, 9])
    assert (task["start_station"], task["end_station"]) == ("shelf-a", "outbound")
    assert task["status"] == "queued"
    # default deadline: create + d(start, end) + the default slack of 25 steps
    assert task["steps"]["deadline"] - task["steps"]["create"] == pytest.approx(12 + 25)
    assert task["basket"]["parts"] == [{"name": "bolt M6", "quantity": 40}]
    assert task["basket"]["location"] == [2, 4]


def test_api__client_id_is_idempotent(live: Live) -> None:
    body = {"id": "order-1", "start": [0, 0], "end": [5, 5], "deadline": 10**6}
    first = live.client.post("/api/tasks", json=body)
    again = live.client.post("/api/tasks", json=body)
    assert (first.status_code, again.status_code) == (201, 200)
    assert first.json() == again.json()
    other = live.client.post("/api/tasks", json={**body, "end": [6, 6]})
    assert other.status_code == 409
    assert len(live.client.get("/api/tasks").json()) == 1


def test_api__iso_deadline_and_step_deadline_agree(live: Live) -> None:
    soon = datetime.now(UTC) + timedelta(minutes=5)
    r = live.client.post(
        "/api/tasks", json={"start": [0, 0], "end": [1, 0], "deadline": soon.isoformat()}
    )
    assert r.status_code == 201, r.text
    assert datetime.fromisoformat(r.json()["deadline"]) == soon


def test_api__cancel_in_every_state_before_completion(live: Live) -> None:
    def new(**extra: Any) -> str:
        r = live.client.post("/api/tasks", json={"start": [0, 0], "end": [4, 4], **extra})
        assert r.status_code == 201, r.text
        return str(r.json()["id"])

    queued = new()
    assigned = new(robot="r0")
    picked = new(robot="r1")
    r = live.client.post(
        f"/api/tasks/{picked}/progress", json={"robot": "r1", "event": "picked_up"}
    )
    assert r.json()["status"] == "picked_up"
    for tid, was in ((queued, "queued"), (assigned, "assigned"), (picked, "picked_up")):
        r = live.client.post(f"/api/tasks/{tid}/cancel")
        assert r.status_code == 200, r.text
        assert r.json()["status"] == "cancelled"
        events = live.client.get(f"/api/tasks/{tid}").json()["events"]
        assert (events[-1]["from_status"], events[-1]["to_status"]) == (was, "cancelled")
    assert live.client.post(f"/api/tasks/{queued}/cancel").status_code == 409
    done = new(robot="r0")
    live.client.post(f"/api/tasks/{done}/progress", json={"robot": "r0", "event": "completed"})
    assert live.client.get(f"/api/tasks/{done}").json()["status"] == "completed"
    assert live.client.post(f"/api/tasks/{done}/cancel").status_code == 409
    assert live.client.post("/api/tasks/nope/cancel").status_code == 404


def test_api__assign_to_a_specific_robot_beside_the_auction(live: Live) -> None:
    r = live.client.post("/api/tasks", json={"start": [0, 0], "end": [4, 4], "ability": 1})
    tid = r.json()["id"]
    assert field_of(live.client.post(f"/api/tasks/{tid}/assign", json={"robot": "r0"})) == [
        "body",
        "robot",
    ]
    r = live.client.post(f"/api/tasks/{tid}/assign", json={"robot": "r1"})
    assert r.status_code == 200, r.text
    assert (r.json()["status"], r.json()["robot"]) == ("assigned", "r1")
    detail = live.client.get(f"/api/tasks/{tid}").json()
    assert [(a["robot"], a["cause"], a["round"]) for a in detail["assignments"]] == [
        ("r1", "operator", None)
    ]
    assert live.client.post(f"/api/tasks/{tid}/assign", json={"robot": "r1"}).status_code == 409
    assert live.client.get("/api/robots/r1").json()["held"] == [tid]


def test_api__rounds_use_run_time_k_and_n(live: Live) -> None:
    r = live.client.patch("/api/auctioneer", json={"lookahead": 2, "queue": 1})
    assert (r.json()["lookahead"], r.json()["queue"]) == (2, 1)
    for i in range(4):
        live.client.post("/api/tasks", json={"start": [i, 0], "end": [i, 9]})
    rnd = live.client.post("/api/auctioneer/round").json()
    assert (rnd["lookahead"], rnd["queue"], rnd["tasks"], rnd["robots"]) == (2, 1, 2, 2)
    assert len(rnd["awards"]) == 2
    rnd = live.client.post("/api/auctioneer/round").json()  # N = 1: each robot may hold 2
    assert len(rnd["awards"]) == 2
    assert live.client.post("/api/auctioneer/round").status_code == 204  # all hold N + 1
    assert live.client.get("/api/auctioneer").json()["rounds"] == 2
    assert field_of(live.client.patch("/api/auctioneer", json={"lookahead": 0}))[:2] == [
        "body",
        "lookahead",
    ]


def test_api__robot_removed_at_run_time_requeues_what_it_has_not_picked_up(live: Live) -> None:
    a = live.client.post("/api/tasks", json={"start": [0, 0], "end": [4, 4], "robot": "r0"}).json()
    b = live.client.post("/api/tasks", json={"start": [1, 0], "end": [4, 4], "robot": "r0"}).json()
    live.client.post(f"/api/tasks/{a['id']}/progress", json={"robot": "r0", "event": "picked_up"})
    r = live.client.delete("/api/robots/r0")
    assert r.json()["status"] == "removed"
    assert live.client.get(f"/api/tasks/{a['id']}").json()["status"] == "failed"
    assert live.client.get(f"/api/tasks/{b['id']}").json()["status"] == "queued"
    assert [x["id"] for x in live.client.get("/api/robots").json()] == ["r1"]
    assert (
        live.client.post(
            f"/api/tasks/{b['id']}/progress", json={"robot": "r0", "event": "completed"}
        ).status_code
        == 409
    )


def test_api__index_answers_with_version_docs_and_the_resources(live: Live) -> None:
    from fleetbid.contracts.version import __version__

    r = live.client.get("/api")
    assert r.status_code == 200, r.text
    index = r.json()
    assert index["version"] == __version__
    assert index["docs"] == "/docs" and index["openapi"] == "/openapi.json"
    for name in ("tasks", "robots", "auctioneer", "rounds", "metrics", "map", "health"):
        assert index["resources"][name] == f"/api/{name}"
        assert live.client.get(index["resources"][name]).status_code == 200, name
    assert live.client.get(index["openapi"]).status_code == 200


def test_api__health_names_database_and_brokers(live: Live) -> None:
    h = live.client.get("/api/health").json()
    assert h["status"] == "ok"
    assert h["database"]["ok"] and h["database"]["revision"] == "0005"
    assert h["brokers"]["running"] and h["brokers"]["command"].startswith("tcp://127.0.0.1:")
    assert live.client.get("/openapi.json").json()["paths"]["/api/tasks"]["post"]


def test_brokers__bad_messages_are_dropped_counted_and_the_server_keeps_serving(live: Live) -> None:
    ctx = zmq.Context()
    dealer = ctx.socket(zmq.DEALER)
    dealer.setsockopt(zmq.IDENTITY, b"probe")
    dealer.setsockopt(zmq.LINGER, 0)
    dealer.connect(live.command)
    push = ctx.socket(zmq.PUSH)
    push.setsockopt(zmq.LINGER, 0)
    push.connect(live.fleet.brokers.endpoints["bidding"])
    try:
        dealer.send(b"not json {")
        dealer.send(
            json.dumps({"v": 2, "type": "heartbeat", "robot": "probe", "position": [0, 0]}).encode()
        )
        dealer.send(json.dumps({"v": 1, "type": "teleport", "robot": "probe"}).encode())
        dealer.send(json.dumps({"v": 1, "type": "heartbeat", "robot": "probe"}).encode())
        push.send(
            json.dumps(
                {
                    "v": 1,
                    "type": "bid",
                    "robot": "probe",
                    "round": 1,
                    "bids": [{"task": "x", "level": 11}],
                }
            ).encode()
        )

        def counted() -> dict[str, Any] | None:
            b = live.client.get("/api/health").json()["brokers"]
            return b if b["rejected"] >= 5 else None

        brokers = wait_until(counted, 10, "five rejected messages")
        assert brokers["rejected_by_reason"] == {"malformed": 1, "version": 1, "invalid": 3}
        # ... and a good message right after is served.
        reg = protocol.Register(robot="probe", ability=2, position=(1.0, 1.0))
        dealer.send(protocol.encode(reg))
        assert dealer.poll(5000)
        reply = protocol.parse_server_message(dealer.recv())
        assert isinstance(reply, protocol.Registered)
        assert live.client.get("/api/robots/probe").json()["ability"] == 2
        assert live.client.get("/api/health").json()["status"] == "ok"
    finally:
        dealer.close(0)
        push.close(0)
        ctx.term()
