"""``fleetbid loadtest``: a running server under N simulated robots and a steady task stream.

Everything runs in this one process, so a thousand robots fit on a small machine:

- **robots**: one ZeroMQ DEALER per robot (identity = its id) on the server's Command broker,
  speaking the robot protocol of :mod:`fleetbid.contracts.protocol` as ``fleetbid robot`` does:
  ``register``, a ``heartbeat`` every ``1 / hz`` seconds (position, status, odometer, held task
  ids), ``task_update`` (``picked_up``, ``completed``) resent until ``update_ack``; they obey
  ``assign``, ``cancel``, ``sync``, ``pause``/``resume`` and ``error``. Motion is simulated by
  time: a leg of d cells takes ``d × cell_s`` seconds (first to the task's start, then to its
  end, as SPEC §3 moves). With ``bidders="robot"`` (default) they bid on board like the robot
  agent's Receiver (the ``auction`` rule, its best task only): one SUB on the Task broker and
  one PUSH to the Bidding broker serve them all, and the bids of all robots of a round are
  computed in one NumPy call (the rule is per robot, so the bids are the same as N Receivers'
  bids); with ``bidders="server"`` they register as robots that cannot bid.
- **tasks**: posted over HTTP at ``tasks_per_second`` with client ids (idempotent: a 503 or a
  429 is retried with the same id after ``Retry-After``); random cells of the server's map.

After ``duration`` seconds the stream stops and the robots finish what they hold (up to
``drain`` seconds); then every task is read back over the API: a task the API acknowledged
(201) that is not there is **lost**; a task completed by two robots, reported twice, or an id
listed twice is **duplicated**. With ``db`` the SPEC §9 invariants are also checked on the
database itself (:mod:`fleetbid.service.invariants`).

Figures: task throughput (posted and completed per second), dispatch-round latency (the
server's own ``duration_ms`` of the rounds run meanwhile, from ``GET /api/rounds``: median,
p99, max), dispatch latency (creation to assignment) and lead time (creation to completion),
in seconds.
"""

from __future__ import annotations

import threading
import time
import uuid
from collections import Counter
from typing import Any

import httpx
import numpy as np

from fleetbid.contracts.errors import ConfigError
from fleetbid.programs.loadtest_fleet import Fleet, LoadConfig, Poster, SimRobot

__all__ = ["Fleet", "LoadConfig", "Poster", "SimRobot", "render", "run"]

# ----------------------------------------------------------------------------- the run


def _pct(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def _stats(values: list[float]) -> dict[str, float | None]:
    return {
        "n": float(len(values)),
        "median": _pct(values, 50),
        "p95": _pct(values, 95),
        "p99": _pct(values, 99),
        "max": max(values) if values else None,
    }


def _ts(iso: str | None) -> float | None:
    from datetime import datetime

    return None if iso is None else datetime.fromisoformat(iso).timestamp()


def _all_tasks(client: httpx.Client) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    while True:
        r = client.get("/api/tasks", params={"limit": 10000, "offset": len(out)})
        r.raise_for_status()
        page = r.json()
        out.extend(page)
        if len(page) < 10000:
            return out


def _rounds_since(client: httpx.Client, since: float) -> list[dict[str, Any]]:
    r = client.get("/api/rounds", params={"limit": 10000})
    r.raise_for_status()
    return [x for x in r.json() if (_ts(x["at"]) or 0.0) >= since]


def run(cfg: LoadConfig, progress: Any = None, log: Any = None) -> dict[str, Any]:
    """Drive the server; returns the figures (see the module docstring). ``log(line)`` hears
    where it goes, once the server has answered; ``progress(phase, fleet, poster)`` each
    second."""
    headers = {"Authorization": f"Bearer {cfg.token}"} if cfg.token else {}
    headers["X-Fleetbid-Client"] = "fleetbid-loadtest"  # the server's cross-site guard
    client = httpx.Client(base_url=cfg.url, timeout=30, headers=headers)
    try:
        try:
            health = client.get("/api/health").json()
            grid_map = client.get("/api/map").json()
        except (httpx.HTTPError, ValueError) as exc:
            raise ConfigError("--url", f"no fleetbid server answers at {cfg.url} ({exc})") from None
        command = cfg.server or health.get("brokers", {}).get("command")
        if not command:
            raise ConfigError("--server", "the server shows no Command broker; pass --server")
        grid = (int(grid_map["grid"][0]), int(grid_map["grid"][1]))
        if log is not None:
            log(
                f"fleetbid loadtest: {cfg.robots} robots at {cfg.hz:g} Hz, "
                f"{cfg.tasks_per_second:g} tasks/s for {cfg.duration:g} s -> {cfg.url} "
                f"(Command broker {command}, seed {cfg.seed})"
            )
        runid = uuid.uuid4().hex[:6]
        fleet = Fleet(cfg, command, runid, grid)
        thread = threading.Thread(target=fleet.run, name="loadtest-robots", daemon=True)
        thread.start()
        try:
            return _drive(cfg, client, fleet, thread, runid, grid, command, progress)
        finally:
            fleet.stop.set()
            thread.join(10)
            fleet.close()
    finally:
        client.close()


def _drive(
    cfg: LoadConfig,
    client: httpx.Client,
    fleet: Fleet,
    thread: threading.Thread,
    runid: str,
    grid: tuple[int, int],
    command: str,
    progress: Any,
) -> dict[str, Any]:
    def tick(phase: str) -> None:
        if progress is not None:
            progress(phase, fleet, poster)

    poster = Poster(cfg, client, runid, grid)
    deadline = time.monotonic() + 30 + cfg.robots / 50
    while fleet.counts["registered"] < cfg.robots:
        if time.monotonic() > deadline or not thread.is_alive():
            raise RuntimeError(
                f"only {fleet.counts['registered']} of {cfg.robots} robots registered at {command}"
            )
        time.sleep(0.1)
        tick("registering")
    t_start = time.time()
    post = threading.Thread(
        target=poster.run_for, args=(cfg.duration, 2), name="loadtest-tasks", daemon=True
    )
    post.start()
    m0 = time.monotonic()
    while post.is_alive():
        post.join(1.0)
        tick("load")
        if not thread.is_alive():
            poster.stop.set()
            raise RuntimeError(f"the simulated robots stopped ({fleet.error})")
    t_load_end = time.time()
    load_s = time.monotonic() - m0
    drained = time.monotonic() + cfg.drain
    acked = set(poster.acknowledged) | set(poster.repeated)
    while time.monotonic() < drained:
        if sum(t in fleet.completed for t in acked) >= len(acked):
            break
        time.sleep(0.5)
        tick("drain")
    acks = time.monotonic() + 15.0  # the server has stored every report the robots made
    while any(r.unacked for r in fleet.robots) and time.monotonic() < acks:
        time.sleep(0.2)
    t_end = time.time()

    tasks = _all_tasks(client)
    ids = Counter(t["id"] for t in tasks)
    mine = {t["id"]: t for t in tasks if t["id"].startswith(f"lt{runid}-")}
    lost = sorted(acked - mine.keys())
    dup_ids = sorted(i for i, n in ids.items() if n > 1 and i in mine)
    wrong_holder = sorted(
        t for t, robot in fleet.completed.items() if mine.get(t, {}).get("robot") != robot
    )
    not_completed_on_server = sorted(
        t for t in fleet.completed if mine.get(t, {}).get("status") != "completed"
    )
    status = Counter(t["status"] for t in mine.values())
    rounds = _rounds_since(client, t_start)
    durations = [float(x["duration_ms"]) for x in rounds]
    dispatch, lead = [], []
    for t in mine.values():
        c, a, done = _ts(t["created"]), _ts(t["assigned"]), _ts(t["completed"])
        if c is not None and a is not None:
            dispatch.append(a - c)
        if c is not None and done is not None and t["status"] == "completed":
            lead.append(done - c)
    health = client.get("/api/health").json()
    problems: list[str] = []
    if cfg.db:
        from fleetbid.service.invariants import check

        problems = check(cfg.db, acked)
    duplicates = sorted(set(fleet.duplicates) | set(dup_ids) | set(wrong_holder))
    completed = status.get("completed", 0)
    return {
        "config": {
            "robots": cfg.robots,
            "tasks_per_second": cfg.tasks_per_second,
            "duration_s": cfg.duration,
            "hz": cfg.hz,
            "cell_s": cfg.cell_s,
            "bidders": cfg.bidders,
            "seed": cfg.seed,
            "url": cfg.url,
            "command": command,
        },
        "load_s": load_s,
        "drain_s": t_end - t_load_end,
        "tasks": {
            "acknowledged": len(poster.acknowledged),
            "repeated": len(poster.repeated),
            "failed_posts": dict(poster.failed),
            "retries": poster.retries,
            "connection_errors": dict(poster.errors),
            "posting_behind_s": poster.behind_s,
            "by_status": dict(status),
            "lost": lost,
            "duplicated": duplicates,
            "completed_not_on_server": not_completed_on_server,
        },
        "throughput": {
            "posted_per_s": len(poster.acknowledged) / load_s if load_s else 0.0,
            "completed_per_s": completed / (t_end - t_start) if t_end > t_start else 0.0,
        },
        "rounds": {
            "count": len(rounds),
            "awards": sum(len(x["awards"]) for x in rounds),
            "robots_max": max((x["robots"] for x in rounds), default=0),
            "duration_ms": _stats(durations),
        },
        "dispatch_latency_s": _stats(dispatch),
        "lead_time_s": _stats(lead),
        "robots": {
            "registered": fleet.counts["registered"],
            "heartbeats_per_s": fleet.counts["heartbeats"] / (t_end - t_start),
            "bids": fleet.counts["bids"],
            "counts": dict(fleet.counts),
            "still_held": fleet.held(),
        },
        "server": {
            "received": health.get("brokers", {}).get("received"),
            "rejected_by_reason": health.get("brokers", {}).get("rejected_by_reason"),
        },
        "invariants": problems if cfg.db else None,
        "ok": not lost and not duplicates and not problems and not not_completed_on_server,
    }


def render(result: dict[str, Any]) -> Any:
    """A Rich table of the figures."""
    from rich.table import Table

    def f(v: float | None, digits: int = 1) -> str:
        return "—" if v is None else f"{v:.{digits}f}"

    cfg, t = result["config"], result["tasks"]
    table = Table(
        title=(
            f"fleetbid loadtest: {cfg['robots']} robots at {cfg['hz']:g} Hz, "
            f"{cfg['tasks_per_second']:g} tasks/s for {cfg['duration_s']:g} s "
            f"({cfg['bidders']} bids, seed {cfg['seed']})"
        )
    )
    table.add_column("figure")
    table.add_column("value", justify="right")
    table.add_row("tasks acknowledged (201)", str(t["acknowledged"]))
    table.add_row(
        "tasks by status", ", ".join(f"{k} {v}" for k, v in sorted(t["by_status"].items()))
    )
    table.add_row("lost", str(len(t["lost"])))
    table.add_row("duplicated", str(len(t["duplicated"])))
    th = result["throughput"]
    table.add_row("posted / s", f(th["posted_per_s"], 2))
    table.add_row("completed / s", f(th["completed_per_s"], 2))
    rd = result["rounds"]["duration_ms"]
    table.add_row("dispatch rounds", str(result["rounds"]["count"]))
    table.add_row(
        "round latency median / p99 / max [ms]",
        f"{f(rd['median'])} / {f(rd['p99'])} / {f(rd['max'])}",
    )
    dl, lt = result["dispatch_latency_s"], result["lead_time_s"]
    table.add_row("dispatch latency median / p99 [s]", f"{f(dl['median'], 2)} / {f(dl['p99'], 2)}")
    table.add_row("lead time median / p99 [s]", f"{f(lt['median'], 2)} / {f(lt['p99'], 2)}")
    table.add_row("state reports / s", f(result["robots"]["heartbeats_per_s"]))
    if result["invariants"] is not None:
        table.add_row(
            "database invariants",
            "hold" if not result["invariants"] else str(len(result["invariants"])) + " violated",
        )
    table.add_row("result", "OK" if result["ok"] else "FAILED")
    return table
