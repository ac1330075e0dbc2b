"""``fleetbid serve``, ``fleetbid robot`` and ``fleetbid demo``: bad input exits 2 with one line;
the server and the demo run as processes and stop cleanly on Ctrl-C (SIGINT)."""

from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path

import httpx
import pytest

from fleetbid.cli import main
from support.common import fleetbid_cmd, free_port, wait_until


@pytest.mark.parametrize(
    ("args", "flag"),
    [
        (["serve", "--db", "nonsense"], "--db"),
        (["serve", "--db", "oracle://x/y"], "--db"),
        (["serve", "--dispatcher", "nope"], "--dispatcher"),
        (["serve", "--lookahead", "0"], "--lookahead"),
        (["serve", "--policy", "/nonexistent/policy"], "--policy"),
        (["robot", "--id", "r", "--ability", "5"], "--ability"),
        (["robot", "--id", "r", "--position", "a,b"], "--position"),
        (["robot", "--id", "r", "--driver", "vda5050"], "--driver"),
        (["robot", "--id", "r", "--policy", "/nonexistent/policy"], "--policy"),
        (["demo", "--robots", "0", "--port", "1"], "--robots"),
    ],
)
def test_cli__bad_input_exits_2_with_one_line(
    args: list[str], flag: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    if args[0] in ("serve", "demo") and "--db" not in args:
        args = [*args, "--db", f"sqlite:///{tmp_path / 'x.db'}"]
    assert main(args) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and flag in lines[0], lines


def test_cli__serve_runs_and_stops_cleanly_on_sigint(tmp_path: Path) -> None:
    port = free_port()
    cmd = [
        *fleetbid_cmd(), "serve", "--db", f"sqlite:///{tmp_path / 'f.db'}", "--port", str(port),
        "--command-port", str(free_port()), "--task-port", str(free_port()),
        "--bidding-port", str(free_port()),
    ]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:

        def healthy() -> bool:
            try:
                return httpx.get(f"http://127.0.0.1:{port}/api/health").json()["status"] == "ok"
            except httpx.HTTPError:
                return False

        wait_until(healthy, 30, "fleetbid serve to answer", every=0.2)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(15) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.slow
def test_cli__demo_prints_the_api_and_a_live_line_and_stops_everything(tmp_path: Path) -> None:
    port = free_port()
    cmd = [
        *fleetbid_cmd(), "demo", "--robots", "3", "--tasks-per-minute", "240", "--speed", "20",
        "--port", str(port), "--command-port", "0", "--task-port", "0", "--bidding-port", "0",
        "--tick", "0.05", "--bid-window", "0.05", "--db", f"sqlite:///{tmp_path / 'demo.db'}",
    ]  # fmt: skip
    log = tmp_path / "demo.log"
    with log.open("wb") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT)
        try:

            def completed() -> bool:
                try:
                    m = httpx.get(f"http://127.0.0.1:{port}/api/metrics").json()
                except httpx.HTTPError:
                    return False
                return bool(m["completed"] >= 3)

            wait_until(completed, 60, "the demo to complete tasks", every=0.3)
            time.sleep(2.5)  # one live line
            robots = httpx.get(f"http://127.0.0.1:{port}/api/robots").json()
            assert len(robots) == 3
            proc.send_signal(signal.SIGINT)
            # The robots are non-daemon children: the demo only exits once they are gone.
            assert proc.wait(20) == 0
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    text = log.read_text()
    assert f"API http://127.0.0.1:{port}/api" in text
    assert "throughput" in text and "lead time" in text and "late" in text
    assert "fleetbid demo: stopped" in text
