"""A robot process killed mid-task: after the heartbeat timeout it is offline, what it held but
had not picked up is re-queued and completed by others; and a restarted server continues."""

from __future__ import annotations

import signal
import time
from typing import Any

import pytest

from support.common import wait_until

pytestmark = pytest.mark.slow


def test_failover__killed_robot_tasks_are_requeued_and_completed_by_others(
    sqlite_url: str, live_factory: Any, spawn_robot: Any
) -> None:
    live = live_factory(sqlite_url, lookahead=4, queue=1, heartbeat_timeout_s=1.0)
    procs = {
        f"amr-{j}": spawn_robot(live.command, f"amr-{j}", 0, (3 * j, 0), "--speed", "10")
        for j in range(4)
    }
    wait_until(
        lambda: sum(r["status"] == "idle" for r in live.client.get("/api/robots").json()) == 4,
        30,
        "four robots",
    )
    for i in range(12):
        body = {"id": f"f{i}", "start": [(3 * i) % 10, (7 * i) % 10], "end": [9 - i % 10, 9]}
        if body["start"] == body["end"]:
            body["end"] = [0, 9]
        assert live.client.post("/api/tasks", json=body).status_code == 201

    def victim() -> str | None:
        for r in live.client.get("/api/robots").json():
            if len(r["held"]) == 2:
                second = live.client.get(f"/api/tasks/{r['held'][1]}").json()
                if second["status"] == "assigned":
                    return str(r["id"])
        return None

    dead = wait_until(victim, 30, "a robot holding a queued task")
    procs[dead].send_signal(signal.SIGKILL)
    procs[dead].wait(5)

    wait_until(
        lambda: live.client.get(f"/api/robots/{dead}").json()["status"] == "offline",
        10,
        "the killed robot to go offline",
    )

    def settled() -> list[dict[str, Any]] | None:
        tasks = live.client.get("/api/tasks").json()
        open_ = [t for t in tasks if t["status"] != "completed"]
        # A load the dead robot had picked up stays with it (an operator cancels or fails it).
        if all(t["status"] == "picked_up" and t["robot"] == dead for t in open_):
            return list(tasks)
        return None

    tasks = wait_until(settled, 60, "all other tasks completed", every=0.2)
    requeued = []
    for t in tasks:
        detail = live.client.get(f"/api/tasks/{t['id']}").json()
        holders = [(a["robot"], a["outcome"]) for a in detail["assignments"]]
        if (dead, "requeued") in holders:
            requeued.append(t["id"])
            assert detail["status"] == "completed"
            assert detail["robot"] != dead
            assert holders[-1] == (detail["robot"], "completed")
            back = [e for e in detail["events"] if e["to_status"] == "queued" and e["from_status"]]
            assert back and "offline" in back[0]["cause"]
    assert requeued, "the killed robot's queued task was not re-queued"
    assert live.client.get(f"/api/robots/{dead}").json()["held"] == [
        t["id"] for t in tasks if t["status"] == "picked_up"
    ]


def test_restart__a_restarted_server_continues_where_it_stopped(
    sqlite_url: str, live_factory: Any, spawn_robot: Any
) -> None:
    # rest-1 is registered over REST and never sends a heartbeat: a heartbeat timeout longer than
    # the test keeps it online on a loaded machine (at 1 s it went offline before the restart and
    # k0 was re-queued); going offline is the first test's subject, not this one's.
    quiet = {"heartbeat_timeout_s": 120.0}
    first = live_factory(sqlite_url, lookahead=3, queue=0, command_port=0, **quiet)
    first.fleet.run.paused = True
    assert first.client.patch("/api/auctioneer", json={"queue": 2}).status_code == 200
    first.client.post("/api/robots", json={"id": "rest-1", "ability": 2})
    for i in range(3):
        first.client.post("/api/tasks", json={"id": f"k{i}", "start": [i, 0], "end": [i, 5]})
    first.client.post("/api/tasks/k0/assign", json={"robot": "rest-1"})
    epoch = first.fleet.epoch
    first.stop()

    second = live_factory(sqlite_url, lookahead=3, queue=0, **quiet)
    assert second.fleet.epoch == epoch  # the clock goes on
    assert second.client.get("/api/auctioneer").json()["queue"] == 2  # N set at run time
    assert second.client.get("/api/tasks/k0").json()["status"] == "assigned"
    # The auctioneer goes on with N = 2: the robot comes to hold three tasks, k0 first.
    wait_until(
        lambda: second.client.get("/api/robots/rest-1").json()["held"] == ["k0", "k1", "k2"],
        10,
        "k1 and k2 auctioned after the restart",
    )
    # A robot agent that connects now takes over what the removed one had not picked up.
    second.client.delete("/api/robots/rest-1")
    spawn_robot(second.command, "amr-new", 2, (0, 0))
    wait_until(
        lambda: len(second.client.get("/api/tasks", params={"status": "completed"}).json()) == 3,
        30,
        "the tasks completed after the restart",
    )


def test_reconnect__a_running_robot_reregisters_with_a_restarted_server(
    sqlite_url: str, live_factory: Any, spawn_robot: Any
) -> None:
    from support.common import free_port

    ports = {k: free_port() for k in ("command_port", "task_port", "bidding_port")}
    first = live_factory(sqlite_url, **ports)
    spawn_robot(first.command, "amr-1", 0, (0, 0))
    wait_until(lambda: first.client.get("/api/robots").json(), 20, "the robot to register")
    first.client.post("/api/tasks", json={"id": "before", "start": [1, 0], "end": [1, 3]})
    wait_until(
        lambda: first.client.get("/api/tasks/before").json()["status"] == "completed", 20, "before"
    )
    first.stop()
    time.sleep(1.0)  # the robot hears nothing: it starts registering again, with back-off

    second = live_factory(sqlite_url, **ports)
    second.client.post("/api/tasks", json={"id": "after", "start": [2, 0], "end": [2, 3]})
    wait_until(
        lambda: second.client.get("/api/tasks/after").json()["status"] == "completed",
        30,
        "the task posted after the restart",
    )
    events = [e["cause"] for e in second.client.get("/api/tasks/after").json()["events"]]
    assert "robot amr-1 completed" in events
