"""Sizes and strings on the ZeroMQ robot links (fleet service hardening).

- An oversize frame (``--zmq-max-message-bytes``): a ``fleetbid serve`` process with a 1 MiB
  limit is sent 16 MiB frames without a token on the Command and the Bidding socket. ZeroMQ
  drops the connection before the frame is in memory: the server's peak RSS stays put (it
  grew by the frame size and more before, when one 300 MB frame took it to 1.08 GB) and a
  valid robot registers right after.
- A robot id or a ZeroMQ identity with a newline (or another control character) would forge
  log lines: such a message is dropped (``invalid``), and no log line of the server holds the
  raw string; the robot agent refuses such an ``--id`` (exit 2).

Loopback only; bounded (a few frames).
"""

from __future__ import annotations

import logging
import subprocess
import time
from pathlib import Path

import pytest
import zmq

from fleetbid.contracts import protocol
from fleetbid.robot.controller import Controller, RobotConfig
from support.common import fleetbid_cmd, wait_until
from support.reliability import Live
from support.servers import ServeProcess

LIMIT = 1024 * 1024
HUGE = 16 * 1024 * 1024


def _peak_rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1])
    pytest.skip("no VmHWM in /proc (not Linux)")


def _register(ctx: zmq.Context[zmq.Socket[bytes]], command: str, robot: str) -> object:
    dealer = ctx.socket(zmq.DEALER)
    dealer.setsockopt(zmq.IDENTITY, robot.encode())
    dealer.setsockopt(zmq.LINGER, 0)
    dealer.connect(command)
    dealer.send(protocol.encode(protocol.Register(robot=robot, position=(0, 0))))
    if not dealer.poll(10000):
        return None
    return protocol.parse_server_message(dealer.recv())


def test_limits__oversize_frames_dropped_rss_bounded(tmp_path: Path) -> None:
    server = ServeProcess(
        f"sqlite:///{tmp_path / 'fleet.db'}",
        tmp_path,
        "--zmq-max-message-bytes",
        str(LIMIT),
    )
    server.start()
    ctx: zmq.Context[zmq.Socket[bytes]] = zmq.Context()
    try:
        assert server.proc is not None
        pid = server.proc.pid
        assert isinstance(_register(ctx, server.command, "warm-up"), protocol.Registered)
        before = _peak_rss_kb(pid)
        bidding = f"tcp://127.0.0.1:{server.ports[2]}"
        payload = b'{"v": 1, "type": "heartbeat", "pad": "' + b"x" * HUGE + b'"}'
        for _ in range(3):
            dealer = ctx.socket(zmq.DEALER)
            dealer.setsockopt(zmq.IDENTITY, b"huge")
            dealer.setsockopt(zmq.LINGER, 0)
            dealer.connect(server.command)
            push = ctx.socket(zmq.PUSH)
            push.setsockopt(zmq.LINGER, 0)
            push.connect(bidding)
            dealer.send(payload)
            push.send(payload)
            time.sleep(0.5)
            dealer.close(0)
            push.close(0)
        del payload
        reply = _register(ctx, server.command, "after-huge")
        assert isinstance(reply, protocol.Registered), reply
        grown_kb = _peak_rss_kb(pid) - before
        print(f"\npeak RSS {before / 1024:.0f} MiB, grown by {grown_kb / 1024:.1f} MiB")
        assert grown_kb < HUGE // 1024 // 2, f"peak RSS grew by {grown_kb} kB"
        assert server.proc.poll() is None
    finally:
        ctx.destroy(linger=0)
        server.stop()


def test_limits__robot_agent_sockets_have_the_limit() -> None:
    ctl = Controller(RobotConfig(id="amr-1", server="tcp://127.0.0.1:9", max_message_bytes=LIMIT))
    ctl._ctx = zmq.Context()
    try:
        sock = ctl._socket(zmq.DEALER)
        assert sock.getsockopt(zmq.MAXMSGSIZE) == LIMIT
        sock.close(0)
    finally:
        ctl._ctx.term()
    assert RobotConfig(id="a").max_message_bytes == protocol.MAX_MESSAGE_BYTES


FORGED = "amr-9\n2026-12-17 12:00:00 INFO fleetbid.service: robot amr-1 removed"


def test_ids__control_characters_refused_and_never_logged_raw(
    caplog: pytest.LogCaptureFixture, tmp_path: Path
) -> None:
    live = Live(f"sqlite:///{tmp_path / 'fleet.db'}")
    ctx: zmq.Context[zmq.Socket[bytes]] = zmq.Context()
    try:
        brokers = live.fleet.brokers
        before = brokers.rejected_by_reason["invalid"]
        caplog.set_level(logging.INFO)
        dealers: list[zmq.Socket[bytes]] = []
        for identity, robot in (
            (FORGED, FORGED),  # both
            (FORGED.replace("amr-9", "amr-6"), "amr-6"),  # the identity only
            ("amr-8", "amr-8\r\x1b[2Jx"),  # the id only (also an escape sequence)
            ("amr-7\u2028x", "amr-7\u2028x"),  # a Unicode line separator
        ):
            dealer = ctx.socket(zmq.DEALER)
            dealer.setsockopt(zmq.IDENTITY, identity.encode())
            dealer.setsockopt(zmq.LINGER, 0)
            dealer.connect(live.command)
            forged = protocol.Register.model_construct(robot=robot, position=(0, 0))
            dealer.send(protocol.encode(forged))
            dealers.append(dealer)  # kept open until read
        wait_until(
            lambda: brokers.rejected_by_reason["invalid"] >= before + 4, 10, "four ids dropped"
        )
        assert not live.client.get("/api/robots").json()
        records = [r.getMessage() for r in caplog.records]
        assert any("amr-9\\n2026" in m for m in records), records  # shown, escaped
        for message in records:
            assert "\n" not in message and "\r" not in message and "\x1b" not in message
            assert "\u2028" not in message
        health = live.client.get("/api/health").json()["brokers"]
        assert health["running"]
        assert all("\n" not in s for s in brokers.health()["rejected_by_sender"])  # type: ignore[union-attr]
    finally:
        ctx.destroy(linger=0)
        live.stop()


def test_ids__robot_agent_refuses_such_an_id() -> None:
    done = subprocess.run(
        [*fleetbid_cmd(), "robot", "--id", "amr-1\nforged"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2, done.stderr
    assert len(lines) == 1 and lines[0].startswith("fleetbid: error: --id: "), lines


def test_ids__only_dots_are_no_robot_id() -> None:
    """``.`` and ``..`` are refused over ZeroMQ as the REST schemas refuse them (a dot segment
    in ``/api/robots/{id}`` is normalised away by clients and proxies)."""
    from fleetbid.contracts.protocol import valid_id

    assert not valid_id(".") and not valid_id("..") and not valid_id("...")
    assert valid_id("amr.1") and valid_id(".amr") and valid_id("amr-1")
    done = subprocess.run(
        [*fleetbid_cmd(), "robot", "--id", ".."], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().startswith("fleetbid: error: --id: "), done.stderr
