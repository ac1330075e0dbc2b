"""A robot agent killed mid-task (SIGKILL) or hung without closing its socket (SIGSTOP).

What the server does (``robots.sweep_offline``): ZeroMQ shows no disconnect, so both look the
same to it — silence. After ``heartbeat_timeout_s`` the robot is offline; what it held but had
not picked up goes back to the queue at its old place and other robots complete it; what it had
picked up stays with it (the load is on that robot: an operator cancels it, or removes the robot,
which fails it). When the robot comes back — restarted with its id, or woken up — it registers
again, learns what it holds from ``registered``, drops what was taken from it (``sync``,
``cancel``) and delivers the load it carries. Afterwards the task invariants hold on the
database: nothing lost, nothing completed twice, never two holders.
"""

from __future__ import annotations

import signal
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from support.common import wait_until
from support.faults import assert_invariants
from support.reliability import Live
from support.robots import RobotProcs

pytestmark = pytest.mark.slow

CELL_S = 0.1


@pytest.fixture
def robots(tmp_path: Path) -> Iterator[RobotProcs]:
    procs = RobotProcs(tmp_path, CELL_S)
    yield procs
    procs.close()


@pytest.mark.parametrize("fault", ["killed", "hung"])
def test_robot_fault__unstarted_tasks_requeued_carried_load_delivered_on_return(
    tmp_path: Path, robots: RobotProcs, fault: str
) -> None:
    db = f"sqlite:///{tmp_path / 'fleet.db'}"
    live = Live(db, heartbeat_timeout_s=1.0, lookahead=6, queue=1)
    c = live.client
    try:
        procs = {f"amr-{j}": robots.spawn(live.command, f"amr-{j}", (4 * j, 0)) for j in range(3)}
        wait_until(
            lambda: sum(r["status"] == "idle" for r in c.get("/api/robots").json()) == 3,
            30,
            "three robots",
        )
        acked = []
        for i in range(9):
            start, end = [(3 * i) % 10, (7 * i) % 10], [9 - i % 10, 9]
            body = {"id": f"t{i}", "start": start, "end": end if end != start else [0, 9]}
            r = c.post("/api/tasks", json=body)
            assert r.status_code == 201, r.text
            acked.append(body["id"])

        def victim() -> str | None:
            for rob in c.get("/api/robots").json():
                held = [c.get(f"/api/tasks/{t}").json()["status"] for t in rob["held"]]
                if held == ["picked_up", "assigned"]:
                    return str(rob["id"])
            return None

        def requeues_from(robot: str) -> dict[str, int]:
            return {
                t: sum(
                    a["robot"] == robot and a["outcome"] == "requeued"
                    for a in c.get(f"/api/tasks/{t}").json()["assignments"]
                )
                for t in acked
            }

        dead = wait_until(victim, 20, "a robot carrying a load and holding one more task")
        # a loaded machine may stall a robot past the 1 s timeout before the fault: a task it
        # gave back then, and took again and finished, is no task of this fault
        before = requeues_from(dead)
        procs[dead].send_signal(signal.SIGKILL if fault == "killed" else signal.SIGSTOP)
        wait_until(
            lambda: c.get(f"/api/robots/{dead}").json()["status"] == "offline",
            10,
            f"the {fault} robot offline",
        )
        held = {t: c.get(f"/api/tasks/{t}").json() for t in acked}
        carried = [t for t, x in held.items() if x["robot"] == dead and x["status"] == "picked_up"]
        assert len(carried) == 1
        after = requeues_from(dead)
        requeued = [t for t in acked if after[t] > before[t]]
        assert requeued, "the task the robot had not picked up was not re-queued"

        def others_done() -> bool:
            tasks = c.get("/api/tasks").json()
            return all(t["status"] == "completed" for t in tasks if t["id"] not in carried)

        wait_until(others_done, 40, "the other robots complete the rest", every=0.2)
        assert c.get(f"/api/tasks/{carried[0]}").json()["status"] == "picked_up"  # still on it

        if fault == "killed":  # restarted with the same id where it stopped
            x, y = c.get(f"/api/robots/{dead}").json()["cell"]
            robots.spawn(live.command, dead, (x, y))
        else:
            procs[dead].send_signal(signal.SIGCONT)
        wait_until(
            lambda: c.get(f"/api/tasks/{carried[0]}").json()["status"] == "completed",
            20,
            "the returning robot delivers its load",
        )
        done: dict[str, Any] = c.get(f"/api/tasks/{carried[0]}").json()
        assert done["robot"] == dead
        for t in requeued:  # completed once, by another robot, whatever the woken one said
            detail = c.get(f"/api/tasks/{t}").json()
            ends = [e for e in detail["events"] if e["to_status"] == "completed"]
            assert len(ends) == 1 and ends[0]["robot"] != dead, detail["events"]
        wait_until(
            lambda: c.get(f"/api/robots/{dead}").json()["status"] in ("idle", "busy"),
            10,
            "the robot online again",
        )
    finally:
        live.stop()
    assert_invariants(db, acked)
