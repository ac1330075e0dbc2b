"""The bad-input and fuzz tests' servers: a live server on real sockets (SQLite, uvicorn in a
thread, ZeroMQ on loopback) whose robots stay online for 5 s of silence, optionally with VDA 5050
master control on the local Mosquitto; a task end to end; undoing what a fuzzer left; the
fuzzers' JSON values.
"""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar

import pytest
from hypothesis import strategies as st

from support.common import wait_until
from support.mqtt import MQTT, require_broker
from support.servers import Live as BaseLive


class Live(BaseLive):
    """A server in this process on real sockets with a 5 s heartbeat timeout."""

    defaults: ClassVar[dict[str, Any]] = {**BaseLive.defaults, "heartbeat_timeout_s": 5.0}


@pytest.fixture
def live(tmp_path: Path) -> Iterator[Live]:
    server = Live(f"sqlite:///{tmp_path / 'fleet.db'}")
    yield server
    server.stop()


@pytest.fixture(scope="module")
def live_module(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Live]:
    server = Live(f"sqlite:///{tmp_path_factory.mktemp('api') / 'fleet.db'}")
    yield server
    server.stop()


def mqtt_available() -> None:
    """Skip (or, under FLEETBID_REQUIRE_SERVICES, fail) when the MQTT broker does not answer."""
    require_broker(MQTT, timeout=2)


@pytest.fixture
def live_mqtt(tmp_path: Path) -> Iterator[Live]:
    mqtt_available()
    server = Live(
        f"sqlite:///{tmp_path / 'fleet.db'}",
        mqtt=MQTT,
        vda5050_interface=f"fuzz{uuid.uuid4().hex[:8]}",
        # every fuzz payload must reach the parser: the per-sender throttle (tested on its own in
        # tests/vda5050/test_vda5050_hardening.py) would drop most of them unread
        vda5050_max_rate=0,
    )
    yield server
    server.stop()


def dispatch_one(server: BaseLive, robot: str) -> None:
    """A task end to end through a REST robot: created, auctioned to ``robot``, picked up and
    completed."""
    r = server.client.post("/api/robots", json={"id": robot, "ability": 0, "position": [0.0, 0.0]})
    assert r.status_code == 201, r.text
    r = server.client.post("/api/tasks", json={"start": [1, 1], "end": [2, 3]})
    assert r.status_code == 201, r.text
    task = r.json()["id"]

    def assigned() -> bool:
        got = server.client.get(f"/api/tasks/{task}").json()
        return bool(got["status"] == "assigned" and got["robot"] == robot)

    wait_until(assigned, 10, f"{task} assigned to {robot}")
    for event in ("picked_up", "completed"):
        r = server.client.post(f"/api/tasks/{task}/progress", json={"robot": robot, "event": event})
        assert r.status_code == 200, r.text
    assert server.client.get(f"/api/tasks/{task}").json()["status"] == "completed"


def reset(server: BaseLive) -> None:
    """Undo what a fuzzer left: a running auctioneer with sane settings, no open task, no robot."""
    r = server.client.patch(
        "/api/auctioneer",
        json={
            "paused": False,
            "tick_s": 0.05,
            "bid_window_s": 0.05,
            "lookahead": 5,
            "queue": 0,
            "dispatcher": "hungarian",
            "bidding": "mixed",
        },
    )
    assert r.status_code == 200, r.text
    for task in server.client.get("/api/tasks", params={"limit": 10000}).json():
        if task["status"] in ("queued", "assigned", "picked_up"):
            server.client.post(f"/api/tasks/{task['id']}/cancel")
    for robot in server.client.get("/api/robots").json():
        server.client.delete(f"/api/robots/{robot['id']}")


def any_json(max_text: int, max_leaves: int) -> st.SearchStrategy[Any]:
    """Any JSON value, NaN, infinities and integers beyond 64 bits included: strings of up to
    ``max_text`` characters, lists and objects of up to ``max_leaves`` leaves."""
    return st.recursive(
        st.none()
        | st.booleans()
        | st.integers(min_value=-(2**70), max_value=2**70)
        | st.floats(allow_nan=True, allow_infinity=True)
        | st.text(max_size=max_text),
        lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner),
        max_leaves=max_leaves,
    )
