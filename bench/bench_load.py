"""Load benchmark (issue 8): ``fleetbid loadtest`` against a ``fleetbid serve`` process.

500 simulated robots (one process, on-board bids, 1 Hz state reports) and 20 tasks/s over
HTTP for 5 minutes against a server on SQLite (K = 20, tick 0.5 s, bid window 0.2 s); then
the robots finish what they hold and every task is checked over the API and on the database
(``fleetbid.service.invariants``).

Targets: p99 dispatch-round latency < 100 ms, zero lost and zero duplicated tasks.

Run: ``.venv/bin/python bench/bench_load.py [--robots 500] [--tasks-per-second 20]
[--duration 300] [--db sqlite|URL]``
Results: ``bench/results/load.json``.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import serve_process, write_result
from fleetbid.programs.loadtest import LoadConfig, render, run

TARGET_P99_MS = 100.0


def serve(db: str, log: Path) -> tuple[subprocess.Popen[bytes], str]:
    return serve_process(db, "--lookahead", "20", log=log)


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a process so far (Linux ``/proc``)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=500)
    parser.add_argument("--tasks-per-second", type=float, default=20.0)
    parser.add_argument("--duration", type=float, default=300.0)
    parser.add_argument("--bidders", choices=("robot", "server"), default="robot")
    parser.add_argument("--db", default="sqlite", help="sqlite (a fresh file) or a database URL")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    tmp = Path(tempfile.mkdtemp(prefix="fleetbid-load-"))
    db = f"sqlite:///{tmp / 'load.db'}" if args.db == "sqlite" else args.db
    proc, url = serve(db, tmp / "serve.log")
    try:
        cfg = LoadConfig(
            url=url,
            robots=args.robots,
            tasks_per_second=args.tasks_per_second,
            duration=args.duration,
            bidders=args.bidders,
            db=db,
            seed=args.seed,
        )
        print(f"loadtest against {url} ({db}); server log {tmp / 'serve.log'}")

        loads: list[float] = []

        def progress(phase: str, fleet: Any, poster: Any) -> None:
            if phase == "load":
                loads.append(os.getloadavg()[0])
            if phase != "registering":
                print(
                    f"  {phase}: posted {len(poster.acknowledged)}  completed "
                    f"{len(fleet.completed)}  held {fleet.held()}",
                    end="\r",
                    flush=True,
                )

        cpu0, t0 = cpu_seconds(proc.pid), time.monotonic()
        result = run(cfg, progress, log=print)
        server_cpu = (cpu_seconds(proc.pid) - cpu0) / (time.monotonic() - t0)
        print()
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
    from rich.console import Console

    Console().print(render(result))
    p99 = result["rounds"]["duration_ms"]["p99"]
    result["target_p99_ms"] = TARGET_P99_MS
    result["meets_target"] = bool(result["ok"] and p99 is not None and p99 < TARGET_P99_MS)
    result["server"]["database"] = "sqlite" if args.db == "sqlite" else db.split(":")[0]
    result["server"]["cpu_cores_used"] = server_cpu  # CPU seconds per second of the run
    result["load_average_during"] = {"min": min(loads), "max": max(loads)} if loads else None
    result["load_average_after"] = list(os.getloadavg())
    path = write_result("load", result)
    print(f"results: {path}  (meets target: {result['meets_target']})")


if __name__ == "__main__":
    main()
