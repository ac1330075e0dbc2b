"""Helpers every group of tests shares (the folders' conftests and support modules import
them from here; ``tests/`` is on ``sys.path`` because ``tests/conftest.py`` is).

- ``REQUIRE``: ``FLEETBID_REQUIRE_SERVICES`` is set (CI): a missing server fails its test
  instead of skipping it;
- ``free_port``: a free TCP port on 127.0.0.1;
- ``wait_until``: poll a predicate until it is truthy, failing with what was awaited.
"""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Callable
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
