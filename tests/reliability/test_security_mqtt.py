"""MQTT logins and the shipped ACL (issue 8, part 3), on a real private Mosquitto.

The broker uses ``docs/examples/mosquitto/acl`` verbatim and a password file of
``MQTT_USERS``: the master logs in as ``master``, each vehicle as its serialNumber. A vehicle
is dispatched through it, and cannot publish another vehicle's state or read its orders.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import pytest

from fleetbid.contracts.errors import ConfigError
from fleetbid.contracts.vda5050 import models as m
from fleetbid.robot.vda5050_sim import SimConfig, make_vehicles, run_sim
from fleetbid.service.vda5050.master import make_client
from support.common import wait_until
from support.mqtt import MQTT_USERS, Broker, mosquitto, private_mosquitto
from support.reliability import Live
from support.security import self_signed

__all__ = ["private_mosquitto"]


def login(broker: Broker, user: str | None, password: str | None) -> tuple[Any, Any]:
    """A connected (or refused) paho client and its CONNACK reason code."""
    got: dict[str, Any] = {}
    done = threading.Event()
    client = make_client(f"test-{user}-{time.monotonic_ns()}", user, password, False)

    def on_connect(_c: Any, _u: Any, _f: Any, reason: Any, _p: Any = None) -> None:
        got["reason"] = reason
        done.set()

    client.on_connect = on_connect
    client.connect("127.0.0.1", broker.port, keepalive=5)
    client.loop_start()
    assert done.wait(10), f"no CONNACK for {user}"
    return client, got["reason"]


def vehicles(live: Live) -> dict[str, dict[str, Any]]:
    return {v["robot"]: v for v in live.client.get("/api/vda5050").json()["vehicles"]}


def test_mqtt__logins_and_acl_keep_vehicles_to_their_own_topics(
    tmp_path: Path, private_mosquitto: Broker
) -> None:
    broker = private_mosquitto
    clients: list[Any] = []
    # no login, a wrong password: refused
    for user, password in ((None, None), ("master", "wrong")):
        client, reason = login(broker, user, password)
        clients.append(client)
        assert reason.is_failure, f"{user} / {password} was let in"
    live = Live(
        f"sqlite:///{tmp_path / 'f.db'}",
        mqtt=broker.url,
        mqtt_user="master",
        mqtt_password=MQTT_USERS["master"],
        vda5050_state_timeout_s=5.0,
    )
    stop = threading.Event()
    cfg = SimConfig(
        serial="agv-1",
        mqtt=broker.url,
        user="agv-1",
        password=MQTT_USERS["agv-1"],
        speed=10.0,
        action_s=0.1,
        state_s=0.5,
    )
    sim = threading.Thread(target=run_sim, args=(cfg, stop), daemon=True)
    try:
        wait_until(lambda: live.client.get("/api/vda5050").json()["connected"], 10, "master in")
        sim.start()
        wait_until(
            lambda: vehicles(live).get("fleetbid-agv-1", {}).get("dispatchable"),
            15,
            "agv-1 dispatchable",
        )
        # agv-2 logs in (its own password) and publishes as agv-3, and listens to agv-1's orders
        spy, reason = login(broker, "agv-2", MQTT_USERS["agv-2"])
        clients.append(spy)
        assert not reason.is_failure
        overheard: list[str] = []
        spy.on_message = lambda _c, _u, msg: overheard.append(msg.topic)
        spy.subscribe("uagv/v2/fleetbid/agv-1/order", qos=1)
        spy.subscribe("uagv/v2/fleetbid/agv-1/instantActions", qos=1)
        own, other = (
            make_vehicles(SimConfig(serial=s, position=(5, 5)))[0] for s in ("agv-2", "agv-3")
        )
        for v in (other, own):  # the forged one first: by the time agv-2 is heard, it had its turn
            online = m.Connection(**v.header("connection"), connectionState="ONLINE")
            for kind, msg in (("connection", online), ("state", v.state())):
                spy.publish(v.topic(kind), m.dump(msg), qos=1).wait_for_publish(5)
        wait_until(lambda: "fleetbid-agv-2" in vehicles(live), 10, "agv-2's own state heard")
        time.sleep(0.3)
        assert "fleetbid-agv-3" not in vehicles(live), "a vehicle published another's state"
        # a task goes to agv-1 through the broker (orders written by master, read by agv-1 only)
        live.client.post("/api/robots/fleetbid-agv-2/pause")
        r = live.client.post("/api/tasks", json={"start": [1, 1], "end": [2, 2]})
        assert r.status_code == 201, r.text
        task = r.json()["id"]

        def completed() -> bool:
            return bool(live.client.get(f"/api/tasks/{task}").json()["status"] == "completed")

        wait_until(completed, 20, f"{task} completed by agv-1")
        assert live.client.get(f"/api/tasks/{task}").json()["robot"] == "fleetbid-agv-1"
        assert overheard == [], f"agv-2 read agv-1's topics: {overheard}"
        log = broker.log.read_text(errors="replace")
        assert "Denied PUBLISH from" in log and "agv-3/state" in log
    finally:
        stop.set()
        sim.join(5)
        for client in clients:
            client.loop_stop()
            client.disconnect()
        live.stop()


def test_mqtt__tls_with_a_private_ca(tmp_path: Path) -> None:
    """The master over TLS (``mqtts://``) to a broker with a self-signed certificate: refused
    without ``--mqtt-ca`` (one line naming ``--mqtt``), connected with it."""
    key, cert = self_signed(tmp_path)
    with mosquitto(tmp_path, tls=(key, cert)) as broker:
        db = f"sqlite:///{tmp_path / 'f.db'}"
        login = {"mqtt": broker.url, "mqtt_user": "master", "mqtt_password": MQTT_USERS["master"]}
        with pytest.raises(ConfigError, match=r"--mqtt: cannot reach .*certificate verify failed"):
            Live(db, **login)
        live = Live(db, **login, mqtt_ca=cert)
        try:
            wait_until(
                lambda: live.client.get("/api/vda5050").json()["connected"], 10, "master over TLS"
            )
        finally:
            live.stop()
