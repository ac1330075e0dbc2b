"""Fuzzed ZeroMQ and MQTT payloads (issue 8, bad input).

Random bytes, wrong types in every field of every message, off-grid and non-finite positions,
huge and deeply nested messages, extra frames: each is dropped, counted (``rejected_by_reason``)
and logged, never a crash (no ``handler_error``) and never a stall: afterwards the server still
answers ``/api/health`` and still dispatches a task end to end (over the Command broker, and
for MQTT through the master controller). Bounded in count and time; traffic to 127.0.0.1 only.
"""

from __future__ import annotations

import json
import logging
import time
import uuid
from collections.abc import Iterator
from typing import Any

import pytest
import zmq
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fleetbid.contracts.mqtt import make_client, parse_mqtt_url
from support.common import wait_until
from support.mqtt import MQTT
from support.reliability import Live, any_json, dispatch_one, mqtt_available, reset
from support.vda5050 import vda_header, vda_state

json_values = any_json(max_text=30, max_leaves=10)

ROBOT = "fuzzer"
VALID_ZMQ: list[dict[str, Any]] = [
    {"v": 1, "type": "register", "robot": ROBOT, "name": "f", "ability": 0, "position": [1, 1]},
    {"v": 1, "type": "heartbeat", "robot": ROBOT, "position": [1.5, 2], "battery": 0.5},
    {"v": 1, "type": "task_update", "robot": ROBOT, "task": "t-1", "event": "picked_up"},
    {"v": 1, "type": "deregister", "robot": ROBOT},
    {"v": 1, "type": "bid", "robot": ROBOT, "round": 1, "bids": [{"task": "t-1", "level": 3}]},
]


def _mutated(base: dict[str, Any], key: str, value: Any) -> bytes:
    return json.dumps({**base, key: value}, allow_nan=True).encode()


def _deep(depth: int) -> bytes:
    return b'{"v":1,"type":"heartbeat","robot":"fuzzer","position":' + b"[" * depth + b"]" * depth


# Always bad, each one of a class; the fuzz below adds random ones around them.
NASTY_ZMQ: list[bytes] = [
    b"",
    b"\xff\xfe\x00\x01",
    b"not json",
    b"[1, 2, 3]",
    b'"a string"',
    b'{"v": 2, "type": "heartbeat"}',
    b'{"v": true, "type": "deregister", "robot": "fuzzer"}',
    b'{"v": 1, "type": "no-such-type", "robot": "fuzzer"}',
    b'{"v": 1, "type": "heartbeat", "robot": "fuzzer", "position": [NaN, 1]}',
    b'{"v": 1, "type": "heartbeat", "robot": "fuzzer", "position": [1e308, 1]}',
    b'{"v": 1, "type": "register", "robot": "fuzzer", "position": [-5, -5]}',
    b'{"v": 1, "type": "register", "robot": "fuzzer", "position": [1, 1], "name": "'
    + b"n" * 1000
    + b'"}',
    b'{"v": 1, "type": "heartbeat", "robot": "fuzzer", "position": [1, 1], "distance": Infinity}',
    b'{"v": 1, "type": "heartbeat", "robot": "other", "position": [1, 1]}',  # wrong identity
    _deep(100_000),
    b'{"v": 1, "type": "heartbeat", "robot": "fuzzer", "position": [1, 1], "battery": 2, "tasks": ['
    + b",".join(b'"%d"' % i for i in range(2000))
    + b'], "pad": "'
    + b"x" * 4_000_000
    + b'"}',  # about 4 MB
]

zmq_payloads = st.one_of(
    st.binary(max_size=300),
    json_values.map(lambda v: json.dumps(v, allow_nan=True).encode()),
    st.builds(
        _mutated,
        st.sampled_from(VALID_ZMQ),
        st.sampled_from(["v", "type", "robot", "position", "battery", "ability", "task", "bids"]),
        json_values,
    ),
)


@pytest.fixture(scope="module")
def zmq_sockets(live_module: Live) -> Iterator[tuple[zmq.Socket[bytes], zmq.Socket[bytes]]]:
    ctx: zmq.Context[zmq.Socket[bytes]] = zmq.Context()
    dealer = ctx.socket(zmq.DEALER)
    dealer.setsockopt(zmq.IDENTITY, ROBOT.encode())
    dealer.setsockopt(zmq.LINGER, 0)
    dealer.connect(live_module.command)
    push = ctx.socket(zmq.PUSH)
    push.setsockopt(zmq.LINGER, 0)
    push.connect(live_module.bidding)
    time.sleep(0.2)  # let both connect before the first send
    yield dealer, push
    dealer.close(0)
    push.close(0)
    ctx.term()


SENT = {"count": 0}


def _send(socks: tuple[zmq.Socket[bytes], zmq.Socket[bytes]], frame: bytes) -> None:
    dealer, push = socks
    dealer.send(frame)
    push.send(frame)
    SENT["count"] += 2


def test_zmq_nasty_payloads_dropped(
    live_module: Live, zmq_sockets: tuple[zmq.Socket[bytes], zmq.Socket[bytes]]
) -> None:
    brokers = live_module.fleet.brokers
    before = brokers.rejected
    start = brokers.received
    for frame in NASTY_ZMQ:
        _send(zmq_sockets, frame)
    zmq_sockets[0].send_multipart([b"extra", b"frames"])  # two frames where one is expected
    sent = 2 * len(NASTY_ZMQ) + 1
    wait_until(lambda: brokers.received >= start + sent, 20, "the brokers to read every frame")
    # every nasty frame is dropped on both sockets, but for a valid register on the Bidding
    # socket ("register on the bidding socket" is invalid too), so all of them count
    wait_until(lambda: brokers.rejected >= before + sent, 10, "every nasty frame rejected")
    by_reason = brokers.rejected_by_reason
    assert by_reason["malformed"] > 0 and by_reason["version"] > 0 and by_reason["invalid"] > 0
    assert "handler_error" not in by_reason, dict(by_reason)
    assert live_module.client.get("/api/health").status_code == 200


@settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))
@given(frame=zmq_payloads)
def test_zmq_fuzz(
    live_module: Live, zmq_sockets: tuple[zmq.Socket[bytes], zmq.Socket[bytes]], frame: bytes
) -> None:
    _send(zmq_sockets, frame)


def _zmq_robot_round_trip(server: Live, robot: str) -> None:
    """A robot on the Command broker (the server bids for it): register, be assigned a task,
    pick it up and complete it."""
    ctx: zmq.Context[zmq.Socket[bytes]] = zmq.Context()
    sock = ctx.socket(zmq.DEALER)
    sock.setsockopt(zmq.IDENTITY, robot.encode())
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(server.command)
    base = {"v": 1, "robot": robot}

    def send(**fields: Any) -> None:
        sock.send(json.dumps({**base, **fields}).encode())

    def receive(kind: str, timeout: float = 10) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            send(type="heartbeat", position=[0, 0], tasks=held)
            if sock.poll(200):
                msg: dict[str, Any] = json.loads(sock.recv())
                if msg["type"] == kind:
                    return msg
        raise AssertionError(f"no {kind} for {robot} within {timeout} s")

    held: list[str] = []
    try:
        send(type="register", position=[0, 0], bidder="server")
        receive("registered")
        r = server.client.post("/api/tasks", json={"start": [1, 1], "end": [2, 3]})
        assert r.status_code == 201, r.text
        task = receive("assign")["task"]
        held.append(task["id"])
        for event in ("picked_up", "completed"):
            send(type="task_update", task=task["id"], event=event)
            receive("update_ack")
        done = server.client.get(f"/api/tasks/{task['id']}").json()
        assert done["status"] == "completed" and done["robot"] == robot, done
    finally:
        sock.close(0)
        ctx.term()


def test_zmq_still_serves_after_fuzz(live_module: Live) -> None:
    brokers = live_module.fleet.brokers
    wait_until(lambda: brokers.received >= SENT["count"], 30, "the brokers to read the fuzz")
    health = live_module.client.get("/api/health")
    assert health.status_code == 200, health.text
    assert health.json()["brokers"]["rejected"] >= len(NASTY_ZMQ)
    assert "handler_error" not in brokers.rejected_by_reason, dict(brokers.rejected_by_reason)
    reset(live_module)
    _zmq_robot_round_trip(live_module, "after-zmq-fuzz")
    reset(live_module)
    dispatch_one(live_module, "rest-after-zmq-fuzz")


# ----------------------------------------------------------------------------- MQTT


def mqtt_payloads(count: int) -> list[tuple[str, bytes]]:
    """``count`` fuzzed (kind, payload) pairs from a fixed seed, plus the classes always sent."""
    import random

    rnd = random.Random(8)
    man, serial = "fuzz", "f1"
    conn = {**vda_header(man, serial), "connectionState": "ONLINE"}
    state = vda_state(man, serial)
    out: list[tuple[str, bytes]] = [
        ("state", b"\xff\xfe"),
        ("state", b"[" * 100_000 + b"]" * 100_000),
        ("connection", b"[" * 100_000),
        ("state", json.dumps({**state, "pad": "x" * 2_000_000}).encode()),  # about 2 MB
        ("state", json.dumps(state).replace("90.0", "NaN").encode()),
        (
            "state",
            json.dumps(
                {
                    **state,
                    "agvPosition": {
                        "x": 1e308,
                        "y": -1e308,
                        "theta": 0,
                        "mapId": "m",
                        "positionInitialized": True,
                    },
                }
            ).encode(),
        ),
        ("connection", json.dumps({**conn, "version": "1.1.0"}).encode()),
        ("connection", json.dumps({**conn, "serialNumber": "other"}).encode()),
    ]
    keys = [*state.keys(), "agvPosition"]
    for _ in range(count):
        pick = rnd.random()
        kind = rnd.choice(["state", "connection", "factsheet"])
        if pick < 0.3:
            payload = rnd.randbytes(rnd.randrange(200))
        elif pick < 0.6:
            base = dict(conn if kind == "connection" else state)
            key = rnd.choice(keys if kind != "connection" else [*conn.keys()])
            base[key] = rnd.choice(
                [None, True, -1, 2**70, 1.5, "x" * rnd.randrange(50), [], {}, [[1]], {"a": {}}]
            )
            payload = json.dumps(base).encode()
        else:
            payload = json.dumps(
                rnd.choice([None, 1, "s", [1, 2], {"headerId": "x"}, {"version": 2}])
            ).encode()
        out.append((kind, payload))
    return out


def test_mqtt_fuzz_dropped_and_still_serves(
    live_mqtt: Live, caplog: pytest.LogCaptureFixture
) -> None:
    mqtt_available()
    master = live_mqtt.fleet.vda5050
    assert master is not None
    wait_until(lambda: master.connected, 10, "the master to connect to the broker")
    host, port, _ = parse_mqtt_url(MQTT)
    client = make_client(f"fuzz-{uuid.uuid4().hex[:8]}", None, None, False)
    client.connect(host, port)
    client.loop_start()
    base = f"{live_mqtt.settings.vda5050_interface}/v2"
    payloads = mqtt_payloads(300)
    start = master.stats.received
    caplog.set_level(logging.WARNING, logger="fleetbid.service.vda5050")
    try:
        infos = [
            client.publish(f"{base}/fuzz/f1/{kind}", payload, qos=1) for kind, payload in payloads
        ]
        for info in infos:
            info.wait_for_publish(10)
        wait_until(
            lambda: master.stats.received >= start + len(payloads), 30, "the master to read all"
        )
        by_reason = master.stats.rejected_by_reason
        assert master.stats.rejected > 0
        assert by_reason["malformed"] > 0 and by_reason["invalid"] > 0, dict(by_reason)
        assert "handler_error" not in by_reason, dict(by_reason)
        assert any("dropped a message" in r.getMessage() for r in caplog.records)
        assert master.connected
        assert live_mqtt.client.get("/api/health").status_code == 200
        vda = live_mqtt.client.get("/api/vda5050")
        assert vda.status_code == 200, vda.text
        # the master still takes a valid vehicle after the fuzz
        good = {**vda_header("fuzz", "good"), "connectionState": "ONLINE"}
        client.publish(
            f"{base}/fuzz/good/connection", json.dumps(good).encode(), qos=1
        ).wait_for_publish(10)
        client.publish(
            f"{base}/fuzz/good/state", json.dumps(vda_state("fuzz", "good")).encode(), qos=1
        ).wait_for_publish(10)

        def heard() -> bool:
            vehicles = live_mqtt.client.get("/api/vda5050").json()["vehicles"]
            return any("good" in json.dumps(v) for v in vehicles)

        wait_until(heard, 10, "the master to hear a valid vehicle after the fuzz")
    finally:
        client.loop_stop()
        client.disconnect()
    assert "handler_error" not in master.stats.rejected_by_reason
    reset(live_mqtt)
    dispatch_one(live_mqtt, "rest-after-mqtt-fuzz")
