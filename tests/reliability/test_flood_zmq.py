"""A junk flood on the ZeroMQ robot links does not stop the fleet (fleet service hardening).

A live server with ``--auth tokens`` (uvicorn in a thread, ZeroMQ on 127.0.0.1) and three real
robot agents (``fleetbid robot`` processes, each with its token) completing a stream of tasks,
while a flooder process (its own interpreter, so that it does not share the server's GIL)
sends junk for a few seconds as fast as ZeroMQ takes it: heartbeats without a token and with
a made-up one (also claiming a real robot), non-JSON frames, and bids with no, a wrong and a
fresh random token on the Bidding socket. Bounded in time and count; loopback only.

Expected: no robot goes offline (a 2 s heartbeat timeout, robots beating every 0.2 s),
completions go on during the flood and after it, the dropped messages are counted by reason and
sender in the brokers' stats, the flooder's connection is throttled, and the event log gets at
most one summary row per interval (``zmq_reject_log_s``), not a row per message.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import func, select

from fleetbid.service import auth
from fleetbid.service.db.models import Event
from support.common import stop_processes, wait_until
from support.robots import RobotProcs
from support.security import Secure, start_secure

pytestmark = pytest.mark.slow

FLOOD_S = 4.0
FLOOD_MAX = 400_000  # messages, both sockets together
LOG_S = 1.0  # the brokers' summary interval in this test
ROBOTS = ("amr-1", "amr-2", "amr-3")

FLOODER = r"""
import json, os, sys, time, zmq
command, bidding, seconds, limit = sys.argv[1], sys.argv[2], float(sys.argv[3]), int(sys.argv[4])
ctx = zmq.Context()
def sock(kind, endpoint, identity=None):
    s = ctx.socket(kind)
    s.setsockopt(zmq.LINGER, 0)
    if identity:
        s.setsockopt(zmq.IDENTITY, identity)
    s.connect(endpoint)
    return s
dealer, push = sock(zmq.DEALER, command, b"flooder"), sock(zmq.PUSH, bidding)
hb = {"v": 1, "type": "heartbeat", "robot": "flooder", "position": [1, 1]}
junk_cmd = [
    json.dumps(hb).encode(),
    json.dumps({**hb, "token": "fbt_" + "x" * 40}).encode(),
    json.dumps({**hb, "robot": "amr-1", "token": "made-up"}).encode(),
    b"not json {",
]
bid = {"v": 1, "type": "bid", "robot": "amr-1", "round": 1, "bids": [{"task": "t", "level": 9}]}
junk_bid = [
    json.dumps(bid).encode(),
    json.dumps({**bid, "token": "made-up"}).encode(),
    b"\xff\xfe",
    None,  # a fresh random token of the right form: the server must look it up
]
time.sleep(0.3)  # connected
sent = {"command": 0, "bidding": 0}
start = time.monotonic()
i = 0
while time.monotonic() - start < seconds and sent["command"] + sent["bidding"] < limit:
    blocked = 0
    for _ in range(200):
        i += 1
        try:
            dealer.send(junk_cmd[i % 4], zmq.NOBLOCK)
            sent["command"] += 1
        except zmq.Again:
            blocked += 1
        fresh = {**bid, "token": "fbt_" + os.urandom(16).hex()}
        frame = junk_bid[i % 4] or json.dumps(fresh).encode()
        try:
            push.send(frame, zmq.NOBLOCK)
            sent["bidding"] += 1
        except zmq.Again:
            blocked += 1
    if blocked == 400:
        time.sleep(0.001)
sent["seconds"] = time.monotonic() - start
print(json.dumps(sent), flush=True)
ctx.destroy(linger=5000)  # what is queued still goes out
"""


@pytest.fixture
def server(tmp_path: Path) -> Iterator[Secure]:
    secure = start_secure(
        f"sqlite:///{tmp_path / 'fleet.db'}",
        heartbeat_timeout_s=2.0,
        zmq_reject_log_s=LOG_S,
        lookahead=6,
    )
    yield secure
    secure.live.stop()


def _events(server: Secure) -> int:
    with server.live.fleet.session() as s:
        return int(
            s.scalar(select(func.count()).select_from(Event).where(Event.kind == "broker_rejected"))
            or 0
        )


def test_flood__junk_on_both_sockets_does_not_stop_the_fleet(
    server: Secure, tmp_path: Path
) -> None:
    live, viewer = server.live, server.headers(auth.VIEWER)
    operator = server.headers(auth.OPERATOR)
    procs = RobotProcs(tmp_path)
    env = {k: v for k, v in os.environ.items() if k != "FLEETBID_ROBOT_TOKEN"}
    for j, rid in enumerate(ROBOTS):
        token = server.tokens[auth.ROBOT] if rid == "amr-1" else server.issue(auth.ROBOT, rid)
        procs.spawn(live.command, rid, (3 * j, 0), env={**env, "FLEETBID_ROBOT_TOKEN": token})
    statuses: list[dict[str, str]] = []
    done = threading.Event()

    def robots() -> dict[str, str]:
        listed = live.client.get("/api/robots", headers=viewer).json()
        return {r["id"]: r["status"] for r in listed}

    def completed() -> int:
        tasks = live.client.get("/api/tasks", params={"limit": 10000}, headers=viewer).json()
        return sum(t["status"] == "completed" for t in tasks)

    def feed() -> None:  # keep about six tasks waiting; watch the robots' status
        rng = np.random.default_rng(3)
        while not done.is_set():
            tasks = live.client.get("/api/tasks", params={"limit": 10000}, headers=viewer).json()
            open_ = sum(t["status"] in ("queued", "assigned", "picked_up") for t in tasks)
            for _ in range(max(0, 6 - open_)):
                start = [int(v) for v in rng.integers(0, 10, 2)]
                end = [(start[0] + 3) % 10, (start[1] + 4) % 10]
                r = live.client.post(
                    "/api/tasks", json={"start": start, "end": end}, headers=operator
                )
                assert r.status_code == 201, r.text
            statuses.append(robots())
            time.sleep(0.2)

    feeder = threading.Thread(target=feed, daemon=True)
    try:
        wait_until(
            lambda: set(ROBOTS) <= {k for k, v in robots().items() if v in ("idle", "busy")},
            30,
            "three robots online",
        )
        feeder.start()
        wait_until(lambda: completed() >= 3, 30, "the fleet working before the flood")
        brokers = live.fleet.brokers
        before_done, before_rejected = completed(), brokers.rejected
        before_events = _events(server)
        statuses.clear()
        flooder = subprocess.run(
            [
                sys.executable,
                "-c",
                FLOODER,
                live.command,
                live.bidding,
                str(FLOOD_S),
                str(FLOOD_MAX),
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
        flood_end = time.monotonic()
        assert flooder.returncode == 0, flooder.stderr
        sent = json.loads(flooder.stdout.strip().splitlines()[-1])
        during_done = completed()
        total = sent["command"] + sent["bidding"]
        # every junk frame dropped (some may still be queued when the flooder stops)
        drained = wait_until(
            lambda: brokers.rejected - before_rejected >= total and time.monotonic(),
            30,
            "the brokers to drop the flood",
        )
        took = sent["seconds"]
        print(
            f"\nflood: sent {total} in {took:.1f} s ({total / took:.0f}/s: "
            f"command {sent['command']}, bidding {sent['bidding']}); completions during it "
            f"{during_done - before_done}; all dropped {drained - flood_end:.1f} s after it "
            f"({total / (drained - flood_end + took):.0f}/s); {dict(brokers.rejected_by_reason)}; "
            f"slowest read {brokers.timing['read_max_s']:.3f} s"
        )
        assert total >= 20_000, sent  # a flood, not a trickle
        # the fleet kept working through it, and after it
        assert during_done - before_done >= 2, (before_done, during_done)
        wait_until(lambda: completed() >= during_done + 3, 30, "completions after the flood")
        offline = [s for s in statuses if any(v == "offline" for k, v in s.items() if k in ROBOTS)]
        assert not offline, offline[:3]
        assert all(robots()[rid] in ("idle", "busy") for rid in ROBOTS)
        # counted by reason and by sender; the flooder's connection throttled
        health = brokers.health()
        by_reason = health["rejected_by_reason"]
        assert isinstance(by_reason, dict)
        assert by_reason.get("throttled", 0) > 0 and by_reason.get("auth", 0) > 0, by_reason
        assert by_reason.get("malformed", 0) > 0, by_reason
        assert "handler_error" not in by_reason, by_reason
        senders = health["rejected_by_sender"]
        assert isinstance(senders, dict) and senders.get("'flooder'", 0) > 0, senders
        api = live.client.get("/api/health", headers=viewer).json()["brokers"]
        assert api["rejected"] >= total and api["rejected_by_reason"] == by_reason, api
        # the event log: one summary row per interval, not one per message
        time.sleep(LOG_S + 0.5)
        rows = _events(server) - before_events
        spent = time.monotonic() - flood_end + took + 5
        assert 1 <= rows <= spent / LOG_S + 2, rows
    finally:
        done.set()
        if feeder.is_alive():
            feeder.join(10)
        stop_processes(procs.procs)


def test_flood__dropped_messages_logged_sampled_then_summed_up(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """10 000 drops of two reasons: 5 lines each in full, then one summary line per reason."""
    from fleetbid.service.brokers import SAMPLES, Budget, Rejections

    caplog.set_level(logging.WARNING, "fleetbid.service.brokers")
    rejections = Rejections(every_s=10.0)
    for i in range(10_000):
        rejections.add("auth" if i % 2 else "malformed", "detail\nforged", f"peer-{i % 7}")
    assert len(caplog.records) == 2 * SAMPLES
    summary = rejections.summary(rejections.window_start + 10.0)
    assert summary is not None and summary["dropped"] == {"auth": 5000, "malformed": 5000}
    assert len(caplog.records) == 2 * SAMPLES + 2
    assert all("\n" not in r.getMessage() for r in caplog.records)
    assert rejections.total == 10_000 and sum(rejections.by_sender.values()) == 10_000
    assert rejections.summary(rejections.window_start + 10.0) is None  # a quiet interval
    budget = Budget(rate=10.0, burst=3)
    assert [budget.take("a", 0.0) for _ in range(4)] == [True, True, True, False]
    assert budget.spent("a", 0.0) and not budget.spent("b", 0.0)
    assert budget.take("a", 0.1)  # one more after 0.1 s at 10/s
