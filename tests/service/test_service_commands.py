"""Commands reach the robot agent over the Command broker: cancel, pause and resume, removal."""

from __future__ import annotations

import time
from typing import Any

from support.common import wait_until


def robot_state(live: Any, rid: str) -> dict[str, Any]:
    return dict(live.client.get(f"/api/robots/{rid}").json())


def test_commands__cancel_pause_resume_and_removal_reach_the_robot(
    sqlite_url: str, live_factory: Any, spawn_robot: Any
) -> None:
    live = live_factory(sqlite_url)
    proc = spawn_robot(live.command, "amr-1", 2, (0, 0), "--speed", "2")  # 0.5 s per cell
    wait_until(lambda: live.client.get("/api/robots").json(), 20, "the robot to register")

    # Cancel while it drives: it drops the task (holds nothing, stops) and takes the next one.
    live.client.post("/api/tasks", json={"id": "far", "start": [9, 9], "end": [0, 9]})
    wait_until(lambda: robot_state(live, "amr-1")["status"] == "busy", 10, "busy")
    assert live.client.post("/api/tasks/far/cancel").json()["status"] == "cancelled"
    wait_until(lambda: robot_state(live, "amr-1")["status"] == "idle", 5, "the robot to drop it")
    x0 = robot_state(live, "amr-1")["position"]
    time.sleep(1.0)  # two heartbeats later it has not moved
    assert robot_state(live, "amr-1")["position"] == x0

    # Pause: it stops and takes nothing; resume: it goes on.
    live.client.post("/api/robots/amr-1/pause")
    live.client.post("/api/tasks", json={"id": "near", "start": [1, 0], "end": [1, 1]})
    wait_until(lambda: robot_state(live, "amr-1")["status"] == "paused", 5, "paused")
    assert live.client.get("/api/tasks/near").json()["status"] == "queued"
    live.client.post("/api/robots/amr-1/resume")
    wait_until(
        lambda: live.client.get("/api/tasks/near").json()["status"] == "completed", 20, "near done"
    )

    # Removal: the agent is told and stops.
    live.client.delete("/api/robots/amr-1")
    assert proc.wait(10) == 0
