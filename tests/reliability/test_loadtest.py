"""``fleetbid loadtest`` for 30 seconds (issue 8, load): 200 simulated robots at 1 Hz and
10 tasks/s against a ``fleetbid serve`` process on SQLite. No task lost or duplicated (over the
API and on the database), and every figure present and plausible. The 5-minute run of the
target (500 robots, 20 tasks/s) is ``bench/bench_load.py``.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from fleetbid.programs.loadtest import LoadConfig, run
from support.common import fleetbid_cmd
from support.servers import ServeProcess

pytestmark = pytest.mark.slow


def test_loadtest__200_robots_10_tasks_per_second_30_s(tmp_path: Path) -> None:
    db = f"sqlite:///{tmp_path / 'fleet.db'}"
    server = ServeProcess(db, tmp_path, tick=0.5, lookahead=20)
    server.start()
    try:
        cfg = LoadConfig(
            url=server.url, robots=200, tasks_per_second=10, duration=30, drain=30, db=db
        )
        result = run(cfg)
    finally:
        server.stop()
    t = result["tasks"]
    assert result["ok"], json.dumps(result["tasks"])[:2000]
    assert t["lost"] == [] and t["duplicated"] == [] and result["invariants"] == []
    assert t["failed_posts"] == {}
    assert 270 <= t["acknowledged"] <= 300  # 10/s for 30 s
    assert t["by_status"] == {"completed": t["acknowledged"]}
    assert 8.0 <= result["throughput"]["posted_per_s"] <= 11.0
    assert result["robots"]["registered"] == 200
    assert 150 <= result["robots"]["heartbeats_per_s"] <= 230  # 200 robots at 1 Hz
    assert result["robots"]["bids"] > 0  # on board, through the Bidding broker
    rounds = result["rounds"]
    assert 30 <= rounds["count"] <= 70  # a round every 0.5 s while tasks wait
    assert rounds["awards"] == t["acknowledged"]
    assert rounds["robots_max"] <= 200
    d = rounds["duration_ms"]
    assert 0 < d["median"] <= d["p99"] <= d["max"] < 5000
    dl, lt = result["dispatch_latency_s"], result["lead_time_s"]
    assert 0 < dl["median"] < 5 and dl["n"] == t["acknowledged"]
    assert dl["median"] < lt["median"] <= lt["p99"] < 60


@pytest.mark.parametrize(
    ("args", "flag"),
    [
        (["--robots", "0"], "--robots"),
        (["--url", "ftp://x"], "--url"),
        (["--bidders", "nobody"], "--bidders"),
        (["--url", "http://127.0.0.1:9"], "--url"),  # nothing listens there
    ],
)
def test_loadtest_cli__bad_input_exits_2_with_one_line(args: list[str], flag: str) -> None:
    done = subprocess.run(
        [*fleetbid_cmd(), "loadtest", *args], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 2, done.stderr
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("fleetbid: error: "), done.stderr
    assert flag in lines[0]
    assert "Traceback" not in done.stderr
