"""End to end on SQLite, MariaDB and PostgreSQL: the server, four ``fleetbid robot`` processes
on ZeroMQ, twenty tasks posted over HTTP, every lifecycle checked, and the live metrics
compared with SPEC §4 computed from the stored rows."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pytest
from sqlalchemy import create_engine, func, select

from fleetbid.service.db.models import AMR, ServiceState, Task
from support.common import wait_until
from support.servers import CELL_S

pytestmark = pytest.mark.slow

ABILITIES = [0, 1, 2, 0]


def spec_metrics(db_url: str, step_s: float, team: int) -> dict[str, float]:
    """SPEC §4 from the task and AMR rows alone (times as steps of the service clock)."""
    engine = create_engine(db_url)
    with engine.connect() as conn:
        epoch = float(
            conn.execute(select(ServiceState.value).where(ServiceState.key == "epoch")).scalar_one()
        )
        rows = conn.execute(
            select(
                Task.create_at,
                Task.deadline,
                Task.assign_at,
                Task.complete_at,
                Task.start_x,
                Task.start_y,
                Task.end_x,
                Task.end_y,
            ).where(Task.status == "completed")
        ).all()
        travelled = float(conn.execute(select(func.sum(AMR.distance))).scalar_one())
    engine.dispose()
    a = np.asarray([r[:4] for r in rows], dtype=np.float64)
    create, deadline, assign, complete = ((a - epoch) / step_s).T
    loaded = sum(abs(r[4] - r[6]) + abs(r[5] - r[7]) for r in rows)
    delay = complete - deadline
    n = len(rows)
    return {
        "completed": n,
        "delay_mean": delay.mean(),
        "delay_sum": delay.sum(),
        "lateness_mean": np.maximum(delay, 0).mean(),
        "late_rate": (delay > 0).mean(),
        "leadtime_mean": (complete - create).mean(),
        "leadtime_sum": (complete - create).sum(),
        "wait_mean": (assign - create).mean(),
        "norm_distance": travelled / loaded,
        "makespan": complete.max(),
        "reward": -travelled + 100 * n - 60 * (delay > 0).sum() + 50 * team * n,
    }


def check_lifecycle(task: dict[str, Any]) -> None:
    assert task["status"] == "completed", task
    moves = [(e["from_status"], e["to_status"]) for e in task["events"] if e["kind"] == "task"]
    assert moves == [
        (None, "queued"),
        ("queued", "assigned"),
        ("assigned", "picked_up"),
        ("picked_up", "completed"),
    ], moves
    st = task["steps"]
    assert st["create"] <= st["assign"] <= st["pickup"] <= st["complete"]
    (held,) = task["assignments"]  # one holder, ever
    assert held["robot"] == task["robot"]
    assert held["outcome"] == "completed"
    assert held["round"] is not None
    assert all(e["robot"] == task["robot"] for e in task["events"][2:])


def test_e2e__four_robots_complete_twenty_tasks_with_consistent_lifecycles(
    db_url: str, live_factory: Any, spawn_robot: Any
) -> None:
    live = live_factory(db_url, lookahead=5, queue=0)
    for j, ability in enumerate(ABILITIES):
        spawn_robot(live.command, f"amr-{j}", ability, (3 * j, 2 * j))
    wait_until(
        lambda: sum(r["status"] == "idle" for r in live.client.get("/api/robots").json()) == 4,
        30,
        "four robots to register",
    )
    rng = np.random.default_rng(7)
    for i in range(20):
        while True:
            start, end = rng.integers(0, 10, size=(2, 2)).tolist()
            if start != end:
                break
        body = {"id": f"e2e-{i}", "start": start, "end": end, "ability": ABILITIES[i % 4]}
        r = live.client.post("/api/tasks", json=body)
        assert r.status_code == 201, r.text

    def all_done() -> bool:
        return len(live.client.get("/api/tasks", params={"status": "completed"}).json()) == 20

    wait_until(all_done, 90, "all 20 tasks completed", every=0.2)

    for i in range(20):
        check_lifecycle(live.client.get(f"/api/tasks/e2e-{i}").json())

    # Robots report their odometers with the heartbeat: let the last ones land.
    def odometers_settled() -> bool:
        robots = live.client.get("/api/robots").json()
        return all(r["status"] == "idle" and not r["held"] for r in robots)

    wait_until(odometers_settled, 10, "robots idle")
    time.sleep(3 * 0.2)  # one more heartbeat (0.2 s) and flush after the last move

    def stable_metrics() -> tuple[dict[str, Any], dict[str, float]] | None:
        before = live.client.get("/api/metrics").json()
        want = spec_metrics(db_url, CELL_S, team=4)
        after = live.client.get("/api/metrics").json()
        same = all(before[k] == after[k] for k in want)
        return (after, want) if same else None

    got, want = wait_until(stable_metrics, 10, "metrics to settle", every=0.3)
    for key, value in want.items():
        assert got[key] == pytest.approx(value, rel=1e-9, abs=1e-9), key
    assert got["counts"]["completed"] == 20

    # Every award came from a stored round, with the winning bid stored beside it.
    rounds = live.client.get("/api/rounds", params={"limit": 10000}).json()
    won = {(a["task"], a["robot"]) for r in rounds for a in r["awards"]}
    tasks = live.client.get("/api/tasks").json()
    assert {(t["id"], t["robot"]) for t in tasks} <= won
