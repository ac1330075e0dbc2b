"""``fleetbid serve``, ``fleetbid robot`` and ``fleetbid demo``: bad input exits 2 with one line;
the server and the demo run as processes and stop cleanly on Ctrl-C (SIGINT)."""

from __future__ import annotations

import os
import re
import signal
import socket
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
        (["robot", "--ability", "5"], "--ability"),  # --id has a default (issue 21)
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


def test_cli__robot_id_defaults_to_the_host_name() -> None:
    from fleetbid.cli.fleet import default_robot_id

    assert default_robot_id() == socket.gethostname().split(".")[0][:64]


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def test_cli__serve_prints_the_ports_it_bound_and_its_api_answers(tmp_path: Path) -> None:
    cmd = [
        *fleetbid_cmd(), "serve", "--db", f"sqlite:///{tmp_path / 'f.db'}", "--port", "0",
        "--command-port", "0", "--task-port", "0", "--bidding-port", "0",
    ]  # fmt: skip
    log = tmp_path / "serve.log"
    with log.open("wb") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT)
        try:

            def announced() -> re.Match[str] | None:
                return re.search(r"API (http://127\.0\.0\.1:(\d+)/api) ", log.read_text())

            found = wait_until(announced, 30, "fleetbid serve to print its address", every=0.2)
            line = next(ln for ln in log.read_text().splitlines() if "fleetbid serve:" in ln)
            assert ":0/" not in line and ":0," not in line and ":0;" not in line, line
            for broker in ("command", "task", "bidding"):
                assert re.search(rf"{broker} tcp://127\.0\.0\.1:[1-9]\d*", line), line
            index = wait_until(lambda: httpx.get(found.group(1)), 10, "GET /api")
            assert index.status_code == 200 and index.json()["resources"]["tasks"] == "/api/tasks"
        finally:
            _stop(proc)


def test_cli__a_taken_broker_port_suggests_port_0(tmp_path: Path) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        done = subprocess.run(
            [
                *fleetbid_cmd(),
                "serve",
                "--db",
                f"sqlite:///{tmp_path / 'f.db'}",
                "--port",
                "0",
                "--command-port",
                str(port),
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert done.returncode == 2, done.stderr
    errors = [ln for ln in done.stderr.splitlines() if ln.startswith("fleetbid: error:")]
    assert len(errors) == 1 and "Traceback" not in done.stderr, done.stderr
    assert errors[0].startswith("fleetbid: error: --command-port: ")
    assert str(port) in errors[0] and "--command-port 0" in errors[0], errors[0]


@pytest.mark.slow
@pytest.mark.parametrize("keep", [False, True])
def test_cli__demo_removes_its_temporary_database_unless_keep(tmp_path: Path, keep: bool) -> None:
    port = free_port()
    cmd = [
        *fleetbid_cmd(), "demo", "--robots", "1", "--tasks-per-minute", "0", "--port", str(port),
        "--command-port", "0", "--task-port", "0", "--bidding-port", "0",
        *(["--keep"] if keep else []),
    ]  # fmt: skip
    temp = tmp_path / "tmp"
    temp.mkdir()
    log = tmp_path / "demo.log"
    with log.open("wb") as out:
        env = {**os.environ, "TMPDIR": str(temp)}
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env)
        try:

            def answers() -> bool:
                try:
                    return httpx.get(f"http://127.0.0.1:{port}/api").status_code == 200
                except httpx.HTTPError:
                    return False

            wait_until(answers, 60, "the demo's API", every=0.2)
            assert next(p.name for p in temp.iterdir()).startswith("fleetbid-demo-")
            proc.send_signal(signal.SIGINT)
            assert proc.wait(20) == 0
        finally:
            _stop(proc)
    text = log.read_text()
    folders = list(temp.glob("fleetbid-demo-*"))
    if keep:
        assert len(folders) == 1 and (folders[0] / "fleetbid.db").is_file()
        assert f"database {folders[0] / 'fleetbid.db'} kept" in text
    else:
        assert folders == [], "the demo left its temporary database"
        assert "removed (--keep keeps it)" in text
