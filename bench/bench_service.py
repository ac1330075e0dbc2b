"""Fleet service benchmark: dispatch-round latency on the live server, and task creation over HTTP.

1. Round latency: a live server (SQLite) with A = 100 and A = 1000 robots registered over REST
   (server-side bids) and 20 queued tasks (K = 20, N = 0). Each timed round is one
   ``POST /api/auctioneer/round``; its ``duration_ms`` is the server's own work: reading the
   live state, the bids, the award, and storing the round, its bids and awards. Between rounds
   the awarded tasks are cancelled and the queue refilled to 20, outside the timing.
   Targets: p99 <= 20 ms at 100 robots, <= 100 ms at 1000 robots.
2. Task creation: ``POST /api/tasks`` over 8 concurrent connections to a ``fleetbid serve``
   process on SQLite and on PostgreSQL. The load comes from ``wrk`` when it is installed
   (``apt-get install wrk``; a C client that leaves the CPU to the server), else from httpx
   threads in this process (which take a core of their own and report less).
   Target: >= 300 creations per second on SQLite.

The dqn rows run the same rounds with the server bidding for every robot by an exported
policy (``--policy DIR``, K = 20; by default a short ``fleetbid train --preset fleetbid`` run
made here: the latency depends on the network, not on how well it was trained). The policy runs
in NumPy (``fleetbid.core.policy.Policy.bid_levels``: BLAS with a rounding bound, exact
arithmetic only for the pairs the bound cannot settle).

Run: ``.venv/bin/python bench/bench_service.py [--quick] [--postgres URL]``
Results: ``bench/results/service.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import RESULTS, serve_process, write_result
from fleetbid.service.server import Background, freeze_startup_heap
from fleetbid.service.settings import Settings

POSTGRES = "postgresql+psycopg://postgres@127.0.0.1:5432/test"
TARGET_P99_MS = {100: 20.0, 1000: 100.0}
TARGET_CREATE_PER_S = 300.0


def start(db: str, **values: Any) -> Background:
    settings = Settings(
        db=db,
        port=0,
        command_port=0,
        task_port=0,
        bidding_port=0,
        heartbeat_timeout_s=3600,
        step_s=1.0,
        **values,
    )
    server = Background(settings)
    server.fleet.run.paused = True  # only the benchmark's rounds
    freeze_startup_heap()  # as `fleetbid serve` does once it has started
    return server


def random_task(rng: np.random.Generator) -> dict[str, Any]:
    while True:
        start, end = rng.integers(0, 10, size=(2, 2)).tolist()
        if start != end:
            return {"start": start, "end": end, "ability": int(rng.integers(0, 3))}


def train_policy(seed: int) -> Path:
    """A K = 20 policy from a short ``fleetbid train`` run (latency does not depend on how well
    it was trained, only on the network: the fleetbid preset's MLP)."""
    out = Path(tempfile.mkdtemp(prefix="fleetbid-bench-policy-")) / "run"
    argv = ["train", "--preset", "fleetbid", "--agents", "4", "--tasks", "20", "--lookahead", "20"]
    argv += ["--episodes", "8", "--seeds", str(seed), "--out", str(out), "--device", "cpu"]
    fleetbid = Path(sys.executable).with_name("fleetbid")
    subprocess.run([str(fleetbid), *argv], check=True, capture_output=True)
    return out


def round_latency(
    dispatcher: str, robots: int, rounds: int, seed: int, policy: Path | None = None
) -> dict[str, Any]:
    tmp = Path(tempfile.mkdtemp(prefix="fleetbid-bench-"))
    extra: dict[str, Any] = {} if policy is None else {"policy": policy}
    server = start(f"sqlite:///{tmp / 'bench.db'}", dispatcher=dispatcher, lookahead=20, **extra)
    rng = np.random.default_rng(seed)
    try:
        # the header of the API's clients: body-less writes (round, cancel) pass the guard
        headers = {"X-Fleetbid-Client": "bench"}
        with httpx.Client(base_url=server.url, timeout=60, headers=headers) as c:
            for j in range(robots):
                pos = rng.integers(0, 10, size=2).astype(float).tolist()
                r = c.post("/api/robots", json={"id": f"r{j}", "ability": j % 3, "position": pos})
                r.raise_for_status()
            queued = 0
            durations, walls = [], []
            for i in range(rounds + 5):
                while queued < 20:
                    c.post("/api/tasks", json=random_task(rng)).raise_for_status()
                    queued += 1
                t0 = time.perf_counter()
                r = c.post("/api/auctioneer/round")
                wall = (time.perf_counter() - t0) * 1000
                rnd = r.json()
                assert rnd["robots"] == robots and rnd["tasks"] == 20, rnd
                if i >= 5:  # warm-up rounds are not timed
                    durations.append(rnd["duration_ms"])
                    walls.append(wall)
                for award in rnd["awards"]:
                    c.post(f"/api/tasks/{award['task']}/cancel").raise_for_status()
                queued -= len(rnd["awards"])
    finally:
        server.stop()
    d = np.asarray(durations)
    w = np.asarray(walls)
    return {
        "dispatcher": dispatcher if policy is None else f"dqn ({policy.name})",
        "robots": robots,
        "queued": 20,
        "rounds": len(durations),
        "median_ms": float(np.median(d)),
        "p99_ms": float(np.percentile(d, 99)),
        "http_median_ms": float(np.median(w)),
        "http_p99_ms": float(np.percentile(w, 99)),
        "target_p99_ms": TARGET_P99_MS[robots],
        "meets_target": bool(np.percentile(d, 99) <= TARGET_P99_MS[robots]),
    }


WRK_SCRIPT = """
wrk.method = "POST"
wrk.body = '{"start": [1, 2], "end": [7, 8], "ability": 1}'
wrk.headers["Content-Type"] = "application/json"
"""


def load_wrk(url: str, seconds: float, connections: int) -> tuple[int, float, int]:
    """``(requests, seconds, non-2xx)`` from wrk (a C load generator: the client costs little)."""
    script = Path(tempfile.mkdtemp(prefix="fleetbid-bench-")) / "post.lua"
    script.write_text(WRK_SCRIPT)
    cmd = [
        "wrk",
        "-t2",
        f"-c{connections}",
        f"-d{seconds:.0f}s",
        "-s",
        str(script),
        f"{url}/api/tasks",
    ]
    text = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    requests = int(re.search(r"(\d+) requests in ([\d.]+)s", text).group(1))  # type: ignore[union-attr]
    elapsed = float(re.search(r"requests in ([\d.]+)s", text).group(1))  # type: ignore[union-attr]
    bad = re.search(r"Non-2xx or 3xx responses: (\d+)", text)
    return requests, elapsed, int(bad.group(1)) if bad else 0


def load_httpx(url: str, n: int, threads: int) -> tuple[int, float, int]:
    """``(requests, seconds, non-201)`` from httpx client threads in this process."""
    rng = np.random.default_rng(0)
    bodies = [random_task(rng) for _ in range(n)]
    clients = [httpx.Client(base_url=url, timeout=60) for _ in range(threads)]

    def post(i: int) -> int:
        return clients[i % threads].post("/api/tasks", json=bodies[i]).status_code

    with ThreadPoolExecutor(threads) as pool:
        list(pool.map(post, range(min(50, n))))  # warm-up
        t0 = time.perf_counter()
        codes = list(pool.map(post, range(n)))
        elapsed = time.perf_counter() - t0
    for cl in clients:
        cl.close()
    return n, elapsed, sum(code != 201 for code in codes)


def creation_throughput(db: str, label: str, n: int, client: str) -> dict[str, Any]:
    proc, url = serve_process(db, "--heartbeat-timeout", "3600", timeout=30)
    try:
        with httpx.Client(base_url=url, timeout=60) as c:
            c.post("/api/robots", json={"id": "r0", "ability": 2}).raise_for_status()
            c.patch("/api/auctioneer", json={"paused": True}).raise_for_status()
        if client == "wrk":
            load_wrk(url, 2, 8)  # warm-up
            requests, elapsed, bad = load_wrk(url, max(3.0, n / 300.0), 8)
        else:
            requests, elapsed, bad = load_httpx(url, n, 8)
        assert bad == 0, f"{bad} requests failed"
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
    rate = requests / elapsed
    out: dict[str, Any] = {
        "database": label,
        "client": f"{client}, 8 concurrent connections",
        "tasks": requests,
        "seconds": elapsed,
        "per_second": rate,
    }
    if label == "sqlite":
        out["target_per_second"] = TARGET_CREATE_PER_S
        out["meets_target"] = bool(rate >= TARGET_CREATE_PER_S)
    return out


def postgres_db(admin: str) -> tuple[str, Any] | None:
    from sqlalchemy import create_engine, text
    from sqlalchemy.engine import make_url

    name = f"fleetbid_bench_{uuid.uuid4().hex[:8]}"
    engine = create_engine(admin, isolation_level="AUTOCOMMIT", connect_args={"connect_timeout": 3})
    try:
        with engine.connect() as conn:
            conn.execute(text(f"CREATE DATABASE {name}"))
    except Exception as exc:
        print(f"PostgreSQL not reachable ({str(exc).splitlines()[0]}); its row is skipped")
        return None

    def drop() -> None:
        with engine.connect() as conn:
            conn.execute(text(f"DROP DATABASE IF EXISTS {name} WITH (FORCE)"))
        engine.dispose()

    return make_url(admin).set(database=name).render_as_string(hide_password=False), drop


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer rounds and tasks (smoke run)")
    parser.add_argument("--postgres", default=POSTGRES, help="admin URL of a PostgreSQL server")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--client",
        choices=("auto", "wrk", "httpx"),
        default="auto",
        help="load generator for task creation (auto: wrk if installed, else httpx threads)",
    )
    parser.add_argument(
        "--part", choices=("all", "rounds", "creation"), default="all", help="what to run"
    )
    parser.add_argument(
        "--policy",
        type=Path,
        default=None,
        help="exported policy folder with K = 20 for the dqn rows (default: train a short one)",
    )
    args = parser.parse_args()
    rounds = {100: 30, 1000: 10} if args.quick else {100: 300, 1000: 100}
    n_tasks = 300 if args.quick else 3000

    print(f"dispatch-round latency on the live server (SQLite), K = 20 queued, seed {args.seed}")
    print(
        f"{'dispatcher':<10} {'robots':>6} {'median ms':>10} {'p99 ms':>8} {'target':>7}  http p99"
    )
    latency = []
    for dispatcher in ("hungarian", "auction") if args.part != "creation" else ():
        for robots in (100, 1000):
            row = round_latency(dispatcher, robots, rounds[robots], args.seed)
            latency.append(row)
            print(
                f"{dispatcher:<10} {robots:>6} {row['median_ms']:>10.2f} {row['p99_ms']:>8.2f} "
                f"{row['target_p99_ms']:>7.0f}  {row['http_p99_ms']:.2f}"
            )
    dqn_note = "not run (--part creation)"
    if args.part != "creation":
        policy = args.policy or train_policy(args.seed)
        dqn_note = f"exported policy {policy} (NumPy inference, server-side bids for every robot)"
        for robots in (100, 1000):
            row = round_latency("hungarian", robots, rounds[robots], args.seed, policy=policy)
            latency.append(row)
            print(
                f"{'dqn':<10} {robots:>6} {row['median_ms']:>10.2f} {row['p99_ms']:>8.2f} "
                f"{row['target_p99_ms']:>7.0f}  {row['http_p99_ms']:.2f}"
            )

    client = args.client
    if client == "auto":
        client = "wrk" if shutil.which("wrk") else "httpx"
    print(f"\ntask creation over HTTP: POST /api/tasks, {client}, 8 concurrent connections")
    tmp = Path(tempfile.mkdtemp(prefix="fleetbid-bench-"))
    creation = []
    if args.part != "rounds":
        creation.append(
            creation_throughput(f"sqlite:///{tmp / 'create.db'}", "sqlite", n_tasks, client)
        )
    pg = postgres_db(args.postgres) if args.part != "rounds" else None
    if pg is not None:
        url, drop = pg
        try:
            creation.append(creation_throughput(url, "postgresql", n_tasks, client))
        finally:
            drop()
    for row in creation:
        print(f"{row['database']:<10} {row['per_second']:>8.0f} tasks/s")

    payload: dict[str, Any] = {
        "load_average_after": list(os.getloadavg()),
        "round_latency": latency,
        "dqn": dqn_note,
        "task_creation": creation,
    }
    previous = RESULTS / "service.json"
    if args.part != "all" and previous.is_file():  # keep the other part's last figures
        old = json.loads(previous.read_text())
        keep = ("task_creation",) if args.part == "rounds" else ("round_latency", "dqn")
        for key in keep:
            payload[key] = old.get(key, payload[key])
        payload[f"{keep[0]}_from"] = old.get("machine", {})
    path = write_result("service", payload)
    print(f"\nresults: {path}")


if __name__ == "__main__":
    main()
