"""Reconnect after a broker restart, on a private Mosquitto (the shared one on 1883 stays up)."""

from __future__ import annotations

import shutil
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from support.common import REQUIRE, free_port, wait_until
from support.mqtt import broker_up
from support.vda5050 import Live


class Mosquitto:
    def __init__(self, workdir: Path) -> None:
        self.port = free_port()
        self.conf = workdir / "mosquitto.conf"
        self.conf.write_text(
            f"listener {self.port} 127.0.0.1\nallow_anonymous true\npersistence false\n"
        )
        self.log = workdir / "mosquitto.log"
        self.proc: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"mqtt://127.0.0.1:{self.port}"

    def start(self) -> None:
        exe = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
        self.proc = subprocess.Popen(
            [exe, "-c", str(self.conf)],
            stdout=open(self.log, "ab"),  # noqa: SIM115
            stderr=subprocess.STDOUT,
        )
        wait_until(lambda: broker_up(self.url) is None, 5, "the private broker")

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)


@pytest.fixture
def private_broker(tmp_path: Path) -> Iterator[Mosquitto]:
    if shutil.which("mosquitto") is None and not Path("/usr/sbin/mosquitto").exists():
        if REQUIRE:
            pytest.fail("FLEETBID_REQUIRE_SERVICES is set but mosquitto is not installed")
        pytest.skip("mosquitto is not installed (scripts/ensure-mqtt.sh installs it)")
    b = Mosquitto(tmp_path)
    b.start()
    yield b
    b.kill()


def test_broker_restart__server_and_vehicle_reconnect_and_resynchronise(
    live_factory: Callable[..., Live],
    spawn_vehicle: Callable[..., subprocess.Popen[bytes]],
    private_broker: Mosquitto,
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
