"""The security tests' servers: a live server with ``--auth tokens`` and one token of each role,
and a self-signed certificate (the private Mosquitto with the shipped password file and ACL is
:func:`support.mqtt.mosquitto`).

Real components only: the server runs uvicorn and ZeroMQ on loopback. Without ``openssl`` the
TLS tests skip with the reason; under ``FLEETBID_REQUIRE_SERVICES=1`` (CI) they fail.
"""

from __future__ import annotations

import shutil
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from fleetbid.service import auth
from support.common import unavailable
from support.reliability import Live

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
    """A :class:`support.reliability.Live` (5 s heartbeat timeout) with tokens."""
    live = Live(db, auth="tokens", token_pepper=PEPPER, **overrides)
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


def self_signed(folder: Path) -> tuple[Path, Path]:
    """A self-signed certificate for 127.0.0.1 (``openssl``): ``(key, cert)``."""
    if shutil.which("openssl") is None:
        unavailable("openssl is not installed (it makes the test certificate)")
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
