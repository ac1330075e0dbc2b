"""Helpers of the security tests (issue 8 part 3): a live server with ``--auth tokens`` and one
token of each role, a private Mosquitto with the shipped password file and ACL, and a
self-signed certificate.

Real components only: the server runs uvicorn and ZeroMQ on loopback, the broker is the
system's ``/usr/sbin/mosquitto`` on a free port (its own configuration, nothing shared with the
local broker of the other tests). Without Mosquitto the MQTT tests skip with the reason; under
``FLEETBID_REQUIRE_SERVICES=1`` (CI) they fail.
"""

from __future__ import annotations

import getpass
import shutil
import socket
import subprocess
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from conftest import REQUIRE, Live, free_port
from fleetbid.service import auth
from fleetbid_testing import fleetbid_cmd  # noqa: F401 (re-exported)

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "docs" / "examples" / "mosquitto"
MOSQUITTO = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
PEPPER = "pepper-9f1c2e7a-not-a-real-one"


@dataclass
class Secure:
    """A live server with ``auth = tokens`` and a token per role (``robot``: of ``amr-1``)."""

    live: Live
    tokens: dict[str, str]

    def headers(self, role: str) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.tokens[role]}"}

    def issue(self, role: str, robot: str | None = None, name: str = "") -> str:
        fleet = self.live.fleet
        with fleet.writing() as s:
            _, token = auth.create_token(s, role, name, robot, fleet.auth.pepper, fleet.now())
        return token


def start_secure(db: str, **overrides: Any) -> Secure:
    # heartbeat timeout given here: ``conftest`` may be tests/service's when several test
    # folders are named on the command line (its Live has a 1 s timeout)
    values = {"heartbeat_timeout_s": 5.0, **overrides}
    live = Live(db, auth="tokens", token_pepper=PEPPER, **values)
    server = Secure(live, {})
    for role in (auth.VIEWER, auth.OPERATOR, auth.ADMIN):
        server.tokens[role] = server.issue(role)
    server.tokens[auth.ROBOT] = server.issue(auth.ROBOT, "amr-1")
    return server


@pytest.fixture
def secure(tmp_path: Path) -> Iterator[Secure]:
    server = start_secure(f"sqlite:///{tmp_path / 'fleet.db'}")
    yield server
    server.live.stop()


def wait_port(port: int, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return
        except OSError:
            if time.monotonic() > deadline:
                raise AssertionError(f"{what} did not listen on port {port}") from None
            time.sleep(0.05)


# ----------------------------------------------------------------------------- Mosquitto

#: The users of the example password file and their passwords in the tests.
MQTT_USERS = {
    "master": "master-secret-3b7d",
    "agv-1": "agv1-secret-c0e2",
    "agv-2": "agv2-secret-71aa",
}


@dataclass
class Broker:
    port: int
    url: str
    log: Path


def mosquitto_available() -> None:
    if not Path(MOSQUITTO).exists() or shutil.which("mosquitto_passwd") is None:
        reason = "mosquitto / mosquitto_passwd not installed (apt-get install mosquitto)"
        if REQUIRE:
            pytest.fail(f"FLEETBID_REQUIRE_SERVICES is set but {reason}")
        pytest.skip(reason)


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
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


@pytest.fixture
def private_mosquitto(tmp_path: Path) -> Iterator[Broker]:
    with mosquitto(tmp_path) as broker:
        yield broker


# ----------------------------------------------------------------------------- TLS


def self_signed(folder: Path) -> tuple[Path, Path]:
    """A self-signed certificate for 127.0.0.1 (``openssl``): ``(key, cert)``."""
    if shutil.which("openssl") is None:
        reason = "openssl is not installed (it makes the test certificate)"
        if REQUIRE:
            pytest.fail(f"FLEETBID_REQUIRE_SERVICES is set but {reason}")
        pytest.skip(reason)
    key, cert = folder / "key.pem", folder / "cert.pem"
    subprocess.run(
        [
            "openssl",
            "req",
            "-x509",
            "-newkey",
            "rsa:2048",
            "-nodes",
            "-keyout",
            str(key),
            "-out",
            str(cert),
            "-days",
            "2",
            "-subj",
            "/CN=127.0.0.1",
            "-addext",
            "subjectAltName=IP:127.0.0.1",
        ],
        check=True,
        capture_output=True,
        timeout=60,
    )
    return key, cert


__all__ = ["Broker", "Secure", "free_port", "private_mosquitto", "secure"]
