"""MQTT brokers of the tests.

- ``MQTT``: the shared local broker, ``FLEETBID_TEST_MQTT`` (default ``mqtt://127.0.0.1:1883``,
  which ``scripts/ensure-mqtt.sh`` starts); ``broker_up`` says why it does not answer,
  ``require_broker`` skips (or, under ``FLEETBID_REQUIRE_SERVICES``, fails) then, and the
  ``broker`` fixture gives its URL;
- ``publish``: one message from a throw-away client;
- ``mosquitto``: a private Mosquitto on a free port with the shipped ACL and a password file of
  ``MQTT_USERS`` (optionally TLS only); ``private_mosquitto`` is its fixture;
- ``PrivateBroker``: an anonymous Mosquitto on a free port that a test may kill and start again;
  ``private_broker`` is its fixture.
"""

from __future__ import annotations

import getpass
import os
import shutil
import socket
import subprocess
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pytest

from fleetbid.contracts.mqtt import make_client, parse_mqtt_url
from support.common import free_port, popen_logged, stop_process, unavailable, wait_port

MQTT = os.environ.get("FLEETBID_TEST_MQTT", "mqtt://127.0.0.1:1883")
ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "docs" / "examples" / "mosquitto"
MOSQUITTO = shutil.which("mosquitto") or "/usr/sbin/mosquitto"

#: The users of the example password file and their passwords in the tests.
MQTT_USERS = {
    "master": "master-secret-3b7d",
    "agv-1": "agv1-secret-c0e2",
    "agv-2": "agv2-secret-71aa",
}


def broker_up(url: str, timeout: float = 1) -> str | None:
    """None when the broker of ``url`` accepts a connection, else why not."""
    host, port, _ = parse_mqtt_url(url)
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return None
    except OSError as exc:
        return f"MQTT broker {host}:{port} not reachable ({exc})"


def require_broker(url: str = MQTT, timeout: float = 1) -> str:
    """``url``, once its broker answers; else skip (or fail under FLEETBID_REQUIRE_SERVICES)."""
    why = broker_up(url, timeout)
    if why is not None:
        unavailable(f"the {why}", "run scripts/ensure-mqtt.sh")
    return url


@pytest.fixture
def broker() -> str:
    return require_broker(MQTT)


def publish(url: str, topic: str, payload: bytes, retain: bool = False) -> None:
    """One message from a throw-away client (waits until it is sent)."""
    host, port, _ = parse_mqtt_url(url)
    c = make_client(f"pub-{uuid.uuid4().hex[:8]}", None, None, False)
    c.connect(host, port)
    c.loop_start()
    c.publish(topic, payload, qos=1, retain=retain).wait_for_publish(5)
    c.loop_stop()
    c.disconnect()


@dataclass
class Broker:
    port: int
    url: str
    log: Path


def mosquitto_available() -> None:
    if not Path(MOSQUITTO).exists() or shutil.which("mosquitto_passwd") is None:
        unavailable("mosquitto / mosquitto_passwd not installed (apt-get install mosquitto)")


@contextmanager
def mosquitto(folder: Path, tls: tuple[Path, Path] | None = None) -> Iterator[Broker]:
    """Mosquitto on a free port with the shipped ACL and a password file of ``MQTT_USERS``;
    ``tls = (key, cert)``: MQTT over TLS only."""
    mosquitto_available()
    passwd = folder / "passwd"
    for i, (user, password) in enumerate(MQTT_USERS.items()):
        args = ["mosquitto_passwd", "-b", *(["-c"] if i == 0 else []), str(passwd), user, password]
        subprocess.run(args, check=True, capture_output=True, timeout=20)
    passwd.chmod(0o600)
    port = free_port()
    conf = folder / "mosquitto.conf"
    log = folder / "mosquitto.log"
    conf.write_text(
        # started as root, Mosquitto would switch to the user "mosquitto", who cannot read tmp_path
        f"user {getpass.getuser()}\n"
        f"listener {port} 127.0.0.1\n"
        + (f"certfile {tls[1]}\nkeyfile {tls[0]}\n" if tls else "")
        + "allow_anonymous false\n"
        f"password_file {passwd}\n"
        f"acl_file {EXAMPLES / 'acl'}\n"
        "persistence false\n"
        f"log_dest file {log}\n"
        "log_type all\n"
    )
    proc = subprocess.Popen(
        [MOSQUITTO, "-c", str(conf)], stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT
    )
    try:
        wait_port(port, 10, "mosquitto")
        yield Broker(port, f"{'mqtts' if tls else 'mqtt'}://127.0.0.1:{port}", log)
    finally:
        stop_process(proc, grace=5)


@pytest.fixture
def private_mosquitto(tmp_path: Path) -> Iterator[Broker]:
    with mosquitto(tmp_path) as broker:
        yield broker


class PrivateBroker:
    """An anonymous Mosquitto of one test on a free port, logging to ``workdir/mosquitto.log``;
    :meth:`kill` and :meth:`start` again (same port) restart it."""

    def __init__(self, workdir: Path) -> None:
        if not Path(MOSQUITTO).exists():
            unavailable("mosquitto is not installed (scripts/ensure-mqtt.sh installs it)")
        self.port = free_port()
        self.url = f"mqtt://127.0.0.1:{self.port}"
        self.conf = workdir / "mosquitto.conf"
        self.conf.write_text(
            f"listener {self.port} 127.0.0.1\nallow_anonymous true\npersistence false\n"
        )
        self.log = workdir / "mosquitto.log"
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        self.proc = popen_logged([MOSQUITTO, "-c", str(self.conf)], self.log, append=True)
        wait_port(self.port, 10, "the private Mosquitto")

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)


@pytest.fixture
def private_broker(tmp_path: Path) -> Iterator[PrivateBroker]:
    """A started :class:`PrivateBroker`, killed at teardown."""
    broker = PrivateBroker(tmp_path)
    broker.start()
    yield broker
    broker.kill()
