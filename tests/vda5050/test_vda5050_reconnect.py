"""Reconnect after a broker restart, on a private Mosquitto (the shared one on 1883 stays up)."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable

from support.common import wait_until
from support.mqtt import PrivateBroker, private_broker
from support.vda5050 import Live

__all__ = ["private_broker"]


def test_broker_restart__server_and_vehicle_reconnect_and_resynchronise(
    live_factory: Callable[..., Live],
    spawn_vehicle: Callable[..., subprocess.Popen[bytes]],
    private_broker: PrivateBroker,
) -> None:
    live = live_factory(mqtt=private_broker.url, vda5050_state_timeout_s=1.0)
    spawn_vehicle("phoenix", (0, 0), mqtt=private_broker.url)
    live.wait_online("fleetbid-phoenix")
    first = live.post_task([1, 0], [2, 0])
    live.wait_status(first["id"], "completed", 15)
    private_broker.kill()
    wait_until(
        lambda: live.robot("fleetbid-phoenix")["status"] == "offline",  # type: ignore[index]
        10,
        "the vehicle offline while the broker is down",
    )
    assert not live.vda()["connected"]
    time.sleep(0.5)
    private_broker.start()
    wait_until(lambda: live.vda()["connected"], 15, "the master reconnected")
    live.wait_online("fleetbid-phoenix", 20)
    second = live.post_task([3, 3], [4, 4])
    assert live.wait_status(second["id"], "completed", 15)["robot"] == "fleetbid-phoenix"
    assert live.vda()["instant_actions_sent"] >= 1  # stateRequest after the reconnect
