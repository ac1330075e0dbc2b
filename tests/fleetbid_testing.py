"""Helpers every group of tests shares (the folders' conftests and support modules import
them from here; ``tests/`` is on ``sys.path`` because ``tests/conftest.py`` is).

- ``REQUIRE``: ``FLEETBID_REQUIRE_SERVICES`` is set (CI): a missing server fails its test
  instead of skipping it;
- ``free_port``: a free TCP port on 127.0.0.1;
- ``wait_until``: poll a predicate until it is truthy, failing with what was awaited;
- ``fleetbid_cmd``: the argv that runs the ``fleetbid`` command of this environment;
- ``LiveServer``: a fleet server in this process on real sockets, with an HTTP client (each
  folder's ``Live`` sets its own settings and helpers on top).
"""

from __future__ import annotations

import os
import shutil
import socket
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

REQUIRE = bool(os.environ.get("FLEETBID_REQUIRE_SERVICES"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_until(predicate: Callable[[], Any], timeout: float, what: str, every: float = 0.05) -> Any:
    """``predicate()``'s first truthy value, polled every ``every`` s; ``AssertionError`` naming
    ``what`` after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(every)


def fleetbid_cmd() -> list[str]:
    exe = shutil.which("fleetbid", path=str(Path(sys.executable).parent))
    if exe:
        return [exe]
    return [sys.executable, "-c", "import sys; from fleetbid.cli import entry; entry()"]


class LiveServer:
    """A server in this process on real sockets (``Background``), started with ``settings``
    (``fleetbid.service.settings.Settings`` fields); ``client`` speaks HTTP to it."""

    def __init__(self, **settings: Any) -> None:
        import httpx

        from fleetbid.service.server import Background
        from fleetbid.service.settings import Settings

        self.settings = Settings(**settings)
        self.background = Background(self.settings)
        self.fleet = self.background.fleet
        self.thread = self.background.thread
        self.url = self.background.url
        self.client = httpx.Client(base_url=self.url, timeout=20)

    @property
    def command(self) -> str:
        return str(self.fleet.brokers.endpoints["command"])

    @property
    def bidding(self) -> str:
        return str(self.fleet.brokers.endpoints["bidding"])

    def stop(self) -> None:
        self.client.close()
        self.background.stop()
