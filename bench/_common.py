"""Shared helpers for benchmarks: machine info, JSON output, free ports, a `fleetbid serve`."""

from __future__ import annotations

import json
import os
import platform
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

RESULTS = Path(__file__).resolve().parent / "results"


def machine_info() -> dict[str, Any]:
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False
        ).stdout.strip()
    except OSError:
        commit = ""
    return {
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "commit": commit,
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def write_result(name: str, payload: dict[str, Any]) -> Path:
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    payload = {"benchmark": name, "command": " ".join([sys.executable, *sys.argv]), **payload}
    payload["machine"] = machine_info()
    path.write_text(json.dumps(payload, indent=1) + "\n")
    return path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def serve_process(
    db: str, *args: str, log: Path | None = None, timeout: float = 60
) -> tuple[subprocess.Popen[bytes], str]:
    """``fleetbid serve`` on ``db`` in its own process (the benchmark's clients do not share its
    GIL), on free ports, with extra ``args``; ``(process, url)`` once it answers."""
    import httpx

    port = free_port()
    exe = shutil.which("fleetbid", path=str(Path(sys.executable).parent)) or "fleetbid"
    cmd = [exe, "serve", "--db", db, "--port", str(port), *args]
    for flag in ("--command-port", "--task-port", "--bidding-port"):
        cmd += [flag, str(free_port())]
    out = log.open("wb") if log is not None else subprocess.DEVNULL
    proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + timeout
    while True:
        try:
            httpx.get(f"{url}/api/health").raise_for_status()
            return proc, url
        except httpx.HTTPError:
            if time.monotonic() > deadline or proc.poll() is not None:
                proc.kill()
                where = f" (see {log})" if log is not None else ""
                raise RuntimeError(f"fleetbid serve did not start{where}") from None
            time.sleep(0.2)
